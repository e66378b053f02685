//! The zenoh bridge: a graph process that subscribes read-only to the topics listed as its
//! `[[process.input]]` entries and publishes every message on zenoh, so a station on another
//! machine watches, records and (when the cell allows it) commands the cell. iceoryx2 is local
//! by design; zenoh (the engine under ROS 2's rmw_zenoh and dora) carries the graph's messages
//! beyond the robot PC.
//!
//! - **What is published.** Each message under `deftgrip/<cell>/<topic>`
//!   ([`keys::topic`]), as the exact bytes that crossed shared memory, with a JSON attachment
//!   ([`wire::Meta`]): the message's type name, its stamp, and when the bridge received and
//!   sent it (the cell's CLOCK_MONOTONIC). A station decodes the bytes with `shm-types` and
//!   keeps the provenance. Camera frames are optional, at `frame_hz` at most, compressed as the
//!   recorder stores them: the `foxglove.CompressedImage` JSON of
//!   [`recording::encode::encode_compressed_frame`], JPEG or PNG.
//! - **What a station asks.** `deftgrip/<cell>/_bridge/info` answers with [`wire::Info`]: the
//!   graph's name, prefix and file, the bridged topics and their types. `_bridge/status` is
//!   published once a second ([`wire::Status`]): sent, dropped, whether zenoh reaches anyone.
//!   `_bridge/ctl` takes an operator command, answered only when `remote_ctl` is on and the
//!   request is signed with the cell's key ([`auth`]); every refusal is logged.
//! - **Never in the control path's way.** The process only subscribes, runs SCHED_OTHER and
//!   unpinned, and polls every `period_ms`. The loop copies a message into a bounded queue of
//!   `queue` entries and goes on; a thread of its own hands them to zenoh, and waits when
//!   zenoh's transmission queue is full (`congestion = "block"`, the default; `"drop"` lets
//!   zenoh drop instead). A slow network fills the loop's queue, and what does not fit is
//!   dropped and counted, never waited for.
//!
//! The library holds the params, the key expressions, the wire format and the command
//! authentication, which `deftgrip check` and the station's tools (`deftgrip fleet`, `top`,
//! `echo`, `ctl`, `record --zenoh`) share with the process; the process binary
//! (`deftgrip-bridge`, feature `server`) holds the wiring.

#![forbid(unsafe_code)]

pub mod auth;
pub mod keys;
pub mod session;
pub mod wire;

use std::path::PathBuf;

use serde::Deserialize;

/// How the bridge's zenoh session joins the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// A zenoh peer: connects to the `connect` endpoints (a router, or a station listening)
    /// and retries in the background while none answers; may also `listen`.
    Peer,
    /// A zenoh client: all traffic through one router of `connect`, which must answer when
    /// the process starts (otherwise the process fails and the supervisor restarts it).
    Client,
}

impl Mode {
    /// zenoh's name of the mode.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// How frames are compressed on the bridge.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameFormat {
    /// `foxglove.CompressedImage`, JPEG: a few tens of kilobytes a frame.
    Jpeg,
    /// `foxglove.CompressedImage`, PNG: lossless, larger.
    Png,
}

/// What a full zenoh transmission queue does to the bridge's sender thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Congestion {
    /// Wait (the sender thread only; the loop never waits).
    Block,
    /// Drop the message in zenoh.
    Drop,
}

/// The default endpoint: a zenoh router on this machine (`deftgrip router`, or `zenohd`).
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// The bridge's `[process.params]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeParams {
    /// The cell's name on zenoh (`deftgrip/<cell>/…`); default the graph's name.
    pub cell: Option<String>,
    /// `peer` or `client`.
    pub mode: Mode,
    /// Endpoints to connect to, `tcp/IP:port`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, `tcp/IP:port` (a station may then connect to the cell itself).
    pub listen: Vec<String>,
    /// zenoh's multicast scouting (finds peers on the LAN by itself); off by default, so a
    /// cell talks only to the endpoints it is given.
    pub scouting: bool,
    /// A zenoh configuration file (JSON5) to start from; the keys above override it.
    pub zenoh_config: Option<PathBuf>,
    /// Also bridge `graph/heartbeat` and `graph/health`, which every process publishes and no
    /// `[[process.input]]` can name (a station's `top` and `fleet` read them).
    pub liveness: bool,
    /// Poll period, milliseconds (1–100).
    pub period_ms: u64,
    /// Messages taken from one topic in one cycle at most (16–10000).
    pub max_per_cycle: usize,
    /// Messages waiting for the network at most (16–65536); more are dropped and counted.
    pub queue: usize,
    /// Frames published per second at most; 0 publishes none even when `camera/frame` is an
    /// input (0–60).
    pub frame_hz: f64,
    /// How frames are compressed.
    pub frames: FrameFormat,
    /// JPEG quality, 1–100.
    pub jpeg_quality: u8,
    /// PNG's zlib level, 0–9.
    pub png_compression: u8,
    /// zenoh's express flag on every publisher: sent at once instead of batched (lower
    /// latency, more packets).
    pub express: bool,
    /// What the sender thread does when zenoh's transmission queue is full: `block` waits for
    /// it (the loop's own queue then fills, and what does not fit is dropped and counted;
    /// nothing is lost while the network keeps up on average), `drop` lets zenoh drop the
    /// message (uncounted: the station sees the sequence gap).
    pub congestion: Congestion,
    /// Answer operator commands from zenoh (`deftgrip ctl --zenoh`), when signed with the key.
    pub remote_ctl: bool,
    /// The cell's command key, at least 16 bytes, in the graph file (anyone who reads the file
    /// can command the cell: prefer `ctl_key_file`).
    pub ctl_key: Option<String>,
    /// A file holding the key (its first line), readable by its owner only (mode 0600 or
    /// 0400).
    pub ctl_key_file: Option<PathBuf>,
    /// A signed command older or newer than this many seconds is refused (5–600); the wall
    /// clocks of the station and the robot PC must agree that closely.
    pub ctl_window_s: u64,
}

impl Default for BridgeParams {
    fn default() -> Self {
        BridgeParams {
            cell: None,
            mode: Mode::Peer,
            connect: vec![DEFAULT_ENDPOINT.into()],
            listen: Vec::new(),
            scouting: false,
            zenoh_config: None,
            liveness: true,
            period_ms: 5,
            max_per_cycle: 256,
            queue: 1024,
            frame_hz: 5.0,
            frames: FrameFormat::Jpeg,
            jpeg_quality: 80,
            png_compression: 1,
            express: true,
            congestion: Congestion::Block,
            remote_ctl: false,
            ctl_key: None,
            ctl_key_file: None,
            ctl_window_s: 30,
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

impl contract::Validate for BridgeParams {
    fn validate_params(&self, _entry: &contract::ProcessSpec) -> Result<(), contract::Invalid> {
        self.validate()
            .map_err(|e| contract::Invalid::new(e.key, e.message))
    }
}

impl BridgeParams {
    /// Checks every range, the cell name and the endpoints. The key file is read by
    /// [`BridgeParams::key`].
    pub fn validate(&self) -> Result<(), ParamError> {
        let err = |key, message: String| Err(ParamError { key, message });
        if let Some(cell) = &self.cell
            && let Err(e) = keys::check_cell(cell)
        {
            return err("cell", e);
        }
        for (key, list) in [("connect", &self.connect), ("listen", &self.listen)] {
            for e in list {
                if let Err(m) = session::check_endpoint(e) {
                    return err(key, m);
                }
            }
        }
        if self.mode == Mode::Client && self.connect.is_empty() {
            return err(
                "connect",
                "a client needs a router to connect to; give its endpoint, e.g. \
                 [\"tcp/127.0.0.1:7447\"]"
                    .into(),
            );
        }
        if self.mode == Mode::Peer
            && self.connect.is_empty()
            && self.listen.is_empty()
            && !self.scouting
            && self.zenoh_config.is_none()
        {
            return err(
                "connect",
                "with no connect, no listen and no scouting the bridge reaches nobody; give a \
                 router's endpoint, e.g. [\"tcp/127.0.0.1:7447\"]"
                    .into(),
            );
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
        if !(16..=65_536).contains(&self.queue) {
            return err(
                "queue",
                format!("{} is out of range; use 16–65536", self.queue),
            );
        }
        if !(self.frame_hz.is_finite() && (0.0..=60.0).contains(&self.frame_hz)) {
            return err(
                "frame_hz",
                format!(
                    "{} is out of range; use 0–60 (0 sends no frame)",
                    self.frame_hz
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
        if !(5..=600).contains(&self.ctl_window_s) {
            return err(
                "ctl_window_s",
                format!("{} is out of range; use 5–600", self.ctl_window_s),
            );
        }
        if self.ctl_key.is_some() && self.ctl_key_file.is_some() {
            return err("ctl_key", "give ctl_key or ctl_key_file, not both".into());
        }
        if let Some(k) = &self.ctl_key
            && let Err(e) = auth::check_key(k.as_bytes())
        {
            return err("ctl_key", e);
        }
        if self.remote_ctl && self.ctl_key.is_none() && self.ctl_key_file.is_none() {
            return err(
                "remote_ctl",
                "remote commands need the cell's key: set ctl_key_file (a file only its owner \
                 may read) or ctl_key"
                    .into(),
            );
        }
        Ok(())
    }

    /// The cell's name: `cell`, else the graph's name (checked as a cell name).
    pub fn cell_name(&self, graph_name: &str) -> Result<String, ParamError> {
        let name = self.cell.clone().unwrap_or_else(|| graph_name.to_string());
        keys::check_cell(&name).map_err(|message| ParamError {
            key: "cell",
            message: format!(
                "the graph's name \"{graph_name}\" is not a cell name ({message}); set params.cell"
            ),
        })?;
        Ok(name)
    }

    /// The command key: `ctl_key`, or the first line of `ctl_key_file` (which must be readable
    /// by its owner only); `None` when neither is set.
    pub fn key(&self) -> Result<Option<Vec<u8>>, ParamError> {
        if let Some(k) = &self.ctl_key {
            return Ok(Some(k.as_bytes().to_vec()));
        }
        match &self.ctl_key_file {
            Some(path) => auth::read_key_file(path)
                .map(Some)
                .map_err(|message| ParamError {
                    key: "ctl_key_file",
                    message,
                }),
            None => Ok(None),
        }
    }

    /// The least time between two published frames, nanoseconds (`None`: no frames).
    pub fn frame_interval_ns(&self) -> Option<u64> {
        (self.frame_hz > 0.0).then(|| (1e9 / self.frame_hz) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_connect_to_a_router_on_this_machine_without_remote_commands() {
        let p = BridgeParams::default();
        assert_eq!(p.validate(), Ok(()));
        assert_eq!(p.connect, [DEFAULT_ENDPOINT]);
        assert!(!p.remote_ctl);
        assert_eq!(p.cell_name("sim-cell").unwrap(), "sim-cell");
        assert_eq!(p.frame_interval_ns(), Some(200_000_000));
    }

    #[test]
    fn a_bad_value_is_named_with_what_is_accepted() {
        let bad = |p: BridgeParams| p.validate().unwrap_err();
        let e = bad(BridgeParams {
            connect: vec!["udp/127.0.0.1:7447".into()],
            ..BridgeParams::default()
        });
        assert_eq!(e.key, "connect");
        assert!(e.message.contains("tcp/"), "{e}");
        let e = bad(BridgeParams {
            connect: vec!["tcp/localhost".into()],
            ..BridgeParams::default()
        });
        assert_eq!(e.key, "connect");
        let e = bad(BridgeParams {
            cell: Some("a/b".into()),
            ..BridgeParams::default()
        });
        assert_eq!(e.key, "cell");
        assert_eq!(
            bad(BridgeParams {
                queue: 8,
                ..BridgeParams::default()
            })
            .to_string(),
            "params.queue: 8 is out of range; use 16–65536"
        );
        assert_eq!(
            bad(BridgeParams {
                frame_hz: f64::NAN,
                ..BridgeParams::default()
            })
            .key,
            "frame_hz"
        );
        let e = bad(BridgeParams {
            remote_ctl: true,
            ..BridgeParams::default()
        });
        assert_eq!(e.key, "remote_ctl");
        let e = bad(BridgeParams {
            remote_ctl: true,
            ctl_key: Some("short".into()),
            ..BridgeParams::default()
        });
        assert_eq!(e.key, "ctl_key");
        let e = bad(BridgeParams {
            mode: Mode::Client,
            connect: vec![],
            ..BridgeParams::default()
        });
        assert_eq!(e.key, "connect");
        let ok = BridgeParams {
            remote_ctl: true,
            ctl_key: Some("0123456789abcdef".into()),
            ..BridgeParams::default()
        };
        assert_eq!(ok.validate(), Ok(()));
        assert_eq!(
            BridgeParams::default()
                .cell_name("bad name")
                .unwrap_err()
                .key,
            "cell"
        );
    }
}
