//! A scripted hand for simulated kinesthetic teaching: a spring-damper that grabs the end
//! effector (a chain's tip, a Delta robot's platform centre) and drags it along a path given in a
//! file, with force noise; pauses are stretches of the path where it stands still.
//!
//! The path is a CSV with the header `t_s,x_m,y_m,z_m` (extra columns, such as a demonstration's
//! `segment`, are ignored): times strictly increasing from any start, points in the robot's base
//! frame, m (a chain's plane: x, y; z is ignored there). The target is linear between samples.
//!
//! At `t = 0` (the hand grabs) the target starts at the end effector's position and moves to the
//! path's first point over [`HandParams::approach_s`] by a smooth step, then follows the path (its
//! time shifted to begin at `approach_s`); after the path's last sample it holds the last point, as an
//! operator's hand stays on the robot until the take is stopped (the plant node grabs with it
//! when its free run starts, holds the approach's end until a take starts the path, and grabs
//! again for a later take; `pliant_fleet::plant`). A hand that let go mid-take would record the robot
//! settling as one more motion, and with it one more segment.
//! The force on the end effector is
//! `F = k (p_target - p) + c (v_target - v) + n`, `n` Gaussian with standard deviation `noise_n`
//! per axis, drawn each control period from a seeded generator, and held over the period.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::fmt;

/// The largest hand path accepted, samples.
pub const MAX_HAND_SAMPLES: usize = 10_000_000;

/// Why a hand path could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandError {
    #[error("line {line}: {message}")]
    Line { line: usize, message: String },
    #[error("{0}")]
    Path(String),
    #[error("invalid hand parameter `{field}` = {value}: {expected}")]
    Parameter { field: &'static str, value: f64, expected: &'static str },
}

/// The hand's spring, damper and noise.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandParams {
    /// Spring between the target and the end effector, N/m.
    pub stiffness_n_per_m: f64,
    /// Damper on their relative velocity, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Standard deviation of the force noise per axis, N.
    pub noise_n: f64,
    /// Time to bring the target from where it grabs to the path's start, s.
    pub approach_s: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for HandParams {
    fn default() -> Self {
        Self { stiffness_n_per_m: 300.0, damping_n_s_per_m: 15.0, noise_n: 0.05, approach_s: 1.0, seed: 7 }
    }
}

impl HandParams {
    pub fn validate(&self) -> Result<(), HandError> {
        let checks = [
            ("stiffness_n_per_m", self.stiffness_n_per_m, self.stiffness_n_per_m > 0.0),
            ("damping_n_s_per_m", self.damping_n_s_per_m, self.damping_n_s_per_m >= 0.0),
            ("noise_n", self.noise_n, self.noise_n >= 0.0),
            ("approach_s", self.approach_s, self.approach_s >= 0.0),
        ];
        for (field, value, ok) in checks {
            if !(value.is_finite() && ok) {
                return Err(HandError::Parameter {
                    field,
                    value,
                    expected: "finite, > 0 for the stiffness, >= 0 else",
                });
            }
        }
        Ok(())
    }
}

/// A hand path (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct HandPath {
    t_s: Vec<f64>,
    p_m: Vec<[f64; 3]>,
}

impl HandPath {
    /// From samples (times strictly increasing, finite, at least two).
    pub fn new(t_s: Vec<f64>, p_m: Vec<[f64; 3]>) -> Result<Self, HandError> {
        if t_s.len() != p_m.len() {
            return Err(HandError::Path(format!("{} times for {} points", t_s.len(), p_m.len())));
        }
        if t_s.len() < 2 {
            return Err(HandError::Path(format!("{} samples: a path needs at least 2", t_s.len())));
        }
        if t_s.len() > MAX_HAND_SAMPLES {
            return Err(HandError::Path(format!("{} samples: at most {MAX_HAND_SAMPLES}", t_s.len())));
        }
        for (k, (t, p)) in t_s.iter().zip(&p_m).enumerate() {
            if !t.is_finite() || p.iter().any(|v| !v.is_finite()) {
                return Err(HandError::Path(format!("sample {k} is not finite")));
            }
            if k > 0 && *t <= t_s[k - 1] {
                return Err(HandError::Path(format!("time {t} s of sample {k} does not increase")));
            }
        }
        Ok(Self { t_s, p_m })
    }

    /// Parses the CSV of the module docs (with the `csv` crate: fields trimmed, lines starting
    /// with `#` and blank lines skipped; errors name the line).
    pub fn from_csv(text: &str) -> Result<Self, HandError> {
        let line_of = |p: Option<&csv::Position>| p.map_or(0, |p| p.line() as usize);
        let csv_err = |e: csv::Error| HandError::Line { line: line_of(e.position()), message: e.to_string() };
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .comment(Some(b'#'))
            .flexible(true)
            .from_reader(text.as_bytes());
        let names = reader.headers().map_err(csv_err)?.clone();
        if names.iter().all(str::is_empty) {
            return Err(HandError::Path("empty file".into()));
        }
        let header_line = line_of(names.position());
        let col = |name: &str| {
            names.iter().position(|n| n == name).ok_or_else(|| HandError::Line {
                line: header_line,
                message: format!("no `{name}` column (the header must hold t_s,x_m,y_m,z_m)"),
            })
        };
        let cols = [col("t_s")?, col("x_m")?, col("y_m")?, col("z_m")?];
        let (mut t_s, mut p_m) = (Vec::new(), Vec::new());
        for record in reader.records() {
            let record = record.map_err(csv_err)?;
            if record.iter().all(str::is_empty) {
                continue;
            }
            let line = line_of(record.position());
            let mut v = [0.0; 4];
            for (slot, &c) in v.iter_mut().zip(&cols) {
                let field = record.get(c).ok_or_else(|| HandError::Line {
                    line,
                    message: format!("{} fields, the header has {}", record.len(), names.len()),
                })?;
                *slot = field
                    .parse()
                    .map_err(|_| HandError::Line { line, message: format!("`{field}` is not a number") })?;
            }
            if t_s.len() == MAX_HAND_SAMPLES {
                return Err(HandError::Path(format!("more than {MAX_HAND_SAMPLES} samples")));
            }
            t_s.push(v[0]);
            p_m.push([v[1], v[2], v[3]]);
        }
        Self::new(t_s, p_m)
    }

    /// The path's samples: times (s) and points (m, base frame).
    pub fn samples(&self) -> (&[f64], &[[f64; 3]]) {
        (&self.t_s, &self.p_m)
    }

    /// The path's duration, s.
    pub fn duration_s(&self) -> f64 {
        self.t_s[self.t_s.len() - 1] - self.t_s[0]
    }

    /// The point and velocity at time `t` from the path's start (clamped to its ends).
    pub fn at(&self, t: f64) -> ([f64; 3], [f64; 3]) {
        let t = self.t_s[0] + t.clamp(0.0, self.duration_s());
        let k = self.t_s.partition_point(|&s| s <= t).clamp(1, self.t_s.len() - 1);
        let (t0, t1) = (self.t_s[k - 1], self.t_s[k]);
        let (a, b) = (self.p_m[k - 1], self.p_m[k]);
        let u = (t - t0) / (t1 - t0);
        (std::array::from_fn(|i| a[i] + u * (b[i] - a[i])), std::array::from_fn(|i| (b[i] - a[i]) / (t1 - t0)))
    }
}

/// A hand acting on a robot (see the module docs).
pub struct Hand {
    path: HandPath,
    params: HandParams,
    grabbed_at: Option<[f64; 3]>,
    noise: Normal<f64>,
    rng: ChaCha8Rng,
}

impl fmt::Debug for Hand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Hand").field("params", &self.params).field("grabbed_at", &self.grabbed_at).finish()
    }
}

/// What the hand does at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandAction {
    pub target_m: [f64; 3],
    pub force_n: [f64; 3],
}

impl Hand {
    pub fn new(path: HandPath, params: HandParams) -> Result<Self, HandError> {
        params.validate()?;
        let noise = Normal::new(0.0, params.noise_n).map_err(|_| HandError::Parameter {
            field: "noise_n",
            value: params.noise_n,
            expected: "finite, >= 0",
        })?;
        Ok(Self { path, params, grabbed_at: None, noise, rng: ChaCha8Rng::seed_from_u64(params.seed) })
    }

    /// How long the hand moves: the approach plus the path, s (it holds the last point after).
    pub fn duration_s(&self) -> f64 {
        self.params.approach_s + self.path.duration_s()
    }

    /// The force at time `t_s` since the hand grabbed, with the end effector at `ee_m` moving at
    /// `ee_v` (the first call grabs: its position starts the approach).
    pub fn act(&mut self, t_s: f64, ee_m: [f64; 3], ee_v: [f64; 3]) -> HandAction {
        let grabbed = *self.grabbed_at.get_or_insert(ee_m);
        let approach = self.params.approach_s;
        let (target, rate) = if t_s < approach {
            let (start, _) = self.path.at(0.0);
            let u = t_s / approach;
            let s = u * u * (3.0 - 2.0 * u);
            let ds = 6.0 * u * (1.0 - u) / approach;
            (
                std::array::from_fn(|i| grabbed[i] + s * (start[i] - grabbed[i])),
                std::array::from_fn(|i| ds * (start[i] - grabbed[i])),
            )
        } else {
            self.path.at(t_s - approach)
        };
        let (k, c) = (self.params.stiffness_n_per_m, self.params.damping_n_s_per_m);
        let force = std::array::from_fn(|i| {
            k * (target[i] - ee_m[i]) + c * (rate[i] - ee_v[i]) + self.noise.sample(&mut self.rng)
        });
        HandAction { target_m: target, force_n: force }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn path() -> HandPath {
        HandPath::from_csv("t_s,x_m,y_m,z_m,segment\n1.0,0,0,-0.2,soft\n2.0,0.1,0,-0.2,soft\n3.0,0.1,0,-0.2,stiff\n")
            .unwrap()
    }

    #[test]
    fn the_target_approaches_then_follows_the_path_and_holds_its_end() {
        let params = HandParams { noise_n: 0.0, approach_s: 0.5, ..HandParams::default() };
        let mut hand = Hand::new(path(), params).unwrap();
        let grab = [0.02, 0.0, -0.21];
        let a = hand.act(0.0, grab, [0.0; 3]);
        assert_eq!((a.target_m, a.force_n), (grab, [0.0; 3]));
        // Half way through the path's first leg, the target moves at 0.1 m/s along x.
        let a = hand.act(1.0, [0.05, 0.0, -0.2], [0.1, 0.0, 0.0]);
        assert!((a.target_m[0] - 0.05).abs() < 1e-12 && a.force_n[0].abs() < 1e-9, "{a:?}");
        // The pause: the target stands at x = 0.1; the end effector lagging 1 cm is pulled 3 N.
        let a = hand.act(2.0, [0.09, 0.0, -0.2], [0.0; 3]);
        assert!((a.force_n[0] - 3.0).abs() < 1e-9, "{a:?}");
        // After the path the hand holds its last point: still pulling back what strays.
        let a = hand.act(9.0, [0.1, 0.0, -0.19], [0.0; 3]);
        assert!((a.target_m[2] + 0.2).abs() < 1e-12 && (a.force_n[2] + 3.0).abs() < 1e-9, "{a:?}");
    }

    #[test]
    fn noise_is_seeded_and_bad_paths_are_refused() {
        let run = |seed| {
            let mut h = Hand::new(path(), HandParams { seed, ..HandParams::default() }).unwrap();
            (0..5).map(|k| h.act(2.0 + 0.1 * k as f64, [0.1, 0.0, -0.2], [0.0; 3]).force_n[1]).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
        assert!(run(3).iter().all(|f| f.abs() < 0.5));
        let err = HandPath::from_csv("t_s,x_m,y_m\n0,0,0\n").unwrap_err().to_string();
        assert!(err.contains("no `z_m` column"), "{err}");
        let err = HandPath::from_csv("t_s,x_m,y_m,z_m\n0,0,0,0\n0,1,0,0\n").unwrap_err().to_string();
        assert!(err.contains("does not increase"), "{err}");
        let err = HandPath::from_csv("t_s,x_m,y_m,z_m\n0,0,0,0\n1,x,0,0\n").unwrap_err().to_string();
        assert!(err.contains("line 3") && err.contains("`x`"), "{err}");
        assert!(Hand::new(path(), HandParams { stiffness_n_per_m: 0.0, ..HandParams::default() }).is_err());
    }
}
