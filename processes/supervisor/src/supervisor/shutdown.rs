//! The end of a run: the job process's exit, then every other process stopped in order.

use super::*;

impl Supervisor {
    pub(super) fn check_job(&mut self, now: u64, wall: u64) {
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

    pub(super) fn begin_stop(&mut self, why: String, code: i32, now: u64, wall: u64) {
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

    pub(super) fn drive_stop(&mut self, now: u64, wall: u64) {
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
}
