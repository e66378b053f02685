//! The hand actuator (DESIGN §5, §6): it consumes `GripCommand`s from `grasp` on
//! `GRIP_COMMAND`, passes each through the [`safety`] layer, drives the hand through a
//! [`backend`] (`sim`: the world's simulated hand; `dynamixel`: the two Protocol 2.0 servos of a
//! T42 hand), and publishes what it applied as `ActuatorState` on `ACTUATOR_STATE`, once per
//! servo cycle (every `cycle_ms`, and at once when a command arrives), stamped with the origin
//! of the command it applied.
//!
//! [`dynamixel`] holds the protocol, written here; [`fake`] a simulated servo bus that the
//! `deftgrip-fake-dynamixel` binary serves on a pseudo-terminal.

#![forbid(unsafe_code)]

pub mod backend;
pub mod dynamixel;
pub mod fake;
pub mod process;
pub mod safety;

use serde::Deserialize;

/// The actuator's `[process.params]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorParams {
    /// Servo cycle: the longest time between two servo updates when no command arrives,
    /// milliseconds.
    #[serde(default = "default_cycle_ms")]
    pub cycle_ms: u64,
    /// The safety layer.
    #[serde(default)]
    pub safety: safety::SafetyConfig,
    /// The `dynamixel` backend's servos (required for that backend).
    pub dynamixel: Option<backend::dynamixel::T42Config>,
}

impl runtime::Validate for ActuatorParams {
    /// The safety layer's settings, and the servos' table for the `dynamixel` backend.
    fn validate_params(&self, entry: &runtime::ProcessSpec) -> Result<(), runtime::Invalid> {
        self.safety.validate().map_err(|e| {
            runtime::Invalid::new(
                format!("safety.{}", e.key),
                format!("{} given; {}", e.value, e.accepted),
            )
        })?;
        if self.cycle_ms == 0 || self.cycle_ms > 1000 {
            return Err(runtime::Invalid::new(
                "cycle_ms",
                format!("{}: a servo cycle of 1 to 1000 ms", self.cycle_ms),
            ));
        }
        match (entry.backend.as_str(), &self.dynamixel) {
            ("sim", _) => Ok(()),
            ("dynamixel", Some(d)) => d
                .validate()
                .map_err(|m| runtime::Invalid::new("dynamixel", m)),
            ("dynamixel", None) => Err(runtime::Invalid::new(
                "dynamixel",
                "the dynamixel backend needs a [process.params.dynamixel] table (port, fingers)",
            )),
            (other, _) => Err(runtime::Invalid::new(
                "",
                format!(
                    "backend \"{other}\" is not an actuator backend; use \"sim\" or \"dynamixel\""
                ),
            )),
        }
    }
}

fn default_cycle_ms() -> u64 {
    10
}
