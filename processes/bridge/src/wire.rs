//! What crosses zenoh: a message's exact bytes with a JSON attachment ([`Meta`]), and the
//! bridge's own records ([`Info`], [`Status`]), JSON. A station reads everything it receives
//! as untrusted: sizes are bounded, a message must have its topic's type, its exact size,
//! finite fields and (for control messages) a valid CRC ([`decode_message`]).

use serde::{Deserialize, Serialize};
use shm_types::service::{self, Payload};
use shm_types::{AnyMessage, Message, Stamp};

/// The longest attachment, [`Info`] or [`Status`] a station reads, bytes.
pub const MAX_META_BYTES: usize = 4096;
/// The longest [`Info`] a station reads, bytes (it carries the graph file, at most 1 MiB).
pub const MAX_INFO_BYTES: usize = (1 << 20) + 64 * 1024;
/// The version of the wire format, in every [`Meta`] and [`Info`].
pub const VERSION: u32 = 1;

/// The attachment of every bridged message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Meta {
    /// [`VERSION`].
    pub v: u32,
    /// The message's type name (`deftgrip.TactileSample.v1`), or `foxglove.CompressedImage`
    /// for a frame.
    #[serde(rename = "type")]
    pub type_name: &'static str,
    /// The message's stamp (a frame's header stamp).
    pub stamp: StampJson,
    /// When the bridge read it from shared memory (the cell's CLOCK_MONOTONIC).
    pub received_ns: u64,
    /// When the bridge handed it to zenoh (the cell's CLOCK_MONOTONIC).
    pub sent_ns: u64,
}

/// [`Stamp`] in JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StampJson {
    /// Per-publisher sequence number.
    pub seq: u64,
    /// Capture time of the data (cell clock).
    pub origin_ns: u64,
    /// Publish time (cell clock).
    pub publish_ns: u64,
    /// Publisher's node id.
    pub source: u32,
    /// Publisher instance.
    pub epoch: u32,
}

impl From<&Stamp> for StampJson {
    fn from(s: &Stamp) -> Self {
        StampJson {
            seq: s.seq,
            origin_ns: s.origin_ns,
            publish_ns: s.publish_ns,
            source: s.source,
            epoch: s.epoch,
        }
    }
}

impl From<StampJson> for Stamp {
    fn from(s: StampJson) -> Self {
        Stamp {
            seq: s.seq,
            origin_ns: s.origin_ns,
            publish_ns: s.publish_ns,
            source: s.source,
            epoch: s.epoch,
        }
    }
}

/// [`Meta`] as received: the type name owned.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct MetaIn {
    /// [`VERSION`].
    pub v: u32,
    /// The type name.
    #[serde(rename = "type")]
    pub type_name: String,
    /// The stamp.
    pub stamp: StampJson,
    /// Bridge receive time (cell clock).
    pub received_ns: u64,
    /// Bridge send time (cell clock).
    pub sent_ns: u64,
}

/// One bridged topic, in [`Info`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TopicInfo {
    /// The topic, `tactile/sample`.
    pub name: String,
    /// Its type name, or `foxglove.CompressedImage` for frames.
    #[serde(rename = "type")]
    pub type_name: String,
}

/// What `deftgrip/<cell>/_bridge/info` answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// [`VERSION`].
    pub v: u32,
    /// The cell's name.
    pub cell: String,
    /// The graph's `[graph] name`.
    pub graph: String,
    /// The graph's prefix on the robot PC.
    pub prefix: String,
    /// The graph file's path on the robot PC.
    pub graph_file: String,
    /// The graph file's text (a station builds its views from it).
    pub graph_toml: String,
    /// The bridged topics.
    pub topics: Vec<TopicInfo>,
    /// `jpeg` or `png`, and the most frames a second; `None` when frames are not bridged.
    pub frames: Option<(String, f64)>,
    /// Whether the cell answers signed commands.
    pub remote_ctl: bool,
    /// The bridge's pid on the robot PC.
    pub pid: u32,
}

/// What the bridge publishes on `deftgrip/<cell>/_bridge/status` once a second.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Status {
    /// The cell's CLOCK_MONOTONIC when it was sent.
    pub now_ns: u64,
    /// Messages read from shared memory.
    pub received: u64,
    /// Messages handed to zenoh.
    pub sent: u64,
    /// Messages dropped because the queue to the network was full.
    pub dropped: u64,
    /// Messages zenoh refused.
    pub failed: u64,
    /// Frames published.
    pub frames: u64,
    /// zenoh routers the session is connected to.
    pub routers: u32,
    /// zenoh peers the session is connected to.
    pub peers: u32,
    /// Times the session lost every router and peer, and found one again.
    pub reconnects: u32,
    /// Remote commands accepted and refused.
    pub ctl_accepted: u64,
    /// See `ctl_accepted`.
    pub ctl_refused: u64,
    /// The phase the phase machine entered last (`shm_types::Phase` code), 0 before the first
    /// `grasp/phase` message: a station that attaches between transitions knows it at once.
    #[serde(default)]
    pub phase: u32,
}

/// What is wrong with something received.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// No or an unreadable attachment.
    #[error("attachment: {0}")]
    Meta(String),
    /// The topic is none of the graph's.
    #[error("unknown topic \"{0}\"")]
    UnknownTopic(String),
    /// The attachment's type is not the topic's.
    #[error("{topic} carries {expected}, the attachment says {got}")]
    WrongType {
        /// The topic.
        topic: String,
        /// The topic's type.
        expected: &'static str,
        /// The attachment's.
        got: String,
    },
    /// The payload is not a whole message.
    #[error("{type_name} has {expected} bytes, the payload {got}")]
    Size {
        /// The type.
        type_name: &'static str,
        /// Its size.
        expected: usize,
        /// The payload's.
        got: usize,
    },
    /// A field is NaN or infinite.
    #[error("{0}: a field is not finite")]
    NotFinite(&'static str),
    /// A control message's CRC does not match.
    #[error("{0}: the CRC does not match")]
    Crc(&'static str),
    /// Not the version this station reads.
    #[error("wire format version {0}; this station reads version {VERSION}")]
    Version(u32),
}

/// Reads an attachment.
pub fn read_meta(bytes: Option<&[u8]>) -> Result<MetaIn, WireError> {
    let bytes = bytes.ok_or_else(|| WireError::Meta("none".into()))?;
    if bytes.len() > MAX_META_BYTES {
        return Err(WireError::Meta(format!(
            "{} bytes, more than {MAX_META_BYTES}",
            bytes.len()
        )));
    }
    let meta: MetaIn = serde_json::from_slice(bytes).map_err(|e| WireError::Meta(e.to_string()))?;
    if meta.v != VERSION {
        return Err(WireError::Version(meta.v));
    }
    Ok(meta)
}

/// The message `bytes` holds, checked against the topic's type (which the attachment must
/// name), size, finiteness and CRC.
pub fn decode_message(topic: &str, meta: &MetaIn, bytes: &[u8]) -> Result<AnyMessage, WireError> {
    let t = service::find(topic).ok_or_else(|| WireError::UnknownTopic(topic.to_string()))?;
    let Payload::Message(expected) = t.payload else {
        return Err(WireError::WrongType {
            topic: topic.to_string(),
            expected: recording::encode::COMPRESSED_IMAGE,
            got: meta.type_name.clone(),
        });
    };
    if meta.type_name != expected {
        return Err(WireError::WrongType {
            topic: topic.to_string(),
            expected,
            got: meta.type_name.clone(),
        });
    }
    fn read<T: Message>(bytes: &[u8]) -> Result<AnyMessage, WireError> {
        if bytes.len() != size_of::<T>() {
            return Err(WireError::Size {
                type_name: T::TYPE_NAME,
                expected: size_of::<T>(),
                got: bytes.len(),
            });
        }
        let m: T = bytemuck::pod_read_unaligned(bytes);
        if !m.is_finite() {
            return Err(WireError::NotFinite(T::TYPE_NAME));
        }
        if !m.crc_valid() {
            return Err(WireError::Crc(T::TYPE_NAME));
        }
        Ok(m.wrap())
    }
    shm_types::with_message_type!(expected, T => read::<T>(bytes),
        else Err(WireError::UnknownTopic(topic.to_string())))
}

/// Reads a JSON record of at most `max` bytes.
pub fn read_json<T: serde::de::DeserializeOwned>(bytes: &[u8], max: usize) -> Result<T, String> {
    if bytes.len() > max {
        return Err(format!("{} bytes, more than {max}", bytes.len()));
    }
    serde_json::from_slice(bytes).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::{SlipState, TactileSample};

    fn meta(type_name: &'static str) -> MetaIn {
        let m = Meta {
            v: VERSION,
            type_name,
            stamp: StampJson::from(&Stamp::captured_at(5)),
            received_ns: 6,
            sent_ns: 7,
        };
        read_meta(Some(&serde_json::to_vec(&m).unwrap())).unwrap()
    }

    #[test]
    fn a_message_comes_back_bit_for_bit() {
        let mut s: SlipState = bytemuck::Zeroable::zeroed();
        s.stamp.seq = 9;
        s.beta = 0.25;
        s.seal_if_sealed();
        let got = decode_message(
            "slip/state",
            &meta(SlipState::TYPE_NAME),
            bytemuck::bytes_of(&s),
        )
        .unwrap();
        assert_eq!(SlipState::unwrap(&got), Some(s));
    }

    #[test]
    fn garbage_is_refused_with_the_reason() {
        let mut s: SlipState = bytemuck::Zeroable::zeroed();
        s.seal_if_sealed();
        let bytes = bytemuck::bytes_of(&s);
        assert!(matches!(
            decode_message("slip/state", &meta(TactileSample::TYPE_NAME), bytes),
            Err(WireError::WrongType { .. })
        ));
        assert!(matches!(
            decode_message("slip/state", &meta(SlipState::TYPE_NAME), &bytes[1..]),
            Err(WireError::Size { .. })
        ));
        assert!(matches!(
            decode_message("slip/states", &meta(SlipState::TYPE_NAME), bytes),
            Err(WireError::UnknownTopic(_))
        ));
        let mut nan = s;
        nan.beta = f32::NAN;
        nan.seal_if_sealed();
        assert_eq!(
            decode_message(
                "slip/state",
                &meta(SlipState::TYPE_NAME),
                bytemuck::bytes_of(&nan)
            ),
            Err(WireError::NotFinite(SlipState::TYPE_NAME))
        );
        assert!(read_meta(None).is_err());
        assert!(read_meta(Some(b"{")).is_err());
        assert!(read_meta(Some(&vec![b' '; MAX_META_BYTES + 1])).is_err());
        let v2 = br#"{"v":2,"type":"x","stamp":{"seq":1,"origin_ns":1,"publish_ns":1,"source":1,"epoch":1},"received_ns":1,"sent_ns":1}"#;
        assert_eq!(read_meta(Some(v2)), Err(WireError::Version(2)));
    }

    #[test]
    fn a_sealed_message_with_a_bad_crc_is_refused() {
        let mut c: shm_types::GripCommand = bytemuck::Zeroable::zeroed();
        c.seal_if_sealed();
        let good = decode_message(
            "grasp/grip_command",
            &meta(shm_types::GripCommand::TYPE_NAME),
            bytemuck::bytes_of(&c),
        );
        assert!(good.is_ok(), "{good:?}");
        c.stamp.seq += 1;
        assert_eq!(
            decode_message(
                "grasp/grip_command",
                &meta(shm_types::GripCommand::TYPE_NAME),
                bytemuck::bytes_of(&c)
            ),
            Err(WireError::Crc(shm_types::GripCommand::TYPE_NAME))
        );
    }
}
