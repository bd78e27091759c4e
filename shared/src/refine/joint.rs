//! Joint refinement of a rig: every camera of a scan, and several scans of one rig, in one
//! calibration.
//!
//! **Why.** One frame through one camera barely observes the translation along its optical
//! axis, and one scene's edges can pull a camera aside. A bent bumper moves the *lidar*; the
//! cameras stay where they were relative to each other, so every camera sees the same lidar
//! motion from its own direction (one camera's optical axis is another's sideways), and a vehicle
//! that stops at two or three places shows the same rig in different scenes.
//!
//! **Model.** Each view (a camera in a scan) has its start `S = camera_from_lidar`. A motion `D`
//! of the lidar, in the lidar frame, turns every view's pose into `S · D`; in the view's own
//! state (`delta`, applied on the left of `S`, as the single-camera refinement uses) that is
//! `delta = S · D · S⁻¹`, and a step `ξ` of `D` is the step `Ad(S) ξ` of the view. The joint
//! objective is the sum of the views' objectives (edges, intensity, anchors) at their `delta`s,
//! with one start prior on `D`; its Gauss–Newton model is `Σ Ad(S)ᵀ Hᵥ Ad(S)`. The starts must
//! agree on the rig (the vehicle's stored mounts, or one camera's hand alignment carried to the
//! others through the rig).
//!
//! **Hypotheses**, each a model with its own free parameters, fitted and compared by their
//! objective plus [`RefineOptions::rig_parameter_penalty`] per free parameter (an information
//! criterion):
//! - [`RigHypothesis::LidarMoved`]: one `D` for every view (6 parameters);
//! - [`RigHypothesis::CameraMoved`]: one camera's views move together, the others stay at their
//!   start (6 parameters);
//! - [`RigHypothesis::Independent`]: each camera its own motion (6 per camera).
//!
//! **Search.** Every view first runs the single-camera search (`super::search`) from its start;
//! the motions those imply, their mean and no motion at all are the candidates. A group of views
//! that share a motion is carried coarse to fine from no motion (the robust scale shrinking, as
//! one camera's search does) and refined at the final scale from every candidate; the lowest
//! final-scale objective on the edge points in view at the start wins.
//!
//! **Uncertainty.** The scene's information of `D` is the sum of the views' (measured as for one
//! camera, at the optimum), with the prior; each view's covariance is `Ad(S)` of it plus the
//! model's own floor ([`RefineOptions::model_rotation_sigma_deg`],
//! [`RefineOptions::model_translation_sigma_m`]) and, where several views share the motion, the
//! scatter of the rotations the views found on their own about the joint one (they disagree
//! when a scene is biased).

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

use std::sync::Mutex;

use glam::DMat3;
use serde::{Deserialize, Serialize};

use super::fusion::ZERO_EIGENVALUE;
use super::image::SoftEdgeMaps;
use super::observability::scene_evidence;
use super::problem::CameraProblem;
use super::search::{self, FinalStage};
use super::solver::{EdgeField, Evaluation, Objective, Problem, minimise, params_of, pose_of};
use super::uncertainty::uncertainty_radii;
use super::{RefineInput, RefineOptions, RefineStats};
use crate::linalg::{self, Mat6, N, Vec6, ZERO6, ZERO66};
use crate::pose::RigidTransform;
use crate::protocol::Uncertainty;

/// One camera's image of one scan, with its start.
#[derive(Debug, Clone, Copy)]
pub struct JointView<'a> {
    /// Which camera of the rig (views of the same camera in several scans share it).
    pub camera: usize,
    /// The scan, the image, the camera model, the start and the anchors, as for one camera.
    /// The hand-aligned pose is not used: the anchors enter the joint objective directly.
    pub input: RefineInput<'a>,
}

/// Which motion explains the views.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum RigHypothesis {
    /// The lidar moved: one motion shared by every camera's `camera_from_lidar`.
    LidarMoved,
    /// One camera moved alone; the others are where they started.
    CameraMoved {
        /// The camera that moved ([`JointView::camera`]).
        camera: usize,
    },
    /// Every camera moved on its own (the rig itself changed).
    Independent,
}

/// How well one hypothesis explains the views.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HypothesisScore {
    /// The hypothesis.
    pub hypothesis: RigHypothesis,
    /// Its free parameters.
    pub parameters: usize,
    /// The fitted final-scale objective (negative log-likelihood, the start prior included).
    pub cost: f64,
    /// `cost` plus [`RefineOptions::rig_parameter_penalty`] per free parameter: the lowest
    /// wins.
    pub score: f64,
}

/// The result for one view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointViewOutcome {
    /// [`JointView::camera`].
    pub camera: usize,
    /// The start.
    pub initial: RigidTransform,
    /// The refined pose under the chosen hypothesis (the start when refused).
    pub camera_from_lidar: RigidTransform,
    /// What this view's single-camera search found on its own.
    pub on_its_own: RigidTransform,
    /// Radii holding the error with probability [`RefineOptions::confidence`].
    pub uncertainty: Uncertainty,
    /// Standard deviations in the camera frame: rotation about x, y, z (degrees), translation
    /// along x, y, z (metres).
    pub sigma: [f64; N],
    /// Lidar edge points in view at the result.
    pub edges_in_view: usize,
}

/// The result of [`refine_joint`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointOutcome {
    /// The hypothesis chosen (when refused: the one the fit chose, or [`RigHypothesis::LidarMoved`]
    /// when there was no fit).
    pub hypothesis: RigHypothesis,
    /// Every hypothesis fitted, best first.
    pub scores: Vec<HypothesisScore>,
    /// The lidar's motion under [`RigHypothesis::LidarMoved`], lidar frame: each view's pose
    /// is its start composed with it (`start · motion`).
    pub lidar_motion: RigidTransform,
    /// One per view, in the input's order (views that could not be prepared keep their start,
    /// with a note).
    pub views: Vec<JointViewOutcome>,
    /// Why the refinement refused, if it did (every view keeps its start).
    pub refused: Option<String>,
    /// Things worth knowing.
    pub notes: Vec<String>,
    /// Levenberg–Marquardt iterations, all views and groups together.
    pub iterations: usize,
}

/// Refines the views jointly (see the module documentation), one view after another.
pub fn refine_joint(views: &[JointView<'_>], options: &RefineOptions) -> JointOutcome {
    refine_joint_on(views, options, &Sequential)
}

/// [`refine_joint`], preparing the views (each its own single-camera search, most of the work)
/// through `parallel`.
pub fn refine_joint_on(
    views: &[JointView<'_>],
    options: &RefineOptions,
    parallel: &dyn Parallel,
) -> JointOutcome {
    let mut notes = Vec::new();
    let prepared: Vec<Result<PreparedView<'_>, String>> =
        map_parallel(views, parallel, |view| PreparedView::prepare(view, options));
    let mut ready = Vec::new();
    for (index, result) in prepared.into_iter().enumerate() {
        match result {
            Ok(view) => ready.push((index, view)),
            Err(reason) => notes.push(format!(
                "view {index} (camera {}) left out: {reason}",
                views[index].camera
            )),
        }
    }
    let edges_at_start: usize = ready.iter().map(|(_, v)| v.edges_at_start).sum();
    if ready.is_empty() || edges_at_start < options.min_edges_in_view {
        let reason = if ready.is_empty() {
            "no view could be prepared".to_owned()
        } else {
            format!(
                "only {edges_at_start} lidar edge points are in view over all cameras (at \
                 least {} needed)",
                options.min_edges_in_view
            )
        };
        return refused(RigHypothesis::LidarMoved, views, options, reason, notes, 0);
    }
    let (indices, prepared): (Vec<usize>, Vec<PreparedView<'_>>) = ready.into_iter().unzip();
    let mut iterations: usize = prepared.iter().map(|v| v.iterations).sum();
    let fit = fit_hypotheses(&prepared, options, &mut iterations);

    let chosen = fit.scores[0].hypothesis;
    let on_bound = fit.motions(chosen).iter().any(|(_, motion)| {
        motion.rotation_angle_rad()
            >= options.bound_fraction * options.max_rotation_deg.to_radians()
            || motion.translation_m.length() >= options.bound_fraction * options.max_translation_m
    });
    if on_bound {
        notes.push(format!(
            "the best fit ({chosen:?}) lies on the search bound"
        ));
        return refused(
            chosen,
            views,
            options,
            "the best fit lies on the search bound: the start is too far from the truth, or \
             the scene misleads; align by hand closer first"
                .to_owned(),
            notes,
            iterations,
        );
    }
    let mut outcomes: Vec<JointViewOutcome> =
        views.iter().map(|v| start_outcome(v, options)).collect();
    for (camera_views, motion, covariance) in
        fit.motions_with_covariance(chosen, &prepared, options)
    {
        for k in camera_views {
            let view = &prepared[k];
            outcomes[indices[k]] = view.outcome(&motion, &covariance, options);
        }
    }
    if chosen != RigHypothesis::LidarMoved {
        notes.push(format!(
            "the views fit {chosen:?} better than one lidar motion (scores: {})",
            fit.scores
                .iter()
                .map(|s| format!("{:?} {:.1}", s.hypothesis, s.score))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    JointOutcome {
        hypothesis: chosen,
        scores: fit.scores.clone(),
        lidar_motion: fit.all.motion,
        views: outcomes,
        refused: None,
        notes,
        iterations,
    }
}

/// The outcome that keeps every view at its start; `hypothesis` is the one the fit chose (the
/// likeliest, the lidar moved, when there was no fit).
fn refused(
    hypothesis: RigHypothesis,
    views: &[JointView<'_>],
    options: &RefineOptions,
    reason: String,
    notes: Vec<String>,
    iterations: usize,
) -> JointOutcome {
    JointOutcome {
        hypothesis,
        scores: Vec::new(),
        lidar_motion: RigidTransform::IDENTITY,
        views: views.iter().map(|v| start_outcome(v, options)).collect(),
        refused: Some(reason),
        notes,
        iterations,
    }
}

/// A view left at its start, with the start's own uncertainty.
fn start_outcome(view: &JointView<'_>, options: &RefineOptions) -> JointViewOutcome {
    let prior = options.start_prior_sigma();
    let mut covariance = ZERO66;
    for i in 0..N {
        covariance[i][i] = prior[i] * prior[i];
    }
    JointViewOutcome {
        camera: view.camera,
        initial: view.input.start,
        camera_from_lidar: view.input.start,
        on_its_own: view.input.start,
        uncertainty: uncertainty_radii(&covariance, options.confidence),
        sigma: sigma_of(&covariance),
        edges_in_view: 0,
    }
}

/// Per-axis standard deviations, degrees for the rotations.
fn sigma_of(covariance: &Mat6) -> [f64; N] {
    std::array::from_fn(|i| {
        let s = covariance[i][i].max(0.0).sqrt();
        if i < 3 { s.to_degrees() } else { s }
    })
}

/// One view, prepared: its problem, its final-scale edge maps and what it found on its own.
struct PreparedView<'a> {
    camera: usize,
    conjugation: Conjugation,
    problem: CameraProblem<'a>,
    final_maps: Option<SoftEdgeMaps>,
    /// The single-camera search's best state (camera frame).
    own_delta: RigidTransform,
    /// Edge points in view at the start.
    edges_at_start: usize,
    iterations: usize,
}

impl<'a> PreparedView<'a> {
    fn prepare(view: &JointView<'a>, options: &'a RefineOptions) -> Result<Self, String> {
        let mut stats = RefineStats::default();
        let problem =
            CameraProblem::prepare(&view.input, options, &mut stats).map_err(|r| r.reason)?;
        let final_scale = options.final_robust_scale_px();
        let final_maps = problem.soft_edge_maps(final_scale);
        let mut iterations = 0;
        let (own_delta, edges_at_start) = {
            let final_stage = FinalStage {
                robust_scale_px: final_scale,
                field: problem.edge_field(final_maps.as_ref()),
            };
            let judge = problem.problem(&RigidTransform::IDENTITY, final_stage.field, final_scale);
            let found = search::search(&problem, &judge, &final_stage, options, &mut iterations);
            (found.delta, judge.samples.len())
        };
        Ok(Self {
            camera: view.camera,
            conjugation: Conjugation::of(view.input.start),
            problem,
            final_maps,
            own_delta,
            edges_at_start,
            iterations,
        })
    }

    fn final_field(&self) -> EdgeField<'_> {
        self.problem.edge_field(self.final_maps.as_ref())
    }

    /// The view's objective with its edge points chosen at `motion`, without its own prior or
    /// bound (the joint objective has one of each, on the motion).
    fn problem_at<'b>(
        &'b self,
        motion: &RigidTransform,
        field: EdgeField<'b>,
        robust_scale_px: f64,
    ) -> Problem<'b> {
        let mut problem =
            self.problem
                .problem(&self.conjugation.delta_of(motion), field, robust_scale_px);
        problem.prior_sigma = [f64::INFINITY; N];
        problem.max_rotation_rad = f64::INFINITY;
        problem.max_translation_m = f64::INFINITY;
        problem
    }

    /// The view's result at `motion` with the motion's covariance (lidar frame).
    fn outcome(
        &self,
        motion: &RigidTransform,
        motion_covariance: &Mat6,
        options: &RefineOptions,
    ) -> JointViewOutcome {
        let delta = self.conjugation.delta_of(motion);
        let mut covariance = congruence_transposed(&self.conjugation.adjoint, motion_covariance);
        let floor_rad = options.model_rotation_sigma_deg.to_radians();
        let floor_m = options.model_translation_sigma_m;
        for i in 0..N {
            covariance[i][i] += if i < 3 {
                floor_rad * floor_rad
            } else {
                floor_m * floor_m
            };
        }
        let scale = options.final_robust_scale_px();
        let edges_in_view = self
            .problem_at(motion, self.final_field(), scale)
            .samples
            .len();
        JointViewOutcome {
            camera: self.camera,
            initial: self.conjugation.start,
            // Exactly the start for a view that stays (the conjugation would round).
            camera_from_lidar: if *motion == RigidTransform::IDENTITY {
                self.conjugation.start
            } else {
                delta.compose(&self.conjugation.start)
            },
            on_its_own: self.own_delta.compose(&self.conjugation.start),
            uncertainty: uncertainty_radii(&covariance, options.confidence),
            sigma: sigma_of(&covariance),
            edges_in_view,
        }
    }
}

/// A view's start `S` and the map of lidar motions into its state: `delta = S · D · S⁻¹`.
#[derive(Debug, Clone, Copy)]
struct Conjugation {
    start: RigidTransform,
    start_inverse: RigidTransform,
    /// `Ad(S)`: a step `ξ = (ω, v)` of `D` is the step `Ad(S) ξ` of `delta`.
    adjoint: Mat6,
}

impl Conjugation {
    fn of(start: RigidTransform) -> Self {
        Self {
            start,
            start_inverse: start.inverse(),
            adjoint: adjoint(&start),
        }
    }

    fn delta_of(&self, motion: &RigidTransform) -> RigidTransform {
        self.start.compose(motion).compose(&self.start_inverse)
    }

    fn motion_of(&self, delta: &RigidTransform) -> RigidTransform {
        self.start_inverse.compose(delta).compose(&self.start)
    }
}

/// `Ad(S) = [[R, 0], [[t]ₓ R, R]]` for the parameters `(ω, v)` of left steps `Exp(ξ) · D`:
/// `S · Exp(ξ) · S⁻¹ = Exp(Ad(S) ξ)` to first order.
fn adjoint(start: &RigidTransform) -> Mat6 {
    let r = start.rotation_matrix();
    let t = start.translation_m;
    let skew = DMat3::from_cols(
        glam::DVec3::new(0.0, t.z, -t.y),
        glam::DVec3::new(-t.z, 0.0, t.x),
        glam::DVec3::new(t.y, -t.x, 0.0),
    );
    let tr = skew * r;
    let mut m = ZERO66;
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = r.col(j)[i];
            m[i + 3][j + 3] = r.col(j)[i];
            m[i + 3][j] = tr.col(j)[i];
        }
    }
    m
}

/// `Aᵀ M A`.
fn congruence(a: &Mat6, m: &Mat6) -> Mat6 {
    let mut ma = ZERO66;
    for i in 0..N {
        for j in 0..N {
            ma[i][j] = (0..N).map(|k| m[i][k] * a[k][j]).sum();
        }
    }
    std::array::from_fn(|i| std::array::from_fn(|j| (0..N).map(|k| a[k][i] * ma[k][j]).sum()))
}

/// `A M Aᵀ`.
fn congruence_transposed(a: &Mat6, m: &Mat6) -> Mat6 {
    let at: Mat6 = std::array::from_fn(|i| std::array::from_fn(|j| a[j][i]));
    congruence(&at, m)
}

/// `Aᵀ v`.
fn transposed_times(a: &Mat6, v: &Vec6) -> Vec6 {
    std::array::from_fn(|i| (0..N).map(|k| a[k][i] * v[k]).sum())
}

/// The sum of some views' objectives at their states for one lidar motion, with one prior and
/// one bound on the motion.
struct JointObjective<'p> {
    views: Vec<(&'p Problem<'p>, &'p Conjugation)>,
    prior_sigma: Vec6,
    max_rotation_rad: f64,
    max_translation_m: f64,
}

impl JointObjective<'_> {
    fn is_inside_bound(&self, motion: &RigidTransform) -> bool {
        motion.rotation_angle_rad() <= self.max_rotation_rad
            && motion.translation_m.length() <= self.max_translation_m
    }

    fn prior_cost(&self, motion: &RigidTransform) -> f64 {
        let params = params_of(motion);
        (0..N)
            .map(|i| 0.5 * params[i] * params[i] / (self.prior_sigma[i] * self.prior_sigma[i]))
            .sum()
    }

    /// The objective only.
    fn cost(&self, motion: &RigidTransform) -> f64 {
        if !self.is_inside_bound(motion) {
            return f64::INFINITY;
        }
        self.views
            .iter()
            .map(|(problem, c)| problem.cost(&c.delta_of(motion)))
            .sum::<f64>()
            + self.prior_cost(motion)
    }
}

impl Objective for JointObjective<'_> {
    fn evaluate(&self, motion: &RigidTransform) -> Evaluation {
        let mut e = Evaluation::ZERO;
        if !self.is_inside_bound(motion) {
            e.cost = f64::INFINITY;
            return e;
        }
        for (problem, c) in &self.views {
            let v = problem.evaluate(&c.delta_of(motion));
            if !v.cost.is_finite() {
                e.cost = f64::INFINITY;
                return e;
            }
            e.cost += v.cost;
            e.edge_cost += v.edge_cost;
            e.hessian = linalg::add(&e.hessian, &congruence(&c.adjoint, &v.hessian));
            linalg::add_scaled(
                &mut e.gradient,
                &transposed_times(&c.adjoint, &v.gradient),
                1.0,
            );
            e.edge_information = linalg::add(
                &e.edge_information,
                &congruence(&c.adjoint, &v.edge_information),
            );
            e.weighted_squared_distance += v.weighted_squared_distance;
            e.weighted_count += v.weighted_count;
            e.num_in_view += v.num_in_view;
        }
        let params = params_of(motion);
        for i in 0..N {
            let inv_var = 1.0 / (self.prior_sigma[i] * self.prior_sigma[i]);
            e.cost += 0.5 * params[i] * params[i] * inv_var;
            e.hessian[i][i] += inv_var;
            e.gradient[i] += params[i] * inv_var;
        }
        e
    }
}

/// One motion fitted to a group of views.
#[derive(Debug, Clone, Copy)]
struct GroupFit {
    motion: RigidTransform,
    /// The final-scale objective at `motion` on the edge points in view at the start, the
    /// prior included.
    cost: f64,
    /// The same objective at no motion (the group's views where they started).
    cost_at_start: f64,
    /// The motion's covariance (lidar frame): the scene's information with the prior, and the
    /// scatter of the views' own rotations about it.
    covariance: Mat6,
}

/// Every hypothesis's fit.
struct HypothesisFits {
    /// All views, one motion.
    all: GroupFit,
    /// Per camera: its views and their motion.
    per_camera: Vec<(usize, Vec<usize>, GroupFit)>,
    /// Best first.
    scores: Vec<HypothesisScore>,
}

impl HypothesisFits {
    /// The motions of `hypothesis`: (views, motion) per group that moves.
    fn motions(&self, hypothesis: RigHypothesis) -> Vec<(Vec<usize>, RigidTransform)> {
        self.groups(hypothesis)
            .into_iter()
            .map(|(views, fit)| (views, fit.motion))
            .collect()
    }

    fn groups(&self, hypothesis: RigHypothesis) -> Vec<(Vec<usize>, GroupFit)> {
        match hypothesis {
            RigHypothesis::LidarMoved => {
                let views = self
                    .per_camera
                    .iter()
                    .flat_map(|(_, views, _)| views.iter().copied())
                    .collect();
                vec![(views, self.all)]
            }
            RigHypothesis::CameraMoved { camera } => self
                .per_camera
                .iter()
                .filter(|(c, _, _)| *c == camera)
                .map(|(_, views, fit)| (views.clone(), *fit))
                .collect(),
            RigHypothesis::Independent => self
                .per_camera
                .iter()
                .map(|(_, views, fit)| (views.clone(), *fit))
                .collect(),
        }
    }

    /// (views, motion, covariance) per group of `hypothesis`, the cameras that stay included
    /// (no motion, the start's own uncertainty).
    fn motions_with_covariance(
        &self,
        hypothesis: RigHypothesis,
        views: &[PreparedView<'_>],
        options: &RefineOptions,
    ) -> Vec<(Vec<usize>, RigidTransform, Mat6)> {
        let mut out: Vec<(Vec<usize>, RigidTransform, Mat6)> = self
            .groups(hypothesis)
            .into_iter()
            .map(|(members, fit)| (members, fit.motion, fit.covariance))
            .collect();
        if let RigHypothesis::CameraMoved { camera } = hypothesis {
            let prior = options.start_prior_sigma();
            for (c, members, _) in &self.per_camera {
                if *c != camera {
                    // A camera that stayed: its start, with the start's uncertainty in its own
                    // frame (carried to the lidar frame, as every group's covariance is).
                    for &k in members {
                        let mut own = ZERO66;
                        for i in 0..N {
                            own[i][i] = prior[i] * prior[i];
                        }
                        let inverse = adjoint(&views[k].conjugation.start_inverse);
                        out.push((
                            vec![k],
                            RigidTransform::IDENTITY,
                            congruence_transposed(&inverse, &own),
                        ));
                    }
                }
            }
        }
        out
    }
}

/// Fits the groups every hypothesis needs and scores the hypotheses.
fn fit_hypotheses(
    views: &[PreparedView<'_>],
    options: &RefineOptions,
    iterations: &mut usize,
) -> HypothesisFits {
    let all_members: Vec<usize> = (0..views.len()).collect();
    let all = fit_group(views, &all_members, true, options, iterations);
    let mut cameras: Vec<usize> = views.iter().map(|v| v.camera).collect();
    cameras.sort_unstable();
    cameras.dedup();
    let mut per_camera = Vec::new();
    let mut at_start = Vec::new();
    for &camera in &cameras {
        let members: Vec<usize> = (0..views.len())
            .filter(|&k| views[k].camera == camera)
            .collect();
        let fit = if cameras.len() == 1 {
            all
        } else {
            fit_group(views, &members, false, options, iterations)
        };
        at_start.push(fit.cost_at_start);
        per_camera.push((camera, members, fit));
    }
    let penalty = options.rig_parameter_penalty;
    let mut scores = vec![HypothesisScore {
        hypothesis: RigHypothesis::LidarMoved,
        parameters: N,
        cost: all.cost,
        score: all.cost + penalty * N as f64,
    }];
    if cameras.len() > 1 {
        let total_at_start: f64 = at_start.iter().sum();
        for (slot, (camera, _, fit)) in per_camera.iter().enumerate() {
            let cost = fit.cost + total_at_start - at_start[slot];
            scores.push(HypothesisScore {
                hypothesis: RigHypothesis::CameraMoved { camera: *camera },
                parameters: N,
                cost,
                score: cost + penalty * N as f64,
            });
        }
        let cost: f64 = per_camera.iter().map(|(_, _, fit)| fit.cost).sum();
        let parameters = N * cameras.len();
        scores.push(HypothesisScore {
            hypothesis: RigHypothesis::Independent,
            parameters,
            cost,
            score: cost + penalty * parameters as f64,
        });
    }
    // Stable: of equal scores, the simpler and likelier (the lidar moved) stays first.
    scores.sort_by(|a, b| a.score.total_cmp(&b.score));
    HypothesisFits {
        all,
        per_camera,
        scores,
    }
}

/// The judge of a group: the final-scale objective on the edge points in view at the start.
fn judge<'p>(
    views: &'p [PreparedView<'p>],
    members: &[usize],
    options: &RefineOptions,
) -> JudgeObjective<'p> {
    let scale = options.final_robust_scale_px();
    JudgeObjective {
        problems: members
            .iter()
            .map(|&k| {
                let view = &views[k];
                (
                    view.problem_at(&RigidTransform::IDENTITY, view.final_field(), scale),
                    view.conjugation,
                )
            })
            .collect(),
        options: *options,
    }
}

/// Owned per-view problems for judging (see [`judge`]).
struct JudgeObjective<'p> {
    problems: Vec<(Problem<'p>, Conjugation)>,
    options: RefineOptions,
}

impl JudgeObjective<'_> {
    fn cost(&self, motion: &RigidTransform) -> f64 {
        joint_objective(&self.problems, &self.options).cost(motion)
    }
}

/// The joint objective over owned per-view problems.
fn joint_objective<'p>(
    problems: &'p [(Problem<'p>, Conjugation)],
    options: &RefineOptions,
) -> JointObjective<'p> {
    JointObjective {
        views: problems.iter().map(|(p, c)| (p, c)).collect(),
        prior_sigma: options.start_prior_sigma(),
        max_rotation_rad: options.max_rotation_deg.to_radians(),
        max_translation_m: options.max_translation_m,
    }
}

/// Fits one motion to the views `members`: coarse to fine from no motion (when `coarse`), then
/// at the final scale from every candidate (no motion, each member's own motion, their mean);
/// the lowest judged objective wins.
fn fit_group(
    views: &[PreparedView<'_>],
    members: &[usize],
    coarse: bool,
    options: &RefineOptions,
    iterations: &mut usize,
) -> GroupFit {
    let own_motions: Vec<RigidTransform> = members
        .iter()
        .map(|&k| views[k].conjugation.motion_of(&views[k].own_delta))
        .collect();
    let mut candidates = vec![RigidTransform::IDENTITY];
    candidates.extend(own_motions.iter().copied());
    if own_motions.len() > 1 {
        let mut mean = ZERO6;
        for m in &own_motions {
            linalg::add_scaled(&mut mean, &params_of(m), 1.0 / own_motions.len() as f64);
        }
        candidates.push(pose_of(&mean));
    }
    if coarse {
        let mut motion = RigidTransform::IDENTITY;
        let [coarse_scales @ .., _] = options.robust_scales_px;
        for scale in coarse_scales {
            let maps: Vec<Option<SoftEdgeMaps>> = members
                .iter()
                .map(|&k| views[k].problem.soft_edge_maps(scale))
                .collect();
            let field_of =
                |slot: usize| views[members[slot]].problem.edge_field(maps[slot].as_ref());
            motion = joint_step(views, members, motion, field_of, scale, options, iterations);
        }
        candidates.push(motion);
    }
    let scale = options.final_robust_scale_px();
    let finals: Vec<RigidTransform> = candidates
        .iter()
        .map(|&from| {
            let mut motion = from;
            // Twice: the points in view and visible are chosen again where the first run ended.
            for _round in 0..2 {
                let field_of = |slot: usize| views[members[slot]].final_field();
                motion = joint_step(views, members, motion, field_of, scale, options, iterations);
            }
            motion
        })
        .collect();
    let judge = judge(views, members, options);
    let mut best = (f64::INFINITY, RigidTransform::IDENTITY);
    for motion in finals {
        let cost = judge.cost(&motion);
        if cost < best.0 {
            best = (cost, motion);
        }
    }
    let (cost, motion) = best;
    GroupFit {
        motion,
        cost,
        cost_at_start: judge.cost(&RigidTransform::IDENTITY),
        covariance: group_covariance(views, members, &motion, &own_motions, options),
    }
}

/// One Levenberg–Marquardt run of the joint objective of `members` from `motion`, their edge
/// points chosen there; `field_of(slot)` is the edge field of `members[slot]`.
fn joint_step<'v>(
    views: &'v [PreparedView<'_>],
    members: &[usize],
    motion: RigidTransform,
    field_of: impl Fn(usize) -> EdgeField<'v>,
    robust_scale_px: f64,
    options: &RefineOptions,
    iterations: &mut usize,
) -> RigidTransform {
    let problems: Vec<(Problem<'_>, Conjugation)> = members
        .iter()
        .enumerate()
        .map(|(slot, &k)| {
            let view = &views[k];
            (
                view.problem_at(&motion, field_of(slot), robust_scale_px),
                view.conjugation,
            )
        })
        .collect();
    let m = minimise(
        &joint_objective(&problems, options),
        motion,
        &[true; N],
        &options.solver,
        options.solver.max_iterations,
    );
    *iterations += m.iterations;
    m.delta
}

/// The motion's covariance: the scene's information (each member's, as one camera measures it,
/// carried to the lidar frame) with the prior, widened by the scatter of the members' own
/// rotations about the joint one (on real scans each camera's own minimum lies a median 1° from
/// the truth, and the joint one about half that: the information alone covers far less).
fn group_covariance(
    views: &[PreparedView<'_>],
    members: &[usize],
    motion: &RigidTransform,
    own_motions: &[RigidTransform],
    options: &RefineOptions,
) -> Mat6 {
    let scale = options.final_robust_scale_px();
    let mut information = ZERO66;
    for &k in members {
        let view = &views[k];
        let problem = view.problem_at(motion, view.final_field(), scale);
        let delta = view.conjugation.delta_of(motion);
        let mut stats = RefineStats::default();
        let evidence = scene_evidence(&view.problem, &problem, &delta, options, &mut stats);
        information = linalg::add(
            &information,
            &congruence(&view.conjugation.adjoint, &evidence.information),
        );
    }
    let prior = options.start_prior_sigma();
    for i in 0..N {
        information[i][i] += 1.0 / (prior[i] * prior[i]);
    }
    let mut covariance = linalg::pseudo_inverse_sym(&information, ZERO_EIGENVALUE);
    if own_motions.len() > 1 {
        let joint = motion.rotation_vector_rad();
        let n = own_motions.len() as f64;
        for own in own_motions {
            let d = own.rotation_vector_rad() - joint;
            let d = [d.x, d.y, d.z];
            for i in 0..3 {
                for j in 0..3 {
                    // The squared standard error of the views' mean: each view's own minimum
                    // carries its scene's bias, and the joint one their average.
                    covariance[i][j] += d[i] * d[j] / (n * (n - 1.0));
                }
            }
        }
    }
    covariance
}

/// Runs independent pieces of work. `shared` starts no threads itself (it builds for wasm32
/// and does no IO); a caller with threads passes its own, and [`Sequential`] runs them in turn.
pub trait Parallel: Sync {
    /// Calls `work(0)`, …, `work(count − 1)`, in any order and on any threads, and returns
    /// when all have returned.
    fn run(&self, count: usize, work: &(dyn Fn(usize) + Sync));
}

/// One piece after another, on the caller's thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sequential;

impl Parallel for Sequential {
    fn run(&self, count: usize, work: &(dyn Fn(usize) + Sync)) {
        for k in 0..count {
            work(k);
        }
    }
}

/// `f` over `items` through `parallel`, in order (an item `parallel` skipped runs here).
fn map_parallel<T: Sync, R: Send>(
    items: &[T],
    parallel: &dyn Parallel,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let slots: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
    parallel.run(items.len(), &|k| {
        if let (Some(item), Some(slot)) = (items.get(k), slots.get(k)) {
            let result = f(item);
            if let Ok(mut slot) = slot.lock() {
                *slot = Some(result);
            }
        }
    });
    slots
        .into_iter()
        .zip(items)
        .map(|(slot, item)| slot.into_inner().ok().flatten().unwrap_or_else(|| f(item)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::refine::solver::apply_step;

    /// `S · Exp(ξ) · S⁻¹ ≈ Exp(Ad(S) ξ)` for a small step: the adjoint the joint model uses.
    #[test]
    fn a_lidar_step_is_the_adjoint_step_of_the_view() {
        let start = RigidTransform::from_rotation_vector(
            glam::DVec3::new(0.3, -1.2, 0.4),
            glam::DVec3::new(0.8, -0.5, 1.7),
        );
        let c = Conjugation::of(start);
        let xi: Vec6 = [1e-6, -2e-6, 3e-6, 2e-6, 1e-6, -1e-6];
        let exact = c.delta_of(&pose_of(&xi));
        let predicted = apply_step(&RigidTransform::IDENTITY, &linalg::mul_vec(&c.adjoint, &xi));
        let (rotation_rad, translation_m) = exact.distance_to(&predicted);
        assert!(rotation_rad < 1e-10, "rotation off by {rotation_rad}");
        assert!(translation_m < 1e-10, "translation off by {translation_m}");
        // And back: the motion a view's state implies.
        let back = c.motion_of(&exact);
        let (r, t) = back.distance_to(&pose_of(&xi));
        assert!(r < 1e-12 && t < 1e-12);
    }
}
