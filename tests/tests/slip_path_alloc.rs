//! Heap allocations inside the slip-path steps (issue 9, part 5): the tactile sim backend's
//! reading path (`tactile::from_world` + `Reading::to_sample`), `slip::Regulator::step`,
//! `grasp::GraspMachine::step` and `actuator::safety::SafetyLayer::step`, counted by a global
//! allocator while a tactile-only pick runs on the simulated world and the world pulls the held
//! object so that the regulator detects slips and the grasp machine tightens.
//!
//! Only the calls of these steps are counted (a thread-local flag arms the counter around each
//! call); the world, the harness and the test framework may allocate as they like. After a
//! warm-up of the first cycles every step must allocate nothing.

#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use actuator::backend::sim::SimHand;
use actuator::safety::{SafetyConfig, SafetyLayer, ServoAction, ServoState};
use bytemuck::Zeroable;
use grasp::{GraspMachine, GraspParams, Input, Outputs, Sensing};
use shm_types::{ActuatorState, Phase, Stamp, TactileSample, WorldTruth};
use slip::{Regulator, SlipParams};
use world::{World, WorldConfig};

/// Counts allocations (alloc, alloc_zeroed, realloc) made while the calling thread is armed.
struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if ARMED.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every method forwards to `System` unchanged; the counting touches only an atomic and
// a const-initialised thread-local `Cell<bool>`, neither of which allocates.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` with the counter armed; returns its result and the allocations it made.
fn counted<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (r, ALLOCATIONS.load(Ordering::Relaxed) - before)
}

const MS: u64 = 1_000_000;
const PERIOD_NS: u64 = 10 * MS;
/// Cycles (of 10 ms) not counted: the first calls of every step.
const WARM_UP_CYCLES: u64 = 20;

/// Allocations per step after the warm-up, and how often each step ran.
#[derive(Debug, Default)]
struct Tally {
    allocations: [u64; 4],
    calls: [u64; 4],
}

const NAMES: [&str; 4] = [
    "tactile from_world + to_sample",
    "slip::Regulator::step",
    "grasp::GraspMachine::step",
    "actuator::safety::SafetyLayer::step",
];

struct Cell100Hz {
    world: World,
    slip: Regulator,
    grasp: GraspMachine,
    safety: SafetyLayer,
    tally: Tally,
    counting: bool,
    last_grip: Option<shm_types::GripCommand>,
    pending: Vec<Input>,
    seq: u64,
}

impl Cell100Hz {
    fn record(&mut self, which: usize, allocations: u64) {
        if self.counting {
            self.tally.allocations[which] += allocations;
            self.tally.calls[which] += 1;
        }
    }

    fn grasp_step(&mut self, input: Input, now: u64) {
        let (out, n) = counted(|| self.grasp.step(input, now));
        self.record(2, n);
        self.publish(out, now);
    }

    fn publish(&mut self, out: Outputs, now: u64) {
        if let Some(e) = out.phase {
            let (_, n) = counted(|| self.slip.on_phase(&e, now));
            self.record(1, n);
        }
        if let Some(a) = out.arm {
            self.world.apply_arm(&a);
        }
        if let Some(g) = out.grip {
            // As in the graph, the slip process reads the grip command (its blanking).
            if g.mode == shm_types::GripMode::Force.code() {
                let (_, n) = counted(|| self.slip.on_grip_command(g.force_n, g.stamp.origin_ns));
                self.record(1, n);
            }
            self.last_grip = Some(g);
            self.actuator_cycle(Some(g), now);
        }
    }

    fn actuator_cycle(&mut self, command: Option<shm_types::GripCommand>, now: u64) {
        let reading = self.world.hand_state();
        let servo = SimHand::servo_state(&reading);
        let (action, n) = counted(|| self.safety.step(command, &servo, now));
        self.record(3, n);
        self.world.apply_grip(&SimHand::drive_message(&action));
        self.pending
            .push(Input::Actuator(actuator_state(&action, &servo, now)));
    }

    fn periodic(&mut self, now: u64) {
        let world_sample = {
            let mut s = TactileSample::zeroed();
            s.n_tactels = self.world.tactile(&mut s.force_n) as u32;
            s.stamp = Stamp::captured_at(now);
            s
        };
        self.seq += 1;
        let seq = self.seq;
        let (sample, n) = counted(|| {
            let mut s = tactile::from_world(&world_sample, now).to_sample();
            s.stamp.seq = seq;
            s
        });
        self.record(0, n);
        let (state, n) = counted(|| self.slip.step(&sample, now));
        self.record(1, n);
        self.grasp_step(Input::Slip(state), now);
        let arm = self.world.arm_state();
        self.grasp_step(Input::Arm(arm), now);
        self.grasp_step(Input::Tick, now);
        // The actuator's servo cycle, refreshing the last command as the process does.
        self.actuator_cycle(self.last_grip, now);
        let pending = std::mem::take(&mut self.pending);
        for input in pending {
            self.grasp_step(input, now);
        }
    }
}

/// `ActuatorState` as the actuator process publishes it.
fn actuator_state(action: &ServoAction, servo: &ServoState, now_ns: u64) -> ActuatorState {
    let mut s = ActuatorState::zeroed();
    s.stamp = Stamp::captured_at(action.cause.origin_ns.max(1));
    s.command_seq = action.cause.seq;
    s.applied_ns = now_ns;
    s.position_rad = servo.position_rad;
    s.velocity_rad_s = servo.velocity_rad_s;
    s.force_n = servo.force_n;
    s.current_ma = servo.current_ma;
    s.mode = action.drive.mode.code();
    s.safety = action.safety.code();
    s.rejected = action.rejected.min(u64::from(u32::MAX)) as u32;
    s.hw_error = servo.hw_error;
    s
}

#[test]
fn slip_path_steps_allocate_nothing_after_warm_up() {
    let lib = world::objects::builtin();
    let object = world::objects::find(&lib, "boiled_egg_a")
        .unwrap()
        .1
        .clone();
    let world_cfg = WorldConfig::default();
    let geo = world::hand::FingerGeometry::default();
    let grasp_params = GraspParams {
        sensing: Sensing::Tactile,
        picks: 1,
        start_delay_ms: 200,
        // As the simulated cell's graph: a slow lift-off before the (here the world's default,
        // brisk) path, so the object is carried and the pulls meet a held grip.
        lift_off_mm: 8.0,
        lift_off_speed_mm_s: 5.0,
        ..GraspParams::default()
    };
    grasp_params.validate().unwrap();
    let slip_params = SlipParams {
        n_tactels: world_cfg.tactels,
        crush_guard_n: grasp_params.crush_guard_n,
        probe_ms: grasp_params.probe_ms,
        ..SlipParams::default()
    };
    let safety = SafetyConfig {
        crush_guard_n: grasp_params.crush_guard_n,
        hold_floor_n: grasp_params.hold_floor_n,
        open_position_rad: geo.q_open as f32,
        closed_position_rad: geo.q_closed as f32,
        ..SafetyConfig::default()
    };
    let mut cell = Cell100Hz {
        world: World::new(&world_cfg, &object),
        slip: Regulator::new(&slip_params).unwrap(),
        grasp: GraspMachine::new(&grasp_params),
        safety: SafetyLayer::new(safety).unwrap(),
        tally: Tally::default(),
        counting: false,
        last_grip: None,
        pending: Vec::with_capacity(16),
        seq: 0,
    };

    // Up to 20 s of virtual time; once the object is carried, the world pulls it in pulses of
    // 150 ms every 600 ms, so that it slips and the regulator and grasp machine react.
    let mut held_cycles = 0u64;
    let mut pulled = 0u32;
    for cycle in 0..2000u64 {
        let now = cycle * PERIOD_NS;
        cell.counting = cycle >= WARM_UP_CYCLES;
        cell.periodic(now);
        let held = cell.world.truth().flags & WorldTruth::HELD != 0;
        if held && cell.grasp.phase() == Phase::Transport {
            held_cycles += 1;
            let pull = held_cycles % 60 < 15;
            cell.world.pull(if pull { 1.5 } else { 0.0 });
            if pull && held_cycles.is_multiple_of(60) {
                pulled += 1;
            }
        } else {
            cell.world.pull(0.0);
        }
        if matches!(
            cell.grasp.phase(),
            Phase::Place | Phase::Release | Phase::Failed
        ) && held_cycles > 0
        {
            break;
        }
        for _ in 0..10 {
            cell.world.advance(MS);
        }
    }

    let counts = cell.grasp.counts();
    let tally = &cell.tally;
    let report: Vec<String> = (0..4)
        .map(|i| {
            format!(
                "{}: {} allocations in {} calls",
                NAMES[i], tally.allocations[i], tally.calls[i]
            )
        })
        .collect();
    eprintln!(
        "held {held_cycles} cycles, {pulled} pulls, {} tactile tightenings; {report:#?}",
        counts.tactile_tightenings
    );
    // The run exercised the slip path: the object was held and carried, pulled, and the
    // regulator's slip detection made the grasp machine tighten at least once.
    assert!(held_cycles > 0, "the object was never held; {report:?}");
    assert!(pulled > 0, "no pull while carrying; {report:?}");
    assert!(
        counts.tactile_tightenings > 0,
        "no tactile tightening: the slip path was not exercised ({counts:?}); {report:?}"
    );
    assert!(tally.calls.iter().all(|&c| c > 100), "{report:?}");
    assert_eq!(tally.allocations, [0; 4], "{report:?}");
}

#[test]
fn the_counter_sees_an_allocation() {
    // A wrong counter (never armed, wrong thread) would pass the test above for nothing.
    let (v, n) = counted(|| Vec::<u8>::with_capacity(64));
    drop(v);
    assert!(n >= 1, "a Vec::with_capacity(64) was not counted");
    let (_, n) = counted(|| 1 + 1);
    assert_eq!(n, 0);
}
