//! Latency histograms (HdrHistogram, 3 significant digits, 1 ns to 60 s) and their percentiles:
//! the one histogram type of deftgrip. The benchmarks report [`Percentiles`]; the supervisor's
//! hop and chain latencies (`supervisor::latency::Latency`) keep one of these with a budget.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Percentiles of one measured series, in nanoseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// Samples recorded.
    pub count: u64,
    /// Smallest sample.
    pub min_ns: u64,
    /// Mean.
    pub mean_ns: f64,
    /// Median.
    pub p50_ns: u64,
    /// 99th percentile.
    pub p99_ns: u64,
    /// 99.9th percentile.
    pub p999_ns: u64,
    /// 99.99th percentile.
    pub p9999_ns: u64,
    /// Largest sample.
    pub max_ns: u64,
}

/// One latency series.
#[derive(Debug, Clone)]
pub struct Latency {
    histogram: Histogram<u64>,
}

impl Default for Latency {
    fn default() -> Self {
        Self::new()
    }
}

impl Latency {
    /// An empty series; allocates its buckets once, recording does not allocate.
    pub fn new() -> Self {
        let histogram = Histogram::new_with_bounds(1, 60_000_000_000, 3)
            .expect("static histogram bounds are valid");
        Latency { histogram }
    }

    /// Records one sample; 0 is recorded as 1 ns, anything above 60 s as 60 s.
    pub fn record(&mut self, ns: u64) {
        self.histogram.saturating_record(ns.max(1));
    }

    /// Samples recorded so far.
    pub fn len(&self) -> u64 {
        self.histogram.len()
    }

    /// `true` before the first sample.
    pub fn is_empty(&self) -> bool {
        self.histogram.is_empty()
    }

    /// The sample at quantile `q` (0 to 1; 0 is the smallest, 1 the largest), nanoseconds; 0
    /// when empty.
    pub fn value_at_quantile(&self, q: f64) -> u64 {
        let h = &self.histogram;
        if h.is_empty() {
            0
        } else if q >= 1.0 {
            h.max()
        } else if q <= 0.0 {
            h.min()
        } else {
            h.value_at_quantile(q)
        }
    }

    /// The percentiles of the samples so far (all zero when empty).
    pub fn percentiles(&self) -> Percentiles {
        let h = &self.histogram;
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            count: h.len(),
            min_ns: h.min(),
            mean_ns: h.mean(),
            p50_ns: h.value_at_quantile(0.5),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            p9999_ns: h.value_at_quantile(0.9999),
            max_ns: h.max(),
        }
    }
}

/// Nanoseconds as microseconds with a precision that suits the magnitude (`0.412`, `18.3`,
/// `3210`).
pub fn us(ns: u64) -> String {
    let v = ns as f64 / 1e3;
    if v < 10.0 {
        format!("{v:.3}")
    } else if v < 1000.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_one_to_ten_thousand_are_where_they_belong() {
        let mut l = Latency::new();
        for v in 1..=10_000u64 {
            l.record(v * 1000);
        }
        let p = l.percentiles();
        assert_eq!(p.count, 10_000);
        // 3 significant digits: each value is within 0.1 % of the exact rank.
        let near = |got: u64, want: u64| (got as f64 - want as f64).abs() <= want as f64 * 1e-3;
        assert!(near(p.p50_ns, 5_000_000), "{p:?}");
        assert!(near(p.p99_ns, 9_900_000), "{p:?}");
        assert!(near(p.p999_ns, 9_990_000), "{p:?}");
        assert!(near(p.max_ns, 10_000_000), "{p:?}");
        assert!(near(p.min_ns, 1000), "{p:?}");
    }

    #[test]
    fn microseconds_keep_three_significant_places_for_small_values() {
        assert_eq!(us(412), "0.412");
        assert_eq!(us(18_340), "18.3");
        assert_eq!(us(3_210_400), "3210");
    }
}
