//! What the scene pins at the search's optimum: the information of the edges (and the intensity
//! term), per axis compared with the start prior, and from it which axes are refined, which are
//! held at the person's estimate, and whether the refinement refuses.

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

use super::fusion::PersonEstimate;
use super::problem::{CameraProblem, correlation_inflation};
use super::solver::{FreeMask, Problem, minimise, params_of, pose_of};
use super::verdict::Refusal;
use super::{Axis, RefineOptions, RefineStats, SolverOptions};
use crate::linalg::{self, Mat6, N, Vec6};
use crate::pose::RigidTransform;

/// Added to the diagonal of the information normalised by the prior, so that it inverts: a
/// variance beyond half its inverse means that the scene says nothing about the axis.
const NORMALISED_REGULARISER: f64 = 1e-9;

/// Eigenvalues of the normalised information at or below this count as zero when inverted.
const NORMALISED_EIGENVALUE_FLOOR: f64 = 1e-12;

/// Per-axis scene-only standard deviations and whether each is constrained.
#[derive(Debug, Clone, Copy)]
pub(super) struct SceneObservability {
    /// Rotation σ in radians, translation σ in metres; infinite where the scene says nothing.
    pub sigma: Vec6,
    pub is_constrained: [bool; N],
}

/// What the scene says at the optimum: its information about the step and, per axis, how well
/// that alone pins it.
pub(super) struct SceneEvidence {
    /// The Gauss–Newton information of the edges (residual variance measured at the optimum,
    /// inflated for correlation) plus the intensity term's Hessian.
    pub information: Mat6,
    /// Per axis, from `information` against the prior.
    pub observability: SceneObservability,
}

/// Measures the scene's information on `problem` (the last stage's, at the search's best
/// `delta`); fills the residual and correlation counts of `stats`.
pub(super) fn scene_evidence(
    camera: &CameraProblem<'_>,
    problem: &Problem<'_>,
    delta: &RigidTransform,
    options: &RefineOptions,
    stats: &mut RefineStats,
) -> SceneEvidence {
    stats.edges_in_view = problem.samples.len();
    stats.correlation_inflation = correlation_inflation(&problem.samples);
    let evaluation = problem.evaluate(delta);
    let residual_variance = if evaluation.weighted_count > 0.0 {
        (evaluation.weighted_squared_distance / evaluation.weighted_count)
            .max(options.min_residual_sigma_px * options.min_residual_sigma_px)
    } else {
        f64::INFINITY
    };
    stats.residual_sigma_px = residual_variance.sqrt();
    let mut information = linalg::scale(
        &evaluation.edge_information,
        1.0 / (residual_variance * stats.correlation_inflation),
    );
    if let Some(nid) = &problem.nid {
        information = linalg::add(&information, &nid.hessian);
    }
    let observability =
        scene_observability(&information, &camera.prior_sigma, options.min_information);
    SceneEvidence {
        information,
        observability,
    }
}

/// For rotations: the scene's σ with the translation held loosely by its prior (so that the
/// trade of sideways translation against yaw is counted only as far as the prior allows); for
/// translations: with the rotation free.
pub(super) fn scene_observability(
    information: &Mat6,
    prior_sigma: &Vec6,
    min_information: f64,
) -> SceneObservability {
    let mut sigma = [f64::INFINITY; N];
    let mut is_constrained = [false; N];
    // Normalised by the prior: information 1 equals the prior's.
    let normalised = linalg::scale_sym(information, prior_sigma);
    let tiny = NORMALISED_REGULARISER;
    let mut with_translation_prior = normalised;
    for i in 3..N {
        with_translation_prior[i][i] += 1.0;
    }
    for i in 0..N {
        with_translation_prior[i][i] += tiny;
    }
    let covariance_r =
        linalg::pseudo_inverse_sym(&with_translation_prior, NORMALISED_EIGENVALUE_FLOOR);
    let mut free = normalised;
    for (i, row) in free.iter_mut().enumerate() {
        row[i] += tiny;
    }
    let covariance_t = linalg::pseudo_inverse_sym(&free, NORMALISED_EIGENVALUE_FLOOR);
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

/// Refuses when the scene leaves a rotation axis unconstrained: the rotation is what the
/// refinement is for, and the person's anchors are already the best estimate of it then.
pub(super) fn require_constrained_rotations(
    scene: &SceneObservability,
    prior_sigma: &Vec6,
    options: &RefineOptions,
) -> Result<(), Refusal> {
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
    if unconstrained_rotations.is_empty() {
        return Ok(());
    }
    Err(Refusal {
        reason: format!(
            "the scene does not constrain the rotation about {} well enough (at most {:.2}° \
             needed): returning the start",
            unconstrained_rotations.join(", "),
            prior_sigma[0].to_degrees() / options.min_information.sqrt()
        ),
        scene: Some(*scene),
    })
}

/// The axes refined: those the options refine, less the translation axes the scene does not
/// constrain (the person's anchors carry those). Notes the held ones.
pub(super) fn free_axes(
    scene: &SceneObservability,
    options: &RefineOptions,
    notes: &mut Vec<String>,
) -> FreeMask {
    let mut free = options.refined_axes();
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
    free
}

/// Re-solves from `delta` with the held axes where the person put them (`delta` itself when
/// every axis is free).
pub(super) fn with_held_axes(
    problem: &Problem<'_>,
    delta: RigidTransform,
    free: &FreeMask,
    person: &PersonEstimate,
    solver: &SolverOptions,
    iterations: &mut usize,
) -> RigidTransform {
    if free.iter().all(|f| *f) {
        return delta;
    }
    let mut params = params_of(&delta);
    for i in 0..N {
        if !free[i] {
            params[i] = person.params[i];
        }
    }
    let m = minimise(
        problem,
        pose_of(&params),
        free,
        solver,
        solver.max_iterations,
    );
    *iterations += m.iterations;
    m.delta
}
