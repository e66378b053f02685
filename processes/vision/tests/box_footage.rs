//! Paper 000's segmentation and paper 002's collision watch on real footage of a hand carrying
//! an object: `box.mp4` and `cup.mp4` of Debian's `opencv-doc` package (decompressed here from
//! the package's `.gz`), with frame ranges labelled by eye in `tests/box_mp4.toml` and
//! `tests/cup_mp4.toml`. The watch runs as the live vision process runs it (`ApproachWatch`,
//! every 2nd frame, default settings); the colours are the labels files'. The one setting
//! chosen on footage, `min_cluster_share`, was chosen on `box.mp4`; `cup.mp4` is the clip
//! nothing was chosen on.
//!
//! - while the hand carries the box, the watch finds a cluster moving against the still scene,
//!   moving the way the box moves; while everything is still, it finds none; the segmentation
//!   finds the box in every frame;
//! - on the cup, the segmentation finds it in every frame and the watch finds nothing moving
//!   while it is held still; following the swung cup is beyond the method (see the test).

use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use serde::Deserialize;
use shm_types::{FrameHeader, Phase, PixelFormat, Stamp};
use vision::approach::ApproachWatch;
use vision::{HsvRanges, Vision, VisionParams};

const DOC: &str = "/usr/share/doc/opencv-doc/opencv4/html";

#[derive(Debug, Deserialize)]
struct Colours {
    hand_hsv: HsvRanges,
    object_hsv: HsvRanges,
}

#[derive(Debug, Deserialize)]
struct Range {
    from: u64,
    to: u64,
    #[allow(dead_code)]
    what: String,
}

#[derive(Debug, Deserialize)]
struct Labels {
    colours: Colours,
    still: Vec<Range>,
    carrying: Vec<Range>,
}

fn labels(file: &str) -> Labels {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join(file);
    toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

/// opencv-doc's `gz` (e.g. `box.mp4.gz`), decompressed into `dir`.
fn decompress(gz: &str, dir: &Path) -> PathBuf {
    let from = Path::new(DOC).join(gz);
    assert!(
        from.is_file(),
        "{} is missing: install Debian's opencv-doc package (apt-get install opencv-doc)",
        from.display()
    );
    let out = dir.join(gz.trim_end_matches(".gz"));
    let file = std::fs::File::create(&out).unwrap();
    let status = std::process::Command::new("gzip")
        .arg("-dc")
        .arg(&from)
        .stdout(file)
        .status()
        .expect("gzip runs");
    assert!(status.success(), "gzip -dc {}: {status}", from.display());
    out
}

/// What one checked frame gave.
#[derive(Debug)]
struct Checked {
    frame: u64,
    moving: Option<vision::collision::Moving>,
    /// The box centroid's displacement since the previous check, pixels.
    box_moved: [f32; 2],
}

/// What the watch found over a clip, against its labels.
#[derive(Debug)]
struct Outcome {
    frames: u64,
    checks: usize,
    /// Frames without the object (fewer than 10 000 px), with the area found.
    missing: Vec<(u64, u32)>,
    carrying: usize,
    /// Carrying checks with a moving cluster.
    seen: usize,
    /// Carrying checks where the object moved 2 px or more, and of those the ones whose moving
    /// cluster moved within 45° of it.
    directed: usize,
    agree: usize,
    still: usize,
    /// Moving clusters in still checks: frame, samples, flow.
    false_moving: Vec<(u64, u32, vision::indexes::Uv)>,
}

/// Runs the watch as the vision process does (every frame the approach, every 2nd checked)
/// over `name.gz` of opencv-doc, with `name`'s labels (`tests/<stem>_mp4.toml`).
fn watch_over(gz: &str, labels_file: &str) -> Outcome {
    let labels = labels(labels_file);
    let dir = tempfile::tempdir().unwrap();
    let path = decompress(gz, dir.path());
    let mut cap = VideoCapture::from_file(path.to_str().unwrap(), videoio::CAP_FFMPEG).unwrap();
    assert!(cap.is_opened().unwrap(), "FFmpeg opens {}", path.display());
    let (w, h) = (
        cap.get(videoio::CAP_PROP_FRAME_WIDTH).unwrap() as u32,
        cap.get(videoio::CAP_PROP_FRAME_HEIGHT).unwrap() as u32,
    );
    let params = VisionParams {
        width_px: w,
        height_px: h,
        hand_hsv: labels.colours.hand_hsv.clone(),
        object_hsv: labels.colours.object_hsv.clone(),
        ..VisionParams::default()
    };
    let mut vision = Vision::new(&params).unwrap();
    let mut watch =
        ApproachWatch::new(&params.collision_params(), params.collision_every, &vision).unwrap();
    let (mut checked, mut missing) = (Vec::new(), Vec::new());
    let mut last_box: Option<[f32; 2]> = None;
    let mut frame = Mat::default();
    let mut k = 0u64;
    while cap.read(&mut frame).unwrap() {
        let header = FrameHeader {
            stamp: Stamp {
                seq: k + 1,
                origin_ns: k * 33_333_333,
                ..Stamp::default()
            },
            frame_index: k,
            width_px: w,
            height_px: h,
            stride_bytes: w * 3,
            pixel_format: PixelFormat::Bgr8.code(),
            ..FrameHeader::default()
        };
        let out = vision
            .step(&frame, &header, header.stamp.origin_ns, Phase::Approach)
            .unwrap();
        let ix = out.indexes;
        if ix.object_area_px < 10_000 {
            missing.push((k, ix.object_area_px));
        }
        let before = watch.checks();
        watch.step(&frame, &vision, &ix, Phase::Approach).unwrap();
        let now = ix.object_centroid_px;
        if watch.checks() > before {
            let c = watch.last_check().unwrap();
            let prev = last_box.unwrap_or(now);
            checked.push(Checked {
                frame: k,
                moving: c.moving,
                box_moved: [now[0] - prev[0], now[1] - prev[1]],
            });
        }
        if k.is_multiple_of(u64::from(params.collision_every)) {
            last_box = Some(now);
        }
        k += 1;
    }
    if std::env::var_os("DEFTGRIP_TRACE").is_some() {
        for c in &checked {
            eprintln!(
                "{} {:?} {:?}",
                c.frame,
                c.moving.map(|m| (m.samples, m.flow)),
                c.box_moved
            );
        }
    }
    let within = |ranges: &[Range], f: u64| ranges.iter().any(|r| (r.from..=r.to).contains(&f));
    let still: Vec<&Checked> = checked
        .iter()
        .filter(|c| within(&labels.still, c.frame))
        .collect();
    let carrying: Vec<&Checked> = checked
        .iter()
        .filter(|c| within(&labels.carrying, c.frame))
        .collect();
    let (mut agree, mut directed) = (0, 0);
    for c in &carrying {
        let [du, dv] = c.box_moved;
        if du.hypot(dv) < 2.0 {
            continue;
        }
        directed += 1;
        if let Some(m) = c.moving {
            let cos = (m.flow.u * du + m.flow.v * dv) / (m.flow.u.hypot(m.flow.v) * du.hypot(dv));
            if cos > std::f32::consts::FRAC_1_SQRT_2 {
                agree += 1;
            }
        }
    }
    let out = Outcome {
        frames: k,
        checks: checked.len(),
        missing,
        carrying: carrying.len(),
        seen: carrying.iter().filter(|c| c.moving.is_some()).count(),
        directed,
        agree,
        still: still.len(),
        false_moving: still
            .iter()
            .filter_map(|c| c.moving.map(|m| (c.frame, m.samples, m.flow)))
            .collect(),
    };
    eprintln!(
        "{gz}: {} frames, {} checks; carrying {}: moving cluster in {}, its flow within 45° of \
         the object's motion in {} of {}; still {}: moving cluster in {}; object missing in {} frames",
        out.frames,
        out.checks,
        out.carrying,
        out.seen,
        out.agree,
        out.directed,
        out.still,
        out.false_moving.len(),
        out.missing.len()
    );
    out
}

/// The claims of the module docs, for one clip.
fn assert_watch(o: &Outcome) {
    assert!(
        o.missing.is_empty(),
        "the object (≥ 10 000 px) was not found in {} frames: {:?}",
        o.missing.len(),
        &o.missing[..o.missing.len().min(10)]
    );
    assert!(
        o.false_moving.is_empty(),
        "a moving cluster while all is still: {:?}",
        o.false_moving
    );
    assert!(
        o.seen * 10 >= o.carrying * 9,
        "a moving cluster in only {} of {} carrying checks",
        o.seen,
        o.carrying
    );
    assert!(
        o.agree * 10 >= o.directed * 8,
        "the moving cluster moved as the object did in only {} of {} checks",
        o.agree,
        o.directed
    );
}

/// `box.mp4`: the clip the share of [`vision::collision::CollisionParams::min_cluster_share`] was chosen on.
#[test]
fn the_watch_sees_the_carried_box_move_and_nothing_while_all_is_still() {
    let o = watch_over("box.mp4.gz", "box_mp4.toml");
    assert_eq!(o.frames, 455, "box.mp4 has 455 frames");
    assert!(o.carrying > 100 && o.still > 30, "{o:?}");
    assert_watch(&o);
}

/// `cup.mp4`: nothing was chosen on it. The segmentation finds the cup in every frame and the
/// watch sees nothing move while the cup is held still. What it does not do is follow the
/// swung cup: before the blank wall the cup holds most of the textured samples, so the
/// dominant flow paper 002 subtracts as the scene's is largely the cup's own, and its tilt
/// spreads the rest over several clusters (a moving cluster in 17 of 43 carrying checks).
/// That is measured and printed here, not asserted; `docs/vision-offline.md` says it.
#[test]
fn on_the_swung_cup_the_object_is_found_and_nothing_moves_while_it_is_held_still() {
    let o = watch_over("cup.mp4.gz", "cup_mp4.toml");
    assert_eq!(o.frames, 217, "cup.mp4 has 217 frames");
    assert!(o.carrying > 30 && o.still > 5, "{o:?}");
    assert!(
        o.missing.is_empty(),
        "the cup was not found in {:?}",
        o.missing
    );
    assert!(
        o.false_moving.is_empty(),
        "a moving cluster while the cup is held still: {:?}",
        o.false_moving
    );
}
