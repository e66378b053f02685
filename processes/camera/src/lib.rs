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

/// Frames dropped between two grabs `dt_ns` apart at `period_ns` per frame: a gap of more
/// than 1.5 periods means `round(dt / period) − 1` frames never arrived.
pub fn dropped_between(dt_ns: u64, period_ns: u64) -> u32 {
    if period_ns == 0 || dt_ns * 2 <= period_ns * 3 {
        return 0;
    }
    let frames = (dt_ns + period_ns / 2) / period_ns;
    u32::try_from(frames.saturating_sub(1)).unwrap_or(u32::MAX)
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
    fn gaps_longer_than_one_and_a_half_periods_count_dropped_frames() {
        let p = 33_333_333;
        assert_eq!(dropped_between(p, p), 0);
        assert_eq!(dropped_between(p * 3 / 2, p), 0);
        // 2 periods: one frame never arrived; 4.2 periods: round(4.2) − 1 = 3.
        assert_eq!(dropped_between(2 * p, p), 1);
        assert_eq!(dropped_between(p * 42 / 10, p), 3);
    }
}
