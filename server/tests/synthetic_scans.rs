//! Synthetic scans survive the trip through MCAP unchanged, and the CLI reads them.
#![allow(clippy::unwrap_used, clippy::cast_lossless)] // test code: a panic is the failure report

mod common;

use std::io::Cursor;
use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;
use xrcal_server::ingest::decode_mcap;
use xrcal_server::mcap_write::{ChunkCompression, write_mcap};
use xrcal_shared::scan::ScanLimits;
use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

fn small(preset: LidarPreset, seed: u64, include_ring_field: bool) -> SynthOptions {
    SynthOptions {
        image_width: 480,
        image_height: 300,
        include_ring_field,
        ..SynthOptions::new(preset, seed)
    }
}

#[test]
fn a_synthetic_scan_round_trips_through_mcap() {
    for (compression, include_ring_field) in [
        (ChunkCompression::Zstd, true),
        (ChunkCompression::Lz4, false),
        (ChunkCompression::None, true),
    ] {
        let synthetic = synthesize(&small(LidarPreset::Vlp16, 3, include_ring_field));
        let bytes = write_mcap(
            &synthetic.scan,
            1_700_000_000_000_000_000,
            compression,
            Cursor::new(Vec::new()),
        )
        .unwrap()
        .into_inner();
        let decoded = decode_mcap(&bytes, &ScanLimits::default()).unwrap();
        let original = &synthetic.scan;
        assert_eq!(decoded.lidar, original.lidar, "{compression:?}");
        assert_eq!(decoded.cameras.len(), 1);
        let (a, b) = (&decoded.cameras[0], &original.cameras[0]);
        assert_eq!(a.name, b.name);
        assert_eq!(a.model, b.model);
        assert_eq!(a.image, b.image, "PNG is lossless");
        let (angle, distance) = a
            .camera_from_lidar_guess
            .distance_to(&b.camera_from_lidar_guess);
        assert!(angle < 1e-12 && distance < 1e-12, "{angle} {distance}");
        let (angle, _) = a
            .camera_from_lidar_guess
            .distance_to(&synthetic.truth[0].camera_from_lidar);
        assert!((angle - synthetic.truth[0].initial_guess_error_rad).abs() < 1e-12);
    }
}

/// `xrcal synth --lidar vlp16 --seed SEED [extra] --out DIR/scan.mcap`, then `xrcal inspect --json`
/// on it: the folder, the scan's `truth.json` and what inspect printed.
fn synth_and_inspect(dir_name: &str, seed: &str, extra: &[&str]) -> (PathBuf, Value, Value) {
    let dir = common::temp_dir(dir_name);
    let scan = dir.join("scan.mcap");
    let xrcal = env!("CARGO_BIN_EXE_xrcal");
    let status = Command::new(xrcal)
        .args(["synth", "--lidar", "vlp16", "--seed", seed])
        .args(extra)
        .arg("--out")
        .arg(&scan)
        .status()
        .unwrap();
    assert!(status.success());
    let truth: Value =
        serde_json::from_slice(&std::fs::read(dir.join("truth.json")).unwrap()).unwrap();
    let out = Command::new(xrcal)
        .arg("inspect")
        .arg(&scan)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (dir, truth, serde_json::from_slice(&out.stdout).unwrap())
}

#[test]
fn synth_fisheye_writes_an_equidistant_camera_that_inspect_decodes() {
    let (_, truth, inspected) = synth_and_inspect("synth-fisheye", "2", &["--fisheye"]);
    assert_eq!(truth["cameras"][0]["distortion_model"], "equidistant");
    let intrinsics = &inspected["cameras"][0]["intrinsics"];
    assert_eq!(
        intrinsics["distortion"]["model"], "equidistant",
        "{intrinsics}"
    );
    // The distorted angle θ_d reaches 75° at the image edge: fx = 960 px / 75° (in radians).
    let fx = intrinsics["fx"].as_f64().unwrap();
    assert!(
        (fx - 960.0 / 75f64.to_radians()).abs() < 1e-6,
        "{intrinsics}"
    );
}

#[test]
fn synth_then_inspect_and_mesh_on_the_command_line() {
    let (dir, truth, inspected) = synth_and_inspect("synth-cli", "5", &[]);
    let scan = dir.join("scan.mcap");
    let xrcal = env!("CARGO_BIN_EXE_xrcal");
    assert_eq!(inspected["lidar"]["points"], truth["points"]);
    assert_eq!(
        inspected["cameras"][0]["name"],
        truth["cameras"][0]["frame"]
    );
    assert_eq!(
        inspected["cameras"][0]["intrinsics"]["distortion"]["model"],
        "plumb_bob"
    );

    let glb = dir.join("mesh.glb");
    let out = Command::new(xrcal)
        .arg("mesh")
        .arg(&scan)
        .arg("-o")
        .arg(&glb)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let triangles = summary["triangles"].as_u64().unwrap();
    assert!(triangles > 1000, "{summary}");
    assert!(summary["vertices"].as_u64().unwrap() < summary["points"].as_u64().unwrap());
    let mesh = xrcal_shared::mesh::read_glb(&std::fs::read(&glb).unwrap()).unwrap();
    assert_eq!(mesh.triangles.len() as u64, triangles);

    // A broken file gives a JSON error with a code and a non-zero exit.
    std::fs::write(dir.join("broken.mcap"), b"definitely not mcap").unwrap();
    let out = Command::new(xrcal)
        .arg("inspect")
        .arg(dir.join("broken.mcap"))
        .arg("--json")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let error: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(error["error"]["code"], "not_mcap");
}

/// A server that cannot be reached is exit status 6 (try again later), not a refusal (3), for
/// `upload` and for `health`.
#[test]
fn an_unreachable_server_is_its_own_exit_status() {
    let (dir, _, _) = synth_and_inspect("unreachable", "5", &[]);
    // A port nothing listens on: bound, then closed.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let out = Command::new(env!("CARGO_BIN_EXE_xrcal"))
        .args(["upload", "--server", &format!("http://127.0.0.1:{port}")])
        .args(["--token", "xrcal_vehicle_x", "--attempts", "1"])
        .arg(dir.join("scan.mcap"))
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(6),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let health = Command::new(env!("CARGO_BIN_EXE_xrcal"))
        .args(["health", "--server", &format!("http://127.0.0.1:{port}")])
        .output()
        .unwrap();
    assert_eq!(health.status.code(), Some(6));
}
