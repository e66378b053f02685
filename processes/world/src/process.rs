//! The simulated cell as a graph process ([`runtime::contract::Process`]).
//!
//! Periodic at the entry's period (the physics rate, ≥ 1 kHz). Each release advances the
//! cell to the executor's clock since the first release (CLOCK_MONOTONIC on the realtime
//! executor, the virtual time on the other; after a stall longer than 100 ms the cell skips
//! ahead instead of racing through the backlog). It takes `world/hand_drive` and
//! `world/arm_drive` at its releases; sends `world/hand_state` and `world/arm_state` every
//! release and `world/truth`, `world/scene`, `world/tactile` at `publish_hz` (≤ 1000), every
//! stamp the simulated capture time on the executor's clock. With `grasp/phase` as an input it
//! presents the next object of `objects` when a pick ends.

use bytemuck::Zeroable;
use runtime::contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use runtime::{Flow, Invalid, ProcessSpec, Release};
use shm_types::{ArmCommand, GripCommand, Phase, PhaseEvent, Stamp, TactileSample, service};

use crate::params::WorldParams;
use crate::{ObjectSpec, PullPulser, World, WorldConfig};

/// A stall longer than this is skipped, not caught up, ns.
const MAX_CATCH_UP_NS: u64 = 100_000_000;

/// The `world` process.
pub struct WorldProcess {
    cfg: WorldConfig,
    world: World,
    picks: Vec<(u32, ObjectSpec)>,
    repeat: bool,
    current: usize,
    presented: u64,
    pulser: Option<PullPulser>,
    publish_ns: u64,
    next_publish_ns: u64,
    /// The executor's clock at the cell's time 0 (set at the first release).
    start_ns: Option<u64>,
    forces: [f32; shm_types::MAX_TACTELS],
    arm_refused: u64,
}

impl std::fmt::Debug for WorldProcess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldProcess")
            .field("object", &self.picks[self.current].1.name)
            .field("now_ns", &self.world.now_ns())
            .finish_non_exhaustive()
    }
}

impl WorldProcess {
    /// A cell presenting `object` alone, configured by `cfg` (the trials' cell: the protocol
    /// chooses the object and the seed); `publish_hz` as in the params.
    pub fn presenting(cfg: &WorldConfig, object: &ObjectSpec, publish_hz: f64) -> WorldProcess {
        WorldProcess::with_picks(
            cfg.clone(),
            vec![(0, object.clone())],
            false,
            publish_hz,
            None,
        )
    }

    fn with_picks(
        cfg: WorldConfig,
        picks: Vec<(u32, ObjectSpec)>,
        repeat: bool,
        publish_hz: f64,
        pulser: Option<PullPulser>,
    ) -> WorldProcess {
        let world = World::with_id(&cfg, &picks[0].1, picks[0].0);
        WorldProcess {
            cfg,
            world,
            picks,
            repeat,
            current: 0,
            presented: 0,
            pulser,
            publish_ns: (1e9 / publish_hz.clamp(1.0, 1000.0)) as u64,
            next_publish_ns: 0,
            start_ns: None,
            forces: [0.0; shm_types::MAX_TACTELS],
            arm_refused: 0,
        }
    }

    /// The cell (its ground truth, its state).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The cell, to change (a trial's disturbance).
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Presents the next object when `e` ends a pick (Release or Failed → Idle).
    fn on_phase(&mut self, e: &PhaseEvent, now_ns: u64) {
        let ended = e.to == Phase::Idle.code()
            && (e.from == Phase::Release.code() || e.from == Phase::Failed.code());
        if !ended || !(self.current + 1 < self.picks.len() || self.repeat) {
            return;
        }
        self.current = (self.current + 1) % self.picks.len();
        self.presented += 1;
        let (id, spec) = &self.picks[self.current];
        let next = WorldConfig {
            seed: self.cfg.seed.wrapping_add(self.presented),
            ..self.cfg.clone()
        };
        self.world = World::with_id(&next, spec, *id);
        if let Some(pulser) = &mut self.pulser {
            pulser.reset();
            let (applied, skipped) = pulser.counts();
            tracing::info!("pull pulses so far: {applied} applied, {skipped} skipped");
        }
        self.start_ns = Some(now_ns);
        self.next_publish_ns = 0;
        tracing::info!(
            "next object: {} ({} of {})",
            spec.name,
            self.current + 1,
            self.picks.len()
        );
    }
}

impl Process for WorldProcess {
    const KIND: &'static str = "world";
    type Params = WorldParams;
    const PORTS: Ports = Ports {
        // The cell reads its drives at its own (physics) rate: nothing it reads wakes it.
        inputs: &[
            InPort::optional(service::WORLD_HAND_DRIVE).quiet(),
            InPort::optional(service::WORLD_ARM_DRIVE).quiet(),
            InPort::optional(service::PHASE).quiet(),
        ],
        outputs: &[
            service::WORLD_TRUTH,
            service::WORLD_SCENE,
            service::WORLD_TACTILE,
            service::WORLD_HAND_STATE,
            service::WORLD_ARM_STATE,
        ],
    };

    fn new(p: &WorldParams, entry: &ProcessSpec) -> Result<Self, Invalid> {
        let Release::Periodic(period) = entry.release else {
            return Err(Invalid::new(
                "",
                "a world process needs a period (its physics rate, e.g. \"1 ms\")",
            ));
        };
        let physics_hz = (1.0 / period.as_secs_f64()).round() as u32;
        let cfg = p
            .config(physics_hz)
            .map_err(|e| Invalid::new(e.key, e.message))?;
        let library = p
            .library()
            .map_err(|e| Invalid::new("objects_file", e.to_string()))?;
        let picks = p
            .sequence(&library)
            .map_err(|e| Invalid::new(e.key, e.message))?;
        if (picks.len() > 1 || p.repeat_objects)
            && !entry.inputs.iter().any(|i| i.topic == service::PHASE)
        {
            return Err(Invalid::new(
                "objects",
                format!(
                    "lists {} objects{}; add grasp/phase as an input so the cell knows when a pick ends",
                    picks.len(),
                    if p.repeat_objects { " to repeat" } else { "" }
                ),
            ));
        }
        Ok(WorldProcess::with_picks(
            cfg,
            picks,
            p.repeat_objects,
            p.publish_hz,
            p.pull_pulses.as_ref().map(PullPulser::new),
        ))
    }

    fn step(
        &mut self,
        wake: Wake,
        now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<Flow, StepError> {
        if wake == Wake::Input {
            return Ok(Flow::Continue);
        }
        self.start_ns.get_or_insert(now_ns);
        while let Some(c) = inbox.next::<GripCommand>(service::WORLD_HAND_DRIVE)? {
            self.world.apply_grip(&c);
        }
        while let Some(c) = inbox.next::<ArmCommand>(service::WORLD_ARM_DRIVE)? {
            if !self.world.apply_arm(&c) {
                tracing::warn!(
                    "arm command not applied: kind {} segment {} (no such segment)",
                    c.kind,
                    c.segment
                );
            }
        }
        let refused = inbox.rejected_total(service::WORLD_ARM_DRIVE);
        if refused > self.arm_refused {
            tracing::warn!(
                "arm command rejected by the input checks: {} ({refused} so far)",
                refused - self.arm_refused
            );
            self.arm_refused = refused;
        }
        while let Some(e) = inbox.next::<PhaseEvent>(service::PHASE)? {
            self.on_phase(&e, now_ns);
        }
        let start = self
            .start_ns
            .expect("set at the first release, reset by a new object");
        let target = now_ns.saturating_sub(start);
        let behind = target.saturating_sub(self.world.now_ns());
        self.world.advance(behind.min(MAX_CATCH_UP_NS));
        if let Some(pulser) = &mut self.pulser {
            pulser.step(&mut self.world);
        }
        let sim_ns = start + self.world.now_ns();
        let mut hand = self.world.hand_state();
        hand.applied_ns = sim_ns;
        out.send(service::WORLD_HAND_STATE, hand)?;
        let mut arm = self.world.arm_state();
        arm.stamp = Stamp::captured_at(sim_ns);
        out.send(service::WORLD_ARM_STATE, arm)?;
        if self.world.now_ns() >= self.next_publish_ns {
            self.next_publish_ns = self.world.now_ns() + self.publish_ns;
            let mut truth = self.world.truth();
            truth.stamp = Stamp::captured_at(sim_ns);
            out.send(service::WORLD_TRUTH, truth)?;
            let mut scene = self.world.scene();
            scene.stamp = Stamp::captured_at(sim_ns);
            out.send(service::WORLD_SCENE, scene)?;
            let n = self.world.tactile(&mut self.forces);
            let mut sample = TactileSample::zeroed();
            sample.stamp = Stamp::captured_at(sim_ns);
            sample.n_tactels = n as u32;
            sample.force_n[..n].copy_from_slice(&self.forces[..n]);
            out.send(service::WORLD_TACTILE, sample)?;
        }
        Ok(Flow::Continue)
    }
}
