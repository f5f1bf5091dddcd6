//! Authentication and access control for a fleet: one X.509 certificate per node, signed by a
//! certificate authority made for the fleet, and zenoh's access control on every node keyed by the
//! certificate's common name, so each node may publish only its own keys and receive only what it
//! needs.
//!
//! The trust model: the nodes of a fleet are zenoh *peers* that link to each other directly over
//! QUIC (TLS 1.3 inside; zenoh's `tls/` link is unsound under concurrent reads and writes,
//! eclipse-zenoh/zenoh#2557, see [`crate::supervisor::SECURE_LOOPBACK_ANY_PORT`]) with mutual
//! authentication (`enable_mtls`, which zenoh's QUIC link reads from the same `transport/link/tls`
//! section): on every link each side presents a certificate
//! of the fleet's CA and checks the other's, so a process without one of the fleet's private keys
//! cannot link at all. Every node enforces the same access control (`access_control`, default
//! deny), with one subject per node whose `cert_common_names` is the node's user name: for a
//! message arriving from a link (ingress), whether its sender may put, declare, serve or query
//! that key; for one leaving on a link (egress), whether the receiving node may receive it. A node
//! that is not the plant cannot publish sensor readings; agent 1 cannot publish joint 0's log or
//! motor command; an observer can read states, trials, logs, statuses and stats and publish
//! nothing. Direct links keep the per-tick path one hop long (no router in between). What it does
//! not cover: a node whose private key is stolen (or that is compromised) can still lie about its
//! own joint or plant; processes of the same OS user can read the 0600 key files.
//!
//! (zenoh's user/password authentication cannot serve a peer mesh: it authenticates only the side
//! that opens a link, so half of the links would carry an unidentified sender.)
//!
//! [`FleetCredentials::generate`] makes the users; [`Pki::generate`] the CA and one certificate
//! per user; [`FleetCredentials::node_config`] a node's zenoh config; [`RunFiles::write`] writes
//! them all, each file mode 0600 in a 0700 folder.
//!
//! Keys and rights, for robot `R` of fleet `F` (`P` = `pliant/F/R`):
//!
//! | user | may put | may subscribe to (and receive) | other |
//! |---|---|---|---|
//! | `R.learner` | `P/trial`, `P/trial/go`, `P/joint/*/ff`, `P/learner/{status,stats}`, `P/estop` | `P/joint/*/{ack,log,ready,device_log}`, `P/plant/log`, `P/estop/ack/*` | serves `P/learner/status`; queries `P/planner/plan`; token `P/learner/alive` |
//! | `R.plant` | `P/joint/*/sensor`, `P/plant/{log,hand,stats}`, `P/estop/ack/plant` | `P/trial`, `P/joint/*/motor`, `P/record/control`, `P/estop` | token `P/plant/alive` |
//! | `R.agent<i>` | `P/joint/i/{motor,state,states,log,ack,stats,ready,device_log}`, `P/estop/ack/agent<i>` | `P/trial`, `P/trial/go`, `P/joint/i/ff`, `P/joint/i/sensor`, `P/estop` | serves `P/joint/i/mode`; token `P/joint/i/alive` |
//! | `R.planner` | `P/planner/stats` | - | serves `P/planner/plan`; token `P/planner/alive` |
//! | `R.operator` (`pliant mode`, `record`, `take`, `estop`) | `P/record/{control,ack,status}`, `P/estop` | `P/joint/*/states`, `P/plant/hand`, `P/record/{control,ack,status}`, `P/estop/ack/*` | queries `P/joint/*/mode` |
//! | `R.planner-client` (with every planner: for programs outside the fleet that plan) | - | - | queries `P/planner/plan` |
//! | `observer` | - | states, state batches, trials, logs, plant logs, device logs, statuses, stats of every robot | queries `*/learner/status`; liveliness of the fleet |
//! | `R.external-learner` (generated with `external_learner`; `fleet up` does not: its own learner runs) | as `R.learner` | as `R.learner` | as `R.learner` |
//!
//! Every user may watch the fleet's liveliness (`pliant/F/**`) and learn of its subscribers and
//! queryables (zenoh needs that for a publisher to send at all).

use crate::error::{FleetError, Result};
use pliant_msgs::Keys;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// What a user is allowed to be.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "role", rename_all = "kebab-case")]
pub enum Role {
    Learner {
        robot: String,
    },
    Plant {
        robot: String,
    },
    Planner {
        robot: String,
    },
    Agent {
        robot: String,
        joint: usize,
    },
    /// A program outside the fleet that asks `robot`'s planner for plans: may query
    /// `.../planner/plan`, nothing else (made with every planner).
    PlannerClient {
        robot: String,
    },
    /// A person's tools for `robot` (`pliant mode`, `record`, `take`, `estop`): switches the
    /// agents' modes, records takes and controls them, stops the robot.
    Operator {
        robot: String,
    },
    /// Read-only on the whole fleet.
    Observer,
    /// A learner of another program: the rights of `robot`'s learner.
    ExternalLearner {
        robot: String,
    },
}

/// One node's identity.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct User {
    /// Its user name, e.g. `arm-1.agent2`: the common name of its certificate, which the access
    /// control of every node matches.
    pub user: String,
    #[serde(flatten)]
    pub role: Role,
}

/// One robot of a fleet, as the credentials see it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotNodes {
    pub name: String,
    pub joints: usize,
    pub planner: bool,
}

/// Every user of a fleet (written as `credentials.json`, beside each user's certificate and key).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FleetCredentials {
    /// `"pliant-credentials"`.
    pub format: String,
    pub version: u32,
    pub fleet: String,
    pub users: Vec<User>,
}

/// What a user may do: keys it may put, receive, serve (queryables), query, and hold
/// liveliness tokens on.
struct Rights {
    put: Vec<String>,
    subscribe: Vec<String>,
    serve: Vec<String>,
    query: Vec<String>,
    token: Vec<String>,
}

impl Rights {
    fn new(
        put: Vec<String>,
        subscribe: Vec<String>,
        serve: Vec<String>,
        query: Vec<String>,
        token: Vec<String>,
    ) -> Self {
        Self { put, subscribe, serve, query, token }
    }
}

/// The wildcard forms a query for `key` may take: `pliant/F/R/joint/3/mode` is asked as
/// `pliant/F/R/joint/*/mode`, `pliant/F/R/learner/status` as `pliant/F/*/learner/status`.
fn widen(key: &str) -> String {
    let parts: Vec<&str> = key.split('/').collect();
    match parts.as_slice() {
        [root, fleet, robot, "joint", _, rest @ ..] => format!("{root}/{fleet}/{robot}/joint/*/{}", rest.join("/")),
        [root, fleet, _, rest @ ..] => format!("{root}/{fleet}/*/{}", rest.join("/")),
        _ => key.to_string(),
    }
}

/// The user name of a node: `<robot>.<node>` (`.` cannot occur in a robot name).
pub fn user_name(robot: &str, node: &str) -> String {
    format!("{robot}.{node}")
}

/// How long a node's links outlive its silence, ms (zenoh's lease).
pub const NODE_LEASE_MS: u64 = 2000;

/// The user name of the fleet's observer.
pub const OBSERVER: &str = "observer";

/// The node part of an operator's user name: `<robot>.operator`.
pub const OPERATOR: &str = "operator";

/// The node part of a planner client's user name: `<robot>.planner-client`.
pub const PLANNER_CLIENT: &str = "planner-client";

impl FleetCredentials {
    /// The users of every node of `robots` and an observer (and, per robot, an external learner
    /// when `external_learner`).
    pub fn generate(fleet: &str, robots: &[RobotNodes], external_learner: bool) -> Result<Self> {
        Keys::fleet_wildcard(fleet)?;
        let mut users = Vec::new();
        let mut add = |user: String, role: Role| users.push(User { user, role });
        for r in robots {
            Keys::new(fleet, &r.name)?;
            let robot = r.name.clone();
            add(user_name(&robot, "learner"), Role::Learner { robot: robot.clone() });
            add(user_name(&robot, "plant"), Role::Plant { robot: robot.clone() });
            if r.planner {
                add(user_name(&robot, "planner"), Role::Planner { robot: robot.clone() });
                add(user_name(&robot, PLANNER_CLIENT), Role::PlannerClient { robot: robot.clone() });
            }
            for joint in 0..r.joints {
                add(user_name(&robot, &format!("agent{joint}")), Role::Agent { robot: robot.clone(), joint });
            }
            add(user_name(&robot, OPERATOR), Role::Operator { robot: robot.clone() });
            if external_learner {
                add(user_name(&robot, "external-learner"), Role::ExternalLearner { robot: robot.clone() });
            }
        }
        add(OBSERVER.into(), Role::Observer);
        Ok(Self { format: "pliant-credentials".into(), version: 2, fleet: fleet.into(), users })
    }

    /// The user called `name`.
    pub fn user(&self, name: &str) -> Result<&User> {
        self.users.iter().find(|u| u.user == name).ok_or_else(|| FleetError::Invalid {
            what: format!("user `{name}`"),
            why: format!("not among the credentials of fleet `{}`", self.fleet),
        })
    }

    /// The access-control section of every node's config (module docs).
    pub fn access_control(&self) -> Result<Value> {
        let fleet = Keys::fleet_wildcard(&self.fleet)?;
        let mut rules = Vec::new();
        let mut subjects = Vec::new();
        let mut policies = Vec::new();
        let rule = |rules: &mut Vec<Value>, id: String, flow: &str, messages: &[&str], keys: Vec<String>| {
            rules.push(
                json!({ "id": id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys }),
            );
            id
        };
        // Everyone: learn of subscribers and queryables (a publisher sends only to known ones) and
        // watch the fleet's liveliness.
        let common = vec![
            rule(
                &mut rules,
                "see-declarations".into(),
                "egress",
                &["declare_subscriber", "declare_queryable"],
                vec![fleet.clone()],
            ),
            rule(
                &mut rules,
                "watch-liveliness".into(),
                "ingress",
                &["declare_liveliness_subscriber", "liveliness_query"],
                vec![fleet.clone()],
            ),
            rule(&mut rules, "see-liveliness".into(), "egress", &["liveliness_token"], vec![fleet.clone()]),
            // (A peer passes its own liveliness subscriptions and queries on to the others.)
            rule(
                &mut rules,
                "forward-liveliness-interest".into(),
                "egress",
                &["declare_liveliness_subscriber", "liveliness_query"],
                vec![fleet.clone()],
            ),
        ];
        for (k, u) in self.users.iter().enumerate() {
            let id = |what: &str| format!("u{k}-{what}");
            let mut mine = common.clone();
            let Rights { put: put_keys, subscribe: sub_keys, serve, query, token } = match &u.role {
                Role::Learner { robot } | Role::ExternalLearner { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(
                        vec![k.trial(), k.trial_go(), k.all_ff(), k.learner_status(), k.learner_stats(), k.estop()],
                        vec![
                            k.all_acks(),
                            k.all_logs(),
                            k.plant_log(),
                            k.all_ready(),
                            k.all_device_logs(),
                            k.all_estop_acks(),
                        ],
                        vec![k.learner_status()],
                        vec![k.planner_plan()],
                        vec![k.learner_alive()],
                    )
                }
                Role::Plant { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(
                        vec![k.all_sensors(), k.plant_log(), k.plant_hand(), k.plant_stats(), k.estop_ack("plant")],
                        vec![k.trial(), k.all_motors(), k.record_control(), k.estop()],
                        vec![],
                        vec![],
                        vec![k.plant_alive()],
                    )
                }
                Role::Planner { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(
                        vec![k.planner_stats()],
                        vec![],
                        vec![k.planner_plan()],
                        vec![],
                        vec![k.planner_alive()],
                    )
                }
                Role::PlannerClient { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(vec![], vec![], vec![], vec![k.planner_plan()], vec![])
                }
                Role::Agent { robot, joint } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    let j = *joint;
                    Rights::new(
                        vec![
                            k.motor(j),
                            k.state(j),
                            k.state_batches(j),
                            k.log(j),
                            k.ack(j),
                            k.joint_stats(j),
                            k.ready(j),
                            k.device_log(j),
                            k.estop_ack(&format!("agent{j}")),
                        ],
                        vec![k.trial(), k.trial_go(), k.ff(j), k.sensor(j), k.estop()],
                        vec![k.mode(j)],
                        vec![],
                        vec![k.joint_alive(j)],
                    )
                }
                Role::Operator { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(
                        vec![k.record_control(), k.record_ack(), k.record_status(), k.estop()],
                        vec![
                            k.all_state_batches(),
                            k.plant_hand(),
                            k.record_control(),
                            k.record_ack(),
                            k.record_status(),
                            k.all_estop_acks(),
                        ],
                        vec![],
                        vec![k.all_modes()],
                        vec![],
                    )
                }
                Role::Observer => {
                    let any = Keys::any_robot(&self.fleet)?;
                    Rights::new(
                        vec![],
                        vec![
                            any.all_states(),
                            any.all_state_batches(),
                            any.trial(),
                            any.all_logs(),
                            any.plant_log(),
                            any.all_device_logs(),
                            any.learner_status(),
                            any.all_stats(),
                            any.all_estop_acks(),
                            any.record_status(),
                        ],
                        vec![],
                        vec![any.learner_status()],
                        vec![],
                    )
                }
            };
            if !put_keys.is_empty() {
                mine.push(rule(&mut rules, id("put"), "ingress", &["put", "delete"], put_keys));
            }
            if !sub_keys.is_empty() {
                // The subscription may be declared on any key of the fleet (a wildcard); what
                // reaches the node is filtered on the way out.
                mine.push(rule(&mut rules, id("subscribe"), "ingress", &["declare_subscriber"], vec![fleet.clone()]));
                mine.push(rule(&mut rules, id("receive"), "egress", &["put", "delete"], sub_keys));
            }
            if !serve.is_empty() {
                mine.push(rule(&mut rules, id("serve"), "ingress", &["declare_queryable", "reply"], serve.clone()));
                // A query carries the querier's key expression, often a wildcard (`fleet status`
                // asks `pliant/F/*/learner/status`, `pliant mode` asks `P/joint/*/mode`); the
                // queryable answers with its own key only (`reply` above).
                let asked: Vec<String> = serve.iter().map(|k| widen(k)).chain(serve.iter().cloned()).collect();
                mine.push(rule(&mut rules, id("asked"), "egress", &["query"], asked));
            }
            if !query.is_empty() {
                mine.push(rule(&mut rules, id("query"), "ingress", &["query"], query.clone()));
                mine.push(rule(&mut rules, id("answered"), "egress", &["reply"], query));
            }
            if !token.is_empty() {
                mine.push(rule(&mut rules, id("token"), "ingress", &["liveliness_token"], token));
            }
            subjects.push(json!({ "id": id("subject"), "cert_common_names": [u.user] }));
            policies.push(json!({ "id": id("policy"), "subjects": [id("subject")], "rules": mine }));
        }
        Ok(json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }))
    }

    /// The zenoh config of node `user`: a peer listening on `listen` and linking to `connect`
    /// (and to every peer it learns of), over TLS with the fleet's CA on both sides of every
    /// link, presenting its own certificate, and enforcing [`FleetCredentials::access_control`].
    ///
    /// The observer and a planner client, tools that nobody needs to reach first, link to every
    /// node they learn of but send no gossip ([`crate::bus::TOOL_GOSSIP_TARGET`]): a watcher of
    /// several robots never tells one robot's nodes of another's, so the robots of a fleet stay
    /// apart (each a mesh of its own nodes, not one mesh of every node). An operator gossips
    /// like a node (a recorder is reached by `take start`), within its one robot.
    pub fn node_config(&self, user: &str, tls: &TlsFiles, listen: &[String], connect: &[String]) -> Result<Value> {
        let tool = matches!(self.user(user)?.role, Role::Observer | Role::PlannerClient { .. });
        let path = |p: &Path| p.display().to_string();
        let mut scouting = json!({ "multicast": { "enabled": false } });
        if tool {
            scouting["gossip"] = json!({ "target": crate::bus::TOOL_GOSSIP_TARGET });
        }
        Ok(json!({
            "mode": "peer",
            "listen": { "endpoints": listen },
            "connect": {
                "endpoints": connect,
                "exit_on_failure": false,
                "retry": { "period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2 },
            },
            "scouting": scouting,
            // A killed peer sends nothing over UDP: it is noticed when its lease runs out (2 s,
            // keep-alives every 0.5 s; zenoh's default is 10 s).
            "transport": { "link": { "tx": { "lease": NODE_LEASE_MS, "keep_alive": 4 }, "tls": {
                "root_ca_certificate": path(&tls.ca),
                "listen_certificate": path(&tls.cert),
                "listen_private_key": path(&tls.key),
                "connect_certificate": path(&tls.cert),
                "connect_private_key": path(&tls.key),
                "enable_mtls": true,
                "verify_name_on_connect": true,
            } } },
            "access_control": self.access_control()?,
        }))
    }
}

/// A fleet's certificate authority and one certificate per user (PEM).
pub struct Pki {
    /// The CA's certificate: every node trusts exactly this one.
    pub ca_pem: String,
    /// The CA's private key: kept only by whoever issues certificates (`pliant secure init`
    /// writes it apart from the nodes' files; `fleet up` never writes it).
    pub ca_key_pem: String,
    /// Per user, in the order of [`FleetCredentials::users`].
    pub nodes: Vec<NodeCert>,
}

/// One user's certificate (common name = its user name) and private key, PEM.
pub struct NodeCert {
    pub user: String,
    pub cert_pem: String,
    pub key_pem: String,
}

// (Private keys are never printed.)
impl std::fmt::Debug for NodeCert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NodeCert").field("user", &self.user).finish_non_exhaustive()
    }
}

impl std::fmt::Debug for Pki {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pki").field("nodes", &self.nodes).finish_non_exhaustive()
    }
}

/// The hosts a node's certificate names (subject alternative names: IP addresses or DNS names;
/// a peer connecting to the node checks the address it dialled against them).
pub const LOOPBACK_HOSTS: [&str; 2] = ["127.0.0.1", "localhost"];

impl Pki {
    /// A fresh CA for `creds`'s fleet (ECDSA P-256, valid from a day ago for `days` days) and a
    /// certificate per user, for the hosts `hosts(user)` names, usable both to accept and to open
    /// TLS links.
    pub fn generate(creds: &FleetCredentials, days: u32, hosts: impl Fn(&User) -> Vec<String>) -> Result<Self> {
        use rcgen::{
            BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
            KeyUsagePurpose,
        };
        let err = |what: String| move |e: rcgen::Error| FleetError::Invalid { what, why: e.to_string() };
        let now = time::OffsetDateTime::now_utc();
        let validity = |p: &mut CertificateParams| {
            p.not_before = now - time::Duration::days(1);
            p.not_after = now + time::Duration::days(i64::from(days.max(1)));
        };
        let mut ca = CertificateParams::default();
        ca.distinguished_name.push(DnType::CommonName, format!("pliant fleet {} CA", creds.fleet));
        ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
        validity(&mut ca);
        let ca_key = KeyPair::generate().map_err(err("generating the CA's key".into()))?;
        let ca_cert = ca.self_signed(&ca_key).map_err(err("signing the CA's certificate".into()))?;
        let ca_pem = ca_cert.pem();
        let ca_key_pem = ca_key.serialize_pem();
        let issuer = Issuer::new(ca, ca_key);
        let mut nodes = Vec::new();
        for u in &creds.users {
            let what = format!("the certificate of `{}`", u.user);
            let mut p = CertificateParams::new(hosts(u)).map_err(err(what.clone()))?;
            p.distinguished_name.push(DnType::CommonName, u.user.clone());
            p.is_ca = IsCa::ExplicitNoCa;
            p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
            p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
            p.use_authority_key_identifier_extension = true;
            validity(&mut p);
            let key = KeyPair::generate().map_err(err(what.clone()))?;
            let cert = p.signed_by(&key, &issuer).map_err(err(what))?;
            nodes.push(NodeCert { user: u.user.clone(), cert_pem: cert.pem(), key_pem: key.serialize_pem() });
        }
        Ok(Self { ca_pem, ca_key_pem, nodes })
    }
}

/// Where a node's TLS files are.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    /// The fleet's CA certificate.
    pub ca: PathBuf,
    /// The node's certificate.
    pub cert: PathBuf,
    /// The node's private key.
    pub key: PathBuf,
}

/// The files of an authenticated fleet, under one 0700 folder.
#[derive(Debug, Clone)]
pub struct RunFiles {
    pub dir: PathBuf,
    /// `credentials.json`: every user and role ([`FleetCredentials`]).
    pub credentials: PathBuf,
    /// `ca.pem`: the fleet's CA certificate.
    pub ca: PathBuf,
}

impl RunFiles {
    /// The zenoh config file of user `user` in `dir`.
    pub fn client(&self, user: &str) -> PathBuf {
        self.dir.join(format!("{user}.json5"))
    }

    /// Makes user `user`'s config link to `endpoints` (e.g. the observer's, once the learners
    /// listen: a complete config for other programs).
    pub fn set_connect(&self, user: &str, endpoints: &[String]) -> Result<()> {
        let path = self.client(user);
        let what = format!("reading {}", path.display());
        let text = std::fs::read_to_string(&path).map_err(|source| FleetError::Io { what: what.clone(), source })?;
        let mut v: Value = serde_json::from_str(&text).map_err(|source| FleetError::Json { what, source })?;
        v["connect"]["endpoints"] = json!(endpoints);
        write_private(&path, &serde_json::to_string_pretty(&v).unwrap_or_default())
    }

    /// User `user`'s certificate and key files.
    pub fn tls(&self, user: &str) -> TlsFiles {
        TlsFiles {
            ca: self.ca.clone(),
            cert: self.dir.join(format!("{user}.pem")),
            key: self.dir.join(format!("{user}.key")),
        }
    }

    /// Writes the credentials, the CA's certificate (not its key), each user's certificate,
    /// private key and zenoh config (listening on `listen(user)`, linking to `connect`) into
    /// `dir` (created 0700; every file 0600, written whole before it appears).
    pub fn write(
        dir: &Path,
        creds: &FleetCredentials,
        pki: &Pki,
        listen: impl Fn(&User) -> Vec<String>,
        connect: &[String],
    ) -> Result<Self> {
        make_private_dir(dir)?;
        let files = Self { dir: dir.into(), credentials: dir.join("credentials.json"), ca: dir.join("ca.pem") };
        let pretty = |v: &Value| serde_json::to_string_pretty(v).unwrap_or_default();
        let creds_json = serde_json::to_value(creds)
            .map_err(|source| FleetError::Json { what: "encoding the credentials".into(), source })?;
        write_private(&files.credentials, &pretty(&creds_json))?;
        write_private(&files.ca, &pki.ca_pem)?;
        for (u, cert) in creds.users.iter().zip(&pki.nodes) {
            let tls = files.tls(&u.user);
            write_private(&tls.cert, &cert.cert_pem)?;
            write_private(&tls.key, &cert.key_pem)?;
            let config = creds.node_config(&u.user, &tls, &listen(u), connect)?;
            write_private(&files.client(&u.user), &pretty(&config))?;
        }
        Ok(files)
    }
}

/// What [`write_deployment`] wrote.
#[derive(Debug, Clone)]
pub struct Deployment {
    /// Per user: its folder, to copy whole to the host it runs on.
    pub nodes: Vec<(String, PathBuf)>,
    /// The CA's private key (keep it off the nodes: only needed to issue more certificates).
    pub ca_key: PathBuf,
    /// The rendezvous endpoint every node links to first (the learner's, or the first node's).
    pub rendezvous: Option<String>,
}

/// A deployment across hosts (`pliant secure init`): into `dir`, the CA's certificate and key,
/// `credentials.json`, and one folder per user holding its certificate, key, the CA's certificate
/// and `zenoh.json5`. `listen` gives, per user, the `HOST:PORT` it listens on (its certificate
/// names HOST); a user without one listens on nothing and only links out (an observer, a tool).
/// Every node links first to `rendezvous` (a `HOST:PORT`, default: the first robot's learner's
/// listen address) and then to every peer it learns of. `install_dir`: where the per-user folders
/// will be on their hosts (the paths written into `zenoh.json5`, `<install_dir>/<user>/...`);
/// default: where they are written.
pub fn write_deployment(
    dir: &Path,
    creds: &FleetCredentials,
    days: u32,
    listen: &std::collections::BTreeMap<String, String>,
    rendezvous: Option<&str>,
    install_dir: Option<&Path>,
) -> Result<Deployment> {
    for user in listen.keys() {
        creds.user(user)?;
    }
    let host_of = |hp: &str| -> Result<String> {
        let (host, port) = hp.rsplit_once(':').ok_or_else(|| FleetError::Invalid {
            what: format!("listen address `{hp}`"),
            why: "expected HOST:PORT".into(),
        })?;
        port.parse::<u16>()
            .map_err(|e| FleetError::Invalid { what: format!("listen address `{hp}`"), why: format!("port: {e}") })?;
        Ok(host.trim_start_matches('[').trim_end_matches(']').to_string())
    };
    let mut hosts = std::collections::BTreeMap::new();
    for (user, hp) in listen {
        hosts.insert(user.clone(), host_of(hp)?);
    }
    let pki = Pki::generate(creds, days, |u| match hosts.get(&u.user) {
        Some(h) => vec![h.clone()],
        // A node that does not listen for the fleet (a person's tools) may still listen on its
        // own machine's loopback (a recorder that `take` links to).
        None => LOOPBACK_HOSTS.map(String::from).to_vec(),
    })?;
    let rendezvous = match rendezvous {
        Some(r) => Some(r.to_string()),
        None => creds
            .users
            .iter()
            .find(|u| matches!(u.role, Role::Learner { .. }) && listen.contains_key(&u.user))
            .or_else(|| creds.users.iter().find(|u| listen.contains_key(&u.user)))
            .and_then(|u| listen.get(&u.user).cloned()),
    };
    make_private_dir(dir)?;
    let pretty = |v: &Value| serde_json::to_string_pretty(v).unwrap_or_default();
    let creds_json = serde_json::to_value(creds)
        .map_err(|source| FleetError::Json { what: "encoding the credentials".into(), source })?;
    write_private(&dir.join("credentials.json"), &pretty(&creds_json))?;
    write_private(&dir.join("ca.pem"), &pki.ca_pem)?;
    let ca_key = dir.join("ca.key");
    write_private(&ca_key, &pki.ca_key_pem)?;
    let installed = install_dir.map_or_else(|| dir.to_path_buf(), Path::to_path_buf);
    let mut nodes = Vec::new();
    for (u, cert) in creds.users.iter().zip(&pki.nodes) {
        let here = dir.join(&u.user);
        make_private_dir(&here)?;
        let there = installed.join(&u.user);
        let tls = TlsFiles {
            ca: there.join("ca.pem"),
            cert: there.join(format!("{}.pem", u.user)),
            key: there.join(format!("{}.key", u.user)),
        };
        write_private(&here.join("ca.pem"), &pki.ca_pem)?;
        write_private(&here.join(format!("{}.pem", u.user)), &cert.cert_pem)?;
        write_private(&here.join(format!("{}.key", u.user)), &cert.key_pem)?;
        let own = listen.get(&u.user);
        let listen_on: Vec<String> = own.iter().map(|hp| format!("quic/{hp}")).collect();
        let connect: Vec<String> = rendezvous.iter().filter(|r| Some(*r) != own).map(|r| format!("quic/{r}")).collect();
        write_private(&here.join("zenoh.json5"), &pretty(&creds.node_config(&u.user, &tls, &listen_on, &connect)?))?;
        nodes.push((u.user.clone(), here));
    }
    Ok(Deployment { nodes, ca_key, rendezvous })
}

/// Creates `dir` (and its parents) and makes it 0700.
pub fn make_private_dir(dir: &Path) -> Result<()> {
    use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
    let io = |what: String| move |source| FleetError::Io { what, source };
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .map_err(io(format!("creating {}", dir.display())))?;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
        .map_err(io(format!("making {} private", dir.display())))
}

/// Writes `text` to `path` atomically, mode 0600 from its creation
/// ([`pliant_model::output::write_atomic`]: a link planted at the temporary name is not followed).
pub fn write_private(path: &Path, text: &str) -> Result<()> {
    pliant_model::output::write_atomic(path, text.as_bytes(), pliant_model::output::Access::Private)
        .map_err(|source| FleetError::Io { what: format!("writing {}", path.display()), source })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn fleet() -> FleetCredentials {
        let robots = [RobotNodes { name: "arm".into(), joints: 2, planner: false }];
        FleetCredentials::generate("lab", &robots, false).unwrap()
    }

    #[test]
    fn one_user_per_node_and_one_certificate_each() {
        let c = fleet();
        let names: Vec<&str> = c.users.iter().map(|u| u.user.as_str()).collect();
        assert_eq!(names, ["arm.learner", "arm.plant", "arm.agent0", "arm.agent1", "arm.operator", "observer"]);
        let pki = Pki::generate(&c, 1, |_| LOOPBACK_HOSTS.map(String::from).to_vec()).unwrap();
        assert_eq!(pki.nodes.len(), 6);
        let mut keys: Vec<&str> = pki.nodes.iter().map(|n| n.key_pem.as_str()).collect();
        assert!(keys.iter().all(|k| k.starts_with("-----BEGIN PRIVATE KEY-----")));
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), 6, "every node has its own key");
        assert!(pki.ca_pem.starts_with("-----BEGIN CERTIFICATE-----"));
    }

    #[test]
    fn the_observer_and_planner_clients_link_to_what_they_learn_of_but_gossip_to_no_one() {
        let robots = [RobotNodes { name: "arm".into(), joints: 2, planner: true }];
        let c = FleetCredentials::generate("lab", &robots, false).unwrap();
        let tls = TlsFiles { ca: "ca.pem".into(), cert: "u.pem".into(), key: "u.key".into() };
        let listen = [crate::supervisor::SECURE_LOOPBACK_ANY_PORT.to_string()];
        let users =
            ["arm.learner", "arm.plant", "arm.planner", "arm.agent0", "arm.operator", "arm.planner-client", "observer"];
        for user in users {
            let config = c.node_config(user, &tls, &listen, &[]).unwrap();
            let gossip = &config["scouting"]["gossip"];
            if user == "observer" || user == "arm.planner-client" {
                assert_eq!(gossip["target"], serde_json::json!([]), "{user}");
            } else {
                // The robot's own nodes gossip (zenoh's default): that is how they meet.
                assert!(gossip.is_null(), "{user}: {gossip}");
            }
            // zenoh takes it.
            zenoh::Config::from_json5(&config.to_string()).unwrap_or_else(|e| panic!("{user}: {e}"));
        }
    }

    #[test]
    fn each_user_may_put_only_its_own_keys() {
        let acl = fleet().access_control().unwrap();
        let rules = acl["rules"].as_array().unwrap();
        let puts = |user: usize| -> Vec<String> {
            rules
                .iter()
                .filter(|r| r["id"] == format!("u{user}-put"))
                .flat_map(|r| r["key_exprs"].as_array().unwrap().iter().map(|k| k.as_str().unwrap().to_string()))
                .collect()
        };
        // agent 1 (user 3): only joint 1's keys.
        let agent1 = puts(3);
        assert!(
            agent1.iter().all(|k| k.starts_with("pliant/lab/arm/joint/1/") || k == "pliant/lab/arm/estop/ack/agent1"),
            "{agent1:?}"
        );
        assert!(agent1.contains(&"pliant/lab/arm/joint/1/log".to_string()));
        // The plant (user 1) publishes sensors, never motor commands or logs of joints.
        let plant = puts(1);
        assert!(plant.contains(&"pliant/lab/arm/joint/*/sensor".to_string()));
        assert!(!plant.iter().any(|k| k.ends_with("/motor") || k.ends_with("joint/*/log")));
        // The operator (user 4) controls takes and stops the robot; nothing of the control loop.
        assert_eq!(
            puts(4),
            [
                "pliant/lab/arm/record/control",
                "pliant/lab/arm/record/ack",
                "pliant/lab/arm/record/status",
                "pliant/lab/arm/estop"
            ]
        );
        let queries = |user: usize| -> Vec<&Value> {
            rules
                .iter()
                .filter(|r| r["id"] == format!("u{user}-query"))
                .flat_map(|r| r["key_exprs"].as_array().unwrap())
                .collect()
        };
        assert_eq!(queries(4), ["pliant/lab/arm/joint/*/mode"]);
        // The observer (user 5) publishes nothing.
        assert!(puts(5).is_empty());
        assert_eq!(acl["default_permission"], "deny");
        // Subjects are the certificates' common names.
        assert_eq!(acl["subjects"][3]["cert_common_names"][0], "arm.agent1");
    }

    #[test]
    fn files_are_private_and_the_ca_key_is_not_among_them() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let c = fleet();
        let pki = Pki::generate(&c, 1, |_| LOOPBACK_HOSTS.map(String::from).to_vec()).unwrap();
        let listen = |_: &User| vec!["quic/127.0.0.1:0".to_string()];
        let files = RunFiles::write(&run, &c, &pki, listen, &["quic/127.0.0.1:7447".into()]).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&run), 0o700);
        let agent1 = files.tls("arm.agent1");
        for p in [&files.credentials, &files.ca, &files.client("observer"), &agent1.cert, &agent1.key] {
            assert_eq!(mode(p), 0o600, "{}", p.display());
        }
        for entry in std::fs::read_dir(&run).unwrap() {
            let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
            assert!(!text.contains(pki.ca_key_pem.trim()), "the CA's key was written");
        }
        let back: FleetCredentials =
            serde_json::from_str(&std::fs::read_to_string(&files.credentials).unwrap()).unwrap();
        assert_eq!(back.users.len(), 6);
        assert_eq!(back.users[2].role, Role::Agent { robot: "arm".into(), joint: 0 });
        // A node's config names its own certificate and key, and zenoh accepts it.
        let config = std::fs::read_to_string(files.client("arm.agent1")).unwrap();
        assert!(config.contains("arm.agent1.key") && !config.contains("arm.agent0.key"));
        zenoh::Config::from_file(files.client("arm.agent1")).unwrap();
    }
}
