//! What every deftgrip process shares (DESIGN §1): opening the node under the graph's isolation
//! prefix ([`node`]), typed publisher/subscriber + event pairs ([`port`]), input checks
//! ([`check`]), the periodic and trigger loops with deadlines ([`cycle`]), heartbeats from inside
//! the loop ([`liveness`]), CPU pinning, SCHED_FIFO and mlockall with a report of what was
//! granted ([`rt`]), the graph file and config loading ([`graph`]), and starting processes
//! ([`spawn`]). Termination signals are handled by iceoryx2's WaitSet, which returns from every
//! loop on SIGINT/SIGTERM.

#![allow(unsafe_code)] // libc calls (clock, scheduler, kill) and the frame loan; each has a SAFETY note.

pub mod check;
pub mod clock;
pub mod contract;
pub mod cycle;
pub mod duration;
pub mod exec;
pub mod graph;
pub mod liveness;
pub mod node;
pub mod port;
pub mod process;
pub mod rt;
pub mod spawn;
pub mod stats;

pub use check::{InputCheck, InputCounts};
pub use clock::monotonic_ns;
pub use cycle::{Exit, Flow, LoopStats, Tick, run_periodic, run_triggered};
pub use graph::{ConfigError, Graph, Invalid, ProcessSpec, Release, Validate};
pub use node::Node;
pub use port::{FrameInput, FrameOutput, Input, Output};

/// Errors of the runtime. Built at start-up or on failure, never on a hot path's success.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// A graph or config file is wrong.
    #[error("{0}")]
    Config(#[from] ConfigError),
    /// The iceoryx2 node could not be opened or listed.
    #[error("node: {0}")]
    Node(String),
    /// A service could not be opened, or a port failed.
    #[error("service {service}: {what}")]
    Service {
        /// The service.
        service: String,
        /// What failed.
        what: String,
    },
    /// A WaitSet failed.
    #[error("loop: {0}")]
    Loop(String),
    /// A realtime request was refused and the graph requires it.
    #[error("realtime requests refused and the graph says require_rt = true: {0}")]
    Realtime(String),
    /// A process could not be started.
    #[error("{0}")]
    Spawn(String),
    /// Anything else a process reports.
    #[error("{0}")]
    Other(String),
}
