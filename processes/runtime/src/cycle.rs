//! The loops every process runs: a periodic loop released on a fixed schedule, and a trigger
//! loop released by an input, each with a deadline.
//!
//! A deadline counts lateness of release, not only execution time (DESIGN §4): a step is a miss
//! when it *completes* after `release + deadline`, so a step that starts late is a miss even if
//! it then runs fast. Release times of the periodic loop are fixed in advance
//! (`start + k·period`), never "period after the last wake", so lateness cannot hide in drift.
//! Releases skipped entirely (the process was stopped or starved for longer than a period) are
//! taken over by the next step; each is a miss when its own deadline has passed by the time that
//! step completes (with the default deadline of one period, always).
//!
//! **Fault injection** (tests and fault drills only, off unless asked for): with
//! `DEFTGRIP_FAULT_SPIKE_MS=<ms>` in a process's environment, each SIGUSR1 makes the next step
//! of its loop busy-spin for that long before it runs, inside the loop's timing of the step
//! (so the step completes late, a real deadline miss of the running process: see
//! [`arm_fault_injection`]). Without the variable SIGUSR1 does nothing (iceoryx2's signal
//! handler takes it).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_posix::signal::SignalHandler;

use crate::clock::monotonic_ns;
use crate::node::Ipc;
use crate::{LoopError, RuntimeError};

pub use contract::Flow;

/// Why a loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// A step returned [`Flow::Stop`].
    Done,
    /// SIGTERM or SIGINT.
    Signal,
}

/// One release of a loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Release number, from 0.
    pub index: u64,
    /// When the step should have started (periodic) or its trigger arrived (trigger).
    pub release_ns: u64,
    /// When it did start.
    pub now_ns: u64,
    /// `true` when the trigger loop woke because its deadline passed without input.
    pub timed_out: bool,
    /// `true` when a periodic loop woke between releases because an input was notified; the
    /// step may read inputs but is not a release (not counted in the loop statistics).
    pub input: bool,
}

impl Tick {
    /// Release lateness, nanoseconds.
    pub fn lateness_ns(&self) -> u64 {
        self.now_ns.saturating_sub(self.release_ns)
    }
}

/// Timing statistics of a loop. Allocated once in `new`; recording does not allocate.
#[derive(Debug, Clone)]
pub struct LoopStats {
    /// Steps run.
    pub loop_count: u64,
    /// Steps that completed after `release + deadline`, plus skipped releases whose own
    /// deadline had passed when the step that took them over completed.
    pub deadline_misses: u64,
    /// Releases skipped because the loop was more than a period late.
    pub skipped: u64,
    /// Release lateness, nanoseconds: from the earliest release a step covers (the first one
    /// skipped, when the loop was more than a period late) to the step's start.
    pub lateness: Histogram<u64>,
    /// Execution time of the step, nanoseconds.
    pub execution: Histogram<u64>,
}

impl LoopStats {
    fn new() -> Self {
        let h = || {
            Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("static histogram bounds are valid")
        };
        LoopStats {
            loop_count: 0,
            deadline_misses: 0,
            skipped: 0,
            lateness: h(),
            execution: h(),
        }
    }

    fn record(&mut self, release_ns: u64, start_ns: u64, end_ns: u64, deadline_ns: u64) {
        self.record_covering(release_ns, 0, 0, start_ns, end_ns, deadline_ns);
    }

    /// Records a step that ran for the release at `release_ns` and took over the `skipped`
    /// releases before it (`period_ns` apart), which never ran on their own. Each skipped
    /// release is a miss when its own deadline has passed at `end_ns`: with a deadline of one
    /// period (the default) every skipped release is one; a process that only needs its work
    /// done within a longer deadline (a simulator catching up on elapsed time) misses only
    /// when the step that covers a release completes after that release's deadline.
    fn record_covering(
        &mut self,
        release_ns: u64,
        skipped: u64,
        period_ns: u64,
        start_ns: u64,
        end_ns: u64,
        deadline_ns: u64,
    ) {
        self.loop_count += 1;
        let earliest = release_ns.saturating_sub(skipped * period_ns);
        for j in 1..=skipped {
            let r = release_ns.saturating_sub(j * period_ns);
            self.deadline_misses += u64::from(end_ns > r.saturating_add(deadline_ns));
        }
        self.lateness
            .saturating_record(start_ns.saturating_sub(earliest).max(1));
        self.execution
            .saturating_record(end_ns.saturating_sub(start_ns).max(1));
        if end_ns > release_ns.saturating_add(deadline_ns) {
            self.deadline_misses += 1;
        }
    }
}

/// The environment variable that arms the busy-spike fault injection: the spike's length in
/// milliseconds (1 to 10000).
pub const FAULT_SPIKE_ENV: &str = "DEFTGRIP_FAULT_SPIKE_MS";

/// Length of an injected spike, nanoseconds; 0 while disarmed.
static SPIKE_NS: AtomicU64 = AtomicU64::new(0);
/// Set by SIGUSR1, taken by the next step.
static SPIKE_PENDING: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigusr1(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    SPIKE_PENDING.store(true, Ordering::Relaxed);
}

/// Arms the busy-spike fault injection when [`FAULT_SPIKE_ENV`] is set (called once by
/// [`crate::process::ProcessCtx::open`]): installs a SIGUSR1 handler that makes the next step
/// of the loop busy-spin for the given time (see [`inject_pending_spike`]). Returns the spike
/// length when armed. A value that is not 1 to 10000 ms is an error.
///
/// This is a test facility: it lets a fault suite put a real, measured overrun into the step
/// of a running process (the loop statistics, the health report and the supervisor see it as
/// they would see a slow step), which neither SIGSTOP (the process does not run at all) nor a
/// mock (the process is not the real one) can do.
pub fn arm_fault_injection() -> Result<Option<Duration>, RuntimeError> {
    let Ok(text) = std::env::var(FAULT_SPIKE_ENV) else {
        return Ok(None);
    };
    let ms: u64 = text
        .trim()
        .parse()
        .ok()
        .filter(|ms| (1..=10_000).contains(ms))
        .ok_or_else(|| RuntimeError::Env {
            var: FAULT_SPIKE_ENV,
            value: text.clone(),
            what: "give the spike in milliseconds, 1 to 10000".into(),
        })?;
    SPIKE_NS.store(ms * 1_000_000, Ordering::Relaxed);
    // iceoryx2's signal handler, created on first use, takes every non-fatal signal (SIGUSR1
    // included) for itself; it is created now (no signal is pending at start-up, so nothing is
    // lost) so that the SIGUSR1 handler below replaces its one and is not replaced by it.
    let _ = SignalHandler::last_signal();
    // SAFETY: `sigaction` is given a zeroed struct with a valid handler address (an
    // `extern "C" fn(c_int)` that only stores an atomic) and an empty mask; SA_RESTART keeps
    // interrupted system calls going.
    let ok = unsafe {
        let mut action: libc::sigaction = core::mem::zeroed();
        action.sa_sigaction = on_sigusr1 as extern "C" fn(libc::c_int) as usize;
        action.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut action.sa_mask);
        libc::sigaction(libc::SIGUSR1, &action, core::ptr::null_mut()) == 0
    };
    if !ok {
        return Err(RuntimeError::Env {
            var: FAULT_SPIKE_ENV,
            value: text,
            what: format!(
                "cannot install the SIGUSR1 handler: {}",
                std::io::Error::last_os_error()
            ),
        });
    }
    tracing::warn!("fault injection armed: SIGUSR1 makes the next step busy-spin {ms} ms");
    Ok(Some(Duration::from_millis(ms)))
}

/// `true` once SIGINT or SIGTERM arrived (the handler is installed on the first call), for
/// tools that run until they are told to stop.
pub fn termination_requested() -> bool {
    SignalHandler::termination_requested()
}

/// Busy-spins for the armed spike length when a SIGUSR1 arrived since the last step; the
/// loops call it at the start of every step they time. Returns `true` when it spun.
pub fn inject_pending_spike() -> bool {
    if !SPIKE_PENDING.swap(false, Ordering::Relaxed) {
        return false;
    }
    let until = monotonic_ns().saturating_add(SPIKE_NS.load(Ordering::Relaxed));
    while monotonic_ns() < until {
        core::hint::spin_loop();
    }
    true
}

/// The fixed release schedule of a periodic loop; pure arithmetic, tested without a clock.
#[derive(Debug, Clone, Copy)]
pub struct Schedule {
    start_ns: u64,
    period_ns: u64,
    next: u64,
}

impl Schedule {
    /// Releases at `start_ns + k·period`.
    pub fn new(start_ns: u64, period: Duration) -> Self {
        Schedule {
            start_ns,
            period_ns: period.as_nanos().max(1) as u64,
            next: 0,
        }
    }

    /// Time of the next release.
    pub fn next_release_ns(&self) -> u64 {
        self.start_ns + self.next * self.period_ns
    }

    /// Takes the release due at `now_ns`: returns its index and time, and how many releases
    /// were skipped because `now_ns` is past the one after it too.
    pub fn take(&mut self, now_ns: u64) -> (u64, u64, u64) {
        let due = now_ns.saturating_sub(self.start_ns) / self.period_ns;
        let skipped = due.saturating_sub(self.next);
        let index = self.next.max(due);
        self.next = index + 1;
        (index, self.start_ns + index * self.period_ns, skipped)
    }
}

/// Runs `step` every `period` until it returns [`Flow::Stop`] or a termination signal arrives.
/// When one of `inputs` is notified between releases, `step` is also called with
/// `tick.input = true` so the process can take the input as it arrives (not counted as a
/// release).
pub fn run_periodic(
    period: Duration,
    deadline: Option<Duration>,
    inputs: &[&Listener<Ipc>],
    stats: &mut LoopStats,
    mut step: impl FnMut(Tick, &LoopStats) -> Flow,
) -> Result<Exit, RuntimeError> {
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(LoopError::from)?;
    // An interval keeps the WaitSet non-empty and bounds the time between wake-ups.
    let _interval = waitset.attach_interval(period).map_err(LoopError::from)?;
    let mut guards = Vec::with_capacity(inputs.len());
    for l in inputs {
        guards.push(waitset.attach_notification(*l).map_err(LoopError::from)?);
    }
    let deadline_ns = deadline.unwrap_or(period).as_nanos() as u64;
    let mut schedule = Schedule::new(monotonic_ns() + period.as_nanos() as u64, period);
    loop {
        let now = monotonic_ns();
        let release = schedule.next_release_ns();
        if now < release {
            let timeout = Duration::from_nanos(release - now);
            let mut notified = false;
            let result = waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        for (l, g) in inputs.iter().zip(&guards) {
                            if id.has_event_from(g) {
                                let _ = l.try_wait(|_| {});
                                notified = true;
                            }
                        }
                        CallbackProgression::Continue
                    },
                    timeout,
                )
                .map_err(LoopError::from)?;
            // `Interrupt` is any signal that broke the wait (EINTR: SIGCONT after a SIGSTOP,
            // …); SIGINT and SIGTERM come back as `TerminationRequest` on the next call.
            if result == WaitSetRunResult::TerminationRequest {
                return Ok(Exit::Signal);
            }
            if notified {
                let now = monotonic_ns();
                let tick = Tick {
                    index: schedule.next,
                    release_ns: now,
                    now_ns: now,
                    timed_out: false,
                    input: true,
                };
                if step(tick, stats) == Flow::Stop {
                    return Ok(Exit::Done);
                }
            }
            continue;
        }
        // A loop that is always late never waits; it must still see SIGINT/SIGTERM.
        if SignalHandler::termination_requested() {
            return Ok(Exit::Signal);
        }
        let (index, release_ns, skipped) = schedule.take(now);
        stats.skipped += skipped;
        let tick = Tick {
            index,
            release_ns,
            now_ns: now,
            timed_out: false,
            input: false,
        };
        inject_pending_spike();
        let flow = step(tick, stats);
        stats.record_covering(
            release_ns,
            skipped,
            period.as_nanos() as u64,
            now,
            monotonic_ns(),
            deadline_ns,
        );
        if flow == Flow::Stop {
            return Ok(Exit::Done);
        }
    }
}

/// Runs `step` whenever `trigger` is notified, and with `timed_out = true` when nothing arrived
/// within `deadline` (the input is late: the step decides what that means, e.g. HOLD).
/// `others` are further listeners whose wake-ups also release a step.
pub fn run_triggered(
    trigger: &Listener<Ipc>,
    deadline: Duration,
    others: &[&Listener<Ipc>],
    stats: &mut LoopStats,
    mut step: impl FnMut(Tick, &LoopStats) -> Flow,
) -> Result<Exit, RuntimeError> {
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(LoopError::from)?;
    let trigger_guard = waitset
        .attach_deadline(trigger, deadline)
        .map_err(LoopError::from)?;
    let mut guards = Vec::with_capacity(others.len());
    for l in others {
        guards.push(waitset.attach_notification(*l).map_err(LoopError::from)?);
    }
    let deadline_ns = deadline.as_nanos() as u64;
    let mut index = 0u64;
    let mut stop = false;
    loop {
        let result = waitset
            .wait_and_process_once(|id| {
                let now = monotonic_ns();
                let timed_out = id.has_missed_deadline(&trigger_guard);
                if id.has_event_from(&trigger_guard) {
                    let _ = trigger.try_wait(|_| {});
                }
                for l in others {
                    let _ = l.try_wait(|_| {});
                }
                // The wake-up is the release: lateness here is scheduling delay after the
                // notification, which the kernel does not tell us; it is counted from `now`.
                let tick = Tick {
                    index,
                    release_ns: now,
                    now_ns: now,
                    timed_out,
                    input: false,
                };
                index += 1;
                inject_pending_spike();
                if step(tick, stats) == Flow::Stop {
                    stop = true;
                }
                stats.record(now, now, monotonic_ns(), deadline_ns);
                if stop {
                    CallbackProgression::Stop
                } else {
                    CallbackProgression::Continue
                }
            })
            .map_err(LoopError::from)?;
        match result {
            // See run_periodic: only a termination request ends the loop.
            WaitSetRunResult::TerminationRequest => return Ok(Exit::Signal),
            _ if stop => return Ok(Exit::Done),
            _ => {}
        }
    }
}

/// Fresh statistics for a loop.
pub fn loop_stats() -> LoopStats {
    LoopStats::new()
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn releases_are_fixed_in_advance_and_do_not_drift() {
        let mut s = Schedule::new(1000 * MS, Duration::from_millis(10));
        assert_eq!(s.next_release_ns(), 1000 * MS);
        // Woken 3 ms late: the release time is still the nominal one.
        assert_eq!(s.take(1003 * MS), (0, 1000 * MS, 0));
        assert_eq!(s.next_release_ns(), 1010 * MS);
        // On time.
        assert_eq!(s.take(1010 * MS), (1, 1010 * MS, 0));
    }

    #[test]
    fn a_loop_stopped_for_three_periods_counts_the_skipped_releases() {
        let mut s = Schedule::new(0, Duration::from_millis(10));
        s.take(0);
        // Next due at 10 ms; woken at 42 ms: the releases at 10, 20 and 30 ms were missed
        // entirely and count as skipped; the one at 40 ms runs, 2 ms late.
        assert_eq!(s.take(42 * MS), (4, 40 * MS, 3));
        assert_eq!(s.next_release_ns(), 50 * MS);
    }

    #[test]
    fn a_pending_spike_makes_the_next_step_spin_once() {
        SPIKE_NS.store(20 * MS, Ordering::Relaxed);
        assert!(!inject_pending_spike(), "nothing pending: no spin");
        on_sigusr1(libc::SIGUSR1);
        let t0 = monotonic_ns();
        assert!(inject_pending_spike());
        assert!(monotonic_ns() - t0 >= 20 * MS);
        // Taken by that step: the next one runs at once.
        assert!(!inject_pending_spike());
    }

    #[test]
    fn a_late_start_is_a_miss_even_when_the_step_is_fast() {
        let mut stats = LoopStats::new();
        // Deadline 5 ms; released at 0; starts at 6 ms; runs 0.1 ms.
        stats.record(0, 6 * MS, 6 * MS + MS / 10, 5 * MS);
        assert_eq!(stats.deadline_misses, 1);
        // Starts on time, runs 4 ms: inside the deadline.
        stats.record(10 * MS, 10 * MS, 14 * MS, 5 * MS);
        assert_eq!(stats.deadline_misses, 1);
        assert_eq!(stats.loop_count, 2);
    }

    #[test]
    fn skipped_releases_are_misses_only_past_their_own_deadline() {
        // Period 1 ms, deadline 1 ms: woken at 3.2 ms for the release due at 1 ms, the loop
        // takes the one at 3 ms over those at 1 and 2 ms: those two are missed, the one at
        // 3 ms completes within its own deadline.
        let mut stats = LoopStats::new();
        stats.record_covering(3 * MS, 2, MS, 3 * MS + MS / 5, 3 * MS + MS / 2, MS);
        assert_eq!(stats.deadline_misses, 2);
        // The lateness counts from the earliest release covered: 2.2 ms, not 0.2 ms.
        assert!(
            stats.lateness.max() >= 2_190_000,
            "{}",
            stats.lateness.max()
        );

        // Period 1 ms, deadline 10 ms: the same late wake-up finishes the work of the releases
        // at 1 and 2 ms well within their deadlines.
        let mut stats = LoopStats::new();
        stats.record_covering(3 * MS, 2, MS, 3 * MS + MS / 5, 3 * MS + MS / 2, 10 * MS);
        assert_eq!(stats.deadline_misses, 0);
        // Period 5 ms, deadline 10 ms, woken at 15.2 ms for the release due at 5 ms: that one
        // (deadline 15 ms) is missed, the one at 10 ms (deadline 20 ms) and the one at 15 ms
        // the step runs for are not.
        stats.record_covering(
            15 * MS,
            2,
            5 * MS,
            15 * MS + MS / 5,
            15 * MS + MS / 2,
            10 * MS,
        );
        assert_eq!(stats.deadline_misses, 1);
    }
}
