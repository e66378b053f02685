//! The whole control loop of the simulated cell in one process, lock-stepped on a virtual clock
//! (DESIGN §1 (b)): the same `step` code the realtime processes run, with the graph's
//! latencies added as virtual delays. Tactile, slip, grasp, actuator and arm run through the
//! process contract ([`runtime::contract::Process`]) exactly as the realtime executor runs
//! them, with a [`Mailbox`] for inbox and [`Sent`] for outbox; world, camera and vision are
//! still called directly.
//!
//! One millisecond of virtual time per loop turn:
//!
//! - **world** — [`World::advance`] at its physics rate (1 kHz by default);
//! - **tactile** — every 10 ms (100 Hz, paper 001 §IV-A) the [`Tactile`] process takes the
//!   newest [`World::tactile`] forces and sends its `tactile/sample` to the [`Slip`] process;
//!   its `slip/state` reaches the grasp machine one hop later;
//! - **camera and vision** — at the configured frame rate the scene is rendered with
//!   [`world::render::render`] into one reused buffer and handed to [`vision::Vision::step`]
//!   one frame period after capture (the vision process needs up to a frame to process a frame,
//!   so its events are one frame old when the grasp sees them);
//! - **grasp** — the [`Grasp`] process on every input and on a 100 Hz tick; its grip
//!   commands go to the actuator, its arm commands to the world's arm and its phase events to
//!   slip and vision, each one hop later; a grip command caused by a vision slip tells vision
//!   to re-reference (§III-E of paper 000);
//! - **actuator** — the [`Actuator`] process (its safety layer) steps on every command and on
//!   its 10 ms servo cycle, between the grasp machine and [`World::apply_grip`]; what it
//!   applied goes back to the grasp machine as an [`ActuatorState`];
//! - **arm** — the [`Arm`] process: each command it passes moves the world's arm
//!   ([`World::apply_arm`]); at its period the world's [`ArmState`] becomes the grasp
//!   machine's `arm/state`.
//!
//! The grasp process publishes a grip command on each transition; like the grasp process's
//! wiring, the cell re-sends the last one at the grasp period so that the actuator's command
//! watchdog (DESIGN §5) sees a live controller.
//!
//! [`Cell::run_pick`] runs one pick-and-place and judges it from the world's ground truth
//! ([`WorldTruth`]), never from what the controller believes.

use anyhow::{Context, Result, anyhow, bail};
use bytemuck::Zeroable;
use runtime::graph::{Graph, ProcessSpec, Release};
use shm_types::{
    ArmCommand, ArmState, CommandCause, FrameHeader, GripCommand, Phase, PhaseEvent, PixelFormat,
    Stamp, TactileSample, WorldTruth, service,
};

use actuator::ActuatorParams;
use actuator::process::Actuator;
use arm::process::{Arm, ArmParams};
use camera::CameraParams;
use grasp::process::Grasp;
use grasp::{GraspParams, Input, Sensing};
use runtime::contract::{Mailbox, Process, Sent, Wake};
use shm_types::{AnyMessage, Message};
use slip::SlipParams;
use slip::process::Slip;
use tactile::TactileParams;
use tactile::process::Tactile;
use vision::approach::ApproachWatch;
use vision::collision::CollisionParams;
use vision::{Vision, VisionParams};
use world::params::WorldParams;
use world::{ObjectSpec, World, WorldConfig};

use crate::delays::{DelayModel, Sampler};

const MS: u64 = 1_000_000;

/// A pick that has not reached the end of its trajectory after this long fails, virtual ns: a
/// limit of the harness that stops a pick that would never end, not part of the cell.
pub const PICK_TIMEOUT_NS: u64 = 30_000 * MS;

/// What an unmeasured hop takes when the graph has no delay model beside it, ns: one
/// millisecond, about the median wake-up hop of the realtime graph on a 2-core machine.
pub const UNMEASURED_HOP_NS: u64 = MS;

/// The release periods of the graph's entries, nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Periods {
    /// The world's physics step (its `period`): the cell's clock tick.
    pub physics_ns: u64,
    /// The tactile sampler's `period`.
    pub tactile_ns: u64,
    /// The grasp machine's `period` (its tick and command refresh).
    pub grasp_ns: u64,
    /// The actuator's servo cycle (`params.cycle_ms`).
    pub actuator_ns: u64,
    /// The arm's `period` (its state to the grasp machine).
    pub arm_ns: u64,
    /// The camera's `period`.
    pub frame_ns: u64,
}

/// The graph entries whose hops the cell draws delays for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Names {
    /// The camera entry.
    pub camera: String,
    /// The tactile entry.
    pub tactile: String,
    /// The vision entry.
    pub vision: String,
    /// The slip entry.
    pub slip: String,
    /// The grasp entry.
    pub grasp: String,
    /// The actuator entry.
    pub actuator: String,
    /// The arm entry.
    pub arm: String,
}

/// The graph entries the cell runs through [`runtime::contract::Process`].
#[derive(Debug, Clone)]
pub struct Entries {
    /// The slip entry.
    pub slip: ProcessSpec,
    /// The grasp entry.
    pub grasp: ProcessSpec,
    /// The arm entry.
    pub arm: ProcessSpec,
    /// The tactile entry.
    pub tactile: ProcessSpec,
    /// The actuator entry.
    pub actuator: ProcessSpec,
}

/// Everything one virtual pick needs, read from a graph file by [`CellConfig::from_graph`]:
/// every params struct is deserialised from the graph's `[process.params]` tables with the
/// same types the realtime processes use, every period is the graph's. Only what a trial
/// protocol varies is set afterwards (the object, the sensing channels, the seed; paper 002's
/// grasp error and strategy).
#[derive(Debug, Clone)]
pub struct CellConfig {
    /// Which sensing channels the grasp uses.
    pub sensing: Sensing,
    /// The food.
    pub object: ObjectSpec,
    /// The simulated cell (the world entry's params).
    pub world: WorldConfig,
    /// The camera entry's params (its size is the rendered frame's).
    pub camera: CameraParams,
    /// Paper 000's vision (the vision entry's params).
    pub vision: VisionParams,
    /// The sampler (the tactile entry's params).
    pub tactile: TactileParams,
    /// Paper 001's regulator (the slip entry's params).
    pub slip: SlipParams,
    /// The phase machine (the grasp entry's params; one pick).
    pub grasp: GraspParams,
    /// The actuator entry's params (its safety layer and servo cycle).
    pub actuator: ActuatorParams,
    /// The arm entry's params.
    pub arm: ArmParams,
    /// The entries' periods.
    pub periods: Periods,
    /// Entry names, for the delay model.
    pub names: Names,
    /// The entries stepped through the process contract, as the realtime executor runs them.
    pub entries: Entries,
    /// The hop delays measured on the realtime graph (`<graph>.delays.toml`); `None`: every
    /// hop takes [`UNMEASURED_HOP_NS`] and vision one frame period.
    pub delays: Option<DelayModel>,
    /// The pick's time limit, virtual ns.
    pub timeout_ns: u64,
}

/// The one entry of `kind` in `graph`; an error when there is none or several.
pub(crate) fn entry<'g>(graph: &'g Graph, kind: &str) -> Result<&'g ProcessSpec> {
    let mut of_kind = graph.processes.iter().filter(|p| p.kind == kind);
    match (of_kind.next(), of_kind.next()) {
        (Some(p), None) => Ok(p),
        (None, _) => bail!(
            "{}: the virtual cell needs a \"{kind}\" process in the graph",
            graph.path.display()
        ),
        (Some(_), Some(_)) => bail!(
            "{}: the virtual cell runs one \"{kind}\" process; the graph has several",
            graph.path.display()
        ),
    }
}

fn period_ns(graph: &Graph, p: &ProcessSpec) -> Result<u64> {
    match p.release {
        Release::Periodic(d) if d.as_nanos() > 0 => Ok(d.as_nanos() as u64),
        _ => bail!(
            "{}: process \"{}\" needs a period for the virtual cell",
            graph.path.display(),
            p.name
        ),
    }
}

fn params<T: serde::de::DeserializeOwned>(graph: &Graph, p: &ProcessSpec) -> Result<T> {
    graph.params(p).map_err(anyhow::Error::from)
}

/// The entry's params as its process reads them: deserialised and checked.
fn checked<T: serde::de::DeserializeOwned + runtime::Validate>(
    graph: &Graph,
    p: &ProcessSpec,
) -> Result<T> {
    graph.checked_params(p).map_err(anyhow::Error::from)
}

impl CellConfig {
    /// The virtual cell of `graph` for one pick of `object` with `sensing`, seeded with `seed`
    /// (the world's seed: placement, friction and sensor noise; and the delays' stream).
    pub fn from_graph(
        graph: &Graph,
        object: &ObjectSpec,
        sensing: Sensing,
        seed: u64,
    ) -> Result<CellConfig> {
        let at = |p: &ProcessSpec, e: &dyn std::fmt::Display| {
            anyhow!("{}: process \"{}\": {e}", graph.path.display(), p.name)
        };
        let w = entry(graph, "world")?;
        let physics_ns = period_ns(graph, w)?;
        let wp: WorldParams = checked(graph, w)?;
        let mut world = wp
            .config((1e9 / physics_ns as f64).round() as u32)
            .map_err(|e| at(w, &e))?;
        world.seed = seed;

        let c = entry(graph, "camera")?;
        if c.backend != "sim" {
            bail!(
                "{}: process \"{}\": the virtual cell renders the world's scene; backend \"{}\" is not \"sim\"",
                graph.path.display(),
                c.name,
                c.backend
            );
        }
        let camera: CameraParams = params(graph, c)?;
        let frame_ns = period_ns(graph, c)?;

        let v = entry(graph, "vision")?;
        let vision: VisionParams = checked(graph, v)?;
        if (camera.width_px, camera.height_px) != (vision.width_px, vision.height_px) {
            bail!(
                "{}: vision is configured for {}×{} px but the camera renders {}×{}",
                graph.path.display(),
                vision.width_px,
                vision.height_px,
                camera.width_px,
                camera.height_px
            );
        }

        let t = entry(graph, "tactile")?;
        let tactile: TactileParams = checked(graph, t)?;
        let tactile_ns = period_ns(graph, t)?;
        if tactile.n_tactels != world.tactels {
            bail!(
                "{}: process \"{}\" reads {} tactels but the world has {}",
                graph.path.display(),
                t.name,
                tactile.n_tactels,
                world.tactels
            );
        }

        let s = entry(graph, "slip")?;
        let slip: SlipParams = checked(graph, s)?;

        let g = entry(graph, "grasp")?;
        let mut grasp: GraspParams = checked(graph, g)?;
        grasp.sensing = sensing;
        grasp.picks = 1;
        grasp.validate().map_err(|e| at(g, &e))?;

        let a = entry(graph, "actuator")?;
        let act: ActuatorParams = checked(graph, a)?;

        let arm = entry(graph, "arm")?;
        let arm_params: ArmParams = checked(graph, arm)?;
        let periods = Periods {
            physics_ns,
            tactile_ns,
            grasp_ns: period_ns(graph, g)?,
            actuator_ns: act.cycle_ms.max(1) * MS,
            arm_ns: period_ns(graph, arm)?,
            frame_ns,
        };
        for (name, ns) in [
            ("tactile", periods.tactile_ns),
            ("grasp", periods.grasp_ns),
            ("actuator cycle", periods.actuator_ns),
            ("arm", periods.arm_ns),
        ] {
            if ns % physics_ns != 0 {
                bail!(
                    "{}: the {name} period ({ns} ns) is not a multiple of the world's ({physics_ns} ns)",
                    graph.path.display()
                );
            }
        }
        Ok(CellConfig {
            sensing,
            object: object.clone(),
            world,
            camera,
            vision,
            tactile,
            slip,
            grasp,
            actuator: act,
            arm: arm_params,
            periods,
            names: Names {
                camera: c.name.clone(),
                tactile: t.name.clone(),
                vision: v.name.clone(),
                slip: s.name.clone(),
                grasp: g.name.clone(),
                actuator: a.name.clone(),
                arm: arm.name.clone(),
            },
            entries: Entries {
                slip: s.clone(),
                grasp: g.clone(),
                arm: arm.clone(),
                tactile: t.clone(),
                actuator: a.clone(),
            },
            delays: DelayModel::beside(graph)?,
            timeout_ns: PICK_TIMEOUT_NS,
        })
    }
}

/// How one pick-and-place ended, from the world's ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PickOutcome {
    /// The object was lifted and not dropped until the end of the trajectory.
    pub success: bool,
    /// Damage reached the object's limit (soft strain or brittle break).
    pub damaged: bool,
    /// A brittle object broke.
    pub crushed: bool,
    /// The object fell out of the hand.
    pub dropped: bool,
    /// Peak grip force, the two fingers' normal forces added, newtons.
    pub peak_force_n: f32,
    /// Largest damage as a fraction of the object's limit (≥ 1 is damaged).
    pub damage: f32,
    /// Slip of the object relative to the pads over the pick, millimetres.
    pub slip_mm: f32,
    /// Grip increases ordered by vision slip/rotation events and by the tactile regulator.
    pub slips_corrected: u32,
    /// Which IfG (1–4) stopped the closing; 0 when the grasp timeout did; `None` when closing
    /// never stopped.
    pub stop_index: Option<u32>,
    /// Grip force per finger commanded when the closing stopped, newtons.
    pub stop_grip_n: f32,
    /// Virtual time from the start to the end of the trajectory (or the failure), seconds.
    pub duration_s: f64,
    /// The phase machine reached the end of the trajectory.
    pub reached_end: bool,
    /// Corrective movements after visual collisions during the approach (paper 002 §IV-B).
    pub corrections: u32,
    /// Slip-caused grip commands (tactile or vision) the actuator applied.
    pub corrections_applied: u32,
    /// Their latency from the capture of the sample or frame that caused them to the
    /// actuator's step that applied them, p50 and p99, virtual ns (0 when there were none).
    pub slip_to_applied_ns: [u64; 2],
}

/// One camera frame as vision saw it, for calibration and plots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTrace {
    /// Capture time, virtual ns.
    pub t_ns: u64,
    /// Phase vision was told.
    pub phase: Phase,
    /// IfG1–IfG4.
    pub ifg: [f32; 4],
    /// Contour overlap, pixels.
    pub overlap_px: u32,
    /// l_diff, h_diff, pixels.
    pub l_diff_px: f32,
    /// h_diff, pixels.
    pub h_diff_px: f32,
    /// Object pixels.
    pub object_area_px: u32,
    /// True grip force per finger, newtons (left, right).
    pub force_n: [f32; 2],
    /// True damage fraction.
    pub damage: f32,
}

/// A message between two entries of the graph, on its way.
#[derive(Debug, Clone, Copy)]
enum Msg {
    ToGrasp(Input),
    ToActuator(GripCommand),
    ToArm(ArmCommand),
    PhaseToSlip(PhaseEvent),
    PhaseToVision(PhaseEvent),
    VisionTightened,
}

/// The lanes a message travels: one per (topic, receiving entry). A lane delivers in order, as
/// an iceoryx2 subscriber does, so a drawn delay never lets a message overtake its
/// predecessor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Lane {
    SlipToGrasp,
    ArmToGrasp,
    ActuatorToGrasp,
    VisionToGrasp,
    GripToActuator,
    ArmCommandToArm,
    PhaseToSlip,
    PhaseToVision,
    GripToVision,
}

const LANES: usize = 9;

impl Msg {
    fn lane(&self) -> Lane {
        match self {
            Msg::ToGrasp(Input::Slip(_)) => Lane::SlipToGrasp,
            Msg::ToGrasp(Input::Arm(_)) => Lane::ArmToGrasp,
            Msg::ToGrasp(Input::Actuator(_)) => Lane::ActuatorToGrasp,
            Msg::ToGrasp(_) => Lane::VisionToGrasp,
            Msg::ToActuator(_) => Lane::GripToActuator,
            Msg::ToArm(_) => Lane::ArmCommandToArm,
            Msg::PhaseToSlip(_) => Lane::PhaseToSlip,
            Msg::PhaseToVision(_) => Lane::PhaseToVision,
            Msg::VisionTightened => Lane::GripToVision,
        }
    }
}

impl Lane {
    /// The topic and the receiving entry, whose measured hop the lane's delay is drawn from.
    fn hop<'a>(&self, n: &'a Names) -> (&'static str, &'a str) {
        match self {
            Lane::SlipToGrasp => (service::SLIP_STATE.name, &n.grasp),
            Lane::ArmToGrasp => (service::ARM_STATE.name, &n.grasp),
            Lane::ActuatorToGrasp => (service::ACTUATOR_STATE.name, &n.grasp),
            Lane::VisionToGrasp => (service::VISION_EVENT.name, &n.grasp),
            Lane::GripToActuator => (service::GRIP_COMMAND.name, &n.actuator),
            Lane::ArmCommandToArm => (service::ARM_COMMAND.name, &n.arm),
            Lane::PhaseToSlip => (service::PHASE.name, &n.slip),
            Lane::PhaseToVision => (service::PHASE.name, &n.vision),
            Lane::GripToVision => (service::GRIP_COMMAND.name, &n.vision),
        }
    }
}

/// The virtual cell.
pub struct Cell {
    cfg: CellConfig,
    world: World,
    vision: Option<Vision>,
    /// Paper 002's collision watch (when `vision.collision_every` > 0).
    watch: Option<ApproachWatch>,
    slip: Slip,
    grasp: Grasp,
    arm: Arm,
    arm_inbox: Mailbox,
    tactile: Tactile,
    tactile_inbox: Mailbox,
    /// What waits for the slip and grasp processes; what the last contract step sent.
    slip_inbox: Mailbox,
    grasp_inbox: Mailbox,
    sent: Sent,
    actuator: Actuator,
    actuator_inbox: Mailbox,
    delays: Sampler,
    frame: Vec<u8>,
    packed: Vec<u8>,
    header: FrameHeader,
    frame_due_ns: Option<u64>,
    vision_phase: Phase,
    queue: Vec<(u64, Msg)>,
    /// Due time of the last message put on each lane.
    lane_due_ns: [u64; LANES],
    last_grip: Option<GripCommand>,
    frame_seq: u64,
    trace: Option<Vec<FrameTrace>>,
    stop_index: Option<u32>,
    stop_grip_n: f32,
    held_seen: bool,
    /// Capture → applied of every slip-caused command, virtual ns.
    applied_ns: Vec<u64>,
    /// Phases the grasp machine entered, in order.
    phases: Vec<Phase>,
    applied_origin_ns: Option<u64>,
}

impl Cell {
    /// A cell in its start state: arm at the pre-grasp pose, hand open.
    pub fn new(cfg: &CellConfig) -> Result<Cell> {
        cfg.world
            .validate()
            .map_err(|e| anyhow!("world config: {e}"))?;
        cfg.grasp
            .validate()
            .map_err(|e| anyhow!("grasp params: {e}"))?;
        let (w, h) = (cfg.camera.width_px, cfg.camera.height_px);
        let vision = if cfg.sensing.vision() {
            if (w, h) != (cfg.vision.width_px, cfg.vision.height_px) {
                return Err(anyhow!(
                    "vision is configured for {}×{} px but the camera renders {}×{}",
                    cfg.vision.width_px,
                    cfg.vision.height_px,
                    w,
                    h
                ));
            }
            Some(Vision::new(&cfg.vision).context("vision params")?)
        } else {
            None
        };
        let watch = match vision.as_ref() {
            Some(v) if cfg.vision.collision_every > 0 => Some(
                ApproachWatch::new(
                    &CollisionParams::for_width(cfg.vision.width_px),
                    cfg.vision.collision_every,
                    v,
                )
                .context("collision watch")?,
            ),
            _ => None,
        };
        let stride = w * PixelFormat::Bgr8.bytes_per_pixel();
        let mut header = FrameHeader::zeroed();
        header.width_px = w;
        header.height_px = h;
        header.stride_bytes = stride;
        header.pixel_format = PixelFormat::Bgr8.code();
        Ok(Cell {
            world: World::new(&cfg.world, &cfg.object),
            vision,
            watch,
            slip: Slip::new(&cfg.slip, &cfg.entries.slip)
                .map_err(|e| anyhow!("slip params: {e}"))?,
            grasp: Grasp::new(&cfg.grasp, &cfg.entries.grasp)
                .map_err(|e| anyhow!("grasp params: {e}"))?,
            arm: Arm::new(&cfg.arm, &cfg.entries.arm).map_err(|e| anyhow!("arm: {e}"))?,
            arm_inbox: Mailbox::with_capacity(8),
            tactile: Tactile::new(&cfg.tactile, &cfg.entries.tactile)
                .map_err(|e| anyhow!("tactile: {e}"))?,
            tactile_inbox: Mailbox::with_capacity(4),
            slip_inbox: Mailbox::with_capacity(8),
            grasp_inbox: Mailbox::with_capacity(16),
            sent: Sent::with_capacity(8),
            actuator: Actuator::new(&cfg.actuator, &cfg.entries.actuator)
                .map_err(|e| anyhow!("actuator: {e}"))?,
            actuator_inbox: Mailbox::with_capacity(4),
            delays: Sampler::new(cfg.delays.clone(), cfg.world.seed, UNMEASURED_HOP_NS),
            frame: vec![0; stride as usize * h as usize],
            packed: Vec::new(),
            header,
            frame_due_ns: None,
            vision_phase: Phase::Idle,
            queue: Vec::with_capacity(64),
            lane_due_ns: [0; LANES],
            last_grip: None,
            frame_seq: 0,
            trace: None,
            stop_index: None,
            stop_grip_n: 0.0,
            held_seen: false,
            applied_ns: Vec::with_capacity(256),
            phases: Vec::with_capacity(32),
            applied_origin_ns: None,
            cfg: cfg.clone(),
        })
    }

    /// The phases the grasp machine entered so far, in order.
    pub fn phases(&self) -> &[Phase] {
        &self.phases
    }

    /// Records a [`FrameTrace`] for every frame vision processes (the calibration traces).
    #[cfg(test)]
    pub fn record_trace(&mut self) {
        self.trace = Some(Vec::new());
    }

    /// The frames recorded so far (empty unless `record_trace` was called).
    #[cfg(test)]
    pub fn trace(&self) -> &[FrameTrace] {
        self.trace.as_deref().unwrap_or(&[])
    }

    /// How long vision takes from a frame's capture to its events: the camera's measured
    /// capture → `camera/frame` hop (rendering) plus vision's measured `camera/frame → vision →
    /// vision/event` hop (its indexes, and the collision watch on the frames it runs on; the
    /// `vision/indexes` hop where no event was measured); one frame period (rounded down to the
    /// clock tick, so vision keeps up with the camera) when the graph has no delay model.
    fn vision_latency_ns(&mut self) -> u64 {
        let n = self.cfg.names.clone();
        let frame = service::CAMERA_FRAME.name;
        let compute = self
            .delays
            .draw_exact(frame, &n.vision, service::VISION_EVENT.name)
            .or_else(|| {
                self.delays
                    .draw_exact(frame, &n.vision, service::VISION_INDEXES.name)
            });
        match compute {
            Some(c) => {
                c + self
                    .delays
                    .draw_exact(crate::delays::CAPTURE, &n.camera, frame)
                    .unwrap_or(0)
            }
            None => {
                let tick = self.cfg.periods.physics_ns;
                self.cfg.periods.frame_ns / tick * tick
            }
        }
    }

    /// What a message of `lane` waited before its sender published it, beyond the sender's
    /// step: for a slip state, the sampler's capture → `tactile/sample` and the regulator's
    /// `tactile/sample → slip → slip/state` hops, measured; 0 for every other lane.
    fn upstream_ns(&mut self, lane: Lane) -> u64 {
        if lane != Lane::SlipToGrasp {
            return 0;
        }
        let n = self.cfg.names.clone();
        let sample = service::TACTILE_SAMPLE.name;
        self.delays
            .draw_exact(crate::delays::CAPTURE, &n.tactile, sample)
            .unwrap_or(0)
            + self
                .delays
                .draw_exact(sample, &n.slip, service::SLIP_STATE.name)
                .unwrap_or(0)
    }

    /// Runs one pick-and-place until the end of the trajectory (the grasp machine enters
    /// `Place`), a failed grasp, or the timeout, and judges it from the ground truth.
    pub fn run_pick(&mut self) -> Result<PickOutcome> {
        let p = self.cfg.periods;
        let mut next_frame_ns = 0u64;
        let mut reached_end = false;
        loop {
            let now = self.world.now_ns();
            self.deliver(now)?;
            self.periodic(now)?;
            if self.vision.is_some() {
                if self.frame_due_ns.is_some_and(|due| due <= now) {
                    self.frame_due_ns = None;
                    self.process_frame(now)?;
                }
                if now >= next_frame_ns && self.frame_due_ns.is_none() {
                    self.capture(now)?;
                    let latency = self.vision_latency_ns();
                    self.frame_due_ns = Some(now + latency);
                    next_frame_ns += p.frame_ns;
                } else if now >= next_frame_ns {
                    // Vision is still busy: the camera's frame is overwritten by the next one.
                    next_frame_ns += p.frame_ns;
                }
            }
            match self.grasp.machine().phase() {
                Phase::Place | Phase::Release => {
                    reached_end = true;
                    break;
                }
                Phase::Failed => break,
                _ => {}
            }
            if now >= self.cfg.timeout_ns {
                break;
            }
            self.world.advance(p.physics_ns);
        }
        let t = self.world.truth();
        let flag = |bit| t.flags & bit != 0;
        let counts = self.grasp.machine().counts();
        Ok(PickOutcome {
            success: crate::job::judge(reached_end, self.held_seen, flag(WorldTruth::DROPPED)),
            damaged: flag(WorldTruth::DAMAGED),
            crushed: flag(WorldTruth::CRUSHED),
            dropped: flag(WorldTruth::DROPPED),
            peak_force_n: t.peak_force_n,
            damage: t.damage,
            slip_mm: t.slip_mm,
            slips_corrected: counts.vision_tightenings + counts.tactile_tightenings,
            stop_index: self.stop_index,
            stop_grip_n: self.stop_grip_n,
            duration_s: self.world.now_ns() as f64 * 1e-9,
            reached_end,
            corrections: counts.corrections,
            corrections_applied: self.applied_ns.len() as u32,
            slip_to_applied_ns: {
                let mut l = self.applied_ns.clone();
                l.sort_unstable();
                let q = |q: f64| {
                    l.get(((l.len() as f64 * q).ceil() as usize).saturating_sub(1))
                        .copied()
                        .unwrap_or(0)
                };
                [q(0.5), q(0.99)]
            },
        })
    }

    /// Puts `msg` on its lane, due after the delay its hop takes (never before the lane's
    /// previous message).
    fn send(&mut self, now: u64, msg: Msg) {
        let lane = msg.lane();
        let (topic, process) = lane.hop(&self.cfg.names);
        let process = process.to_string();
        let upstream = self.upstream_ns(lane);
        let due = (now + upstream + self.delays.draw(topic, &process))
            .max(self.lane_due_ns[lane as usize]);
        self.lane_due_ns[lane as usize] = due;
        self.queue.push((due, msg));
    }

    /// Delivers every message due by `now`, oldest first.
    fn deliver(&mut self, now: u64) -> Result<()> {
        while let Some(i) = self
            .queue
            .iter()
            .enumerate()
            .filter(|(_, (due, _))| *due <= now)
            .min_by_key(|(_, (due, _))| *due)
            .map(|(i, _)| i)
        {
            let (_, msg) = self.queue.remove(i);
            match msg {
                Msg::ToGrasp(input) => {
                    let (topic, msg) = match input {
                        Input::Slip(m) => (service::SLIP_STATE, m.wrap()),
                        Input::Arm(m) => (service::ARM_STATE, m.wrap()),
                        Input::Actuator(m) => (service::ACTUATOR_STATE, m.wrap()),
                        Input::Vision(m) => (service::VISION_EVENT, m.wrap()),
                        Input::Tick | Input::SafeHold => continue,
                    };
                    self.grasp_inbox.deliver(topic.name, msg);
                    self.step_grasp(Wake::Input, now)?;
                }
                Msg::ToActuator(cmd) => self.actuator_cycle(Some(cmd), now)?,
                Msg::ToArm(cmd) => {
                    self.arm_inbox
                        .deliver(service::ARM_COMMAND.name, cmd.wrap());
                    self.step_arm(Wake::Input, now)?;
                }
                Msg::PhaseToSlip(event) => {
                    self.slip_inbox.deliver(service::PHASE.name, event.wrap());
                    self.step_slip(now)?;
                }
                Msg::PhaseToVision(event) => {
                    if let Ok(to) = Phase::try_from(event.to) {
                        self.vision_phase = to;
                    }
                }
                Msg::VisionTightened => {
                    if let Some(v) = self.vision.as_mut() {
                        v.tightened();
                    }
                }
            }
        }
        Ok(())
    }

    /// One grasp step through the process contract; what it sent goes on its lanes.
    fn step_grasp(&mut self, wake: Wake, now: u64) -> Result<()> {
        self.sent.begin(now);
        self.grasp
            .step(wake, now, &mut self.grasp_inbox, &mut self.sent)
            .map_err(|e| anyhow!("grasp: {e}"))?;
        for i in 0..self.sent.messages.len() {
            let (topic, msg) = self.sent.messages[i];
            match msg {
                AnyMessage::PhaseEvent(e) => {
                    if let Ok(to) = Phase::try_from(e.to) {
                        self.phases.push(to);
                    }
                    if e.from == Phase::Grasp.code() {
                        self.stop_index = Some(e.reason);
                        self.stop_grip_n = e.grip_n;
                    }
                    self.send(now, Msg::PhaseToSlip(e));
                    if self.vision.is_some() {
                        self.send(now, Msg::PhaseToVision(e));
                    }
                }
                AnyMessage::GripCommand(g) => {
                    self.last_grip = Some(g);
                    if g.cause == CommandCause::VisionSlip.code() {
                        self.send(now, Msg::VisionTightened);
                    }
                    self.send(now, Msg::ToActuator(g));
                }
                AnyMessage::ArmCommand(a) => self.send(now, Msg::ToArm(a)),
                other => bail!("grasp sent a {} on {topic}", other.type_name()),
            }
        }
        Ok(())
    }

    /// One arm step through the process contract: what it passes on `world/arm_drive` moves
    /// the world's arm at once (the world process reads its drive every physics step), its
    /// `arm/state` goes to grasp.
    fn step_arm(&mut self, wake: Wake, now: u64) -> Result<()> {
        self.sent.begin(now);
        self.arm
            .step(wake, now, &mut self.arm_inbox, &mut self.sent)
            .map_err(|e| anyhow!("arm: {e}"))?;
        for i in 0..self.sent.messages.len() {
            match self.sent.messages[i] {
                (_, AnyMessage::ArmCommand(c)) => {
                    self.world.apply_arm(&c);
                }
                (_, AnyMessage::ArmState(s)) => self.send(now, Msg::ToGrasp(Input::Arm(s))),
                (topic, other) => bail!("arm sent a {} on {topic}", other.type_name()),
            }
        }
        Ok(())
    }

    /// One slip step through the process contract; its states go to grasp when the cell
    /// senses by touch.
    fn step_slip(&mut self, now: u64) -> Result<()> {
        self.sent.begin(now);
        self.slip
            .step(Wake::Release, now, &mut self.slip_inbox, &mut self.sent)
            .map_err(|e| anyhow!("slip: {e}"))?;
        for i in 0..self.sent.messages.len() {
            if let (_, AnyMessage::SlipState(state)) = self.sent.messages[i]
                && self.cfg.sensing.tactile()
            {
                self.send(now, Msg::ToGrasp(Input::Slip(state)));
            }
        }
        Ok(())
    }

    /// The periodic releases due at `now`, each at its entry's period: the tactile sample →
    /// slip, the arm's state, the grasp tick and command refresh, the actuator's servo cycle;
    /// and the ground truth watch at every tick.
    fn periodic(&mut self, now: u64) -> Result<()> {
        let p = self.cfg.periods;
        if now.is_multiple_of(p.tactile_ns) {
            // The world's forces as the world process publishes them on `world/tactile`; the
            // sampler takes the newest at its release.
            let mut world = TactileSample::zeroed();
            world.stamp = Stamp::captured_at(now);
            let n = self.world.tactile(&mut world.force_n);
            world.n_tactels = n as u32;
            self.tactile_inbox
                .deliver(service::WORLD_TACTILE.name, world.wrap());
            self.sent.begin(now);
            self.tactile
                .step(Wake::Release, now, &mut self.tactile_inbox, &mut self.sent)
                .map_err(|e| anyhow!("tactile: {e}"))?;
            for i in 0..self.sent.messages.len() {
                if let (topic, AnyMessage::TactileSample(s)) = self.sent.messages[i] {
                    self.slip_inbox.deliver(topic, s.wrap());
                }
            }
            if !self.slip_inbox.is_empty() {
                self.step_slip(now)?;
            }
        }
        if now.is_multiple_of(p.arm_ns) {
            let arm: ArmState = self.world.arm_state();
            self.arm_inbox
                .deliver(service::WORLD_ARM_STATE.name, arm.wrap());
            self.step_arm(Wake::Release, now)?;
        }
        if now.is_multiple_of(p.grasp_ns) {
            self.step_grasp(Wake::Release, now)?;
            if let Some(g) = self.last_grip
                && self
                    .queue
                    .iter()
                    .all(|(_, m)| !matches!(m, Msg::ToActuator(_)))
            {
                self.send(now, Msg::ToActuator(g));
            }
        }
        if now.is_multiple_of(p.actuator_ns) {
            self.actuator_cycle(None, now)?;
        }
        if self.world.truth().flags & WorldTruth::HELD != 0 {
            self.held_seen = true;
        }
        Ok(())
    }

    /// One servo cycle of the actuator process: the world's hand state and the command (if
    /// one came) in, the drive into the world, the state back to grasp.
    fn actuator_cycle(&mut self, command: Option<GripCommand>, now: u64) -> Result<()> {
        if let Some(c) = command
            && (c.cause == CommandCause::TactileSlip.code()
                || c.cause == CommandCause::VisionSlip.code())
            && self.applied_origin_ns != Some(c.stamp.origin_ns)
        {
            // A refresh of the same command carries the same origin: counted once.
            self.applied_origin_ns = Some(c.stamp.origin_ns);
            self.applied_ns.push(now.saturating_sub(c.stamp.origin_ns));
        }
        let reading = self.world.hand_state();
        self.actuator_inbox
            .deliver(service::WORLD_HAND_STATE.name, reading.wrap());
        if let Some(c) = command {
            self.actuator_inbox
                .deliver(service::GRIP_COMMAND.name, c.wrap());
        }
        self.sent.begin(now);
        self.actuator
            .step(Wake::Release, now, &mut self.actuator_inbox, &mut self.sent)
            .map_err(|e| anyhow!("actuator: {e}"))?;
        let mut state = None;
        for i in 0..self.sent.messages.len() {
            match self.sent.messages[i] {
                (_, AnyMessage::GripCommand(drive)) => {
                    self.world.apply_grip(&drive);
                }
                (_, AnyMessage::ActuatorState(s)) => state = Some(s),
                (topic, other) => bail!("the actuator sent a {} on {topic}", other.type_name()),
            }
        }
        let Some(state) = state else {
            bail!("the actuator's cycle sent no actuator/state");
        };
        self.send(now, Msg::ToGrasp(Input::Actuator(state)));
        Ok(())
    }

    fn capture(&mut self, now: u64) -> Result<()> {
        let scene = self.world.scene();
        let h = &mut self.header;
        self.frame_seq += 1;
        h.stamp = Stamp {
            seq: self.frame_seq,
            ..Stamp::captured_at(now)
        };
        h.frame_index = self.frame_seq - 1;
        world::render::render(
            &scene,
            &mut self.frame,
            h.width_px,
            h.height_px,
            h.stride_bytes,
            PixelFormat::Bgr8,
        )
        .map_err(|e| anyhow!("render: {e}"))?;
        Ok(())
    }

    fn process_frame(&mut self, now: u64) -> Result<()> {
        let Some(vision) = self.vision.as_mut() else {
            return Ok(());
        };
        vision
            .check_header(&self.header, self.frame.len())
            .map_err(|e| anyhow!("frame: {e}"))?;
        let mat = vision::frame_view(&self.header, &self.frame, &mut self.packed)?;
        let out = vision.step(&mat, &self.header, now, self.vision_phase)?;
        let collision = match self.watch.as_mut() {
            Some(w) => w.step(&mat, vision, &out.indexes, self.vision_phase)?,
            None => None,
        };
        drop(mat);
        if let Some(trace) = self.trace.as_mut() {
            let t = self.world.truth();
            let i = out.indexes;
            trace.push(FrameTrace {
                t_ns: self.header.stamp.origin_ns,
                phase: self.vision_phase,
                ifg: i.ifg,
                overlap_px: i.overlap_px,
                l_diff_px: i.l_diff_px,
                h_diff_px: i.h_diff_px,
                object_area_px: i.object_area_px,
                force_n: t.force_n,
                damage: t.damage,
            });
        }
        let events: Vec<_> = out.events().iter().copied().chain(collision).collect();
        for e in events {
            self.send(now, Msg::ToGrasp(Input::Vision(e)));
        }
        Ok(())
    }
}

/// The constant-force baselines of [`world::baseline`] on the same cell (same seed, placement
/// and noise), judged like [`Cell::run_pick`]: lifted and not dropped by the end of the
/// trajectory.
pub fn run_baseline(cfg: &CellConfig, force_n: f64) -> PickOutcome {
    use world::baseline::{ConstantForce, Stage};
    let mut world = World::new(&cfg.world, &cfg.object);
    let mut policy = ConstantForce::new(force_n);
    let mut held_seen = false;
    while !matches!(policy.stage(), Stage::Release | Stage::Done) && world.now_ns() < cfg.timeout_ns
    {
        let hand = world.hand_state();
        let arm = world.arm_state();
        let (grip, arm_cmd) = policy.step(&hand, &arm, world.now_ns());
        if let Some(g) = grip {
            world.apply_grip(&g);
        }
        if let Some(a) = arm_cmd {
            world.apply_arm(&a);
        }
        world.advance(cfg.periods.grasp_ns);
        if world.truth().flags & WorldTruth::HELD != 0 {
            held_seen = true;
        }
    }
    let reached_end = matches!(policy.stage(), Stage::Release | Stage::Done);
    let t = world.truth();
    let flag = |bit| t.flags & bit != 0;
    PickOutcome {
        success: crate::job::judge(reached_end, held_seen, flag(WorldTruth::DROPPED)),
        damaged: flag(WorldTruth::DAMAGED),
        crushed: flag(WorldTruth::CRUSHED),
        dropped: flag(WorldTruth::DROPPED),
        peak_force_n: t.peak_force_n,
        damage: t.damage,
        slip_mm: t.slip_mm,
        slips_corrected: 0,
        stop_index: None,
        stop_grip_n: force_n as f32,
        duration_s: world.now_ns() as f64 * 1e-9,
        reached_end,
        corrections: 0,
        corrections_applied: 0,
        slip_to_applied_ns: [0, 0],
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn spec(name: &str) -> ObjectSpec {
        let lib = world::objects::builtin();
        world::objects::find(&lib, name).unwrap().1.clone()
    }

    /// The graph `deftgrip run` runs.
    pub(crate) fn sim_cell() -> Graph {
        Graph::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/graphs/sim-cell.toml"
        )))
        .unwrap()
    }

    fn config(name: &str, sensing: Sensing, seed: u64) -> CellConfig {
        CellConfig::from_graph(&sim_cell(), &spec(name), sensing, seed).unwrap()
    }

    fn pick(name: &str, sensing: Sensing, seed: u64) -> PickOutcome {
        let cfg = config(name, sensing, seed);
        Cell::new(&cfg).unwrap().run_pick().unwrap()
    }

    #[test]
    fn boiled_and_raw_egg_are_picked_without_damage_with_vision_and_tactile() {
        for name in ["boiled_egg_a", "raw_egg_b"] {
            let o = pick(name, Sensing::Both, 3);
            assert!(o.reached_end, "{name}: the trajectory did not end: {o:?}");
            assert!(o.success, "{name}: not carried to the end: {o:?}");
            assert!(!o.damaged && !o.crushed, "{name}: damaged: {o:?}");
            // Closing was stopped by an Index for Grasping, not by the grasp timeout.
            assert!(
                matches!(o.stop_index, Some(1..=4)),
                "{name}: stopped by {:?}",
                o.stop_index
            );
        }
    }

    #[test]
    fn the_chip_survives_the_controller_but_not_the_maximum_force() {
        let cfg = config("potato_chip", Sensing::Vision, 4);
        let controller = Cell::new(&cfg).unwrap().run_pick().unwrap();
        assert!(controller.success, "{controller:?}");
        assert!(!controller.crushed, "{controller:?}");
        // Break force 2.5 N per finger: the controller's peak stays below twice that.
        assert!(controller.peak_force_n < 5.0, "{controller:?}");
        let max = run_baseline(&cfg, world::baseline::MAX_FORCE_N);
        assert!(
            max.crushed,
            "the 15 N baseline did not crush the chip: {max:?}"
        );
    }

    #[test]
    fn a_seed_gives_the_same_pick_and_another_seed_another() {
        let a = pick("raw_egg_a", Sensing::Vision, 11);
        let b = pick("raw_egg_a", Sensing::Vision, 11);
        let c = pick("raw_egg_a", Sensing::Vision, 12);
        assert_eq!(a, b);
        assert_ne!(a, c, "placement and noise did not change with the seed");
    }

    #[test]
    fn every_params_struct_of_the_virtual_cell_is_the_graphs() {
        let g = sim_cell();
        let cfg = config("tofu_a", Sensing::Both, 5);
        let of = |kind: &str| g.processes.iter().find(|p| p.kind == kind).unwrap();
        assert_eq!(cfg.vision, g.params::<VisionParams>(of("vision")).unwrap());
        assert_eq!(cfg.slip, g.params::<SlipParams>(of("slip")).unwrap());
        assert_eq!(cfg.camera, g.params::<CameraParams>(of("camera")).unwrap());
        let act: ActuatorParams = g.params(of("actuator")).unwrap();
        assert_eq!(cfg.actuator, act);
        assert_eq!(cfg.arm, g.params::<ArmParams>(of("arm")).unwrap());
        assert_eq!(
            cfg.tactile,
            g.params::<TactileParams>(of("tactile")).unwrap()
        );
        // The contract processes are stepped as the graph's own entries.
        assert_eq!(cfg.entries.slip.name, of("slip").name);
        assert_eq!(cfg.entries.grasp.inputs, of("grasp").inputs);
        assert_eq!(cfg.entries.arm.backend, of("arm").backend);
        // The trial protocol sets the sensing channels and runs one pick; nothing else.
        let mut grasp: GraspParams = g.params(of("grasp")).unwrap();
        grasp.sensing = Sensing::Both;
        grasp.picks = 1;
        assert_eq!(cfg.grasp, grasp);
        // The world's params, at the rate of its period, with the trial's seed.
        let wp: WorldParams = g.params(of("world")).unwrap();
        let mut world = wp.config(1000).unwrap();
        world.seed = 5;
        assert_eq!(cfg.world, world);
        let period = |kind: &str| match of(kind).release {
            Release::Periodic(d) => d.as_nanos() as u64,
            _ => panic!("{kind} is not periodic"),
        };
        assert_eq!(
            cfg.periods,
            Periods {
                physics_ns: period("world"),
                tactile_ns: period("tactile"),
                grasp_ns: period("grasp"),
                actuator_ns: act.cycle_ms * MS,
                arm_ns: period("arm"),
                frame_ns: period("camera"),
            }
        );
        // And the delays are the model measured beside the graph.
        assert_eq!(cfg.delays, DelayModel::beside(&g).unwrap());
        assert!(
            cfg.delays.is_some(),
            "sim-cell.toml has no delay model beside it"
        );
    }

    /// The cell's source holds no number that calibrates the cell: no fractional literal
    /// (thresholds, forces, speeds) and no numeric constant besides unit conversions and
    /// harness limits. Everything else comes from the graph file.
    #[test]
    fn the_virtual_cell_holds_no_calibration_constant() {
        let src = include_str!("lockstep.rs");
        let code = src.split("#[cfg(test)]").next().unwrap();
        let allowed_consts = ["MS", "PICK_TIMEOUT_NS", "UNMEASURED_HOP_NS", "LANES"];
        let mut found = Vec::new();
        for (i, line) in code.lines().enumerate() {
            let t = line.trim_start();
            if t.starts_with("//") {
                continue;
            }
            if let Some(rest) = t
                .strip_prefix("const ")
                .or_else(|| t.strip_prefix("pub const "))
            {
                let name = rest.split(':').next().unwrap_or("").trim();
                if !allowed_consts.contains(&name) {
                    found.push(format!("line {}: const {name}", i + 1));
                }
            }
            let b = t.as_bytes();
            for k in 1..b.len().saturating_sub(1) {
                if b[k] == b'.' && b[k - 1].is_ascii_digit() && b[k + 1].is_ascii_digit() {
                    let start = t[..k]
                        .rfind(|c: char| !c.is_ascii_digit() && c != '_')
                        .map_or(0, |j| j + 1);
                    let end = t[k + 1..]
                        .find(|c: char| !c.is_ascii_digit() && c != '_')
                        .map_or(t.len(), |j| k + 1 + j);
                    let lit = &t[start..end];
                    if !["0.0", "1.0"].contains(&lit) {
                        found.push(format!("line {}: {lit}", i + 1));
                    }
                }
            }
        }
        assert!(found.is_empty(), "calibration in lockstep.rs: {found:?}");
    }

    #[test]
    fn a_camera_and_vision_of_different_sizes_are_refused() {
        let mut cfg = config("tofu_a", Sensing::Vision, 1);
        cfg.vision.width_px = 640;
        let e = Cell::new(&cfg)
            .err()
            .expect("mismatch accepted")
            .to_string();
        assert!(e.contains("640") && e.contains("320"), "{e}");
    }

    /// Prints the per-frame indexes of one pick of every paper-000 food (calibration aid):
    /// `DEFTGRIP_TRACE=boiled_egg_a cargo test -p deftgrip --release -- --ignored --nocapture`.
    #[test]
    #[ignore = "prints calibration traces"]
    fn calibration_traces() {
        let only = std::env::var("DEFTGRIP_TRACE").unwrap_or_default();
        for (name, _, _) in crate::trials::paper000::PAPER_TABLE_I {
            if !only.is_empty() && !only.split(',').any(|o| o == name) {
                continue;
            }
            let cfg = config(name, Sensing::Vision, 7);
            let mut cell = Cell::new(&cfg).unwrap();
            cell.record_trace();
            let o = cell.run_pick().unwrap();
            println!("== {name}: {o:?}");
            for f in cell.trace() {
                if matches!(f.phase, Phase::Close | Phase::Grasp | Phase::Transport) {
                    println!(
                        "{:6} {:?} ifg {:7.3} {:6.2} {:6.2} {:6.3} ov {:3} l {:6.2} h {:5.1} A {:5} F {:.2}/{:.2} d {:.2}",
                        f.t_ns / MS,
                        f.phase,
                        f.ifg[0],
                        f.ifg[1],
                        f.ifg[2],
                        f.ifg[3],
                        f.overlap_px,
                        f.l_diff_px,
                        f.h_diff_px,
                        f.object_area_px,
                        f.force_n[0],
                        f.force_n[1],
                        f.damage
                    );
                }
            }
        }
    }
}
