//! `deftgrip trials --paper 002`: paper 002's sensitivity experiments on the simulated cell at
//! 640×480 — Table I (detection rate for 2, 5 and 10 mm pushes), Table II (5 mm at 0°, 45°, 70°
//! and 90° between push and image plane), false detections during collision-free approaches,
//! collisions detected in the loop when a fingertip really pushes the object, and the
//! detector's rate — with a fixed and with a moving camera.
//!
//! A push trial follows §V: the hand approaches and stops a few millimetres above the object
//! (the world's arm, frozen there), a frame is checked, one frame period later (the camera, in
//! its moving mode, has moved on) the object is displaced by d mm and the next frame is checked.
//! The world's camera is orthographic, so a push out of the image plane is rendered as the
//! object a perspective camera 400 mm away would see: moved and scaled about the image centre
//! by Z / (Z + Δy).
//!
//! Writes `docs/results/paper-002.md` and `docs/results/paper-002.json`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use bytemuck::Zeroable;
use grasp::CorrectionStrategy;
use runtime::graph::Graph;
use serde::Serialize;
use shm_types::{ArmCommand, ArmCommandKind, FrameHeader, Phase, PixelFormat, SceneState, Stamp};
use vision::collision::{CollisionDetector, CollisionParams, HandView};
use vision::indexes::Uv;
use vision::opencv::core::{Mat, Vec3b};
use vision::opencv::prelude::*;
use vision::{Vision, VisionParams};
use world::{ObjectSpec, World, WorldConfig};

use crate::lockstep::{Cell, CellConfig};

const MS: u64 = 1_000_000;
const W: u32 = 640;
const H: u32 = 480;
/// Camera distance of the perspective emulation of a push in depth, millimetres.
const DEPTH_MM: f64 = 400.0;
/// Frame period of the camera, 30 fps.
const FRAME_NS: u64 = 33 * MS;

/// What to run.
#[derive(Debug, Clone)]
pub struct Paper002Options {
    /// Base seed.
    pub seed: u64,
    /// Repetitions per condition (the paper: 25).
    pub reps: usize,
    /// Object of the trials.
    pub object: String,
    /// The graph whose cell (world, vision, grasp, slip, actuator params) the trials start from.
    pub graph: Graph,
}

impl Paper002Options {
    /// The paper's protocol (25 repetitions per condition) on `graph`'s cell.
    pub fn new(graph: Graph) -> Self {
        Paper002Options {
            seed: 1,
            reps: 25,
            object: "boiled_egg_a".into(),
            graph,
        }
    }
}

/// One row of a detection table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Table name.
    pub table: String,
    /// Condition, e.g. "5 mm" or "70°".
    pub condition: String,
    /// Camera moving.
    pub moving_camera: bool,
    /// Trials.
    pub trials: usize,
    /// Detected (push trials) or false detections (approach trials).
    pub detected: usize,
    /// Checks made (approach trials), else the trials.
    pub checks: usize,
    /// The paper's figure, percent, when it gives one.
    pub paper_pct: Option<f64>,
    /// Mean push at detection (in-the-loop trials), millimetres.
    pub push_mm: Option<f64>,
}

/// The report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Object used.
    pub object: String,
    /// Rows.
    pub rows: Vec<Row>,
    /// Mean time of a check at 640×480, milliseconds (flow, clustering).
    pub check_ms: f64,
    /// Its flow part.
    pub flow_ms: f64,
    /// Its clustering part.
    pub cluster_ms: f64,
    /// Checks per second from the mean.
    pub fps: f64,
    /// Checks timed.
    pub checks_timed: usize,
    /// Fig. 5: accumulated success against the number of corrections, per strategy.
    pub fig5: Vec<Fig5Row>,
}

/// The rig: world, renderer, vision (hand segmentation) and detector.
struct Rig {
    world: World,
    vision: Vision,
    detector: CollisionDetector,
    buf: Vec<u8>,
    frame: u64,
    timing: (f64, f64, usize),
}

fn world_config(
    graph: &Graph,
    object: &ObjectSpec,
    seed: u64,
    moving: bool,
) -> Result<(WorldConfig, VisionParams)> {
    let cell = CellConfig::from_graph(graph, object, grasp::Sensing::Vision, seed)?;
    let mut w = cell.world;
    w.camera.width_px = W;
    w.camera.height_px = H;
    w.camera.moving = moving;
    let v = VisionParams {
        width_px: W,
        height_px: H,
        min_region_px: 120,
        ..cell.vision
    };
    Ok((w, v))
}

fn arm_cmd(kind: ArmCommandKind) -> ArmCommand {
    let mut c = ArmCommand::zeroed();
    c.kind = kind.code();
    c
}

impl Rig {
    fn new(graph: &Graph, object: &ObjectSpec, seed: u64, moving: bool, dx_mm: f64) -> Result<Rig> {
        let (mut wc, vp) = world_config(graph, object, seed, moving)?;
        wc.grasp_error.dx_mm = dx_mm;
        let world = World::new(&wc, object);
        let vision = Vision::new(&vp).map_err(|e| anyhow!("{e}"))?;
        let detector =
            CollisionDetector::new(&CollisionParams::default(), W, H, vision::FrameFormat::Bgr8)
                .map_err(|e| anyhow!("{e}"))?;
        Ok(Rig {
            world,
            vision,
            detector,
            buf: vec![0; (W * H * 3) as usize],
            frame: 0,
            timing: (0.0, 0.0, 0),
        })
    }

    fn advance_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.world.advance(MS);
        }
    }

    /// Height of the lower fingertip above the object's top, millimetres.
    fn tip_clearance_mm(&mut self) -> f64 {
        let s = self.world.scene();
        let tip = f64::from(s.fingers_mm[5].min(s.fingers_mm[11]));
        let top = f64::from(s.object_pose[2]) + f64::from(s.object_size_mm[2]) / 2.0;
        tip - top
    }

    /// Renders `scene`, segments the hand and checks for a collision.
    fn check(&mut self, scene: &SceneState) -> Result<Option<u32>> {
        world::render::render(scene, &mut self.buf, W, H, W * 3, PixelFormat::Bgr8)
            .map_err(|e| anyhow!("{e}"))?;
        self.frame += 1;
        let header = FrameHeader {
            stamp: Stamp {
                seq: self.frame,
                origin_ns: self.world.now_ns(),
                ..Stamp::default()
            },
            frame_index: self.frame,
            width_px: W,
            height_px: H,
            stride_bytes: W * 3,
            pixel_format: PixelFormat::Bgr8.code(),
            ..FrameHeader::default()
        };
        let mat = Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, &self.buf)?;
        self.vision
            .step(&mat, &header, self.world.now_ns(), Phase::Approach)
            .map_err(|e| anyhow!("{e}"))?;
        let m = *self.vision.measurements();
        let [cx, cz, mm640, _] = scene.camera.map(f64::from);
        let mmpp = mm640 * 640.0 / f64::from(W);
        let px = |x: f32, z: f32| {
            Uv::new(
                (f64::from(W) / 2.0 + (f64::from(x) - cx) / mmpp) as f32,
                (f64::from(H) / 2.0 - (f64::from(z) - cz) / mmpp) as f32,
            )
        };
        let f = scene.fingers_mm;
        let tips = [px(f[4], f[5]), px(f[10], f[11])];
        let size_px = if m.object_found {
            m.object_bbox.width.max(m.object_bbox.height) as f32
        } else {
            (f64::from(scene.object_size_mm[0].max(scene.object_size_mm[2])) / mmpp) as f32
        };
        let view = HandView {
            hand: Uv::new((tips[0].u + tips[1].u) / 2.0, (tips[0].v + tips[1].v) / 2.0),
            fingertips: tips,
            object_size_px: size_px,
            motion: Uv::new(0.0, 1.0),
        };
        let frame =
            Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, &self.buf)?.try_clone()?;
        let c = self
            .detector
            .check(&frame, self.vision.hand_mask(), &view)
            .map_err(|e| anyhow!("{e}"))?;
        if c.compared {
            self.timing.0 += f64::from(c.flow_us) / 1e3;
            self.timing.1 += f64::from(c.cluster_us) / 1e3;
            self.timing.2 += 1;
        }
        Ok(c.collision.map(|k| k.finger))
    }

    /// Approaches until the fingertips are `clearance_mm` above the object, then freezes.
    fn approach_to(&mut self, clearance_mm: f64) {
        self.world.apply_arm(&arm_cmd(ArmCommandKind::Run));
        for _ in 0..20_000 {
            if self.tip_clearance_mm() <= clearance_mm {
                break;
            }
            self.world.advance(MS);
        }
        self.world.apply_arm(&arm_cmd(ArmCommandKind::Freeze));
        self.advance_ms(5);
    }
}

/// The scene with the object pushed by `d_mm` at `angle_deg` to the image plane, `sign` ±1
/// along x.
fn pushed(scene: &SceneState, d_mm: f64, angle_deg: f64, sign: f64) -> SceneState {
    let mut s = *scene;
    let a = angle_deg.to_radians();
    let (dx, dy) = (sign * d_mm * a.cos(), d_mm * a.sin());
    let k = DEPTH_MM / (DEPTH_MM + dy);
    let [cx, cz, ..] = scene.camera.map(f64::from);
    let x = f64::from(s.object_pose[0]) + dx;
    s.object_pose[0] = (cx + (x - cx) * k) as f32;
    s.object_pose[1] += dy as f32;
    s.object_pose[2] = (cz + (f64::from(s.object_pose[2]) - cz) * k) as f32;
    for e in &mut s.object_size_mm {
        *e = (f64::from(*e) * k) as f32;
    }
    s
}

fn push_trial(
    graph: &Graph,
    object: &ObjectSpec,
    seed: u64,
    moving: bool,
    d_mm: f64,
    angle_deg: f64,
    timing: &mut (f64, f64, usize),
) -> Result<bool> {
    let mut rig = Rig::new(graph, object, seed, moving, 0.0)?;
    rig.approach_to(6.0);
    let a = rig.world.scene();
    rig.check(&a)?;
    rig.advance_ms(FRAME_NS / MS);
    let sign = if seed.is_multiple_of(2) { 1.0 } else { -1.0 };
    let b = pushed(&rig.world.scene(), d_mm, angle_deg, sign);
    let hit = rig.check(&b)?.is_some();
    timing.0 += rig.timing.0;
    timing.1 += rig.timing.1;
    timing.2 += rig.timing.2;
    Ok(hit)
}

/// A whole approach checked on every 2nd frame; with `dx_mm` ≠ 0 a fingertip lands on the
/// object and pushes it. Returns (checks, detections, push at the first detection).
fn approach_trial(
    graph: &Graph,
    object: &ObjectSpec,
    seed: u64,
    moving: bool,
    dx_mm: f64,
    timing: &mut (f64, f64, usize),
) -> Result<(usize, usize, Option<f64>)> {
    let mut rig = Rig::new(graph, object, seed, moving, dx_mm)?;
    rig.world.apply_arm(&arm_cmd(ArmCommandKind::Run));
    let (mut checks, mut hits, mut push) = (0, 0, None);
    for k in 0..200u32 {
        rig.advance_ms(FRAME_NS / MS);
        if k % 2 == 1 {
            continue;
        }
        let scene = rig.world.scene();
        if rig.check(&scene)?.is_some() {
            hits += 1;
            if push.is_none() {
                push = Some(rig.world.pushed_mm());
            }
            if dx_mm != 0.0 {
                break;
            }
        }
        checks += 1;
        if rig.world.arm_state().mode == shm_types::ArmMode::Done.code()
            || (dx_mm == 0.0 && rig.tip_clearance_mm() < 2.0)
        {
            break;
        }
    }
    timing.0 += rig.timing.0;
    timing.1 += rig.timing.1;
    timing.2 += rig.timing.2;
    Ok((checks, hits, push))
}

/// Fig. 5's objects: five of the library with different sizes and surfaces (002 §V: "five
/// different test objects").
pub const FIG5_OBJECTS: [&str; 5] = [
    "boiled_egg_a",
    "spring_roll_a",
    "oden_radish_a",
    "rigid_ball",
    "styrofoam_cup",
];

/// Largest number of corrections Fig. 5 counts (its x axis).
pub const FIG5_MAX_CORRECTIONS: u32 = 6;

/// The paper's Fig. 5, accumulated success after at most k = 1, 2, 3, 4 corrections, percent,
/// as its text gives them (§V).
fn fig5_paper(strategy: CorrectionStrategy) -> [f64; 4] {
    match strategy {
        CorrectionStrategy::RandomRotation => [4.0, 4.0, 8.0, 12.0],
        CorrectionStrategy::Translation => [16.0, 40.0, 72.0, 88.0],
        CorrectionStrategy::Rotation => [56.0, 92.0, 100.0, 100.0],
        _ => [60.0, 90.0, 100.0, 100.0],
    }
}

/// One strategy of Fig. 5.
#[derive(Debug, Clone, Serialize)]
pub struct Fig5Row {
    /// Strategy name as the graph file spells it.
    pub strategy: String,
    /// Grasps that collided at least once (the paper's 25).
    pub grasps: usize,
    /// Immediately successful grasps that were skipped, as the paper did.
    pub skipped: usize,
    /// Accumulated success after at most k corrections, k = 0…[`FIG5_MAX_CORRECTIONS`], percent.
    pub accumulated_pct: Vec<f64>,
    /// Grasps that never succeeded within the corrections allowed.
    pub failed: usize,
    /// The paper's accumulated success after 1–4 corrections, percent.
    pub paper_pct: [f64; 4],
}

fn strategy_name(s: CorrectionStrategy) -> &'static str {
    match s {
        CorrectionStrategy::Off => "off",
        CorrectionStrategy::RandomRotation => "random_rotation",
        CorrectionStrategy::Translation => "translation",
        CorrectionStrategy::Rotation => "rotation",
        CorrectionStrategy::Combined => "combined",
    }
}

/// The lock-step cell of one Fig. 5 grasp: the calibrated cell (vision at 320×256) with the
/// collision watch on every 2nd frame, the grasp machine reacting with `strategy`, and a grasp error of `dx_mm`.
fn fig5_cell(
    graph: &Graph,
    object: &ObjectSpec,
    strategy: CorrectionStrategy,
    seed: u64,
    dx_mm: f64,
) -> Result<CellConfig> {
    let mut cfg = CellConfig::from_graph(graph, object, grasp::Sensing::Both, seed)?;
    cfg.world.grasp_error.dx_mm = dx_mm;
    cfg.vision.collision_every = 2;
    cfg.grasp.correction = strategy;
    cfg.grasp.max_corrections = FIG5_MAX_CORRECTIONS;
    cfg.grasp.correction_seed = seed;
    cfg.timeout_ns = 60_000 * MS;
    Ok(cfg)
}

/// Fig. 5's five poses per object: (orientation error about y, degrees; position error
/// along x, millimetres). As on the paper's robot the orientation error dominates (§V), so
/// the lower fingertip comes down on the object's top; the signs alternate so both fingers
/// collide.
pub const FIG5_POSES: [(f64, f64); 5] = [
    (25.0, 5.0),
    (-25.0, -5.0),
    (20.0, 0.0),
    (-30.0, 8.0),
    (15.0, -3.0),
];

/// Fig. 5: for each strategy, 5 objects × [`FIG5_POSES`]; a grasp that succeeds without any
/// correction is skipped and the pose tried again with other placement noise (up to 4 times),
/// as the paper ignored immediately successful attempts.
pub fn fig5(graph: &Graph, seed: u64) -> Result<Vec<Fig5Row>> {
    let lib = world::objects::builtin();
    let mut rows = Vec::new();
    for strategy in [
        CorrectionStrategy::RandomRotation,
        CorrectionStrategy::Translation,
        CorrectionStrategy::Rotation,
        CorrectionStrategy::Combined,
    ] {
        let mut needed: Vec<Option<u32>> = Vec::new();
        let mut skipped = 0;
        for (o, name) in FIG5_OBJECTS.iter().enumerate() {
            let (_, object) = world::objects::find(&lib, name).map_err(|e| anyhow!(e))?;
            for (k, &(tilt_deg, dx_mm)) in FIG5_POSES.iter().enumerate() {
                let mut done = None;
                for attempt in 0..4u64 {
                    let s = seed + 100_000 * o as u64 + 1000 * k as u64 + attempt;
                    let mut cfg = fig5_cell(graph, object, strategy, s, dx_mm)?;
                    cfg.world.grasp_error.tilt_deg = tilt_deg;
                    let out = Cell::new(&cfg)?.run_pick()?;
                    if out.corrections == 0 && out.success {
                        skipped += 1;
                        continue;
                    }
                    done = Some(out.success.then_some(out.corrections));
                    break;
                }
                if let Some(d) = done {
                    needed.push(d);
                }
            }
        }
        let n = needed.len();
        let accumulated_pct = (0..=FIG5_MAX_CORRECTIONS)
            .map(|k| {
                let ok = needed.iter().filter(|d| d.is_some_and(|c| c <= k)).count();
                100.0 * ok as f64 / n.max(1) as f64
            })
            .collect();
        rows.push(Fig5Row {
            strategy: strategy_name(strategy).into(),
            grasps: n,
            skipped,
            accumulated_pct,
            failed: needed.iter().filter(|d| d.is_none()).count(),
            paper_pct: fig5_paper(strategy),
        });
    }
    Ok(rows)
}

/// What the report says besides the tables.
const NOTES: &str = "\
## Where the detector runs

The detector costs one reduction, one Farneback flow at 160×120 and one x-means per check, \
measured above and by `cargo run --release -p deftgrip-vision --example collision_bench` beside \
the paper-000 step at the same size (release build, load average 4 on the 2-core machine: \
detector 8.0 ms on the synthetic grasp scene and 9.9 ms on vtest.avi scaled to 640×480, \
paper-000 step 8.6 ms). It runs \
inside the vision process (`vision::approach::ApproachWatch`, called by \
`processes/vision/src/main.rs`), on every 2nd frame and only in the `Approach` phase, after \
that frame's indexes are published: the indexes of the frame are then never delayed, the next \
frame waits only when index step + check exceed the 33 ms frame period, and in `Approach` no \
index is used yet (contact, IfG and slip matter from `Close` on). A process of its own would \
need a second copy of every frame and the hand mask, and would contend for the same two cores. \
The watch finds the fingertips as the lowest hand pixels either side of the finger split, the \
hand's image motion from its centroid, and the object's size from its box — from the frame \
alone. Tables I and II above call the detector directly with the fingertips from the scene; \
Fig. 5 runs the watch itself.

## Deviations and limits

- In the whole approaches with a 70 mm grasp error the push at detection is the world's \
`pushed_mm`, which counts sideways shoving on the table; a fingertip that lands on the object \
from above presses it first, so the collision is seen before any sideways push (0.0 mm), \
where the paper's slow detector let objects be pushed 1–4 cm.
- The world's camera is orthographic: a push in depth is rendered as a perspective camera \
400 mm away would see it (moved and scaled about the image centre).
- The flow is used only where the structure tensor's smaller eigenvalue is ≥ `min_texture`, \
away from a 4-pixel border (Farneback's border estimates are off even between identical \
frames), and a colliding cluster needs ≥ `min_cluster_px` samples, ≥ `min_cluster_share` \
(0.1) of the samples a square of the object's size holds, and ≥ `min_relative_flow_px` of flow \
relative to the dominant flow — guards against flow noise the paper does not give. The share \
was chosen on real footage (`box.mp4` of opencv-doc, `processes/vision/tests/box_footage.rs`), \
where compression noise gave moving clusters of 10–44 samples and the carried box 224–769. \
Against the count alone (`collision_min_cluster_share = 0` in the graph's vision params, and \
the masks as thresholded), on the same seeds: Tables I and II and the whole approaches are \
unchanged; in Fig. 5 four more first attempts went without a detected collision and held \
anyway (8 skipped instead of 4), and one pose gave no counted grasp in its 4 tries (23 \
grasps instead of 24). The cell's images have no compression noise, so there the guard only \
costs sensitivity.
- Vision's masks are closed and opened before their contours (`mask_close_px` 5, \
`mask_open_px` 3; `docs/vision-offline.md`, \"Mask clean-up\").
- x-means' λ (`xmeans.penalty`, 1 = the standard BIC) trades the number of clusters against \
their variance; larger λ, fewer and wider clusters.
- Fig. 5: the world's hand is planar, so a rotation acts about y (the axis across the image) \
only; `random_rotation`'s axis is drawn on the sphere and only its y part turns the hand. The \
grip of a turned hand is modelled as an untilted hand at the pads' midpoint that engages only \
when both pads are at the object's height. A fingertip that lands on the object shoves it out \
from under the finger at once (the world's push model), so the object a correction aims at has \
already moved by up to the finger's overlap.
";

/// Runs every table.
pub fn run(opts: &Paper002Options) -> Result<Report> {
    let lib = world::objects::builtin();
    let (_, object) = world::objects::find(&lib, &opts.object).map_err(|e| anyhow!(e))?;
    let object = object.clone();
    let mut rows = Vec::new();
    let mut timing = (0.0, 0.0, 0usize);
    for moving in [false, true] {
        for (d, paper) in [(2.0, 76.0), (5.0, 92.0), (10.0, 96.0)] {
            let mut hit = 0;
            for r in 0..opts.reps {
                let seed = opts.seed + 1000 * d as u64 + r as u64;
                hit += usize::from(push_trial(
                    &opts.graph,
                    &object,
                    seed,
                    moving,
                    d,
                    0.0,
                    &mut timing,
                )?);
            }
            rows.push(Row {
                table: "I".into(),
                condition: format!("{d} mm"),
                moving_camera: moving,
                trials: opts.reps,
                detected: hit,
                checks: opts.reps,
                paper_pct: Some(paper),
                push_mm: None,
            });
        }
        for (angle, paper) in [(0.0, 92.0), (45.0, 96.0), (70.0, 84.0), (90.0, 72.0)] {
            let mut hit = 0;
            for r in 0..opts.reps {
                let seed = opts.seed + 7000 + 100 * angle as u64 + r as u64;
                hit += usize::from(push_trial(
                    &opts.graph,
                    &object,
                    seed,
                    moving,
                    5.0,
                    angle,
                    &mut timing,
                )?);
            }
            rows.push(Row {
                table: "II".into(),
                condition: format!("{angle}°"),
                moving_camera: moving,
                trials: opts.reps,
                detected: hit,
                checks: opts.reps,
                paper_pct: Some(paper),
                push_mm: None,
            });
        }
        let (mut checks, mut hits, mut approaches_hit) = (0, 0, 0);
        for r in 0..opts.reps {
            let (c, h, _) = approach_trial(
                &opts.graph,
                &object,
                opts.seed + 9000 + r as u64,
                moving,
                0.0,
                &mut timing,
            )?;
            checks += c;
            hits += h;
            approaches_hit += usize::from(h > 0);
        }
        rows.push(Row {
            table: "false".into(),
            condition: format!("collision-free approach ({approaches_hit} of them with any)"),
            moving_camera: moving,
            trials: opts.reps,
            detected: hits,
            checks,
            paper_pct: None,
            push_mm: None,
        });
        let (mut found, mut pushes) = (0, Vec::new());
        for r in 0..opts.reps {
            let (_, h, p) = approach_trial(
                &opts.graph,
                &object,
                opts.seed + 11000 + r as u64,
                moving,
                70.0,
                &mut timing,
            )?;
            if h > 0 {
                found += 1;
                pushes.extend(p);
            }
        }
        rows.push(Row {
            table: "loop".into(),
            condition:
                "approach with a 70 mm grasp error (the open left fingertip lands on the object)"
                    .into(),
            moving_camera: moving,
            trials: opts.reps,
            detected: found,
            checks: opts.reps,
            paper_pct: None,
            push_mm: (!pushes.is_empty()).then(|| pushes.iter().sum::<f64>() / pushes.len() as f64),
        });
    }
    let n = timing.2.max(1) as f64;
    let check_ms = (timing.0 + timing.1) / n;
    Ok(Report {
        object: object.name.clone(),
        rows,
        check_ms,
        flow_ms: timing.0 / n,
        cluster_ms: timing.1 / n,
        fps: 1e3 / check_ms.max(1e-9),
        checks_timed: timing.2,
        fig5: fig5(&opts.graph, opts.seed)?,
    })
}

fn pct(k: usize, n: usize) -> String {
    if n == 0 {
        "–".into()
    } else {
        format!("{:.0} %", 100.0 * k as f64 / n as f64)
    }
}

impl Report {
    /// The Markdown report.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "# Paper 002 on the simulated cell\n");
        let _ = writeln!(
            s,
            "Visual collision detection (paper 002 §III) at 640×480, object `{}`, written by \
             `deftgrip trials --paper 002`. A push trial: the hand stops 6 mm above the object, \
             one frame is checked, one frame period (33 ms) later the object is displaced and \
             the next frame is checked (§V). Depth pushes are rendered as a perspective camera \
             400 mm away would see them (the world's camera is orthographic).\n",
            self.object
        );
        for (table, title) in [
            (
                "I",
                "Table I — detection rate by push distance (in the image plane)",
            ),
            (
                "II",
                "Table II — detection rate by angle between push (5 mm) and image plane",
            ),
        ] {
            let _ = writeln!(s, "## {title}\n");
            let _ = writeln!(s, "| push | paper | fixed camera | moving camera |");
            let _ = writeln!(s, "|---|---|---|---|");
            let fixed: Vec<&Row> = self
                .rows
                .iter()
                .filter(|r| r.table == table && !r.moving_camera)
                .collect();
            for f in fixed {
                let m = self
                    .rows
                    .iter()
                    .find(|r| r.table == table && r.moving_camera && r.condition == f.condition);
                let _ = writeln!(
                    s,
                    "| {} | {:.0} % | {} ({}/{}) | {} |",
                    f.condition,
                    f.paper_pct.unwrap_or(0.0),
                    pct(f.detected, f.trials),
                    f.detected,
                    f.trials,
                    m.map_or("–".into(), |m| format!(
                        "{} ({}/{})",
                        pct(m.detected, m.trials),
                        m.detected,
                        m.trials
                    ))
                );
            }
            let _ = writeln!(s);
        }
        let _ = writeln!(s, "## Whole approaches\n");
        let _ = writeln!(s, "| approaches | camera | result |");
        let _ = writeln!(s, "|---|---|---|");
        for r in self
            .rows
            .iter()
            .filter(|r| r.table == "false" || r.table == "loop")
        {
            let cam = if r.moving_camera { "moving" } else { "fixed" };
            let result = if r.table == "false" {
                format!(
                    "{} false detections in {} checks ({})",
                    r.detected,
                    r.checks,
                    pct(r.detected, r.checks)
                )
            } else {
                format!(
                    "{} of {} detected; mean push at detection {}",
                    r.detected,
                    r.trials,
                    r.push_mm.map_or("–".into(), |p| format!("{p:.1} mm"))
                )
            };
            let _ = writeln!(s, "| {} × {} | {cam} | {result} |", r.trials, r.condition);
        }
        let _ = writeln!(s);
        self.fig5_markdown(&mut s);
        s.push_str(NOTES);
        let _ = writeln!(
            s,
            "\n## Detector rate (wall clock)\n\nThe only figures of this report that vary from \
             run to run. {:.2} ms per check at 640×480 ({:.2} ms reduction and \
             Farneback flow at 160×120, {:.2} ms sampling, x-means and the area test) over {} \
             checks: {:.0} checks per second (the paper: 2–3 frames per second). Debug or \
             release as the trials binary was built; timed on a shared 2-core machine.",
            self.check_ms, self.flow_ms, self.cluster_ms, self.checks_timed, self.fps
        );
        s
    }

    fn fig5_markdown(&self, s: &mut String) {
        let _ = writeln!(
            s,
            "## Fig. 5 — accumulated success against the number of corrections\n\n\
             The whole pick on the virtual cell of `launch/graphs/sim-cell.toml` \
             (`launch/src/lockstep.rs`, the graph's params and measured delays): vision at 320×256 with \
             the collision watch (`vision::approach::ApproachWatch`, the code the vision process \
             runs) on every 2nd approach frame, the grasp machine's reaction (retreat 2 cm, a second \
             2 cm retreat applying half the offset, the full offset kept for the next approach; 002 \
             §IV-B) and the world's hand turned by the offsets. Objects: {}; five poses each with an \
             orientation error about y of ±15–30° and a position error of up to 8 mm (`FIG5_POSES`), \
             so that the lower fingertip lands on the object; a grasp that succeeded without a \
             correction was skipped and the pose tried again, as the paper did (a pose that \
             succeeded at once in all 4 tries adds no grasp, so there can be fewer than 25). \
             Success: lifted, \
             carried and not dropped, judged by the world. Percent of the grasps that succeeded after \
             at most k corrections (paper's figure in brackets, from its text, k = 1–4). Plot: \
             `paper-002-fig5.png`.\n",
            FIG5_OBJECTS.join(", ")
        );
        let ks: Vec<String> = (0..=FIG5_MAX_CORRECTIONS)
            .map(|k| format!("k ≤ {k}"))
            .collect();
        let _ = writeln!(
            s,
            "| strategy | grasps | {} | never | skipped |",
            ks.join(" | ")
        );
        let _ = writeln!(
            s,
            "|---|---|{}---|---|",
            "---|".repeat(FIG5_MAX_CORRECTIONS as usize + 1)
        );
        for r in &self.fig5 {
            let cells: Vec<String> = r
                .accumulated_pct
                .iter()
                .enumerate()
                .map(|(k, p)| match k {
                    1..=4 => format!("{p:.0} % ({:.0} %)", r.paper_pct[k - 1]),
                    _ => format!("{p:.0} %"),
                })
                .collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} |",
                r.strategy,
                r.grasps,
                cells.join(" | "),
                r.failed,
                r.skipped
            );
        }
        let _ = writeln!(s);
    }

    /// Fig. 5 as a PNG: one line per strategy, and the paper's points (k = 1–4) beside it.
    pub fn fig5_plot(&self, path: &Path) -> Result<()> {
        let mut series = Vec::new();
        for r in &self.fig5 {
            series.push(crate::plot::Series {
                label: r.strategy.replace('_', " "),
                points: r
                    .accumulated_pct
                    .iter()
                    .enumerate()
                    .map(|(k, p)| (k as f64, *p))
                    .collect(),
            });
        }
        for r in &self.fig5 {
            series.push(crate::plot::Series {
                label: format!("{} (paper)", r.strategy.replace('_', " ")),
                points: r
                    .paper_pct
                    .iter()
                    .enumerate()
                    .map(|(k, p)| ((k + 1) as f64, *p))
                    .collect(),
            });
        }
        crate::plot::lines(
            path,
            "Paper 002 Fig. 5 on the simulated cell",
            "corrections (at most)",
            "successful grasps, %",
            &series,
        )
    }

    /// Writes the Markdown, the JSON and the Fig. 5 plot into `results`.
    pub fn write(&self, results: &Path) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(results)
            .with_context(|| format!("creating {}", results.display()))?;
        let md = results.join("paper-002.md");
        std::fs::write(&md, self.markdown())
            .with_context(|| format!("writing {}", md.display()))?;
        let json = results.join("paper-002.json");
        std::fs::write(&json, serde_json::to_string_pretty(self)?)
            .with_context(|| format!("writing {}", json.display()))?;
        let png = results.join("paper-002-fig5.png");
        self.fig5_plot(&png)?;
        Ok(vec![md, json, png])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pushes_in_the_plane_and_in_depth() {
        let mut s = SceneState::zeroed();
        s.camera = [60.0, 60.0, 0.4375, 0.0];
        s.object_pose = [100.0, 0.0, 20.0, 0.0, 0.0, 0.0];
        s.object_size_mm = [50.0, 50.0, 40.0];
        // 0°: 5 mm along −x, nothing else changes.
        let p = pushed(&s, 5.0, 0.0, -1.0);
        assert!((p.object_pose[0] - 95.0).abs() < 1e-5 && p.object_size_mm == s.object_size_mm);
        // 90°: 5 mm away from the camera, k = 400 / 405 = 0.987654: x = 60 + 40 k = 99.5062,
        // z = 60 − 40 k = 20.4938, width 50 k = 49.3827, y + 5.
        let p = pushed(&s, 5.0, 90.0, 1.0);
        assert!(
            (p.object_pose[0] - 99.5062).abs() < 1e-3,
            "{:?}",
            p.object_pose
        );
        assert!((p.object_pose[2] - 20.4938).abs() < 1e-3);
        assert!((p.object_size_mm[0] - 49.3827).abs() < 1e-3);
        assert!((p.object_pose[1] - 5.0).abs() < 1e-5);
    }
}
