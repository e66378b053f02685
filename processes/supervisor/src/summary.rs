//! The shutdown summary: per process its state, restarts and what the OS granted; per hop and
//! per chain p50/p99/p99.9/max against the budget; misses, restarts, faults. Written as
//! `summary.json` and `summary.md` in the run folder and printed.

use std::fmt::Write as _;

use runtime::rt::ThreadReport;
use serde::Serialize;

use crate::event::FaultRecord;
use crate::latency::Percentiles;
use crate::plan::Role;

/// What the OS granted a process, as its health report says.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Grant {
    /// CPU the loop thread is pinned to, −1 when not pinned.
    pub cpu: i32,
    /// SCHED_FIFO priority, 0 for SCHED_OTHER.
    pub rt_priority: i32,
    /// mlockall granted.
    pub memory_locked: bool,
}

/// One process.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProcessReport {
    /// Name.
    pub name: String,
    /// Kind.
    pub kind: String,
    /// Critical or degradable.
    pub role: Role,
    /// Last state.
    pub state: String,
    /// Last pid.
    pub pid: Option<u32>,
    /// Restarts.
    pub restarts: u32,
    /// Each restart's time, kill (or death) to the first heartbeat, ms.
    pub restart_ms: Vec<f64>,
    /// Heartbeats received.
    pub heartbeats: u64,
    /// Deadline misses reported (release lateness included).
    pub deadline_misses: u64,
    /// Largest release lateness reported, µs.
    pub lateness_max_us: f64,
    /// Inputs it rejected, per `RejectReason` code.
    pub rejected_inputs: [u32; shm_types::RejectReason::COUNT],
    /// CPU asked for.
    pub requested_cpu: Option<usize>,
    /// SCHED_FIFO priority asked for.
    pub requested_priority: Option<i32>,
    /// What the OS granted the loop thread.
    pub granted: Option<Grant>,
    /// Every thread as the kernel schedules it.
    pub threads: Vec<ThreadReport>,
}

/// One topic as the supervisor read it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicReport {
    /// Topic.
    pub name: String,
    /// Messages seen.
    pub messages: u64,
    /// Refused by the supervisor's read, per `RejectReason` code.
    pub rejected: [u64; shm_types::RejectReason::COUNT],
}

/// The summary of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Graph name.
    pub graph: String,
    /// Prefix.
    pub prefix: String,
    /// Start, UTC.
    pub started: String,
    /// Run time, seconds.
    pub duration_s: f64,
    /// Why it stopped.
    pub stop_reason: String,
    /// Exit status, once stopped.
    pub exit_code: Option<i32>,
    /// Processes.
    pub processes: Vec<ProcessReport>,
    /// Hops (a process's reactions), budget = the process's deadline, plus its period when it is periodic.
    pub hops: Vec<Percentiles>,
    /// Ages of the newest input when a process re-published a state, per hop that did;
    /// budget = the input's `state_age`.
    pub states: Vec<Percentiles>,
    /// Chains, budget from the graph.
    pub chains: Vec<Percentiles>,
    /// Topics.
    pub topics: Vec<TopicReport>,
    /// Faults with their outcome.
    pub faults: Vec<FaultRecord>,
    /// Restarts of all processes.
    pub restarts: u32,
    /// Budget violations published.
    pub violations: u64,
    /// Safe-state orders published.
    pub orders: u64,
    /// A safe state was still in force at the end.
    pub safe_state: bool,
    /// Processes the graph ran without at the end.
    pub degraded: Vec<String>,
}

const REASONS: [&str; shm_types::RejectReason::COUNT] = [
    "stale", "repeat", "nan", "crc", "range", "code", "future", "jump", "foreign",
];

fn rejected_words(r: &[u64]) -> String {
    let parts: Vec<String> = r
        .iter()
        .zip(REASONS)
        .filter(|(n, _)| **n > 0)
        .map(|(n, w)| format!("{n} {w}"))
        .collect();
    if parts.is_empty() {
        "0".into()
    } else {
        parts.join(", ")
    }
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "–".into(), |v| v.to_string())
}

impl Summary {
    /// The summary as markdown tables.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# Supervisor summary: graph \"{}\" (prefix \"{}\")\n\nstarted {}, ran {:.1} s, stopped: {}; exit {}\n",
            self.graph,
            self.prefix,
            self.started,
            self.duration_s,
            self.stop_reason,
            opt(self.exit_code)
        );
        let _ = writeln!(
            s,
            "restarts {}, budget violations {}, safe-state orders {}, safe state at the end: {}, degraded: {}\n",
            self.restarts,
            self.violations,
            self.orders,
            if self.safe_state { "yes" } else { "no" },
            if self.degraded.is_empty() {
                "none".into()
            } else {
                self.degraded.join(", ")
            }
        );
        s.push_str("## Processes\n\n| process | kind | role | state | restarts | restart ms | asked cpu/prio | granted cpu/prio/mlock | threads (tid name policy prio cpus) | deadline misses | lateness max µs | rejected inputs |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
        for p in &self.processes {
            let granted = p.granted.as_ref().map_or("–".into(), |g| {
                format!(
                    "{}/{}/{}",
                    g.cpu,
                    g.rt_priority,
                    if g.memory_locked { "yes" } else { "no" }
                )
            });
            let threads: Vec<String> = p
                .threads
                .iter()
                .map(|t| {
                    format!(
                        "{} {} {} {} [{}]",
                        t.tid, t.name, t.policy, t.priority, t.cpus
                    )
                })
                .collect();
            let restart_ms: Vec<String> = p.restart_ms.iter().map(|m| format!("{m:.1}")).collect();
            let rejected: Vec<u64> = p.rejected_inputs.iter().map(|&r| u64::from(r)).collect();
            let _ = writeln!(
                s,
                "| {} | {} | {:?} | {} | {} | {} | {}/{} | {} | {} | {} | {:.0} | {} |",
                p.name,
                p.kind,
                p.role,
                p.state,
                p.restarts,
                if restart_ms.is_empty() {
                    "–".into()
                } else {
                    restart_ms.join(", ")
                },
                opt(p.requested_cpu),
                opt(p.requested_priority),
                granted,
                if threads.is_empty() {
                    "–".into()
                } else {
                    threads.join("; ")
                },
                p.deadline_misses,
                p.lateness_max_us,
                rejected_words(&rejected)
            );
        }
        // Hops that never carried an origin are in summary.json, not in the table.
        for (title, head, rows) in [
            ("Hops", "hop (first message of an origin)", &self.hops),
            ("State ages", "state re-published from", &self.states),
            ("Chains", "chain", &self.chains),
        ] {
            let _ = writeln!(
                s,
                "\n## {title}\n\n| {head} | n | p50 µs | p99 µs | p99.9 µs | max µs | budget µs | misses |\n|---|---|---|---|---|---|---|---|",
            );
            for r in rows.iter().filter(|r| r.count > 0) {
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} |",
                    r.name,
                    r.count,
                    r.p50_us,
                    r.p99_us,
                    r.p999_us,
                    r.max_us,
                    r.budget_us.map_or("–".into(), |b| format!("{b:.0}")),
                    r.misses
                );
            }
        }
        s.push_str("\n## Topics\n\n| topic | messages | refused by the supervisor's read |\n|---|---|---|\n");
        for t in &self.topics {
            let _ = writeln!(
                s,
                "| {} | {} | {} |",
                t.name,
                t.messages,
                rejected_words(&t.rejected)
            );
        }
        s.push_str("\n## Faults\n\n| id | what | process | detail | detected after start ms | detection delay ms | reaction | recovered after ms | restart ms |\n|---|---|---|---|---|---|---|---|---|\n");
        let t0 = self.faults.iter().map(|f| f.at_ns).min().unwrap_or(0);
        for f in &self.faults {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {:.1} | {:.1} | {} | {} | {} |",
                f.id,
                f.what,
                f.process.as_deref().unwrap_or("–"),
                f.detail,
                f.detected_ns.saturating_sub(t0) as f64 / 1e6,
                f.detected_ns.saturating_sub(f.at_ns) as f64 / 1e6,
                f.reaction,
                f.recovered_ns.map_or("–".into(), |r| format!(
                    "{:.1}",
                    r.saturating_sub(f.detected_ns) as f64 / 1e6
                )),
                f.restart_ms.map_or("–".into(), |r| format!("{r:.1}"))
            );
        }
        s
    }
}
