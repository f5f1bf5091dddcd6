//! `pliant simulate`: open-loop replay of r(t), d(t).

use super::support::{pliant, stderr, write};

#[test]
fn replay_writes_documented_columns_and_settles_where_the_springs_balance() {
    let dir = tempfile::tempdir().unwrap();
    // 3-joint chain in the vertical plane: hold r = 0.3, 0.0, -0.2 for 3 s with d = 0.2.
    let mut csv = String::from("t_s,r_0,r_1,r_2,d_0,d_1,d_2\n");
    csv.push_str("0,0.3,0.0,-0.2,0.2,0.2,0.2\n3.0,0.3,0.0,-0.2,0.2,0.2,0.2\n");
    let inputs = write(dir.path(), "in.csv", &csv);
    let out = dir.path().join("motion.csv");
    let o = pliant(&["simulate", "configs/robots/chain3.toml", "--inputs", &inputs, "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "t_s,q_0,q_1,q_2,qd_0,qd_1,qd_2");
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 3001);
    assert_eq!(rows[0], vec![0.0; 7]);
    let last = rows.last().unwrap();
    assert!((last[0] - 3.0).abs() < 1e-9);
    // At rest after 3 s: velocities small; gravity pulls the horizontal chain below the motors.
    for v in &last[4..] {
        assert!(v.abs() < 0.05, "still moving: {last:?}");
    }
    assert!(last[1] < 0.3, "gravity should hold joint 0 below its motor: {last:?}");
}

#[test]
fn replay_accepts_an_experiment_config_as_robot() {
    let dir = tempfile::tempdir().unwrap();
    let inputs = write(dir.path(), "in.csv", "t_s,r_0,d_0\n0,0.1,0.0\n0.5,0.2,0.1\n1.0,0.2,0.1\n");
    let out = dir.path().join("m.csv");
    let o = pliant(&["simulate", "configs/exp1.toml", "--inputs", &inputs, "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 1002);
}

#[test]
fn replay_rejects_bad_inputs_with_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("t_s,r_0,d_0\n0,0.1,0.0\n0.5,0.2,0.1\n0.4,0.2,0.1\n", "line 4"),
        ("t_s,r_0\n0,0.1\n", "header must be"),
        ("t_s,r_0,d_0\n0,0.1\n", "line 2"),
        ("t_s,r_0,d_0\n0.1,0.1,0.0\n", "t_s = 0"),
    ];
    for (csv, expected) in cases {
        let inputs = write(dir.path(), "bad.csv", csv);
        let out = dir.path().join("never.csv");
        let o = pliant(&["simulate", "configs/exp1.toml", "--inputs", &inputs, "--out", out.to_str().unwrap()]);
        assert!(!o.status.success(), "accepted {csv:?}");
        let err = stderr(&o);
        assert!(err.contains("bad.csv") && err.contains(expected), "{csv:?}: {err}");
        assert!(!out.exists());
    }
}

#[test]
fn replay_limits_the_deflection_by_default_and_not_with_no_limiter() {
    // A 0.9 rad step of r on the exp1 link (horizontal, at rest at 0): the limiter keeps
    // |q - r| <= 0.6 rad, where the spring pulls with 1.56 N·m instead of 9.96, so the link has
    // moved about 6 times less after 5 ms.
    let dir = tempfile::tempdir().unwrap();
    let inputs = write(dir.path(), "step.csv", "t_s,r_0,d_0\n0,0.9,0.0\n0.006,0.9,0.0\n");
    let q_at_5ms = |extra: &[&str]| {
        let out = dir.path().join("m.csv");
        let mut args = vec!["simulate", "configs/exp1.toml", "--inputs", &inputs, "--out", out.to_str().unwrap()];
        args.extend_from_slice(extra);
        let o = pliant(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let text = std::fs::read_to_string(&out).unwrap();
        let row: Vec<f64> = text.lines().nth(6).unwrap().split(',').map(|v| v.parse().unwrap()).collect();
        assert!((row[0] - 0.005).abs() < 1e-9, "{row:?}");
        row[1]
    };
    let limited = q_at_5ms(&[]);
    let free = q_at_5ms(&["--no-limiter"]);
    assert!(limited > 0.0 && free > 4.0 * limited, "limited {limited} rad, free {free} rad");
}
