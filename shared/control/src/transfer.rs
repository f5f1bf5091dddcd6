//! A model of the feedforward that carries over to new tasks (a project addition: the paper's
//! learned `r^k(t)` is tied to its trajectory and stiffness profile).
//!
//! Each joint fits the load its spring balances: along any trial the joint obeys (4),
//! `-tau(q - r, d) = I q'' + beta q' + D(q, ...)`, so every sample of a trial gives the torque
//! `u = -tau(q - r, d)` the spring supplied (from the measured `q`, the applied `r` and the known
//! spring). The model is linear in physically meaningful features ([`Feature`]): the joint's own
//! inertia (`q''`), viscous damping (`q'`), a constant load, gravity-like terms of its own angle
//! (`sin q`, `cos q`) and a smoothed friction sign (`tanh(q' / 0.05 rad/s)`) ([`FEATURES`], the
//! [`Structure::Own`] model); the [`Structure::Coupled`] model adds every other joint's `q''`,
//! `q'`, `sin q` and `cos q` ([`COUPLING_FEATURES`]), so that a chain's coupling (joint `i`'s load
//! from joint `j`'s acceleration) is a coefficient of its own instead of being absorbed into the
//! joint's apparent inertia. Only the learner, which sees every joint, evaluates it: the agents
//! stay decentralised and run their own tables. It is fitted by ridge-regularised least squares on
//! normalised columns, from sufficient statistics ([`TorqueSamples`]).
//!
//! For a new reference `qhat` and stiffness input `d`, the warm start is `r^0 = qhat - x` with
//! `tau(x, d) = -u(qhat, qhat', qhat'')`: the initial guess (11) with the learned load in place of
//! `I qhat'' + beta qhat' + Delta`. How far the new task's features lie from the ones fitted is
//! its [`Extrapolation`] figure: the squared distance `n phi^T G^-1 phi` of each of its samples,
//! divided by the number of features (over the fitted samples themselves its mean is exactly 1).

use crate::filter::zero_phase_lowpass;
use crate::ControlError;
use pliant_model::{SampledProfile, Spring};
use serde::{Deserialize, Serialize};

/// The names of a joint's own features, in the order of [`Structure::Own`]'s coefficients (a
/// version 2 model's whole set).
pub const FEATURES: [&str; 6] = ["qdd", "qd", "one", "sin_q", "cos_q", "friction_sign"];

/// The features of another joint `j` in a [`Structure::Coupled`] model, named `qdd[j]`, `qd[j]`,
/// `sin_q[j]`, `cos_q[j]` (`j` 0-based).
pub const COUPLING_FEATURES: [&str; 4] = ["qdd", "qd", "sin_q", "cos_q"];

/// The velocity scale of the smoothed friction sign, rad/s.
const FRICTION_SCALE_RAD_PER_S: f64 = 0.05;

/// The fewest samples a fit takes per feature.
pub const MIN_SAMPLES_PER_FEATURE: usize = 10;

/// The fewest samples an [`Structure::Own`] fit takes (ten per feature).
pub const MIN_SAMPLES: usize = MIN_SAMPLES_PER_FEATURE * FEATURES.len();

/// The ridge weight on the normalised columns (relative to the samples' count).
const RIDGE: f64 = 1e-6;

/// One feature of a joint's model, with the joint whose motion it reads (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    /// `q_j''`, rad/s^2.
    Accel(usize),
    /// `q_j'`, rad/s.
    Rate(usize),
    /// 1 (a constant load).
    One,
    /// `sin q_j`.
    Sin(usize),
    /// `cos q_j`.
    Cos(usize),
    /// `tanh(q_j' / 0.05 rad/s)`, a smoothed friction sign.
    FrictionSign(usize),
}

impl Feature {
    /// The feature at sample `k` of `motion` (every joint's angle, rate and acceleration).
    pub fn value(self, motion: &[SampledProfile], k: usize) -> f64 {
        match self {
            Self::Accel(j) => motion[j].accel[k],
            Self::Rate(j) => motion[j].rate[k],
            Self::One => 1.0,
            Self::Sin(j) => motion[j].value[k].sin(),
            Self::Cos(j) => motion[j].value[k].cos(),
            Self::FrictionSign(j) => (motion[j].rate[k] / FRICTION_SCALE_RAD_PER_S).tanh(),
        }
    }

    /// The feature's name in the model of joint `own`: [`FEATURES`] for its own motion, `name[j]`
    /// for joint `j`'s.
    pub fn name(self, own: usize) -> String {
        let (base, j) = match self {
            Self::Accel(j) => ("qdd", j),
            Self::Rate(j) => ("qd", j),
            Self::One => return "one".into(),
            Self::Sin(j) => ("sin_q", j),
            Self::Cos(j) => ("cos_q", j),
            Self::FrictionSign(j) => ("friction_sign", j),
        };
        if j == own {
            base.into()
        } else {
            format!("{base}[{j}]")
        }
    }

    /// Reads a name written by [`Self::name`] for the model of joint `own` of a robot of `dof`
    /// joints.
    pub fn parse(name: &str, own: usize, dof: usize) -> Result<Self, String> {
        let (base, j) = match name.split_once('[') {
            None => (name, own),
            Some((base, rest)) => {
                let j = rest
                    .strip_suffix(']')
                    .and_then(|j| j.parse::<usize>().ok())
                    .filter(|j| *j < dof && *j != own)
                    .ok_or_else(|| {
                        format!("feature `{name}`: expected `{base}[j]` with j another joint of 0..{dof}")
                    })?;
                (base, j)
            }
        };
        Ok(match base {
            "qdd" => Self::Accel(j),
            "qd" => Self::Rate(j),
            "one" if j == own => Self::One,
            "sin_q" => Self::Sin(j),
            "cos_q" => Self::Cos(j),
            "friction_sign" if j == own => Self::FrictionSign(j),
            _ => return Err(format!("unknown feature `{name}`")),
        })
    }
}

/// Which motion a joint's model reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Structure {
    /// The joint's own motion only ([`FEATURES`]).
    #[default]
    Own,
    /// Its own motion and every other joint's ([`COUPLING_FEATURES`]).
    Coupled,
}

impl Structure {
    /// The features of joint `joint`'s model on a robot of `dof` joints.
    pub fn features(self, joint: usize, dof: usize) -> Vec<Feature> {
        let mut f = vec![
            Feature::Accel(joint),
            Feature::Rate(joint),
            Feature::One,
            Feature::Sin(joint),
            Feature::Cos(joint),
            Feature::FrictionSign(joint),
        ];
        if self == Self::Coupled {
            for j in (0..dof).filter(|j| *j != joint) {
                f.extend([Feature::Accel(j), Feature::Rate(j), Feature::Sin(j), Feature::Cos(j)]);
            }
        }
        f
    }

    /// The structure whose features these are, if any.
    pub fn of(features: &[Feature], joint: usize, dof: usize) -> Option<Self> {
        [Self::Own, Self::Coupled].into_iter().find(|s| s.features(joint, dof) == features)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Own => "own",
            Self::Coupled => "coupled",
        }
    }
}

/// One trial's measured motion of every joint, the positions zero-phase low-passed (encoder
/// steps) before they are differentiated by central differences; samples `start..end` are used
/// (the filter's and the differences' edges, 0.1 s at each end, are left out).
#[derive(Debug, Clone, PartialEq)]
pub struct MeasuredMotion {
    /// Per joint: filtered angle (rad), rate (rad/s), acceleration (rad/s^2).
    pub joints: Vec<SampledProfile>,
    pub start: usize,
    pub end: usize,
}

impl MeasuredMotion {
    /// The motion of measured positions `q` (one slice per joint, rad, equal lengths) at period
    /// `dt_s`, filtered at `cutoff_hz`; `None` for a trial too short to give any sample
    /// ([`TorqueSamples::samples_of_trial`]).
    pub fn new(q: &[&[f64]], dt_s: f64, cutoff_hz: f64) -> Result<Option<Self>, ControlError> {
        let n = q.first().map_or(0, |q| q.len());
        if let Some(bad) = q.iter().find(|q| q.len() != n) {
            return Err(ControlError::LengthMismatch { what: "q of a joint", got: bad.len(), expected: n });
        }
        if TorqueSamples::samples_of_trial(n, dt_s) == 0 {
            return Ok(None);
        }
        let trim = trim_of(dt_s);
        let joints = q
            .iter()
            .map(|q| {
                let qf = zero_phase_lowpass(q, cutoff_hz, dt_s);
                let mut rate = vec![0.0; n];
                let mut accel = vec![0.0; n];
                for j in 1..n - 1 {
                    rate[j] = (qf[j + 1] - qf[j - 1]) / (2.0 * dt_s);
                    accel[j] = (qf[j + 1] - 2.0 * qf[j] + qf[j - 1]) / (dt_s * dt_s);
                }
                SampledProfile { value: qf, rate, accel }
            })
            .collect();
        Ok(Some(Self { joints, start: trim, end: n - trim }))
    }

    /// The torque joint `joint`'s spring supplied at each used sample, `u = -tau(q - r, d)`, N·m,
    /// from the applied motor references `r` and stiffness inputs `d` (rad, one per sample).
    pub fn torque<S: Spring + ?Sized>(
        &self,
        joint: usize,
        spring: &S,
        r: &[f64],
        d: &[f64],
    ) -> Result<Vec<f64>, ControlError> {
        let q = &self.joints[joint].value;
        for (what, got) in [("r", r.len()), ("d", d.len())] {
            if got != q.len() {
                return Err(ControlError::LengthMismatch { what, got, expected: q.len() });
            }
        }
        Ok((self.start..self.end).map(|k| -spring.torque(q[k] - r[k], d[k])).collect())
    }
}

/// Samples left out at each end of a trial at period `dt_s`.
fn trim_of(dt_s: f64) -> usize {
    ((0.1 / dt_s) as usize).max(2)
}

/// One joint's samples, kept as the sufficient statistics of the least-squares fit: with
/// `phi` the features of a sample (the model's, in its order) and `u` its torque,
/// `gram = sum phi phi^T`, `moment = sum phi u`, `sum_u2 = sum u^2`, `count` the samples. Adding
/// trials, or merging the statistics of two sets, gives exactly the fit on all their samples
/// together, without keeping the samples. Older samples can be down-weighted ([`Self::forget`]):
/// the sums are then weighted sums and `weight` their total weight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueSamples {
    /// `sum phi phi^T`, one row per feature.
    pub gram: Vec<Vec<f64>>,
    /// `sum phi u`, N·m per feature unit.
    pub moment: Vec<f64>,
    /// `sum u^2`, (N·m)^2.
    pub sum_u2: f64,
    /// Samples.
    pub count: usize,
    /// The samples' total weight, once some were down-weighted ([`Self::forget`]); absent: each
    /// weighs 1 (the weight is `count`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight: Option<f64>,
}

impl TorqueSamples {
    /// No samples yet, of a model of `features` features.
    pub fn new(features: usize) -> Self {
        Self {
            gram: vec![vec![0.0; features]; features],
            moment: vec![0.0; features],
            sum_u2: 0.0,
            count: 0,
            weight: None,
        }
    }

    /// The samples' total weight: `count` unless some were down-weighted.
    pub fn total_weight(&self) -> f64 {
        self.weight.unwrap_or(self.count as f64)
    }

    /// Down-weights every sample so far by `factor` in (0, 1] (exponential forgetting: called
    /// before each run is added, a run `m` runs old weighs `factor^m`).
    pub fn forget(&mut self, factor: f64) {
        if factor == 1.0 {
            return;
        }
        self.gram.iter_mut().flatten().chain(&mut self.moment).for_each(|v| *v *= factor);
        self.sum_u2 *= factor;
        self.weight = Some(self.total_weight() * factor);
    }

    /// The number of features.
    pub fn features(&self) -> usize {
        self.moment.len()
    }

    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    fn push(&mut self, phi: &[f64], u: f64) {
        for (a, pa) in phi.iter().enumerate() {
            self.moment[a] += pa * u;
            for (b, pb) in phi.iter().enumerate() {
                self.gram[a][b] += pa * pb;
            }
        }
        self.sum_u2 += u * u;
        self.count += 1;
        if let Some(w) = &mut self.weight {
            *w += 1.0;
        }
    }

    /// Adds `other`'s samples to these (of the same features).
    pub fn merge(&mut self, other: &TorqueSamples) -> Result<(), ControlError> {
        if other.features() != self.features() {
            return Err(ControlError::Transfer(format!(
                "merging statistics of {} features into {}",
                other.features(),
                self.features()
            )));
        }
        for a in 0..self.features() {
            self.moment[a] += other.moment[a];
            for b in 0..self.features() {
                self.gram[a][b] += other.gram[a][b];
            }
        }
        self.sum_u2 += other.sum_u2;
        if self.weight.is_some() || other.weight.is_some() {
            self.weight = Some(self.total_weight() + other.total_weight());
        }
        self.count += other.count;
        Ok(())
    }

    /// Checks statistics read from a file against the model's `features` (of joint `own`):
    /// finite, a symmetric Gram matrix of their size with a non-negative diagonal, and the sums
    /// known from the total weight (the constant's, 1 per sample, and each joint's
    /// `sin^2 q + cos^2 q = 1`), a weight in (0, count].
    pub fn check(&self, features: &[Feature]) -> Result<(), String> {
        let p = features.len();
        if self.moment.len() != p || self.gram.len() != p || self.gram.iter().any(|row| row.len() != p) {
            return Err(format!("statistics: gram must be {p} x {p} and moment hold {p} numbers, one per feature"));
        }
        let finite = self.gram.iter().flatten().chain(&self.moment).chain([&self.sum_u2]).all(|v| v.is_finite());
        if !finite {
            return Err("statistics must be finite".into());
        }
        for a in 0..p {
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
        if let Some(w) = self.weight {
            if !(w.is_finite() && w > 0.0 && w <= self.count as f64 * (1.0 + 1e-12)) {
                return Err(format!("statistics: weight {w} must be in (0, count = {}]", self.count));
            }
        }
        let n = self.total_weight();
        let tol = 1e-9 * n.max(1.0);
        let at = |f: Feature| features.iter().position(|x| *x == f);
        if let Some(c) = at(Feature::One) {
            if (self.gram[c][c] - n).abs() > tol {
                return Err(format!(
                    "statistics: gram[{c}][{c}] (the constant's) must equal the samples' weight {n} (it is {})",
                    self.gram[c][c]
                ));
            }
        }
        for (a, f) in features.iter().enumerate() {
            if let Feature::Sin(j) = f {
                if let Some(b) = at(Feature::Cos(*j)) {
                    let sum = self.gram[a][a] + self.gram[b][b];
                    if (sum - n).abs() > tol {
                        return Err(format!(
                            "statistics: gram[{a}][{a}] + gram[{b}][{b}] (sin^2 + cos^2) must equal the samples' weight {n} (they are {sum})"
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    /// The samples one trial of `len` samples at period `dt_s` gives (0.1 s at each end are left
    /// out; a trial too short gives none).
    pub fn samples_of_trial(len: usize, dt_s: f64) -> usize {
        let trim = trim_of(dt_s);
        if len <= 2 * trim + 2 {
            0
        } else {
            len - 2 * trim
        }
    }

    /// Adds one trial of joint `joint` (its model's `features`): the measured `motion` of every
    /// joint, and the joint's applied motor references `r` and stiffness inputs `d` (rad).
    pub fn add_trial<S: Spring + ?Sized>(
        &mut self,
        features: &[Feature],
        motion: &MeasuredMotion,
        joint: usize,
        spring: &S,
        r: &[f64],
        d: &[f64],
    ) -> Result<(), ControlError> {
        if features.len() != self.features() {
            return Err(ControlError::Transfer(format!(
                "{} features, the statistics hold {}",
                features.len(),
                self.features()
            )));
        }
        let u = motion.torque(joint, spring, r, d)?;
        let mut phi = vec![0.0; features.len()];
        for (k, u) in (motion.start..motion.end).zip(u) {
            for (p, f) in phi.iter_mut().zip(features) {
                *p = f.value(&motion.joints, k);
            }
            self.push(&phi, u);
        }
        Ok(())
    }

    /// The normal equations on columns normalised by their RMS, ridge added, and the scales.
    fn normal_equations(&self) -> (nalgebra::DMatrix<f64>, Vec<f64>) {
        let n = self.total_weight();
        let p = self.features();
        // Each column's RMS (a column that is zero everywhere keeps scale 1).
        let scale: Vec<f64> = (0..p)
            .map(|c| {
                let rms = (self.gram[c][c] / n).sqrt();
                if rms > 1e-12 {
                    rms
                } else {
                    1.0
                }
            })
            .collect();
        let mut ata = nalgebra::DMatrix::<f64>::from_fn(p, p, |a, b| self.gram[a][b] / (scale[a] * scale[b]));
        for a in 0..p {
            ata[(a, a)] += RIDGE * n;
        }
        (ata, scale)
    }

    /// Fits the model of joint `joint` on its `features` (see the module docs): ridge-regularised
    /// least squares on columns normalised by their RMS, from the statistics alone.
    pub fn fit(&self, features: &[Feature], joint: usize) -> Result<JointFeedforwardModel, ControlError> {
        let n = self.count;
        let p = features.len();
        let needed = MIN_SAMPLES_PER_FEATURE * p;
        if n < needed {
            return Err(ControlError::Transfer(format!("{n} samples: at least {needed} are needed to fit")));
        }
        self.check(features).map_err(ControlError::Transfer)?;
        let (ata, scale) = self.normal_equations();
        let atb = nalgebra::DVector::<f64>::from_fn(p, |a, _| self.moment[a] / scale[a]);
        let solved = ata
            .cholesky()
            .ok_or_else(|| ControlError::Transfer("the normal equations are not positive definite".into()))?
            .solve(&atb);
        let theta: Vec<f64> = (0..p).map(|c| solved[c] / scale[c]).collect();
        let residual = self.residual_sum(&theta);
        // Statistics near the edge of f64 (1e308) pass `check` yet overflow the solve: a fit
        // that is not finite is an error, never a model with `null` coefficients.
        if !(theta.iter().all(|t| t.is_finite()) && residual.is_finite()) {
            return Err(ControlError::Transfer(format!(
                "the fit is not finite (theta {theta:?}, residual {residual}): the statistics are out of range"
            )));
        }
        Ok(JointFeedforwardModel {
            features: features.iter().map(|f| f.name(joint)).collect(),
            theta,
            samples: n,
            residual_rms_nm: (residual.max(0.0) / self.total_weight()).sqrt(),
            statistics: Some(self.clone()),
        })
    }

    /// The RMS residual torque of coefficients `theta` (of these statistics' features) on these
    /// samples, N·m: how well a model fitted elsewhere explains them.
    pub fn residual_rms(&self, theta: &[f64]) -> f64 {
        (self.residual_sum(theta).max(0.0) / self.total_weight()).sqrt()
    }

    /// `sum (u - phi.theta)^2 = sum u^2 - 2 theta.moment + theta^T gram theta`.
    fn residual_sum(&self, theta: &[f64]) -> f64 {
        let mut residual = self.sum_u2;
        for a in 0..theta.len() {
            residual -= 2.0 * theta[a] * self.moment[a];
            for b in 0..theta.len() {
                residual += theta[a] * self.gram[a][b] * theta[b];
            }
        }
        residual
    }

    /// The squared distance from these samples of feature vectors, per feature
    /// ([`Extrapolation`]).
    pub fn distance(&self) -> Result<FeatureDistance, ControlError> {
        if self.count == 0 {
            return Err(ControlError::Transfer("no samples to measure a distance from".into()));
        }
        let (ata, scale) = self.normal_equations();
        let inverse = ata
            .cholesky()
            .ok_or_else(|| ControlError::Transfer("the normal equations are not positive definite".into()))?
            .inverse();
        Ok(FeatureDistance { inverse, scale, count: self.total_weight() })
    }
}

/// The distance of a feature vector `phi` from fitted samples: `n phi^T G^-1 phi / p` (`G` their
/// Gram matrix, ridge included, `n` their count, `p` the features). Over the fitted samples
/// themselves its mean is exactly 1 (`sum_k phi_k^T G^-1 phi_k = trace(I) = p`), so at most a
/// fraction `1/t` of them lie at `t` or beyond (Markov's inequality): a figure of 10 is where at
/// most one sample in ten of the training was.
#[derive(Debug, Clone)]
pub struct FeatureDistance {
    inverse: nalgebra::DMatrix<f64>,
    scale: Vec<f64>,
    count: f64,
}

impl FeatureDistance {
    pub fn of(&self, phi: &[f64]) -> f64 {
        let p = self.scale.len();
        let x = nalgebra::DVector::<f64>::from_fn(p, |a, _| phi[a] / self.scale[a]);
        self.count * (x.transpose() * &self.inverse * &x)[(0, 0)] / p as f64
    }
}

/// How far a task's motion lies from what a joint's model was fitted on (see
/// [`FeatureDistance`]): the 95th percentile and the largest of its samples' figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Extrapolation {
    /// The 95th percentile of the task's per-sample distances (1: as typical a sample as the
    /// training's).
    pub figure: f64,
    /// The largest.
    pub max: f64,
}

/// One joint's fitted model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointFeedforwardModel {
    /// Feature names ([`Feature::name`]: [`FEATURES`], then, in a coupled model, the other
    /// joints' `qdd[j]`, `qd[j]`, `sin_q[j]`, `cos_q[j]`).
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

/// How close stored coefficients must be to the ones the stored statistics give: relative to
/// the larger (normalised), so that a file whose statistics were edited is refused.
const REFIT_TOLERANCE: f64 = 1e-6;

impl JointFeedforwardModel {
    /// The model's features, read from their names, for joint `joint` of a robot of `dof` joints.
    pub fn parsed_features(&self, joint: usize, dof: usize) -> Result<Vec<Feature>, String> {
        self.features.iter().map(|f| Feature::parse(f, joint, dof)).collect()
    }

    /// The model's structure (own or coupled), from its features.
    pub fn structure(&self, joint: usize, dof: usize) -> Option<Structure> {
        self.parsed_features(joint, dof).ok().and_then(|f| Structure::of(&f, joint, dof))
    }

    /// Checks the model of joint `joint` of a robot of `dof` joints: its features one of the
    /// [`Structure`]s, a finite coefficient per feature, its statistics consistent, and the
    /// coefficients the ones its statistics give (a refit agrees to [`REFIT_TOLERANCE`]: edited
    /// statistics that are still valid numbers would otherwise poison the next fit).
    pub fn check(&self, joint: usize, dof: usize) -> Result<(), String> {
        let features = self.parsed_features(joint, dof)?;
        if Structure::of(&features, joint, dof).is_none() {
            return Err(format!(
                "features {:?}: this build fits {:?} (own) or those and every other joint's {COUPLING_FEATURES:?} (coupled)",
                self.features, FEATURES
            ));
        }
        if self.theta.len() != features.len() || self.theta.iter().any(|t| !t.is_finite()) {
            return Err(format!("theta must hold {} finite numbers, one per feature", features.len()));
        }
        if !(self.residual_rms_nm.is_finite() && self.residual_rms_nm >= 0.0) {
            return Err("residual_rms_nm must be a finite number >= 0".into());
        }
        if let Some(st) = &self.statistics {
            st.check(&features)?;
            if st.count != self.samples {
                return Err(format!("statistics hold {} samples, the model says {}", st.count, self.samples));
            }
            let refit = st.fit(&features, joint).map_err(|e| format!("statistics: {e}"))?;
            for (a, (stored, again)) in self.theta.iter().zip(&refit.theta).enumerate() {
                // Compared on the normalised column (coefficient times the column's RMS), against
                // the torque's RMS: what the difference does to the predicted load.
                let col = (st.gram[a][a] / st.total_weight()).sqrt();
                let u_rms = (st.sum_u2 / st.total_weight()).sqrt().max(1e-300);
                if ((stored - again) * col).abs() > REFIT_TOLERANCE * u_rms.max((stored * col).abs()) {
                    return Err(format!(
                        "theta[{a}] ({}) is {stored:e}, but its statistics give {again:e}: the file was edited or damaged",
                        self.features[a]
                    ));
                }
            }
        }
        Ok(())
    }

    /// The load the spring must supply along `motion` (every joint's planned angle, rate and
    /// acceleration), N·m per sample: the model of joint `joint`.
    pub fn loads(&self, joint: usize, motion: &[SampledProfile]) -> Result<Vec<f64>, ControlError> {
        let features = self.parsed_features(joint, motion.len()).map_err(ControlError::Transfer)?;
        let n = motion[joint].len();
        Ok((0..n).map(|k| features.iter().zip(&self.theta).map(|(f, t)| f.value(motion, k) * t).sum()).collect())
    }

    /// The model's loads along a measured trial's used samples (`motion.start..motion.end`), N·m.
    pub fn measured_loads(&self, joint: usize, motion: &MeasuredMotion) -> Result<Vec<f64>, ControlError> {
        let all = self.loads(joint, &motion.joints)?;
        Ok(all[motion.start..motion.end].to_vec())
    }

    /// How far `motion` (every joint's planned motion) lies from what the model was fitted on;
    /// `None` for a model without statistics (a version 1 file).
    pub fn extrapolation(
        &self,
        joint: usize,
        motion: &[SampledProfile],
    ) -> Result<Option<Extrapolation>, ControlError> {
        let Some(st) = &self.statistics else { return Ok(None) };
        let features = self.parsed_features(joint, motion.len()).map_err(ControlError::Transfer)?;
        let distance = st.distance()?;
        let mut phi = vec![0.0; features.len()];
        let mut figures: Vec<f64> = (0..motion[joint].len())
            .map(|k| {
                for (p, f) in phi.iter_mut().zip(&features) {
                    *p = f.value(motion, k);
                }
                distance.of(&phi)
            })
            .collect();
        if figures.is_empty() {
            return Ok(None);
        }
        figures.sort_by(f64::total_cmp);
        let at = ((figures.len() - 1) as f64 * 0.95).round() as usize;
        Ok(Some(Extrapolation { figure: figures[at], max: figures[figures.len() - 1] }))
    }

    /// The warm start `r^0` of joint `joint` on `motion` (every joint's planned motion) with its
    /// stiffness inputs `d` (see the module docs); a deflection beyond the spring's range is an
    /// error, as for (11).
    pub fn warm_start<S: Spring + ?Sized>(
        &self,
        joint: usize,
        spring: &S,
        motion: &[SampledProfile],
        d: &[f64],
        dt_s: f64,
    ) -> Result<Vec<f64>, ControlError> {
        let loads = self.loads(joint, motion)?;
        crate::gains::motor_references_for(joint, spring, &motion[joint], d, dt_s, |k| loads[k]).map(|(r0, _)| r0)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use approx::assert_relative_eq;
    use pliant_model::{Grid, Profile, SpringModel};

    /// The motor references that make a spring supply `u(k)` along `q` with stiffness inputs `d`.
    fn driven(spring: &SpringModel, q: &[f64], d: &[f64], u: impl Fn(usize) -> f64) -> Vec<f64> {
        (0..q.len()).map(|k| q[k] - spring.deflection_for_torque(-u(k), d[k]).unwrap()).collect()
    }

    fn own() -> Vec<Feature> {
        Structure::Own.features(0, 1)
    }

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
        let mut s = TorqueSamples::new(6);
        for (amplitude, omega) in [(0.4, 2.0), (0.25, 5.0)] {
            let train =
                Profile::Cosine { amplitude, omega_rad_per_s: omega, phase_rad: 0.0, offset: 0.2 }.sample(&grid);
            let r = driven(&spring, &train.value, &d, |k| load(train.value[k], train.rate[k], train.accel[k]));
            let motion = MeasuredMotion::new(&[&train.value], dt, 20.0).unwrap().unwrap();
            s.add_trial(&own(), &motion, 0, &spring, &r, &d).unwrap();
        }
        let m = s.fit(&own(), 0).unwrap();
        assert_eq!(m.features, FEATURES);
        assert!(m.residual_rms_nm < 1e-4, "{m:?}");
        assert_relative_eq!(s.residual_rms(&m.theta), m.residual_rms_nm, max_relative = 1e-9);
        assert_relative_eq!(m.theta[0], 0.01, epsilon = 1e-3);
        assert_relative_eq!(m.theta[1], 0.02, epsilon = 2e-3);
        // A new reference, slower and elsewhere: the warm start balances the same load.
        let test = Profile::Cosine { amplitude: -0.3, omega_rad_per_s: 1.3, phase_rad: 0.5, offset: 0.1 }.sample(&grid);
        let dn = vec![0.2; grid.len];
        let r0 = m.warm_start(0, &spring, std::slice::from_ref(&test), &dn, dt).unwrap();
        for j in (0..grid.len).step_by(500) {
            let u = load(test.value[j], test.rate[j], test.accel[j]);
            assert_relative_eq!(-spring.torque(test.value[j] - r0[j], dn[j]), u, epsilon = 2e-3);
        }
        m.check(0, 1).unwrap();
        let mut bad = m.clone();
        bad.features.pop();
        assert!(bad.check(0, 1).is_err());
        // Statistics of 1e308 pass the file check but overflow the fit: an error, never a model
        // with non-finite coefficients.
        let mut huge = s.clone();
        huge.moment[0] = 1e308;
        huge.sum_u2 = 1e308;
        huge.check(&own()).unwrap();
        let why = huge.fit(&own(), 0).unwrap_err().to_string();
        assert!(why.contains("the fit is not finite"), "{why}");
    }

    /// Statistics merged from two sets fit exactly what one set holding both samples fits; a
    /// file's statistics that are damaged, or edited into other valid numbers, are refused.
    #[test]
    fn merged_statistics_fit_as_the_union_of_their_samples_and_edits_are_refused() {
        let spring = SpringModel::default();
        let dt = 1e-3;
        let grid = Grid::new(3.0, dt);
        let d = vec![0.15; grid.len];
        let trial = |amplitude: f64, omega: f64| {
            let p = Profile::Cosine { amplitude, omega_rad_per_s: omega, phase_rad: 0.0, offset: 0.1 }.sample(&grid);
            let r: Vec<f64> =
                (0..grid.len).map(|j| p.value[j] - 0.05 * (p.value[j] * 7.0).sin() - 0.01 * p.rate[j]).collect();
            (MeasuredMotion::new(&[&p.value], dt, 10.0).unwrap().unwrap(), r)
        };
        let (ma_, ra) = trial(0.4, 2.0);
        let (mb_, rb) = trial(0.2, 4.5);
        let mut both = TorqueSamples::new(6);
        both.add_trial(&own(), &ma_, 0, &spring, &ra, &d).unwrap();
        both.add_trial(&own(), &mb_, 0, &spring, &rb, &d).unwrap();
        let (mut a, mut b) = (TorqueSamples::new(6), TorqueSamples::new(6));
        a.add_trial(&own(), &ma_, 0, &spring, &ra, &d).unwrap();
        b.add_trial(&own(), &mb_, 0, &spring, &rb, &d).unwrap();
        a.merge(&b).unwrap();
        assert!(a.merge(&TorqueSamples::new(5)).is_err());
        assert_eq!(a.len(), both.len());
        let (ma, mb) = (a.fit(&own(), 0).unwrap(), both.fit(&own(), 0).unwrap());
        for (x, y) in ma.theta.iter().zip(&mb.theta) {
            assert_relative_eq!(x, y, max_relative = 1e-9, epsilon = 1e-12);
        }
        assert_relative_eq!(ma.residual_rms_nm, mb.residual_rms_nm, max_relative = 1e-6);
        // The statistics survive a round trip through JSON, and a damaged Gram matrix is refused.
        let text = serde_json::to_string(&ma).unwrap();
        let back: JointFeedforwardModel = serde_json::from_str(&text).unwrap();
        assert_eq!(back, ma);
        back.check(0, 1).unwrap();
        let mut bad = back.clone();
        bad.statistics.as_mut().unwrap().gram[0][1] += 1.0;
        assert!(bad.check(0, 1).unwrap_err().contains("symmetric"));
        let mut bad = back.clone();
        bad.samples += 1;
        assert!(bad.check(0, 1).unwrap_err().contains("samples"));
        // A count that does not match the constant feature's sum.
        let mut bad = back.clone();
        let st = bad.statistics.as_mut().unwrap();
        st.count += 1;
        bad.samples += 1;
        assert!(bad.check(0, 1).unwrap_err().contains("must equal the samples' weight"));
        // A moment tripled: every number still valid, but the coefficients are not the fit of
        // the statistics any more (the next run's refit would be poisoned).
        let mut bad = back.clone();
        bad.statistics.as_mut().unwrap().moment.iter_mut().for_each(|m| *m *= 3.0);
        let why = bad.check(0, 1).unwrap_err();
        assert!(why.contains("but its statistics give") && why.contains("edited"), "{why}");
        // A coefficient edited alone, likewise.
        let mut bad = back;
        bad.theta[1] *= 1.01;
        assert!(bad.check(0, 1).unwrap_err().contains("theta[1] (qd)"));
        assert_eq!(TorqueSamples::samples_of_trial(grid.len, dt), a.len() / 2);
    }

    /// Forgetting: statistics down-weighted by `f` before a run is added fit what the runs' samples
    /// fit with those weights, and the weight is checked.
    #[test]
    fn forgotten_runs_weigh_less_and_the_weight_is_checked() {
        let spring = SpringModel::default();
        let dt = 1e-3;
        let grid = Grid::new(3.0, dt);
        let d = vec![0.15; grid.len];
        // Two frequencies, so that the acceleration is not proportional to the angle.
        let p = SampledProfile::from_fn(&grid, |t| pliant_model::ProfilePoint {
            value: 0.2 * (2.5 * t).cos() + 0.1 * (6.0 * t).cos(),
            rate: -0.5 * (2.5 * t).sin() - 0.6 * (6.0 * t).sin(),
            accel: -1.25 * (2.5 * t).cos() - 3.6 * (6.0 * t).cos(),
        });
        let motion = MeasuredMotion::new(&[&p.value], dt, 10.0).unwrap().unwrap();
        // An old run with inertia 0.02, a new one with 0.01 (the springs aged).
        let run = |inertia: f64| driven(&spring, &p.value, &d, |k| inertia * p.accel[k] + 0.01 * p.rate[k]);
        let (old, new) = (run(0.02), run(0.01));
        let fitted = |factor: f64| {
            let mut s = TorqueSamples::new(6);
            s.add_trial(&own(), &motion, 0, &spring, &old, &d).unwrap();
            s.forget(factor);
            s.add_trial(&own(), &motion, 0, &spring, &new, &d).unwrap();
            s
        };
        let kept = fitted(1.0);
        assert_eq!(kept.weight, None, "no forgetting, no weight");
        let inertia = |s: &TorqueSamples| s.fit(&own(), 0).unwrap().theta[0];
        // Equal weights: the mean of the two; the old run at weight 0.25: 0.2 of the way.
        assert_relative_eq!(inertia(&kept), 0.015, max_relative = 0.02);
        let forgot = fitted(0.25);
        assert_relative_eq!(
            forgot.total_weight(),
            1.25 * motion.joints[0].len() as f64 - 1.25 * 2.0 * 100.0,
            max_relative = 1e-9
        );
        assert_relative_eq!(inertia(&forgot), 0.01 + 0.01 * 0.25 / 1.25, max_relative = 0.02);
        let m = forgot.fit(&own(), 0).unwrap();
        m.check(0, 1).unwrap();
        let back: JointFeedforwardModel = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
        let mut bad = m;
        bad.statistics.as_mut().unwrap().weight = Some(2.0 * bad.samples as f64);
        assert!(bad.check(0, 1).unwrap_err().contains("weight"));
    }

    #[test]
    fn too_few_samples_are_refused() {
        assert!(TorqueSamples::new(6).fit(&own(), 0).is_err());
    }

    #[test]
    fn feature_names_read_back_and_strangers_are_refused() {
        for s in [Structure::Own, Structure::Coupled] {
            let f = s.features(1, 3);
            let names: Vec<String> = f.iter().map(|f| f.name(1)).collect();
            let back: Vec<Feature> = names.iter().map(|n| Feature::parse(n, 1, 3).unwrap()).collect();
            assert_eq!(back, f);
            assert_eq!(Structure::of(&back, 1, 3), Some(s));
        }
        assert_eq!(Structure::Coupled.features(1, 3).len(), 14);
        assert_eq!(Structure::Coupled.features(0, 3)[6..8], [Feature::Accel(1), Feature::Rate(1)]);
        assert_eq!(Feature::Accel(2).name(0), "qdd[2]");
        for bad in ["qdd[1]", "qdd[3]", "one[2]", "friction_sign[0]", "q", "qdd[x]"] {
            assert!(Feature::parse(bad, 1, 3).is_err(), "{bad}");
        }
    }

    /// Two joints whose loads are coupled (joint 0 carries 0.004 kg m^2 times joint 1's
    /// acceleration): trained on tasks where the joints move together in two different ways,
    /// the coupled model recovers both inertias where the joint's own model absorbs the coupling
    /// into a wrong one, and it predicts a task where joint 1 moves alone. The extrapolation
    /// figure is near 1 on a training task, and far above 1 on the task where joint 1 moves
    /// alone for the own model's blind spot... and on a pose far from the training's.
    #[test]
    fn a_coupled_model_separates_the_coupling_and_the_distance_sees_new_motion() {
        let spring = SpringModel::default();
        let dt = 1e-3;
        let grid = Grid::new(6.0, dt);
        let d = vec![0.2; grid.len];
        let loads = |m: &[SampledProfile], k: usize| {
            [
                0.01 * m[0].accel[k] + 0.004 * m[1].accel[k] + 0.02 * m[0].rate[k] + 0.2 * m[0].value[k].cos(),
                0.006 * m[1].accel[k] + 0.004 * m[0].accel[k] + 0.01 * m[1].rate[k],
            ]
        };
        let cos = |a: f64, w: f64, ph: f64, off: f64| {
            Profile::Cosine { amplitude: a, omega_rad_per_s: w, phase_rad: ph, offset: off }.sample(&grid)
        };
        let tasks = [
            vec![cos(0.3, 2.0, 0.0, 0.0), cos(0.3, 2.0, 0.0, 0.1)],
            vec![cos(0.25, 3.0, 0.4, 0.1), cos(-0.2, 3.0, 0.4, 0.0)],
            vec![cos(0.2, 1.5, 0.0, -0.1), cos(0.15, 4.0, 1.0, 0.0)],
        ];
        let structures = [Structure::Own, Structure::Coupled];
        let mut stats: Vec<Vec<TorqueSamples>> =
            structures.iter().map(|s| (0..2).map(|i| TorqueSamples::new(s.features(i, 2).len())).collect()).collect();
        for task in &tasks {
            let q: Vec<&[f64]> = task.iter().map(|p| p.value.as_slice()).collect();
            let motion = MeasuredMotion::new(&q, dt, 20.0).unwrap().unwrap();
            for i in 0..2 {
                let r = driven(&spring, &task[i].value, &d, |k| loads(task, k)[i]);
                for (s, st) in structures.iter().zip(&mut stats) {
                    st[i].add_trial(&s.features(i, 2), &motion, i, &spring, &r, &d).unwrap();
                }
            }
        }
        let fit = |s: usize, i: usize| stats[s][i].fit(&structures[s].features(i, 2), i).unwrap();
        let coupled = [fit(1, 0), fit(1, 1)];
        assert_relative_eq!(coupled[0].theta[0], 0.01, max_relative = 0.05);
        assert_relative_eq!(coupled[0].theta[6], 0.004, max_relative = 0.05);
        assert_relative_eq!(coupled[1].theta[0], 0.006, max_relative = 0.05);
        assert!(coupled[1].residual_rms_nm < 0.1 * fit(0, 1).residual_rms_nm, "{coupled:?}");
        coupled[1].check(1, 2).unwrap();
        assert!(coupled[1].check(1, 3).is_err(), "a coupled model of 2 joints is not one of 3");
        // Joint 1 alone: the coupled model predicts its load; the own model, fitted where the
        // joints moved together, cannot.
        let alone = vec![cos(0.0, 1.0, 0.0, 0.05), cos(0.25, 2.5, 0.0, 0.0)];
        let truth: Vec<f64> = (0..grid.len).map(|k| loads(&alone, k)[1]).collect();
        let err = |m: &JointFeedforwardModel| {
            let u = m.loads(1, &alone).unwrap();
            (u.iter().zip(&truth).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / grid.len as f64).sqrt()
        };
        assert!(err(&coupled[1]) < 0.2 * err(&fit(0, 1)), "{} vs {}", err(&coupled[1]), err(&fit(0, 1)));
        // The distance: about 1 on a training task, far beyond on a far pose.
        let x = coupled[0].extrapolation(0, &tasks[0]).unwrap().unwrap();
        assert!(x.figure > 0.5 && x.figure < 4.0, "{x:?}");
        let far = vec![cos(0.05, 2.0, 0.0, 1.3), cos(0.05, 2.0, 0.0, 0.0)];
        let y = fit(0, 0).extrapolation(0, &far).unwrap().unwrap();
        assert!(y.figure > 30.0, "{y:?}");
        assert!(y.max >= y.figure);
        let v1 = JointFeedforwardModel { statistics: None, ..fit(0, 0) };
        assert_eq!(v1.extrapolation(0, &far).unwrap(), None);
    }
}
