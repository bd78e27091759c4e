//! The small fixed-size linear algebra the anchor solver needs: rotations between directions,
//! a 6×6 symmetric positive definite solve, and a real root of a cubic. Written out here because
//! the crate has no matrix library and these sizes are too small to want one.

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

/// A symmetric 6×6 matrix, row-major.
pub(super) type Sym6 = [[f64; 6]; 6];

/// Solves `a · x = b` for a symmetric positive definite `a` by Cholesky factorisation.
///
/// `None` when a pivot is not positive (the matrix is not positive definite, or singular to
/// working precision) or the result is not finite; the caller then damps more.
pub(super) fn solve_spd6(a: &Sym6, b: &[f64; 6]) -> Option<[f64; 6]> {
    let lower = cholesky6(a)?;
    let mut y = [0.0_f64; 6];
    for i in 0..6 {
        let mut sum = b[i];
        for k in 0..i {
            sum -= lower[i][k] * y[k];
        }
        y[i] = sum / lower[i][i];
    }
    let mut x = [0.0_f64; 6];
    for i in (0..6).rev() {
        let mut sum = y[i];
        for k in (i + 1)..6 {
            sum -= lower[k][i] * x[k];
        }
        x[i] = sum / lower[i][i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// A lower bound on the smallest eigenvalue of a symmetric positive definite 6×6 matrix:
/// `1 / trace(A⁻¹)` (as `trace(A⁻¹) = Σ 1/λᵢ ≥ 1/λ_min`), from its Cholesky factor `L`
/// (`trace(A⁻¹) = ‖L⁻¹‖²_F`). Cheap next to an eigen-decomposition, so it decides whether one is
/// needed. `None` when `a` is not positive definite.
pub(super) fn min_eigenvalue_lower_bound(a: &Sym6) -> Option<f64> {
    let lower = cholesky6(a)?;
    let mut sum_sq = 0.0;
    // Column j of L⁻¹ by forward substitution on e_j.
    for j in 0..6 {
        let mut column = [0.0_f64; 6];
        for i in j..6 {
            let mut value = if i == j { 1.0 } else { 0.0 };
            for k in j..i {
                value -= lower[i][k] * column[k];
            }
            column[i] = value / lower[i][i];
            sum_sq += column[i] * column[i];
        }
    }
    let bound = 1.0 / sum_sq;
    bound.is_finite().then_some(bound)
}

/// The Cholesky factor `L` (`a = L Lᵀ`) of a symmetric positive definite 6×6 matrix; `None` when a
/// pivot is not positive.
#[allow(
    clippy::needless_range_loop,
    reason = "index notation reads as the textbook algorithm"
)]
fn cholesky6(a: &Sym6) -> Option<Sym6> {
    let mut lower = [[0.0_f64; 6]; 6];
    for i in 0..6 {
        for j in 0..=i {
            let mut sum = a[i][j];
            for k in 0..j {
                sum -= lower[i][k] * lower[j][k];
            }
            if i == j {
                // Positive test, so that NaN fails it too.
                let is_positive_pivot = sum > 0.0;
                if !is_positive_pivot {
                    return None;
                }
                lower[i][i] = sum.sqrt();
            } else {
                lower[i][j] = sum / lower[j][j];
            }
        }
    }
    Some(lower)
}

/// Eigen-decomposition of a symmetric 6×6 matrix by cyclic Jacobi rotations: `(eigenvalues,
/// eigenvectors)` with eigenvector `k` in `eigenvectors[k]` (unit length), in no particular order.
///
/// Jacobi because it is short, unconditionally stable and accurate for the small eigenvalues that
/// matter here (which directions the anchors leave free); 6×6 converges in a handful of sweeps.
#[allow(
    clippy::needless_range_loop,
    reason = "index notation reads as the textbook algorithm"
)]
pub(super) fn symmetric_eigen6(a: &Sym6) -> ([f64; 6], [[f64; 6]; 6]) {
    let mut m = *a;
    let mut vectors = [[0.0_f64; 6]; 6];
    for (k, row) in vectors.iter_mut().enumerate() {
        row[k] = 1.0;
    }
    let norm = m.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
    for _ in 0..JACOBI_MAX_SWEEPS {
        let off_diagonal = (0..6)
            .flat_map(|p| ((p + 1)..6).map(move |q| (p, q)))
            .map(|(p, q)| m[p][q] * m[p][q])
            .sum::<f64>()
            .sqrt();
        let is_diagonal = off_diagonal <= 1e-15 * norm || !off_diagonal.is_finite();
        if is_diagonal {
            break;
        }
        for p in 0..6 {
            for q in (p + 1)..6 {
                if m[p][q] == 0.0 {
                    continue;
                }
                // The rotation in the (p, q) plane that zeroes m[p][q] (Golub & Van Loan 8.5.2).
                let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..6 {
                    let (mkp, mkq) = (m[k][p], m[k][q]);
                    m[k][p] = c * mkp - s * mkq;
                    m[k][q] = s * mkp + c * mkq;
                }
                for k in 0..6 {
                    let (mpk, mqk) = (m[p][k], m[q][k]);
                    m[p][k] = c * mpk - s * mqk;
                    m[q][k] = s * mpk + c * mqk;
                }
                for k in 0..6 {
                    let (vp, vq) = (vectors[p][k], vectors[q][k]);
                    vectors[p][k] = c * vp - s * vq;
                    vectors[q][k] = s * vp + c * vq;
                }
            }
        }
    }
    (std::array::from_fn(|k| m[k][k]), vectors)
}

/// Sweep limit of [`symmetric_eigen6`] (it converges quadratically; 6–8 sweeps reach rounding).
const JACOBI_MAX_SWEEPS: usize = 30;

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
    fn spd_solve_matches_the_product() {
        let mut a = [[0.0; 6]; 6];
        for (i, row) in a.iter_mut().enumerate() {
            for (j, value) in row.iter_mut().enumerate() {
                *value = 1.0 / (1.0 + i as f64 + j as f64) + if i == j { 2.0 } else { 0.0 };
            }
        }
        let x = [1.0, -2.0, 3.0, 0.5, -0.25, 4.0];
        let mut b = [0.0; 6];
        for i in 0..6 {
            b[i] = (0..6).map(|j| a[i][j] * x[j]).sum();
        }
        let solved = solve_spd6(&a, &b).unwrap();
        for i in 0..6 {
            assert!((solved[i] - x[i]).abs() < 1e-12);
        }
        let (values, _) = symmetric_eigen6(&a);
        let smallest = values.iter().copied().fold(f64::INFINITY, f64::min);
        let bound = min_eigenvalue_lower_bound(&a).unwrap();
        assert!(
            bound <= smallest && bound >= smallest / 6.0,
            "{bound} vs {smallest}"
        );
        a[2][2] = -1.0;
        assert!(solve_spd6(&a, &b).is_none());
    }

    #[test]
    fn jacobi_eigenvectors_diagonalise() {
        let mut a = [[0.0; 6]; 6];
        for (i, row) in a.iter_mut().enumerate() {
            for (j, value) in row.iter_mut().enumerate() {
                *value = ((i * 7 + j * 3) % 5) as f64 + ((j * 7 + i * 3) % 5) as f64;
            }
        }
        let (values, vectors) = symmetric_eigen6(&a);
        for k in 0..6 {
            let v = vectors[k];
            let av: Vec<f64> = (0..6)
                .map(|i| (0..6).map(|j| a[i][j] * v[j]).sum())
                .collect();
            for i in 0..6 {
                assert!((av[i] - values[k] * v[i]).abs() < 1e-12, "pair {k}");
            }
            let length: f64 = v.iter().map(|x| x * x).sum();
            assert!((length - 1.0).abs() < 1e-12);
        }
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
