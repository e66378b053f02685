//! `deftgrip-world`: the simulated cell as a process. Wiring only: the physics is
//! [`world::World`].
//!
//! Periodic at the graph's period (the physics rate, ≥ 1 kHz), paced to CLOCK_MONOTONIC; each
//! release advances the virtual clock to the wall clock since start. Subscribes
//! `world/hand_drive` and `world/arm_drive`; publishes `world/hand_state` and
//! `world/arm_state` every step and `world/truth`, `world/scene`, `world/tactile` at
//! `publish_hz` (≤ 1000). Stamps carry the simulated capture time mapped onto CLOCK_MONOTONIC.

use std::process::ExitCode;

use bytemuck::Zeroable;
use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::{Input, Output, Release, RuntimeError};
use shm_types::{
    ActuatorState, ArmCommand, ArmState, GripCommand, Phase, PhaseEvent, ProcessState, SceneState,
    Stamp, TactileSample, WorldTruth, service,
};
use world::params::WorldParams;
use world::{PullPulser, World, WorldConfig};

fn other(e: impl std::fmt::Display) -> RuntimeError {
    RuntimeError::Other(e.to_string())
}

fn main() -> ExitCode {
    runtime::process::main("world", |ctx| {
        let p: WorldParams = ctx.params()?;
        let Release::Periodic(period) = ctx.spec.release else {
            return Err(other(format!(
                "process \"{}\" needs a period (the physics rate)",
                ctx.spec.name
            )));
        };
        let physics_hz = (1.0 / period.as_secs_f64()).round() as u32;
        let cfg = p
            .config(physics_hz)
            .map_err(|e| other(format!("{}.{e}", ctx.spec.name)))?;
        let library = p.library().map_err(RuntimeError::Config)?;
        let picks = p
            .sequence(&library)
            .map_err(|e| other(format!("{}.{e}", ctx.spec.name)))?;
        let mut current = 0usize;
        let mut presented = 0u64;
        let mut world = World::with_id(&cfg, &picks[0].1, picks[0].0);
        let phase_in: Option<Input<PhaseEvent>> = if ctx
            .spec
            .inputs
            .iter()
            .any(|i| i.topic == service::PHASE)
        {
            Some(Input::new(&ctx.node, service::PHASE, None)?)
        } else if picks.len() > 1 || p.repeat_objects {
            return Err(other(format!(
                "{}: `objects` lists {} objects{}; add grasp/phase as an input so the cell knows when a pick ends",
                ctx.spec.name,
                picks.len(),
                if p.repeat_objects { " to repeat" } else { "" }
            )));
        } else {
            None
        };

        let max_age = |topic| {
            ctx.spec
                .inputs
                .iter()
                .find(|i| i.topic == topic)
                .and_then(|i| i.max_age)
        };
        let grip_in: Input<GripCommand> = Input::new(
            &ctx.node,
            service::WORLD_HAND_DRIVE,
            max_age(service::WORLD_HAND_DRIVE),
        )?;
        let arm_in: Input<ArmCommand> = Input::new(
            &ctx.node,
            service::WORLD_ARM_DRIVE,
            max_age(service::WORLD_ARM_DRIVE),
        )?;
        let mut truth_out: Output<WorldTruth> = Output::new(&ctx.node, service::WORLD_TRUTH)?;
        let mut scene_out: Output<SceneState> = Output::new(&ctx.node, service::WORLD_SCENE)?;
        let mut tactile_out: Output<TactileSample> =
            Output::new(&ctx.node, service::WORLD_TACTILE)?;
        let mut hand_out: Output<ActuatorState> =
            Output::new(&ctx.node, service::WORLD_HAND_STATE)?;
        let mut arm_out: Output<ArmState> = Output::new(&ctx.node, service::WORLD_ARM_STATE)?;
        let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;

        let publish_ns = (1e9 / p.publish_hz.clamp(1.0, 1000.0)) as u64;
        let mut next_publish_ns = 0;
        let mut stats = loop_stats();
        let mut start_ns = runtime::monotonic_ns();
        let mut failure: Option<RuntimeError> = None;
        let mut forces = [0.0f32; shm_types::MAX_TACTELS];
        let max_catch_up_ns = 100_000_000;
        let mut pulser = p.pull_pulses.as_ref().map(PullPulser::new);
        run_periodic(period, ctx.spec.deadline, &[], &mut stats, |tick, stats| {
            let result = (|| -> Result<(), RuntimeError> {
                if tick.input {
                    return Ok(());
                }
                while let Some(c) = grip_in.receive(tick.now_ns)? {
                    world.apply_grip(&c);
                }
                let before = arm_in.counts();
                while let Some(c) = arm_in.receive(tick.now_ns)? {
                    if !world.apply_arm(&c) {
                        tracing::warn!(
                            "arm command not applied: kind {} segment {} (no such segment)",
                            c.kind,
                            c.segment
                        );
                    }
                }
                if let Some(lost) = arm_in.counts().rejected_since(&before) {
                    tracing::warn!("arm command rejected by the input checks: {lost}");
                }
                if let Some(phases) = &phase_in {
                    while let Some(e) = phases.receive(tick.now_ns)? {
                        let ended = e.to == Phase::Idle.code()
                            && (e.from == Phase::Release.code() || e.from == Phase::Failed.code());
                        if ended && (current + 1 < picks.len() || p.repeat_objects) {
                            current = (current + 1) % picks.len();
                            presented += 1;
                            let (id, spec) = &picks[current];
                            let next = WorldConfig {
                                seed: cfg.seed.wrapping_add(presented),
                                ..cfg.clone()
                            };
                            world = World::with_id(&next, spec, *id);
                            if let Some(pulser) = &mut pulser {
                                pulser.reset();
                                let (applied, skipped) = pulser.counts();
                                tracing::info!(
                                    "pull pulses so far: {applied} applied, {skipped} skipped"
                                );
                            }
                            start_ns = tick.now_ns;
                            next_publish_ns = 0;
                            tracing::info!(
                                "next object: {} ({} of {})",
                                spec.name,
                                current + 1,
                                picks.len()
                            );
                        }
                    }
                }
                // Virtual time follows the wall clock; after a stall longer than 100 ms the
                // cell skips ahead instead of racing through the backlog.
                let target = tick.now_ns.saturating_sub(start_ns);
                let behind = target.saturating_sub(world.now_ns());
                world.advance(behind.min(max_catch_up_ns));
                if let Some(pulser) = &mut pulser {
                    pulser.step(&mut world);
                }
                let sim_mono = start_ns + world.now_ns();
                let mut hand = world.hand_state();
                hand.applied_ns = sim_mono;
                hand_out.send(hand)?;
                let mut arm = world.arm_state();
                arm.stamp = Stamp::captured_at(sim_mono);
                arm_out.send(arm)?;
                if world.now_ns() >= next_publish_ns {
                    next_publish_ns = world.now_ns() + publish_ns;
                    let mut truth = world.truth();
                    truth.stamp = Stamp::captured_at(sim_mono);
                    truth_out.send(truth)?;
                    let mut scene = world.scene();
                    scene.stamp = Stamp::captured_at(sim_mono);
                    scene_out.send(scene)?;
                    let n = world.tactile(&mut forces);
                    let mut sample = TactileSample::zeroed();
                    sample.stamp = Stamp::captured_at(sim_mono);
                    sample.n_tactels = n as u32;
                    sample.force_n[..n].copy_from_slice(&forces[..n]);
                    tactile_out.send(sample)?;
                }
                liveness.tick(
                    tick.now_ns,
                    ProcessState::Running,
                    stats,
                    &[grip_in.counts(), arm_in.counts()],
                )
            })();
            match result {
                Ok(()) => Flow::Continue,
                Err(e) => {
                    failure = Some(e);
                    Flow::Stop
                }
            }
        })?;
        failure.map_or(Ok(()), Err)
    })
}
