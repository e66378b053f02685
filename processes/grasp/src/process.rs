//! The grasp phase machine as a graph process ([`runtime::contract::Process`]): periodic (the
//! graph's period, 100 Hz by default) for its timeouts, and woken by every input so that a
//! slip setpoint or a vision event is answered as it arrives, not at the next release. Stops
//! when the configured picks are done.

use contract::{Flow, Invalid, ProcessSpec};
use contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use shm_types::service;
use shm_types::{
    ActuatorState, ArmState, DecisionKind, Phase, SafetyOrder, SafetyOrderKind, SafetyReason,
    SlipState, VisionEvent,
};

use crate::{GraspMachine, GraspParams, Input, Outputs};

/// The `grasp` process.
#[derive(Debug)]
pub struct Grasp {
    machine: GraspMachine,
    arm_resends: u32,
    arm_ack_ms: u64,
    /// Arm resends and unanswered commands last logged.
    arm_reported: (u32, u32),
    /// The entry publishes `grasp/decision`.
    decisions: bool,
}

impl Grasp {
    /// The machine inside.
    pub fn machine(&self) -> &GraspMachine {
        &self.machine
    }

    /// One machine step, its outputs sent: the phase first, so that consumers (slip, vision)
    /// learn of the transition before the command.
    fn run(
        &mut self,
        input: Input,
        now_ns: u64,
        out: &mut impl Outbox,
    ) -> Result<Outputs, StepError> {
        let o = self.machine.step(input, now_ns);
        if let Some(p) = o.phase {
            tracing::info!(
                "phase {} → {} (attempt {}, grip {:.2} N)",
                Phase::try_from(p.from).map_or("?", |x| x.name()),
                Phase::try_from(p.to).map_or("?", |x| x.name()),
                p.attempt,
                p.grip_n
            );
            out.send(service::PHASE, p)?;
        }
        if let Some(g) = o.grip {
            out.send(service::GRIP_COMMAND, g)?;
        }
        if let Some(a) = o.arm {
            out.send(service::ARM_COMMAND, a)?;
        }
        if let Some(d) = o.decision {
            let kind = DecisionKind::try_from(d.kind).map_or("?", |k| k.name());
            if d.kind == DecisionKind::Unholdable.code() {
                tracing::warn!(
                    "unholdable: the slip evidence asks for {:.2} N, the closing allows {:.2} N: putting the object back",
                    d.floor_n,
                    d.ceiling_n
                );
            } else {
                tracing::debug!(
                    "grip {kind}: {:.2} → {:.2} N (window {:.2}–{:.2} N)",
                    d.from_n,
                    d.to_n,
                    d.floor_n,
                    d.ceiling_n
                );
            }
            if self.decisions {
                out.send(service::GRIP_DECISION, d)?;
            }
        }
        Ok(o)
    }
}

impl Process for Grasp {
    const KIND: &'static str = "grasp";
    type Params = GraspParams;
    const PORTS: Ports = Ports {
        // Drained in this order at every wake: a HOLD before anything else.
        inputs: &[
            InPort::optional(service::SUPERVISOR_ORDER),
            InPort::optional(service::ARM_STATE),
            InPort::optional(service::ACTUATOR_STATE),
            InPort::optional(service::VISION_EVENT),
            InPort::optional(service::SLIP_STATE),
        ],
        outputs: &[
            service::PHASE,
            service::GRIP_COMMAND,
            service::ARM_COMMAND,
            service::GRIP_DECISION,
        ],
    };

    fn new(params: &GraspParams, entry: &ProcessSpec) -> Result<Self, Invalid> {
        let reads = |t| entry.inputs.iter().any(|i| i.topic == t);
        if params.sensing.vision() && !reads(service::VISION_EVENT) {
            return Err(Invalid::new(
                "sensing",
                "includes vision but vision/event is not an input of the entry",
            ));
        }
        if params.sensing.tactile() && !reads(service::SLIP_STATE) {
            return Err(Invalid::new(
                "sensing",
                "includes tactile but slip/state is not an input of the entry",
            ));
        }
        Ok(Grasp {
            machine: GraspMachine::new(params),
            arm_resends: params.arm_resends,
            arm_ack_ms: params.arm_ack_ms,
            arm_reported: (0, 0),
            decisions: entry.outputs.contains(&service::GRIP_DECISION),
        })
    }

    fn step(
        &mut self,
        wake: Wake,
        now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<Flow, StepError> {
        while let Some(o) = inbox.next::<SafetyOrder>(service::SUPERVISOR_ORDER)? {
            let input = match SafetyOrderKind::try_from(o.order) {
                Ok(SafetyOrderKind::Hold) => Input::SafeHold,
                // Only the operator's resume ends SafeHold: the supervisor's own, when a fault
                // is over, lets the actuator and the arm go while the grasp keeps holding.
                Ok(SafetyOrderKind::Resume) if o.reason == SafetyReason::Operator.code() => {
                    Input::Resume
                }
                Ok(SafetyOrderKind::PlaceAndWait) => Input::Finish { end: false },
                Ok(SafetyOrderKind::PlaceAndEnd) => Input::Finish { end: true },
                _ => continue,
            };
            self.run(input, now_ns, out)?;
        }
        while let Some(m) = inbox.next::<ArmState>(service::ARM_STATE)? {
            self.run(Input::Arm(m), now_ns, out)?;
        }
        while let Some(m) = inbox.next::<ActuatorState>(service::ACTUATOR_STATE)? {
            let faults = self.machine.counts().actuator_faults;
            let phase = self.machine.phase();
            self.run(Input::Actuator(m), now_ns, out)?;
            if self.machine.counts().actuator_faults > faults {
                tracing::error!(
                    safety = m.safety,
                    mode = m.mode,
                    hw_error = m.hw_error,
                    "the actuator reports torque off or a fault while the hand holds ({}): SafeHold, the arm frozen",
                    phase.name()
                );
            }
        }
        while let Some(m) = inbox.next::<VisionEvent>(service::VISION_EVENT)? {
            self.run(Input::Vision(m), now_ns, out)?;
        }
        while let Some(m) = inbox.next::<SlipState>(service::SLIP_STATE)? {
            self.run(Input::Slip(m), now_ns, out)?;
        }
        if wake == Wake::Input {
            return Ok(Flow::Continue);
        }
        self.run(Input::Tick, now_ns, out)?;
        let c = self.machine.counts();
        if (c.arm_resends, c.arm_unanswered) != self.arm_reported {
            if c.arm_unanswered > self.arm_reported.1 {
                tracing::error!(
                    "the arm did not answer a motion command sent {} times: pick given up ({})",
                    self.arm_resends + 1,
                    self.machine.phase().name()
                );
            } else {
                tracing::warn!(
                    "the arm did not start moving within {} ms: motion command sent again ({} so far)",
                    self.arm_ack_ms,
                    c.arm_resends
                );
            }
            self.arm_reported = (c.arm_resends, c.arm_unanswered);
        }
        Ok(if self.machine.finished() {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }

    fn stop(&mut self) {
        let c = self.machine.counts();
        println!(
            "GRASP {{\"picks_started\":{},\"picks_released\":{},\"picks_failed\":{},\"vision_tightenings\":{},\"tactile_tightenings\":{},\"guard_clamps\":{},\"arm_resends\":{},\"arm_unanswered\":{},\"unholdable\":{}}}",
            c.picks_started,
            c.picks_released,
            c.picks_failed,
            c.vision_tightenings,
            c.tactile_tightenings,
            c.guard_clamps,
            c.arm_resends,
            c.arm_unanswered,
            c.unholdable
        );
    }
}
