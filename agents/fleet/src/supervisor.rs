//! `pliant fleet up`: starts, for every robot of a fleet, its learner, its plant node and one
//! agent per joint as separate OS processes on localhost, through one launcher ([`NodeProcess`],
//! also used by `pliant bench --fleet`):
//!
//! - Nodes on the host talk over zenoh's unix-socket transport by default (each listens on its
//!   own socket under [`socket_dir`]), or over TCP on loopback ([`Transport`]). Each robot's
//!   learner reports the locator zenoh bound (one line on its stdout, [`crate::bus::LOCATORS_LINE`]; with TCP,
//!   port 0 is bound to a free port); the supervisor waits for that line (an event, not a poll)
//!   and starts the robot's plant and agents connected to it.
//! - Every child dies with its supervisor: started with [`SUPERVISOR_ENV`] set, a node asks the
//!   kernel for `SIGTERM` when the supervisor dies (`PR_SET_PDEATHSIG`, [`die_with_supervisor`]),
//!   so a killed `fleet up` leaves no orphan.
//! - A plant or agent that dies is restarted; a learner killed by a signal is restarted on the
//!   same locator and resumes from its state folder.
//! - Stopping is gentle: `SIGTERM`, then [`STOP_GRACE`] for the node to finish its current message
//!   and leave its liveliness, then `SIGKILL`; agents stop before their plant, so a planned stop
//!   is not mistaken for a lost plant. `fleet up` itself stops so on Ctrl-C or `SIGTERM`.

use crate::error::{FleetError, Result};
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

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
    /// Its learner's run log (MCAP), if any.
    pub log: Option<PathBuf>,
    /// Its run's estimated cost.
    pub estimate: pliant_experiment::config::RunEstimate,
    /// Whether it needs a planner node (a Delta robot's task planned from a demonstration: its
    /// learner asks the planner for the plan).
    pub planner: bool,
    /// What its plant node drives (`None`: the simulator).
    pub actuator: Option<crate::actuators::ActuatorSpec>,
    /// Non-empty: the robot has no plant node, and joint `i`'s agent drives the device
    /// `joint_actuators[i]` itself.
    pub joint_actuators: Vec<crate::actuators::AgentActuator>,
}

impl RobotPlan {
    /// Whether the robot has a plant node (not when its agents drive their own devices).
    pub fn has_plant(&self) -> bool {
        self.joint_actuators.is_empty()
    }
}

/// What to start.
#[derive(Debug, Clone)]
pub struct FleetPlan {
    /// The `pliant` executable.
    pub exe: PathBuf,
    pub fleet: String,
    pub robots: Vec<RobotPlan>,
    /// The plant nodes' clock.
    pub clock: crate::actuators::Clock,
    /// How the nodes talk.
    pub transport: Transport,
    /// Extra arguments for every learner (e.g. its run limits).
    pub learner_args: Vec<String>,
    /// Authenticated and access-controlled (the default), or not.
    pub security: Security,
}

/// Whether a fleet's nodes prove who they are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Security {
    /// Per-run credentials (a CA and one certificate per node), nodes linked as zenoh peers over
    /// TLS with mutual authentication, every node enforcing the fleet's access control
    /// ([`crate::secure`]).
    #[default]
    Authenticated,
    /// No authentication nor access control: nodes are zenoh peers on this host, and any local
    /// process that finds the endpoints can join and publish.
    Insecure,
}

/// How the nodes of a fleet on one host talk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Transport {
    /// zenoh's unix-socket transport: every node listens on a socket file under the run-time
    /// directory ([`socket_dir`]).
    #[default]
    Unix,
    /// TCP on loopback: every node listens on port 0 of 127.0.0.1.
    Tcp,
}

impl Transport {
    /// The listen endpoint of node `node` (a file-name-safe name) of `fleet`.
    pub fn listen_endpoint(self, fleet: &str, node: &str) -> String {
        match self {
            Self::Tcp => LOOPBACK_ANY_PORT.into(),
            Self::Unix => format!("unixsock-stream/{}", socket_dir(fleet).join(format!("{node}.sock")).display()),
        }
    }
}

/// Where the unix sockets of the nodes of this supervisor's fleet are:
/// `$XDG_RUNTIME_DIR/pliant/<fleet>-<supervisor pid>/` (or under the temporary directory), one
/// `<robot>-<node>.sock` per node (zenoh keeps a `.lock` beside it). The pid keeps two fleets of
/// the same name on one host apart.
pub fn socket_dir(fleet: &str) -> PathBuf {
    run_root().join(format!("{fleet}-{}", std::process::id()))
}

/// The folder of this user's fleets on this machine: `$XDG_RUNTIME_DIR/pliant`, or
/// `<temporary directory>/pliant` without `XDG_RUNTIME_DIR`. It holds each fleet's run-time
/// folder, endpoints file and lock; see [`own_run_root`] for what makes it trusted.
pub fn run_root() -> PathBuf {
    let base = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from).unwrap_or_else(std::env::temp_dir);
    base.join("pliant")
}

/// [`run_root`], made (with `create`) or found, and checked to be this user's alone: a real
/// folder (not a link), owned by the effective user, with no access for group or others. A folder
/// of ours with wider access (older versions made it 0755) is narrowed to 0700; one owned by
/// another user (who could replace the endpoints file and the configs in it: in a shared
/// `/tmp`, whoever makes `/tmp/pliant` first) is refused, naming its owner and mode.
pub fn own_run_root(create: bool) -> Result<PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let root = run_root();
    if create {
        // (Recursive: an `XDG_RUNTIME_DIR` that does not exist yet is made too, 0700.)
        match std::fs::DirBuilder::new().recursive(true).mode(0o700).create(&root) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(source) => return Err(FleetError::Io { what: format!("creating {}", root.display()), source }),
        }
    }
    let meta = std::fs::symlink_metadata(&root)
        .map_err(|source| FleetError::Io { what: format!("no fleet folder {}", root.display()), source })?;
    let me = nix::unistd::geteuid().as_raw();
    let refuse = |why: String| {
        FleetError::Setup {
        what: format!("the fleets' folder {}", root.display()),
        why: format!("{why}: another user could replace the fleets' endpoints and configs in it; remove it, or set XDG_RUNTIME_DIR to a folder of your own"),
    }
    };
    if meta.file_type().is_symlink() || !meta.is_dir() {
        return Err(refuse("is not a folder (a link or a file)".into()));
    }
    if meta.uid() != me {
        return Err(refuse(format!("belongs to uid {}, not to this user (uid {me})", meta.uid())));
    }
    if meta.mode() & 0o077 != 0 {
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700))
            .map_err(|source| FleetError::Io { what: format!("narrowing {} to mode 0700", root.display()), source })?;
        tracing::info!(folder = %root.display(), was = format!("{:o}", meta.mode() & 0o777), "narrowed the fleets' folder to mode 0700");
    }
    Ok(root)
}

/// Reads `path`, a file `fleet up` wrote for this user: inside [`own_run_root`], a regular file
/// (opened without following a link), owned by the effective user and writable by no one else.
pub fn read_own_file(path: &Path) -> Result<String> {
    use std::io::Read;
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    let root = own_run_root(false)?;
    let refuse = |why: String| FleetError::Setup { what: path.display().to_string(), why };
    if !path.starts_with(&root) {
        return Err(refuse(format!("is outside this user's fleets' folder {}", root.display())));
    }
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(nix::fcntl::OFlag::O_NOFOLLOW.bits())
        .open(path)
        .map_err(|source| FleetError::Io { what: format!("reading {}", path.display()), source })?;
    let meta =
        file.metadata().map_err(|source| FleetError::Io { what: format!("reading {}", path.display()), source })?;
    let me = nix::unistd::geteuid().as_raw();
    if !meta.is_file() || meta.uid() != me || meta.mode() & 0o022 != 0 {
        return Err(refuse(format!(
            "is not a file of this user's alone (uid {}, mode {:o}): not trusting it",
            meta.uid(),
            meta.mode() & 0o777
        )));
    }
    let mut text = String::new();
    file.take(1 << 20)
        .read_to_string(&mut text)
        .map_err(|source| FleetError::Io { what: format!("reading {}", path.display()), source })?;
    Ok(text)
}

/// The lock `fleet up` holds on its fleet's name for as long as it runs (`<run root>/<fleet>.lock`,
/// an exclusive `flock`, released by the kernel however the process ends; the file keeps the
/// holder's pid).
#[derive(Debug)]
pub struct FleetLock(#[allow(dead_code)] std::fs::File);

impl FleetLock {
    /// Takes the lock of `fleet`, or says which `fleet up` holds it.
    pub fn take(fleet: &str) -> Result<Self> {
        use std::io::{Read, Seek, Write};
        use std::os::unix::fs::OpenOptionsExt;
        let path = own_run_root(true)?.join(format!("{fleet}.lock"));
        let io = |source| FleetError::Io { what: format!("locking {}", path.display()), source };
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .custom_flags(nix::fcntl::OFlag::O_NOFOLLOW.bits())
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                return Err(FleetError::Setup {
                    what: format!("fleet `{fleet}`"),
                    why: format!(
                        "already running (fleet up pid {}): stop it first, or pass another --fleet",
                        holder.trim()
                    ),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        file.set_len(0).and_then(|()| file.rewind()).map_err(io)?;
        write!(file, "{}", std::process::id()).and_then(|()| file.flush()).map_err(io)?;
        Ok(Self(file))
    }
}

/// `SCHED_FIFO` priority of agents in a real-time fleet (the plant takes 50: a tick start
/// preempts an agent).
pub const AGENT_RT_PRIORITY: u8 = 49;

/// The environment variable through which a supervisor gives its children its pid.
pub const SUPERVISOR_ENV: &str = "PLIANT_SUPERVISOR_PID";

/// How long a node has, after `SIGTERM`, before it is killed.
pub const STOP_GRACE: Duration = Duration::from_secs(3);

/// How long a node may take to report its locators.
pub const READY_TIMEOUT: Duration = Duration::from_secs(60);

/// Called first by a node process: when [`SUPERVISOR_ENV`] names a supervisor, asks the kernel to
/// send this process `SIGTERM` when the supervisor dies, and exits at once if it already has.
pub fn die_with_supervisor() -> Result<()> {
    let Some(pid) = std::env::var_os(SUPERVISOR_ENV) else { return Ok(()) };
    let pid: i32 = pid
        .to_str()
        .and_then(|p| p.parse().ok())
        .ok_or_else(|| FleetError::Invalid { what: SUPERVISOR_ENV.into(), why: format!("is not a pid: {pid:?}") })?;
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
        .map_err(|source| FleetError::Sys { what: "PR_SET_PDEATHSIG".into(), source })?;
    // The supervisor may have died before the request: then this process is already an orphan.
    if nix::unistd::getppid().as_raw() != pid {
        eprintln!("pliant: the supervisor (pid {pid}) is gone: exiting");
        std::process::exit(1);
    }
    Ok(())
}

/// A node process started by the launcher.
#[derive(Debug)]
pub struct NodeProcess {
    /// What it is, for messages ("robot0 agent 1").
    pub name: String,
    args: Vec<String>,
    exe: PathBuf,
    child: Child,
    /// Times it was restarted.
    pub restarts: u32,
    /// Restarts in a row, each after a run shorter than [`RESTART_RESET`].
    quick_restarts: u32,
    started: Instant,
    /// The locators it reported (with [`NodeProcess::start_reporting`]).
    pub locators: Vec<String>,
    /// The last error it printed (its `error: ...` line and causes), from its stderr, which is
    /// passed through to this process's.
    last_error: Arc<std::sync::Mutex<Option<String>>>,
}

/// Restarts of a node in a row (each after a run shorter than [`RESTART_RESET`]) before the
/// fleet stops with its last error.
pub const MAX_QUICK_RESTARTS: u32 = 5;
/// A node that ran this long before it died starts its count of restarts again.
pub const RESTART_RESET: Duration = Duration::from_secs(60);

/// How long to wait before restart `n` (0-based) of a node in a row: 0.25 s doubling, at most 4 s.
pub fn restart_backoff(n: u32) -> Duration {
    Duration::from_millis(250u64.saturating_mul(1u64 << n.min(4)))
}

fn command(exe: &Path, args: &[String]) -> Command {
    let mut c = Command::new(exe);
    c.args(args).env(SUPERVISOR_ENV, std::process::id().to_string()).stdin(Stdio::null()).stderr(Stdio::piped());
    c
}

/// Passes `child`'s stderr through to this process's, line by line, keeping its last error (a
/// line starting `error: ` and the `caused by:` lines after it).
fn forward_stderr(child: &mut Child) -> Arc<std::sync::Mutex<Option<String>>> {
    let last: Arc<std::sync::Mutex<Option<String>>> = Arc::default();
    if let Some(err) = child.stderr.take() {
        let into = last.clone();
        std::thread::spawn(move || {
            use std::io::Write;
            let mut in_error = false;
            let mut reader = std::io::BufReader::new(err);
            let mut raw = Vec::new();
            // Read to the end whatever the bytes are (a pipe left unread would block the node).
            loop {
                raw.clear();
                match reader.read_until(b'\n', &mut raw) {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {}
                }
                let line = String::from_utf8_lossy(&raw).trim_end_matches(['\n', '\r']).to_string();
                let _ = writeln!(std::io::stderr().lock(), "{line}");
                let mut slot = into.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                if let Some(e) = line.strip_prefix("error: ") {
                    *slot = Some(e.to_string());
                    in_error = true;
                } else if let (true, Some(cause)) = (in_error, line.trim_start().strip_prefix("caused by: ")) {
                    if let Some(s) = slot.as_mut() {
                        s.push_str(": ");
                        s.push_str(cause);
                    }
                } else {
                    in_error = false;
                }
            }
        });
    }
    last
}

impl NodeProcess {
    /// Starts `exe args`: its stdout is this process's, its stderr is passed through to this
    /// process's line by line, keeping its last error ([`NodeProcess::last_error`]).
    pub fn start(exe: &Path, name: impl Into<String>, args: Vec<String>) -> Result<Self> {
        let mut child = command(exe, &args).spawn().map_err(|source| FleetError::Io {
            what: format!("starting {} {}", exe.display(), args.join(" ")),
            source,
        })?;
        let last_error = forward_stderr(&mut child);
        Ok(Self::started(name.into(), args, exe, child, Vec::new(), last_error))
    }

    /// A node just started.
    fn started(
        name: String,
        args: Vec<String>,
        exe: &Path,
        child: Child,
        locators: Vec<String>,
        last_error: Arc<std::sync::Mutex<Option<String>>>,
    ) -> Self {
        Self {
            name,
            args,
            exe: exe.to_path_buf(),
            child,
            restarts: 0,
            quick_restarts: 0,
            started: Instant::now(),
            locators,
            last_error,
        }
    }

    /// The last error the node printed, if any.
    pub fn last_error(&self) -> Option<String> {
        self.last_error.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone()
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Starts `exe args --report-locators` and waits until it reports the locators it listens on
    /// (its other stdout lines are passed through); fails if it exits first or takes longer than
    /// [`READY_TIMEOUT`].
    pub fn start_reporting(exe: &Path, name: impl Into<String>, mut args: Vec<String>) -> Result<Self> {
        let name = name.into();
        args.push("--report-locators".into());
        let mut child = command(exe, &args).stdout(Stdio::piped()).spawn().map_err(|source| FleetError::Io {
            what: format!("starting {} {}", exe.display(), args.join(" ")),
            source,
        })?;
        let last_error = forward_stderr(&mut child);
        let locators = match child.stdout.take() {
            Some(out) => wait_for_locators(out, &name, &mut child, &last_error)?,
            None => return Err(FleetError::NoStdout { node: name }),
        };
        Ok(Self::started(name, args, exe, child, locators, last_error))
    }

    /// The exit status, if it has exited.
    pub fn try_wait(&mut self) -> Result<Option<ExitStatus>> {
        self.child.try_wait().map_err(|source| FleetError::Io { what: format!("waiting for {}", self.name), source })
    }

    /// Starts it again with the same arguments, `replace` applied (e.g. a port-0 listen
    /// endpoint replaced by the one it had).
    pub fn restart(&mut self, replace: Option<(&str, &str)>) -> Result<()> {
        if let Some((from, to)) = replace {
            for a in self.args.iter_mut().filter(|a| a.as_str() == from) {
                *a = to.to_string();
            }
        }
        self.restarts += 1;
        let mut c = command(&self.exe, &self.args);
        if self.args.iter().any(|a| a == "--report-locators") {
            c.stdout(Stdio::piped());
        }
        self.child =
            c.spawn().map_err(|source| FleetError::Io { what: format!("restarting {}", self.name), source })?;
        self.started = Instant::now();
        self.last_error = forward_stderr(&mut self.child);
        if let Some(out) = self.child.stdout.take() {
            self.locators = wait_for_locators(out, &self.name, &mut self.child, &self.last_error)?;
        }
        Ok(())
    }

    fn signal(&self, sig: nix::sys::signal::Signal) {
        if let Ok(pid) = i32::try_from(self.child.id()) {
            let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), sig);
        }
    }

    /// Stops it gently (see [`stop_gently`]).
    pub fn stop(&mut self) -> Option<ExitStatus> {
        stop_gently([self], STOP_GRACE).pop().flatten()
    }
}

/// Reads `out` until the locators line; passes every other line through to this process's stdout.
fn wait_for_locators(
    out: std::process::ChildStdout,
    name: &str,
    child: &mut Child,
    last_error: &std::sync::Mutex<Option<String>>,
) -> Result<Vec<String>> {
    let (tx, rx) = mpsc::channel::<Vec<String>>();
    std::thread::spawn(move || {
        let mut tx = Some(tx);
        for line in std::io::BufReader::new(out).lines() {
            let Ok(line) = line else { break };
            match line.strip_prefix(crate::bus::LOCATORS_LINE).map(serde_json::from_str::<Vec<String>>) {
                Some(Ok(locators)) if tx.is_some() => {
                    if let Some(tx) = tx.take() {
                        let _ = tx.send(locators);
                    }
                }
                _ => println!("{line}"),
            }
        }
    });
    match rx.recv_timeout(READY_TIMEOUT) {
        Ok(locators) if !locators.is_empty() => Ok(locators),
        Ok(_) => Err(FleetError::NoLocators { node: name.into() }),
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            let status = child.wait().map_err(FleetError::io(format!("waiting for {name}")))?;
            // Its stderr may still be on its way through the forwarding thread.
            std::thread::sleep(Duration::from_millis(50));
            let last_error = last_error.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
            Err(FleetError::NodeFailed {
                node: name.into(),
                status,
                why: "exited before reporting its locators".into(),
                last_error,
            })
        }
        Err(mpsc::RecvTimeoutError::Timeout) => {
            let _ = child.kill();
            Err(FleetError::Timeout { what: format!("{name} did not report its locators"), after: READY_TIMEOUT })
        }
    }
}

/// Stops `nodes` gently: `SIGTERM` to all, then up to `grace` for them to exit, then `SIGKILL`
/// to the rest. Returns each node's exit status (`None` if it could not be reaped).
pub fn stop_gently<'a>(
    nodes: impl IntoIterator<Item = &'a mut NodeProcess>,
    grace: Duration,
) -> Vec<Option<ExitStatus>> {
    let mut nodes: Vec<&mut NodeProcess> = nodes.into_iter().collect();
    for n in nodes.iter() {
        n.signal(nix::sys::signal::Signal::SIGTERM);
    }
    let deadline = Instant::now() + grace;
    let mut status: Vec<Option<ExitStatus>> = vec![None; nodes.len()];
    loop {
        for (n, s) in nodes.iter_mut().zip(status.iter_mut()).filter(|(_, s)| s.is_none()) {
            *s = n.child.try_wait().ok().flatten();
        }
        if status.iter().all(Option::is_some) || Instant::now() >= deadline {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for (n, s) in nodes.iter_mut().zip(status.iter_mut()).filter(|(_, s)| s.is_none()) {
        eprintln!("fleet: {} did not stop within {grace:?} of SIGTERM: killing it", n.name);
        let _ = n.child.kill();
        *s = n.child.wait().ok();
    }
    status
}

/// A flag raised on Ctrl-C or `SIGTERM`.
pub fn stop_on_signal() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_current_thread().enable_all().build() else { return };
        rt.block_on(crate::signal::interrupted());
        flag.store(true, Ordering::SeqCst);
    });
    stop
}

/// Removes a run-time folder (sockets, zenoh's `.lock` files, the fleet's credentials) when
/// dropped.
struct RunDir(PathBuf);

impl Drop for RunDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Removes the run-time folders of supervisors that are gone (a `fleet up` killed by `SIGKILL`
/// could not remove its own): every `<fleet>-<pid>` folder beside [`socket_dir`]'s whose pid is
/// not a live process. Returns how many it removed.
pub fn remove_dead_run_dirs() -> usize {
    let Some(base) = socket_dir("x").parent().map(Path::to_path_buf) else { return 0 };
    let Ok(entries) = std::fs::read_dir(&base) else { return 0 };
    if !Path::new("/proc/self").exists() {
        return 0;
    }
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(|n| n.rsplit_once('-')).and_then(|(_, p)| p.parse::<u32>().ok()) else {
            continue;
        };
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        let dead = is_dir && pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists();
        if dead && std::fs::remove_dir_all(entry.path()).is_ok() {
            eprintln!("fleet: removed {}, left by a `fleet up` (pid {pid}) that is gone", entry.path().display());
            removed += 1;
        }
    }
    removed
}

/// Where a running `fleet up` lists its learners' endpoints, for `fleet status` on the same
/// machine: `$XDG_RUNTIME_DIR/pliant/<fleet>.json` (or the temporary directory), a JSON object
/// `{"fleet": ..., "pid": ..., "endpoints": ["tcp/127.0.0.1:PORT", ...], "robot_endpoints":
/// {"<robot>": [its learner's endpoints], ...}}`. Removed at the end.
pub fn endpoints_path(fleet: &str) -> PathBuf {
    run_root().join(format!("{fleet}.json"))
}

/// The endpoints of a running fleet, from [`endpoints_path`].
pub fn read_endpoints(fleet: &str) -> Result<Vec<String>> {
    read_endpoints_file(fleet).map(|(endpoints, _)| endpoints)
}

/// [`read_endpoints`], and the whole file as read (one read: the file a check passed is the file
/// used).
fn read_endpoints_file(fleet: &str) -> Result<(Vec<String>, serde_json::Value)> {
    let path = endpoints_path(fleet);
    // The folder is checked (and narrowed) even when the fleet is not there.
    if run_root().exists() {
        own_run_root(false)?;
    }
    if !path.exists() {
        return Err(FleetError::Io {
            what: format!("no running fleet `{fleet}` found on this machine (reading {})", path.display()),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        });
    }
    let text = read_own_file(&path)?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|source| FleetError::Json { what: format!("parsing {}", path.display()), source })?;
    let endpoints: Vec<String> = v["endpoints"]
        .as_array()
        .map(|a| a.iter().filter_map(|e| e.as_str().map(str::to_string)).collect())
        .unwrap_or_default();
    if endpoints.is_empty() {
        return Err(FleetError::NoEndpoints { path });
    }
    // A `fleet up` killed by SIGKILL could not remove its file: the recorded supervisor is gone.
    if let Some(pid) = v["pid"].as_u64() {
        if !Path::new(&format!("/proc/{pid}")).exists() && Path::new("/proc/self").exists() {
            let _ = std::fs::remove_file(&path);
            return Err(FleetError::Invalid {
                what: format!("no running fleet `{fleet}` found on this machine:"),
                why: format!("{} was left by `fleet up` (pid {pid}), which is gone; removed it", path.display()),
            });
        }
    }
    Ok((endpoints, v))
}

/// The endpoints of robot `robot`'s learner in a running fleet (from [`endpoints_path`]; every
/// learner's, from a file without `robot_endpoints`): where a tool of that robot alone links, so
/// that it joins its robot's mesh and no other.
pub fn read_robot_endpoints(fleet: &str, robot: &str) -> Result<Vec<String>> {
    let (all, v) = read_endpoints_file(fleet)?;
    let Some(robots) = v["robot_endpoints"].as_object() else { return Ok(all) };
    let Some(own) = robots.get(robot).and_then(|e| e.as_array()) else {
        let names: Vec<&str> = robots.keys().map(String::as_str).collect();
        return Err(FleetError::Invalid {
            what: format!("--robot {robot}"),
            why: format!("fleet `{fleet}` has robots {}", names.join(", ")),
        });
    };
    let own: Vec<String> = own.iter().filter_map(|e| e.as_str().map(str::to_string)).collect();
    if own.is_empty() {
        return Err(FleetError::NoEndpoints { path: endpoints_path(fleet) });
    }
    Ok(own)
}

/// The zenoh config of a running authenticated fleet's observer (from [`endpoints_path`]), or
/// `None` for a fleet started with `--insecure`.
///
/// An error when the endpoints file or the config it names is not this user's own
/// ([`read_own_file`]): a forged file is refused, never taken for an insecure fleet.
pub fn observer_config(fleet: &str) -> Result<Option<PathBuf>> {
    let v = endpoints_json(fleet)?;
    let Some(config) = v["observer_config"].as_str().map(PathBuf::from) else { return Ok(None) };
    // The config too must be this user's, in a run-time folder of this user's fleets.
    read_own_file(&config)?;
    Ok(Some(config))
}

/// The endpoints file of `fleet` ([`endpoints_path`]), read only as this user's own file.
fn endpoints_json(fleet: &str) -> Result<serde_json::Value> {
    let path = endpoints_path(fleet);
    let text = read_own_file(&path)?;
    serde_json::from_str(&text)
        .map_err(|source| FleetError::Json { what: format!("parsing {}", path.display()), source })
}

/// The zenoh config of robot `robot`'s operator (`pliant mode`, `record`, `take`, `estop`) in a
/// running authenticated fleet (from [`endpoints_path`]), or `None` for a fleet started with
/// `--insecure`. Checked as [`observer_config`] is; an error naming the fleet's robots when
/// `robot` is not one of them.
pub fn operator_config(fleet: &str, robot: &str) -> Result<Option<PathBuf>> {
    let path = endpoints_path(fleet);
    let v = endpoints_json(fleet)?;
    if v["observer_config"].is_null() {
        return Ok(None);
    }
    let operators = v["operator_configs"].as_object().ok_or_else(|| FleetError::Invalid {
        what: path.display().to_string(),
        why: "names no operator configs (written by an older `fleet up`?)".into(),
    })?;
    let Some(config) = operators.get(robot).and_then(|c| c.as_str()).map(PathBuf::from) else {
        let robots: Vec<&str> = operators.keys().map(String::as_str).collect();
        return Err(FleetError::Invalid {
            what: format!("--robot {robot}"),
            why: format!("fleet `{fleet}` has robots {}", robots.join(", ")),
        });
    };
    read_own_file(&config)?;
    Ok(Some(config))
}

/// Removes the endpoints file when the fleet stops.
struct EndpointsFile(PathBuf);

impl EndpointsFile {
    fn write(
        fleet: &str,
        endpoints: &[String],
        files: Option<&crate::secure::RunFiles>,
        robots: &[(&str, &[String])],
        planners: &[&str],
    ) -> Result<Self> {
        let path = endpoints_path(fleet);
        own_run_root(true)?;
        let robot_endpoints: serde_json::Map<String, serde_json::Value> =
            robots.iter().map(|(r, e)| (r.to_string(), serde_json::json!(e))).collect();
        let mut text = serde_json::json!({
            "fleet": fleet, "pid": std::process::id(), "endpoints": endpoints, "robot_endpoints": robot_endpoints,
        });
        if let Some(f) = files {
            text["credentials"] = f.credentials.display().to_string().into();
            text["observer_config"] = f.client(crate::secure::OBSERVER).display().to_string().into();
            let clients: serde_json::Map<String, serde_json::Value> = planners
                .iter()
                .map(|r| {
                    let user = crate::secure::user_name(r, crate::secure::PLANNER_CLIENT);
                    (r.to_string(), f.client(&user).display().to_string().into())
                })
                .collect();
            if !clients.is_empty() {
                text["planner_client_configs"] = clients.into();
            }
            let operators: serde_json::Map<String, serde_json::Value> = robots
                .iter()
                .map(|(r, _)| {
                    let user = crate::secure::user_name(r, crate::secure::OPERATOR);
                    (r.to_string(), f.client(&user).display().to_string().into())
                })
                .collect();
            text["operator_configs"] = operators.into();
        }
        crate::secure::write_private(&path, &text.to_string())?;
        Ok(Self(path))
    }
}

impl Drop for EndpointsFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// How the nodes of a running fleet join the bus: insecure peers, or peers over mutually
/// authenticated TLS, each with its own certificate and the fleet's access control.
enum Join {
    Peers,
    Mesh { files: crate::secure::RunFiles },
}

/// Where an authenticated fleet's nodes listen: QUIC (TLS 1.3 inside) on loopback, any port
/// (each node's certificate names 127.0.0.1). Not zenoh's `tls/` links: zenoh 1.10's TLS link
/// reads and writes one rustls stream from two tasks at once (eclipse-zenoh/zenoh#2557), which
/// corrupted memory within minutes of 1 kHz traffic in both directions here; QUIC keeps the two
/// directions on separate streams.
pub const SECURE_LOOPBACK_ANY_PORT: &str = "quic/127.0.0.1:0";

impl Join {
    /// The endpoint node `node` (a file-name-safe name) listens on.
    fn listen(&self, plan: &FleetPlan, node: &str) -> String {
        match self {
            Self::Peers => plan.transport.listen_endpoint(&plan.fleet, node),
            Self::Mesh { .. } => SECURE_LOOPBACK_ANY_PORT.into(),
        }
    }

    /// The arguments that place node `node` of user `user` on the bus; `learners` are the
    /// locators of the robot's learner (the others connect to it, then to every peer they learn
    /// of).
    fn args(&self, plan: &FleetPlan, node: &str, user: &str, learners: &[String]) -> Vec<String> {
        let mut a = Vec::new();
        match self {
            Self::Mesh { files } => a.extend(["--zenoh-config".into(), files.client(user).display().to_string()]),
            Self::Peers => a.push("--insecure".into()),
        }
        for l in learners {
            a.extend(["--connect".into(), l.clone()]);
        }
        a.extend(["--listen".into(), self.listen(plan, node)]);
        a
    }
}

/// Days a per-run certificate of `fleet up` is valid.
const CERTIFICATE_DAYS: u32 = 30;

/// The zenoh config of `fleet up`'s own session (the stats watch): the observer's in an
/// authenticated fleet, a plain peer otherwise; listening on nothing, linking to `endpoints`.
fn watch_config(files: Option<&crate::secure::RunFiles>, endpoints: &[String]) -> Result<zenoh::Config> {
    let mut c = match files {
        Some(f) => {
            let path = f.client(crate::secure::OBSERVER);
            zenoh::Config::from_file(&path).map_err(FleetError::zenoh(format!("reading {}", path.display())))?
        }
        None => zenoh::Config::default(),
    };
    let json = |v: &serde_json::Value| v.to_string();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).map_err(FleetError::zenoh(format!("zenoh config {k}")));
    set("mode", "\"peer\"".into())?;
    set("scouting/multicast/enabled", "false".into())?;
    set("listen/endpoints", "[]".into())?;
    set("connect/endpoints", json(&serde_json::json!(endpoints)))?;
    // It joins every robot's learner: it must not tell one robot of another's nodes.
    set("scouting/gossip/target", json(&serde_json::json!(crate::bus::TOOL_GOSSIP_TARGET)))?;
    Ok(c)
}

/// How a fleet ended.
#[derive(Debug)]
pub struct FleetOutcome {
    /// Each robot's learner exit status.
    pub learners: Vec<(String, ExitStatus)>,
    /// Every node's counters, summed from their last [`pliant_msgs::NodeStats`].
    pub stats: crate::stats::FleetStats,
    /// Whether the fleet was stopped by Ctrl-C or `SIGTERM` (the learners then exit 143, their
    /// completed trials in their state folders).
    pub stopped_by_signal: bool,
}

/// Runs the fleet to the end of learning, holding `lock` (one `fleet up` per fleet name, taken
/// with [`FleetLock::take`] before anything is said or started) until it returns.
pub fn up(plan: &FleetPlan, lock: FleetLock) -> Result<FleetOutcome> {
    use crate::secure::{user_name, FleetCredentials, Pki, RobotNodes, RunFiles, LOOPBACK_HOSTS};
    let stop = stop_on_signal();
    let _lock = lock;
    remove_dead_run_dirs();
    let dir = socket_dir(&plan.fleet);
    {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new()
            .recursive(true)
            .mode(0o700)
            .create(&dir)
            .map_err(|source| FleetError::Io { what: format!("creating {}", dir.display()), source })?;
    }
    // The run-time folder holds every node's private key: it goes on every way out of here (an
    // error, an emergency stop, a normal end); a SIGKILLed supervisor's is removed by the next
    // `fleet up` or `fleet status` ([`remove_dead_run_dirs`]).
    let _run_dir = RunDir(dir.clone());
    // An authenticated fleet: a CA, a certificate and a config per node.
    let join = match plan.security {
        Security::Insecure => Join::Peers,
        Security::Authenticated => {
            let robots: Vec<RobotNodes> = plan
                .robots
                .iter()
                .map(|r| RobotNodes { name: r.name.clone(), joints: r.joints, planner: r.planner })
                .collect();
            let creds = FleetCredentials::generate(&plan.fleet, &robots, false)?;
            let pki = Pki::generate(&creds, CERTIFICATE_DAYS, |_| LOOPBACK_HOSTS.map(String::from).to_vec())?;
            let listen = |_: &crate::secure::User| vec![SECURE_LOOPBACK_ANY_PORT.to_string()];
            Join::Mesh { files: RunFiles::write(&dir, &creds, &pki, listen, &[])? }
        }
    };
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
    // Learners first; as peers, each on a port of its own choosing (port 0), reported once bound.
    let mut learners: Vec<(NodeProcess, Option<ExitStatus>)> = Vec::new();
    for robot in &plan.robots {
        let mut args = common(robot, "learner");
        args.extend(["--out".into(), robot.out.display().to_string()]);
        if let Some(log) = &robot.log {
            args.extend(["--log".into(), log.display().to_string()]);
        }
        args.extend(plan.learner_args.iter().cloned());
        if let Some(a) = &robot.actuator {
            args.extend(["--plant".into(), a.to_string()]);
        }
        for a in &robot.joint_actuators {
            args.extend(["--joint-actuator".into(), a.to_string()]);
        }
        let node = format!("{}-learner", robot.name);
        args.extend(join.args(plan, &node, &user_name(&robot.name, "learner"), &[]));
        let name = format!("{} learner", robot.name);
        learners.push((NodeProcess::start_reporting(&plan.exe, name, args)?, None));
    }
    let endpoints: Vec<String> = learners.iter().flat_map(|(l, _)| l.locators.iter().cloned()).collect();
    let files = match &join {
        Join::Mesh { files } => Some(files),
        Join::Peers => None,
    };
    let planners: Vec<&str> = plan.robots.iter().filter(|r| r.planner).map(|r| r.name.as_str()).collect();
    if let Some(f) = files {
        // The configs other programs use: complete once the learners listen.
        // The observer watches every robot; a robot's operator and planner client link to that
        // robot's learner only (and then to its other nodes, from the learner's gossip).
        f.set_connect(crate::secure::OBSERVER, &endpoints)?;
        for (r, (learner, _)) in plan.robots.iter().zip(&learners) {
            if r.planner {
                f.set_connect(&user_name(&r.name, crate::secure::PLANNER_CLIENT), &learner.locators)?;
            }
            f.set_connect(&user_name(&r.name, crate::secure::OPERATOR), &learner.locators)?;
        }
    }
    let stats = crate::stats::StatsWatch::start(&plan.fleet, watch_config(files, &endpoints)?)?;
    let robots: Vec<(&str, &[String])> =
        plan.robots.iter().zip(&learners).map(|(r, (l, _))| (r.name.as_str(), l.locators.as_slice())).collect();
    let _endpoints = EndpointsFile::write(&plan.fleet, &endpoints, files, &robots, &planners)?;
    // Per robot: its plant, then its agents (stopped in reverse: agents before their plant).
    let mut nodes = Vec::new();
    for (robot, (learner, _)) in plan.robots.iter().zip(&learners) {
        let place = |node: &str| {
            join.args(plan, &format!("{}-{node}", robot.name), &user_name(&robot.name, node), &learner.locators)
        };
        // The agents link to the plant at once (not only once they learn of it from the
        // learner): the per-tick link is up before the first trial.
        let mut to_both: Vec<String> = learner.locators.clone();
        if robot.has_plant() {
            let mut plant = common(robot, "plant");
            if plan.clock == crate::actuators::Clock::Realtime {
                plant.extend(["--clock".into(), "realtime".into()]);
            }
            if let Some(a) = &robot.actuator {
                plant.extend(["--actuator".into(), a.to_string()]);
            }
            plant.extend(place("plant"));
            // The plant reports where it listens.
            let plant = NodeProcess::start_reporting(&plan.exe, format!("{} plant", robot.name), plant)?;
            to_both.extend(plant.locators.iter().cloned());
            nodes.push(plant);
        }
        if robot.planner {
            let mut planner =
                vec!["planner".into(), "--fleet".into(), plan.fleet.clone(), "--robot".into(), robot.name.clone()];
            planner.extend(place("planner"));
            nodes.push(NodeProcess::start(&plan.exe, format!("{} planner", robot.name), planner)?);
        }
        for i in 0..robot.joints {
            let mut a = common(robot, "agent");
            a.extend(["--joint".into(), i.to_string()]);
            if let Some(device) = robot.joint_actuators.get(i) {
                let clock = match plan.clock {
                    crate::actuators::Clock::Realtime => "realtime",
                    crate::actuators::Clock::Lockstep => "lockstep",
                };
                a.extend(["--actuator".into(), device.to_string(), "--clock".into(), clock.into()]);
            }
            if plan.clock == crate::actuators::Clock::Realtime {
                a.extend(["--rt-priority".into(), AGENT_RT_PRIORITY.to_string()]);
            }
            let node = format!("agent{i}");
            a.extend(join.args(plan, &format!("{}-{node}", robot.name), &user_name(&robot.name, &node), &to_both));
            nodes.push(NodeProcess::start(&plan.exe, format!("{} agent {i}", robot.name), a)?);
        }
    }
    loop {
        if stop.load(Ordering::SeqCst) {
            eprintln!("fleet: stopping every node");
            let running = learners.iter_mut().filter(|(_, s)| s.is_none());
            let (nodes, slots): (Vec<_>, Vec<_>) = running.map(|(l, s)| (l, s)).unzip();
            for (slot, st) in slots.into_iter().zip(stop_gently(nodes, STOP_GRACE)) {
                *slot = Some(st.unwrap_or_default());
            }
            break;
        }
        for (l, status) in learners.iter_mut().filter(|(_, s)| s.is_none()) {
            if let Some(exit) = l.try_wait()? {
                // Killed by a signal (not a clean exit nor an error it reported): restart it (as
                // a peer on the locator it had); it resumes from its state folder.
                if exit.code().is_none() && l.restarts < 3 {
                    eprintln!(
                        "fleet: {} killed ({exit}); restarting it (restart {}), it resumes from its state folder",
                        l.name,
                        l.restarts + 1
                    );
                    let listen = join.listen(plan, &format!("{}-learner", l.name.trim_end_matches(" learner")));
                    let had = l.locators.first().cloned().unwrap_or_else(|| listen.clone());
                    l.restart(Some((&listen, &had)))?;
                } else {
                    *status = Some(exit);
                }
            }
        }
        if learners.iter().all(|(_, s)| s.is_some()) {
            break;
        }
        let mut estopped = None;
        let mut failed = None;
        for node in nodes.iter_mut() {
            if let Some(exit) = node.try_wait()? {
                if exit.code() == Some(i32::from(crate::error::EXIT_EMERGENCY_STOP)) {
                    eprintln!(
                        "fleet: {} stopped by an emergency stop: stopping the fleet, restarting nothing",
                        node.name
                    );
                    estopped = Some(node.name.clone());
                    break;
                }
                // Its last lines may still be on their way through the forwarding thread.
                std::thread::sleep(Duration::from_millis(50));
                let permanent = exit.code() == Some(i32::from(crate::error::EXIT_SETUP));
                let quick = node.started.elapsed() < RESTART_RESET;
                if permanent || (quick && node.quick_restarts >= MAX_QUICK_RESTARTS) {
                    let why = if permanent {
                        "failed with an error a restart cannot fix".to_string()
                    } else {
                        format!(
                            "failed {} times in a row, each within {RESTART_RESET:?} of its start",
                            node.quick_restarts + 1
                        )
                    };
                    eprintln!("fleet: {} {why}: stopping the fleet", node.name);
                    failed = Some(FleetError::NodeFailed {
                        node: node.name.clone(),
                        status: exit,
                        why,
                        last_error: node.last_error(),
                    });
                    break;
                }
                // A node that ran long before it died starts its count again.
                let in_a_row = if quick { node.quick_restarts } else { 0 };
                // Failures in a row are quick ones: a run that lasted does not count.
                node.quick_restarts = if quick { in_a_row + 1 } else { 0 };
                let mut wait = restart_backoff(in_a_row);
                if let Join::Mesh { .. } = join {
                    // Over QUIC a killed node's peers notice only when its lease runs out; restart
                    // it after that, so they see it go (and drop its trial) before it is back.
                    wait = wait.max(Duration::from_millis(crate::secure::NODE_LEASE_MS + 500));
                }
                eprintln!(
                    "fleet: {} exited ({exit}); restarting it in {wait:?} (restart {}, {} in a row of at most {MAX_QUICK_RESTARTS})",
                    node.name,
                    node.restarts + 1,
                    in_a_row + 1
                );
                std::thread::sleep(wait);
                // A node that reported its locators (the plant) comes back on the one it had.
                let had = node.locators.first().cloned();
                let listen = node.args.iter().position(|a| a == "--listen").and_then(|i| node.args.get(i + 1)).cloned();
                match (listen, had) {
                    (Some(listen), Some(had)) => node.restart(Some((&listen, &had)))?,
                    _ => node.restart(None)?,
                }
            }
        }
        if let Some(name) = estopped {
            for (l, _) in learners.iter_mut() {
                l.stop();
            }
            stop_in_order(&mut nodes);
            return Err(FleetError::Invalid {
                what: "fleet".into(),
                why: format!("stopped: emergency stop on {name}"),
            });
        }
        if let Some(err) = failed {
            for (l, _) in learners.iter_mut().filter(|(_, s)| s.is_none()) {
                l.stop();
            }
            stop_in_order(&mut nodes);
            return Err(err);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    stop_in_order(&mut nodes);
    let mut stats = stats.finish(Duration::from_millis(300));
    // `fleet up`'s own session counts too (forged stats are sent to it), but is no node run.
    stats.watcher_denied = crate::acl_audit::denied().0;
    let statuses =
        learners.into_iter().zip(&plan.robots).map(|((_, s), r)| (r.name.clone(), s.unwrap_or_default())).collect();
    Ok(FleetOutcome { learners: statuses, stats, stopped_by_signal: stop.load(Ordering::SeqCst) })
}

/// The listen endpoint of an insecure fleet's learner before it has bound: loopback, any port.
pub const LOOPBACK_ANY_PORT: &str = "tcp/127.0.0.1:0";

/// Stops every agent gently, then every plant (so no agent sees its plant go on a planned stop).
pub fn stop_in_order(nodes: &mut [NodeProcess]) {
    stop_gently(nodes.iter_mut().filter(|n| !n.name.ends_with(" plant")), STOP_GRACE);
    stop_gently(nodes.iter_mut().filter(|n| n.name.ends_with(" plant")), STOP_GRACE);
}
