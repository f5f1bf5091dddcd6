//! The offline update between trials, per joint, from that joint's own trial log only. Two laws
//! ([`OfflineLaw`]); neither touches the online gains, so neither changes the robot's stiffness
//! (Lemma 1's delta is the same under both).
//!
//! **The paper's** (Algorithm 1, (24); the default):
//!
//! `r_ff^{k+1}(t) = Q[ r_ff^k(t) + s (r^k(t) - r_ff^k(t) + K_off(t) e^k(t)) ]`,  `e = [qhat - q, qhat' - q']`
//!
//! where `r^k = r_ff^k + K_on e^k` is the command actually applied in trial k, `s` a step scale
//! (1 unless the divergence guard lowered it; it scales the whole trial-to-trial correction, the
//! recorded feedback action included) and `Q` the optional zero-phase low-pass "Q-filter" (a
//! project choice, on by default: with 12-bit encoders the literal law does not settle).
//! With the filter off and `s = 1` this is the paper's literal law `r_ff^{k+1} = r^k + K_off e^k`.
//!
//! **Plant inversion** (a project addition, [`OfflineLaw::Inversion`]): `K_off e` is replaced by
//! `gamma P^-1 e`, the inverse of the joint's own linearised model (4), (15) applied to the
//! position error:
//!
//! `r_ff^{k+1} = Q[ r_ff^k + s (r^k - r_ff^k + gamma (e~ + (beta e~' + I e~'') / sigma(t))) ]`
//!
//! with `e~ = Q[qhat - q]` (the measured position error, zero-phase filtered before it is
//! differentiated: central differences), `I`, `beta` the joint's model and `sigma(t)` the
//! linearised spring stiffness along (qhat, r^0). Why: the closed loop from `r_ff` to `q` is
//! `T = sigma / (I s^2 + (beta + sigma K_d) s + sigma (1 + K_p))`, whose inverse is
//! `P^-1 + K_on`; `r^k - r_ff^k` already holds `K_on e`, so the update removes a repeating error
//! in one trial when the model is exact, `gamma = 1` and the error lies well inside the
//! Q-filter's band, whatever the feedback gains. Its trial-to-trial error map is
//! `e^{k+1} = Q (1 - s T (K_on + L)) e^k` with `L = gamma P^-1 Q` (the error is filtered before it
//! is inverted; the paper's: `L = K_poff + K_doff s`); [`contraction`] evaluates it. The analogue of (21), its limit at high
//! frequency, is `|1 - gamma I_model / I_true| < 1` ((21) is `|1 - K_doff sigma / I| < 1`).

use crate::filter::zero_phase_lowpass;
use crate::{ControlError, JointGains, JointModel};
use pliant_model::SampledProfile;
use serde::{Deserialize, Serialize};

/// The robustness filter applied to each new table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QFilter {
    /// Cutoff of the forward-backward 2nd-order Butterworth, Hz.
    pub cutoff_hz: f64,
}

impl QFilter {
    /// `|Q(j omega)|` of the forward-backward filter: `1 / (1 + (omega / omega_c)^4)`.
    pub fn gain(&self, omega_rad_per_s: f64) -> f64 {
        let x = omega_rad_per_s / (2.0 * std::f64::consts::PI * self.cutoff_hz);
        1.0 / (1.0 + x.powi(4))
    }
}

/// The inversion law's default gain: below 1 for margin against the identified model, whose
/// inertia is 6 to 19 % high on Experiment 3's configs (the high-frequency condition
/// `|1 - gamma I_model / I_true| < 1` then holds for a model up to 2.5 times the true inertia).
pub const DEFAULT_INVERSION_GAIN: f64 = 0.8;

/// Which offline update runs between trials (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OfflineLaw {
    /// The paper's (24) with the learning gains (22)-(23).
    #[default]
    Paper,
    /// Plant inversion from the joint's own model, `gamma` its gain (1: the whole inverse).
    Inversion { gamma: f64 },
}

impl OfflineLaw {
    /// The law's name in configs and reports: `paper` or `inversion`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Inversion { .. } => "inversion",
        }
    }
}

/// Settings of the offline update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearningSettings {
    /// `None`: no Q-filter (with the paper's law: its literal form).
    pub q_filter: Option<QFilter>,
    pub law: OfflineLaw,
}

impl Default for LearningSettings {
    fn default() -> Self {
        Self { q_filter: Some(QFilter { cutoff_hz: 10.0 }), law: OfflineLaw::Paper }
    }
}

/// What the offline update of one joint knows: its reference, its designed gains and its model.
#[derive(Debug, Clone, Copy)]
pub struct JointPlan<'a> {
    pub qhat: &'a SampledProfile,
    pub gains: &'a JointGains,
    pub model: &'a JointModel,
}

/// What one joint records during a trial, one value per control sample.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrialLog {
    /// Measured position, rad.
    pub q: Vec<f64>,
    /// Estimated velocity, rad/s.
    pub qd: Vec<f64>,
    /// Applied motor reference `r^k = r_ff^k + K_on e^k`, rad.
    pub r: Vec<f64>,
}

impl TrialLog {
    /// An empty log with room for `n` samples.
    pub fn with_capacity(n: usize) -> Self {
        Self { q: Vec::with_capacity(n), qd: Vec::with_capacity(n), r: Vec::with_capacity(n) }
    }

    pub fn push(&mut self, q: f64, qd: f64, r: f64) {
        self.q.push(q);
        self.qd.push(qd);
        self.r.push(r);
    }

    pub fn len(&self) -> usize {
        self.q.len()
    }

    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }
}

/// The next feedforward table of one joint from the table `table` the trial ran on and its log,
/// by `settings.law` (see the module docs), filtered by `settings.q_filter`.
pub fn next_table(
    table: &[f64],
    log: &TrialLog,
    plan: &JointPlan<'_>,
    gain_scale: f64,
    settings: &LearningSettings,
    dt_s: f64,
) -> Result<Vec<f64>, ControlError> {
    let (qhat, gains) = (plan.qhat, plan.gains);
    let n = qhat.len();
    for (what, got) in [
        ("table", table.len()),
        ("log.q", log.q.len()),
        ("log.qd", log.qd.len()),
        ("log.r", log.r.len()),
        ("gains", gains.kp_off.len()),
        ("gains.sigma", gains.sigma.len()),
    ] {
        if got != n {
            return Err(ControlError::LengthMismatch { what, got, expected: n });
        }
    }
    let correction: Vec<f64> = match settings.law {
        OfflineLaw::Paper => (0..n)
            .map(|j| {
                let ep = qhat.value[j] - log.q[j];
                let ed = qhat.rate[j] - log.qd[j];
                gains.kp_off[j] * ep + gains.kd_off[j] * ed
            })
            .collect(),
        OfflineLaw::Inversion { gamma } => {
            let ep: Vec<f64> = (0..n).map(|j| qhat.value[j] - log.q[j]).collect();
            let e = match settings.q_filter {
                Some(f) => zero_phase_lowpass(&ep, f.cutoff_hz, dt_s),
                None => ep,
            };
            let (i, beta) = (plan.model.inertia_kg_m2, plan.model.damping_nms_per_rad);
            (0..n)
                .map(|j| {
                    let (de, dde) = derivatives(&e, j, dt_s);
                    gamma * (e[j] + (beta * de + i * dde) / gains.sigma[j])
                })
                .collect()
        }
    };
    let raw: Vec<f64> = (0..n).map(|j| table[j] + gain_scale * (log.r[j] - table[j] + correction[j])).collect();
    Ok(match settings.q_filter {
        Some(f) => zero_phase_lowpass(&raw, f.cutoff_hz, dt_s),
        None => raw,
    })
}

/// First and second derivatives of `x` at sample `j` (central differences; one-sided at the ends).
fn derivatives(x: &[f64], j: usize, dt: f64) -> (f64, f64) {
    let n = x.len();
    if n < 3 {
        return (0.0, 0.0);
    }
    let c = j.clamp(1, n - 2);
    let d2 = (x[c + 1] - 2.0 * x[c] + x[c - 1]) / (dt * dt);
    let d1 = match j {
        0 => (x[1] - x[0]) / dt,
        _ if j == n - 1 => (x[n - 1] - x[n - 2]) / dt,
        _ => (x[j + 1] - x[j - 1]) / (2.0 * dt),
    };
    (d1, d2)
}

/// How much of an error the update leaves from one trial to the next (see the module docs):
/// `rho(t, omega) = |Q(j omega)| |1 - T(j omega) (K_on(j omega) + L(j omega))|`, with `T` built
/// from `truth` (the joint as it is: in simulation the simulator's own values) and `L` from the
/// law and `plan.model` (what the controller believes), frozen at each sample `t`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Contraction {
    /// `max_{t, omega} rho`: below 1, every error component shrinks (the condition).
    pub max: f64,
    /// `max_t rho` over `omega` up to half the Q-filter's cutoff (or 5 Hz without one): the
    /// per-trial factor of the errors the learning is meant to remove (how fast it learns).
    pub in_band_max: f64,
}

/// Evaluates [`Contraction`] for one joint on 40 instants and 200 frequencies from 0.01 Hz to
/// the Nyquist frequency.
pub fn contraction(
    plan: &JointPlan<'_>,
    truth: &JointModel,
    settings: &LearningSettings,
    gain_scale: f64,
    dt_s: f64,
) -> Contraction {
    let g = plan.gains;
    let n = g.sigma.len();
    let nyquist = std::f64::consts::PI / dt_s;
    let band = 2.0 * std::f64::consts::PI * 0.5 * settings.q_filter.map_or(10.0, |f| f.cutoff_hz);
    let w_min = 2.0 * std::f64::consts::PI * 0.01;
    let mut out = Contraction { max: 0.0, in_band_max: 0.0 };
    if n == 0 {
        return out;
    }
    let samples = 40.min(n);
    for t in 0..samples {
        let j = t * (n - 1) / (samples - 1).max(1);
        let sigma = g.sigma[j];
        for f in 0..200 {
            let w = w_min * (nyquist / w_min).powf(f as f64 / 199.0);
            // T = sigma / (sigma (1 + kp) - I w^2 + j w (beta + sigma kd)), the true joint.
            let (tr, ti) = (
                sigma * (1.0 + g.kp_on[j]) - truth.inertia_kg_m2 * w * w,
                w * (truth.damping_nms_per_rad + sigma * g.kd_on[j]),
            );
            let den = tr * tr + ti * ti;
            let (t_re, t_im) = (sigma * tr / den, -sigma * ti / den);
            let q = settings.q_filter.map_or(1.0, |f| f.gain(w));
            // K_on + L; the inversion is applied to the filtered error, `L = gamma P^-1 Q`.
            let (l_re, l_im) = match settings.law {
                OfflineLaw::Paper => (g.kp_off[j], w * g.kd_off[j]),
                OfflineLaw::Inversion { gamma } => {
                    let m = plan.model;
                    let gq = gamma * q;
                    (gq * (sigma - m.inertia_kg_m2 * w * w) / sigma, gq * w * m.damping_nms_per_rad / sigma)
                }
            };
            // The guard's scale `s` scales the whole correction, the recorded feedback included.
            let (k_re, k_im) = (gain_scale * (g.kp_on[j] + l_re), gain_scale * (w * g.kd_on[j] + l_im));
            let (p_re, p_im) = (t_re * k_re - t_im * k_im, t_re * k_im + t_im * k_re);
            let rho = q * ((1.0 - p_re).powi(2) + p_im.powi(2)).sqrt();
            out.max = out.max.max(rho);
            if w <= band {
                out.in_band_max = out.in_band_max.max(rho);
            }
        }
    }
    out
}

/// The analogue of (21) for [`OfflineLaw::Inversion`]: `|1 - gamma I_model / I_true|` (the
/// contraction's limit at high frequency without the Q-filter).
pub fn inversion_check(gamma: f64, model_inertia: f64, true_inertia: f64) -> f64 {
    (1.0 - gamma * model_inertia / true_inertia).abs()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gains::{design_joint, GainSettings};
    use approx::assert_relative_eq;
    use pliant_model::Grid;

    fn setup() -> (SampledProfile, JointGains, Grid) {
        let (model, qhat, d, grid) = crate::gains::tests::exp1();
        let g = design_joint(0, &model, &qhat, &d, grid.dt_s, &GainSettings::default()).unwrap();
        (qhat, g, grid)
    }

    fn model() -> JointModel {
        crate::gains::tests::exp1().0
    }

    const PAPER_LITERAL: LearningSettings = LearningSettings { q_filter: None, law: OfflineLaw::Paper };

    #[test]
    fn literal_law_is_eq_24() {
        let (qhat, g, grid) = setup();
        let n = grid.len;
        let table: Vec<f64> = g.r0.clone();
        let log = TrialLog {
            q: qhat.value.iter().map(|v| v - 0.01).collect(),
            qd: qhat.rate.iter().map(|v| v + 0.02).collect(),
            r: (0..n).map(|j| table[j] + 0.003).collect(),
        };
        let next = next_table(
            &table,
            &log,
            &JointPlan { qhat: &qhat, gains: &g, model: &model() },
            1.0,
            &PAPER_LITERAL,
            grid.dt_s,
        )
        .unwrap();
        for j in (0..n).step_by(137) {
            let expected = log.r[j] + g.kp_off[j] * 0.01 + g.kd_off[j] * (-0.02);
            assert_relative_eq!(next[j], expected, epsilon = 1e-15);
        }
    }

    #[test]
    fn zero_error_and_no_feedback_is_a_fixed_point() {
        let (qhat, g, grid) = setup();
        let table = g.r0.clone();
        let log = TrialLog { q: qhat.value.clone(), qd: qhat.rate.clone(), r: table.clone() };
        let exact = next_table(
            &table,
            &log,
            &JointPlan { qhat: &qhat, gains: &g, model: &model() },
            1.0,
            &PAPER_LITERAL,
            grid.dt_s,
        )
        .unwrap();
        assert_eq!(exact, table);
        // The Q-filter smooths the table itself a little where r^0 bends (< 1e-5 rad here).
        let next = next_table(
            &table,
            &log,
            &JointPlan { qhat: &qhat, gains: &g, model: &model() },
            1.0,
            &LearningSettings::default(),
            grid.dt_s,
        )
        .unwrap();
        for (a, b) in next.iter().zip(&table) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn scale_shrinks_the_whole_correction() {
        let (qhat, g, grid) = setup();
        let table = g.r0.clone();
        let log =
            TrialLog { q: qhat.value.clone(), qd: qhat.rate.clone(), r: table.iter().map(|v| v + 0.01).collect() };
        let off = PAPER_LITERAL;
        let half =
            next_table(&table, &log, &JointPlan { qhat: &qhat, gains: &g, model: &model() }, 0.5, &off, grid.dt_s)
                .unwrap();
        for j in 0..grid.len {
            assert_relative_eq!(half[j], table[j] + 0.005, epsilon = 1e-15);
        }
    }

    #[test]
    fn wrong_lengths_are_rejected() {
        let (qhat, g, grid) = setup();
        let log = TrialLog::default();
        let err = next_table(
            &g.r0,
            &log,
            &JointPlan { qhat: &qhat, gains: &g, model: &model() },
            1.0,
            &LearningSettings::default(),
            grid.dt_s,
        )
        .unwrap_err();
        assert!(matches!(err, ControlError::LengthMismatch { what: "log.q", .. }), "{err}");
    }

    #[test]
    fn inversion_applies_the_inverse_model_to_the_position_error() {
        let (qhat, g, grid) = setup();
        let m = model();
        let n = grid.len;
        let (a, w) = (0.01, 3.0);
        let eps = |t: f64| a * (w * t).sin();
        let log = TrialLog {
            q: (0..n).map(|j| qhat.value[j] - eps(j as f64 * grid.dt_s)).collect(),
            qd: qhat.rate.clone(),
            r: g.r0.clone(),
        };
        let settings = LearningSettings { q_filter: None, law: OfflineLaw::Inversion { gamma: 0.8 } };
        let plan = JointPlan { qhat: &qhat, gains: &g, model: &m };
        let next = next_table(&g.r0, &log, &plan, 1.0, &settings, grid.dt_s).unwrap();
        for j in (1..n - 1).step_by(97) {
            let t = j as f64 * grid.dt_s;
            let (de, dde) = (a * w * (w * t).cos(), -a * w * w * (w * t).sin());
            let expected = g.r0[j] + 0.8 * (eps(t) + (m.damping_nms_per_rad * de + m.inertia_kg_m2 * dde) / g.sigma[j]);
            assert_relative_eq!(next[j], expected, epsilon = 1e-7);
        }
    }

    #[test]
    fn the_inversion_contracts_the_error_in_band_where_the_paper_law_barely_does() {
        let (qhat, g, grid) = setup();
        let m = model();
        let plan = JointPlan { qhat: &qhat, gains: &g, model: &m };
        let paper = contraction(&plan, &m, &LearningSettings::default(), 1.0, grid.dt_s);
        let inversion = LearningSettings { law: OfflineLaw::Inversion { gamma: 1.0 }, ..LearningSettings::default() };
        let exact = contraction(&plan, &m, &inversion, 1.0, grid.dt_s);
        // The paper's law is not monotonic in this sense: near the joint's resonance one trial can
        // grow an error component ((21) is a condition at high frequency only).
        assert!(exact.max < 1.0, "{exact:?}");
        // An exact model and gamma = 1 remove the error in one trial but for what the Q-filter
        // takes off before the inversion (1 - Q: 6 % at half its cutoff).
        assert!(exact.in_band_max < 0.07, "{exact:?}");
        assert!(paper.in_band_max > 0.5, "{paper:?}");
        // A model that believes the inertia 10 % low still contracts every component (no longer
        // to 0); 30 % low, the joint's resonance moves enough that gamma = 1 grows some, and the
        // guard's halving of the step brings it back below 1. (21)'s analogue is the limit at
        // high frequency.
        let low = |ratio: f64| JointModel { inertia_kg_m2: m.inertia_kg_m2 / ratio, ..m };
        let off = contraction(&plan, &low(0.9), &inversion, 1.0, grid.dt_s);
        assert!(off.max < 0.5 && off.in_band_max > 0.1, "{off:?}");
        assert!(contraction(&plan, &low(0.7), &inversion, 1.0, grid.dt_s).max > 1.0);
        assert!(contraction(&plan, &low(0.7), &inversion, 0.5, grid.dt_s).max < 1.0);
        assert_relative_eq!(inversion_check(1.0, m.inertia_kg_m2, low(0.7).inertia_kg_m2), 0.3, epsilon = 1e-12);
        // Halving the step halves the correction: in band the error keeps about half.
        let half = contraction(&plan, &m, &inversion, 0.5, grid.dt_s);
        assert!((half.in_band_max - 0.5).abs() < 0.05, "{half:?}");
    }
}
