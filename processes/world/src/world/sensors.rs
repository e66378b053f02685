//! What the cell lets its processes see of it: the ground truth, the servo's and the arm's
//! states, the tactels' forces and the camera's scene. The physics is the parent module's.

use super::*;

impl World {
    /// Ground truth now.
    pub fn truth(&self) -> WorldTruth {
        let mut t = WorldTruth::zeroed();
        t.stamp = Stamp::captured_at(self.now_ns);
        let f = [self.fingers[0].force_n, self.fingers[1].force_n];
        let mut flags = 0;
        if f[0] > CONTACT_N {
            flags |= WorldTruth::CONTACT_LEFT;
        }
        if f[1] > CONTACT_N {
            flags |= WorldTruth::CONTACT_RIGHT;
        }
        if self.held() {
            flags |= WorldTruth::HELD;
        }
        if self.obj.damaged {
            flags |= WorldTruth::DAMAGED;
        }
        if self.obj.crushed {
            flags |= WorldTruth::CRUSHED;
        }
        if self.obj.dropped {
            flags |= WorldTruth::DROPPED;
        }
        t.flags = flags;
        t.object_id = self.object_id;
        t.force_n = [f[0] as f32, f[1] as f32];
        t.peak_force_n = self.obj.peak_force_n as f32;
        t.slip_mm = self.obj.slip_path_mm as f32;
        t.slip_speed_mm_s = self.obj.slip_speed_mm_s as f32;
        t.rotation_rad = self.obj.roll as f32;
        t.damage = self.obj.damage as f32;
        let p = self.obj.pos;
        t.object_pose = [
            p[0] as f32,
            p[1] as f32,
            p[2] as f32,
            self.obj.roll as f32,
            self.obj.pitch as f32,
            0.0,
        ];
        t.joints_rad = [
            self.fingers[0].theta1 as f32,
            self.fingers[0].theta2 as f32,
            self.fingers[1].theta1 as f32,
            self.fingers[1].theta2 as f32,
        ];
        t
    }

    /// The object is held off the table by both fingers.
    pub fn held(&self) -> bool {
        self.obj.gripped && self.obj.pos[2] - self.heights().1 / 2.0 > self.table_z + 0.5
    }

    /// How far the object was pushed sideways on the table by fingertips (paper 002), mm.
    pub fn pushed_mm(&self) -> f64 {
        self.obj.pushed_mm
    }

    /// Object displacement from its start along x, mm.
    pub fn object_shift_x_mm(&self) -> f64 {
        self.obj.pos[0] - self.start_x
    }

    /// What the simulated servo reports (what the actuator's sim backend reads back):
    /// mean position and velocity of the two finger servos, the grip force per finger as
    /// estimated from the current (with noise), and the current.
    pub fn hand_state(&mut self) -> ActuatorState {
        let mut s = ActuatorState::zeroed();
        s.stamp = self.cmd.stamp;
        s.command_seq = self.cmd.seq;
        s.applied_ns = self.now_ns;
        let q = 0.5 * (self.fingers[0].q + self.fingers[1].q);
        let qd = 0.5 * (self.fingers[0].q_dot + self.fingers[1].q_dot);
        let f = 0.5 * (self.fingers[0].force_n + self.fingers[1].force_n);
        let f_est = if self.cmd.mode == GripMode::ReleasePower {
            0.0
        } else {
            (f + self.cfg.noise.servo_force_n * self.rng_servo.normal()).max(0.0)
        };
        s.position_rad = q as f32;
        s.velocity_rad_s = qd as f32;
        s.force_n = f_est as f32;
        s.current_ma = if self.cmd.mode == GripMode::ReleasePower {
            0.0
        } else {
            (30.0 + 90.0 * f_est + 12.0 * qd.abs()) as f32
        };
        s.mode = self.cmd.mode.code();
        s.safety = shm_types::SafetyState::Normal.code();
        s
    }

    /// The arm's state.
    pub fn arm_state(&self) -> ArmState {
        let r = self.arm.reading();
        let mut s = ArmState::zeroed();
        s.stamp = Stamp::captured_at(self.now_ns);
        s.pose = [
            r.pos[0] as f32,
            r.pos[1] as f32,
            r.pos[2] as f32,
            0.0,
            0.0,
            0.0,
        ];
        s.velocity_mm_s = [r.vel[0] as f32, r.vel[1] as f32, r.vel[2] as f32];
        s.accel_mm_s2 = [r.acc[0] as f32, r.acc[1] as f32, r.acc[2] as f32];
        s.segment = r.segment;
        s.progress = r.progress as f32;
        s.mode = r.mode.code();
        s
    }

    /// Number of tactels n (half on each finger pad).
    pub fn n_tactels(&self) -> usize {
        self.cfg.tactels
    }

    /// Reads the tactels into `out` and returns how many were written (n, or fewer when
    /// `out` is shorter). Tactels 0…n/2−1 are on the left pad from bottom to top, the rest on
    /// the right pad. Each reads its share of the pad's normal force plus white noise; slip
    /// adds a vibration that is the same (up to a fixed gain) on every tactel and grows with
    /// the slip speed (paper 001 §IV-B); arm motion shifts the pressure slowly and adds a
    /// small vibration independent per tactel.
    pub fn tactile(&mut self, out: &mut [f32]) -> usize {
        let n = self.cfg.tactels.min(out.len());
        let per = (self.cfg.tactels / 2).max(1);
        let arm = self.arm.reading();
        let noise = &self.cfg.noise;
        let slip_speed = self.obj.slip_speed_mm_s + self.obj.roll_rate.abs() * self.spec.patch_mm;
        let slip_amp = (noise.slip_vibration_n_per_mm_s * slip_speed).min(2.0);
        let common = if slip_amp > 0.0 {
            self.rng_tactile.laplace() * slip_amp
        } else {
            0.0
        };
        let acc_m_s2 =
            (arm.acc[0].powi(2) + arm.acc[1].powi(2) + arm.acc[2].powi(2)).sqrt() / 1000.0;
        let arm_sigma = noise.arm_vibration_n_per_m_s2 * acc_m_s2;
        let n_total = self.fingers[0].force_n + self.fingers[1].force_n;
        // Centre of pressure on the pad: follows the object's slide and leans with the
        // tangential (inertial) load.
        let tangential = self.mass() * (G_MM_S2 + arm.acc[2]) / 1000.0;
        let lean = if n_total > 0.0 {
            (tangential / n_total).clamp(-1.0, 1.0) * 2.0
        } else {
            0.0
        };
        let centre = (0.5 * self.obj.rel[1] - lean)
            .clamp(-self.geo.pad_length_mm / 2.0, self.geo.pad_length_mm / 2.0);
        let sigma = (self.spec.patch_mm * 1.5).max(1.0);
        for (finger, force) in [self.fingers[0].force_n, self.fingers[1].force_n]
            .into_iter()
            .enumerate()
        {
            let mut weights = [0.0; shm_types::MAX_TACTELS / 2];
            let mut sum = 0.0;
            for (j, w) in weights.iter_mut().enumerate().take(per) {
                let pos = if per == 1 {
                    0.0
                } else {
                    ((j as f64 + 0.5) / per as f64 - 0.5) * self.geo.pad_length_mm
                };
                *w = (-0.5 * ((pos - centre) / sigma).powi(2)).exp();
                sum += *w;
            }
            for (j, w) in weights.iter().enumerate().take(per) {
                let idx = finger * per + j;
                if idx >= n {
                    continue;
                }
                let share = if sum > 0.0 { w / sum } else { 0.0 };
                let touching = force > CONTACT_N;
                let vib = if touching {
                    common * self.tactel_gain[idx] + arm_sigma * self.rng_tactile.normal()
                } else {
                    0.0
                };
                let value = force * share + vib + noise.tactel_n * self.rng_tactile.normal();
                out[idx] = value.max(0.0) as f32;
            }
        }
        n
    }

    /// What the camera sees now (see [`crate::render::render`]).
    pub fn scene(&self) -> SceneState {
        let mut s = SceneState::zeroed();
        s.stamp = Stamp::captured_at(self.now_ns);
        s.object_id = self.object_id;
        let mut flags = 0;
        if self.held() {
            flags |= SceneState::HELD;
        }
        if self.obj.damaged {
            flags |= SceneState::DAMAGED;
        }
        if self.obj.crushed {
            flags |= SceneState::CRUSHED;
        }
        if self.obj.dropped {
            flags |= SceneState::DROPPED;
        }
        if self.wet {
            flags |= SceneState::WET;
        }
        if self.cfg.camera.moving {
            flags |= SceneState::CAMERA_MOVING;
        }
        s.flags = flags;
        s.shape = self.spec.shape.code();
        s.texture = self.spec.texture.code();
        let [b, g, r] = self.spec.colour_bgr();
        s.object_bgr = [b, g, r, self.spec.texture_contrast()];
        let p = self.obj.pos;
        s.object_pose = [
            p[0] as f32,
            p[1] as f32,
            p[2] as f32,
            self.obj.roll as f32,
            self.obj.pitch as f32,
            0.0,
        ];
        let pen = self.penetrations();
        let (h_now, _) = self.heights();
        let [w, d, h] = self.spec.size_mm;
        s.object_size_mm = [
            (self.obj.rest_width_mm - pen[0] - pen[1]).max(1.0) as f32,
            d as f32,
            h_now as f32,
        ];
        s.rest_size_mm = [w as f32, d as f32, h as f32];
        s.bulge_mm = (self.spec.bulge_fraction() * 0.5 * (pen[0] + pen[1])) as f32;
        for (i, pose) in self.poses.iter().enumerate() {
            let o = i * 6;
            for (k, pt) in [pose.base, pose.joint, pose.tip].iter().enumerate() {
                s.fingers_mm[o + 2 * k] = pt[0] as f32;
                s.fingers_mm[o + 2 * k + 1] = pt[1] as f32;
            }
        }
        s.finger_width_mm = self.geo.width_mm as f32;
        let palm = self.palm();
        let hs = self.geo.half_spacing_mm;
        s.palm_mm = [
            (palm[0] - hs - 12.0) as f32,
            palm[1] as f32,
            (palm[0] + hs + 12.0) as f32,
            (palm[1] + 30.0) as f32,
        ];
        s.table_z_mm = self.table_z as f32;
        let t = self.now_ns as f64 * 1e-9;
        let c = &self.cfg.camera;
        let (mut cx, mut cz, mut roll) = (
            self.start_x + c.center_mm[0],
            self.table_z + c.center_mm[1],
            0.0,
        );
        if c.moving {
            use std::f64::consts::TAU;
            cx += 12.0 * (TAU * 0.4 * t).sin();
            cz += 6.0 * (TAU * 0.27 * t).sin();
            roll = 0.03 * (TAU * 0.3 * t).sin();
        }
        s.camera = [cx as f32, cz as f32, (c.fov_mm / 640.0) as f32, roll as f32];
        s.light_gain = c.light_gain as f32;
        s.noise_sigma = self.cfg.noise.pixel as f32;
        s.frame_seed =
            (self.cfg.seed as u32) ^ ((self.now_ns / 1_000_000) as u32).wrapping_mul(0x9E37_79B9);
        s.texture_seed = (self.object_id.wrapping_mul(0x85EB_CA6B)) ^ 0x1234_5678;
        s.damage = self.obj.damage as f32;
        s
    }

    /// The two finger poses now (left, right).
    pub fn finger_poses(&self) -> [FingerPose; 2] {
        self.poses
    }
}
