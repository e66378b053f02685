//! Range checks of what the supervisor reads, beyond the runtime's CRC, NaN, repeat and age
//! checks: values a healthy publisher never sends. A refused message is counted and logged.

use shm_types::{
    ArmCommand, ArmCommandKind, GripCommand, GripMode, Heartbeat, MAX_TACTELS, ProcessState,
    TactileSample,
};

/// Largest force a tactel or a grip command may carry, newtons (the T42 hand squeezes a few
/// newtons; 200 N is far outside anything it can do).
pub const FORCE_MAX_N: f32 = 200.0;
/// Smallest force a tactel may read, newtons (noise around zero).
pub const FORCE_MIN_N: f32 = -5.0;

/// A message whose values can be checked against their documented ranges.
pub trait Plausible {
    /// `true` when every value is inside its range.
    fn plausible(&self) -> bool {
        true
    }
}

impl Plausible for TactileSample {
    fn plausible(&self) -> bool {
        self.n_tactels as usize <= MAX_TACTELS
            && self
                .forces()
                .iter()
                .all(|f| (FORCE_MIN_N..=FORCE_MAX_N).contains(f))
    }
}

impl Plausible for GripCommand {
    fn plausible(&self) -> bool {
        GripMode::try_from(self.mode).is_ok() && (0.0..=FORCE_MAX_N).contains(&self.force_n)
    }
}

impl Plausible for ArmCommand {
    fn plausible(&self) -> bool {
        ArmCommandKind::try_from(self.kind).is_ok() && self.speed_mm_s >= 0.0
    }
}

impl Plausible for Heartbeat {
    fn plausible(&self) -> bool {
        ProcessState::try_from(self.state).is_ok()
    }
}

macro_rules! unchecked {
    ($($t:ty),+) => {$( impl Plausible for $t {} )+};
}
unchecked!(
    shm_types::VisionIndexes,
    shm_types::VisionEvent,
    shm_types::SlipState,
    shm_types::ActuatorState,
    shm_types::ArmState,
    shm_types::PhaseEvent,
    shm_types::GripDecision,
    shm_types::Health,
    shm_types::BudgetViolation,
    shm_types::SafetyOrder,
    shm_types::WorldTruth,
    shm_types::SceneState
);

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    #[test]
    fn tactile_forces_outside_the_range_are_implausible() {
        let mut s = TactileSample::zeroed();
        s.n_tactels = 2;
        s.force_n[0] = 1.5;
        assert!(s.plausible());
        s.force_n[1] = 5_000.0;
        assert!(!s.plausible());
        s.force_n[1] = -50.0;
        assert!(!s.plausible());
        // A force beyond n_tactels is not read.
        s.force_n[1] = 0.0;
        s.force_n[5] = 5_000.0;
        assert!(s.plausible());
        s.n_tactels = 1_000;
        assert!(!s.plausible());
    }

    #[test]
    fn a_grip_command_with_an_unknown_mode_is_implausible() {
        let mut c = GripCommand::zeroed();
        c.mode = GripMode::Hold.code();
        c.force_n = 2.0;
        assert!(c.plausible());
        c.mode = 99;
        assert!(!c.plausible());
    }
}
