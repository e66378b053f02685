//! What the recorder counts per topic and per publisher: messages received and written,
//! sequence gaps (messages the recorder lost: its subscriber queue overflowed, or frames
//! replaced by newer ones before it read them), inputs refused by the checks, frames left out
//! by decimation.

use serde::{Deserialize, Serialize};
use shm_types::Stamp;

/// One publisher of a topic, told apart by node id and epoch (a restarted process is a new
/// publisher, its sequence starts again).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PublisherCount {
    /// Node id of the publisher.
    pub source: u32,
    /// Its epoch (process id).
    pub epoch: u32,
    /// First sequence number received (the ones before were published before the recorder
    /// subscribed).
    pub first_seq: u64,
    /// Last sequence number received.
    pub last_seq: u64,
    /// Messages received from it.
    pub received: u64,
    /// Messages missing between `first_seq` and `last_seq`.
    pub gaps: u64,
}

/// Counters of one recorded topic.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TopicStats {
    /// Topic name (`tactile/sample`).
    pub topic: String,
    /// Messages received.
    pub received: u64,
    /// Messages written to a file.
    pub written: u64,
    /// Messages lost before the recorder read them (sum of the sequence gaps).
    pub gaps: u64,
    /// Messages the input checks refused (bad CRC, NaN, repeated sequence).
    pub rejected: u64,
    /// Frames received but not written because of `frame_every`.
    pub decimated: u64,
    /// Bytes of encoded messages written.
    pub bytes: u64,
    /// Per publisher.
    pub publishers: Vec<PublisherCount>,
}

impl TopicStats {
    /// Counters for `topic`, all zero.
    pub fn new(topic: &str) -> Self {
        TopicStats {
            topic: topic.to_string(),
            ..TopicStats::default()
        }
    }

    /// Counts a received message; returns the gap before it (0 when in sequence).
    pub fn received(&mut self, stamp: &Stamp) -> u64 {
        self.received += 1;
        let found = self
            .publishers
            .iter_mut()
            .find(|p| p.source == stamp.source && p.epoch == stamp.epoch);
        let gap = match found {
            Some(p) => {
                let gap = stamp.seq.saturating_sub(p.last_seq + 1);
                p.gaps += gap;
                p.last_seq = p.last_seq.max(stamp.seq);
                p.received += 1;
                gap
            }
            None => {
                // First message of this publisher: allocation happens once per publisher.
                self.publishers.push(PublisherCount {
                    source: stamp.source,
                    epoch: stamp.epoch,
                    first_seq: stamp.seq,
                    last_seq: stamp.seq,
                    received: 1,
                    gaps: 0,
                });
                0
            }
        };
        self.gaps += gap;
        gap
    }
}

/// Everything the recorder counted, written on the `recorder/stats` channel and in each file's
/// `deftgrip.recorder.stats` metadata.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SessionStats {
    /// CLOCK_MONOTONIC time of this report.
    pub now_ns: u64,
    /// Files opened so far in this session (this one included).
    pub files: u32,
    /// Index of the file this report is in.
    pub file_index: u32,
    /// Messages written to this file.
    pub file_messages: u64,
    /// Recorder cycles run.
    pub cycles: u64,
    /// Cycles that stopped draining a topic at `max_per_cycle`.
    pub capped_cycles: u64,
    /// Longest cycle, microseconds.
    pub max_cycle_us: u64,
    /// Per topic, in the graph's input order.
    pub topics: Vec<TopicStats>,
}

impl SessionStats {
    /// Messages lost over every topic.
    pub fn gaps(&self) -> u64 {
        self.topics.iter().map(|t| t.gaps).sum()
    }

    /// The report as MCAP metadata: flat `key → value` strings.
    pub fn metadata(&self) -> std::collections::BTreeMap<String, String> {
        let mut m = std::collections::BTreeMap::new();
        m.insert("files".into(), self.files.to_string());
        m.insert("file_index".into(), self.file_index.to_string());
        m.insert("file_messages".into(), self.file_messages.to_string());
        m.insert("cycles".into(), self.cycles.to_string());
        m.insert("capped_cycles".into(), self.capped_cycles.to_string());
        m.insert("max_cycle_us".into(), self.max_cycle_us.to_string());
        m.insert("gaps".into(), self.gaps().to_string());
        for t in &self.topics {
            let k = &t.topic;
            m.insert(format!("{k}.received"), t.received.to_string());
            m.insert(format!("{k}.written"), t.written.to_string());
            m.insert(format!("{k}.gaps"), t.gaps.to_string());
            m.insert(format!("{k}.rejected"), t.rejected.to_string());
            m.insert(format!("{k}.decimated"), t.decimated.to_string());
            m.insert(format!("{k}.bytes"), t.bytes.to_string());
            m.insert(
                format!("{k}.publishers"),
                serde_json::to_string(&t.publishers).unwrap_or_default(),
            );
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stamp(seq: u64, source: u32, epoch: u32) -> Stamp {
        Stamp {
            seq,
            origin_ns: 0,
            publish_ns: 0,
            source,
            epoch,
        }
    }

    #[test]
    fn gaps_are_counted_per_publisher_and_a_restart_is_a_new_publisher() {
        let mut t = TopicStats::new("tactile/sample");
        assert_eq!(t.received(&stamp(5, 1, 10)), 0, "first seen: no gap");
        assert_eq!(t.received(&stamp(6, 1, 10)), 0);
        assert_eq!(t.received(&stamp(9, 1, 10)), 2, "7 and 8 lost");
        assert_eq!(t.received(&stamp(1, 2, 11)), 0, "another publisher");
        assert_eq!(t.received(&stamp(1, 1, 12)), 0, "publisher 1 restarted");
        assert_eq!(t.gaps, 2);
        assert_eq!(t.received, 5);
        assert_eq!(t.publishers.len(), 3);
        assert_eq!(t.publishers[0].first_seq, 5);
        assert_eq!(t.publishers[0].last_seq, 9);
        assert_eq!(t.publishers[0].received, 3);
    }
}
