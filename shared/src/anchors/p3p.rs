//! Closed-form P3P after Persson and Nordberg, "Lambda Twist: An Accurate Fast Robust
//! Perspective Three Point (P3P) Solver" (ECCV 2018), written from the paper's equations.
//!
//! Unknowns are the depths `λᵢ > 0` along the unit pixel rays `yᵢ`, so that
//! `λᵢ yᵢ = R xᵢ + t`. The three distance constraints `|λᵢ yᵢ − λⱼ yⱼ|² = |xᵢ − xⱼ|²` are
//! quadratic forms `Λᵀ Mᵢⱼ Λ = aᵢⱼ`; two homogeneous combinations `Λᵀ D₁ Λ = 0`, `Λᵀ D₂ Λ = 0`
//! are conics in the projective plane of `Λ`. One real root `γ` of the cubic
//! `det(D₁ + γ D₂) = 0` gives a degenerate conic, a pair of lines through the solutions; each line
//! gives a linear relation between the depths, and substituting it leaves a quadratic. Why this
//! one: it needs a single cubic root instead of a quartic's four, and the paper shows it faster
//! and more accurate than the classic (Grunert, Kneip) solvers; both matter at 90 Hz, where P3P
//! runs on up to 24 triples per frame.

use glam::{DMat3, DQuat, DVec3};

use super::geometry::{align_two_directions, real_cubic_root};
use crate::pose::RigidTransform;

/// At most this many poses solve a P3P problem.
pub(super) const MAX_P3P_SOLUTIONS: usize = 4;

/// Newton steps on the three distance equations after the closed form (it is accurate to about
/// 1e-10 relative; two or three steps bring it to rounding).
const DEPTH_NEWTON_STEPS: usize = 5;

/// The poses `camera_from_world` that map the three `points_in_world` onto the three unit
/// `rays_in_camera` with positive depths, written into `solutions`; returns how many (0–4).
///
/// The points must not be collinear (the caller checks): the rotation is then not determined.
pub(super) fn solve_p3p(
    rays_in_camera: &[DVec3; 3],
    points_in_world: &[DVec3; 3],
    solutions: &mut [RigidTransform; MAX_P3P_SOLUTIONS],
) -> usize {
    let [y1, y2, y3] = *rays_in_camera;
    let [x1, x2, x3] = *points_in_world;
    let (d12, d13, d23) = (x1 - x2, x1 - x3, x2 - x3);
    let (a12, a13, a23) = (
        d12.length_squared(),
        d13.length_squared(),
        d23.length_squared(),
    );
    let (b12, b13, b23) = (y1.dot(y2), y1.dot(y3), y2.dot(y3));

    // D₁ = a₂₃ M₁₂ − a₁₂ M₂₃ and D₂ = a₂₃ M₁₃ − a₁₃ M₂₃ (symmetric; columns listed).
    let d1 = DMat3::from_cols(
        DVec3::new(a23, -a23 * b12, 0.0),
        DVec3::new(-a23 * b12, a23 - a12, a12 * b23),
        DVec3::new(0.0, a12 * b23, -a12),
    );
    let d2 = DMat3::from_cols(
        DVec3::new(a23, 0.0, -a23 * b13),
        DVec3::new(0.0, -a13, a13 * b23),
        DVec3::new(-a23 * b13, a13 * b23, a23 - a13),
    );
    let Some(d0) = degenerate_conic(&d1, &d2) else {
        return 0;
    };
    let Some((line_pair_a, line_pair_b)) = line_pair(&d0) else {
        return 0;
    };

    let mut count = 0;
    for line in [line_pair_a, line_pair_b] {
        for depths in depths_on_line(line, [a12, a13, a23], [b12, b13, b23])
            .into_iter()
            .flatten()
        {
            let Some(depths) = refine_depths(depths, [a12, a13, a23], [b12, b13, b23]) else {
                continue;
            };
            let [l1, l2, l3] = depths;
            // R (x₁ − x₂) = λ₁y₁ − λ₂y₂ and R (x₁ − x₃) = λ₁y₁ − λ₃y₃.
            let Some(rotation) =
                align_two_directions(d12, d13, l1 * y1 - l2 * y2, l1 * y1 - l3 * y3)
            else {
                continue;
            };
            let translation = (l1 * y1 + l2 * y2 + l3 * y3 - rotation * (x1 + x2 + x3)) / 3.0;
            let pose = RigidTransform {
                rotation: DQuat::from_mat3(&rotation).normalize(),
                translation_m: translation,
            };
            let is_finite = pose.rotation.is_finite() && pose.translation_m.is_finite();
            if is_finite && count < MAX_P3P_SOLUTIONS {
                solutions[count] = pose;
                count += 1;
            }
        }
    }
    count
}

/// `D₀ = D₁ + γ D₂` (or `μ D₁ + D₂`) with `det D₀ = 0`, scaled to unit largest entry.
fn degenerate_conic(d1: &DMat3, d2: &DMat3) -> Option<DMat3> {
    // det(D₁ + γ D₂) = c₃γ³ + c₂γ² + c₁γ + c₀, with c₂ = tr(adj(D₂) D₁), c₁ = tr(adj(D₁) D₂)
    // (the adjugates of symmetric matrices are their cofactor matrices).
    let (cofactor_1, cofactor_2) = (cofactors(d1), cofactors(d2));
    let c3 = d2.determinant();
    let c2 = entrywise_dot(d1, &cofactor_2);
    let c1 = entrywise_dot(d2, &cofactor_1);
    let c0 = d1.determinant();
    // Monic in whichever variable keeps the coefficients bounded: γ when |c₃| ≥ |c₀|, else
    // μ = 1/γ, whose cubic is c₀μ³ + c₁μ² + c₂μ + c₃. c₃ vanishes in ordinary (symmetric)
    // configurations, so this is not only about degenerate input.
    let d0 = if c3.abs() >= c0.abs() {
        if c3 == 0.0 {
            // Both determinants zero: D₁ is degenerate already.
            *d1
        } else {
            let gamma = real_cubic_root(c2 / c3, c1 / c3, c0 / c3)?;
            *d1 + *d2 * gamma
        }
    } else {
        let mu = real_cubic_root(c1 / c0, c2 / c0, c3 / c0)?;
        *d1 * mu + *d2
    };
    let largest = d0
        .to_cols_array()
        .iter()
        .fold(0.0_f64, |acc, v| acc.max(v.abs()));
    (largest > 0.0 && largest.is_finite()).then(|| d0 * (1.0 / largest))
}

/// The two lines `u · Λ = 0` whose union is the degenerate symmetric conic `Λᵀ D₀ Λ = 0`.
///
/// With eigenvalues `σ₁, σ₂` (opposite signs) and eigenvectors `e₁, e₂` of the non-zero part,
/// `σ₁ (e₁·Λ)² + σ₂ (e₂·Λ)² = 0` factors into `e₁·Λ = ±s e₂·Λ` with `s = √(−σ₂/σ₁)`. `None`
/// when the eigenvalues have the same sign (the conic is a single real point: no solution).
fn line_pair(d0: &DMat3) -> Option<(DVec3, DVec3)> {
    let (m00, m11, m22) = (d0.x_axis.x, d0.y_axis.y, d0.z_axis.z);
    let (m01, m02, m12) = (d0.y_axis.x, d0.z_axis.x, d0.z_axis.y);
    // One eigenvalue is zero, so the other two solve σ² − tr σ + (sum of principal minors) = 0.
    let trace = m00 + m11 + m22;
    let minors = m00 * m11 - m01 * m01 + m00 * m22 - m02 * m02 + m11 * m22 - m12 * m12;
    let root = (trace * trace / 4.0 - minors).max(0.0).sqrt();
    let (mut sigma_1, mut sigma_2) = (trace / 2.0 + root, trace / 2.0 - root);
    if sigma_1.abs() < sigma_2.abs() {
        std::mem::swap(&mut sigma_1, &mut sigma_2);
    }
    if sigma_1 == 0.0 {
        return None;
    }
    let ratio = -sigma_2 / sigma_1;
    // A slightly negative ratio is a rounded double line.
    if ratio < -1e-12 {
        return None;
    }
    let s = ratio.max(0.0).sqrt();
    let e1 = symmetric_eigenvector(d0, sigma_1)?;
    let e2 = symmetric_eigenvector(d0, sigma_2)
        .filter(|e2| e2.dot(e1).abs() < 1e-6)
        .unwrap_or_else(|| e1.any_orthonormal_vector());
    Some((e1 - e2 * s, e1 + e2 * s))
}

/// The unit eigenvector of the symmetric `m` for the simple eigenvalue `sigma`: the longest
/// cross product of two rows of `m − σ I` (the rows span the plane orthogonal to it).
fn symmetric_eigenvector(m: &DMat3, sigma: f64) -> Option<DVec3> {
    let shifted = *m - DMat3::IDENTITY * sigma;
    // Symmetric, so the columns are the rows.
    let (r0, r1, r2) = (shifted.x_axis, shifted.y_axis, shifted.z_axis);
    let candidates = [r0.cross(r1), r0.cross(r2), r1.cross(r2)];
    let longest = candidates
        .into_iter()
        .max_by(|a, b| a.length_squared().total_cmp(&b.length_squared()))?;
    longest.try_normalize()
}

/// The positive depths on the line `u · Λ = 0` that satisfy the distance equations (0–2).
fn depths_on_line(
    u: DVec3,
    [a12, a13, a23]: [f64; 3],
    [b12, b13, b23]: [f64; 3],
) -> [Option<[f64; 3]>; 2] {
    let mut found = [None, None];
    // Solve the line for the depth with the larger coefficient: λ₁ in terms of λ₂, λ₃, or λ₂ in
    // terms of λ₁, λ₃ (one of them is non-zero unless the line forces λ₃ = 0).
    let is_lambda_1_eliminated = u.x.abs() >= u.y.abs();
    let pivot = if is_lambda_1_eliminated { u.x } else { u.y };
    if pivot.abs() <= 1e-12 * u.length() {
        return found;
    }
    let (quadratic, linear, constant, w0, w1) = if is_lambda_1_eliminated {
        // λ₁ = w₀λ₂ + w₁λ₃, τ = λ₃/λ₂, in a₁₃ (λᵀM₁₂λ) − a₁₂ (λᵀM₁₃λ) = 0.
        let (w0, w1) = (-u.y / u.x, -u.z / u.x);
        (
            (a13 - a12) * w1 * w1 + 2.0 * a12 * b13 * w1 - a12,
            2.0 * (a13 - a12) * w0 * w1 - 2.0 * a13 * b12 * w1 + 2.0 * a12 * b13 * w0,
            (a13 - a12) * w0 * w0 - 2.0 * a13 * b12 * w0 + a13,
            w0,
            w1,
        )
    } else {
        // λ₂ = w₀λ₁ + w₁λ₃, τ = λ₃/λ₁, in a₂₃ (λᵀM₁₃λ) − a₁₃ (λᵀM₂₃λ) = 0.
        let (w0, w1) = (-u.x / u.y, -u.z / u.y);
        (
            a23 - a13 * w1 * w1 + 2.0 * a13 * b23 * w1 - a13,
            -2.0 * a23 * b13 - 2.0 * a13 * w0 * w1 + 2.0 * a13 * b23 * w0,
            a23 - a13 * w0 * w0,
            w0,
            w1,
        )
    };
    for (slot, tau) in found
        .iter_mut()
        .zip(quadratic_roots(quadratic, linear, constant))
    {
        let Some(tau) = tau.filter(|tau| *tau > 0.0) else {
            continue;
        };
        let depths = if is_lambda_1_eliminated {
            // |λ₂y₂ − λ₃y₃|² = a₂₃ with λ₃ = τλ₂.
            let l2 = (a23 / (tau * (tau - 2.0 * b23) + 1.0)).sqrt();
            let l3 = tau * l2;
            [w0 * l2 + w1 * l3, l2, l3]
        } else {
            // |λ₁y₁ − λ₃y₃|² = a₁₃ with λ₃ = τλ₁.
            let l1 = (a13 / (tau * (tau - 2.0 * b13) + 1.0)).sqrt();
            let l3 = tau * l1;
            [l1, w0 * l1 + w1 * l3, l3]
        };
        let is_valid = depths.iter().all(|l| *l > 0.0 && l.is_finite());
        if is_valid {
            *slot = Some(depths);
        }
    }
    found
}

/// Real roots of `a τ² + b τ + c`, in the cancellation-free form; a double root once.
fn quadratic_roots(a: f64, b: f64, c: f64) -> [Option<f64>; 2] {
    let scale = a.abs().max(b.abs()).max(c.abs());
    if !(scale > 0.0 && scale.is_finite()) {
        return [None, None];
    }
    let (a, b, c) = (a / scale, b / scale, c / scale);
    if a.abs() < 1e-14 {
        return [(b != 0.0).then(|| -c / b), None];
    }
    let discriminant = b * b - 4.0 * a * c;
    // A slightly negative discriminant is a rounded double root.
    if discriminant < -1e-12 {
        return [None, None];
    }
    let sqrt_discriminant = discriminant.max(0.0).sqrt();
    let q = -0.5 * (b + b.signum() * sqrt_discriminant);
    if q == 0.0 {
        return [Some(0.0), None];
    }
    let first = q / a;
    let second = c / q;
    if sqrt_discriminant == 0.0 {
        [Some(first), None]
    } else {
        [Some(first), Some(second)]
    }
}

/// Newton's method on the three distance equations `λᵢ² + λⱼ² − 2bᵢⱼλᵢλⱼ = aᵢⱼ`.
fn refine_depths(
    depths: [f64; 3],
    [a12, a13, a23]: [f64; 3],
    [b12, b13, b23]: [f64; 3],
) -> Option<[f64; 3]> {
    let mut l = DVec3::from_array(depths);
    let tolerance = 1e-15 * (a12 + a13 + a23);
    for _ in 0..DEPTH_NEWTON_STEPS {
        let residual = DVec3::new(
            l.x * l.x + l.y * l.y - 2.0 * b12 * l.x * l.y - a12,
            l.x * l.x + l.z * l.z - 2.0 * b13 * l.x * l.z - a13,
            l.y * l.y + l.z * l.z - 2.0 * b23 * l.y * l.z - a23,
        );
        if residual.abs().max_element() <= tolerance {
            break;
        }
        // Rows of the Jacobian (halved).
        let jacobian = DMat3::from_cols(
            DVec3::new(l.x - b12 * l.y, l.x - b13 * l.z, 0.0),
            DVec3::new(l.y - b12 * l.x, 0.0, l.y - b23 * l.z),
            DVec3::new(0.0, l.z - b13 * l.x, l.z - b23 * l.y),
        );
        let determinant = jacobian.determinant();
        if determinant.abs() < 1e-300 {
            break;
        }
        let next = l - jacobian.inverse() * (residual * 0.5);
        if !next.is_finite() || next.min_element() <= 0.0 {
            break;
        }
        l = next;
    }
    (l.is_finite() && l.min_element() > 0.0).then(|| l.to_array())
}

/// The cofactor matrix (for symmetric input, the adjugate): column i is the cross product of the
/// other two columns.
fn cofactors(m: &DMat3) -> DMat3 {
    DMat3::from_cols(
        m.y_axis.cross(m.z_axis),
        m.z_axis.cross(m.x_axis),
        m.x_axis.cross(m.y_axis),
    )
}

/// `Σᵢⱼ aᵢⱼ bᵢⱼ`.
fn entrywise_dot(a: &DMat3, b: &DMat3) -> f64 {
    a.x_axis.dot(b.x_axis) + a.y_axis.dot(b.y_axis) + a.z_axis.dot(b.z_axis)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn finds_the_true_pose_among_the_solutions() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut worst_rotation_rad = 0.0_f64;
        let mut worst_translation_m = 0.0_f64;
        for case in 0..500 {
            let rotation_vector = DVec3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            let translation = DVec3::new(
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
                rng.random_range(-20.0..20.0),
            );
            let camera_from_world =
                RigidTransform::from_rotation_vector(rotation_vector, translation);
            let world_from_camera = camera_from_world.inverse();
            let mut rays = [DVec3::ZERO; 3];
            let mut points = [DVec3::ZERO; 3];
            for (ray, point) in rays.iter_mut().zip(points.iter_mut()) {
                let in_camera = DVec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-0.7..0.7),
                    1.0,
                ) * rng.random_range(3.0..40.0);
                *ray = in_camera.try_normalize().unwrap();
                *point = world_from_camera.transform_point(in_camera);
            }
            let mut solutions = [RigidTransform::IDENTITY; MAX_P3P_SOLUTIONS];
            let count = solve_p3p(&rays, &points, &mut solutions);
            assert!(count > 0, "case {case}: no solution");
            let (rotation_rad, translation_m) = solutions[..count]
                .iter()
                .map(|s| s.distance_to(&camera_from_world))
                .min_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)))
                .unwrap();
            worst_rotation_rad = worst_rotation_rad.max(rotation_rad);
            worst_translation_m = worst_translation_m.max(translation_m);
            // Every solution maps the points onto the rays.
            for solution in &solutions[..count] {
                for (ray, point) in rays.iter().zip(&points) {
                    let direction = solution.transform_point(*point).try_normalize().unwrap();
                    assert!((direction - *ray).length() < 1e-7, "case {case}");
                }
            }
        }
        assert!(
            worst_rotation_rad < 1e-7 && worst_translation_m < 1e-6,
            "worst {worst_rotation_rad:e} rad, {worst_translation_m:e} m"
        );
    }
}
