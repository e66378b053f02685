//! The `deftgrip-actuator` process with the `sim` backend, over iceoryx2 under its own prefix:
//! this test plays `grasp` (grip commands) and `world` (the simulated hand) and checks what the
//! actuator drives and publishes: the cause stamp of the applied command, rejections of a NaN and
//! an above-guard command, and HOLD when the commands stop.

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use bytemuck::Zeroable;
use runtime::{Input, Node, Output, monotonic_ns};
use shm_types::{
    ActuatorState, CommandCause, GripCommand, GripMode, SafetyState, Sealed, Stamp, service,
};

struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

const GRAPH: &str = r#"
[graph]
name = "actuator-test"
prefix = "unused"

[[process]]
name = "grasp"
kind = "grasp"
outputs = ["grasp/grip_command"]

[[process]]
name = "world"
kind = "world"
outputs = ["world/hand_state"]

[[process]]
name = "actuator"
kind = "actuator"
backend = "sim"
trigger = "grasp/grip_command"
outputs = ["actuator/state", "world/hand_drive"]
[[process.input]]
service = "grasp/grip_command"
max_age = "200 ms"
[[process.input]]
service = "world/hand_state"
[process.params]
cycle_ms = 10
[process.params.safety]
crush_guard_n = 8.0
watchdog_ms = 100
"#;

fn force_command(origin_ns: u64, force_n: f32) -> GripCommand {
    let mut c = GripCommand::zeroed();
    c.stamp = Stamp::captured_at(origin_ns);
    c.mode = GripMode::Force.code();
    c.cause = CommandCause::TactileSlip.code();
    c.force_n = force_n;
    c
}

/// The simulated hand: holds an object at 0.8 rad with whatever force it is driven to.
fn world_step(
    drive: &Input<GripCommand>,
    hand_state: &mut Output<ActuatorState>,
    world_force: &mut f32,
) {
    while let Some(d) = drive.receive(monotonic_ns()).unwrap() {
        *world_force = d.force_n;
    }
    let mut s = ActuatorState::zeroed();
    s.stamp = Stamp::captured_at(monotonic_ns());
    s.position_rad = 0.8;
    s.force_n = *world_force;
    s.mode = GripMode::Force.code();
    hand_state.send(s).unwrap();
}

#[test]
fn the_sim_actuator_applies_commands_with_their_stamps_rejects_garbage_and_holds_when_they_stop() {
    let prefix = format!("act_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    let dir = tempfile::tempdir().unwrap();
    let graph = dir.path().join("graph.toml");
    std::fs::write(&graph, GRAPH).unwrap();

    let grasp = Node::open(&prefix, "grasp", 0).unwrap();
    let world = Node::open(&prefix, "world", 1).unwrap();
    let mut commands: Output<GripCommand> = Output::new(&grasp, service::GRIP_COMMAND).unwrap();
    let states: Input<ActuatorState> = Input::new(&grasp, service::ACTUATOR_STATE, None).unwrap();
    let mut hand_state: Output<ActuatorState> =
        Output::new(&world, service::WORLD_HAND_STATE).unwrap();
    let drive: Input<GripCommand> = Input::new(&world, service::WORLD_HAND_DRIVE, None).unwrap();

    let _actuator = Guard(
        Command::new(env!("CARGO_BIN_EXE_deftgrip-actuator"))
            .args(["--graph", graph.to_str().unwrap(), "--process", "actuator"])
            .env("DEFTGRIP_PREFIX", &prefix)
            .spawn()
            .unwrap(),
    );

    let mut world_force = 0.0f32;

    // Phase 1: 3 N commands every 10 ms for 1.5 s.
    let mut sent: Vec<Stamp> = Vec::new();
    let mut matched = None;
    let end = Instant::now() + Duration::from_millis(1500);
    while Instant::now() < end {
        world_step(&drive, &mut hand_state, &mut world_force);
        sent.push(commands.send(force_command(monotonic_ns(), 3.0)).unwrap());
        std::thread::sleep(Duration::from_millis(10));
        while let Some(s) = states.receive(monotonic_ns()).unwrap() {
            if let Some(c) = sent.iter().find(|c| c.seq == s.command_seq) {
                matched = Some((s, *c));
            }
        }
    }
    let (state, cause) = matched.expect("an ActuatorState naming one of the commands sent");
    // The cause stamp: origin and sequence of the command applied.
    assert_eq!(state.stamp.origin_ns, cause.origin_ns);
    assert!(state.applied_ns >= cause.origin_ns);
    assert_eq!(state.safety, SafetyState::Normal.code());
    assert_eq!(state.mode, GripMode::Force.code());
    assert_eq!(
        world_force, 3.0,
        "the world's hand is driven to the commanded 3 N"
    );

    // Phase 2: a NaN (CRC valid) and a 20 N command above the 8 N guard; then silence.
    let mut nan = force_command(monotonic_ns(), f32::NAN);
    nan.seal();
    commands.send(nan).unwrap();
    std::thread::sleep(Duration::from_millis(5));
    commands.send(force_command(monotonic_ns(), 20.0)).unwrap();
    let mut last = state;
    let end = Instant::now() + Duration::from_millis(500);
    while Instant::now() < end {
        world_step(&drive, &mut hand_state, &mut world_force);
        std::thread::sleep(Duration::from_millis(10));
        while let Some(s) = states.receive(monotonic_ns()).unwrap() {
            last = s;
        }
    }
    assert!(last.rejected >= 2, "rejected {}", last.rejected);
    assert_eq!(last.safety, SafetyState::Hold.code());
    assert_eq!(last.mode, GripMode::Hold.code());
    // HOLD keeps the last valid grip, 3 N; the 20 N command never reached the hand.
    assert_eq!(world_force, 3.0);
    assert!(last.hw_error == 0);
}
