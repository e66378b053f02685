//! `deftgrip-bench-bridge`: what the zenoh bridge costs and delivers, on one machine.
//!
//! The slip-response graph with vision (`perf/graphs/slip-disturb-vision.toml`: the camera at
//! 30 fps, the tactile slip path, pulls on the held object) runs alternately without and with
//! a `bridge` process appended, in rounds, so both configurations see the same machine. This
//! process is the station: a zenoh router on 127.0.0.1 and a client subscribed to the bridged
//! topics, on the same CLOCK_MONOTONIC as the cell, so a latency is exact:
//!
//! - **cell → remote subscriber**: the message's publish stamp → the station's receipt, for a
//!   tactile sample and for a camera frame (a frame's includes the JPEG encoding); beside it,
//!   a **local reference**: an iceoryx2 subscriber in this process polled at the bridge's own
//!   period (`period_ms`, 5 ms), on the same topics in the same run;
//! - **the bridge's CPU use** (`/proc/<pid>/stat`, all its threads, zenoh's included), % of
//!   one core;
//! - **the slip response** (slip onset in the world's truth → corrective grip applied) of both
//!   configurations, judged by the same analysis as `deftgrip-bench` §4.
//!
//! Writes `<out>/bridge-<YYYY-MM-DD>.md` and `.json`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bridge::keys::{self, Key};
use bridge::wire;
use clap::Parser;
use perf::cell::{SlipRun, graphs_dir, slip_run};
use runtime::spawn::cpu_ticks;
use runtime::stats::{Latency, Percentiles};
use runtime::{FrameInput, Input, Node, monotonic_ns};
use serde::Serialize;
use shm_types::TactileSample;
use shm_types::service::{self, Topic};
use zenoh::Wait;

/// The bridge's cost and latency against the configuration without it.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Rounds of (without, with) the bridge.
    #[arg(long, default_value_t = 2)]
    rounds: u32,
    /// Length of each run, seconds.
    #[arg(long, default_value_t = 120)]
    seconds: u64,
    /// One round of 30 s (a smoke test).
    #[arg(long)]
    quick: bool,
    /// Folder for the report.
    #[arg(long, default_value = "perf/results")]
    out: PathBuf,
}

/// Cell clock → station receipt, per topic, and the local reference.
#[derive(Debug, Default, Serialize)]
struct Delivery {
    tactile_remote: Percentiles,
    frame_remote: Percentiles,
    tactile_local: Percentiles,
    frame_local: Percentiles,
    /// Sequence gaps the station saw in tactile samples (messages lost on the way).
    tactile_gaps: u64,
    /// Bytes of the frames received, mean.
    frame_bytes_mean: f64,
}

#[derive(Debug, Serialize)]
struct Round {
    without: SlipRun,
    with: SlipRun,
    delivery: Delivery,
    /// CPU time of the bridge over its run ÷ wall time, % of one core.
    bridge_cpu_percent: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    date: String,
    machine: String,
    command: String,
    graph: String,
    seconds_per_run: u64,
    rounds: Vec<Round>,
}

/// The graph with a bridge appended, written into `dir` (as text after the file's own, so
/// the file reads as written).
fn bridged(base: &Path, dir: &Path, endpoint: &str) -> Result<PathBuf, String> {
    let mut text = std::fs::read_to_string(base).map_err(|e| format!("{}: {e}", base.display()))?;
    let inputs = [
        "tactile/sample",
        "slip/state",
        "grasp/grip_command",
        "grasp/phase",
        "actuator/state",
        "world/truth",
        "vision/indexes",
        "camera/frame",
    ];
    text.push_str("\n[[process]]\nname = \"bridge\"\nkind = \"bridge\"\n");
    for i in inputs {
        text.push_str(&format!("[[process.input]]\nservice = \"{i}\"\n"));
    }
    text.push_str(&format!(
        "[process.params]\ncell = \"bench\"\nmode = \"peer\"\nconnect = [\"{endpoint}\"]\n"
    ));
    let path = dir.join("slip-disturb-vision-bridged.toml");
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}

/// The pid of the bridge process of `graph`.
fn bridge_pid(graph: &Path) -> Option<u32> {
    let want = graph.display().to_string();
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u32 = e.file_name().to_string_lossy().parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        (cmd.contains("deftgrip-bridge") && cmd.contains(&want)).then_some(pid)
    })
}

/// The local reference: an iceoryx2 subscriber in this process polled at the
/// bridge's period, on its own thread, until `stop`. Returns (tactile, frame) latencies.
fn local_reference(prefix: &str, stop: &AtomicBool) -> (Percentiles, Percentiles) {
    let period = Duration::from_millis(bridge::BridgeParams::default().period_ms);
    let (mut tactile, mut frames) = (Latency::new(), Latency::new());
    let mut ports: Option<(Node, Input<TactileSample>, FrameInput)> = None;
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        next += period;
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        if ports.is_none()
            && let Ok(n) = Node::open(prefix, "bench-local", 900)
        {
            let topics: [Topic; 2] = [service::TACTILE_SAMPLE, service::CAMERA_FRAME];
            if let (Ok(t), Ok(f)) = (
                Input::new(&n, topics[0], None),
                FrameInput::new(&n, topics[1], None),
            ) {
                ports = Some((n, t, f));
            }
        }
        let Some((_, t, f)) = &mut ports else {
            continue;
        };
        let now = monotonic_ns();
        while let Ok(Some(s)) = t.receive(now) {
            tactile.record(now.saturating_sub(s.stamp.publish_ns));
        }
        if let Ok(Some(frame)) = f.latest(now) {
            frames.record(now.saturating_sub(frame.user_header().stamp.publish_ns));
        }
    }
    (tactile.percentiles(), frames.percentiles())
}

/// Watches the run of `graph` from the station until `stop`.
fn watch(
    session: &zenoh::Session,
    graph: &Path,
    stop: &AtomicBool,
) -> Result<(Delivery, Option<f64>), String> {
    let sub = session
        .declare_subscriber(keys::all_topics(Some("bench")))
        .with(zenoh::handlers::FifoChannel::new(1 << 16))
        .wait()
        .map_err(|e| format!("subscribing: {e}"))?;
    let mut tactile_remote = Latency::new();
    let mut frame_remote = Latency::new();
    let mut last_seq: Option<(u32, u64)> = None;
    let mut gaps = 0u64;
    let (mut frame_bytes, mut frames) = (0u64, 0u64);
    let mut cpu: Option<(u32, u64, Instant)> = None;
    let mut cpu_last: Option<(u64, Instant)> = None;
    let mut next_cpu = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        while let Ok(Some(sample)) = sub.try_recv() {
            let now = monotonic_ns();
            let Some(Key::Topic { topic, .. }) = keys::parse(sample.key_expr().as_str()) else {
                continue;
            };
            let Ok(meta) = wire::read_meta(sample.attachment().map(|a| a.to_bytes()).as_deref())
            else {
                continue;
            };
            let latency = now.saturating_sub(meta.stamp.publish_ns);
            if topic == service::TACTILE_SAMPLE.name {
                tactile_remote.record(latency);
                let (src, seq) = (meta.stamp.epoch, meta.stamp.seq);
                if let Some((s, last)) = last_seq
                    && s == src
                {
                    gaps += seq.saturating_sub(last + 1);
                }
                last_seq = Some((src, seq));
            } else if topic == service::CAMERA_FRAME.name {
                frame_remote.record(latency);
                frame_bytes += sample.payload().len() as u64;
                frames += 1;
            }
        }
        if Instant::now() >= next_cpu {
            next_cpu += Duration::from_millis(500);
            match cpu {
                None => {
                    cpu = bridge_pid(graph)
                        .and_then(|pid| cpu_ticks(pid).map(|t| (pid, t, Instant::now())));
                }
                Some((pid, _, _)) => {
                    if let Some(t) = cpu_ticks(pid) {
                        cpu_last = Some((t, Instant::now()));
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let cpu_percent = match (cpu, cpu_last) {
        (Some((_, t0, i0)), Some((t1, i1))) if i1 > i0 => {
            // /proc's ticks are USER_HZ = 100 a second.
            Some(100.0 * (t1.saturating_sub(t0) as f64 / 100.0) / (i1 - i0).as_secs_f64())
        }
        _ => None,
    };
    Ok((
        Delivery {
            tactile_remote: tactile_remote.percentiles(),
            frame_remote: frame_remote.percentiles(),
            tactile_local: Percentiles::default(),
            frame_local: Percentiles::default(),
            tactile_gaps: gaps,
            frame_bytes_mean: frame_bytes as f64 / frames.max(1) as f64,
        },
        cpu_percent,
    ))
}

fn ms(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1e6)
}

fn row(md: &mut String, what: &str, p: &Percentiles) {
    md.push_str(&format!(
        "| {what} | {} | {} | {} | {} | {} |\n",
        p.count,
        ms(p.p50_ns),
        ms(p.p99_ns),
        ms(p.p999_ns),
        ms(p.max_ns)
    ));
}

fn markdown(r: &Report) -> String {
    let mut md = format!(
        "# deftgrip-bench-bridge — {}\n\nMachine: {}.\nCommand: `{}`.\nGraph: `{}` with and without a `bridge` process (peer, to a zenoh router on 127.0.0.1 in the bench process; frames JPEG at 5 Hz), {} s per run, the configurations alternated.\n",
        r.date, r.machine, r.command, r.graph, r.seconds_per_run
    );
    for (i, round) in r.rounds.iter().enumerate() {
        let d = &round.delivery;
        md.push_str(&format!(
            "\n## Round {}\n\n### Cell → remote subscriber (publish stamp → station receipt, ms)\n\n| path | n | p50 | p99 | p99.9 | max |\n|---|---:|---:|---:|---:|---:|\n",
            i + 1
        ));
        row(
            &mut md,
            "tactile sample, through the bridge and router",
            &d.tactile_remote,
        );
        row(
            &mut md,
            "tactile sample, local reference: iceoryx2 subscriber polled every 5 ms",
            &d.tactile_local,
        );
        row(
            &mut md,
            "camera frame (JPEG encoded on the way), through the bridge and router",
            &d.frame_remote,
        );
        row(
            &mut md,
            "camera frame, local reference: iceoryx2 subscriber polled every 5 ms",
            &d.frame_local,
        );
        md.push_str(&format!(
            "\nTactile samples lost on the way (sequence gaps): {}. Frames: {:.1} kB each on the wire. Bridge CPU: {}.\n",
            d.tactile_gaps,
            d.frame_bytes_mean / 1e3,
            round
                .bridge_cpu_percent
                .map_or_else(|| "not measured".to_string(), |c| format!("{c:.1} % of one core"))
        ));
        md.push_str("\n### Slip response (onset in the world's truth → corrective grip applied, ms)\n\n| bridge | slips judged | corrected | uncorrected | p50 | p99 | p99.9 | max | capture → applied p99 |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        for (label, s) in [("off", &round.without), ("on", &round.with)] {
            md.push_str(&format!(
                "| {label} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                s.slips,
                s.corrected,
                s.uncorrected,
                ms(s.onset_to_applied.p50_ns),
                ms(s.onset_to_applied.p99_ns),
                ms(s.onset_to_applied.p999_ns),
                ms(s.onset_to_applied.max_ns),
                ms(s.capture_to_applied.p99_ns),
            ));
        }
    }
    md.push_str("\nReading: the local reference reads the same topics from shared memory on this machine, polled as often as the bridge polls (`period_ms` = 5), by a sleep-paced thread of the bench process; the remote rows add the bridge's copy, the JSON attachment, zenoh and the router on loopback. The two poll on unrelated phases, so their p50s may differ by up to a poll period either way: compare the tails. A frame's remote latency includes its JPEG encoding on the bridge. The bridge runs SCHED_OTHER and unpinned, below every process of the slip path; the slip response with it on and off is the same graph in the same run.\n");
    md
}

fn run(args: &Args) -> Result<PathBuf, String> {
    let (rounds, seconds) = if args.quick {
        (1, 30)
    } else {
        (args.rounds.max(1), args.seconds.max(10))
    };
    let port = perf::zlink::free_tcp_port().map_err(|e| format!("{e:#}"))?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = bridge::session::config(&bridge::session::Options {
        mode: bridge::Mode::Peer,
        connect: &[],
        listen: std::slice::from_ref(&endpoint),
        scouting: false,
        file: None,
    })?;
    router
        .insert_json5("mode", "\"router\"")
        .map_err(|e| e.to_string())?;
    let router = zenoh::open(router)
        .wait()
        .map_err(|e| format!("router: {e}"))?;
    let station = zenoh::open(bridge::session::station(&endpoint)?)
        .wait()
        .map_err(|e| format!("station: {e}"))?;
    let base = graphs_dir().join("slip-disturb-vision.toml");
    let dir = tempfile_dir()?;
    let with_bridge = bridged(&base, &dir, &endpoint)?;
    let prefix = runtime::graph::Graph::load(&with_bridge)
        .map_err(|e| e.to_string())?
        .prefix;
    let mut out = Vec::new();
    for r in 0..rounds {
        eprintln!("round {}/{rounds}: without the bridge, {seconds} s", r + 1);
        let without = slip_run(&base, "without the bridge", Duration::from_secs(seconds))
            .map_err(|e| format!("{e:#}"))?;
        eprintln!("round {}/{rounds}: with the bridge, {seconds} s", r + 1);
        let stop = Arc::new(AtomicBool::new(false));
        let (with, watched, floors) = std::thread::scope(|s| {
            let watcher = s.spawn(|| watch(&station, &with_bridge, &stop));
            let floors = s.spawn(|| local_reference(&prefix, &stop));
            let run = slip_run(
                &with_bridge,
                "with the bridge",
                Duration::from_secs(seconds),
            );
            stop.store(true, Ordering::Relaxed);
            (run, watcher.join(), floors.join())
        });
        let with = with.map_err(|e| format!("{e:#}"))?;
        let (mut delivery, cpu) =
            watched.map_err(|_| "the station thread panicked".to_string())??;
        (delivery.tactile_local, delivery.frame_local) =
            floors.map_err(|_| "the local reference thread panicked".to_string())?;
        out.push(Round {
            without,
            with,
            delivery,
            bridge_cpu_percent: cpu,
        });
    }
    let _ = station.close().wait();
    let _ = router.close().wait();
    let _ = std::fs::remove_dir_all(&dir);
    let report = Report {
        date: perf::machine::today(),
        machine: perf::machine::Machine::probe().summary(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
        graph: base.display().to_string(),
        seconds_per_run: seconds,
        rounds: out,
    };
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let stem = args.out.join(format!("bridge-{}", report.date));
    let md = markdown(&report);
    let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
    for (ext, text) in [("md", &md), ("json", &json)] {
        let p = stem.with_extension(ext);
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    println!("{md}");
    Ok(stem.with_extension("md"))
}

/// A private folder for the bridged graph.
fn tempfile_dir() -> Result<PathBuf, String> {
    let d = std::env::temp_dir().join(format!("deftgrip-bench-bridge-{}", std::process::id()));
    std::fs::create_dir_all(&d).map_err(|e| format!("{}: {e}", d.display()))?;
    Ok(d)
}

fn main() -> ExitCode {
    runtime::process::init_logging_with("warn,zenoh=error");
    match run(&Args::parse()) {
        Ok(p) => {
            println!("wrote {}", p.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("deftgrip-bench-bridge: {e}");
            ExitCode::FAILURE
        }
    }
}
