//! The virtual-clock executor of the process contract (DESIGN §1 (b)): every contract process
//! of a graph file — world, camera, vision, tactile, slip, grasp, actuator, arm — stepped in one
//! OS process on a virtual clock, through [`runtime::contract::Process`] exactly as the realtime
//! executor steps them, with a [`Mailbox`] for inbox and [`Sent`] for outbox.
//!
//! - **Releases** are the graph's: a periodic entry at every multiple of its `period` (ticks of
//!   the world's physics period), with [`Wake::Input`] when a waking input arrives between
//!   releases; a triggered entry by each waking input, and [`Wake::Late`] when none came within
//!   its release deadline. Entries released on the same tick run in the graph's order. A
//!   message is delivered at its own due time, between ticks too, and the entry it wakes runs
//!   then: only the world's physics moves in whole ticks.
//! - **Routing** is the graph's: a message goes to every entry whose inputs list its topic; a
//!   frame goes to a reader only when the reader is not still busy with the frame before.
//! - **Delays** are the realtime graph's, drawn from the delay model measured beside the graph
//!   (`<graph>.delays.toml`, [`crate::delays`]): a periodic source's capture → publish time,
//!   plus the receiver's measured response to the topic when the topic wakes it (vision's is
//!   its compute time per frame). An input read only at the receiver's releases waits for them
//!   and nothing else. An unmeasured waking hop takes [`UNMEASURED_HOP_NS`].
//!
//! The supervisor, the recorder, the live view and the bridge are not stepped: they watch a
//! realtime graph. The trial protocol chooses the object, the seed and the sensing channels
//! (camera and vision run only when the grasp senses by vision, tactile and slip only when it
//! senses by touch).
//! [`Cell::run_pick`] runs one pick-and-place and judges it from the world's ground truth
//! ([`WorldTruth`]), never from what the controller believes.

use std::any::Any;

use anyhow::{Result, anyhow, bail};
use runtime::graph::{Graph, ProcessSpec, Release};
use shm_types::{AnyMessage, CommandCause, FrameHeader, Phase, WorldTruth};

use actuator::ActuatorParams;
use actuator::process::Actuator;
use arm::process::{Arm, ArmParams};
use camera::CameraParams;
use camera::process::Camera;
use grasp::process::Grasp;
use grasp::{GraspParams, Sensing};
use runtime::contract::{Mailbox, Ports, Process, Sent, Wake};
use slip::SlipParams;
use slip::process::Slip;
use tactile::TactileParams;
use tactile::process::Tactile;
use vision::VisionParams;
use vision::process::VisionProcess;
use world::params::WorldParams;
use world::process::WorldProcess;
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

/// The graph entries the cell steps through [`runtime::contract::Process`].
#[derive(Debug, Clone)]
pub struct Entries {
    /// The world entry.
    pub world: ProcessSpec,
    /// The camera entry.
    pub camera: ProcessSpec,
    /// The vision entry.
    pub vision: ProcessSpec,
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
    /// How often the world publishes its truth, scene and tactile forces (its `publish_hz`).
    pub world_publish_hz: f64,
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
    /// The entries stepped through the process contract, as the realtime executor runs them.
    pub entries: Entries,
    /// The hop delays measured on the realtime graph (`<graph>.delays.toml`); `None`: every
    /// waking hop takes [`UNMEASURED_HOP_NS`].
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
            world_publish_hz: wp.publish_hz,
            camera,
            vision,
            tactile,
            slip,
            grasp,
            actuator: act,
            arm: arm_params,
            periods,
            entries: Entries {
                world: w.clone(),
                camera: c.clone(),
                vision: v.clone(),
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
    /// The grasp found the grip the object needs above what it takes (`Unholdable`) and put
    /// it back.
    pub unholdable: bool,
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

/// A graph process on the virtual clock, its type erased: what [`Cell`] steps.
trait Stepper {
    fn step(
        &mut self,
        wake: Wake,
        now_ns: u64,
        inbox: &mut Mailbox,
        out: &mut Sent,
    ) -> Result<runtime::Flow, runtime::contract::StepError>;
    fn ports(&self) -> Ports;
    fn as_any(&self) -> &dyn Any;
    fn as_any_mut(&mut self) -> &mut dyn Any;
}

impl<P: Process + 'static> Stepper for P {
    fn step(
        &mut self,
        wake: Wake,
        now_ns: u64,
        inbox: &mut Mailbox,
        out: &mut Sent,
    ) -> Result<runtime::Flow, runtime::contract::StepError> {
        Process::step(self, wake, now_ns, inbox, out)
    }
    fn ports(&self) -> Ports {
        P::PORTS
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

/// How a graph entry is released on the virtual clock, as the realtime executor releases it.
#[derive(Debug, Clone, Copy)]
enum Timing {
    /// At every multiple of the period; a waking input between releases is a [`Wake::Input`].
    Periodic { period_ns: u64 },
    /// By any waking input ([`Wake::Release`]); [`Wake::Late`] when none came for `deadline`.
    Triggered { deadline_ns: Option<u64> },
}

/// One graph entry on the virtual clock.
struct Node {
    spec: ProcessSpec,
    process: Box<dyn Stepper>,
    inbox: Mailbox,
    timing: Timing,
    /// Virtual time of its last release.
    released_ns: u64,
}

impl Node {
    /// Entry `spec` as a `P` in its start state.
    fn of<P: Process + 'static>(
        params: &P::Params,
        spec: &ProcessSpec,
        physics_ns: u64,
    ) -> Result<Node> {
        let process =
            P::new(params, spec).map_err(|e| anyhow!("process \"{}\": {e}", spec.name))?;
        Node::new(process, spec, physics_ns)
    }

    fn new<P: Process + 'static>(process: P, spec: &ProcessSpec, physics_ns: u64) -> Result<Node> {
        let timing = match spec.release {
            Release::Periodic(d) => {
                let period_ns = d.as_nanos() as u64;
                if period_ns == 0 || !period_ns.is_multiple_of(physics_ns) {
                    bail!(
                        "process \"{}\": its period ({period_ns} ns) is not a multiple of the world's ({physics_ns} ns)",
                        spec.name
                    );
                }
                Timing::Periodic { period_ns }
            }
            _ => Timing::Triggered {
                deadline_ns: process.release_deadline(spec).map(|d| d.as_nanos() as u64),
            },
        };
        Ok(Node {
            spec: spec.clone(),
            process: Box::new(process),
            inbox: Mailbox::with_capacity(16),
            timing,
            released_ns: 0,
        })
    }

    /// Whether a message on `topic` wakes the entry (its declared port says so).
    fn woken_by(&self, topic: &str) -> bool {
        self.process
            .ports()
            .inputs
            .iter()
            .any(|p| p.topic.name == topic && p.wakes)
    }

    fn get<P: 'static>(&self) -> Option<&P> {
        self.process.as_any().downcast_ref::<P>()
    }

    fn get_mut<P: 'static>(&mut self) -> Option<&mut P> {
        self.process.as_any_mut().downcast_mut::<P>()
    }
}

/// What travels from one entry to another.
enum Payload {
    Message(&'static str, AnyMessage),
    Frame(&'static str, FrameHeader, Vec<u8>),
}

/// A message on its way to entry `to`, due at `due_ns`.
struct InFlight {
    due_ns: u64,
    /// Send order, so that messages due at the same time arrive in the order they were sent.
    order: u64,
    to: usize,
    payload: Payload,
}

/// The virtual cell: the graph's contract processes stepped on one virtual clock, every message
/// routed to the entries whose graph inputs list its topic.
pub struct Cell {
    cfg: CellConfig,
    /// The virtual clock, ns.
    now_ns: u64,
    nodes: Vec<Node>,
    /// Which nodes are the world, the grasp machine, the actuator and vision.
    world: usize,
    grasp: usize,
    actuator: usize,
    vision: Option<usize>,
    /// For each node, the (topic, receiving node) routes of its outputs.
    routes: Vec<Vec<(&'static str, usize)>>,
    sent: Sent,
    delays: Sampler,
    queue: Vec<InFlight>,
    sent_total: u64,
    /// Due time of the last message on each (topic, receiver) lane: a lane delivers in order,
    /// as an iceoryx2 subscriber does, so a drawn delay never lets a message overtake another.
    lane_due_ns: Vec<(&'static str, usize, u64)>,
    /// Pixel buffers of frames delivered, reused.
    spare_frames: Vec<Vec<u8>>,
    trace: Option<Vec<FrameTrace>>,
    /// Every message sent, with its send time and sender (tests only).
    #[cfg(test)]
    messages: Option<Vec<(u64, usize, &'static str, AnyMessage)>>,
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
        let job = Node::of::<Grasp>(&cfg.grasp, &cfg.entries.grasp, cfg.periods.physics_ns)?;
        Cell::build(cfg, job)
    }

    /// The same cell with `job` in the grasp machine's place: released as the grasp entry is,
    /// its outputs routed to the grasp entry's readers and the grasp entry's inputs to it. A
    /// trial protocol that is not a pick (paper 001's lift rig) drives the graph's other
    /// processes through it, and [`Cell::tick`] steps the cell.
    pub fn with_job<P: Process + 'static>(cfg: &CellConfig, job: P) -> Result<Cell> {
        let job = Node::new(job, &cfg.entries.grasp, cfg.periods.physics_ns)?;
        Cell::build(cfg, job)
    }

    fn build(cfg: &CellConfig, job: Node) -> Result<Cell> {
        cfg.world
            .validate()
            .map_err(|e| anyhow!("world config: {e}"))?;
        cfg.grasp
            .validate()
            .map_err(|e| anyhow!("grasp params: {e}"))?;
        if cfg.sensing.vision()
            && (cfg.camera.width_px, cfg.camera.height_px)
                != (cfg.vision.width_px, cfg.vision.height_px)
        {
            bail!(
                "vision is configured for {}×{} px but the camera renders {}×{}",
                cfg.vision.width_px,
                cfg.vision.height_px,
                cfg.camera.width_px,
                cfg.camera.height_px
            );
        }
        let e = &cfg.entries;
        let tick = cfg.periods.physics_ns;
        // The graph's order: its entries release in it when they fall on the same tick.
        let mut nodes = vec![Node::new(
            WorldProcess::presenting(&cfg.world, &cfg.object, cfg.world_publish_hz),
            &e.world,
            tick,
        )?];
        let mut vision = None;
        if cfg.sensing.vision() {
            nodes.push(Node::of::<Camera>(&cfg.camera, &e.camera, tick)?);
            vision = Some(nodes.len());
            nodes.push(Node::of::<VisionProcess>(&cfg.vision, &e.vision, tick)?);
        }
        if cfg.sensing.tactile() {
            nodes.push(Node::of::<Tactile>(&cfg.tactile, &e.tactile, tick)?);
            nodes.push(Node::of::<Slip>(&cfg.slip, &e.slip, tick)?);
        }
        let grasp = nodes.len();
        nodes.push(job);
        let actuator = nodes.len();
        nodes.push(Node::of::<Actuator>(&cfg.actuator, &e.actuator, tick)?);
        nodes.push(Node::of::<Arm>(&cfg.arm, &e.arm, tick)?);
        let routes = nodes
            .iter()
            .map(|from| {
                from.process
                    .ports()
                    .outputs
                    .iter()
                    .flat_map(|out| {
                        nodes.iter().enumerate().filter_map(move |(j, to)| {
                            to.spec
                                .inputs
                                .iter()
                                .any(|i| i.topic == *out)
                                .then_some((out.name, j))
                        })
                    })
                    .collect()
            })
            .collect();
        Ok(Cell {
            now_ns: 0,
            nodes,
            world: 0,
            grasp,
            actuator,
            vision,
            routes,
            sent: Sent::with_capacity(8),
            delays: Sampler::new(cfg.delays.clone(), cfg.world.seed, UNMEASURED_HOP_NS),
            queue: Vec::with_capacity(64),
            sent_total: 0,
            lane_due_ns: Vec::with_capacity(32),
            spare_frames: Vec::new(),
            trace: None,
            #[cfg(test)]
            messages: None,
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

    fn world(&self) -> &WorldProcess {
        self.nodes[self.world]
            .get::<WorldProcess>()
            .expect("node 0 is the world")
    }

    /// The simulated world (its ground truth judges a trial).
    pub fn world_state(&self) -> &World {
        self.world().world()
    }

    /// The simulated world, for a trial's disturbance (paper 001's pull).
    pub fn world_state_mut(&mut self) -> &mut World {
        self.nodes[self.world]
            .get_mut::<WorldProcess>()
            .expect("node 0 is the world")
            .world_mut()
    }

    /// The first stepped process of type `P` (the job, the slip regulator, …).
    pub fn process<P: 'static>(&self) -> Option<&P> {
        self.nodes.iter().find_map(Node::get::<P>)
    }

    /// Changes the job (see [`Cell::with_job`]) with `change`, then releases it at once
    /// ([`Wake::Input`]) so what `change` queued is sent now, not at its next release.
    pub fn with_job_mut<P: 'static, R>(&mut self, change: impl FnOnce(&mut P) -> R) -> Result<R> {
        let job = self.nodes[self.grasp]
            .get_mut::<P>()
            .ok_or_else(|| anyhow!("the cell's job is not a {}", std::any::type_name::<P>()))?;
        let r = change(job);
        self.step(self.grasp, Wake::Input, self.now_ns)?;
        self.deliver(self.now_ns)?;
        Ok(r)
    }

    /// The virtual clock, ns.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// Advances the cell by one physics tick: releases every entry due now, then delivers what
    /// falls due before the next tick (see [`Cell::run_pick`]).
    pub fn tick(&mut self) -> Result<()> {
        self.release_due()?;
        self.advance()
    }

    /// Delivers what is due now and releases every entry due at this tick, in graph order.
    fn release_due(&mut self) -> Result<()> {
        let now = self.now_ns;
        self.deliver(now)?;
        for i in 0..self.nodes.len() {
            let due = match self.nodes[i].timing {
                Timing::Periodic { period_ns } => {
                    now.is_multiple_of(period_ns).then_some(Wake::Release)
                }
                Timing::Triggered {
                    deadline_ns: Some(d),
                } => (now >= self.nodes[i].released_ns + d).then_some(Wake::Late),
                Timing::Triggered { deadline_ns: None } => None,
            };
            if let Some(wake) = due {
                self.step(i, wake, now)?;
                self.deliver(now)?;
            }
        }
        if self.world().world().truth().flags & WorldTruth::HELD != 0 {
            self.held_seen = true;
        }
        Ok(())
    }

    /// Delivers every message due before the next tick at its own due time (the receivers it
    /// wakes run then), then moves the clock to the next tick: a hop of 0.1 ms takes 0.1 ms,
    /// as on the realtime graph; only the world's physics moves in whole ticks.
    fn advance(&mut self) -> Result<()> {
        let next = self.now_ns + self.cfg.periods.physics_ns;
        while let Some(due) = self
            .queue
            .iter()
            .map(|m| m.due_ns)
            .filter(|&d| d < next)
            .min()
        {
            self.deliver(due)?;
        }
        self.now_ns = next;
        Ok(())
    }

    fn machine(&self) -> &grasp::GraspMachine {
        self.nodes[self.grasp]
            .get::<Grasp>()
            .expect("the grasp node is a Grasp")
            .machine()
    }

    /// Runs one pick-and-place until the end of the trajectory (the grasp machine enters
    /// `Place`), a failed grasp, or the timeout, and judges it from the ground truth.
    pub fn run_pick(&mut self) -> Result<PickOutcome> {
        if self.nodes[self.grasp].get::<Grasp>().is_none() {
            bail!(
                "run_pick needs the grasp machine as the cell's job; step a trial's own job with Cell::tick"
            );
        }
        let mut reached_end = false;
        loop {
            self.release_due()?;
            match self.machine().phase() {
                Phase::Place | Phase::Release => {
                    reached_end = true;
                    break;
                }
                Phase::Failed => break,
                _ => {}
            }
            if self.now_ns >= self.cfg.timeout_ns {
                break;
            }
            self.advance()?;
        }
        let t = self.world().world().truth();
        let flag = |bit| t.flags & bit != 0;
        let counts = self.machine().counts();
        let unholdable = counts.unholdable > 0;
        Ok(PickOutcome {
            // An object put back was not placed.
            success: !unholdable
                && crate::job::judge(reached_end, self.held_seen, flag(WorldTruth::DROPPED)),
            unholdable,
            damaged: flag(WorldTruth::DAMAGED),
            crushed: flag(WorldTruth::CRUSHED),
            dropped: flag(WorldTruth::DROPPED),
            peak_force_n: t.peak_force_n,
            damage: t.damage,
            slip_mm: t.slip_mm,
            slips_corrected: counts.vision_tightenings + counts.tactile_tightenings,
            stop_index: self.stop_index,
            stop_grip_n: self.stop_grip_n,
            duration_s: self.world().world().now_ns() as f64 * 1e-9,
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

    /// Releases node `i` at `now`, then routes what it sent.
    fn step(&mut self, i: usize, wake: Wake, now: u64) -> Result<()> {
        if wake != Wake::Input {
            self.nodes[i].released_ns = now;
        }
        self.sent.begin(now);
        let node = &mut self.nodes[i];
        node.process
            .step(wake, now, &mut node.inbox, &mut self.sent)
            .map_err(|e| anyhow!("{}: {e}", node.spec.name))?;
        self.observe(i)?;
        #[cfg(test)]
        if let Some(log) = self.messages.as_mut() {
            log.extend(self.sent.messages.iter().map(|&(t, m)| (now, i, t, m)));
        }
        for k in 0..self.sent.messages.len() {
            let (topic, msg) = self.sent.messages[k];
            for r in 0..self.routes[i].len() {
                let (t, to) = self.routes[i][r];
                if t == topic {
                    let due = self.due(i, topic, to, now);
                    self.push(due, to, Payload::Message(topic, msg));
                }
            }
        }
        for k in 0..self.sent.frames.len() {
            let (topic, header) = self.sent.frames[k];
            for r in 0..self.routes[i].len() {
                let (t, to) = self.routes[i][r];
                // A reader still busy with the frame before (it is on its way) does not see
                // this one: a frame topic keeps no backlog.
                let busy = self.queue.iter().any(|m| {
                    m.to == to && matches!(m.payload, Payload::Frame(ft, ..) if ft == topic)
                });
                if t == topic && !busy {
                    let due = self.due(i, topic, to, now);
                    let mut pixels = self.spare_frames.pop().unwrap_or_default();
                    pixels.clear();
                    pixels.extend_from_slice(&self.sent.pixels);
                    self.push(due, to, Payload::Frame(topic, header, pixels));
                }
            }
        }
        Ok(())
    }

    /// When a message of `topic` that entry `from` sent at `now` reaches entry `to`: after the
    /// sender's measured capture → publish time when it is a periodic source that measured one,
    /// plus the receiver's measured response to the topic when the topic wakes it (an input
    /// read only at the receiver's releases is in shared memory as soon as it is published);
    /// never before the lane's previous message.
    fn due(&mut self, from: usize, topic: &'static str, to: usize, now: u64) -> u64 {
        let source = match self.nodes[from].timing {
            Timing::Periodic { .. } => self
                .delays
                .draw_exact(crate::delays::CAPTURE, &self.nodes[from].spec.name, topic)
                .unwrap_or(0),
            Timing::Triggered { .. } => 0,
        };
        let response = if self.nodes[to].woken_by(topic) {
            self.delays.draw(topic, &self.nodes[to].spec.name)
        } else {
            0
        };
        let mut due = now + source + response;
        match self
            .lane_due_ns
            .iter_mut()
            .find(|(t, j, _)| *t == topic && *j == to)
        {
            Some((_, _, last)) => {
                due = due.max(*last);
                *last = due;
            }
            None => self.lane_due_ns.push((topic, to, due)),
        }
        due
    }

    fn push(&mut self, due_ns: u64, to: usize, payload: Payload) {
        self.sent_total += 1;
        self.queue.push(InFlight {
            due_ns,
            order: self.sent_total,
            to,
            payload,
        });
    }

    /// Delivers every message due by `now`, oldest first, releasing each receiver its message
    /// wakes; what those steps send at no delay arrives in the same pass.
    fn deliver(&mut self, now: u64) -> Result<()> {
        while let Some(k) = self
            .queue
            .iter()
            .enumerate()
            .filter(|(_, m)| m.due_ns <= now)
            .min_by_key(|(_, m)| (m.due_ns, m.order))
            .map(|(k, _)| k)
        {
            let m = self.queue.swap_remove(k);
            let to = m.to;
            let topic = match m.payload {
                Payload::Message(topic, msg) => {
                    if to == self.actuator {
                        self.count_applied(&msg, now);
                    }
                    self.nodes[to].inbox.deliver(topic, msg);
                    topic
                }
                Payload::Frame(topic, header, pixels) => {
                    self.nodes[to].inbox.deliver_frame(topic, header, &pixels);
                    self.spare_frames.push(pixels);
                    topic
                }
            };
            if self.nodes[to].woken_by(topic) {
                let wake = match self.nodes[to].timing {
                    Timing::Periodic { .. } => Wake::Input,
                    Timing::Triggered { .. } => Wake::Release,
                };
                self.step(to, wake, now)?;
            }
        }
        Ok(())
    }

    /// A slip-caused grip command reaching the actuator: its capture → applied latency (a
    /// refresh of the same command carries the same origin and is counted once).
    fn count_applied(&mut self, msg: &AnyMessage, now: u64) {
        if let AnyMessage::GripCommand(c) = msg
            && (c.cause == CommandCause::TactileSlip.code()
                || c.cause == CommandCause::VisionSlip.code())
            && self.applied_origin_ns != Some(c.stamp.origin_ns)
        {
            self.applied_origin_ns = Some(c.stamp.origin_ns);
            self.applied_ns.push(now.saturating_sub(c.stamp.origin_ns));
        }
    }

    /// What the harness reads from a step's outputs: the grasp machine's phases, the index
    /// that stopped the closing, and (when traced) vision's indexes beside the ground truth.
    fn observe(&mut self, i: usize) -> Result<()> {
        if i == self.grasp {
            for (_, msg) in &self.sent.messages {
                if let AnyMessage::PhaseEvent(e) = msg {
                    if let Ok(to) = Phase::try_from(e.to) {
                        self.phases.push(to);
                    }
                    if e.from == Phase::Grasp.code() {
                        self.stop_index = Some(e.reason);
                        self.stop_grip_n = e.grip_n;
                    }
                }
            }
        }
        if Some(i) == self.vision
            && let Some(trace) = self.trace.as_mut()
        {
            let phase = self.nodes[i]
                .get::<VisionProcess>()
                .map_or(Phase::Idle, VisionProcess::phase);
            let t = self.nodes[self.world]
                .get::<WorldProcess>()
                .expect("node 0 is the world")
                .world()
                .truth();
            for (_, msg) in &self.sent.messages {
                if let AnyMessage::VisionIndexes(ix) = msg {
                    trace.push(FrameTrace {
                        t_ns: ix.stamp.origin_ns,
                        phase,
                        ifg: ix.ifg,
                        overlap_px: ix.overlap_px,
                        l_diff_px: ix.l_diff_px,
                        h_diff_px: ix.h_diff_px,
                        object_area_px: ix.object_area_px,
                        force_n: t.force_n,
                        damage: t.damage,
                    });
                }
            }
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
        unholdable: false,
    }
}

/// The least constant grip per finger, newtons, that carries the object of `cfg` along the
/// cell's path without dropping it (damage aside), found by bisection on [`run_baseline`] to
/// 2 %; `None` when even the servo's maximum does not. The world's truth, not something a
/// controller could know: the denominator of the force economy.
pub fn least_holding_grip(cfg: &CellConfig) -> Option<f32> {
    let holds = |f: f64| run_baseline(cfg, f).success;
    let (mut lo, mut hi) = (0.0f64, world::baseline::MAX_FORCE_N);
    if !holds(hi) {
        return None;
    }
    while hi - lo > 0.02 * hi.max(0.05) {
        let mid = 0.5 * (lo + hi);
        if holds(mid) { hi = mid } else { lo = mid }
    }
    Some(hi as f32)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use shm_types::{DecisionKind, GripDecision, Message, SlipState, service};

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

    /// (sender, topic, receiver) of every route of a cell.
    fn routes(cell: &Cell) -> Vec<(String, &'static str, String)> {
        let mut r = Vec::new();
        for (i, out) in cell.routes.iter().enumerate() {
            for (topic, to) in out {
                r.push((
                    cell.nodes[i].spec.name.clone(),
                    *topic,
                    cell.nodes[*to].spec.name.clone(),
                ));
            }
        }
        r
    }

    #[test]
    fn the_cell_routes_what_the_graph_lists_and_nothing_else() {
        let has = |r: &[(String, &str, String)], from: &str, topic: &str, to: &str| {
            r.iter()
                .any(|(f, t, x)| f == from && *t == topic && x == to)
        };
        let cfg = config("raw_egg_a", Sensing::Both, 1);
        let r = routes(&Cell::new(&cfg).unwrap());
        for (from, topic, to) in [
            ("world", "world/scene", "camera"),
            ("world", "world/tactile", "tactile"),
            ("world", "world/hand_state", "actuator"),
            ("camera", "camera/frame", "vision"),
            ("grasp", "grasp/grip_command", "actuator"),
            ("grasp", "grasp/grip_command", "vision"),
            ("grasp", "grasp/phase", "slip"),
            ("actuator", "world/hand_drive", "world"),
            ("arm", "world/arm_drive", "world"),
        ] {
            assert!(
                has(&r, from, topic, to),
                "no route {from} → {topic} → {to}: {r:?}"
            );
        }
        // The truth goes to the supervisor and the recorder, which the cell does not step.
        assert!(!r.iter().any(|(_, t, _)| *t == "world/truth"), "{r:?}");
        // A graph whose vision does not read the grip commands gets no such route.
        let g = sim_cell();
        let text = std::fs::read_to_string(&g.path).unwrap();
        let vision_at = text.find("name = \"vision\"").unwrap();
        let needle = "service = \"grasp/grip_command\"";
        let grip_at = vision_at + text[vision_at..].find(needle).unwrap();
        let input_at = text[..grip_at].rfind("[[process.input]]").unwrap();
        let edited = format!("{}{}", &text[..input_at], &text[grip_at + needle.len()..]);
        let g2 = Graph::parse(&g.path, &edited, None, 2).unwrap();
        let cfg2 = CellConfig::from_graph(&g2, &spec("raw_egg_a"), Sensing::Both, 1).unwrap();
        let r2 = routes(&Cell::new(&cfg2).unwrap());
        assert!(!has(&r2, "grasp", "grasp/grip_command", "vision"), "{r2:?}");
        assert!(
            has(&r2, "grasp", "grasp/grip_command", "actuator"),
            "{r2:?}"
        );
        // Vision-only sensing steps neither the sampler nor the regulator.
        let cfg3 = config("raw_egg_a", Sensing::Vision, 1);
        let r3 = routes(&Cell::new(&cfg3).unwrap());
        assert!(
            !r3.iter().any(|(f, _, x)| f == "slip" || x == "tactile"),
            "{r3:?}"
        );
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

    #[test]
    fn an_object_that_needs_more_than_it_takes_is_put_back_undamaged_with_the_unholdable_event() {
        // A tofu-like block, heavy and slippery: at μ = 0.15 its 150 g need about 4.9 N per
        // finger, and it is damaged at 5 N (k = 0.6 N/mm, 50 mm wide, strain 0.33), below the
        // crush guard (6 N): only the window the closing sets keeps it whole.
        let mut object = spec("tofu_a");
        object.name = "heavy_slippery_block".into();
        object.mass_kg = 0.150;
        object.friction.dry = 0.15;
        object.friction.wet = 0.10;
        object.damage = world::objects::Damage::Soft { strain: 0.33 };
        let cfg = CellConfig::from_graph(&sim_cell(), &object, Sensing::Both, 5).unwrap();
        let mut cell = Cell::new(&cfg).unwrap();
        cell.messages = Some(Vec::new());
        let o = cell.run_pick().unwrap();
        let decisions: Vec<GripDecision> = cell
            .messages
            .take()
            .unwrap()
            .into_iter()
            .filter_map(|(_, _, _, m)| GripDecision::unwrap(&m))
            .collect();
        let unholdable = decisions
            .iter()
            .find(|d| d.kind == DecisionKind::Unholdable.code())
            .unwrap_or_else(|| panic!("no Unholdable decision: {o:?} {decisions:?}"));
        assert!(unholdable.floor_n > unholdable.ceiling_n, "{unholdable:?}");
        assert!(o.unholdable && !o.success, "{o:?}");
        assert!(
            !o.damaged && !o.crushed,
            "damaged instead of put back: {o:?}"
        );
        // Every grip it was given stayed inside the window.
        for d in &decisions {
            assert!(d.to_n <= d.ceiling_n + 1e-5, "{d:?}");
        }
        // Back on the table where it was picked.
        let t = cell.world().world().truth();
        assert_eq!(t.flags & WorldTruth::HELD, 0, "still held: {t:?}");
    }

    #[test]
    fn every_slip_read_in_transport_is_answered_and_every_raise_reaches_the_hand() {
        for (name, seed) in [("tofu_a", 12), ("lunch_cup", 11), ("oden_radish_a", 3)] {
            let cfg = config(name, Sensing::Both, seed);
            let mut cell = Cell::new(&cfg).unwrap();
            cell.messages = Some(Vec::new());
            let o = cell.run_pick().unwrap();
            let log = cell.messages.take().unwrap();
            let mut transport = false;
            let mut lowering = false;
            let mut read = Vec::new();
            let mut answered = Vec::new();
            let mut raises = Vec::new();
            let mut applied = Vec::new();
            for (_, _, topic, m) in &log {
                match m {
                    AnyMessage::PhaseEvent(e) => transport = e.to == Phase::Transport.code(),
                    AnyMessage::ArmState(a) if *topic == service::ARM_STATE.name => {
                        lowering = a.segment >= 1 && a.velocity_mm_s[2] < -grasp::LOWERING_MM_S;
                    }
                    AnyMessage::SlipState(s)
                        if transport && !lowering && s.flags & SlipState::SLIP != 0 =>
                    {
                        read.push(s.stamp.origin_ns);
                    }
                    AnyMessage::GripDecision(d) => {
                        answered.push(d.stamp.origin_ns);
                        if d.kind == DecisionKind::Raise.code()
                            || d.kind == DecisionKind::Clamped.code()
                        {
                            raises.push(d.stamp.origin_ns);
                        }
                    }
                    AnyMessage::ActuatorState(a) if *topic == service::ACTUATOR_STATE.name => {
                        applied.push(a.stamp.origin_ns);
                    }
                    _ => {}
                }
            }
            assert!(!read.is_empty(), "{name}: no slip was read: {o:?}");
            let unanswered: Vec<_> = read.iter().filter(|t| !answered.contains(t)).collect();
            // After an Unholdable decision the object is being put back: nothing more to answer.
            let put_back = o.unholdable;
            assert!(
                unanswered.is_empty() || put_back,
                "{name}: {} of {} slips read got no decision",
                unanswered.len(),
                read.len()
            );
            let lost: Vec<_> = raises.iter().filter(|t| !applied.contains(t)).collect();
            assert!(lost.is_empty(), "{name}: raises never applied: {lost:?}");
        }
    }

    /// Prints the messages of one pick (debugging aid):
    /// `DEFTGRIP_PICK=lunch_cup:12 cargo test -p deftgrip -- --ignored --nocapture message_timeline`.
    #[test]
    #[ignore = "prints a pick's messages"]
    fn message_timeline() {
        use std::fmt::Write as _;
        let pick = std::env::var("DEFTGRIP_PICK").unwrap_or_else(|_| "lunch_cup:12".into());
        let (name, seeds) = pick.split_once(':').unwrap();
        let brief = std::env::var("DEFTGRIP_BRIEF").is_ok();
        for seed in seeds.split(',') {
            let cfg = config(name, Sensing::Both, seed.parse().unwrap());
            let mut cell = Cell::new(&cfg).unwrap();
            cell.messages = Some(Vec::new());
            let o = cell.run_pick().unwrap();
            println!(
                "== {name} {seed}: success {} damaged {} peak {:.1}",
                o.success, o.damaged, o.peak_force_n
            );
            let mut last_truth = 0;
            let mut lift = None;
            let mut line_out = String::new();
            for (t, i, topic, m) in cell.messages.take().unwrap() {
                let who = &cell.nodes[i].spec.name;
                if let AnyMessage::PhaseEvent(e) = m
                    && e.to == Phase::Transport.code()
                {
                    lift = Some(t);
                }
                if brief {
                    if let (Some(l), AnyMessage::SlipState(s)) = (lift, m)
                        && s.beta > 0.0
                        && t < l + 400 * MS
                    {
                        let _ = write!(
                            line_out,
                            " {}:{:.1}→{:.2}",
                            (t - l) / MS,
                            s.beta,
                            s.setpoint_n
                        );
                    }
                    if let (Some(l), AnyMessage::VisionEvent(e)) = (lift, m)
                        && t < l + 400 * MS
                    {
                        let _ = write!(line_out, " {}:v{}", (t - l) / MS, e.kind);
                    }
                    continue;
                }
                let line = match m {
                    AnyMessage::GripCommand(c) => {
                        format!("grip {:.3} cause {}", c.force_n, c.cause)
                    }
                    AnyMessage::SlipState(s) if s.beta > 0.0 || s.setpoint_n != 0.0 => {
                        format!("beta {:.2} setpoint {:.3}", s.beta, s.setpoint_n)
                    }
                    AnyMessage::PhaseEvent(e) => {
                        format!(
                            "phase {} -> {} reason {} grip {:.3}",
                            e.from, e.to, e.reason, e.grip_n
                        )
                    }
                    AnyMessage::VisionEvent(e) => {
                        format!(
                            "vision event {} value {:.2}/{:.2}",
                            e.kind, e.value, e.threshold
                        )
                    }
                    AnyMessage::GripDecision(d) => format!(
                        "decision {} ch {} ev {:.3} {:.3}→{:.3} window {:.2}–{:.2} k {:.0}",
                        d.kind,
                        d.channel,
                        d.evidence,
                        d.from_n,
                        d.to_n,
                        d.floor_n,
                        d.ceiling_n,
                        d.stiffness_n_rad
                    ),
                    AnyMessage::WorldTruth(w) if t >= last_truth + 10 * MS => {
                        last_truth = t;
                        format!(
                            "truth F {:.2}/{:.2} slip {:.2} mm/s flags {:#x}",
                            w.force_n[0], w.force_n[1], w.slip_speed_mm_s, w.flags
                        )
                    }
                    _ => continue,
                };
                println!("{:.4} {who:9} {topic:22} {line}", t as f64 * 1e-9);
            }
            if brief {
                println!("  {line_out}");
            }
        }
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
