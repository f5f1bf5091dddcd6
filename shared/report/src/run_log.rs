//! Run logs in MCAP (`pliant run --log FILE.mcap`): every trial's per-tick joint state, reference,
//! feedforward, feedback and contact force, so that a user can scrub through iteration 1 against
//! iteration 100 in Foxglove (or read the file with the `mcap` packages for Rust and Python).
//!
//! [`RunLog`] writes the file; [`Logging`] is a [`TrialExecutor`] that runs each trial on an
//! inner executor and hands the trace, with the trial's plan, to the log; [`read_run_log`] reads a
//! log back (tests, and the check of a corrupt or truncated file).
//!
//! # The file
//!
//! MCAP, written with the `mcap` crate: JSON messages with a JSON Schema (draft 2020-12) per
//! channel, Foxglove's convention (schema encoding `jsonschema`, message encoding `json`), in
//! uncompressed chunks (LZ4-compressed with [`RunLog::create_with`], `pliant run --log-lz4`). **Each trial is one chunk**, written out (and flushed) when the trial
//! has been logged, so a run that crashes leaves a file readable, without its summary section, up
//! to its last whole trial.
//!
//! The log is written to `<path>.partial-<pid>` in the folder of `path` and renamed to `path` by
//! [`RunLog::finish`] once the summary section is written and the file synced: a crash leaves
//! only the `.partial` file (read it with [`read_run_log_with`] and
//! [`ReadOptions::recover_truncated`]), never a file under the final name that looks whole.
//!
//! A metadata record named `pliant` holds `config` (the config file's absolute path), `experiment` (its
//! name), `robot_kind` (`chain` or `delta`), `joints`, `dt_s`, `pliant_version` and `log_time`
//! (the log-time convention, in words).
//!
//! # Log time
//!
//! Message log times (and publish times, equal to them) are on a monotonic *run clock*, in ns:
//! trial n (counting every trial written, learning and identification alike, from 0) starts at
//! the sum over the earlier trials of `len * dt + 1 s`, i.e. at `n * (len * dt + 1 s)` when every
//! trial has the same length `len`, and tick `j` of a trial is logged at its start plus
//! `j * dt`. Iterations thus follow each other in Foxglove, one second apart. The `t_s` field
//! inside a message is the trial-relative time `j * dt`, s.
//!
//! # Channels
//!
//! All numbers are JSON numbers; `case` is the case's name (a case's identification trials carry
//! it too), `kind` is `learning` or `identification`, `trial` the 1-based trial number within the
//! case and kind (so (case, kind, trial) names one trial of the run), `seq` the 0-based tick index
//! `j`.
//!
//! - `pliant/joint/<i>` (schema `pliant.JointTick`), one channel per joint `i` (0-based), one
//!   message per tick: `case`, `kind`, `trial`, `seq`, `t_s` (s), `qhat_rad` (the reference
//!   trajectory, rad), `q_rad` (measured position, rad), `q_true_rad` (the simulator's true
//!   position, rad; `null` when the executor does not report it), `qd_rad_per_s` (measured
//!   velocity, rad/s), `r_rad` (the motor reference applied to the actuator, after the
//!   deflection limiter, rad), `r_ff_rad` (its feedforward part, rad), `feedback_rad`
//!   (`r_rad - r_ff_rad`, rad), `d_rad` (the stiffness input, rad).
//! - `pliant/contact` (schema `pliant.ContactTick`), only when a trial's trace has obstacle forces
//!   (a Delta robot's scene), one message per tick: `case`, `kind`, `trial`, `seq`, `t_s` (s),
//!   `force_n` (per obstacle of the scene, in the config's order, the largest contact force over
//!   the control period `[t_j, t_j+1)`, N).
//! - `pliant/trial` (schema `pliant.Trial`), one message per trial, logged at the trial's start:
//!   `case`, `kind`, `trial`, `len` (ticks), `dt_s` (s), `e_rad` (E of eq. (26) on the measured
//!   positions against `qhat`, rad: [`pliant_control::metrics`]; for identification trials the
//!   reference is the hold pose), `e_per_joint_rad` (E_i per joint, rad), `rms_feedback_rad` (RMS
//!   over the joints of `r - r_ff`, rad), `clamped_ticks` (ticks on which the deflection limiter
//!   changed a command).
//!
//! Within a trial the file holds the `pliant/trial` message, then tick by tick every joint's
//! message and the contact message, so log times never decrease in file order.
//!
//! # Writing off the run's thread
//!
//! [`RunLog::record`] copies the trace and the plan's fields and sends them over a bounded
//! channel (4 trials) to a writer thread, which serialises, compresses and writes; the run blocks
//! only when the writer is 4 trials behind. [`RunLog::finish`] joins the thread and reports its
//! errors; a write error also surfaces at the next [`RunLog::record`].
//!
//! The in-process simulator is much faster than the log: Experiment 1's 100 trials of 2000 ticks
//! run in about 0.12-0.16 s, while the writer serialises about 2000 JSON messages per trial. The
//! ignored test `overhead_of_a_100_trial_exp1_run_log` in `tests/it/run_log.rs` measures it; the
//! issue's target (a run log adds under 20% to the run's time) is not met on a 2-core machine
//! (see the note of the change that added this module for the figures).

use crate::ReportError;
use mcap::records::{MessageHeader, Metadata, Record};
use pliant_control::metrics;
use pliant_experiment::{Experiment, TrialError, TrialExecutor, TrialKind, TrialPlan, TrialTrace};
use serde::Serialize;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread::JoinHandle;

/// Topic of joint `i`'s channel.
pub fn joint_topic(i: usize) -> String {
    format!("pliant/joint/{i}")
}
/// Topic of the contact channel.
pub const CONTACT_TOPIC: &str = "pliant/contact";
/// Topic of the per-trial channel.
pub const TRIAL_TOPIC: &str = "pliant/trial";
/// Name of the metadata record.
pub const METADATA_NAME: &str = "pliant";
/// Trials the writer thread may lag behind the run before [`RunLog::record`] blocks.
const QUEUE_TRIALS: usize = 4;
/// Gap between two trials on the run clock, ns.
const TRIAL_GAP_NS: u64 = 1_000_000_000;

const LOG_TIME_CONVENTION: &str = "run clock in ns: trial n (every trial written, from 0) starts at the sum over the \
     earlier trials of len*dt + 1 s; tick j at the trial's start + j*dt; t_s in a message is trial-relative";

/// What the `pliant` metadata record of a run log says about the run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLogMeta {
    /// The config file's path, absolute (so that `pliant replay` finds it from any folder).
    pub config: PathBuf,
    /// The experiment's name.
    pub experiment: String,
    /// `chain` or `delta`.
    pub robot_kind: String,
    pub joints: usize,
    /// Control period, s.
    pub dt_s: f64,
    pub pliant_version: String,
}

impl RunLogMeta {
    /// The metadata of a run of `e`.
    pub fn of(e: &Experiment) -> Self {
        let robot_kind = match e.robot {
            pliant_sim::RobotParams::Chain(_) => "chain",
            pliant_sim::RobotParams::Delta(_) => "delta",
        };
        Self {
            // Absolute as the run saw it: a log replayed from another folder still names the
            // config (kept as given when the working folder cannot be read).
            config: std::path::absolute(&e.source).unwrap_or_else(|_| e.source.clone()),
            experiment: e.name.clone(),
            robot_kind: robot_kind.into(),
            joints: e.dof(),
            dt_s: e.grid.dt_s,
            pliant_version: env!("CARGO_PKG_VERSION").into(),
        }
    }

    fn record(&self) -> Metadata {
        let mut m = BTreeMap::new();
        m.insert("config".into(), self.config.display().to_string());
        m.insert("experiment".into(), self.experiment.clone());
        m.insert("robot_kind".into(), self.robot_kind.clone());
        m.insert("joints".into(), self.joints.to_string());
        m.insert("dt_s".into(), self.dt_s.to_string());
        m.insert("pliant_version".into(), self.pliant_version.clone());
        m.insert("log_time".into(), LOG_TIME_CONVENTION.into());
        Metadata { name: METADATA_NAME.into(), metadata: m }
    }
}

/// What [`RunLog::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunLogSummary {
    /// The final file.
    pub path: PathBuf,
    pub trials: usize,
    /// Messages over all channels.
    pub messages: u64,
    /// The file's size.
    pub bytes: u64,
}

/// One trial as the writer thread gets it.
struct Entry {
    case: String,
    kind: TrialKind,
    trial: usize,
    dt_s: f64,
    qhat: Vec<Vec<f64>>,
    d: Vec<Vec<f64>>,
    trace: TrialTrace,
}

/// Counts of what the writer thread wrote.
struct Written {
    trials: usize,
    messages: u64,
}

/// An MCAP run log being written (see the module docs). Dropped without [`RunLog::finish`], it
/// still completes the `.partial` file (which keeps its temporary name).
#[derive(Debug)]
pub struct RunLog {
    path: PathBuf,
    partial: PathBuf,
    tx: Option<SyncSender<Entry>>,
    worker: Option<JoinHandle<Result<Written, ReportError>>>,
    /// Set once the writer thread has failed and its error was reported.
    failed: bool,
}

fn mcap_err(path: &Path, what: &str, err: mcap::McapError) -> ReportError {
    ReportError::RunLog { path: path.to_path_buf(), message: format!("{what}: {err}") }
}

/// Creates `<name>.partial-<pid>` in the folder of `path` (the folder too, if needed): where a
/// run log or a take is written until it is whole.
pub(crate) fn create_partial(path: &Path, name: &std::ffi::OsStr) -> Result<(PathBuf, File), ReportError> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| ReportError::io(dir, e))?;
    let mut partial_name = name.to_os_string();
    partial_name.push(format!(".partial-{}", std::process::id()));
    let partial = dir.join(partial_name);
    let file = File::create(&partial).map_err(|e| ReportError::io(&partial, e))?;
    Ok((partial, file))
}

/// Renames a whole (and synced) `partial` file to `path`, makes the rename durable where the
/// platform can sync a folder, and returns the file's size.
pub(crate) fn commit_partial(partial: &Path, path: &Path) -> Result<u64, ReportError> {
    std::fs::rename(partial, path).map_err(|e| ReportError::io(path, e))?;
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(std::fs::metadata(path).map_err(|e| ReportError::io(path, e))?.len())
}

impl RunLog {
    /// Starts a run log to be renamed to `path` on [`RunLog::finish`]: creates the folder of
    /// `path` if needed, the `.partial-<pid>` file beside it, the channels and the metadata
    /// record, and the writer thread. Chunks are not compressed (see [`RunLog::create_with`]).
    pub fn create(path: &Path, meta: RunLogMeta) -> Result<RunLog, ReportError> {
        Self::create_with(path, meta, false)
    }

    /// [`RunLog::create`], with LZ4 chunk compression (`compress`: about 2.2 times smaller on
    /// Experiment 1, but compressing costs more than simulating it: +109 % on a 100-trial run
    /// against +14 % uncompressed, the default) or without.
    pub fn create_with(path: &Path, meta: RunLogMeta, compress: bool) -> Result<RunLog, ReportError> {
        let Some(name) = path.file_name() else {
            return Err(ReportError::InvalidPath { path: path.into(), reason: "a run log needs a file name" });
        };
        let (partial, file) = create_partial(path, name)?;
        let sink = Sink::new(BufWriter::with_capacity(1 << 16, file), &partial, &meta, compress)?;
        let (tx, rx) = sync_channel(QUEUE_TRIALS);
        let worker = std::thread::Builder::new()
            .name("pliant-run-log".into())
            .spawn(move || sink.run(rx))
            .map_err(|e| ReportError::io(&partial, e))?;
        Ok(RunLog { path: path.to_path_buf(), partial, tx: Some(tx), worker: Some(worker), failed: false })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The temporary file being written.
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    /// Queues one trial for the writer thread (blocks while the writer is [`QUEUE_TRIALS`] trials
    /// behind). An error is the writer thread's: the log cannot go on.
    pub fn record(&mut self, plan: &TrialPlan<'_>, trace: &TrialTrace) -> Result<(), ReportError> {
        let entry = Entry {
            case: plan.case.to_string(),
            kind: plan.kind,
            trial: plan.trial,
            dt_s: plan.dt_s,
            qhat: plan.references.iter().map(|r| r.value.clone()).collect(),
            d: plan.stiffness.to_vec(),
            trace: trace.clone(),
        };
        let sent = match &self.tx {
            Some(tx) if !self.failed => tx.send(entry).is_ok(),
            _ => false,
        };
        if sent {
            return Ok(());
        }
        // The writer thread stopped: report why (once), then refuse.
        self.tx = None;
        self.failed = true;
        match self.join() {
            Err(err) => Err(err),
            Ok(_) => Err(ReportError::RunLog {
                path: self.partial.clone(),
                message: "the run log's writer has stopped after an earlier error".into(),
            }),
        }
    }

    fn join(&mut self) -> Result<Written, ReportError> {
        let Some(worker) = self.worker.take() else {
            return Err(ReportError::RunLog {
                path: self.partial.clone(),
                message: "the run log's writer has stopped after an earlier error".into(),
            });
        };
        worker.join().unwrap_or_else(|_| {
            Err(ReportError::RunLog {
                path: self.partial.clone(),
                message: "the run log's writer thread panicked".into(),
            })
        })
    }

    /// Waits for the writer thread to write every queued trial and the summary section, syncs
    /// the file and renames it to its final path.
    pub fn finish(mut self) -> Result<RunLogSummary, ReportError> {
        self.tx = None;
        let written = self.join()?;
        let bytes = commit_partial(&self.partial, &self.path)?;
        Ok(RunLogSummary { path: self.path.clone(), trials: written.trials, messages: written.messages, bytes })
    }
}

impl Drop for RunLog {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }
}

/// The writer thread's state.
struct Sink {
    writer: mcap::Writer<BufWriter<File>>,
    /// A second handle on the file, to sync its data after each trial.
    durable: File,
    partial: PathBuf,
    joint_channels: Vec<u16>,
    trial_channel: u16,
    contact_schema: u16,
    contact_channel: Option<u16>,
    /// Next MCAP sequence number, by channel id.
    sequence: BTreeMap<u16, u32>,
    /// Run-clock start of the next trial, ns.
    next_start_ns: u64,
    buf: Vec<u8>,
    written: Written,
}

/// Starts writing `file`'s dirty pages back to the disk without waiting: on Linux
/// `posix_fadvise(POSIX_FADV_DONTNEED)` starts the writeback of the dirty range (and drops the
/// clean pages, which the log never reads again); elsewhere nothing (the final sync does it all).
/// Advisory: the sync before the rename is what makes the file durable.
fn start_writeback(file: &File) {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        let _ = nix::fcntl::posix_fadvise(file.as_raw_fd(), 0, 0, nix::fcntl::PosixFadviseAdvice::POSIX_FADV_DONTNEED);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = file;
}

/// Appends `key` (a JSON fragment such as `,"q_rad":`) and `value` as JSON (non-finite floats
/// as `null`).
fn field(buf: &mut Vec<u8>, key: &[u8], value: &impl Serialize) {
    buf.extend_from_slice(key);
    // Numbers, and slices of them, always serialise into a Vec.
    let _ = serde_json::to_writer(&mut *buf, value);
}

#[derive(Serialize)]
struct TrialMessage<'a> {
    case: &'a str,
    kind: &'a str,
    trial: usize,
    len: usize,
    dt_s: f64,
    e_rad: f64,
    e_per_joint_rad: &'a [f64],
    rms_feedback_rad: f64,
    clamped_ticks: u64,
}

fn kind_name(kind: TrialKind) -> &'static str {
    match kind {
        TrialKind::Learning => "learning",
        TrialKind::Identification => "identification",
    }
}

fn common_properties() -> serde_json::Map<String, Value> {
    let mut p = serde_json::Map::new();
    p.insert(
        "case".into(),
        json!({"type": "string", "description": "the case's name (its identification trials carry it too)"}),
    );
    p.insert(
        "kind".into(),
        json!({"type": "string", "enum": ["learning", "identification"], "description": "what the trial is for"}),
    );
    p.insert(
        "trial".into(),
        json!({"type": "integer", "minimum": 1, "description": "1-based trial number within the case and kind"}),
    );
    p
}

fn tick_properties() -> serde_json::Map<String, Value> {
    let mut p = common_properties();
    p.insert(
        "seq".into(),
        json!({"type": "integer", "minimum": 0, "description": "0-based tick index j in the trial"}),
    );
    p.insert("t_s".into(), json!({"type": "number", "description": "trial-relative time j*dt, s"}));
    p
}

/// A JSON Schema (draft 2020-12) of an object with `properties`, every one required: what each
/// MCAP channel of Pliant's (run logs and takes) carries.
pub(crate) fn schema(title: &str, description: &str, properties: serde_json::Map<String, Value>) -> Value {
    let required: Vec<&String> = properties.keys().collect();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

/// The JSON Schema of the `pliant/joint/<i>` channels.
pub fn joint_schema() -> Value {
    let mut p = tick_properties();
    let num = |d: &str| json!({"type": "number", "description": d});
    p.insert("qhat_rad".into(), num("reference trajectory qhat_i(t_j), rad"));
    p.insert("q_rad".into(), num("measured joint position, rad"));
    p.insert(
        "q_true_rad".into(),
        json!({"type": ["number", "null"], "description": "the simulator's true joint position, rad (null when not reported)"}),
    );
    p.insert("qd_rad_per_s".into(), num("measured joint velocity, rad/s"));
    p.insert("r_rad".into(), num("motor reference applied to the actuator (after the deflection limiter), rad"));
    p.insert("r_ff_rad".into(), num("feedforward part of the motor reference, rad"));
    p.insert("feedback_rad".into(), num("feedback part of the motor reference, r_rad - r_ff_rad, rad"));
    p.insert("d_rad".into(), num("stiffness input d_i(t_j), rad"));
    schema("pliant.JointTick", "One control tick of one joint", p)
}

/// The JSON Schema of the `pliant/contact` channel.
pub fn contact_schema() -> Value {
    let mut p = tick_properties();
    p.insert(
        "force_n".into(),
        json!({"type": "array", "items": {"type": "number"},
               "description": "per obstacle (config order), the largest contact force over the control period [t_j, t_j+1), N"}),
    );
    schema("pliant.ContactTick", "Contact forces with the robot's obstacles during one control tick", p)
}

/// The JSON Schema of the `pliant/trial` channel.
pub fn trial_schema() -> Value {
    let mut p = common_properties();
    p.insert("len".into(), json!({"type": "integer", "minimum": 0, "description": "ticks in the trial"}));
    p.insert("dt_s".into(), json!({"type": "number", "description": "control period, s"}));
    p.insert(
        "e_rad".into(),
        json!({"type": "number", "description": "E of eq. (26): mean |qhat - q| over ticks and joints, rad"}),
    );
    p.insert(
        "e_per_joint_rad".into(),
        json!({"type": "array", "items": {"type": "number"}, "description": "E_i per joint: mean |qhat_i - q_i|, rad"}),
    );
    p.insert(
        "rms_feedback_rad".into(),
        json!({"type": "number", "description": "RMS over ticks and joints of the feedback r - r_ff, rad"}),
    );
    p.insert(
        "clamped_ticks".into(),
        json!({"type": "integer", "minimum": 0, "description": "ticks on which the deflection limiter changed a command"}),
    );
    schema("pliant.Trial", "One trial's summary", p)
}

impl Sink {
    fn new(file: BufWriter<File>, partial: &Path, meta: &RunLogMeta, compress: bool) -> Result<Self, ReportError> {
        let err = |what: &str| {
            let what = what.to_string();
            move |e| mcap_err(partial, &what, e)
        };
        // No size-triggered chunks: `write_trial` ends one chunk per trial.
        let options = mcap::WriteOptions::new()
            .compression(compress.then_some(mcap::Compression::Lz4))
            .chunk_size(None)
            .library(format!("pliant {} (mcap-rust {})", meta.pliant_version, mcap::VERSION));
        let mut writer = mcap::Writer::with_options(file, options).map_err(err("starting the MCAP file"))?;
        let none = BTreeMap::new();
        let schema_bytes = |v: Value| serde_json::to_vec(&v).unwrap_or_default();
        let joint_schema = writer
            .add_schema("pliant.JointTick", "jsonschema", &schema_bytes(joint_schema()))
            .map_err(err("adding a schema"))?;
        let trial_schema = writer
            .add_schema("pliant.Trial", "jsonschema", &schema_bytes(trial_schema()))
            .map_err(err("adding a schema"))?;
        let contact_schema = writer
            .add_schema("pliant.ContactTick", "jsonschema", &schema_bytes(contact_schema()))
            .map_err(err("adding a schema"))?;
        let mut joint_channels = Vec::with_capacity(meta.joints);
        for i in 0..meta.joints {
            joint_channels.push(
                writer.add_channel(joint_schema, &joint_topic(i), "json", &none).map_err(err("adding a channel"))?,
            );
        }
        let trial_channel =
            writer.add_channel(trial_schema, TRIAL_TOPIC, "json", &none).map_err(err("adding a channel"))?;
        writer.write_metadata(&meta.record()).map_err(err("writing the metadata"))?;
        writer.flush().map_err(err("writing the file's start"))?;
        let durable = std::fs::OpenOptions::new().write(true).open(partial).map_err(|e| ReportError::io(partial, e))?;
        Ok(Self {
            writer,
            durable,
            partial: partial.to_path_buf(),
            joint_channels,
            trial_channel,
            contact_schema,
            contact_channel: None,
            sequence: BTreeMap::new(),
            next_start_ns: 0,
            buf: Vec::with_capacity(512),
            written: Written { trials: 0, messages: 0 },
        })
    }

    fn run(mut self, rx: Receiver<Entry>) -> Result<Written, ReportError> {
        for entry in rx {
            self.write_trial(&entry)?;
        }
        self.writer.finish().map_err(|e| mcap_err(&self.partial, "writing the summary section", e))?;
        let file = self.writer.into_inner();
        let file = file.into_inner().map_err(|e| ReportError::io(&self.partial, e.into_error()))?;
        file.sync_all().map_err(|e| ReportError::io(&self.partial, e))?;
        Ok(self.written)
    }

    fn message(&mut self, channel: u16, log_time: u64, body: &impl Serialize) -> Result<(), ReportError> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let encoded = serde_json::to_writer(&mut buf, body).map_err(|e| ReportError::RunLog {
            path: self.partial.clone(),
            message: format!("encoding a message: {e}"),
        });
        let written = encoded.and_then(|()| self.raw_message(channel, log_time, &buf));
        self.buf = buf;
        written
    }

    fn raw_message(&mut self, channel: u16, log_time: u64, data: &[u8]) -> Result<(), ReportError> {
        let seq = self.sequence.entry(channel).or_insert(0);
        let header = MessageHeader { channel_id: channel, sequence: *seq, log_time, publish_time: log_time };
        *seq = seq.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_err(&self.partial, "writing a message", e))?;
        self.written.messages += 1;
        Ok(())
    }

    fn write_trial(&mut self, entry: &Entry) -> Result<(), ReportError> {
        let trace = &entry.trace;
        let kind = kind_name(entry.kind);
        let case = entry.case.as_str();
        let len = trace.logs.first().map_or(0, |l| l.len());
        let n = trace.logs.len();
        let dt_ns = (entry.dt_s * 1e9).round().max(0.0) as u64;
        let start = self.next_start_ns;
        let empty = Vec::new();
        let qhat = |i: usize| entry.qhat.get(i).unwrap_or(&empty);
        let e_per_joint: Vec<f64> = (0..n).map(|i| metrics::joint_error(qhat(i), &trace.logs[i].q)).collect();
        let rms: Vec<f64> = (0..n)
            .map(|i| metrics::rms_feedback(&trace.logs[i].r, trace.feedforward.get(i).unwrap_or(&empty)))
            .collect();
        let summary = TrialMessage {
            case,
            kind,
            trial: entry.trial,
            len,
            dt_s: entry.dt_s,
            e_rad: metrics::total_error(&e_per_joint),
            e_per_joint_rad: &e_per_joint,
            rms_feedback_rad: metrics::rms_over_joints(&rms),
            clamped_ticks: trace.clamped_ticks,
        };
        self.message(self.trial_channel, start, &summary)?;

        let contact =
            if trace.obstacle_force_n.iter().any(|f| !f.is_empty()) { Some(self.contact_channel()?) } else { None };
        let mut force = vec![0.0; trace.obstacle_force_n.len()];
        let at = |v: Option<&Vec<f64>>, j: usize| v.and_then(|v| v.get(j)).copied();
        // The fields every tick message of the trial starts with, serialised once (messages are
        // written field by field: the hot path of the log).
        let mut prefix = Vec::with_capacity(64);
        field(&mut prefix, b"{\"case\":", &case);
        field(&mut prefix, b",\"kind\":", &kind);
        field(&mut prefix, b",\"trial\":", &entry.trial);
        let mut buf = std::mem::take(&mut self.buf);
        for j in 0..len {
            let log_time = start + j as u64 * dt_ns;
            let t_s = j as f64 * entry.dt_s;
            buf.clear();
            buf.extend_from_slice(&prefix);
            field(&mut buf, b",\"seq\":", &j);
            field(&mut buf, b",\"t_s\":", &t_s);
            let common = buf.len();
            for i in 0..n.min(self.joint_channels.len()) {
                let l = &trace.logs[i];
                let r = l.r.get(j).copied().unwrap_or(f64::NAN);
                let r_ff = at(trace.feedforward.get(i), j).unwrap_or(f64::NAN);
                buf.truncate(common);
                field(&mut buf, b",\"qhat_rad\":", &at(entry.qhat.get(i), j).unwrap_or(f64::NAN));
                field(&mut buf, b",\"q_rad\":", &l.q.get(j).copied().unwrap_or(f64::NAN));
                field(&mut buf, b",\"q_true_rad\":", &at(trace.q_true.get(i), j));
                field(&mut buf, b",\"qd_rad_per_s\":", &l.qd.get(j).copied().unwrap_or(f64::NAN));
                field(&mut buf, b",\"r_rad\":", &r);
                field(&mut buf, b",\"r_ff_rad\":", &r_ff);
                field(&mut buf, b",\"feedback_rad\":", &(r - r_ff));
                field(&mut buf, b",\"d_rad\":", &at(entry.d.get(i), j).unwrap_or(f64::NAN));
                buf.push(b'}');
                self.raw_message(self.joint_channels[i], log_time, &buf)?;
            }
            if let Some(channel) = contact {
                for (f, per_obstacle) in force.iter_mut().zip(&trace.obstacle_force_n) {
                    *f = per_obstacle.get(j).copied().unwrap_or(0.0);
                }
                buf.truncate(common);
                field(&mut buf, b",\"force_n\":", &force);
                buf.push(b'}');
                self.raw_message(channel, log_time, &buf)?;
            }
        }
        self.buf = buf;
        // One chunk per trial: a crash loses at most the trial being written.
        self.writer.flush().map_err(|e| mcap_err(&self.partial, "writing a trial's chunk", e))?;
        // Written back to the disk trial by trial while the run goes on (asynchronously: the
        // kernel starts the writeback and this thread does not wait), so the sync before the
        // rename has little left to do: one sync of a whole 100-trial log at the end cost as much
        // as a third of the run.
        start_writeback(&self.durable);
        self.next_start_ns = start + len as u64 * dt_ns + TRIAL_GAP_NS;
        self.written.trials += 1;
        Ok(())
    }

    fn contact_channel(&mut self) -> Result<u16, ReportError> {
        if let Some(c) = self.contact_channel {
            return Ok(c);
        }
        let c = self
            .writer
            .add_channel(self.contact_schema, CONTACT_TOPIC, "json", &BTreeMap::new())
            .map_err(|e| mcap_err(&self.partial, "adding a channel", e))?;
        self.contact_channel = Some(c);
        Ok(c)
    }
}

/// Runs each trial on `inner` and writes it to a [`RunLog`] (see the module docs). Replayed trials
/// of an inner [`crate::Persisting`] are logged too, so a resumed run's log is whole.
#[derive(Debug)]
pub struct Logging<E> {
    inner: E,
    log: RunLog,
}

impl<E: TrialExecutor> Logging<E> {
    pub fn new(inner: E, log: RunLog) -> Self {
        Self { inner, log }
    }

    pub fn inner(&self) -> &E {
        &self.inner
    }

    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.inner
    }

    /// The run log being written.
    pub fn log(&self) -> &RunLog {
        &self.log
    }

    /// Finishes the log ([`RunLog::finish`]) and hands back the inner executor.
    pub fn finish(self) -> (E, Result<RunLogSummary, ReportError>) {
        (self.inner, self.log.finish())
    }
}

impl<E: TrialExecutor> TrialExecutor for Logging<E> {
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
        let trace = self.inner.run(plan)?;
        self.log
            .record(plan, &trace)
            .map_err(|source| TrialError::Persist { trial: plan.trial, source: Box::new(source) })?;
        Ok(trace)
    }
}

/// Which messages a read keeps: `(topic, index within the channel)` to yes or no.
pub type KeepFilter<'a> = dyn Fn(&str, u64) -> bool + 'a;

/// How [`read_run_log_with`] reads.
#[derive(Clone, Copy, Default)]
pub struct ReadOptions<'a> {
    /// Which messages to keep decoded in [`RunLogContents::messages`], by topic and index within
    /// the channel (0-based); `None` keeps all. Every message is decoded and checked either way.
    pub keep: Option<&'a KeepFilter<'a>>,
    /// Read without the summary section: a file cut short (a crashed run's `.partial`) is read up
    /// to its last complete chunk (whole trials: one chunk per trial), and
    /// [`RunLogContents::complete`] says whether the file was whole. Chunk CRCs are not checked
    /// in this mode. Without it, a file that is not a complete MCAP file (or fails a chunk CRC) is
    /// an error.
    pub recover_truncated: bool,
}

/// A channel of a run log.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedChannel {
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    /// The schema, parsed (`null` if it is not JSON).
    pub schema: Value,
    /// Messages read.
    pub count: u64,
}

/// A message of a run log.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedMessage {
    pub topic: String,
    pub sequence: u32,
    pub log_time_ns: u64,
    pub json: Value,
}

/// What [`read_run_log`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLogContents {
    pub path: PathBuf,
    /// Metadata records by name (the `pliant` record: see the module docs).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// By topic.
    pub channels: BTreeMap<String, LoggedChannel>,
    /// The kept messages, in file order.
    pub messages: Vec<LoggedMessage>,
    /// Whether the file was read to its end (always with [`ReadOptions::recover_truncated`]
    /// off).
    pub complete: bool,
    /// Why reading stopped early, for a file read with [`ReadOptions::recover_truncated`].
    pub stopped: Option<String>,
}

/// Reads a complete run log, keeping every message (see [`read_run_log_with`]).
pub fn read_run_log(path: &Path) -> Result<RunLogContents, ReportError> {
    read_run_log_with(path, &ReadOptions::default())
}

impl std::fmt::Debug for ReadOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReadOptions")
            .field("keep", &self.keep.map(|_| "a filter"))
            .field("recover_truncated", &self.recover_truncated)
            .finish()
    }
}

/// One trial as a run log recorded it, per joint and tick (`pliant/joint/<i>`'s fields).
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedTrial {
    pub case: String,
    pub trial: usize,
    pub dt_s: f64,
    /// Per joint and tick, rad.
    pub qhat_rad: Vec<Vec<f64>>,
    pub q_rad: Vec<Vec<f64>>,
    /// `None` where the log has no true positions.
    pub q_true_rad: Vec<Vec<Option<f64>>>,
    /// The motor references applied to the actuator (after the deflection limiter), rad.
    pub r_rad: Vec<Vec<f64>>,
    pub d_rad: Vec<Vec<f64>>,
}

/// Reads learning trial `trial` of case `case` (the first case logged if `None`) from a complete
/// run log: the `pliant/trial` messages locate it, then its tick messages on every joint channel
/// are read. Errors name the file and what is missing.
pub fn read_recorded_trial(path: &Path, case: Option<&str>, trial: usize) -> Result<RecordedTrial, ReportError> {
    let bad = |message: String| ReportError::RunLog { path: path.to_path_buf(), message };
    let only_trials = |topic: &str, _| topic == TRIAL_TOPIC;
    let index = read_run_log_with(path, &ReadOptions { keep: Some(&only_trials), recover_truncated: false })?;
    let joints = index.channels.keys().filter(|t| t.starts_with("pliant/joint/")).count();
    // Tick messages of trial n sit at [first, first + len) on every joint channel.
    let mut first = 0u64;
    let mut found = None;
    let mut first_case = None;
    for m in &index.messages {
        let (c, kind) = (m.json["case"].as_str().unwrap_or(""), m.json["kind"].as_str().unwrap_or(""));
        let (k, len) = (m.json["trial"].as_u64().unwrap_or(0), m.json["len"].as_u64().unwrap_or(0));
        if kind == "learning" && first_case.is_none() {
            first_case = Some(c.to_string());
        }
        let wanted = case.map_or(first_case.as_deref() == Some(c), |w| w == c);
        if kind == "learning" && wanted && k == trial as u64 {
            found = Some((c.to_string(), first, len, m.json["dt_s"].as_f64().unwrap_or(f64::NAN)));
            break;
        }
        first = first.saturating_add(len);
    }
    let Some((case, start, len, dt_s)) = found else {
        return Err(bad(format!(
            "no learning trial {trial} of case `{}` in the log",
            case.map(str::to_owned).or(first_case).unwrap_or_default()
        )));
    };
    // `len` comes from the file: never trust it to size an allocation (the joint channels' counts
    // bound what can be read).
    let end = start.saturating_add(len);
    let in_trial = |topic: &str, i: u64| topic.starts_with("pliant/joint/") && (start..end).contains(&i);
    let ticks = read_run_log_with(path, &ReadOptions { keep: Some(&in_trial), recover_truncated: false })?;
    let available = ticks.channels.get(&joint_topic(0)).map_or(0, |c| c.count.saturating_sub(start));
    if len > available {
        return Err(bad(format!(
            "trial {trial} claims {len} ticks; the joint channels hold {available} from its start"
        )));
    }
    let n = len as usize;
    let mut out = RecordedTrial {
        case,
        trial,
        dt_s,
        qhat_rad: vec![Vec::with_capacity(n); joints],
        q_rad: vec![Vec::with_capacity(n); joints],
        q_true_rad: vec![Vec::with_capacity(n); joints],
        r_rad: vec![Vec::with_capacity(n); joints],
        d_rad: vec![Vec::with_capacity(n); joints],
    };
    for m in &ticks.messages {
        let Some(i) = m.topic.strip_prefix("pliant/joint/").and_then(|i| i.parse::<usize>().ok()) else { continue };
        if i >= joints {
            return Err(bad(format!("channel `{}` beyond the {joints} joint channels", m.topic)));
        }
        let num = |key: &str| {
            m.json[key]
                .as_f64()
                .ok_or_else(|| bad(format!("message {} on `{}` has no number `{key}`", m.sequence, m.topic)))
        };
        out.qhat_rad[i].push(num("qhat_rad")?);
        out.q_rad[i].push(num("q_rad")?);
        out.q_true_rad[i].push(m.json["q_true_rad"].as_f64());
        out.r_rad[i].push(num("r_rad")?);
        out.d_rad[i].push(num("d_rad")?);
    }
    if let Some(i) = (0..joints).find(|&i| out.r_rad[i].len() != n) {
        return Err(bad(format!("trial {trial}: joint {i} has {} of its {n} ticks", out.r_rad[i].len())));
    }
    Ok(out)
}

/// The records of an MCAP file, chunks decompressed, with every record length bounded by the
/// file's size (a damaged length field is an error, never an allocation: the mcap crate's own
/// chunk readers set no bound). `recover`: no end magic needed, and a chunk's CRC checked before
/// any of its records is yielded; otherwise chunk CRCs checked as they are read.
fn mcap_records(bytes: &[u8], recover: bool) -> impl Iterator<Item = mcap::McapResult<Record<'static>>> + '_ {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let options = LinearReaderOptions::default().with_record_length_limit(bytes.len());
    let options = if recover {
        options.with_skip_end_magic(true).with_prevalidate_chunk_crcs(true)
    } else {
        options.with_validate_chunk_crcs(true)
    };
    let mut reader = LinearReader::new_with_options(options);
    let mut rest = bytes;
    std::iter::from_fn(move || {
        while let Some(event) = reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let len = need.min(rest.len());
                    reader.insert(len).copy_from_slice(&rest[..len]);
                    reader.notify_read(len);
                    rest = &rest[len..];
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(Record::into_owned))
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    })
}

/// The most a chunk may declare it holds uncompressed: 256 times its compressed size plus 1 MiB,
/// and 1 GiB at most. A damaged chunk header can declare exabytes, which the mcap reader would
/// try to allocate (and abort the process).
fn max_chunk_bytes(compressed: usize) -> u64 {
    (256 * compressed as u64 + (1 << 20)).min(1 << 30)
}

/// Checks every chunk header's declared size ([`max_chunk_bytes`]) before anything is
/// decompressed; records it cannot scan are left to the reader, which reports them.
fn check_chunk_sizes(bytes: &[u8]) -> Result<(), String> {
    let Ok(scan) = mcap::read::LinearReader::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()) else {
        return Ok(());
    };
    for (k, record) in scan.enumerate() {
        match record {
            Ok(Record::Chunk { header, data }) if header.uncompressed_size > max_chunk_bytes(data.len()) => {
                return Err(format!(
                    "damaged: record {k}, a chunk of {} compressed bytes, declares {} bytes uncompressed",
                    data.len(),
                    header.uncompressed_size
                ));
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(())
}

/// Reads a run log with the `mcap` crate's reader: its metadata, channels with their schemas,
/// message counts and the decoded JSON of the messages `options.keep` selects. Every message
/// must be a JSON object on a known channel. A file that is not MCAP, is truncated or corrupt (a
/// bad chunk CRC, counts that disagree with its summary) is an error naming the file, unless
/// `options.recover_truncated` allows a file cut short.
pub fn read_run_log_with(path: &Path, options: &ReadOptions<'_>) -> Result<RunLogContents, ReportError> {
    let bytes = std::fs::read(path).map_err(|e| ReportError::io(path, e))?;
    let bad = |message: String| ReportError::RunLog { path: path.to_path_buf(), message };
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(bad("not an MCAP file (no MCAP magic at its start)".into()));
    }
    check_chunk_sizes(&bytes).map_err(bad)?;
    let summary = if options.recover_truncated {
        None
    } else {
        match mcap::Summary::read(&bytes) {
            Ok(Some(s)) => Some(s),
            Ok(None) => return Err(bad("the MCAP file has no summary section".into())),
            Err(e) => return Err(bad(format!("not a complete MCAP file (truncated or corrupt): {e}"))),
        }
    };
    // A complete file is read with chunk CRCs checked; one cut short with each chunk validated
    // whole before any of its records is used, so that reading stops at the last complete chunk.
    let records = mcap_records(&bytes, options.recover_truncated);
    let mut contents = RunLogContents {
        path: path.to_path_buf(),
        metadata: BTreeMap::new(),
        channels: BTreeMap::new(),
        messages: Vec::new(),
        complete: false,
        stopped: None,
    };
    let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut counts_by_id: BTreeMap<u16, u64> = BTreeMap::new();
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) if options.recover_truncated => {
                contents.stopped = Some(format!("the file ends early or is damaged: {e}"));
                break;
            }
            Err(e) => return Err(bad(format!("not a complete MCAP file (truncated or corrupt): {e}"))),
        };
        match record {
            Record::Schema { header, data } => {
                schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
            }
            Record::Channel(c) => {
                if contents.channels.contains_key(&c.topic) {
                    continue;
                }
                let (name, encoding, data) = match c.schema_id {
                    0 => (String::new(), String::new(), Vec::new()),
                    id => schemas
                        .get(&id)
                        .cloned()
                        .ok_or_else(|| bad(format!("channel `{}` names unknown schema {id}", c.topic)))?,
                };
                contents.channels.insert(
                    c.topic.clone(),
                    LoggedChannel {
                        topic: c.topic.clone(),
                        message_encoding: c.message_encoding,
                        schema_name: name,
                        schema_encoding: encoding,
                        schema: serde_json::from_slice(&data).unwrap_or(Value::Null),
                        count: 0,
                    },
                );
                topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                let topic = topics.get(&header.channel_id).ok_or_else(|| {
                    bad(format!("message {} is on unknown channel {}", header.sequence, header.channel_id))
                })?;
                let json: Value = serde_json::from_slice(&data)
                    .map_err(|e| bad(format!("message {} on `{topic}` is not JSON: {e}", header.sequence)))?;
                if !json.is_object() {
                    return Err(bad(format!("message {} on `{topic}` is not a JSON object", header.sequence)));
                }
                let channel = contents.channels.get_mut(topic).ok_or_else(|| bad(format!("no channel `{topic}`")))?;
                let index = channel.count;
                channel.count += 1;
                *counts_by_id.entry(header.channel_id).or_insert(0) += 1;
                let kept = match options.keep {
                    None => true,
                    Some(keep) => keep(topic, index),
                };
                if kept {
                    contents.messages.push(LoggedMessage {
                        topic: topic.clone(),
                        sequence: header.sequence,
                        log_time_ns: header.log_time,
                        json,
                    });
                }
            }
            Record::Metadata(m) => {
                contents.metadata.insert(m.name, m.metadata);
            }
            Record::DataEnd(_) => {
                contents.complete = true;
                break;
            }
            _ => {}
        }
    }
    if !contents.complete && contents.stopped.is_none() {
        if !options.recover_truncated {
            return Err(bad("not a complete MCAP file (truncated or corrupt): no data end record".into()));
        }
        contents.stopped = Some("the file ends without a data end record".into());
    }
    if let Some(stats) = summary.as_ref().and_then(|s| s.stats.as_ref()) {
        for (id, expected) in &stats.channel_message_counts {
            let got = counts_by_id.get(id).copied().unwrap_or(0);
            if got != *expected {
                return Err(bad(format!("channel {id} has {got} messages but the summary counts {expected}")));
            }
        }
    }
    Ok(contents)
}
