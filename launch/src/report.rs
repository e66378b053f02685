//! `deftgrip report RUN`: the PNG plots of a run folder (forces, β and F_G, IfG1–IfG4, phases,
//! latency histograms) and `report.md`, a markdown summary of the picks, the slip regulator,
//! the latencies against their budgets, the processes and the faults.
//!
//! It reads what `deftgrip run` leaves in the folder: `series.json` (the observer's time series,
//! [`RunSeries`]), `picks.json` (one row per pick) and the supervisor's `summary.json`. The
//! plots are drawn by [`figures`], which `deftgrip run` also calls when it writes the folder.
//!
//! The forces, slip and index plots shade each pick, from its first approach to its release
//! (the observer's own rule, read back from the phase series), with its food's name and its
//! outcome from `picks.json`; they mark the slip reads (β > 0 of the regulator; vision's slip
//! and rotation events), the corrections (slip-caused grip raises, when the actuator applied
//! them) and, from the world's ground truth in the run's recording (`world/truth`), the instant
//! each object was damaged or dropped. The recording's clock is put on the series' by its
//! phase events, which both hold with the same publish stamps. Without a recording the plots
//! still name each pick's damage or drop, without its instant.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::style::RGBColor;
use recording::read;
use serde::Deserialize;
use shm_types::{Phase, PhaseEvent, VisionEvent, VisionEventKind, WorldTruth, service};

use crate::job::{Line, PickRow, RunSeries};
use crate::plot::{self, Band, Histogram, MarkStyle, Marks, Panel, Series, Tint};

/// Phase codes, as the phases plot's caption lists them.
const PHASES_TITLE: &str = "phases (1 idle, 2 approach, 3 close, 4 grasp, 5 probe, 6 transport, 7 place, 8 release, 9 correct, 10 failed, 11 safe hold)";

fn series(label: &str, line: &Line) -> Series {
    Series {
        label: label.into(),
        points: line.points(),
    }
}

fn scaled(label: &str, line: &Line, k: f64) -> Series {
    Series {
        label: label.into(),
        points: line.points().into_iter().map(|(t, v)| (t, v * k)).collect(),
    }
}

/// The picks of a run and the events the plots mark, on the series' time axis (seconds since
/// the observer started).
#[derive(Debug, Clone, Default)]
pub struct Marked {
    /// One band per pick.
    pub bands: Vec<Band>,
    /// Regulator states with β > 0.
    pub slip_reads: Vec<f64>,
    /// Vision's slip and rotation events (from the recording).
    pub vision_slips: Vec<f64>,
    /// Slip-caused grip raises, when the actuator applied them.
    pub corrections: Vec<f64>,
    /// The instants an object was damaged or crushed (world truth, from the recording).
    pub damage: Vec<f64>,
    /// The instants an object fell out of the hand (world truth, from the recording).
    pub drops: Vec<f64>,
    /// `true` when the recording's world truth was read (so that a pick without a mark had no
    /// damage or drop).
    pub truth_read: bool,
}

/// The picks' spans from the phase series, by the observer's rule ([`crate::job`]): a pick
/// opens at an approach that does not follow a correction and closes at Idle or Failed.
/// Returns `(start, end, closed)`; a pick still open at the end of the series ends with it.
fn pick_spans(s: &RunSeries) -> Vec<(f64, f64, bool)> {
    let mut spans = Vec::new();
    let mut open: Option<f64> = None;
    let points = s.phase.points();
    for pair in points.chunks_exact(2) {
        let (t, from, to) = (pair[1].0, pair[0].1 as u32, pair[1].1 as u32);
        let (Ok(from), Ok(to)) = (Phase::try_from(from), Phase::try_from(to)) else {
            continue;
        };
        match to {
            Phase::Approach if from != Phase::Correct || open.is_none() => {
                if let Some(start) = open {
                    spans.push((start, t, false));
                }
                open = Some(t);
            }
            Phase::Idle | Phase::Failed => {
                if let Some(start) = open.take() {
                    spans.push((start, t, true));
                }
            }
            _ => {}
        }
    }
    if let Some(start) = open {
        let end = points.last().map_or(start, |p| p.0).max(start);
        let end = [
            &s.truth_force_n,
            &s.commanded_force_n,
            &s.actuator_force_n,
            &s.beta,
        ]
        .iter()
        .filter_map(|l| l.t_s.last())
        .fold(end, |e, &t| e.max(f64::from(t)));
        spans.push((start, end, false));
    }
    spans
}

/// The bands of the picks: their spans, named and tinted from `picks.json` (the k-th closed
/// span is the k-th row).
fn bands(s: &RunSeries, picks: &[PickRow]) -> Vec<Band> {
    let mut rows = picks.iter();
    pick_spans(s)
        .into_iter()
        .enumerate()
        .map(|(i, (x0, x1, closed))| {
            let row = if closed { rows.next() } else { None };
            let Some(p) = row else {
                return Band {
                    x0,
                    x1,
                    label: format!("pick {}", i + 1),
                    note: if closed { "no row" } else { "unfinished" }.into(),
                    tint: Tint::Unfinished,
                };
            };
            let mut note = vec![if p.unholdable {
                "put back".to_string()
            } else if p.success {
                "placed".to_string()
            } else if p.outcome == Phase::Release.name() {
                "not placed".to_string()
            } else {
                format!("not placed, ended in {}", p.outcome.to_lowercase())
            }];
            if p.damaged {
                note.push("damaged".into());
            }
            if p.dropped {
                note.push("dropped".into());
            }
            Band {
                x0,
                x1,
                label: p.object.clone(),
                note: note.join(", "),
                tint: if p.damaged {
                    Tint::Damaged
                } else if p.success {
                    Tint::Success
                } else {
                    Tint::Failure
                },
            }
        })
        .collect()
}

/// The offset (seconds) from the recording's clock to the series': the one that puts the
/// most recorded phase events (`(from, to, publish_ns)`) within 2 ms of a transition of the
/// series with the same phases; `None` when fewer than half of them fit.
fn clock_offset(series: &[(u32, u32, f64)], recorded: &[(u32, u32, u64)]) -> Option<f64> {
    let &(f0, t0, x0) = series.first()?;
    let mut best: Option<(usize, f64)> = None;
    for &(_, _, ns) in recorded.iter().filter(|r| r.0 == f0 && r.1 == t0) {
        let offset = ns as f64 * 1e-9 - x0;
        let fits = series
            .iter()
            .filter(|&&(f, t, x)| {
                recorded
                    .iter()
                    .any(|r| r.0 == f && r.1 == t && (r.2 as f64 * 1e-9 - offset - x).abs() < 2e-3)
            })
            .count();
        if best.is_none_or(|(n, _)| fits > n) {
            best = Some((fits, offset));
        }
    }
    best.filter(|&(n, _)| 2 * n >= series.len().min(recorded.len()))
        .map(|(_, o)| o)
}

/// What the recordings of a run add, on the series' clock.
struct Recorded {
    /// Vision's slip and rotation events.
    vision: Vec<f64>,
    /// Damage (world truth).
    damage: Vec<f64>,
    /// Drops (world truth).
    drops: Vec<f64>,
    /// The recording has the world truth.
    truth: bool,
}

/// What the recordings in `run` add: vision's slip events and the world truth's damage and
/// drops, on the series' clock. `None` without a recording, or when its clock cannot be put
/// on the series' (no phase events in common).
fn recorded_events(run: &Path, s: &RunSeries) -> Option<Recorded> {
    let files = read::expand(&[run.to_path_buf()]).ok()?;
    if files.is_empty() {
        return None;
    }
    let mut phases: Vec<(u32, u32, u64)> = Vec::new();
    let mut vision_ns: Vec<u64> = Vec::new();
    let mut damage_ns: Vec<u64> = Vec::new();
    let mut drop_ns: Vec<u64> = Vec::new();
    let mut last: Option<(u32, u32)> = None;
    let mut truth = false;
    for f in &files {
        let read = read::read_file(f, |m| -> Result<(), read::ReadError> {
            if m.topic == service::WORLD_TRUTH.name {
                let t: WorldTruth = read::decode(m)?;
                truth = true;
                // Flags hold from the instant they rise until the next object is presented.
                let before = match last {
                    Some((id, flags)) if id == t.object_id => flags,
                    _ => 0,
                };
                let rose = t.flags & !before;
                if rose & (WorldTruth::DAMAGED | WorldTruth::CRUSHED) != 0 {
                    damage_ns.push(t.stamp.publish_ns);
                }
                if rose & WorldTruth::DROPPED != 0 {
                    drop_ns.push(t.stamp.publish_ns);
                }
                last = Some((t.object_id, t.flags));
            } else if m.topic == service::PHASE.name {
                let p: PhaseEvent = read::decode(m)?;
                phases.push((p.from, p.to, p.stamp.publish_ns));
            } else if m.topic == service::VISION_EVENT.name {
                let e: VisionEvent = read::decode(m)?;
                if matches!(
                    VisionEventKind::try_from(e.kind),
                    Ok(VisionEventKind::Slip | VisionEventKind::Rotation)
                ) {
                    vision_ns.push(e.stamp.publish_ns);
                }
            }
            Ok(())
        });
        match read {
            Ok(Ok(_)) => {}
            Ok(Err(e)) | Err(e) => {
                eprintln!("{}: not marked on the plots: {e}", f.display());
                return None;
            }
        }
    }
    let points = s.phase.points();
    let transitions: Vec<(u32, u32, f64)> = points
        .chunks_exact(2)
        .map(|p| (p[0].1 as u32, p[1].1 as u32, p[1].0))
        .collect();
    let offset = clock_offset(&transitions, &phases)?;
    let on_series = |v: Vec<u64>| v.into_iter().map(|ns| ns as f64 * 1e-9 - offset).collect();
    Some(Recorded {
        vision: on_series(vision_ns),
        damage: on_series(damage_ns),
        drops: on_series(drop_ns),
        truth,
    })
}

/// The picks and events of the run folder `run` on the series' time axis.
pub fn marked(run: &Path, s: &RunSeries) -> Marked {
    let picks: Vec<PickRow> = std::fs::read_to_string(run.join("picks.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default();
    let mut m = Marked {
        bands: bands(s, &picks),
        slip_reads: s
            .beta
            .points()
            .into_iter()
            .filter(|&(_, b)| b > 0.0)
            .map(|(t, _)| t)
            .collect(),
        corrections: s
            .slip_to_applied_ms
            .t_s
            .iter()
            .map(|&t| f64::from(t))
            .collect(),
        ..Marked::default()
    };
    if let Some(r) = recorded_events(run, s) {
        m.truth_read = r.truth;
        m.vision_slips = r.vision;
        m.damage = r.damage;
        m.drops = r.drops;
    }
    m
}

/// A y range that shows the bulk of `values`: their 1st to 99th percentile, padded by a
/// tenth (the indexes divide by areas that vanish when the hand opens, and a few values of
/// 10⁴ would flatten the rest); and how many values lie beyond it.
fn robust_range(values: &[f32]) -> ((f64, f64), usize) {
    let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return ((0.0, 1.0), 0);
    }
    v.sort_by(f32::total_cmp);
    let at = |q: f64| f64::from(v[((v.len() - 1) as f64 * q).round() as usize]);
    let (lo, hi) = (at(0.01), at(0.99));
    let pad = 0.1 * (hi - lo).max(1e-3);
    let (lo, hi) = (lo - pad, hi + pad);
    let beyond = v
        .iter()
        .filter(|&&x| f64::from(x) < lo || f64::from(x) > hi)
        .count();
    ((lo, hi), beyond)
}

/// A y range for a series that is zero but for spikes (β): up to 1.2 × the 99th percentile
/// of its positive values, when a larger spike would flatten the others; and how many values
/// lie above it. `None` when every spike fits.
fn spike_range(values: &[f32]) -> (Option<(f64, f64)>, usize) {
    let mut v: Vec<f32> = values
        .iter()
        .copied()
        .filter(|x| x.is_finite() && *x > 0.0)
        .collect();
    if v.len() < 10 {
        return (None, 0);
    }
    v.sort_by(f32::total_cmp);
    let rank = ((0.99 * v.len() as f64).ceil() as usize).clamp(1, v.len());
    let top = 1.2 * f64::from(v[rank - 1]);
    let max = f64::from(v[v.len() - 1]);
    if max <= 1.5 * top {
        return (None, 0);
    }
    let above = v.iter().filter(|&&x| f64::from(x) > top).count();
    (Some((-0.05 * top, top)), above)
}

/// The value of `line` at `t`: its last point at or before `t` (a step), or its first.
fn value_at(line: &Line, t: f64) -> f64 {
    let i = line.t_s.partition_point(|&x| f64::from(x) <= t);
    line.v
        .get(i.saturating_sub(1))
        .map_or(0.0, |&v| f64::from(v))
}

const SLIP_READ: RGBColor = RGBColor(240, 120, 0);
const VISION_SLIP: RGBColor = RGBColor(110, 50, 230);
const CORRECTION: RGBColor = RGBColor(0, 120, 120);
const DAMAGE: RGBColor = RGBColor(230, 0, 160);
const DROP: RGBColor = RGBColor(20, 20, 20);

impl Marked {
    /// The slip reads as tick rows under a panel's top.
    fn slip_ticks(&self) -> Vec<Marks> {
        let mut out = vec![Marks {
            label: "slip read: β > 0 (tactile)".into(),
            style: MarkStyle::Tick { row: 0 },
            color: SLIP_READ,
            points: self.slip_reads.iter().map(|&t| (t, 0.0)).collect(),
        }];
        if !self.vision_slips.is_empty() {
            out.push(Marks {
                label: "slip read: vision slip/rotation".into(),
                style: MarkStyle::Tick { row: 1 },
                color: VISION_SLIP,
                points: self.vision_slips.iter().map(|&t| (t, 0.0)).collect(),
            });
        }
        out
    }

    /// The corrections as triangles on `line` (scaled by `k`), at the instant the actuator
    /// applied them.
    fn corrections_on(&self, line: &Line, k: f64) -> Marks {
        Marks {
            label: "correction: grip raised on a slip".into(),
            style: MarkStyle::Triangle,
            color: CORRECTION,
            points: self
                .corrections
                .iter()
                .map(|&t| (t, value_at(line, t) * k))
                .collect(),
        }
    }

    /// Damage and drops (world truth) as vertical rules.
    fn truth_rules(&self) -> Vec<Marks> {
        let mut out = Vec::new();
        if self.truth_read {
            out.push(Marks {
                label: "damaged (world truth)".into(),
                style: MarkStyle::Rule,
                color: DAMAGE,
                points: self.damage.iter().map(|&t| (t, 0.0)).collect(),
            });
        }
        if self.truth_read {
            out.push(Marks {
                label: "dropped (world truth)".into(),
                style: MarkStyle::Rule,
                color: DROP,
                points: self.drops.iter().map(|&t| (t, 0.0)).collect(),
            });
        }
        out
    }
}

/// Draws the run's plots into `dir`; returns the files written. `forces.png` and `phases.png`
/// always; `slip.png` when the slip regulator ran, `indexes.png` when vision ran,
/// `latency.png` when a latency was measured. The picks and events come from `dir` itself
/// ([`figures_of`]).
pub fn figures(dir: &Path, s: &RunSeries) -> Result<Vec<PathBuf>> {
    figures_of(dir, dir, s)
}

/// Draws the plots of the run folder `run` (its series `s`, its `picks.json` and recording)
/// into `dir`; returns the files written.
pub fn figures_of(run: &Path, dir: &Path, s: &RunSeries) -> Result<Vec<PathBuf>> {
    let x = "time since start (s)";
    let mut written = Vec::new();
    let marked = marked(run, s);
    let path = dir.join("forces.png");
    let mut marks = marked.slip_ticks();
    marks.push(marked.corrections_on(&s.commanded_force_n, 1.0));
    marks.extend(marked.truth_rules());
    plot::stacked_picks(
        &path,
        "grip force per pick",
        x,
        &[Panel {
            y_label: "total grip force (N)".into(),
            // The world's truth last, on top of the others.
            series: vec![
                series("commanded", &s.commanded_force_n),
                series("actuator estimate", &s.actuator_force_n),
                scaled("slip regulator F_G (both fingers)", &s.f_g_n, 2.0),
                series("world truth (both fingers)", &s.truth_force_n),
            ],
            marks,
            y_range: None,
        }],
        &marked.bands,
    )?;
    written.push(path);
    if !s.beta.is_empty() {
        let path = dir.join("slip.png");
        let mut top = marked.slip_ticks();
        top.extend(marked.truth_rules());
        let mut bottom = vec![marked.corrections_on(&s.f_g_n, 1.0)];
        bottom.extend(marked.truth_rules());
        plot::stacked_picks(
            &path,
            "slip regulator (paper 001): β and F_G = F_des + α Σβ, per pick",
            x,
            &[
                {
                    let (y_range, clipped) = spike_range(&s.beta.v);
                    Panel {
                        y_label: "β = ‖F‖∞ above H".into(),
                        series: vec![Series {
                            label: if clipped > 0 {
                                format!("β ({clipped} of {} clipped)", s.beta.v.len())
                            } else {
                                "β".into()
                            },
                            points: s.beta.points(),
                        }],
                        marks: top,
                        y_range,
                    }
                },
                Panel {
                    y_label: "force per finger (N)".into(),
                    series: vec![series("F_G", &s.f_g_n), series("F_des", &s.f_des_n)],
                    marks: bottom,
                    y_range: None,
                },
            ],
            &marked.bands,
        )?;
        written.push(path);
    }
    if s.ifg.iter().any(|l| !l.is_empty()) {
        let path = dir.join("indexes.png");
        let panels: Vec<Panel> = s
            .ifg
            .iter()
            .enumerate()
            .map(|(k, line)| {
                let (range, beyond) = robust_range(&line.v);
                let mut marks = if k == 0 {
                    marked.slip_ticks()
                } else {
                    Vec::new()
                };
                marks.extend(marked.truth_rules());
                let label = if beyond > 0 {
                    format!("IfG{} ({beyond} of {} clipped)", k + 1, line.v.len())
                } else {
                    format!("IfG{}", k + 1)
                };
                Panel {
                    y_label: format!("IfG{}", k + 1),
                    series: vec![Series {
                        label,
                        points: line.points(),
                    }],
                    marks,
                    y_range: Some(range),
                }
            })
            .collect();
        plot::stacked_picks(
            &path,
            "indexes for grasping (paper 000), per pick",
            x,
            &panels,
            &marked.bands,
        )?;
        written.push(path);
    }
    let path = dir.join("phases.png");
    plot::stacked_picks(
        &path,
        PHASES_TITLE,
        x,
        &[Panel {
            y_label: "phase code".into(),
            series: vec![series("phase", &s.phase)],
            ..Panel::default()
        }],
        &marked.bands,
    )?;
    written.push(path);
    let mut panels: Vec<Histogram> = s
        .chains
        .iter()
        .filter(|c| !c.latency_ms.is_empty())
        .map(|c| Histogram {
            title: format!("chain \"{}\"", c.name),
            values: c.latency_ms.v.iter().map(|&v| f64::from(v)).collect(),
            budget: Some(f64::from(c.budget_ms)),
        })
        .collect();
    if !s.slip_to_applied_ms.is_empty() {
        panels.push(Histogram {
            title: "corrective grip commands: slip capture → actuator applied".into(),
            values: s
                .slip_to_applied_ms
                .v
                .iter()
                .map(|&v| f64::from(v))
                .collect(),
            budget: None,
        });
    }
    if !panels.is_empty() {
        let path = dir.join("latency.png");
        plot::histograms(&path, "latency from the stamps", "latency (ms)", &panels)?;
        written.push(path);
    }
    Ok(written)
}

/// `deftgrip report` options.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run folder written by `deftgrip run` (series.json, picks.json, summary.json).
    pub run: PathBuf,
    /// Folder for the plots and report.md (default: the run folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `deftgrip report`: writes the plots and report.md and lists them.
pub fn command(args: &ReportArgs) -> Result<()> {
    let written = run(&args.run, args.out.as_deref())?;
    for w in written {
        println!("{}", w.display());
    }
    Ok(())
}

/// The parts of the supervisor's `summary.json` the report shows.
#[derive(Debug, Deserialize)]
struct Summary {
    graph: String,
    started: String,
    duration_s: f64,
    stop_reason: String,
    #[serde(default)]
    exit_code: Option<i32>,
    #[serde(default)]
    processes: Vec<ProcessRow>,
    #[serde(default)]
    chains: Vec<LatencyRow>,
    #[serde(default)]
    faults: Vec<FaultRow>,
    #[serde(default)]
    restarts: u32,
    #[serde(default)]
    violations: u64,
    #[serde(default)]
    orders: u64,
}

#[derive(Debug, Deserialize)]
struct ProcessRow {
    name: String,
    kind: String,
    state: String,
    restarts: u32,
    #[serde(default)]
    deadline_misses: u64,
    #[serde(default)]
    lateness_max_us: f64,
}

#[derive(Debug, Deserialize)]
struct LatencyRow {
    name: String,
    count: u64,
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
    #[serde(default)]
    budget_us: Option<f64>,
    misses: u64,
}

#[derive(Debug, Deserialize)]
struct FaultRow {
    what: String,
    #[serde(default)]
    process: Option<String>,
    #[serde(default)]
    detail: String,
    #[serde(default)]
    reaction: String,
}

fn read<T: serde::de::DeserializeOwned>(dir: &Path, file: &str, how: &str) -> Result<T> {
    let path = dir.join(file);
    if !path.is_file() {
        bail!("{} has no {file}: {how}", dir.display());
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a valid {file}", path.display()))
}

/// Nearest-rank percentile of sorted values.
fn percentile(sorted: &[f32], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    f64::from(sorted[rank - 1])
}

/// n, p50, p99, max of a series' values, with the count above `budget`.
fn stats(values: &[f32], budget: Option<f32>) -> (usize, f64, f64, f64, usize) {
    let mut v = values.to_vec();
    v.sort_by(f32::total_cmp);
    let over = budget.map_or(0, |b| v.iter().filter(|&&x| x > b).count());
    (
        v.len(),
        percentile(&v, 0.5),
        percentile(&v, 0.99),
        v.last().map_or(0.0, |&m| f64::from(m)),
        over,
    )
}

/// Writes the plots and `report.md` of the run folder `run` into `out` (default: `run`);
/// returns the files written.
pub fn run(run: &Path, out: Option<&Path>) -> Result<Vec<PathBuf>> {
    if !run.is_dir() {
        bail!(
            "run folder {} does not exist (deftgrip run writes one under runs/, or where --run-dir says)",
            run.display()
        );
    }
    let again = "write one with `deftgrip run --run-dir DIR` (runs made before `deftgrip run` kept \
                 time series have no series.json and cannot be reported)";
    let s: RunSeries = read(run, RunSeries::FILE, again)?;
    if s.version != RunSeries::VERSION {
        bail!(
            "{}/{} has format version {}, this deftgrip reads version {}; {again}",
            run.display(),
            RunSeries::FILE,
            s.version,
            RunSeries::VERSION
        );
    }
    let picks: Vec<PickRow> = read(run, "picks.json", again)?;
    let summary: Summary = read(
        run,
        "summary.json",
        "the supervisor writes it when the graph stops (a supervisor that was killed leaves none); \
         run the graph again with `deftgrip run --run-dir DIR`",
    )?;
    let out = out.unwrap_or(run);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut written = figures_of(run, out, &s)?;
    let md = markdown(run, &s, &picks, &summary, &written);
    let path = out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
    written.push(path);
    Ok(written)
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "no" }
}

fn markdown(
    run: &Path,
    s: &RunSeries,
    picks: &[PickRow],
    summary: &Summary,
    figures: &[PathBuf],
) -> String {
    let mut m = String::new();
    let _ = writeln!(
        m,
        "# Run report — graph \"{}\"\n\nRun folder `{}`: started {}, ran {:.1} s, stopped: {} (exit {}). \
         `deftgrip report {}` regenerates this page and its plots.\n",
        summary.graph,
        run.display(),
        summary.started,
        summary.duration_s,
        summary.stop_reason,
        summary
            .exit_code
            .map_or_else(|| "–".to_string(), |c| c.to_string()),
        run.display()
    );
    let ok = picks.iter().filter(|p| p.success && !p.damaged).count();
    let damaged = picks.iter().filter(|p| p.damaged).count();
    let _ = writeln!(
        m,
        "## Picks\n\n{ok} of {} picks succeeded without damage; {damaged} damaged. Judged from the \
         simulated cell's ground truth; slip → applied is the capture stamp of the sample behind a \
         corrective grip command → the actuator applied it.\n",
        picks.len()
    );
    m.push_str("| object | success | damaged | peak force N | slips corrected | slip→applied p50 ms | p99 ms | budget misses | outcome | s |\n|---|---|---|---:|---:|---:|---:|---:|---|---:|\n");
    for p in picks {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {:.2} | {} | {:.1} | {:.1} | {} | {} | {:.1} |",
            p.object,
            yes(p.success),
            yes(p.damaged),
            p.peak_force_n,
            p.slips_corrected,
            p.slip_to_applied_p50_ms,
            p.slip_to_applied_p99_ms,
            p.budget_misses,
            p.outcome,
            p.duration_s
        );
    }

    let peak = |l: &Line| l.v.iter().copied().fold(0.0f32, f32::max);
    let slips = s.beta.v.iter().filter(|&&b| b > 0.0).count();
    let _ = writeln!(
        m,
        "\n## Forces and the slip regulator\n\n| quantity | value |\n|---|---:|\n\
         | peak grip force, world truth (both fingers) | {:.2} N |\n\
         | peak commanded grip force | {:.2} N |\n\
         | peak F_G of the regulator (per finger) | {:.2} N |\n\
         | regulator states (one per tactile sample) | {} |\n\
         | states with β > 0 (slip seen) | {slips} |\n\
         | corrective grip commands applied | {} |",
        peak(&s.truth_force_n),
        peak(&s.commanded_force_n),
        peak(&s.f_g_n),
        s.beta.v.len(),
        s.slip_to_applied_ms.v.len()
    );

    m.push_str("\n## Latency against the budgets\n\nFrom the stamps of every message the run observer read (`series.json`), beside the supervisor's own measurement of the same chains (`summary.json`, which reads every message).\n\n");
    m.push_str("| chain | n | p50 ms | p99 ms | max ms | budget ms | over budget | supervisor: n | p50 ms | p99 ms | max ms | misses |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for c in &s.chains {
        let (n, p50, p99, max, over) = stats(&c.latency_ms.v, Some(c.budget_ms));
        let sup = summary.chains.iter().find(|r| r.name == c.name);
        let sup_cols = sup.map_or_else(
            || "– | – | – | – | –".to_string(),
            |r| {
                format!(
                    "{} | {:.2} | {:.2} | {:.2} | {}",
                    r.count,
                    r.p50_us / 1e3,
                    r.p99_us / 1e3,
                    r.max_us / 1e3,
                    r.misses
                )
            },
        );
        let _ = writeln!(
            m,
            "| {} | {n} | {p50:.2} | {p99:.2} | {max:.2} | {:.1} | {over} | {sup_cols} |",
            c.name, c.budget_ms
        );
    }
    for r in &summary.chains {
        if !s.chains.iter().any(|c| c.name == r.name) {
            let _ = writeln!(
                m,
                "| {} | – | – | – | – | {} | – | {} | {:.2} | {:.2} | {:.2} | {} |",
                r.name,
                r.budget_us
                    .map_or("–".into(), |b| format!("{:.1}", b / 1e3)),
                r.count,
                r.p50_us / 1e3,
                r.p99_us / 1e3,
                r.max_us / 1e3,
                r.misses
            );
        }
    }
    let (n, p50, p99, max, _) = stats(&s.slip_to_applied_ms.v, None);
    let _ = writeln!(
        m,
        "| corrective commands: slip capture → applied | {n} | {p50:.2} | {p99:.2} | {max:.2} | – | – | – | – | – | – | – |"
    );

    let _ = writeln!(
        m,
        "\n## Processes\n\nrestarts {}, budget violations published {}, safe-state orders {}.\n\n\
         | process | kind | state at the end | restarts | deadline misses | lateness max ms |\n|---|---|---|---:|---:|---:|",
        summary.restarts, summary.violations, summary.orders
    );
    for p in &summary.processes {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {:.2} |",
            p.name,
            p.kind,
            p.state,
            p.restarts,
            p.deadline_misses,
            p.lateness_max_us / 1e3
        );
    }

    let _ = writeln!(m, "\n## Faults\n");
    if summary.faults.is_empty() {
        m.push_str("None.\n");
    } else {
        let mut kinds: Vec<(String, usize)> = Vec::new();
        for f in &summary.faults {
            let key = format!("{} {}", f.what, f.process.as_deref().unwrap_or("–"));
            match kinds.iter_mut().find(|(k, _)| *k == key) {
                Some((_, n)) => *n += 1,
                None => kinds.push((key, 1)),
            }
        }
        let _ = writeln!(
            m,
            "{} faults ({}); the first of each kind:\n\n| what | process | detail | reaction |\n|---|---|---|---|",
            summary.faults.len(),
            kinds
                .iter()
                .map(|(k, n)| format!("{n}× {k}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        for (key, _) in &kinds {
            if let Some(f) = summary
                .faults
                .iter()
                .find(|f| format!("{} {}", f.what, f.process.as_deref().unwrap_or("–")) == *key)
            {
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} |",
                    f.what,
                    f.process.as_deref().unwrap_or("–"),
                    f.detail.replace('|', "/"),
                    f.reaction
                );
            }
        }
    }

    m.push_str("\n## Plots\n\n");
    for f in figures {
        if let Some(name) = f.file_name().map(|n| n.to_string_lossy().to_string()) {
            let _ = writeln!(m, "![{name}]({name})\n");
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::ChainSeries;

    fn line(points: &[(f32, f32)]) -> Line {
        Line {
            t_s: points.iter().map(|p| p.0).collect(),
            v: points.iter().map(|p| p.1).collect(),
        }
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        // 1..=100: p50 is the 50th value, p99 the 99th, max the 100th; 10 values above 90.
        let v: Vec<f32> = (1..=100).map(|i| i as f32).collect();
        assert_eq!(stats(&v, Some(90.0)), (100, 50.0, 99.0, 100.0, 10));
        assert_eq!(stats(&[], None), (0, 0.0, 0.0, 0.0, 0));
    }

    #[test]
    fn a_folder_without_series_says_what_is_missing_and_how_to_make_it() {
        let dir = tempfile::tempdir().unwrap();
        let e = run(dir.path(), None).unwrap_err().to_string();
        assert!(e.contains("has no series.json"), "{e}");
        assert!(e.contains("deftgrip run --run-dir"), "{e}");
        let e = run(&dir.path().join("nope"), None).unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
    }

    #[test]
    fn a_synthetic_run_gets_its_plots_and_the_numbers_in_report_md() {
        let dir = tempfile::tempdir().unwrap();
        let chain: Vec<(f32, f32)> = (1..=100).map(|i| (i as f32 * 0.1, i as f32)).collect();
        let s = RunSeries {
            version: RunSeries::VERSION,
            graph: "synthetic".into(),
            truth_force_n: line(&[(0.0, 0.0), (1.0, 3.5), (2.0, 1.0)]),
            commanded_force_n: line(&[(0.0, 1.0), (2.0, 4.25)]),
            actuator_force_n: line(&[(0.0, 0.5), (2.0, 4.0)]),
            beta: line(&[(0.0, 0.0), (0.5, 2.0), (1.0, 0.0), (1.5, 3.0)]),
            f_g_n: line(&[(0.0, 1.0), (1.5, 2.75)]),
            f_des_n: line(&[(0.0, 1.0), (1.5, 1.0)]),
            ifg: [
                line(&[(0.0, 0.1), (1.0, 0.9)]),
                line(&[(0.0, 0.2), (1.0, 0.8)]),
                line(&[(0.0, 0.3), (1.0, 0.7)]),
                line(&[(0.0, 0.4), (1.0, 0.6)]),
            ],
            phase: line(&[(0.0, 1.0), (0.0, 2.0), (1.0, 2.0), (1.0, 3.0)]),
            slip_to_applied_ms: line(&[(0.6, 0.25), (1.6, 0.75)]),
            chains: vec![ChainSeries {
                name: "slip response".into(),
                budget_ms: 90.0,
                latency_ms: line(&chain),
            }],
        };
        std::fs::write(
            dir.path().join(RunSeries::FILE),
            serde_json::to_string(&s).unwrap(),
        )
        .unwrap();
        std::fs::write(
            dir.path().join("picks.json"),
            r#"[{"object":"tofu_a","success":true,"damaged":false,"peak_force_n":3.5,
                "slips_corrected":2,"latency_samples":2,"slip_to_applied_p50_ms":0.25,
                "slip_to_applied_p99_ms":0.75,"budget_misses":0,"outcome":"Release","duration_s":2.0}]"#,
        )
        .unwrap();
        std::fs::write(
            dir.path().join("summary.json"),
            r#"{"graph":"synthetic","prefix":"x","started":"2026-12-14T00:00:00.000Z",
                "duration_s":2.5,"stop_reason":"the job is done","exit_code":0,
                "processes":[{"name":"slip","kind":"slip","state":"exited 0","restarts":1,
                  "deadline_misses":3,"lateness_max_us":1500.0}],
                "chains":[{"name":"slip response","count":120,"p50_us":400.0,"p99_us":900.0,
                  "p999_us":950.0,"max_us":1000.0,"budget_us":90000.0,"misses":0}],
                "faults":[{"what":"died","process":"slip","detail":"signal 9","reaction":"restarted"}],
                "restarts":1,"violations":0,"orders":2}"#,
        )
        .unwrap();
        let written = run(dir.path(), None).unwrap();
        let names: Vec<String> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().to_string())
            .collect();
        assert_eq!(
            names,
            [
                "forces.png",
                "slip.png",
                "indexes.png",
                "phases.png",
                "latency.png",
                "report.md"
            ]
        );
        // The time plots: 1200 pixels of plot and the legend's column beside it; the
        // histograms 1200.
        for (png, width) in written[..5].iter().zip([1470, 1470, 1470, 1470, 1200]) {
            let decoder =
                png::Decoder::new(std::io::BufReader::new(std::fs::File::open(png).unwrap()));
            let info = decoder.read_info().unwrap().info().clone();
            assert_eq!(info.width, width, "{}", png.display());
        }
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        assert!(md.contains("1 of 1 picks succeeded without damage"), "{md}");
        assert!(
            md.contains("| tofu_a | yes | no | 3.50 | 2 | 0.2 | 0.8 | 0 | Release | 2.0 |"),
            "{md}"
        );
        // Chain: 1..=100 ms, nearest-rank p50 50, p99 99, max 100, 10 over the 90 ms budget;
        // the supervisor's columns in ms.
        assert!(
            md.contains("| slip response | 100 | 50.00 | 99.00 | 100.00 | 90.0 | 10 | 120 | 0.40 | 0.90 | 1.00 | 0 |"),
            "{md}"
        );
        // β > 0 in two of four states; peaks 3.5 N truth, 4.25 N commanded, 2.75 N F_G.
        assert!(md.contains("| states with β > 0 (slip seen) | 2 |"), "{md}");
        assert!(
            md.contains("| peak commanded grip force | 4.25 N |"),
            "{md}"
        );
        assert!(
            md.contains("| peak F_G of the regulator (per finger) | 2.75 N |"),
            "{md}"
        );
        assert!(
            md.contains("| slip | slip | exited 0 | 1 | 3 | 1.50 |"),
            "{md}"
        );
        assert!(md.contains("1× died slip"), "{md}");
        assert!(md.contains("![latency.png](latency.png)"), "{md}");
    }

    /// A phase series as the observer writes it: two points per transition.
    fn phases(transitions: &[(f32, Phase, Phase)]) -> Line {
        let mut l = Line::default();
        for &(t, from, to) in transitions {
            l.t_s.extend([t, t]);
            l.v.extend([from.code() as f32, to.code() as f32]);
        }
        l
    }

    fn row(object: &str, success: bool, damaged: bool, dropped: bool) -> PickRow {
        PickRow {
            object: object.into(),
            success,
            damaged,
            dropped,
            peak_force_n: 1.0,
            slips_corrected: 0,
            latency_samples: 0,
            slip_to_applied_p50_ms: 0.0,
            slip_to_applied_p99_ms: 0.0,
            budget_misses: 0,
            outcome: "Release".into(),
            duration_s: 1.0,
            phases: Vec::new(),
            unholdable: false,
        }
    }

    const TRANSITIONS: [(f32, Phase, Phase); 9] = [
        (1.0, Phase::Idle, Phase::Approach),
        (2.0, Phase::Approach, Phase::Close),
        // Paper 002's retreat and offset: the same pick.
        (2.5, Phase::Close, Phase::Correct),
        (3.0, Phase::Correct, Phase::Approach),
        (4.0, Phase::Approach, Phase::Release),
        (5.0, Phase::Release, Phase::Idle),
        (6.0, Phase::Idle, Phase::Approach),
        (8.0, Phase::Approach, Phase::Failed),
        (9.0, Phase::Failed, Phase::Approach),
    ];

    #[test]
    fn each_pick_is_a_band_named_and_tinted_from_its_row_and_a_re_approach_is_the_same_pick() {
        let s = RunSeries {
            phase: phases(&TRANSITIONS),
            truth_force_n: line(&[(0.0, 0.0), (9.5, 1.0)]),
            ..RunSeries::default()
        };
        let picks = [
            row("tofu_a", true, false, false),
            row("raw_egg_b", false, false, true),
        ];
        let b = bands(&s, &picks);
        assert_eq!(b.len(), 3, "{b:#?}");
        assert_eq!((b[0].x0, b[0].x1), (1.0, 5.0));
        assert_eq!(b[0].label, "tofu_a");
        assert_eq!(b[0].note, "placed");
        assert_eq!(b[0].tint, Tint::Success);
        assert_eq!((b[1].x0, b[1].x1), (6.0, 8.0));
        assert_eq!(b[1].label, "raw_egg_b");
        assert_eq!(b[1].note, "not placed, dropped");
        assert_eq!(b[1].tint, Tint::Failure);
        // Still under way when the series ends (at the truth's last point).
        assert_eq!((b[2].x0, b[2].x1), (9.0, 9.5));
        assert_eq!(b[2].tint, Tint::Unfinished);
        assert_eq!(b[2].note, "unfinished");
    }

    #[test]
    fn the_recording_clock_is_put_on_the_series_by_the_phase_events() {
        let series: Vec<(u32, u32, f64)> = TRANSITIONS
            .iter()
            .map(|&(t, f, to)| (f.code(), to.code(), f64::from(t)))
            .collect();
        // The recorder saw them 1234.5 s later on its clock, one of them twice (a decoy for
        // the first transition's candidates), and missed the last.
        let at = |t: f64| ((t + 1234.5) * 1e9) as u64;
        let mut recorded: Vec<(u32, u32, u64)> = series[..8]
            .iter()
            .map(|&(f, to, t)| (f, to, at(t)))
            .collect();
        recorded.push((Phase::Idle.code(), Phase::Approach.code(), at(40.0)));
        let offset = clock_offset(&series, &recorded).unwrap();
        assert!((offset - 1234.5).abs() < 1e-6, "{offset}");
        // Nothing in common: no offset.
        let other = [(Phase::Probe.code(), Phase::Transport.code(), at(1.0))];
        assert_eq!(clock_offset(&series, &other), None);
    }

    #[test]
    fn damage_and_drops_are_read_from_the_recorded_truth_at_their_instants() {
        use bytemuck::Zeroable;
        use recording::encode::{self, Recordable};
        use recording::writer::{ChannelDef, Recording, WriterOptions};
        use shm_types::Stamp;
        use std::collections::BTreeMap;

        let dir = tempfile::tempdir().unwrap();
        let offset_ns = 500_000_000_000u64;
        let ns = |t: f64| offset_ns + (t * 1e9) as u64;
        let stamp = |seq: u64, at: u64| Stamp {
            seq,
            origin_ns: at,
            publish_ns: at,
            source: 1,
            epoch: 1,
        };
        fn channel<T: Recordable>(topic: &str) -> ChannelDef {
            ChannelDef {
                topic: topic.into(),
                schema_name: T::TYPE_NAME.into(),
                schema: encode::schema::<T>(),
            }
        }
        let mut rec = Recording::new(
            WriterOptions {
                dir: dir.path().to_path_buf(),
                name: "recorder".into(),
                chunk_bytes: 4096,
                zstd: true,
                max_bytes: 0,
                max_duration_ns: 0,
            },
            vec![
                channel::<PhaseEvent>(service::PHASE.name),
                channel::<WorldTruth>(service::WORLD_TRUTH.name),
                channel::<VisionEvent>(service::VISION_EVENT.name),
            ],
            BTreeMap::new(),
            Vec::new(),
        );
        rec.open(0).unwrap();
        let mut buf = Vec::new();
        let mut seq = 0;
        for &(t, from, to) in &TRANSITIONS[..8] {
            let mut p = PhaseEvent::zeroed();
            p.stamp = stamp(seq, ns(f64::from(t)));
            p.from = from.code();
            p.to = to.code();
            encode::encode(&p, &mut buf);
            rec.write(0, seq, p.stamp.publish_ns, p.stamp.publish_ns, &buf)
                .unwrap();
            seq += 1;
        }
        // Object 0 is damaged at 3.25 s (and stays so); object 1 drops at 7.5 s.
        for k in 0..90u32 {
            let t = f64::from(k) * 0.1;
            let mut w = WorldTruth::zeroed();
            w.stamp = stamp(seq, ns(t + 0.05));
            w.object_id = u32::from(k >= 55);
            w.flags = WorldTruth::HELD;
            if (32..55).contains(&k) {
                w.flags |= WorldTruth::DAMAGED;
            }
            if k >= 75 {
                w.flags = WorldTruth::DROPPED;
            }
            encode::encode(&w, &mut buf);
            rec.write(1, seq, w.stamp.publish_ns, w.stamp.publish_ns, &buf)
                .unwrap();
            seq += 1;
        }
        let mut v = VisionEvent::zeroed();
        v.stamp = stamp(seq, ns(7.0));
        v.kind = VisionEventKind::Slip.code();
        encode::encode(&v, &mut buf);
        rec.write(2, seq, v.stamp.publish_ns, v.stamp.publish_ns, &buf)
            .unwrap();
        rec.close(&recording::stats::SessionStats::default())
            .unwrap();

        let s = RunSeries {
            phase: phases(&TRANSITIONS),
            beta: line(&[(1.5, 0.0), (2.2, 3.0), (2.3, 0.0)]),
            slip_to_applied_ms: line(&[(2.4, 0.5)]),
            ..RunSeries::default()
        };
        let m = marked(dir.path(), &s);
        assert!(m.truth_read);
        let close = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3)
        };
        assert!(close(&m.damage, &[3.25]), "{:?}", m.damage);
        assert!(close(&m.drops, &[7.55]), "{:?}", m.drops);
        assert!(close(&m.vision_slips, &[7.0]), "{:?}", m.vision_slips);
        assert_eq!(m.slip_reads, vec![f64::from(2.2f32)]);
        assert_eq!(m.corrections, vec![f64::from(2.4f32)]);
        // Without a recording: the picks, no instants.
        let bare = tempfile::tempdir().unwrap();
        let m = marked(bare.path(), &s);
        assert!(!m.truth_read);
        assert!(m.damage.is_empty() && m.drops.is_empty());
        assert_eq!(m.bands.len(), 3);
    }
}
