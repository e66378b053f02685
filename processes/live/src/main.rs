//! `deftgrip-live`: wiring of the live view ([`live`]) to iceoryx2 and Foxglove's WebSocket
//! server. One read-only input per `[[process.input]]` entry, polled every `period_ms`; one
//! Foxglove channel per input, encoded with `recording::encode` as the recorder writes it; the
//! server stops when the loop ends (SIGTERM, SIGINT).

use std::collections::HashMap;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use iceoryx2::prelude::ZeroCopySend;
use live::{FrameFormat, LiveParams};
use recording::encode::{self, FrameScratch, ImageCodec, Recordable};
use recording::stats::TopicStats;
use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::process::ProcessCtx;
use runtime::{FrameInput, Input, InputCounts, RuntimeError, monotonic_ns};
use shm_types::service::{Payload, Topic};
use shm_types::{FrameHeader, ProcessState};

/// How long a stopping server may take to close its connections.
const STOP_GRACE: Duration = Duration::from_secs(1);
/// How often a port in use is tried again, nanoseconds.
const RETRY_BIND_NS: u64 = 2_000_000_000;

fn main() -> ExitCode {
    runtime::process::main("live", |ctx| run(&ctx))
}

/// One served topic: an input and its channel.
trait Tap {
    /// Takes up to `max` messages and hands those of a subscribed channel to the server;
    /// returns how many it took.
    fn drain(
        &mut self,
        max: usize,
        buf: &mut Vec<u8>,
        stats: &mut TopicStats,
    ) -> Result<usize, RuntimeError>;
    /// The input's counters (for the health report).
    fn counts(&self) -> InputCounts;
    /// Ends the tap's work (the loop has stopped) and completes its counters; returns what
    /// its summary line adds to them.
    fn finish(&mut self, _stats: &mut TopicStats) -> Option<String> {
        None
    }
}

/// Hands `buf` to every client subscribed to `channel`. This never waits: each client's queue
/// drops its oldest message when it is full.
fn send(channel: &RawChannel, buf: &[u8], received_ns: u64, stats: &mut TopicStats) {
    channel.log_with_meta(buf, PartialMetadata::with_log_time(received_ns));
    stats.written += 1;
    stats.bytes += buf.len() as u64;
}

struct MessageTap<T: Recordable + ZeroCopySend> {
    input: Input<T>,
    channel: Arc<RawChannel>,
}

impl<T: Recordable + ZeroCopySend> Tap for MessageTap<T> {
    fn drain(
        &mut self,
        max: usize,
        buf: &mut Vec<u8>,
        stats: &mut TopicStats,
    ) -> Result<usize, RuntimeError> {
        self.input.clear_wakeups();
        let mut n = 0;
        while n < max {
            let now = monotonic_ns();
            let Some(msg) = self.input.receive(now)? else {
                break;
            };
            // Read after the message arrived: one published after `now` still comes later.
            let received_ns = monotonic_ns();
            n += 1;
            stats.received(msg.stamp());
            // Encoded only while some client is subscribed to the channel.
            if self.channel.has_sinks() {
                encode::encode(&msg, buf);
                send(&self.channel, buf, received_ns, stats);
            }
        }
        stats.rejected = self.input.counts().rejected_total();
        Ok(n)
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }
}

/// A frame waiting for the encoder thread.
struct Pending {
    header: FrameHeader,
    pixels: Vec<u8>,
    received_ns: u64,
}

/// What the loop and the encoder thread share: the one frame waiting, pixel buffers to reuse.
#[derive(Default)]
struct Slot {
    next: Option<Pending>,
    spare: Vec<Vec<u8>>,
    stop: bool,
}

/// What the encoder thread did.
#[derive(Debug, Default)]
struct EncoderCounts {
    sent: AtomicU64,
    bytes: AtomicU64,
    failed: AtomicU64,
}

/// Encodes frames on a thread of its own, so the loop only copies a frame's pixels out of
/// shared memory: a PNG of a 320×256 frame takes a few milliseconds, a JPEG about one.
struct FrameEncoder {
    shared: Arc<(Mutex<Slot>, Condvar)>,
    counts: Arc<EncoderCounts>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How the encoder thread encodes a frame.
#[derive(Debug, Clone, Copy)]
enum FrameCodec {
    Raw,
    Compressed(ImageCodec),
}

impl FrameCodec {
    fn of(params: &LiveParams) -> FrameCodec {
        match params.frames {
            FrameFormat::Raw => FrameCodec::Raw,
            FrameFormat::Jpeg => FrameCodec::Compressed(ImageCodec::Jpeg {
                quality: params.jpeg_quality,
            }),
            FrameFormat::Png => FrameCodec::Compressed(ImageCodec::Png {
                compression: params.png_compression,
            }),
        }
    }

    /// `raw`, `jpeg` or `png`.
    fn name(self) -> &'static str {
        match self {
            FrameCodec::Raw => "raw",
            FrameCodec::Compressed(c) => c.format(),
        }
    }

    /// The channel's schema name and schema.
    fn schema(self) -> (&'static str, Vec<u8>) {
        match self {
            FrameCodec::Raw => (encode::RAW_IMAGE, encode::raw_image_schema()),
            FrameCodec::Compressed(_) => {
                (encode::COMPRESSED_IMAGE, encode::compressed_image_schema())
            }
        }
    }
}

/// Locks the slot; a thread that panicked while holding it left nothing half-written in it
/// (every change is one assignment), so a poisoned lock is taken as it is.
fn lock(slot: &Mutex<Slot>) -> MutexGuard<'_, Slot> {
    slot.lock().unwrap_or_else(PoisonError::into_inner)
}

impl FrameEncoder {
    fn start(
        topic: &'static str,
        channel: Arc<RawChannel>,
        codec: FrameCodec,
    ) -> Result<FrameEncoder, RuntimeError> {
        let shared = Arc::new((Mutex::new(Slot::default()), Condvar::new()));
        let counts = Arc::new(EncoderCounts::default());
        let (s, c) = (shared.clone(), counts.clone());
        let thread = std::thread::Builder::new()
            .name("live-frames".into())
            .spawn(move || {
                let (slot, wake) = &*s;
                let mut scratch = FrameScratch::default();
                let mut out = Vec::with_capacity(1 << 20);
                loop {
                    let p = {
                        let mut g = lock(slot);
                        loop {
                            if g.stop {
                                return;
                            }
                            if let Some(p) = g.next.take() {
                                break p;
                            }
                            g = wake.wait(g).unwrap_or_else(PoisonError::into_inner);
                        }
                    };
                    let encoded = match codec {
                        FrameCodec::Raw => {
                            encode::encode_frame(&p.header, &p.pixels, &mut out);
                            Ok(())
                        }
                        FrameCodec::Compressed(codec) => encode::encode_compressed_frame(
                            &p.header,
                            &p.pixels,
                            codec,
                            &mut scratch,
                            &mut out,
                        )
                        .map(|_compressed_bytes| ()),
                    };
                    match encoded {
                        Ok(()) => {
                            channel
                                .log_with_meta(&out, PartialMetadata::with_log_time(p.received_ns));
                            c.sent.fetch_add(1, Ordering::Relaxed);
                            c.bytes.fetch_add(out.len() as u64, Ordering::Relaxed);
                        }
                        Err(e) => {
                            // The first failure is logged; the count is in the summary.
                            if c.failed.fetch_add(1, Ordering::Relaxed) == 0 {
                                tracing::warn!("{topic}: {e}; the frame is not sent");
                            }
                        }
                    }
                    let mut g = lock(slot);
                    if g.spare.len() < 2 {
                        g.spare.push(p.pixels);
                    }
                }
            })
            .map_err(|e| {
                RuntimeError::Process(format!("cannot start the frame encoder thread: {e}"))
            })?;
        Ok(FrameEncoder {
            shared,
            counts,
            thread: Some(thread),
        })
    }

    /// Hands a frame to the encoder thread; returns `true` when it replaced one still waiting.
    fn submit(&self, header: FrameHeader, pixels: &[u8], received_ns: u64) -> bool {
        let (slot, wake) = &*self.shared;
        let mut buf = lock(slot).spare.pop().unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(pixels);
        let replaced = {
            let mut g = lock(slot);
            let old = g.next.replace(Pending {
                header,
                pixels: buf,
                received_ns,
            });
            old.map(|old| g.spare.push(old.pixels)).is_some()
        };
        wake.notify_one();
        replaced
    }

    /// Stops the thread (after the frame it is encoding).
    fn stop(&mut self) {
        let (slot, wake) = &*self.shared;
        lock(slot).stop = true;
        wake.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FrameEncoder {
    fn drop(&mut self) {
        self.stop();
    }
}

struct FrameTap {
    input: FrameInput,
    channel: Arc<RawChannel>,
    encoder: FrameEncoder,
    every: u32,
    count: u64,
    /// Frames replaced by a newer one before the encoder thread took them.
    replaced: u64,
}

impl Tap for FrameTap {
    fn drain(
        &mut self,
        _max: usize,
        _buf: &mut Vec<u8>,
        stats: &mut TopicStats,
    ) -> Result<usize, RuntimeError> {
        self.input.clear_wakeups();
        let now = monotonic_ns();
        // Only the newest frame: older ones still queued are released unread and show up as
        // gaps in the sequence.
        let Some(frame) = self.input.latest(now)? else {
            return Ok(0);
        };
        let received_ns = monotonic_ns();
        let header = *frame.user_header();
        stats.received(&header.stamp);
        self.count += 1;
        if !self.channel.has_sinks() {
            return Ok(1);
        }
        if !(self.count - 1).is_multiple_of(u64::from(self.every)) {
            stats.decimated += 1;
            return Ok(1);
        }
        if self.encoder.submit(header, frame.payload(), received_ns) {
            self.replaced += 1;
        }
        Ok(1)
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }

    fn finish(&mut self, stats: &mut TopicStats) -> Option<String> {
        self.encoder.stop();
        let c = &self.encoder.counts;
        stats.written = c.sent.load(Ordering::Relaxed);
        stats.bytes = c.bytes.load(Ordering::Relaxed);
        Some(format!(
            ", replaced while the encoder was busy {}, not encoded {}",
            self.replaced,
            c.failed.load(Ordering::Relaxed)
        ))
    }
}

/// A Foxglove channel of JSON messages with a JSON schema, as the recorder's channels.
fn channel(
    ctx: &Arc<Context>,
    topic: &Topic,
    schema_name: &str,
    schema: Vec<u8>,
) -> Result<Arc<RawChannel>, RuntimeError> {
    ctx.channel_builder(topic.name)
        .message_encoding(encode::MESSAGE_ENCODING)
        .schema(Schema::new(schema_name, encode::SCHEMA_ENCODING, schema))
        .build_raw()
        .map_err(|e| RuntimeError::Process(format!("channel {}: {e}", topic.name)))
}

fn tap(
    ctx: &ProcessCtx,
    fg: &Arc<Context>,
    topic: Topic,
    params: &LiveParams,
) -> Result<Box<dyn Tap>, RuntimeError> {
    fn message<T: Recordable + ZeroCopySend>(
        ctx: &ProcessCtx,
        fg: &Arc<Context>,
        topic: Topic,
    ) -> Result<Box<dyn Tap>, RuntimeError> {
        // No max_age: the live view shows late messages too; it is in no control loop.
        Ok(Box::new(MessageTap::<T> {
            input: Input::new(&ctx.node, topic, None)?,
            channel: channel(fg, &topic, T::TYPE_NAME, encode::schema::<T>())?,
        }))
    }
    let type_name = match topic.payload {
        Payload::Frame => {
            let codec = FrameCodec::of(params);
            let (schema_name, schema) = codec.schema();
            let channel = channel(fg, &topic, schema_name, schema)?;
            return Ok(Box::new(FrameTap {
                input: FrameInput::new(&ctx.node, topic, None)?,
                encoder: FrameEncoder::start(topic.name, channel.clone(), codec)?,
                channel,
                every: params.frame_every,
                count: 0,
                replaced: 0,
            }));
        }
        Payload::Message(name) => name,
    };
    shm_types::with_message_type!(type_name, T => message::<T>(ctx, fg, topic),
    else Err(RuntimeError::Process(format!(
        "{}: process \"{}\": input {} carries {type_name}, which the live view cannot encode",
        ctx.graph.path.display(),
        ctx.spec.name,
        topic.name
    ))))
}

/// Logs what clients subscribe to.
struct Subscriptions;

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        tracing::info!("client {} subscribed to {}", client.id(), channel.topic());
    }

    fn on_unsubscribe(&self, client: Client, channel: ChannelView) {
        tracing::info!(
            "client {} unsubscribed from {}",
            client.id(),
            channel.topic()
        );
    }

    fn on_client_connect(&self) {
        tracing::info!("a client connected");
    }

    fn on_client_disconnect(&self) {
        tracing::info!("a client disconnected");
    }
}

/// The WebSocket server, once it has its port, and the runtime its connections run on.
struct Server {
    runtime: tokio::runtime::Runtime,
    handle: Option<WebSocketServerHandle>,
    fg: Arc<Context>,
    addr: SocketAddr,
    backlog: usize,
    name: String,
    info: HashMap<String, String>,
    /// What the process is called in messages: `<graph file>: process "<name>"`.
    who: String,
    topics: usize,
    /// How frames are sent, for the log: `jpeg, 1 in 1`.
    frames: String,
    next_try_ns: u64,
    warned: bool,
}

impl Server {
    /// A server of `fg`'s channels for `addr`, on a tokio runtime with one worker thread (the
    /// server's default runtime has one per CPU); [`Server::poll`] binds it.
    fn new(
        ctx: &ProcessCtx,
        fg: &Arc<Context>,
        addr: SocketAddr,
        params: &LiveParams,
        topics: usize,
    ) -> Result<Server, RuntimeError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("live-websocket")
            .enable_all()
            .build()
            .map_err(|e| RuntimeError::Process(format!("cannot start the tokio runtime: {e}")))?;
        let info = HashMap::from([
            ("graph".to_string(), ctx.graph.name.clone()),
            (
                "graph_file".to_string(),
                ctx.graph.path.display().to_string(),
            ),
            ("prefix".to_string(), ctx.graph.prefix.clone()),
            ("process".to_string(), ctx.spec.name.clone()),
            ("clock".to_string(), "CLOCK_MONOTONIC".to_string()),
        ]);
        Ok(Server {
            runtime,
            handle: None,
            fg: fg.clone(),
            addr,
            backlog: params.backlog,
            name: format!("deftgrip {}", ctx.graph.name),
            info,
            who: format!(
                "{}: process \"{}\"",
                ctx.graph.path.display(),
                ctx.spec.name
            ),
            topics,
            frames: format!(
                "{}, 1 in {}",
                FrameCodec::of(params).name(),
                params.frame_every
            ),
            next_try_ns: 0,
            warned: false,
        })
    }

    /// `true` once the server listens.
    fn serving(&self) -> bool {
        self.handle.is_some()
    }

    /// Binds the server if it does not listen yet and it is time to try. A port in use
    /// (another graph's live view, a Foxglove bridge) is tried again every
    /// [`RETRY_BIND_NS`], with one warning; any other failure (an address this machine does
    /// not have, a privileged port) is an error.
    fn poll(&mut self, now_ns: u64) -> Result<(), RuntimeError> {
        if self.handle.is_some() || now_ns < self.next_try_ns {
            return Ok(());
        }
        let host = match self.addr {
            SocketAddr::V4(a) => a.ip().to_string(),
            SocketAddr::V6(a) => format!("[{}]", a.ip()),
        };
        let server = self
            .fg
            .websocket_server()
            .name(self.name.clone())
            .bind(host, self.addr.port())
            .message_backlog_size(self.backlog)
            .server_info(self.info.clone())
            .listener(Arc::new(Subscriptions));
        match self.runtime.block_on(server.start()) {
            Ok(handle) => {
                let local = SocketAddr::new(self.addr.ip(), handle.port());
                tracing::info!(
                    "serving {} topics on ws://{local} (frames: {}; Foxglove: Open connection → Foxglove WebSocket)",
                    self.topics,
                    self.frames
                );
                self.handle = Some(handle);
                Ok(())
            }
            Err(foxglove::FoxgloveError::Bind(e)) if e.kind() == std::io::ErrorKind::AddrInUse => {
                if !self.warned {
                    self.warned = true;
                    tracing::warn!(
                        "{}: {} (params.bind) is in use, by another graph's live view or a Foxglove bridge; trying again every {} s (use another port, or 0 for a free one)",
                        self.who,
                        self.addr,
                        RETRY_BIND_NS / 1_000_000_000
                    );
                }
                self.next_try_ns = now_ns + RETRY_BIND_NS;
                Ok(())
            }
            Err(e) => Err(RuntimeError::Process(format!(
                "{}: cannot serve on {} (params.bind): {e}; use an address of this machine, e.g. \"{}\"",
                self.who,
                self.addr,
                live::DEFAULT_BIND
            ))),
        }
    }

    /// Closes every connection (at most [`STOP_GRACE`]) and stops the runtime.
    fn stop(self) {
        if let Some(handle) = self.handle {
            let closing = handle.stop();
            let (done, wait) = std::sync::mpsc::channel();
            std::thread::spawn(move || {
                closing.wait_blocking();
                let _ = done.send(());
            });
            if wait.recv_timeout(STOP_GRACE).is_err() {
                tracing::warn!(
                    "the WebSocket server did not close its connections within {STOP_GRACE:?}; they are dropped"
                );
            }
        }
        self.runtime.shutdown_timeout(STOP_GRACE);
    }
}

fn run(ctx: &ProcessCtx) -> Result<(), RuntimeError> {
    let cfg_err = |what: String| {
        RuntimeError::Process(format!(
            "{}: process \"{}\": {what}",
            ctx.graph.path.display(),
            ctx.spec.name
        ))
    };
    let params: LiveParams = ctx.checked_params()?;
    if ctx.spec.inputs.is_empty() {
        return Err(cfg_err(
            "the live view has no [[process.input]]; list every topic to serve".into(),
        ));
    }
    let addr = params
        .addr()
        .map_err(|e| cfg_err(format!("params.bind: {e}")))?;
    if !addr.ip().is_loopback() {
        tracing::warn!(
            process = %ctx.spec.name,
            "serving on {addr}, not a loopback address: whoever reaches it sees the graph's data, without authentication"
        );
    }
    if ctx.spec.priority.is_some() || ctx.spec.cpu.is_some() {
        tracing::warn!(
            process = %ctx.spec.name,
            "the live view is meant to run SCHED_OTHER and unpinned, below every process of the graph; its entry asks for a priority or a CPU"
        );
    }

    let fg = Context::new();
    let mut taps: Vec<Box<dyn Tap>> = Vec::with_capacity(ctx.spec.inputs.len());
    let mut stats = Vec::with_capacity(ctx.spec.inputs.len());
    for input in &ctx.spec.inputs {
        taps.push(tap(ctx, &fg, input.topic, &params)?);
        stats.push(TopicStats::new(input.topic.name));
    }
    let mut server = Server::new(ctx, &fg, addr, &params, taps.len())?;
    server.poll(monotonic_ns())?;

    let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
    let mut lstats_all = loop_stats();
    // No deadline, as the recorder: a long cycle (a large frame to encode) loses nothing while
    // it stays under the queue depth. The health report carries the loop count without misses.
    let mut reported = loop_stats();
    let mut failure: Option<RuntimeError> = None;
    let mut buf = Vec::with_capacity(1 << 20);
    let mut counts = Vec::with_capacity(taps.len());
    let mut capped_cycles = 0u64;
    let mut max_cycle_us = 0u64;
    let started_ns = monotonic_ns();

    let exit = run_periodic(
        Duration::from_millis(params.period_ms),
        None,
        &[],
        &mut lstats_all,
        |tick, lstats| {
            let start = monotonic_ns();
            let mut result = Ok(());
            for (t, s) in taps.iter_mut().zip(stats.iter_mut()) {
                match t.drain(params.max_per_cycle, &mut buf, s) {
                    Ok(n) if n >= params.max_per_cycle => capped_cycles += 1,
                    Ok(_) => {}
                    Err(e) => {
                        result = Err(e);
                        break;
                    }
                }
            }
            max_cycle_us = max_cycle_us.max((monotonic_ns() - start) / 1000);
            counts.clear();
            counts.extend(taps.iter().map(|t| t.counts()));
            if result.is_ok() {
                result = server.poll(tick.now_ns);
            }
            if result.is_ok() {
                reported.loop_count = lstats.loop_count;
                // Degraded while another program holds the port: the graph runs, nobody sees it.
                let state = if server.serving() {
                    ProcessState::Running
                } else {
                    ProcessState::Degraded
                };
                result = liveness.tick(tick.now_ns, state, &reported, &counts);
            }
            match result {
                Ok(()) => Flow::Continue,
                Err(e) => {
                    failure = Some(e);
                    Flow::Stop
                }
            }
        },
    );
    let notes: Vec<Option<String>> = taps
        .iter_mut()
        .zip(stats.iter_mut())
        .map(|(t, s)| t.finish(s))
        .collect();
    server.stop();
    let elapsed_s = (monotonic_ns() - started_ns) as f64 / 1e9;
    let sent: u64 = stats.iter().map(|t| t.written).sum();
    let bytes: u64 = stats.iter().map(|t| t.bytes).sum();
    tracing::info!(
        process = %ctx.spec.name,
        "stopped ({exit:?}): {sent} messages sent to subscribed clients, {:.1} MB in {elapsed_s:.1} s, {capped_cycles} capped cycles, longest cycle {max_cycle_us} µs",
        bytes as f64 / 1e6,
    );
    for (t, note) in stats.iter().zip(&notes) {
        tracing::info!(
            "  {}: received {}, sent {}, lost {}, refused {}, decimated {}{}",
            t.topic,
            t.received,
            t.written,
            t.gaps,
            t.rejected,
            t.decimated,
            note.as_deref().unwrap_or("")
        );
    }
    if let Some(e) = failure {
        return Err(e);
    }
    exit?;
    Ok(())
}
