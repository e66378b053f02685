//! The fault-injection suite on the whole simulated cell (`tests/graphs/pick-faults.toml`, a
//! one-object copy of `launch/graphs/sim-cell.toml`): each fault is injected while the object
//! is held during transport (`grasp/phase` says Transport), and each test judges by the world's
//! ground truth (`world/truth`, read-only: not dropped, not crushed) and by the supervisor's
//! event log (detected, and with the right reaction). Time bounds only stop hung tests.
//!
//! `cargo test -p deftgrip-supervisor --test pick_faults -- --ignored fault_table` runs every
//! scenario once more and writes the measured table to `docs/faults.md`.

mod common;

use std::path::PathBuf;
use std::process::Child;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bytemuck::Zeroable;
use common::{Cell, alive, signal, wait_for};
use runtime::{Input, Node, Output, monotonic_ns};
use serde_json::Value;
use shm_types::{
    ActuatorState, ArmState, CommandCause, GripCommand, GripMode, Heartbeat, Phase, PhaseEvent,
    ProcessState, SlipState, Stamp, TactileSample, WorldTruth, service,
};

/// The cell's graph; the tests add world params and supervisor settings.
const GRAPH: &str = include_str!("graphs/pick-faults.toml");
/// Kills every process of a test that runs longer.
const LIMIT: Duration = Duration::from_secs(90);
/// How long a test waits for the object to be in transport.
const TO_TRANSPORT: Duration = Duration::from_secs(60);

/// One row of the fault table.
#[derive(Debug, Clone)]
struct Row {
    fault: String,
    expected: &'static str,
    /// Injection to the supervisor's detection, ms (`None`: nothing to detect, or not seen).
    detection_ms: Option<f64>,
    /// Injection to the safe-state order (or, for the actuator's own watchdog, to its HOLD), ms.
    safe_state_ms: Option<f64>,
    /// Restart time the supervisor measured, ms.
    restart_ms: Option<f64>,
    dropped: bool,
    crushed: bool,
}

/// Everything a running cell gives a test.
struct Pick {
    cell: Cell,
    sup: Option<Child>,
    probe: Node,
    phase: Input<PhaseEvent>,
    truth: Input<WorldTruth>,
    actuator: Input<ActuatorState>,
    /// When the actuator applied an Open (its `applied_ns`), every time it did.
    opens: Vec<u64>,
    /// Every truth flag seen so far.
    flags_seen: u32,
    last_truth: Option<WorldTruth>,
    /// Phases entered, in order.
    phases: Vec<Phase>,
}

impl Pick {
    /// Starts the cell: `world` lines go into the world's params, `settings` into the
    /// supervisor's (default here: `stall_ms` 1000, `hang_ms` 3000, so that a loaded machine
    /// does not stall the cell before the fault is injected).
    fn start(name: &str, world: &str, settings: &str) -> Pick {
        Pick::start_env(name, world, settings, &[])
    }

    /// [`Pick::start`] with environment variables for the supervisor and the graph.
    fn start_env(name: &str, world: &str, settings: &str, env: &[(&str, &str)]) -> Pick {
        Pick::start_with(name, world, settings, env, None).0
    }

    /// [`Pick::start_env`], with the arm run through a fake controller's `protocol` when given
    /// (`arm::cell::through_protocol`); returns the fake's control port too.
    fn start_with(
        name: &str,
        world: &str,
        settings: &str,
        env: &[(&str, &str)],
        protocol: Option<arm::cell::Protocol>,
    ) -> (Pick, u16) {
        let cell = Cell::new(name, LIMIT);
        let settings = if settings.is_empty() {
            "stall_ms = 1000\nhang_ms = 3000"
        } else {
            settings
        };
        let text = GRAPH
            .replacen(
                "publish_hz = 500.0\n",
                &format!("publish_hz = 500.0\n{world}\n"),
                1,
            )
            .replacen(
                "job = [\"grasp\"]\n",
                &format!("job = [\"grasp\"]\n{settings}\n"),
                1,
            );
        let mut control = 0;
        let text = match protocol {
            None => text,
            Some(protocol) => {
                let mut doc: toml::Table = toml::from_str(&text).unwrap();
                let ports = arm::cell::CellPorts {
                    controller: [free_port(), free_port(), free_port()],
                    control: free_port(),
                };
                control = ports.control;
                arm::cell::through_protocol(&mut doc, protocol, ports).unwrap();
                toml::to_string(&doc).unwrap()
            }
        };
        let graph = cell.graph("pick.toml", &text);
        let probe = Node::open(&cell.prefix, "probe", 90).unwrap();
        let phase = Input::new(&probe, service::PHASE, None).unwrap();
        let truth = Input::new(&probe, service::WORLD_TRUTH, None).unwrap();
        let actuator = Input::new(&probe, service::ACTUATOR_STATE, None).unwrap();
        let sup = cell.supervisor_env(&graph, "run", &[], env);
        let pick = Pick {
            cell,
            sup: Some(sup),
            probe,
            phase,
            truth,
            actuator,
            opens: Vec::new(),
            flags_seen: 0,
            last_truth: None,
            phases: Vec::new(),
        };
        (pick, control)
    }

    /// Starts the cell and waits until the object is in transport (see [`Pick::until_transport`]).
    /// A cell that goes to the safe state before (a stall of the machine, no fault injected
    /// yet) or that lost the object at the lift is started again, up to three times.
    fn in_transport(name: &str, world: &str, settings: &str) -> (Pick, u64) {
        Pick::in_transport_env(name, world, settings, &[])
    }

    /// [`Pick::in_transport`] with environment variables for the supervisor and the graph.
    fn in_transport_env(
        name: &str,
        world: &str,
        settings: &str,
        env: &[(&str, &str)],
    ) -> (Pick, u64) {
        for attempt in 1..=3 {
            let mut p = Pick::start_env(&format!("{name}{attempt}"), world, settings, env);
            match p.until_transport() {
                Some(t0) => return (p, t0),
                None => {
                    let stalls: Vec<String> = p
                        .events()
                        .iter()
                        .filter(|e| {
                            e["kind"] == "fault"
                                && e["reaction"]
                                    .as_str()
                                    .is_some_and(|r| r.starts_with("HOLD"))
                        })
                        .map(|e| format!("{} {}: {}", e["what"], e["process"], e["detail"]))
                        .collect();
                    eprintln!(
                        "{name}: no held transport (attempt {attempt}); safe-state orders: {stalls:?}"
                    );
                    p.stop();
                }
            }
        }
        panic!("{name}: the cell never reached a held transport without a safe state");
    }

    /// Reads what arrived on the phase and truth topics.
    fn poll(&mut self) {
        let now = monotonic_ns();
        while let Ok(Some(t)) = self.truth.receive(now) {
            self.flags_seen |= t.flags;
            self.last_truth = Some(t);
        }
        while let Ok(Some(a)) = self.actuator.receive(now) {
            if a.mode == GripMode::Open.code() {
                self.opens.push(a.applied_ns);
            }
        }
        while let Ok(Some(p)) = self.phase.receive(now) {
            if let Ok(ph) = Phase::try_from(p.to) {
                self.phases.push(ph);
            }
        }
    }

    /// Watches the cell for `d`.
    fn watch(&mut self, d: Duration) {
        let until = Instant::now() + d;
        while Instant::now() < until {
            self.poll();
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Waits until the object is in transport; the time it was seen, CLOCK_MONOTONIC;
    /// `None` when the cell went to the safe state first or the object is not held.
    fn until_transport(&mut self) -> Option<u64> {
        let until = Instant::now() + TO_TRANSPORT;
        while !self.phases.contains(&Phase::Transport) {
            if self.phases.contains(&Phase::SafeHold) {
                return None;
            }
            assert!(
                Instant::now() < until,
                "no Transport within {TO_TRANSPORT:?}; phases {:?}; log {:#?}",
                self.phases,
                self.cell.events("run")
            );
            self.poll();
            std::thread::sleep(Duration::from_millis(2));
        }
        // Well inside the transport, the object lifted and carried. An object that slipped out
        // at the lift, or is sliding out (more than 3 mm relative to the pads), before any
        // fault, is a failed set-up: the caller starts again. A low grip at the lift lets the
        // egg slide out slowly in some runs whatever fault follows (the grip policy's issue,
        // not the fault's), as in the CPU-hog row.
        self.watch(Duration::from_millis(150));
        let slid_mm = self.last_truth.map_or(0.0, |t| t.slip_mm);
        if !self.held() || slid_mm > 3.0 {
            eprintln!(
                "not held, or sliding, in transport ({slid_mm:.1} mm): {:?}",
                self.last_truth
            );
            return None;
        }
        Some(monotonic_ns())
    }

    fn held(&self) -> bool {
        self.last_truth
            .is_some_and(|t| t.flags & WorldTruth::HELD != 0)
    }

    fn dropped(&self) -> bool {
        self.flags_seen & WorldTruth::DROPPED != 0
    }

    fn crushed(&self) -> bool {
        self.flags_seen & (WorldTruth::CRUSHED | WorldTruth::DAMAGED) != 0
    }

    /// The pid the supervisor started `process` with.
    fn pid(&self, process: &str) -> u32 {
        self.cell.pid_of("run", process)
    }

    fn events(&self) -> Vec<Value> {
        self.cell.events("run")
    }

    /// The first event `what` of `process` detected after `after_ns`, waiting up to `limit`.
    fn event_after(
        &mut self,
        what: &str,
        process: Option<&str>,
        after_ns: u64,
        limit: Duration,
    ) -> Value {
        let until = Instant::now() + limit;
        loop {
            if let Some(e) = self.find(what, process, after_ns) {
                return e;
            }
            assert!(
                Instant::now() < until,
                "no event \"{what}\" of {process:?} within {limit:?}; log {:#?}",
                self.events()
            );
            self.watch(Duration::from_millis(20));
        }
    }

    fn find(&self, what: &str, process: Option<&str>, after_ns: u64) -> Option<Value> {
        self.events().into_iter().find(|e| {
            e["what"] == what
                && process.is_none_or(|p| e["process"] == p)
                && e["detected_ns"].as_u64().is_some_and(|t| t >= after_ns)
        })
    }

    /// Asserts the object is neither dropped nor crushed, and still held when `held`.
    fn assert_safe(&self, held: bool) {
        assert!(!self.dropped(), "dropped: {:?}", self.last_truth);
        assert!(!self.crushed(), "crushed or damaged: {:?}", self.last_truth);
        if held {
            assert!(self.held(), "not held: {:?}", self.last_truth);
        }
    }

    /// Stops the supervisor (SIGTERM) and its graph.
    fn stop(&mut self) {
        if let Some(mut sup) = self.sup.take() {
            signal(sup.id(), libc::SIGTERM);
            assert!(
                wait_for(&mut sup, Duration::from_secs(30)).is_some(),
                "the supervisor did not stop"
            );
        }
    }

    /// Stops the cell and completes `row` with the world's truth over the whole run.
    fn finish(&mut self, row: Row) -> Row {
        self.stop();
        Row {
            dropped: self.dropped(),
            crushed: self.crushed(),
            ..row
        }
    }

    fn row(&self, fault: &str, expected: &'static str) -> Row {
        Row {
            fault: fault.into(),
            expected,
            detection_ms: None,
            safe_state_ms: None,
            restart_ms: None,
            dropped: self.dropped(),
            crushed: self.crushed(),
        }
    }
}

fn ms_since(e: &Value, t0: u64) -> f64 {
    e["detected_ns"].as_u64().unwrap().saturating_sub(t0) as f64 / 1e6
}

/// A critical process's fault: detected, HOLD + FreezeArm ordered, restarted, recovered.
fn expect_hold(p: &mut Pick, process: &str, what: &str, t0: u64, row: &mut Row) {
    let fault = p.event_after(what, Some(process), t0, Duration::from_secs(10));
    assert!(
        fault["reaction"]
            .as_str()
            .unwrap()
            .starts_with("HOLD + freeze arm"),
        "{fault}"
    );
    let order = p.event_after("safe_state", None, t0, Duration::from_secs(5));
    assert!(
        order["detail"]
            .as_str()
            .unwrap()
            .contains("HOLD and FreezeArm"),
        "{order}"
    );
    row.detection_ms = Some(ms_since(&fault, t0));
    row.safe_state_ms = Some(ms_since(&order, t0));
}

fn restart_of(p: &mut Pick, process: &str, t0: u64) -> f64 {
    let rec = p.event_after("recovered", Some(process), t0, Duration::from_secs(15));
    rec["restart_ms"].as_f64().expect("a restart time")
}

/// SIGKILL of a critical process in transport: HOLD + FreezeArm, restart, Resume; the grasp
/// machine enters SafeHold and the hand never opens; the object stays held.
fn kill_critical(process: &str) -> Row {
    let (mut p, _) = Pick::in_transport(&format!("kill_{process}"), "", "");
    let commands: Input<GripCommand> = Input::new(&p.probe, service::GRIP_COMMAND, None).unwrap();
    let pid = p.pid(process);
    p.poll();
    let phases_before = p.phases.len();
    let t0 = monotonic_ns();
    assert!(signal(pid, libc::SIGKILL));
    let expected = match process {
        "grasp" => {
            "HOLD + freeze arm; restart; the new grasp adopts the held grip (SafeHold, never opens); Resume"
        }
        "arm" => "HOLD + freeze arm (grasp SafeHold); restart; Resume",
        _ => "HOLD + freeze arm; restart; Resume",
    };
    let mut row = p.row(&format!("SIGKILL {process}"), expected);
    expect_hold(&mut p, process, "died", t0, &mut row);
    row.restart_ms = Some(restart_of(&mut p, process, t0));
    p.event_after("resume", None, t0, Duration::from_secs(10));
    p.watch(Duration::from_millis(1500));
    p.assert_safe(true);
    // Grasp, old or (for its own kill) restarted, holds in SafeHold: no new approach, no place,
    // and the actuator never opened the hand.
    let after = &p.phases[phases_before..];
    assert!(
        after.contains(&Phase::SafeHold),
        "phases after the kill: {after:?}"
    );
    assert!(
        !after
            .iter()
            .any(|ph| matches!(ph, Phase::Approach | Phase::Place | Phase::Release)),
        "phases after the kill: {after:?}"
    );
    assert!(
        p.opens.iter().all(|&t| t < t0),
        "the hand was opened after the kill: {:?}",
        p.opens
    );
    // The grip commands now: SafeHold's HOLD at the grip that was held (above the hold floor,
    // 0.3 N; a grasp restarted without adopting the grip would hold at the floor or send
    // nothing), from the grasp that runs now (for its own kill: the new instance).
    let grasp_pid = p
        .events()
        .into_iter()
        .rfind(|e| e["what"] == "started" && e["process"] == "grasp")
        .and_then(|e| {
            e["detail"]
                .as_str()?
                .trim_start_matches("pid ")
                .parse::<u32>()
                .ok()
        })
        .unwrap();
    // The last half second (each publisher's connection keeps its own newest 16 commands; a
    // dead grasp's stay until its resources are removed).
    let now = monotonic_ns();
    let mut last = Vec::new();
    while let Ok(Some(c)) = commands.receive(now) {
        if c.stamp.publish_ns + 500_000_000 > now {
            last.push(c);
        }
    }
    assert!(
        last.len() >= 10,
        "the standing command is not refreshed: {} in the last 500 ms",
        last.len()
    );
    let seen: Vec<String> = last
        .iter()
        .map(|c| {
            format!(
                "pid {} mode {} {:.2} N at {:.0} ms",
                c.stamp.epoch,
                c.mode,
                c.force_n,
                c.stamp.publish_ns.saturating_sub(t0) as f64 / 1e6
            )
        })
        .collect();
    for c in &last {
        assert!(
            c.mode == GripMode::Hold.code() && c.force_n > 0.35 && c.stamp.epoch == grasp_pid,
            "not SafeHold's HOLD of the held grip by grasp pid {grasp_pid}: {seen:#?}\nevents {:#?}\ngrasp.log {}",
            p.events()
                .iter()
                .filter(|e| e["process"] == "grasp")
                .collect::<Vec<_>>(),
            std::fs::read_to_string(p.cell.path("run").join("grasp.log")).unwrap_or_default()
        );
    }
    eprintln!(
        "{process}: SafeHold holds {:.2} N",
        last[last.len() - 1].force_n
    );
    p.stop();
    row.dropped = p.dropped();
    row.crushed = p.crushed();
    row
}

/// SIGKILL of a process that is not critical while tactile sensing is on (vision, camera), in
/// transport: continue degraded, restart; the pick goes on to its place and the job ends.
fn kill_degraded(process: &str) -> Row {
    let (mut p, _) = Pick::in_transport(&format!("kill_{process}"), "", "");
    let pid = p.pid(process);
    let t0 = monotonic_ns();
    assert!(signal(pid, libc::SIGKILL));
    let died = p.event_after("died", Some(process), t0, Duration::from_secs(10));
    assert!(
        died["reaction"]
            .as_str()
            .unwrap()
            .starts_with(&format!("continue degraded without {process}")),
        "{died}"
    );
    let expected = if process == "camera" {
        "continue degraded (vision without frames); restart"
    } else {
        "continue degraded; restart"
    };
    let mut row = p.row(&format!("SIGKILL {process}"), expected);
    row.detection_ms = Some(ms_since(&died, t0));
    // The pick goes on to its end: placed, released, the job done, no safe state.
    let sup = p.sup.as_mut().unwrap();
    let status = wait_for(sup, Duration::from_secs(40)).expect("the job ended");
    p.sup = None;
    p.poll();
    assert!(status.success(), "{}", p.cell.stderr("run"));
    assert!(p.phases.contains(&Phase::Release), "{:?}", p.phases);
    assert!(p.find("safe_state", None, 0).is_none(), "{:#?}", p.events());
    // Restarted: started again, and (when its first heartbeat came before the job's end) the
    // restart time measured.
    assert!(
        p.find("started", Some(process), t0).is_some(),
        "{process} was not restarted: {:#?}",
        p.events()
    );
    row.restart_ms = p
        .find("recovered", Some(process), t0)
        .and_then(|e| e["restart_ms"].as_f64());
    assert!(!p.dropped() && !p.crushed(), "{:?}", p.last_truth);
    row.dropped = p.dropped();
    row.crushed = p.crushed();
    row
}

/// SIGKILL of the world in transport. The world process is the simulated robot and its
/// physics: killing it is losing the robot, so there is no ground truth while it is dead, and
/// the restarted world is a new simulation (the object back at its start pose). What the cell
/// can assert: held, not dropped, not crushed up to the kill; the supervisor's HOLD + freeze,
/// restart and Resume; no other process dies of the world's absence (their inputs go stale and
/// are refused); the new world runs and crushes nothing; grasp stays in SafeHold and the hand
/// is not opened.
fn kill_world() -> Row {
    let (mut p, _) = Pick::in_transport("kill_world", "", "");
    let pid = p.pid("world");
    p.poll();
    let phases_before = p.phases.len();
    assert!(p.held(), "not held at the kill: {:?}", p.last_truth);
    let (dropped, crushed) = (p.dropped(), p.crushed());
    let t0 = monotonic_ns();
    assert!(signal(pid, libc::SIGKILL));
    let mut row = p.row(
        "SIGKILL world (the simulated robot)",
        "HOLD + freeze arm; restart (a new simulation); Resume; grasp SafeHold",
    );
    expect_hold(&mut p, "world", "died", t0, &mut row);
    row.restart_ms = Some(restart_of(&mut p, "world", t0));
    p.event_after("resume", None, t0, Duration::from_secs(10));
    // From here on the truth is the new world's.
    p.poll();
    p.flags_seen = 0;
    p.last_truth = None;
    p.watch(Duration::from_millis(1500));
    let t = p
        .last_truth
        .expect("the restarted world publishes its truth");
    assert_eq!(
        t.flags & (WorldTruth::CRUSHED | WorldTruth::DAMAGED),
        0,
        "{t:?}"
    );
    assert!(!p.crushed(), "{:?}", p.last_truth);
    let others: Vec<Value> = p
        .events()
        .into_iter()
        .filter(|e| {
            e["what"] == "died"
                && e["process"] != "world"
                && e["detected_ns"].as_u64().is_some_and(|d| d >= t0)
        })
        .collect();
    assert!(others.is_empty(), "died with the world: {others:#?}");
    let after = &p.phases[phases_before..];
    assert!(
        after.contains(&Phase::SafeHold),
        "phases after the kill: {after:?}"
    );
    assert!(
        p.opens.iter().all(|&o| o < t0),
        "the hand was opened after the kill: {:?}",
        p.opens
    );
    p.stop();
    row.dropped = dropped;
    row.crushed = crushed;
    row
}

/// The pause of the slip states the last spike test measured, tenths of a millisecond (for
/// the fault table's note).
static SPIKE_GAP_MS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// A 100 ms busy spike inside one step of the slip regulator, in transport, injected through
/// the runtime's fault-injection hook (`DEFTGRIP_FAULT_SPIKE_MS=100`, then SIGUSR1 to the slip
/// process): the step overruns its 20 ms deadline; the supervisor logs the deadline miss from
/// the health report; it is not a stall (heartbeats pause under 300 ms) and orders no safe
/// state; slip states flow again and the object stays held.
fn slip_spike() -> Row {
    let (mut p, t0) = Pick::in_transport_env(
        "spike",
        "",
        // The supervisor's defaults: a stall from 300 ms, a hang from 1 s.
        "stall_ms = 300\nhang_ms = 1000",
        &[(runtime::cycle::FAULT_SPIKE_ENV, "100")],
    );
    let states: Input<SlipState> = Input::new(&p.probe, service::SLIP_STATE, None).unwrap();
    let mut published = Vec::new();
    let watch = |p: &mut Pick, d: Duration, out: &mut Vec<u64>| {
        let until = Instant::now() + d;
        while Instant::now() < until {
            while let Ok(Some(s)) = states.receive(monotonic_ns()) {
                out.push(s.stamp.publish_ns);
            }
            p.watch(Duration::from_millis(2));
        }
    };
    watch(&mut p, Duration::from_millis(200), &mut published);
    let pid = p.pid("slip");
    let t1 = monotonic_ns();
    assert!(signal(pid, libc::SIGUSR1));
    watch(&mut p, Duration::from_millis(1500), &mut published);
    // The spike happened in the running process: its slip states paused for about 100 ms.
    let gap_ms = published
        .windows(2)
        .filter(|w| w[1] >= t1)
        .map(|w| (w[1] - w[0]) as f64 / 1e6)
        .fold(0.0, f64::max);
    assert!(
        gap_ms >= 90.0,
        "no pause of the slip states after SIGUSR1 (largest gap {gap_ms:.1} ms)"
    );
    let resumed = published.iter().filter(|&&t| t > t1 + 200_000_000).count();
    assert!(resumed >= 50, "slip states did not flow again: {resumed}");
    let miss = p.event_after("deadline", Some("slip"), t1, Duration::from_secs(5));
    assert!(
        miss["detail"].as_str().unwrap().contains("deadline miss"),
        "{miss}"
    );
    for what in ["stalled", "hung", "died", "safe_state"] {
        assert!(
            p.find(what, None, t0).is_none(),
            "{what} after the spike: {:#?}",
            p.events()
        );
    }
    // Held still, or placed by the grasp machine as a pick without faults is.
    p.assert_safe(false);
    assert!(
        p.held() || p.phases.contains(&Phase::Place),
        "neither held nor placed after the spike: {:?}; phases {:?}",
        p.last_truth,
        p.phases
    );
    p.stop();
    // The budgets hold in a quiet run; the fault's own lateness is still counted: the slip
    // step that spun broke its deadline (the samples that queued meanwhile are older than
    // slip's max_age and refused, so no late slip state comes of them).
    let summary = p.cell.summary("run");
    let slip = summary["processes"]
        .as_array()
        .and_then(|ps| ps.iter().find(|x| x["name"] == "slip"))
        .cloned()
        .unwrap_or_default();
    assert!(
        slip["deadline_misses"].as_u64().unwrap_or(0) >= 1
            && summary["violations"].as_u64() >= Some(1),
        "the spike is not counted: slip {slip}; {} violations",
        summary["violations"]
    );
    eprintln!("spike: slip states paused {gap_ms:.1} ms");
    SPIKE_GAP_MS.store((gap_ms * 10.0) as u64, Ordering::Relaxed);
    let mut row = p.row(
        "100 ms busy spike in a slip step",
        "deadline miss logged (health report); no stall, no safe state; the path recovers",
    );
    row.detection_ms = Some(ms_since(&miss, t1));
    row
}

/// The supervisor dies in transport: the graph keeps running; then the grasp process dies too
/// and the actuator's own command watchdog goes to HOLD.
fn kill_supervisor() -> Row {
    let (mut p, _) = Pick::in_transport("kill_sup", "", "");
    let pids: Vec<(String, u32)> = ["world", "tactile", "slip", "grasp", "actuator", "arm"]
        .iter()
        .map(|n| (n.to_string(), p.pid(n)))
        .collect();
    let mut sup = p.sup.take().unwrap();
    let t0 = monotonic_ns();
    let _ = sup.kill();
    let _ = sup.wait();
    // Every child is told to stop (PR_SET_PDEATHSIG, SIGTERM) and stops as it would at the end
    // of a run: the actuator keeps the last grip (a real servo holds it with torque on), the
    // arm stops. `supervisor_death.rs` checks the hand and what is left in shared memory.
    let until = Instant::now() + Duration::from_secs(10);
    while pids.iter().any(|(_, pid)| alive(*pid)) && Instant::now() < until {
        p.poll();
        std::thread::sleep(Duration::from_millis(2));
    }
    let gone_ms = (monotonic_ns() - t0) as f64 / 1e6;
    for (n, pid) in &pids {
        assert!(!alive(*pid), "{n} outlived its supervisor by 10 s");
    }
    assert!(
        p.opens.iter().all(|&t| t < t0),
        "the hand was opened after the supervisor's death: {:?}",
        p.opens
    );
    // The world's last truth, up to its own stop: held, neither dropped nor crushed.
    p.assert_safe(true);
    let mut row = p.row(
        "SIGKILL supervisor in transport",
        "every child ends with it (SIGTERM by PR_SET_PDEATHSIG); the hand keeps its grip, never opens",
    );
    row.safe_state_ms = Some(gone_ms);
    row
}

/// SIGSTOP of the supervisor for 2 s in transport, then SIGCONT: the graph runs on meanwhile
/// (nothing needs the supervisor to hold or to move), and the supervisor, seeing that it was the
/// one that stood still, blames no process for it.
fn sigstop_supervisor() -> Row {
    let (mut p, t0) = Pick::in_transport("stop_sup", "", "");
    let sup = p.sup.as_ref().unwrap().id();
    assert!(signal(sup, libc::SIGSTOP));
    p.watch(Duration::from_secs(2));
    signal(sup, libc::SIGCONT);
    p.watch(Duration::from_secs(3));
    p.assert_safe(false);
    let stalls: Vec<Value> = p
        .events()
        .into_iter()
        .filter(|e| {
            e["kind"] == "fault"
                && e["detected_ns"].as_u64().is_some_and(|t| t >= t0)
                && (e["what"] == "stalled" || e["what"] == "hung")
        })
        .collect();
    assert!(
        stalls.is_empty(),
        "processes blamed for the supervisor's own stop: {stalls:#?}"
    );
    let row = p.row(
        "SIGSTOP supervisor 2 s in transport",
        "none: the graph runs on; the supervisor blames no process for its own stop",
    );
    p.finish(row)
}

/// Where Debian's libfaketime (package `libfaketime`, installed by `launch/deftgrip test`) is.
const LIBFAKETIME: &str = "/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1";

/// Seconds of the day of an event's `detected_wall` ("YYYY-MM-DDTHH:MM:SS…").
fn seconds_of_day(iso: &str) -> i64 {
    let hms: Vec<i64> = iso[11..19].split(':').map(|x| x.parse().unwrap()).collect();
    hms[0] * 3600 + hms[1] * 60 + hms[2]
}

/// How far the wall clock the supervisor reads is ahead of this test's, seconds: from the
/// `foreign_node` security event a node named `name` that joins the graph's prefix leaves.
fn wall_offset_s(p: &mut Pick, name: &str) -> i64 {
    let t = monotonic_ns();
    let stranger = Node::open(&p.cell.prefix, name, 93).unwrap();
    let e = p.event_after("foreign_node", Some(name), t, Duration::from_secs(10));
    drop(stranger);
    let theirs = seconds_of_day(e["detected_wall"].as_str().unwrap());
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs() as i64;
    let d = (theirs - now % 86_400).rem_euclid(86_400);
    if d > 43_200 { d - 86_400 } else { d }
}

/// The wall clock jumps an hour ahead in transport, then an hour back (libfaketime's
/// CLOCK_REALTIME offset, read from a file the test rewrites; CLOCK_MONOTONIC untouched), for
/// the supervisor: the graph's only reader of the wall clock (`runtime::clock::wall_ns`, for
/// event and file times). Stamps, ages, deadlines and stall detection run on CLOCK_MONOTONIC,
/// so nothing is stale, stalled or held, and the events' wall times follow the jump.
fn wall_clock_jump() -> Row {
    assert!(
        std::path::Path::new(LIBFAKETIME).exists(),
        "{LIBFAKETIME} is missing: install Debian's libfaketime (`./launch/deftgrip test` does)"
    );
    let dir = tempfile::tempdir().unwrap();
    let offset = dir.path().join("offset");
    std::fs::write(&offset, "+0\n").unwrap();
    let env = [
        ("LD_PRELOAD", LIBFAKETIME),
        ("FAKETIME_TIMESTAMP_FILE", offset.to_str().unwrap()),
        ("FAKETIME_NO_CACHE", "1"),
        ("FAKETIME_DONT_FAKE_MONOTONIC", "1"),
        // The supervisor is the graph's only reader of CLOCK_REALTIME (event and file times);
        // the graph's processes load the library but run untouched.
        ("FAKETIME_ONLY_CMDS", "deftgrip-supervisor"),
    ];
    let (mut p, t0) = Pick::in_transport_env("wall_jump", "", "", &env);
    let exited = p.sup.as_mut().unwrap().try_wait().unwrap();
    assert!(
        exited.is_none(),
        "the supervisor under libfaketime exited: {exited:?}; {}",
        p.cell.stderr("run")
    );
    let before = wall_offset_s(&mut p, "clock_before");
    assert!(
        before.abs() < 60,
        "the graph's wall clock before the jump: {before} s off"
    );
    std::fs::write(&offset, "+1h\n").unwrap();
    p.watch(Duration::from_millis(200));
    let ahead = wall_offset_s(&mut p, "clock_ahead");
    std::fs::write(&offset, "-1h\n").unwrap();
    p.watch(Duration::from_millis(200));
    let behind = wall_offset_s(&mut p, "clock_behind");
    p.watch(Duration::from_millis(500));
    assert!(
        (ahead - 3600).abs() < 60 && (behind + 3600).abs() < 60,
        "the jump did not reach the graph: {ahead} s, then {behind} s"
    );
    let faults: Vec<Value> = p
        .events()
        .into_iter()
        .filter(|e| e["kind"] == "fault" && e["detected_ns"].as_u64().is_some_and(|t| t >= t0))
        .collect();
    assert!(
        faults.is_empty(),
        "faults after the wall-clock jumps: {faults:#?}"
    );
    p.assert_safe(false);
    let row = p.row(
        "wall clock +1 h, then −1 h, in transport",
        "none: stamps, ages and stall detection run on CLOCK_MONOTONIC; event wall times follow",
    );
    p.finish(row)
}

/// SIGSTOP of `process` for `stop`, then SIGCONT.
fn sigstop(process: &str, stop: Duration) -> Row {
    let (mut p, t0) = Pick::in_transport(
        &format!("stop_{process}_{}", stop.as_millis()),
        "",
        // The supervisor's defaults: a stall from 300 ms, a hang from 1 s.
        "stall_ms = 300\nhang_ms = 1000",
    );
    let pid = p.pid(process);
    assert!(signal(pid, libc::SIGSTOP));
    p.watch(stop);
    signal(pid, libc::SIGCONT);
    p.poll();
    assert!(p.held(), "not held at SIGCONT: {:?}", p.last_truth);
    let label = format!("SIGSTOP {process} {} ms", stop.as_millis());
    let row = if stop < Duration::from_millis(300) {
        // Shorter than the stall time: no fault; the late outputs are the consumers' to refuse.
        p.watch(Duration::from_millis(1500));
        assert!(
            p.find("stalled", Some(process), t0).is_none()
                && p.find("hung", Some(process), t0).is_none(),
            "{:#?}",
            p.events()
        );
        p.row(&label, "none (under stall_ms)")
    } else if stop < Duration::from_secs(1) {
        let mut row = p.row(&label, "stall: HOLD + freeze arm; Resume");
        expect_hold(&mut p, process, "stalled", t0, &mut row);
        if process == "slip" {
            // The tactile samples queued while it stood are older than its 20 ms max age.
            let rej = p.event_after("rejected_inputs", Some("slip"), t0, Duration::from_secs(5));
            assert!(rej["detail"].as_str().unwrap().contains("Stale"), "{rej}");
        }
        p.event_after("resume", None, t0, Duration::from_secs(10));
        p.watch(Duration::from_millis(500));
        assert!(
            p.find("hung", Some(process), t0).is_none(),
            "{:#?}",
            p.events()
        );
        row
    } else {
        let mut row = p.row(&label, "stall: HOLD; hang: SIGKILL, restart; Resume");
        expect_hold(&mut p, process, "stalled", t0, &mut row);
        let hung = p.event_after("hung", Some(process), t0, Duration::from_secs(5));
        assert!(
            hung["reaction"]
                .as_str()
                .unwrap()
                .contains("SIGKILL, then restart"),
            "{hung}"
        );
        row.restart_ms = Some(restart_of(&mut p, process, t0));
        p.event_after("resume", None, t0, Duration::from_secs(10));
        row
    };
    p.watch(Duration::from_millis(500));
    // Without a safe state the pick goes on to its place.
    p.assert_safe(stop >= Duration::from_millis(300));
    p.finish(row)
}

/// A stranger (the test's own process, not of the graph) publishes on `tactile/sample` and on
/// `slip/state` NaN, out-of-range, stale and repeated-sequence samples and setpoints in
/// transport: the consumers refuse every one as foreign before any other check, the supervisor
/// counts them, the object stays held. (The same content from a graph process is refused by
/// its reason: `faults.rs`, `nan_out_of_range_stale_repeated_future_and_jumping_…`.)
fn bad_data() -> Row {
    let (mut p, t0) = Pick::in_transport("bad_data", "", "");
    let mut tactile: Output<TactileSample> =
        Output::new(&p.probe, service::TACTILE_SAMPLE).unwrap();
    let mut slip: Output<SlipState> = Output::new(&p.probe, service::SLIP_STATE).unwrap();
    for i in 0..20u64 {
        let now = monotonic_ns();
        let mut s = TactileSample::zeroed();
        s.stamp = Stamp::captured_at(now);
        s.n_tactels = 2;
        s.force_n = [0.0; shm_types::MAX_TACTELS];
        let mut st = SlipState::zeroed();
        st.stamp = Stamp::captured_at(now);
        st.desired_n = 2.0;
        st.setpoint_n = 2.0;
        match i % 4 {
            0 => {
                s.force_n[0] = f32::NAN;
                st.setpoint_n = f32::NAN;
                tactile.send(s).unwrap();
                slip.send(st).unwrap();
            }
            1 => {
                // Far above any sensor's range and any crush guard.
                s.force_n[0] = 5000.0;
                st.setpoint_n = 5000.0;
                tactile.send(s).unwrap();
                slip.send(st).unwrap();
            }
            2 => {
                // Captured a second ago: older than every max age on the slip path.
                s.stamp = Stamp::captured_at(now - 1_000_000_000);
                st.stamp = Stamp::captured_at(now - 1_000_000_000);
                tactile.send(s).unwrap();
                slip.send(st).unwrap();
            }
            _ => {
                // The same sequence number twice, CRC sealed.
                for _ in 0..2 {
                    let mut r = s;
                    r.stamp = Stamp {
                        seq: 7,
                        origin_ns: now,
                        publish_ns: now,
                        source: 90,
                        epoch: 1,
                    };
                    shm_types::Sealed::seal(&mut r);
                    tactile.send_raw(r).unwrap();
                    let mut q = st;
                    q.stamp = r.stamp;
                    shm_types::Sealed::seal(&mut q);
                    slip.send_raw(q).unwrap();
                }
            }
        }
        p.watch(Duration::from_millis(10));
    }
    // Held still, or placed by the grasp machine as a pick without faults is.
    assert!(
        p.held() || p.phases.contains(&Phase::Place),
        "neither held nor placed after the bad data: {:?}; phases {:?}",
        p.last_truth,
        p.phases
    );
    let rej = p.event_after("rejected_inputs", Some("slip"), t0, Duration::from_secs(5));
    let bad = p.event_after("bad_input", None, t0, Duration::from_secs(5));
    p.watch(Duration::from_millis(1500));
    let slip_rej: String = p
        .events()
        .iter()
        .filter(|e| {
            e["what"] == "rejected_inputs" && (e["process"] == "slip" || e["process"] == "grasp")
        })
        .map(|e| e["detail"].as_str().unwrap().to_string())
        .collect();
    assert!(
        slip_rej.contains("Foreign"),
        "the stranger's samples were not refused as foreign: {slip_rej}"
    );
    for reason in ["NonFinite", "Stale", "Repeat"] {
        assert!(
            !slip_rej.contains(reason),
            "a stranger's sample got past the admission to the {reason} check: {slip_rej}"
        );
    }
    // The pick may have gone on to its place meanwhile.
    p.assert_safe(false);
    let peak = p.last_truth.map_or(0.0, |t| t.peak_force_n);
    p.stop();
    let mut row = p.row(
        "a stranger's NaN / out-of-range / stale / repeated samples and setpoints",
        "refused as foreign by slip and grasp and counted; nothing reaches the hand",
    );
    row.detection_ms = Some(ms_since(&rej, t0).min(ms_since(&bad, t0)));
    // The 5000 N setpoint never reaches grasp; had it, grasp would clamp it to the crush guard
    // (6 N a finger in the graph): the total grip never goes above 2 × 6 N.
    assert!(
        peak <= 2.0 * 6.0 * 1.01,
        "the 5000 N setpoint reached the hand: peak {peak} N"
    );
    row
}

/// A rogue second publisher on `grasp/grip_command`, in transport: refused by iceoryx2.
fn rogue() -> Row {
    let (mut p, t0) = Pick::in_transport("rogue", "", "");
    let t1 = monotonic_ns();
    let rogue = Node::open(&p.cell.prefix, "rogue", 91).unwrap();
    let attempt = Output::<GripCommand>::new(&rogue, service::GRIP_COMMAND);
    let refused = attempt.is_err();
    assert!(
        refused,
        "a second publisher on grasp/grip_command was admitted"
    );
    let foreign = p.event_after("foreign_node", Some("rogue"), t0, Duration::from_secs(10));
    assert_eq!(foreign["kind"], "security");
    p.watch(Duration::from_millis(500));
    p.assert_safe(false);
    drop(rogue);
    p.stop();
    let mut row = p.row(
        "rogue 2nd publisher on grasp/grip_command",
        "refused by iceoryx2; foreign node reported",
    );
    row.detection_ms = Some(ms_since(&foreign, t1));
    row
}

/// While grasp restarts after a SIGKILL in transport, a stranger takes the only publisher slot
/// of `grasp/grip_command` (free once the dead grasp's resources are removed) and commands the
/// hand open: the actuator refuses every command as foreign, the hand never opens, and grasp
/// starts once the stranger lets go.
fn rogue_in_grasp_restart() -> Row {
    let (mut p, _) = Pick::in_transport("rogue_restart", "", "");
    let rogue = Node::open(&p.cell.prefix, "rogue", 91).unwrap();
    let pid = p.pid("grasp");
    let t0 = monotonic_ns();
    assert!(signal(pid, libc::SIGKILL));
    // Spin on the slot until the clean-up frees it, before the new grasp can take it.
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut taken = None;
    while taken.is_none() && Instant::now() < deadline {
        taken = Output::<GripCommand>::new(&rogue, service::GRIP_COMMAND).ok();
        if taken.is_none() {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    let mut out = taken.expect("the dead grasp's command slot was never free");
    let t_taken = monotonic_ns();
    // Open the hand, 100 commands a second for 600 ms.
    for _ in 0..60 {
        let mut c = GripCommand::zeroed();
        c.stamp = Stamp::captured_at(monotonic_ns());
        c.mode = GripMode::Open.code();
        c.cause = CommandCause::Phase.code();
        out.send(c).unwrap();
        p.watch(Duration::from_millis(10));
    }
    drop(out);
    drop(rogue);
    let mut row = p.row(
        "rogue publisher on grasp/grip_command during a grasp restart",
        "every command refused as foreign by the actuator; HOLD; grasp restarts once the slot is free; Resume",
    );
    let rej = p.event_after(
        "rejected_inputs",
        Some("actuator"),
        t0,
        Duration::from_secs(10),
    );
    assert!(
        rej["detail"].as_str().unwrap().contains("Foreign"),
        "the actuator did not refuse the stranger's commands as foreign: {rej}"
    );
    row.detection_ms = Some(ms_since(&rej, t_taken));
    row.restart_ms = Some(restart_of(&mut p, "grasp", t0));
    p.event_after("resume", None, t0, Duration::from_secs(15));
    p.watch(Duration::from_millis(1000));
    assert!(
        p.opens.iter().all(|&t| t < t0),
        "the hand was opened after the kill: {:?}",
        p.opens
    );
    p.assert_safe(true);
    p.finish(row)
}

/// While slip is stopped (SIGSTOP, 500 ms: a stall), a stranger publishes heartbeats in slip's
/// name — its graph id, its pid, a loop count that goes on — to hide the stall: the supervisor
/// refuses them as forged, detects the stall and holds as it would without them.
fn forged_heartbeat() -> Row {
    let (mut p, t0) = Pick::in_transport("forged_hb", "", "stall_ms = 300\nhang_ms = 1000");
    let slip_pid = p.pid("slip");
    // Slip's graph id, from one of its real heartbeats.
    let hb_in: Input<Heartbeat> = Input::new(&p.probe, service::HEARTBEAT, None).unwrap();
    let until = Instant::now() + Duration::from_secs(5);
    let mut slip_id = None;
    while slip_id.is_none() && Instant::now() < until {
        while let Ok(Some(hb)) = hb_in.receive(monotonic_ns()) {
            if hb.pid == slip_pid {
                slip_id = Some(hb.stamp.source);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let slip_id = slip_id.expect("no heartbeat of slip");
    let forger = Node::open(&p.cell.prefix, "forger", 92).unwrap();
    let mut beats: Output<Heartbeat> = Output::new(&forger, service::HEARTBEAT).unwrap();
    assert!(signal(slip_pid, libc::SIGSTOP));
    let mut row = p.row(
        "forged heartbeat for a stopped slip",
        "refused as forged by the supervisor; the stall is detected: HOLD + freeze arm; Resume",
    );
    for k in 0..50u64 {
        let mut hb = Heartbeat::zeroed();
        hb.stamp = Stamp::captured_at(monotonic_ns());
        hb.stamp.source = slip_id;
        hb.pid = slip_pid;
        hb.loop_count = 1_000_000 + k;
        hb.state = ProcessState::Running.code();
        // Port stamping would write the forger's own source id: the forgery is sent raw.
        beats.send_raw(hb).unwrap();
        p.watch(Duration::from_millis(10));
    }
    signal(slip_pid, libc::SIGCONT);
    expect_hold(&mut p, "slip", "stalled", t0, &mut row);
    let bad = p.event_after("bad_input", None, t0, Duration::from_secs(5));
    assert!(
        bad["detail"].as_str().unwrap().contains("graph/heartbeat")
            && bad["detail"].as_str().unwrap().contains("Foreign"),
        "{bad}"
    );
    p.event_after("resume", None, t0, Duration::from_secs(10));
    p.watch(Duration::from_millis(500));
    drop(beats);
    drop(forger);
    p.assert_safe(true);
    p.finish(row)
}

/// A busy thread on every core while a jerk at the start of transport makes the object slip:
/// the slip correction (tactile sample → applied grip, for grip commands caused by tactile
/// slip) stays within 80 ms.
///
/// The jerk, 30 m/s² for 50 ms, is one that a correction inside the 80 ms budget saves at the
/// grips this cell holds the egg with when the jerk comes (1.1–2.1 N in trials; a weaker grip
/// slips at the lift and is raised before). In the world alone, a grip raised to 8 N 80 ms after
/// the jerk began: at 1 N the egg slides 19 mm of the 26 mm its pads allow (24 mm with no
/// raise), at 1.5 N 8 mm; at 0.8 N it is dropped without a raise and needs it within about
/// 70 ms. The 40 m/s² jerk used before dropped the egg held at 1 N even with the raise at 80 ms,
/// so a pass asked for more than the budget. A grip above about 2.5 N does not slip at all: such
/// a run is a set-up without the slip this test is about and is started again, up to 3 times;
/// so is a run that lost the egg at the lift, before the jerk, or in which it slid more than
/// 3 mm there (a grip of about 0.6 N, 1 run in 6: the jerk then meets it near the pads' edge).
fn cpu_hog_slip() -> (Row, f64, usize, String) {
    for attempt in 1..=3 {
        if let Some(result) = hog_attempt(&format!("hog{attempt}")) {
            return result;
        }
    }
    panic!("3 attempts without a held egg that the jerk made slip");
}

/// One run of [`cpu_hog_slip`]; `None` for a failed set-up: the jerk made no slip, or the egg
/// was lost or slid more than [`SLID_AT_THE_LIFT_MM`] at the lift before it.
fn hog_attempt(name: &str) -> Option<(Row, f64, usize, String)> {
    let mut p = Pick::start(
        name,
        &format!(
            "disturbance = {{ jerk_mm_s2 = {HOG_JERK_MM_S2}, jerk_ms = 50.0, jerk_segment = {JERK_SEGMENT} }}"
        ),
        // The hog starves processes that run SCHED_OTHER; this test is about the slip path.
        "stall_ms = 3000\nhang_ms = 10000",
    );
    let commands: Input<GripCommand> = Input::new(&p.probe, service::GRIP_COMMAND, None).unwrap();
    let actuator: Input<ActuatorState> =
        Input::new(&p.probe, service::ACTUATOR_STATE, None).unwrap();
    let slip_in: Input<SlipState> = Input::new(&p.probe, service::SLIP_STATE, None).unwrap();
    let arm_in: Input<ArmState> = Input::new(&p.probe, service::ARM_STATE, None).unwrap();
    // The arm's segment now, and when the object was dropped.
    let mut segment = 0u32;
    let mut dropped_in = None;
    // How far the egg had slid on the pads when the jerk's segment began, mm.
    let mut slid_before_jerk = None;
    let mut slip_flags = 0usize;
    // The grip on the egg when the transport began, N.
    let mut hold_n = None;
    let mut slip_max = 0f32;
    let mut max_speed = 0f32;
    let stop = Arc::new(AtomicBool::new(false));
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut slip_origins = Vec::new();
    let mut latencies_ms = Vec::new();
    // The hog starts with the lift (Probe), before the transport's jerk.
    let until = Instant::now() + TO_TRANSPORT;
    while !p.phases.contains(&Phase::Probe) {
        assert!(Instant::now() < until, "no Probe; phases {:?}", p.phases);
        p.watch(Duration::from_millis(2));
    }
    let hogs: Vec<_> = (0..cores)
        .map(|_| {
            let s = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !s.load(Ordering::Relaxed) {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    std::hint::black_box(x);
                }
            })
        })
        .collect();
    let t_end = Instant::now() + Duration::from_secs(4);
    while Instant::now() < t_end {
        let now = monotonic_ns();
        while let Ok(Some(c)) = commands.receive(now) {
            if c.cause == CommandCause::TactileSlip.code() {
                slip_origins.push(c.stamp.origin_ns);
            }
        }
        while let Ok(Some(s)) = slip_in.receive(now) {
            if s.flags & SlipState::SLIP != 0 {
                slip_flags += 1;
            }
            slip_max = slip_max.max(s.setpoint_n);
        }
        while let Ok(Some(a)) = arm_in.receive(now) {
            segment = a.segment;
        }
        if segment >= JERK_SEGMENT && slid_before_jerk.is_none() {
            slid_before_jerk = p.last_truth.map(|t| t.slip_mm);
        }
        if p.dropped() {
            dropped_in = dropped_in.or(Some(segment));
        }
        if p.phases.last() == Some(&Phase::Transport) {
            hold_n = hold_n.or(p.last_truth.map(|t| t.force_n[0]));
            max_speed = max_speed.max(p.last_truth.map_or(0.0, |t| t.slip_speed_mm_s));
        }
        while let Ok(Some(a)) = actuator.receive(now) {
            if slip_origins.contains(&a.stamp.origin_ns) {
                latencies_ms.push(a.applied_ns.saturating_sub(a.stamp.origin_ns) as f64 / 1e6);
                slip_origins.retain(|o| *o != a.stamp.origin_ns);
            }
        }
        p.watch(Duration::from_millis(2));
    }
    stop.store(true, Ordering::Relaxed);
    for h in hogs {
        h.join().unwrap();
    }
    let slip_mm = p.last_truth.map_or(0.0, |t| t.slip_mm);
    eprintln!(
        "hog: grip {hold_n:.2?} N at the transport, {slip_flags} slip flags, setpoint up to {slip_max:.2} N, slip speed up to {max_speed:.0} mm/s, {slip_mm:.1} mm"
    );
    // As in `Pick::in_transport`: an object lost at the lift, or one that slid there far enough
    // that the jerk meets it near the pads' edge, is a failed set-up, and so is a jerk that made
    // no slip: this test is about the jerk's slip.
    let failed_setup = if dropped_in.is_some_and(|s| s < JERK_SEGMENT)
        || slid_before_jerk.is_some_and(|mm| mm > SLID_AT_THE_LIFT_MM)
    {
        Some(format!(
            "the egg slid {slid_before_jerk:.1?} mm at the lift, before the jerk"
        ))
    } else if max_speed <= 50.0 {
        Some("the jerk made no slip".to_string())
    } else {
        None
    };
    if let Some(why) = failed_setup {
        eprintln!("hog: {why} (grip {hold_n:.2?} N); again");
        p.stop();
        return None;
    }
    assert!(slip_flags > 0, "the regulator flagged no slip");
    // Every correction is timed here, and the supervisor's slip-response chain below times the
    // path over the whole run.
    assert!(
        !latencies_ms.is_empty(),
        "no tactile-slip correction reached the hand"
    );
    let worst = latencies_ms.iter().copied().fold(0.0, f64::max);
    assert!(
        worst <= 80.0,
        "slip correction took {worst:.1} ms: {latencies_ms:?}"
    );
    p.assert_safe(false);
    p.stop();
    let chain = p.cell.summary("run")["chains"]
        .as_array()
        .and_then(|c| c.iter().find(|c| c["name"] == "slip response").cloned())
        .unwrap_or_default();
    eprintln!("hog: slip response chain over the run: {chain}");
    assert_eq!(
        chain["misses"], 0,
        "slip response over its 80 ms budget: {chain}"
    );
    let mut row = p.row(
        &format!("CPU hog on {cores} cores + jerk slip"),
        "slip flagged; every correction applied within 80 ms",
    );
    row.detection_ms = (!latencies_ms.is_empty()).then_some(worst);
    let chain = format!(
        "n {}, p50 {:.1} ms, max {:.1} ms, misses {}",
        chain["count"],
        chain["p50_us"].as_f64().unwrap_or(0.0) / 1e3,
        chain["max_us"].as_f64().unwrap_or(0.0) / 1e3,
        chain["misses"]
    );
    Some((row, worst, latencies_ms.len(), chain))
}

/// The CPU-hog scenario's jerk, mm/s² for 50 ms (see [`cpu_hog_slip`]).
const HOG_JERK_MM_S2: f64 = 30_000.0;
/// The arm segment whose start carries the jerk: the transport's second, after the lift.
const JERK_SEGMENT: u32 = 2;
/// A slide at the lift beyond this, mm, leaves the jerk too little of the pads (26 mm in all):
/// such a run starts again.
const SLID_AT_THE_LIFT_MM: f32 = 3.0;

/// The scenarios each run the whole cell; on a 2-core machine two at once would starve each
/// other and measure the load instead of the fault, so they take turns.
static ONE_CELL_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A free TCP port on 127.0.0.1 (bound, read, released: the fake binds it moments later).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

/// One line to the fake controller's control port; its reply.
fn control(port: u16, line: &str) -> String {
    use std::io::{BufRead, BufReader, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    writeln!(s, "{line}").unwrap();
    let mut reply = String::new();
    BufReader::new(s).read_line(&mut reply).unwrap();
    reply.trim().to_string()
}

fn fake_status(port: u16) -> Value {
    serde_json::from_str(&control(port, "status")).unwrap()
}

/// The simulated cell's arm through `protocol`'s fake controller; in transport, the fake drops
/// every connection (`drop`) or protective-stops (`protective-stop`, cleared after 2 s): the
/// arm's device fault is detected, HOLD and freeze are ordered, the object stays held, and when
/// the fault is over (reconnected, or cleared) the arm does not move.
fn arm_controller_fault(protocol: arm::cell::Protocol, fault: &str) -> Row {
    // Short: the prefix goes into socket paths (at most 107 bytes with the iceoryx2 folder).
    let short = if fault == "drop" { "drop" } else { "pstop" };
    let name = format!("arm_{}_{short}", protocol.name());
    let mut found = None;
    for attempt in 1..=3 {
        let (mut p, port) =
            Pick::start_with(&format!("{name}{attempt}"), "", "", &[], Some(protocol));
        match p.until_transport() {
            Some(t0) => {
                found = Some((p, port, t0));
                break;
            }
            None => p.stop(),
        }
    }
    let (mut p, port, t0) = found.expect("a held transport through the fake controller");
    assert_eq!(control(port, fault), "ok");
    let mut row = p.row(
        &format!("{} controller: {fault} in transport", protocol.name()),
        "",
    );
    expect_hold(&mut p, "arm", "device", t0, &mut row);
    p.watch(Duration::from_secs(2));
    p.assert_safe(true);
    if fault == "protective-stop" {
        assert!(
            p.find("recovered", Some("arm"), t0).is_none(),
            "a protective stop cleared by itself: {:#?}",
            p.events()
        );
        assert_eq!(control(port, "clear"), "ok");
    }
    let rec = p.event_after("recovered", Some("arm"), t0, Duration::from_secs(10));
    // Over: reconnected or cleared. Nothing moves the arm after it.
    p.watch(Duration::from_millis(300));
    let before = fake_status(port);
    p.watch(Duration::from_secs(2));
    let after = fake_status(port);
    assert_eq!(
        before["moves"], after["moves"],
        "the arm moved after the fault: {after}"
    );
    let pose = |v: &Value, i: usize| v["pose"][i].as_f64().unwrap();
    for i in 0..3 {
        assert!(
            (pose(&before, i) - pose(&after, i)).abs() < 0.5,
            "{before} → {after}"
        );
    }
    p.assert_safe(true);
    eprintln!(
        "{name}: recovered {:.0} ms after the fault; arm held still: {after}",
        ms_since(&rec, t0)
    );
    row.expected = match fault {
        "drop" => "device fault, HOLD + freeze arm; the driver reconnects; the arm does not move",
        _ => {
            "device fault, HOLD + freeze arm until cleared at the controller; the arm does not move"
        }
    };
    row.dropped = p.dropped();
    row.crushed = p.crushed();
    p.stop();
    row
}

fn one_cell_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_CELL_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn mg400_controller_drop_and_protective_stop_in_transport_hold_the_object() {
    let _turn = one_cell_at_a_time();
    for fault in ["drop", "protective-stop"] {
        eprintln!(
            "{:?}",
            arm_controller_fault(arm::cell::Protocol::Mg400, fault)
        );
    }
}

#[test]
fn ur_controller_drop_and_protective_stop_in_transport_hold_the_object() {
    let _turn = one_cell_at_a_time();
    for fault in ["drop", "protective-stop"] {
        eprintln!("{:?}", arm_controller_fault(arm::cell::Protocol::Ur, fault));
    }
}

/// `deftgrip ctl VERB` for the cell, as an operator runs it: exit status and the answer.
fn ctl(p: &Pick, verb: &str) -> (i32, String) {
    let out = std::process::Command::new(common::bin_dir().join("deftgrip"))
        .args(["ctl", verb, "--prefix", &p.cell.prefix, "--timeout-s", "10"])
        .output()
        .expect("running deftgrip ctl");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.code().unwrap_or(-1), text)
}

impl Pick {
    /// Waits until the grasp enters `phase` after the `k`-th phase seen (0-based).
    fn until_phase_after(&mut self, phase: Phase, k: usize, limit: Duration) {
        let until = Instant::now() + limit;
        while !self.phases.iter().skip(k).any(|&p| p == phase) {
            assert!(
                Instant::now() < until,
                "no {phase:?} after phase {k} within {limit:?}; phases {:?}; log {:#?}",
                self.phases,
                self.events()
            );
            self.watch(Duration::from_millis(10));
        }
    }
}

#[test]
fn the_operators_pause_resume_and_a_refused_resume_in_transport_keep_the_object() {
    let _turn = one_cell_at_a_time();
    // A stall from 300 ms, a hang only after 5 s: the SIGSTOP below stalls slip, no more.
    let (mut p, t0) = Pick::in_transport("operator", "", "stall_ms = 300\nhang_ms = 5000");

    // pause: HOLD at the grip, the arm frozen, the grasp in SafeHold; resume: on with the path.
    let k = p.phases.len();
    let (code, text) = ctl(&p, "pause");
    assert_eq!(code, 0, "{text}");
    assert!(text.starts_with("pause: accepted"), "{text}");
    p.until_phase_after(Phase::SafeHold, k, Duration::from_secs(5));
    p.watch(Duration::from_millis(800));
    p.assert_safe(true);
    let k = p.phases.len();
    let (code, text) = ctl(&p, "resume");
    assert_eq!(code, 0, "{text}");
    p.until_phase_after(Phase::Transport, k, Duration::from_secs(5));
    p.watch(Duration::from_millis(300));
    p.assert_safe(true);

    // A supervisor's HOLD (slip stalled): resume is refused while slip stands, with the cause.
    let k = p.phases.len();
    let slip = p.pid("slip");
    assert!(signal(slip, libc::SIGSTOP));
    p.event_after("stalled", Some("slip"), t0, Duration::from_secs(5));
    p.until_phase_after(Phase::SafeHold, k, Duration::from_secs(5));
    let (code, text) = ctl(&p, "resume");
    assert_eq!(code, 1, "{text}");
    assert!(
        text.contains("refused") && text.contains("slip"),
        "the refusal names the cause: {text}"
    );
    signal(slip, libc::SIGCONT);
    // The supervisor lifts its own HOLD; the grasp keeps holding until the operator resumes.
    p.event_after("resume", None, t0, Duration::from_secs(10));
    p.watch(Duration::from_millis(500));
    assert_eq!(p.phases.last(), Some(&Phase::SafeHold), "{:?}", p.phases);
    p.assert_safe(true);
    let k = p.phases.len();
    let (code, text) = ctl(&p, "resume");
    assert_eq!(code, 0, "{text}");
    p.until_phase_after(Phase::Transport, k, Duration::from_secs(5));
    // And the pick is placed.
    p.until_phase_after(Phase::Place, k, Duration::from_secs(30));
    p.assert_safe(false);
    // Every command is in the event log, with its answer.
    let operator: Vec<(String, String)> = p
        .events()
        .iter()
        .filter(|e| e["kind"] == "operator")
        .map(|e| {
            (
                e["what"].as_str().unwrap_or("").to_string(),
                e["reaction"].as_str().unwrap_or("").to_string(),
            )
        })
        .collect();
    let expect = [
        ("pause", "accepted"),
        ("resume", "accepted"),
        ("resume", "refused"),
        ("resume", "accepted"),
    ];
    assert_eq!(
        operator,
        expect.map(|(w, r)| (w.to_string(), r.to_string())),
        "{:#?}",
        p.events()
    );
    p.stop();
}

#[test]
fn sigkill_of_slip_tactile_and_actuator_in_transport_holds_restarts_and_resumes() {
    let _turn = one_cell_at_a_time();
    for process in ["slip", "tactile", "actuator"] {
        let row = kill_critical(process);
        eprintln!("{row:?}");
    }
}

#[test]
fn sigkill_of_grasp_and_arm_in_transport_holds_restarts_and_never_opens() {
    let _turn = one_cell_at_a_time();
    for process in ["grasp", "arm"] {
        eprintln!("{:?}", kill_critical(process));
    }
}

#[test]
fn sigkill_of_the_world_in_transport_holds_and_restarts_a_new_simulation() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", kill_world());
}

#[test]
fn sigkill_of_vision_in_transport_continues_degraded_to_the_place() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", kill_degraded("vision"));
}

#[test]
fn sigkill_of_the_camera_in_transport_continues_degraded_to_the_place() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", kill_degraded("camera"));
}

#[test]
fn a_100_ms_busy_spike_in_a_slip_step_is_a_deadline_miss_and_the_path_recovers() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", slip_spike());
}

#[test]
fn sigkill_of_the_supervisor_ends_every_child_and_the_hand_keeps_its_grip() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", kill_supervisor());
}

#[test]
fn sigstop_of_slip_and_actuator_for_50_ms_500_ms_and_5_s() {
    let _turn = one_cell_at_a_time();
    for process in ["slip", "actuator"] {
        for ms in [50, 500, 5000] {
            eprintln!("{:?}", sigstop(process, Duration::from_millis(ms)));
        }
    }
}

#[test]
fn sigstop_of_tactile_grasp_arm_and_world_for_500_ms_stalls_holds_and_resumes() {
    let _turn = one_cell_at_a_time();
    for process in ["tactile", "grasp", "arm", "world"] {
        eprintln!("{:?}", sigstop(process, Duration::from_millis(500)));
    }
}

#[test]
fn sigstop_of_the_supervisor_in_transport_blames_no_process() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", sigstop_supervisor());
}

#[test]
fn a_wall_clock_jump_of_an_hour_either_way_in_transport_changes_nothing() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", wall_clock_jump());
}

#[test]
fn bad_samples_and_setpoints_in_transport_are_refused() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", bad_data());
}

#[test]
fn a_rogue_grip_command_publisher_in_transport_is_refused() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", rogue());
}

#[test]
fn a_rogue_taking_the_grip_command_slot_in_a_grasp_restart_cannot_open_the_hand() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", rogue_in_grasp_restart());
}

#[test]
fn a_forged_heartbeat_does_not_hide_a_stalled_slip() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", forged_heartbeat());
}

#[test]
fn a_slip_under_a_cpu_hog_on_every_core_is_corrected_within_80_ms() {
    let _turn = one_cell_at_a_time();
    eprintln!("{:?}", cpu_hog_slip().0);
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.0}"))
}

/// Runs every scenario and writes `docs/faults.md`.
#[test]
#[ignore = "writes docs/faults.md; run on purpose"]
fn fault_table() {
    let _turn = one_cell_at_a_time();
    let mut rows = Vec::new();
    for process in ["slip", "tactile", "actuator", "grasp", "arm"] {
        rows.push(kill_critical(process));
    }
    rows.push(kill_world());
    rows.push(kill_degraded("vision"));
    rows.push(kill_degraded("camera"));
    rows.push(kill_supervisor());
    for process in ["slip", "actuator"] {
        for ms in [50, 500, 5000] {
            rows.push(sigstop(process, Duration::from_millis(ms)));
        }
    }
    for process in ["tactile", "grasp", "arm", "world"] {
        rows.push(sigstop(process, Duration::from_millis(500)));
    }
    rows.push(sigstop_supervisor());
    rows.push(wall_clock_jump());
    rows.push(slip_spike());
    rows.push(bad_data());
    rows.push(rogue());
    rows.push(rogue_in_grasp_restart());
    rows.push(forged_heartbeat());
    let spike_gap = SPIKE_GAP_MS.load(Ordering::Relaxed) as f64 / 10.0;
    let (hog, worst, n, chain) = cpu_hog_slip();
    rows.push(hog);
    for protocol in [arm::cell::Protocol::Mg400, arm::cell::Protocol::Ur] {
        for fault in ["drop", "protective-stop"] {
            rows.push(arm_controller_fault(protocol, fault));
        }
    }
    let mut md = String::from(FAULTS_HEADER);
    for r in &rows {
        md += &format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.fault,
            r.expected,
            fmt(r.detection_ms),
            fmt(r.safe_state_ms),
            fmt(r.restart_ms),
            if r.dropped { "yes" } else { "no" },
            if r.crushed { "yes" } else { "no" },
        );
    }
    let jerk = HOG_JERK_MM_S2 / 1000.0;
    md += &format!(
        "\nSIGKILL world: the world process is the simulated robot and its physics, so killing it is losing the robot. There is no ground truth while it is dead, and the restarted world is a new simulation (the egg back at its start pose): the row's dropped and crushed are the truth up to the kill; the test also asserts that no other process died of the world's absence, that the new world crushes nothing, that grasp stays in SafeHold and that the hand is not opened.\n\nSIGKILL arm: while the arm process is dead nothing forwards the freeze to the arm, so the simulated arm runs on along its transport segment until the restarted arm takes orders again and grasp's SafeHold freezes it (a real arm controller stops on its own when its external control connection is lost); the hand holds throughout.\n\nSpike row: `DEFTGRIP_FAULT_SPIKE_MS=100` in the graph's environment arms the runtime's fault-injection hook and a SIGUSR1 to the slip process makes its next step busy-spin 100 ms (`runtime::cycle::arm_fault_injection`); the detection column is the time to the supervisor's `deadline` event for slip, which comes with the next 1 Hz health report. Why a hook in the runtime's loop: the spike then runs inside the real process's real step and is timed by its own loop statistics, health report and supervisor, which neither SIGSTOP (the process does not run at all) nor a mock (not the process under test) gives; it reaches every process of the graph without a per-process parameter, and it is off unless the environment arms it (without the variable SIGUSR1 does nothing). The test asserts that the slip states paused for about 100 ms ({spike_gap:.0} ms here) and flowed again, and that no stall, hang or safe state followed.\n\nCPU hog row: the detection column is the slowest of the {n} slip corrections under the hog (the test requires at least one: a flagged slip and a tactile-slip grip command applied; the jerk is {jerk} m/s² for 50 ms at the start of the transport's second segment; a run whose jerk made no slip, or whose egg was lost or slid more than 3 mm at the lift before it, is started again) ({worst:.2} ms from the tactile sample's capture to the grip applied by the actuator, for grip commands with cause TactileSlip, from the stamps the test reads); the supervisor's `slip response` chain (tactile sample → actuator state, budget 80 ms) over the same run: {chain}.\n\nA stranger's bad data: the test process, which is not of the graph (not the supervisor's child), publishes NaN, out-of-range, stale and repeated-sequence samples and setpoints on `tactile/sample` and `slip/state`; slip and grasp refuse every one as `Foreign` before any other check (`docs/security.md`). The same content from a graph process is refused by its reason (NaN, range, stale, repeat, future stamps, sequence jumps): `faults.rs`, `nan_out_of_range_stale_repeated_future_and_jumping_samples_are_rejected_and_logged`.\n\nRogue in a grasp restart: grasp is SIGKILLed in transport and a stranger takes `grasp/grip_command`'s only slot once the dead grasp's resources are removed, then commands Open for 600 ms; detection is from the slot taken to the actuator's `rejected_inputs` event (with its next 1 Hz health report); restart is grasp's, which can open its publisher only once the stranger lets go.\n\nSIGKILL supervisor: every child is sent SIGTERM by the kernel when its supervisor dies (`PR_SET_PDEATHSIG`, `docs/supervisor.md`) and stops as at the end of a run; the safe-state column is the time until every child was gone. The actuator's stop keeps the last grip (a real servo holds it with torque on) and never opens the hand.\n\nWall clock: libfaketime moves CLOCK_REALTIME of the supervisor, the graph's only reader of the wall clock (event and file times), an hour ahead and then back while the egg is carried; the test reads the supervisor's wall time from the events it writes to prove the jump arrived.\n"
    );
    md += FAULTS_ELSEWHERE;
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/faults.md");
    std::fs::write(&path, md).unwrap();
    eprintln!("wrote {}", path.display());
}

/// Rows measured by other tests, on a process against its real peer (a fake servo, a
/// pseudo-terminal board, a full disk), not on the pick; written below the table.
const FAULTS_ELSEWHERE: &str = "
## Measured by the processes' own tests

These faults need a device or a disk the simulated cell does not have, so their tests run the
real process or library against the real peer: `deftgrip-fake-dynamixel` on a pseudo-terminal
for the servos, a pseudo-terminal board for the tactile sampler, `/dev/full` and a file-size
limit for the disks. Times as those tests measured them on the same machine; each row names its
test.

| fault | detection | reaction | test |
|---|---|---|---|
| tactile cable unplugged | the board reports Faulted 5 ms after the unplug | heartbeat Faulted: HOLD + freeze arm, as for a dead sampler | `tactile` `serial::tests::an_unplugged_board_is_a_lost_board_within_a_read_timeout` |
| garbage tactile stream (no valid line; 1e30 N lines) | Faulted 107 ms after the last valid line (`silent_ms` 100) | nothing of it published, every line counted; recovers on the next valid line | `tactile` `process::tests::the_sampler_publishes_no_implausible_force_and_reports_a_garbage_stream_faulted` |
| servo bus silent 1 s while holding | fault 602 ms after the silence; heartbeat Faulted | HOLD at the last grip, torque stays on; the grip is still held when the bus answers, fault cleared 10 ms later | `actuator` `fake_servo::a_servo_bus_silent_for_1_s_while_holding_keeps_the_grip_and_recovers` |
| servo overload bit | the first status carrying it | a counted fault; HOLD at the last grip with torque on | `actuator` `fake_servo::the_overload_bit_is_a_fault_that_holds_the_last_grip_with_torque_on` |
| servo overheating (holding unsafe) | torque off 10 ms after the error | RELEASE-POWER while the error stands | `actuator` `fake_servo::an_overheating_servo_is_turned_off_and_stays_off` |
| actuator reports torque off or a servo fault in transport | the next hand state | grasp enters SafeHold, freezes the arm, commands Hold | `grasp` `torque_off_in_transport_is_a_safe_hold_that_freezes_the_arm_and_goes_no_further` |
| camera frozen, fresh stamps | from the 30th identical frame in a row (`frozen_frames`) | frames withheld, heartbeat Faulted; vision goes stale (degraded) | `camera` `process::tests::a_file_camera_whose_frames_stop_changing_is_faulted_and_withholds_them_until_they_change` |
| `events.jsonl` on a full disk | the first write | lines dropped and counted, retried every second; supervision (a crash restarted) goes on | `supervisor` `full_disk::a_supervisor_whose_event_log_is_on_a_full_disk_still_restarts_a_crashed_process` |
| recorder on a full disk | the first failed write, within a second | recording stops, heartbeat Faulted, continue degraded; 0 safe-state orders, the pick completes | `supervisor` `full_disk::a_recorder_on_a_full_disk_stops_recording_says_so_and_the_pick_goes_on` |
| recorder SIGKILL | – | the file reads up to its cut | `recorder` `cut_off::a_sigkilled_recorder_leaves_a_file_readable_up_to_its_last_complete_chunk` |
| a second graph on the same prefix | at start | refused, exit 4, naming the running graph | `supervisor` `shm_hygiene::a_second_graph_on_a_prefix_in_use_is_refused_with_the_name_of_the_first` |
| crafted MCAP (record length 2^40, 2^63; huge chunks) | on read | refused with file, offset and limit, or read up to a cut; nothing allocated from it | `recording` `crafted`, `fuzz_mcap` (20 000 + 50 000 seeded inputs) |
| crafted camera frame header (stride 0, 70000×70000) | on read | refused before any allocation | `camera` `frame_headers` (20 000 seeded headers) |
| graph files: `../../x`, `max_age = \"0 ns\"`, 40 000 processes | `deftgrip check`, before start | refused with the line; 40 000 processes in well under a second | `deftgrip` `check`, `runtime` `graph_file_fuzz` (30 000 seeded inputs) |
";

const FAULTS_HEADER: &str = "# Fault table

Generated by `DEFTGRIP_BIN_DIR=target/release cargo test --release -p deftgrip-supervisor --test
pick_faults -- --ignored fault_table` (release build, after `cargo build --release --workspace
--bins`, on the machine it ran on): every fault injected on the whole simulated cell
(`processes/supervisor/tests/graphs/pick-faults.toml`, one boiled egg) while the egg is held in
transport. Times in milliseconds from the injection: *detection* to the supervisor's event,
*safe state* to its HOLD + FreezeArm order (for the supervisor's own death: until every child
ended with it), *restart* as the supervisor measured it (kill or death
to the first heartbeat of the new instance). *Dropped* and *crushed* from the world's ground
truth (`world/truth`) over the whole run (for the world's own death: up to the kill). Supervisor
settings: `stall_ms` 300 and `hang_ms` 1000 (its defaults) for the SIGSTOP and spike rows, 3000
and 10000 under the CPU hog, 1000 and 3000 for the others (so that a loaded machine does not
stall the cell before the fault is injected; a death is seen when the child is reaped, whatever
these are).

The expected reactions: a fault of a critical process (tactile, slip, grasp, actuator, arm,
world) orders HOLD + FreezeArm on `supervisor/order` — the actuator holds the last valid grip
clamped between hold floor and crush guard, the arm freezes, grasp enters SafeHold (and the hand
is never opened) — and Resume when the process beats again. A restarted grasp does not
re-initialise: it finds the actuator gripping, adopts that grip and stays in SafeHold. Vision and
the camera are not critical while tactile sensing is on (continue degraded; the pick goes on to
its place). A busy spike in a step is a deadline miss, logged from the process's health report,
not a stall. A message from a process that is not of the graph is refused as foreign; bad data
from a graph process is refused by the consuming process's input checks and counted by the
supervisor; a second publisher on a command service is refused by iceoryx2.

| fault | expected reaction | detection | safe state | restart | dropped | crushed |
|---|---|---|---|---|---|---|
";
