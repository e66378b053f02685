//! `deftgrip-recorder`: wiring of the recorder ([`recorder`]) to iceoryx2 and the file system.
//! One read-only input per `[[process.input]]` entry, polled every `period_ms`; compressed
//! frames are encoded on a thread of their own ([`Encoder`]); the files are closed when the
//! loop ends (SIGTERM, SIGINT).
//!
//! A file that cannot be written (a full disk, a folder gone) stops the recording, not the
//! process: the recorder says so once in its log, reports `Faulted` in its heartbeat from
//! then on (the supervisor logs a device fault and goes on without it: the recorder is never
//! critical), stops reading its inputs (iceoryx2 overwrites what it leaves, publishers never
//! wait for it) and keeps its heartbeat going, so nothing restarts it into the same full disk.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use recorder::violations::{self, Subjects, ViolationCount, ViolationCounts};
use recorder::{FrameStore, RUN_DIR_ENV, RecorderParams};
use recording::encode::{self, FrameScratch, ImageCodec, Recordable};
use recording::stats::{EncodeStats, SessionStats, TopicStats};
use recording::writer::{ChannelDef, Recording, WriterOptions};
use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::process::ProcessCtx;
use runtime::{FrameInput, Input, InputCounts, RuntimeError, monotonic_ns};
use shm_types::service::{Payload, Topic};
use shm_types::{BudgetViolation, FrameHeader, Message, ProcessState};

/// How often the `recorder/stats` channel gets a report.
const STATS_NS: u64 = 1_000_000_000;
/// Frames handed to the encoder thread and not yet written, at most (at 30 fps, a quarter of a
/// second); a frame that finds them all in flight is left out and counted (`behind`).
const ENCODE_QUEUE: usize = 8;
/// The stats channel's topic in the files.
const STATS_TOPIC: &str = "recorder/stats";

fn main() -> ExitCode {
    runtime::process::main("recorder", |ctx| run(&ctx))
}

/// Where a drained message goes: the session and a reusable encode buffer.
struct Sink<'a> {
    recording: &'a mut Recording,
    buf: Vec<u8>,
    /// An input that could not be read: the process's failure.
    failure: Option<RuntimeError>,
    /// A write the file system refused: the recording's end.
    disk: Option<String>,
}

impl Sink<'_> {
    /// Writes the encode buffer.
    fn write(&mut self, channel: usize, seq: u64, log_ns: u64, publish_ns: u64) {
        let buf = std::mem::take(&mut self.buf);
        self.write_bytes(channel, seq, log_ns, publish_ns, &buf);
        self.buf = buf;
    }

    /// Writes `data`.
    fn write_bytes(&mut self, channel: usize, seq: u64, log_ns: u64, publish_ns: u64, data: &[u8]) {
        if self.disk.is_some() {
            return;
        }
        if let Err(e) = self.recording.write(channel, seq, log_ns, publish_ns, data) {
            self.disk = Some(recorder::error_chain(&e));
        }
    }
}

/// One recorded topic.
trait Tap {
    /// Takes up to `max` messages; returns how many it took.
    fn drain(&mut self, max: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) -> usize;
    /// Writes what it still holds (frames being compressed, violations being counted); called
    /// once, when the loop has ended.
    fn finish(&mut self, _sink: &mut Sink<'_>, _stats: &mut TopicStats) {}
    /// Puts its own counters into the session's report.
    fn report(&self, _session: &mut SessionStats) {}
    /// The input's counters (for the health report).
    fn counts(&self) -> InputCounts;
    /// Its channel in the files.
    fn channel(&self) -> ChannelDef;
}

struct MessageTap<T: Recordable + iceoryx2::prelude::ZeroCopySend> {
    input: Input<T>,
    channel: usize,
}

impl<T: Recordable + iceoryx2::prelude::ZeroCopySend> Tap for MessageTap<T> {
    fn drain(&mut self, max: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) -> usize {
        self.input.clear_wakeups();
        let mut n = 0;
        while n < max {
            let now = monotonic_ns();
            let msg = match self.input.receive(now) {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(e) => {
                    sink.failure.get_or_insert(e.into());
                    break;
                }
            };
            // Read after the message arrived: one published after `now` still comes later.
            let received_ns = monotonic_ns();
            n += 1;
            let stamp = *msg.stamp();
            stats.received(&stamp);
            encode::encode(&msg, &mut sink.buf);
            sink.write(self.channel, stamp.seq, received_ns, stamp.publish_ns);
            stats.written += 1;
            stats.bytes += sink.buf.len() as u64;
        }
        stats.rejected = self.input.counts().rejected_total();
        n
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }

    fn channel(&self) -> ChannelDef {
        ChannelDef {
            topic: self.input.topic().name.to_string(),
            schema_name: T::TYPE_NAME.to_string(),
            schema: encode::schema::<T>(),
        }
    }
}

/// A frame to compress, and the buffers it comes back in.
struct Job {
    header: FrameHeader,
    log_ns: u64,
    pixels: Vec<u8>,
    json: Vec<u8>,
}

/// A compressed frame: its JSON message (or why OpenCV refused it) and the encode time.
struct Done {
    job: Job,
    result: Result<usize, String>,
    encode_us: u64,
}

/// The encoder thread: compresses the frames it is handed, in order, into
/// `foxglove.CompressedImage` JSON messages, so that the loop that drains the subscribers only
/// copies a frame out of shared memory (about 0.25 MB at 320×256) and never waits for a codec.
/// Its buffers go back and forth with the frames: once it has `ENCODE_QUEUE` of them, it
/// allocates nothing more.
struct Encoder {
    jobs: Option<mpsc::SyncSender<Job>>,
    done: mpsc::Receiver<Done>,
    thread: Option<std::thread::JoinHandle<()>>,
    in_flight: usize,
    spare: Vec<(Vec<u8>, Vec<u8>)>,
    stats: EncodeStats,
    warned: bool,
}

impl Encoder {
    fn start(codec: ImageCodec) -> Result<Encoder, RuntimeError> {
        let (jobs, inbox) = mpsc::sync_channel::<Job>(ENCODE_QUEUE);
        let (outbox, done) = mpsc::channel::<Done>();
        let thread = std::thread::Builder::new()
            .name("frame-encoder".into())
            .spawn(move || {
                let mut scratch = FrameScratch::default();
                for mut job in inbox {
                    let t = Instant::now();
                    let result = encode::encode_compressed_frame(
                        &job.header,
                        &job.pixels,
                        codec,
                        &mut scratch,
                        &mut job.json,
                    )
                    .map_err(|e| e.to_string());
                    let encode_us = t.elapsed().as_micros() as u64;
                    if outbox
                        .send(Done {
                            job,
                            result,
                            encode_us,
                        })
                        .is_err()
                    {
                        break;
                    }
                }
            })
            .map_err(|e| RuntimeError::Process(format!("cannot start the frame encoder: {e}")))?;
        Ok(Encoder {
            jobs: Some(jobs),
            done,
            thread: Some(thread),
            in_flight: 0,
            spare: Vec::with_capacity(ENCODE_QUEUE),
            stats: EncodeStats::new(codec.format()),
            warned: false,
        })
    }

    /// Hands a frame over; `false` (and counted) when `ENCODE_QUEUE` frames are in flight.
    fn submit(&mut self, header: FrameHeader, pixels: &[u8], log_ns: u64) -> bool {
        let Some(jobs) = &self.jobs else {
            return false;
        };
        if self.in_flight >= ENCODE_QUEUE {
            self.stats.behind += 1;
            return false;
        }
        let (mut buf, json) = self.spare.pop().unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(pixels);
        let job = Job {
            header,
            log_ns,
            pixels: buf,
            json,
        };
        // Never blocks: the channel holds ENCODE_QUEUE jobs and fewer are in flight.
        if jobs.try_send(job).is_err() {
            self.stats.behind += 1;
            return false;
        }
        self.in_flight += 1;
        true
    }

    fn take(&mut self, d: Done, channel: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) {
        self.in_flight -= 1;
        match d.result {
            Ok(image_bytes) => {
                let h = &d.job.header;
                sink.write_bytes(
                    channel,
                    h.stamp.seq,
                    d.job.log_ns,
                    h.stamp.publish_ns,
                    &d.job.json,
                );
                stats.written += 1;
                stats.bytes += d.job.json.len() as u64;
                self.stats.record(d.encode_us, image_bytes);
            }
            Err(e) => {
                self.stats.failed += 1;
                if !self.warned {
                    self.warned = true;
                    tracing::warn!("a frame could not be compressed (not written): {e}");
                }
            }
        }
        self.spare.push((d.job.pixels, d.job.json));
    }

    /// Writes every frame compressed so far.
    fn collect(&mut self, channel: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) {
        while let Ok(d) = self.done.try_recv() {
            self.take(d, channel, sink, stats);
        }
    }

    /// Waits for the frames still in flight, writes them and ends the thread.
    fn finish(&mut self, channel: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) {
        self.jobs = None;
        while self.in_flight > 0 {
            match self.done.recv() {
                Ok(d) => self.take(d, channel, sink, stats),
                Err(_) => break,
            }
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct FrameTap {
    input: FrameInput,
    topic: Topic,
    channel: usize,
    every: u32,
    count: u64,
    store: FrameStore,
    encoder: Option<Encoder>,
}

impl Tap for FrameTap {
    fn drain(&mut self, _max: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) -> usize {
        if let Some(enc) = &mut self.encoder {
            enc.collect(self.channel, sink, stats);
        }
        self.input.clear_wakeups();
        let now = monotonic_ns();
        // Only the newest frame: older ones still queued are released unread and show up as
        // gaps in the sequence.
        let frame = match self.input.latest(now) {
            Ok(Some(f)) => f,
            Ok(None) => return 0,
            Err(e) => {
                sink.failure.get_or_insert(e.into());
                return 0;
            }
        };
        let received_ns = monotonic_ns();
        let header = *frame.user_header();
        stats.received(&header.stamp);
        self.count += 1;
        if !(self.count - 1).is_multiple_of(u64::from(self.every)) {
            stats.decimated += 1;
            return 1;
        }
        match &mut self.encoder {
            Some(enc) => {
                enc.submit(header, frame.payload(), received_ns);
                drop(frame);
            }
            None => {
                encode::encode_frame(&header, frame.payload(), &mut sink.buf);
                drop(frame);
                sink.write(
                    self.channel,
                    header.stamp.seq,
                    received_ns,
                    header.stamp.publish_ns,
                );
                stats.written += 1;
                stats.bytes += sink.buf.len() as u64;
            }
        }
        1
    }

    fn finish(&mut self, sink: &mut Sink<'_>, stats: &mut TopicStats) {
        if let Some(enc) = &mut self.encoder {
            enc.finish(self.channel, sink, stats);
        }
    }

    fn report(&self, session: &mut SessionStats) {
        if let Some(enc) = &self.encoder {
            session.frame_encoding = Some(enc.stats.summary());
        }
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }

    fn channel(&self) -> ChannelDef {
        let (schema_name, schema) = match self.store {
            FrameStore::Raw => (encode::RAW_IMAGE, encode::raw_image_schema()),
            FrameStore::Compressed(_) => {
                (encode::COMPRESSED_IMAGE, encode::compressed_image_schema())
            }
        };
        ChannelDef {
            topic: self.topic.name.to_string(),
            schema_name: schema_name.to_string(),
            schema,
        }
    }
}

/// The supervisor's budget violations, counted per interval and per (kind, subject)
/// ([`recorder::violations`]).
struct ViolationTap {
    input: Input<BudgetViolation>,
    channel: usize,
    counts: ViolationCounts,
    subjects: Subjects,
    out: Vec<ViolationCount>,
}

impl ViolationTap {
    fn write(&mut self, now: u64, sink: &mut Sink<'_>, stats: &mut TopicStats) {
        self.out.clear();
        self.counts.take(now, &mut self.out);
        for c in &self.out {
            ViolationCounts::encode(c, &mut sink.buf);
            sink.write(self.channel, stats.written + 1, now, c.last_publish_ns);
            stats.written += 1;
            stats.bytes += sink.buf.len() as u64;
        }
    }
}

impl Tap for ViolationTap {
    fn drain(&mut self, max: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) -> usize {
        self.input.clear_wakeups();
        let mut n = 0;
        let mut now = monotonic_ns();
        while n < max {
            now = monotonic_ns();
            let v = match self.input.receive(now) {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(e) => {
                    sink.failure.get_or_insert(e.into());
                    break;
                }
            };
            n += 1;
            stats.received(&v.stamp);
            self.counts.add(&v, &self.subjects);
        }
        stats.rejected = self.input.counts().rejected_total();
        if self.counts.due(now) {
            self.write(now, sink, stats);
        }
        n
    }

    fn finish(&mut self, sink: &mut Sink<'_>, stats: &mut TopicStats) {
        self.write(monotonic_ns(), sink, stats);
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }

    fn channel(&self) -> ChannelDef {
        ChannelDef {
            topic: self.input.topic().name.to_string(),
            schema_name: violations::SCHEMA_NAME.to_string(),
            schema: ViolationCounts::schema(),
        }
    }
}

fn tap(
    ctx: &ProcessCtx,
    topic: Topic,
    channel: usize,
    params: &RecorderParams,
) -> Result<Box<dyn Tap>, RuntimeError> {
    fn message<T: Recordable + iceoryx2::prelude::ZeroCopySend>(
        ctx: &ProcessCtx,
        topic: Topic,
        channel: usize,
    ) -> Result<Box<dyn Tap>, RuntimeError> {
        // No max_age: the recorder keeps late messages too; it is not in any control loop.
        Ok(Box::new(MessageTap::<T> {
            input: Input::new(&ctx.node, topic, None)?,
            channel,
        }))
    }
    let type_name = match topic.payload {
        Payload::Frame => {
            let store = params.frame_store();
            return Ok(Box::new(FrameTap {
                input: FrameInput::new(&ctx.node, topic, None)?,
                topic,
                channel,
                every: params.frame_every,
                count: 0,
                store,
                encoder: match store {
                    FrameStore::Raw => None,
                    FrameStore::Compressed(codec) => Some(Encoder::start(codec)?),
                },
            }));
        }
        Payload::Message(name) => name,
    };
    if type_name == BudgetViolation::TYPE_NAME && params.count_violations() {
        return Ok(Box::new(ViolationTap {
            input: Input::new(&ctx.node, topic, None)?,
            channel,
            counts: ViolationCounts::new(params.violation_interval_ms * 1_000_000, monotonic_ns()),
            subjects: Subjects::of(&ctx.graph),
            out: Vec::new(),
        }));
    }
    shm_types::with_message_type!(type_name, T => message::<T>(ctx, topic, channel),
    else Err(RuntimeError::Process(format!(
        "{}: process \"{}\": input {} carries {type_name}, which the recorder cannot write",
        ctx.graph.path.display(),
        ctx.spec.name,
        topic.name
    ))))
}

fn stats_schema() -> Vec<u8> {
    let example = SessionStats {
        topics: vec![TopicStats {
            publishers: vec![recording::stats::PublisherCount {
                source: 0,
                epoch: 0,
                first_seq: 0,
                last_seq: 0,
                received: 0,
                gaps: 0,
            }],
            ..TopicStats::new("")
        }],
        ..SessionStats::default()
    };
    let mut s = encode::infer_schema(&serde_json::to_value(&example).unwrap_or_default());
    if let serde_json::Value::Object(m) = &mut s {
        m.insert("title".into(), "deftgrip.RecorderStats.v1".into());
    }
    serde_json::to_vec(&s).unwrap_or_default()
}

fn run(ctx: &ProcessCtx) -> Result<(), RuntimeError> {
    let cfg_err = |what: String| {
        RuntimeError::Process(format!(
            "{}: process \"{}\": {what}",
            ctx.graph.path.display(),
            ctx.spec.name
        ))
    };
    let params: RecorderParams = ctx.checked_params()?;
    if ctx.spec.inputs.is_empty() {
        return Err(cfg_err(
            "the recorder has no [[process.input]]; list every topic to record".into(),
        ));
    }
    let run_dir = std::env::var_os(RUN_DIR_ENV).map(std::path::PathBuf::from);
    let dir = params.folder(run_dir).ok_or_else(|| {
        cfg_err(format!(
            "no folder for the recordings: set params.dir, or run it under the supervisor, which sets {RUN_DIR_ENV}"
        ))
    })?;

    let mut taps: Vec<Box<dyn Tap>> = Vec::with_capacity(ctx.spec.inputs.len());
    let mut topic_stats = Vec::with_capacity(ctx.spec.inputs.len());
    for (i, input) in ctx.spec.inputs.iter().enumerate() {
        taps.push(tap(ctx, input.topic, i, &params)?);
        topic_stats.push(TopicStats::new(input.topic.name));
    }
    let mut channels: Vec<ChannelDef> = taps.iter().map(|t| t.channel()).collect();
    let stats_channel = channels.len();
    channels.push(ChannelDef {
        topic: STATS_TOPIC.into(),
        schema_name: "deftgrip.RecorderStats.v1".into(),
        schema: stats_schema(),
    });

    let mut session = BTreeMap::new();
    session.insert("graph".into(), ctx.graph.name.clone());
    session.insert("graph_file".into(), ctx.graph.path.display().to_string());
    session.insert("prefix".into(), ctx.graph.prefix.clone());
    session.insert("recorder".into(), ctx.spec.name.clone());
    session.insert("pid".into(), std::process::id().to_string());
    session.insert(
        "topics".into(),
        ctx.spec
            .inputs
            .iter()
            .map(|i| i.topic.name)
            .collect::<Vec<_>>()
            .join(","),
    );
    session.insert("frame_every".into(), params.frame_every.to_string());
    session.insert("frames".into(), params.frame_store().name().to_string());
    if let FrameStore::Compressed(ImageCodec::Jpeg { quality }) = params.frame_store() {
        session.insert("jpeg_quality".into(), quality.to_string());
    }
    session.insert("violations".into(), params.violations.clone());
    session.insert("clock".into(), "CLOCK_MONOTONIC".into());
    let graph_text = std::fs::read(&ctx.graph.path).unwrap_or_default();
    let options = WriterOptions {
        dir: dir.clone(),
        name: params.name.clone().unwrap_or_else(|| ctx.spec.name.clone()),
        chunk_bytes: params.chunk_kb * 1024,
        zstd: params.compression == "zstd",
        max_bytes: (params.max_size_mb * 1e6) as u64,
        max_duration_ns: (params.max_duration_s * 1e9) as u64,
    };
    let mut recording = Recording::new(options, channels, session, graph_text);
    // Why the recording stopped, once it has.
    let mut stopped: Option<String> = None;
    match recording.open(monotonic_ns()) {
        Ok(first) => tracing::info!(
            process = %ctx.spec.name,
            "recording {} topics to {} (frames: 1 in {}, as {}; violations: {})",
            taps.len(),
            first.display(),
            params.frame_every,
            params.frame_store().name(),
            params.violations
        ),
        Err(e) => {
            let why = recorder::error_chain(&e);
            tracing::error!(
                process = %ctx.spec.name,
                "{}",
                recorder::stopped_message(&why, 0)
            );
            stopped = Some(why);
        }
    }

    let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
    let mut loop_stats = loop_stats();
    // The recorder has no deadline: a long cycle (a frame, a chunk to compress, a file to
    // close) loses nothing while it stays under the queue depth, and its duration is in
    // recorder/stats. The health report carries its loop count (liveness) without misses.
    let mut reported = runtime::cycle::loop_stats();
    let mut session_stats = SessionStats {
        files: 1,
        topics: topic_stats,
        ..SessionStats::default()
    };
    let started_ns = monotonic_ns();
    let mut next_flush = started_ns + params.flush_ms * 1_000_000;
    let mut next_stats = started_ns + STATS_NS;
    let mut failure: Option<RuntimeError> = None;
    let mut sink_buf = Vec::with_capacity(1 << 20);
    let mut counts = Vec::with_capacity(taps.len());

    let write_stats = |recording: &mut Recording,
                       taps: &[Box<dyn Tap>],
                       stats: &mut SessionStats,
                       buf: &mut Vec<u8>,
                       now: u64|
     -> Result<(), String> {
        for t in taps {
            t.report(stats);
        }
        stats.now_ns = now;
        stats.file_index = recording.file_index();
        stats.file_messages = recording.file_messages();
        buf.clear();
        serde_json::to_writer(&mut *buf, stats).map_err(|e| format!("stats: {e}"))?;
        recording
            .write(stats_channel, stats.cycles, now, now, buf)
            .map_err(|e| recorder::error_chain(&e))
    };

    let exit = run_periodic(
        Duration::from_millis(params.period_ms),
        None,
        &[],
        &mut loop_stats,
        |tick, lstats| {
            let start = monotonic_ns();
            // A stopped recording reads nothing: its inputs' queues overwrite their oldest.
            let mut disk: Option<String> = None;
            let mut result = Ok(());
            if stopped.is_none() {
                let mut sink = Sink {
                    recording: &mut recording,
                    buf: std::mem::take(&mut sink_buf),
                    failure: None,
                    disk: None,
                };
                for (t, s) in taps.iter_mut().zip(session_stats.topics.iter_mut()) {
                    let n = t.drain(params.max_per_cycle, &mut sink, s);
                    if n >= params.max_per_cycle {
                        session_stats.capped_cycles += 1;
                    }
                }
                sink_buf = std::mem::take(&mut sink.buf);
                result = sink.failure.take().map_or(Ok(()), Err);
                disk = sink.disk.take();
            }
            session_stats.cycles += 1;
            let now = monotonic_ns();
            session_stats.max_cycle_us = session_stats.max_cycle_us.max((now - start) / 1000);
            if stopped.is_none() && disk.is_none() && now >= next_stats {
                next_stats = now + STATS_NS;
                disk = write_stats(
                    &mut recording,
                    &taps,
                    &mut session_stats,
                    &mut sink_buf,
                    now,
                )
                .err();
            }
            if stopped.is_none() && disk.is_none() && now >= next_flush {
                next_flush = now + params.flush_ms * 1_000_000;
                disk = recording.flush().err().map(|e| recorder::error_chain(&e));
                if disk.is_none() && recording.should_rotate(now) {
                    disk = write_stats(
                        &mut recording,
                        &taps,
                        &mut session_stats,
                        &mut sink_buf,
                        now,
                    )
                    .and_then(|()| {
                        let closed = recording
                            .close(&session_stats)
                            .map_err(|e| recorder::error_chain(&e))?;
                        if let Some((path, bytes)) = closed {
                            tracing::info!("closed {} ({bytes} bytes)", path.display());
                        }
                        session_stats.files += 1;
                        recording
                            .open(now)
                            .map(|_| ())
                            .map_err(|e| recorder::error_chain(&e))
                    })
                    .err();
                }
            }
            if let Some(why) = disk {
                let written: u64 = session_stats.topics.iter().map(|t| t.written).sum();
                tracing::error!(
                    process = %ctx.spec.name,
                    "{}",
                    recorder::stopped_message(&why, written)
                );
                // What the open file holds up to its last finished chunk stays readable; its
                // summary cannot be written either, so it is let go without one.
                let _ = recording.close(&session_stats);
                stopped = Some(why);
            }
            counts.clear();
            counts.extend(taps.iter().map(|t| t.counts()));
            if result.is_ok() {
                reported.loop_count = lstats.loop_count;
                let state = if stopped.is_some() {
                    ProcessState::Faulted
                } else {
                    ProcessState::Running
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
    // Write what the taps still hold (frames being compressed, violations being counted),
    // then close the file whatever ended the loop, so what was recorded stays readable.
    let now = monotonic_ns();
    let closing = if stopped.is_none() {
        let mut sink = Sink {
            recording: &mut recording,
            buf: std::mem::take(&mut sink_buf),
            failure: None,
            disk: None,
        };
        for (t, s) in taps.iter_mut().zip(session_stats.topics.iter_mut()) {
            t.finish(&mut sink, s);
        }
        sink_buf = std::mem::take(&mut sink.buf);
        if let Some(e) = sink.failure.take() {
            failure.get_or_insert(e);
        }
        match sink.disk.take() {
            Some(why) => Err(why),
            None => write_stats(
                &mut recording,
                &taps,
                &mut session_stats,
                &mut sink_buf,
                now,
            )
            .and_then(|()| {
                recording
                    .close(&session_stats)
                    .map_err(|e| recorder::error_chain(&e))
            }),
        }
    } else {
        Ok(None)
    };
    let elapsed_s = (now - started_ns) as f64 / 1e9;
    let written: u64 = session_stats.topics.iter().map(|t| t.written).sum();
    let bytes: u64 = session_stats.topics.iter().map(|t| t.bytes).sum();
    tracing::info!(
        process = %ctx.spec.name,
        "stopped ({exit:?}): {written} messages, {:.1} MB of messages in {elapsed_s:.1} s ({:.2} MB/s), {} lost (sequence gaps), {} files, longest cycle {} µs",
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 / elapsed_s.max(1e-9),
        session_stats.gaps(),
        session_stats.files,
        session_stats.max_cycle_us
    );
    if let Some(e) = &session_stats.frame_encoding {
        tracing::info!(
            "  frames as {}: {} compressed ({:.1} KB each), encode time mean {:.0} µs, p50 {} µs, p99 {} µs, max {} µs; {} left out with the encoder behind, {} failed",
            e.codec,
            e.frames,
            e.image_bytes as f64 / 1e3 / e.frames.max(1) as f64,
            e.mean_us,
            e.p50_us,
            e.p99_us,
            e.max_us,
            e.behind,
            e.failed
        );
    }
    for t in &session_stats.topics {
        tracing::info!(
            "  {}: received {}, written {}, lost {}, refused {}, decimated {}",
            t.topic,
            t.received,
            t.written,
            t.gaps,
            t.rejected,
            t.decimated
        );
    }
    if let Some(why) = &stopped {
        tracing::warn!("the recording had stopped: {why}");
    }
    if let Some(e) = failure {
        return Err(e);
    }
    exit?;
    match closing {
        Ok(Some((path, size))) => tracing::info!("closed {} ({size} bytes)", path.display()),
        Ok(None) => {}
        // The last file could not be finished: what it holds up to its last chunk stays; the
        // process ends as asked, not with an error the supervisor would restart it for.
        Err(why) => tracing::error!("the last file could not be finished: {why}"),
    }
    Ok(())
}
