//! The pick-and-place job of `deftgrip run`: while the graph runs, a read-only observer
//! subscribes to the world's ground truth, the phase events, the grip commands and the
//! actuator states, and turns them into one row per pick (object, success, damage, peak force,
//! slips corrected, slip → applied latency from the stamps, budget misses), a run folder with
//! the picks in markdown and JSON (picks.md, picks.json; the supervisor writes its own summary.md
//! beside them), the time series it collected (`series.json`: forces, β and F_G, IfG1–IfG4,
//! phases, slip → applied and chain latencies; the format is [`RunSeries`]) and the report's PNG
//! plots of them ([`crate::report::figures`], the same code `deftgrip report` runs).
//!
//! The observer never publishes: it only adds subscribers, so it cannot disturb the control path.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use hdrhistogram::Histogram;
use runtime::graph::Graph;
use runtime::{Input, Node};
use serde::{Deserialize, Serialize};
use shm_types::{
    ActuatorState, CommandCause, DecisionKind, GripCommand, GripDecision, Phase, PhaseEvent,
    SlipState, Stamp, VisionIndexes, WorldTruth, service,
};

use crate::report;
use crate::stamps::{self, Latencies, Span, StampSource};
use shm_types::service::Topic;

/// Whether a pick succeeded, by paper 000's e_success (§IV-B), from the world's ground truth:
/// the object was lifted (held clear of the table at some point) and not dropped before the
/// end of the trajectory (the place pose). Both executors judge with this. At the place pose
/// the object may rest on the table again, so "held at that instant" is not the test.
pub fn judge(reached_place: bool, held_seen: bool, dropped_before_place: bool) -> bool {
    reached_place && held_seen && !dropped_before_place
}

/// One pick and how it went, judged by the world's ground truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PickRow {
    /// Object name.
    pub object: String,
    /// Held until the place pose and not dropped.
    pub success: bool,
    /// Damaged or crushed.
    pub damaged: bool,
    /// Fell out of the hand during the pick.
    #[serde(default)]
    pub dropped: bool,
    /// Peak total grip force, newtons.
    pub peak_force_n: f32,
    /// Grip increases that answered a slip (tactile regulator or vision slip/rotation).
    pub slips_corrected: u32,
    /// Slip-caused commands whose latency was measured.
    pub latency_samples: u64,
    /// Tactile (or frame) capture → actuator applied, p50, milliseconds.
    pub slip_to_applied_p50_ms: f64,
    /// … p99, milliseconds.
    pub slip_to_applied_p99_ms: f64,
    /// Slip-caused commands later than the chain budget.
    pub budget_misses: u32,
    /// Phase the pick ended in before the release (Release, Failed, …).
    pub outcome: String,
    /// Wall time of the pick, seconds.
    pub duration_s: f64,
    /// The phases the grasp machine entered, from Approach on, in order.
    #[serde(default)]
    pub phases: Vec<String>,
    /// The grasp put the object back: the grip it needs is above what it takes.
    #[serde(default)]
    pub unholdable: bool,
}

#[derive(Debug)]
struct Open {
    object_id: u32,
    started_ns: u64,
    /// The pick reached the place pose.
    reached_place: bool,
    dropped_before_place: bool,
    slips: u32,
    latency: Histogram<u64>,
    misses: u32,
    last_truth: Option<WorldTruth>,
    /// Largest total grip force of this pick's object, newtons.
    peak_force_n: f32,
    /// Truth flags seen during the pick, ORed.
    flags: u32,
    /// Phases entered since Approach.
    phases: Vec<String>,
    /// An `Unholdable` decision was seen.
    unholdable: bool,
}

/// Grip commands that wait for the actuator state that applied them.
const PENDING: usize = 64;

/// The judge of a pick-and-place job: fed the cell's messages one by one (by the
/// [`Observer`] on the robot PC, or by a station from the zenoh bridge), it splits them into
/// picks and judges each from the world's ground truth.
pub struct Judge {
    names: Vec<String>,
    budget_ns: u64,
    open: Option<Open>,
    pending: Vec<(u64, u32)>,
    /// Finished picks.
    pub rows: Vec<PickRow>,
    t0_ns: u64,
    series: RunSeries,
    latencies: Latencies,
    last_truth: Option<WorldTruth>,
    progress: Vec<Progress>,
    /// Picks the job makes (the grasp's `picks`), for `pick 3/12`.
    picks: Option<usize>,
    /// Truth messages seen, for thinning the plotted series.
    truths: u32,
}

/// The observer of `deftgrip run`: read-only subscribers on the robot PC feeding a [`Judge`].
pub struct Observer {
    _node: Node,
    truth: Input<WorldTruth>,
    phase: Input<PhaseEvent>,
    grip: Input<GripCommand>,
    actuator: Input<ActuatorState>,
    slip: Option<Input<SlipState>>,
    indexes: Option<Input<VisionIndexes>>,
    decisions: Option<Input<GripDecision>>,
    /// Subscribers of the chains' topics, by index into the latency plan's topics.
    taps: Vec<(usize, Box<dyn StampSource>)>,
    /// What the subscribers read, judged.
    pub judge: Judge,
}

/// A line for the console of `deftgrip run` as the job goes on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Progress {
    /// The current pick entered a phase: `pick 3/12 spring_roll_a: transport`.
    Phase(String),
    /// A pick ended; its outcome judged from the world's ground truth.
    Done(String),
}

/// One time series: seconds since the observer started, and the values.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Line {
    /// Time since the observer started, seconds.
    pub t_s: Vec<f32>,
    /// Values, in the unit the field names.
    pub v: Vec<f32>,
}

impl Line {
    fn push(&mut self, t_s: f64, v: f64) {
        self.t_s.push(t_s as f32);
        self.v.push(v as f32);
    }

    /// `true` without points.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// The points as `(t, v)` pairs for plotting.
    pub fn points(&self) -> Vec<(f64, f64)> {
        self.t_s
            .iter()
            .zip(&self.v)
            .map(|(&t, &v)| (f64::from(t), f64::from(v)))
            .collect()
    }
}

/// Latencies of one chain of the graph file, from the stamps, as the supervisor measures them
/// (`to.publish_ns − origin_ns` for a `to` message whose origin was seen on `from`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChainSeries {
    /// Chain name in the graph file.
    pub name: String,
    /// Budget, milliseconds.
    pub budget_ms: f32,
    /// Each measured latency (`t_s` when its message was published), milliseconds.
    pub latency_ms: Line,
}

/// The time series of a run, written as `series.json` in the run folder and read back by
/// `deftgrip report`. Forces are totals of both fingers unless a name says otherwise.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunSeries {
    /// Format version of this file, [`RunSeries::VERSION`].
    pub version: u32,
    /// Graph name.
    pub graph: String,
    /// Ground truth of the simulated cell, both fingers, N (every 20th world step).
    pub truth_force_n: Line,
    /// Grip commands of the phase machine, N.
    pub commanded_force_n: Line,
    /// The actuator's force estimate, N (at most every 20 ms).
    pub actuator_force_n: Line,
    /// β of the slip regulator (paper 001 §IV-F), one per tactile sample.
    pub beta: Line,
    /// F_G = F_des + α Σβ of the slip regulator (paper 001 eq. 9), per finger, N.
    pub f_g_n: Line,
    /// F_des the regulator started from, per finger, N.
    pub f_des_n: Line,
    /// IfG1–IfG4 of paper 000, one per frame.
    pub ifg: [Line; 4],
    /// Phase codes of the phase machine: two points per transition (the phase left, then the
    /// phase entered, at the same time) so that the line draws as steps.
    pub phase: Line,
    /// Capture of the tactile sample (or frame) behind each corrective grip command → the
    /// actuator applied it, ms (`t_s` when it was applied).
    pub slip_to_applied_ms: Line,
    /// Every chain of the graph file.
    pub chains: Vec<ChainSeries>,
}

impl RunSeries {
    /// The format this build writes and reads.
    pub const VERSION: u32 = 1;
    /// File name in the run folder.
    pub const FILE: &'static str = "series.json";
}

impl std::fmt::Debug for Observer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Observer")
            .field("rows", &self.judge.rows.len())
            .finish_non_exhaustive()
    }
}

impl std::fmt::Debug for Judge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Judge")
            .field("rows", &self.rows.len())
            .field("open", &self.open.is_some())
            .finish_non_exhaustive()
    }
}

#[derive(Deserialize)]
struct WorldLibrary {
    #[serde(default)]
    objects_file: Option<PathBuf>,
}

/// The picks the job makes: the grasp's `picks` param, when it has one.
pub fn pick_count(graph: &Graph) -> Option<usize> {
    #[derive(Deserialize)]
    struct Picks {
        picks: Option<usize>,
    }
    let grasp = graph.processes.iter().find(|p| p.kind == "grasp")?;
    graph.params::<Picks>(grasp).ok()?.picks
}

/// Names of the objects of the graph's world library, by the index `WorldTruth::object_id`
/// carries: the built-in library, or the world's `objects_file`.
pub fn object_names(graph: &Graph) -> Vec<String> {
    let Some(world) = graph.processes.iter().find(|p| p.kind == "world") else {
        return Vec::new();
    };
    let file = graph
        .params::<WorldLibrary>(world)
        .ok()
        .and_then(|w| w.objects_file);
    let library = match file {
        Some(path) => world::objects::load(&path).unwrap_or_default(),
        None => world::objects::builtin(),
    };
    library.into_iter().map(|o| o.name).collect()
}

/// `true` when the graph is a pick-and-place graph this observer understands.
pub fn applies_to(graph: &Graph) -> bool {
    let publishes = |t| !graph.publishers_of(&t).is_empty();
    publishes(service::WORLD_TRUTH)
        && publishes(service::PHASE)
        && publishes(service::ACTUATOR_STATE)
}

fn hist() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("static bounds are valid")
}

/// A subscriber of `topic` when the graph publishes it.
fn optional<T: shm_types::Message + iceoryx2::prelude::ZeroCopySend>(
    node: &Node,
    published: bool,
    topic: Topic,
    age: Option<Duration>,
) -> Result<Option<Input<T>>> {
    Ok(if published {
        Some(Input::new(node, topic, age)?)
    } else {
        None
    })
}

impl Observer {
    /// Subscribes under the graph's prefix. `names` maps the world's object ids to names.
    pub fn new(graph: &Graph, names: Vec<String>) -> Result<Self> {
        let node = Node::open(
            &graph.prefix,
            "deftgrip-run",
            graph.processes.len() as u32 + 100,
        )?;
        let age = Some(Duration::from_secs(5));
        let publishes = |t| !graph.publishers_of(&t).is_empty();
        let judge = Judge::new(graph, names, runtime::monotonic_ns())?;
        let mut taps = Vec::new();
        for (i, t) in judge.chain_topics(graph)? {
            taps.push((i, stamps::open(&node, t)?));
        }
        Ok(Observer {
            truth: Input::new(&node, service::WORLD_TRUTH, age)?,
            phase: Input::new(&node, service::PHASE, age)?,
            grip: Input::new(&node, service::GRIP_COMMAND, age)?,
            actuator: Input::new(&node, service::ACTUATOR_STATE, age)?,
            slip: optional(
                &node,
                publishes(service::SLIP_STATE),
                service::SLIP_STATE,
                age,
            )?,
            decisions: optional(
                &node,
                publishes(service::GRIP_DECISION),
                service::GRIP_DECISION,
                age,
            )?,
            indexes: optional(
                &node,
                publishes(service::VISION_INDEXES),
                service::VISION_INDEXES,
                age,
            )?,
            _node: node,
            taps,
            judge,
        })
    }

    /// Reads everything that arrived and hands it to the judge: the phase events last, so
    /// that a pick's last truth, commands and decisions count before it closes.
    pub fn poll(&mut self) -> Result<()> {
        let now = runtime::monotonic_ns();
        let j = &mut self.judge;
        while let Some(t) = self.truth.receive(now)? {
            j.truth(&t);
        }
        while let Some(g) = self.grip.receive(now)? {
            j.grip(&g);
        }
        while let Some(a) = self.actuator.receive(now)? {
            j.actuator(&a);
        }
        if let Some(slip) = &self.slip {
            while let Some(s) = slip.receive(now)? {
                j.slip(&s);
            }
        }
        if let Some(indexes) = &self.indexes {
            while let Some(v) = indexes.receive(now)? {
                j.indexes(&v);
            }
        }
        if let Some(decisions) = &self.decisions {
            while let Some(d) = decisions.receive(now)? {
                j.decision(&d);
            }
        }
        while let Some(p) = self.phase.receive(now)? {
            j.phase(&p);
        }
        let mut got = Vec::new();
        for (topic, tap) in &mut self.taps {
            got.clear();
            tap.drain(now, &mut got)?;
            for stamp in &got {
                j.stamp(*topic, stamp);
            }
        }
        Ok(())
    }

    /// The console lines since the last call, oldest first.
    pub fn take_progress(&mut self) -> Vec<Progress> {
        self.judge.take_progress()
    }

    /// Writes `picks.md`, `picks.json`, `series.json` and the plots into `dir`.
    pub fn write(&self, dir: &Path, graph: &Graph) -> Result<Vec<PathBuf>> {
        self.judge.write(dir, graph)
    }

    /// The table, as markdown.
    pub fn markdown(&self, graph: &Graph) -> String {
        self.judge.markdown(graph)
    }
}

impl Judge {
    /// A judge of `graph`'s job, its series starting at `t0_ns`. `names` maps the world's
    /// object ids to names.
    pub fn new(graph: &Graph, names: Vec<String>, t0_ns: u64) -> Result<Self> {
        let budget_ns = graph
            .chains
            .iter()
            .find(|c| c.from == service::TACTILE_SAMPLE || c.to == service::ACTUATOR_STATE)
            .map_or(80_000_000, |c| c.budget.as_nanos() as u64);
        let plan = supervisor::Plan::new(graph)?;
        let latencies = Latencies::new(&plan, stamps::RING);
        let series = RunSeries {
            version: RunSeries::VERSION,
            graph: graph.name.clone(),
            chains: plan
                .chains
                .iter()
                .map(|c| ChainSeries {
                    name: c.name.clone(),
                    budget_ms: c.budget_ns as f32 * 1e-6,
                    latency_ms: Line::default(),
                })
                .collect(),
            ..RunSeries::default()
        };
        Ok(Judge {
            names,
            budget_ns,
            open: None,
            pending: Vec::with_capacity(PENDING),
            rows: Vec::new(),
            t0_ns,
            series,
            latencies,
            last_truth: None,
            progress: Vec::new(),
            picks: pick_count(graph),
            truths: 0,
        })
    }

    /// The topics whose stamps the chains' latencies need, as indexes [`Judge::stamp`] takes.
    pub fn chain_topics(&self, graph: &Graph) -> Result<Vec<(usize, Topic)>> {
        let plan = supervisor::Plan::new(graph)?;
        let mut out: Vec<(usize, Topic)> = Vec::new();
        for c in &plan.chains {
            for t in [c.from, c.to] {
                if !out.iter().any(|(i, _)| *i == t) {
                    out.push((t, plan.topics[t]));
                }
            }
        }
        Ok(out)
    }

    /// The console lines since the last call, oldest first.
    pub fn take_progress(&mut self) -> Vec<Progress> {
        std::mem::take(&mut self.progress)
    }

    fn pick_label(&self, object_id: u32) -> String {
        let name = self
            .names
            .get(object_id as usize)
            .cloned()
            .unwrap_or_else(|| format!("object {object_id}"));
        let k = self.rows.len() + 1;
        match self.picks {
            Some(n) => format!("pick {k}/{n} {name}"),
            None => format!("pick {k} {name}"),
        }
    }

    fn t(&self, ns: u64) -> f64 {
        ns.saturating_sub(self.t0_ns) as f64 * 1e-9
    }

    /// A ground-truth state of the world.
    pub fn truth(&mut self, t: &WorldTruth) {
        self.truths = self.truths.wrapping_add(1);
        // The world publishes at up to 1 kHz; keep every 20th point for plots.
        if self.truths % 20 == 1 {
            let x = self.t(t.stamp.publish_ns);
            self.series
                .truth_force_n
                .push(x, f64::from(t.force_n[0] + t.force_n[1]));
        }
        // The cell resets to the next object when a pick ends; only this pick's object counts.
        if let Some(open) = &mut self.open
            && t.object_id == open.object_id
        {
            open.last_truth = Some(*t);
            open.peak_force_n = open.peak_force_n.max(t.force_n[0] + t.force_n[1]);
            open.flags |= t.flags;
        }
        self.last_truth = Some(*t);
    }

    /// A grip command of the phase machine.
    pub fn grip(&mut self, g: &GripCommand) {
        let x = self.t(g.stamp.publish_ns);
        self.series
            .commanded_force_n
            .push(x, f64::from(g.force_n) * 2.0);
        let cause = CommandCause::try_from(g.cause);
        if matches!(
            cause,
            Ok(CommandCause::TactileSlip | CommandCause::VisionSlip)
        ) {
            if let Some(open) = &mut self.open {
                open.slips += 1;
            }
            if self.pending.len() == PENDING {
                self.pending.remove(0);
            }
            self.pending.push((g.stamp.origin_ns, g.cause));
        }
    }

    /// What the actuator applied.
    pub fn actuator(&mut self, a: &ActuatorState) {
        if let Some(i) = self
            .pending
            .iter()
            .position(|&(origin, _)| origin == a.stamp.origin_ns)
        {
            let (origin, _) = self.pending.remove(i);
            let latency = a.applied_ns.saturating_sub(origin);
            let x = self.t(a.applied_ns);
            self.series
                .slip_to_applied_ms
                .push(x, latency as f64 * 1e-6);
            if let Some(open) = &mut self.open {
                open.latency.saturating_record(latency.max(1));
                if latency > self.budget_ns {
                    open.misses += 1;
                }
            }
        }
        let x = self.t(a.stamp.publish_ns);
        let last = self.series.actuator_force_n.t_s.last();
        if last.is_none_or(|&lx| x - f64::from(lx) > 0.02) {
            self.series
                .actuator_force_n
                .push(x, f64::from(a.force_n) * 2.0);
        }
    }

    /// The slip regulator's state.
    pub fn slip(&mut self, s: &SlipState) {
        let x = self.t(s.stamp.publish_ns);
        self.series.beta.push(x, f64::from(s.beta));
        self.series.f_g_n.push(x, f64::from(s.setpoint_n));
        self.series.f_des_n.push(x, f64::from(s.desired_n));
    }

    /// Vision's indexes of one frame.
    pub fn indexes(&mut self, v: &VisionIndexes) {
        let x = self.t(v.stamp.publish_ns);
        for (k, series) in self.series.ifg.iter_mut().enumerate() {
            series.push(x, f64::from(v.ifg[k]));
        }
    }

    /// A decision of the phase machine.
    pub fn decision(&mut self, d: &GripDecision) {
        if d.kind == DecisionKind::Unholdable.code()
            && let Some(open) = &mut self.open
        {
            open.unholdable = true;
        }
    }

    /// A stamp of a chain's topic (`topic` from [`Judge::chain_topics`]).
    pub fn stamp(&mut self, topic: usize, stamp: &Stamp) {
        for m in self.latencies.observe(topic, stamp) {
            if m.kind == Span::Chain {
                let x = self.t(stamp.publish_ns);
                self.series.chains[m.index]
                    .latency_ms
                    .push(x, m.latency_ns as f64 * 1e-6);
            }
        }
    }

    /// A phase transition of the phase machine: opens and closes picks.
    pub fn phase(&mut self, p: &PhaseEvent) {
        self.on_phase(p);
    }

    /// The pick under way: its object's name and the phase it is in, when one is open.
    pub fn current(&self) -> Option<(String, Option<&str>)> {
        let open = self.open.as_ref()?;
        let name = self
            .names
            .get(open.object_id as usize)
            .cloned()
            .unwrap_or_else(|| format!("object {}", open.object_id));
        Some((name, open.phases.last().map(String::as_str)))
    }

    fn on_phase(&mut self, p: &PhaseEvent) {
        let x = self.t(p.stamp.publish_ns);
        let (Ok(from), Ok(to)) = (Phase::try_from(p.from), Phase::try_from(p.to)) else {
            return;
        };
        self.series.phase.push(x, f64::from(from.code()));
        self.series.phase.push(x, f64::from(to.code()));
        if let Some(open) = &mut self.open {
            open.phases.push(to.name().to_string());
        }
        match to {
            // A pick starts with its first approach; the approach after a correction
            // (paper 002's retreat and offset) is the same pick.
            Phase::Approach if from != Phase::Correct || self.open.is_none() => {
                self.open = Some(Open {
                    object_id: self.last_truth.map_or(0, |t| t.object_id),
                    started_ns: p.stamp.publish_ns,
                    reached_place: false,
                    dropped_before_place: false,
                    slips: 0,
                    latency: hist(),
                    misses: 0,
                    last_truth: self.last_truth,
                    peak_force_n: 0.0,
                    flags: 0,
                    phases: Vec::new(),
                    unholdable: false,
                });
            }
            Phase::Place => {
                if let Some(open) = &mut self.open {
                    open.reached_place = true;
                    open.dropped_before_place = open.flags & WorldTruth::DROPPED != 0;
                }
            }
            Phase::Idle | Phase::Failed => {
                if let Some(open) = self.open.take() {
                    let label = self.pick_label(open.object_id);
                    self.close(&open, from, p.stamp.publish_ns);
                    if let Some(row) = self.rows.last() {
                        self.progress
                            .push(Progress::Done(format!("{label}: {}", outcome_words(row))));
                    }
                }
                return;
            }
            _ => {}
        }
        if let Some(open) = &self.open {
            let label = self.pick_label(open.object_id);
            self.progress.push(Progress::Phase(format!(
                "{label}: {}",
                to.name().to_lowercase()
            )));
        }
    }

    fn close(&mut self, open: &Open, from: Phase, end_ns: u64) {
        let name = self
            .names
            .get(open.object_id as usize)
            .cloned()
            .unwrap_or_else(|| format!("object {}", open.object_id));
        let ms = |q: f64| {
            if open.latency.is_empty() {
                0.0
            } else {
                open.latency.value_at_quantile(q) as f64 * 1e-6
            }
        };
        self.rows.push(PickRow {
            object: name,
            success: !open.unholdable
                && judge(
                    open.reached_place,
                    open.flags & WorldTruth::HELD != 0,
                    open.dropped_before_place,
                ),
            unholdable: open.unholdable,
            dropped: open.flags & WorldTruth::DROPPED != 0,
            damaged: open.flags & (WorldTruth::DAMAGED | WorldTruth::CRUSHED) != 0,
            peak_force_n: open.peak_force_n,
            slips_corrected: open.slips,
            latency_samples: open.latency.len(),
            slip_to_applied_p50_ms: ms(0.5),
            slip_to_applied_p99_ms: ms(0.99),
            budget_misses: open.misses,
            outcome: from.name().to_string(),
            duration_s: end_ns.saturating_sub(open.started_ns) as f64 * 1e-9,
            phases: std::iter::once(Phase::Approach.name().to_string())
                .chain(open.phases.iter().cloned())
                .collect(),
        });
    }

    /// Writes `picks.md`, `picks.json`, `series.json` and the plots into `dir`.
    pub fn write(&self, dir: &Path, graph: &Graph) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let md = dir.join("picks.md");
        std::fs::write(&md, self.markdown(graph))
            .with_context(|| format!("writing {}", md.display()))?;
        let json = dir.join("picks.json");
        std::fs::write(&json, serde_json::to_string_pretty(&self.rows)?)
            .with_context(|| format!("writing {}", json.display()))?;
        let series = dir.join(RunSeries::FILE);
        std::fs::write(&series, serde_json::to_string(&self.series)?)
            .with_context(|| format!("writing {}", series.display()))?;
        let mut written = vec![md, json, series];
        written.extend(report::figures(dir, &self.series)?);
        Ok(written)
    }

    /// The table, as markdown.
    pub fn markdown(&self, graph: &Graph) -> String {
        markdown(&graph.name, &self.rows)
    }
}

/// A pick's outcome in words for the console: `placed, peak 2.66 N, 3 slips corrected`.
pub fn outcome_words(row: &PickRow) -> String {
    let what = if row.unholdable {
        "not holdable (put back)".to_string()
    } else if row.damaged && row.success {
        "placed but DAMAGED".to_string()
    } else if row.damaged {
        "DAMAGED".to_string()
    } else if row.dropped {
        "DROPPED".to_string()
    } else if row.success {
        "placed".to_string()
    } else {
        format!("not placed (ended in {})", row.outcome.to_lowercase())
    };
    format!(
        "{what}, peak {:.2} N, {} slip{} corrected, {:.1} s",
        row.peak_force_n,
        row.slips_corrected,
        if row.slips_corrected == 1 { "" } else { "s" },
        row.duration_s
    )
}

/// The pick table of a run, as markdown: the same for the realtime and the virtual executor.
pub fn markdown(graph_name: &str, rows: &[PickRow]) -> String {
    let mut s = format!("# deftgrip run — graph \"{graph_name}\"\n\n");
    s += "Judged from the simulated cell's ground truth. Latency: capture stamp of the tactile sample (or frame) that caused a corrective grip command → the actuator applied it, from the stamps.\n\n";
    s += "| object | success | damaged | peak force N | slips corrected | slip→applied p50 ms | p99 ms | budget misses |\n|---|---|---|---|---|---|---|---|\n";
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {:.2} | {} | {:.1} | {:.1} | {} |\n",
            r.object,
            if r.unholdable {
                "put back (unholdable)"
            } else if r.success {
                "yes"
            } else {
                "no"
            },
            if r.damaged { "yes" } else { "no" },
            r.peak_force_n,
            r.slips_corrected,
            r.slip_to_applied_p50_ms,
            r.slip_to_applied_p99_ms,
            r.budget_misses
        );
    }
    let ok = rows.iter().filter(|r| r.success && !r.damaged).count();
    s += &format!("\n{ok} of {} picks succeeded without damage.\n", rows.len());
    s
}
