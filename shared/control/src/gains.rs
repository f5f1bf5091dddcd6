//! Gain design for one joint along its reference :
//!
//! 1. initial guess (11): `-tau(qhat - r^0, d) = I qhat'' + beta qhat' + Delta`, solved for `r^0`;
//! 2. linearisation (15): `sigma(t) = sigma(qhat - r^0, d)`;
//! 3. online gains (18)-(19): `K_on = B^T S / R = (sigma / (I R)) [S21, S22]`;
//! 4. offline gains (22)-(23): `K_doff = (1 + eps) I / sigma`, `K_poff = |K_pon| / |K_don| K_doff`;
//! 5. the checks (16) `|1 / (1 + K_on B)| < 1` and (21) `|1 - K_off B| < 1`, and Lemma 1's bound
//!    on the change of closed-loop stiffness, in the two forms of [`Delta`] (N·m/rad).

use crate::riccati::{self, Coefficients, Weights};
use crate::{ControlError, JointModel};
use pliant_model::{SampledProfile, Spring};
use serde::{Deserialize, Serialize};

/// Design settings shared by all joints of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GainSettings {
    /// `Q = diag(q[0], q[1])` of (19); the paper uses `diag(1, 0.01)`.
    pub q: [f64; 2],
    /// `R > 0` of (19): larger means lower gains, a softer robot.
    pub r: f64,
    /// `eps` of (22); the paper uses 0.9.
    pub eps: f64,
}

impl Default for GainSettings {
    fn default() -> Self {
        Self { q: [1.0, 0.01], r: 1.0, eps: 0.9 }
    }
}

impl GainSettings {
    /// Checks `Q > 0`, `R > 0` and `0 < eps < 1` (the paper's range for (22)).
    pub fn validate(&self) -> Result<(), ControlError> {
        for (field, value) in [("q[0]", self.q[0]), ("q[1]", self.q[1]), ("r", self.r)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ControlError::InvalidSetting { field, value, expected: "a finite value > 0" });
            }
        }
        if !(self.eps > 0.0 && self.eps < 1.0) {
            return Err(ControlError::InvalidSetting { field: "eps", value: self.eps, expected: "0 < eps < 1" });
        }
        Ok(())
    }
}

/// The convergence conditions, evaluated over the whole trial (worst case over t).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ConvergenceChecks {
    /// `max_t |1 / (1 + K_on B)|`, condition (16) asks `< 1`.
    pub online_max: f64,
    /// `max_t |1 - K_off B|`, condition (21) asks `< 1`.
    pub offline_max: f64,
}

impl ConvergenceChecks {
    /// Both conditions hold at every sample.
    pub fn hold(&self) -> bool {
        self.online_max < 1.0 && self.offline_max < 1.0
    }
}

/// Which stiffness Lemma 1's bound (9)-(10) `delta = max_t sigma |K_pon(t)|` is taken with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeltaDefinition {
    /// As the paper reports it: the actuator's stiffness at zero deflection for the trial's
    /// `d(t)`, `max_t sigma(0, d(t)) |K_pon(t)|`. Equal for every load at the same `d`.
    Unloaded,
    /// The worst case along the trajectory, with the stiffness of the deflection the
    /// feedforward holds: `max_t sigma(qhat(t) - r^0(t), d(t)) |K_pon(t)|` (>= `Unloaded`, as
    /// the qbmove stiffens with deflection). The default for a delta budget: it bounds the
    /// stiffness change at every point of the trial.
    #[default]
    LoadedMax,
}

impl DeltaDefinition {
    /// The name used in configs and summaries.
    pub fn name(self) -> &'static str {
        match self {
            Self::Unloaded => "unloaded",
            Self::LoadedMax => "loaded_max",
        }
    }
}

/// Lemma 1's bound on the closed-loop stiffness change, N·m/rad, in both definitions.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Delta {
    /// [`DeltaDefinition::Unloaded`].
    pub unloaded_nm_per_rad: f64,
    /// [`DeltaDefinition::LoadedMax`].
    pub loaded_max_nm_per_rad: f64,
}

impl Delta {
    /// The value of `definition`.
    pub fn get(&self, definition: DeltaDefinition) -> f64 {
        match definition {
            DeltaDefinition::Unloaded => self.unloaded_nm_per_rad,
            DeltaDefinition::LoadedMax => self.loaded_max_nm_per_rad,
        }
    }

    /// The larger of two bounds, per definition (joints of one robot: `max_i`).
    pub fn max(self, other: Delta) -> Delta {
        Delta {
            unloaded_nm_per_rad: self.unloaded_nm_per_rad.max(other.unloaded_nm_per_rad),
            loaded_max_nm_per_rad: self.loaded_max_nm_per_rad.max(other.loaded_max_nm_per_rad),
        }
    }

    /// Both definitions for a proportional gain `kp(t)` (rad/rad) on a joint of stiffness
    /// `sigma_loaded(t)` (N·m/rad at the held deflection) and `sigma_unloaded(t)` (at zero).
    pub fn along(kp: &[f64], sigma_loaded: &[f64], sigma_unloaded: &[f64]) -> Delta {
        let mut delta = Delta::default();
        for j in 0..kp.len() {
            let k = kp[j].abs();
            delta.loaded_max_nm_per_rad = delta.loaded_max_nm_per_rad.max(sigma_loaded[j] * k);
            delta.unloaded_nm_per_rad = delta.unloaded_nm_per_rad.max(sigma_unloaded[j] * k);
        }
        delta
    }
}

/// One joint's designed controller, sampled on the control grid.
#[derive(Debug, Clone, PartialEq)]
pub struct JointGains {
    /// Initial feedforward `r^0` (11), rad.
    pub r0: Vec<f64>,
    /// Linearised stiffness `sigma(qhat - r^0, d)`, N·m/rad.
    pub sigma: Vec<f64>,
    /// The stiffness at zero deflection, `sigma(0, d)`, N·m/rad.
    pub sigma_unloaded: Vec<f64>,
    /// Online gains (18): position (rad/rad) and velocity (rad·s/rad) parts.
    pub kp_on: Vec<f64>,
    pub kd_on: Vec<f64>,
    /// Offline gains (22)-(23).
    pub kp_off: Vec<f64>,
    pub kd_off: Vec<f64>,
    /// Conditions (16) and (21).
    pub checks: ConvergenceChecks,
    /// Lemma 1's bound, both definitions.
    pub delta: Delta,
}

impl JointGains {
    /// An open-loop controller over `len` samples: no feedback (`K_on = 0`, so the command is
    /// the table itself) and no learning gains. Identification trials run with it.
    pub fn open_loop(len: usize) -> Self {
        let zeros = vec![0.0; len];
        Self {
            r0: zeros.clone(),
            sigma: zeros.clone(),
            sigma_unloaded: zeros.clone(),
            kp_on: zeros.clone(),
            kd_on: zeros.clone(),
            kp_off: zeros.clone(),
            kd_off: zeros,
            // |1 / (1 + 0)| = 1: no online contraction; (21) is meaningless without K_off.
            checks: ConvergenceChecks { online_max: 1.0, offline_max: f64::NAN },
            delta: Delta::default(),
        }
    }
}

/// The initial guess (11) alone: `r^0` and the deflection `x = qhat - r^0` per sample.
pub fn initial_guess(
    joint: usize,
    model: &JointModel,
    qhat: &SampledProfile,
    d: &[f64],
    dt: f64,
) -> Result<(Vec<f64>, Vec<f64>), ControlError> {
    motor_references_for(joint, &model.spring, qhat, d, dt, |j| model.load_nm(qhat.rate[j], qhat.accel[j]))
}

/// The motor references that make joint `joint`'s spring supply `load(j)` N·m at every sample
/// `j` of `qhat` (the transmission acts with `-tau`: `tau(x, d) = -load`, `r = qhat - x`), and the
/// deflections `x`. A deflection beyond the spring's range is [`ControlError::UnrealisableReference`].
/// The initial guess (11) and a feedforward model's warm start (`crate::transfer`) both use it.
pub fn motor_references_for<S: pliant_model::Spring + ?Sized>(
    joint: usize,
    spring: &S,
    qhat: &SampledProfile,
    d: &[f64],
    dt: f64,
    load: impl Fn(usize) -> f64,
) -> Result<(Vec<f64>, Vec<f64>), ControlError> {
    if d.len() != qhat.len() {
        return Err(ControlError::LengthMismatch { what: "stiffness profile d", got: d.len(), expected: qhat.len() });
    }
    let max = spring.max_deflection();
    let mut r0 = Vec::with_capacity(qhat.len());
    let mut x = Vec::with_capacity(qhat.len());
    for j in 0..qhat.len() {
        let torque = -load(j);
        let xj = spring.deflection_for_torque(torque, d[j]).map_err(|source| ControlError::Spring { joint, source })?;
        if xj.abs() > max {
            return Err(ControlError::UnrealisableReference {
                joint,
                t_s: j as f64 * dt,
                deflection_rad: xj,
                torque_nm: torque,
                max_rad: max,
            });
        }
        x.push(xj);
        r0.push(qhat.value[j] - xj);
    }
    Ok((r0, x))
}

/// Designs joint `joint`'s controller along `qhat` with stiffness input `d` (one value per sample).
pub fn design_joint(
    joint: usize,
    model: &JointModel,
    qhat: &SampledProfile,
    d: &[f64],
    dt: f64,
    settings: &GainSettings,
) -> Result<JointGains, ControlError> {
    settings.validate()?;
    let (r0, x) = initial_guess(joint, model, qhat, d, dt)?;
    let sigma: Vec<f64> = x.iter().zip(d).map(|(&x, &d)| model.spring.stiffness(x, d)).collect();
    let sigma_unloaded: Vec<f64> = d.iter().map(|&d| model.spring.stiffness(0.0, d)).collect();
    let (kp_on, kd_on) = online_gains(joint, model, &sigma, dt, settings)?;
    let n = sigma.len();
    let mut kp_off = Vec::with_capacity(n);
    let mut kd_off = Vec::with_capacity(n);
    let mut checks = ConvergenceChecks { online_max: 0.0, offline_max: 0.0 };
    for j in 0..n {
        let b = sigma[j] / model.inertia_kg_m2;
        let kd = (1.0 + settings.eps) * model.inertia_kg_m2 / sigma[j];
        let kp = if kd_on[j].abs() > 0.0 { kp_on[j].abs() / kd_on[j].abs() * kd } else { 0.0 };
        kp_off.push(kp);
        kd_off.push(kd);
        checks.online_max = checks.online_max.max((1.0 / (1.0 + kd_on[j] * b)).abs());
        checks.offline_max = checks.offline_max.max((1.0 - kd * b).abs());
    }
    let delta = Delta::along(&kp_on, &sigma, &sigma_unloaded);
    Ok(JointGains { r0, sigma, sigma_unloaded, kp_on, kd_on, kp_off, kd_off, checks, delta })
}

/// `K_on(t)` of (18) from a backward sweep of (19).
fn online_gains(
    joint: usize,
    model: &JointModel,
    sigma: &[f64],
    dt: f64,
    settings: &GainSettings,
) -> Result<(Vec<f64>, Vec<f64>), ControlError> {
    let i = model.inertia_kg_m2;
    let b = model.damping_nms_per_rad / i;
    let coeffs: Vec<Coefficients> = sigma.iter().map(|&s| Coefficients { a: s / i, b, c: s / i }).collect();
    let w = Weights { q1: settings.q[0], q2: settings.q[1], r: settings.r };
    let s = riccati::sweep(&coeffs, w, dt).map_err(|j| ControlError::RiccatiDiverged { joint, t_s: j as f64 * dt })?;
    let kp = s.iter().zip(sigma).map(|(s, &sg)| sg / (i * settings.r) * s.s12).collect();
    let kd = s.iter().zip(sigma).map(|(s, &sg)| sg / (i * settings.r) * s.s22).collect();
    Ok((kp, kd))
}

/// Lemma 1's bound for one joint at a given `R` (N·m/rad), both definitions.
pub fn joint_delta(
    joint: usize,
    model: &JointModel,
    qhat: &SampledProfile,
    d: &[f64],
    dt: f64,
    settings: &GainSettings,
) -> Result<Delta, ControlError> {
    Ok(design_joint(joint, model, qhat, d, dt, settings)?.delta)
}

/// The smallest `R` whose delta of `definition` (the maximum over all joints, as `delta_at(R)`
/// returns it) is within `budget` (N·m/rad). Either definition falls monotonically as `R` grows
/// (Proposition 2: `|K_pon|` shrinks at every `t`, the stiffnesses do not depend on `R`), so this
/// bisects on `log R` over `[1e-6, 1e6]` to a relative tolerance of 1e-6. Returns `(R, delta)`,
/// `delta` in `definition`.
pub fn smallest_r_for_delta<F>(
    budget: f64,
    definition: DeltaDefinition,
    mut delta_at: F,
) -> Result<(f64, Delta), ControlError>
where
    F: FnMut(f64) -> Result<Delta, ControlError>,
{
    let mut delta_at = |r: f64| delta_at(r).map(|d| (d.get(definition), d));
    if !(budget.is_finite() && budget > 0.0) {
        return Err(ControlError::InvalidSetting { field: "delta_budget_nm_per_rad", value: budget, expected: "> 0" });
    }
    let (r_min, r_max) = (1e-6_f64, 1e6_f64);
    let at_min = delta_at(r_min)?;
    if at_min.0 <= budget {
        return Ok((r_min, at_min.1));
    }
    let at_max = delta_at(r_max)?;
    if at_max.0 > budget {
        return Err(ControlError::BudgetUnreachable { budget, r_min, r_max, delta_at_max: at_max.0 });
    }
    let (mut lo, mut hi) = (r_min.ln(), r_max.ln());
    let mut best = (r_max, at_max.1);
    while hi - lo > 1e-6 {
        let mid = 0.5 * (lo + hi);
        let (value, delta) = delta_at(mid.exp())?;
        if value <= budget {
            hi = mid;
            best = (mid.exp(), delta);
        } else {
            lo = mid;
        }
    }
    Ok(best)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use pliant_model::{Grid, Profile, SpringModel};

    /// An Experiment-1-like joint (inertia 2.3e-3 kg·m², about the identified 2.35e-3) and
    /// Experiment 1's reference (d = 0), shared by the control crate's tests.
    pub(crate) fn exp1() -> (JointModel, SampledProfile, Vec<f64>, Grid) {
        let model = JointModel {
            inertia_kg_m2: 2.3e-3,
            damping_nms_per_rad: 0.01,
            holding_torque_nm: 0.0,
            spring: SpringModel::default(),
        };
        let grid = Grid::new(2.0, 1e-3);
        let qhat = Profile::Polynomial(vec![0.0, 0.0, 0.0, 0.589, -0.393, 0.074]).sample(&grid);
        (model, qhat, vec![0.0; grid.len], grid)
    }

    #[test]
    fn initial_guess_solves_eq_11() {
        let (mut model, qhat, d, grid) = exp1();
        model.holding_torque_nm = 0.05;
        let g = design_joint(0, &model, &qhat, &d, grid.dt_s, &GainSettings::default()).unwrap();
        for j in (0..grid.len).step_by(111) {
            let lhs = -model.spring.torque(qhat.value[j] - g.r0[j], d[j]);
            let rhs = model.inertia_kg_m2 * qhat.accel[j] + model.damping_nms_per_rad * qhat.rate[j] + 0.05;
            assert_relative_eq!(lhs, rhs, epsilon = 1e-13);
        }
    }

    #[test]
    fn conditions_hold_and_offline_gain_matches_eps() {
        let (model, qhat, d, grid) = exp1();
        let g = design_joint(0, &model, &qhat, &d, grid.dt_s, &GainSettings::default()).unwrap();
        assert!(g.checks.hold());
        // (21) with the nominal model: |1 - K_doff B| = eps exactly.
        assert_relative_eq!(g.checks.offline_max, 0.9, epsilon = 1e-12);
        // Away from t_f the gains sit at their steady state and are positive; near t_f the
        // finite-horizon solution of (19) drives K_pon through zero (here a q2 > q1: s12 starts
        // negative in reversed time) and both gains vanish at t_f where S(t_f) = 0.
        let n = grid.len;
        assert!(g.kp_on[..n * 9 / 10].iter().all(|&k| k > 0.1));
        assert!(g.kd_on.iter().all(|&k| k >= 0.0));
        assert!(g.kp_on[n - 1].abs() < 1e-2 * g.kp_on[0]);
    }

    #[test]
    fn delta_falls_as_r_grows_and_budget_inverts_it() {
        let (model, qhat, d, grid) = exp1();
        let delta = |r: f64| joint_delta(0, &model, &qhat, &d, grid.dt_s, &GainSettings { r, ..Default::default() });
        for def in [DeltaDefinition::Unloaded, DeltaDefinition::LoadedMax] {
            let d1 = delta(1.0).unwrap().get(def);
            let d3 = delta(3.0).unwrap().get(def);
            let d5 = delta(5.0).unwrap().get(def);
            assert!(d1 > d3 && d3 > d5, "{def:?}: {d1} {d3} {d5}");
            let (r, got) = smallest_r_for_delta(d3, def, delta).unwrap();
            assert_relative_eq!(r, 3.0, max_relative = 1e-4);
            assert!(got.get(def) <= d3);
            assert!(matches!(smallest_r_for_delta(-1.0, def, delta), Err(ControlError::InvalidSetting { .. })));
        }
    }

    #[test]
    fn both_deltas_match_a_hand_computation_on_a_link_held_against_gravity() {
        // A link held at rest against gravity: Delta = m g l_c cos(q0) = 0.3 * 9.81 * 0.075 * cos(0.3).
        let holding = 0.3 * 9.81 * 0.075 * 0.3_f64.cos();
        let model = JointModel {
            inertia_kg_m2: 2.35e-3,
            damping_nms_per_rad: 0.01,
            holding_torque_nm: holding,
            spring: SpringModel::default(),
        };
        let grid = Grid::new(10.0, 1e-3);
        let qhat = Profile::Constant(0.3).sample(&grid);
        let settings = GainSettings { r: 3.0, ..Default::default() };
        for d in [0.0, 0.17, 0.44] {
            let g = design_joint(0, &model, &qhat, &vec![d; grid.len], grid.dt_s, &settings).unwrap();
            // Eq. 25 by hand: the held deflection solves -tau(x, d) = Delta (bisection), then sigma.
            let (a, k, m) = (6.7328_f64, 0.0222, 0.5);
            let tau = |x: f64| 2.0 * k * (a * d).cosh() * (a * x).sinh() + m * x;
            let (mut lo, mut hi) = (-1.0, 0.0);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if tau(mid) > -holding {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            let x = 0.5 * (lo + hi);
            let sigma_loaded = 2.0 * a * k * (a * d).cosh() * (a * x).cosh() + m;
            let sigma_unloaded = 2.0 * a * k * (a * d).cosh() + m;
            // Away from t_f the gain is the algebraic Riccati solution's, K_pon = sigma s12 / (I R).
            let s = riccati::algebraic(
                Coefficients {
                    a: sigma_loaded / model.inertia_kg_m2,
                    b: model.damping_nms_per_rad / model.inertia_kg_m2,
                    c: sigma_loaded / model.inertia_kg_m2,
                },
                Weights { q1: 1.0, q2: 0.01, r: 3.0 },
            );
            let kp = sigma_loaded * s.s12 / (model.inertia_kg_m2 * 3.0);
            assert_relative_eq!(g.kp_on[0], kp, max_relative = 1e-8);
            // The maximum over t includes the finite-horizon transient before t_f, where |K_pon|
            // rises above the steady state before it falls to 0 at t_f; sigma is constant here.
            let max_kp = g.kp_on.iter().fold(0.0_f64, |m, k| m.max(k.abs()));
            assert!(max_kp >= kp);
            assert_relative_eq!(g.delta.loaded_max_nm_per_rad, sigma_loaded * max_kp, max_relative = 1e-12);
            assert_relative_eq!(g.delta.unloaded_nm_per_rad, sigma_unloaded * max_kp, max_relative = 1e-12);
            // Gravity loads the spring: the loaded figure is the larger, by sigma(x) / sigma(0)
            // (1.53, 1.43, 1.07 at d = 0, 0.17, 0.44: the stiffer the softer the effect).
            assert!(g.delta.loaded_max_nm_per_rad > 1.05 * g.delta.unloaded_nm_per_rad, "d = {d}: {:?}", g.delta);
        }
    }

    #[test]
    fn unrealisable_reference_names_joint_and_time() {
        let (mut model, qhat, d, grid) = exp1();
        model.holding_torque_nm = 5.0; // far beyond a qbmove at d = 0 within 0.6 rad
        let err = design_joint(2, &model, &qhat, &d, grid.dt_s, &GainSettings::default()).unwrap_err();
        assert!(matches!(err, ControlError::UnrealisableReference { joint: 2, .. }), "{err}");
        assert!(err.to_string().contains("joint 2"));
    }

    #[test]
    fn settings_are_validated() {
        let bad = GainSettings { r: 0.0, ..Default::default() };
        assert!(bad.validate().is_err());
        let bad = GainSettings { q: [1.0, -0.01], ..Default::default() };
        assert!(matches!(bad.validate(), Err(ControlError::InvalidSetting { field: "q[1]", .. })));
    }
}
