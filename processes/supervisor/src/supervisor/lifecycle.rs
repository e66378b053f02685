//! Each process's life as the supervisor sees it: exits, heartbeats and health reports, the
//! iceoryx2 node list, the stall and hang timers, restarts with back-off, recovery.

use super::*;

impl Supervisor {
    pub(super) fn exited(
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

    pub(super) fn heartbeat(&mut self, hb: &Heartbeat, now: u64, wall: u64) {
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
        self.device_state(i, hb, t, now, wall);
        if self.procs[i].running_since_ns + self.plan.settings.backoff_reset_ms * MS <= t {
            self.procs[i].streak = 0;
        }
    }

    /// A heartbeat's state `Faulted` opens a device fault (HOLD and freeze when the process is
    /// critical); any other state closes it.
    fn device_state(&mut self, i: usize, hb: &Heartbeat, t: u64, now: u64, wall: u64) {
        let faulted = hb.state == ProcessState::Faulted.code();
        let name = self.plan.processes[i].name.clone();
        match (faulted, self.procs[i].device_fault) {
            (true, None) => {
                let (reaction, critical) = self.reaction(i, "watching until it clears");
                let id = self.log(
                    EventKind::Fault,
                    "device",
                    Some(name),
                    format!(
                        "pid {}: its device is lost or reports a fault (its log says which)",
                        hb.pid
                    ),
                    t,
                    now,
                    wall,
                    reaction,
                );
                self.procs[i].device_fault = Some(id);
                if critical {
                    let pid_id = self.plan.processes[i].id;
                    self.add_cause(
                        CauseKey::Device(i),
                        SafetyReason::DeviceFault,
                        pid_id,
                        id,
                        now,
                        wall,
                    );
                } else {
                    self.mark_degraded(i);
                }
            }
            (false, Some(id)) => {
                self.procs[i].device_fault = None;
                self.recovered(
                    id,
                    Some(name),
                    "its device reports no fault".into(),
                    t,
                    now,
                    wall,
                    None,
                );
                self.clear_cause(CauseKey::Device(i), now, wall);
            }
            _ => {}
        }
    }

    pub(super) fn health(&mut self, h: &Health, now: u64, wall: u64) {
        let Some(i) = self.plan.by_id(h.stamp.source) else {
            return;
        };
        let Some(pid) = self.procs[i].pid else { return };
        let p = &mut self.procs[i];
        if p.health_pid != pid {
            // A new instance counts from zero.
            p.health_pid = pid;
            p.misses_seen = 0;
            p.rejected_seen = [0; RejectReason::COUNT];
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

    pub(super) fn nodes(&mut self, nodes: &[runtime::node::NodeSeen], now: u64, wall: u64) {
        if nodes.iter().any(|n| !n.alive) && self.phase == Phase::Running {
            self.out.push(Action::CleanupStale);
        }
        for n in nodes.iter().filter(|n| n.alive) {
            let observer = OBSERVERS.contains(&n.name.as_str())
                && n.exe.is_some()
                && n.exe == self.observer_exe;
            let known = self.plan.by_name(&n.name).is_some()
                || observer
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

    pub(super) fn timers(&mut self, now: u64, wall: u64) {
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

    pub(super) fn reaction(&self, i: usize, base: &str) -> (String, bool) {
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

    pub(super) fn hung(&mut self, i: usize, pid: u32, detail: &str, at: u64, now: u64, wall: u64) {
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

    pub(super) fn fault_and_restart(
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

    pub(super) fn schedule_restart(&mut self, i: usize, now: u64, wall: u64) {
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

    pub(super) fn mark_degraded(&mut self, i: usize) {
        if !self.degraded.contains(&i) {
            self.degraded.push(i);
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn recovered(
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
}
