//! The refinement's tuning.

use serde::{Deserialize, Serialize};

use super::solver::FreeMask;
use super::{EdgeParams, LidarEdgeParams};
use crate::linalg::Vec6;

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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineOptions {
    /// Image edges and distance maps.
    pub edges: EdgeParams,
    /// How lidar edges are compared with image edges.
    pub matching: EdgeMatching,
    /// Lidar edges.
    pub lidar: LidarEdgeParams,
    /// The Levenberg–Marquardt minimisations.
    pub solver: SolverOptions,
    /// Assumed standard deviation of the start's rotation, per axis, degrees.
    pub start_rotation_sigma_deg: f64,
    /// Assumed standard deviation of the start's translation, per axis, metres.
    pub start_translation_sigma_m: f64,
    /// The search never turns further than this from the start, degrees.
    pub max_rotation_deg: f64,
    /// The search never moves further than this from the start, metres.
    pub max_translation_m: f64,
    /// A result beyond this fraction of the search bound (rotation or translation) lies on it:
    /// the bound, not the scene, stopped the search there, and the refinement refuses.
    pub bound_fraction: f64,
    /// Standard deviation of an anchor's pixel, pixels.
    pub anchor_sigma_px: f64,
    /// Standard deviation of an anchor's 3D point, metres.
    pub anchor_sigma_m: f64,
    /// An anchor's 3D error is projected as if it were at least this far in front of the
    /// camera, metres (a point at or behind the camera would make its pixel error unbounded).
    pub anchor_min_depth_m: f64,
    /// Standard deviation of an edge point's distance to its image edge, full-resolution pixels.
    pub edge_sigma_px: f64,
    /// Floor of that standard deviation once scaled to the working image (halved for wide
    /// images), its pixels.
    pub min_edge_sigma_px: f64,
    /// Floor of the residual standard deviation measured at the optimum, pixels of the working
    /// image, so that a near-perfect fit does not claim an unbounded precision.
    pub min_residual_sigma_px: f64,
    /// Scales of the Geman–McClure loss, one per stage, coarse to fine, pixels of the working
    /// image (the last one also decides the uncertainty).
    pub robust_scales_px: [f64; 3],
    /// Edge density (fraction of edge pixels around a point) at which an edge point's weight is
    /// halved; the weight falls as `1 / (1 + (density / this)²)`.
    pub clutter_density: f64,
    /// Side of the image blocks that count as one independent measurement and that the
    /// bootstrap resamples, full-resolution pixels.
    pub block_px: f64,
    /// Those blocks are at least this wide in the working image, its pixels.
    pub min_block_px: f64,
    /// Side of the occlusion test's z-buffer cells, in the lidar's angular steps (the larger of
    /// azimuth and elevation) as projected into the working image.
    pub occlusion_cell_steps: f64,
    /// Those cells are at least this wide, pixels of the working image.
    pub min_occlusion_cell_px: f64,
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
    /// Rounds of the intensity term's grid: each after the first is centred at the best so far,
    /// its step the previous step over the previous half steps.
    pub nid_grid_rounds: usize,
    /// Steps on each side of the centre in the intensity term's rounds after the first.
    pub nid_grid_refine_half_steps: i32,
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
    /// No intensity term with fewer points visible at the start (too few to fill its histogram).
    pub nid_min_points: usize,
    /// The intensity term counts as uninformative (NID 1) at a pose where fewer of its points
    /// land on the image.
    pub nid_min_points_in_view: usize,
    /// Refuse with fewer lidar edge points in view.
    pub min_edges_in_view: usize,
    /// A rig's joint refinement (`refine_joint`) scores each hypothesis of what moved by its
    /// objective (a negative log-likelihood) plus this much per free parameter: 1 is Akaike's
    /// criterion; more asks more evidence before believing that the cameras moved apart. Chosen
    /// leaving one rig out (`docs/accuracy.md`): each camera's own objective is biased by about
    /// 1° on real scans, which the likelihood does not know, so freeing every camera always fits
    /// better by far more than Akaike's penalty.
    pub rig_parameter_penalty: f64,
    /// Probability that the reported [`Uncertainty`](crate::protocol::Uncertainty) radii hold.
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
            solver: SolverOptions::default(),
            start_rotation_sigma_deg: 1.0,
            start_translation_sigma_m: 0.1,
            max_rotation_deg: 3.0,
            max_translation_m: 0.3,
            bound_fraction: 0.95,
            anchor_sigma_px: 2.0,
            anchor_sigma_m: 0.03,
            anchor_min_depth_m: 0.5,
            edge_sigma_px: 1.0,
            min_edge_sigma_px: 0.5,
            min_residual_sigma_px: 0.5,
            robust_scales_px: [8.0, 4.0, 2.0],
            clutter_density: 0.1,
            block_px: 24.0,
            min_block_px: 4.0,
            occlusion_cell_steps: 0.6,
            min_occlusion_cell_px: 1.5,
            held_axes: [false, false, false, false, false, true],
            multi_start_deg: 0.0,
            cross_check: true,
            model_rotation_sigma_deg: 0.25,
            model_translation_sigma_m: 0.04,
            min_information: 4.0,
            nid_weight: 5000.0,
            nid_grid_step_deg: 0.3,
            nid_grid_half_steps: 5,
            nid_grid_rounds: 2,
            nid_grid_refine_half_steps: 2,
            fine_grid_step_deg: 0.25,
            fine_grid_half_steps: 4,
            fine_grid_translation_m: 0.06,
            fine_grid_keep: 3,
            rival_minima: true,
            sampling_gap_dead_zone: 0.5,
            nid_max_points: 5000,
            nid_min_points: 500,
            nid_min_points_in_view: 100,
            min_edges_in_view: 60,
            rig_parameter_penalty: 20.0,
            confidence: 0.9,
            seed: 0,
        }
    }
}

/// Settings of the Levenberg–Marquardt minimisations (the damping `λ` scales the Hessian's
/// diagonal).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverOptions {
    /// Iterations of each minimisation of the search (each start per stage, each fine-grid pose)
    /// and of the re-solve with held axes.
    pub max_iterations: usize,
    /// Iterations of each of the cross-check's two minimisations (edges alone, intensity alone).
    pub cross_check_max_iterations: usize,
    /// `λ` at the start of a minimisation.
    pub initial_damping: f64,
    /// `λ` is divided by this after a step that lowers the cost.
    pub damping_decrease: f64,
    /// `λ` is multiplied by this after a step that does not.
    pub damping_increase: f64,
    /// `λ` is multiplied by this when the damped system cannot be solved.
    pub singular_damping_increase: f64,
    /// `λ` never falls below this.
    pub min_damping: f64,
    /// A minimisation gives up once `λ` exceeds this (no step lowers the cost).
    pub max_damping: f64,
    /// Converged after a step shorter than this in rotation, radians, and than
    /// [`Self::converged_translation_step_m`] in translation.
    pub converged_rotation_step_rad: f64,
    /// See [`Self::converged_rotation_step_rad`], metres.
    pub converged_translation_step_m: f64,
    /// Converged after a step that lowers the cost by less than this fraction of it (of 1 for
    /// costs below 1).
    pub converged_relative_decrease: f64,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            max_iterations: 40,
            cross_check_max_iterations: 30,
            initial_damping: 1e-3,
            damping_decrease: 3.0,
            damping_increase: 4.0,
            singular_damping_increase: 10.0,
            min_damping: 1e-9,
            max_damping: 1e8,
            converged_rotation_step_rad: 2e-6,
            converged_translation_step_m: 2e-5,
            converged_relative_decrease: 1e-9,
        }
    }
}

impl RefineOptions {
    /// The last (finest) robust scale: the one that judges the candidates and decides the
    /// uncertainty.
    pub(super) fn final_robust_scale_px(&self) -> f64 {
        let [.., last] = self.robust_scales_px;
        last
    }

    /// Standard deviations of the start prior: rotation (radians) ×3, translation (metres) ×3.
    pub(super) fn start_prior_sigma(&self) -> Vec6 {
        let r = self.start_rotation_sigma_deg.to_radians();
        let t = self.start_translation_sigma_m;
        [r, r, r, t, t, t]
    }

    /// The axes the options let the search move (all but [`Self::held_axes`]).
    pub(super) fn refined_axes(&self) -> FreeMask {
        std::array::from_fn(|i| !self.held_axes[i])
    }
}
