//! The joint's sensors as on a qbmove: a magnetic encoder with `bits` of resolution over one turn
//! (12 bits: steps of 2 pi / 4096 rad), optional seeded Gaussian noise before quantisation, and no
//! velocity sensor: velocity is the backward difference of the measured position passed through a
//! first-order low-pass filter with cutoff `velocity_cutoff_hz` (a "dirty derivative"
//! `s / (1 + s / w_c)`, discretised by backward Euler).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

/// Sensor settings of a joint (TOML `[robot.sensors]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Encoder resolution in bits per turn; `0` turns quantisation off. Default 12 (qbmove).
    #[serde(default = "SensorConfig::default_bits")]
    pub encoder_bits: u32,
    /// Cutoff of the velocity filter, Hz; `0` means the raw backward difference. Default 30 Hz.
    #[serde(default = "SensorConfig::default_cutoff")]
    pub velocity_cutoff_hz: f64,
    /// Standard deviation of Gaussian position noise added before quantisation, rad. Default 0.
    #[serde(default)]
    pub position_noise_rad: f64,
    /// Seed of the noise generator (joint `i` uses `seed + i`).
    #[serde(default)]
    pub seed: u64,
}

impl SensorConfig {
    fn default_bits() -> u32 {
        12
    }
    fn default_cutoff() -> f64 {
        30.0
    }

    /// Ideal sensors: no quantisation, no noise, raw derivative.
    pub fn ideal() -> Self {
        Self { encoder_bits: 0, velocity_cutoff_hz: 0.0, position_noise_rad: 0.0, seed: 0 }
    }

    /// Checks the settings, naming the offending field.
    pub fn validate(&self) -> Result<(), SensorError> {
        if self.encoder_bits > 31 {
            return Err(SensorError::Invalid { field: "encoder_bits", expected: "0..=31" });
        }
        if !(self.velocity_cutoff_hz.is_finite() && self.velocity_cutoff_hz >= 0.0) {
            return Err(SensorError::Invalid { field: "velocity_cutoff_hz", expected: "a finite value >= 0" });
        }
        if !(self.position_noise_rad.is_finite() && self.position_noise_rad >= 0.0) {
            return Err(SensorError::Invalid { field: "position_noise_rad", expected: "a finite value >= 0" });
        }
        Ok(())
    }

    /// Encoder step, rad (0 when quantisation is off).
    pub fn resolution_rad(&self) -> f64 {
        if self.encoder_bits == 0 {
            0.0
        } else {
            std::f64::consts::TAU / f64::from(2u32.pow(self.encoder_bits))
        }
    }
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self { encoder_bits: 12, velocity_cutoff_hz: 30.0, position_noise_rad: 0.0, seed: 0 }
    }
}

/// Invalid sensor settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensorError {
    #[error("invalid sensor setting `{field}`: expected {expected}")]
    Invalid { field: &'static str, expected: &'static str },
}

/// A joint's position encoder: optional seeded Gaussian noise, then quantisation. It lives where
/// the hardware is (the plant node in a fleet).
#[derive(Debug, Clone)]
pub struct Encoder {
    step_rad: f64,
    noise: Option<Normal<f64>>,
    seed: u64,
    joint: u64,
    rng: ChaCha8Rng,
}

impl Encoder {
    /// The encoder of joint `joint`.
    pub fn new(config: &SensorConfig, joint: usize) -> Self {
        let noise = (config.position_noise_rad > 0.0)
            .then(|| Normal::new(0.0, config.position_noise_rad).expect("validated std dev"));
        Self {
            step_rad: config.resolution_rad(),
            noise,
            seed: config.seed,
            joint: joint as u64,
            rng: ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(joint as u64)),
        }
    }

    /// Reads the encoder at true position `q_true`, rad.
    #[inline]
    pub fn read(&mut self, q_true: f64) -> f64 {
        let q = match &self.noise {
            Some(n) => q_true + n.sample(&mut self.rng),
            None => q_true,
        };
        if self.step_rad > 0.0 {
            (q / self.step_rad).round() * self.step_rad
        } else {
            q
        }
    }

    /// Restarts the noise sequence for `episode` (e.g. a trial number), so that the noise of a
    /// trial depends only on the seed, the episode and the joint, not on what ran before.
    pub fn reseed(&mut self, episode: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ episode.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        rng.set_stream(self.joint);
        self.rng = rng;
    }
}

/// Velocity from measured positions: backward difference through a first-order low-pass. It
/// lives with the joint's controller (the agent in a fleet).
#[derive(Debug, Clone)]
pub struct VelocityFilter {
    alpha: f64,
    dt_s: f64,
    prev_q: f64,
    velocity: f64,
}

impl VelocityFilter {
    /// The filter of `config` at sample period `dt_s`.
    pub fn new(config: &SensorConfig, dt_s: f64) -> Self {
        let alpha = if config.velocity_cutoff_hz > 0.0 {
            let wc = std::f64::consts::TAU * config.velocity_cutoff_hz;
            dt_s * wc / (1.0 + dt_s * wc)
        } else {
            1.0
        };
        Self { alpha, dt_s, prev_q: 0.0, velocity: 0.0 }
    }

    /// Starts at rest at measured position `q`; the velocity estimate is 0.
    pub fn reset(&mut self, q: f64) -> f64 {
        self.prev_q = q;
        self.velocity = 0.0;
        0.0
    }

    /// The velocity estimate (rad/s) after the next measured position `q`, one period later.
    #[inline]
    pub fn update(&mut self, q: f64) -> f64 {
        let raw = (q - self.prev_q) / self.dt_s;
        self.velocity += self.alpha * (raw - self.velocity);
        self.prev_q = q;
        self.velocity
    }
}

/// One joint's encoder and velocity estimator together, stateful across ticks of a trial (the
/// in-process runner; a fleet splits them between the plant node and the agent).
#[derive(Debug, Clone)]
pub struct JointSensor {
    encoder: Encoder,
    filter: VelocityFilter,
}

impl JointSensor {
    /// The sensor of joint `joint` sampled every `dt_s` seconds.
    pub fn new(config: &SensorConfig, joint: usize, dt_s: f64) -> Self {
        Self { encoder: Encoder::new(config, joint), filter: VelocityFilter::new(config, dt_s) }
    }

    /// See [`Encoder::reseed`].
    pub fn reseed(&mut self, episode: u64) {
        self.encoder.reseed(episode);
    }

    /// Starts a trial with the joint at rest at `q_true`; returns the first measurement
    /// `(q, q')` with `q' = 0`.
    pub fn reset(&mut self, q_true: f64) -> (f64, f64) {
        let q = self.encoder.read(q_true);
        (q, self.filter.reset(q))
    }

    /// Measures the joint one control period after the previous measurement: `(q, q')` in rad, rad/s.
    pub fn measure(&mut self, q_true: f64) -> (f64, f64) {
        let q = self.encoder.read(q_true);
        (q, self.filter.update(q))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn twelve_bit_quantisation() {
        let c = SensorConfig::default();
        assert_relative_eq!(c.resolution_rad(), std::f64::consts::TAU / 4096.0);
        let mut s = JointSensor::new(&c, 0, 1e-3);
        let (q, _) = s.reset(0.0008);
        assert_relative_eq!(q, c.resolution_rad()); // 0.0008 rounds to one step (1.534e-3)
        let (q, _) = s.reset(0.0007);
        assert_eq!(q, 0.0);
    }

    #[test]
    fn filtered_derivative_tracks_a_ramp() {
        let c = SensorConfig { encoder_bits: 0, ..Default::default() };
        let dt = 1e-3;
        let mut s = JointSensor::new(&c, 0, dt);
        s.reset(0.0);
        let mut v = 0.0;
        for j in 1..=1000 {
            v = s.measure(0.5 * j as f64 * dt).1;
        }
        assert_relative_eq!(v, 0.5, epsilon = 1e-9);
    }

    #[test]
    fn noise_is_seeded() {
        let c = SensorConfig { position_noise_rad: 1e-3, seed: 7, ..Default::default() };
        let run = || {
            let mut s = JointSensor::new(&c, 1, 1e-3);
            (0..50).map(|_| s.measure(0.1).0).collect::<Vec<_>>()
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn reseeding_makes_episodes_independent_of_history() {
        let c = SensorConfig { position_noise_rad: 1e-3, seed: 7, ..Default::default() };
        let mut a = JointSensor::new(&c, 0, 1e-3);
        let mut b = JointSensor::new(&c, 0, 1e-3);
        for _ in 0..123 {
            a.measure(0.1);
        }
        a.reseed(5);
        b.reseed(5);
        let xa: Vec<f64> = (0..20).map(|_| a.measure(0.1).0).collect();
        let xb: Vec<f64> = (0..20).map(|_| b.measure(0.1).0).collect();
        assert_eq!(xa, xb);
        b.reseed(6);
        let xc: Vec<f64> = (0..20).map(|_| b.measure(0.1).0).collect();
        assert_ne!(xa, xc);
    }

    #[test]
    fn rejects_bad_settings() {
        let c = SensorConfig { velocity_cutoff_hz: -1.0, ..Default::default() };
        assert!(c.validate().is_err());
    }
}
