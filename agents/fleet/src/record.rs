//! Kinesthetic recording over zenoh: switching a robot's agents between modes (a query on
//! `.../joint/*/mode` that every agent answers), takes' start, stop and marks on
//! `.../record/control`, and the feed a recorder writes from: every joint's free-running states
//! (trial 0) in batches on `.../joint/*/states`, a simulated hand's samples on `.../plant/hand`, and the
//! control messages, as [`TakeEvent`]s on a channel (the take file itself is
//! `pliant_report::take`).

use crate::bus::{decode_sample, put, Rejects};
use crate::error::{FleetError, Result};
use pliant_msgs::{
    decode, encode, HandBatch, HandSample, Keys, ModeReply, ModeRequest, RecordAck, RecordAction, RecordControl,
    RecordStatus, State, StateBatch,
};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Duration;
use zenoh::bytes::Encoding;
use zenoh::query::QueryTarget;
use zenoh::Session;

/// Asks every agent of `keys`' robot to switch mode; returns the `joints` replies by joint. The
/// query is repeated (every 200 ms, for the joints that have not answered: a session just opened
/// learns the agents' queryables a moment later) until every joint answered or `timeout`; then
/// the joints missing are an error naming them, as is an error reply.
pub async fn set_modes(
    session: &Session,
    keys: &Keys,
    joints: usize,
    request: &ModeRequest,
    timeout: Duration,
) -> Result<Vec<ModeReply>> {
    let deadline = tokio::time::Instant::now() + timeout;
    let mut by_joint: Vec<Option<ModeReply>> = vec![None; joints];
    loop {
        let missing: Vec<usize> = (0..joints).filter(|&i| by_joint[i].is_none()).collect();
        if missing.is_empty() {
            return Ok(by_joint.into_iter().flatten().collect());
        }
        let now = tokio::time::Instant::now();
        if now >= deadline {
            return Err(FleetError::Timeout {
                what: format!(
                    "no mode reply from the agents of joints {missing:?} on {} (are they running and reachable? In an \
                     authenticated fleet, access control drops the query silently when the credential used may not \
                     ask for modes: the robot's operator may, the default for a fleet `fleet up` started here)",
                    keys.all_modes()
                ),
                after: timeout,
            });
        }
        // One query per joint still missing: a joint that answered is not switched twice.
        for &i in &missing {
            let key = keys.mode(i);
            let replies = session
                .get(key.clone())
                .payload(encode(request))
                .encoding(Encoding::APPLICATION_JSON)
                .target(QueryTarget::All)
                .timeout((deadline - now).min(Duration::from_secs(2)))
                .await
                .map_err(FleetError::zenoh(format!("querying {key}")))?;
            while let Ok(reply) = replies.recv_async().await {
                match reply.result() {
                    Ok(sample) => {
                        let r = decode::<ModeReply>(&sample.payload().to_bytes()).map_err(|source| {
                            FleetError::Decode { what: format!("a mode reply on {}", sample.key_expr()), source }
                        })?;
                        if r.joint as usize == i {
                            by_joint[i] = Some(r);
                        }
                    }
                    Err(err) => {
                        return Err(FleetError::Invalid {
                            what: format!("the mode request on {key}"),
                            why: format!("was refused: {}", String::from_utf8_lossy(&err.payload().to_bytes())),
                        })
                    }
                }
            }
        }
        if by_joint.iter().any(Option::is_none) {
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }
}

/// Publishes a take's start, stop or mark.
pub async fn control(session: &Session, keys: &Keys, message: &RecordControl) -> Result<()> {
    put(session, &keys.record_control(), message).await
}

/// How a take's control went ([`control_acknowledged`]).
#[derive(Debug, Clone, PartialEq)]
pub enum ControlOutcome {
    /// No recorder that could apply the control announced itself (nothing was published): the
    /// recorders seen are in the other state (recording for a `start`, waiting for a `stop` or
    /// `mark`), or none is reachable.
    NoRecorder { seen: Vec<RecordStatus> },
    /// Published; these recorders acknowledged it (none: access control, or the recorder, dropped
    /// it).
    Acknowledged(Vec<RecordAck>),
}

/// Publishes a take's start, stop or mark for a recorder that can apply it: first waits (at most
/// `wait`) for a recorder's status (`.../record/status`) in the state the action needs (waiting
/// for a `start`; recording for a `stop` or `mark`): heard, it is linked, so it receives what is
/// published now. Then publishes the control and collects the acknowledgements of that action
/// (`.../record/ack`) for at most `wait` (and 300 ms after the first, for other recorders).
pub async fn control_acknowledged(
    session: &Session,
    keys: &Keys,
    message: &RecordControl,
    wait: Duration,
) -> Result<ControlOutcome> {
    let subscribe = |key: String| async move {
        session.declare_subscriber(key.clone()).await.map_err(FleetError::zenoh(format!("subscribing to {key}")))
    };
    let acks = subscribe(keys.record_ack()).await?;
    let statuses = subscribe(keys.record_status()).await?;
    let rejects = Rejects::default();
    let wanted = message.action != RecordAction::Start;
    let deadline = tokio::time::Instant::now() + wait;
    let mut seen: Vec<RecordStatus> = Vec::new();
    loop {
        let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, statuses.recv_async()).await else {
            return Ok(ControlOutcome::NoRecorder { seen });
        };
        let Some(status) = decode_sample::<RecordStatus>(&sample, &rejects) else { continue };
        if status.recording == wanted {
            break;
        }
        if !seen.contains(&status) {
            seen.push(status);
        }
    }
    put(session, &keys.record_control(), message).await?;
    let mut deadline = tokio::time::Instant::now() + wait;
    let mut got = Vec::new();
    while let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, acks.recv_async()).await {
        let Some(ack) = decode_sample::<RecordAck>(&sample, &rejects) else { continue };
        if ack.action == message.action {
            got.push(ack);
            deadline = deadline.min(tokio::time::Instant::now() + Duration::from_millis(300));
        }
    }
    Ok(ControlOutcome::Acknowledged(got))
}

/// A recorder's status every 200 ms on `.../record/status` (`take`, and `recording` as it is at
/// each publication) until the returned [`Announcement`] is dropped.
pub fn announce(
    session: Session,
    keys: Keys,
    take: String,
    recording: Arc<std::sync::atomic::AtomicBool>,
) -> Announcement {
    Announcement(tokio::spawn(async move {
        let mut every = tokio::time::interval(Duration::from_millis(200));
        loop {
            every.tick().await;
            let status =
                RecordStatus { take: take.clone(), recording: recording.load(std::sync::atomic::Ordering::SeqCst) };
            if let Err(err) = crate::bus::put_telemetry(&session, &keys.record_status(), &status, true).await {
                tracing::warn!(%err, "could not publish the recorder's status");
            }
        }
    }))
}

/// A recorder's announcements ([`announce`]); they stop when this is dropped.
#[derive(Debug)]
pub struct Announcement(tokio::task::JoinHandle<()>);

impl Drop for Announcement {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// A recorder's acknowledgement of a control it applied (to its sender, [`control_acknowledged`]).
pub async fn acknowledge(session: &Session, keys: &Keys, ack: &RecordAck) -> Result<()> {
    crate::bus::put_when_heard(session, &keys.record_ack(), ack, zenoh::qos::Priority::Data, Duration::from_secs(1))
        .await
        .map(|_| ())
}

/// What a recorder receives.
#[derive(Debug, Clone, PartialEq)]
pub enum TakeEvent {
    /// A joint's free-running state (the joint, the state).
    State(usize, State),
    Hand(HandSample),
    Control(RecordControl),
}

/// The subscriptions of a recorder; events arrive on [`TakeFeed::events`] until it is dropped.
#[derive(Debug)]
pub struct TakeFeed {
    pub events: mpsc::Receiver<TakeEvent>,
    /// Malformed payloads on the take's keys.
    pub rejects: Arc<Rejects>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// Subscribes to the take's keys of `keys`' robot (see the module docs). States of trials (not
/// trial 0) are left out.
pub async fn subscribe(session: &Session, keys: &Keys) -> Result<TakeFeed> {
    let (tx, rx) = mpsc::channel::<TakeEvent>();
    let rejects = Arc::new(Rejects::default());
    let mut subscribers = Vec::new();
    {
        let (tx, rejects, k) = (tx.clone(), rejects.clone(), keys.clone());
        let key = keys.all_state_batches();
        subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let Some(joint) = k.joint_of(sample.key_expr().as_str()) else { return };
                    if let Some(batch) = decode_sample::<StateBatch>(&sample, &rejects) {
                        for s in batch.states.into_iter().filter(|s| s.trial == 0) {
                            let _ = tx.send(TakeEvent::State(joint, s));
                        }
                    }
                })
                .await
                .map_err(FleetError::zenoh(format!("subscribing to {key}")))?,
        );
    }
    {
        let (tx, rejects) = (tx.clone(), rejects.clone());
        let key = keys.plant_hand();
        subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    if let Some(batch) = decode_sample::<HandBatch>(&sample, &rejects) {
                        for h in batch.samples {
                            let _ = tx.send(TakeEvent::Hand(h));
                        }
                    }
                })
                .await
                .map_err(FleetError::zenoh(format!("subscribing to {key}")))?,
        );
    }
    {
        let (tx, rejects) = (tx, rejects.clone());
        let key = keys.record_control();
        subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    if let Some(c) = decode_sample::<RecordControl>(&sample, &rejects) {
                        let _ = tx.send(TakeEvent::Control(c));
                    }
                })
                .await
                .map_err(FleetError::zenoh(format!("subscribing to {key}")))?,
        );
    }
    Ok(TakeFeed { events: rx, rejects, _subscribers: subscribers })
}
