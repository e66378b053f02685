//! The children of a dead supervisor (docs/supervisor.md, "When the supervisor dies"): every
//! process the supervisor starts has SIGTERM as its parent-death signal, so a SIGKILL of the
//! supervisor ends the graph with the orderly stop of each process — the actuator keeps the
//! servo's torque and last goal (it never opens the hand or turns torque off on a stop), the
//! arm stops — and the next start cleans what the dead supervisor's own node left. Judged on
//! the whole simulated cell by the world's truth and the actuator's state. Time bounds only
//! stop hung tests.

mod cell;
mod common;

use std::time::{Duration, Instant};

use cell::Pick;
use common::{Cell, alive, signal};
use runtime::monotonic_ns;
use shm_types::{GripMode, Phase, SafetyState};

/// Kills every process of a test that runs longer.
const LIMIT: Duration = Duration::from_secs(150);
/// The processes the supervisor starts in the cell.
const CHILDREN: [&str; 8] = [
    "world", "camera", "vision", "tactile", "slip", "grasp", "actuator", "arm",
];
/// How long the children may take to end after the supervisor's death (a bound that only
/// stops a hung test: an orderly stop takes a few cycles).
const GONE_WITHIN: Duration = Duration::from_secs(10);

/// The cell started and held in transport, up to three attempts (a loaded machine can stall
/// the cell into a safe state, or lose the object at the lift, before anything is injected).
fn in_transport(name: &str) -> Pick {
    for attempt in 1..=3 {
        let cell = Cell::new(&format!("{name}{attempt}"), LIMIT);
        let mut p = Pick::start(cell, &cell::graph(""), &[]);
        let reached = p.until_phase(Phase::Transport, Duration::from_secs(60));
        if reached && !p.phases.contains(&Phase::SafeHold) {
            p.watch(Duration::from_millis(150));
            if p.held() {
                return p;
            }
        }
        eprintln!(
            "{name}: no held transport (attempt {attempt}); phases {:?}",
            p.phases
        );
    }
    panic!("{name}: the cell never reached a held transport");
}

#[test]
fn sigkill_of_the_supervisor_in_transport_ends_every_child_and_the_hand_keeps_its_grip() {
    let mut p = in_transport("death");
    let pids: Vec<(&str, u32)> = CHILDREN
        .iter()
        .map(|n| (*n, p.cell.pid_of("run", n)))
        .collect();
    for (n, pid) in &pids {
        assert!(
            alive(*pid),
            "{n} (pid {pid}) is not running before the kill"
        );
    }
    let mut sup = p.sup.take().unwrap();
    let t_kill = monotonic_ns();
    assert!(signal(sup.id(), libc::SIGKILL));
    let _ = sup.wait();

    // Every child ends, on its own, within the bound.
    let until = Instant::now() + GONE_WITHIN;
    let mut gone_ns = None;
    while Instant::now() < until {
        p.watch(Duration::from_millis(5));
        if pids.iter().all(|(_, pid)| !alive(*pid)) {
            gone_ns = Some(monotonic_ns());
            break;
        }
    }
    let running: Vec<_> = pids.iter().filter(|(_, pid)| alive(*pid)).collect();
    assert!(
        gone_ns.is_some(),
        "still running {GONE_WITHIN:?} after the supervisor's death: {running:?}"
    );
    let gone_ms = (gone_ns.unwrap() - t_kill) as f64 / 1e6;

    // Each ended with its orderly stop (the loop's last line), not killed.
    for n in ["actuator", "arm", "grasp", "slip", "tactile"] {
        let log = std::fs::read_to_string(p.cell.path("run").join(format!("{n}.log"))).unwrap();
        assert!(
            log.contains("stopped after"),
            "{n} did not stop in order after the supervisor's death: {log}"
        );
    }

    // The hand after the kill: never opened, torque never turned off.
    let after: Vec<_> = p
        .actuator_states
        .iter()
        .filter(|(t, _)| *t >= t_kill)
        .map(|(_, a)| *a)
        .collect();
    for a in &after {
        assert_ne!(a.mode, GripMode::Open.code(), "the hand was opened: {a:?}");
        assert_ne!(
            a.mode,
            GripMode::ReleasePower.code(),
            "torque was turned off: {a:?}"
        );
        assert_ne!(
            a.safety,
            SafetyState::ReleasePower.code(),
            "torque was turned off: {a:?}"
        );
    }
    let last = p.actuator_states.last().map(|(_, a)| *a).unwrap();
    // The world's truth up to its own stop: the egg was held, not dropped, not crushed.
    assert!(!p.dropped(), "dropped: {:?}", p.last_truth);
    assert!(!p.crushed(), "crushed or damaged: {:?}", p.last_truth);
    assert!(
        p.held(),
        "not held at the world's last report: {:?}",
        p.last_truth
    );
    eprintln!(
        "children gone {gone_ms:.0} ms after the SIGKILL; {} actuator states after it, the last: mode {} safety {} force {:.2} N at {:.3} rad",
        after.len(),
        last.mode,
        last.safety,
        last.force_n,
        last.position_rad
    );

    // Nothing of the graph is left in shared memory but iceoryx2's node counter of the prefix
    // (kept by iceoryx2 by design, owner-only): every process removed its own files on its
    // orderly stop, the last user of each service removed the service. The next start finds
    // a clean prefix, and leaves it as clean when it stops.
    p.close_probe();
    let not_counter = |files: Vec<(std::path::PathBuf, u32)>| -> Vec<_> {
        files
            .into_iter()
            .filter(|(f, _)| !f.to_string_lossy().ends_with(".global_mgmt"))
            .collect()
    };
    let left = not_counter(cell::graph_files(&p.cell.prefix));
    assert!(
        left.is_empty(),
        "left in shared memory after the children ended: {left:?}"
    );
    let g = p.cell.path("pick.toml");
    let mut next = p
        .cell
        .supervisor(&g, "next", &["--duration-s", "3", "--quiet-summary"]);
    let status =
        common::wait_for(&mut next, Duration::from_secs(60)).expect("next supervisor ended");
    assert!(status.success(), "{}", p.cell.stderr("next"));
    assert!(
        p.cell.events_of("next", "attached", None).is_empty(),
        "the next supervisor found processes of the dead one"
    );
    let after_next = not_counter(cell::graph_files(&p.cell.prefix));
    assert!(
        after_next.is_empty(),
        "left in shared memory after the next supervisor stopped: {after_next:?}"
    );
}
