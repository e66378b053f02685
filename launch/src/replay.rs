//! `deftgrip replay FILE…`: re-runs the slip regulator (paper 001) and vision's indexes
//! (paper 000) over a recorded session and compares the new outputs with the recorded ones.
//!
//! The regulator's inputs are fully in a recording: every `tactile/sample` and `grasp/phase`
//! bit for bit (the `raw` field), with the origin stamps the slip process used as `now_ns`.
//! What a recording cannot hold directly is *when* the slip process read each phase event
//! relative to the samples; it reads phase events first at every wake-up and publishes one
//! `slip/state` per sample it accepted. So the replay applies a phase event before the sample
//! whose recorded `slip/state` was published after the phase event was, and steps exactly the
//! samples that have a recorded `slip/state` (the others were refused by its input checks, or
//! published before the slip process started). The values, f_inf, β, Σβ, F_des and F_G, are
//! recomputed, and must come out bit for bit. Vision is replayed the same way: the recorded
//! frames that have recorded indexes, with the phase events and grip commands that vision had
//! read by then.
//!
//! The parameters are the recorded graph's (the file's `graph.toml` attachment), or those of
//! `--graph FILE`, to see what other thresholds would have done with the same session.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use recording::read::{self, FileInfo, RecordedMessage};
use runtime::graph::Graph;
use serde::Serialize;
use shm_types::{
    CommandCause, FrameHeader, GripCommand, GripMode, Phase, PhaseEvent, SlipState, TactileSample,
    VisionIndexes, service,
};

/// Arguments of `deftgrip replay`.
#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// Recordings: MCAP files of one session, or a run folder (every *.mcap in it, by name).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Take the slip and vision parameters from this graph file instead of the recording's.
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// Also write the comparison as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Skip vision (it needs the recorded frames and takes the longest).
    #[arg(long)]
    pub no_vision: bool,
}

/// The comparison of one field over every compared message.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FieldDiff {
    /// Field name.
    pub field: String,
    /// Largest absolute difference.
    pub max_abs_diff: f64,
    /// Messages where the field is not bit for bit the recorded one.
    pub differing: u64,
}

/// The comparison of one output topic.
#[derive(Debug, Clone, Default, Serialize)]
pub struct OutputDiff {
    /// Topic compared.
    pub topic: String,
    /// Messages of that topic in the recording.
    pub recorded: u64,
    /// Messages recomputed and compared.
    pub compared: u64,
    /// Compared messages equal bit for bit in every field.
    pub exact: u64,
    /// Recorded messages whose input is not in the recording.
    pub missing_input: u64,
    /// Compared before the first phase event that resets the process (its state before that
    /// depends on inputs from before the recording started).
    pub before_reset: u64,
    /// Of those, equal bit for bit.
    pub before_reset_exact: u64,
    /// Index (among the compared) of the first message that differs.
    pub first_difference: Option<u64>,
    /// Per field.
    pub fields: Vec<FieldDiff>,
}

impl OutputDiff {
    fn new(topic: &str, fields: &[&str]) -> Self {
        OutputDiff {
            topic: topic.to_string(),
            fields: fields
                .iter()
                .map(|f| FieldDiff {
                    field: (*f).to_string(),
                    ..FieldDiff::default()
                })
                .collect(),
            ..OutputDiff::default()
        }
    }

    /// Compares one message: `pairs` are (new, recorded) per field, in `fields` order.
    fn compare(&mut self, pairs: &[(f64, f64, bool)], synced: bool) {
        let mut all = true;
        for (f, (new, old, same_bits)) in self.fields.iter_mut().zip(pairs) {
            if !same_bits {
                all = false;
                f.differing += 1;
                let d = (new - old).abs();
                f.max_abs_diff = f
                    .max_abs_diff
                    .max(if d.is_nan() { f64::INFINITY } else { d });
            }
        }
        if synced {
            if all {
                self.exact += 1;
            } else if self.first_difference.is_none() {
                self.first_difference = Some(self.compared);
            }
            self.compared += 1;
        } else {
            self.before_reset += 1;
            if all {
                self.before_reset_exact += 1;
            }
        }
    }
}

/// What `deftgrip replay` found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    /// The files read.
    pub files: Vec<String>,
    /// Files that were cut off (no summary), with where reading stopped.
    pub cut_off: Vec<String>,
    /// Messages read per topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages the recorder lost per topic (its `recorder/stats`).
    pub recorder_gaps: BTreeMap<String, u64>,
    /// Where the parameters came from.
    pub params_from: String,
    /// The outputs compared.
    pub outputs: Vec<OutputDiff>,
}

fn f32_pair(new: f32, old: f32) -> (f64, f64, bool) {
    (
        f64::from(new),
        f64::from(old),
        new.to_bits() == old.to_bits(),
    )
}

fn int_pair(new: u64, old: u64) -> (f64, f64, bool) {
    (new as f64, old as f64, new == old)
}

/// Everything but the frames, in file order.
#[derive(Default)]
struct Session {
    samples: Vec<TactileSample>,
    phases: Vec<PhaseEvent>,
    states: Vec<SlipState>,
    indexes: Vec<VisionIndexes>,
    grips: Vec<GripCommand>,
    graph_text: Option<String>,
    infos: Vec<FileInfo>,
}

fn is_reset(event: &PhaseEvent) -> bool {
    matches!(
        Phase::try_from(event.to),
        Ok(Phase::Idle | Phase::Approach | Phase::Release | Phase::Failed)
    )
}

fn load(files: &[PathBuf]) -> Result<Session> {
    let mut s = Session::default();
    for path in files {
        let info = read::read_file(path, |m: &RecordedMessage<'_>| -> Result<()> {
            let t = m.topic;
            if t == service::TACTILE_SAMPLE.name {
                s.samples.push(read::decode(m)?);
            } else if t == service::PHASE.name {
                s.phases.push(read::decode(m)?);
            } else if t == service::SLIP_STATE.name {
                s.states.push(read::decode(m)?);
            } else if t == service::VISION_INDEXES.name {
                s.indexes.push(read::decode(m)?);
            } else if t == service::GRIP_COMMAND.name {
                s.grips.push(read::decode(m)?);
            }
            Ok(())
        })
        .with_context(|| format!("reading {}", path.display()))??;
        if s.graph_text.is_none()
            && let Some(text) = info.attachments.get("graph.toml")
        {
            s.graph_text = Some(String::from_utf8_lossy(text).into_owned());
        }
        s.infos.push(info);
    }
    Ok(s)
}

fn graph_of(args: &ReplayArgs, session: &Session, first: &Path) -> Result<(Graph, String)> {
    if let Some(path) = &args.graph {
        let g = Graph::load(path)?;
        return Ok((g, path.display().to_string()));
    }
    let Some(text) = &session.graph_text else {
        bail!(
            "{}: the recording has no graph.toml attachment; give the graph with --graph FILE",
            first.display()
        );
    };
    let name = format!("{} (attachment graph.toml)", first.display());
    // The recording may come from a machine with more CPUs: pinning is not checked here.
    let g = Graph::parse(Path::new(&name), text, None, 1024)?;
    Ok((g, name))
}

/// Phase events applied before a message published at `publish_ns`: those published earlier.
fn apply_until<T>(
    events: &[T],
    next: &mut usize,
    publish_ns: u64,
    stamp: impl Fn(&T) -> u64,
    mut apply: impl FnMut(&T),
) {
    while *next < events.len() && stamp(&events[*next]) < publish_ns {
        apply(&events[*next]);
        *next += 1;
    }
}

fn replay_slip(graph: &Graph, s: &Session) -> Result<OutputDiff> {
    let spec = graph
        .processes
        .iter()
        .find(|p| p.kind == "slip")
        .context("the graph has no slip process")?;
    let params: slip::SlipParams = graph.params(spec)?;
    let mut regulator = slip::Regulator::new(&params)
        .map_err(|e| anyhow::anyhow!("slip params of \"{}\": {e}", spec.name))?;
    let mut out = OutputDiff::new(
        service::SLIP_STATE.name,
        &[
            "f_inf",
            "beta",
            "beta_sum",
            "desired_n",
            "setpoint_n",
            "flags",
            "sample_seq",
            "origin_ns",
        ],
    );
    out.recorded = s.states.len() as u64;
    let samples: HashMap<(u64, u64), &TactileSample> = s
        .samples
        .iter()
        .map(|x| ((x.stamp.seq, x.stamp.origin_ns), x))
        .collect();
    let mut phases: Vec<PhaseEvent> = s.phases.clone();
    phases.sort_by_key(|p| p.stamp.publish_ns);
    let mut states: Vec<SlipState> = s.states.clone();
    states.sort_by_key(|x| x.stamp.publish_ns);
    // The grip commands the slip process read (its blanking follows them), when it reads them.
    let mut grips: Vec<GripCommand> =
        if spec.inputs.iter().any(|i| i.topic == service::GRIP_COMMAND) {
            s.grips.clone()
        } else {
            Vec::new()
        };
    grips.sort_by_key(|g| g.stamp.publish_ns);
    let mut next_phase = 0;
    let mut next_grip = 0;
    let mut synced = false;
    let mut epoch = states.first().map(|x| x.stamp.epoch);
    for state in &states {
        if Some(state.stamp.epoch) != epoch {
            // The slip process restarted: it starts again from a fresh regulator.
            epoch = Some(state.stamp.epoch);
            regulator = slip::Regulator::new(&params)
                .map_err(|e| anyhow::anyhow!("slip params of \"{}\": {e}", spec.name))?;
            synced = false;
        }
        // Phase events and grip commands published before this state, in publish order.
        loop {
            let phase_ns = phases.get(next_phase).map(|p| p.stamp.publish_ns);
            let grip_ns = grips.get(next_grip).map(|g| g.stamp.publish_ns);
            let due = |t: Option<u64>| t.filter(|&t| t < state.stamp.publish_ns);
            match (due(phase_ns), due(grip_ns)) {
                (Some(p), g) if g.is_none_or(|g| p <= g) => {
                    let e = &phases[next_phase];
                    regulator.on_phase(e, e.stamp.origin_ns);
                    synced |= is_reset(e);
                    next_phase += 1;
                }
                (_, Some(_)) => {
                    let g = &grips[next_grip];
                    if g.mode == GripMode::Force.code() {
                        regulator.on_grip_command(g.force_n, g.stamp.origin_ns);
                    }
                    next_grip += 1;
                }
                _ => break,
            }
        }
        let Some(sample) = samples.get(&(state.sample_seq, state.stamp.origin_ns)) else {
            out.missing_input += 1;
            continue;
        };
        let new = regulator.step(sample, sample.stamp.origin_ns);
        out.compare(
            &[
                f32_pair(new.f_inf, state.f_inf),
                f32_pair(new.beta, state.beta),
                f32_pair(new.beta_sum, state.beta_sum),
                f32_pair(new.desired_n, state.desired_n),
                f32_pair(new.setpoint_n, state.setpoint_n),
                int_pair(u64::from(new.flags), u64::from(state.flags)),
                int_pair(new.sample_seq, state.sample_seq),
                int_pair(new.stamp.origin_ns, state.stamp.origin_ns),
            ],
            synced,
        );
    }
    Ok(out)
}

fn replay_vision(graph: &Graph, s: &Session, files: &[PathBuf]) -> Result<OutputDiff> {
    let spec = graph
        .processes
        .iter()
        .find(|p| p.kind == "vision")
        .context("the graph has no vision process")?;
    let params: vision::VisionParams = graph.params(spec)?;
    let mut vision = vision::Vision::new(&params)
        .map_err(|e| anyhow::anyhow!("vision params of \"{}\": {e}", spec.name))?;
    let mut out = OutputDiff::new(
        service::VISION_INDEXES.name,
        &[
            "ifg1",
            "ifg2",
            "ifg3",
            "ifg4",
            "l_diff_px",
            "h_diff_px",
            "overlap_px",
            "hand_area_px",
            "object_area_px",
            "flags",
            "tracked_points",
        ],
    );
    out.recorded = s.indexes.len() as u64;
    // The recorded indexes by the frame they come from.
    let wanted: HashMap<(u64, u64), &VisionIndexes> = s
        .indexes
        .iter()
        .map(|x| ((x.frame_seq, x.stamp.origin_ns), x))
        .collect();
    let mut phases: Vec<PhaseEvent> = s.phases.clone();
    phases.sort_by_key(|p| p.stamp.publish_ns);
    let mut grips: Vec<GripCommand> = s.grips.clone();
    grips.sort_by_key(|g| g.stamp.publish_ns);
    let (mut next_phase, mut next_grip) = (0, 0);
    let mut phase = Phase::Idle;
    let mut synced = false;
    let mut found = 0u64;
    let mut packed = Vec::new();
    for path in files {
        read::read_file(path, |m: &RecordedMessage<'_>| -> Result<()> {
            if m.topic != service::CAMERA_FRAME.name {
                return Ok(());
            }
            let (header, pixels): (FrameHeader, Vec<u8>) = read::decode_frame(m)?;
            let Some(recorded) = wanted.get(&(header.stamp.seq, header.stamp.origin_ns)) else {
                return Ok(());
            };
            found += 1;
            let publish_ns = recorded.stamp.publish_ns;
            apply_until(
                &phases,
                &mut next_phase,
                publish_ns,
                |p| p.stamp.publish_ns,
                |p| {
                    if let Ok(to) = Phase::try_from(p.to) {
                        phase = to;
                    }
                    synced |= is_reset(p);
                },
            );
            apply_until(
                &grips,
                &mut next_grip,
                publish_ns,
                |g| g.stamp.publish_ns,
                |g| {
                    // As the vision process does (`VisionProcess::step`).
                    let settle = vision.params().rereference_settle_ms > 0;
                    if g.cause == CommandCause::VisionSlip.code() && !settle {
                        vision.tightened();
                    } else if settle
                        && (g.cause == CommandCause::VisionSlip.code()
                            || g.cause == CommandCause::TactileSlip.code())
                    {
                        vision.tightened_at(g.stamp.origin_ns);
                    }
                },
            );
            vision
                .check_header(&header, pixels.len())
                .map_err(|e| anyhow::anyhow!("frame {}: {e}", header.frame_index))?;
            let mat = vision::frame_view(&header, &pixels, &mut packed)?;
            let new = vision
                .step(&mat, &header, header.stamp.origin_ns, phase)?
                .indexes;
            let old = recorded;
            let mut pairs: Vec<(f64, f64, bool)> =
                (0..4).map(|i| f32_pair(new.ifg[i], old.ifg[i])).collect();
            pairs.extend([
                f32_pair(new.l_diff_px, old.l_diff_px),
                f32_pair(new.h_diff_px, old.h_diff_px),
                int_pair(u64::from(new.overlap_px), u64::from(old.overlap_px)),
                int_pair(u64::from(new.hand_area_px), u64::from(old.hand_area_px)),
                int_pair(u64::from(new.object_area_px), u64::from(old.object_area_px)),
                int_pair(u64::from(new.flags), u64::from(old.flags)),
                int_pair(u64::from(new.tracked_points), u64::from(old.tracked_points)),
            ]);
            out.compare(&pairs, synced);
            Ok(())
        })
        .with_context(|| format!("reading {}", path.display()))??;
    }
    out.missing_input = out.recorded - found;
    Ok(out)
}

fn print(report: &ReplayReport) {
    println!("replay of {} file(s):", report.files.len());
    for f in &report.files {
        println!("  {f}");
    }
    for c in &report.cut_off {
        println!("  cut off: {c}");
    }
    println!("parameters: {}", report.params_from);
    let lost: u64 = report.recorder_gaps.values().sum();
    println!("messages lost by the recorder (sequence gaps): {lost}");
    println!();
    println!(
        "| output | recorded | compared | exact | input not recorded | before the first reset (exact) | first difference |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for o in &report.outputs {
        println!(
            "| {} | {} | {} | {} | {} | {} ({}) | {} |",
            o.topic,
            o.recorded,
            o.compared,
            o.exact,
            o.missing_input,
            o.before_reset,
            o.before_reset_exact,
            o.first_difference
                .map_or_else(|| "–".to_string(), |i| i.to_string())
        );
    }
    for o in &report.outputs {
        println!();
        println!("{}: max |new − recorded| per field", o.topic);
        println!();
        println!("| field | max abs difference | messages differing |");
        println!("|---|---:|---:|");
        for f in &o.fields {
            println!("| {} | {} | {} |", f.field, f.max_abs_diff, f.differing);
        }
    }
}

/// Runs `deftgrip replay`. Fails (exit 1) when the regulator does not reproduce every
/// compared `slip/state` bit for bit.
pub fn command(args: &ReplayArgs) -> Result<std::process::ExitCode> {
    let files = read::expand(&args.inputs)?;
    if files.is_empty() {
        bail!(
            "no recording in {}: give MCAP files or a folder with *.mcap files",
            args.inputs
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let session = load(&files)?;
    let (graph, params_from) = graph_of(args, &session, &files[0])?;
    let mut report = ReplayReport {
        files: files.iter().map(|f| f.display().to_string()).collect(),
        params_from,
        ..ReplayReport::default()
    };
    for info in &session.infos {
        if let Some(why) = &info.stopped {
            report.cut_off.push(format!(
                "{}: read up to {} messages ({why})",
                info.path.display(),
                info.messages
            ));
        }
        for (topic, n) in &info.per_topic {
            *report.messages.entry(topic.clone()).or_insert(0) += n;
        }
        if let Some(stats) = info.metadata.get("deftgrip.recorder.stats") {
            for (k, v) in stats {
                if let Some(topic) = k.strip_suffix(".gaps")
                    && let Ok(n) = v.parse::<u64>()
                {
                    // Session counters: the last file's are the totals.
                    report.recorder_gaps.insert(topic.to_string(), n);
                }
            }
        }
    }
    let slip = replay_slip(&graph, &session)?;
    let slip_exact = slip.compared == slip.exact && slip.compared > 0;
    report.outputs.push(slip);
    if !args.no_vision && report.messages.contains_key(service::CAMERA_FRAME.name) {
        report
            .outputs
            .push(replay_vision(&graph, &session, &files)?);
    }
    print(&report);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(if slip_exact {
        std::process::ExitCode::SUCCESS
    } else {
        std::process::ExitCode::FAILURE
    })
}
