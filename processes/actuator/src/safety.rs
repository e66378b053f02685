//! The safety layer (DESIGN §5), the same for every backend: pure logic on a clock given by the
//! caller, so it runs in the realtime process and on a virtual clock in tests.
//!
//! - Every command is checked: mode and cause codes, finite values, force in
//!   `0 ..= crush_guard_n`, opening position inside the finger range, closing speed in
//!   `0 < v ≤ max_speed_rad_s`. A rejected command is counted by reason and never applied.
//! - The applied force moves toward the commanded one at most `max_force_rate_n_s`.
//! - Its own watchdog: when no valid command arrived for `watchdog_ms`, it goes to **HOLD**:
//!   the last valid grip, clamped between `hold_floor_n` and `crush_guard_n`.
//! - It never opens a hand that holds an object: `Open` is refused while the servo state says
//!   the hand is holding (grip force at least `holding_force_n` with the fingers stopped between
//!   the open stop and the closed position, where only an object can stop them).
//!   To release an object, relax first (`Force` below `holding_force_n`), then open.
//! - **A silent servo bus keeps the object**: when no valid servo state was read for
//!   `position_unknown_ms`, the layer goes to HOLD at the last commanded grip and raises the
//!   [`Fault::ServoSilent`] fault ([`FAULT_SERVO_SILENT`] in the state's `hw_error`, the
//!   process `Faulted`). Torque stays on: the servos keep their last goals and hold by
//!   themselves; commands are checked but change no grip until the bus answers again.
//! - **Servo hardware errors** (the servo's Hardware Error Status, bits 0–7 of `hw_error`) are
//!   faults, each counted at its onset ([`Fault`]), with the reaction [`HW_HOLDABLE`] and
//!   [`HW_UNSAFE`] give them: input voltage and overload keep HOLD at the last grip; overheating,
//!   encoder, electrical shock (and a bit the X-series does not define) turn torque off.
//! - **RELEASE-POWER** (torque off) only when an operator asks (`ReleasePower` with cause
//!   `Operator`) or when the servo reports a hardware error that makes holding unsafe.
//! - The supervisor's orders ([`SafetyLayer::order`]): `Hold` keeps the last valid grip
//!   (clamped as above) whatever the commands say until `Resume`; commands are still checked
//!   and feed the watchdog but change no grip. `ReleasePower` is obeyed only as the rule above
//!   allows: when an operator asked (reason `Operator`); any other is refused and counted.
//! - [`SafetyLayer::attach`] adopts the state a restarted actuator finds: a hand with torque on
//!   that holds an object keeps its grip; torque is never turned off to attach.

use serde::Deserialize;

use crate::dynamixel::control_table as ct;
use shm_types::{
    CommandCause, GripCommand, GripMode, SafetyOrderKind, SafetyReason, SafetyState, Stamp,
};

/// Settings of the safety layer, from the actuator's `[process.params.safety]` table.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Largest grip force ever applied, newtons (the object library's crush guard).
    pub crush_guard_n: f32,
    /// Smallest grip kept in HOLD while an object is held, newtons.
    pub hold_floor_n: f32,
    /// Largest change of the applied force, newtons per second.
    pub max_force_rate_n_s: f32,
    /// HOLD when no valid command arrived for this long, milliseconds.
    pub watchdog_ms: u64,
    /// Grip force from which a hand whose fingers stopped short of closing holds an object.
    pub holding_force_n: f32,
    /// Finger closure at which the fingers meet with nothing between them, radians.
    pub closed_position_rad: f32,
    /// Fully open finger position, radians.
    pub open_position_rad: f32,
    /// Within this distance of the open stop or of the closed position, the fingers are taken
    /// to rest on the stop (or on each other), not on an object, radians.
    pub stop_margin_rad: f32,
    /// Fastest closing speed accepted, radians per second.
    pub max_speed_rad_s: f32,
    /// A fault (HOLD at the last grip, torque kept on) when no servo state was read for this
    /// long, milliseconds.
    pub position_unknown_ms: u64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        SafetyConfig {
            crush_guard_n: 10.0,
            hold_floor_n: 0.5,
            max_force_rate_n_s: 50.0,
            watchdog_ms: 100,
            holding_force_n: 0.3,
            closed_position_rad: 2.0,
            open_position_rad: 0.0,
            stop_margin_rad: 0.05,
            max_speed_rad_s: 3.0,
            position_unknown_ms: 500,
        }
    }
}

/// A setting of [`SafetyConfig`] that makes no sense.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("safety.{key} = {value}: {accepted}")]
pub struct SafetyConfigError {
    /// The key.
    pub key: &'static str,
    /// Its value.
    pub value: String,
    /// What is accepted.
    pub accepted: &'static str,
}

impl SafetyConfig {
    /// Checks the settings against each other.
    pub fn validate(&self) -> Result<(), SafetyConfigError> {
        let err = |key, value: f64, accepted| {
            Err(SafetyConfigError {
                key,
                value: value.to_string(),
                accepted,
            })
        };
        let c = self;
        if !(c.crush_guard_n.is_finite() && c.crush_guard_n > 0.0) {
            return err(
                "crush_guard_n",
                c.crush_guard_n.into(),
                "a force greater than 0 N",
            );
        }
        if !(c.hold_floor_n.is_finite() && (0.0..=c.crush_guard_n).contains(&c.hold_floor_n)) {
            return err(
                "hold_floor_n",
                c.hold_floor_n.into(),
                "a force from 0 N up to crush_guard_n",
            );
        }
        if !(c.max_force_rate_n_s.is_finite() && c.max_force_rate_n_s > 0.0) {
            return err(
                "max_force_rate_n_s",
                c.max_force_rate_n_s.into(),
                "a rate greater than 0 N/s",
            );
        }
        if c.watchdog_ms == 0 {
            return err("watchdog_ms", 0.0, "at least 1 ms");
        }
        if !(c.holding_force_n.is_finite() && c.holding_force_n > 0.0) {
            return err(
                "holding_force_n",
                c.holding_force_n.into(),
                "a force greater than 0 N",
            );
        }
        if !(c.open_position_rad.is_finite()
            && c.closed_position_rad.is_finite()
            && c.open_position_rad < c.closed_position_rad)
        {
            return err(
                "closed_position_rad",
                c.closed_position_rad.into(),
                "a position greater than open_position_rad",
            );
        }
        if !(c.stop_margin_rad.is_finite()
            && c.stop_margin_rad >= 0.0
            && 2.0 * c.stop_margin_rad < c.closed_position_rad - c.open_position_rad)
        {
            return err(
                "stop_margin_rad",
                c.stop_margin_rad.into(),
                "at least 0 and less than half the finger range",
            );
        }
        if !(c.max_speed_rad_s.is_finite() && c.max_speed_rad_s > 0.0) {
            return err(
                "max_speed_rad_s",
                c.max_speed_rad_s.into(),
                "a speed greater than 0 rad/s",
            );
        }
        if c.position_unknown_ms == 0 {
            return err("position_unknown_ms", 0.0, "at least 1 ms");
        }
        Ok(())
    }
}

/// Hardware Error Status bits (X-series e-manual, address 70; the same bits select the errors
/// that Shutdown, address 63, turns torque off for) with which the hand can go on holding:
///
/// - **Input voltage** (bit 0): the supply is outside the configured voltage limits, but the
///   motor still drives; turning torque off would drop the object for a supply that may be
///   only a little off. HOLD at the last grip, fault raised.
/// - **Overload** (bit 5): a persistent load above the servo's maximum output. The grip is
///   not raised further (HOLD at the last grip: commands change no grip until the bit clears);
///   the heat that an overload stands for is watched by the overheating error, which still
///   turns torque off. A lower grip would risk the drop the overload does not cause.
pub const HW_HOLDABLE: u8 = ct::HW_INPUT_VOLTAGE | ct::HW_OVERLOAD;

/// Hardware Error Status bits that make holding unsafe: torque off.
///
/// - **Overheating** (bit 2): the internal temperature is past its limit; squeezing on heats
///   the winding further (a default Shutdown bit: the servo has cut its torque itself).
/// - **Electrical shock** (bit 4): a fault in the drive circuit or too little power to drive
///   the motor; its output can no longer be trusted (a default Shutdown bit).
/// - **Motor encoder** (bit 3): the position loop of current-based position mode runs blind and
///   may drive the fingers anywhere up to the goal current.
/// - Bits 1, 6 and 7, "unused, always 0" on the X-series: a servo that sets one is not the
///   model the layer knows how to keep safe.
pub const HW_UNSAFE: u8 = !HW_HOLDABLE;

/// `hw_error` bit of the state message: no valid servo state for `position_unknown_ms`; the
/// grip is kept (bits 0–7 are the servo's own, 8 and 9 the Dynamixel backend's).
pub const FAULT_SERVO_SILENT: u32 = 1 << 10;

/// A fault the layer reacts to; each onset is counted ([`SafetyLayer::faults`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Fault {
    /// No valid servo state for `position_unknown_ms`: HOLD at the last grip, torque on.
    ServoSilent = 0,
    /// Hardware Error Status input voltage (bit 0): HOLD at the last grip.
    InputVoltage = 1,
    /// Hardware Error Status overload (bit 5): HOLD at the last grip.
    Overload = 2,
    /// Hardware Error Status overheating (bit 2): torque off.
    Overheating = 3,
    /// Hardware Error Status motor encoder (bit 3): torque off.
    MotorEncoder = 4,
    /// Hardware Error Status electrical shock (bit 4): torque off.
    ElectricalShock = 5,
    /// A Hardware Error Status bit the X-series does not define (1, 6, 7): torque off.
    UnknownHardware = 6,
}

/// Number of [`Fault`] kinds.
pub const N_FAULTS: usize = 7;

impl Fault {
    /// Every fault, in index order.
    pub const ALL: [Fault; N_FAULTS] = [
        Fault::ServoSilent,
        Fault::InputVoltage,
        Fault::Overload,
        Fault::Overheating,
        Fault::MotorEncoder,
        Fault::ElectricalShock,
        Fault::UnknownHardware,
    ];

    /// What the layer does about it.
    pub fn reaction(self) -> &'static str {
        match self {
            Fault::ServoSilent | Fault::InputVoltage | Fault::Overload => {
                "HOLD at the last grip, torque kept on"
            }
            Fault::Overheating
            | Fault::MotorEncoder
            | Fault::ElectricalShock
            | Fault::UnknownHardware => "torque off: holding is unsafe",
        }
    }

    /// The servo-reported faults, with their Hardware Error Status bits.
    const HARDWARE: [(Fault, u8); 6] = [
        (Fault::InputVoltage, ct::HW_INPUT_VOLTAGE),
        (Fault::Overload, ct::HW_OVERLOAD),
        (Fault::Overheating, ct::HW_OVERHEATING),
        (Fault::MotorEncoder, ct::HW_MOTOR_ENCODER),
        (Fault::ElectricalShock, ct::HW_ELECTRICAL_SHOCK),
        (
            Fault::UnknownHardware,
            !(ct::HW_INPUT_VOLTAGE
                | ct::HW_OVERLOAD
                | ct::HW_OVERHEATING
                | ct::HW_MOTOR_ENCODER
                | ct::HW_ELECTRICAL_SHOCK),
        ),
    ];
}

/// What the backend read from the servos this cycle (or last read).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ServoState {
    /// `false` when nothing could be read this cycle; the other fields are then stale.
    pub valid: bool,
    /// Finger closure (proximal joint), radians: 0 open, growing as the fingers close.
    pub position_rad: f32,
    /// Closing velocity, radians per second.
    pub velocity_rad_s: f32,
    /// Servo current, milliamperes.
    pub current_ma: f32,
    /// Grip force estimated from the current, newtons.
    pub force_n: f32,
    /// Whether the servos have torque on.
    pub torque_on: bool,
    /// Servo Hardware Error Status bits and backend fault bits (see the backends).
    pub hw_error: u32,
}

/// What the backend should drive the servos to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drive {
    /// Close, Force, Hold, Open, ReleasePower or Stop.
    pub mode: GripMode,
    /// Grip force (Force, Hold) or force limit (Close, Stop), newtons; rate-limited.
    pub force_n: f32,
    /// Target closure for Open, radians.
    pub position_rad: f32,
    /// Closing speed for Close, radians per second.
    pub speed_rad_s: f32,
}

/// The outcome of one [`SafetyLayer::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoAction {
    /// What to drive.
    pub drive: Drive,
    /// Safety state.
    pub safety: SafetyState,
    /// Stamp of the command the drive derives from (zero before the first one).
    pub cause: Stamp,
    /// Commands rejected so far: by the layer itself and by the input checks.
    pub rejected: u64,
    /// Whether the servo state says the hand holds an object.
    pub holding: bool,
    /// Whether this step's command (if any) was accepted.
    pub accepted: bool,
    /// The layer's own fault bits ([`FAULT_SERVO_SILENT`]), for the state's `hw_error`.
    pub fault_bits: u32,
}

/// Why a command was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Rejection {
    /// A NaN or infinite field.
    NonFinite = 0,
    /// A mode or cause code that names nothing.
    BadCode = 1,
    /// A negative force.
    NegativeForce = 2,
    /// A force above the crush guard.
    AboveCrushGuard = 3,
    /// An opening position outside the finger range.
    PositionRange = 4,
    /// A closing speed that is not positive or too fast.
    SpeedRange = 5,
    /// Open while the hand holds an object.
    OpenWhileHolding = 6,
    /// RELEASE-POWER asked by someone other than an operator.
    ReleaseNotOperator = 7,
}

/// Number of [`Rejection`] reasons.
pub const N_REJECTIONS: usize = 8;

#[derive(Debug, Clone, Copy)]
struct Grip {
    mode: GripMode,
    force_n: f32,
    position_rad: f32,
    speed_rad_s: f32,
    stamp: Stamp,
}

/// The safety layer.
#[derive(Debug, Clone)]
pub struct SafetyLayer {
    config: SafetyConfig,
    state: SafetyState,
    grip: Option<Grip>,
    /// Grip adopted at attach, newtons, when the hand was found holding.
    adopted_force_n: Option<f32>,
    applied_force_n: f32,
    last_command_ns: Option<u64>,
    last_servo_ns: Option<u64>,
    last_step_ns: Option<u64>,
    start_ns: Option<u64>,
    servo: ServoState,
    rejections: [u64; N_REJECTIONS],
    input_rejections: u64,
    /// A supervisor's HOLD is in force (until its Resume).
    ordered_hold: bool,
    /// Supervisor orders refused (ReleasePower not asked by an operator).
    refused_orders: u64,
    /// Onsets of each [`Fault`].
    faults: [u64; N_FAULTS],
    /// The servo bus is silent (no valid state for `position_unknown_ms`).
    silent: bool,
    /// Hardware Error Status bits of the last valid servo state.
    hw_bits: u8,
}

impl SafetyLayer {
    /// A layer with `config`; it starts in HOLD until the first valid command.
    pub fn new(config: SafetyConfig) -> Result<Self, SafetyConfigError> {
        config.validate()?;
        Ok(SafetyLayer {
            config,
            state: SafetyState::Hold,
            grip: None,
            adopted_force_n: None,
            applied_force_n: 0.0,
            last_command_ns: None,
            last_servo_ns: None,
            last_step_ns: None,
            start_ns: None,
            servo: ServoState::default(),
            rejections: [0; N_REJECTIONS],
            input_rejections: 0,
            ordered_hold: false,
            refused_orders: 0,
            faults: [0; N_FAULTS],
            silent: false,
            hw_bits: 0,
        })
    }

    /// The settings.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// Adopts the state found at start-up, before the first step. Torque on and holding: the
    /// present grip becomes the held grip (HOLD). Torque on, empty: HOLD at the present
    /// position. Torque off: RELEASE-POWER stays as found until a valid command arrives.
    pub fn attach(&mut self, found: &ServoState, now_ns: u64) {
        self.start_ns = Some(now_ns);
        if !found.valid {
            return;
        }
        self.servo = *found;
        self.last_servo_ns = Some(now_ns);
        self.note_hardware((found.hw_error & 0xFF) as u8);
        if !found.torque_on {
            self.state = SafetyState::ReleasePower;
            return;
        }
        self.state = SafetyState::Hold;
        let force = found.force_n.clamp(0.0, self.config.crush_guard_n);
        if self.is_holding(found) {
            let held = force.max(self.config.hold_floor_n);
            self.adopted_force_n = Some(held);
            self.applied_force_n = held;
        } else {
            self.applied_force_n = force;
        }
    }

    /// Records the total of rejections the input checks made (CRC, NaN, stale, repeat), so
    /// they are reported with the layer's own.
    pub fn note_input_rejections(&mut self, total: u64) {
        self.input_rejections = total;
    }

    /// Rejections by the layer itself, for `reason`.
    pub fn rejected(&self, reason: Rejection) -> u64 {
        self.rejections[reason as usize]
    }

    /// All rejections, the layer's and the input checks'.
    pub fn rejected_total(&self) -> u64 {
        self.rejections.iter().sum::<u64>() + self.input_rejections
    }

    /// The safety state.
    pub fn state(&self) -> SafetyState {
        self.state
    }

    /// A safe-state order from the supervisor; `false` when it is refused. `Hold` holds the
    /// last valid grip until `Resume` (after which the next valid command is followed);
    /// `ReleasePower` is obeyed only with reason `Operator`; `FreezeArm` is not the hand's.
    pub fn order(&mut self, kind: SafetyOrderKind, reason: SafetyReason) -> bool {
        match kind {
            SafetyOrderKind::Hold => {
                self.ordered_hold = true;
                if self.state == SafetyState::Normal {
                    self.state = SafetyState::Hold;
                }
                true
            }
            SafetyOrderKind::Resume => {
                self.ordered_hold = false;
                true
            }
            SafetyOrderKind::ReleasePower if reason == SafetyReason::Operator => {
                self.state = SafetyState::ReleasePower;
                true
            }
            SafetyOrderKind::ReleasePower => {
                self.refused_orders += 1;
                false
            }
            // The arm's and the grasp's orders.
            SafetyOrderKind::FreezeArm
            | SafetyOrderKind::PlaceAndWait
            | SafetyOrderKind::PlaceAndEnd => true,
        }
    }

    /// `true` while a supervisor's HOLD is in force.
    pub fn ordered_hold(&self) -> bool {
        self.ordered_hold
    }

    /// Supervisor orders refused so far.
    pub fn refused_orders(&self) -> u64 {
        self.refused_orders
    }

    /// Onsets of `fault` so far.
    pub fn faults(&self, fault: Fault) -> u64 {
        self.faults[fault as usize]
    }

    /// `true` while a fault is active: the servo bus silent, or a servo hardware error.
    pub fn faulted(&self) -> bool {
        self.silent || self.hw_bits != 0
    }

    /// The layer's own fault bits for the state message's `hw_error` ([`FAULT_SERVO_SILENT`]).
    pub fn fault_bits(&self) -> u32 {
        if self.silent { FAULT_SERVO_SILENT } else { 0 }
    }

    /// Onsets of every [`Fault`] so far, indexed by the fault (a copy: the caller compares
    /// two of them to log what a step raised, since the layer itself does no I/O).
    pub fn fault_counts(&self) -> [u64; N_FAULTS] {
        self.faults
    }

    /// Counts the onsets of the servo's hardware errors in `bits` (its Hardware Error Status).
    fn note_hardware(&mut self, bits: u8) {
        let new = bits & !self.hw_bits;
        for (fault, mask) in Fault::HARDWARE {
            if new & mask != 0 {
                self.faults[fault as usize] += 1;
            }
        }
        self.hw_bits = bits;
    }

    /// Whether `s` says the hand holds an object.
    pub fn is_holding(&self, s: &ServoState) -> bool {
        let c = &self.config;
        s.torque_on
            && s.force_n >= c.holding_force_n
            && s.position_rad > c.open_position_rad + c.stop_margin_rad
            && s.position_rad < c.closed_position_rad - c.stop_margin_rad
    }

    /// One cycle: an optional new command, the servo state read this cycle, the time.
    pub fn step(
        &mut self,
        command: Option<GripCommand>,
        servo: &ServoState,
        now_ns: u64,
    ) -> ServoAction {
        let c = self.config;
        self.start_ns.get_or_insert(now_ns);
        if servo.valid {
            self.servo = *servo;
            self.last_servo_ns = Some(now_ns);
            self.note_hardware((servo.hw_error & 0xFF) as u8);
        }
        // Finger position unknown: the servo bus is silent.
        let since_servo = now_ns.saturating_sub(
            self.last_servo_ns
                .unwrap_or(self.start_ns.unwrap_or(now_ns)),
        );
        let silent = since_servo > c.position_unknown_ms * 1_000_000;
        if silent && !self.silent {
            self.faults[Fault::ServoSilent as usize] += 1;
        }
        self.silent = silent;
        // A silent bus or a servo hardware error keeps the grip as it is: commands are
        // checked and feed the watchdog, but change no grip.
        let frozen = self.ordered_hold || self.faulted();
        // The servo's last valid state says whether it holds: a silent bus leaves the object
        // where it was.
        let holding = self.is_holding(&self.servo);

        let mut accepted = false;
        if let Some(cmd) = command {
            match self.check(&cmd, holding) {
                Ok(_) if frozen => {
                    // Feeds the watchdog; the HOLD keeps the last grip.
                    accepted = true;
                    self.last_command_ns = Some(now_ns);
                }
                Ok(grip) => {
                    accepted = true;
                    self.last_command_ns = Some(now_ns);
                    self.state = if grip.mode == GripMode::ReleasePower {
                        SafetyState::ReleasePower
                    } else {
                        SafetyState::Normal
                    };
                    if grip.mode != GripMode::Hold {
                        self.adopted_force_n = None;
                    }
                    self.grip = Some(grip);
                }
                Err(reason) => self.rejections[reason as usize] += 1,
            }
        }

        // The command watchdog.
        let silent_ns = now_ns.saturating_sub(
            self.last_command_ns
                .unwrap_or(self.start_ns.unwrap_or(now_ns)),
        );
        if self.state == SafetyState::Normal
            && (self.last_command_ns.is_none() || silent_ns > c.watchdog_ms * 1_000_000)
        {
            self.state = SafetyState::Hold;
        }
        // The faults' reactions: HOLD at the last grip (silent bus, input voltage, overload),
        // torque off for a hardware error that makes holding unsafe.
        if self.hw_bits & HW_UNSAFE != 0 {
            self.state = SafetyState::ReleasePower;
        } else if self.faulted() && self.state == SafetyState::Normal {
            self.state = SafetyState::Hold;
        }

        let (mode, target_n, position_rad, speed_rad_s) = self.target(holding);
        let dt_s = self
            .last_step_ns
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f32 * 1e-9);
        self.last_step_ns = Some(now_ns);
        let max_change = c.max_force_rate_n_s * dt_s;
        self.applied_force_n += (target_n - self.applied_force_n).clamp(-max_change, max_change);
        if mode == GripMode::ReleasePower {
            self.applied_force_n = 0.0;
        }

        ServoAction {
            drive: Drive {
                mode,
                force_n: self.applied_force_n,
                position_rad,
                speed_rad_s,
            },
            safety: self.state,
            cause: self.grip.map(|g| g.stamp).unwrap_or_default(),
            rejected: self.rejected_total(),
            holding,
            accepted,
            fault_bits: self.fault_bits(),
        }
    }

    /// Mode, target force, position and speed for the present state.
    fn target(&self, holding: bool) -> (GripMode, f32, f32, f32) {
        let c = &self.config;
        let here = self.servo.position_rad;
        match self.state {
            SafetyState::ReleasePower => (GripMode::ReleasePower, 0.0, here, 0.0),
            SafetyState::Hold => self.hold(holding),
            SafetyState::Normal => match self.grip {
                None => self.hold(holding),
                Some(g) => match g.mode {
                    GripMode::Close => (
                        GripMode::Close,
                        g.force_n,
                        c.closed_position_rad,
                        g.speed_rad_s,
                    ),
                    GripMode::Force => (GripMode::Force, g.force_n, here, 0.0),
                    GripMode::Hold => self.hold(holding),
                    GripMode::Open => (GripMode::Open, 0.0, g.position_rad, 0.0),
                    GripMode::Stop => (GripMode::Stop, self.applied_force_n, here, 0.0),
                    GripMode::ReleasePower => (GripMode::ReleasePower, 0.0, here, 0.0),
                },
            },
        }
    }

    /// HOLD: the last valid grip, clamped between hold floor and crush guard; with no grip to
    /// keep (nothing held, the last command opened or stopped), stay where the fingers are.
    fn hold(&self, holding: bool) -> (GripMode, f32, f32, f32) {
        let c = &self.config;
        let here = self.servo.position_rad;
        let grip_force = match (self.grip, self.adopted_force_n) {
            (_, Some(adopted)) => Some(adopted),
            (Some(g), None) if matches!(g.mode, GripMode::Close | GripMode::Force) => {
                Some(g.force_n)
            }
            _ if holding => Some(self.servo.force_n),
            _ => None,
        };
        match grip_force {
            Some(f) => (
                GripMode::Hold,
                f.clamp(c.hold_floor_n, c.crush_guard_n),
                here,
                0.0,
            ),
            None => (
                GripMode::Stop,
                self.applied_force_n.min(c.crush_guard_n),
                here,
                0.0,
            ),
        }
    }

    fn check(&self, cmd: &GripCommand, holding: bool) -> Result<Grip, Rejection> {
        use shm_types::Finite;
        let c = &self.config;
        if !cmd.is_finite() {
            return Err(Rejection::NonFinite);
        }
        let mode = GripMode::try_from(cmd.mode).map_err(|_| Rejection::BadCode)?;
        let cause = CommandCause::try_from(cmd.cause).map_err(|_| Rejection::BadCode)?;
        let grip = Grip {
            mode,
            force_n: cmd.force_n,
            position_rad: cmd.position_rad,
            speed_rad_s: cmd.speed_rad_s,
            stamp: cmd.stamp,
        };
        match mode {
            GripMode::Close | GripMode::Force => {
                if cmd.force_n < 0.0 {
                    return Err(Rejection::NegativeForce);
                }
                if cmd.force_n > c.crush_guard_n {
                    return Err(Rejection::AboveCrushGuard);
                }
                if mode == GripMode::Close
                    && !(cmd.speed_rad_s > 0.0 && cmd.speed_rad_s <= c.max_speed_rad_s)
                {
                    return Err(Rejection::SpeedRange);
                }
            }
            GripMode::Open => {
                if !(c.open_position_rad..=c.closed_position_rad).contains(&cmd.position_rad) {
                    return Err(Rejection::PositionRange);
                }
                if holding {
                    return Err(Rejection::OpenWhileHolding);
                }
            }
            GripMode::ReleasePower if cause != CommandCause::Operator => {
                return Err(Rejection::ReleaseNotOperator);
            }
            GripMode::Hold | GripMode::Stop | GripMode::ReleasePower => {}
        }
        Ok(grip)
    }
}

/// The `ActuatorState` of one servo cycle, as the actuator process publishes it: the cause
/// stamp is the origin of the command applied (before any command, the read time `now_ns`).
pub fn state_message(
    action: &ServoAction,
    servo: &ServoState,
    applied_ns: u64,
    now_ns: u64,
) -> shm_types::ActuatorState {
    let mut s: shm_types::ActuatorState = bytemuck::Zeroable::zeroed();
    let origin = if action.cause.seq == 0 && action.cause.origin_ns == 0 {
        now_ns
    } else {
        action.cause.origin_ns
    };
    s.stamp = Stamp::captured_at(origin);
    s.command_seq = action.cause.seq;
    s.applied_ns = applied_ns;
    s.position_rad = servo.position_rad;
    s.velocity_rad_s = servo.velocity_rad_s;
    s.force_n = servo.force_n;
    s.current_ma = servo.current_ma;
    s.mode = action.drive.mode.code();
    s.safety = action.safety.code();
    s.rejected = action.rejected.min(u64::from(u32::MAX)) as u32;
    s.hw_error = servo.hw_error | action.fault_bits;
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    const MS: u64 = 1_000_000;

    fn layer() -> SafetyLayer {
        SafetyLayer::new(SafetyConfig {
            crush_guard_n: 8.0,
            hold_floor_n: 1.0,
            max_force_rate_n_s: 20.0,
            watchdog_ms: 100,
            ..SafetyConfig::default()
        })
        .unwrap()
    }

    fn cmd(mode: GripMode, force_n: f32, seq: u64) -> GripCommand {
        let mut c = GripCommand::zeroed();
        c.stamp = Stamp {
            seq,
            origin_ns: seq * 1000,
            ..Stamp::default()
        };
        c.mode = mode.code();
        c.cause = CommandCause::Phase.code();
        c.force_n = force_n;
        c.speed_rad_s = 1.0;
        c
    }

    fn empty_open() -> ServoState {
        ServoState {
            valid: true,
            torque_on: true,
            position_rad: 0.0,
            ..ServoState::default()
        }
    }

    fn holding(force_n: f32) -> ServoState {
        ServoState {
            valid: true,
            torque_on: true,
            position_rad: 1.0,
            force_n,
            ..ServoState::default()
        }
    }

    #[test]
    fn nan_negative_and_above_guard_commands_are_rejected_and_counted() {
        let mut s = layer();
        s.attach(&empty_open(), 0);
        let a = s.step(Some(cmd(GripMode::Force, f32::NAN, 1)), &empty_open(), MS);
        assert!(!a.accepted);
        s.step(Some(cmd(GripMode::Force, -0.1, 2)), &empty_open(), 2 * MS);
        // 8.01 N is above the 8 N guard; 8 N itself is allowed.
        s.step(Some(cmd(GripMode::Force, 8.01, 3)), &empty_open(), 3 * MS);
        let mut bad = cmd(GripMode::Force, 1.0, 4);
        bad.mode = 99;
        s.step(Some(bad), &empty_open(), 4 * MS);
        assert_eq!(s.rejected(Rejection::NonFinite), 1);
        assert_eq!(s.rejected(Rejection::NegativeForce), 1);
        assert_eq!(s.rejected(Rejection::AboveCrushGuard), 1);
        assert_eq!(s.rejected(Rejection::BadCode), 1);
        // Input-check rejections (e.g. 2 bad CRCs) are reported with the layer's own.
        s.note_input_rejections(2);
        let a = s.step(Some(cmd(GripMode::Force, 8.0, 5)), &empty_open(), 5 * MS);
        assert!(a.accepted);
        assert_eq!(a.rejected, 6);
        // None of the rejected commands was applied: the cause is the accepted one.
        assert_eq!(a.cause.seq, 5);
        assert_eq!(a.safety, SafetyState::Normal);
    }

    #[test]
    fn an_ordered_hold_keeps_the_grip_until_resume_and_release_power_needs_an_operator() {
        let mut s = layer();
        s.attach(&holding(3.0), 0);
        s.step(Some(cmd(GripMode::Force, 3.0, 1)), &holding(3.0), MS);
        assert!(s.order(SafetyOrderKind::Hold, SafetyReason::ProcessDied));
        // A command to 6 N during the hold is accepted (watchdog fed) but not applied: the
        // hand holds the last grip, 3 N, in HOLD.
        let a = s.step(Some(cmd(GripMode::Force, 6.0, 2)), &holding(3.0), 2 * MS);
        assert_eq!(a.safety, SafetyState::Hold);
        assert_eq!((a.drive.mode, a.drive.force_n), (GripMode::Hold, 3.0));
        assert_eq!(a.cause.seq, 1);
        // Not an operator: refused, still holding.
        assert!(!s.order(SafetyOrderKind::ReleasePower, SafetyReason::ProcessHung));
        let a = s.step(None, &holding(3.0), 3 * MS);
        assert_eq!(a.drive.mode, GripMode::Hold);
        assert_eq!(s.refused_orders(), 1);
        // Resume: the next valid command is followed again (rate-limited: +20 N/s · 10 ms).
        assert!(s.order(SafetyOrderKind::Resume, SafetyReason::Recovered));
        let a = s.step(Some(cmd(GripMode::Force, 6.0, 3)), &holding(3.0), 13 * MS);
        assert_eq!(a.safety, SafetyState::Normal);
        assert_eq!(a.drive.mode, GripMode::Force);
        assert!((a.drive.force_n - 3.2).abs() < 1e-5, "{}", a.drive.force_n);
        // An operator's ReleasePower turns the torque off.
        assert!(s.order(SafetyOrderKind::ReleasePower, SafetyReason::Operator));
        let a = s.step(None, &holding(3.0), 14 * MS);
        assert_eq!(
            (a.safety, a.drive.mode),
            (SafetyState::ReleasePower, GripMode::ReleasePower)
        );
    }

    #[test]
    fn force_changes_are_rate_limited() {
        let mut s = layer();
        s.attach(&empty_open(), 0);
        // 20 N/s: after 10 ms the force is 0.2 N, after 100 ms 2 N, then it stays at 3 N.
        let a = s.step(Some(cmd(GripMode::Force, 3.0, 1)), &holding(0.0), 0);
        assert_eq!(a.drive.force_n, 0.0);
        let a = s.step(None, &holding(0.0), 10 * MS);
        assert!((a.drive.force_n - 0.2).abs() < 1e-5, "{}", a.drive.force_n);
        let a = s.step(Some(cmd(GripMode::Force, 3.0, 2)), &holding(0.2), 100 * MS);
        assert!((a.drive.force_n - 2.0).abs() < 1e-4, "{}", a.drive.force_n);
        let a = s.step(Some(cmd(GripMode::Force, 3.0, 3)), &holding(2.0), 190 * MS);
        assert_eq!(a.drive.force_n, 3.0);
        // Down as well: 3 N → 0 N at 20 N/s takes 150 ms; after 50 ms it is 2 N.
        let a = s.step(Some(cmd(GripMode::Force, 0.0, 4)), &holding(3.0), 240 * MS);
        assert!((a.drive.force_n - 2.0).abs() < 1e-4, "{}", a.drive.force_n);
    }

    #[test]
    fn hold_on_command_loss_keeps_the_last_grip_clamped() {
        let mut s = layer();
        s.attach(&empty_open(), 0);
        let mut t = 0;
        for seq in 1..=30 {
            s.step(Some(cmd(GripMode::Force, 4.0, seq)), &holding(4.0), t);
            t += 10 * MS;
        }
        let last = t - 10 * MS;
        // 100 ms without a command: still Normal at exactly the watchdog time, HOLD after it.
        let a = s.step(None, &holding(4.0), last + 100 * MS);
        assert_eq!(a.safety, SafetyState::Normal);
        let a = s.step(None, &holding(4.0), last + 110 * MS);
        assert_eq!(a.safety, SafetyState::Hold);
        assert_eq!(a.drive.mode, GripMode::Hold);
        assert_eq!(a.drive.force_n, 4.0);
        assert_eq!(a.cause.seq, 30);
        // A grip below the hold floor is raised to it (rate-limited): 0.2 N → 1 N floor.
        let mut s = layer();
        s.attach(&empty_open(), 0);
        s.step(Some(cmd(GripMode::Force, 0.2, 1)), &holding(0.5), 0);
        s.step(None, &holding(0.5), 20 * MS);
        let a = s.step(None, &holding(0.5), 300 * MS);
        assert_eq!(
            (a.safety, a.drive.mode, a.drive.force_n),
            (SafetyState::Hold, GripMode::Hold, 1.0)
        );
        // A valid command ends HOLD.
        let a = s.step(Some(cmd(GripMode::Force, 2.0, 2)), &holding(1.0), 310 * MS);
        assert_eq!(a.safety, SafetyState::Normal);
    }

    #[test]
    fn open_is_refused_while_the_hand_holds_an_object() {
        let mut s = layer();
        s.attach(&empty_open(), 0);
        s.step(Some(cmd(GripMode::Force, 3.0, 1)), &holding(3.0), 0);
        let mut open = cmd(GripMode::Open, 0.0, 2);
        open.position_rad = 0.0;
        let a = s.step(Some(open), &holding(3.0), 10 * MS);
        assert!(!a.accepted);
        assert!(a.holding);
        assert_eq!(s.rejected(Rejection::OpenWhileHolding), 1);
        assert_eq!(a.drive.mode, GripMode::Force);
        // Relax first: below the holding force the hand no longer holds, and Open is accepted.
        s.step(Some(cmd(GripMode::Force, 0.0, 3)), &holding(3.0), 20 * MS);
        open.stamp.seq = 4;
        let a = s.step(Some(open), &holding(0.1), 200 * MS);
        assert!(a.accepted);
        assert_eq!(a.drive.mode, GripMode::Open);
        // Fingers pressed against each other (fully closed) hold nothing: Open is accepted.
        let closed = ServoState {
            position_rad: 2.0,
            force_n: 3.0,
            ..holding(3.0)
        };
        assert!(!s.is_holding(&closed));
    }

    #[test]
    fn release_power_only_for_an_operator() {
        let mut s = layer();
        s.attach(&empty_open(), 0);
        let mut rp = cmd(GripMode::ReleasePower, 0.0, 1);
        let a = s.step(Some(rp), &empty_open(), MS);
        assert!(!a.accepted);
        assert_eq!(s.rejected(Rejection::ReleaseNotOperator), 1);
        rp.cause = CommandCause::Operator.code();
        rp.stamp.seq = 2;
        let a = s.step(Some(rp), &empty_open(), 2 * MS);
        assert_eq!(
            (a.safety, a.drive.mode),
            (SafetyState::ReleasePower, GripMode::ReleasePower)
        );
    }

    #[test]
    fn a_silent_servo_bus_keeps_the_grip_with_torque_on_and_raises_a_fault() {
        let mut s = layer();
        s.attach(&empty_open(), 0);
        s.step(Some(cmd(GripMode::Force, 3.0, 1)), &holding(3.0), 0);
        let a = s.step(Some(cmd(GripMode::Force, 3.0, 2)), &holding(3.0), 200 * MS);
        assert_eq!((a.drive.mode, a.drive.force_n), (GripMode::Force, 3.0));
        // The bus stops answering at 200 ms; commands go on (one every 10 ms).
        let lost = ServoState {
            valid: false,
            ..holding(0.0)
        };
        let mut t = 200 * MS;
        let mut seq = 2;
        let mut first_fault = None;
        while t < 1200 * MS {
            t += 10 * MS;
            seq += 1;
            // The grasp goes on commanding 3 N; once the fault is raised, 6 N: a command in
            // the fault must not raise the grip.
            let want = if first_fault.is_some() { 6.0 } else { 3.0 };
            let a = s.step(Some(cmd(GripMode::Force, want, seq)), &lost, t);
            if first_fault.is_some() {
                assert_eq!((a.drive.mode, a.drive.force_n), (GripMode::Hold, 3.0));
            }
            assert_ne!(a.drive.mode, GripMode::ReleasePower, "torque off at {t}");
            if a.fault_bits & FAULT_SERVO_SILENT != 0 && first_fault.is_none() {
                first_fault = Some(t);
                // The last grip, 3 N, kept in HOLD.
                assert_eq!(
                    (a.safety, a.drive.mode, a.drive.force_n),
                    (SafetyState::Hold, GripMode::Hold, 3.0)
                );
                assert!(a.holding, "the last valid state held the object");
            }
        }
        // 500 ms without a valid state: the fault at the first step after it (710 ms).
        assert_eq!(first_fault, Some(710 * MS));
        assert!(s.faulted());
        assert_eq!(s.faults(Fault::ServoSilent), 1, "one onset, counted once");
        let a = s.step(None, &lost, t + 10 * MS);
        assert_eq!((a.drive.mode, a.drive.force_n), (GripMode::Hold, 3.0));
        // The bus answers again: the fault clears; HOLD until the next valid command.
        let a = s.step(None, &holding(3.0), t + 20 * MS);
        assert!(!s.faulted());
        assert_eq!(a.fault_bits, 0);
        assert_eq!((a.safety, a.drive.force_n), (SafetyState::Hold, 3.0));
        let a = s.step(
            Some(cmd(GripMode::Force, 3.0, seq + 1)),
            &holding(3.0),
            t + 30 * MS,
        );
        assert_eq!(
            (a.safety, a.drive.mode),
            (SafetyState::Normal, GripMode::Force)
        );
        assert_eq!(s.faults(Fault::ServoSilent), 1);
    }

    #[test]
    fn an_overload_holds_the_last_grip_and_an_unsafe_hardware_error_turns_torque_off() {
        let with = |bits: u8, force_n: f32| ServoState {
            hw_error: u32::from(bits),
            ..holding(force_n)
        };
        let mut s = layer();
        s.attach(&empty_open(), 0);
        s.step(Some(cmd(GripMode::Force, 3.0, 1)), &holding(3.0), 0);
        s.step(Some(cmd(GripMode::Force, 3.0, 2)), &holding(3.0), 200 * MS);
        // Overload: HOLD at 3 N; a command to 5 N is accepted but does not raise the grip.
        let a = s.step(
            Some(cmd(GripMode::Force, 5.0, 3)),
            &with(ct::HW_OVERLOAD, 3.0),
            210 * MS,
        );
        assert!(a.accepted);
        assert_eq!(
            (a.safety, a.drive.mode, a.drive.force_n),
            (SafetyState::Hold, GripMode::Hold, 3.0)
        );
        assert!(s.faulted());
        for k in 0..10 {
            s.step(None, &with(ct::HW_OVERLOAD, 3.0), (220 + 10 * k) * MS);
        }
        assert_eq!(s.faults(Fault::Overload), 1, "one onset, counted once");
        // Input voltage as well: still held.
        let a = s.step(
            None,
            &with(ct::HW_OVERLOAD | ct::HW_INPUT_VOLTAGE, 3.0),
            400 * MS,
        );
        assert_eq!((a.drive.mode, a.drive.force_n), (GripMode::Hold, 3.0));
        assert_eq!(s.faults(Fault::InputVoltage), 1);
        // Overheating makes holding unsafe: torque off, and a command does not turn it on.
        let a = s.step(None, &with(ct::HW_OVERHEATING, 3.0), 410 * MS);
        assert_eq!(
            (a.safety, a.drive.mode),
            (SafetyState::ReleasePower, GripMode::ReleasePower)
        );
        let a = s.step(
            Some(cmd(GripMode::Force, 3.0, 4)),
            &with(ct::HW_OVERHEATING, 0.0),
            420 * MS,
        );
        assert_eq!(a.drive.mode, GripMode::ReleasePower);
        assert_eq!(s.faults(Fault::Overheating), 1);
        // After a reboot the error is gone; torque stays off until the next valid command.
        let off = ServoState {
            torque_on: false,
            ..empty_open()
        };
        let a = s.step(None, &off, 430 * MS);
        assert!(!s.faulted());
        assert_eq!(a.drive.mode, GripMode::ReleasePower);
        let a = s.step(Some(cmd(GripMode::Force, 1.0, 5)), &off, 440 * MS);
        assert_eq!(a.safety, SafetyState::Normal);
        // Each unsafe bit, alone, turns torque off; each holdable one does not.
        for (bits, off) in [
            (ct::HW_INPUT_VOLTAGE, false),
            (ct::HW_OVERLOAD, false),
            (ct::HW_OVERHEATING, true),
            (ct::HW_MOTOR_ENCODER, true),
            (ct::HW_ELECTRICAL_SHOCK, true),
            (1 << 1, true),
            (1 << 7, true),
        ] {
            let mut s = layer();
            s.attach(&holding(2.0), 0);
            let a = s.step(None, &with(bits, 2.0), MS);
            assert_eq!(
                a.drive.mode == GripMode::ReleasePower,
                off,
                "bits {bits:#04x}"
            );
            assert!(s.faulted());
        }
    }

    #[test]
    fn attach_adopts_a_held_grip_without_turning_torque_off() {
        let mut s = layer();
        // The actuator restarted while the hand held an object at 3.5 N.
        s.attach(&holding(3.5), 0);
        let a = s.step(None, &holding(3.5), MS);
        assert_eq!(a.safety, SafetyState::Hold);
        assert_eq!(a.drive.mode, GripMode::Hold);
        assert_eq!(a.drive.force_n, 3.5);
        // Still holding after the watchdog time, never ReleasePower or Open.
        let a = s.step(None, &holding(3.5), 400 * MS);
        assert_eq!((a.drive.mode, a.drive.force_n), (GripMode::Hold, 3.5));
        // An adopted grip below the floor is raised to the floor: 0.4 N → 1 N.
        let mut s = layer();
        s.attach(&holding(0.4), 0);
        assert_eq!(s.step(None, &holding(0.4), MS).drive.force_n, 1.0);
        // Torque found off: nothing is powered until a command arrives.
        let mut s = layer();
        s.attach(
            &ServoState {
                torque_on: false,
                ..empty_open()
            },
            0,
        );
        assert_eq!(
            s.step(None, &empty_open(), MS).drive.mode,
            GripMode::ReleasePower
        );
    }

    #[test]
    fn closing_speed_and_open_position_are_range_checked() {
        let mut s = layer();
        s.attach(&empty_open(), 0);
        let mut close = cmd(GripMode::Close, 2.0, 1);
        close.speed_rad_s = 0.0;
        s.step(Some(close), &empty_open(), MS);
        close.speed_rad_s = 3.5;
        s.step(Some(close), &empty_open(), 2 * MS);
        let mut open = cmd(GripMode::Open, 0.0, 3);
        open.position_rad = -0.5;
        s.step(Some(open), &empty_open(), 3 * MS);
        assert_eq!(s.rejected(Rejection::SpeedRange), 2);
        assert_eq!(s.rejected(Rejection::PositionRange), 1);
        close.speed_rad_s = 1.5;
        let a = s.step(Some(close), &empty_open(), 4 * MS);
        assert_eq!(
            (a.drive.mode, a.drive.speed_rad_s, a.drive.position_rad),
            (GripMode::Close, 1.5, 2.0)
        );
    }

    #[test]
    fn bad_settings_are_refused_with_the_key() {
        let e = SafetyLayer::new(SafetyConfig {
            hold_floor_n: 12.0,
            ..SafetyConfig::default()
        })
        .unwrap_err();
        assert_eq!(e.key, "hold_floor_n");
        assert!(e.to_string().contains("up to crush_guard_n"), "{e}");
    }
}
