//! Automatic refinement's runtime on a real KITTI scan (one thread), from a start 1° and 10 cm off
//! the truth. Run with `cargo bench -p xrcal-server --bench refine`; skips without
//! `../shared/data`. The bound is 10 s per KITTI scan in release on one core.
#![allow(clippy::unwrap_used)] // test code: a panic is the failure report

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use serde::Deserialize;
use xrcal_server::ingest::decode_mcap;
use xrcal_shared::eval::perturbed_start;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::refine::{RefineInput, RefineOptions, refine};
use xrcal_shared::scan::ScanLimits;

#[derive(Deserialize)]
struct Truth {
    cameras: Vec<TruthCamera>,
}

#[derive(Deserialize)]
struct TruthCamera {
    frame: String,
    camera_from_lidar: RigidTransform,
}

fn refinement(c: &mut Criterion) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/kitti/training_000003");
    let (Ok(bytes), Ok(truth)) = (
        std::fs::read(dir.join("scan.mcap")),
        std::fs::read_to_string(dir.join("truth.json")),
    ) else {
        eprintln!(
            "SKIP: {} not found; the refinement benchmark needs ../shared/data",
            dir.display()
        );
        return;
    };
    let scan = decode_mcap(&bytes, &ScanLimits::default()).unwrap();
    let truth: Truth = serde_json::from_str(&truth).unwrap();
    let camera_truth = &truth.cameras[0];
    let camera = scan
        .cameras
        .iter()
        .find(|c| c.name == camera_truth.frame)
        .unwrap();
    let start = perturbed_start(&camera_truth.camera_from_lidar, 1.0, 0.1, 7);
    let options = RefineOptions::default();
    let mut group = c.benchmark_group("refine");
    // A few seconds an iteration: ten samples, with the time they need.
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(50));
    group.bench_function("kitti_training_000003_from_1deg_10cm", |b| {
        b.iter(|| {
            refine(
                black_box(&RefineInput {
                    cloud: &scan.lidar,
                    image: &camera.image,
                    camera: &camera.model,
                    start,
                    anchors: &[],
                    hand_aligned: None,
                }),
                &options,
            )
            .cost_final
        });
    });
    group.finish();
}

criterion_group!(benches, refinement);
criterion_main!(benches);
