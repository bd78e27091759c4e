//! The small fixed-size dense linear algebra of pose problems: 6-vectors and symmetric 6×6
//! matrices (rotation about camera x, y, z, then translation along them), with a Cholesky solve,
//! a bound on the smallest eigenvalue, a Jacobi eigen-decomposition and a pseudo-inverse. The
//! anchor solver and the refinement both use it. Written out because the crate has no matrix
//! library and these sizes are too small to want one; fixed sizes, no allocation.

// Index notation reads as the textbook algorithms.
#![allow(clippy::needless_range_loop)]

/// Number of pose parameters.
pub(crate) const N: usize = 6;

/// A 6-vector.
pub(crate) type Vec6 = [f64; N];
/// A 6×6 matrix, row-major (symmetric wherever a function says so).
pub(crate) type Mat6 = [[f64; N]; N];

/// The zero vector.
pub(crate) const ZERO6: Vec6 = [0.0; N];
/// The zero matrix.
pub(crate) const ZERO66: Mat6 = [[0.0; N]; N];

/// The identity.
pub(crate) fn identity() -> Mat6 {
    let mut m = ZERO66;
    for (i, row) in m.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    m
}

/// `m += w · a aᵀ`.
#[inline]
pub(crate) fn add_outer(m: &mut Mat6, a: &Vec6, w: f64) {
    for i in 0..N {
        let wa = w * a[i];
        for j in 0..N {
            m[i][j] += wa * a[j];
        }
    }
}

/// `v += w · a`.
#[inline]
pub(crate) fn add_scaled(v: &mut Vec6, a: &Vec6, w: f64) {
    for i in 0..N {
        v[i] += w * a[i];
    }
}

/// `a + b`.
pub(crate) fn add(a: &Mat6, b: &Mat6) -> Mat6 {
    let mut m = *a;
    for i in 0..N {
        for j in 0..N {
            m[i][j] += b[i][j];
        }
    }
    m
}

/// `factor · m`.
pub(crate) fn scale(m: &Mat6, factor: f64) -> Mat6 {
    let mut out = *m;
    for row in &mut out {
        for v in row.iter_mut() {
            *v *= factor;
        }
    }
    out
}

/// `m · v`.
pub(crate) fn mul_vec(m: &Mat6, v: &Vec6) -> Vec6 {
    let mut out = ZERO6;
    for i in 0..N {
        out[i] = (0..N).map(|j| m[i][j] * v[j]).sum();
    }
    out
}

/// `d · m · d` for a diagonal `d` (a change of units).
pub(crate) fn scale_sym(m: &Mat6, d: &Vec6) -> Mat6 {
    let mut out = *m;
    for i in 0..N {
        for j in 0..N {
            out[i][j] *= d[i] * d[j];
        }
    }
    out
}

/// Solves `m · x = b` for a symmetric positive definite `m` by Cholesky factorisation.
///
/// `None` when a pivot is not positive (the matrix is not positive definite, or singular to
/// working precision) or the result is not finite; callers then damp more.
pub(crate) fn solve_spd(m: &Mat6, b: &Vec6) -> Option<Vec6> {
    let lower = cholesky(m)?;
    let mut y = ZERO6;
    for i in 0..N {
        let mut sum = b[i];
        for k in 0..i {
            sum -= lower[i][k] * y[k];
        }
        y[i] = sum / lower[i][i];
    }
    let mut x = ZERO6;
    for i in (0..N).rev() {
        let mut sum = y[i];
        for k in (i + 1)..N {
            sum -= lower[k][i] * x[k];
        }
        x[i] = sum / lower[i][i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// A lower bound on the smallest eigenvalue of a symmetric positive definite matrix:
/// `1 / trace(A⁻¹)` (as `trace(A⁻¹) = Σ 1/λᵢ ≥ 1/λ_min`), from its Cholesky factor `L`
/// (`trace(A⁻¹) = ‖L⁻¹‖²_F`). Cheap next to an eigen-decomposition, so it decides whether one is
/// needed. `None` when `a` is not positive definite.
pub(crate) fn min_eigenvalue_lower_bound(a: &Mat6) -> Option<f64> {
    let lower = cholesky(a)?;
    let mut sum_sq = 0.0;
    // Column j of L⁻¹ by forward substitution on e_j.
    for j in 0..N {
        let mut column = ZERO6;
        for i in j..N {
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

/// The Cholesky factor `L` (`a = L Lᵀ`) of a symmetric positive definite matrix; `None` when a
/// pivot is not positive.
fn cholesky(a: &Mat6) -> Option<Mat6> {
    let mut lower = ZERO66;
    for i in 0..N {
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

/// Sweep limit of [`symmetric_eigen`] (it converges quadratically; 6–8 sweeps reach rounding).
const JACOBI_MAX_SWEEPS: usize = 30;

/// Eigen-decomposition of a symmetric matrix by cyclic Jacobi rotations: `(eigenvalues,
/// eigenvectors)`, eigenvalues ascending, eigenvector `k` (unit length) in `eigenvectors[k]`.
///
/// Jacobi because it is short, unconditionally stable and accurate for the small eigenvalues that
/// matter here (the directions a problem leaves free); 6×6 converges in a handful of sweeps.
pub(crate) fn symmetric_eigen(a: &Mat6) -> (Vec6, Mat6) {
    let mut m = *a;
    // Symmetrise against rounding in the caller's sums.
    for i in 0..N {
        for j in 0..i {
            let mean = 0.5 * (m[i][j] + m[j][i]);
            m[i][j] = mean;
            m[j][i] = mean;
        }
    }
    let mut vectors = identity();
    let norm = m.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
    for _ in 0..JACOBI_MAX_SWEEPS {
        let off_diagonal = (0..N)
            .flat_map(|p| ((p + 1)..N).map(move |q| (p, q)))
            .map(|(p, q)| m[p][q] * m[p][q])
            .sum::<f64>()
            .sqrt();
        let is_diagonal = off_diagonal <= 1e-15 * norm || !off_diagonal.is_finite();
        if is_diagonal {
            break;
        }
        for p in 0..N {
            for q in (p + 1)..N {
                if m[p][q] == 0.0 {
                    continue;
                }
                // The rotation in the (p, q) plane that zeroes m[p][q] (Golub & Van Loan 8.5.2).
                let theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
                let t = if theta == 0.0 {
                    1.0
                } else {
                    theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
                };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..N {
                    let (mkp, mkq) = (m[k][p], m[k][q]);
                    m[k][p] = c * mkp - s * mkq;
                    m[k][q] = s * mkp + c * mkq;
                }
                for k in 0..N {
                    let (mpk, mqk) = (m[p][k], m[q][k]);
                    m[p][k] = c * mpk - s * mqk;
                    m[q][k] = s * mpk + c * mqk;
                }
                for k in 0..N {
                    let (vp, vq) = (vectors[p][k], vectors[q][k]);
                    vectors[p][k] = c * vp - s * vq;
                    vectors[q][k] = s * vp + c * vq;
                }
            }
        }
    }
    let mut order: [usize; N] = std::array::from_fn(|i| i);
    order.sort_by(|&i, &j| m[i][i].total_cmp(&m[j][j]));
    (
        std::array::from_fn(|k| m[order[k]][order[k]]),
        std::array::from_fn(|k| vectors[order[k]]),
    )
}

/// Inverse of a symmetric positive semi-definite matrix, with eigenvalues at or below
/// `min_eigenvalue` treated as zero (pseudo-inverse).
pub(crate) fn pseudo_inverse_sym(m: &Mat6, min_eigenvalue: f64) -> Mat6 {
    let (values, vectors) = symmetric_eigen(m);
    let mut out = ZERO66;
    for (value, vector) in values.iter().zip(&vectors) {
        if *value > min_eigenvalue {
            add_outer(&mut out, vector, 1.0 / value);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mul(a: &Mat6, b: &Mat6) -> Mat6 {
        std::array::from_fn(|i| std::array::from_fn(|j| (0..N).map(|k| a[i][k] * b[k][j]).sum()))
    }

    fn sample_spd() -> Mat6 {
        let mut m = ZERO66;
        let rows: [Vec6; 7] = [
            [1.0, 2.0, 0.0, -1.0, 0.5, 0.0],
            [0.0, 1.0, 3.0, 0.0, 0.0, 1.0],
            [2.0, 0.0, 1.0, 1.0, -1.0, 0.0],
            [0.0, 0.0, 0.0, 2.0, 1.0, 1.0],
            [1.0, -1.0, 1.0, 0.0, 3.0, 0.0],
            [0.0, 0.5, 0.0, 0.0, 0.0, 2.0],
            [0.3, 0.0, -0.2, 0.1, 0.0, 0.4],
        ];
        for r in &rows {
            add_outer(&mut m, r, 1.0);
        }
        m
    }

    #[test]
    fn cholesky_solves_and_rejects_indefinite() {
        let mut m = sample_spd();
        let x_true = [1.0, -2.0, 0.5, 3.0, 0.0, -1.0];
        let b = mul_vec(&m, &x_true);
        let x = solve_spd(&m, &b).unwrap();
        for i in 0..N {
            assert!((x[i] - x_true[i]).abs() < 1e-9, "{x:?}");
        }
        assert!(solve_spd(&ZERO66, &b).is_none());
        m[2][2] = -1.0;
        assert!(solve_spd(&m, &b).is_none());
    }

    #[test]
    fn eigen_reconstructs_sorted_and_bound_holds() {
        let m = sample_spd();
        let (values, vectors) = symmetric_eigen(&m);
        for k in 1..N {
            assert!(values[k] >= values[k - 1]);
        }
        for k in 0..N {
            let mv = mul_vec(&m, &vectors[k]);
            for i in 0..N {
                assert!((mv[i] - values[k] * vectors[k][i]).abs() < 1e-9, "pair {k}");
            }
            let length: f64 = vectors[k].iter().map(|x| x * x).sum();
            assert!((length - 1.0).abs() < 1e-12);
        }
        let bound = min_eigenvalue_lower_bound(&m).unwrap();
        assert!(
            bound <= values[0] && bound >= values[0] / 6.0,
            "{bound} vs {}",
            values[0]
        );
        let inverse = pseudo_inverse_sym(&m, 0.0);
        let product = mul(&inverse, &m);
        for i in 0..N {
            for j in 0..N {
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((product[i][j] - expected).abs() < 1e-8);
            }
        }
    }
}
