//! Typed ports: a publisher paired with an event notifier, and a subscriber paired with an event
//! listener, so that receivers sleep in a WaitSet instead of polling (DESIGN §1).

use core::cell::RefCell;
use core::mem::MaybeUninit;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::builder::request_response::{
    RequestResponseCreateError, RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use shm_types::service::{Payload, Topic};
use shm_types::{FrameHeader, Message, RejectReason, Stamp};

use crate::admission::{Admission, Gate, publisher_node};
use crate::check::{InputCheck, InputCounts};
use crate::clock::monotonic_ns;
use crate::error::{OpenError, ReceiveError, SendError};
use crate::node::{Ipc, MAX_NODES, MAX_SUBSCRIBERS, Node, buffer_size, max_publishers};

/// The full name of `topic` in `node`'s graph, for errors.
fn full(node: &Node, topic: &Topic) -> String {
    shm_types::service::full_name(node.prefix(), topic)
}

fn check_type<T: ZeroCopySend>(node: &Node, topic: &Topic) -> Result<(), OpenError> {
    // SAFETY: `type_name` is unsafe only because iceoryx2 trusts it to describe the layout; we
    // just read it to compare with the service table.
    let name = unsafe { <T as ZeroCopySend>::type_name() };
    match topic.payload {
        Payload::Message(expected) if expected == name => Ok(()),
        Payload::Message(expected) => Err(OpenError::WrongType {
            service: full(node, topic),
            carries: expected,
            asked: name,
        }),
        Payload::Frame => Err(OpenError::FrameTopic {
            service: full(node, topic),
        }),
    }
}

/// An iceoryx2 open-or-create error that can say the service hangs in creation.
pub trait HangsInCreation {
    /// The service exists but was never finished (its creator died half-way).
    fn hangs_in_creation(&self) -> bool;
}

impl HangsInCreation for PublishSubscribeOpenOrCreateError {
    fn hangs_in_creation(&self) -> bool {
        matches!(
            self,
            Self::PublishSubscribeOpenError(PublishSubscribeOpenError::HangsInCreation)
                | Self::PublishSubscribeCreateError(PublishSubscribeCreateError::HangsInCreation)
        )
    }
}

impl HangsInCreation for EventOpenOrCreateError {
    fn hangs_in_creation(&self) -> bool {
        matches!(
            self,
            Self::EventOpenError(
                iceoryx2::service::builder::event::EventOpenError::HangsInCreation
            )
        )
    }
}

impl HangsInCreation for RequestResponseOpenOrCreateError {
    fn hangs_in_creation(&self) -> bool {
        matches!(
            self,
            Self::RequestResponseOpenError(RequestResponseOpenError::HangsInCreation)
                | Self::RequestResponseCreateError(RequestResponseCreateError::HangsInCreation)
        )
    }
}

/// How often an open that failed with `HangsInCreation` is tried again (see [`open_retrying`]).
pub const OPEN_RETRIES: u32 = 3;

/// Runs `open` (an iceoryx2 `open_or_create`) and returns its service, or its last error.
///
/// A process killed while it created a service leaves the service unfinished; every open of it
/// then waits iceoryx2's creation timeout (1 s) and fails with `HangsInCreation`, and stays
/// failing, because iceoryx2 never removes such a leftover. After that wait the leftover is
/// older than the timeout, so the graph's unfinished services older than it are removed
/// ([`crate::node::remove_unfinished_services`]) and `open` is tried again, at most
/// [`OPEN_RETRIES`] times. A service whose creator is alive is finished within the timeout and
/// is never touched. Start-up only: the wait and the removal are not for a hot path.
pub fn open_retrying<S, E: HangsInCreation>(
    node: &Node,
    service: &str,
    mut open: impl FnMut() -> Result<S, E>,
) -> Result<S, E> {
    let mut tries = 0;
    loop {
        match open() {
            Ok(s) => return Ok(s),
            Err(e) if tries < OPEN_RETRIES && e.hangs_in_creation() => {
                tries += 1;
                let timeout = crate::node::creation_timeout(node.prefix());
                let removed = crate::node::remove_unfinished_services(node.prefix(), timeout);
                tracing::warn!(
                    "service {service}: hangs in creation (its creator was killed half-way); removed {removed} unfinished service(s), trying again"
                );
            }
            Err(e) => return Err(e),
        }
    }
}

fn events(
    node: &Node,
    topic: &Topic,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, OpenError> {
    let name = node.service_name(topic)?;
    open_retrying(node, &full(node, topic), || {
        node.iceoryx()
            .service_builder(&name)
            .event()
            .max_nodes(MAX_NODES)
            .max_notifiers(40)
            .max_listeners(MAX_SUBSCRIBERS)
            .open_or_create()
    })
    .map_err(|source| OpenError::Event {
        service: full(node, topic),
        source,
    })
}

/// The notifier that wakes `topic`'s listeners.
fn notifier(node: &Node, topic: &Topic) -> Result<Notifier<Ipc>, OpenError> {
    events(node, topic)?
        .notifier_builder()
        .create()
        .map_err(|source| OpenError::Notifier {
            service: full(node, topic),
            source,
        })
}

/// A listener woken by `topic`'s publishers.
fn listener(node: &Node, topic: &Topic) -> Result<Listener<Ipc>, OpenError> {
    events(node, topic)?
        .listener_builder()
        .create()
        .map_err(|source| OpenError::Listener {
            service: full(node, topic),
            source,
        })
}

type PubSubFactory<T> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;

/// Opens (or creates) `topic` with the parameters every process uses for it, so that every
/// open agrees with the creator's settings.
fn pubsub<T: Message + ZeroCopySend>(
    node: &Node,
    topic: &Topic,
) -> Result<PubSubFactory<T>, OpenError> {
    let name = node.service_name(topic)?;
    open_retrying(node, &full(node, topic), || {
        node.iceoryx()
            .service_builder(&name)
            .publish_subscribe::<T>()
            .max_publishers(max_publishers(topic))
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(buffer_size(topic))
            .history_size(0)
            .open_or_create()
    })
    .map_err(|source| OpenError::Service {
        service: full(node, topic),
        source,
    })
}

type FrameFactory =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>;

/// Opens (or creates) a frame service: `[u8]` slices with a [`FrameHeader`].
fn frames(node: &Node, topic: &Topic) -> Result<FrameFactory, OpenError> {
    let name = node.service_name(topic)?;
    open_retrying(node, &full(node, topic), || {
        node.iceoryx()
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .max_publishers(max_publishers(topic))
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(buffer_size(topic))
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .open_or_create()
    })
    .map_err(|source| OpenError::Service {
        service: full(node, topic),
        source,
    })
}

/// Fills the stamp the way every publisher does: next `seq`, `publish_ns` now, node id, epoch.
#[derive(Debug, Clone)]
struct Stamper {
    seq: u64,
    source: u32,
    epoch: u32,
}

impl Stamper {
    fn stamp(&mut self, stamp: &mut Stamp) {
        self.seq += 1;
        stamp.seq = self.seq;
        stamp.publish_ns = monotonic_ns();
        stamp.source = self.source;
        stamp.epoch = self.epoch;
    }
}

/// Publishes one message type on one topic and wakes its listeners.
#[derive(Debug)]
pub struct Output<T: Message + ZeroCopySend> {
    service: PubSubFactory<T>,
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    stamper: Stamper,
    topic: Topic,
}

impl<T: Message + ZeroCopySend> Output<T> {
    /// Opens (or creates) the service and a publisher on it. A command service admits one
    /// publisher: a second one fails here.
    pub fn new(node: &Node, topic: Topic) -> Result<Self, OpenError> {
        check_type::<T>(node, &topic)?;
        let service = pubsub::<T>(node, &topic)?;
        let publisher =
            service
                .publisher_builder()
                .create()
                .map_err(|source| OpenError::Publisher {
                    service: full(node, &topic),
                    source,
                })?;
        let notifier = notifier(node, &topic)?;
        Ok(Output {
            service,
            publisher,
            notifier,
            stamper: Stamper {
                seq: 0,
                source: node.id(),
                epoch: node.epoch(),
            },
            topic,
        })
    }

    /// Subscribers connected to the service now.
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Stamps (keeping `origin_ns`), seals a control message, publishes and notifies. Returns
    /// the stamp sent.
    pub fn send(&mut self, mut msg: T) -> Result<Stamp, SendError> {
        self.stamper.stamp(msg.stamp_mut());
        msg.seal_if_sealed();
        self.send_raw(msg)?;
        Ok(*msg.stamp())
    }

    /// Sends `msg` exactly as given: stamp, sequence and CRC untouched. Only for fault fixtures
    /// that must publish repeats, stale stamps or bad CRCs.
    pub fn send_raw(&mut self, msg: T) -> Result<(), SendError> {
        let service = || self.topic.name.to_string();
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|source| SendError::Loan {
                service: service(),
                source,
            })?;
        sample
            .write_payload(msg)
            .send()
            .map_err(|source| SendError::Send {
                service: service(),
                source,
            })?;
        self.notifier.notify().map_err(|source| SendError::Notify {
            service: service(),
            source,
        })?;
        Ok(())
    }

    /// The topic.
    pub fn topic(&self) -> &Topic {
        &self.topic
    }
}

/// Receives one message type from one topic, checks every message, and offers a listener to
/// attach to a WaitSet.
#[derive(Debug)]
pub struct Input<T: Message + ZeroCopySend> {
    service: PubSubFactory<T>,
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    // Interior mutability so that the listener can stay attached to a WaitSet (a shared
    // borrow) while the loop receives.
    check: RefCell<InputCheck>,
    gate: RefCell<Gate>,
    topic: Topic,
}

impl<T: Message + ZeroCopySend> Input<T> {
    /// Opens (or creates) the service and subscribes; messages older than `max_age` are
    /// rejected. Anyone's messages are taken: for observers; a graph process's inputs use
    /// [`Input::admitting`].
    pub fn new(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
    ) -> Result<Self, OpenError> {
        Self::admitting(node, topic, max_age, Admission::Any)
    }

    /// [`Input::new`], taking only the messages of publishers `admission` lets in; the others
    /// are rejected as [`RejectReason::Foreign`] before any other check.
    pub fn admitting(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
        admission: Admission,
    ) -> Result<Self, OpenError> {
        Self::open(node, topic, max_age, Gate::new(admission))
    }

    /// [`Input::admitting`] with [`Admission::Graph`], where a sibling must also be one of
    /// `producers`, the processes the graph lets publish on `topic` (empty: any).
    pub fn from_producers(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
        producers: Vec<String>,
    ) -> Result<Self, OpenError> {
        let gate =
            Gate::new(Admission::Graph).with_producers(producers, node.iceoryx().config().clone());
        Self::open(node, topic, max_age, gate)
    }

    fn open(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
        gate: Gate,
    ) -> Result<Self, OpenError> {
        check_type::<T>(node, &topic)?;
        let service = pubsub::<T>(node, &topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(buffer_size(&topic))
            .create()
            .map_err(|source| OpenError::Subscriber {
                service: full(node, &topic),
                source,
            })?;
        let listener = listener(node, &topic)?;
        Ok(Input {
            service,
            subscriber,
            listener,
            check: RefCell::new(InputCheck::new(max_age)),
            gate: RefCell::new(gate),
            topic,
        })
    }

    /// Publishers connected to the service now.
    pub fn publishers(&self) -> usize {
        self.service.dynamic_config().number_of_publishers()
    }

    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Consumes pending wake-ups (call once per wake before receiving).
    pub fn clear_wakeups(&self) {
        // A failing try_wait only means no pending events.
        let _ = self.listener.try_wait(|_| {});
    }

    /// The next message that passes every check, rejected ones counted on the way.
    pub fn receive(&self, now_ns: u64) -> Result<Option<T>, ReceiveError> {
        Ok(self.receive_from(now_ns)?.map(|(msg, _)| msg))
    }

    /// [`Input::receive`], with the process id of the message's publisher (0 when the input
    /// admits anyone and did not look it up).
    pub fn receive_from(&self, now_ns: u64) -> Result<Option<(T, u32)>, ReceiveError> {
        loop {
            let sample = self
                .subscriber
                .receive()
                .map_err(|source| ReceiveError::Port {
                    service: self.topic.name.to_string(),
                    source,
                })?;
            let Some(sample) = sample else {
                return Ok(None);
            };
            let publisher = sample.header().publisher_id().value();
            let Some(pid) = self.gate.borrow_mut().admit(publisher, |id| {
                publisher_node(self.service.dynamic_config(), id)
            }) else {
                self.check.borrow_mut().reject(RejectReason::Foreign);
                continue;
            };
            let msg = *sample.payload();
            if self.check.borrow_mut().check(&msg, now_ns).is_ok() {
                return Ok(Some((msg, pid)));
            }
        }
    }

    /// The newest message that passes every check; older ones are checked and dropped.
    pub fn latest(&self, now_ns: u64) -> Result<Option<T>, ReceiveError> {
        let mut newest = None;
        while let Some(msg) = self.receive(now_ns)? {
            newest = Some(msg);
        }
        Ok(newest)
    }

    /// Counts a rejection the process found itself (range, enum code).
    pub fn reject(&self, reason: RejectReason) {
        self.check.borrow_mut().reject(reason);
    }

    /// Counters of this input.
    pub fn counts(&self) -> InputCounts {
        *self.check.borrow().counts()
    }

    /// The topic.
    pub fn topic(&self) -> &Topic {
        &self.topic
    }
}

/// Publishes camera frames: a `[u8]` payload with a [`FrameHeader`], written in place.
#[derive(Debug)]
pub struct FrameOutput {
    publisher: Publisher<Ipc, [u8], FrameHeader>,
    notifier: Notifier<Ipc>,
    stamper: Stamper,
    max_bytes: usize,
    topic: Topic,
}

impl FrameOutput {
    /// Opens the frame service with room for frames of up to `max_bytes`.
    pub fn new(node: &Node, topic: Topic, max_bytes: usize) -> Result<Self, OpenError> {
        if topic.payload != Payload::Frame {
            return Err(OpenError::MessageTopic {
                service: full(node, &topic),
            });
        }
        let service = frames(node, &topic)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_bytes)
            .max_loaned_samples(2)
            .create()
            .map_err(|source| OpenError::Publisher {
                service: full(node, &topic),
                source,
            })?;
        let notifier = notifier(node, &topic)?;
        Ok(FrameOutput {
            publisher,
            notifier,
            stamper: Stamper {
                seq: 0,
                source: node.id(),
                epoch: node.epoch(),
            },
            max_bytes,
            topic,
        })
    }

    /// Loans a frame of `len` bytes from shared memory, lets `write` fill the header and every
    /// pixel in place, then stamps and publishes it. No copy of the pixels is made. `write`
    /// returns `false` to drop the frame (e.g. the source had no new frame).
    pub fn publish(
        &mut self,
        len: usize,
        write: impl FnOnce(&mut FrameHeader, &mut [u8]) -> bool,
    ) -> Result<Option<Stamp>, SendError> {
        let service = || self.topic.name.to_string();
        if len > self.max_bytes {
            return Err(SendError::TooLarge {
                service: service(),
                len,
                max: self.max_bytes,
            });
        }
        let mut sample =
            self.publisher
                .loan_slice_uninit(len)
                .map_err(|source| SendError::Loan {
                    service: service(),
                    source,
                })?;
        let mut header = FrameHeader::default();
        let uninit: &mut [MaybeUninit<u8>] = sample.payload_mut();
        // SAFETY: iceoryx2 data segments are shared-memory files grown with ftruncate, which
        // the kernel fills with zeros, and samples are reused in place; so every byte of the
        // loaned chunk is an initialised u8 (u8 has no invalid bit patterns). Viewing it as
        // `&mut [u8]` lets the camera write pixels without a zeroing pass.
        let pixels: &mut [u8] = unsafe { &mut *(core::ptr::from_mut(uninit) as *mut [u8]) };
        if !write(&mut header, pixels) {
            return Ok(None);
        }
        self.stamper.stamp(&mut header.stamp);
        *sample.user_header_mut() = header;
        // SAFETY: see above: every byte is initialised, and `write` has now set the pixels.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|source| SendError::Send {
            service: service(),
            source,
        })?;
        self.notifier.notify().map_err(|source| SendError::Notify {
            service: service(),
            source,
        })?;
        Ok(Some(header.stamp))
    }
}

/// A received frame, borrowed from shared memory until dropped.
pub type Frame = Sample<Ipc, [u8], FrameHeader>;

/// Receives camera frames, always the newest one, never a backlog.
#[derive(Debug)]
pub struct FrameInput {
    service: FrameFactory,
    subscriber: Subscriber<Ipc, [u8], FrameHeader>,
    listener: Listener<Ipc>,
    check: RefCell<InputCheck>,
    gate: RefCell<Gate>,
}

impl FrameInput {
    /// Subscribes to the frame service, taking anyone's frames (observers).
    pub fn new(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
    ) -> Result<Self, OpenError> {
        Self::admitting(node, topic, max_age, Admission::Any)
    }

    /// [`FrameInput::new`], taking only the frames of publishers `admission` lets in.
    pub fn admitting(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
        admission: Admission,
    ) -> Result<Self, OpenError> {
        Self::open(node, topic, max_age, Gate::new(admission))
    }

    /// [`FrameInput::admitting`] with [`Admission::Graph`] and the topic's `producers` (see
    /// [`Input::from_producers`]).
    pub fn from_producers(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
        producers: Vec<String>,
    ) -> Result<Self, OpenError> {
        let gate =
            Gate::new(Admission::Graph).with_producers(producers, node.iceoryx().config().clone());
        Self::open(node, topic, max_age, gate)
    }

    fn open(
        node: &Node,
        topic: Topic,
        max_age: Option<core::time::Duration>,
        gate: Gate,
    ) -> Result<Self, OpenError> {
        if topic.payload != Payload::Frame {
            return Err(OpenError::MessageTopic {
                service: full(node, &topic),
            });
        }
        let service = frames(node, &topic)?;
        let subscriber =
            service
                .subscriber_builder()
                .create()
                .map_err(|source| OpenError::Subscriber {
                    service: full(node, &topic),
                    source,
                })?;
        let listener = listener(node, &topic)?;
        Ok(FrameInput {
            service,
            subscriber,
            listener,
            check: RefCell::new(InputCheck::new(max_age)),
            gate: RefCell::new(gate),
        })
    }

    /// The listener to attach to a WaitSet.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Consumes pending wake-ups.
    pub fn clear_wakeups(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// The newest frame that passes the stamp checks; older frames are released unread
    /// (counted as gaps by the sequence check when they are skipped).
    pub fn latest(&self, now_ns: u64) -> Result<Option<Frame>, ReceiveError> {
        let mut newest: Option<Frame> = None;
        while let Some(frame) = self
            .subscriber
            .receive()
            .map_err(|source| ReceiveError::Port {
                service: "camera/frame".into(),
                source,
            })?
        {
            let publisher = frame.header().publisher_id().value();
            let admitted = self
                .gate
                .borrow_mut()
                .admit(publisher, |id| {
                    publisher_node(self.service.dynamic_config(), id)
                })
                .is_some();
            if admitted {
                newest = Some(frame);
            } else {
                self.check.borrow_mut().reject(RejectReason::Foreign);
            }
        }
        match newest {
            Some(frame)
                if self
                    .check
                    .borrow_mut()
                    .check_stamp(&frame.user_header().stamp, now_ns)
                    .is_ok() =>
            {
                Ok(Some(frame))
            }
            _ => Ok(None),
        }
    }

    /// Counts a frame the process refused (wrong size or format).
    pub fn reject(&self, reason: RejectReason) {
        self.check.borrow_mut().reject(reason);
    }

    /// Counters of this input.
    pub fn counts(&self) -> InputCounts {
        *self.check.borrow().counts()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_types::TactileSample;
    use shm_types::service::SMOKE_PING;

    /// The graph's static service files, by path.
    fn service_files(prefix: &str) -> Vec<std::path::PathBuf> {
        let config = crate::node::graph_config(prefix).unwrap();
        let dir = std::path::PathBuf::from(config.global.root_path().to_string()).join("services");
        let stem = crate::node::file_prefix(prefix);
        std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&stem))
            .map(|e| e.path())
            .collect()
    }

    #[test]
    fn a_service_left_half_created_is_waited_out_removed_and_opened_again() {
        use std::os::unix::fs::PermissionsExt;
        let prefix = format!("rt_halfmade_{}", std::process::id());
        let _files = crate::node::GraphFilesGuard(prefix.clone());
        let creator = Node::open(&prefix, "creator", 1).unwrap();
        let out = Output::<TactileSample>::new(&creator, SMOKE_PING).unwrap();
        // What a creator killed half-way leaves: static files that were never made read-only
        // (iceoryx2 finalises them 0400), last written two seconds ago.
        let files = service_files(&prefix);
        assert_eq!(
            files.len(),
            2,
            "the pub-sub and the event service: {files:?}"
        );
        for f in &files {
            std::fs::set_permissions(f, std::fs::Permissions::from_mode(0o600)).unwrap();
            std::fs::File::options()
                .write(true)
                .open(f)
                .unwrap()
                .set_modified(std::time::SystemTime::now() - core::time::Duration::from_secs(2))
                .unwrap();
        }
        let opener = Node::open(&prefix, "opener", 2).unwrap();
        let t0 = std::time::Instant::now();
        let input = Input::<TactileSample>::new(&opener, SMOKE_PING, None);
        assert!(input.is_ok(), "{:?}", input.err());
        // It waited iceoryx2's creation timeout before it removed the leftovers.
        assert!(
            t0.elapsed() >= crate::node::creation_timeout(&prefix),
            "{:?}",
            t0.elapsed()
        );
        drop((input, out));
        let _ = crate::node::remove_unfinished_services(&prefix, core::time::Duration::ZERO);
    }
}
