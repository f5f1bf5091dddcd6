//! What a joint agent commands between trials: the modes `track`, `teach` and `hold`
//! ([`AgentMode`]), their holding law, and the smooth blend from one mode's command to the next.
//! Pure functions and values; [`crate::JointAgent`] calls them on the plant's free-running
//! readings (trial 0, see `pliant_msgs::payload`).
//!
//! Sign conventions are the springs' (the paper's eq. 3-4): the deflection is `x = q - r` and the
//! transmission acts on the link with `-tau(x, d)`. A joint whose static load (gravity and
//! parallel springs as the joint feels them, N·m, positive when it needs a positive actuator
//! torque to hold) is `g(q)` rests at `q` when `-tau(q - r, d) = g(q)`, that is at the motor
//! reference [`holding_reference`] `r = q - x*` with `tau(x*, d) = -g(q)`.
//!
//! - `track`: between trials the last command is held (before any, the first reading's position at
//!   `d = 0`, what an unpowered qbmove's motors hold);
//! - `teach`: `d = d_teach` (the softest input, 0 for a qbmove), no feedback, and `r` is the
//!   holding law at an *anchor* `q_a` that follows the measured position with play: `q_a` stays
//!   put while `|q - q_a| <= band` and is dragged along at `q -+ band` beyond (the play operator of
//!   hysteresis models), `r = holding_reference(q_a)`. A hand moving the joint drags the anchor,
//!   against the spring's torque over at most `band` of deflection (`sigma(0, d_teach) band`: 12
//!   mN·m for a qbmove at `d = 0` and the default 0.015 rad) plus the joint's inertia and friction;
//!   let go, the joint settles within the band of where it was left, the spring holding whatever
//!   load the model `g_hat` misses (up to that same torque) instead of letting it drift (a law
//!   with `q_a = q`, every position an equilibrium, creeps under the smallest model error and ran
//!   a simulated Delta to the top of its workspace within three minutes);
//! - `hold`: the holding law at the position measured when the switch began, at the request's `d`.
//!
//! A switch blends from the command in force to the new mode's over `ramp_s` with the smooth step
//! `s(u) = 3u² - 2u³` (zero slope at both ends): `r = r_from + s (r_mode - r_from)`, likewise `d`,
//! so the motor command is continuous (its first tick is the previous command).

use pliant_model::{Spring, SpringModel};
pub use pliant_msgs::AgentMode;

/// The largest stiffness input `hold` accepts, rad (the co-contraction range of the
/// qbmove; a hardware driver will take the device's own from its parameters).
pub const MAX_HOLD_D_RAD: f64 = 0.6;

/// The part of the spring's deflection range the holding law may use: a load the spring cannot
/// hold within it is held at this fraction of the range (and the joint sags).
pub const HOLD_DEFLECTION_FRACTION: f64 = 0.95;

/// A joint's static load as a function of its own angle, N·m:
/// `g_hat(q) = c0 + c_sin sin q + c_cos cos q`. Decentralized: it sees only the joint's own
/// angle, so on a chain the other joints' poses are averaged into it (`fit_rms_nm` says how well).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct HoldingModel {
    pub c0_nm: f64,
    pub c_sin_nm: f64,
    pub c_cos_nm: f64,
    /// RMS of the fit's residual over its samples, N·m (0 for a model given exactly).
    pub fit_rms_nm: f64,
}

impl HoldingModel {
    /// `g_hat(q)`, N·m.
    pub fn torque_nm(&self, q_rad: f64) -> f64 {
        self.c0_nm + self.c_sin_nm * q_rad.sin() + self.c_cos_nm * q_rad.cos()
    }

    /// The least-squares fit to `(q_rad, load_nm)` samples; `None` with fewer than 3 finite samples
    /// or samples that do not determine the three coefficients (all at one angle, say): a model
    /// with only the mean load `c0` then.
    pub fn fit(samples: &[(f64, f64)]) -> Option<Self> {
        let finite: Vec<(f64, f64)> = samples.iter().copied().filter(|(q, g)| q.is_finite() && g.is_finite()).collect();
        if finite.is_empty() {
            return None;
        }
        let mut ata = [[0.0f64; 3]; 3];
        let mut atb = [0.0f64; 3];
        for &(q, g) in &finite {
            let row = [1.0, q.sin(), q.cos()];
            for i in 0..3 {
                for j in 0..3 {
                    ata[i][j] += row[i] * row[j];
                }
                atb[i] += row[i] * g;
            }
        }
        let coefficients = if finite.len() >= 3 { solve3(ata, atb) } else { None };
        let [c0, cs, cc] = coefficients.unwrap_or([atb[0] / ata[0][0], 0.0, 0.0]);
        let mut model = Self { c0_nm: c0, c_sin_nm: cs, c_cos_nm: cc, fit_rms_nm: 0.0 };
        let sq: f64 = finite.iter().map(|&(q, g)| (model.torque_nm(q) - g).powi(2)).sum();
        model.fit_rms_nm = (sq / finite.len() as f64).sqrt();
        Some(model)
    }
}

/// Solves the 3x3 system by Gaussian elimination with partial pivoting; `None` when singular
/// (relative to its largest entry).
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    if scale == 0.0 {
        return None;
    }
    for col in 0..3 {
        let pivot = (col..3).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-9 * scale {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..3 {
            let f = a[row][col] / a[col][col];
            for k in col..3 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let s: f64 = (row + 1..3).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// What a joint agent needs to teach and hold: its spring, its load model, the softest input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeachSetup {
    pub spring: SpringModel,
    pub holding: HoldingModel,
    /// The stiffness input in `teach`, rad (the softest: 0 for a qbmove, whose stiffness grows
    /// with `cosh(a d)`).
    pub teach_d_rad: f64,
    /// The play of the teach anchor, rad (see the module docs).
    pub follow_band_rad: f64,
}

/// The default play of the teach anchor, rad.
pub const FOLLOW_BAND_RAD: f64 = 0.015;

/// The play operator: `anchor` moved the least so that `|q - anchor| <= band`.
pub fn follow_with_play(anchor: f64, q_rad: f64, band_rad: f64) -> f64 {
    anchor.clamp(q_rad - band_rad, q_rad + band_rad)
}

/// The motor reference that holds the joint at rest at `q_rad` under the load `g_hat(q)` at
/// stiffness input `d_rad` (see the module docs), its deflection limited to
/// [`HOLD_DEFLECTION_FRACTION`] of the spring's range.
pub fn holding_reference(setup: &TeachSetup, q_rad: f64, d_rad: f64) -> f64 {
    let limit = HOLD_DEFLECTION_FRACTION * setup.spring.max_deflection();
    let load = setup.holding.torque_nm(q_rad);
    let x = setup.spring.deflection_for_torque(-load, d_rad).map_or(0.0, |x| x.clamp(-limit, limit));
    q_rad - x
}

/// The smooth step `3u² - 2u³` of `u` clamped to `[0, 1]`.
pub fn smooth_step(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// A blend from one command to a mode's (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    /// The command in force when the switch began, `(r, d)` rad; `None` until the first
    /// free-running tick after the switch supplies it.
    pub from: Option<(f64, f64)>,
    /// The free run's time at the blend's first tick, s.
    pub t0_s: Option<f64>,
    pub duration_s: f64,
}

impl Ramp {
    pub fn new(duration_s: f64) -> Self {
        Self { from: None, t0_s: None, duration_s }
    }

    /// The command at free-run time `t_s` blending from `from` (fixed at the first call, with
    /// `previous` the command in force then) to `target`; the second value is true once the blend
    /// is over.
    pub fn blend(&mut self, t_s: f64, previous: (f64, f64), target: (f64, f64)) -> ((f64, f64), bool) {
        let from = *self.from.get_or_insert(previous);
        let t0 = *self.t0_s.get_or_insert(t_s);
        let s = if self.duration_s > 0.0 { smooth_step((t_s - t0) / self.duration_s) } else { 1.0 };
        let command = (from.0 + s * (target.0 - from.0), from.1 + s * (target.1 - from.1));
        (command, s >= 1.0)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use pliant_model::QbmoveSpring;

    fn setup(holding: HoldingModel) -> TeachSetup {
        TeachSetup {
            spring: SpringModel::Qbmove(QbmoveSpring::default()),
            holding,
            teach_d_rad: 0.0,
            follow_band_rad: FOLLOW_BAND_RAD,
        }
    }

    #[test]
    fn the_holding_reference_balances_the_load_through_the_spring() {
        let holding = HoldingModel { c0_nm: 0.01, c_sin_nm: 0.0, c_cos_nm: 0.05, fit_rms_nm: 0.0 };
        let s = setup(holding);
        for &q in &[-0.4, 0.0, 0.3, 0.9] {
            for &d in &[0.0, 0.2] {
                let r = holding_reference(&s, q, d);
                // At rest, the transmission's torque on the link cancels the load: -tau = g.
                let on_link = -s.spring.torque(q - r, d);
                assert!((on_link - holding.torque_nm(q)).abs() < 1e-12, "q {q} d {d}: {on_link}");
            }
        }
        // A load it cannot hold within the range is held at 95 % of it.
        let heavy = setup(HoldingModel { c0_nm: 50.0, ..HoldingModel::default() });
        let r = holding_reference(&heavy, 0.0, 0.0);
        assert!((r - 0.95 * 0.6).abs() < 1e-12, "{r}");
    }

    #[test]
    fn the_anchor_follows_with_play() {
        let mut a = 0.0;
        for (q, expected) in [(0.02, 0.0), (0.05, 0.02), (0.04, 0.02), (-0.02, 0.01), (-0.01, 0.01)] {
            a = follow_with_play(a, q, 0.03);
            assert!((a - expected).abs() < 1e-15, "q {q}: anchor {a}");
        }
    }

    #[test]
    fn the_fit_recovers_a_sinusoidal_load_and_degrades_to_its_mean() {
        let truth = HoldingModel { c0_nm: 0.02, c_sin_nm: -0.1, c_cos_nm: 0.3, fit_rms_nm: 0.0 };
        let samples: Vec<(f64, f64)> =
            (0..40).map(|k| -0.5 + 0.04 * k as f64).map(|q| (q, truth.torque_nm(q))).collect();
        let fit = HoldingModel::fit(&samples).unwrap();
        for (a, b) in [(fit.c0_nm, 0.02), (fit.c_sin_nm, -0.1), (fit.c_cos_nm, 0.3)] {
            assert!((a - b).abs() < 1e-9, "{fit:?}");
        }
        assert!(fit.fit_rms_nm < 1e-12);
        // All samples at one angle do not determine the shape: the mean load.
        let one = HoldingModel::fit(&[(0.2, 0.5), (0.2, 0.7), (0.2, 0.6)]).unwrap();
        assert_eq!((one.c_sin_nm, one.c_cos_nm), (0.0, 0.0));
        assert!((one.c0_nm - 0.6).abs() < 1e-12);
        assert!(HoldingModel::fit(&[(f64::NAN, 1.0)]).is_none());
    }

    #[test]
    fn a_ramp_starts_at_the_previous_command_and_ends_on_the_target() {
        let mut ramp = Ramp::new(1.0);
        let ((r0, d0), done) = ramp.blend(5.0, (0.1, 0.3), (0.5, 0.0));
        assert_eq!((r0, d0, done), (0.1, 0.3, false));
        // Half way: the smooth step is 0.5.
        let ((r, d), _) = ramp.blend(5.5, (9.0, 9.0), (0.5, 0.0));
        assert!((r - 0.3).abs() < 1e-12 && (d - 0.15).abs() < 1e-12, "{r} {d}");
        // The slope is zero at both ends: the first millisecond moves the command by 3e-6 of the step.
        let ((r, _), _) =
            Ramp { from: Some((0.0, 0.0)), t0_s: Some(0.0), duration_s: 1.0 }.blend(1e-3, (0.0, 0.0), (1.0, 0.0));
        assert!(r < 4e-6, "{r}");
        let ((r, d), done) = ramp.blend(6.0, (9.0, 9.0), (0.7, 0.0));
        assert_eq!((r, d, done), (0.7, 0.0, true));
        let ((r, _), done) = Ramp::new(0.0).blend(0.0, (0.0, 0.0), (1.0, 0.0));
        assert_eq!((r, done), (1.0, true));
    }
}
