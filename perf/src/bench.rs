//! The main side of the benchmarks: it starts the peer process, drives the rounds, and builds
//! the [`Report`].

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command as Process, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::prelude::*;
use runtime::node::Ipc;
use runtime::rt::{self, RtRequest};
use runtime::{FrameOutput, Input, Node, Output, monotonic_ns};
use shm_types::{FrameHeader, PixelFormat, Stamp, TactileSample};

use crate::cell::{self, SlipBench, VisionBench};
use crate::link::{
    FRAME_MAX_BYTES, FRAMES, MAIN_ID, PING, PONG, SAMPLE_BYTES, SocketStamper, frame_tag,
    ping_template, spin_receive, wait_receive,
};
use crate::machine::{Machine, iso_date, iso_time, load_average};
use crate::memory::{Resident, remove_leftovers, shared_memory};
use crate::protocol::Command;
use crate::raw::RawLink;
use crate::report::{
    FrameBench, FrameSize, MemoryBench, MessageBench, Report, ResidentAt, Series, Target,
};
use crate::zlink::ZenohLink;
use runtime::stats::{Latency, us};

/// How much to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Counts {
    /// Busy-polling messages (all rounds together).
    pub poll: u64,
    /// Wake-up messages.
    pub wake: u64,
    /// Unix socket messages.
    pub uds: u64,
    /// Frames per size and variant.
    pub frames: u64,
    /// Rounds the variants alternate in.
    pub rounds: u32,
    /// Unrecorded messages per variant before measuring.
    pub warmup_messages: u64,
    /// Unrecorded frames per size and variant before measuring.
    pub warmup_frames: u64,
}

impl Counts {
    /// Issue 9's counts: 10⁶ polling, 10⁵ with wake-ups.
    pub const FULL: Counts = Counts {
        poll: 1_000_000,
        wake: 100_000,
        uds: 100_000,
        frames: 5_000,
        rounds: 10,
        warmup_messages: 5_000,
        warmup_frames: 100,
    };
    /// A smoke test of every path in seconds.
    pub const QUICK: Counts = Counts {
        poll: 20_000,
        wake: 2_000,
        uds: 2_000,
        frames: 100,
        rounds: 4,
        warmup_messages: 500,
        warmup_frames: 20,
    };
}

/// `n` pings over a byte link that is not iceoryx2 (the Unix socket, zenoh): each stamped and
/// sealed as iceoryx2's are, handed to `exchange` with room for the echo, whose CRC is checked.
/// Returns the echoes that failed it.
fn byte_ping_pong(
    stamper: &mut SocketStamper,
    n: u64,
    one_way: &mut Latency,
    half: &mut Latency,
    mut exchange: impl FnMut(&[u8], &mut [u8]) -> Result<()>,
) -> Result<u64> {
    let template = ping_template();
    let mut bytes = [0u8; SAMPLE_BYTES];
    let mut errors = 0;
    for _ in 0..n {
        let mut msg = template;
        let sent_ns = monotonic_ns();
        msg.stamp = Stamp::captured_at(sent_ns);
        stamper.seal(&mut msg);
        exchange(bytemuck::bytes_of(&msg), &mut bytes)?;
        let back_ns = monotonic_ns();
        let echo: TactileSample = bytemuck::pod_read_unaligned(&bytes);
        if !shm_types::Sealed::crc_ok(&echo) {
            errors += 1;
        }
        one_way.record(echo.stamp.origin_ns.saturating_sub(sent_ns));
        half.record((back_ns - sent_ns) / 2);
    }
    Ok(errors)
}

/// How long a polling variant waits after an echo before its next ping.
///
/// The echo is visible to the main process as soon as the peer's `send` has published it, while
/// the peer is still in the calls that follow (iceoryx2's notify, a datagram write, and the drain
/// of its own wake-ups). A ping sent back to back would wait for them in the queue and measure
/// the peer's bookkeeping, not the hop. Both polling variants, iceoryx2 and raw, wait the same.
pub const POLL_GAP_NS: u64 = 10_000;

/// Spins until [`POLL_GAP_NS`] after `since_ns`.
fn settle(since_ns: u64) {
    while monotonic_ns() < since_ns + POLL_GAP_NS {
        core::hint::spin_loop();
    }
}

/// Options of one run.
#[derive(Debug, Clone)]
pub struct Options {
    /// What to measure.
    pub counts: Counts,
    /// `full` or `quick`, for the report.
    pub mode: String,
    /// Length of the memory soak.
    pub soak: Duration,
    /// iceoryx2 isolation prefix.
    pub prefix: String,
    /// The peer binary.
    pub peer: PathBuf,
    /// Command line, for the report.
    pub command: String,
    /// Frame sizes, smallest first.
    pub frame_sizes: Vec<usize>,
    /// Skip the message benchmark (tests of the frame benchmark).
    pub frames_only: bool,
    /// SCHED_FIFO priority for both processes; `None` leaves them SCHED_OTHER.
    pub fifo: Option<i32>,
    /// With `fifo` unset: section 1 also measures every variant with both processes SCHED_FIFO
    /// at this priority, interleaved with the SCHED_OTHER rounds (where granted).
    pub fifo_rows: Option<i32>,
    /// Length of each slip-response run (§4), with and without vision.
    pub slip_run: Duration,
    /// Frames of the single-process vision loop per size (§3).
    pub vision_frames: u32,
    /// Measured window of vision inside the graph (§3).
    pub vision_graph: Duration,
    /// Only sections 3 and 4 (skips the two-process benchmarks and the memory soak).
    pub cell_only: bool,
    /// Only section 4 (the slip response); implies `cell_only`.
    pub slip_only: bool,
    /// Only the two-process benchmarks and memory (sections 1, 2 and 5).
    pub hops_only: bool,
    /// Only this slip configuration (`without` or `with` vision); `None` runs both.
    pub slip_config: Option<SlipConfig>,
}

/// One of the two configurations of section 4.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlipConfig {
    /// `perf/graphs/slip-disturb.toml`.
    WithoutVision,
    /// `perf/graphs/slip-disturb-vision.toml`.
    WithVision,
}

/// The graph file and label of each configuration of section 4.
pub const SLIP_CONFIGS: [(SlipConfig, &str, &str); 2] = [
    (
        SlipConfig::WithoutVision,
        "slip-disturb.toml",
        "without vision",
    ),
    (
        SlipConfig::WithVision,
        "slip-disturb-vision.toml",
        "with vision on CPU 0 (640×480, camera at 30 fps)",
    ),
];

/// Parses the length of the memory soak: the graph file's durations (`"30 s"`, `"500 ms"`) or
/// minutes (`"10m"`, `"10 min"`), up to 10 hours.
pub fn parse_soak(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    for suffix in ["min", "m"] {
        if let Some(Ok(minutes)) = t.strip_suffix(suffix).map(|n| n.trim().parse::<f64>()) {
            return if minutes.is_finite() && (0.0..=600.0).contains(&minutes) {
                Ok(Duration::from_secs_f64(minutes * 60.0))
            } else {
                Err(format!("--soak {text}: minutes must be between 0 and 600"))
            };
        }
    }
    runtime::duration::parse_duration(t)
        .map_err(|e| format!("--soak: {e}; minutes are written \"10m\""))
}

/// The frame sizes of issue 9: 64 KiB, 1 MiB, 1280×1024×3.
pub const FRAME_SIZES: [usize; 3] = [64 * 1024, 1024 * 1024, FRAME_MAX_BYTES];

fn size_label(bytes: usize) -> String {
    match bytes {
        FRAME_MAX_BYTES => "3.93 MB (1280×1024×3)".to_string(),
        b if b % (1024 * 1024) == 0 => format!("{} MiB", b / (1024 * 1024)),
        b if b % 1024 == 0 => format!("{} KiB", b / 1024),
        b => format!("{b} B"),
    }
}

/// The main process's ends of every link, and the peer process.
struct Pair {
    ping: Output<TactileSample>,
    pong: Input<TactileSample>,
    frames: FrameOutput,
    uds: UnixStream,
    control: Control,
    socket_path: PathBuf,
    stamper: SocketStamper,
    peer_grant: String,
    frame_index: u64,
    raw: RawLink,
    raw_seq: u32,
    zenoh: ZenohLink,
    // Last, so the ports close before the node.
    node: Node,
}

/// The peer process and its control lines.
struct Control {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
}

impl Control {
    fn line(&mut self) -> Result<String> {
        let mut line = String::new();
        if self.stdout.read_line(&mut line)? == 0 {
            bail!("the peer closed its output (it exited; see its error above)");
        }
        Ok(line.trim_end().to_string())
    }

    fn begin(&mut self, command: Command) -> Result<()> {
        writeln!(self.stdin, "{command}")?;
        self.stdin.flush()?;
        Ok(())
    }

    fn end(&mut self, command: Command) -> Result<()> {
        let line = self.line()?;
        if line != "done" {
            bail!("peer, after \"{command}\": {line}");
        }
        Ok(())
    }
}

impl Drop for Control {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "{}", Command::Quit);
        let _ = self.stdin.flush();
        let until = Instant::now() + Duration::from_secs(2);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Pair {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.socket_path);
    }
}

impl Pair {
    fn start(
        prefix: &str,
        peer: &PathBuf,
        peer_cpu: Option<usize>,
        priority: Option<i32>,
    ) -> Result<Pair> {
        let node = Node::open(prefix, "bench", MAIN_ID)?;
        let ping = Output::new(&node, PING)?;
        let pong = Input::new(&node, PONG, None)?;
        let frames = FrameOutput::new(&node, FRAMES, FRAME_MAX_BYTES)?;
        let socket_path = std::env::temp_dir().join(format!("deftgrip-bench-{prefix}.sock"));
        let _ = std::fs::remove_file(&socket_path);
        let listener = UnixListener::bind(&socket_path)
            .with_context(|| format!("binding {}", socket_path.display()))?;
        listener.set_nonblocking(true)?;
        let raw_path = crate::raw::path_for(prefix);
        let raw = RawLink::create(&raw_path)?;
        let zenoh_endpoint = format!("tcp/127.0.0.1:{}", crate::zlink::free_tcp_port()?);
        let zenoh = ZenohLink::main(prefix, &zenoh_endpoint)?;
        let mut cmd = Process::new(peer);
        cmd.arg("--prefix")
            .arg(prefix)
            .arg("--socket")
            .arg(&socket_path)
            .arg("--raw")
            .arg(&raw_path)
            .arg("--zenoh")
            .arg(&zenoh_endpoint);
        cmd.arg("--max-frame-bytes")
            .arg(FRAME_MAX_BYTES.to_string());
        if let Some(cpu) = peer_cpu {
            cmd.arg("--cpu").arg(cpu.to_string());
        }
        if let Some(priority) = priority {
            cmd.arg("--priority").arg(priority.to_string());
        }
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| {
                format!(
                    "starting the peer {} (build it: cargo build --release -p deftgrip-perf)",
                    peer.display()
                )
            })?;
        let start = Instant::now();
        let uds = loop {
            match listener.accept() {
                Ok((stream, _)) => break stream,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if let Some(status) = child.try_wait()? {
                        bail!("the peer exited before connecting: {status}");
                    }
                    if start.elapsed() > Duration::from_secs(20) {
                        let _ = child.kill();
                        bail!(
                            "the peer did not connect to {} within 20 s",
                            socket_path.display()
                        );
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                Err(e) => return Err(e).context("accepting the peer"),
            }
        };
        uds.set_nonblocking(false)?;
        let stdin = child.stdin.take().ok_or_else(|| anyhow!("peer stdin"))?;
        let stdout = BufReader::new(child.stdout.take().ok_or_else(|| anyhow!("peer stdout"))?);
        let mut pair = Pair {
            ping,
            pong,
            frames,
            uds,
            control: Control {
                child,
                stdin,
                stdout,
            },
            socket_path,
            stamper: SocketStamper::new(MAIN_ID),
            peer_grant: String::new(),
            frame_index: 0,
            raw,
            raw_seq: 0,
            zenoh,
            node,
        };
        let ready = pair.control.line()?;
        pair.peer_grant = ready
            .strip_prefix("ready ")
            .ok_or_else(|| anyhow!("the peer said \"{ready}\" instead of ready"))?
            .to_string();
        // The peer said ready once its pong publisher saw this subscriber; pings need the
        // other way round.
        let until = Instant::now() + Duration::from_secs(20);
        while !pair.zenoh.matched() {
            if Instant::now() > until {
                bail!("the peer's zenoh subscriber was not seen within 20 s ({zenoh_endpoint})");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(pair)
    }

    fn peer_pid(&self) -> u32 {
        self.control.child.id()
    }

    /// Busy-polling ping-pong over iceoryx2.
    fn msg_poll(&mut self, n: u64, one_way: &mut Latency, half: &mut Latency) -> Result<u64> {
        let command = Command::MsgPoll { n };
        let rejected = self.pong.counts().rejected_total();
        self.control.begin(command)?;
        let template = ping_template();
        for _ in 0..n {
            let mut msg = template;
            let sent_ns = monotonic_ns();
            msg.stamp = Stamp::captured_at(sent_ns);
            self.ping.send(msg)?;
            let (echo, back_ns) = spin_receive(&self.pong)?;
            one_way.record(echo.stamp.origin_ns.saturating_sub(sent_ns));
            half.record((back_ns - sent_ns) / 2);
            self.pong.clear_wakeups();
            settle(back_ns);
        }
        self.control.end(command)?;
        Ok(self.pong.counts().rejected_total() - rejected)
    }

    /// Ping-pong over iceoryx2, both sides sleeping in a WaitSet between messages.
    fn msg_wake(&mut self, n: u64, one_way: &mut Latency, half: &mut Latency) -> Result<u64> {
        let command = Command::MsgWake { n };
        let waitset = WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| anyhow!("WaitSet: {e:?}"))?;
        let _guard = waitset
            .attach_notification(self.pong.listener())
            .map_err(|e| anyhow!("WaitSet attach: {e:?}"))?;
        self.pong.clear_wakeups();
        let rejected = self.pong.counts().rejected_total();
        self.control.begin(command)?;
        let template = ping_template();
        for _ in 0..n {
            let mut msg = template;
            let sent_ns = monotonic_ns();
            msg.stamp = Stamp::captured_at(sent_ns);
            self.ping.send(msg)?;
            let (echo, back_ns) = wait_receive(&waitset, &self.pong)?;
            one_way.record(echo.stamp.origin_ns.saturating_sub(sent_ns));
            half.record((back_ns - sent_ns) / 2);
        }
        self.control.end(command)?;
        Ok(self.pong.counts().rejected_total() - rejected)
    }

    /// Both processes to SCHED_FIFO at `priority` (`None`: SCHED_OTHER), each on its CPU:
    /// `Ok(Err(why))` when either was refused (the peer stays as it was).
    fn switch_policy(
        &mut self,
        main_cpu: Option<usize>,
        priority: Option<i32>,
    ) -> Result<Result<(), String>> {
        let command = Command::Policy {
            priority: priority.unwrap_or(0) as u32,
        };
        self.control.begin(command)?;
        let answer = self.control.line()?;
        if let Some(why) = answer.strip_prefix("refused ") {
            return Ok(Err(format!("the peer: {why}")));
        }
        if answer != "done" {
            bail!("peer, after \"{command}\": {answer}");
        }
        let grant = rt::apply(
            RtRequest {
                cpu: main_cpu,
                priority,
                ..RtRequest::default()
            },
            false,
        )?;
        let want = if priority.is_some() {
            "SCHED_FIFO"
        } else {
            "SCHED_OTHER"
        };
        if grant.policy != want {
            return Ok(Err(format!(
                "this process: {want} not granted ({}): {}",
                grant.policy,
                grant.refused.join("; ")
            )));
        }
        Ok(Ok(()))
    }

    /// Ping-pong on the raw shared page: futex wake-ups, or both sides spinning.
    fn msg_raw(
        &mut self,
        n: u64,
        spin: bool,
        one_way: &mut Latency,
        half: &mut Latency,
    ) -> Result<u64> {
        let command = if spin {
            Command::RawPoll { n }
        } else {
            Command::RawWake { n }
        };
        self.control.begin(command)?;
        for _ in 0..n {
            let last = self.raw_seq;
            self.raw_seq = self.raw_seq.wrapping_add(1);
            let sent_ns = monotonic_ns();
            self.raw.ping().send(self.raw_seq, sent_ns, !spin);
            let (_, received_ns) = self.raw.pong().receive(last, spin);
            let back_ns = monotonic_ns();
            one_way.record(received_ns.saturating_sub(sent_ns));
            half.record((back_ns - sent_ns) / 2);
            if spin {
                settle(back_ns);
            }
        }
        self.control.end(command)?;
        Ok(0)
    }

    /// Ping-pong over zenoh on loopback, blocking receives on both sides.
    fn msg_zenoh(&mut self, n: u64, one_way: &mut Latency, half: &mut Latency) -> Result<u64> {
        let command = Command::MsgZenoh { n };
        self.control.begin(command)?;
        let zenoh = &self.zenoh;
        let errors = byte_ping_pong(&mut self.stamper, n, one_way, half, |ping, echo| {
            zenoh.send(ping)?;
            zenoh.receive(echo, Duration::from_secs(10))
        })?;
        self.control.end(command)?;
        Ok(errors)
    }

    /// Ping-pong over the Unix socket, blocking reads on both sides.
    fn msg_uds(&mut self, n: u64, one_way: &mut Latency, half: &mut Latency) -> Result<u64> {
        use std::io::Read;
        let command = Command::MsgUds { n };
        self.control.begin(command)?;
        let mut uds = &self.uds;
        let errors = byte_ping_pong(&mut self.stamper, n, one_way, half, |ping, echo| {
            uds.write_all(ping)?;
            uds.read_exact(echo)?;
            Ok(())
        })?;
        self.control.end(command)?;
        Ok(errors)
    }

    fn next_frame(&mut self) -> u64 {
        self.frame_index += 1;
        self.frame_index
    }

    fn header(index: u64, sent_ns: u64, len: usize) -> FrameHeader {
        let full = len == FRAME_MAX_BYTES;
        FrameHeader {
            stamp: Stamp::captured_at(sent_ns),
            frame_index: index,
            width_px: if full { 1280 } else { (len / 3) as u32 },
            height_px: if full { 1024 } else { 1 },
            stride_bytes: if full { 1280 * 3 } else { len as u32 },
            pixel_format: PixelFormat::Bgr8.code(),
            ..FrameHeader::default()
        }
    }

    /// Frames over iceoryx2: written in place into the loan (`copy = false`) or copied into it
    /// from a separate buffer (`copy = true`, the control run).
    fn frame_loan(
        &mut self,
        len: usize,
        n: u64,
        source: &[u8],
        copy: bool,
        one_way: &mut Latency,
    ) -> Result<u64> {
        let command = Command::FrameLoan { len, n };
        self.control.begin(command)?;
        let mut errors = 0;
        for _ in 0..n {
            let index = self.next_frame();
            let tag = frame_tag(index);
            let sent_ns = monotonic_ns();
            self.frames.publish(len, |header, pixels| {
                *header = Self::header(index, sent_ns, len);
                if copy {
                    pixels[..len].copy_from_slice(&source[..len]);
                }
                pixels[0] = tag;
                pixels[len - 1] = tag;
                true
            })?;
            let (ack, _) = spin_receive(&self.pong)?;
            self.pong.clear_wakeups();
            errors += u64::from(ack.board_seq != 1);
            one_way.record(ack.stamp.origin_ns.saturating_sub(sent_ns));
        }
        self.control.end(command)?;
        Ok(errors)
    }

    /// Frames copied through the Unix socket: header, then payload.
    fn frame_uds(
        &mut self,
        len: usize,
        n: u64,
        source: &mut [u8],
        one_way: &mut Latency,
    ) -> Result<u64> {
        let command = Command::FrameUds { len, n };
        self.control.begin(command)?;
        let mut errors = 0;
        for _ in 0..n {
            let index = self.next_frame();
            let tag = frame_tag(index);
            source[0] = tag;
            source[len - 1] = tag;
            let sent_ns = monotonic_ns();
            let header = Self::header(index, sent_ns, len);
            self.uds.write_all(bytemuck::bytes_of(&header))?;
            self.uds.write_all(&source[..len])?;
            let (ack, _) = spin_receive(&self.pong)?;
            self.pong.clear_wakeups();
            errors += u64::from(ack.board_seq != 1);
            one_way.record(ack.stamp.origin_ns.saturating_sub(sent_ns));
        }
        self.control.end(command)?;
        Ok(errors)
    }
}

fn memcpy_round(len: usize, n: u64, source: &[u8], target: &mut [u8], latency: &mut Latency) {
    for _ in 0..n {
        let start = monotonic_ns();
        target[..len].copy_from_slice(&source[..len]);
        std::hint::black_box(&mut *target);
        latency.record(monotonic_ns() - start);
    }
}

struct MessageSeries {
    one_way: Latency,
    half: Latency,
    errors: u64,
}

impl MessageSeries {
    fn new() -> Self {
        MessageSeries {
            one_way: Latency::new(),
            half: Latency::new(),
            errors: 0,
        }
    }
}

/// The variants of section 1, in the report's order: iceoryx2 polling and wake-up, the Unix
/// socket, the machine's limits for polling and wake-up, then zenoh on loopback.
const MESSAGE_VARIANTS: usize = 6;
/// Indexes into [`MessageBench::variants`].
const POLL: usize = 0;
const WAKE: usize = 1;
const UDS: usize = 2;
const RAW_POLL: usize = 3;
const RAW_WAKE: usize = 4;
const ZENOH: usize = 5;

/// Busy-polling messages per command under SCHED_FIFO: both processes spin at a realtime
/// priority on the two CPUs of a small machine, so a round is cut into commands this long (a
/// few tens of ms) with a pause between them in which both sleep and the rest of the machine
/// runs.
const FIFO_SPIN_CHUNK: u64 = 4_000;
/// The pause between two such commands.
const FIFO_PAUSE: Duration = Duration::from_millis(5);

/// Section 1: the five variants in rotating rounds, under SCHED_OTHER and — when `fifo` asks
/// for it and both processes are granted it — under SCHED_FIFO at `fifo`, the policy switched
/// for both processes between the two halves of every round. Returns the section and, when
/// SCHED_FIFO was asked for and refused, the refusal.
fn run_messages(
    pair: &mut Pair,
    counts: Counts,
    main_cpu: Option<usize>,
    fifo: Option<i32>,
) -> Result<(MessageBench, Option<String>)> {
    let policies: Vec<Option<i32>> = std::iter::once(None).chain(fifo.map(Some)).collect();
    // One policy (the run's own, `--fifo` or not): nothing to switch.
    let switching = policies.len() > 1;
    let mut series: Vec<MessageSeries> = (0..MESSAGE_VARIANTS * policies.len())
        .map(|_| MessageSeries::new())
        .collect();
    // The limits get as many messages as the iceoryx2 variant they bound.
    let totals = [
        counts.poll,
        counts.wake,
        counts.uds,
        counts.poll,
        counts.wake,
        counts.uds,
    ];
    // Warm-up, unrecorded.
    let (mut w1, mut w2) = (Latency::new(), Latency::new());
    pair.msg_poll(counts.warmup_messages, &mut w1, &mut w2)?;
    pair.msg_wake(counts.warmup_messages, &mut w1, &mut w2)?;
    pair.msg_uds(counts.warmup_messages, &mut w1, &mut w2)?;
    pair.msg_raw(counts.warmup_messages, true, &mut w1, &mut w2)?;
    pair.msg_raw(counts.warmup_messages, false, &mut w1, &mut w2)?;
    pair.msg_zenoh(counts.warmup_messages, &mut w1, &mut w2)?;
    let rounds = u64::from(counts.rounds.max(1));
    let mut refused = None;
    'rounds: for round in 0..rounds {
        for (p, policy) in policies.iter().enumerate() {
            if p > 0 && refused.is_some() {
                continue;
            }
            if switching && let Err(why) = pair.switch_policy(main_cpu, *policy)? {
                refused = Some(why);
                pair.switch_policy(main_cpu, None)?
                    .map_err(|why| anyhow!("back to SCHED_OTHER: {why}"))?;
                continue 'rounds;
            }
            let spinning = policy.is_some();
            for k in 0..MESSAGE_VARIANTS as u64 {
                let v = ((round + k) % MESSAGE_VARIANTS as u64) as usize;
                let n = totals[v] / rounds + u64::from(round < totals[v] % rounds);
                let s = &mut series[p * MESSAGE_VARIANTS + v];
                let chunk = if spinning && (v == POLL || v == RAW_POLL) {
                    FIFO_SPIN_CHUNK
                } else {
                    n
                };
                let mut left = n;
                while left > 0 {
                    let m = left.min(chunk.max(1));
                    left -= m;
                    s.errors += match v {
                        POLL => pair.msg_poll(m, &mut s.one_way, &mut s.half)?,
                        WAKE => pair.msg_wake(m, &mut s.one_way, &mut s.half)?,
                        UDS => pair.msg_uds(m, &mut s.one_way, &mut s.half)?,
                        RAW_POLL => pair.msg_raw(m, true, &mut s.one_way, &mut s.half)?,
                        RAW_WAKE => pair.msg_raw(m, false, &mut s.one_way, &mut s.half)?,
                        ZENOH => pair.msg_zenoh(m, &mut s.one_way, &mut s.half)?,
                        _ => unreachable!("message variant {v}"),
                    };
                    if chunk < n {
                        std::thread::sleep(FIFO_PAUSE);
                    }
                }
            }
        }
    }
    if switching {
        pair.switch_policy(main_cpu, None)?
            .map_err(|why| anyhow!("back to SCHED_OTHER: {why}"))?;
    }
    if refused.is_some() {
        series.truncate(MESSAGE_VARIANTS);
    }
    let names = [
        "iceoryx2 busy-polling",
        "iceoryx2 wake-up (WaitSet)",
        "Unix socket (baseline)",
        "raw polling (the machine's limit)",
        "raw futex wake-up (the machine's limit)",
        "zenoh, TCP on loopback (peer)",
    ];
    let methods = [
        "runtime::Output::send (stamp, CRC seal, loan, send, notify) → runtime::Input::receive (CRC, NaN, sequence checks) spun in a loop; the next ping 10 µs after the echo, when the peer is spinning again",
        "the same ports; the receiver sleeps in an iceoryx2 WaitSet on the input's listener and wakes on the notification",
        "SOCK_STREAM Unix socket, same stamping, CRC seal and input checks, blocking read(2) on both sides",
        "a sequence word and a stamp on one cache line of a page both processes map (/dev/shm), the receiver spinning on the word; no service, no checks; the next ping 10 µs after the echo, as for iceoryx2",
        "the same page; the sender stores the word and FUTEX_WAKEs it, the receiver sleeps in FUTEX_WAIT on it: one syscall each side and the scheduler's wake-up between",
        "zenoh 1.10 peers, the main process listening on tcp/127.0.0.1, the peer connected (no router, no scouting); express publishers, CongestionControl::Block; same stamping, CRC seal and input checks; each side blocks on its subscriber's FIFO channel, woken by zenoh's receive threads (pinned with the process, but SCHED_OTHER in every row)",
    ];
    let bench = MessageBench {
        payload: format!(
            "shm_types::TactileSample, {SAMPLE_BYTES} bytes (16 tactels); the limits carry a sequence and a stamp"
        ),
        rounds: counts.rounds,
        variants: series
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let v = i % MESSAGE_VARIANTS;
                let (name, method) = match policies[i / MESSAGE_VARIANTS] {
                    None => (names[v].to_string(), methods[v].to_string()),
                    Some(p) => (
                        format!("{}{FIFO_SUFFIX}{p}", names[v]),
                        format!(
                            "{}; both processes SCHED_FIFO {p} (switched between the halves of each round{})",
                            methods[v],
                            if v == POLL || v == RAW_POLL {
                                ", spinning cut into 4 000-message commands with 5 ms pauses"
                            } else {
                                ""
                            }
                        ),
                    ),
                };
                Series {
                    name,
                    method,
                    one_way: s.one_way.percentiles(),
                    half_round_trip: Some(s.half.percentiles()),
                    errors: s.errors,
                }
            })
            .collect(),
    };
    Ok((bench, refused))
}

/// What a variant measured under SCHED_FIFO has after its name.
const FIFO_SUFFIX: &str = ", SCHED_FIFO ";

const FRAME_VARIANTS: [&str; 4] = [
    "iceoryx2 loan",
    "control: copy into the loan",
    "Unix socket copy (baseline)",
    "memcpy (baseline)",
];
const FRAME_METHODS: [&str; 4] = [
    "runtime::FrameOutput::publish writes the header and tags the first and last byte in place; runtime::FrameInput::latest hands the receiver the same shared memory",
    "the same path, but the publisher copies the whole payload into the loan from a separate buffer, as a copying transport would",
    "header + payload written to a SOCK_STREAM Unix socket; the receiver reads it into its own buffer (non-blocking reads, spinning)",
    "copy_from_slice of the payload between two buffers in one process, no IPC",
];

fn run_frames(pair: &mut Pair, counts: Counts, sizes: &[usize]) -> Result<FrameBench> {
    let max = sizes.iter().copied().max().unwrap_or(FRAME_MAX_BYTES);
    // Pixels that are not all zero, touched once so no page fault lands in a measurement.
    let mut source: Vec<u8> = (0..max).map(|i| (i % 253) as u8).collect();
    let mut target = vec![1u8; max];
    let mut series: Vec<Vec<(Latency, u64)>> = sizes
        .iter()
        .map(|_| (0..4).map(|_| (Latency::new(), 0)).collect())
        .collect();
    let mut warm = Latency::new();
    for &len in sizes {
        pair.frame_loan(len, counts.warmup_frames, &source, false, &mut warm)?;
        pair.frame_loan(len, counts.warmup_frames, &source, true, &mut warm)?;
        pair.frame_uds(len, counts.warmup_frames, &mut source, &mut warm)?;
        memcpy_round(len, counts.warmup_frames, &source, &mut target, &mut warm);
    }
    let rounds = u64::from(counts.rounds.max(1));
    for round in 0..rounds {
        let n = counts.frames / rounds + u64::from(round < counts.frames % rounds);
        for (si, &len) in sizes.iter().enumerate() {
            for k in 0..4 {
                let v = ((round + k) % 4) as usize;
                let (latency, errors) = &mut series[si][v];
                *errors += match v {
                    0 => pair.frame_loan(len, n, &source, false, latency)?,
                    1 => pair.frame_loan(len, n, &source, true, latency)?,
                    2 => pair.frame_uds(len, n, &mut source, latency)?,
                    _ => {
                        memcpy_round(len, n, &source, &mut target, latency);
                        0
                    }
                };
            }
        }
    }
    let sizes: Vec<FrameSize> = sizes
        .iter()
        .zip(&series)
        .map(|(&bytes, s)| FrameSize {
            bytes,
            label: size_label(bytes),
            variants: s
                .iter()
                .enumerate()
                .map(|(v, (latency, errors))| Series {
                    name: FRAME_VARIANTS[v].to_string(),
                    method: FRAME_METHODS[v].to_string(),
                    one_way: latency.percentiles(),
                    half_round_trip: None,
                    errors: *errors,
                })
                .collect(),
        })
        .collect();
    let p50 = |size: Option<&FrameSize>, v: usize| {
        size.map_or(0.0, |s| s.variants[v].one_way.p50_ns as f64)
    };
    let (small, large) = (sizes.first(), sizes.last());
    let ratio = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
    Ok(FrameBench {
        rounds: counts.rounds,
        flatness: ratio(p50(large, 0), p50(small, 0)),
        socket_over_loan: ratio(p50(large, 2), p50(large, 0)),
        control_over_loan: ratio(p50(large, 1), p50(large, 0)),
        sizes,
    })
}

fn soak(
    pair: &mut Pair,
    length: Duration,
    started: Instant,
    memory: &mut MemoryBench,
) -> Result<()> {
    let peer = pair.peer_pid();
    let me = std::process::id();
    let samples = 10u32;
    let begin = Instant::now();
    let mut next = 1u32;
    let (mut a, mut b) = (Latency::new(), Latency::new());
    while begin.elapsed() < length {
        pair.msg_wake(1_000, &mut a, &mut b)?;
        pair.frame_loan(FRAME_MAX_BYTES, 50, &[], false, &mut a)?;
        if begin.elapsed() >= length.mul_f64(f64::from(next) / f64::from(samples)) && next < samples
        {
            let when = format!("soak {:.1} s", begin.elapsed().as_secs_f64());
            record_resident(memory, &when, started, me, peer);
            next += 1;
        }
    }
    memory.soak_s = begin.elapsed().as_secs_f64();
    Ok(())
}

fn record_resident(memory: &mut MemoryBench, when: &str, started: Instant, me: u32, peer: u32) {
    for (process, pid) in [("deftgrip-bench", me), ("deftgrip-bench-peer", peer)] {
        if let Some(resident) = Resident::of(pid) {
            memory.resident.push(ResidentAt {
                process: process.into(),
                when: when.into(),
                at_s: started.elapsed().as_secs_f64(),
                resident,
            });
        }
    }
}

fn rss_at(memory: &MemoryBench, process: &str, when: &str) -> Option<u64> {
    memory
        .resident
        .iter()
        .find(|r| r.process == process && r.when == when)
        .map(|r| r.resident.rss_kib)
}

fn targets(
    messages: Option<&MessageBench>,
    frames: Option<&FrameBench>,
    vision: &VisionBench,
    slip: &SlipBench,
    machine: &Machine,
) -> Vec<Target> {
    let mut out = Vec::new();
    if let Some(msg) = messages {
        let wake = &msg.variants[WAKE].one_way;
        let uds = &msg.variants[UDS].one_way;
        let poll = &msg.variants[POLL].one_way;
        let goal_ns = 20_000u64;
        let met = wake.p99_ns <= goal_ns;
        let limit = (!met).then(|| {
            format!(
                "the wake-up, not the transfer: busy-polling over the same ports has p50 {} / p99 {} µs, and the \
                 Unix socket, which wakes its reader through the same kernel path (a socket write waking a task \
                 blocked in the kernel), has p50 {} / p99 {} µs against the wake-up's p50 {} µs. iceoryx2's event \
                 is a 1-byte datagram plus epoll_wait, so its floor is the scheduler's wake-up of a sleeping \
                 CPU{}; and with other runnable tasks (load average {} at the start on {} cores) a woken \
                 SCHED_OTHER receiver can wait behind them for its CPU, which a spinning receiver never gives up",
                us(poll.p50_ns),
                us(poll.p99_ns),
                us(uds.p50_ns),
                us(uds.p99_ns),
                us(wake.p50_ns),
                if machine.hypervisor_flag { ", which in a virtual machine includes the hypervisor's IPI and vCPU wake-up" } else { "" },
                machine.load_at_start.split_whitespace().next().unwrap_or("?"),
                machine.cores
            )
        });
        out.push(Target {
            what: "pipeline hop with wake-ups, p99 (one-way)".into(),
            measured: format!("{} µs", us(wake.p99_ns)),
            goal: "≤ 20 µs".into(),
            met: Some(met),
            margin: if met {
                format!("{:.1}× under", goal_ns as f64 / wake.p99_ns.max(1) as f64)
            } else {
                format!(
                    "by {} µs, {:.1}× the goal",
                    us(wake.p99_ns - goal_ns),
                    wake.p99_ns as f64 / goal_ns as f64
                )
            },
            limit,
        });
        limit_targets(&mut out, msg);
    }
    if let Some(frames) = frames {
        frame_targets(&mut out, frames);
    }
    out.extend(cell_targets(vision, slip));
    out
}

/// iceoryx2 against the machine's own limit, measured in the same rounds: the wake-up against
/// a futex ping-pong (goal ≤ 1.3×), busy-polling against a polled cache line (goal ≤ 2×), each
/// at p50 and p99. A report from before the limits were measured has no such rows.
fn limit_targets(out: &mut Vec<Target>, msg: &MessageBench) {
    for base in (0..msg.variants.len()).step_by(MESSAGE_VARIANTS) {
        policy_limit_targets(out, msg, base);
    }
}

/// [`limit_targets`] for the variants from `base` (one policy's five).
fn policy_limit_targets(out: &mut Vec<Target>, msg: &MessageBench, base: usize) {
    let pairs = [
        (
            WAKE,
            RAW_WAKE,
            1.3,
            "the wake-up: iceoryx2's event is a Unix datagram read through a WaitSet's epoll, not one futex; the scheduler's wake-up of the sleeping receiver is in both",
        ),
        (
            POLL,
            RAW_POLL,
            2.0,
            "the receive path: iceoryx2's sample loan, release and queue bookkeeping and deftgrip's checks (CRC, sequence, NaN) on every message, where the limit moves one cache line",
        ),
    ];
    for (ours, limit, goal, why) in pairs {
        let (Some(a), Some(b)) = (
            msg.variants.get(base + ours),
            msg.variants.get(base + limit),
        ) else {
            continue;
        };
        let ratio = |q: fn(&runtime::stats::Percentiles) -> u64| {
            q(&a.one_way) as f64 / q(&b.one_way).max(1) as f64
        };
        let (r50, r99) = (ratio(|p| p.p50_ns), ratio(|p| p.p99_ns));
        let met = r50 <= goal && r99 <= goal;
        out.push(Target {
            what: format!("{} ÷ {}, p50 and p99 (one-way)", a.name, b.name),
            measured: format!(
                "p50 {r50:.2}× ({} / {} µs), p99 {r99:.2}× ({} / {} µs)",
                us(a.one_way.p50_ns),
                us(b.one_way.p50_ns),
                us(a.one_way.p99_ns),
                us(b.one_way.p99_ns)
            ),
            goal: format!("≤ {goal}×"),
            met: Some(met),
            margin: if met {
                format!("{:.2}× under at the worse of the two", goal / r50.max(r99))
            } else {
                format!("{:.2}× over at the worse of the two", r50.max(r99) / goal)
            },
            limit: (!met).then(|| {
                format!(
                    "what iceoryx2 and deftgrip add over the limit, {} µs at p50 and {} µs at p99, is {why}",
                    us(a.one_way.p50_ns.saturating_sub(b.one_way.p50_ns)),
                    us(a.one_way.p99_ns.saturating_sub(b.one_way.p99_ns))
                )
            }),
        });
    }
}

fn frame_targets(out: &mut Vec<Target>, frames: &FrameBench) {
    let flat_met = frames.flatness <= 1.3;
    let large = frames.sizes.last();
    let small = frames.sizes.first();
    let loan = |s: Option<&FrameSize>| s.map_or(0, |s| s.variants[0].one_way.p50_ns);
    out.push(Target {
        what: "frames flat, p50(loan, 3.93 MB) / p50(loan, 64 KiB)".into(),
        measured: format!("{:.2}", frames.flatness),
        goal: "≤ 1.3".into(),
        met: Some(flat_met),
        margin: if flat_met {
            format!("{:.2} under", 1.3 - frames.flatness)
        } else {
            format!("by {:.2}", frames.flatness - 1.3)
        },
        limit: (!flat_met).then(|| {
            let memcpy = large.map_or(0, |s| s.variants[3].one_way.p50_ns);
            format!(
                "p50 is {} µs at 64 KiB and {} µs at 3.93 MB. A copy of 3.93 MB costs {} µs (memcpy p50), so \
                 the difference is not a copy of the pixels; it is the per-frame work that does not depend on \
                 the payload (loan, header, send, the busy-polled ack) and its jitter on this machine",
                us(loan(small)),
                us(loan(large)),
                us(memcpy)
            )
        }),
    });
    let fast_met = frames.socket_over_loan >= 100.0;
    out.push(Target {
        what: "loan vs Unix socket copy at 3.93 MB, p50".into(),
        measured: format!("{:.0}× faster", frames.socket_over_loan),
        goal: "≥ 100×".into(),
        met: Some(fast_met),
        margin: if fast_met {
            format!("{:.1}× the goal", frames.socket_over_loan / 100.0)
        } else {
            format!("{:.0}× short", 100.0 - frames.socket_over_loan)
        },
        limit: (!fast_met).then(|| {
            format!(
                "the loan's own p50 at 3.93 MB is {} µs, dominated by the busy-polled ack and the iceoryx2 \
                 send path, not by the frame size",
                us(loan(large))
            )
        }),
    });
}

/// What running vision as a graph process costs against the same code in one loop: the rate of
/// `vision/indexes` in the graph ÷ the loop's rate (goal ≥ 0.9: the shared-memory frame, the
/// process and its executor take at most a tenth).
fn vision_graph_target(g: &cell::VisionInGraph) -> Target {
    const GOAL: f64 = 0.9;
    let ratio = g.fps / g.single_process_fps.max(1e-9);
    let met = ratio >= GOAL;
    let stages_us: f64 = g.stage_us.iter().sum();
    Target {
        what: format!(
            "vision inside the graph ÷ the single-process loop, {}×{} (rate of vision/indexes)",
            g.width_px, g.height_px
        ),
        measured: if g.camera_fps > 0.0 {
            format!(
                "{ratio:.2} ({:.0} / {:.0} fps; the camera published {:.0} fps)",
                g.fps, g.single_process_fps, g.camera_fps
            )
        } else {
            format!("{ratio:.2} ({:.0} / {:.0} fps)", g.fps, g.single_process_fps)
        },
        goal: format!("≥ {GOAL}"),
        met: Some(met),
        margin: if met {
            format!("{:.2} over", ratio - GOAL)
        } else {
            format!("by {:.2}", GOAL - ratio)
        },
        limit: (!met).then(|| {
            let fed = g.camera_fps > 0.0 && g.fps >= 0.9 * g.camera_fps;
            format!(
                "{}; vision's own stages in the graph take {stages_us:.0} µs per frame ({:.0} fps were they \
                 back to back), so it waits {:.0}% of the time",
                if g.camera_fps <= 0.0 {
                    "the camera's own rate is not in this report (measured before it was recorded)"
                        .to_string()
                } else if fed {
                    format!(
                        "the feed, not vision: the simulated camera published only {:.0} fps and vision took \
                         {:.0}% of them, so the graph ran at the camera's rate",
                        g.camera_fps,
                        100.0 * g.fps / g.camera_fps
                    )
                } else {
                    format!(
                        "vision itself: the camera published {:.0} fps and vision took {:.0}% of them",
                        g.camera_fps,
                        100.0 * g.fps / g.camera_fps.max(1e-9)
                    )
                },
                1e6 / stages_us.max(1.0),
                (100.0 * (1.0 - g.fps * stages_us / 1e6)).max(0.0)
            )
        }),
    }
}

fn cell_targets(vision: &VisionBench, slip: &SlipBench) -> Vec<Target> {
    let mut out = Vec::new();
    let small = vision.stages.iter().find(|v| v.width_px == 640);
    out.push(match small {
        Some(v) => {
            let met = v.fps >= 200.0;
            let (slowest, slowest_us) = v
                .stage_us
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map_or(("?", 0.0), |(i, &u)| (cell::STAGE_NAMES[i], u));
            Target {
                what: "vision, paper-000 indexes at 640×480 (single-process loop)".into(),
                measured: format!("{:.0} fps", v.fps),
                goal: "≥ 200 fps".into(),
                met: Some(met),
                margin: if met {
                    format!("{:.1}× the goal", v.fps / 200.0)
                } else {
                    format!("by {:.0} fps, {:.0}% of the goal", 200.0 - v.fps, v.fps / 2.0)
                },
                limit: (!met).then(|| {
                    format!(
                        "the stages add up to {:.0} µs per frame against the 5000 µs that 200 fps allow; the \
                         slowest is {slowest} at {slowest_us:.0} µs",
                        v.total_us
                    )
                }),
            }
        }
        None => Target {
            what: "vision, paper-000 indexes at 640×480 (single-process loop)".into(),
            measured: "failed".into(),
            goal: "≥ 200 fps".into(),
            met: None,
            margin: String::new(),
            limit: None,
        },
    });
    if let Some(g) = &vision.in_graph {
        out.push(vision_graph_target(g));
    }
    let p99_goal = 25_000_000u64;
    for (label, with_vision) in [("without vision", false), ("with vision", true)] {
        let run = slip.runs.iter().find(|r| r.label.starts_with(label));
        out.push(match run {
            Some(r) if r.corrected > 0 => {
                let p99 = r.onset_to_applied.p99_ns;
                let met = p99 <= p99_goal;
                Target {
                    what: format!("slip onset → applied, p99, 100 Hz tactile, {label}"),
                    measured: format!(
                        "{} ms ({} corrected of {} judged slips)",
                        ms(p99),
                        r.corrected,
                        r.slips
                    ),
                    goal: "≤ 25 ms".into(),
                    met: Some(met),
                    margin: if met {
                        format!("{} ms under", ms(p99_goal - p99))
                    } else {
                        format!("by {} ms", ms(p99 - p99_goal))
                    },
                    limit: (!met).then(|| slip_limit(r)),
                }
            }
            _ => Target {
                what: format!("slip onset → applied, p99, 100 Hz tactile, {label}"),
                measured: "not measured (no corrected slip)".into(),
                goal: "≤ 25 ms".into(),
                met: None,
                margin: String::new(),
                limit: None,
            },
        });
        if with_vision {
            out.push(match run {
                Some(r) if r.slips > 0 => {
                    let met = r.budget_misses == 0;
                    Target {
                        what: "80 ms budget misses with vision running".into(),
                        measured: format!("{} of {}", r.budget_misses, r.slips),
                        goal: "0".into(),
                        met: Some(met),
                        margin: if met {
                            format!("max {} ms", ms(r.onset_to_applied.max_ns))
                        } else {
                            format!("{} misses", r.budget_misses)
                        },
                        limit: (!met).then(|| {
                            format!(
                                "{} judged slips were never corrected ({} of them with the grip already at the \
                                 guard): no raise of the grip answered them within 500 ms and before the next onset \
                                 (slips not read as slip, or read with eq. (9)'s rise α β below the grasp's setpoint \
                                 deadband); {} were corrected after 80 ms (late detection, as above)",
                                r.uncorrected,
                                r.at_guard,
                                r.budget_misses - r.uncorrected
                            )
                        }),
                    }
                }
                _ => Target {
                    what: "80 ms budget misses with vision running".into(),
                    measured: "not measured".into(),
                    goal: "0".into(),
                    met: None,
                    margin: String::new(),
                    limit: None,
                },
            });
        }
    }
    out
}

/// What limits the slip response of one run, from its own figures: detection (onset → the
/// first sample read as slip, and the regulator blind after its own raises) against the
/// pipeline (capture → applied).
fn slip_limit(r: &cell::SlipRun) -> String {
    let d = &r.onset_to_detection;
    let c = &r.onset_to_capture;
    let p = &r.capture_to_applied;
    let share = c.p99_ns as f64 / r.onset_to_applied.p99_ns.max(1) as f64 * 100.0;
    format!(
        "detection, not the pipeline: over {} corrected slips the sample behind the corrective command was \
         captured p50 {} / p99 {} ms after the onset ({share:.0}% of the p99), while capture → applied costs p50 \
         {} / p99 {} ms (tactile → slip → grasp → actuator over iceoryx2). The regulator first read slip (β > 0) \
         p50 {} / p99 {} ms after the onset; the 100 Hz sampling alone adds up to 10 ms and a read needs a full \
         buffer of m = 5 derivatives. Where the first read comes before the corrective command, it raised F_G by \
         less than the grasp's setpoint deadband, so no command went out until later reads added to it; a rise \
         that could itself read as slip blanks the detector for 50 ms plus 5 samples of refill. {} of {} judged \
         slips began less than {} ms after an earlier read (p50 {} / p99 {} ms, against p50 {} / p99 {} ms for \
         the others); the regulator raised the grip {} times with no slip",
        r.corrected,
        ms(c.p50_ns),
        ms(c.p99_ns),
        ms(p.p50_ns),
        ms(p.p99_ns),
        ms(d.p50_ns),
        ms(d.p99_ns),
        r.after_raise,
        r.slips,
        cell::DETECTOR_BLIND_NS / 1_000_000,
        ms(r.onset_to_applied_after_raise.p50_ns),
        ms(r.onset_to_applied_after_raise.p99_ns),
        ms(r.onset_to_applied_ready.p50_ns),
        ms(r.onset_to_applied_ready.p99_ns),
        r.raises_without_slip
    )
}

fn ms(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1e6)
}

/// Section 3: the single-process loop at both sizes, then vision inside the graph.
pub fn run_vision(options: &Options) -> VisionBench {
    let mut stages = Vec::new();
    let mut errors = Vec::new();
    for (w, h) in [(640, 480), (1280, 1024)] {
        eprintln!(
            "deftgrip-bench: vision {w}×{h}, {} frames",
            options.vision_frames
        );
        match cell::vision_stages(w, h, options.vision_frames) {
            Ok(v) => stages.push(v),
            Err(e) => errors.push(format!("{e:#}")),
        }
    }
    let graph = cell::graphs_dir().join("vision-cell.toml");
    eprintln!("deftgrip-bench: vision in the graph {}", graph.display());
    let in_graph = cell::vision_in_graph(&graph, Duration::from_secs(3), options.vision_graph);
    if let Err(e) = &in_graph {
        errors.push(format!("{e:#}"));
    }
    VisionBench {
        stage_names: cell::STAGE_NAMES.iter().map(ToString::to_string).collect(),
        stages,
        in_graph: in_graph.ok(),
        in_graph_error: (!errors.is_empty()).then(|| errors.join("; ")),
    }
}

/// Section 4: the hold-and-disturb graph without and with vision.
pub fn run_slip(options: &Options) -> SlipBench {
    let started = Instant::now();
    let mut runs = Vec::new();
    let mut errors = Vec::new();
    for (config, file, label) in SLIP_CONFIGS {
        if options.slip_config.is_some_and(|c| c != config) {
            continue;
        }
        let graph = cell::graphs_dir().join(file);
        eprintln!(
            "deftgrip-bench: slip response {label}, {:.0} s",
            options.slip_run.as_secs_f64()
        );
        match cell::slip_run(&graph, label, options.slip_run) {
            Ok(r) => runs.push(r),
            Err(e) => errors.push(format!("{label}: {e:#}")),
        }
    }
    SlipBench {
        threshold_mm_s: f64::from(cell::SLIP_THRESHOLD_MM_S),
        quiet_ms: cell::QUIET_NS as f64 / 1e6,
        runs,
        errors,
        wall_s: started.elapsed().as_secs_f64(),
    }
}

/// Runs every benchmark and returns the report.
pub fn run(options: &Options) -> Result<Report> {
    let started = Instant::now();
    let wall_s = runtime::clock::wall_ns() / 1_000_000_000;
    let machine = Machine::probe();
    let (main_cpu, peer_cpu) = if machine.cores >= 2 {
        (Some(0), Some(1))
    } else {
        (None, None)
    };
    // Sections 3 and 4 first, before this process pins itself: the graphs' processes inherit
    // its CPU mask, and they pin themselves to the CPUs their graph names.
    let (vision, slip) = if options.frames_only || options.hops_only {
        let why = if options.hops_only {
            "not run (--hops-only)"
        } else {
            "not run (frames only)"
        };
        (
            VisionBench {
                stage_names: Vec::new(),
                stages: Vec::new(),
                in_graph: None,
                in_graph_error: Some(why.into()),
            },
            SlipBench {
                threshold_mm_s: 0.0,
                quiet_ms: 0.0,
                runs: Vec::new(),
                errors: vec![why.into()],
                wall_s: 0.0,
            },
        )
    } else if options.slip_only {
        (
            VisionBench {
                stage_names: Vec::new(),
                stages: Vec::new(),
                in_graph: None,
                in_graph_error: Some("not run (--slip-only)".into()),
            },
            run_slip(options),
        )
    } else {
        (run_vision(options), run_slip(options))
    };

    let grant = rt::apply(
        RtRequest {
            cpu: main_cpu,
            priority: options.fifo,
            ..RtRequest::default()
        },
        false,
    )?;
    let mut memory = MemoryBench {
        resident: Vec::new(),
        shared: Vec::new(),
        soak_s: 0.0,
        growth_kib: Vec::new(),
    };
    let mut messages = None;
    let mut frames = None;
    let mut fifo_note = None;
    let mut peer_grant = String::from("not started (--cell-only)");
    if !(options.cell_only || options.slip_only) {
        let _ = runtime::node::cleanup_dead_nodes(&options.prefix);
        let mut pair = Pair::start(&options.prefix, &options.peer, peer_cpu, options.fifo)?;
        let me = std::process::id();
        let peer = pair.peer_pid();
        record_resident(&mut memory, "after setup", started, me, peer);
        if !options.frames_only {
            // The interleaved SCHED_FIFO half only when the run itself is SCHED_OTHER.
            let fifo_rows = options
                .fifo
                .is_none()
                .then_some(options.fifo_rows)
                .flatten();
            let (bench, refused) = run_messages(&mut pair, options.counts, main_cpu, fifo_rows)?;
            messages = Some(bench);
            fifo_note = Some(match (fifo_rows, refused) {
                (None, _) => "Section 1 has no SCHED_FIFO rows (`--fifo` runs everything at one policy; `--no-fifo-rows`)".to_string(),
                (Some(p), None) => format!("Section 1's rows marked SCHED_FIFO {p} ran with both processes switched to SCHED_FIFO {p} (the slip path's priorities) between the halves of every round, granted to both; the other rows ran SCHED_OTHER in the same rounds."),
                (Some(p), Some(why)) => format!("Section 1 has no SCHED_FIFO rows: SCHED_FIFO {p} was refused ({why})"),
            });
        }
        frames = Some(run_frames(&mut pair, options.counts, &options.frame_sizes)?);
        record_resident(
            &mut memory,
            "after benchmarks 1–2 (warm)",
            started,
            me,
            peer,
        );
        memory.shared = shared_memory(&pair.node, &[PING, PONG, FRAMES]);
        soak(&mut pair, options.soak, started, &mut memory)?;
        record_resident(&mut memory, "end", started, me, peer);
        for process in ["deftgrip-bench", "deftgrip-bench-peer"] {
            if let (Some(a), Some(b)) = (
                rss_at(&memory, process, "after benchmarks 1–2 (warm)"),
                rss_at(&memory, process, "end"),
            ) {
                memory
                    .growth_kib
                    .push((process.to_string(), b as i64 - a as i64));
            }
        }
        peer_grant = pair.peer_grant.clone();
        drop(pair);
        remove_leftovers(&options.prefix);
    }
    let mut notes = vec![
        "Whatever else ran on the machine shows in the load averages above; the tails (p99.9 and \
         beyond) include its interference."
            .to_string(),
        format!(
            "{}; pinning as listed. iceoryx2 0.10.0, ipc service (events: Unix datagram socket + \
             shared-memory bit set; WaitSet: epoll).",
            match options.fifo {
                Some(p) => format!("SCHED_FIFO priority {p} requested for both processes (granted as listed)"),
                None => "Both processes run SCHED_OTHER but for section 1's SCHED_FIFO rows (`--fifo` not given)".into(),
            }
        ),
    ];
    notes.extend(fifo_note);
    if machine.cores < 2 {
        notes.push("Fewer than 2 cores: both processes share one CPU, unpinned.".into());
    }
    if options.slip_only {
        notes.push("`--slip-only`: sections 1, 2, 3 and 5 were not run.".into());
    } else if options.cell_only {
        notes.push("`--cell-only`: sections 1, 2 and 5 were not run.".into());
    }
    Ok(Report {
        date: iso_date(wall_s),
        started_at: iso_time(wall_s),
        command: options.command.clone(),
        mode: options.mode.clone(),
        profile: if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        }
        .into(),
        targets: targets(messages.as_ref(), frames.as_ref(), &vision, &slip, &machine),
        machine,
        load_at_end: load_average(),
        pinning: vec![
            ("deftgrip-bench (main, sender)".into(), grant.to_string()),
            ("deftgrip-bench-peer (receiver)".into(), peer_grant),
        ],
        messages: messages.unwrap_or(MessageBench {
            payload: String::new(),
            rounds: 0,
            variants: Vec::new(),
        }),
        frames: frames.unwrap_or(FrameBench {
            rounds: 0,
            sizes: Vec::new(),
            flatness: 0.0,
            socket_over_loan: 0.0,
            control_over_loan: 0.0,
        }),
        memory,
        vision,
        slip,
        notes,
        duration_s: started.elapsed().as_secs_f64(),
    })
}

/// Recomputes the headline of a report read back from its JSON (after a change of the
/// verdict texts), keeping every measured figure.
pub fn rerender(mut report: Report) -> Report {
    let messages = (!report.messages.variants.is_empty()).then_some(&report.messages);
    let frames = (!report.frames.sizes.is_empty()).then_some(&report.frames);
    report.targets = targets(
        messages,
        frames,
        &report.vision,
        &report.slip,
        &report.machine,
    );
    report
}

/// A `--slip-only` report completed from an `earlier` one: sections 1, 2, 3 and 5 and the
/// two-process pinning are taken from it (with a note naming its run), section 4 and the
/// machine and load figures are this run's; the headline is recomputed from the result.
///
/// When this run measured only some of section 4's configurations, the others come from
/// `earlier` too, in the order of [`SLIP_CONFIGS`], and a note says which.
pub fn keep_sections(mut report: Report, earlier: Report) -> Report {
    let measured: Vec<String> = report.slip.runs.iter().map(|r| r.label.clone()).collect();
    let kept: Vec<cell::SlipRun> = earlier
        .slip
        .runs
        .iter()
        .filter(|r| !measured.contains(&r.label))
        .cloned()
        .collect();
    let kept_runs = !kept.is_empty();
    if kept_runs {
        report.notes.push(format!(
            "Section 4's run{} {} {} from the run started {}, kept by `--keep`; {} measured by this run.",
            if kept.len() > 1 { "s" } else { "" },
            kept.iter()
                .map(|r| format!("*{}*", r.label))
                .collect::<Vec<_>>()
                .join(" and "),
            if kept.len() > 1 { "are" } else { "is" },
            earlier.started_at,
            measured
                .iter()
                .map(|l| format!("*{l}*"))
                .collect::<Vec<_>>()
                .join(" and "),
        ));
        report.slip.runs.extend(kept);
        let order = |label: &str| SLIP_CONFIGS.iter().position(|(_, _, l)| *l == label);
        report.slip.runs.sort_by_key(|r| order(&r.label));
        report.slip.wall_s += earlier.slip.wall_s;
    }
    report.messages = earlier.messages;
    report.frames = earlier.frames;
    report.memory = earlier.memory;
    report.vision = earlier.vision;
    report.pinning = earlier.pinning;
    report.notes.retain(|n| !n.starts_with("`--slip-only`"));
    report.notes.push(format!(
        "Sections 1, 2, 3 and 5 (and the pinning above) are those of the run started {} (`{}`, {:.0} s; \
         load average {} at its start, {} at its end), kept by `--keep`; section 4 was measured by this run{}.",
        earlier.started_at,
        earlier.command,
        earlier.duration_s,
        earlier.machine.load_at_start,
        earlier.load_at_end,
        if kept_runs { " (but for the run the note above names)" } else { "" }
    ));
    rerender(report)
}

/// A `--hops-only` report made whole: sections 3 and 4 from `earlier`, the rest as measured.
pub fn keep_cell_sections(mut report: Report, earlier: Report) -> Report {
    report.vision = earlier.vision;
    report.slip = earlier.slip;
    report.notes.push(format!(
        "Sections 3 and 4 are those of the run started {} (`{}`; load average {} at its start), \
         kept by `--keep`; sections 1, 2 and 5 were measured by this run.",
        earlier.started_at, earlier.command, earlier.machine.load_at_start,
    ));
    rerender(report)
}

/// Writes `<dir>/<date>.md` and `<dir>/<date>.json`; returns their paths.
pub fn write(report: &Report, dir: &std::path::Path) -> Result<(PathBuf, PathBuf)> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let md = dir.join(format!("{}.md", report.date));
    let json = dir.join(format!("{}.json", report.date));
    std::fs::write(&md, report.to_markdown())
        .with_context(|| format!("writing {}", md.display()))?;
    std::fs::write(&json, serde_json::to_string_pretty(report)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    Ok((md, json))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::HEADER_BYTES;

    #[test]
    fn soak_lengths_accept_minutes_and_the_graph_units() {
        assert_eq!(parse_soak("10m"), Ok(Duration::from_secs(600)));
        assert_eq!(parse_soak("1.5 min"), Ok(Duration::from_secs(90)));
        assert_eq!(parse_soak("30 s"), Ok(Duration::from_secs(30)));
        assert!(parse_soak("10").unwrap_err().contains("no unit"));
        assert!(
            parse_soak("900m")
                .unwrap_err()
                .contains("between 0 and 600")
        );
        // "ms" ends in "m" but is milliseconds.
        assert_eq!(parse_soak("500 ms"), Ok(Duration::from_millis(500)));
    }

    #[test]
    fn frame_sizes_are_labelled_as_the_issue_names_them() {
        assert_eq!(size_label(65_536), "64 KiB");
        assert_eq!(size_label(1_048_576), "1 MiB");
        assert_eq!(size_label(3_932_160), "3.93 MB (1280×1024×3)");
        assert_eq!(HEADER_BYTES, 64);
    }
}
