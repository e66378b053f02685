//! The live view: a graph process that subscribes read-only to the topics listed as its
//! `[[process.input]]` entries and serves them over the Foxglove WebSocket protocol, so the
//! Foxglove app shows a running graph as it shows a recording (Open connection → Foxglove
//! WebSocket → `ws://127.0.0.1:8765`).
//!
//! - **What is served.** One channel per input, named after its topic (`tactile/sample`), with
//!   the schema and encoding the recorder writes (`recording::encode`): every message as JSON
//!   with a JSON schema named after its deftgrip type (`deftgrip.TactileSample.v1`: stamp,
//!   every field, the exact bytes as `raw`), camera frames as `foxglove.CompressedImage` (JPEG
//!   by default, or PNG) or `foxglove.RawImage` (`frames`). A layout made on a recording
//!   works on the live view. A message's log time is the time the live process received it,
//!   CLOCK_MONOTONIC like every stamp (and like a recording's `log_time`).
//! - **Never in the control path's way.** The process only subscribes, asks for no realtime
//!   priority and is pinned nowhere; iceoryx2 overwrites the oldest sample of a full subscriber
//!   queue instead of blocking a publisher. It polls every `period_ms` and takes at most
//!   `max_per_cycle` messages per topic per cycle. A message is encoded only while some client
//!   is subscribed to its channel. A frame is copied out of shared memory and encoded on a
//!   thread of its own; a newer frame replaces one still waiting for that thread. Handing a
//!   message to the server never waits: the server keeps a queue of `backlog` messages per
//!   client, and when a slow client lets it fill, the oldest message in it is dropped to make
//!   room (the Foxglove SDK's own policy; it logs "outbox for client … full" at most every
//!   30 s). The WebSocket connections run on one tokio worker thread, at the process's
//!   SCHED_OTHER.
//! - **Where.** `bind` (default `127.0.0.1:8765`, loopback only): another address serves the
//!   graph's data to whoever can reach it, with no authentication; the process warns when it is
//!   not a loopback address. Port 0 picks a free port, which the process logs.
//!
//! The library holds the params (which `deftgrip check` reads); the process binary
//! (`deftgrip-live`, feature `server`) holds the wiring.

#![forbid(unsafe_code)]

use std::net::SocketAddr;

use serde::Deserialize;

/// The default address of the WebSocket server: Foxglove's own default port, loopback only.
pub const DEFAULT_BIND: &str = "127.0.0.1:8765";

/// The live view's `[process.params]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveParams {
    /// Address the WebSocket server listens on, `IP:port` (an IPv6 address in brackets:
    /// `[::1]:8765`); port 0 picks a free port.
    pub bind: String,
    /// Poll period, milliseconds (1–100). Each subscriber queue holds 16 messages, so the
    /// period must be shorter than 16 messages of the fastest topic.
    pub period_ms: u64,
    /// Messages taken from one topic in one cycle at most (16–10000).
    pub max_per_cycle: usize,
    /// Send one camera frame in this many (1 sends every frame).
    pub frame_every: u32,
    /// How frames are sent: `jpeg` or `png` (`foxglove.CompressedImage`, compressed on a
    /// thread of their own) or `raw` (`foxglove.RawImage`, the pixels as they are).
    pub frames: FrameFormat,
    /// JPEG quality, 1–100 (`frames = "jpeg"`).
    pub jpeg_quality: u8,
    /// PNG's zlib level, 0–9 (`frames = "png"`).
    pub png_compression: u8,
    /// Messages queued per client before the oldest is dropped (16–4096). The queue holds
    /// every channel's messages; at the simulated cell's rates (100 tactile samples, 100 slip
    /// states and 30 frames a second) 128 messages are about half a second.
    pub backlog: usize,
}

impl Default for LiveParams {
    fn default() -> Self {
        LiveParams {
            bind: DEFAULT_BIND.into(),
            period_ms: 5,
            max_per_cycle: 256,
            frame_every: 1,
            frames: FrameFormat::Jpeg,
            jpeg_quality: 80,
            png_compression: 1,
            backlog: 128,
        }
    }
}

/// How the live view sends camera frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameFormat {
    /// `foxglove.CompressedImage`, JPEG: lossy, a few tens of kilobytes a frame at 320×256.
    Jpeg,
    /// `foxglove.CompressedImage`, PNG: lossless, larger and slower to compress than JPEG.
    Png,
    /// `foxglove.RawImage`: the pixels as they crossed shared memory, base64 in JSON.
    Raw,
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

impl contract::Validate for LiveParams {
    fn validate_params(&self, _entry: &contract::ProcessSpec) -> Result<(), contract::Invalid> {
        self.validate()
            .map_err(|e| contract::Invalid::new(e.key, e.message))
    }
}

impl LiveParams {
    /// Checks every range and the address.
    pub fn validate(&self) -> Result<(), ParamError> {
        let err = |key, message: String| Err(ParamError { key, message });
        if let Err(e) = self.addr() {
            return err("bind", e);
        }
        if !(1..=100).contains(&self.period_ms) {
            return err(
                "period_ms",
                format!("{} is out of range; use 1–100", self.period_ms),
            );
        }
        if !(16..=10_000).contains(&self.max_per_cycle) {
            return err(
                "max_per_cycle",
                format!("{} is out of range; use 16–10000", self.max_per_cycle),
            );
        }
        if self.frame_every == 0 {
            return err("frame_every", "0 sends no frame; use 1 or more".into());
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
        if !(16..=4096).contains(&self.backlog) {
            return err(
                "backlog",
                format!("{} is out of range; use 16–4096", self.backlog),
            );
        }
        Ok(())
    }

    /// The address to listen on, or what is wrong with `bind`.
    pub fn addr(&self) -> Result<SocketAddr, String> {
        self.bind.parse().map_err(|_| {
            format!(
                "\"{}\" is not an address; use IP:port, e.g. \"{DEFAULT_BIND}\" (a host name is not \
                 accepted; port 0 picks a free port)",
                self.bind
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_serve_on_loopback_port_8765() {
        let p = LiveParams::default();
        assert_eq!(p.validate(), Ok(()));
        let addr = p.addr().unwrap();
        assert!(addr.ip().is_loopback());
        assert_eq!(addr.port(), 8765);
    }

    #[test]
    fn a_bad_address_or_range_is_named_with_what_is_accepted() {
        let bad = LiveParams {
            bind: "localhost:8765".into(),
            ..LiveParams::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "params.bind: \"localhost:8765\" is not an address; use IP:port, e.g. \
             \"127.0.0.1:8765\" (a host name is not accepted; port 0 picks a free port)"
        );
        let bad = LiveParams {
            bind: "127.0.0.1".into(),
            ..LiveParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "bind");
        let v6 = LiveParams {
            bind: "[::1]:0".into(),
            ..LiveParams::default()
        };
        assert_eq!(v6.validate(), Ok(()));
        let bad = LiveParams {
            backlog: 8,
            ..LiveParams::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "params.backlog: 8 is out of range; use 16–4096"
        );
        let bad = LiveParams {
            jpeg_quality: 0,
            ..LiveParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "jpeg_quality");
        let bad = LiveParams {
            png_compression: 10,
            ..LiveParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "png_compression");
        let bad = LiveParams {
            frame_every: 0,
            ..LiveParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "frame_every");
        let bad = LiveParams {
            period_ms: 0,
            ..LiveParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "period_ms");
    }
}
