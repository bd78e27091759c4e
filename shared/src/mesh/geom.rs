//! Small geometry helpers for the meshing hot path: a fast `atan2` and angle wrapping.

use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// Largest error of [`fast_atan2`] against `f32::atan2`, in radians (checked by a test).
#[cfg(test)]
pub(crate) const FAST_ATAN2_MAX_ERROR_RAD: f32 = 2e-5;

/// `atan2(y, x)` in `[-π, π]` by a degree-11 minimax polynomial, max error about 1e-5 rad
/// (0.0006°, far below a lidar's angular step). Branch-free so loops over points vectorise; several
/// times faster than `f32::atan2`, which matters here: it runs twice per point. `(0, 0)` gives 0.
#[inline]
pub(crate) fn fast_atan2(y: f32, x: f32) -> f32 {
    let abs_x = x.abs();
    let abs_y = y.abs();
    let max = abs_x.max(abs_y).max(f32::MIN_POSITIVE);
    let a = abs_x.min(abs_y) / max;
    let s = a * a;
    let mut angle = a
        * (0.999_977_26
            + s * (-0.332_623_47
                + s * (0.193_543_46
                    + s * (-0.116_432_87 + s * (0.052_653_32 + s * -0.011_721_2)))));
    angle = if abs_y > abs_x {
        FRAC_PI_2 - angle
    } else {
        angle
    };
    angle = if x < 0.0 { PI - angle } else { angle };
    angle.copysign(y)
}

/// `angle` wrapped into `[-π, π)`. Cheap for angles within a few turns (no `fmod`).
#[inline]
pub(crate) fn wrap_pi(angle: f32) -> f32 {
    let wrapped = wrap_two_pi(angle + PI) - PI;
    if wrapped >= PI {
        wrapped - TAU
    } else {
        wrapped
    }
}

/// `angle` wrapped into `[0, 2π)`. Cheap for angles within a few turns (no `fmod`).
#[inline]
pub(crate) fn wrap_two_pi(angle: f32) -> f32 {
    let mut wrapped = angle;
    if wrapped < 0.0 {
        wrapped += TAU;
    } else if wrapped >= TAU {
        wrapped -= TAU;
    }
    if !(0.0..TAU).contains(&wrapped) {
        wrapped = angle.rem_euclid(TAU);
        if wrapped >= TAU || wrapped.is_nan() {
            wrapped = 0.0;
        }
    }
    wrapped
}

/// Azimuth (`atan2(y, x)`) and elevation (`atan2(z, √(x² + y²))`) of a point seen from the
/// origin, in radians, and its range in metres.
#[inline]
pub(crate) fn spherical(p: [f32; 3]) -> (f32, f32, f32) {
    let horizontal_sq = p[0] * p[0] + p[1] * p[1];
    let horizontal = horizontal_sq.sqrt();
    let range = (horizontal_sq + p[2] * p[2]).sqrt();
    (fast_atan2(p[1], p[0]), fast_atan2(p[2], horizontal), range)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_matches_std() {
        let mut worst = 0.0f32;
        for i in 0..20_000 {
            let angle = (i as f32 / 20_000.0) * TAU - PI;
            for radius in [1e-3f32, 1.0, 250.0] {
                let (y, x) = (radius * angle.sin(), radius * angle.cos());
                let error = wrap_pi(fast_atan2(y, x) - y.atan2(x)).abs();
                worst = worst.max(error);
            }
        }
        assert!(
            worst < FAST_ATAN2_MAX_ERROR_RAD,
            "worst error {worst:e} rad"
        );
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
        assert!((fast_atan2(0.0, -1.0) - PI).abs() < 1e-6);
        assert!((fast_atan2(1.0, 0.0) - FRAC_PI_2).abs() < 1e-6);
    }

    #[test]
    fn wrapping_stays_in_range() {
        for angle in [
            -100.0f32,
            -10.0,
            -7.0,
            -PI,
            -1e-9,
            0.0,
            1e-9,
            PI,
            7.0,
            100.0,
            f32::NAN,
        ] {
            let w = wrap_pi(angle);
            assert!((-PI..PI).contains(&w), "{angle} -> {w}");
            let t = wrap_two_pi(angle);
            assert!((0.0..TAU).contains(&t), "{angle} -> {t}");
            if angle.is_finite() {
                assert!(
                    ((angle - w) / TAU).fract().abs() < 1e-4
                        || ((angle - w) / TAU).fract().abs() > 1.0 - 1e-4
                );
            }
        }
    }
}
