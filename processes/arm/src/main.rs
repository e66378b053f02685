//! `deftgrip-arm`: wiring of [`arm::ArmGate`] and an [`arm::ArmDriver`] to iceoryx2.
//!
//! Backends: `sim` (the world process's arm). A real arm's driver implements `ArmDriver` and is
//! added here.

use std::process::ExitCode;
use std::time::Duration;

use arm::{ArmDriver, ArmGate};
use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::{Input, Node, Output, Release, RuntimeError, monotonic_ns};
use shm_types::{
    ArmCommand, ArmCommandKind, ArmState, ProcessState, SafetyOrder, SafetyOrderKind, service,
};

/// The simulated arm: commands to `world/arm_drive`, state from `world/arm_state`.
struct SimArm {
    drive: Output<ArmCommand>,
    state: Input<ArmState>,
}

impl SimArm {
    fn new(node: &Node) -> Result<Self, RuntimeError> {
        Ok(SimArm {
            drive: Output::new(node, service::WORLD_ARM_DRIVE)?,
            state: Input::new(
                node,
                service::WORLD_ARM_STATE,
                Some(Duration::from_millis(100)),
            )?,
        })
    }
}

impl ArmDriver for SimArm {
    fn command(&mut self, cmd: &ArmCommand) -> Result<(), String> {
        self.drive.send(*cmd).map(|_| ()).map_err(|e| e.to_string())
    }

    fn state(&mut self) -> Result<Option<ArmState>, String> {
        self.state.latest(monotonic_ns()).map_err(|e| e.to_string())
    }
}

fn main() -> ExitCode {
    runtime::process::main("arm", |ctx| {
        let Release::Periodic(period) = ctx.spec.release else {
            return Err(RuntimeError::Other(format!(
                "process \"{}\" needs a period",
                ctx.spec.name
            )));
        };
        let mut driver: Box<dyn ArmDriver> = match ctx.spec.backend.as_str() {
            "sim" | "" => Box::new(SimArm::new(&ctx.node)?),
            other => {
                return Err(RuntimeError::Other(format!(
                    "process \"{}\": unknown arm backend \"{other}\"; available: sim",
                    ctx.spec.name
                )));
            }
        };
        let max_age = ctx
            .spec
            .inputs
            .iter()
            .find(|i| i.topic == service::ARM_COMMAND)
            .and_then(|i| i.max_age);
        let commands: Input<ArmCommand> = Input::new(&ctx.node, service::ARM_COMMAND, max_age)?;
        // The supervisor's safe-state orders, when the graph lists them as an input.
        let orders: Option<Input<SafetyOrder>> = match ctx
            .spec
            .inputs
            .iter()
            .find(|i| i.topic == service::SUPERVISOR_ORDER)
        {
            Some(i) => Some(Input::new(&ctx.node, service::SUPERVISOR_ORDER, i.max_age)?),
            None => None,
        };
        let mut state_out: Output<ArmState> = Output::new(&ctx.node, service::ARM_STATE)?;
        let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
        let mut gate = ArmGate::new();
        let mut stats = loop_stats();
        let mut failure = None;
        let mut listeners = vec![commands.listener()];
        listeners.extend(orders.as_ref().map(Input::listener));
        run_periodic(
            period,
            ctx.spec.deadline,
            &listeners,
            &mut stats,
            |tick, stats| {
                let now = monotonic_ns();
                let result = (|| -> Result<(), RuntimeError> {
                    while let Some(o) = match &orders {
                        Some(i) => i.receive(now)?,
                        None => None,
                    } {
                        match SafetyOrderKind::try_from(o.order) {
                            Ok(SafetyOrderKind::FreezeArm) if !gate.frozen() => {
                                tracing::info!("safe state: arm frozen");
                                driver
                                    .command(&gate.safety_freeze(now))
                                    .map_err(RuntimeError::Other)?;
                            }
                            Ok(SafetyOrderKind::Resume) if gate.frozen() => {
                                tracing::info!("safe state over: arm resumes");
                                let mut resume: ArmCommand = bytemuck::Zeroable::zeroed();
                                resume.stamp = shm_types::Stamp::captured_at(now);
                                resume.kind = ArmCommandKind::Resume.code();
                                if gate.step(&resume).is_ok() {
                                    driver.command(&resume).map_err(RuntimeError::Other)?;
                                }
                            }
                            _ => {}
                        }
                    }
                    let before = commands.counts();
                    while let Some(cmd) = commands.receive(now)? {
                        match gate.step(&cmd) {
                            Ok(()) => driver.command(&cmd).map_err(RuntimeError::Other)?,
                            Err(why) => tracing::warn!("arm command refused: {why:?}"),
                        }
                    }
                    if let Some(lost) = commands.counts().rejected_since(&before) {
                        tracing::warn!("arm command rejected by the input checks: {lost}");
                    }
                    if tick.input {
                        return Ok(());
                    }
                    if let Some(mut s) = driver.state().map_err(RuntimeError::Other)? {
                        // The state keeps the time the arm was read as its origin.
                        s.stamp = shm_types::Stamp::captured_at(s.stamp.origin_ns);
                        state_out.send(s)?;
                    }
                    liveness.tick(now, ProcessState::Running, stats, &[commands.counts()])
                })();
                match result {
                    Ok(()) => Flow::Continue,
                    Err(e) => {
                        failure = Some(e);
                        Flow::Stop
                    }
                }
            },
        )?;
        failure.map_or(Ok(()), Err)
    })
}
