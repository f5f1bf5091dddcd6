//! What a run will cost, estimated from its config before anything runs: the peak memory of its
//! traces and the simulation work of its trials. `pliant check` prints it; `pliant run`,
//! `pliant check` and the fleet's learner refuse a config whose estimate exceeds the [`Limits`]
//! (overridable on the command line), so a config cannot exhaust the machine or run for ever.
//!
//! The model (an upper-bound estimate, not a measurement):
//! - trials: per case, the identification's hold passes (2, `settle_s` long) and one step trial
//!   per joint (`settle_s + record_s`), then up to `max_iterations` learning trials of the grid's
//!   length; the impact phase runs, over the trial and its hold, each case's learned controller
//!   and, once per run, the PII variants (tuned, and the paper's gains when asked), and the PII
//!   tuning sweep runs up to [`PII_SWEEP_RUNS`] free trials;
//! - work: the sum over trials of ticks x joints x minimum substeps, in joint-substeps, and as
//!   single-core time at [`NS_PER_JOINT_SUBSTEP`] times the number of joints (a chain's coupled
//!   dynamics cost grows with the square of its joints; the substeps the stability bound adds are
//!   not known before running);
//! - memory: per joint and sample of the longest trial, [`WORKING_ARRAYS_PER_JOINT`] `f64`
//!   arrays while learning plus [`CASE_ARRAYS_PER_JOINT`] kept per case (its first and last
//!   traces, tables, gains, references, stiffness inputs), plus [`BASE_BYTES`].
//!
//! Calibrated against `/usr/bin/time` on the release build (2-core VM), measured (estimated):
//! Experiment 1 0.58 s user time, 14.6 MB peak RSS (0.5 s, 19 MiB); the 3-joint chain of
//! Experiment 2 7.6 s, 42.7 MB (9.1 s, 47 MiB); the same chain with 200 s trials and 3 iterations
//! 3.7 s, 333 MB (2.8 s, 327 MiB); Experiment 4 10.0 s, 22.6 MB (10.9 s, 25 MiB).

use super::Experiment;

/// Free runs of the PII tuning sweep, at most (57 log-spaced scales, then 12 bisection steps).
pub const PII_SWEEP_RUNS: u64 = 69;

/// Single-core time of one RK4 substep of one joint of a 1-joint robot (with its agent's tick
/// and the learning update), ns; an n-joint robot's costs n times as much per joint.
pub const NS_PER_JOINT_SUBSTEP: f64 = 500.0;

/// `f64` arrays of trial length per joint while a case learns (traces, tables, the update's
/// filtered copies, the roll-back's best trial).
pub const WORKING_ARRAYS_PER_JOINT: u64 = 52;

/// `f64` arrays of trial length per joint that every case keeps in its result.
pub const CASE_ARRAYS_PER_JOINT: u64 = 16;

/// The process without its traces, bytes.
pub const BASE_BYTES: u64 = 16 << 20;

/// A run's estimated cost (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunEstimate {
    /// Samples per learning trial.
    pub len: usize,
    pub joints: usize,
    pub cases: usize,
    /// Trials of every kind.
    pub trials: u64,
    /// Ticks x joints x minimum substeps, over every trial.
    pub joint_substeps: f64,
    /// `joint_substeps` at [`NS_PER_JOINT_SUBSTEP`], s.
    pub cpu_s: f64,
    /// Peak resident memory, bytes.
    pub memory_bytes: f64,
}

/// What a run may cost before it is refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest estimated peak memory, bytes.
    pub max_memory_bytes: f64,
    /// Largest estimated single-core time, s.
    pub max_cpu_s: f64,
}

/// Default [`Limits::max_memory_bytes`], GiB.
pub const DEFAULT_MAX_MEMORY_GIB: f64 = 8.0;
/// Default [`Limits::max_cpu_s`], hours.
pub const DEFAULT_MAX_CPU_HOURS: f64 = 24.0;

impl Default for Limits {
    fn default() -> Self {
        Self::new(DEFAULT_MAX_MEMORY_GIB, DEFAULT_MAX_CPU_HOURS)
    }
}

impl Limits {
    /// Limits of `memory_gib` GiB and `cpu_hours` hours.
    pub fn new(memory_gib: f64, cpu_hours: f64) -> Self {
        Self { max_memory_bytes: memory_gib * (1u64 << 30) as f64, max_cpu_s: cpu_hours * 3600.0 }
    }
}

/// Why a run was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BudgetError {
    #[error(
        "the run would need about {:.1} GiB of memory (estimate, {} samples per trial, {} joints, {} cases), over the limit of {:.1} GiB: shorten the trial, lengthen the period, or raise the limit with --max-memory-gib",
        .estimate.memory_bytes / GIB, .estimate.len, .estimate.joints, .estimate.cases, .limit / GIB
    )]
    Memory { estimate: RunEstimate, limit: f64 },
    #[error(
        "the run would take about {} of simulation on one core (estimate: {} trials, {:.2e} joint-substeps), over the limit of {}: fewer iterations or cases, a shorter trial, or raise the limit with --max-cpu-hours",
        human_time(.estimate.cpu_s), .estimate.trials, .estimate.joint_substeps, human_time(*.limit)
    )]
    Work { estimate: RunEstimate, limit: f64 },
}

const GIB: f64 = (1u64 << 30) as f64;

/// `s` as seconds, minutes, hours or days.
pub fn human_time(s: f64) -> String {
    match s {
        s if s < 120.0 => format!("{s:.1} s"),
        s if s < 7200.0 => format!("{:.1} min", s / 60.0),
        s if s < 2.0 * 86400.0 => format!("{:.1} h", s / 3600.0),
        s => format!("{:.0} days", s / 86400.0),
    }
}

impl RunEstimate {
    /// Estimates `e`'s run (module docs).
    pub fn of(e: &Experiment) -> Self {
        let n = e.dof() as f64;
        let cases = e.cases.len() as f64;
        let len = e.grid.len as f64;
        let ticks = |s: f64| (s / e.grid.dt_s).round();
        let (settle, record) = (ticks(e.identification.settle_s), ticks(e.identification.record_s));
        let ident_ticks = 2.0 * settle + n * (settle + record);
        let ident_trials = 2.0 + n;
        let iterations = e.stop.max_iterations as f64;
        let substeps = e.integration.min_substeps as f64;
        let mut trials = cases * (ident_trials + iterations);
        let mut work = cases * (ident_ticks + iterations * len) * n * substeps;
        let mut longest = len.max(settle + record);
        if let Some(im) = &e.impact {
            let impact_len = len + im.hold_len as f64;
            let pii_variants = match im.pii {
                Some(p) if p.paper_gains => 2.0,
                Some(_) => 1.0,
                None => 0.0,
            };
            let per_trial = impact_len * n * im.integration.min_substeps as f64;
            trials += cases + pii_variants;
            work += (cases + pii_variants) * per_trial;
            if im.pii.is_some() {
                trials += PII_SWEEP_RUNS as f64;
                work += PII_SWEEP_RUNS as f64 * len * n * substeps;
            }
            longest = longest.max(impact_len);
        }
        let arrays = WORKING_ARRAYS_PER_JOINT as f64 + cases * CASE_ARRAYS_PER_JOINT as f64;
        let memory = BASE_BYTES as f64 + 8.0 * longest * n * arrays;
        Self {
            len: e.grid.len,
            joints: e.dof(),
            cases: e.cases.len(),
            trials: trials as u64,
            joint_substeps: work,
            cpu_s: work * n * NS_PER_JOINT_SUBSTEP * 1e-9,
            memory_bytes: memory,
        }
    }

    /// Refuses an estimate over `limits`.
    pub fn check(&self, limits: &Limits) -> Result<(), BudgetError> {
        if self.memory_bytes > limits.max_memory_bytes {
            return Err(BudgetError::Memory { estimate: *self, limit: limits.max_memory_bytes });
        }
        if self.cpu_s > limits.max_cpu_s {
            return Err(BudgetError::Work { estimate: *self, limit: limits.max_cpu_s });
        }
        Ok(())
    }

    /// One line for `pliant check`: "about 1.2 GiB, 3.4 min of simulation on one core, 312 trials".
    pub fn describe(&self) -> String {
        let mem = if self.memory_bytes >= GIB {
            format!("{:.1} GiB", self.memory_bytes / GIB)
        } else {
            format!("{:.0} MiB", self.memory_bytes / (1u64 << 20) as f64)
        };
        format!(
            "estimate: {mem} peak memory, {} of simulation on one core, {} trials",
            human_time(self.cpu_s),
            self.trials
        )
    }
}
