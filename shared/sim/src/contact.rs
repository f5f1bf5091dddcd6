//! Contact with the environment as smooth force fields.
//!
//! A [`Wall`] is a rigid bar seen in the plane of motion: the half-plane `(p - origin) . n > 0`
//! (with `n` the unit normal pointing into the bar), touched by one probe point on one link. The
//! normal force follows Hunt-Crossley, `F = k delta^1.5 (1 + c delta')` for penetration
//! `delta > 0` (clamped at zero so the bar never pulls), which is C1 at first touch; it acts on
//! the probe along `-n`.

use crate::SimError;

/// The Hunt-Crossley normal force `F = k delta^1.5 (1 + c delta')` (N) at penetration `delta` (m)
/// and its rate (m/s), clamped at zero so a contact never pulls, with its slopes
/// `(dF/d delta, dF/d delta') = (1.5 k delta^0.5 (1 + c delta'), k c delta^1.5)` (N/m, N·s/m) for
/// the integrator's stability bound; `None` out of contact (`delta <= 0`). `k` in N/m^1.5, `c` in
/// s/m. The chain's walls and the Delta's obstacles share it.
#[inline]
pub fn hunt_crossley(k: f64, c: f64, delta: f64, rate: f64) -> Option<(f64, (f64, f64))> {
    if delta <= 0.0 {
        return None;
    }
    let root = delta.sqrt();
    let force = (k * delta * root * (1.0 + c * rate)).max(0.0);
    let slopes = ((1.5 * k * root * (1.0 + c * rate)).max(0.0), k * c * delta * root);
    Some((force, slopes))
}

/// A rigid bar touched by a point of one link.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Wall {
    /// The link carrying the probe point (0-based).
    pub link: usize,
    /// Distance of the probe point from that link's joint, along the link, m.
    pub probe_m: f64,
    /// A point on the bar's surface, world frame, m.
    pub origin_m: [f64; 2],
    /// Unit normal pointing into the bar.
    pub normal: [f64; 2],
    /// Hunt-Crossley stiffness `k`, N/m^1.5.
    pub stiffness_n_per_m1_5: f64,
    /// Hunt-Crossley damping `c`, s/m.
    pub damping_s_per_m: f64,
}

impl Wall {
    /// Checks the wall against a chain of `links` links.
    pub fn validate(&self, links: usize) -> Result<(), SimError> {
        if self.link >= links {
            return Err(SimError::InvalidParameter {
                what: format!("wall on link {} of a {links}-link chain", self.link),
                expected: "a link index below the number of links",
            });
        }
        let n = (self.normal[0].powi(2) + self.normal[1].powi(2)).sqrt();
        if (n - 1.0).abs() > 1e-9 {
            return Err(SimError::InvalidParameter {
                what: format!("wall normal with norm {n}"),
                expected: "a unit vector",
            });
        }
        if !(self.stiffness_n_per_m1_5 > 0.0 && self.damping_s_per_m >= 0.0) {
            return Err(SimError::InvalidParameter {
                what: "wall stiffness/damping".into(),
                expected: "stiffness > 0, damping >= 0",
            });
        }
        Ok(())
    }

    /// Normal force magnitude (N) for probe position `p` and velocity `v` (world frame).
    #[inline]
    pub fn normal_force(&self, p: [f64; 2], v: [f64; 2]) -> f64 {
        self.law(p, v).map_or(0.0, |(force, _)| force)
    }

    /// The slopes of the normal force at a probe in contact: `(dF/d delta, dF/d delta')` =
    /// `(1.5 k delta^0.5 (1 + c delta'), k c delta^1.5)` in N/m and N·s/m; `None` out of contact.
    /// The integrator's stability bound uses them.
    pub fn normal_slopes(&self, p: [f64; 2], v: [f64; 2]) -> Option<(f64, f64)> {
        self.law(p, v).map(|(_, slopes)| slopes)
    }

    /// [`hunt_crossley`] at the probe's penetration `(p - origin) . n` and its rate.
    #[inline]
    fn law(&self, p: [f64; 2], v: [f64; 2]) -> Option<(f64, (f64, f64))> {
        let delta = (p[0] - self.origin_m[0]) * self.normal[0] + (p[1] - self.origin_m[1]) * self.normal[1];
        let rate = v[0] * self.normal[0] + v[1] * self.normal[1];
        hunt_crossley(self.stiffness_n_per_m1_5, self.damping_s_per_m, delta, rate)
    }

    /// The wall a rotating link meets at joint angle `angle_rad` (absolute, from +x): a radial bar
    /// through the probe point's position at that angle, its normal along the direction of
    /// increasing angle. For a single link about the origin.
    pub fn radial(link: usize, probe_m: f64, angle_rad: f64, stiffness_n_per_m1_5: f64, damping_s_per_m: f64) -> Self {
        let (s, c) = angle_rad.sin_cos();
        Self {
            link,
            probe_m,
            origin_m: [probe_m * c, probe_m * s],
            normal: [-s, c],
            stiffness_n_per_m1_5,
            damping_s_per_m,
        }
    }
}
