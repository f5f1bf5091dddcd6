//! MCAP run logs (`pliant run --log`): a small Experiment 1 run through `Logging<InProcess>`,
//! read back with the `mcap` crate (and with Python's `mcap` package when it is installed), a
//! truncated file, a synthetic trace with contact forces, and (ignored) the overhead of logging a
//! 100-trial run.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use pliant_control::TrialLog;
use pliant_experiment::{load, run_with, Experiment, InProcess, Quiet, RunResult, TrialKind, TrialPlan, TrialTrace};
use pliant_model::SampledProfile;
use pliant_report::run_log::{joint_topic, CONTACT_TOPIC, TRIAL_TOPIC};
use pliant_report::{read_run_log, read_run_log_with, Logging, ReadOptions, RunLog, RunLogMeta, RunLogSummary};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn exp1(max_iterations: usize, cases: usize) -> Experiment {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/exp1.toml");
    let mut e = load(&path).unwrap();
    e.stop.max_iterations = max_iterations;
    e.cases.truncate(cases);
    e.impact = None;
    e
}

/// Runs `e` with a run log at `path`.
fn logged_run(e: &Experiment, path: &Path) -> (RunResult, RunLogSummary) {
    let log = RunLog::create(path, RunLogMeta::of(e)).unwrap();
    let mut executor = Logging::new(InProcess::new(e).unwrap(), log);
    let result = run_with(e, &Quiet, &mut executor).unwrap();
    let (_, summary) = executor.finish();
    (result, summary.unwrap())
}

fn json_type_ok(ty: &Value, v: &Value) -> bool {
    match ty {
        Value::Array(types) => types.iter().any(|t| json_type_ok(t, v)),
        Value::String(t) => match t.as_str() {
            "string" => v.is_string(),
            "integer" => v.is_u64() || v.is_i64(),
            "number" => v.is_number(),
            "array" => v.is_array(),
            "object" => v.is_object(),
            "null" => v.is_null(),
            "boolean" => v.is_boolean(),
            _ => false,
        },
        _ => false,
    }
}

/// Checks `message` against `schema` by hand: every required key present with the type the
/// schema gives it (and array items' types), no key the schema does not know.
fn check_against_schema(topic: &str, schema: &Value, message: &Value) {
    let props = schema["properties"].as_object().unwrap();
    let object = message.as_object().unwrap();
    for key in schema["required"].as_array().unwrap() {
        let key = key.as_str().unwrap();
        let v = object.get(key).unwrap_or_else(|| panic!("{topic}: message lacks `{key}`: {message}"));
        let p = &props[key];
        assert!(json_type_ok(&p["type"], v), "{topic}: `{key}` = {v} is not of type {}", p["type"]);
        if let (Some(items), Some(values)) = (p.get("items"), v.as_array()) {
            assert!(values.iter().all(|x| json_type_ok(&items["type"], x)), "{topic}: `{key}` items: {v}");
        }
    }
    for key in object.keys() {
        assert!(props.contains_key(key), "{topic}: `{key}` is not in the schema");
    }
}

#[test]
fn a_small_exp1_run_logs_every_trial_on_documented_channels() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("logs/run.mcap");
    let e = exp1(3, 2);
    let (result, summary) = logged_run(&e, &path);
    assert_eq!(summary.path, path);
    // Only the final file is left: the `.partial` one was renamed.
    let names: Vec<String> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|f| f.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["run.mcap"]);

    let log = read_run_log(&path).unwrap();
    assert!(log.complete && log.stopped.is_none());
    let meta = &log.metadata["pliant"];
    assert_eq!(meta["experiment"], "exp1");
    assert_eq!(meta["robot_kind"], "chain");
    assert_eq!(meta["joints"], "1");
    assert_eq!(meta["dt_s"], "0.001");
    assert!(meta["config"].ends_with("exp1.toml"));
    assert!(Path::new(&meta["config"]).is_absolute(), "{}", meta["config"]);
    assert_eq!(meta["pliant_version"], env!("CARGO_PKG_VERSION"));

    // Channels: one per joint and the trial channel; no obstacles, so no contact channel.
    let topics: Vec<&str> = log.channels.keys().map(String::as_str).collect();
    assert_eq!(topics, [joint_topic(0).as_str(), TRIAL_TOPIC]);
    for c in log.channels.values() {
        assert_eq!(c.schema_encoding, "jsonschema", "{}", c.topic);
        assert_eq!(c.message_encoding, "json", "{}", c.topic);
        assert!(c.schema["title"].as_str().unwrap().starts_with("pliant."), "{}", c.topic);
        for (key, p) in c.schema["properties"].as_object().unwrap() {
            assert!(p["description"].is_string() && p.get("type").is_some(), "{}: `{key}`", c.topic);
        }
    }
    let schemas: BTreeMap<&str, &Value> = log.channels.values().map(|c| (c.topic.as_str(), &c.schema)).collect();
    for m in &log.messages {
        check_against_schema(&m.topic, schemas[m.topic.as_str()], &m.json);
    }

    // Trials: every learning case's trial numbers are 1..=3, E is the run's E(k), the lengths
    // add up to the joint channel's count.
    let trials: Vec<&Value> = log.messages.iter().filter(|m| m.topic == TRIAL_TOPIC).map(|m| &m.json).collect();
    assert_eq!(summary.trials, trials.len());
    for case in &result.cases {
        let learning: Vec<&&Value> =
            trials.iter().filter(|t| t["case"] == case.name.as_str() && t["kind"] == "learning").collect();
        let numbers: Vec<u64> = learning.iter().map(|t| t["trial"].as_u64().unwrap()).collect();
        assert_eq!(numbers, [1, 2, 3], "case {}", case.name);
        for t in &learning {
            assert_eq!(t["kind"], "learning");
            assert_eq!(t["len"].as_u64().unwrap() as usize, e.grid.len);
            let k = t["trial"].as_u64().unwrap() as usize;
            let (logged, run) = (t["e_rad"].as_f64().unwrap(), case.e[k - 1]);
            assert!((logged - run).abs() <= 1e-12 * run.abs().max(1e-9), "E({k}) logged {logged}, run {run}");
        }
    }
    let identification = trials.iter().filter(|t| t["kind"] == "identification").count();
    assert!(identification > 0, "exp1 identifies its joint: its trials are logged too");
    // (case, kind, trial) names each trial once (issue 24): a case's identification trials carry
    // its name, not a shared "identification".
    let mut keys = std::collections::BTreeSet::new();
    for t in &trials {
        let key = (t["case"].as_str().unwrap(), t["kind"].as_str().unwrap(), t["trial"].as_u64().unwrap());
        assert!(keys.insert(key), "trial {key:?} is logged twice");
        assert!(result.cases.iter().any(|c| c.name == key.0), "trial {key:?} names no case");
    }
    for case in &result.cases {
        let ident = trials.iter().filter(|t| t["case"] == case.name.as_str() && t["kind"] == "identification").count();
        assert_eq!(ident, 3, "case {}: two holds and one step", case.name);
    }
    assert_eq!(trials.len(), identification + 3 * result.cases.len());
    let ticks: u64 = trials.iter().map(|t| t["len"].as_u64().unwrap()).sum();
    assert_eq!(log.channels[&joint_topic(0)].count, ticks);
    assert_eq!(log.channels[TRIAL_TOPIC].count, trials.len() as u64);
    assert_eq!(summary.messages, ticks + trials.len() as u64);

    // Log times: never decreasing in file order, strictly increasing on each joint channel; a
    // trial starts when the one before ended plus 1 s; ticks are dt apart; t_s is trial-relative.
    let mut last_by_topic: BTreeMap<&str, u64> = BTreeMap::new();
    let mut last = 0;
    let (mut trial_start, mut expected_start) = (0u64, 0u64);
    for m in &log.messages {
        assert!(m.log_time_ns >= last, "log time went back at {m:?}");
        last = m.log_time_ns;
        if m.topic == TRIAL_TOPIC {
            assert_eq!(m.log_time_ns, expected_start);
            trial_start = m.log_time_ns;
            expected_start += m.json["len"].as_u64().unwrap() * 1_000_000 + 1_000_000_000;
        } else {
            let j = m.json["seq"].as_u64().unwrap();
            assert_eq!(m.log_time_ns, trial_start + j * 1_000_000);
            assert!((m.json["t_s"].as_f64().unwrap() - j as f64 * 1e-3).abs() < 1e-12);
            let r = m.json["r_rad"].as_f64().unwrap() - m.json["r_ff_rad"].as_f64().unwrap();
            assert_eq!(m.json["feedback_rad"].as_f64().unwrap(), r);
            assert!(m.json["q_true_rad"].is_number(), "the simulator reports its true positions");
            if let Some(prev) = last_by_topic.insert(m.topic.as_str(), m.log_time_ns) {
                assert!(m.log_time_ns > prev, "{}: log time {} after {prev}", m.topic, m.log_time_ns);
            }
        }
    }

    // The logged motion is the run's: the last learning trial of the last case.
    let case = result.cases.last().unwrap();
    let last_trial: Vec<&Value> = log
        .messages
        .iter()
        .filter(|m| {
            m.topic == joint_topic(0)
                && m.json["case"] == case.name.as_str()
                && m.json["kind"] == "learning"
                && m.json["trial"] == 3
        })
        .map(|m| &m.json)
        .collect();
    assert_eq!(last_trial.len(), e.grid.len);
    for (j, m) in last_trial.iter().enumerate() {
        assert_eq!(m["q_rad"].as_f64().unwrap(), case.last_trial.logs[0].q[j]);
        assert_eq!(m["r_ff_rad"].as_f64().unwrap(), case.last_trial.feedforward[0][j]);
        assert_eq!(m["qhat_rad"].as_f64().unwrap(), e.references[0].value[j]);
        assert_eq!(m["d_rad"].as_f64().unwrap(), case.stiffness[0][j]);
    }
}

#[test]
fn a_truncated_log_is_rejected_naming_the_file_or_read_up_to_its_last_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let e = exp1(3, 1);
    logged_run(&e, &path);
    let whole = read_run_log(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();

    // A plain read refuses it, naming the file.
    let err = read_run_log(&cut).unwrap_err().to_string();
    assert!(err.contains("cut.mcap") && err.contains("truncated"), "{err}");

    // Summary-less reading recovers the whole trials before the cut (one chunk per trial).
    let options = ReadOptions { recover_truncated: true, ..ReadOptions::default() };
    let part = read_run_log_with(&cut, &options).unwrap();
    assert!(!part.complete);
    assert!(part.stopped.as_deref().unwrap().contains("ends early"), "{:?}", part.stopped);
    assert_eq!(part.metadata, whole.metadata);
    let trials: Vec<&Value> = part.messages.iter().filter(|m| m.topic == TRIAL_TOPIC).map(|m| &m.json).collect();
    let ticks: u64 = trials.iter().map(|t| t["len"].as_u64().unwrap()).sum();
    let joint = &part.channels[&joint_topic(0)];
    assert!(!trials.is_empty() && trials.len() < whole.channels[TRIAL_TOPIC].count as usize);
    assert_eq!(joint.count, ticks, "only whole trials are recovered");
    assert_eq!(part.messages[..], whole.messages[..part.messages.len()]);
    // The whole file read the same way is complete.
    assert!(read_run_log_with(&path, &options).unwrap().complete);

    // Not MCAP at all, an empty file, a missing one: errors naming the file.
    let garbage = dir.path().join("garbage.mcap");
    std::fs::write(&garbage, b"this is not an MCAP file at all").unwrap();
    for (file, what) in [(&garbage, "not an MCAP file"), (&dir.path().join("missing.mcap"), "I/O error")] {
        let err = read_run_log(file).unwrap_err().to_string();
        assert!(err.contains(&file.file_name().unwrap().to_string_lossy().into_owned()) && err.contains(what), "{err}");
    }
    // A flipped byte in the middle of a chunk fails its CRC.
    let index = &mcap::Summary::read(&bytes).unwrap().unwrap().chunk_indexes[1];
    let mut damaged = bytes.clone();
    damaged[(index.chunk_start_offset + index.chunk_length / 2) as usize] ^= 0x55;
    let bad = dir.path().join("damaged.mcap");
    std::fs::write(&bad, &damaged).unwrap();
    let err = read_run_log(&bad).err().map(|e| e.to_string()).expect("a damaged file was read");
    assert!(err.contains("damaged.mcap"), "{err}");
}

fn plan<'a>(
    trial: usize,
    kind: TrialKind,
    references: &'a [SampledProfile],
    stiffness: &'a [Vec<f64>],
    q0: &'a [f64],
) -> TrialPlan<'a> {
    TrialPlan {
        case: "synthetic",
        case_index: 0,
        kind,
        trial,
        episode: 0,
        tables: &[],
        gains: &[],
        references,
        stiffness,
        q0,
        dt_s: 0.01,
    }
}

#[test]
fn contact_forces_and_missing_truths_are_logged_from_a_synthetic_trace() {
    const N: usize = 5;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("delta.mcap");
    let meta = RunLogMeta {
        config: "configs/exp4.toml".into(),
        experiment: "synthetic".into(),
        robot_kind: "delta".into(),
        joints: 2,
        dt_s: 0.01,
        pliant_version: "test".into(),
    };
    let mut log = RunLog::create(&path, meta).unwrap();
    assert!(log.partial_path().exists() && !path.exists(), "written under a temporary name");
    let references: Vec<SampledProfile> = (0..2)
        .map(|i| SampledProfile { value: vec![0.1 * i as f64; N], rate: vec![0.0; N], accel: vec![0.0; N] })
        .collect();
    let stiffness = vec![vec![0.2; N]; 2];
    let q0 = [0.0, 0.1];
    let trace = TrialTrace {
        logs: (0..2).map(|_| TrialLog { q: vec![0.05; N], qd: vec![0.0; N], r: vec![0.3; N] }).collect(),
        feedforward: vec![vec![0.25; N]; 2],
        // No true positions (as from a real robot), two obstacles.
        obstacle_force_n: vec![vec![0.0, 1.0, 2.0, 0.0, 0.0], vec![0.0; N]],
        clamped_ticks: 2,
        ..TrialTrace::default()
    };
    log.record(&plan(1, TrialKind::Identification, &references, &stiffness, &q0), &trace).unwrap();
    log.record(&plan(1, TrialKind::Learning, &references, &stiffness, &q0), &trace).unwrap();
    let summary = log.finish().unwrap();
    assert_eq!((summary.trials, summary.messages), (2, 2 * (1 + 3 * N as u64)));
    assert!(std::fs::read_dir(dir.path()).unwrap().count() == 1, "the .partial file was renamed");

    let back = read_run_log(&path).unwrap();
    assert_eq!(back.metadata["pliant"]["robot_kind"], "delta");
    let contact = &back.channels[CONTACT_TOPIC];
    assert_eq!((contact.count, contact.schema_encoding.as_str()), (2 * N as u64, "jsonschema"));
    for m in &back.messages {
        check_against_schema(&m.topic, &back.channels[&m.topic].schema, &m.json);
    }
    let forces: Vec<&Value> = back.messages.iter().filter(|m| m.topic == CONTACT_TOPIC).map(|m| &m.json).collect();
    assert_eq!(forces[2]["force_n"], serde_json::json!([2.0, 0.0]));
    assert_eq!(forces[N]["kind"], "learning");
    let second_trial_start = back.messages.iter().filter(|m| m.topic == TRIAL_TOPIC).nth(1).unwrap().log_time_ns;
    assert_eq!(second_trial_start, N as u64 * 10_000_000 + 1_000_000_000);
    let joint1 = back.messages.iter().find(|m| m.topic == joint_topic(1)).unwrap();
    assert!(joint1.json["q_true_rad"].is_null());
    assert!((joint1.json["feedback_rad"].as_f64().unwrap() - 0.05).abs() < 1e-15);
    let t = &back.messages.iter().find(|m| m.topic == TRIAL_TOPIC).unwrap().json;
    assert_eq!((t["kind"].as_str(), t["clamped_ticks"].as_u64()), (Some("identification"), Some(2)));
    assert!((t["e_per_joint_rad"][1].as_f64().unwrap() - 0.05).abs() < 1e-15);
}

#[test]
fn a_log_dropped_without_finish_leaves_only_its_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crashed.mcap");
    let e = exp1(1, 1);
    let mut executor = Logging::new(InProcess::new(&e).unwrap(), RunLog::create(&path, RunLogMeta::of(&e)).unwrap());
    run_with(&e, &Quiet, &mut executor).unwrap();
    let partial: PathBuf = executor.log().partial_path().to_path_buf();
    assert_eq!(partial, dir.path().join(format!("crashed.mcap.partial-{}", std::process::id())));
    drop(executor);
    assert!(!path.exists(), "no file under the final name");
    let part =
        read_run_log_with(&partial, &ReadOptions { recover_truncated: true, keep: Some(&|_, _| false) }).unwrap();
    assert!(part.channels[TRIAL_TOPIC].count > 0 && part.messages.is_empty());
}

fn python() -> String {
    std::env::var("PLIANT_PYTHON").unwrap_or_else(|_| "python3".into())
}

const PY_READER: &str = r#"
import json, sys
from mcap.reader import make_reader
counts = {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    for schema, channel, message in reader.iter_messages():
        assert schema.encoding == "jsonschema", schema.encoding
        assert channel.message_encoding == "json", channel.message_encoding
        body = json.loads(message.data)
        for key in json.loads(schema.data)["required"]:
            assert key in body, (channel.topic, key)
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
print(json.dumps({"counts": counts, "experiment": meta["pliant"]["experiment"]}))
"#;

#[test]
fn python_mcap_reads_the_log_when_installed() {
    let py = python();
    let probe = std::process::Command::new(&py).args(["-c", "import mcap"]).output();
    match probe {
        Ok(out) if out.status.success() => {}
        _ => {
            eprintln!(
                "SKIPPED python_mcap_reads_the_log_when_installed: `{py} -c \"import mcap\"` failed \
                 (Python or its `mcap` package is absent; set PLIANT_PYTHON to a python with `pip install mcap`)"
            );
            return;
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let e = exp1(2, 1);
    logged_run(&e, &path);
    let rust = read_run_log_with(&path, &ReadOptions { keep: Some(&|_, _| false), ..ReadOptions::default() }).unwrap();
    let out = std::process::Command::new(&py).args(["-c", PY_READER]).arg(&path).output().unwrap();
    assert!(out.status.success(), "python reader failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["experiment"], "exp1");
    let counts = report["counts"].as_object().unwrap();
    assert_eq!(counts.len(), rust.channels.len());
    for (topic, c) in &rust.channels {
        assert_eq!(counts[topic].as_u64(), Some(c.count), "{topic}");
    }
}

fn timed(mut f: impl FnMut()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64()
}

/// `cargo test -p pliant-report --test it -- --ignored --nocapture overhead`: a 100-trial
/// Experiment 1 run (its first case, identification included, no impact phase; with
/// `PLIANT_BENCH_FULL=1` the whole config: 3 cases, PII tuning, impact) in process, without a
/// run log, with an LZ4 one and with an uncompressed one (the log's `finish` included),
/// alternately, `PLIANT_BENCH_REPEATS` times (default 3); medians.
#[test]
#[ignore = "timing: run by hand"]
fn overhead_of_a_100_trial_exp1_run_log() {
    let full = std::env::var("PLIANT_BENCH_FULL").is_ok_and(|v| v == "1");
    let e = if full {
        load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/exp1.toml")).unwrap()
    } else {
        exp1(100, 1)
    };
    let repeats: usize = std::env::var("PLIANT_BENCH_REPEATS").ok().and_then(|s| s.parse().ok()).unwrap_or(3);
    let dir = tempfile::tempdir().unwrap();
    let mut times = [Vec::new(), Vec::new(), Vec::new()];
    let mut last = [None, None];
    for k in 0..repeats {
        times[0].push(timed(|| {
            let mut executor = InProcess::new(&e).unwrap();
            run_with(&e, &Quiet, &mut executor).unwrap();
        }));
        for (c, compress) in [true, false].into_iter().enumerate() {
            let path = dir.path().join(format!("run{k}-{compress}.mcap"));
            times[c + 1].push(timed(|| {
                let log = RunLog::create_with(&path, RunLogMeta::of(&e), compress).unwrap();
                let mut executor = Logging::new(InProcess::new(&e).unwrap(), log);
                run_with(&e, &Quiet, &mut executor).unwrap();
                last[c] = Some(executor.finish().1.unwrap());
            }));
            std::fs::remove_file(&path).unwrap();
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let plain = median(&mut times[0]);
    let what = if full { "exp1 as configured (3 cases, PII, impact)" } else { "exp1, 1 case x 100 learning trials" };
    println!("{what}, {repeats} runs each: without log {plain:.3} s");
    for (c, label) in ["LZ4", "uncompressed"].into_iter().enumerate() {
        let t = median(&mut times[c + 1]);
        let s = last[c].as_ref().unwrap();
        println!(
            "  with {label} log {t:.3} s: +{:.1}% ({} trials, {} messages, {:.1} MB)",
            100.0 * (t / plain - 1.0),
            s.trials,
            s.messages,
            s.bytes as f64 / 1e6
        );
    }
}
