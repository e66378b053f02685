//! The arm as a graph process ([`runtime::contract::Process`]): periodic (100 Hz by default)
//! for its state, and woken by every command and safety order so that a freeze applies as it
//! arrives.
//!
//! Backend `sim` (the graph's default): the simulated cell's arm, reached over the world
//! process's ports — each passed command goes out on `world/arm_drive`, the newest
//! `world/arm_state` becomes `arm/state`. The only backend so far; a real arm's driver
//! ([`crate::ArmDriver`]) is another.

use bytemuck::Zeroable;
use runtime::contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use runtime::{Flow, Invalid, ProcessSpec};
use serde::Deserialize;
use shm_types::{
    ArmCommand, ArmCommandKind, ArmState, SafetyOrder, SafetyOrderKind, Stamp, service,
};

use crate::ArmGate;

/// `[process.params]` of an `arm` process: none yet; the backend is the entry's `backend`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmParams {}

/// The arm backends this build has.
pub const BACKENDS: &[&str] = &["sim"];

impl runtime::Validate for ArmParams {
    fn validate_params(&self, _entry: &ProcessSpec) -> Result<(), Invalid> {
        Ok(())
    }
}

/// The `arm` process.
#[derive(Debug)]
pub struct Arm {
    gate: ArmGate,
}

impl Arm {
    /// The gate inside (commands passed and refused, the freeze).
    pub fn gate(&self) -> &ArmGate {
        &self.gate
    }

    /// Hands a passed command to the backend.
    fn command(&mut self, cmd: &ArmCommand, out: &mut impl Outbox) -> Result<(), StepError> {
        Ok(out.send(service::WORLD_ARM_DRIVE, *cmd)?)
    }
}

impl Process for Arm {
    const KIND: &'static str = "arm";
    type Params = ArmParams;
    const PORTS: Ports = Ports {
        // Safety orders first: a freeze applies before any command of the same wake.
        inputs: &[
            InPort::optional(service::SUPERVISOR_ORDER),
            InPort::required(service::ARM_COMMAND),
            // Published every physics step; read at the arm's own releases.
            InPort::optional(service::WORLD_ARM_STATE).quiet(),
        ],
        outputs: &[service::ARM_STATE, service::WORLD_ARM_DRIVE],
    };

    fn new(params: &ArmParams, entry: &ProcessSpec) -> Result<Self, Invalid> {
        let _ = params;
        if !matches!(entry.backend.as_str(), "sim" | "") {
            return Err(Invalid::new(
                "",
                format!(
                    "unknown arm backend \"{}\"; available: {} (a graph for a real cell names its arm's driver here)",
                    entry.backend,
                    BACKENDS.join(", ")
                ),
            ));
        }
        runtime::contract::require_input(entry, service::WORLD_ARM_STATE, "the sim backend")?;
        Ok(Arm {
            gate: ArmGate::new(),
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
            match SafetyOrderKind::try_from(o.order) {
                Ok(SafetyOrderKind::FreezeArm) if !self.gate.frozen() => {
                    tracing::info!("safe state: arm frozen");
                    let freeze = self.gate.safety_freeze(now_ns);
                    self.command(&freeze, out)?;
                }
                Ok(SafetyOrderKind::Resume) if self.gate.frozen() => {
                    tracing::info!("safe state over: arm resumes");
                    let mut resume = ArmCommand::zeroed();
                    resume.stamp = Stamp::captured_at(now_ns);
                    resume.kind = ArmCommandKind::Resume.code();
                    if self.gate.step(&resume).is_ok() {
                        self.command(&resume, out)?;
                    }
                }
                _ => {}
            }
        }
        while let Some(cmd) = inbox.next::<ArmCommand>(service::ARM_COMMAND)? {
            match self.gate.step(&cmd) {
                Ok(()) => self.command(&cmd, out)?,
                Err(why) => tracing::warn!("arm command refused: {why:?}"),
            }
        }
        if wake == Wake::Input {
            return Ok(Flow::Continue);
        }
        let mut newest: Option<ArmState> = None;
        while let Some(s) = inbox.next::<ArmState>(service::WORLD_ARM_STATE)? {
            newest = Some(s);
        }
        if let Some(mut s) = newest {
            // The state keeps the time the arm was read as its origin.
            s.stamp = Stamp::captured_at(s.stamp.origin_ns);
            out.send(service::ARM_STATE, s)?;
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::Graph;
    use runtime::contract::{Mailbox, Sent};
    use shm_types::{AnyMessage, Message};

    const GRAPH: &str = r#"
[graph]
name = "arm-test"
prefix = "arm_test"

[[process]]
name = "arm"
kind = "arm"
backend = "sim"
period = "10 ms"
outputs = ["arm/state", "world/arm_drive"]
[[process.input]]
service = "grasp/arm_command"
[[process.input]]
service = "world/arm_state"
[[process.input]]
service = "supervisor/order"

[[process]]
name = "grasp"
kind = "grasp"
period = "10 ms"
outputs = ["grasp/arm_command"]

[[process]]
name = "world"
kind = "world"
period = "1 ms"
outputs = ["world/arm_state"]

[[process]]
name = "supervisor"
kind = "supervisor"
outputs = ["supervisor/order"]
"#;

    fn arm() -> (Arm, ProcessSpec) {
        let g = Graph::parse(std::path::Path::new("arm.toml"), GRAPH, None, 2).unwrap();
        let entry = g
            .processes
            .iter()
            .find(|p| p.kind == "arm")
            .unwrap()
            .clone();
        Arm::PORTS.check(&entry).unwrap();
        (Arm::new(&ArmParams::default(), &entry).unwrap(), entry)
    }

    fn command(kind: ArmCommandKind) -> ArmCommand {
        let mut c = ArmCommand::zeroed();
        c.kind = kind.code();
        c
    }

    #[test]
    fn a_freeze_order_goes_out_before_the_commands_of_the_same_wake_and_stops_them() {
        let (mut a, _) = arm();
        let mut inbox = Mailbox::default();
        let mut out = Sent::default();
        inbox.deliver(
            service::ARM_COMMAND.name,
            command(ArmCommandKind::Run).wrap(),
        );
        let mut order = SafetyOrder::zeroed();
        order.order = SafetyOrderKind::FreezeArm.code();
        inbox.deliver(service::SUPERVISOR_ORDER.name, order.wrap());
        a.step(Wake::Input, 1_000, &mut inbox, &mut out).unwrap();
        // One message only: the freeze; the run command that came first is refused.
        assert_eq!(out.messages.len(), 1, "{:?}", out.messages);
        let (topic, AnyMessage::ArmCommand(c)) = out.messages[0] else {
            panic!("{:?}", out.messages[0]);
        };
        assert_eq!(topic, service::WORLD_ARM_DRIVE.name);
        assert_eq!(c.kind, ArmCommandKind::Freeze.code());
        assert!(a.gate().frozen());
        assert_eq!(a.gate().refused, 1);
        // An input wake sends no state; a release sends the newest world state only.
        let mut s1 = ArmState::zeroed();
        s1.stamp.origin_ns = 5;
        let mut s2 = s1;
        s2.stamp.origin_ns = 9;
        inbox.deliver(service::WORLD_ARM_STATE.name, s1.wrap());
        inbox.deliver(service::WORLD_ARM_STATE.name, s2.wrap());
        out.messages.clear();
        a.step(Wake::Release, 2_000, &mut inbox, &mut out).unwrap();
        assert_eq!(out.messages.len(), 1);
        let (topic, AnyMessage::ArmState(s)) = out.messages[0] else {
            panic!("{:?}", out.messages[0]);
        };
        assert_eq!(topic, service::ARM_STATE.name);
        assert_eq!(s.stamp.origin_ns, 9);
        assert!(inbox.is_empty());
    }

    #[test]
    fn an_unknown_backend_and_a_sim_arm_without_world_state_are_refused() {
        let (_, mut entry) = arm();
        entry.backend = "ur5".into();
        let e = Arm::new(&ArmParams::default(), &entry).unwrap_err();
        assert!(e.message.contains("available: sim"), "{e}");
        let (_, mut entry) = arm();
        entry.inputs.retain(|i| i.topic != service::WORLD_ARM_STATE);
        assert!(Arm::new(&ArmParams::default(), &entry).is_err());
    }
}
