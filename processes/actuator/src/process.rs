//! The actuator as a graph process ([`runtime::contract::Process`]): released by every
//! `grasp/grip_command`, and every `cycle_ms` when none arrives (the servo cycle, which also
//! feeds the safety layer's command watchdog and the servos' Bus Watchdog). Each release
//! passes the newest command through the [`SafetyLayer`], drives the hand and sends what it
//! applied on `actuator/state`.
//!
//! Backends: `sim` — the simulated cell's hand over the world's ports (the drive out on
//! `world/hand_drive`, the servo's state in on `world/hand_state`); `dynamixel` — the two
//! Protocol 2.0 servos of a T42 hand on a serial bus ([`T42Hand`]), the hardware side of the
//! process, read before and written after the safety layer's step as ros2_control's hardware
//! interface is around its controller.

use std::time::Duration;

use runtime::contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use runtime::{Flow, Invalid, ProcessSpec};
use shm_types::{
    ActuatorState, GripCommand, ProcessState, SafetyOrder, SafetyOrderKind, SafetyReason,
    SafetyState, service,
};

use crate::ActuatorParams;
use crate::backend::Hand;
use crate::backend::dynamixel::T42Hand;
use crate::backend::sim::SimHand;
use crate::dynamixel::LatencyTimer;
use crate::safety::{Fault, SafetyLayer, ServoAction, ServoState};

/// The actuator backends this build has.
pub const BACKENDS: &[&str] = &["sim", "dynamixel"];

/// The hand the process drives.
enum Backend {
    /// The world's hand; the last state read.
    Sim(ServoState),
    /// A T42 hand on Dynamixel servos.
    Dynamixel(Box<T42Hand>),
}

/// The `actuator` process.
pub struct Actuator {
    layer: SafetyLayer,
    backend: Backend,
    cycle: Duration,
    attached: bool,
    state: ProcessState,
    last_error_log_ns: u64,
}

impl std::fmt::Debug for Actuator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Actuator")
            .field("safety", &self.layer.state())
            .field("attached", &self.attached)
            .finish_non_exhaustive()
    }
}

impl Actuator {
    /// The safety layer inside.
    pub fn layer(&self) -> &SafetyLayer {
        &self.layer
    }

    /// The servo state of this cycle: the newest `world/hand_state` (sim; the last one marked
    /// not valid when none came since the last cycle), or a bus read (dynamixel).
    fn read(&mut self, now_ns: u64, inbox: &mut impl Inbox) -> Result<ServoState, StepError> {
        Ok(match &mut self.backend {
            Backend::Sim(last) => {
                let mut newest: Option<ActuatorState> = None;
                while let Some(s) = inbox.next::<ActuatorState>(service::WORLD_HAND_STATE)? {
                    newest = Some(s);
                }
                match newest {
                    Some(s) => {
                        *last = SimHand::servo_state(&s);
                        *last
                    }
                    None => ServoState {
                        valid: false,
                        ..*last
                    },
                }
            }
            Backend::Dynamixel(hand) => hand.read(now_ns),
        })
    }

    /// Drives the hand; returns when the drive was applied, on the executor's clock.
    fn write(
        &mut self,
        action: &ServoAction,
        now_ns: u64,
        out: &mut impl Outbox,
    ) -> Result<u64, StepError> {
        match &mut self.backend {
            Backend::Sim(_) => {
                out.send(service::WORLD_HAND_DRIVE, SimHand::drive_message(action))?;
            }
            Backend::Dynamixel(hand) => {
                if let Err(e) = hand.write(action, now_ns)
                    && now_ns.saturating_sub(self.last_error_log_ns) > 1_000_000_000
                {
                    self.last_error_log_ns = now_ns;
                    tracing::warn!("servo write failed: {e}");
                }
            }
        }
        Ok(out.clock_ns())
    }
}

impl Process for Actuator {
    const KIND: &'static str = "actuator";
    type Params = ActuatorParams;
    const PORTS: Ports = Ports {
        inputs: &[
            // Orders first: a HOLD applies to the command of the same cycle.
            InPort::optional(service::SUPERVISOR_ORDER).quiet(),
            InPort::required(service::GRIP_COMMAND),
            // The sim backend's servo, published every physics step: read at each cycle.
            InPort::optional(service::WORLD_HAND_STATE).quiet(),
        ],
        outputs: &[service::ACTUATOR_STATE, service::WORLD_HAND_DRIVE],
    };

    fn new(params: &ActuatorParams, entry: &ProcessSpec) -> Result<Self, Invalid> {
        let layer =
            SafetyLayer::new(params.safety).map_err(|e| Invalid::new("safety", e.to_string()))?;
        let backend = match entry.backend.as_str() {
            "sim" => {
                runtime::contract::require_input(
                    entry,
                    service::WORLD_HAND_STATE,
                    "the sim backend",
                )?;
                Backend::Sim(ServoState::default())
            }
            "dynamixel" => {
                let Some(config) = params.dynamixel.clone() else {
                    return Err(Invalid::new(
                        "dynamixel",
                        "the dynamixel backend needs a [process.params.dynamixel] table (port, fingers)",
                    ));
                };
                let port = config.port.clone();
                let (hand, latency) =
                    T42Hand::open(config).map_err(|e| Invalid::new("dynamixel", e.to_string()))?;
                match &latency {
                    LatencyTimer::Ms { ms, path } => {
                        tracing::info!(latency_timer_ms = ms, file = %path.display(), "USB-serial latency timer");
                    }
                    LatencyTimer::NotUsbSerial { .. } => {
                        tracing::info!(port = %port.display(), "not a USB-serial adapter: no latency timer");
                    }
                }
                if let Some(w) = latency.warning() {
                    tracing::warn!("{w}");
                }
                Backend::Dynamixel(Box::new(hand))
            }
            other => {
                return Err(Invalid::new(
                    "",
                    format!(
                        "backend \"{other}\" is not an actuator backend; use {}",
                        BACKENDS.join(" or ")
                    ),
                ));
            }
        };
        Ok(Actuator {
            layer,
            backend,
            cycle: Duration::from_millis(params.cycle_ms.max(1)),
            attached: false,
            state: ProcessState::Running,
            last_error_log_ns: 0,
        })
    }

    /// The servo cycle: the longest time between two releases.
    fn release_deadline(&self, _entry: &ProcessSpec) -> Option<Duration> {
        Some(self.cycle)
    }

    fn step(
        &mut self,
        _wake: Wake,
        now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<Flow, StepError> {
        while let Some(o) = inbox.next::<SafetyOrder>(service::SUPERVISOR_ORDER)? {
            apply_order(&mut self.layer, &o);
        }
        let mut command: Option<GripCommand> = None;
        while let Some(c) = inbox.next::<GripCommand>(service::GRIP_COMMAND)? {
            command = Some(c);
        }
        self.layer
            .note_input_rejections(inbox.rejected_total(service::GRIP_COMMAND));
        let servo = if self.attached {
            self.read(now_ns, inbox)?
        } else {
            // The first cycle adopts the hand as found: torque, goals and mode unchanged.
            let found = match &mut self.backend {
                Backend::Dynamixel(hand) => hand
                    .attach(now_ns)
                    .map_err(|e| StepError::Process(format!("attaching to the hand: {e}")))?,
                Backend::Sim(_) => self.read(now_ns, inbox)?,
            };
            self.layer.attach(&found, now_ns);
            self.attached = true;
            tracing::info!(?found, safety = %self.layer.state(), "attached without changing torque");
            found
        };
        let (faults_before, faulted_before) = (self.layer.fault_counts(), self.layer.faulted());
        let action = self.layer.step(command, &servo, now_ns);
        // Fault onsets and their end are rare edges: logged once each.
        let faults = self.layer.fault_counts();
        for fault in Fault::ALL {
            if faults[fault as usize] > faults_before[fault as usize] {
                tracing::error!(
                    ?fault,
                    hw_error = servo.hw_error,
                    count = faults[fault as usize],
                    "hand fault: {}",
                    fault.reaction()
                );
            }
        }
        if faulted_before && !self.layer.faulted() {
            tracing::info!(safety = %action.safety, "hand fault over: the servos answer without error");
        }
        let applied_ns = self.write(&action, now_ns, out)?;
        out.send(
            service::ACTUATOR_STATE,
            crate::safety::state_message(&action, &servo, applied_ns, now_ns),
        )?;
        // A fault (the servo bus silent, a servo hardware error) is the device's: the
        // supervisor holds on a `Faulted` heartbeat.
        self.state = if self.layer.faulted() {
            ProcessState::Faulted
        } else if servo.valid && action.safety == SafetyState::Normal {
            ProcessState::Running
        } else {
            ProcessState::Degraded
        };
        Ok(Flow::Continue)
    }

    fn state(&self) -> ProcessState {
        self.state
    }

    fn stop(&mut self) {
        let faults = self.layer.fault_counts();
        tracing::info!(
            safety = %self.layer.state(),
            rejected = self.layer.rejected_total(),
            refused_orders = self.layer.refused_orders(),
            "stopped; hand faults: {:?}",
            Fault::ALL.map(|f| (f, faults[f as usize]))
        );
    }
}

/// Hands a supervisor's order to the safety layer, logging the changes it makes.
fn apply_order(layer: &mut SafetyLayer, o: &SafetyOrder) {
    let (Ok(kind), Ok(reason)) = (
        SafetyOrderKind::try_from(o.order),
        SafetyReason::try_from(o.reason),
    ) else {
        tracing::warn!(
            order = o.order,
            reason = o.reason,
            "unknown safety order refused"
        );
        return;
    };
    let was = layer.ordered_hold();
    if !layer.order(kind, reason) {
        tracing::warn!(
            ?kind,
            ?reason,
            "safety order refused: only an operator releases power"
        );
    } else if was != layer.ordered_hold() {
        tracing::info!(?kind, ?reason, "safety order");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use runtime::Graph;
    use runtime::contract::{Mailbox, Sent};
    use shm_types::{AnyMessage, CommandCause, GripMode, Message, Stamp};

    const GRAPH: &str = r#"
[graph]
name = "actuator-test"
prefix = "actuator_test"

[[process]]
name = "actuator"
kind = "actuator"
backend = "sim"
trigger = "grasp/grip_command"
outputs = ["actuator/state", "world/hand_drive"]
[[process.input]]
service = "grasp/grip_command"
[[process.input]]
service = "world/hand_state"
[process.params]
cycle_ms = 10

[[process]]
name = "grasp"
kind = "grasp"
period = "10 ms"
outputs = ["grasp/grip_command"]

[[process]]
name = "world"
kind = "world"
period = "1 ms"
outputs = ["world/hand_state"]
"#;

    fn actuator() -> Actuator {
        let g = Graph::parse(std::path::Path::new("a.toml"), GRAPH, None, 2).unwrap();
        let entry = g.processes.iter().find(|p| p.kind == "actuator").unwrap();
        Actuator::PORTS.check(entry).unwrap();
        let params: ActuatorParams = g.checked_params(entry).unwrap();
        let a = Actuator::new(&params, entry).unwrap();
        assert_eq!(a.release_deadline(entry), Some(Duration::from_millis(10)));
        a
    }

    /// The simulated servo holding an object at 0.8 rad with `force_n`.
    fn holding(force_n: f32) -> ActuatorState {
        let mut s = ActuatorState::zeroed();
        s.position_rad = 0.8;
        s.force_n = force_n;
        s.mode = GripMode::Force.code();
        s
    }

    fn force(origin_ns: u64, force_n: f32) -> GripCommand {
        let mut c = GripCommand::zeroed();
        c.stamp = Stamp::captured_at(origin_ns);
        c.mode = GripMode::Force.code();
        c.cause = CommandCause::TactileSlip.code();
        c.force_n = force_n;
        c
    }

    /// One cycle; the drive and the state it sent.
    fn cycle(a: &mut Actuator, inbox: &mut Mailbox, now: u64) -> (GripCommand, ActuatorState) {
        let mut out = Sent::default();
        out.begin(now);
        a.step(Wake::Release, now, inbox, &mut out).unwrap();
        let [
            (d, AnyMessage::GripCommand(drive)),
            (s, AnyMessage::ActuatorState(state)),
        ] = out.messages[..]
        else {
            panic!("{:?}", out.messages);
        };
        assert_eq!(
            (d, s),
            (service::WORLD_HAND_DRIVE.name, service::ACTUATOR_STATE.name)
        );
        (drive, state)
    }

    #[test]
    fn each_cycle_applies_the_newest_command_and_reports_it_with_its_origin() {
        let mut a = actuator();
        let mut inbox = Mailbox::default();
        // The first cycle adopts the hand as found.
        inbox.deliver(service::WORLD_HAND_STATE.name, holding(1.0).wrap());
        cycle(&mut a, &mut inbox, 1_000_000);
        inbox.deliver(service::WORLD_HAND_STATE.name, holding(1.0).wrap());
        inbox.deliver(service::GRIP_COMMAND.name, force(100, 1.5).wrap());
        inbox.deliver(service::GRIP_COMMAND.name, force(200, 2.0).wrap());
        let (drive, state) = cycle(&mut a, &mut inbox, 11_000_000);
        // The newer of the two commands is the one applied (the layer ramps the force to it).
        assert_eq!(state.stamp.origin_ns, 200);
        assert_eq!(drive.stamp.origin_ns, 200);
        assert!(drive.force_n > 1.0, "{}", drive.force_n);
        assert!(inbox.is_empty());
        assert_eq!(a.state(), ProcessState::Running);
        // A cycle without a new servo state drives on and says so: the state is not valid.
        let (drive, _) = cycle(&mut a, &mut inbox, 21_000_000);
        assert_eq!(drive.stamp.origin_ns, 200);
        assert_eq!(a.state(), ProcessState::Degraded);
        inbox.deliver(service::WORLD_HAND_STATE.name, holding(2.0).wrap());
        cycle(&mut a, &mut inbox, 31_000_000);
        assert_eq!(a.state(), ProcessState::Running);
    }

    #[test]
    fn a_sim_hand_without_world_state_and_an_unknown_backend_are_refused() {
        let g = Graph::parse(std::path::Path::new("a.toml"), GRAPH, None, 2).unwrap();
        let mut entry = g
            .processes
            .iter()
            .find(|p| p.kind == "actuator")
            .unwrap()
            .clone();
        let params: ActuatorParams = g.checked_params(&entry).unwrap();
        entry.backend = "can-bus".into();
        let e = Actuator::new(&params, &entry).unwrap_err();
        assert!(e.message.contains("sim or dynamixel"), "{e}");
        entry.backend = "sim".into();
        entry
            .inputs
            .retain(|i| i.topic != service::WORLD_HAND_STATE);
        assert!(Actuator::new(&params, &entry).is_err());
    }
}
