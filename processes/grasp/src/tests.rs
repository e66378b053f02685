//! The phase machine driven through whole picks on a virtual clock.

use super::*;
use shm_types::{ArmCommandKind, SafetyState};

const MS: u64 = 1_000_000;

/// The papers' law: these picks check the phase machine against papers 000 and 001; the
/// evidence law has its own tests below and in `force`.
fn params(sensing: Sensing) -> GraspParams {
    GraspParams {
        sensing,
        start_delay_ms: 0,
        force: ForceParams {
            law: ForceLaw::Paper,
            ..ForceParams::default()
        },
        ..GraspParams::default()
    }
}

fn arm_state(segment: u32, mode: ArmMode, progress: f32, t: u64) -> Input {
    let mut a = ArmState::zeroed();
    a.stamp = Stamp::captured_at(t);
    a.segment = segment;
    a.mode = mode.code();
    a.progress = progress;
    Input::Arm(a)
}

fn actuator(force_n: f32, t: u64) -> Input {
    let mut a = ActuatorState::zeroed();
    a.stamp = Stamp::captured_at(t);
    a.applied_ns = t;
    a.force_n = force_n;
    a.safety = SafetyState::Normal.code();
    Input::Actuator(a)
}

fn vision(kind: VisionEventKind, index: u32, t: u64) -> Input {
    let mut e = VisionEvent::zeroed();
    e.stamp = Stamp::captured_at(t);
    e.kind = kind.code();
    e.index = index;
    Input::Vision(e)
}

fn slip(setpoint_n: f32, t: u64) -> Input {
    let mut s = SlipState::zeroed();
    s.stamp = Stamp::captured_at(t);
    s.setpoint_n = setpoint_n;
    s.flags = SlipState::CALIBRATED | SlipState::LIFTING;
    Input::Slip(s)
}

/// Runs the approach: returns the time the machine entered Close.
fn approach(m: &mut GraspMachine, t0: u64) -> u64 {
    let out = m.step(arm_state(0, ArmMode::Idle, 0.0, t0), t0);
    assert_eq!(m.phase(), Phase::Approach);
    let arm = out.arm.unwrap();
    assert_eq!((arm.kind, arm.segment), (ArmCommandKind::Run.code(), 0));
    let t = t0 + 1500 * MS;
    let out = m.step(arm_state(0, ArmMode::Done, 1.0, t), t);
    assert_eq!(m.phase(), Phase::Close);
    let g = out.grip.unwrap();
    assert_eq!(g.mode, GripMode::Close.code());
    assert_eq!(g.force_n, m.p.approach_force_limit_n);
    t
}

#[test]
fn a_vision_only_pick_follows_paper_000_fig_1() {
    let mut m = GraspMachine::new(&params(Sensing::Vision));
    let t = approach(&mut m, 0);
    // Contact (000 §III-C): keep closing with the grasp force limit.
    let out = m.step(
        vision(VisionEventKind::Contact, 0, t + 100 * MS),
        t + 110 * MS,
    );
    assert_eq!(m.phase(), Phase::Grasp);
    assert_eq!(
        out.phase.unwrap().stamp.origin_ns,
        t + 100 * MS,
        "the phase event carries the frame's stamp"
    );
    m.step(actuator(1.7, t + 150 * MS), t + 150 * MS);
    // IfG2 fires: stop closing, hold the force measured at that moment.
    let out = m.step(
        vision(VisionEventKind::StopClosing, 2, t + 200 * MS),
        t + 210 * MS,
    );
    assert_eq!(m.phase(), Phase::Transport, "vision-only skips the probe");
    assert_eq!(out.phase.unwrap().reason, 2);
    let g = out.grip.unwrap();
    assert_eq!((g.mode, g.force_n), (GripMode::Force.code(), 1.7));
    assert_eq!(out.arm.unwrap().segment, 1);
    // A slip event tightens by one step (000 §III-E) with the frame's stamp as cause.
    let out = m.step(vision(VisionEventKind::Slip, 0, t + 900 * MS), t + 905 * MS);
    let g = out.grip.unwrap();
    assert!((g.force_n - 2.0).abs() < 1e-6);
    assert_eq!(g.cause, CommandCause::VisionSlip.code());
    assert_eq!(g.stamp.origin_ns, t + 900 * MS);
    // Tactile states are ignored in the vision-only configuration.
    assert!(m.step(slip(5.0, t + 950 * MS), t + 950 * MS).grip.is_none());
    // Arrival at the last waypoint: open and release.
    m.step(
        arm_state(2, ArmMode::Moving, 0.5, t + 1000 * MS),
        t + 1000 * MS,
    );
    let out = m.step(
        arm_state(3, ArmMode::Done, 1.0, t + 3000 * MS),
        t + 3000 * MS,
    );
    assert_eq!(m.phase(), Phase::Place);
    let relax = out.grip.unwrap();
    assert_eq!(
        (relax.mode, relax.force_n),
        (GripMode::Force.code(), 0.0),
        "relax before opening"
    );
    let out = m.step(Input::Tick, t + 3600 * MS);
    assert_eq!(m.phase(), Phase::Release);
    assert_eq!(out.grip.unwrap().mode, GripMode::Open.code());
    m.step(Input::Tick, t + 4200 * MS);
    assert_eq!(m.phase(), Phase::Idle);
    assert_eq!(m.counts().picks_released, 1);
    assert_eq!(m.counts().vision_tightenings, 1);
    assert!(m.finished());
}

#[test]
fn a_tactile_pick_probes_then_follows_the_regulator_setpoint_below_the_guard() {
    let mut m = GraspMachine::new(&GraspParams {
        crush_guard_n: 2.0,
        ..params(Sensing::Tactile)
    });
    let t = approach(&mut m, 0);
    // Vision events mean nothing without vision.
    m.step(
        vision(VisionEventKind::Contact, 0, t + 10 * MS),
        t + 10 * MS,
    );
    assert_eq!(m.phase(), Phase::Close);
    // Contact from the grip force.
    m.step(actuator(0.2, t + 100 * MS), t + 100 * MS);
    assert_eq!(m.phase(), Phase::Grasp);
    // Closing stops at F_des = initial_force_n.
    let out = m.step(actuator(0.99, t + 300 * MS), t + 300 * MS);
    assert_eq!(m.phase(), Phase::Probe);
    assert_eq!(out.grip.unwrap().force_n, 1.0);
    assert_eq!(
        out.phase.unwrap().grip_n,
        1.0,
        "the probe event tells the regulator F_des"
    );
    // Probe for probe_ms, then transport.
    m.step(Input::Tick, t + 500 * MS);
    assert_eq!(m.phase(), Phase::Probe);
    let out = m.step(Input::Tick, t + 801 * MS);
    assert_eq!(m.phase(), Phase::Transport);
    assert_eq!(out.arm.unwrap().segment, 1);
    // The regulator raises F_G; the command carries the tactile sample's stamp.
    let out = m.step(slip(1.3, t + 900 * MS), t + 902 * MS);
    let g = out.grip.unwrap();
    assert_eq!(
        (g.force_n, g.cause, g.stamp.origin_ns),
        (1.3, CommandCause::TactileSlip.code(), t + 900 * MS)
    );
    // An unchanged setpoint sends nothing.
    assert!(m.step(slip(1.3, t + 910 * MS), t + 910 * MS).grip.is_none());
    // Above the crush guard: clamped at the guard, then nothing more.
    assert_eq!(
        m.step(slip(2.6, t + 920 * MS), t + 920 * MS)
            .grip
            .unwrap()
            .force_n,
        2.0
    );
    assert!(m.step(slip(3.0, t + 930 * MS), t + 930 * MS).grip.is_none());
    assert!(m.counts().guard_clamps >= 1);
    assert_eq!(m.grip_n(), 2.0);
}

#[test]
fn no_contact_within_the_timeout_fails_the_pick_and_opens() {
    let mut m = GraspMachine::new(&params(Sensing::Both));
    let t = approach(&mut m, 0);
    let out = m.step(Input::Tick, t + 6_001 * MS);
    assert_eq!(m.phase(), Phase::Failed);
    assert_eq!(out.grip.unwrap().mode, GripMode::Open.code());
    m.step(Input::Tick, t + 6_002 * MS);
    assert_eq!(m.phase(), Phase::Idle);
    assert_eq!(m.counts().picks_failed, 1);
}

#[test]
fn safe_hold_keeps_the_grip_and_freezes_the_arm() {
    let mut m = GraspMachine::new(&params(Sensing::Vision));
    let t = approach(&mut m, 0);
    m.step(vision(VisionEventKind::Contact, 0, t), t);
    m.step(actuator(1.2, t + MS), t + MS);
    m.step(
        vision(VisionEventKind::StopClosing, 1, t + 2 * MS),
        t + 2 * MS,
    );
    let out = m.step(Input::SafeHold, t + 3 * MS);
    assert_eq!(m.phase(), Phase::SafeHold);
    assert_eq!(out.arm.unwrap().kind, ArmCommandKind::Freeze.code());
    let g = out.grip.unwrap();
    assert_eq!((g.mode, g.force_n), (GripMode::Hold.code(), 1.2));
    // Nothing opens the hand in SafeHold.
    let out = m.step(arm_state(3, ArmMode::Done, 1.0, t + 10 * MS), t + 10 * MS);
    assert!(out.grip.is_none());
}

#[test]
fn the_next_pick_waits_for_a_fresh_arm() {
    let mut m = GraspMachine::new(&GraspParams {
        picks: 2,
        settle_ms: 100,
        ..params(Sensing::Vision)
    });
    m.step(Input::Tick, 0);
    assert_eq!(m.phase(), Phase::Idle, "no arm state yet");
    approach(&mut m, MS);
    assert_eq!(m.counts().picks_started, 1);
}

#[test]
fn params_out_of_range_are_refused_with_the_key() {
    let bad = GraspParams {
        initial_force_n: 9.0,
        ..GraspParams::default()
    };
    assert_eq!(bad.validate().unwrap_err().key, "initial_force_n");
    let bad = GraspParams {
        close_speed_rad_s: f32::NAN,
        ..GraspParams::default()
    };
    assert_eq!(bad.validate().unwrap_err().key, "close_speed_rad_s");
    assert!(GraspParams::default().validate().is_ok());
}

#[test]
fn the_standing_command_is_refreshed_with_a_fresh_stamp_for_the_actuator_watchdog() {
    let mut m = GraspMachine::new(&params(Sensing::Vision));
    let t = approach(&mut m, 0);
    // 10 ms later: too soon for a refresh.
    assert!(m.step(Input::Tick, t + 10 * MS).grip.is_none());
    let again = m
        .step(Input::Tick, t + 20 * MS)
        .grip
        .expect("refreshed after refresh_ms");
    assert_eq!(again.mode, GripMode::Close.code());
    assert_eq!(
        again.stamp.origin_ns,
        t + 20 * MS,
        "a refresh answers no input: fresh stamp"
    );
    assert_eq!(again.cause, CommandCause::Phase.code());
    // A new command resets the refresh clock; inputs other than Tick never refresh.
    m.step(
        vision(VisionEventKind::Contact, 0, t + 25 * MS),
        t + 25 * MS,
    );
    assert!(m.step(Input::Tick, t + 35 * MS).grip.is_none());
    assert!(m.step(slip(0.0, t + 50 * MS), t + 50 * MS).grip.is_none());
    assert_eq!(
        m.step(Input::Tick, t + 50 * MS).grip.unwrap().mode,
        GripMode::Close.code()
    );
}

#[test]
fn a_machine_started_on_a_held_object_adopts_the_grip_and_never_opens() {
    // The grasp process restarted in transport: the actuator states show 2.1 N applied.
    let mut m = GraspMachine::new(&params(Sensing::Both));
    for k in 0..ADOPT_STATES - 1 {
        assert!(m.step(actuator(2.1, 0), u64::from(k) * MS).grip.is_none());
        assert_eq!(m.phase(), Phase::Idle);
    }
    let out = m.step(actuator(2.1, 0), 0);
    assert_eq!(m.phase(), Phase::SafeHold);
    let g = out.grip.unwrap();
    assert_eq!(g.mode, GripMode::Hold.code());
    assert!((g.force_n - 2.1).abs() < 1e-6, "{}", g.force_n);
    assert_eq!(out.arm.unwrap().kind, ArmCommandKind::Freeze.code());
    // An arm at rest before its approach does not start a pick, and no command ever opens.
    for k in 1..200u64 {
        let t = k * 10 * MS;
        for input in [
            arm_state(0, ArmMode::Idle, 0.0, t),
            Input::Tick,
            slip(0.0, t),
        ] {
            let out = m.step(input, t);
            assert!(
                out.grip.is_none_or(|g| g.mode == GripMode::Hold.code()),
                "{out:?}"
            );
            assert!(
                out.arm.is_none_or(|a| a.kind != ArmCommandKind::Run.code()),
                "{out:?}"
            );
        }
    }
    assert_eq!(m.phase(), Phase::SafeHold);
    assert_eq!(m.counts().picks_started, 0);
}

#[test]
fn a_machine_started_on_an_empty_hand_picks_as_usual() {
    let mut m = GraspMachine::new(&params(Sensing::Both));
    m.step(actuator(0.0, 0), 0);
    assert_eq!(m.phase(), Phase::Idle);
    approach(&mut m, MS);
}

#[test]
fn noise_of_an_open_hand_is_not_a_held_grip() {
    // The open hand's force estimate: noise around zero with readings above the contact force
    // (0.15 N) but below the hold floor (0.2 N), and single spikes above it, between zeros.
    let mut m = GraspMachine::new(&params(Sensing::Both));
    for (k, f) in [
        0.0, 0.18, 0.25, 0.0, 0.5, 0.0, 0.18, 0.18, 0.18, 0.18, 0.18, 0.18,
    ]
    .iter()
    .enumerate()
    {
        m.step(actuator(*f, 0), k as u64 * MS);
        assert_eq!(m.phase(), Phase::Idle, "reading {k}: {f} N");
    }
    approach(&mut m, 20 * MS);
}

#[test]
fn a_hold_order_before_the_first_actuator_state_still_adopts_the_grip_found() {
    let mut m = GraspMachine::new(&params(Sensing::Both));
    let out = m.step(Input::SafeHold, 0);
    assert_eq!(m.phase(), Phase::SafeHold);
    assert_eq!(out.grip.unwrap().force_n, m.p.hold_floor_n);
    for k in 1..ADOPT_STATES {
        assert!(m.step(actuator(1.8, MS), u64::from(k) * MS).grip.is_none());
    }
    let out = m.step(actuator(1.8, MS), MS);
    let g = out.grip.unwrap();
    assert_eq!(g.mode, GripMode::Hold.code());
    assert!((g.force_n - 1.8).abs() < 1e-6, "{}", g.force_n);
    // Once: later states change nothing.
    assert!(m.step(actuator(1.5, 2 * MS), 2 * MS).grip.is_none());
    assert_eq!(m.phase(), Phase::SafeHold);
}

#[test]
fn safe_hold_freezes_an_arm_that_moves_again() {
    let mut m = GraspMachine::new(&params(Sensing::Both));
    for _ in 0..ADOPT_STATES {
        m.step(actuator(2.0, 0), 0);
    }
    assert_eq!(m.phase(), Phase::SafeHold);
    // At rest or frozen: nothing to do.
    assert!(
        m.step(arm_state(1, ArmMode::Frozen, 0.4, MS), MS)
            .arm
            .is_none()
    );
    // The supervisor's Resume let the arm go on along its segment: frozen again.
    let out = m.step(arm_state(1, ArmMode::Moving, 0.41, 2 * MS), 2 * MS);
    assert_eq!(out.arm.unwrap().kind, ArmCommandKind::Freeze.code());
    assert!(out.grip.is_none());
    assert_eq!(m.phase(), Phase::SafeHold);
}

/// A tactile pick up to the start of its transport; returns that time.
fn to_transport(m: &mut GraspMachine) -> u64 {
    let t = approach(m, 0);
    m.step(actuator(0.2, t + 100 * MS), t + 100 * MS);
    m.step(actuator(0.99, t + 300 * MS), t + 300 * MS);
    assert_eq!(m.phase(), Phase::Probe);
    let out = m.step(Input::Tick, t + 801 * MS);
    assert_eq!(m.phase(), Phase::Transport);
    assert_eq!(out.arm.unwrap().segment, 1);
    t + 801 * MS
}

#[test]
fn a_lost_lift_command_is_sent_again_until_the_arm_moves() {
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    let t = to_transport(&mut m);
    // The arm still reports the end of the approach: the lift never arrived.
    m.step(arm_state(0, ArmMode::Done, 1.0, t + 100 * MS), t + 100 * MS);
    assert!(m.step(Input::Tick, t + 240 * MS).arm.is_none(), "not yet");
    let out = m.step(Input::Tick, t + 250 * MS);
    let again = out.arm.expect("sent again after arm_ack_ms");
    assert_eq!(
        (again.kind, again.segment, again.stamp.origin_ns),
        (ArmCommandKind::Run.code(), 1, t + 250 * MS)
    );
    assert_eq!(m.counts().arm_resends, 1);
    // The arm answers: no more resends, and the pick goes on to the place pose.
    m.step(
        arm_state(1, ArmMode::Moving, 0.1, t + 300 * MS),
        t + 300 * MS,
    );
    for k in 1..20 {
        assert!(m.step(Input::Tick, t + (300 + 100 * k) * MS).arm.is_none());
    }
    assert_eq!(m.counts().arm_resends, 1);
    m.step(
        arm_state(2, ArmMode::Done, 1.0, t + 3000 * MS),
        t + 3000 * MS,
    );
    assert_eq!(m.phase(), Phase::Place);
}

#[test]
fn an_arm_that_never_answers_the_lift_leaves_the_object_held_in_safe_hold() {
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    let t = to_transport(&mut m);
    let held = m.grip_n();
    let mut sent = 1;
    let mut last = None;
    for k in 1..=40 {
        let out = m.step(Input::Tick, t + k * 50 * MS);
        if let Some(a) = out.arm {
            if a.kind == ArmCommandKind::Run.code() {
                sent += 1;
            }
            last = Some(a);
        }
        if let Some(g) = out.grip {
            assert_ne!(g.mode, GripMode::Open.code(), "never opens with the object");
        }
    }
    assert_eq!(
        sent,
        1 + m.p.arm_resends,
        "the lift sent arm_resends more times"
    );
    assert_eq!(m.phase(), Phase::SafeHold);
    assert_eq!(last.unwrap().kind, ArmCommandKind::Freeze.code());
    assert_eq!(m.grip_n(), held);
    assert_eq!(m.counts().arm_unanswered, 1);
}

#[test]
fn an_approach_the_arm_never_starts_fails_the_pick() {
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    m.step(arm_state(0, ArmMode::Idle, 0.0, 0), 0);
    assert_eq!(m.phase(), Phase::Approach);
    let mut t = 0;
    while m.phase() == Phase::Approach && t < 5_000 * MS {
        t += 10 * MS;
        m.step(Input::Tick, t);
    }
    assert_eq!(m.phase(), Phase::Failed);
    assert_eq!(m.counts().arm_resends, m.p.arm_resends);
    assert!(t >= 4 * 250 * MS, "gave up only after every resend: {t}");
}

#[test]
fn an_arm_already_moving_is_not_watched() {
    let mut m = GraspMachine::new(&GraspParams {
        sensing: Sensing::Both,
        ..params(Sensing::Both)
    });
    m.step(arm_state(0, ArmMode::Idle, 0.0, 0), 0);
    m.step(arm_state(0, ArmMode::Moving, 0.5, 20 * MS), 20 * MS);
    // A collision mid-approach: the retreat goes to a moving arm, which stays Moving.
    let out = m.step(vision(VisionEventKind::Collision, 1, 30 * MS), 30 * MS);
    assert_eq!(out.arm.unwrap().kind, ArmCommandKind::Retreat.code());
    for k in 1..10 {
        assert!(m.step(Input::Tick, (30 + 100 * k) * MS).arm.is_none());
    }
}

#[test]
fn the_operators_resume_leaves_safe_hold_for_the_transport_it_interrupted() {
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    let t = to_transport(&mut m);
    m.step(arm_state(1, ArmMode::Moving, 0.2, t + 10 * MS), t + 10 * MS);
    let held = m.grip_n();
    m.step(Input::SafeHold, t + 20 * MS);
    assert_eq!(m.phase(), Phase::SafeHold);
    // The supervisor's own Resume (the fault is over) lets the arm go: frozen again.
    let out = m.step(arm_state(1, ArmMode::Moving, 0.3, t + 30 * MS), t + 30 * MS);
    assert_eq!(out.arm.unwrap().kind, ArmCommandKind::Freeze.code());
    m.step(arm_state(1, ArmMode::Frozen, 0.3, t + 35 * MS), t + 35 * MS);
    // The operator's resume: back in Transport, the grip it had, its own freeze lifted.
    let out = m.step(Input::Resume, t + 40 * MS);
    assert_eq!(m.phase(), Phase::Transport);
    let g = out.grip.unwrap();
    assert_eq!((g.mode, g.force_n), (GripMode::Force.code(), held));
    assert_eq!(g.cause, CommandCause::Operator.code());
    let a = out.arm.unwrap();
    assert_eq!((a.kind, a.segment), (ArmCommandKind::Resume.code(), 1));
    let out = m.step(arm_state(1, ArmMode::Moving, 0.4, t + 50 * MS), t + 50 * MS);
    assert!(out.arm.is_none());
    // On to the place pose and the release, as any pick.
    m.step(
        arm_state(3, ArmMode::Done, 1.0, t + 2000 * MS),
        t + 2000 * MS,
    );
    assert_eq!(m.phase(), Phase::Place);
}

#[test]
fn a_machine_that_adopted_a_grip_it_knows_nothing_of_stays_in_safe_hold_on_resume() {
    let mut m = GraspMachine::new(&params(Sensing::Both));
    for _ in 0..ADOPT_STATES {
        m.step(actuator(2.0, 0), 0);
    }
    assert_eq!(m.phase(), Phase::SafeHold);
    let out = m.step(Input::Resume, MS);
    assert_eq!(m.phase(), Phase::SafeHold);
    assert!(out.grip.is_none() && out.phase.is_none());
}

#[test]
fn stop_places_the_object_in_the_hand_then_ends_the_job_and_place_waits() {
    for end in [true, false] {
        let mut p = params(Sensing::Tactile);
        p.picks = 5;
        let mut m = GraspMachine::new(&p);
        let t = to_transport(&mut m);
        m.step(Input::Finish { end }, t + 10 * MS);
        // The pick goes on to its place pose and release.
        assert_eq!(m.phase(), Phase::Transport);
        m.step(arm_state(1, ArmMode::Moving, 0.5, t + 20 * MS), t + 20 * MS);
        m.step(
            arm_state(3, ArmMode::Done, 1.0, t + 2000 * MS),
            t + 2000 * MS,
        );
        assert_eq!(m.phase(), Phase::Place);
        m.step(Input::Tick, t + 2600 * MS);
        m.step(Input::Tick, t + 3200 * MS);
        assert_eq!(m.phase(), Phase::Idle);
        assert_eq!(m.counts().picks_released, 1);
        // No new approach however long it waits, with a fresh arm at rest.
        m.step(
            arm_state(0, ArmMode::Idle, 0.0, t + 9000 * MS),
            t + 9000 * MS,
        );
        m.step(Input::Tick, t + 20_000 * MS);
        assert_eq!(m.phase(), Phase::Idle);
        assert_eq!(m.finished(), end, "stop ends the job, place waits");
        if !end {
            // place, then resume: the next pick starts.
            m.step(Input::Resume, t + 20_001 * MS);
            m.step(Input::Tick, t + 30_000 * MS);
            assert_eq!(m.phase(), Phase::Approach);
        }
    }
}

/// An actuator state of a hand holding at `force_n` with these safety, mode and `hw_error`.
fn actuator_with(
    force_n: f32,
    safety: SafetyState,
    mode: GripMode,
    hw_error: u32,
    t: u64,
) -> Input {
    let Input::Actuator(mut a) = actuator(force_n, t) else {
        unreachable!()
    };
    a.safety = safety.code();
    a.mode = mode.code();
    a.hw_error = hw_error;
    Input::Actuator(a)
}

#[test]
fn torque_off_in_transport_is_a_safe_hold_that_freezes_the_arm_and_goes_no_further() {
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    let t = to_transport(&mut m);
    m.step(arm_state(1, ArmMode::Moving, 0.2, t + 10 * MS), t + 10 * MS);
    let held = m.grip_n();
    assert!(held > 0.0);
    // The actuator turned torque off (an overheating servo): the machine does not carry on.
    let out = m.step(
        actuator_with(
            0.0,
            SafetyState::ReleasePower,
            GripMode::ReleasePower,
            0x04,
            t + 20 * MS,
        ),
        t + 20 * MS,
    );
    assert_eq!(m.phase(), Phase::SafeHold);
    assert_eq!(out.arm.unwrap().kind, ArmCommandKind::Freeze.code());
    let g = out.grip.unwrap();
    assert_eq!((g.mode, g.force_n), (GripMode::Hold.code(), held));
    assert_eq!(g.cause, CommandCause::Safety.code());
    let e = out.phase.unwrap();
    assert_eq!(
        (e.from, e.to),
        (Phase::Transport.code(), Phase::SafeHold.code())
    );
    assert_eq!(m.counts().actuator_faults, 1);
    // The arm reaching the place pose does not start the place or the release: nothing opens.
    let out = m.step(
        arm_state(3, ArmMode::Done, 1.0, t + 2000 * MS),
        t + 2000 * MS,
    );
    assert_eq!(m.phase(), Phase::SafeHold);
    assert!(out.grip.is_none_or(|g| g.mode != GripMode::Open.code()));
    // Further fault states change nothing and are not counted again.
    m.step(
        actuator_with(
            0.0,
            SafetyState::ReleasePower,
            GripMode::ReleasePower,
            0x04,
            t + 2010 * MS,
        ),
        t + 2010 * MS,
    );
    assert_eq!(m.counts().actuator_faults, 1);
    // The operator's resume goes back to the transport it interrupted.
    m.step(Input::Resume, t + 3000 * MS);
    assert_eq!(m.phase(), Phase::Transport);
}

#[test]
fn a_servo_fault_while_holding_is_a_safe_hold_and_a_missed_answer_is_not() {
    // One cycle without an answer (bit 9) or a Bus Watchdog trip report (bit 8): transient,
    // the actuator does not fault on them, and the transport goes on.
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    let t = to_transport(&mut m);
    for (k, bits) in [1u32 << 9, 1 << 8].into_iter().enumerate() {
        let at = t + (10 + k as u64) * MS;
        m.step(
            actuator_with(1.0, SafetyState::Normal, GripMode::Force, bits, at),
            at,
        );
        assert_eq!(m.phase(), Phase::Transport, "bits {bits:#x}");
    }
    assert_eq!(m.counts().actuator_faults, 0);
    // The servo bus silent beyond the actuator's bound (bit 10): the grip held, the arm frozen.
    let out = m.step(
        actuator_with(1.0, SafetyState::Hold, GripMode::Hold, 1 << 10, t + 20 * MS),
        t + 20 * MS,
    );
    assert_eq!(m.phase(), Phase::SafeHold);
    assert_eq!(out.arm.unwrap().kind, ArmCommandKind::Freeze.code());
    assert_eq!(m.counts().actuator_faults, 1);

    // The overload bit (5) in Probe, before the lift: SafeHold, no transport starts.
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    let t = approach(&mut m, 0);
    m.step(actuator(0.2, t + 100 * MS), t + 100 * MS);
    m.step(actuator(0.99, t + 300 * MS), t + 300 * MS);
    assert_eq!(m.phase(), Phase::Probe);
    m.step(
        actuator_with(
            0.99,
            SafetyState::Hold,
            GripMode::Hold,
            1 << 5,
            t + 310 * MS,
        ),
        t + 310 * MS,
    );
    assert_eq!(m.phase(), Phase::SafeHold);
    let out = m.step(Input::Tick, t + 1000 * MS);
    assert!(out.arm.is_none_or(|a| a.kind != ArmCommandKind::Run.code()));
    assert_eq!(m.phase(), Phase::SafeHold);

    // Before anything is held (Close), a fault does not put the machine in SafeHold.
    let mut m = GraspMachine::new(&params(Sensing::Tactile));
    let t = approach(&mut m, 0);
    m.step(
        actuator_with(0.0, SafetyState::Hold, GripMode::Hold, 1 << 5, t + 10 * MS),
        t + 10 * MS,
    );
    assert_eq!(m.phase(), Phase::Close);
    assert_eq!(m.counts().actuator_faults, 0);
}
