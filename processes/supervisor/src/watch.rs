//! The supervisor's read-only view of every topic: one subscriber per topic with the runtime's
//! checks (no `max_age`: the supervisor measures age, it does not refuse it), the range checks
//! of [`supervisor::plausible`], and the command services created before anyone else. Only the
//! supervisor's own children are heard ([`Admission::Children`]); a heartbeat must come from
//! the process it names, or it is refused as forged.

use anyhow::{Result, anyhow, bail};
use iceoryx2::prelude::*;
use runtime::node::{MAX_NODES, MAX_SUBSCRIBERS, Node, buffer_size, max_publishers};
use runtime::{Admission, FrameInput, Input};
use shm_types::service::{Payload, Topic};
use shm_types::{GripDecision, Health, Heartbeat, Message, RejectReason};
use supervisor::Observation;
use supervisor::plausible::Plausible;

/// One watched topic.
pub trait Watch {
    /// Everything that arrived, as observations.
    fn drain(&mut self, now_ns: u64, out: &mut Vec<Observation>);
}

struct Typed<T: Message + ZeroCopySend> {
    index: usize,
    input: Input<T>,
    seen: [u64; RejectReason::COUNT],
    wrap: fn(usize, &T) -> Option<Observation>,
    /// Whether a message claims to be from another process than its publisher `pid`.
    forged: fn(&T, u32) -> bool,
}

impl<T: Message + ZeroCopySend + Plausible> Watch for Typed<T> {
    fn drain(&mut self, now_ns: u64, out: &mut Vec<Observation>) {
        let mut range = 0;
        while let Ok(Some((m, pid))) = self.input.receive_from(now_ns) {
            if (self.forged)(&m, pid) {
                self.input.reject(RejectReason::Foreign);
                continue;
            }
            if !m.plausible() {
                self.input.reject(RejectReason::Range);
                range += 1;
                continue;
            }
            match (self.wrap)(self.index, &m) {
                Some(o) => out.push(o),
                None => out.push(Observation::Message {
                    topic: self.index,
                    stamp: *m.stamp(),
                }),
            }
        }
        let _ = range;
        let counts = self.input.counts();
        for (r, (total, seen)) in counts.rejected.iter().zip(self.seen.iter_mut()).enumerate() {
            if total > seen {
                out.push(Observation::Rejected {
                    topic: self.index,
                    reason: RejectReason::try_from(r as u32).unwrap_or(RejectReason::BadCode),
                    count: total - *seen,
                });
                *seen = *total;
            }
        }
    }
}

struct Frames {
    index: usize,
    input: FrameInput,
}

impl Watch for Frames {
    fn drain(&mut self, now_ns: u64, out: &mut Vec<Observation>) {
        if let Ok(Some(frame)) = self.input.latest(now_ns) {
            out.push(Observation::Message {
                topic: self.index,
                stamp: frame.user_header().stamp,
            });
        }
    }
}

fn typed<T: Message + ZeroCopySend + Plausible>(
    node: &Node,
    topic: Topic,
    index: usize,
    wrap: fn(usize, &T) -> Option<Observation>,
) -> Result<Box<dyn Watch>> {
    checked(node, topic, index, wrap, |_, _| false)
}

fn checked<T: Message + ZeroCopySend + Plausible>(
    node: &Node,
    topic: Topic,
    index: usize,
    wrap: fn(usize, &T) -> Option<Observation>,
    forged: fn(&T, u32) -> bool,
) -> Result<Box<dyn Watch>> {
    Ok(Box::new(Typed {
        index,
        input: Input::<T>::admitting(node, topic, None, Admission::Children)?,
        seen: [0; RejectReason::COUNT],
        wrap,
        forged,
    }))
}

fn plain<T>(_: usize, _: &T) -> Option<Observation> {
    None
}

/// A subscriber for each topic; heartbeats and health reports become their own observations.
pub fn open_all(node: &Node, topics: &[Topic]) -> Result<Vec<Box<dyn Watch>>> {
    let mut out = Vec::with_capacity(topics.len());
    for (i, &t) in topics.iter().enumerate() {
        let w = match t.payload {
            Payload::Frame => Box::new(Frames {
                index: i,
                input: FrameInput::admitting(node, t, None, Admission::Children)?,
            }) as Box<dyn Watch>,
            Payload::Message("deftgrip.Heartbeat.v1") => {
                // The process a heartbeat names must be the one that published it: a hang
                // cannot be hidden by another process beating in its name.
                checked::<Heartbeat>(
                    node,
                    t,
                    i,
                    |_, h| Some(Observation::Heartbeat(*h)),
                    |h, publisher| h.pid != publisher,
                )?
            }
            Payload::Message("deftgrip.Health.v2") => {
                typed::<Health>(node, t, i, |_, h| Some(Observation::Health(*h)))?
            }
            Payload::Message("deftgrip.GripDecision.v1") => {
                typed::<GripDecision>(node, t, i, |topic, d| {
                    Some(Observation::Grip {
                        topic,
                        decision: *d,
                    })
                })?
            }
            Payload::Message(name) => {
                shm_types::with_message_type!(name, T => typed::<T>(node, t, i, plain::<T>)?,
                else bail!("topic {}: the supervisor does not know the type {name}", t.name))
            }
        };
        out.push(w);
    }
    Ok(out)
}

/// A command service held open by the supervisor.
pub struct Held(#[allow(dead_code)] Box<dyn std::any::Any>);

fn create<T: Message + ZeroCopySend>(node: &Node, topic: &Topic) -> Result<Held> {
    let name = node.service_name(topic)?;
    let service = runtime::port::open_retrying(
        node,
        &shm_types::service::full_name(node.prefix(), topic),
        || {
            node.iceoryx()
                .service_builder(&name)
                .publish_subscribe::<T>()
                .max_publishers(max_publishers(topic))
                .max_subscribers(MAX_SUBSCRIBERS)
                .max_nodes(MAX_NODES)
                .subscriber_max_buffer_size(buffer_size(topic))
                .history_size(0)
                .open_or_create()
        },
    )
    .map_err(|e| anyhow!("command service {}: {e}", topic.name))?;
    let admitted = service.static_config().max_publishers();
    if admitted != 1 {
        bail!(
            "command service \"{}\" was created by someone else and admits {admitted} publishers instead of exactly one; refusing to run (stop whatever created it and remove it)",
            topic.name
        );
    }
    Ok(Held(Box::new(service)))
}

/// Creates (or opens and checks) every command service with exactly one publisher admitted,
/// so that a rogue process cannot create one first admitting more.
pub fn create_commands(node: &Node, topics: &[Topic]) -> Result<Vec<Held>> {
    let mut held = Vec::new();
    for t in topics {
        let Payload::Message(name) = t.payload else {
            continue;
        };
        held.push(
            shm_types::with_message_type!(name, T => create::<T>(node, t)?,
            else bail!("command service {}: unknown type {name}", t.name)),
        );
    }
    Ok(held)
}
