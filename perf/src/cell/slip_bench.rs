//! Section 4: the slip response of the multi-process graph on the simulated cell, judged
//! from the world's ground truth and timed from the processes' stamps.

use super::*;

/// One slip-response run (with or without vision).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlipRun {
    /// `without vision`, `with vision on CPU 0`.
    pub label: String,
    /// Graph file.
    pub graph: String,
    /// Measured window, seconds.
    pub seconds: f64,
    /// Slip onsets while held (world truth crossing the threshold after a quiet spell), all of
    /// them, including those too close to the end of the window to be judged.
    #[serde(default)]
    pub onsets: u64,
    /// Onsets outside the grasp's Transport phase (the hand relaxing at the place pose, where
    /// the regulator is not meant to act): not judged.
    #[serde(default)]
    pub outside_transport: u64,
    /// Judged slips: the onsets in Transport at least [`SLIP_WINDOW_NS`] before the end of the
    /// window.
    /// Every judged slip is corrected, uncorrected or unresolved.
    pub slips: u64,
    /// Judged slips followed by a corrective command applied in time (see [`analyse`]).
    pub corrected: u64,
    /// Judged slips never corrected: no corrective command applied within [`SLIP_WINDOW_NS`]
    /// and before the next onset. Counted as budget misses.
    pub uncorrected: u64,
    /// Judged slips whose onset time is uncertain (the observer lost world truth just before
    /// it); not in the latency statistics.
    pub unresolved: u64,
    /// Of the uncorrected, those whose grip in force at the onset was already the largest the
    /// run commanded (the crush guard): nothing left to correct with. Included in
    /// `uncorrected`; the protocol is meant to keep it at 0.
    pub at_guard: u64,
    /// Slip onset (world truth) → first corrective command applied (actuator `applied_ns`).
    pub onset_to_applied: Percentiles,
    /// Slip onset → capture of the tactile sample that raised the corrective command: the
    /// detection (sampling at 100 Hz and the regulator's m-sample buffer).
    #[serde(default)]
    pub onset_to_capture: Percentiles,
    /// Tactile capture (the corrective command's origin stamp) → applied: the pipeline.
    pub capture_to_applied: Percentiles,
    /// Judged slips whose onset came within [`DETECTOR_BLIND_NS`] after the regulator last read
    /// slip (β > 0 in `slip/state`, so it raised F_G and was still blanked or refilling its
    /// buffers at the onset).
    #[serde(default)]
    pub after_raise: u64,
    /// Onset → applied of the corrected slips among `after_raise`.
    #[serde(default)]
    pub onset_to_applied_after_raise: Percentiles,
    /// Onset → applied of the other corrected slips (the detector was ready at the onset).
    #[serde(default)]
    pub onset_to_applied_ready: Percentiles,
    /// Onset → capture of the first tactile sample the regulator read as slip (β > 0) at or
    /// after it, for the corrected slips: the detection alone.
    #[serde(default)]
    pub onset_to_detection: Percentiles,
    /// TactileSlip raises of the grip not within [`SLIP_WINDOW_NS`] after any slip onset (the
    /// regulator reading something other than slip as slip).
    #[serde(default)]
    pub raises_without_slip: u64,
    /// Spacing of consecutive `tactile/sample` capture stamps (10 ms nominal).
    #[serde(default)]
    pub tactile_spacing: Percentiles,
    /// Tactile samples spaced more than 2 ms away from 10 ms from the previous one.
    #[serde(default)]
    pub tactile_off_period: u64,
    /// Corrected onsets over the 80 ms budget plus the uncorrected ones.
    pub budget_misses: u64,
    /// Holds: times the object was lifted off the table in the hand (world truth HELD rising).
    #[serde(default)]
    pub holds: u32,
    /// Transports: times the grasp machine entered Transport (a lift with Σβ = 0 and the grip
    /// at F_des).
    #[serde(default)]
    pub transports: u32,
    /// Objects presented (picks begun), from the truth's object index changes; the
    /// benchmark's graphs present the same object again, so see `holds`.
    pub objects: u32,
    /// vision/indexes per second during the run (0 without vision).
    pub vision_fps: f64,
    /// Lost messages on the observer's inputs (sequence gaps): truth, commands, states.
    pub observer_gaps: [u32; 3],
    /// What the OS granted the observer thread.
    pub observer: String,
    /// Load average (1/5/15 min) just before and just after the run.
    #[serde(default)]
    pub load: [String; 2],
    /// The disturbance and the grasp as the graph file sets them, in words.
    #[serde(default)]
    pub protocol: String,
    /// Resident memory of every process of the graph, sampled through the run.
    #[serde(default)]
    pub memory: Vec<GraphResident>,
    /// Shared memory per service of the graph, at the end of the run.
    #[serde(default)]
    pub shared: Vec<ServiceShm>,
    /// Frame size of the camera (0 × 0 without one).
    #[serde(default)]
    pub frame_px: [u32; 2],
    /// Motion commands the grasp machine sent again because the arm did not start moving.
    #[serde(default)]
    pub arm_resends: u64,
    /// Warnings and errors the graph's processes logged (the first [`MAX_WARNINGS`]), and
    /// how many there were in all.
    #[serde(default)]
    pub warnings: Vec<String>,
    /// All warnings and errors logged.
    #[serde(default)]
    pub warning_count: u64,
}

/// Warnings kept in a [`SlipRun`].
pub const MAX_WARNINGS: usize = 20;

/// Resident memory of one graph process at one moment of a slip run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphResident {
    /// Process name in the graph.
    pub process: String,
    /// Seconds since the observer started.
    pub at_s: f64,
    /// /proc/<pid>/status.
    pub resident: Resident,
}

/// Graph processes are sampled this often during a slip run.
pub const MEMORY_EVERY: Duration = Duration::from_secs(10);
/// Growth is measured from the first sample at or after this (the warm-up: the first picks,
/// iceoryx2 connections, lazily touched shared memory).
pub const MEMORY_WARM_UP_S: f64 = 60.0;

impl SlipRun {
    /// Per process: (name, resident memory at the first sample after the warm-up, at the last
    /// sample). A process with no sample after the warm-up has no row.
    pub fn memory_growth(&self) -> Vec<(String, Resident, Resident)> {
        let mut names: Vec<&str> = self.memory.iter().map(|m| m.process.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        names
            .into_iter()
            .filter_map(|name| {
                let mut mine = self.memory.iter().filter(|m| m.process == name);
                let warm = mine.clone().find(|m| m.at_s >= MEMORY_WARM_UP_S)?;
                let end = mine.next_back()?;
                Some((name.to_string(), warm.resident, end.resident))
            })
            .collect()
    }
}

/// Section 4.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlipBench {
    /// Slip threshold on `WorldTruth.slip_speed_mm_s`.
    pub threshold_mm_s: f64,
    /// Quiet time that separates two slips, milliseconds.
    pub quiet_ms: f64,
    /// The runs.
    pub runs: Vec<SlipRun>,
    /// Wall time of the whole section (both runs, with start-up and shut-down), seconds.
    #[serde(default)]
    pub wall_s: f64,
    /// Runs that failed, with the reason.
    pub errors: Vec<String>,
}

/// A slip counts when the object moves faster than this against the pads, mm/s.
pub const SLIP_THRESHOLD_MM_S: f32 = 2.0;
/// Below the threshold this long ends a slip, nanoseconds.
pub const QUIET_NS: u64 = 50_000_000;
/// A correction must be applied within this time of the onset, nanoseconds.
pub const SLIP_WINDOW_NS: u64 = 500_000_000;
/// The slip-response budget of the graph, nanoseconds.
pub const BUDGET_NS: u64 = 80_000_000;
/// How long the regulator cannot detect after it raised F_G: its blanking after an increase
/// (`blank_after_increase_ms`, 50 ms) plus the m = 5 samples at 100 Hz that refill its buffers
/// (the defaults the graphs use), nanoseconds.
pub const DETECTOR_BLIND_NS: u64 = 100_000_000;

#[derive(Debug, Clone, Copy)]
pub(super) struct TruthPoint {
    t_ns: u64,
    slip_mm_s: f32,
    held: bool,
    object_id: u32,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct CommandPoint {
    seq: u64,
    origin_ns: u64,
    publish_ns: u64,
    force_n: f32,
    cause: u32,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct AppliedPoint {
    command_seq: u64,
    applied_ns: u64,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct PhasePoint {
    publish_ns: u64,
    to: u32,
}

/// What the observer recorded.
#[derive(Debug, Default)]
pub(super) struct Recording {
    truth: Vec<TruthPoint>,
    commands: Vec<CommandPoint>,
    applied: Vec<AppliedPoint>,
    phases: Vec<PhasePoint>,
    /// Capture stamps of `tactile/sample`.
    tactile: Vec<u64>,
    /// Capture stamps of the `slip/state`s with β > 0 (the regulator read slip and raised F_G).
    detections: Vec<u64>,
}

impl Recording {
    /// Whether the grasp machine was in Transport at `t_ns` (the last phase event published
    /// before it entered Transport). A recording without phase events counts as Transport
    /// throughout.
    fn in_transport(&self, t_ns: u64) -> bool {
        if self.phases.is_empty() {
            return true;
        }
        self.phases
            .iter()
            .rev()
            .find(|p| p.publish_ns <= t_ns)
            .is_some_and(|p| p.to == Phase::Transport.code())
    }
}

/// Slip onsets in `truth`: held, speed crossing the threshold after [`QUIET_NS`] below it.
/// Returns (onset time, whether the truth stream had no gap > 5 ms just before it).
pub(super) fn onsets(truth: &[TruthPoint]) -> Vec<(u64, bool)> {
    let mut out = Vec::new();
    let mut last_fast: Option<u64> = None;
    let mut prev_t: Option<u64> = None;
    for p in truth {
        let fast = p.held && p.slip_mm_s >= SLIP_THRESHOLD_MM_S;
        if fast {
            let quiet = last_fast.is_none_or(|t| p.t_ns.saturating_sub(t) >= QUIET_NS);
            if quiet {
                let resolved = prev_t.is_some_and(|t| p.t_ns.saturating_sub(t) <= 5_000_000);
                out.push((p.t_ns, resolved));
            }
            last_fast = Some(p.t_ns);
        }
        prev_t = Some(p.t_ns);
    }
    out
}

/// Analyses one recording. A judged slip is **corrected** by the first `grasp/grip_command`
/// with cause TactileSlip that originates at or after its onset, raises the grip above the
/// command in force at the onset, and is applied (the first `actuator/state` reporting it)
/// within [`SLIP_WINDOW_NS`] of the onset and before the next onset; otherwise it is
/// **uncorrected** (a budget miss, never dropped).
pub(super) fn analyse(rec: &Recording, label: &str, graph: &Path, seconds: f64) -> SlipRun {
    let mut onset_lat = Latency::new();
    let mut ready_lat = Latency::new();
    let mut after_raise_lat = Latency::new();
    let mut after_raise = 0u64;
    let mut detect_lat = Latency::new();
    let mut first_beta_lat = Latency::new();
    let mut capture_lat = Latency::new();
    let (mut corrected, mut uncorrected, mut unresolved, mut misses) = (0u64, 0u64, 0u64, 0u64);
    let found = onsets(&rec.truth);
    let last_truth = rec.truth.last().map_or(0, |p| p.t_ns);
    let mut slips = 0u64;
    let mut at_guard = 0u64;
    let mut outside_transport = 0u64;
    let guard = rec
        .commands
        .iter()
        .map(|c| c.force_n)
        .fold(0.0f32, f32::max);
    for (k, &(t0, resolved)) in found.iter().enumerate() {
        if t0 + SLIP_WINDOW_NS > last_truth {
            continue; // too close to the end of the run to judge
        }
        if !rec.in_transport(t0) {
            outside_transport += 1;
            continue;
        }
        slips += 1;
        if !resolved {
            unresolved += 1;
            continue;
        }
        let raised_before = rec
            .detections
            .iter()
            .any(|&d| d < t0 && d + DETECTOR_BLIND_NS >= t0);
        if raised_before {
            after_raise += 1;
        }
        let until = found.get(k + 1).map_or(t0 + SLIP_WINDOW_NS, |&(next, _)| {
            next.min(t0 + SLIP_WINDOW_NS)
        });
        // The grip in force at the onset: the last command published before it.
        let before = rec
            .commands
            .iter()
            .rev()
            .find(|c| c.publish_ns < t0)
            .map_or(0.0, |c| c.force_n);
        let corrective = rec.commands.iter().find(|c| {
            c.origin_ns >= t0
                && c.cause == CommandCause::TactileSlip.code()
                && c.force_n > before
                && c.publish_ns <= until
        });
        let applied = corrective.and_then(|c| {
            rec.applied
                .iter()
                .find(|a| a.command_seq >= c.seq && a.applied_ns >= c.publish_ns)
                .map(|a| (c, a))
        });
        match applied {
            Some((c, a)) if a.applied_ns <= until => {
                corrected += 1;
                let lat = a.applied_ns.saturating_sub(t0);
                onset_lat.record(lat);
                if raised_before {
                    after_raise_lat.record(lat);
                } else {
                    ready_lat.record(lat);
                }
                detect_lat.record(c.origin_ns.saturating_sub(t0));
                if let Some(&d) = rec.detections.iter().find(|&&d| d >= t0) {
                    first_beta_lat.record(d - t0);
                }
                capture_lat.record(a.applied_ns.saturating_sub(c.origin_ns));
                if lat > BUDGET_NS {
                    misses += 1;
                }
            }
            _ => {
                uncorrected += 1;
                misses += 1;
                if guard > 0.0 && before >= guard - 1e-3 {
                    at_guard += 1;
                }
            }
        }
    }
    // Raises that answer no slip: TactileSlip commands above the command before them, with no
    // onset in the window before their origin.
    let mut raises_without_slip = 0u64;
    let mut previous_force = 0.0f32;
    for c in &rec.commands {
        if c.cause == CommandCause::TactileSlip.code()
            && c.force_n > previous_force
            && !found
                .iter()
                .any(|&(t0, _)| t0 <= c.origin_ns && c.origin_ns <= t0 + SLIP_WINDOW_NS)
        {
            raises_without_slip += 1;
        }
        previous_force = c.force_n;
    }
    let mut spacing = Latency::new();
    let mut off_period = 0u64;
    for w in rec.tactile.windows(2) {
        let d = w[1].saturating_sub(w[0]);
        spacing.record(d);
        if d.abs_diff(10_000_000) > 2_000_000 {
            off_period += 1;
        }
    }
    let mut objects: Vec<u32> = Vec::new();
    let mut last_obj = None;
    let mut holds = 0u32;
    let mut was_held = false;
    for p in &rec.truth {
        if last_obj != Some(p.object_id) {
            objects.push(p.object_id);
            last_obj = Some(p.object_id);
        }
        if p.held && !was_held {
            holds += 1;
        }
        was_held = p.held;
    }
    SlipRun {
        label: label.into(),
        graph: display(graph),
        seconds,
        onsets: found.len() as u64,
        outside_transport,
        slips,
        corrected,
        uncorrected,
        unresolved,
        at_guard,
        onset_to_applied: onset_lat.percentiles(),
        onset_to_capture: detect_lat.percentiles(),
        capture_to_applied: capture_lat.percentiles(),
        after_raise,
        onset_to_applied_after_raise: after_raise_lat.percentiles(),
        onset_to_applied_ready: ready_lat.percentiles(),
        onset_to_detection: first_beta_lat.percentiles(),
        raises_without_slip,
        tactile_spacing: spacing.percentiles(),
        tactile_off_period: off_period,
        budget_misses: misses,
        holds,
        transports: rec
            .phases
            .iter()
            .filter(|p| p.to == Phase::Transport.code())
            .count() as u32,
        objects: objects.len() as u32,
        vision_fps: 0.0,
        observer_gaps: [0; 3],
        observer: String::new(),
        load: [String::new(), String::new()],
        protocol: String::new(),
        memory: Vec::new(),
        shared: Vec::new(),
        frame_px: [0, 0],
        arm_resends: 0,
        warnings: Vec::new(),
        warning_count: 0,
    }
}

/// The world's `pull_pulses` (see `world::config::PullPulses`), as far as the report needs it.
#[derive(Debug, Deserialize)]
pub(super) struct PullParams {
    overload: f64,
    on_ms: f64,
    period_ms: f64,
    #[serde(default)]
    delay_ms: f64,
    #[serde(default)]
    max_grip_n: Option<f64>,
}

#[derive(Debug, Deserialize)]
pub(super) struct WorldBenchParams {
    #[serde(default)]
    pull_pulses: Option<PullParams>,
}

#[derive(Debug, Deserialize)]
pub(super) struct GraspBenchParams {
    #[serde(default)]
    initial_force_n: Option<f32>,
    #[serde(default)]
    crush_guard_n: Option<f32>,
    #[serde(default)]
    probe_ms: Option<u64>,
}

/// The disturbance and the grasp of `graph`, in words, from its world and grasp params.
pub(super) fn protocol(graph: &Graph) -> String {
    let find = |kind: &str| graph.processes.iter().find(|p| p.kind == kind);
    let pulls = find("world")
        .and_then(|p| graph.params::<WorldBenchParams>(p).ok())
        .and_then(|w| w.pull_pulses);
    let grasp = find("grasp").and_then(|p| graph.params::<GraspBenchParams>(p).ok());
    let mut out = match pulls {
        Some(p) => format!(
            "pull pulses of {:.0} ms every {:.0} ms from {:.0} ms after each lift-off, each {:.2}× the static \
             friction capacity of the grip at its start{}",
            p.on_ms,
            p.period_ms,
            p.delay_ms,
            p.overload,
            p.max_grip_n.map_or(String::new(), |g| format!(
                ", none begun while the grip is above {g} N per finger"
            ))
        ),
        None => "no pull pulses".into(),
    };
    if let Some(g) = grasp {
        let or_default = |v: Option<String>| v.unwrap_or_else(|| "the default".into());
        out += &format!(
            "; F_des {} N, crush guard {} N, probing {} ms",
            or_default(g.initial_force_n.map(|v| v.to_string())),
            or_default(g.crush_guard_n.map(|v| v.to_string())),
            or_default(g.probe_ms.map(|v| v.to_string()))
        );
    }
    out
}

/// What the observer thread brings back.
#[derive(Debug, Default)]
pub(super) struct Observed {
    rec: Recording,
    logged: Logged,
    memory: Vec<GraphResident>,
    shared: Vec<ServiceShm>,
    vision_count: u64,
    gaps: [u64; 3],
    seconds: f64,
    grant: String,
}

/// The observer's scheduling: pinned to `cpu` at SCHED_FIFO `priority` when granted (below the
/// slip path's priorities), so that the graph's realtime processes do not starve it.
pub(super) const OBSERVER: RtRequest = RtRequest {
    cpu: Some(1),
    priority: Some(70),
    lock_memory: false,
};

pub(super) fn observe(
    prefix: &str,
    with_vision: bool,
    seconds: Duration,
    started: &mut Started,
) -> Result<Observed> {
    fn err(e: impl std::fmt::Display) -> anyhow::Error {
        anyhow!("{e}")
    }
    let grant = rt::apply(OBSERVER, false).map_or_else(|e| e.to_string(), |g| g.to_string());
    let node = Node::open(prefix, "deftgrip-bench-observer", 900).map_err(err)?;
    let truth: Input<WorldTruth> = Input::new(&node, service::WORLD_TRUTH, None).map_err(err)?;
    let commands: Input<GripCommand> =
        Input::new(&node, service::GRIP_COMMAND, None).map_err(err)?;
    let states: Input<ActuatorState> =
        Input::new(&node, service::ACTUATOR_STATE, None).map_err(err)?;
    let phases: Input<PhaseEvent> = Input::new(&node, service::PHASE, None).map_err(err)?;
    let tactile: Input<TactileSample> =
        Input::new(&node, service::TACTILE_SAMPLE, None).map_err(err)?;
    let slip_states: Input<SlipState> =
        Input::new(&node, service::SLIP_STATE, None).map_err(err)?;
    let indexes: Option<Input<VisionIndexes>> = if with_vision {
        Some(Input::new(&node, service::VISION_INDEXES, None).map_err(err)?)
    } else {
        None
    };
    let mut out = Observed {
        grant,
        ..Observed::default()
    };
    let rec = &mut out.rec;
    let begin = Instant::now();
    let mut last_state_seq = 0u64;
    let mut next_memory = Duration::ZERO;
    while begin.elapsed() < seconds {
        take_warnings(started, &mut out.logged);
        if begin.elapsed() >= next_memory {
            next_memory += MEMORY_EVERY;
            sample_memory(started, begin.elapsed().as_secs_f64(), &mut out.memory);
        }
        let now = monotonic_ns();
        while let Some(t) = truth.receive(now).map_err(err)? {
            rec.truth.push(TruthPoint {
                t_ns: t.stamp.origin_ns,
                slip_mm_s: t.slip_speed_mm_s,
                held: t.flags & WorldTruth::HELD != 0,
                object_id: t.object_id,
            });
        }
        while let Some(c) = commands.receive(now).map_err(err)? {
            rec.commands.push(CommandPoint {
                seq: c.stamp.seq,
                origin_ns: c.stamp.origin_ns,
                publish_ns: c.stamp.publish_ns,
                force_n: c.force_n,
                cause: c.cause,
            });
        }
        while let Some(s) = states.receive(now).map_err(err)? {
            // Only the first state that reports a new command matters.
            if s.command_seq != last_state_seq {
                last_state_seq = s.command_seq;
                rec.applied.push(AppliedPoint {
                    command_seq: s.command_seq,
                    applied_ns: s.applied_ns,
                });
            }
        }
        while let Some(st) = slip_states.receive(now).map_err(err)? {
            if st.beta > 0.0 {
                rec.detections.push(st.stamp.origin_ns);
            }
        }
        while let Some(t) = tactile.receive(now).map_err(err)? {
            rec.tactile.push(t.stamp.origin_ns);
        }
        while let Some(p) = phases.receive(now).map_err(err)? {
            rec.phases.push(PhasePoint {
                publish_ns: p.stamp.publish_ns,
                to: p.to,
            });
        }
        if let Some(i) = &indexes {
            while i.receive(now).map_err(err)?.is_some() {
                out.vision_count += 1;
            }
        }
        started.check_running()?;
        std::thread::sleep(Duration::from_millis(1));
    }
    out.seconds = begin.elapsed().as_secs_f64();
    sample_memory(started, out.seconds, &mut out.memory);
    out.shared = shared_memory(&node, service::ALL);
    take_warnings(started, &mut out.logged);
    out.gaps = [
        truth.counts().gaps,
        commands.counts().gaps,
        states.counts().gaps,
    ];
    Ok(out)
}

/// Reads the resident memory of every process of the graph at `at_s`.
pub(super) fn sample_memory(started: &Started, at_s: f64, memory: &mut Vec<GraphResident>) {
    for (process, pid) in started.children.pids() {
        if let Some(resident) = Resident::of(pid) {
            memory.push(GraphResident {
                process,
                at_s,
                resident,
            });
        }
    }
}

/// What the graph's processes logged that the report shows.
#[derive(Debug, Default)]
pub(super) struct Logged {
    arm_resends: u64,
    warnings: Vec<String>,
    warning_count: u64,
}

/// Drains the lines the graph printed, keeping its warnings and errors and counting the arm
/// commands the grasp machine had to send again.
pub(super) fn take_warnings(started: &Started, out: &mut Logged) {
    for line in started.children.lines() {
        if !(line.text.contains(" WARN ") || line.text.contains(" ERROR ")) {
            continue;
        }
        if line.text.contains("motion command sent again") {
            out.arm_resends += 1;
        }
        out.warning_count += 1;
        if out.warnings.len() < MAX_WARNINGS {
            out.warnings
                .push(format!("[{}] {}", line.process, line.text));
        }
    }
}

/// One slip-response run of the graph at `path` for `seconds`.
pub fn slip_run(path: &Path, label: &str, seconds: Duration) -> Result<SlipRun> {
    let load_before = crate::machine::load_average();
    let mut started = Started::start(path)?;
    let described = protocol(&started.graph);
    let with_vision = started.graph.processes.iter().any(|p| p.kind == "vision");
    let frame_px = started
        .graph
        .processes
        .iter()
        .find(|p| p.kind == "camera")
        .and_then(|p| started.graph.params::<Dims>(p).ok())
        .map_or([0, 0], |d| [d.width_px, d.height_px]);
    let prefix = started.graph.prefix.clone();
    let observed = std::thread::scope(|scope| {
        scope
            .spawn(|| observe(&prefix, with_vision, seconds, &mut started))
            .join()
            .map_err(|_| anyhow!("the observer thread panicked"))?
    });
    let stopped = started.stop().context("stopping the slip graph");
    let o = observed?;
    stopped?;
    if let Some(dir) = std::env::var_os("DEFTGRIP_BENCH_DUMP") {
        dump(Path::new(&dir), label, &o.rec);
    }
    let mut run = analyse(&o.rec, label, path, o.seconds);
    run.vision_fps = o.vision_count as f64 / o.seconds.max(1e-9);
    run.observer_gaps = o.gaps.map(|g| g.min(u64::from(u32::MAX)) as u32);
    run.observer = o.grant;
    run.load = [load_before, crate::machine::load_average()];
    run.protocol = described;
    run.memory = o.memory;
    run.arm_resends = o.logged.arm_resends;
    run.warnings = o.logged.warnings;
    run.warning_count = o.logged.warning_count;
    run.shared = o.shared;
    run.frame_px = frame_px;
    Ok(run)
}

/// Writes the recording as CSV files into `dir` (for looking at a run by hand).
pub(super) fn dump(dir: &Path, label: &str, rec: &Recording) {
    let _ = std::fs::create_dir_all(dir);
    let tag: String = label
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    let mut t = String::from("t_ns,slip_mm_s,held,object_id\n");
    for p in &rec.truth {
        t += &format!(
            "{},{},{},{}\n",
            p.t_ns,
            p.slip_mm_s,
            u8::from(p.held),
            p.object_id
        );
    }
    let mut c = String::from("seq,origin_ns,publish_ns,force_n,cause\n");
    for p in &rec.commands {
        c += &format!(
            "{},{},{},{},{}\n",
            p.seq, p.origin_ns, p.publish_ns, p.force_n, p.cause
        );
    }
    let mut a = String::from("command_seq,applied_ns\n");
    for p in &rec.applied {
        a += &format!("{},{}\n", p.command_seq, p.applied_ns);
    }
    let _ = std::fs::write(dir.join(format!("{tag}-truth.csv")), t);
    let _ = std::fs::write(dir.join(format!("{tag}-commands.csv")), c);
    let _ = std::fs::write(dir.join(format!("{tag}-applied.csv")), a);
    let mut ph = String::from("publish_ns,to\n");
    for p in &rec.phases {
        ph += &format!("{},{}\n", p.publish_ns, p.to);
    }
    let _ = std::fs::write(dir.join(format!("{tag}-phases.csv")), ph);
    let mut d = String::from("capture_ns\n");
    for t in &rec.detections {
        d += &format!("{t}\n");
    }
    let _ = std::fs::write(dir.join(format!("{tag}-detections.csv")), d);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tp(t_ms: u64, slip: f32) -> TruthPoint {
        TruthPoint {
            t_ns: t_ms * 1_000_000,
            slip_mm_s: slip,
            held: true,
            object_id: 1,
        }
    }

    #[test]
    fn memory_growth_runs_from_the_first_sample_after_warm_up_to_the_last() {
        let rec = Recording::default();
        let mut run = analyse(&rec, "x", Path::new("g.toml"), 0.0);
        let at = |process: &str, at_s: f64, rss_kib: u64| GraphResident {
            process: process.into(),
            at_s,
            resident: Resident {
                rss_kib,
                ..Resident::default()
            },
        };
        run.memory = vec![
            at("slip", 0.0, 100),
            at("world", 0.0, 500),
            at("slip", 50.0, 200),
            at("world", 50.0, 600),
            at("slip", 70.0, 300),
            at("world", 70.0, 700),
            at("slip", 600.0, 320),
            at("world", 600.0, 700),
            at("camera", 10.0, 9),
        ];
        let g = run.memory_growth();
        let rows: Vec<(&str, u64, u64)> = g
            .iter()
            .map(|(n, w, e)| (n.as_str(), w.rss_kib, e.rss_kib))
            .collect();
        // camera has no sample after the warm-up: no row rather than a made-up one.
        assert_eq!(rows, [("slip", 300, 320), ("world", 700, 700)]);
    }

    #[test]
    fn onsets_need_a_quiet_spell_and_a_held_object() {
        // Fast at 10–12 ms (one slip), quiet until 40 ms (< 50 ms: same slip), fast again at
        // 100 ms after 60 ms quiet (a second slip); an unheld fast sample is not a slip.
        let mut truth: Vec<TruthPoint> = (0..120).map(|t| tp(t, 0.0)).collect();
        for t in [10, 11, 12, 40, 100] {
            truth[t].slip_mm_s = 10.0;
        }
        truth[70].slip_mm_s = 50.0;
        truth[70].held = false;
        let o = onsets(&truth);
        assert_eq!(o, vec![(10_000_000, true), (100_000_000, true)]);
    }

    #[test]
    fn the_first_raising_tactile_command_and_its_application_give_the_latencies() {
        // Onset at 100 ms. Commands: 2 N before; a phase command at 105 ms (not corrective);
        // tactile at origin 110 ms with 2.3 N, published 111 ms, applied 113 ms (seq 3).
        // Onset → applied = 13 ms; capture → applied = 3 ms.
        let mut truth: Vec<TruthPoint> = (0..700).map(|t| tp(t, 0.0)).collect();
        truth[100].slip_mm_s = 20.0;
        let ms = 1_000_000;
        let c = |seq, origin, publish, force_n, cause: CommandCause| CommandPoint {
            seq,
            origin_ns: origin * ms,
            publish_ns: publish * ms,
            force_n,
            cause: cause.code(),
        };
        let rec = Recording {
            truth,
            phases: Vec::new(),
            tactile: Vec::new(),
            detections: Vec::new(),
            commands: vec![
                c(1, 50, 50, 2.0, CommandCause::Phase),
                c(2, 105, 105, 2.0, CommandCause::Phase),
                c(3, 110, 111, 2.3, CommandCause::TactileSlip),
            ],
            applied: vec![
                AppliedPoint {
                    command_seq: 1,
                    applied_ns: 51 * ms,
                },
                AppliedPoint {
                    command_seq: 3,
                    applied_ns: 113 * ms,
                },
            ],
        };
        let run = analyse(&rec, "t", Path::new("g"), 1.0);
        assert_eq!((run.slips, run.corrected, run.budget_misses), (1, 1, 0));
        assert!((run.onset_to_applied.p50_ns as i64 - 13 * ms as i64).abs() < 20_000);
        assert!((run.capture_to_applied.p50_ns as i64 - 3 * ms as i64).abs() < 5_000);
    }

    #[test]
    fn a_correction_after_the_next_onset_answers_that_one_and_a_slip_at_the_guard_is_uncorrected() {
        // Onsets at 100 ms and 300 ms. The grip is 12 N (the largest commanded) until a Phase
        // command at 250 ms sets 2 N (a new hold); a TactileSlip command at origin 320 ms
        // raises it to 3 N, applied at 335 ms. The first slip, at the guard, has no correction
        // before the second onset: uncorrected, at guard. The second: 35 ms, detection 20 ms.
        let ms = 1_000_000;
        let mut truth: Vec<TruthPoint> = (0..900).map(|t| tp(t, 0.0)).collect();
        truth[100].slip_mm_s = 20.0;
        truth[300].slip_mm_s = 20.0;
        let c = |seq, origin, force_n, cause: CommandCause| CommandPoint {
            seq,
            origin_ns: origin * ms,
            publish_ns: origin * ms,
            force_n,
            cause: cause.code(),
        };
        let rec = Recording {
            truth,
            phases: Vec::new(),
            tactile: Vec::new(),
            detections: Vec::new(),
            commands: vec![
                c(1, 50, 12.0, CommandCause::TactileSlip),
                c(2, 250, 2.0, CommandCause::Phase),
                c(3, 320, 3.0, CommandCause::TactileSlip),
            ],
            applied: vec![AppliedPoint {
                command_seq: 3,
                applied_ns: 335 * ms,
            }],
        };
        let run = analyse(&rec, "t", Path::new("g"), 1.0);
        assert_eq!((run.onsets, run.slips), (2, 2));
        assert_eq!((run.corrected, run.uncorrected, run.at_guard), (1, 1, 1));
        assert_eq!(run.budget_misses, 1);
        assert!((run.onset_to_applied.p50_ns as i64 - 35 * ms as i64).abs() < 50_000);
        assert!((run.onset_to_capture.p50_ns as i64 - 20 * ms as i64).abs() < 50_000);
        assert_eq!(run.holds, 1);
    }

    #[test]
    fn a_slip_without_correction_is_a_miss() {
        let mut truth: Vec<TruthPoint> = (0..700).map(|t| tp(t, 0.0)).collect();
        truth[100].slip_mm_s = 20.0;
        let rec = Recording {
            truth,
            ..Recording::default()
        };
        let run = analyse(&rec, "t", Path::new("g"), 1.0);
        assert_eq!((run.slips, run.uncorrected, run.budget_misses), (1, 1, 1));
    }
}
