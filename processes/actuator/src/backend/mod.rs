//! Backends drive the hand: [`sim`] the world's simulated hand (over the world's ports, which
//! the actuator process owns), [`dynamixel`] the two Dynamixel servos of a T42 hand behind
//! [`Hand`]; both below the same safety layer.

pub mod dynamixel;
pub mod sim;

use crate::dynamixel::BusError;
use crate::safety::{ServoAction, ServoState};

/// Why a backend failed.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    /// The servo bus failed.
    #[error("{0}")]
    Bus(#[from] BusError),
    /// The servos are in a state the actuator will not take over.
    #[error("{0}")]
    Attach(String),
}

/// A hand the actuator drives.
pub trait Hand {
    /// Reads the present state without changing what the servos do: torque, goals and mode
    /// stay as found (a restarted actuator adopts them).
    fn attach(&mut self, now_ns: u64) -> Result<ServoState, HandError>;
    /// Reads the present state; `valid = false` when it could not be read.
    fn read(&mut self, now_ns: u64) -> ServoState;
    /// Applies what the safety layer decided.
    fn write(&mut self, action: &ServoAction, now_ns: u64) -> Result<(), HandError>;
}
