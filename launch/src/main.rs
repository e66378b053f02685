//! The `deftgrip` command line: `run`, `check`, and the commands later parts add.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use runtime::graph::Graph;
use runtime::spawn::{Children, bin_dir};

mod console;
mod ctl;
mod delays;
mod echo;
mod fleet;
mod install;
mod job;
mod lockstep;
mod params_check;
mod plot;
mod record;
mod remote;
mod repeat;
mod replay;
mod report;
mod smoke_report;
mod stamps;
mod top;
mod trials;
mod virtual_run;
mod vision_offline;

/// deftgrip — a realtime grasp controller for fragile food.
#[derive(Debug, Parser)]
#[command(name = "deftgrip", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a graph: start its processes, show what flowed, stop them.
    Run {
        /// Graph file.
        #[arg(long, default_value = "launch/graphs/sim-cell.toml")]
        graph: PathBuf,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 300)]
        timeout_s: u64,
        /// Folder for the run's summary and plots (default: runs/<date-time>-<graph name>).
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// World seed (placement, friction and sensor noise; pick k uses seed + k). Default: the
        /// graph's.
        #[arg(long)]
        seed: Option<u64>,
        /// Run the graph on the virtual-clock executor: every process in this one, stepped on a
        /// virtual clock with the graph's periods and its measured hop delays, faster than real
        /// time and deterministic for the seed.
        #[arg(long = "virtual")]
        virtual_clock: bool,
        /// Run the job this many times, with seeds S, S+1, … (S from --seed, default 1), each
        /// in `seed-<s>/` of the run folder, and print one table over all picks.
        #[arg(long, default_value_t = 1)]
        repeat: u32,
        /// Run the simulated cell's arm through a real controller protocol (`mg400` or `ur`):
        /// the arm process drives a fake controller over TCP on 127.0.0.1, which drives the
        /// world's arm (realtime executor only).
        #[arg(long, value_parser = ["mg400", "ur"])]
        arm_protocol: Option<String>,
    },
    /// The operator's commands for a running graph (status, pause, resume, place, stop, release-power), answered by its supervisor
    Ctl(ctl::CtlArgs),
    /// Print the messages of one service of a running graph (or, with --zenoh, of the cells
    /// a station reaches through their bridges).
    Echo {
        /// Service, e.g. tactile/sample.
        service: String,
        /// Graph file (for its prefix).
        #[arg(long, default_value = "launch/graphs/sim-cell.toml")]
        graph: PathBuf,
        /// Read the service from the cells' zenoh bridges through this router (or listening
        /// bridge), e.g. tcp/10.0.0.5:7447.
        #[arg(long)]
        zenoh: Option<String>,
        /// Only this cell (with --zenoh).
        #[arg(long)]
        cell: Option<String>,
        /// Messages to print.
        #[arg(long, default_value_t = 10)]
        count: u64,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 5)]
        timeout_s: u64,
    },
    /// Validate graph files and print precise errors.
    Check {
        /// Graph files.
        #[arg(required = true)]
        graphs: Vec<PathBuf>,
    },
    /// Reproduce a paper's result tables on the lock-stepped simulated cell.
    Trials(trials::TrialsArgs),
    /// Run paper 000's vision indexes over a video file or image folder: per-frame CSV and
    /// JSON plus overlay images, for tuning the HSV thresholds of your own hand and food.
    Vision(vision_offline::OfflineArgs),
    /// Watch a running graph live: processes, topic rates, latency against the budgets,
    /// phase and grip force, recent faults (q quits).
    Top(top::TopArgs),
    /// Plots (forces, β and F_G, IfG1–IfG4, phases, latency histograms) and report.md of a
    /// run folder.
    Report(report::ReportArgs),
    /// Re-run the slip regulator and vision over a recording (MCAP files of the recorder) and
    /// compare the new outputs with the recorded ones.
    Replay(replay::ReplayArgs),
    /// Fit a graph's hop-delay model (`<graph>.delays.toml`, used by the virtual-clock
    /// executor) from the recording of a realtime run of it.
    Delays(delays::DelaysArgs),
    /// Install a systemd unit that starts the graph's supervisor at boot as the cell's user,
    /// and udev rules for the USB serial adapters (--dry-run prints them).
    Install(install::InstallArgs),
    /// A station's view of every cell its zenoh router reaches: phase, picks placed / failed /
    /// damaged, faults, budget state, last seen.
    Fleet(fleet::FleetArgs),
    /// Record what the cells' zenoh bridges publish: one MCAP session per cell, readable by
    /// `deftgrip replay`.
    Record(record::RecordArgs),
    /// A zenoh router for the cells' bridges and the stations to meet at (what zenohd is,
    /// without plugins), until SIGINT or SIGTERM.
    Router(remote::RouterArgs),
}

/// The command line's log filter when `RUST_LOG` is not set: the contract processes the
/// virtual-clock executor steps in this process log each phase and lift at `info`, which the
/// realtime processes write to their own logs; here they would bury the report.
const LOG_FILTER: &str = "info,world::process=warn,camera::process=warn,vision::process=warn,\
tactile::process=warn,slip::process=warn,grasp::process=warn,actuator::process=warn,arm::process=warn,\
zenoh=warn";

fn main() -> ExitCode {
    runtime::per_user::owner_only_files();
    runtime::process::init_logging_with(LOG_FILTER);
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run {
            graph,
            timeout_s,
            run_dir,
            seed,
            virtual_clock,
            repeat,
            arm_protocol,
        } => {
            let arm = arm_protocol
                .as_deref()
                .map(arm::cell::Protocol::parse)
                .transpose()
                .map_err(anyhow::Error::msg);
            let arm = match arm {
                Ok(a) => a,
                Err(e) => {
                    eprintln!("deftgrip: {e:#}");
                    return ExitCode::FAILURE;
                }
            };
            if arm.is_some() && virtual_clock {
                eprintln!(
                    "deftgrip: --arm-protocol runs the arm over TCP and needs the realtime executor; drop --virtual"
                );
                return ExitCode::FAILURE;
            }
            if repeat > 1 {
                run_repeated(
                    &graph,
                    timeout_s,
                    run_dir,
                    seed.unwrap_or(1),
                    repeat,
                    virtual_clock,
                    arm,
                )
            } else if virtual_clock {
                run_virtual(&graph, seed, run_dir)
            } else {
                run(&graph, Duration::from_secs(timeout_s), run_dir, seed, arm)
            }
        }
        Command::Check { graphs } => check(&graphs),
        Command::Ctl(args) => ctl::command(&args),
        Command::Echo {
            service,
            graph,
            zenoh,
            cell,
            count,
            timeout_s,
        } => match zenoh {
            Some(endpoint) => echo::run_remote(
                &endpoint,
                cell.as_deref(),
                &service,
                count,
                Duration::from_secs(timeout_s),
            ),
            None if cell.is_some() => Err(anyhow::anyhow!(
                "--cell goes with --zenoh (a cell seen through its bridge)"
            )),
            None => Graph::load(&graph)
                .map_err(anyhow::Error::from)
                .and_then(|g| echo::run(&g, &service, count, Duration::from_secs(timeout_s))),
        }
        .map(|()| ExitCode::SUCCESS),
        Command::Trials(args) => trials::command(&args),
        Command::Vision(args) => vision_offline::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Top(args) => top::command(&args).map(|()| ExitCode::SUCCESS),
        Command::Report(args) => report::command(&args).map(|()| ExitCode::SUCCESS),
        Command::Replay(args) => replay::command(&args),
        Command::Delays(args) => delays::command(&args).map(|()| ExitCode::SUCCESS),
        Command::Install(args) => install::command(&args),
        Command::Fleet(args) => fleet::command(&args).map(|()| ExitCode::SUCCESS),
        Command::Record(args) => record::command(&args).map(|()| ExitCode::SUCCESS),
        Command::Router(args) => remote::router(&args).map(|()| ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("deftgrip: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn check(paths: &[PathBuf]) -> Result<ExitCode> {
    let mut failed = false;
    for path in paths {
        if path.to_string_lossy().ends_with(".delays.toml") {
            match delays::DelayModel::load(path) {
                Ok(m) => println!(
                    "{}: ok — delay model of graph \"{}\", {} hops",
                    path.display(),
                    m.graph,
                    m.hops.len()
                ),
                Err(e) => {
                    failed = true;
                    println!("{e:#}");
                }
            }
            continue;
        }
        let loaded = Graph::load(path)
            .map_err(anyhow::Error::from)
            .and_then(|g| {
                params_check::graph(&g)?;
                let model = delays::DelayModel::beside(&g)?;
                Ok((g, model))
            });
        match loaded {
            Ok((g, model)) => println!(
                "{}: ok — graph \"{}\", prefix \"{}\", {} processes, {} chains{}",
                path.display(),
                g.name,
                g.prefix,
                g.processes.len(),
                g.chains.len(),
                model.map_or(String::new(), |m| format!(
                    ", delay model of {} measured hops",
                    m.hops.len()
                ))
            ),
            Err(e) => {
                failed = true;
                println!("{e}");
            }
        }
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

/// `--repeat N`: the job on seeds `first`, `first + 1`, …, then one table over all picks.
fn run_repeated(
    path: &Path,
    timeout_s: u64,
    run_dir: Option<PathBuf>,
    first: u64,
    n: u32,
    virtual_clock: bool,
    arm: Option<arm::cell::Protocol>,
) -> Result<ExitCode> {
    let graph = Graph::load(path)?;
    let dir = run_dir.unwrap_or_else(|| default_run_dir(&graph));
    let mut runs = Vec::new();
    let mut failed = Vec::new();
    for seed in (first..).take(n as usize) {
        let sub = dir.join(format!("seed-{seed}"));
        println!("== seed {seed} → {}", sub.display());
        let result = if virtual_clock {
            run_virtual(path, Some(seed), Some(sub.clone()))
        } else {
            run(
                path,
                Duration::from_secs(timeout_s),
                Some(sub.clone()),
                Some(seed),
                arm,
            )
        };
        match result.and_then(|_| repeat::read_picks(&sub)) {
            Ok(rows) => runs.push((seed, rows)),
            Err(e) => failed.push(format!("seed {seed}: {e:#}")),
        }
    }
    let seeds: Vec<u64> = runs.iter().map(|(s, _)| *s).collect();
    let foods = repeat::tally(&graph, &runs)?;
    let executor = if virtual_clock {
        "virtual clock"
    } else {
        "realtime"
    };
    let md = repeat::markdown(&graph, &seeds, executor, &foods);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let out = dir.join("summary.md");
    std::fs::write(&out, &md).with_context(|| format!("writing {}", out.display()))?;
    println!("\n{md}\n  {}", out.display());
    if !failed.is_empty() {
        bail!("{}", failed.join("; "));
    }
    Ok(ExitCode::SUCCESS)
}

fn run_virtual(path: &Path, seed: Option<u64>, run_dir: Option<PathBuf>) -> Result<ExitCode> {
    let graph = Graph::load(path)?;
    let dir = run_dir.unwrap_or_else(|| default_run_dir(&graph));
    for w in virtual_run::run(&graph, seed, &dir)? {
        println!("  {}", w.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// A copy of the graph file in `dir` whose world process has `seed` as its params' seed.
/// The graph at `path` with the world's seed set (when `seed` is given) and the arm run
/// through a fake controller's protocol (when `arm` is), written to `dir/graph.toml`.
fn derived_graph(
    path: &Path,
    dir: &Path,
    seed: Option<u64>,
    arm: Option<arm::cell::Protocol>,
) -> Result<PathBuf> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut doc: toml::Table =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if let Some(seed) = seed {
        set_world_seed(&mut doc, path, seed)?;
    }
    if let Some(protocol) = arm {
        arm::cell::through_protocol(&mut doc, protocol, arm::cell::CellPorts::standard(protocol))
            .map_err(|e| anyhow::anyhow!("{}: --arm-protocol: {e}", path.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let out = dir.join("graph.toml");
    std::fs::write(&out, toml::to_string(&doc)?)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(out)
}

fn set_world_seed(doc: &mut toml::Table, path: &Path, seed: u64) -> Result<()> {
    let world = doc
        .get_mut("process")
        .and_then(|p| p.as_array_mut())
        .and_then(|ps| {
            ps.iter_mut()
                .find(|p| p.get("kind").and_then(|k| k.as_str()) == Some("world"))
        })
        .with_context(|| format!("{}: --seed needs a world process", path.display()))?;
    let table = world
        .as_table_mut()
        .context("a [[process]] entry is not a table")?;
    let params = table
        .entry("params")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    params
        .as_table_mut()
        .context("[process.params] of the world is not a table")?
        .insert("seed".into(), toml::Value::Integer(seed as i64));
    Ok(())
}

fn run(
    path: &Path,
    timeout: Duration,
    run_dir: Option<PathBuf>,
    seed: Option<u64>,
    arm: Option<arm::cell::Protocol>,
) -> Result<ExitCode> {
    let (path, run_dir) = if seed.is_some() || arm.is_some() {
        let graph = Graph::load(path)?;
        let dir = run_dir.unwrap_or_else(|| default_run_dir(&graph));
        (derived_graph(path, &dir, seed, arm)?, Some(dir))
    } else {
        (path.to_path_buf(), run_dir)
    };
    let path = path.as_path();
    let graph = Graph::load(path)?;
    runtime::node::remove_unfinished_services(
        &graph.prefix,
        runtime::node::creation_timeout(&graph.prefix),
    );
    match runtime::node::cleanup_dead_nodes_within(&graph.prefix, supervisor::CLEANUP_LIMIT) {
        runtime::node::Cleanup::Done(0) => {}
        runtime::node::Cleanup::Done(cleaned) => println!(
            "removed the stale resources of {cleaned} dead node(s) of graph \"{}\"",
            graph.prefix
        ),
        runtime::node::Cleanup::Stuck => println!(
            "the clean-up of graph \"{}\"'s dead nodes did not finish within {} s; going on without it",
            graph.prefix,
            supervisor::CLEANUP_LIMIT.as_secs()
        ),
        runtime::node::Cleanup::Failed => {
            bail!(
                "cannot clean the stale shared memory of graph \"{}\" (listing its iceoryx2 nodes failed)",
                graph.prefix
            )
        }
    }
    println!(
        "graph \"{}\" ({}), prefix \"{}\": starting {} processes",
        graph.name,
        path.display(),
        graph.prefix,
        graph.processes.len()
    );
    let mut observer = if job::applies_to(&graph) {
        Some(
            job::Observer::new(&graph, job::object_names(&graph))
                .context("opening the run observer")?,
        )
    } else {
        None
    };
    let dir = run_dir.unwrap_or_else(|| default_run_dir(&graph));
    let supervised = graph.processes.iter().any(|p| p.kind == "supervisor");
    let mut children = Children::new(bin_dir());
    if supervised {
        // The supervisor starts, pins, watches and restarts the graph; it writes the event
        // log and its summary into the run folder and prints them.
        let args = [
            std::ffi::OsString::from("--graph"),
            graph.path.clone().into_os_string(),
            "--run-dir".into(),
            dir.clone().into_os_string(),
            "--quiet-summary".into(),
        ];
        let pid =
            children.spawn_binary("supervisor", "deftgrip-supervisor", &args, &graph.prefix)?;
        println!(
            "  started supervisor (pid {pid}); process logs go to {}",
            dir.display()
        );
    } else {
        // Consumers first: a process that publishes finds its subscribers already there.
        for p in graph.processes.iter().rev() {
            let pid = children.spawn(&graph, p)?;
            println!("  started {:<12} {:<16} pid {pid}", p.name, p.kind);
        }
    }
    let started = Instant::now();
    let mut report = smoke_report::Report::default();
    let mut console =
        console::Console::new(std::io::stderr().is_terminal(), Duration::from_secs(10));
    let mut summary = None;
    let mut failures = Vec::new();
    while !children.is_empty() {
        if started.elapsed() > timeout {
            children.stop_all(Duration::from_secs(15));
            bail!(
                "graph did not finish within {} s; stopped it",
                timeout.as_secs()
            );
        }
        if let Some(line) = children.next_line(Duration::from_millis(20)) {
            if supervised {
                supervisor_line(&line, &mut console, &mut summary, started.elapsed());
            } else {
                report.take(&line);
            }
        }
        if let Some(o) = observer.as_mut() {
            o.poll()?;
            show_progress(o, &mut console);
        }
        for (name, code) in children.reap() {
            match code {
                Some(0) => {}
                other => failures.push(format!("{name} exited with {other:?}")),
            }
        }
    }
    for line in children.lines() {
        if supervised {
            supervisor_line(&line, &mut console, &mut summary, started.elapsed());
        } else {
            report.take(&line);
        }
    }
    if let Some(o) = observer.as_mut() {
        o.poll()?;
        show_progress(o, &mut console);
    }
    for line in console.finish() {
        eprintln!("{line}");
    }
    if let Some(s) = &summary {
        println!("\n{}", short_summary(s, &dir));
    }
    if !supervised {
        report.print(&graph, started.elapsed());
    }
    if let Some(o) = observer.as_mut() {
        let written = o.write(&dir, &graph)?;
        println!();
        print!("{}", o.markdown(&graph));
        let names: Vec<String> = written
            .iter()
            .filter_map(|w| w.file_name().map(|n| n.to_string_lossy().into_owned()))
            .collect();
        println!("run folder: {} ({})", dir.display(), names.join(", "));
    }
    // Every process of the graph has exited and the observer is done: iceoryx2 keeps the
    // prefix's node counter after the last node, so the run removes what is left of its graph.
    drop(observer);
    runtime::node::remove_graph_files(&graph.prefix);
    if !failures.is_empty() {
        bail!("{}", failures.join("; "));
    }
    Ok(ExitCode::SUCCESS)
}

/// Prints the observer's progress lines.
fn show_progress(o: &mut job::Observer, console: &mut console::Console) {
    for p in o.take_progress() {
        let text = match p {
            job::Progress::Phase(t) => console.phase(&t),
            job::Progress::Done(t) => console.pick(&t),
        };
        eprint!("{text}");
    }
}

/// Shows a supervisor line: events folded by the console (`events.jsonl` keeps them all), the
/// summary kept for the short one at the end, the start line left out (the run says it).
fn supervisor_line(
    line: &runtime::spawn::Line,
    console: &mut console::Console,
    summary: &mut Option<serde_json::Value>,
    at: Duration,
) {
    let text = line.text.as_str();
    if text.starts_with("RUN_DIR ") || text.starts_with("START ") {
        return;
    }
    if let Some(json) = text.strip_prefix("SUMMARY ") {
        *summary = serde_json::from_str(json).ok();
        return;
    }
    let shown = if let Some(json) = text.strip_prefix("EVENT ") {
        match serde_json::from_str::<console::EventFields>(json) {
            Ok(e) => console.event(&e, at),
            Err(_) => console.line(&format!("[event] {json}")),
        }
    } else if line.stderr {
        console.line(&format!("[supervisor] {text}"))
    } else {
        console.line(text)
    };
    eprint!("{shown}");
}

/// The supervisor's summary in three lines; summary.md in the run folder has its tables.
fn short_summary(s: &serde_json::Value, dir: &Path) -> String {
    let n = |k: &str| s.get(k).and_then(serde_json::Value::as_u64).unwrap_or(0);
    let degraded: Vec<&str> = s
        .get("degraded")
        .and_then(|d| d.as_array())
        .map(|d| d.iter().filter_map(|x| x.as_str()).collect())
        .unwrap_or_default();
    let misses: u64 = s
        .get("processes")
        .and_then(|p| p.as_array())
        .map_or(0, |p| {
            p.iter()
                .filter_map(|p| p.get("deadline_misses").and_then(serde_json::Value::as_u64))
                .sum()
        });
    format!(
        "supervisor: ran {:.1} s, {}; restarts {}, budget violations {} (deadline misses {}), safe-state orders {}{}, degraded: {}\n  processes, hops, state ages and chains: {}",
        s.get("duration_s")
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(0.0),
        s.get("stop_reason")
            .and_then(|r| r.as_str())
            .unwrap_or("stopped"),
        n("restarts"),
        n("violations"),
        misses,
        n("orders"),
        if s.get("safe_state").and_then(serde_json::Value::as_bool) == Some(true) {
            " (a safe state was still in force at the end)"
        } else {
            ""
        },
        if degraded.is_empty() {
            "none".to_string()
        } else {
            degraded.join(", ")
        },
        dir.join("summary.md").display()
    )
}

fn default_run_dir(graph: &Graph) -> PathBuf {
    let stamp = runtime::clock::compact_utc(runtime::clock::wall_ns());
    PathBuf::from("runs").join(format!("{stamp}-{}", graph.name))
}
