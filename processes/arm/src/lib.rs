//! The arm process: takes `grasp/arm_command` (run a trajectory segment, freeze, resume, move,
//! retreat), hands each valid command to an [`ArmDriver`], and publishes the driver's state on
//! `arm/state` every cycle (100 Hz by default). A freeze ordered by the supervisor's safe state
//! is applied whatever the grasp process says, and nothing but an explicit resume lifts it.
//!
//! The driver is a trait so that a real arm plugs in beside the simulated one, which
//! [`process::Arm`] reaches over the world process's ports (`world/arm_drive`,
//! `world/arm_state`).

#![forbid(unsafe_code)]

pub mod process;

use shm_types::{ArmCommand, ArmCommandKind, ArmState, Finite};

/// What an arm driver does. A real arm's driver implements it over its own protocol.
pub trait ArmDriver {
    /// Sends a command to the arm.
    fn command(&mut self, cmd: &ArmCommand) -> Result<(), String>;
    /// The latest state of the arm, if one arrived since the last call.
    fn state(&mut self) -> Result<Option<ArmState>, String>;
}

/// Why a command was not passed on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Unknown command kind code.
    BadKind,
    /// NaN or infinite target or speed.
    NonFinite,
    /// The arm is frozen by a safe state; only `Resume` lifts it.
    Frozen,
}

/// The arm process's logic: validation and the safe-state freeze.
#[derive(Debug, Clone, Default)]
pub struct ArmGate {
    frozen_by_safety: bool,
    /// Commands passed to the driver.
    pub passed: u64,
    /// Commands refused.
    pub refused: u64,
}

impl ArmGate {
    /// A gate that passes commands.
    pub fn new() -> Self {
        ArmGate::default()
    }

    /// `true` while a safe-state freeze holds.
    pub fn frozen(&self) -> bool {
        self.frozen_by_safety
    }

    /// A safe state: returns the freeze command to send to the driver now.
    pub fn safety_freeze(&mut self, now_ns: u64) -> ArmCommand {
        self.frozen_by_safety = true;
        let mut c: ArmCommand = bytemuck::Zeroable::zeroed();
        c.stamp = shm_types::Stamp::captured_at(now_ns);
        c.kind = ArmCommandKind::Freeze.code();
        c
    }

    /// Checks a command from the grasp process: `Ok` means pass it to the driver.
    pub fn step(&mut self, cmd: &ArmCommand) -> Result<(), Refusal> {
        let verdict = self.verdict(cmd);
        match verdict {
            Ok(()) => self.passed += 1,
            Err(_) => self.refused += 1,
        }
        verdict
    }

    fn verdict(&mut self, cmd: &ArmCommand) -> Result<(), Refusal> {
        let kind = ArmCommandKind::try_from(cmd.kind).map_err(|_| Refusal::BadKind)?;
        if !cmd.is_finite() {
            return Err(Refusal::NonFinite);
        }
        match kind {
            ArmCommandKind::Resume => {
                self.frozen_by_safety = false;
                Ok(())
            }
            ArmCommandKind::Freeze => Ok(()),
            _ if self.frozen_by_safety => Err(Refusal::Frozen),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    fn cmd(kind: ArmCommandKind) -> ArmCommand {
        let mut c = ArmCommand::zeroed();
        c.kind = kind.code();
        c
    }

    #[test]
    fn commands_pass_until_a_safety_freeze_and_only_resume_lifts_it() {
        let mut g = ArmGate::new();
        assert_eq!(g.step(&cmd(ArmCommandKind::Run)), Ok(()));
        let freeze = g.safety_freeze(5);
        assert_eq!(freeze.kind, ArmCommandKind::Freeze.code());
        assert_eq!(g.step(&cmd(ArmCommandKind::Run)), Err(Refusal::Frozen));
        assert_eq!(g.step(&cmd(ArmCommandKind::MoveTo)), Err(Refusal::Frozen));
        assert_eq!(g.step(&cmd(ArmCommandKind::Freeze)), Ok(()));
        assert_eq!(g.step(&cmd(ArmCommandKind::Resume)), Ok(()));
        assert_eq!(g.step(&cmd(ArmCommandKind::Run)), Ok(()));
        assert_eq!((g.passed, g.refused), (4, 2));
    }

    #[test]
    fn bad_kinds_and_nan_targets_are_refused() {
        let mut g = ArmGate::new();
        let mut c = cmd(ArmCommandKind::MoveTo);
        c.kind = 99;
        assert_eq!(g.step(&c), Err(Refusal::BadKind));
        let mut c = cmd(ArmCommandKind::MoveTo);
        c.target[2] = f32::NAN;
        assert_eq!(g.step(&c), Err(Refusal::NonFinite));
    }
}
