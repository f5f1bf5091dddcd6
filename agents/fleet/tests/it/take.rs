//! A kinesthetic take in one process: the plant node free-running in real time with the scripted
//! hand (configs/teach.toml), its three joint agents, and the take recorder, each on its own peer.

use crate::support::{root, InProcessRobot};
use crate::wall_clock::real_time_test;
use pliant_fleet::actuators::Clock;
use pliant_fleet::plant::FreeRun;
use pliant_fleet::recorder::{take, TakeNotice, TakePlan};
use pliant_msgs::{AgentMode, Keys, ModeRequest};
use pliant_report::take::{read_take, TakeMeta, TakeSettings};
use std::sync::Arc;

#[test]
fn a_real_time_take_in_one_process_records_every_joint_while_the_hand_moves_the_robot() {
    real_time_test("a_real_time_take_in_one_process_records_every_joint_while_the_hand_moves_the_robot", || {
        let dir = tempfile::tempdir().expect("tempdir");
        let config = root().join("configs/teach.toml");
        let e = Arc::new(pliant_experiment::load(&config).expect("teach.toml loads"));
        let joints = e.dof();
        assert_eq!(joints, 3);
        let hand_csv = std::fs::read_to_string(root().join("configs/teach/hand.csv")).expect("the hand path");
        let hand = pliant_sim::HandPath::from_csv(&hand_csv).expect("the hand path parses");
        let free = FreeRun { hand: Some((hand, pliant_sim::HandParams::default())) };

        let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
        let _guard = rt.enter();
        let keys = Keys::new("it-take", "robot0").expect("keys");
        let fleet = InProcessRobot::start(&rt, &e, &keys, Clock::Realtime, Some(free));
        let recorder = fleet.client.clone();

        let delta = e.robot.delta().expect("a Delta");
        let meta = TakeMeta {
            robot_file: config.display().to_string(),
            robot_toml: std::fs::read_to_string(&config).expect("teach.toml"),
            robot_kind: e.robot.kind().into(),
            geometry: serde_json::to_value(delta.geometry).expect("the geometry as JSON"),
            joints,
            dt_s: e.grid.dt_s,
            fleet: "it-take".into(),
            robot: "robot0".into(),
            settings: TakeSettings::default(),
            pliant_version: env!("CARGO_PKG_VERSION").into(),
        };
        let robot = e.robot.clone();
        let plan = TakePlan {
            out: dir.path().join("take.mcap"),
            mode: Some(ModeRequest { mode: AgentMode::Teach, d_rad: None, ramp_s: 0.2 }),
            hold_d_rad: 0.0,
            ramp_s: 0.2,
            wait_start: false,
            seconds: Some(3.0),
        };
        let (_no_signal, never) = tokio::sync::watch::channel(false);
        let mut notices = Vec::new();
        let outcome = rt
            .block_on(take(
                &recorder,
                &keys,
                meta,
                Box::new(move |q| robot.end_effector_m(q)),
                &plan,
                never,
                &mut |n| notices.push(n),
            ))
            .expect("the take");
        fleet.stop(&rt);

        assert_eq!(outcome.stopped_by, "--seconds reached");
        assert_eq!(notices.first(), Some(&TakeNotice::Switched(AgentMode::Teach)), "{notices:?}");
        assert_eq!(notices.last(), Some(&TakeNotice::BackInHold(0.0)), "{notices:?}");
        assert!(
            notices.iter().any(|n| matches!(n, TakeNotice::Progress { live_joints: 3, rows, .. } if *rows > 0)),
            "no progress with every joint live: {notices:?}"
        );
        // 3 s at 1 kHz: every joint's states came (a loaded machine may lose a few, which the take's
        // stats count and `pliant record` refuses; this test is of the recorder's path, not the load).
        assert!(outcome.summary.rows_seen > 2500, "{} rows seen", outcome.summary.rows_seen);
        assert!(outcome.stats.samples_per_joint.iter().all(|&n| n > 2500), "{:?}", outcome.stats.samples_per_joint);
        assert!(!outcome.hand_forces_n.is_empty(), "no hand samples");
        assert_eq!(outcome.rejected, 0);
        let report = outcome.report();
        assert_eq!(report["rows_written"], outcome.summary.rows_written);
        // The file is whole and holds what the outcome says.
        let read = read_take(&plan.out, false).expect("the take reads back");
        assert!(read.complete);
        assert_eq!(read.rows.len() as u64 + read.incomplete_rows, outcome.summary.rows_written);
        assert!(!dir
            .path()
            .read_dir()
            .expect("dir")
            .any(|f| f.is_ok_and(|f| f.file_name().to_string_lossy().contains("partial"))));
    });
}
