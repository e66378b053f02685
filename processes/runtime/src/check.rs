//! Input checks (DESIGN §2): every message a process receives is checked for its CRC, for
//! NaN/Inf, for a repeated sequence number, and for its age against the input's `max_age`.
//! A rejected message is counted and never handed to the process; sequence gaps are counted
//! (something upstream was lost) but the message is used.
//!
//! Two bounds keep a forged or corrupt stamp from doing lasting harm. An `origin_ns` later than
//! the receiver's clock by more than [`FUTURE_TOLERANCE_NS`] is rejected (`Future`): every
//! process of a graph stamps from one `CLOCK_MONOTONIC`, and such a stamp would never turn
//! stale. A receiver passes the time its step began, which messages published since then are
//! later than; so a stamp ahead of that time is judged again against the clock read now. A sequence number more than [`MAX_SEQ_JUMP`] ahead of the last one accepted from its
//! publisher is rejected (`Jump`) without moving the sequence, so one message with
//! `seq = u64::MAX` cannot make every later message of the real publisher look repeated. A
//! publisher that really jumped is followed again after [`JUMP_RESYNC`] jumps in a row.

use shm_types::{Message, RejectReason, Stamp};

/// Publishers one input tells apart (heartbeats have one per process).
const MAX_SOURCES: usize = 32;

/// How far an `origin_ns` may lie ahead of the receiver's clock: one clock for the whole graph,
/// so only the few microseconds between a publisher's stamp and the receiver's reading of its
/// clock, taken in the other order on another core, are legitimate.
pub const FUTURE_TOLERANCE_NS: u64 = 1_000_000;

/// The largest sequence step accepted from one publisher instance. Losses larger than this do
/// not happen on one service (a subscriber's buffer holds at most 64 samples); 2^24 is 4.6 h of
/// a 1 kHz topic.
pub const MAX_SEQ_JUMP: u64 = 1 << 24;

/// Jumps in a row from one publisher, with no accepted message between them, after which its
/// new sequence is followed. A forger's single jump is rejected while the real publisher goes
/// on; a real publisher that jumped (a counter reset by hand) is back after this many messages.
pub const JUMP_RESYNC: u32 = 8;

/// Counters of one input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InputCounts {
    /// Messages handed to the process.
    pub accepted: u64,
    /// Rejected, per [`RejectReason`] code.
    pub rejected: [u64; RejectReason::COUNT],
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
    /// Jumps in a row since the last accepted message.
    jumps: u32,
}

/// The checks of one input. Fixed size, no allocation: it runs inside realtime steps.
#[derive(Debug, Clone)]
pub struct InputCheck {
    max_age_ns: Option<u64>,
    /// The receiver's clock, read when a stamp is ahead of the `now_ns` it was given.
    clock: fn() -> u64,
    sources: [SourceSeq; MAX_SOURCES],
    n_sources: usize,
    counts: InputCounts,
}

impl InputCheck {
    /// Checks with an optional maximum age.
    pub fn new(max_age: Option<std::time::Duration>) -> Self {
        InputCheck {
            max_age_ns: max_age.map(|d| d.as_nanos() as u64),
            clock: crate::clock::monotonic_ns,
            sources: [SourceSeq::default(); MAX_SOURCES],
            n_sources: 0,
            counts: InputCounts::default(),
        }
    }

    /// The same checks with another clock (a virtual one, or a test's).
    pub fn with_clock(mut self, clock: fn() -> u64) -> Self {
        self.clock = clock;
        self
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
        if stamp.origin_ns > now_ns.saturating_add(FUTURE_TOLERANCE_NS)
            && stamp.origin_ns > (self.clock)().saturating_add(FUTURE_TOLERANCE_NS)
        {
            return Err(RejectReason::Future);
        }
        if let Some(max_age) = self.max_age_ns {
            let age = now_ns.saturating_sub(stamp.origin_ns);
            if age > max_age {
                // A stale message still advances the sequence: a later fresh one is no gap.
                // A stale jump does not: it is rejected as a jump.
                return match self.advance(stamp) {
                    Err(RejectReason::Jump) => Err(RejectReason::Jump),
                    _ => Err(RejectReason::Stale),
                };
            }
        }
        self.advance(stamp)
    }

    /// Records `stamp.seq` for its publisher: `Repeat` when it is not newer than the last,
    /// `Jump` when it is more than [`MAX_SEQ_JUMP`] ahead (and the last is kept).
    fn advance(&mut self, stamp: &Stamp) -> Result<(), RejectReason> {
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
                    jumps: 0,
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
                jumps: 0,
            };
        }
        if stamp.seq <= s.last_seq {
            return Err(RejectReason::Repeat);
        }
        // The first message of an instance starts anywhere (a subscriber joins late); after
        // that the sequence moves by bounded steps.
        if s.last_seq != 0 && stamp.seq - s.last_seq > MAX_SEQ_JUMP {
            s.jumps += 1;
            if s.jumps < JUMP_RESYNC {
                return Err(RejectReason::Jump);
            }
            // The publisher really moved on: follow it, and count no gap for the jump.
            s.jumps = 0;
            s.last_seq = stamp.seq;
            return Ok(());
        }
        if s.last_seq != 0 && stamp.seq > s.last_seq + 1 {
            self.counts.gaps += stamp.seq - s.last_seq - 1;
        }
        s.jumps = 0;
        s.last_seq = stamp.seq;
        Ok(())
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
    fn an_origin_in_the_future_is_rejected_and_a_late_sample_still_turns_stale() {
        fn clock() -> u64 {
            1_000 * MS
        }
        let mut c = InputCheck::new(Some(Duration::from_millis(20))).with_clock(clock);
        let now = clock();
        // One hour ahead: never stale by age, so only the future check can catch it.
        assert_eq!(
            c.check(&sample(1, now + 3_600_000 * MS), now),
            Err(RejectReason::Future)
        );
        assert_eq!(
            c.check(&sample(2, now + FUTURE_TOLERANCE_NS), now),
            Ok(()),
            "within the tolerance a stamp read on another core is fresh"
        );
        assert_eq!(
            c.check(&sample(3, now + 2 * MS), now),
            Err(RejectReason::Future)
        );
        // A step that began earlier: judged against the clock now.
        assert_eq!(c.check(&sample(4, now), now - 5 * MS), Ok(()));
        // Without a max_age the future check still holds.
        let mut unbounded = InputCheck::new(None).with_clock(clock);
        assert_eq!(
            unbounded.check(&sample(1, u64::MAX), now),
            Err(RejectReason::Future)
        );
        assert_eq!(c.counts().rejected(RejectReason::Future), 2);
    }

    #[test]
    fn a_forged_seq_of_u64_max_does_not_lock_the_real_publisher_out() {
        let mut c = InputCheck::new(None);
        assert_eq!(c.check(&sample(10, 0), 0), Ok(()));
        assert_eq!(c.check(&sample(u64::MAX, 0), 0), Err(RejectReason::Jump));
        // The real publisher goes on where it was, and every one of its messages is taken.
        for seq in 11..=40 {
            assert_eq!(c.check(&sample(seq, 0), 0), Ok(()), "seq {seq}");
            // The forger keeps trying between them: never more than one jump in a row.
            assert_eq!(
                c.check(&sample(u64::MAX - seq, 0), 0),
                Err(RejectReason::Jump)
            );
        }
        assert_eq!(c.counts().accepted, 31);
        assert_eq!(c.counts().rejected(RejectReason::Jump), 31);
        assert_eq!(c.counts().gaps, 0, "a rejected jump is no gap");
    }

    #[test]
    fn a_step_at_the_bound_is_a_gap_and_a_real_jump_is_followed_after_the_resync_count() {
        let mut c = InputCheck::new(None);
        assert_eq!(c.check(&sample(1, 0), 0), Ok(()));
        assert_eq!(c.check(&sample(1 + MAX_SEQ_JUMP, 0), 0), Ok(()));
        assert_eq!(c.counts().gaps, MAX_SEQ_JUMP - 1);
        let base = 1 + MAX_SEQ_JUMP;
        let far = base + 10 * MAX_SEQ_JUMP;
        for k in 0..u64::from(JUMP_RESYNC) - 1 {
            assert_eq!(c.check(&sample(far + k, 0), 0), Err(RejectReason::Jump));
        }
        let resync = far + u64::from(JUMP_RESYNC) - 1;
        assert_eq!(
            c.check(&sample(resync, 0), 0),
            Ok(()),
            "followed after the count"
        );
        assert_eq!(c.check(&sample(resync + 1, 0), 0), Ok(()));
        assert_eq!(c.check(&sample(base + 1, 0), 0), Err(RejectReason::Repeat));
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
