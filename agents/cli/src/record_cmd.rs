//! `pliant record`, `pliant mode` and `pliant take`: kinesthetic takes from a running robot (its
//! agents and a real-time plant with `--free-run`), written as MCAP (`pliant_report::take`).

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use pliant_fleet::bus::{self, ZenohArgs};
use pliant_fleet::record;
use pliant_fleet::recorder::{self, TakeNotice, TakePlan, MODE_TIMEOUT};
use pliant_msgs::{AgentMode, Keys, ModeRequest, RecordAction, RecordControl};
use pliant_report::take::{Segment, TakeMeta, TakeSettings};
use std::path::PathBuf;

use crate::fleet_cmd::{runtime, Placement};

/// The agents' mode during a take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TakeMode {
    /// Soft and gravity-compensated: moved by hand (the default).
    Teach,
    /// Each joint holds its position at --hold-d.
    Hold,
    /// Left as they are (the last command held): to measure how stiff the robot is.
    Track,
}

/// `pliant record`'s options.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The experiment config the robot's nodes run (its robot file, control period and sensors).
    #[arg(long)]
    pub config: PathBuf,
    /// The take (MCAP), written as FILE.partial-<pid> and renamed when the take ends.
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after this many seconds from the take's start (default: Ctrl-C or a `stop` on
    /// `.../record/control`).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// The agents' mode while recording.
    #[arg(long, value_enum, default_value = "teach")]
    pub agent_mode: TakeMode,
    /// Wait for a `start` on `.../record/control` instead of starting at once (and publishing it).
    #[arg(long)]
    pub wait_start: bool,
    /// The stiffness input the agents hold at after the take (and with --agent-mode hold), rad.
    #[arg(long, default_value_t = 0.0)]
    pub hold_d: f64,
    /// Blend time of each mode switch, s.
    #[arg(long, default_value_t = 1.0)]
    pub ramp_s: f64,
    /// A row moves when any joint's |q'| exceeds this, rad/s (idle ends are trimmed by it).
    #[arg(long, default_value_t = TakeSettings::default().velocity_threshold_rad_per_s)]
    pub velocity_threshold: f64,
    /// A still stretch at least this long is a pause between segments, s.
    #[arg(long, default_value_t = TakeSettings::default().pause_s)]
    pub pause_s: f64,
    /// Still time kept before the first and after the last motion, s.
    #[arg(long, default_value_t = TakeSettings::default().margin_s)]
    pub margin_s: f64,
    /// The first segment's label (pauses alternate it; marks override it).
    #[arg(long, value_parser = ["stiff", "soft"], default_value = "soft")]
    pub first_segment: String,
    /// No progress line.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub place: Placement,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

fn check(args: &RecordArgs) -> Result<()> {
    let positive = |name: &str, v: f64| {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            bail!("--{name} must be a finite number >= 0, got {v}")
        }
    };
    if let Some(s) = args.seconds {
        if !(s.is_finite() && s > 0.0) {
            bail!("--seconds must be a positive number, got {s}");
        }
    }
    positive("hold-d", args.hold_d)?;
    positive("ramp-s", args.ramp_s)?;
    positive("velocity-threshold", args.velocity_threshold)?;
    positive("pause-s", args.pause_s)?;
    positive("margin-s", args.margin_s)?;
    if args.ramp_s > 60.0 {
        bail!("--ramp-s must be at most 60 s, got {}", args.ramp_s);
    }
    Ok(())
}

/// `pliant record` (see the module docs and `pliant record --help`).
pub fn record(args: RecordArgs) -> Result<()> {
    check(&args)?;
    let e = pliant_experiment::load(&args.config)?;
    let keys = Keys::new(&args.place.fleet, &args.place.robot)?;
    let joints = e.dof();
    let settings = TakeSettings {
        velocity_threshold_rad_per_s: args.velocity_threshold,
        pause_s: args.pause_s,
        margin_s: args.margin_s,
        first_segment: Segment::parse(&args.first_segment).unwrap_or(Segment::Soft),
    };
    let robot_toml =
        std::fs::read_to_string(&args.config).with_context(|| format!("reading {}", args.config.display()))?;
    let geometry = match e.robot.delta() {
        Some(d) => serde_json::to_value(d.geometry)?,
        None => match &e.robot {
            pliant_sim::RobotParams::Chain(c) => serde_json::json!({
                "links_m": c.links.iter().map(|l| l.length_m).collect::<Vec<_>>(),
                "base_angle_rad": c.base_angle_rad,
            }),
            pliant_sim::RobotParams::Delta(_) => serde_json::Value::Null,
        },
    };
    let meta = TakeMeta {
        robot_file: args.config.display().to_string(),
        robot_toml,
        robot_kind: e.robot.kind().into(),
        geometry,
        joints,
        dt_s: e.grid.dt_s,
        fleet: args.place.fleet.clone(),
        robot: args.place.robot.clone(),
        settings,
        pliant_version: env!("CARGO_PKG_VERSION").into(),
    };
    let robot = e.robot.clone();
    let fk: pliant_report::take::ForwardKinematics = Box::new(move |q| robot.end_effector_m(q));
    runtime()?.block_on(async {
        let session = bus::open(&crate::fleet_cmd::as_operator(&args.place, &args.zenoh)?).await?;
        let outcome = take(&session, &keys, &args, joints, meta, fk).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        outcome
    })
}

async fn take(
    session: &zenoh::Session,
    keys: &Keys,
    args: &RecordArgs,
    joints: usize,
    meta: TakeMeta,
    fk: pliant_report::take::ForwardKinematics,
) -> Result<()> {
    let plan = TakePlan {
        out: args.out.clone(),
        mode: match args.agent_mode {
            TakeMode::Teach => Some(ModeRequest { mode: AgentMode::Teach, d_rad: None, ramp_s: args.ramp_s }),
            TakeMode::Hold => {
                Some(ModeRequest { mode: AgentMode::Hold, d_rad: Some(args.hold_d), ramp_s: args.ramp_s })
            }
            TakeMode::Track => None,
        },
        hold_d_rad: args.hold_d,
        ramp_s: args.ramp_s,
        wait_start: args.wait_start,
        seconds: args.seconds,
    };
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new_spinner() };
    bar.set_style(
        ProgressStyle::with_template("{spinner} record {msg}").unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let mut notice = |n: TakeNotice| match n {
        TakeNotice::Switched(mode) => eprintln!("record: {joints} agents of {} in `{mode}`", keys.robot_prefix()),
        TakeNotice::WaitingForStart => eprintln!("record: waiting for a `start` on {}", keys.record_control()),
        TakeNotice::Progress { elapsed_s, samples, rows, live_joints } => {
            bar.set_message(format!(
                "{elapsed_s:.1} s, {samples} samples, {rows} rows, {live_joints}/{joints} joints live"
            ));
            bar.tick();
        }
        TakeNotice::BackInHold(d) => {
            bar.finish_and_clear();
            eprintln!("record: agents back in `hold` at d = {d} rad");
        }
        TakeNotice::HoldFailed(why) => {
            bar.finish_and_clear();
            eprintln!("record: could not put the agents back in `hold`: {why}");
        }
    };
    let stop = pliant_fleet::signal::stop_request();
    let outcome = recorder::take(session, keys, meta, fk, &plan, stop, &mut notice).await;
    bar.finish_and_clear();
    let outcome = outcome?;
    println!("{}", serde_json::to_string_pretty(&outcome.report())?);
    // A take that lost samples is not a whole demonstration: say so, and fail (the file is kept
    // for a look; `pliant plan` refuses it, naming the gaps).
    let (lost, ticks_without_row) = outcome.lost();
    if lost > 0 || ticks_without_row > 0 {
        bail!(
            "the take lost samples on their way to the recorder ({lost} states given up, per joint {:?}; {} ticks with no \
             state at all): {} is written but not whole, and `pliant plan` refuses it; record it again (with nothing \
             CPU-bound beside the recorder)",
            outcome.stats.missing_per_joint,
            ticks_without_row,
            outcome.summary.path.display()
        );
    }
    Ok(())
}

/// `pliant mode`: switches every agent of a robot and prints the replies.
pub fn mode(
    mode: AgentMode,
    d_rad: Option<f64>,
    ramp_s: f64,
    joints: usize,
    place: &Placement,
    z: &ZenohArgs,
) -> Result<()> {
    let keys = Keys::new(&place.fleet, &place.robot)?;
    let request = ModeRequest { mode, d_rad, ramp_s };
    pliant_msgs::Message::check(&request).map_err(|why| anyhow::anyhow!("{why}"))?;
    let z = crate::fleet_cmd::as_operator_tool(place, z)?;
    runtime()?.block_on(async {
        let session = bus::open(&z).await?;
        let replies = record::set_modes(&session, &keys, joints, &request, MODE_TIMEOUT).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let replies = replies?;
        println!("{}", serde_json::to_string_pretty(&replies)?);
        if let Some(r) = replies.iter().find(|r| !r.accepted) {
            bail!("joint {} refused: {}", r.joint, r.reason.as_deref().unwrap_or("?"));
        }
        Ok(())
    })
}

/// `pliant take start|stop|mark`: publishes a take's control message and waits for a recorder to
/// acknowledge it (exit 1 when none does: no recorder waits, or the message was dropped).
pub fn control(action: RecordAction, segment: Option<String>, place: &Placement, z: &ZenohArgs) -> Result<()> {
    let keys = Keys::new(&place.fleet, &place.robot)?;
    let message = RecordControl { action, segment };
    pliant_msgs::Message::check(&message).map_err(|why| anyhow::anyhow!("{why}"))?;
    let z = crate::fleet_cmd::as_operator_tool(place, z)?;
    let name = serde_json::to_value(action)?.as_str().unwrap_or("?").to_string();
    runtime()?.block_on(async {
        let session = bus::open(&z).await?;
        let outcome = record::control_acknowledged(&session, &keys, &message, MODE_TIMEOUT).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        match outcome? {
            record::ControlOutcome::NoRecorder { seen } => {
                let state = if action == RecordAction::Start { "waits for a start" } else { "records" };
                let others: Vec<String> = seen.iter().map(|s| s.take.clone()).collect();
                let seen = if others.is_empty() {
                    "none announced itself (is `pliant record` running for this robot, and reachable? One whose zenoh \
                     config listens nowhere needs `--listen`, so that other programs can link to it)"
                        .to_string()
                } else {
                    format!("the recorder of {} does not", others.join(", "))
                };
                bail!(
                    "no recorder of robot `{}` of fleet `{}` {state} within {} s: {seen}; nothing was published",
                    place.robot,
                    place.fleet,
                    MODE_TIMEOUT.as_secs_f64()
                )
            }
            record::ControlOutcome::Acknowledged(acks) if acks.is_empty() => bail!(
                "no recorder acknowledged `{name}` within {} s, although one announced itself ready: access control \
                 dropped the message (in an authenticated fleet only the robot's operator may publish on {}: the \
                 default for a fleet `fleet up` started here), or the recorder ended meanwhile",
                MODE_TIMEOUT.as_secs_f64(),
                keys.record_control()
            ),
            record::ControlOutcome::Acknowledged(acks) => {
                for a in acks {
                    println!("take {name} acknowledged by the recorder of {}", a.take);
                }
                Ok(())
            }
        }
    })
}
