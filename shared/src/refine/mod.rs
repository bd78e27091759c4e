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
//! ([`solver`]) is a negative log-likelihood: a robust (Geman–McClure) edge-distance term whose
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
//! Pure: no IO, no clock (the caller times it), no randomness: the same input gives the same
//! result.

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

pub mod features;
pub mod image;

mod nid;
mod solver;
#[cfg(test)]
mod tests;
pub mod visibility;

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

pub use features::{EdgeKind, LidarEdge, LidarEdgeParams, LidarEdges, lidar_edges};
pub use image::EdgeParams;

use crate::camera::CameraModel;
use crate::linalg::{self, Mat6, N, Vec6, ZERO66};
use crate::pose::RigidTransform;
use crate::protocol::{Anchor, Uncertainty};
use crate::scan::{PointCloud, RgbImage};
use image::{EdgeLevel, SoftEdgeMaps, channel_of_normal, edge_level};
use solver::{
    AnchorTerm, EdgeField, EdgeSample, FreeMask, NidPart, Problem, apply_step, minimise, params_of,
    pose_of,
};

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

/// How a projected lidar edge is compared with the image's edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeMatching {
    /// Distance to the line through the nearest image edge of the same orientation.
    Lines,
    /// Soft distance to strength-weighted, blurred image edges of the same orientation (the blur
    /// is each stage's robust scale).
    Soft,
}

/// Tuning of the refinement. The defaults are meant for every scan; they were not fitted to
/// individual scans.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineOptions {
    /// Image edges and distance maps.
    pub edges: EdgeParams,
    /// How lidar edges are compared with image edges.
    pub matching: EdgeMatching,
    /// Lidar edges.
    pub lidar: LidarEdgeParams,
    /// Assumed standard deviation of the start's rotation, per axis, degrees.
    pub start_rotation_sigma_deg: f64,
    /// Assumed standard deviation of the start's translation, per axis, metres.
    pub start_translation_sigma_m: f64,
    /// The search never turns further than this from the start, degrees.
    pub max_rotation_deg: f64,
    /// The search never moves further than this from the start, metres.
    pub max_translation_m: f64,
    /// Standard deviation of an anchor's pixel, pixels.
    pub anchor_sigma_px: f64,
    /// Standard deviation of an anchor's 3D point, metres.
    pub anchor_sigma_m: f64,
    /// Standard deviation of an edge point's distance to its image edge, full-resolution pixels.
    pub edge_sigma_px: f64,
    /// Scales of the Geman–McClure loss, one per stage, coarse to fine, pixels of the working
    /// image (the last one also decides the uncertainty).
    pub robust_scales_px: [f64; 3],
    /// Edge density (fraction of edge pixels around a point) at which an edge point's weight is
    /// halved; the weight falls as `1 / (1 + (density / this)²)`.
    pub clutter_density: f64,
    /// Side of the image blocks that count as one independent measurement and that the
    /// bootstrap resamples, full-resolution pixels.
    pub block_px: f64,
    /// Axes never refined (kept at the start), in the order rx, ry, rz, tx, ty, tz. By default
    /// the translation along the optical axis: a single image barely sees it, and what it seems
    /// to see there is mostly bias; the person's anchors carry it.
    pub held_axes: [bool; 6],
    /// Besides the start, the search also starts from the start turned by this much about each
    /// camera axis, both ways (0: the start only), degrees.
    pub multi_start_deg: f64,
    /// Re-solve with the edges alone and with the intensity term alone and count their
    /// disagreement as model error.
    pub cross_check: bool,
    /// The scene never pins a rotation axis better than this (its model error: motion during
    /// the sweep, silhouettes versus image edges, …), degrees.
    pub model_rotation_sigma_deg: f64,
    /// The scene never pins a translation axis better than this, metres.
    pub model_translation_sigma_m: f64,
    /// An axis is constrained by the scene when its information from the edges alone is at least
    /// this many times the prior's (4: the scene alone would pin it to half the prior's σ).
    pub min_information: f64,
    /// Weight of the intensity term: the objective gains `nid_weight · NID` (0: edges only).
    pub nid_weight: f64,
    /// The intensity term's rotation grid: step (degrees) and steps on each side of the start.
    pub nid_grid_step_deg: f64,
    /// See `nid_grid_step_deg`.
    pub nid_grid_half_steps: i32,
    /// The final-scale grid: the rotation step (degrees) and steps on each side of the start
    /// (0: no grid).
    pub fine_grid_step_deg: f64,
    /// See `fine_grid_step_deg`.
    pub fine_grid_half_steps: i32,
    /// The final-scale grid runs at the start and at the start moved by this much along camera
    /// x, y or both (the eight neighbours), metres.
    pub fine_grid_translation_m: f64,
    /// How many of the final-scale grid's best poses (one per translation) are minimised.
    pub fine_grid_keep: usize,
    /// Count the spread of the other minima found, weighted by their likelihood relative to the
    /// best, as the scene's uncertainty.
    pub rival_minima: bool,
    /// The central fraction of an edge's sampling gap (between the two lidar samples that found
    /// it, across the edge, as projected) within which the distance to the image edge costs
    /// nothing (0: none); the zone's half-width is at most the last robust scale. The edge lies
    /// somewhere in that gap (on KITTI, edges across rings have gaps of about 5 px), so a
    /// shorter distance is no evidence; without the cap, a sparse scanner's gaps (about 30 px
    /// on nuScenes) would flatten the loss's basin.
    pub sampling_gap_dead_zone: f64,
    /// The intensity term (NID) uses at most this many points.
    pub nid_max_points: usize,
    /// Refuse with fewer lidar edge points in view.
    pub min_edges_in_view: usize,
    /// Probability that the reported [`Uncertainty`] radii hold.
    pub confidence: f64,
    /// Seed of any randomness (none at present; kept so that results stay reproducible).
    pub seed: u64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            edges: EdgeParams::default(),
            matching: EdgeMatching::Soft,
            lidar: LidarEdgeParams::default(),
            start_rotation_sigma_deg: 1.0,
            start_translation_sigma_m: 0.1,
            max_rotation_deg: 3.0,
            max_translation_m: 0.3,
            anchor_sigma_px: 2.0,
            anchor_sigma_m: 0.03,
            edge_sigma_px: 1.0,
            robust_scales_px: [8.0, 4.0, 2.0],
            clutter_density: 0.1,
            block_px: 24.0,
            held_axes: [false, false, false, false, false, true],
            multi_start_deg: 0.0,
            cross_check: true,
            model_rotation_sigma_deg: 0.25,
            model_translation_sigma_m: 0.04,
            min_information: 4.0,
            nid_weight: 5000.0,
            nid_grid_step_deg: 0.3,
            nid_grid_half_steps: 5,
            fine_grid_step_deg: 0.25,
            fine_grid_half_steps: 4,
            fine_grid_translation_m: 0.06,
            fine_grid_keep: 3,
            rival_minima: true,
            sampling_gap_dead_zone: 0.5,
            nid_max_points: 5000,
            min_edges_in_view: 60,
            confidence: 0.9,
            seed: 0,
        }
    }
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
    /// Why the refinement refused, if it did (the pose is then the start).
    pub refused: Option<String>,
    /// Things worth knowing (axes held, the cost not improving, …).
    pub notes: Vec<String>,
    /// Counts.
    pub stats: RefineStats,
}

/// Refines `input.start` (see the module documentation).
pub fn refine(input: &RefineInput<'_>, options: &RefineOptions) -> RefineOutcome {
    let prior_sigma: Vec6 = {
        let r = options.start_rotation_sigma_deg.to_radians();
        let t = options.start_translation_sigma_m;
        [r, r, r, t, t, t]
    };
    let camera = input.camera;
    if input.image.width != camera.width || input.image.height != camera.height {
        return refusal(
            input,
            &prior_sigma,
            options,
            format!(
                "the image is {}×{} but the camera model is {}×{}",
                input.image.width, input.image.height, camera.width, camera.height
            ),
            RefineStats::default(),
        );
    }
    let level = edge_level(input.image, camera, &options.edges);
    let lidar = lidar_edges(input.cloud, &options.lidar);
    let mut stats = RefineStats {
        lidar_edges: lidar.edges.len(),
        image_edge_pixels: level.num_edge_pixels,
        stages: options.robust_scales_px.len(),
        consistency_ratio: 1.0,
        ..RefineStats::default()
    };
    if stats.image_edge_pixels == 0 {
        return refusal(
            input,
            &prior_sigma,
            options,
            "the image has no edges (flat or featureless)".to_owned(),
            stats,
        );
    }
    let start = input.start;
    let cloud_in_start: Vec<DVec3> = input
        .cloud
        .positions_m
        .iter()
        .map(|p| {
            start.transform_point(DVec3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ))
        })
        .collect();
    let edges_in_start: Vec<PreparedEdge> = lidar
        .edges
        .iter()
        .map(|e| PreparedEdge {
            q: start.transform_point(e.point_in_lidar),
            tangent: e.tangent_in_lidar.map(|t| start.transform_vector(t)),
            probe: start.transform_vector(e.probe_in_lidar),
            weight: e.weight,
        })
        .collect();
    let anchors: Vec<AnchorTerm> = input
        .anchors
        .iter()
        .map(|a| {
            let q = start.transform_point(DVec3::from_array(a.point_in_lidar));
            let depth = q.z.max(0.5);
            let surface_px = camera.fx.max(camera.fy) * options.anchor_sigma_m / depth;
            AnchorTerm {
                q,
                pixel: DVec2::from_array(a.pixel),
                sigma_px: options.anchor_sigma_px.hypot(surface_px).max(1e-3),
            }
        })
        .collect();
    let angular_step_rad = lidar.azimuth_step_rad.max(lidar.elevation_step_rad);
    let nid_term = (options.nid_weight > 0.0)
        .then(|| {
            let focal = level.camera.fx.max(level.camera.fy);
            let zbuffer = visibility::ZBuffer::build(
                cloud_in_start.iter(),
                &level.camera,
                (0.6 * focal * angular_step_rad).max(1.5),
            );
            nid::NidTerm::build(
                &cloud_in_start,
                input.cloud.intensities.as_deref(),
                &level,
                &RigidTransform::IDENTITY,
                &zbuffer,
                options.nid_max_points,
            )
        })
        .flatten();
    let context = Context {
        level: &level,
        cloud: &cloud_in_start,
        edges: &edges_in_start,
        anchors: &anchors,
        camera,
        options,
        prior_sigma,
        angular_step_rad,
        nid: nid_term,
    };

    // Coarse to fine from the start, from the start turned by ±`multi_start_deg` about each camera
    // axis (when set) and from the intensity term's grid; each is carried through the stages (the
    // robust scale shrinking); the final-scale grid's poses go through the last stage only. The
    // one with the lowest final-scale objective (on the edge points in view at the start, so that
    // all are judged alike) wins.
    let final_scale = options.robust_scales_px.last().copied().unwrap_or(2.0);
    let soft_maps = |scale: f64| {
        (options.matching == EdgeMatching::Soft)
            .then(|| SoftEdgeMaps::build(&level, scale, f64::from(options.edges.max_distance_px)))
    };
    let final_maps = soft_maps(final_scale);
    let final_field = match &final_maps {
        Some(m) => EdgeField::Soft(m),
        None => EdgeField::Lines(&level),
    };
    let judge = context.problem(&RigidTransform::IDENTITY, final_field, final_scale);
    let mut notes = Vec::new();
    let person = person_estimate(
        &judge.anchor_information(&RigidTransform::IDENTITY),
        &input.start,
        input.hand_aligned,
        options,
        &prior_sigma,
        &mut notes,
    );
    if judge.samples.len() < options.min_edges_in_view {
        stats.edges_in_view = judge.samples.len();
        return refusal(
            input,
            &prior_sigma,
            options,
            format!(
                "only {} lidar edge points are in view (at least {} needed): the scene has too \
                 little structure",
                judge.samples.len(),
                options.min_edges_in_view
            ),
            stats,
        );
    }
    let mut candidates = vec![RigidTransform::IDENTITY];
    let turn = options.multi_start_deg.to_radians();
    if turn > 0.0 {
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let mut w = [0.0; N];
                w[axis] = sign * turn;
                candidates.push(apply_step(&RigidTransform::IDENTITY, &w));
            }
        }
    }
    // The intensity term's own search over rotation.
    if let Some(term) = context.nid.as_ref().filter(|_| options.nid_weight > 0.0) {
        candidates.push(nid_grid_search(term, &level, options, &prior_sigma));
    }
    let always_free: FreeMask = std::array::from_fn(|i| !options.held_axes[i]);
    // The final-scale objective's own search: the coarse stages' blurred edges pull even a start
    // at the truth away from the final objective's narrow basin, and a sideways translation
    // error shifts the rotation that fits (the two trade along a valley). So: a rotation grid on
    // the final objective at the start and at the start moved sideways and up/down; the best
    // few go to the last stage only.
    let mut fine_only: Vec<RigidTransform> = fine_grid_search(&judge, options)
        .into_iter()
        .map(|from| {
            let problem = context.problem(&from, final_field, final_scale);
            let m = minimise(&problem, from, &always_free, 40);
            stats.iterations += m.iterations;
            m.delta
        })
        .collect();
    let num_stages = options.robust_scales_px.len();
    for (stage, &robust_scale_px) in options.robust_scales_px.iter().enumerate() {
        let stage_maps = if stage + 1 == num_stages {
            None
        } else {
            soft_maps(robust_scale_px)
        };
        let field = match (&stage_maps, stage + 1 == num_stages) {
            (_, true) => final_field,
            (Some(m), false) => EdgeField::Soft(m),
            (None, false) => EdgeField::Lines(&level),
        };
        for candidate in &mut candidates {
            let problem = context.problem(candidate, field, robust_scale_px);
            let m = minimise(&problem, *candidate, &always_free, 40);
            stats.iterations += m.iterations;
            *candidate = m.delta;
        }
    }
    candidates.append(&mut fine_only);
    let judged: Vec<(RigidTransform, f64)> = candidates
        .iter()
        .map(|candidate| (*candidate, judge.cost(candidate)))
        .collect();
    let mut delta = RigidTransform::IDENTITY;
    let mut best_cost = f64::INFINITY;
    for &(candidate, cost) in &judged {
        if cost < best_cost {
            best_cost = cost;
            delta = candidate;
        }
    }
    let minima: Vec<(Vec6, f64)> = judged
        .iter()
        .map(|(candidate, cost)| (params_of(candidate), *cost))
        .collect();

    // The last stage's problem, at the pose reached: observability, refusal, held axes.
    let problem = context.problem(&delta, final_field, final_scale);
    stats.edges_in_view = problem.samples.len();
    stats.correlation_inflation = context.inflation(&problem.samples);
    let evaluation = problem.evaluate(&delta);
    let residual_variance = if evaluation.weighted_count > 0.0 {
        (evaluation.weighted_squared_distance / evaluation.weighted_count).max(0.25)
    } else {
        f64::INFINITY
    };
    stats.residual_sigma_px = residual_variance.sqrt();
    let mut scene_information = linalg::scale(
        &evaluation.edge_information,
        1.0 / (residual_variance * stats.correlation_inflation),
    );
    if let Some(nid) = &problem.nid {
        scene_information = linalg::add(&scene_information, &nid.hessian);
    }
    let scene = scene_observability(&scene_information, &prior_sigma, options.min_information);
    let scene_axes = |outcome: &mut RefineOutcome| {
        for report in &mut outcome.axes {
            let sigma = scene.sigma[report.axis as usize];
            report.scene_sigma = if report.axis.is_rotation() {
                sigma.to_degrees()
            } else {
                sigma
            };
            report.is_constrained = scene.is_constrained[report.axis as usize];
        }
    };
    let unconstrained_rotations: Vec<String> = Axis::ALL[..3]
        .iter()
        .filter(|a| !scene.is_constrained[**a as usize])
        .map(|a| {
            format!(
                "{} (σ {:.2}°)",
                a.short_name(),
                scene.sigma[*a as usize].to_degrees()
            )
        })
        .collect();
    if !unconstrained_rotations.is_empty() {
        let mut outcome = refusal(
            input,
            &prior_sigma,
            options,
            format!(
                "the scene does not constrain the rotation about {} well enough (at most {:.2}° \
                 needed): returning the start",
                unconstrained_rotations.join(", "),
                prior_sigma[0].to_degrees() / options.min_information.sqrt()
            ),
            stats,
        );
        scene_axes(&mut outcome);
        return outcome;
    }
    let mut free: FreeMask = always_free;
    for axis in &Axis::ALL[3..] {
        if !scene.is_constrained[*axis as usize] {
            free[*axis as usize] = false;
        }
    }
    let held: Vec<&str> = Axis::ALL
        .iter()
        .filter(|a| !free[**a as usize])
        .map(|a| a.short_name())
        .collect();
    if !held.is_empty() {
        notes.push(format!(
            "translation along {} held at the start (not constrained by the scene, or held by \
             the options)",
            held.join(", ")
        ));
    }

    // Re-solve with the held axes where the person put them.
    if free != always_free || !held.is_empty() {
        let mut params = params_of(&delta);
        for i in 0..N {
            if !free[i] {
                params[i] = person.params[i];
            }
        }
        let m = minimise(&problem, pose_of(&params), &free, 40);
        stats.iterations += m.iterations;
        delta = m.delta;
    }

    // The scene cannot be trusted beyond the model's own error (motion during the sweep, image
    // edges versus lidar silhouettes, …): its estimate gets the covariance of its information
    // plus `model_sigma²` per axis, and is fused with what the person gave (the anchors at the
    // start, and the start's prior), so the result leans towards the anchors exactly as far as
    // the scene is less certain than they are.
    let model_variance: Vec6 = {
        let r = options.model_rotation_sigma_deg.to_radians();
        let t = options.model_translation_sigma_m;
        [r * r, r * r, r * r, t * t, t * t, t * t]
    };
    // The two kinds of evidence, each on its own from the combined optimum: where they disagree,
    // at least one of them is biased, and the disagreement joins the model error.
    let disagreement: Vec6 = match &problem.nid {
        Some(_) if options.cross_check => {
            let mut edges_only = problem.clone();
            edges_only.nid = None;
            let mut nid_only = problem.clone();
            nid_only.edge_scale = 0.0;
            let e = minimise(&edges_only, delta, &free, 30);
            let n = minimise(&nid_only, delta, &free, 30);
            stats.iterations += e.iterations + n.iterations;
            let (pe, pn) = (params_of(&e.delta), params_of(&n.delta));
            std::array::from_fn(|i| if free[i] { pe[i] - pn[i] } else { 0.0 })
        }
        _ => [0.0; N],
    };
    stats.cross_check_deg = DVec3::new(disagreement[0], disagreement[1], disagreement[2])
        .length()
        .to_degrees();
    let scene_covariance = {
        let restricted = restricted_to_free(&scene_information, &free);
        let mut c = linalg::pseudo_inverse_sym(&restricted, 1e-18);
        linalg::add_outer(&mut c, &disagreement, 1.0);
        if options.rival_minima {
            c = linalg::add(&c, &rival_covariance(&minima, &free));
        }
        for i in 0..N {
            if free[i] {
                c[i][i] += model_variance[i];
            } else {
                c[i] = [0.0; N];
                c[i][i] = 1.0;
            }
        }
        c
    };
    let mut fused_scene_information = linalg::pseudo_inverse_sym(&scene_covariance, 1e-30);
    for i in 0..N {
        for j in 0..N {
            if !free[i] || !free[j] {
                fused_scene_information[i][j] = 0.0;
            }
        }
    }
    let scene_params = params_of(&delta);
    let posterior = linalg::add(&fused_scene_information, &person.information);
    let fused_params = {
        // Solve on the free axes, the held ones staying at the person's estimate.
        let mut a = posterior;
        let mut b = linalg::mul_vec(&fused_scene_information, &scene_params);
        linalg::add_scaled(
            &mut b,
            &linalg::mul_vec(&person.information, &person.params),
            1.0,
        );
        for h in 0..N {
            if !free[h] {
                for i in 0..N {
                    b[i] -= posterior[i][h] * person.params[h];
                    a[i][h] = 0.0;
                    a[h][i] = 0.0;
                }
                a[h][h] = 1.0;
            }
        }
        for h in 0..N {
            if !free[h] {
                b[h] = person.params[h];
            }
        }
        linalg::solve_spd(&a, &b).unwrap_or(scene_params)
    };
    delta = pose_of(&fused_params);
    stats.scene_trust = {
        let (a, _) = params_of(&delta)
            .iter()
            .zip(&scene_params)
            .fold((0.0, 0.0), |acc, (f, s)| (acc.0 + f * s, acc.1));
        let norm: f64 = scene_params.iter().map(|v| v * v).sum();
        if norm > 0.0 { a / norm } else { 1.0 }
    };
    let cost_initial = problem.cost(&RigidTransform::IDENTITY);
    let mut cost_final = problem.cost(&delta);
    let is_on_bound = delta.rotation_angle_rad() > 0.95 * options.max_rotation_deg.to_radians()
        || delta.translation_m.length() > 0.95 * options.max_translation_m;
    if is_on_bound {
        let mut outcome = refusal(
            input,
            &prior_sigma,
            options,
            format!(
                "the best pose lies on the search bound ({:.2}°, {:.3} m from the start): the start \
                 is too far off or the scene misleads the cost",
                delta.rotation_angle_rad().to_degrees(),
                delta.translation_m.length()
            ),
            stats,
        );
        scene_axes(&mut outcome);
        return outcome;
    }
    // The scene must improve on what the person gave alone (the start, or the start moved
    // towards the hand-aligned pose), in the objective; positive test, so that a NaN cost
    // counts as no improvement.
    let person_delta = pose_of(&person.params);
    let person_cost = problem.cost(&person_delta);
    let has_improved = cost_final < person_cost || !person_cost.is_finite();
    if !(has_improved && cost_final.is_finite()) {
        if person_cost.is_finite() && person.params != [0.0; N] {
            notes.push(
                "the cost did not improve: returning the person's estimate (the start, moved \
                 towards the hand-aligned pose)"
                    .to_owned(),
            );
            delta = person_delta;
            cost_final = person_cost;
        } else {
            notes.push("the cost did not improve: returning the start".to_owned());
            delta = RigidTransform::IDENTITY;
            cost_final = cost_initial;
        }
    }

    // Covariance: the posterior information on the free axes and what the held axes (with the
    // start's uncertainty) feed into them.
    let mut covariance = held_axes_covariance(&posterior, &free, &prior_sigma);
    // Scene and person are independent estimates: when they disagree by more than their claimed
    // covariances allow, those claims are too small (a sloppier hand or picks than assumed, or
    // a biased scene), and the result's covariance widens by the excess (a Birge ratio).
    let consistency = consistency_ratio(
        &scene_params,
        &scene_covariance,
        &person,
        &free,
        options.confidence,
    );
    stats.consistency_ratio = consistency;
    if consistency > 1.0 {
        notes.push(format!(
            "the scene and the person's anchors and hand disagree by more than their uncertainties \
             allow: the uncertainty is widened {:.1}×",
            consistency.sqrt()
        ));
        covariance = linalg::scale(&covariance, consistency);
    }
    if let Some(offset) = &person.unresolved {
        linalg::add_outer(&mut covariance, offset, 1.0);
    }
    // The start itself when it is returned (composing with the identity would round it).
    let camera_from_lidar = if delta == RigidTransform::IDENTITY {
        start
    } else {
        delta.compose(&start)
    };
    let axes = Axis::ALL
        .iter()
        .map(|&axis| {
            let i = axis as usize;
            let to_unit = |v: f64| {
                if axis.is_rotation() {
                    v.to_degrees()
                } else {
                    v
                }
            };
            AxisReport {
                axis,
                sigma: to_unit(covariance[i][i].max(0.0).sqrt()),
                scene_sigma: to_unit(scene.sigma[i]),
                is_constrained: scene.is_constrained[i],
                is_held: !free[i],
            }
        })
        .collect();
    RefineOutcome {
        camera_from_lidar,
        initial: start,
        cost_initial,
        cost_final,
        uncertainty: uncertainty_radii(&covariance, options.confidence),
        axes,
        refused: None,
        notes,
        stats,
    }
}

/// What the person gave, as a Gaussian over the step from the start.
struct PersonEstimate {
    /// The most likely step.
    params: Vec6,
    /// Its information: the anchors' and the prior's.
    information: Mat6,
    /// Where the hand and the anchors disagree beyond the search bound: the difference, which
    /// the scene (searched only near the start) cannot resolve and the result's covariance
    /// keeps whole.
    unresolved: Option<Vec6>,
}

/// The person's estimate: the anchors (met at the start, so their linearised term, of
/// information `anchor_information`, is centred there) and the start prior, centred at the
/// hand-aligned pose when one is given (the most likely step is then where the two balance).
/// A hand-aligned pose beyond the search bound from the start means that the hand and the
/// anchors disagree far more than either is uncertain: the prior stays at the start and the
/// disagreement joins the person's covariance and, whole, the result's.
fn person_estimate(
    anchor_information: &Mat6,
    start: &RigidTransform,
    hand_aligned: Option<RigidTransform>,
    options: &RefineOptions,
    prior_sigma: &Vec6,
    notes: &mut Vec<String>,
) -> PersonEstimate {
    let prior_information: Vec6 = std::array::from_fn(|i| 1.0 / (prior_sigma[i] * prior_sigma[i]));
    let mut information = *anchor_information;
    for i in 0..N {
        information[i][i] += prior_information[i];
    }
    let Some(hand) = hand_aligned else {
        return PersonEstimate {
            params: [0.0; N],
            information,
            unresolved: None,
        };
    };
    let step = hand.compose(&start.inverse());
    let (angle_rad, distance_m) = (step.rotation_angle_rad(), step.translation_m.length());
    let offset = params_of(&step);
    if angle_rad <= options.max_rotation_deg.to_radians() && distance_m <= options.max_translation_m
    {
        let pulled: Vec6 = std::array::from_fn(|i| prior_information[i] * offset[i]);
        let params = linalg::solve_spd(&information, &pulled).unwrap_or([0.0; N]);
        return PersonEstimate {
            params,
            information,
            unresolved: None,
        };
    }
    notes.push(format!(
        "the hand-aligned pose is {:.2}° and {:.3} m from the start (beyond the search bound): \
         the anchors and the hand disagree, the prior stays at the start and the uncertainty \
         includes the difference",
        angle_rad.to_degrees(),
        distance_m
    ));
    let mut covariance = linalg::pseudo_inverse_sym(&information, 1e-30);
    linalg::add_outer(&mut covariance, &offset, 1.0);
    PersonEstimate {
        params: [0.0; N],
        information: linalg::pseudo_inverse_sym(&covariance, 1e-30),
        unresolved: Some(offset),
    }
}

/// Other minima nearly as deep as the best are poses the scene cannot tell from it: the spread
/// of all `minima` (parameters, objective) about the lowest, each weighted by its likelihood
/// relative to it (`exp(-Δcost)`), on the free axes.
fn rival_covariance(minima: &[(Vec6, f64)], free: &FreeMask) -> Mat6 {
    let mut covariance = ZERO66;
    let Some((best, best_cost)) = minima
        .iter()
        .filter(|m| m.1.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
    else {
        return covariance;
    };
    let weighted: Vec<(Vec6, f64)> = minima
        .iter()
        .filter(|m| m.1.is_finite())
        .map(|(p, cost)| {
            let offset = std::array::from_fn(|i| if free[i] { p[i] - best[i] } else { 0.0 });
            (offset, (best_cost - cost).exp())
        })
        .collect();
    let total: f64 = weighted.iter().map(|w| w.1).sum();
    for (offset, weight) in &weighted {
        linalg::add_outer(&mut covariance, offset, weight / total);
    }
    covariance
}

/// The best rotation near the start for the intensity term alone (with the start's rotation
/// prior): a grid of `nid_grid_half_steps` steps of `nid_grid_step_deg` each way, then a finer
/// one around its best.
fn nid_grid_search(
    term: &nid::NidTerm,
    level: &EdgeLevel,
    options: &RefineOptions,
    prior_sigma: &Vec6,
) -> RigidTransform {
    let rotation_variance = prior_sigma[0] * prior_sigma[0];
    let objective = |delta: &RigidTransform| {
        let w = delta.rotation_vector_rad();
        options.nid_weight * term.value(level, delta) + 0.5 * w.length_squared() / rotation_variance
    };
    let mut best = RigidTransform::IDENTITY;
    let mut best_cost = objective(&best);
    let mut step = options.nid_grid_step_deg.to_radians();
    let mut half_steps = options.nid_grid_half_steps;
    for _round in 0..2 {
        for (candidate, cost) in rotation_grid(best, step, half_steps, &objective) {
            if cost < best_cost {
                best_cost = cost;
                best = candidate;
            }
        }
        step /= f64::from(half_steps.max(1));
        half_steps = 2;
    }
    best
}

/// For the start and each of its eight neighbours `fine_grid_translation_m` away along camera
/// x and y, the best rotation of a grid on `judge` (the final-scale objective); the
/// `fine_grid_keep` lowest of those.
fn fine_grid_search(judge: &Problem<'_>, options: &RefineOptions) -> Vec<RigidTransform> {
    if options.fine_grid_half_steps <= 0 || options.fine_grid_keep == 0 {
        return Vec::new();
    }
    let d = options.fine_grid_translation_m;
    let offsets: &[f64] = if d > 0.0 { &[-d, 0.0, d] } else { &[0.0] };
    let mut best_per_offset: Vec<(f64, RigidTransform)> = Vec::new();
    for &dx in offsets {
        for &dy in offsets {
            let centre = apply_step(&RigidTransform::IDENTITY, &[0.0, 0.0, 0.0, dx, dy, 0.0]);
            let best = rotation_grid(
                centre,
                options.fine_grid_step_deg.to_radians(),
                options.fine_grid_half_steps,
                |delta| judge.cost(delta),
            )
            .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((pose, cost)) = best {
                best_per_offset.push((cost, pose));
            }
        }
    }
    best_per_offset.sort_by(|a, b| a.0.total_cmp(&b.0));
    best_per_offset
        .into_iter()
        .take(options.fine_grid_keep)
        .map(|(_, pose)| pose)
        .collect()
}

/// Every pose `centre` turned by `(i, j, k) · step` about the camera axes, `|i|, |j|, |k| ≤
/// half_steps`, with its objective.
fn rotation_grid<F: Fn(&RigidTransform) -> f64>(
    centre: RigidTransform,
    step_rad: f64,
    half_steps: i32,
    objective: F,
) -> impl Iterator<Item = (RigidTransform, f64)> {
    let range = move || -half_steps..=half_steps;
    range()
        .flat_map(move |i| range().flat_map(move |j| range().map(move |k| (i, j, k))))
        .map(move |(i, j, k)| {
            let w = [
                f64::from(i) * step_rad,
                f64::from(j) * step_rad,
                f64::from(k) * step_rad,
                0.0,
                0.0,
                0.0,
            ];
            let pose = apply_step(&centre, &w);
            let cost = objective(&pose);
            (pose, cost)
        })
}

/// An edge in the start camera frame.
#[derive(Debug, Clone, Copy)]
struct PreparedEdge {
    q: DVec3,
    tangent: Option<DVec3>,
    probe: DVec3,
    weight: f64,
}

/// What the stages share.
struct Context<'a> {
    level: &'a EdgeLevel,
    cloud: &'a [DVec3],
    edges: &'a [PreparedEdge],
    anchors: &'a [AnchorTerm],
    camera: &'a CameraModel,
    options: &'a RefineOptions,
    prior_sigma: Vec6,
    angular_step_rad: f64,
    /// The intensity term, built at the start.
    nid: Option<nid::NidTerm>,
}

impl Context<'_> {
    /// The objective with the edge points that are in view and visible at `delta`.
    fn problem<'b>(
        &'b self,
        delta: &RigidTransform,
        field: EdgeField<'b>,
        robust_scale_px: f64,
    ) -> Problem<'b> {
        let level = self.level;
        let samples = self.samples(level, delta);
        let inflation = self.inflation(&samples);
        let sigma_px = (self.options.edge_sigma_px * level.scale).max(0.5);
        Problem {
            level,
            field,
            samples,
            anchors: self.anchors,
            full_camera: self.camera,
            robust_scale_px,
            edge_scale: 1.0 / (sigma_px * sigma_px * inflation),
            prior_sigma: self.prior_sigma,
            max_rotation_rad: self.options.max_rotation_deg.to_radians(),
            max_translation_m: self.options.max_translation_m,
            nid: self
                .nid
                .as_ref()
                .filter(|_| self.options.nid_weight > 0.0)
                .map(|term| NidPart {
                    term,
                    weight: self.options.nid_weight,
                    hessian: NidPart::hessian_at(term, self.options.nid_weight, level, delta),
                }),
        }
    }

    fn samples(&self, level: &EdgeLevel, delta: &RigidTransform) -> Vec<EdgeSample> {
        let camera = &level.camera;
        let focal = camera.fx.max(camera.fy);
        let cell_px = (0.6 * focal * self.angular_step_rad).max(1.5);
        let moved: Vec<DVec3> = self
            .cloud
            .iter()
            .map(|q| delta.transform_point(*q))
            .collect();
        let zbuffer = visibility::ZBuffer::build(moved.iter(), camera, cell_px);
        let block_px = (self.options.block_px * level.scale).max(4.0);
        let blocks_per_row = (f64::from(camera.width) / block_px).ceil() as u32 + 1;
        let max_dead_zone_px = self.options.robust_scales_px.last().copied().unwrap_or(2.0);
        let mut samples = Vec::with_capacity(self.edges.len() / 4);
        for e in self.edges {
            let p = delta.transform_point(e.q);
            let Some(uv) = camera.project(p) else {
                continue;
            };
            if !camera.contains_pixel(uv) || !zbuffer.is_visible(uv, p.length()) {
                continue;
            }
            let normal = match e.tangent {
                Some(t) => camera.project(p + delta.transform_vector(t)).map(|other| {
                    let along = other - uv;
                    DVec2::new(-along.y, along.x)
                }),
                None => camera
                    .project(p + delta.transform_vector(e.probe))
                    .map(|other| other - uv),
            };
            let Some(normal) = normal.filter(|n| n.length_squared() > 1e-12) else {
                continue;
            };
            // The probe spans the sampling gap (near beam to far beam, or neighbour to
            // neighbour): its extent across the edge, projected.
            let gap_px = camera
                .project(p + delta.transform_vector(e.probe))
                .map_or(0.0, |other| (other - uv).dot(normal.normalize()).abs());
            let block = ((uv.y + 0.5) / block_px) as u32 * blocks_per_row
                + ((uv.x + 0.5) / block_px) as u32;
            // Points in cluttered image regions can match almost anything: they count less.
            let clutter = f64::from(level.clutter_at(uv.x, uv.y)) / self.options.clutter_density;
            samples.push(EdgeSample {
                q: e.q,
                channel: channel_of_normal(normal.x, normal.y) as u8,
                weight: e.weight / (1.0 + clutter * clutter),
                block,
                dead_zone_px: (0.5 * self.options.sampling_gap_dead_zone * gap_px)
                    .min(max_dead_zone_px),
            });
        }
        // Each block weighs at most 1: a dense structure (a guard rail, a hedge) does not outvote
        // the rest of the image.
        let mut per_block: std::collections::BTreeMap<u32, f64> = std::collections::BTreeMap::new();
        for s in &samples {
            *per_block.entry(s.block).or_default() += s.weight;
        }
        for s in &mut samples {
            let total = per_block.get(&s.block).copied().unwrap_or(1.0);
            if total > 1.0 {
                s.weight /= total;
            }
        }
        samples
    }

    /// Total weight over the number of independent blocks (each block counts at most once).
    fn inflation(&self, samples: &[EdgeSample]) -> f64 {
        let mut per_block: std::collections::BTreeMap<u32, f64> = std::collections::BTreeMap::new();
        let mut total = 0.0;
        for s in samples {
            *per_block.entry(s.block).or_default() += s.weight;
            total += s.weight;
        }
        // Ordered (`BTreeMap`), so that this sum adds in the same order in every run: with a
        // `HashMap`'s per-process random order its last bits changed, and the rugged cost turned
        // that into results differing by tenths of a degree from run to run.
        let effective: f64 = per_block.values().map(|w| w.min(1.0)).sum();
        if effective > 0.0 {
            (total / effective).max(1.0)
        } else {
            1.0
        }
    }
}

/// Per-axis scene-only standard deviations and whether each is constrained.
struct SceneObservability {
    /// Rotation σ in radians, translation σ in metres; infinite where the scene says nothing.
    sigma: Vec6,
    is_constrained: [bool; N],
}

/// For rotations: the scene's σ with the translation held loosely by its prior (so that the
/// trade of sideways translation against yaw is counted only as far as the prior allows); for
/// translations: with the rotation free.
fn scene_observability(
    information: &Mat6,
    prior_sigma: &Vec6,
    min_information: f64,
) -> SceneObservability {
    let mut sigma = [f64::INFINITY; N];
    let mut is_constrained = [false; N];
    // Normalised by the prior: information 1 equals the prior's.
    let normalised = linalg::scale_sym(information, prior_sigma);
    let tiny = 1e-9;
    let mut with_translation_prior = normalised;
    for i in 3..N {
        with_translation_prior[i][i] += 1.0;
    }
    for i in 0..N {
        with_translation_prior[i][i] += tiny;
    }
    let covariance_r = linalg::pseudo_inverse_sym(&with_translation_prior, 1e-12);
    let mut free = normalised;
    for (i, row) in free.iter_mut().enumerate() {
        row[i] += tiny;
    }
    let covariance_t = linalg::pseudo_inverse_sym(&free, 1e-12);
    for i in 0..N {
        let variance = if i < 3 {
            covariance_r[i][i]
        } else {
            covariance_t[i][i]
        };
        // Below the tiny regulariser's level the scene says nothing.
        if variance > 0.0 && variance < 0.5 / tiny {
            let s = variance.sqrt();
            sigma[i] = s * prior_sigma[i];
            is_constrained[i] = 1.0 / variance >= min_information;
        }
    }
    SceneObservability {
        sigma,
        is_constrained,
    }
}

/// `D² / k` when the squared Mahalanobis distance `D²` between the scene's and the person's
/// estimates on the `k` free axes exceeds the χ²ₖ quantile at `confidence` (the two then
/// disagree more than their covariances allow), else 1.
fn consistency_ratio(
    scene_params: &Vec6,
    scene_covariance: &Mat6,
    person: &PersonEstimate,
    free: &FreeMask,
    confidence: f64,
) -> f64 {
    let person_covariance = linalg::pseudo_inverse_sym(&person.information, 1e-30);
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

/// `m` on the free axes, the identity on the held ones (so that it inverts there to nothing).
fn restricted_to_free(m: &Mat6, free: &FreeMask) -> Mat6 {
    std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            if free[i] && free[j] {
                m[i][j]
            } else if i == j {
                1.0
            } else {
                0.0
            }
        })
    })
}

/// The covariance when the held axes keep the start's uncertainty (the prior) and the free axes
/// are estimated given them: `C_ff = H_ff⁻¹ + K C_hh Kᵀ` with `K = H_ff⁻¹ H_fh`.
fn held_axes_covariance(posterior: &Mat6, free: &FreeMask, prior_sigma: &Vec6) -> Mat6 {
    let h_ff = restricted_to_free(posterior, free);
    let inv_ff = linalg::pseudo_inverse_sym(&h_ff, 1e-18);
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
fn uncertainty_radii(covariance: &Mat6, confidence: f64) -> Uncertainty {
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
    let z = standard_normal_quantile(probability.clamp(1e-6, 1.0 - 1e-6));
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
    let low = 0.02425;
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

/// The outcome of a refusal: the start, with the start's own uncertainty.
fn refusal(
    input: &RefineInput<'_>,
    prior_sigma: &Vec6,
    options: &RefineOptions,
    reason: String,
    stats: RefineStats,
) -> RefineOutcome {
    let mut covariance = ZERO66;
    for i in 0..N {
        covariance[i][i] = prior_sigma[i] * prior_sigma[i];
    }
    let axes = Axis::ALL
        .iter()
        .map(|&axis| {
            let s = prior_sigma[axis as usize];
            AxisReport {
                axis,
                sigma: if axis.is_rotation() {
                    s.to_degrees()
                } else {
                    s
                },
                scene_sigma: f64::INFINITY,
                is_constrained: false,
                is_held: true,
            }
        })
        .collect();
    RefineOutcome {
        camera_from_lidar: input.start,
        initial: input.start,
        cost_initial: 0.0,
        cost_final: 0.0,
        uncertainty: uncertainty_radii(&covariance, options.confidence),
        axes,
        refused: Some(reason),
        notes: Vec::new(),
        stats,
    }
}
