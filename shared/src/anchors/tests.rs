//! Property tests of the anchor solver on random poses, anchors and every camera model, and the
//! degenerate inputs. Seeded, so a failure reproduces.

use glam::{DQuat, DVec2, DVec3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::constrained::nearest_centre_seeing_chord;
use super::geometry::angle_between;
use super::*;
use crate::camera::Distortion;
use crate::linalg::solve_spd;

/// The solver without the hand prior: least squares alone, so exact anchors give the exact pose
/// wherever they determine it at all.
fn exact_solver() -> AnchorSolver {
    AnchorSolver::new(AnchorParams {
        hand_prior_px_per_m: 0.0,
        ..AnchorParams::default()
    })
}

/// The four camera models, with the coefficients the camera tests take from OpenCV.
fn cameras() -> [(&'static str, CameraModel); 4] {
    [
        (
            "pinhole",
            CameraModel::pinhole(1920, 1200, 1000.0, 1001.0, 959.5, 599.5),
        ),
        (
            "plumb_bob",
            CameraModel {
                distortion: Distortion::PlumbBob {
                    k1: -0.28,
                    k2: 0.07,
                    p1: 1e-4,
                    p2: -2e-4,
                    k3: 0.01,
                },
                ..CameraModel::pinhole(1920, 1200, 1000.5, 998.25, 962.3, 598.7)
            },
        ),
        (
            "rational_polynomial",
            CameraModel {
                distortion: Distortion::RationalPolynomial {
                    k1: 1.2,
                    k2: 0.3,
                    p1: 3e-4,
                    p2: -2e-4,
                    k3: 0.01,
                    k4: 1.5,
                    k5: 0.6,
                    k6: 0.05,
                },
                ..CameraModel::pinhole(1280, 800, 800.2, 799.6, 641.1, 401.3)
            },
        ),
        (
            "equidistant",
            CameraModel {
                distortion: Distortion::Equidistant {
                    k1: -0.01,
                    k2: 0.005,
                    k3: -0.002,
                    k4: 0.0005,
                },
                ..CameraModel::pinhole(1920, 1080, 800.0, 801.5, 961.2, 539.8)
            },
        ),
    ]
}

fn unit(v: DVec3) -> DVec3 {
    v.try_normalize().unwrap()
}

/// A uniformly distributed rotation (Shoemake's method).
fn random_rotation(rng: &mut ChaCha8Rng) -> DQuat {
    let (u1, u2, u3): (f64, f64, f64) = (
        rng.random_range(0.0..1.0),
        rng.random_range(0.0..std::f64::consts::TAU),
        rng.random_range(0.0..std::f64::consts::TAU),
    );
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    DQuat::from_xyzw(a * u2.sin(), a * u2.cos(), b * u3.sin(), b * u3.cos()).normalize()
}

fn random_vector(rng: &mut ChaCha8Rng, half_extent: f64) -> DVec3 {
    DVec3::new(
        rng.random_range(-half_extent..half_extent),
        rng.random_range(-half_extent..half_extent),
        rng.random_range(-half_extent..half_extent),
    )
}

fn random_direction(rng: &mut ChaCha8Rng) -> DVec3 {
    loop {
        let v = random_vector(rng, 1.0);
        if let Some(v) = v
            .try_normalize()
            .filter(|_| v.length() <= 1.0 && v.length() > 0.1)
        {
            return v;
        }
    }
}

fn random_pose(rng: &mut ChaCha8Rng) -> RigidTransform {
    RigidTransform {
        rotation: random_rotation(rng),
        translation_m: random_vector(rng, 10.0),
    }
}

/// A pose near `pose`: the rotation turned by up to `angle_rad`, the centre moved by up to
/// `distance_m`.
fn perturbed(
    rng: &mut ChaCha8Rng,
    pose: &RigidTransform,
    angle_rad: f64,
    distance_m: f64,
) -> RigidTransform {
    let turn = DQuat::from_axis_angle(random_direction(rng), rng.random_range(0.0..=angle_rad));
    let rotation = (turn * pose.rotation).normalize();
    let centre = centre_of(pose) + random_direction(rng) * rng.random_range(0.0..=distance_m);
    RigidTransform {
        rotation,
        translation_m: -(rotation * centre),
    }
}

fn centre_of(camera_from_lidar: &RigidTransform) -> DVec3 {
    camera_from_lidar.inverse().translation_m
}

/// An anchor seen by `camera_from_lidar` at a random pixel inside the image (with a margin), its
/// point 3–40 m in front of the camera.
fn random_anchor(
    rng: &mut ChaCha8Rng,
    camera: &CameraModel,
    camera_from_lidar: &RigidTransform,
) -> Anchor {
    loop {
        let pixel = DVec2::new(
            rng.random_range(10.0..f64::from(camera.width) - 10.0),
            rng.random_range(10.0..f64::from(camera.height) - 10.0),
        );
        let Some(ray) = camera.unproject(pixel) else {
            continue;
        };
        let point_in_camera = ray * (rng.random_range(3.0..40.0) / ray.z);
        let Some(pixel) = camera.project(point_in_camera) else {
            continue;
        };
        return Anchor {
            id: String::new(),
            point_in_lidar: camera_from_lidar
                .inverse()
                .transform_point(point_in_camera)
                .to_array(),
            pixel: pixel.to_array(),
        };
    }
}

/// `n` random anchors whose pixels are at least `min_pixel_gap` apart.
fn random_anchors(
    rng: &mut ChaCha8Rng,
    camera: &CameraModel,
    camera_from_lidar: &RigidTransform,
    n: usize,
    min_pixel_gap: f64,
) -> Vec<Anchor> {
    let mut anchors: Vec<Anchor> = Vec::with_capacity(n);
    while anchors.len() < n {
        let anchor = random_anchor(rng, camera, camera_from_lidar);
        let is_apart = anchors.iter().all(|other| {
            (DVec2::from_array(other.pixel) - DVec2::from_array(anchor.pixel)).length()
                >= min_pixel_gap
        });
        if is_apart {
            anchors.push(anchor);
        }
    }
    anchors
}

/// Pixel error of an anchor at a pose (infinite when it does not project).
fn pixel_error(camera: &CameraModel, pose: &RigidTransform, anchor: &Anchor) -> f64 {
    camera
        .project(pose.transform_point(DVec3::from_array(anchor.point_in_lidar)))
        .map_or(f64::INFINITY, |p| {
            (p - DVec2::from_array(anchor.pixel)).length()
        })
}

fn assert_finite(solution: &AnchorSolution) {
    assert!(solution.camera_from_lidar.rotation.is_finite());
    assert!(solution.camera_from_lidar.translation_m.is_finite());
    assert!(solution.residuals_px.iter().all(|r| r.is_finite()));
}

/// A zero-mean normal sample (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    sigma * (-2.0 * u1.ln()).sqrt() * u2.cos()
}

#[test]
fn no_anchors_return_the_asked_pose() {
    let (_, camera) = cameras()[0];
    let asked = RigidTransform::from_rotation_vector(DVec3::new(0.1, 0.2, 0.3), DVec3::ONE);
    let solution = solve(&asked, &[], &camera);
    assert_eq!(solution.camera_from_lidar, asked);
    assert_eq!(solution.status, SolveStatus::Solved);
    assert_eq!(solution.dof_left, 6);
    assert!(solution.residuals_px.is_empty() && solution.outliers.is_empty());
}

#[test]
fn one_anchor_keeps_the_centre_and_turns_least() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut solver = AnchorSolver::default();
    let mut solution = AnchorSolution::default();
    let (mut worst_px, mut worst_centre_m, mut worst_turn_rad) = (0.0_f64, 0.0_f64, 0.0_f64);
    for (name, camera) in cameras() {
        for case in 0..200 {
            let truth = random_pose(&mut rng);
            let anchor = random_anchor(&mut rng, &camera, &truth);
            // Near the truth mostly, anywhere sometimes (then the turn can be large).
            let asked = if case % 4 == 0 {
                RigidTransform {
                    rotation: random_rotation(&mut rng),
                    ..perturbed(&mut rng, &truth, 0.0, 3.0)
                }
            } else {
                perturbed(&mut rng, &truth, 0.3, 2.0)
            };
            solver.solve_into(
                &asked,
                std::slice::from_ref(&anchor),
                &camera,
                &mut solution,
            );
            assert_eq!(solution.status, SolveStatus::Solved, "{name} case {case}");
            assert_eq!(solution.dof_left, 4);
            let pose = solution.camera_from_lidar;
            let error_px = pixel_error(&camera, &pose, &anchor);
            let centre_error_m = (centre_of(&pose) - centre_of(&asked)).length();
            // The smallest turn: its angle equals the angle between the asked pixel ray (in the
            // lidar frame) and the direction to the point; any other turn meeting the anchor is
            // larger.
            let ray = camera.unproject(DVec2::from_array(anchor.pixel)).unwrap();
            let asked_ray_in_lidar = asked.rotation.conjugate() * ray;
            let to_point = DVec3::from_array(anchor.point_in_lidar) - centre_of(&asked);
            let least_turn_rad = angle_between(asked_ray_in_lidar, to_point);
            let turn_rad = (pose.rotation * asked.rotation.conjugate()).normalize();
            let turn_rad = RigidTransform::new(turn_rad, DVec3::ZERO).rotation_angle_rad();
            worst_px = worst_px.max(error_px);
            worst_centre_m = worst_centre_m.max(centre_error_m);
            worst_turn_rad = worst_turn_rad.max((turn_rad - least_turn_rad).abs());
            assert!(
                (solution.residuals_px[0] - error_px).abs() < 1e-9,
                "{name} case {case}: reported residual"
            );
        }
    }
    println!(
        "one anchor: worst {worst_px:e} px, centre {worst_centre_m:e} m, turn excess {worst_turn_rad:e} rad"
    );
    assert!(worst_px <= 1e-6, "pixel error {worst_px:e} px");
    assert!(worst_centre_m <= 1e-9, "centre moved {worst_centre_m:e} m");
    assert!(
        worst_turn_rad <= 1e-9,
        "turn exceeds the least by {worst_turn_rad:e} rad"
    );
}

/// The points of the two-anchor constraint surface, parametrised independently of the solver's
/// nearest-point construction: azimuth `phi` about the line `P₁P₂` (from a reference
/// perpendicular) and angle `psi` on the inscribed-angle circle of that meridian.
struct ChordSurface {
    midpoint: DVec3,
    along: DVec3,
    reference: DVec3,
    circle_height_m: f64,
    radius_m: f64,
}

impl ChordSurface {
    fn new(p1: DVec3, p2: DVec3, alpha_rad: f64) -> Self {
        let along = unit(p2 - p1);
        let half = 0.5 * (p2 - p1).length();
        Self {
            midpoint: 0.5 * (p1 + p2),
            along,
            reference: along.any_orthonormal_vector(),
            circle_height_m: half / alpha_rad.tan(),
            radius_m: half / alpha_rad.sin(),
        }
    }

    /// `None` where the circle point is not above the chord (not on the surface).
    fn point(&self, phi: f64, psi: f64) -> Option<DVec3> {
        let x = self.radius_m * psi.sin();
        let y = self.circle_height_m + self.radius_m * psi.cos();
        let away = DQuat::from_axis_angle(self.along, phi) * self.reference;
        (y > 1e-6).then(|| self.midpoint + self.along * x + away * y)
    }

    /// `(phi, psi)` of a point on the surface.
    fn coordinates(&self, point: DVec3) -> (f64, f64) {
        let offset = point - self.midpoint;
        let x = offset.dot(self.along);
        let radial = offset - self.along * x;
        let phi = {
            let other = self.along.cross(self.reference);
            radial.dot(other).atan2(radial.dot(self.reference))
        };
        let y = radial.length();
        let psi = x.atan2(y - self.circle_height_m);
        (phi, psi)
    }
}

#[test]
fn two_anchors_are_met_and_locally_nearest() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut solver = AnchorSolver::default();
    let mut solution = AnchorSolution::default();
    let (mut worst_px, mut worst_surface_rad, mut worst_closer_m) = (0.0_f64, 0.0_f64, 0.0_f64);
    let mut num_checked = 0;
    for (name, camera) in cameras() {
        for case in 0..200 {
            let truth = random_pose(&mut rng);
            let anchors = random_anchors(&mut rng, &camera, &truth, 2, 30.0);
            let asked = perturbed(&mut rng, &truth, 0.2, 2.0);
            solver.solve_into(&asked, &anchors, &camera, &mut solution);
            assert_eq!(solution.status, SolveStatus::Solved, "{name} case {case}");
            assert_eq!(solution.dof_left, 2);
            let pose = solution.camera_from_lidar;
            for anchor in &anchors {
                worst_px = worst_px.max(pixel_error(&camera, &pose, anchor));
            }

            let [p1, p2] = [0, 1].map(|i| DVec3::from_array(anchors[i].point_in_lidar));
            let [r1, r2] = [0, 1].map(|i| {
                camera
                    .unproject(DVec2::from_array(anchors[i].pixel))
                    .unwrap()
            });
            let alpha = angle_between(r1, r2);
            let surface = ChordSurface::new(p1, p2, alpha);
            let solved_centre = centre_of(&pose);
            let asked_centre = centre_of(&asked);
            let solved_distance_m = (solved_centre - asked_centre).length();
            let (phi0, psi0) = surface.coordinates(solved_centre);
            // The parametrisation is right (each point sees the chord under α), and the solved
            // centre is on it.
            let back = surface.point(phi0, psi0).unwrap();
            assert!((back - solved_centre).length() < 1e-8 * (1.0 + surface.radius_m));
            // Feasible centres nearby (and some far away) are never closer to the asked centre.
            for k in 0..40 {
                let spread = if k < 30 { 0.02 } else { 1.0 };
                let phi = phi0 + rng.random_range(-spread..spread);
                let psi = psi0 + rng.random_range(-spread..spread);
                let Some(centre) = surface.point(phi, psi) else {
                    continue;
                };
                let seen_rad = angle_between(p1 - centre, p2 - centre);
                worst_surface_rad = worst_surface_rad.max((seen_rad - alpha).abs());
                let closer_m = solved_distance_m - (centre - asked_centre).length();
                worst_closer_m = worst_closer_m.max(closer_m);
                num_checked += 1;
            }
        }
    }
    println!(
        "two anchors: worst {worst_px:e} px; surface check {worst_surface_rad:e} rad; \
         a feasible centre closer by {worst_closer_m:e} m ({num_checked} checked)"
    );
    assert!(worst_px <= 1e-6, "pixel error {worst_px:e} px");
    assert!(
        worst_surface_rad < 1e-9,
        "surface parametrisation off by {worst_surface_rad:e} rad"
    );
    assert!(
        worst_closer_m <= 1e-9,
        "a feasible centre is {worst_closer_m:e} m closer"
    );
}

#[test]
fn two_anchor_nearest_point_handles_the_axis_and_the_wedge() {
    let (p1, p2) = (DVec3::new(-1.0, 0.0, 10.0), DVec3::new(1.0, 0.0, 10.0));
    // Rays 20° apart.
    let r1 = unit(DVec3::new(-(10.0_f64.to_radians()).tan(), 0.0, 1.0));
    let r2 = unit(DVec3::new((10.0_f64.to_radians()).tan(), 0.0, 1.0));
    // On the anchors' line beyond P2: a meridian is chosen, the point sees the chord under 20°.
    let on_axis = nearest_centre_seeing_chord(
        DQuat::IDENTITY,
        DVec3::new(5.0, 0.0, 10.0),
        [p1, p2],
        [r1, r2],
    )
    .unwrap();
    let seen = angle_between(p1 - on_axis, p2 - on_axis);
    assert!((seen - 20.0_f64.to_radians()).abs() < 1e-12);
    // Looking along +z from the line, the camera is placed behind (−z side).
    assert!(on_axis.z < 10.0);
    // Between the anchors (which are seen under ~180° there): no pose near.
    let between = nearest_centre_seeing_chord(
        DQuat::IDENTITY,
        DVec3::new(0.1, 0.0, 10.001),
        [p1, p2],
        [r1, r2],
    );
    assert!(between.is_none());
}

#[test]
fn four_or_more_exact_anchors_give_the_true_pose() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut solver = exact_solver();
    let mut solution = AnchorSolution::default();
    let (mut worst_rad, mut worst_m) = (0.0_f64, 0.0_f64);
    for (name, camera) in cameras() {
        for case in 0..100 {
            let n = 4 + case % 5;
            let truth = random_pose(&mut rng);
            let anchors = random_anchors(&mut rng, &camera, &truth, n, 20.0);
            let asked = if case % 2 == 0 {
                perturbed(&mut rng, &truth, 0.3, 2.0)
            } else {
                random_pose(&mut rng)
            };
            solver.solve_into(&asked, &anchors, &camera, &mut solution);
            assert_eq!(solution.status, SolveStatus::Solved, "{name} case {case}");
            assert_eq!(solution.dof_left, 0);
            assert!(
                solution.outliers.iter().all(|o| !o),
                "{name} case {case}: false outlier"
            );
            let (rotation_rad, translation_m) = solution.camera_from_lidar.distance_to(&truth);
            worst_rad = worst_rad.max(rotation_rad);
            worst_m = worst_m.max(translation_m);
            assert!(
                solution.residuals_px.iter().all(|r| *r < 1e-6),
                "{name} case {case}"
            );
        }
    }
    println!("≥ 4 exact anchors: worst {worst_rad:e} rad, {worst_m:e} m");
    assert!(
        worst_rad <= 1e-9 && worst_m <= 1e-9,
        "{worst_rad:e} rad, {worst_m:e} m"
    );
}

#[test]
fn three_exact_anchors_give_the_true_pose_near_the_asked_one() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let mut solver = exact_solver();
    let mut solution = AnchorSolution::default();
    let (mut worst_rad, mut worst_m, mut worst_px) = (0.0_f64, 0.0_f64, 0.0_f64);
    for (name, camera) in cameras() {
        for case in 0..100 {
            let truth = random_pose(&mut rng);
            let anchors = random_anchors(&mut rng, &camera, &truth, 3, 50.0);
            let asked = perturbed(&mut rng, &truth, 0.01, 0.05);
            solver.solve_into(&asked, &anchors, &camera, &mut solution);
            assert_eq!(solution.status, SolveStatus::Solved, "{name} case {case}");
            assert_eq!(solution.dof_left, 0);
            let (rotation_rad, translation_m) = solution.camera_from_lidar.distance_to(&truth);
            worst_rad = worst_rad.max(rotation_rad);
            worst_m = worst_m.max(translation_m);
            for anchor in &anchors {
                worst_px = worst_px.max(pixel_error(&camera, &solution.camera_from_lidar, anchor));
            }
        }
    }
    println!("3 exact anchors: worst {worst_rad:e} rad, {worst_m:e} m, {worst_px:e} px");
    assert!(worst_px <= 1e-6, "{worst_px:e} px");
    assert!(
        worst_rad <= 1e-9 && worst_m <= 1e-9,
        "{worst_rad:e} rad, {worst_m:e} m"
    );
}

#[test]
fn three_collinear_anchors_are_met_with_the_roll_from_the_asked_pose() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let (_, camera) = cameras()[1];
    let mut worst_px = 0.0_f64;
    let mut worst_closer_m_sq = 0.0_f64;
    for case in 0..50 {
        let truth = random_pose(&mut rng);
        let world_from_camera = truth.inverse();
        // Three points on one line in front of the camera.
        let start = DVec3::new(
            rng.random_range(-3.0..0.0),
            rng.random_range(-2.0..2.0),
            12.0,
        );
        let step = DVec3::new(
            rng.random_range(1.0..2.0),
            rng.random_range(-0.5..0.5),
            rng.random_range(-2.0..2.0),
        );
        let anchors: Vec<Anchor> = (0..3)
            .map(|k| {
                let in_camera = start + step * f64::from(k);
                Anchor {
                    id: String::new(),
                    point_in_lidar: world_from_camera.transform_point(in_camera).to_array(),
                    pixel: camera.project(in_camera).unwrap().to_array(),
                }
            })
            .collect();
        let asked = perturbed(&mut rng, &truth, 0.05, 0.2);
        let solution = exact_solver().solve(&asked, &anchors, &camera);
        assert_eq!(solution.status, SolveStatus::Solved, "case {case}");
        let pose = solution.camera_from_lidar;
        for anchor in &anchors {
            worst_px = worst_px.max(pixel_error(&camera, &pose, anchor));
        }
        // The free direction: turning the camera about the anchors' line keeps every anchor;
        // the solution is the nearest such pose to the asked one (the prior's job).
        let points = anchors.iter().map(|a| DVec3::from_array(a.point_in_lidar));
        let scene_scale_m = points
            .clone()
            .map(|p| (p - centre_of(&asked)).length())
            .sum::<f64>()
            / 3.0;
        let distance_sq = |pose: &RigidTransform| {
            let turn = RigidTransform::new(pose.rotation * asked.rotation.conjugate(), DVec3::ZERO);
            (centre_of(pose) - centre_of(&asked)).length_squared()
                + (scene_scale_m * turn.rotation_angle_rad()).powi(2)
        };
        let on_line = DVec3::from_array(anchors[0].point_in_lidar);
        let line = unit(DVec3::from_array(anchors[2].point_in_lidar) - on_line);
        for angle_rad in [-1e-2, -1e-3, 1e-3, 1e-2] {
            let lidar_from_turned = RigidTransform::new(
                DQuat::from_axis_angle(line, angle_rad),
                on_line - DQuat::from_axis_angle(line, angle_rad) * on_line,
            );
            let turned = pose.compose(&lidar_from_turned);
            for anchor in &anchors {
                assert!(pixel_error(&camera, &turned, anchor) < 1e-6);
            }
            worst_closer_m_sq = worst_closer_m_sq.max(distance_sq(&pose) - distance_sq(&turned));
        }
    }
    println!(
        "3 collinear anchors: worst {worst_px:e} px, a turned pose closer by {worst_closer_m_sq:e} m²"
    );
    assert!(worst_px <= 1e-6, "{worst_px:e} px");
    assert!(worst_closer_m_sq <= 1e-12, "{worst_closer_m_sq:e} m²");
}

/// The part of a pixel error at anchor `bad` that no pose change can absorb, to first order:
/// `|(I − J J⁺) δ|` with `J` the 2n×6 Jacobian of all anchors' pixels by the pose (by central
/// differences) and `δ` the error. When it is small, the anchors with the error are consistent
/// with another pose and nothing can tell the bad one.
fn unabsorbable_px(
    camera: &CameraModel,
    truth: &RigidTransform,
    anchors: &[Anchor],
    bad: usize,
    error_px: DVec2,
) -> f64 {
    let n = anchors.len();
    let pixels_at = |pose: &RigidTransform| -> Vec<f64> {
        anchors
            .iter()
            .flat_map(|a| {
                let p = camera
                    .project(pose.transform_point(DVec3::from_array(a.point_in_lidar)))
                    .unwrap();
                [p.x, p.y]
            })
            .collect()
    };
    let mut jacobian = vec![[0.0; 6]; 2 * n];
    for k in 0..6 {
        let h = 1e-6;
        let mut step = [0.0; 6];
        step[k] = h;
        let moved = |sign: f64| {
            let omega = DVec3::new(step[0], step[1], step[2]) * sign;
            let turn = DQuat::from_scaled_axis(omega);
            RigidTransform {
                rotation: turn * truth.rotation,
                translation_m: turn * truth.translation_m
                    + DVec3::new(step[3], step[4], step[5]) * sign,
            }
        };
        let (plus, minus) = (pixels_at(&moved(1.0)), pixels_at(&moved(-1.0)));
        for row in 0..2 * n {
            jacobian[row][k] = (plus[row] - minus[row]) / (2.0 * h);
        }
    }
    let mut delta = vec![0.0; 2 * n];
    delta[2 * bad] = error_px.x;
    delta[2 * bad + 1] = error_px.y;
    let mut normal = [[0.0; 6]; 6];
    let mut rhs = [0.0; 6];
    for (row, d) in jacobian.iter().zip(&delta) {
        for a in 0..6 {
            rhs[a] += row[a] * d;
            for b in 0..6 {
                normal[a][b] += row[a] * row[b];
            }
        }
    }
    let x = solve_spd(&normal, &rhs).unwrap();
    jacobian
        .iter()
        .zip(&delta)
        .map(|(row, d)| {
            let absorbed: f64 = row.iter().zip(&x).map(|(j, x)| j * x).sum();
            (d - absorbed).powi(2)
        })
        .sum::<f64>()
        .sqrt()
}

#[test]
fn one_bad_anchor_of_four_is_flagged() {
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let mut solver = exact_solver();
    let mut solution = AnchorSolution::default();
    let (mut worst_rad, mut worst_m) = (0.0_f64, 0.0_f64);
    let mut failures = Vec::new();
    let (mut num_cases, mut num_unidentifiable) = (0, 0);
    for (name, camera) in cameras() {
        for case in 0..100 {
            let truth = random_pose(&mut rng);
            let mut anchors = random_anchors(&mut rng, &camera, &truth, 4, 100.0);
            let bad = case % 4;
            // Move the bad pixel by 20–60 px, staying inside the image.
            let shift = loop {
                let shift = DVec2::from_angle(rng.random_range(0.0..std::f64::consts::TAU))
                    * rng.random_range(20.0..60.0);
                if camera.contains_pixel(DVec2::from_array(anchors[bad].pixel) + shift) {
                    break shift;
                }
            };
            anchors[bad].pixel = (DVec2::from_array(anchors[bad].pixel) + shift).to_array();
            // The user's hand is near the pose the good anchors define (the previous frame's).
            let asked = perturbed(&mut rng, &truth, 0.002, 0.01);
            solver.solve_into(&asked, &anchors, &camera, &mut solution);
            num_cases += 1;
            // Four anchors have two redundant equations; an error that a pose change absorbs to
            // within a few pixels leaves four consistent anchors, and no rule can find the bad one.
            if unabsorbable_px(&camera, &truth, &anchors, bad, shift) < 8.0 {
                num_unidentifiable += 1;
                assert_eq!(solution.status, SolveStatus::Solved, "{name} case {case}");
                continue;
            }
            let flagged: Vec<usize> = (0..4).filter(|i| solution.outliers[*i]).collect();
            if solution.status != SolveStatus::Solved || flagged != [bad] {
                failures.push(format!(
                    "{name} case {case}: {:?}, flagged {flagged:?} (bad {bad}), residuals {:?}",
                    solution.status, solution.residuals_px
                ));
                continue;
            }
            assert_eq!(solution.dof_left, 0);
            let (rotation_rad, translation_m) = solution.camera_from_lidar.distance_to(&truth);
            worst_rad = worst_rad.max(rotation_rad);
            worst_m = worst_m.max(translation_m);
        }
    }
    println!(
        "one bad of four: worst {worst_rad:e} rad, {worst_m:e} m; {num_unidentifiable} of \
         {num_cases} unidentifiable; failures: {failures:#?}"
    );
    assert!(
        failures.is_empty(),
        "{} failures: {failures:#?}",
        failures.len()
    );
    assert!(
        worst_rad <= 1e-6 && worst_m <= 1e-6,
        "{worst_rad:e} rad, {worst_m:e} m"
    );
    assert!(
        num_unidentifiable * 5 <= num_cases,
        "{num_unidentifiable} unidentifiable"
    );
}

#[test]
fn noisy_anchors_give_sensible_residuals_and_no_false_outliers() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let mut solver = exact_solver();
    let mut solution = AnchorSolution::default();
    let (mut num_cases, mut num_false_flags) = (0, 0);
    let (mut worst_rms_px, mut worst_max_px, mut worst_m) = (0.0_f64, 0.0_f64, 0.0_f64);
    for (name, camera) in cameras() {
        for case in 0..100 {
            let n = 5 + case % 4;
            let truth = random_pose(&mut rng);
            let mut anchors = random_anchors(&mut rng, &camera, &truth, n, 50.0);
            for anchor in &mut anchors {
                anchor.pixel[0] += gaussian(&mut rng, 0.5);
                anchor.pixel[1] += gaussian(&mut rng, 0.5);
            }
            // Far (the hypotheses decide the start) or as in an interaction (the asked pose
            // already meets the anchors to a few pixels and is the start).
            let asked = if case % 2 == 0 {
                perturbed(&mut rng, &truth, 0.1, 0.5)
            } else {
                perturbed(&mut rng, &truth, 0.0005, 0.002)
            };
            solver.solve_into(&asked, &anchors, &camera, &mut solution);
            assert_eq!(solution.status, SolveStatus::Solved, "{name} case {case}");
            num_cases += 1;
            if solution.outliers.iter().any(|o| *o) {
                num_false_flags += 1;
                continue;
            }
            let rms_px =
                (solution.residuals_px.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();
            let max_px = solution.residuals_px.iter().fold(0.0_f64, |a, r| a.max(*r));
            worst_rms_px = worst_rms_px.max(rms_px);
            worst_max_px = worst_max_px.max(max_px);
            worst_m = worst_m.max(solution.camera_from_lidar.distance_to(&truth).1);
            // The least-squares fit is at least as good as the truth.
            let truth_rms_px = (anchors
                .iter()
                .map(|a| pixel_error(&camera, &truth, a).powi(2))
                .sum::<f64>()
                / n as f64)
                .sqrt();
            assert!(
                rms_px <= truth_rms_px + 1e-9,
                "{name} case {case}: {rms_px} > {truth_rms_px}"
            );
        }
    }
    println!(
        "noisy: {num_false_flags} of {num_cases} with a false flag; worst RMS {worst_rms_px:.3} px, \
         worst residual {worst_max_px:.3} px, worst translation {worst_m:.3} m"
    );
    assert!(
        num_false_flags * 100 <= num_cases,
        "{num_false_flags} false flags of {num_cases}"
    );
    assert!(worst_rms_px < 1.0 && worst_max_px < 3.0);
}

#[test]
fn degenerate_inputs_give_a_status_not_a_panic() {
    let (_, camera) = cameras()[3];
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let truth = random_pose(&mut rng);
    let anchors = random_anchors(&mut rng, &camera, &truth, 5, 50.0);
    let asked = perturbed(&mut rng, &truth, 0.05, 0.2);
    let check = |anchors: &[Anchor], asked: &RigidTransform| {
        let solution = solve(asked, anchors, &camera);
        assert_finite(&solution);
        assert_eq!(solution.residuals_px.len(), anchors.len());
        assert_eq!(solution.outliers.len(), anchors.len());
        solution
    };

    // A NaN pixel, for every anchor count.
    for n in 1..=5 {
        let mut bad = anchors[..n].to_vec();
        bad[n - 1].pixel[0] = f64::NAN;
        let solution = check(&bad, &asked);
        assert_eq!(
            solution.status,
            SolveStatus::Failed(AnchorError::NonFiniteAnchor {
                anchor_index: n - 1
            })
        );
        assert_eq!(solution.camera_from_lidar, asked);
    }
    // The same anchor twice.
    for n in 2..=5 {
        let mut duplicated = anchors[..n].to_vec();
        duplicated[n - 1] = duplicated[0].clone();
        let solution = check(&duplicated, &asked);
        assert!(matches!(
            solution.status,
            SolveStatus::Failed(AnchorError::CoincidentPoints { first_index: 0, second_index, .. })
                if second_index == n - 1
        ));
    }
    // Two points on one pixel.
    let mut same_pixel = anchors[..3].to_vec();
    same_pixel[2].pixel = same_pixel[1].pixel;
    assert!(matches!(
        check(&same_pixel, &asked).status,
        SolveStatus::Failed(AnchorError::CoincidentRays {
            first_index: 1,
            second_index: 2,
            ..
        })
    ));
    // A pixel far outside the fisheye's field has no ray.
    let mut outside = anchors[..2].to_vec();
    outside[1].pixel = [1e6, 1e6];
    assert!(matches!(
        check(&outside, &asked).status,
        SolveStatus::Failed(AnchorError::PixelNotUnprojectable {
            anchor_index: 1,
            ..
        })
    ));
    // One anchor at the asked camera centre.
    let mut at_centre = anchors[..1].to_vec();
    at_centre[0].point_in_lidar = centre_of(&asked).to_array();
    assert!(matches!(
        check(&at_centre, &asked).status,
        SolveStatus::Failed(AnchorError::AnchorAtCameraCentre {
            anchor_index: 0,
            ..
        })
    ));
    // Two anchors, the asked centre between them.
    let between = {
        let middle = 0.5
            * (DVec3::from_array(anchors[0].point_in_lidar)
                + DVec3::from_array(anchors[1].point_in_lidar));
        RigidTransform {
            rotation: asked.rotation,
            translation_m: -(asked.rotation * middle),
        }
    };
    assert_eq!(
        check(&anchors[..2], &between).status,
        SolveStatus::Failed(AnchorError::NoPoseNearAsked)
    );
    // A non-finite asked pose: the identity comes back, with finite residuals.
    let nan_pose = RigidTransform {
        rotation: DQuat::from_xyzw(f64::NAN, 0.0, 0.0, 1.0),
        translation_m: DVec3::ZERO,
    };
    for n in 0..=5 {
        let solution = check(&anchors[..n], &nan_pose);
        assert_eq!(
            solution.status,
            SolveStatus::Failed(AnchorError::InvalidAskedPose)
        );
        assert_eq!(solution.camera_from_lidar, RigidTransform::IDENTITY);
    }
    // A broken camera.
    let broken = CameraModel {
        fx: f64::NAN,
        ..camera
    };
    let solution = solve(&asked, &anchors, &broken);
    assert!(matches!(
        solution.status,
        SolveStatus::Failed(AnchorError::InvalidCamera { .. })
    ));
    assert!(solution.residuals_px.iter().all(|r| r.is_finite()));
}

#[test]
fn an_anchor_behind_the_camera_is_flagged_or_reported() {
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let (_, camera) = cameras()[0];
    let mut num_flagged = 0;
    let num_cases = 50;
    for case in 0..num_cases {
        let truth = random_pose(&mut rng);
        let mut anchors = random_anchors(&mut rng, &camera, &truth, 5, 80.0);
        // Anchor 4's point moves behind the camera, on the backward extension of its ray.
        let point_in_camera = truth.transform_point(DVec3::from_array(anchors[4].point_in_lidar));
        anchors[4].point_in_lidar = truth.inverse().transform_point(-point_in_camera).to_array();
        let asked = perturbed(&mut rng, &truth, 0.02, 0.1);
        let solution = exact_solver().solve(&asked, &anchors, &camera);
        assert_finite(&solution);
        assert_eq!(solution.status, SolveStatus::Solved, "case {case}");
        if solution.outliers == [false, false, false, false, true] {
            num_flagged += 1;
            let (rotation_rad, translation_m) = solution.camera_from_lidar.distance_to(&truth);
            assert!(rotation_rad < 1e-8 && translation_m < 1e-8, "case {case}");
        }
        // Three anchors, one behind: either no pose (a status) or one that really meets them.
        let three = [anchors[0].clone(), anchors[1].clone(), anchors[4].clone()];
        let solution = exact_solver().solve(&asked, &three, &camera);
        assert_finite(&solution);
        match solution.status {
            SolveStatus::Solved => {
                assert!(
                    solution.residuals_px.iter().all(|r| *r < 1e-6),
                    "case {case}"
                );
            }
            SolveStatus::Failed(error) => {
                assert_eq!(solution.camera_from_lidar, asked, "case {case}: {error}");
            }
        }
    }
    assert_eq!(num_flagged, num_cases);
}

#[test]
fn reusing_the_solver_keeps_its_buffers() {
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    let (_, camera) = cameras()[1];
    let truth = random_pose(&mut rng);
    let anchors = random_anchors(&mut rng, &camera, &truth, 2, 50.0);
    let mut solver = AnchorSolver::default();
    let mut solution = AnchorSolution::default();
    solver.solve_into(&truth, &anchors, &camera, &mut solution);
    let buffers = (solution.residuals_px.as_ptr(), solution.outliers.as_ptr());
    for _ in 0..10 {
        let asked = perturbed(&mut rng, &truth, 0.05, 0.5);
        solver.solve_into(&asked, &anchors, &camera, &mut solution);
        assert_eq!(solution.status, SolveStatus::Solved);
    }
    assert_eq!(
        buffers,
        (solution.residuals_px.as_ptr(), solution.outliers.as_ptr())
    );
}

#[test]
fn random_garbage_never_panics_or_gives_non_finite_numbers() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut exact = exact_solver();
    let mut with_hand_prior = AnchorSolver::default();
    let max_slip_px = with_hand_prior.params.hand_prior_max_slip_px;
    let mut solution = AnchorSolution::default();
    let mut num_solved = 0;
    for case in 0..800 {
        let is_exact = case % 2 == 0;
        let solver = if is_exact {
            &mut exact
        } else {
            &mut with_hand_prior
        };
        let case = case / 2;
        let (_, camera) = cameras()[case % 4];
        let scale = [1e-3, 1.0, 30.0, 1e5][case / 4 % 4];
        let n = rng.random_range(0..9);
        let anchors: Vec<Anchor> = (0..n)
            .map(|_| Anchor {
                id: String::new(),
                point_in_lidar: (random_vector(&mut rng, scale)).to_array(),
                pixel: [
                    rng.random_range(-200.0..2100.0),
                    rng.random_range(-200.0..1300.0),
                ],
            })
            .collect();
        let asked = RigidTransform {
            rotation: random_rotation(&mut rng),
            translation_m: random_vector(&mut rng, scale),
        };
        solver.solve_into(&asked, &anchors, &camera, &mut solution);
        assert_finite(&solution);
        assert_eq!(solution.residuals_px.len(), n, "case {case}");
        assert_eq!(solution.outliers.len(), n, "case {case}");
        match &solution.status {
            SolveStatus::Solved => {
                num_solved += 1;
                // Up to three anchors, a solved pose meets them: exactly, or within the hand
                // prior's slip (its fallback accepts twice the bound).
                if n <= 3 {
                    let rms_px = (solution.residuals_px.iter().map(|r| r * r).sum::<f64>()
                        / n.max(1) as f64)
                        .sqrt();
                    let tolerance_px = if is_exact { 0.0 } else { 2.0 * max_slip_px };
                    assert!(
                        rms_px <= tolerance_px + 1e-6 * (1.0 + scale),
                        "case {case} (exact: {is_exact}): {:?}",
                        solution.residuals_px
                    );
                }
            }
            SolveStatus::Failed(_) => assert_eq!(solution.camera_from_lidar, asked, "case {case}"),
        }
    }
    println!("garbage: {num_solved} of 800 solved");
}

/// Anchors at `pixels`, their points `depths_m` in front of the camera at `camera_from_lidar`.
fn anchors_at(
    camera: &CameraModel,
    camera_from_lidar: &RigidTransform,
    pixels: &[DVec2],
    depths_m: &[f64],
) -> Vec<Anchor> {
    pixels
        .iter()
        .zip(depths_m)
        .map(|(pixel, depth_m)| {
            let ray = camera.unproject(*pixel).unwrap();
            let point_in_camera = ray * (depth_m / ray.z);
            Anchor {
                id: String::new(),
                point_in_lidar: camera_from_lidar
                    .inverse()
                    .transform_point(point_in_camera)
                    .to_array(),
                pixel: camera.project(point_in_camera).unwrap().to_array(),
            }
        })
        .collect()
}

#[test]
fn anchors_that_see_every_direction_are_met_exactly_with_the_hand_prior() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let mut solver = AnchorSolver::default();
    let mut solution = AnchorSolution::default();
    let (mut worst_rad, mut worst_m) = (0.0_f64, 0.0_f64);
    for (name, camera) in cameras() {
        let (w, h) = (f64::from(camera.width), f64::from(camera.height));
        for case in 0..50 {
            // Four to six near points spread over the image and in depth: every direction moves
            // some pin by far more than the hand prior's threshold. (Three anchors, even placed
            // like this, leave one direction with a curvature of only 30–700 px²/m²: there the
            // hand prior acts, as it should.)
            let n = 4 + case % 3;
            let pixels: Vec<DVec2> = (0..n)
                .map(|k| {
                    let corner = [
                        (0.2, 0.2),
                        (0.8, 0.25),
                        (0.5, 0.8),
                        (0.25, 0.7),
                        (0.75, 0.75),
                    ][k % 5];
                    DVec2::new(
                        w * (corner.0 + rng.random_range(-0.05..0.05)),
                        h * (corner.1 + rng.random_range(-0.05..0.05)),
                    )
                })
                .collect();
            let depths_m: Vec<f64> = (0..n)
                .map(|k| [2.0, 5.0, 3.0, 6.0, 2.5, 4.0][k % 6] + rng.random_range(-0.3..0.3))
                .collect();
            let truth = random_pose(&mut rng);
            let anchors = anchors_at(&camera, &truth, &pixels, &depths_m);
            let asked = perturbed(&mut rng, &truth, 0.01, 0.1);
            solver.solve_into(&asked, &anchors, &camera, &mut solution);
            assert_eq!(solution.status, SolveStatus::Solved, "{name} case {case}");
            let (rotation_rad, translation_m) = solution.camera_from_lidar.distance_to(&truth);
            worst_rad = worst_rad.max(rotation_rad);
            worst_m = worst_m.max(translation_m);
        }
    }
    println!("well-placed exact anchors, hand prior on: worst {worst_rad:e} rad, {worst_m:e} m");
    assert!(
        worst_rad <= 1e-9 && worst_m <= 1e-9,
        "{worst_rad:e} rad, {worst_m:e} m"
    );
}

#[test]
fn nearly_collinear_noisy_anchors_leave_the_weak_direction_to_the_hand() {
    // Three picks (1.5 px noise) nearly on one line, 8–20 m away: the roll about that line rests
    // on the noise alone. The exact fit turns the camera by whatever the noise says; the hand
    // prior keeps the hand's roll there, with pins slipping by at most its bound.
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let (_, camera) = cameras()[1];
    let mut exact = exact_solver();
    let mut with_hand_prior = AnchorSolver::default();
    let max_slip_px = with_hand_prior.params.hand_prior_max_slip_px;
    let (mut exact_m, mut hand_m) = (Vec::new(), Vec::new());
    let mut worst_slip_px = 0.0_f64;
    for case in 0..60 {
        let truth = random_pose(&mut rng);
        let row = rng.random_range(300.0..500.0);
        let pixels: Vec<DVec2> = [300.0, 640.0, 980.0]
            .iter()
            .map(|u| {
                DVec2::new(
                    u + rng.random_range(-20.0..20.0),
                    row + rng.random_range(-3.0..3.0),
                )
            })
            .collect();
        let depths_m = [8.0, 14.0, 20.0].map(|d: f64| d + rng.random_range(-1.0..1.0));
        let mut anchors = anchors_at(&camera, &truth, &pixels, &depths_m);
        for anchor in &mut anchors {
            anchor.pixel[0] += gaussian(&mut rng, 1.5);
            anchor.pixel[1] += gaussian(&mut rng, 1.5);
        }
        let asked = perturbed(&mut rng, &truth, 0.3_f64.to_radians(), 0.05);
        let exact_solution = exact.solve(&asked, &anchors, &camera);
        let solution = with_hand_prior.solve(&asked, &anchors, &camera);
        assert_eq!(solution.status, SolveStatus::Solved, "case {case}");
        if !exact_solution.status.is_solved() {
            continue;
        }
        exact_m.push(exact_solution.camera_from_lidar.distance_to(&truth).1);
        hand_m.push(solution.camera_from_lidar.distance_to(&truth).1);
        let rms = |r: &[f64]| (r.iter().map(|x| x * x).sum::<f64>() / r.len() as f64).sqrt();
        worst_slip_px =
            worst_slip_px.max(rms(&solution.residuals_px) - rms(&exact_solution.residuals_px));
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (exact_median_m, hand_median_m) = (median(&mut exact_m), median(&mut hand_m));
    println!(
        "nearly collinear: camera centre off by a median {exact_median_m:.3} m (exact) and \
         {hand_median_m:.3} m (hand prior), {} cases; worst slip {worst_slip_px:.3} px",
        exact_m.len()
    );
    assert!(exact_m.len() >= 50);
    assert!(
        hand_median_m < 0.5 * exact_median_m,
        "{hand_median_m} m against {exact_median_m} m"
    );
    assert!(
        worst_slip_px <= 2.0 * max_slip_px + 1e-9,
        "{worst_slip_px} px"
    );
}
