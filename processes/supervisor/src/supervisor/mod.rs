//! The supervisor's logic: a state machine per process (start, run, stall, hang, death,
//! back-off, restart, stop), the latency of every hop and chain, deadlines from health reports,
//! and the safe state. [`Supervisor::step`] takes what was observed since the last step and
//! returns what to do; it performs no I/O, so it runs the same on the OS clocks and on a
//! [`crate::clock::FakeClock`].

use runtime::graph::OnMiss;
use runtime::rt::ThreadReport;
use serde::Serialize;
use shm_types::{
    BudgetViolation, Health, Heartbeat, ProcessState, RejectReason, SafetyOrder, SafetyOrderKind,
    SafetyReason, Stamp, ViolationKind,
};

use crate::clock::{Clock, iso_utc};
use crate::event::{Event, EventKind, FaultRecord};
use crate::latency::{Latencies, Measured, Span};
use crate::plan::{Plan, Role};

mod budgets;
mod ctl;
mod lifecycle;
mod log;
mod safety;
mod shutdown;
#[cfg(test)]
mod tests;

const MS: u64 = 1_000_000;
/// Safe-state orders are repeated this often while in force, so a restarted actuator learns.
pub const ORDER_REPEAT_NS: u64 = 500 * MS;
/// Messages remembered per topic to match origins (several seconds of a 1 kHz topic).
const RING: usize = 4096;
/// Warnings of one chain or process are logged at most this often; the rest are counted.
const LOG_EVERY_NS: u64 = 1_000 * MS;

/// How long the supervisor lets the clean-up of dead nodes run before it goes on without it.
pub const CLEANUP_LIMIT: std::time::Duration = std::time::Duration::from_secs(5);

/// What the wiring saw since the last step.
#[derive(Debug, Clone)]
pub enum Observation {
    /// A process was started.
    Spawned {
        /// Process index in [`Plan::processes`].
        process: usize,
        /// Its pid.
        pid: u32,
    },
    /// A process could not be started.
    SpawnFailed {
        /// Process index.
        process: usize,
        /// Why.
        error: String,
    },
    /// `--attach`: a process of the graph found running, with its pid.
    Adopted {
        /// Process index.
        process: usize,
        /// Its pid.
        pid: u32,
    },
    /// A process ended.
    Exited {
        /// Process index.
        process: usize,
        /// Its pid.
        pid: u32,
        /// Exit status, `None` when killed by a signal or unknown.
        code: Option<i32>,
        /// Signal that killed it.
        signal: Option<i32>,
    },
    /// A heartbeat.
    Heartbeat(Heartbeat),
    /// A health report.
    Health(Health),
    /// A grip-force decision seen on topic `topic`.
    Grip {
        /// Topic index.
        topic: usize,
        /// The decision.
        decision: shm_types::GripDecision,
    },
    /// A message (or frame header) seen on topic `topic` (index in [`Plan::topics`]).
    Message {
        /// Topic index.
        topic: usize,
        /// Its stamp.
        stamp: Stamp,
    },
    /// The supervisor's own read of a topic refused messages.
    Rejected {
        /// Topic index.
        topic: usize,
        /// Why.
        reason: RejectReason,
        /// How many since the last observation.
        count: u64,
    },
    /// The threads of a process as the OS scheduled them.
    Threads {
        /// Process index.
        process: usize,
        /// Every thread.
        threads: Vec<ThreadReport>,
    },
    /// The graph's iceoryx2 node list.
    Nodes(Vec<runtime::node::NodeSeen>),
    /// Stale resources of dead nodes were removed.
    Cleaned {
        /// Nodes cleaned.
        nodes: usize,
        /// The clean-up did not finish within its limit and was killed (see
        /// [`runtime::node::cleanup_dead_nodes_within`]).
        stuck: bool,
    },
    /// SIGINT, SIGTERM or the run's duration: stop the graph.
    Shutdown {
        /// Why.
        why: String,
    },
    /// A request of `deftgrip ctl` ([`shm_types::CtlRequest`]); answered by
    /// [`Action::CtlReply`] with the same `id`.
    Ctl {
        /// The wiring's number for the request.
        id: u64,
        /// [`shm_types::CtlCommand`] code.
        command: u32,
        /// The operator confirmed (`release-power --confirm`).
        confirm: bool,
        /// `Err(why)` when the client is not the operator's tool (wrong executable, unknown
        /// node): the request is refused and reported as a security event.
        client: Result<(), String>,
    },
}

/// What the wiring must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Start process `process`.
    Spawn {
        /// Process index.
        process: usize,
    },
    /// Remove the stale iceoryx2 resources of dead nodes.
    CleanupStale,
    /// SIGKILL.
    Kill {
        /// Process index.
        process: usize,
        /// Pid.
        pid: u32,
    },
    /// SIGTERM (orderly stop).
    Terminate {
        /// Process index.
        process: usize,
        /// Pid.
        pid: u32,
    },
    /// Publish on `supervisor/order`.
    Order(SafetyOrder),
    /// Publish on `supervisor/violation`.
    Violation(BudgetViolation),
    /// Append to the event log.
    Log(Event),
    /// Answer the `deftgrip ctl` request `id`.
    CtlReply {
        /// The request's id in [`Observation::Ctl`].
        id: u64,
        /// Done (or under way), or refused.
        accepted: bool,
        /// What was done, or why not.
        text: String,
    },
    /// Everything is stopped: exit with this status.
    Exit(i32),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    NotStarted,
    Starting { since_ns: u64 },
    Running,
    Killing { since_ns: u64 },
    Waiting { until_ns: u64 },
    Exited { code: Option<i32> },
    Failed,
}

#[derive(Debug, Clone)]
struct Proc {
    state: State,
    pid: Option<u32>,
    child: bool,
    last_hb_ns: u64,
    last_loop: u64,
    last_advance_ns: u64,
    running_since_ns: u64,
    stalled: Option<u64>,
    /// The open fault of a device the process reports faulted (`ProcessState::Faulted`).
    device_fault: Option<u64>,
    open_faults: Vec<u64>,
    restart_from_ns: u64,
    streak: u32,
    restarts: u32,
    restart_ms: Vec<f64>,
    heartbeats: u64,
    health: Option<Health>,
    health_pid: u32,
    misses_seen: u64,
    rejected_seen: [u32; RejectReason::COUNT],
    deadline_misses: u64,
    threads: Vec<ThreadReport>,
    stop_sent: Option<u64>,
    kill_sent: bool,
}

impl Proc {
    fn new() -> Self {
        Proc {
            state: State::NotStarted,
            pid: None,
            child: true,
            last_hb_ns: 0,
            last_loop: 0,
            last_advance_ns: 0,
            running_since_ns: 0,
            stalled: None,
            device_fault: None,
            open_faults: Vec::new(),
            restart_from_ns: 0,
            streak: 0,
            restarts: 0,
            restart_ms: Vec::new(),
            heartbeats: 0,
            health: None,
            health_pid: 0,
            misses_seen: 0,
            rejected_seen: [0; RejectReason::COUNT],
            deadline_misses: 0,
            threads: Vec::new(),
            stop_sent: None,
            kill_sent: false,
        }
    }

    fn alive(&self) -> bool {
        matches!(
            self.state,
            State::Starting { .. } | State::Running | State::Killing { .. }
        )
    }
}

#[derive(Debug, Clone)]
struct ChainState {
    last_miss_ns: Option<u64>,
    last_log_ns: Option<u64>,
    unlogged: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum CauseKey {
    Process(usize),
    /// A device of process `i` faulted (the process itself runs).
    Device(usize),
    Chain(usize),
    /// The operator's `deftgrip ctl pause`.
    Operator,
}

#[derive(Debug, Clone, Copy)]
struct Cause {
    key: CauseKey,
    reason: SafetyReason,
    process_id: u32,
    since_ns: u64,
}

#[derive(Debug, Clone, Default, Serialize)]
struct TopicStats {
    messages: u64,
    rejected: [u64; RejectReason::COUNT],
    last_log_ns: Option<u64>,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Running,
    Stopping { queue: Vec<usize>, code: i32 },
    Done(i32),
}

/// The supervisor of one graph.
#[derive(Debug)]
pub struct Supervisor {
    plan: Plan,
    procs: Vec<Proc>,
    latencies: Latencies,
    measured: Vec<Measured>,
    topics: Vec<TopicStats>,
    chains: Vec<ChainState>,
    causes: Vec<Cause>,
    degraded: Vec<usize>,
    last_order_ns: u64,
    orders_sent: u64,
    violations_sent: u64,
    next_event: u64,
    faults: Vec<FaultRecord>,
    phase: Phase,
    started_ns: u64,
    started_wall: String,
    stop_reason: String,
    foreign_seen: Vec<(String, Option<u32>)>,
    /// The `deftgrip` command's executable: its observers (`deftgrip run`, `top`, `echo`,
    /// `ctl`) running it are the graph's own, not foreign nodes.
    observer_exe: Option<std::path::PathBuf>,
    out: Vec<Action>,
}

/// Node names of the `deftgrip` command's own observers.
pub const OBSERVERS: &[&str] = &[
    "deftgrip-run",
    "deftgrip-top",
    "deftgrip-echo",
    "deftgrip-ctl",
];

impl Supervisor {
    /// A supervisor for `plan`, started now.
    pub fn new(plan: Plan, clock: &dyn Clock) -> Self {
        let n = plan.processes.len();
        let chains = plan
            .chains
            .iter()
            .map(|_| ChainState {
                last_miss_ns: None,
                last_log_ns: None,
                unlogged: 0,
            })
            .collect();
        Supervisor {
            procs: vec![Proc::new(); n],
            latencies: Latencies::new(&plan, RING),
            measured: Vec::with_capacity(16),
            topics: vec![TopicStats::default(); plan.topics.len()],
            chains,
            causes: Vec::new(),
            degraded: Vec::new(),
            last_order_ns: 0,
            orders_sent: 0,
            violations_sent: 0,
            next_event: 1,
            faults: Vec::new(),
            phase: Phase::Running,
            started_ns: clock.monotonic_ns(),
            started_wall: iso_utc(clock.wall_ns()),
            stop_reason: String::new(),
            foreign_seen: Vec::new(),
            observer_exe: None,
            out: Vec::new(),
            plan,
        }
    }

    /// Knows the `deftgrip` command at `exe` (normally beside the supervisor's own binary): a
    /// node named like one of its [`OBSERVERS`] whose process runs that executable is the
    /// graph's own observer, not a foreign node. A node with such a name running anything else
    /// is still reported.
    pub fn set_observer_exe(&mut self, exe: std::path::PathBuf) {
        self.observer_exe = Some(exe.canonicalize().unwrap_or(exe));
    }

    /// The plan.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }

    /// Pid of the process at `index`, while it runs.
    pub fn pid(&self, index: usize) -> Option<u32> {
        self.procs[index].pid.filter(|_| self.procs[index].alive())
    }

    /// `true` once every process is stopped and [`Action::Exit`] was returned.
    pub fn done(&self) -> Option<i32> {
        match self.phase {
            Phase::Done(code) => Some(code),
            _ => None,
        }
    }

    /// `true` while a safe state is in force.
    pub fn safe_state(&self) -> bool {
        !self.causes.is_empty()
    }

    /// Takes what was observed since the last step and returns what to do now.
    pub fn step(&mut self, observations: &[Observation], clock: &dyn Clock) -> Vec<Action> {
        let now = clock.monotonic_ns();
        let wall = clock.wall_ns();
        // Origins first, so a hop's end seen in the same batch as its start still matches.
        for o in observations {
            let (topic, stamp) = match o {
                Observation::Message { topic, stamp } => (*topic, stamp),
                Observation::Grip { topic, decision } => (*topic, &decision.stamp),
                _ => continue,
            };
            self.latencies.remember(topic, stamp);
            self.topics[topic].messages += 1;
        }
        for o in observations {
            self.observe(o, now, wall);
        }
        if self.phase == Phase::Running {
            self.timers(now, wall);
        }
        self.clear_chain_causes(now, wall);
        self.repeat_orders(now);
        self.check_job(now, wall);
        self.drive_stop(now, wall);
        std::mem::take(&mut self.out)
    }

    fn observe(&mut self, o: &Observation, now: u64, wall: u64) {
        match o {
            Observation::Spawned { process, pid } => {
                let p = &mut self.procs[*process];
                p.pid = Some(*pid);
                p.child = true;
                p.state = State::Starting { since_ns: now };
                p.kill_sent = false;
                p.stop_sent = None;
                let name = self.plan.processes[*process].name.clone();
                self.log(
                    EventKind::Info,
                    "started",
                    Some(name),
                    format!("pid {pid}"),
                    now,
                    now,
                    wall,
                    String::new(),
                );
            }
            Observation::SpawnFailed { process, error } => {
                let i = *process;
                self.procs[i].state = State::Exited { code: None };
                self.fault_and_restart(i, "spawn_failed", error.clone(), now, now, wall);
            }
            Observation::Adopted { process, pid } => {
                let p = &mut self.procs[*process];
                p.pid = Some(*pid);
                p.child = false;
                p.state = State::Running;
                p.last_hb_ns = now;
                p.last_advance_ns = now;
                p.running_since_ns = now;
                let name = self.plan.processes[*process].name.clone();
                self.log(
                    EventKind::Info,
                    "attached",
                    Some(name),
                    format!("found running as pid {pid}; adopted, not restarted"),
                    now,
                    now,
                    wall,
                    String::new(),
                );
            }
            Observation::Exited {
                process,
                pid,
                code,
                signal,
            } => self.exited(*process, *pid, *code, *signal, now, wall),
            Observation::Heartbeat(hb) => {
                self.count(&shm_types::service::HEARTBEAT);
                self.heartbeat(hb, now, wall);
            }
            Observation::Health(h) => {
                self.count(&shm_types::service::HEALTH);
                self.health(h, now, wall);
            }
            Observation::Message { topic, stamp } => self.measure(*topic, stamp, now, wall),
            Observation::Grip { topic, decision } => {
                self.measure(*topic, &decision.stamp, now, wall);
                self.grip_decision(decision, now, wall);
            }
            Observation::Rejected {
                topic,
                reason,
                count,
            } => {
                let t = &mut self.topics[*topic];
                t.rejected[reason.code() as usize] += count;
                let due = t.last_log_ns.is_none_or(|l| now >= l + LOG_EVERY_NS);
                if due && *count > 0 {
                    t.last_log_ns = Some(now);
                    let name = self.plan.topics[*topic].name;
                    self.log(
                        EventKind::Fault,
                        "bad_input",
                        None,
                        format!(
                            "{count} message(s) on {name} refused by the supervisor's read: {reason}"
                        ),
                        now,
                        now,
                        wall,
                        "counted; consumers reject them too".into(),
                    );
                }
            }
            Observation::Threads { process, threads } => {
                self.procs[*process].threads = threads.clone();
            }
            Observation::Nodes(nodes) => self.nodes(nodes, now, wall),
            Observation::Cleaned { nodes, stuck } => {
                if *stuck {
                    self.log(
                        EventKind::Fault,
                        "stale_resources",
                        None,
                        format!(
                            "the clean-up of dead nodes did not finish within {} s and was stopped; a dead node's resources stay (remove the graph's files under /dev/shm and in the user's iceoryx2 folder, /tmp/dg-<uid>, when it is stopped)",
                            CLEANUP_LIMIT.as_secs()
                        ),
                        now,
                        now,
                        wall,
                        String::new(),
                    );
                } else if *nodes > 0 {
                    self.log(
                        EventKind::Info,
                        "stale_resources",
                        None,
                        format!("removed the stale iceoryx2 resources of {nodes} dead node(s)"),
                        now,
                        now,
                        wall,
                        String::new(),
                    );
                }
            }
            Observation::Shutdown { why } => self.begin_stop(why.clone(), 0, now, wall),
            Observation::Ctl {
                id,
                command,
                confirm,
                client,
            } => self.ctl(*id, *command, *confirm, client, now, wall),
        }
    }

    fn count(&mut self, topic: &shm_types::service::Topic) {
        if let Some(i) = self.plan.topics.iter().position(|t| t == topic) {
            self.topics[i].messages += 1;
        }
    }
}

fn state_name(s: State) -> &'static str {
    match s {
        State::NotStarted => "not started",
        State::Starting { .. } => "starting",
        State::Running => "running",
        State::Killing { .. } => "killing",
        State::Waiting { .. } => "waiting to restart",
        State::Exited { code: Some(0) } => "exited 0",
        State::Exited { .. } => "stopped",
        State::Failed => "given up",
    }
}
