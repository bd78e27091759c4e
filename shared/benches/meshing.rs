//! Meshing speed on a VLS-128-like sweep: 128 rings over −25°..+15°, 1800 firings a turn
//! (230 400 points), of a simple analytic street: ground, two façades, a distant ring wall, poles
//! and parked cars (boxes). Run with `cargo bench -p xrcal-shared --bench meshing`. The same mesh
//! serves the ray casts of anchor picking: brute force against the [`RayIndex`].

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::DVec3;
use std::hint::black_box;
use xrcal_shared::mesh::{MeshingParams, RayIndex, build_mesh};
use xrcal_shared::scan::PointCloud;

const RINGS: usize = 128;
const FIRINGS: usize = 1800;
const GROUND_Z: f64 = -1.8;

/// Distance from the origin along the unit ray `d` to the nearest surface of the street.
fn cast(d: [f64; 3]) -> f64 {
    let mut best = f64::INFINITY;
    let mut consider = |t: f64| {
        if t > 1e-6 && t < best {
            best = t;
        }
    };
    if d[2] < 0.0 {
        consider(GROUND_Z / d[2]);
    }
    // Façades at y = +8 m and y = −9 m, a ring wall at 60 m.
    if d[1] > 0.0 {
        consider(8.0 / d[1]);
    }
    if d[1] < 0.0 {
        consider(-9.0 / d[1]);
    }
    let horizontal = d[0].hypot(d[1]);
    if horizontal > 1e-9 {
        consider(60.0 / horizontal);
    }
    for k in 0..10 {
        let x = -40.0 + 8.0 * f64::from(k);
        // A pole of radius 0.12 m at (x, 6.5), up to 4 m.
        let (cx, cy, r) = (x, 6.5, 0.12);
        let a = d[0] * d[0] + d[1] * d[1];
        let b = -2.0 * (d[0] * cx + d[1] * cy);
        let c = cx * cx + cy * cy - r * r;
        let disc = b * b - 4.0 * a * c;
        if a > 1e-12 && disc >= 0.0 {
            let t = (-b - disc.sqrt()) / (2.0 * a);
            if t * d[2] < 4.0 {
                consider(t);
            }
        }
        // A parked car: a box from (x + 2, −6, ground) to (x + 6.5, −4.2, −0.3).
        let (lo, hi) = ([x + 2.0, -6.0, GROUND_Z], [x + 6.5, -4.2, -0.3]);
        let (mut near, mut far) = (f64::NEG_INFINITY, f64::INFINITY);
        for axis in 0..3 {
            if d[axis].abs() < 1e-12 {
                if !(lo[axis]..=hi[axis]).contains(&0.0) {
                    near = f64::INFINITY;
                }
                continue;
            }
            let (t0, t1) = (lo[axis] / d[axis], hi[axis] / d[axis]);
            near = near.max(t0.min(t1));
            far = far.min(t0.max(t1));
        }
        if near <= far {
            consider(near);
        }
    }
    best
}

fn vls128_like_cloud() -> PointCloud {
    let mut positions_m = Vec::with_capacity(RINGS * FIRINGS);
    let mut intensities = Vec::with_capacity(RINGS * FIRINGS);
    let mut rings = Vec::with_capacity(RINGS * FIRINGS);
    let mut noise_state = 0x2545_F491_4F6C_DD1Du64;
    for ring in 0..RINGS {
        let elevation = (-25.0 + 40.0 * ring as f64 / (RINGS - 1) as f64).to_radians();
        for firing in 0..FIRINGS {
            let azimuth = (-180.0 + 0.1 + 360.0 * firing as f64 / FIRINGS as f64).to_radians();
            let d = [
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            ];
            let t = cast(d);
            if !t.is_finite() || t > 200.0 {
                continue;
            }
            // xorshift noise, ±2 cm.
            noise_state ^= noise_state << 13;
            noise_state ^= noise_state >> 7;
            noise_state ^= noise_state << 17;
            let t = t + ((noise_state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.04;
            positions_m.push([(d[0] * t) as f32, (d[1] * t) as f32, (d[2] * t) as f32]);
            intensities.push((t * 7.0 % 100.0) as f32);
            rings.push(ring as u16);
        }
    }
    PointCloud {
        frame_id: "lidar".into(),
        positions_m,
        intensities: Some(intensities),
        rings: Some(rings),
    }
}

fn meshing(c: &mut Criterion) {
    let with_rings = vls128_like_cloud();
    let scan_order = PointCloud {
        rings: None,
        ..with_rings.clone()
    };
    let params = MeshingParams::default();
    let mut group = c.benchmark_group("meshing");
    group.throughput(Throughput::Elements(with_rings.positions_m.len() as u64));
    group.sample_size(30);
    group.bench_function("vls128_scan_order", |b| {
        b.iter(|| build_mesh(black_box(&scan_order), &params));
    });
    group.bench_function("vls128_ring_field", |b| {
        b.iter(|| build_mesh(black_box(&with_rings), &params));
    });
    group.finish();
}

/// One anchor pick: a ray from 1.5 m behind and above the lidar into the street, as the XR client
/// casts it every frame while an anchor is dragged.
fn ray_cast(c: &mut Criterion) {
    let mesh =
        build_mesh(&vls128_like_cloud(), &MeshingParams::default()).expect("the street meshes");
    let origin = DVec3::new(-1.5, 0.3, 0.5);
    let direction = DVec3::new(1.0, 0.35, -0.12);
    let index = RayIndex::new(&mesh);
    assert_eq!(
        index.hit(origin, direction),
        mesh.ray_hit(origin, direction)
    );
    assert!(index.hit(origin, direction).is_some());
    let mut group = c.benchmark_group("ray_cast");
    group.sample_size(20);
    group.bench_function(
        format!("brute_force_{}_triangles", mesh.triangles.len()),
        |b| {
            b.iter(|| mesh.ray_hit(black_box(origin), black_box(direction)));
        },
    );
    group.bench_function("ray_index", |b| {
        b.iter(|| index.hit(black_box(origin), black_box(direction)));
    });
    group.bench_function("ray_index_build", |b| {
        b.iter(|| RayIndex::new(black_box(&mesh)));
    });
    group.finish();
}

criterion_group!(benches, meshing, ray_cast);
criterion_main!(benches);
