use super::*;
use crate::clock::FakeClock;
use crate::plan::Plan;
use bytemuck::Zeroable;
use runtime::graph::Graph;
use std::path::Path;

const GRAPH: &str = r#"
[graph]
name = "cell"
prefix = "cell"

[[process]]
name = "supervisor"
kind = "supervisor"
outputs = ["supervisor/order"]
[process.params]
job = ["grasp"]

[[process]]
name = "tactile"
kind = "tactile"
period = "10 ms"
outputs = ["tactile/sample"]

[[process]]
name = "vision"
kind = "vision"
period = "33 ms"
outputs = ["vision/event"]

[[process]]
name = "grasp"
kind = "grasp"
trigger = "tactile/sample"
deadline = "5 ms"
outputs = ["grasp/grip_command", "grasp/decision"]
[[process.input]]
service = "tactile/sample"
[[process.input]]
service = "vision/event"
[[process.input]]
service = "supervisor/order"

[[chain]]
name = "feel → command"
from = "tactile/sample"
to = "grasp/grip_command"
budget = "30 ms"
on_miss = "safe_state"
"#;

const TACTILE: usize = 0;
const VISION: usize = 1;
const GRASP: usize = 2;

/// A supervisor on a virtual clock, with the processes' pids and loop counters.
struct Cell {
    sup: Supervisor,
    clock: FakeClock,
    pids: [u32; 3],
    loops: [u64; 3],
    next_pid: u32,
    actions: Vec<Action>,
}

impl Cell {
    fn new() -> Self {
        let g = Graph::parse(Path::new("cell.toml"), GRAPH, None, 2).unwrap();
        let clock = FakeClock::new(1_000 * MS, 1_700_000_000_000_000_000);
        let sup = Supervisor::new(Plan::new(&g).unwrap(), &clock);
        let mut c = Cell {
            sup,
            clock,
            pids: [0; 3],
            loops: [0; 3],
            next_pid: 100,
            actions: Vec::new(),
        };
        // The first step spawns all three; the wiring answers with their pids.
        let a = c.step(&[]);
        assert_eq!(
            a.iter()
                .filter(|a| matches!(a, Action::Spawn { .. }))
                .count(),
            3
        );
        c.spawn_requested(&a);
        c
    }

    fn step(&mut self, obs: &[Observation]) -> Vec<Action> {
        let a = self.sup.step(obs, &self.clock);
        self.actions.extend(a.clone());
        a
    }

    /// Answers every Spawn with a fresh pid.
    fn spawn_requested(&mut self, actions: &[Action]) {
        let mut obs = Vec::new();
        for a in actions {
            if let Action::Spawn { process } = a {
                self.next_pid += 1;
                self.pids[*process] = self.next_pid;
                self.loops[*process] = 0;
                obs.push(Observation::Spawned {
                    process: *process,
                    pid: self.next_pid,
                });
            }
        }
        if !obs.is_empty() {
            let a = self.step(&obs);
            self.spawn_requested(&a);
        }
    }

    fn heartbeat(&mut self, process: usize) -> Observation {
        self.loops[process] += 1;
        let mut hb = Heartbeat::zeroed();
        hb.stamp.source = process as u32 + 1;
        hb.stamp.publish_ns = self.clock.monotonic_ns();
        hb.pid = self.pids[process];
        hb.loop_count = self.loops[process];
        Observation::Heartbeat(hb)
    }

    /// Runs `ms` milliseconds in 100 ms steps; the processes in `beating` send heartbeats.
    fn run(&mut self, ms: u64, beating: &[usize]) -> Vec<Action> {
        let mut all = Vec::new();
        for _ in 0..ms / 100 {
            self.clock.advance(100 * MS);
            let obs: Vec<Observation> = beating.iter().map(|&p| self.heartbeat(p)).collect();
            let a = self.step(&obs);
            self.spawn_requested(&a);
            all.extend(a);
        }
        all
    }

    fn events(&self, what: &str) -> Vec<Event> {
        self.actions
            .iter()
            .filter_map(|a| match a {
                Action::Log(e) if e.what == what => Some(e.clone()),
                _ => None,
            })
            .collect()
    }

    fn orders(&self) -> Vec<SafetyOrderKind> {
        self.actions
            .iter()
            .filter_map(|a| match a {
                Action::Order(o) => SafetyOrderKind::try_from(o.order).ok(),
                _ => None,
            })
            .collect()
    }
}

const ALL: [usize; 3] = [TACTILE, VISION, GRASP];

#[test]
fn a_crashed_critical_process_is_held_cleaned_and_restarted_with_its_restart_time() {
    let mut c = Cell::new();
    c.run(500, &ALL);
    assert!(c.orders().is_empty());
    let old = c.pids[TACTILE];
    let a = c.step(&[Observation::Exited {
        process: TACTILE,
        pid: old,
        code: None,
        signal: Some(9),
    }]);
    // HOLD and FreezeArm at once, in that order.
    let orders: Vec<_> = a
        .iter()
        .filter_map(|a| match a {
            Action::Order(o) => Some(o.order),
            _ => None,
        })
        .collect();
    assert_eq!(
        orders,
        [
            SafetyOrderKind::Hold.code(),
            SafetyOrderKind::FreezeArm.code()
        ]
    );
    let died = &c.events("died")[0];
    assert!(died.reaction.starts_with("HOLD + freeze arm"), "{died:?}");
    // Back-off 100 ms: no restart before, then clean-up strictly before the spawn.
    let a = c.step(&[]);
    assert!(!a.iter().any(|a| matches!(a, Action::Spawn { .. })));
    c.clock.advance(100 * MS);
    let a = c.step(&[]);
    let cleanup = a.iter().position(|a| *a == Action::CleanupStale).unwrap();
    let spawn = a
        .iter()
        .position(|a| *a == Action::Spawn { process: TACTILE })
        .unwrap();
    assert!(cleanup < spawn);
    c.spawn_requested(&a);
    assert_ne!(c.pids[TACTILE], old);
    // First heartbeat 150 ms after the spawn: restart time = 100 ms back-off + 150 ms.
    c.clock.advance(150 * MS);
    let hb = c.heartbeat(TACTILE);
    c.step(&[hb]);
    let rec = &c.events("recovered")[0];
    assert_eq!(rec.fault, Some(died.id));
    assert_eq!(rec.restart_ms, Some(250.0));
    assert_eq!(c.orders().last(), Some(&SafetyOrderKind::Resume));
    assert!(!c.sup.safe_state());
}

#[test]
fn a_silent_process_stalls_then_hangs_and_is_killed_not_before() {
    let mut c = Cell::new();
    c.run(500, &ALL);
    // Grasp goes silent. 300 ms stall threshold, 1000 ms hang threshold (defaults).
    c.run(300, &[TACTILE, VISION]);
    assert!(
        c.events("stalled").is_empty(),
        "exactly 300 ms is not yet a stall"
    );
    c.run(100, &[TACTILE, VISION]);
    assert_eq!(c.events("stalled").len(), 1);
    assert_eq!(
        c.orders(),
        [SafetyOrderKind::Hold, SafetyOrderKind::FreezeArm]
    );
    let a = c.run(600, &[TACTILE, VISION]);
    assert!(
        !a.iter().any(|a| matches!(a, Action::Kill { .. })),
        "killed before 1 s"
    );
    let pid = c.pids[GRASP];
    c.clock.advance(100 * MS);
    let a = c.step(&[]);
    assert!(
        a.contains(&Action::Kill {
            process: GRASP,
            pid
        }),
        "{a:?}"
    );
    assert!(
        c.events("hung")[0]
            .detail
            .contains("no heartbeat for 1100 ms")
    );
}

#[test]
fn a_loop_count_that_stops_advancing_is_a_hang_even_with_heartbeats() {
    let mut c = Cell::new();
    c.run(300, &ALL);
    let pid = c.pids[VISION];
    let mut killed = false;
    for _ in 0..12 {
        c.clock.advance(100 * MS);
        let mut obs = vec![c.heartbeat(TACTILE), c.heartbeat(GRASP)];
        // Vision's heartbeats keep coming with the same loop count.
        let mut hb = Heartbeat::zeroed();
        hb.stamp.source = 2;
        hb.stamp.publish_ns = c.clock.monotonic_ns();
        hb.pid = pid;
        hb.loop_count = c.loops[VISION];
        obs.push(Observation::Heartbeat(hb));
        killed |= c.step(&obs).contains(&Action::Kill {
            process: VISION,
            pid,
        });
    }
    assert!(killed);
    assert!(c.events("hung")[0].detail.contains("loop count stuck"));
}

#[test]
fn vision_failing_with_tactile_on_continues_degraded_without_hold() {
    let mut c = Cell::new();
    c.run(300, &ALL);
    let pid = c.pids[VISION];
    c.step(&[Observation::Exited {
        process: VISION,
        pid,
        code: Some(101),
        signal: None,
    }]);
    assert!(c.orders().is_empty());
    let e = &c.events("died")[0];
    assert!(
        e.reaction.starts_with("continue degraded without vision"),
        "{e:?}"
    );
    assert_eq!(c.sup.summary(&c.clock).degraded, ["vision"]);
}

#[test]
fn a_wall_clock_jump_neither_fires_nor_freezes_a_deadline() {
    let mut c = Cell::new();
    c.run(300, &ALL);
    // The wall clock jumps an hour ahead, then a day back, while heartbeats keep coming.
    for jump in [3_600_000_000_000u64, 1_600_000_000_000_000_000] {
        c.clock.set_wall(jump);
        c.run(2_000, &ALL);
    }
    assert!(c.events("stalled").is_empty() && c.events("hung").is_empty());
    // With the wall clock far back, a real hang still fires on monotonic time.
    c.clock.set_wall(0);
    c.run(1_000, &[TACTILE, VISION]);
    assert!(c.events("hung").is_empty());
    c.run(100, &[TACTILE, VISION]);
    assert_eq!(c.events("hung").len(), 1);
    assert_eq!(
        c.events("hung")[0].detected_wall,
        "1970-01-01T00:00:01.100Z"
    );
}

fn stamp(source: u32, seq: u64, origin_ns: u64, publish_ns: u64) -> Stamp {
    Stamp {
        seq,
        origin_ns,
        publish_ns,
        source,
        epoch: 1,
    }
}

#[test]
fn a_chain_over_budget_is_published_logged_held_and_resumed() {
    let mut c = Cell::new();
    c.run(300, &ALL);
    let t = c.clock.monotonic_ns();
    // Tactile sample captured at t, published at t+1 ms; grasp's command published at
    // t+12 ms: the hop takes 11 ms (> grasp's 5 ms deadline), the chain 12 ms (< 30 ms).
    let obs = [
        Observation::Message {
            topic: 2,
            stamp: stamp(3, 1, t, t + 12 * MS),
        },
        Observation::Message {
            topic: 0,
            stamp: stamp(1, 1, t, t + MS),
        },
    ];
    let a = c.step(&obs);
    let kinds: Vec<u32> = a
        .iter()
        .filter_map(|a| match a {
            Action::Violation(v) => Some(v.kind),
            _ => None,
        })
        .collect();
    assert_eq!(kinds, [ViolationKind::Hop.code()]);
    // The next command takes 40 ms from its origin: a chain miss, safe state ordered.
    let obs = [
        Observation::Message {
            topic: 0,
            stamp: stamp(1, 2, t + 10 * MS, t + 11 * MS),
        },
        Observation::Message {
            topic: 2,
            stamp: stamp(3, 2, t + 10 * MS, t + 50 * MS),
        },
    ];
    let a = c.step(&obs);
    let v: Vec<&BudgetViolation> = a
        .iter()
        .filter_map(|a| match a {
            Action::Violation(v) if v.kind == ViolationKind::Chain.code() => Some(v),
            _ => None,
        })
        .collect();
    assert_eq!(
        (v.len(), v[0].latency_ns, v[0].budget_ns),
        (1, 40 * MS, 30 * MS)
    );
    assert!(
        c.events("chain_budget")[0]
            .detail
            .contains("40.000 ms > budget 30.000 ms")
    );
    assert_eq!(
        c.orders(),
        [SafetyOrderKind::Hold, SafetyOrderKind::FreezeArm]
    );
    // A command whose origin never passed tactile/sample is not part of the chain.
    c.step(&[Observation::Message {
        topic: 2,
        stamp: stamp(3, 3, 7, t + 60 * MS),
    }]);
    let s = c.sup.summary(&c.clock);
    assert_eq!((s.chains[0].count, s.chains[0].misses), (2, 1));
    assert_eq!((s.hops[0].count, s.hops[0].misses), (2, 2));
    // Within budget for the clear time (1 s): Resume.
    c.run(1_100, &ALL);
    assert_eq!(c.orders().last(), Some(&SafetyOrderKind::Resume));
}

#[test]
fn restarts_back_off_exponentially_and_give_up_after_the_limit() {
    let mut c = Cell::new();
    c.run(200, &ALL);
    let mut delays = Vec::new();
    for _ in 0..6 {
        let pid = c.pids[VISION];
        c.step(&[Observation::Exited {
            process: VISION,
            pid,
            code: Some(1),
            signal: None,
        }]);
        let mut waited = 0;
        while c.pids[VISION] == pid && waited < 10_000 {
            c.clock.advance(10 * MS);
            waited += 10;
            let a = c.step(&[]);
            c.spawn_requested(&a);
        }
        delays.push(waited);
    }
    assert_eq!(&delays[..5], [100, 200, 400, 800, 1_600]);
    assert_eq!(
        c.events("gave_up").len(),
        1,
        "the sixth death in a row is given up"
    );
}

#[test]
fn the_job_ends_when_grasp_exits_and_the_rest_stop_in_order() {
    let mut c = Cell::new();
    c.run(200, &ALL);
    let pid = c.pids[GRASP];
    let a = c.step(&[Observation::Exited {
        process: GRASP,
        pid,
        code: Some(0),
        signal: None,
    }]);
    // Stopped in file order: tactile first, then vision.
    assert!(a.contains(&Action::Terminate {
        process: TACTILE,
        pid: c.pids[TACTILE]
    }));
    let a = c.step(&[Observation::Exited {
        process: TACTILE,
        pid: c.pids[TACTILE],
        code: None,
        signal: Some(15),
    }]);
    assert!(a.contains(&Action::Terminate {
        process: VISION,
        pid: c.pids[VISION]
    }));
    // Vision ignores SIGTERM: SIGKILL after the grace time, then exit 0.
    c.clock.advance(2_100 * MS);
    let a = c.step(&[]);
    assert!(a.contains(&Action::Kill {
        process: VISION,
        pid: c.pids[VISION]
    }));
    let a = c.step(&[Observation::Exited {
        process: VISION,
        pid: c.pids[VISION],
        code: None,
        signal: Some(9),
    }]);
    assert!(a.contains(&Action::Exit(0)));
    assert!(c.events("died").is_empty(), "stopping is not a fault");
}

#[test]
fn a_grip_decision_becomes_one_grip_line_naming_the_grasp_the_evidence_and_the_window() {
    let mut c = Cell::new();
    let topic = c
        .sup
        .plan
        .topics
        .iter()
        .position(|t| *t == shm_types::service::GRIP_DECISION)
        .unwrap();
    let mut d = shm_types::GripDecision::zeroed();
    d.stamp = stamp(GRASP as u32 + 1, 1, 900 * MS, 901 * MS);
    d.attempt = 3;
    d.kind = shm_types::DecisionKind::Unholdable.code();
    d.channel = shm_types::DecisionChannel::Tactile.code();
    d.evidence = 12.5;
    d.threshold = 0.05;
    d.from_n = 4.2;
    d.to_n = 4.2;
    d.floor_n = 4.7;
    d.ceiling_n = 4.2;
    c.clock.advance(MS);
    c.step(&[Observation::Grip { topic, decision: d }]);
    let lines = c.events("unholdable");
    assert_eq!(lines.len(), 1, "{:?}", c.actions);
    let e = &lines[0];
    assert_eq!(e.kind, EventKind::Grip);
    assert_eq!(e.process.as_deref(), Some("grasp"));
    assert_eq!(e.at_ns, 900 * MS);
    assert!(
        e.detail.contains("pick 3") && e.detail.contains("tactile"),
        "{}",
        e.detail
    );
    assert!(e.detail.contains("window 4.70–4.20 N"), "{}", e.detail);
    assert_eq!(e.reaction, "object put back");
    // A decision is not a fault.
    assert!(c.sup.faults.iter().all(|f| f.what != "unholdable"));
}

#[test]
fn a_heartbeat_reporting_its_device_faulted_holds_until_it_clears_and_a_degradable_one_only_degrades()
 {
    let mut c = Cell::new();
    c.run(500, &ALL);
    assert!(c.orders().is_empty());
    let faulted = |c: &mut Cell, p: usize| {
        let Observation::Heartbeat(mut hb) = c.heartbeat(p) else {
            unreachable!()
        };
        hb.state = ProcessState::Faulted.code();
        Observation::Heartbeat(hb)
    };
    // Tactile (critical) reports its device faulted: one fault event, HOLD and freeze, and
    // repeated Faulted heartbeats open no second fault.
    for _ in 0..3 {
        c.clock.advance(100 * MS);
        let obs = [
            faulted(&mut c, TACTILE),
            c.heartbeat(VISION),
            c.heartbeat(GRASP),
        ];
        c.step(&obs);
    }
    let device = c.events("device");
    assert_eq!(device.len(), 1, "{device:?}");
    assert_eq!(device[0].process.as_deref(), Some("tactile"));
    assert!(device[0].reaction.starts_with("HOLD + freeze arm"));
    assert_eq!(
        c.orders(),
        [SafetyOrderKind::Hold, SafetyOrderKind::FreezeArm]
    );
    assert!(c.sup.safe_state());
    // Running again: the fault is recovered and Resume ordered.
    c.run(100, &ALL);
    let rec = c.events("recovered");
    assert_eq!(rec.len(), 1);
    assert_eq!(rec[0].fault, Some(device[0].id));
    assert_eq!(c.orders().last(), Some(&SafetyOrderKind::Resume));
    assert!(!c.sup.safe_state());
    // Vision is degradable here (tactile is on): its device fault degrades, orders nothing.
    let before = c.orders().len();
    c.clock.advance(100 * MS);
    let obs = [
        c.heartbeat(TACTILE),
        faulted(&mut c, VISION),
        c.heartbeat(GRASP),
    ];
    c.step(&obs);
    assert_eq!(c.events("device").len(), 2);
    assert_eq!(c.orders().len(), before);
    assert!(!c.sup.safe_state());
}

#[test]
fn the_deftgrip_commands_own_observers_are_known_and_an_impostor_is_not() {
    let mut c = Cell::new();
    let deftgrip = std::path::PathBuf::from("/opt/deftgrip/bin/deftgrip");
    c.sup.set_observer_exe(deftgrip);
    let node = |name: &str, pid: u32, exe: &str| runtime::node::NodeSeen {
        name: name.into(),
        pid: Some(pid),
        alive: true,
        exe: Some(exe.into()),
    };
    c.clock.advance(10 * MS);
    c.step(&[Observation::Nodes(vec![
        node("deftgrip-run", 900, "/opt/deftgrip/bin/deftgrip"),
        node("deftgrip-top", 901, "/opt/deftgrip/bin/deftgrip"),
    ])]);
    assert!(
        c.events("foreign_node").is_empty(),
        "{:?}",
        c.events("foreign_node")
    );
    // The same name from another executable, and an unknown name from the right one.
    c.clock.advance(10 * MS);
    c.step(&[Observation::Nodes(vec![
        node("deftgrip-ctl", 902, "/tmp/evil"),
        node("sniffer", 903, "/opt/deftgrip/bin/deftgrip"),
    ])]);
    let foreign: Vec<_> = c
        .events("foreign_node")
        .into_iter()
        .map(|e| e.process.unwrap_or_default())
        .collect();
    assert_eq!(foreign, ["deftgrip-ctl", "sniffer"]);
}
