//! Every real scan in `../shared/data` decodes, and its TF guess and intrinsics are right.
#![allow(clippy::unwrap_used, clippy::cast_lossless)] // test code: a panic is the failure report

mod common;

use std::collections::BTreeMap;

use serde_json::Value;
use xrcal_server::ingest::decode_mcap;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::scan::ScanLimits;
use xrcal_shared::scan::messages::TfMessageMsg;

type Mat4 = [[f64; 4]; 4];

/// The textbook quaternion → matrix formula, written out independently of `pose.rs`.
fn matrix_from_tf(t: [f64; 3], q: [f64; 4]) -> Mat4 {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (x, y, z, w) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
            t[0],
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
            t[1],
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
            t[2],
        ],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

fn multiply(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut m = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            m[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn rigid_inverse(a: &Mat4) -> Mat4 {
    let mut m = [
        [0.0, 0.0, 0.0, 0.0],
        [0.0; 4],
        [0.0; 4],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = a[j][i];
        }
        m[i][3] = -(0..3).map(|k| a[k][i] * a[k][3]).sum::<f64>();
    }
    m
}

/// `/tf_static` as parent → child matrices, read with the mcap crate's own message stream.
fn tf_static_by_hand(bytes: &[u8]) -> BTreeMap<(String, String), Mat4> {
    let mut edges = BTreeMap::new();
    for message in mcap::MessageStream::new(bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic != "/tf_static" {
            continue;
        }
        for t in TfMessageMsg::decode(&message.data).unwrap().transforms {
            edges.insert(
                (t.header.frame_id, t.child_frame_id),
                matrix_from_tf(t.translation_m, t.rotation_xyzw),
            );
        }
    }
    edges
}

#[test]
fn every_real_scan_decodes_with_the_tf_guess_and_the_truth_files_error() {
    let Some(dir) = common::shared_data_dir() else {
        return;
    };
    let scans = common::scans_below(&dir);
    assert!(
        scans.len() >= 16,
        "expected the 16 real scans, found {}",
        scans.len()
    );
    let mut cameras_checked = 0;
    for path in &scans {
        let bytes = std::fs::read(path).unwrap();
        let scan = decode_mcap(&bytes, &ScanLimits::default())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let truth: Value =
            serde_json::from_slice(&std::fs::read(path.with_file_name("truth.json")).unwrap())
                .unwrap();
        assert_eq!(
            scan.lidar.frame_id,
            truth["lidar_frame"].as_str().unwrap(),
            "{}",
            path.display()
        );
        assert_eq!(
            scan.lidar.len() as u64,
            truth["points"].as_u64().unwrap(),
            "{}",
            path.display()
        );
        let tf = tf_static_by_hand(&bytes);
        let inspect = std::process::Command::new(env!("CARGO_BIN_EXE_xrcal"))
            .arg("inspect")
            .arg(path)
            .arg("--json")
            .output()
            .unwrap();
        assert!(
            inspect.status.success(),
            "{}: {}",
            path.display(),
            String::from_utf8_lossy(&inspect.stderr)
        );
        let inspected: Value = serde_json::from_slice(&inspect.stdout).unwrap();
        let truth_cameras = truth["cameras"].as_array().unwrap();
        assert_eq!(
            scan.cameras.len(),
            truth_cameras.len(),
            "{}",
            path.display()
        );
        for expected in truth_cameras {
            let frame = expected["frame"].as_str().unwrap();
            let camera = scan
                .cameras
                .iter()
                .find(|c| c.name == frame)
                .unwrap_or_else(|| panic!("{}: no camera {frame}", path.display()));
            assert_eq!(
                camera.model.width as u64,
                expected["width"].as_u64().unwrap()
            );
            assert_eq!(
                camera.model.height as u64,
                expected["height"].as_u64().unwrap()
            );
            assert_eq!(
                (camera.image.width, camera.image.height),
                (camera.model.width, camera.model.height)
            );
            assert_eq!(
                camera.image.pixels.len(),
                (camera.image.width * camera.image.height * 3) as usize
            );

            // The guess equals base_from_camera⁻¹ · base_from_lidar composed by hand.
            let base_from_lidar = tf[&("base_link".to_owned(), scan.lidar.frame_id.clone())];
            let base_from_camera = tf[&("base_link".to_owned(), frame.to_owned())];
            let by_hand = multiply(&rigid_inverse(&base_from_camera), &base_from_lidar);
            let decoded = camera.camera_from_lidar_guess.to_row_major();
            let listed = inspected["cameras"]
                .as_array()
                .unwrap()
                .iter()
                .find(|c| c["name"] == frame)
                .unwrap();
            assert_eq!(listed["intrinsics"]["width"], expected["width"]);
            assert_eq!(
                listed["intrinsics"]["distortion"]["model"]
                    .as_str()
                    .unwrap()
                    .replace("none", "plumb_bob"),
                expected["distortion_model"].as_str().unwrap()
            );
            let printed: Mat4 =
                serde_json::from_value(listed["camera_from_lidar"].clone()).unwrap();
            for i in 0..4 {
                for j in 0..4 {
                    let diff = (by_hand[i][j] - decoded[i][j]).abs();
                    assert!(
                        diff < 1e-9,
                        "{} {frame}: entry ({i},{j}) differs by {diff:e}",
                        path.display()
                    );
                    let diff = (by_hand[i][j] - printed[i][j]).abs();
                    assert!(
                        diff < 1e-9,
                        "{} {frame}: inspect prints entry ({i},{j}) off by {diff:e}",
                        path.display()
                    );
                }
            }

            // And it is as far from the truth as truth.json says (rounded to 4 decimals there).
            let truth_matrix: Mat4 =
                serde_json::from_value(expected["camera_from_lidar"].clone()).unwrap();
            let truth_pose = RigidTransform::from_row_major(&truth_matrix).unwrap();
            let (angle_rad, distance_m) = truth_pose.distance_to(&camera.camera_from_lidar_guess);
            let error = &expected["initial_guess_error"];
            let expected_deg = error["rotation_deg"].as_f64().unwrap();
            let expected_m = error["translation_m"].as_f64().unwrap();
            assert!(
                (angle_rad.to_degrees() - expected_deg).abs() < 1e-4,
                "{} {frame}: {} vs {expected_deg}",
                path.display(),
                angle_rad.to_degrees()
            );
            assert!(
                (distance_m - expected_m).abs() < 1e-4,
                "{} {frame}: {distance_m} vs {expected_m}",
                path.display()
            );
            cameras_checked += 1;
        }
    }
    assert!(cameras_checked >= 25, "checked {cameras_checked} cameras");
}
