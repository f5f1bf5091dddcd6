//! Every node's counters on the bus: a node publishes its [`NodeStats`] on its `.../stats` key
//! once a second and once more when it stops ([`StatsTask`]); `fleet up` watches them all and sums
//! the last of each ([`StatsWatch`], [`FleetStats`]).

use crate::bus::{put_telemetry, Rejects};
use crate::error::{FleetError, Result};
use pliant_msgs::{decode, Keys, NodeStats};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;
use zenoh::Session;

/// How often a node publishes its counters.
pub const STATS_PERIOD: Duration = Duration::from_secs(1);

/// A node's counters publishing in the background.
#[derive(Debug)]
pub struct StatsTask {
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<()>,
}

fn now_unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

impl StatsTask {
    /// Starts publishing node `node`'s counters (`rejects`, and the access-control denials of this
    /// process, [`crate::acl_audit::denied`]) on `key`.
    pub fn spawn(session: &Session, key: String, node: String, rejects: Arc<Rejects>) -> Self {
        let (stop, mut stopped) = tokio::sync::oneshot::channel();
        let session = session.clone();
        let started_unix_ms = now_unix_ms();
        let task = tokio::spawn(async move {
            let stats = || NodeStats {
                node: node.clone(),
                started_unix_ms,
                rejected: rejects.count(),
                denied: crate::acl_audit::denied().0,
            };
            let mut every = tokio::time::interval(STATS_PERIOD);
            loop {
                tokio::select! {
                    _ = every.tick() => {}
                    _ = &mut stopped => break,
                }
                // Telemetry: dropped rather than waited for on a congested watcher's link.
                if let Err(err) = put_telemetry(&session, &key, &stats(), true).await {
                    tracing::debug!(%err, "publishing the node's stats");
                }
            }
            // The last counts are waited for (`fleet up` sums them).
            if let Err(err) = put_telemetry(&session, &key, &stats(), false).await {
                tracing::debug!(%err, "publishing the node's last stats");
            }
        });
        Self { stop, task }
    }

    /// Publishes the counters one last time and stops.
    pub async fn finish(self) {
        let _ = self.stop.send(());
        let _ = self.task.await;
    }
}

/// The counters of a fleet's nodes: the last [`NodeStats`] of each node run (a restarted node is
/// a new run: its counts add to its earlier run's).
#[derive(Debug, Clone, Default)]
pub struct FleetStats {
    /// By (key, start time).
    pub runs: BTreeMap<(String, u64), NodeStats>,
    /// Messages the watcher's own session (`fleet up`'s) denied: counted in [`Self::denied`],
    /// but no node run.
    pub watcher_denied: u64,
}

impl FleetStats {
    /// Payloads rejected, over every node.
    pub fn rejected(&self) -> u64 {
        self.runs.values().fold(0u64, |a, s| a.saturating_add(s.rejected))
    }
    /// Messages denied by access control, over every node.
    pub fn denied(&self) -> u64 {
        self.runs.values().fold(self.watcher_denied, |a, s| a.saturating_add(s.denied))
    }
    /// Node runs heard from.
    pub fn nodes(&self) -> usize {
        self.runs.len()
    }
}

/// `fleet up`'s watch on its nodes' counters: a zenoh session of its own (the observer's in an
/// authenticated fleet) subscribed to every `.../stats` key of the fleet.
#[derive(Debug)]
pub struct StatsWatch {
    _session: Session,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    seen: Arc<Mutex<FleetStats>>,
}

impl StatsWatch {
    /// Joins fleet `fleet` with `config` (linking to `connect`) and starts watching.
    pub fn start(fleet: &str, config: zenoh::Config) -> Result<Self> {
        use zenoh::Wait;
        let session = zenoh::open(config).wait().map_err(FleetError::zenoh("opening the stats watch's session"))?;
        let key = Keys::any_robot(fleet)?.all_stats();
        let seen: Arc<Mutex<FleetStats>> = Arc::default();
        let into = seen.clone();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |s| {
                let Ok(stats) = decode::<NodeStats>(&s.payload().to_bytes()) else {
                    tracing::warn!(key = %s.key_expr(), "ignored malformed node stats");
                    return;
                };
                let mut seen = into.lock().unwrap_or_else(PoisonError::into_inner);
                seen.runs.insert((s.key_expr().as_str().to_string(), stats.started_unix_ms), stats);
            })
            .wait()
            .map_err(FleetError::zenoh(format!("subscribing to {key}")))?;
        Ok(Self { _session: session, _subscriber: subscriber, seen })
    }

    /// The counters heard so far, after waiting `settle` for the last messages of nodes just
    /// stopped.
    /// The session closes in the background: a QUIC session whose peers are gone takes seconds
    /// to close, and nothing waits for it.
    pub fn finish(self, settle: Duration) -> FleetStats {
        std::thread::sleep(settle);
        let seen = self.seen.lock().unwrap_or_else(PoisonError::into_inner).clone();
        let Self { _session: session, _subscriber: subscriber, .. } = self;
        std::thread::spawn(move || drop((subscriber, session)));
        seen
    }
}
