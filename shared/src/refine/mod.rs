//! Automatic refinement of a camera-to-lidar extrinsic from one static scan, without targets,
//! starting from a pose a person made (within about 1° and 10 cm) and held to the anchors that
//! person pinned.
//!
//! **Method.** Depth and reflectance edges of the lidar points ([`features`]) are projected into
//! the image and pulled onto the image's edges of the same orientation ([`image`]: Canny-like
//! edges, four orientation channels, a Euclidean distance transform and a blurred "soft" edge map
//! per channel); a distance inside the central part of the lidar's sampling gap costs nothing
//! ([`RefineOptions::sampling_gap_dead_zone`]). Points the camera cannot see, because a nearer
//! surface hides them from its viewpoint, do not vote ([`visibility`]). The objective
//! (`solver`) is a negative log-likelihood: a robust (Geman–McClure) edge-distance term whose
//! weight accounts for the correlation of neighbouring edge points, the normalised information
//! distance between lidar reflectance and image grey level ([`RefineOptions::nid_weight`]), the
//! anchors' reprojection errors, and a prior that keeps the pose near the start. It is minimised
//! coarse to fine by Levenberg–Marquardt (the robust scale shrinking stage by stage)
//! from the start and from the best rotation of a grid search on the intensity term, and at the
//! final scale alone from the best poses of a rotation grid on the final objective itself, run
//! at the start and at the start moved sideways and up/down ([`RefineOptions::fine_grid_step_deg`]):
//! the coarse stages' blurred edges can pull a start away from the final objective's narrow basin,
//! and a translation error shifts the rotation that fits. The best final-scale objective wins; the
//! search is bounded ([`RefineOptions::max_rotation_deg`], [`RefineOptions::max_translation_m`]).
//!
//! **Observability and refusal.** At the optimum the edge term's information (Gauss–Newton, with
//! the residual variance measured from the residuals and inflated for correlation) is compared
//! with the prior: an axis is *constrained by the scene* when the scene alone would pin it to
//! better than half the start's assumed uncertainty ([`RefineOptions::min_information`]). A
//! translation axis that is not constrained is held at the start (the person's anchors carry it),
//! and the pose is re-optimised with it held. When a rotation axis is not constrained, when too
//! few edges are in view, or when the optimum lies on the search bound, the refinement
//! **refuses**: it says why and returns the start.
//!
//! **Uncertainty.** The scene's estimate gets the covariance of its information (residual
//! variance measured at the optimum, inflated for the correlation of neighbouring edge points),
//! plus a floor for the model's own error ([`RefineOptions::model_rotation_sigma_deg`],
//! [`RefineOptions::model_translation_sigma_m`]: motion during the sweep, silhouettes versus image
//! edges), plus the disagreement between the edges alone and the intensity term alone (where they
//! disagree, at least one is biased), plus the spread of the other minima the search found,
//! each weighted by its likelihood relative to the best ([`RefineOptions::rival_minima`]). That
//! estimate is fused with what the person gave (anchors, and the start prior, centred at the
//! pose the person aligned by hand before pinning when it is known:
//! [`RefineInput::hand_aligned`]); held axes stay at the person's estimate and feed its
//! uncertainty into the free ones. Scene and person are independent: when they disagree by
//! more than their covariances allow (beyond the χ² quantile at
//! [`RefineOptions::confidence`]), the result's covariance widens by the excess. The
//! reported [`Uncertainty`] is the radius that holds the rotation (degrees) and the translation
//! (metres) error with probability [`RefineOptions::confidence`] under the resulting covariance;
//! the per-axis standard deviations are in [`RefineOutcome::axes`].
//!
//! **Layout.** [`refine`] runs in phases, one module each: `problem` prepares one camera's
//! problem (the image's and the lidar's edges in the start camera frame, the anchors, the
//! intensity term) and builds its objective (`solver`: the cost, its Gauss–Newton model, and
//! Levenberg–Marquardt); `search` finds the scene's best pose; `observability` measures what the
//! scene pins there and which axes it holds; `fusion` fuses the scene's estimate with the
//! person's; `verdict` concludes or refuses, with the covariance and radii of `uncertainty`. The
//! per-camera problem stays apart from the search and the fusion so that the joint refinement of
//! several cameras or scans ([`refine_joint`], module `joint`) sums their objectives over one
//! lidar motion.
//!
//! Pure: no IO, no clock (the caller times it), no randomness: the same input gives the same
//! result.

pub mod features;
mod fusion;
pub mod image;
mod joint;
mod nid;
mod observability;
mod options;
mod problem;
mod search;
mod solver;
#[cfg(test)]
mod tests;
mod uncertainty;
mod verdict;
pub mod visibility;

use glam::DVec3;
use serde::{Deserialize, Serialize};

pub use features::{EdgeKind, LidarEdge, LidarEdgeParams, LidarEdges, lidar_edges};
pub use image::EdgeParams;
pub use joint::{
    HypothesisScore, JointOutcome, JointView, JointViewOutcome, Parallel, RigHypothesis,
    Sequential, refine_joint, refine_joint_on,
};
pub use options::{EdgeMatching, RefineOptions, SolverOptions};

use crate::camera::CameraModel;
use crate::pose::RigidTransform;
use crate::protocol::{Anchor, Uncertainty};
use crate::scan::{PointCloud, RgbImage};
use problem::CameraProblem;
use search::FinalStage;
use verdict::Refusal;

/// What to refine.
#[derive(Debug, Clone, Copy)]
pub struct RefineInput<'a> {
    /// The lidar sweep, lidar frame.
    pub cloud: &'a PointCloud,
    /// The camera image (as recorded, distorted).
    pub image: &'a RgbImage,
    /// The camera's intrinsics; its size must be the image's.
    pub camera: &'a CameraModel,
    /// The pose to start from (the person's), `camera_from_lidar`.
    pub start: RigidTransform,
    /// The anchors the person pinned (may be empty).
    pub anchors: &'a [Anchor],
    /// The pose the person aligned by hand before pinning the anchors, when known
    /// ([`crate::protocol::SessionModel::hand_aligned`]): the person's prior is centred there
    /// rather than at the start, the start having moved to fit a few noisy picks exactly.
    /// Ignored (with a note) when it lies beyond the search bound from the start.
    pub hand_aligned: Option<RigidTransform>,
}

/// A pose axis, in the camera optical frame (x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Rotation about camera x (pitch of the image).
    RotationX,
    /// Rotation about camera y (yaw of the image).
    RotationY,
    /// Rotation about camera z (roll of the image).
    RotationZ,
    /// Translation along camera x (sideways).
    TranslationX,
    /// Translation along camera y (up/down).
    TranslationY,
    /// Translation along camera z (the optical axis).
    TranslationZ,
}

impl Axis {
    /// All six, in parameter order.
    pub const ALL: [Axis; 6] = [
        Axis::RotationX,
        Axis::RotationY,
        Axis::RotationZ,
        Axis::TranslationX,
        Axis::TranslationY,
        Axis::TranslationZ,
    ];

    /// Short name: `rx`, `ry`, `rz`, `tx`, `ty`, `tz`.
    pub fn short_name(self) -> &'static str {
        ["rx", "ry", "rz", "tx", "ty", "tz"][self as usize]
    }

    /// True for the rotation axes.
    pub fn is_rotation(self) -> bool {
        (self as usize) < 3
    }
}

/// What the refinement knows about one axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisReport {
    /// Which axis.
    pub axis: Axis,
    /// Standard deviation of the result along it (degrees for rotations, metres for
    /// translations).
    pub sigma: f64,
    /// What the scene alone (edges, no prior, no anchors) would give, same units; infinite when
    /// it says nothing.
    pub scene_sigma: f64,
    /// True when the scene constrains it (see [`RefineOptions::min_information`]).
    pub is_constrained: bool,
    /// True when it was held at the start instead of refined.
    pub is_held: bool,
}

/// Counts for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RefineStats {
    /// Lidar edge points found in the whole cloud.
    pub lidar_edges: usize,
    /// Of those, visible in the image at the final level.
    pub edges_in_view: usize,
    /// Edge pixels of the full-resolution image (all orientations).
    pub image_edge_pixels: usize,
    /// Stages (robust scales) run.
    pub stages: usize,
    /// Levenberg–Marquardt iterations, all runs together.
    pub iterations: usize,
    /// The residual standard deviation at the optimum, pixels.
    pub residual_sigma_px: f64,
    /// How many edge points count as one independent measurement.
    pub correlation_inflation: f64,
    /// How far apart (degrees) the edges alone and the intensity term alone put the rotation.
    pub cross_check_deg: f64,
    /// How much of the scene's own correction survived the fusion with the person's anchors and
    /// the prior (1: all of it, 0: none).
    pub scene_trust: f64,
    /// How far the reported covariance was widened because the scene and the person disagreed
    /// beyond their uncertainties (1: not at all).
    pub consistency_ratio: f64,
}

/// The result of [`refine`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineOutcome {
    /// The refined pose (the start when refused).
    pub camera_from_lidar: RigidTransform,
    /// The start.
    pub initial: RigidTransform,
    /// The objective at the start.
    pub cost_initial: f64,
    /// The objective at the result (it may exceed [`Self::cost_initial`] when the result leans
    /// towards the person's hand-aligned pose).
    pub cost_final: f64,
    /// Radii holding the error with probability [`RefineOptions::confidence`].
    pub uncertainty: Uncertainty,
    /// Per-axis standard deviations and observability.
    pub axes: Vec<AxisReport>,
    /// The covariance behind `uncertainty` and `axes`, of the camera-frame motion
    /// `camera_from_lidar · truth⁻¹` (rotation vector in radians, then translation in metres):
    /// the start's prior for a refusal.
    pub covariance: [[f64; 6]; 6],
    /// Why the refinement refused, if it did (the pose is then the start).
    pub refused: Option<String>,
    /// Things worth knowing (axes held, the cost not improving, …).
    pub notes: Vec<String>,
    /// Counts.
    pub stats: RefineStats,
}

/// Refines `input.start` (see the module documentation).
pub fn refine(input: &RefineInput<'_>, options: &RefineOptions) -> RefineOutcome {
    let mut stats = RefineStats::default();
    match refine_or_refuse(input, options, &mut stats) {
        Ok(outcome) => outcome,
        Err(refusal) => verdict::refused(input, options, refusal, stats),
    }
}

/// The phases of [`refine`]: prepare the camera's problem, search for the scene's best pose,
/// measure what the scene observes there, fuse the scene's estimate with the person's, and
/// conclude (or refuse, at the first phase that finds a reason).
fn refine_or_refuse(
    input: &RefineInput<'_>,
    options: &RefineOptions,
    stats: &mut RefineStats,
) -> Result<RefineOutcome, Refusal> {
    // Prepare: features and the per-camera problem; the final stage judges every candidate.
    let camera = CameraProblem::prepare(input, options, stats)?;
    let final_scale = options.final_robust_scale_px();
    let final_maps = camera.soft_edge_maps(final_scale);
    let final_stage = FinalStage {
        robust_scale_px: final_scale,
        field: camera.edge_field(final_maps.as_ref()),
    };
    let judge = camera.problem(&RigidTransform::IDENTITY, final_stage.field, final_scale);
    let mut notes = Vec::new();
    let person = fusion::person_estimate(
        &judge.anchor_information(&RigidTransform::IDENTITY),
        &input.start,
        input.hand_aligned,
        options,
        &camera.prior_sigma,
        &mut notes,
    );
    if judge.samples.len() < options.min_edges_in_view {
        stats.edges_in_view = judge.samples.len();
        return Err(Refusal::new(format!(
            "only {} lidar edge points are in view (at least {} needed): the scene has too \
             little structure",
            judge.samples.len(),
            options.min_edges_in_view
        )));
    }

    // Search: coarse to fine from several starts, and the final-scale grid.
    let found = search::search(
        &camera,
        &judge,
        &final_stage,
        options,
        &mut stats.iterations,
    );

    // Observability: the last stage's problem at the pose reached; refusal, held axes.
    let problem = camera.problem(&found.delta, final_stage.field, final_scale);
    let evidence = observability::scene_evidence(&camera, &problem, &found.delta, options, stats);
    let scene = evidence.observability;
    observability::require_constrained_rotations(&scene, &camera.prior_sigma, options)?;
    let free = observability::free_axes(&scene, options, &mut notes);
    let scene_delta = observability::with_held_axes(
        &problem,
        found.delta,
        &free,
        &person,
        &options.solver,
        &mut stats.iterations,
    );

    // Fusion: the scene's estimate, with its uncertainty, and the person's.
    let disagreement =
        fusion::evidence_disagreement(&problem, scene_delta, &free, options, &mut stats.iterations);
    stats.cross_check_deg = DVec3::new(disagreement[0], disagreement[1], disagreement[2])
        .length()
        .to_degrees();
    let scene_covariance = fusion::scene_covariance(
        &evidence.information,
        &disagreement,
        &found.minima,
        &free,
        options,
    );
    let fused = fusion::fuse(scene_delta, scene_covariance, person, free);
    stats.scene_trust = fused.scene_trust;

    // Verdict: bound, improvement, uncertainty.
    verdict::conclude(input, &problem, &fused, &scene, options, notes, stats)
}
