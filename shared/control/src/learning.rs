//! The offline update of Algorithm 1 (24), per joint, from that joint's own trial log only:
//!
//! `r_ff^{k+1}(t) = Q[ r^k(t) + s K_off(t) e^k(t) ]`,  `e = [qhat - q, qhat' - q']`
//!
//! where `r^k` is the command actually applied in trial k, `s` a gain scale (1 unless the
//! divergence guard lowered it) and `Q` the optional zero-phase low-pass "Q-filter" (a project
//! choice, on by default: with 12-bit encoders the literal law diverges; SPEC §2). With the filter
//! off and `s = 1` this is the paper's literal law.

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
        Self {
            q_filter: Some(QFilter { cutoff_hz: 10.0 }),
        }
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
        Self {
            q: Vec::with_capacity(n),
            qd: Vec::with_capacity(n),
            r: Vec::with_capacity(n),
        }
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

/// The next feedforward table of one joint (24), filtered by `settings.q_filter`.
pub fn next_table(
    log: &TrialLog,
    qhat: &SampledProfile,
    gains: &JointGains,
    gain_scale: f64,
    settings: &LearningSettings,
    dt_s: f64,
) -> Result<Vec<f64>, ControlError> {
    let n = qhat.len();
    for (what, got) in [
        ("log.q", log.q.len()),
        ("log.qd", log.qd.len()),
        ("log.r", log.r.len()),
        ("gains", gains.kp_off.len()),
    ] {
        if got != n {
            return Err(ControlError::LengthMismatch {
                what,
                got,
                expected: n,
            });
        }
    }
    let raw: Vec<f64> = (0..n)
        .map(|j| {
            let ep = qhat.value[j] - log.q[j];
            let ed = qhat.rate[j] - log.qd[j];
            log.r[j] + gain_scale * (gains.kp_off[j] * ep + gains.kd_off[j] * ed)
        })
        .collect();
    Ok(match settings.q_filter {
        Some(f) => zero_phase_lowpass(&raw, f.cutoff_hz, dt_s),
        None => raw,
    })
}
