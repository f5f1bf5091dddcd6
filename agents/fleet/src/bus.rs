//! zenoh sessions and typed publish/decode.

use crate::error::{FleetError, Result};
use pliant_msgs::{encode, Message};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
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
        writeln!(out, "{}{line}", crate::supervisor::LOCATORS_LINE)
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

/// Publishes one payload (JSON, reliable, blocking under congestion: nothing may be lost).
pub async fn put<M: Message>(session: &Session, key: &str, message: &M) -> Result<()> {
    session
        .put(key, encode(message))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("publishing on {key}"), source })
}

/// A declared publisher for per-tick traffic (express: not batched).
pub async fn publisher(
    session: &Session,
    key: String,
    drop_when_congested: bool,
) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(if drop_when_congested { CongestionControl::Drop } else { CongestionControl::Block })
        .express(true)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("declaring a publisher on {key}"), source })
}

/// A publisher for per-tick messages that are watched rather than waited for (states): reliable
/// and blocking like the others, but not express, so zenoh batches them (a recorder of a 1 kHz
/// robot then wakes once per batch, not once per message).
pub async fn batched_publisher(session: &Session, key: String) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .express(false)
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("declaring a publisher on {key}"), source })
}

/// Publishes with a declared publisher.
pub async fn send<M: Message>(publisher: &zenoh::pubsub::Publisher<'static>, message: &M) -> Result<()> {
    publisher
        .put(encode(message))
        .await
        .map_err(|source| FleetError::Zenoh { what: format!("publishing on {}", publisher.key_expr()), source })
}
