//! Zero-phase low-pass filtering: a 2nd-order Butterworth section (bilinear transform with
//! pre-warping) run forward then backward ("filtfilt"), so the result has no phase lag and an
//! amplitude response of |H|^2 (4th order, -6 dB at the cutoff). Ends are handled as in SciPy's
//! `filtfilt`: odd reflection about the end samples, with the filter state initialised to its
//! steady state for the first padded sample, so a constant or a ramp passes through unchanged.
//!
//! This is the "Q-filter" of iterative learning control (what real sensors call for): a
//! project choice on top of the paper.

/// A biquad in direct form II transposed, `b` over `a` with `a0 = 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    pub b: [f64; 3],
    pub a: [f64; 2],
}

impl Biquad {
    /// 2nd-order Butterworth low-pass with cutoff `cutoff_hz` at sample rate `1 / dt_s`.
    /// `cutoff_hz` must lie in (0, Nyquist).
    pub fn butterworth_lowpass(cutoff_hz: f64, dt_s: f64) -> Self {
        let k = (std::f64::consts::PI * cutoff_hz * dt_s).tan();
        let sqrt2 = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + sqrt2 * k + k * k);
        let b0 = k * k * norm;
        Self { b: [b0, 2.0 * b0, b0], a: [2.0 * (k * k - 1.0) * norm, (1.0 - sqrt2 * k + k * k) * norm] }
    }

    /// Runs the filter over `x` in place, starting from the steady state of a constant input equal
    /// to `x[0]`.
    fn run(&self, x: &mut [f64]) {
        let Some(&x0) = x.first() else { return };
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        // Steady state for constant input x0 (unit DC gain): z2 = (b2 - a2) x0, z1 = (b1 - a1) x0 + z2.
        let mut z2 = (b2 - a2) * x0;
        let mut z1 = (b1 - a1) * x0 + z2;
        for v in x.iter_mut() {
            let xin = *v;
            let y = b0 * xin + z1;
            z1 = b1 * xin - a1 * y + z2;
            z2 = b2 * xin - a2 * y;
            *v = y;
        }
    }
}

/// Zero-phase filtering of `x` (see the module docs). `pad` samples of odd reflection are added
/// at each end (clamped to `x.len() - 1`). Returns the filtered signal, same length as `x`.
pub fn filtfilt(filter: &Biquad, x: &[f64], pad: usize) -> Vec<f64> {
    let n = x.len();
    if n < 2 {
        return x.to_vec();
    }
    let pad = pad.min(n - 1);
    let mut ext = Vec::with_capacity(n + 2 * pad);
    let (first, last) = (x[0], x[n - 1]);
    ext.extend((1..=pad).rev().map(|i| 2.0 * first - x[i]));
    ext.extend_from_slice(x);
    ext.extend((1..=pad).map(|i| 2.0 * last - x[n - 1 - i]));
    filter.run(&mut ext);
    ext.reverse();
    filter.run(&mut ext);
    ext.reverse();
    ext.drain(..pad);
    ext.truncate(n);
    ext
}

/// Zero-phase Butterworth low-pass with cutoff `cutoff_hz`, padding three periods of the cutoff
/// (`3 / (cutoff dt)` samples, at least 9) at each end.
pub fn zero_phase_lowpass(x: &[f64], cutoff_hz: f64, dt_s: f64) -> Vec<f64> {
    let f = Biquad::butterworth_lowpass(cutoff_hz, dt_s);
    let pad = ((3.0 / (cutoff_hz * dt_s)).ceil() as usize).max(9);
    filtfilt(&f, x, pad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn passes_constants_and_ramps_unchanged() {
        let c = vec![0.3; 500];
        for v in zero_phase_lowpass(&c, 10.0, 1e-3) {
            assert_relative_eq!(v, 0.3, epsilon = 1e-12);
        }
        let ramp: Vec<f64> = (0..2000).map(|j| 0.1 + 2e-4 * j as f64).collect();
        let y = zero_phase_lowpass(&ramp, 10.0, 1e-3);
        for (a, b) in ramp.iter().zip(&y) {
            assert_relative_eq!(a, b, epsilon = 1e-8);
        }
    }

    #[test]
    fn has_no_phase_lag_and_attenuates_above_cutoff() {
        let dt = 1e-3;
        let n = 4000;
        let slow: Vec<f64> = (0..n).map(|j| (std::f64::consts::TAU * 1.0 * j as f64 * dt).sin()).collect();
        let fast: Vec<f64> = (0..n).map(|j| (std::f64::consts::TAU * 100.0 * j as f64 * dt).sin()).collect();
        let mixed: Vec<f64> = slow.iter().zip(&fast).map(|(a, b)| a + b).collect();
        let y = zero_phase_lowpass(&mixed, 10.0, dt);
        // Away from the ends, the 1 Hz part comes through with |H|^2 = 1 / (1 + 0.1^4)^1 and no lag.
        let gain = 1.0 / (1.0 + 0.1_f64.powi(4));
        for j in 500..3500 {
            assert!((y[j] - gain * slow[j]).abs() < 2e-3, "j = {j}: {} vs {}", y[j], slow[j]);
        }
    }

    #[test]
    fn dc_gain_is_one() {
        let f = Biquad::butterworth_lowpass(5.0, 1e-3);
        assert_relative_eq!((f.b.iter().sum::<f64>()) / (1.0 + f.a[0] + f.a[1]), 1.0, epsilon = 1e-12);
    }
}
