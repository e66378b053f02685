//! The slip process (paper 001 §IV): consumes `tactile/sample` (100 Hz) and `grasp/phase`, and
//! publishes one `slip/state` per tactile sample with the covariance slip signal ‖F‖∞, β and the
//! grip-force setpoint F_G = F_des + α Σβ, never above the object's crush guard.
//!
//! The algorithm, in the paper's order:
//!
//! 1. d̂_i(t_k) = F_i(t_k) − F_i(t_{k−1}), the force derivative of tactel i (eq. 2).
//! 2. While the probing period runs (started by the grasp phase machine entering `Probe`, or by
//!    itself after a configured hold in contact), d_i^max is recorded per tactel; afterwards
//!    d_i = d̂_i / d_i^max (eq. 3). The period ends after `probe_ms` or when the grasp enters
//!    `Transport`, whichever is first: the lift must not be recorded as probing.
//! 3. The last m values of every d_i form X ∈ ℝ^{m×n} (eq. 4); Γ is the n×n tactel covariance
//!    XᵀX by default, or the m×m form XXᵀ as printed in eq. 5 ([`Covariance`]); Γ = Ξ + F splits
//!    it into its diagonal and off-diagonal parts (eq. 6).
//! 4. ‖F‖∞ = max_i Σ_{j≠i} |Γ_ij| (eqs. 7–8) is the slip signal; β = ‖F‖∞ when ‖F‖∞ > H, else 0.
//! 5. F_G = F_des + α Σβ, the sum running over every sample since the lift began (eq. 9).
//!
//! Two guards keep the detector to what the paper's argument assumes (§IV-D: without slip the
//! d_i are independent noise):
//!
//! - **Blanking after an increase.** Eq. (9) hands F_G to the hand's own force loop, which
//!   applies a raised setpoint to both pads at once; that commanded ramp is a derivative common
//!   to all tactels, which eq. (5) cannot tell from slip, so β would stay on and Σβ wind up to the
//!   crush guard. The regulator knows when it raised F_G: for `blank_after_increase_ms` after each
//!   increase, d̂ is kept out of the buffers D_i (eq. 4) and β = 0; the buffers then refill with m
//!   samples taken after the force loop settled, so a slip that goes on is measured again and
//!   raises F_G again. Only a rise that *could* read as slip blanks: by eqs. (3), (5) and (8), a
//!   step ΔF on every tactel within one sample gives ‖F‖∞ = ΔF² max_i (1/d_i Σ_{j≠i} 1/d_j),
//!   so a rise (accumulated since the last blanking) below √(H / max_i(…)) cannot exceed H
//!   however the hand applies it ([`smallest_readable_rise_n`]). The first read of a slip that
//!   is just beginning is small (β a little above H, α β of hundredths of a newton); blanking on
//!   it would blind the detector for the next 50 ms plus m samples, exactly while that slip
//!   grows, and the paper's regulator "will respond whenever the slip signal is present" (§VII).
//! - **A relative floor on d_i^max.** Eq. (3) normalises each tactel by its own d_i^max; a tactel
//!   far from the centre of pressure sees only sensor noise during probing, and its small d_max
//!   turns that noise into d_i of order one, whose n − 1 off-diagonal products sum above H. At the
//!   end of probing every d_i^max is raised to at least `d_max_relative_floor` × the largest one.
//!
//! [`Regulator::step`] does not allocate: the buffers, X and Γ are fixed arrays sized for
//! [`MAX_TACTELS`] tactels and [`MAX_M`] samples, allocated once in [`Regulator::new`].

#![forbid(unsafe_code)]

pub mod process;

use serde::Deserialize;
use shm_types::{Phase, PhaseEvent, SlipState, Stamp, TactileSample};

/// Largest number of tactels, as in [`shm_types::MAX_TACTELS`].
pub const MAX_TACTELS: usize = shm_types::MAX_TACTELS;
/// Largest buffer length m.
pub const MAX_M: usize = 32;
/// Largest side of X and Γ.
pub const MAX_DIM: usize = if MAX_TACTELS > MAX_M {
    MAX_TACTELS
} else {
    MAX_M
};

/// Which matrix eq. (5) of paper 001 builds (see `../shared/seeds/README.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Covariance {
    /// Γ = XᵀX ∈ ℝ^{n×n}: diagonal = per-tactel variance, off-diagonal = covariance between
    /// tactels, as the paper's argument describes.
    #[default]
    Tactel,
    /// Γ = XXᵀ ∈ ℝ^{m×m}, exactly as eq. (5) is printed.
    Printed,
}

impl Covariance {
    /// Name used in reports.
    pub fn name(self) -> &'static str {
        match self {
            Covariance::Tactel => "tactel (n×n)",
            Covariance::Printed => "printed (m×m)",
        }
    }
}

/// Settings of the regulator: `[process.params]` of a `slip` process. Defaults from Table II of
/// paper 001 (H = 0.05, m = 5, α = 0.1, n = 2 for hand 1).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlipParams {
    /// H, the threshold on ‖F‖∞ below which β = 0 (Table II: 0.05).
    pub threshold_h: f64,
    /// m, the number of past samples in each buffer D_i (Table II: 5), 2–[`MAX_M`].
    pub buffer_m: usize,
    /// α, the integral gain of eq. (9), newtons per unit of Σβ (Table II: 0.1).
    pub alpha_n: f64,
    /// n, the number of tactels (Table II: 2 for hand 1, 16 for hand 2), 2–[`MAX_TACTELS`].
    pub n_tactels: usize,
    /// Crush guard of the object: F_G never exceeds it, newtons.
    pub crush_guard_n: f32,
    /// Which form of Γ eq. (5) builds.
    pub covariance: Covariance,
    /// Longest probing period, milliseconds (§IV-G: "a specified amount of time"); the grasp's
    /// `Transport` event ends it earlier, so with a phase machine its own probe hold rules.
    pub probe_ms: u64,
    /// When set, probing starts by itself once every tactel has read at least `contact_n` for
    /// this long (a cell without a grasp phase machine); 0 = only on the grasp's probe event.
    pub probe_after_hold_ms: u64,
    /// Force above which a tactel counts as in contact for `probe_after_hold_ms`, newtons.
    pub contact_n: f32,
    /// Smallest d_i^max accepted, newtons: a tactel whose reading never changed during probing
    /// (a quantised sensor at rest) would otherwise divide by zero in eq. (3).
    pub d_max_floor_n: f32,
    /// F_des before the first lift (the static hold force), newtons.
    pub desired_n: f32,
    /// After every increase of F_G during a lift, for this long d̂ is kept out of the buffers
    /// D_i and β = 0, so the hand applying the raised setpoint (a derivative common to every
    /// tactel) is not read as slip; then m fresh samples refill the buffers. Milliseconds; 0 =
    /// no blanking. Default 50 ms: m = 5 sample periods at 100 Hz, the settling time of the
    /// cell's force loop. Only a rise that could read as slip blanks (the rises since the last
    /// blanking add up to at least [`Regulator::readable_rise_n`]). The window ends at the
    /// sample nearest to its end (within half a sample interval), so a sample stamped a few
    /// microseconds early by a real sampler's wake-up jitter is not blanked a whole period
    /// longer than one stamped on time.
    pub blank_after_increase_ms: u64,
    /// At the end of probing every d_i^max is raised to at least this fraction of the largest
    /// d_j^max (and to `d_max_floor_n`), so a tactel that saw only noise does not amplify it in
    /// eq. (3). 0 = per-tactel normalisation as printed; 0–1.
    pub d_max_relative_floor: f64,
}

impl Default for SlipParams {
    fn default() -> Self {
        SlipParams {
            threshold_h: 0.05,
            buffer_m: 5,
            alpha_n: 0.1,
            n_tactels: 2,
            crush_guard_n: 8.0,
            covariance: Covariance::Tactel,
            probe_ms: 1000,
            probe_after_hold_ms: 0,
            contact_n: 0.1,
            d_max_floor_n: 1e-3,
            desired_n: 2.0,
            blank_after_increase_ms: 50,
            d_max_relative_floor: 0.5,
        }
    }
}

impl contract::Validate for SlipParams {
    fn validate_params(&self, _entry: &contract::ProcessSpec) -> Result<(), contract::Invalid> {
        self.validate().map_err(|e| {
            contract::Invalid::new(e.key, format!("{} given; {}", e.value, e.accepted))
        })
    }
}

/// A setting outside what the regulator accepts.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("slip parameter `{key}` = {value}: {accepted}")]
pub struct ParamError {
    /// The key in `[process.params]`.
    pub key: &'static str,
    /// The value given.
    pub value: String,
    /// What would be accepted.
    pub accepted: &'static str,
}

impl SlipParams {
    /// Checks every setting; the error names the key and what is accepted.
    pub fn validate(&self) -> Result<(), ParamError> {
        let err = |key, value: String, accepted| {
            Err(ParamError {
                key,
                value,
                accepted,
            })
        };
        if !(2..=MAX_M).contains(&self.buffer_m) {
            return err(
                "buffer_m",
                self.buffer_m.to_string(),
                "accepted: 2 to 32 samples",
            );
        }
        if !(2..=MAX_TACTELS).contains(&self.n_tactels) {
            return err(
                "n_tactels",
                self.n_tactels.to_string(),
                "accepted: 2 to 32 tactels (paper 001 needs at least two)",
            );
        }
        if !(self.threshold_h.is_finite() && self.threshold_h >= 0.0) {
            return err(
                "threshold_h",
                self.threshold_h.to_string(),
                "accepted: a finite number ≥ 0",
            );
        }
        if !(self.alpha_n.is_finite() && self.alpha_n >= 0.0) {
            return err(
                "alpha_n",
                self.alpha_n.to_string(),
                "accepted: a finite number of newtons ≥ 0",
            );
        }
        if !(self.crush_guard_n.is_finite() && self.crush_guard_n > 0.0) {
            return err(
                "crush_guard_n",
                self.crush_guard_n.to_string(),
                "accepted: a finite force > 0 N",
            );
        }
        if !(self.desired_n.is_finite() && self.desired_n >= 0.0) {
            return err(
                "desired_n",
                self.desired_n.to_string(),
                "accepted: a finite force ≥ 0 N",
            );
        }
        if !(self.d_max_floor_n.is_finite() && self.d_max_floor_n > 0.0) {
            return err(
                "d_max_floor_n",
                self.d_max_floor_n.to_string(),
                "accepted: a finite force > 0 N",
            );
        }
        if !(self.contact_n.is_finite() && self.contact_n >= 0.0) {
            return err(
                "contact_n",
                self.contact_n.to_string(),
                "accepted: a finite force ≥ 0 N",
            );
        }
        if !(self.d_max_relative_floor.is_finite()
            && (0.0..=1.0).contains(&self.d_max_relative_floor))
        {
            return err(
                "d_max_relative_floor",
                self.d_max_relative_floor.to_string(),
                "accepted: a fraction from 0 to 1 of the largest d_max",
            );
        }
        if self.blank_after_increase_ms > 10_000 {
            return err(
                "blank_after_increase_ms",
                self.blank_after_increase_ms.to_string(),
                "accepted: 0 to 10000 ms",
            );
        }
        if self.probe_ms == 0 {
            return err(
                "probe_ms",
                "0".into(),
                "accepted: a probing period of at least 1 ms",
            );
        }
        Ok(())
    }
}

/// A dense matrix of fixed capacity, for X and Γ; only `rows × cols` entries are used.
#[derive(Debug, Clone)]
pub struct Matrix {
    /// Entries, row-major; `v[r][c]`.
    pub v: [[f64; MAX_DIM]; MAX_DIM],
    /// Rows in use.
    pub rows: usize,
    /// Columns in use.
    pub cols: usize,
}

impl Matrix {
    /// A `rows × cols` zero matrix (both at most [`MAX_DIM`]).
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Matrix {
            v: [[0.0; MAX_DIM]; MAX_DIM],
            rows: rows.min(MAX_DIM),
            cols: cols.min(MAX_DIM),
        }
    }

    /// A matrix from rows, for tests and examples.
    pub fn from_rows(rows: &[&[f64]]) -> Self {
        let mut m = Matrix::zeros(rows.len(), rows.first().map_or(0, |r| r.len()));
        for (r, row) in rows.iter().enumerate().take(MAX_DIM) {
            for (c, &x) in row.iter().enumerate().take(MAX_DIM) {
                m.v[r][c] = x;
            }
        }
        m
    }
}

/// Eq. (5) of paper 001: Γ from X ∈ ℝ^{m×n} (rows = samples, newest first; columns = tactels).
/// [`Covariance::Tactel`] gives Γ = XᵀX ∈ ℝ^{n×n}; [`Covariance::Printed`] gives Γ = XXᵀ ∈ ℝ^{m×m}.
pub fn gamma(x: &Matrix, form: Covariance, out: &mut Matrix) {
    match form {
        Covariance::Tactel => {
            out.rows = x.cols;
            out.cols = x.cols;
            for i in 0..x.cols {
                for j in i..x.cols {
                    let mut s = 0.0;
                    for k in 0..x.rows {
                        s += x.v[k][i] * x.v[k][j];
                    }
                    out.v[i][j] = s;
                    out.v[j][i] = s;
                }
            }
        }
        Covariance::Printed => {
            out.rows = x.rows;
            out.cols = x.rows;
            for a in 0..x.rows {
                for b in a..x.rows {
                    let mut s = 0.0;
                    for i in 0..x.cols {
                        s += x.v[a][i] * x.v[b][i];
                    }
                    out.v[a][b] = s;
                    out.v[b][a] = s;
                }
            }
        }
    }
}

/// Eqs. (6)–(8) of paper 001: with Γ = Ξ + F (Ξ its diagonal), r_i = Σ_j |F_ij| and
/// ‖F‖∞ = max_i r_i, the largest absolute off-diagonal row sum of Γ.
pub fn off_diagonal_inf_norm(gamma: &Matrix) -> f64 {
    let mut norm = 0.0f64;
    for i in 0..gamma.rows {
        let mut r = 0.0;
        for j in 0..gamma.cols {
            if j != i {
                r += gamma.v[i][j].abs();
            }
        }
        norm = norm.max(r);
    }
    norm
}

/// β of §IV-F of paper 001: ‖F‖∞ when it exceeds H, else 0 (the threshold against wind-up).
pub fn beta(f_inf: f64, threshold_h: f64) -> f64 {
    if f_inf > threshold_h { f_inf } else { 0.0 }
}

/// Eq. (9) of paper 001: F_G = F_des + α Σβ, then clamped to the crush guard. Returns the force
/// and whether the guard clamped it.
pub fn grip_setpoint(
    desired_n: f32,
    alpha_n: f64,
    beta_sum: f64,
    crush_guard_n: f32,
) -> (f32, bool) {
    let f_g = f64::from(desired_n) + alpha_n * beta_sum;
    if f_g > f64::from(crush_guard_n) {
        (crush_guard_n, true)
    } else {
        (f_g as f32, false)
    }
}

/// Eq. (3) of paper 001, the normalising constants at the end of probing: every d_i^max is
/// raised to at least max(`floor_n`, `relative` × max_j d_j^max).
pub fn floor_d_max(d_max: &mut [f32], floor_n: f32, relative: f64) {
    let largest = d_max.iter().copied().fold(0.0f32, f32::max);
    let floor = floor_n.max((relative * f64::from(largest)) as f32);
    for d in d_max {
        *d = d.max(floor);
    }
}

/// The smallest step ΔF, newtons, on every tactel at once that can read as slip: with the step in
/// one row of X (eq. 3: x_i = ΔF / d_i^max) and the other rows zero, eq. (5) gives
/// Γ_ij = ΔF² / (d_i d_j) and eq. (8) ‖F‖∞ = ΔF² max_i (1/d_i Σ_{j≠i} 1/d_j); β > 0 needs
/// ‖F‖∞ > H, so any smaller step (or the same rise spread over several samples, which gives
/// less) leaves β = 0. Every tactel taking the whole ΔF is the worst case: tactels sharing a
/// pad each see a part of it.
pub fn smallest_readable_rise_n(d_max: &[f32], threshold_h: f64) -> f64 {
    let mut worst = 0.0f64;
    for (i, &d_i) in d_max.iter().enumerate() {
        let others: f64 = d_max
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != i)
            .map(|(_, &d_j)| 1.0 / f64::from(d_j))
            .sum();
        worst = worst.max(others / f64::from(d_i));
    }
    if worst > 0.0 && worst.is_finite() {
        (threshold_h / worst).sqrt()
    } else {
        0.0
    }
}

/// The last m values of d̂_i of every tactel (the buffers D_i of §IV-E), newest at `head`.
#[derive(Debug, Clone)]
struct Buffers {
    d_hat: [[f32; MAX_TACTELS]; MAX_M],
    len: usize,
    head: usize,
}

impl Buffers {
    fn new() -> Self {
        Buffers {
            d_hat: [[0.0; MAX_TACTELS]; MAX_M],
            len: 0,
            head: 0,
        }
    }

    /// Forgets the buffered samples; the next m pushes refill every slot.
    fn clear(&mut self) {
        self.len = 0;
    }

    fn push(&mut self, d_hat: &[f32; MAX_TACTELS], m: usize) {
        self.head = (self.head + 1) % m;
        self.d_hat[self.head] = *d_hat;
        self.len = (self.len + 1).min(m);
    }

    /// d̂(t_{k−j}), j = 0 the newest.
    fn back(&self, j: usize, m: usize) -> &[f32; MAX_TACTELS] {
        &self.d_hat[(self.head + m - j) % m]
    }
}

/// Where the regulator is in a grasp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Waiting for the probe (nothing calibrated).
    Waiting,
    /// Recording d_max until `end_ns`.
    Probing {
        /// When the probing period ends.
        end_ns: u64,
    },
    /// d_max known; slip is detected, F_G = F_des until a lift starts.
    Calibrated,
    /// Lifting: Σβ integrates into F_G (eq. 9).
    Lifting,
}

/// Paper 001's slip detector and grip-force regulator for one hand.
#[derive(Debug, Clone)]
pub struct Regulator {
    params: SlipParams,
    stage: Stage,
    previous: Option<[f32; MAX_TACTELS]>,
    buffers: Buffers,
    d_max: [f32; MAX_TACTELS],
    contact_since_ns: Option<u64>,
    desired_n: f32,
    beta_sum: f64,
    blank_until_ns: Option<u64>,
    /// Stamp of the sample before, for the sample interval that ends a blanking window.
    previous_ns: Option<u64>,
    /// F_G when the detector was last blanked (or the lift began): rises are measured from it.
    blanked_at_n: f32,
    /// The smallest rise of F_G that can read as slip, from d_max (0 before probing ends).
    readable_rise_n: f32,
    x: Matrix,
    gamma: Matrix,
}

impl Regulator {
    /// A regulator with validated settings.
    pub fn new(params: &SlipParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Regulator {
            params: params.clone(),
            stage: Stage::Waiting,
            previous: None,
            buffers: Buffers::new(),
            d_max: [0.0; MAX_TACTELS],
            contact_since_ns: None,
            desired_n: params.desired_n,
            beta_sum: 0.0,
            blank_until_ns: None,
            previous_ns: None,
            blanked_at_n: params.desired_n,
            readable_rise_n: 0.0,
            x: Matrix::zeros(params.buffer_m, params.n_tactels),
            gamma: Matrix::zeros(MAX_DIM, MAX_DIM),
        })
    }

    /// The settings.
    pub fn params(&self) -> &SlipParams {
        &self.params
    }

    /// Where the regulator is.
    pub fn stage(&self) -> Stage {
        self.stage
    }

    /// d_i^max per tactel (0 before probing ends).
    pub fn d_max(&self) -> &[f32] {
        &self.d_max[..self.params.n_tactels]
    }

    /// Until when d̂ is kept out of the buffers after the last increase of F_G, if that is
    /// still to come.
    pub fn blank_until_ns(&self) -> Option<u64> {
        self.blank_until_ns
    }

    /// The smallest rise of F_G, newtons, that blanks the detector: below it the hand applying
    /// the rise cannot read as slip ([`smallest_readable_rise_n`] of d_max and H).
    pub fn readable_rise_n(&self) -> f32 {
        self.readable_rise_n
    }

    /// Whether a sample has the number of tactels this regulator was configured for.
    pub fn accepts(&self, sample: &TactileSample) -> bool {
        sample.n_tactels as usize == self.params.n_tactels
    }

    /// Starts the probing period at `now_ns` (§IV-G): d_max is recorded afresh, any lift ends.
    pub fn start_probe(&mut self, now_ns: u64) {
        self.d_max = [0.0; MAX_TACTELS];
        self.beta_sum = 0.0;
        self.blank_until_ns = None;
        self.blanked_at_n = self.desired_n;
        self.stage = Stage::Probing {
            end_ns: now_ns.saturating_add(self.params.probe_ms * 1_000_000),
        };
    }

    /// The lift begins with F_des = `desired_n`: Σβ restarts from zero (eq. 9). Called while
    /// the probing period still runs, it ends the probing period now: the grasp's still hold
    /// *is* the probing period of §IV-G, and a lift measured as probing would record the lift's
    /// own acceleration (or a slip) as d_max and blind eq. (3) for the rest of the grasp.
    /// Called before any probing, F_G stays F_des (nothing is calibrated, so no slip can be
    /// measured).
    pub fn start_lift(&mut self, desired_n: f32) {
        if desired_n.is_finite() {
            self.desired_n = desired_n.max(0.0);
        }
        self.beta_sum = 0.0;
        self.blank_until_ns = None;
        self.blanked_at_n = self.desired_n;
        match self.stage {
            Stage::Calibrated | Stage::Lifting => self.stage = Stage::Lifting,
            Stage::Probing { .. } => {
                self.finish_probe();
                self.stage = Stage::Lifting;
            }
            Stage::Waiting => {}
        }
    }

    /// §IV-G: the probing period is over; the normalising constants of eq. (3) are fixed.
    fn finish_probe(&mut self) {
        let n = self.params.n_tactels;
        floor_d_max(
            &mut self.d_max[..n],
            self.params.d_max_floor_n,
            self.params.d_max_relative_floor,
        );
        self.readable_rise_n =
            smallest_readable_rise_n(&self.d_max[..n], self.params.threshold_h) as f32;
    }

    /// Forgets the grasp: calibration, buffers, Σβ and F_des (back to the configured one).
    pub fn reset(&mut self) {
        self.stage = Stage::Waiting;
        self.previous = None;
        self.buffers = Buffers::new();
        self.d_max = [0.0; MAX_TACTELS];
        self.contact_since_ns = None;
        self.desired_n = self.params.desired_n;
        self.beta_sum = 0.0;
        self.blank_until_ns = None;
        self.blanked_at_n = self.desired_n;
        self.readable_rise_n = 0.0;
    }

    /// Follows the grasp phase machine: entering `Probe` starts the probing period, entering
    /// `Transport` starts the lift with the event's grip force as F_des, and a new grasp or its
    /// end (`Idle`, `Approach`, `Release`, `Failed`) resets. Other phases change nothing.
    pub fn on_phase(&mut self, event: &PhaseEvent, now_ns: u64) {
        match Phase::try_from(event.to) {
            Ok(Phase::Probe) => self.start_probe(now_ns),
            Ok(Phase::Transport) => self.start_lift(event.grip_n),
            Ok(Phase::Idle | Phase::Approach | Phase::Release | Phase::Failed) => self.reset(),
            _ => {}
        }
    }

    /// The hand was commanded `grip_n` at `now_ns` (`grasp/grip_command`). A controller that
    /// does not apply F_G as it is (the grasp's evidence law) raises the grip by its own steps:
    /// the hand applying such a rise is the same common-mode ramp as the one eq. (9)'s own
    /// increases are blanked for, so a readable rise of the commanded grip blanks the detector
    /// the same way. When the hand follows F_G (paper 001's regulator), its commands are the
    /// rises already blanked at the sample that made them, and nothing changes.
    pub fn on_grip_command(&mut self, grip_n: f32, now_ns: u64) {
        if self.stage != Stage::Lifting
            || self.params.blank_after_increase_ms == 0
            || !grip_n.is_finite()
        {
            return;
        }
        if grip_n - self.blanked_at_n >= self.readable_rise_n.max(f32::EPSILON) {
            self.blank_until_ns =
                Some(now_ns.saturating_add(self.params.blank_after_increase_ms * 1_000_000));
            self.blanked_at_n = grip_n;
            self.buffers.clear();
        } else if grip_n < self.blanked_at_n {
            // A lower grip: rises are measured from it.
            self.blanked_at_n = grip_n;
        }
    }

    /// One tactile sample: eqs. (2)–(9). Does not allocate.
    pub fn step(&mut self, sample: &TactileSample, now_ns: u64) -> SlipState {
        let n = self.params.n_tactels;
        let m = self.params.buffer_m;
        let mut force = [0.0f32; MAX_TACTELS];
        force[..n].copy_from_slice(&sample.force_n[..n]);

        self.auto_probe(&force[..n], now_ns);
        if let Stage::Probing { end_ns } = self.stage
            && now_ns >= end_ns
        {
            self.finish_probe();
            self.stage = Stage::Calibrated;
        }

        // After an increase of F_G the hand is applying it: that ramp is excluded from D_i. The
        // window ends at the sample nearest to its end: half a sample interval of tolerance.
        let half_interval = self
            .previous_ns
            .map_or(0, |before| now_ns.saturating_sub(before) / 2);
        self.previous_ns = Some(now_ns);
        let blanking = self
            .blank_until_ns
            .is_some_and(|end| now_ns.saturating_add(half_interval) < end);
        if !blanking {
            self.blank_until_ns = None;
        }

        if let Some(previous) = self.previous {
            // Eq. (2): the numerical derivative of every tactel.
            let mut d_hat = [0.0f32; MAX_TACTELS];
            for ((d, f), p) in d_hat.iter_mut().zip(&force).zip(&previous).take(n) {
                *d = f - p;
            }
            if matches!(self.stage, Stage::Probing { .. }) {
                for (d_max, d) in self.d_max.iter_mut().zip(&d_hat).take(n) {
                    *d_max = d_max.max(d.abs());
                }
            }
            if !blanking {
                self.buffers.push(&d_hat, m);
            }
        }
        self.previous = Some(force);

        let calibrated = matches!(self.stage, Stage::Calibrated | Stage::Lifting);
        let mut f_inf = 0.0;
        if calibrated && !blanking && self.buffers.len == m {
            // Eqs. (3)–(4): X row j = d(t_{k−j}) = d̂(t_{k−j}) / d_max.
            self.x.rows = m;
            self.x.cols = n;
            for j in 0..m {
                let d_hat = self.buffers.back(j, m);
                for ((x, d), d_max) in self.x.v[j].iter_mut().zip(d_hat).zip(&self.d_max).take(n) {
                    *x = f64::from(*d) / f64::from(*d_max);
                }
            }
            gamma(&self.x, self.params.covariance, &mut self.gamma);
            f_inf = off_diagonal_inf_norm(&self.gamma);
        }
        let b = beta(f_inf, self.params.threshold_h);
        if self.stage == Stage::Lifting && b > 0.0 {
            let (before_n, _) = grip_setpoint(
                self.desired_n,
                self.params.alpha_n,
                self.beta_sum,
                self.params.crush_guard_n,
            );
            self.beta_sum += b;
            let (after_n, _) = grip_setpoint(
                self.desired_n,
                self.params.alpha_n,
                self.beta_sum,
                self.params.crush_guard_n,
            );
            // Blank only once the rise since the last blanking can read as slip; a smaller one
            // is left to accumulate, so the hand never applies a readable rise unblanked.
            if after_n > before_n
                && self.params.blank_after_increase_ms > 0
                && after_n - self.blanked_at_n >= self.readable_rise_n
            {
                self.blank_until_ns =
                    Some(now_ns.saturating_add(self.params.blank_after_increase_ms * 1_000_000));
                self.blanked_at_n = after_n;
                self.buffers.clear();
            }
        }
        let (setpoint_n, clamped) = grip_setpoint(
            self.desired_n,
            self.params.alpha_n,
            self.beta_sum,
            self.params.crush_guard_n,
        );

        let mut flags = 0;
        if calibrated {
            flags |= SlipState::CALIBRATED;
        }
        if matches!(self.stage, Stage::Probing { .. }) {
            flags |= SlipState::PROBING;
        }
        if b > 0.0 {
            flags |= SlipState::SLIP;
        }
        if clamped {
            flags |= SlipState::CLAMPED;
        }
        if self.stage == Stage::Lifting {
            flags |= SlipState::LIFTING;
        }
        SlipState {
            stamp: Stamp::captured_at(sample.stamp.origin_ns),
            sample_seq: sample.stamp.seq,
            f_inf: f_inf as f32,
            beta: b as f32,
            beta_sum: self.beta_sum as f32,
            desired_n: self.desired_n,
            setpoint_n,
            flags,
            crc: 0,
            reserved: 0,
        }
    }

    fn auto_probe(&mut self, force: &[f32], now_ns: u64) {
        if self.params.probe_after_hold_ms == 0 || self.stage != Stage::Waiting {
            return;
        }
        if force.iter().all(|&f| f >= self.params.contact_n) {
            let since = *self.contact_since_ns.get_or_insert(now_ns);
            if now_ns.saturating_sub(since) >= self.params.probe_after_hold_ms * 1_000_000 {
                self.start_probe(now_ns);
            }
        } else {
            self.contact_since_ns = None;
        }
    }
}

#[cfg(test)]
mod tests;
