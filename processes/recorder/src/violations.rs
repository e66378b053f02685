//! Budget violations as counts per interval: the supervisor publishes one `BudgetViolation`
//! per late message (a slow hop at 1 kHz is a thousand a second), which would fill a recording
//! with copies of one fact. The recorder keeps, per interval and per (kind, subject) — a hop, a
//! chain, a process's deadline or liveness — how many it received and the worst of them, and
//! writes one [`ViolationCount`] each on the violation topic's channel
//! (`deftgrip.BudgetViolationCounts.v1`). The violations the recorder lost (a burst larger than
//! its subscriber queue) are in its sequence-gap counters, as for every topic.

use runtime::graph::Graph;
use serde::Serialize;
use shm_types::{BudgetViolation, ViolationKind};

/// Schema name of the counted violations' channel.
pub const SCHEMA_NAME: &str = "deftgrip.BudgetViolationCounts.v1";

/// The names of the subjects of the graph's violations, as the supervisor numbers them: hops
/// and re-published states by the hop's index in its plan, chains by the chain's, deadlines
/// and liveness by the process's node id.
#[derive(Debug, Clone, Default)]
pub struct Subjects {
    hops: Vec<String>,
    chains: Vec<String>,
    processes: Vec<(u32, String)>,
}

impl Subjects {
    /// The subjects of `graph`, from the supervisor's plan of it. A graph the supervisor could
    /// not plan (it would not run) gives no names, and subjects are written by number only.
    pub fn of(graph: &Graph) -> Subjects {
        let Ok(plan) = supervisor::Plan::new(graph) else {
            return Subjects::default();
        };
        Subjects {
            hops: plan.hops.iter().map(|h| h.name.clone()).collect(),
            chains: plan.chains.iter().map(|c| c.name.clone()).collect(),
            processes: plan
                .processes
                .iter()
                .map(|p| (p.id, p.name.clone()))
                .collect(),
        }
    }

    /// The name of subject `subject` of a violation of kind `kind`: `hop a → p → b`,
    /// `chain slip response`, `process world`, or the number when it is unknown.
    pub fn name(&self, kind: u32, subject: u32) -> String {
        let found = match ViolationKind::try_from(kind) {
            Ok(ViolationKind::Chain) => self.chains.get(subject as usize).map(|n| ("chain", n)),
            Ok(ViolationKind::Deadline | ViolationKind::Liveness) => self
                .processes
                .iter()
                .find(|(id, _)| *id == subject)
                .map(|(_, n)| ("process", n)),
            Ok(_) => self.hops.get(subject as usize).map(|n| ("hop", n)),
            Err(_) => None,
        };
        found.map_or_else(|| format!("subject {subject}"), |(k, n)| format!("{k} {n}"))
    }
}

/// The violations of one (kind, subject) in one interval.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ViolationCount {
    /// The interval's start, the recorder's receive clock (CLOCK_MONOTONIC).
    pub interval_start_ns: u64,
    /// Its end (exclusive).
    pub interval_end_ns: u64,
    /// `ViolationKind` code.
    pub kind: u32,
    /// Its name (`chain`, `hop`, `deadline`, …).
    pub kind_name: String,
    /// Subject as the supervisor numbers it.
    pub subject: u32,
    /// Its name in the graph ([`Subjects::name`]).
    pub subject_name: String,
    /// Violations received in the interval.
    pub count: u64,
    /// The budget broken, nanoseconds (of the worst one).
    pub budget_ns: u64,
    /// The largest latency, nanoseconds.
    pub worst_latency_ns: u64,
    /// How far the worst one was over its budget, nanoseconds.
    pub worst_lateness_ns: u64,
    /// `origin_ns` of the worst one's late message.
    pub worst_origin_ns: u64,
    /// `stamp.seq` of the worst one's late message.
    pub worst_cause_seq: u64,
    /// `origin_ns` of the interval's first violation.
    pub first_origin_ns: u64,
    /// `origin_ns` of its last one.
    pub last_origin_ns: u64,
    /// `publish_ns` of its last one (the MCAP message's `publish_time`).
    pub last_publish_ns: u64,
}

/// The counts of the interval under way.
#[derive(Debug, Clone)]
pub struct ViolationCounts {
    interval_ns: u64,
    start_ns: u64,
    open: Vec<ViolationCount>,
}

impl ViolationCounts {
    /// Counts in intervals of `interval_ns`, the first starting at `start_ns`.
    pub fn new(interval_ns: u64, start_ns: u64) -> Self {
        ViolationCounts {
            interval_ns: interval_ns.max(1),
            start_ns,
            open: Vec::new(),
        }
    }

    /// Counts `v`, named through `subjects`.
    pub fn add(&mut self, v: &BudgetViolation, subjects: &Subjects) {
        let lateness = v.latency_ns.saturating_sub(v.budget_ns);
        if let Some(c) = self
            .open
            .iter_mut()
            .find(|c| c.kind == v.kind && c.subject == v.subject)
        {
            c.count += 1;
            if v.latency_ns > c.worst_latency_ns {
                c.worst_latency_ns = v.latency_ns;
                c.worst_lateness_ns = lateness;
                c.budget_ns = v.budget_ns;
                c.worst_origin_ns = v.stamp.origin_ns;
                c.worst_cause_seq = v.cause_seq;
            }
            c.last_origin_ns = v.stamp.origin_ns;
            c.last_publish_ns = v.stamp.publish_ns;
            return;
        }
        self.open.push(ViolationCount {
            interval_start_ns: self.start_ns,
            interval_end_ns: self.start_ns,
            kind: v.kind,
            kind_name: ViolationKind::try_from(v.kind)
                .map_or_else(|_| format!("unknown({})", v.kind), |k| k.to_string()),
            subject: v.subject,
            subject_name: subjects.name(v.kind, v.subject),
            count: 1,
            budget_ns: v.budget_ns,
            worst_latency_ns: v.latency_ns,
            worst_lateness_ns: lateness,
            worst_origin_ns: v.stamp.origin_ns,
            worst_cause_seq: v.cause_seq,
            first_origin_ns: v.stamp.origin_ns,
            last_origin_ns: v.stamp.origin_ns,
            last_publish_ns: v.stamp.publish_ns,
        });
    }

    /// `true` once the interval under way has lasted `interval_ns` at `now_ns`.
    pub fn due(&self, now_ns: u64) -> bool {
        now_ns >= self.start_ns + self.interval_ns
    }

    /// Ends the interval under way at `now_ns`: its counts, by first appearance, go to `out`
    /// (nothing when no violation came), and the next interval starts.
    pub fn take(&mut self, now_ns: u64, out: &mut Vec<ViolationCount>) {
        for mut c in self.open.drain(..) {
            c.interval_end_ns = now_ns;
            out.push(c);
        }
        self.start_ns = now_ns;
    }

    /// Serialises `c` as the channel's JSON message into `out` (cleared first).
    pub fn encode(c: &ViolationCount, out: &mut Vec<u8>) {
        out.clear();
        let _ = serde_json::to_writer(&mut *out, c);
    }

    /// The channel's JSON schema.
    pub fn schema() -> Vec<u8> {
        let example = ViolationCount {
            interval_start_ns: 0,
            interval_end_ns: 0,
            kind: 0,
            kind_name: String::new(),
            subject: 0,
            subject_name: String::new(),
            count: 0,
            budget_ns: 0,
            worst_latency_ns: 0,
            worst_lateness_ns: 0,
            worst_origin_ns: 0,
            worst_cause_seq: 0,
            first_origin_ns: 0,
            last_origin_ns: 0,
            last_publish_ns: 0,
        };
        let mut s =
            recording::encode::infer_schema(&serde_json::to_value(&example).unwrap_or_default());
        if let serde_json::Value::Object(m) = &mut s {
            m.insert("title".into(), SCHEMA_NAME.into());
            m.insert(
                "description".into(),
                "Budget violations of one kind and subject received in one interval: their count and the worst one"
                    .into(),
            );
        }
        serde_json::to_vec(&s).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::Stamp;

    const GRAPH: &str = r#"
[graph]
name = "counts"
prefix = "counts"

[[process]]
name = "sampler"
kind = "tactile"
period = "10 ms"
deadline = "2 ms"
outputs = ["tactile/sample"]

[[process]]
name = "regulator"
kind = "slip"
trigger = "tactile/sample"
deadline = "1 ms"
outputs = ["slip/state"]
[[process.input]]
service = "tactile/sample"

[[chain]]
name = "slip response"
from = "tactile/sample"
to = "slip/state"
budget = "5 ms"
"#;

    fn violation(
        kind: ViolationKind,
        subject: u32,
        latency_ns: u64,
        origin: u64,
    ) -> BudgetViolation {
        BudgetViolation {
            stamp: Stamp {
                seq: origin,
                origin_ns: origin,
                publish_ns: origin + 10,
                source: 3,
                epoch: 1,
            },
            subject,
            kind: kind.code(),
            latency_ns,
            budget_ns: 1_000_000,
            cause_seq: origin / 100,
        }
    }

    #[test]
    fn violations_are_counted_per_kind_and_subject_with_the_worst_one_per_interval() {
        let graph = Graph::parse(std::path::Path::new("counts.toml"), GRAPH, None, 64).unwrap();
        let subjects = Subjects::of(&graph);
        let mut counts = ViolationCounts::new(1_000, 0);
        let mut out = Vec::new();
        counts.add(&violation(ViolationKind::Hop, 0, 1_500_000, 100), &subjects);
        counts.add(&violation(ViolationKind::Hop, 0, 3_000_000, 200), &subjects);
        counts.add(
            &violation(ViolationKind::Chain, 0, 6_000_000, 300),
            &subjects,
        );
        counts.add(&violation(ViolationKind::Hop, 0, 1_200_000, 400), &subjects);
        counts.add(
            &violation(ViolationKind::Deadline, 1, 2_000_000, 500),
            &subjects,
        );
        assert!(!counts.due(999));
        assert!(counts.due(1_000));
        counts.take(1_000, &mut out);
        assert_eq!(out.len(), 3, "{out:#?}");
        let hop = &out[0];
        assert_eq!(
            hop.subject_name,
            "hop tactile/sample → regulator → slip/state"
        );
        assert_eq!(hop.kind_name, ViolationKind::Hop.to_string());
        assert_eq!(hop.count, 3);
        assert_eq!(hop.worst_latency_ns, 3_000_000);
        assert_eq!(hop.worst_lateness_ns, 2_000_000);
        assert_eq!(hop.worst_origin_ns, 200);
        assert_eq!(hop.worst_cause_seq, 2);
        assert_eq!((hop.first_origin_ns, hop.last_origin_ns), (100, 400));
        assert_eq!(hop.last_publish_ns, 410);
        assert_eq!((hop.interval_start_ns, hop.interval_end_ns), (0, 1_000));
        assert_eq!(out[1].subject_name, "chain slip response");
        assert_eq!(out[1].count, 1);
        assert_eq!(out[2].subject_name, "process regulator");

        // The next interval starts where the last ended, and an empty one writes nothing.
        out.clear();
        counts.add(
            &violation(ViolationKind::Hop, 0, 1_100_000, 1_500),
            &subjects,
        );
        counts.take(2_000, &mut out);
        assert_eq!(out.len(), 1);
        assert_eq!(
            (out[0].interval_start_ns, out[0].interval_end_ns),
            (1_000, 2_000)
        );
        assert_eq!(out[0].count, 1);
        out.clear();
        counts.take(3_000, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn an_unknown_subject_is_named_by_its_number_and_the_json_matches_its_schema() {
        let subjects = Subjects::default();
        assert_eq!(subjects.name(ViolationKind::Hop.code(), 7), "subject 7");
        let mut counts = ViolationCounts::new(10, 0);
        counts.add(&violation(ViolationKind::Liveness, 4, 0, 1), &subjects);
        let mut out = Vec::new();
        counts.take(10, &mut out);
        let mut buf = Vec::new();
        ViolationCounts::encode(&out[0], &mut buf);
        let v: serde_json::Value = serde_json::from_slice(&buf).unwrap();
        assert_eq!(v["subject_name"], "subject 4");
        assert_eq!(
            v["worst_lateness_ns"], 0,
            "a latency under its budget is 0 late"
        );
        let schema: serde_json::Value = serde_json::from_slice(&ViolationCounts::schema()).unwrap();
        assert_eq!(schema["title"], SCHEMA_NAME);
        for key in v.as_object().unwrap().keys() {
            assert!(
                schema["properties"].get(key).is_some(),
                "{key} is not in the schema"
            );
        }
    }
}
