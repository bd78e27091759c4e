//! Anchor solver speed per call, as the browser calls it every frame: a reused solver, the asked
//! pose a small hand motion away from the pose that meets the anchors, anchors 3–40 m away on a
//! 1920×1200 camera (pinhole and plumb_bob). 0–8 anchors; the budget is 50 µs for up to four.
//! Run with `cargo bench -p xrcal-shared --bench anchors`.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use glam::{DQuat, DVec2, DVec3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xrcal_shared::anchors::{AnchorParams, AnchorSolution, AnchorSolver};
use xrcal_shared::camera::{CameraModel, Distortion};
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::Anchor;

/// Distinct scenes per measurement, cycled, so one lucky geometry does not decide the number.
const NUM_SCENES: usize = 64;

fn cameras() -> [(&'static str, CameraModel); 2] {
    let pinhole = CameraModel::pinhole(1920, 1200, 1000.0, 1000.0, 959.5, 599.5);
    [
        ("pinhole", pinhole),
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
                ..pinhole
            },
        ),
    ]
}

/// `(asked, anchors)`: anchors exactly met by a random pose, asked 2 mrad / 1 cm from it.
fn scene(
    rng: &mut ChaCha8Rng,
    camera: &CameraModel,
    num_anchors: usize,
) -> (RigidTransform, Vec<Anchor>) {
    let truth = RigidTransform::from_rotation_vector(
        DVec3::new(
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
        ),
        DVec3::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
        ),
    );
    let lidar_from_camera = truth.inverse();
    let mut anchors = Vec::with_capacity(num_anchors);
    while anchors.len() < num_anchors {
        let pixel = DVec2::new(
            rng.random_range(50.0..1870.0),
            rng.random_range(50.0..1150.0),
        );
        let Some(ray) = camera.unproject(pixel) else {
            continue;
        };
        let is_apart = anchors
            .iter()
            .all(|a: &Anchor| (DVec2::from_array(a.pixel) - pixel).length() > 80.0);
        if !is_apart {
            continue;
        }
        let point_in_camera = ray * (rng.random_range(3.0..40.0) / ray.z);
        anchors.push(Anchor {
            id: format!("a{}", anchors.len()),
            point_in_lidar: lidar_from_camera
                .transform_point(point_in_camera)
                .to_array(),
            pixel: pixel.to_array(),
        });
    }
    let turn = DQuat::from_scaled_axis(DVec3::new(0.002, -0.001, 0.0015));
    let rotation = turn * truth.rotation;
    let centre = lidar_from_camera.translation_m + DVec3::new(0.006, -0.005, 0.004);
    let asked = RigidTransform {
        rotation,
        translation_m: -(rotation * centre),
    };
    (asked, anchors)
}

fn bench_anchors(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (name, camera) in cameras() {
        let mut group = c.benchmark_group(format!("anchors_{name}"));
        for num_anchors in [0, 1, 2, 3, 4, 6, 8] {
            let scenes: Vec<_> = (0..NUM_SCENES)
                .map(|_| scene(&mut rng, &camera, num_anchors))
                .collect();
            // The default solver, and for 3–4 anchors also the one without the hand prior
            // (least squares alone), to show what the prior costs.
            let exact = AnchorParams {
                hand_prior_px_per_m: 0.0,
                ..AnchorParams::default()
            };
            let variants: &[(&str, AnchorParams)] = if matches!(num_anchors, 3 | 4) {
                &[("", AnchorParams::default()), ("exact_", exact)]
            } else {
                &[("", AnchorParams::default())]
            };
            for (prefix, params) in variants {
                let mut solver = AnchorSolver::new(*params);
                let mut solution = AnchorSolution::default();
                let mut next = 0;
                let id = BenchmarkId::from_parameter(format!("{prefix}{num_anchors}"));
                group.bench_function(id, |b| {
                    b.iter(|| {
                        let (asked, anchors) = &scenes[next % NUM_SCENES];
                        next += 1;
                        solver.solve_into(
                            black_box(asked),
                            black_box(anchors),
                            &camera,
                            &mut solution,
                        );
                        assert!(solution.status.is_solved());
                        black_box(&solution);
                    });
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, bench_anchors);
criterion_main!(benches);
