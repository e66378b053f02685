//! The simulated cell's hand: the drive goes to the world on `WORLD_HAND_DRIVE` as a
//! [`GripCommand`] (mode, force, position, speed as the safety layer decided, stamped with the
//! origin of the command it derives from), and the simulated servo's state comes back on
//! `WORLD_HAND_STATE` as an [`ActuatorState`] (position, velocity, current, force, `mode`
//! `ReleasePower` when its torque is off, `hw_error`).

use bytemuck::Zeroable;
use shm_types::{ActuatorState, CommandCause, GripCommand, GripMode, SafetyState, Stamp};

use crate::safety::{ServoAction, ServoState};

/// The world's hand, as the actuator process reaches it over the world's ports
/// ([`crate::process::Actuator`]): what its messages mean to the safety layer.
#[derive(Debug)]
pub struct SimHand;

impl SimHand {
    /// The state message as the safety layer sees it.
    pub fn servo_state(s: &ActuatorState) -> ServoState {
        ServoState {
            valid: true,
            position_rad: s.position_rad,
            velocity_rad_s: s.velocity_rad_s,
            current_ma: s.current_ma,
            force_n: s.force_n,
            torque_on: s.mode != GripMode::ReleasePower.code(),
            hw_error: s.hw_error,
        }
    }

    /// The drive message for an action.
    pub fn drive_message(action: &ServoAction) -> GripCommand {
        let mut c = GripCommand::zeroed();
        c.stamp = Stamp::captured_at(action.cause.origin_ns);
        c.mode = action.drive.mode.code();
        c.cause = if action.safety == SafetyState::Normal {
            CommandCause::Phase
        } else {
            CommandCause::Safety
        }
        .code();
        c.force_n = action.drive.force_n;
        c.position_rad = action.drive.position_rad;
        c.speed_rad_s = action.drive.speed_rad_s;
        c
    }
}
