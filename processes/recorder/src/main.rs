//! `deftgrip-recorder`: wiring of the recorder ([`recorder`]) to iceoryx2 and the file system.
//! One read-only input per `[[process.input]]` entry, polled every `period_ms`; the files are
//! closed when the loop ends (SIGTERM, SIGINT).

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::Duration;

use recorder::{RUN_DIR_ENV, RecorderParams};
use recording::encode::{self, Recordable};
use recording::stats::{SessionStats, TopicStats};
use recording::writer::{ChannelDef, Recording, WriterOptions};
use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::process::ProcessCtx;
use runtime::{FrameInput, Input, InputCounts, RuntimeError, monotonic_ns};
use shm_types::ProcessState;
use shm_types::service::{Payload, Topic};

/// How often the `recorder/stats` channel gets a report.
const STATS_NS: u64 = 1_000_000_000;
/// The stats channel's topic in the files.
const STATS_TOPIC: &str = "recorder/stats";

fn main() -> ExitCode {
    runtime::process::main("recorder", |ctx| run(&ctx))
}

/// Where a drained message goes: the session and a reusable encode buffer.
struct Sink<'a> {
    recording: &'a mut Recording,
    buf: Vec<u8>,
    failure: Option<RuntimeError>,
}

impl Sink<'_> {
    fn write(&mut self, channel: usize, seq: u64, log_ns: u64, publish_ns: u64) {
        if self.failure.is_some() {
            return;
        }
        if let Err(e) = self
            .recording
            .write(channel, seq, log_ns, publish_ns, &self.buf)
        {
            self.failure = Some(RuntimeError::Process(e.to_string()));
        }
    }
}

/// One recorded topic.
trait Tap {
    /// Takes up to `max` messages; returns how many it took.
    fn drain(&mut self, max: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) -> usize;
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
            n += 1;
            let stamp = *msg.stamp();
            stats.received(&stamp);
            encode::encode(&msg, &mut sink.buf);
            sink.write(self.channel, stamp.seq, now, stamp.publish_ns);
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

struct FrameTap {
    input: FrameInput,
    topic: Topic,
    channel: usize,
    every: u32,
    count: u64,
}

impl Tap for FrameTap {
    fn drain(&mut self, _max: usize, sink: &mut Sink<'_>, stats: &mut TopicStats) -> usize {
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
        let header = *frame.user_header();
        stats.received(&header.stamp);
        self.count += 1;
        if !(self.count - 1).is_multiple_of(u64::from(self.every)) {
            stats.decimated += 1;
            return 1;
        }
        encode::encode_frame(&header, frame.payload(), &mut sink.buf);
        drop(frame);
        sink.write(self.channel, header.stamp.seq, now, header.stamp.publish_ns);
        stats.written += 1;
        stats.bytes += sink.buf.len() as u64;
        1
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }

    fn channel(&self) -> ChannelDef {
        ChannelDef {
            topic: self.topic.name.to_string(),
            schema_name: encode::RAW_IMAGE.to_string(),
            schema: encode::raw_image_schema(),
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
            return Ok(Box::new(FrameTap {
                input: FrameInput::new(&ctx.node, topic, None)?,
                topic,
                channel,
                every: params.frame_every,
                count: 0,
            }));
        }
        Payload::Message(name) => name,
    };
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
    let first = recording
        .open(monotonic_ns())
        .map_err(|e| RuntimeError::Process(e.to_string()))?
        .to_path_buf();
    tracing::info!(
        process = %ctx.spec.name,
        "recording {} topics to {} (frames: 1 in {})",
        taps.len(),
        first.display(),
        params.frame_every
    );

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
                       stats: &mut SessionStats,
                       buf: &mut Vec<u8>,
                       now: u64|
     -> Result<(), RuntimeError> {
        stats.now_ns = now;
        stats.file_index = recording.file_index();
        stats.file_messages = recording.file_messages();
        buf.clear();
        serde_json::to_writer(&mut *buf, stats)
            .map_err(|e| RuntimeError::Process(format!("stats: {e}")))?;
        recording
            .write(stats_channel, stats.cycles, now, now, buf)
            .map_err(|e| RuntimeError::Process(e.to_string()))
    };

    let exit = run_periodic(
        Duration::from_millis(params.period_ms),
        None,
        &[],
        &mut loop_stats,
        |tick, lstats| {
            let start = monotonic_ns();
            let mut sink = Sink {
                recording: &mut recording,
                buf: std::mem::take(&mut sink_buf),
                failure: None,
            };
            for (t, s) in taps.iter_mut().zip(session_stats.topics.iter_mut()) {
                let n = t.drain(params.max_per_cycle, &mut sink, s);
                if n >= params.max_per_cycle {
                    session_stats.capped_cycles += 1;
                }
            }
            sink_buf = std::mem::take(&mut sink.buf);
            let mut result = sink.failure.take().map_or(Ok(()), Err);
            session_stats.cycles += 1;
            let now = monotonic_ns();
            session_stats.max_cycle_us = session_stats.max_cycle_us.max((now - start) / 1000);
            if result.is_ok() && now >= next_stats {
                next_stats = now + STATS_NS;
                result = write_stats(&mut recording, &mut session_stats, &mut sink_buf, now);
            }
            if result.is_ok() && now >= next_flush {
                next_flush = now + params.flush_ms * 1_000_000;
                result = recording
                    .flush()
                    .map_err(|e| RuntimeError::Process(e.to_string()));
                if result.is_ok() && recording.should_rotate(now) {
                    result = write_stats(&mut recording, &mut session_stats, &mut sink_buf, now)
                        .and_then(|()| {
                            let closed = recording
                                .close(&session_stats)
                                .map_err(|e| RuntimeError::Process(e.to_string()))?;
                            if let Some((path, bytes)) = closed {
                                tracing::info!("closed {} ({bytes} bytes)", path.display());
                            }
                            session_stats.files += 1;
                            recording
                                .open(now)
                                .map(|_| ())
                                .map_err(|e| RuntimeError::Process(e.to_string()))
                        });
                }
            }
            counts.clear();
            counts.extend(taps.iter().map(|t| t.counts()));
            if result.is_ok() {
                reported.loop_count = lstats.loop_count;
                result = liveness.tick(tick.now_ns, ProcessState::Running, &reported, &counts);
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
    // Close the file whatever ended the loop, so what was recorded stays readable.
    let now = monotonic_ns();
    let closing =
        write_stats(&mut recording, &mut session_stats, &mut sink_buf, now).and_then(|()| {
            recording
                .close(&session_stats)
                .map_err(|e| RuntimeError::Process(e.to_string()))
        });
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
    if let Some(e) = failure {
        return Err(e);
    }
    exit?;
    if let Some((path, size)) = closing? {
        tracing::info!("closed {} ({size} bytes)", path.display());
    }
    Ok(())
}
