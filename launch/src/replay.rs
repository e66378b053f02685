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
//! read by then. Frames are read as they were stored: `foxglove.RawImage`, or
//! `foxglove.CompressedImage` decoded back into the camera's pixel layout. From raw or PNG
//! frames vision sees the camera's pixels and its indexes come out bit for bit; from JPEG
//! frames (the recorder's default) it sees JPEG's approximation of them, and the report counts
//! how many indexes still match.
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
    /// How the frames were stored: `raw`, `png` or `jpeg` (none without frames).
    pub frames: Option<String>,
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
    if let Some(frames) = &report.frames {
        let how = match frames.as_str() {
            "jpeg" => {
                "JPEG, decoded: lossy, so vision sees an approximation of the camera's pixels and its indexes need not match bit for bit"
            }
            "png" => "PNG, decoded: lossless, vision sees the camera's pixels",
            "raw" => "raw, as they crossed shared memory",
            _ => "as stored",
        };
        println!("frames: {frames} ({how})");
    }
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

/// How the recording stored its frames: the recorder's `frames` (`jpeg`, `png`, `raw`), or
/// from the channel's schema in a recording made before the recorder compressed frames.
fn frame_store(infos: &[FileInfo]) -> Option<String> {
    let info = infos
        .iter()
        .find(|i| i.schemas.contains_key(service::CAMERA_FRAME.name))?;
    if let Some(frames) = info
        .metadata
        .get("deftgrip.recording")
        .and_then(|m| m.get("frames"))
    {
        return Some(frames.clone());
    }
    let (schema, _) = &info.schemas[service::CAMERA_FRAME.name];
    Some(match schema.as_str() {
        recording::encode::RAW_IMAGE => "raw".to_string(),
        other => other.to_string(),
    })
}

/// Replays the recordings `args` names and compares the outputs with the recorded ones.
pub fn replay(args: &ReplayArgs) -> Result<ReplayReport> {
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
        frames: frame_store(&session.infos),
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
    report.outputs.push(replay_slip(&graph, &session)?);
    if !args.no_vision && report.messages.contains_key(service::CAMERA_FRAME.name) {
        report
            .outputs
            .push(replay_vision(&graph, &session, &files)?);
    }
    Ok(report)
}

/// Runs `deftgrip replay`. Fails (exit 1) when the regulator does not reproduce every
/// compared `slip/state` bit for bit.
pub fn command(args: &ReplayArgs) -> Result<std::process::ExitCode> {
    let report = replay(args)?;
    let slip_exact = report
        .outputs
        .iter()
        .find(|o| o.topic == service::SLIP_STATE.name)
        .is_some_and(|o| o.compared == o.exact && o.compared > 0);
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

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use recording::encode::{self, FrameScratch, ImageCodec, Recordable};
    use recording::stats::SessionStats;
    use recording::writer::{ChannelDef, Recording, WriterOptions};
    use shm_types::{GripCommand, PixelFormat, Stamp};

    const MS: u64 = 1_000_000;

    fn sim_cell() -> (PathBuf, Graph) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("graphs/sim-cell.toml");
        let graph = Graph::load(&path).unwrap();
        (path, graph)
    }

    fn phase(seq: u64, from: Phase, to: Phase, at_ns: u64) -> PhaseEvent {
        let mut e = PhaseEvent::zeroed();
        e.stamp = Stamp {
            seq,
            origin_ns: at_ns,
            publish_ns: at_ns,
            source: 6,
            epoch: 11,
        };
        e.from = from.code();
        e.to = to.code();
        e
    }

    fn channel<T: Recordable>(topic: &str) -> ChannelDef {
        ChannelDef {
            topic: topic.into(),
            schema_name: T::TYPE_NAME.into(),
            schema: encode::schema::<T>(),
        }
    }

    /// The frames of a session, as the camera rendered them: a tofu whose fingers close on it.
    fn frames(graph: &Graph, n: usize) -> Vec<(FrameHeader, Vec<u8>)> {
        let lib = world::objects::builtin();
        let object = world::objects::find(&lib, "tofu_a").unwrap().1.clone();
        let cfg = crate::lockstep::CellConfig::from_graph(graph, &object, grasp::Sensing::Both, 5)
            .unwrap();
        let (w, h) = (cfg.camera.width_px, cfg.camera.height_px);
        let mut world = world::World::new(&cfg.world, &object);
        let mut close = GripCommand::zeroed();
        close.mode = GripMode::Close.code();
        close.force_n = 1.5;
        close.speed_rad_s = 1.0;
        world.apply_grip(&close);
        (0..n)
            .map(|k| {
                world.advance(33 * MS);
                let scene = world.scene();
                let mut pixels = vec![0u8; (w * 3 * h) as usize];
                world::render::render(&scene, &mut pixels, w, h, w * 3, PixelFormat::Bgr8).unwrap();
                let header = FrameHeader {
                    stamp: Stamp {
                        seq: k as u64 + 1,
                        origin_ns: 100 * MS + k as u64 * 33 * MS,
                        publish_ns: 103 * MS + k as u64 * 33 * MS,
                        source: 2,
                        epoch: 12,
                    },
                    frame_index: k as u64,
                    width_px: w,
                    height_px: h,
                    stride_bytes: w * 3,
                    pixel_format: PixelFormat::Bgr8.code(),
                    ..FrameHeader::default()
                };
                (header, pixels)
            })
            .collect()
    }

    /// A session as the processes published it: tactile samples and the regulator's states,
    /// frames and vision's indexes, phase events, computed here the way the slip and vision
    /// processes compute them; the frames stored with `codec` (raw when `None`).
    fn record(dir: &Path, codec: Option<ImageCodec>) -> (PathBuf, Vec<(FrameHeader, Vec<u8>)>) {
        let (path, graph) = sim_cell();
        let spec = |kind: &str| graph.processes.iter().find(|p| p.kind == kind).unwrap();
        let slip_params: slip::SlipParams = graph.params(spec("slip")).unwrap();
        let vision_params: vision::VisionParams = graph.params(spec("vision")).unwrap();
        let phases = [
            phase(1, Phase::Idle, Phase::Approach, 50 * MS + 17),
            phase(2, Phase::Approach, Phase::Close, 300 * MS + 17),
            phase(3, Phase::Close, Phase::Probe, 500 * MS + 17),
            phase(4, Phase::Probe, Phase::Transport, 700 * MS + 17),
        ];
        // (publish_ns, channel, JSON)
        let mut messages: Vec<(u64, usize, Vec<u8>)> = Vec::new();
        let mut buf = Vec::new();
        for p in &phases {
            encode::encode(p, &mut buf);
            messages.push((p.stamp.publish_ns, 1, buf.clone()));
        }
        // Samples every 10 ms with a slip-like shake in transport; the regulator's state of
        // each, published 0.2 ms after its capture, with the phase events it had read.
        let mut regulator = slip::Regulator::new(&slip_params).unwrap();
        let mut next_phase = 0;
        for k in 0..100u64 {
            let origin = 60 * MS + k * 10 * MS;
            let mut s = TactileSample::zeroed();
            s.stamp = Stamp {
                seq: k + 1,
                origin_ns: origin,
                publish_ns: origin + 50_000,
                source: 4,
                epoch: 13,
            };
            s.n_tactels = 2;
            let t = k as f32 * 0.01;
            s.force_n[0] = 1.0 + 0.3 * (t * 40.0).sin() * if t > 0.7 { 1.0 } else { 0.1 };
            s.force_n[1] = 1.1 + 0.2 * (t * 55.0).cos();
            let publish = origin + 200_000;
            while next_phase < phases.len() && phases[next_phase].stamp.publish_ns < publish {
                regulator.on_phase(&phases[next_phase], phases[next_phase].stamp.origin_ns);
                next_phase += 1;
            }
            let mut state = regulator.step(&s, origin);
            state.stamp.publish_ns = publish;
            encode::encode(&s, &mut buf);
            messages.push((s.stamp.publish_ns, 0, buf.clone()));
            encode::encode(&state, &mut buf);
            messages.push((publish, 2, buf.clone()));
        }
        // Frames every 33 ms and vision's indexes of each, published 5 ms after the frame.
        let frames = frames(&graph, 30);
        let mut vision = vision::Vision::new(&vision_params).unwrap();
        let mut scratch = FrameScratch::default();
        let mut packed = Vec::new();
        let mut seen = 0;
        for (header, pixels) in &frames {
            let publish = header.stamp.publish_ns + 5 * MS;
            let current = phases
                .iter()
                .rev()
                .find(|p| p.stamp.publish_ns < publish)
                .map_or(Phase::Idle, |p| Phase::try_from(p.to).unwrap());
            let mat = vision::frame_view(header, pixels, &mut packed).unwrap();
            let mut indexes = vision
                .step(&mat, header, header.stamp.origin_ns, current)
                .unwrap()
                .indexes;
            if indexes.hand_area_px > 0 && indexes.object_area_px > 0 {
                seen += 1;
            }
            indexes.frame_seq = header.stamp.seq;
            indexes.stamp.origin_ns = header.stamp.origin_ns;
            indexes.stamp.publish_ns = publish;
            match codec {
                Some(c) => {
                    encode::encode_compressed_frame(header, pixels, c, &mut scratch, &mut buf)
                        .unwrap();
                }
                None => encode::encode_frame(header, pixels, &mut buf),
            }
            messages.push((header.stamp.publish_ns, 3, buf.clone()));
            encode::encode(&indexes, &mut buf);
            messages.push((publish, 4, buf.clone()));
        }
        assert!(
            seen >= 20,
            "vision sees hand and object in {seen} of 30 frames"
        );
        messages.sort_by_key(|m| m.0);
        let frame_channel = match codec {
            Some(_) => ChannelDef {
                topic: service::CAMERA_FRAME.name.into(),
                schema_name: encode::COMPRESSED_IMAGE.into(),
                schema: encode::compressed_image_schema(),
            },
            None => ChannelDef {
                topic: service::CAMERA_FRAME.name.into(),
                schema_name: encode::RAW_IMAGE.into(),
                schema: encode::raw_image_schema(),
            },
        };
        let mut session = BTreeMap::new();
        session.insert(
            "frames".to_string(),
            codec.map_or("raw", ImageCodec::format).to_string(),
        );
        let mut rec = Recording::new(
            WriterOptions {
                dir: dir.to_path_buf(),
                name: "recorder".into(),
                chunk_bytes: 64 * 1024,
                zstd: true,
                max_bytes: 0,
                max_duration_ns: 0,
            },
            vec![
                channel::<TactileSample>(service::TACTILE_SAMPLE.name),
                channel::<PhaseEvent>(service::PHASE.name),
                channel::<SlipState>(service::SLIP_STATE.name),
                frame_channel,
                channel::<VisionIndexes>(service::VISION_INDEXES.name),
            ],
            session,
            std::fs::read(&path).unwrap(),
        );
        rec.open(0).unwrap();
        for (i, (publish, c, data)) in messages.iter().enumerate() {
            rec.write(*c, i as u64, *publish, *publish, data).unwrap();
        }
        let (file, _) = rec.close(&SessionStats::default()).unwrap().unwrap();
        (file, frames)
    }

    fn replayed(file: &Path) -> ReplayReport {
        replay(&ReplayArgs {
            inputs: vec![file.to_path_buf()],
            graph: None,
            json: None,
            no_vision: false,
        })
        .unwrap()
    }

    fn output<'r>(r: &'r ReplayReport, topic: &str) -> &'r OutputDiff {
        r.outputs.iter().find(|o| o.topic == topic).unwrap()
    }

    #[test]
    fn a_recording_with_png_frames_replays_slip_and_vision_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let (file, frames) = record(dir.path(), Some(ImageCodec::Png { compression: 1 }));
        // The frames decode to the camera's size and pixels.
        let mut decoded = 0;
        read::read_file(&file, |m| -> Result<()> {
            if m.topic == service::CAMERA_FRAME.name {
                assert_eq!(m.schema_name, encode::COMPRESSED_IMAGE);
                let (header, pixels) = read::decode_frame(m)?;
                let (h0, p0) = &frames[decoded];
                assert_eq!((header.width_px, header.height_px), (320, 256));
                assert_eq!(&header, h0);
                assert!(pixels == *p0, "frame {decoded} is not the camera's");
                decoded += 1;
            }
            Ok(())
        })
        .unwrap()
        .unwrap();
        assert_eq!(decoded, 30);

        let r = replayed(&file);
        assert_eq!(r.frames.as_deref(), Some("png"));
        let slip = output(&r, service::SLIP_STATE.name);
        assert_eq!(
            (slip.recorded, slip.compared, slip.exact),
            (100, 100, 100),
            "{slip:#?}"
        );
        let vision = output(&r, service::VISION_INDEXES.name);
        assert_eq!(
            (
                vision.recorded,
                vision.compared,
                vision.exact,
                vision.missing_input
            ),
            (30, 30, 30, 0),
            "{vision:#?}"
        );
        assert!(vision.fields.iter().all(|f| f.differing == 0));
    }

    #[test]
    fn a_recording_with_jpeg_frames_replays_slip_exactly_and_vision_from_every_frame() {
        let dir = tempfile::tempdir().unwrap();
        let (file, _) = record(dir.path(), Some(ImageCodec::Jpeg { quality: 90 }));
        let r = replayed(&file);
        assert_eq!(r.frames.as_deref(), Some("jpeg"));
        let slip = output(&r, service::SLIP_STATE.name);
        assert_eq!((slip.compared, slip.exact), (100, 100), "{slip:#?}");
        let vision = output(&r, service::VISION_INDEXES.name);
        assert_eq!(
            (vision.compared, vision.missing_input),
            (30, 0),
            "{vision:#?}"
        );
        eprintln!(
            "jpeg 90: {} of {} vision indexes bit for bit; {:?}",
            vision.exact,
            vision.compared,
            vision
                .fields
                .iter()
                .map(|f| (f.field.as_str(), f.max_abs_diff, f.differing))
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_recording_with_raw_frames_still_replays_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let (file, _) = record(dir.path(), None);
        let r = replayed(&file);
        assert_eq!(r.frames.as_deref(), Some("raw"));
        let slip = output(&r, service::SLIP_STATE.name);
        assert_eq!((slip.compared, slip.exact), (100, 100));
        let vision = output(&r, service::VISION_INDEXES.name);
        assert_eq!((vision.compared, vision.exact), (30, 30), "{vision:#?}");
    }

    /// The byte offset of the first record after the header record (magic, then the header).
    fn after_header(bytes: &[u8]) -> usize {
        let len = u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
        8 + 9 + len
    }

    #[test]
    fn a_crafted_record_length_is_refused_with_the_file_the_offset_and_the_limit() {
        let dir = tempfile::tempdir().unwrap();
        let (file, _) = record(dir.path(), None);
        let whole = std::fs::read(&file).unwrap();
        let at = after_header(&whole);
        for len in [1u64 << 40, 1 << 63] {
            // A metadata record declaring `len` bytes right after the header.
            let mut bytes = whole[..at].to_vec();
            bytes.push(0x0C);
            bytes.extend_from_slice(&len.to_le_bytes());
            bytes.extend_from_slice(&whole[at..]);
            let crafted = dir.path().join("crafted.mcap");
            std::fs::write(&crafted, &bytes).unwrap();
            let e = replay(&ReplayArgs {
                inputs: vec![crafted.clone()],
                graph: None,
                json: None,
                no_vision: false,
            })
            .unwrap_err();
            let e = format!("{e:#}");
            assert!(e.contains("crafted.mcap"), "{e}");
            assert!(
                e.contains(&format!(
                    "the metadata record at byte {at}: it declares {len} bytes"
                )),
                "{e}"
            );
            assert!(
                e.contains(&format!(
                    "at most {} bytes",
                    recording::limits::MAX_RECORD_BYTES
                )),
                "{e}"
            );
        }
    }

    #[test]
    fn a_recording_cut_in_a_chunk_replays_up_to_it_and_says_where() {
        let dir = tempfile::tempdir().unwrap();
        let (file, _) = record(dir.path(), None);
        let whole = std::fs::read(&file).unwrap();
        std::fs::write(&file, &whole[..whole.len() * 2 / 3]).unwrap();
        let r = replayed(&file);
        assert_eq!(r.cut_off.len(), 1, "{:?}", r.cut_off);
        assert!(
            r.cut_off[0].contains("cut off in the chunk at byte"),
            "{:?}",
            r.cut_off
        );
        let slip = output(&r, service::SLIP_STATE.name);
        assert!(slip.compared > 0 && slip.compared < 100, "{slip:#?}");
        assert_eq!(slip.compared, slip.exact);
    }
}
