//! Helpers: run `pliant`, read outputs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The repository root (configs live in `configs/`).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("repo root")
}

/// Runs `pliant` with `args` from the repository root.
pub fn pliant(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(args)
        .current_dir(root())
        .env("RUST_BACKTRACE", "0")
        .env_remove("PLIANT_MAX_ITERATIONS")
        .output()
        .expect("spawn pliant")
}

/// [`pliant`] with `PLIANT_MAX_ITERATIONS` set to `cap`.
pub fn pliant_capped(cap: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(args)
        .current_dir(root())
        .env("RUST_BACKTRACE", "0")
        .env("PLIANT_MAX_ITERATIONS", cap)
        .output()
        .expect("spawn pliant")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Runs a shipped config into a fresh folder and returns the parsed summary.json and the folder.
pub fn run_config(name: &str) -> (serde_json::Value, tempfile::TempDir) {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("out");
    let o = pliant(&["run", &format!("configs/{name}"), "--quiet", "--out", out.to_str().expect("utf-8 path")]);
    assert!(o.status.success(), "pliant run {name} failed:\n{}\n{}", stdout(&o), stderr(&o));
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    (serde_json::from_str(&text).expect("summary.json parses"), dir)
}

/// `E` of a case as numbers.
pub fn e_of(case: &serde_json::Value) -> Vec<f64> {
    case["E"].as_array().expect("E array").iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect()
}

/// Writes `text` to `name` in `dir` and returns the path as a string.
pub fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write fixture");
    p.to_str().expect("utf-8 path").to_string()
}

/// This test's own zenoh peer listening on `listen` (e.g. `tcp/127.0.0.1:PORT`), multicast
/// scouting off: a hand-driven protocol peer for the real nodes.
pub fn zenoh_peer(listen: &str) -> zenoh::Session {
    use zenoh::Wait;
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", &format!("[\"{listen}\"]")).unwrap();
    zenoh::open(c).wait().unwrap()
}

/// The `[admission]` table for a test fleet on the wall clock: a trial may be refused 10 times (3
/// by default) before the run stops, up to 20 % of its commands may come late (1 % by default),
/// 5 % of its ticks start a period late (1 %), and the 99th percentile of the ticks' lateness be
/// 2 periods (half of one). What these tests check is the fleet's machinery on the wall clock
/// (learning, counting late commands, watchers, stops), not the bounds, which pliant-node's
/// `admission` tests. On a shared 2-core virtual machine, with nothing else of the suite running
/// and the host taking 1.5 % of its CPU, a real-time fleet through the paced qbmove emulator had
/// 19 trials refused by the tighter bounds this table had before (5 %, p99 half a period): from
/// 5.1 to 43 % of their commands late, p99 lateness from 0.5 to 65 ms.
pub fn real_time_admission() -> String {
    "\n[admission]\nmax_late_commands = 0.2\nmax_deadline_misses = 0.05\nmax_tick_lateness_p99 = 2.0\nmax_refusals = 10\n"
        .to_string()
}

/// Stops a `fleet up` still running (SIGINT: it stops its nodes gently, where a SIGKILL would
/// orphan them) and waits for it: what a test's guard does when the test fails midway, so that
/// no fleet runs on beside the next test.
pub fn stop_fleet_up(child: &mut std::process::Child) {
    if matches!(child.try_wait(), Ok(None)) {
        let _ = Command::new("kill").args(["-INT", &child.id().to_string()]).status();
        let _ = child.wait();
    }
}

#[path = "../wall_clock.rs"]
mod wall_clock;
pub use wall_clock::{real_time_test, HostSteal, MAX_HOST_STEAL, REFUSED_FOR_LATE_TICKS};
