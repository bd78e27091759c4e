//! Anchors (the paper's §3.3): pins that tie a lidar point `P` to the image pixel `(u, v)` that was
//! projected onto it, and the solver that turns the pose the user's hand asks for into the nearest
//! pose that keeps every pin in place.
//!
//! [`solve`] (or [`AnchorSolver::solve_into`], which reuses its buffers) takes the asked
//! `camera_from_lidar`, the anchors and the camera model, and returns an [`AnchorSolution`]:
//!
//! - **0 anchors**: the asked pose (6 DoF left).
//! - **1 anchor**: the camera centre as asked; the asked orientation turned by the smallest
//!   rotation that puts `P` on the pixel's ray (4 DoF left: the centre and the roll about the ray).
//! - **2 anchors**: the centre moves to the nearest point of the surface from which `P₁P₂` is seen
//!   under the angle between the two pixel rays (a surface of revolution about the line `P₁P₂`),
//!   the orientation is the unique one mapping the rays onto the directions to `P₁`, `P₂`
//!   (2 DoF left: where on the surface).
//! - **3 anchors**: closed-form P3P (Lambda Twist, up to four poses), the one nearest the asked
//!   pose, polished by least squares on the pixel error (0 DoF left; the hand prior, below,
//!   keeps the asked pose in a direction they barely determine).
//! - **4 or more**: P3P hypotheses on triples scored by a truncated cost (MSAC), ties going to the
//!   one nearest the asked pose; robust least squares (Cauchy) on its inliers, the inlier set
//!   re-decided from the fit until it settles; per-anchor residuals and outlier flags: an anchor
//!   is flagged when its residual stands out (`> max(3 px, 5 × median)`) while the pose solved
//!   without it makes the others agree; the pose returned is the least-squares fit of the anchors
//!   not flagged. With four anchors only two equations are redundant: an error that a pose change
//!   absorbs to within a few pixels cannot be told from a consistent set, and is not flagged.
//!
//! Least squares (three or more anchors) carries a weak prior towards the asked pose that only
//! acts where the anchors leave freedom ([`AnchorParams::prior_weight_px_per_m`]), and the hand
//! prior ([`AnchorParams::hand_prior_px_per_m`]) where they barely determine the pose: three
//! anchors nearly in a line fix the roll about that line only through pick noise, and an exact
//! fit of noisy picks there would make the camera jump by metres.
//!
//! "Nearest" is measured by the camera centre first: for one anchor the centre is kept, for two it
//! is the nearest point of the constraint surface (after which the orientation is unique); where
//! the anchors leave a discrete choice (P3P's solutions, the hypotheses), poses are compared by
//! `|c − c_asked|² + (ℓ · θ)²`, with `θ` the angle between the rotations and `ℓ` the mean
//! distance from the asked centre to the anchors (an angle seen as the distance it moves the
//! anchors).
//!
//! Pixels are distorted image pixels: the closed-form parts use the unprojected rays, the least
//! squares projects through the full camera model, so every distortion model works.
//!
//! Pure computation, no allocation in the 0–2 anchor paths once an [`AnchorSolver`] and its
//! [`AnchorSolution`] have been used once: it runs every frame in the browser at 90 Hz.

mod constrained;
mod geometry;
mod least_squares;
mod p3p;
mod pnp;
#[cfg(test)]
mod tests;

use glam::{DVec2, DVec3};

use crate::camera::CameraModel;
use crate::pose::RigidTransform;
use crate::protocol::Anchor;

/// Tolerances and weights of the anchor solver. The defaults suit metre-scale lidar scenes and
/// cameras of a few hundred to a few thousand pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnchorParams {
    /// Anchor points closer together than this are coincident
    /// ([`AnchorError::CoincidentPoints`]); also the least distance between the camera centre and
    /// an anchor point. Metres.
    pub min_separation_m: f64,
    /// Pixel rays closer than this angle are coincident ([`AnchorError::CoincidentRays`]): two
    /// anchors on one pixel cannot be told apart. Radians (1e-7 rad is about 1e-4 px at a
    /// 1000 px focal length).
    pub min_ray_angle_rad: f64,
    /// `w`, the weight of the prior `w² (|c − c_asked|² + (ℓ θ)²)` that pulls the least squares
    /// (three or more anchors) towards the asked pose, in pixels per metre. It acts only in the
    /// directions where the anchors' own curvature (an eigenvalue of their normal equations, px²
    /// per m²) is below `w²`, i.e. where the anchors leave the pose free (three collinear anchors
    /// leave the roll about their line): there the pose moves to the nearest point of the free set.
    /// Determined directions are solved from the anchors alone, so an exact solution is not biased
    /// at all (see `least_squares.rs` for why this limit form rather than a finite weight in the cost).
    /// Well-placed anchors give eigenvalues of 10–10⁶ px²/m²; 1e-4 (a threshold of 1e-8) counts
    /// only (numerically) exact degeneracy as free.
    pub prior_weight_px_per_m: f64,
    /// `w` of the hand prior, pixels per metre: the asked pose (the person's hand) as a Gaussian
    /// prior of weight `w²` in the pose metric, in the directions the anchors (three or more)
    /// determine only weakly: eigendirections of their normal equations with curvature `λ`
    /// below `4w²` get weight `w² (1 − λ / 4w²)`, the others none, so that anchors that see
    /// every direction well are met exactly. `w = σ_pick / σ_hand`: 20 is a 2 px pick against a
    /// hand 10 cm off (the refinement's assumptions); moving the camera 1 m along a direction
    /// of curvature `4w²` moves the anchors by 40 px (root sum of squares). Four or more
    /// anchors spread over the image usually see every direction that well; three nearly
    /// never do (one direction of 30–700 px²/m² even for near points spread over the image),
    /// and three nearly in a line leave the roll about it to the pick noise, where an exact fit
    /// turns the camera by metres. 0: exact fits (the least-squares pose wherever the anchors
    /// determine it at all).
    pub hand_prior_px_per_m: f64,
    /// The hand prior may make the pins slip by this much at most (rms over the anchors, above
    /// their least-squares residuals), pixels: a hand far from where the anchors put the camera
    /// pulls only as far as that (the linear estimate of how far may overshoot: up to twice
    /// this is accepted, else the anchors' own fit is kept). A pin stays within a pick's noise.
    pub hand_prior_max_slip_px: f64,
    /// `c` of the Cauchy loss of the robust fit (four or more anchors), pixels: residuals well
    /// beyond it pull with weight `c²/r²`.
    pub robust_scale_px: f64,
    /// An anchor is never an outlier with a residual at or below this, pixels; also `T`, the
    /// residual from which a hypothesis counts an anchor as missed.
    pub outlier_min_px: f64,
    /// An anchor may be an outlier when its residual exceeds this multiple of the median residual
    /// of the anchors kept (and [`Self::outlier_min_px`]).
    pub outlier_median_factor: f64,
    /// With four or more anchors, P3P is run on all triples when there are at most this many, else
    /// on this many sampled ones (a fixed sequence: the same input gives the same output).
    pub max_hypothesis_triples: usize,
    /// Iteration limit of each least-squares run ([`AnchorError::NotConverged`] beyond it).
    pub max_iterations: u32,
    /// A least-squares run has converged when its step is shorter than this, metres (translation,
    /// and rotation times `ℓ`).
    pub step_tolerance_m: f64,
}

impl Default for AnchorParams {
    fn default() -> Self {
        Self {
            min_separation_m: 1e-6,
            min_ray_angle_rad: 1e-7,
            prior_weight_px_per_m: 1e-4,
            hand_prior_px_per_m: 20.0,
            hand_prior_max_slip_px: 1.0,
            robust_scale_px: 2.0,
            outlier_min_px: 3.0,
            outlier_median_factor: 5.0,
            max_hypothesis_triples: 24,
            max_iterations: 50,
            step_tolerance_m: 1e-11,
        }
    }
}

/// The pose the camera takes, and how well each anchor is met there.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorSolution {
    /// The solved pose; the asked pose when [`Self::status`] is a failure (the identity if even
    /// the asked pose was not finite).
    pub camera_from_lidar: RigidTransform,
    /// Per anchor, in the order given: the distance in pixels between its pixel and the
    /// projection of its point at [`Self::camera_from_lidar`]. An anchor whose point does not
    /// project (behind the camera, or outside the lens's valid field) gets the angle between its
    /// pixel ray and the direction to the point times the mean focal length instead: finite, and
    /// large. Always finite.
    pub residuals_px: Vec<f64>,
    /// Per anchor: flagged as disagreeing with the others (only with four or more anchors). The
    /// pose is solved without the flagged anchors.
    pub outliers: Vec<bool>,
    /// Degrees of freedom the anchors (those not flagged) leave the pose: 6, 4, 2 or 0.
    pub dof_left: u8,
    /// Whether the anchors were met, or why not.
    pub status: SolveStatus,
}

impl Default for AnchorSolution {
    fn default() -> Self {
        Self {
            camera_from_lidar: RigidTransform::IDENTITY,
            residuals_px: Vec::new(),
            outliers: Vec::new(),
            dof_left: 6,
            status: SolveStatus::Solved,
        }
    }
}

/// The outcome of a solve.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveStatus {
    /// The returned pose meets the anchors: exactly for up to three anchors (and more that agree)
    /// where they determine it well, within about [`AnchorParams::hand_prior_max_slip_px`] (twice
    /// it at most) where the hand prior acts, in the least-squares sense otherwise (see the
    /// residuals).
    Solved,
    /// No pose was solved; the asked pose is returned unchanged.
    Failed(AnchorError),
}

impl SolveStatus {
    /// True for [`SolveStatus::Solved`].
    pub fn is_solved(&self) -> bool {
        matches!(self, SolveStatus::Solved)
    }
}

/// Why no pose could be solved. The asked pose is returned with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnchorError {
    /// The asked pose has a non-finite entry or a zero quaternion. Pass a finite pose.
    #[error("the asked pose is not a finite rigid transform")]
    InvalidAskedPose,
    /// The camera's focal lengths are not finite and positive, or its principal point is not
    /// finite. Build the model with [`CameraModel::from_camera_info`], which checks.
    #[error("the camera model is invalid (fx = {fx}, fy = {fy}, cx = {cx}, cy = {cy})")]
    InvalidCamera {
        /// Focal length along x, pixels.
        fx: f64,
        /// Focal length along y, pixels.
        fy: f64,
        /// Principal point x, pixels.
        cx: f64,
        /// Principal point y, pixels.
        cy: f64,
    },
    /// An anchor's point or pixel has a NaN or infinite coordinate.
    #[error("anchor {anchor_index} has a non-finite point or pixel")]
    NonFiniteAnchor {
        /// Index into the anchors given.
        anchor_index: usize,
    },
    /// No modelled ray reaches the anchor's pixel (outside the region where the distortion is
    /// one-to-one, or undistortion does not converge). Place the anchor inside the image.
    #[error("the pixel ({u}, {v}) of anchor {anchor_index} has no ray in this camera model")]
    PixelNotUnprojectable {
        /// Index into the anchors given.
        anchor_index: usize,
        /// The pixel's u.
        u: f64,
        /// The pixel's v.
        v: f64,
    },
    /// Two anchors have (nearly) the same point: either the same pin twice, or one point asked to
    /// be seen at two pixels. Remove one of them.
    #[error(
        "anchors {first_index} and {second_index} have the same point ({separation_m:.3e} m apart)"
    )]
    CoincidentPoints {
        /// The lower index.
        first_index: usize,
        /// The higher index.
        second_index: usize,
        /// Distance between their points, metres.
        separation_m: f64,
    },
    /// Two anchors have (nearly) the same pixel ray: the camera would have to sit on the line
    /// through their points. Remove one of them or move its pixel.
    #[error(
        "anchors {first_index} and {second_index} have the same pixel ray ({angle_rad:.3e} rad apart)"
    )]
    CoincidentRays {
        /// The lower index.
        first_index: usize,
        /// The higher index.
        second_index: usize,
        /// Angle between their rays, radians.
        angle_rad: f64,
    },
    /// With one anchor: the asked camera centre is on the anchor's point, so there is no direction
    /// to turn the ray to. Move the camera away from the anchor.
    #[error("the asked camera centre is {distance_m:.3e} m from anchor {anchor_index}'s point")]
    AnchorAtCameraCentre {
        /// Index into the anchors given.
        anchor_index: usize,
        /// Distance between the asked centre and the point, metres.
        distance_m: f64,
    },
    /// With two anchors: the nearest pose that meets both would put the camera centre on one of
    /// the anchors' points. The asked centre is next to the segment between them (or beyond one
    /// of them along their line), where they are seen under an angle far from the pixel rays'.
    /// Move the camera away from the anchors' line.
    #[error("no pose near the asked one meets both anchors: move the camera away from their line")]
    NoPoseNearAsked,
    /// With three or more anchors: no pose found puts this anchor in front of the camera (inside
    /// the lens's valid field) while meeting the others; its pixel likely belongs to another point.
    #[error("anchor {anchor_index} ends up behind the camera or outside the lens's field")]
    AnchorBehindCamera {
        /// Index into the anchors given.
        anchor_index: usize,
    },
    /// The least-squares solve (Levenberg–Marquardt) did not converge.
    #[error("least squares did not converge in {iterations} iterations (RMS cost {rms_px:.3} px)")]
    NotConverged {
        /// The iteration limit reached.
        iterations: u32,
        /// Root of the mean cost per anchor when it stopped, pixels.
        rms_px: f64,
    },
}

/// An anchor validated and unprojected once per solve.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PreparedAnchor {
    /// The point, lidar frame, metres.
    point_in_lidar: DVec3,
    /// The distorted pixel.
    pixel: DVec2,
    /// The unit ray through the pixel, camera frame.
    ray_in_camera: DVec3,
}

/// The anchor solver with its tolerances and reusable buffers: keep one per camera view and call
/// [`Self::solve_into`] every frame.
#[derive(Debug, Clone, Default)]
pub struct AnchorSolver {
    /// Tolerances and weights.
    pub params: AnchorParams,
    scratch: pnp::Scratch,
}

/// Solves with the default [`AnchorParams`]; see [`AnchorSolver::solve_into`].
pub fn solve(asked: &RigidTransform, anchors: &[Anchor], camera: &CameraModel) -> AnchorSolution {
    AnchorSolver::default().solve(asked, anchors, camera)
}

impl AnchorSolver {
    /// A solver with these parameters.
    pub fn new(params: AnchorParams) -> Self {
        Self {
            params,
            scratch: pnp::Scratch::default(),
        }
    }

    /// [`Self::solve_into`] into a new solution.
    pub fn solve(
        &mut self,
        asked: &RigidTransform,
        anchors: &[Anchor],
        camera: &CameraModel,
    ) -> AnchorSolution {
        let mut solution = AnchorSolution::default();
        self.solve_into(asked, anchors, camera, &mut solution);
        solution
    }

    /// The pose nearest to `asked` (a `camera_from_lidar`) that projects every anchor's point onto
    /// its pixel, written into `solution` (whose buffers are reused). Never panics, never yields a
    /// non-finite number: on failure `solution` holds the asked pose, the residuals there, and
    /// [`SolveStatus::Failed`] with the reason.
    pub fn solve_into(
        &mut self,
        asked: &RigidTransform,
        anchors: &[Anchor],
        camera: &CameraModel,
        solution: &mut AnchorSolution,
    ) {
        let n = anchors.len();
        solution.outliers.clear();
        solution.outliers.resize(n, false);
        let result = self.solve_pose(asked, anchors, camera, &mut solution.outliers);
        let (pose, status) = match result {
            Ok(pose) => (pose, SolveStatus::Solved),
            Err(error) => {
                solution.outliers.fill(false);
                let pose = if is_finite_pose(asked) {
                    *asked
                } else {
                    RigidTransform::IDENTITY
                };
                (pose, SolveStatus::Failed(error))
            }
        };
        let num_kept = solution.outliers.iter().filter(|o| !**o).count();
        solution.dof_left = dof_left(num_kept);
        solution.camera_from_lidar = pose;
        solution.status = status;
        let prepared = &self.scratch.anchors;
        if prepared.len() == n {
            // Every anchor was validated: reuse the rays.
            solution.residuals_px.clear();
            solution.residuals_px.resize(n, 0.0);
            pnp::residuals_into(camera, prepared, &pose, &mut solution.residuals_px);
        } else {
            residuals_of_raw_anchors(camera, anchors, &pose, &mut solution.residuals_px);
        }
    }

    fn solve_pose(
        &mut self,
        asked: &RigidTransform,
        anchors: &[Anchor],
        camera: &CameraModel,
        is_outlier: &mut [bool],
    ) -> Result<RigidTransform, AnchorError> {
        let params = &self.params;
        // Stale anchors from the previous call must not be mistaken for this call's.
        self.scratch.anchors.clear();
        if !is_finite_pose(asked) {
            return Err(AnchorError::InvalidAskedPose);
        }
        let is_valid_camera = camera.fx > 0.0
            && camera.fy > 0.0
            && camera.fx.is_finite()
            && camera.fy.is_finite()
            && camera.cx.is_finite()
            && camera.cy.is_finite();
        if !is_valid_camera {
            return Err(AnchorError::InvalidCamera {
                fx: camera.fx,
                fy: camera.fy,
                cx: camera.cx,
                cy: camera.cy,
            });
        }
        let asked_rotation = asked.rotation.normalize();
        if anchors.is_empty() {
            return Ok(*asked);
        }
        let asked = RigidTransform {
            rotation: asked_rotation,
            translation_m: asked.translation_m,
        };
        let asked_centre = -(asked_rotation.conjugate() * asked.translation_m);

        let prepared = &mut self.scratch.anchors;
        prepared.clear();
        for (index, anchor) in anchors.iter().enumerate() {
            prepared.push(prepare(anchor, index, camera)?);
        }
        check_distinct(prepared, params)?;
        match prepared.as_slice() {
            [] => Ok(asked),
            [only] => constrained::solve_one_anchor(
                asked_rotation,
                asked_centre,
                only.point_in_lidar,
                only.ray_in_camera,
                params.min_separation_m,
            ),
            [first, second] => constrained::solve_two_anchors(
                asked_rotation,
                asked_centre,
                [first.point_in_lidar, second.point_in_lidar],
                [first.ray_in_camera, second.ray_in_camera],
                params.min_separation_m,
            ),
            _ => {
                let scene_scale_m = (prepared
                    .iter()
                    .map(|a| (a.point_in_lidar - asked_centre).length())
                    .sum::<f64>()
                    / prepared.len() as f64)
                    .max(1e-3);
                let context = pnp::Context {
                    camera,
                    params,
                    asked,
                    asked_centre,
                    scene_scale_m,
                };
                let pose = if prepared.len() == 3 {
                    pnp::solve_three_anchors(&context, prepared)?
                } else {
                    pnp::solve_many_anchors(&context, &mut self.scratch, is_outlier)?
                };
                let pose = if params.hand_prior_px_per_m > 0.0 {
                    pnp::with_hand_prior(&context, &mut self.scratch, is_outlier, &pose)
                } else {
                    pose
                };
                let is_finite = pose.rotation.is_finite() && pose.translation_m.is_finite();
                if !is_finite {
                    return Err(AnchorError::NotConverged {
                        iterations: params.max_iterations,
                        rms_px: f64::MAX,
                    });
                }
                Ok(pose)
            }
        }
    }
}

/// `6 − 2 · min(n, 3)`: each anchor removes two DoF until three fix the pose.
fn dof_left(num_anchors: usize) -> u8 {
    6 - 2 * num_anchors.min(3) as u8
}

fn is_finite_pose(pose: &RigidTransform) -> bool {
    let length = pose.rotation.length();
    pose.rotation.is_finite() && pose.translation_m.is_finite() && length > 1e-9
}

/// Validates an anchor and unprojects its pixel.
fn prepare(
    anchor: &Anchor,
    anchor_index: usize,
    camera: &CameraModel,
) -> Result<PreparedAnchor, AnchorError> {
    let point_in_lidar = DVec3::from_array(anchor.point_in_lidar);
    let pixel = DVec2::from_array(anchor.pixel);
    if !(point_in_lidar.is_finite() && pixel.is_finite()) {
        return Err(AnchorError::NonFiniteAnchor { anchor_index });
    }
    let ray_in_camera = camera
        .unproject(pixel)
        .filter(|ray| ray.is_finite())
        .ok_or(AnchorError::PixelNotUnprojectable {
            anchor_index,
            u: pixel.x,
            v: pixel.y,
        })?;
    Ok(PreparedAnchor {
        point_in_lidar,
        pixel,
        ray_in_camera,
    })
}

/// No two anchors share a point or a pixel ray.
fn check_distinct(anchors: &[PreparedAnchor], params: &AnchorParams) -> Result<(), AnchorError> {
    for (first_index, first) in anchors.iter().enumerate() {
        for (offset, second) in anchors[first_index + 1..].iter().enumerate() {
            let second_index = first_index + 1 + offset;
            let separation_m = (first.point_in_lidar - second.point_in_lidar).length();
            // Positive tests, so that NaN fails them too.
            let are_points_apart = separation_m >= params.min_separation_m;
            if !are_points_apart {
                return Err(AnchorError::CoincidentPoints {
                    first_index,
                    second_index,
                    separation_m,
                });
            }
            let angle_rad = geometry::angle_between(first.ray_in_camera, second.ray_in_camera);
            let are_rays_apart = angle_rad >= params.min_ray_angle_rad;
            if !are_rays_apart {
                return Err(AnchorError::CoincidentRays {
                    first_index,
                    second_index,
                    angle_rad,
                });
            }
        }
    }
    Ok(())
}

/// Residuals of the anchors as given (some may be invalid, on failure): see
/// [`AnchorSolution::residuals_px`]; an anchor with no ray or no finite data gets the largest
/// pixel-equivalent residual, the mean focal length times π.
fn residuals_of_raw_anchors(
    camera: &CameraModel,
    anchors: &[Anchor],
    camera_from_lidar: &RigidTransform,
    residuals_px: &mut Vec<f64>,
) {
    residuals_px.clear();
    let worst_px = {
        let focal_px = 0.5 * (camera.fx.abs() + camera.fy.abs());
        let worst = focal_px * std::f64::consts::PI;
        if worst.is_finite() { worst } else { f64::MAX }
    };
    for (index, anchor) in anchors.iter().enumerate() {
        let residual = prepare(anchor, index, camera)
            .ok()
            .map(|prepared| {
                let point_in_camera = camera_from_lidar.transform_point(prepared.point_in_lidar);
                least_squares::anchor_residual_px(camera, &prepared, point_in_camera).0
            })
            .filter(|r| r.is_finite())
            .unwrap_or(worst_px);
        residuals_px.push(residual);
    }
}
