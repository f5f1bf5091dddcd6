//! The take recorder: a kinesthetic take from a running robot (its agents, and a real-time plant
//! with `--free-run`) written as MCAP ([`pliant_report::take`]). It switches the agents into the
//! take's mode, waits until every joint's free-running state flows, starts the take (or waits for
//! a `start` on `.../record/control`), writes rows on a thread of its own until a stop, and puts
//! the agents back in `hold`. `pliant record` is this, its arguments and a progress line.

use crate::error::{FleetError, Result};
use crate::record::{self, TakeEvent};
use pliant_msgs::{AgentMode, Keys, ModeRequest, RecordAck, RecordAction, RecordControl};
use pliant_report::take::{AssemblyStats, ForwardKinematics, RowAssembler, Segment, TakeMeta, TakeSummary, TakeWriter};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// How long agents get to answer a mode request, and the joints' states to start flowing.
pub const MODE_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the writer thread takes what has come.
const POLL: Duration = Duration::from_millis(20);
/// A joint is live (for [`TakeNotice::Progress`]) when its last state is this recent.
const LIVE: Duration = Duration::from_millis(500);
/// How often the take reports its progress and acknowledges what the writer applied.
const PROGRESS_EVERY: Duration = Duration::from_millis(250);

/// What a take does.
#[derive(Debug, Clone)]
pub struct TakePlan {
    /// The take's file (MCAP), written as `<out>.partial-<pid>` and renamed when the take ends.
    pub out: PathBuf,
    /// The agents' mode during the take (`None`: left as they are, the last command held).
    pub mode: Option<ModeRequest>,
    /// The stiffness input the agents hold at after the take, rad.
    pub hold_d_rad: f64,
    /// Blend time of each mode switch, s.
    pub ramp_s: f64,
    /// Wait for a `start` on `.../record/control` instead of starting at once (and publishing it).
    pub wait_start: bool,
    /// Stop this long after the take's start, s (otherwise: the stop signal, or a `stop` control).
    pub seconds: Option<f64>,
}

/// What a take tells its caller while it runs.
#[derive(Debug, Clone, PartialEq)]
pub enum TakeNotice {
    /// The agents were switched into the take's mode.
    Switched(AgentMode),
    /// Waiting for a `start` on the control key.
    WaitingForStart,
    /// The take so far (every 250 ms).
    Progress { elapsed_s: f64, samples: u64, rows: u64, live_joints: usize },
    /// After the take: the agents are back in `hold` at this d, rad.
    BackInHold(f64),
    /// After the take: the agents could not be put back in `hold` (why).
    HoldFailed(String),
}

/// What a finished take wrote and saw.
#[derive(Debug)]
pub struct TakeOutcome {
    /// The file written and its segments.
    pub summary: TakeSummary,
    /// Samples per joint, those missing, ticks without a row.
    pub stats: AssemblyStats,
    /// What ended the take.
    pub stopped_by: &'static str,
    /// Wall time from the take's start, s.
    pub wall_s: f64,
    /// The process's CPU time over the take, s.
    pub cpu_s: f64,
    /// Malformed payloads rejected.
    pub rejected: u64,
    /// The simulated hand's force magnitudes, N, sorted (empty without a hand).
    pub hand_forces_n: Vec<f64>,
}

impl TakeOutcome {
    /// States the recorder gave up and ticks with no state at all: a take with either is not a
    /// whole demonstration (`pliant plan` refuses it).
    pub fn lost(&self) -> (u64, u64) {
        (self.stats.missing_per_joint.iter().sum(), self.stats.ticks_without_row)
    }

    /// The take's report, as `pliant record` prints it (JSON).
    pub fn report(&self) -> serde_json::Value {
        let forces = &self.hand_forces_n;
        let hand = (!forces.is_empty()).then(|| {
            serde_json::json!({
                "samples": forces.len(),
                "rms_n": (forces.iter().map(|f| f * f).sum::<f64>() / forces.len() as f64).sqrt(),
                "p50_n": percentile(forces, 0.5),
                "p95_n": percentile(forces, 0.95),
                "max_n": percentile(forces, 1.0),
            })
        });
        let (summary, stats) = (&self.summary, &self.stats);
        serde_json::json!({
            "take": summary.path,
            "stopped_by": self.stopped_by,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "cpu_share_of_one_core": self.cpu_s / self.wall_s,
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
            "rejected_payloads": self.rejected,
            "hand_force": hand,
            "bytes": summary.bytes,
        })
    }
}

/// Switches every agent; refusals are an error listing each joint's reason.
pub async fn switch(session: &zenoh::Session, keys: &Keys, joints: usize, request: &ModeRequest) -> Result<()> {
    let replies = record::set_modes(session, keys, joints, request, MODE_TIMEOUT).await?;
    let refused: Vec<String> = replies
        .iter()
        .filter(|r| !r.accepted)
        .map(|r| format!("joint {}: {}", r.joint, r.reason.as_deref().unwrap_or("refused")))
        .collect();
    if !refused.is_empty() {
        return Err(FleetError::Invalid {
            what: format!("the mode request `{}`", request.mode),
            why: format!("was refused by the agents: {}", refused.join("; ")),
        });
    }
    Ok(())
}

/// What the writer thread shares with the progress reports.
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

fn report_error(what: &str, path: &std::path::Path) -> impl FnOnce(pliant_report::ReportError) -> FleetError {
    let what = format!("{what} {}", path.display());
    move |source| FleetError::Report { what, source }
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
    let path = writer.partial_path().to_path_buf();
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
                        writer.push(row).map_err(report_error("writing", &path))?;
                    }
                }
                // The hand acts before the take too (it holds the path's start): its samples of
                // ticks before the take are no part of it, as the states are not.
                TakeEvent::Hand(h) if h.seq <= seen_through => {}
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
                            writer.mark(last_t, seg).map_err(report_error("writing", &path))?;
                            let _ = applied.send(RecordAction::Mark);
                        }
                    }
                    RecordAction::Start => {}
                },
            }
            // A stop from the control key, or from the caller (the stop signal, `seconds`):
            // states keep coming, so stop at once (what came after the stop is not in the take).
            if stopped_by_control || stop.load(Ordering::Relaxed) {
                break;
            }
        }
        if disconnected || stopped_by_control || stop.load(Ordering::Relaxed) {
            break;
        }
    }
    for row in assembler.flush() {
        writer.push(row).map_err(report_error("writing", &path))?;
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

/// The subscriptions closed under the take.
fn closed() -> FleetError {
    FleetError::Invalid { what: "the take's subscriptions".into(), why: "closed".into() }
}

/// Records one take of `keys`' robot (its `meta.joints` joints) into `plan.out` (see the module
/// docs).
/// `stop` fires on the caller's stop (a signal); `notice` hears what happens as it happens. The
/// take's file is complete when this returns `Ok`; on an error before the take started nothing
/// is written.
pub async fn take(
    session: &zenoh::Session,
    keys: &Keys,
    meta: TakeMeta,
    fk: ForwardKinematics,
    plan: &TakePlan,
    mut stop: tokio::sync::watch::Receiver<bool>,
    notice: &mut (dyn FnMut(TakeNotice) + Send),
) -> Result<TakeOutcome> {
    let joints = meta.joints;
    let ack = |action| RecordAck { action, take: plan.out.display().to_string() };
    let feed = record::subscribe(session, keys).await?;
    if let Some(m) = &plan.mode {
        switch(session, keys, joints, m).await?;
        notice(TakeNotice::Switched(m.mode));
        // Let the blend finish before the take starts.
        tokio::time::sleep(Duration::from_secs_f64(plan.ramp_s)).await;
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
                    return Err(FleetError::Timeout {
                        what: format!(
                            "no free-running state from joints {silent:?}: is the robot's plant node running in real \
                             time with --free-run (or --hand)?"
                        ),
                        after: MODE_TIMEOUT,
                    });
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            Err(std::sync::mpsc::TryRecvError::Disconnected) => return Err(closed()),
        }
    }
    let writer = TakeWriter::create(&plan.out, meta, fk).map_err(report_error("creating the take", &plan.out))?;
    let partial = writer.partial_path().to_path_buf();
    // Announced (with the take's file) from now on until the take ends, so that `pliant take`
    // finds this recorder.
    let recording = Arc::new(AtomicBool::new(false));
    let _announced = record::announce(session.clone(), keys.clone(), plan.out.display().to_string(), recording.clone());
    if plan.wait_start {
        notice(TakeNotice::WaitingForStart);
        loop {
            tokio::select! {
                _ = stop.changed() => {
                    drop(writer);
                    let _ = std::fs::remove_file(&partial);
                    return Err(FleetError::Invalid {
                        what: "the take".into(),
                        why: "was stopped before it started: nothing written".into(),
                    });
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
                    Err(std::sync::mpsc::TryRecvError::Disconnected) => return Err(closed()),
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
    let stop_writing = Arc::new(AtomicBool::new(false));
    let rejects = feed.rejects.clone();
    let (applied_tx, applied) = std::sync::mpsc::channel();
    let worker = {
        let (live, stop_writing) = (live.clone(), stop_writing.clone());
        std::thread::Builder::new()
            .name("pliant-take".into())
            .spawn(move || write_events(&feed.events, writer, joints, seen_through, &stop_writing, &live, &applied_tx))
            .map_err(FleetError::io("starting the take's writer thread"))?
    };
    let mut tick = tokio::time::interval(PROGRESS_EVERY);
    let reason = loop {
        tokio::select! {
            _ = stop.changed() => break "interrupted",
            _ = tick.tick() => {}
        }
        // Marks (and a stop) the writer applied are acknowledged to their senders.
        while let Ok(action) = applied.try_recv() {
            record::acknowledge(session, keys, &ack(action)).await?;
        }
        if worker.is_finished() {
            break "a stop on the control key";
        }
        if plan.seconds.is_some_and(|s| started.elapsed().as_secs_f64() >= s) {
            break "--seconds reached";
        }
        let live_joints = live
            .last_state
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .iter()
            .filter(|t| t.is_some_and(|t| t.elapsed() < LIVE))
            .count();
        notice(TakeNotice::Progress {
            elapsed_s: started.elapsed().as_secs_f64(),
            samples: live.samples.load(Ordering::Relaxed),
            rows: live.rows.load(Ordering::Relaxed),
            live_joints,
        });
    };
    stop_writing.store(true, Ordering::Relaxed);
    let written = worker.join().map_err(|_| FleetError::Panicked { what: "the take's writer thread".into() })??;
    while let Ok(action) = applied.try_recv() {
        record::acknowledge(session, keys, &ack(action)).await?;
    }
    let wall_s = started.elapsed().as_secs_f64();
    let cpu_s = cpu_time_s() - cpu_at_start;
    if plan.mode.is_some() {
        let hold = ModeRequest { mode: AgentMode::Hold, d_rad: Some(plan.hold_d_rad), ramp_s: plan.ramp_s.min(1.0) };
        match switch(session, keys, joints, &hold).await {
            Ok(()) => notice(TakeNotice::BackInHold(plan.hold_d_rad)),
            Err(err) => notice(TakeNotice::HoldFailed(err.to_string())),
        }
    }
    let stats = written.assembler.stats().clone();
    let summary = written.writer.finish().map_err(report_error("finishing the take", &plan.out))?;
    let mut hand_forces_n = written.hand_forces_n;
    hand_forces_n.sort_by(f64::total_cmp);
    Ok(TakeOutcome {
        summary,
        stats,
        stopped_by: if written.stopped_by_control { "a stop on the control key" } else { reason },
        wall_s,
        cpu_s,
        rejected: rejects.count(),
        hand_forces_n,
    })
}
