//! The offline update of Algorithm 1 (24), per joint, from that joint's own trial log only:
//!
//! `r_ff^{k+1}(t) = Q[ r_ff^k(t) + s (r^k(t) - r_ff^k(t) + K_off(t) e^k(t)) ]`,  `e = [qhat - q, qhat' - q']`
//!
//! where `r^k = r_ff^k + K_on e^k` is the command actually applied in trial k, `s` a step scale
//! (1 unless the divergence guard lowered it; it scales the whole trial-to-trial correction, the
//! recorded feedback action included) and `Q` the optional zero-phase low-pass "Q-filter" (a
//! project choice, on by default: with 12-bit encoders the literal law does not settle; SPEC §2).
//! With the filter off and `s = 1` this is the paper's literal law `r_ff^{k+1} = r^k + K_off e^k`.

use crate::filter::zero_phase_lowpass;
use crate::{ControlError, JointGains};
use pliant_model::SampledProfile;
use serde::{Deserialize, Serialize};

/// The robustness filter applied to each new table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QFilter {
    /// Cutoff of the forward-backward 2nd-order Butterworth, Hz.
    pub cutoff_hz: f64,
}

/// Settings of the offline update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LearningSettings {
    /// `None`: the paper's literal law.
    pub q_filter: Option<QFilter>,
}

impl Default for LearningSettings {
    fn default() -> Self {
        Self { q_filter: Some(QFilter { cutoff_hz: 10.0 }) }
    }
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

/// The next feedforward table of one joint (24) from the table `table` the trial ran on and its
/// log, filtered by `settings.q_filter`.
pub fn next_table(
    table: &[f64],
    log: &TrialLog,
    qhat: &SampledProfile,
    gains: &JointGains,
    gain_scale: f64,
    settings: &LearningSettings,
    dt_s: f64,
) -> Result<Vec<f64>, ControlError> {
    let n = qhat.len();
    for (what, got) in
        [("log.q", log.q.len()), ("log.qd", log.qd.len()), ("log.r", log.r.len()), ("gains", gains.kp_off.len())]
    {
        if got != n {
            return Err(ControlError::LengthMismatch { what, got, expected: n });
        }
    }
    let raw: Vec<f64> = (0..n)
        .map(|j| {
            let ep = qhat.value[j] - log.q[j];
            let ed = qhat.rate[j] - log.qd[j];
            table[j] + gain_scale * (log.r[j] - table[j] + gains.kp_off[j] * ep + gains.kd_off[j] * ed)
        })
        .collect();
    Ok(match settings.q_filter {
        Some(f) => zero_phase_lowpass(&raw, f.cutoff_hz, dt_s),
        None => raw,
    })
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
        let next = next_table(&table, &log, &qhat, &g, 1.0, &LearningSettings { q_filter: None }, grid.dt_s).unwrap();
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
        let exact = next_table(&table, &log, &qhat, &g, 1.0, &LearningSettings { q_filter: None }, grid.dt_s).unwrap();
        assert_eq!(exact, table);
        // The Q-filter smooths the table itself a little where r^0 bends (< 1e-5 rad here).
        let next = next_table(&table, &log, &qhat, &g, 1.0, &LearningSettings::default(), grid.dt_s).unwrap();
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
        let off = LearningSettings { q_filter: None };
        let half = next_table(&table, &log, &qhat, &g, 0.5, &off, grid.dt_s).unwrap();
        for j in 0..grid.len {
            assert_relative_eq!(half[j], table[j] + 0.005, epsilon = 1e-15);
        }
    }

    #[test]
    fn wrong_lengths_are_rejected() {
        let (qhat, g, grid) = setup();
        let log = TrialLog::default();
        let err = next_table(&g.r0, &log, &qhat, &g, 1.0, &LearningSettings::default(), grid.dt_s).unwrap_err();
        assert!(matches!(err, ControlError::LengthMismatch { what: "log.q", .. }), "{err}");
    }
}
