//! Latency from stamps (DESIGN §4): every message carries the `origin_ns` of the sensor data it
//! derives from and its own `publish_ns`, so a hop `A → P → B` lasts `B.publish − A.publish` for
//! the A and B messages with the same origin, and a chain `from → to` lasts
//! `to.publish − origin` for a `to` message whose origin was seen on `from`.

use std::collections::VecDeque;

use hdrhistogram::Histogram;
use serde::Serialize;

/// Latency percentiles of one hop or chain, microseconds, against its budget.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Percentiles {
    /// Name of the hop or chain.
    pub name: String,
    /// Samples measured.
    pub count: u64,
    /// Median, microseconds.
    pub p50_us: f64,
    /// 99th percentile, microseconds.
    pub p99_us: f64,
    /// 99.9th percentile, microseconds.
    pub p999_us: f64,
    /// Largest, microseconds.
    pub max_us: f64,
    /// Budget, microseconds, when there is one.
    pub budget_us: Option<f64>,
    /// Samples over the budget.
    pub misses: u64,
}

/// An HdrHistogram of latencies in nanoseconds (1 ns – 60 s, 3 significant digits).
#[derive(Debug, Clone)]
pub struct Latency {
    hist: Histogram<u64>,
    budget_ns: Option<u64>,
    misses: u64,
}

impl Latency {
    /// Empty, with an optional budget.
    pub fn new(budget_ns: Option<u64>) -> Self {
        Latency {
            hist: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("static histogram bounds are valid"),
            budget_ns,
            misses: 0,
        }
    }

    /// Records one latency; `true` when it broke the budget.
    pub fn record(&mut self, latency_ns: u64) -> bool {
        self.hist.saturating_record(latency_ns.max(1));
        let miss = self.budget_ns.is_some_and(|b| latency_ns > b);
        self.misses += u64::from(miss);
        miss
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// The latency at quantile `q` (0 to 1), nanoseconds; 0 when nothing was recorded.
    pub fn value_at_quantile(&self, q: f64) -> u64 {
        if self.hist.is_empty() {
            0
        } else if q >= 1.0 {
            self.hist.max()
        } else if q <= 0.0 {
            self.hist.min()
        } else {
            self.hist.value_at_quantile(q)
        }
    }

    /// Samples over budget.
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// The report line.
    pub fn percentiles(&self, name: &str) -> Percentiles {
        let us = |ns: u64| ns as f64 / 1e3;
        let q = |q: f64| {
            if self.hist.is_empty() {
                0.0
            } else {
                us(self.hist.value_at_quantile(q))
            }
        };
        Percentiles {
            name: name.to_string(),
            count: self.hist.len(),
            p50_us: q(0.5),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: if self.hist.is_empty() {
                0.0
            } else {
                us(self.hist.max())
            },
            budget_us: self.budget_ns.map(us),
            misses: self.misses,
        }
    }
}

/// The recent `(origin_ns, publish_ns, source)` of one topic, to match later messages that
/// carry the same origin. Bounded: the oldest entry goes when it is full.
#[derive(Debug, Clone)]
pub struct OriginRing {
    entries: VecDeque<(u64, u64, u32)>,
    capacity: usize,
}

impl OriginRing {
    /// Keeps up to `capacity` messages.
    pub fn new(capacity: usize) -> Self {
        OriginRing {
            entries: VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// Remembers a message.
    pub fn push(&mut self, origin_ns: u64, publish_ns: u64, source: u32) {
        if self.entries.len() == self.capacity {
            self.entries.pop_front();
        }
        self.entries.push_back((origin_ns, publish_ns, source));
    }

    /// Publish time of the earliest remembered message with this origin.
    pub fn publish_of(&self, origin_ns: u64) -> Option<u64> {
        self.entries
            .iter()
            .filter(|e| e.0 == origin_ns)
            .map(|e| e.1)
            .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_misses_against_the_budget() {
        let mut l = Latency::new(Some(5_000_000));
        // 1..=1000 microseconds, then one 8 ms outlier: p50 is 500 µs, the max 8 ms, one miss
        // (3 significant digits: within 0.1 % of the bucket, plus the rank of 1001 samples).
        for us in 1..=1000u64 {
            assert!(!l.record(us * 1_000));
        }
        assert!(l.record(8_000_000));
        let p = l.percentiles("c");
        assert_eq!((p.count, p.misses), (1001, 1));
        assert!((p.p50_us - 500.0).abs() <= 2.0, "{p:?}");
        assert!((p.max_us - 8_000.0).abs() <= 8.0, "{p:?}");
        assert_eq!(p.budget_us, Some(5_000.0));
    }

    #[test]
    fn the_ring_matches_origins_and_forgets_the_oldest() {
        let mut r = OriginRing::new(2);
        r.push(10, 11, 0);
        r.push(20, 22, 0);
        assert_eq!(r.publish_of(10), Some(11));
        r.push(30, 33, 0);
        assert_eq!(r.publish_of(10), None);
        assert_eq!(r.publish_of(30), Some(33));
    }
}
