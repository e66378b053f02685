//! The actuator's Dynamixel backend and safety layer against the fake servo bus
//! (`deftgrip-fake-dynamixel`) over a pseudo-terminal: closing on an object, holding it at the
//! commanded force, HOLD on command loss, Open refused while holding, NaN and above-guard
//! commands rejected, the Bus Watchdog trip reported, a restart that attaches without turning
//! torque off, and the faults: a servo bus silent for 1 s while holding (the grip kept with
//! torque on, a fault raised, recovery when it answers again), the overload bit (a fault, the
//! grip held) and an overheating servo (torque off).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

use actuator::backend::Hand;
use actuator::backend::dynamixel::{
    FAULT_BUS_WATCHDOG, FAULT_NO_ANSWER, FingerConfig, T42Config, T42Hand,
};
use actuator::dynamixel::control_table::{HW_OVERHEATING, HW_OVERLOAD};
use actuator::safety::{
    FAULT_SERVO_SILENT, Fault, Rejection, SafetyConfig, SafetyLayer, ServoAction, ServoState,
};
use bytemuck::Zeroable;
use shm_types::{CommandCause, GripCommand, GripMode, SafetyState, Stamp};

/// The fake servo process; killed when dropped (also if the test panics).
struct Fake {
    child: Child,
    port: PathBuf,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Fake {
    fn spawn(args: &[&str]) -> Fake {
        let mut child = Command::new(env!("CARGO_BIN_EXE_deftgrip-fake-dynamixel"))
            .args([
                "--ids",
                "1,2",
                "--start-pulse",
                "2048",
                "--object-pulse",
                "2600",
            ])
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("fake servo starts");
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut first = String::new();
        out.read_line(&mut first).unwrap();
        let port = PathBuf::from(
            first
                .trim()
                .strip_prefix("PTY ")
                .expect("first line names the pty"),
        );
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in out.lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Fake {
            child,
            port,
            lines,
            seen: Vec::new(),
        }
    }

    /// Every event line so far.
    fn events(&mut self) -> &[String] {
        self.seen.extend(self.lines.try_iter());
        &self.seen
    }

    /// Waits up to `timeout` for the event line `want`.
    fn wait_for(&mut self, want: &str, timeout: Duration) -> bool {
        if self.events().iter().any(|l| l == want) {
            return true;
        }
        let end = Instant::now() + timeout;
        loop {
            match self
                .lines
                .recv_timeout(end.saturating_duration_since(Instant::now()))
            {
                Ok(line) => {
                    let hit = line == want;
                    self.seen.push(line);
                    if hit {
                        return true;
                    }
                }
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return false,
            }
        }
    }

    /// Injects a fault (`mute MS`, `cut MS`, `error BITS`) and waits until it is in force.
    fn inject(&mut self, fault: &str) {
        let stdin = self.child.stdin.as_mut().expect("stdin is piped");
        writeln!(stdin, "{fault}")
            .and_then(|()| stdin.flush())
            .unwrap();
        let want = format!("EVENT fault {fault}");
        let want = if let Some(bits) = fault.strip_prefix("error ") {
            format!("EVENT fault error {:#04x}", bits.parse::<u8>().unwrap())
        } else {
            want
        };
        assert!(
            self.wait_for(&want, Duration::from_secs(2)),
            "the fake did not confirm {fault:?}: {:?}",
            self.events()
        );
    }

    fn torque_offs(&mut self) -> usize {
        self.events()
            .iter()
            .filter(|l| l.starts_with("EVENT torque") && l.ends_with("on=0"))
            .count()
    }
}

impl Drop for Fake {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn config(port: &std::path::Path, bus_watchdog_ms: u64) -> T42Config {
    T42Config {
        port: port.to_path_buf(),
        baud: 1_000_000,
        timeout_ms: 50,
        fingers: [
            FingerConfig {
                id: 1,
                open_pulse: 2048,
                direction: 1,
            },
            FingerConfig {
                id: 2,
                open_pulse: 2048,
                direction: 1,
            },
        ],
        current_unit_ma: 2.69,
        n_per_ma: 0.01,
        open_current_ma: 150.0,
        current_limit_ma: 1000.0,
        bus_watchdog_ms,
        closed_position_rad: 2.0,
        move_speed_rad_s: 2.0,
        status_every: 5,
    }
}

/// Where the object stops the fingers: (2600 − 2048) pulses × 2π/4096 = 0.8468 rad.
const OBJECT_RAD: f32 = 552.0 * core::f32::consts::TAU / 4096.0;

struct Rig {
    hand: T42Hand,
    layer: SafetyLayer,
    seq: u64,
}

impl Rig {
    fn attach(fake: &Fake, bus_watchdog_ms: u64) -> (Rig, ServoState) {
        let (mut hand, _) =
            T42Hand::open(config(&fake.port, bus_watchdog_ms)).expect("pty opens as a serial port");
        let now = runtime::monotonic_ns();
        let found = hand.attach(now).expect("attach");
        let mut layer = SafetyLayer::new(SafetyConfig::default()).unwrap();
        layer.attach(&found, now);
        (
            Rig {
                hand,
                layer,
                seq: 0,
            },
            found,
        )
    }

    fn command(&mut self, mode: GripMode, force_n: f32) -> GripCommand {
        self.seq += 1;
        let mut c = GripCommand::zeroed();
        c.stamp = Stamp {
            seq: self.seq,
            origin_ns: runtime::monotonic_ns(),
            ..Stamp::default()
        };
        c.mode = mode.code();
        c.cause = CommandCause::Phase.code();
        c.force_n = force_n;
        c.speed_rad_s = 2.0;
        c
    }

    /// One 10 ms servo cycle.
    fn cycle(&mut self, command: Option<GripCommand>) -> (ServoState, ServoAction) {
        let now = runtime::monotonic_ns();
        let state = self.hand.read(now);
        let action = self.layer.step(command, &state, now);
        self.hand.write(&action, now).expect("servo write");
        std::thread::sleep(Duration::from_millis(10));
        (state, action)
    }

    /// Cycles for `ms` milliseconds sending `mode` at `force_n` every cycle (None: silence).
    fn run(&mut self, ms: u64, mode: Option<GripMode>, force_n: f32) -> (ServoState, ServoAction) {
        let end = Instant::now() + Duration::from_millis(ms);
        let mut last = None;
        while Instant::now() < end || last.is_none() {
            let c = mode.map(|m| self.command(m, force_n));
            last = Some(self.cycle(c));
        }
        last.unwrap()
    }

    /// Closes on the object at 3 N and regulates 3 N.
    fn grasp(&mut self) -> (ServoState, ServoAction) {
        self.run(1000, Some(GripMode::Close), 3.0);
        self.run(200, Some(GripMode::Force), 3.0)
    }
}

fn near(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn closes_on_the_object_holds_it_and_goes_to_hold_when_commands_stop() {
    let mut fake = Fake::spawn(&[]);
    let (mut rig, found) = Rig::attach(&fake, 100);
    // The fake powers up with torque off: the layer keeps it off until a command.
    assert!(found.valid && !found.torque_on);
    let (_, a) = rig.cycle(None);
    assert_eq!(a.drive.mode, GripMode::ReleasePower);

    let (state, action) = rig.grasp();
    assert!(
        near(state.position_rad, OBJECT_RAD, 0.01),
        "fingers at {} rad",
        state.position_rad
    );
    // 3 N / 0.01 N/mA = 300 mA = 112 units of 2.69 mA → 301.3 mA → 3.013 N.
    assert!(near(state.force_n, 3.0, 0.05), "grip {} N", state.force_n);
    assert!(action.holding && state.torque_on);
    assert_eq!(action.safety, SafetyState::Normal);

    // Garbage commands change nothing: NaN and above the 10 N crush guard are rejected.
    let nan = rig.command(GripMode::Force, f32::NAN);
    rig.cycle(Some(nan));
    let crush = rig.command(GripMode::Force, 50.0);
    let (_, a) = rig.cycle(Some(crush));
    assert_eq!(rig.layer.rejected(Rejection::NonFinite), 1);
    assert_eq!(rig.layer.rejected(Rejection::AboveCrushGuard), 1);
    assert_eq!(a.drive.force_n, 3.0);

    // Commands stop: HOLD at the last grip after the 100 ms watchdog.
    let (state, action) = rig.run(300, None, 0.0);
    assert_eq!(action.safety, SafetyState::Hold);
    assert_eq!(
        (action.drive.mode, action.drive.force_n),
        (GripMode::Hold, 3.0)
    );
    assert!(
        near(state.force_n, 3.0, 0.05) && near(state.position_rad, OBJECT_RAD, 0.01),
        "{state:?}"
    );

    // Open is refused while the object is held; the fingers stay on it.
    let mut open = rig.command(GripMode::Open, 0.0);
    open.position_rad = 0.0;
    rig.cycle(Some(open));
    let (state, _) = rig.run(200, None, 0.0);
    assert_eq!(rig.layer.rejected(Rejection::OpenWhileHolding), 1);
    assert!(
        near(state.position_rad, OBJECT_RAD, 0.01) && near(state.force_n, 3.0, 0.05),
        "{state:?}"
    );
    assert_eq!(fake.torque_offs(), 0);

    // Relaxing first makes the hand release; then Open moves the fingers back.
    rig.run(300, Some(GripMode::Force), 0.0);
    let mut open = rig.command(GripMode::Open, 0.0);
    open.position_rad = 0.1;
    let (_, a) = rig.cycle(Some(open));
    assert!(a.accepted);
    let mut state = ServoState::default();
    for _ in 0..60 {
        let mut open = rig.command(GripMode::Open, 0.0);
        open.position_rad = 0.1;
        state = rig.cycle(Some(open)).0;
    }
    assert!(
        near(state.position_rad, 0.1, 0.01),
        "fingers at {} rad",
        state.position_rad
    );
}

#[test]
fn a_bus_watchdog_trip_is_reported_and_the_grip_comes_back() {
    let mut fake = Fake::spawn(&[]);
    let (mut rig, _) = Rig::attach(&fake, 100);
    rig.grasp();
    // The host goes quiet for three times the servo's 100 ms Bus Watchdog.
    std::thread::sleep(Duration::from_millis(300));
    assert!(fake.wait_for("EVENT bus-watchdog id=1", Duration::from_secs(1)));
    let mut reported = false;
    for _ in 0..10 {
        let (state, _) = rig.cycle(None);
        reported |= state.hw_error & FAULT_BUS_WATCHDOG != 0;
    }
    assert!(reported, "trip not reported");
    assert!(rig.hand.watchdog_trips >= 1);
    // The actuator's own watchdog went to HOLD, and the re-armed servos squeeze again.
    let (state, action) = rig.run(300, None, 0.0);
    assert_eq!(action.safety, SafetyState::Hold);
    assert!(near(state.force_n, 3.0, 0.05), "grip {} N", state.force_n);
}

#[test]
fn the_overload_bit_is_a_fault_that_holds_the_last_grip_with_torque_on() {
    let mut fake = Fake::spawn(&["--overload-after-ms", "300"]);
    let (mut rig, _) = Rig::attach(&fake, 100);
    rig.run(800, Some(GripMode::Close), 3.0);
    let start = Instant::now();
    let mut seen = None;
    while start.elapsed() < Duration::from_secs(2) {
        let (state, action) = rig.run(10, Some(GripMode::Force), 3.0);
        if state.hw_error & u32::from(HW_OVERLOAD) != 0 {
            seen = Some((state, action));
            break;
        }
    }
    let (state, action) = seen.expect("the overload bit is reported");
    assert!(fake.wait_for("EVENT overload id=1", Duration::from_secs(1)));
    // The actuator wrote Shutdown without overload at attach: the servo keeps its torque, and
    // the safety layer holds the last grip, 3 N, as a fault.
    assert!(state.torque_on, "{state:?}");
    assert_eq!(
        (action.safety, action.drive.mode, action.drive.force_n),
        (SafetyState::Hold, GripMode::Hold, 3.0)
    );
    assert!(rig.layer.faulted());
    assert_eq!(rig.layer.faults(Fault::Overload), 1);
    // A command to raise the grip is accepted (the watchdog is fed) and changes nothing; the
    // object stays squeezed at 3 N and torque is never turned off.
    let (state, action) = rig.run(300, Some(GripMode::Force), 5.0);
    assert_eq!(
        (action.drive.mode, action.drive.force_n),
        (GripMode::Hold, 3.0)
    );
    assert!(
        state.torque_on && near(state.force_n, 3.0, 0.05),
        "{state:?}"
    );
    assert_eq!(
        rig.layer.faults(Fault::Overload),
        1,
        "one onset, counted once"
    );
    assert_eq!(fake.torque_offs(), 0, "events: {:?}", fake.events());
}

#[test]
fn an_overheating_servo_is_turned_off_and_stays_off() {
    let mut fake = Fake::spawn(&[]);
    let (mut rig, _) = Rig::attach(&fake, 100);
    rig.grasp();
    fake.inject(&format!("error {HW_OVERHEATING}"));
    let raised = Instant::now();
    let mut off = None;
    while raised.elapsed() < Duration::from_secs(2) {
        let c = rig.command(GripMode::Force, 3.0);
        let (state, action) = rig.cycle(Some(c));
        if action.drive.mode == GripMode::ReleasePower {
            off = Some((raised.elapsed(), state, action));
            break;
        }
    }
    let (after, state, action) = off.expect("an overheating servo is turned off");
    eprintln!("overheating: torque off {after:?} after the error was raised");
    assert_eq!(action.safety, SafetyState::ReleasePower);
    assert_ne!(state.hw_error & u32::from(HW_OVERHEATING), 0);
    assert_eq!(rig.layer.faults(Fault::Overheating), 1);
    // Commands go on; torque stays off while the error stands.
    let (state, action) = rig.run(200, Some(GripMode::Force), 3.0);
    assert_eq!(action.drive.mode, GripMode::ReleasePower);
    assert!(!state.torque_on && state.force_n == 0.0, "{state:?}");
    assert!(fake.torque_offs() >= 1);
}

/// Cycles with 3 N commands until the layer raises the silent-bus fault; returns when.
fn until_silent_fault(rig: &mut Rig, since: Instant) -> (Duration, ServoState, ServoAction) {
    while since.elapsed() < Duration::from_secs(3) {
        let c = rig.command(GripMode::Force, 3.0);
        let (state, action) = rig.cycle(Some(c));
        assert_ne!(
            action.drive.mode,
            GripMode::ReleasePower,
            "torque off in the silence"
        );
        if action.fault_bits & FAULT_SERVO_SILENT != 0 {
            return (since.elapsed(), state, action);
        }
    }
    panic!("no silent-bus fault within 3 s");
}

#[test]
fn a_servo_bus_silent_for_1_s_while_holding_keeps_the_grip_and_recovers() {
    let mut fake = Fake::spawn(&[]);
    let (mut rig, _) = Rig::attach(&fake, 100);
    let (held, _) = rig.grasp();
    assert!(near(held.force_n, 3.0, 0.05));
    // No answer reaches the host for 1 s; the servos still hear it.
    fake.inject("mute 1000");
    let muted = Instant::now();
    let (after, state, action) = until_silent_fault(&mut rig, muted);
    eprintln!("servo bus silent: fault {after:?} after the last answer");
    assert!(
        after >= Duration::from_millis(500) && after < Duration::from_millis(800),
        "fault {after:?} after the bus went silent; position_unknown_ms is 500"
    );
    assert!(!state.valid && state.hw_error & FAULT_NO_ANSWER != 0);
    assert_eq!(
        (action.safety, action.drive.mode, action.drive.force_n),
        (SafetyState::Hold, GripMode::Hold, 3.0)
    );
    assert!(rig.layer.faulted());
    // Through the rest of the silence: HOLD at 3 N, never torque off.
    let mut answered = None;
    while muted.elapsed() < Duration::from_secs(3) {
        let c = rig.command(GripMode::Force, 3.0);
        let (state, action) = rig.cycle(Some(c));
        assert_ne!(action.drive.mode, GripMode::ReleasePower);
        if state.valid {
            answered = Some((muted.elapsed(), state, action));
            break;
        }
        assert_eq!(
            (action.drive.mode, action.drive.force_n),
            (GripMode::Hold, 3.0)
        );
    }
    let (back, state, action) = answered.expect("the bus answers again after 1 s");
    eprintln!("servo bus silent: answers again {back:?} after the silence began");
    // The servos held by themselves: torque on, fingers on the object, 3 N.
    assert!(
        state.torque_on
            && near(state.force_n, 3.0, 0.05)
            && near(state.position_rad, OBJECT_RAD, 0.01),
        "{state:?}"
    );
    assert_eq!(
        action.fault_bits, 0,
        "the fault clears when the bus answers"
    );
    assert!(!rig.layer.faulted());
    assert_eq!(rig.layer.faults(Fault::ServoSilent), 1);
    // The next valid command is followed again.
    let (_, action) = rig.run(50, Some(GripMode::Force), 3.0);
    assert_eq!(action.safety, SafetyState::Normal);
    assert_eq!(fake.torque_offs(), 0, "events: {:?}", fake.events());
}

#[test]
fn a_cut_servo_bus_for_1_s_keeps_torque_on_and_the_grip_comes_back() {
    let mut fake = Fake::spawn(&[]);
    let (mut rig, _) = Rig::attach(&fake, 100);
    rig.grasp();
    // Nothing gets through for 1 s: the servos' 100 ms Bus Watchdog trips and stops them.
    fake.inject("cut 1000");
    let cut = Instant::now();
    let (after, _, action) = until_silent_fault(&mut rig, cut);
    eprintln!("servo bus cut: fault {after:?} after the cut");
    assert_eq!(
        (action.drive.mode, action.drive.force_n),
        (GripMode::Hold, 3.0)
    );
    assert!(fake.wait_for("EVENT bus-watchdog id=1", Duration::from_secs(2)));
    // Back: the watchdog is re-armed, the held goals are written again, the grip is 3 N.
    let mut state = ServoState::default();
    while cut.elapsed() < Duration::from_millis(2500) {
        let c = rig.command(GripMode::Force, 3.0);
        state = rig.cycle(Some(c)).0;
    }
    assert!(rig.hand.watchdog_trips >= 1);
    assert!(
        state.valid && state.torque_on && near(state.force_n, 3.0, 0.05),
        "{state:?}"
    );
    assert!(!rig.layer.faulted());
    assert_eq!(fake.torque_offs(), 0, "events: {:?}", fake.events());
}

#[test]
fn a_restarted_actuator_attaches_without_turning_torque_off() {
    let mut fake = Fake::spawn(&[]);
    let (mut rig, _) = Rig::attach(&fake, 1000);
    let (held, _) = rig.grasp();
    assert!(near(held.force_n, 3.0, 0.05));
    // The actuator dies (nothing is sent on the way out) and a new one starts.
    drop(rig);
    let (mut rig, found) = Rig::attach(&fake, 1000);
    assert!(found.torque_on);
    assert!(
        near(found.force_n, 3.0, 0.05) && near(found.position_rad, OBJECT_RAD, 0.01),
        "{found:?}"
    );
    let (state, action) = rig.run(300, None, 0.0);
    assert_eq!(action.safety, SafetyState::Hold);
    assert_eq!(action.drive.mode, GripMode::Hold);
    assert!(near(action.drive.force_n, 3.0, 0.05));
    assert!(
        near(state.force_n, 3.0, 0.05) && near(state.position_rad, OBJECT_RAD, 0.01),
        "{state:?}"
    );
    assert_eq!(fake.torque_offs(), 0, "events: {:?}", fake.events());
}

/// The `actuator` process itself (dynamixel backend) on the fake servo, driven cycle by cycle:
/// what it publishes on `actuator/state` and the state its heartbeats carry.
struct ProcessRig {
    actuator: actuator::process::Actuator,
    inbox: runtime::contract::Mailbox,
    out: runtime::contract::Sent,
    seq: u64,
}

impl ProcessRig {
    fn new(fake: &Fake) -> ProcessRig {
        use runtime::contract::Process;
        let text = format!(
            r#"
[graph]
name = "actuator-fake"
prefix = "actuator_fake"

[[process]]
name = "actuator"
kind = "actuator"
backend = "dynamixel"
trigger = "grasp/grip_command"
outputs = ["actuator/state"]
[[process.input]]
service = "grasp/grip_command"
[process.params]
cycle_ms = 10
[process.params.dynamixel]
port = "{}"
timeout_ms = 20
bus_watchdog_ms = 100
status_every = 5
fingers = [ {{ id = 1, open_pulse = 2048 }}, {{ id = 2, open_pulse = 2048 }} ]

[[process]]
name = "grasp"
kind = "grasp"
period = "10 ms"
outputs = ["grasp/grip_command"]
"#,
            fake.port.display()
        );
        let g = runtime::Graph::parse(std::path::Path::new("fake.toml"), &text, None, 2)
            .expect("the graph parses");
        let entry = g.processes.iter().find(|p| p.kind == "actuator").unwrap();
        let params: actuator::ActuatorParams = g.checked_params(entry).expect("params pass");
        ProcessRig {
            actuator: actuator::process::Actuator::new(&params, entry).expect("the hand opens"),
            inbox: runtime::contract::Mailbox::default(),
            out: runtime::contract::Sent::default(),
            seq: 0,
        }
    }

    /// One 10 ms cycle with a `mode` command at `force_n`; the state it published.
    fn cycle(&mut self, mode: GripMode, force_n: f32) -> shm_types::ActuatorState {
        use runtime::contract::{Process, Wake};
        use shm_types::{AnyMessage, Message, service};
        self.seq += 1;
        let now = runtime::monotonic_ns();
        let mut c = GripCommand::zeroed();
        c.stamp = Stamp {
            seq: self.seq,
            origin_ns: now,
            ..Stamp::default()
        };
        c.mode = mode.code();
        c.cause = CommandCause::Phase.code();
        c.force_n = force_n;
        c.speed_rad_s = 2.0;
        self.inbox.deliver(service::GRIP_COMMAND.name, c.wrap());
        self.out.begin(now);
        self.actuator
            .step(Wake::Input, now, &mut self.inbox, &mut self.out)
            .expect("a step never fails on a silent bus");
        std::thread::sleep(Duration::from_millis(10));
        self.out
            .messages
            .iter()
            .find_map(|(t, m)| match m {
                AnyMessage::ActuatorState(s) if *t == service::ACTUATOR_STATE.name => Some(*s),
                _ => None,
            })
            .expect("every cycle publishes the hand's state")
    }

    fn heartbeat_state(&self) -> shm_types::ProcessState {
        runtime::contract::Process::state(&self.actuator)
    }
}

#[test]
fn the_actuator_process_says_faulted_in_its_heartbeat_and_hand_state_while_the_bus_is_silent() {
    use shm_types::ProcessState;
    let mut fake = Fake::spawn(&[]);
    let mut p = ProcessRig::new(&fake);
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(1000) {
        p.cycle(GripMode::Close, 3.0);
    }
    let mut s = p.cycle(GripMode::Force, 3.0);
    for _ in 0..20 {
        s = p.cycle(GripMode::Force, 3.0);
    }
    assert!(near(s.force_n, 3.0, 0.05), "{s:?}");
    assert_eq!(p.heartbeat_state(), ProcessState::Running);

    fake.inject("mute 1000");
    let muted = Instant::now();
    let mut faulted = None;
    while muted.elapsed() < Duration::from_secs(3) {
        let s = p.cycle(GripMode::Force, 3.0);
        if p.heartbeat_state() == ProcessState::Faulted {
            faulted = Some((muted.elapsed(), s));
            break;
        }
    }
    let (after, s) = faulted.expect("the heartbeat says Faulted");
    eprintln!("actuator process: Faulted {after:?} after the bus went silent");
    assert_ne!(
        s.hw_error & FAULT_SERVO_SILENT,
        0,
        "the hand state says so: {s:?}"
    );
    assert_eq!(
        (s.safety, s.mode),
        (SafetyState::Hold.code(), GripMode::Hold.code())
    );
    let mut recovered = None;
    while muted.elapsed() < Duration::from_secs(4) {
        let s = p.cycle(GripMode::Force, 3.0);
        if p.heartbeat_state() != ProcessState::Faulted {
            recovered = Some((muted.elapsed(), s));
            break;
        }
        assert_eq!(
            s.mode,
            GripMode::Hold.code(),
            "torque kept on, grip held: {s:?}"
        );
    }
    let (back, s) = recovered.expect("the fault clears when the bus answers");
    eprintln!("actuator process: fault cleared {back:?} after the silence began");
    assert!(back >= Duration::from_millis(1000), "cleared at {back:?}");
    assert_eq!(s.hw_error & FAULT_SERVO_SILENT, 0);
    assert!(
        near(s.force_n, 3.0, 0.05),
        "the servos held by themselves: {s:?}"
    );
    let s = p.cycle(GripMode::Force, 3.0);
    assert_eq!(s.safety, SafetyState::Normal.code());
    assert_eq!(p.heartbeat_state(), ProcessState::Running);
    assert_eq!(fake.torque_offs(), 0, "events: {:?}", fake.events());
}
