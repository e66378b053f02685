//! The station side of the zenoh bridge (`processes/bridge`): a zenoh client session that
//! subscribes to `deftgrip/<cell>/**`, checks what arrives as untrusted input and hands it on
//! decoded, with the cell it came from. `deftgrip fleet`, `top --zenoh`, `echo --zenoh`,
//! `record --zenoh` and `ctl --zenoh` are built on it.
//!
//! Every message keeps the cell's clock: its stamp and the bridge's receive and send times are
//! the cell's CLOCK_MONOTONIC. A station compares them with its own clock through
//! [`CellClock`], which takes the smallest `local receive − bridge send` seen as the offset
//! between the two clocks (the transit time of the fastest message is in it, so ages read on
//! the station are late by at most that).

use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use bridge::keys::{self, Key};
use bridge::wire::{self, Info, MetaIn, Status};
use runtime::graph::Graph;
use runtime::monotonic_ns;
use shm_types::AnyMessage;
use shm_types::service::{self, Payload, Topic};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::sample::{Sample, SampleKind};

/// Samples waiting for the station at most. The bridges' publishers drop rather than block, so
/// a station that falls behind loses samples at the bridges, never slows a cell.
const QUEUE: usize = 1 << 16;
/// How long a station waits for the cells' info.
pub const INFO_TIMEOUT: Duration = Duration::from_secs(3);

/// Something a station received, checked.
#[derive(Debug, Clone)]
pub enum Incoming {
    /// A message of a bridged topic, decoded and checked ([`wire::decode_message`]).
    Message {
        /// The cell.
        cell: String,
        /// The topic.
        topic: Topic,
        /// The attachment: stamp, bridge receive and send times.
        meta: MetaIn,
        /// The message.
        msg: AnyMessage,
        /// The station's CLOCK_MONOTONIC when it arrived.
        local_ns: u64,
    },
    /// A camera frame, `foxglove.CompressedImage` JSON as the recorder stores it.
    Frame {
        /// The cell.
        cell: String,
        /// The topic.
        topic: Topic,
        /// The attachment.
        meta: MetaIn,
        /// The encoded frame.
        data: Vec<u8>,
        /// The station's CLOCK_MONOTONIC when it arrived.
        local_ns: u64,
    },
    /// A bridge's status.
    Status {
        /// The cell.
        cell: String,
        /// The counters.
        status: Status,
        /// The station's CLOCK_MONOTONIC when it arrived.
        local_ns: u64,
    },
}

impl Incoming {
    /// The cell it came from.
    pub fn cell(&self) -> &str {
        match self {
            Incoming::Message { cell, .. }
            | Incoming::Frame { cell, .. }
            | Incoming::Status { cell, .. } => cell,
        }
    }
}

/// The offset between a cell's clock and the station's.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CellClock {
    /// Smallest `local receive − bridge send` seen, ns.
    offset_ns: Option<i128>,
}

impl CellClock {
    /// A message the bridge sent at `sent_ns` (cell clock) arrived at `local_ns`.
    pub fn saw(&mut self, local_ns: u64, sent_ns: u64) {
        let o = i128::from(local_ns) - i128::from(sent_ns);
        self.offset_ns = Some(self.offset_ns.map_or(o, |p| p.min(o)));
    }

    /// Something the station received: a message's or a frame's send time, or a status's.
    pub fn saw_incoming(&mut self, i: &Incoming) {
        match i {
            Incoming::Message { meta, local_ns, .. } | Incoming::Frame { meta, local_ns, .. } => {
                self.saw(*local_ns, meta.sent_ns);
            }
            Incoming::Status {
                status, local_ns, ..
            } => self.saw(*local_ns, status.now_ns),
        }
    }

    /// The cell's clock at station time `local_ns`, once a message came.
    pub fn cell_ns(&self, local_ns: u64) -> Option<u64> {
        let o = self.offset_ns?;
        u64::try_from((i128::from(local_ns) - o).max(0)).ok()
    }
}

/// A zenoh session of a station, subscribed to the bridged cells.
pub struct Station {
    session: zenoh::Session,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    endpoint: String,
    /// Samples refused (not deftgrip's, bad attachment, wrong type or size, bad CRC).
    pub refused: u64,
    warned: HashSet<String>,
}

impl std::fmt::Debug for Station {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Station")
            .field("endpoint", &self.endpoint)
            .field("refused", &self.refused)
            .finish_non_exhaustive()
    }
}

impl Station {
    /// Connects to the zenoh router (or listening bridge) at `endpoint` as a client and
    /// subscribes to the topics of `cell`, or of every cell.
    pub fn open(endpoint: &str, cell: Option<&str>) -> Result<Self> {
        if let Some(c) = cell {
            keys::check_cell(c).map_err(|e| anyhow!("--cell: {e}"))?;
        }
        let config = bridge::session::station(endpoint).map_err(|e| anyhow!("--zenoh: {e}"))?;
        let session = zenoh::open(config).wait().map_err(|e| {
            anyhow!(
                "cannot reach zenoh at {endpoint}: {e} (is a router there — `deftgrip router --listen {endpoint}` or zenohd — or a bridge listening on it?)"
            )
        })?;
        let subscriber = session
            .declare_subscriber(keys::all_topics(cell))
            .with(zenoh::handlers::FifoChannel::new(QUEUE))
            .wait()
            .map_err(|e| anyhow!("subscribing to {}: {e}", keys::all_topics(cell)))?;
        Ok(Station {
            session,
            subscriber,
            endpoint: endpoint.to_string(),
            refused: 0,
            warned: HashSet::new(),
        })
    }

    /// The info of `cell`, or of every cell that answers within `timeout`, by cell name.
    pub fn infos(&self, cell: Option<&str>, timeout: Duration) -> Result<BTreeMap<String, Info>> {
        let key = keys::info(cell);
        let replies = self
            .session
            .get(&key)
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(timeout)
            .wait()
            .map_err(|e| anyhow!("asking {key}: {e}"))?;
        let mut out = BTreeMap::new();
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else {
                continue;
            };
            let bytes = sample.payload().to_bytes();
            match wire::read_json::<Info>(&bytes, wire::MAX_INFO_BYTES) {
                Ok(info) if info.v == wire::VERSION && keys::check_cell(&info.cell).is_ok() => {
                    out.insert(info.cell.clone(), info);
                }
                Ok(info) => eprintln!(
                    "deftgrip: {}: info of wire version {} refused (this station reads {})",
                    sample.key_expr(),
                    info.v,
                    wire::VERSION
                ),
                Err(e) => eprintln!("deftgrip: {}: info refused: {e}", sample.key_expr()),
            }
        }
        Ok(out)
    }

    /// The next sample that passes the checks, waiting at most `timeout`; what fails them is
    /// counted in [`Station::refused`] and said once per kind of fault.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<Incoming>> {
        let until = Instant::now() + timeout;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            let sample = match self.subscriber.recv_timeout(left) {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(None),
                Err(e) => bail!("the zenoh subscriber closed: {e}"),
            };
            let local_ns = monotonic_ns();
            match check(&sample, local_ns) {
                Ok(Some(incoming)) => return Ok(Some(incoming)),
                Ok(None) => {}
                Err(e) => {
                    self.refused += 1;
                    let kind = format!("{}: {}", sample.key_expr(), e.kind());
                    if self.warned.insert(kind) {
                        eprintln!("deftgrip: {}: refused: {e}", sample.key_expr());
                    }
                }
            }
            if Instant::now() >= until {
                return Ok(None);
            }
        }
    }
}

/// Why a sample was refused.
#[derive(Debug, thiserror::Error)]
enum Refused {
    #[error("not a key of a deftgrip cell")]
    Key,
    #[error("{0}")]
    Wire(#[from] wire::WireError),
    #[error("a frame of {0} bytes, more than a recording may hold")]
    FrameSize(usize),
    #[error("status: {0}")]
    Status(String),
}

impl Refused {
    fn kind(&self) -> &'static str {
        match self {
            Refused::Key => "key",
            Refused::Wire(_) => "wire",
            Refused::FrameSize(_) => "frame size",
            Refused::Status(_) => "status",
        }
    }
}

fn check(sample: &Sample, local_ns: u64) -> Result<Option<Incoming>, Refused> {
    if sample.kind() != SampleKind::Put {
        return Ok(None);
    }
    let key = sample.key_expr().as_str();
    let Some(parsed) = keys::parse(key) else {
        return Err(Refused::Key);
    };
    let bytes = sample.payload().to_bytes();
    match parsed {
        Key::Bridge {
            cell,
            what: "status",
        } => {
            let status: Status =
                wire::read_json(&bytes, wire::MAX_META_BYTES).map_err(Refused::Status)?;
            Ok(Some(Incoming::Status {
                cell: cell.to_string(),
                status,
                local_ns,
            }))
        }
        Key::Bridge { .. } => Ok(None),
        Key::Topic { cell, topic } => {
            let attachment = sample.attachment().map(|a| a.to_bytes());
            let meta = wire::read_meta(attachment.as_deref())?;
            let t = service::find(topic)
                .ok_or_else(|| wire::WireError::UnknownTopic(topic.to_string()))?;
            match t.payload {
                Payload::Frame => {
                    if meta.type_name != recording::encode::COMPRESSED_IMAGE {
                        return Err(wire::WireError::WrongType {
                            topic: topic.to_string(),
                            expected: recording::encode::COMPRESSED_IMAGE,
                            got: meta.type_name,
                        }
                        .into());
                    }
                    if bytes.len() as u64 > recording::limits::MAX_MESSAGE_BYTES {
                        return Err(Refused::FrameSize(bytes.len()));
                    }
                    Ok(Some(Incoming::Frame {
                        cell: cell.to_string(),
                        topic: t,
                        meta,
                        data: bytes.into_owned(),
                        local_ns,
                    }))
                }
                Payload::Message(_) => {
                    let msg = wire::decode_message(topic, &meta, &bytes)?;
                    Ok(Some(Incoming::Message {
                        cell: cell.to_string(),
                        topic: t,
                        meta,
                        msg,
                        local_ns,
                    }))
                }
            }
        }
    }
}

/// The graph of a cell, from the text its bridge sent, checked as `deftgrip check` does (for a
/// machine with any number of CPUs: the station is not the robot PC).
pub fn graph_of(info: &Info) -> Result<Graph> {
    let path = Path::new(&info.graph_file);
    Graph::parse(path, &info.graph_toml, Some(&info.prefix), 1024)
        .map_err(anyhow::Error::from)
        .with_context(|| format!("the graph cell \"{}\" sent", info.cell))
}

/// `deftgrip router`: options.
#[derive(Debug, clap::Args)]
pub struct RouterArgs {
    /// Endpoints to listen on, `tcp/IP:port` (repeat for several).
    #[arg(long, default_value = bridge::DEFAULT_ENDPOINT)]
    pub listen: Vec<String>,
}

/// `deftgrip router`: a zenoh router (what `zenohd` is, without its plugins) that the cells'
/// bridges and the stations meet at, until SIGINT or SIGTERM.
pub fn router(args: &RouterArgs) -> Result<()> {
    let mut config = bridge::session::config(&bridge::session::Options {
        mode: bridge::Mode::Peer,
        connect: &[],
        listen: &args.listen,
        scouting: false,
        file: None,
    })
    .map_err(|e| anyhow!("--listen: {e}"))?;
    config
        .insert_json5("mode", "\"router\"")
        .map_err(|e| anyhow!("zenoh configuration: {e}"))?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("cannot start the router on {:?}: {e}", args.listen))?;
    println!(
        "zenoh router {} listening on {} (SIGINT or SIGTERM stops it)",
        session.zid(),
        args.listen.join(", ")
    );
    while !runtime::cycle::termination_requested() {
        std::thread::sleep(Duration::from_millis(200));
    }
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the router: {e}"))?;
    println!("zenoh router stopped");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clock_offset_is_the_fastest_message_seen() {
        let mut c = CellClock::default();
        assert_eq!(c.cell_ns(100), None);
        c.saw(1_000_500, 1_000);
        c.saw(1_000_300, 1_100);
        c.saw(1_002_000, 1_200);
        // offset = min(999_500, 999_200, 1_000_800) = 999_200
        assert_eq!(c.cell_ns(1_999_200), Some(1_000_000));
        // a cell clock ahead of the station's
        let mut ahead = CellClock::default();
        ahead.saw(10, 5_000);
        assert_eq!(ahead.cell_ns(20), Some(5_010));
    }
}
