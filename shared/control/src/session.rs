//! Trial-to-trial bookkeeping of a learning run (Algorithm 1's outer loop), shared by the
//! in-process runner and the learner service: the stopping rule, and the divergence guard.
//!
//! **Divergence guard** (project choice): after trial `k`, if `E(k)` is non-finite, or
//! `E(k) > growth_factor * E_best` and `E(k) > E(k - window)`, the run is taken to diverge: the
//! tables go back to those that gave `E_best`, the learning gain scale is multiplied by
//! `gain_reduction`, and a [`RollbackEvent`] is recorded. Once `max_rollbacks` roll-backs have
//! been made, the next divergence stops the run as diverged.

use serde::{Deserialize, Serialize};

/// When to stop learning.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StopRule {
    /// Maximum number of trials.
    pub max_iterations: usize,
    /// Stop as converged once `E(k) <= e_threshold_rad`.
    pub e_threshold_rad: Option<f64>,
}

/// Settings of the divergence guard (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GuardSettings {
    pub enabled: bool,
    /// Trials over which E must have grown.
    pub window: usize,
    /// How far above the best E counts as divergence.
    pub growth_factor: f64,
    /// Factor applied to the learning gain at each roll-back, in (0, 1).
    pub gain_reduction: f64,
    /// Roll-backs allowed before the run stops as diverged.
    pub max_rollbacks: usize,
}

impl Default for GuardSettings {
    fn default() -> Self {
        Self { enabled: true, window: 5, growth_factor: 1.5, gain_reduction: 0.5, max_rollbacks: 4 }
    }
}

impl GuardSettings {
    /// The inversion law's default, a monotonic-convergence guard: as soon as E exceeds the best
    /// so far by 20 %, roll back to the best tables and halve the gain (up to 8 times).
    pub fn monotonic() -> Self {
        Self { enabled: true, window: 1, growth_factor: 1.2, gain_reduction: 0.5, max_rollbacks: 8 }
    }
}

/// One roll-back of the divergence guard.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RollbackEvent {
    /// The trial (1-based) whose E triggered the guard.
    pub iteration: usize,
    /// Its E, rad (`null` in JSON when non-finite).
    pub e_rad: f64,
    /// The trial whose tables were restored, and its E.
    pub best_iteration: usize,
    pub best_e_rad: f64,
    /// The learning gain scale from the next trial on.
    pub gain_scale: f64,
    /// Why (e.g. "E grew over 5 trials", "simulation diverged at t = ...").
    pub reason: String,
}

/// What the run does after a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialDecision {
    Continue,
    /// A roll-back happened; learning continues from the best tables.
    RolledBack,
    /// `E <= e_threshold`.
    Converged,
    MaxIterations,
    /// Too many roll-backs.
    Diverged,
}

impl TrialDecision {
    pub fn is_final(self) -> bool {
        matches!(self, Self::Converged | Self::MaxIterations | Self::Diverged)
    }
}

/// The state of a learning run across trials: current and best tables (one per joint), E history.
#[derive(Debug, Clone)]
pub struct LearningSession {
    stop: StopRule,
    guard: GuardSettings,
    tables: Vec<Vec<f64>>,
    best_tables: Vec<Vec<f64>>,
    best: Option<(usize, f64)>,
    history: Vec<f64>,
    gain_scale: f64,
    rollbacks: Vec<RollbackEvent>,
}

impl LearningSession {
    /// Starts a run from the initial tables `r_ff^1 = r^0` (11).
    pub fn new(initial_tables: Vec<Vec<f64>>, stop: StopRule, guard: GuardSettings) -> Self {
        Self {
            stop,
            guard,
            best_tables: initial_tables.clone(),
            tables: initial_tables,
            best: None,
            history: Vec::new(),
            gain_scale: 1.0,
            rollbacks: Vec::new(),
        }
    }

    /// The tables for the next trial, one per joint.
    pub fn tables(&self) -> &[Vec<f64>] {
        &self.tables
    }

    /// The learning gain scale for the next update (1 until a roll-back).
    pub fn gain_scale(&self) -> f64 {
        self.gain_scale
    }

    /// The next trial's number, 1-based.
    pub fn next_iteration(&self) -> usize {
        self.history.len() + 1
    }

    /// E of every trial so far, rad.
    pub fn history(&self) -> &[f64] {
        &self.history
    }

    pub fn rollbacks(&self) -> &[RollbackEvent] {
        &self.rollbacks
    }

    /// The best trial so far (1-based) and its E.
    pub fn best(&self) -> Option<(usize, f64)> {
        self.best
    }

    /// The tables that gave the best E.
    pub fn best_tables(&self) -> &[Vec<f64>] {
        &self.best_tables
    }

    /// Records a completed trial with error `e` (26) that ran on [`Self::tables`], and the tables
    /// computed from its logs at [`Self::gain_scale`].
    pub fn record(&mut self, e: f64, next_tables: Vec<Vec<f64>>) -> TrialDecision {
        self.finish(e, Some(next_tables), None)
    }

    /// Records a trial that failed (e.g. the plant blew up): treated as a divergence.
    pub fn record_failure(&mut self, reason: String) -> TrialDecision {
        self.finish(f64::NAN, None, Some(reason))
    }

    fn finish(&mut self, e: f64, next: Option<Vec<Vec<f64>>>, failure: Option<String>) -> TrialDecision {
        let k = self.next_iteration();
        self.history.push(e);
        if e.is_finite() && self.best.is_none_or(|(_, b)| e < b) {
            self.best = Some((k, e));
            self.best_tables.clone_from(&self.tables);
        }
        if e.is_finite() && self.stop.e_threshold_rad.is_some_and(|th| e <= th) {
            return TrialDecision::Converged;
        }
        if failure.is_some() && self.best.is_none() {
            // Nothing to roll back to: the initial tables themselves fail.
            tracing::warn!(
                iteration = k,
                reason = failure.as_deref().unwrap_or(""),
                "the first trials failed: stopping"
            );
            self.rollbacks.push(RollbackEvent {
                iteration: k,
                e_rad: e,
                best_iteration: 0,
                best_e_rad: f64::NAN,
                gain_scale: self.gain_scale,
                reason: failure.unwrap_or_default(),
            });
            return TrialDecision::Diverged;
        }
        let reason = failure.or_else(|| self.divergence_reason(k, e));
        let decision = match (reason, next) {
            (Some(reason), _) if self.guard.enabled || !e.is_finite() => {
                let (best_iteration, best_e) = self.best.unwrap_or((0, f64::NAN));
                self.gain_scale *= self.guard.gain_reduction;
                self.tables.clone_from(&self.best_tables);
                // The guard doing its job (E jitters near the encoder floor, or one step
                // overshot): informational; running out of roll-backs is the warning.
                tracing::info!(iteration = k, e, best_iteration, best_e, gain_scale = self.gain_scale, %reason, "E rose past the guard: rolled back to the best tables, the learning gain scaled down");
                self.rollbacks.push(RollbackEvent {
                    iteration: k,
                    e_rad: e,
                    best_iteration,
                    best_e_rad: best_e,
                    gain_scale: self.gain_scale,
                    reason,
                });
                if self.rollbacks.len() > self.guard.max_rollbacks {
                    tracing::warn!(
                        iteration = k,
                        rollbacks = self.rollbacks.len(),
                        max_rollbacks = self.guard.max_rollbacks,
                        "learning diverged: more roll-backs than the guard allows; stopping"
                    );
                    return TrialDecision::Diverged;
                }
                TrialDecision::RolledBack
            }
            (_, Some(next)) => {
                self.tables = next;
                TrialDecision::Continue
            }
            (_, None) => TrialDecision::Diverged,
        };
        if decision != TrialDecision::Diverged && k >= self.stop.max_iterations {
            return TrialDecision::MaxIterations;
        }
        decision
    }

    fn divergence_reason(&self, k: usize, e: f64) -> Option<String> {
        if !e.is_finite() {
            return Some(format!("E({k}) is not finite"));
        }
        if !self.guard.enabled {
            return None;
        }
        let w = self.guard.window;
        let (_, best) = self.best?;
        if k <= w {
            return None;
        }
        let earlier = self.history[k - 1 - w];
        (e > self.guard.growth_factor * best && e > earlier).then(|| {
            format!(
                "E({k}) = {e:.3e} rad exceeds {} x best {best:.3e} and grew over {w} trials",
                self.guard.growth_factor
            )
        })
    }
}

/// Whether `history` has levelled off: the means of its last two blocks of `block` trials differ
/// by less than `rel_tol` of the later one.
pub fn plateaued(history: &[f64], block: usize, rel_tol: f64) -> bool {
    if block == 0 || history.len() < 2 * block {
        return false;
    }
    let n = history.len();
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let late = mean(&history[n - block..]);
    let early = mean(&history[n - 2 * block..n - block]);
    late.is_finite() && early.is_finite() && (early - late).abs() <= rel_tol * late.abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(max: usize) -> LearningSession {
        LearningSession::new(
            vec![vec![0.0; 3]],
            StopRule { max_iterations: max, e_threshold_rad: Some(1e-3) },
            GuardSettings::default(),
        )
    }

    #[test]
    fn stops_at_threshold_and_at_max_iterations() {
        let mut s = session(3);
        assert_eq!(s.record(0.1, vec![vec![1.0; 3]]), TrialDecision::Continue);
        assert_eq!(s.tables()[0][0], 1.0);
        assert_eq!(s.record(5e-4, vec![vec![2.0; 3]]), TrialDecision::Converged);
        let mut s = session(2);
        s.record(0.1, vec![vec![1.0; 3]]);
        assert_eq!(s.record(0.05, vec![vec![2.0; 3]]), TrialDecision::MaxIterations);
    }

    #[test]
    fn guard_rolls_back_to_best_tables_and_lowers_gain() {
        let mut s = session(100);
        // E falls for three trials (best at trial 3 with table 2.0), then grows for five.
        let es = [0.1, 0.05, 0.02, 0.025, 0.03, 0.035, 0.04, 0.045];
        let mut last = TrialDecision::Continue;
        for (i, &e) in es.iter().enumerate() {
            last = s.record(e, vec![vec![i as f64 + 1.0; 3]]);
            if last == TrialDecision::RolledBack {
                break;
            }
        }
        assert_eq!(last, TrialDecision::RolledBack);
        let ev = &s.rollbacks()[0];
        // Trial 8: 0.045 > 1.5 x 0.02 and > E(3) = 0.02 (trials 6 and 7 were not above E(1), E(2)).
        assert_eq!(ev.iteration, 8);
        assert_eq!(ev.best_iteration, 3);
        // Trial 3 ran on the table produced after trial 2 (value 2.0).
        assert_eq!(s.tables()[0][0], 2.0);
        assert_eq!(s.gain_scale(), 0.5);
    }

    #[test]
    fn failure_rolls_back_and_repeated_failures_stop() {
        let mut s = session(100);
        s.record(0.1, vec![vec![1.0; 3]]);
        for _ in 0..GuardSettings::default().max_rollbacks {
            assert_eq!(s.record_failure("blew up".into()), TrialDecision::RolledBack);
        }
        assert_eq!(s.record_failure("blew up".into()), TrialDecision::Diverged);
    }

    #[test]
    fn failure_before_any_success_stops_at_once() {
        let mut s = session(100);
        assert_eq!(s.record_failure("blew up at t = 0.1 s".into()), TrialDecision::Diverged);
        assert_eq!(s.rollbacks().len(), 1);
    }

    #[test]
    fn plateau_detection() {
        assert!(plateaued(&[1.0, 0.5, 0.1, 0.1, 0.1, 0.1], 2, 0.05));
        assert!(!plateaued(&[1.0, 0.5, 0.25, 0.12], 2, 0.05));
    }
}
