//! `deftgrip-bench`: runs every benchmark of issue 9 and writes `<out>/<YYYY-MM-DD>.md` and
//! `.json`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use perf::bench::{Counts, FRAME_SIZES, Options};

/// Latency benchmarks of deftgrip, each against a baseline measured in the same run.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Smaller counts (a smoke test of every path in seconds).
    #[arg(long)]
    quick: bool,
    /// Folder for the report.
    #[arg(long, default_value = "perf/results")]
    out: PathBuf,
    /// Length of the frame-and-message memory soak of the two benchmark processes, e.g. "10m",
    /// "30 s" (default 10 s, 2 s with --quick). The graph's own processes are measured through
    /// the slip runs.
    #[arg(long)]
    soak: Option<String>,
    /// iceoryx2 isolation prefix (default: bench<pid>).
    #[arg(long)]
    prefix: Option<String>,
    /// Run both processes SCHED_FIFO at this priority (1–99); busy-polling rounds then hold
    /// both CPUs, so do not use it on a machine others are using.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    fifo: Option<i32>,
    /// Priority of section 1's SCHED_FIFO rows: every variant is also measured with both
    /// processes switched to SCHED_FIFO at it, interleaved with the SCHED_OTHER rounds, where
    /// granted (default 84, the slip process's priority in the graphs).
    #[arg(long, default_value_t = 84, value_parser = clap::value_parser!(i32).range(1..=99))]
    fifo_rows: i32,
    /// No SCHED_FIFO rows in section 1.
    #[arg(long)]
    no_fifo_rows: bool,
    /// Length of each slip-response run (§4), e.g. "10m", "300 s" (default 18 min, enough for
    /// 1000 judged slips per configuration at about one a second; 30 s with --quick).
    #[arg(long)]
    slip_run: Option<String>,
    /// Only sections 3 and 4 (vision and slip response).
    #[arg(long)]
    cell_only: bool,
    /// Only section 4 (the slip response).
    #[arg(long)]
    slip_only: bool,
    /// Only sections 1, 2 and 5 (the two-process benchmarks against the machine's limits, and
    /// memory).
    #[arg(long, conflicts_with_all = ["cell_only", "slip_only"])]
    hops_only: bool,
    /// With --slip-only: take sections 1, 2, 3 and 5 from this earlier report's JSON; with
    /// --hops-only, sections 3 and 4; so the report written is whole.
    #[arg(long)]
    keep: Option<PathBuf>,
    /// With --slip-only: measure only this configuration of section 4 (`without` or `with`
    /// vision); with --keep, the other one comes from the earlier report.
    #[arg(long, requires = "slip_only", value_parser = ["without", "with"])]
    slip_config: Option<String>,
    /// Re-render a report from its JSON (recomputing the headline) instead of measuring.
    #[arg(long)]
    render: Option<PathBuf>,
    /// The peer binary (default: deftgrip-bench-peer beside this one).
    #[arg(long)]
    peer: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Some(json) = &args.render {
        let report = match std::fs::read_to_string(json)
            .map_err(|e| e.to_string())
            .and_then(|t| {
                serde_json::from_str::<perf::report::Report>(&t).map_err(|e| e.to_string())
            }) {
            Ok(r) => perf::bench::rerender(r),
            Err(e) => {
                eprintln!("deftgrip-bench: --render {}: {e}", json.display());
                return ExitCode::from(2);
            }
        };
        return match perf::bench::write(&report, &args.out) {
            Ok((md, _)) => {
                println!("{}", report.headline());
                println!("wrote {}", md.display());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("deftgrip-bench: {e:#}");
                ExitCode::FAILURE
            }
        };
    }
    let soak = match args.soak.as_deref().map(perf::bench::parse_soak) {
        Some(Ok(d)) => d,
        Some(Err(e)) => {
            eprintln!("deftgrip-bench: {e}");
            return ExitCode::from(2);
        }
        None if args.quick => std::time::Duration::from_secs(2),
        None => std::time::Duration::from_secs(10),
    };
    let slip_run = match args.slip_run.as_deref().map(perf::bench::parse_soak) {
        Some(Ok(d)) => d,
        Some(Err(e)) => {
            eprintln!("deftgrip-bench: {}", e.replace("--soak", "--slip-run"));
            return ExitCode::from(2);
        }
        None if args.quick => std::time::Duration::from_secs(30),
        None => std::time::Duration::from_secs(18 * 60),
    };
    let prefix = args
        .prefix
        .unwrap_or_else(|| format!("bench{}", std::process::id()));
    let peer = args
        .peer
        .unwrap_or_else(|| runtime::spawn::bin_dir().join("deftgrip-bench-peer"));
    let options = Options {
        counts: if args.quick {
            Counts::QUICK
        } else {
            Counts::FULL
        },
        mode: if args.quick { "quick" } else { "full" }.into(),
        soak,
        prefix,
        peer,
        command: std::env::args().collect::<Vec<_>>().join(" "),
        frame_sizes: FRAME_SIZES.to_vec(),
        frames_only: false,
        fifo: args.fifo,
        fifo_rows: (!args.no_fifo_rows).then_some(args.fifo_rows),
        slip_run,
        vision_frames: if args.quick { 100 } else { 1000 },
        vision_graph: std::time::Duration::from_secs(if args.quick { 5 } else { 20 }),
        cell_only: args.cell_only,
        slip_only: args.slip_only,
        hops_only: args.hops_only,
        slip_config: args.slip_config.as_deref().map(|c| match c {
            "with" => perf::bench::SlipConfig::WithVision,
            _ => perf::bench::SlipConfig::WithoutVision,
        }),
    };
    if args.keep.is_some() && !(args.slip_only || args.hops_only) {
        eprintln!("deftgrip-bench: --keep needs --slip-only or --hops-only");
        return ExitCode::from(2);
    }
    // Read the earlier report before measuring, so a bad path fails at once.
    let earlier = match args.keep.as_ref().map(|p| {
        std::fs::read_to_string(p)
            .map_err(|e| e.to_string())
            .and_then(|t| {
                serde_json::from_str::<perf::report::Report>(&t).map_err(|e| e.to_string())
            })
            .map_err(|e| format!("--keep {}: {e}", p.display()))
    }) {
        Some(Ok(r)) => Some(r),
        Some(Err(e)) => {
            eprintln!("deftgrip-bench: {e}");
            return ExitCode::from(2);
        }
        None => None,
    };
    eprintln!(
        "deftgrip-bench: {} run, soak {:.0} s, report to {}",
        options.mode,
        soak.as_secs_f64(),
        args.out.display()
    );
    let report = match perf::bench::run(&options) {
        Ok(r) => match earlier {
            Some(e) if args.hops_only => perf::bench::keep_cell_sections(r, e),
            Some(e) => perf::bench::keep_sections(r, e),
            None => r,
        },
        Err(e) => {
            eprintln!("deftgrip-bench: {e:#}");
            return ExitCode::FAILURE;
        }
    };
    match perf::bench::write(&report, &args.out) {
        Ok((md, json)) => {
            println!("{}", report.headline());
            println!("wrote {} and {}", md.display(), json.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("deftgrip-bench: {e:#}");
            ExitCode::FAILURE
        }
    }
}
