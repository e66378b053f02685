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
    /// The safety layer's settings, and the servos' table for the `dynamixel` backend, each
    /// alone and against each other: the command watchdog, the silent-bus bound and the
    /// servos' Bus Watchdog at least two servo cycles (a shorter one fires between two
    /// cycles of a healthy hand), and the crush guard within the force the servos can apply
    /// at their current limit (a guard above it guards nothing).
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
        let two_cycles = 2 * self.cycle_ms;
        for (key, ms) in [
            ("safety.watchdog_ms", self.safety.watchdog_ms),
            (
                "safety.position_unknown_ms",
                self.safety.position_unknown_ms,
            ),
        ] {
            if ms < two_cycles {
                return Err(runtime::Invalid::new(
                    key,
                    format!(
                        "{ms} given; at least two servo cycles (cycle_ms = {}): {two_cycles} ms or more",
                        self.cycle_ms
                    ),
                ));
            }
        }
        match (entry.backend.as_str(), &self.dynamixel) {
            ("sim", _) => Ok(()),
            ("dynamixel", Some(d)) => {
                d.validate()
                    .map_err(|m| runtime::Invalid::new("dynamixel", m))?;
                if d.bus_watchdog_ms != 0 && d.bus_watchdog_ms < two_cycles {
                    return Err(runtime::Invalid::new(
                        "dynamixel.bus_watchdog_ms",
                        format!(
                            "{} given; 0 (off) or at least two servo cycles (cycle_ms = {}): {two_cycles} ms or more",
                            d.bus_watchdog_ms, self.cycle_ms
                        ),
                    ));
                }
                // The largest grip the servos apply: the current limit times the finger's
                // calibration (force per finger = current × n_per_ma, see the backend).
                let hand_max_n = d.current_limit_ma * d.n_per_ma;
                if self.safety.crush_guard_n > hand_max_n {
                    return Err(runtime::Invalid::new(
                        "safety.crush_guard_n",
                        format!(
                            "{} N given; at most the {hand_max_n} N the servos apply at their current limit (dynamixel.current_limit_ma {} × n_per_ma {})",
                            self.safety.crush_guard_n, d.current_limit_ma, d.n_per_ma
                        ),
                    ));
                }
                Ok(())
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::Graph;

    /// The actuator's params of a graph with `params` under `[process.params]`, read as
    /// `deftgrip check` reads them.
    fn checked(backend: &str, params: &str) -> Result<ActuatorParams, String> {
        let text = format!(
            r#"
[graph]
name = "actuator-check"
prefix = "actuator_check"

[[process]]
name = "actuator"
kind = "actuator"
backend = "{backend}"
trigger = "grasp/grip_command"
outputs = ["actuator/state", "world/hand_drive"]
[[process.input]]
service = "grasp/grip_command"
[process.params]
{params}

[[process]]
name = "grasp"
kind = "grasp"
period = "10 ms"
outputs = ["grasp/grip_command"]
"#
        );
        let g = Graph::parse(std::path::Path::new("a.toml"), &text, None, 2)
            .map_err(|e| format!("parse: {e}"))?;
        let entry = g.processes.iter().find(|p| p.kind == "actuator").unwrap();
        g.checked_params::<ActuatorParams>(entry)
            .map_err(|e| e.to_string())
    }

    const SERVOS: &str = r#"[process.params.dynamixel]
port = "/dev/null"
current_limit_ma = 1000
n_per_ma = 0.01
fingers = [ { id = 1, open_pulse = 2048 }, { id = 2, open_pulse = 2048, direction = -1 } ]"#;

    #[test]
    fn check_refuses_a_watchdog_shorter_than_two_cycles() {
        assert!(checked("sim", "cycle_ms = 10").is_ok());
        let e = checked(
            "sim",
            "cycle_ms = 10\n[process.params.safety]\nwatchdog_ms = 15",
        )
        .unwrap_err();
        assert!(
            e.contains("safety.watchdog_ms") && e.contains("20 ms or more"),
            "{e}"
        );
        assert!(
            checked(
                "sim",
                "cycle_ms = 10\n[process.params.safety]\nwatchdog_ms = 20"
            )
            .is_ok()
        );
        let e = checked(
            "sim",
            "cycle_ms = 50\n[process.params.safety]\nwatchdog_ms = 100\nposition_unknown_ms = 60",
        )
        .unwrap_err();
        assert!(
            e.contains("safety.position_unknown_ms") && e.contains("100 ms or more"),
            "{e}"
        );
        // The servos' own Bus Watchdog: off, or at least two cycles.
        let e = checked(
            "dynamixel",
            &format!("cycle_ms = 20\n{SERVOS}\nbus_watchdog_ms = 20"),
        )
        .unwrap_err();
        assert!(
            e.contains("dynamixel.bus_watchdog_ms") && e.contains("40 ms"),
            "{e}"
        );
        assert!(
            checked(
                "dynamixel",
                &format!("cycle_ms = 20\n{SERVOS}\nbus_watchdog_ms = 0")
            )
            .is_ok()
        );
    }

    #[test]
    fn check_refuses_a_crush_guard_outside_the_hands_force_range() {
        // 1000 mA × 0.01 N/mA = 10 N: a 10 N guard is the most the servos can apply.
        assert!(
            checked(
                "dynamixel",
                &format!("[process.params.safety]\ncrush_guard_n = 10.0\n{SERVOS}")
            )
            .is_ok()
        );
        let e = checked(
            "dynamixel",
            &format!("[process.params.safety]\ncrush_guard_n = 12.0\n{SERVOS}"),
        )
        .unwrap_err();
        assert!(
            e.contains("safety.crush_guard_n") && e.contains("at most the 10 N"),
            "{e}"
        );
        let e = checked("sim", "[process.params.safety]\ncrush_guard_n = -1.0").unwrap_err();
        assert!(
            e.contains("safety.crush_guard_n") && e.contains("greater than 0 N"),
            "{e}"
        );
    }
}
