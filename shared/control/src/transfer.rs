//! A per-joint model of the feedforward that carries over to new tasks (a project addition: the
//! paper's learned `r^k(t)` is tied to its trajectory and stiffness profile).
//!
//! Each joint, from its own data only, fits the load its spring balances as a function of its own
//! motion: along any trial the joint obeys (4), `-tau(q - r, d) = I q'' + beta q' + D(q, ...)`,
//! so every sample of a trial gives the torque `u = -tau(q - r, d)` the spring supplied (from the
//! measured `q`, the applied `r` and the known spring) against the joint's own motion. The model
//! is linear in physically meaningful features ([`FEATURES`]): inertia (`q''`), viscous damping
//! (`q'`), a constant load, gravity-like terms of the joint's own angle (`sin q`, `cos q`) and a
//! smoothed friction sign (`tanh(q' / 0.05 rad/s)`); it is fitted by ridge-regularised least
//! squares on normalised columns. For a new reference `qhat` and stiffness input `d`, the warm
//! start is `r^0 = qhat - x` with `tau(x, d) = -u(qhat, qhat', qhat'')`: the initial guess (11)
//! with the learned load in place of `I qhat'' + beta qhat' + Delta`. What the model cannot see is
//! the coupling between joints that depends on the others' motion (a chain's).

use crate::filter::zero_phase_lowpass;
use crate::ControlError;
use pliant_model::{SampledProfile, Spring};
use serde::{Deserialize, Serialize};

/// The features, in the order of [`JointFeedforwardModel::theta`].
pub const FEATURES: [&str; 6] = ["qdd", "qd", "one", "sin_q", "cos_q", "friction_sign"];

/// The velocity scale of the smoothed friction sign, rad/s.
const FRICTION_SCALE_RAD_PER_S: f64 = 0.05;

/// The fewest samples a fit takes (ten per feature).
pub const MIN_SAMPLES: usize = 10 * FEATURES.len();

/// The ridge weight on the normalised columns (relative to the samples' count).
const RIDGE: f64 = 1e-6;

fn features(q: f64, qd: f64, qdd: f64) -> [f64; 6] {
    [qdd, qd, 1.0, q.sin(), q.cos(), (qd / FRICTION_SCALE_RAD_PER_S).tanh()]
}

/// One joint's fitted model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointFeedforwardModel {
    /// Feature names, [`FEATURES`].
    pub features: Vec<String>,
    /// Coefficients: `u = sum theta_i feature_i`, N·m per feature unit.
    pub theta: Vec<f64>,
    /// Samples fitted.
    pub samples: usize,
    /// RMS of the fit's residual torque, N·m.
    pub residual_rms_nm: f64,
    /// What the fit was computed from, so that later trials can be added to it (absent in a
    /// version 1 file, which can warm-start but not grow).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub statistics: Option<TorqueSamples>,
}

/// One joint's samples, kept as the sufficient statistics of the least-squares fit: with
/// `phi` the features ([`FEATURES`]) of a sample and `u` its torque, `gram = sum phi phi^T`,
/// `moment = sum phi u`, `sum_u2 = sum u^2`, `count` the samples. Adding trials, or merging the
/// statistics of two sets, gives exactly the fit on all their samples together, without keeping
/// the samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueSamples {
    /// `sum phi phi^T`, row-major ([`FEATURES`] order).
    pub gram: [[f64; 6]; 6],
    /// `sum phi u`, N·m per feature unit.
    pub moment: [f64; 6],
    /// `sum u^2`, (N·m)^2.
    pub sum_u2: f64,
    /// Samples.
    pub count: usize,
}

impl Default for TorqueSamples {
    fn default() -> Self {
        Self { gram: [[0.0; 6]; 6], moment: [0.0; 6], sum_u2: 0.0, count: 0 }
    }
}

impl TorqueSamples {
    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    fn push(&mut self, phi: [f64; 6], u: f64) {
        for a in 0..6 {
            self.moment[a] += phi[a] * u;
            for b in 0..6 {
                self.gram[a][b] += phi[a] * phi[b];
            }
        }
        self.sum_u2 += u * u;
        self.count += 1;
    }

    /// Adds `other`'s samples to these.
    pub fn merge(&mut self, other: &TorqueSamples) {
        for a in 0..6 {
            self.moment[a] += other.moment[a];
            for b in 0..6 {
                self.gram[a][b] += other.gram[a][b];
            }
        }
        self.sum_u2 += other.sum_u2;
        self.count += other.count;
    }

    /// Checks statistics read from a file: finite, a symmetric Gram matrix with a non-negative
    /// diagonal.
    pub fn check(&self) -> Result<(), String> {
        let finite = self.gram.iter().flatten().chain(&self.moment).chain([&self.sum_u2]).all(|v| v.is_finite());
        if !finite {
            return Err("statistics must be finite".into());
        }
        for a in 0..6 {
            if self.gram[a][a] < 0.0 {
                return Err(format!("statistics: gram[{a}][{a}] is negative"));
            }
            for b in 0..a {
                let (x, y) = (self.gram[a][b], self.gram[b][a]);
                if (x - y).abs() > 1e-9 * (x.abs() + y.abs() + 1e-300) {
                    return Err(format!("statistics: gram is not symmetric at [{a}][{b}]"));
                }
            }
        }
        if self.sum_u2 < 0.0 {
            return Err("statistics: sum_u2 is negative".into());
        }
        // Two features whose sums are known from the count: the constant (sum 1 = count) and
        // sin^2 + cos^2 = 1.
        let n = self.count as f64;
        let tol = 1e-9 * n.max(1.0);
        if (self.gram[2][2] - n).abs() > tol || (self.gram[3][3] + self.gram[4][4] - n).abs() > tol {
            return Err(format!(
                "statistics: gram[2][2] and gram[3][3] + gram[4][4] must equal count {} (they are {} and {})",
                self.count,
                self.gram[2][2],
                self.gram[3][3] + self.gram[4][4]
            ));
        }
        Ok(())
    }

    /// The samples one trial of `len` samples at period `dt_s` gives ([`Self::add_trial`] leaves
    /// out its edges; a trial too short gives none).
    pub fn samples_of_trial(len: usize, dt_s: f64) -> usize {
        let trim = ((0.1 / dt_s) as usize).max(2);
        if len <= 2 * trim + 2 {
            0
        } else {
            len - 2 * trim
        }
    }

    /// Adds one trial of the joint: measured positions `q` (rad), applied motor references `r`
    /// (rad) and stiffness inputs `d` (rad) at period `dt_s`. The positions are zero-phase
    /// low-passed at `cutoff_hz` (encoder steps) before they are differentiated; the first and
    /// last `trim` samples are left out (the filter's and the differences' edges).
    pub fn add_trial<S: Spring + ?Sized>(
        &mut self,
        spring: &S,
        q: &[f64],
        r: &[f64],
        d: &[f64],
        dt_s: f64,
        cutoff_hz: f64,
    ) -> Result<(), ControlError> {
        let n = q.len();
        for (what, got) in [("r", r.len()), ("d", d.len())] {
            if got != n {
                return Err(ControlError::LengthMismatch { what, got, expected: n });
            }
        }
        if Self::samples_of_trial(n, dt_s) == 0 {
            return Ok(());
        }
        let trim = ((0.1 / dt_s) as usize).max(2);
        let qf = zero_phase_lowpass(q, cutoff_hz, dt_s);
        for j in trim..n - trim {
            let qd = (qf[j + 1] - qf[j - 1]) / (2.0 * dt_s);
            let qdd = (qf[j + 1] - 2.0 * qf[j] + qf[j - 1]) / (dt_s * dt_s);
            self.push(features(qf[j], qd, qdd), -spring.torque(qf[j] - r[j], d[j]));
        }
        Ok(())
    }

    /// Fits the model (see the module docs): ridge-regularised least squares on columns
    /// normalised by their RMS, from the statistics alone.
    pub fn fit(&self) -> Result<JointFeedforwardModel, ControlError> {
        let n = self.count;
        let p = FEATURES.len();
        if n < MIN_SAMPLES {
            return Err(ControlError::Transfer(format!("{n} samples: at least {MIN_SAMPLES} are needed to fit")));
        }
        self.check().map_err(ControlError::Transfer)?;
        // Each column's RMS (a column that is zero everywhere keeps scale 1).
        let scale: Vec<f64> = (0..p)
            .map(|c| {
                let rms = (self.gram[c][c] / n as f64).sqrt();
                if rms > 1e-12 {
                    rms
                } else {
                    1.0
                }
            })
            .collect();
        let mut ata = nalgebra::DMatrix::<f64>::from_fn(p, p, |a, b| self.gram[a][b] / (scale[a] * scale[b]));
        let atb = nalgebra::DVector::<f64>::from_fn(p, |a, _| self.moment[a] / scale[a]);
        for a in 0..p {
            ata[(a, a)] += RIDGE * n as f64;
        }
        let solved = ata
            .cholesky()
            .ok_or_else(|| ControlError::Transfer("the normal equations are not positive definite".into()))?
            .solve(&atb);
        let theta: Vec<f64> = (0..p).map(|c| solved[c] / scale[c]).collect();
        // sum (u - phi.theta)^2 = sum u^2 - 2 theta.moment + theta^T gram theta.
        let mut residual = self.sum_u2;
        for a in 0..p {
            residual -= 2.0 * theta[a] * self.moment[a];
            for b in 0..p {
                residual += theta[a] * self.gram[a][b] * theta[b];
            }
        }
        // Statistics near the edge of f64 (1e308) pass `check` yet overflow the solve: a fit
        // that is not finite is an error, never a model with `null` coefficients.
        if !(theta.iter().all(|t| t.is_finite()) && residual.is_finite()) {
            return Err(ControlError::Transfer(format!(
                "the fit is not finite (theta {theta:?}, residual {residual}): the statistics are out of range"
            )));
        }
        Ok(JointFeedforwardModel {
            features: FEATURES.iter().map(|s| s.to_string()).collect(),
            theta,
            samples: n,
            residual_rms_nm: (residual.max(0.0) / n as f64).sqrt(),
            statistics: Some(self.clone()),
        })
    }
}

impl JointFeedforwardModel {
    /// Checks the features against this build's ([`FEATURES`]) and the coefficients' count.
    pub fn check(&self) -> Result<(), String> {
        if self.features != FEATURES {
            return Err(format!("features {:?}, but this build fits {FEATURES:?}", self.features));
        }
        if self.theta.len() != FEATURES.len() || self.theta.iter().any(|t| !t.is_finite()) {
            return Err(format!("theta must hold {} finite numbers", FEATURES.len()));
        }
        if let Some(st) = &self.statistics {
            st.check()?;
            if st.count != self.samples {
                return Err(format!("statistics hold {} samples, the model says {}", st.count, self.samples));
            }
        }
        Ok(())
    }

    /// The load the spring must supply on `qhat` at sample `j`, N·m.
    pub fn load_nm(&self, qhat: &SampledProfile, j: usize) -> f64 {
        let f = features(qhat.value[j], qhat.rate[j], qhat.accel[j]);
        f.iter().zip(&self.theta).map(|(f, t)| f * t).sum()
    }

    /// The warm start `r^0` of joint `joint` on `qhat` with stiffness inputs `d` (see the module
    /// docs); a deflection beyond the spring's range is an error, as for (11).
    pub fn warm_start<S: Spring + ?Sized>(
        &self,
        joint: usize,
        spring: &S,
        qhat: &SampledProfile,
        d: &[f64],
        dt_s: f64,
    ) -> Result<Vec<f64>, ControlError> {
        crate::gains::motor_references_for(joint, spring, qhat, d, dt_s, |j| self.load_nm(qhat, j)).map(|(r0, _)| r0)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use approx::assert_relative_eq;
    use pliant_model::{Grid, Profile, SpringModel};

    /// A joint with inertia 0.01, damping 0.02, gravity 0.3 cos q, driven exactly: the fit
    /// recovers the coefficients, and the warm start on a new reference reproduces the torque.
    #[test]
    fn the_fit_recovers_a_joint_s_load_and_warm_starts_a_new_reference() {
        let spring = SpringModel::default();
        let dt = 1e-3;
        let grid = Grid::new(6.0, dt);
        let load = |q: f64, qd: f64, qdd: f64| 0.01 * qdd + 0.02 * qd + 0.3 * q.cos();
        let d: Vec<f64> = (0..grid.len).map(|j| 0.1 + 0.05 * (j as f64 * dt).sin()).collect();
        // Two training tasks: on one sinusoid the acceleration is proportional to the angle, and
        // inertia and gravity could not be told apart.
        let mut s = TorqueSamples::default();
        for (amplitude, omega) in [(0.4, 2.0), (0.25, 5.0)] {
            let train =
                Profile::Cosine { amplitude, omega_rad_per_s: omega, phase_rad: 0.0, offset: 0.2 }.sample(&grid);
            let r: Vec<f64> = (0..grid.len)
                .map(|j| {
                    let u = load(train.value[j], train.rate[j], train.accel[j]);
                    train.value[j] - spring.deflection_for_torque(-u, d[j]).unwrap()
                })
                .collect();
            s.add_trial(&spring, &train.value, &r, &d, dt, 20.0).unwrap();
        }
        let m = s.fit().unwrap();
        assert!(m.residual_rms_nm < 1e-4, "{m:?}");
        assert_relative_eq!(m.theta[0], 0.01, epsilon = 1e-3);
        assert_relative_eq!(m.theta[1], 0.02, epsilon = 2e-3);
        // A new reference, slower and elsewhere: the warm start balances the same load.
        let test = Profile::Cosine { amplitude: -0.3, omega_rad_per_s: 1.3, phase_rad: 0.5, offset: 0.1 }.sample(&grid);
        let dn = vec![0.2; grid.len];
        let r0 = m.warm_start(0, &spring, &test, &dn, dt).unwrap();
        for j in (0..grid.len).step_by(500) {
            let u = load(test.value[j], test.rate[j], test.accel[j]);
            assert_relative_eq!(-spring.torque(test.value[j] - r0[j], dn[j]), u, epsilon = 2e-3);
        }
        m.check().unwrap();
        let mut bad = m.clone();
        bad.features.pop();
        assert!(bad.check().is_err());
        // Statistics of 1e308 pass the file check but overflow the fit: an error, never a model
        // with non-finite coefficients (issue 31).
        let mut huge = s.clone();
        huge.moment[0] = 1e308;
        huge.sum_u2 = 1e308;
        huge.check().unwrap();
        let why = huge.fit().unwrap_err().to_string();
        assert!(why.contains("the fit is not finite"), "{why}");
    }

    /// Statistics merged from two sets fit exactly what one set holding both samples fits.
    #[test]
    fn merged_statistics_fit_as_the_union_of_their_samples() {
        let spring = SpringModel::default();
        let dt = 1e-3;
        let grid = Grid::new(3.0, dt);
        let d = vec![0.15; grid.len];
        let trial = |amplitude: f64, omega: f64| {
            let p = Profile::Cosine { amplitude, omega_rad_per_s: omega, phase_rad: 0.0, offset: 0.1 }.sample(&grid);
            let r: Vec<f64> =
                (0..grid.len).map(|j| p.value[j] - 0.05 * (p.value[j] * 7.0).sin() - 0.01 * p.rate[j]).collect();
            (p.value, r)
        };
        let (qa, ra) = trial(0.4, 2.0);
        let (qb, rb) = trial(0.2, 4.5);
        let mut both = TorqueSamples::default();
        both.add_trial(&spring, &qa, &ra, &d, dt, 10.0).unwrap();
        both.add_trial(&spring, &qb, &rb, &d, dt, 10.0).unwrap();
        let (mut a, mut b) = (TorqueSamples::default(), TorqueSamples::default());
        a.add_trial(&spring, &qa, &ra, &d, dt, 10.0).unwrap();
        b.add_trial(&spring, &qb, &rb, &d, dt, 10.0).unwrap();
        a.merge(&b);
        assert_eq!(a.len(), both.len());
        let (ma, mb) = (a.fit().unwrap(), both.fit().unwrap());
        for (x, y) in ma.theta.iter().zip(&mb.theta) {
            assert_relative_eq!(x, y, max_relative = 1e-9, epsilon = 1e-12);
        }
        assert_relative_eq!(ma.residual_rms_nm, mb.residual_rms_nm, max_relative = 1e-6);
        // The statistics survive a round trip through JSON, and a damaged Gram matrix is refused.
        let text = serde_json::to_string(&ma).unwrap();
        let back: JointFeedforwardModel = serde_json::from_str(&text).unwrap();
        assert_eq!(back, ma);
        back.check().unwrap();
        let mut bad = back.clone();
        bad.statistics.as_mut().unwrap().gram[0][1] += 1.0;
        assert!(bad.check().unwrap_err().contains("symmetric"));
        let mut bad = back.clone();
        bad.samples += 1;
        assert!(bad.check().unwrap_err().contains("samples"));
        // A count that does not match the constant feature's sum.
        let mut bad = back;
        let st = bad.statistics.as_mut().unwrap();
        st.count += 1;
        bad.samples += 1;
        assert!(bad.check().unwrap_err().contains("must equal count"));
        assert_eq!(TorqueSamples::samples_of_trial(qa.len(), dt), a.len() / 2);
    }

    #[test]
    fn too_few_samples_are_refused() {
        assert!(TorqueSamples::default().fit().is_err());
    }
}
