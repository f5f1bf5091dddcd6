//! Authentication and access control for a fleet: one zenoh user per node, a router that checks
//! every node's password and lets it publish only its own keys and receive only what it needs.
//!
//! The trust model: every node of a fleet is a zenoh *client* of one `pliant router`; nodes never
//! link to each other. The router holds the dictionary of users (zenoh's `usrpwd`
//! authentication: a client proves its password on connecting, and a wrong or missing one is
//! refused) and zenoh's access control (`access_control`, default deny): per user, which keys it
//! may put, subscribe to, serve queries on, query, and hold liveliness tokens on; on the way out,
//! which keys it may receive. A node that is not the plant cannot publish sensor readings; agent
//! 1 cannot publish joint 0's log or motor command; an observer can read states, trials, logs
//! and statuses and publish nothing. What it does not cover: a node whose own credential is
//! stolen (or that is compromised) can still lie about its own joint or plant; usrpwd does not
//! authenticate the router to the nodes (use TLS with a CA across hosts, `pliant secure init`);
//! processes of the same OS user can read the 0600 credential files.
//!
//! [`FleetCredentials::generate`] makes the users (random 128-bit passwords from the OS);
//! [`FleetCredentials::router_config`] and [`FleetCredentials::client_config`] give the zenoh
//! configs; [`RunFiles::write`] writes them, each file mode 0600 in a 0700 folder.
//!
//! Keys and rights, for robot `R` of fleet `F` (`P` = `pliant/F/R`):
//!
//! | user | may put | may subscribe to (and receive) | other |
//! |---|---|---|---|
//! | `R.learner` | `P/trial`, `P/joint/*/ff`, `P/learner/status` | `P/joint/*/ack`, `P/joint/*/log`, `P/plant/log` | serves `P/learner/status`; queries `P/planner/plan`; token `P/learner/alive` |
//! | `R.plant` | `P/joint/*/sensor`, `P/plant/log`, `P/plant/hand` | `P/trial`, `P/joint/*/motor`, `P/record/control` | token `P/plant/alive` |
//! | `R.agent<i>` | `P/joint/i/{motor,state,states,log,ack}` | `P/trial`, `P/joint/i/ff`, `P/joint/i/sensor` | serves `P/joint/i/mode`; token `P/joint/i/alive` |
//! | `R.planner` | - | - | serves `P/planner/plan`; token `P/planner/alive` |
//! | `observer` | - | states, state batches, trials, logs, plant logs, statuses, stats of every robot | queries `*/learner/status`; liveliness of the fleet |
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
    /// Read-only on the whole fleet.
    Observer,
    /// A learner of another program: the rights of `robot`'s learner.
    ExternalLearner {
        robot: String,
    },
}

/// One zenoh user.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct User {
    /// Its user name, e.g. `arm-1.agent2` (the zenoh `usrpwd` user).
    pub user: String,
    pub password: String,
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

/// Every user of a fleet (written as `credentials.json`).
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

/// The user name of the fleet's observer.
pub const OBSERVER: &str = "observer";

fn password() -> String {
    use rand::RngCore;
    let mut bytes = [0u8; 16];
    rand::rngs::OsRng.fill_bytes(&mut bytes);
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

impl FleetCredentials {
    /// Fresh users for every node of `robots` and an observer (and, per robot, an external
    /// learner when `external_learner`).
    pub fn generate(fleet: &str, robots: &[RobotNodes], external_learner: bool) -> Result<Self> {
        Keys::fleet_wildcard(fleet)?;
        let mut users = Vec::new();
        let mut add = |user: String, role: Role| users.push(User { user, password: password(), role });
        for r in robots {
            Keys::new(fleet, &r.name)?;
            let robot = r.name.clone();
            add(user_name(&robot, "learner"), Role::Learner { robot: robot.clone() });
            add(user_name(&robot, "plant"), Role::Plant { robot: robot.clone() });
            if r.planner {
                add(user_name(&robot, "planner"), Role::Planner { robot: robot.clone() });
            }
            for joint in 0..r.joints {
                add(user_name(&robot, &format!("agent{joint}")), Role::Agent { robot: robot.clone(), joint });
            }
            if external_learner {
                add(user_name(&robot, "external-learner"), Role::ExternalLearner { robot: robot.clone() });
            }
        }
        add(OBSERVER.into(), Role::Observer);
        Ok(Self { format: "pliant-credentials".into(), version: 1, fleet: fleet.into(), users })
    }

    /// The user called `name`.
    pub fn user(&self, name: &str) -> Result<&User> {
        self.users.iter().find(|u| u.user == name).ok_or_else(|| FleetError::Invalid {
            what: format!("user `{name}`"),
            why: format!("not among the credentials of fleet `{}`", self.fleet),
        })
    }

    /// zenoh's `usrpwd` dictionary: one `user:password` per line.
    pub fn dictionary(&self) -> String {
        self.users.iter().map(|u| format!("{}:{}\n", u.user, u.password)).collect()
    }

    /// The access-control section of the router's config (module docs).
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
        ];
        for (k, u) in self.users.iter().enumerate() {
            let id = |what: &str| format!("u{k}-{what}");
            let mut mine = common.clone();
            let Rights { put: put_keys, subscribe: sub_keys, serve, query, token } = match &u.role {
                Role::Learner { robot } | Role::ExternalLearner { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(
                        vec![k.trial(), k.all_ff(), k.learner_status(), k.learner_stats()],
                        vec![k.all_acks(), k.all_logs(), k.plant_log()],
                        vec![k.learner_status()],
                        vec![k.planner_plan()],
                        vec![k.learner_alive()],
                    )
                }
                Role::Plant { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(
                        vec![k.all_sensors(), k.plant_log(), k.plant_hand(), k.plant_stats()],
                        vec![k.trial(), k.all_motors(), k.record_control()],
                        vec![],
                        vec![],
                        vec![k.plant_alive()],
                    )
                }
                Role::Planner { robot } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    Rights::new(vec![], vec![], vec![k.planner_plan()], vec![], vec![k.planner_alive()])
                }
                Role::Agent { robot, joint } => {
                    let k = Keys::new(&self.fleet, robot)?;
                    let j = *joint;
                    Rights::new(
                        vec![k.motor(j), k.state(j), k.state_batches(j), k.log(j), k.ack(j), k.joint_stats(j)],
                        vec![k.trial(), k.ff(j), k.sensor(j)],
                        vec![k.mode(j)],
                        vec![],
                        vec![k.joint_alive(j)],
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
                            any.learner_status(),
                            format!("{}/**/stats", any.robot_prefix()),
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
            subjects.push(json!({ "id": id("subject"), "usernames": [u.user] }));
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

    /// The router's zenoh config: listening on `listen`, checking passwords against
    /// `dictionary_file`, enforcing [`FleetCredentials::access_control`].
    pub fn router_config(&self, listen: &str, dictionary_file: &Path) -> Result<Value> {
        Ok(json!({
            "mode": "router",
            "listen": { "endpoints": [listen] },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            "transport": { "auth": { "usrpwd": { "dictionary_file": dictionary_file.display().to_string() } } },
            "access_control": self.access_control()?,
        }))
    }

    /// A node's zenoh config: a client of the router at `connect`, presenting user `user`'s
    /// password; it waits for the router and reconnects to a restarted one.
    pub fn client_config(&self, user: &str, connect: &str) -> Result<Value> {
        let u = self.user(user)?;
        Ok(json!({
            "mode": "client",
            "connect": {
                "endpoints": [connect],
                "timeout_ms": -1,
                "exit_on_failure": false,
                "retry": { "period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2 },
            },
            "scouting": { "multicast": { "enabled": false } },
            "transport": { "auth": { "usrpwd": { "user": u.user, "password": u.password } } },
        }))
    }
}

/// The files of an authenticated fleet, under one 0700 folder.
#[derive(Debug, Clone)]
pub struct RunFiles {
    pub dir: PathBuf,
    /// `credentials.json`: every user, password and role ([`FleetCredentials`]).
    pub credentials: PathBuf,
    /// `dictionary.txt`: the router's `usrpwd` dictionary.
    pub dictionary: PathBuf,
    /// `router.json5`: the router's config.
    pub router: PathBuf,
}

impl RunFiles {
    /// The config file of user `user` in `dir`.
    pub fn client(&self, user: &str) -> PathBuf {
        self.dir.join(format!("{user}.json5"))
    }

    /// Writes the credentials, the dictionary, the router's config (listening on `listen`) and
    /// one client config per user (connecting to `connect`) into `dir` (created 0700; every file
    /// 0600, written whole before it appears).
    pub fn write(dir: &Path, creds: &FleetCredentials, listen: &str, connect: &str) -> Result<Self> {
        use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
        let io = |what: String| move |source| FleetError::Io { what, source };
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(dir)
            .map_err(io(format!("creating {}", dir.display())))?;
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
            .map_err(io(format!("making {} private", dir.display())))?;
        let files = Self {
            dir: dir.into(),
            credentials: dir.join("credentials.json"),
            dictionary: dir.join("dictionary.txt"),
            router: dir.join("router.json5"),
        };
        let pretty = |v: &Value| serde_json::to_string_pretty(v).unwrap_or_default();
        let creds_json = serde_json::to_value(creds)
            .map_err(|source| FleetError::Json { what: "encoding the credentials".into(), source })?;
        write_private(&files.credentials, &pretty(&creds_json))?;
        write_private(&files.dictionary, &creds.dictionary())?;
        write_private(&files.router, &pretty(&creds.router_config(listen, &files.dictionary)?))?;
        for u in &creds.users {
            write_private(&files.client(&u.user), &pretty(&creds.client_config(&u.user, connect)?))?;
        }
        Ok(files)
    }
}

/// Writes `text` to `path`, mode 0600 from its creation, through a temporary file renamed into
/// place.
pub fn write_private(path: &Path, text: &str) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    let io = |what: &str, p: &Path| {
        let what = format!("{what} {}", p.display());
        move |source| FleetError::Io { what, source }
    };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(&tmp)
        .map_err(io("creating", &tmp))?;
    f.write_all(text.as_bytes()).and_then(|()| f.sync_all()).map_err(io("writing", &tmp))?;
    std::fs::rename(&tmp, path).map_err(io("writing", path))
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
    fn one_user_per_node_with_distinct_random_passwords() {
        let c = fleet();
        let names: Vec<&str> = c.users.iter().map(|u| u.user.as_str()).collect();
        assert_eq!(names, ["arm.learner", "arm.plant", "arm.agent0", "arm.agent1", "observer"]);
        let mut pw: Vec<&str> = c.users.iter().map(|u| u.password.as_str()).collect();
        assert!(pw.iter().all(|p| p.len() == 32));
        pw.sort();
        pw.dedup();
        assert_eq!(pw.len(), 5);
        assert_eq!(c.dictionary().lines().count(), 5);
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
        assert!(agent1.iter().all(|k| k.starts_with("pliant/lab/arm/joint/1/")), "{agent1:?}");
        assert!(agent1.contains(&"pliant/lab/arm/joint/1/log".to_string()));
        // The plant (user 1) publishes sensors, never motor commands or logs of joints.
        let plant = puts(1);
        assert!(plant.contains(&"pliant/lab/arm/joint/*/sensor".to_string()));
        assert!(!plant.iter().any(|k| k.ends_with("/motor") || k.ends_with("joint/*/log")));
        // The observer (user 4) publishes nothing.
        assert!(puts(4).is_empty());
        assert_eq!(acl["default_permission"], "deny");
        // The router's config points at the dictionary; a client's carries only its own password.
        let c = fleet();
        let client = c.client_config("arm.agent1", "unixsock-stream//tmp/r.sock").unwrap();
        let text = client.to_string();
        assert!(text.contains(&c.users[3].password) && !text.contains(&c.users[1].password));
    }

    #[test]
    fn files_are_private() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let files = RunFiles::write(&run, &fleet(), "tcp/127.0.0.1:0", "tcp/127.0.0.1:7447").unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&run), 0o700);
        for p in [&files.credentials, &files.dictionary, &files.router, &files.client("observer")] {
            assert_eq!(mode(p), 0o600, "{}", p.display());
        }
        let back: FleetCredentials =
            serde_json::from_str(&std::fs::read_to_string(&files.credentials).unwrap()).unwrap();
        assert_eq!(back.users.len(), 5);
        assert_eq!(back.users[2].role, Role::Agent { robot: "arm".into(), joint: 0 });
    }
}
