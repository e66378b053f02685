//! The ports, the inbox and outbox, and the `Process` trait; the virtual-clock executor's
//! `Mailbox` and `Sent`.

use std::collections::VecDeque;

use shm_types::service::Topic;
use shm_types::{AnyMessage, FrameHeader, Message, ProcessState, RejectReason};

use crate::graph::{Invalid, ProcessSpec, Release, Validate};

/// An input a process declares.
#[derive(Debug, Clone, Copy)]
pub struct InPort {
    /// The topic read.
    pub topic: Topic,
    /// The graph must connect it (the process cannot run without it).
    pub required: bool,
    /// A message on it releases the process (a periodic one between its releases, with
    /// [`Wake::Input`]; a triggered one as its trigger does). `false` for an input the process
    /// only reads at its own releases, such as a state published faster than it runs.
    pub wakes: bool,
}

impl InPort {
    /// An input the process cannot run without.
    pub const fn required(topic: Topic) -> Self {
        InPort {
            topic,
            required: true,
            wakes: true,
        }
    }

    /// An input the graph may leave out.
    pub const fn optional(topic: Topic) -> Self {
        InPort {
            topic,
            required: false,
            wakes: true,
        }
    }

    /// The same input, read only at the process's own releases.
    pub const fn quiet(self) -> Self {
        InPort {
            wakes: false,
            ..self
        }
    }
}

/// The ports a process declares: what it may read, what it writes.
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    /// Inputs, in the order `step` drains them.
    pub inputs: &'static [InPort],
    /// Outputs.
    pub outputs: &'static [Topic],
}

impl Ports {
    /// The declared input on `topic`.
    pub fn input(&self, topic: &Topic) -> Option<&InPort> {
        self.inputs.iter().find(|p| p.topic == *topic)
    }

    /// Checks a graph entry against the declaration: every required input connected, no input
    /// the process does not read, no output it does not write, and a trigger (when the entry
    /// has one) among the inputs.
    pub fn check(&self, entry: &ProcessSpec) -> Result<(), String> {
        for p in self.inputs.iter().filter(|p| p.required) {
            if !entry.inputs.iter().any(|i| i.topic == p.topic) {
                return Err(format!(
                    "process \"{}\" needs {} as an input",
                    entry.name, p.topic.name
                ));
            }
        }
        for i in &entry.inputs {
            if self.input(&i.topic).is_none() {
                let known: Vec<_> = self.inputs.iter().map(|p| p.topic.name).collect();
                return Err(format!(
                    "process \"{}\" does not read {} (it reads {})",
                    entry.name,
                    i.topic.name,
                    known.join(", ")
                ));
            }
        }
        for o in &entry.outputs {
            if !self.outputs.contains(o) {
                let known: Vec<_> = self.outputs.iter().map(|t| t.name).collect();
                return Err(format!(
                    "process \"{}\" does not write {} (it writes {})",
                    entry.name,
                    o.name,
                    known.join(", ")
                ));
            }
        }
        if let Release::Trigger(t) = entry.release
            && !entry.inputs.iter().any(|i| i.topic == t)
        {
            return Err(format!(
                "process \"{}\" is triggered by {} but does not list it as an input",
                entry.name, t.name
            ));
        }
        Ok(())
    }
}

/// `Ok` when `entry` lists `topic` as an input; otherwise the error that `who` (a backend, a
/// setting) reads it.
pub fn require_input(entry: &ProcessSpec, topic: Topic, who: &str) -> Result<(), Invalid> {
    if entry.inputs.iter().any(|i| i.topic == topic) {
        Ok(())
    } else {
        Err(Invalid::new(
            "",
            format!(
                "{who} reads {}: add it as an input of the entry",
                topic.name
            ),
        ))
    }
}

/// Why the executor released a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// The period elapsed (a periodic process), or the trigger arrived (a triggered one).
    Release,
    /// A periodic process's input was notified between two releases: it may take what came,
    /// and its timers do not advance.
    Input,
    /// A triggered process's trigger did not arrive within its deadline.
    Late,
}

/// A port failed, or a message was not what its topic carries.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{topic}: {what}")]
pub struct PortError {
    /// The topic.
    pub topic: &'static str,
    /// What failed.
    pub what: String,
}

/// Why a step failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StepError {
    /// A port failed.
    #[error("port {0}")]
    Port(#[from] PortError),
    /// The process cannot go on.
    #[error("{0}")]
    Process(String),
}

/// A frame as a step reads it: its header and its pixels (rows `header.stride_bytes` apart),
/// borrowed from the executor until the inbox is used again (in shared memory on the realtime
/// executor: no copy is made).
#[derive(Debug, Clone, Copy)]
pub struct FrameRef<'a> {
    /// The frame's header.
    pub header: FrameHeader,
    /// Its pixels.
    pub pixels: &'a [u8],
}

/// What a step reads: the messages waiting on its inputs, oldest first.
pub trait Inbox {
    /// The next message waiting on `topic`; `None` when nothing waits or the graph does not
    /// connect it.
    fn next<T: Message>(&mut self, topic: Topic) -> Result<Option<T>, PortError>;
    /// Refuses the message last taken from `topic` (counted under `reason` in the health
    /// report).
    fn reject(&mut self, topic: Topic, reason: RejectReason);
    /// Messages on `topic` refused so far, by the input checks and by the process.
    fn rejected_total(&self, topic: Topic) -> u64;
    /// The newest frame on the frame topic `topic` that the step has not yet taken (older
    /// ones are skipped: a frame topic never queues); `None` when no new frame came or the
    /// graph does not connect it.
    fn frame(&mut self, topic: Topic) -> Result<Option<FrameRef<'_>>, PortError>;
}

/// Where a step writes.
pub trait Outbox {
    /// Sends `msg` on `topic` (an output the process declared); stamps and seals it as the
    /// realtime port does.
    fn send<T: Message>(&mut self, topic: Topic, msg: T) -> Result<(), PortError>;
    /// Sends a frame of `len` bytes on the frame topic `topic`: `write` fills the header and
    /// every pixel in place (in a loaned shared-memory sample on the realtime executor) and
    /// returns `false` to send nothing. `Ok(false)` when nothing was sent; an error when no
    /// frame could be loaned (every sample is still held by readers) or the port failed.
    fn send_frame(
        &mut self,
        topic: Topic,
        len: usize,
        write: impl FnOnce(&mut FrameHeader, &mut [u8]) -> bool,
    ) -> Result<bool, PortError>;
    /// The executor's clock now (CLOCK_MONOTONIC, or the virtual time of the step): when a
    /// process must say when something it drove happened, after the step's release.
    fn clock_ns(&self) -> u64;
}

/// A graph process, as both executors run it.
pub trait Process: Sized {
    /// The graph's `kind` of the process.
    const KIND: &'static str;
    /// What its `[process.params]` table holds.
    type Params: serde::de::DeserializeOwned + Validate + Clone;
    /// What it reads and writes.
    const PORTS: Ports;

    /// The process in its start state, from checked params and its graph entry.
    fn new(params: &Self::Params, entry: &ProcessSpec) -> Result<Self, Invalid>;

    /// One release at `now_ns` (the executor's clock: monotonic, or virtual): takes what waits
    /// in `inbox`, sends on `out`. `Ok(Flow::Stop)` ends the process (its job is done).
    fn step(
        &mut self,
        wake: Wake,
        now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<crate::Flow, StepError>;

    /// How long a triggered process waits for its trigger before it is released
    /// [`Wake::Late`]: the entry's `deadline` unless the process says otherwise.
    fn release_deadline(&self, entry: &ProcessSpec) -> Option<std::time::Duration> {
        entry.deadline
    }

    /// The largest frame, in bytes, the process sends on the frame output `topic` (the size
    /// the realtime executor opens the frame service for); 0 for a process without one.
    fn frame_bytes(&self, _topic: Topic) -> usize {
        0
    }

    /// The per-stage timings the health report carries (`Health::stage_ns`), ns; none by
    /// default.
    fn stage_ns(&self) -> [u32; 8] {
        [0; 8]
    }

    /// The state the heartbeat reports (a late trigger is the process's to judge: the
    /// actuator's servo cycle runs without one by design).
    fn state(&self) -> ProcessState {
        ProcessState::Running
    }

    /// Called once when the executor stops the process.
    fn stop(&mut self) {}
}

/// The virtual-clock executor's inbox of one process: messages delivered to it and not yet
/// taken, in delivery order.
#[derive(Debug, Default)]
pub struct Mailbox {
    waiting: VecDeque<(&'static str, AnyMessage)>,
    /// The newest frame delivered per frame topic, its buffer reused; `true` once taken.
    frames: Vec<(&'static str, FrameHeader, Vec<u8>, bool)>,
    /// Messages refused by the process, per [`RejectReason`] code.
    pub rejected: [u64; 8],
}

impl Mailbox {
    /// An empty mailbox with room for `capacity` messages before it allocates.
    pub fn with_capacity(capacity: usize) -> Self {
        Mailbox {
            waiting: VecDeque::with_capacity(capacity),
            frames: Vec::new(),
            rejected: [0; 8],
        }
    }

    /// Delivers a frame on `topic`, replacing one not yet taken (a frame topic keeps only the
    /// newest); its pixels are copied into a buffer the mailbox reuses.
    pub fn deliver_frame(&mut self, topic: &'static str, header: FrameHeader, pixels: &[u8]) {
        let slot = match self.frames.iter().position(|f| f.0 == topic) {
            Some(i) => &mut self.frames[i],
            None => {
                self.frames.push((topic, header, Vec::new(), true));
                self.frames.last_mut().expect("just pushed")
            }
        };
        slot.1 = header;
        slot.2.clear();
        slot.2.extend_from_slice(pixels);
        slot.3 = false;
    }

    /// A frame waits on `topic`, not yet taken.
    pub fn has_frame(&self, topic: &str) -> bool {
        self.frames.iter().any(|f| f.0 == topic && !f.3)
    }

    /// Delivers `msg` on `topic`.
    pub fn deliver(&mut self, topic: &'static str, msg: AnyMessage) {
        self.waiting.push_back((topic, msg));
    }

    /// Messages waiting.
    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    /// Nothing waits.
    pub fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }
}

impl Inbox for Mailbox {
    fn next<T: Message>(&mut self, topic: Topic) -> Result<Option<T>, PortError> {
        let Some(i) = self.waiting.iter().position(|(t, _)| *t == topic.name) else {
            return Ok(None);
        };
        let (_, msg) = self.waiting.remove(i).expect("position is in range");
        T::unwrap(&msg).map(Some).ok_or_else(|| PortError {
            topic: topic.name,
            what: format!(
                "delivered a {} where the process reads {}",
                msg.type_name(),
                T::TYPE_NAME
            ),
        })
    }

    fn reject(&mut self, _topic: Topic, reason: RejectReason) {
        self.rejected[reason.code() as usize % 8] += 1;
    }

    /// Every refusal of this mailbox: a mailbox does not check messages itself, so these are
    /// the process's own, whatever their topic.
    fn rejected_total(&self, _topic: Topic) -> u64 {
        self.rejected.iter().sum()
    }

    fn frame(&mut self, topic: Topic) -> Result<Option<FrameRef<'_>>, PortError> {
        Ok(self
            .frames
            .iter_mut()
            .find(|f| f.0 == topic.name && !f.3)
            .map(|f| {
                f.3 = true;
                FrameRef {
                    header: f.1,
                    pixels: &f.2,
                }
            }))
    }
}

/// The virtual-clock executor's outbox: what one step sent, in order, stamped as the
/// realtime port stamps (a sequence per topic from 1, `publish_ns` the step's time; the origin
/// kept) and sealed.
#[derive(Debug, Default)]
pub struct Sent {
    /// (topic, message), in send order.
    pub messages: Vec<(&'static str, AnyMessage)>,
    /// The time of the step being run, virtual ns: the `publish_ns` of what it sends.
    pub now_ns: u64,
    /// The frames the step sent: (topic, header); their pixels are [`Sent::pixels`].
    pub frames: Vec<(&'static str, FrameHeader)>,
    /// The pixels of the last frame sent (a buffer reused from step to step).
    pub pixels: Vec<u8>,
    seqs: Vec<(&'static str, u64)>,
}

impl Sent {
    /// An empty outbox with room for `capacity` messages before it allocates.
    pub fn with_capacity(capacity: usize) -> Self {
        Sent {
            messages: Vec::with_capacity(capacity),
            now_ns: 0,
            frames: Vec::new(),
            pixels: Vec::new(),
            seqs: Vec::with_capacity(capacity),
        }
    }

    /// Clears the messages of the last step and sets the time of the next one.
    pub fn begin(&mut self, now_ns: u64) {
        self.messages.clear();
        self.frames.clear();
        self.now_ns = now_ns;
    }

    fn next_seq(&mut self, topic: &'static str) -> u64 {
        let seq = match self.seqs.iter_mut().find(|(t, _)| *t == topic) {
            Some((_, n)) => n,
            None => {
                self.seqs.push((topic, 0));
                &mut self.seqs.last_mut().expect("just pushed").1
            }
        };
        *seq += 1;
        *seq
    }
}

impl Outbox for Sent {
    fn send<T: Message>(&mut self, topic: Topic, mut msg: T) -> Result<(), PortError> {
        let seq = self.next_seq(topic.name);
        let stamp = msg.stamp_mut();
        stamp.seq = seq;
        stamp.publish_ns = self.now_ns;
        msg.seal_if_sealed();
        self.messages.push((topic.name, msg.wrap()));
        Ok(())
    }

    fn send_frame(
        &mut self,
        topic: Topic,
        len: usize,
        write: impl FnOnce(&mut FrameHeader, &mut [u8]) -> bool,
    ) -> Result<bool, PortError> {
        self.pixels.resize(len, 0);
        let mut header = FrameHeader::default();
        if !write(&mut header, &mut self.pixels) {
            return Ok(false);
        }
        header.stamp.seq = self.next_seq(topic.name);
        header.stamp.publish_ns = self.now_ns;
        self.frames.retain(|f| f.0 != topic.name);
        self.frames.push((topic.name, header));
        Ok(true)
    }

    fn clock_ns(&self) -> u64 {
        self.now_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use shm_types::service;
    use shm_types::{PhaseEvent, SlipState};

    #[test]
    fn a_mailbox_gives_each_topic_its_messages_in_order() {
        let mut m = Mailbox::default();
        let mut a = SlipState::zeroed();
        a.setpoint_n = 1.0;
        let mut b = a;
        b.setpoint_n = 2.0;
        m.deliver(service::SLIP_STATE.name, a.wrap());
        m.deliver(service::PHASE.name, PhaseEvent::zeroed().wrap());
        m.deliver(service::SLIP_STATE.name, b.wrap());
        let first: Option<SlipState> = m.next(service::SLIP_STATE).unwrap();
        let second: Option<SlipState> = m.next(service::SLIP_STATE).unwrap();
        assert_eq!(first.map(|s| s.setpoint_n), Some(1.0));
        assert_eq!(second.map(|s| s.setpoint_n), Some(2.0));
        assert!(m.next::<SlipState>(service::SLIP_STATE).unwrap().is_none());
        assert_eq!(m.len(), 1);
    }

    #[test]
    fn a_message_of_the_wrong_type_is_an_error_not_a_reinterpretation() {
        let mut m = Mailbox::default();
        m.deliver(service::SLIP_STATE.name, PhaseEvent::zeroed().wrap());
        let e = m.next::<SlipState>(service::SLIP_STATE).unwrap_err();
        assert!(e.what.contains("PhaseEvent"), "{e}");
    }
}
