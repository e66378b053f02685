//! What every deftgrip process shares (DESIGN §1): opening the node under the graph's isolation
//! prefix ([`node`]), typed publisher/subscriber + event pairs ([`port`]), input checks
//! ([`check`]), the periodic and trigger loops with deadlines ([`cycle`]), heartbeats from inside
//! the loop ([`liveness`]), CPU pinning, SCHED_FIFO and mlockall with a report of what was
//! granted ([`rt`]), the graph file and config loading ([`graph`]), starting processes
//! ([`spawn`]), and each user's own iceoryx2 folder and file names ([`per_user`]). Termination
//! signals are handled by iceoryx2's WaitSet, which returns from every loop on SIGINT/SIGTERM.

#![allow(unsafe_code)] // libc calls (clock, scheduler, kill) and the frame loan; each has a SAFETY note.

pub mod admission;
pub mod check;
pub mod clock;
pub mod ctl;
pub mod cycle;
pub mod error;
pub mod exec;
pub mod liveness;
pub mod node;
pub mod per_user;
pub mod port;
pub mod process;
pub mod rt;
pub mod spawn;
pub mod stats;

/// The process contract and the graph file (the `deftgrip-contract` crate), re-exported:
/// `runtime::contract::Process`, `runtime::graph::Graph`.
pub use ::contract;
pub use ::contract::{duration, graph};
pub use admission::Admission;
pub use check::{InputCheck, InputCounts};
pub use clock::monotonic_ns;
pub use cycle::{Exit, Flow, LoopStats, Tick, run_periodic, run_triggered};
pub use error::{LoopError, NodeError, OpenError, ReceiveError, RuntimeError, SendError};
pub use graph::{ConfigError, Graph, Invalid, ProcessSpec, Release, Validate};
pub use node::Node;
pub use port::{FrameInput, FrameOutput, Input, Output};
