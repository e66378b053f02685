//! [`Vision`]: one frame in, the indexes of paper 000 and its events out.
//!
//! Stages, each timed into [`Vision::stage_ns`]: HSV conversion; hand and object thresholds;
//! regions, contours, areas, centroids and the contour overlap (§III-C); Lucas–Kanade on the
//! object's contour points (IfG3); the indexes and the decisions (§III-D, §III-E).

use std::time::Instant;

use opencv::core::{self, Mat, Point, Point2f, Rect, Scalar, Size, TermCriteria, Vec3b, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::video;
use shm_types::{FrameHeader, Phase, Stamp, VisionEvent, VisionEventKind, VisionIndexes};

use crate::indexes::{self, StopRule, Uv};
use crate::params::{FrameFormat, HsvRange, HsvRanges, VisionParams};
use crate::{FrameMismatch, VisionError};

/// Index of each stage in [`Vision::stage_ns`] (and in `Health::stage_ns`).
pub mod stage {
    /// HSV conversion.
    pub const HSV: usize = 0;
    /// Hand and object thresholds, and the masks' opening and closing.
    pub const THRESHOLD: usize = 1;
    /// Regions, contours, areas, centroids, overlap.
    pub const CONTOURS: usize = 2;
    /// Grey conversion and Lucas–Kanade.
    pub const FLOW: usize = 3;
    /// Indexes and decisions.
    pub const INDEXES: usize = 4;
    /// Number of stages.
    pub const COUNT: usize = 5;
}

/// Most events one frame can raise (contact, stop, slip, rotation).
pub const MAX_EVENTS: usize = 4;

/// What one frame measured, before any index is formed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurements {
    /// A hand region was found.
    pub hand_found: bool,
    /// An object region was found.
    pub object_found: bool,
    /// Left finger centroid (hand pixels left of the split column).
    pub left: Uv,
    /// Right finger centroid.
    pub right: Uv,
    /// Hand centroid: the midpoint of the finger centroids (§III-E).
    pub hand: Uv,
    /// Object centroid.
    pub object: Uv,
    /// H(t), hand pixels.
    pub hand_area_px: u32,
    /// O(t), object pixels.
    pub object_area_px: u32,
    /// Object bounding box.
    pub object_bbox: Rect,
    /// Pixels where the hand and object contours overlap.
    pub overlap_px: u32,
    /// Contour points tracked from the previous frame.
    pub tracked_points: u32,
}

/// The outcome of one [`Vision::step`].
#[derive(Debug, Clone, Copy)]
pub struct StepOutput {
    /// Published for every frame.
    pub indexes: VisionIndexes,
    events: [VisionEvent; MAX_EVENTS],
    n_events: usize,
}

impl StepOutput {
    /// The events this frame raised, in the order contact, stop-closing, slip, rotation.
    pub fn events(&self) -> &[VisionEvent] {
        &self.events[..self.n_events]
    }

    fn push(&mut self, kind: VisionEventKind, index: u32, value: f32, threshold: f32) {
        if self.n_events < MAX_EVENTS {
            self.events[self.n_events] = VisionEvent {
                stamp: self.indexes.stamp,
                frame_seq: self.indexes.frame_seq,
                kind: kind.code(),
                index,
                value,
                threshold,
            };
            self.n_events += 1;
        }
    }
}

/// State of one grasp: what is latched at contact and at the start of transport.
#[derive(Debug, Clone, Copy, Default)]
struct GraspState {
    phase: Option<Phase>,
    contact: bool,
    /// H(0), latched at contact (eq. 6).
    hand_area_at_contact: u32,
    frames_below: u32,
    stop_sent: bool,
    /// l(0) and h(0) (eqs. 7–8), set at the start of transport and after each tightening.
    reference: Option<(f32, f32)>,
    rereference: bool,
    /// No reference is taken from a frame captured before this (the hand is applying a raise).
    settle_until_ns: u64,
    slip_armed: bool,
    rotation_armed: bool,
}

/// Paper 000's vision, one frame at a time. Buffers are allocated in [`Vision::new`] and reused.
#[derive(Debug)]
pub struct Vision {
    params: VisionParams,
    rule: StopRule,
    hsv: Mat,
    hand_raw: Mat,
    object_raw: Mat,
    wrap_tmp: Mat,
    /// One range's pixels, before they join the union of a region's ranges.
    range_tmp: Mat,
    hand_mask: Mat,
    object_mask: Mat,
    hand_lines: Mat,
    object_lines: Mat,
    hand_thick: Mat,
    object_thick: Mat,
    overlap: Mat,
    gray: Mat,
    prev_gray: Mat,
    have_prev_gray: bool,
    kernel: Mat,
    clean_up: CleanUp,
    contours: Vector<Vector<Point>>,
    hand_contours: Vector<Vector<Point>>,
    object_contours: Vector<Vector<Point>>,
    prev_points: Vector<Point2f>,
    next_points: Vector<Point2f>,
    status: Vector<u8>,
    errors: Vector<f32>,
    u_prev: Vec<f32>,
    u_next: Vec<f32>,
    tracked: Vec<bool>,
    criteria: TermCriteria,
    previous: Option<Measurements>,
    last: Measurements,
    grasp: GraspState,
    /// Duration of each stage of the last step, nanoseconds (see [`stage`]).
    pub stage_ns: [u32; stage::COUNT],
}

fn elapsed_ns(since: Instant) -> u32 {
    u32::try_from(since.elapsed().as_nanos()).unwrap_or(u32::MAX)
}

fn mask(rows: i32, cols: i32) -> Result<Mat, VisionError> {
    Ok(Mat::new_rows_cols_with_default(
        rows,
        cols,
        core::CV_8UC1,
        Scalar::all(0.0),
    )?)
}

fn scalar(v: [u8; 3]) -> Scalar {
    Scalar::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]), 0.0)
}

/// Pixels of `hsv` inside `range` into `out` (255) — with a wrapped hue as the union of
/// [lo, 179] and [0, hi].
fn threshold(hsv: &Mat, range: &HsvRange, out: &mut Mat, tmp: &mut Mat) -> Result<(), VisionError> {
    if range.wraps() {
        core::in_range(
            hsv,
            &scalar(range.lo),
            &scalar([179, range.hi[1], range.hi[2]]),
            out,
        )?;
        core::in_range(
            hsv,
            &scalar([0, range.lo[1], range.lo[2]]),
            &scalar(range.hi),
            tmp,
        )?;
        let first = out.try_clone()?;
        core::bitwise_or_def(&first, tmp, out)?;
    } else {
        core::in_range(hsv, &scalar(range.lo), &scalar(range.hi), out)?;
    }
    Ok(())
}

/// Pixels of `hsv` inside any of `ranges` into `out` (255); `one` is scratch for the second
/// and later ranges.
fn threshold_all(
    hsv: &Mat,
    ranges: &HsvRanges,
    out: &mut Mat,
    one: &mut Mat,
    tmp: &mut Mat,
) -> Result<(), VisionError> {
    let (first, rest) = ranges
        .ranges()
        .split_first()
        .expect("HsvRanges holds at least one range");
    threshold(hsv, first, out, tmp)?;
    for r in rest {
        threshold(hsv, r, one, tmp)?;
        let so_far = out.try_clone()?;
        core::bitwise_or_def(&so_far, one, out)?;
    }
    Ok(())
}

/// A kernel of `shape` and side `side`, or `None` for 0 and 1 (no operation).
fn clean_up_kernel(shape: i32, side: u32) -> Result<Option<Mat>, VisionError> {
    if side <= 1 {
        return Ok(None);
    }
    let s = side as i32;
    Ok(Some(imgproc::get_structuring_element_def(
        shape,
        Size::new(s, s),
    )?))
}

/// The masks' clean-up (`mask_open_px`, `mask_close_px`) with its buffers.
///
/// Each region's mask loses its specks (regions under `min_region_px`), is closed with an
/// ellipse, never onto a pixel of the other region's colour, then opened with a square:
///
/// - the specks go first so that the closing cannot join them into a region: a skin-coloured
///   hand's range catches the shaded folds of a beige table in flecks, which closed together
///   would become part of the hand;
/// - the closing bridges gaps and pores narrower than the ellipse (a rim, a highlight, the
///   pixel noise of a pale food near its saturation threshold), but not across the other
///   colour, so the notch a finger in front of the object cuts into it stays a notch (IfG4,
///   eq. 6, counts the pixels it hides);
/// - the opening then removes specks, streaks and spurs narrower than the square. Closing
///   first matters: opened first, a porous region (a pale egg at S ≈ 35) loses a different
///   part every frame, and its centroid's jitter reads as the object rising (IfG2, eq. 4).
#[derive(Debug)]
struct CleanUp {
    open: Option<Mat>,
    close: Option<Mat>,
    /// Regions smaller than this are dropped before the closing (`min_region_px`).
    min_area: f64,
    hand_raw: Mat,
    object_raw: Mat,
    tmp: Mat,
    contours: Vector<Vector<Point>>,
}

impl CleanUp {
    fn new(open_px: u32, close_px: u32, min_region_px: u32) -> Result<CleanUp, VisionError> {
        Ok(CleanUp {
            min_area: f64::from(min_region_px),
            contours: Vector::new(),
            // A square opening leaves every region made of whole squares (a finger, a box)
            // exactly as thresholded; an elliptical closing bridges gaps without squaring off
            // a round food's outline.
            open: clean_up_kernel(imgproc::MORPH_RECT, open_px)?,
            close: clean_up_kernel(imgproc::MORPH_ELLIPSE, close_px)?,
            hand_raw: Mat::default(),
            object_raw: Mat::default(),
            tmp: Mat::default(),
        })
    }

    /// Cleans both thresholded masks in place.
    fn apply(&mut self, hand: &mut Mat, object: &mut Mat) -> Result<(), VisionError> {
        if self.open.is_none() && self.close.is_none() {
            return Ok(());
        }
        hand.copy_to(&mut self.hand_raw)?;
        object.copy_to(&mut self.object_raw)?;
        let CleanUp {
            open,
            close,
            min_area,
            hand_raw,
            object_raw,
            tmp,
            contours,
        } = self;
        for (mask, other) in [(hand, &*object_raw), (object, &*hand_raw)] {
            if let Some(k) = close.as_ref() {
                // Specks first, so that the closing cannot join them into a region.
                imgproc::find_contours_def(
                    mask,
                    contours,
                    imgproc::RETR_EXTERNAL,
                    imgproc::CHAIN_APPROX_SIMPLE,
                )?;
                for (i, c) in contours.iter().enumerate() {
                    if imgproc::contour_area_def(&c)? < *min_area {
                        imgproc::draw_contours(
                            mask,
                            &*contours,
                            i as i32,
                            Scalar::all(0.0),
                            imgproc::FILLED,
                            imgproc::LINE_8,
                            &core::no_array(),
                            0,
                            Point::default(),
                        )?;
                    }
                }
                imgproc::morphology_ex_def(mask, tmp, imgproc::MORPH_CLOSE, k)?;
                std::mem::swap(mask, tmp);
                mask.set_to(&Scalar::all(0.0), other)?;
            }
            if let Some(k) = open.as_ref() {
                imgproc::morphology_ex_def(mask, tmp, imgproc::MORPH_OPEN, k)?;
                std::mem::swap(mask, tmp);
            }
        }
        Ok(())
    }
}

/// Centroid of the first moments, or `None` for an empty region.
fn centroid(m: &core::Moments) -> Option<Uv> {
    (m.m00 > 0.0).then(|| Uv::new((m.m10 / m.m00) as f32, (m.m01 / m.m00) as f32))
}

impl Vision {
    /// A vision for frames of the configured size and format.
    pub fn new(params: &VisionParams) -> Result<Self, VisionError> {
        params.validate()?;
        let (rows, cols) = (params.height_px as i32, params.width_px as i32);
        let r = params.contour_radius_px as i32;
        let n = params.max_tracked_points as usize;
        let criteria =
            TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 30, 0.01)?;
        Ok(Vision {
            rule: StopRule {
                ifg1_below: params.ifg1_threshold,
                ifg1_frames: params.ifg1_frames,
                ifg2_above: params.ifg2_threshold,
                ifg3_above: params.ifg3_threshold,
                ifg4_above: params.ifg4_threshold,
            },
            hsv: Mat::new_rows_cols_with_default(rows, cols, core::CV_8UC3, Scalar::all(0.0))?,
            hand_raw: mask(rows, cols)?,
            object_raw: mask(rows, cols)?,
            wrap_tmp: mask(rows, cols)?,
            range_tmp: mask(rows, cols)?,
            hand_mask: mask(rows, cols)?,
            object_mask: mask(rows, cols)?,
            hand_lines: mask(rows, cols)?,
            object_lines: mask(rows, cols)?,
            hand_thick: mask(rows, cols)?,
            object_thick: mask(rows, cols)?,
            overlap: mask(rows, cols)?,
            gray: mask(rows, cols)?,
            prev_gray: mask(rows, cols)?,
            have_prev_gray: false,
            kernel: imgproc::get_structuring_element_def(
                imgproc::MORPH_RECT,
                Size::new(2 * r + 1, 2 * r + 1),
            )?,
            clean_up: CleanUp::new(
                params.mask_open_px,
                params.mask_close_px,
                params.min_region_px,
            )?,
            contours: Vector::new(),
            hand_contours: Vector::new(),
            object_contours: Vector::new(),
            prev_points: Vector::with_capacity(n),
            next_points: Vector::with_capacity(n),
            status: Vector::with_capacity(n),
            errors: Vector::with_capacity(n),
            u_prev: Vec::with_capacity(n),
            u_next: Vec::with_capacity(n),
            tracked: Vec::with_capacity(n),
            criteria,
            previous: None,
            last: Measurements::default(),
            grasp: GraspState::default(),
            stage_ns: [0; stage::COUNT],
            params: params.clone(),
        })
    }

    /// The configuration.
    pub fn params(&self) -> &VisionParams {
        &self.params
    }

    /// What the last frame measured.
    pub fn measurements(&self) -> &Measurements {
        &self.last
    }

    /// Whether a frame with this header and `len` payload bytes fits the configuration. A
    /// frame that does not is rejected and counted, never misread.
    pub fn check_header(&self, header: &FrameHeader, len: usize) -> Result<(), FrameMismatch> {
        let want = self.params.format.pixel_format();
        if header.pixel_format != want.code() {
            return Err(FrameMismatch::Format {
                got: header.pixel_format,
                want: want.code(),
            });
        }
        if (header.width_px, header.height_px) != (self.params.width_px, self.params.height_px) {
            return Err(FrameMismatch::Size {
                got: (header.width_px, header.height_px),
                want: (self.params.width_px, self.params.height_px),
            });
        }
        let row = header.width_px * want.bytes_per_pixel();
        if header.stride_bytes < row {
            return Err(FrameMismatch::Stride {
                stride: header.stride_bytes,
                row,
            });
        }
        let need = header.stride_bytes as usize * header.height_px as usize;
        if len < need {
            return Err(FrameMismatch::Short { len, need });
        }
        Ok(())
    }

    /// The grip was tightened after a slip or rotation (a `GripCommand` with cause
    /// `VisionSlip`): l(0) and h(0) are taken again from the next frame (§III-E).
    pub fn tightened(&mut self) {
        self.grasp.rereference = true;
    }

    /// The grip was raised by a command whose origin is `origin_ns`: with
    /// `rereference_settle_ms` > 0, l(0) and h(0) are taken again from the first frame captured
    /// that long after it, and frames before it raise no slip or rotation event: while the hand
    /// applies a raise the squeezed object's image changes (a soft one bulges, its bounding box
    /// grows), which eq. (8) would read as a rotation and answer with another raise. With 0 it
    /// is [`Vision::tightened`] (§III-E: the next frame).
    pub fn tightened_at(&mut self, origin_ns: u64) {
        self.grasp.rereference = true;
        self.grasp.settle_until_ns =
            origin_ns.saturating_add(self.params.rereference_settle_ms * 1_000_000);
    }

    /// Forgets the grasp (contact, H(0), references) and the previous frame.
    pub fn reset(&mut self) {
        self.grasp = GraspState::default();
        self.previous = None;
        self.have_prev_gray = false;
    }

    /// Processes one frame of the configured size (8-bit, 3 channels, in the configured
    /// format) captured as `header` says, in `phase` of the grasp.
    pub fn step(
        &mut self,
        frame: &(impl MatTraitConst + core::ToInputArray),
        header: &FrameHeader,
        now_ns: u64,
        phase: Phase,
    ) -> Result<StepOutput, VisionError> {
        let _ = now_ns;
        let (rows, cols) = (self.params.height_px as i32, self.params.width_px as i32);
        if frame.rows() != rows || frame.cols() != cols || frame.typ() != core::CV_8UC3 {
            return Err(VisionError::Frame(FrameMismatch::Size {
                got: (frame.cols().max(0) as u32, frame.rows().max(0) as u32),
                want: (self.params.width_px, self.params.height_px),
            }));
        }
        let (to_hsv, to_gray) = match self.params.format {
            FrameFormat::Bgr8 => (imgproc::COLOR_BGR2HSV, imgproc::COLOR_BGR2GRAY),
            FrameFormat::Rgb8 => (imgproc::COLOR_RGB2HSV, imgproc::COLOR_RGB2GRAY),
        };

        let t = Instant::now();
        imgproc::cvt_color_def(frame, &mut self.hsv, to_hsv)?;
        self.stage_ns[stage::HSV] = elapsed_ns(t);

        let t = Instant::now();
        threshold_all(
            &self.hsv,
            &self.params.hand_hsv,
            &mut self.hand_raw,
            &mut self.range_tmp,
            &mut self.wrap_tmp,
        )?;
        threshold_all(
            &self.hsv,
            &self.params.object_hsv,
            &mut self.object_raw,
            &mut self.range_tmp,
            &mut self.wrap_tmp,
        )?;
        self.clean_up
            .apply(&mut self.hand_raw, &mut self.object_raw)?;
        self.stage_ns[stage::THRESHOLD] = elapsed_ns(t);

        let t = Instant::now();
        let mut m = self.regions()?;
        self.stage_ns[stage::CONTOURS] = elapsed_ns(t);

        let t = Instant::now();
        imgproc::cvt_color_def(frame, &mut self.gray, to_gray)?;
        let ifg3 = self.flow(&mut m)?;
        self.stage_ns[stage::FLOW] = elapsed_ns(t);

        let t = Instant::now();
        let out = self.decide(&m, ifg3, header, phase);
        self.previous = Some(m);
        self.last = m;
        self.stage_ns[stage::INDEXES] = elapsed_ns(t);
        Ok(out)
    }

    /// Regions, contours, areas, centroids and contour overlap (§III-C).
    fn regions(&mut self) -> Result<Measurements, VisionError> {
        let min_area = f64::from(self.params.min_region_px);
        let white = Scalar::all(255.0);
        let mut m = Measurements::default();

        // Hand: every region large enough (the two fingers).
        imgproc::find_contours_def(
            &self.hand_raw,
            &mut self.contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_NONE,
        )?;
        self.hand_contours.clear();
        for c in self.contours.iter() {
            if imgproc::contour_area_def(&c)? >= min_area {
                self.hand_contours.push(c);
            }
        }
        // Object: the largest region.
        imgproc::find_contours_def(
            &self.object_raw,
            &mut self.contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_NONE,
        )?;
        self.object_contours.clear();
        let mut best: Option<(f64, usize)> = None;
        for (i, c) in self.contours.iter().enumerate() {
            let a = imgproc::contour_area_def(&c)?;
            if a >= min_area && best.is_none_or(|(b, _)| a > b) {
                best = Some((a, i));
            }
        }
        if let Some((_, i)) = best {
            self.object_contours.push(self.contours.get(i)?);
        }

        // Clean masks: the thresholded pixels inside the kept regions (holes stay holes, so
        // occlusion inside a finger region still lowers H(t)).
        for (contours, raw, clean) in [
            (&self.hand_contours, &self.hand_raw, &mut self.hand_mask),
            (
                &self.object_contours,
                &self.object_raw,
                &mut self.object_mask,
            ),
        ] {
            clean.set_to_def(&Scalar::all(0.0))?;
            if !contours.is_empty() {
                imgproc::draw_contours(
                    clean,
                    contours,
                    -1,
                    white,
                    imgproc::FILLED,
                    imgproc::LINE_8,
                    &core::no_array(),
                    i32::MAX,
                    Point::default(),
                )?;
                let filled = clean.try_clone()?;
                core::bitwise_and_def(&filled, raw, clean)?;
            }
        }

        let object = imgproc::moments(&self.object_mask, true)?;
        if let Some(c) = centroid(&object) {
            m.object_found = true;
            m.object = c;
            m.object_area_px = object.m00 as u32;
            m.object_bbox = imgproc::bounding_rect(&self.object_contours.get(0)?)?;
        }
        let hand = imgproc::moments(&self.hand_mask, true)?;
        if let Some(c) = centroid(&hand) {
            m.hand_found = true;
            m.hand_area_px = hand.m00 as u32;
            // Fingers: hand pixels left and right of the object's centroid column (of the
            // hand's own when no object is seen). Moments add up, so right = all − left.
            let split_u = if m.object_found { m.object.u } else { c.u };
            let split = (split_u.round() as i32).clamp(0, self.hand_mask.cols());
            let left = if split > 0 {
                imgproc::moments(
                    &Mat::roi(
                        &self.hand_mask,
                        Rect::new(0, 0, split, self.hand_mask.rows()),
                    )?,
                    true,
                )?
            } else {
                core::Moments::default()?
            };
            let right = core::Moments {
                m00: hand.m00 - left.m00,
                m10: hand.m10 - left.m10,
                m01: hand.m01 - left.m01,
                ..left
            };
            m.left = centroid(&left).unwrap_or(c);
            m.right = centroid(&right).unwrap_or(c);
            m.hand = m.left.midpoint(m.right);
        }

        // Contact (§III-C): outlines 1 px wide, dilated by the contour radius, intersected.
        if m.hand_found && m.object_found {
            for (contours, lines, thick) in [
                (
                    &self.hand_contours,
                    &mut self.hand_lines,
                    &mut self.hand_thick,
                ),
                (
                    &self.object_contours,
                    &mut self.object_lines,
                    &mut self.object_thick,
                ),
            ] {
                lines.set_to_def(&Scalar::all(0.0))?;
                imgproc::draw_contours(
                    lines,
                    contours,
                    -1,
                    white,
                    1,
                    imgproc::LINE_8,
                    &core::no_array(),
                    i32::MAX,
                    Point::default(),
                )?;
                imgproc::dilate_def(lines, thick, &self.kernel)?;
            }
            core::bitwise_and_def(&self.hand_thick, &self.object_thick, &mut self.overlap)?;
            m.overlap_px = core::count_non_zero(&self.overlap)? as u32;
        } else {
            self.overlap.set_to_def(&Scalar::all(0.0))?;
        }
        Ok(m)
    }

    /// IfG3 (eq. 5): pyramidal Lucas–Kanade from the previous frame's object contour points
    /// into this frame; then this frame's contour points become the next ones to track.
    fn flow(&mut self, m: &mut Measurements) -> Result<f32, VisionError> {
        let mut ifg3 = 0.0;
        self.next_points.clear();
        self.status.clear();
        self.errors.clear();
        if self.have_prev_gray && !self.prev_points.is_empty() {
            let win = self.params.lk_window_px as i32;
            video::calc_optical_flow_pyr_lk(
                &self.prev_gray,
                &self.gray,
                &self.prev_points,
                &mut self.next_points,
                &mut self.status,
                &mut self.errors,
                Size::new(win, win),
                self.params.lk_levels as i32,
                self.criteria,
                0,
                1e-4,
            )?;
            self.u_prev.clear();
            self.u_next.clear();
            self.tracked.clear();
            let (w, h) = (self.gray.cols() as f32, self.gray.rows() as f32);
            for i in 0..self.prev_points.len() {
                let (p, q) = (self.prev_points.get(i)?, self.next_points.get(i)?);
                let ok = self.status.get(i)? == 1
                    && self.errors.get(i)? <= self.params.lk_max_error
                    && (0.0..w).contains(&q.x)
                    && (0.0..h).contains(&q.y);
                self.u_prev.push(p.x);
                self.u_next.push(q.x);
                self.tracked.push(ok);
            }
            m.tracked_points = self.tracked.iter().filter(|&&ok| ok).count() as u32;
            ifg3 = indexes::ifg3(&self.u_prev, &self.u_next, &self.tracked);
        }
        // Points for the next frame: this frame's object contour, subsampled evenly.
        self.prev_points.clear();
        if m.object_found {
            let contour = self.object_contours.get(0)?;
            let n = contour.len();
            let max = self.params.max_tracked_points as usize;
            let step = n.div_ceil(max).max(1);
            for i in (0..n).step_by(step) {
                let p = contour.get(i)?;
                self.prev_points.push(Point2f::new(p.x as f32, p.y as f32));
            }
        }
        std::mem::swap(&mut self.gray, &mut self.prev_gray);
        self.have_prev_gray = true;
        Ok(ifg3)
    }

    /// The indexes and the decisions of §III-C to §III-E for this frame.
    fn decide(
        &mut self,
        m: &Measurements,
        ifg3: f32,
        header: &FrameHeader,
        phase: Phase,
    ) -> StepOutput {
        let mut out = StepOutput {
            indexes: VisionIndexes {
                stamp: Stamp::captured_at(header.stamp.origin_ns),
                frame_seq: header.stamp.seq,
                ifg: [0.0; 4],
                l_diff_px: 0.0,
                h_diff_px: 0.0,
                overlap_px: m.overlap_px,
                hand_area_px: m.hand_area_px,
                object_area_px: m.object_area_px,
                flags: 0,
                hand_centroid_px: [m.hand.u, m.hand.v],
                object_centroid_px: [m.object.u, m.object.v],
                object_bbox_px: [
                    m.object_bbox.x as f32,
                    m.object_bbox.y as f32,
                    m.object_bbox.width as f32,
                    m.object_bbox.height as f32,
                ],
                tracked_points: m.tracked_points,
                reserved: 0,
            },
            events: [bytemuck::Zeroable::zeroed(); MAX_EVENTS],
            n_events: 0,
        };

        // A new pick starts when the hand starts closing again.
        let entered = self.grasp.phase != Some(phase);
        if entered && phase == Phase::Close && !matches!(self.grasp.phase, Some(Phase::Grasp)) {
            self.grasp = GraspState::default();
        }
        if entered && phase == Phase::Transport {
            self.grasp.rereference = true;
        }
        self.grasp.phase = Some(phase);

        let both = m.hand_found && m.object_found;
        let contact_now = both && m.overlap_px >= self.params.contact_overlap_px;
        let mut flags = 0;
        if contact_now {
            flags |= VisionIndexes::CONTACT;
        }
        if m.hand_found {
            flags |= VisionIndexes::HAND_FOUND;
        }
        if m.object_found {
            flags |= VisionIndexes::OBJECT_FOUND;
        }

        // IfG1, IfG2 from the previous frame; IfG3 from the flow; IfG4 once H(0) is latched.
        let mut ifg = [0.0f32, 0.0, ifg3, 0.0];
        let prev = self
            .previous
            .filter(|p| p.hand_found && p.object_found && both);
        if let Some(p) = prev {
            ifg[0] = indexes::ifg1(p.left, m.left, p.right, m.right);
            ifg[1] = indexes::ifg2(p.object, m.object);
        }

        let closing = matches!(phase, Phase::Close | Phase::Grasp);
        let mut just_contacted = false;
        if closing && contact_now && !self.grasp.contact {
            self.grasp.contact = true;
            self.grasp.hand_area_at_contact = m.hand_area_px;
            just_contacted = true;
            out.push(
                VisionEventKind::Contact,
                0,
                m.overlap_px as f32,
                self.params.contact_overlap_px as f32,
            );
        }
        if self.grasp.contact && m.object_found {
            ifg[3] = indexes::ifg4(
                self.grasp.hand_area_at_contact,
                m.hand_area_px,
                m.object_area_px,
            );
        }
        // §III-D: after contact, stop closing on the first index that fires.
        if closing
            && self.grasp.contact
            && !just_contacted
            && !self.grasp.stop_sent
            && prev.is_some()
        {
            if ifg[0] < self.params.ifg1_threshold {
                self.grasp.frames_below += 1;
            } else {
                self.grasp.frames_below = 0;
            }
            if let Some((index, value, threshold)) = self.rule.fired(ifg, self.grasp.frames_below) {
                self.grasp.stop_sent = true;
                out.push(VisionEventKind::StopClosing, index, value, threshold);
            }
        }

        // §III-E: slip and rotation against l(0), h(0) during transport.
        if phase == Phase::Transport && both {
            let l = m.hand.distance(m.object);
            let h = m.object_bbox.height as f32;
            let settling =
                self.grasp.rereference && header.stamp.origin_ns < self.grasp.settle_until_ns;
            if settling {
                // The hand is applying a raise: no reference, no event from this frame.
            } else if self.grasp.rereference || self.grasp.reference.is_none() {
                self.grasp.reference = Some((l, h));
                self.grasp.rereference = false;
                self.grasp.slip_armed = true;
                self.grasp.rotation_armed = true;
            }
            if let Some((l0, h0)) = self.grasp.reference.filter(|_| !settling) {
                let l_diff = indexes::l_diff(l, l0);
                let h_diff = indexes::h_diff(h, h0);
                out.indexes.l_diff_px = l_diff;
                out.indexes.h_diff_px = h_diff;
                flags |= VisionIndexes::REFERENCED;
                if l_diff > self.params.slip_threshold_px && self.grasp.slip_armed {
                    self.grasp.slip_armed = false;
                    out.push(
                        VisionEventKind::Slip,
                        0,
                        l_diff,
                        self.params.slip_threshold_px,
                    );
                }
                if h_diff > self.params.rotation_threshold_px && self.grasp.rotation_armed {
                    self.grasp.rotation_armed = false;
                    out.push(
                        VisionEventKind::Rotation,
                        0,
                        h_diff,
                        self.params.rotation_threshold_px,
                    );
                }
            }
        }
        out.indexes.ifg = ifg;
        out.indexes.flags = flags;
        out
    }

    /// The hand's region mask of the last frame (255 = hand).
    pub fn hand_mask(&self) -> &Mat {
        &self.hand_mask
    }

    /// The object's region mask of the last frame.
    pub fn object_mask(&self) -> &Mat {
        &self.object_mask
    }

    /// Overlapping contour pixels of the last frame.
    pub fn overlap_mask(&self) -> &Mat {
        &self.overlap
    }

    /// Hand contours of the last frame.
    pub fn hand_contours(&self) -> &Vector<Vector<Point>> {
        &self.hand_contours
    }

    /// Object contour of the last frame (empty or one).
    pub fn object_contours(&self) -> &Vector<Vector<Point>> {
        &self.object_contours
    }

    /// Points Lucas–Kanade tracked into the last frame, with whether each counted.
    pub fn tracked_points(&self) -> impl Iterator<Item = (Point2f, bool)> + '_ {
        self.next_points.iter().zip(self.tracked.iter().copied())
    }

    /// H(0) latched at contact, 0 before.
    pub fn hand_area_at_contact(&self) -> u32 {
        self.grasp.hand_area_at_contact
    }
}

/// Views the pixels of a frame that passed [`Vision::check_header`] as a `Mat`: without a copy
/// when rows are packed (the camera's layout), else after packing the rows once into `packed`
/// (kept by the caller for reuse).
pub fn frame_view<'a>(
    header: &FrameHeader,
    pixels: &'a [u8],
    packed: &'a mut Vec<u8>,
) -> Result<opencv::boxed_ref::BoxedRef<'a, Mat>, VisionError> {
    let (w, h) = (header.width_px as usize, header.height_px as usize);
    let row = w * 3;
    let stride = header.stride_bytes as usize;
    if stride < row || pixels.len() < stride * h.saturating_sub(1) + row {
        return Err(VisionError::Frame(FrameMismatch::Short {
            len: pixels.len(),
            need: stride * h,
        }));
    }
    if stride == row {
        return Ok(Mat::new_rows_cols_with_bytes::<Vec3b>(
            h as i32,
            w as i32,
            &pixels[..row * h],
        )?);
    }
    packed.resize(row * h, 0);
    for (dst, src) in packed.chunks_exact_mut(row).zip(pixels.chunks(stride)) {
        dst.copy_from_slice(&src[..row]);
    }
    Ok(Mat::new_rows_cols_with_bytes::<Vec3b>(
        h as i32, w as i32, packed,
    )?)
}
