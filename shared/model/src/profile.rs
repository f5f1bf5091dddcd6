//! Time profiles: references `qhat(t)` (rad) and stiffness inputs `d(t)` (rad), with their first
//! and second time derivatives, sampled on the fixed control grid `t_j = j dt`.

/// The fixed control grid of a trial: samples `t_j = j * dt_s` for `j = 0..len` (half-open
/// interval `[0, len * dt_s)`). The command computed at `t_j` is held until `t_{j+1}`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Grid {
    /// Control period, s.
    pub dt_s: f64,
    /// Number of samples (control ticks) in a trial.
    pub len: usize,
}

impl Grid {
    /// The grid covering `[0, duration_s)` at period `dt_s` (the sample count is rounded).
    pub fn new(duration_s: f64, dt_s: f64) -> Self {
        let len = (duration_s / dt_s).round().max(1.0) as usize;
        Self { dt_s, len }
    }

    /// Time of sample `j`, s.
    #[inline]
    pub fn time(&self, j: usize) -> f64 {
        j as f64 * self.dt_s
    }

    /// Trial duration `len * dt_s`, s.
    pub fn duration(&self) -> f64 {
        self.len as f64 * self.dt_s
    }

    /// All sample times, s.
    pub fn times(&self) -> Vec<f64> {
        (0..self.len).map(|j| self.time(j)).collect()
    }
}

/// A profile's value and derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProfilePoint {
    pub value: f64,
    pub rate: f64,
    pub accel: f64,
}

/// A profile sampled on a [`Grid`]: value, first and second derivatives per sample.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SampledProfile {
    pub value: Vec<f64>,
    pub rate: Vec<f64>,
    pub accel: Vec<f64>,
}

impl SampledProfile {
    /// Samples any time function on `grid`.
    pub fn from_fn(grid: &Grid, f: impl Fn(f64) -> ProfilePoint) -> Self {
        let mut out = Self {
            value: Vec::with_capacity(grid.len),
            rate: Vec::with_capacity(grid.len),
            accel: Vec::with_capacity(grid.len),
        };
        for j in 0..grid.len {
            let p = f(grid.time(j));
            out.value.push(p.value);
            out.rate.push(p.rate);
            out.accel.push(p.accel);
        }
        out
    }

    /// A profile from its samples at period `dt_s`, the derivatives by central differences
    /// (one-sided at the ends): for values given only as samples, e.g. a planned `d(t)`.
    pub fn from_samples(value: Vec<f64>, dt_s: f64) -> Self {
        let diff = |v: &[f64]| -> Vec<f64> {
            let n = v.len();
            (0..n)
                .map(|j| match (j, n) {
                    (_, 0 | 1) => 0.0,
                    (0, _) => (v[1] - v[0]) / dt_s,
                    (j, n) if j == n - 1 => (v[n - 1] - v[n - 2]) / dt_s,
                    (j, _) => (v[j + 1] - v[j - 1]) / (2.0 * dt_s),
                })
                .collect()
        };
        let rate = diff(&value);
        let accel = diff(&rate);
        Self { value, rate, accel }
    }

    pub fn len(&self) -> usize {
        self.value.len()
    }
    pub fn is_empty(&self) -> bool {
        self.value.is_empty()
    }
}

/// A time profile.
#[derive(Debug, Clone, PartialEq)]
pub enum Profile {
    /// `value` for all t.
    Constant(f64),
    /// `sum_i c_i t^i` (coefficients from the constant term up; the paper's Experiment 1).
    Polynomial(Vec<f64>),
    /// `offset + amplitude * cos(omega t + phase)` (the paper's Experiments 2 and 3).
    Cosine { amplitude: f64, omega_rad_per_s: f64, phase_rad: f64, offset: f64 },
    /// A natural cubic spline through sampled points: continuous value, rate and acceleration.
    Table(CubicSpline),
}

impl Profile {
    /// Value and derivatives at time `t` (s).
    pub fn eval(&self, t: f64) -> ProfilePoint {
        match self {
            Self::Constant(v) => ProfilePoint { value: *v, rate: 0.0, accel: 0.0 },
            Self::Polynomial(c) => {
                // Horner for p, p', p''.
                let (mut p, mut dp, mut ddp) = (0.0, 0.0, 0.0);
                for &ci in c.iter().rev() {
                    ddp = ddp * t + 2.0 * dp;
                    dp = dp * t + p;
                    p = p * t + ci;
                }
                ProfilePoint { value: p, rate: dp, accel: ddp }
            }
            Self::Cosine { amplitude, omega_rad_per_s: w, phase_rad, offset } => {
                let arg = w * t + phase_rad;
                ProfilePoint {
                    value: offset + amplitude * arg.cos(),
                    rate: -amplitude * w * arg.sin(),
                    accel: -amplitude * w * w * arg.cos(),
                }
            }
            Self::Table(s) => s.eval(t),
        }
    }

    /// Samples the profile on `grid`.
    pub fn sample(&self, grid: &Grid) -> SampledProfile {
        SampledProfile::from_fn(grid, |t| self.eval(t))
    }
}

/// Errors building a [`CubicSpline`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("a table needs at least 2 rows, got {0}")]
    TooShort(usize),
    #[error("time and value columns differ in length ({times} vs {values})")]
    LengthMismatch { times: usize, values: usize },
    #[error("time column not strictly increasing at row {row} (t = {t} after {previous})")]
    NotIncreasing { row: usize, t: f64, previous: f64 },
    #[error("non-finite number at row {row}")]
    NonFinite { row: usize },
}

/// Natural cubic spline through `(t_i, y_i)`; outside the table it holds the end value with zero
/// derivatives (a sampled reference is taken to be at rest beyond its ends).
#[derive(Debug, Clone, PartialEq)]
pub struct CubicSpline {
    t: Vec<f64>,
    y: Vec<f64>,
    /// Second derivatives at the knots.
    m: Vec<f64>,
}

impl CubicSpline {
    /// Builds the spline; rows are numbered from 0 in errors.
    pub fn new(t: Vec<f64>, y: Vec<f64>) -> Result<Self, TableError> {
        if t.len() != y.len() {
            return Err(TableError::LengthMismatch { times: t.len(), values: y.len() });
        }
        let n = t.len();
        if n < 2 {
            return Err(TableError::TooShort(n));
        }
        for i in 0..n {
            if !t[i].is_finite() || !y[i].is_finite() {
                return Err(TableError::NonFinite { row: i });
            }
            if i > 0 && t[i] <= t[i - 1] {
                return Err(TableError::NotIncreasing { row: i, t: t[i], previous: t[i - 1] });
            }
        }
        // Tridiagonal system for the interior second derivatives (Thomas algorithm), m_0 = m_n-1 = 0.
        let mut m = vec![0.0; n];
        if n > 2 {
            let k = n - 2;
            let mut diag = vec![0.0; k];
            let mut rhs = vec![0.0; k];
            let mut upper = vec![0.0; k];
            for i in 1..n - 1 {
                let h0 = t[i] - t[i - 1];
                let h1 = t[i + 1] - t[i];
                diag[i - 1] = 2.0 * (h0 + h1);
                upper[i - 1] = h1;
                rhs[i - 1] = 6.0 * ((y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0);
            }
            for i in 1..k {
                let lower = t[i + 1] - t[i]; // h_{i} below the diagonal of row i
                let w = lower / diag[i - 1];
                diag[i] -= w * upper[i - 1];
                rhs[i] -= w * rhs[i - 1];
            }
            m[k] = rhs[k - 1] / diag[k - 1];
            for i in (0..k - 1).rev() {
                m[i + 1] = (rhs[i] - upper[i] * m[i + 2]) / diag[i];
            }
        }
        Ok(Self { t, y, m })
    }

    /// First and last knot times, s.
    pub fn span(&self) -> (f64, f64) {
        (self.t[0], self.t[self.t.len() - 1])
    }

    /// Value and derivatives at `t`.
    pub fn eval(&self, t: f64) -> ProfilePoint {
        let n = self.t.len();
        if t < self.t[0] {
            return ProfilePoint { value: self.y[0], rate: 0.0, accel: 0.0 };
        }
        if t > self.t[n - 1] {
            return ProfilePoint { value: self.y[n - 1], rate: 0.0, accel: 0.0 };
        }
        let i = (self.t.partition_point(|&ti| ti <= t).max(1) - 1).min(n - 2);
        let h = self.t[i + 1] - self.t[i];
        let a = (self.t[i + 1] - t) / h;
        let b = (t - self.t[i]) / h;
        let (m0, m1) = (self.m[i], self.m[i + 1]);
        let value = a * self.y[i] + b * self.y[i + 1] + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * h * h / 6.0;
        let rate =
            (self.y[i + 1] - self.y[i]) / h - (3.0 * a * a - 1.0) / 6.0 * h * m0 + (3.0 * b * b - 1.0) / 6.0 * h * m1;
        let accel = a * m0 + b * m1;
        ProfilePoint { value, rate, accel }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn paper_polynomial_reaches_the_target() {
        // Experiment 1: 0.074 t^5 - 0.393 t^4 + 0.589 t^3 goes from 0 to about pi/4 in 2 s.
        let p = Profile::Polynomial(vec![0.0, 0.0, 0.0, 0.589, -0.393, 0.074]);
        let end = p.eval(2.0);
        assert_relative_eq!(end.value, 0.792, epsilon = 1e-12);
        assert_relative_eq!(end.rate, 5.0 * 0.074 * 16.0 - 4.0 * 0.393 * 8.0 + 3.0 * 0.589 * 4.0, epsilon = 1e-12);
        let mid = p.eval(1.0);
        assert_relative_eq!(mid.accel, 20.0 * 0.074 - 12.0 * 0.393 + 6.0 * 0.589, epsilon = 1e-12);
    }

    #[test]
    fn cosine_derivatives_are_consistent() {
        let p = Profile::Cosine { amplitude: 0.3, omega_rad_per_s: 2.0, phase_rad: 0.1, offset: 0.2 };
        let h = 1e-5;
        for &t in &[0.0, 0.7, 3.1] {
            let fd = (p.eval(t + h).value - p.eval(t - h).value) / (2.0 * h);
            assert_relative_eq!(fd, p.eval(t).rate, epsilon = 1e-8);
            let fdd = (p.eval(t + h).rate - p.eval(t - h).rate) / (2.0 * h);
            assert_relative_eq!(fdd, p.eval(t).accel, epsilon = 1e-8);
        }
    }

    #[test]
    fn spline_interpolates_and_has_consistent_derivatives() {
        let t: Vec<f64> = (0..=200).map(|i| i as f64 * 0.01).collect();
        let y: Vec<f64> = t.iter().map(|t| (2.0 * t).sin()).collect();
        let s = CubicSpline::new(t.clone(), y.clone()).unwrap();
        for i in 0..t.len() {
            assert_relative_eq!(s.eval(t[i] + 1e-15).value, y[i], epsilon = 1e-12);
        }
        // Interior derivatives match the underlying function closely.
        let p = s.eval(1.005);
        assert_relative_eq!(p.value, (2.01_f64).sin(), epsilon = 1e-8);
        assert_relative_eq!(p.rate, 2.0 * (2.01_f64).cos(), epsilon = 1e-5);
        assert_relative_eq!(p.accel, -4.0 * (2.01_f64).sin(), epsilon = 1e-2);
        let h = 1e-6;
        let fd = (s.eval(1.3 + h).value - s.eval(1.3 - h).value) / (2.0 * h);
        assert_relative_eq!(fd, s.eval(1.3).rate, epsilon = 1e-7);
    }

    #[test]
    fn spline_rejects_bad_tables() {
        assert_eq!(CubicSpline::new(vec![0.0], vec![1.0]), Err(TableError::TooShort(1)));
        assert!(matches!(
            CubicSpline::new(vec![0.0, 0.2, 0.1], vec![0.0; 3]),
            Err(TableError::NotIncreasing { row: 2, .. })
        ));
        assert!(matches!(CubicSpline::new(vec![0.0, 1.0], vec![0.0]), Err(TableError::LengthMismatch { .. })));
    }

    #[test]
    fn grid_is_half_open() {
        let g = Grid::new(2.0, 1e-3);
        assert_eq!(g.len, 2000);
        assert_relative_eq!(g.time(g.len - 1), 1.999, epsilon = 1e-12);
    }
}
