//! `deftgrip trials --paper 000`: Table I of paper 000 (§IV) on the lock-stepped simulated cell.
//!
//! Every food of the library (the paper's twelve, or a user's file) is picked `trials` times
//! (10 in the paper) by the vision-only controller of paper 000 ([`crate::lockstep::Cell`]) and
//! by the two constant-force baselines of [`world::baseline`], each trial with its own seed:
//! the object's placement (3 mm standard deviation), its pad friction (5 %), the tactile, servo
//! and pixel noise all change with it. e_success counts the picks that lifted the object and
//! did not drop it until the end of the trajectory (§IV-B); e_damage counts the damaged ones.
//! Both come from the world's ground truth.
//!
//! Writes `<out>/paper-000.md` and `<out>/paper-000.json` (one record per row).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use grasp::Sensing;
use runtime::graph::Graph;
use serde::Serialize;
use vision::HsvRange;
use world::ObjectSpec;
use world::baseline::{LOW_FORCE_N, MAX_FORCE_N};

use crate::lockstep::{self, Cell, CellConfig, PickOutcome};

/// Table I of paper 000: object name in the library, e_success (%), e_damage (count of 10).
pub const PAPER_TABLE_I: [(&str, u32, u32); 12] = [
    ("boiled_egg_a", 100, 0),
    ("boiled_egg_b", 100, 0),
    ("spring_roll_a", 100, 0),
    ("spring_roll_b", 100, 0),
    ("oden_radish_a", 100, 1),
    ("oden_radish_b", 100, 1),
    ("raw_egg_a", 90, 0),
    ("raw_egg_b", 100, 0),
    ("tofu_a", 100, 0),
    ("tofu_b", 100, 0),
    ("lunch_cup", 10, 0),
    ("potato_chip", 100, 0),
];

/// What to run.
#[derive(Debug, Clone)]
pub struct Paper000Options {
    /// A user object library instead of the paper's twelve foods.
    pub objects: Option<PathBuf>,
    /// Trials per object (the paper: 10).
    pub trials: usize,
    /// Base seed; trial k of object i uses `seed · 1000 + 100 · i + k`.
    pub seed: u64,
    /// Sensing configuration of the controller (paper 000: vision only).
    pub sensing: Sensing,
    /// Worker threads (trials are independent; results do not depend on this).
    pub threads: usize,
    /// The graph whose cell runs the trials.
    pub graph: Graph,
    /// Only these objects of the library, in this order (empty: all).
    pub only: Vec<String>,
    /// Vision's object HSV range tuned to each food ([`object_hsv`]) instead of the
    /// graph's one range.
    pub object_hsv: bool,
}

impl Paper000Options {
    /// The paper's protocol (10 trials per food, vision only) on `graph`'s cell.
    pub fn new(graph: Graph) -> Self {
        Paper000Options {
            objects: None,
            trials: 10,
            seed: 1,
            sensing: Sensing::Vision,
            threads: std::thread::available_parallelism().map_or(2, |n| n.get()),
            graph,
            only: Vec::new(),
            object_hsv: false,
        }
    }
}

/// Paper 000's own controller on the graph's cell, for its Table I (vision only): the fixed
/// tightening step of §III-E up to the crush guard (`force.law = "paper"`), straight into the
/// path (no lift-off, no path margin), and l(0), h(0) taken again from the next frame after a
/// tightening. The graph's own grip-force policy runs with `--sensing both`.
pub fn paper_controller(cfg: &mut CellConfig) {
    cfg.grasp.force.law = grasp::ForceLaw::Paper;
    cfg.grasp.lift_off_mm = 0.0;
    cfg.grasp.path_margin = 1.0;
    cfg.vision.rereference_settle_ms = 0;
}

/// The HSV range that picks `object` out of the simulated camera image: its hue ± 7 (OpenCV's
/// 0–179 scale), saturation from 70 % of its own, value from 35 % of its own, as a user tunes
/// one range per food with `deftgrip vision`. Used only when asked to
/// (`--object-hsv`); by default the trials use the graph's one range, as `deftgrip run` does.
pub fn object_hsv(object: &ObjectSpec) -> HsvRange {
    let [h_deg, s, v] = object.colour_hsv;
    let h = (h_deg / 2.0).round() as i32;
    let lo_h = (h - 7).rem_euclid(180) as u8;
    let hi_h = (h + 7).rem_euclid(180) as u8;
    let lo_s = (0.7 * s * 255.0).round().clamp(0.0, 255.0) as u8;
    let lo_v = (0.35 * v * 255.0).round().clamp(0.0, 255.0) as u8;
    HsvRange {
        lo: [lo_h, lo_s, lo_v],
        hi: [hi_h, 255, 255],
    }
}

/// Tally of one policy over the trials of one object.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Tally {
    /// Trials run.
    pub trials: usize,
    /// e_success, percent.
    pub success_pct: f64,
    /// e_damage: damaged trials (soft damage or brittle break).
    pub damaged: usize,
    /// Brittle breaks among them.
    pub crushed: usize,
    /// Dropped during the trajectory.
    pub dropped: usize,
    /// Never lifted or never reached the end of the trajectory.
    pub not_lifted: usize,
    /// Mean peak grip force (both fingers added), newtons.
    pub mean_peak_force_n: f64,
    /// Mean slip relative to the pads, millimetres.
    pub mean_slip_mm: f64,
}

impl Tally {
    fn of(outcomes: &[PickOutcome]) -> Tally {
        let n = outcomes.len();
        let count = |f: fn(&PickOutcome) -> bool| outcomes.iter().filter(|o| f(o)).count();
        let mean = |f: fn(&PickOutcome) -> f64| {
            if n == 0 {
                0.0
            } else {
                outcomes.iter().map(f).sum::<f64>() / n as f64
            }
        };
        Tally {
            trials: n,
            success_pct: if n == 0 {
                0.0
            } else {
                100.0 * count(|o| o.success) as f64 / n as f64
            },
            damaged: count(|o| o.damaged),
            crushed: count(|o| o.crushed),
            dropped: count(|o| o.dropped),
            not_lifted: count(|o| !o.dropped && !o.success),
            mean_peak_force_n: mean(|o| f64::from(o.peak_force_n)),
            mean_slip_mm: mean(|o| f64::from(o.slip_mm)),
        }
    }
}

/// One row of Table I.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Name in the library.
    pub object: String,
    /// Label, e.g. `(a) Boiled egg A`.
    pub label: String,
    /// The paper's e_success (%), when the paper has the object.
    pub paper_success_pct: Option<u32>,
    /// The paper's e_damage (count of 10).
    pub paper_damage: Option<u32>,
    /// deftgrip's controller.
    pub controller: Tally,
    /// Which IfG stopped the closing, counts for IfG1–IfG4, then the grasp timeout.
    pub stop_index_counts: [usize; 5],
    /// Mean grip per finger when closing stopped, newtons.
    pub mean_stop_grip_n: f64,
    /// Picks in which vision tightened the grip at least once.
    pub tightened: usize,
    /// Damaged picks in which the grip had been tightened (the damage came after the stop).
    pub damaged_after_tightening: usize,
    /// Constant maximum force.
    pub max_force: Tally,
    /// Constant low force.
    pub low_force: Tally,
    /// A sentence on any difference from the paper.
    pub note: String,
}

/// The whole result.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Rows in library order.
    pub rows: Vec<Row>,
    /// Trials per object.
    pub trials: usize,
    /// Base seed.
    pub seed: u64,
    /// Sensing of the controller.
    pub sensing: String,
    /// Camera of the controller, e.g. `320×256 @ 30 fps`.
    pub camera: String,
    /// Library file, when not the built-in one.
    pub objects_file: Option<String>,
    /// The graph file the cell was read from.
    pub graph: String,
    /// Where the hop delays came from.
    pub delays: String,
    /// Wall time of the run, seconds: the one figure that changes from run to run, so it is
    /// kept out of the JSON and at the end of the markdown.
    #[serde(skip)]
    pub wall_s: f64,
}

/// The seed of trial `k` of object `i`.
pub fn trial_seed(seed: u64, i: usize, k: usize) -> u64 {
    seed.wrapping_mul(1000)
        .wrapping_add(100 * i as u64)
        .wrapping_add(k as u64)
}

fn library(opts: &Paper000Options) -> Result<Vec<ObjectSpec>> {
    let all = match &opts.objects {
        Some(path) => world::objects::load(path).map_err(|e| anyhow!("{e}")),
        None => {
            let lib = world::objects::builtin();
            PAPER_TABLE_I
                .iter()
                .map(|(name, _, _)| {
                    world::objects::find(&lib, name)
                        .map(|(_, o)| o.clone())
                        .map_err(|e| anyhow!("{e}"))
                })
                .collect::<Result<Vec<_>>>()
        }
    }?;
    if opts.only.is_empty() {
        return Ok(all);
    }
    opts.only
        .iter()
        .map(|name| {
            all.iter()
                .find(|o| &o.name == name)
                .cloned()
                .ok_or_else(|| {
                    anyhow!(
                        "--only {name}: no such object; the library has {}",
                        all.iter()
                            .map(|o| o.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })
        })
        .collect()
}

struct Trial {
    controller: PickOutcome,
    max: PickOutcome,
    low: PickOutcome,
}

/// Runs Table I.
pub fn run(opts: &Paper000Options) -> Result<Report> {
    if opts.trials == 0 {
        return Err(anyhow!("--trials must be at least 1"));
    }
    let objects = library(opts)?;
    let started = Instant::now();
    let jobs: Vec<(usize, usize)> = (0..objects.len())
        .flat_map(|i| (0..opts.trials).map(move |k| (i, k)))
        .collect();
    let results: Mutex<Vec<Option<Result<Trial>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let next = AtomicUsize::new(0);
    let threads = opts.threads.clamp(1, 64).min(jobs.len());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&(i, k)) = jobs.get(j) else { break };
                    let r = one_trial(opts, &objects[i], trial_seed(opts.seed, i, k))
                        .with_context(|| format!("{} trial {}", objects[i].display_name(), k + 1));
                    results.lock().unwrap_or_else(|e| e.into_inner())[j] = Some(r);
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    let mut rows = Vec::new();
    for (i, o) in objects.iter().enumerate() {
        let mut trials = Vec::new();
        for k in 0..opts.trials {
            let r = results[i * opts.trials + k]
                .take()
                .ok_or_else(|| anyhow!("trial {k} of {} did not run", o.name))??;
            trials.push(r);
        }
        rows.push(row(o, &trials, opts.objects.is_none()));
    }
    let probe = CellConfig::from_graph(&opts.graph, &objects[0], opts.sensing, 0)?;
    let c = &probe.camera;
    Ok(Report {
        rows,
        trials: opts.trials,
        seed: opts.seed,
        sensing: format!("{:?}", opts.sensing).to_lowercase(),
        camera: format!("{}×{} @ {} fps", c.width_px, c.height_px, c.fps),
        wall_s: started.elapsed().as_secs_f64(),
        objects_file: opts.objects.as_ref().map(|p| p.display().to_string()),
        graph: opts.graph.path.display().to_string(),
        delays: match &probe.delays {
            Some(m) => format!(
                "drawn from `{}` ({} measured hops)",
                crate::delays::DelayModel::path_for(&opts.graph).display(),
                m.hops.len()
            ),
            None => format!(
                "not measured ({} ms a hop, one frame for vision)",
                lockstep::UNMEASURED_HOP_NS as f64 * 1e-6
            ),
        },
    })
}

fn one_trial(opts: &Paper000Options, object: &ObjectSpec, seed: u64) -> Result<Trial> {
    let mut cfg = CellConfig::from_graph(&opts.graph, object, opts.sensing, seed)?;
    if opts.sensing == Sensing::Vision {
        paper_controller(&mut cfg);
    }
    if opts.object_hsv {
        cfg.vision.object_hsv = object_hsv(object).into();
    }
    let controller = Cell::new(&cfg)?.run_pick()?;
    Ok(Trial {
        controller,
        max: lockstep::run_baseline(&cfg, MAX_FORCE_N),
        low: lockstep::run_baseline(&cfg, LOW_FORCE_N),
    })
}

fn row(o: &ObjectSpec, trials: &[Trial], builtin: bool) -> Row {
    let ctrl: Vec<PickOutcome> = trials.iter().map(|t| t.controller).collect();
    let max: Vec<PickOutcome> = trials.iter().map(|t| t.max).collect();
    let low: Vec<PickOutcome> = trials.iter().map(|t| t.low).collect();
    let mut stops = [0usize; 5];
    for c in &ctrl {
        match c.stop_index {
            Some(i @ 1..=4) => stops[i as usize - 1] += 1,
            Some(_) => stops[4] += 1,
            None => {}
        }
    }
    let paper = builtin
        .then(|| PAPER_TABLE_I.iter().find(|(n, _, _)| *n == o.name))
        .flatten();
    let controller = Tally::of(&ctrl);
    let stopped: Vec<&PickOutcome> = ctrl.iter().filter(|c| c.stop_index.is_some()).collect();
    let mean_stop_grip_n = if stopped.is_empty() {
        0.0
    } else {
        stopped
            .iter()
            .map(|c| f64::from(c.stop_grip_n))
            .sum::<f64>()
            / stopped.len() as f64
    };
    let mut r = Row {
        object: o.name.clone(),
        label: o.display_name().to_string(),
        paper_success_pct: paper.map(|p| p.1),
        paper_damage: paper.map(|p| p.2),
        controller,
        stop_index_counts: stops,
        mean_stop_grip_n,
        tightened: ctrl.iter().filter(|c| c.slips_corrected > 0).count(),
        damaged_after_tightening: ctrl
            .iter()
            .filter(|c| c.damaged && c.slips_corrected > 0)
            .count(),
        max_force: Tally::of(&max),
        low_force: Tally::of(&low),
        note: String::new(),
    };
    r.note = note(&r, o);
    r
}

/// A sentence on how the row differs from the paper, and why, from the outcomes.
fn note(r: &Row, o: &ObjectSpec) -> String {
    let c = &r.controller;
    let n = c.trials;
    let mut why = Vec::new();
    if c.dropped > 0 {
        why.push(format!(
            "{} of {n} slipped out during the transport (mean slip {:.1} mm)",
            c.dropped, c.mean_slip_mm
        ));
    }
    if c.not_lifted > 0 {
        why.push(format!(
            "{} of {n} were never lifted or the grasp gave up",
            c.not_lifted
        ));
    }
    let before = c.damaged - r.damaged_after_tightening;
    if before > 0 {
        let kind = match o.damage {
            world::objects::Damage::Brittle { .. } => "broke",
            _ => "were squeezed past their damage strain",
        };
        why.push(format!(
            "{before} of {n} {kind} before an IfG stopped the closing (mean stop grip {:.2} N per finger)",
            r.mean_stop_grip_n
        ));
    }
    if r.damaged_after_tightening > 0 {
        why.push(format!(
            "{} of {n} were damaged by the grip increases that answered vision slip events (stop grip {:.2} N per finger, then 0.3 N a step)",
            r.damaged_after_tightening, r.mean_stop_grip_n
        ));
    }
    let cause = if why.is_empty() {
        String::new()
    } else {
        format!(": {}", why.join("; "))
    };
    match (r.paper_success_pct, r.paper_damage) {
        (Some(ps), Some(pd)) => {
            let ours = c.success_pct.round() as u32;
            let scaled_pd = (f64::from(pd) * n as f64 / 10.0).round() as usize;
            if ours == ps && c.damaged == scaled_pd {
                format!("Same as the paper{cause}.")
            } else {
                let mut s = format!(
                    "Paper {ps} % / {pd} damaged, deftgrip {ours} % / {} damaged{cause}",
                    c.damaged
                );
                if o.name.starts_with("tofu") {
                    s.push_str("; the simulated tofu (80 g, pad friction 0.3) needs about 1.45 N per finger to be lifted at 1 m/s² and 1.8 N to stop a slide once it started, and is damaged from 2.0 N (B) or 2.25 N (A): a window that the grip IfG2 stops at (the distal joint's preload plus one frame) and 0.3 N tightening steps rarely hit, where the real tofu was grippier");
                } else if ours < ps && o.name == "lunch_cup" {
                    s.push_str("; like the paper's cup it slips off (150 g, friction 0.22 need about 3.5 N per finger, above the 2.2 N closing limit), and here not even one trial in ten held");
                } else if ours > ps && o.name == "lunch_cup" {
                    s.push_str("; the paper's lunch cup slipped because the real pads' friction and contact area were too small for its weight, which the simulated cup (μ 0.22, 150 g) only partly reproduces");
                } else if ours > ps && o.name.starts_with("raw_egg") {
                    s.push_str("; the paper's drop came from the egg slipping in depth under arm disturbances, which the default trajectory here does not excite");
                } else if c.damaged < scaled_pd && o.name.starts_with("oden_radish") {
                    s.push_str("; the paper's damage came from a fingertip-only grasp and false drop detections that tightened the grip, which the simulated radish does not show");
                }
                s.push('.');
                s
            }
        }
        _ => format!(
            "No paper figure for this object: {:.0} % success, {} damaged{cause}.",
            c.success_pct, c.damaged
        ),
    }
}

fn pct(t: &Tally) -> String {
    format!("{:.0} / {}", t.success_pct, t.damaged)
}

impl Report {
    /// The markdown report.
    pub fn markdown(&self, preamble: &str) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "{preamble}");
        let _ = writeln!(
            s,
            "\n## Table I\n\n{} trials per object, seed {}, controller sensing `{}`, camera {}, the cell of \
             `{}`, hop delays {}; e_success (%) / e_damage (count). Regenerated by \
             `deftgrip trials --paper 000 --graph {}{}`.\n",
            self.trials,
            self.seed,
            self.sensing,
            self.camera,
            self.graph,
            self.delays,
            self.graph,
            if self.sensing == "vision" {
                String::new()
            } else {
                format!(" --sensing {}", self.sensing)
            }
        );
        if let Some(f) = &self.objects_file {
            let _ = writeln!(s, "Objects from `{f}`.\n");
        }
        let _ = writeln!(
            s,
            "| object | paper | deftgrip | stopped by IfG1/2/3/4/timeout | mean stop grip N | tightened | max force {MAX_FORCE_N} N | low force {LOW_FORCE_N} N |\n|---|---|---|---|---|---|---|---|"
        );
        for r in &self.rows {
            let paper = match (r.paper_success_pct, r.paper_damage) {
                (Some(p), Some(d)) => format!("{p} / {d}"),
                _ => "—".into(),
            };
            let st = r.stop_index_counts;
            let _ = writeln!(
                s,
                "| {} | {} | {} | {}/{}/{}/{}/{} | {:.2} | {} | {} | {} |",
                r.label,
                paper,
                pct(&r.controller),
                st[0],
                st[1],
                st[2],
                st[3],
                st[4],
                r.mean_stop_grip_n,
                r.tightened,
                pct(&r.max_force),
                pct(&r.low_force)
            );
        }
        let _ = writeln!(s, "\n### Row by row\n");
        for r in &self.rows {
            let _ = writeln!(s, "- **{}** — {}", r.label, r.note);
        }
        let _ = writeln!(
            s,
            "\n## Wall-clock time\n\nThe only figure of this report that varies from run to run: {:.0} s.",
            self.wall_s
        );
        s
    }

    /// Writes `paper-000.md` (with `preamble` before the table) and `paper-000.json` into
    /// `dir`; returns the paths.
    pub fn write(&self, dir: &Path, preamble: &str) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        // The paper's protocol (vision only) is `paper-000`; another sensing has its own files.
        let stem = if self.sensing == "vision" {
            "paper-000".to_string()
        } else {
            format!("paper-000-{}", self.sensing)
        };
        let md = dir.join(format!("{stem}.md"));
        let json = dir.join(format!("{stem}.json"));
        std::fs::write(&md, self.markdown(preamble))
            .with_context(|| format!("writing {}", md.display()))?;
        let text = serde_json::to_string_pretty(self)?;
        std::fs::write(&json, text + "\n")
            .with_context(|| format!("writing {}", json.display()))?;
        Ok(vec![md, json])
    }
}

/// What `docs/results/paper-000.md` says before the table: the setup and every calibrated
/// value with its reason.
pub const PREAMBLE: &str = r#"# Paper 000 on the simulated cell

Kai, Isobe, Pathak, Umeda, *Visual Feedback Control of an Underactuated Hand for Grasping
Brittle and Soft Foods*, Table I (§IV), reproduced on deftgrip's simulated cell: the cell of
`launch/graphs/sim-cell.toml`, the graph `deftgrip run` runs, on the virtual-clock executor of
`launch/src/lockstep.rs`: the graph's world, camera, vision, grasp, actuator and arm processes
(and tactile and slip when the grasp senses by touch), each stepped through the process contract
as the realtime executor steps it, with every params table, period, trigger and route read from
the graph file.

Run with paper 000's sensing (vision only, the default: `paper-000.md`) the table is the paper's
controller: §III-E's fixed tightening step up to the crush guard, straight from the closing into
the path. Run with `--sensing both` (`paper-000-both.md`) it is the graph's own grip-force policy
with both channels (`docs/architecture.md`, "Grip force"). The setup line below says which.

## How a trial runs and is judged

- Vision-only sensing, as the paper's hygienic cell. Each of the 10 trials of a food has its own
  seed (`seed·1000 + 100·object + trial`): placement of the object on the table (σ 3 mm), pad
  friction (σ 5 %), tactile, servo and pixel noise all change with it.
- Delays are the realtime graph's: each message's delay is drawn from the hop delays measured on
  a realtime run of the graph (`launch/graphs/sim-cell.delays.toml`, written by `deftgrip
  delays`): a source's capture → publish time (the camera's render, the sampler's read, the
  arm's state) and the receiver's response to each input that wakes it (vision's compute per
  frame among them); an input read only at the receiver's own releases (the world's states)
  waits for them. A frame sent while vision is still busy with the one before is not seen. The
  periods are the graph's (world 1 kHz publishing at 500 Hz, tactile 100 Hz, camera 30 fps,
  grasp 100 Hz, arm 100 Hz; the actuator is triggered by each command, its servo cycle 10 ms).
- **e_success**: the object was lifted and not dropped until the end of the P0→P1→P2→P3
  trajectory; **e_damage**: the world's damage reached the food's limit (soft strain or brittle
  break force). Both from the world's ground truth (`WorldTruth`), never from the controller.
- Baselines: `world::baseline::ConstantForce` with the servo's maximum force and with the low
  force, on the same seeds and trajectory, judged the same way.
- The camera renders at 320×256 (0.875 mm per pixel), not 640×512, so that the whole table runs
  in about two minutes in release mode; every pixel threshold below is for that resolution.
- Vision's object HSV range is the graph's one range for every food, as `deftgrip run` uses
  (`--object-hsv` tunes one range per food instead, as a user does with `deftgrip vision`).

## Calibrated values, and why

Paper 000 gives no thresholds. These are the values of `launch/graphs/sim-cell.toml`, calibrated
against the world's renderer by tracing the indexes frame by frame
(`DEFTGRIP_TRACE=tofu_a cargo test -p deftgrip --release -- --ignored --nocapture calibration`).

| parameter | value | why |
|---|---|---|
| object HSV | H 8–65, S ≥ 35, V ≥ 140 (one range for all twelve foods) | holds every food of Table I as the cell renders them (yellow-white to green, saturated or bright) and nothing else of the scene: blue fingers, grey table (hue 15, S ≈ 28), dark background. With `--object-hsv`: the food's hue ± 7, S ≥ 0.7·s, V ≥ 0.35·v (the renderer shades the food by 0.7–1.0 and adds texture, a light falloff and vignetting; saturation survives shading). |
| hand HSV | H 100–130, S ≥ 120, V ≥ 50 (vision default) | the fingers are painted hue ≈ 106, S ≈ 216. |
| `min_region_px` | 30 | the chip is only ≈ 280 px at 320×256; pixel-noise specks are < 10 px. |
| `mask_close_px`, `mask_open_px` | 5, 3 (vision defaults; deftgrip's, not the paper's) | each mask loses its specks (regions under `min_region_px`), is closed (never onto the other region's colour), then opened, before its contours: the pores of a pale food's mask near its saturation threshold are filled, streaks and spurs go, and the chip keeps its area to 3 %. Against the masks as thresholded (both 0), on the same seeds: every row's success and damage the same; the mean stop grip moves by up to 0.22 N (the chip's down from 0.90 to 0.68 N, IfG4 stopping 7 of its 10 closings instead of 4). |
| `collision_min_cluster_share` | 0.1 (vision default) | paper 002's collision watch runs in every approach of these trials too; its guard against flow noise (a moving cluster needs a tenth of the samples a square of the object's size holds; chosen on real footage, `docs/vision-offline.md`). Against 0 (the sample count alone) with the masks as thresholded, on the same seeds: spring roll B 20 → 50 %, every other row the same. |
| `contour_radius_px`, `contact_overlap_px` | 3, 12 | the lunch cup is drawn narrower at the pads' height than the width the physics touches, leaving a 4–5 px gap at real contact; with radius 3 the outlines overlap once they are within 6 px, and 12 px of overlap is reached at most one frame before touch on the other foods. |
| `ifg1_threshold`, `ifg1_frames` | 0.05 px², 2 | a finger closing freely at 0.3 rad/s moves its centroid by ≈ 0.6 px a frame (IfG1 ≈ 0.8 px²); fingers stalled on an egg or a chip give < 0.02 px²; two frames (67 ms) keep the overshoot small. |
| `ifg2_threshold` | 0.3 px/frame | the object rises once the distal joint passes its spring preload (≈ 0.8 N per finger); at rest the centroid jitters by ±0.1 px. |
| `ifg3_threshold` | 1.5 px | at contact the fingers occlude the silhouette's edge and the tracked contour points jump (IfG3 0.3–1.5 at ≈ 0.3 N); only a deformation larger than that counts. |
| `ifg4_threshold` | 0.08 | H(0) is latched at the first overlap, when the fingers are still moving in; IfG4 wanders between 0 and 0.06 until a soft food's bulge covers the pads. |
| `slip_threshold_px`, `rotation_threshold_px` | 2, 3 px | during transport l jitters by ≈ 0.2 px; the bounding-box height is whole pixels and flickers by 1. |
| Lucas–Kanade | 120 points, window 15 px, 2 levels | the silhouettes are half as large as at 640 px. |
| `close_speed_rad_s` | 0.3 (grasp default 0.8) | at 0.8 rad/s the pad force on a chip rises by ≈ 57 N/s and any vision latency crushes it; at 0.3 rad/s it rises by ≤ 25 N/s, so the ≈ 100 ms from touch to a stopped servo costs ≤ 2.5 N. The paper's hand also "closes at a constant speed". |
| `approach_force_limit_n`, `grasp_force_limit_n` | 1.2, 2.2 N per finger | the servo's current limit before and after contact: a backstop below the chip's 2.5 N break force should an index fire late. |
| `tighten_step_n`, `hold_floor_n`, `crush_guard_n` | 0.3, 0.3, 6 N | grasp defaults (a larger step, 0.45 N, held both tofus but damaged 17 of 20); the safety layer uses the same guard and floor, and the world's finger range −0.3–1.3 rad. |
| transport | 150 mm/s, 1 m/s² (world default 250 mm/s, 3 m/s²) | the default 3 m/s² start alone asks 1.7 N per finger of the tofu, closer to its 2.25 N damage grip than any closing can stop; the paper's MG400 path is a gentle pick-and-place. The baselines run the same path. |
| collision watch | every 2nd approach frame (`collision_every = 2`) | paper 002's detector runs in the graph users run; with no grasp error in Table I it should find nothing, and any false detection costs a correction, as it would on the realtime cell. |
| slip regulator | `d_max_floor_n = 0.2`, `crush_guard_n = 6`, `probe_ms = 500` | the simulated tactels' noise (σ 0.01 N) would otherwise be scaled to order one by eq. (3) (the graph file derives the floor); the grasp's guard and probe period. |
"#;

#[cfg(test)]
mod tests {
    use super::*;

    /// The same seed gives the same report, byte for byte (the wall-clock section aside); a
    /// different seed a different one.
    #[test]
    fn a_trial_report_is_byte_identical_for_a_seed() {
        let report = |seed| {
            let opts = Paper000Options {
                trials: 2,
                seed,
                only: vec!["raw_egg_a".into(), "tofu_b".into()],
                ..Paper000Options::new(lockstep::tests::sim_cell())
            };
            let r = run(&opts).unwrap();
            let md = r.markdown("");
            let md = md.split("## Wall-clock time").next().unwrap().to_string();
            (md, serde_json::to_string(&r).unwrap())
        };
        let a = report(4);
        assert_eq!(a, report(4));
        assert_ne!(a.1, report(5).1, "the seed changed nothing");
    }

    #[test]
    fn object_hsv_wraps_around_red_and_scales_saturation() {
        // Hue 0° → OpenCV 0 ± 7 wraps to [173, 7]; s 0.8 → lower S 0.7·0.8·255 = 142.8 → 143;
        // v 0.85 → lower V 0.35·0.85·255 = 75.9 → 76.
        let ball = world::objects::find(&world::objects::builtin(), "rigid_ball")
            .unwrap()
            .1
            .clone();
        let r = object_hsv(&ball);
        assert_eq!(r.lo, [173, 143, 76]);
        assert_eq!(r.hi, [7, 255, 255]);
        assert!(r.wraps());
    }
}
