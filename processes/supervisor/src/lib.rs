//! The supervisor of a deftgrip graph (DESIGN §4, §5). It consumes every topic of the graph
//! read-only (message stamps, frame headers only), every process's heartbeats and health
//! reports, the OS's child exits and iceoryx2's node list; it publishes `BudgetViolation` on
//! `supervisor/violation` and `SafetyOrder` on `supervisor/order` (HOLD, freeze the arm,
//! resume), writes the event log and the run summary.
//!
//! - [`plan`]: what it makes of the graph file (processes, binaries, roles, hops, chains).
//! - [`supervisor`]: the logic, `Supervisor::step(observations, clock) -> actions`, no I/O,
//!   tested on a [`clock::FakeClock`].
//! - [`latency`]: HdrHistograms per hop and chain from the stamps.
//! - [`event`], [`summary`]: the event log lines and the shutdown summary.
//! - [`plausible`]: the range checks the supervisor applies to what it reads.
//!
//! `src/main.rs` wires it: spawning in a separate process group with files for output, the
//! iceoryx2 ports, signals, the run folder, the shared-memory permission check.

#![forbid(unsafe_code)]

pub mod clock;
pub mod ctl_server;
pub mod event;
pub mod latency;
pub mod plan;
pub mod plausible;
pub mod summary;
pub mod supervisor;

pub use clock::{Clock, FakeClock, SystemClock};
pub use plan::{Plan, Role, Settings};
pub use supervisor::{Action, CLEANUP_LIMIT, Observation, Supervisor};
