//! The cell's physics: servo, fingers, contact, friction, slip, rotation, damage, drop.
//!
//! Frames and units: x right (across the fingers), y depth, z up; millimetres, newtons,
//! kilograms, seconds; accelerations in mm/s² (a force in N is `m · a / 1000`).

use bytemuck::Zeroable;
use shm_types::{
    ActuatorState, ArmCommand, ArmCommandKind, ArmState, GripCommand, GripMode, SceneState, Stamp,
    WorldTruth,
};

use crate::arm::{Arm, V3};
use crate::config::{PullPulses, WorldConfig};
use crate::hand::{FingerGeometry, FingerPose, Side};
use crate::objects::{Damage, ObjectSpec};
use crate::rng::Stream;

mod pulser;
mod sensors;

pub use pulser::PullPulser;

/// Gravity, mm/s².
pub const G_MM_S2: f64 = 9810.0;
/// Kinetic over static friction.
pub const KINETIC_RATIO: f64 = 0.8;
/// Table friction coefficient (object on the table top).
pub const TABLE_FRICTION: f64 = 0.4;
/// Depth (y) of a finger pad, millimetres.
pub const PAD_DEPTH_MM: f64 = 20.0;
/// Clearance of the fingertips above the table at the grasp pose, millimetres.
pub const TIP_CLEARANCE_MM: f64 = 2.0;
/// Pad normal force below which a finger does not count as touching, newtons.
pub const CONTACT_N: f64 = 0.01;
/// Largest servo speed, radians per second.
pub const SERVO_MAX_SPEED: f64 = 6.0;
/// Force-mode gain: servo speed per newton of force error, rad/s per N.
pub const FORCE_GAIN: f64 = 1.5;
/// Speed of the fingers springing open with the torque off, rad/s.
pub const SPRING_OPEN_SPEED: f64 = 3.0;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Command {
    mode: GripMode,
    force_n: f64,
    speed: f64,
    position: f64,
    stamp: Stamp,
    seq: u64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Finger {
    q: f64,
    q_dot: f64,
    /// Servo command position (Close ramps it, Open sets it).
    q_cmd: f64,
    force_n: f64,
    theta1: f64,
    theta2: f64,
}

#[derive(Debug, Clone, PartialEq)]
struct Object {
    pos: V3,
    vel: V3,
    /// Rotation about the grasp axis x (turns the object in depth), rad.
    roll: f64,
    roll_rate: f64,
    /// Rotation in the image plane, rad (from pushes during the approach).
    pitch: f64,
    rest_width_mm: f64,
    stiffness: f64,
    stuck: bool,
    roll_stuck: bool,
    gripped: bool,
    ever_held: bool,
    dropped: bool,
    damaged: bool,
    crushed: bool,
    damage: f64,
    peak_force_n: f64,
    slip_path_mm: f64,
    slip_speed_mm_s: f64,
    /// Object displacement relative to the pads since the grip began (y, z), mm.
    rel: [f64; 2],
    /// Limits of `rel` before the pads lose the object: down, up, depth.
    limits: [f64; 3],
    /// COM relative to the grasp axis at the start of the grip (y, z), mm.
    lever0: [f64; 2],
    pushed_mm: f64,
}

/// The simulated cell: one hand, one object, one arm, on a virtual clock.
#[derive(Debug, Clone)]
pub struct World {
    cfg: WorldConfig,
    spec: ObjectSpec,
    object_id: u32,
    geo: FingerGeometry,
    arm: Arm,
    now_ns: u64,
    pending_ns: u64,
    substep_ns: u64,
    cmd: Command,
    fingers: [Finger; 2],
    poses: [FingerPose; 2],
    obj: Object,
    pad_z_prev: f64,
    /// Fingertip heights one substep ago (a tip coming down onto the object pushes it).
    tip_z_prev: [f64; 2],
    pull_n: f64,
    wet: bool,
    mu_scale: f64,
    table_z: f64,
    rng_tactile: Stream,
    rng_servo: Stream,
    tactel_gain: [f64; shm_types::MAX_TACTELS],
    start_x: f64,
}

impl World {
    /// A cell with `object` on the table, the arm at the pre-grasp pose above it and the hand
    /// open. `object_id` is what truth and scene report as the object's index; use
    /// [`World::with_id`] to set it.
    pub fn new(cfg: &WorldConfig, object: &ObjectSpec) -> World {
        World::with_id(cfg, object, 0)
    }

    /// As [`World::new`], naming the object's index in its library.
    pub fn with_id(cfg: &WorldConfig, object: &ObjectSpec, object_id: u32) -> World {
        let mut setup = Stream::new(cfg.seed, 0);
        let geo = FingerGeometry::default();
        let [w, _d, h] = object.size_mm;
        let place = |s: &mut Stream| s.normal() * cfg.noise.placement_mm;
        let pos = [place(&mut setup), place(&mut setup), h / 2.0];
        let mu_scale = (1.0 + cfg.noise.friction_spread * setup.normal()).clamp(0.7, 1.3);
        // Grasp pose: the pad's contact point at the object's mid-height, unless the tips would
        // touch the table (thin objects), then as low as the clearance allows.
        let s = geo.pad_at * geo.distal_mm;
        let pad_z = (h / 2.0).max((geo.distal_mm - s) + TIP_CLEARANCE_MM) + cfg.grasp_error.dz_mm;
        let palm_z = pad_z + geo.proximal_mm + s;
        let grasp = [cfg.grasp_error.dx_mm, cfg.grasp_error.dy_mm, palm_z];
        let arm = Arm::new(&cfg.arm, &cfg.disturbance, grasp)
            .with_tilt_error(cfg.grasp_error.tilt_deg.to_radians());
        let mut tactel_gain = [1.0; shm_types::MAX_TACTELS];
        let mut gains = Stream::new(cfg.seed, 3);
        for g in &mut tactel_gain {
            *g = 0.6 + 0.4 * gains.uniform();
        }
        let fingers = [Finger {
            q: geo.q_open,
            q_cmd: geo.q_open,
            theta1: geo.q_open,
            ..Finger::default()
        }; 2];
        let mut world = World {
            cfg: cfg.clone(),
            spec: object.clone(),
            object_id,
            geo,
            arm,
            now_ns: 0,
            pending_ns: 0,
            substep_ns: cfg.substep_ns(),
            cmd: Command {
                mode: GripMode::Stop,
                force_n: 0.0,
                speed: 0.0,
                position: geo.q_open,
                stamp: Stamp::default(),
                seq: 0,
            },
            fingers,
            poses: [geo.pose(Side::Left, [0.0, 0.0], 0.0, 0.0); 2],
            obj: Object {
                pos,
                vel: [0.0; 3],
                roll: 0.0,
                roll_rate: 0.0,
                pitch: 0.0,
                rest_width_mm: w,
                stiffness: object.stiffness_n_mm,
                stuck: false,
                roll_stuck: true,
                gripped: false,
                ever_held: false,
                dropped: false,
                damaged: false,
                crushed: false,
                damage: 0.0,
                peak_force_n: 0.0,
                slip_path_mm: 0.0,
                slip_speed_mm_s: 0.0,
                rel: [0.0; 2],
                limits: [0.0; 3],
                lever0: [0.0; 2],
                pushed_mm: 0.0,
            },
            pad_z_prev: 0.0,
            tip_z_prev: [f64::INFINITY; 2],
            pull_n: 0.0,
            wet: cfg.wet,
            mu_scale,
            table_z: 0.0,
            rng_tactile: Stream::new(cfg.seed, 1),
            rng_servo: Stream::new(cfg.seed, 2),
            tactel_gain,
            start_x: pos[0],
        };
        world.update_poses();
        world.pad_z_prev = world.pad_z();
        world
    }

    /// The object this cell holds.
    pub fn object(&self) -> &ObjectSpec {
        &self.spec
    }

    /// The config it was built from.
    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// The hand's geometry.
    pub fn geometry(&self) -> &FingerGeometry {
        &self.geo
    }

    /// Virtual time, nanoseconds since the cell was built.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// Applies a servo command (what the actuator's sim backend sends). Unknown modes and
    /// non-finite values are ignored, as a servo ignores a malformed packet; returns whether it
    /// was applied.
    pub fn apply_grip(&mut self, c: &GripCommand) -> bool {
        let Ok(mode) = GripMode::try_from(c.mode) else {
            return false;
        };
        if !(c.force_n.is_finite() && c.speed_rad_s.is_finite() && c.position_rad.is_finite()) {
            return false;
        }
        let force_n = f64::from(c.force_n).clamp(0.0, self.geo.max_force_n);
        let speed = f64::from(c.speed_rad_s).abs().min(SERVO_MAX_SPEED);
        let position = f64::from(c.position_rad).clamp(self.geo.q_open, self.geo.q_closed);
        for f in &mut self.fingers {
            match mode {
                GripMode::Close | GripMode::Force | GripMode::Hold | GripMode::Stop => {
                    f.q_cmd = f.q;
                }
                GripMode::Open => f.q_cmd = position,
                GripMode::ReleasePower => {}
            }
        }
        self.cmd = Command {
            mode,
            force_n,
            speed,
            position,
            stamp: c.stamp,
            seq: c.stamp.seq,
        };
        true
    }

    /// Applies an arm command; returns whether it was applied.
    pub fn apply_arm(&mut self, c: &ArmCommand) -> bool {
        // The cell localizes the object before each approach (paper 002's robot re-localized
        // it by vision): a Run of the approach aims the grasp pose, and its corrective offset,
        // at where the object lies now. Only a fingertip's push moves an object on the table,
        // so the first approach is the configured one.
        if c.kind == ArmCommandKind::Run.code() && c.segment == 0 && !self.obj.gripped {
            let mut c = *c;
            c.target[0] += (self.obj.pos[0] - self.start_x) as f32;
            return self.arm.apply(&c);
        }
        self.arm.apply(c)
    }

    /// An external pull on the object along the finger pads, downward, newtons (paper 001
    /// experiment 1a pulls the object until it is ejected). Stays until changed; 0 ends it.
    pub fn pull(&mut self, force_n: f64) {
        self.pull_n = if force_n.is_finite() {
            force_n.max(0.0)
        } else {
            0.0
        };
    }

    /// The static friction capacity of the grip now, μ × (F_left + F_right), newtons: the
    /// largest tangential load (weight, inertia, pull) the pads hold without slipping.
    pub fn static_friction_n(&self) -> f64 {
        self.mu() * (self.fingers[0].force_n + self.fingers[1].force_n)
    }

    /// The object's weight, newtons.
    pub fn weight_n(&self) -> f64 {
        self.mass() * G_MM_S2 / 1000.0
    }

    /// Wet or dry finger pads (paper 001 experiment 2b).
    pub fn set_wet(&mut self, wet: bool) {
        self.wet = wet;
    }

    /// Advances the virtual clock by `dt_ns`, in physics substeps of `1/physics_hz`; a
    /// remainder shorter than a substep is carried to the next call.
    pub fn advance(&mut self, dt_ns: u64) {
        self.pending_ns += dt_ns;
        while self.pending_ns >= self.substep_ns {
            self.pending_ns -= self.substep_ns;
            self.now_ns += self.substep_ns;
            self.substep(self.substep_ns as f64 * 1e-9);
        }
    }

    fn mu(&self) -> f64 {
        let f = self.spec.friction;
        self.mu_scale * if self.wet { f.wet } else { f.dry }
    }

    fn mass(&self) -> f64 {
        self.spec.mass_kg
    }

    fn palm(&self) -> [f64; 2] {
        let p = self.arm.reading().pos;
        [p[0], p[2]]
    }

    /// Present (deformed) height of the object and its projected height after roll.
    fn heights(&self) -> (f64, f64) {
        let [_, d, h] = self.spec.size_mm;
        let strain = self.strain();
        // A squeezed soft object swells in height (volume is roughly kept).
        let h_now = h * (1.0 + 0.4 * strain * self.spec.bulge_fraction());
        let proj = h_now * self.obj.roll.cos().abs() + d * self.obj.roll.sin().abs();
        (h_now, proj)
    }

    fn series_k(&self) -> f64 {
        1.0 / (1.0 / self.obj.stiffness + 1.0 / self.geo.pad_stiffness_n_mm)
    }

    /// Penetration of each finger into the object, mm.
    fn penetrations(&self) -> [f64; 2] {
        [
            self.fingers[0].force_n / self.obj.stiffness,
            self.fingers[1].force_n / self.obj.stiffness,
        ]
    }

    fn strain(&self) -> f64 {
        let p = self.penetrations();
        (p[0] + p[1]) / self.spec.size_mm[0]
    }

    fn pad_z(&self) -> f64 {
        0.5 * (self.poses[0].pad[1] + self.poses[1].pad[1])
    }

    /// Whether the pads are at the object's height and depth, so closing meets it.
    fn engaged(&self) -> bool {
        if self.obj.dropped {
            return false;
        }
        let (_, h) = self.heights();
        let pad_z = self.pad_z();
        let hand_y = self.arm.reading().pos[1];
        let half_pad = self.geo.pad_length_mm / 2.0;
        // The pads still overlap the object's height (the same condition as the drop limits);
        // with the wrist turned each pad must, as one lifted above the object closes on air.
        let pads_at_height = self
            .poses
            .iter()
            .all(|p| (p.pad[1] - self.obj.pos[2]).abs() <= h / 2.0 + half_pad);
        (pad_z - self.obj.pos[2]).abs() <= h / 2.0 + half_pad
            && pads_at_height
            && (self.obj.pos[1] - hand_y).abs() <= self.spec.size_mm[1] / 2.0 + PAD_DEPTH_MM / 2.0
    }

    fn contact_angles(&self, x_obj: f64) -> [Option<f64>; 2] {
        let a = self.obj.rest_width_mm / 2.0;
        let palm_x = self.grip_palm_x();
        [
            self.geo.contact_angle(Side::Left, palm_x, x_obj - a),
            self.geo.contact_angle(Side::Right, palm_x, x_obj + a),
        ]
    }

    fn finger_force(&self, _finger: usize, q: f64, theta1c: Option<f64>) -> f64 {
        match theta1c {
            Some(t) if self.cmd.mode != GripMode::ReleasePower => {
                self.geo.force_for_travel(q - t, self.series_k(), t)
            }
            _ => 0.0,
        }
    }

    fn substep(&mut self, dt: f64) {
        self.arm.step(dt);
        let arm = self.arm.reading();
        let m = self.mass();
        let engaged = self.engaged();
        let mut angles = if engaged {
            self.contact_angles(self.obj.pos[0])
        } else {
            [None, None]
        };

        // Servo per finger (both get the same command).
        for (i, &angle) in angles.iter().enumerate() {
            let f = self.fingers[i];
            let mut q = f.q;
            let mut q_cmd = f.q_cmd;
            let limit = match self.cmd.mode {
                GripMode::Close if self.cmd.force_n > 0.0 => self.cmd.force_n,
                _ => self.geo.max_force_n,
            };
            match self.cmd.mode {
                GripMode::Close => {
                    q_cmd = (q_cmd + self.cmd.speed * dt).min(self.geo.q_closed);
                    q += (q_cmd - q).clamp(-SERVO_MAX_SPEED * dt, SERVO_MAX_SPEED * dt);
                }
                GripMode::Force => {
                    // One regulator on the mean pad force drives both fingers alike, so an
                    // inertial load shifts the object between them instead of making two
                    // force loops chase it.
                    let mean = 0.5 * (self.fingers[0].force_n + self.fingers[1].force_n);
                    let err = self.cmd.force_n - mean;
                    q += (FORCE_GAIN * err).clamp(-SERVO_MAX_SPEED, SERVO_MAX_SPEED) * dt;
                    q_cmd = q;
                }
                GripMode::Open => {
                    let v = if self.cmd.speed > 0.0 {
                        self.cmd.speed
                    } else {
                        2.0
                    };
                    q += (q_cmd - q).clamp(-v * dt, v * dt);
                }
                GripMode::Hold | GripMode::Stop => {
                    q += (q_cmd - q).clamp(-SERVO_MAX_SPEED * dt, SERVO_MAX_SPEED * dt);
                }
                GripMode::ReleasePower => {
                    q = (q - SPRING_OPEN_SPEED * dt).max(self.geo.q_open);
                    q_cmd = q;
                }
            }
            q = q.clamp(self.geo.q_open, self.geo.q_closed);
            if let Some(t) = angle
                && self.cmd.mode != GripMode::ReleasePower
                && self.finger_force(i, q, Some(t)) > limit
            {
                // The current limit stalls the servo at the force limit.
                q = q
                    .min(t + self.geo.travel_for_force(limit, self.series_k(), t))
                    .max(f.q.min(q));
            }
            self.fingers[i].q_dot = (q - f.q) / dt;
            self.fingers[i].q = q;
            self.fingers[i].q_cmd = q_cmd;
        }

        // Object x: forces balance between the fingers (inertia when held, table friction
        // when on the table).
        let on_table = self.obj.pos[2] - self.heights().1 / 2.0 <= self.table_z + 0.05;
        if engaged {
            for _ in 0..6 {
                let f = [
                    self.finger_force(0, self.fingers[0].q, angles[0]),
                    self.finger_force(1, self.fingers[1].q, angles[1]),
                ];
                let k = [
                    self.force_slope(0, angles[0]),
                    self.force_slope(1, angles[1]),
                ];
                let residual = f[0] - f[1] - m * arm.acc[0] / 1000.0;
                let band = if on_table {
                    TABLE_FRICTION * m * G_MM_S2 / 1000.0
                } else {
                    0.0
                };
                let r = if residual > band {
                    residual - band
                } else if residual < -band {
                    residual + band
                } else {
                    0.0
                };
                let slope = k[0] + k[1];
                if r == 0.0 || slope <= 0.0 {
                    break;
                }
                // Damped: a finger losing contact mid-iteration must not fling the object.
                self.obj.pos[0] += (r / slope).clamp(-0.5, 0.5);
                angles = self.contact_angles(self.obj.pos[0]);
            }
        }
        for (i, angle) in angles.iter().enumerate() {
            let force = self.finger_force(i, self.fingers[i].q, *angle);
            let f = &mut self.fingers[i];
            f.force_n = force;
            match angle {
                Some(t) if force > 0.0 => {
                    let (t1, t2) = self.geo.joints_in_contact(f.q, force, *t);
                    f.theta1 = t1;
                    f.theta2 = t2;
                }
                _ => {
                    f.theta1 = f.q;
                    f.theta2 = 0.0;
                }
            }
        }
        self.update_poses();
        self.damage_step();
        self.approach_collisions();
        self.vertical_step(dt, &arm, on_table);
    }

    /// dF/dx of finger `i` for a shift of the object toward it, N/mm.
    fn force_slope(&self, i: usize, theta1c: Option<f64>) -> f64 {
        let Some(t) = theta1c else { return 0.0 };
        if self.fingers[i].q <= t {
            return 0.0;
        }
        let f = self.finger_force(i, self.fingers[i].q, Some(t));
        let eps = 1e-3;
        let dq_df = (self.geo.travel_for_force(f + eps, self.series_k(), t)
            - self.geo.travel_for_force(f, self.series_k(), t))
            / eps;
        let (a1, _) = self.geo.moment_arms(t);
        1.0 / (dq_df * a1)
    }

    /// Palm x of the untilted hand that squeezes like the tilted one: the grip model is
    /// planar along x, so a wrist rotation θ about y acts as a shift of the pads' midpoint by
    /// −(palm − pad height)·sin θ (the pads close on the object along the tilted axis; the
    /// object's width along it is taken as its width).
    fn grip_palm_x(&self) -> f64 {
        let [x, z] = self.palm();
        let tilt = self.arm.reading().tilt;
        if tilt == 0.0 {
            return x;
        }
        let untilted = self.geo.pose(
            Side::Left,
            [x, z],
            self.fingers[0].theta1,
            self.fingers[0].theta2,
        );
        x - (z - untilted.pad[1]) * tilt.sin()
    }

    fn update_poses(&mut self) {
        let palm = self.palm();
        let tilt = self.arm.reading().tilt;
        self.poses = [
            self.geo.pose(
                Side::Left,
                palm,
                self.fingers[0].theta1,
                self.fingers[0].theta2,
            ),
            self.geo.pose(
                Side::Right,
                palm,
                self.fingers[1].theta1,
                self.fingers[1].theta2,
            ),
        ];
        if tilt != 0.0 {
            // The wrist turns the whole hand about the palm centre (right-hand rule about +y:
            // x' = x cos θ + z sin θ, z' = −x sin θ + z cos θ, relative to the palm).
            let (s, c) = tilt.sin_cos();
            let turn = |p: [f64; 2]| {
                let (dx, dz) = (p[0] - palm[0], p[1] - palm[1]);
                [palm[0] + dx * c + dz * s, palm[1] - dx * s + dz * c]
            };
            for pose in &mut self.poses {
                pose.base = turn(pose.base);
                pose.joint = turn(pose.joint);
                pose.tip = turn(pose.tip);
                pose.pad = turn(pose.pad);
            }
        }
    }

    fn damage_step(&mut self) {
        let fl = self.fingers[0].force_n;
        let fr = self.fingers[1].force_n;
        self.obj.peak_force_n = self.obj.peak_force_n.max(fl + fr);
        match self.spec.damage {
            Damage::Soft { strain } => {
                self.obj.damage = self.obj.damage.max(self.strain() / strain);
                if self.obj.damage >= 1.0 {
                    self.obj.damaged = true;
                }
            }
            Damage::Brittle { break_force_n } => {
                self.obj.damage = self.obj.damage.max(fl.max(fr) / break_force_n);
                if self.obj.damage >= 1.0 && !self.obj.crushed {
                    self.obj.damaged = true;
                    self.obj.crushed = true;
                    // The broken object gives way: it loses most of its stiffness and width.
                    self.obj.stiffness *= 0.1;
                    self.obj.rest_width_mm *= 0.8;
                }
            }
            Damage::Rigid => {}
        }
    }

    /// Paper 002: during the approach a fingertip that comes down on the object pushes it
    /// sideways (the object slides away from the finger on the table).
    fn approach_collisions(&mut self) {
        if self.obj.gripped || self.obj.dropped {
            return;
        }
        let a = self.obj.rest_width_mm / 2.0;
        let top = self.obj.pos[2] + self.heights().1 / 2.0;
        let half_w = self.geo.width_mm / 2.0;
        let poses = self.poses;
        for (i, p) in poses.iter().enumerate() {
            let tip = p.tip;
            let above_before = self.tip_z_prev[i] >= top;
            self.tip_z_prev[i] = tip[1];
            let x = self.obj.pos[0];
            if above_before
                && tip[1] < top
                && tip[1] > self.obj.pos[2] - self.heights().1 / 2.0
                && tip[0] + half_w > x - a
                && tip[0] - half_w < x + a
            {
                let target = if tip[0] < x {
                    tip[0] + half_w + a
                } else {
                    tip[0] - half_w - a
                };
                self.obj.pushed_mm += (target - x).abs();
                self.obj.pitch = (self.obj.pitch + 0.002 * (target - x)).clamp(-0.3, 0.3);
                self.obj.pos[0] = target;
            }
        }
    }

    fn vertical_step(&mut self, dt: f64, arm: &crate::arm::ArmReading, on_table: bool) {
        let m = self.mass();
        let (_, h_proj) = self.heights();
        let pad_z = self.pad_z();
        let v_pad = [arm.vel[1], (pad_z - self.pad_z_prev) / dt];
        self.pad_z_prev = pad_z;
        let a_pad = [arm.acc[1], arm.acc[2]];
        let n_total = self.fingers[0].force_n + self.fingers[1].force_n;
        let gripping = !self.obj.dropped
            && self.fingers[0].force_n > CONTACT_N
            && self.fingers[1].force_n > CONTACT_N;
        if gripping && !self.obj.gripped {
            // The grip begins: remember how far the object may slide before the pads lose it.
            let half_pad = self.geo.pad_length_mm / 2.0;
            let z = self.obj.pos[2];
            self.obj.limits = [
                (z + h_proj / 2.0) - (pad_z - half_pad),
                (pad_z + half_pad) - (z - h_proj / 2.0),
                self.spec.size_mm[1] / 2.0 + PAD_DEPTH_MM / 2.0,
            ];
            self.obj.rel = [0.0; 2];
            self.obj.stuck = true;
            self.obj.roll_stuck = true;
            self.obj.vel[1] = v_pad[0];
            self.obj.vel[2] = v_pad[1].max(0.0);
            let c = self.spec.com_offset_mm;
            self.obj.lever0 = [c[1] + self.obj.pos[1] - arm.pos[1], c[2] + z - pad_z];
        }
        self.obj.gripped = gripping;
        // Forces on the object other than friction and table, N: gravity and the pull.
        let f_ext = [0.0, -m * G_MM_S2 / 1000.0 - self.pull_n];
        let mut v = [self.obj.vel[1], self.obj.vel[2]];
        if gripping {
            let mu = self.mu();
            let cap_s = mu * n_total;
            let cap_k = KINETIC_RATIO * cap_s;
            if self.obj.stuck {
                let req = [
                    m * a_pad[0] / 1000.0 - f_ext[0],
                    m * a_pad[1] / 1000.0 - f_ext[1],
                ];
                let need = req[0].hypot(req[1]);
                // On the table with the pads not lifting, the table carries the weight.
                let table_carries = on_table && v_pad[1] <= 0.0 && req[1] > 0.0;
                if need <= cap_s || table_carries {
                    v = v_pad;
                } else {
                    self.obj.stuck = false;
                }
            }
            if !self.obj.stuck {
                let rel = [v[0] - v_pad[0], v[1] - v_pad[1]];
                let speed = rel[0].hypot(rel[1]);
                let dir = if speed > 1e-9 {
                    [rel[0] / speed, rel[1] / speed]
                } else {
                    let d = [
                        f_ext[0] * 1000.0 / m - a_pad[0],
                        f_ext[1] * 1000.0 / m - a_pad[1],
                    ];
                    let n = d[0].hypot(d[1]).max(1e-12);
                    [d[0] / n, d[1] / n]
                };
                let acc = [
                    (f_ext[0] - cap_k * dir[0]) * 1000.0 / m,
                    (f_ext[1] - cap_k * dir[1]) * 1000.0 / m,
                ];
                v = [v[0] + acc[0] * dt, v[1] + acc[1] * dt];
                let rel_new = [v[0] - v_pad[0], v[1] - v_pad[1]];
                if speed > 1e-9 && rel_new[0] * rel[0] + rel_new[1] * rel[1] <= 0.0 {
                    v = v_pad;
                    self.obj.stuck = true;
                }
            }
        } else {
            v = [
                if on_table { 0.0 } else { v[0] },
                v[1] + f_ext[1] * 1000.0 / m * dt,
            ];
            if self.pull_n > 0.0 && on_table {
                v[1] = v[1].max(0.0);
            }
        }
        let mut z = self.obj.pos[2] + v[1] * dt;
        let rest = self.table_z + h_proj / 2.0;
        if z < rest {
            z = rest;
            v[1] = v[1].max(0.0);
        }
        let dz = z - self.obj.pos[2];
        let dy = v[0] * dt;
        self.obj.pos[2] = z;
        self.obj.pos[1] += dy;
        self.obj.vel = [0.0, v[0], v[1]];
        if gripping {
            let rel_step = [dy - v_pad[0] * dt, dz - v_pad[1] * dt];
            self.obj.rel[0] += rel_step[0];
            self.obj.rel[1] += rel_step[1];
            let step_len = rel_step[0].hypot(rel_step[1]);
            self.obj.slip_path_mm += step_len;
            self.obj.slip_speed_mm_s = step_len / dt;
            let lifted = z - h_proj / 2.0 > self.table_z + 0.5;
            if lifted {
                self.obj.ever_held = true;
            }
            self.roll_step(dt, arm, n_total, lifted);
            let [down, up, depth] = self.obj.limits;
            if self.obj.rel[1] < -down || self.obj.rel[1] > up || self.obj.rel[0].abs() > depth {
                self.drop_object();
            }
        } else {
            self.obj.slip_speed_mm_s = 0.0;
            self.obj.roll_rate = 0.0;
            let lifted = z - h_proj / 2.0 > self.table_z + 3.0;
            if self.obj.ever_held && lifted && !self.obj.dropped {
                self.drop_object();
            }
        }
    }

    fn drop_object(&mut self) {
        self.obj.dropped = true;
        self.obj.gripped = false;
        self.obj.stuck = false;
        for f in &mut self.fingers {
            f.force_n = 0.0;
        }
    }

    /// Rotation about the grasp axis from an off-centre load (COM offset in depth) and from
    /// depth accelerations acting on a COM below or above the axis, against torsional friction.
    fn roll_step(&mut self, dt: f64, arm: &crate::arm::ArmReading, n_total: f64, lifted: bool) {
        if !lifted {
            self.obj.roll_rate = 0.0;
            return;
        }
        let m = self.mass();
        let (c, s) = (self.obj.roll.cos(), self.obj.roll.sin());
        let [ly, lz] = self.obj.lever0;
        let r = [ly * c - lz * s, ly * s + lz * c];
        // Effective gravity in the hand frame, N.
        let f = [
            -m * arm.acc[1] / 1000.0,
            -m * (G_MM_S2 + arm.acc[2]) / 1000.0,
        ];
        let torque = r[0] * f[1] - r[1] * f[0];
        let [_, d, h] = self.spec.size_mm;
        let inertia = m * (d * d + h * h) / 12.0 + m * (r[0] * r[0] + r[1] * r[1]);
        let cap_s = self.mu() * n_total * self.spec.patch_mm;
        let cap_k = KINETIC_RATIO * cap_s;
        if self.obj.roll_stuck {
            if torque.abs() <= cap_s {
                self.obj.roll_rate = 0.0;
                return;
            }
            self.obj.roll_stuck = false;
        }
        let w = self.obj.roll_rate;
        let fric = if w.abs() > 1e-9 {
            -cap_k * w.signum()
        } else {
            -cap_k * torque.signum()
        };
        let w_new = w + (torque + fric) * 1000.0 / inertia * dt;
        if w.abs() > 1e-9 && w_new * w <= 0.0 {
            self.obj.roll_rate = 0.0;
            self.obj.roll_stuck = true;
        } else {
            self.obj.roll_rate = w_new;
            self.obj.roll += w_new * dt;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::{builtin, find};

    pub(crate) fn spec(name: &str) -> ObjectSpec {
        find(&builtin(), name).unwrap().1.clone()
    }

    pub(crate) fn quiet() -> WorldConfig {
        let mut c = WorldConfig::default();
        c.noise.friction_spread = 0.0;
        c.noise.placement_mm = 0.0;
        c
    }

    pub(crate) fn grip(mode: GripMode, force_n: f64, speed: f64) -> GripCommand {
        let mut c = GripCommand::zeroed();
        c.mode = mode.code();
        c.force_n = force_n as f32;
        c.speed_rad_s = speed as f32;
        c.position_rad = -0.3;
        c
    }

    pub(crate) fn arm(
        kind: ArmCommandKind,
        segment: u32,
        target: [f64; 3],
        speed: f64,
    ) -> ArmCommand {
        let mut c = ArmCommand::zeroed();
        c.kind = kind.code();
        c.segment = segment;
        c.target = [
            target[0] as f32,
            target[1] as f32,
            target[2] as f32,
            0.0,
            0.0,
            0.0,
        ];
        c.speed_mm_s = speed as f32;
        c
    }

    /// Approach, close in force mode at `force_n`, settle; returns the world at P0.
    pub(crate) fn grasp(cfg: &WorldConfig, name: &str, force_n: f64) -> World {
        let mut w = World::new(cfg, &spec(name));
        w.apply_arm(&arm(ArmCommandKind::Run, 0, [0.0; 3], 0.0));
        w.advance(3_000_000_000);
        w.apply_grip(&grip(GripMode::Force, force_n, 0.0));
        w.advance(1_500_000_000);
        w
    }

    /// Lifts the grasped object by `dz` mm slowly (approach speed and acceleration).
    pub(crate) fn lift(w: &mut World, dz: f64) {
        let p = w.arm_state().pose;
        w.apply_arm(&arm(
            ArmCommandKind::MoveTo,
            0,
            [f64::from(p[0]), f64::from(p[1]), f64::from(p[2]) + dz],
            40.0,
        ));
        w.advance(3_000_000_000);
    }

    #[test]
    fn an_approach_after_a_push_aims_at_where_the_object_lies_now() {
        // The wrist turned 25°: the lowered right fingertip lands on the egg and shoves it. The
        // next Run of the approach (offset 0) aims the grasp pose at the egg's new x.
        let mut cfg = quiet();
        cfg.grasp_error.dx_mm = -25.0;
        cfg.grasp_error.tilt_deg = 25.0;
        let mut w = World::new(&cfg, &spec("boiled_egg_a"));
        w.apply_arm(&arm(ArmCommandKind::Run, 0, [0.0; 3], 0.0));
        w.advance(3_000_000_000);
        let pushed = w.pushed_mm();
        assert!(pushed > 1.0, "no push: {pushed} mm");
        let moved = w.truth().object_pose[0];
        w.apply_arm(&arm(ArmCommandKind::Retreat, 0, [40.0, 0.0, 0.0], 0.0));
        w.advance(2_000_000_000);
        w.apply_arm(&arm(ArmCommandKind::Run, 0, [0.0; 3], 0.0));
        w.advance(3_000_000_000);
        let palm_x = w.arm_state().pose[0];
        assert!(
            (palm_x - (-25.0 + moved)).abs() < 1.0,
            "palm at {palm_x} mm, object moved to {moved} mm"
        );
    }

    #[test]
    fn a_wrist_rotation_about_y_lifts_the_left_tip_and_the_grip_acts_at_the_pads_midpoint() {
        // Run of the approach with ry = 25°: reached during the approach (1 rad/s), the left
        // (−x) fingertip ends higher and further out than the right one, and the grip model
        // squeezes as an untilted hand at the pads' midpoint.
        let mut w = World::new(&quiet(), &spec("rigid_ball"));
        let mut c = arm(ArmCommandKind::Run, 0, [0.0; 3], 0.0);
        let ry = 25f32.to_radians();
        c.target[4] = ry;
        w.apply_arm(&c);
        w.advance(3_000_000_000);
        let [l, r] = w.finger_poses();
        let palm = w.palm();
        assert!(
            l.tip[1] > r.tip[1] + 10.0,
            "left tip {:?}, right {:?}",
            l.tip,
            r.tip
        );
        assert!(
            palm[0] - l.tip[0] > r.tip[0] - palm[0],
            "left tip {:?}, right {:?}, palm {palm:?}",
            l.tip,
            r.tip
        );
        let untilted = grasp(&quiet(), "rigid_ball", 3.0);
        let [ul, _] = untilted.finger_poses();
        assert!(
            (ul.tip[1] - l.tip[1]).abs() > 5.0,
            "the tilt changed nothing"
        );
        // Pads' midpoint shifted left of the palm: the grip acts there.
        assert!(
            w.grip_palm_x() < palm[0] - 5.0,
            "{} vs {}",
            w.grip_palm_x(),
            palm[0]
        );
    }

    #[test]
    fn force_mode_reaches_the_commanded_force_on_both_fingers() {
        let w = grasp(&quiet(), "rigid_ball", 3.0);
        let t = w.truth();
        assert!(
            (f64::from(t.force_n[0]) - 3.0).abs() < 0.05
                && (f64::from(t.force_n[1]) - 3.0).abs() < 0.05,
            "{:?}",
            t.force_n
        );
        assert!(
            t.flags & WorldTruth::CONTACT_LEFT != 0 && t.flags & WorldTruth::CONTACT_RIGHT != 0
        );
    }

    #[test]
    fn close_stalls_at_the_current_limit() {
        let mut w = World::new(&quiet(), &spec("rigid_ball"));
        w.apply_arm(&arm(ArmCommandKind::Run, 0, [0.0; 3], 0.0));
        w.advance(3_000_000_000);
        w.apply_grip(&grip(GripMode::Close, 4.0, 1.0));
        w.advance(2_000_000_000);
        let t = w.truth();
        assert!(
            (f64::from(t.force_n[0]) - 4.0).abs() < 0.05,
            "{:?}",
            t.force_n
        );
        assert!(w.hand_state().velocity_rad_s.abs() < 1e-3);
    }

    #[test]
    fn friction_threshold_against_a_pull() {
        // Rigid ball, μ = 0.4, m = 0.12 kg, F = 3 N per finger: friction holds
        // μ·2F = 2.4 N; weight m g = 1.1772 N, so the pull at the threshold is 1.2228 N.
        let mut held = grasp(&quiet(), "rigid_ball", 3.0);
        lift(&mut held, 30.0);
        assert!(held.held());
        let mut slips = held.clone();
        let before = held.truth().slip_mm;
        held.pull(1.15);
        held.advance(1_000_000_000);
        assert!(
            held.truth().slip_mm - before < 0.01,
            "slipped {} mm below the threshold",
            held.truth().slip_mm - before
        );
        assert!(held.held());
        slips.pull(1.30);
        slips.advance(1_000_000_000);
        let t = slips.truth();
        assert!(
            t.slip_mm - before > 5.0,
            "slip {} mm above the threshold",
            t.slip_mm
        );
    }

    #[test]
    fn each_pull_pulse_slips_at_the_grip_it_finds_and_none_starts_above_max_grip() {
        // Rigid ball held at 3 N per finger: μ 0.4 × 6 N = 2.4 N static capacity, weight
        // 0.12 kg × 9.81 = 1.1772 N. Pulse 0 (overload 1.1) pulls 1.1 × 2.4 − 1.1772 = 1.4628 N:
        // load 2.64 N > 2.4 N, so it slips. At 5 N per finger (above max_grip_n = 4 N) the next
        // pulse is skipped.
        let mut w = grasp(&quiet(), "rigid_ball", 3.0);
        lift(&mut w, 30.0);
        assert!(w.held());
        assert!(
            (w.static_friction_n() - 2.4).abs() < 0.02,
            "{}",
            w.static_friction_n()
        );
        let cfg = PullPulses {
            overload: 1.1,
            on_ms: 40.0,
            period_ms: 300.0,
            delay_ms: 0.0,
            max_grip_n: Some(4.0),
        };
        let mut pulser = PullPulser::new(&cfg);
        let before = w.truth().slip_mm;
        let pull = pulser.step(&mut w);
        let expected = 1.1 * w.static_friction_n() - w.weight_n();
        assert!(
            (pull - expected).abs() < 1e-9 && (pull - 1.4628).abs() < 0.03,
            "pull {pull}"
        );
        for _ in 0..40 {
            w.advance(1_000_000);
            pulser.step(&mut w);
        }
        assert_eq!(w.pull_n, 0.0, "the pulse ended after 40 ms");
        assert!(
            w.truth().slip_mm - before > 0.5,
            "slipped {} mm",
            w.truth().slip_mm - before
        );
        assert!(w.held(), "a 40 ms pulse does not throw the ball out");
        w.apply_grip(&grip(GripMode::Force, 5.0, 0.0));
        for _ in 0..300 {
            w.advance(1_000_000);
            pulser.step(&mut w);
            assert_eq!(w.pull_n, 0.0, "no pulse above max_grip_n");
        }
        assert_eq!(pulser.counts(), (1, 1));
    }

    #[test]
    fn the_object_drops_when_it_slides_off_the_pads() {
        let mut w = grasp(&quiet(), "rigid_ball", 3.0);
        lift(&mut w, 60.0);
        // The ball (65 mm) is gripped at mid-height with an 18 mm pad: it can slide
        // 32.5 + 9 = 41.5 mm down before its top passes the pad's lower edge.
        let limit = w.obj.limits[0];
        // The pad meets the ball 2.5 mm above its equator (θ1c ≈ 0.16 rad lifts the pad by
        // (L1 + s L2)(1 − cos θ1c) + (w/2) sin θ1c), so the margin is about 39 mm.
        assert!((38.0..42.0).contains(&limit), "limit {limit}");
        w.pull(3.0);
        let mut dropped_at = None;
        for _ in 0..2000 {
            w.advance(1_000_000);
            if w.truth().flags & WorldTruth::DROPPED != 0 {
                dropped_at = Some(-w.obj.rel[1]);
                break;
            }
            assert!(-w.obj.rel[1] <= limit + 1e-6);
        }
        let at = dropped_at.expect("the ball never dropped");
        assert!(
            at > limit && at < limit + 2.0,
            "dropped after sliding {at} mm"
        );
        w.advance(1_000_000_000);
        let t = w.truth();
        assert_eq!(t.force_n, [0.0, 0.0]);
        assert!(
            (f64::from(t.object_pose[2]) - 32.5).abs() < 1.0,
            "the ball lies on the table: z {}",
            t.object_pose[2]
        );
    }

    #[test]
    fn brittle_chip_breaks_at_its_break_force_only() {
        // Break force 2.5 N per finger.
        let ok = grasp(&quiet(), "potato_chip", 2.2);
        let t = ok.truth();
        assert_eq!(t.flags & WorldTruth::CRUSHED, 0);
        assert!(
            (f64::from(t.damage) - 2.2 / 2.5).abs() < 0.02,
            "damage {}",
            t.damage
        );
        let broken = grasp(&quiet(), "potato_chip", 3.0);
        assert_ne!(broken.truth().flags & WorldTruth::CRUSHED, 0);
        assert_ne!(broken.truth().flags & WorldTruth::DAMAGED, 0);
    }

    #[test]
    fn soft_tofu_is_damaged_at_its_strain() {
        // Tofu A: k = 0.6 N/mm, width 50 mm, damage strain 0.15. At 2 N per finger each side
        // sinks 2/0.6 = 3.333 mm, strain 6.667/50 = 0.1333, damage 0.1333/0.15 = 0.889.
        let ok = grasp(&quiet(), "tofu_a", 2.0);
        let t = ok.truth();
        assert_eq!(t.flags & WorldTruth::DAMAGED, 0);
        assert!(
            (f64::from(t.damage) - 0.889).abs() < 0.02,
            "damage {}",
            t.damage
        );
        let bad = grasp(&quiet(), "tofu_a", 2.6);
        assert_ne!(bad.truth().flags & WorldTruth::DAMAGED, 0);
        assert_eq!(
            bad.truth().flags & WorldTruth::CRUSHED,
            0,
            "soft damage is not a brittle break"
        );
    }

    #[test]
    fn passive_joint_turns_after_contact_and_the_object_rises() {
        let cfg = quiet();
        let light = grasp(&cfg, "rigid_ball", 0.5);
        let z0 = light.truth().object_pose[2];
        assert_eq!(
            light.truth().joints_rad[1],
            0.0,
            "below the preload the distal joint stays at its stop"
        );
        let tip0 = light.finger_poses()[0].tip[1];
        let firm = grasp(&cfg, "rigid_ball", 12.0);
        let t = firm.truth();
        assert!(
            t.joints_rad[1] > 0.3 && t.joints_rad[3] > 0.3,
            "distal joints {:?}",
            t.joints_rad
        );
        assert!(
            firm.finger_poses()[0].tip[1] > tip0 + 1.5,
            "fingertip rose from {tip0} to {}",
            firm.finger_poses()[0].tip[1]
        );
        assert!(
            t.object_pose[2] > z0 + 0.5,
            "object centre rose from {z0} to {}",
            t.object_pose[2]
        );
    }

    fn truth_sequence(seed: u64) -> Vec<WorldTruth> {
        let cfg = WorldConfig {
            seed,
            ..WorldConfig::default()
        };
        let mut w = World::new(&cfg, &spec("raw_egg_a"));
        let mut policy = crate::baseline::ConstantForce::low();
        let mut out = Vec::new();
        for _ in 0..600 {
            let (g, a) = policy.step(&w.hand_state(), &w.arm_state(), w.now_ns());
            if let Some(g) = g {
                w.apply_grip(&g);
            }
            if let Some(a) = a {
                w.apply_arm(&a);
            }
            w.advance(10_000_000);
            out.push(w.truth());
        }
        out
    }

    #[test]
    fn same_seed_same_truth_other_seed_other_truth() {
        let a = truth_sequence(5);
        let b = truth_sequence(5);
        let c = truth_sequence(6);
        assert!(a == b, "same seed gave different truth");
        assert!(a != c, "different seeds gave identical truth");
    }

    #[test]
    fn the_tactile_slip_signal_is_correlated_and_rest_noise_is_not() {
        // Derivatives of the two tactels (one per finger) over 100 Hz samples: during slip
        // the common vibration dominates; at rest only independent noise remains.
        let correlation = |w: &mut World| {
            let mut prev = [0.0f32; 2];
            let mut d = Vec::new();
            let mut buf = [0.0f32; 2];
            for k in 0..60 {
                w.advance(10_000_000);
                w.tactile(&mut buf);
                if k > 0 {
                    d.push([f64::from(buf[0] - prev[0]), f64::from(buf[1] - prev[1])]);
                }
                prev = buf;
            }
            let n = d.len() as f64;
            let m0 = d.iter().map(|x| x[0]).sum::<f64>() / n;
            let m1 = d.iter().map(|x| x[1]).sum::<f64>() / n;
            let cov = d.iter().map(|x| (x[0] - m0) * (x[1] - m1)).sum::<f64>();
            let v0 = d.iter().map(|x| (x[0] - m0).powi(2)).sum::<f64>();
            let v1 = d.iter().map(|x| (x[1] - m1).powi(2)).sum::<f64>();
            cov / (v0 * v1).sqrt()
        };
        let mut rest = grasp(&quiet(), "rigid_ball", 3.0);
        lift(&mut rest, 30.0);
        let mut slipping = rest.clone();
        let c_rest = correlation(&mut rest);
        // A pull just above the threshold: slow sliding, no ejection within the window.
        slipping.pull(1.2228 + 0.5);
        slipping.advance(20_000_000);
        let c_slip = correlation(&mut slipping);
        assert!(c_rest.abs() < 0.4, "rest correlation {c_rest}");
        assert!(c_slip > 0.6, "slip correlation {c_slip}");
    }
}
