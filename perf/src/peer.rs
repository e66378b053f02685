//! The peer process of the two-process benchmarks (`deftgrip-bench-peer`): it receives pings
//! and frames and answers each with an echo or an ack whose `origin_ns` is the time it received
//! the message, so the main process can compute the one-way latency from the stamps.
//!
//! It is driven by [`Command`] lines on its standard input and answers `ready`, `done` or
//! `error …` on its standard output.

use std::io::{BufRead, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow, bail};
use bytemuck::Zeroable;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSet;
use runtime::check::InputCheck;
use runtime::node::Ipc;
use runtime::rt::{self, RtRequest};
use runtime::{FrameInput, Input, Node, Output, monotonic_ns};
use shm_types::{FrameHeader, Stamp, TactileSample};

use crate::link::{
    FRAMES, HEADER_BYTES, PEER_ID, PING, PONG, SAMPLE_BYTES, frame_intact, spin_read_exact,
    spin_receive, wait_receive,
};
use crate::protocol::Command;
use crate::raw::RawLink;
use crate::zlink::ZenohLink;

/// Where the peer connects and runs.
#[derive(Debug, Clone)]
pub struct PeerArgs {
    /// iceoryx2 isolation prefix of the benchmark.
    pub prefix: String,
    /// CPU to pin to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority to request.
    pub priority: Option<i32>,
    /// Unix socket the main process listens on.
    pub socket: PathBuf,
    /// Largest frame payload.
    pub max_frame_bytes: usize,
    /// The raw shared page the main process created ([`crate::raw`]).
    pub raw: PathBuf,
    /// The zenoh endpoint the main process listens on ([`crate::zlink`]).
    pub zenoh: String,
}

/// The longest a zenoh echo may take before the round is given up.
const ZENOH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

struct Peer<'a> {
    ping: &'a Input<TactileSample>,
    pong: Output<TactileSample>,
    frames: FrameInput,
    uds: UnixStream,
    buffer: Vec<u8>,
    uds_check: InputCheck,
    zenoh_check: InputCheck,
    raw: RawLink,
    /// The last ping sequence seen on the raw page.
    raw_last: u32,
    zenoh: ZenohLink,
}

/// Runs the peer until `quit` or the end of its standard input.
pub fn run(args: &PeerArgs) -> Result<()> {
    let grant = rt::apply(
        RtRequest {
            cpu: args.cpu,
            priority: args.priority,
            ..RtRequest::default()
        },
        false,
    )?;
    let node = Node::open(&args.prefix, "bench-peer", PEER_ID)?;
    let ping: Input<TactileSample> = Input::new(&node, PING, None)?;
    let pong: Output<TactileSample> = Output::new(&node, PONG)?;
    let frames = FrameInput::new(&node, FRAMES, None)?;
    let uds = UnixStream::connect(&args.socket)
        .with_context(|| format!("connecting to {}", args.socket.display()))?;
    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .map_err(|e| anyhow!("WaitSet: {e:?}"))?;
    let _guard = waitset
        .attach_notification(ping.listener())
        .map_err(|e| anyhow!("WaitSet attach: {e:?}"))?;
    let mut peer = Peer {
        ping: &ping,
        pong,
        frames,
        uds,
        buffer: vec![0u8; HEADER_BYTES + args.max_frame_bytes],
        uds_check: InputCheck::new(None),
        zenoh_check: InputCheck::new(None),
        raw: RawLink::open(&args.raw)?,
        raw_last: 0,
        // Opened after the pinning above: zenoh's threads inherit the peer's CPU.
        zenoh: ZenohLink::peer(&args.prefix, &args.zenoh)?,
    };
    // Ready once the pongs would reach the main process's subscriber.
    let until = std::time::Instant::now() + ZENOH_TIMEOUT;
    while !peer.zenoh.matched() {
        if std::time::Instant::now() > until {
            bail!(
                "the benchmark's zenoh subscriber was not seen within 10 s ({})",
                args.zenoh
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "ready {grant}")?;
    out.flush()?;
    for line in std::io::stdin().lock().lines() {
        let line = line.context("reading the control line")?;
        let command = Command::parse(&line).map_err(|e| anyhow!(e))?;
        let result = match command {
            Command::Quit => return Ok(()),
            Command::MsgPoll { n } => peer.echo_polling(n),
            Command::MsgWake { n } => peer.echo_waking(&waitset, n),
            Command::MsgUds { n } => peer.echo_socket(n),
            Command::MsgZenoh { n } => peer.echo_zenoh(n),
            Command::FrameLoan { len, n } => peer.ack_loans(len, n),
            Command::FrameUds { len, n } => peer.ack_socket_frames(len, n),
            Command::RawWake { n } => {
                peer.echo_raw(n, false);
                Ok(())
            }
            Command::RawPoll { n } => {
                peer.echo_raw(n, true);
                Ok(())
            }
            Command::Policy { priority } => {
                // A refusal is an answer, not a failure: the benchmark goes on without it.
                match switch_policy(args.cpu, priority) {
                    Ok(()) => writeln!(out, "done")?,
                    Err(e) => writeln!(out, "refused {e:#}")?,
                }
                out.flush()?;
                continue;
            }
        };
        match result {
            Ok(()) => writeln!(out, "done")?,
            Err(e) => {
                writeln!(out, "error {e:#}")?;
                out.flush()?;
                return Err(e);
            }
        }
        out.flush()?;
    }
    Ok(())
}

/// Echoes `n` pings over a byte link that is not iceoryx2 (`how` it is named in errors): each
/// passes the same input checks as an iceoryx2 ping, and its echo gets the same stamping and CRC
/// seal as the iceoryx2 echo.
fn echo_bytes(
    check: &mut InputCheck,
    how: &str,
    n: u64,
    mut receive: impl FnMut(&mut [u8]) -> Result<()>,
    mut send: impl FnMut(&[u8]) -> Result<()>,
) -> Result<()> {
    let mut bytes = [0u8; SAMPLE_BYTES];
    for _ in 0..n {
        receive(&mut bytes)?;
        let received_ns = monotonic_ns();
        let msg: TactileSample = bytemuck::pod_read_unaligned(&bytes);
        if check.check(&msg, received_ns).is_err() {
            bail!("a ping {how} failed its checks: {:?}", check.counts());
        }
        let mut echo = msg;
        echo.stamp = Stamp::captured_at(received_ns);
        echo.stamp.seq = msg.stamp.seq;
        echo.stamp.publish_ns = monotonic_ns();
        shm_types::Sealed::seal(&mut echo);
        send(bytemuck::bytes_of(&echo))?;
    }
    Ok(())
}

/// The peer's half of a policy switch ([`Command::Policy`]): granted, or an error naming why.
fn switch_policy(cpu: Option<usize>, priority: u32) -> Result<()> {
    let grant = rt::apply(
        RtRequest {
            cpu,
            priority: (priority > 0).then_some(priority as i32),
            ..RtRequest::default()
        },
        false,
    )?;
    let want = if priority > 0 {
        "SCHED_FIFO"
    } else {
        "SCHED_OTHER"
    };
    if grant.policy != want || (priority > 0 && grant.priority != priority as i32) {
        bail!(
            "{want} {priority} not granted ({} {}): {}",
            grant.policy,
            grant.priority,
            grant.refused.join("; ")
        );
    }
    Ok(())
}

impl Peer<'_> {
    fn echo(&mut self, mut msg: TactileSample, received_ns: u64) -> Result<()> {
        msg.stamp = Stamp::captured_at(received_ns);
        self.pong.send(msg)?;
        Ok(())
    }

    fn echo_polling(&mut self, n: u64) -> Result<()> {
        self.ping.clear_wakeups();
        for _ in 0..n {
            let (msg, received_ns) = spin_receive(self.ping)?;
            // Drain the wake-up before answering, so the next ping finds the peer spinning.
            self.ping.clear_wakeups();
            self.echo(msg, received_ns)?;
        }
        Ok(())
    }

    fn echo_waking(&mut self, waitset: &WaitSet<Ipc>, n: u64) -> Result<()> {
        self.ping.clear_wakeups();
        for _ in 0..n {
            let (msg, received_ns) = wait_receive(waitset, self.ping)?;
            self.echo(msg, received_ns)?;
        }
        Ok(())
    }

    /// Echoes `n` pings on the raw page with the time each arrived: waking the main process
    /// with a futex, or leaving it to spin.
    fn echo_raw(&mut self, n: u64, spin: bool) {
        for _ in 0..n {
            let (seq, _) = self.raw.ping().receive(self.raw_last, spin);
            let received_ns = monotonic_ns();
            self.raw_last = seq;
            self.raw.pong().send(seq, received_ns, !spin);
        }
    }

    fn echo_socket(&mut self, n: u64) -> Result<()> {
        self.uds.set_nonblocking(false)?;
        let uds = &self.uds;
        echo_bytes(
            &mut self.uds_check,
            "on the Unix socket",
            n,
            |bytes| {
                (&mut &*uds)
                    .read_exact(bytes)
                    .context("reading a ping from the Unix socket")
            },
            |echo| {
                (&mut &*uds)
                    .write_all(echo)
                    .context("writing an echo to the Unix socket")
            },
        )
    }

    fn echo_zenoh(&mut self, n: u64) -> Result<()> {
        let zenoh = &self.zenoh;
        echo_bytes(
            &mut self.zenoh_check,
            "over zenoh",
            n,
            |bytes| zenoh.receive(bytes, ZENOH_TIMEOUT),
            |echo| zenoh.send(echo),
        )
    }

    fn ack(&mut self, received_ns: u64, intact: bool) -> Result<()> {
        let mut ack = TactileSample::zeroed();
        ack.stamp = Stamp::captured_at(received_ns);
        ack.board_seq = u32::from(intact);
        self.pong.send(ack)?;
        Ok(())
    }

    fn ack_loans(&mut self, len: usize, n: u64) -> Result<()> {
        self.frames.clear_wakeups();
        for _ in 0..n {
            let start = monotonic_ns();
            let mut spins = 0u32;
            let (received_ns, intact) = loop {
                if let Some(frame) = self.frames.latest(monotonic_ns())? {
                    let received_ns = monotonic_ns();
                    let intact =
                        frame_intact(frame.payload(), len, frame.user_header().frame_index);
                    break (received_ns, intact);
                }
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(16_384) && monotonic_ns() - start > crate::link::WATCHDOG_NS
                {
                    bail!("no frame within 10 s");
                }
                core::hint::spin_loop();
            };
            self.frames.clear_wakeups();
            self.ack(received_ns, intact)?;
        }
        Ok(())
    }

    fn ack_socket_frames(&mut self, len: usize, n: u64) -> Result<()> {
        self.uds.set_nonblocking(true)?;
        let result = (|| {
            for _ in 0..n {
                spin_read_exact(&mut self.uds, &mut self.buffer[..HEADER_BYTES + len])?;
                let received_ns = monotonic_ns();
                let header: FrameHeader =
                    bytemuck::pod_read_unaligned(&self.buffer[..HEADER_BYTES]);
                let intact = frame_intact(
                    &self.buffer[HEADER_BYTES..HEADER_BYTES + len],
                    len,
                    header.frame_index,
                );
                self.ack(received_ns, intact)?;
            }
            Ok(())
        })();
        self.uds.set_nonblocking(false)?;
        result
    }
}
