//! What the recorder counts per topic and per publisher: messages received and written,
//! sequence gaps (messages the recorder lost: its subscriber queue overflowed, or frames
//! replaced by newer ones before it read them), inputs refused by the checks, frames left out
//! by decimation; and how long compressing a frame took ([`EncodeStats`]).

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
    /// The compression of frames, when frames are stored compressed.
    #[serde(default)]
    pub frame_encoding: Option<EncodeStats>,
}

/// Width of a bin of [`EncodeStats`]'s histogram, microseconds.
const ENCODE_BIN_US: u64 = 10;
/// Bins of [`EncodeStats`]'s histogram: 0–50 ms; longer encodes fall into the last one (their
/// exact maximum is kept apart).
const ENCODE_BINS: usize = 5000;

/// How long compressing frames took (on the recorder's encoder thread), with quantiles from a
/// fixed histogram of 10 µs bins, so that a recording of any length keeps a few kilobytes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EncodeStats {
    /// `png` or `jpeg`.
    pub codec: String,
    /// Frames compressed.
    pub frames: u64,
    /// Frames OpenCV could not compress (not written).
    pub failed: u64,
    /// Frames left out because the encoder thread still had its whole queue of earlier frames
    /// (the loop that drains the subscribers never waits for it).
    pub behind: u64,
    /// Bytes of compressed image data (before base64).
    pub image_bytes: u64,
    /// Mean encode time, microseconds.
    pub mean_us: f64,
    /// Median, microseconds (to a bin of 10 µs).
    pub p50_us: u64,
    /// 99th percentile, microseconds (to a bin of 10 µs).
    pub p99_us: u64,
    /// Longest, microseconds.
    pub max_us: u64,
    #[serde(skip)]
    total_us: u64,
    #[serde(skip)]
    bins: Vec<u32>,
}

impl EncodeStats {
    /// Empty counters for `codec`.
    pub fn new(codec: &str) -> Self {
        EncodeStats {
            codec: codec.to_string(),
            bins: vec![0; ENCODE_BINS],
            ..EncodeStats::default()
        }
    }

    /// Counts one frame compressed into `bytes` bytes in `us` microseconds.
    pub fn record(&mut self, us: u64, bytes: usize) {
        if self.bins.len() != ENCODE_BINS {
            self.bins = vec![0; ENCODE_BINS];
        }
        self.frames += 1;
        self.image_bytes += bytes as u64;
        self.total_us += us;
        self.max_us = self.max_us.max(us);
        let bin = ((us / ENCODE_BIN_US) as usize).min(ENCODE_BINS - 1);
        self.bins[bin] += 1;
        self.mean_us = self.total_us as f64 / self.frames as f64;
        self.p50_us = self.quantile(0.5);
        self.p99_us = self.quantile(0.99);
    }

    /// The counters without the histogram (what the reports carry).
    pub fn summary(&self) -> EncodeStats {
        EncodeStats {
            codec: self.codec.clone(),
            frames: self.frames,
            failed: self.failed,
            behind: self.behind,
            image_bytes: self.image_bytes,
            mean_us: self.mean_us,
            p50_us: self.p50_us,
            p99_us: self.p99_us,
            max_us: self.max_us,
            total_us: self.total_us,
            bins: Vec::new(),
        }
    }

    /// The `q` quantile (nearest rank), microseconds: the upper edge of its bin, at most the
    /// maximum.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.frames == 0 {
            return 0;
        }
        let rank = ((q * self.frames as f64).ceil() as u64).clamp(1, self.frames);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                if i == ENCODE_BINS - 1 {
                    return self.max_us;
                }
                return ((i as u64 + 1) * ENCODE_BIN_US).min(self.max_us);
            }
        }
        self.max_us
    }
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
        if let Some(e) = &self.frame_encoding {
            m.insert("frames.codec".into(), e.codec.clone());
            m.insert("frames.encoded".into(), e.frames.to_string());
            m.insert("frames.failed".into(), e.failed.to_string());
            m.insert("frames.behind".into(), e.behind.to_string());
            m.insert("frames.image_bytes".into(), e.image_bytes.to_string());
            m.insert("frames.encode_mean_us".into(), format!("{:.0}", e.mean_us));
            m.insert("frames.encode_p50_us".into(), e.p50_us.to_string());
            m.insert("frames.encode_p99_us".into(), e.p99_us.to_string());
            m.insert("frames.encode_max_us".into(), e.max_us.to_string());
        }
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

    #[test]
    fn encode_quantiles_come_from_the_histogram_and_never_pass_the_maximum() {
        let mut e = EncodeStats::new("jpeg");
        assert_eq!(e.quantile(0.5), 0);
        for us in 1..=100u64 {
            e.record(us * 10 - 5, 1000);
        }
        // 5, 15, …, 995 µs: the 50th is 495 µs, in the bin 490–500; the 99th 985 µs.
        assert_eq!(e.p50_us, 500);
        assert_eq!(e.p99_us, 990);
        assert_eq!(e.max_us, 995);
        assert!((e.mean_us - 500.0).abs() < 1e-9);
        assert_eq!(e.image_bytes, 100_000);
        e.record(80_000, 10);
        assert_eq!(e.quantile(1.0), 80_000, "beyond the last bin: the maximum");
        let m = SessionStats {
            frame_encoding: Some(e),
            ..SessionStats::default()
        }
        .metadata();
        assert_eq!(m["frames.codec"], "jpeg");
        assert_eq!(m["frames.encoded"], "101");
        assert_eq!(m["frames.encode_max_us"], "80000");
    }
}
