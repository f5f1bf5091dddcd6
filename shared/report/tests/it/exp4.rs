//! A Delta robot's run outputs (Experiment 4's figures and paths CSV) and the plan's figures, on
//! a small synthetic run written into a temp folder.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use std::path::Path;

use pliant_control::TrialLog;
use pliant_experiment::runner::{CaseResult, DeltaScene, ObstacleReport, RunResult, StopReason, TrialTrace};
use pliant_model::delta::DeltaGeometry;
use pliant_model::SampledProfile;
use pliant_report::{plan_figures, write_outputs, PlanFigureInput, ToolSphere};
use pliant_sim::{Obstacle, Shape};

const N: usize = 60;
const DT: f64 = 0.01;

fn obstacles() -> Vec<Obstacle> {
    let column = |name: &str, y: f64| Obstacle {
        name: name.into(),
        shape: Shape::Column { centre_m: [-0.010, y], radius_m: 0.005, top_z_m: -0.140 },
        stiffness_n_per_m1_5: 1e6,
        damping_s_per_m: 0.5,
    };
    vec![
        column("O1 outer column", -0.0535),
        column("O1 inner column", -0.0265),
        Obstacle {
            name: "O2 barrier".into(),
            shape: Shape::Block { min_m: [-0.06, 0.018, -0.30], max_m: [0.06, 0.030, -0.160] },
            stiffness_n_per_m1_5: 1e6,
            damping_s_per_m: 0.5,
        },
    ]
}

/// A platform path from T1 between the columns, then over the barrier to T2.
fn path() -> Vec<[f64; 3]> {
    (0..N)
        .map(|j| {
            let s = j as f64 / (N - 1) as f64;
            let (x, y) = if s < 0.4 {
                (-0.06 + 0.125 * s, -0.04)
            } else {
                (-0.01 + 0.033 * (s - 0.4), -0.04 + 0.175 * (s - 0.4))
            };
            let z = -0.150 + 0.03 * (std::f64::consts::PI * s).sin().powi(4);
            [x, y, z]
        })
        .collect()
}

fn joints_of(p: &[[f64; 3]], g: &DeltaGeometry, offset: f64) -> Vec<Vec<f64>> {
    let q: Vec<[f64; 3]> = p.iter().map(|p| g.inverse(*p).unwrap()).collect();
    (0..3).map(|i| q.iter().map(|q| q[i] + offset).collect()).collect()
}

fn trace(iteration: usize, q: &[Vec<f64>]) -> TrialTrace {
    TrialTrace {
        iteration,
        t_s: (0..N).map(|j| j as f64 * DT).collect(),
        logs: q.iter().map(|q| TrialLog { q: q.clone(), qd: vec![0.0; N], r: q.clone() }).collect(),
        feedforward: q.to_vec(),
        q_true: q.to_vec(),
        ..TrialTrace::default()
    }
}

fn case(g: &DeltaGeometry, with_obstacles: bool) -> CaseResult {
    let p = path();
    let q = joints_of(&p, g, 0.0);
    let lagging = joints_of(&p, g, 0.02);
    let e_per_joint = vec![vec![0.02, 1e-3], vec![0.03, 2e-3], vec![0.01, 5e-4]];
    CaseResult {
        name: "learned".into(),
        r: 3.0,
        delta_nm_per_rad: 0.1,
        delta_per_joint_nm_per_rad: vec![0.1; 3],
        delta_loaded_max_nm_per_rad: 0.1,
        delta_loaded_max_per_joint_nm_per_rad: vec![0.1; 3],
        delta_budget: None,
        joints: vec![],
        e: vec![0.04, 2.5e-3],
        e_per_joint,
        e_true: vec![0.04, 2.5e-3],
        rms_feedback: vec![0.01, 1e-3],
        rms_feedback_per_joint: vec![vec![0.01, 1e-3]; 3],
        iterations: 2,
        converged: false,
        stop_reason: StopReason::MaxIterations,
        diverged: false,
        rolled_back: vec![],
        best_iteration: 2,
        learning_law: "paper",
        encoder_floor_rad: None,
        iterations_to_2x_floor: None,
        warm_start: None,
        warm_joints: Vec::new(),
        deflection_limited_ticks: 0,
        late_commands: 0,
        deadline_misses: 0,
        tick_lateness_p99_us: 0.0,
        tick_lateness_max_us: 0.0,
        obstacles: with_obstacles.then(|| {
            ObstacleReport::new(
                obstacles().iter().map(|o| o.name.clone()).collect(),
                vec![vec![0.0, 0.0], vec![1.5, 0.0], vec![0.4, 0.2]],
            )
        }),
        wall_time_s: 0.1,
        first_trial: trace(1, &lagging),
        last_trial: trace(2, &q),
        // Stiffer over the first half (a constant d draws no stiffness figure).
        stiffness: vec![(0..N).map(|j| if j < N / 2 { 0.3 } else { 0.1 }).collect(); 3],
        references: q.iter().map(|q| SampledProfile::from_samples(q.clone(), DT)).collect(),
        final_tables: vec![],
        gains: vec![],
    }
}

fn run(delta: bool) -> RunResult {
    let g = DeltaGeometry::qb_delta();
    let p = path();
    let demo_t: Vec<f64> = (0..N / 2).map(|j| 2.0 * j as f64 * DT).collect();
    let demo_p: Vec<[f64; 3]> = (0..N / 2).map(|j| p[2 * j]).collect();
    RunResult {
        name: "exp4".into(),
        config: "exp4.toml".into(),
        fingerprint: "0123456789abcdef".into(),
        cases: vec![case(&g, delta)],
        impact: vec![],
        pii: None,
        impact_ran_on: None,
        refused_trials: Vec::new(),
        wall_time_s: 0.2,
        t_s: (0..N).map(|j| j as f64 * DT).collect(),
        delta_scene: delta.then(|| DeltaScene {
            geometry: g,
            obstacles: obstacles(),
            tool_offset_m: [0.0, 0.0, -0.015],
            tool_radius_m: 0.005,
            demonstration: Some((demo_t, demo_p)),
            planned_p_m: p.clone(),
        }),
    }
}

fn check_svg_png(dir: &Path, stem: &str) -> String {
    let png = std::fs::read(dir.join(format!("{stem}.png"))).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{stem}.png is not a PNG");
    let svg = std::fs::read_to_string(dir.join(format!("{stem}.svg"))).unwrap();
    let head = svg.trim_start();
    assert!(head.starts_with("<svg") || head.starts_with("<?xml"), "{stem}.svg: {}", &svg[..svg.len().min(80)]);
    assert!(svg.trim_end().ends_with("</svg>"), "{stem}.svg is cut short");
    assert!(svg.len() > 1000, "{stem}.svg is nearly empty");
    svg
}

const NEW_PLOTS: [&str; 3] = ["E_per_joint_learned", "platform_path_learned", "contact_force_learned"];

#[test]
fn a_delta_run_writes_the_experiment_4_figures_and_the_paths_csv() {
    let tmp = tempfile::tempdir().unwrap();
    let out = write_outputs(&run(true), &tmp.path().join("exp4")).unwrap();
    let plots = out.join("plots");
    for stem in NEW_PLOTS {
        check_svg_png(&plots, stem);
    }
    // The existing d(t) figure stays.
    check_svg_png(&plots, "stiffness_learned");

    let svg = check_svg_png(&plots, "platform_path_learned");
    for words in ["top view (x-y)", "side view (y-z", "tool centre", "demonstration", "planned", "iteration 1 (true)"] {
        assert!(svg.contains(words), "platform path figure lacks {words:?}");
    }
    assert!(svg.contains("iteration 2 (true)") && svg.contains("obstacle + tool radius") && svg.contains("O2 barrier"));
    let force = check_svg_png(&plots, "contact_force_learned");
    for words in [
        "O1 outer column (never touched)",
        "O1 inner column (cleared from k = 2)",
        "O2 barrier (touched in the last iteration)",
        "any obstacle",
    ] {
        assert!(force.contains(words), "contact force figure lacks {words:?}");
    }
    let e = check_svg_png(&plots, "E_per_joint_learned");
    assert!(e.contains("joint 0") && e.contains("joint 2"));

    let csv = std::fs::read_to_string(out.join("cases/learned/paths.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("t_s,planned_x_m,planned_y_m,planned_z_m,first_x_m,first_y_m,first_z_m,last_x_m,last_y_m,last_z_m")
    );
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|c| c.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), N);
    // The last trial is the plan's joints: its forward kinematics gives the planned path back.
    for (row, p) in rows.iter().zip(path()) {
        assert_eq!(row.len(), 10);
        for k in 0..3 {
            assert!((row[7 + k] - p[k]).abs() < 1e-9 && row[1 + k] == p[k], "{row:?} vs {p:?}");
        }
    }
}

#[test]
fn a_run_without_a_delta_scene_writes_none_of_the_delta_files() {
    let tmp = tempfile::tempdir().unwrap();
    let out = write_outputs(&run(false), &tmp.path().join("chain")).unwrap();
    for stem in NEW_PLOTS {
        for ext in ["png", "svg"] {
            assert!(!out.join(format!("plots/{stem}.{ext}")).exists(), "{stem}.{ext}");
        }
    }
    assert!(!out.join("cases/learned/paths.csv").exists());
    assert!(out.join("plots/stiffness_learned.svg").exists());
}

/// A plan's data on the synthetic path, to lend to [`PlanFigureInput`].
struct PlanData {
    t: Vec<f64>,
    p: Vec<[f64; 3]>,
    q: Vec<Vec<f64>>,
    qd: Vec<Vec<f64>>,
    d: Vec<Vec<f64>>,
    obstacles: Vec<Obstacle>,
}

impl PlanData {
    fn new() -> Self {
        let (g, p) = (DeltaGeometry::qb_delta(), path());
        let t: Vec<f64> = (0..N).map(|j| j as f64 * DT).collect();
        let q = joints_of(&p, &g, 0.0);
        let qd = q.iter().map(|q| SampledProfile::from_samples(q.clone(), DT).rate).collect();
        let d = (0..3).map(|i| t.iter().map(|t| 0.2 + 0.1 * (t + i as f64).sin()).collect()).collect();
        Self { t, p, q, qd, d, obstacles: obstacles() }
    }

    fn input(&self) -> PlanFigureInput<'_> {
        PlanFigureInput {
            demo_t_s: &self.t,
            demo_p_m: &self.p,
            t_s: &self.t,
            planned_p_m: &self.p,
            q_rad: &self.q,
            qd_rad_per_s: &self.qd,
            d_rad: &self.d,
            obstacles: Some(&self.obstacles),
            tool: Some(ToolSphere { offset_m: [0.0, 0.0, -0.015], radius_m: 0.005 }),
        }
    }
}

#[test]
fn plan_figures_writes_the_path_and_joint_figures_with_and_without_obstacles() {
    let data = PlanData::new();
    let mut input = data.input();
    let tmp = tempfile::tempdir().unwrap();
    let written = plan_figures(&input, tmp.path()).unwrap();
    assert_eq!(written, ["plan_path.png", "plan_path.svg", "plan_joints.png", "plan_joints.svg"]);
    let path = check_svg_png(tmp.path(), "plan_path");
    assert!(path.contains("O1 inner column") && path.contains("obstacle + tool radius"));
    let joints = check_svg_png(tmp.path(), "plan_joints");
    // Subscripts and circumflexes are text of their own: `q`, `ˆ` over it, `0` below.
    for words in ["\nq\n", "\n\u{2c6}\n", "\nd\n", "stiffness inputs", "(rad/s)", "\n0\n"] {
        assert!(joints.contains(words), "plan joints figure lacks {words:?}");
    }
    // Only the four files: nothing temporary left behind.
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 4);

    input.obstacles = None;
    input.tool = None;
    let bare = tempfile::tempdir().unwrap();
    plan_figures(&input, bare.path()).unwrap();
    let path = check_svg_png(bare.path(), "plan_path");
    assert!(path.contains("platform centre") && !path.contains("O1 inner column"));
}

/// Writes the synthetic run's folder to `$PLIANT_REPORT_SAMPLE_DIR` for a person to look at.
#[test]
fn sample_delta_outputs_for_inspection() {
    if let Some(dir) = std::env::var_os("PLIANT_REPORT_SAMPLE_DIR") {
        write_outputs(&run(true), &Path::new(&dir).join("exp4_sample")).unwrap();
        plan_figures(&PlanData::new().input(), &Path::new(&dir).join("plan_sample")).unwrap();
    }
}
