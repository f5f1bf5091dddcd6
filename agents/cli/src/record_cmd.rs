//! `pliant record`, `pliant mode` and `pliant take`: kinesthetic takes from a running robot (its
//! agents and a real-time plant with `--free-run`), written as MCAP (`pliant_report::take`).

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use pliant_fleet::bus::{self, ZenohArgs};
use pliant_fleet::record::{self, TakeEvent};
use pliant_msgs::{AgentMode, Keys, ModeRequest, RecordAck, RecordAction, RecordControl};
use pliant_report::take::{RowAssembler, Segment, TakeMeta, TakeSettings, TakeWriter};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use crate::fleet_cmd::{runtime, Placement};

/// How long agents get to answer a mode request.
const MODE_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the writer thread takes what has come.
const POLL: Duration = Duration::from_millis(20);
/// A joint is live on the progress line when its last state is this recent.
const LIVE: Duration = Duration::from_millis(500);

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
    /// The stiffness input the agents hold at after the take (and with --mode hold), rad.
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

/// Switches every agent; refusals are an error listing each joint's reason.
async fn switch(session: &zenoh::Session, keys: &Keys, joints: usize, request: &ModeRequest) -> Result<()> {
    let replies = record::set_modes(session, keys, joints, request, MODE_TIMEOUT).await?;
    let refused: Vec<String> = replies
        .iter()
        .filter(|r| !r.accepted)
        .map(|r| format!("joint {}: {}", r.joint, r.reason.as_deref().unwrap_or("refused")))
        .collect();
    if !refused.is_empty() {
        bail!("the agents refused `{}`: {}", request.mode, refused.join("; "));
    }
    Ok(())
}

/// What the writer thread shares with the progress line.
#[derive(Default)]
struct Live {
    rows: AtomicU64,
    samples: AtomicU64,
    last_state: Mutex<Vec<Option<Instant>>>,
}

/// What the writer thread returns.
struct Written {
    writer: TakeWriter,
    assembler: RowAssembler,
    hand_forces_n: Vec<f64>,
    stopped_by_control: bool,
}

/// The writer thread: events to rows to the take, until `stop` or a `stop` control.
fn write_events(
    events: &std::sync::mpsc::Receiver<TakeEvent>,
    mut writer: TakeWriter,
    joints: usize,
    seen_through: u64,
    stop: &AtomicBool,
    live: &Live,
    applied: &std::sync::mpsc::Sender<RecordAction>,
) -> Result<Written> {
    let mut assembler = RowAssembler::new(joints);
    let mut hand_forces_n = Vec::new();
    let mut last_t = 0.0;
    let mut stopped_by_control = false;
    // Woken every POLL, not per message: at 1 kHz a take brings some 4,000 messages a second, and
    // a wake-up for each cost more than everything else the recorder does.
    loop {
        std::thread::sleep(POLL);
        let mut disconnected = false;
        loop {
            let event = match events.try_recv() {
                Ok(e) => e,
                Err(std::sync::mpsc::TryRecvError::Empty) => break,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    disconnected = true;
                    break;
                }
            };
            match event {
                TakeEvent::State(_, s) if s.seq <= seen_through => {}
                TakeEvent::State(j, s) => {
                    live.samples.fetch_add(1, Ordering::Relaxed);
                    if let Some(slot) = live.last_state.lock().unwrap_or_else(PoisonError::into_inner).get_mut(j) {
                        *slot = Some(Instant::now());
                    }
                    last_t = s.t_s;
                    for row in assembler.state(j, s) {
                        live.rows.fetch_add(1, Ordering::Relaxed);
                        writer.push(row)?;
                    }
                }
                TakeEvent::Hand(h) => {
                    hand_forces_n.push(h.force_n.iter().map(|f| f * f).sum::<f64>().sqrt());
                    assembler.hand(h);
                }
                TakeEvent::Control(c) => match c.action {
                    RecordAction::Stop => {
                        stopped_by_control = true;
                        let _ = applied.send(RecordAction::Stop);
                    }
                    RecordAction::Mark => {
                        if let Some(seg) = c.segment.as_deref().and_then(Segment::parse) {
                            writer.mark(last_t, seg)?;
                            let _ = applied.send(RecordAction::Mark);
                        }
                    }
                    RecordAction::Start => {}
                },
            }
            // A stop from the control key, or from the caller (Ctrl-C, --seconds): states keep
            // coming, so stop at once (what came after the stop is not part of the take).
            if stopped_by_control || stop.load(Ordering::Relaxed) {
                break;
            }
        }
        if disconnected || stopped_by_control || stop.load(Ordering::Relaxed) {
            break;
        }
    }
    for row in assembler.flush() {
        writer.push(row)?;
    }
    Ok(Written { writer, assembler, hand_forces_n, stopped_by_control })
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// CPU time of this process so far (user + system), s.
fn cpu_time_s() -> f64 {
    match nix::sys::resource::getrusage(nix::sys::resource::UsageWho::RUSAGE_SELF) {
        Ok(u) => {
            let tv = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
            tv(u.user_time()) + tv(u.system_time())
        }
        Err(_) => f64::NAN,
    }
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
    let mut stop_rx = pliant_fleet::signal::stop_request();
    let ack = |action| RecordAck { action, take: args.out.display().to_string() };
    let feed = record::subscribe(session, keys).await?;
    let mode = match args.agent_mode {
        TakeMode::Teach => Some(ModeRequest { mode: AgentMode::Teach, d_rad: None, ramp_s: args.ramp_s }),
        TakeMode::Hold => Some(ModeRequest { mode: AgentMode::Hold, d_rad: Some(args.hold_d), ramp_s: args.ramp_s }),
        TakeMode::Track => None,
    };
    if let Some(m) = &mode {
        switch(session, keys, joints, m).await?;
        eprintln!("record: {joints} agents of {} in `{}`", keys.robot_prefix(), m.mode);
        // Let the blend finish before the take starts.
        tokio::time::sleep(Duration::from_secs_f64(args.ramp_s)).await;
    }
    // Before the take: every joint's free-running state must flow (the routes to the agents and
    // the plant are then known, so the start below reaches a simulated hand too).
    let deadline = Instant::now() + MODE_TIMEOUT;
    let mut seen = vec![false; joints];
    // The take starts after the newest tick seen here (a tick some of whose states were taken
    // here would be incomplete in the take).
    let mut seen_through = 0;
    while seen.iter().any(|s| !s) {
        match feed.events.try_recv() {
            Ok(TakeEvent::State(j, state)) if j < joints => {
                seen[j] = true;
                seen_through = seen_through.max(state.seq);
            }
            Ok(_) => {}
            Err(std::sync::mpsc::TryRecvError::Empty) => {
                if Instant::now() > deadline {
                    let silent: Vec<usize> = (0..joints).filter(|&j| !seen[j]).collect();
                    bail!(
                        "no free-running state from joints {silent:?} within {MODE_TIMEOUT:?}: is the robot's plant node \
                         running in real time with --free-run (or --hand)?"
                    );
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            Err(std::sync::mpsc::TryRecvError::Disconnected) => bail!("the take's subscriptions closed"),
        }
    }
    let writer = TakeWriter::create(&args.out, meta, fk)?;
    let partial = writer.partial_path().to_path_buf();
    // Announced (with the take's file) from now on until the take ends, so that `pliant take`
    // finds this recorder.
    let recording = Arc::new(AtomicBool::new(false));
    let _announced = record::announce(session.clone(), keys.clone(), args.out.display().to_string(), recording.clone());
    if args.wait_start {
        eprintln!("record: waiting for a `start` on {}", keys.record_control());
        loop {
            tokio::select! {
                _ = stop_rx.changed() => {
                    drop(writer);
                    let _ = std::fs::remove_file(&partial);
                    bail!("stopped before the take started: nothing written");
                }
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
            // Everything that came meanwhile (states come some 150 times a second): the take
            // starts after the newest tick seen before its start, as above.
            let mut started = false;
            loop {
                match feed.events.try_recv() {
                    Ok(TakeEvent::Control(c)) if c.action == RecordAction::Start => {
                        started = true;
                        break;
                    }
                    Ok(TakeEvent::State(_, state)) => seen_through = seen_through.max(state.seq),
                    Ok(_) => {}
                    Err(std::sync::mpsc::TryRecvError::Empty) => break,
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => bail!("the take's subscriptions closed"),
                }
            }
            if started {
                record::acknowledge(session, keys, &ack(RecordAction::Start)).await?;
                break;
            }
        }
    } else {
        record::control(session, keys, &RecordControl { action: RecordAction::Start, segment: None }).await?;
    }
    recording.store(true, Ordering::SeqCst);
    let started = Instant::now();
    let cpu_at_start = cpu_time_s();
    let live = Arc::new(Live { last_state: Mutex::new(vec![None; joints]), ..Live::default() });
    let stop = Arc::new(AtomicBool::new(false));
    let rejects = feed.rejects.clone();
    let (applied_tx, applied) = std::sync::mpsc::channel();
    let worker = {
        let (live, stop) = (live.clone(), stop.clone());
        std::thread::Builder::new()
            .name("pliant-take".into())
            .spawn(move || write_events(&feed.events, writer, joints, seen_through, &stop, &live, &applied_tx))
            .context("starting the take's writer thread")?
    };
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new_spinner() };
    bar.set_style(
        ProgressStyle::with_template("{spinner} record {msg}").unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    let reason = loop {
        tokio::select! {
            _ = stop_rx.changed() => break "interrupted",
            _ = tick.tick() => {}
        }
        // Marks (and a stop) the writer applied are acknowledged to their senders.
        while let Ok(action) = applied.try_recv() {
            record::acknowledge(session, keys, &ack(action)).await?;
        }
        if worker.is_finished() {
            break "a stop on the control key";
        }
        if args.seconds.is_some_and(|s| started.elapsed().as_secs_f64() >= s) {
            break "--seconds reached";
        }
        let live_joints = live
            .last_state
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .iter()
            .filter(|t| t.is_some_and(|t| t.elapsed() < LIVE))
            .count();
        bar.set_message(format!(
            "{:.1} s, {} samples, {} rows, {live_joints}/{joints} joints live",
            started.elapsed().as_secs_f64(),
            live.samples.load(Ordering::Relaxed),
            live.rows.load(Ordering::Relaxed),
        ));
        bar.tick();
    };
    stop.store(true, Ordering::Relaxed);
    bar.finish_and_clear();
    let written = worker.join().map_err(|_| anyhow::anyhow!("the take's writer thread panicked"))??;
    while let Ok(action) = applied.try_recv() {
        record::acknowledge(session, keys, &ack(action)).await?;
    }
    let elapsed = started.elapsed().as_secs_f64();
    let cpu_s = cpu_time_s() - cpu_at_start;
    if mode.is_some() {
        let hold = ModeRequest { mode: AgentMode::Hold, d_rad: Some(args.hold_d), ramp_s: args.ramp_s.min(1.0) };
        match switch(session, keys, joints, &hold).await {
            Ok(()) => eprintln!("record: agents back in `hold` at d = {} rad", args.hold_d),
            Err(err) => eprintln!("record: could not put the agents back in `hold`: {err:#}"),
        }
    }
    let stats = written.assembler.stats().clone();
    let summary = written.writer.finish()?;
    let mut forces = written.hand_forces_n;
    forces.sort_by(f64::total_cmp);
    let hand = (!forces.is_empty()).then(|| {
        serde_json::json!({
            "samples": forces.len(),
            "rms_n": (forces.iter().map(|f| f * f).sum::<f64>() / forces.len() as f64).sqrt(),
            "p50_n": percentile(&forces, 0.5),
            "p95_n": percentile(&forces, 0.95),
            "max_n": percentile(&forces, 1.0),
        })
    });
    let report = serde_json::json!({
        "take": summary.path,
        "stopped_by": if written.stopped_by_control { "a stop on the control key" } else { reason },
        "wall_s": elapsed,
        "cpu_s": cpu_s,
        "cpu_share_of_one_core": cpu_s / elapsed,
        "rows_seen": summary.rows_seen,
        "rows_written": summary.rows_written,
        "trim_s": summary.trim,
        "segments": summary.segments.iter().map(|s| serde_json::json!({
            "t_start_s": s.t_start_s, "t_end_s": s.t_end_s, "segment": s.segment.as_str(),
        })).collect::<Vec<_>>(),
        "samples_per_joint": stats.samples_per_joint,
        "missing_per_joint": stats.missing_per_joint,
        "ticks_without_row": stats.ticks_without_row,
        "rows_cut_at_stop": stats.rows_cut_at_stop,
        "rejected_payloads": rejects.count(),
        "hand_force": hand,
        "bytes": summary.bytes,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    // A take that lost samples is not a whole demonstration: say so, and fail (the file is kept
    // for a look; `pliant plan` refuses it, naming the gaps).
    let lost: u64 = stats.missing_per_joint.iter().sum();
    if lost > 0 || stats.ticks_without_row > 0 {
        bail!(
            "the take lost samples on their way to the recorder ({lost} states given up, per joint {:?}; {} ticks with no \
             state at all): {} is written but not whole, and `pliant plan` refuses it; record it again (with nothing \
             CPU-bound beside the recorder)",
            stats.missing_per_joint,
            stats.ticks_without_row,
            summary.path.display()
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
    let z = crate::fleet_cmd::as_operator(place, z)?;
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
    let z = crate::fleet_cmd::as_operator(place, z)?;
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
