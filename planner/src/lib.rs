//! Pliant's planner: turns a demonstrated end-effector path of the Delta robot into joint
//! references and stiffness profiles (the paper's Experiment 4).
//!
//! - [`demo`]: demonstrations (CSV of platform positions over time, optional `stiff` / `soft`
//!   segment annotations).
//! - [`trajectory`]: trajectory inverse kinematics, one convex QP per Gauss-Newton iteration
//!   solved with clarabel on cubic B-spline control points, sampled at the control rate with its
//!   first and second derivatives.
//! - [`stiffness`]: stiffness-input schedules `d(t)` with C2, rate-limited transitions, from
//!   annotations or a rule.
//! - [`plan`]: the plan file (CSV table plus JSON sidecar), written atomically, and its reader.
//!
//! [`plan_demonstration`] ties them together. The Delta kinematics live in
//! [`pliant_model::delta`].

pub mod demo;
pub mod plan;
pub mod stiffness;
pub mod trajectory;
pub mod wire;

use std::path::Path;

use pliant_model::delta::{DeltaError, DeltaGeometry};

pub use demo::{DemoError, Demonstration, Segment, SegmentLabel};
pub use plan::{PlanFileError, PlanMeta, PlanTable};
pub use stiffness::{
    ScheduleError, StiffnessInterval, StiffnessLevel, StiffnessProfile, StiffnessSchedule, StiffnessSettings,
};
pub use trajectory::{plan_trajectory, CubicBSpline, JointPlan, TrajectoryError, TrajectoryReport, TrajectorySettings};

/// A stiffness rule from the config: `base_rad` outside the intervals.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StiffnessRule {
    pub base_rad: f64,
    pub intervals: Vec<StiffnessInterval>,
}

/// All planner settings.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanSettings {
    pub trajectory: TrajectorySettings,
    pub stiffness: StiffnessSettings,
    /// A rule for `d(t)`, for demonstrations without annotations (both at once is an error).
    pub stiffness_rule: Option<StiffnessRule>,
}

/// Where `d(t)` came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StiffnessSource {
    /// The demonstration's segments.
    Annotations,
    /// The settings' rule.
    Rule,
    /// Neither: `d_stiff` throughout.
    Constant,
}

/// A plan: joint references at the control rate, the stiffness inputs on the same samples, and the
/// planned platform path.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub joints: JointPlan,
    /// `d_i(t)` per joint on the plan's samples, rad (the same profile for the three qbmoves).
    pub d_rad: [Vec<f64>; 3],
    pub stiffness: StiffnessSchedule,
    pub stiffness_source: StiffnessSource,
    /// Forward kinematics of the planned joints, m (base frame).
    pub p_m: Vec<[f64; 3]>,
    pub geometry: DeltaGeometry,
    pub settings: PlanSettings,
}

/// Errors of [`plan_demonstration`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
    #[error("stiffness profile: {0}")]
    Stiffness(#[from] ScheduleError),
    #[error("the demonstration is annotated and the settings give a stiffness rule too: use one")]
    TwoStiffnessSources,
    #[error("planned path at t = {t_s} s: {source}")]
    Kinematics { t_s: f64, source: DeltaError },
}

/// Plans `demo` on `geometry`: trajectory IK ([`trajectory`]), then `d(t)` from the annotations,
/// else from the settings' rule, else constant `d_stiff`.
pub fn plan_demonstration(
    demo: &Demonstration,
    geometry: &DeltaGeometry,
    settings: &PlanSettings,
) -> Result<Plan, PlanError> {
    let segments = demo.segments();
    let s = &settings.stiffness;
    let (stiffness, source) = match (&settings.stiffness_rule, segments.is_empty()) {
        (Some(_), false) => return Err(PlanError::TwoStiffnessSources),
        (None, false) => (StiffnessProfile::from_segments(&segments, s)?, StiffnessSource::Annotations),
        (Some(rule), true) => (StiffnessProfile::from_rule(rule.base_rad, &rule.intervals, s)?, StiffnessSource::Rule),
        (None, true) => (
            StiffnessSchedule::new(vec![StiffnessLevel { until_s: 0.0, d_rad: s.d_stiff_rad }], 0.0, s.d_max_rad)?,
            StiffnessSource::Constant,
        ),
    };
    let joints = plan_trajectory(demo, geometry, &settings.trajectory)?;
    let mut d = Vec::with_capacity(joints.len());
    let mut p_m = Vec::with_capacity(joints.len());
    for i in 0..joints.len() {
        let t = joints.time(i);
        d.push(stiffness.eval(t).value);
        let q = [joints.q[0][i], joints.q[1][i], joints.q[2][i]];
        p_m.push(geometry.forward_any(q).map_err(|source| PlanError::Kinematics { t_s: t, source })?);
    }
    Ok(Plan {
        joints,
        d_rad: [d.clone(), d.clone(), d],
        stiffness,
        stiffness_source: source,
        p_m,
        geometry: *geometry,
        settings: settings.clone(),
    })
}

impl Plan {
    /// The plan as a file table.
    pub fn table(&self) -> PlanTable {
        PlanTable {
            t_s: (0..self.joints.len()).map(|i| self.joints.time(i)).collect(),
            q_rad: self.joints.q.clone(),
            qd_rad_per_s: self.joints.qd.clone(),
            qdd_rad_per_s2: self.joints.qdd.clone(),
            d_rad: self.d_rad.clone(),
            p_m: self.p_m.clone(),
        }
    }

    /// The sidecar metadata for a table written to `csv_path`.
    pub fn meta(&self, csv_path: &Path, robot_file: Option<&str>) -> PlanMeta {
        PlanMeta {
            format: "pliant-plan".into(),
            version: 1,
            csv: csv_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            robot_file: robot_file.map(str::to_owned),
            geometry: self.geometry,
            settings: self.settings.clone(),
            stiffness_source: self.stiffness_source,
            samples: self.joints.len(),
            t0_s: self.joints.t0_s,
            dt_s: self.joints.dt_s,
            report: self.joints.report.clone(),
        }
    }

    /// Writes `csv_path` and its sidecar ([`plan`] module docs), atomically.
    pub fn write(&self, csv_path: &Path, robot_file: Option<&str>) -> Result<(), PlanFileError> {
        plan::write_plan(csv_path, &self.table(), &self.meta(csv_path, robot_file))
    }
}
