//! The verdict: the fused pose when it stays inside the search bound and improves on what the
//! person gave, with its uncertainty; else a refusal that returns the start with the start's
//! own uncertainty.

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

use super::fusion::Fusion;
use super::observability::SceneObservability;
use super::solver::{FreeMask, Problem, pose_of};
use super::uncertainty::{consistency_ratio, held_axes_covariance, uncertainty_radii};
use super::{Axis, AxisReport, RefineInput, RefineOptions, RefineOutcome, RefineStats};
use crate::linalg::{self, Mat6, N, ZERO66};
use crate::pose::RigidTransform;

/// Why the refinement returns the start.
#[derive(Debug)]
pub(super) struct Refusal {
    /// What to tell the person.
    pub reason: String,
    /// The scene's observability when it was measured before refusing (it is reported).
    pub scene: Option<SceneObservability>,
}

impl Refusal {
    /// A refusal before the scene's observability is known.
    pub(super) fn new(reason: String) -> Self {
        Self {
            reason,
            scene: None,
        }
    }
}

/// The outcome of a refusal: the start, with the start's own uncertainty (and the scene's
/// observability when it was measured).
pub(super) fn refused(
    input: &RefineInput<'_>,
    options: &RefineOptions,
    refusal: Refusal,
    stats: RefineStats,
) -> RefineOutcome {
    let prior_sigma = options.start_prior_sigma();
    let mut covariance = ZERO66;
    for i in 0..N {
        covariance[i][i] = prior_sigma[i] * prior_sigma[i];
    }
    let axes = Axis::ALL
        .iter()
        .map(|&axis| {
            let i = axis as usize;
            let (scene_sigma, is_constrained) = match &refusal.scene {
                Some(scene) => (in_axis_unit(axis, scene.sigma[i]), scene.is_constrained[i]),
                None => (f64::INFINITY, false),
            };
            AxisReport {
                axis,
                sigma: in_axis_unit(axis, prior_sigma[i]),
                scene_sigma,
                is_constrained,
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
        covariance,
        refused: Some(refusal.reason),
        notes: Vec::new(),
        stats,
    }
}

/// The outcome of the fused estimate: refused on the search bound, the person's estimate (or
/// the start) when it does not improve on it, and its uncertainty; fills the consistency count
/// of `stats`.
pub(super) fn conclude(
    input: &RefineInput<'_>,
    problem: &Problem<'_>,
    fusion: &Fusion,
    scene: &SceneObservability,
    options: &RefineOptions,
    mut notes: Vec<String>,
    stats: &mut RefineStats,
) -> Result<RefineOutcome, Refusal> {
    let cost_initial = problem.cost(&RigidTransform::IDENTITY);
    require_inside_bound(&fusion.delta, scene, options)?;
    let (delta, cost_final) = improving_step(problem, fusion, cost_initial, &mut notes);
    let covariance = result_covariance(fusion, options, &mut notes, stats);
    // The start itself when it is returned (composing with the identity would round it).
    let start = input.start;
    let camera_from_lidar = if delta == RigidTransform::IDENTITY {
        start
    } else {
        delta.compose(&start)
    };
    Ok(RefineOutcome {
        camera_from_lidar,
        initial: start,
        cost_initial,
        cost_final,
        uncertainty: uncertainty_radii(&covariance, options.confidence),
        axes: axis_reports(&covariance, scene, &fusion.free),
        covariance,
        refused: None,
        notes,
        stats: *stats,
    })
}

/// Refuses a step on (or past) the search bound: the start is too far off, or the scene
/// misleads the cost, and the bound, not the scene, decided where the search stopped.
fn require_inside_bound(
    delta: &RigidTransform,
    scene: &SceneObservability,
    options: &RefineOptions,
) -> Result<(), Refusal> {
    let fraction = options.bound_fraction;
    let is_on_bound = delta.rotation_angle_rad() > fraction * options.max_rotation_deg.to_radians()
        || delta.translation_m.length() > fraction * options.max_translation_m;
    if !is_on_bound {
        return Ok(());
    }
    Err(Refusal {
        reason: format!(
            "the best pose lies on the search bound ({:.2}°, {:.3} m from the start): the start \
             is too far off or the scene misleads the cost",
            delta.rotation_angle_rad().to_degrees(),
            delta.translation_m.length()
        ),
        scene: Some(*scene),
    })
}

/// The fused step and its objective when it improves on what the person gave alone (the start,
/// or the start moved towards the hand-aligned pose); else the person's step, or the start.
/// Positive test, so that a NaN cost counts as no improvement.
fn improving_step(
    problem: &Problem<'_>,
    fusion: &Fusion,
    cost_initial: f64,
    notes: &mut Vec<String>,
) -> (RigidTransform, f64) {
    let delta = fusion.delta;
    let cost_final = problem.cost(&delta);
    let person = &fusion.person;
    let person_delta = pose_of(&person.params);
    let person_cost = problem.cost(&person_delta);
    let has_improved = cost_final < person_cost || !person_cost.is_finite();
    if has_improved && cost_final.is_finite() {
        return (delta, cost_final);
    }
    if person_cost.is_finite() && person.params != [0.0; N] {
        notes.push(
            "the cost did not improve: returning the person's estimate (the start, moved \
             towards the hand-aligned pose)"
                .to_owned(),
        );
        (person_delta, person_cost)
    } else {
        notes.push("the cost did not improve: returning the start".to_owned());
        (RigidTransform::IDENTITY, cost_initial)
    }
}

/// The result's covariance: the posterior information on the free axes and what the held axes
/// (with the start's uncertainty) feed into them, widened where scene and person disagree, plus
/// what the person's hand and anchors leave unresolved.
fn result_covariance(
    fusion: &Fusion,
    options: &RefineOptions,
    notes: &mut Vec<String>,
    stats: &mut RefineStats,
) -> Mat6 {
    let prior_sigma = options.start_prior_sigma();
    let mut covariance = held_axes_covariance(&fusion.posterior, &fusion.free, &prior_sigma);
    // Scene and person are independent estimates: when they disagree by more than their claimed
    // covariances allow, those claims are too small (a sloppier hand or picks than assumed, or
    // a biased scene), and the result's covariance widens by the excess (a Birge ratio).
    let consistency = consistency_ratio(
        &fusion.scene_params,
        &fusion.scene_covariance,
        &fusion.person,
        &fusion.free,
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
    if let Some(offset) = &fusion.person.unresolved {
        linalg::add_outer(&mut covariance, offset, 1.0);
    }
    covariance
}

/// Per axis: the result's σ, the scene's, and whether the scene constrains it and it was held.
fn axis_reports(covariance: &Mat6, scene: &SceneObservability, free: &FreeMask) -> Vec<AxisReport> {
    Axis::ALL
        .iter()
        .map(|&axis| {
            let i = axis as usize;
            AxisReport {
                axis,
                sigma: in_axis_unit(axis, covariance[i][i].max(0.0).sqrt()),
                scene_sigma: in_axis_unit(axis, scene.sigma[i]),
                is_constrained: scene.is_constrained[i],
                is_held: !free[i],
            }
        })
        .collect()
}

/// A parameter's value in the axis' reported unit: degrees for rotations (radians inside),
/// metres for translations.
fn in_axis_unit(axis: Axis, value: f64) -> f64 {
    if axis.is_rotation() {
        value.to_degrees()
    } else {
        value
    }
}
