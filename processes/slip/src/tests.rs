use super::*;
use bytemuck::Zeroable;

const MS: u64 = 1_000_000;

fn sample(forces: &[f32], t_ns: u64, seq: u64) -> TactileSample {
    let mut s = TactileSample::zeroed();
    s.stamp = Stamp::captured_at(t_ns);
    s.stamp.seq = seq;
    s.n_tactels = forces.len() as u32;
    s.force_n[..forces.len()].copy_from_slice(forces);
    s
}

/// Deterministic Gaussian noise (SplitMix64 + Box–Muller), so the tests do not depend on a
/// random-number crate and always see the same noise.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn gauss(&mut self, sigma: f64) -> f32 {
        let (u, v) = (self.uniform(), self.uniform());
        (sigma * (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
    }
}

/// X of the hand-computed example, m = 5 samples (rows, newest first) × n = 2 tactels:
///
/// ```text
///        d1  d2
/// t_k     1   1
/// t_k−1   0   1
/// t_k−2  −1   0
/// t_k−3   2  −1
/// t_k−4   0   0
/// ```
fn example_x() -> Matrix {
    Matrix::from_rows(&[
        &[1.0, 1.0],
        &[0.0, 1.0],
        &[-1.0, 0.0],
        &[2.0, -1.0],
        &[0.0, 0.0],
    ])
}

#[test]
fn tactel_covariance_of_the_5x2_example_is_hand_computed() {
    // Eq. (5), n×n form: Γ = XᵀX.
    //   Γ11 = 1² + 0² + (−1)² + 2² + 0² = 6
    //   Γ22 = 1² + 1² + 0² + (−1)² + 0² = 3
    //   Γ12 = 1·1 + 0·1 + (−1)·0 + 2·(−1) + 0·0 = −1
    let mut g = Matrix::zeros(0, 0);
    gamma(&example_x(), Covariance::Tactel, &mut g);
    assert_eq!((g.rows, g.cols), (2, 2));
    assert_eq!(
        [g.v[0][0], g.v[0][1], g.v[1][0], g.v[1][1]],
        [6.0, -1.0, -1.0, 3.0]
    );
    // Eqs. (6)–(8): F = [[0, −1], [−1, 0]], r = (1, 1), ‖F‖∞ = 1.
    assert_eq!(off_diagonal_inf_norm(&g), 1.0);
}

#[test]
fn printed_covariance_of_the_5x2_example_is_hand_computed() {
    // Eq. (5) as printed, m×m: Γ_ab = x_a · x_b with the rows x0 = (1, 1), x1 = (0, 1),
    // x2 = (−1, 0), x3 = (2, −1), x4 = (0, 0):
    //        x0  x1  x2  x3  x4
    //   x0    2   1  −1   1   0    r0 = 1 + 1 + 1 + 0 = 3
    //   x1    1   1   0  −1   0    r1 = 1 + 0 + 1 + 0 = 2
    //   x2   −1   0   1  −2   0    r2 = 1 + 0 + 2 + 0 = 3
    //   x3    1  −1  −2   5   0    r3 = 1 + 1 + 2 + 0 = 4
    //   x4    0   0   0   0   0    r4 = 0
    // ‖F‖∞ = max r = 4.
    let mut g = Matrix::zeros(0, 0);
    gamma(&example_x(), Covariance::Printed, &mut g);
    assert_eq!((g.rows, g.cols), (5, 5));
    let expected = [
        [2.0, 1.0, -1.0, 1.0, 0.0],
        [1.0, 1.0, 0.0, -1.0, 0.0],
        [-1.0, 0.0, 1.0, -2.0, 0.0],
        [1.0, -1.0, -2.0, 5.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0],
    ];
    for (a, row) in expected.iter().enumerate() {
        assert_eq!(&g.v[a][..5], row, "row {a}");
    }
    assert_eq!(off_diagonal_inf_norm(&g), 4.0);
}

#[test]
fn beta_is_the_norm_above_h_and_zero_otherwise() {
    assert_eq!(beta(0.3, 0.05), 0.3);
    assert_eq!(
        beta(0.05, 0.05),
        0.0,
        "the threshold itself is not slip (strict >)"
    );
    assert_eq!(beta(0.01, 0.05), 0.0);
}

#[test]
fn grip_setpoint_integrates_and_stops_at_the_crush_guard() {
    // Eq. (9): 2 N + 0.1 · 3.5 = 2.35 N.
    let (f, clamped) = grip_setpoint(2.0, 0.1, 3.5, 8.0);
    assert!((f - 2.35).abs() < 1e-6 && !clamped);
    // 2 N + 0.1 · 100 = 12 N > 8 N guard.
    assert_eq!(grip_setpoint(2.0, 0.1, 100.0, 8.0), (8.0, true));
}

fn params(m: usize, covariance: Covariance) -> SlipParams {
    SlipParams {
        buffer_m: m,
        covariance,
        probe_ms: 30,
        ..SlipParams::default()
    }
}

/// Probes from t = 0 to 30 ms with forces (2, 2) → (2.5, 2.25) → (2, 2): the derivatives are
/// (+0.5, +0.25) and (−0.5, −0.25), so d_max = (0.5, 0.25).
fn probed(p: &SlipParams) -> Regulator {
    let mut r = Regulator::new(p).unwrap();
    r.start_probe(0);
    for (k, f) in [[2.0, 2.0], [2.5, 2.25], [2.0, 2.0]].iter().enumerate() {
        let s = r.step(
            &sample(f, k as u64 * 10 * MS, k as u64 + 1),
            k as u64 * 10 * MS,
        );
        assert_ne!(s.flags & SlipState::PROBING, 0);
        assert_eq!(s.flags & SlipState::CALIBRATED, 0);
    }
    r
}

#[test]
fn probing_records_the_largest_derivative_per_tactel() {
    let p = params(5, Covariance::Tactel);
    let mut r = Regulator::new(&p).unwrap();
    // Before the probe: a large jump (1 N) that must not count.
    r.step(&sample(&[1.0, 1.0], 0, 1), 0);
    r.step(&sample(&[2.0, 2.0], 10 * MS, 2), 10 * MS);
    r.start_probe(15 * MS); // ends at 45 ms
    // During the probe: derivatives (+0.5, −0.25), (−0.25, +0.125): d_max = (0.5, 0.25), by
    // magnitude, so a negative derivative counts as much as a positive one.
    r.step(&sample(&[2.5, 1.75], 20 * MS, 3), 20 * MS);
    r.step(&sample(&[2.25, 1.875], 30 * MS, 4), 30 * MS);
    assert!(matches!(r.stage(), Stage::Probing { .. }));
    // At 50 ms the period is over: this sample's jump (2 N) is not part of the calibration.
    let s = r.step(&sample(&[4.25, 1.875], 50 * MS, 5), 50 * MS);
    assert_eq!(r.stage(), Stage::Calibrated);
    assert_eq!(r.d_max(), &[0.5, 0.25]);
    assert_ne!(s.flags & SlipState::CALIBRATED, 0);
    assert_eq!(s.flags & SlipState::PROBING, 0);
}

#[test]
fn a_tactel_that_never_moved_during_probing_gets_the_floor() {
    let p = SlipParams {
        d_max_relative_floor: 0.0,
        ..params(5, Covariance::Tactel)
    };
    let mut r = Regulator::new(&p).unwrap();
    r.start_probe(0);
    r.step(&sample(&[2.0, 2.0], 0, 1), 0);
    r.step(&sample(&[2.5, 2.0], 10 * MS, 2), 10 * MS);
    r.step(&sample(&[2.5, 2.0], 40 * MS, 3), 40 * MS);
    assert_eq!(r.d_max(), &[0.5, p.d_max_floor_n]);
}

/// Feeds the forces whose normalised derivatives are the example X: after the probe, d̂ in
/// time order is (0, 0), (1, −0.25), (−0.5, 0), (0, 0.25), (0.5, 0.25); divided by
/// d_max = (0.5, 0.25) that is (0, 0), (2, −1), (−1, 0), (0, 1), (1, 1), i.e. X newest first.
fn feed_example(r: &mut Regulator, lift_before_last: bool) -> SlipState {
    let forces = [
        [2.0, 2.0],
        [3.0, 1.75],
        [2.5, 1.75],
        [2.5, 2.0],
        [3.0, 2.25],
    ];
    let mut last = None;
    for (k, f) in forces.iter().enumerate() {
        let t = (30 + 10 * k as u64) * MS;
        if lift_before_last && k == forces.len() - 1 {
            r.start_lift(2.0);
        }
        last = Some(r.step(&sample(f, t, 4 + k as u64), t));
    }
    last.unwrap()
}

#[test]
fn regulator_reproduces_the_example_norm_from_forces_in_both_forms() {
    let mut tactel = probed(&params(5, Covariance::Tactel));
    let s = feed_example(&mut tactel, true);
    assert_eq!(s.f_inf, 1.0);
    assert_eq!(s.beta, 1.0);
    assert_ne!(s.flags & SlipState::SLIP, 0);
    // One slip sample in the lift: F_G = 2 + 0.1 · 1 = 2.1 N.
    assert_eq!(s.beta_sum, 1.0);
    assert!((s.setpoint_n - 2.1).abs() < 1e-6, "{}", s.setpoint_n);
    assert_eq!(s.stamp.origin_ns, 70 * MS);
    assert_eq!(s.sample_seq, 8);

    let mut printed = probed(&params(5, Covariance::Printed));
    let s = feed_example(&mut printed, true);
    assert_eq!(s.f_inf, 4.0);
    assert!((s.setpoint_n - 2.4).abs() < 1e-6, "{}", s.setpoint_n);
}

/// A grasp transient during probing (the fingers settle from 1.5 N to 2 N in 5 steps of
/// 0.1 N, so d_max ≈ 0.1 N), then `seconds` at rest with independent Gaussian noise of
/// `sigma_n` per tactel plus a vibration common to both of amplitude `vibration_n` at 20 Hz.
fn run_hold(
    r: &mut Regulator,
    sigma_n: f64,
    vibration_n: f64,
    seconds: u64,
    seed: u64,
) -> (f32, SlipState) {
    let mut noise = Noise(seed);
    let mut seq = 0;
    let mut t = 0;
    r.start_probe(0);
    let mut base = 1.5f32;
    let mut max_f_inf = 0.0f32;
    let mut last = None;
    for k in 0..(seconds * 100 + 10) {
        if k < 6 {
            base = (1.5 + 0.1 * k as f32).min(2.0);
        }
        if k == 10 {
            r.start_lift(2.0);
        }
        let v = if k >= 10 {
            vibration_n * (2.0 * std::f64::consts::PI * 20.0 * k as f64 / 100.0 + 0.3).sin()
        } else {
            0.0
        };
        let f = [
            base + noise.gauss(sigma_n) + v as f32,
            base + noise.gauss(sigma_n) + v as f32,
        ];
        seq += 1;
        let s = r.step(&sample(&f, t, seq), t);
        if k >= 10 {
            max_f_inf = max_f_inf.max(s.f_inf);
        }
        last = Some(s);
        t += 10 * MS;
    }
    (max_f_inf, last.unwrap())
}

#[test]
fn regulator_holds_force_under_white_noise_below_h() {
    let p = SlipParams {
        probe_ms: 50,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    // Noise σ = 2 mN against d_max ≈ 0.1 N: d ≈ N(0, 0.028²), so Γ12 over 5 samples has a
    // spread of about √5 · 0.028² ≈ 0.002, far below H = 0.05.
    let (max_f_inf, s) = run_hold(&mut r, 0.002, 0.0, 10, 7);
    assert!(max_f_inf > 0.0, "the noise reached the detector");
    assert!(
        f64::from(max_f_inf) < p.threshold_h,
        "the premise: every ‖F‖∞ stayed below H ({max_f_inf})"
    );
    assert_eq!(s.beta_sum, 0.0, "no wind-up: Σβ stays zero");
    assert_eq!(s.setpoint_n, 2.0, "F_G = F_des exactly");
}

#[test]
fn regulator_raises_force_when_both_tactels_vibrate_together() {
    // The same hold with a 20 Hz vibration of 0.05 N common to both tactels (slip): the
    // normalised derivatives are ≈ 0.5 and correlated, so ‖F‖∞ ≫ H and F_G rises.
    let p = SlipParams {
        probe_ms: 50,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    let (max_f_inf, s) = run_hold(&mut r, 0.002, 0.05, 2, 7);
    assert!(f64::from(max_f_inf) > p.threshold_h);
    assert!(s.beta_sum > 10.0, "{}", s.beta_sum);
    assert!(s.setpoint_n > 3.0, "{}", s.setpoint_n);
}

#[test]
fn crush_guard_clamps_the_setpoint_and_flags_it() {
    let p = SlipParams {
        probe_ms: 50,
        crush_guard_n: 3.0,
        alpha_n: 1.0,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    let (_, s) = run_hold(&mut r, 0.002, 0.05, 2, 9);
    assert_eq!(s.setpoint_n, 3.0);
    assert_ne!(s.flags & SlipState::CLAMPED, 0);
    assert!(
        f64::from(s.desired_n) + p.alpha_n * f64::from(s.beta_sum) > 3.0,
        "the unclamped law is above the guard"
    );
}

#[test]
fn reset_between_grasps_forgets_calibration_sum_and_buffers() {
    let p = SlipParams {
        probe_ms: 50,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    let (_, s) = run_hold(&mut r, 0.002, 0.05, 2, 3);
    assert!(s.setpoint_n > p.desired_n);

    r.reset();
    assert_eq!(r.stage(), Stage::Waiting);
    assert_eq!(r.d_max(), &[0.0, 0.0]);
    // A lift without a new probe measures nothing: F_G is the new F_des, whatever the forces.
    r.start_lift(1.0);
    for k in 0..20u64 {
        let f = if k % 2 == 0 { [1.0, 1.0] } else { [1.5, 1.5] };
        let s = r.step(&sample(&f, k * 10 * MS, k + 1), k * 10 * MS);
        assert_eq!(
            (s.beta_sum, s.setpoint_n, s.flags & SlipState::CALIBRATED),
            (0.0, 1.0, 0)
        );
    }

    // The next grasp probes afresh; its buffers start empty, so the first norm needs m + 1
    // samples after the reset (here: a reset, then 5 samples give only 4 derivatives).
    r.reset();
    let mut r2 = r.clone();
    r2.start_probe(0);
    for k in 0..5u64 {
        let f = [2.0 + 0.1 * k as f32, 2.0 - 0.1 * k as f32];
        let s = r2.step(&sample(&f, k * 20 * MS, k + 1), k * 20 * MS);
        assert_eq!(s.f_inf, 0.0, "sample {k}: the window is not full yet");
    }
    assert_eq!(r2.stage(), Stage::Calibrated);
}

#[test]
fn phase_events_drive_probe_lift_and_reset() {
    let p = SlipParams {
        probe_ms: 20,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    let event = |from: Phase, to: Phase, grip_n: f32| PhaseEvent {
        stamp: Stamp::captured_at(0),
        from: from.code(),
        to: to.code(),
        reason: 0,
        attempt: 1,
        grip_n,
        reserved: 0,
    };
    r.on_phase(&event(Phase::Grasp, Phase::Probe, 1.0), 0);
    assert_eq!(r.stage(), Stage::Probing { end_ns: 20 * MS });
    // Transport arrives while the probe still runs: the probing period ends there and then.
    for k in 0..2u64 {
        r.step(
            &sample(&[1.0, 1.0 + 0.01 * k as f32], k * 10 * MS, k + 1),
            k * 10 * MS,
        );
    }
    r.on_phase(&event(Phase::Probe, Phase::Transport, 1.5), 15 * MS);
    assert_eq!(r.stage(), Stage::Lifting);
    // The lift's own jump after the event is not calibration: d_max stays what the hold saw
    // (raised to the relative floor, half of the largest).
    r.step(&sample(&[3.0, 3.0], 20 * MS, 3), 20 * MS);
    let d_max = r.d_max();
    assert!(
        (d_max[0] - 0.005).abs() < 1e-6 && (d_max[1] - 0.01).abs() < 1e-6,
        "d_max {d_max:?}"
    );
    let s = r.step(&sample(&[1.0, 1.0], 30 * MS, 4), 30 * MS);
    assert_eq!(s.desired_n, 1.5);
    r.on_phase(&event(Phase::Place, Phase::Release, 0.0), 40 * MS);
    assert_eq!(r.stage(), Stage::Waiting);
    // An unknown code changes nothing.
    let mut bad = event(Phase::Idle, Phase::Probe, 0.0);
    bad.to = 999;
    r.on_phase(&bad, 50 * MS);
    assert_eq!(r.stage(), Stage::Waiting);
}

#[test]
fn probing_starts_by_itself_after_the_configured_hold_in_contact() {
    let p = SlipParams {
        probe_after_hold_ms: 50,
        contact_n: 0.2,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    // One tactel off the object: no contact, the timer does not run.
    for k in 0..10u64 {
        r.step(&sample(&[1.0, 0.1], k * 10 * MS, k + 1), k * 10 * MS);
    }
    assert_eq!(r.stage(), Stage::Waiting);
    // Both in contact from 100 ms: probing starts at 150 ms.
    for k in 10..15u64 {
        r.step(&sample(&[1.0, 1.0], k * 10 * MS, k + 1), k * 10 * MS);
        assert_eq!(r.stage(), Stage::Waiting, "at {} ms", k * 10);
    }
    r.step(&sample(&[1.0, 1.0], 150 * MS, 16), 150 * MS);
    assert_eq!(r.stage(), Stage::Probing { end_ns: 1150 * MS });
}

#[test]
fn out_of_range_settings_are_refused_with_the_key() {
    let e = Regulator::new(&SlipParams {
        buffer_m: 1,
        ..SlipParams::default()
    })
    .unwrap_err();
    assert_eq!(e.key, "buffer_m");
    assert!(e.to_string().contains("2 to 32"), "{e}");
    let e = Regulator::new(&SlipParams {
        n_tactels: 33,
        ..SlipParams::default()
    })
    .unwrap_err();
    assert_eq!(e.key, "n_tactels");
    let e = Regulator::new(&SlipParams {
        crush_guard_n: f32::NAN,
        ..SlipParams::default()
    })
    .unwrap_err();
    assert_eq!(e.key, "crush_guard_n");
    assert!(
        Regulator::new(&SlipParams {
            n_tactels: 16,
            buffer_m: 32,
            ..SlipParams::default()
        })
        .is_ok()
    );
}

#[test]
fn sixteen_tactels_use_the_whole_sample() {
    // Hand 2 (n = 16): a vibration on tactels 14 and 15 only must be seen.
    let p = SlipParams {
        n_tactels: 16,
        probe_ms: 50,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    r.start_probe(0);
    let mut f = [2.0f32; 16];
    let mut max_f_inf = 0.0f32;
    for k in 0..40u64 {
        if k < 6 {
            f = [1.5 + 0.1 * k as f32; 16];
        } else if k >= 10 {
            let v = if k % 2 == 0 { 0.05 } else { -0.05 };
            f[14] = 2.0 + v;
            f[15] = 2.0 + v;
        }
        let s = r.step(&sample(&f, k * 10 * MS, k + 1), k * 10 * MS);
        if k >= 20 {
            max_f_inf = max_f_inf.max(s.f_inf);
        }
    }
    // d = ±0.1 / 0.1 = ±1 on both, alternating sign: Γ(14,15) = Σ 5 samples of (±1)(±1) = 5.
    assert!((max_f_inf - 5.0).abs() < 1e-3, "{max_f_inf}");
}

#[test]
fn d_max_is_raised_to_the_relative_floor_of_the_largest() {
    // Eq. (3) constants (0.4, 0.05, 0.0005, 0.3) N with floor 1 mN and relative floor 0.5:
    // the floor is max(0.001, 0.5 · 0.4) = 0.2 N, so (0.4, 0.2, 0.2, 0.3).
    let mut d = [0.4f32, 0.05, 0.0005, 0.3];
    floor_d_max(&mut d, 0.001, 0.5);
    assert_eq!(d, [0.4, 0.2, 0.2, 0.3]);
    // Relative floor 0: only the absolute floor, (0.4, 0.05, 0.001, 0.3).
    let mut d = [0.4f32, 0.05, 0.0005, 0.3];
    floor_d_max(&mut d, 0.001, 0.0);
    assert_eq!(d, [0.4, 0.05, 0.001, 0.3]);
    // The probing period applies it: d_max (0.5, 0.25) from `probed` with a relative floor of
    // 0.8 becomes (0.5, max(0.25, 0.4)) = (0.5, 0.4).
    let mut r = probed(&SlipParams {
        d_max_relative_floor: 0.8,
        ..params(5, Covariance::Tactel)
    });
    r.step(&sample(&[2.0, 2.0], 30 * MS, 4), 30 * MS);
    assert_eq!(r.d_max(), &[0.5, 0.4]);
}

/// The cell's hand force loop, as in the simulated world: the mean pad force follows the
/// setpoint with a first-order lag of `tau_ms`, and every tactel reads half of it plus
/// independent Gaussian noise of 2 mN. A slip adds `slip_n` · (±1, alternating each sample)
/// to both tactels from sample `slip_from` to `slip_to`. The regulator probes for 50 ms while
/// the pads settle from 1.5 N to 2 N (d_max ≈ 0.1 N), then lifts with F_des = 2 N. Returns the
/// states of the lift, one per 10 ms sample.
fn run_force_loop(
    p: &SlipParams,
    tau_ms: f64,
    slip_n: f32,
    slip_from: usize,
    slip_to: usize,
    samples: usize,
) -> Vec<SlipState> {
    run_force_loop_stamped(p, tau_ms, slip_n, slip_from, slip_to, samples, |k| {
        k as u64 * 10 * MS
    })
}

/// [`run_force_loop`] with sample `k` stamped `stamp(k)` (a real sampler's wake-up jitter).
fn run_force_loop_stamped(
    p: &SlipParams,
    tau_ms: f64,
    slip_n: f32,
    slip_from: usize,
    slip_to: usize,
    samples: usize,
    stamp: impl Fn(usize) -> u64,
) -> Vec<SlipState> {
    let mut r = Regulator::new(p).unwrap();
    let mut noise = Noise(11);
    r.start_probe(0);
    let mut force = 1.5f64;
    let mut setpoint = 2.0f64;
    let mut out = Vec::new();
    for k in 0..samples + 10 {
        let t = stamp(k);
        if k < 6 {
            force = (1.5 + 0.1 * k as f64).min(2.0);
        } else {
            force += (setpoint - force) * (1.0 - (-10.0 / tau_ms).exp());
        }
        if k == 10 {
            r.start_lift(2.0);
        }
        let lift_k = k.saturating_sub(10);
        let v = if k >= 10 && (slip_from..slip_to).contains(&lift_k) {
            if lift_k % 2 == 0 { slip_n } else { -slip_n }
        } else {
            0.0
        };
        let f = [
            (force / 2.0) as f32 + noise.gauss(0.002) + v,
            (force / 2.0) as f32 + noise.gauss(0.002) + v,
        ];
        let s = r.step(&sample(&f, t, k as u64 + 1), t);
        if k >= 10 {
            out.push(s);
        }
        setpoint = f64::from(s.setpoint_n);
    }
    out
}

fn increases(states: &[SlipState]) -> Vec<usize> {
    let mut v = Vec::new();
    for (k, w) in states.windows(2).enumerate() {
        if w[1].setpoint_n > w[0].setpoint_n {
            v.push(k + 1);
        }
    }
    v
}

#[test]
fn a_commanded_force_step_without_slip_does_not_raise_the_force_further() {
    // A two-sample slip at lift samples 20–21 raises F_G; the hand then applies the raised
    // setpoint to both pads together (τ = 15 ms, settled within ≈ 50 ms). The ramp is a
    // correlated derivative: without blanking, eq. (5) reads it as slip and F_G rises again
    // and again; with the default 50 ms blanking the one slip gives exactly one increase.
    let p = SlipParams {
        probe_ms: 50,
        ..SlipParams::default()
    };
    let with = run_force_loop(&p, 15.0, 0.05, 20, 22, 150);
    let up = increases(&with);
    assert_eq!(up.len(), 1, "increases at samples {up:?}");
    let step_n = with[up[0]].setpoint_n - 2.0;
    assert!(step_n > 0.05, "the slip raised F_G by {step_n} N");
    assert_eq!(with.last().unwrap().setpoint_n, with[up[0]].setpoint_n);

    let without = run_force_loop(
        &SlipParams {
            blank_after_increase_ms: 0,
            ..p
        },
        15.0,
        0.05,
        20,
        22,
        150,
    );
    assert!(
        increases(&without).len() > 3,
        "the premise: without blanking the applied ramp reads as slip ({:?})",
        increases(&without)
    );
}

#[test]
fn a_slip_that_goes_on_through_the_blanking_window_is_caught_after_it() {
    // The slip starts at lift sample 20 and lasts 40 samples. The first increase is at its
    // first sample (the buffers are full of quiet samples; one slip sample already gives
    // ‖F‖∞ = 0.5² > H); until 50 ms after it (samples 21–24) β = 0 and d̂ stays out of D_i;
    // samples 25–29 refill the buffers, so the next increase is at sample 29, and so on every
    // 9 samples while the slip lasts.
    let p = SlipParams {
        probe_ms: 50,
        ..SlipParams::default()
    };
    let states = run_force_loop(&p, 15.0, 0.05, 20, 60, 120);
    let up = increases(&states);
    assert_eq!(up.first(), Some(&20), "{up:?}");
    assert!(
        states[21..25]
            .iter()
            .all(|s| s.beta == 0.0 && s.f_inf == 0.0),
        "β during the blanking"
    );
    assert_eq!(
        up.get(1),
        Some(&29),
        "caught again after the blanking: {up:?}"
    );
    assert_eq!(&up[..4], &[20, 29, 38, 47], "{up:?}");
    assert!(
        up.iter().all(|&k| k < 62),
        "nothing after the slip ended and the last ramp settled: {up:?}"
    );
}

#[test]
fn a_sample_stamped_a_little_early_ends_the_blanking_window_as_one_on_time() {
    // A realtime sampler's stamps jitter by tens of microseconds around the 10 ms grid. The
    // sample 50 ms after an increase, stamped 40 µs early, still ends the window: the slip is
    // caught again at sample 29 as with exact stamps, not one period later.
    let p = SlipParams {
        probe_ms: 50,
        ..SlipParams::default()
    };
    let exact = increases(&run_force_loop(&p, 15.0, 0.05, 20, 60, 120));
    let jitter = |k: usize| k as u64 * 10 * MS + [40_000, 0, 25_000, 10_000][k % 4] - 20_000;
    let jittered = increases(&run_force_loop_stamped(&p, 15.0, 0.05, 20, 60, 120, jitter));
    assert_eq!(&exact[..4], &[20, 29, 38, 47], "{exact:?}");
    assert_eq!(&jittered[..4], &exact[..4], "{jittered:?}");
}

/// Hand 2 (n = 16): tactels 7 and 8 sit under the centre of pressure and see the squeeze
/// (probing derivatives 0.5 N); the other 14 see only sensor noise of σ = 2 mN clipped at 0 N
/// (an unloaded FSR), so their d_max is a few mN. Then a 3 s hold with the same noise, and a
/// slip vibrating tactels 7 and 8 together by ± 0.1 N. Returns (any β in the hold, any β
/// during the slip).
fn run_sixteen(p: &SlipParams, seed: u64) -> (bool, bool) {
    let mut r = Regulator::new(p).unwrap();
    let mut noise = Noise(seed);
    r.start_probe(0);
    let (mut hold_beta, mut slip_beta) = (false, false);
    for k in 0..420u64 {
        let t = k * 10 * MS;
        let centre = if k < 6 { 0.5 * k as f32 } else { 2.5 };
        let v = if k >= 400 {
            if k % 2 == 0 { 0.1 } else { -0.1 }
        } else {
            0.0
        };
        let mut f = [0.0f32; 16];
        for (i, x) in f.iter_mut().enumerate() {
            *x = if i == 7 || i == 8 {
                centre + v + noise.gauss(0.002)
            } else {
                noise.gauss(0.002).max(0.0)
            };
        }
        if k == 110 {
            r.start_lift(2.0);
        }
        let s = r.step(&sample(&f, t, k + 1), t);
        if (110..400).contains(&k) {
            hold_beta |= s.beta > 0.0;
        } else if k >= 400 {
            slip_beta |= s.beta > 0.0;
        }
    }
    (hold_beta, slip_beta)
}

#[test]
fn quiet_tactels_do_not_make_false_positives_and_slip_is_still_seen() {
    let p = SlipParams {
        n_tactels: 16,
        probe_ms: 100,
        ..SlipParams::default()
    };
    for seed in 1..6 {
        let (hold, slip) = run_sixteen(&p, seed);
        assert!(!hold, "seed {seed}: β > 0 during the hold");
        assert!(slip, "seed {seed}: the slip was missed");
    }
    // With the relative floor 0.5 the quiet tactels' d_max is 0.25 N: their noise gives d of
    // order 0.01 and products of order 10⁻⁴. The premise: normalised by their own noise-sized
    // d_max (eq. 3 without the relative floor), d is of order 0.3 and the 14 quiet tactels
    // alone push the off-diagonal row sums above H.
    let printed = SlipParams {
        d_max_relative_floor: 0.0,
        ..p
    };
    let false_positives = (1..6).filter(|&seed| run_sixteen(&printed, seed).0).count();
    assert!(false_positives >= 4, "{false_positives}/5");
}

#[test]
fn blanking_and_relative_floor_out_of_range_are_refused() {
    let e = Regulator::new(&SlipParams {
        d_max_relative_floor: 1.5,
        ..SlipParams::default()
    })
    .unwrap_err();
    assert_eq!(e.key, "d_max_relative_floor");
    assert!(e.to_string().contains("0 to 1"), "{e}");
    let e = Regulator::new(&SlipParams {
        blank_after_increase_ms: 20_000,
        ..SlipParams::default()
    })
    .unwrap_err();
    assert_eq!(e.key, "blank_after_increase_ms");
}

#[test]
fn the_smallest_readable_rise_is_the_one_sample_step_that_reaches_h() {
    // d_max = (0.1, 0.2), H = 0.05: max_i (1/d_i Σ_{j≠i} 1/d_j) = 1/(0.1 · 0.2) = 50, so
    // ΔF = √(0.05 / 50) ≈ 0.0316 N. Checked through eqs. (3), (5) and (8) themselves: that step
    // in one row of X gives ‖F‖∞ = H, and a step 1 % larger gives more.
    let d_max = [0.1f32, 0.2];
    let rise = smallest_readable_rise_n(&d_max, 0.05);
    assert!((rise - (0.05f64 / 50.0).sqrt()).abs() < 1e-6, "rise {rise}");
    let norm = |step: f64| {
        let mut rows = vec![vec![0.0; 2]; 5];
        rows[0] = d_max.iter().map(|&d| step / f64::from(d)).collect();
        let rows: Vec<&[f64]> = rows.iter().map(Vec::as_slice).collect();
        let mut g = Matrix::zeros(0, 0);
        gamma(&Matrix::from_rows(&rows), Covariance::Tactel, &mut g);
        off_diagonal_inf_norm(&g)
    };
    assert!((norm(rise) - 0.05).abs() < 1e-9, "‖F‖∞ {}", norm(rise));
    assert!(norm(rise * 1.01) > 0.05);
    // Three tactels: the middle one's row sums two products.
    let three = smallest_readable_rise_n(&[0.1, 0.1, 0.1], 0.05);
    assert!(
        (three - (0.05f64 / 200.0).sqrt()).abs() < 1e-6,
        "rise {three}"
    );
}

#[test]
fn a_rise_too_small_to_read_as_slip_does_not_blank_the_detector() {
    // d_max = 0.1 N on both tactels, so a rise below √(H / 100) ≈ 0.022 N cannot read as slip.
    // One correlated step of 0.0245 N on both (‖F‖∞ ≈ 0.06 > H) stays in the 5 buffers for 5
    // samples: each read raises F_G by α β ≈ 0.006 N. Blanking on the first would blind the
    // detector for 50 ms + m samples while a beginning slip grows; instead the rises add up and
    // the fourth, once the sum can read as slip, blanks.
    let p = SlipParams {
        probe_ms: 200,
        d_max_relative_floor: 0.0,
        ..SlipParams::default()
    };
    let mut r = Regulator::new(&p).unwrap();
    r.start_probe(0);
    let mut seq = 0;
    let mut t = 0;
    let mut feed = |r: &mut Regulator, f: f32| {
        seq += 1;
        t += 10 * MS;
        r.step(&sample(&[f, f], t, seq), t)
    };
    for k in 0..20 {
        feed(&mut r, if k % 2 == 0 { 2.0 } else { 2.1 });
    }
    // Probing is over; quiet samples flush its derivatives out of the buffers before the lift.
    for _ in 0..6 {
        feed(&mut r, 2.1);
    }
    assert_eq!(r.stage(), Stage::Calibrated);
    r.start_lift(2.0);
    let rise = r.readable_rise_n();
    assert!((rise - 0.02236).abs() < 1e-3, "readable rise {rise}");
    let s = feed(&mut r, 2.1);
    assert_eq!(s.flags & SlipState::SLIP, 0);
    let mut reads = Vec::new();
    for _ in 0..5 {
        let s = feed(&mut r, 2.1245);
        reads.push((s.beta, s.setpoint_n, r.blank_until_ns().is_some()));
        if r.blank_until_ns().is_some() {
            break;
        }
    }
    let blanked: Vec<bool> = reads.iter().map(|x| x.2).collect();
    assert_eq!(blanked, [false, false, false, true], "{reads:?}");
    assert!(reads.iter().all(|x| x.0 > 0.05 && x.0 < 0.07), "{reads:?}");
    let total = reads[3].1 - 2.0;
    assert!(
        total >= rise && total < 2.0 * rise,
        "rose {total} N before the blanking"
    );
}

#[test]
fn a_readable_rise_of_the_commanded_grip_blanks_the_detector_and_a_smaller_one_does_not() {
    let mut r = Regulator::new(&SlipParams::default()).unwrap();
    let mut sample = TactileSample::zeroed();
    sample.n_tactels = 2;
    r.start_probe(0);
    // Probing sees 0.2 N steps: the readable rise follows from d_max and H.
    for k in 0..=10u64 {
        sample.force_n[0] = 1.0 + 0.2 * (k % 2) as f32;
        sample.force_n[1] = 1.0;
        r.step(&sample, k * 10_000_000);
    }
    r.start_lift(1.0);
    let rise = r.readable_rise_n();
    assert!(rise > 0.0);
    r.on_grip_command(1.0 + 0.5 * rise, 200_000_000);
    assert_eq!(
        r.blank_until_ns(),
        None,
        "a rise that cannot read as slip blanked"
    );
    r.on_grip_command(1.0 + 1.1 * rise, 210_000_000);
    assert_eq!(
        r.blank_until_ns(),
        Some(210_000_000 + r.params().blank_after_increase_ms * 1_000_000)
    );
}
