//! Watchers never disturb control: a real-time fleet, authenticated as `fleet up` starts it, with
//! a slow observer (2 ms per state) and a stuck one (subscribes, never reads) beside it, against
//! the same fleet without them. Each observer joins with the fleet's `observer` credential, as
//! the docs tell other programs to.

use super::fleet::{summary, FleetUp};
use super::support::{e_of, pliant, real_time_admission, real_time_test, root, stdout, write, HostSteal};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Experiment 1's first case (R = 1), `trials` learning trials, with the real-time tests'
/// admission (`real_time_admission`: bursts of late ticks on a shared machine come with or
/// without a watcher). A watcher that pushes back makes every attempt late, so it still stops the
/// run.
fn one_case(dir: &std::path::Path, trials: usize) -> String {
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let text = text.split("[[cases]]\nr = 3.0").next().unwrap().replacen(
        "max_iterations = 100",
        &format!("max_iterations = {trials}"),
        1,
    ) + &real_time_admission();
    write(dir, "rt.toml", &text)
}

/// An observer session of the running fleet `fleet` (its endpoints file names the observer's
/// credential and the nodes' endpoints).
pub fn observer(fleet: &str) -> zenoh::Session {
    let deadline = Instant::now() + Duration::from_secs(60);
    let v: serde_json::Value = loop {
        let o = pliant(&["fleet", "endpoints", "--fleet", fleet]);
        if o.status.success() {
            break serde_json::from_slice(&o.stdout).unwrap();
        }
        assert!(Instant::now() < deadline, "fleet `{fleet}` never wrote its endpoints");
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut c = zenoh::Config::from_file(v["observer_config"].as_str().unwrap()).unwrap();
    c.insert_json5("connect/endpoints", &v["endpoints"].to_string()).unwrap();
    c.insert_json5("listen/endpoints", r#"["quic/127.0.0.1:0"]"#).unwrap();
    zenoh::open(c).wait().unwrap()
}

/// States seen and lost (gaps in `seq` within a trial) by a watcher.
#[derive(Default)]
struct Seen {
    states: AtomicU64,
    lost: AtomicU64,
}

/// What one run gave: E(k), late commands, deadline misses, trials refused (a disturbed trial
/// is refused and run again, so its figures are not in the case's totals).
struct Run {
    e: Vec<f64>,
    late: u64,
    misses: u64,
    refused: usize,
    /// Each refused trial's broken bounds, for the failure message.
    why: Vec<String>,
    /// The host's steal while the run ran (`HostSteal::since`).
    steal: String,
}

enum Watcher {
    None,
    /// Sleeps this long per state message, counting states and gaps.
    Slow(Duration),
    /// Subscribes to every state key and never takes a sample.
    Stuck,
}

fn run(dir: &std::path::Path, name: &str, watcher: Watcher, seen: &Arc<Seen>) -> Run {
    let cfg = one_case(dir, 6);
    let out = dir.join(name);
    let steal = HostSteal::start();
    let up = FleetUp::start(&[&cfg, "--clock", "realtime", "--fleet", name, "--out", out.to_str().unwrap()]);
    // Joined during identification: every learning trial is watched.
    let session = match watcher {
        Watcher::None => None,
        _ => Some(observer(name)),
    };
    let key = format!("pliant/{name}/robot0/joint/*/state");
    let _sub: Option<Box<dyn std::any::Any>> = match (&watcher, &session) {
        (Watcher::Slow(pause), Some(s)) => {
            let (seen, pause) = (seen.clone(), *pause);
            let last = std::sync::Mutex::new((0u64, 0u64));
            let sub = s
                .declare_subscriber(&key)
                .callback(move |sample| {
                    let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
                    let (trial, seq) = (v["trial"].as_u64().unwrap(), v["seq"].as_u64().unwrap());
                    let mut l = last.lock().unwrap();
                    if trial == l.0 && seq > l.1 + 1 {
                        seen.lost.fetch_add(seq - l.1 - 1, Ordering::Relaxed);
                    }
                    *l = (trial, seq);
                    seen.states.fetch_add(1, Ordering::Relaxed);
                    std::thread::sleep(pause);
                })
                .wait()
                .unwrap();
            Some(Box::new(sub))
        }
        (Watcher::Stuck, Some(s)) => {
            // The default handler: a bounded channel nobody drains.
            let a = s.declare_subscriber(&key).wait().unwrap();
            let b = s.declare_subscriber(format!("pliant/{name}/robot0/joint/*/states")).wait().unwrap();
            let c = s.declare_subscriber(format!("pliant/{name}/robot0/learner/status")).wait().unwrap();
            Some(Box::new((a, b, c)))
        }
        _ => None,
    };
    let o = up.finish();
    assert!(
        o.status.success(),
        "fleet `{name}` ({}):\n{}\n{}",
        steal.since(),
        stdout(&o),
        String::from_utf8_lossy(&o.stderr)
    );
    drop(_sub);
    if let Some(s) = session {
        let _ = s.close().wait();
    }
    let s = summary(&out);
    let case = s["cases"][0].clone();
    Run {
        e: e_of(&case),
        late: case["late_commands"].as_u64().unwrap(),
        misses: case["deadline_misses"].as_u64().unwrap(),
        refused: s["refused_trials"].as_array().unwrap().len(),
        why: s["refused_trials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| format!("{} {}: {}", t["phase"], t["trial"], t["why"]))
            .collect(),
        steal: steal.since(),
    }
}

#[test]
fn a_slow_or_stuck_observer_never_disturbs_a_real_time_fleet() {
    real_time_test("a_slow_or_stuck_observer_never_disturbs_a_real_time_fleet", || {
        let dir = tempfile::tempdir().unwrap();
        let none = Arc::new(Seen::default());
        let base = run(dir.path(), "obs-none", Watcher::None, &none);
        let slow_seen = Arc::new(Seen::default());
        let slow = run(dir.path(), "obs-slow", Watcher::Slow(Duration::from_millis(2)), &slow_seen);
        let stuck = run(dir.path(), "obs-stuck", Watcher::Stuck, &Arc::new(Seen::default()));
        // 6 trials of 2 s at 1 kHz, plus the identification trials.
        let ticks = 6 * 2000;
        eprintln!(
            "late commands / deadline misses / E(6) / refused: none {} / {} / {:.3e} / {}; slow {} / {} / {:.3e} / {} (saw {} states, lost {}); stuck {} / {} / {:.3e} / {}",
            base.late,
            base.misses,
            base.e[5],
            base.refused,
            slow.late,
            slow.misses,
            slow.e[5],
            slow.refused,
            slow_seen.states.load(Ordering::Relaxed),
            slow_seen.lost.load(Ordering::Relaxed),
            stuck.late,
            stuck.misses,
            stuck.e[5],
            stuck.refused,
        );
        for (what, r) in [("slow", &slow), ("stuck", &stuck)] {
            let figures = format!(
                "{what} observer: {} late commands, {} deadline misses, {} trials refused {:?} ({}); without one {}, \
                 {}, {} {:?} ({})",
                r.late, r.misses, r.refused, r.why, r.steal, base.late, base.misses, base.refused, base.why, base.steal
            );
            // A watcher that pushed back would make most commands late: every attempt of a trial
            // past the admission's 20 %, refused until the run stops (asserted above: it did not).
            // What is left is the machine's noise, which the same unwatched run shows by itself on
            // 2 shared cores: 135 to 1550 late commands of its 12,000 and 0 to 7 refused trials in
            // four runs of one day; one watched run here had 8 refused against 0 unwatched
            // (1275 late commands against 835). So: within 2x of the unwatched run plus 5 % of the
            // ticks, and the refused trials are reported (their bounds and the host's steal), not
            // compared.
            let bound = 2 * base.late + ticks / 20;
            assert!(r.late <= bound, "too many late commands: {figures}");
            assert!(r.misses <= 2 * base.misses + ticks / 100, "too many deadline misses: {figures}");
            assert!(r.e[5] < 0.5 * r.e[0], "{what} observer: learning did not halve E: {:?}", r.e);
            assert!(r.e[5] < 2.0 * base.e[5] + 1e-3, "{what} observer: E(6) {:e} against {:e}", r.e[5], base.e[5]);
            eprintln!("{figures}");
        }
        // The slow observer saw states and counts what it lost from the gaps in `seq`. At 2 ms a state
        // it takes at most half of the 1 kHz stream; how much of the rest is dropped (a gap) rather
        // than still buffered in the link when the fleet ends depends on the transport's buffers, so
        // the count is reported, not bounded below.
        let (states, lost) = (slow_seen.states.load(Ordering::Relaxed), slow_seen.lost.load(Ordering::Relaxed));
        assert!(states > 1000, "the slow observer saw {states} states");
        // Identification (3 trials of at most 4500 ticks) and 6 learning trials of 2000 ticks: no more
        // than were sent.
        assert!(states + lost <= 3 * 4500 + 6 * 2000, "more states seen and lost than were sent: {states} + {lost}");
    });
}
