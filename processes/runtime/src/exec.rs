//! The realtime executor of the [process contract](crate::contract): one OS process per graph
//! entry, an iceoryx2 port per declared input the graph connects and per output, the
//! periodic or triggered loop of [`crate::cycle`] the entry's release asks for, and the
//! heartbeat and health reports.
//!
//! A process binary is one line:
//!
//! ```text
//! fn main() -> std::process::ExitCode {
//!     runtime::exec::main::<slip::process::Slip>()
//! }
//! ```

use std::any::Any;
use std::process::ExitCode;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ZeroCopySend;
use shm_types::service::{Payload, Topic};
use shm_types::{FrameHeader, Message, RejectReason};

use crate::contract::{FrameRef, Inbox, Outbox, PortError, Process, StepError, Wake};
use crate::cycle::{Flow, loop_stats, run_periodic, run_triggered};
use crate::liveness::Liveness;
use crate::node::{Ipc, Node};
use crate::port::Frame;
use crate::process::ProcessCtx;
use crate::{
    FrameInput, FrameOutput, Input, InputCounts, OpenError, Output, ReceiveError, Release,
    RuntimeError, SendError, monotonic_ns,
};

/// Runs process type `P` as the graph entry named on the command line, until its step stops
/// it, SIGTERM or SIGINT.
pub fn main<P: Process>() -> ExitCode {
    crate::process::main(P::KIND, |ctx| run::<P>(&ctx))
}

/// An input port of any message type.
trait AnyInput {
    fn topic(&self) -> &Topic;
    fn listener(&self) -> &Listener<Ipc>;
    /// Receives the next message into `slot`, an `Option<T>` of the port's type.
    fn receive_into(&self, now_ns: u64, slot: &mut dyn Any) -> Result<(), ReceiveError>;
    fn reject(&self, reason: RejectReason);
    fn counts(&self) -> InputCounts;
    /// The newest frame, for a frame input.
    fn latest_frame(&self, _now_ns: u64) -> Result<Option<Frame>, ReceiveError> {
        Err(ReceiveError::WrongPayload {
            service: self.topic().name.to_string(),
            read: "a frame",
            carries: "messages",
        })
    }
}

impl<T: Message + ZeroCopySend> AnyInput for Input<T> {
    fn topic(&self) -> &Topic {
        Input::topic(self)
    }
    fn listener(&self) -> &Listener<Ipc> {
        Input::listener(self)
    }
    fn receive_into(&self, now_ns: u64, slot: &mut dyn Any) -> Result<(), ReceiveError> {
        let slot = slot
            .downcast_mut::<Option<T>>()
            .ok_or_else(|| ReceiveError::WrongPayload {
                service: self.topic().name.to_string(),
                read: "another message type",
                carries: T::TYPE_NAME,
            })?;
        *slot = self.receive(now_ns)?;
        Ok(())
    }
    fn reject(&self, reason: RejectReason) {
        Input::reject(self, reason);
    }
    fn counts(&self) -> InputCounts {
        Input::counts(self)
    }
}

/// A frame input: read with [`AnyInput::latest_frame`], never as a message.
struct FramePort {
    topic: Topic,
    input: FrameInput,
}

impl AnyInput for FramePort {
    fn topic(&self) -> &Topic {
        &self.topic
    }
    fn listener(&self) -> &Listener<Ipc> {
        self.input.listener()
    }
    fn receive_into(&self, _now_ns: u64, _slot: &mut dyn Any) -> Result<(), ReceiveError> {
        Err(ReceiveError::WrongPayload {
            service: self.topic.name.to_string(),
            read: "a message",
            carries: "frames",
        })
    }
    fn reject(&self, reason: RejectReason) {
        self.input.reject(reason);
    }
    fn counts(&self) -> InputCounts {
        self.input.counts()
    }
    fn latest_frame(&self, now_ns: u64) -> Result<Option<Frame>, ReceiveError> {
        self.input.latest(now_ns)
    }
}

/// An output port of any message type, or of frames.
trait AnyOutput {
    fn topic(&self) -> &Topic;
    /// Sends `msg`, a `T` of the port's type.
    fn send_from(&mut self, msg: &dyn Any) -> Result<(), SendError>;
    /// The frame publisher, for a frame output.
    fn frames(&mut self) -> Option<&mut FrameOutput> {
        None
    }
}

/// A frame output.
struct FrameSink {
    topic: Topic,
    output: FrameOutput,
}

impl AnyOutput for FrameSink {
    fn topic(&self) -> &Topic {
        &self.topic
    }
    fn send_from(&mut self, _msg: &dyn Any) -> Result<(), SendError> {
        Err(SendError::WrongPayload {
            service: self.topic.name.to_string(),
            sent: "a message",
            carries: "frames",
        })
    }
    fn frames(&mut self) -> Option<&mut FrameOutput> {
        Some(&mut self.output)
    }
}

impl<T: Message + ZeroCopySend> AnyOutput for Output<T> {
    fn topic(&self) -> &Topic {
        Output::topic(self)
    }
    fn send_from(&mut self, msg: &dyn Any) -> Result<(), SendError> {
        let msg = msg
            .downcast_ref::<T>()
            .ok_or_else(|| SendError::WrongPayload {
                service: self.topic().name.to_string(),
                sent: "another message type",
                carries: T::TYPE_NAME,
            })?;
        self.send(*msg).map(|_| ())
    }
}

fn message_type(topic: &Topic) -> Result<&'static str, OpenError> {
    match topic.payload {
        Payload::Message(name) => Ok(name),
        _ => Err(OpenError::FrameTopic {
            service: topic.name.to_string(),
        }),
    }
}

/// Opens an input of a graph process: only the graph's processes are heard, and of its siblings
/// only the `producers` of the topic (DESIGN §5).
fn open_input(
    node: &Node,
    topic: Topic,
    max_age: Option<Duration>,
    producers: Vec<String>,
) -> Result<Box<dyn AnyInput>, OpenError> {
    if topic.payload == Payload::Frame {
        return Ok(Box::new(FramePort {
            topic,
            input: FrameInput::from_producers(node, topic, max_age, producers)?,
        }));
    }
    let name = message_type(&topic)?;
    shm_types::with_message_type!(name, T => {
        Ok(Box::new(Input::<T>::from_producers(node, topic, max_age, producers)?) as Box<dyn AnyInput>)
    }, else Err(OpenError::UnknownType {
        service: topic.name.to_string(),
        type_name: name,
    }))
}

fn open_output(
    node: &Node,
    topic: Topic,
    frame_bytes: usize,
) -> Result<Box<dyn AnyOutput>, OpenError> {
    if topic.payload == Payload::Frame {
        return Ok(Box::new(FrameSink {
            topic,
            output: FrameOutput::new(node, topic, frame_bytes)?,
        }));
    }
    let name = message_type(&topic)?;
    shm_types::with_message_type!(name, T => {
        Ok(Box::new(Output::<T>::new(node, topic)?) as Box<dyn AnyOutput>)
    }, else Err(OpenError::UnknownType {
        service: topic.name.to_string(),
        type_name: name,
    }))
}

/// The inputs of one process at one release, as its step's [`Inbox`]. The ports are shared
/// (an input receives through `&self`), so the loop's WaitSet keeps its listeners attached.
struct Inputs<'a> {
    ports: &'a [Box<dyn AnyInput>],
    now_ns: u64,
    /// The frame the step took, held (in shared memory) until the step ends.
    frame: Option<Frame>,
}

fn port_error(topic: &Topic, e: &dyn std::error::Error) -> PortError {
    PortError {
        topic: topic.name,
        what: e.to_string(),
    }
}

impl Inbox for Inputs<'_> {
    fn next<T: Message>(&mut self, topic: Topic) -> Result<Option<T>, PortError> {
        let Some(input) = self.ports.iter().find(|i| *i.topic() == topic) else {
            return Ok(None);
        };
        let mut slot: Option<T> = None;
        input
            .receive_into(self.now_ns, &mut slot)
            .map_err(|e| port_error(&topic, &e))?;
        Ok(slot)
    }

    fn reject(&mut self, topic: Topic, reason: RejectReason) {
        if let Some(input) = self.ports.iter().find(|i| *i.topic() == topic) {
            input.reject(reason);
        }
    }

    fn rejected_total(&self, topic: Topic) -> u64 {
        self.ports
            .iter()
            .find(|i| *i.topic() == topic)
            .map_or(0, |i| i.counts().rejected_total())
    }

    fn frame(&mut self, topic: Topic) -> Result<Option<FrameRef<'_>>, PortError> {
        let Some(input) = self.ports.iter().find(|i| *i.topic() == topic) else {
            return Ok(None);
        };
        let newest = input
            .latest_frame(self.now_ns)
            .map_err(|e| port_error(&topic, &e))?;
        if newest.is_none() {
            return Ok(None);
        }
        self.frame = newest;
        Ok(self.frame.as_ref().map(|f| FrameRef {
            header: *f.user_header(),
            pixels: f.payload(),
        }))
    }
}

/// The outputs of one process, as its step's [`Outbox`]: those its entry lists, open.
struct Outputs {
    open: Vec<Box<dyn AnyOutput>>,
    declared: &'static [Topic],
}

impl Outputs {
    /// The open port of `topic`; `None` for a declared output the entry does not list.
    fn port(&mut self, topic: &Topic) -> Result<Option<&mut Box<dyn AnyOutput>>, PortError> {
        if let Some(i) = self.open.iter().position(|o| o.topic() == topic) {
            return Ok(Some(&mut self.open[i]));
        }
        if self.declared.contains(topic) {
            return Ok(None);
        }
        Err(PortError {
            topic: topic.name,
            what: "not an output the process declared".into(),
        })
    }
}

impl Outbox for Outputs {
    fn send<T: Message>(&mut self, topic: Topic, msg: T) -> Result<(), PortError> {
        match self.port(&topic)? {
            Some(port) => port.send_from(&msg).map_err(|e| port_error(&topic, &e)),
            None => Ok(()),
        }
    }

    fn send_frame(
        &mut self,
        topic: Topic,
        len: usize,
        write: impl FnOnce(&mut FrameHeader, &mut [u8]) -> bool,
    ) -> Result<bool, PortError> {
        let Some(port) = self.port(&topic)? else {
            return Ok(false);
        };
        let frames = port.frames().ok_or_else(|| PortError {
            topic: topic.name,
            what: "sent a frame on a message topic".into(),
        })?;
        frames
            .publish(len, write)
            .map(|stamp| stamp.is_some())
            .map_err(|e| port_error(&topic, &e))
    }

    fn clock_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// Whether a message on `topic` releases `P` (its declared port says so).
fn wakes<P: Process>(topic: &Topic) -> bool {
    P::PORTS.input(topic).is_some_and(|p| p.wakes)
}

/// Runs `P` as `ctx`'s graph entry.
pub fn run<P: Process>(ctx: &ProcessCtx) -> Result<(), RuntimeError> {
    let params: P::Params = ctx.checked_params()?;
    let located = |what: String| {
        RuntimeError::Process(format!(
            "{}: process \"{}\": {what}",
            ctx.graph.path.display(),
            ctx.spec.name
        ))
    };
    P::PORTS.check(&ctx.spec).map_err(located)?;
    let mut process = P::new(&params, &ctx.spec).map_err(|e| located(format!("params: {e}")))?;
    let release_deadline = process.release_deadline(&ctx.spec);
    let inputs: Vec<Box<dyn AnyInput>> = ctx
        .spec
        .inputs
        .iter()
        .map(|i| {
            let producers = ctx
                .graph
                .processes
                .iter()
                .filter(|p| p.outputs.contains(&i.topic))
                .map(|p| p.name.clone())
                .collect();
            open_input(&ctx.node, i.topic, i.max_age, producers)
        })
        .collect::<Result<_, _>>()?;
    // Only the outputs the entry lists are opened (a real arm's entry leaves out the world's
    // drive, which it must not hold); a send on a declared output the graph does not connect
    // goes nowhere, as an unconnected input reads nothing.
    let mut outputs = Outputs {
        open: P::PORTS
            .outputs
            .iter()
            .filter(|t| ctx.spec.outputs.contains(t))
            .map(|t| open_output(&ctx.node, *t, process.frame_bytes(*t)))
            .collect::<Result<_, _>>()?,
        declared: P::PORTS.outputs,
    };
    let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
    let mut stats = loop_stats();
    let mut failure: Option<StepError> = None;
    let mut counts: Vec<InputCounts> = Vec::with_capacity(inputs.len());

    let mut step = |wake: Wake, now_ns: u64, stats: &crate::LoopStats| -> Flow {
        let mut inbox = Inputs {
            ports: &inputs,
            now_ns,
            frame: None,
        };
        let flow = match process.step(wake, now_ns, &mut inbox, &mut outputs) {
            Ok(flow) => flow,
            Err(e) => {
                failure = Some(e);
                return Flow::Stop;
            }
        };
        if wake != Wake::Input {
            let state = process.state();
            liveness.stage_ns = process.stage_ns();
            counts.clear();
            counts.extend(inputs.iter().map(|i| i.counts()));
            if let Err(e) = liveness.tick(now_ns, state, stats, &counts) {
                failure = Some(StepError::Process(e.to_string()));
                return Flow::Stop;
            }
        }
        flow
    };

    match ctx.spec.release {
        Release::Periodic(period) => {
            let listeners: Vec<&Listener<Ipc>> = inputs
                .iter()
                .filter(|i| wakes::<P>(i.topic()))
                .map(|i| i.listener())
                .collect();
            run_periodic(
                period,
                ctx.spec.deadline,
                &listeners,
                &mut stats,
                |tick, stats| {
                    let wake = if tick.input {
                        Wake::Input
                    } else {
                        Wake::Release
                    };
                    step(wake, monotonic_ns(), stats)
                },
            )?;
        }
        Release::Trigger(trigger) => {
            let deadline = release_deadline.ok_or_else(|| {
                located(format!(
                    "a process triggered by {} needs a deadline (what counts as its trigger being late)",
                    trigger.name
                ))
            })?;
            let trigger_at = inputs
                .iter()
                .position(|i| *i.topic() == trigger)
                .expect("checked against the ports");
            let others: Vec<&Listener<Ipc>> = inputs
                .iter()
                .enumerate()
                .filter(|(i, p)| *i != trigger_at && wakes::<P>(p.topic()))
                .map(|(_, p)| p.listener())
                .collect();
            run_triggered(
                inputs[trigger_at].listener(),
                deadline,
                &others,
                &mut stats,
                |tick, stats| {
                    let wake = if tick.timed_out {
                        Wake::Late
                    } else {
                        Wake::Release
                    };
                    step(wake, monotonic_ns(), stats)
                },
            )?;
        }
        Release::Free => {
            return Err(located(
                "needs a period or a trigger in the graph file".into(),
            ));
        }
    }
    if let Some(e) = failure {
        return Err(located(e.to_string()));
    }
    process.stop();
    tracing::info!(
        process = %ctx.spec.name,
        "stopped after {} releases, {} deadline misses",
        stats.loop_count, stats.deadline_misses
    );
    Ok(())
}
