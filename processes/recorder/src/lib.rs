//! The recorder process: subscribes read-only to the topics listed as its `[[process.input]]`
//! entries and writes them to MCAP files in the run folder, which Foxglove opens as they are.
//!
//! - **What is written.** Camera frames as `foxglove.RawImage`, every other message as JSON
//!   with a JSON schema named after its deftgrip type (`deftgrip.TactileSample.v1`), carrying
//!   its stamp, every field, and its exact bytes (`raw`, base64), see [`recording::encode`]. JSON rather
//!   than protobuf: one encoding for every channel, schemas derived from the messages
//!   themselves, no descriptor sets to build, and Foxglove reads `foxglove.RawImage` in JSON
//!   with base64 pixel data. The cost is a third more bytes per frame than protobuf's raw bytes.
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

#![forbid(unsafe_code)]

use std::path::PathBuf;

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
    /// Messages taken from one topic in one cycle at most (16–10000).
    pub max_per_cycle: usize,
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
        if !(16..=10_000).contains(&self.max_per_cycle) {
            return err(
                "max_per_cycle",
                format!("{} is out of range; use 16–10000", self.max_per_cycle),
            );
        }
        if let Some(name) = &self.name
            && (name.is_empty() || name.contains('/'))
        {
            return err(
                "name",
                format!("\"{name}\" is not a file name; use letters, digits, '-' or '_'"),
            );
        }
        Ok(())
    }

    /// The folder for the files: `dir`, else `run_dir` (from [`RUN_DIR_ENV`]).
    pub fn folder(&self, run_dir: Option<PathBuf>) -> Option<PathBuf> {
        self.dir.clone().or(run_dir)
    }
}

#[cfg(test)]
mod tests {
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
