//! The corrective reaction to a premature collision (paper 002 §IV-B) on a virtual clock.

use super::*;

const MS: u64 = 1_000_000;

fn arm_state(segment: u32, mode: ArmMode, t: u64) -> Input {
    let mut a = ArmState::zeroed();
    a.stamp = Stamp::captured_at(t);
    a.segment = segment;
    a.mode = mode.code();
    Input::Arm(a)
}

fn collision(finger: u32, t: u64) -> Input {
    let mut e = VisionEvent::zeroed();
    e.stamp = Stamp::captured_at(t);
    e.kind = VisionEventKind::Collision.code();
    e.index = finger;
    Input::Vision(e)
}

fn machine(correction: CorrectionStrategy, max_corrections: u32) -> GraspMachine {
    GraspMachine::new(&GraspParams {
        sensing: Sensing::Vision,
        start_delay_ms: 0,
        correction,
        max_corrections,
        picks: 2,
        ..GraspParams::default()
    })
}

/// Starts a pick; returns the time.
fn start(m: &mut GraspMachine) -> u64 {
    m.step(arm_state(0, ArmMode::Idle, 0), 0);
    assert_eq!(m.phase(), Phase::Approach);
    let t = 100 * MS;
    m.step(arm_state(0, ArmMode::Moving, t), t);
    t
}

/// One whole reaction from a collision of `finger` at `t`; returns the commands sent
/// (straight retreat, half-offset retreat, re-approach) and the time after it.
fn react(m: &mut GraspMachine, finger: u32, t: u64) -> ([ArmCommand; 3], u64) {
    let out = m.step(collision(finger, t), t + MS);
    assert_eq!(m.phase(), Phase::Correct);
    let first = out.arm.expect("the collision makes the arm retreat");
    // A stale Done from before the retreat moved does not end it.
    assert!(
        m.step(arm_state(0, ArmMode::Done, t + 2 * MS), t + 2 * MS)
            .arm
            .is_none()
    );
    m.step(arm_state(0, ArmMode::Moving, t + 50 * MS), t + 50 * MS);
    let second = m
        .step(arm_state(0, ArmMode::Done, t + 400 * MS), t + 400 * MS)
        .arm
        .expect("second retreat");
    assert_eq!(m.phase(), Phase::Correct);
    m.step(arm_state(0, ArmMode::Moving, t + 450 * MS), t + 450 * MS);
    let out = m.step(arm_state(0, ArmMode::Done, t + 800 * MS), t + 800 * MS);
    let third = out.arm.expect("re-approach");
    assert_eq!(m.phase(), Phase::Approach);
    ([first, second, third], t + 900 * MS)
}

#[test]
fn offsets_of_the_four_strategies() {
    let p = GraspParams::default();
    let mut rng = 1u64;
    let deg = std::f32::consts::PI / 180.0;
    // Translation toward the finger: 25 mm to −x for the left finger, +x for the right.
    let t0 = correction_offset(&p, CorrectionStrategy::Translation, 0, &mut rng);
    let t1 = correction_offset(&p, CorrectionStrategy::Translation, 1, &mut rng);
    assert_eq!(t0, [-25.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(t1, [25.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    // Rotation away: 25° = 0.43633 rad about y, +ry lifts the left fingertip.
    let r0 = correction_offset(&p, CorrectionStrategy::Rotation, 0, &mut rng);
    let r1 = correction_offset(&p, CorrectionStrategy::Rotation, 1, &mut rng);
    assert!(
        (r0[4] - 0.43633).abs() < 1e-4 && r0[..4] == [0.0; 4],
        "{r0:?}"
    );
    assert!((r1[4] + 0.43633).abs() < 1e-4, "{r1:?}");
    // Combined: 10 mm toward the finger and 15° = 0.26180 rad turning it away.
    let c1 = correction_offset(&p, CorrectionStrategy::Combined, 1, &mut rng);
    assert_eq!(c1[0], 10.0);
    assert!((c1[4] + 15.0 * deg).abs() < 1e-6 && (15.0 * deg - 0.26180).abs() < 1e-4);
    // Random rotation: always 25° in magnitude, the axis differs from draw to draw.
    let a = correction_offset(&p, CorrectionStrategy::RandomRotation, 0, &mut rng);
    let b = correction_offset(&p, CorrectionStrategy::RandomRotation, 0, &mut rng);
    for v in [a, b] {
        let n = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]).sqrt();
        assert!((n - 25.0 * deg).abs() < 1e-5, "{v:?}");
        assert_eq!(v[..3], [0.0; 3]);
    }
    assert_ne!(a, b);
    assert_eq!(
        correction_offset(&p, CorrectionStrategy::Off, 0, &mut rng),
        [0.0; 6]
    );
}

#[test]
fn retreat_half_offset_then_approach_with_the_full_offset_kept() {
    let mut m = machine(CorrectionStrategy::Combined, 4);
    let t = start(&mut m);
    let ([first, second, third], t) = react(&mut m, 1, t);
    // 2 cm straight back, no offset.
    assert_eq!(first.kind, ArmCommandKind::Retreat.code());
    assert_eq!(first.target, [20.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    // Another 2 cm with half of (+10 mm x, −15° about y).
    assert_eq!(second.kind, ArmCommandKind::Retreat.code());
    assert_eq!(second.target[..3], [20.0, 5.0, 0.0]);
    assert!((second.target[4] + 7.5f32.to_radians()).abs() < 1e-6);
    // The approach again, toward the grasp pose with the full offset.
    assert_eq!((third.kind, third.segment), (ArmCommandKind::Run.code(), 0));
    assert_eq!(third.target[0], 10.0);
    assert!((third.target[4] + 15f32.to_radians()).abs() < 1e-6);
    // A second collision, now of the left finger: the offsets add up.
    m.step(arm_state(0, ArmMode::Moving, t), t);
    let (cmds, t) = react(&mut m, 0, t);
    assert_eq!(cmds[2].target[0], 0.0, "+10 then −10 mm");
    assert!(cmds[2].target[4].abs() < 1e-6, "−15° then +15°");
    assert_eq!(m.correction().0, 2);
    // A stale Done right after the re-approach was commanded does not start closing …
    m.step(arm_state(0, ArmMode::Done, t), t);
    assert_eq!(m.phase(), Phase::Approach);
    // … the Done after its motion does.
    m.step(arm_state(0, ArmMode::Moving, t + 10 * MS), t + 10 * MS);
    m.step(arm_state(0, ArmMode::Done, t + 900 * MS), t + 900 * MS);
    assert_eq!(m.phase(), Phase::Close);
    assert_eq!(m.counts().corrections, 2);
}

#[test]
fn gives_up_after_max_corrections() {
    let mut m = machine(CorrectionStrategy::Rotation, 2);
    let mut t = start(&mut m);
    for _ in 0..2 {
        t = react(&mut m, 0, t).1;
        m.step(arm_state(0, ArmMode::Moving, t), t);
    }
    m.step(collision(0, t), t + MS);
    assert_eq!(m.phase(), Phase::Failed);
    assert_eq!(m.counts().picks_failed, 1);
    // The next pick starts without the offset.
    m.step(Input::Tick, t + 2 * MS);
    let out = m.step(arm_state(0, ArmMode::Idle, t + 5000 * MS), t + 5000 * MS);
    assert_eq!(m.phase(), Phase::Approach);
    assert_eq!(out.arm.unwrap().target, [0.0; 6]);
    assert_eq!(m.correction(), (0, [0.0; 6]));
}

#[test]
fn collisions_are_ignored_when_off_or_tactile_only() {
    let mut m = machine(CorrectionStrategy::Off, 4);
    let t = start(&mut m);
    assert!(m.step(collision(0, t), t).arm.is_none());
    assert_eq!(m.phase(), Phase::Approach);
    let mut m = GraspMachine::new(&GraspParams {
        sensing: Sensing::Tactile,
        start_delay_ms: 0,
        ..GraspParams::default()
    });
    let t = start(&mut m);
    assert!(m.step(collision(0, t), t).arm.is_none());
    assert_eq!(m.phase(), Phase::Approach);
}

#[test]
fn bad_correction_params_are_rejected() {
    let p = GraspParams {
        retreat_mm: -1.0,
        ..GraspParams::default()
    };
    let e = p.validate().unwrap_err();
    assert_eq!(e.key, "retreat_mm", "{e}");
}
