//! Trial admission: whether a trial that ran to its end is fit to learn from. A real-time trial
//! carries its integrity figures in the plant log ([`Integrity::of`]: late commands, deadline
//! misses, the tick-start lateness and period, stale readings); the learner learns only from a
//! trial within the bounds of `[admission]` ([`Admission`]), runs a refused one again, and stops
//! after [`Admission::max_refusals`] refusals of one trial, with a diagnosis that says
//! what to change ([`Refusal::diagnosis`]).
//!
//! A lockstep trial has no lateness (each tick waits for every command), so only stale readings
//! can refuse it. States a watcher did not get are not integrity figures: telemetry never touches
//! the control path.

use pliant_msgs::PlantLog;
use serde::Serialize;

/// Bounds a trial must keep to be learned from (`[admission]` of a config; every field has a
/// default a lab would accept).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Admission {
    /// Late commands (a joint's command that missed its tick; the previous one was held), as a
    /// fraction of the trial's commands (ticks × joints). Default 0.01.
    pub max_late_commands: f64,
    /// Deadline misses (ticks that started more than one period late), as a fraction of the
    /// trial's ticks (per clock: a robot whose agents drive their own devices has one per joint).
    /// Default 0.01.
    pub max_deadline_misses: f64,
    /// The 99th percentile of the tick-start lateness, as a fraction of the control period.
    /// Default 0.5.
    pub max_tick_lateness_p99: f64,
    /// Readings a device did not answer (the previous one was repeated), over every joint.
    /// Default 0.
    pub max_stale_readings: u64,
    /// Refusals of one trial before the run stops with the diagnosis. Default 3.
    pub max_refusals: usize,
}

impl Default for Admission {
    fn default() -> Self {
        Self {
            max_late_commands: 0.01,
            max_deadline_misses: 0.01,
            max_tick_lateness_p99: 0.5,
            max_stale_readings: 0,
            max_refusals: 3,
        }
    }
}

/// A trial's integrity figures, from its plant log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Integrity {
    /// Ticks of the trial.
    pub ticks: u64,
    /// Joints (commands per tick).
    pub joints: u64,
    /// Clocks that scheduled the ticks: 1 for a plant node, one per joint for agents that drive
    /// their own devices (their misses are summed).
    pub clocks: u64,
    pub late_commands: u64,
    pub deadline_misses: u64,
    /// Tick-start lateness p99 and max, µs.
    pub tick_lateness_p99_us: f64,
    pub tick_lateness_max_us: f64,
    /// Period between successive tick starts, p50 and p99, µs.
    pub tick_period_p50_us: f64,
    pub tick_period_p99_us: f64,
    /// Stale readings over every joint, and per joint (empty when none).
    pub stale_readings: u64,
    pub stale_per_joint: Vec<u64>,
    /// The control period, µs.
    pub period_us: f64,
}

impl Integrity {
    /// The figures of `log`, a trial of `joints` joints at period `dt_s` scheduled by `clocks`
    /// clocks.
    pub fn of(log: &PlantLog, joints: usize, clocks: usize, dt_s: f64) -> Self {
        Self {
            ticks: log.len,
            joints: joints as u64,
            clocks: clocks.max(1) as u64,
            late_commands: log.late_commands,
            deadline_misses: log.deadline_misses,
            tick_lateness_p99_us: log.tick_lateness_us[1],
            tick_lateness_max_us: log.tick_lateness_us[2],
            tick_period_p50_us: log.tick_period_us[0],
            tick_period_p99_us: log.tick_period_us[1],
            stale_readings: log.stale_readings.iter().fold(0u64, |a, n| a.saturating_add(*n)),
            stale_per_joint: if log.stale_readings.iter().any(|n| *n > 0) {
                log.stale_readings.clone()
            } else {
                vec![]
            },
            period_us: dt_s * 1e6,
        }
    }

    /// Late commands as a fraction of the trial's commands.
    pub fn late_fraction(&self) -> f64 {
        self.late_commands as f64 / (self.ticks.max(1) * self.joints.max(1)) as f64
    }

    /// Deadline misses as a fraction of the trial's ticks (per clock).
    pub fn miss_fraction(&self) -> f64 {
        self.deadline_misses as f64 / (self.ticks.max(1) * self.clocks) as f64
    }
}

/// Why a trial was refused: its figures, each bound it broke, and what to change.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Refusal {
    pub figures: Integrity,
    /// Each broken bound, e.g. `"late commands 62.0 % of 2000 (bound 1.0 %)"`.
    pub broken: Vec<String>,
    /// What to change (see [`Refusal::diagnosis`]).
    pub diagnosis: String,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.broken.join("; "))
    }
}

impl Admission {
    /// `Ok` when `figures` keep every bound; otherwise the refusal with its diagnosis.
    pub fn check(&self, figures: &Integrity) -> Result<(), Box<Refusal>> {
        let mut broken = Vec::new();
        let pct = |x: f64| 100.0 * x;
        if figures.stale_readings > self.max_stale_readings {
            broken.push(format!(
                "{} stale readings, per joint {:?} (a device did not answer; bound {})",
                figures.stale_readings, figures.stale_per_joint, self.max_stale_readings
            ));
        }
        if figures.late_fraction() > self.max_late_commands {
            broken.push(format!(
                "late commands {:.1} % of {} (bound {:.1} %)",
                pct(figures.late_fraction()),
                figures.ticks * figures.joints,
                pct(self.max_late_commands)
            ));
        }
        if figures.miss_fraction() > self.max_deadline_misses {
            broken.push(format!(
                "deadline misses {:.1} % of {} ticks (bound {:.1} %)",
                pct(figures.miss_fraction()),
                figures.ticks * figures.clocks,
                pct(self.max_deadline_misses)
            ));
        }
        let lateness_bound_us = self.max_tick_lateness_p99 * figures.period_us;
        if figures.tick_lateness_p99_us > lateness_bound_us {
            broken.push(format!(
                "tick lateness p99 {:.0} µs (bound {:.0} µs, {:.0} % of the {:.0} µs period)",
                figures.tick_lateness_p99_us,
                lateness_bound_us,
                pct(self.max_tick_lateness_p99),
                figures.period_us
            ));
        }
        if broken.is_empty() {
            return Ok(());
        }
        Err(Box::new(Refusal { figures: figures.clone(), diagnosis: diagnosis(figures), broken }))
    }
}

/// What to change, from the figures: a plant whose ticks take longer than the period (a bus too
/// slow for it), a machine that starts ticks late, commands that arrive late, or a silent device.
pub fn diagnosis(f: &Integrity) -> String {
    let period_ms = f.period_us / 1000.0;
    let mut advice = Vec::new();
    if f.stale_readings > 0 {
        advice.push(
            "a device did not answer: check its cable, power and id (`pliant qbmove scan`), and that nothing else \
             uses the port"
                .to_string(),
        );
    }
    // The actuator's I/O holds the tick longer than a period: tick starts slip one after another.
    // (Only on the wall clock: a lockstep tick's period is the simulation's pace, and no tick
    // is ever late.)
    let wall_clock = f.tick_lateness_max_us > 0.0 || f.deadline_misses > 0 || f.late_commands > 0;
    if wall_clock && f.tick_period_p50_us > 1.05 * f.period_us {
        let suggest_s = (f.tick_period_p99_us * 1.1 / 1e6 * 1e4).ceil() / 1e4;
        advice.push(format!(
            "the plant holds {:.2} ms per tick (p50; p99 {:.2} ms) against a period of {period_ms:.2} ms with {} joints: \
             set [timing] period_s >= {suggest_s}, or give each joint its own port",
            f.tick_period_p50_us / 1000.0,
            f.tick_period_p99_us / 1000.0,
            f.joints
        ));
    } else if f.miss_fraction() > 0.0 || f.tick_lateness_p99_us > 0.25 * f.period_us {
        advice.push(format!(
            "ticks started late (p99 {:.0} µs, max {:.0} µs, period {period_ms:.2} ms) although the plant keeps its \
             period on average: the machine is overloaded; run no CPU-bound work beside a real-time fleet, or give \
             the plant a real-time priority",
            f.tick_lateness_p99_us, f.tick_lateness_max_us
        ));
    }
    if f.late_fraction() > 0.0 && !(wall_clock && f.tick_period_p50_us > 1.05 * f.period_us) {
        advice.push(format!(
            "{} of {} commands missed their tick: the agents, or their link to the plant, are too slow for a period of \
             {period_ms:.2} ms; run no CPU-bound work beside the fleet, run the agents on the plant's host, or set a \
             longer [timing] period_s",
            f.late_commands,
            f.ticks * f.joints
        ));
    }
    if advice.is_empty() {
        advice.push("the figures are past the bounds of [admission]; loosen them only if the trial is usable".into());
    }
    advice.join("; ")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn figures() -> Integrity {
        Integrity {
            ticks: 2000,
            joints: 3,
            clocks: 1,
            late_commands: 0,
            deadline_misses: 0,
            tick_lateness_p99_us: 20.0,
            tick_lateness_max_us: 80.0,
            tick_period_p50_us: 1000.0,
            tick_period_p99_us: 1010.0,
            stale_readings: 0,
            stale_per_joint: vec![],
            period_us: 1000.0,
        }
    }

    #[test]
    fn a_clean_trial_is_admitted_and_each_bound_refuses_on_its_own() {
        let a = Admission::default();
        assert_eq!(a.check(&figures()), Ok(()));
        // 1 % of 6000 commands is 60: 60 passes, 61 does not.
        assert_eq!(a.check(&Integrity { late_commands: 60, ..figures() }), Ok(()));
        let r = a.check(&Integrity { late_commands: 61, ..figures() }).unwrap_err();
        assert_eq!(r.broken.len(), 1);
        assert!(r.broken[0].starts_with("late commands 1.0 % of 6000"), "{}", r.broken[0]);
        assert!(r.diagnosis.contains("61 of 6000 commands missed their tick"), "{}", r.diagnosis);
        let r = a.check(&Integrity { deadline_misses: 21, ..figures() }).unwrap_err();
        assert!(r.broken[0].starts_with("deadline misses 1.1 % of 2000 ticks"), "{}", r.broken[0]);
        assert!(r.diagnosis.contains("the machine is overloaded"), "{}", r.diagnosis);
        let r = a.check(&Integrity { tick_lateness_p99_us: 501.0, ..figures() }).unwrap_err();
        assert!(r.broken[0].starts_with("tick lateness p99 501 µs (bound 500 µs"), "{}", r.broken[0]);
        let r = a.check(&Integrity { stale_readings: 4, stale_per_joint: vec![0, 4, 0], ..figures() }).unwrap_err();
        assert!(r.broken[0].starts_with("4 stale readings, per joint [0, 4, 0]"), "{}", r.broken[0]);
        assert!(r.diagnosis.contains("a device did not answer"), "{}", r.diagnosis);
    }

    #[test]
    fn a_plant_slower_than_its_period_is_told_the_period_it_holds() {
        // A three-device bus that holds 1.3 ms per tick at a 1 ms period: every tick starts later.
        let f = Integrity {
            late_commands: 4000,
            deadline_misses: 900,
            tick_lateness_p99_us: 2400.0,
            tick_period_p50_us: 1300.0,
            tick_period_p99_us: 1360.0,
            ..figures()
        };
        let r = Admission::default().check(&f).unwrap_err();
        assert_eq!(r.broken.len(), 3, "{:?}", r.broken);
        assert!(
            r.diagnosis.starts_with(
                "the plant holds 1.30 ms per tick (p50; p99 1.36 ms) against a period of 1.00 ms with 3 joints: set \
                 [timing] period_s >= 0.0015, or give each joint its own port"
            ),
            "{}",
            r.diagnosis
        );
        // The late commands follow from the slow ticks: no second, misleading cause.
        assert!(!r.diagnosis.contains("missed their tick"), "{}", r.diagnosis);
    }

    #[test]
    fn device_clocks_count_misses_per_clock_and_sums_saturate() {
        // Three joints on their own devices: 3 x 2000 ticks were scheduled.
        let f = Integrity { clocks: 3, deadline_misses: 60, ..figures() };
        assert!((f.miss_fraction() - 0.01).abs() < 1e-12);
        assert_eq!(Admission::default().check(&f), Ok(()));
        let log = PlantLog {
            trial: 1,
            case: "c".into(),
            phase: pliant_msgs::Phase::Learning,
            len: 10,
            q_true_rad: vec![],
            r_applied_rad: vec![],
            contact_force_n: vec![],
            clamped_ticks: 0,
            late_commands: 0,
            deadline_misses: 0,
            tick_lateness_us: [0.0; 3],
            tick_period_us: [0.0; 3],
            blowup: None,
            stale_readings: vec![u64::MAX, 5],
            attempt: 0,
        };
        assert_eq!(Integrity::of(&log, 2, 1, 0.001).stale_readings, u64::MAX);
    }
}
