//! The hold-and-disturb schedule of the slip-response benchmark.

use super::*;

/// Hold-and-disturb ([`PullPulses`]): drives [`World::pull`] from how long the object has been
/// held. Each pulse is sized at its start to `overload` × [`World::static_friction_n`] less the
/// weight, so it slips at whatever grip the controller holds then; a pulse whose start finds
/// the grip above `max_grip_n` is skipped. Holding restarts the schedule: every hold's first
/// pulse comes `delay_ms` after the object left the table.
#[derive(Debug, Clone, PartialEq)]
pub struct PullPulser {
    cfg: PullPulses,
    held_since_ns: Option<u64>,
    pulse: Option<u64>,
    applied: u64,
    skipped: u64,
}

impl PullPulser {
    /// A schedule that has not started (nothing held yet).
    pub fn new(cfg: &PullPulses) -> PullPulser {
        PullPulser {
            cfg: cfg.clone(),
            held_since_ns: None,
            pulse: None,
            applied: 0,
            skipped: 0,
        }
    }

    /// Call after every [`World::advance`]: starts, sizes and ends pulses on `world`. Returns
    /// the pull in force, newtons.
    pub fn step(&mut self, world: &mut World) -> f64 {
        let now = world.now_ns();
        let index = if world.held() {
            let since = *self.held_since_ns.get_or_insert(now);
            self.cfg.pulse_index(now - since)
        } else {
            self.held_since_ns = None;
            None
        };
        if index != self.pulse {
            let grip_n = 0.5 * (world.fingers[0].force_n + world.fingers[1].force_n);
            let pull_n = match index {
                Some(_) if self.cfg.max_grip_n.is_some_and(|max| grip_n > max) => {
                    self.skipped += 1;
                    0.0
                }
                Some(_) => {
                    self.applied += 1;
                    (self.cfg.overload * world.static_friction_n() - world.weight_n()).max(0.0)
                }
                None => 0.0,
            };
            world.pull(pull_n);
            self.pulse = index;
        }
        world.pull_n
    }

    /// A new object: the schedule waits for the next hold.
    pub fn reset(&mut self) {
        self.held_since_ns = None;
        self.pulse = None;
    }

    /// Pulses applied and pulses skipped (grip above `max_grip_n`) so far.
    pub fn counts(&self) -> (u64, u64) {
        (self.applied, self.skipped)
    }
}
