//! What the supervisor makes of a graph file: which processes it starts (every one but itself),
//! which binary each runs, which are critical for the object in the hand, the hops and chains it
//! measures, the topics it watches and the command services it creates first.

use runtime::graph::{Graph, OnMiss, ProcessSpec, Release};
use serde::{Deserialize, Serialize};
use shm_types::service::{self, Topic};

/// How a fault of a process is handled besides its restart (DESIGN §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// On the slip path (tactile, slip, grasp), the actuator, the arm or the simulated cell: a
    /// fault orders HOLD and freezes the arm.
    Critical,
    /// Not needed in this configuration (vision and camera when tactile sensing is on, tools):
    /// the graph continues degraded and says so.
    Degradable,
}

/// One process the supervisor starts.
#[derive(Debug, Clone)]
pub struct ProcessPlan {
    /// Node id: index in the graph file.
    pub id: u32,
    /// Name in the graph.
    pub name: String,
    /// Kind in the graph.
    pub kind: String,
    /// Binary it runs: `deftgrip-<kind>`, or `[process.params] binary` (fault fixtures).
    pub binary: String,
    /// Critical or degradable.
    pub role: Role,
    /// CPU asked for.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority asked for.
    pub priority: Option<i32>,
    /// Deadline after each release, nanoseconds.
    pub deadline_ns: Option<u64>,
    /// Period of a periodic process, nanoseconds.
    pub period_ns: Option<u64>,
}

/// One hop: `from` read by `process`, which publishes `to` carrying the same origin stamp.
#[derive(Debug, Clone)]
pub struct HopPlan {
    /// `from → process → to`.
    pub name: String,
    /// Input topic (index into [`Plan::topics`]).
    pub from: usize,
    /// Node id of the process.
    pub process: u32,
    /// Output topic (index into [`Plan::topics`]).
    pub to: usize,
    /// Budget of the age of the newest `from` message when `process` re-publishes a state
    /// on `to` (the input's `state_age`), nanoseconds.
    pub state_budget_ns: Option<u64>,
}

/// One end-to-end budget.
#[derive(Debug, Clone)]
pub struct ChainPlan {
    /// Name in the graph.
    pub name: String,
    /// Topic whose origin stamps start the chain (index into [`Plan::topics`]).
    pub from: usize,
    /// Topic whose publish time ends it (index into [`Plan::topics`]).
    pub to: usize,
    /// Budget, nanoseconds.
    pub budget_ns: u64,
    /// Reaction to a miss.
    pub on_miss: OnMiss,
}

/// Settings of the supervisor, from the `[process.params]` of the graph's `supervisor` entry;
/// every field has a default, so a graph without a supervisor entry is supervised too.
#[derive(Debug, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Processes (names or kinds) whose exit with status 0 ends the job; empty: the job ends
    /// when every process has exited with 0.
    pub job: Vec<String>,
    /// No first heartbeat within this long after a start: hung at start-up, milliseconds.
    pub start_timeout_ms: u64,
    /// Heartbeats paused this long: stalled (safe state for a critical process), milliseconds.
    pub stall_ms: u64,
    /// Heartbeats (or the loop count) stopped this long: hung, killed and restarted, ms.
    pub hang_ms: u64,
    /// First restart delay, milliseconds; doubles with each restart up to `backoff_max_ms`.
    pub backoff_ms: u64,
    /// Largest restart delay, milliseconds.
    pub backoff_max_ms: u64,
    /// Running this long without a fault resets the back-off, milliseconds.
    pub backoff_reset_ms: u64,
    /// Restarts of one process before it is given up.
    pub max_restarts: u32,
    /// SIGTERM to SIGKILL when stopping a process, milliseconds.
    pub stop_grace_ms: u64,
    /// A chain in safe state resumes after this long within budget, milliseconds.
    pub chain_clear_ms: u64,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            job: Vec::new(),
            start_timeout_ms: 10_000,
            stall_ms: 300,
            hang_ms: 1_000,
            backoff_ms: 100,
            backoff_max_ms: 5_000,
            backoff_reset_ms: 10_000,
            max_restarts: 5,
            stop_grace_ms: 2_000,
            chain_clear_ms: 1_000,
        }
    }
}

/// The supervisor's view of a graph.
#[derive(Debug, Clone)]
pub struct Plan {
    /// `[graph] name`.
    pub graph: String,
    /// Isolation prefix.
    pub prefix: String,
    /// The supervisor's own node id (its entry's index, or one past the last process).
    pub supervisor_id: u32,
    /// The supervisor's node name.
    pub supervisor_name: String,
    /// Processes to start, in file order.
    pub processes: Vec<ProcessPlan>,
    /// Topics watched: every output of the graph's processes, then heartbeat and health.
    pub topics: Vec<Topic>,
    /// Hops measured.
    pub hops: Vec<HopPlan>,
    /// Chains measured.
    pub chains: Vec<ChainPlan>,
    /// Command services of the graph, created by the supervisor before anyone else.
    pub commands: Vec<Topic>,
    /// Settings.
    pub settings: Settings,
}

#[derive(Deserialize)]
struct BinaryParam {
    #[serde(default)]
    binary: Option<String>,
}

/// Kinds on the slip path, the actuator, the arm and the simulated cell.
const CRITICAL_KINDS: &[&str] = &["tactile", "slip", "grasp", "actuator", "arm", "world"];
/// Kinds that become critical when the graph has no tactile sensing (vision-only cell).
const VISION_KINDS: &[&str] = &["camera", "vision"];

impl Plan {
    /// Builds the plan of `graph`; an error names the key and line that is wrong.
    pub fn new(graph: &Graph) -> Result<Plan, runtime::ConfigError> {
        let tactile_on = graph.processes.iter().any(|p| p.kind == "tactile");
        let mut settings = Settings::default();
        let mut supervisor: Option<(u32, String)> = None;
        let mut processes = Vec::new();
        for (i, p) in graph.processes.iter().enumerate() {
            if p.kind == "supervisor" {
                settings = graph.params(p)?;
                supervisor = Some((i as u32, p.name.clone()));
                continue;
            }
            let b: BinaryParam = graph.params(p)?;
            let binary = match b.binary {
                None => runtime::spawn::binary_name(&p.kind),
                Some(b) if b.starts_with("deftgrip-") && !b.contains('/') => b,
                Some(b) => {
                    return Err(runtime::ConfigError {
                        path: graph.path.clone(),
                        line: 0,
                        column: 0,
                        key: format!("{}.params.binary", p.name),
                        message: format!(
                            "\"{b}\" is not a deftgrip binary; use a name starting with \"deftgrip-\" without a path"
                        ),
                    });
                }
            };
            let role = if CRITICAL_KINDS.contains(&p.kind.as_str())
                || (!tactile_on && VISION_KINDS.contains(&p.kind.as_str()))
            {
                Role::Critical
            } else {
                Role::Degradable
            };
            processes.push(ProcessPlan {
                id: i as u32,
                name: p.name.clone(),
                kind: p.kind.clone(),
                binary,
                role,
                cpu: p.cpu,
                priority: p.priority,
                deadline_ns: deadline_of(p),
                period_ns: match p.release {
                    Release::Periodic(d) => Some(d.as_nanos() as u64),
                    _ => None,
                },
            });
        }
        let (supervisor_id, supervisor_name) =
            supervisor.unwrap_or((graph.processes.len() as u32, "supervisor".to_string()));

        let mut topics: Vec<Topic> = Vec::new();
        let own = [service::VIOLATION, service::SUPERVISOR_ORDER];
        for p in &graph.processes {
            for t in &p.outputs {
                if !topics.contains(t) && !own.contains(t) {
                    topics.push(*t);
                }
            }
        }
        for t in [service::HEARTBEAT, service::HEALTH] {
            if !topics.contains(&t) {
                topics.push(t);
            }
        }
        let index = |t: &Topic| topics.iter().position(|x| x == t);

        let mut hops = Vec::new();
        for (i, p) in graph.processes.iter().enumerate() {
            for input in &p.inputs {
                for out in p.outputs.iter().filter(|o| input.feeds(o)) {
                    if let (Some(from), Some(to)) = (index(&input.topic), index(out)) {
                        hops.push(HopPlan {
                            name: format!("{} → {} → {}", input.topic.name, p.name, out.name),
                            from,
                            process: i as u32,
                            to,
                            state_budget_ns: input.state_age.map(|d| d.as_nanos() as u64),
                        });
                    }
                }
            }
        }
        let chains = graph
            .chains
            .iter()
            .filter_map(|c| {
                Some(ChainPlan {
                    name: c.name.clone(),
                    from: index(&c.from)?,
                    to: index(&c.to)?,
                    budget_ns: c.budget.as_nanos() as u64,
                    on_miss: c.on_miss,
                })
            })
            .collect();
        let mut commands: Vec<Topic> = graph
            .processes
            .iter()
            .flat_map(|p| p.outputs.iter().chain(p.inputs.iter().map(|i| &i.topic)))
            .filter(|t| t.command)
            .copied()
            .collect();
        commands.push(service::SUPERVISOR_ORDER);
        commands.dedup();
        let mut unique = Vec::new();
        for c in commands {
            if !unique.contains(&c) {
                unique.push(c);
            }
        }
        Ok(Plan {
            graph: graph.name.clone(),
            prefix: graph.prefix.clone(),
            supervisor_id,
            supervisor_name,
            processes,
            topics,
            hops,
            chains,
            commands: unique,
            settings,
        })
    }

    /// Index of the process with node id `id`.
    pub fn by_id(&self, id: u32) -> Option<usize> {
        self.processes.iter().position(|p| p.id == id)
    }

    /// Budget of a hop: the deadline of the process it passes through, if it has one, plus
    /// its period when it is periodic: a periodic process takes an input at its next release,
    /// so its reaction includes up to one period of waiting for it.
    pub fn hop_budget_ns(&self, hop: &HopPlan) -> Option<u64> {
        let p = &self.processes[self.by_id(hop.process)?];
        p.deadline_ns.map(|d| d + p.period_ns.unwrap_or(0))
    }

    /// Index of the process called `name`.
    pub fn by_name(&self, name: &str) -> Option<usize> {
        self.processes.iter().position(|p| p.name == name)
    }

    /// `true` when the process at `index` is one of the job's processes.
    pub fn is_job(&self, index: usize) -> bool {
        let p = &self.processes[index];
        self.settings
            .job
            .iter()
            .any(|j| *j == p.name || *j == p.kind)
    }
}

fn deadline_of(p: &ProcessSpec) -> Option<u64> {
    p.deadline
        .or(match p.release {
            Release::Periodic(d) => Some(d),
            _ => None,
        })
        .map(|d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    pub(crate) const CELL: &str = r#"
[graph]
name = "cell"
prefix = "cell"

[[process]]
name = "supervisor"
kind = "supervisor"
outputs = ["supervisor/order", "supervisor/violation"]
[process.params]
job = ["grasp"]
hang_ms = 500

[[process]]
name = "tactile"
kind = "tactile"
period = "10 ms"
outputs = ["tactile/sample"]

[[process]]
name = "vision"
kind = "vision"
period = "33 ms"
outputs = ["vision/event"]

[[process]]
name = "grasp"
kind = "grasp"
trigger = "tactile/sample"
outputs = ["grasp/grip_command"]
[[process.input]]
service = "tactile/sample"
max_age = "20 ms"
[[process.input]]
service = "vision/event"
[process.params]
binary = "deftgrip-fixture"

[[process.input]]
service = "supervisor/order"

[[chain]]
name = "feel → command"
from = "tactile/sample"
to = "grasp/grip_command"
budget = "30 ms"
on_miss = "safe_state"
"#;

    pub(crate) fn cell() -> Plan {
        let g = Graph::parse(Path::new("cell.toml"), CELL, None, 2).unwrap();
        Plan::new(&g).unwrap()
    }

    #[test]
    fn the_supervisor_entry_is_not_started_and_gives_the_settings() {
        let p = cell();
        let names: Vec<&str> = p.processes.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["tactile", "vision", "grasp"]);
        assert_eq!(
            (p.supervisor_id, p.supervisor_name.as_str()),
            (0, "supervisor")
        );
        assert_eq!(p.settings.hang_ms, 500);
        assert_eq!(p.settings.stall_ms, Settings::default().stall_ms);
        assert!(p.is_job(2) && !p.is_job(0));
    }

    #[test]
    fn vision_is_degradable_when_tactile_sensing_is_on() {
        let p = cell();
        let roles: Vec<Role> = p.processes.iter().map(|p| p.role).collect();
        assert_eq!(roles, [Role::Critical, Role::Degradable, Role::Critical]);
        let vision_only = CELL.replace("kind = \"tactile\"", "kind = \"camera\"");
        let g = Graph::parse(Path::new("c.toml"), &vision_only, None, 2).unwrap();
        let p = Plan::new(&g).unwrap();
        assert_eq!(p.processes[1].role, Role::Critical);
    }

    #[test]
    fn hops_chains_topics_binaries_and_commands_come_from_the_graph() {
        let p = cell();
        let topics: Vec<&str> = p.topics.iter().map(|t| t.name).collect();
        assert_eq!(
            topics,
            [
                "tactile/sample",
                "vision/event",
                "grasp/grip_command",
                "graph/heartbeat",
                "graph/health"
            ]
        );
        let hops: Vec<&str> = p.hops.iter().map(|h| h.name.as_str()).collect();
        assert_eq!(
            hops,
            [
                "tactile/sample → grasp → grasp/grip_command",
                "vision/event → grasp → grasp/grip_command"
            ]
        );
        assert_eq!(
            (p.chains[0].from, p.chains[0].to, p.chains[0].budget_ns),
            (0, 2, 30_000_000)
        );
        assert_eq!(p.processes[0].binary, "deftgrip-tactile");
        assert_eq!(p.processes[2].binary, "deftgrip-fixture");
        assert_eq!(p.processes[0].deadline_ns, Some(10_000_000));
        let commands: Vec<&str> = p.commands.iter().map(|t| t.name).collect();
        assert_eq!(commands, ["supervisor/order", "grasp/grip_command"]);
    }

    #[test]
    fn a_binary_with_a_path_is_refused() {
        let bad = CELL.replace("deftgrip-fixture", "/bin/sh");
        let g = Graph::parse(Path::new("c.toml"), &bad, None, 2).unwrap();
        let e = Plan::new(&g).unwrap_err();
        assert_eq!(e.key, "grasp.params.binary");
    }
}
