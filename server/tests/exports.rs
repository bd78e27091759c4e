//! Every export read by the program a user would read it with (`tests/exports/check_exports.py`:
//! OpenCV's `FileStorage` and `projectPoints`, a URDF parser, a KITTI devkit-style and an
//! OpenPCDet-style calib reader, a YAML parser for tf_static and Autoware, JSON for koide3's
//! `calib.json`), on an undistorted, a distorted, a fisheye and a rational-polynomial camera.
//! The numbers are checked, not the text: each file's pose and camera project points to the
//! pixels `CameraModel::project` gives.
#![allow(clippy::unwrap_used)] // test code: a panic is the failure report

mod common;

use std::path::Path;
use std::process::Command;

use glam::DVec3;
use serde_json::json;
use xrcal_server::export::{ExportError, ExportFormat, ExportOptions, Extrinsic, render};
use xrcal_shared::camera::{CameraModel, Distortion};
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::{JobResult, ResultMethod, Uncertainty};
use xrcal_shared::scan::tf::LidarMount;

fn cameras() -> Vec<(&'static str, CameraModel)> {
    let pinhole = CameraModel::pinhole(1242, 375, 721.5377, 721.5377, 609.5593, 172.854);
    let distorted = CameraModel {
        distortion: Distortion::PlumbBob {
            k1: -0.28,
            k2: 0.07,
            p1: 0.0012,
            p2: -0.0004,
            k3: -0.008,
        },
        ..CameraModel::pinhole(1920, 1080, 1000.0, 1002.0, 955.0, 541.0)
    };
    let fisheye = CameraModel {
        distortion: Distortion::Equidistant {
            k1: 0.012,
            k2: -0.004,
            k3: 0.0008,
            k4: -0.0001,
        },
        ..CameraModel::pinhole(1280, 960, 420.0, 421.0, 641.0, 479.0)
    };
    let rational = CameraModel {
        distortion: Distortion::RationalPolynomial {
            k1: 0.3,
            k2: -0.05,
            p1: 0.0005,
            p2: 0.0002,
            k3: 0.001,
            k4: 0.62,
            k5: -0.02,
            k6: 0.004,
        },
        ..CameraModel::pinhole(1600, 900, 1260.0, 1261.0, 800.0, 450.0)
    };
    vec![
        ("pinhole", pinhole),
        ("plumb_bob", distorted),
        ("fisheye", fisheye),
        ("rational", rational),
    ]
}

#[test]
fn every_export_is_read_right_by_its_consumer() {
    let python = common::venv_python();
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("exports-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // A KITTI-like pose: the lidar's x forward is the camera's z.
    let camera_from_lidar = RigidTransform::from_rotation_vector(
        DVec3::new(1.2, -1.21, 1.19),
        DVec3::new(0.06, -0.075, -0.27),
    );
    let result = JobResult {
        camera_from_lidar: camera_from_lidar.into(),
        uncertainty: Some(Uncertainty {
            rotation_deg: 0.21,
            translation_m: 0.02,
        }),
        covariance: None,
        method: ResultMethod::ManualRefined,
        refinement: None,
        anchors: Vec::new(),
        submitted_by: Some("alice".into()),
        delivered_at: "2026-12-25T12:00:00Z".into(),
    };
    // The lidar and the camera hang from a sensor kit's base.
    let mount = LidarMount {
        parent_frame: "sensor_kit_base_link".to_owned(),
        parent_from_camera: RigidTransform::from_rotation_vector(
            DVec3::new(-1.2, 1.2, -1.2),
            DVec3::new(0.4, 0.1, -0.2),
        ),
    };
    let mut written = 0;
    for (case, camera) in cameras() {
        let case_dir = dir.join(case);
        std::fs::create_dir_all(&case_dir).unwrap();
        let extrinsic = Extrinsic {
            job_id: "job_7-cam2",
            lidar_frame: "velo_link",
            camera_frame: "cam2_optical",
            result: &result,
            camera: &camera,
            lidar_mount: Some(&mount),
        };
        // Points spread over the middle of the image, 4–30 m away, as the lidar sees them.
        let mut points_in_lidar = Vec::new();
        let mut pixels = Vec::new();
        let lidar_from_camera = camera_from_lidar.inverse();
        for i in 0..5 {
            for j in 0..4 {
                let depth_m = 4.0 + 6.5 * f64::from(i);
                let x = (f64::from(i) - 2.0) * 0.18 * depth_m;
                let y = (f64::from(j) - 1.5) * 0.08 * depth_m;
                let in_camera = DVec3::new(x, y, depth_m);
                let pixel = camera.project(in_camera).unwrap();
                points_in_lidar.push(lidar_from_camera.transform_point(in_camera).to_array());
                pixels.push(pixel.to_array());
            }
        }
        let expected = json!({
            "camera_from_lidar": camera_from_lidar.to_row_major(),
            "lidar_parent_frame": mount.parent_frame,
            "parent_from_camera": mount.parent_from_camera.to_row_major(),
            "lidar_frame": extrinsic.lidar_frame,
            "camera_frame": extrinsic.camera_frame,
            "distortion_model": camera.distortion.ros_model_name(),
            "has_distortion": camera.distortion.coefficients().iter().any(|k| *k != 0.0),
            "camera_matrix": [[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]],
            "points_in_lidar": points_in_lidar,
            "pixels": pixels,
        });
        std::fs::write(case_dir.join("expected.json"), expected.to_string()).unwrap();
        for format in ExportFormat::ALL {
            let rendered = render(format, &extrinsic, ExportOptions::default());
            let text = match (format, case, rendered) {
                (_, _, Ok(text)) => text,
                (ExportFormat::Kitti, _, Err(ExportError::DistortionDropped { .. })) => {
                    // Refused unless asked; asked, it is written without the distortion.
                    let lossy = ExportOptions {
                        drop_distortion: true,
                    };
                    render(format, &extrinsic, lossy).unwrap()
                }
                (
                    ExportFormat::DvlcCalib,
                    "rational",
                    Err(ExportError::ModelUnsupported { .. }),
                ) => {
                    continue;
                }
                (format, case, Err(e)) => panic!("{case}: {format:?} refused: {e}"),
            };
            std::fs::write(case_dir.join(format.file_name("job")), text).unwrap();
            written += 1;
        }
    }
    assert_eq!(
        written,
        4 * ExportFormat::ALL.len() - 1,
        "all but dvlc-calib of rational"
    );
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/exports/check_exports.py");
    let output = Command::new(&python)
        .arg(&script)
        .arg(&dir)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&output.stdout);
    eprintln!("{report}{}", String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "a consumer read an export wrong");
    assert_eq!(
        report.lines().filter(|l| l.starts_with("ok ")).count(),
        written,
        "every file was checked"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
