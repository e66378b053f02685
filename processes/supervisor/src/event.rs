//! The event log: one JSON object per line in `events.jsonl` of the run folder. A fault line
//! says what happened, when it happened and was detected (CLOCK_MONOTONIC nanoseconds, plus the
//! wall time of detection for humans) and the reaction; a later `recovered` line names the
//! fault by id and says when it was over and, for a restart, how long it took.

use serde::Serialize;

/// What kind of line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// Something went wrong.
    Fault,
    /// A fault is over.
    Recovered,
    /// A budget or deadline was broken.
    Violation,
    /// A safe-state order was sent.
    Order,
    /// A security check failed.
    Security,
    /// Start, stop, attach, clean-up.
    Info,
    /// A decision of the grasp's grip-force policy (`grasp/decision`).
    Grip,
    /// A command of `deftgrip ctl`, accepted or refused.
    Operator,
}

/// One line of the event log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    /// Number of the line, from 1.
    pub id: u64,
    /// Kind.
    pub kind: EventKind,
    /// Short tag: `died`, `hung`, `stalled`, `chain_budget`, `deadline`, `rejected_inputs`, …
    pub what: String,
    /// Process concerned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub process: Option<String>,
    /// Details in words.
    pub detail: String,
    /// When it happened (best estimate), CLOCK_MONOTONIC ns.
    pub at_ns: u64,
    /// When the supervisor saw it, CLOCK_MONOTONIC ns.
    pub detected_ns: u64,
    /// Wall time of detection, UTC.
    pub detected_wall: String,
    /// What the supervisor did.
    pub reaction: String,
    /// For `recovered`: the fault's id.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<u64>,
    /// For `recovered`: when the fault was over, CLOCK_MONOTONIC ns.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recovered_ns: Option<u64>,
    /// For a recovered restart: kill (or death) to the first heartbeat of the new instance, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub restart_ms: Option<f64>,
}

/// A fault with its outcome, for the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultRecord {
    /// Id of the fault line.
    pub id: u64,
    /// Tag.
    pub what: String,
    /// Process concerned.
    pub process: Option<String>,
    /// Details.
    pub detail: String,
    /// When it happened, ns.
    pub at_ns: u64,
    /// When it was detected, ns.
    pub detected_ns: u64,
    /// Reaction.
    pub reaction: String,
    /// When it was over, ns.
    pub recovered_ns: Option<u64>,
    /// Restart time, ms.
    pub restart_ms: Option<f64>,
}
