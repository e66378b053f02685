//! `deftgrip check` also reads each process's `[process.params]` the way the process will
//! ([`Graph::checked_params`]), so a misspelt key or an out-of-range value is found before
//! anything starts, with the same message the process would give. For the processes on the
//! process contract (all but the supervisor, the recorder and the live view) it also checks the
//! entry's inputs and outputs against the ports the process declares; the supervisor's params
//! are read as the supervisor reads them ([`supervisor::Plan::new`]).
//!
//! [`graph`] then checks what no single table can say: that every watchdog of the graph is at
//! least twice the interval of what it watches, so a healthy graph never trips one —
//!
//! - the supervisor's `stall_ms` against the heartbeat interval of every process it watches
//!   (a heartbeat every [`HEARTBEAT_NS`] at most, and once per release: a period, or the
//!   period of a trigger's publisher, or the deadline a triggered process waits for its
//!   trigger), its `hang_ms` against `stall_ms`;
//! - the actuator's command watchdog (`safety.watchdog_ms`) against the interval at which the
//!   grasp process refreshes its standing command (`refresh_ms`, at least its period); the
//!   actuator's servo watchdogs, within its own table, it checks itself against its cycle;
//! - the deadline a triggered process waits for its trigger against the period of the process
//!   that publishes it (a late trigger degrades the slip regulator and the vision pipeline);
//!
//! that the supervisor's `job` names processes of the graph, and that the slip regulator
//! expects as many tactels as its samples carry (the tactile process's `n_tactels`; with the
//! `sim` backend, the world's `tactels`, which the tactile process's must match), since it
//! rejects every sample of another count.

use std::time::Duration;

use anyhow::{Result, anyhow};
use runtime::ConfigError;
use runtime::contract::Process;
use runtime::graph::{Graph, ProcessSpec, Release};
use runtime::liveness::HEARTBEAT_NS;
use shm_types::service;

/// The params and the ports of a contract process `P`, as its executor checks them.
fn contract<P: Process>(graph: &Graph, p: &ProcessSpec) -> Result<()> {
    graph.checked_params::<P::Params>(p)?;
    P::PORTS
        .check(p)
        .map_err(|e| anyhow!("{}:{}:1: {e}", graph.path.display(), p.line))
}

/// Checks the params of `p`; `Ok(false)` when this kind's params are read only by the process.
pub fn check(graph: &Graph, p: &ProcessSpec) -> Result<bool> {
    match p.kind.as_str() {
        "grasp" => contract::<grasp::process::Grasp>(graph, p)?,
        "slip" => contract::<slip::process::Slip>(graph, p)?,
        "arm" => contract::<arm::process::Arm>(graph, p)?,
        "fake-mg400" => contract::<arm::cell::FakeCell<arm::cell::Mg400Fake>>(graph, p)?,
        "fake-ur" => contract::<arm::cell::FakeCell<arm::cell::UrFake>>(graph, p)?,
        "vision" => contract::<vision::process::VisionProcess>(graph, p)?,
        "tactile" => contract::<tactile::process::Tactile>(graph, p)?,
        "actuator" => contract::<actuator::process::Actuator>(graph, p)?,
        "recorder" => {
            graph.checked_params::<recorder::RecorderParams>(p)?;
        }
        "live" => {
            graph.checked_params::<live::LiveParams>(p)?;
        }
        "bridge" => {
            let params = graph.checked_params::<bridge::BridgeParams>(p)?;
            // The key file is read where the process will read it, on this machine.
            params
                .key()
                .map_err(|e| graph.params_error(p, e.key, e.message))?;
        }
        "world" => contract::<world::process::WorldProcess>(graph, p)?,
        "camera" => contract::<camera::process::Camera>(graph, p)?,
        "supervisor" => {
            graph.params::<supervisor::Settings>(p)?;
        }
        _ => return Ok(false),
    }
    Ok(true)
}

/// Every check `deftgrip check` makes of a loaded graph: each process's params and ports
/// ([`check`]), the supervisor's reading of the graph, then the relations between processes
/// (the module's list).
pub fn graph(graph: &Graph) -> Result<()> {
    for p in &graph.processes {
        check(graph, p)?;
    }
    let plan = supervisor::Plan::new(graph)?;
    supervisor_settings(graph, &plan.settings)?;
    command_watchdog(graph)?;
    trigger_deadlines(graph)?;
    tactel_counts(graph)?;
    Ok(())
}

/// The longest a healthy `p` goes between two heartbeats in a healthy graph, and what sets it;
/// `None` when the process releases itself (supervisor, recorder, live view). A triggered
/// process is released by its trigger, or at the latest after its deadline: the interval is the
/// period of the trigger's publisher when it is periodic, bounded by the deadline.
fn heartbeat_interval(graph: &Graph, p: &ProcessSpec) -> Option<(Duration, String)> {
    let heartbeat = Duration::from_nanos(HEARTBEAT_NS);
    let (release, what) = match &p.release {
        Release::Periodic(period) => (*period, format!("its period {period:?}")),
        Release::Trigger(t) => {
            let by_trigger = graph
                .publishers_of(t)
                .into_iter()
                .filter_map(|name| graph.process_named(name).ok())
                .filter_map(|(_, q)| match q.release {
                    Release::Periodic(period) => Some((period, q.name.as_str())),
                    _ => None,
                })
                .min();
            match (by_trigger, p.deadline) {
                (Some((period, by)), d) if d.is_none_or(|d| period <= d) => (
                    period,
                    format!("its trigger {} every {period:?} from \"{by}\"", t.name),
                ),
                (_, Some(d)) => (d, format!("its deadline {d:?} for its trigger {}", t.name)),
                (_, None) => return None,
            }
        }
        Release::Free => return None,
    };
    Some(if release > heartbeat {
        (release, what)
    } else {
        (heartbeat, format!("the heartbeat period {heartbeat:?}"))
    })
}

/// An error about `key` of the supervisor's params: at its line when the graph has a
/// supervisor entry, else about the defaults.
fn supervisor_error(graph: &Graph, key: &str, message: String) -> anyhow::Error {
    match graph.processes.iter().find(|p| p.kind == "supervisor") {
        Some(s) => graph.params_error(s, key, message).into(),
        None => ConfigError {
            path: graph.path.clone(),
            line: 0,
            column: 0,
            key: format!("supervisor.params.{key}"),
            message: format!(
                "{message} (the graph has no supervisor entry, so the default applies; add a [[process]] of kind \"supervisor\" with this key in its [process.params])"
            ),
        }
        .into(),
    }
}

fn supervisor_settings(graph: &Graph, s: &supervisor::Settings) -> Result<()> {
    let ms = Duration::from_millis;
    for p in graph.processes.iter().filter(|p| p.kind != "supervisor") {
        let Some((interval, what)) = heartbeat_interval(graph, p) else {
            continue;
        };
        if ms(s.stall_ms) < 2 * interval {
            return Err(supervisor_error(
                graph,
                "stall_ms",
                format!(
                    "{} ms is shorter than twice the longest a healthy \"{}\" goes between two heartbeats ({what}), so it would be reported stalled; use at least {} ms",
                    s.stall_ms,
                    p.name,
                    (2 * interval).as_millis()
                ),
            ));
        }
    }
    if s.hang_ms < s.stall_ms {
        return Err(supervisor_error(
            graph,
            "hang_ms",
            format!(
                "{} ms is shorter than stall_ms = {} ms: a silent process would be killed before it is ever reported stalled; use at least {} ms",
                s.hang_ms, s.stall_ms, s.stall_ms
            ),
        ));
    }
    if s.backoff_ms > s.backoff_max_ms {
        return Err(supervisor_error(
            graph,
            "backoff_ms",
            format!(
                "{} ms is above backoff_max_ms = {} ms; the first restart delay must be at most the largest",
                s.backoff_ms, s.backoff_max_ms
            ),
        ));
    }
    for name in &s.job {
        if !graph
            .processes
            .iter()
            .any(|p| p.kind != "supervisor" && (p.name == *name || p.kind == *name))
        {
            let names: Vec<&str> = graph
                .processes
                .iter()
                .filter(|p| p.kind != "supervisor")
                .map(|p| p.name.as_str())
                .collect();
            return Err(supervisor_error(
                graph,
                "job",
                format!(
                    "\"{name}\" is neither the name nor the kind of a supervised process of this graph, so the job would never end; the graph has: {}",
                    names.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

fn command_watchdog(graph: &Graph) -> Result<()> {
    for a in graph.processes.iter().filter(|p| p.kind == "actuator") {
        let params: actuator::ActuatorParams = graph.params(a)?;
        // The grasp process that commands this actuator refreshes its standing command every
        // `refresh_ms`, at its releases (0: no refresh, the watchdog's HOLD is wanted).
        let commander = graph.processes.iter().find(|p| {
            p.kind == "grasp"
                && p.outputs.contains(&service::GRIP_COMMAND)
                && a.inputs.iter().any(|i| i.topic == service::GRIP_COMMAND)
        });
        let Some(g) = commander else {
            continue;
        };
        let grasp: grasp::GraspParams = graph.params(g)?;
        if grasp.refresh_ms == 0 {
            continue;
        }
        let mut refresh = Duration::from_millis(grasp.refresh_ms);
        if let Release::Periodic(period) = g.release {
            refresh = refresh.max(period);
        }
        let watchdog_ms = params.safety.watchdog_ms;
        if Duration::from_millis(watchdog_ms) < 2 * refresh {
            return Err(graph
                .params_error(
                    a,
                    "safety.watchdog_ms",
                    format!(
                        "{watchdog_ms} ms is shorter than twice the {refresh:?} at which \"{}\" refreshes its command (its refresh_ms, at least its period), so a quiet hold would trip it; use at least {} ms",
                        g.name,
                        (2 * refresh).as_millis()
                    ),
                )
                .into());
        }
    }
    Ok(())
}

fn trigger_deadlines(graph: &Graph) -> Result<()> {
    // The actuator waits for its trigger one servo cycle whatever its deadline says.
    for p in graph.processes.iter().filter(|p| p.kind != "actuator") {
        let (Release::Trigger(t), Some(deadline)) = (&p.release, p.deadline) else {
            continue;
        };
        for name in graph.publishers_of(t) {
            let (_, publisher) = graph.process_named(name)?;
            let Release::Periodic(period) = publisher.release else {
                continue;
            };
            if deadline < 2 * period {
                return Err(ConfigError {
                    path: graph.path.clone(),
                    line: p.line,
                    column: 1,
                    key: format!("{}.deadline", p.name),
                    message: format!(
                        "{deadline:?} is shorter than twice the period {period:?} of \"{name}\", which publishes its trigger {}, so a healthy \"{}\" would be released late; use at least {:?}",
                        t.name,
                        p.name,
                        2 * period
                    ),
                }
                .into());
            }
        }
    }
    Ok(())
}

/// The tactels per sample a slip process expects, against what reaches it.
fn tactel_counts(graph: &Graph) -> Result<()> {
    let publisher_of = |topic, reader: &ProcessSpec| {
        graph
            .processes
            .iter()
            .find(|p| p.outputs.contains(&topic) && reader.inputs.iter().any(|i| i.topic == topic))
    };
    for s in graph.processes.iter().filter(|p| p.kind == "slip") {
        let Some(t) = publisher_of(service::TACTILE_SAMPLE, s).filter(|t| t.kind == "tactile")
        else {
            continue;
        };
        let tactile: tactile::TactileParams = graph.params(t)?;
        let mut carried = (
            tactile.n_tactels,
            format!(
                "\"{}\" publishes samples of {} (its n_tactels)",
                t.name, tactile.n_tactels
            ),
        );
        if t.backend == "sim"
            && let Some(w) = publisher_of(service::WORLD_TACTILE, t).filter(|w| w.kind == "world")
        {
            let world: world::params::WorldParams = graph.params(w)?;
            let tactels = world
                .tactels
                .unwrap_or(world::WorldConfig::default().tactels);
            if tactile.n_tactels != tactels {
                return Err(graph
                    .params_error(
                        t,
                        "n_tactels",
                        format!(
                            "{} tactels, but the world \"{}\" it reads simulates {tactels} (its tactels); make them equal",
                            tactile.n_tactels, w.name
                        ),
                    )
                    .into());
            }
            carried = (
                tactels,
                format!(
                    "\"{}\" passes on the {tactels} of the world \"{}\" (its tactels)",
                    t.name, w.name
                ),
            );
        }
        let slip: slip::SlipParams = graph.params(s)?;
        if slip.n_tactels != carried.0 {
            return Err(graph
                .params_error(
                    s,
                    "n_tactels",
                    format!(
                        "{} tactels, but {}: every sample would be rejected; make them equal",
                        slip.n_tactels, carried.1
                    ),
                )
                .into());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;
    use std::path::Path;

    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

    use super::*;

    const SIM_CELL: &str = include_str!("../graphs/sim-cell.toml");
    const T42_CELL: &str = include_str!("../graphs/t42-cell.toml");
    const SMOKE: &str = include_str!("../graphs/smoke.toml");

    /// `src` parsed as if it were `launch/graphs/sim-cell.toml` on a 64-CPU machine, then
    /// checked as `deftgrip check` checks it.
    fn checked(src: &str) -> Result<Graph> {
        let g = Graph::parse(Path::new("sim-cell.toml"), src, None, 64)?;
        graph(&g)?;
        Ok(g)
    }

    fn refused(src: &str) -> ConfigError {
        match checked(src) {
            Ok(_) => panic!("accepted"),
            Err(e) => e
                .downcast::<ConfigError>()
                .unwrap_or_else(|e| panic!("not a located error: {e}")),
        }
    }

    /// `src` with the first occurrence of `from` (which must be there) replaced by `to`.
    fn with(src: &str, from: &str, to: &str) -> String {
        assert!(src.contains(from), "{from}");
        src.replacen(from, to, 1)
    }

    #[test]
    fn the_shipped_graphs_pass_every_check() {
        for src in [SIM_CELL, T42_CELL, SMOKE] {
            checked(src).unwrap();
        }
    }

    #[test]
    fn a_stall_watchdog_shorter_than_two_heartbeats_is_refused_where_it_is_written() {
        // Every process of the sim cell heartbeats at least every 100 ms.
        let e = refused(&with(SIM_CELL, "stall_ms = 600", "stall_ms = 150"));
        assert_eq!(
            (e.key.as_str(), e.line),
            ("supervisor.params.stall_ms", 28),
            "{e}"
        );
        assert!(
            e.message.starts_with("150 ms is shorter than twice the longest a healthy \"world\" goes between two heartbeats (the heartbeat period 100ms)"),
            "{e}"
        );
        assert!(e.message.ends_with("use at least 200 ms"), "{e}");
        checked(&with(SIM_CELL, "stall_ms = 600", "stall_ms = 200")).unwrap();
        // A process with a period above the heartbeat's heartbeats once per period.
        let slow = with(SIM_CELL, "period = \"33 ms\"", "period = \"250 ms\"");
        let slow = with(&slow, "deadline = \"200 ms\"", "deadline = \"600 ms\"");
        let slow = with(&slow, "stall_ms = 600", "stall_ms = 450");
        let e = refused(&slow);
        assert!(
            e.message
                .contains("\"camera\" goes between two heartbeats (its period 250ms)"),
            "{e}"
        );
        assert!(e.message.ends_with("use at least 500 ms"), "{e}");
    }

    #[test]
    fn a_hang_timeout_below_the_stall_timeout_is_refused() {
        let e = refused(&with(SIM_CELL, "hang_ms = 2000", "hang_ms = 500"));
        assert_eq!(
            (e.key.as_str(), e.line),
            ("supervisor.params.hang_ms", 29),
            "{e}"
        );
        assert!(e.message.contains("shorter than stall_ms = 600 ms"), "{e}");
    }

    #[test]
    fn a_job_that_names_no_process_is_refused() {
        let e = refused(&with(SIM_CELL, "job = [\"grasp\"]", "job = [\"grasper\"]"));
        assert_eq!(e.key, "supervisor.params.job");
        assert!(
            e.message
                .contains("\"grasper\" is neither the name nor the kind"),
            "{e}"
        );
        assert!(
            e.message.contains("the graph has: world, camera, vision"),
            "{e}"
        );
    }

    #[test]
    fn a_misspelt_supervisor_key_is_found_by_check() {
        let e = refused(&with(SIM_CELL, "stall_ms = 600", "stall_mss = 600"));
        assert_eq!(e.key, "supervisor.params.stall_mss");
        assert!(e.message.contains("unknown field `stall_mss`"), "{e}");
    }

    #[test]
    fn a_command_watchdog_shorter_than_two_refreshes_is_refused() {
        // The grasp refreshes every max(refresh_ms = 20, period 10 ms) = 20 ms.
        let src = with(
            SIM_CELL,
            "crush_guard_n = 6.0\nhold_floor_n = 0.3\nopen",
            "crush_guard_n = 6.0\nwatchdog_ms = 39\nhold_floor_n = 0.3\nopen",
        );
        let e = refused(&src);
        assert_eq!(e.key, "actuator.params.safety.watchdog_ms");
        assert!(
            e.message.starts_with(
                "39 ms is shorter than twice the 20ms at which \"grasp\" refreshes its command"
            ),
            "{e}"
        );
        assert!(e.message.ends_with("use at least 40 ms"), "{e}");
        checked(&src.replace("watchdog_ms = 39", "watchdog_ms = 40")).unwrap();
        // No refresh: the watchdog's HOLD is what the graph asks for.
        checked(&with(
            &src,
            "path_margin = 1.15",
            "path_margin = 1.15\nrefresh_ms = 0",
        ))
        .unwrap();
    }

    #[test]
    fn a_trigger_deadline_shorter_than_two_periods_of_its_publisher_is_refused() {
        let e = refused(&with(
            SIM_CELL,
            "deadline = \"20 ms\"",
            "deadline = \"15 ms\"",
        ));
        assert_eq!((e.key.as_str(), e.line), ("slip.deadline", 152), "{e}");
        assert!(
            e.message.starts_with("15ms is shorter than twice the period 10ms of \"tactile\", which publishes its trigger tactile/sample"),
            "{e}"
        );
    }

    #[test]
    fn a_slip_regulator_expecting_another_tactel_count_is_refused() {
        // The slip entry's n_tactels is the second "n_tactels = 2" of the file.
        let at = SIM_CELL.match_indices("n_tactels = 2").nth(1).unwrap().0;
        let src = format!("{}n_tactels = 3{}", &SIM_CELL[..at], &SIM_CELL[at + 13..]);
        let e = refused(&src);
        assert_eq!(e.key, "slip.params.n_tactels");
        assert_eq!(
            e.message,
            "3 tactels, but \"tactile\" passes on the 2 of the world \"world\" (its tactels): every sample would be rejected; make them equal"
        );
        let e = refused(&with(SIM_CELL, "n_tactels = 2", "n_tactels = 3"));
        assert_eq!(e.key, "tactile.params.n_tactels");
        assert!(
            e.message
                .contains("the world \"world\" it reads simulates 2"),
            "{e}"
        );
    }

    /// One mutation of a graph file's text: a line deleted, duplicated or cut, its value
    /// replaced, or bytes inserted.
    #[derive(Debug, Clone)]
    enum Mutation {
        Delete(usize),
        Duplicate(usize),
        Value(usize, String),
        Cut(usize),
        Insert(usize, Vec<u8>),
    }

    /// Values that sit on the edges of what some key accepts.
    const EDGES: &[&str] = &[
        "0",
        "-1",
        "1e308",
        "-1e308",
        "nan",
        "inf",
        "-inf",
        "18446744073709551615",
        "9223372036854775807",
        "-9223372036854775808",
        "\"0 ns\"",
        "\"0.1 ns\"",
        "\"99999999999999999999 s\"",
        "\"\"",
        "\"../../x\"",
        "\"a/../b\"",
        "[]",
        "{}",
        "true",
        "[[[[1]]]]",
        "\"\\u0000\"",
    ];

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            any::<usize>().prop_map(Mutation::Delete),
            any::<usize>().prop_map(Mutation::Duplicate),
            (any::<usize>(), proptest::sample::select(EDGES))
                .prop_map(|(l, v)| Mutation::Value(l, v.to_string())),
            (any::<usize>(), any::<i64>()).prop_map(|(l, v)| Mutation::Value(l, v.to_string())),
            (any::<usize>(), any::<f64>()).prop_map(|(l, v)| Mutation::Value(l, format!("{v:?}"))),
            (any::<usize>(), 0usize..200_000)
                .prop_map(|(l, n)| Mutation::Value(l, format!("\"{}\"", "x".repeat(n)))),
            any::<usize>().prop_map(Mutation::Cut),
            (
                any::<usize>(),
                proptest::collection::vec(any::<u8>(), 1..16)
            )
                .prop_map(|(at, b)| Mutation::Insert(at, b)),
        ]
    }

    fn apply(src: &str, mutations: &[Mutation]) -> String {
        let mut lines: Vec<String> = src.lines().map(str::to_string).collect();
        let mut text = None::<String>;
        for m in mutations {
            let n = lines.len().max(1);
            match m {
                Mutation::Delete(l) if !lines.is_empty() => {
                    lines.remove(l % n);
                }
                Mutation::Duplicate(l) if !lines.is_empty() => {
                    let line = lines[l % n].clone();
                    lines.insert(l % n, line);
                }
                Mutation::Value(l, v) if !lines.is_empty() => {
                    // The next line from `l` on that sets a key.
                    if let Some(i) = (0..lines.len())
                        .map(|k| (l % n + k) % n)
                        .find(|&i| lines[i].contains(" = "))
                    {
                        let key = lines[i].split(" = ").next().unwrap_or("").to_string();
                        lines[i] = format!("{key} = {v}");
                    }
                }
                Mutation::Cut(at) => {
                    let joined = lines.join("\n");
                    let mut cut = at % (joined.len() + 1);
                    while !joined.is_char_boundary(cut) {
                        cut -= 1;
                    }
                    text = Some(joined[..cut].to_string());
                }
                Mutation::Insert(at, bytes) => {
                    let joined = text.take().unwrap_or_else(|| lines.join("\n"));
                    let mut b = joined.into_bytes();
                    let at = at % (b.len() + 1);
                    b.splice(at..at, bytes.iter().copied());
                    text = Some(String::from_utf8_lossy(&b).into_owned());
                }
                _ => {}
            }
            if let Some(t) = text.take() {
                lines = t.lines().map(str::to_string).collect();
            }
        }
        lines.join("\n")
    }

    #[test]
    fn ten_thousand_mutations_of_the_shipped_graphs_are_accepted_or_refused_never_a_panic() {
        let config = Config {
            cases: 10_000,
            failure_persistence: None,
            ..Config::default()
        };
        let seed = *b"deftgrip check: mutated graphs!!";
        let mut runner =
            TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &seed));
        let strategy = (0..3usize, proptest::collection::vec(mutation(), 1..4));
        let (cases, accepted) = (Cell::new(0u32), Cell::new(0u32));
        runner
            .run(&strategy, |(which, mutations)| {
                let src = apply([SIM_CELL, T42_CELL, SMOKE][which], &mutations);
                cases.set(cases.get() + 1);
                match checked(&src) {
                    Ok(_) => accepted.set(accepted.get() + 1),
                    // Every refusal says something about the file.
                    Err(e) => prop_assert!(!e.to_string().is_empty()),
                }
                Ok(())
            })
            .unwrap();
        eprintln!(
            "{} mutated graphs: {} accepted, {} refused",
            cases.get(),
            accepted.get(),
            cases.get() - accepted.get()
        );
        assert!(cases.get() >= 10_000);
        // The mutations reach past the parser: some leave a valid graph, most do not.
        assert!(
            accepted.get() > 100 && accepted.get() < cases.get() / 2,
            "{} accepted",
            accepted.get()
        );
    }
}
