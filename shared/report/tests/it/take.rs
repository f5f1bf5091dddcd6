#![allow(clippy::unwrap_used)]
//! Kinesthetic takes: written by `TakeWriter`, read back by `read_take` (whole, cut short by a
//! crash, damaged) and by the `mcap` package for Python.

use pliant_msgs::HandSample;
use pliant_report::take::{
    read_take, take_joint_topic, Segment, TakeMeta, TakeRow, TakeSettings, TakeWriter, HAND_TOPIC, POSE_TOPIC,
    SEGMENT_TOPIC, TAKE_METADATA, TRIM_TOPIC,
};
use pliant_report::{read_run_log, ReportError};
use std::path::Path;

fn meta() -> TakeMeta {
    let geometry = pliant_model::delta::DeltaGeometry::qb_delta();
    TakeMeta {
        robot_file: "configs/teach.toml".into(),
        robot_toml: "[robot]\nkind = \"delta\"\n".into(),
        robot_kind: "delta".into(),
        geometry: serde_json::to_value(geometry).unwrap(),
        joints: 3,
        dt_s: 1e-3,
        fleet: "local".into(),
        robot: "robot0".into(),
        settings: TakeSettings::default(),
        pliant_version: "test".into(),
    }
}

/// Still 1 s, a 2 s motion, still 1 s (a pause), a 2 s motion, still 2 s; joint angles around
/// 0.7 rad; a hand sample every tick of the motions.
fn rows() -> Vec<TakeRow> {
    let mut rows = Vec::new();
    for k in 0..8000u64 {
        let t = k as f64 * 1e-3;
        let phase = if (1.0..3.0).contains(&t) {
            t - 1.0
        } else if (4.0..6.0).contains(&t) {
            t - 2.0
        } else if t < 1.0 {
            0.0
        } else if t < 4.0 {
            2.0
        } else {
            4.0
        };
        let q: Vec<f64> = (0..3).map(|i| 0.7 + 0.1 * (std::f64::consts::PI * phase / 2.0 + i as f64).sin()).collect();
        let moving = (1.0..3.0).contains(&t) || (4.0..6.0).contains(&t);
        rows.push(TakeRow {
            seq: 1000 + k,
            t_s: 1.0 + t,
            qd_rad_per_s: vec![0.0; 3],
            r_rad: q.clone(),
            d_rad: vec![0.0; 3],
            q_rad: q,
            hand: moving.then_some(HandSample {
                seq: 1000 + k,
                t_s: t,
                target_m: [0.0, 0.0, -0.15],
                ee_m: [0.0, 0.0, -0.15],
                force_n: [0.3, 0.4, 0.0],
            }),
        });
    }
    rows
}

fn delta_fk() -> pliant_report::take::ForwardKinematics {
    let g = pliant_model::delta::DeltaGeometry::qb_delta();
    Box::new(move |q| g.forward([q[0], q[1], q[2]]).ok())
}

fn write_take(path: &Path) -> pliant_report::take::TakeSummary {
    let mut w = TakeWriter::create(path, meta(), delta_fk()).unwrap();
    for r in rows() {
        w.push(r).unwrap();
    }
    w.mark(3.5, Segment::Stiff).unwrap();
    w.finish().unwrap()
}

#[test]
fn a_take_round_trips_trimmed_and_segmented_with_every_channel_schema() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.mcap");
    let summary = write_take(&path);
    assert_eq!(summary.rows_seen, 8000);
    // Trimmed to the motion: from about 2 s less the 0.2 s margin to 7 s plus it.
    let (a, b) = summary.trim.unwrap();
    assert!((a - 1.8).abs() < 0.06 && (b - 7.2).abs() < 0.12, "{a}..{b}");
    assert!(summary.rows_written < 6000, "{}", summary.rows_written);
    let t = read_take(&path, false).unwrap();
    assert!(t.complete);
    assert_eq!(t.meta, meta());
    assert_eq!(t.rows.len() as u64, summary.rows_written);
    assert_eq!(t.trim, summary.trim);
    // The mark at 3.5 s labels the second motion stiff; the first is the default soft.
    let labels: Vec<Segment> = t.segments.iter().map(|s| s.segment).collect();
    assert_eq!(labels, [Segment::Soft, Segment::Stiff]);
    assert_eq!(t.segment_at(2.0), Some(Segment::Soft));
    assert_eq!(t.segment_at(5.0), Some(Segment::Stiff));
    // The pose is the forward kinematics of the joints; the hand's force is its norm.
    let g = pliant_model::delta::DeltaGeometry::qb_delta();
    let r = &t.rows[100];
    assert_eq!(t.pose_m[100], g.forward([r.q_rad[0], r.q_rad[1], r.q_rad[2]]).unwrap());
    let hand = t.hand_force_n().unwrap();
    assert!((hand.max_n - 0.5).abs() < 1e-12 && hand.samples > 3900, "{hand:?}");
    // Every message has its channel's JSON Schema.
    let raw = read_run_log(&path).unwrap();
    assert!(raw.metadata.contains_key(TAKE_METADATA));
    let topics = [
        take_joint_topic(0),
        take_joint_topic(2),
        POSE_TOPIC.into(),
        HAND_TOPIC.into(),
        SEGMENT_TOPIC.into(),
        TRIM_TOPIC.into(),
    ];
    for topic in topics {
        let c = &raw.channels[&topic];
        assert_eq!((c.schema_encoding.as_str(), c.message_encoding.as_str()), ("jsonschema", "json"), "{topic}");
        assert!(c.count > 0, "{topic}");
        let required: Vec<&str> =
            c.schema["required"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        for m in raw.messages.iter().filter(|m| m.topic == topic) {
            for key in &required {
                assert!(m.json.get(key).is_some(), "{topic}: {key} missing");
            }
        }
    }
    // The partial file is gone, renamed.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn a_take_cut_short_reads_with_recover_up_to_its_last_chunk_and_damage_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.mcap");
    let mut w = TakeWriter::create(&path, meta(), delta_fk()).unwrap();
    let all = rows();
    for r in all.iter().take(5000).cloned() {
        w.push(r).unwrap();
    }
    // A crash now: the file holds what the chunks so far hold.
    let crashed = dir.path().join("crashed.mcap");
    std::fs::copy(w.partial_path(), &crashed).unwrap();
    drop(w);
    let err = read_take(&crashed, false).unwrap_err().to_string();
    assert!(err.contains("crashed.mcap") && err.contains("--recover"), "{err}");
    let t = read_take(&crashed, true).unwrap();
    assert!(!t.complete);
    // Chunks end every 0.5 s of take time: at most that much of what was written is lost.
    let last = t.rows.last().unwrap().t_s;
    assert!(last > 6.0 - 0.5 - 1e-9 && last <= 6.0, "last row at {last} s");
    // Worked out again from the rows: the first motion, no second one yet.
    let (a, _) = t.trim.unwrap();
    assert!((a - 1.8).abs() < 0.06, "{a}");
    assert_eq!(t.segments.len(), 2, "{:?}", t.segments);

    // A byte flipped inside a chunk, a file that is not MCAP, a run log: errors naming the file.
    let good = dir.path().join("good.mcap");
    write_take(&good);
    let mut bytes = std::fs::read(&good).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0xff;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let err = read_take(&damaged, false).unwrap_err();
    assert!(matches!(err, ReportError::Take { .. }) && err.to_string().contains("damaged.mcap"), "{err}");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"t_s,x_m\n0,0\n").unwrap();
    assert!(read_take(&junk, false).unwrap_err().to_string().contains("not an MCAP file"));
}

#[test]
fn python_mcap_reads_the_take_when_installed() {
    let py = std::env::var("PLIANT_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = std::process::Command::new(&py).args(["-c", "import mcap"]).output();
    if !probe.is_ok_and(|o| o.status.success()) {
        eprintln!(
            "SKIPPED python_mcap_reads_the_take_when_installed: `{py} -c \"import mcap\"` failed \
             (Python or its `mcap` package is absent; set PLIANT_PYTHON to a python with `pip install mcap`)"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("take.mcap");
    write_take(&path);
    let script = r#"
import json, sys
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    for schema, channel, message in reader.iter_messages():
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        body = json.loads(message.data)
        for key in json.loads(schema.data)["required"]:
            assert key in body, (channel.topic, key)
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
print(json.dumps({"counts": counts, "kind": meta["pliant_take"]["robot_kind"]}))
"#;
    let out = std::process::Command::new(&py).args(["-c", script]).arg(&path).output().unwrap();
    assert!(out.status.success(), "python reader failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["kind"], "delta");
    let raw = read_run_log(&path).unwrap();
    for (topic, c) in &raw.channels {
        assert_eq!(report["counts"][topic].as_u64().unwrap_or(0), c.count, "{topic}");
    }
}

/// A damaged byte anywhere (here: every 1/400th of the file, set to 0xff, which makes any length
/// field it lands in huge) is an error or a recovered prefix, never an abort: every record length
/// is bounded by the file's size, and chunk headers are checked before anything is decompressed.
#[test]
fn damage_anywhere_is_an_error_never_an_abort() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    write_take(&good);
    let bytes = std::fs::read(&good).unwrap();
    let damaged = dir.path().join("damaged.mcap");
    for pos in (8..bytes.len()).step_by((bytes.len() / 400).max(1)) {
        let mut b = bytes.clone();
        b[pos] = 0xff;
        std::fs::write(&damaged, &b).unwrap();
        let _ = read_take(&damaged, false);
        let _ = read_take(&damaged, true);
    }
}
