//! zenoh sessions and typed publish/decode.

use crate::error::{FleetError, Result};
use pliant_msgs::{encode, Message};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Session;

/// How a process joins the zenoh network (shared by every `pliant` process).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// A zenoh JSON5 config file (TLS, user/password, routers...); the flags below override it.
    #[arg(long = "zenoh-config", id = "zenoh_config")]
    pub config_file: Option<PathBuf>,
    /// zenoh mode: peer (default), client or router.
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// Endpoints to listen on, e.g. tcp/127.0.0.1:7447 (repeatable; a peer without a config file
    /// listens on tcp/127.0.0.1:0 when none is given).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoints to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Keep multicast scouting on (off by default: explicit endpoints only).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Once the session is open, print `pliant-locators: [...]` (a JSON array of the locators it
    /// listens on) as a line on stdout: how a supervisor learns a port-0 listener.
    #[arg(long)]
    pub report_locators: bool,
    /// Join as a tool (`fleet status`, and the one-shot `mode`, `take`, `estop`): link to every
    /// node learnt of, but gossip to no one ([`TOOL_GOSSIP_TARGET`]), so that a tool joined to
    /// several robots' learners does not link those robots' nodes to each other, and no node
    /// dials a tool. Set by the commands, not a flag.
    #[arg(skip)]
    pub tool: bool,
}

/// zenoh's `scouting/gossip/target` of a tool (a session that joins a fleet to watch or command
/// it, not one of its nodes): nobody. A peer tells the peers it links to of the peers it knows
/// (zenoh's gossip), and they link to those too; a tool joined to every robot's learner would
/// so make one mesh of every node of the fleet (33 processes of 8 robots each linked to the 32
/// others and the watch, where each robot needs its own few). A tool still hears the learners'
/// gossip and links to the nodes it names (zenoh's target gates sending only).
pub const TOOL_GOSSIP_TARGET: [&str; 0] = [];

/// A node's security (`pliant plant|agent|learner|planner`): authenticated unless `--insecure`.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct NodeSecurity {
    /// Join without authentication: any process that reaches this node's endpoints may then talk
    /// to it as any node (what `fleet up --insecure` gives its nodes). Without it, a node needs a
    /// `--zenoh-config` that authenticates (mutual TLS, as `pliant secure init` writes, or zenoh's
    /// user/password).
    #[arg(long)]
    pub insecure: bool,
}

impl NodeSecurity {
    /// Refuses to start node `node` (e.g. "the planner") unauthenticated unless `--insecure`: its
    /// session must come from a config file that enables mutual TLS
    /// (`transport/link/tls/enable_mtls`) or user/password authentication
    /// (`transport/auth/usrpwd/user`). A [`FleetError::Setup`]: the node exits at once.
    pub fn check(&self, args: &ZenohArgs, node: &str) -> Result<()> {
        if self.insecure {
            return Ok(());
        }
        let advice = "pass --zenoh-config FOLDER/zenoh.json5 (`pliant secure init` writes one per node: its \
                      certificate, the fleet's CA and access control), or --insecure to run without \
                      authentication";
        let Some(path) = &args.config_file else {
            return Err(FleetError::Setup {
                what: format!("{node} without --zenoh-config"),
                why: format!("a node runs authenticated by default: {advice}"),
            });
        };
        let config = zenoh::Config::from_file(path)
            .map_err(FleetError::zenoh(format!("reading zenoh config {}", path.display())))?;
        let get = |key: &str| config.get_json(key).ok().unwrap_or_default();
        let mtls = get("transport/link/tls/enable_mtls") == "true";
        let user = get("transport/auth/usrpwd/user");
        let password = !user.is_empty() && user != "null";
        if mtls || password {
            return Ok(());
        }
        Err(FleetError::Setup {
            what: format!("{node}'s zenoh config {}", path.display()),
            why: format!(
                "it authenticates no one (neither `transport/link/tls/enable_mtls: true` nor \
                 `transport/auth/usrpwd`): {advice}"
            ),
        })
    }
}

/// Opens a session as `args` says.
pub async fn open(args: &ZenohArgs) -> Result<Session> {
    let mut config = match &args.config_file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(FleetError::zenoh(format!("reading zenoh config {}", path.display())))?,
        None => zenoh::Config::default(),
    };
    let set = |config: &mut zenoh::Config, key: &str, value: String| -> Result<()> {
        config.insert_json5(key, &value).map_err(FleetError::zenoh(format!("zenoh config `{key}` = {value}")))
    };
    if !["peer", "client", "router"].contains(&args.mode.as_str()) {
        return Err(FleetError::Invalid {
            what: "--mode".into(),
            why: format!("must be peer, client or router, got `{}`", args.mode),
        });
    }
    if args.config_file.is_none() || args.mode != "peer" {
        set(&mut config, "mode", format!("\"{}\"", args.mode))?;
    }
    if !args.listen.is_empty() {
        set(&mut config, "listen/endpoints", endpoints(&args.listen)?)?;
    } else if args.config_file.is_none() && args.mode == "peer" {
        // Peers meet each other on loopback only (an ephemeral port each), never on the
        // machine's other interfaces; across hosts pass --listen or a config file.
        set(&mut config, "listen/endpoints", r#"["tcp/127.0.0.1:0"]"#.into())?;
    }
    if !args.connect.is_empty() {
        set(&mut config, "connect/endpoints", endpoints(&args.connect)?)?;
    }
    if args.tool {
        set(&mut config, "scouting/gossip/target", serde_json::json!(TOOL_GOSSIP_TARGET).to_string())?;
    }
    if args.config_file.is_none() {
        set(&mut config, "scouting/multicast/enabled", args.multicast_scouting.to_string())?;
        // Start even if the peer or router to connect to is not up yet (zenoh's client mode would
        // exit), and reconnect quickly to a restarted node: retry every 0.1-0.5 s.
        set(&mut config, "connect/exit_on_failure", "false".into())?;
        if args.mode == "client" {
            // A client started before its router waits for it instead of failing.
            set(&mut config, "connect/timeout_ms", "-1".into())?;
        }
        set(
            &mut config,
            "connect/retry",
            r#"{ "period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2 }"#.into(),
        )?;
    }
    let session = zenoh::open(config).await.map_err(FleetError::zenoh("opening the zenoh session"))?;
    if args.report_locators {
        use std::io::Write;
        let locators: Vec<String> = session.info().locators().await.iter().map(ToString::to_string).collect();
        let line = serde_json::to_string(&locators)
            .map_err(|source| FleetError::Json { what: "encoding the locators".into(), source })?;
        let mut out = std::io::stdout().lock();
        writeln!(out, "{LOCATORS_LINE}{line}")
            .and_then(|()| out.flush())
            .map_err(FleetError::io("printing the locators"))?;
    }
    Ok(session)
}

/// Endpoints as the JSON array zenoh's config takes.
fn endpoints(list: &[String]) -> Result<String> {
    serde_json::to_string(list).map_err(|source| FleetError::Json { what: "encoding endpoints".into(), source })
}

/// Counts payloads rejected by strict decoding.
#[derive(Debug, Default)]
pub struct Rejects(AtomicU64);

impl Rejects {
    pub fn count(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }

    /// Counts one more.
    pub fn add_one(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
}

/// The line a node started with `--report-locators` prints on its stdout once its session is
/// open: this prefix, then a JSON array of the locators it listens on (read by the supervisor).
pub const LOCATORS_LINE: &str = "pliant-locators: ";

/// Decodes a sample's payload as `M`; a malformed one is counted, logged and dropped.
/// A version 1 payload (an older sender) is decoded, and said so on the first and then every
/// 1000th.
pub fn decode_sample<M: Message>(sample: &Sample, rejects: &Rejects) -> Option<M> {
    match pliant_msgs::decode_versioned::<M>(&sample.payload().to_bytes()) {
        Ok((m, version)) => {
            if version < pliant_msgs::SCHEMA_VERSION {
                static OLDER: AtomicU64 = AtomicU64::new(0);
                let n = OLDER.fetch_add(1, Ordering::Relaxed);
                if n.is_multiple_of(1000) {
                    tracing::warn!(
                        key = %sample.key_expr(),
                        version,
                        speaks = pliant_msgs::SCHEMA_VERSION,
                        total = n + 1,
                        "decoded a payload from an older sender; upgrade it"
                    );
                }
            }
            Some(m)
        }
        Err(err) => {
            rejects.0.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(key = %sample.key_expr(), %err, total = rejects.count(), "rejected a payload");
            None
        }
    }
}

// Quality of service: two paths that never share a queue (see `docs/PROTOCOL.md`, "Quality of
// service"). zenoh keeps one transmission queue per priority on every link and drains them in
// priority order, so a congested watcher's link fills only the telemetry queues.
//
// - The control path (encoder readings, motor commands, the trial's go, the emergency stop):
//   priority `RealTime`, express (never batched), blocking under congestion: a lost one would be a
//   lost tick, and nothing but control traffic shares its queue.
// - Coordination (tables, acknowledgements, trial announcements, logs): priority `Data`,
//   blocking: per trial, and the learner waits for them.
// - Telemetry for watchers (states, state batches, statuses, stats, the simulated hand): priority
//   `DataLow`, published off the control thread ([`Telemetry`]); per-tick states are dropped
//   under congestion, batches block only their own telemetry thread (a bounded buffer: what does
//   not fit is dropped and counted, and a watcher sees the gap in `seq`).

/// The control path's priority.
pub const CONTROL_PRIORITY: Priority = Priority::RealTime;
/// Telemetry's priority.
pub const TELEMETRY_PRIORITY: Priority = Priority::DataLow;

/// Publishes one coordination payload (JSON, reliable, priority `Data`, blocking under
/// congestion: nothing may be lost).
pub async fn put<M: Message>(session: &Session, key: &str, message: &M) -> Result<()> {
    session
        .put(key, encode(message))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .priority(Priority::Data)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("publishing on {key}"), source })
}

/// Publishes one control-path payload once (the trial's go, the emergency stop): priority
/// `RealTime`, express, blocking.
pub async fn put_control<M: Message>(session: &Session, key: &str, message: &M) -> Result<()> {
    session
        .put(key, encode(message))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .priority(CONTROL_PRIORITY)
        .express(true)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("publishing on {key}"), source })
}

/// How long a node that stopped its motors on an emergency stop waits for the stop's sender's
/// subscription before it publishes its acknowledgement (the sender subscribes before it sends).
pub const ESTOP_ACK_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Publishes one payload (JSON, reliable, blocking under congestion; express at `RealTime`) once
/// zenoh knows a subscriber of `key` (the publisher's matching status), waiting at most `wait`.
/// A put made before a new subscription has reached this session is dropped at the source; an
/// acknowledgement published just after its requester subscribed is such a put. Returns whether
/// a subscriber was known.
pub async fn put_when_heard<M: Message>(
    session: &Session,
    key: &str,
    message: &M,
    priority: Priority,
    wait: std::time::Duration,
) -> Result<bool> {
    let publisher = session
        .declare_publisher(key.to_owned())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .priority(priority)
        .express(priority == CONTROL_PRIORITY)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("declaring a publisher on {key}"), source })?;
    let heard = wait_for_subscriber(&publisher, wait).await?;
    publisher
        .put(encode(message))
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("publishing on {key}"), source })?;
    publisher
        .undeclare()
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("undeclaring the publisher on {key}"), source })?;
    Ok(heard)
}

/// Waits until `publisher` has a matching subscriber (polled every 5 ms), at most `wait`; returns
/// whether it has one.
pub async fn wait_for_subscriber(publisher: &zenoh::pubsub::Publisher<'_>, wait: std::time::Duration) -> Result<bool> {
    let deadline = tokio::time::Instant::now() + wait;
    loop {
        let status = publisher.matching_status().await.map_err(|source| FleetError::Zenoh {
            what: format!("reading the matching status of {}", publisher.key_expr()),
            source,
        })?;
        if status.matching() {
            return Ok(true);
        }
        if tokio::time::Instant::now() >= deadline {
            return Ok(false);
        }
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
}

/// Publishes one telemetry payload (a status, a node's stats): priority `DataLow`; `droppable`:
/// dropped rather than waited for when a watcher's link is congested.
pub async fn put_telemetry<M: Message>(session: &Session, key: &str, message: &M, droppable: bool) -> Result<()> {
    session
        .put(key, encode(message))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(if droppable { CongestionControl::Drop } else { CongestionControl::Block })
        .priority(TELEMETRY_PRIORITY)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("publishing on {key}"), source })
}

/// A declared publisher on the control path (per-tick readings and commands): priority
/// `RealTime`, express, blocking.
pub async fn control_publisher(session: &Session, key: String) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .priority(CONTROL_PRIORITY)
        .express(true)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("declaring a publisher on {key}"), source })
}

/// A declared telemetry publisher: priority `DataLow`, batched by zenoh (not express); per-tick
/// messages are `droppable` (dropped under congestion), batches meant for recorders are not
/// (they block their [`Telemetry`] thread, never the control path).
pub async fn telemetry_publisher(
    session: &Session,
    key: String,
    droppable: bool,
) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(if droppable { CongestionControl::Drop } else { CongestionControl::Block })
        .priority(TELEMETRY_PRIORITY)
        .express(false)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("declaring a publisher on {key}"), source })
}

/// A telemetry stream off the control thread: the control thread [`Telemetry::offer`]s items
/// (never blocking: an item that does not fit the bounded buffer is dropped and counted), a
/// thread of its own hands them to `publish` (which may block on a congested watcher). In a
/// real-time node that thread runs under normal scheduling ([`crate::rt::leave_realtime`]): the
/// control thread's `SCHED_FIFO` preempts it, so encoding for watchers never delays a tick.
#[derive(Debug)]
pub struct Telemetry<T> {
    tx: std::sync::mpsc::SyncSender<T>,
    dropped: std::sync::Arc<AtomicU64>,
}

impl<T: Send + 'static> Telemetry<T> {
    /// Starts the thread `name` with a buffer of `capacity` items; it ends once the stream is
    /// dropped and its buffer drained.
    pub fn spawn(name: String, capacity: usize, mut publish: impl FnMut(T) + Send + 'static) -> Result<Self> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<T>(capacity);
        std::thread::Builder::new()
            .name(name)
            .spawn(move || {
                // A watcher's demand is served at normal priority in a real-time node.
                if let Err(err) = crate::rt::leave_realtime() {
                    tracing::warn!(%err, "a telemetry thread could not leave real-time scheduling");
                }
                for item in rx {
                    publish(item);
                }
            })
            .map_err(FleetError::io("starting a telemetry thread"))?;
        Ok(Self { tx, dropped: std::sync::Arc::default() })
    }

    /// Hands `item` to the thread; false (and counted) when the buffer is full.
    pub fn offer(&self, item: T) -> bool {
        match self.tx.try_send(item) {
            Ok(()) => true,
            Err(_) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Items dropped so far because the buffer was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// Publishes with a declared publisher.
pub async fn send<M: Message>(publisher: &zenoh::pubsub::Publisher<'static>, message: &M) -> Result<()> {
    publisher
        .put(encode(message))
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("publishing on {}", publisher.key_expr()), source })
}
