//! The result's uncertainty: its covariance (the fused information on the free axes and what
//! the held axes feed into them, widened where scene and person disagree beyond both) and the
//! radii that hold the error with a given probability.

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

use super::fusion::{NO_INFORMATION, PersonEstimate, ZERO_EIGENVALUE, restricted_to_free};
use super::solver::FreeMask;
use crate::linalg::{self, Mat6, N, Vec6, ZERO66};
use crate::protocol::Uncertainty;

/// Probabilities are kept this far inside `(0, 1)`, where the quantiles are finite.
const PROBABILITY_MARGIN: f64 = 1e-6;

/// Acklam's approximation switches to its tail form below this probability (and above one
/// minus it).
const ACKLAM_TAIL_PROBABILITY: f64 = 0.02425;

/// `D² / k` when the squared Mahalanobis distance `D²` between the scene's and the person's
/// estimates on the `k` free axes exceeds the χ²ₖ quantile at `confidence` (the two then
/// disagree more than their covariances allow), else 1.
pub(super) fn consistency_ratio(
    scene_params: &Vec6,
    scene_covariance: &Mat6,
    person: &PersonEstimate,
    free: &FreeMask,
    confidence: f64,
) -> f64 {
    let person_covariance = linalg::pseudo_inverse_sym(&person.information, ZERO_EIGENVALUE);
    let sum = restricted_to_free(&linalg::add(scene_covariance, &person_covariance), free);
    let difference: Vec6 = std::array::from_fn(|i| {
        if free[i] {
            scene_params[i] - person.params[i]
        } else {
            0.0
        }
    });
    let dof = free.iter().filter(|f| **f).count();
    let Some(weighted) = linalg::solve_spd(&sum, &difference) else {
        return 1.0;
    };
    let distance_squared: f64 = difference.iter().zip(&weighted).map(|(a, b)| a * b).sum();
    let is_inconsistent =
        dof > 0 && distance_squared > chi_squared_quantile(dof as f64, confidence);
    if is_inconsistent {
        distance_squared / dof as f64
    } else {
        1.0
    }
}

/// The covariance when the held axes keep the start's uncertainty (the prior) and the free axes
/// are estimated given them: `C_ff = H_ff⁻¹ + K C_hh Kᵀ` with `K = H_ff⁻¹ H_fh`.
pub(super) fn held_axes_covariance(posterior: &Mat6, free: &FreeMask, prior_sigma: &Vec6) -> Mat6 {
    let h_ff = restricted_to_free(posterior, free);
    let inv_ff = linalg::pseudo_inverse_sym(&h_ff, NO_INFORMATION);
    let mut covariance = ZERO66;
    for i in 0..N {
        for j in 0..N {
            if free[i] && free[j] {
                covariance[i][j] = inv_ff[i][j];
            }
        }
    }
    for h in 0..N {
        if free[h] {
            continue;
        }
        let var_h = prior_sigma[h] * prior_sigma[h];
        covariance[h][h] = var_h;
        // Gain of the free axes on the held one: −H_ff⁻¹ H_fh.
        let mut gain = [0.0; N];
        for (i, g) in gain.iter_mut().enumerate() {
            if free[i] {
                *g = -(0..N)
                    .filter(|&j| free[j])
                    .map(|j| inv_ff[i][j] * posterior[j][h])
                    .sum::<f64>();
            }
        }
        for i in 0..N {
            for j in 0..N {
                if free[i] && free[j] {
                    covariance[i][j] += gain[i] * gain[j] * var_h;
                }
            }
            if free[i] {
                covariance[i][h] += gain[i] * var_h;
                covariance[h][i] += gain[i] * var_h;
            }
        }
    }
    covariance
}

/// Radii holding the rotation (degrees) and translation (metres) error with probability
/// `confidence` under a Gaussian with this covariance: `|x|²` is a weighted sum of χ²₁ variables,
/// approximated by a scaled χ² with matched moments (Welch–Satterthwaite), its quantile by
/// Wilson–Hilferty.
pub(super) fn uncertainty_radii(covariance: &Mat6, confidence: f64) -> Uncertainty {
    let radius = |offset: usize| {
        let mut block = ZERO66;
        for i in 0..3 {
            for j in 0..3 {
                block[i][j] = covariance[offset + i][offset + j];
            }
        }
        let (values, _) = linalg::symmetric_eigen(&block);
        let values: Vec<f64> = values.iter().map(|v| v.max(0.0)).collect();
        let sum: f64 = values.iter().sum();
        let sum_sq: f64 = values.iter().map(|v| v * v).sum();
        let has_variance = sum > 0.0;
        if !has_variance {
            return 0.0;
        }
        let scale = sum_sq / sum;
        let dof = sum * sum / sum_sq;
        (scale * chi_squared_quantile(dof, confidence)).sqrt()
    };
    Uncertainty {
        rotation_deg: radius(0).to_degrees(),
        translation_m: radius(3),
    }
}

/// Wilson–Hilferty approximation of the χ² quantile with `dof` degrees of freedom.
fn chi_squared_quantile(dof: f64, probability: f64) -> f64 {
    let z =
        standard_normal_quantile(probability.clamp(PROBABILITY_MARGIN, 1.0 - PROBABILITY_MARGIN));
    let a = 2.0 / (9.0 * dof);
    (dof * (1.0 - a + z * a.sqrt()).powi(3)).max(0.0)
}

/// The standard normal quantile (Acklam's rational approximation, |error| < 1.2e-9).
fn standard_normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let low = ACKLAM_TAIL_PROBABILITY;
    if p < low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -standard_normal_quantile(1.0 - p)
    }
}
