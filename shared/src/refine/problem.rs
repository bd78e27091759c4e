//! The per-camera problem: one image's edges, the lidar's edges and cloud in the start camera
//! frame, the anchors and the intensity term, and the objective ([`Problem`]) they make at a pose.
//!
//! Everything here depends on one camera alone; the search ([`super::search`]) and the fusion
//! and verdict ([`super::fusion`], [`super::verdict`]) only ask it for objectives. A joint
//! refinement of several cameras (or scans) sharing one lidar motion sums these per-camera
//! objectives.

use std::collections::BTreeMap;

use glam::{DVec2, DVec3};

use super::image::{EdgeLevel, SoftEdgeMaps, channel_of_normal, edge_level};
use super::nid::NidTerm;
use super::solver::{AnchorTerm, EdgeField, EdgeSample, NidPart, Problem};
use super::verdict::Refusal;
use super::visibility::ZBuffer;
use super::{EdgeMatching, LidarEdges, RefineInput, RefineOptions, RefineStats, lidar_edges};
use crate::camera::CameraModel;
use crate::linalg::Vec6;
use crate::pose::RigidTransform;
use crate::protocol::Anchor;
use crate::scan::PointCloud;

/// A projected edge normal shorter than this (squared pixels) has no direction: the edge is
/// seen end-on.
const MIN_NORMAL_LENGTH_SQUARED_PX2: f64 = 1e-12;

/// Floor of an anchor's reprojection σ, pixels, so that anchors of zero σ (both
/// [`RefineOptions::anchor_sigma_px`] and [`RefineOptions::anchor_sigma_m`] 0) stay finite.
const MIN_ANCHOR_SIGMA_PX: f64 = 1e-3;

/// A lidar edge in the start camera frame.
#[derive(Debug, Clone, Copy)]
struct PreparedEdge {
    q: DVec3,
    tangent: Option<DVec3>,
    probe: DVec3,
    weight: f64,
}

/// One camera's problem, prepared once: what every stage of the search and the uncertainty
/// evaluate objectives on.
pub(super) struct CameraProblem<'a> {
    /// The image's edges and distance maps (the working resolution).
    pub level: EdgeLevel,
    /// The whole cloud in the start camera frame (for the occlusion test).
    cloud: Vec<DVec3>,
    /// The lidar's edges in the start camera frame.
    edges: Vec<PreparedEdge>,
    /// The person's anchors in the start camera frame.
    anchors: Vec<AnchorTerm>,
    /// The full-resolution camera (the anchors' pixels are in it).
    camera: &'a CameraModel,
    options: &'a RefineOptions,
    /// Standard deviations of the start prior: rotation (rad) ×3, translation (m) ×3.
    pub prior_sigma: Vec6,
    /// The lidar's angular step (the larger of azimuth and elevation), radians: it sizes the
    /// occlusion test's cells.
    angular_step_rad: f64,
    /// The intensity term, built at the start.
    pub nid: Option<NidTerm>,
}

impl<'a> CameraProblem<'a> {
    /// Finds the image's and the lidar's edges and moves everything into the start camera frame.
    /// Refuses when the image does not fit the camera model or has no edges; fills the counts of
    /// `stats` it knows by then.
    pub(super) fn prepare(
        input: &RefineInput<'a>,
        options: &'a RefineOptions,
        stats: &mut RefineStats,
    ) -> Result<Self, Refusal> {
        let camera = input.camera;
        if input.image.width != camera.width || input.image.height != camera.height {
            return Err(Refusal::new(format!(
                "the image is {}×{} but the camera model is {}×{}",
                input.image.width, input.image.height, camera.width, camera.height
            )));
        }
        let level = edge_level(input.image, camera, &options.edges);
        let lidar = lidar_edges(input.cloud, &options.lidar);
        *stats = RefineStats {
            lidar_edges: lidar.edges.len(),
            image_edge_pixels: level.num_edge_pixels,
            stages: options.robust_scales_px.len(),
            consistency_ratio: 1.0,
            ..RefineStats::default()
        };
        if stats.image_edge_pixels == 0 {
            return Err(Refusal::new(
                "the image has no edges (flat or featureless)".to_owned(),
            ));
        }
        let start = input.start;
        let cloud = cloud_in(&start, input.cloud);
        let edges = edges_in(&start, &lidar);
        let anchors = anchor_terms(&start, input.anchors, camera, options);
        let angular_step_rad = lidar.azimuth_step_rad.max(lidar.elevation_step_rad);
        let nid = (options.nid_weight > 0.0)
            .then(|| intensity_term(&cloud, input.cloud, &level, angular_step_rad, options))
            .flatten();
        Ok(Self {
            level,
            cloud,
            edges,
            anchors,
            camera,
            options,
            prior_sigma: options.start_prior_sigma(),
            angular_step_rad,
            nid,
        })
    }

    /// Blurred edge maps at `robust_scale_px` when the edges are matched softly
    /// ([`EdgeMatching::Soft`]), else none (the nearest-edge lines need none).
    pub(super) fn soft_edge_maps(&self, robust_scale_px: f64) -> Option<SoftEdgeMaps> {
        (self.options.matching == EdgeMatching::Soft).then(|| {
            SoftEdgeMaps::build(
                &self.level,
                robust_scale_px,
                f64::from(self.options.edges.max_distance_px),
            )
        })
    }

    /// What edge distances are measured on: `maps` when given, else the lines through the
    /// nearest edges.
    pub(super) fn edge_field<'b>(&'b self, maps: Option<&'b SoftEdgeMaps>) -> EdgeField<'b> {
        match maps {
            Some(m) => EdgeField::Soft(m),
            None => EdgeField::Lines(&self.level),
        }
    }

    /// The objective with the edge points that are in view and visible at `delta`.
    pub(super) fn problem<'b>(
        &'b self,
        delta: &RigidTransform,
        field: EdgeField<'b>,
        robust_scale_px: f64,
    ) -> Problem<'b> {
        let level = &self.level;
        let samples = self.samples(delta);
        let inflation = correlation_inflation(&samples);
        let sigma_px =
            (self.options.edge_sigma_px * level.scale).max(self.options.min_edge_sigma_px);
        Problem {
            level,
            field,
            samples,
            anchors: &self.anchors,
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

    /// The edge points in view and visible from the camera at `delta`, weighted for clutter and
    /// so that no image block weighs more than one.
    fn samples(&self, delta: &RigidTransform) -> Vec<EdgeSample> {
        let level = &self.level;
        let camera = &level.camera;
        let focal = camera.fx.max(camera.fy);
        let cell_px = occlusion_cell_px(focal, self.angular_step_rad, self.options);
        let moved: Vec<DVec3> = self
            .cloud
            .iter()
            .map(|q| delta.transform_point(*q))
            .collect();
        let zbuffer = ZBuffer::build(moved.iter(), camera, cell_px);
        let block_px = (self.options.block_px * level.scale).max(self.options.min_block_px);
        let blocks_per_row = (f64::from(camera.width) / block_px).ceil() as u32 + 1;
        let max_dead_zone_px = self.options.final_robust_scale_px();
        let mut samples = Vec::with_capacity(self.edges.len() / 4);
        for e in &self.edges {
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
            let Some(normal) =
                normal.filter(|n| n.length_squared() > MIN_NORMAL_LENGTH_SQUARED_PX2)
            else {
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
        let mut per_block: BTreeMap<u32, f64> = BTreeMap::new();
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
}

/// Total weight over the number of independent blocks (each block counts at most once): how
/// many edge points count as one independent measurement.
pub(super) fn correlation_inflation(samples: &[EdgeSample]) -> f64 {
    let mut per_block: BTreeMap<u32, f64> = BTreeMap::new();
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

/// Side of the occlusion z-buffer's cells, pixels: [`RefineOptions::occlusion_cell_steps`] lidar
/// angular steps at the focal length `focal_px`, at least
/// [`RefineOptions::min_occlusion_cell_px`].
fn occlusion_cell_px(focal_px: f64, angular_step_rad: f64, options: &RefineOptions) -> f64 {
    (options.occlusion_cell_steps * focal_px * angular_step_rad).max(options.min_occlusion_cell_px)
}

/// The cloud's points in the start camera frame.
fn cloud_in(start: &RigidTransform, cloud: &PointCloud) -> Vec<DVec3> {
    cloud
        .positions_m
        .iter()
        .map(|p| {
            start.transform_point(DVec3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ))
        })
        .collect()
}

/// The lidar's edges in the start camera frame.
fn edges_in(start: &RigidTransform, lidar: &LidarEdges) -> Vec<PreparedEdge> {
    lidar
        .edges
        .iter()
        .map(|e| PreparedEdge {
            q: start.transform_point(e.point_in_lidar),
            tangent: e.tangent_in_lidar.map(|t| start.transform_vector(t)),
            probe: start.transform_vector(e.probe_in_lidar),
            weight: e.weight,
        })
        .collect()
}

/// The anchors in the start camera frame, each with the standard deviation of its
/// reprojection: the pick's pixel error and its 3D point's error as seen from the camera.
fn anchor_terms(
    start: &RigidTransform,
    anchors: &[Anchor],
    camera: &CameraModel,
    options: &RefineOptions,
) -> Vec<AnchorTerm> {
    anchors
        .iter()
        .map(|a| {
            let q = start.transform_point(DVec3::from_array(a.point_in_lidar));
            let depth = q.z.max(options.anchor_min_depth_m);
            let surface_px = camera.fx.max(camera.fy) * options.anchor_sigma_m / depth;
            AnchorTerm {
                q,
                pixel: DVec2::from_array(a.pixel),
                sigma_px: options
                    .anchor_sigma_px
                    .hypot(surface_px)
                    .max(MIN_ANCHOR_SIGMA_PX),
            }
        })
        .collect()
}

/// The intensity term on the points visible at the start, or `None` when the cloud has no
/// usable reflectance.
fn intensity_term(
    cloud_in_start: &[DVec3],
    cloud: &PointCloud,
    level: &EdgeLevel,
    angular_step_rad: f64,
    options: &RefineOptions,
) -> Option<NidTerm> {
    let focal = level.camera.fx.max(level.camera.fy);
    let zbuffer = ZBuffer::build(
        cloud_in_start.iter(),
        &level.camera,
        occlusion_cell_px(focal, angular_step_rad, options),
    );
    NidTerm::build(
        cloud_in_start,
        cloud.intensities.as_deref(),
        level,
        &RigidTransform::IDENTITY,
        &zbuffer,
        options,
    )
}
