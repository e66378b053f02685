//! The recorder process: subscribes read-only to the topics listed as its `[[process.input]]`
//! entries and writes them to MCAP files in the run folder, which Foxglove opens as they are.
//!
//! - **What is written.** Camera frames as `foxglove.CompressedImage`, JPEG by default
//!   (`frames = "jpeg"`, `jpeg_quality`), lossless PNG (`frames = "png"`) or as they crossed
//!   shared memory (`frames = "raw"`, `foxglove.RawImage`); the compression runs on a thread of
//!   the recorder's own ([`recording::encode::encode_compressed_frame`]), never in the camera and
//!   never in the loop that drains the subscribers. Budget violations as counts per
//!   `violation_interval_ms` and per (kind, subject) with the worst lateness ([`violations`]),
//!   or each one (`violations = "each"`). Every other message as JSON with a JSON schema named
//!   after its deftgrip type (`deftgrip.TactileSample.v1`), carrying its stamp, every field,
//!   and its exact bytes (`raw`, base64), see [`recording::encode`]. JSON rather than protobuf:
//!   one encoding for every channel, schemas derived from the messages themselves, no
//!   descriptor sets to build, and Foxglove reads both image schemas in JSON with base64 data.
//!   A message's MCAP `log_time` is the time the recorder received it, its `publish_time` the
//!   publisher's `stamp.publish_ns` (both CLOCK_MONOTONIC, like every stamp).
//! - **Never in the control path's way.** The recorder only subscribes; iceoryx2 overwrites the
//!   oldest sample of a full subscriber queue instead of blocking the publisher, so a late
//!   recorder loses messages and never delays one. It asks for no realtime priority, polls
//!   every `period_ms` and takes at most `max_per_cycle` messages per topic per cycle. What it
//!   loses is counted per topic and per publisher from the sequence numbers ([`recording::stats`]) and
//!   written to the `recorder/stats` channel once a second and into each file's
//!   `deftgrip.recorder.stats` metadata when it closes.
//! - **Files.** `<run folder>/<name>-NNN.mcap` (`DEFTGRIP_RUN_DIR`, which the supervisor sets
//!   for its children; `params.dir` overrides it), a new file after `max_size_mb` or
//!   `max_duration_s` ([`recording::writer`]). SIGTERM closes the open file with its summary section. Chunks
//!   are small (`chunk_kb`) and finished at least every `flush_ms`, so a file cut off by SIGKILL
//!   is readable up to its last complete chunk ([`recording::read`]).
//! - **A full disk.** A write the file system refuses stops the recording and nothing else:
//!   the recorder logs [`stopped_message`] once, reports `Faulted` in its heartbeat (the
//!   supervisor logs a device fault and goes on without it, the recorder being never
//!   critical), reads no input any more and stays alive, so that it is not restarted into the
//!   same full disk. What the open file holds up to its last finished chunk stays readable.

#![forbid(unsafe_code)]

pub mod violations;

use std::path::PathBuf;

use recording::encode::ImageCodec;
use runtime::contract::names;
use serde::Deserialize;

/// Environment variable with the run folder, set by the supervisor for every child.
pub const RUN_DIR_ENV: &str = "DEFTGRIP_RUN_DIR";

/// The recorder's `[process.params]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderParams {
    /// Folder for the files; default the run folder (`DEFTGRIP_RUN_DIR`).
    pub dir: Option<PathBuf>,
    /// File name before `-NNN.mcap`; default the process name.
    pub name: Option<String>,
    /// Poll period, milliseconds (1–100). Each subscriber queue holds 16 messages, so the
    /// period must be shorter than 16 messages of the fastest topic.
    pub period_ms: u64,
    /// Target uncompressed chunk size, KiB (4–4096).
    pub chunk_kb: u64,
    /// `zstd` or `none`.
    pub compression: String,
    /// A new file after this many megabytes (10⁶ bytes); 0 for no limit.
    pub max_size_mb: f64,
    /// A new file after this many seconds; 0 for no limit.
    pub max_duration_s: f64,
    /// Finish the open chunk and hand it to the OS at least this often, milliseconds (10–10000).
    pub flush_ms: u64,
    /// Write one camera frame in this many (1 writes every frame).
    pub frame_every: u32,
    /// How frames are stored: `jpeg` (`foxglove.CompressedImage`, lossy, small), `png`
    /// (`foxglove.CompressedImage`, lossless) or `raw` (`foxglove.RawImage`, the bytes as they
    /// crossed shared memory).
    pub frames: String,
    /// JPEG quality, 1–100, for `frames = "jpeg"`.
    pub jpeg_quality: u8,
    /// zlib level, 0–9, for `frames = "png"`.
    pub png_compression: u8,
    /// How budget violations are stored: `counts` (one message per interval and per kind and
    /// subject, with the count and the worst lateness) or `each` (every violation).
    pub violations: String,
    /// The interval of the violation counts, milliseconds (100–60000).
    pub violation_interval_ms: u64,
    /// Messages taken from one topic in one cycle at most (16–10000).
    pub max_per_cycle: usize,
}

/// How the recorder stores camera frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameStore {
    /// As they crossed shared memory, `foxglove.RawImage`.
    Raw,
    /// Compressed, `foxglove.CompressedImage`.
    Compressed(ImageCodec),
}

impl FrameStore {
    /// The name in the params and the session metadata: `raw`, `png` or `jpeg`.
    pub fn name(self) -> &'static str {
        match self {
            FrameStore::Raw => "raw",
            FrameStore::Compressed(c) => c.format(),
        }
    }
}

impl Default for RecorderParams {
    fn default() -> Self {
        RecorderParams {
            dir: None,
            name: None,
            period_ms: 5,
            chunk_kb: 64,
            compression: "zstd".into(),
            max_size_mb: 1000.0,
            max_duration_s: 0.0,
            flush_ms: 500,
            frame_every: 1,
            frames: "jpeg".into(),
            jpeg_quality: 90,
            png_compression: 1,
            violations: "counts".into(),
            violation_interval_ms: 1000,
            max_per_cycle: 256,
        }
    }
}

/// A parameter out of its range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("params.{key}: {message}")]
pub struct ParamError {
    /// The key.
    pub key: &'static str,
    /// What is wrong and what is accepted.
    pub message: String,
}

impl runtime::Validate for RecorderParams {
    fn validate_params(&self, _entry: &runtime::ProcessSpec) -> Result<(), runtime::Invalid> {
        self.validate()
            .map_err(|e| runtime::Invalid::new(e.key, e.message))
    }
}

impl RecorderParams {
    /// Checks every range.
    pub fn validate(&self) -> Result<(), ParamError> {
        let err = |key, message: String| Err(ParamError { key, message });
        if !(1..=100).contains(&self.period_ms) {
            return err(
                "period_ms",
                format!("{} is out of range; use 1–100", self.period_ms),
            );
        }
        if !(4..=4096).contains(&self.chunk_kb) {
            return err(
                "chunk_kb",
                format!("{} is out of range; use 4–4096", self.chunk_kb),
            );
        }
        if self.compression != "zstd" && self.compression != "none" {
            return err(
                "compression",
                format!(
                    "\"{}\" is not known; use \"zstd\" or \"none\"",
                    self.compression
                ),
            );
        }
        if !self.max_size_mb.is_finite() || self.max_size_mb < 0.0 {
            return err(
                "max_size_mb",
                format!(
                    "{} is not a size; use 0 (no limit) or more",
                    self.max_size_mb
                ),
            );
        }
        if !self.max_duration_s.is_finite() || self.max_duration_s < 0.0 {
            return err(
                "max_duration_s",
                format!(
                    "{} is not a duration; use 0 (no limit) or more",
                    self.max_duration_s
                ),
            );
        }
        if !(10..=10_000).contains(&self.flush_ms) {
            return err(
                "flush_ms",
                format!("{} is out of range; use 10–10000", self.flush_ms),
            );
        }
        if self.frame_every == 0 {
            return err("frame_every", "0 writes no frame; use 1 or more".into());
        }
        if !["jpeg", "png", "raw"].contains(&self.frames.as_str()) {
            return err(
                "frames",
                format!(
                    "\"{}\" is not known; use \"jpeg\" (foxglove.CompressedImage, lossy), \"png\" (foxglove.CompressedImage, lossless) or \"raw\" (foxglove.RawImage)",
                    self.frames
                ),
            );
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return err(
                "jpeg_quality",
                format!("{} is out of range; use 1–100", self.jpeg_quality),
            );
        }
        if self.png_compression > 9 {
            return err(
                "png_compression",
                format!("{} is out of range; use 0–9", self.png_compression),
            );
        }
        if self.violations != "counts" && self.violations != "each" {
            return err(
                "violations",
                format!(
                    "\"{}\" is not known; use \"counts\" (one message per interval and subject) or \"each\"",
                    self.violations
                ),
            );
        }
        if !(100..=60_000).contains(&self.violation_interval_ms) {
            return err(
                "violation_interval_ms",
                format!(
                    "{} is out of range; use 100–60000",
                    self.violation_interval_ms
                ),
            );
        }
        if !(16..=10_000).contains(&self.max_per_cycle) {
            return err(
                "max_per_cycle",
                format!("{} is out of range; use 16–10000", self.max_per_cycle),
            );
        }
        if let Some(name) = &self.name
            && !names::valid_name(name)
        {
            return err(
                "name",
                format!(
                    "{} is not accepted as the start of a file name in the folder: use {}",
                    names::shown(name),
                    names::NAME_RULE
                ),
            );
        }
        Ok(())
    }

    /// How frames are stored, from `frames`, `jpeg_quality` and `png_compression` (checked by
    /// [`RecorderParams::validate`]; an unknown name is stored raw).
    pub fn frame_store(&self) -> FrameStore {
        match self.frames.as_str() {
            "jpeg" => FrameStore::Compressed(ImageCodec::Jpeg {
                quality: self.jpeg_quality,
            }),
            "png" => FrameStore::Compressed(ImageCodec::Png {
                compression: self.png_compression,
            }),
            _ => FrameStore::Raw,
        }
    }

    /// `true` when violations are stored as counts per interval.
    pub fn count_violations(&self) -> bool {
        self.violations == "counts"
    }

    /// The folder for the files: `dir`, else `run_dir` (from [`RUN_DIR_ENV`]).
    pub fn folder(&self, run_dir: Option<PathBuf>) -> Option<PathBuf> {
        self.dir.clone().or(run_dir)
    }
}

/// What the recorder logs when the file system refused a write (`why`), after `written`
/// messages: that it stopped, that the graph goes on, and what brings the recording back.
pub fn stopped_message(why: &str, written: u64) -> String {
    format!(
        "recording stopped: {why}; {written} messages were written before; the graph goes on without a recording (heartbeat state Faulted); restart the recorder once the disk has room"
    )
}

/// `e` and every error under it, joined with ": " (an MCAP write error names the file and
/// the record; the OS error that made it, "No space left on device", is its source).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let part = s.to_string();
        if !text.contains(&part) {
            text.push_str(": ");
            text.push_str(&part);
        }
        source = s.source();
    }
    text
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_error_chain_ends_with_the_os_error() {
        #[derive(Debug)]
        struct Outer(std::io::Error);
        impl std::fmt::Display for Outer {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("r-000.mcap: message: I/O error")
            }
        }
        impl std::error::Error for Outer {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.0)
            }
        }
        let e = Outer(std::io::Error::from_raw_os_error(28));
        let text = error_chain(&e);
        assert!(
            text.starts_with("r-000.mcap: message: I/O error: No space left on device"),
            "{text}"
        );
    }

    #[test]
    fn the_stop_message_says_why_how_much_and_that_the_graph_goes_on() {
        let m = stopped_message("/run/r-000.mcap: message: No space left on device", 42);
        assert!(m.starts_with("recording stopped: /run/r-000.mcap"), "{m}");
        assert!(m.contains("42 messages were written before"), "{m}");
        assert!(m.contains("the graph goes on"), "{m}");
        assert!(m.contains("Faulted"), "{m}");
    }

    use super::*;

    #[test]
    fn defaults_are_valid_and_each_range_is_checked() {
        assert_eq!(RecorderParams::default().validate(), Ok(()));
        let bad = RecorderParams {
            compression: "lz5".into(),
            ..RecorderParams::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "params.compression: \"lz5\" is not known; use \"zstd\" or \"none\""
        );
        let bad = RecorderParams {
            frame_every: 0,
            ..RecorderParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "frame_every");
        let bad = RecorderParams {
            frames: "webp".into(),
            ..RecorderParams::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "params.frames: \"webp\" is not known; use \"jpeg\" (foxglove.CompressedImage, lossy), \"png\" (foxglove.CompressedImage, lossless) or \"raw\" (foxglove.RawImage)"
        );
        for (p, key) in [
            (
                RecorderParams {
                    jpeg_quality: 0,
                    ..RecorderParams::default()
                },
                "jpeg_quality",
            ),
            (
                RecorderParams {
                    png_compression: 10,
                    ..RecorderParams::default()
                },
                "png_compression",
            ),
            (
                RecorderParams {
                    violations: "some".into(),
                    ..RecorderParams::default()
                },
                "violations",
            ),
            (
                RecorderParams {
                    violation_interval_ms: 50,
                    ..RecorderParams::default()
                },
                "violation_interval_ms",
            ),
        ] {
            assert_eq!(p.validate().unwrap_err().key, key);
        }
    }

    #[test]
    fn a_file_name_that_leaves_the_folder_or_hides_is_refused() {
        let named = |n: &str| RecorderParams {
            name: Some(n.into()),
            ..RecorderParams::default()
        };
        assert_eq!(named("cell-a_2").validate(), Ok(()));
        for bad in ["", "..", "../x", ".hidden", "a b", "a\nb"] {
            let e = named(bad).validate().unwrap_err();
            assert_eq!(e.key, "name", "{bad:?}");
            assert!(e.message.contains("use 1–32 characters of a–z"), "{e}");
        }
    }

    #[test]
    fn frames_are_jpeg_by_default_and_each_store_is_chosen_by_name() {
        let p = RecorderParams::default();
        assert_eq!(
            p.frame_store(),
            FrameStore::Compressed(ImageCodec::Jpeg { quality: 90 })
        );
        assert!(p.count_violations());
        let png = RecorderParams {
            frames: "png".into(),
            png_compression: 3,
            ..RecorderParams::default()
        };
        assert_eq!(
            png.frame_store(),
            FrameStore::Compressed(ImageCodec::Png { compression: 3 })
        );
        let raw = RecorderParams {
            frames: "raw".into(),
            violations: "each".into(),
            ..RecorderParams::default()
        };
        assert_eq!(raw.frame_store(), FrameStore::Raw);
        assert_eq!(raw.frame_store().name(), "raw");
        assert!(!raw.count_violations());
    }

    #[test]
    fn the_params_dir_overrides_the_run_folder() {
        let p = RecorderParams::default();
        assert_eq!(
            p.folder(Some("runs/x".into())),
            Some(PathBuf::from("runs/x"))
        );
        let p = RecorderParams {
            dir: Some("/tmp/rec".into()),
            ..p
        };
        assert_eq!(
            p.folder(Some("runs/x".into())),
            Some(PathBuf::from("/tmp/rec"))
        );
    }
}
