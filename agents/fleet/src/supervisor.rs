//! `pliant fleet up`: starts, for every robot of a fleet, its learner, its plant node and one
//! agent per joint as separate OS processes on localhost (zenoh peers on explicit loopback
//! endpoints: each robot's learner listens on its own port, that robot's plant and agents connect
//! to it), restarts a plant or agent that dies and a learner killed by a signal (it resumes from
//! its state folder), stops everything at the end or on Ctrl-C, and reports every learner's exit.

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// One robot of a fleet.
#[derive(Debug, Clone)]
pub struct RobotPlan {
    /// Robot name (one key chunk).
    pub name: String,
    /// Its experiment config.
    pub config: PathBuf,
    pub joints: usize,
    /// Its output folder.
    pub out: PathBuf,
    /// Loopback port its learner listens on.
    pub port: u16,
}

/// What to start.
#[derive(Debug, Clone)]
pub struct FleetPlan {
    /// The `pliant` executable.
    pub exe: PathBuf,
    pub fleet: String,
    pub robots: Vec<RobotPlan>,
    /// The plant nodes' clock.
    pub clock: crate::plant::Clock,
}

/// `SCHED_FIFO` priority of agents in a real-time fleet (the plant takes 50: a tick start
/// preempts an agent).
pub const AGENT_RT_PRIORITY: u8 = 49;

/// A free loopback TCP port (bound and released; a race is possible but unlikely).
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?;
    Ok(l.local_addr()?.port())
}

/// Where a running `fleet up` lists its learners' endpoints, for `fleet status` on the same
/// machine: `$XDG_RUNTIME_DIR/pliant/<fleet>.json` (or the temporary directory), a JSON object
/// `{"fleet": ..., "pid": ..., "endpoints": ["tcp/127.0.0.1:PORT", ...]}`. Removed at the end.
pub fn endpoints_path(fleet: &str) -> PathBuf {
    let base = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from).unwrap_or_else(std::env::temp_dir);
    base.join("pliant").join(format!("{fleet}.json"))
}

/// The endpoints of a running fleet, from [`endpoints_path`].
pub fn read_endpoints(fleet: &str) -> Result<Vec<String>> {
    let path = endpoints_path(fleet);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("no running fleet `{fleet}` found on this machine (reading {})", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let endpoints: Vec<String> = v["endpoints"]
        .as_array()
        .map(|a| a.iter().filter_map(|e| e.as_str().map(str::to_string)).collect())
        .unwrap_or_default();
    if endpoints.is_empty() {
        anyhow::bail!("{}: no endpoints listed", path.display());
    }
    Ok(endpoints)
}

/// Removes the endpoints file when the fleet stops.
struct EndpointsFile(PathBuf);

impl EndpointsFile {
    fn write(fleet: &str, ports: &[u16]) -> Result<Self> {
        let path = endpoints_path(fleet);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let endpoints: Vec<String> = ports.iter().map(|p| format!("tcp/127.0.0.1:{p}")).collect();
        let text = serde_json::json!({ "fleet": fleet, "pid": std::process::id(), "endpoints": endpoints });
        let tmp = path.with_extension(format!("json.{}.tmp", std::process::id()));
        std::fs::write(&tmp, text.to_string()).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
        Ok(Self(path))
    }
}

impl Drop for EndpointsFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Waits until something listens on loopback TCP `port` (read from `/proc/net/tcp`, so that
/// nothing is bound or connected to find out) or `child` exits (its status). Where `/proc` is
/// not readable, waits half a second instead.
fn wait_listening(port: u16, child: &mut Child) -> Result<Option<ExitStatus>> {
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while std::time::Instant::now() < deadline {
        if let Some(exit) = child.try_wait()? {
            return Ok(Some(exit));
        }
        match std::fs::read_to_string("/proc/net/tcp") {
            Ok(table) if listens(&table, port) => return Ok(None),
            Ok(_) => std::thread::sleep(Duration::from_millis(20)),
            Err(_) => {
                std::thread::sleep(Duration::from_millis(500));
                return Ok(child.try_wait()?);
            }
        }
    }
    anyhow::bail!("nothing listened on port {port} within a minute")
}

/// Whether `/proc/net/tcp` text shows a socket in LISTEN state (0A) on 127.0.0.1 or 0.0.0.0 `port`.
fn listens(table: &str, port: u16) -> bool {
    table.lines().skip(1).any(|line| {
        let mut f = line.split_whitespace();
        let (Some(_slot), Some(local), Some(_remote), Some(state)) = (f.next(), f.next(), f.next(), f.next()) else {
            return false;
        };
        let Some((addr, p)) = local.split_once(':') else { return false };
        state == "0A" && (addr == "0100007F" || addr == "00000000") && u16::from_str_radix(p, 16) == Ok(port)
    })
}

struct Node {
    name: String,
    args: Vec<String>,
    child: Child,
    restarts: u32,
}

impl Node {
    fn start(exe: &PathBuf, name: String, args: Vec<String>) -> Result<Self> {
        let child = spawn(exe, &args)?;
        Ok(Self { name, args, child, restarts: 0 })
    }
}

fn spawn(exe: &PathBuf, args: &[String]) -> Result<Child> {
    Command::new(exe).args(args).spawn().with_context(|| format!("starting {} {}", exe.display(), args.join(" ")))
}

/// Runs the fleet to the end of learning; returns each robot's learner exit status.
pub fn up(plan: &FleetPlan) -> Result<Vec<(String, ExitStatus)>> {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        std::thread::spawn(move || {
            if let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() {
                rt.block_on(async {
                    if tokio::signal::ctrl_c().await.is_ok() {
                        stop.store(true, Ordering::SeqCst);
                    }
                });
            }
        });
    }
    let common = |robot: &RobotPlan, sub: &str| -> Vec<String> {
        vec![
            sub.into(),
            robot.config.display().to_string(),
            "--fleet".into(),
            plan.fleet.clone(),
            "--robot".into(),
            robot.name.clone(),
        ]
    };
    let learner_args = |robot: &RobotPlan, port: u16| -> Vec<String> {
        let mut a = common(robot, "learner");
        a.extend(["--listen".into(), format!("tcp/127.0.0.1:{port}"), "--out".into(), robot.out.display().to_string()]);
        a
    };
    // Learners first, each listening before anything else binds a port: the ports were chosen
    // free but released, and the other nodes' own ephemeral listeners could take one of them.
    let mut ports: Vec<u16> = plan.robots.iter().map(|r| r.port).collect();
    let mut learners: Vec<(Node, Option<ExitStatus>)> = Vec::new();
    for (robot, port) in plan.robots.iter().zip(ports.iter_mut()) {
        let mut node = Node::start(&plan.exe, format!("{} learner", robot.name), learner_args(robot, *port))?;
        for attempt in 1.. {
            match wait_listening(*port, &mut node.child)? {
                None => break,
                Some(exit) if attempt < 3 && exit.code().is_some() => {
                    let taken = *port;
                    *port = free_port()?;
                    eprintln!(
                        "fleet: {} exited ({exit}) before listening on port {taken}; trying port {port}",
                        node.name
                    );
                    node = Node::start(&plan.exe, node.name.clone(), learner_args(robot, *port))?;
                }
                Some(exit) => anyhow::bail!("{} exited ({exit}) before listening on port {port}", node.name),
            }
        }
        learners.push((node, None));
    }
    let _endpoints = EndpointsFile::write(&plan.fleet, &ports)?;
    let mut nodes = Vec::new();
    for (robot, port) in plan.robots.iter().zip(&ports) {
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut plant = common(robot, "plant");
        plant.extend(["--connect".into(), endpoint.clone()]);
        if plan.clock == crate::plant::Clock::Realtime {
            plant.extend(["--clock".into(), "realtime".into()]);
        }
        nodes.push(Node::start(&plan.exe, format!("{} plant", robot.name), plant)?);
        for i in 0..robot.joints {
            let mut a = common(robot, "agent");
            a.extend(["--joint".into(), i.to_string(), "--connect".into(), endpoint.clone()]);
            if plan.clock == crate::plant::Clock::Realtime {
                a.extend(["--rt-priority".into(), AGENT_RT_PRIORITY.to_string()]);
            }
            nodes.push(Node::start(&plan.exe, format!("{} agent {i}", robot.name), a)?);
        }
    }
    loop {
        if stop.load(Ordering::SeqCst) {
            eprintln!("fleet: Ctrl-C, stopping every node");
            for (l, status) in learners.iter_mut().filter(|(_, s)| s.is_none()) {
                let _ = l.child.kill();
                *status = Some(l.child.wait()?);
            }
            break;
        }
        for (l, status) in learners.iter_mut().filter(|(_, s)| s.is_none()) {
            if let Some(exit) = l.child.try_wait()? {
                // Killed by a signal (not a clean exit nor an error it reported): restart it; it
                // resumes from its state folder.
                if exit.code().is_none() && l.restarts < 3 {
                    l.restarts += 1;
                    eprintln!(
                        "fleet: {} killed ({exit}); restarting it (restart {}), it resumes from its state folder",
                        l.name, l.restarts
                    );
                    l.child = spawn(&plan.exe, &l.args)?;
                } else {
                    *status = Some(exit);
                }
            }
        }
        if learners.iter().all(|(_, s)| s.is_some()) {
            break;
        }
        for node in nodes.iter_mut() {
            if let Some(exit) = node.child.try_wait()? {
                node.restarts += 1;
                eprintln!("fleet: {} exited ({exit}); restarting it (restart {})", node.name, node.restarts);
                node.child = spawn(&plan.exe, &node.args)?;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // Agents before their plant (each robot's agents follow its plant in `nodes`): an agent that
    // outlived its plant would report it gone.
    for node in nodes.iter_mut().rev() {
        let _ = node.child.kill();
        let _ = node.child.wait();
    }
    Ok(learners.into_iter().zip(&plan.robots).map(|((_, s), r)| (r.name.clone(), s.unwrap_or_default())).collect())
}

#[cfg(test)]
mod tests {
    use super::listens;

    #[test]
    fn reads_listening_sockets_from_proc_net_tcp() {
        let table = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode
   0: 0100007F:1F90 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 1 1 0 100 0 0 10 0
   1: 0100007F:C350 0100007F:1F90 01 00000000:00000000 00:00000000 00000000     0        0 2 1 0 20 4 30 10 -1
   2: 00000000:0016 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 3 1 0 100 0 0 10 0";
        assert!(listens(table, 8080));
        assert!(listens(table, 22));
        // An established connection from port 50000 is not a listener.
        assert!(!listens(table, 50000));
        assert!(!listens(table, 8081));
        assert!(!listens("", 8080));
    }
}
