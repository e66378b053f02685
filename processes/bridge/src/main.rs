//! `deftgrip-bridge`: wiring of the zenoh bridge ([`bridge`]) to iceoryx2 and zenoh.
//!
//! Three threads besides zenoh's own:
//! - **the loop** (`run_periodic` every `period_ms`): drains every input, copies each message
//!   into the bounded queue to the sender (a full queue drops and counts), hands the newest
//!   frame to the frame thread at most `frame_hz` times a second, and beats;
//! - **the sender**: puts each queued message on its topic's zenoh publisher, publishes the
//!   status once a second and says when the session loses and finds its routers and peers;
//! - **the frame thread**: compresses a frame as the recorder does and puts it;
//! - **the command thread** (with `remote_ctl`): checks each signed command and hands it to the
//!   supervisor over iceoryx2 (`supervisor/ctl`), on a node of its own.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

use bridge::auth::{self, Guard, Reply};
use bridge::wire::{self, Info, Meta, StampJson, Status, TopicInfo};
use bridge::{BridgeParams, Congestion, FrameFormat, keys};
use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use iceoryx2::prelude::ZeroCopySend;
use recording::encode::{self, FrameScratch, ImageCodec};
use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::process::ProcessCtx;
use runtime::{FrameInput, Input, InputCounts, Node, RuntimeError, monotonic_ns};
use shm_types::service::{Payload, Topic};
use shm_types::{CtlCommand, FrameHeader, Message, PhaseEvent, ProcessState};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

/// How long the sender waits for a message before it looks at the clock.
const SENDER_TICK: Duration = Duration::from_millis(100);
/// How often the status is published and the session's links looked at.
const STATUS_EVERY_NS: u64 = 1_000_000_000;
/// How long the supervisor may take to answer a remote command.
const CTL_TIMEOUT: Duration = Duration::from_secs(5);

fn main() -> ExitCode {
    runtime::process::main("bridge", |ctx| run(&ctx))
}

/// What the threads count, for the status and the summary.
#[derive(Debug, Default)]
struct Counters {
    received: AtomicU64,
    sent: AtomicU64,
    dropped: AtomicU64,
    failed: AtomicU64,
    frames: AtomicU64,
    frames_dropped: AtomicU64,
    ctl_accepted: AtomicU64,
    ctl_refused: AtomicU64,
    routers: AtomicU64,
    peers: AtomicU64,
    reconnects: AtomicU64,
    /// The last phase entered, `Phase` code (0: none yet).
    phase: AtomicU32,
    /// The session reaches a router or a peer.
    linked: AtomicBool,
    /// It did once, and lost them all since.
    lost: AtomicBool,
}

impl Counters {
    fn status(&self) -> Status {
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        Status {
            now_ns: monotonic_ns(),
            received: get(&self.received),
            sent: get(&self.sent),
            dropped: get(&self.dropped) + get(&self.frames_dropped),
            failed: get(&self.failed),
            frames: get(&self.frames),
            routers: get(&self.routers) as u32,
            peers: get(&self.peers) as u32,
            reconnects: get(&self.reconnects) as u32,
            ctl_accepted: get(&self.ctl_accepted),
            ctl_refused: get(&self.ctl_refused),
            phase: self.phase.load(Ordering::Relaxed),
        }
    }
}

/// One message on its way to zenoh.
struct Outgoing {
    /// Index of the topic's publisher.
    topic: usize,
    bytes: Vec<u8>,
    type_name: &'static str,
    stamp: StampJson,
    received_ns: u64,
}

/// One frame on its way to the frame thread.
struct PendingFrame {
    header: FrameHeader,
    pixels: Vec<u8>,
    received_ns: u64,
}

/// One bridged topic in the loop.
trait Tap {
    /// Takes up to `max` messages; returns how many it took.
    fn drain(&mut self, max: usize, counters: &Counters) -> Result<usize, RuntimeError>;
    /// The input's counters (for the health report).
    fn counts(&self) -> InputCounts;
}

struct MessageTap<T: Message + ZeroCopySend> {
    input: Input<T>,
    topic: usize,
    queue: Sender<Outgoing>,
}

impl<T: Message + ZeroCopySend> Tap for MessageTap<T> {
    fn drain(&mut self, max: usize, counters: &Counters) -> Result<usize, RuntimeError> {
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
            counters.received.fetch_add(1, Ordering::Relaxed);
            if T::TYPE_NAME == PhaseEvent::TYPE_NAME {
                let p: PhaseEvent = bytemuck::pod_read_unaligned(bytemuck::bytes_of(&msg));
                counters.phase.store(p.to, Ordering::Relaxed);
            }
            let out = Outgoing {
                topic: self.topic,
                bytes: bytemuck::bytes_of(&msg).to_vec(),
                type_name: T::TYPE_NAME,
                stamp: StampJson::from(msg.stamp()),
                received_ns,
            };
            // Never waits: a full queue (a slow or absent network) drops the message.
            if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
                self.queue.try_send(out)
            {
                counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(n)
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }
}

struct FrameTap {
    input: FrameInput,
    /// `None` when frames are not published (`frame_hz = 0`): the input is still drained.
    frames: Option<(Sender<PendingFrame>, u64)>,
    next_ns: u64,
}

impl Tap for FrameTap {
    fn drain(&mut self, _max: usize, counters: &Counters) -> Result<usize, RuntimeError> {
        self.input.clear_wakeups();
        let Some(frame) = self.input.latest(monotonic_ns())? else {
            return Ok(0);
        };
        // Read after the frame arrived: one published after the check's clock still comes later.
        let now = monotonic_ns();
        counters.received.fetch_add(1, Ordering::Relaxed);
        let Some((queue, interval)) = &self.frames else {
            return Ok(1);
        };
        if now < self.next_ns {
            return Ok(1);
        }
        self.next_ns = now + interval;
        let pending = PendingFrame {
            header: *frame.user_header(),
            pixels: frame.payload().to_vec(),
            received_ns: now,
        };
        if queue.try_send(pending).is_err() {
            counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
        }
        Ok(1)
    }

    fn counts(&self) -> InputCounts {
        self.input.counts()
    }
}

fn meta_bytes(type_name: &'static str, stamp: StampJson, received_ns: u64) -> Vec<u8> {
    serde_json::to_vec(&Meta {
        v: wire::VERSION,
        type_name,
        stamp,
        received_ns,
        sent_ns: monotonic_ns(),
    })
    .expect("the attachment serialises")
}

fn zerr(what: String) -> impl FnOnce(zenoh::Error) -> RuntimeError {
    move |e| RuntimeError::Process(format!("{what}: {e}"))
}

/// Looks at the session's links; logs when it loses every router and peer or finds one.
fn watch_links(session: &zenoh::Session, counters: &Counters, cell: &str) {
    let routers = session.info().routers_zid().wait().count() as u64;
    let peers = session.info().peers_zid().wait().count() as u64;
    counters.routers.store(routers, Ordering::Relaxed);
    counters.peers.store(peers, Ordering::Relaxed);
    let linked = routers + peers > 0;
    let was = counters.linked.swap(linked, Ordering::Relaxed);
    if linked && !was {
        if counters.lost.swap(false, Ordering::Relaxed) {
            counters.reconnects.fetch_add(1, Ordering::Relaxed);
            tracing::info!(
                "zenoh: reconnected ({routers} routers, {peers} peers): cell \"{cell}\" is bridged again"
            );
        } else {
            tracing::info!("zenoh: connected ({routers} routers, {peers} peers)");
        }
    } else if !linked && was {
        counters.lost.store(true, Ordering::Relaxed);
        tracing::warn!(
            "zenoh: lost every router and peer; messages are dropped until one is back (retrying)"
        );
    }
}

fn sender(
    session: &zenoh::Session,
    publishers: &[zenoh::pubsub::Publisher<'static>],
    status: &zenoh::pubsub::Publisher<'static>,
    queue: &Receiver<Outgoing>,
    counters: &Counters,
    cell: &str,
) {
    let mut next_status = 0u64;
    loop {
        match queue.recv_timeout(SENDER_TICK) {
            Ok(out) => {
                let meta = meta_bytes(out.type_name, out.stamp, out.received_ns);
                match publishers[out.topic].put(out.bytes).attachment(meta).wait() {
                    Ok(()) => counters.sent.fetch_add(1, Ordering::Relaxed),
                    Err(_) => counters.failed.fetch_add(1, Ordering::Relaxed),
                };
            }
            Err(crossbeam::channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam::channel::RecvTimeoutError::Disconnected) => return,
        }
        let now = monotonic_ns();
        if now >= next_status {
            next_status = now + STATUS_EVERY_NS;
            watch_links(session, counters, cell);
            let s = serde_json::to_vec(&counters.status()).expect("the status serialises");
            let _ = status.put(s).wait();
        }
    }
}

fn frame_thread(
    publisher: &zenoh::pubsub::Publisher<'static>,
    queue: &Receiver<PendingFrame>,
    codec: ImageCodec,
    counters: &Counters,
) {
    let mut scratch = FrameScratch::default();
    let mut out = Vec::with_capacity(1 << 20);
    let mut failed_once = false;
    while let Ok(f) = queue.recv() {
        match encode::encode_compressed_frame(&f.header, &f.pixels, codec, &mut scratch, &mut out) {
            Ok(_) => {
                let meta = meta_bytes(
                    encode::COMPRESSED_IMAGE,
                    StampJson::from(&f.header.stamp),
                    f.received_ns,
                );
                match publisher.put(out.as_slice()).attachment(meta).wait() {
                    Ok(()) => counters.frames.fetch_add(1, Ordering::Relaxed),
                    Err(_) => counters.failed.fetch_add(1, Ordering::Relaxed),
                };
            }
            Err(e) => {
                counters.failed.fetch_add(1, Ordering::Relaxed);
                if !failed_once {
                    failed_once = true;
                    tracing::warn!("camera/frame: {e}; the frame is not published");
                }
            }
        }
    }
}

/// Answers signed commands on `_bridge/ctl`, handing accepted ones to the supervisor.
struct Commands {
    guard: Option<Guard>,
    node: Option<Node>,
    prefix: String,
    process: String,
    node_id: u32,
    cell: String,
    counters: Arc<Counters>,
    next_id: u64,
}

impl Commands {
    fn answer(&mut self, payload: &[u8]) -> Reply {
        let refuse = |text: String| Reply {
            accepted: false,
            by: "bridge".into(),
            text,
        };
        let Some(guard) = self.guard.as_mut() else {
            return refuse(format!(
                "remote commands are off on cell \"{}\" (params.remote_ctl)",
                self.cell
            ));
        };
        let request = match guard.check(payload, auth::wall_ms()) {
            Ok(r) => r,
            Err(e) => return refuse(e),
        };
        let command = match request.verb.as_str() {
            "status" => CtlCommand::Status,
            "pause" => CtlCommand::Pause,
            "resume" => CtlCommand::Resume,
            "place" => CtlCommand::Place,
            "stop" => CtlCommand::Stop,
            "release-power" => CtlCommand::ReleasePower,
            other => return refuse(format!("unknown verb \"{other}\"")),
        };
        if self.node.is_none() {
            // Named as the process: the supervisor knows the node as the graph's bridge.
            match Node::open(&self.prefix, &self.process, self.node_id) {
                Ok(n) => self.node = Some(n),
                Err(e) => return refuse(format!("cannot reach the supervisor: {e}")),
            }
        }
        let node = self.node.as_ref().expect("opened above");
        self.next_id += 1;
        let id = u64::from(std::process::id()) << 16 | (self.next_id & 0xffff);
        match runtime::ctl::send(node, command, request.confirm, id, CTL_TIMEOUT) {
            Ok(a) => Reply {
                accepted: a.accepted,
                by: "supervisor".into(),
                text: a.text,
            },
            Err(e) => refuse(e.to_string()),
        }
    }

    fn serve(
        mut self,
        queryable: &zenoh::query::Queryable<
            zenoh::handlers::FifoChannelHandler<zenoh::query::Query>,
        >,
        stop: &AtomicBool,
    ) {
        while !stop.load(Ordering::Relaxed) {
            let query = match queryable.recv_timeout(SENDER_TICK) {
                Ok(Some(q)) => q,
                Ok(None) => continue,
                Err(_) => return,
            };
            let payload = query
                .payload()
                .map(|p| p.to_bytes().into_owned())
                .unwrap_or_default();
            let reply = self.answer(&payload);
            if reply.by == "bridge" {
                self.counters.ctl_refused.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(
                    "remote command refused ({} bytes): {}",
                    payload.len(),
                    reply.text
                );
            } else {
                self.counters.ctl_accepted.fetch_add(1, Ordering::Relaxed);
                tracing::info!(
                    "remote command to the supervisor: {}: {}",
                    if reply.accepted {
                        "accepted"
                    } else {
                        "refused"
                    },
                    reply.text
                );
            }
            let bytes = serde_json::to_vec(&reply).expect("the reply serialises");
            if let Err(e) = query.reply(keys::ctl(&self.cell), bytes).wait() {
                tracing::warn!("the answer to a remote command was not sent: {e}");
            }
        }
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
    let params: BridgeParams = ctx.checked_params()?;
    if ctx.spec.inputs.is_empty() {
        return Err(cfg_err(
            "the bridge has no [[process.input]]; list every topic to publish".into(),
        ));
    }
    let cell = params
        .cell_name(&ctx.graph.name)
        .map_err(|e| cfg_err(e.to_string()))?;
    let key = params.key().map_err(|e| cfg_err(e.to_string()))?;
    if ctx.spec.priority.is_some() || ctx.spec.cpu.is_some() {
        tracing::warn!(
            process = %ctx.spec.name,
            "the bridge is meant to run SCHED_OTHER and unpinned, below every process of the graph; its entry asks for a priority or a CPU"
        );
    }

    let config = bridge::session::config(&bridge::session::Options {
        mode: params.mode,
        connect: &params.connect,
        listen: &params.listen,
        scouting: params.scouting,
        file: params.zenoh_config.as_deref(),
    })
    .map_err(cfg_err)?;
    let session = zenoh::open(config).wait().map_err(|e| {
        cfg_err(format!(
            "cannot open the zenoh session ({} mode, connect {:?}): {e}",
            params.mode.name(),
            params.connect
        ))
    })?;

    let counters = Arc::new(Counters::default());
    let (queue_tx, queue_rx) = bounded::<Outgoing>(params.queue);
    let frame_codec = match params.frames {
        FrameFormat::Jpeg => ImageCodec::Jpeg {
            quality: params.jpeg_quality,
        },
        FrameFormat::Png => ImageCodec::Png {
            compression: params.png_compression,
        },
    };
    let congestion = match params.congestion {
        Congestion::Block => CongestionControl::Block,
        Congestion::Drop => CongestionControl::Drop,
    };
    let declare = |topic: &str| {
        session
            .declare_publisher(keys::topic(&cell, topic))
            .congestion_control(congestion)
            .express(params.express)
            .wait()
            .map_err(zerr(format!("declaring the publisher of {topic}")))
    };

    let mut taps: Vec<Box<dyn Tap>> = Vec::new();
    let mut publishers = Vec::new();
    let mut topics = Vec::new();
    let mut frame_parts = None;
    let liveness_topics = [shm_types::service::HEARTBEAT, shm_types::service::HEALTH];
    let wanted = ctx.spec.inputs.iter().map(|i| i.topic).chain(
        liveness_topics
            .into_iter()
            .filter(|_| params.liveness)
            .filter(|t| ctx.spec.inputs.iter().all(|i| i.topic.name != t.name)),
    );
    for topic in wanted {
        match topic.payload {
            Payload::Frame => {
                let frames = match params.frame_interval_ns() {
                    Some(interval) => {
                        let (tx, rx) = bounded::<PendingFrame>(1);
                        frame_parts = Some((declare(topic.name)?, rx));
                        topics.push(TopicInfo {
                            name: topic.name.into(),
                            type_name: encode::COMPRESSED_IMAGE.into(),
                        });
                        Some((tx, interval))
                    }
                    None => None,
                };
                taps.push(Box::new(FrameTap {
                    input: FrameInput::new(&ctx.node, topic, None)?,
                    frames,
                    next_ns: 0,
                }));
            }
            Payload::Message(type_name) => {
                fn message<T: Message + ZeroCopySend>(
                    ctx: &ProcessCtx,
                    topic: Topic,
                    index: usize,
                    queue: &Sender<Outgoing>,
                ) -> Result<Box<dyn Tap>, RuntimeError> {
                    // No max_age: a station sees late messages too; it is in no control loop.
                    Ok(Box::new(MessageTap::<T> {
                        input: Input::new(&ctx.node, topic, None)?,
                        topic: index,
                        queue: queue.clone(),
                    }))
                }
                let index = publishers.len();
                let tap = shm_types::with_message_type!(type_name, T => message::<T>(ctx, topic, index, &queue_tx)?,
                    else return Err(cfg_err(format!("input {} carries {type_name}, which the bridge cannot publish", topic.name))));
                taps.push(tap);
                publishers.push(declare(topic.name)?);
                topics.push(TopicInfo {
                    name: topic.name.into(),
                    type_name: type_name.into(),
                });
            }
        }
    }
    drop(queue_tx);
    // The loop's taps hold the only senders: the sender thread ends when the loop's taps are
    // dropped.

    let info = Info {
        v: wire::VERSION,
        cell: cell.clone(),
        graph: ctx.graph.name.clone(),
        prefix: ctx.graph.prefix.clone(),
        graph_file: ctx.graph.path.display().to_string(),
        graph_toml: std::fs::read_to_string(&ctx.graph.path).unwrap_or_default(),
        topics,
        frames: frame_parts.is_some().then(|| {
            (
                match params.frames {
                    FrameFormat::Jpeg => "jpeg".to_string(),
                    FrameFormat::Png => "png".to_string(),
                },
                params.frame_hz,
            )
        }),
        remote_ctl: params.remote_ctl,
        pid: std::process::id(),
    };
    let info_bytes = Arc::new(serde_json::to_vec(&info).expect("the info serialises"));
    let info_key = keys::info(Some(&cell));
    let reply_key = info_key.clone();
    session
        .declare_queryable(&info_key)
        .callback(move |query| {
            if let Err(e) = query.reply(reply_key.clone(), info_bytes.as_slice()).wait() {
                tracing::warn!("the answer to an info query was not sent: {e}");
            }
        })
        .background()
        .wait()
        .map_err(zerr(format!("declaring {info_key}")))?;
    let status = session
        .declare_publisher(keys::status(Some(&cell)))
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(zerr("declaring the status publisher".into()))?;
    let ctl_queryable = session
        .declare_queryable(keys::ctl(&cell))
        .wait()
        .map_err(zerr("declaring the command queryable".into()))?;

    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = Vec::new();
    {
        let (session, counters, cell) = (session.clone(), counters.clone(), cell.clone());
        threads.push(
            std::thread::Builder::new()
                .name("bridge-send".into())
                .spawn(move || sender(&session, &publishers, &status, &queue_rx, &counters, &cell))
                .map_err(|e| RuntimeError::Process(format!("cannot start the sender: {e}")))?,
        );
    }
    let frames_on = frame_parts.is_some();
    if let Some((publisher, rx)) = frame_parts {
        let counters = counters.clone();
        threads.push(
            std::thread::Builder::new()
                .name("bridge-frames".into())
                .spawn(move || frame_thread(&publisher, &rx, frame_codec, &counters))
                .map_err(|e| {
                    RuntimeError::Process(format!("cannot start the frame thread: {e}"))
                })?,
        );
    }
    {
        let commands = Commands {
            guard: if params.remote_ctl {
                key.map(|k| Guard::new(k, &cell, params.ctl_window_s))
            } else {
                None
            },
            node: None,
            prefix: ctx.graph.prefix.clone(),
            process: ctx.spec.name.clone(),
            node_id: ctx.graph.processes.len() as u32 + 200,
            cell: cell.clone(),
            counters: counters.clone(),
            next_id: 0,
        };
        let stop = stop.clone();
        threads.push(
            std::thread::Builder::new()
                .name("bridge-ctl".into())
                .spawn(move || commands.serve(&ctl_queryable, &stop))
                .map_err(|e| {
                    RuntimeError::Process(format!("cannot start the command thread: {e}"))
                })?,
        );
    }
    tracing::info!(
        process = %ctx.spec.name,
        "bridging {} topics as deftgrip/{cell}/… ({} mode, connect {:?}, listen {:?}; frames {}; remote commands {})",
        taps.len(),
        params.mode.name(),
        params.connect,
        params.listen,
        if frames_on {
            format!("{:?} at {} Hz at most", params.frames, params.frame_hz)
        } else {
            "off".to_string()
        },
        if params.remote_ctl { "on" } else { "off" },
    );

    let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
    let mut lstats_all = loop_stats();
    let mut reported = loop_stats();
    let mut failure: Option<RuntimeError> = None;
    let mut counts = Vec::with_capacity(taps.len());
    let exit = run_periodic(
        Duration::from_millis(params.period_ms),
        None,
        &[],
        &mut lstats_all,
        |tick, lstats| {
            let mut result = Ok(());
            for t in &mut taps {
                if let Err(e) = t.drain(params.max_per_cycle, &counters) {
                    result = Err(e);
                    break;
                }
            }
            counts.clear();
            counts.extend(taps.iter().map(|t| t.counts()));
            if result.is_ok() {
                reported.loop_count = lstats.loop_count;
                // Degraded once a link was lost, until it is back: the graph runs, the
                // station does not see it. A cell that never had a station is not degraded.
                let state = if counters.lost.load(Ordering::Relaxed) {
                    ProcessState::Degraded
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
    // Dropping the taps drops the queues' senders: the sender and frame threads finish what
    // is queued and end.
    drop(taps);
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    let s = counters.status();
    tracing::info!(
        process = %ctx.spec.name,
        "stopped ({exit:?}): received {}, sent {}, frames {}, dropped {}, failed {}, reconnects {}, remote commands {} accepted / {} refused",
        s.received,
        s.sent,
        s.frames,
        s.dropped,
        s.failed,
        s.reconnects,
        s.ctl_accepted,
        s.ctl_refused
    );
    if let Err(e) = session.close().wait() {
        tracing::warn!("closing the zenoh session: {e}");
    }
    if let Some(e) = failure {
        return Err(e);
    }
    exit?;
    Ok(())
}
