//! The distortion maps in normalized image coordinates (`x/z`, `y/z`): forward map, its Jacobian,
//! its inverse, and the radius up to which the forward map is one-to-one.

use std::cell::RefCell;
use std::f64::consts::FRAC_PI_2;

use glam::DVec2;

use super::Distortion;

/// Iteration cap of the 2-D Newton solve in [`Distortion::undistort`]; from the radial initial
/// guess it converges in 2–5 steps, so hitting the cap means it is not converging.
const MAX_NEWTON_ITERATIONS: usize = 20;
/// Iteration cap of the safeguarded 1-D solves (Newton with bisection fallback).
const MAX_RADIAL_ITERATIONS: usize = 200;
/// Residual accepted by [`Distortion::undistort`], relative to `1 + |distorted|` (normalized units;
/// about 1e-10 px at a 1000 px focal length).
const UNDISTORT_TOLERANCE: f64 = 1e-13;

/// Samples of the monotonicity scan in [`Distortion::max_valid_radius`]: about 0.18° apart in field
/// angle, so a fold narrower than that could be missed (no real lens calibration has one).
const MONOTONICITY_SCAN_SAMPLES: usize = 512;
/// Pinhole-type models (`plumb_bob`, `rational_polynomial`) are scanned up to this field angle…
const PINHOLE_SCAN_MAX_FIELD_ANGLE_RAD: f64 = 89.9 * std::f64::consts::PI / 180.0;
/// …plus one sample at this undistorted radius, so that a fold further out (the leading
/// coefficient negative) is still found by bisection.
const PINHOLE_FAR_RADIUS: f64 = 1e6;

/// Below this undistorted radius the equidistant scale `θ_d / r` is replaced by its limit.
const EQUIDISTANT_SMALL_RADIUS: f64 = 1e-8;

impl Distortion {
    /// The distortion map: undistorted normalized coordinates `(x/z, y/z)` to distorted ones.
    ///
    /// This is the raw polynomial of each model (OpenCV's formulas), with no validity check: beyond
    /// [`Self::max_valid_radius`] it folds back and the result is meaningless. For
    /// [`Distortion::Equidistant`] the input is still `(x/z, y/z)`, with `θ = atan(r)`.
    #[inline]
    pub fn distort(&self, normalized: DVec2) -> DVec2 {
        let (x, y) = (normalized.x, normalized.y);
        match *self {
            Distortion::None => normalized,
            Distortion::PlumbBob { p1, p2, .. } | Distortion::RationalPolynomial { p1, p2, .. } => {
                let radial = self.radial_factor(x * x + y * y);
                radial_tangential(x, y, radial, p1, p2)
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = (x * x + y * y).sqrt();
                let (scale, _) = equidistant_scale(r, [k1, k2, k3, k4]);
                normalized * scale
            }
        }
    }

    /// [`Self::distort`] and its Jacobian, row-major:
    /// `jacobian[i][j] = ∂distorted_i / ∂normalized_j`.
    #[inline]
    pub fn distort_with_jacobian(&self, normalized: DVec2) -> (DVec2, [[f64; 2]; 2]) {
        let (x, y) = (normalized.x, normalized.y);
        match *self {
            Distortion::None => (normalized, [[1.0, 0.0], [0.0, 1.0]]),
            Distortion::PlumbBob { p1, p2, .. } | Distortion::RationalPolynomial { p1, p2, .. } => {
                let (radial, radial_ds) = self.radial_factor_with_derivative(x * x + y * y);
                radial_tangential_with_jacobian(x, y, radial, radial_ds, p1, p2)
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let r = (x * x + y * y).sqrt();
                let (scale, scale_dr_over_r) = equidistant_scale(r, [k1, k2, k3, k4]);
                // d(x·S(r))/dx = S + x·S'(r)·x/r.
                let cross = x * y * scale_dr_over_r;
                let jacobian = [
                    [scale + x * x * scale_dr_over_r, cross],
                    [cross, scale + y * y * scale_dr_over_r],
                ];
                (normalized * scale, jacobian)
            }
        }
    }

    /// The inverse of [`Self::distort`]: distorted normalized coordinates to undistorted ones.
    ///
    /// A 1-D solve of the radial part gives the initial guess, then Newton's method with the
    /// analytic Jacobian (at most 20 steps) takes in the tangential terms. `None` when it does not
    /// converge, when the solution lies beyond [`Self::max_valid_radius`] (no undistorted point
    /// maps there without folding), or when the input is not finite.
    pub fn undistort(&self, distorted: DVec2) -> Option<DVec2> {
        if !distorted.is_finite() {
            return None;
        }
        if let Distortion::None = self {
            return Some(distorted);
        }
        let max_radius = self.max_valid_radius();
        if max_radius.is_nan() {
            return None;
        }
        match *self {
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                undistort_equidistant(distorted, [k1, k2, k3, k4], max_radius)
            }
            _ => self.undistort_radial_tangential(distorted, max_radius),
        }
    }

    /// The largest undistorted normalized radius `r = √((x/z)² + (y/z)²)` up to which the radial
    /// distortion map is strictly increasing, so [`Self::distort`] is one-to-one inside it
    /// (`f64::INFINITY` when it never folds; `NaN`, which rejects every point, for non-finite
    /// coefficients).
    ///
    /// Radial polynomials fitted to an image fold back beyond its corners; without this limit a
    /// point far off-axis would land as a ghost inside the image. The tangential terms are not
    /// part of the test (they are small wherever the radial map is sound).
    ///
    /// Found by scanning the sign of `d r_distorted / d r` (and, for `rational_polynomial`, of the
    /// denominator) over the field angle and bisecting the first sign change: up to 89.9° plus one
    /// sample at `r = 1e6` for the pinhole-type models (so a fold beyond 89.9° is found too), and
    /// up to 90° for `equidistant` (whose `θ = atan r`). The scan takes about 10 µs, so the
    /// result is memoized per thread for the last few distortions seen: calling this per
    /// projected point costs a few nanoseconds.
    pub fn max_valid_radius(&self) -> f64 {
        match self {
            Distortion::None => f64::INFINITY,
            _ => cached_max_valid_radius(self),
        }
    }

    /// The coefficients in ROS `CameraInfo.D` order (empty for [`Distortion::None`]).
    pub fn coefficients(&self) -> Vec<f64> {
        match *self {
            Distortion::None => Vec::new(),
            Distortion::PlumbBob { k1, k2, p1, p2, k3 } => vec![k1, k2, p1, p2, k3],
            Distortion::RationalPolynomial {
                k1,
                k2,
                p1,
                p2,
                k3,
                k4,
                k5,
                k6,
            } => vec![k1, k2, p1, p2, k3, k4, k5, k6],
            Distortion::Equidistant { k1, k2, k3, k4 } => vec![k1, k2, k3, k4],
        }
    }

    /// The ROS `CameraInfo.distortion_model` name (`plumb_bob` for [`Distortion::None`], with an
    /// all-zero or empty `D`, which is what ROS drivers publish for an undistorted camera).
    pub fn ros_model_name(&self) -> &'static str {
        match self {
            Distortion::None | Distortion::PlumbBob { .. } => "plumb_bob",
            Distortion::RationalPolynomial { .. } => "rational_polynomial",
            Distortion::Equidistant { .. } => "equidistant",
        }
    }

    fn is_finite(&self) -> bool {
        self.coefficients().iter().all(|c| c.is_finite())
    }

    /// The radial part of the pinhole-type models at `s = r²`: `R = r_distorted / r` (before the
    /// tangential terms). The identity for the other models (not used for them).
    #[inline]
    fn radial_factor(&self, s: f64) -> f64 {
        match *self {
            Distortion::PlumbBob { k1, k2, k3, .. } => 1.0 + s * (k1 + s * (k2 + s * k3)),
            Distortion::RationalPolynomial {
                k1,
                k2,
                k3,
                k4,
                k5,
                k6,
                ..
            } => (1.0 + s * (k1 + s * (k2 + s * k3))) / (1.0 + s * (k4 + s * (k5 + s * k6))),
            Distortion::None | Distortion::Equidistant { .. } => 1.0,
        }
    }

    /// [`Self::radial_factor`] and its derivative by `s`.
    #[inline]
    fn radial_factor_with_derivative(&self, s: f64) -> (f64, f64) {
        match *self {
            Distortion::PlumbBob { k1, k2, k3, .. } => (
                1.0 + s * (k1 + s * (k2 + s * k3)),
                k1 + s * (2.0 * k2 + s * 3.0 * k3),
            ),
            Distortion::RationalPolynomial {
                k1,
                k2,
                k3,
                k4,
                k5,
                k6,
                ..
            } => {
                let numerator = 1.0 + s * (k1 + s * (k2 + s * k3));
                let denominator = 1.0 + s * (k4 + s * (k5 + s * k6));
                let radial = numerator / denominator;
                let numerator_ds = k1 + s * (2.0 * k2 + s * 3.0 * k3);
                let denominator_ds = k4 + s * (2.0 * k5 + s * 3.0 * k6);
                (
                    radial,
                    (numerator_ds - radial * denominator_ds) / denominator,
                )
            }
            Distortion::None | Distortion::Equidistant { .. } => (1.0, 0.0),
        }
    }

    /// True where the radial map is strictly increasing at field angle `theta_rad`.
    fn is_radially_increasing_at(&self, theta_rad: f64) -> bool {
        match *self {
            Distortion::None => true,
            Distortion::PlumbBob { .. } | Distortion::RationalPolynomial { .. } => {
                let s = theta_rad.tan().powi(2);
                // A pole of the rational model ends the valid region too.
                if let Distortion::RationalPolynomial { k4, k5, k6, .. } = *self
                    && 1.0 + s * (k4 + s * (k5 + s * k6)) <= 0.0
                {
                    return false;
                }
                // d/dr [r R(r²)] = R + 2 s dR/ds.
                let (radial, radial_ds) = self.radial_factor_with_derivative(s);
                radial + 2.0 * s * radial_ds > 0.0
            }
            Distortion::Equidistant { k1, k2, k3, k4 } => {
                let t = theta_rad * theta_rad;
                // d/dθ [θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)].
                1.0 + t * (3.0 * k1 + t * (5.0 * k2 + t * (7.0 * k3 + t * 9.0 * k4))) > 0.0
            }
        }
    }

    /// The uncached computation behind [`Self::max_valid_radius`].
    pub(super) fn compute_max_valid_radius(&self) -> f64 {
        if !self.is_finite() {
            return f64::NAN;
        }
        let (scan_end_rad, far_sample_rad) = match self {
            Distortion::None => return f64::INFINITY,
            Distortion::Equidistant { .. } => (FRAC_PI_2, None),
            Distortion::PlumbBob { .. } | Distortion::RationalPolynomial { .. } => (
                PINHOLE_SCAN_MAX_FIELD_ANGLE_RAD,
                Some(PINHOLE_FAR_RADIUS.atan()),
            ),
        };
        let samples = (1..=MONOTONICITY_SCAN_SAMPLES)
            .map(|i| scan_end_rad * i as f64 / MONOTONICITY_SCAN_SAMPLES as f64)
            .chain(far_sample_rad);
        let mut last_increasing_rad = 0.0;
        for theta_rad in samples {
            if !self.is_radially_increasing_at(theta_rad) {
                let (mut lo, mut hi) = (last_increasing_rad, theta_rad);
                for _ in 0..64 {
                    let mid = 0.5 * (lo + hi);
                    if mid <= lo || mid >= hi {
                        break;
                    }
                    if self.is_radially_increasing_at(mid) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return lo.tan();
            }
            last_increasing_rad = theta_rad;
        }
        f64::INFINITY
    }

    fn undistort_radial_tangential(&self, distorted: DVec2, max_radius: f64) -> Option<DVec2> {
        let distorted_radius = distorted.length();
        let guess = if distorted_radius == 0.0 {
            DVec2::ZERO
        } else {
            let radial_map = |r: f64| {
                let s = r * r;
                let (radial, radial_ds) = self.radial_factor_with_derivative(s);
                (r * radial, radial + 2.0 * s * radial_ds)
            };
            // Out of the radial map's reach: start at the limit and let Newton (with the tangential
            // terms) decide.
            let radius =
                solve_increasing(radial_map, distorted_radius, max_radius).unwrap_or(max_radius);
            distorted * (radius / distorted_radius)
        };

        let tolerance = UNDISTORT_TOLERANCE * (1.0 + distorted_radius);
        let mut normalized = guess;
        let mut is_converged = false;
        for _ in 0..MAX_NEWTON_ITERATIONS {
            let (mapped, [[a, b], [c, d]]) = self.distort_with_jacobian(normalized);
            let residual = mapped - distorted;
            if residual.length() <= tolerance {
                is_converged = true;
                break;
            }
            // A non-positive determinant means the map folds here: no sound solution.
            let determinant = a * d - b * c;
            let is_unfolded = determinant > 0.0;
            if !is_unfolded {
                return None;
            }
            let step = DVec2::new(
                d * residual.x - b * residual.y,
                a * residual.y - c * residual.x,
            ) / determinant;
            normalized -= step;
        }
        let is_valid = is_converged
            && normalized.is_finite()
            && normalized.length_squared() <= max_radius * max_radius;
        is_valid.then_some(normalized)
    }
}

#[inline]
fn radial_tangential(x: f64, y: f64, radial: f64, p1: f64, p2: f64) -> DVec2 {
    let s = x * x + y * y;
    let xy = x * y;
    DVec2::new(
        x * radial + 2.0 * p1 * xy + p2 * (s + 2.0 * x * x),
        y * radial + p1 * (s + 2.0 * y * y) + 2.0 * p2 * xy,
    )
}

#[inline]
fn radial_tangential_with_jacobian(
    x: f64,
    y: f64,
    radial: f64,
    radial_ds: f64,
    p1: f64,
    p2: f64,
) -> (DVec2, [[f64; 2]; 2]) {
    // ∂s/∂x = 2x; the cross terms of the radial and tangential parts are equal, so J is symmetric.
    let cross = 2.0 * x * y * radial_ds + 2.0 * p1 * x + 2.0 * p2 * y;
    let jacobian = [
        [
            radial + 2.0 * x * x * radial_ds + 2.0 * p1 * y + 6.0 * p2 * x,
            cross,
        ],
        [
            cross,
            radial + 2.0 * y * y * radial_ds + 6.0 * p1 * y + 2.0 * p2 * x,
        ],
    ];
    (radial_tangential(x, y, radial, p1, p2), jacobian)
}

/// The equidistant scale `S(r) = θ_d(atan r) / r` and `S'(r) / r` (what the Jacobian needs).
#[inline]
fn equidistant_scale(r: f64, [k1, k2, k3, k4]: [f64; 4]) -> (f64, f64) {
    if r < EQUIDISTANT_SMALL_RADIUS {
        // S(r) = 1 + (k1 − 1/3) r² + O(r⁴).
        return (1.0, 2.0 * (k1 - 1.0 / 3.0));
    }
    let theta = r.atan();
    let t = theta * theta;
    let theta_distorted = theta * (1.0 + t * (k1 + t * (k2 + t * (k3 + t * k4))));
    let theta_distorted_dtheta =
        1.0 + t * (3.0 * k1 + t * (5.0 * k2 + t * (7.0 * k3 + t * 9.0 * k4)));
    let scale = theta_distorted / r;
    let scale_dr = (theta_distorted_dtheta / (1.0 + r * r) - scale) / r;
    (scale, scale_dr / r)
}

fn undistort_equidistant(
    distorted: DVec2,
    coefficients: [f64; 4],
    max_radius: f64,
) -> Option<DVec2> {
    let [k1, k2, k3, k4] = coefficients;
    let theta_distorted = distorted.length();
    if theta_distorted == 0.0 {
        return Some(distorted);
    }
    let theta_map = |theta: f64| {
        let t = theta * theta;
        (
            theta * (1.0 + t * (k1 + t * (k2 + t * (k3 + t * k4)))),
            1.0 + t * (3.0 * k1 + t * (5.0 * k2 + t * (7.0 * k3 + t * 9.0 * k4))),
        )
    };
    let max_theta = max_radius.atan();
    let theta = solve_increasing(theta_map, theta_distorted, max_theta)?;
    // z > 0 only: a ray at 90° or more has no (x/z, y/z).
    if theta >= FRAC_PI_2 {
        return None;
    }
    let radius = theta.tan();
    let normalized = distorted * (radius / theta_distorted);
    (normalized.is_finite() && radius <= max_radius).then_some(normalized)
}

/// Solves `map(v) = target` for `v ∈ [0, max]`, where `map` (returning value and derivative) is
/// strictly increasing with `map(0) = 0` and `target > 0`. With `max = ∞` the bracket is grown by
/// doubling. `None` when `target` is out of reach.
fn solve_increasing(map: impl Fn(f64) -> (f64, f64), target: f64, max: f64) -> Option<f64> {
    let mut lo = 0.0;
    let mut hi = if max.is_finite() {
        if map(max).0 < target {
            return None;
        }
        max
    } else {
        let mut hi = target.max(1.0);
        let mut doublings = 0;
        while map(hi).0 < target {
            hi *= 2.0;
            doublings += 1;
            if doublings > 64 {
                return None;
            }
        }
        hi
    };
    // Most lenses distort by well under a factor of two, so the target itself is a good start.
    let mut v = target.clamp(lo, hi);
    for _ in 0..MAX_RADIAL_ITERATIONS {
        let (value, slope) = map(v);
        let residual = value - target;
        if residual == 0.0 {
            return Some(v);
        }
        if residual < 0.0 {
            lo = v;
        } else {
            hi = v;
        }
        let newton = v - residual / slope;
        let next = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if (next - v).abs() <= 4.0 * f64::EPSILON * v.abs() || hi - lo <= 4.0 * f64::EPSILON * hi {
            return Some(next);
        }
        v = next;
    }
    None
}

/// How many distortions [`cached_max_valid_radius`] remembers per thread (a vehicle has a handful
/// of cameras; image pyramids share the distortion of their base).
const RADIUS_CACHE_SLOTS: usize = 8;

struct RadiusCache {
    entries: [Option<(Distortion, f64)>; RADIUS_CACHE_SLOTS],
    next_slot: usize,
}

thread_local! {
    static RADIUS_CACHE: RefCell<RadiusCache> =
        const { RefCell::new(RadiusCache { entries: [None; RADIUS_CACHE_SLOTS], next_slot: 0 }) };
}

/// Memoizes [`Distortion::compute_max_valid_radius`]: the result depends only on the coefficients,
/// and `CameraModel` has no room to store it (it is built by struct literal elsewhere).
fn cached_max_valid_radius(distortion: &Distortion) -> f64 {
    let cached = RADIUS_CACHE.try_with(|cache| {
        let mut cache = cache.try_borrow_mut().ok()?;
        if let Some((_, radius)) = cache
            .entries
            .iter()
            .flatten()
            .find(|(key, _)| key == distortion)
        {
            return Some(*radius);
        }
        let radius = distortion.compute_max_valid_radius();
        let slot = cache.next_slot;
        cache.entries[slot] = Some((*distortion, radius));
        cache.next_slot = (slot + 1) % RADIUS_CACHE_SLOTS;
        Some(radius)
    });
    match cached {
        Ok(Some(radius)) => radius,
        // Thread-local storage being torn down, or a re-entrant call: compute without the cache.
        _ => distortion.compute_max_valid_radius(),
    }
}
