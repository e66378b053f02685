//! Input checks (DESIGN §2): every message a process receives is checked for its CRC, for
//! NaN/Inf, for a repeated sequence number, and for its age against the input's `max_age`.
//! A rejected message is counted and never handed to the process; sequence gaps are counted
//! (something upstream was lost) but the message is used.

use shm_types::{Message, RejectReason, Stamp};

/// Publishers one input tells apart (heartbeats have one per process).
const MAX_SOURCES: usize = 32;

/// Counters of one input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputCounts {
    /// Messages handed to the process.
    pub accepted: u64,
    /// Rejected, per [`RejectReason`] code.
    pub rejected: [u64; 6],
    /// Messages missing between two accepted ones (sum of gap sizes).
    pub gaps: u64,
}

impl InputCounts {
    /// Rejections for `reason`.
    pub fn rejected(&self, reason: RejectReason) -> u64 {
        self.rejected[reason.code() as usize]
    }

    /// All rejections.
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }

    /// The rejections counted since `before`, e.g. "1 stale", or `None` when there were none
    /// (for logging the loss of a command, which is rare and matters).
    pub fn rejected_since(&self, before: &InputCounts) -> Option<String> {
        let parts: Vec<String> = self
            .rejected
            .iter()
            .zip(&before.rejected)
            .enumerate()
            .filter(|(_, (now, was))| now > was)
            .map(|(code, (now, was))| {
                let reason = RejectReason::try_from(code as u32)
                    .map_or_else(|_| format!("reason {code}"), |r| format!("{r:?}"));
                format!("{} {}", now - was, reason.to_lowercase())
            })
            .collect();
        (!parts.is_empty()).then(|| parts.join(", "))
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct SourceSeq {
    source: u32,
    epoch: u32,
    last_seq: u64,
}

/// The checks of one input. Fixed size, no allocation: it runs inside realtime steps.
#[derive(Debug, Clone)]
pub struct InputCheck {
    max_age_ns: Option<u64>,
    sources: [SourceSeq; MAX_SOURCES],
    n_sources: usize,
    counts: InputCounts,
}

impl InputCheck {
    /// Checks with an optional maximum age.
    pub fn new(max_age: Option<std::time::Duration>) -> Self {
        InputCheck {
            max_age_ns: max_age.map(|d| d.as_nanos() as u64),
            sources: [SourceSeq::default(); MAX_SOURCES],
            n_sources: 0,
            counts: InputCounts::default(),
        }
    }

    /// The counters so far.
    pub fn counts(&self) -> &InputCounts {
        &self.counts
    }

    /// Counts a rejection the process found itself (a range check, a bad enum code).
    pub fn reject(&mut self, reason: RejectReason) {
        self.counts.rejected[reason.code() as usize] += 1;
    }

    /// Checks `msg` received at `now_ns`; `Ok` means use it.
    pub fn check<T: Message>(&mut self, msg: &T, now_ns: u64) -> Result<(), RejectReason> {
        let verdict = self.verdict(msg, now_ns);
        match verdict {
            Ok(()) => self.counts.accepted += 1,
            Err(reason) => self.reject(reason),
        }
        verdict
    }

    /// Checks a stamp alone (frames: the header has no CRC, the pixels are not checked).
    pub fn check_stamp(&mut self, stamp: &Stamp, now_ns: u64) -> Result<(), RejectReason> {
        let verdict = self.sequence_and_age(stamp, now_ns);
        match verdict {
            Ok(()) => self.counts.accepted += 1,
            Err(reason) => self.reject(reason),
        }
        verdict
    }

    fn verdict<T: Message>(&mut self, msg: &T, now_ns: u64) -> Result<(), RejectReason> {
        // The CRC first: the fields of a corrupted message cannot be trusted, the seq neither.
        if !msg.crc_valid() {
            return Err(RejectReason::Crc);
        }
        if !msg.is_finite() {
            return Err(RejectReason::NonFinite);
        }
        self.sequence_and_age(msg.stamp(), now_ns)
    }

    fn sequence_and_age(&mut self, stamp: &Stamp, now_ns: u64) -> Result<(), RejectReason> {
        if let Some(max_age) = self.max_age_ns {
            let age = now_ns.saturating_sub(stamp.origin_ns);
            if age > max_age {
                // A stale message still advances the sequence: a later fresh one is no gap.
                self.advance(stamp);
                return Err(RejectReason::Stale);
            }
        }
        if self.advance(stamp) {
            Ok(())
        } else {
            Err(RejectReason::Repeat)
        }
    }

    /// Records `stamp.seq` for its publisher; `false` when it is not newer than the last.
    fn advance(&mut self, stamp: &Stamp) -> bool {
        let slot = match self.sources[..self.n_sources]
            .iter()
            .position(|s| s.source == stamp.source)
        {
            Some(i) => i,
            None if self.n_sources < MAX_SOURCES => {
                self.n_sources += 1;
                self.sources[self.n_sources - 1] = SourceSeq {
                    source: stamp.source,
                    epoch: stamp.epoch,
                    last_seq: 0,
                };
                self.n_sources - 1
            }
            // More publishers than slots: reuse the last slot rather than reject.
            None => MAX_SOURCES - 1,
        };
        let s = &mut self.sources[slot];
        if s.source != stamp.source || s.epoch != stamp.epoch {
            // A restarted publisher: its sequence starts again.
            *s = SourceSeq {
                source: stamp.source,
                epoch: stamp.epoch,
                last_seq: 0,
            };
        }
        if stamp.seq <= s.last_seq {
            return false;
        }
        if s.last_seq != 0 && stamp.seq > s.last_seq + 1 {
            self.counts.gaps += stamp.seq - s.last_seq - 1;
        }
        s.last_seq = stamp.seq;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use shm_types::{Sealed, TactileSample};
    use std::time::Duration;

    fn sample(seq: u64, origin_ns: u64) -> TactileSample {
        let mut s = TactileSample::zeroed();
        s.stamp = Stamp {
            seq,
            origin_ns,
            publish_ns: origin_ns,
            source: 3,
            epoch: 77,
        };
        s.n_tactels = 2;
        s.force_n[..2].copy_from_slice(&[1.0, 2.0]);
        s.seal();
        s
    }

    const MS: u64 = 1_000_000;

    #[test]
    fn fresh_in_order_samples_are_accepted() {
        let mut c = InputCheck::new(Some(Duration::from_millis(20)));
        for seq in 1..=5 {
            assert_eq!(
                c.check(&sample(seq, seq * 10 * MS), seq * 10 * MS + MS),
                Ok(())
            );
        }
        assert_eq!(c.counts().accepted, 5);
        assert_eq!(c.counts().rejected_total(), 0);
    }

    #[test]
    fn rejections_since_an_earlier_count_are_named() {
        let mut c = InputCheck::new(Some(Duration::from_millis(10)));
        let before = *c.counts();
        assert_eq!(c.counts().rejected_since(&before), None);
        c.reject(RejectReason::Stale);
        c.reject(RejectReason::Stale);
        c.reject(RejectReason::Crc);
        assert_eq!(
            c.counts().rejected_since(&before).as_deref(),
            Some("2 stale, 1 crc")
        );
    }

    #[test]
    fn a_sample_older_than_max_age_is_rejected_as_stale() {
        let mut c = InputCheck::new(Some(Duration::from_millis(20)));
        assert_eq!(
            c.check(&sample(1, 100 * MS), 121 * MS),
            Err(RejectReason::Stale)
        );
        assert_eq!(
            c.check(&sample(2, 100 * MS), 120 * MS),
            Ok(()),
            "exactly max_age is still fresh"
        );
        assert_eq!(c.counts().rejected(RejectReason::Stale), 1);
        assert_eq!(c.counts().gaps, 0, "a stale message is no gap");
    }

    #[test]
    fn a_repeated_or_older_sequence_is_rejected() {
        let mut c = InputCheck::new(None);
        assert_eq!(c.check(&sample(5, 0), 0), Ok(()));
        assert_eq!(c.check(&sample(5, 0), 0), Err(RejectReason::Repeat));
        assert_eq!(c.check(&sample(4, 0), 0), Err(RejectReason::Repeat));
        assert_eq!(c.counts().rejected(RejectReason::Repeat), 2);
    }

    #[test]
    fn gaps_are_counted_and_the_message_is_used() {
        let mut c = InputCheck::new(None);
        assert_eq!(c.check(&sample(1, 0), 0), Ok(()));
        assert_eq!(c.check(&sample(5, 0), 0), Ok(()));
        assert_eq!(c.counts().gaps, 3);
    }

    #[test]
    fn a_restarted_publisher_starts_its_sequence_again() {
        let mut c = InputCheck::new(None);
        assert_eq!(c.check(&sample(100, 0), 0), Ok(()));
        let mut restarted = sample(1, 0);
        restarted.stamp.epoch = 78;
        restarted.seal();
        assert_eq!(c.check(&restarted, 0), Ok(()));
    }

    #[test]
    fn nan_is_rejected_even_with_a_valid_crc() {
        let mut c = InputCheck::new(None);
        let mut s = sample(1, 0);
        s.force_n[1] = f32::NAN;
        s.seal();
        assert_eq!(c.check(&s, 0), Err(RejectReason::NonFinite));
    }

    #[test]
    fn a_bad_crc_is_rejected_before_anything_else() {
        let mut c = InputCheck::new(Some(Duration::from_millis(1)));
        let mut s = sample(1, 0);
        s.force_n[0] = 9.0; // changed after sealing
        assert_eq!(c.check(&s, 10 * MS), Err(RejectReason::Crc));
        assert_eq!(c.counts().rejected(RejectReason::Crc), 1);
        assert_eq!(c.counts().rejected(RejectReason::Stale), 0);
    }
}
