//! The search for the scene's best pose: coarse to fine from several starts, and the rotation
//! grids that find those starts.
//!
//! Coarse to fine runs from the start, from the start turned by ±[`RefineOptions::multi_start_deg`]
//! about each camera axis (when set) and from the intensity term's grid; each is carried through
//! the stages (the robust scale shrinking). The final-scale grid's poses go through the last stage
//! only. The one with the lowest final-scale objective (on the edge points in view at the start,
//! so that all are judged alike) wins; the others are the rival minima the uncertainty counts.

use super::RefineOptions;
use super::image::EdgeLevel;
use super::nid::NidTerm;
use super::problem::CameraProblem;
use super::solver::{EdgeField, FreeMask, Problem, apply_step, minimise, params_of};
use crate::linalg::{N, Vec6};
use crate::pose::RigidTransform;

/// The last stage: its robust scale and the edge field it measures on. It judges every
/// candidate and is where the uncertainty is measured.
pub(super) struct FinalStage<'a> {
    /// The last robust scale, pixels of the working image.
    pub robust_scale_px: f64,
    /// The edge field at that scale.
    pub field: EdgeField<'a>,
}

/// What the search found.
pub(super) struct SearchResult {
    /// The best step from the start.
    pub delta: RigidTransform,
    /// Every minimum reached (parameters, final-scale objective), the best among them.
    pub minima: Vec<(Vec6, f64)>,
}

/// Runs the whole search (see the module documentation); `judge` is the final-scale objective
/// on the edge points in view at the start. Adds the Levenberg–Marquardt iterations to
/// `iterations`.
pub(super) fn search(
    camera: &CameraProblem<'_>,
    judge: &Problem<'_>,
    final_stage: &FinalStage<'_>,
    options: &RefineOptions,
    iterations: &mut usize,
) -> SearchResult {
    let mut candidates = starting_poses(camera, options);
    let always_free = options.refined_axes();
    // The final-scale objective's own search: the coarse stages' blurred edges pull even a start
    // at the truth away from the final objective's narrow basin, and a sideways translation
    // error shifts the rotation that fits (the two trade along a valley). So: a rotation grid on
    // the final objective at the start and at the start moved sideways and up/down; the best
    // few go to the last stage only.
    let mut fine_only: Vec<RigidTransform> = fine_grid_search(judge, options)
        .into_iter()
        .map(|from| {
            let problem = camera.problem(&from, final_stage.field, final_stage.robust_scale_px);
            let m = minimise(
                &problem,
                from,
                &always_free,
                &options.solver,
                options.solver.max_iterations,
            );
            *iterations += m.iterations;
            m.delta
        })
        .collect();
    coarse_to_fine(
        camera,
        &mut candidates,
        final_stage,
        &always_free,
        options,
        iterations,
    );
    candidates.append(&mut fine_only);
    best_of(judge, &candidates)
}

/// The poses coarse to fine starts from: the start, the start turned both ways about each
/// camera axis by [`RefineOptions::multi_start_deg`] (when set), and the intensity term's best
/// rotation.
fn starting_poses(camera: &CameraProblem<'_>, options: &RefineOptions) -> Vec<RigidTransform> {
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
    if let Some(term) = camera.nid.as_ref().filter(|_| options.nid_weight > 0.0) {
        candidates.push(nid_grid_search(
            term,
            &camera.level,
            options,
            &camera.prior_sigma,
        ));
    }
    candidates
}

/// Carries each candidate through the stages, the robust scale shrinking (the last stage on
/// the final field).
fn coarse_to_fine(
    camera: &CameraProblem<'_>,
    candidates: &mut [RigidTransform],
    final_stage: &FinalStage<'_>,
    free: &FreeMask,
    options: &RefineOptions,
    iterations: &mut usize,
) {
    let num_stages = options.robust_scales_px.len();
    for (stage, &robust_scale_px) in options.robust_scales_px.iter().enumerate() {
        let is_last = stage + 1 == num_stages;
        let stage_maps = if is_last {
            None
        } else {
            camera.soft_edge_maps(robust_scale_px)
        };
        let field = if is_last {
            final_stage.field
        } else {
            camera.edge_field(stage_maps.as_ref())
        };
        for candidate in candidates.iter_mut() {
            let problem = camera.problem(candidate, field, robust_scale_px);
            let m = minimise(
                &problem,
                *candidate,
                free,
                &options.solver,
                options.solver.max_iterations,
            );
            *iterations += m.iterations;
            *candidate = m.delta;
        }
    }
}

/// The candidate with the lowest `judge` objective (the first of equals), and every
/// candidate's parameters with its objective.
fn best_of(judge: &Problem<'_>, candidates: &[RigidTransform]) -> SearchResult {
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
    let minima = judged
        .iter()
        .map(|(candidate, cost)| (params_of(candidate), *cost))
        .collect();
    SearchResult { delta, minima }
}

/// The best rotation near the start for the intensity term alone (with the start's rotation
/// prior): a grid of `nid_grid_half_steps` steps of `nid_grid_step_deg` each way, then finer
/// ones around its best (`nid_grid_rounds` in all).
fn nid_grid_search(
    term: &NidTerm,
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
    for _round in 0..options.nid_grid_rounds {
        for (candidate, cost) in rotation_grid(best, step, half_steps, &objective) {
            if cost < best_cost {
                best_cost = cost;
                best = candidate;
            }
        }
        step /= f64::from(half_steps.max(1));
        half_steps = options.nid_grid_refine_half_steps;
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
