//! The T42 hand on Dynamixel X-series servos: one servo per finger, in current-based position
//! mode (Operating Mode 5). Every cycle sync-writes Goal Current and Profile Velocity + Goal
//! Position to both servos and sync-reads Present Current, Velocity and Position; every
//! `status_every` cycles, and at once when a status packet carries the alert bit, it reads
//! Torque Enable, Hardware Error Status and Bus Watchdog of each servo.
//!
//! The grip force is regulated through the current: in mode 5 the servo drives toward its goal
//! position with at most the goal current, so a goal position past the object turns the goal
//! current into the squeeze. Force per finger = present current × `n_per_ma` (a calibration of
//! the T42 finger); the grip force reported is the mean of both fingers.
//!
//! Attach (also after a restart) never turns torque off: servos found with torque on keep
//! their goals until the safety layer's first step, and their EEPROM (operating mode, current
//! limit, Shutdown) is left alone, since it can only be written with torque off. Servos found
//! with torque off get [`SHUTDOWN_BITS`]: the servo itself cuts its torque for the hardware
//! errors that make holding unsafe, and keeps it for an overload, which the safety layer
//! answers by holding the grip (`safety::HW_HOLDABLE`, `safety::HW_UNSAFE`).

use std::path::PathBuf;
use std::time::Duration;

use serde::Deserialize;
use shm_types::GripMode;

use super::{Hand, HandError};
use crate::dynamixel::control_table as ct;
use crate::dynamixel::{Bus, BusError, LatencyTimer};
use crate::safety::{ServoAction, ServoState};

/// `hw_error` bit: a Bus Watchdog tripped (the servo stopped because the host was silent);
/// reported for one second after it was found.
pub const FAULT_BUS_WATCHDOG: u32 = 1 << 8;
/// `hw_error` bit: a servo did not answer (or answered garbage) this cycle.
pub const FAULT_NO_ANSWER: u32 = 1 << 9;

const LATCH_NS: u64 = 1_000_000_000;

/// Shutdown (address 63) written at attach: the X-series errors that make holding unsafe
/// (overheating, electrical shock, motor encoder: [`crate::safety::HW_UNSAFE`]), so the servo
/// cuts its own torque for them even while the host is silent. The factory default also has
/// overload, which would drop a held object for a load the safety layer can hold at its
/// last grip; input voltage stays out, as in the default.
pub const SHUTDOWN_BITS: u8 = crate::safety::HW_UNSAFE
    & (ct::HW_OVERHEATING | ct::HW_ELECTRICAL_SHOCK | ct::HW_MOTOR_ENCODER);

/// One finger's servo.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingerConfig {
    /// Servo ID.
    pub id: u8,
    /// Present Position of the fully open finger, pulses.
    pub open_pulse: i32,
    /// +1 when closing increases the position, −1 when it decreases it.
    #[serde(default = "plus_one")]
    pub direction: i8,
}

fn plus_one() -> i8 {
    1
}

/// The `[process.params.dynamixel]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct T42Config {
    /// Serial device, e.g. `/dev/ttyUSB0` or `/dev/serial/by-id/usb-FTDI_…`.
    pub port: PathBuf,
    /// Baud rate the servos are set to.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Longest wait for a status packet, milliseconds.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// The two fingers.
    pub fingers: [FingerConfig; 2],
    /// Current unit of the servo model, mA (XM430: 2.69).
    #[serde(default = "default_current_unit")]
    pub current_unit_ma: f32,
    /// Fingertip force per milliampere of one finger, N/mA (calibrate for your T42).
    #[serde(default = "default_n_per_ma")]
    pub n_per_ma: f32,
    /// Current limit while opening or keeping a position, mA.
    #[serde(default = "default_open_current")]
    pub open_current_ma: f32,
    /// Current Limit (EEPROM) written when the servos are found with torque off, mA.
    #[serde(default = "default_current_limit")]
    pub current_limit_ma: f32,
    /// Bus Watchdog of the servos, milliseconds (multiple of 20, 20–2540; 0 = off).
    #[serde(default = "default_bus_watchdog")]
    pub bus_watchdog_ms: u64,
    /// Finger closure the fingers are driven toward to squeeze, radians.
    #[serde(default = "default_closed")]
    pub closed_position_rad: f32,
    /// Speed for every motion except Close, radians per second.
    #[serde(default = "default_speed")]
    pub move_speed_rad_s: f32,
    /// Cycles between reads of torque, hardware error and Bus Watchdog.
    #[serde(default = "default_status_every")]
    pub status_every: u32,
}

fn default_baud() -> u32 {
    1_000_000
}
fn default_timeout_ms() -> u64 {
    20
}
fn default_current_unit() -> f32 {
    ct::XM430_CURRENT_UNIT_MA
}
fn default_n_per_ma() -> f32 {
    0.01
}
fn default_open_current() -> f32 {
    150.0
}
fn default_current_limit() -> f32 {
    1000.0
}
fn default_bus_watchdog() -> u64 {
    100
}
fn default_closed() -> f32 {
    2.0
}
fn default_speed() -> f32 {
    2.0
}
fn default_status_every() -> u32 {
    10
}

impl T42Config {
    /// Checks values the servos would refuse or that make no sense.
    pub fn validate(&self) -> Result<(), String> {
        for (i, f) in self.fingers.iter().enumerate() {
            if f.id > crate::dynamixel::protocol::MAX_ID {
                return Err(format!(
                    "dynamixel.fingers[{i}].id = {}: IDs are 0–252",
                    f.id
                ));
            }
            if f.direction != 1 && f.direction != -1 {
                return Err(format!(
                    "dynamixel.fingers[{i}].direction = {}: use 1 or -1",
                    f.direction
                ));
            }
        }
        if self.fingers[0].id == self.fingers[1].id {
            return Err(format!(
                "dynamixel.fingers: both fingers have ID {}; each servo needs its own",
                self.fingers[0].id
            ));
        }
        if self.bus_watchdog_ms > 127 * ct::BUS_WATCHDOG_UNIT_MS
            || !self
                .bus_watchdog_ms
                .is_multiple_of(ct::BUS_WATCHDOG_UNIT_MS)
        {
            return Err(format!(
                "dynamixel.bus_watchdog_ms = {}: use a multiple of 20 from 20 to 2540, or 0 for off",
                self.bus_watchdog_ms
            ));
        }
        for (key, v) in [
            ("current_unit_ma", self.current_unit_ma),
            ("n_per_ma", self.n_per_ma),
            ("open_current_ma", self.open_current_ma),
            ("current_limit_ma", self.current_limit_ma),
            ("move_speed_rad_s", self.move_speed_rad_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "dynamixel.{key} = {v}: use a number greater than 0"
                ));
            }
        }
        if self.timeout_ms == 0 || self.status_every == 0 {
            return Err(
                "dynamixel.timeout_ms and dynamixel.status_every must be at least 1".into(),
            );
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Finger {
    position: i32,
    velocity: i32,
    current: i16,
    torque_on: bool,
    hw_error: u8,
}

/// The T42 hand.
#[derive(Debug)]
pub struct T42Hand {
    config: T42Config,
    bus: Bus,
    ids: [u8; 2],
    fingers: [Finger; 2],
    read_ok: bool,
    cycle: u32,
    alert: bool,
    watchdog_latched_ns: Option<u64>,
    stop_pulses: Option<[i32; 2]>,
    last_mode: Option<GripMode>,
    /// Bus Watchdog trips found so far.
    pub watchdog_trips: u32,
    /// The last bus error, for the log.
    pub last_error: Option<BusError>,
}

impl T42Hand {
    /// Opens the serial port. Returns the hand and the adapter's latency timer.
    pub fn open(config: T42Config) -> Result<(Self, LatencyTimer), HandError> {
        config.validate().map_err(HandError::Attach)?;
        let latency = LatencyTimer::read(&config.port);
        let bus = Bus::open(
            &config.port,
            config.baud,
            Duration::from_millis(config.timeout_ms),
        )?;
        let ids = [config.fingers[0].id, config.fingers[1].id];
        Ok((
            T42Hand {
                config,
                bus,
                ids,
                fingers: [Finger::default(); 2],
                read_ok: false,
                cycle: 0,
                alert: false,
                watchdog_latched_ns: None,
                stop_pulses: None,
                last_mode: None,
                watchdog_trips: 0,
                last_error: None,
            },
            latency,
        ))
    }

    fn rad(&self, i: usize, pulses: i32) -> f32 {
        let f = &self.config.fingers[i];
        (pulses - f.open_pulse) as f32 * f32::from(f.direction) * ct::rad_per_pulse()
    }

    fn pulses(&self, i: usize, rad: f32) -> i32 {
        let f = &self.config.fingers[i];
        f.open_pulse + (rad / ct::rad_per_pulse() * f32::from(f.direction)).round() as i32
    }

    fn current_units(&self, ma: f32) -> u16 {
        let limit = self.config.current_limit_ma / self.config.current_unit_ma;
        (ma / self.config.current_unit_ma).clamp(0.0, limit).round() as u16
    }

    fn velocity_units(speed_rad_s: f32) -> u32 {
        (speed_rad_s / ct::rad_s_per_velocity_unit())
            .round()
            .max(1.0) as u32
    }

    fn bus_watchdog_value(&self) -> u8 {
        (self.config.bus_watchdog_ms / ct::BUS_WATCHDOG_UNIT_MS) as u8
    }

    /// Torque, hardware error and Bus Watchdog of each servo; re-arms a tripped watchdog.
    fn read_status(&mut self, now_ns: u64) -> Result<(), BusError> {
        for i in 0..2 {
            let id = self.ids[i];
            let mut b = [0u8; 1];
            self.bus.read(id, ct::TORQUE_ENABLE, &mut b)?;
            self.fingers[i].torque_on = b[0] == 1;
            self.bus.read(id, ct::HARDWARE_ERROR_STATUS, &mut b)?;
            self.fingers[i].hw_error = b[0];
            self.bus.read(id, ct::BUS_WATCHDOG, &mut b)?;
            if b[0] == ct::BUS_WATCHDOG_TRIPPED {
                self.watchdog_trips += 1;
                self.watchdog_latched_ns = Some(now_ns);
                // Clearing it makes the goal values writable again; then re-arm.
                self.bus.write(id, ct::BUS_WATCHDOG, &[0])?;
                self.bus
                    .write(id, ct::BUS_WATCHDOG, &[self.bus_watchdog_value()])?;
            }
        }
        self.alert = false;
        Ok(())
    }

    fn read_present(&mut self) -> Result<(), BusError> {
        let ids = self.ids;
        let mut got = [Finger::default(); 2];
        let mut alert = false;
        self.bus
            .sync_read(ct::PRESENT_CURRENT, ct::PRESENT_BLOCK_LEN, &ids, |item| {
                let i = usize::from(item.id != ids[0]);
                let d = item.data;
                got[i].current = i16::from_le_bytes([d[0], d[1]]);
                got[i].velocity = i32::from_le_bytes([d[2], d[3], d[4], d[5]]);
                got[i].position = i32::from_le_bytes([d[6], d[7], d[8], d[9]]);
                alert |= item.error.alert();
            })?;
        for (f, g) in self.fingers.iter_mut().zip(got) {
            f.current = g.current;
            f.velocity = g.velocity;
            f.position = g.position;
        }
        self.alert |= alert;
        Ok(())
    }

    fn state(&self, now_ns: u64) -> ServoState {
        let mut position = 0.0;
        let mut velocity = 0.0;
        let mut current = 0.0;
        let mut force = 0.0;
        let mut hw = 0u32;
        for (i, f) in self.fingers.iter().enumerate() {
            let dir = f32::from(self.config.fingers[i].direction);
            let ma = f32::from(f.current) * dir * self.config.current_unit_ma;
            position += self.rad(i, f.position) / 2.0;
            velocity += f.velocity as f32 * dir * ct::rad_s_per_velocity_unit() / 2.0;
            current += ma / 2.0;
            force += ma.max(0.0) * self.config.n_per_ma / 2.0;
            hw |= u32::from(f.hw_error);
        }
        if self
            .watchdog_latched_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < LATCH_NS)
        {
            hw |= FAULT_BUS_WATCHDOG;
        }
        if !self.read_ok {
            hw |= FAULT_NO_ANSWER;
        }
        ServoState {
            valid: self.read_ok,
            position_rad: position,
            velocity_rad_s: velocity,
            current_ma: current,
            force_n: force,
            torque_on: self.fingers.iter().all(|f| f.torque_on),
            hw_error: hw,
        }
    }

    fn set_torque(&mut self, on: bool) -> Result<(), BusError> {
        for i in 0..2 {
            if self.fingers[i].torque_on != on && (!on || self.fingers[i].hw_error == 0) {
                self.bus
                    .write(self.ids[i], ct::TORQUE_ENABLE, &[u8::from(on)])?;
                self.fingers[i].torque_on = on;
            }
        }
        Ok(())
    }
}

impl Hand for T42Hand {
    fn attach(&mut self, now_ns: u64) -> Result<ServoState, HandError> {
        for i in 0..2 {
            let id = self.ids[i];
            let (model, firmware) = self.bus.ping(id)?;
            let mut b = [0u8; 1];
            self.bus.read(id, ct::OPERATING_MODE, &mut b)?;
            let mode = b[0];
            self.bus.read(id, ct::TORQUE_ENABLE, &mut b)?;
            let torque_on = b[0] == 1;
            tracing::info!(id, model, firmware, mode, torque_on, "servo found");
            if torque_on && mode != ct::MODE_CURRENT_BASED_POSITION {
                return Err(HandError::Attach(format!(
                    "servo {id} has torque on in operating mode {mode}; the actuator needs mode 5 \
                     (current-based position) and does not turn torque off to change it: make the hand \
                     safe, turn its torque off, then start the actuator again"
                )));
            }
            if !torque_on {
                // EEPROM is writable only now.
                self.bus
                    .write(id, ct::OPERATING_MODE, &[ct::MODE_CURRENT_BASED_POSITION])?;
                let limit = self
                    .current_units(self.config.current_limit_ma)
                    .to_le_bytes();
                self.bus.write(id, ct::CURRENT_LIMIT, &limit)?;
                self.bus.write(id, ct::SHUTDOWN, &[SHUTDOWN_BITS])?;
            }
        }
        self.read_status(now_ns)?;
        for i in 0..2 {
            self.bus
                .write(self.ids[i], ct::BUS_WATCHDOG, &[self.bus_watchdog_value()])?;
        }
        self.read_present()?;
        self.read_ok = true;
        Ok(self.state(now_ns))
    }

    fn read(&mut self, now_ns: u64) -> ServoState {
        self.cycle = self.cycle.wrapping_add(1);
        let mut result = self.read_present();
        if result.is_ok() && (self.alert || self.cycle.is_multiple_of(self.config.status_every)) {
            result = self.read_status(now_ns);
        }
        self.read_ok = result.is_ok();
        if let Err(e) = result {
            self.last_error = Some(e);
        }
        self.state(now_ns)
    }

    fn write(&mut self, action: &ServoAction, _now_ns: u64) -> Result<(), HandError> {
        let d = &action.drive;
        if d.mode == GripMode::ReleasePower {
            self.set_torque(false)?;
            self.last_mode = Some(d.mode);
            return Ok(());
        }
        if d.mode != GripMode::Stop {
            self.stop_pulses = None;
        } else if self.last_mode != Some(GripMode::Stop) || self.stop_pulses.is_none() {
            self.stop_pulses = Some([self.fingers[0].position, self.fingers[1].position]);
        }
        self.last_mode = Some(d.mode);
        let squeeze_ma = d.force_n / self.config.n_per_ma;
        let (goal_ma, speed) = match d.mode {
            GripMode::Close => (squeeze_ma, d.speed_rad_s),
            GripMode::Open => (self.config.open_current_ma, self.config.move_speed_rad_s),
            GripMode::Stop => (
                squeeze_ma.max(self.config.open_current_ma),
                self.config.move_speed_rad_s,
            ),
            _ => (squeeze_ma, self.config.move_speed_rad_s),
        };
        let current = self.current_units(goal_ma).to_le_bytes();
        let velocity = Self::velocity_units(speed).to_le_bytes();
        let mut motion = [[0u8; 8]; 2];
        for (i, m) in motion.iter_mut().enumerate() {
            let goal = match (d.mode, self.stop_pulses) {
                (GripMode::Open, _) => self.pulses(i, d.position_rad),
                (GripMode::Stop, Some(p)) => p[i],
                _ => self.pulses(i, self.config.closed_position_rad),
            };
            m[..4].copy_from_slice(&velocity);
            m[4..].copy_from_slice(&goal.to_le_bytes());
        }
        let ids = self.ids;
        self.bus.sync_write(
            ct::GOAL_CURRENT,
            2,
            &[(ids[0], &current), (ids[1], &current)],
        )?;
        self.bus.sync_write(
            ct::PROFILE_VELOCITY,
            ct::MOTION_BLOCK_LEN,
            &[(ids[0], &motion[0]), (ids[1], &motion[1])],
        )?;
        self.set_torque(true)?;
        Ok(())
    }
}
