//! The supervisor's logic: a state machine per process (start, run, stall, hang, death,
//! back-off, restart, stop), the latency of every hop and chain, deadlines from health reports,
//! and the safe state. [`Supervisor::step`] takes what was observed since the last step and
//! returns what to do; it performs no I/O, so it runs the same on the OS clocks and on a
//! [`crate::clock::FakeClock`].

use runtime::graph::OnMiss;
use runtime::rt::ThreadReport;
use serde::Serialize;
use shm_types::{
    BudgetViolation, Health, Heartbeat, RejectReason, SafetyOrder, SafetyOrderKind, SafetyReason,
    Stamp, ViolationKind,
};

use crate::clock::{Clock, iso_utc};
use crate::event::{Event, EventKind, FaultRecord};
use crate::latency::{Latencies, Measured, Span};
use crate::plan::{Plan, Role};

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
    open_faults: Vec<u64>,
    restart_from_ns: u64,
    streak: u32,
    restarts: u32,
    restart_ms: Vec<f64>,
    heartbeats: u64,
    health: Option<Health>,
    health_pid: u32,
    misses_seen: u64,
    rejected_seen: [u32; 6],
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
            open_faults: Vec::new(),
            restart_from_ns: 0,
            streak: 0,
            restarts: 0,
            restart_ms: Vec::new(),
            heartbeats: 0,
            health: None,
            health_pid: 0,
            misses_seen: 0,
            rejected_seen: [0; 6],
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
    Chain(usize),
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
    rejected: [u64; 6],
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
    out: Vec<Action>,
}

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
            out: Vec::new(),
            plan,
        }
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
            if let Observation::Message { topic, stamp } = o {
                self.latencies.remember(*topic, stamp);
                self.topics[*topic].messages += 1;
            }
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
                            "the clean-up of dead nodes did not finish within {} s and was stopped; a dead node's resources stay (remove the graph's files under /dev/shm and /tmp/iceoryx2 when it is stopped)",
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
        }
    }

    fn count(&mut self, topic: &shm_types::service::Topic) {
        if let Some(i) = self.plan.topics.iter().position(|t| t == topic) {
            self.topics[i].messages += 1;
        }
    }

    fn exited(
        &mut self,
        i: usize,
        pid: u32,
        code: Option<i32>,
        signal: Option<i32>,
        now: u64,
        wall: u64,
    ) {
        if self.procs[i].pid != Some(pid) {
            return;
        }
        let was = self.procs[i].state;
        self.procs[i].state = State::Exited { code };
        if matches!(self.phase, Phase::Stopping { .. } | Phase::Done(_)) {
            return;
        }
        if let State::Killing { .. } = was {
            // Killed for a hang: the fault is open; restart.
            self.schedule_restart(i, now, wall);
            return;
        }
        if code == Some(0) {
            let name = self.plan.processes[i].name.clone();
            self.log(
                EventKind::Info,
                "exited",
                Some(name),
                format!("pid {pid} finished with status 0"),
                now,
                now,
                wall,
                "not restarted: its work is done".into(),
            );
            return;
        }
        let how = match (code, signal) {
            (Some(c), _) => format!("pid {pid} exited with status {c}"),
            (None, Some(s)) => format!("pid {pid} killed by signal {s}"),
            (None, None) => format!("pid {pid} vanished (its node was left dead)"),
        };
        self.fault_and_restart(i, "died", how, now, now, wall);
    }

    fn heartbeat(&mut self, hb: &Heartbeat, now: u64, wall: u64) {
        let Some(i) = self.plan.by_id(hb.stamp.source) else {
            return;
        };
        let p = &mut self.procs[i];
        if p.pid != Some(hb.pid) || !p.alive() {
            return;
        }
        let t = hb.stamp.publish_ns.min(now).max(p.last_hb_ns);
        p.heartbeats += 1;
        if hb.loop_count != p.last_loop || matches!(p.state, State::Starting { .. }) {
            p.last_advance_ns = t;
        }
        p.last_loop = hb.loop_count;
        p.last_hb_ns = t;
        if let State::Starting { .. } = p.state {
            p.state = State::Running;
            p.running_since_ns = t;
            let faults = std::mem::take(&mut p.open_faults);
            if !faults.is_empty() {
                let restart_ms = t.saturating_sub(p.restart_from_ns) as f64 / 1e6;
                p.restart_ms.push(restart_ms);
                let name = self.plan.processes[i].name.clone();
                for fault in faults {
                    self.recovered(
                        fault,
                        Some(name.clone()),
                        format!("restarted as pid {}: first heartbeat", hb.pid),
                        t,
                        now,
                        wall,
                        Some(restart_ms),
                    );
                }
                self.clear_cause(CauseKey::Process(i), now, wall);
            }
        }
        let p = &mut self.procs[i];
        if let Some(fault) = p.stalled.take() {
            let name = self.plan.processes[i].name.clone();
            self.recovered(
                fault,
                Some(name),
                "heartbeats resumed".into(),
                t,
                now,
                wall,
                None,
            );
            self.clear_cause(CauseKey::Process(i), now, wall);
        }
        if self.procs[i].running_since_ns + self.plan.settings.backoff_reset_ms * MS <= t {
            self.procs[i].streak = 0;
        }
    }

    fn health(&mut self, h: &Health, now: u64, wall: u64) {
        let Some(i) = self.plan.by_id(h.stamp.source) else {
            return;
        };
        let Some(pid) = self.procs[i].pid else { return };
        let p = &mut self.procs[i];
        if p.health_pid != pid {
            // A new instance counts from zero.
            p.health_pid = pid;
            p.misses_seen = 0;
            p.rejected_seen = [0; 6];
        }
        let new_misses = h.deadline_misses.saturating_sub(p.misses_seen);
        p.misses_seen = h.deadline_misses;
        p.deadline_misses += new_misses;
        let mut rejected = Vec::new();
        for (r, (&total, seen)) in h
            .rejected
            .iter()
            .zip(p.rejected_seen.iter_mut())
            .enumerate()
        {
            if total > *seen {
                let reason = RejectReason::try_from(r as u32).map_or("unknown", |x| x.name());
                rejected.push(format!("{} {reason}", total - *seen));
                *seen = total;
            }
        }
        p.health = Some(*h);
        let name = self.plan.processes[i].name.clone();
        let id = self.plan.processes[i].id;
        if new_misses > 0 {
            let deadline_ns = self.plan.processes[i].deadline_ns.unwrap_or(0);
            self.violation(BudgetViolation {
                stamp: Stamp::captured_at(h.stamp.origin_ns),
                subject: id,
                kind: ViolationKind::Deadline.code(),
                latency_ns: h.lateness_max_ns + deadline_ns,
                budget_ns: deadline_ns,
                cause_seq: h.stamp.seq,
            });
            self.log(
                EventKind::Violation,
                "deadline",
                Some(name.clone()),
                format!(
                    "{new_misses} deadline miss(es) (release lateness included); lateness max {:.3} ms, p99 {:.3} ms",
                    h.lateness_max_ns as f64 / 1e6,
                    h.lateness_p99_ns as f64 / 1e6
                ),
                h.stamp.origin_ns,
                now,
                wall,
                "counted and warned".into(),
            );
        }
        if !rejected.is_empty() {
            self.log(
                EventKind::Fault,
                "rejected_inputs",
                Some(name),
                format!("rejected inputs: {}", rejected.join(", ")),
                h.stamp.origin_ns,
                now,
                wall,
                "the consumer counted them and did not use them".into(),
            );
        }
    }

    fn measure(&mut self, topic: usize, stamp: &Stamp, now: u64, wall: u64) {
        let mut measured = std::mem::take(&mut self.measured);
        measured.clear();
        self.latencies.measure(topic, stamp, &mut measured);
        for m in &measured {
            if !m.miss {
                continue;
            }
            match m.kind {
                Span::Hop => self.hop_miss(m, stamp),
                Span::Chain => self.chain_miss(m, stamp, now, wall),
            }
        }
        self.measured = measured;
    }

    fn hop_miss(&mut self, m: &Measured, stamp: &Stamp) {
        let hop = &self.plan.hops[m.index];
        let budget = self.plan.processes[self.plan.by_id(hop.process).unwrap_or(0)]
            .deadline_ns
            .unwrap_or(0);
        self.violation(BudgetViolation {
            stamp: Stamp::captured_at(stamp.origin_ns),
            subject: m.index as u32,
            kind: ViolationKind::Hop.code(),
            latency_ns: m.latency_ns,
            budget_ns: budget,
            cause_seq: stamp.seq,
        });
    }

    fn chain_miss(&mut self, m: &Measured, stamp: &Stamp, now: u64, wall: u64) {
        let (c, latency) = (m.index, m.latency_ns);
        let chain = &self.plan.chains[c];
        let (budget_ns, on_miss, name) = (chain.budget_ns, chain.on_miss, chain.name.clone());
        self.chains[c].last_miss_ns = Some(now);
        self.violation(BudgetViolation {
            stamp: Stamp::captured_at(stamp.origin_ns),
            subject: c as u32,
            kind: ViolationKind::Chain.code(),
            latency_ns: latency,
            budget_ns,
            cause_seq: stamp.seq,
        });
        if on_miss == OnMiss::Count {
            return;
        }
        let st = &mut self.chains[c];
        let due = st.last_log_ns.is_none_or(|l| now >= l + LOG_EVERY_NS);
        if !due {
            st.unlogged += 1;
            return;
        }
        let more = std::mem::take(&mut st.unlogged);
        st.last_log_ns = Some(now);
        let reaction = if on_miss == OnMiss::SafeState {
            "HOLD + freeze arm until the chain is within budget again"
        } else {
            "warned"
        };
        let id = self.log(
            EventKind::Violation,
            "chain_budget",
            None,
            format!(
                "chain \"{name}\": {:.3} ms > budget {:.3} ms (seq {}){}",
                latency as f64 / 1e6,
                budget_ns as f64 / 1e6,
                stamp.seq,
                if more > 0 {
                    format!("; {more} more miss(es) since the last line")
                } else {
                    String::new()
                }
            ),
            stamp.origin_ns + budget_ns,
            now,
            wall,
            reaction.into(),
        );
        if on_miss == OnMiss::SafeState {
            self.add_cause(
                CauseKey::Chain(c),
                SafetyReason::BudgetMissed,
                SafetyOrder::NO_PROCESS,
                id,
                now,
                wall,
            );
        }
    }

    fn nodes(&mut self, nodes: &[runtime::node::NodeSeen], now: u64, wall: u64) {
        if nodes.iter().any(|n| !n.alive) && self.phase == Phase::Running {
            self.out.push(Action::CleanupStale);
        }
        for n in nodes.iter().filter(|n| n.alive) {
            let known = self.plan.by_name(&n.name).is_some()
                || (n.name == self.plan.supervisor_name && n.pid == Some(std::process::id()));
            let key = (n.name.clone(), n.pid);
            if !known && !self.foreign_seen.contains(&key) {
                self.foreign_seen.push(key);
                self.log(
                    EventKind::Security,
                    "foreign_node",
                    Some(n.name.clone()),
                    format!(
                        "a node \"{}\" (pid {:?}) that the graph does not have joined its prefix",
                        n.name, n.pid
                    ),
                    now,
                    now,
                    wall,
                    "reported; command services admit only their one publisher".into(),
                );
            }
        }
        // Processes this supervisor did not start die without a SIGCHLD: the node list tells.
        for i in 0..self.procs.len() {
            let p = &self.procs[i];
            if p.child || !p.alive() {
                continue;
            }
            let Some(pid) = p.pid else { continue };
            let name = &self.plan.processes[i].name;
            let alive = nodes
                .iter()
                .any(|n| n.alive && &n.name == name && n.pid == Some(pid));
            if !alive {
                let dead = nodes.iter().any(|n| !n.alive && n.pid == Some(pid));
                let code = if dead { None } else { Some(0) };
                self.exited(i, pid, code, None, now, wall);
            }
        }
    }

    fn timers(&mut self, now: u64, wall: u64) {
        let s = self.plan.settings.clone();
        // Reverse file order: consumers start first and find their publishers' services ready.
        for i in (0..self.procs.len()).rev() {
            let p = &self.procs[i];
            match p.state {
                State::NotStarted => {
                    self.procs[i].state = State::Starting { since_ns: now };
                    self.out.push(Action::Spawn { process: i });
                }
                State::Starting { since_ns } if now > since_ns + s.start_timeout_ms * MS => {
                    if let Some(pid) = p.pid {
                        self.hung(
                            i,
                            pid,
                            "no first heartbeat within the start-up timeout",
                            since_ns,
                            now,
                            wall,
                        );
                    }
                }
                State::Running => {
                    let Some(pid) = p.pid else { continue };
                    let silent = now.saturating_sub(p.last_hb_ns);
                    let stuck = now.saturating_sub(p.last_advance_ns);
                    if silent > s.hang_ms * MS {
                        let detail = format!("no heartbeat for {:.0} ms", silent as f64 / 1e6);
                        self.hung(i, pid, &detail, p.last_hb_ns, now, wall);
                    } else if stuck > s.hang_ms * MS {
                        let detail = format!(
                            "loop count stuck at {} for {:.0} ms",
                            p.last_loop,
                            stuck as f64 / 1e6
                        );
                        self.hung(i, pid, &detail, p.last_advance_ns, now, wall);
                    } else if silent > s.stall_ms * MS && p.stalled.is_none() {
                        let at = p.last_hb_ns;
                        let name = self.plan.processes[i].name.clone();
                        let (reaction, critical) = self.reaction(i, "watching; killed if it lasts");
                        let id = self.log(
                            EventKind::Fault,
                            "stalled",
                            Some(name),
                            format!("heartbeats paused for {:.0} ms", silent as f64 / 1e6),
                            at,
                            now,
                            wall,
                            reaction,
                        );
                        self.procs[i].stalled = Some(id);
                        if critical {
                            let pid_id = self.plan.processes[i].id;
                            self.add_cause(
                                CauseKey::Process(i),
                                SafetyReason::ProcessStalled,
                                pid_id,
                                id,
                                now,
                                wall,
                            );
                        }
                    }
                }
                State::Killing { since_ns } if now > since_ns + s.stop_grace_ms * MS => {
                    if let Some(pid) = p.pid {
                        self.out.push(Action::Kill { process: i, pid });
                        self.procs[i].state = State::Killing { since_ns: now };
                    }
                }
                State::Waiting { until_ns } if now >= until_ns => {
                    self.out.push(Action::CleanupStale);
                    self.out.push(Action::Spawn { process: i });
                    self.procs[i].state = State::Starting { since_ns: now };
                    self.procs[i].pid = None;
                }
                _ => {}
            }
        }
    }

    fn reaction(&self, i: usize, base: &str) -> (String, bool) {
        let critical = self.plan.processes[i].role == Role::Critical;
        let r = if critical {
            format!("HOLD + freeze arm; {base}")
        } else {
            format!(
                "continue degraded without {} (not critical in this configuration); {base}",
                self.plan.processes[i].name
            )
        };
        (r, critical)
    }

    fn hung(&mut self, i: usize, pid: u32, detail: &str, at: u64, now: u64, wall: u64) {
        let name = self.plan.processes[i].name.clone();
        let (reaction, critical) = self.reaction(i, "SIGKILL, then restart");
        let id = self.log(
            EventKind::Fault,
            "hung",
            Some(name),
            format!("pid {pid}: {detail}"),
            at,
            now,
            wall,
            reaction,
        );
        // A stall that became a hang ends with the hang's recovery.
        if let Some(stall) = self.procs[i].stalled.take() {
            self.procs[i].open_faults.push(stall);
        }
        self.procs[i].open_faults.push(id);
        self.procs[i].restart_from_ns = now;
        self.procs[i].state = State::Killing { since_ns: now };
        self.out.push(Action::Kill { process: i, pid });
        let pid_id = self.plan.processes[i].id;
        if critical {
            self.add_cause(
                CauseKey::Process(i),
                SafetyReason::ProcessHung,
                pid_id,
                id,
                now,
                wall,
            );
        } else {
            self.mark_degraded(i);
        }
    }

    fn fault_and_restart(
        &mut self,
        i: usize,
        what: &str,
        detail: String,
        at: u64,
        now: u64,
        wall: u64,
    ) {
        let name = self.plan.processes[i].name.clone();
        let (reaction, critical) = self.reaction(i, "clean its stale resources, restart");
        let id = self.log(
            EventKind::Fault,
            what,
            Some(name),
            detail,
            at,
            now,
            wall,
            reaction,
        );
        if let Some(stall) = self.procs[i].stalled.take() {
            self.procs[i].open_faults.push(stall);
        }
        self.procs[i].open_faults.push(id);
        self.procs[i].restart_from_ns = now;
        let pid_id = self.plan.processes[i].id;
        if critical {
            self.add_cause(
                CauseKey::Process(i),
                SafetyReason::ProcessDied,
                pid_id,
                id,
                now,
                wall,
            );
        } else {
            self.mark_degraded(i);
        }
        self.schedule_restart(i, now, wall);
    }

    fn schedule_restart(&mut self, i: usize, now: u64, wall: u64) {
        let s = &self.plan.settings;
        let p = &mut self.procs[i];
        if p.streak >= s.max_restarts {
            p.state = State::Failed;
            let name = self.plan.processes[i].name.clone();
            let streak = p.streak;
            self.log(
                EventKind::Fault,
                "gave_up",
                Some(name),
                format!("{streak} restarts in a row did not hold"),
                now,
                now,
                wall,
                "not restarted again; safe state stays in force if it is critical".into(),
            );
            if self.plan.is_job(i) {
                self.begin_stop(
                    format!("job process {} gave up", self.plan.processes[i].name),
                    1,
                    now,
                    wall,
                );
            }
            return;
        }
        let delay = (s.backoff_ms * MS)
            .saturating_mul(1 << p.streak.min(20))
            .min(s.backoff_max_ms * MS);
        p.streak += 1;
        p.restarts += 1;
        p.state = State::Waiting {
            until_ns: now + delay,
        };
    }

    fn mark_degraded(&mut self, i: usize) {
        if !self.degraded.contains(&i) {
            self.degraded.push(i);
        }
    }

    fn add_cause(
        &mut self,
        key: CauseKey,
        reason: SafetyReason,
        process_id: u32,
        _event: u64,
        now: u64,
        wall: u64,
    ) {
        if let Some(c) = self.causes.iter_mut().find(|c| c.key == key) {
            c.reason = reason;
            return;
        }
        let was_safe = !self.causes.is_empty();
        self.causes.push(Cause {
            key,
            reason,
            process_id,
            since_ns: now,
        });
        if !was_safe {
            self.send_orders(now);
            self.log(
                EventKind::Order,
                "safe_state",
                None,
                format!("HOLD and FreezeArm ordered ({})", reason.name()),
                now,
                now,
                wall,
                "actuator holds the grip, arm freezes".into(),
            );
        }
    }

    fn clear_cause(&mut self, key: CauseKey, now: u64, wall: u64) {
        let before = self.causes.len();
        self.causes.retain(|c| c.key != key);
        if before > 0 && self.causes.is_empty() {
            self.order(
                SafetyOrderKind::Resume,
                SafetyReason::Recovered,
                SafetyOrder::NO_PROCESS,
                now,
            );
            self.log(
                EventKind::Order,
                "resume",
                None,
                "every fault that caused the safe state is over".into(),
                now,
                now,
                wall,
                "Resume ordered".into(),
            );
        }
        if let CauseKey::Process(i) = key {
            self.degraded.retain(|&d| d != i);
        }
    }

    fn clear_chain_causes(&mut self, now: u64, wall: u64) {
        let clear_ns = self.plan.settings.chain_clear_ms * MS;
        let due: Vec<CauseKey> = self
            .causes
            .iter()
            .filter_map(|c| match c.key {
                CauseKey::Chain(k)
                    if self.chains[k]
                        .last_miss_ns
                        .is_some_and(|t| now >= t + clear_ns) =>
                {
                    Some(c.key)
                }
                _ => None,
            })
            .collect();
        for key in due {
            self.clear_cause(key, now, wall);
        }
    }

    fn send_orders(&mut self, now: u64) {
        let Some(c) = self.causes.first().copied() else {
            return;
        };
        self.order(
            SafetyOrderKind::Hold,
            c.reason,
            c.process_id,
            c.since_ns.min(now),
        );
        self.order(
            SafetyOrderKind::FreezeArm,
            c.reason,
            c.process_id,
            c.since_ns.min(now),
        );
        self.last_order_ns = now;
    }

    fn order(&mut self, kind: SafetyOrderKind, reason: SafetyReason, cause: u32, origin_ns: u64) {
        self.orders_sent += 1;
        self.out.push(Action::Order(SafetyOrder {
            stamp: Stamp::captured_at(origin_ns),
            order: kind.code(),
            cause_process: cause,
            reason: reason.code(),
            crc: 0,
        }));
    }

    fn repeat_orders(&mut self, now: u64) {
        if !self.causes.is_empty() && now >= self.last_order_ns + ORDER_REPEAT_NS {
            self.send_orders(now);
        }
    }

    fn violation(&mut self, v: BudgetViolation) {
        self.violations_sent += 1;
        self.out.push(Action::Violation(v));
    }

    fn check_job(&mut self, now: u64, wall: u64) {
        if self.phase != Phase::Running {
            return;
        }
        let job: Vec<usize> = (0..self.procs.len())
            .filter(|&i| self.plan.settings.job.is_empty() || self.plan.is_job(i))
            .collect();
        if job.is_empty() {
            return;
        }
        let done = job
            .iter()
            .all(|&i| self.procs[i].state == State::Exited { code: Some(0) });
        if done {
            self.begin_stop("the job is done".into(), 0, now, wall);
        }
    }

    fn begin_stop(&mut self, why: String, code: i32, now: u64, wall: u64) {
        if self.phase != Phase::Running {
            return;
        }
        // Started in reverse file order (consumers first), so stopped in file order.
        let queue: Vec<usize> = (0..self.procs.len()).rev().collect();
        self.log(
            EventKind::Info,
            "stopping",
            None,
            why.clone(),
            now,
            now,
            wall,
            "stopping the processes in reverse start order".into(),
        );
        self.stop_reason = why;
        self.phase = Phase::Stopping { queue, code };
    }

    fn drive_stop(&mut self, now: u64, wall: u64) {
        let Phase::Stopping { queue, code } = &mut self.phase else {
            return;
        };
        let code = *code;
        while let Some(&i) = queue.last() {
            let p = &mut self.procs[i];
            let Some(pid) = p.pid.filter(|_| p.alive()) else {
                if matches!(p.state, State::Waiting { .. } | State::NotStarted) {
                    p.state = State::Exited { code: None };
                }
                queue.pop();
                continue;
            };
            match p.stop_sent {
                None => {
                    p.stop_sent = Some(now);
                    self.out.push(Action::Terminate { process: i, pid });
                }
                Some(t) if now > t + self.plan.settings.stop_grace_ms * MS && !p.kill_sent => {
                    p.kill_sent = true;
                    self.out.push(Action::Kill { process: i, pid });
                }
                _ => {}
            }
            break;
        }
        if queue.is_empty() {
            self.phase = Phase::Done(code);
            self.log(
                EventKind::Info,
                "stopped",
                None,
                "every process is stopped".into(),
                now,
                now,
                wall,
                String::new(),
            );
            self.out.push(Action::Exit(code));
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn recovered(
        &mut self,
        fault: u64,
        process: Option<String>,
        detail: String,
        at: u64,
        now: u64,
        wall: u64,
        restart_ms: Option<f64>,
    ) {
        if let Some(f) = self.faults.iter_mut().find(|f| f.id == fault) {
            f.recovered_ns = Some(at);
            f.restart_ms = restart_ms;
        }
        let id = self.next_event;
        self.next_event += 1;
        self.out.push(Action::Log(Event {
            id,
            kind: EventKind::Recovered,
            what: "recovered".into(),
            process,
            detail,
            at_ns: at,
            detected_ns: now,
            detected_wall: iso_utc(wall),
            reaction: String::new(),
            fault: Some(fault),
            recovered_ns: Some(at),
            restart_ms,
        }));
    }

    #[allow(clippy::too_many_arguments)]
    fn log(
        &mut self,
        kind: EventKind,
        what: &str,
        process: Option<String>,
        detail: String,
        at: u64,
        now: u64,
        wall: u64,
        reaction: String,
    ) -> u64 {
        let id = self.next_event;
        self.next_event += 1;
        if matches!(kind, EventKind::Fault | EventKind::Security) {
            self.faults.push(FaultRecord {
                id,
                what: what.into(),
                process: process.clone(),
                detail: detail.clone(),
                at_ns: at,
                detected_ns: now,
                reaction: reaction.clone(),
                recovered_ns: None,
                restart_ms: None,
            });
        }
        self.out.push(Action::Log(Event {
            id,
            kind,
            what: what.into(),
            process,
            detail,
            at_ns: at,
            detected_ns: now,
            detected_wall: iso_utc(wall),
            reaction,
            fault: None,
            recovered_ns: None,
            restart_ms: None,
        }));
        id
    }

    /// The summary of the run so far.
    pub fn summary(&self, clock: &dyn Clock) -> crate::summary::Summary {
        use crate::summary::{Grant, ProcessReport, Summary, TopicReport};
        let now = clock.monotonic_ns();
        let processes = self
            .plan
            .processes
            .iter()
            .zip(&self.procs)
            .map(|(pp, p)| ProcessReport {
                name: pp.name.clone(),
                kind: pp.kind.clone(),
                role: pp.role,
                state: state_name(p.state).into(),
                pid: p.pid,
                restarts: p.restarts,
                restart_ms: p.restart_ms.clone(),
                heartbeats: p.heartbeats,
                deadline_misses: p.deadline_misses,
                lateness_max_us: p.health.map_or(0.0, |h| h.lateness_max_ns as f64 / 1e3),
                rejected_inputs: p.health.map_or([0; 6], |h| h.rejected),
                requested_cpu: pp.cpu,
                requested_priority: pp.priority,
                granted: p.health.map(|h| Grant {
                    cpu: h.cpu,
                    rt_priority: h.rt_priority,
                    memory_locked: h.rt_flags & 1 == 1,
                }),
                threads: p.threads.clone(),
            })
            .collect();
        Summary {
            graph: self.plan.graph.clone(),
            prefix: self.plan.prefix.clone(),
            started: self.started_wall.clone(),
            duration_s: now.saturating_sub(self.started_ns) as f64 / 1e9,
            stop_reason: self.stop_reason.clone(),
            exit_code: self.done(),
            processes,
            hops: self.latencies.hops(),
            chains: self.latencies.chains(),
            topics: self
                .plan
                .topics
                .iter()
                .zip(&self.topics)
                .map(|(t, s)| TopicReport {
                    name: t.name.to_string(),
                    messages: s.messages,
                    rejected: s.rejected,
                })
                .collect(),
            faults: self.faults.clone(),
            restarts: self.procs.iter().map(|p| p.restarts).sum(),
            violations: self.violations_sent,
            orders: self.orders_sent,
            safe_state: self.safe_state(),
            degraded: self
                .degraded
                .iter()
                .map(|&i| self.plan.processes[i].name.clone())
                .collect(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::FakeClock;
    use crate::plan::Plan;
    use bytemuck::Zeroable;
    use runtime::graph::Graph;
    use std::path::Path;

    const GRAPH: &str = r#"
[graph]
name = "cell"
prefix = "cell"

[[process]]
name = "supervisor"
kind = "supervisor"
outputs = ["supervisor/order"]
[process.params]
job = ["grasp"]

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
deadline = "5 ms"
outputs = ["grasp/grip_command"]
[[process.input]]
service = "tactile/sample"
[[process.input]]
service = "vision/event"
[[process.input]]
service = "supervisor/order"

[[chain]]
name = "feel → command"
from = "tactile/sample"
to = "grasp/grip_command"
budget = "30 ms"
on_miss = "safe_state"
"#;

    const TACTILE: usize = 0;
    const VISION: usize = 1;
    const GRASP: usize = 2;

    /// A supervisor on a virtual clock, with the processes' pids and loop counters.
    struct Cell {
        sup: Supervisor,
        clock: FakeClock,
        pids: [u32; 3],
        loops: [u64; 3],
        next_pid: u32,
        actions: Vec<Action>,
    }

    impl Cell {
        fn new() -> Self {
            let g = Graph::parse(Path::new("cell.toml"), GRAPH, None, 2).unwrap();
            let clock = FakeClock::new(1_000 * MS, 1_700_000_000_000_000_000);
            let sup = Supervisor::new(Plan::new(&g).unwrap(), &clock);
            let mut c = Cell {
                sup,
                clock,
                pids: [0; 3],
                loops: [0; 3],
                next_pid: 100,
                actions: Vec::new(),
            };
            // The first step spawns all three; the wiring answers with their pids.
            let a = c.step(&[]);
            assert_eq!(
                a.iter()
                    .filter(|a| matches!(a, Action::Spawn { .. }))
                    .count(),
                3
            );
            c.spawn_requested(&a);
            c
        }

        fn step(&mut self, obs: &[Observation]) -> Vec<Action> {
            let a = self.sup.step(obs, &self.clock);
            self.actions.extend(a.clone());
            a
        }

        /// Answers every Spawn with a fresh pid.
        fn spawn_requested(&mut self, actions: &[Action]) {
            let mut obs = Vec::new();
            for a in actions {
                if let Action::Spawn { process } = a {
                    self.next_pid += 1;
                    self.pids[*process] = self.next_pid;
                    self.loops[*process] = 0;
                    obs.push(Observation::Spawned {
                        process: *process,
                        pid: self.next_pid,
                    });
                }
            }
            if !obs.is_empty() {
                let a = self.step(&obs);
                self.spawn_requested(&a);
            }
        }

        fn heartbeat(&mut self, process: usize) -> Observation {
            self.loops[process] += 1;
            let mut hb = Heartbeat::zeroed();
            hb.stamp.source = process as u32 + 1;
            hb.stamp.publish_ns = self.clock.monotonic_ns();
            hb.pid = self.pids[process];
            hb.loop_count = self.loops[process];
            Observation::Heartbeat(hb)
        }

        /// Runs `ms` milliseconds in 100 ms steps; the processes in `beating` send heartbeats.
        fn run(&mut self, ms: u64, beating: &[usize]) -> Vec<Action> {
            let mut all = Vec::new();
            for _ in 0..ms / 100 {
                self.clock.advance(100 * MS);
                let obs: Vec<Observation> = beating.iter().map(|&p| self.heartbeat(p)).collect();
                let a = self.step(&obs);
                self.spawn_requested(&a);
                all.extend(a);
            }
            all
        }

        fn events(&self, what: &str) -> Vec<Event> {
            self.actions
                .iter()
                .filter_map(|a| match a {
                    Action::Log(e) if e.what == what => Some(e.clone()),
                    _ => None,
                })
                .collect()
        }

        fn orders(&self) -> Vec<SafetyOrderKind> {
            self.actions
                .iter()
                .filter_map(|a| match a {
                    Action::Order(o) => SafetyOrderKind::try_from(o.order).ok(),
                    _ => None,
                })
                .collect()
        }
    }

    const ALL: [usize; 3] = [TACTILE, VISION, GRASP];

    #[test]
    fn a_crashed_critical_process_is_held_cleaned_and_restarted_with_its_restart_time() {
        let mut c = Cell::new();
        c.run(500, &ALL);
        assert!(c.orders().is_empty());
        let old = c.pids[TACTILE];
        let a = c.step(&[Observation::Exited {
            process: TACTILE,
            pid: old,
            code: None,
            signal: Some(9),
        }]);
        // HOLD and FreezeArm at once, in that order.
        let orders: Vec<_> = a
            .iter()
            .filter_map(|a| match a {
                Action::Order(o) => Some(o.order),
                _ => None,
            })
            .collect();
        assert_eq!(
            orders,
            [
                SafetyOrderKind::Hold.code(),
                SafetyOrderKind::FreezeArm.code()
            ]
        );
        let died = &c.events("died")[0];
        assert!(died.reaction.starts_with("HOLD + freeze arm"), "{died:?}");
        // Back-off 100 ms: no restart before, then clean-up strictly before the spawn.
        let a = c.step(&[]);
        assert!(!a.iter().any(|a| matches!(a, Action::Spawn { .. })));
        c.clock.advance(100 * MS);
        let a = c.step(&[]);
        let cleanup = a.iter().position(|a| *a == Action::CleanupStale).unwrap();
        let spawn = a
            .iter()
            .position(|a| *a == Action::Spawn { process: TACTILE })
            .unwrap();
        assert!(cleanup < spawn);
        c.spawn_requested(&a);
        assert_ne!(c.pids[TACTILE], old);
        // First heartbeat 150 ms after the spawn: restart time = 100 ms back-off + 150 ms.
        c.clock.advance(150 * MS);
        let hb = c.heartbeat(TACTILE);
        c.step(&[hb]);
        let rec = &c.events("recovered")[0];
        assert_eq!(rec.fault, Some(died.id));
        assert_eq!(rec.restart_ms, Some(250.0));
        assert_eq!(c.orders().last(), Some(&SafetyOrderKind::Resume));
        assert!(!c.sup.safe_state());
    }

    #[test]
    fn a_silent_process_stalls_then_hangs_and_is_killed_not_before() {
        let mut c = Cell::new();
        c.run(500, &ALL);
        // Grasp goes silent. 300 ms stall threshold, 1000 ms hang threshold (defaults).
        c.run(300, &[TACTILE, VISION]);
        assert!(
            c.events("stalled").is_empty(),
            "exactly 300 ms is not yet a stall"
        );
        c.run(100, &[TACTILE, VISION]);
        assert_eq!(c.events("stalled").len(), 1);
        assert_eq!(
            c.orders(),
            [SafetyOrderKind::Hold, SafetyOrderKind::FreezeArm]
        );
        let a = c.run(600, &[TACTILE, VISION]);
        assert!(
            !a.iter().any(|a| matches!(a, Action::Kill { .. })),
            "killed before 1 s"
        );
        let pid = c.pids[GRASP];
        c.clock.advance(100 * MS);
        let a = c.step(&[]);
        assert!(
            a.contains(&Action::Kill {
                process: GRASP,
                pid
            }),
            "{a:?}"
        );
        assert!(
            c.events("hung")[0]
                .detail
                .contains("no heartbeat for 1100 ms")
        );
    }

    #[test]
    fn a_loop_count_that_stops_advancing_is_a_hang_even_with_heartbeats() {
        let mut c = Cell::new();
        c.run(300, &ALL);
        let pid = c.pids[VISION];
        let mut killed = false;
        for _ in 0..12 {
            c.clock.advance(100 * MS);
            let mut obs = vec![c.heartbeat(TACTILE), c.heartbeat(GRASP)];
            // Vision's heartbeats keep coming with the same loop count.
            let mut hb = Heartbeat::zeroed();
            hb.stamp.source = 2;
            hb.stamp.publish_ns = c.clock.monotonic_ns();
            hb.pid = pid;
            hb.loop_count = c.loops[VISION];
            obs.push(Observation::Heartbeat(hb));
            killed |= c.step(&obs).contains(&Action::Kill {
                process: VISION,
                pid,
            });
        }
        assert!(killed);
        assert!(c.events("hung")[0].detail.contains("loop count stuck"));
    }

    #[test]
    fn vision_failing_with_tactile_on_continues_degraded_without_hold() {
        let mut c = Cell::new();
        c.run(300, &ALL);
        let pid = c.pids[VISION];
        c.step(&[Observation::Exited {
            process: VISION,
            pid,
            code: Some(101),
            signal: None,
        }]);
        assert!(c.orders().is_empty());
        let e = &c.events("died")[0];
        assert!(
            e.reaction.starts_with("continue degraded without vision"),
            "{e:?}"
        );
        assert_eq!(c.sup.summary(&c.clock).degraded, ["vision"]);
    }

    #[test]
    fn a_wall_clock_jump_neither_fires_nor_freezes_a_deadline() {
        let mut c = Cell::new();
        c.run(300, &ALL);
        // The wall clock jumps an hour ahead, then a day back, while heartbeats keep coming.
        for jump in [3_600_000_000_000u64, 1_600_000_000_000_000_000] {
            c.clock.set_wall(jump);
            c.run(2_000, &ALL);
        }
        assert!(c.events("stalled").is_empty() && c.events("hung").is_empty());
        // With the wall clock far back, a real hang still fires on monotonic time.
        c.clock.set_wall(0);
        c.run(1_000, &[TACTILE, VISION]);
        assert!(c.events("hung").is_empty());
        c.run(100, &[TACTILE, VISION]);
        assert_eq!(c.events("hung").len(), 1);
        assert_eq!(
            c.events("hung")[0].detected_wall,
            "1970-01-01T00:00:01.100Z"
        );
    }

    fn stamp(source: u32, seq: u64, origin_ns: u64, publish_ns: u64) -> Stamp {
        Stamp {
            seq,
            origin_ns,
            publish_ns,
            source,
            epoch: 1,
        }
    }

    #[test]
    fn a_chain_over_budget_is_published_logged_held_and_resumed() {
        let mut c = Cell::new();
        c.run(300, &ALL);
        let t = c.clock.monotonic_ns();
        // Tactile sample captured at t, published at t+1 ms; grasp's command published at
        // t+12 ms: the hop takes 11 ms (> grasp's 5 ms deadline), the chain 12 ms (< 30 ms).
        let obs = [
            Observation::Message {
                topic: 2,
                stamp: stamp(3, 1, t, t + 12 * MS),
            },
            Observation::Message {
                topic: 0,
                stamp: stamp(1, 1, t, t + MS),
            },
        ];
        let a = c.step(&obs);
        let kinds: Vec<u32> = a
            .iter()
            .filter_map(|a| match a {
                Action::Violation(v) => Some(v.kind),
                _ => None,
            })
            .collect();
        assert_eq!(kinds, [ViolationKind::Hop.code()]);
        // The next command takes 40 ms from its origin: a chain miss, safe state ordered.
        let obs = [
            Observation::Message {
                topic: 0,
                stamp: stamp(1, 2, t + 10 * MS, t + 11 * MS),
            },
            Observation::Message {
                topic: 2,
                stamp: stamp(3, 2, t + 10 * MS, t + 50 * MS),
            },
        ];
        let a = c.step(&obs);
        let v: Vec<&BudgetViolation> = a
            .iter()
            .filter_map(|a| match a {
                Action::Violation(v) if v.kind == ViolationKind::Chain.code() => Some(v),
                _ => None,
            })
            .collect();
        assert_eq!(
            (v.len(), v[0].latency_ns, v[0].budget_ns),
            (1, 40 * MS, 30 * MS)
        );
        assert!(
            c.events("chain_budget")[0]
                .detail
                .contains("40.000 ms > budget 30.000 ms")
        );
        assert_eq!(
            c.orders(),
            [SafetyOrderKind::Hold, SafetyOrderKind::FreezeArm]
        );
        // A command whose origin never passed tactile/sample is not part of the chain.
        c.step(&[Observation::Message {
            topic: 2,
            stamp: stamp(3, 3, 7, t + 60 * MS),
        }]);
        let s = c.sup.summary(&c.clock);
        assert_eq!((s.chains[0].count, s.chains[0].misses), (2, 1));
        assert_eq!((s.hops[0].count, s.hops[0].misses), (2, 2));
        // Within budget for the clear time (1 s): Resume.
        c.run(1_100, &ALL);
        assert_eq!(c.orders().last(), Some(&SafetyOrderKind::Resume));
    }

    #[test]
    fn restarts_back_off_exponentially_and_give_up_after_the_limit() {
        let mut c = Cell::new();
        c.run(200, &ALL);
        let mut delays = Vec::new();
        for _ in 0..6 {
            let pid = c.pids[VISION];
            c.step(&[Observation::Exited {
                process: VISION,
                pid,
                code: Some(1),
                signal: None,
            }]);
            let mut waited = 0;
            while c.pids[VISION] == pid && waited < 10_000 {
                c.clock.advance(10 * MS);
                waited += 10;
                let a = c.step(&[]);
                c.spawn_requested(&a);
            }
            delays.push(waited);
        }
        assert_eq!(&delays[..5], [100, 200, 400, 800, 1_600]);
        assert_eq!(
            c.events("gave_up").len(),
            1,
            "the sixth death in a row is given up"
        );
    }

    #[test]
    fn the_job_ends_when_grasp_exits_and_the_rest_stop_in_order() {
        let mut c = Cell::new();
        c.run(200, &ALL);
        let pid = c.pids[GRASP];
        let a = c.step(&[Observation::Exited {
            process: GRASP,
            pid,
            code: Some(0),
            signal: None,
        }]);
        // Stopped in file order: tactile first, then vision.
        assert!(a.contains(&Action::Terminate {
            process: TACTILE,
            pid: c.pids[TACTILE]
        }));
        let a = c.step(&[Observation::Exited {
            process: TACTILE,
            pid: c.pids[TACTILE],
            code: None,
            signal: Some(15),
        }]);
        assert!(a.contains(&Action::Terminate {
            process: VISION,
            pid: c.pids[VISION]
        }));
        // Vision ignores SIGTERM: SIGKILL after the grace time, then exit 0.
        c.clock.advance(2_100 * MS);
        let a = c.step(&[]);
        assert!(a.contains(&Action::Kill {
            process: VISION,
            pid: c.pids[VISION]
        }));
        let a = c.step(&[Observation::Exited {
            process: VISION,
            pid: c.pids[VISION],
            code: None,
            signal: Some(9),
        }]);
        assert!(a.contains(&Action::Exit(0)));
        assert!(c.events("died").is_empty(), "stopping is not a fault");
    }
}
