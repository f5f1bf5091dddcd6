//! The payloads. Units are in the field names; `trial` is 1-based; `seq` counts control ticks
//! from 0 within a trial. Trial 0 is the plant's free run between trials (a real-time plant
//! node with `--free-run`): its `sensor`, `motor` and `state` messages carry `trial` 0 and `seq`
//! counting the free run's ticks from 0.
//!
//! A trial is named by (`case`, `phase`, `trial`): trial numbers restart at 1 for each case and
//! phase (a case's identification trials and its learning trials are numbered apart). Every
//! payload of a trial (announcement, tables and their acknowledgements, states, logs) carries the
//! three, and a node uses a table or a log only for the trial it names.
//!
//! Integers on the wire are within 2^53 - 1 (exact in every JSON reader); 64-bit values
//! (checksums, noise episodes) travel as decimal strings.

use crate::{checksum, Message};
use serde::{Deserialize, Serialize};

/// Which part of a run a trial belongs to (`"identification"`, `"learning"`, `"impact"`,
/// `"free_run"` on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// An open-loop identification trial of a case's model (hold, then a step of one joint).
    Identification,
    /// A learning trial of a case (iteration `trial` of the learning law).
    Learning,
    /// A trial of the impact experiment (today run in the learner's own simulator, never on the
    /// fleet).
    Impact,
    /// The plant's free run between trials (`trial` 0).
    FreeRun,
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Identification => "identification",
            Self::Learning => "learning",
            Self::Impact => "impact",
            Self::FreeRun => "free_run",
        })
    }
}

/// A `u64` as a decimal string on the wire (64-bit values are not exact in every JSON reader).
mod u64_string {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &u64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&v.to_string())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        let text = String::deserialize(d)?;
        if text.is_empty() || text.len() > 20 || !text.bytes().all(|b| b.is_ascii_digit()) {
            return Err(serde::de::Error::custom(format!("`{text}` is not a decimal 64-bit integer")));
        }
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Learner -> plant and agents, on `.../trial`: trial `trial` starts now (lockstep: when the plant
/// has the announcement it resets the robot to `q0_rad` at rest and publishes sensor `seq` 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialStart {
    pub trial: u64,
    /// The case the trial belongs to (its name in the config).
    pub case: String,
    pub phase: Phase,
    /// Control ticks in the trial.
    pub len: u64,
    pub dt_s: f64,
    /// Start pose, one per joint, rad.
    pub q0_rad: Vec<f64>,
    /// Sensor-noise episode (see `Encoder::reseed`); a decimal string on the wire.
    #[serde(with = "u64_string")]
    pub episode: u64,
    /// Which attempt of the trial: the learner numbers its attempts, and a re-run after an
    /// incomplete attempt has a new number, which readiness, the go and the logs echo, so that a
    /// late message of a failed attempt never counts for the next. Optional: absent means 0, and
    /// a log with 0 (an older sender) counts for any attempt.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub attempt: u64,
}
impl Message for TrialStart {
    const KIND: &'static str = "trial";
}

/// The longest trial a node accepts, s of control time (an hour).
pub const MAX_TRIAL_S: f64 = 3600.0;

impl TrialStart {
    /// Checks an announcement against the receiving node's own robot and period before anything
    /// is sized from it: `q0_rad` holds `dof` finite angles, `dt_s` is the node's period `dt_s`
    /// (to 1e-9 relative), and `len` is 1 to [`MAX_TRIAL_S`]` / dt_s` ticks. A node rejects and
    /// counts an announcement that fails, like a malformed payload.
    pub fn check_for(&self, dof: usize, dt_s: f64) -> Result<(), String> {
        if self.q0_rad.len() != dof {
            return Err(format!("trial {}: {} start angles for a {dof}-joint robot", self.trial, self.q0_rad.len()));
        }
        if let Some(q) = self.q0_rad.iter().find(|q| !q.is_finite()) {
            return Err(format!("trial {}: start angle {q} is not finite", self.trial));
        }
        if !(self.dt_s.is_finite() && (self.dt_s - dt_s).abs() <= 1e-9 * dt_s) {
            return Err(format!("trial {}: dt_s = {} but this node's period is {dt_s} s", self.trial, self.dt_s));
        }
        let max_len = (MAX_TRIAL_S / dt_s).ceil() as u64;
        if self.len == 0 || self.len > max_len {
            return Err(format!(
                "trial {}: len = {} ticks, outside 1 to {max_len} ({MAX_TRIAL_S} s at {dt_s} s)",
                self.trial, self.len
            ));
        }
        Ok(())
    }

    /// Whether a payload naming (`case`, `phase`, `trial`) belongs to this trial.
    pub fn names(&self, case: &str, phase: Phase, trial: u64) -> bool {
        self.trial == trial && self.phase == phase && self.case == case
    }
}

/// Learner -> agent `i`, on `.../joint/<i>/ff`: everything joint `i` needs for trial `trial`:
/// its feedforward table `r_ff`, online gains (18), reference and stiffness input, per sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table {
    /// The trial the table is for: an agent runs a trial only on its own table.
    pub trial: u64,
    pub case: String,
    pub phase: Phase,
    pub len: u64,
    pub dt_s: f64,
    pub r_ff_rad: Vec<f64>,
    /// `K_pon` (rad/rad) and `K_don` (rad·s/rad).
    pub kp_on: Vec<f64>,
    pub kd_on: Vec<f64>,
    pub qhat_rad: Vec<f64>,
    pub qhat_rate_rad_per_s: Vec<f64>,
    pub d_rad: Vec<f64>,
    /// [`checksum`] over the six arrays in the order above; a decimal string on the wire.
    #[serde(with = "u64_string")]
    pub checksum: u64,
}

impl Table {
    /// The table for trial `start`, its checksum computed.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        start: &TrialStart,
        r_ff_rad: Vec<f64>,
        kp_on: Vec<f64>,
        kd_on: Vec<f64>,
        qhat_rad: Vec<f64>,
        qhat_rate_rad_per_s: Vec<f64>,
        d_rad: Vec<f64>,
    ) -> Self {
        let sum = checksum(&[&r_ff_rad, &kp_on, &kd_on, &qhat_rad, &qhat_rate_rad_per_s, &d_rad]);
        Self {
            trial: start.trial,
            case: start.case.clone(),
            phase: start.phase,
            len: r_ff_rad.len() as u64,
            dt_s: start.dt_s,
            r_ff_rad,
            kp_on,
            kd_on,
            qhat_rad,
            qhat_rate_rad_per_s,
            d_rad,
            checksum: sum,
        }
    }

    /// Checks a table against the receiving agent's period `dt_s` before it is kept or
    /// acknowledged: the same period (to 1e-9 relative) and 1 to [`MAX_TRIAL_S`]` / dt_s` samples.
    pub fn check_for(&self, dt_s: f64) -> Result<(), String> {
        if !(self.dt_s.is_finite() && (self.dt_s - dt_s).abs() <= 1e-9 * dt_s) {
            return Err(format!(
                "table for trial {}: dt_s = {} but this node's period is {dt_s} s",
                self.trial, self.dt_s
            ));
        }
        let max_len = (MAX_TRIAL_S / dt_s).ceil() as u64;
        if self.len == 0 || self.len > max_len {
            return Err(format!("table for trial {}: len = {}, outside 1 to {max_len}", self.trial, self.len));
        }
        Ok(())
    }

    /// Whether the table is the one of trial `start` (case, phase, number and length).
    pub fn is_for(&self, start: &TrialStart) -> bool {
        start.names(&self.case, self.phase, self.trial) && self.len == start.len
    }
}

/// A nullable field that must still be present: serde fills a missing `Option` field with `None`
/// unless its deserializer is named, and the protocol rejects missing fields (`null` is the way
/// to say "none").
fn required<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Deserialize<'de>,
{
    Option::<T>::deserialize(deserializer)
}

fn check_lengths(len: u64, arrays: &[(&str, usize)]) -> Result<(), String> {
    for (name, n) in arrays {
        if *n as u64 != len {
            return Err(format!("{name} has {n} values, len is {len}"));
        }
    }
    Ok(())
}

impl Message for Table {
    const KIND: &'static str = "ff";
    fn check(&self) -> Result<(), String> {
        check_lengths(
            self.len,
            &[
                ("r_ff_rad", self.r_ff_rad.len()),
                ("kp_on", self.kp_on.len()),
                ("kd_on", self.kd_on.len()),
                ("qhat_rad", self.qhat_rad.len()),
                ("qhat_rate_rad_per_s", self.qhat_rate_rad_per_s.len()),
                ("d_rad", self.d_rad.len()),
            ],
        )?;
        let sum = checksum(&[
            &self.r_ff_rad,
            &self.kp_on,
            &self.kd_on,
            &self.qhat_rad,
            &self.qhat_rate_rad_per_s,
            &self.d_rad,
        ]);
        if sum != self.checksum {
            return Err(format!("checksum {} does not match the data ({sum})", self.checksum));
        }
        Ok(())
    }
}

/// Agent `i` -> learner, on `.../joint/<i>/ack`: the table for `trial` arrived intact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableAck {
    pub trial: u64,
    pub case: String,
    pub phase: Phase,
    pub len: u64,
    #[serde(with = "u64_string")]
    pub checksum: u64,
}
impl Message for TableAck {
    const KIND: &'static str = "ff_ack";
}

/// Agent `i` -> learner, on `.../joint/<i>/ready`: an agent that drives its own device (`pliant
/// agent --actuator qbmove:...`) has brought its joint to the start pose of this trial and waits
/// for [`TrialGo`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointReady {
    pub trial: u64,
    pub case: String,
    pub phase: Phase,
    pub len: u64,
    /// The attempt of the announcement (see [`TrialStart::attempt`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub attempt: u64,
}
impl Message for JointReady {
    const KIND: &'static str = "joint_ready";
}

/// Learner -> agents, on `.../trial/go`: every agent driving its own device is ready; start the
/// trial's first tick on receipt (agents of a plant node ignore it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialGo {
    pub trial: u64,
    pub case: String,
    pub phase: Phase,
    pub len: u64,
    /// The attempt of the announcement (see [`TrialStart::attempt`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub attempt: u64,
}
impl Message for TrialGo {
    const KIND: &'static str = "trial_go";
}

impl TrialStart {
    /// The readiness of this trial, as an agent reports it.
    pub fn ready(&self) -> JointReady {
        JointReady {
            trial: self.trial,
            case: self.case.clone(),
            phase: self.phase,
            len: self.len,
            attempt: self.attempt,
        }
    }

    /// The go of this trial, as the learner sends it.
    pub fn go(&self) -> TrialGo {
        TrialGo { trial: self.trial, case: self.case.clone(), phase: self.phase, len: self.len, attempt: self.attempt }
    }
}

/// Plant -> agent `i`, on `.../joint/<i>/sensor`: the encoder reading at tick `seq`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    pub trial: u64,
    pub seq: u64,
    pub t_s: f64,
    pub q_rad: f64,
    /// True when the joint's device did not answer this tick and `q_rad` repeats the previous
    /// reading (a device bus). Optional: absent means false.
    #[serde(default, skip_serializing_if = "is_false")]
    pub stale: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}
impl Message for Sensor {
    const KIND: &'static str = "sensor";
}

/// Agent `i` -> plant, on `.../joint/<i>/motor`: the command for tick `seq` (held until the next).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motor {
    pub trial: u64,
    pub seq: u64,
    pub r_rad: f64,
    pub d_rad: f64,
}
impl Message for Motor {
    const KIND: &'static str = "motor";
}

/// Agent `i` -> anyone, on `.../joint/<i>/state`: the joint's state at tick `seq`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct State {
    pub trial: u64,
    pub case: String,
    pub phase: Phase,
    pub seq: u64,
    pub t_s: f64,
    pub q_rad: f64,
    pub qd_rad_per_s: f64,
    pub r_rad: f64,
    pub d_rad: f64,
    /// `qhat - q`, `qhat' - q'`.
    pub e_rad: f64,
    pub e_rate_rad_per_s: f64,
}
impl Message for State {
    const KIND: &'static str = "state";
}

/// The most states a [`StateBatch`] (or samples a [`HandBatch`]) holds.
pub const MAX_BATCH: usize = 1000;

/// Ticks per [`StateBatch`] and [`HandBatch`].
pub const STATE_BATCH: usize = 20;

/// Agent `i` -> anyone, on `.../joint/<i>/states`: its last states, oldest first, published every
/// [`STATE_BATCH`] ticks (and at a trial's end) while anyone subscribes: what a recorder takes,
/// at a twentieth of the messages of `.../state`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateBatch {
    pub states: Vec<State>,
}
impl Message for StateBatch {
    const KIND: &'static str = "state_batch";
    fn check(&self) -> Result<(), String> {
        if self.states.is_empty() || self.states.len() > MAX_BATCH {
            return Err(format!("{} states: a batch holds 1 to {MAX_BATCH}", self.states.len()));
        }
        Ok(())
    }
}

/// Agent `i` -> learner, on `.../joint/<i>/log`: the whole trial, once, at its end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLog {
    pub trial: u64,
    pub case: String,
    pub phase: Phase,
    pub len: u64,
    /// Checksum of the table the trial ran on; a decimal string on the wire.
    #[serde(with = "u64_string")]
    pub table_checksum: u64,
    pub q_rad: Vec<f64>,
    pub qd_rad_per_s: Vec<f64>,
    pub r_rad: Vec<f64>,
    pub r_ff_rad: Vec<f64>,
    /// The attempt it ran in ([`TrialStart::attempt`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub attempt: u64,
}
impl Message for JointLog {
    const KIND: &'static str = "log";
    fn check(&self) -> Result<(), String> {
        check_lengths(
            self.len,
            &[
                ("q_rad", self.q_rad.len()),
                ("qd_rad_per_s", self.qd_rad_per_s.len()),
                ("r_rad", self.r_rad.len()),
                ("r_ff_rad", self.r_ff_rad.len()),
            ],
        )
    }
}

/// A plant blow-up, as the simulator reports it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Blowup {
    pub t_s: f64,
    pub joint: u64,
    pub q_rad: f64,
    pub qd_rad_per_s: f64,
}

/// Plant -> learner, on `.../plant/log`: the trial as the hardware saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantLog {
    pub trial: u64,
    pub case: String,
    pub phase: Phase,
    pub len: u64,
    /// True positions per joint and tick, rad (a simulator's privilege).
    pub q_true_rad: Vec<Vec<f64>>,
    /// The motor references that reached the actuators (after the deflection limiter), rad.
    pub r_applied_rad: Vec<Vec<f64>>,
    /// Per obstacle and tick, the largest contact force over the tick's period, N (a simulator's
    /// privilege; empty without obstacles or on hardware).
    pub contact_force_n: Vec<Vec<f64>>,
    /// Ticks on which the limiter changed a command.
    pub clamped_ticks: u64,
    /// Commands that arrived too late and were replaced by the previous one (real-time clock).
    pub late_commands: u64,
    /// Ticks that started more than one period late (real-time clock).
    pub deadline_misses: u64,
    /// Lateness of the tick starts against the wall clock, µs: p50, p99, max (real-time clock).
    pub tick_lateness_us: [f64; 3],
    /// Period between successive tick starts, µs: p50, p99, max (both clocks; in lockstep, the
    /// wall time of one simulated tick).
    pub tick_period_us: [f64; 3],
    #[serde(deserialize_with = "required")]
    pub blowup: Option<Blowup>,
    /// Per joint, readings that repeated the previous one because the joint's device did not
    /// answer (a device bus). Optional: absent or empty means none; the learner does not learn
    /// from a trial with any.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stale_readings: Vec<u64>,
    /// The attempt it ran in ([`TrialStart::attempt`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub attempt: u64,
}
impl Message for PlantLog {
    const KIND: &'static str = "plant_log";
    fn check(&self) -> Result<(), String> {
        if self.q_true_rad.len() != self.r_applied_rad.len() {
            return Err("q_true_rad and r_applied_rad differ in joints".into());
        }
        if self.blowup.is_none() {
            for (i, (q, r)) in self.q_true_rad.iter().zip(&self.r_applied_rad).enumerate() {
                check_lengths(
                    self.len,
                    &[(&format!("q_true_rad[{i}]"), q.len()), (&format!("r_applied_rad[{i}]"), r.len())],
                )?;
            }
            for (o, f) in self.contact_force_n.iter().enumerate() {
                check_lengths(self.len, &[(&format!("contact_force_n[{o}]"), f.len())])?;
            }
        }
        Ok(())
    }
}

/// Learner -> anyone, on `.../learner/status`: progress after each trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerStatus {
    pub case: String,
    /// The last completed learning trial of the case.
    pub trial: u64,
    /// E(k) of the case so far, k = 1..=trial, rad (`null` for a trial that diverged): the
    /// paper's (26), `E(k) = sum_i integral_0^tf |qhat_i - q_i^k| dt / (N t_f)`, computed as the
    /// mean of `|qhat_i[j] - q_i[j]|` over every sample j of the trial and every joint i, with
    /// `q` the measured (encoder) positions of the joints' logs.
    pub e_rad: Vec<Option<f64>>,
    /// Where the case is: learning, done (its threshold or trial budget reached) or failed
    /// (it stopped as diverged).
    pub state: LearnerState,
    /// Where the whole run is: learning (cases remain), done (every case finished and the outputs
    /// are written) or failed (the learner stopped on an error; no outputs).
    pub run: LearnerState,
    /// Trials refused so far in the run (their integrity figures were past the bounds of the
    /// config's `[admission]`; each was run again). Absent when none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub refused: u64,
    /// How the case started from the robot's feedforward model, when it did (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<WarmStartStatus>,
}
impl Message for LearnerStatus {
    const KIND: &'static str = "status";
    fn check(&self) -> Result<(), String> {
        match &self.warm_start {
            Some(w) => w.check(),
            None => Ok(()),
        }
    }
}

/// A warm-started case in a [`LearnerStatus`]: how far the task lies from the feedforward model's
/// training and what that made of the first tables, and the joints restarted cold after trial 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WarmStartStatus {
    /// The task's extrapolation figure (the largest over the joints; 1 is as typical as a training
    /// sample), `null` for a model without statistics to score it by.
    pub extrapolation: Option<f64>,
    /// The model's weight in the first tables, in [0, 1] (1: the model's tables, 0: the cold
    /// start).
    pub weight: f64,
    /// Joints (0-based) restarted from the cold start at trial 2: their start explained trial 1's
    /// spring torque worse than the cold model.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub restarted_cold: Vec<u32>,
}

impl WarmStartStatus {
    fn check(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.weight) {
            return Err(format!("warm_start.weight {} must lie in [0, 1]", self.weight));
        }
        if let Some(x) = self.extrapolation {
            if !(x.is_finite() && x >= 0.0) {
                return Err(format!("warm_start.extrapolation {x} must be a finite number >= 0"));
            }
        }
        Ok(())
    }
}

/// Any node -> anyone, on its `.../stats` key ([`crate::Keys::joint_stats`] and the like): the
/// node's counters since it started, published once a second and once more when it stops.
/// Counters only grow; a restarted node starts again from 0 (`started_unix_ms` tells runs apart).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeStats {
    /// The node's name in its fleet, e.g. `arm.agent1` (its user name in an authenticated fleet).
    pub node: String,
    /// When the node started, ms since the Unix epoch.
    pub started_unix_ms: u64,
    /// Payloads the node received and refused: malformed, of another version, or out of bounds
    /// for its config.
    pub rejected: u64,
    /// Messages the node's zenoh access control refused from another node (attempts to publish,
    /// declare or query what the sender may not); 0 in an insecure fleet.
    pub denied: u64,
    /// zenoh peers the node was linked to directly when it published: its own robot's nodes and
    /// the tools watching (0 from a node that does not say). A node of a fleet's robot linked to
    /// more peers than its robot has nodes, plus the tools, is linked to other robots' nodes.
    #[serde(default)]
    pub peers: u32,
}
impl Message for NodeStats {
    const KIND: &'static str = "stats";
}

/// Where a learner is with a case (`"learning"`, `"done"`, `"failed"` on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LearnerState {
    /// Trials of the case are running.
    Learning,
    /// The case stopped at its threshold or its trial budget.
    Done,
    /// The case stopped as diverged.
    Failed,
}

impl std::fmt::Display for LearnerState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Learning => "learning",
            Self::Done => "done",
            Self::Failed => "failed",
        })
    }
}

/// Anyone -> planner, as the payload of a query on `.../planner/plan`: plan this demonstration
/// of a Delta robot (`pliant_planner::plan_demonstration`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// The demonstration's sample times, s, strictly increasing.
    pub t_s: Vec<f64>,
    /// The platform centre at each sample, m (the Delta's base frame, z up).
    pub p_m: Vec<[f64; 3]>,
    /// Per sample, `"stiff"` or `"soft"` (the annotations the stiffness profile follows), or
    /// empty for none.
    pub segment: Vec<String>,
    /// The Delta geometry: a robot file's `[delta]` table as a JSON object (every field of
    /// `pliant_model::delta::DeltaGeometry`, no others).
    pub geometry: serde_json::Value,
    /// The planner settings (`pliant_planner::PlanSettings` as JSON: `trajectory`, `stiffness`,
    /// `stiffness_rule`; absent fields take their defaults, unknown ones are rejected).
    pub settings: serde_json::Value,
}
impl Message for PlanRequest {
    const KIND: &'static str = "plan_request";
    fn check(&self) -> Result<(), String> {
        check_lengths(self.t_s.len() as u64, &[("p_m", self.p_m.len())])?;
        if !self.segment.is_empty() {
            check_lengths(self.t_s.len() as u64, &[("segment", self.segment.len())])?;
        }
        if !self.geometry.is_object() || !self.settings.is_object() {
            return Err("geometry and settings must be JSON objects".into());
        }
        Ok(())
    }
}

/// Planner -> the querier, the reply to a [`PlanRequest`]: joint references at the control rate
/// (sample `j` at `t0_s + j dt_s`), their derivatives, the stiffness inputs and the planned
/// platform path. A demonstration the planner cannot plan gets an error reply instead (zenoh's
/// `reply_err`, payload: the error's text).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanReply {
    pub len: u64,
    pub t0_s: f64,
    pub dt_s: f64,
    /// Per joint and sample: `qhat` (rad), `qhat'` (rad/s), `qhat''` (rad/s²), `d` (rad).
    pub q_rad: Vec<Vec<f64>>,
    pub qd_rad_per_s: Vec<Vec<f64>>,
    pub qdd_rad_per_s2: Vec<Vec<f64>>,
    pub d_rad: Vec<Vec<f64>>,
    /// The planned platform centre per sample, m.
    pub p_m: Vec<[f64; 3]>,
    /// The trajectory IK's report (`pliant_planner::TrajectoryReport` as JSON: iterations, solve
    /// times, path residuals in m).
    pub report: serde_json::Value,
}
impl Message for PlanReply {
    const KIND: &'static str = "plan";
    fn check(&self) -> Result<(), String> {
        let joints = [&self.q_rad, &self.qd_rad_per_s, &self.qdd_rad_per_s2, &self.d_rad];
        if joints.iter().any(|j| j.len() != 3) {
            return Err("a Delta plan has 3 joints per array".into());
        }
        for (name, arrays) in ["q_rad", "qd_rad_per_s", "qdd_rad_per_s2", "d_rad"].iter().zip(joints) {
            for (i, a) in arrays.iter().enumerate() {
                check_lengths(self.len, &[(&format!("{name}[{i}]"), a.len())])?;
            }
        }
        check_lengths(self.len, &[("p_m", self.p_m.len())])
    }
}

/// What a joint agent does with its actuator (`.../joint/<i>/mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentMode {
    /// Trials run on the learner's tables (24); between trials the last command is held.
    Track,
    /// Kinesthetic teaching: softest stiffness input, no feedback, the motor reference follows
    /// the measured position less the spring deflection that holds the joint's static load, so a
    /// hand moves the joint with little force and it stays where it is left.
    Teach,
    /// Holds the position at the switch, at the stiffness input of the request.
    Hold,
}

impl std::fmt::Display for AgentMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Track => "track",
            Self::Teach => "teach",
            Self::Hold => "hold",
        })
    }
}

/// Anyone -> agent `i`, as the payload of a query on `.../joint/<i>/mode` (or `.../joint/*/mode`
/// for every joint at once): switch to `mode`, blending the command from the current one to the
/// new mode's over `ramp_s` (a smooth step, so the motor command does not jump).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeRequest {
    pub mode: AgentMode,
    /// `hold` only: the stiffness input to hold at, rad (null: the current one).
    #[serde(deserialize_with = "required")]
    pub d_rad: Option<f64>,
    /// The blend's duration, s (0 to 60).
    pub ramp_s: f64,
}
impl Message for ModeRequest {
    const KIND: &'static str = "mode_request";
    fn check(&self) -> Result<(), String> {
        if !(self.ramp_s.is_finite() && (0.0..=60.0).contains(&self.ramp_s)) {
            return Err(format!("ramp_s = {} is outside 0 to 60 s", self.ramp_s));
        }
        match (self.mode, self.d_rad) {
            (AgentMode::Hold, Some(d)) if !d.is_finite() => Err(format!("d_rad = {d} is not finite")),
            (AgentMode::Track | AgentMode::Teach, Some(_)) => Err("d_rad is for `hold` only".into()),
            _ => Ok(()),
        }
    }
}

/// Agent `i` -> the querier, the reply to a [`ModeRequest`]: the switch taken (`accepted`) or
/// refused with `reason` (a trial is running, a stiffness input out of range); `mode` is the
/// agent's mode after the request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModeReply {
    pub joint: u64,
    pub mode: AgentMode,
    pub accepted: bool,
    #[serde(deserialize_with = "required")]
    pub reason: Option<String>,
}
impl Message for ModeReply {
    const KIND: &'static str = "mode_reply";
}

/// Plant or device agent -> the stop's sender, on `.../estop/ack/<node>`: an emergency stop
/// arrived and what became of the motors. `node` is the sender's node (`plant`, `agent<i>`);
/// `motors_off` whether switching them off succeeded (a simulated plant's motors go slack:
/// true), `why` the failure otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstopAck {
    pub node: String,
    pub motors_off: bool,
    #[serde(deserialize_with = "required")]
    pub why: Option<String>,
}
impl Message for EstopAck {
    const KIND: &'static str = "estop_ack";
    fn check(&self) -> Result<(), String> {
        if self.node.is_empty() || self.node.len() > 64 {
            return Err("node must be 1 to 64 characters".into());
        }
        Ok(())
    }
}

/// What a [`RecordControl`] asks of a recorder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordAction {
    /// Start a take (a recorder waiting for one starts; a simulated hand starts its path).
    Start,
    /// End the take.
    Stop,
    /// Annotate: from now on the take's segment is `segment`.
    Mark,
}

/// Anyone -> recorders (and a simulated plant's hand), on `.../record/control`: start or stop a
/// take, or mark a segment from now on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordControl {
    pub action: RecordAction,
    /// `mark` only: `"stiff"` or `"soft"`.
    #[serde(deserialize_with = "required")]
    pub segment: Option<String>,
}
impl Message for RecordControl {
    const KIND: &'static str = "record_control";
    fn check(&self) -> Result<(), String> {
        match (self.action, self.segment.as_deref()) {
            (RecordAction::Mark, Some("stiff" | "soft")) => Ok(()),
            (RecordAction::Mark, other) => Err(format!("a mark needs segment \"stiff\" or \"soft\", got {other:?}")),
            (_, None) => Ok(()),
            (_, Some(_)) => Err("segment is for `mark` only".into()),
        }
    }
}

/// A take's file as recorders name it on the wire: 1 to 4096 characters.
fn check_take(take: &str) -> Result<(), String> {
    if take.is_empty() || take.len() > 4096 {
        return Err("take must be 1 to 4096 characters".into());
    }
    Ok(())
}

/// A recorder (`pliant record`) -> the control's sender, on `.../record/ack`: a
/// [`RecordControl`] it applied. `take` names the take's file (its final path).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordAck {
    pub action: RecordAction,
    pub take: String,
}
impl Message for RecordAck {
    const KIND: &'static str = "record_ack";
    fn check(&self) -> Result<(), String> {
        check_take(&self.take)
    }
}

/// A recorder (`pliant record`) -> anyone, on `.../record/status`, every 200 ms from when it
/// waits for a `start` (or starts its take) until it ends: its take's file (final path) and
/// whether the take is under way (`false`: it waits for a `start`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordStatus {
    pub take: String,
    pub recording: bool,
}
impl Message for RecordStatus {
    const KIND: &'static str = "record_status";
    fn check(&self) -> Result<(), String> {
        check_take(&self.take)
    }
}

/// One free-running tick of a simulated plant's scripted hand: where the hand pulls the end
/// effector and with what force (base frame, m and N).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandSample {
    /// Free-running tick (`seq` of the trial-0 readings).
    pub seq: u64,
    /// Time since the hand started, s.
    pub t_s: f64,
    /// The hand's target point, m.
    pub target_m: [f64; 3],
    /// The end effector (chain tip or Delta platform), m.
    pub ee_m: [f64; 3],
    /// The force the hand applies to the end effector, N.
    pub force_n: [f64; 3],
}

/// Simulated plant -> anyone, on `.../plant/hand`, while its scripted hand acts: the hand's last
/// samples, oldest first, every [`STATE_BATCH`] ticks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandBatch {
    pub samples: Vec<HandSample>,
}
impl Message for HandBatch {
    const KIND: &'static str = "hand";
    fn check(&self) -> Result<(), String> {
        if self.samples.is_empty() || self.samples.len() > MAX_BATCH {
            return Err(format!("{} samples: a batch holds 1 to {MAX_BATCH}", self.samples.len()));
        }
        Ok(())
    }
}
