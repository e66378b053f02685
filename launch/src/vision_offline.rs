//! `deftgrip vision INPUT`: the same indexes over a video file or an image folder, for tuning
//! the HSV thresholds to a user's own hand and food. Writes `frames.csv`, `frames.json` and
//! overlay PNGs into `--out`.
//!
//! Phases: frames before the transport are treated as the closing hand (contact, IfG1–IfG4,
//! the stop decision); from it on as transport (l_diff, h_diff). The transport starts at
//! `--transport-from`, or else at the first frame after contact from which hand and object have
//! moved together for [`TOGETHER_FRAMES`] frames. After each slip or rotation event the run
//! re-references as if the grip had been tightened, as the grasp process would; the CSV keeps the
//! raw indexes against the transport's first reference beside them.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use camera::Source;
use camera::file::FileSource;
use serde::Serialize;
use shm_types::{FrameHeader, Phase, PixelFormat, Stamp, VisionEventKind, VisionIndexes};
use vision::opencv::core::{Mat, Vec3b, Vector};
use vision::opencv::imgcodecs;

use vision::{HsvRange, HsvRanges, Vision, VisionParams, overlay};

/// The columns of `frames.csv`, for `--help` and `docs/vision-offline.md`.
pub const COLUMNS: &str = "frames.csv columns (pixels unless said):
  frame             frame index in the input (the index --from and --to count)
  phase             Close (the closing hand) or Transport
  ifg1 … ifg4       paper 000's indexes for grasping, eqs. 3–6 (ifg4: occluded hand area ÷ object area)
  l_diff_px         l(t) − l(0), eq. 7: hand–object centroid distance against its reference,
                    re-referenced after every slip or rotation event (as the live process does)
  h_diff_px         |h(t) − h(0)|, eq. 8: object bounding-box height against its reference, re-referenced
  l_diff_raw_px     l(t) − l(0) against the first reference of the transport, never re-referenced
  h_diff_raw_px     |h(t) − h(0)| against that first reference
  overlap_px        hand and object contour pixels that overlap (contact at contact_overlap_px)
  contact           1 once hand and object touch
  hand_area_px, object_area_px          region areas
  hand_u, hand_v, object_u, object_v    region centroids
  bbox_u, bbox_v, bbox_w, bbox_h        object bounding box
  tracked_points    contour points Lucas–Kanade tracked (IfG3)
  events            Contact, StopClosing:N (the IfG that stopped), Slip, Rotation, Collision:F

With --collision, collisions.csv, one row per check of paper 002's watch:
  frame, clusters (x-means), samples, global_u/v (the dominant flow removed, px per check),
  area_x/y/w/h (the area ahead of the hand), finger (0 left, 1 right; empty: no collision),
  ratio (a/n of the cluster), inside/total (its samples in the area / in the image),
  cluster_u/v (its flow relative to the dominant one), centroid_u/v, flow_ms, cluster_ms,
  moving_samples, moving_u/v, moving_centroid_u/v (the largest cluster moving against the scene,
  collision or not; 0 samples: none), motion_u/v (the hand motion that oriented the area)

--hand-motion FILE: a CSV with a header and the columns frame,du_px,dv_px: the hand's image
motion since the previous frame, as the robot knows it (kinematics and camera calibration),
one row for every frame read; it replaces the segmented hand's centroid motion.";

/// Frames in a row in which hand and object must move together for the transport to start
/// when `--transport-from` is not given.
pub const TOGETHER_FRAMES: u32 = 3;
/// Smallest centroid motion per frame that counts as moving, pixels.
const MOVING_PX: f32 = 1.0;

/// Arguments of `deftgrip vision`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_long_help = COLUMNS)]
pub struct OfflineArgs {
    /// A video file (decoded by OpenCV's FFmpeg backend), a folder of images (in natural
    /// order: frame9 before frame10), or a .mcap recording.
    pub input: PathBuf,
    /// In a folder, only the images whose names match this shell glob, e.g. "cam0_*.png".
    #[arg(long)]
    pub glob: Option<String>,
    /// First frame to process (frames before it are read and skipped).
    #[arg(long, default_value_t = 0)]
    pub from: u64,
    /// Last frame to process (inclusive).
    #[arg(long)]
    pub to: Option<u64>,
    /// Take the vision parameters from this graph file (its vision process, or `--process`).
    #[arg(long)]
    pub graph: Option<PathBuf>,
    /// The vision process of the graph to take parameters from, when it has several.
    #[arg(long, requires = "graph")]
    pub process: Option<String>,
    /// Hand HSV range "H,S,V:H,S,V" (OpenCV scale: H 0–179); repeat it for a hand of several
    /// colours (the hand is the union of the ranges).
    #[arg(long, value_parser = HsvRange::parse)]
    pub hand_hsv: Vec<HsvRange>,
    /// Object HSV range "H,S,V:H,S,V"; a lower H above the upper one wraps around red;
    /// repeatable as --hand-hsv.
    #[arg(long, value_parser = HsvRange::parse)]
    pub object_hsv: Vec<HsvRange>,
    /// Any other vision parameter, as KEY=VALUE in TOML syntax (repeatable), e.g.
    /// `--set contact_overlap_px=30 --set ifg3_threshold=0.8`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Frame index from which the frames are transport (slip and rotation); default: the first
    /// frame after contact from which hand and object move together for 3 frames.
    #[arg(long)]
    pub transport_from: Option<u64>,
    /// Stop after this many frames.
    #[arg(long)]
    pub max_frames: Option<u64>,
    /// Folder for frames.csv, frames.json and the overlays.
    #[arg(long, default_value = "vision-out")]
    pub out: PathBuf,
    /// Paper 002's collision watch instead of paper 000's closing and transport: every frame is
    /// the approach, and the live process's watch (`vision::approach::ApproachWatch`:
    /// Farneback flow, the hand's own motion from the segmented hand removed, x-means) checks
    /// every `collision_every`-th one; `collisions.csv` gets one row per check.
    #[arg(long, conflicts_with = "transport_from")]
    pub collision: bool,
    /// With --collision: the hand's known image motion per frame, a CSV with the columns
    /// frame,du_px,dv_px (see below), instead of the segmented hand's.
    #[arg(long, requires = "collision", value_name = "CSV")]
    pub hand_motion: Option<PathBuf>,
    /// With --collision: frame ranges labelled by hand (a TOML file of `[[still]]` and
    /// `[[carrying]]` tables with `from`, `to` and `what`); the run ends with what the watch
    /// found in each.
    #[arg(long, requires = "collision", value_name = "TOML")]
    pub labels: Option<PathBuf>,
    /// Write an overlay for every n-th frame (and for every frame with an event); 0 = none.
    #[arg(long, default_value_t = 10)]
    pub overlay_every: u32,
}

/// A labelled frame range of a `--labels` file.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LabelledRange {
    from: u64,
    to: u64,
    #[serde(default)]
    what: String,
}

/// A `--labels` file: frames where all is still, frames where the hand carries the object. A
/// `[colours]` table (the test clips' files carry one) is allowed and not read.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Labels {
    #[serde(default)]
    still: Vec<LabelledRange>,
    #[serde(default)]
    carrying: Vec<LabelledRange>,
    #[serde(default, rename = "colours")]
    _colours: Option<toml::Value>,
}

impl Labels {
    fn read(path: &Path) -> anyhow::Result<Labels> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the labels {}", path.display()))?;
        let labels: Labels = toml::from_str(&text).map_err(|e| {
            anyhow::anyhow!(
                "{}: {e}expected [[still]] and [[carrying]] tables with from, to (frames) and what",
                path.display()
            )
        })?;
        for r in labels.still.iter().chain(&labels.carrying) {
            if r.from > r.to {
                bail!(
                    "{}: the range {}–{} ends before it starts",
                    path.display(),
                    r.from,
                    r.to
                );
            }
        }
        if labels.still.is_empty() && labels.carrying.is_empty() {
            bail!("{}: no [[still]] or [[carrying]] range", path.display());
        }
        Ok(labels)
    }

    /// One line per range: its checks, those with a moving cluster and with a collision.
    fn summary(&self, checks: &[CheckRecord]) -> Vec<String> {
        let mut out = Vec::new();
        for (kind, ranges) in [("still", &self.still), ("carrying", &self.carrying)] {
            for r in ranges {
                let inside: Vec<&CheckRecord> = checks
                    .iter()
                    .filter(|c| (r.from..=r.to).contains(&c.frame))
                    .collect();
                let moving = inside.iter().filter(|c| c.moving_samples > 0).count();
                let hits = inside.iter().filter(|c| c.finger.is_some()).count();
                out.push(format!(
                    "    {kind:<8} {:>5}–{:<5} {:>4} checks: moving cluster in {moving}, collision in {hits}{}",
                    r.from,
                    r.to,
                    inside.len(),
                    if r.what.is_empty() {
                        String::new()
                    } else {
                        format!(" ({})", r.what)
                    }
                ));
            }
        }
        out
    }
}

/// One row of a `--hand-motion` file.
#[derive(Debug, serde::Deserialize)]
struct MotionRow {
    frame: u64,
    du_px: f32,
    dv_px: f32,
}

/// The hand's known image motion per input frame, from a `--hand-motion` CSV.
#[derive(Debug)]
pub struct HandMotion {
    path: PathBuf,
    rows: std::collections::BTreeMap<u64, vision::indexes::Uv>,
}

impl HandMotion {
    /// Reads `path`: a header and the columns `frame,du_px,dv_px`, one row per frame; a frame
    /// given twice or a value that is not a finite number is refused with its line.
    pub fn read(path: &Path) -> anyhow::Result<HandMotion> {
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_path(path)
            .with_context(|| format!("cannot read the hand motion {}", path.display()))?;
        let mut rows = std::collections::BTreeMap::new();
        for row in reader.deserialize::<MotionRow>() {
            let row = row.map_err(|e| {
                let line = e.position().map_or(0, csv::Position::line);
                anyhow::anyhow!(
                    "{}:{line}: {e}; expected the columns frame,du_px,dv_px (frame a whole number,                      du_px and dv_px the hand's image motion since the previous frame, pixels)",
                    path.display()
                )
            })?;
            if !(row.du_px.is_finite() && row.dv_px.is_finite()) {
                bail!(
                    "{}: frame {}: du_px, dv_px must be finite numbers",
                    path.display(),
                    row.frame
                );
            }
            let motion = vision::indexes::Uv::new(row.du_px, row.dv_px);
            if rows.insert(row.frame, motion).is_some() {
                bail!("{}: frame {} is given twice", path.display(), row.frame);
            }
        }
        if rows.is_empty() {
            bail!("{}: no rows (expected frame,du_px,dv_px)", path.display());
        }
        Ok(HandMotion {
            path: path.to_path_buf(),
            rows,
        })
    }

    /// The motion of input frame `frame`; an error naming the range the file covers when it has
    /// no row for it.
    pub fn at(&self, frame: u64) -> anyhow::Result<vision::indexes::Uv> {
        self.rows.get(&frame).copied().with_context(|| {
            let (first, last) = (
                self.rows.keys().next().copied().unwrap_or(0),
                self.rows.keys().next_back().copied().unwrap_or(0),
            );
            format!(
                "{}: no row for frame {frame} (the file gives {} frames, {first}–{last});                  give one row for every frame read",
                self.path.display(),
                self.rows.len()
            )
        })
    }
}

#[derive(Debug, Serialize)]
struct FrameRecord {
    frame: u64,
    phase: &'static str,
    ifg1: f32,
    ifg2: f32,
    ifg3: f32,
    ifg4: f32,
    l_diff_px: f32,
    h_diff_px: f32,
    l_diff_raw_px: f32,
    h_diff_raw_px: f32,
    overlap_px: u32,
    contact: bool,
    hand_area_px: u32,
    object_area_px: u32,
    hand_centroid_px: [f32; 2],
    object_centroid_px: [f32; 2],
    object_bbox_px: [f32; 4],
    tracked_points: u32,
}

#[derive(Debug, Serialize)]
struct EventRecord {
    frame: u64,
    kind: &'static str,
    index: u32,
    value: f32,
    threshold: f32,
}

#[derive(Debug, Serialize)]
struct Report<'a> {
    input: String,
    width_px: u32,
    height_px: u32,
    params: &'a VisionParams,
    /// The first transport frame, given or found; `None` when there was none.
    transport_from: Option<u64>,
    frames: Vec<FrameRecord>,
    events: Vec<EventRecord>,
}

/// The parameters: defaults, then the graph's vision process, then the flags.
pub fn params(args: &OfflineArgs) -> anyhow::Result<VisionParams> {
    let mut params = match &args.graph {
        None => VisionParams::default(),
        Some(path) => {
            let graph = runtime::graph::Graph::load(path)?;
            let spec = match &args.process {
                Some(name) => graph.process_named(name)?.1,
                None => {
                    let visions: Vec<_> = graph
                        .processes
                        .iter()
                        .filter(|p| p.kind == "vision")
                        .collect();
                    match visions.as_slice() {
                        [one] => *one,
                        [] => bail!(
                            "{}: the graph has no process of kind \"vision\"",
                            path.display()
                        ),
                        many => bail!(
                            "{}: the graph has {} vision processes ({}); choose one with --process",
                            path.display(),
                            many.len(),
                            many.iter()
                                .map(|p| p.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    }
                }
            };
            graph.params::<VisionParams>(spec)?
        }
    };
    if !args.hand_hsv.is_empty() {
        params.hand_hsv = HsvRanges::new(args.hand_hsv.clone()).map_err(anyhow::Error::msg)?;
    }
    if !args.object_hsv.is_empty() {
        params.object_hsv = HsvRanges::new(args.object_hsv.clone()).map_err(anyhow::Error::msg)?;
    }
    if !args.set.is_empty() {
        let mut table = toml::Table::try_from(&params).context("vision parameters as TOML")?;
        for kv in &args.set {
            let (key, value) = kv
                .split_once('=')
                .with_context(|| format!("--set {kv}: expected KEY=VALUE"))?;
            let (key, value) = (key.trim(), value.trim());
            if !table.contains_key(key) && key != "overlay_dir" {
                let keys: Vec<&str> = table.keys().map(String::as_str).collect();
                bail!(
                    "--set {kv}: no vision parameter \"{key}\"; known: {}",
                    keys.join(", ")
                );
            }
            let parsed: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.to_string()));
            table.insert(key.to_string(), parsed);
        }
        params = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| anyhow::anyhow!("--set: parameter {}: {}", e.path(), e.inner()))?;
    }
    Ok(params)
}

fn csv(records: &[FrameRecord], events: &[EventRecord]) -> String {
    let mut s = String::from(
        "frame,phase,ifg1,ifg2,ifg3,ifg4,l_diff_px,h_diff_px,l_diff_raw_px,h_diff_raw_px,overlap_px,contact,hand_area_px,object_area_px,\
         hand_u,hand_v,object_u,object_v,bbox_u,bbox_v,bbox_w,bbox_h,tracked_points,events\n",
    );
    for r in records {
        let ev: Vec<String> = events
            .iter()
            .filter(|e| e.frame == r.frame)
            .map(|e| {
                if e.index > 0 {
                    format!("{}:{}", e.kind, e.index)
                } else {
                    e.kind.to_string()
                }
            })
            .collect();
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.frame,
            r.phase,
            r.ifg1,
            r.ifg2,
            r.ifg3,
            r.ifg4,
            r.l_diff_px,
            r.h_diff_px,
            r.l_diff_raw_px,
            r.h_diff_raw_px,
            r.overlap_px,
            u8::from(r.contact),
            r.hand_area_px,
            r.object_area_px,
            r.hand_centroid_px[0],
            r.hand_centroid_px[1],
            r.object_centroid_px[0],
            r.object_centroid_px[1],
            r.object_bbox_px[0],
            r.object_bbox_px[1],
            r.object_bbox_px[2],
            r.object_bbox_px[3],
            r.tracked_points,
            ev.join(" ")
        );
    }
    s
}

fn write(path: &Path, contents: &str) -> anyhow::Result<()> {
    std::fs::write(path, contents).with_context(|| format!("cannot write {}", path.display()))
}

/// Runs the indexes over `args.input` and writes the results into `args.out`.
pub fn run(args: &OfflineArgs) -> anyhow::Result<()> {
    let mut params = params(args)?;
    let mut source = FileSource::open_matching(&args.input, None, false, args.glob.as_deref())?;
    let (w, h) = source.size();
    params.width_px = w;
    params.height_px = h;
    let mut vision = Vision::new(&params)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let stride = w as usize * 3;
    let mut pixels = vec![0u8; stride * h as usize];
    let mut overlay_img = Mat::default();
    let (mut frames, mut events) = (Vec::new(), Vec::new());
    let mut overlays = 0usize;
    let mut k = 0u64;
    let mut read = 0u64;
    let mut start = Transport::new(args.transport_from.map(|t| t.saturating_sub(args.from)));
    let mut watch = if args.collision {
        Some(vision::approach::ApproachWatch::new(
            &params.collision_params(),
            params.collision_every.max(1),
            &vision,
        )?)
    } else {
        None
    };
    let mut checks: Vec<CheckRecord> = Vec::new();
    let motion = args
        .hand_motion
        .as_deref()
        .map(HandMotion::read)
        .transpose()?;
    let labels = args.labels.as_deref().map(Labels::read).transpose()?;
    let mut timing = Timing::default();
    while args.max_frames.is_none_or(|m| k < m) && args.to.is_none_or(|t| read <= t) {
        let captured = match source.capture(&mut pixels, stride)? {
            camera::Capture::Frame(c) => c,
            camera::Capture::End => break,
        };
        read += 1;
        if read - 1 < args.from {
            continue;
        }
        let phase = if watch.is_some() {
            Phase::Approach
        } else {
            start.phase(k)
        };
        let t0 = std::time::Instant::now();
        let header = FrameHeader {
            stamp: Stamp {
                seq: k + 1,
                origin_ns: captured.captured_ns,
                ..Stamp::default()
            },
            frame_index: k,
            width_px: w,
            height_px: h,
            stride_bytes: stride as u32,
            pixel_format: PixelFormat::Bgr8.code(),
            ..FrameHeader::default()
        };
        let mat = Mat::new_rows_cols_with_bytes::<Vec3b>(h as i32, w as i32, &pixels)?;
        let out = vision.step(&mat, &header, captured.captured_ns, phase)?;
        timing.add(t0.elapsed(), &vision.stage_ns);
        let ix = out.indexes;
        let mut collided = None;
        if let Some(w) = watch.as_mut() {
            let before = w.checks();
            let known = motion.as_ref().map(|m| m.at(args.from + k)).transpose()?;
            collided = w.step_with_motion(&mat, &vision, &ix, phase, known)?;
            if let Some(c) = w.last_check().filter(|_| w.checks() > before) {
                let hand = w.last_view().map_or(Default::default(), |v| v.motion);
                checks.push(CheckRecord::new(args.from + k, c, hand));
                let n = checks.len() as u64 - 1;
                if args.overlay_every > 0
                    && (n.is_multiple_of(u64::from(args.overlay_every)) || collided.is_some())
                {
                    overlay::draw_collision(w, &vision, &mat, &mut overlay_img)?;
                    let path = args.out.join(format!("collision-{:06}.png", args.from + k));
                    if !imgcodecs::imwrite(&path, &overlay_img, &Vector::new())? {
                        bail!("OpenCV could not write {}", path.display());
                    }
                    overlays += 1;
                }
            }
        }
        start.observe(k, &ix);
        let (l_raw, h_raw) = start.raw(phase, &ix);
        frames.push(FrameRecord {
            frame: args.from + k,
            phase: phase.name(),
            ifg1: ix.ifg[0],
            ifg2: ix.ifg[1],
            ifg3: ix.ifg[2],
            ifg4: ix.ifg[3],
            l_diff_px: ix.l_diff_px,
            h_diff_px: ix.h_diff_px,
            l_diff_raw_px: l_raw,
            h_diff_raw_px: h_raw,
            overlap_px: ix.overlap_px,
            contact: ix.flags & VisionIndexes::CONTACT != 0,
            hand_area_px: ix.hand_area_px,
            object_area_px: ix.object_area_px,
            hand_centroid_px: ix.hand_centroid_px,
            object_centroid_px: ix.object_centroid_px,
            object_bbox_px: ix.object_bbox_px,
            tracked_points: ix.tracked_points,
        });
        let mut retighten = false;
        for e in out.events().iter().chain(collided.as_ref()) {
            let kind = VisionEventKind::try_from(e.kind).map_or("unknown", VisionEventKind::name);
            retighten |= e.kind == VisionEventKind::Slip.code()
                || e.kind == VisionEventKind::Rotation.code();
            events.push(EventRecord {
                frame: args.from + k,
                kind,
                index: e.index,
                value: e.value,
                threshold: e.threshold,
            });
        }
        if args.overlay_every > 0
            && !args.collision
            && (k.is_multiple_of(u64::from(args.overlay_every)) || !out.events().is_empty())
        {
            overlay::draw(&vision, &mat, &ix, &mut overlay_img)?;
            let path = args.out.join(format!("overlay-{:06}.png", args.from + k));
            if !imgcodecs::imwrite(&path, &overlay_img, &Vector::new())? {
                bail!("OpenCV could not write {}", path.display());
            }
            overlays += 1;
        }
        if retighten {
            vision.tightened();
        }
        k += 1;
    }
    if frames.is_empty() {
        bail!("{}: no frame was decoded", args.input.display());
    }
    write(&args.out.join("frames.csv"), &csv(&frames, &events))?;
    if args.collision {
        write(&args.out.join("collisions.csv"), &checks_csv(&checks))?;
        let hits = checks.iter().filter(|c| c.finger.is_some()).count();
        println!(
            "  collision watch: {} checks, {hits} with a collision (collisions.csv)",
            checks.len()
        );
        if let (Some(l), Some(path)) = (&labels, &args.labels) {
            println!("  labelled ranges ({}):", path.display());
            for line in l.summary(&checks) {
                println!("{line}");
            }
        }
    }
    let report = Report {
        input: args.input.display().to_string(),
        width_px: w,
        height_px: h,
        params: &params,
        transport_from: start.started.map(|t| args.from + t),
        frames,
        events,
    };
    write(
        &args.out.join("frames.json"),
        &serde_json::to_string_pretty(&report)?,
    )?;
    println!(
        "{}: {} frames of {w}×{h} px, {} events, {overlays} overlays; results in {}",
        args.input.display(),
        report.frames.len(),
        report.events.len(),
        args.out.display()
    );
    for e in &report.events {
        println!(
            "  frame {:>5}: {} {} value {:.3} threshold {:.3}",
            e.frame, e.kind, e.index, e.value, e.threshold
        );
    }
    match start.started {
        _ if args.collision => {}
        Some(t) if args.transport_from.is_none() => println!(
            "  transport from frame {} (hand and object moved together from there)",
            args.from + t
        ),
        None if args.transport_from.is_none() => println!(
            "  no transport found (hand and object never moved together after contact); give --transport-from"
        ),
        _ => {}
    }
    println!("{}", timing.line());
    Ok(())
}

/// One check of the collision watch, for `collisions.csv`.
#[derive(Debug, Serialize)]
struct CheckRecord {
    frame: u64,
    clusters: u32,
    samples: u32,
    global_flow: [f32; 2],
    area: [i32; 4],
    finger: Option<u32>,
    ratio: f32,
    inside: u32,
    total: u32,
    cluster_flow: [f32; 2],
    centroid: [f32; 2],
    flow_ms: f32,
    cluster_ms: f32,
    moving_samples: u32,
    moving_flow: [f32; 2],
    moving_centroid: [f32; 2],
    hand_motion: [f32; 2],
}

impl CheckRecord {
    fn new(frame: u64, c: &vision::collision::Check, hand: vision::indexes::Uv) -> CheckRecord {
        let hit = c.collision;
        let moving = c.moving;
        CheckRecord {
            frame,
            clusters: c.clusters,
            samples: c.samples,
            global_flow: [c.global.u, c.global.v],
            area: c.area,
            finger: hit.map(|h| h.finger),
            ratio: hit.map_or(0.0, |h| h.ratio),
            inside: hit.map_or(0, |h| h.inside),
            total: hit.map_or(0, |h| h.total),
            cluster_flow: hit.map_or([0.0; 2], |h| [h.flow.u, h.flow.v]),
            centroid: hit.map_or([0.0; 2], |h| [h.centroid.u, h.centroid.v]),
            flow_ms: c.flow_us as f32 / 1e3,
            cluster_ms: c.cluster_us as f32 / 1e3,
            moving_samples: moving.map_or(0, |m| m.samples),
            moving_flow: moving.map_or([0.0; 2], |m| [m.flow.u, m.flow.v]),
            moving_centroid: moving.map_or([0.0; 2], |m| [m.centroid.u, m.centroid.v]),
            hand_motion: [hand.u, hand.v],
        }
    }
}

/// The columns of `collisions.csv`, one row per check of the collision watch.
pub const COLLISION_COLUMNS: &str = "frame,clusters,samples,global_u,global_v,area_x,area_y,area_w,area_h,finger,ratio,inside,total,cluster_u,cluster_v,centroid_u,centroid_v,flow_ms,cluster_ms,moving_samples,moving_u,moving_v,moving_centroid_u,moving_centroid_v,motion_u,motion_v";

fn checks_csv(checks: &[CheckRecord]) -> String {
    let mut s = format!("{COLLISION_COLUMNS}\n");
    for c in checks {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            c.frame,
            c.clusters,
            c.samples,
            c.global_flow[0],
            c.global_flow[1],
            c.area[0],
            c.area[1],
            c.area[2],
            c.area[3],
            c.finger.map_or(String::new(), |f| f.to_string()),
            c.ratio,
            c.inside,
            c.total,
            c.cluster_flow[0],
            c.cluster_flow[1],
            c.centroid[0],
            c.centroid[1],
            c.flow_ms,
            c.cluster_ms,
            c.moving_samples,
            c.moving_flow[0],
            c.moving_flow[1],
            c.moving_centroid[0],
            c.moving_centroid[1],
            c.hand_motion[0],
            c.hand_motion[1]
        );
    }
    s
}

/// When the transport starts: given, or found where hand and object first move together after
/// contact; and the transport's first reference, for the raw indexes.
#[derive(Debug)]
struct Transport {
    given: Option<u64>,
    started: Option<u64>,
    contact: bool,
    together: u32,
    last: Option<([f32; 2], [f32; 2])>,
    reference: Option<(f32, f32)>,
}

impl Transport {
    fn new(given: Option<u64>) -> Transport {
        Transport {
            given,
            started: given,
            contact: false,
            together: 0,
            last: None,
            reference: None,
        }
    }

    fn phase(&self, k: u64) -> Phase {
        if self.started.is_some_and(|t| k >= t) {
            Phase::Transport
        } else {
            Phase::Close
        }
    }

    /// Watches frame `k`'s centroids for the start of the transport.
    fn observe(&mut self, k: u64, ix: &VisionIndexes) {
        self.contact |= ix.flags & VisionIndexes::CONTACT != 0;
        let now = (ix.hand_centroid_px, ix.object_centroid_px);
        let found = ix.hand_area_px > 0 && ix.object_area_px > 0;
        if let (Some((h0, o0)), true) = (self.last, found)
            && self.given.is_none()
            && self.started.is_none()
            && self.contact
        {
            let dh = [now.0[0] - h0[0], now.0[1] - h0[1]];
            let doo = [now.1[0] - o0[0], now.1[1] - o0[1]];
            let (nh, no) = (dh[0].hypot(dh[1]), doo[0].hypot(doo[1]));
            let agree = nh > MOVING_PX
                && no > MOVING_PX
                && (dh[0] * doo[0] + dh[1] * doo[1]) / (nh * no) > 0.8;
            self.together = if agree { self.together + 1 } else { 0 };
            if self.together >= TOGETHER_FRAMES {
                self.started = Some(k + 1);
            }
        }
        self.last = found.then_some(now);
    }

    /// l_diff and h_diff against the transport's first reference (0 before it).
    fn raw(&mut self, phase: Phase, ix: &VisionIndexes) -> (f32, f32) {
        if phase != Phase::Transport || ix.hand_area_px == 0 || ix.object_area_px == 0 {
            return (0.0, 0.0);
        }
        let (h, o) = (ix.hand_centroid_px, ix.object_centroid_px);
        let l = (h[0] - o[0]).hypot(h[1] - o[1]);
        let height = ix.object_bbox_px[3];
        let (l0, h0) = *self.reference.get_or_insert((l, height));
        (
            vision::indexes::l_diff(l, l0),
            vision::indexes::h_diff(height, h0),
        )
    }
}

/// Wall time per frame and per stage of [`Vision::step`].
#[derive(Debug, Default)]
struct Timing {
    frames: u64,
    total: std::time::Duration,
    stages_ns: [u64; vision::pipeline::stage::COUNT],
}

impl Timing {
    fn add(&mut self, step: std::time::Duration, stages: &[u32]) {
        self.frames += 1;
        self.total += step;
        for (sum, s) in self.stages_ns.iter_mut().zip(stages) {
            *sum += u64::from(*s);
        }
    }

    fn line(&self) -> String {
        let n = self.frames.max(1) as f64;
        let ms = |ns: u64| ns as f64 / n / 1e6;
        let [hsv, threshold, contours, flow, indexes] = self.stages_ns;
        format!(
            "  {} frames in {:.2} s of processing: {:.1} fps; per frame {:.2} ms (HSV {:.2}, thresholds {:.2}, contours {:.2}, Lucas–Kanade {:.2}, indexes {:.2})",
            self.frames,
            self.total.as_secs_f64(),
            self.frames as f64 / self.total.as_secs_f64().max(1e-9),
            self.total.as_secs_f64() * 1e3 / n,
            ms(hsv),
            ms(threshold),
            ms(contours),
            ms(flow),
            ms(indexes)
        )
    }
}

/// The offline run over an image folder: the same indexes and events as the process, written
/// as CSV, JSON and overlays.
#[cfg(test)]
mod tests {
    use super::{OfflineArgs, run};
    use vision::opencv::core::{Mat, Vec3b, Vector};
    use vision::opencv::imgcodecs;
    use vision::synthetic::{CLIP_TRANSPORT_FROM, grasp_clip};

    fn args(input: &std::path::Path, out: &std::path::Path) -> OfflineArgs {
        OfflineArgs {
            input: input.to_path_buf(),
            graph: None,
            process: None,
            hand_hsv: Vec::new(),
            object_hsv: Vec::new(),
            set: vec!["slip_threshold_px = 6.0".into()],
            transport_from: Some(CLIP_TRANSPORT_FROM as u64),
            collision: false,
            hand_motion: None,
            labels: None,
            glob: None,
            from: 0,
            to: None,
            max_frames: None,
            out: out.to_path_buf(),
            overlay_every: 10,
        }
    }

    #[test]
    fn a_synthetic_pick_gives_contact_stop_and_slip_in_the_csv_and_json() {
        let frames = tempfile::tempdir().unwrap();
        for (k, scene) in grasp_clip().iter().enumerate() {
            let pixels = scene.to_vec();
            let m = Mat::new_rows_cols_with_bytes::<Vec3b>(480, 640, &pixels).unwrap();
            assert!(
                imgcodecs::imwrite(
                    frames.path().join(format!("{k:04}.png")),
                    &m,
                    &Vector::new()
                )
                .unwrap()
            );
        }
        let out = tempfile::tempdir().unwrap();
        run(&args(frames.path(), out.path())).unwrap();

        let csv = std::fs::read_to_string(out.path().join("frames.csv")).unwrap();
        assert_eq!(csv.lines().count(), 41, "a header and 40 frames");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.path().join("frames.json")).unwrap())
                .unwrap();
        let events: Vec<(u64, String, u64)> = json["events"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["frame"].as_u64().unwrap(),
                    e["kind"].as_str().unwrap().to_string(),
                    e["index"].as_u64().unwrap(),
                )
            })
            .collect();
        // Contact when the fingers touch (frame 10; the outlines already overlap at 4 px apart,
        // frame 9); IfG1 below threshold on the three still frames after contact; slip when the
        // object has slid more than 6 px (8 px at frame 25); the next frame re-references, so the next
        // slip comes 4 frames (8 px) after that, at frame 30.
        let contact = events
            .iter()
            .find(|e| e.1 == "Contact")
            .expect("a contact event")
            .0;
        assert!((9..=10).contains(&contact), "contact at frame {contact}");
        assert!(
            events.contains(&(contact + 3, "StopClosing".into(), 1)),
            "{events:?}"
        );
        let slips: Vec<u64> = events
            .iter()
            .filter(|e| e.1 == "Slip")
            .map(|e| e.0)
            .collect();
        assert_eq!(slips.first(), Some(&25), "{events:?}");
        assert!(
            slips.len() >= 2 && slips[1] - slips[0] == 5,
            "re-referenced after the first slip: {slips:?}"
        );
        let overlays = std::fs::read_dir(out.path())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .starts_with("overlay-")
            })
            .count();
        assert!(overlays >= 4, "{overlays} overlays");
    }

    #[test]
    fn a_known_hand_motion_orients_the_area_and_a_file_that_misses_a_frame_is_refused() {
        let still = vec![grasp_clip()[12]; 8];
        let frames = folder_of(&still);
        let rows = |out: &std::path::Path| -> Vec<Vec<String>> {
            let csv = std::fs::read_to_string(out.join("collisions.csv")).unwrap();
            let mut lines = csv.lines();
            let header: Vec<&str> = lines.next().unwrap().split(',').collect();
            assert_eq!(
                header,
                super::COLLISION_COLUMNS.split(',').collect::<Vec<_>>()
            );
            lines
                .map(|l| l.split(',').map(str::to_string).collect())
                .collect()
        };
        let col = |name: &str| {
            super::COLLISION_COLUMNS
                .split(',')
                .position(|c| c == name)
                .unwrap()
        };
        // From the segmentation: the hand stands still, so the area lies straight below it.
        let seg = tempfile::tempdir().unwrap();
        let mut a = args(frames.path(), seg.path());
        a.transport_from = None;
        a.collision = true;
        a.overlay_every = 1;
        run(&a).unwrap();
        let by_seg = rows(seg.path());
        assert_eq!(by_seg[0][col("motion_u")], "0");
        assert_eq!(by_seg[0][col("motion_v")], "1");
        assert!(seg.path().join("collision-000002.png").is_file());
        // The robot says the hand moves 5 px right a frame: 10 px between checks, and the area
        // moves right of the hand by ahead_factor × the object's size.
        let motion = tempfile::NamedTempFile::new().unwrap();
        let mut text = String::from("frame,du_px,dv_px\n");
        for k in 0..8 {
            text.push_str(&format!("{k}, 5.0, 0.0\n"));
        }
        std::fs::write(motion.path(), &text).unwrap();
        let known = tempfile::tempdir().unwrap();
        a.out = known.path().to_path_buf();
        a.hand_motion = Some(motion.path().to_path_buf());
        run(&a).unwrap();
        let by_known = rows(known.path());
        assert_eq!(by_known.len(), by_seg.len());
        for (s, k) in by_seg.iter().zip(&by_known) {
            assert_eq!(k[col("motion_u")], "10");
            assert_eq!(k[col("motion_v")], "0");
            let x = |r: &Vec<String>| r[col("area_x")].parse::<i32>().unwrap();
            let y = |r: &Vec<String>| r[col("area_y")].parse::<i32>().unwrap();
            assert!(x(k) > x(s) && y(k) < y(s), "seg {s:?} known {k:?}");
        }
        // A file without a row for frame 5 is refused when frame 5 is read, by name.
        let short = text.replace("5, 5.0, 0.0\n", "");
        std::fs::write(motion.path(), short).unwrap();
        let e = run(&a).unwrap_err().to_string();
        assert!(e.contains("no row for frame 5"), "{e}");
        // A row that is not three numbers is refused with its line.
        std::fs::write(motion.path(), "frame,du_px,dv_px\n0,1,2\n1,left,2\n").unwrap();
        let e = format!("{:#}", run(&a).unwrap_err());
        assert!(e.contains(":3:") && e.contains("frame,du_px,dv_px"), "{e}");
    }

    #[test]
    fn labelled_ranges_are_read_and_summarised_and_a_bad_file_says_what_is_expected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("labels.toml");
        std::fs::write(
            &path,
            "[colours]\nhand_hsv = []\n[[still]]\nfrom = 0\nto = 3\nwhat = \"held\"\n\
             [[carrying]]\nfrom = 4\nto = 9\n",
        )
        .unwrap();
        let labels = super::Labels::read(&path).unwrap();
        let check = |frame: u64, moving: u32, finger: Option<u32>| super::CheckRecord {
            moving_samples: moving,
            finger,
            ..super::CheckRecord::new(frame, &Default::default(), Default::default())
        };
        let checks = [
            check(0, 0, None),
            check(2, 0, None),
            check(4, 300, None),
            check(6, 250, Some(1)),
            check(8, 0, None),
            check(12, 400, None),
        ];
        let lines = labels.summary(&checks);
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(
            lines[0].contains("still")
                && lines[0].contains("2 checks: moving cluster in 0, collision in 0 (held)"),
            "{}",
            lines[0]
        );
        assert!(
            lines[1].contains("carrying")
                && lines[1].contains("3 checks: moving cluster in 2, collision in 1"),
            "{}",
            lines[1]
        );
        std::fs::write(&path, "[[stil]]\nfrom = 0\nto = 3\n").unwrap();
        let e = super::Labels::read(&path).unwrap_err().to_string();
        assert!(e.contains("stil") && e.contains("[[carrying]]"), "{e}");
        std::fs::write(&path, "[[still]]\nfrom = 5\nto = 3\n").unwrap();
        let e = super::Labels::read(&path).unwrap_err().to_string();
        assert!(e.contains("ends before it starts"), "{e}");
    }

    fn clip_folder() -> tempfile::TempDir {
        folder_of(&grasp_clip())
    }

    /// The synthetic pick with the transport a lift: from frame 20 the fingers rise 4 px a
    /// frame and the object with them, sliding down 2 px a frame relative to them from frame 22.
    fn lifted_clip() -> Vec<vision::synthetic::Scene> {
        let mut clip = grasp_clip();
        for (k, scene) in clip.iter_mut().enumerate() {
            let lift = 4 * (k as i32 - CLIP_TRANSPORT_FROM as i32 + 1).max(0);
            scene.left.y -= lift;
            scene.right.y -= lift;
            if let vision::synthetic::Shape::Rect(r) = &mut scene.object {
                r.y -= lift;
            }
        }
        clip
    }

    fn folder_of(clip: &[vision::synthetic::Scene]) -> tempfile::TempDir {
        let frames = tempfile::tempdir().unwrap();
        for (k, scene) in clip.iter().enumerate() {
            let pixels = scene.to_vec();
            let m = Mat::new_rows_cols_with_bytes::<Vec3b>(480, 640, &pixels).unwrap();
            assert!(
                imgcodecs::imwrite(frames.path().join(format!("f{k}.png")), &m, &Vector::new())
                    .unwrap()
            );
        }
        frames
    }

    fn report(out: &std::path::Path) -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(out.join("frames.json")).unwrap()).unwrap()
    }

    #[test]
    fn raw_indexes_keep_the_first_reference_and_the_transport_is_found_without_a_flag() {
        // Unpadded names (f9, f10): natural order is the clip's order.
        let frames = folder_of(&lifted_clip());
        let out = tempfile::tempdir().unwrap();
        let mut a = args(frames.path(), out.path());
        a.transport_from = None;
        run(&a).unwrap();
        let json = report(out.path());
        let found = json["transport_from"].as_u64().expect("a transport found");
        let given = CLIP_TRANSPORT_FROM as u64;
        assert!(
            (given..=given + u64::from(super::TOGETHER_FRAMES) + 1).contains(&found),
            "transport found at {found}, the clip's starts at {given}"
        );
        // Raw against the first reference: equal to the re-referenced index up to the first
        // slip, larger after it (the object went on sliding from the first reference).
        let rows = json["frames"].as_array().unwrap();
        let first_slip = json["events"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["kind"] == "Slip")
            .and_then(|e| e["frame"].as_u64())
            .expect("a slip");
        let f = |k: u64, key: &str| rows[k as usize][key].as_f64().unwrap();
        for k in found..=first_slip {
            assert!(
                (f(k, "l_diff_raw_px") - f(k, "l_diff_px")).abs() < 1e-3,
                "frame {k}"
            );
        }
        let last = rows.len() as u64 - 1;
        assert!(
            f(last, "l_diff_raw_px") > f(last, "l_diff_px") + 4.0,
            "raw {} against re-referenced {}",
            f(last, "l_diff_raw_px"),
            f(last, "l_diff_px")
        );
        let csv = std::fs::read_to_string(out.path().join("frames.csv")).unwrap();
        assert!(
            csv.lines()
                .next()
                .unwrap()
                .contains(",l_diff_raw_px,h_diff_raw_px,")
        );
    }

    #[test]
    fn a_frame_range_and_a_glob_choose_what_is_read() {
        let frames = clip_folder();
        // A second camera's frames in the same folder: the glob leaves them out.
        let other =
            Mat::new_rows_cols_with_default(480, 640, vision::opencv::core::CV_8UC3, 0.into())
                .unwrap();
        for k in 0..5 {
            let path = frames.path().join(format!("side{k}.png"));
            assert!(imgcodecs::imwrite(&path, &other, &Vector::new()).unwrap());
        }
        let out = tempfile::tempdir().unwrap();
        let mut a = args(frames.path(), out.path());
        a.glob = Some("f*.png".into());
        a.from = 5;
        a.to = Some(14);
        run(&a).unwrap();
        let json = report(out.path());
        let idx: Vec<u64> = json["frames"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["frame"].as_u64().unwrap())
            .collect();
        assert_eq!(idx, (5..=14).collect::<Vec<_>>());
        // Contact in the clip is at frame 9 or 10: found at the same input index.
        let contact = json["events"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["kind"] == "Contact")
            .and_then(|e| e["frame"].as_u64())
            .expect("contact within 5–14");
        assert!((9..=10).contains(&contact), "contact at {contact}");
        a.glob = Some("none*".into());
        let e = run(&a).unwrap_err().to_string();
        assert!(e.contains("matches --glob"), "{e}");
    }

    #[test]
    fn the_collision_watch_checks_a_still_clip_and_finds_no_collision() {
        // The touching frame of the synthetic pick, eight times: the flow is zero everywhere,
        // one cluster, nothing moves into the area ahead of the hand.
        let still = vec![grasp_clip()[12]; 8];
        let frames = folder_of(&still);
        let out = tempfile::tempdir().unwrap();
        let mut a = args(frames.path(), out.path());
        a.transport_from = None;
        a.collision = true;
        run(&a).unwrap();
        let csv = std::fs::read_to_string(out.path().join("collisions.csv")).unwrap();
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some(super::COLLISION_COLUMNS));
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        // collision_every = 2: frames 0, 2, 4, 6 are checked, the first has nothing to compare.
        assert_eq!(rows.len(), 3, "{csv}");
        for r in &rows {
            assert_eq!(r[9], "", "a collision on a still clip: {r:?}");
            assert_eq!(r[1], "1", "one cluster: {r:?}");
        }
        let json = report(out.path());
        assert!(
            json["events"]
                .as_array()
                .unwrap()
                .iter()
                .all(|e| e["kind"] != "Collision")
        );
    }

    #[test]
    fn an_unknown_parameter_flag_names_the_known_ones() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = args(dir.path(), dir.path());
        a.set = vec!["contact_pixels=3".into()];
        let e = super::params(&a).unwrap_err().to_string();
        assert!(
            e.contains("contact_pixels") && e.contains("contact_overlap_px"),
            "{e}"
        );
        a.set = vec!["ifg1_frames=\"three\"".into()];
        let e = super::params(&a).unwrap_err().to_string();
        assert!(e.contains("ifg1_frames"), "{e}");
    }
}
