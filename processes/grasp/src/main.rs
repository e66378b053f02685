//! `deftgrip-grasp`: wiring of [`grasp::GraspMachine`] to iceoryx2.
//!
//! Periodic (the graph's period, 100 Hz by default) for timeouts, and woken by every input so
//! that a slip setpoint or a vision event is answered as soon as it arrives, not at the next
//! release. Ends when the configured picks are done.

use std::process::ExitCode;

use grasp::{GraspMachine, GraspParams, Input as MachineInput, Outputs};
use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::graph::ProcessSpec;
use runtime::liveness::Liveness;
use runtime::{Input, Node, Output, Release, RuntimeError, monotonic_ns};
use shm_types::service::{self, Topic};
use shm_types::{
    ActuatorState, ArmCommand, ArmState, GripCommand, Message, PhaseEvent, ProcessState,
    SafetyOrder, SafetyOrderKind, SlipState, VisionEvent,
};

fn input<T: Message + iceoryx2::prelude::ZeroCopySend>(
    node: &Node,
    spec: &ProcessSpec,
    topic: Topic,
) -> Result<Option<Input<T>>, RuntimeError> {
    match spec.inputs.iter().find(|i| i.topic == topic) {
        Some(i) => Ok(Some(Input::new(node, topic, i.max_age)?)),
        None => Ok(None),
    }
}

fn main() -> ExitCode {
    runtime::process::main("grasp", |ctx| {
        let params: GraspParams = ctx.checked_params()?;
        let Release::Periodic(period) = ctx.spec.release else {
            return Err(RuntimeError::Other(format!(
                "process \"{}\" needs a period",
                ctx.spec.name
            )));
        };
        let vision: Option<Input<VisionEvent>> =
            input(&ctx.node, &ctx.spec, service::VISION_EVENT)?;
        let slip: Option<Input<SlipState>> = input(&ctx.node, &ctx.spec, service::SLIP_STATE)?;
        let actuator: Option<Input<ActuatorState>> =
            input(&ctx.node, &ctx.spec, service::ACTUATOR_STATE)?;
        let arm: Option<Input<ArmState>> = input(&ctx.node, &ctx.spec, service::ARM_STATE)?;
        let orders: Option<Input<SafetyOrder>> =
            input(&ctx.node, &ctx.spec, service::SUPERVISOR_ORDER)?;
        if params.sensing.vision() && vision.is_none() {
            return Err(RuntimeError::Other(
                "sensing includes vision but vision/event is not an input".into(),
            ));
        }
        if params.sensing.tactile() && slip.is_none() {
            return Err(RuntimeError::Other(
                "sensing includes tactile but slip/state is not an input".into(),
            ));
        }
        let mut grip_out: Output<GripCommand> = Output::new(&ctx.node, service::GRIP_COMMAND)?;
        let mut arm_out: Output<ArmCommand> = Output::new(&ctx.node, service::ARM_COMMAND)?;
        let mut phase_out: Output<PhaseEvent> = Output::new(&ctx.node, service::PHASE)?;
        let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
        let mut machine = GraspMachine::new(&params);
        let mut stats = loop_stats();
        let mut failure = None;
        let mut arm_reported = (0u32, 0u32);
        let listeners: Vec<_> = [
            vision.as_ref().map(Input::listener),
            slip.as_ref().map(Input::listener),
            actuator.as_ref().map(Input::listener),
            arm.as_ref().map(Input::listener),
            orders.as_ref().map(Input::listener),
        ]
        .into_iter()
        .flatten()
        .collect();

        let mut publish = |out: Outputs| -> Result<(), RuntimeError> {
            // Phase first: consumers (slip, vision) learn of the transition before the command.
            if let Some(p) = out.phase {
                tracing::info!(
                    "phase {} → {} (attempt {}, grip {:.2} N)",
                    shm_types::Phase::try_from(p.from).map_or("?", |x| x.name()),
                    shm_types::Phase::try_from(p.to).map_or("?", |x| x.name()),
                    p.attempt,
                    p.grip_n
                );
                phase_out.send(p)?;
            }
            if let Some(g) = out.grip {
                grip_out.send(g)?;
            }
            if let Some(a) = out.arm {
                arm_out.send(a)?;
            }
            Ok(())
        };

        run_periodic(
            period,
            ctx.spec.deadline,
            &listeners,
            &mut stats,
            |tick, stats| {
                let result = (|| -> Result<Flow, RuntimeError> {
                    let now = monotonic_ns();
                    if let Some(i) = &orders {
                        while let Some(o) = i.receive(now)? {
                            if o.order == SafetyOrderKind::Hold.code() {
                                publish(machine.step(MachineInput::SafeHold, monotonic_ns()))?;
                            }
                        }
                    }
                    if let Some(i) = &arm {
                        while let Some(m) = i.receive(now)? {
                            publish(machine.step(MachineInput::Arm(m), monotonic_ns()))?;
                        }
                    }
                    if let Some(i) = &actuator {
                        while let Some(m) = i.receive(now)? {
                            publish(machine.step(MachineInput::Actuator(m), monotonic_ns()))?;
                        }
                    }
                    if let Some(i) = &vision {
                        while let Some(m) = i.receive(now)? {
                            publish(machine.step(MachineInput::Vision(m), monotonic_ns()))?;
                        }
                    }
                    if let Some(i) = &slip {
                        while let Some(m) = i.receive(now)? {
                            publish(machine.step(MachineInput::Slip(m), monotonic_ns()))?;
                        }
                    }
                    if tick.input {
                        return Ok(Flow::Continue);
                    }
                    publish(machine.step(MachineInput::Tick, now))?;
                    let c = machine.counts();
                    if (c.arm_resends, c.arm_unanswered) != arm_reported {
                        if c.arm_unanswered > arm_reported.1 {
                            tracing::error!(
                                "the arm did not answer a motion command sent {} times: pick given up ({})",
                                params.arm_resends + 1,
                                machine.phase().name()
                            );
                        } else {
                            tracing::warn!(
                                "the arm did not start moving within {} ms: motion command sent again ({} so far)",
                                params.arm_ack_ms,
                                c.arm_resends
                            );
                        }
                        arm_reported = (c.arm_resends, c.arm_unanswered);
                    }
                    let counts = [
                        vision.as_ref().map(Input::counts).unwrap_or_default(),
                        slip.as_ref().map(Input::counts).unwrap_or_default(),
                        actuator.as_ref().map(Input::counts).unwrap_or_default(),
                        arm.as_ref().map(Input::counts).unwrap_or_default(),
                    ];
                    liveness.tick(now, ProcessState::Running, stats, &counts)?;
                    Ok(if machine.finished() {
                        Flow::Stop
                    } else {
                        Flow::Continue
                    })
                })();
                result.unwrap_or_else(|e| {
                    failure = Some(e);
                    Flow::Stop
                })
            },
        )?;
        if let Some(e) = failure {
            return Err(e);
        }
        let c = machine.counts();
        println!(
            "GRASP {{\"picks_started\":{},\"picks_released\":{},\"picks_failed\":{},\"vision_tightenings\":{},\"tactile_tightenings\":{},\"guard_clamps\":{},\"arm_resends\":{},\"arm_unanswered\":{}}}",
            c.picks_started,
            c.picks_released,
            c.picks_failed,
            c.vision_tightenings,
            c.tactile_tightenings,
            c.guard_clamps,
            c.arm_resends,
            c.arm_unanswered
        );
        Ok(())
    })
}
