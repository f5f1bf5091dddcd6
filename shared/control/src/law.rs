//! Online control laws, evaluated once per control tick from the joint's own measurements.
//!
//! - [`OnlineLaw`]: Algorithm 1's `r^k(t) = r_ff^k(t) + K_on(t) e^k(t)` (24).
//! - [`PiiController`]: the paper's high-gain feedback-only baseline (28),
//!   `r = 2 xi + integral(2 xi + integral(0.3 xi))`, `xi = qhat - q`.

use crate::JointGains;
use pliant_model::SampledProfile;

/// A per-joint controller stepped once per control tick `j`.
pub trait JointController {
    /// The motor reference `r` (rad) at sample `j` from the measured `q` (rad) and `q'` (rad/s).
    fn command(&mut self, j: usize, q: f64, qd: f64) -> f64;
    /// The feedforward part of the command at sample `j` (rad); `r - feedforward` is the feedback.
    fn feedforward(&self, j: usize) -> f64;
}

/// The online law (24) at one sample: `r = r_ff + K_pon (qhat - q) + K_don (qhat' - q')`, rad.
/// The one formula every runtime uses (in process, the joint agent), so results agree bit for bit.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn online_command(r_ff: f64, kp_on: f64, kd_on: f64, qhat: f64, qhat_rate: f64, q: f64, qd: f64) -> f64 {
    r_ff + kp_on * (qhat - q) + kd_on * (qhat_rate - qd)
}

/// `r = r_ff + K_pon (qhat - q) + K_don (qhat' - q')`.
#[derive(Debug, Clone, Copy)]
pub struct OnlineLaw<'a> {
    pub table: &'a [f64],
    pub gains: &'a JointGains,
    pub qhat: &'a SampledProfile,
}

impl JointController for OnlineLaw<'_> {
    #[inline]
    fn command(&mut self, j: usize, q: f64, qd: f64) -> f64 {
        online_command(
            self.table[j],
            self.gains.kp_on[j],
            self.gains.kd_on[j],
            self.qhat.value[j],
            self.qhat.rate[j],
            q,
            qd,
        )
    }

    #[inline]
    fn feedforward(&self, j: usize) -> f64 {
        self.table[j]
    }
}

/// Gains of the PII controller (28), `r = kp xi + integral(ki xi + integral(kii xi))`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PiiGains {
    /// Proportional, rad/rad.
    pub kp: f64,
    /// First integral, 1/s.
    pub ki: f64,
    /// Second integral, 1/s².
    pub kii: f64,
}

impl PiiGains {
    /// The gains (28) as the paper writes them: 2, 2, 0.3.
    pub const PAPER: PiiGains = PiiGains { kp: 2.0, ki: 2.0, kii: 0.3 };

    /// All three gains times `scale` (the shape of (28) kept).
    pub fn scaled(self, scale: f64) -> PiiGains {
        PiiGains { kp: self.kp * scale, ki: self.ki * scale, kii: self.kii * scale }
    }
}

/// The PII controller (28) with forward-Euler integrators at the control period.
#[derive(Debug, Clone)]
pub struct PiiController<'a> {
    qhat: &'a SampledProfile,
    dt_s: f64,
    pub gains: PiiGains,
    inner: f64,
    outer: f64,
}

impl<'a> PiiController<'a> {
    /// A PII with `gains`, integrators at zero.
    pub fn new(qhat: &'a SampledProfile, dt_s: f64, gains: PiiGains) -> Self {
        Self { qhat, dt_s, gains, inner: 0.0, outer: 0.0 }
    }

    /// The paper's gains (2, 2, 0.3).
    pub fn paper(qhat: &'a SampledProfile, dt_s: f64) -> Self {
        Self::new(qhat, dt_s, PiiGains::PAPER)
    }
}

impl JointController for PiiController<'_> {
    fn command(&mut self, j: usize, q: f64, _qd: f64) -> f64 {
        let xi = self.qhat.value[j] - q;
        self.inner += self.gains.kii * xi * self.dt_s;
        self.outer += (self.gains.ki * xi + self.inner) * self.dt_s;
        self.gains.kp * xi + self.outer
    }

    fn feedforward(&self, _j: usize) -> f64 {
        0.0
    }
}
