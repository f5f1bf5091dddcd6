//! `pliant bench --fleet` and `pliant bench --record` end to end (a smoke test: it runs and reports every figure; speeds are
//! the benchmark's business, not a test's).

use super::support::{pliant, stderr, stdout};

#[test]
fn fleet_bench_reports_every_figure() {
    let o = pliant(&["bench", "--fleet", "--quick", "--seconds", "1"]);
    let text = stdout(&o);
    assert!(o.status.success(), "{text}\n{}", stderr(&o));
    for row in [
        "tcp: raw zenoh, 64 B",
        "tcp: agent path, Sensor -> Motor",
        "tcp: agent / raw on this link",
        "quic + access control (authenticated fleet): agent path, Sensor -> Motor",
        "quic + access control (authenticated fleet): agent path / raw tcp",
        "1 joints (exp1.toml, 2000 ticks): tick p50 / p99 / max",
        "authenticated (quic + access control), 3 joints: p50 tick in raw round trips",
        "3 joints: p50 tick in raw round trips; real-time factor",
        "tick-start lateness p50 / p99 / max",
        "deadline misses",
        "state messages lost (of joints x ticks)",
        "1 robots, 3 joints: misses, late commands, states lost",
        "largest number of joints",
    ] {
        assert!(text.contains(row), "missing `{row}` in:\n{text}");
    }
    let o = pliant(&["bench", "--fleet", "--seconds", "0"]);
    assert!(!o.status.success() && stderr(&o).contains("--seconds must be a positive number"), "{}", stderr(&o));
}

#[test]
fn record_bench_reports_every_figure() {
    let o = pliant(&["bench", "--record", "3"]);
    let text = stdout(&o);
    assert!(o.status.success(), "{text}\n{}", stderr(&o));
    for row in ["samples per joint", "missing per joint        [0,0,0]", "ticks without a row      0", "recorder CPU"] {
        assert!(text.contains(row), "missing `{row}` in:\n{text}");
    }
    let o = pliant(&["bench", "--record", "-1"]);
    assert!(!o.status.success(), "{}", stdout(&o));
}

#[test]
fn qbmove_bench_reports_every_figure() {
    let o = pliant(&["bench", "--qbmove", "--quick"]);
    let text = stdout(&o);
    assert!(o.status.success(), "{text}\n{}", stderr(&o));
    for row in [
        "1 device(s), configs/exp1.toml",
        "3 device(s), configs/exp2-3dof.toml",
        "wire floor      135 us a tick (27 bytes x 5 us)",
        "wire floor      405 us a tick (81 bytes x 5 us)",
        "paced 1000 Hz",
        "paced 500 Hz",
        "x ROS's default 100 Hz",
    ] {
        assert!(text.contains(row), "missing `{row}` in:\n{text}");
    }
}
