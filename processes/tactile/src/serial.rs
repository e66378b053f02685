//! The `serial` backend: a sensor board streaming one text line per reading,
//! `seq,t_us,f1,…,fn\n` (see `processes/tactile/README.md`), read with the `serialport` crate.
//!
//! Reading a serial port blocks, so it happens on a reader thread of its own, never in the
//! periodic loop: the thread opens the device, splits the byte stream into lines, parses them,
//! stamps each reading with the CLOCK_MONOTONIC time its line was read (its capture), and hands
//! it to the loop over a bounded crossbeam channel. The loop only calls [`SerialReader::latest`],
//! which never blocks. A device that vanishes (unplugged board, closed pseudo-terminal) is
//! reported, counted and reopened with exponential back-off; the process never stops for it.
//!
//! Plausibility: a force outside the board's declared range (`force_min_n ..= force_max_n`)
//! is not a reading; its line is counted as out of range and nothing of it is published. A
//! board that stays connected but sends no valid line for longer than `silent_ms` (a stream of
//! garbage, of implausible forces, or nothing) is reported lost, as an unplugged one is: the
//! process's heartbeats say `Faulted` until valid lines come again.

use std::io::Read;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};

use crate::{MAX_TACTELS, Reading};

/// Longest line accepted; a longer run of bytes without a newline is garbage and is dropped.
pub const MAX_LINE: usize = 512;

/// Why a line was skipped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LineError {
    /// Fewer fields than `seq`, `t_us` and n forces: the line was cut short.
    #[error("truncated: {found} fields, expected {expected} (seq, t_us and {forces} forces)")]
    Truncated {
        /// Fields found.
        found: usize,
        /// Fields expected.
        expected: usize,
        /// Forces expected.
        forces: usize,
    },
    /// A field is not what it should be, or there are too many.
    #[error("malformed field {field}: {what}")]
    Malformed {
        /// 1-based field number.
        field: usize,
        /// What is wrong.
        what: &'static str,
    },
    /// A finite force outside the range the board can report.
    #[error("field {field}: force {value_n} N outside the board's range {min_n} to {max_n} N")]
    OutOfRange {
        /// 1-based field number.
        field: usize,
        /// The force read, newtons.
        value_n: f32,
        /// The smallest force the board reports, newtons.
        min_n: f32,
        /// The largest force the board reports, newtons.
        max_n: f32,
    },
}

/// Parses one line (without its `\n`; a trailing `\r` is allowed) of `n` forces, each inside
/// `range_n` = (smallest, largest) force the board can report, newtons.
pub fn parse_line(line: &str, n: usize, range_n: (f32, f32)) -> Result<Reading, LineError> {
    let line = line.strip_suffix('\r').unwrap_or(line);
    let expected = n + 2;
    let found = line.split(',').count();
    if found < expected {
        return Err(LineError::Truncated {
            found,
            expected,
            forces: n,
        });
    }
    if found > expected {
        return Err(LineError::Malformed {
            field: expected + 1,
            what: "more fields than seq, t_us and the forces",
        });
    }
    let mut fields = line.split(',').map(str::trim);
    let board_seq =
        fields
            .next()
            .and_then(|f| f.parse::<u32>().ok())
            .ok_or(LineError::Malformed {
                field: 1,
                what: "seq is not an unsigned integer",
            })?;
    let t_us = fields
        .next()
        .and_then(|f| f.parse::<u64>().ok())
        .ok_or(LineError::Malformed {
            field: 2,
            what: "t_us is not an unsigned integer",
        })?;
    let mut force_n = [0.0f32; MAX_TACTELS];
    for (i, (slot, field)) in force_n.iter_mut().zip(fields).enumerate() {
        let v: f32 = field.parse().map_err(|_| LineError::Malformed {
            field: i + 3,
            what: "force is not a number",
        })?;
        if !v.is_finite() {
            return Err(LineError::Malformed {
                field: i + 3,
                what: "force is not finite",
            });
        }
        if !(range_n.0..=range_n.1).contains(&v) {
            return Err(LineError::OutOfRange {
                field: i + 3,
                value_n: v,
                min_n: range_n.0,
                max_n: range_n.1,
            });
        }
        *slot = v;
    }
    Ok(Reading {
        board_seq,
        t_us,
        n_tactels: n as u32,
        force_n,
        captured_ns: 0,
    })
}

/// Splits a byte stream into lines; keeps a partial line across reads.
#[derive(Debug)]
pub struct LineAssembler {
    buf: Vec<u8>,
    overflow: bool,
}

/// What [`LineAssembler::push`] found in one line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Line<'a> {
    /// A complete line (UTF-8, without `\n`).
    Text(&'a str),
    /// A line longer than [`MAX_LINE`] or not UTF-8.
    Garbage,
}

impl Default for LineAssembler {
    fn default() -> Self {
        LineAssembler {
            buf: Vec::with_capacity(MAX_LINE),
            overflow: false,
        }
    }
}

impl LineAssembler {
    /// Feeds `bytes`, calling `on_line` for each line they complete.
    pub fn push(&mut self, bytes: &[u8], mut on_line: impl FnMut(Line<'_>)) {
        for &b in bytes {
            if b == b'\n' {
                if self.overflow {
                    on_line(Line::Garbage);
                } else {
                    match std::str::from_utf8(&self.buf) {
                        Ok(text) if text.trim().is_empty() => {}
                        Ok(text) => on_line(Line::Text(text)),
                        Err(_) => on_line(Line::Garbage),
                    }
                }
                self.buf.clear();
                self.overflow = false;
            } else if self.buf.len() < MAX_LINE {
                self.buf.push(b);
            } else {
                self.overflow = true;
            }
        }
    }

    /// Drops a partial line (the device went away mid-line); returns whether there was one.
    pub fn discard_partial(&mut self) -> bool {
        let had = !self.buf.is_empty() || self.overflow;
        self.buf.clear();
        self.overflow = false;
        had
    }
}

/// Settings of the serial backend.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialConfig {
    /// Device path, e.g. `/dev/ttyACM0`.
    pub device: String,
    /// Baud rate.
    pub baud: u32,
    /// Forces per line.
    pub n_tactels: usize,
    /// First wait before reopening a vanished device; doubles up to `retry_max`.
    pub retry_min: Duration,
    /// Longest wait between reopen attempts.
    pub retry_max: Duration,
    /// Smallest and largest force the board can report, newtons.
    pub force_range_n: (f32, f32),
    /// A connected board without a valid line for longer than this is lost.
    pub silent: Duration,
}

/// Counters of the serial backend, shared between the reader thread and the loop.
#[derive(Debug, Default)]
pub struct SerialCounters {
    /// Lines parsed and handed on.
    pub lines: AtomicU64,
    /// Lines with a bad field, too many fields, not UTF-8, or too long.
    pub malformed: AtomicU64,
    /// Lines with too few fields, or cut off by a disconnect.
    pub truncated: AtomicU64,
    /// Lines with a force outside the board's declared range.
    pub out_of_range: AtomicU64,
    /// Times a connected board sent no valid line for longer than `silent`.
    pub starvations: AtomicU64,
    /// Whether the connected board has sent no valid line for longer than `silent` (it counts
    /// as lost until the next valid line).
    pub starved: AtomicBool,
    /// Times the device went away (or could not be opened after having been open).
    pub disconnects: AtomicU64,
    /// Failed open attempts.
    pub open_failures: AtomicU64,
    /// Successful opens.
    pub opens: AtomicU64,
    /// Readings dropped because the loop had not taken the previous ones.
    pub overruns: AtomicU64,
    /// Whether the device is open now.
    pub connected: AtomicBool,
}

/// A snapshot of [`SerialCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SerialStats {
    /// See [`SerialCounters::lines`].
    pub lines: u64,
    /// See [`SerialCounters::malformed`].
    pub malformed: u64,
    /// See [`SerialCounters::truncated`].
    pub truncated: u64,
    /// See [`SerialCounters::out_of_range`].
    pub out_of_range: u64,
    /// See [`SerialCounters::starvations`].
    pub starvations: u64,
    /// See [`SerialCounters::starved`].
    pub starved: bool,
    /// See [`SerialCounters::disconnects`].
    pub disconnects: u64,
    /// See [`SerialCounters::open_failures`].
    pub open_failures: u64,
    /// See [`SerialCounters::opens`].
    pub opens: u64,
    /// See [`SerialCounters::overruns`].
    pub overruns: u64,
    /// See [`SerialCounters::connected`].
    pub connected: bool,
}

/// Failed opens before a board that was never there counts as lost.
const OPEN_FAILURES_LOST: u64 = 3;

impl SerialStats {
    /// The process state these counters mean: `Running` while the board is connected and
    /// sends valid lines; `Faulted` once a board that was connected is lost (unplugged, or
    /// connected without a valid line for longer than `silent`), or after
    /// [`OPEN_FAILURES_LOST`] failed opens of one that never was (the supervisor then holds the
    /// grip: tactile sensing is gone); `Degraded` while the first opens are still being tried.
    pub fn process_state(&self) -> shm_types::ProcessState {
        use shm_types::ProcessState;
        if self.connected && self.starved {
            ProcessState::Faulted
        } else if self.connected {
            ProcessState::Running
        } else if self.opens > 0 || self.open_failures >= OPEN_FAILURES_LOST {
            ProcessState::Faulted
        } else {
            ProcessState::Degraded
        }
    }
}

impl SerialCounters {
    fn snapshot(&self) -> SerialStats {
        SerialStats {
            lines: self.lines.load(Ordering::Relaxed),
            malformed: self.malformed.load(Ordering::Relaxed),
            truncated: self.truncated.load(Ordering::Relaxed),
            out_of_range: self.out_of_range.load(Ordering::Relaxed),
            starvations: self.starvations.load(Ordering::Relaxed),
            starved: self.starved.load(Ordering::Relaxed),
            disconnects: self.disconnects.load(Ordering::Relaxed),
            open_failures: self.open_failures.load(Ordering::Relaxed),
            opens: self.opens.load(Ordering::Relaxed),
            overruns: self.overruns.load(Ordering::Relaxed),
            connected: self.connected.load(Ordering::Relaxed),
        }
    }
}

/// The reader thread and the loop's end of its channel.
#[derive(Debug)]
pub struct SerialReader {
    readings: Receiver<Reading>,
    counters: Arc<SerialCounters>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// Readings buffered between the thread and the loop (a few periods at 1 kHz).
const CHANNEL: usize = 64;
/// How long one blocking read may wait, so the thread notices a stop request and a board that
/// went silent (the lost-board fault comes at most this late after `silent`).
const READ_TIMEOUT: Duration = Duration::from_millis(20);

impl SerialReader {
    /// Starts the reader thread. It never fails: a device that cannot be opened is retried.
    pub fn spawn(config: SerialConfig) -> std::io::Result<Self> {
        let (tx, rx) = bounded(CHANNEL);
        let counters = Arc::new(SerialCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (counters, stop) = (Arc::clone(&counters), Arc::clone(&stop));
            std::thread::Builder::new()
                .name("tactile-serial".into())
                .spawn(move || reader_thread(&config, &tx, &counters, &stop))?
        };
        Ok(SerialReader {
            readings: rx,
            counters,
            stop,
            thread: Some(thread),
        })
    }

    /// The newest reading that arrived since the last call, if any; never blocks. Older ones
    /// that arrived meanwhile are dropped and returned as the count.
    pub fn latest(&self) -> (Option<Reading>, u64) {
        let mut newest = None;
        let mut older = 0;
        while let Ok(r) = self.readings.try_recv() {
            if newest.is_some() {
                older += 1;
            }
            newest = Some(r);
        }
        (newest, older)
    }

    /// Counters so far.
    pub fn stats(&self) -> SerialStats {
        self.counters.snapshot()
    }

    /// Stops the reader thread and waits for it.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for SerialReader {
    fn drop(&mut self) {
        self.halt();
    }
}

fn reader_thread(
    config: &SerialConfig,
    tx: &Sender<Reading>,
    counters: &SerialCounters,
    stop: &AtomicBool,
) {
    let mut backoff = config.retry_min;
    let mut was_open = false;
    while !stop.load(Ordering::Relaxed) {
        let port = serialport::new(&config.device, config.baud)
            .timeout(READ_TIMEOUT)
            .open();
        let mut port = match port {
            Ok(p) => p,
            Err(e) => {
                let failures = counters.open_failures.fetch_add(1, Ordering::Relaxed);
                if failures == 0 || was_open {
                    tracing::warn!(device = %config.device, "cannot open the tactile board: {e}; retrying every ≤ {:?}", config.retry_max);
                }
                was_open = false;
                sleep_unless_stopped(backoff, stop);
                backoff = (backoff * 2).min(config.retry_max);
                continue;
            }
        };
        tracing::info!(device = %config.device, baud = config.baud, "tactile board open");
        counters.opens.fetch_add(1, Ordering::Relaxed);
        counters.connected.store(true, Ordering::Relaxed);
        was_open = true;
        backoff = config.retry_min;
        let mut lines = LineAssembler::default();
        let mut buf = [0u8; 256];
        // The board gets `silent` from the open to send its first valid line.
        let mut last_valid_ns = runtime::monotonic_ns();
        let reason = loop {
            if stop.load(Ordering::Relaxed) {
                break None;
            }
            let read = port.read(&mut buf);
            let now_ns = runtime::monotonic_ns();
            match read {
                Ok(0) => break Some("end of stream".to_string()),
                Ok(len) => {
                    let mut valid = false;
                    lines.push(&buf[..len], |line| {
                        valid |= handle_line(line, config, now_ns, tx, counters);
                    });
                    if valid {
                        last_valid_ns = now_ns;
                    }
                }
                Err(e)
                    if e.kind() == std::io::ErrorKind::TimedOut
                        || e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => break Some(e.to_string()),
            }
            watch_silence(config, now_ns.saturating_sub(last_valid_ns), counters);
        };
        counters.starved.store(false, Ordering::Relaxed);
        counters.connected.store(false, Ordering::Relaxed);
        if lines.discard_partial() {
            counters.truncated.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(reason) = reason {
            counters.disconnects.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(device = %config.device, "tactile board went away ({reason}); reopening");
            sleep_unless_stopped(backoff, stop);
        }
    }
}

/// Marks the board lost (once, counted and logged) when its last valid line is `age_ns` old
/// and that is longer than `silent`; marks it back when a valid line came.
fn watch_silence(config: &SerialConfig, age_ns: u64, counters: &SerialCounters) {
    let starved = age_ns > config.silent.as_nanos() as u64;
    if counters.starved.swap(starved, Ordering::Relaxed) == starved {
        return;
    }
    if starved {
        counters.starvations.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(device = %config.device, "tactile board sends no valid line for {:?} ({} malformed, {} truncated, {} out of range so far): lost", config.silent, counters.malformed.load(Ordering::Relaxed), counters.truncated.load(Ordering::Relaxed), counters.out_of_range.load(Ordering::Relaxed));
    } else {
        tracing::info!(device = %config.device, "tactile board sends valid lines again");
    }
}

/// Parses and hands on one line; `true` when it was a valid reading.
fn handle_line(
    line: Line<'_>,
    config: &SerialConfig,
    captured_ns: u64,
    tx: &Sender<Reading>,
    counters: &SerialCounters,
) -> bool {
    let parsed = match line {
        Line::Text(text) => parse_line(text, config.n_tactels, config.force_range_n),
        Line::Garbage => Err(LineError::Malformed {
            field: 0,
            what: "line too long or not UTF-8",
        }),
    };
    match parsed {
        Ok(mut r) => {
            r.captured_ns = captured_ns;
            counters.lines.fetch_add(1, Ordering::Relaxed);
            if let Err(TrySendError::Full(_)) = tx.try_send(r) {
                counters.overruns.fetch_add(1, Ordering::Relaxed);
            }
            return true;
        }
        Err(LineError::Truncated { .. }) => {
            counters.truncated.fetch_add(1, Ordering::Relaxed);
        }
        Err(LineError::Malformed { .. }) => {
            counters.malformed.fetch_add(1, Ordering::Relaxed);
        }
        Err(LineError::OutOfRange { .. }) => {
            counters.out_of_range.fetch_add(1, Ordering::Relaxed);
        }
    }
    false
}

fn sleep_unless_stopped(total: Duration, stop: &AtomicBool) {
    let step = Duration::from_millis(10);
    let mut left = total;
    while !left.is_zero() && !stop.load(Ordering::Relaxed) {
        let d = left.min(step);
        std::thread::sleep(d);
        left -= d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serialport::SerialPort;
    use std::io::Write;
    use std::time::Instant;

    /// The default range: paper 001's FSRs (0.1–10 N) with the margins of `DEFAULT_FORCE_*`.
    const RANGE: (f32, f32) = (crate::DEFAULT_FORCE_MIN_N, crate::DEFAULT_FORCE_MAX_N);

    #[test]
    fn a_valid_line_parses_into_its_fields() {
        let r = parse_line("17,123456,1.25,-0.5\r", 2, RANGE).unwrap();
        assert_eq!((r.board_seq, r.t_us, r.n_tactels), (17, 123_456, 2));
        assert_eq!(&r.force_n[..3], &[1.25, -0.5, 0.0]);
    }

    #[test]
    fn bad_lines_say_which_field() {
        assert_eq!(
            parse_line("17,123456,1.25", 2, RANGE),
            Err(LineError::Truncated {
                found: 3,
                expected: 4,
                forces: 2
            })
        );
        assert_eq!(
            parse_line("x,1,1,1", 2, RANGE),
            Err(LineError::Malformed {
                field: 1,
                what: "seq is not an unsigned integer"
            })
        );
        assert_eq!(
            parse_line("1,-5,1,1", 2, RANGE),
            Err(LineError::Malformed {
                field: 2,
                what: "t_us is not an unsigned integer"
            })
        );
        assert_eq!(
            parse_line("1,5,1,abc", 2, RANGE),
            Err(LineError::Malformed {
                field: 4,
                what: "force is not a number"
            })
        );
        assert_eq!(
            parse_line("1,5,1,NaN", 2, RANGE),
            Err(LineError::Malformed {
                field: 4,
                what: "force is not finite"
            })
        );
        assert!(matches!(
            parse_line("1,5,1,1,1", 2, RANGE),
            Err(LineError::Malformed { field: 5, .. })
        ));
    }

    #[test]
    fn forces_outside_the_boards_range_are_refused_with_the_field() {
        assert_eq!(
            parse_line("1,5,1e30,1", 2, RANGE),
            Err(LineError::OutOfRange {
                field: 3,
                value_n: 1e30,
                min_n: -1.0,
                max_n: 20.0
            })
        );
        assert!(matches!(
            parse_line("1,5,1.0,-1.5", 2, RANGE),
            Err(LineError::OutOfRange { field: 4, .. })
        ));
        // 20.0001 N is just outside, the range's ends are inside.
        assert!(matches!(
            parse_line("1,5,20.0001,1", 2, RANGE),
            Err(LineError::OutOfRange { field: 3, .. })
        ));
        let r = parse_line("1,5,20,-1", 2, RANGE).unwrap();
        assert_eq!(&r.force_n[..2], &[20.0, -1.0]);
        // A narrower declared range refuses what the default accepts.
        assert!(matches!(
            parse_line("1,5,12,1", 2, (0.0, 10.0)),
            Err(LineError::OutOfRange { field: 3, .. })
        ));
    }

    /// Every string the parser is given: it returns, never panics, and whatever it accepts is
    /// exactly `n` finite forces inside the range; lines written in the protocol's own format
    /// come back field for field. Seeded, 10 000 cases each.
    #[test]
    fn the_line_parser_holds_on_10000_seeded_lines() {
        use proptest::prelude::*;
        use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
        use std::sync::atomic::AtomicU64;

        const CASES: u32 = 10_000;
        let runner = |seed: u8| {
            TestRunner::new_with_rng(
                Config::with_cases(CASES),
                TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
            )
        };
        // Fields drawn from what a board, a noisy cable and a hostile writer could send.
        let field = prop_oneof![
            any::<u32>().prop_map(|v| v.to_string()),
            any::<u64>().prop_map(|v| v.to_string()),
            any::<f32>().prop_map(|v| v.to_string()),
            (-30.0f32..30.0).prop_map(|v| format!("{v:.3}")),
            Just("1e30".to_string()),
            Just("-inf".to_string()),
            Just("NaN".to_string()),
            Just(" 2.5 ".to_string()),
            Just(String::new()),
            proptest::collection::vec(any::<u8>(), 0..12)
                .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
        ]
        .boxed();
        // A force field: mostly inside the board's range, sometimes anything.
        let force = prop_oneof![
            8 => (-1.0f32..=20.0).prop_map(|v| v.to_string()),
            1 => any::<f32>().prop_map(|v| v.to_string()),
            1 => field.clone(),
        ]
        .boxed();
        // Half the lines have the protocol's shape (seq, t_us and n forces), half any count
        // of any fields.
        let line = (2usize..=MAX_TACTELS, any::<bool>())
            .prop_flat_map(move |(n, shaped)| {
                let fields = if shaped {
                    (
                        any::<u32>().prop_map(|v| v.to_string()),
                        any::<u64>().prop_map(|v| v.to_string()),
                        proptest::collection::vec(force.clone(), n..=n),
                    )
                        .prop_map(|(seq, t, f)| [vec![seq, t], f].concat())
                        .boxed()
                } else {
                    proptest::collection::vec(field.clone(), 0..40).boxed()
                };
                (
                    fields,
                    prop_oneof![Just(""), Just("\r"), Just(",")],
                    Just(n),
                )
            })
            .prop_map(|(fields, end, n)| (fields.join(",") + end, n));
        let accepted = AtomicU64::new(0);
        let cases = AtomicU64::new(0);
        runner(7)
            .run(&line, |(text, n)| {
                cases.fetch_add(1, Ordering::Relaxed);
                if let Ok(r) = parse_line(&text, n, RANGE) {
                    accepted.fetch_add(1, Ordering::Relaxed);
                    prop_assert_eq!(r.n_tactels as usize, n);
                    for f in &r.force_n[..n] {
                        prop_assert!(f.is_finite() && (RANGE.0..=RANGE.1).contains(f), "{f}");
                    }
                    prop_assert!(r.force_n[n..].iter().all(|&f| f == 0.0));
                }
                Ok(())
            })
            .unwrap();
        assert!(cases.load(Ordering::Relaxed) >= u64::from(CASES));
        // The acceptance property was exercised, and refusals too.
        let accepted_n = accepted.load(Ordering::Relaxed);
        assert!(
            (500..u64::from(CASES) / 2).contains(&accepted_n),
            "{accepted_n} lines accepted"
        );

        // Well-formed lines: every one parses to the values written.
        let good = (
            any::<u32>(),
            any::<u64>(),
            proptest::collection::vec(-1.0f32..=20.0, 2..=MAX_TACTELS),
        );
        let round_trips = AtomicU64::new(0);
        runner(11)
            .run(&good, |(seq, t_us, forces)| {
                let text = std::iter::once(seq.to_string())
                    .chain(std::iter::once(t_us.to_string()))
                    .chain(forces.iter().map(f32::to_string))
                    .collect::<Vec<_>>()
                    .join(",");
                let r = parse_line(&text, forces.len(), RANGE)
                    .map_err(|e| TestCaseError::fail(format!("{text:?} refused: {e}")))?;
                prop_assert_eq!((r.board_seq, r.t_us), (seq, t_us));
                prop_assert_eq!(&r.force_n[..forces.len()], &forces[..]);
                round_trips.fetch_add(1, Ordering::Relaxed);
                Ok(())
            })
            .unwrap();
        assert!(round_trips.load(Ordering::Relaxed) >= u64::from(CASES));
        eprintln!(
            "line parser: {} arbitrary lines ({} accepted), {} well-formed lines round-tripped",
            cases.load(Ordering::Relaxed),
            accepted.load(Ordering::Relaxed),
            round_trips.load(Ordering::Relaxed)
        );
    }

    #[test]
    fn lines_split_across_reads_are_reassembled_and_garbage_is_flagged() {
        let mut a = LineAssembler::default();
        let mut seen = Vec::new();
        a.push(b"1,10,0.5,", |l| seen.push(format!("{l:?}")));
        a.push(b"0.5\n\n2,20,", |l| seen.push(format!("{l:?}")));
        assert_eq!(seen, vec!["Text(\"1,10,0.5,0.5\")".to_string()]);
        a.push(&[b'z'; MAX_LINE + 10], |l| seen.push(format!("{l:?}")));
        a.push(b"\n", |l| seen.push(format!("{l:?}")));
        assert_eq!(seen.last().unwrap(), "Garbage");
        a.push(b"3,30", |_| {});
        assert!(a.discard_partial());
        assert!(!a.discard_partial());
    }

    fn wait_for(
        what: &str,
        reader: &SerialReader,
        ok: impl Fn(&SerialStats) -> bool,
    ) -> SerialStats {
        let start = Instant::now();
        loop {
            let s = reader.stats();
            if ok(&s) {
                return s;
            }
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "timed out waiting for {what}: {s:?}"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn a_board_never_found_is_degraded_while_first_tried_then_faulted() {
        let stats = |opens, open_failures, connected| SerialStats {
            lines: 0,
            malformed: 0,
            truncated: 0,
            out_of_range: 0,
            starvations: 0,
            starved: false,
            disconnects: 0,
            open_failures,
            opens,
            overruns: 0,
            connected,
        };
        use shm_types::ProcessState::{Degraded, Faulted, Running};
        assert_eq!(stats(0, 0, false).process_state(), Degraded);
        assert_eq!(stats(0, 2, false).process_state(), Degraded);
        assert_eq!(stats(0, 3, false).process_state(), Faulted);
        assert_eq!(stats(1, 0, true).process_state(), Running);
        assert_eq!(stats(1, 0, false).process_state(), Faulted);
        // Connected but without a valid line for longer than `silent`: lost as well.
        let starved = SerialStats {
            starved: true,
            ..stats(1, 0, true)
        };
        assert_eq!(starved.process_state(), Faulted);
    }

    fn pty_reader(silent: Duration) -> (serialport::TTYPort, serialport::TTYPort, SerialReader) {
        let (master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
        let config = SerialConfig {
            device: slave.name().expect("the slave has a path"),
            baud: 115_200,
            n_tactels: 2,
            retry_min: Duration::from_millis(20),
            retry_max: Duration::from_millis(80),
            force_range_n: RANGE,
            silent,
        };
        let reader = SerialReader::spawn(config).unwrap();
        (master, slave, reader)
    }

    #[test]
    fn implausible_forces_are_counted_and_not_handed_on_and_a_garbage_stream_is_a_lost_board() {
        let (mut master, _slave, reader) = pty_reader(Duration::from_millis(100));
        wait_for("the open", &reader, |s| s.connected);
        master.write_all(b"1,1000,1.0,2.0\n").unwrap();
        // 1e30 N and -50 N are finite, but no FSR reads them.
        master
            .write_all(b"2,2000,1e30,2.0\n3,3000,1.0,-50\n")
            .unwrap();
        master.flush().unwrap();
        let s = wait_for("three lines", &reader, |s| s.lines + s.out_of_range >= 3);
        assert_eq!((s.lines, s.out_of_range, s.malformed), (1, 2, 0));
        let (newest, older) = reader.latest();
        assert_eq!(
            (newest.map(|r| r.board_seq), older),
            (Some(1), 0),
            "only the plausible line is handed on"
        );
        assert_eq!(s.process_state(), shm_types::ProcessState::Running);

        // Now only garbage, one line every 5 ms: not UTF-8, malformed, out of range.
        let last_valid = Instant::now();
        let junk: [&[u8]; 3] = [b"\xff\xfe\x00\n", b"4,4000,x,1\n", b"5,5000,1e30,1e30\n"];
        let mut faulted_after = None;
        for (i, j) in junk.iter().cycle().enumerate().take(200) {
            master.write_all(j).unwrap();
            master.flush().unwrap();
            std::thread::sleep(Duration::from_millis(5));
            let s = reader.stats();
            if s.process_state() == shm_types::ProcessState::Faulted {
                faulted_after = Some((last_valid.elapsed(), i));
                break;
            }
        }
        let (after, lines) = faulted_after.expect("a garbage stream turns into a lost board");
        eprintln!(
            "garbage stream: lost-board fault {after:?} after the last valid line ({lines} garbage lines)"
        );
        assert!(
            after >= Duration::from_millis(100) && after < Duration::from_millis(300),
            "faulted {after:?} after the last valid line; silent_ms is 100"
        );
        let s = reader.stats();
        assert_eq!((s.starvations, s.lines), (1, 1));
        assert!(
            s.connected && s.malformed >= 2 && s.out_of_range >= 3,
            "{s:?}"
        );
        assert_eq!(reader.latest().0, None, "no garbage was handed on");

        // A valid line again: the board is back.
        master.write_all(b"6,6000,1.5,2.5\n").unwrap();
        master.flush().unwrap();
        let s = wait_for("the recovery", &reader, |s| s.lines == 2);
        let s = if s.starved {
            wait_for("the recovery", &reader, |s| !s.starved)
        } else {
            s
        };
        assert_eq!(s.process_state(), shm_types::ProcessState::Running);
        assert_eq!(reader.latest().0.map(|r| r.board_seq), Some(6));
        reader.stop();
    }

    #[test]
    fn an_unplugged_board_is_a_lost_board_within_a_read_timeout() {
        let (mut master, slave, reader) = pty_reader(Duration::from_secs(5));
        wait_for("the open", &reader, |s| s.connected);
        master.write_all(b"1,1000,1.0,2.0\n").unwrap();
        master.flush().unwrap();
        wait_for("a line", &reader, |s| s.lines == 1);
        let unplugged = Instant::now();
        drop(master);
        drop(slave);
        wait_for("the fault", &reader, |s| {
            s.process_state() == shm_types::ProcessState::Faulted
        });
        let after = unplugged.elapsed();
        eprintln!("unplugged board: lost-board fault after {after:?}");
        assert!(
            after < Duration::from_millis(200),
            "faulted {after:?} after the unplug"
        );
        reader.stop();
    }

    #[test]
    fn reader_over_a_pseudo_terminal_counts_bad_lines_and_survives_a_disconnect() {
        let (mut master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
        let device = slave.name().expect("the slave has a path");
        let config = SerialConfig {
            device: device.clone(),
            baud: 115_200,
            n_tactels: 2,
            retry_min: Duration::from_millis(20),
            retry_max: Duration::from_millis(80),
            force_range_n: RANGE,
            silent: Duration::from_secs(5),
        };
        let reader = SerialReader::spawn(config).unwrap();
        let s = wait_for("the open", &reader, |s| s.connected);
        assert_eq!(s.process_state(), shm_types::ProcessState::Running);

        // Two good lines, one malformed, one truncated, one good, split into odd chunks.
        master.write_all(b"1,1000,1.0,2.0\n2,2000,1.1,").unwrap();
        master
            .write_all(b"2.1\n3,3000,1.2,oops\n4,4000,1.3\n5,5000,1.4,2.4\n")
            .unwrap();
        master.flush().unwrap();
        let s = wait_for("five lines", &reader, |s| {
            s.lines + s.malformed + s.truncated >= 5
        });
        assert_eq!((s.lines, s.malformed, s.truncated), (3, 1, 1));
        let (newest, older) = reader.latest();
        let newest = newest.unwrap();
        assert_eq!((newest.board_seq, newest.t_us, older), (5, 5000, 2));
        assert_eq!(&newest.force_n[..2], &[1.4, 2.4]);
        assert!(newest.captured_ns > 0);
        assert_eq!(reader.latest().0, None, "nothing new: nothing returned");

        // A partial line, then the device vanishes.
        master.write_all(b"6,6000,1.5").unwrap();
        master.flush().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        drop(master);
        drop(slave);
        let s = wait_for("the disconnect", &reader, |s| {
            s.disconnects >= 1 && !s.connected
        });
        assert_eq!(s.truncated, 2, "the cut-off line counts as truncated");
        // A board lost after it worked: the process reports its device faulted.
        assert_eq!(s.process_state(), shm_types::ProcessState::Faulted);
        // The device is gone for good: the thread keeps retrying with back-off, never panics.
        wait_for("reopen attempts", &reader, |s| s.open_failures >= 2);
        reader.stop();
    }
}
