//! `deftgrip-supervisor`: wiring of [`supervisor::Supervisor`] to the OS and iceoryx2 — the run
//! folder, the shared-memory permission check, the command services created first, one
//! read-only subscriber per topic, child processes in their own process group with files for
//! their output and SIGTERM as their parent-death signal, signals, and the summary at the end.
//! Neither the event log nor the summary can stop supervision: a file that cannot be written
//! is a fault of its own ([`events_log`]).

#![allow(unsafe_code)] // umask and waitpid-free signal calls through libc; each has a SAFETY note.

mod events_log;
mod watch;

use std::fs::OpenOptions;
use std::io::Write as _;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use runtime::graph::{Graph, PREFIX_ENV};
use runtime::node::{Ipc, Node};
use runtime::{Output, spawn};
use shm_types::service;
use shm_types::{BudgetViolation, Health, SafetyOrder, Stamp};
use supervisor::clock::compact_utc;
use supervisor::{Action, CLEANUP_LIMIT, Clock, Observation, Plan, Supervisor, SystemClock};

/// Exit status: the graph's configuration is wrong.
const EXIT_CONFIG: u8 = 2;
/// Exit status: a security check failed.
const EXIT_SECURITY: u8 = 3;
/// Exit status: the graph is already running (and `--attach` was not given), or another
/// supervisor watches it.
const EXIT_RUNNING: u8 = 4;

/// Starts and watches a deftgrip graph.
#[derive(Debug, Parser)]
#[command(name = "deftgrip-supervisor", version, about)]
struct Args {
    /// The graph file.
    #[arg(long)]
    graph: PathBuf,
    /// Run folder for the event log, the summary and the processes' output; default
    /// `runs/<YYYYMMDD-HHMMSS>-<graph name>`.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Re-attach to the processes of the graph that are running (after a supervisor died)
    /// and start only the missing ones.
    #[arg(long)]
    attach: bool,
    /// Stop the graph after this many seconds (0: when the job is done or on SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0.0)]
    duration_s: f64,
    /// Folder with the process binaries (default: DEFTGRIP_BIN_DIR, else beside this binary).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Make the graph's own shared-memory files owner-only instead of refusing to run.
    #[arg(long)]
    fix_permissions: bool,
    /// Do not print the summary's markdown at the end (it is in the run folder's summary.md;
    /// `deftgrip run` prints a short one of its own).
    #[arg(long)]
    quiet_summary: bool,
    /// Accept the iceoryx2 config file that iceoryx2 finds by itself (config/iceoryx2.toml in
    /// the working folder, ~/.config/iceoryx2/iceoryx2.toml, /etc/iceoryx2/iceoryx2.toml) for
    /// every process of the graph; without it, such a file refuses the start. The graph's
    /// iceoryx2 folder and file prefix come from deftgrip whatever the file says.
    #[arg(long, value_name = "FILE")]
    iceoryx2_config: Option<PathBuf>,
}

fn main() -> ExitCode {
    runtime::process::init_logging();
    let args = Args::parse();
    match run(&args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("deftgrip-supervisor: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `true` when a `bridge` process of the graph takes remote commands (`remote_ctl = true`).
fn relays_remote_commands(graph: &Graph) -> bool {
    #[derive(serde::Deserialize)]
    struct RemoteCtl {
        #[serde(default)]
        remote_ctl: bool,
    }
    graph
        .processes
        .iter()
        .filter(|p| p.kind == "bridge")
        .any(|p| graph.params::<RemoteCtl>(p).is_ok_and(|r| r.remote_ctl))
}

/// Prints a line for `deftgrip run` and people: `<TAG> <text>`.
fn say(tag: &str, text: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{tag} {text}");
    let _ = out.flush();
}

fn run(args: &Args) -> Result<ExitCode> {
    // Owner-only for every file this process and its children create (DESIGN §5).
    // SAFETY: umask only sets the process's file mode creation mask; it cannot fail.
    unsafe { libc::umask(0o077) };
    // iceoryx2 reads a config file it finds by itself in every process (the first of
    // config/iceoryx2.toml here, the user's, the system's): only one given explicitly counts.
    let implicit = runtime::per_user::implicit_iceoryx2_configs();
    let explicit = args
        .iceoryx2_config
        .as_ref()
        .map(|p| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone()));
    match (implicit.first(), &explicit) {
        (Some(found), None) => {
            eprintln!(
                "deftgrip-supervisor: iceoryx2 would read {} in every process of the graph and change its shared-memory settings without the graph saying so; remove the file, or accept it with --iceoryx2-config {}",
                found.display(),
                found.display()
            );
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
        (found, Some(given)) if found != Some(given) => {
            eprintln!(
                "deftgrip-supervisor: --iceoryx2-config {}: iceoryx2 reads {} in this working folder, not this file (it takes the first of config/iceoryx2.toml, ~/.config/iceoryx2/iceoryx2.toml, /etc/iceoryx2/iceoryx2.toml); put the file there, or drop the option",
                given.display(),
                found.map_or("no config file".to_string(), |f| f.display().to_string())
            );
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
        _ => {}
    }
    let clock = SystemClock;
    let graph_path = std::fs::canonicalize(&args.graph)
        .with_context(|| format!("graph file {}", args.graph.display()))?;
    let graph = match Graph::load(&graph_path) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("{e}");
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
    };
    let plan = match Plan::new(&graph) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{e}");
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
    };
    // The watchdog must not be starved by what it watches: it takes the CPU and priority of
    // its own graph entry (children start SCHED_OTHER whatever it gets: reset on fork).
    if let Some(me) = graph.processes.iter().find(|p| p.kind == "supervisor") {
        let request = runtime::rt::RtRequest {
            cpu: me.cpu,
            priority: me.priority,
            lock_memory: false,
        };
        match runtime::rt::apply(request, graph.require_rt) {
            Ok(grant) if !grant.refused.is_empty() => {
                eprintln!("deftgrip-supervisor: realtime request partly refused: {grant}");
            }
            Ok(_) => {}
            Err(e) => {
                eprintln!("deftgrip-supervisor: {e}");
                return Ok(ExitCode::from(EXIT_CONFIG));
            }
        }
    }
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("{}-{}", compact_utc(clock.wall_ns()), graph.name))
    });
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(&run_dir)
        .with_context(|| format!("creating the run folder {}", run_dir.display()))?;
    let run_dir = std::fs::canonicalize(&run_dir)?;
    say("RUN_DIR", &run_dir.display().to_string());
    // A log that cannot be opened or written is reported and retried, never fatal.
    let mut log = events_log::EventLog::open(&run_dir.join("events.jsonl"));
    if let Some(e) = &log.last_error {
        eprintln!("deftgrip-supervisor: {e}; the run goes on without it until it can be opened");
    }

    // Who is there already?
    let me = std::process::id();
    let nodes = runtime::node::list_nodes(&plan.prefix)?;
    // A graph's processes see every message under its prefix: a second, different graph on
    // the same prefix would read and write the first one's topics.
    if let Some((n, other)) = nodes
        .iter()
        .filter(|n| n.alive && n.pid != Some(me))
        .find_map(|n| {
            let other = runtime::per_user::graph_file_of(n.pid?)?;
            (other != graph_path).then_some((n, other))
        })
    {
        eprintln!(
            "deftgrip-supervisor: prefix \"{}\" is in use by another graph: {} runs process \"{}\" (pid {:?}) under it; two graphs on one prefix would see each other's messages, so graph {} is not started (stop the other graph, or give this one its own prefix: [graph] prefix in the file, or {PREFIX_ENV})",
            plan.prefix,
            other.display(),
            n.name,
            n.pid,
            graph_path.display()
        );
        return Ok(ExitCode::from(EXIT_RUNNING));
    }
    if let Some(other) = nodes
        .iter()
        .find(|n| n.alive && n.name == plan.supervisor_name && n.pid != Some(me))
    {
        eprintln!(
            "deftgrip-supervisor: another supervisor (pid {:?}) watches graph \"{}\"; not starting a second one",
            other.pid, plan.prefix
        );
        return Ok(ExitCode::from(EXIT_RUNNING));
    }
    let running: Vec<_> = nodes
        .iter()
        .filter(|n| n.alive && plan.by_name(&n.name).is_some())
        .collect();
    if !running.is_empty() && !args.attach {
        let list: Vec<String> = running
            .iter()
            .map(|n| format!("{} (pid {:?})", n.name, n.pid))
            .collect();
        eprintln!(
            "deftgrip-supervisor: graph \"{}\" is already running: {}; use --attach to watch it",
            plan.prefix,
            list.join(", ")
        );
        return Ok(ExitCode::from(EXIT_RUNNING));
    }
    let mut first = Vec::new();
    for n in &running {
        if let (Some(i), Some(pid)) = (plan.by_name(&n.name), n.pid) {
            first.push(Observation::Adopted { process: i, pid });
        }
    }
    // Nothing of the graph runs: an empty segment is a killed creator's, and would hang the
    // clean-up below and this process's own node (see `remove_empty_segments`).
    runtime::node::remove_empty_segments(&plan.prefix, Duration::ZERO);
    first.push(cleanup(&plan.prefix));
    // Services left unfinished by a process killed while creating them (older than iceoryx2's
    // creation timeout; younger ones are removed by the first open that waits them out).
    let creation_timeout = runtime::node::creation_timeout(&plan.prefix);
    runtime::node::remove_unfinished_services(&plan.prefix, creation_timeout);

    // Shared memory must be owner-only.
    let insecure = insecure_files(&plan.prefix, args.fix_permissions)?;
    if !insecure.is_empty() {
        for f in &insecure {
            eprintln!("deftgrip-supervisor: insecure shared-memory file: {f}");
        }
        eprintln!(
            "deftgrip-supervisor: refusing to run graph \"{}\": its shared memory must be owner-only and owned by this user (remove the files, or run with --fix-permissions to make them owner-only)",
            plan.prefix
        );
        log.write(
            &serde_json::json!({"kind": "security", "what": "insecure_shm", "detail": insecure})
                .to_string(),
            clock.monotonic_ns(),
        );
        return Ok(ExitCode::from(EXIT_SECURITY));
    }

    let node = Node::open(&plan.prefix, &plan.supervisor_name, plan.supervisor_id)?;
    // The first node of a prefix creates iceoryx2's node counter, which iceoryx2 opens to
    // everyone after creating it (the umask does not apply to its explicit chmod): it is made
    // owner-only now, before any process of the graph starts.
    let insecure = insecure_files(&plan.prefix, false)?;
    if !insecure.is_empty() {
        for f in &insecure {
            eprintln!("deftgrip-supervisor: insecure shared-memory file: {f}");
        }
        eprintln!(
            "deftgrip-supervisor: refusing to run graph \"{}\": a shared-memory file of its own is open to others",
            plan.prefix
        );
        return Ok(ExitCode::from(EXIT_SECURITY));
    }
    // The command services exist, admitting one publisher, before any process starts. A
    // process killed while creating a service leaves it unfinished: the open waits it out and
    // removes it (`runtime::port::open_retrying`).
    let _commands = match watch::create_commands(&node, &plan.commands) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("deftgrip-supervisor: {e:#}");
            return Ok(ExitCode::from(EXIT_SECURITY));
        }
    };
    let mut orders: Output<SafetyOrder> = Output::new(&node, service::SUPERVISOR_ORDER)?;
    let mut violations: Output<BudgetViolation> = Output::new(&node, service::VIOLATION)?;
    // The supervisor's own health report (1 Hz): its loop count and the event-log lines a full
    // disk made it drop, on `graph/health` beside its processes' reports.
    let mut health: Output<Health> = Output::new(&node, service::HEALTH)?;
    let mut loops = 0u64;
    let mut last_health = 0u64;
    let mut watches = watch::open_all(&node, &plan.topics)?;

    let bin_dir = args.bin_dir.clone().unwrap_or_else(spawn::bin_dir);
    let mut children: Vec<Option<Child>> = (0..plan.processes.len()).map(|_| None).collect();
    let mut adopted: Vec<Option<u32>> = vec![None; plan.processes.len()];
    for o in &first {
        if let Observation::Adopted { process, pid } = o {
            adopted[*process] = Some(*pid);
        }
    }
    say(
        "START",
        &format!(
            "graph \"{}\" ({}), prefix \"{}\", {} processes{}",
            plan.graph,
            graph_path.display(),
            plan.prefix,
            plan.processes.len(),
            if args.attach { ", attaching" } else { "" }
        ),
    );
    // `deftgrip run`, `top`, `echo` and `ctl` attach as nodes of their own: the `deftgrip`
    // binary beside the process binaries is the graph's own observer.
    let mut sup = Supervisor::new(plan.clone(), &clock);
    sup.set_observer_exe(bin_dir.join("deftgrip"));
    // `deftgrip ctl`: answered every loop, from the deftgrip command only — and from the
    // graph's zenoh bridge when it relays signed remote commands (params.remote_ctl).
    let deftgrip = bin_dir.join("deftgrip");
    let bridge = bin_dir.join("deftgrip-bridge");
    let mut allowed = vec![deftgrip.as_path()];
    if relays_remote_commands(&graph) {
        allowed.push(bridge.as_path());
    }
    let mut ctl = supervisor::ctl_server::CtlServer::open(&node, &allowed)?;
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow::anyhow!("waitset: {e:?}"))?;
    let _tick = waitset
        .attach_interval(Duration::from_millis(5))
        .map_err(|e| anyhow::anyhow!("waitset interval: {e:?}"))?;
    let started = clock.monotonic_ns();
    // The fault open while the event log cannot be written.
    let mut log_fault: Option<u64> = None;
    let mut log_faults: Vec<u64> = Vec::new();
    let mut obs = first;
    let mut last_nodes = 0u64;
    let mut last_threads = 0u64;
    let mut stopping = false;
    let exit_code;
    'outer: loop {
        if stopping {
            std::thread::sleep(Duration::from_millis(5));
        } else {
            match waitset.wait_and_process_once(|_| CallbackProgression::Continue) {
                // Interrupt is any EINTR (SIGCHLD, SIGCONT); SIGINT/SIGTERM come back as a
                // termination request.
                Ok(WaitSetRunResult::TerminationRequest) => {
                    stopping = true;
                    obs.push(Observation::Shutdown {
                        why: "SIGINT/SIGTERM".into(),
                    });
                }
                Ok(_) => {}
                Err(e) => bail!("waitset: {e:?}"),
            }
        }
        let now = clock.monotonic_ns();
        loops += 1;
        if now.saturating_sub(last_health) >= 1_000_000_000 {
            last_health = now;
            let mut h = <Health as bytemuck::Zeroable>::zeroed();
            h.stamp = Stamp::captured_at(now);
            h.loop_count = loops;
            h.cpu = -1;
            h.log_dropped = u32::try_from(log.dropped).unwrap_or(u32::MAX);
            if let Err(e) = health.send(h) {
                tracing::warn!("cannot publish the supervisor's health: {e}");
            }
        }
        if args.duration_s > 0.0
            && !stopping
            && now.saturating_sub(started) as f64 / 1e9 >= args.duration_s
        {
            stopping = true;
            obs.push(Observation::Shutdown {
                why: format!("the run's duration of {} s is over", args.duration_s),
            });
        }
        for w in &mut watches {
            w.drain(now, &mut obs);
        }
        ctl.drain(&mut obs);
        for (i, slot) in children.iter_mut().enumerate() {
            if let Some(child) = slot
                && let Ok(Some(status)) = child.try_wait()
            {
                obs.push(Observation::Exited {
                    process: i,
                    pid: child.id(),
                    code: status.code(),
                    signal: status.signal(),
                });
                *slot = None;
            }
        }
        for (i, slot) in adopted.iter_mut().enumerate() {
            if let Some(pid) = *slot
                && !process_alive(pid)
            {
                // Not our child: no status. A clean exit removes its node, a crash leaves it dead.
                let dead = runtime::node::list_nodes(&plan.prefix)
                    .unwrap_or_default()
                    .iter()
                    .any(|n| !n.alive && n.pid == Some(pid));
                obs.push(Observation::Exited {
                    process: i,
                    pid,
                    code: if dead { None } else { Some(0) },
                    signal: None,
                });
                *slot = None;
            }
        }
        if now >= last_nodes + 250_000_000 {
            last_nodes = now;
            if let Ok(nodes) = runtime::node::list_nodes(&plan.prefix) {
                obs.push(Observation::Nodes(nodes));
            }
        }
        if now >= last_threads + 1_000_000_000 {
            last_threads = now;
            for i in 0..plan.processes.len() {
                if let Some(pid) = sup.pid(i) {
                    let threads = runtime::rt::threads_of(pid);
                    if !threads.is_empty() {
                        obs.push(Observation::Threads {
                            process: i,
                            threads,
                        });
                    }
                }
            }
        }
        let actions = sup.step(&obs, &clock);
        obs.clear();
        for a in actions {
            match a {
                Action::Spawn { process } => {
                    match start(&graph, &plan, process, &bin_dir, &run_dir) {
                        Ok(child) => {
                            obs.push(Observation::Spawned {
                                process,
                                pid: child.id(),
                            });
                            children[process] = Some(child);
                        }
                        Err(e) => obs.push(Observation::SpawnFailed {
                            process,
                            error: format!("{e:#}"),
                        }),
                    }
                }
                Action::CleanupStale => {
                    // The dead process's empty segments first: the clean-up and the
                    // restarted process's opens would wait on them without end.
                    runtime::node::remove_empty_segments(&plan.prefix, Duration::ZERO);
                    obs.push(cleanup(&plan.prefix));
                    runtime::node::remove_unfinished_services(&plan.prefix, creation_timeout);
                }
                Action::Kill { pid, .. } => {
                    spawn::signal(pid, libc::SIGKILL);
                }
                Action::Terminate { pid, .. } => {
                    spawn::signal(pid, libc::SIGTERM);
                }
                Action::Order(o) => {
                    if let Err(e) = orders.send(o) {
                        tracing::error!("cannot publish a safety order: {e}");
                    }
                }
                Action::Violation(v) => {
                    if let Err(e) = violations.send(v) {
                        tracing::error!("cannot publish a budget violation: {e}");
                    }
                }
                Action::Log(e) => {
                    let line = serde_json::to_string(&e)?;
                    say("EVENT", &line);
                    match log.write(&line, clock.monotonic_ns()) {
                        Some(events_log::Change::Failed(error)) => {
                            eprintln!(
                                "deftgrip-supervisor: {error}; dropping event lines and trying again every second"
                            );
                            let id = sup.events_log_failed(&error, &clock);
                            log_fault = Some(id);
                            log_faults.push(id);
                        }
                        Some(events_log::Change::Resumed { dropped }) => {
                            if let Some(id) = log_fault.take() {
                                sup.events_log_resumed(id, dropped, &clock);
                            }
                        }
                        None => {}
                    }
                }
                Action::CtlReply { id, accepted, text } => ctl.reply(id, accepted, &text),
                Action::Exit(code) => {
                    exit_code = code;
                    break 'outer;
                }
            }
        }
    }
    // The event log's totals go with its faults into the summary.
    for id in &log_faults {
        sup.set_fault_detail(
            *id,
            format!("the event log could not be written: {}", log.describe()),
        );
    }
    if log.dropped > 0 {
        eprintln!(
            "deftgrip-supervisor: event log {}: {}",
            run_dir.join("events.jsonl").display(),
            log.describe()
        );
    }
    let summary = sup.summary(&clock);
    let md = summary.markdown();
    // The run is not lost with its files: what cannot be written is said, the summary is
    // printed whatever, and the exit status stays the run's.
    let mut unwritten = Vec::new();
    for (name, text) in [
        ("summary.md", md.clone()),
        ("summary.json", serde_json::to_string_pretty(&summary)?),
    ] {
        if let Err(e) = write_whole(&run_dir.join(name), text.as_bytes()) {
            eprintln!("deftgrip-supervisor: {e}; the summary is on standard output only");
            unwritten.push(name);
        }
    }
    if !args.quiet_summary || !unwritten.is_empty() {
        println!("{md}");
    }
    say("SUMMARY", &serde_json::to_string(&summary)?);
    Ok(ExitCode::from(exit_code.clamp(0, 255) as u8))
}

/// Writes `bytes` to `path` (owner-only when created); a file left half-written by an error
/// is removed, so that no cut-off summary stands for the run.
fn write_whole(path: &Path, bytes: &[u8]) -> std::result::Result<(), String> {
    let result = OpenOptions::new()
        .create(true)
        .write(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
        .and_then(|mut f| f.write_all(bytes).and_then(|()| f.flush()));
    result.map_err(|e| {
        let _ = std::fs::remove_file(path);
        format!("{} cannot be written: {e}", path.display())
    })
}

/// Starts one process: its own process group (a signal to the supervisor's group, a Ctrl-C in
/// its terminal, does not reach it), SIGTERM when the supervisor dies (`PR_SET_PDEATHSIG`, see
/// docs/supervisor.md), output appended to `<run dir>/<name>.log` (no pipe that could break;
/// discarded when that file cannot be opened), the graph's prefix and the run folder
/// (`DEFTGRIP_RUN_DIR`) in its environment.
fn start(graph: &Graph, plan: &Plan, i: usize, bin_dir: &Path, run_dir: &Path) -> Result<Child> {
    let p = &plan.processes[i];
    let exe = bin_dir.join(&p.binary);
    if !exe.is_file() {
        bail!(
            "process \"{}\": binary {} not found (build the workspace first: cargo build --release)",
            p.name,
            exe.display()
        );
    }
    let log_path = run_dir.join(format!("{}.log", p.name));
    let (out, err) = match OpenOptions::new()
        .create(true)
        .append(true)
        .mode(0o600)
        .open(&log_path)
        .and_then(|f| Ok((f.try_clone()?, f)))
    {
        Ok((out, err)) => (Stdio::from(out), Stdio::from(err)),
        Err(e) => {
            // A full disk must not keep a process of the graph from starting.
            eprintln!(
                "deftgrip-supervisor: process \"{}\": {} cannot be opened ({e}); its output is discarded",
                p.name,
                log_path.display()
            );
            (Stdio::null(), Stdio::null())
        }
    };
    let supervisor = std::process::id() as libc::pid_t;
    let mut command = Command::new(&exe);
    command
        .arg("--graph")
        .arg(&graph.path)
        .arg("--process")
        .arg(&p.name)
        .env(PREFIX_ENV, &graph.prefix)
        // Where a process writes files of the run (the recorder's MCAP files).
        .env("DEFTGRIP_RUN_DIR", run_dir)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .process_group(0);
    // SAFETY: the closure runs in the forked child before exec and calls only prctl and
    // getppid, which are async-signal-safe, and builds its error without allocating.
    unsafe {
        command.pre_exec(move || {
            // The graph ends with its supervisor: an orderly SIGTERM, which every process of
            // the graph takes as its stop (the actuator keeps torque on, the arm stops).
            if libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGTERM as libc::c_ulong,
                0,
                0,
                0,
            ) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            // The supervisor died between the fork and the prctl: the signal will never come.
            if libc::getppid() != supervisor {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        })
    };
    let child = command
        .spawn()
        .with_context(|| format!("process \"{}\": cannot start {}", p.name, exe.display()))?;
    Ok(child)
}

/// `true` while `pid` exists and is not a zombie.
fn process_alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// Files of the graph in shared memory (`/dev/shm`) and in iceoryx2's folder that are writable
/// by group or others, or owned by another user, and the folders of iceoryx2's folder that are
/// links or another user's (this user's open ones are narrowed to 0700,
/// [`runtime::per_user::check_private_folders`]). With `fix`, this user's files are made
/// owner-only first.
fn insecure_files(prefix: &str, fix: bool) -> Result<Vec<String>> {
    let config = runtime::node::graph_config(prefix)?;
    let root = PathBuf::from(config.global.root_path().to_string());
    let name_prefix = runtime::node::file_prefix(prefix);
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    let mut bad = runtime::per_user::check_private_folders(&root);
    let mut stack = vec![PathBuf::from("/dev/shm"), root];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue;
            };
            if meta.is_dir() {
                stack.push(path);
                continue;
            }
            if !e.file_name().to_string_lossy().starts_with(&name_prefix) {
                continue;
            }
            let mode = meta.mode() & 0o777;
            let mut problems = Vec::new();
            // iceoryx2 opens its node counter (`*.global_mgmt`) with access for everyone by
            // design; every process of a graph runs as one user, so it is made owner-only.
            let counter = e.file_name().to_string_lossy().ends_with(".global_mgmt");
            if meta.uid() != uid {
                problems.push(format!("owned by uid {} (this user is {uid})", meta.uid()));
            } else if mode & 0o022 != 0 && (fix || counter) {
                let _ =
                    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode & 0o700));
                continue;
            }
            if mode & 0o022 != 0 {
                problems.push(format!("mode {mode:o} is writable by group or others"));
            }
            if !problems.is_empty() {
                bad.push(format!("{}: {}", path.display(), problems.join(", ")));
            }
        }
    }
    Ok(bad)
}

/// The clean-up of the graph's dead nodes, bounded by [`CLEANUP_LIMIT`].
fn cleanup(prefix: &str) -> Observation {
    use runtime::node::Cleanup;
    match runtime::node::cleanup_dead_nodes_within(prefix, CLEANUP_LIMIT) {
        Cleanup::Done(nodes) => Observation::Cleaned {
            nodes,
            stuck: false,
        },
        Cleanup::Failed => Observation::Cleaned {
            nodes: 0,
            stuck: false,
        },
        Cleanup::Stuck => Observation::Cleaned {
            nodes: 0,
            stuck: true,
        },
    }
}
