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
            let stats = |peers: usize| NodeStats {
                node: node.clone(),
                started_unix_ms,
                rejected: rejects.count(),
                denied: crate::acl_audit::denied().0,
                peers: u32::try_from(peers).unwrap_or(u32::MAX),
            };
            let mut every = tokio::time::interval(STATS_PERIOD);
            loop {
                tokio::select! {
                    _ = every.tick() => {}
                    _ = &mut stopped => break,
                }
                let peers = session.info().peers_zid().await.count();
                // Telemetry: dropped rather than waited for on a congested watcher's link.
                if let Err(err) = put_telemetry(&session, &key, &stats(peers), true).await {
                    tracing::debug!(%err, "publishing the node's stats");
                }
            }
            // The last counts are waited for (`fleet up` sums them).
            let peers = session.info().peers_zid().await.count();
            if let Err(err) = put_telemetry(&session, &key, &stats(peers), false).await {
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
    /// By (key, start time): the run's last stats, except `peers`, the most it said it was
    /// linked to in any of them (a node's last stats are sent as its peers stop).
    pub runs: BTreeMap<(String, u64), NodeStats>,
    /// Messages the watcher's own session (`fleet up`'s) denied: counted in [`Self::denied`],
    /// but no node run.
    pub watcher_denied: u64,
    /// Stats messages not counted: a run beyond [`MAX_RUNS_PER_NODE`] of one key, or one whose
    /// start time is not within this fleet's life (a node's key cannot invent runs to inflate or
    /// wrap the sums).
    pub ignored: u64,
}

/// The most runs counted per stats key (a node restarted more often in one fleet is not
/// believed: the supervisor stops a node failing 5 times in a row).
pub const MAX_RUNS_PER_NODE: usize = 64;

impl FleetStats {
    /// Payloads rejected, over every node.
    pub fn rejected(&self) -> u64 {
        self.runs.values().fold(0u64, |a, s| a.saturating_add(s.rejected))
    }
    /// Messages denied by access control, over every node.
    pub fn denied(&self) -> u64 {
        self.runs.values().fold(self.watcher_denied, |a, s| a.saturating_add(s.denied))
    }
    /// The most zenoh peers one node run said it was linked to, in any of its stats.
    pub fn max_peers(&self) -> u32 {
        self.runs.values().map(|s| s.peers).max().unwrap_or(0)
    }
    /// Node runs heard from.
    pub fn nodes(&self) -> usize {
        self.runs.len()
    }

    /// Counts `stats` heard on `key` (at `now_ms`, by a watch started at `watch_started_ms`),
    /// or ignores it (false, counted in [`Self::ignored`]). A run is named by its key (which
    /// access control lets only that node publish), not by the `node` it claims; a key has at
    /// most [`MAX_RUNS_PER_NODE`] runs, each started within the watch's life (a minute's slack
    /// for clocks).
    pub fn record(&mut self, key: String, stats: NodeStats, watch_started_ms: u64, now_ms: u64) -> bool {
        const SLACK_MS: u64 = 60_000;
        let started = stats.started_unix_ms;
        let known = self.runs.contains_key(&(key.clone(), started));
        let runs = self.runs.range((key.clone(), 0)..=(key.clone(), u64::MAX)).count();
        let in_life =
            started.saturating_add(SLACK_MS) >= watch_started_ms && started <= now_ms.saturating_add(SLACK_MS);
        if !known && (runs >= MAX_RUNS_PER_NODE || !in_life) {
            self.ignored = self.ignored.saturating_add(1);
            return false;
        }
        let peers = self.runs.get(&(key.clone(), started)).map_or(0, |s| s.peers).max(stats.peers);
        self.runs.insert((key, started), NodeStats { peers, ..stats });
        true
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
        let watch_started = now_unix_ms();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |s| {
                let Ok(stats) = decode::<NodeStats>(&s.payload().to_bytes()) else {
                    tracing::warn!(key = %s.key_expr(), "ignored malformed node stats");
                    return;
                };
                let key = s.key_expr().as_str().to_string();
                let mut seen = into.lock().unwrap_or_else(PoisonError::into_inner);
                if !seen.record(key.clone(), stats, watch_started, now_unix_ms()) && seen.ignored.is_power_of_two() {
                    tracing::warn!(%key, ignored = seen.ignored, "ignored node stats: too many runs of one node, or a start outside the fleet's life");
                }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(started: u64, rejected: u64) -> NodeStats {
        NodeStats { node: "robot0.agent0".into(), started_unix_ms: started, rejected, denied: 0, peers: 0 }
    }

    /// Counters that cannot be faked (issue 31): one node's key inventing runs is bounded, runs
    /// outside the fleet's life are not counted, a run's last stats replace its earlier ones,
    /// and the sums saturate instead of wrapping.
    #[test]
    fn a_node_cannot_invent_runs_or_wrap_the_sums() {
        let (t0, now) = (1_000_000_000, 1_000_100_000);
        let mut f = FleetStats::default();
        let key = "pliant/f/robot0/joint/0/stats".to_string();
        for k in 0..2048 {
            f.record(key.clone(), stats(t0 + k, u64::MAX / 8), t0, now);
        }
        assert_eq!(f.nodes(), MAX_RUNS_PER_NODE);
        assert_eq!(f.ignored, 2048 - MAX_RUNS_PER_NODE as u64);
        assert_eq!(f.rejected(), u64::MAX, "saturated, not wrapped");
        // Another node's key counts apart; a run's later stats replace its earlier ones.
        let other = "pliant/f/robot0/plant/stats".to_string();
        assert!(f.record(other.clone(), stats(t0 + 5, 3), t0, now));
        assert!(f.record(other.clone(), stats(t0 + 5, 4), t0, now));
        assert_eq!(f.runs[&(other.clone(), t0 + 5)].rejected, 4);
        // Started long before the fleet, or in the future: not believed.
        assert!(!f.record(other.clone(), stats(t0 - 120_000, 1), t0, now));
        assert!(!f.record(other, stats(now + 120_000, 1), t0, now));
        assert_eq!(f.nodes(), MAX_RUNS_PER_NODE + 1);
    }

    /// A run's peers are the most it said, its other counts the last: a node's last stats are
    /// sent as its peers stop.
    #[test]
    fn a_run_keeps_the_most_peers_it_said_and_its_last_counts() {
        let (t0, now) = (1_000_000_000, 1_000_100_000);
        let mut f = FleetStats::default();
        let key = "pliant/f/robot0/plant/stats".to_string();
        for (peers, rejected) in [(2, 0), (5, 1), (0, 3)] {
            assert!(f.record(key.clone(), NodeStats { peers, ..stats(t0, rejected) }, t0, now));
        }
        f.record("pliant/f/robot0/learner/stats".into(), NodeStats { peers: 4, ..stats(t0, 0) }, t0, now);
        assert_eq!((f.max_peers(), f.runs[&(key, t0)].rejected, f.rejected()), (5, 3, 3));
    }
}
