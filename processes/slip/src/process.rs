//! The slip regulator as a graph process ([`runtime::contract::Process`]): released by every
//! `tactile/sample`, it follows `grasp/phase` for probe, lift and reset, and sends one
//! `slip/state` per accepted sample carrying the sample's origin stamp.

use std::time::Duration;

use contract::{Flow, Invalid, ProcessSpec};
use contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use shm_types::service;
use shm_types::{
    GripCommand, GripMode, Phase, PhaseEvent, ProcessState, RejectReason, SlipState, TactileSample,
};

use crate::{Regulator, SlipParams};

/// The `slip` process.
#[derive(Debug)]
pub struct Slip {
    name: String,
    regulator: Regulator,
    /// What the regulator did over the present lift, logged when it ends.
    lift: Option<Lift>,
    samples: u64,
    /// The last release came without a sample within the deadline.
    late: bool,
}

/// One lift of the regulator (Transport to the next phase), for the log.
#[derive(Debug)]
struct Lift {
    /// Samples with β > 0.
    reads: u32,
    /// F_des at the lift, N.
    from_n: f32,
    /// F_G now, N.
    to_n: f32,
}

impl Slip {
    /// The regulator inside.
    pub fn regulator(&self) -> &Regulator {
        &self.regulator
    }
}

impl Process for Slip {
    const KIND: &'static str = "slip";
    type Params = SlipParams;
    const PORTS: Ports = Ports {
        inputs: &[
            // Phase transitions first, so a probe or lift applies to the sample that follows.
            InPort::optional(service::PHASE),
            // The grip the hand was told, so a rise it applies is blanked (see
            // `Regulator::on_grip_command`), before the sample that would see it.
            InPort::optional(service::GRIP_COMMAND),
            InPort::required(service::TACTILE_SAMPLE),
        ],
        outputs: &[service::SLIP_STATE],
    };

    fn new(params: &SlipParams, entry: &ProcessSpec) -> Result<Self, Invalid> {
        let regulator = Regulator::new(params)
            .map_err(|e| Invalid::new(e.key, format!("{} given; {}", e.value, e.accepted)))?;
        tracing::info!(
            process = %entry.name,
            "slip regulator: n = {}, m = {}, H = {}, α = {} N, Γ {}, crush guard {} N, probe {} ms",
            params.n_tactels, params.buffer_m, params.threshold_h, params.alpha_n,
            params.covariance.name(), params.crush_guard_n, params.probe_ms
        );
        Ok(Slip {
            name: entry.name.clone(),
            regulator,
            lift: None,
            samples: 0,
            late: false,
        })
    }

    /// The entry's deadline, or two tactile periods at 100 Hz.
    fn release_deadline(&self, entry: &ProcessSpec) -> Option<Duration> {
        entry.deadline.or(Some(Duration::from_millis(20)))
    }

    fn step(
        &mut self,
        wake: Wake,
        _now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<Flow, StepError> {
        self.late = wake == Wake::Late;
        while let Some(event) = inbox.next::<PhaseEvent>(service::PHASE)? {
            if let Some(l) = self.lift.take() {
                tracing::info!(
                    process = %self.name,
                    "lift ended: {} samples read as slip, F_G {:.2} → {:.2} N",
                    l.reads, l.from_n, l.to_n
                );
            }
            self.regulator.on_phase(&event, event.stamp.origin_ns);
            if event.to == Phase::Transport.code() {
                self.lift = Some(Lift {
                    reads: 0,
                    from_n: event.grip_n,
                    to_n: event.grip_n,
                });
                tracing::info!(
                    process = %self.name,
                    "lift from F_des {:.2} N: d_max {:.3?} N, a rise of {:.3} N or more blanks",
                    event.grip_n, self.regulator.d_max(), self.regulator.readable_rise_n()
                );
            }
        }
        while let Some(command) = inbox.next::<GripCommand>(service::GRIP_COMMAND)? {
            if command.mode == GripMode::Force.code() {
                self.regulator
                    .on_grip_command(command.force_n, command.stamp.origin_ns);
            }
        }
        while let Some(sample) = inbox.next::<TactileSample>(service::TACTILE_SAMPLE)? {
            if !self.regulator.accepts(&sample) {
                inbox.reject(service::TACTILE_SAMPLE, RejectReason::Range);
                continue;
            }
            // The regulator runs on the sample's own clock: its origin stamp.
            let state = self.regulator.step(&sample, sample.stamp.origin_ns);
            self.samples += 1;
            if let Some(l) = self.lift.as_mut() {
                l.reads += u32::from(state.flags & SlipState::SLIP != 0);
                l.to_n = state.setpoint_n;
            }
            out.send(service::SLIP_STATE, state)?;
        }
        Ok(Flow::Continue)
    }

    /// Degraded while samples do not come within the deadline.
    fn state(&self) -> ProcessState {
        if self.late {
            ProcessState::Degraded
        } else {
            ProcessState::Running
        }
    }

    fn stop(&mut self) {
        tracing::info!(process = %self.name, "{} samples regulated", self.samples);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use contract::Graph;
    use contract::{Mailbox, Sent};
    use shm_types::{AnyMessage, Message};

    const GRAPH: &str = r#"
[graph]
name = "slip-test"
prefix = "slip_test"

[[process]]
name = "slip"
kind = "slip"
trigger = "tactile/sample"
deadline = "20 ms"
outputs = ["slip/state"]
[[process.input]]
service = "tactile/sample"
[process.params]
n_tactels = 2

[[process]]
name = "tactile"
kind = "tactile"
backend = "sim"
period = "10 ms"
outputs = ["tactile/sample"]
"#;

    #[test]
    fn a_sample_of_the_wrong_width_is_counted_as_rejected_and_a_good_one_answered_with_its_origin()
    {
        let g = Graph::parse(std::path::Path::new("slip.toml"), GRAPH, None, 2).unwrap();
        let entry = g.processes.iter().find(|p| p.kind == "slip").unwrap();
        Slip::PORTS.check(entry).unwrap();
        let params: SlipParams = g.checked_params(entry).unwrap();
        let mut slip = Slip::new(&params, entry).unwrap();
        let (mut inbox, mut out) = (Mailbox::default(), Sent::default());
        let mut wide = TactileSample::zeroed();
        wide.n_tactels = 3;
        let mut good = TactileSample::zeroed();
        good.n_tactels = 2;
        good.stamp.origin_ns = 42;
        inbox.deliver(service::TACTILE_SAMPLE.name, wide.wrap());
        inbox.deliver(service::TACTILE_SAMPLE.name, good.wrap());
        slip.step(Wake::Release, 50, &mut inbox, &mut out).unwrap();
        assert_eq!(inbox.rejected[RejectReason::Range.code() as usize], 1);
        assert_eq!(out.messages.len(), 1);
        let (topic, AnyMessage::SlipState(s)) = out.messages[0] else {
            panic!("{:?}", out.messages[0]);
        };
        assert_eq!(topic, service::SLIP_STATE.name);
        assert_eq!(s.stamp.origin_ns, 42);
    }
}
