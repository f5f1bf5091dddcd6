//! Kinesthetic takes in MCAP (`pliant record`): the joints' states while a hand moves the robot,
//! the end effector's pose by forward kinematics, the scripted hand of a simulation, and the
//! take's annotations (segments `stiff` / `soft` for the planner's stiffness profile).
//!
//! [`TakeWriter`] writes a take row by row (one row: every joint's state at one free-running tick);
//! [`read_take`] reads one back, complete or (with `recover`) cut short by a crash.
//!
//! # The file
//!
//! MCAP with JSON messages and a JSON Schema per channel (Foxglove's convention: schema encoding
//! `jsonschema`, message encoding `json`), LZ4 chunks ended every [`CHUNK_S`] of take time, so that
//! a take interrupted by a crash leaves a file readable without its summary section up to its
//! last chunk. The file is written as `<path>.partial-<pid>` and renamed to `<path>` when the take
//! ends; a crash leaves only the `.partial` file.
//!
//! A metadata record [`TAKE_METADATA`] (`pliant_take`), written first, names the robot so that a
//! take can be planned with no other context: `robot_file` (its path when recorded),
//! `robot_toml` (the robot file's whole text), `robot_kind` (`chain` or `delta`), `geometry` (JSON:
//! a Delta robot's `[delta]` table, a chain's `links` lengths and `base_angle_rad`), `joints`,
//! `dt_s`, `fleet`, `robot`, the trimming and segmentation settings
//! (`velocity_threshold_rad_per_s`, `pause_s`, `margin_s`, `first_segment`), `pliant_version`
//! and `log_time` (the log-time convention, in words).
//!
//! # Channels
//!
//! `seq` is the plant's free-running tick, `t_s` its time (`seq * dt`), s.
//! - `pliant/take/joint/<i>` (`pliant.TakeJoint`), per joint and row: `seq`, `t_s`, `q_rad`
//!   (measured), `qd_rad_per_s` (the agent's filtered velocity), `r_rad`, `d_rad` (the command).
//! - `pliant/take/pose` (`pliant.TakePose`), per row: `seq`, `t_s`, `x_m`, `y_m`, `z_m` (the end
//!   effector by forward kinematics of the measured positions, base frame; a chain's tip in its
//!   plane, `z_m` = 0), `moving` (whether any joint's |q'| exceeds the threshold).
//! - `pliant/take/hand` (`pliant.TakeHand`), a simulated hand's samples: `seq`, `t_s`,
//!   `target_m`, `ee_m`, `force_n` (N, base frame), `force_norm_n`.
//! - `pliant/take/mark` (`pliant.TakeMark`), each mark as it came: `t_s`, `segment`.
//! - `pliant/take/segment` (`pliant.TakeSegment`), at the end: the take's segments, `t_start_s`,
//!   `t_end_s`, `segment` (see [`segments`]).
//! - `pliant/take/trim` (`pliant.TakeTrim`), at the end: `t_start_s`, `t_end_s` (the take's motion
//!   with its margins), `rows`.
//!
//! # Trimming and segments
//!
//! A row is *moving* when any joint's mean speed over the last [`MOTION_WINDOW_S`] (0.1 s),
//! `|q(t) - q(t - 0.1 s)| / 0.1 s` of the measured positions, exceeds
//! `velocity_threshold_rad_per_s` (default [`TakeSettings::default`]: 0.05 rad/s). Over that
//! window a 12-bit encoder's one-quantum flicker (1.5 mrad) reads 0.015 rad/s, where the agents'
//! filtered velocity spikes to some 0.3 rad/s, so a robot left still does not count as moving. The take is trimmed to its first moving row less
//! `margin_s` and its last moving row plus `margin_s`: rows before are never written, rows after
//! are held back while the robot is still and dropped at the end (a still stretch longer than
//! [`MAX_HELD_S`] is written as it goes, and trimmed by the reader). A *pause* is a still stretch
//! of at least `pause_s` inside the take: it ends a segment. Segments are labelled by marks when
//! the take has any (each mark sets the label from its time on; before the first, `first_segment`)
//! and otherwise alternate at each pause, starting with `first_segment`. A pause belongs to the
//! segment after it.
//!
//! # Log time
//!
//! Log (and publish) times are ns: the take's start as a Unix time plus the row's `t_s` less the
//! first row's.

use crate::ReportError;
use mcap::records::{MessageHeader, Metadata};
use pliant_msgs::HandSample;
use serde_json::{json, Value};
use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The metadata record's name.
pub const TAKE_METADATA: &str = "pliant_take";
pub const POSE_TOPIC: &str = "pliant/take/pose";
pub const HAND_TOPIC: &str = "pliant/take/hand";
pub const MARK_TOPIC: &str = "pliant/take/mark";
pub const SEGMENT_TOPIC: &str = "pliant/take/segment";
pub const TRIM_TOPIC: &str = "pliant/take/trim";
/// A chunk ends every this much take time, s.
pub const CHUNK_S: f64 = 0.5;
/// The longest still stretch held back in memory before it is written, s.
pub const MAX_HELD_S: f64 = 10.0;
/// The window of the motion test, s (see the module docs).
pub const MOTION_WINDOW_S: f64 = 0.1;

/// The motion test of the module docs, row by row.
#[derive(Debug, Clone)]
struct MotionDetector {
    threshold: f64,
    history: VecDeque<(f64, Vec<f64>)>,
}

impl MotionDetector {
    fn new(threshold: f64) -> Self {
        Self { threshold, history: VecDeque::new() }
    }

    fn moving(&mut self, t_s: f64, q: &[f64]) -> bool {
        // Keep the newest row at least a window old (the difference's far end) and the newer ones.
        while self.history.len() >= 2 && t_s - self.history[1].0 >= MOTION_WINDOW_S {
            self.history.pop_front();
        }
        let moving = match self.history.front() {
            Some((t0, q0)) if t_s > *t0 => {
                let span = (t_s - t0).max(MOTION_WINDOW_S);
                q.iter().zip(q0).any(|(a, b)| (a - b).abs() / span > self.threshold)
            }
            _ => false,
        };
        self.history.push_back((t_s, q.to_vec()));
        moving
    }
}

/// The fewest rows a take must hold (after trimming) to be planned.
pub const MIN_TAKE_ROWS: usize = 100;

/// `pliant/take/joint/<i>`.
pub fn take_joint_topic(i: usize) -> String {
    format!("pliant/take/joint/{i}")
}

/// A segment's label: how stiff the planned motion should be there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Segment {
    Stiff,
    Soft,
}

impl Segment {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Stiff => "stiff",
            Self::Soft => "soft",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "stiff" => Some(Self::Stiff),
            "soft" => Some(Self::Soft),
            _ => None,
        }
    }
    fn other(self) -> Self {
        match self {
            Self::Stiff => Self::Soft,
            Self::Soft => Self::Stiff,
        }
    }
}

/// Trimming and segmentation (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TakeSettings {
    pub velocity_threshold_rad_per_s: f64,
    pub pause_s: f64,
    pub margin_s: f64,
    pub first_segment: Segment,
}

impl Default for TakeSettings {
    fn default() -> Self {
        Self { velocity_threshold_rad_per_s: 0.05, pause_s: 0.4, margin_s: 0.2, first_segment: Segment::Soft }
    }
}

/// What names a take's robot (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct TakeMeta {
    pub robot_file: String,
    pub robot_toml: String,
    pub robot_kind: String,
    pub geometry: Value,
    pub joints: usize,
    pub dt_s: f64,
    pub fleet: String,
    pub robot: String,
    pub settings: TakeSettings,
    pub pliant_version: String,
}

const LOG_TIME_CONVENTION: &str =
    "ns: the take's start as a Unix time plus the row's t_s less the first row's t_s (t_s = seq * dt_s)";

impl TakeMeta {
    fn record(&self) -> Metadata {
        let s = &self.settings;
        let mut m = BTreeMap::new();
        for (k, v) in [
            ("robot_file", self.robot_file.clone()),
            ("robot_toml", self.robot_toml.clone()),
            ("robot_kind", self.robot_kind.clone()),
            ("geometry", self.geometry.to_string()),
            ("joints", self.joints.to_string()),
            ("dt_s", self.dt_s.to_string()),
            ("fleet", self.fleet.clone()),
            ("robot", self.robot.clone()),
            ("velocity_threshold_rad_per_s", s.velocity_threshold_rad_per_s.to_string()),
            ("pause_s", s.pause_s.to_string()),
            ("margin_s", s.margin_s.to_string()),
            ("first_segment", s.first_segment.as_str().to_string()),
            ("pliant_version", self.pliant_version.clone()),
            ("log_time", LOG_TIME_CONVENTION.to_string()),
        ] {
            m.insert(k.to_string(), v);
        }
        Metadata { name: TAKE_METADATA.into(), metadata: m }
    }

    fn from_record(path: &Path, m: &BTreeMap<String, String>) -> Result<Self, ReportError> {
        let bad = |message: String| ReportError::Take { path: path.to_path_buf(), message };
        let get = |k: &str| m.get(k).cloned().ok_or_else(|| bad(format!("its `{TAKE_METADATA}` record has no `{k}`")));
        let num = |k: &str| -> Result<f64, ReportError> {
            get(k)?.parse::<f64>().map_err(|_| bad(format!("`{k}` in its `{TAKE_METADATA}` record is not a number")))
        };
        let joints: usize =
            get("joints")?.parse().map_err(|_| bad("`joints` in its metadata is not a count".to_string()))?;
        if joints == 0 || joints > 64 {
            return Err(bad(format!("`joints` = {joints} in its metadata is not a robot's")));
        }
        let first = get("first_segment")?;
        Ok(Self {
            robot_file: get("robot_file")?,
            robot_toml: get("robot_toml")?,
            robot_kind: get("robot_kind")?,
            geometry: serde_json::from_str(&get("geometry")?)
                .map_err(|e| bad(format!("`geometry` in its metadata is not JSON: {e}")))?,
            joints,
            dt_s: num("dt_s")?,
            fleet: get("fleet")?,
            robot: get("robot")?,
            settings: TakeSettings {
                velocity_threshold_rad_per_s: num("velocity_threshold_rad_per_s")?,
                pause_s: num("pause_s")?,
                margin_s: num("margin_s")?,
                first_segment: Segment::parse(&first).ok_or_else(|| bad(format!("first_segment `{first}`")))?,
            },
            pliant_version: get("pliant_version")?,
        })
    }
}

/// One row of a take: every joint's state at free-running tick `seq`.
#[derive(Debug, Clone, PartialEq)]
pub struct TakeRow {
    pub seq: u64,
    pub t_s: f64,
    pub q_rad: Vec<f64>,
    pub qd_rad_per_s: Vec<f64>,
    pub r_rad: Vec<f64>,
    pub d_rad: Vec<f64>,
    /// A simulated hand's sample at this tick.
    pub hand: Option<HandSample>,
}

/// A stretch of a take with its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentSpan {
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub segment: Segment,
}

/// The shortest run of moving rows that counts as motion, s: a shorter one (a hand's tremor, a
/// joint settling when let go) is still time.
pub const MIN_MOTION_S: f64 = 0.15;

/// A take's trim window and segments (see the module docs).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Analysis {
    /// The first motion's start less the margin to the last motion's end plus it, s.
    pub trim: Option<(f64, f64)>,
    pub segments: Vec<SegmentSpan>,
}

/// The runs of moving rows lasting at least [`MIN_MOTION_S`], `(start, end)` in s.
fn motion_runs(timeline: &[(f64, bool)]) -> Vec<(f64, f64)> {
    let mut runs = Vec::new();
    let mut current: Option<(f64, f64)> = None;
    for &(t, moving) in timeline {
        match (moving, current.as_mut()) {
            (true, Some(run)) => run.1 = t,
            (true, None) => current = Some((t, t)),
            (false, Some(_)) => runs.extend(current.take()),
            (false, None) => {}
        }
    }
    runs.extend(current);
    runs.retain(|(a, b)| b - a >= MIN_MOTION_S);
    runs
}

/// The trim window and the segments of a take (module docs) from its rows' times and whether
/// each moves, in time order, and its marks `(t_s, label)` in time order.
pub fn analyse(timeline: &[(f64, bool)], marks: &[(f64, Segment)], settings: &TakeSettings) -> Analysis {
    let runs = motion_runs(timeline);
    let (Some(first), Some(last)) = (runs.first(), runs.last()) else { return Analysis::default() };
    let trim = (first.0 - settings.margin_s, last.1 + settings.margin_s);
    // A pause (a gap of at least pause_s between motions) belongs to the segment after it: cut
    // where the motion before it stopped.
    let mut bounds = vec![trim.0];
    bounds.extend(runs.windows(2).filter(|w| w[1].0 - w[0].1 >= settings.pause_s).map(|w| w[0].1));
    bounds.push(trim.1);
    let mut segments = Vec::new();
    let mut label = settings.first_segment;
    for w in bounds.windows(2) {
        let segment = if marks.is_empty() {
            label
        } else {
            // The label in force at the segment's middle.
            let mid = 0.5 * (w[0] + w[1]);
            marks.iter().rev().find(|(t, _)| *t <= mid).map_or(settings.first_segment, |(_, s)| *s)
        };
        segments.push(SegmentSpan { t_start_s: w[0], t_end_s: w[1], segment });
        label = label.other();
    }
    Analysis { trim: Some(trim), segments }
}

/// The end effector from the joint positions (base frame, m); `None` where it is not defined.
pub type ForwardKinematics = Box<dyn Fn(&[f64]) -> Option<[f64; 3]> + Send>;

/// What [`TakeWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct TakeSummary {
    pub path: PathBuf,
    /// Rows given to the writer, and written (after trimming).
    pub rows_seen: u64,
    pub rows_written: u64,
    /// The take's motion with margins, s (`None` when nothing moved).
    pub trim: Option<(f64, f64)>,
    pub segments: Vec<SegmentSpan>,
    pub bytes: u64,
}

struct Channels {
    joints: Vec<u16>,
    pose: u16,
    hand: u16,
    mark: u16,
    segment: u16,
    trim: u16,
}

/// Writes a take (see the module docs).
pub struct TakeWriter {
    path: PathBuf,
    partial: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: Channels,
    sequence: BTreeMap<u16, u32>,
    meta: TakeMeta,
    fk: ForwardKinematics,
    start_unix_ns: u64,
    t_origin: Option<f64>,
    /// Still rows not written yet (before the motion: only the margin's worth is kept).
    held: VecDeque<TakeRow>,
    motion: MotionDetector,
    started: bool,
    /// Written rows: time and whether moving (for the segments at the end).
    timeline: Vec<(f64, bool)>,
    first_moving: Option<f64>,
    last_moving: Option<f64>,
    marks: Vec<(f64, Segment)>,
    rows_seen: u64,
    last_chunk_t: f64,
    buf: Vec<u8>,
}

/// The run logs' schema of `properties` (every one required), closed to others, as bytes.
fn schema(title: &str, description: &str, properties: Value) -> Vec<u8> {
    let Value::Object(properties) = properties else { return Vec::new() };
    let mut schema = crate::run_log::schema(title, description, properties);
    if let Some(o) = schema.as_object_mut() {
        o.insert("additionalProperties".into(), Value::Bool(false));
    }
    serde_json::to_vec(&schema).unwrap_or_default()
}

fn num(description: &str) -> Value {
    json!({"type": "number", "description": description})
}

fn vec3(description: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3, "description": description})
}

impl std::fmt::Debug for TakeWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TakeWriter").field("partial", &self.partial).field("rows_seen", &self.rows_seen).finish()
    }
}

impl TakeWriter {
    /// Starts a take to be renamed to `path` by [`TakeWriter::finish`]: the `.partial-<pid>` file
    /// beside it, its channels and its metadata (flushed at once).
    pub fn create(path: &Path, meta: TakeMeta, fk: ForwardKinematics) -> Result<Self, ReportError> {
        let bad = |message: String| ReportError::Take { path: path.to_path_buf(), message };
        let name = path.file_name().ok_or_else(|| bad("a take needs a file name".into()))?;
        let (partial, file) = crate::run_log::create_partial(path, name)?;
        let mcap_err = |what: &'static str| {
            let partial = partial.clone();
            move |e: mcap::McapError| ReportError::Take { path: partial, message: format!("{what}: {e}") }
        };
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .chunk_size(None)
            .library(format!("pliant {} (mcap-rust {})", meta.pliant_version, mcap::VERSION));
        let mut w = mcap::Writer::with_options(BufWriter::with_capacity(1 << 16, file), options)
            .map_err(mcap_err("starting the MCAP file"))?;
        let none = BTreeMap::new();
        let joint_schema = w
            .add_schema(
                "pliant.TakeJoint",
                "jsonschema",
                &schema(
                    "pliant.TakeJoint",
                    "One joint's state at one free-running tick of a kinesthetic take.",
                    json!({
                        "seq": {"type": "integer", "description": "free-running tick"},
                        "t_s": num("seq * dt, s"),
                        "q_rad": num("measured position, rad"),
                        "qd_rad_per_s": num("the agent's filtered velocity, rad/s"),
                        "r_rad": num("motor reference commanded, rad"),
                        "d_rad": num("stiffness input commanded, rad"),
                    }),
                ),
            )
            .map_err(mcap_err("adding a schema"))?;
        let mut joints = Vec::with_capacity(meta.joints);
        for i in 0..meta.joints {
            joints.push(
                w.add_channel(joint_schema, &take_joint_topic(i), "json", &none)
                    .map_err(mcap_err("adding a channel"))?,
            );
        }
        let mut channel = |topic: &str, title: &str, description: &str, properties: Value| {
            let id = w.add_schema(title, "jsonschema", &schema(title, description, properties))?;
            w.add_channel(id, topic, "json", &none)
        };
        let pose = channel(
            POSE_TOPIC,
            "pliant.TakePose",
            "The end effector by forward kinematics of the measured positions (base frame; a chain's tip in its plane).",
            json!({
                "seq": {"type": "integer"}, "t_s": num("s"), "x_m": num("m"), "y_m": num("m"), "z_m": num("m"),
                "moving": {"type": "boolean", "description": "any joint's |q'| above the take's velocity threshold"},
            }),
        )
        .map_err(mcap_err("adding a channel"))?;
        let hand = channel(
            HAND_TOPIC,
            "pliant.TakeHand",
            "A simulated hand: where it pulls the end effector and with what force (base frame).",
            json!({
                "seq": {"type": "integer"}, "t_s": num("time since the hand grabbed, s"),
                "target_m": vec3("the hand's target, m"), "ee_m": vec3("the end effector, m"),
                "force_n": vec3("the force on the end effector, N"), "force_norm_n": num("|force_n|, N"),
            }),
        )
        .map_err(mcap_err("adding a channel"))?;
        let segment_prop = json!({"type": "string", "enum": ["stiff", "soft"]});
        let mark = channel(
            MARK_TOPIC,
            "pliant.TakeMark",
            "A mark: from t_s on, the take's segment is `segment`.",
            json!({"t_s": num("s"), "segment": segment_prop}),
        )
        .map_err(mcap_err("adding a channel"))?;
        let segment = channel(
            SEGMENT_TOPIC,
            "pliant.TakeSegment",
            "One segment of the take, for the planner's stiffness profile.",
            json!({"t_start_s": num("s"), "t_end_s": num("s"), "segment": segment_prop}),
        )
        .map_err(mcap_err("adding a channel"))?;
        let trim = channel(
            TRIM_TOPIC,
            "pliant.TakeTrim",
            "The take's motion with its margins: what the planner uses.",
            json!({"t_start_s": num("s"), "t_end_s": num("s"), "rows": {"type": "integer"}}),
        )
        .map_err(mcap_err("adding a channel"))?;
        w.write_metadata(&meta.record()).map_err(mcap_err("writing the metadata"))?;
        w.flush().map_err(mcap_err("writing the file's start"))?;
        let threshold = meta.settings.velocity_threshold_rad_per_s;
        let start_unix_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos().min(u128::from(u64::MAX / 2)) as u64);
        Ok(Self {
            path: path.to_path_buf(),
            partial,
            writer: Some(w),
            channels: Channels { joints, pose, hand, mark, segment, trim },
            sequence: BTreeMap::new(),
            meta,
            fk,
            start_unix_ns,
            t_origin: None,
            held: VecDeque::new(),
            motion: MotionDetector::new(threshold),
            started: false,
            timeline: Vec::new(),
            first_moving: None,
            last_moving: None,
            marks: Vec::new(),
            rows_seen: 0,
            last_chunk_t: f64::NEG_INFINITY,
            buf: Vec::with_capacity(256),
        })
    }

    /// The temporary file being written.
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    /// Rows given so far.
    pub fn rows_seen(&self) -> u64 {
        self.rows_seen
    }

    /// Rows written so far.
    pub fn rows_written(&self) -> u64 {
        self.timeline.len() as u64
    }

    /// Seconds of motion so far (first to last moving row).
    pub fn motion_s(&self) -> f64 {
        match (self.first_moving, self.last_moving) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    fn err(&self, message: String) -> ReportError {
        ReportError::Take { path: self.partial.clone(), message }
    }

    fn log_time(&mut self, t_s: f64) -> u64 {
        let origin = *self.t_origin.get_or_insert(t_s);
        self.start_unix_ns + ((t_s - origin).max(0.0) * 1e9).round() as u64
    }

    fn message(&mut self, channel: u16, log_time: u64, body: &Value) -> Result<(), ReportError> {
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        serde_json::to_writer(&mut buf, body).map_err(|e| self.err(format!("encoding a message: {e}")))?;
        let seq = self.sequence.entry(channel).or_insert(0);
        let header = MessageHeader { channel_id: channel, sequence: *seq, log_time, publish_time: log_time };
        *seq = seq.wrapping_add(1);
        let written = match self.writer.as_mut() {
            Some(w) => w.write_to_known_channel(&header, &buf).map_err(|e| e.to_string()),
            None => Err("the take is finished".into()),
        };
        self.buf = buf;
        written.map_err(|e| self.err(format!("writing a message: {e}")))
    }

    fn write_row(&mut self, row: &TakeRow, moving: bool) -> Result<(), ReportError> {
        let log_time = self.log_time(row.t_s);
        for i in 0..self.meta.joints {
            let body = json!({
                "seq": row.seq, "t_s": row.t_s, "q_rad": row.q_rad[i], "qd_rad_per_s": row.qd_rad_per_s[i],
                "r_rad": row.r_rad[i], "d_rad": row.d_rad[i],
            });
            self.message(self.channels.joints[i], log_time, &body)?;
        }
        let p = (self.fk)(&row.q_rad).unwrap_or([f64::NAN; 3]);
        let body = json!({"seq": row.seq, "t_s": row.t_s, "x_m": p[0], "y_m": p[1], "z_m": p[2], "moving": moving});
        self.message(self.channels.pose, log_time, &body)?;
        if let Some(h) = &row.hand {
            let norm = h.force_n.iter().map(|f| f * f).sum::<f64>().sqrt();
            let body = json!({
                "seq": h.seq, "t_s": h.t_s, "target_m": h.target_m, "ee_m": h.ee_m, "force_n": h.force_n,
                "force_norm_n": norm,
            });
            self.message(self.channels.hand, log_time, &body)?;
        }
        self.timeline.push((row.t_s, moving));
        if row.t_s - self.last_chunk_t >= CHUNK_S {
            self.last_chunk_t = row.t_s;
            if let Some(w) = self.writer.as_mut() {
                w.flush().map_err(|e| ReportError::Take {
                    path: self.partial.clone(),
                    message: format!("ending a chunk: {e}"),
                })?;
            }
        }
        Ok(())
    }

    /// One row (rows in `seq` order; every array one value per joint).
    pub fn push(&mut self, row: TakeRow) -> Result<(), ReportError> {
        let n = self.meta.joints;
        if [row.q_rad.len(), row.qd_rad_per_s.len(), row.r_rad.len(), row.d_rad.len()].iter().any(|&l| l != n) {
            return Err(self.err(format!("row {} does not hold {n} joints", row.seq)));
        }
        self.rows_seen += 1;
        let settings = self.meta.settings;
        if !self.motion.moving(row.t_s, &row.q_rad) {
            self.held.push_back(row);
            let newest = self.held.back().map_or(0.0, |r| r.t_s);
            let keep = if self.started { MAX_HELD_S } else { settings.margin_s };
            while self.held.front().is_some_and(|r| newest - r.t_s > keep) {
                if let Some(old) = self.held.pop_front() {
                    if self.started {
                        self.write_row(&old, false)?;
                    }
                }
            }
            return Ok(());
        }
        self.started = true;
        while let Some(old) = self.held.pop_front() {
            self.write_row(&old, false)?;
        }
        self.first_moving.get_or_insert(row.t_s);
        self.last_moving = Some(row.t_s);
        self.write_row(&row, true)
    }

    /// A mark at take time `t_s`: from then on the segment is `segment`.
    pub fn mark(&mut self, t_s: f64, segment: Segment) -> Result<(), ReportError> {
        self.marks.push((t_s, segment));
        let log_time = self.log_time(t_s);
        self.message(self.channels.mark, log_time, &json!({"t_s": t_s, "segment": segment.as_str()}))
    }

    /// Ends the take: the still rows after the motion's margin are dropped, the segments and the
    /// trim written, the file finished, synced and renamed to its path.
    pub fn finish(mut self) -> Result<TakeSummary, ReportError> {
        let settings = self.meta.settings;
        let trim = self.last_moving.map(|last| last + settings.margin_s);
        while let Some(row) = self.held.pop_front() {
            if self.started && trim.is_some_and(|end| row.t_s <= end) {
                self.write_row(&row, false)?;
            }
        }
        self.marks.sort_by(|a, b| a.0.total_cmp(&b.0));
        let Analysis { trim: window, segments: spans } = analyse(&self.timeline, &self.marks, &settings);
        let inside = match window {
            Some((a, b)) => self.timeline.iter().filter(|(t, _)| *t >= a && *t <= b).count(),
            None => 0,
        };
        let end_time = self.timeline.last().map_or(0.0, |(t, _)| *t);
        let log_time = self.log_time(end_time);
        for s in &spans {
            let body = json!({"t_start_s": s.t_start_s, "t_end_s": s.t_end_s, "segment": s.segment.as_str()});
            self.message(self.channels.segment, log_time, &body)?;
        }
        if let Some((a, b)) = window {
            let body = json!({"t_start_s": a, "t_end_s": b, "rows": inside});
            self.message(self.channels.trim, log_time, &body)?;
        }
        let partial = self.partial.clone();
        let mut w = self
            .writer
            .take()
            .ok_or_else(|| ReportError::Take { path: partial.clone(), message: "finished twice".into() })?;
        w.finish()
            .map_err(|e| ReportError::Take { path: partial.clone(), message: format!("writing the summary: {e}") })?;
        let file = w.into_inner().into_inner().map_err(|e| ReportError::io(&partial, e.into_error()))?;
        file.sync_all().map_err(|e| ReportError::io(&partial, e))?;
        let bytes = crate::run_log::commit_partial(&partial, &self.path)?;
        Ok(TakeSummary {
            path: self.path.clone(),
            rows_seen: self.rows_seen,
            rows_written: self.timeline.len() as u64,
            trim: window,
            segments: spans,
            bytes,
        })
    }
}

/// A take read back (see [`read_take`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Take {
    pub path: PathBuf,
    pub meta: TakeMeta,
    /// Every whole row in the file (all joints present), in `seq` order.
    pub rows: Vec<TakeRow>,
    /// The end effector per row, m (NaN where forward kinematics failed when recording).
    pub pose_m: Vec<[f64; 3]>,
    /// The take's motion with margins, s.
    pub trim: Option<(f64, f64)>,
    pub segments: Vec<SegmentSpan>,
    /// Rows that missed a joint's state or their pose (left out of `rows`).
    pub incomplete_rows: u64,
    /// Whether the file was whole (false: recovered up to its last chunk).
    pub complete: bool,
}

impl Take {
    /// The rows within the trim window (indices into `rows`).
    pub fn trimmed(&self) -> std::ops::Range<usize> {
        let Some((a, b)) = self.trim else { return 0..0 };
        let start = self.rows.partition_point(|r| r.t_s < a);
        let end = self.rows.partition_point(|r| r.t_s <= b);
        start..end
    }

    /// The segment label at take time `t_s`.
    pub fn segment_at(&self, t_s: f64) -> Option<Segment> {
        let k = self.segments.partition_point(|s| s.t_end_s < t_s);
        self.segments.get(k).or(self.segments.last()).map(|s| s.segment)
    }

    /// Peak and RMS of the hand's force over the trimmed take, N (`None` without a hand).
    pub fn hand_force_n(&self) -> Option<HandForce> {
        let forces: Vec<f64> = self.rows[self.trimmed()]
            .iter()
            .filter_map(|r| r.hand.as_ref())
            .map(|h| h.force_n.iter().map(|f| f * f).sum::<f64>().sqrt())
            .collect();
        if forces.is_empty() {
            return None;
        }
        let rms = (forces.iter().map(|f| f * f).sum::<f64>() / forces.len() as f64).sqrt();
        let mut sorted = forces.clone();
        sorted.sort_by(f64::total_cmp);
        let p95 = sorted[((sorted.len() - 1) as f64 * 0.95).round() as usize];
        Some(HandForce { samples: forces.len(), rms_n: rms, p95_n: p95, max_n: sorted[sorted.len() - 1] })
    }
}

/// The hand's force over a take.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct HandForce {
    pub samples: usize,
    pub rms_n: f64,
    pub p95_n: f64,
    pub max_n: f64,
}

fn as_f64(v: &Value, key: &str) -> Option<f64> {
    match v.get(key) {
        Some(Value::Null) => Some(f64::NAN),
        Some(x) => x.as_f64(),
        None => None,
    }
}

fn as_vec3(v: &Value, key: &str) -> Option<[f64; 3]> {
    let a = v.get(key)?.as_array()?;
    if a.len() != 3 {
        return None;
    }
    Some([a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?])
}

/// One row as read: per joint `[t, q, q', r, d]`, the pose, the hand.
type ReadRow = (Vec<Option<[f64; 5]>>, Option<[f64; 3]>, Option<HandSample>);

/// Reads a take. A file that is not MCAP, is cut short or corrupt (unless `recover`: then it is
/// read up to its last whole chunk and the segments and trim, written only at the end, are worked
/// out again from its rows), holds no `pliant_take` record, or whose messages do not match their
/// schemas, is an error naming the file and what is wrong.
pub fn read_take(path: &Path, recover: bool) -> Result<Take, ReportError> {
    let bad = |message: String| ReportError::Take { path: path.to_path_buf(), message };
    let contents = crate::read_run_log_with(path, &crate::ReadOptions { keep: None, recover_truncated: recover })
        .map_err(|e| match e {
            ReportError::RunLog { message, .. } => bad(if recover {
                message
            } else {
                format!("{message} (a take cut short by a crash is read with --recover)")
            }),
            other => other,
        })?;
    let record = contents.metadata.get(TAKE_METADATA).ok_or_else(|| {
        bad(format!("not a Pliant take: no `{TAKE_METADATA}` metadata record (a run log is not a take)"))
    })?;
    let meta = TakeMeta::from_record(path, record)?;
    let n = meta.joints;
    let mut by_seq: BTreeMap<u64, ReadRow> = BTreeMap::new();
    let joint_topics: BTreeMap<String, usize> = (0..n).map(|i| (take_joint_topic(i), i)).collect();
    let (mut marks, mut spans, mut trim) = (Vec::new(), Vec::new(), None);
    for m in &contents.messages {
        let j = &m.json;
        let malformed = || bad(format!("message {} on `{}` does not match its schema", m.sequence, m.topic));
        let seq = || j.get("seq").and_then(Value::as_u64).ok_or_else(malformed);
        if let Some(&i) = joint_topics.get(&m.topic) {
            let values = [
                as_f64(j, "t_s"),
                as_f64(j, "q_rad"),
                as_f64(j, "qd_rad_per_s"),
                as_f64(j, "r_rad"),
                as_f64(j, "d_rad"),
            ];
            let [Some(t), Some(q), Some(qd), Some(r), Some(d)] = values else { return Err(malformed()) };
            let entry = by_seq.entry(seq()?).or_insert_with(|| (vec![None; n], None, None));
            entry.0[i] = Some([t, q, qd, r, d]);
        } else if m.topic == POSE_TOPIC {
            let p = [as_f64(j, "x_m"), as_f64(j, "y_m"), as_f64(j, "z_m")];
            let [Some(x), Some(y), Some(z)] = p else { return Err(malformed()) };
            by_seq.entry(seq()?).or_insert_with(|| (vec![None; n], None, None)).1 = Some([x, y, z]);
        } else if m.topic == HAND_TOPIC {
            let sample = HandSample {
                seq: seq()?,
                t_s: as_f64(j, "t_s").ok_or_else(malformed)?,
                target_m: as_vec3(j, "target_m").ok_or_else(malformed)?,
                ee_m: as_vec3(j, "ee_m").ok_or_else(malformed)?,
                force_n: as_vec3(j, "force_n").ok_or_else(malformed)?,
            };
            let at = sample.seq;
            by_seq.entry(at).or_insert_with(|| (vec![None; n], None, None)).2 = Some(sample);
        } else if m.topic == MARK_TOPIC || m.topic == SEGMENT_TOPIC {
            let segment = j.get("segment").and_then(Value::as_str).and_then(Segment::parse).ok_or_else(malformed)?;
            if m.topic == MARK_TOPIC {
                marks.push((as_f64(j, "t_s").ok_or_else(malformed)?, segment));
            } else {
                let (a, b) =
                    (as_f64(j, "t_start_s").ok_or_else(malformed)?, as_f64(j, "t_end_s").ok_or_else(malformed)?);
                spans.push(SegmentSpan { t_start_s: a, t_end_s: b, segment });
            }
        } else if m.topic == TRIM_TOPIC {
            trim = Some((as_f64(j, "t_start_s").ok_or_else(malformed)?, as_f64(j, "t_end_s").ok_or_else(malformed)?));
        }
    }
    let mut take = Take {
        path: path.to_path_buf(),
        rows: Vec::with_capacity(by_seq.len()),
        pose_m: Vec::with_capacity(by_seq.len()),
        trim,
        segments: spans,
        incomplete_rows: 0,
        complete: contents.complete,
        meta,
    };
    for (seq, (joints, pose, hand)) in by_seq {
        let (Some(pose), true) = (pose, joints.iter().all(Option::is_some)) else {
            take.incomplete_rows += 1;
            continue;
        };
        let js: Vec<[f64; 5]> = joints.into_iter().flatten().collect();
        take.rows.push(TakeRow {
            seq,
            t_s: js[0][0],
            q_rad: js.iter().map(|v| v[1]).collect(),
            qd_rad_per_s: js.iter().map(|v| v[2]).collect(),
            r_rad: js.iter().map(|v| v[3]).collect(),
            d_rad: js.iter().map(|v| v[4]).collect(),
            hand,
        });
        take.pose_m.push(pose);
    }
    if take.trim.is_none() {
        // Cut short before its end: the same rules over the rows there are.
        let settings = take.meta.settings;
        let mut motion = MotionDetector::new(settings.velocity_threshold_rad_per_s);
        let moving: Vec<(f64, bool)> = take.rows.iter().map(|r| (r.t_s, motion.moving(r.t_s, &r.q_rad))).collect();
        marks.sort_by(|a, b| a.0.total_cmp(&b.0));
        let analysis = analyse(&moving, &marks, &settings);
        take.trim = analysis.trim;
        take.segments = analysis.segments;
    }
    Ok(take)
}

/// How many ticks a row may wait for a joint's state before it is given up (5 s at 1 kHz: an agent
/// descheduled on a loaded machine catches up within it).
pub const REORDER_WINDOW: u64 = 5000;

/// What [`RowAssembler`] saw.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct AssemblyStats {
    /// States received per joint (free-running ones, trial 0).
    pub samples_per_joint: Vec<u64>,
    /// Per joint, rows given up because its state did not come within [`REORDER_WINDOW`] ticks,
    /// or came after its row was given up.
    pub missing_per_joint: Vec<u64>,
    /// Rows emitted whole.
    pub rows: u64,
    /// Free-running ticks between the first row and the last with no row at all (no joint's
    /// state, or given up).
    pub ticks_without_row: u64,
    /// Rows still incomplete when the take stopped (the stop fell between two joints' states of
    /// one tick): cut by the stop, not lost.
    pub rows_cut_at_stop: u64,
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
}

/// Joins every joint's state of one free-running tick into a [`TakeRow`], in `seq` order; a
/// simulated hand's sample of the same tick joins it.
#[derive(Debug)]
pub struct RowAssembler {
    joints: usize,
    pending: BTreeMap<u64, (Vec<Option<pliant_msgs::State>>, Option<HandSample>)>,
    /// Rows at or below this seq are done (emitted or given up).
    done_through: Option<u64>,
    stats: AssemblyStats,
}

impl RowAssembler {
    pub fn new(joints: usize) -> Self {
        Self {
            joints,
            pending: BTreeMap::new(),
            done_through: None,
            stats: AssemblyStats {
                samples_per_joint: vec![0; joints],
                missing_per_joint: vec![0; joints],
                ..AssemblyStats::default()
            },
        }
    }

    pub fn stats(&self) -> &AssemblyStats {
        &self.stats
    }

    /// Joint `joint`'s state; returns the rows it completes, in order.
    pub fn state(&mut self, joint: usize, state: pliant_msgs::State) -> Vec<TakeRow> {
        if joint >= self.joints || state.trial != 0 {
            return Vec::new();
        }
        self.stats.samples_per_joint[joint] += 1;
        if self.done_through.is_some_and(|d| state.seq <= d) {
            self.stats.missing_per_joint[joint] += 1;
            return Vec::new();
        }
        let seq = state.seq;
        let n = self.joints;
        self.pending.entry(seq).or_insert_with(|| (vec![None; n], None)).0[joint] = Some(state);
        self.drain(false)
    }

    /// A hand sample (joins its tick's row).
    pub fn hand(&mut self, sample: HandSample) {
        if self.done_through.is_some_and(|d| sample.seq <= d) {
            return;
        }
        let n = self.joints;
        self.pending.entry(sample.seq).or_insert_with(|| (vec![None; n], None)).1 = Some(sample);
    }

    /// The rows still waiting: whole ones emitted, the others given up.
    pub fn flush(&mut self) -> Vec<TakeRow> {
        self.drain(true)
    }

    fn drain(&mut self, all: bool) -> Vec<TakeRow> {
        let mut out = Vec::new();
        let newest = self.pending.keys().next_back().copied().unwrap_or(0);
        while let Some((&seq, (states, _))) = self.pending.iter().next() {
            let whole = states.iter().all(Option::is_some);
            if !whole && !all && newest - seq <= REORDER_WINDOW {
                break;
            }
            let Some((states, hand)) = self.pending.remove(&seq) else { break };
            self.done_through = Some(seq);
            if !whole {
                // A hand sample alone (the agents had not answered yet) is no row.
                if all {
                    self.stats.rows_cut_at_stop += u64::from(states.iter().any(Option::is_some));
                } else if states.iter().any(Option::is_some) {
                    for (i, s) in states.iter().enumerate() {
                        if s.is_none() {
                            self.stats.missing_per_joint[i] += 1;
                        }
                    }
                }
                continue;
            }
            let states: Vec<pliant_msgs::State> = states.into_iter().flatten().collect();
            if let Some(last) = self.stats.last_seq {
                self.stats.ticks_without_row += seq.saturating_sub(last + 1);
            }
            self.stats.first_seq.get_or_insert(seq);
            self.stats.last_seq = Some(seq);
            self.stats.rows += 1;
            out.push(TakeRow {
                seq,
                t_s: states[0].t_s,
                q_rad: states.iter().map(|s| s.q_rad).collect(),
                qd_rad_per_s: states.iter().map(|s| s.qd_rad_per_s).collect(),
                r_rad: states.iter().map(|s| s.r_rad).collect(),
                d_rad: states.iter().map(|s| s.d_rad).collect(),
                hand,
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn timeline(spec: &[(f64, f64, bool)], dt: f64) -> Vec<(f64, bool)> {
        let mut v = Vec::new();
        for &(a, b, moving) in spec {
            let mut t = a;
            while t < b - 1e-12 {
                v.push((t, moving));
                t += dt;
            }
        }
        v
    }

    fn state(seq: u64, q: f64) -> pliant_msgs::State {
        pliant_msgs::State {
            trial: 0,
            case: String::new(),
            phase: pliant_msgs::Phase::FreeRun,
            seq,
            t_s: seq as f64 * 1e-3,
            q_rad: q,
            qd_rad_per_s: 0.0,
            r_rad: q,
            d_rad: 0.0,
            e_rad: 0.0,
            e_rate_rad_per_s: 0.0,
        }
    }

    #[test]
    fn rows_are_joined_in_order_and_a_missing_state_is_given_up_and_counted() {
        let mut a = RowAssembler::new(2);
        assert!(a.state(0, state(1, 0.1)).is_empty());
        assert!(a.state(0, state(2, 0.2)).is_empty());
        // Joint 1's state of tick 2 comes first: tick 1 still waits for it.
        assert!(a.state(1, state(2, 0.2)).is_empty());
        let rows = a.state(1, state(1, 0.1));
        assert_eq!(rows.iter().map(|r| r.seq).collect::<Vec<_>>(), vec![1, 2]);
        // Tick 3 never gets joint 1's: given up once the window has passed.
        a.state(0, state(3, 0.3));
        for seq in 4..=(4 + REORDER_WINDOW) {
            a.state(0, state(seq, 0.0));
            a.state(1, state(seq, 0.0));
        }
        let s = a.stats().clone();
        assert_eq!(s.missing_per_joint, vec![0, 1]);
        assert_eq!(s.ticks_without_row, 1);
        // A late state of a given-up row is counted, not used.
        a.state(1, state(3, 0.3));
        assert_eq!(a.stats().missing_per_joint, vec![0, 2]);
        assert_eq!(a.flush().len(), 0);
    }

    #[test]
    fn pauses_cut_segments_that_alternate_blips_do_not_count_and_marks_override() {
        let s = TakeSettings::default();
        let tl = timeline(
            &[
                (0.0, 0.5, false),
                (0.5, 1.5, true),
                (1.5, 1.7, false),
                (1.7, 2.0, true),
                (2.0, 2.4, false),
                // A 50 ms blip inside the pause is no motion.
                (2.4, 2.45, true),
                (2.45, 3.0, false),
                (3.0, 4.0, true),
                (4.0, 6.0, false),
            ],
            0.01,
        );
        let a = analyse(&tl, &[], &s);
        let (t0, t1) = a.trim.unwrap();
        assert!((t0 - 0.3).abs() < 1e-9 && (t1 - 4.19).abs() < 1e-9, "{a:?}");
        // The short still stretch (0.2 s) is no pause; the 1 s one is.
        assert_eq!(a.segments.len(), 2, "{a:?}");
        assert_eq!((a.segments[0].segment, a.segments[1].segment), (Segment::Soft, Segment::Stiff));
        assert!((a.segments[0].t_end_s - 1.99).abs() < 1e-9, "{a:?}");
        let marked = analyse(&tl, &[(0.0, Segment::Stiff), (2.5, Segment::Soft)], &s);
        assert_eq!((marked.segments[0].segment, marked.segments[1].segment), (Segment::Stiff, Segment::Soft));
        assert_eq!(analyse(&timeline(&[(0.0, 1.0, false)], 0.01), &[], &s), Analysis::default());
    }
}
