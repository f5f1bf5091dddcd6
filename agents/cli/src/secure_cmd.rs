//! `pliant secure init`: the certificates, keys and zenoh configs of an authenticated fleet
//! deployed across hosts (`pliant_fleet::secure::write_deployment`).

use anyhow::{bail, Context, Result};
use pliant_fleet::secure::{FleetCredentials, RobotNodes};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// `pliant secure init`'s arguments.
#[derive(Debug, clap::Args)]
pub struct InitArgs {
    /// The fleet's name (its key prefix `pliant/<fleet>/...`).
    #[arg(long)]
    pub fleet: String,
    /// A robot and its number of joints, `NAME=JOINTS` (repeatable).
    #[arg(long = "robot", value_name = "NAME=JOINTS", required = true)]
    pub robots: Vec<String>,
    /// A robot that runs a planner node (repeatable).
    #[arg(long = "planner", value_name = "ROBOT")]
    pub planners: Vec<String>,
    /// Also make each robot an external-learner user (a learner of another program).
    #[arg(long)]
    pub external_learner: bool,
    /// Where nodes listen: `USER=HOST:PORT`, comma-separated or repeated (e.g.
    /// `arm.learner=10.0.0.1:7447,arm.plant=10.0.0.2:7447`). A node's certificate names its HOST
    /// (a user not listed: 127.0.0.1 and localhost, where a tool may listen for others of its
    /// machine).
    /// Nodes not listed listen on nothing and only link out. At least one is needed: a fleet
    /// whose nodes all only link out never meets.
    #[arg(long = "nodes", value_name = "USER=HOST:PORT,...", value_delimiter = ',', required = true)]
    pub nodes: Vec<String>,
    /// The endpoint every node links to first (default: the first robot's learner's address).
    #[arg(long, value_name = "HOST:PORT")]
    pub rendezvous: Option<String>,
    /// Days the certificates are valid.
    #[arg(long, default_value_t = 365)]
    pub days: u32,
    /// Where each node's folder will be on its host (the paths inside its zenoh.json5 are
    /// INSTALL_DIR/<node>/...); default: the output folder's absolute path on this machine, said
    /// when the command ends.
    #[arg(long)]
    pub install_dir: Option<PathBuf>,
    /// Output folder (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn init(args: &InitArgs) -> Result<()> {
    if args.days == 0 || args.days > 3650 {
        bail!("--days: {} is outside 1-3650", args.days);
    }
    if args.out.exists() && std::fs::read_dir(&args.out).map(|mut d| d.next().is_some()).unwrap_or(true) {
        bail!("{} exists and is not empty: refusing to replace a fleet's keys", args.out.display());
    }
    let mut robots = Vec::new();
    for r in &args.robots {
        let (name, joints) = r.split_once('=').with_context(|| format!("--robot `{r}`: expected NAME=JOINTS"))?;
        let joints: usize = joints.parse().with_context(|| format!("--robot `{r}`: JOINTS"))?;
        if !(1..=64).contains(&joints) {
            bail!("--robot `{r}`: {joints} joints is outside 1-64");
        }
        robots.push(RobotNodes { name: name.into(), joints, planner: args.planners.iter().any(|p| p == name) });
    }
    for p in &args.planners {
        if !robots.iter().any(|r| &r.name == p) {
            bail!("--planner `{p}`: no such --robot");
        }
    }
    let creds = FleetCredentials::generate(&args.fleet, &robots, args.external_learner)?;
    let mut listen = BTreeMap::new();
    for n in &args.nodes {
        let (user, at) = n.split_once('=').with_context(|| format!("--nodes `{n}`: expected USER=HOST:PORT"))?;
        if listen.insert(user.to_string(), at.to_string()).is_some() {
            bail!("--nodes: `{user}` is listed twice");
        }
    }
    let out = std::path::absolute(&args.out).with_context(|| format!("{}", args.out.display()))?;
    let d = pliant_fleet::secure::write_deployment(
        &out,
        &creds,
        args.days,
        &listen,
        args.rendezvous.as_deref(),
        args.install_dir.as_deref(),
    )?;
    println!(
        "fleet `{}`: a CA and {} node certificates (valid {} days), access control for every node",
        args.fleet,
        d.nodes.len(),
        args.days
    );
    match &d.rendezvous {
        Some(r) => println!("every node links first to quic/{r}"),
        None => println!("no node listens (--nodes): add --nodes USER=HOST:PORT for the learner at least"),
    }
    match &args.install_dir {
        Some(dir) => println!(
            "copy each folder to {}/<node> on its host and start the node with --zenoh-config {}/<node>/zenoh.json5:",
            dir.display(),
            dir.display()
        ),
        None => println!(
            "the zenoh configs name their files under {} (no --install-dir): copy each folder to that same \
             path on its host, and start the node with --zenoh-config <folder>/zenoh.json5:",
            out.display()
        ),
    }
    for (user, dir) in &d.nodes {
        println!("  {user:<28} {}", dir.display());
    }
    println!("{}: the CA's private key; keep it off the nodes (only needed to issue more)", d.ca_key.display());
    Ok(())
}
