//! Three or more anchors determine the pose: closed-form P3P for a start, then least squares on
//! the reprojection error; with four or more, robust hypotheses and outlier flags.

use glam::{DMat3, DVec3};

use super::constrained::solve_two_anchors;
use super::geometry::angle_between;
use super::least_squares::{Loss, Prior, Problem, anchor_residual_px};
use super::p3p::{MAX_P3P_SOLUTIONS, solve_p3p};
use super::{AnchorError, AnchorParams, PreparedAnchor};
use crate::camera::CameraModel;
use crate::pose::RigidTransform;

/// Hypotheses within this many "outliers' worth" of the best truncated cost count as equally good
/// and the one nearest the asked pose is taken: with four anchors and one bad, every triple fits
/// three anchors exactly and misses one, so only the asked pose can tell which triple is right.
const HYPOTHESIS_TIE_MARGIN: f64 = 0.5;

/// Seed of the fixed pseudo-random sequence that picks triples when there are too many to try
/// all: the same anchors always give the same result.
const TRIPLE_SAMPLING_SEED: u64 = 0x9E37_79B9_7F4A_7C15;

/// Refits with the inlier set re-decided, at most this many times (it settles in one or two).
const MAX_INLIER_ROUNDS: usize = 6;

/// What the solver knows about the request, shared by the steps below.
pub(super) struct Context<'a> {
    /// The camera.
    pub camera: &'a CameraModel,
    /// Tolerances and weights.
    pub params: &'a AnchorParams,
    /// The asked pose, with a unit rotation.
    pub asked: RigidTransform,
    /// The asked camera centre in the lidar frame.
    pub asked_centre: DVec3,
    /// `ℓ`: the mean distance from the asked centre to the anchor points (at least 1 mm), the
    /// length that turns an angle into a distance in the pose metric and the prior.
    pub scene_scale_m: f64,
}

impl Context<'_> {
    fn prior(&self) -> Prior {
        Prior {
            asked_rotation: self.asked.rotation,
            asked_centre: self.asked_centre,
            weight_px_per_m: self.params.prior_weight_px_per_m,
            scene_scale_m: self.scene_scale_m,
        }
    }

    /// The squared distance of a pose from the asked pose, [`Prior::distance_sq_to_asked`].
    pub(super) fn distance_sq_to_asked(&self, camera_from_lidar: &RigidTransform) -> f64 {
        self.prior().distance_sq_to_asked(camera_from_lidar)
    }

    fn problem<'p>(
        &'p self,
        anchors: &'p [PreparedAnchor],
        is_active: &'p [bool],
        loss: Loss,
    ) -> Problem<'p> {
        Problem {
            camera: self.camera,
            anchors,
            is_active,
            loss,
            prior: self.prior(),
            params: self.params,
        }
    }
}

/// Buffers reused between calls, so that a solver kept across frames does not allocate.
#[derive(Debug, Default, Clone)]
pub(super) struct Scratch {
    /// The validated anchors.
    pub anchors: Vec<PreparedAnchor>,
    is_active: Vec<bool>,
    next_active: Vec<bool>,
    residuals_px: Vec<f64>,
    sorted_px: Vec<f64>,
    hypotheses: Vec<Hypothesis>,
}

/// One start candidate for four or more anchors.
#[derive(Debug, Clone, Copy)]
pub(super) struct Hypothesis {
    /// Truncated cost, in anchors' worth (see [`best_hypothesis`]).
    score: f64,
    /// [`Context::distance_sq_to_asked`].
    distance_sq_to_asked: f64,
    camera_from_lidar: RigidTransform,
}

/// Three anchors: every P3P solution fits them exactly; take the one nearest the asked pose and
/// polish it by least squares (with the weak prior, which decides the free rotation when the
/// three points are collinear).
pub(super) fn solve_three_anchors(
    context: &Context<'_>,
    anchors: &[PreparedAnchor],
) -> Result<RigidTransform, AnchorError> {
    let triple = [0, 1, 2];
    let mut solutions = [RigidTransform::IDENTITY; MAX_P3P_SOLUTIONS];
    let count = p3p_for_triple(anchors, triple, &mut solutions);
    let start = solutions[..count]
        .iter()
        .filter(|pose| all_project(context.camera, anchors, &[true; 3], pose))
        .min_by(|a, b| {
            context
                .distance_sq_to_asked(a)
                .total_cmp(&context.distance_sq_to_asked(b))
        })
        .copied();
    let start = match start {
        Some(start) => start,
        // Collinear points, or pixel rays no pose fits exactly (noise near a degenerate
        // configuration): start from the two-anchor pose nearest the asked one.
        None => start_from_pair(context, anchors)?,
    };
    let is_active = [true; 3];
    let pose = context
        .problem(anchors, &is_active, Loss::Squared)
        .solve(&start)?;
    check_in_front(context.camera, anchors, &is_active, &pose)?;
    Ok(pose)
}

/// Four or more anchors: hypotheses from P3P on triples (and the asked pose), the best by a
/// truncated cost (ties to the nearest the asked pose); its inliers are refitted robustly, and the
/// inlier set is re-decided from the fit's residuals until it settles (so an outlier is an anchor
/// whose residual stands out while the pose solved without it makes the others agree); a final
/// least squares on the inliers. Outlier flags are left in `is_outlier`.
pub(super) fn solve_many_anchors(
    context: &Context<'_>,
    scratch: &mut Scratch,
    is_outlier: &mut [bool],
) -> Result<RigidTransform, AnchorError> {
    let Scratch {
        anchors,
        is_active,
        next_active,
        residuals_px,
        sorted_px,
        hypotheses,
    } = scratch;
    let anchors = anchors.as_slice();
    let n = anchors.len();
    residuals_px.clear();
    residuals_px.resize(n, 0.0);

    let start = best_hypothesis(context, anchors, residuals_px, hypotheses);
    residuals_into(context.camera, anchors, &start, residuals_px);
    is_active.clear();
    is_active.extend(
        residuals_px
            .iter()
            .map(|r| *r <= context.params.outlier_min_px),
    );
    if is_active.iter().filter(|a| **a).count() < 3 {
        is_active.fill(true);
    }
    let robust = Loss::Cauchy {
        scale_px: context.params.robust_scale_px,
    };
    // At most this many flags, so that the anchors kept are always a clear majority.
    let max_outliers = (n - 2) / 2;

    let mut pose = start;
    let mut is_settled = false;
    for _ in 0..MAX_INLIER_ROUNDS {
        pose = context.problem(anchors, is_active, robust).solve(&pose)?;
        residuals_into(context.camera, anchors, &pose, residuals_px);
        let threshold_px = outlier_threshold_px(context.params, residuals_px, is_active, sorted_px);
        next_active.clear();
        next_active.extend(residuals_px.iter().map(|r| *r <= threshold_px));
        if next_active.iter().filter(|a| **a).count() < 3 {
            break;
        }
        if next_active == is_active {
            is_settled = true;
            break;
        }
        std::mem::swap(is_active, next_active);
    }
    let num_outliers = is_active.iter().filter(|a| !**a).count();
    if !is_settled || num_outliers > max_outliers {
        // No small set of anchors explains the disagreement: flag none, fit all robustly, and
        // let the residuals show it.
        is_active.fill(true);
        is_outlier.fill(false);
        let pose = context.problem(anchors, is_active, robust).solve(&start)?;
        check_in_front(context.camera, anchors, is_active, &pose)?;
        return Ok(pose);
    }
    let pose = context
        .problem(anchors, is_active, Loss::Squared)
        .solve(&pose)?;
    check_in_front(context.camera, anchors, is_active, &pose)?;
    for (flag, active) in is_outlier.iter_mut().zip(is_active.iter()) {
        *flag = !*active;
    }
    Ok(pose)
}

/// Residuals of all anchors at a pose (see [`anchor_residual_px`]).
pub(super) fn residuals_into(
    camera: &CameraModel,
    anchors: &[PreparedAnchor],
    camera_from_lidar: &RigidTransform,
    residuals_px: &mut [f64],
) {
    let rotation = DMat3::from_quat(camera_from_lidar.rotation);
    for (anchor, residual) in anchors.iter().zip(residuals_px.iter_mut()) {
        let point_in_camera = rotation * anchor.point_in_lidar + camera_from_lidar.translation_m;
        *residual = anchor_residual_px(camera, anchor, point_in_camera).0;
    }
}

/// `max(outlier_min_px, outlier_median_factor × median residual of the active anchors)`.
fn outlier_threshold_px(
    params: &AnchorParams,
    residuals_px: &[f64],
    is_active: &[bool],
    sorted_px: &mut Vec<f64>,
) -> f64 {
    sorted_px.clear();
    sorted_px.extend(
        residuals_px
            .iter()
            .zip(is_active)
            .filter(|(_, a)| **a)
            .map(|(r, _)| *r),
    );
    sorted_px.sort_unstable_by(f64::total_cmp);
    let median_px = match sorted_px.len() {
        0 => 0.0,
        len if len % 2 == 1 => sorted_px[len / 2],
        len => 0.5 * (sorted_px[len / 2 - 1] + sorted_px[len / 2]),
    };
    params
        .outlier_min_px
        .max(params.outlier_median_factor * median_px)
}

/// The start for four or more anchors: the asked pose if it meets every anchor to within `T` =
/// [`AnchorParams::outlier_min_px`]; else every P3P solution of the sampled triples, and the
/// asked pose, scored by the truncated cost `Σ min(r², T²) / T²` (MSAC: an anchor off by more
/// than `T` costs one whatever its residual), and among those within [`HYPOTHESIS_TIE_MARGIN`]
/// of the best, the nearest to the asked pose.
fn best_hypothesis(
    context: &Context<'_>,
    anchors: &[PreparedAnchor],
    residuals_px: &mut [f64],
    hypotheses: &mut Vec<Hypothesis>,
) -> RigidTransform {
    // Every frame of an interaction asks for a pose next to the last solution: when it already
    // meets every anchor to within `T`, it is as good a start as any hypothesis, and the P3P
    // runs are saved.
    residuals_into(context.camera, anchors, &context.asked, residuals_px);
    let is_asked_good = residuals_px
        .iter()
        .all(|r| *r <= context.params.outlier_min_px);
    if is_asked_good {
        return context.asked;
    }
    let threshold_sq = context.params.outlier_min_px * context.params.outlier_min_px;
    let mut score = |pose: &RigidTransform| {
        residuals_into(context.camera, anchors, pose, residuals_px);
        residuals_px
            .iter()
            .map(|r| (r * r).min(threshold_sq) / threshold_sq)
            .sum::<f64>()
    };
    hypotheses.clear();
    let asked_score = score(&context.asked);
    hypotheses.push(Hypothesis {
        score: asked_score,
        distance_sq_to_asked: 0.0,
        camera_from_lidar: context.asked,
    });
    let mut solutions = [RigidTransform::IDENTITY; MAX_P3P_SOLUTIONS];
    for triple in sampled_triples(anchors.len(), context.params.max_hypothesis_triples) {
        let count = p3p_for_triple(anchors, triple, &mut solutions);
        for pose in &solutions[..count] {
            hypotheses.push(Hypothesis {
                score: score(pose),
                distance_sq_to_asked: context.distance_sq_to_asked(pose),
                camera_from_lidar: *pose,
            });
        }
    }
    let best_score = hypotheses
        .iter()
        .map(|h| h.score)
        .fold(f64::INFINITY, f64::min);
    hypotheses
        .iter()
        .filter(|h| h.score <= best_score + HYPOTHESIS_TIE_MARGIN)
        .min_by(|a, b| a.distance_sq_to_asked.total_cmp(&b.distance_sq_to_asked))
        .map_or(context.asked, |h| h.camera_from_lidar)
}

/// P3P on three of the anchors; 0 solutions when their points are (nearly) collinear.
fn p3p_for_triple(
    anchors: &[PreparedAnchor],
    [i, j, k]: [usize; 3],
    solutions: &mut [RigidTransform; MAX_P3P_SOLUTIONS],
) -> usize {
    let points = [
        anchors[i].point_in_lidar,
        anchors[j].point_in_lidar,
        anchors[k].point_in_lidar,
    ];
    let rays = [
        anchors[i].ray_in_camera,
        anchors[j].ray_in_camera,
        anchors[k].ray_in_camera,
    ];
    let (a, b) = (points[1] - points[0], points[2] - points[0]);
    let is_collinear = a.cross(b).length() <= 1e-9 * a.length() * b.length();
    if is_collinear {
        return 0;
    }
    solve_p3p(&rays, &points, solutions)
}

/// All triples of `0..n` when there are at most `max` of them, else `max` distinct triples from
/// a fixed pseudo-random sequence.
fn sampled_triples(n: usize, max: usize) -> impl Iterator<Item = [usize; 3]> {
    let num_all = n * n.saturating_sub(1) * n.saturating_sub(2) / 6;
    let enumerate_all = num_all <= max;
    let mut all = (0..n)
        .flat_map(move |i| ((i + 1)..n).flat_map(move |j| ((j + 1)..n).map(move |k| [i, j, k])));
    let mut state = TRIPLE_SAMPLING_SEED;
    let mut next_index = move || {
        // SplitMix64.
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z % n.max(1) as u64) as usize
    };
    let mut produced = 0;
    std::iter::from_fn(move || {
        if enumerate_all {
            return all.next();
        }
        if produced == max {
            return None;
        }
        produced += 1;
        let i = next_index();
        let mut j = next_index();
        while j == i {
            j = next_index();
        }
        let mut k = next_index();
        while k == i || k == j {
            k = next_index();
        }
        Some([i, j, k])
    })
}

/// The two-anchor pose from the pair with the widest angle between pixel rays, if it puts every
/// anchor in front of the camera (a start for three anchors when P3P gives none).
fn start_from_pair(
    context: &Context<'_>,
    anchors: &[PreparedAnchor],
) -> Result<RigidTransform, AnchorError> {
    let pairs = [[0, 1], [0, 2], [1, 2]];
    let mut order = pairs;
    order.sort_by(|a, b| {
        let angle =
            |[i, j]: [usize; 2]| angle_between(anchors[i].ray_in_camera, anchors[j].ray_in_camera);
        angle(*b).total_cmp(&angle(*a))
    });
    let mut first_error = None;
    for [i, j] in order {
        let start = solve_two_anchors(
            context.asked.rotation,
            context.asked_centre,
            [anchors[i].point_in_lidar, anchors[j].point_in_lidar],
            [anchors[i].ray_in_camera, anchors[j].ray_in_camera],
            context.params.min_separation_m,
        );
        match start {
            Ok(start) => match check_in_front(context.camera, anchors, &[true; 3], &start) {
                Ok(()) => return Ok(start),
                Err(error) => {
                    first_error.get_or_insert(error);
                }
            },
            Err(error) => {
                first_error.get_or_insert(error);
            }
        }
    }
    Err(first_error.unwrap_or(AnchorError::NoPoseNearAsked))
}

fn all_project(
    camera: &CameraModel,
    anchors: &[PreparedAnchor],
    is_active: &[bool],
    camera_from_lidar: &RigidTransform,
) -> bool {
    check_in_front(camera, anchors, is_active, camera_from_lidar).is_ok()
}

/// Every active anchor projects (is in front of the camera and inside the lens's valid field).
fn check_in_front(
    camera: &CameraModel,
    anchors: &[PreparedAnchor],
    is_active: &[bool],
    camera_from_lidar: &RigidTransform,
) -> Result<(), AnchorError> {
    for (anchor_index, (anchor, _)) in anchors
        .iter()
        .zip(is_active)
        .enumerate()
        .filter(|(_, (_, a))| **a)
    {
        let point_in_camera = camera_from_lidar.transform_point(anchor.point_in_lidar);
        if camera.project(point_in_camera).is_none() {
            return Err(AnchorError::AnchorBehindCamera { anchor_index });
        }
    }
    Ok(())
}

/// The pose solved from the anchors (in `scratch`) not flagged as outliers, with the hand prior
/// ([`AnchorParams::hand_prior_px_per_m`]) on the directions they barely determine.
pub(super) fn with_hand_prior(
    context: &Context<'_>,
    scratch: &mut Scratch,
    is_outlier: &[bool],
    pose: &RigidTransform,
) -> RigidTransform {
    let Scratch {
        anchors, is_active, ..
    } = scratch;
    is_active.clear();
    is_active.extend((0..anchors.len()).map(|i| !is_outlier.get(i).copied().unwrap_or(false)));
    context
        .problem(anchors, is_active, Loss::Squared)
        .with_hand_prior(pose)
}
