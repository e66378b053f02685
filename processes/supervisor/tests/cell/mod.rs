//! The whole simulated cell for the supervisor-death and full-disk tests: the fault suite's
//! one-object graph (`graphs/pick-faults.toml`), a read-only probe on the phase, the world's
//! truth and the actuator's state, and what was seen on them. Time bounds only stop hung
//! tests.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use runtime::{Input, Node, monotonic_ns};
use shm_types::{ActuatorState, Phase, PhaseEvent, WorldTruth, service};

use crate::common::Cell;

/// The cell's graph.
pub const GRAPH: &str = include_str!("../graphs/pick-faults.toml");

/// The graph with the supervisor's settings of the fault suite (`stall_ms` 1000, `hang_ms`
/// 3000, so that a loaded machine does not stall the cell) and `extra` appended.
pub fn graph(extra: &str) -> String {
    let mut text = GRAPH.replacen(
        "job = [\"grasp\"]\n",
        "job = [\"grasp\"]\nstall_ms = 1000\nhang_ms = 3000\n",
        1,
    );
    text.push_str(extra);
    text
}

/// A running cell and what its probe saw.
pub struct Pick {
    pub cell: Cell,
    pub sup: Option<Child>,
    pub probe: Option<Node>,
    phase: Option<Input<PhaseEvent>>,
    truth: Option<Input<WorldTruth>>,
    actuator: Option<Input<ActuatorState>>,
    /// Every truth flag seen so far.
    pub flags_seen: u32,
    pub last_truth: Option<WorldTruth>,
    /// Phases entered, in order.
    pub phases: Vec<Phase>,
    /// Every actuator state, with the CLOCK_MONOTONIC time it was read.
    pub actuator_states: Vec<(u64, ActuatorState)>,
}

impl Pick {
    /// Writes `graph_text`, opens the probe and starts the supervisor on it with `extra` args.
    pub fn start(cell: Cell, graph_text: &str, extra: &[&str]) -> Pick {
        let graph = cell.graph("pick.toml", graph_text);
        let probe = Node::open(&cell.prefix, "probe", 90).unwrap();
        let phase = Input::new(&probe, service::PHASE, None).unwrap();
        let truth = Input::new(&probe, service::WORLD_TRUTH, None).unwrap();
        let actuator = Input::new(&probe, service::ACTUATOR_STATE, None).unwrap();
        let sup = cell.supervisor(&graph, "run", extra);
        Pick {
            cell,
            sup: Some(sup),
            probe: Some(probe),
            phase: Some(phase),
            truth: Some(truth),
            actuator: Some(actuator),
            flags_seen: 0,
            last_truth: None,
            phases: Vec::new(),
            actuator_states: Vec::new(),
        }
    }

    /// Reads what arrived.
    pub fn poll(&mut self) {
        let now = monotonic_ns();
        if let Some(truth) = &self.truth {
            while let Ok(Some(t)) = truth.receive(now) {
                self.flags_seen |= t.flags;
                self.last_truth = Some(t);
            }
        }
        if let Some(actuator) = &self.actuator {
            while let Ok(Some(a)) = actuator.receive(now) {
                self.actuator_states.push((now, a));
            }
        }
        if let Some(phase) = &self.phase {
            while let Ok(Some(p)) = phase.receive(now) {
                if let Ok(ph) = Phase::try_from(p.to) {
                    self.phases.push(ph);
                }
            }
        }
    }

    /// Watches the cell for `d`.
    pub fn watch(&mut self, d: Duration) {
        let until = Instant::now() + d;
        while Instant::now() < until {
            self.poll();
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Watches until `phase` was entered; `false` after `limit`.
    pub fn until_phase(&mut self, phase: Phase, limit: Duration) -> bool {
        let until = Instant::now() + limit;
        while !self.phases.contains(&phase) {
            if Instant::now() >= until {
                return false;
            }
            self.watch(Duration::from_millis(10));
        }
        true
    }

    /// Watches until the supervisor ended; its status, `None` after `limit`.
    pub fn until_exit(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let until = Instant::now() + limit;
        while Instant::now() < until {
            if let Ok(Some(s)) = self.sup.as_mut()?.try_wait() {
                self.poll();
                return Some(s);
            }
            self.watch(Duration::from_millis(10));
        }
        None
    }

    /// Closes the probe: its node and ports are the test's own files in shared memory.
    pub fn close_probe(&mut self) {
        self.phase = None;
        self.truth = None;
        self.actuator = None;
        self.probe = None;
    }

    pub fn held(&self) -> bool {
        self.last_truth
            .is_some_and(|t| t.flags & WorldTruth::HELD != 0)
    }

    pub fn dropped(&self) -> bool {
        self.flags_seen & WorldTruth::DROPPED != 0
    }

    pub fn crushed(&self) -> bool {
        self.flags_seen & (WorldTruth::CRUSHED | WorldTruth::DAMAGED) != 0
    }

    /// The run's event log.
    pub fn events(&self) -> Vec<serde_json::Value> {
        self.cell.events("run")
    }
}

impl Drop for Pick {
    fn drop(&mut self) {
        self.close_probe();
        if let Some(mut sup) = self.sup.take() {
            let _ = sup.kill();
            let _ = sup.wait();
        }
    }
}

/// Files of graph `prefix` (this user's) in the shared-memory folder and in this user's
/// iceoryx2 folder, with their modes.
pub fn graph_files(prefix: &str) -> Vec<(PathBuf, u32)> {
    use std::os::unix::fs::MetadataExt;
    let name = runtime::node::file_prefix(prefix);
    let root = runtime::per_user::ipc_root().unwrap();
    let mut found = Vec::new();
    let mut stack = vec![PathBuf::from(runtime::per_user::SHM_DIR), root];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let path = e.path();
            let Ok(meta) = std::fs::symlink_metadata(&path) else {
                continue;
            };
            if meta.is_dir() {
                stack.push(path);
            } else if e.file_name().to_string_lossy().starts_with(&name) {
                found.push((path, meta.mode() & 0o7777));
            }
        }
    }
    found
}

/// Folders under this user's iceoryx2 folder (the root included), with their modes.
pub fn ipc_folders() -> Vec<(PathBuf, u32)> {
    use std::os::unix::fs::MetadataExt;
    let root = runtime::per_user::ipc_root().unwrap();
    let mut found = Vec::new();
    let mut stack = vec![root];
    while let Some(dir) = stack.pop() {
        if let Ok(meta) = std::fs::symlink_metadata(&dir) {
            found.push((dir.clone(), meta.mode() & 0o7777));
        }
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                stack.push(e.path());
            }
        }
    }
    found
}

/// `true` when `path` is a file of a process binary (`deftgrip`, `deftgrip-<kind>`).
pub fn is_binary(path: &Path) -> bool {
    path.is_file()
        && path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("deftgrip") && !n.ends_with(".d"))
}
