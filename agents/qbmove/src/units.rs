//! Wire ticks and radians.
//!
//! The firmware keeps positions internally at 65536 ticks per revolution and puts them on the
//! wire shifted right by the sensor's resolution `res` (0..=8) and negated
//! (`cmd_get_measurements`: `-(pos >> res)`; `cmd_set_inputs`: `ref = -wire << res`), so
//! measurements and references share one wire convention and
//! `ticks = rad * 2^(15 - res) / pi`. The encoders are 12-bit (`interruptions.c:
//! encoder_reading`), so below `res = 4` the last bits of a measurement carry no information.

use std::f64::consts::PI;

/// A sensor's resolution setting `res`: wire ticks per revolution are `65536 >> res`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Resolution(u8);

impl Resolution {
    /// `res` in 0..=8 (`commands.h`), else `None`.
    pub fn new(res: u8) -> Option<Self> {
        (res <= 8).then_some(Self(res))
    }

    pub fn get(self) -> u8 {
        self.0
    }

    /// Wire ticks per radian, `2^(15 - res) / pi`.
    pub fn ticks_per_rad(self) -> f64 {
        f64::from(1u32 << (15 - self.0)) / PI
    }

    /// Radians of `ticks`.
    pub fn to_rad(self, ticks: i32) -> f64 {
        f64::from(ticks) / self.ticks_per_rad()
    }

    /// The nearest wire value of `rad`, saturated to `i16`.
    pub fn to_ticks(self, rad: f64) -> i16 {
        (rad * self.ticks_per_rad()).round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn ticks_and_radians() {
        let r1 = Resolution::new(1).unwrap();
        // res 1: 32768 ticks per revolution.
        assert_eq!(r1.to_ticks(PI), 16384);
        assert_eq!(r1.to_ticks(-PI / 2.0), -8192);
        assert!((r1.to_rad(16384) - PI).abs() < 1e-12);
        assert_eq!(r1.to_ticks(1e9), i16::MAX);
        assert!(Resolution::new(9).is_none());
    }
}
