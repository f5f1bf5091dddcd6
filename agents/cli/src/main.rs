//! `pliant`: run the paper's experiments, replay inputs open loop, benchmark.
//!
//! This file holds the command line and its dispatch; each command's body lives in its own module
//! (`run_cmd`, `plan_cmd`, `fleet_cmd`, `bench_*`, ...).

mod bench;
mod bench_fleet;
mod bench_qbmove;
mod bench_record;
mod compare_cmd;
mod delta_cmd;
mod fleet_cmd;
mod limits;
mod plan_cmd;
mod qbmove_cmd;
mod record_cmd;
mod replay_cmd;
mod run_cmd;
mod secure_cmd;
mod transfer_cmd;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use pliant_experiment::{load, replay};
use std::path::PathBuf;
use std::process::ExitCode;

/// Soft robots that track precisely without being stiffened: decentralized iterative learning
/// control (Angelini, Della Santina et al., IEEE T-RO 2018) on a simulated qbmove robot.
#[derive(Debug, Parser)]
#[command(name = "pliant", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// How log lines (warnings and node events on stderr) are written: `text`, or `json` (one
    /// JSON object per line: `timestamp`, `level`, `target`, `fields`). Nodes started by `fleet
    /// up` inherit it. The commands' own progress and result lines stay text.
    #[arg(long, global = true, value_enum, env = "PLIANT_LOG_FORMAT", default_value = "text")]
    log_format: LogFormat,
}

/// `--log-format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Subcommand)]
enum QbmoveCommand {
    /// Lists the devices answering a PING on PORT, with their firmware, resolution, limits and
    /// max stiffness (JSON, one object per device).
    Scan {
        port: PathBuf,
        /// 2000000 (the qbmove's default) or 460800.
        #[arg(long, default_value_t = 2_000_000)]
        baud: u32,
        /// The highest id tried (from 1).
        #[arg(long, default_value_t = 255)]
        max_id: u8,
        /// How long to wait for each PING's reply, ms.
        #[arg(long, default_value_t = 5)]
        timeout_ms: u64,
    },
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run an experiment config: identification, learning for every case, impact phase; write
    /// summary.json, CSVs and plots to an output folder.
    ///
    /// Example: pliant run configs/exp1.toml
    Run {
        /// The experiment config (TOML), e.g. configs/exp1.toml.
        config: PathBuf,
        /// Output folder (default: out/<name of the experiment>). Replaced only once complete.
        #[arg(long)]
        out: Option<PathBuf>,
        /// No progress bars.
        #[arg(long, short)]
        quiet: bool,
        /// Also log every trial, tick by tick, to this MCAP file (channels in docs/outputs.md, "Run logs"):
        /// written as FILE.partial-<pid> and renamed when the run completes.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Compress the run log's chunks with LZ4 (about 2.2 times smaller, but compressing costs
        /// more than simulating: +105 % on Experiment 1 against +18 % uncompressed).
        #[arg(long, requires = "log")]
        log_lz4: bool,
        #[command(flatten)]
        limits: limits::LimitArgs,
    },
    /// The paper's offline law against the plant-inversion law (`[learning] law = "inversion"`)
    /// on the identical simulated plant, sensors and seeds, at the same online gains (the same
    /// delta): per case, E(1), the best E, the iterations to twice the encoder floor, the
    /// in-band contraction of each law, and the speed-up to a common E. Writes
    /// `<out>/compare.json` (default out/<name>-compare). Learning only (no impact phase).
    ///
    /// Example: pliant compare configs/exp1.toml --iterations 30
    Compare {
        /// The experiment config (TOML) to learn with both laws.
        config: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
        /// Trials per case and law (default: the config's max_iterations).
        #[arg(long)]
        iterations: Option<usize>,
        #[command(flatten)]
        limits: limits::LimitArgs,
    },
    /// Fits a robot's feedforward model from learned runs of several of its tasks: every case of
    /// every config is learned (learning only), and each joint fits the load its spring balances
    /// against its own motion on the last trial of every case (docs/method.md "Feedforward that carries
    /// over"). A config with `[learning] warm_start = "MODEL"` then starts from its prediction.
    ///
    /// Example: pliant train-ff --out chain3-ff.json configs/transfer/train-*.toml
    TrainFf {
        /// The model file to write (JSON, written whole).
        #[arg(long)]
        out: PathBuf,
        /// Configs of one robot (its tasks to train on).
        #[arg(required = true)]
        configs: Vec<PathBuf>,
        /// What each joint's model reads: `own` (its own motion only) or `coupled` (every
        /// joint's motion too: a chain's coupling gets coefficients of its own).
        #[arg(long, value_enum, default_value_t = ModelStructure::Coupled)]
        structure: ModelStructure,
        /// Held-out configs of the same robot: each is learned cold after the fit, and the
        /// model's residual torque on its last trials printed per joint (how well it explains a
        /// task it never saw).
        #[arg(long = "held-out", value_name = "CONFIG")]
        held_out: Vec<PathBuf>,
        #[command(flatten)]
        limits: limits::LimitArgs,
    },
    /// Regenerate the paper's figures: runs Experiments 1, 2 (1, 2, 3 joints) and 3 from their
    /// configs and writes Figures 3-6 and the Experiment 2 and 3 figures, one paper column wide,
    /// each as PNG (300 dpi), SVG and PDF.
    ///
    /// Example: pliant figures (writes docs/figures/*.png, .svg and .pdf, as docs/results.md shows them)
    Figures {
        /// Folder holding exp1.toml, exp2-1dof.toml, exp2-2dof.toml, exp2-3dof.toml, exp3.toml.
        #[arg(long, default_value = "configs")]
        configs: PathBuf,
        /// Where the figures go.
        #[arg(long, default_value = "docs/figures")]
        out: PathBuf,
    },
    /// Validate configs without running anything, and estimate each run's memory and work
    /// (refused over the limits, as `run` would refuse it).
    Check {
        /// One or more experiment configs.
        #[arg(required = true)]
        configs: Vec<PathBuf>,
        #[command(flatten)]
        limits: limits::LimitArgs,
    },
    /// Delta robot kinematics from the shell: `delta fk --q Q0,Q1,Q2` (rad) or `delta ik --p
    /// X,Y,Z` (m) prints the answer as JSON; frames and signs: `pliant_model::delta`.
    Delta {
        #[command(subcommand)]
        command: DeltaCommand,
    },
    /// Plans a Delta robot's demonstration: trajectory IK as a convex program (clarabel) into joint
    /// references at the control rate with their derivatives, and stiffness inputs from its
    /// annotations; writes OUT/plan.csv and OUT/plan.json (pliant_planner::plan) and the plots
    /// OUT/plan_path.* and OUT/plan_joints.*, and prints a JSON summary; with --config also
    /// OUT/learn.toml, that config learning the plan (`pliant run OUT/learn.toml`).
    ///
    /// Example: pliant plan configs/exp4/demo.csv --config configs/exp4.toml --out plan
    Plan {
        /// The demonstration: CSV with t_s,x_m,y_m,z_m and an optional segment column
        /// (stiff/soft), base frame of the Delta (pliant_planner::demo); or a take recorded by
        /// `pliant record` (.mcap: its trimmed platform path and its segments; its own robot's
        /// geometry unless --robot or --config names one, which must then match).
        demo: PathBuf,
        /// A robot file with a `[delta]` table (default: the qbDelta, or a take's own robot);
        /// ignored with --config.
        #[arg(long)]
        robot: Option<PathBuf>,
        /// Plan a take cut short by a crash (its `.partial` file) up to its last whole chunk.
        #[arg(long)]
        recover: bool,
        /// An experiment config of a Delta robot: its geometry, obstacles (drawn), control period
        /// and `[task.planner]` settings are used, and OUT/learn.toml is written from it.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Output folder (created).
        #[arg(long, default_value = "plan")]
        out: PathBuf,
    },
    /// Re-runs a logged trial (`pliant run --log`) open loop on its recorded motor commands and
    /// reports how far the replayed true positions stray from the recorded ones, per joint, as
    /// JSON (on the simulator it is 0: the run is deterministic).
    ///
    /// Example: pliant replay out/exp1.mcap --trial 100 --case R=3
    Replay {
        /// The run log (MCAP).
        log: PathBuf,
        /// The learning trial (1-based).
        #[arg(long)]
        trial: usize,
        /// The case (default: the first one logged).
        #[arg(long)]
        case: Option<String>,
        /// The experiment config (default: the one the log's metadata names).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Open-loop replay of given motor references r(t) and stiffness inputs d(t): writes t, q, q'.
    ///
    /// Example: pliant simulate configs/robots/chain3.toml --inputs inputs.csv --out motion.csv
    Simulate {
        /// A robot file ([robot] and optional [simulation]) or any experiment config.
        robot: PathBuf,
        /// CSV with header t_s,r_0..r_{N-1},d_0..d_{N-1}.
        #[arg(long)]
        inputs: PathBuf,
        /// Output CSV: t_s,q_0..q_{N-1},qd_0..qd_{N-1}.
        #[arg(long)]
        out: PathBuf,
        /// Replay r as given: no deflection limiter (by default each r_i is clamped to
        /// q_i +- the spring's max_deflection_rad, as `pliant run` does).
        #[arg(long)]
        no_limiter: bool,
    },
    /// The plant node of one robot, over zenoh: the simulator of its config's robot, or a bus of
    /// devices (`--actuator qbmove:...`).
    Plant {
        /// The robot's experiment config (TOML).
        config: PathBuf,
        /// lockstep (simulated time, deterministic) or realtime (wall clock at the control rate).
        #[arg(long, value_enum, default_value = "lockstep")]
        clock: pliant_fleet::actuators::Clock,
        /// SCHED_FIFO priority (1-99) for every thread of the node, 0 for normal scheduling
        /// (default: 50 with --clock realtime, 0 in lockstep). Needs CAP_SYS_NICE or `ulimit -r`.
        #[arg(long, value_parser = clap::value_parser!(u8).range(0..=99))]
        rt_priority: Option<u8>,
        /// Keep the robot running between trials (real time only): agents' `teach`, `hold` and
        /// `track` commands drive it (docs/PROTOCOL.md, "Between trials: free run, modes and takes").
        #[arg(long)]
        free_run: bool,
        /// A scripted hand (implies --free-run): a CSV path t_s,x_m,y_m,z_m (base frame). It grabs
        /// the end effector when the free run starts, brings it to the path's first point in 1 s
        /// and holds it there; a take starts the path; after it, it holds the last point (a later
        /// take grabs again, with the approach) (pliant_sim::hand).
        #[arg(long)]
        hand: Option<PathBuf>,
        /// The hand's spring, N/m.
        #[arg(long, default_value_t = pliant_sim::HandParams::default().stiffness_n_per_m)]
        hand_stiffness: f64,
        /// The hand's damper, N·s/m.
        #[arg(long, default_value_t = pliant_sim::HandParams::default().damping_n_s_per_m)]
        hand_damping: f64,
        /// The standard deviation of the hand's force noise per axis, N.
        #[arg(long, default_value_t = pliant_sim::HandParams::default().noise_n)]
        hand_noise: f64,
        /// The seed of the hand's noise.
        #[arg(long, default_value_t = pliant_sim::HandParams::default().seed)]
        hand_seed: u64,
        /// What the node drives: `sim` (the config's robot, simulated) or a bus of qbmoves,
        /// `qbmove:PORT,ids=1,2,3[,baud=2000000|460800][,watchdog_s=0.5][,max_speed_rad_per_s=100]
        /// [,activate_within_rad=0.5]` (joint i is the i-th id; lockstep only on a pseudo-terminal,
        /// i.e. an emulated bus; docs/hardware.md).
        #[arg(long, default_value = "sim")]
        actuator: pliant_fleet::actuators::ActuatorSpec,
        /// Instead of joining a fleet: serve the config's simulated robot as emulated qbmoves
        /// (ids 1..=N, one per joint, firmware v6.1.2) on a pseudo-terminal linked at this path,
        /// until Ctrl-C. With --clock lockstep the physics advances one period per driver tick
        /// (a GET_MEASUREMENTS after SET_INPUTS); with realtime, every period on the wall clock.
        #[arg(long, value_name = "PATH", conflicts_with_all = ["free_run", "hand"])]
        serve_qbmove: Option<PathBuf>,
        /// --serve-qbmove: hold every reply for the wire time at 2 Mbaud (5 us a byte).
        #[arg(long, requires = "serve_qbmove")]
        wire_pacing: bool,
        #[command(flatten)]
        place: fleet_cmd::Placement,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
        #[command(flatten)]
        security: pliant_fleet::bus::NodeSecurity,
    },
    /// qbmove devices on a serial bus.
    Qbmove {
        #[command(subcommand)]
        command: QbmoveCommand,
    },
    /// Sends an emergency stop to a robot (`.../estop`): its plant node switches every motor
    /// of its device bus off and stops; `fleet up` then stops the fleet.
    Estop {
        #[command(flatten)]
        place: fleet_cmd::Placement,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
    },
    /// Records a kinesthetic take from a running robot (its agents, and a real-time plant node
    /// with --free-run): switches the agents to teach mode, writes every joint's state and the
    /// end effector's pose to an MCAP file until Ctrl-C, --seconds or a `stop` on
    /// `.../record/control`, trims the idle ends, annotates stiff/soft segments, and leaves the
    /// agents in hold. Prints a JSON summary (samples per joint, missing ones, the hand's force in
    /// a simulation).
    ///
    /// Example: pliant record --config configs/teach.toml --out take.mcap --seconds 30
    Record(record_cmd::RecordArgs),
    /// Switches every agent of a robot between `track` (trials), `teach` (soft, moved by hand)
    /// and `hold` (holds its position at --d); prints each agent's reply (refused while a trial
    /// runs).
    Mode {
        #[arg(value_enum, value_name = "MODE")]
        target: ModeArg,
        /// `hold`: the stiffness input to hold at, rad (default: the current one).
        #[arg(long)]
        d: Option<f64>,
        /// Blend time from the current command, s.
        #[arg(long, default_value_t = 1.0)]
        ramp_s: f64,
        /// How many joints the robot has (every one must answer).
        #[arg(long)]
        joints: usize,
        #[command(flatten)]
        place: fleet_cmd::Placement,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
    },
    /// Starts, stops or marks a take on `.../record/control` (what `pliant record --wait-start`
    /// and a simulated hand listen to).
    Take {
        #[arg(value_enum)]
        action: TakeAction,
        /// `mark`: the segment from now on.
        #[arg(long, value_parser = ["stiff", "soft"])]
        segment: Option<String>,
        #[command(flatten)]
        place: fleet_cmd::Placement,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
    },
    /// The planner service of one robot, over zenoh: answers `.../planner/plan` queries (a Delta
    /// robot's demonstration in, its plan out; docs/PROTOCOL.md).
    Planner {
        #[command(flatten)]
        place: fleet_cmd::Placement,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
        #[command(flatten)]
        security: pliant_fleet::bus::NodeSecurity,
    },
    /// One joint's agent, over zenoh.
    Agent {
        /// The robot's experiment config (TOML).
        config: PathBuf,
        /// The joint (0-based).
        #[arg(long)]
        joint: usize,
        /// SCHED_FIFO priority (1-99) for every thread of the node, 0 (default) for normal
        /// scheduling; `fleet up --clock realtime` gives agents 49. Needs CAP_SYS_NICE.
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=99))]
        rt_priority: u8,
        /// Where the joint's actuator is: `plant` (default) takes encoder readings from the
        /// robot's plant node and sends it commands over zenoh; `qbmove:PORT,id=N` drives one
        /// qbmove on this node's serial port itself (the robot then has no plant node: run its
        /// learner with `--joint-actuator`), with the settings of a plant's qbmove line
        /// (`baud`, `watchdog_s`, `max_speed_rad_per_s`, `activate_within_rad`).
        #[arg(long, default_value = "plant")]
        actuator: pliant_fleet::actuators::AgentActuator,
        /// With a device of its own: `realtime` (default) ticks on the wall clock at the control
        /// rate; `lockstep` ticks as fast as the device answers (an emulated device on a
        /// pseudo-terminal only, e.g. `pliant plant --serve-qbmove`).
        #[arg(long, value_enum, default_value = "realtime")]
        clock: pliant_fleet::actuators::Clock,
        #[command(flatten)]
        place: fleet_cmd::Placement,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
        #[command(flatten)]
        security: pliant_fleet::bus::NodeSecurity,
    },
    /// The learner service of one robot: runs the learning trials over zenoh and writes the same
    /// output folder as `pliant run`.
    Learner {
        /// The robot's experiment config (TOML).
        config: PathBuf,
        #[command(flatten)]
        place: fleet_cmd::Placement,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
        #[command(flatten)]
        security: pliant_fleet::bus::NodeSecurity,
        /// Output folder (default out/<name>-fleet).
        #[arg(long)]
        out: Option<PathBuf>,
        /// State folder: every completed trial is stored there, and a restarted learner resumes
        /// from it (default <out>.state).
        #[arg(long)]
        state: Option<PathBuf>,
        /// Also log every trial, tick by tick, to this MCAP file (docs/outputs.md, "Run logs").
        #[arg(long)]
        log: Option<PathBuf>,
        /// What the robot's plant node drives (its `--actuator`): part of the state folder's
        /// fingerprint, so trials run on the simulator are never replayed into a run on hardware
        /// (or on another bus), and the other way round. `fleet up` passes it.
        #[arg(long, default_value = "sim")]
        plant: pliant_fleet::actuators::ActuatorSpec,
        /// The robot has no plant node: joint i's agent drives its own device, the i-th of these
        /// (one per joint, in joint order; each agent's `--actuator`). Trials then wait for every
        /// agent's `ready` and start on the learner's go; the lines are part of the state
        /// folder's fingerprint. `fleet up` passes them for a robot with `joint_actuators`.
        #[arg(long = "joint-actuator", value_name = "SPEC", conflicts_with = "plant")]
        joint_actuators: Vec<pliant_fleet::actuators::AgentActuator>,
        #[command(flatten)]
        limits: limits::LimitArgs,
    },
    /// A whole fleet on localhost: `fleet up CONFIG` starts learner, plant and agents as OS
    /// processes; `fleet status` lists live nodes and the learner's progress.
    Fleet {
        #[command(subcommand)]
        command: FleetCommand,
    },
    /// Credentials for a fleet across hosts: `secure init` writes a CA, a certificate per node
    /// and each node's zenoh config (QUIC with mutual TLS 1.3, access control).
    Secure {
        #[command(subcommand)]
        command: SecureCommand,
    },
    /// A zenoh router (for deployments where nodes reach each other only through routers).
    #[command(mut_arg("mode", |a| a.hide(true).default_value("router")))]
    Router {
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
        /// When stopping, write `{"denied": N}` (messages its access control denied) to this file.
        #[arg(long)]
        stats_file: Option<PathBuf>,
    },
    /// Print speed figures: simulator step, trials, gain design, learning update, whole runs;
    /// with --fleet, the fleet's figures (zenoh round trips, lockstep tick, real-time jitter).
    Bench {
        /// Fewer repetitions (for a smoke test).
        #[arg(long)]
        quick: bool,
        /// The fleet's figures instead: real plant and agent processes over zenoh on loopback.
        #[arg(long)]
        fleet: bool,
        /// With --fleet: only the round trips (plain TCP, unix sockets, QUIC, QUIC with access control).
        #[arg(long, requires = "fleet")]
        round_trips: bool,
        /// With --fleet: length of the real-time trial, s.
        #[arg(long, default_value_t = 60.0, requires = "fleet")]
        seconds: f64,
        /// The recorder's figures instead: a take of this many seconds of the scripted hand on
        /// the simulated Delta (configs/teach.toml), samples lost and the recorder's CPU share.
        #[arg(long, value_name = "SECONDS", conflicts_with = "fleet")]
        record: Option<f64>,
        /// The qbmove bus owner's figures instead: 1 and 3 emulated devices on a pseudo-terminal
        /// with 2 Mbaud wire pacing, against the wire's floor and ROS's default 100 Hz.
        #[arg(long, conflicts_with_all = ["fleet", "record"])]
        qbmove: bool,
        /// Internal: the pong side of the round-trip measurement, connecting to this endpoint.
        #[arg(long, hide = true)]
        pong: Option<String>,
        /// Internal: the pong side's zenoh config (an authenticated round trip).
        #[arg(long, hide = true, requires = "pong")]
        pong_config: Option<PathBuf>,
        /// Folder holding the experiment configs.
        #[arg(long, default_value = "configs")]
        configs: PathBuf,
    },
}

/// `pliant mode`'s modes.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ModeArg {
    Track,
    Teach,
    Hold,
}

impl From<ModeArg> for pliant_msgs::AgentMode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Track => Self::Track,
            ModeArg::Teach => Self::Teach,
            ModeArg::Hold => Self::Hold,
        }
    }
}

/// `pliant train-ff --structure`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ModelStructure {
    Own,
    Coupled,
}

impl From<ModelStructure> for pliant_control::Structure {
    fn from(s: ModelStructure) -> Self {
        match s {
            ModelStructure::Own => Self::Own,
            ModelStructure::Coupled => Self::Coupled,
        }
    }
}

/// `pliant take`'s actions.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum TakeAction {
    Start,
    Stop,
    Mark,
}

impl From<TakeAction> for pliant_msgs::RecordAction {
    fn from(a: TakeAction) -> Self {
        match a {
            TakeAction::Start => Self::Start,
            TakeAction::Stop => Self::Stop,
            TakeAction::Mark => Self::Mark,
        }
    }
}

#[derive(Debug, Subcommand)]
enum DeltaCommand {
    /// Forward kinematics: the platform centre (m) and the Jacobian dP/dq (m/rad) at joint angles q.
    Fk {
        /// A robot file with a `[delta]` table (default: the qbDelta, configs/robots/qbdelta.toml).
        #[arg(long)]
        robot: Option<PathBuf>,
        /// Joint angles q0,q1,q2, rad (0: upper arm level, positive: elbow down).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, required = true)]
        q: Vec<f64>,
    },
    /// Inverse kinematics: the joint angles (rad, elbow out) placing the platform centre at p.
    Ik {
        /// A robot file with a `[delta]` table (default: the qbDelta).
        #[arg(long)]
        robot: Option<PathBuf>,
        /// Platform centre x,y,z, m (base frame, z up: the platform is at z < 0).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true, required = true)]
        p: Vec<f64>,
    },
    /// The reachable region (IK elbow out within the joint limits): its boundary at a few heights
    /// in top view and the x-z section at y = 0, plotted to OUT (.svg or .png); the figures as
    /// JSON on stdout.
    Workspace {
        /// A robot file with a `[delta]` table (default: the qbDelta).
        #[arg(long)]
        robot: Option<PathBuf>,
        /// The plot, .svg or .png (its folder must exist).
        #[arg(long, default_value = "delta-workspace.svg")]
        out: PathBuf,
        /// Heights z of the slices, m (comma-separated; default: 4 spread over the reach on the axis).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        heights: Option<Vec<f64>>,
    },
}

#[derive(Debug, Subcommand)]
enum SecureCommand {
    /// Write a CA, one certificate and key per node, and each node's zenoh config.
    Init(secure_cmd::InitArgs),
}

#[derive(Debug, Subcommand)]
enum FleetCommand {
    /// Start learner, plant and one agent per joint for CONFIG; wait for learning to finish.
    Up {
        /// A fleet file (`[[robots]]`), or one experiment config (a fleet of one robot).
        config: PathBuf,
        /// The plant's clock: lockstep (default) or realtime.
        #[arg(long, value_enum, default_value = "lockstep")]
        clock: pliant_fleet::actuators::Clock,
        /// How the nodes of an `--insecure` fleet talk on this host: unix (zenoh's unix-socket
        /// transport, default) or tcp (loopback). An authenticated fleet always links over QUIC on
        /// loopback.
        #[arg(long, value_enum, default_value = "unix")]
        transport: pliant_fleet::supervisor::Transport,
        #[command(flatten)]
        place: fleet_cmd::Placement,
        /// Output folder (default out/<name>-fleet).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Log every trial to MCAP (docs/outputs.md, "Run logs"): this file for an experiment config, this
        /// folder (one `<robot>.mcap` each) for a fleet file.
        #[arg(long)]
        log: Option<PathBuf>,
        #[command(flatten)]
        limits: limits::LimitArgs,
        /// No authentication nor access control: the nodes join as zenoh peers and believe any
        /// local process that publishes on their keys (by default every node has its own
        /// certificate, links only to the fleet's nodes over QUIC, and every node lets each
        /// publish only its own keys).
        #[arg(long)]
        insecure: bool,
    },
    /// Print the endpoints file of a fleet running on this machine (JSON, docs/PROTOCOL.md
    /// "Who may say what"): where to link, and for an authenticated fleet the observer's config.
    /// Fails if no such fleet runs.
    Endpoints {
        #[command(flatten)]
        place: fleet_cmd::FleetName,
    },
    /// List live nodes (liveliness) and the learner's last status, for every robot of the fleet.
    Status {
        #[command(flatten)]
        place: fleet_cmd::FleetName,
        #[command(flatten)]
        zenoh: pliant_fleet::bus::ZenohArgs,
    },
}

/// The log filter without `RUST_LOG`: warnings, except three of zenoh's that are not actionable.
/// Its unix-socket link warns on every connection it opens (a client socket has no path name:
/// `unicast.rs`, `new_link`) and on every retry of a peer that has left; its orchestrator warns
/// "scouting delay elapsed" when a node listens before anyone connects; its admin space warns
/// "unable to find transport for link event" when a link closes while a session is torn down.
/// Real failures surface as session errors. Its access control warns "multiple network
/// interfaces" for every QUIC link (bound to every interface); pliant's subjects name certificates,
/// not interfaces, so that does not apply.
const DEFAULT_LOG_FILTER: &str = "warn,zenoh_link_unixsock_stream=error,zenoh::net::runtime::orchestrator=error,\
    zenoh::api::admin=error,zenoh::net::routing::interceptor::access_control=error";

fn main() -> ExitCode {
    use tracing_subscriber::layer::SubscriberExt as _;
    use tracing_subscriber::util::SubscriberInitExt as _;
    use tracing_subscriber::Layer as _;
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG_FILTER));
    // Colour only on a terminal: logs captured to files or pipes stay plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let fmt = match cli.log_format {
        LogFormat::Text => tracing_subscriber::fmt::layer().with_writer(std::io::stderr).with_ansi(ansi).boxed(),
        LogFormat::Json => {
            // The children of `fleet up` take it from the environment.
            std::env::set_var("PLIANT_LOG_FORMAT", "json");
            tracing_subscriber::fmt::layer().json().with_writer(std::io::stderr).boxed()
        }
    }
    .with_filter(filter);
    // Every process counts what its access control denies (zenoh reports decisions only at TRACE
    // level; without access control there are none).
    let audit = pliant_fleet::acl_audit::AclAudit.with_filter(pliant_fleet::acl_audit::AclAudit::filter());
    tracing_subscriber::registry().with(fmt).with(audit).init();
    // A node of a fleet (what `fleet up` starts and restarts).
    let node = matches!(
        cli.command,
        Command::Plant { .. } | Command::Agent { .. } | Command::Learner { .. } | Command::Planner { .. }
    );
    match dispatch(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err}");
            // Errors that already quote their cause (`{file}: cannot read: {source}`) do not
            // repeat it.
            let mut shown = err.to_string();
            for cause in err.chain().skip(1) {
                let text = cause.to_string();
                if !shown.contains(&text) {
                    eprintln!("  caused by: {text}");
                }
                shown = text;
            }
            if err.chain().any(|c| matches!(c.downcast_ref(), Some(pliant_fleet::FleetError::EmergencyStop))) {
                return ExitCode::from(pliant_fleet::error::EXIT_EMERGENCY_STOP);
            }
            // A node whose setup is wrong: `fleet up` stops the fleet rather than restart it.
            let setup = |c: &(dyn std::error::Error + 'static)| {
                matches!(c.downcast_ref(), Some(pliant_fleet::FleetError::Setup { .. }))
                    || c.downcast_ref::<pliant_experiment::ConfigError>().is_some()
            };
            if node && err.chain().any(setup) {
                return ExitCode::from(pliant_fleet::error::EXIT_SETUP);
            }
            ExitCode::FAILURE
        }
    }
}

fn dispatch(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Run { config, out, quiet, log, log_lz4, limits } => {
            run_cmd::run(config, out, quiet, log, log_lz4, &limits)
        }
        Command::Figures { configs, out } => run_cmd::figures(&configs, &out),
        Command::TrainFf { out, configs, structure, held_out, limits } => {
            transfer_cmd::train(&out, &configs, &held_out, structure.into(), &limits)
        }
        Command::Compare { config, out, iterations, limits } => {
            compare_cmd::compare(&config, out.as_deref(), iterations, &limits)
        }
        Command::Check { configs, limits } => {
            for c in &configs {
                if fleet_cmd::is_fleet_file(c) {
                    let n = fleet_cmd::check_fleet(c, &limits)?;
                    println!(
                        "{}: ok (fleet of {})",
                        c.display(),
                        pliant_experiment::runner::plural(n, "robot", "robots")
                    );
                    continue;
                }
                let (e, estimate) = limits::load_within(c, &limits)?;
                println!(
                    "{}: ok ({}, {}, {} samples per trial; {})",
                    c.display(),
                    pliant_experiment::runner::plural(e.dof(), "joint", "joints"),
                    pliant_experiment::runner::plural(e.cases.len(), "case", "cases"),
                    e.grid.len,
                    estimate.describe()
                );
            }
            Ok(())
        }
        Command::Delta { command } => delta_cmd::delta(command),
        Command::Replay { log, trial, case, config } => replay_cmd::replay(&log, trial, case.as_deref(), config),
        Command::Plan { demo, robot, config, out, recover } => {
            plan_cmd::plan(&demo, robot.as_deref(), config.as_deref(), &out, recover)
        }
        Command::Simulate { robot, inputs, out, no_limiter } => {
            let r = replay::load_robot(&robot)?;
            let i = replay::load_inputs(&inputs, r.robot.dof())?;
            let limiter = if no_limiter { replay::Limiter::Off } else { replay::Limiter::On };
            let csv = replay::replay(&r, &i, limiter)
                .with_context(|| format!("replaying {} on {}", inputs.display(), robot.display()))?;
            pliant_report::write_file_atomic(&out, csv.as_bytes())?;
            println!("wrote {} ({} rows)", out.display(), csv.lines().count() - 1);
            Ok(())
        }
        Command::Bench { pong: Some(endpoint), pong_config, configs, .. } => {
            Ok(pliant_fleet::pingpong::pong(&endpoint, &load(&configs.join("exp1.toml"))?, pong_config.as_deref())?)
        }
        Command::Bench { record: Some(seconds), configs, .. } => {
            if !(seconds > 0.0 && seconds.is_finite()) {
                anyhow::bail!("--record must be a positive number of seconds, got {seconds}");
            }
            bench_record::run(&configs, seconds)
        }
        Command::Bench { qbmove: true, quick, configs, .. } => bench_qbmove::run(&configs, quick),
        Command::Bench { fleet: true, quick, configs, seconds, round_trips, .. } => {
            if !(seconds > 0.0 && seconds.is_finite()) {
                anyhow::bail!("--seconds must be a positive number of seconds, got {seconds}");
            }
            bench_fleet::run(&configs, quick, seconds, round_trips)
        }
        Command::Bench { quick, configs, .. } => bench::run(&configs, quick),
        Command::Router { mut zenoh, stats_file } => {
            pliant_fleet::supervisor::die_with_supervisor()?;
            anyhow::ensure!(
                zenoh.mode == "router",
                "`pliant router` runs a zenoh router: --mode {} is not taken (peers and clients are the other commands)",
                zenoh.mode
            );
            zenoh.mode = "router".into();
            fleet_cmd::router(&zenoh, stats_file.as_deref())
        }
        Command::Plant {
            config,
            clock,
            rt_priority,
            free_run,
            hand,
            hand_stiffness,
            hand_damping,
            hand_noise,
            hand_seed,
            actuator,
            serve_qbmove,
            wire_pacing,
            place,
            zenoh,
            security,
        } => {
            if let Some(path) = serve_qbmove {
                return qbmove_cmd::serve(&config, &path, clock, wire_pacing);
            }
            pliant_fleet::supervisor::die_with_supervisor()?;
            security.check(&zenoh, "the plant")?;
            let hand = match hand {
                Some(path) => {
                    let size =
                        std::fs::metadata(&path).with_context(|| format!("the hand path {}", path.display()))?.len();
                    if size > 1 << 30 {
                        anyhow::bail!("the hand path {} is {size} bytes: at most 1 GiB", path.display());
                    }
                    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
                    let path_m = pliant_sim::HandPath::from_csv(&text)
                        .with_context(|| format!("the hand path {}", path.display()))?;
                    let params = pliant_sim::HandParams {
                        stiffness_n_per_m: hand_stiffness,
                        damping_n_s_per_m: hand_damping,
                        noise_n: hand_noise,
                        seed: hand_seed,
                        ..pliant_sim::HandParams::default()
                    };
                    params.validate().context("the hand's parameters")?;
                    Some((path_m, params))
                }
                None => None,
            };
            let free = (free_run || hand.is_some()).then_some(pliant_fleet::plant::FreeRun { hand });
            let default = if clock == pliant_fleet::actuators::Clock::Realtime { 50 } else { 0 };
            pliant_fleet::rt::apply(rt_priority.unwrap_or(default), "plant");
            fleet_cmd::plant(&config, &place, &zenoh, clock, free, &actuator)
        }
        Command::Qbmove { command: QbmoveCommand::Scan { port, baud, max_id, timeout_ms } } => {
            qbmove_cmd::scan(&port, baud, max_id, std::time::Duration::from_millis(timeout_ms))
        }
        Command::Estop { place, zenoh } => fleet_cmd::estop(&place, &zenoh),
        Command::Record(args) => record_cmd::record(args),
        Command::Mode { target, d, ramp_s, joints, place, zenoh } => {
            record_cmd::mode(target.into(), d, ramp_s, joints, &place, &zenoh)
        }
        Command::Take { action, segment, place, zenoh } => record_cmd::control(action.into(), segment, &place, &zenoh),
        Command::Agent { config, joint, rt_priority, actuator, clock, place, zenoh, security } => {
            pliant_fleet::supervisor::die_with_supervisor()?;
            security.check(&zenoh, &format!("agent {joint}"))?;
            pliant_fleet::rt::apply(rt_priority, "agent");
            fleet_cmd::agent(&config, joint, &place, &zenoh, &actuator, clock)
        }
        Command::Planner { place, zenoh, security } => {
            pliant_fleet::supervisor::die_with_supervisor()?;
            security.check(&zenoh, "the planner")?;
            fleet_cmd::planner(&place, &zenoh)
        }
        Command::Learner { config, place, zenoh, security, out, state, log, plant, joint_actuators, limits } => {
            pliant_fleet::supervisor::die_with_supervisor()?;
            security.check(&zenoh, "the learner")?;
            let options = fleet_cmd::LearnerOptions { out, state, log, plant, joint_actuators, limits };
            fleet_cmd::learner(&config, &place, &zenoh, options)
        }
        Command::Fleet {
            command: FleetCommand::Up { config, clock, transport, place, out, log, limits, insecure },
        } => {
            let options = fleet_cmd::FleetUpOptions { out, clock, transport, log, limits, insecure };
            fleet_cmd::fleet_up(&config, &place, options)
        }
        Command::Fleet { command: FleetCommand::Status { place, zenoh } } => fleet_cmd::fleet_status(&place, &zenoh),
        Command::Fleet { command: FleetCommand::Endpoints { place } } => fleet_cmd::fleet_endpoints(&place),
        Command::Secure { command: SecureCommand::Init(args) } => secure_cmd::init(&args),
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    #[test]
    fn cli_definition_is_consistent() {
        Cli::command().debug_assert();
    }
}
