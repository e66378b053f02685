//! Every service of the graph, in one place.
//!
//! A service's full iceoryx2 name is `deftgrip/<graph prefix>/<topic>`, so two graphs (two
//! tests, two cells on one PC) with different prefixes never see each other's services. The
//! runtime also puts the prefix into the iceoryx2 config, which keeps their shared-memory files
//! apart too.

/// What flows on a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Payload {
    /// A fixed-size message; the string is its iceoryx2 type name.
    Message(&'static str),
    /// A `[u8]` slice with a [`crate::FrameHeader`] user header.
    Frame,
}

/// One service of the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topic {
    /// Name below the graph prefix, `<process>/<what>`.
    pub name: &'static str,
    /// Payload carried.
    pub payload: Payload,
    /// Command services admit exactly one publisher (DESIGN §5).
    pub command: bool,
    /// What it is for, shown by `deftgrip check` and in docs.
    pub doc: &'static str,
}

macro_rules! topics {
    ($( $(#[$m:meta])* $id:ident = $name:literal, $payload:expr, $command:literal, $doc:literal; )+) => {
        $( $(#[$m])* pub const $id: Topic = Topic { name: $name, payload: $payload, command: $command, doc: $doc }; )+
        /// Every topic, for lookup by name.
        pub const ALL: &[Topic] = &[$($id),+];
    };
}

const fn msg(type_name: &'static str) -> Payload {
    Payload::Message(type_name)
}

topics! {
    CAMERA_FRAME = "camera/frame", Payload::Frame, false,
        "camera frames, [u8] slice with a FrameHeader, written in place";
    TACTILE_SAMPLE = "tactile/sample", msg("deftgrip.TactileSample.v1"), false,
        "tactel forces at the sampling rate";
    VISION_INDEXES = "vision/indexes", msg("deftgrip.VisionIndexes.v1"), false,
        "paper 000 indexes for every frame";
    VISION_EVENT = "vision/event", msg("deftgrip.VisionEvent.v1"), false,
        "contact, stop-closing, slip, rotation, collision";
    SLIP_STATE = "slip/state", msg("deftgrip.SlipState.v1"), false,
        "paper 001 regulator output for every tactile sample";
    GRIP_COMMAND = "grasp/grip_command", msg("deftgrip.GripCommand.v1"), true,
        "commands to the hand";
    ARM_COMMAND = "grasp/arm_command", msg("deftgrip.ArmCommand.v1"), true,
        "commands to the arm";
    PHASE = "grasp/phase", msg("deftgrip.PhaseEvent.v1"), false,
        "phase machine transitions";
    GRIP_DECISION = "grasp/decision", msg("deftgrip.GripDecision.v1"), false,
        "grip-force decisions: channel, evidence, old and new grip, the force window";
    ACTUATOR_STATE = "actuator/state", msg("deftgrip.ActuatorState.v1"), false,
        "what the hand actuator applied";
    ARM_STATE = "arm/state", msg("deftgrip.ArmState.v1"), false,
        "arm pose and progress";
    WORLD_TRUTH = "world/truth", msg("deftgrip.WorldTruth.v1"), false,
        "ground truth of the simulated cell";
    WORLD_SCENE = "world/scene", msg("deftgrip.SceneState.v1"), false,
        "simulated cell: what the sim camera renders (poses, deformation, lighting)";
    WORLD_TACTILE = "world/tactile", msg("deftgrip.TactileSample.v1"), false,
        "simulated cell: tactel forces for the tactile sim backend";
    WORLD_HAND_DRIVE = "world/hand_drive", msg("deftgrip.GripCommand.v1"), true,
        "simulated cell: what the actuator sim backend applies to the simulated servo";
    WORLD_HAND_STATE = "world/hand_state", msg("deftgrip.ActuatorState.v1"), false,
        "simulated cell: simulated servo position, velocity, current";
    WORLD_ARM_DRIVE = "world/arm_drive", msg("deftgrip.ArmCommand.v1"), true,
        "simulated cell: what the arm sim backend sends to the simulated arm";
    WORLD_ARM_STATE = "world/arm_state", msg("deftgrip.ArmState.v1"), false,
        "simulated cell: simulated arm pose and progress";
    HEARTBEAT = "graph/heartbeat", msg("deftgrip.Heartbeat.v1"), false,
        "liveness from inside every process loop";
    HEALTH = "graph/health", msg("deftgrip.Health.v2"), false,
        "counters and timings of every process";
    VIOLATION = "supervisor/violation", msg("deftgrip.BudgetViolation.v1"), false,
        "budgets and deadlines broken";
    SUPERVISOR_ORDER = "supervisor/order", msg("deftgrip.SafetyOrder.v1"), true,
        "safe-state orders of the supervisor (HOLD, freeze the arm, resume, release power)";
    SMOKE_PING = "smoke/ping", msg("deftgrip.TactileSample.v1"), false,
        "smoke graph: stamped samples from the producer";
    SMOKE_PONG = "smoke/pong", msg("deftgrip.TactileSample.v1"), false,
        "smoke graph: the samples echoed back";
}

/// The request-response service of `deftgrip ctl` ([`crate::CtlRequest`] →
/// [`crate::CtlReply`]), served by the supervisor, below the graph's prefix.
pub const CTL: &str = "supervisor/ctl";

/// The topic called `name`, if the graph has one.
pub fn find(name: &str) -> Option<Topic> {
    ALL.iter().copied().find(|t| t.name == name)
}

/// Full iceoryx2 service name of `topic` under a graph prefix.
pub fn full_name(prefix: &str, topic: &Topic) -> String {
    format!("deftgrip/{prefix}/{}", topic.name)
}

/// The iceoryx2 name of the [`CTL`] service of a graph.
pub fn ctl_name(prefix: &str) -> String {
    format!("deftgrip/{prefix}/{CTL}")
}

/// A graph prefix may hold ASCII letters, digits, `_` and `-`, 1–32 characters, because it
/// also becomes part of shared-memory file names.
pub fn valid_prefix(prefix: &str) -> bool {
    (1..=32).contains(&prefix.len())
        && prefix
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_names_are_unique_and_found_by_name() {
        for (i, a) in ALL.iter().enumerate() {
            assert_eq!(find(a.name), Some(*a));
            for b in &ALL[i + 1..] {
                assert_ne!(a.name, b.name);
            }
        }
        assert_eq!(find("tactile/samples"), None);
    }

    #[test]
    fn full_names_carry_the_prefix() {
        assert_eq!(
            full_name("cell_a", &TACTILE_SAMPLE),
            "deftgrip/cell_a/tactile/sample"
        );
    }

    #[test]
    fn prefixes_that_would_break_file_names_are_refused() {
        assert!(valid_prefix("t42-cell_2"));
        assert!(!valid_prefix(""));
        assert!(!valid_prefix("a/b"));
        assert!(!valid_prefix("space here"));
        assert!(!valid_prefix(&"x".repeat(33)));
    }

    #[test]
    fn only_commands_admit_a_single_publisher() {
        let commands: Vec<_> = ALL.iter().filter(|t| t.command).map(|t| t.name).collect();
        assert_eq!(
            commands,
            [
                "grasp/grip_command",
                "grasp/arm_command",
                "world/hand_drive",
                "world/arm_drive",
                "supervisor/order"
            ]
        );
    }
}
