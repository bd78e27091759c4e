//! The accuracy study's pure parts (the paper's evaluation, §4): the error of an extrinsic
//! against the truth, perturbed starts, a simulated operator that pins anchors, and summary
//! statistics. The driver that reads scans and runs the anchor solver and the refinement is
//! `xrcal eval` in the server.
//!
//! **Error.** `E = estimate · truth⁻¹` maps the true camera frame into the estimated one; its
//! translation is reported in camera axes (x right, y down, z forward) and its rotation as the
//! components of its rotation vector, i.e. the angles about the camera x, y and z axes (for errors
//! of a few degrees these equal any Euler-angle convention to within 0.1 %).
//!
//! **Simulated operator** ([`OperatorModel`]): the person starts from the scan's wrong guess and
//! first aligns the image by hand, reaching the truth up to a hand-alignment error (per axis,
//! Gaussian: trained 0.3° / 5 cm, novice 0.8° / 12 cm, about the paper's trained user and a
//! beginner). Then they pin 2–4 anchors (uniformly drawn) at distinctive points: depth-edge
//! points of the cloud (corners, pole sides, the tops of cars) that the camera sees, between 3 and
//! 40 m away, spread over the image (farthest-point sampling in the image from a random first
//! pick). Each pick is the true correspondence plus noise: the pixel by a Gaussian of
//! `pick_sigma_px` per image axis (trained 1.5 px, novice 4 px), the surface point by a Gaussian
//! of `surface_sigma_m` per axis (trained 2 cm, novice 5 cm). The anchor solver then turns the
//! hand-aligned pose and the anchors into the pose the refinement starts from. When that pose
//! jumps visibly from the hand alignment (trained: more than 1° or 25 cm; novice: 2° or 50 cm),
//! the person removes the pins and picks again (trained up to 3 sets, novice 2; the last set is
//! kept whatever it gives). The truth is used only to place the true correspondences.

use glam::{DQuat, DVec2, DVec3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::CameraModel;
use crate::pose::RigidTransform;
use crate::protocol::Anchor;
use crate::refine::visibility::ZBuffer;
use crate::refine::{EdgeKind, LidarEdgeParams, lidar_edges};
use crate::scan::PointCloud;
use crate::synth::{random_unit_vector, standard_normal};

/// The error of an estimate against the truth, in the true camera's axes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseError {
    /// Translation error along camera x (right), metres.
    pub tx_m: f64,
    /// Along camera y (down), metres.
    pub ty_m: f64,
    /// Along camera z (forward), metres.
    pub tz_m: f64,
    /// Rotation error about camera x, degrees.
    pub rx_deg: f64,
    /// About camera y, degrees.
    pub ry_deg: f64,
    /// About camera z, degrees.
    pub rz_deg: f64,
}

impl PoseError {
    /// `E = estimate · truth⁻¹`, decomposed (see the module documentation).
    pub fn between(estimate: &RigidTransform, truth: &RigidTransform) -> Self {
        let e = estimate.compose(&truth.inverse());
        let w = e.rotation_vector_rad();
        Self {
            tx_m: e.translation_m.x,
            ty_m: e.translation_m.y,
            tz_m: e.translation_m.z,
            rx_deg: w.x.to_degrees(),
            ry_deg: w.y.to_degrees(),
            rz_deg: w.z.to_degrees(),
        }
    }

    /// The six components: tx, ty, tz (m), rx, ry, rz (deg).
    pub fn components(&self) -> [f64; 6] {
        [
            self.tx_m,
            self.ty_m,
            self.tz_m,
            self.rx_deg,
            self.ry_deg,
            self.rz_deg,
        ]
    }

    /// Rotation angle of the error, degrees.
    pub fn rotation_deg(&self) -> f64 {
        DVec3::new(self.rx_deg, self.ry_deg, self.rz_deg).length()
    }

    /// Length of the translation error, metres.
    pub fn translation_m(&self) -> f64 {
        DVec3::new(self.tx_m, self.ty_m, self.tz_m).length()
    }
}

/// A start exactly `rotation_deg` and `translation_m` from the truth (error `E = start · truth⁻¹`
/// a rotation about a random axis and a translation in a random direction, camera axes).
pub fn perturbed_start(
    truth: &RigidTransform,
    rotation_deg: f64,
    translation_m: f64,
    seed: u64,
) -> RigidTransform {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let axis = random_unit_vector(&mut rng);
    let direction = random_unit_vector(&mut rng);
    let error = RigidTransform::new(
        DQuat::from_axis_angle(axis, rotation_deg.to_radians()),
        direction * translation_m,
    );
    error.compose(truth)
}

/// A start whose error has Gaussian components: `rotation_sigma_deg` per camera axis (rotation
/// vector) and `translation_sigma_m` per axis.
pub fn gaussian_start(
    truth: &RigidTransform,
    rotation_sigma_deg: f64,
    translation_sigma_m: f64,
    rng: &mut ChaCha8Rng,
) -> RigidTransform {
    let w = DVec3::new(
        standard_normal(rng),
        standard_normal(rng),
        standard_normal(rng),
    ) * rotation_sigma_deg.to_radians();
    let t = DVec3::new(
        standard_normal(rng),
        standard_normal(rng),
        standard_normal(rng),
    ) * translation_sigma_m;
    RigidTransform::from_rotation_vector(w, t).compose(truth)
}

/// How a simulated person aligns and picks (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatorModel {
    /// Hand alignment error before pinning, per rotation axis, degrees.
    pub manual_rotation_sigma_deg: f64,
    /// Hand alignment error before pinning, per translation axis, metres.
    pub manual_translation_sigma_m: f64,
    /// Pixel pick noise per image axis, pixels.
    pub pick_sigma_px: f64,
    /// Surface pick noise per axis, metres.
    pub surface_sigma_m: f64,
    /// Fewest anchors pinned.
    pub min_anchors: usize,
    /// Most anchors pinned.
    pub max_anchors: usize,
    /// When the solved pose jumps further than this from the hand alignment (degrees), the
    /// person sees the image jump, removes the pins and picks again.
    pub max_jump_deg: f64,
    /// See `max_jump_deg`, metres.
    pub max_jump_m: f64,
    /// Picks at most this many anchor sets; the last one stays whatever it gives.
    pub max_attempts: usize,
}

impl OperatorModel {
    /// A trained person.
    pub fn trained() -> Self {
        Self {
            manual_rotation_sigma_deg: 0.3,
            manual_translation_sigma_m: 0.05,
            pick_sigma_px: 1.5,
            surface_sigma_m: 0.02,
            min_anchors: 2,
            max_anchors: 4,
            max_jump_deg: 1.0,
            max_jump_m: 0.25,
            max_attempts: 3,
        }
    }

    /// A beginner.
    pub fn novice() -> Self {
        Self {
            manual_rotation_sigma_deg: 0.8,
            manual_translation_sigma_m: 0.12,
            pick_sigma_px: 4.0,
            surface_sigma_m: 0.05,
            min_anchors: 2,
            max_anchors: 4,
            max_jump_deg: 2.0,
            max_jump_m: 0.5,
            max_attempts: 2,
        }
    }
}

/// What the simulated person did.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedOperator {
    /// The hand-aligned pose before the anchors were solved.
    pub hand_aligned: RigidTransform,
    /// The anchors pinned.
    pub anchors: Vec<Anchor>,
}

/// Lidar points a person would pick: depth-edge points the camera sees at the true pose, 3–40 m
/// away, at least 5 % of the image size inside the image; `(point_in_lidar, true pixel)`.
pub fn anchor_candidates(
    cloud: &PointCloud,
    camera: &CameraModel,
    truth: &RigidTransform,
) -> Vec<(DVec3, DVec2)> {
    let edges = lidar_edges(cloud, &LidarEdgeParams::default());
    let in_camera: Vec<DVec3> = cloud
        .positions_m
        .iter()
        .map(|p| {
            truth.transform_point(DVec3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ))
        })
        .collect();
    let focal = camera.fx.max(camera.fy);
    let step = edges.azimuth_step_rad.max(edges.elevation_step_rad);
    let zbuffer = ZBuffer::build(in_camera.iter(), camera, (0.6 * focal * step).max(1.5));
    let margin_u = 0.05 * f64::from(camera.width);
    let margin_v = 0.05 * f64::from(camera.height);
    edges
        .edges
        .iter()
        .filter(|e| e.kind != EdgeKind::Intensity && e.tangent_in_lidar.is_some())
        .filter_map(|e| {
            let p = truth.transform_point(e.point_in_lidar);
            let range = p.length();
            if !(3.0..=40.0).contains(&range) {
                return None;
            }
            let uv = camera.project(p)?;
            let is_inside = uv.x >= margin_u
                && uv.y >= margin_v
                && uv.x <= f64::from(camera.width) - margin_u
                && uv.y <= f64::from(camera.height) - margin_v;
            (is_inside && zbuffer.is_visible(uv, range)).then_some((e.point_in_lidar, uv))
        })
        .collect()
}

/// Simulates a session for one seed: the hand alignment, then anchor picks solved by `solve`
/// (the anchor solver: hand-aligned pose and anchors → pose), picked again while the solved pose
/// jumps more than the person would accept (see [`OperatorModel::max_jump_deg`]). Returns what
/// the person did and the pose they ended with.
pub fn simulate_session(
    candidates: &[(DVec3, DVec2)],
    truth: &RigidTransform,
    model: &OperatorModel,
    seed: u64,
    solve: impl Fn(&RigidTransform, &[Anchor]) -> RigidTransform,
) -> (SimulatedOperator, RigidTransform) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let hand_aligned = gaussian_start(
        truth,
        model.manual_rotation_sigma_deg,
        model.manual_translation_sigma_m,
        &mut rng,
    );
    let mut attempt = 0;
    loop {
        attempt += 1;
        let anchors = pick_anchors(candidates, truth, model, &mut rng);
        let solved = solve(&hand_aligned, &anchors);
        let (jump_rad, jump_m) = hand_aligned.distance_to(&solved);
        let is_acceptable =
            jump_rad.to_degrees() <= model.max_jump_deg && jump_m <= model.max_jump_m;
        if is_acceptable || attempt >= model.max_attempts.max(1) {
            return (
                SimulatedOperator {
                    hand_aligned,
                    anchors,
                },
                solved,
            );
        }
    }
}

/// Simulates a person's hand alignment and one set of anchor picks for one seed (no anchor
/// solver involved). Fewer anchors than asked when the scene offers fewer candidates.
pub fn simulate_operator(
    candidates: &[(DVec3, DVec2)],
    truth: &RigidTransform,
    model: &OperatorModel,
    seed: u64,
) -> SimulatedOperator {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let hand_aligned = gaussian_start(
        truth,
        model.manual_rotation_sigma_deg,
        model.manual_translation_sigma_m,
        &mut rng,
    );
    let anchors = pick_anchors(candidates, truth, model, &mut rng);
    SimulatedOperator {
        hand_aligned,
        anchors,
    }
}

/// 2–4 picks (see the module documentation).
fn pick_anchors(
    candidates: &[(DVec3, DVec2)],
    _truth: &RigidTransform,
    model: &OperatorModel,
    rng: &mut ChaCha8Rng,
) -> Vec<Anchor> {
    let lo = model.min_anchors.min(model.max_anchors);
    let hi = model.max_anchors.max(lo);
    let wanted = rng.random_range(lo..=hi).min(candidates.len());
    let mut chosen: Vec<usize> = Vec::with_capacity(wanted);
    if wanted > 0 {
        chosen.push(rng.random_range(0..candidates.len()));
    }
    while chosen.len() < wanted {
        // Farthest from those already chosen, in the image.
        let next = (0..candidates.len())
            .filter(|i| !chosen.contains(i))
            .max_by(|&a, &b| {
                let d = |i: usize| {
                    chosen
                        .iter()
                        .map(|&c| candidates[i].1.distance(candidates[c].1))
                        .fold(f64::INFINITY, f64::min)
                };
                d(a).total_cmp(&d(b))
            });
        match next {
            Some(n) => chosen.push(n),
            None => break,
        }
    }
    chosen
        .iter()
        .enumerate()
        .map(|(k, &i)| {
            let (point, pixel) = candidates[i];
            let pixel_noise =
                DVec2::new(standard_normal(rng), standard_normal(rng)) * model.pick_sigma_px;
            let surface_noise = DVec3::new(
                standard_normal(rng),
                standard_normal(rng),
                standard_normal(rng),
            ) * model.surface_sigma_m;
            Anchor {
                id: format!("a{k}"),
                point_in_lidar: (point + surface_noise).to_array(),
                pixel: (pixel + pixel_noise).to_array(),
            }
        })
        .collect()
}

/// Mean and (sample) standard deviation.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (n − 1); 0 for fewer than two values.
    pub std: f64,
}

impl MeanStd {
    /// Of a set of values.
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self::default();
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Self { mean, std }
    }
}

/// The paper's table for one set of results: per-axis mean and standard deviation, and the
/// medians of the error magnitudes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    /// Number of results.
    pub count: usize,
    /// Translation along x, m.
    pub tx_m: MeanStd,
    /// Along y, m.
    pub ty_m: MeanStd,
    /// Along z, m.
    pub tz_m: MeanStd,
    /// Rotation about x, deg.
    pub rx_deg: MeanStd,
    /// About y, deg.
    pub ry_deg: MeanStd,
    /// About z, deg.
    pub rz_deg: MeanStd,
    /// Median rotation angle, deg.
    pub median_rotation_deg: f64,
    /// Median translation length, m.
    pub median_translation_m: f64,
}

impl ErrorSummary {
    /// Of a set of errors.
    pub fn of(errors: &[PoseError]) -> Self {
        let component = |k: usize| {
            let values: Vec<f64> = errors.iter().map(|e| e.components()[k]).collect();
            MeanStd::of(&values)
        };
        let mut rotations: Vec<f64> = errors.iter().map(PoseError::rotation_deg).collect();
        let mut translations: Vec<f64> = errors.iter().map(PoseError::translation_m).collect();
        Self {
            count: errors.len(),
            tx_m: component(0),
            ty_m: component(1),
            tz_m: component(2),
            rx_deg: component(3),
            ry_deg: component(4),
            rz_deg: component(5),
            median_rotation_deg: median(&mut rotations),
            median_translation_m: median(&mut translations),
        }
    }

    /// The per-axis summaries in the order tx, ty, tz, rx, ry, rz.
    pub fn axes(&self) -> [MeanStd; 6] {
        [
            self.tx_m,
            self.ty_m,
            self.tz_m,
            self.rx_deg,
            self.ry_deg,
            self.rz_deg,
        ]
    }
}

/// The median (average of the middle two for an even count); 0 for none.
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_of_a_known_offset() {
        let truth = RigidTransform::from_rotation_vector(
            DVec3::new(0.1, -1.2, 0.3),
            DVec3::new(0.05, -0.3, 0.2),
        );
        let offset = RigidTransform::from_rotation_vector(
            DVec3::new(0.0, 0.0, 1.0f64.to_radians()),
            DVec3::new(0.02, -0.01, 0.1),
        );
        let estimate = offset.compose(&truth);
        let e = PoseError::between(&estimate, &truth);
        assert!((e.rz_deg - 1.0).abs() < 1e-9 && e.rx_deg.abs() < 1e-9 && e.ry_deg.abs() < 1e-9);
        assert!((e.tx_m - 0.02).abs() < 1e-12 && (e.ty_m + 0.01).abs() < 1e-12);
        assert!((e.tz_m - 0.1).abs() < 1e-12);
    }

    #[test]
    fn perturbed_start_has_the_asked_size() {
        let truth = RigidTransform::from_rotation_vector(DVec3::new(1.2, 0.0, 0.1), DVec3::X);
        for seed in 0..20 {
            let start = perturbed_start(&truth, 1.0, 0.1, seed);
            let e = PoseError::between(&start, &truth);
            assert!((e.rotation_deg() - 1.0).abs() < 1e-9);
            assert!((e.translation_m() - 0.1).abs() < 1e-12);
        }
    }

    #[test]
    fn summary_statistics() {
        let s = MeanStd::of(&[1.0, 2.0, 3.0, 4.0]);
        assert!((s.mean - 2.5).abs() < 1e-12);
        assert!((s.std - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
    }
}
