//! Visual detection of a premature hand–object collision during the approach (paper 002 §III-B,
//! §III-C, §IV-A).
//!
//! [`CollisionDetector::check`] takes the current frame and the hand segmentation:
//!
//! 1. both are reduced by [`CollisionParams::scale`] (640×480 → 160×120 by default);
//! 2. dense Farneback optical flow between the reduced grey image of the last checked frame and
//!    this one (§III-B);
//! 3. the flow vectors of every [`CollisionParams::sample_step`]-th pixel away from the border
//!    ([`CollisionParams::border_px`]) that is neither hand nor arm (the hand mask dilated by [`CollisionParams::hand_margin_px`]) and has enough texture
//!    for the flow to mean something (smallest structure-tensor eigenvalue ≥
//!    [`CollisionParams::min_texture`]; Farneback returns ~0 in monotone regions, §III-B) are
//!    collected, and the dominant (median) flow is subtracted, so that with a moving camera the
//!    static scene clusters near zero;
//! 4. x-means ([`crate::xmeans`]) clusters the compensated vectors; its λ trades the number of
//!    clusters against their variance;
//! 5. the area ahead of the hand: a square of side [`CollisionParams::area_factor`] × object size
//!    centred [`CollisionParams::ahead_factor`] × object size ahead of the hand along its image
//!    motion (§III-C);
//! 6. for each cluster i, n_i pixels in the image and a_i inside that area: a collision when
//!    a_i / n_i > [`CollisionParams::ratio`] (0.5 in the paper) for a cluster that is not the
//!    dominant one, has at least [`CollisionParams::min_cluster_px`] samples and
//!    [`CollisionParams::min_cluster_share`] of an object-sized square's, and moves at least
//!    [`CollisionParams::min_relative_flow_px`] relative to the scene (deftgrip's guards against
//!    flow noise; the paper gives none, and with the share 0 and the count 1 none is applied);
//! 7. the colliding finger is the fingertip nearest the in-area centroid of that cluster (§IV-A).

use opencv::core::{self, Mat, Point, Rect, Scalar, Size, Vec2f};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::video;

use crate::VisionError;
use crate::indexes::Uv;
use crate::params::FrameFormat;
use crate::xmeans::{XMeans, XMeansParams};

/// Settings of the detector. Lengths are full-resolution pixels unless named otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionParams {
    /// Reduction factor of the image before the flow (1 = full resolution).
    pub scale: u32,
    /// Every n-th reduced pixel in each direction enters the clustering.
    pub sample_step: u32,
    /// Reduced pixels at the image border whose flow is not used (Farneback's border
    /// estimates are off even between identical frames).
    pub border_px: u32,
    /// Hand mask dilation, full-resolution pixels (the object moves like the hand near it).
    pub hand_margin_px: u32,
    /// Smallest structure-tensor eigenvalue (reduced image, 5×5 block) of a pixel whose flow is
    /// used.
    pub min_texture: f32,
    /// Side of the area ahead of the hand, in object sizes.
    pub area_factor: f32,
    /// Distance of that area's centre ahead of the hand along its motion, in object sizes.
    pub ahead_factor: f32,
    /// a_i / n_i above which a cluster is a collision (002 §III-C: 0.5).
    pub ratio: f32,
    /// Fewest samples of a colliding cluster.
    pub min_cluster_px: u32,
    /// Fewest samples of a moving (and so of a colliding) cluster as a share of the samples a
    /// square of the object's size holds. On real video, compression and sensor noise give
    /// small clusters that move 1.5–4 px against a still scene (10–44 samples on `box.mp4`,
    /// where the carried box gives 224–769); a share of that square sets the bar by the object
    /// instead of by a count. 0 = [`CollisionParams::min_cluster_px`] alone.
    pub min_cluster_share: f32,
    /// Smallest flow of a colliding cluster relative to the dominant flow, pixels per check.
    pub min_relative_flow_px: f32,
    /// Compensate an affine flow field of the scene (pan, roll, zoom of a moving camera), not
    /// only its median translation.
    pub affine_compensation: bool,
    /// x-means settings (λ = `xmeans.penalty`).
    pub xmeans: XMeansParams,
    /// Farneback: pyramid levels.
    pub flow_levels: i32,
    /// Farneback: averaging window, reduced pixels.
    pub flow_window: i32,
    /// Farneback: iterations per level.
    pub flow_iterations: i32,
}

impl Default for CollisionParams {
    fn default() -> Self {
        CollisionParams {
            scale: 4,
            sample_step: 2,
            border_px: 4,
            hand_margin_px: 8,
            min_texture: 1e-5,
            area_factor: 1.5,
            ahead_factor: 0.5,
            ratio: 0.5,
            min_cluster_px: 8,
            min_cluster_share: 0.1,
            min_relative_flow_px: 1.5,
            affine_compensation: true,
            xmeans: XMeansParams::default(),
            flow_levels: 3,
            flow_window: 9,
            flow_iterations: 3,
        }
    }
}

impl CollisionParams {
    /// The defaults with the reduction chosen so that the flow runs about 160 px wide
    /// (640×480 → 160×120 as calibrated; 320×256 → 160×128).
    pub fn for_width(width_px: u32) -> Self {
        CollisionParams {
            scale: (width_px / 160).clamp(1, 16),
            ..CollisionParams::default()
        }
    }

    /// Checks ranges; the error names the key and what is accepted.
    pub fn validate(&self) -> Result<(), VisionError> {
        let bad = |key: &str, message: &str| {
            Err(VisionError::Param {
                key: format!("collision.{key}"),
                message: message.into(),
            })
        };
        if !(1..=16).contains(&self.scale) {
            return bad("scale", "must be 1 to 16");
        }
        if !(1..=8).contains(&self.sample_step) {
            return bad("sample_step", "must be 1 to 8");
        }
        if !(self.ratio > 0.0 && self.ratio < 1.0) {
            return bad("ratio", "must be between 0 and 1 (exclusive)");
        }
        if !(self.area_factor > 0.0 && self.area_factor.is_finite()) {
            return bad("area_factor", "must be a positive number");
        }
        if !(self.ahead_factor >= 0.0 && self.ahead_factor.is_finite()) {
            return bad("ahead_factor", "must be 0 or more");
        }
        if !(0.0..=1.0).contains(&self.min_cluster_share) {
            return bad("min_cluster_share", "must be 0 to 1");
        }
        if !(self.min_relative_flow_px >= 0.0 && self.min_texture >= 0.0) {
            return bad("min_relative_flow_px", "must be 0 or more");
        }
        if self.xmeans.max_clusters < 2 || self.xmeans.max_clusters > 64 {
            return bad("xmeans.max_clusters", "must be 2 to 64");
        }
        if !(self.xmeans.penalty > 0.0 && self.xmeans.penalty.is_finite()) {
            return bad("xmeans.penalty", "must be a positive number");
        }
        if !(1..=8).contains(&self.flow_levels) || !(3..=31).contains(&self.flow_window) {
            return bad("flow_levels/flow_window", "levels 1 to 8, window 3 to 31");
        }
        Ok(())
    }
}

/// Where the hand is in this frame (from the hand segmentation), full-resolution pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HandView {
    /// The hand's leading point (e.g. between the fingertips).
    pub hand: Uv,
    /// The fingertips, 0 left and 1 right (the `index` of a `Collision` event).
    pub fingertips: [Uv; 2],
    /// Size of the object in the image, pixels (sides the area ahead of the hand).
    pub object_size_px: f32,
    /// Direction of the hand's motion in the image (any length; zero: the area is centred on
    /// the hand).
    pub motion: Uv,
}

/// A detected collision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Collision {
    /// The colliding finger, 0 left, 1 right.
    pub finger: u32,
    /// a_i / n_i of the cluster.
    pub ratio: f32,
    /// a_i, samples of the cluster inside the area.
    pub inside: u32,
    /// n_i, samples of the cluster in the image.
    pub total: u32,
    /// Mean flow of the cluster relative to the dominant flow, pixels per check.
    pub flow: Uv,
    /// Centroid of the cluster's samples inside the area, pixels.
    pub centroid: Uv,
}

/// The largest cluster that moves against the scene, wherever it is: not the dominant one, at
/// least [`CollisionParams::min_cluster_px`] samples, at least
/// [`CollisionParams::min_relative_flow_px`] from the dominant flow. A collision is such a
/// cluster with more than [`CollisionParams::ratio`] of its samples ahead of the hand; this is
/// the same cluster before that last test, so a clip shows what moved even away from the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Moving {
    /// The cluster's label in [`CollisionDetector::clustering`].
    pub label: u32,
    /// Its samples.
    pub samples: u32,
    /// Its mean flow relative to the dominant flow, pixels per check.
    pub flow: Uv,
    /// The centroid of its samples, full-resolution pixels.
    pub centroid: Uv,
}

/// What one check found.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Check {
    /// `false` for the first frame after a reset (nothing to compare with).
    pub compared: bool,
    /// The collision, if any.
    pub collision: Option<Collision>,
    /// The largest cluster moving against the scene, if any (collision or not).
    pub moving: Option<Moving>,
    /// Number of x-means clusters.
    pub clusters: u32,
    /// Samples clustered.
    pub samples: u32,
    /// Dominant (median) flow that was subtracted, pixels per check.
    pub global: Uv,
    /// The area ahead of the hand, full-resolution pixels (x, y, width, height).
    pub area: [i32; 4],
    /// Time of the reduction, grey conversion and Farneback flow, microseconds.
    pub flow_us: u32,
    /// Time of the sampling, compensation, x-means and the area test, microseconds.
    pub cluster_us: u32,
}

/// The detector. Buffers are allocated in [`CollisionDetector::new`] and reused.
#[derive(Debug)]
pub struct CollisionDetector {
    p: CollisionParams,
    to_gray: i32,
    width: i32,
    height: i32,
    small: Size,
    small_color: Mat,
    gray: Mat,
    prev_gray: Mat,
    have_prev: bool,
    hand_small: Mat,
    hand_dilated: Mat,
    kernel: Mat,
    eig: Mat,
    flow: Mat,
    samples: Vec<[f32; 2]>,
    positions: Vec<[u16; 2]>,
    scratch: Vec<f32>,
    xmeans: XMeans,
    inside: Vec<u32>,
    total: Vec<u32>,
    in_sum: Vec<[f64; 2]>,
    all_sum: Vec<[f64; 2]>,
}

impl CollisionDetector {
    /// A detector for frames of `width` × `height` in `format`.
    pub fn new(
        params: &CollisionParams,
        width: u32,
        height: u32,
        format: FrameFormat,
    ) -> Result<Self, VisionError> {
        params.validate()?;
        let s = params.scale as i32;
        let small = Size::new((width as i32 / s).max(8), (height as i32 / s).max(8));
        let r = ((params.hand_margin_px as f32 / s as f32).ceil() as i32).max(0);
        let n = (small.width * small.height) as usize;
        Ok(CollisionDetector {
            p: *params,
            to_gray: match format {
                FrameFormat::Bgr8 => imgproc::COLOR_BGR2GRAY,
                FrameFormat::Rgb8 => imgproc::COLOR_RGB2GRAY,
            },
            width: width as i32,
            height: height as i32,
            small,
            small_color: Mat::default(),
            gray: Mat::default(),
            prev_gray: Mat::default(),
            have_prev: false,
            hand_small: Mat::default(),
            hand_dilated: Mat::default(),
            kernel: imgproc::get_structuring_element_def(
                imgproc::MORPH_RECT,
                Size::new(2 * r + 1, 2 * r + 1),
            )?,
            eig: Mat::default(),
            flow: Mat::default(),
            samples: Vec::with_capacity(n),
            positions: Vec::with_capacity(n),
            scratch: Vec::with_capacity(n),
            xmeans: XMeans::new(params.xmeans),
            inside: Vec::with_capacity(64),
            total: Vec::with_capacity(64),
            in_sum: Vec::with_capacity(64),
            all_sum: Vec::with_capacity(64),
        })
    }

    /// The configuration.
    pub fn params(&self) -> &CollisionParams {
        &self.p
    }

    /// Forgets the last checked frame (a new approach).
    pub fn reset(&mut self) {
        self.have_prev = false;
    }

    /// The x-means of the last check (clusters, labels, sizes), for overlays.
    pub fn clustering(&self) -> &XMeans {
        &self.xmeans
    }

    /// Sample positions (reduced pixels) of the last check, in the order of the x-means labels.
    pub fn sample_positions(&self) -> &[[u16; 2]] {
        &self.positions
    }

    /// Compares `frame` (8-bit, 3 channels, full resolution) with the last checked frame.
    /// `hand_mask` (8-bit, 1 channel, full resolution, non-zero = hand or arm) is excluded.
    pub fn check(
        &mut self,
        frame: &(impl MatTraitConst + core::ToInputArray),
        hand_mask: &Mat,
        view: &HandView,
    ) -> Result<Check, VisionError> {
        if frame.rows() != self.height || frame.cols() != self.width {
            return Err(VisionError::Param {
                key: "collision frame".into(),
                message: format!(
                    "frame is {}×{}, the detector is configured for {}×{}",
                    frame.cols(),
                    frame.rows(),
                    self.width,
                    self.height
                ),
            });
        }
        let t0 = std::time::Instant::now();
        imgproc::resize(
            frame,
            &mut self.small_color,
            self.small,
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )?;
        std::mem::swap(&mut self.gray, &mut self.prev_gray);
        imgproc::cvt_color_def(&self.small_color, &mut self.gray, self.to_gray)?;
        let mut out = Check::default();
        if !self.have_prev {
            self.have_prev = true;
            return Ok(out);
        }
        out.compared = true;
        video::calc_optical_flow_farneback(
            &self.prev_gray,
            &self.gray,
            &mut self.flow,
            0.5,
            self.p.flow_levels,
            self.p.flow_window,
            self.p.flow_iterations,
            5,
            1.1,
            0,
        )?;
        out.flow_us = t0.elapsed().as_micros() as u32;
        let t1 = std::time::Instant::now();
        imgproc::corner_min_eigen_val(&self.gray, &mut self.eig, 5, 3, core::BORDER_DEFAULT)?;
        let have_mask = !hand_mask.empty();
        if have_mask {
            imgproc::resize(
                hand_mask,
                &mut self.hand_small,
                self.small,
                0.0,
                0.0,
                imgproc::INTER_NEAREST,
            )?;
            imgproc::dilate(
                &self.hand_small,
                &mut self.hand_dilated,
                &self.kernel,
                Point::new(-1, -1),
                1,
                core::BORDER_CONSTANT,
                Scalar::all(0.0),
            )?;
        }

        // Samples: flow in full-resolution pixels.
        let s = self.p.scale as f32;
        let step = self.p.sample_step as usize;
        self.samples.clear();
        self.positions.clear();
        let b = self.p.border_px as usize;
        let (w, h) = (self.small.width as usize, self.small.height as usize);
        for y in (b..h.saturating_sub(b)).step_by(step) {
            let flow_row = self.flow.at_row::<Vec2f>(y as i32)?;
            let eig_row = self.eig.at_row::<f32>(y as i32)?;
            let hand_row = if have_mask {
                Some(self.hand_dilated.at_row::<u8>(y as i32)?)
            } else {
                None
            };
            for x in (b..w.saturating_sub(b)).step_by(step) {
                if hand_row.is_some_and(|h| h[x] != 0) || eig_row[x] < self.p.min_texture {
                    continue;
                }
                let f = flow_row[x];
                self.samples.push([f[0] * s, f[1] * s]);
                self.positions.push([x as u16, y as u16]);
            }
        }
        out.samples = self.samples.len() as u32;
        if self.samples.len() < 8 {
            return Ok(out);
        }
        // The dominant flow: the component-wise median, then (with `affine_compensation`) an
        // affine flow field fitted to the samples by trimmed least squares, so that a camera
        // that pans, rolls or moves along its axis leaves the static scene near zero.
        let median = [self.median(0), self.median(1)];
        let model = if self.p.affine_compensation {
            self.fit_affine(median)
        } else {
            None
        };
        let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
        match model {
            Some([a, b]) => {
                out.global = Uv::new(a[0], b[0]);
                for (v, pos) in self.samples.iter_mut().zip(&self.positions) {
                    let (x, y) = ((f32::from(pos[0]) - cx) / cx, (f32::from(pos[1]) - cy) / cy);
                    v[0] -= a[0] + a[1] * x + a[2] * y;
                    v[1] -= b[0] + b[1] * x + b[2] * y;
                }
            }
            None => {
                out.global = Uv::new(median[0], median[1]);
                for v in &mut self.samples {
                    v[0] -= median[0];
                    v[1] -= median[1];
                }
            }
        }
        let k = self.xmeans.fit(&self.samples);
        out.clusters = k as u32;

        // The area ahead of the hand (full resolution), then in reduced pixels.
        let size = view.object_size_px.max(4.0);
        let norm = (view.motion.u * view.motion.u + view.motion.v * view.motion.v).sqrt();
        let (du, dv) = if norm > 1e-6 {
            (view.motion.u / norm, view.motion.v / norm)
        } else {
            (0.0, 0.0)
        };
        let cu = view.hand.u + du * self.p.ahead_factor * size;
        let cv = view.hand.v + dv * self.p.ahead_factor * size;
        let half = self.p.area_factor * size / 2.0;
        let area = Rect::new(
            (cu - half) as i32,
            (cv - half) as i32,
            (2.0 * half) as i32,
            (2.0 * half) as i32,
        );
        out.area = [area.x, area.y, area.width, area.height];
        let (ax0, ay0) = (area.x as f32 / s, area.y as f32 / s);
        let (ax1, ay1) = (
            (area.x + area.width) as f32 / s,
            (area.y + area.height) as f32 / s,
        );

        self.inside.clear();
        self.inside.resize(k, 0);
        self.total.clear();
        self.total.resize(k, 0);
        self.in_sum.clear();
        self.in_sum.resize(k, [0.0; 2]);
        self.all_sum.clear();
        self.all_sum.resize(k, [0.0; 2]);
        for (pos, &l) in self.positions.iter().zip(self.xmeans.labels()) {
            let j = usize::from(l);
            self.total[j] += 1;
            let (x, y) = (f32::from(pos[0]) + 0.5, f32::from(pos[1]) + 0.5);
            self.all_sum[j][0] += f64::from(x * s);
            self.all_sum[j][1] += f64::from(y * s);
            if x >= ax0 && x < ax1 && y >= ay0 && y < ay1 {
                self.inside[j] += 1;
                self.in_sum[j][0] += f64::from(x * s);
                self.in_sum[j][1] += f64::from(y * s);
            }
        }
        let dominant = (0..k).max_by_key(|&j| self.total[j]).unwrap_or(0);
        // Samples a square of the object's size holds on the sampling grid.
        let grid = size / (s * self.p.sample_step as f32);
        let fewest = self
            .p
            .min_cluster_px
            .max(1)
            .max((self.p.min_cluster_share * grid * grid).ceil() as u32);
        let mut best: Option<Collision> = None;
        let mut moving: Option<Moving> = None;
        for j in 0..k {
            let (a, n) = (self.inside[j], self.total[j]);
            if j == dominant || n < fewest {
                continue;
            }
            let c = self.xmeans.centers()[j];
            if (c[0] * c[0] + c[1] * c[1]).sqrt() < self.p.min_relative_flow_px {
                continue;
            }
            if moving.is_none_or(|m| m.samples < n) {
                moving = Some(Moving {
                    label: j as u32,
                    samples: n,
                    flow: Uv::new(c[0], c[1]),
                    centroid: Uv::new(
                        (self.all_sum[j][0] / f64::from(n)) as f32,
                        (self.all_sum[j][1] / f64::from(n)) as f32,
                    ),
                });
            }
            if a == 0 {
                continue;
            }
            let ratio = a as f32 / n as f32;
            if ratio <= self.p.ratio {
                continue;
            }
            if best.is_some_and(|b| b.inside >= a) {
                continue;
            }
            let centroid = Uv::new(
                (self.in_sum[j][0] / f64::from(a)) as f32,
                (self.in_sum[j][1] / f64::from(a)) as f32,
            );
            let finger =
                if centroid.distance(view.fingertips[0]) <= centroid.distance(view.fingertips[1]) {
                    0
                } else {
                    1
                };
            best = Some(Collision {
                finger,
                ratio,
                inside: a,
                total: n,
                flow: Uv::new(c[0], c[1]),
                centroid,
            });
        }
        out.collision = best;
        out.moving = moving;
        out.cluster_us = t1.elapsed().as_micros() as u32;
        Ok(out)
    }

    /// Affine flow u = a₀ + a₁x + a₂y, v = b₀ + b₁x + b₂y (x, y normalised to [−1, 1] about
    /// the image centre) by least squares over the samples within `trim` of the model: the
    /// first pass around the median flow, then twice around the last fit. `None` when the
    /// normal equations are singular.
    fn fit_affine(&self, median: [f32; 2]) -> Option<[[f32; 3]; 2]> {
        let (cx, cy) = (
            f64::from(self.small.width) / 2.0,
            f64::from(self.small.height) / 2.0,
        );
        let mut model: [[f64; 3]; 2] = [
            [f64::from(median[0]), 0.0, 0.0],
            [f64::from(median[1]), 0.0, 0.0],
        ];
        let trim = f64::from(self.p.min_relative_flow_px.max(0.5));
        for _ in 0..3 {
            let mut a = [[0.0f64; 3]; 3];
            let mut bu = [0.0f64; 3];
            let mut bv = [0.0f64; 3];
            let mut n = 0usize;
            for (v, pos) in self.samples.iter().zip(&self.positions) {
                let f = [
                    1.0,
                    (f64::from(pos[0]) - cx) / cx,
                    (f64::from(pos[1]) - cy) / cy,
                ];
                let pu = model[0][0] + model[0][1] * f[1] + model[0][2] * f[2];
                let pv = model[1][0] + model[1][1] * f[1] + model[1][2] * f[2];
                let (du, dv) = (f64::from(v[0]) - pu, f64::from(v[1]) - pv);
                if du * du + dv * dv > trim * trim {
                    continue;
                }
                n += 1;
                for i in 0..3 {
                    for j in 0..3 {
                        a[i][j] += f[i] * f[j];
                    }
                    bu[i] += f[i] * f64::from(v[0]);
                    bv[i] += f[i] * f64::from(v[1]);
                }
            }
            if n < 16 {
                break;
            }
            model = [solve3(a, bu)?, solve3(a, bv)?];
        }
        Some(model.map(|r| r.map(|c| c as f32)))
    }

    fn median(&mut self, axis: usize) -> f32 {
        self.scratch.clear();
        self.scratch.extend(self.samples.iter().map(|v| v[axis]));
        let mid = self.scratch.len() / 2;
        let (_, m, _) = self.scratch.select_nth_unstable_by(mid, f32::total_cmp);
        *m
    }
}

/// What [`bench`] measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchResult {
    /// Checks timed.
    pub checks: u32,
    /// Checks per second.
    pub fps: f64,
    /// Mean time of one check, milliseconds.
    pub mean_ms: f64,
    /// Longest check, milliseconds.
    pub max_ms: f64,
    /// Mean number of clusters.
    pub mean_clusters: f64,
    /// Mean flow stage ([`Check::flow_us`]), milliseconds.
    pub flow_ms: f64,
    /// Mean clustering stage ([`Check::cluster_us`]), milliseconds.
    pub cluster_ms: f64,
}

/// Times [`CollisionDetector::check`] over `frames` (cycled, `checks` times, no hand mask, the
/// area in the image centre) with `params`.
pub fn bench(
    frames: &[Mat],
    params: &CollisionParams,
    checks: u32,
) -> Result<BenchResult, VisionError> {
    let Some(first) = frames.first() else {
        return Err(VisionError::Param {
            key: "bench frames".into(),
            message: "needs at least one frame".into(),
        });
    };
    let (w, h) = (first.cols() as u32, first.rows() as u32);
    let mut d = CollisionDetector::new(params, w, h, FrameFormat::Bgr8)?;
    let view = HandView {
        hand: Uv::new(w as f32 / 2.0, h as f32 / 2.0),
        fingertips: [
            Uv::new(w as f32 / 2.0 - 30.0, h as f32 / 2.0),
            Uv::new(w as f32 / 2.0 + 30.0, h as f32 / 2.0),
        ],
        object_size_px: 80.0,
        motion: Uv::new(0.0, 1.0),
    };
    let none = Mat::default();
    d.check(first, &none, &view)?;
    let (mut total, mut max, mut clusters) = (0.0f64, 0.0f64, 0.0f64);
    let (mut flow, mut cluster) = (0.0f64, 0.0f64);
    for k in 0..checks {
        let f = &frames[(k as usize + 1) % frames.len()];
        let t = std::time::Instant::now();
        let c = d.check(f, &none, &view)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        total += ms;
        max = max.max(ms);
        clusters += f64::from(c.clusters);
        flow += f64::from(c.flow_us) / 1e3;
        cluster += f64::from(c.cluster_us) / 1e3;
    }
    let n = f64::from(checks.max(1));
    Ok(BenchResult {
        checks,
        fps: 1e3 * n / total.max(1e-9),
        mean_ms: total / n,
        max_ms: max,
        mean_clusters: clusters / n,
        flow_ms: flow / n,
        cluster_ms: cluster / n,
    })
}

/// Solves the 3×3 system `a x = b` by Cramer's rule; `None` when `a` is (nearly) singular.
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    if d.abs() < 1e-9 * (1.0 + a[0][0].abs()).powi(3) {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = a;
        for i in 0..3 {
            m[i][k] = b[i];
        }
        *xk = det(m) / d;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::Vec3b;

    const W: i32 = 320;
    const H: i32 = 240;

    /// A textured frame: a smooth pattern everywhere, shifted by `bg`, with a square patch of
    /// another pattern at `patch` (top-left) that can move on its own.
    fn frame(bg: (i32, i32), patch: (i32, i32)) -> Mat {
        let mut m = Mat::new_rows_cols_with_default(H, W, core::CV_8UC3, Scalar::all(0.0)).unwrap();
        let tex = |x: i32, y: i32, k: f32| -> u8 {
            let (x, y) = (x as f32, y as f32);
            (128.0 + 60.0 * (x * 0.21 * k).sin() * (y * 0.17).cos() + 50.0 * ((x + y) * 0.09).sin())
                as u8
        };
        for y in 0..H {
            for x in 0..W {
                let (wx, wy) = (x - bg.0, y - bg.1);
                let mut v = tex(wx, wy, 1.0);
                let (px, py) = (x - patch.0, y - patch.1);
                if (0..40).contains(&px) && (0..40).contains(&py) {
                    v = tex(px * 3 + 7, py * 2 + 11, 1.7);
                }
                *m.at_2d_mut::<Vec3b>(y, x).unwrap() = Vec3b::from([v, v, v]);
            }
        }
        m
    }

    fn view(hand: (f32, f32)) -> HandView {
        HandView {
            hand: Uv::new(hand.0, hand.1),
            fingertips: [
                Uv::new(hand.0 - 30.0, hand.1),
                Uv::new(hand.0 + 30.0, hand.1),
            ],
            object_size_px: 40.0,
            motion: Uv::new(0.0, 1.0),
        }
    }

    fn detector() -> CollisionDetector {
        let p = CollisionParams {
            scale: 2,
            ..CollisionParams::default()
        };
        CollisionDetector::new(&p, W as u32, H as u32, FrameFormat::Bgr8).unwrap()
    }

    #[test]
    fn pushed_patch_ahead_of_the_hand_is_a_collision_of_the_nearer_finger() {
        let none = Mat::default();
        let mut d = detector();
        // Hand above the patch at (150..190, 120..160), moving down; area centred 20 px below.
        let v = view((185.0, 120.0));
        assert!(
            !d.check(&frame((0, 0), (150, 120)), &none, &v)
                .unwrap()
                .compared
        );
        let c = d.check(&frame((0, 0), (154, 121)), &none, &v).unwrap();
        let hit = c.collision.expect("the pushed patch is a collision");
        assert!(hit.ratio > 0.5);
        assert!((hit.flow.u - 4.0).abs() < 1.5, "{:?}", hit.flow);
        // In-area part of the patch: x 155..194, y 121..161, centroid ≈ (174.5, 141); left
        // fingertip (155, 120) is 28.7 px away, right (215, 120) 45.6 px.
        assert_eq!(hit.finger, 0);
    }

    #[test]
    fn still_scene_and_far_motion_are_not() {
        let none = Mat::default();
        let mut d = detector();
        let v = view((185.0, 120.0));
        d.check(&frame((0, 0), (150, 120)), &none, &v).unwrap();
        let still = d.check(&frame((0, 0), (150, 120)), &none, &v).unwrap();
        assert!(still.collision.is_none(), "{still:?}");
        assert!(still.moving.is_none(), "nothing moves: {still:?}");
        // The patch moves, but the hand is elsewhere: the cluster lies outside the area.
        let mut d = detector();
        let far = view((60.0, 40.0));
        d.check(&frame((0, 0), (150, 120)), &none, &far).unwrap();
        let c = d.check(&frame((0, 0), (154, 121)), &none, &far).unwrap();
        assert!(c.collision.is_none(), "{c:?}");
        assert!(
            c.clusters >= 2,
            "the moving patch is still its own cluster: {c:?}"
        );
        // ... and it is reported as the moving cluster: about 4 px right, centred on the
        // patch (x 154..194, y 121..161 at full resolution).
        let m = c
            .moving
            .expect("the moving patch is reported away from the hand too");
        assert!(
            (m.flow.u - 4.0).abs() < 1.5 && m.flow.v.abs() < 1.5,
            "{m:?}"
        );
        assert!(
            (m.centroid.u - 174.0).abs() < 8.0 && (m.centroid.v - 141.0).abs() < 8.0,
            "{m:?}"
        );
    }

    #[test]
    fn moving_camera_whole_scene_flows() {
        let none = Mat::default();
        let v = view((185.0, 120.0));
        // Camera ego-motion: everything (patch included) shifts by (3, 2): no collision.
        let mut d = detector();
        d.check(&frame((0, 0), (150, 120)), &none, &v).unwrap();
        let c = d.check(&frame((3, 2), (153, 122)), &none, &v).unwrap();
        assert!(c.collision.is_none(), "{c:?}");
        assert!((c.global.u - 3.0).abs() < 0.7 && (c.global.v - 2.0).abs() < 0.7);
        // Ego-motion plus a push of the patch by (4, 0) relative to the scene: collision.
        let mut d = detector();
        d.check(&frame((0, 0), (150, 120)), &none, &v).unwrap();
        let c = d.check(&frame((3, 2), (157, 122)), &none, &v).unwrap();
        assert!(c.collision.is_some(), "{c:?}");
    }

    #[test]
    fn hand_pixels_are_excluded() {
        // The "hand" is the patch itself: masked, so its motion is not a collision.
        let mut mask =
            Mat::new_rows_cols_with_default(H, W, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        imgproc::rectangle(
            &mut mask,
            Rect::new(145, 115, 55, 50),
            Scalar::all(255.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .unwrap();
        let mut d = detector();
        let v = view((185.0, 120.0));
        d.check(&frame((0, 0), (150, 120)), &mask, &v).unwrap();
        let c = d.check(&frame((0, 0), (154, 121)), &mask, &v).unwrap();
        assert!(c.collision.is_none(), "{c:?}");
    }

    #[test]
    fn solve3_by_hand() {
        // 2x + y = 5, x + 3y + z = 10, y + 2z = 7 → x = 1.5, y = 2, z = 2.5.
        let x = solve3(
            [[2.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]],
            [5.0, 10.0, 7.0],
        )
        .unwrap();
        assert!(
            (x[0] - 1.5).abs() < 1e-12 && (x[1] - 2.0).abs() < 1e-12 && (x[2] - 2.5).abs() < 1e-12
        );
        assert!(
            solve3(
                [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]],
                [1.0; 3]
            )
            .is_none()
        );
    }

    #[test]
    fn bad_params_and_sizes_are_rejected() {
        let p = CollisionParams {
            ratio: 1.5,
            ..CollisionParams::default()
        };
        let e = CollisionDetector::new(&p, 640, 480, FrameFormat::Bgr8).unwrap_err();
        assert!(e.to_string().contains("collision.ratio"), "{e}");
        let mut d = detector();
        let small =
            Mat::new_rows_cols_with_default(10, 10, core::CV_8UC3, Scalar::all(0.0)).unwrap();
        assert!(d.check(&small, &Mat::default(), &view((0.0, 0.0))).is_err());
    }
}
