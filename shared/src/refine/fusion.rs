//! The scene's estimate fused with the person's.
//!
//! The scene cannot be trusted beyond the model's own error (motion during the sweep, image
//! edges versus lidar silhouettes, …): its estimate gets the covariance of its information plus
//! `model_sigma²` per axis, the disagreement of its two kinds of evidence and the spread of its
//! rival minima, and is fused with what the person gave (the anchors at the start, and the
//! start's prior, centred at the hand-aligned pose when known), so the result leans towards the
//! person exactly as far as the scene is less certain than they are.

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

use super::RefineOptions;
use super::solver::{FreeMask, Problem, minimise, params_of, pose_of};
use crate::linalg::{self, Mat6, N, Vec6, ZERO66};
use crate::pose::RigidTransform;

/// Eigenvalues at or below this count as zero when a covariance or an information is inverted:
/// only exact degeneracies are cut.
pub(super) const ZERO_EIGENVALUE: f64 = 1e-30;

/// Eigenvalues of an information at or below this (a σ beyond 10⁹ rad or m) count as no
/// information when it is inverted into a covariance.
pub(super) const NO_INFORMATION: f64 = 1e-18;

/// What the person gave, as a Gaussian over the step from the start.
pub(super) struct PersonEstimate {
    /// The most likely step.
    pub params: Vec6,
    /// Its information: the anchors' and the prior's.
    pub information: Mat6,
    /// Where the hand and the anchors disagree beyond the search bound: the difference, which
    /// the scene (searched only near the start) cannot resolve and the result's covariance
    /// keeps whole.
    pub unresolved: Option<Vec6>,
}

/// The person's estimate: the anchors (met at the start, so their linearised term, of
/// information `anchor_information`, is centred there) and the start prior, centred at the
/// hand-aligned pose when one is given (the most likely step is then where the two balance).
/// A hand-aligned pose beyond the search bound from the start means that the hand and the
/// anchors disagree far more than either is uncertain: the prior stays at the start and the
/// disagreement joins the person's covariance and, whole, the result's.
pub(super) fn person_estimate(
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
    let mut covariance = linalg::pseudo_inverse_sym(&information, ZERO_EIGENVALUE);
    linalg::add_outer(&mut covariance, &offset, 1.0);
    PersonEstimate {
        params: [0.0; N],
        information: linalg::pseudo_inverse_sym(&covariance, ZERO_EIGENVALUE),
        unresolved: Some(offset),
    }
}

/// The scene's estimate, the person's, and the two fused.
pub(super) struct Fusion {
    /// The fused step from the start.
    pub delta: RigidTransform,
    /// The scene's own step (before the fusion).
    pub scene_params: Vec6,
    /// The scene's covariance on the free axes (the identity on the held ones).
    pub scene_covariance: Mat6,
    /// The information of the fused estimate: the scene's (free axes) plus the person's.
    pub posterior: Mat6,
    /// What the person gave.
    pub person: PersonEstimate,
    /// The axes refined; the held ones stay at the person's estimate.
    pub free: FreeMask,
    /// How much of the scene's step survived ([`super::RefineStats::scene_trust`]).
    pub scene_trust: f64,
}

/// Fuses the scene's step `scene_delta` (of covariance `scene_covariance`, see
/// [`scene_covariance`]) with the person's estimate on the `free` axes.
pub(super) fn fuse(
    scene_delta: RigidTransform,
    scene_covariance: Mat6,
    person: PersonEstimate,
    free: FreeMask,
) -> Fusion {
    let mut scene_information = linalg::pseudo_inverse_sym(&scene_covariance, ZERO_EIGENVALUE);
    for i in 0..N {
        for j in 0..N {
            if !free[i] || !free[j] {
                scene_information[i][j] = 0.0;
            }
        }
    }
    let scene_params = params_of(&scene_delta);
    let posterior = linalg::add(&scene_information, &person.information);
    let fused_params = fused_params(
        &posterior,
        &scene_information,
        &scene_params,
        &person,
        &free,
    );
    let delta = pose_of(&fused_params);
    let scene_trust = scene_trust(&params_of(&delta), &scene_params);
    Fusion {
        delta,
        scene_params,
        scene_covariance,
        posterior,
        person,
        free,
        scene_trust,
    }
}

/// The two kinds of evidence, each on its own from the combined optimum `delta`: where they
/// disagree, at least one of them is biased, and the disagreement joins the model error. Zero
/// without an intensity term or with [`RefineOptions::cross_check`] off. Adds the
/// Levenberg–Marquardt iterations to `iterations`.
pub(super) fn evidence_disagreement(
    problem: &Problem<'_>,
    delta: RigidTransform,
    free: &FreeMask,
    options: &RefineOptions,
    iterations: &mut usize,
) -> Vec6 {
    match &problem.nid {
        Some(_) if options.cross_check => {
            let mut edges_only = problem.clone();
            edges_only.nid = None;
            let mut nid_only = problem.clone();
            nid_only.edge_scale = 0.0;
            let solver = &options.solver;
            let e = minimise(
                &edges_only,
                delta,
                free,
                solver,
                solver.cross_check_max_iterations,
            );
            let n = minimise(
                &nid_only,
                delta,
                free,
                solver,
                solver.cross_check_max_iterations,
            );
            *iterations += e.iterations + n.iterations;
            let (pe, pn) = (params_of(&e.delta), params_of(&n.delta));
            std::array::from_fn(|i| if free[i] { pe[i] - pn[i] } else { 0.0 })
        }
        _ => [0.0; N],
    }
}

/// The scene's covariance on the free axes: its information's inverse, plus the evidence's
/// `disagreement`, the rival `minima`'s spread (when counted) and the model error; the identity
/// on the held axes.
pub(super) fn scene_covariance(
    scene_information: &Mat6,
    disagreement: &Vec6,
    minima: &[(Vec6, f64)],
    free: &FreeMask,
    options: &RefineOptions,
) -> Mat6 {
    let model_variance: Vec6 = {
        let r = options.model_rotation_sigma_deg.to_radians();
        let t = options.model_translation_sigma_m;
        [r * r, r * r, r * r, t * t, t * t, t * t]
    };
    let restricted = restricted_to_free(scene_information, free);
    let mut c = linalg::pseudo_inverse_sym(&restricted, NO_INFORMATION);
    linalg::add_outer(&mut c, disagreement, 1.0);
    if options.rival_minima {
        c = linalg::add(&c, &rival_covariance(minima, free));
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
}

/// The most likely step given both estimates, solved on the free axes, the held ones staying
/// at the person's estimate; the scene's own step if the system is singular.
fn fused_params(
    posterior: &Mat6,
    scene_information: &Mat6,
    scene_params: &Vec6,
    person: &PersonEstimate,
    free: &FreeMask,
) -> Vec6 {
    let mut a = *posterior;
    let mut b = linalg::mul_vec(scene_information, scene_params);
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
    linalg::solve_spd(&a, &b).unwrap_or(*scene_params)
}

/// How much of the scene's own step survived the fusion: the fused step's projection on it,
/// relative to its length (1 when the scene did not move).
fn scene_trust(fused_params: &Vec6, scene_params: &Vec6) -> f64 {
    let (a, _) = fused_params
        .iter()
        .zip(scene_params)
        .fold((0.0, 0.0), |acc, (f, s)| (acc.0 + f * s, acc.1));
    let norm: f64 = scene_params.iter().map(|v| v * v).sum();
    if norm > 0.0 { a / norm } else { 1.0 }
}

/// Other minima nearly as deep as the best are poses the scene cannot tell from it: the spread
/// of all `minima` (parameters, objective) about the lowest, each weighted by its likelihood
/// relative to it (`exp(-Δcost)`), on the free axes.
pub(super) fn rival_covariance(minima: &[(Vec6, f64)], free: &FreeMask) -> Mat6 {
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

/// `m` on the free axes, the identity on the held ones (so that it inverts there to nothing).
pub(super) fn restricted_to_free(m: &Mat6, free: &FreeMask) -> Mat6 {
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
