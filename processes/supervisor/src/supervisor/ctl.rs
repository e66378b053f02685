//! The operator's commands (`deftgrip ctl`): every one is answered, accepted or refused with
//! the reason, and every one lands in the event log.

use super::*;
use shm_types::CtlCommand;

impl Supervisor {
    pub(super) fn ctl(
        &mut self,
        id: u64,
        command: u32,
        confirm: bool,
        client: &Result<(), String>,
        now: u64,
        wall: u64,
    ) {
        // `ReleasePower` → `release-power`, as the command line spells it.
        let name = CtlCommand::try_from(command).map_or("unknown".to_string(), |c| {
            let mut n = String::new();
            for (i, ch) in c.name().chars().enumerate() {
                if ch.is_uppercase() && i > 0 {
                    n.push('-');
                }
                n.push(ch.to_ascii_lowercase());
            }
            n
        });
        let name = name.as_str();
        if let Err(why) = client {
            self.log(
                EventKind::Security,
                "ctl_refused",
                None,
                format!("a \"{name}\" request from {why}"),
                now,
                now,
                wall,
                "refused: only the deftgrip command may send operator commands".into(),
            );
            self.reply(id, false, format!("refused: {why}"));
            return;
        }
        let (accepted, text) = match CtlCommand::try_from(command) {
            Err(_) => (false, format!("unknown command code {command}")),
            Ok(CtlCommand::Status) => (true, self.status_text(now)),
            Ok(CtlCommand::Pause) => self.pause(now, wall),
            Ok(CtlCommand::Resume) => self.operator_resume(now),
            Ok(CtlCommand::Place) => {
                self.order(
                    SafetyOrderKind::PlaceAndWait,
                    SafetyReason::Operator,
                    SafetyOrder::NO_PROCESS,
                    now,
                );
                (true, format!(
                    "the grasp places what it holds, then starts no new pick until `deftgrip ctl resume`{}",
                    self.held_note()
                ))
            }
            Ok(CtlCommand::Stop) => {
                self.order(
                    SafetyOrderKind::PlaceAndEnd,
                    SafetyReason::Operator,
                    SafetyOrder::NO_PROCESS,
                    now,
                );
                (true, format!(
                    "the grasp places what it holds, then the job ends and the graph stops{}",
                    self.held_note()
                ))
            }
            Ok(CtlCommand::ReleasePower) if !confirm => (
                false,
                "release-power turns the hand's torque off: the fingers go limp and what they hold can fall. Repeat with --confirm".into(),
            ),
            Ok(CtlCommand::ReleasePower) => {
                self.order(
                    SafetyOrderKind::ReleasePower,
                    SafetyReason::Operator,
                    SafetyOrder::NO_PROCESS,
                    now,
                );
                (true, "RELEASE-POWER ordered: the actuator turns the hand's torque off".into())
            }
        };
        self.log(
            EventKind::Operator,
            name,
            None,
            text.replace('\n', "; "),
            now,
            now,
            wall,
            if accepted { "accepted" } else { "refused" }.into(),
        );
        self.reply(id, accepted, text);
    }

    fn reply(&mut self, id: u64, accepted: bool, text: String) {
        self.out.push(Action::CtlReply { id, accepted, text });
    }

    /// "; it is paused: …" when a safe state holds the grasp still.
    fn held_note(&self) -> String {
        if self.causes.is_empty() {
            String::new()
        } else {
            format!(
                " — after the safe state in force now ({}) is over and the pick resumed",
                self.causes_text()
            )
        }
    }

    fn pause(&mut self, now: u64, wall: u64) -> (bool, String) {
        if self.causes.iter().any(|c| c.key == CauseKey::Operator) {
            return (true, "already paused: HOLD and FreezeArm in force".into());
        }
        self.add_cause(
            CauseKey::Operator,
            SafetyReason::Operator,
            SafetyOrder::NO_PROCESS,
            0,
            now,
            wall,
        );
        (
            true,
            "paused: HOLD at the current grip and FreezeArm ordered; the grasp holds in SafeHold until `deftgrip ctl resume`".into(),
        )
    }

    fn operator_resume(&mut self, now: u64) -> (bool, String) {
        let others: Vec<&Cause> = self
            .causes
            .iter()
            .filter(|c| c.key != CauseKey::Operator)
            .collect();
        if !others.is_empty() {
            return (
                false,
                format!(
                    "refused: the safe state's cause is not over: {}. The supervisor lifts its HOLD itself when it is; `resume` then ends the grasp's SafeHold",
                    self.causes_text()
                ),
            );
        }
        let paused = !self.causes.is_empty();
        self.causes.clear();
        self.order(
            SafetyOrderKind::Resume,
            SafetyReason::Operator,
            SafetyOrder::NO_PROCESS,
            now,
        );
        (
            true,
            if paused {
                "resumed: the operator's HOLD is lifted; the grasp leaves SafeHold for the phase it interrupted".into()
            } else {
                "resumed: no safe state in force; the grasp leaves SafeHold (if it is in it) for the phase it interrupted, and a `place` no longer waits".into()
            },
        )
    }

    /// The causes of the safe state, in words.
    fn causes_text(&self) -> String {
        let words: Vec<String> = self
            .causes
            .iter()
            .map(|c| {
                let who = match c.key {
                    CauseKey::Process(i) | CauseKey::Device(i) => {
                        let p = &self.procs[i];
                        format!("{} {}", self.plan.processes[i].name, state_name(p.state))
                    }
                    CauseKey::Chain(i) => format!("chain \"{}\"", self.plan.chains[i].name),
                    CauseKey::Operator => "the operator's pause".into(),
                };
                format!("{who} ({})", c.reason.name())
            })
            .collect();
        words.join(", ")
    }

    /// `deftgrip ctl status`.
    fn status_text(&self, now: u64) -> String {
        let mut s = format!(
            "graph \"{}\" (prefix \"{}\"), supervised for {:.1} s\n",
            self.plan.graph,
            self.plan.prefix,
            now.saturating_sub(self.started_ns) as f64 / 1e9
        );
        let procs: Vec<String> = self
            .plan
            .processes
            .iter()
            .zip(&self.procs)
            .map(|(pp, p)| {
                let restarts = if p.restarts > 0 {
                    format!(", {} restarts", p.restarts)
                } else {
                    String::new()
                };
                format!("{} {}{restarts}", pp.name, state_name(p.state))
            })
            .collect();
        s += &format!("processes: {}\n", procs.join("; "));
        s += &if self.causes.is_empty() {
            "safe state: none".to_string()
        } else {
            format!("safe state: HOLD + FreezeArm for {}", self.causes_text())
        };
        if !self.degraded.is_empty() {
            let names: Vec<&str> = self
                .degraded
                .iter()
                .map(|&i| self.plan.processes[i].name.as_str())
                .collect();
            s += &format!("\ndegraded: without {}", names.join(", "));
        }
        s
    }
}
