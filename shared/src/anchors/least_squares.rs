//! Levenberg–Marquardt on the anchors' reprojection error in pixels, with an optional robust loss,
//! and the weak prior towards the asked pose in the directions the anchors leave free.
//!
//! Parameters: a left perturbation of `camera_from_lidar` in the camera frame,
//! `R ← exp(ω) R`, `t ← exp(ω) t + v`, so a point in the camera frame moves by `ω × p + v` and the
//! pose Jacobian of a point is `[−[p]× | I]`, chained with [`CameraModel::project_with_jacobian`].
//! The rotation is scaled by the scene distance `ℓ` (`ω ℓ`, in metres) so that both halves of
//! the 6-vector have the same unit and the normal equations are well balanced.
//!
//! The prior `w² (|c − c_asked|² + |ℓ θ|²)` is not added to the cost: a finite weight would bias
//! every solution by about `w² · distance / λ` (with `λ` the anchors' curvature), and a weight
//! small enough not to bias is too small for LM to follow along a curved free direction. It is
//! used in its limit instead: the pixel cost is minimised alone, then the pose steps towards the
//! asked one within the directions whose curvature is below `w²` (where the prior would outweigh
//! the anchors), and the pixel cost is minimised again from there. Determined directions are
//! therefore not biased at all; free ones end (locally) nearest the asked pose.

use glam::{DMat3, DQuat, DVec3};

use super::geometry::{angle_between, rotation_vector};
use super::{AnchorError, AnchorParams, PreparedAnchor};
use crate::camera::CameraModel;
use crate::linalg::{Mat6, min_eigenvalue_lower_bound, solve_spd, symmetric_eigen};
use crate::pose::RigidTransform;

/// Outer steps towards the asked pose along free directions, each followed by a re-solve.
const MAX_FREE_STEPS: usize = 8;

/// Halvings of a free step that raises the pixel cost, before giving up on moving further.
const MAX_FREE_STEP_HALVINGS: usize = 4;

/// Gauss–Newton iterations of the hand prior (it settles in a few: the start is the anchors' own
/// optimum and the pull is weak where it acts).
const MAX_HAND_PRIOR_ITERATIONS: usize = 10;

/// The hand prior has settled when a step is shorter than this, metres (scaled pose units).
const HAND_PRIOR_STEP_TOLERANCE_M: f64 = 1e-7;

/// The loss applied to each anchor's squared pixel residual `s = |r|²`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Loss {
    /// Plain least squares, `ρ(s) = s`: the estimate for Gaussian pixel noise.
    Squared,
    /// Cauchy, `ρ(s) = c² ln(1 + s/c²)`: residuals well beyond `c` pull with weight `c²/s`, so
    /// one bad anchor cannot drag the pose far while the others decide.
    Cauchy {
        /// `c`, in pixels.
        scale_px: f64,
    },
}

impl Loss {
    /// `(ρ(s), ρ'(s))`.
    #[inline]
    fn evaluate(self, squared_px: f64) -> (f64, f64) {
        match self {
            Loss::Squared => (squared_px, 1.0),
            Loss::Cauchy { scale_px } => {
                let c2 = scale_px * scale_px;
                let ratio = squared_px / c2;
                (c2 * ratio.ln_1p(), 1.0 / (1.0 + ratio))
            }
        }
    }
}

/// The asked pose, as the prior sees it.
#[derive(Debug, Clone, Copy)]
pub(super) struct Prior {
    /// The asked rotation (unit).
    pub asked_rotation: DQuat,
    /// The asked camera centre in the lidar frame, metres.
    pub asked_centre: DVec3,
    /// `w`, pixels per metre: directions with curvature below `w²` count as free.
    pub weight_px_per_m: f64,
    /// `ℓ`, metres per radian.
    pub scene_scale_m: f64,
}

impl Prior {
    /// The pose metric: `|c − c_asked|² + (ℓ · θ)²`, with `θ` the angle of `R R_askedᵀ` (an angle
    /// counted as the distance it moves points at the anchors' distance), square metres.
    pub(super) fn distance_sq_to_asked(&self, camera_from_lidar: &RigidTransform) -> f64 {
        let centre = camera_from_lidar.inverse().translation_m;
        let angle_rad =
            rotation_vector(camera_from_lidar.rotation * self.asked_rotation.conjugate()).length();
        let turn_m = self.scene_scale_m * angle_rad;
        (centre - self.asked_centre).length_squared() + turn_m * turn_m
    }
}

/// One least-squares problem over a subset of the anchors.
pub(super) struct Problem<'a> {
    /// The camera.
    pub camera: &'a CameraModel,
    /// All anchors (validated).
    pub anchors: &'a [PreparedAnchor],
    /// Which anchors take part.
    pub is_active: &'a [bool],
    /// The loss on each residual.
    pub loss: Loss,
    /// The pull towards the asked pose.
    pub prior: Prior,
    /// Iteration limits and tolerances.
    pub params: &'a AnchorParams,
}

/// The residual of an anchor at a pose, in pixels, and whether it projects at all.
///
/// An anchor whose point does not project (behind the camera, or beyond the lens's valid field)
/// gets a pixel-equivalent residual instead: the angle between its pixel ray and the direction to
/// the point, times the mean focal length. It is close to the pixel residual for small errors near
/// the image centre, finite, and large for a point behind the camera.
#[inline]
pub(super) fn anchor_residual_px(
    camera: &CameraModel,
    anchor: &PreparedAnchor,
    point_in_camera: DVec3,
) -> (f64, bool) {
    match camera.project(point_in_camera) {
        Some(pixel) => ((pixel - anchor.pixel).length(), true),
        None => (angular_residual_px(camera, anchor, point_in_camera), false),
    }
}

/// See [`anchor_residual_px`].
#[inline]
fn angular_residual_px(
    camera: &CameraModel,
    anchor: &PreparedAnchor,
    point_in_camera: DVec3,
) -> f64 {
    let focal_px = 0.5 * (camera.fx.abs() + camera.fy.abs());
    let angle_rad = angle_between(anchor.ray_in_camera, point_in_camera);
    // A point at the camera centre has no direction: count it as the worst case.
    let angle_rad = if angle_rad.is_finite() {
        angle_rad
    } else {
        std::f64::consts::PI
    };
    focal_px * angle_rad
}

/// Normal equations at one pose.
struct Linearization {
    hessian: Mat6,
    gradient: [f64; 6],
    cost: f64,
}

impl Problem<'_> {
    /// Least squares from `start`, then steps towards the asked pose along the directions the
    /// anchors leave free (see the module documentation).
    pub(super) fn solve(&self, start: &RigidTransform) -> Result<RigidTransform, AnchorError> {
        let mut pose = self.least_squares(start)?;
        let curvature_limit = self.prior.weight_px_per_m * self.prior.weight_px_per_m;
        for _ in 0..MAX_FREE_STEPS {
            let linearization = self.linearize(&pose);
            let Some(step) = self.free_step(&pose, &linearization.hessian, curvature_limit) else {
                break;
            };
            let cost = linearization.cost;
            let distance_sq = self.distance_sq_to_asked(&pose);
            let mut fraction = 1.0;
            let mut moved = None;
            for _ in 0..MAX_FREE_STEP_HALVINGS {
                let candidate = self.apply_step(&pose, &step.map(|s| s * fraction));
                if let Ok(next) = self.least_squares(&candidate) {
                    // Free means free: the pixel cost may only change by rounding.
                    let is_as_good = self.cost(&next) <= cost * (1.0 + 1e-9) + 1e-18;
                    if is_as_good && self.distance_sq_to_asked(&next) < distance_sq {
                        moved = Some(next);
                        break;
                    }
                }
                fraction *= 0.5;
            }
            match moved {
                Some(next) => pose = next,
                None => break,
            }
        }
        Ok(pose)
    }

    /// The step towards the asked pose projected onto the eigenvectors of the pixel cost's
    /// Hessian with eigenvalue below `curvature_limit`; `None` when there are none or the step is
    /// negligible.
    fn free_step(
        &self,
        camera_from_lidar: &RigidTransform,
        hessian: &Mat6,
        curvature_limit: f64,
    ) -> Option<[f64; 6]> {
        // Usually every direction is determined, and a bound says so without the eigenvectors.
        let is_clearly_determined =
            min_eigenvalue_lower_bound(hessian).is_some_and(|bound| bound >= curvature_limit);
        if is_clearly_determined {
            return None;
        }
        let (eigenvalues, eigenvectors) = symmetric_eigen(hessian);
        if eigenvalues.iter().all(|value| *value >= curvature_limit) {
            return None;
        }
        let towards_asked = self.step_to_asked(camera_from_lidar);
        let mut step = [0.0_f64; 6];
        for (value, vector) in eigenvalues.iter().zip(&eigenvectors) {
            if *value < curvature_limit {
                let along: f64 = vector.iter().zip(&towards_asked).map(|(a, b)| a * b).sum();
                for (s, v) in step.iter_mut().zip(vector) {
                    *s += along * v;
                }
            }
        }
        let length = step.iter().map(|s| s * s).sum::<f64>().sqrt();
        (length > self.params.step_tolerance_m && length.is_finite()).then_some(step)
    }

    /// The scaled step `(ωℓ, v)` from `camera_from_lidar` to the asked pose, to first order:
    /// `−ℓ·rotation_vector(R R_askedᵀ)` turns towards the asked rotation, and `v = R (c − c_asked)`
    /// moves the centre onto the asked one (`Δc = −Rᵀ v`).
    fn step_to_asked(&self, camera_from_lidar: &RigidTransform) -> [f64; 6] {
        let rotation_error =
            rotation_vector(camera_from_lidar.rotation * self.prior.asked_rotation.conjugate())
                * self.prior.scene_scale_m;
        let centre = camera_from_lidar.inverse().translation_m;
        let centre_step = camera_from_lidar.rotation * (centre - self.prior.asked_centre);
        [
            -rotation_error.x,
            -rotation_error.y,
            -rotation_error.z,
            centre_step.x,
            centre_step.y,
            centre_step.z,
        ]
    }

    /// The hand prior (see [`AnchorParams::hand_prior_px_per_m`]) from the least-squares pose
    /// `start`: Gauss–Newton on the pixel cost plus, in each eigendirection of its Hessian with
    /// curvature `λ` below `4w²`, a pull towards the asked pose of weight `w² (1 − λ / 4w²)`. A
    /// direction the anchors barely see (curvature near 0) goes to the asked pose, one they see
    /// well (`λ ≥ 4w²`) is solved from the anchors alone, exactly, and the blend between is
    /// continuous (the pose does not jump as anchors are dragged). Where that would make the
    /// pins slip by more than [`AnchorParams::hand_prior_max_slip_px`] (rms over the anchors, a
    /// hand far from what the anchors say), the pull is towards the point on the way from
    /// `start` to the asked pose that keeps the slip at that. `start` is returned when every
    /// direction is seen well, or when the iteration does not settle.
    pub(super) fn with_hand_prior(&self, start: &RigidTransform) -> RigidTransform {
        let Some(pose) = self.towards_target(start, self.prior) else {
            return *start;
        };
        let start_cost = self.cost(start);
        let num_active = self.is_active.iter().filter(|a| **a).count().max(1) as f64;
        let slip_rms_px =
            |pose: &RigidTransform| ((self.cost(pose) - start_cost).max(0.0) / num_active).sqrt();
        let max_slip_px = self.params.hand_prior_max_slip_px;
        let slip_px = slip_rms_px(&pose);
        if slip_px <= max_slip_px {
            return pose;
        }
        // The slip grows about linearly with the distance to the target.
        let fraction = max_slip_px / slip_px;
        let asked_step = self.prior.asked_rotation * start.rotation.conjugate();
        let asked_step = if asked_step.w < 0.0 {
            -asked_step
        } else {
            asked_step
        };
        let start_centre = start.inverse().translation_m;
        let nearer = Prior {
            asked_rotation: (DQuat::IDENTITY.slerp(asked_step, fraction) * start.rotation)
                .normalize(),
            asked_centre: start_centre.lerp(self.prior.asked_centre, fraction),
            ..self.prior
        };
        match self.towards_target(start, nearer) {
            Some(pose) if slip_rms_px(&pose) <= 2.0 * max_slip_px => pose,
            _ => *start,
        }
    }

    /// Gauss–Newton of [`Self::with_hand_prior`] with the pull towards `target`; `None` when
    /// every direction is seen well or it does not settle. The pull's directions and weights
    /// come from the Hessian at `start` (one eigen-decomposition): the prior is then the fixed
    /// quadratic `½ (Δ − b)ᵀ Π (Δ − b)`, with `b` the step to the target, and each iteration
    /// solves `(H + Π) Δ = −g + Π b`.
    fn towards_target(&self, start: &RigidTransform, target: Prior) -> Option<RigidTransform> {
        let problem = Problem {
            prior: target,
            ..*self
        };
        let w2 = self.params.hand_prior_px_per_m.powi(2);
        let limit = 4.0 * w2;
        let at_start = problem.linearize(start);
        let is_clearly_determined =
            min_eigenvalue_lower_bound(&at_start.hessian).is_some_and(|bound| bound >= limit);
        if is_clearly_determined {
            return None;
        }
        let (eigenvalues, eigenvectors) = symmetric_eigen(&at_start.hessian);
        if eigenvalues.iter().all(|value| *value >= limit) {
            return None;
        }
        let mut pull: Mat6 = [[0.0; 6]; 6];
        for (value, vector) in eigenvalues.iter().zip(&eigenvectors) {
            let weight = w2 * (1.0 - value.max(0.0) / limit).max(0.0);
            for a in 0..6 {
                for b in 0..6 {
                    pull[a][b] += weight * vector[a] * vector[b];
                }
            }
        }
        let mut pose = *start;
        let mut linearization = at_start;
        for _ in 0..MAX_HAND_PRIOR_ITERATIONS {
            let towards_target = problem.step_to_asked(&pose);
            let mut system = linearization.hessian;
            let mut rhs = [0.0_f64; 6];
            for a in 0..6 {
                rhs[a] = -linearization.gradient[a];
                for b in 0..6 {
                    system[a][b] += pull[a][b];
                    rhs[a] += pull[a][b] * towards_target[b];
                }
            }
            let step = solve_spd(&system, &rhs)?;
            let length = step.iter().map(|s| s * s).sum::<f64>().sqrt();
            if !length.is_finite() {
                return None;
            }
            pose = problem.apply_step(&pose, &step);
            // Far looser than the least squares' own tolerance: a prior's balance needs no
            // nanometres.
            if length <= HAND_PRIOR_STEP_TOLERANCE_M {
                return Some(pose);
            }
            linearization = problem.linearize(&pose);
        }
        None
    }

    fn distance_sq_to_asked(&self, camera_from_lidar: &RigidTransform) -> f64 {
        self.prior.distance_sq_to_asked(camera_from_lidar)
    }

    /// The pixel cost at a pose: the loss summed over the active anchors.
    pub(super) fn cost(&self, camera_from_lidar: &RigidTransform) -> f64 {
        let rotation = DMat3::from_quat(camera_from_lidar.rotation);
        let mut cost = 0.0;
        for (anchor, _) in self.anchors.iter().zip(self.is_active).filter(|(_, a)| **a) {
            let point_in_camera =
                rotation * anchor.point_in_lidar + camera_from_lidar.translation_m;
            let (residual_px, _) = anchor_residual_px(self.camera, anchor, point_in_camera);
            cost += self.loss.evaluate(residual_px * residual_px).0;
        }
        cost
    }

    fn linearize(&self, camera_from_lidar: &RigidTransform) -> Linearization {
        let rotation = DMat3::from_quat(camera_from_lidar.rotation);
        let inverse_scale = 1.0 / self.prior.scene_scale_m;
        let mut hessian = [[0.0_f64; 6]; 6];
        let mut gradient = [0.0_f64; 6];
        let mut cost = 0.0;
        for (anchor, _) in self.anchors.iter().zip(self.is_active).filter(|(_, a)| **a) {
            let point_in_camera =
                rotation * anchor.point_in_lidar + camera_from_lidar.translation_m;
            let Some((pixel, jacobian)) = self.camera.project_with_jacobian(point_in_camera) else {
                // No gradient here; it still counts in the cost, so steps that move points out
                // of view are rejected.
                let residual_px = angular_residual_px(self.camera, anchor, point_in_camera);
                cost += self.loss.evaluate(residual_px * residual_px).0;
                continue;
            };
            let residual = pixel - anchor.pixel;
            let (rho, weight) = self.loss.evaluate(residual.length_squared());
            cost += rho;
            for (row, residual_k) in jacobian.iter().zip([residual.x, residual.y]) {
                let d_point = DVec3::from_array(*row);
                // ∂r/∂ω = p × ∂r/∂p (from ∂p = ω × p), scaled to ωℓ; ∂r/∂v = ∂r/∂p.
                let d_rotation = point_in_camera.cross(d_point) * inverse_scale;
                let j = [
                    d_rotation.x,
                    d_rotation.y,
                    d_rotation.z,
                    d_point.x,
                    d_point.y,
                    d_point.z,
                ];
                for a in 0..6 {
                    gradient[a] += weight * j[a] * residual_k;
                    for b in 0..=a {
                        hessian[a][b] += weight * j[a] * j[b];
                    }
                }
            }
        }
        mirror_lower_triangle(&mut hessian);
        Linearization {
            hessian,
            gradient,
            cost,
        }
    }

    /// The pose moved by the scaled step `(ωℓ, v)`.
    fn apply_step(&self, camera_from_lidar: &RigidTransform, step: &[f64; 6]) -> RigidTransform {
        let omega = DVec3::new(step[0], step[1], step[2]) / self.prior.scene_scale_m;
        let turn = DQuat::from_scaled_axis(omega);
        RigidTransform {
            rotation: (turn * camera_from_lidar.rotation).normalize(),
            translation_m: turn * camera_from_lidar.translation_m
                + DVec3::new(step[3], step[4], step[5]),
        }
    }

    /// Levenberg–Marquardt on the pixel cost from `start`: Gauss–Newton steps while they lower
    /// the cost; when one does not, damping `μ I` on the scaled normal equations (×10 per
    /// rejected step, ÷10 per accepted one, back to zero when negligible). Converged when a step
    /// is shorter than [`AnchorParams::step_tolerance_m`]; this also ends a run at a minimum that
    /// rounding keeps from being lowered further.
    fn least_squares(&self, start: &RigidTransform) -> Result<RigidTransform, AnchorError> {
        let mut pose = *start;
        let mut linearization = self.linearize(&pose);
        let mut damping = 0.0_f64;
        for _ in 0..self.params.max_iterations {
            let scale = (0..6)
                .map(|k| linearization.hessian[k][k])
                .sum::<f64>()
                .max(f64::MIN_POSITIVE)
                / 6.0;
            // A floor keeps the factorisation possible in directions the anchors leave free;
            // damping does not move the minimum, only the path to it.
            let floor = 1e-12 * scale;
            let mut damped = linearization.hessian;
            for (k, row) in damped.iter_mut().enumerate() {
                row[k] += damping.max(floor);
            }
            let negative_gradient = linearization.gradient.map(|g| -g);
            let Some(step) = solve_spd(&damped, &negative_gradient) else {
                damping = (damping * 10.0).max(1e-9 * scale);
                continue;
            };
            let step_length = step.iter().map(|s| s * s).sum::<f64>().sqrt();
            if step_length <= self.params.step_tolerance_m {
                return Ok(pose);
            }
            let candidate = self.apply_step(&pose, &step);
            let candidate_cost = self.cost(&candidate);
            if candidate_cost < linearization.cost {
                pose = candidate;
                linearization = self.linearize(&pose);
                damping *= 0.1;
                if damping < 1e-15 * scale {
                    damping = 0.0;
                }
            } else {
                damping = (damping * 10.0).max(1e-9 * scale);
            }
        }
        let num_active = self.is_active.iter().filter(|a| **a).count().max(1);
        let rms_px = (self.cost(&pose) / num_active as f64).sqrt();
        Err(AnchorError::NotConverged {
            iterations: self.params.max_iterations,
            rms_px: if rms_px.is_finite() { rms_px } else { f64::MAX },
        })
    }
}

/// Copies the lower triangle of a symmetric matrix (the part accumulated) onto the upper one.
#[allow(
    clippy::needless_range_loop,
    reason = "index notation reads as the textbook algorithm"
)]
fn mirror_lower_triangle(m: &mut Mat6) {
    for a in 0..6 {
        for b in (a + 1)..6 {
            m[a][b] = m[b][a];
        }
    }
}
