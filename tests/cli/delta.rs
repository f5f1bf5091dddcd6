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
}
