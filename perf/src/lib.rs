//! Latency benchmarks of deftgrip (issue 9), each against a baseline measured side by side in
//! the same run, with HdrHistogram percentiles p50/p99/p99.9/p99.99/max.
//!
//! - [`bench`] drives the two-process benchmarks from the main process (`deftgrip-bench`):
//!   small messages over iceoryx2 busy-polling, iceoryx2 with WaitSet wake-ups and a Unix
//!   socket and zenoh on loopback ([`zlink`]), beside the machine's own limits — a futex wake-up and a polled cache line on a raw
//!   shared page ([`raw`]) — (§1); frames of 64 KiB, 1 MiB and 1280×1024×3 as an iceoryx2 loan, as a copy into
//!   the loan (control), over a Unix socket and as a plain memcpy (§2); memory (§5).
//! - [`peer`] is the other process (`deftgrip-bench-peer`), pinned to the other core.
//! - [`cell`] runs the graphs of `perf/graphs/`: vision per stage in one process and inside the
//!   world + camera + vision graph (§3), and the slip response of the hold-and-disturb graph on
//!   the simulated cell, without and with vision loading the other core (§4).
//! - [`report`] holds every figure with the machine, command and date (§6) and renders it as
//!   Markdown.
//!
//! Every latency is one-way, from the sender's CLOCK_MONOTONIC just before sending to the
//! receiver's clock just after the message passed its checks; the receiver returns its receive
//! time in the echo's `origin_ns`. Timing goals are shown in the report, never asserted.

#![deny(unsafe_code)]

pub mod bench;
pub mod cell;
pub mod link;
pub mod machine;
pub mod memory;
pub mod peer;
pub mod protocol;
// The one module with unsafe code: mmap(2) and futex(2) for the machine's own limit.
#[allow(unsafe_code)]
pub mod raw;
pub mod report;
pub mod zlink;
