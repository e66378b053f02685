//! Sections 3 and 4: vision per stage and in the graph, and the slip response of the
//! multi-process graph on the simulated cell.
//!
//! The graphs are in `perf/graphs/`; their processes are started here with
//! [`runtime::spawn::Children`] (the same binaries and arguments the supervisor uses) and
//! observed read-only through a node of our own. Every latency comes from the stamps the
//! processes wrote, not from when this observer happened to read them.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use runtime::graph::Graph;
use runtime::rt::{self, RtRequest};
use runtime::spawn::Children;
use runtime::{FrameInput, Input, Node, monotonic_ns};
use serde::{Deserialize, Serialize};
use shm_types::{
    ActuatorState, CommandCause, GripCommand, Health, Phase, PhaseEvent, SlipState, TactileSample,
    VisionIndexes, WorldTruth, service,
};

use crate::memory::{Resident, ServiceShm, remove_leftovers, shared_memory};
use runtime::stats::{Latency, Percentiles};

mod slip_bench;
mod vision_bench;

pub use slip_bench::*;
pub use vision_bench::*;

/// The graph's processes, started, stopped on drop.
struct Started {
    children: Children,
    graph: Graph,
}

impl Started {
    fn start(path: &Path) -> Result<Started> {
        let graph = Graph::load(path).map_err(|e| anyhow!("{e}"))?;
        let _ = runtime::node::cleanup_dead_nodes(&graph.prefix);
        remove_leftovers(&graph.prefix);
        let mut children = Children::new(runtime::spawn::bin_dir());
        for p in graph.processes.iter().filter(|p| p.kind != "supervisor") {
            children
                .spawn(&graph, p)
                .map_err(|e| anyhow!("starting {} of {}: {e}", p.name, path.display()))?;
        }
        Ok(Started { children, graph })
    }

    fn stop(mut self) -> Result<()> {
        let exited = self.children.stop_all(Duration::from_secs(3));
        remove_leftovers(&self.graph.prefix);
        let _ = runtime::node::cleanup_dead_nodes(&self.graph.prefix);
        let failed: Vec<String> = exited
            .iter()
            .filter(|(_, code)| !matches!(code, Some(0) | None))
            .map(|(n, c)| format!("{n} exited {c:?}"))
            .collect();
        if failed.is_empty() {
            Ok(())
        } else {
            Err(anyhow!("{}", failed.join(", ")))
        }
    }

    fn check_running(&mut self) -> Result<()> {
        let gone = self.children.reap();
        if gone.is_empty() {
            return Ok(());
        }
        let lines: Vec<String> = self
            .children
            .lines()
            .iter()
            .rev()
            .take(10)
            .map(|l| format!("{l:?}"))
            .collect();
        Err(anyhow!(
            "graph {}: {gone:?} ended early; last output: {lines:?}",
            self.graph.name
        ))
    }
}

fn display(path: &Path) -> String {
    path.display().to_string()
}

/// The frame size of a vision process's params (the rest is vision's own business).
#[derive(Debug, Deserialize)]
struct Dims {
    width_px: u32,
    height_px: u32,
}

/// The graphs folder next to the perf crate (`perf/graphs`), found from the working directory
/// or the binary's location.
pub fn graphs_dir() -> PathBuf {
    let here = PathBuf::from("perf/graphs");
    if here.is_dir() {
        return here;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("graphs")
}
