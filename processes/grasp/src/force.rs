//! The grip-force policy: the one place where both sensing channels' slip evidence becomes a
//! grip, inside a force window that each grasp learns for itself.
//!
//! **The window.** Its *ceiling* is what the closing revealed about the object, never a number
//! read from an object library: `ceiling_ratio` × the grip `F_stop` at which the Indexes for
//! Grasping stopped the closing (000 §III-D: the object began to deform visibly, IfG3/IfG4, or
//! stopped the fingers, IfG1/IfG2, or the hand stalled at its force limit), clamped to the crush
//! guard. The contact stiffness the closing shows, force over servo travel after contact
//! `k = (F_stop − F_contact) / (q_stop − q_contact)` in N/rad, is measured and logged with the
//! window; on the simulated T42 hand it does not tell a brittle shell from a soft cup (a raw egg
//! and the lunch cup both read 12–20 N/rad: the servo's own compliance and the force-limited
//! closing dominate), so it does not scale the ceiling. Its *floor* is the least grip the slip
//! evidence says is needed: every slip read at a grip says that grip is not enough.
//!
//! **Corrections** ([`ForceLaw::Evidence`], the default): a read slip raises the grip by a
//! fraction of the present grip sized by the evidence,
//!
//! - tactile: `r = min_raise + per_decade · log10(β / β_ref)` (β > H ≥ β_ref, so r ≥ min_raise),
//! - vision: `r = min_raise + vision_gain · (value / threshold − 1)` (l_diff of 000 eq. 7,
//!   h_diff of eq. 8),
//!
//! clamped to `max_raise`, and never less than `min_step_n` newtons, so a read slip always
//! produces a correction the servo applies (the deadband that swallowed small α β is gone).
//! Evidence that arrives within `settle_ms` of the raise it started is the same slip, seen again
//! or by the other channel while the hand applies the raise: the grip goes to the largest raise
//! wanted from the grip before the episode, not to their sum. Every correction stays below the
//! ceiling; when the evidence asks for more while the grip already sits at the ceiling, the
//! floor has crossed it and the grasp is [`Step::Unholdable`].
//!
//! [`ForceLaw::Paper`] keeps the papers' behaviour reproducible: the grip follows the slip
//! process's F_G = F_des + α Σβ (001 eq. 9), and each vision event adds `tighten_step_n`
//! (000 §III-E), both up to the crush guard. It is why the default differs: a real slip gives
//! β of 10²–10³, so α β sends F_G to the guard in one sample, far above what a tofu survives,
//! while a slip that is just beginning gives α β of hundredths of a newton, below what the
//! servo resolves.

use serde::Deserialize;
use shm_types::{DecisionChannel, DecisionKind, SlipState, VisionEvent};

/// How slip evidence becomes grip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForceLaw {
    /// The papers: F_G of 001 eq. 9 and 000 §III-E's fixed step, up to the crush guard.
    Paper,
    /// Raises sized by the evidence, inside the grasp's force window (the default).
    Evidence,
}

/// `[process.params.force]` of the grasp process.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ForceParams {
    /// The law.
    pub law: ForceLaw,
    /// Smallest raise, as a fraction of the present grip.
    pub min_raise: f32,
    /// Largest raise from one slip, as a fraction of the grip before it.
    pub max_raise: f32,
    /// Added raise per decade of β above `beta_ref`.
    pub per_decade: f32,
    /// β of a slip just read: the slip process's H (001 Table II: 0.05).
    pub beta_ref: f32,
    /// Added raise per unit of a vision event's value above its threshold, relative.
    pub vision_gain: f32,
    /// Smallest raise in newtons: what the servo resolves.
    pub min_step_n: f32,
    /// Added raise for each slip read again within `repeat_ms` of the hand reaching the last
    /// raise: a slip that outlasts its corrections says the grip is far from what it needs.
    pub repeat_raise: f32,
    /// See `repeat_raise`, milliseconds.
    pub repeat_ms: u64,
    /// Evidence that arrives while the hand applies a raise, or within this long after the
    /// hand reached it, is the same slip, milliseconds.
    pub settle_ms: u64,
    /// The window's ceiling, times the grip at which closing stopped.
    pub ceiling_ratio: f32,
}

impl Default for ForceParams {
    fn default() -> Self {
        ForceParams {
            law: ForceLaw::Evidence,
            min_raise: 0.02,
            max_raise: 0.12,
            per_decade: 0.1,
            beta_ref: 0.05,
            vision_gain: 0.2,
            min_step_n: 0.03,
            repeat_raise: 0.02,
            repeat_ms: 150,
            settle_ms: 50,
            ceiling_ratio: 3.5,
        }
    }
}

impl ForceParams {
    /// Checks ranges; the message names the key and what is accepted.
    pub fn validate(&self) -> Result<(), contract::Invalid> {
        use contract::Invalid;
        let fractions = [
            ("force.min_raise", self.min_raise),
            ("force.max_raise", self.max_raise),
            ("force.per_decade", self.per_decade),
            ("force.vision_gain", self.vision_gain),
        ];
        for (key, v) in fractions {
            if !(v.is_finite() && (0.0..=5.0).contains(&v)) {
                return Err(Invalid::new(
                    key,
                    format!("{v}: must be a fraction of the grip from 0 to 5"),
                ));
            }
        }
        if self.max_raise < self.min_raise {
            return Err(Invalid::new(
                "force.max_raise",
                format!(
                    "{} is below force.min_raise = {}",
                    self.max_raise, self.min_raise
                ),
            ));
        }
        let positive = [
            ("force.beta_ref", self.beta_ref),
            ("force.min_step_n", self.min_step_n),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(Invalid::new(key, format!("{v}: must be a positive number")));
            }
        }
        if !(self.ceiling_ratio.is_finite() && self.ceiling_ratio >= 1.0) {
            return Err(Invalid::new(
                "force.ceiling_ratio",
                format!(
                    "{}: must be at least 1 (the closing already applied F_stop)",
                    self.ceiling_ratio
                ),
            ));
        }
        if self.settle_ms > 2_000 {
            return Err(Invalid::new(
                "force.settle_ms",
                format!("{}: accepted 0 to 2000 ms", self.settle_ms),
            ));
        }
        Ok(())
    }
}

/// The force window of one grasp, newtons per finger.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// The least grip the slip evidence says is needed.
    pub floor_n: f32,
    /// The most the closing says the object takes.
    pub ceiling_n: f32,
    /// Contact stiffness measured during the closing, N/rad (0 when not measured).
    pub stiffness_n_rad: f32,
}

/// One decision of the policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// What was decided.
    pub kind: DecisionKind,
    /// On which channel's evidence.
    pub channel: DecisionChannel,
    /// β, l_diff or h_diff, or F_stop for the window.
    pub evidence: f32,
    /// What the evidence is measured against.
    pub threshold: f32,
    /// Grip before, N.
    pub from_n: f32,
    /// Grip after, N.
    pub to_n: f32,
    /// The window after the decision.
    pub window: Window,
}

/// The outcome of one piece of evidence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Step {
    /// Nothing to do (no slip read, or not this policy's input).
    None,
    /// Command this grip (a raise, possibly clamped to the ceiling); the decision says why.
    Grip(Decision),
    /// The evidence is covered by the raise in progress: log it, command nothing new.
    Fused(Decision),
    /// The floor crossed the ceiling: put the object back.
    Unholdable(Decision),
}

/// The policy of one grasp: the closing's measurements, the window, the present grip and the
/// slip episode being answered.
#[derive(Debug, Clone)]
pub struct ForcePolicy {
    p: ForceParams,
    crush_guard_n: f32,
    hold_floor_n: f32,
    tighten_step_n: f32,
    /// Servo position and force of the first actuator state after contact.
    contact: Option<(f32, f32)>,
    window: Window,
    grip_n: f32,
    /// The slip episode being answered: the grip before it, and when the hand reached the
    /// episode's grip (`None` while it is still applying it).
    episode: Option<(f32, Option<u64>)>,
    /// When the episode's first raise went out: a hand that never reaches it ends it after
    /// [`APPLY_LIMIT_NS`].
    episode_ns: u64,
    /// When slip was last read on either channel.
    last_evidence_ns: Option<u64>,
    /// Slips read again right after the hand reached the raise before, in a row.
    streak: u32,
    /// When the hand reached the last episode's grip.
    reached_ns: Option<u64>,
}

/// Longest a raise counts as being applied, ns: a hand that does not reach a grip within it
/// (it is against the object's stop, or the servo is saturated) has done what it can.
pub const APPLY_LIMIT_NS: u64 = 200_000_000;

impl ForcePolicy {
    /// A policy for one grasp.
    pub fn new(
        p: &ForceParams,
        crush_guard_n: f32,
        hold_floor_n: f32,
        tighten_step_n: f32,
    ) -> Self {
        ForcePolicy {
            p: p.clone(),
            crush_guard_n,
            hold_floor_n,
            tighten_step_n,
            contact: None,
            window: Window {
                floor_n: hold_floor_n,
                ceiling_n: crush_guard_n,
                stiffness_n_rad: 0.0,
            },
            grip_n: 0.0,
            episode: None,
            episode_ns: 0,
            last_evidence_ns: None,
            streak: 0,
            reached_ns: None,
        }
    }

    /// The law in use.
    pub fn law(&self) -> ForceLaw {
        self.p.law
    }

    /// The window now.
    pub fn window(&self) -> Window {
        self.window
    }

    /// Forgets the grasp (a new pick).
    pub fn reset(&mut self) {
        *self = ForcePolicy::new(
            &self.p,
            self.crush_guard_n,
            self.hold_floor_n,
            self.tighten_step_n,
        );
    }

    /// An actuator state after contact, while the hand still closes: the first one is the
    /// contact point of the stiffness measurement.
    pub fn closing(&mut self, position_rad: f32, force_n: f32) {
        if self.contact.is_none() && position_rad.is_finite() && force_n.is_finite() {
            self.contact = Some((position_rad, force_n));
        }
    }

    /// Closing stopped at `force_n` and servo position `position_rad`: F_stop becomes the
    /// grip, the window is set from the contact stiffness.
    pub fn stopped(&mut self, position_rad: f32, force_n: f32) -> Decision {
        let f_stop = force_n.clamp(self.hold_floor_n, self.crush_guard_n);
        let stiffness = match self.contact {
            Some((q0, f0)) if position_rad - q0 > 1e-3 => {
                ((force_n - f0) / (position_rad - q0)).max(0.0)
            }
            // No travel after contact: the servo stalled at once.
            Some(_) => f32::INFINITY,
            None => 0.0,
        };
        let ceiling = match self.p.law {
            ForceLaw::Paper => self.crush_guard_n,
            ForceLaw::Evidence => (self.p.ceiling_ratio * f_stop).min(self.crush_guard_n),
        };
        self.window = Window {
            floor_n: self.hold_floor_n,
            ceiling_n: ceiling.max(f_stop),
            stiffness_n_rad: if stiffness.is_finite() {
                stiffness
            } else {
                f32::MAX
            },
        };
        self.grip_n = f_stop;
        self.episode = None;
        Decision {
            kind: DecisionKind::Window,
            channel: DecisionChannel::Closing,
            evidence: f_stop,
            threshold: 0.0,
            from_n: f_stop,
            to_n: f_stop,
            window: self.window,
        }
    }

    /// What the hand applies now (an actuator state during transport): a raise is applied
    /// when the force reaches 95 % of it.
    pub fn applied(&mut self, force_n: f32, now_ns: u64) {
        if let Some((_, reached @ None)) = &mut self.episode
            && force_n >= 0.95 * self.grip_n
        {
            *reached = Some(now_ns);
            self.reached_ns = Some(now_ns);
        }
    }

    /// The lift-off holds at the present grip: before the path, whose accelerations add to the
    /// load the lift-off measured, the grip goes up by `margin` (inside the window).
    ///
    /// Only when no slip was read in this lift: a grip that stopped a slide already holds the
    /// object with friction's own margin (it stopped it against kinetic friction, which is
    /// below static friction), while a grip that never slid holds it by an unknown margin.
    pub fn path_margin(&mut self, margin: f32) -> Option<Decision> {
        if margin.is_nan()
            || margin <= 1.0
            || self.p.law == ForceLaw::Paper
            || self.last_evidence_ns.is_some()
        {
            return None;
        }
        let from = self.grip_n;
        let to = (from * margin).min(self.window.ceiling_n);
        if to <= from {
            return None;
        }
        self.grip_n = to;
        Some(Decision {
            kind: DecisionKind::Raise,
            channel: DecisionChannel::Path,
            evidence: margin,
            threshold: 0.0,
            from_n: from,
            to_n: to,
            window: self.window,
        })
    }

    /// Whether slip was read within `quiet_ns` before `now_ns`, or a raise is still being
    /// applied: the grip is not known to hold yet.
    pub fn slipping(&self, now_ns: u64, quiet_ns: u64) -> bool {
        let applying = self.episode.is_some_and(|(_, reached)| reached.is_none())
            && now_ns.saturating_sub(self.episode_ns) < APPLY_LIMIT_NS;
        applying
            || self
                .last_evidence_ns
                .is_some_and(|t| now_ns.saturating_sub(t) < quiet_ns)
    }

    /// The grip in force, N.
    pub fn grip_n(&self) -> f32 {
        self.grip_n
    }

    /// A tactile regulator state during transport.
    pub fn tactile(&mut self, s: &SlipState, now_ns: u64) -> Step {
        match self.p.law {
            ForceLaw::Paper => {
                // Only a state of this lift carries an F_G anyone asked for.
                if s.flags & SlipState::LIFTING == 0 || s.setpoint_n <= self.grip_n {
                    return Step::None;
                }
                self.paper_step(DecisionChannel::Tactile, s.beta, s.setpoint_n, s.setpoint_n)
            }
            ForceLaw::Evidence => {
                if s.flags & SlipState::SLIP == 0 || s.beta.is_nan() || s.beta <= 0.0 {
                    return Step::None;
                }
                let decades = (s.beta / self.p.beta_ref).max(1.0).log10();
                let r = self.p.min_raise + self.p.per_decade * decades;
                self.raise(DecisionChannel::Tactile, s.beta, self.p.beta_ref, r, now_ns)
            }
        }
    }

    /// A vision slip (l_diff) or rotation (h_diff) event during transport.
    pub fn vision(&mut self, e: &VisionEvent, now_ns: u64) -> Step {
        match self.p.law {
            ForceLaw::Paper => {
                if self.grip_n >= self.crush_guard_n {
                    return Step::None;
                }
                let want = self.grip_n + self.tighten_step_n;
                self.paper_step(DecisionChannel::Vision, e.value, e.threshold, want)
            }
            ForceLaw::Evidence => {
                let excess = if e.threshold > 0.0 {
                    (e.value.abs() / e.threshold - 1.0).max(0.0)
                } else {
                    0.0
                };
                let r = self.p.min_raise + self.p.vision_gain * excess;
                self.raise(DecisionChannel::Vision, e.value, e.threshold, r, now_ns)
            }
        }
    }

    /// The papers' raise to `want`, clamped to the crush guard.
    fn paper_step(
        &mut self,
        channel: DecisionChannel,
        evidence: f32,
        threshold: f32,
        want: f32,
    ) -> Step {
        let from = self.grip_n;
        let to = want.min(self.crush_guard_n);
        if to <= from {
            return Step::None;
        }
        self.grip_n = to;
        self.window.floor_n = self.window.floor_n.max(to);
        Step::Grip(Decision {
            kind: if want > self.crush_guard_n {
                DecisionKind::Clamped
            } else {
                DecisionKind::Raise
            },
            channel,
            evidence,
            threshold,
            from_n: from,
            to_n: to,
            window: self.window,
        })
    }

    /// A slip read on `channel` asks for a raise of `r` × the grip.
    fn raise(
        &mut self,
        channel: DecisionChannel,
        evidence: f32,
        threshold: f32,
        r: f32,
        now_ns: u64,
    ) -> Step {
        let from = self.grip_n;
        self.last_evidence_ns = Some(now_ns);
        let settle = self.p.settle_ms * 1_000_000;
        let in_episode = self.episode.filter(|&(_, reached)| match reached {
            None => now_ns.saturating_sub(self.episode_ns) < APPLY_LIMIT_NS,
            Some(t) => now_ns.saturating_sub(t) < settle,
        });
        let base = in_episode.map_or(from, |(base, _)| base);
        if in_episode.is_none() {
            let again = self
                .reached_ns
                .is_some_and(|t| now_ns.saturating_sub(t) < self.p.repeat_ms * 1_000_000);
            self.streak = if again { self.streak + 1 } else { 0 };
        }
        let r = (r + self.streak as f32 * self.p.repeat_raise)
            .clamp(self.p.min_raise, self.p.max_raise);
        let wanted = (base * (1.0 + r)).max(base + self.p.min_step_n);
        let decision = |kind, to_n, window| Decision {
            kind,
            channel,
            evidence,
            threshold,
            from_n: from,
            to_n,
            window,
        };
        if in_episode.is_some() && (wanted <= from || from >= self.window.ceiling_n) {
            // The same slip, already answered by as much as it asks or as the window allows.
            return Step::Fused(decision(DecisionKind::Fused, from, self.window));
        }
        // A new slip at the ceiling: the object needs more than the most it takes.
        if from >= self.window.ceiling_n {
            self.window.floor_n = wanted;
            return Step::Unholdable(decision(DecisionKind::Unholdable, from, self.window));
        }
        if in_episode.is_none() {
            self.episode_ns = now_ns;
        }
        // Whether or not this raise opened the episode, the hand has to reach it now.
        self.episode = Some((base, None));
        self.window.floor_n = self.window.floor_n.max(base.min(self.window.ceiling_n));
        let (kind, to) = if wanted > self.window.ceiling_n {
            (DecisionKind::Clamped, self.window.ceiling_n)
        } else {
            (DecisionKind::Raise, wanted)
        };
        self.grip_n = to;
        Step::Grip(decision(kind, to, self.window))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use shm_types::VisionEventKind;

    const MS: u64 = 1_000_000;

    fn policy(law: ForceLaw) -> ForcePolicy {
        let p = ForceParams {
            law,
            ..ForceParams::default()
        };
        ForcePolicy::new(&p, 6.0, 0.2, 0.3)
    }

    fn slip(beta: f32, setpoint: f32) -> SlipState {
        let mut s = SlipState::zeroed();
        s.beta = beta;
        s.setpoint_n = setpoint;
        s.flags = SlipState::CALIBRATED | SlipState::LIFTING;
        if beta > 0.0 {
            s.flags |= SlipState::SLIP;
        }
        s
    }

    fn soft_close(p: &mut ForcePolicy, f_stop: f32) {
        // 0.5 rad of travel for F_stop − 0.2 N: a compliant contact.
        p.closing(0.2, 0.2);
        p.stopped(0.7, f_stop);
    }

    fn grip_of(s: Step) -> f32 {
        match s {
            Step::Grip(d) => d.to_n,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn the_smallest_read_slip_is_a_raise_the_servo_applies() {
        let mut p = policy(ForceLaw::Evidence);
        soft_close(&mut p, 1.2);
        // β just above H: eq. 9's α β would be 0.005 N, below any deadband.
        let to = grip_of(p.tactile(&slip(0.051, 1.205), 0));
        let d = ForceParams::default();
        assert!(to >= 1.2 + d.min_step_n - 1e-5, "{to}");
        assert!(to >= 1.2 * (1.0 + d.min_raise) - 1e-5, "{to}");
    }

    #[test]
    fn a_large_beta_raises_in_proportion_and_never_above_the_ceiling() {
        let mut p = policy(ForceLaw::Evidence);
        soft_close(&mut p, 1.2);
        let ceiling = p.window().ceiling_n;
        assert!((ceiling - 3.5 * 1.2).abs() < 1e-5, "{ceiling}");
        let small = grip_of(p.clone().tactile(&slip(0.2, 0.0), 0));
        let large = grip_of(p.clone().tactile(&slip(500.0, 0.0), 0));
        assert!(small < large, "{small} {large}");
        let most = 1.0 + ForceParams::default().max_raise;
        assert!(large <= 1.2 * most + 1e-5, "one slip raised {large}");
        let mut t = 0;
        let mut last = 1.2;
        for _ in 0..40 {
            t += 100 * MS;
            // The hand reached the last raise 60 ms ago: the next read is a new slip.
            p.applied(last, t - 60 * MS);
            match p.tactile(&slip(500.0, 0.0), t) {
                Step::Grip(d) => {
                    assert!(d.to_n <= ceiling + 1e-6 && d.to_n >= last, "{d:?}");
                    last = d.to_n;
                }
                Step::Unholdable(d) => {
                    assert_eq!(last, ceiling);
                    assert!(d.window.floor_n > d.window.ceiling_n, "{d:?}");
                    return;
                }
                other => panic!("{other:?}"),
            }
        }
        panic!("the floor never crossed the ceiling");
    }

    #[test]
    fn both_channels_on_one_slip_raise_once_to_the_larger_ask() {
        let mut p = policy(ForceLaw::Evidence);
        soft_close(&mut p, 1.0);
        let tactile = grip_of(p.tactile(&slip(0.2, 0.0), 0));
        let mut e = VisionEvent::zeroed();
        e.kind = VisionEventKind::Slip.code();
        e.value = 2.2;
        e.threshold = 2.0;
        // 20 ms later the camera sees the same slip: a smaller ask, covered.
        assert!(matches!(p.vision(&e, 20 * MS), Step::Fused(_)));
        assert_eq!(p.grip_n(), tactile);
        // A much larger one raises to its own ask from the grip before the slip, not on top.
        e.value = 8.0;
        let to = grip_of(p.vision(&e, 30 * MS));
        let d = ForceParams::default();
        let r: f32 = d.min_raise + d.vision_gain * 3.0;
        assert!((to - 1.0 * (1.0 + r.min(d.max_raise))).abs() < 1e-5, "{to}");
        assert!(to > tactile);
    }

    #[test]
    fn the_ceiling_scales_the_force_closing_stopped_at_and_never_passes_the_guard() {
        let mut p = policy(ForceLaw::Evidence);
        p.closing(0.50, 0.2);
        let d = p.stopped(0.60, 1.2);
        assert!((d.window.stiffness_n_rad - 10.0).abs() < 1e-3, "{d:?}");
        assert!((d.window.ceiling_n - 3.5 * 1.2).abs() < 1e-5, "{d:?}");
        let d = p.stopped(0.60, 4.0);
        assert_eq!(d.window.ceiling_n, 6.0);
    }

    #[test]
    fn the_paper_law_follows_eq_9_of_this_lift_only_and_adds_fixed_vision_steps() {
        let mut p = policy(ForceLaw::Paper);
        soft_close(&mut p, 1.2);
        assert_eq!(p.window().ceiling_n, 6.0);
        // A state computed before the lift carries the configured F_des, not a grip asked for.
        let mut before = slip(0.0, 2.0);
        before.flags = SlipState::CALIBRATED;
        assert_eq!(p.tactile(&before, 0), Step::None);
        assert_eq!(grip_of(p.tactile(&slip(1.0, 1.3), 0)), 1.3);
        assert_eq!(grip_of(p.tactile(&slip(900.0, 90.0), 0)), 6.0);
        let mut e = VisionEvent::zeroed();
        e.value = 3.0;
        e.threshold = 2.0;
        let mut q = policy(ForceLaw::Paper);
        soft_close(&mut q, 1.2);
        assert!((grip_of(q.vision(&e, 0)) - 1.5).abs() < 1e-6);
    }

    /// One piece of evidence of a random sequence: which channel, how strong, how long after
    /// the one before, and how far the hand got in applying the grip meanwhile.
    fn evidence() -> impl proptest::strategy::Strategy<Value = (bool, f32, u64, f32)> {
        (proptest::bool::ANY, 0.0f32..2_000.0, 0u64..400, 0.0f32..1.2)
    }

    proptest::proptest! {
        #[test]
        fn no_correction_ever_leaves_the_window(
            f_stop in 0.05f32..8.0,
            travel in 0.0f32..1.0,
            seq in proptest::collection::vec(evidence(), 1..60),
        ) {
            let mut p = policy(ForceLaw::Evidence);
            p.closing(0.2, 0.1);
            p.stopped(0.2 + travel, f_stop);
            let ceiling = p.window().ceiling_n;
            proptest::prop_assert!(ceiling <= 6.0 + 1e-6);
            let mut t = 0;
            let mut unholdable = false;
            for (vision, strength, dt, reached) in seq {
                t += dt * MS;
                p.applied(p.grip_n() * reached, t);
                let before = p.grip_n();
                let step = if vision {
                    let mut e = VisionEvent::zeroed();
                    e.kind = VisionEventKind::Slip.code();
                    e.value = 2.0 + strength / 100.0;
                    e.threshold = 2.0;
                    p.vision(&e, t)
                } else {
                    p.tactile(&slip(0.05 + strength, 0.0), t)
                };
                match step {
                    Step::Grip(d) => {
                        proptest::prop_assert!(!unholdable, "raised after unholdable: {d:?}");
                        proptest::prop_assert!(d.to_n <= d.window.ceiling_n + 1e-6, "{d:?}");
                        proptest::prop_assert!(d.to_n > before, "a read slip did not raise: {d:?}");
                        proptest::prop_assert!(d.window.floor_n <= d.window.ceiling_n + 1e-6, "{d:?}");
                    }
                    Step::Fused(d) => proptest::prop_assert_eq!(d.to_n, before),
                    Step::Unholdable(d) => {
                        proptest::prop_assert!(d.window.floor_n > d.window.ceiling_n, "{d:?}");
                        unholdable = true;
                    }
                    Step::None => proptest::prop_assert!(false, "a read slip was ignored"),
                }
                proptest::prop_assert!(p.grip_n() <= ceiling + 1e-6);
            }
        }
    }
}
