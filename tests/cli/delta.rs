//! `pliant delta fk|ik`: Delta kinematics from the shell, as JSON.

use super::support::{pliant, stderr, stdout};

fn json(args: &[&str]) -> serde_json::Value {
    let o = pliant(args);
    assert!(o.status.success(), "{}", stderr(&o));
    serde_json::from_str(&stdout(&o)).unwrap()
}

fn three(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn fk_and_ik_agree_through_the_shell_and_errors_name_the_arm() {
    let robot = "configs/robots/qbdelta.toml";
    let ik = json(&["delta", "ik", "--robot", robot, "--p", "0.01,-0.02,-0.14"]);
    let q = three(&ik["q_rad"]);
    let q_arg = format!("{},{},{}", q[0], q[1], q[2]);
    let fk = json(&["delta", "fk", "--robot", robot, "--q", &q_arg]);
    let p = three(&fk["p_m"]);
    for (got, want) in p.iter().zip([0.01, -0.02, -0.14]) {
        assert!((got - want).abs() < 1e-12, "FK(IK(p)) = {p:?}");
    }
    assert_eq!(fk["jacobian_m_per_rad"].as_array().unwrap().len(), 3);
    // The default robot is the same qbDelta.
    assert_eq!(json(&["delta", "ik", "--p", "0.01,-0.02,-0.14"])["q_rad"], ik["q_rad"]);
    let o = pliant(&["delta", "ik", "--p", "0,0,-1"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unreachable by arm 0"), "{}", stderr(&o));
    let o = pliant(&["delta", "fk", "--q", "0.1,0.2"]);
    assert!(!o.status.success() && stderr(&o).contains("--q takes 3"), "{}", stderr(&o));
    // Issue 24: answers are poses. Above the motor plane each arm has a root but no pose exists;
    // angles beyond the limits and NaN are refused, and agree with `delta workspace`.
    for (args, says) in [
        (["delta", "ik", "--p", "0,0,0.1"], "137.8 mm away"),
        (["delta", "fk", "--q", "3,3,3"], "joint 0 at 3 rad is outside the limits [-0.5, 1.5]"),
        (["delta", "fk", "--q", "0.2,NaN,0.2"], "joint 1's angle is not finite"),
        (["delta", "ik", "--p", "0,NaN,-0.14"], "coordinate y is not finite"),
    ] {
        let o = pliant(&args);
        assert!(!o.status.success() && stderr(&o).contains(says), "{args:?}: {}", stderr(&o));
    }
    let dir = tempfile::tempdir().unwrap();
    let shifted = dir.path().join("shifted.toml");
    let text = std::fs::read_to_string(super::support::root().join(robot))
        .unwrap()
        .replace("q_min_rad", "motor_zero_rad = 0.3\nq_min_rad");
    std::fs::write(&shifted, text).unwrap();
    let o = pliant(&["delta", "fk", "--robot", shifted.to_str().unwrap(), "--q", "0.3,0.3,0.3"]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("shifted.toml") && err.contains("`motor_zero_rad` = 0.3"), "{err}");
}

#[test]
fn workspace_writes_its_plot_and_the_slices() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ws.svg");
    let j = json(&["delta", "workspace", "--out", out.to_str().unwrap(), "--heights", "-0.12,-0.15"]);
    let slices = j["slices"].as_array().unwrap();
    assert_eq!(slices.len(), 2);
    for s in slices {
        assert_eq!(s["axis_reachable"], true);
        assert!(s["area_m2"].as_f64().unwrap() > 0.005, "{s}");
    }
    let svg = std::fs::read_to_string(&out).unwrap();
    assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"));
    // An extension it cannot write is refused, and nothing is left behind.
    let o = pliant(&["delta", "workspace", "--out", dir.path().join("ws.gif").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(!dir.path().join("ws.gif").exists());
}
