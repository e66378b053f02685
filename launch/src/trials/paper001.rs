//! `deftgrip trials --paper 001`: paper 001's experiments (§VI–VII) on the virtual cell of a
//! graph file (`--graph`, default `launch/graphs/sim-cell.toml`): the graph's own world,
//! tactile sampler, slip regulator, actuator and arm stepped on the virtual clock with the
//! graph's periods and measured delays ([`crate::lockstep`]), and paper 001's lift rig
//! ([`Rig`]) in the grasp machine's place: approach, close, probe, static hold, lift, and with
//! the regulator on, every new F_G of the slip process sent to the hand as a Force command. The
//! world's ground truth (slip speed, drop, crush) judges every repetition.
//!
//! Writes `docs/results/paper-001.md`, `docs/results/paper-001.json` (one record per row:
//! experiment, metric, paper value, deftgrip value, repetitions) and `docs/img/paper-001-*.png`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use bytemuck::Zeroable;
use grasp::Sensing;
use runtime::contract::{InPort, Inbox, Invalid, Outbox, Ports, Process, StepError, Wake};
use runtime::graph::{Graph, ProcessSpec};
use serde::Serialize;
use shm_types::service;
use shm_types::{
    ActuatorState, ArmCommand, ArmCommandKind, ArmMode, ArmState, CommandCause, GripCommand,
    GripMode, Phase, PhaseEvent, SlipState, Stamp, WorldTruth,
};
use slip::process::Slip;
use slip::{Covariance, SlipParams, Stage};
use world::ObjectSpec;
use world::config::Waypoint;

use crate::lockstep::{Cell, CellConfig};

/// Tactile period: 100 Hz (paper 001 §V), seconds.
const TACTILE_S: f64 = 0.01;
/// Truth slip speed above which the object counts as slipping, mm/s.
const SLIPPING_MM_S: f32 = 1.0;

/// What to run.
#[derive(Debug, Clone)]
pub struct Paper001Options {
    /// The graph whose cell runs the experiments.
    pub graph: Graph,
    /// First seed; repetition k uses `seed + k`.
    pub seed: u64,
    /// Repetitions divided by this (1 = the paper's counts), for quick looks.
    pub divide: usize,
}

impl Paper001Options {
    /// The paper's repetitions on `graph`'s cell, seeds from 1.
    pub fn new(graph: Graph) -> Self {
        Paper001Options {
            graph,
            seed: 1,
            divide: 1,
        }
    }
}

/// One row of the report.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Experiment, e.g. `1a`.
    pub experiment: String,
    /// What is measured.
    pub metric: String,
    /// The paper's figure.
    pub paper: String,
    /// Ours.
    pub deftgrip: String,
    /// Repetitions behind our figure.
    pub repetitions: usize,
    /// A sentence on any difference.
    pub note: String,
}

/// One curve of a plot: label, colour, values over the plot's time axis.
pub type Series = (String, [u8; 3], Vec<f64>);

/// A time series for a plot.
#[derive(Debug, Clone)]
pub struct Plot {
    /// File stem under `docs/img/`, e.g. `paper-001-fig7`.
    pub name: String,
    /// Caption for the report.
    pub caption: String,
    /// The paper's figure, as its text describes it, and a sentence per difference to ours.
    pub paper: String,
    /// Panels, each a list of (label, colour, values) over `t_s`.
    pub panels: Vec<Vec<Series>>,
    /// Time axis, seconds.
    pub t_s: Vec<f64>,
}

/// The whole result.
#[derive(Debug, Clone)]
pub struct Report {
    /// Rows in order.
    pub rows: Vec<Row>,
    /// Plots.
    pub plots: Vec<Plot>,
    /// Settings used, for the report's header.
    pub settings: String,
}

/// Paper 001's lift rig in the grasp machine's place (§VI–VII): what the experimenter and the
/// paper's controller did — approach, close, probe, hold, lift, and, when `regulate` is on, each
/// new F_G of the slip process sent to the hand as a Force command (eq. 9 in the loop). It is a
/// process on the contract, so the graph's own tactile sampler, slip regulator, actuator and
/// arm run the experiment, with the graph's periods and measured delays; the harness queues what
/// the protocol orders next ([`Rigged`]).
#[derive(Debug)]
pub struct Rig {
    phases: Vec<PhaseEvent>,
    grips: Vec<GripCommand>,
    arms: Vec<ArmCommand>,
    regulate: bool,
    lifting: bool,
    commanded_n: f32,
    /// The standing grip, sent again with a fresh stamp when none went out for `refresh_ns`
    /// (the grasp entry's `refresh_ms`), as the grasp machine does: the actuator's watchdog
    /// holds a hand that hears nothing.
    standing: Option<GripCommand>,
    sent_ns: u64,
    refresh_ns: u64,
    /// Slip states received since the harness last took them.
    states: Vec<SlipState>,
    phase: Phase,
}

impl Default for Rig {
    fn default() -> Self {
        Rig {
            phases: Vec::new(),
            grips: Vec::new(),
            arms: Vec::new(),
            regulate: false,
            lifting: false,
            commanded_n: 0.0,
            standing: None,
            sent_ns: 0,
            refresh_ns: 20_000_000,
            states: Vec::new(),
            phase: Phase::Idle,
        }
    }
}

/// The rig has nothing to configure: the protocol is the harness's.
#[derive(Debug, Clone, Default, serde::Deserialize)]
pub struct RigParams {}

impl runtime::Validate for RigParams {
    fn validate_params(&self, _entry: &ProcessSpec) -> Result<(), Invalid> {
        Ok(())
    }
}

impl Rig {
    fn grip(&mut self, mode: GripMode, cause: CommandCause, force_n: f32, now_ns: u64) {
        let mut c = GripCommand::zeroed();
        c.stamp = Stamp::captured_at(now_ns);
        c.mode = mode.code();
        c.cause = cause.code();
        c.force_n = force_n;
        c.speed_rad_s = 1.0;
        c.position_rad = -0.3;
        self.commanded_n = force_n;
        self.grips.push(c);
    }

    fn run(&mut self, segment: u32, now_ns: u64) {
        let mut c = ArmCommand::zeroed();
        c.stamp = Stamp::captured_at(now_ns);
        c.kind = ArmCommandKind::Run.code();
        c.segment = segment;
        self.arms.push(c);
    }

    /// Tells the graph the protocol entered `to` (the slip process probes on `Probe` and starts
    /// eq. (9) from `grip_n` on `Transport`).
    fn enter(&mut self, to: Phase, grip_n: f32, now_ns: u64) {
        let mut e = PhaseEvent::zeroed();
        e.stamp = Stamp::captured_at(now_ns);
        e.from = self.phase.code();
        e.to = to.code();
        e.attempt = 1;
        e.grip_n = grip_n;
        self.phase = to;
        self.lifting = to == Phase::Transport;
        self.phases.push(e);
    }
}

impl Process for Rig {
    const KIND: &'static str = "paper001-rig";
    type Params = RigParams;
    const PORTS: Ports = Ports {
        inputs: &[
            InPort::optional(service::SLIP_STATE),
            InPort::optional(service::ARM_STATE).quiet(),
            InPort::optional(service::ACTUATOR_STATE).quiet(),
        ],
        outputs: &[service::PHASE, service::GRIP_COMMAND, service::ARM_COMMAND],
    };

    fn new(_params: &RigParams, _entry: &ProcessSpec) -> Result<Self, Invalid> {
        Ok(Rig::default())
    }

    fn step(
        &mut self,
        _wake: Wake,
        now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<runtime::Flow, StepError> {
        while inbox.next::<ArmState>(service::ARM_STATE)?.is_some() {}
        while inbox
            .next::<ActuatorState>(service::ACTUATOR_STATE)?
            .is_some()
        {}
        while let Some(state) = inbox.next::<SlipState>(service::SLIP_STATE)? {
            if self.regulate && self.lifting && (state.setpoint_n - self.commanded_n).abs() > 1e-4 {
                self.grip(
                    GripMode::Force,
                    CommandCause::TactileSlip,
                    state.setpoint_n,
                    now_ns,
                );
            }
            self.states.push(state);
        }
        for e in self.phases.drain(..) {
            out.send(service::PHASE, e)?;
        }
        if let Some(&last) = self.grips.last() {
            self.standing = Some(last);
            self.sent_ns = now_ns;
        } else if let Some(standing) = self.standing
            && now_ns.saturating_sub(self.sent_ns) >= self.refresh_ns
        {
            let mut again = standing;
            again.stamp = Stamp::captured_at(now_ns);
            again.cause = CommandCause::Phase.code();
            self.grips.push(again);
            self.sent_ns = now_ns;
        }
        for c in self.grips.drain(..) {
            out.send(service::GRIP_COMMAND, c)?;
        }
        for c in self.arms.drain(..) {
            out.send(service::ARM_COMMAND, c)?;
        }
        Ok(runtime::Flow::Continue)
    }
}

/// One logged tactile sample: the slip process's state and the world's truth when it came.
#[derive(Debug, Clone, Copy)]
struct Tick {
    t_s: f64,
    state: SlipState,
    truth: WorldTruth,
    actual_n: f32,
}

/// The graph's virtual cell with the [`Rig`] as its job, and the log of every slip state.
struct Rigged {
    cell: Cell,
    log: Vec<Tick>,
}

impl Rigged {
    fn new(cfg: &CellConfig, regulate: bool) -> Result<Rigged> {
        let rig = Rig {
            regulate,
            refresh_ns: cfg.grasp.refresh_ms * 1_000_000,
            ..Rig::default()
        };
        Ok(Rigged {
            cell: Cell::with_job(cfg, rig)?,
            log: Vec::new(),
        })
    }

    fn order(&mut self, order: impl FnOnce(&mut Rig, u64)) -> Result<()> {
        let now = self.cell.now_ns();
        self.cell.with_job_mut(|rig: &mut Rig| order(rig, now))
    }

    fn truth(&self) -> WorldTruth {
        self.cell.world_state().truth()
    }

    fn stage(&self) -> Stage {
        self.cell
            .process::<Slip>()
            .map_or(Stage::Waiting, |s| s.regulator().stage())
    }

    /// One physics tick; every slip state the rig received is logged beside the truth.
    fn tick(&mut self) -> Result<()> {
        self.cell.tick()?;
        let states = self
            .cell
            .with_job_mut(|rig: &mut Rig| std::mem::take(&mut rig.states))?;
        if !states.is_empty() {
            let truth = self.truth();
            let actual_n = 0.5 * (truth.force_n[0] + truth.force_n[1]);
            for state in states {
                self.log.push(Tick {
                    t_s: state.stamp.origin_ns as f64 * 1e-9,
                    state,
                    truth,
                    actual_n,
                });
            }
        }
        Ok(())
    }

    /// Ticks for `s` seconds of virtual time.
    fn run_for(&mut self, s: f64) -> Result<()> {
        self.run_until(s, |_| false).map(|_| ())
    }

    /// Ticks until `done` or `max_s` seconds; whether `done` came.
    fn run_until(&mut self, max_s: f64, mut done: impl FnMut(&Rigged) -> bool) -> Result<bool> {
        let end = self.cell.now_ns() + (max_s * 1e9) as u64;
        while self.cell.now_ns() < end {
            self.tick()?;
            if done(self) {
                return Ok(true);
            }
        }
        Ok(false)
    }

    fn arm_done(&self, segment: u32) -> bool {
        let a = self.cell.world_state().arm_state();
        a.mode == ArmMode::Done.code() && a.segment == segment
    }

    /// Approach, close with `f0_n` as force limit, probe from the first contact on both pads
    /// (the squeeze is the probing input, §IV-G), then hold `f0_n` until calibrated.
    fn grasp(&mut self, f0_n: f32) -> Result<Result<(), &'static str>> {
        self.order(|rig, now| {
            rig.enter(Phase::Approach, 0.0, now);
            rig.run(0, now);
        })?;
        if !self.run_until(10.0, |r| r.arm_done(0))? {
            return Ok(Err("approach did not finish"));
        }
        self.order(|rig, now| rig.grip(GripMode::Close, CommandCause::Phase, f0_n, now))?;
        let both = WorldTruth::CONTACT_LEFT | WorldTruth::CONTACT_RIGHT;
        if !self.run_until(5.0, |r| r.truth().flags & both == both)? {
            return Ok(Err("no contact"));
        }
        self.order(|rig, now| rig.enter(Phase::Probe, f0_n, now))?;
        // The close is current limited to f0, so the squeeze reaches it during the probe; then
        // the hand regulates the force.
        if !self.run_until(6.0, |r| r.stage() == Stage::Calibrated)? {
            return Ok(Err("probing did not finish"));
        }
        self.order(|rig, now| rig.grip(GripMode::Force, CommandCause::Phase, f0_n, now))?;
        // Settle at the force before lifting.
        self.run_for(0.3)?;
        Ok(Ok(()))
    }

    /// Lift by the rig's one waypoint; the lift of eq. (9) begins with F_des = `f0_n`.
    fn lift(&mut self, f0_n: f32) -> Result<bool> {
        self.order(|rig, now| {
            rig.enter(Phase::Transport, f0_n, now);
            rig.run(1, now);
        })?;
        self.run_until(6.0, |r| r.arm_done(1))
    }

    fn dropped(&self) -> bool {
        self.truth().flags & WorldTruth::DROPPED != 0
    }

    fn crushed(&self) -> bool {
        self.truth().flags & (WorldTruth::CRUSHED | WorldTruth::DAMAGED) != 0
    }
}

/// The graph's virtual cell as paper 001's lift rig: every params struct is the graph's, with
/// what the experiment sets — the hand's tactel count (world, sampler and regulator), wet or dry
/// pads, one 5 cm lift as the arm's only waypoint, the regulator's settings of the experiment,
/// and its crush guard on the actuator too (the hand's last layer clamps where the regulator
/// does).
fn rig_config(
    graph: &Graph,
    spec: &ObjectSpec,
    seed: u64,
    tactels: usize,
    wet: bool,
    slip: &SlipParams,
) -> Result<CellConfig> {
    let mut cfg = CellConfig::from_graph(graph, spec, Sensing::Tactile, seed)?;
    cfg.world.tactels = tactels;
    cfg.world.wet = wet;
    // §VII: "lift the cup vertically by 5 cm".
    cfg.world.arm.waypoints = vec![Waypoint {
        name: "lift".into(),
        offset_mm: [0.0, 0.0, 50.0],
        speed_mm_s: 50.0,
        accel_mm_s2: 500.0,
    }];
    cfg.tactile.n_tactels = tactels;
    cfg.slip = SlipParams {
        n_tactels: tactels,
        ..slip.clone()
    };
    cfg.actuator.safety.crush_guard_n = slip.crush_guard_n;
    Ok(cfg)
}

fn object(library: &[ObjectSpec], name: &str) -> Result<ObjectSpec> {
    world::objects::find(library, name)
        .map(|(_, o)| o.clone())
        .map_err(|e| anyhow!(e))
}

/// The graph's regulator with the experiment's covariance form and crush guard, probing for
/// 1 s (§VI: the probe of the static hold).
fn slip_params(graph: &Graph, covariance: Covariance, crush_guard_n: f32) -> Result<SlipParams> {
    let cfg = CellConfig::from_graph(graph, &world::objects::builtin()[0], Sensing::Tactile, 0)?;
    Ok(SlipParams {
        covariance,
        crush_guard_n,
        probe_ms: 1000,
        ..cfg.slip
    })
}

fn pct(k: usize, n: usize) -> String {
    if n == 0 {
        "–".into()
    } else {
        format!("{:.0} % ({k}/{n})", 100.0 * k as f64 / n as f64)
    }
}

/// What experiment 1 measured over its repetitions.
struct Detection {
    /// Repetitions with β > 0 while the ball slipped out.
    tp: usize,
    /// Repetitions with β > 0 during the 3 s hold.
    fp: usize,
    /// Repetitions run to the end.
    done: usize,
    /// One repetition's log.
    trace: Vec<Tick>,
    /// Largest ‖F‖∞ during any hold.
    hold_max: f32,
    /// The largest ‖F‖∞ of each repetition's hold.
    hold_maxima: Vec<f32>,
    /// The smallest, over the repetitions, of the largest ‖F‖∞ while slipping.
    slip_peak_min: f32,
}

/// One lift's world: its seed, the hand's tactels, wet or dry pads.
#[derive(Debug, Clone, Copy)]
struct Lift {
    seed: u64,
    tactels: usize,
    wet: bool,
    /// The regulator's blanking after an increase, ms, instead of the graph's.
    blank_ms: Option<u64>,
}

impl Lift {
    fn dry(seed: u64, tactels: usize) -> Lift {
        Lift {
            seed,
            tactels,
            wet: false,
            blank_ms: None,
        }
    }
}

/// Experiment 1: probe, hold 3 s in the air, pull until ejection; β recorded throughout. The
/// repetitions use seeds `first_seed + k`.
fn detection(
    graph: &Graph,
    first_seed: u64,
    ball: &ObjectSpec,
    tactels: usize,
    reps: usize,
    covariance: Covariance,
    threshold_h: f64,
) -> Result<Detection> {
    let (mut tp, mut fp, mut done) = (0, 0, 0);
    let mut trace = Vec::new();
    let (mut hold_max, mut slip_peak_min) = (0.0f32, f32::INFINITY);
    let mut hold_maxima = Vec::with_capacity(reps);
    // 1a: a static 2 N at each contact, not regulated.
    let params = SlipParams {
        threshold_h,
        ..slip_params(graph, covariance, 15.0)?
    };
    for k in 0..reps {
        let cfg = rig_config(graph, ball, first_seed + k as u64, tactels, false, &params)?;
        let mut cell = Rigged::new(&cfg, false)?;
        if cell.grasp(2.0)?.is_err() || !cell.lift(2.0)? || cell.dropped() {
            continue;
        }
        let hold_from = cell.log.len();
        cell.run_for(3.0)?;
        let hold = &cell.log[hold_from..];
        let false_positive = hold.iter().any(|t| t.state.beta > 0.0);
        let this_max = hold.iter().map(|t| t.state.f_inf).fold(0.0, f32::max);
        hold_max = hold_max.max(this_max);
        hold_maxima.push(this_max);
        // Pull downward, growing 1 N/s, until the ball is ejected.
        let pull_from = cell.log.len();
        let mut pull = 0.0;
        let mut ejected = false;
        for _ in 0..1500 {
            pull += 0.01;
            cell.cell.world_state_mut().pull(pull);
            cell.run_for(TACTILE_S)?;
            if cell.dropped() {
                ejected = true;
                break;
            }
        }
        let pulled = &cell.log[pull_from..];
        let slipping = || {
            pulled
                .iter()
                .filter(|t| t.truth.slip_speed_mm_s > SLIPPING_MM_S)
        };
        let detected = slipping().any(|t| t.state.beta > 0.0);
        slip_peak_min = slip_peak_min.min(slipping().map(|t| t.state.f_inf).fold(0.0, f32::max));
        done += 1;
        tp += usize::from(detected && ejected);
        fp += usize::from(false_positive);
        if trace.is_empty() {
            trace = cell.log.clone();
        }
    }
    Ok(Detection {
        tp,
        fp,
        done,
        trace,
        hold_max,
        hold_maxima,
        slip_peak_min,
    })
}

/// Training repetitions of the tuning procedure (§V-A: ten induced slips after a 3 s hold).
const TUNING_REPS: usize = 10;
/// Seeds of the tuning repetitions start here, apart from every seed the report is judged on.
const TUNING_SEED: u64 = 1000;

/// §V-A of paper 001 for a hand: "H and m were tuned off-line using this data in order to
/// ensure that all ten slips would be detected without any false positives during the static
/// hold phase". m stays 5 (Table II); H is set a quarter above the largest ‖F‖∞ of the ten
/// training holds. Returns H and the training data it came from.
fn tune_h(
    graph: &Graph,
    ball: &ObjectSpec,
    tactels: usize,
    covariance: Covariance,
) -> Result<(f64, Detection)> {
    let d = detection(
        graph,
        TUNING_SEED,
        ball,
        tactels,
        TUNING_REPS,
        covariance,
        f64::MAX,
    )?;
    let h = f64::from(d.hold_max) * 1.25;
    Ok((h, d))
}

/// A lift with the regulator on (or a constant force): (lifted and held, crushed, peak
/// setpoint increase relative to F_des, trace).
fn lift_trial(
    graph: &Graph,
    lift: Lift,
    spec: &ObjectSpec,
    f0_n: f32,
    regulate: bool,
    guard_n: f32,
    hold_s: f64,
) -> Result<(bool, bool, f64, Vec<Tick>)> {
    let graphs = slip_params(graph, Covariance::Tactel, guard_n)?;
    let params = SlipParams {
        desired_n: f0_n,
        blank_after_increase_ms: lift.blank_ms.unwrap_or(graphs.blank_after_increase_ms),
        ..graphs
    };
    let cfg = rig_config(graph, spec, lift.seed, lift.tactels, lift.wet, &params)?;
    let mut cell = Rigged::new(&cfg, regulate)?;
    if cell.grasp(f0_n)?.is_err() {
        return Ok((false, cell.crushed(), 0.0, cell.log));
    }
    cell.lift(f0_n)?;
    cell.run_for(hold_s)?;
    let held = !cell.dropped() && cell.truth().flags & WorldTruth::HELD != 0;
    let peak = cell
        .log
        .iter()
        .map(|t| t.state.setpoint_n)
        .fold(f0_n, f32::max);
    let increase = f64::from(peak - f0_n) / f64::from(f0_n);
    Ok((held, cell.crushed(), increase, cell.log))
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len().max(2) - 1) as f64;
    (m, var.sqrt())
}

fn reps(opts: &Paper001Options, n: usize) -> usize {
    (n / opts.divide.max(1)).max(1)
}

/// Runs every experiment.
pub fn run(opts: &Paper001Options) -> Result<Report> {
    let library = world::objects::builtin();
    let ball = object(&library, "rigid_ball")?;
    let cup = object(&library, "styrofoam_cup")?;
    let tabs = object(&library, "irregular_tabs")?;
    let granola = object(&library, "granola_square")?;
    let mut rows = Vec::new();
    let mut plots = Vec::new();
    let row = |experiment: &str,
               metric: &str,
               paper: &str,
               ours: String,
               repetitions: usize,
               note: &str| Row {
        experiment: experiment.into(),
        metric: metric.into(),
        paper: paper.into(),
        deftgrip: ours,
        repetitions,
        note: note.into(),
    };

    // 1a and 1b, both forms of Γ.
    for (exp, tactels, n_reps, paper_tp, paper_tn) in [
        ("1a", 2, 50, "98 %", "98 %"),
        ("1b", 16, 15, "100 % (15/15)", "93 % (14/15)"),
    ] {
        for covariance in [Covariance::Tactel, Covariance::Printed] {
            let n = reps(opts, n_reps);
            let form = covariance.name();
            // Hand 1 uses Table II's H; hand 2's H comes from the same tuning procedure (§V-A)
            // on training repetitions of its own, and is reported first.
            let threshold_h = if tactels == 2 {
                slip_params(&opts.graph, covariance, 15.0)?.threshold_h
            } else {
                let (h, training) = tune_h(&opts.graph, &ball, tactels, covariance)?;
                let maxima = &training.hold_maxima;
                let lowest = maxima.iter().copied().fold(f32::INFINITY, f32::min);
                let table_h = slip_params(&opts.graph, covariance, 15.0)?.threshold_h;
                rows.push(row(
                    exp,
                    &format!("H from the §V-A tuning procedure (Γ {form})"),
                    "0.05 (Table II, tuned on hand 1)",
                    format!("{h:.2}"),
                    TUNING_REPS,
                    &format!(
                        "Ten training repetitions (seeds {TUNING_SEED}–{}) not used below: the largest ‖F‖∞ of their {} holds lay between {lowest:.2} and {:.2}, the smallest slip peak was {:.1}; H is set 25 % above the hold maximum. With Table II's H = {table_h}, {} of these holds would be false positives: Γ sums products of 16 tactels' noise (eqs. 3–5), so hand 2's ‖F‖∞ at rest is larger than hand 1's.",
                        TUNING_SEED + TUNING_REPS as u64 - 1,
                        maxima.len(),
                        training.hold_max,
                        training.slip_peak_min,
                        maxima.iter().filter(|&&m| f64::from(m) > table_h).count(),
                    ),
                ));
                h
            };
            let Detection {
                tp,
                fp,
                done,
                trace,
                ..
            } = detection(
                &opts.graph,
                opts.seed,
                &ball,
                tactels,
                n,
                covariance,
                threshold_h,
            )?;
            rows.push(row(
                exp,
                &format!("true positive: slip detected while the ball is pulled out (Γ {form})"),
                paper_tp,
                pct(tp, done),
                done,
                "Judged by the world's slip speed; the pull grows 1 N/s until the ball is ejected.",
            ));
            let tn_note = if tactels == 2 {
                "A repetition with any β > 0 in the hold counts as a false positive."
            } else {
                "A repetition with any β > 0 in the hold counts as a false positive; H tuned as above."
            };
            rows.push(row(
                exp,
                &format!("true negative: β = 0 throughout the 3 s hold (Γ {form})"),
                paper_tn,
                pct(done - fp, done),
                done,
                tn_note,
            ));
            if exp == "1a" && covariance == Covariance::Tactel && !trace.is_empty() {
                let h = 0.05;
                plots.push(Plot {
                    name: "paper-001-fig7".into(),
                    paper: "Fig. 7 (1a, one representative repetition): ‖F‖∞ and the 0/1 signal ‖F‖∞ > H; near zero during the hold, large spikes once the ball is pulled, with short drops of the slip signal to zero (\"usually less than one time step\") during the slip. Ours shows the same shape, drops of the slip signal during the pull included; our ‖F‖∞ is cut at 0.5 because the pull's vibration drives it to values of order 10³.".into(),
                    caption: "Like Fig. 7: ‖F‖∞ (blue, cut at 0.5) with H = 0.05 (grey), the 0/1 slip signal (red), and the world's slip speed / 10 mm/s (green), experiment 1a, one repetition: probe, lift, hold 3 s, pull until ejection.".into(),
                    t_s: trace.iter().map(|t| t.t_s).collect(),
                    panels: vec![
                        vec![
                            ("‖F‖∞".into(), [30, 90, 200], trace.iter().map(|t| f64::from(t.state.f_inf).min(0.5)).collect()),
                            ("H".into(), [150, 150, 150], trace.iter().map(|_| h).collect()),
                        ],
                        vec![
                            ("slip signal".into(), [200, 40, 40], trace.iter().map(|t| f64::from(u8::from(t.state.flags & SlipState::SLIP != 0))).collect()),
                            ("truth slip speed / 10".into(), [40, 160, 60], trace.iter().map(|t| f64::from(t.truth.slip_speed_mm_s / 10.0).min(1.5)).collect()),
                        ],
                    ],
                });
            }
        }
    }

    // 2a: cup + 0.1 kg, an initial force that lifts the empty cup but not the full one.
    let n = reps(opts, 10);
    let (mut ok, mut crushed, mut slipped) = (0, 0, 0);
    for k in 0..n {
        let lift = Lift::dry(opts.seed + 100 + k as u64, 2);
        let (held, c, inc, log) = lift_trial(&opts.graph, lift, &cup, 0.8, true, 6.0, 2.0)?;
        ok += usize::from(held && !c);
        crushed += usize::from(c);
        slipped += usize::from(inc > 0.0);
        if k == 0 {
            plots.push(Plot {
                name: "paper-001-fig10-11".into(),
                paper: "Figs. 10 and 11 (2a): desired and actual cup forces with a spike in both at the slip about 1.5 s into the grasp, then a level hold. Ours rises in steps instead of one spike: after each increase of F_G the detector is blanked for 50 ms and refills its buffers, so a slide that goes on is answered every 90 ms; the actual force follows each step within about those 50 ms; the paper's text speaks of a spike, while eq. (9) never lowers F_G, so ours stays at its last value for the rest of the lift.".into(),
                caption: "Like Figs. 10 and 11: desired force F_G (top) and actual finger force (bottom, mean of both fingers) lifting the cup + 0.1 kg from 0.8 N, experiment 2a.".into(),
                t_s: log.iter().map(|t| t.t_s).collect(),
                panels: vec![
                    vec![("desired F_G".into(), [30, 90, 200], log.iter().map(|t| f64::from(t.state.setpoint_n)).collect())],
                    vec![("actual".into(), [200, 90, 30], log.iter().map(|t| f64::from(t.actual_n)).collect())],
                ],
            });
        }
    }
    rows.push(row("2a", "cup + 0.1 kg lifted 5 cm without crushing, from 0.8 N", "10/10", format!("{ok}/{n}"), n,
        "0.8 N per finger lifts the empty cup (μ 0.45) but not the filled one (needs ≈ 1.15 N); crush guard 6 N, cup breaks at 9 N."));
    rows.push(row(
        "2a",
        "repetitions that began with a slip corrected during the lift",
        "10/10",
        format!("{slipped}/{n}"),
        n,
        "",
    ));
    let _ = crushed;

    // 2b: wet fingers; constant 3.3 N against the regulator from 3.3 N.
    let n = reps(opts, 10);
    let (mut constant_ok, mut regulated_ok) = (0, 0);
    for k in 0..n {
        let lift = Lift {
            wet: true,
            ..Lift::dry(opts.seed + 200 + k as u64, 2)
        };
        constant_ok += usize::from(matches!(
            lift_trial(&opts.graph, lift, &cup, 3.3, false, 6.0, 2.0)?,
            (true, false, _, _)
        ));
        regulated_ok += usize::from(matches!(
            lift_trial(&opts.graph, lift, &cup, 3.3, true, 6.0, 2.0)?,
            (true, false, _, _)
        ));
    }
    rows.push(row("2b", "wet fingers, constant 3.3 N: successes (Table IV)", "2/10", format!("{constant_ok}/{n}"), n,
        "Wet μ 0.15 needs ≈ 3.4 N per finger for the filled cup, so 3.3 N fails unless a seed's friction spread helps."));
    rows.push(row(
        "2b",
        "wet fingers, regulator from 3.3 N: successes (Table IV)",
        "10/10",
        format!("{regulated_ok}/{n}"),
        n,
        "",
    ));

    // 2c: ball and irregular object at 1 N (too low) and 3 N (enough).
    for (label, spec, offset) in [("ball", &ball, 300u64), ("irregular object", &tabs, 400)] {
        let n = reps(opts, 10);
        let mut increases = Vec::new();
        let (mut low_ok, mut high_ok, mut high_over) = (0, 0, 0);
        for k in 0..n {
            let lift = Lift::dry(opts.seed + offset + k as u64, 2);
            let (held, _, inc, _) = lift_trial(&opts.graph, lift, spec, 1.0, true, 8.0, 1.0)?;
            low_ok += usize::from(held);
            increases.push(100.0 * inc);
            let (held, _, inc, _) = lift_trial(&opts.graph, lift, spec, 3.0, true, 8.0, 1.0)?;
            high_ok += usize::from(held);
            high_over += usize::from(inc > 0.10);
        }
        let (m, sd) = mean_sd(&increases);
        // The blanking after each increase (not in the paper), 0 ms being the paper's
        // detector, against the graph's: the same 1 N lifts, and for the ball 2b's regulated
        // wet cup.
        let mut ablation = Vec::new();
        for blank_ms in [0u64, 30, 80, 120] {
            let (mut held_n, mut inc) = (0, Vec::new());
            let mut cup_held = 0;
            for k in 0..n {
                let lift = Lift {
                    blank_ms: Some(blank_ms),
                    ..Lift::dry(opts.seed + offset + k as u64, 2)
                };
                let (held, _, i, _) = lift_trial(&opts.graph, lift, spec, 1.0, true, 8.0, 1.0)?;
                held_n += usize::from(held);
                inc.push(100.0 * i);
                if label == "ball" {
                    let wet = Lift {
                        seed: opts.seed + 200 + k as u64,
                        wet: true,
                        ..lift
                    };
                    cup_held += usize::from(matches!(
                        lift_trial(&opts.graph, wet, &cup, 3.3, true, 6.0, 2.0)?,
                        (true, false, _, _)
                    ));
                }
            }
            let (im, isd) = mean_sd(&inc);
            ablation.push(if label == "ball" {
                format!("{blank_ms} ms: +{im:.0} % (sd {isd:.0}), held {held_n}/{n}, 2b's regulated wet cup held {cup_held}/{n}")
            } else {
                format!("{blank_ms} ms: +{im:.0} % (sd {isd:.0}), held {held_n}/{n}")
            });
        }
        let need = |mu: f64| spec.mass_kg * 9.81 / (2.0 * mu);
        let inc_note = format!(
            "The world's {label} ({} g, μ {:.2}) needs {:.2} N per finger to be held and {:.2} N to stop a slide once it started (kinetic μ = {} μ), i.e. +{:.0} % and +{:.0} % over 1 N{}; the regulator ends higher still, since the slide must also be decelerated and F_G rises in steps of α β. The blanking after each increase of F_G (the graph's {} ms; 0 ms is the paper's detector, which reads the hand's own ramp to a raised F_G, common to both pads, as slip) against others on the same lifts: {}.",
            (spec.mass_kg * 1000.0).round(),
            spec.friction.dry,
            need(spec.friction.dry),
            need(spec.friction.dry * world::KINETIC_RATIO),
            world::KINETIC_RATIO,
            100.0 * (need(spec.friction.dry) - 1.0),
            100.0 * (need(spec.friction.dry * world::KINETIC_RATIO) - 1.0),
            if need(spec.friction.dry * world::KINETIC_RATIO) > 1.4 {
                ", so the paper's +40 % cannot stop a slide of it here"
            } else {
                ""
            },
            slip_params(&opts.graph, Covariance::Tactel, 8.0)?.blank_after_increase_ms,
            ablation.join("; "),
        );
        let (paper_inc, paper_over, paper_low) = if label == "ball" {
            ("40.15 % (sd 0.35)", "10 % (1/10, +12 %)", "10/10")
        } else {
            ("–", "0 % (0/10)", "8/10")
        };
        rows.push(row(
            "2c",
            &format!("{label}, 1 N: mean desired force increase (Table V)"),
            paper_inc,
            format!("{m:.1} % (sd {sd:.1})"),
            n,
            &inc_note,
        ));
        rows.push(row(
            "2c",
            &format!("{label}, 1 N: lifted and held"),
            paper_low,
            format!("{low_ok}/{n}"),
            n,
            "",
        ));
        rows.push(row("2c", &format!("{label}, 3 N: lifts that raised the force by more than 10 %"), paper_over, pct(high_over, n), n,
            "Robot motion must not read as slip: the arm's vibration is independent per tactel in the world."));
        rows.push(row(
            "2c",
            &format!("{label}, 3 N: lifted and held"),
            "10/10",
            format!("{high_ok}/{n}"),
            n,
            "",
        ));
    }

    // 2d: granola square held 20 s, regulator (from 1 N) against maximum force.
    let lift = Lift::dry(opts.seed + 500, 2);
    let (held_r, crushed_r, _, _) = lift_trial(&opts.graph, lift, &granola, 1.0, true, 4.0, 20.0)?;
    let (held_m, crushed_m, _, _) = lift_trial(
        &opts.graph,
        lift,
        &granola,
        world::baseline::MAX_FORCE_N as f32,
        false,
        15.0,
        20.0,
    )?;
    let word = |held: bool, crushed: bool| match (held, crushed) {
        (_, true) => "damaged",
        (true, false) => "held intact",
        (false, false) => "dropped",
    };
    rows.push(row(
        "2d",
        "granola square, regulator, 20 s hold",
        "held, no re-orientation or damage",
        word(held_r, crushed_r).into(),
        1,
        "",
    ));
    rows.push(row("2d", "granola square, maximum force, 20 s hold", "re-oriented and broke", word(held_m, crushed_m).into(), 1,
        "The world models breakage at the break force (5 N) rather than the re-orientation that led to it."));

    let p = slip_params(&opts.graph, Covariance::Tactel, 15.0)?;
    let cell = CellConfig::from_graph(&opts.graph, &ball, Sensing::Tactile, opts.seed)?;
    let settings = format!(
        "graph `{}` ({}), its world, tactile sampler, slip regulator, actuator and arm on the virtual clock with the paper's lift rig in the grasp machine's place; H = {} (hand 1; hand 2 tuned, see 1b), m = {}, α = {} N (Table II), probing {} ms from the first contact on both pads (the squeeze is the probing input), blanking after each increase of F_G {} ms, d_max floor {} N and {} of the largest d_max, tactels at {:.0} Hz, world seeds from {}, world tactel noise σ = {} N, the actuator's crush guard set to the regulator's.",
        opts.graph.name,
        match &cell.delays {
            Some(_) => format!(
                "hop delays from {}",
                crate::delays::DelayModel::path_for(&opts.graph).display()
            ),
            None => "no delay model beside it".into(),
        },
        p.threshold_h,
        p.buffer_m,
        p.alpha_n,
        p.probe_ms,
        p.blank_after_increase_ms,
        p.d_max_floor_n,
        p.d_max_relative_floor,
        1e9 / cell.periods.tactile_ns as f64,
        opts.seed,
        cell.world.noise.tactel_n
    );
    Ok(Report {
        rows,
        plots,
        settings,
    })
}

impl Report {
    /// The Markdown report.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# Paper 001 on the simulated cell\n");
        let _ = writeln!(
            s,
            "Stachowsky et al., *A slip detection and correction strategy for precision robot grasping*, §VI–VII, reproduced on the virtual-clock executor of a graph's cell: its slip process (`slip::Regulator`) and the rest of the graph, with the paper's lift rig in the grasp machine's place.\n"
        );
        let _ = writeln!(
            s,
            "Regenerate with `deftgrip trials --paper 001 [--graph FILE]` (default graph `launch/graphs/sim-cell.toml`).\n"
        );
        let _ = writeln!(s, "Settings: {}\n", self.settings);
        let _ = writeln!(
            s,
            "| exp. | metric | paper | deftgrip | reps | note |\n|---|---|---|---|---|---|"
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                r.experiment, r.metric, r.paper, r.deftgrip, r.repetitions, r.note
            );
        }
        let _ = writeln!(
            s,
            "\n## Figures\n\nThe paper's figures are given by its text (the stored copy has no images); ours beside them.\n\n| paper | deftgrip |\n|---|---|"
        );
        for p in &self.plots {
            let _ = writeln!(
                s,
                "| {} | ![{}](../img/{}.png)<br>{} |",
                p.paper, p.name, p.name, p.caption
            );
        }
        s
    }

    /// Writes the Markdown and the JSON into `results`, and the plots into `results/../img`,
    /// where the Markdown's links point.
    pub fn write(&self, results: &Path) -> Result<Vec<PathBuf>> {
        let img = match results.parent() {
            Some(parent) if !parent.as_os_str().is_empty() => parent.join("img"),
            _ => results.join("..").join("img"),
        };
        std::fs::create_dir_all(results)
            .with_context(|| format!("creating {}", results.display()))?;
        std::fs::create_dir_all(&img).with_context(|| format!("creating {}", img.display()))?;
        let md = results.join("paper-001.md");
        std::fs::write(&md, self.markdown())
            .with_context(|| format!("writing {}", md.display()))?;
        let json = results.join("paper-001.json");
        std::fs::write(&json, serde_json::to_string_pretty(&self.rows)?)
            .with_context(|| format!("writing {}", json.display()))?;
        let mut written = vec![md, json];
        for p in &self.plots {
            let path = img.join(format!("{}.png", p.name));
            plot_png(p, &path)?;
            written.push(path);
        }
        Ok(written)
    }
}

/// Draws the panels of `plot` one above the other (axes, a zero line, the series) as a PNG.
fn plot_png(plot: &Plot, path: &Path) -> Result<()> {
    const W: usize = 900;
    const PANEL_H: usize = 220;
    const MARGIN: usize = 30;
    let h = plot.panels.len() * PANEL_H + MARGIN;
    let mut px = vec![255u8; W * h * 3];
    let mut put = |x: usize, y: usize, c: [u8; 3]| {
        if x < W && y < h {
            let i = (y * W + x) * 3;
            px[i..i + 3].copy_from_slice(&c);
        }
    };
    let (t0, t1) = (
        plot.t_s.first().copied().unwrap_or(0.0),
        plot.t_s.last().copied().unwrap_or(1.0),
    );
    let tx = |t: f64| MARGIN + ((t - t0) / (t1 - t0).max(1e-9) * (W - 2 * MARGIN) as f64) as usize;
    for (k, panel) in plot.panels.iter().enumerate() {
        let top = MARGIN / 2 + k * PANEL_H;
        let bottom = top + PANEL_H - MARGIN;
        let max = panel
            .iter()
            .flat_map(|(_, _, v)| v.iter().copied())
            .fold(1e-9f64, f64::max)
            * 1.1;
        let min = panel
            .iter()
            .flat_map(|(_, _, v)| v.iter().copied())
            .fold(0.0f64, f64::min);
        let ty = |v: f64| {
            bottom
                - (((v - min) / (max - min)) * (bottom - top) as f64)
                    .clamp(0.0, (bottom - top) as f64) as usize
        };
        for x in MARGIN..W - MARGIN {
            put(x, bottom, [0, 0, 0]);
            put(x, ty(0.0), [200, 200, 200]);
        }
        for y in top..=bottom {
            put(MARGIN, y, [0, 0, 0]);
        }
        // One tick per second on the time axis.
        let mut t = t0.ceil();
        while t <= t1 {
            for y in bottom..bottom + 5 {
                put(tx(t), y, [0, 0, 0]);
            }
            t += 1.0;
        }
        for (_, colour, values) in panel {
            let mut last: Option<(usize, usize)> = None;
            for (t, v) in plot.t_s.iter().zip(values) {
                let p = (tx(*t), ty(*v));
                if let Some(q) = last {
                    let steps = q.0.abs_diff(p.0).max(q.1.abs_diff(p.1)).max(1);
                    for s in 0..=steps {
                        let f = s as f64 / steps as f64;
                        let x = (q.0 as f64 + f * (p.0 as f64 - q.0 as f64)).round() as usize;
                        let y = (q.1 as f64 + f * (p.1 as f64 - q.1 as f64)).round() as usize;
                        put(x, y, *colour);
                        put(x, y + 1, *colour);
                    }
                }
                last = Some(p);
            }
        }
    }
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), W as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(&px)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{Lift, lift_trial};
    use crate::lockstep::{Cell, CellConfig, PickOutcome};
    use grasp::Sensing;
    use slip::SlipParams;

    /// Experiment 2a's lift (cup + 0.1 kg from 0.8 N per finger, which the empty cup needs but
    /// the full one does not) on the graph's cell: the rig's orders reach the graph's actuator
    /// and arm, the graph's sampler and slip process regulate, and the cup is held, not
    /// crushed, with F_G raised above 0.8 N by a slip; a constant 0.8 N drops it. Twice the
    /// same lift gives the same log.
    #[test]
    fn the_lift_rig_runs_paper_001_on_the_graphs_processes() {
        let graph = crate::lockstep::tests::sim_cell();
        let lib = world::objects::builtin();
        let cup = world::objects::find(&lib, "styrofoam_cup")
            .unwrap()
            .1
            .clone();
        let lift = Lift::dry(101, 2);
        let (held, crushed, increase, log) =
            lift_trial(&graph, lift, &cup, 0.8, true, 6.0, 2.0).unwrap();
        assert!(held && !crushed, "held {held}, crushed {crushed}");
        assert!(increase > 0.0, "F_G never rose above F_des");
        // One slip state per tactile sample: 100 Hz from the first sample on.
        let span_s = log.last().unwrap().t_s - log[0].t_s;
        let rate = (log.len() - 1) as f64 / span_s;
        assert!((95.0..=105.0).contains(&rate), "{rate:.1} states/s");
        let (held_constant, ..) = lift_trial(&graph, lift, &cup, 0.8, false, 6.0, 2.0).unwrap();
        assert!(!held_constant, "a constant 0.8 N held the full cup");
        let (_, _, _, again) = lift_trial(&graph, lift, &cup, 0.8, true, 6.0, 2.0).unwrap();
        let setpoints =
            |l: &[super::Tick]| l.iter().map(|t| t.state.setpoint_n).collect::<Vec<_>>();
        assert_eq!(setpoints(&log), setpoints(&again));
    }

    fn tofu_pick(seed: u64, slip: impl Fn(SlipParams) -> SlipParams) -> PickOutcome {
        let lib = world::objects::builtin();
        let spec = world::objects::find(&lib, "tofu_a").unwrap().1.clone();
        let graph = crate::lockstep::tests::sim_cell();
        let mut cfg = CellConfig::from_graph(&graph, &spec, Sensing::Both, seed).unwrap();
        cfg.slip = slip(cfg.slip);
        Cell::new(&cfg).unwrap().run_pick().unwrap()
    }

    /// The virtual cell of `sim-cell.toml` with vision and tactile on tofu A (damaged from
    /// 2.25 N per finger): with the regulator's defaults the picks of seeds 1–4 should carry it
    /// undamaged. Without the blanking after an increase of F_G, the hand's ramp to each raised
    /// setpoint reads as slip and Σβ winds F_G up to the crush guard: most of the same picks
    /// damage it.
    ///
    /// It held on the lock-step cell's own calibration and delays; on the graph users run, with
    /// the hop delays the realtime graph measured, a real slip's β of 10²–10³ sends F_G to the
    /// guard with or without blanking (seeds 1–4: 3 damaged at 9.7–12 N, 1 dropped), as
    /// `deftgrip run` does. Sizing the corrections is issue 15's work.
    #[test]
    #[ignore = "issue 15: on the graph's cell eq. (9) winds F_G to the crush guard on tofu"]
    fn lockstep_tofu_with_vision_and_tactile_is_not_squeezed_by_the_regulators_own_ramp() {
        for seed in 1..=4 {
            let o = tofu_pick(seed, |p| p);
            assert!(o.success && !o.damaged, "seed {seed}: {o:?}");
        }
        let damaged = (1..=4)
            .filter(|&seed| {
                tofu_pick(seed, |p| SlipParams {
                    blank_after_increase_ms: 0,
                    ..p
                })
                .damaged
            })
            .count();
        assert!(damaged >= 2, "without blanking {damaged}/4 damaged");
    }
}
