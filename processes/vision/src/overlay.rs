//! Annotated frames like Figs. 4–5 of paper 000: hand contours blue, object contour red,
//! overlapping contour pixels magenta, finger centroids blue dots, hand centroid green, object
//! centroid a red circle, tracked contour points red, the object's bounding box orange, and the
//! index values as text; and [`draw_collision`] for paper 002's watch.

use opencv::core::{self, Mat, Point, Rect, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use shm_types::VisionIndexes;

use crate::approach::ApproachWatch;
use crate::indexes::Uv;
use crate::{FrameFormat, Vision, VisionError};

/// A colour given as (B, G, R), swapped for RGB frames.
fn colour(format: FrameFormat, bgr: [f64; 3]) -> Scalar {
    match format {
        FrameFormat::Bgr8 => Scalar::new(bgr[0], bgr[1], bgr[2], 0.0),
        FrameFormat::Rgb8 => Scalar::new(bgr[2], bgr[1], bgr[0], 0.0),
    }
}

fn point(p: Uv) -> Point {
    Point::new(p.u.round() as i32, p.v.round() as i32)
}

/// Draws the last frame's findings of `vision` over `frame` into `out` (same size and format).
pub fn draw(
    vision: &Vision,
    frame: &(impl MatTraitConst + core::ToInputArray),
    indexes: &VisionIndexes,
    out: &mut Mat,
) -> Result<(), VisionError> {
    let f = vision.params().format;
    let blue = colour(f, [255.0, 0.0, 0.0]);
    let red = colour(f, [0.0, 0.0, 255.0]);
    let magenta = colour(f, [255.0, 0.0, 255.0]);
    let green = colour(f, [0.0, 200.0, 0.0]);
    let orange = colour(f, [0.0, 165.0, 255.0]);
    let white = colour(f, [255.0, 255.0, 255.0]);
    let black = colour(f, [0.0, 0.0, 0.0]);
    frame.copy_to(out)?;
    let none = core::no_array();
    imgproc::draw_contours(
        out,
        vision.hand_contours(),
        -1,
        blue,
        1,
        imgproc::LINE_8,
        &none,
        i32::MAX,
        Point::default(),
    )?;
    imgproc::draw_contours(
        out,
        vision.object_contours(),
        -1,
        red,
        1,
        imgproc::LINE_8,
        &none,
        i32::MAX,
        Point::default(),
    )?;
    out.set_to(&magenta, vision.overlap_mask())?;
    let m = vision.measurements();
    if m.object_found {
        let b = m.object_bbox;
        imgproc::rectangle(
            out,
            Rect::new(b.x, b.y, b.width, b.height),
            orange,
            1,
            imgproc::LINE_8,
            0,
        )?;
        for (p, ok) in vision.tracked_points() {
            if ok {
                imgproc::circle(
                    out,
                    Point::new(p.x.round() as i32, p.y.round() as i32),
                    1,
                    red,
                    imgproc::FILLED,
                    imgproc::LINE_8,
                    0,
                )?;
            }
        }
        imgproc::circle(out, point(m.object), 5, red, 2, imgproc::LINE_AA, 0)?;
    }
    if m.hand_found {
        imgproc::circle(
            out,
            point(m.left),
            4,
            blue,
            imgproc::FILLED,
            imgproc::LINE_AA,
            0,
        )?;
        imgproc::circle(
            out,
            point(m.right),
            4,
            blue,
            imgproc::FILLED,
            imgproc::LINE_AA,
            0,
        )?;
        imgproc::circle(
            out,
            point(m.hand),
            4,
            green,
            imgproc::FILLED,
            imgproc::LINE_AA,
            0,
        )?;
        if m.object_found {
            imgproc::line(
                out,
                point(m.hand),
                point(m.object),
                black,
                1,
                imgproc::LINE_AA,
                0,
            )?;
        }
    }
    let contact = if indexes.flags & VisionIndexes::CONTACT != 0 {
        "contact"
    } else {
        "no contact"
    };
    let lines = [
        format!(
            "seq {}  overlap {} px  {contact}",
            indexes.frame_seq, indexes.overlap_px
        ),
        format!(
            "IfG1 {:.2}  IfG2 {:.2}  IfG3 {:.2}  IfG4 {:.3}",
            indexes.ifg[0], indexes.ifg[1], indexes.ifg[2], indexes.ifg[3]
        ),
        format!(
            "l_diff {:.1}  h_diff {:.1}  H {}  O {}  pts {}",
            indexes.l_diff_px,
            indexes.h_diff_px,
            indexes.hand_area_px,
            indexes.object_area_px,
            indexes.tracked_points
        ),
    ];
    text(out, &lines, black, white)
}

/// `lines` in white on black outline at the top left of `out`.
fn text(out: &mut Mat, lines: &[String], black: Scalar, white: Scalar) -> Result<(), VisionError> {
    let scale = (f64::from(out.cols()) / 1000.0).max(0.4);
    for (i, text) in lines.iter().enumerate() {
        let org = Point::new(8, ((i as f64 + 1.0) * 26.0 * scale / 0.6).round() as i32);
        for (colour, thickness) in [(black, 3), (white, 1)] {
            imgproc::put_text(
                out,
                text,
                org,
                imgproc::FONT_HERSHEY_SIMPLEX,
                scale,
                colour,
                thickness,
                imgproc::LINE_AA,
                false,
            )?;
        }
    }
    Ok(())
}

/// Cluster colours (B, G, R) after the dominant cluster's grey.
const PALETTE: [[f64; 3]; 6] = [
    [0.0, 255.0, 255.0],
    [255.0, 0.0, 255.0],
    [0.0, 255.0, 0.0],
    [255.0, 255.0, 0.0],
    [0.0, 128.0, 255.0],
    [255.0, 128.0, 128.0],
];

/// Draws the collision watch's last check over `frame` into `out` (same size and format), like
/// Fig. 5 of paper 002: the hand's contours blue, every flow sample a dot coloured by its
/// x-means cluster (the dominant, static one grey), the moving cluster's flow an arrow from its
/// centroid (×4), the area ahead of the hand yellow (red with a collision, whose finger is
/// ringed), the fingertips cyan, the hand's motion a green arrow, and the figures as text.
pub fn draw_collision(
    watch: &ApproachWatch,
    vision: &Vision,
    frame: &(impl MatTraitConst + core::ToInputArray),
    out: &mut Mat,
) -> Result<(), VisionError> {
    let f = vision.params().format;
    let c = |bgr: [f64; 3]| colour(f, bgr);
    let (white, black) = (c([255.0; 3]), c([0.0; 3]));
    frame.copy_to(out)?;
    imgproc::draw_contours(
        out,
        vision.hand_contours(),
        -1,
        c([255.0, 0.0, 0.0]),
        1,
        imgproc::LINE_8,
        &core::no_array(),
        i32::MAX,
        Point::default(),
    )?;
    let Some(check) = watch.last_check() else {
        return text(out, &["no check yet".to_string()], black, white);
    };
    let d = watch.detector();
    let (labels, positions) = (d.clustering().labels(), d.sample_positions());
    let scale = d.params().scale as f32;
    let moving = check.moving.map(|m| m.label);
    if check.clusters > 0 && labels.len() == positions.len() {
        let sizes = d.clustering().sizes();
        let dominant = (0..sizes.len()).max_by_key(|&j| sizes[j]).unwrap_or(0);
        for (pos, &l) in positions.iter().zip(labels) {
            let l = usize::from(l);
            let col = if l == dominant {
                c([140.0, 140.0, 140.0])
            } else {
                c(PALETTE[l % PALETTE.len()])
            };
            let at = Uv::new(
                (f32::from(pos[0]) + 0.5) * scale,
                (f32::from(pos[1]) + 0.5) * scale,
            );
            let r = if Some(l as u32) == moving { 2 } else { 1 };
            imgproc::circle(out, point(at), r, col, imgproc::FILLED, imgproc::LINE_8, 0)?;
        }
    }
    let [x, y, w, h] = check.area;
    let area_colour = if check.collision.is_some() {
        c([0.0, 0.0, 255.0])
    } else {
        c([0.0, 255.0, 255.0])
    };
    imgproc::rectangle(
        out,
        Rect::new(x, y, w, h),
        area_colour,
        2,
        imgproc::LINE_8,
        0,
    )?;
    if let Some(view) = watch.last_view() {
        for (i, tip) in view.fingertips.iter().enumerate() {
            imgproc::circle(
                out,
                point(*tip),
                4,
                c([255.0, 255.0, 0.0]),
                imgproc::FILLED,
                imgproc::LINE_AA,
                0,
            )?;
            if check.collision.is_some_and(|h| h.finger as usize == i) {
                imgproc::circle(out, point(*tip), 10, area_colour, 2, imgproc::LINE_AA, 0)?;
            }
        }
        let n = view.motion.u.hypot(view.motion.v).max(1e-6);
        let tip = Uv::new(
            view.hand.u + 30.0 * view.motion.u / n,
            view.hand.v + 30.0 * view.motion.v / n,
        );
        imgproc::arrowed_line(
            out,
            point(view.hand),
            point(tip),
            c([0.0, 200.0, 0.0]),
            2,
            imgproc::LINE_AA,
            0,
            0.25,
        )?;
    }
    if let Some(m) = check.moving {
        let tip = Uv::new(m.centroid.u + 4.0 * m.flow.u, m.centroid.v + 4.0 * m.flow.v);
        imgproc::arrowed_line(
            out,
            point(m.centroid),
            point(tip),
            c(PALETTE[m.label as usize % PALETTE.len()]),
            2,
            imgproc::LINE_AA,
            0,
            0.25,
        )?;
    }
    let mut lines = vec![format!(
        "clusters {}  samples {}  scene flow {:.1}, {:.1} px",
        check.clusters, check.samples, check.global.u, check.global.v
    )];
    lines.push(match check.moving {
        Some(m) => format!(
            "moving: {} samples, {:.1}, {:.1} px at {:.0}, {:.0}",
            m.samples, m.flow.u, m.flow.v, m.centroid.u, m.centroid.v
        ),
        None => "moving: none".to_string(),
    });
    lines.push(match check.collision {
        Some(h) => format!(
            "COLLISION finger {}  a/n {:.2} ({}/{})",
            h.finger, h.ratio, h.inside, h.total
        ),
        None => "no collision".to_string(),
    });
    text(out, &lines, black, white)
}
