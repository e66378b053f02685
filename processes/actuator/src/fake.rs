//! A simulated X-series servo bus, the test double for the real T42 hand: it answers
//! Protocol 2.0 instructions for a set of IDs from a control table in memory, moves each
//! finger toward its goal position at its profile velocity, stops it on an object, reports
//! current, trips the Bus Watchdog when the host goes quiet, and raises an Overload error
//! (Hardware Error Status bit 5, torque off) when the current is held at its limit too long.
//!
//! Pure logic on a caller's clock; the `deftgrip-fake-dynamixel` binary puts it on a
//! pseudo-terminal.

use crate::dynamixel::control_table as ct;
use crate::dynamixel::protocol::{self, BROADCAST_ID, Instruction, ParseError};

/// Settings of one simulated servo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FakeServoConfig {
    /// Its ID.
    pub id: u8,
    /// Present position at power-up, pulses.
    pub start_pulse: i32,
    /// Where an object stops the finger when it moves toward larger pulses, if there is one.
    pub object_pulse: Option<i32>,
    /// Overload after the current has been at its limit for this long, if set.
    pub overload_after_ms: Option<u64>,
}

/// Something a host would want to know happened inside the servo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FakeEvent {
    /// Torque Enable changed (by a write, the overload shutdown or a reboot).
    Torque {
        /// Servo.
        id: u8,
        /// New value.
        on: bool,
    },
    /// The Bus Watchdog tripped: the servo stopped.
    BusWatchdog {
        /// Servo.
        id: u8,
    },
    /// The Overload error was raised.
    Overload {
        /// Servo.
        id: u8,
    },
    /// Hardware Error Status bits were raised on request ([`FakeBus::raise_error`]).
    HardwareError {
        /// Servo.
        id: u8,
        /// The bits raised.
        bits: u8,
    },
    /// A packet with a bad CRC or length arrived and was dropped.
    Corrupt,
}

impl core::fmt::Display for FakeEvent {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FakeEvent::Torque { id, on } => write!(f, "EVENT torque id={id} on={}", u8::from(*on)),
            FakeEvent::BusWatchdog { id } => write!(f, "EVENT bus-watchdog id={id}"),
            FakeEvent::Overload { id } => write!(f, "EVENT overload id={id}"),
            FakeEvent::HardwareError { id, bits } => {
                write!(f, "EVENT hardware-error id={id} bits={bits:#04x}")
            }
            FakeEvent::Corrupt => write!(f, "EVENT corrupt"),
        }
    }
}

/// Model number the fake reports: XM430-W350.
pub const MODEL_XM430_W350: u16 = 1020;
/// Firmware version the fake reports.
pub const FIRMWARE: u8 = 48;
/// Default Current Limit, units (XM430-W350: 1193 × 2.69 mA).
pub const DEFAULT_CURRENT_LIMIT: u16 = 1193;
/// Speed when Profile Velocity is 0 (no profile), rev/min.
pub const MAX_SPEED_RPM: f32 = 46.0;
/// Current a free finger draws while it moves, units.
pub const MOVING_CURRENT: i16 = 8;

#[derive(Debug, Clone)]
struct Servo {
    config: FakeServoConfig,
    table: [u8; 256],
    position: f32,
    velocity_pulses_s: f32,
    current: i16,
    saturated_since_ns: Option<u64>,
}

impl Servo {
    fn new(config: FakeServoConfig) -> Self {
        let mut s = Servo {
            config,
            table: [0; 256],
            position: config.start_pulse as f32,
            velocity_pulses_s: 0.0,
            current: 0,
            saturated_since_ns: None,
        };
        s.put(ct::MODEL_NUMBER, &MODEL_XM430_W350.to_le_bytes());
        s.table[6] = FIRMWARE;
        s.table[7] = config.id;
        s.table[ct::OPERATING_MODE as usize] = 3;
        s.put(ct::CURRENT_LIMIT, &DEFAULT_CURRENT_LIMIT.to_le_bytes());
        s.table[ct::SHUTDOWN as usize] =
            ct::HW_OVERLOAD | ct::HW_ELECTRICAL_SHOCK | ct::HW_OVERHEATING;
        s.put(ct::GOAL_POSITION, &config.start_pulse.to_le_bytes());
        s.put(ct::GOAL_CURRENT, &DEFAULT_CURRENT_LIMIT.to_le_bytes());
        s.sync_present();
        s
    }

    fn put(&mut self, address: u16, bytes: &[u8]) {
        let a = address as usize;
        self.table[a..a + bytes.len()].copy_from_slice(bytes);
    }

    fn u16_at(&self, address: u16) -> u16 {
        let a = address as usize;
        u16::from_le_bytes([self.table[a], self.table[a + 1]])
    }

    fn i32_at(&self, address: u16) -> i32 {
        let a = address as usize;
        i32::from_le_bytes([
            self.table[a],
            self.table[a + 1],
            self.table[a + 2],
            self.table[a + 3],
        ])
    }

    fn torque_on(&self) -> bool {
        self.table[ct::TORQUE_ENABLE as usize] == 1
    }

    fn hw_error(&self) -> u8 {
        self.table[ct::HARDWARE_ERROR_STATUS as usize]
    }

    fn watchdog_tripped(&self) -> bool {
        self.table[ct::BUS_WATCHDOG as usize] == ct::BUS_WATCHDOG_TRIPPED
    }

    fn sync_present(&mut self) {
        self.put(ct::PRESENT_CURRENT, &self.current.to_le_bytes());
        let v = (self.velocity_pulses_s * 60.0 / ct::PULSES_PER_REV / ct::VELOCITY_UNIT_RPM).round()
            as i32;
        self.put(ct::PRESENT_VELOCITY, &v.to_le_bytes());
        self.put(
            ct::PRESENT_POSITION,
            &(self.position.round() as i32).to_le_bytes(),
        );
        self.table[122] = u8::from(self.velocity_pulses_s != 0.0);
    }

    /// Error number for a write of `data` at `address`, 0 when allowed.
    fn write_error(&self, address: u16, data: &[u8]) -> u8 {
        let end = address as usize + data.len();
        if end > 256 {
            return 0x07;
        }
        let touches = |a: u16, n: usize| (address as usize) < a as usize + n && end > a as usize;
        if address < 64 && self.torque_on() {
            return 0x07; // EEPROM is locked while torque is on.
        }
        if touches(0, 7) || touches(ct::HARDWARE_ERROR_STATUS, 1) || touches(120, 28) {
            return 0x07; // read-only
        }
        if self.watchdog_tripped() && touches(100, 20) {
            return 0x04; // goal values are read-only after a Bus Watchdog trip
        }
        if touches(ct::TORQUE_ENABLE, 1)
            && data[(ct::TORQUE_ENABLE - address) as usize] == 1
            && self.hw_error() != 0
        {
            return 0x01; // torque stays off until a reboot after a shutdown error
        }
        0
    }

    fn write(&mut self, address: u16, data: &[u8], events: &mut Vec<FakeEvent>) {
        let torque_before = self.torque_on();
        self.put(address, data);
        if self.torque_on() != torque_before {
            events.push(FakeEvent::Torque {
                id: self.config.id,
                on: self.torque_on(),
            });
            self.saturated_since_ns = None;
        }
    }

    fn advance(
        &mut self,
        dt_s: f32,
        now_ns: u64,
        last_instruction_ns: u64,
        events: &mut Vec<FakeEvent>,
    ) {
        let id = self.config.id;
        let wd = self.table[ct::BUS_WATCHDOG as usize];
        if self.torque_on()
            && (1..=127).contains(&wd)
            && now_ns.saturating_sub(last_instruction_ns)
                > u64::from(wd) * ct::BUS_WATCHDOG_UNIT_MS * 1_000_000
        {
            self.table[ct::BUS_WATCHDOG as usize] = ct::BUS_WATCHDOG_TRIPPED;
            // Stop: the goal becomes the present position.
            let here = self.position.round() as i32;
            self.put(ct::GOAL_POSITION, &here.to_le_bytes());
            events.push(FakeEvent::BusWatchdog { id });
        }
        if !self.torque_on() {
            self.velocity_pulses_s = 0.0;
            self.current = 0;
            self.sync_present();
            return;
        }
        let profile = self.i32_at(ct::PROFILE_VELOCITY).max(0) as f32;
        let rpm = if profile == 0.0 {
            MAX_SPEED_RPM
        } else {
            (profile * ct::VELOCITY_UNIT_RPM).min(MAX_SPEED_RPM)
        };
        let speed = rpm * ct::PULSES_PER_REV / 60.0;
        let goal = self.i32_at(ct::GOAL_POSITION) as f32;
        let limit = self.u16_at(ct::CURRENT_LIMIT) as i16;
        let goal_current = (i16::from_le_bytes([self.table[102], self.table[103]]))
            .unsigned_abs()
            .min(limit as u16) as i16;
        let stop = match self.config.object_pulse {
            Some(o) if goal > o as f32 => o as f32,
            _ => goal,
        };
        let before = self.position;
        let step = (stop - self.position).clamp(-speed * dt_s, speed * dt_s);
        self.position += step;
        self.velocity_pulses_s = if dt_s > 0.0 {
            (self.position - before) / dt_s
        } else {
            0.0
        };
        let blocked = self
            .config
            .object_pulse
            .is_some_and(|o| goal > o as f32 && (self.position - o as f32).abs() < 0.5);
        self.current = if blocked {
            goal_current
        } else if step != 0.0 {
            MOVING_CURRENT.min(goal_current.max(1)) * step.signum() as i16
        } else {
            0
        };
        if blocked && goal_current > 0 {
            let since = *self.saturated_since_ns.get_or_insert(now_ns);
            if let Some(after) = self.config.overload_after_ms
                && now_ns.saturating_sub(since) >= after * 1_000_000
                && self.hw_error() & ct::HW_OVERLOAD == 0
            {
                self.table[ct::HARDWARE_ERROR_STATUS as usize] |= ct::HW_OVERLOAD;
                events.push(FakeEvent::Overload { id });
                if self.table[ct::SHUTDOWN as usize] & ct::HW_OVERLOAD != 0 {
                    self.table[ct::TORQUE_ENABLE as usize] = 0;
                    events.push(FakeEvent::Torque { id, on: false });
                    self.current = 0;
                    self.velocity_pulses_s = 0.0;
                }
            }
        } else {
            self.saturated_since_ns = None;
        }
        self.sync_present();
    }
}

/// Several simulated servos on one bus.
#[derive(Debug, Clone)]
pub struct FakeBus {
    servos: Vec<Servo>,
    last_instruction_ns: u64,
    last_advance_ns: Option<u64>,
    tx: Vec<u8>,
}

impl FakeBus {
    /// Servos with these settings, powered up at `now_ns` (torque off, operating mode 3).
    pub fn new(configs: &[FakeServoConfig], now_ns: u64) -> Self {
        FakeBus {
            servos: configs.iter().map(|c| Servo::new(*c)).collect(),
            last_instruction_ns: now_ns,
            last_advance_ns: None,
            tx: Vec::with_capacity(64),
        }
    }

    /// Raises Hardware Error Status `bits` on every servo, as the servo itself would on
    /// detecting them: the alert bit goes into every status packet, and an error its
    /// Shutdown register selects turns its torque off (only a reboot turns it on again).
    pub fn raise_error(&mut self, bits: u8, events: &mut Vec<FakeEvent>) {
        for s in &mut self.servos {
            let id = s.config.id;
            s.table[ct::HARDWARE_ERROR_STATUS as usize] |= bits;
            events.push(FakeEvent::HardwareError { id, bits });
            if s.table[ct::SHUTDOWN as usize] & bits != 0 && s.torque_on() {
                s.table[ct::TORQUE_ENABLE as usize] = 0;
                events.push(FakeEvent::Torque { id, on: false });
                s.current = 0;
                s.velocity_pulses_s = 0.0;
                s.sync_present();
            }
        }
    }

    /// Moves the simulation to `now_ns`.
    pub fn advance(&mut self, now_ns: u64, events: &mut Vec<FakeEvent>) {
        let dt_s = self
            .last_advance_ns
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f32 * 1e-9);
        self.last_advance_ns = Some(now_ns);
        for s in &mut self.servos {
            s.advance(dt_s, now_ns, self.last_instruction_ns, events);
        }
    }

    /// Takes the bytes received in `rx` (consumed ones are drained), answers complete
    /// instruction packets into `out`.
    pub fn receive(
        &mut self,
        rx: &mut Vec<u8>,
        now_ns: u64,
        out: &mut Vec<u8>,
        events: &mut Vec<FakeEvent>,
    ) {
        loop {
            match protocol::parse(rx) {
                Ok((packet, used)) => {
                    rx.drain(..used);
                    self.last_instruction_ns = now_ns;
                    self.handle(packet.id, packet.instruction, packet.params(), out, events);
                }
                Err(ParseError::NoHeader { skipped }) => {
                    rx.drain(..skipped);
                }
                Err(ParseError::Incomplete { .. }) => return,
                Err(_) => {
                    rx.drain(..1);
                    events.push(FakeEvent::Corrupt);
                }
            }
        }
    }

    fn status(&mut self, out: &mut Vec<u8>, index: usize, number: u8, data: &[u8]) {
        let s = &self.servos[index];
        let error = number | if s.hw_error() != 0 { 0x80 } else { 0 };
        protocol::encode(
            &mut self.tx,
            s.config.id,
            Instruction::Status as u8,
            &[&[error], data],
        );
        out.extend_from_slice(&self.tx);
    }

    fn index_of(&self, id: u8) -> Option<usize> {
        self.servos.iter().position(|s| s.config.id == id)
    }

    fn handle(
        &mut self,
        id: u8,
        instruction: u8,
        p: &[u8],
        out: &mut Vec<u8>,
        events: &mut Vec<FakeEvent>,
    ) {
        let targets: Vec<usize> = if id == BROADCAST_ID {
            (0..self.servos.len()).collect()
        } else {
            self.index_of(id).into_iter().collect()
        };
        let u16_at = |i: usize| u16::from_le_bytes([p[i], p[i + 1]]);
        match Instruction::from_code(instruction) {
            Some(Instruction::Ping) => {
                for i in targets {
                    let model = MODEL_XM430_W350.to_le_bytes();
                    self.status(out, i, 0, &[model[0], model[1], FIRMWARE]);
                }
            }
            Some(Instruction::Read) if id != BROADCAST_ID => {
                for i in targets {
                    if p.len() != 4 {
                        self.status(out, i, 0x05, &[]);
                        continue;
                    }
                    let (a, n) = (u16_at(0) as usize, u16_at(2) as usize);
                    if a + n > 256 {
                        self.status(out, i, 0x07, &[]);
                        continue;
                    }
                    let data = self.servos[i].table;
                    self.status(out, i, 0, &data[a..a + n]);
                }
            }
            Some(Instruction::Write) => {
                for i in targets {
                    if p.len() < 3 {
                        self.status(out, i, 0x05, &[]);
                        continue;
                    }
                    let (a, data) = (u16_at(0), &p[2..]);
                    let e = self.servos[i].write_error(a, data);
                    if e == 0 {
                        self.servos[i].write(a, data, events);
                    }
                    if id != BROADCAST_ID {
                        self.status(out, i, e, &[]);
                    }
                }
            }
            Some(Instruction::Reboot) => {
                for i in targets {
                    let cfg = self.servos[i].config;
                    let was_on = self.servos[i].torque_on();
                    let position = self.servos[i].position;
                    let mut fresh = Servo::new(FakeServoConfig {
                        start_pulse: position.round() as i32,
                        ..cfg
                    });
                    // EEPROM survives a reboot.
                    fresh.table[..64].copy_from_slice(&self.servos[i].table[..64]);
                    self.servos[i] = fresh;
                    if was_on {
                        events.push(FakeEvent::Torque {
                            id: cfg.id,
                            on: false,
                        });
                    }
                    if id != BROADCAST_ID {
                        self.status(out, i, 0, &[]);
                    }
                }
            }
            Some(Instruction::SyncRead) if id == BROADCAST_ID && p.len() >= 4 => {
                let (a, n) = (u16_at(0) as usize, u16_at(2) as usize);
                for &sid in &p[4..] {
                    if let Some(i) = self.index_of(sid) {
                        if a + n > 256 {
                            self.status(out, i, 0x07, &[]);
                        } else {
                            let data = self.servos[i].table;
                            self.status(out, i, 0, &data[a..a + n]);
                        }
                    }
                }
            }
            Some(Instruction::SyncWrite) if id == BROADCAST_ID && p.len() >= 4 => {
                let (a, n) = (u16_at(0), u16_at(2) as usize);
                for chunk in p[4..].chunks_exact(n + 1) {
                    if let Some(i) = self.index_of(chunk[0])
                        && self.servos[i].write_error(a, &chunk[1..]) == 0
                    {
                        self.servos[i].write(a, &chunk[1..], events);
                    }
                }
            }
            _ => {
                if id != BROADCAST_ID {
                    for i in targets {
                        self.status(out, i, 0x02, &[]);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn bus(object: Option<i32>, overload: Option<u64>) -> FakeBus {
        FakeBus::new(
            &[FakeServoConfig {
                id: 1,
                start_pulse: 2048,
                object_pulse: object,
                overload_after_ms: overload,
            }],
            0,
        )
    }

    fn send(
        b: &mut FakeBus,
        id: u8,
        inst: Instruction,
        params: &[&[u8]],
        now: u64,
        ev: &mut Vec<FakeEvent>,
    ) -> Vec<u8> {
        let mut rx = Vec::new();
        protocol::encode(&mut rx, id, inst as u8, params);
        let mut out = Vec::new();
        b.receive(&mut rx, now, &mut out, ev);
        out
    }

    #[test]
    fn answers_the_manual_ping_with_an_xm430_status() {
        let mut b = bus(None, None);
        let out = send(&mut b, 1, Instruction::Ping, &[], 0, &mut Vec::new());
        let (s, _) = protocol::parse_status(&out).unwrap();
        assert_eq!(s.data(), &[0xFC, 0x03, FIRMWARE]); // 1020 = 0x03FC
    }

    #[test]
    fn a_finger_moves_to_its_goal_and_stops_on_an_object_at_its_goal_current() {
        let mut b = bus(Some(2500), None);
        let mut ev = Vec::new();
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::GOAL_CURRENT.to_le_bytes(), &100u16.to_le_bytes()],
            0,
            &mut ev,
        );
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::GOAL_POSITION.to_le_bytes(), &3000i32.to_le_bytes()],
            0,
            &mut ev,
        );
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::TORQUE_ENABLE.to_le_bytes(), &[1]],
            0,
            &mut ev,
        );
        assert_eq!(ev, [FakeEvent::Torque { id: 1, on: true }]);
        // 46 rev/min = 3140 pulses/s: 452 pulses to the object take 144 ms.
        b.advance(0, &mut ev);
        b.advance(50 * MS, &mut ev);
        let p = b.servos[0].position;
        assert!((p - (2048.0 + 157.0)).abs() < 1.0, "{p}");
        assert_eq!(b.servos[0].current, MOVING_CURRENT);
        for t in 6..30 {
            b.advance(t * 10 * MS, &mut ev);
        }
        assert_eq!(b.servos[0].position, 2500.0);
        assert_eq!(b.servos[0].current, 100);
    }

    #[test]
    fn the_bus_watchdog_trips_when_the_host_stops_talking() {
        let mut b = bus(None, None);
        let mut ev = Vec::new();
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::TORQUE_ENABLE.to_le_bytes(), &[1]],
            0,
            &mut ev,
        );
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::BUS_WATCHDOG.to_le_bytes(), &[5]],
            0,
            &mut ev,
        ); // 100 ms
        b.advance(100 * MS, &mut ev);
        assert!(!ev.contains(&FakeEvent::BusWatchdog { id: 1 }));
        b.advance(101 * MS, &mut ev);
        assert!(ev.contains(&FakeEvent::BusWatchdog { id: 1 }));
        // Goal writes now answer Data Range Error until the watchdog is cleared.
        let out = send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::GOAL_POSITION.to_le_bytes(), &0i32.to_le_bytes()],
            110 * MS,
            &mut ev,
        );
        assert_eq!(protocol::parse_status(&out).unwrap().0.error.number(), 0x04);
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::BUS_WATCHDOG.to_le_bytes(), &[0]],
            120 * MS,
            &mut ev,
        );
        let out = send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::GOAL_POSITION.to_le_bytes(), &0i32.to_le_bytes()],
            130 * MS,
            &mut ev,
        );
        assert_eq!(protocol::parse_status(&out).unwrap().0.error.number(), 0);
    }

    #[test]
    fn overload_after_the_current_is_held_at_its_limit() {
        let mut b = bus(Some(2100), Some(200));
        let mut ev = Vec::new();
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::GOAL_POSITION.to_le_bytes(), &3000i32.to_le_bytes()],
            0,
            &mut ev,
        );
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::TORQUE_ENABLE.to_le_bytes(), &[1]],
            0,
            &mut ev,
        );
        let mut t = 0;
        while !ev.contains(&FakeEvent::Overload { id: 1 }) && t < 1000 * MS {
            t += 10 * MS;
            b.advance(t, &mut ev);
        }
        // Blocked after ~17 ms of travel, then 200 ms at the limit.
        assert!((200 * MS..=240 * MS).contains(&t), "{t}");
        assert!(ev.contains(&FakeEvent::Torque { id: 1, on: false }));
        // The alert bit is in every status packet, and torque cannot be turned on again.
        let out = send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::TORQUE_ENABLE.to_le_bytes(), &[1]],
            t,
            &mut ev,
        );
        let e = protocol::parse_status(&out).unwrap().0.error;
        assert!(e.alert());
        assert_eq!(e.number(), 0x01);
    }

    #[test]
    fn eeprom_is_locked_while_torque_is_on() {
        let mut b = bus(None, None);
        let mut ev = Vec::new();
        let out = send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::OPERATING_MODE.to_le_bytes(), &[5]],
            0,
            &mut ev,
        );
        assert_eq!(protocol::parse_status(&out).unwrap().0.error.number(), 0);
        send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::TORQUE_ENABLE.to_le_bytes(), &[1]],
            0,
            &mut ev,
        );
        let out = send(
            &mut b,
            1,
            Instruction::Write,
            &[&ct::OPERATING_MODE.to_le_bytes(), &[3]],
            0,
            &mut ev,
        );
        assert_eq!(protocol::parse_status(&out).unwrap().0.error.number(), 0x07);
    }
}
