//! The small geometry the anchor solver needs: rotations between directions, rotation vectors,
//! angles, and a real root of a cubic. (The 6×6 systems are in [`crate::linalg`].)

use glam::{DMat3, DQuat, DVec3};

/// The smallest rotation taking the unit vector `from` to the unit vector `to`.
///
/// Built from the half-way vector, `q = (from × h, from · h)` with `h = (from + to) / |from + to|`,
/// which keeps full precision for small angles (glam's `from_rotation_arc` works with `1 + cos`,
/// whose rounding is harmless there but the half-way form is as cheap). For antiparallel inputs
/// the axis is any perpendicular of `from`.
pub(super) fn rotation_between(from: DVec3, to: DVec3) -> DQuat {
    match (from + to).try_normalize() {
        Some(halfway) if (from + to).length_squared() > 1e-24 => {
            let axis = from.cross(halfway);
            DQuat::from_xyzw(axis.x, axis.y, axis.z, from.dot(halfway)).normalize()
        }
        _ => DQuat::from_axis_angle(from.any_orthonormal_vector(), std::f64::consts::PI),
    }
}

/// The rotation `R` with `R · from_i ≈ to_i` for two pairs of directions (any lengths), exact when
/// the angle between `from_1, from_2` equals the angle between `to_1, to_2`.
///
/// Each pair is replaced by the orthonormal triad (bisector, half-difference, normal) of its unit
/// vectors; mapping triad onto triad is the least-squares (Wahba) rotation for two equally
/// weighted directions, so a small angle mismatch is split evenly between them instead of landing
/// on the second vector as in a "first exactly, second in the plane" construction. `None` when a
/// pair is parallel, antiparallel or has a zero vector.
pub(super) fn align_two_directions(
    from_1: DVec3,
    from_2: DVec3,
    to_1: DVec3,
    to_2: DVec3,
) -> Option<DMat3> {
    let from_triad = bisector_triad(from_1, from_2)?;
    let to_triad = bisector_triad(to_1, to_2)?;
    Some(to_triad * from_triad.transpose())
}

/// `[unit(a + b), unit(a − b), their cross product]` of the unit vectors of `a` and `b`.
fn bisector_triad(a: DVec3, b: DVec3) -> Option<DMat3> {
    let a = a.try_normalize()?;
    let b = b.try_normalize()?;
    let sum = (a + b).try_normalize()?;
    let difference = (a - b).try_normalize()?;
    // Parallel or antiparallel: the triad (and the rotation) is not defined.
    if (a + b).length_squared() < 1e-24 || (a - b).length_squared() < 1e-24 {
        return None;
    }
    Some(DMat3::from_cols(sum, difference, sum.cross(difference)))
}

/// The rotation vector (axis × angle, angle in `[0, π]`) of a unit quaternion, accurate down to
/// zero angle (glam's `to_axis_angle` rounds angles below about 2e-8 rad to zero).
pub(super) fn rotation_vector(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let sin_half = v.length();
    if sin_half == 0.0 {
        return DVec3::ZERO;
    }
    v * (2.0 * sin_half.atan2(q.w) / sin_half)
}

/// The angle between two non-zero vectors in radians, accurate at small angles (`acos` of the
/// cosine is not).
pub(super) fn angle_between(a: DVec3, b: DVec3) -> f64 {
    a.cross(b).length().atan2(a.dot(b))
}

/// One real root of the monic cubic `x³ + a x² + b x + c`: the only one when there is one, the
/// largest when there are three; polished by Newton steps. `None` for non-finite coefficients.
pub(super) fn real_cubic_root(a: f64, b: f64, c: f64) -> Option<f64> {
    if !(a.is_finite() && b.is_finite() && c.is_finite()) {
        return None;
    }
    // Depressed cubic t³ + p t + q with x = t − a/3.
    let p = b - a * a / 3.0;
    let q = (2.0 * a * a * a - 9.0 * a * b) / 27.0 + c;
    let discriminant = q * q / 4.0 + p * p * p / 27.0;
    let t = if discriminant > 0.0 {
        // One real root (Cardano), in the form that avoids cancellation between the two cube roots.
        let u = (-q / 2.0 - q.signum() * discriminant.sqrt()).cbrt();
        if u == 0.0 { 0.0 } else { u - p / (3.0 * u) }
    } else if p < 0.0 {
        // Three real roots (trigonometric form); the largest.
        let cos_3phi = (3.0 * q / (2.0 * p) * (-3.0 / p).sqrt()).clamp(-1.0, 1.0);
        2.0 * (-p / 3.0).sqrt() * (cos_3phi.acos() / 3.0).cos()
    } else {
        // p = 0 and q = 0: a triple root.
        0.0
    };
    let mut x = t - a / 3.0;
    for _ in 0..3 {
        let value = ((x + a) * x + b) * x + c;
        let slope = (3.0 * x + 2.0 * a) * x + b;
        if slope == 0.0 || !value.is_finite() {
            break;
        }
        let next = x - value / slope;
        if !next.is_finite() {
            break;
        }
        x = next;
    }
    x.is_finite().then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(v: DVec3) -> DVec3 {
        v.try_normalize().unwrap()
    }

    #[test]
    fn rotation_between_maps_from_to_to() {
        let cases = [
            (DVec3::X, DVec3::Y),
            (unit(DVec3::new(0.3, -0.4, 0.866)), DVec3::Z),
            (DVec3::Z, unit(DVec3::new(1e-9, 0.0, 1.0))),
            (DVec3::X, -DVec3::X),
        ];
        for (from, to) in cases {
            let q = rotation_between(from, to);
            assert!(
                (q * from - to).length() < 1e-15,
                "{from} → {to}: {}",
                q * from
            );
        }
        // The smallest rotation: its angle equals the angle between the vectors.
        let q = rotation_between(DVec3::X, unit(DVec3::new(1.0, 1.0, 0.0)));
        assert!((rotation_vector(q).length() - std::f64::consts::FRAC_PI_4).abs() < 1e-15);
    }

    #[test]
    fn two_direction_alignment_is_exact_for_matching_angles() {
        let rotation = DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(0.4, -1.2, 0.7)));
        let (a, b) = (DVec3::new(1.0, 2.0, 3.0), DVec3::new(-2.0, 0.5, 1.0));
        let found = align_two_directions(a, b, rotation * a * 2.0, rotation * b * 0.5).unwrap();
        assert!(found.abs_diff_eq(rotation, 1e-14));
        assert!(align_two_directions(a, a * 2.0, a, b).is_none());
    }

    #[test]
    fn cubic_roots_are_roots() {
        // (x − 1)(x − 2)(x − 3), x³ + x + 1 (one real root), (x − 0.5)³.
        for (a, b, c) in [(-6.0, 11.0, -6.0), (0.0, 1.0, 1.0), (-1.5, 0.75, -0.125)] {
            let x = real_cubic_root(a, b, c).unwrap();
            let value: f64 = ((x + a) * x + b) * x + c;
            assert!(
                value.abs() < 1e-9,
                "root {x} of ({a}, {b}, {c}) leaves {value}"
            );
        }
        assert_eq!(
            real_cubic_root(-6.0, 11.0, -6.0).map(|x| x.round()),
            Some(3.0)
        );
        assert!(real_cubic_root(f64::NAN, 0.0, 0.0).is_none());
    }
}
