//! The cost at one pyramid level and its minimisation (Levenberg–Marquardt on robust residuals).
//!
//! The state is `delta = camera_from_lidar · start⁻¹`, a small rigid motion of the camera frame:
//! with the edge points precomputed in the start camera frame (`q = start · p`), a point lands at
//! `delta · q`. Its parameters `(ω, v)` are the rotation vector about the camera axes (the camera
//! turns about its own centre) and the translation of the scene in camera axes. Increments are
//! applied on the left, `delta ← Exp(Δ) · delta`, so `∂(delta · q)/∂(Δω, Δv) = [−[p]ₓ, I]`.
//!
//! The objective is a negative log-likelihood:
//! - edges: `s · Σ wᵢ ρ(dᵢ)` where `dᵢ` is the distance (pixels) from the projected lidar edge to
//!   the line through the nearest image edge of its orientation channel (along that edge's normal:
//!   point-to-line, sub-pixel), less a dead zone (the edge lies somewhere in the gap between
//!   the two lidar samples that found it, so a distance inside the gap's central part costs
//!   nothing: [`EdgeSample::dead_zone_px`]), `ρ` the Geman–McClure loss, and `s` one over the
//!   edge noise variance times the correlation inflation (nearby edge points are not
//!   independent);
//! - anchors: `½ Σ |π(delta · qₖ) − uvₖ|² / σₖ²`, in full-resolution pixels;
//! - the start prior: `½ |ω / σ_ω|² + ½ |v / σ_v|²`.
//!
//! Poses outside the search bound cost `+∞`.

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

use glam::{DVec2, DVec3};

use super::SolverOptions;
use super::image::{EdgeLevel, SoftEdgeMaps};
use super::nid::NidTerm;
use crate::camera::CameraModel;
use crate::linalg::{self, Mat6, N, Vec6, ZERO6, ZERO66};
use crate::pose::RigidTransform;

/// A lidar edge point prepared for one level.
#[derive(Debug, Clone, Copy)]
pub(crate) struct EdgeSample {
    /// The point in the start camera frame.
    pub q: DVec3,
    /// The orientation channel it is matched against.
    pub channel: u8,
    /// Its weight (the edge's weight times any bootstrap multiplicity).
    pub weight: f64,
    /// The image block it lies in at the level's reference pose (for correlation and bootstrap).
    pub block: u32,
    /// Distances up to this (pixels of the level) cost nothing, longer ones count beyond it.
    /// The Gauss–Newton information stays that of the plain distance.
    pub dead_zone_px: f64,
}

/// An anchor prepared for the cost.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AnchorTerm {
    /// The anchor's 3D point in the start camera frame.
    pub q: DVec3,
    /// The pixel it must project to (full resolution).
    pub pixel: DVec2,
    /// Standard deviation of its reprojection, pixels.
    pub sigma_px: f64,
}

/// Where the distance from a projected lidar edge to the image's edges comes from.
#[derive(Debug, Clone, Copy)]
pub(crate) enum EdgeField<'a> {
    /// The signed distance to the line through the nearest edge.
    Lines(&'a EdgeLevel),
    /// The soft distance of blurred, strength-weighted edges.
    Soft(&'a SoftEdgeMaps),
}

impl EdgeField<'_> {
    #[inline]
    fn residual(&self, channel: usize, u: f64, v: f64) -> Option<(f64, [f64; 2])> {
        match self {
            EdgeField::Lines(level) => level.residual(channel, u, v),
            EdgeField::Soft(maps) => maps.residual(channel, u, v),
        }
    }
}

/// Everything the objective at one level needs.
#[derive(Debug, Clone)]
pub(crate) struct Problem<'a> {
    pub level: &'a EdgeLevel,
    pub field: EdgeField<'a>,
    pub samples: Vec<EdgeSample>,
    pub anchors: &'a [AnchorTerm],
    pub full_camera: &'a CameraModel,
    /// Cauchy scale, pixels of the level.
    pub robust_scale_px: f64,
    /// The factor `s` of the edge term.
    pub edge_scale: f64,
    /// Standard deviations of the start prior: rotation (rad) ×3, translation (m) ×3.
    pub prior_sigma: Vec6,
    /// Search bound: largest rotation from the start, radians.
    pub max_rotation_rad: f64,
    /// Search bound: largest translation from the start, metres.
    pub max_translation_m: f64,
    /// The intensity term, its weight and its (fixed, positive semi-definite) Hessian.
    pub nid: Option<NidPart<'a>>,
}

/// The NID term of a [`Problem`]: `weight · NID(delta)`.
#[derive(Debug, Clone)]
pub(crate) struct NidPart<'a> {
    pub term: &'a NidTerm,
    pub weight: f64,
    /// Hessian of `weight · NID` by finite differences, eigenvalues clamped at 0.
    pub hessian: Mat6,
}

/// Finite-difference steps of the NID term: rotation (rad) and translation (m).
const NID_STEP: Vec6 = [3e-4, 3e-4, 3e-4, 3e-3, 3e-3, 3e-3];

/// The NID Hessian's steps are this many times [`NID_STEP`]: coarser, to see past the
/// histogram's roughness.
const NID_HESSIAN_STEP_FACTOR: f64 = 4.0;

/// Floor of a Hessian diagonal entry that the damping scales, and the damping added on top, so
/// that a direction without curvature is still damped and the system stays solvable.
const MIN_DAMPED_DIAGONAL: f64 = 1e-12;

impl NidPart<'_> {
    /// `weight · NID` and its central-difference gradient.
    fn value_and_gradient(&self, level: &EdgeLevel, delta: &RigidTransform) -> (f64, Vec6) {
        let value = self.weight * self.term.value(level, delta);
        let mut gradient = ZERO6;
        for (i, g) in gradient.iter_mut().enumerate() {
            let mut step = ZERO6;
            step[i] = NID_STEP[i];
            let plus = self.term.value(level, &apply_step(delta, &step));
            step[i] = -NID_STEP[i];
            let minus = self.term.value(level, &apply_step(delta, &step));
            *g = self.weight * (plus - minus) / (2.0 * NID_STEP[i]);
        }
        (value, gradient)
    }

    /// The Hessian of `weight · NID` at `delta` by finite differences of the value (coarser
    /// steps than the gradient, to see past the histogram's roughness), made positive
    /// semi-definite.
    pub(crate) fn hessian_at(
        term: &NidTerm,
        weight: f64,
        level: &EdgeLevel,
        delta: &RigidTransform,
    ) -> Mat6 {
        let h: Vec6 = std::array::from_fn(|i| NID_HESSIAN_STEP_FACTOR * NID_STEP[i]);
        let f = |a: usize, sa: f64, b: usize, sb: f64| {
            let mut step = ZERO6;
            step[a] += sa * h[a];
            step[b] += sb * h[b];
            term.value(level, &apply_step(delta, &step))
        };
        let f0 = term.value(level, delta);
        let mut hessian = ZERO66;
        for i in 0..N {
            hessian[i][i] = (f(i, 1.0, i, 0.0) - 2.0 * f0 + f(i, -1.0, i, 0.0)) / (h[i] * h[i]);
            for j in 0..i {
                let v = (f(i, 1.0, j, 1.0) - f(i, 1.0, j, -1.0) - f(i, -1.0, j, 1.0)
                    + f(i, -1.0, j, -1.0))
                    / (4.0 * h[i] * h[j]);
                hessian[i][j] = v;
                hessian[j][i] = v;
            }
        }
        let (values, vectors) = linalg::symmetric_eigen(&hessian);
        let mut psd = ZERO66;
        for (value, vector) in values.iter().zip(&vectors) {
            linalg::add_outer(&mut psd, vector, weight * value.max(0.0));
        }
        psd
    }
}

/// The objective and its Gauss–Newton model at one state.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Evaluation {
    /// Total objective.
    pub cost: f64,
    /// The edge term alone.
    pub edge_cost: f64,
    /// Gauss–Newton Hessian of the total objective.
    pub hessian: Mat6,
    /// Gradient of the total objective.
    pub gradient: Vec6,
    /// `Σ wᵢ ωᵢ gᵢ gᵢᵀ` of the edges alone (ωᵢ the robust weights, gᵢ = ∂dᵢ/∂params), unscaled.
    pub edge_information: Mat6,
    /// `Σ wᵢ ωᵢ dᵢ²` and `Σ wᵢ ωᵢ` over the edges in view (for the residual variance).
    pub weighted_squared_distance: f64,
    pub weighted_count: f64,
    /// Edge samples that project onto the image.
    pub num_in_view: usize,
}

impl Evaluation {
    /// Nothing summed yet.
    pub(crate) const ZERO: Self = Self {
        cost: 0.0,
        edge_cost: 0.0,
        hessian: ZERO66,
        gradient: ZERO6,
        edge_information: ZERO66,
        weighted_squared_distance: 0.0,
        weighted_count: 0.0,
        num_in_view: 0,
    };
}

/// The parameters `(ω, v)` of a state.
pub(crate) fn params_of(delta: &RigidTransform) -> Vec6 {
    let w = delta.rotation_vector_rad();
    let t = delta.translation_m;
    [w.x, w.y, w.z, t.x, t.y, t.z]
}

/// The step with parameters `params` (rotation vector, translation): the inverse of
/// [`params_of`].
pub(crate) fn pose_of(params: &Vec6) -> RigidTransform {
    RigidTransform::from_rotation_vector(
        DVec3::new(params[0], params[1], params[2]),
        DVec3::new(params[3], params[4], params[5]),
    )
}

/// `Exp(step) · delta`.
pub(crate) fn apply_step(delta: &RigidTransform, step: &Vec6) -> RigidTransform {
    pose_of(step).compose(delta)
}

/// The part of the signed distance `r` beyond the dead zone `±dead_zone` (0 inside it).
#[inline]
fn beyond_dead_zone(r: f64, dead_zone: f64) -> f64 {
    if r.abs() <= dead_zone {
        0.0
    } else {
        r - dead_zone.copysign(r)
    }
}

/// The row `[p × ∂r/∂p, ∂r/∂p]` of the Jacobian of a residual `r(p)` w.r.t. the parameters.
#[inline]
fn jacobian_row(p: DVec3, dr_dp: DVec3) -> Vec6 {
    let w = p.cross(dr_dp);
    [w.x, w.y, w.z, dr_dp.x, dr_dp.y, dr_dp.z]
}

impl Problem<'_> {
    /// The Geman–McClure loss `½ d² / (1 + d²/c²)` (it saturates at `c²/2`: an edge point far
    /// from every image edge costs the same wherever it is, so outliers exert no pull) and its
    /// IRLS weight `1 / (1 + d²/c²)²`.
    #[inline]
    fn robust(&self, d: f64) -> (f64, f64) {
        let c2 = self.robust_scale_px * self.robust_scale_px;
        let x = d * d / c2;
        let denominator = 1.0 + x;
        (0.5 * d * d / denominator, 1.0 / (denominator * denominator))
    }

    /// Whether a state lies inside the search bound.
    pub(crate) fn is_inside_bound(&self, delta: &RigidTransform) -> bool {
        delta.rotation_angle_rad() <= self.max_rotation_rad
            && delta.translation_m.length() <= self.max_translation_m
    }

    /// The objective only (for grid searches).
    pub(crate) fn cost(&self, delta: &RigidTransform) -> f64 {
        self.evaluate_impl(delta, false).cost
    }

    /// The objective and its Gauss–Newton model.
    pub(crate) fn evaluate(&self, delta: &RigidTransform) -> Evaluation {
        self.evaluate_impl(delta, true)
    }

    fn evaluate_impl(&self, delta: &RigidTransform, with_model: bool) -> Evaluation {
        let mut e = Evaluation::ZERO;
        if !self.is_inside_bound(delta) {
            e.cost = f64::INFINITY;
            return e;
        }
        let camera = &self.level.camera;
        let rotation = delta.rotation_matrix();
        let translation = delta.translation_m;
        let mut edge_sum = 0.0;
        let cap_loss = self.robust(self.level.max_distance_px).0;
        for s in &self.samples {
            let channel = usize::from(s.channel);
            let p = rotation * s.q + translation;
            let sampled = if with_model {
                camera.project_with_jacobian(p).and_then(|(uv, jp)| {
                    self.field.residual(channel, uv.x, uv.y).map(|(r, n)| {
                        let dr_dp = DVec3::new(
                            n[0] * jp[0][0] + n[1] * jp[1][0],
                            n[0] * jp[0][1] + n[1] * jp[1][1],
                            n[0] * jp[0][2] + n[1] * jp[1][2],
                        );
                        (r, Some(dr_dp))
                    })
                })
            } else {
                camera
                    .project(p)
                    .and_then(|uv| self.field.residual(channel, uv.x, uv.y))
                    .map(|(r, _)| (r, None))
            };
            let Some((r, dr_dp)) = sampled else {
                // Off the image or no edge near: the cost of "no match", no pull.
                edge_sum += s.weight * cap_loss;
                continue;
            };
            e.num_in_view += 1;
            let r = beyond_dead_zone(r, s.dead_zone_px);
            let (loss, irls) = self.robust(r);
            edge_sum += s.weight * loss;
            if let Some(dr_dp) = dr_dp {
                let g = jacobian_row(p, dr_dp);
                let w = s.weight * irls;
                linalg::add_outer(&mut e.edge_information, &g, w);
                linalg::add_scaled(&mut e.gradient, &g, self.edge_scale * w * r);
                e.weighted_squared_distance += w * r * r;
                e.weighted_count += w;
            }
        }
        e.edge_cost = self.edge_scale * edge_sum;
        e.cost = e.edge_cost;
        if with_model {
            for i in 0..N {
                for j in 0..N {
                    e.hessian[i][j] = self.edge_scale * e.edge_information[i][j];
                }
            }
        }
        for a in self.anchors {
            let p = rotation * a.q + translation;
            let Some((uv, jp)) = self.full_camera.project_with_jacobian(p) else {
                e.cost = f64::INFINITY;
                return e;
            };
            let residual = (uv - a.pixel) / a.sigma_px;
            e.cost += 0.5 * residual.length_squared();
            if with_model {
                for (m, r) in [residual.x, residual.y].into_iter().enumerate() {
                    let dr_dp = DVec3::new(jp[m][0], jp[m][1], jp[m][2]) / a.sigma_px;
                    let g = jacobian_row(p, dr_dp);
                    linalg::add_outer(&mut e.hessian, &g, 1.0);
                    linalg::add_scaled(&mut e.gradient, &g, r);
                }
            }
        }
        if let Some(nid) = &self.nid {
            if with_model {
                let (value, gradient) = nid.value_and_gradient(self.level, delta);
                e.cost += value;
                for i in 0..N {
                    e.gradient[i] += gradient[i];
                    for j in 0..N {
                        e.hessian[i][j] += nid.hessian[i][j];
                    }
                }
            } else {
                e.cost += nid.weight * nid.term.value(self.level, delta);
            }
        }
        let params = params_of(delta);
        for i in 0..N {
            let inv_var = 1.0 / (self.prior_sigma[i] * self.prior_sigma[i]);
            e.cost += 0.5 * params[i] * params[i] * inv_var;
            if with_model {
                e.hessian[i][i] += inv_var;
                e.gradient[i] += params[i] * inv_var;
            }
        }
        e
    }

    /// The information the anchors carry at a state (Gauss–Newton), for the uncertainty.
    pub(crate) fn anchor_information(&self, delta: &RigidTransform) -> Mat6 {
        let mut info = ZERO66;
        for a in self.anchors {
            let p = delta.transform_point(a.q);
            if let Some((_, jp)) = self.full_camera.project_with_jacobian(p) {
                for row in jp {
                    let dr_dp = DVec3::new(row[0], row[1], row[2]) / a.sigma_px;
                    linalg::add_outer(&mut info, &jacobian_row(p, dr_dp), 1.0);
                }
            }
        }
        info
    }
}

/// Which parameters may move.
pub(crate) type FreeMask = [bool; N];

/// Result of a minimisation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Minimum {
    pub delta: RigidTransform,
    pub iterations: usize,
}

/// What Levenberg–Marquardt minimises: one camera's [`Problem`], or a joint objective over
/// several cameras and scans that share one motion (`super::joint`).
pub(crate) trait Objective {
    /// The objective and its Gauss–Newton model at `delta`.
    fn evaluate(&self, delta: &RigidTransform) -> Evaluation;
}

impl Objective for Problem<'_> {
    fn evaluate(&self, delta: &RigidTransform) -> Evaluation {
        Problem::evaluate(self, delta)
    }
}

/// Levenberg–Marquardt from `delta`, moving only the free parameters, for at most
/// `max_iterations`.
pub(crate) fn minimise<O: Objective + ?Sized>(
    problem: &O,
    delta: RigidTransform,
    free: &FreeMask,
    settings: &SolverOptions,
    max_iterations: usize,
) -> Minimum {
    let mut current = delta;
    let mut evaluation = problem.evaluate(&current);
    let mut lambda = settings.initial_damping;
    let mut iterations = 0;
    while iterations < max_iterations && evaluation.cost.is_finite() {
        iterations += 1;
        let mut a = evaluation.hessian;
        let mut b = evaluation.gradient;
        for i in 0..N {
            if free[i] {
                a[i][i] += lambda * a[i][i].max(MIN_DAMPED_DIAGONAL) + MIN_DAMPED_DIAGONAL;
            } else {
                for j in 0..N {
                    a[i][j] = 0.0;
                    a[j][i] = 0.0;
                }
                a[i][i] = 1.0;
                b[i] = 0.0;
            }
        }
        let Some(step) = linalg::solve_spd(&a, &b) else {
            lambda *= settings.singular_damping_increase;
            if lambda > settings.max_damping {
                break;
            }
            continue;
        };
        let step: Vec6 = std::array::from_fn(|i| -step[i]);
        let candidate = apply_step(&current, &step);
        let candidate_evaluation = problem.evaluate(&candidate);
        if candidate_evaluation.cost < evaluation.cost {
            let decrease = evaluation.cost - candidate_evaluation.cost;
            current = candidate;
            evaluation = candidate_evaluation;
            lambda = (lambda / settings.damping_decrease).max(settings.min_damping);
            let rotation_step = (step[0] * step[0] + step[1] * step[1] + step[2] * step[2]).sqrt();
            let translation_step =
                (step[3] * step[3] + step[4] * step[4] + step[5] * step[5]).sqrt();
            let is_tiny_step = rotation_step < settings.converged_rotation_step_rad
                && translation_step < settings.converged_translation_step_m;
            let is_tiny_decrease =
                decrease < settings.converged_relative_decrease * evaluation.cost.abs().max(1.0);
            if is_tiny_step || is_tiny_decrease {
                break;
            }
        } else {
            lambda *= settings.damping_increase;
            if lambda > settings.max_damping {
                break;
            }
        }
    }
    Minimum {
        delta: current,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::beyond_dead_zone;

    #[test]
    fn distances_inside_the_dead_zone_are_free_and_longer_ones_count_beyond_it() {
        assert_eq!(beyond_dead_zone(1.0, 1.25), 0.0);
        assert_eq!(beyond_dead_zone(-1.25, 1.25), 0.0);
        assert!((beyond_dead_zone(3.0, 1.25) - 1.75).abs() < 1e-12);
        assert!((beyond_dead_zone(-3.0, 1.25) + 1.75).abs() < 1e-12);
        // No zone: the distance itself.
        assert_eq!(beyond_dead_zone(-0.4, 0.0), -0.4);
    }
}
