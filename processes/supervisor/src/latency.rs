//! Latency from stamps (DESIGN §4): every message carries the `origin_ns` of the sensor data it
//! derives from and its own `publish_ns`, so a hop `A → P → B` lasts `B.publish − A.publish` for
//! the A and B messages with the same origin, and a chain `from → to` lasts
//! `to.publish − origin` for a `to` message whose origin was seen on `from`.

use std::collections::VecDeque;

use serde::Serialize;
use shm_types::Stamp;

use crate::plan::Plan;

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

/// Latencies in nanoseconds ([`runtime::stats::Latency`]) against an optional budget.
#[derive(Debug, Clone)]
pub struct Latency {
    samples: runtime::stats::Latency,
    budget_ns: Option<u64>,
    misses: u64,
}

impl Latency {
    /// Empty, with an optional budget.
    pub fn new(budget_ns: Option<u64>) -> Self {
        Latency {
            samples: runtime::stats::Latency::new(),
            budget_ns,
            misses: 0,
        }
    }

    /// Records one latency; `true` when it broke the budget.
    pub fn record(&mut self, latency_ns: u64) -> bool {
        self.samples.record(latency_ns);
        let miss = self.budget_ns.is_some_and(|b| latency_ns > b);
        self.misses += u64::from(miss);
        miss
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.samples.len()
    }

    /// The latency at quantile `q` (0 to 1), nanoseconds; 0 when nothing was recorded.
    pub fn value_at_quantile(&self, q: f64) -> u64 {
        self.samples.value_at_quantile(q)
    }

    /// Samples over budget.
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// The report line.
    pub fn percentiles(&self, name: &str) -> Percentiles {
        let us = |q: f64| self.samples.value_at_quantile(q) as f64 / 1e3;
        Percentiles {
            name: name.to_string(),
            count: self.samples.len(),
            p50_us: us(0.5),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: us(1.0),
            budget_us: self.budget_ns.map(|b| b as f64 / 1e3),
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

/// One latency measured from a message that just arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// `Hop` or `Chain`.
    pub kind: Span,
    /// Index into [`Plan::hops`] or [`Plan::chains`].
    pub index: usize,
    /// Latency, nanoseconds.
    pub latency_ns: u64,
    /// Over the budget.
    pub miss: bool,
}

/// What a latency spans.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Span {
    /// `from → process → to`, budget = the process's deadline.
    Hop,
    /// An end-to-end chain of the graph file, with its budget.
    Chain,
}

/// The one hop and chain matcher: the supervisor, `deftgrip run`'s observer and `deftgrip top`
/// measure with it. A hop `from → process → to` lasts from the publication of the `from`
/// message to that of the `to` message with the same origin published by the hop's process
/// (the start must precede the end: in a loop ping → echo → ping the later message of the same
/// origin is not the cause of the earlier one); a chain lasts from the origin to the `to`
/// message, for an origin seen on the chain's `from`.
#[derive(Debug, Clone)]
pub struct Latencies {
    plan: Plan,
    rings: Vec<OriginRing>,
    hops: Vec<Latency>,
    chains: Vec<Latency>,
}

impl Latencies {
    /// Empty histograms for `plan`'s hops (budget = the process's deadline) and chains,
    /// remembering the last `ring` messages of each topic to match origins.
    pub fn new(plan: &Plan, ring: usize) -> Self {
        Latencies {
            hops: plan
                .hops
                .iter()
                .map(|h| Latency::new(plan.hop_budget_ns(h)))
                .collect(),
            chains: plan
                .chains
                .iter()
                .map(|c| Latency::new(Some(c.budget_ns)))
                .collect(),
            rings: vec![OriginRing::new(ring); plan.topics.len()],
            plan: plan.clone(),
        }
    }

    /// The plan measured.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Remembers the origin of a message of `topic` (index into [`Plan::topics`]), so that
    /// later messages with the same origin can be matched to it.
    pub fn remember(&mut self, topic: usize, stamp: &Stamp) {
        if let Some(r) = self.rings.get_mut(topic) {
            r.push(stamp.origin_ns, stamp.publish_ns, stamp.source);
        }
    }

    /// Records the latencies a message of `topic` ends into `out`: a hop when its publisher is
    /// the hop's process and the hop's input carried the same origin earlier; a chain when its
    /// origin was seen on the chain's start.
    pub fn measure(&mut self, topic: usize, stamp: &Stamp, out: &mut Vec<Measured>) {
        if topic >= self.rings.len() {
            return;
        }
        for (h, hop) in self.plan.hops.iter().enumerate() {
            if hop.to != topic || hop.process != stamp.source {
                continue;
            }
            if let Some(start) = self.rings[hop.from]
                .publish_of(stamp.origin_ns)
                .filter(|&s| s <= stamp.publish_ns)
            {
                let latency_ns = stamp.publish_ns - start;
                let miss = self.hops[h].record(latency_ns);
                out.push(Measured {
                    kind: Span::Hop,
                    index: h,
                    latency_ns,
                    miss,
                });
            }
        }
        for (c, chain) in self.plan.chains.iter().enumerate() {
            if chain.to != topic || self.rings[chain.from].publish_of(stamp.origin_ns).is_none() {
                continue;
            }
            let latency_ns = stamp.publish_ns.saturating_sub(stamp.origin_ns);
            let miss = self.chains[c].record(latency_ns);
            out.push(Measured {
                kind: Span::Chain,
                index: c,
                latency_ns,
                miss,
            });
        }
    }

    /// [`remember`](Self::remember) then [`measure`](Self::measure), for readers that see one
    /// message at a time.
    pub fn observe(&mut self, topic: usize, stamp: &Stamp) -> Vec<Measured> {
        let mut out = Vec::new();
        self.remember(topic, stamp);
        self.measure(topic, stamp, &mut out);
        out
    }

    /// The histogram of hop `i` of the plan.
    pub fn hop(&self, i: usize) -> &Latency {
        &self.hops[i]
    }

    /// Percentiles of every hop, in plan order.
    pub fn hops(&self) -> Vec<Percentiles> {
        self.plan
            .hops
            .iter()
            .zip(&self.hops)
            .map(|(h, l)| l.percentiles(&h.name))
            .collect()
    }

    /// Percentiles of every chain, in plan order.
    pub fn chains(&self) -> Vec<Percentiles> {
        self.plan
            .chains
            .iter()
            .zip(&self.chains)
            .map(|(c, l)| l.percentiles(&c.name))
            .collect()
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
