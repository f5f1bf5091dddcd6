//! `pliant fleet up`: starts the learner, the plant node and one agent per joint as separate OS
//! processes on localhost (zenoh peers on explicit loopback endpoints: the learner listens, the
//! others connect to it), restarts a plant or agent that dies, stops them all at the end or on
//! Ctrl-C, and returns the learner's exit status.

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// What to start.
#[derive(Debug, Clone)]
pub struct FleetPlan {
    /// The `pliant` executable.
    pub exe: PathBuf,
    pub config: PathBuf,
    pub fleet: String,
    pub robot: String,
    pub joints: usize,
    pub out: PathBuf,
    /// Loopback port the learner listens on.
    pub port: u16,
    /// The plant node's clock.
    pub clock: crate::plant::Clock,
}

/// A free loopback TCP port (bound and released; a race is possible but unlikely).
pub fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?;
    Ok(l.local_addr()?.port())
}

struct Node {
    name: String,
    args: Vec<String>,
    child: Child,
    restarts: u32,
}

fn spawn(exe: &PathBuf, args: &[String]) -> Result<Child> {
    Command::new(exe).args(args).spawn().with_context(|| format!("starting {} {}", exe.display(), args.join(" ")))
}

/// Runs the fleet to the end of learning.
pub fn up(plan: &FleetPlan) -> Result<ExitStatus> {
    let endpoint = format!("tcp/127.0.0.1:{}", plan.port);
    let common = |sub: &str| -> Vec<String> {
        vec![
            sub.into(),
            plan.config.display().to_string(),
            "--fleet".into(),
            plan.fleet.clone(),
            "--robot".into(),
            plan.robot.clone(),
        ]
    };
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
    let mut learner_args = common("learner");
    learner_args.extend(["--listen".into(), endpoint.clone(), "--out".into(), plan.out.display().to_string()]);
    let mut learner = spawn(&plan.exe, &learner_args)?;
    let mut nodes = Vec::new();
    let mut plant_args = common("plant");
    plant_args.extend(["--connect".into(), endpoint.clone()]);
    if plan.clock == crate::plant::Clock::Realtime {
        plant_args.extend(["--clock".into(), "realtime".into()]);
    }
    nodes.push(Node { name: "plant".into(), child: spawn(&plan.exe, &plant_args)?, args: plant_args, restarts: 0 });
    for i in 0..plan.joints {
        let mut a = common("agent");
        a.extend(["--joint".into(), i.to_string(), "--connect".into(), endpoint.clone()]);
        nodes.push(Node { name: format!("agent {i}"), child: spawn(&plan.exe, &a)?, args: a, restarts: 0 });
    }
    let mut learner_restarts = 0;
    let status = loop {
        if stop.load(Ordering::SeqCst) {
            eprintln!("fleet: Ctrl-C, stopping every node");
            let _ = learner.kill();
            break learner.wait()?;
        }
        if let Some(status) = learner.try_wait()? {
            // Killed by a signal (not a clean exit nor an error it reported): restart it; it
            // resumes from its state folder.
            if status.code().is_none() && learner_restarts < 3 {
                learner_restarts += 1;
                eprintln!("fleet: learner killed ({status}); restarting it (restart {learner_restarts}), it resumes from its state folder");
                learner = spawn(&plan.exe, &learner_args)?;
                continue;
            }
            break status;
        }
        for node in nodes.iter_mut() {
            if let Some(status) = node.child.try_wait()? {
                node.restarts += 1;
                eprintln!("fleet: {} exited ({status}); restarting it (restart {})", node.name, node.restarts);
                node.child = spawn(&plan.exe, &node.args)?;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    for node in nodes.iter_mut() {
        let _ = node.child.kill();
        let _ = node.child.wait();
    }
    Ok(status)
}
