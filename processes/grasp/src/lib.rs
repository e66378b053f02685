//! The grasp phase machine (DESIGN §3): paper 000's Fig. 1 loop, with paper 002's corrective
//! approach before it and paper 001's tactile regulator inside it.
//!
//! Consumes vision events (`vision/event`: contact, stop-closing, slip, rotation, collision),
//! slip regulator states (`slip/state`, one per tactile sample at 100 Hz), actuator states
//! (`actuator/state`) and arm states (`arm/state`). Publishes grip commands
//! (`grasp/grip_command`), arm commands (`grasp/arm_command`) and a phase event
//! (`grasp/phase`) for every transition. Every command and phase event carries the origin stamp
//! of the input that caused it, so the supervisor measures, e.g., tactile capture → actuator
//! applied from the stamps.
//!
//! Phases, one pick-and-place:
//!
//! 1. **Approach** — the arm runs segment 0 (pre-grasp → grasp pose P0).
//! 2. **Close** — the hand closes at constant speed with a low force limit until contact: a
//!    vision `Contact` event (000 §III-C) or, tactile-only, the grip force reaching the contact
//!    force.
//! 3. **Grasp** — closing continues until an Index for Grasping fires (000 §III-D, vision
//!    `StopClosing`) or, tactile-only, the grip force reaches the initial force `F_des`. The
//!    hand then holds its closure: the grip force at that moment becomes `F_des`.
//! 4. **Probe** — with tactile sensing, the hand holds still for the probing period while the
//!    slip regulator calibrates d_max (001 §IV-G).
//! 5. **Transport** — the arm runs P0 → P1 → … (000 Fig. 13). A vision slip (l_diff) or
//!    rotation (h_diff) event tightens the grip by one step (000 §III-E); the tactile regulator's
//!    setpoint F_G = F_des + α Σβ (001 eq. 9) raises it. Neither goes above the crush guard.
//! 6. **Place** and **Release** — at the last waypoint the grip relaxes to zero force, then the
//!    hand opens (the actuator refuses to open a hand that still holds).
//!
//! **SafeHold** — on the supervisor's HOLD, when the actuator reports torque off or a fault
//! while the hand holds (Grasp, Probe, Transport: see [`actuator_fault`]), or when the machine
//! starts and the actuator reports a hand that already holds (a restart of the grasp process in
//! the middle of a pick), the arm freezes and the grip is held; the machine stays there (no
//! Open, no new approach, and an arm that moves again is frozen again).
//!
//! The machine is plain logic: [`GraspMachine::step`] takes one input and the time, and
//! returns what to publish. It does not allocate.

#![forbid(unsafe_code)]

pub mod force;
pub mod process;

use bytemuck::Zeroable;
use serde::Deserialize;
use shm_types::{
    ActuatorState, ArmCommand, ArmCommandKind, ArmMode, ArmState, CommandCause, DecisionChannel,
    DecisionKind, GripCommand, GripDecision, GripMode, Phase, PhaseEvent, SlipState, Stamp,
    VisionEvent, VisionEventKind,
};

use force::{Decision, ForcePolicy, Step};
pub use force::{ForceLaw, ForceParams};

/// Which sensing channels the grasp uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sensing {
    /// Paper 000's hygienic cell: the camera only.
    Vision,
    /// Paper 001's cell: the tactile pads only.
    Tactile,
    /// Both (the default).
    Both,
}

impl Sensing {
    /// Uses vision events.
    pub fn vision(self) -> bool {
        matches!(self, Sensing::Vision | Sensing::Both)
    }
    /// Uses the tactile regulator.
    pub fn tactile(self) -> bool {
        matches!(self, Sensing::Tactile | Sensing::Both)
    }
}

/// The corrective offset after a premature collision (paper 002 §IV-B).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CorrectionStrategy {
    /// No reaction: a collision is ignored (the approach goes on).
    Off,
    /// The baseline: a rotation of `rotation_deg` about a random axis.
    RandomRotation,
    /// A translation of `translation_mm` toward the colliding finger.
    Translation,
    /// A rotation of `rotation_deg` that turns the colliding finger away from the object.
    Rotation,
    /// A rotation of `combined_rotation_deg` plus a translation of `combined_translation_mm`.
    Combined,
}

/// Tool speed downward from which the arm counts as lowering the object, mm/s.
pub const LOWERING_MM_S: f32 = 5.0;

/// Actuator states in a row that must show a held grip before a machine that has not picked
/// yet adopts it (a restarted grasp process; 5 states = 50 ms at the actuator's 100 Hz).
pub const ADOPT_STATES: u32 = 5;

/// `hw_error` bits of an `actuator/state` that are faults the actuator reacts to (it holds the
/// grip, or turns torque off when holding is unsafe, and reports itself `Faulted`): bits 0–7,
/// the servo's own Hardware Error Status, and bit 10, the servo bus silent for longer than the
/// actuator's bound (`actuator::safety::FAULT_SERVO_SILENT`). Bits 8 and 9 (a Bus Watchdog trip
/// latched for a second, one cycle without an answer) are transient and not faults.
pub const ACTUATOR_FAULT_BITS: u32 = 0xFF | 1 << 10;

/// Whether `a` says the hand no longer does what the machine commands: torque off
/// (RELEASE-POWER, by an operator's order or for a hardware error that makes holding unsafe),
/// or a fault of [`ACTUATOR_FAULT_BITS`] (the actuator then keeps the last grip and changes it
/// no more). A machine that holds must not go on as if it held: it goes to SafeHold.
pub fn actuator_fault(a: &ActuatorState) -> bool {
    a.safety == shm_types::SafetyState::ReleasePower.code()
        || a.mode == GripMode::ReleasePower.code()
        || a.hw_error & ACTUATOR_FAULT_BITS != 0
}

/// `[process.params]` of the grasp process. Forces are per finger, newtons.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspParams {
    /// Sensing configuration.
    pub sensing: Sensing,
    /// Pick-and-place cycles to run; 0 runs until stopped.
    pub picks: u32,
    /// Wait this long after start-up before the first pick, milliseconds.
    pub start_delay_ms: u64,
    /// Closing speed of the proximal joints, radians per second.
    pub close_speed_rad_s: f32,
    /// Force limit while closing toward the object (before contact).
    pub approach_force_limit_n: f32,
    /// Force limit while closing after contact until an IfG stops it (vision).
    pub grasp_force_limit_n: f32,
    /// Tactile-only: grip force at which contact is declared.
    pub contact_force_n: f32,
    /// Tactile-only: F_des, the grip force at which closing stops (001 §IV-G).
    pub initial_force_n: f32,
    /// Grip added by one vision slip or rotation event (000 §III-E).
    pub tighten_step_n: f32,
    /// Smallest grip ever commanded while holding an object.
    pub hold_floor_n: f32,
    /// Largest grip ever commanded (the object's crush guard).
    pub crush_guard_n: f32,
    /// Probing period with tactile sensing, milliseconds (001 §IV-G).
    pub probe_ms: u64,
    /// Give up when no contact is seen this long after closing starts, milliseconds.
    pub contact_timeout_ms: u64,
    /// Stop closing anyway this long after contact, milliseconds.
    pub grasp_timeout_ms: u64,
    /// Time allowed for opening at the place pose, milliseconds.
    pub release_ms: u64,
    /// Wait after the release before the next pick, milliseconds.
    pub settle_ms: u64,
    /// Proximal joint position of the open hand, radians.
    pub open_position_rad: f32,
    /// Smallest change of the tactile setpoint that produces a new command, newtons.
    pub setpoint_deadband_n: f32,
    /// A motion command sent to an arm at rest must show the arm moving within this long,
    /// milliseconds; otherwise it is sent again (a command lost on the way must not leave the
    /// cell waiting forever). 0 disables the check.
    pub arm_ack_ms: u64,
    /// Times an unanswered motion command is sent again before the pick gives up: in
    /// `Transport` (an object in the hand) the machine goes to SafeHold, holding the grip;
    /// elsewhere the pick fails and the hand opens.
    pub arm_resends: u32,
    /// Re-send the standing grip command when none was sent for this long, milliseconds, so
    /// the actuator's command watchdog (DESIGN §5) sees a live controller. 0 disables it.
    pub refresh_ms: u64,
    /// Reaction to a vision `Collision` during the approach (002 §IV-B).
    pub correction: CorrectionStrategy,
    /// Give the pick up after this many corrections (002 §IV-B: "a totally different grasp").
    pub max_corrections: u32,
    /// Each of the two straight retreats, millimetres (002: 2 cm).
    pub retreat_mm: f32,
    /// Speed of the retreats, millimetres per second; 0 uses the arm's approach speed.
    pub retreat_speed_mm_s: f32,
    /// Rotation of the `random_rotation` and `rotation` strategies, degrees (002: 25°).
    pub rotation_deg: f32,
    /// Translation of the `translation` strategy, millimetres (002: 25 mm).
    pub translation_mm: f32,
    /// Rotation part of the `combined` strategy, degrees (002: 15°).
    pub combined_rotation_deg: f32,
    /// Translation part of the `combined` strategy, millimetres (002: 10 mm).
    pub combined_translation_mm: f32,
    /// Seed of the random axes of `random_rotation`.
    pub correction_seed: u64,
    /// The grip-force policy: its law and force window ([`force`]).
    pub force: ForceParams,
    /// Lift-off before the transport path: the arm first raises the object this far, slowly,
    /// millimetres; 0 goes straight into the path (papers 000 and 001).
    pub lift_off_mm: f32,
    /// Speed of the lift-off, millimetres per second.
    pub lift_off_speed_mm_s: f32,
    /// After the lift-off, the path starts once no slip was read for this long, milliseconds.
    pub hold_quiet_ms: u64,
    /// … or after this long at the latest, milliseconds.
    pub hold_wait_ms: u64,
    /// The grip the lift-off held is raised by this factor before the path (its accelerations
    /// add to the load: 1 + a/g, 1.1 for 1 m/s²); 1 leaves it.
    pub path_margin: f32,
}

impl Default for GraspParams {
    fn default() -> Self {
        GraspParams {
            sensing: Sensing::Both,
            picks: 1,
            start_delay_ms: 500,
            close_speed_rad_s: 0.8,
            approach_force_limit_n: 1.5,
            grasp_force_limit_n: 4.0,
            contact_force_n: 0.15,
            initial_force_n: 1.0,
            tighten_step_n: 0.3,
            hold_floor_n: 0.2,
            crush_guard_n: 6.0,
            probe_ms: 500,
            contact_timeout_ms: 6_000,
            grasp_timeout_ms: 3_000,
            release_ms: 1_000,
            settle_ms: 1_000,
            open_position_rad: 0.0,
            setpoint_deadband_n: 0.01,
            refresh_ms: 20,
            arm_ack_ms: 250,
            arm_resends: 3,
            correction: CorrectionStrategy::Rotation,
            max_corrections: 4,
            retreat_mm: 20.0,
            retreat_speed_mm_s: 0.0,
            rotation_deg: 25.0,
            translation_mm: 25.0,
            combined_rotation_deg: 15.0,
            combined_translation_mm: 10.0,
            correction_seed: 1,
            force: ForceParams::default(),
            lift_off_mm: 0.0,
            lift_off_speed_mm_s: 15.0,
            hold_quiet_ms: 150,
            hold_wait_ms: 1_500,
            path_margin: 1.0,
        }
    }
}

impl GraspParams {
    /// Checks ranges; the message names the key and what is accepted.
    pub fn validate(&self) -> Result<(), contract::Invalid> {
        use contract::Invalid;
        let positive = [
            ("close_speed_rad_s", self.close_speed_rad_s),
            ("approach_force_limit_n", self.approach_force_limit_n),
            ("grasp_force_limit_n", self.grasp_force_limit_n),
            ("contact_force_n", self.contact_force_n),
            ("initial_force_n", self.initial_force_n),
            ("crush_guard_n", self.crush_guard_n),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(Invalid::new(key, format!("{v}: must be a positive number")));
            }
        }
        if !self.hold_floor_n.is_finite()
            || self.hold_floor_n < 0.0
            || self.hold_floor_n >= self.crush_guard_n
        {
            return Err(Invalid::new(
                "hold_floor_n",
                format!(
                    "{} must be at least 0 and below crush_guard_n = {}",
                    self.hold_floor_n, self.crush_guard_n
                ),
            ));
        }
        if self.initial_force_n > self.crush_guard_n {
            return Err(Invalid::new(
                "initial_force_n",
                format!(
                    "{} is above crush_guard_n = {}",
                    self.initial_force_n, self.crush_guard_n
                ),
            ));
        }
        let correction = [
            ("retreat_mm", self.retreat_mm),
            ("retreat_speed_mm_s", self.retreat_speed_mm_s),
            ("rotation_deg", self.rotation_deg),
            ("translation_mm", self.translation_mm),
            ("combined_rotation_deg", self.combined_rotation_deg),
            ("combined_translation_mm", self.combined_translation_mm),
            ("lift_off_mm", self.lift_off_mm),
        ];
        for (key, v) in correction {
            if !(v.is_finite() && (0.0..=1000.0).contains(&v)) {
                return Err(Invalid::new(
                    key,
                    format!("{v}: must be a number from 0 to 1000"),
                ));
            }
        }
        if !(self.path_margin.is_finite() && (1.0..=3.0).contains(&self.path_margin)) {
            return Err(Invalid::new(
                "path_margin",
                format!("{}: accepted 1 to 3", self.path_margin),
            ));
        }
        if !(self.lift_off_speed_mm_s.is_finite() && self.lift_off_speed_mm_s > 0.0) {
            return Err(Invalid::new(
                "lift_off_speed_mm_s",
                format!("{}: must be a positive speed", self.lift_off_speed_mm_s),
            ));
        }
        if !self.setpoint_deadband_n.is_finite() || self.setpoint_deadband_n < 0.0 {
            return Err(Invalid::new(
                "setpoint_deadband_n",
                format!("{}: must be 0 or more", self.setpoint_deadband_n),
            ));
        }
        if !self.tighten_step_n.is_finite() || self.tighten_step_n < 0.0 {
            return Err(Invalid::new(
                "tighten_step_n",
                format!("{}: must be 0 or more", self.tighten_step_n),
            ));
        }
        self.force.validate()
    }
}

impl contract::Validate for GraspParams {
    fn validate_params(&self, _entry: &contract::ProcessSpec) -> Result<(), contract::Invalid> {
        self.validate()
    }
}

/// One input of the phase machine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// A vision event.
    Vision(VisionEvent),
    /// A slip regulator state.
    Slip(SlipState),
    /// What the actuator applied.
    Actuator(ActuatorState),
    /// Where the arm is.
    Arm(ArmState),
    /// Time passed (timeouts).
    Tick,
    /// The supervisor ordered HOLD: keep the grip, freeze the arm.
    SafeHold,
    /// The operator resumed (`deftgrip ctl resume`: a Resume order with reason Operator):
    /// leave SafeHold for the phase it interrupted, and start picks again after a `place`.
    Resume,
    /// The operator's `place` (`end = false`) or `stop` (`end = true`): finish the pick in
    /// progress by placing what is held, then start no new one; with `end` the job ends.
    Finish {
        /// End the job once the pick is placed.
        end: bool,
    },
}

/// What a step wants published.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Outputs {
    /// A grip command.
    pub grip: Option<GripCommand>,
    /// An arm command.
    pub arm: Option<ArmCommand>,
    /// A phase transition.
    pub phase: Option<PhaseEvent>,
    /// A decision of the grip-force policy.
    pub decision: Option<GripDecision>,
}

/// Counters of the machine, for reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GraspCounts {
    /// Picks started.
    pub picks_started: u32,
    /// Picks that reached the release.
    pub picks_released: u32,
    /// Picks given up.
    pub picks_failed: u32,
    /// Grip increases ordered by vision slip or rotation events.
    pub vision_tightenings: u32,
    /// Grip increases ordered by the tactile regulator.
    pub tactile_tightenings: u32,
    /// Increases refused or clamped because of the crush guard.
    pub guard_clamps: u32,
    /// Premature collisions reacted to (002 §IV-B), all picks.
    pub corrections: u32,
    /// Motion commands sent again because the arm did not start moving (`arm_ack_ms`).
    pub arm_resends: u32,
    /// Motion commands given up after `arm_resends` sends with no answer from the arm.
    pub arm_unanswered: u32,
    /// Picks put back because the grip they needed was above what they take (`Unholdable`).
    pub unholdable: u32,
    /// Picks held in SafeHold because the actuator reported torque off or a fault while the
    /// hand held ([`actuator_fault`]).
    pub actuator_faults: u32,
}

/// A motion command sent to an arm at rest, not yet answered by the arm moving.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ArmWait {
    command: ArmCommand,
    sent_ns: u64,
    resends: u32,
    /// The arm's mode and segment when the command was sent.
    from: (u32, u32),
}

/// The corrective offset of a strategy, as `ArmCommand::target` carries it: x, y, z
/// (millimetres, the image's u axis is x), rotation vector rx, ry, rz (radians, small-angle:
/// offsets add up component-wise).
///
/// Fingers: 0 is the left finger (−x side), 1 the right (+x). `Translation` moves the hand
/// toward the colliding finger (−x for 0, +x for 1), so the palm lines up with the part of
/// the object that finger touched. `Rotation` turns about y (the axis across the image): a
/// positive ry lifts the left fingertip away from the object, so finger 0 gets +ry, finger 1
/// −ry. `Combined` does both with its own magnitudes. `RandomRotation` draws a uniformly
/// random axis from `rng` (xorshift64).
pub fn correction_offset(
    p: &GraspParams,
    strategy: CorrectionStrategy,
    finger: u32,
    rng: &mut u64,
) -> [f32; 6] {
    let side = if finger == 0 { -1.0f32 } else { 1.0 };
    let rad = |deg: f32| deg.to_radians();
    match strategy {
        CorrectionStrategy::Off => [0.0; 6],
        CorrectionStrategy::Translation => [side * p.translation_mm, 0.0, 0.0, 0.0, 0.0, 0.0],
        CorrectionStrategy::Rotation => [0.0, 0.0, 0.0, 0.0, -side * rad(p.rotation_deg), 0.0],
        CorrectionStrategy::Combined => [
            side * p.combined_translation_mm,
            0.0,
            0.0,
            0.0,
            -side * rad(p.combined_rotation_deg),
            0.0,
        ],
        CorrectionStrategy::RandomRotation => {
            let mut uniform = || {
                *rng ^= *rng << 13;
                *rng ^= *rng >> 7;
                *rng ^= *rng << 17;
                ((*rng >> 11) as f64 / (1u64 << 53) as f64) as f32
            };
            // Uniform on the sphere: z uniform in [−1, 1], azimuth uniform.
            let z = 2.0 * uniform() - 1.0;
            let phi = std::f32::consts::TAU * uniform();
            let r = (1.0 - z * z).max(0.0).sqrt();
            let a = rad(p.rotation_deg);
            [0.0, 0.0, 0.0, a * r * phi.cos(), a * r * phi.sin(), a * z]
        }
    }
}

/// Steps of the corrective reaction (phase `Correct`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CorrectStep {
    /// First retreat: straight back, no offset.
    Straight,
    /// Second retreat: straight back while half the new offset is applied.
    Half,
}

/// The phase machine.
#[derive(Debug, Clone)]
pub struct GraspMachine {
    p: GraspParams,
    phase: Phase,
    phase_since_ns: u64,
    started_ns: Option<u64>,
    attempt: u32,
    /// Grip force commanded while holding (per finger).
    grip_n: f32,
    /// F_des of this pick.
    desired_n: f32,
    last_actuator: Option<ActuatorState>,
    /// Actuator states in a row, before the first pick, that showed a held grip.
    held_states: u32,
    last_arm: Option<ArmState>,
    /// Whether this pick's Transport has seen the arm moving (so `Done` means arrival).
    transport_moving: bool,
    /// The standing grip command and when it was last sent.
    last_grip: Option<GripCommand>,
    last_grip_ns: u64,
    counts: GraspCounts,
    /// Corrections in this pick, the accumulated offset, and the step of the reaction.
    corrections: u32,
    offset: [f32; 6],
    correct_step: CorrectStep,
    /// After a correction the approach restarts: its `Done` counts only after `Moving`.
    approach_moving: bool,
    rng: u64,
    /// The offset of the present correction, not yet added to `offset`.
    pending: [f32; 6],
    /// The last motion command sent to an arm at rest, until the arm reports moving.
    arm_wait: Option<ArmWait>,
    /// The grip-force policy of the present grasp.
    policy: ForcePolicy,
    /// Tool position where the approach ended (the grasp pose), to put an object back.
    grasp_pose: Option<[f32; 3]>,
    /// The object is being put back (`Unholdable`): no more corrections.
    putting_back: bool,
    /// The lift-off of this transport is under way.
    lifting_off: bool,
    /// Lifted off, waiting for the grip to hold before the path: since when.
    awaiting_hold: Option<u64>,
    /// The phase a supervisor's HOLD interrupted, to go back to on the operator's resume;
    /// `None` when the machine adopted a held grip it knows nothing of (after a restart).
    held_from: Option<Phase>,
    /// The operator's `place` or `stop`: no new pick (and, with `true`, the job ends).
    finishing: Option<bool>,
}

fn grip(
    mode: GripMode,
    cause: CommandCause,
    origin_ns: u64,
    force_n: f32,
    speed: f32,
    position: f32,
) -> GripCommand {
    let mut c = GripCommand::zeroed();
    c.stamp = Stamp::captured_at(origin_ns);
    c.mode = mode.code();
    c.cause = cause.code();
    c.force_n = force_n;
    c.speed_rad_s = speed;
    c.position_rad = position;
    c
}

fn arm(kind: ArmCommandKind, origin_ns: u64, segment: u32) -> ArmCommand {
    let mut c = ArmCommand::zeroed();
    c.stamp = Stamp::captured_at(origin_ns);
    c.kind = kind.code();
    c.segment = segment;
    c
}

impl GraspMachine {
    /// A machine in `Idle`, from validated params.
    pub fn new(params: &GraspParams) -> Self {
        GraspMachine {
            p: params.clone(),
            phase: Phase::Idle,
            phase_since_ns: 0,
            started_ns: None,
            attempt: 0,
            grip_n: 0.0,
            desired_n: 0.0,
            last_actuator: None,
            held_states: 0,
            held_from: None,
            finishing: None,
            last_arm: None,
            transport_moving: false,
            last_grip: None,
            last_grip_ns: 0,
            counts: GraspCounts::default(),
            corrections: 0,
            offset: [0.0; 6],
            correct_step: CorrectStep::Straight,
            approach_moving: true,
            rng: params.correction_seed | 1,
            pending: [0.0; 6],
            arm_wait: None,
            policy: ForcePolicy::new(
                &params.force,
                params.crush_guard_n,
                params.hold_floor_n,
                params.tighten_step_n,
            ),
            grasp_pose: None,
            putting_back: false,
            lifting_off: false,
            awaiting_hold: None,
        }
    }

    /// The present phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Grip force commanded now (per finger).
    pub fn grip_n(&self) -> f32 {
        self.grip_n
    }

    /// Corrections in the present pick and the accumulated offset of its grasp pose.
    pub fn correction(&self) -> (u32, [f32; 6]) {
        (self.corrections, self.offset)
    }

    /// The force window of the present grasp.
    pub fn window(&self) -> force::Window {
        self.policy.window()
    }

    /// Counters so far.
    pub fn counts(&self) -> GraspCounts {
        self.counts
    }

    /// `true` when every configured pick has ended, or the operator's `stop` placed the last.
    pub fn finished(&self) -> bool {
        self.phase == Phase::Idle
            && (self.finishing == Some(true)
                || (self.p.picks > 0
                    && self.counts.picks_released + self.counts.picks_failed >= self.p.picks))
    }

    fn enter(&mut self, to: Phase, origin_ns: u64, now_ns: u64, reason: u32, out: &mut Outputs) {
        let mut e = PhaseEvent::zeroed();
        e.stamp = Stamp::captured_at(origin_ns);
        e.from = self.phase.code();
        e.to = to.code();
        e.reason = reason;
        e.attempt = self.attempt;
        e.grip_n = self.grip_n;
        out.phase = Some(e);
        self.phase = to;
        self.phase_since_ns = now_ns;
    }

    /// The message of a policy decision, stamped with the evidence's origin.
    fn decision(&self, d: &Decision, origin_ns: u64) -> GripDecision {
        let mut m = GripDecision::zeroed();
        m.stamp = Stamp::captured_at(origin_ns);
        m.attempt = self.attempt;
        m.kind = d.kind.code();
        m.channel = d.channel.code();
        m.evidence = d.evidence;
        m.threshold = d.threshold;
        m.from_n = d.from_n;
        m.to_n = d.to_n;
        m.floor_n = d.window.floor_n;
        m.ceiling_n = d.window.ceiling_n;
        m.stiffness_n_rad = d.window.stiffness_n_rad;
        m
    }

    fn in_phase_ms(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.phase_since_ns) / 1_000_000
    }

    fn clamp_grip(&mut self, want_n: f32) -> f32 {
        if want_n > self.p.crush_guard_n {
            self.counts.guard_clamps += 1;
        }
        want_n.clamp(self.p.hold_floor_n, self.p.crush_guard_n)
    }

    /// One step: takes `input` at `now_ns`, returns what to publish.
    ///
    /// On `Tick`, when no grip command went out for `refresh_ms`, the standing command is sent
    /// again with a fresh stamp and cause `Phase` (it answers no new input), so that neither the
    /// latency statistics nor vision's re-referencing mistake it for a new correction.
    ///
    /// A motion command (`Run`, `Retreat`, `MoveTo`) sent while the arm was at rest is
    /// answered by an arm state showing it moving. Without that answer within `arm_ack_ms`, the
    /// command is sent again (fresh stamp), up to `arm_resends` times; then the pick gives up
    /// (SafeHold with an object in the hand, otherwise Failed).
    pub fn step(&mut self, input: Input, now_ns: u64) -> Outputs {
        let mut out = self.transition(input, now_ns);
        self.watch_arm(input, now_ns, &mut out);
        if let Some(g) = out.grip {
            self.last_grip = Some(g);
            self.last_grip_ns = now_ns;
        } else if input == Input::Tick
            && self.p.refresh_ms > 0
            && let Some(last) = self.last_grip
            && now_ns.saturating_sub(self.last_grip_ns) >= self.p.refresh_ms * 1_000_000
        {
            let mut again = last;
            again.stamp = Stamp::captured_at(now_ns);
            again.cause = CommandCause::Phase.code();
            out.grip = Some(again);
            self.last_grip_ns = now_ns;
        }
        out
    }

    fn watch_arm(&mut self, input: Input, now_ns: u64, out: &mut Outputs) {
        // Answered: the arm moves, or reports another mode or segment than when it was sent.
        if let Input::Arm(a) = input
            && let Some(w) = &self.arm_wait
            && (a.mode == ArmMode::Moving.code() || (a.mode, a.segment) != w.from)
        {
            self.arm_wait = None;
        }
        if let Some(c) = out.arm {
            let motion = [
                ArmCommandKind::Run,
                ArmCommandKind::Retreat,
                ArmCommandKind::MoveTo,
            ]
            .iter()
            .any(|k| k.code() == c.kind);
            let at_rest = self
                .last_arm
                .is_none_or(|a| a.mode != ArmMode::Moving.code());
            self.arm_wait = (motion && at_rest && self.p.arm_ack_ms > 0).then(|| ArmWait {
                command: c,
                sent_ns: now_ns,
                resends: 0,
                from: self
                    .last_arm
                    .map_or((ArmMode::Idle.code(), 0), |a| (a.mode, a.segment)),
            });
            return;
        }
        let Some(wait) = &mut self.arm_wait else {
            return;
        };
        if input != Input::Tick
            || now_ns.saturating_sub(wait.sent_ns) < self.p.arm_ack_ms * 1_000_000
        {
            return;
        }
        if wait.resends < self.p.arm_resends {
            wait.resends += 1;
            wait.sent_ns = now_ns;
            let mut again = wait.command;
            again.stamp = Stamp::captured_at(now_ns);
            out.arm = Some(again);
            self.counts.arm_resends += 1;
            return;
        }
        self.arm_wait = None;
        self.counts.arm_unanswered += 1;
        if self.phase == Phase::Transport {
            self.safe_hold(now_ns, now_ns, out);
        } else {
            self.fail(now_ns, now_ns, out);
        }
    }

    fn transition(&mut self, input: Input, now_ns: u64) -> Outputs {
        let mut out = Outputs::default();
        let origin = match &input {
            Input::Vision(e) => e.stamp.origin_ns,
            Input::Slip(s) => s.stamp.origin_ns,
            Input::Actuator(a) => a.stamp.origin_ns.max(a.applied_ns),
            Input::Arm(a) => a.stamp.origin_ns,
            Input::Tick | Input::SafeHold | Input::Resume | Input::Finish { .. } => now_ns,
        };
        match input {
            Input::Actuator(a) => self.last_actuator = Some(a),
            Input::Arm(a) => self.last_arm = Some(a),
            _ => {}
        }
        if input == Input::SafeHold {
            if self.phase != Phase::SafeHold {
                self.held_from = Some(self.phase);
                self.safe_hold(origin, now_ns, &mut out);
            }
            return out;
        }
        if let Input::Finish { end } = input {
            self.finishing = Some(end || self.finishing == Some(true));
            return out;
        }
        if input == Input::Resume {
            if self.finishing == Some(false) {
                self.finishing = None;
            }
            if self.phase == Phase::SafeHold
                && let Some(back) = self.held_from.take()
            {
                self.leave_safe_hold(back, origin, now_ns, &mut out);
            }
            return out;
        }
        // A machine that starts while the hand already holds an object (the grasp process was
        // restarted in the middle of a pick) knows neither the pick's phase nor its F_des: it
        // adopts the grip the actuator applies and stays in SafeHold, the arm frozen. It never
        // opens the hand and never starts a new approach with the object in it.
        // A supervisor's HOLD that came before the first actuator state put it in SafeHold at
        // the hold floor: the grip found is adopted there too, once.
        // Held means a force of at least the hold floor on ADOPT_STATES states in a row: the
        // open hand's force estimate is noise around zero, and one noisy reading above the
        // contact force must not put a fresh machine in SafeHold.
        if self.counts.picks_started == 0
            && self.desired_n == 0.0
            && matches!(self.phase, Phase::Idle | Phase::SafeHold)
            && let Input::Actuator(a) = input
        {
            if a.force_n >= self.p.contact_force_n.max(self.p.hold_floor_n) {
                self.held_states += 1;
            } else {
                self.held_states = 0;
            }
        }
        if self.held_states >= ADOPT_STATES
            && self.counts.picks_started == 0
            && self.desired_n == 0.0
            && matches!(self.phase, Phase::Idle | Phase::SafeHold)
            && let Input::Actuator(a) = input
        {
            self.grip_n = self.clamp_grip(a.force_n);
            self.desired_n = self.grip_n;
            if self.phase == Phase::Idle {
                self.safe_hold(origin, now_ns, &mut out);
            } else {
                out.grip = Some(grip(
                    GripMode::Hold,
                    CommandCause::Safety,
                    origin,
                    self.grip_n,
                    0.0,
                    0.0,
                ));
            }
            return out;
        }
        // The actuator reports torque off or a fault while the hand holds: the pick does not
        // go on as if it held (no probe, no lift, no next waypoint). SafeHold, as on the
        // supervisor's HOLD: the arm freezes and the grip is commanded as held (the actuator
        // keeps what it can: the last grip, or torque off when holding is unsafe); the
        // operator's resume goes back to the interrupted phase.
        if let Input::Actuator(a) = input
            && matches!(self.phase, Phase::Grasp | Phase::Probe | Phase::Transport)
            && actuator_fault(&a)
        {
            self.counts.actuator_faults += 1;
            self.held_from = Some(self.phase);
            self.safe_hold(origin, now_ns, &mut out);
            return out;
        }
        match self.phase {
            Phase::Idle => self.idle(origin, now_ns, &mut out),
            Phase::Approach => self.approach(input, origin, now_ns, &mut out),
            Phase::Close => self.close(input, origin, now_ns, &mut out),
            Phase::Grasp => self.grasp(input, origin, now_ns, &mut out),
            Phase::Probe => self.probe(origin, now_ns, &mut out),
            Phase::Transport => self.transport(input, origin, now_ns, &mut out),
            Phase::Place | Phase::Release => self.release(origin, now_ns, &mut out),
            // A failed pick ends like a released one: on to Idle and the next object.
            Phase::Failed => self.enter(Phase::Idle, origin, now_ns, 0, &mut out),
            Phase::Correct => self.correct(input, origin, now_ns, &mut out),
            // SafeHold keeps the arm still: an arm that moves again (the supervisor's Resume
            // lifts the arm's own safety freeze, and the arm would go on along its segment
            // with the held object) is frozen again.
            Phase::SafeHold => {
                if let Input::Arm(a) = input
                    && a.mode == ArmMode::Moving.code()
                {
                    out.arm = Some(arm(ArmCommandKind::Freeze, origin, a.segment));
                }
            }
        }
        out
    }

    /// Back from SafeHold to the phase it interrupted, on the operator's resume: the grip of
    /// that phase again (an object in the hand keeps the force it had), and the arm, which
    /// the supervisor's Resume let go on along its leg, is no longer frozen by SafeHold.
    fn leave_safe_hold(&mut self, back: Phase, origin: u64, now_ns: u64, out: &mut Outputs) {
        let holding = matches!(
            back,
            Phase::Grasp | Phase::Probe | Phase::Transport | Phase::Correct | Phase::Place
        );
        if holding {
            out.grip = Some(grip(
                GripMode::Force,
                CommandCause::Operator,
                origin,
                self.grip_n,
                0.0,
                0.0,
            ));
        }
        // SafeHold froze the arm itself when the supervisor's own Resume had let it go on;
        // that freeze is the grasp's to lift.
        if self
            .last_arm
            .is_some_and(|a| a.mode == ArmMode::Frozen.code())
        {
            let segment = self.last_arm.map_or(0, |a| a.segment);
            out.arm = Some(arm(ArmCommandKind::Resume, origin, segment));
        }
        self.enter(back, origin, now_ns, 0, out);
    }

    /// SafeHold: freeze the arm, hold the grip (at least the hold floor, at most the crush
    /// guard). The machine stays there until the operator resumes.
    fn safe_hold(&mut self, origin: u64, now_ns: u64, out: &mut Outputs) {
        out.arm = Some(arm(ArmCommandKind::Freeze, origin, 0));
        let held = self
            .grip_n
            .max(self.p.hold_floor_n)
            .min(self.p.crush_guard_n);
        out.grip = Some(grip(
            GripMode::Hold,
            CommandCause::Safety,
            origin,
            held,
            0.0,
            0.0,
        ));
        self.enter(Phase::SafeHold, origin, now_ns, 0, out);
    }

    fn idle(&mut self, origin: u64, now_ns: u64, out: &mut Outputs) {
        let started = *self.started_ns.get_or_insert(now_ns);
        let done = self.counts.picks_released + self.counts.picks_failed;
        if (self.p.picks > 0 && done >= self.p.picks) || self.finishing.is_some() {
            return;
        }
        let wait_ms = if done == 0 {
            self.p.start_delay_ms
        } else {
            self.p.settle_ms
        };
        let since = if done == 0 {
            started
        } else {
            self.phase_since_ns
        };
        // Start only from an arm at rest before its approach (segment 0, idle).
        let arm_ready = self
            .last_arm
            .is_some_and(|a| a.mode == ArmMode::Idle.code() && a.segment == 0);
        if now_ns.saturating_sub(since) / 1_000_000 < wait_ms || !arm_ready {
            return;
        }
        self.attempt += 1;
        self.counts.picks_started += 1;
        self.grip_n = 0.0;
        self.desired_n = 0.0;
        self.transport_moving = false;
        self.corrections = 0;
        self.offset = [0.0; 6];
        self.approach_moving = true;
        self.policy.reset();
        self.grasp_pose = None;
        self.putting_back = false;
        out.arm = Some(arm(ArmCommandKind::Run, origin, 0));
        out.grip = Some(grip(
            GripMode::Open,
            CommandCause::Phase,
            origin,
            0.0,
            0.0,
            self.p.open_position_rad,
        ));
        self.enter(Phase::Approach, origin, now_ns, 0, out);
    }

    fn approach(&mut self, input: Input, origin: u64, now_ns: u64, out: &mut Outputs) {
        if let Input::Arm(a) = input
            && a.mode == ArmMode::Moving.code()
        {
            self.approach_moving = true;
        }
        // A premature collision (002 §III): retreat 2 cm straight back (§IV-B).
        if let Input::Vision(e) = input
            && e.kind == VisionEventKind::Collision.code()
            && self.p.sensing.vision()
            && self.p.correction != CorrectionStrategy::Off
        {
            if self.corrections >= self.p.max_corrections {
                self.fail(origin, now_ns, out);
                return;
            }
            self.corrections += 1;
            self.counts.corrections += 1;
            let delta = correction_offset(&self.p, self.p.correction, e.index, &mut self.rng);
            let mut c = arm(ArmCommandKind::Retreat, origin, 0);
            c.target[0] = self.p.retreat_mm;
            c.speed_mm_s = self.p.retreat_speed_mm_s;
            out.arm = Some(c);
            self.pending = delta;
            self.correct_step = CorrectStep::Straight;
            self.approach_moving = false;
            self.enter(Phase::Correct, origin, now_ns, e.index, out);
            return;
        }
        // The approach segment (0) has ended when the arm reports Done on it.
        if let Input::Arm(a) = input
            && a.segment == 0
            && a.mode == ArmMode::Done.code()
            && self.approach_moving
        {
            self.grasp_pose = Some([a.pose[0], a.pose[1], a.pose[2]]);
            out.grip = Some(grip(
                GripMode::Close,
                CommandCause::Phase,
                origin,
                self.p.approach_force_limit_n,
                self.p.close_speed_rad_s,
                0.0,
            ));
            self.enter(Phase::Close, origin, now_ns, 0, out);
        }
    }

    /// 002 §IV-B: after the straight retreat, a second retreat of `retreat_mm` while half the
    /// new offset is applied (`Retreat` with target[1..3] the lateral shift, target[3..6] the
    /// rotation); after it, the approach again toward the grasp pose with the full offset kept
    /// (`Run` of segment 0 with `target` the accumulated offset).
    fn correct(&mut self, input: Input, origin: u64, now_ns: u64, out: &mut Outputs) {
        let Input::Arm(a) = input else {
            return;
        };
        if a.mode == ArmMode::Moving.code() {
            self.approach_moving = true;
            return;
        }
        // Only a Done after this retreat's own motion ends it.
        if a.mode != ArmMode::Done.code() || !self.approach_moving {
            return;
        }
        match self.correct_step {
            CorrectStep::Straight => {
                let mut c = arm(ArmCommandKind::Retreat, origin, 0);
                c.target[0] = self.p.retreat_mm;
                c.target[1] = self.pending[0] / 2.0;
                c.target[2] = self.pending[1] / 2.0;
                for k in 3..6 {
                    c.target[k] = self.pending[k] / 2.0;
                }
                c.speed_mm_s = self.p.retreat_speed_mm_s;
                out.arm = Some(c);
                self.approach_moving = false;
                self.correct_step = CorrectStep::Half;
            }
            CorrectStep::Half => {
                for k in 0..6 {
                    self.offset[k] += self.pending[k];
                }
                self.pending = [0.0; 6];
                let mut c = arm(ArmCommandKind::Run, origin, 0);
                c.target = self.offset;
                out.arm = Some(c);
                self.approach_moving = false;
                self.enter(Phase::Approach, origin, now_ns, 0, out);
            }
        }
    }

    fn close(&mut self, input: Input, origin: u64, now_ns: u64, out: &mut Outputs) {
        let contact = match input {
            Input::Vision(e) if self.p.sensing.vision() => {
                e.kind == VisionEventKind::Contact.code()
            }
            // With tactile pads, their force tells contact too (the first channel to see it wins).
            Input::Actuator(a) if self.p.sensing.tactile() => a.force_n >= self.p.contact_force_n,
            _ => false,
        };
        if contact {
            // After contact the hand keeps closing, now with the grasp force limit (vision) or
            // toward F_des (tactile only).
            let limit = if self.p.sensing.vision() {
                self.p.grasp_force_limit_n
            } else {
                self.p.initial_force_n
            };
            let limit = limit.min(self.p.crush_guard_n);
            out.grip = Some(grip(
                GripMode::Close,
                CommandCause::Phase,
                origin,
                limit,
                self.p.close_speed_rad_s,
                0.0,
            ));
            self.enter(Phase::Grasp, origin, now_ns, 0, out);
        } else if self.in_phase_ms(now_ns) > self.p.contact_timeout_ms {
            self.fail(origin, now_ns, out);
        }
    }

    fn grasp(&mut self, input: Input, origin: u64, now_ns: u64, out: &mut Outputs) {
        // The closing measures the contact: force over servo travel (the window's ceiling).
        if let Input::Actuator(a) = input {
            self.policy.closing(a.position_rad, a.force_n);
        }
        let stop_reason = match input {
            Input::Vision(e)
                if self.p.sensing.vision() && e.kind == VisionEventKind::StopClosing.code() =>
            {
                Some(e.index)
            }
            Input::Actuator(a)
                if !self.p.sensing.vision() && a.force_n >= self.p.initial_force_n * 0.95 =>
            {
                Some(0)
            }
            Input::Tick | Input::Actuator(_)
                if self.in_phase_ms(now_ns) > self.p.grasp_timeout_ms =>
            {
                Some(0)
            }
            _ => None,
        };
        let Some(reason) = stop_reason else { return };
        // The grip at the moment closing stops becomes F_des (001 eq. 9) and the held grip.
        let measured = self
            .last_actuator
            .map_or(self.p.initial_force_n, |a| a.force_n);
        let desired = if self.p.sensing.vision() {
            measured
        } else {
            self.p.initial_force_n
        };
        self.desired_n = self.clamp_grip(desired);
        let position = self.last_actuator.map_or(0.0, |a| a.position_rad);
        let d = self.policy.stopped(position, self.desired_n);
        out.decision = Some(self.decision(&d, origin));
        self.grip_n = self.desired_n;
        out.grip = Some(grip(
            GripMode::Force,
            CommandCause::Phase,
            origin,
            self.grip_n,
            0.0,
            0.0,
        ));
        if self.p.sensing.tactile() {
            self.enter(Phase::Probe, origin, now_ns, reason, out);
        } else {
            self.start_transport(origin, now_ns, reason, out);
        }
    }

    fn probe(&mut self, origin: u64, now_ns: u64, out: &mut Outputs) {
        if self.in_phase_ms(now_ns) >= self.p.probe_ms {
            self.start_transport(origin, now_ns, 0, out);
        }
    }

    fn start_transport(&mut self, origin: u64, now_ns: u64, reason: u32, out: &mut Outputs) {
        self.transport_moving = false;
        self.lifting_off = false;
        self.awaiting_hold = None;
        match self.grasp_pose {
            Some(p) if self.p.lift_off_mm > 0.0 => {
                // The lift-off: raise the object slowly off the table first. A grip that is not
                // enough lets the pads slide up along an object the table still carries, slowly
                // and with the slip read and answered, instead of letting the object fall out
                // at the path's speed.
                let mut c = arm(ArmCommandKind::MoveTo, origin, 0);
                c.target[..3].copy_from_slice(&[p[0], p[1], p[2] + self.p.lift_off_mm]);
                c.speed_mm_s = self.p.lift_off_speed_mm_s;
                out.arm = Some(c);
                self.lifting_off = true;
            }
            _ => out.arm = Some(arm(ArmCommandKind::Run, origin, 1)),
        }
        self.enter(Phase::Transport, origin, now_ns, reason, out);
    }

    fn transport(&mut self, input: Input, origin: u64, now_ns: u64, out: &mut Outputs) {
        if let Input::Actuator(a) = input {
            self.policy.applied(a.force_n, now_ns);
        }
        // While the arm lowers the object the pads carry at most its weight, and what reads
        // as slip is the table taking the object (the place pose is just above it).
        let lowering = self.policy.law() == ForceLaw::Evidence
            && self
                .last_arm
                .is_some_and(|a| a.segment >= 1 && a.velocity_mm_s[2] < -LOWERING_MM_S);
        if input == Input::Tick && self.awaiting_hold.is_some() && !self.putting_back {
            self.continue_path(origin, now_ns, out);
        }
        let step = match input {
            _ if self.putting_back || lowering => Step::None,
            Input::Vision(e)
                if self.p.sensing.vision()
                    && (e.kind == VisionEventKind::Slip.code()
                        || e.kind == VisionEventKind::Rotation.code()) =>
            {
                self.policy.vision(&e, now_ns)
            }
            Input::Slip(s) if self.p.sensing.tactile() => {
                // The paper's law keeps the grasp's setpoint deadband (001 eq. 9 as before).
                if self.policy.law() == ForceLaw::Paper
                    && s.setpoint_n <= self.grip_n + self.p.setpoint_deadband_n
                {
                    Step::None
                } else {
                    self.policy.tactile(&s, now_ns)
                }
            }
            _ => Step::None,
        };
        match step {
            Step::None => {}
            Step::Grip(d) | Step::Fused(d) => {
                out.decision = Some(self.decision(&d, origin));
                if d.to_n > self.grip_n {
                    self.grip_n = d.to_n;
                    let cause = if d.channel == DecisionChannel::Vision {
                        self.counts.vision_tightenings += 1;
                        CommandCause::VisionSlip
                    } else {
                        self.counts.tactile_tightenings += 1;
                        CommandCause::TactileSlip
                    };
                    if d.kind == DecisionKind::Clamped {
                        self.counts.guard_clamps += 1;
                    }
                    out.grip = Some(grip(GripMode::Force, cause, origin, d.to_n, 0.0, 0.0));
                }
            }
            Step::Unholdable(d) => {
                out.decision = Some(self.decision(&d, origin));
                self.counts.unholdable += 1;
                self.putting_back = true;
                // Back to where it was picked, at the grip it takes; the place that follows
                // sets it down and opens the hand.
                let mut c = arm(ArmCommandKind::MoveTo, origin, 0);
                if let Some(p) = self.grasp_pose {
                    c.target[..3].copy_from_slice(&p);
                    out.arm = Some(c);
                }
                self.transport_moving = false;
            }
        }
        if let Input::Arm(a) = input {
            // The lift-off and a putting back move within the segment the arm is on.
            let own_motion = self.lifting_off || self.putting_back;
            if a.mode == ArmMode::Moving.code() && (a.segment >= 1 || own_motion) {
                self.transport_moving = true;
            }
            let arrived = self.transport_moving && a.mode == ArmMode::Done.code();
            if arrived && self.lifting_off && !self.putting_back {
                // Lifted off: on along the path once the grip holds.
                self.lifting_off = false;
                self.transport_moving = false;
                self.awaiting_hold = Some(now_ns);
                self.continue_path(origin, now_ns, out);
            } else if arrived && (a.segment >= 1 || self.putting_back) {
                // At the place pose the object rests on the table: relax the grip first;
                // the actuator refuses to open a hand that still holds (DESIGN §5).
                self.grip_n = 0.0;
                out.grip = Some(grip(
                    GripMode::Force,
                    CommandCause::Phase,
                    origin,
                    0.0,
                    0.0,
                    0.0,
                ));
                self.enter(Phase::Place, origin, now_ns, 0, out);
            }
        }
    }

    /// After the lift-off the path starts once no slip was read for `hold_quiet_ms` (and no
    /// raise is being applied), or after `hold_wait_ms` at the latest: an object still slipping
    /// at the lift-off speed would fall at the path's.
    fn continue_path(&mut self, origin: u64, now_ns: u64, out: &mut Outputs) {
        let Some(since) = self.awaiting_hold else {
            return;
        };
        let waited = now_ns.saturating_sub(since) >= self.p.hold_wait_ms * 1_000_000;
        if waited
            || !self
                .policy
                .slipping(now_ns, self.p.hold_quiet_ms * 1_000_000)
        {
            self.awaiting_hold = None;
            out.arm = Some(arm(ArmCommandKind::Run, origin, 1));
            if let Some(d) = self.policy.path_margin(self.p.path_margin) {
                out.decision = Some(self.decision(&d, origin));
                self.grip_n = d.to_n;
                out.grip = Some(grip(
                    GripMode::Force,
                    CommandCause::Phase,
                    origin,
                    d.to_n,
                    0.0,
                    0.0,
                ));
            }
        }
    }

    fn release(&mut self, origin: u64, now_ns: u64, out: &mut Outputs) {
        if self.phase == Phase::Place && self.in_phase_ms(now_ns) >= self.p.release_ms / 2 {
            out.grip = Some(grip(
                GripMode::Open,
                CommandCause::Phase,
                origin,
                0.0,
                0.0,
                self.p.open_position_rad,
            ));
            self.enter(Phase::Release, origin, now_ns, 0, out);
        } else if self.phase == Phase::Release && self.in_phase_ms(now_ns) >= self.p.release_ms / 2
        {
            self.counts.picks_released += 1;
            self.grip_n = 0.0;
            self.enter(Phase::Idle, origin, now_ns, 0, out);
        }
    }

    fn fail(&mut self, origin: u64, now_ns: u64, out: &mut Outputs) {
        self.counts.picks_failed += 1;
        self.grip_n = 0.0;
        out.grip = Some(grip(
            GripMode::Open,
            CommandCause::Phase,
            origin,
            0.0,
            0.0,
            self.p.open_position_rad,
        ));
        self.enter(Phase::Failed, origin, now_ns, 0, out);
    }
}

#[cfg(test)]
mod correct_tests;
#[cfg(test)]
mod tests;
