//! The camera process: captures frames and writes them in place into the loaned shared-memory
//! sample of `camera/frame` (a `[u8]` slice of `stride × height` bytes with a `FrameHeader`:
//! capture stamp, size, stride, pixel format, exposure, frames dropped so far). It runs
//! periodically at the configured frame rate (DESIGN §6).
//!
//! Backends, chosen by the graph's `backend` key:
//! - `sim`: renders the simulated cell's scene (`world/scene`) straight into the sample;
//! - `device` ([`device::DeviceSource`]): OpenCV `VideoCapture` on a V4L2 device (index or
//!   path) or a GStreamer pipeline, with resolution, frame rate and exposure from the params;
//! - `file` ([`file::FileSource`]): a video file or a folder of images, paced at the source's
//!   frame rate or as fast as possible.
//!
//! A device backend reads into a `Mat` that wraps the loaned sample when the device delivers
//! the configured size as 8-bit BGR, so the backend's conversion writes straight into shared
//! memory; otherwise it reads into its own `Mat` and makes exactly one copy (or resize) into
//! the sample. [`CopyCounts`] tells which happened.

#![forbid(unsafe_code)]

pub mod device;
pub mod file;
pub mod process;

use std::path::PathBuf;

use serde::Deserialize;

pub use opencv;

/// Errors of the camera backends.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A device, pipeline, file or folder could not be opened or decoded.
    #[error("{source_name}: {what}")]
    Open {
        /// The device, pipeline, file or folder as configured.
        source_name: String,
        /// What failed and what was tried.
        what: String,
    },
    /// A parameter is missing or out of range.
    #[error("camera parameter {key}: {message}")]
    Param {
        /// The key.
        key: String,
        /// What is wrong and what is accepted.
        message: String,
    },
    /// OpenCV failed while capturing.
    #[error("{source_name}: OpenCV: {error}")]
    OpenCv {
        /// The source.
        source_name: String,
        /// The error.
        error: opencv::Error,
    },
}

/// How a file source is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Pace {
    /// At the frame rate the file declares (or `fps` when given).
    #[default]
    Source,
    /// As fast as the loop can go (period 100 µs, the shortest a graph allows).
    Fast,
}

/// Which OpenCV capture API a device uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Api {
    /// Chosen from the device string: a GStreamer pipeline when it contains `!`, else V4L2.
    #[default]
    Auto,
    /// Video4Linux2.
    V4l2,
    /// GStreamer (the device string is a pipeline ending in `appsink`).
    Gstreamer,
    /// Whatever OpenCV picks.
    Any,
}

/// The `[process.params]` of a camera process.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraParams {
    /// Frame width; 0 takes the source's (file) or the device's default.
    pub width_px: u32,
    /// Frame height; 0 as for the width.
    pub height_px: u32,
    /// Frames per second; 0 takes the source's (file) or 30.
    pub fps: f64,
    /// `device`: a V4L2 index ("0"), a device path ("/dev/video0") or a GStreamer pipeline.
    pub device: String,
    /// `device`: the capture API.
    pub api: Api,
    /// `device`: manual exposure in microseconds; absent keeps the device's automatic exposure.
    pub exposure_us: Option<f32>,
    /// `file`: a video file or a folder of images (sorted by name).
    pub path: Option<PathBuf>,
    /// `file`: pacing.
    pub pace: Pace,
    /// `file`: start again at the end instead of stopping.
    pub loop_at_end: bool,
    /// `device` and `file`: this many identical frames in a row (a hash of every pixel, with
    /// fresh capture stamps) mean the camera is frozen: a frozen driver, or a buffer that no
    /// longer updates. A real camera's sensor noise changes pixels in every frame, even of a
    /// static scene, so exact repeats are a fault, not a still picture (a capped lens or a
    /// picture saturated to one value has no noise left either, and is reported the same
    /// way: the camera sees nothing). From the `n`-th identical frame on the camera withholds
    /// its frames (downstream sees them stop, not a still scene with fresh stamps), reports
    /// `Faulted` in its heartbeat and logs why, until the picture changes. 0 turns the check
    /// off (a file of still images played on purpose); 1 is refused. Default 30, one second at
    /// 30 fps.
    pub frozen_frames: u32,
}

impl Default for CameraParams {
    fn default() -> Self {
        CameraParams {
            width_px: 640,
            height_px: 480,
            fps: 30.0,
            device: String::new(),
            api: Api::Auto,
            exposure_us: None,
            path: None,
            pace: Pace::Source,
            loop_at_end: false,
            frozen_frames: 30,
        }
    }
}

/// How the frames of a source reached the sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CopyCounts {
    /// Decoded or converted straight into the loaned sample.
    pub in_place: u64,
    /// Read into the backend's own `Mat`, then copied (or resized) once into the sample.
    pub copied: u64,
}

/// One captured frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Captured {
    /// CLOCK_MONOTONIC time the frame was grabbed.
    pub captured_ns: u64,
    /// Index of the frame at its source, from 0.
    pub frame_index: u64,
    /// Exposure, microseconds (0 unknown).
    pub exposure_us: f32,
    /// Frames the source dropped so far.
    pub dropped: u32,
}

/// What a capture produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Capture {
    /// A frame was written into the pixels.
    Frame(Captured),
    /// The source has ended (file without `loop_at_end`).
    End,
}

/// A source of 8-bit BGR frames of a fixed size.
pub trait Source {
    /// Width and height of every frame.
    fn size(&self) -> (u32, u32);
    /// The frame rate the source runs at, frames per second (0 when unknown).
    fn fps(&self) -> f64;
    /// Writes the next frame into `pixels` (rows `stride` bytes apart, at least
    /// `stride × height` bytes).
    fn capture(&mut self, pixels: &mut [u8], stride: usize) -> Result<Capture, CameraError>;
    /// How frames reached the sample so far.
    fn copies(&self) -> CopyCounts;
    /// Name of the source for messages.
    fn name(&self) -> &str;
}

/// Checks that frames of `size` (width, height) fit the camera's limits: each side
/// 1–[`recording::limits::MAX_FRAME_SIDE_PX`] px, at most
/// [`recording::limits::MAX_FRAME_PIXELS`] in all. What the camera publishes is what the
/// recorder writes and a reader accepts ([`recording::limits`]).
pub fn check_frame_size((w, h): (u32, u32)) -> Result<(), String> {
    use recording::limits::{MAX_FRAME_PIXELS, MAX_FRAME_SIDE_PX};
    if w == 0
        || h == 0
        || w > MAX_FRAME_SIDE_PX
        || h > MAX_FRAME_SIDE_PX
        || u64::from(w) * u64::from(h) > MAX_FRAME_PIXELS
    {
        return Err(format!(
            "{w}×{h} px is outside the camera's limits: each side 1–{MAX_FRAME_SIDE_PX} px and at most {MAX_FRAME_PIXELS} px in all (4096×3072)"
        ));
    }
    Ok(())
}

/// Frames dropped between two grabs `dt_ns` apart at `period_ns` per frame: a gap of more
/// than 1.5 periods means `round(dt / period) − 1` frames never arrived.
pub fn dropped_between(dt_ns: u64, period_ns: u64) -> u32 {
    if period_ns == 0 || dt_ns * 2 <= period_ns * 3 {
        return 0;
    }
    let frames = (dt_ns + period_ns / 2) / period_ns;
    u32::try_from(frames.saturating_sub(1)).unwrap_or(u32::MAX)
}

/// A 64-bit hash of `pixels`, cheap enough for every frame (four independent multiply-xor
/// lanes over 64-bit words, 75 µs for a 640×480 bgr8 frame on the 2-core development VM):
/// equal frames hash equal, and two different frames collide with a probability of about
/// 2⁻⁶⁴.
pub fn pixel_hash(pixels: &[u8]) -> u64 {
    const K: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut lanes: [u64; 4] = [
        0x243F_6A88_85A3_08D3,
        0x1319_8A2E_0370_7344,
        0xA409_3822_299F_31D0,
        0x082E_FA98_EC4E_6C89,
    ];
    let (blocks, tail) = pixels.as_chunks::<32>();
    for block in blocks {
        let (words, _) = block.as_chunks::<8>();
        for (lane, word) in lanes.iter_mut().zip(words) {
            *lane = (*lane ^ u64::from_le_bytes(*word))
                .wrapping_mul(K)
                .rotate_left(29);
        }
    }
    for &b in tail {
        lanes[0] = (lanes[0] ^ u64::from(b)).wrapping_mul(K).rotate_left(29);
    }
    let mut h = pixels.len() as u64;
    for lane in lanes {
        h = (h ^ lane).wrapping_mul(K).rotate_left(31);
    }
    h ^ (h >> 32)
}

/// What one frame told the frozen-camera check ([`FrozenCheck::observe`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frozen {
    /// The picture is live: send the frame.
    Live,
    /// This frame made the run of identical frames reach the limit: withhold it, report the
    /// fault.
    Froze {
        /// Identical frames in a row.
        run: u32,
        /// Their pixel hash.
        hash: u64,
    },
    /// Still frozen: withhold the frame.
    Still,
    /// The first frame that differs after a frozen run: send it, the fault is over.
    Thawed {
        /// Frames withheld in the run.
        withheld: u64,
    },
}

/// Detects a frozen camera: identical frames (equal [`pixel_hash`]) arriving with fresh
/// capture stamps, `after` of them in a row ([`CameraParams::frozen_frames`]; 0 is off).
#[derive(Debug, Clone, Default)]
pub struct FrozenCheck {
    after: u32,
    last: Option<u64>,
    run: u32,
    frozen: bool,
    withheld_now: u64,
    /// Times the camera froze so far.
    pub episodes: u64,
    /// Frames withheld so far, over every episode.
    pub withheld: u64,
}

impl FrozenCheck {
    /// A check that calls `after` identical frames in a row frozen (0: never).
    pub fn new(after: u32) -> Self {
        FrozenCheck {
            after,
            ..FrozenCheck::default()
        }
    }

    /// `true` while the camera is frozen.
    pub fn frozen(&self) -> bool {
        self.frozen
    }

    /// Looks at the hash of the next captured frame.
    pub fn observe(&mut self, hash: u64) -> Frozen {
        if self.after == 0 {
            return Frozen::Live;
        }
        if self.last == Some(hash) {
            self.run = self.run.saturating_add(1);
        } else {
            self.last = Some(hash);
            self.run = 1;
            if self.frozen {
                self.frozen = false;
                let withheld = self.withheld_now;
                self.withheld_now = 0;
                return Frozen::Thawed { withheld };
            }
            return Frozen::Live;
        }
        if self.run < self.after {
            return Frozen::Live;
        }
        self.withheld += 1;
        self.withheld_now += 1;
        if self.frozen {
            return Frozen::Still;
        }
        self.frozen = true;
        self.episodes += 1;
        Frozen::Froze {
            run: self.run,
            hash,
        }
    }
}

use opencv::core::{Mat, Size, Vec3b};
use opencv::imgproc;
use opencv::prelude::*;

/// A `Mat` over the sample's pixels when rows are packed (`stride = width × 3`).
pub(crate) fn wrap(
    pixels: &mut [u8],
    stride: usize,
    (w, h): (u32, u32),
) -> Option<opencv::Result<opencv::boxed_ref::BoxedRefMut<'_, Mat>>> {
    let row = w as usize * 3;
    (stride == row && pixels.len() >= row * h as usize).then(|| {
        Mat::new_rows_cols_with_bytes_mut::<Vec3b>(
            h as i32,
            w as i32,
            &mut pixels[..row * h as usize],
        )
    })
}

/// Writes `frame` (8-bit BGR, grey or BGRA, any size) into the sample in one pass: a copy, a
/// colour conversion or a resize straight into the sample's memory.
pub(crate) fn copy_into(
    frame: &Mat,
    pixels: &mut [u8],
    stride: usize,
    size: (u32, u32),
    scratch: &mut Mat,
) -> opencv::Result<()> {
    let (w, h) = (size.0 as i32, size.1 as i32);
    let bgr: &Mat = match frame.typ() {
        opencv::core::CV_8UC3 => frame,
        opencv::core::CV_8UC1 => {
            imgproc::cvt_color_def(frame, scratch, imgproc::COLOR_GRAY2BGR)?;
            scratch
        }
        opencv::core::CV_8UC4 => {
            imgproc::cvt_color_def(frame, scratch, imgproc::COLOR_BGRA2BGR)?;
            scratch
        }
        other => {
            return Err(opencv::Error::new(
                opencv::core::StsUnsupportedFormat,
                format!("frame type {other} is not 8-bit grey, BGR or BGRA"),
            ));
        }
    };
    let same_size = bgr.cols() == w && bgr.rows() == h;
    if let Some(dst) = wrap(pixels, stride, size) {
        let mut dst = dst?;
        let before = dst.data();
        if same_size {
            bgr.copy_to(&mut dst)?;
        } else {
            imgproc::resize(
                bgr,
                &mut dst,
                Size::new(w, h),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )?;
        }
        if dst.data() != before {
            return Err(opencv::Error::new(
                opencv::core::StsAssert,
                "OpenCV reallocated the sample view".to_string(),
            ));
        }
        return Ok(());
    }
    // Padded rows: resize first when needed, then copy row by row.
    let resized;
    let src = if same_size {
        bgr
    } else {
        let mut r = Mat::default();
        imgproc::resize(bgr, &mut r, Size::new(w, h), 0.0, 0.0, imgproc::INTER_AREA)?;
        resized = r;
        &resized
    };
    let row = w as usize * 3;
    for y in 0..h {
        let src_row = src.at_row::<Vec3b>(y)?;
        let dst_row = &mut pixels[y as usize * stride..][..row];
        for (d, s) in dst_row.chunks_exact_mut(3).zip(src_row) {
            d.copy_from_slice(&s.0);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nth_identical_frame_freezes_the_camera_and_a_new_picture_thaws_it() {
        let (a, b) = (pixel_hash(&[1u8; 640]), pixel_hash(&[2u8; 640]));
        assert_ne!(a, b);
        assert_eq!(a, pixel_hash(&[1u8; 640]));
        // One byte of difference anywhere, even in the tail after the last 32-byte block.
        let mut c = [1u8; 643];
        let h = pixel_hash(&c);
        c[642] = 0;
        assert_ne!(h, pixel_hash(&c));
        let mut check = FrozenCheck::new(3);
        assert_eq!(check.observe(a), Frozen::Live);
        assert_eq!(check.observe(a), Frozen::Live);
        assert_eq!(check.observe(a), Frozen::Froze { run: 3, hash: a });
        assert!(check.frozen());
        assert_eq!(check.observe(a), Frozen::Still);
        assert_eq!(check.observe(b), Frozen::Thawed { withheld: 2 });
        assert!(!check.frozen());
        // A picture that alternates is live however long it goes on.
        for k in 0..10 {
            assert_eq!(check.observe(if k % 2 == 0 { a } else { b }), Frozen::Live);
        }
        assert_eq!((check.episodes, check.withheld), (1, 2));
        let mut off = FrozenCheck::new(0);
        assert!((0..100).all(|_| off.observe(a) == Frozen::Live));
    }

    #[test]
    fn frame_sizes_outside_the_camera_limits_are_refused() {
        assert!(check_frame_size((640, 480)).is_ok());
        assert!(check_frame_size((4096, 3072)).is_ok());
        assert!(check_frame_size((70_000, 70_000)).is_err());
        assert!(check_frame_size((4096, 4096)).is_err());
        assert!(check_frame_size((0, 480)).is_err());
    }

    #[test]
    fn gaps_longer_than_one_and_a_half_periods_count_dropped_frames() {
        let p = 33_333_333;
        assert_eq!(dropped_between(p, p), 0);
        assert_eq!(dropped_between(p * 3 / 2, p), 0);
        // 2 periods: one frame never arrived; 4.2 periods: round(4.2) − 1 = 3.
        assert_eq!(dropped_between(2 * p, p), 1);
        assert_eq!(dropped_between(p * 42 / 10, p), 3);
    }
}
