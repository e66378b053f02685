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

/// Prints up to `count` messages of `name` that cells' bridges publish on zenoh (of `cell`
/// only, when given), within `timeout`. The age is against the cell's clock, estimated from
/// the messages' send times ([`crate::remote::CellClock`]).
pub fn run_remote(
    endpoint: &str,
    cell: Option<&str>,
    name: &str,
    count: u64,
    timeout: Duration,
) -> Result<()> {
    use crate::remote::{CellClock, Incoming, Station};
    let Some(topic) = service::find(name) else {
        let known: Vec<_> = service::ALL.iter().map(|t| t.name).collect();
        bail!(
            "unknown service \"{name}\"; known services: {}",
            known.join(", ")
        );
    };
    let mut station = Station::open(endpoint, cell)?;
    let mut clocks: std::collections::HashMap<String, CellClock> = Default::default();
    let until = Instant::now() + timeout;
    let mut printed = 0;
    while printed < count && Instant::now() < until {
        let Some(i) = station.recv(until.saturating_duration_since(Instant::now()))? else {
            break;
        };
        let clock = clocks.entry(i.cell().to_string()).or_default();
        clock.saw_incoming(&i);
        let (cell, t, meta, local_ns) = match &i {
            Incoming::Message {
                cell,
                topic,
                meta,
                local_ns,
                ..
            }
            | Incoming::Frame {
                cell,
                topic,
                meta,
                local_ns,
                ..
            } => (cell, topic, meta, *local_ns),
            Incoming::Status { .. } => continue,
        };
        if *t != topic {
            continue;
        }
        let age_us = clock
            .cell_ns(local_ns)
            .map_or(0, |now| now.saturating_sub(meta.stamp.origin_ns) / 1_000);
        let body = match &i {
            Incoming::Frame { data, .. } => format!("{} ({} bytes)", meta.type_name, data.len()),
            Incoming::Message { msg, .. } => format!("{msg:?}"),
            Incoming::Status { .. } => continue,
        };
        println!(
            "{cell} {} seq {} from node {} age {age_us} µs: {body}",
            t.name, meta.stamp.seq, meta.stamp.source
        );
        printed += 1;
    }
    if printed == 0 {
        bail!(
            "nothing of {name} arrived from {} on {endpoint} within {timeout:?} (is the cell's bridge running, linked to that router, and does it bridge {name}?)",
            cell.map_or_else(|| "any cell".to_string(), |c| format!("cell \"{c}\""))
        );
    }
    Ok(())
}
