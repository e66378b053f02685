//! `deftgrip echo SERVICE`: prints the messages of one service of a running graph, read-only,
//! with their stamps and age — what `ros2 topic echo` is to ROS users.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use runtime::graph::Graph;
use runtime::{Input, Node, monotonic_ns};
use shm_types::Message;
use shm_types::service::{self, Payload, Topic};

fn echo_topic<T: Message + iceoryx2::prelude::ZeroCopySend>(
    node: &Node,
    topic: Topic,
    count: u64,
    timeout: Duration,
) -> Result<u64> {
    let input: Input<T> = Input::new(node, topic, None)?;
    let until = Instant::now() + timeout;
    let mut printed = 0;
    while printed < count && Instant::now() < until {
        while let Some(m) = input.receive(monotonic_ns())? {
            let age_us = monotonic_ns().saturating_sub(m.stamp().origin_ns) / 1_000;
            println!(
                "{} seq {} from node {} age {age_us} µs: {m:?}",
                topic.name,
                m.stamp().seq,
                m.stamp().source
            );
            printed += 1;
            if printed >= count {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(printed)
}

/// Prints up to `count` messages of `name` within `timeout`.
pub fn run(graph: &Graph, name: &str, count: u64, timeout: Duration) -> Result<()> {
    let Some(topic) = service::find(name) else {
        let known: Vec<_> = service::ALL.iter().map(|t| t.name).collect();
        bail!(
            "unknown service \"{name}\"; known services: {}",
            known.join(", ")
        );
    };
    let node = Node::open(&graph.prefix, "deftgrip-echo", 999)?;
    let printed = match topic.payload {
        Payload::Frame => bail!("{name} carries frames; echo prints fixed-size messages only"),
        Payload::Message(t) => {
            shm_types::with_message_type!(t, T => echo_topic::<T>(&node, topic, count, timeout)?,
            else bail!("{name} carries {t}, which echo does not know yet"))
        }
    };
    if printed == 0 {
        bail!(
            "nothing arrived on {name} within {timeout:?} (is the graph with prefix \"{}\" running?)",
            graph.prefix
        );
    }
    Ok(())
}
