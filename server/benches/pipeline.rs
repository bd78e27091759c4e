//! The ingest pipeline's speed: meshing a VLS-128 synthetic street (~220k points) and decoding a
//! real KITTI scan. Run with `cargo bench -p xrcal-server --bench pipeline`.
#![allow(clippy::unwrap_used, clippy::cast_lossless)] // test code: a panic is the failure report

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use xrcal_server::ingest::decode_mcap;
use xrcal_shared::mesh::{MeshingParams, build_mesh};
use xrcal_shared::scan::ScanLimits;
use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

fn meshing(c: &mut Criterion) {
    let options = SynthOptions {
        image_width: 320,
        image_height: 200,
        ..SynthOptions::new(LidarPreset::Vls128, 1)
    };
    let cloud = synthesize(&options).scan.lidar;
    let params = MeshingParams::default();
    let mut group = c.benchmark_group("meshing");
    group.throughput(Throughput::Elements(cloud.len() as u64));
    group.bench_function(
        format!("vls128_synthetic_{}k_points", cloud.len() / 1000),
        |b| b.iter(|| build_mesh(black_box(&cloud), &params).map(|m| m.triangles.len())),
    );
    group.finish();
}

fn decoding(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/kitti/training_000003/scan.mcap");
    let Ok(bytes) = std::fs::read(&path) else {
        eprintln!(
            "SKIP: {} not found; the KITTI decode benchmark needs ../shared/data",
            path.display()
        );
        return;
    };
    let limits = ScanLimits::default();
    let scan = decode_mcap(&bytes, &limits).unwrap();
    let params = MeshingParams::default();
    let mut meshing = c.benchmark_group("meshing");
    meshing.throughput(Throughput::Elements(scan.lidar.len() as u64));
    meshing.bench_function("kitti_training_000003", |b| {
        b.iter(|| build_mesh(black_box(&scan.lidar), &params).map(|m| m.triangles.len()));
    });
    meshing.finish();
    let mut group = c.benchmark_group("decode");
    group.throughput(Throughput::Bytes(bytes.len() as u64));
    group.bench_function("kitti_training_000003", |b| {
        b.iter(|| decode_mcap(black_box(&bytes), &limits).map(|s| s.lidar.len()));
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = meshing, decoding
}
criterion_main!(benches);
