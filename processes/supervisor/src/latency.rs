//! Latency from stamps (DESIGN §4): every message carries the `origin_ns` of the sensor data it
//! derives from and its own `publish_ns`, so a hop `A → P → B` lasts `B.publish − A.publish` for
//! the A and B messages with the same origin, and a chain `from → to` lasts
//! `to.publish − origin` for a `to` message whose origin was seen on `from`.
//!
//! Only the *first* `B` that `P` publishes with an origin is `P`'s reaction to `A`. A state that
//! `P` re-publishes every cycle (a servo's state, a held grip) keeps the origin of the command it
//! follows for as long as that command stands, so its later messages say nothing about how fast
//! `P` reacted; for them what matters is how old `P`'s newest input was when it published: the
//! *state age* `B.publish − newest A.publish`, against the input's own `state_age` budget.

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

    /// Publish time of the first message of the newest run of messages with this origin
    /// published at or before `t_ns`: a command re-sent every cycle counts from when it was
    /// first sent, and an origin that comes back later (a held command applied again) from
    /// when it came back.
    pub fn run_start(&self, origin_ns: u64, t_ns: u64) -> Option<u64> {
        let mut start = None;
        for e in self.entries.iter().rev().filter(|e| e.1 <= t_ns) {
            if e.0 == origin_ns {
                start = Some(e.1);
            } else if start.is_some() {
                break;
            }
        }
        start
    }

    /// `true` when `source` published a message with this origin before `t_ns`.
    pub fn published_before(&self, source: u32, origin_ns: u64, t_ns: u64) -> bool {
        self.entries
            .iter()
            .any(|e| e.0 == origin_ns && e.2 == source && e.1 < t_ns)
    }

    /// Publish time of the newest remembered message published at or before `t_ns`.
    pub fn newest_at(&self, t_ns: u64) -> Option<u64> {
        self.entries.iter().rev().map(|e| e.1).find(|&p| p <= t_ns)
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
    /// `from → process → to`, the process's reaction, budget = [`Plan::hop_budget_ns`].
    Hop,
    /// The age of the newest `from` message when the hop's process re-published a state on
    /// `to`; budget = the input's `state_age`. The index is the hop's.
    State,
    /// An end-to-end chain of the graph file, with its budget.
    Chain,
}

/// The one hop and chain matcher: the supervisor, `deftgrip run`'s observer and `deftgrip top`
/// measure with it. A hop `from → process → to` lasts from the publication of the `from`
/// message to that of the first `to` message with the same origin published by the hop's process
/// (the start must precede the end: in a loop ping → echo → ping the later message of the same
/// origin is not the cause of the earlier one); a chain lasts from the origin to the `to`
/// message, for an origin seen on the chain's `from`.
#[derive(Debug, Clone)]
pub struct Latencies {
    plan: Plan,
    rings: Vec<OriginRing>,
    /// Per topic, the last few distinct `(source, origin)` measured on it, newest last: a
    /// message whose pair is among them is a re-published state.
    published: Vec<VecDeque<(u32, u64)>>,
    /// Per topic, `true` when a hop or a chain ends on it.
    ends: Vec<bool>,
    hops: Vec<Latency>,
    states: Vec<Latency>,
    chains: Vec<Latency>,
}

/// Distinct origins remembered per topic to tell a re-published state from a new message.
const PUBLISHED: usize = 8;

impl Latencies {
    /// Empty histograms for `plan`'s hops (budget = [`Plan::hop_budget_ns`]) and chains,
    /// remembering the last `ring` messages of each topic to match origins.
    pub fn new(plan: &Plan, ring: usize) -> Self {
        Latencies {
            hops: plan
                .hops
                .iter()
                .map(|h| Latency::new(plan.hop_budget_ns(h)))
                .collect(),
            states: plan
                .hops
                .iter()
                .map(|h| Latency::new(h.state_budget_ns))
                .collect(),
            published: vec![VecDeque::with_capacity(PUBLISHED); plan.topics.len()],
            ends: (0..plan.topics.len())
                .map(|t| {
                    plan.hops.iter().any(|h| h.to == t) || plan.chains.iter().any(|c| c.to == t)
                })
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

    /// Records the latencies a message of `topic` ends into `out`: when its publisher is a
    /// hop's process, the hop's reaction (the first message with this origin from that
    /// process, whose input carried the origin earlier) or else the age of the hop's newest
    /// input (a re-published state derived from that input); a chain when its origin was seen
    /// on the chain's start.
    pub fn measure(&mut self, topic: usize, stamp: &Stamp, out: &mut Vec<Measured>) {
        // An origin of 0 is a zeroed stamp (a state reset to its defaults, a first command
        // before any sensor data): it derives from nothing and matches nothing.
        if !self.ends.get(topic).copied().unwrap_or(false) || stamp.origin_ns == 0 {
            return;
        }
        let key = (stamp.source, stamp.origin_ns);
        // Consecutive re-publications hit the short list; an origin that comes back after
        // others (a held command sent again) is found in the topic's ring.
        let seen = &mut self.published[topic];
        let republished = seen.contains(&key)
            || self.rings[topic].published_before(stamp.source, stamp.origin_ns, stamp.publish_ns);
        if !seen.contains(&key) {
            if seen.len() == PUBLISHED {
                seen.pop_front();
            }
            seen.push_back(key);
        }
        for (h, hop) in self.plan.hops.iter().enumerate() {
            if hop.to != topic || hop.process != stamp.source {
                continue;
            }
            let from = &self.rings[hop.from];
            let Some(start) = from.run_start(stamp.origin_ns, stamp.publish_ns) else {
                continue;
            };
            let (kind, latency_ns, histogram) = if republished {
                let newest = from.newest_at(stamp.publish_ns).unwrap_or(start);
                (Span::State, stamp.publish_ns - newest, &mut self.states[h])
            } else {
                (Span::Hop, stamp.publish_ns - start, &mut self.hops[h])
            };
            let miss = histogram.record(latency_ns);
            out.push(Measured {
                kind,
                index: h,
                latency_ns,
                miss,
            });
        }
        // A re-published state does not end a chain again: its first publication did.
        for (c, chain) in self.plan.chains.iter().enumerate() {
            if republished
                || chain.to != topic
                || self.rings[chain.from].publish_of(stamp.origin_ns).is_none()
            {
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

    /// The histogram of hop `i` of the plan (its reactions).
    pub fn hop(&self, i: usize) -> &Latency {
        &self.hops[i]
    }

    /// The state ages of hop `i` of the plan (its re-published states).
    pub fn state(&self, i: usize) -> &Latency {
        &self.states[i]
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

    /// State-age percentiles of every hop that re-published a state, in plan order.
    pub fn states(&self) -> Vec<Percentiles> {
        self.plan
            .hops
            .iter()
            .zip(&self.states)
            .filter(|(_, l)| l.count() > 0)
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

    /// A servo: `drive` (periodic driver) → `servo` → `state`, the servo re-publishing its
    /// state every cycle with the stamp of the drive it follows.
    fn servo_plan() -> Plan {
        let src = r#"
[graph]
name = "servo"
prefix = "servo"

[[process]]
name = "driver"
kind = "smoke-producer"
period = "10 ms"
outputs = ["smoke/ping"]

[[process]]
name = "servo"
kind = "smoke-consumer"
period = "1 ms"
deadline = "2 ms"
outputs = ["smoke/pong"]
[[process.input]]
service = "smoke/ping"
state_age = "15 ms"
"#;
        let g = runtime::graph::Graph::parse(std::path::Path::new("s.toml"), src, None, 2).unwrap();
        Plan::new(&g).unwrap()
    }

    fn stamp(source: u32, origin_ns: u64, publish_ns: u64) -> Stamp {
        Stamp {
            source,
            origin_ns,
            publish_ns,
            ..Stamp::default()
        }
    }

    #[test]
    fn a_reaction_is_the_first_message_of_an_origin_and_the_rest_are_state_ages() {
        const MS: u64 = 1_000_000;
        let plan = servo_plan();
        let (ping, pong) = (0, 1);
        let mut l = Latencies::new(&plan, 64);
        // The drive of origin 100 at 100 ms; the servo reacts 1.5 ms later.
        l.observe(ping, &stamp(0, 100 * MS, 100 * MS));
        let m = l.observe(pong, &stamp(1, 100 * MS, 101 * MS + MS / 2));
        assert_eq!(
            (m[0].kind, m[0].latency_ns, m[0].miss),
            (Span::Hop, 3 * MS / 2, false)
        );
        // Then it re-publishes that state every ms: 8.5 ms after the reaction it is a state
        // 10 ms after the newest drive, not a 10 ms reaction (that would miss 1 ms + 2 ms).
        let m = l.observe(pong, &stamp(1, 100 * MS, 110 * MS));
        assert_eq!(
            (m[0].kind, m[0].latency_ns, m[0].miss),
            (Span::State, 10 * MS, false)
        );
        // The driver re-sends the same command (same origin) at 110 ms: the state's age counts
        // from that newest drive.
        l.observe(ping, &stamp(0, 100 * MS, 110 * MS + MS / 2));
        let m = l.observe(pong, &stamp(1, 100 * MS, 112 * MS));
        assert_eq!((m[0].kind, m[0].latency_ns), (Span::State, 3 * MS / 2));
        // The driver goes quiet: 20 ms after its last drive the state breaks its state_age.
        let m = l.observe(pong, &stamp(1, 100 * MS, 130 * MS + MS / 2));
        assert_eq!((m[0].kind, m[0].miss), (Span::State, true));
        // A late reaction to a new origin is a hop miss (budget 1 ms period + 2 ms deadline).
        l.observe(ping, &stamp(0, 200 * MS, 200 * MS));
        let m = l.observe(pong, &stamp(1, 200 * MS, 204 * MS));
        assert_eq!((m[0].kind, m[0].miss), (Span::Hop, true));
        // An old origin that comes back after many others is still a re-publication.
        for k in 0..20u64 {
            l.observe(ping, &stamp(0, (300 + k) * MS, (300 + k) * MS));
            l.observe(pong, &stamp(1, (300 + k) * MS, (300 + k) * MS + MS / 10));
        }
        l.observe(ping, &stamp(0, 200 * MS, 330 * MS));
        let m = l.observe(pong, &stamp(1, 200 * MS, 331 * MS));
        assert_eq!((m[0].kind, m[0].latency_ns), (Span::State, MS));
        assert_eq!(l.hop(0).count(), 22);
        assert_eq!(l.state(0).count(), 4);
        // A zeroed stamp (origin 0: a state reset to its defaults) matches nothing, however
        // long ago the driver sent a zeroed command of its own.
        l.observe(ping, &stamp(0, 0, 1));
        assert!(l.observe(pong, &stamp(1, 0, 400 * MS)).is_empty());
    }

    #[test]
    fn a_reaction_counts_from_the_newest_run_of_its_origin() {
        let mut r = OriginRing::new(16);
        // Origin 1 sent at 10, 20, 30; then 2 at 40; then 1 again at 50, 60.
        for (o, p) in [(1, 10), (1, 20), (1, 30), (2, 40), (1, 50), (1, 60)] {
            r.push(o, p, 0);
        }
        assert_eq!(r.run_start(1, 35), Some(10));
        assert_eq!(r.run_start(1, 65), Some(50));
        assert_eq!(r.run_start(2, 65), Some(40));
        assert_eq!(r.run_start(3, 65), None);
        assert_eq!(r.run_start(1, 5), None, "nothing before the output");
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
