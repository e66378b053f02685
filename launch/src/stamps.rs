//! Hop and chain latency from the stamps of a running graph, read-only, with the supervisor's
//! own matcher ([`Latencies`]): read-only subscribers of any message type ([`open`]) feed it
//! stamps. `deftgrip top` shows the percentiles live; the run observer keeps every chain
//! latency for the report's histograms.

use anyhow::Result;
use iceoryx2::prelude::ZeroCopySend;
use runtime::{FrameInput, Input, Node};
use shm_types::service::{Payload, Topic};
use shm_types::{Message, Stamp};

pub use supervisor::latency::{Latencies, Span};

/// Messages remembered per topic to match origins: an observer polls every few tens of
/// milliseconds, so a quarter of the supervisor's ring is plenty.
pub const RING: usize = 256;

/// Reads the stamps of one topic, whatever its message type.
pub trait StampSource {
    /// Every stamp that arrived since the last call.
    fn drain(&mut self, now_ns: u64, out: &mut Vec<Stamp>) -> Result<()>;
}

struct Typed<T: Message + ZeroCopySend>(Input<T>);

impl<T: Message + ZeroCopySend> StampSource for Typed<T> {
    fn drain(&mut self, now_ns: u64, out: &mut Vec<Stamp>) -> Result<()> {
        while let Some(m) = self.0.receive(now_ns)? {
            out.push(*m.stamp());
        }
        Ok(())
    }
}

struct Frames(FrameInput);

impl StampSource for Frames {
    fn drain(&mut self, now_ns: u64, out: &mut Vec<Stamp>) -> Result<()> {
        if let Some(frame) = self.0.latest(now_ns)? {
            out.push(frame.user_header().stamp);
        }
        Ok(())
    }
}

fn typed<T: Message + ZeroCopySend>(node: &Node, topic: Topic) -> Result<Box<dyn StampSource>> {
    Ok(Box::new(Typed(Input::<T>::new(node, topic, None)?)))
}

/// A read-only subscriber of `topic` that yields the stamps of its messages (frames: the newest
/// frame's header at each call).
pub fn open(node: &Node, topic: Topic) -> Result<Box<dyn StampSource>> {
    Ok(match topic.payload {
        Payload::Frame => Box::new(Frames(FrameInput::new(node, topic, None)?)),
        Payload::Message(name) => {
            shm_types::with_message_type!(name, T => typed::<T>(node, topic)?,
            else anyhow::bail!("topic {}: unknown message type {name}", topic.name))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::graph::Graph;
    use supervisor::Plan;

    fn stamp(origin_ns: u64, publish_ns: u64, source: u32) -> Stamp {
        Stamp {
            seq: 1,
            origin_ns,
            publish_ns,
            source,
            epoch: 1,
        }
    }

    #[test]
    fn a_hop_and_its_chain_are_measured_from_the_same_origin() {
        // The smoke graph: producer (node 0) → smoke/ping → consumer (node 1) → smoke/pong,
        // chain "ping → echo" with a 5 ms budget, consumer deadline 100 ms.
        let graph = Graph::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/graphs/smoke.toml"
        )))
        .unwrap();
        let plan = Plan::new(&graph).unwrap();
        let mut l = Latencies::new(&plan, RING);
        let ping = plan
            .topics
            .iter()
            .position(|t| t.name == "smoke/ping")
            .unwrap();
        let pong = plan
            .topics
            .iter()
            .position(|t| t.name == "smoke/pong")
            .unwrap();
        assert!(l.observe(ping, &stamp(1_000, 2_000, 0)).is_empty());
        // Pong published 7 ms after the ping: the hop takes 7 ms (< 100 ms), the chain
        // 7.001 ms from the origin (> 5 ms): one chain miss.
        let m = l.observe(pong, &stamp(1_000, 7_002_000, 1));
        let chain = m.iter().find(|m| m.kind == Span::Chain).unwrap();
        assert_eq!((chain.latency_ns, chain.miss), (7_001_000, true));
        let hop = m
            .iter()
            .find(|m| m.kind == Span::Hop && plan.hops[m.index].to == pong)
            .unwrap();
        assert_eq!((hop.latency_ns, hop.miss), (7_000_000, false));
        assert_eq!(l.chains()[0].misses, 1);
        // A pong whose origin never passed smoke/ping ends no chain.
        assert!(
            l.observe(pong, &stamp(5_000, 9_000_000, 1))
                .iter()
                .all(|m| m.kind != Span::Chain)
        );
    }
}
