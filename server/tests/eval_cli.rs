//! `xrcal eval` on one real KITTI scan: the command runs, its `--json` has the shape `docs/api.md`
//! gives, and refinement from a start 1° and 10 cm off brings the rotation closer to the truth.
//! Skips (with a message) when `../shared/data` is absent.
#![allow(clippy::unwrap_used)] // test code: a panic is the failure report

mod common;

use std::process::Command;

use serde_json::Value;

#[test]
fn eval_refines_one_kitti_scan_from_a_perturbed_start() {
    let Some(data) = common::shared_data_dir() else {
        return;
    };
    // A scan where this start converges (0.19° in the study). Not every start does:
    // training_000001 from the same seed ends 1.8° off, one of the study's failures.
    let scan_dir = data.join("kitti/training_000009");
    if !scan_dir.join("scan.mcap").is_file() {
        eprintln!("SKIP: {} has no scan.mcap", scan_dir.display());
        return;
    }
    let output = Command::new(env!("CARGO_BIN_EXE_xrcal"))
        .arg("eval")
        .arg(&scan_dir)
        .args(["--operator", "none", "--seeds", "1", "--json"])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "xrcal eval failed: {}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    let report: Value = serde_json::from_slice(&output.stdout).unwrap();
    let rows = report["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 1, "{report:#}");
    let row = &rows[0];
    assert_eq!(row["operator"], "none");
    assert!(row["scan"].as_str().unwrap().ends_with("scan.mcap"));
    for key in ["initial", "manual", "camera_from_lidar"] {
        let matrix = row[key].as_array().unwrap();
        assert_eq!(matrix.len(), 4, "{key}");
        assert!(
            matrix.iter().all(|r| r.as_array().unwrap().len() == 4),
            "{key}"
        );
    }
    let error = &row["error"];
    let component = |key: &str| error[key].as_f64().unwrap();
    let rotation_deg =
        (component("rx_deg").powi(2) + component("ry_deg").powi(2) + component("rz_deg").powi(2))
            .sqrt();
    let translation_m =
        (component("tx_m").powi(2) + component("ty_m").powi(2) + component("tz_m").powi(2)).sqrt();
    assert!(row["refused"].is_null(), "refused: {}", row["refused"]);
    assert!(
        rotation_deg < 0.6,
        "rotation error {rotation_deg:.3}° after refinement from a 1° start"
    );
    assert!(
        translation_m < 0.15,
        "translation error {translation_m:.3} m after refinement from a 10 cm start"
    );
    let uncertainty_deg = row["uncertainty"]["rotation_deg"].as_f64().unwrap();
    assert!(
        uncertainty_deg > 0.0 && uncertainty_deg < 1.0,
        "reported rotation uncertainty {uncertainty_deg}°"
    );
    assert!(row["millis"].as_f64().unwrap() > 0.0);
    assert_eq!(report["summary"]["runs"], 1);
}
