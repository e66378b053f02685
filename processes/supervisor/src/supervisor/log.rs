//! The event log and the run summary.

use super::*;

impl Supervisor {
    /// One line for a grip-force decision: which channel, which evidence, old and new grip,
    /// the window.
    pub(super) fn grip_decision(&mut self, d: &shm_types::GripDecision, now: u64, wall: u64) {
        use shm_types::{DecisionChannel, DecisionKind};
        let kind = DecisionKind::try_from(d.kind).map_or("unknown", |k| k.name());
        let channel = DecisionChannel::try_from(d.channel)
            .map_or("unknown", |c| c.name())
            .to_lowercase();
        let process = self
            .plan
            .by_id(d.stamp.source)
            .map(|i| self.plan.processes[i].name.clone());
        let evidence = match DecisionChannel::try_from(d.channel) {
            Ok(DecisionChannel::Tactile) => format!("β {:.3} (H {:.3})", d.evidence, d.threshold),
            Ok(DecisionChannel::Vision) => {
                format!("value {:.2} (threshold {:.2})", d.evidence, d.threshold)
            }
            Ok(DecisionChannel::Path) => format!("the path's margin ×{:.2}", d.evidence),
            // The policy reports a servo that stalled at contact as the largest stiffness.
            _ if d.stiffness_n_rad >= f32::MAX => format!(
                "closing stopped at {:.2} N, the servo stalled at contact",
                d.evidence
            ),
            _ => format!(
                "closing stopped at {:.2} N, contact stiffness {:.0} N/rad",
                d.evidence, d.stiffness_n_rad
            ),
        };
        let reaction = match DecisionKind::try_from(d.kind) {
            Ok(DecisionKind::Unholdable) => "object put back".to_string(),
            Ok(DecisionKind::Fused) => "covered by the raise in progress".to_string(),
            _ => String::new(),
        };
        self.log(
            EventKind::Grip,
            &kind.to_lowercase(),
            process,
            format!(
                "pick {}: {channel}, {evidence}: grip {:.2} → {:.2} N, window {:.2}–{:.2} N",
                d.attempt, d.from_n, d.to_n, d.floor_n, d.ceiling_n
            ),
            d.stamp.origin_ns,
            now,
            wall,
            reaction,
        );
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn log(
        &mut self,
        kind: EventKind,
        what: &str,
        process: Option<String>,
        detail: String,
        at: u64,
        now: u64,
        wall: u64,
        reaction: String,
    ) -> u64 {
        let id = self.next_event;
        self.next_event += 1;
        if matches!(kind, EventKind::Fault | EventKind::Security) {
            self.faults.push(FaultRecord {
                id,
                what: what.into(),
                process: process.clone(),
                detail: detail.clone(),
                at_ns: at,
                detected_ns: now,
                reaction: reaction.clone(),
                recovered_ns: None,
                restart_ms: None,
            });
        }
        self.out.push(Action::Log(Event {
            id,
            kind,
            what: what.into(),
            process,
            detail,
            at_ns: at,
            detected_ns: now,
            detected_wall: iso_utc(wall),
            reaction,
            fault: None,
            recovered_ns: None,
            restart_ms: None,
        }));
        id
    }

    /// The run's event log file cannot be written: a fault (`events_log`), in the next step's
    /// actions and in the summary. Supervision goes on; the log's lines are dropped and counted
    /// until it works again. Returns the fault's id.
    pub fn events_log_failed(&mut self, error: &str, clock: &dyn Clock) -> u64 {
        let (now, wall) = (clock.monotonic_ns(), clock.wall_ns());
        self.log(
            EventKind::Fault,
            "events_log",
            None,
            format!("the event log cannot be written: {error}"),
            now,
            now,
            wall,
            "lines dropped and counted, the file tried again every second; supervision goes on"
                .into(),
        )
    }

    /// The event log works again after fault `fault`, having lost `dropped` lines.
    pub fn events_log_resumed(&mut self, fault: u64, dropped: u64, clock: &dyn Clock) {
        let (now, wall) = (clock.monotonic_ns(), clock.wall_ns());
        self.recovered(
            fault,
            None,
            format!("the event log is written again; {dropped} lines were dropped"),
            now,
            now,
            wall,
            None,
        );
    }

    /// Replaces the details of fault `fault` (the event log's final counts at the end of the
    /// run, for the summary).
    pub fn set_fault_detail(&mut self, fault: u64, detail: String) {
        if let Some(f) = self.faults.iter_mut().find(|f| f.id == fault) {
            f.detail = detail;
        }
    }

    /// The summary of the run so far.
    pub fn summary(&self, clock: &dyn Clock) -> crate::summary::Summary {
        use crate::summary::{Grant, ProcessReport, Summary, TopicReport};
        let now = clock.monotonic_ns();
        let processes = self
            .plan
            .processes
            .iter()
            .zip(&self.procs)
            .map(|(pp, p)| ProcessReport {
                name: pp.name.clone(),
                kind: pp.kind.clone(),
                role: pp.role,
                state: state_name(p.state).into(),
                pid: p.pid,
                restarts: p.restarts,
                restart_ms: p.restart_ms.clone(),
                heartbeats: p.heartbeats,
                deadline_misses: p.deadline_misses,
                lateness_max_us: p.health.map_or(0.0, |h| h.lateness_max_ns as f64 / 1e3),
                rejected_inputs: p.health.map_or([0; RejectReason::COUNT], |h| h.rejected),
                requested_cpu: pp.cpu,
                requested_priority: pp.priority,
                granted: p.health.map(|h| Grant {
                    cpu: h.cpu,
                    rt_priority: h.rt_priority,
                    memory_locked: h.rt_flags & 1 == 1,
                }),
                threads: p.threads.clone(),
            })
            .collect();
        Summary {
            graph: self.plan.graph.clone(),
            prefix: self.plan.prefix.clone(),
            started: self.started_wall.clone(),
            duration_s: now.saturating_sub(self.started_ns) as f64 / 1e9,
            stop_reason: self.stop_reason.clone(),
            exit_code: self.done(),
            processes,
            hops: self.latencies.hops(),
            states: self.latencies.states(),
            chains: self.latencies.chains(),
            topics: self
                .plan
                .topics
                .iter()
                .zip(&self.topics)
                .map(|(t, s)| TopicReport {
                    name: t.name.to_string(),
                    messages: s.messages,
                    rejected: s.rejected,
                })
                .collect(),
            faults: self.faults.clone(),
            restarts: self.procs.iter().map(|p| p.restarts).sum(),
            violations: self.violations_sent,
            orders: self.orders_sent,
            safe_state: self.safe_state(),
            degraded: self
                .degraded
                .iter()
                .map(|&i| self.plan.processes[i].name.clone())
                .collect(),
        }
    }
}
