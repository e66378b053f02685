//! `deftgrip-bench-peer`: the receiving process of `deftgrip-bench`, started by it.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

/// The peer of `deftgrip-bench`; not meant to be started by hand.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 isolation prefix of the benchmark.
    #[arg(long)]
    prefix: String,
    /// Unix socket the benchmark listens on.
    #[arg(long)]
    socket: PathBuf,
    /// CPU to pin to.
    #[arg(long)]
    cpu: Option<usize>,
    /// SCHED_FIFO priority to request.
    #[arg(long)]
    priority: Option<i32>,
    /// Largest frame payload, bytes.
    #[arg(long, default_value_t = perf::link::FRAME_MAX_BYTES)]
    max_frame_bytes: usize,
    /// The raw shared page the benchmark created.
    #[arg(long)]
    raw: PathBuf,
    /// The zenoh endpoint the benchmark listens on.
    #[arg(long)]
    zenoh: String,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let peer = perf::peer::PeerArgs {
        prefix: args.prefix,
        cpu: args.cpu,
        priority: args.priority,
        socket: args.socket,
        max_frame_bytes: args.max_frame_bytes,
        raw: args.raw,
        zenoh: args.zenoh,
    };
    match perf::peer::run(&peer) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("deftgrip-bench-peer: {e:#}");
            ExitCode::FAILURE
        }
    }
}
