//! The one process contract: what a graph process is, whichever executor runs it.
//!
//! A process declares its typed params (read and checked from its `[process.params]` table),
//! the ports it reads and writes, and a `step` that turns what waits in its inbox into what it
//! sends, at a time it is given. `step` does no I/O of its own: the executor delivers and
//! sends. Two executors run the contract from the same graph file:
//!
//! - the realtime executor (`runtime::exec`): one OS process per graph entry, iceoryx2 ports,
//!   the periodic or triggered loop of `runtime::cycle`, heartbeats;
//! - the virtual-clock executor (`deftgrip trials`, `deftgrip run --virtual`): every process of
//!   the graph stepped in one OS process on a virtual clock, with [`Mailbox`] as the inbox and
//!   [`Sent`] as the outbox, and the hop delays measured on the realtime graph.
//!
//! The lifecycle follows copper-rs's task (`new` from the config, `process` per release,
//! `stop`): `new` may fail with a located params error; `step` runs per release and must
//! not allocate; `stop` reports.
//!
//! This crate also reads the graph file ([`graph`], [`duration`]) that both executors run. It
//! does no I/O beyond reading that file and opens no shared memory, so a pure logic crate (the
//! slip regulator, the grasp machine) implements the contract without linking iceoryx2; the
//! realtime executor is `runtime::exec`.

#![forbid(unsafe_code)]

pub mod duration;
pub mod graph;
pub mod names;
mod ports;

pub use graph::{ConfigError, Graph, Invalid, ProcessSpec, Release, Validate};
pub use ports::*;

/// What a step tells its loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep going.
    Continue,
    /// Leave the loop (the process is done).
    Stop,
}
