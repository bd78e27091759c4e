//! The calibration client end to end in headless Chromium (playwright-core, IWER for the
//! headset), against a real `xrcal serve --demo` child process: `tests/browser/run.mjs` acts
//! like a person (signs in, claims the demo job, drags, clicks, squeezes, cuts the WebSocket,
//! submits) and reports; these tests check on the server's side what must hold — the edit log
//! (contiguous, every acknowledged edit there, anchors on the mesh, anchors held to ≤ 0.5 px by
//! every later pose), the pose the controller's motion asked for, and the vehicle's result.
//!
//! Needs what `cargo xtask setup` installs: Debian's Chromium, `tests/node_modules`, and the web
//! build in `web/pkg` (`cargo xtask test` builds it first). Screenshots and reports go to
//! `tests/output/`.
#![allow(clippy::unwrap_used, clippy::cast_lossless)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use glam::{DMat4, DVec2, DVec3, DVec4};
use serde_json::Value;
use xrcal_shared::camera::CameraModel;
use xrcal_shared::mesh::{SurfaceMesh, read_glb};
use xrcal_shared::pose::{PoseMatrix, RigidTransform};
use xrcal_shared::protocol::Edit;

use common::child::{ChildServer, raw_pool};

/// One browser at a time: SwiftShader on two cores is slow enough for one.
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn output_dir() -> PathBuf {
    let dir = repo_root().join("tests/output");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn check_prerequisites() {
    let root = repo_root();
    let missing: Vec<String> = [
        (PathBuf::from("/usr/bin/chromium"), "Debian's Chromium"),
        (
            root.join("tests/node_modules/playwright-core"),
            "the npm packages",
        ),
        (root.join("web/pkg/xrcal_client_bg.wasm"), "the web build"),
    ]
    .into_iter()
    .filter(|(path, _)| !path.exists())
    .map(|(path, what)| format!("{what} ({})", path.display()))
    .collect();
    assert!(
        missing.is_empty(),
        "the browser tests need {}: run `cargo xtask setup && cargo xtask build-web` (or `cargo xtask test`)",
        missing.join(", ")
    );
}

/// A demo server with its tokens.
struct Demo {
    server: ChildServer,
    database_url: String,
    job_id: String,
    staff_token: String,
    vehicle_token: String,
}

async fn start_demo(label: &str) -> Demo {
    let dir = common::temp_dir(&format!("browser-{label}"));
    let database_url = format!("sqlite://{}/xrcal.db?mode=rwc", dir.display());
    let web_dir = repo_root().join("web");
    let web_dir = web_dir.to_string_lossy().into_owned();
    let server = ChildServer::start_with_args(
        &database_url,
        &dir.join("blobs"),
        &dir.join("logs"),
        label,
        &[("XRCAL_WEB_DIR", web_dir.as_str())],
        &["--demo"],
    )
    .await
    .unwrap();
    let stdout = std::fs::read_to_string(&server.stdout_path).unwrap();
    let field = |prefix: &str| {
        stdout
            .lines()
            .find_map(|l| l.trim().strip_prefix(prefix))
            .map(|rest| rest.split_whitespace().next().unwrap_or("").to_owned())
            .unwrap_or_else(|| panic!("no `{prefix}` in the demo's output:\n{stdout}"))
    };
    let staff_token = field("staff token:");
    let vehicle_token = field("vehicle token:");
    let link = field("open:");
    let job_id = link
        .split("job=")
        .nth(1)
        .and_then(|rest| rest.split('#').next())
        .unwrap()
        .to_owned();
    Demo {
        server,
        database_url,
        job_id,
        staff_token,
        vehicle_token,
    }
}

/// Runs a scenario of `run.mjs`; its report.
fn run_browser(scenario: &str, demo: &Demo) -> Value {
    let out = output_dir();
    let report_path = out.join(format!("{scenario}.json"));
    let _ = std::fs::remove_file(&report_path);
    let status = Command::new("node")
        .arg(repo_root().join("tests/browser/run.mjs"))
        .arg(scenario)
        .env("XRCAL_URL", &demo.server.base)
        .env("XRCAL_JOB", &demo.job_id)
        .env("XRCAL_STAFF_TOKEN", &demo.staff_token)
        .env("XRCAL_OUT", &out)
        .status()
        .expect("node runs (install Node.js)");
    assert!(
        status.success(),
        "the {scenario} browser scenario failed ({status}); see its output above and the server's log:\n{}",
        demo.server.stderr_tail()
    );
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    print_timeline(scenario, &report);
    report
}

/// Where the scenario's time went (its `timeline`: each step's end in seconds).
fn print_timeline(scenario: &str, report: &Value) {
    let Some(steps) = report["timeline"].as_array() else {
        return;
    };
    let mut previous = 0.0;
    let mut line = format!("{scenario} timeline:");
    for step in steps {
        let at = step["at_s"].as_f64().unwrap_or(previous);
        line.push_str(&format!(
            " {} +{:.1} s;",
            step["step"].as_str().unwrap_or("?"),
            at - previous
        ));
        previous = at;
    }
    eprintln!("{line}");
}

fn pose_of(value: &Value) -> RigidTransform {
    serde_json::from_value::<PoseMatrix>(value.clone())
        .unwrap()
        .transform()
}

async fn demo_assets(demo: &Demo) -> (CameraModel, SurfaceMesh) {
    let (status, camera) = demo
        .server
        .get_json(
            &format!("/api/v1/jobs/{}/camera", demo.job_id),
            &demo.staff_token,
        )
        .await
        .unwrap();
    assert_eq!(status, 200);
    let camera: CameraModel = serde_json::from_value(camera).unwrap();
    let glb = demo
        .server
        .http
        .get(format!(
            "{}/api/v1/jobs/{}/mesh",
            demo.server.base, demo.job_id
        ))
        .bearer_auth(&demo.staff_token)
        .send()
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    (camera, read_glb(&glb).unwrap())
}

/// The server's edit log of the job, in `seq` order.
async fn edit_log(demo: &Demo) -> Vec<(i64, Edit)> {
    let pool = raw_pool(&demo.database_url).await.unwrap();
    let rows: Vec<(i64, String)> =
        sqlx::query_as("SELECT seq, edit_json FROM session_edits WHERE job_id = $1 ORDER BY seq")
            .bind(&demo.job_id)
            .fetch_all(&pool)
            .await
            .unwrap();
    rows.into_iter()
        .map(|(seq, json)| (seq, serde_json::from_str(&json).unwrap()))
        .collect()
}

/// Distance from `point` to the nearest triangle of `mesh` (brute force; tests only).
fn distance_to_mesh(mesh: &SurfaceMesh, point: DVec3) -> f64 {
    let vertex = |i: u32| {
        let v = mesh.vertices_m[i as usize];
        DVec3::new(v[0] as f64, v[1] as f64, v[2] as f64)
    };
    mesh.triangles
        .iter()
        .map(|t| point_triangle_distance(point, vertex(t[0]), vertex(t[1]), vertex(t[2])))
        .fold(f64::INFINITY, f64::min)
}

fn point_triangle_distance(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let normal = (b - a).cross(c - a);
    if normal.length() > 1e-12 {
        let n = normal / normal.length();
        let projected = p - n * (p - a).dot(n);
        let inside = [(a, b), (b, c), (c, a)]
            .iter()
            .all(|(u, v)| (*v - *u).cross(projected - *u).dot(n) >= -1e-12);
        if inside {
            return (p - projected).length();
        }
    }
    let segment = |u: DVec3, v: DVec3| {
        let d = v - u;
        let t = ((p - u).dot(d) / d.length_squared().max(1e-300)).clamp(0.0, 1.0);
        (p - (u + d * t)).length()
    };
    segment(a, b).min(segment(b, c)).min(segment(c, a))
}

/// Checks the log: contiguous from 1, the anchor on the mesh, every pose after it keeping the
/// anchor's pixel within 0.5 px, and the last pose the client's final one. Returns the number
/// of moves of the anchor.
fn check_log(
    log: &[(i64, Edit)],
    camera: &CameraModel,
    mesh: &SurfaceMesh,
    final_pose: &RigidTransform,
) -> usize {
    assert!(!log.is_empty(), "the browser sent no edits");
    for (i, (seq, _)) in log.iter().enumerate() {
        assert_eq!(
            *seq,
            i as i64 + 1,
            "the edit log has a gap or a duplicate at {i}"
        );
    }
    let (anchor_index, anchor) = log
        .iter()
        .enumerate()
        .find_map(|(i, (_, e))| match e {
            Edit::AddAnchor(a) => Some((i, a.clone())),
            _ => None,
        })
        .expect("an add_anchor edit");
    let point = DVec3::from_array(anchor.point_in_lidar);
    let off_mesh_m = distance_to_mesh(mesh, point);
    assert!(
        off_mesh_m < 1e-3,
        "the anchor is {off_mesh_m} m from the mesh"
    );
    let pixel = DVec2::from_array(anchor.pixel);
    let mut point = point;
    let mut poses_after = 0;
    let mut moves = 0;
    let mut worst_px: f64 = 0.0;
    for (_, edit) in &log[anchor_index + 1..] {
        match edit {
            Edit::SetPose { camera_from_lidar } => {
                let pose = camera_from_lidar.transform();
                let projected = camera.project(pose.transform_point(point)).unwrap();
                worst_px = worst_px.max((projected - pixel).length());
                poses_after += 1;
            }
            Edit::MoveAnchor(moved) if moved.id == anchor.id => {
                // The pin slides on the surface; its pixel stays.
                assert_eq!(moved.pixel, anchor.pixel, "a move keeps the anchor's pixel");
                point = DVec3::from_array(moved.point_in_lidar);
                let off_m = distance_to_mesh(mesh, point);
                assert!(off_m < 1e-3, "the moved anchor is {off_m} m from the mesh");
                moves += 1;
            }
            Edit::RemoveAnchor { .. } => break,
            _ => {}
        }
    }
    eprintln!(
        "edit log: {} edits, anchor {} m from the mesh, {moves} moves of it, {poses_after} poses after it, worst anchor error {worst_px:.2e} px",
        log.len(),
        off_mesh_m
    );
    assert!(poses_after >= 5, "too few pose edits after the anchor");
    assert!(worst_px <= 0.5, "the anchor drifted {worst_px} px");
    let last_pose = log
        .iter()
        .rev()
        .find_map(|(_, e)| match e {
            Edit::SetPose { camera_from_lidar } => Some(camera_from_lidar.transform()),
            _ => None,
        })
        .unwrap();
    let (rotation_rad, translation_m) = last_pose.distance_to(final_pose);
    // Undo/redo may make the session's pose an earlier set_pose; the final pose is one of them.
    let is_a_logged_pose = log.iter().any(|(_, e)| match e {
        Edit::SetPose { camera_from_lidar } => {
            let (r, t) = camera_from_lidar.transform().distance_to(final_pose);
            r < 1e-12 && t < 1e-12
        }
        _ => false,
    });
    assert!(
        is_a_logged_pose,
        "the client's final pose is not in the log (last logged differs by {rotation_rad} rad, {translation_m} m)"
    );
    moves
}

/// The vehicle's result is exactly the submitted pose, made as `method` says.
async fn check_delivered(demo: &Demo, final_pose: &Value, method: &str) {
    let (status, result) = demo
        .server
        .get_json(
            &format!("/api/v1/jobs/{}/result?wait=10", demo.job_id),
            &demo.vehicle_token,
        )
        .await
        .unwrap();
    assert_eq!(status, 200, "{result}");
    // Bit for bit (as numbers: JSON may write 1 or 1.0).
    let matrix =
        |value: &Value| -> [[f64; 4]; 4] { serde_json::from_value(value.clone()).unwrap() };
    assert_eq!(
        matrix(&result["camera_from_lidar"]),
        matrix(final_pose),
        "the vehicle gets exactly the submitted pose"
    );
    assert_eq!(result["method"], method, "{result}");
    assert_eq!(result["submitted_by"], "demo staff", "{result}");
}

/// The benchmark's numbers (`docs/performance.md`): wasm CPU time per frame, all frames and
/// those in which the pose changed, on the demo's VLS-128 mesh.
fn print_frame_cost(mode: &str, cost: &Value) {
    eprintln!(
        "frame cost ({mode}): wasm CPU per frame median {} ms, p95 {} ms over {} frames \
         ({:.1} fps on SwiftShader); frames with a pose change: median {} ms, p95 {} ms over {}; \
         {} draw calls per view",
        cost["cpu_ms_median"],
        cost["cpu_ms_p95"],
        cost["count"],
        cost["frames_per_second"].as_f64().unwrap_or(f64::NAN),
        cost["changed_cpu_ms_median"],
        cost["changed_cpu_ms_p95"],
        cost["changed_count"],
        cost["draw_calls_per_view"]
    );
    let phases = &cost["phases"];
    let phase = |name: &str| format!("{} / {}", phases[name]["median_ms"], phases[name]["p95_ms"]);
    eprintln!(
        "  wasm (less the WebXR runtime's part) median {} ms, p95 {} ms; frames with a pose \
         change median {} ms, p95 {} ms; by phase (median / p95 ms): runtime {}, input {}, \
         update {}, draw {}",
        cost["wasm_ms_median"],
        cost["wasm_ms_p95"],
        cost["changed_wasm_ms_median"],
        cost["changed_wasm_ms_p95"],
        phase("runtime"),
        phase("input"),
        phase("update"),
        phase("draw"),
    );
    let traced = &cost["animation_frames"];
    if !traced.is_null() {
        eprintln!(
            "  Chromium's trace, per frame ({} frames): main-thread CPU time median {} ms, p95 {} ms; \
             wall time median {} ms, p95 {} ms",
            traced["frames"],
            traced["thread"]["median_ms"],
            traced["thread"]["p95_ms"],
            traced["wall"]["median_ms"],
            traced["wall"]["p95_ms"],
        );
    }
    let control = &cost["control"];
    if !control.is_null() {
        eprintln!(
            "  control (a fixed JavaScript workload on the same thread meanwhile): median {} ms, \
             p95 {} ms over {}",
            control["median_ms"], control["p95_ms"], control["count"]
        );
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn desktop_calibration_in_chromium() {
    check_prerequisites();
    let _one = ONE_BROWSER.lock().await;
    let demo = start_demo("desktop").await;
    let (camera, mesh) = demo_assets(&demo).await;
    let report = tokio::task::block_in_place(|| run_browser("desktop", &demo));
    print_frame_cost("desktop", &report["frame_cost"]);
    print_frame_cost("desktop, while dragging", &report["frame_cost_moving"]);
    assert_eq!(
        report["overlay_draw_calls"], 2,
        "V adds the overlay's image and points"
    );
    assert_eq!(
        report["overlay_checkbox"], true,
        "the page's checkbox follows the key"
    );

    let initial = pose_of(&report["initial"]);
    let after_keys = pose_of(&report["after_keys"]);
    let (turned_rad, _) = initial.distance_to(&after_keys);
    let moved_m = (after_keys.inverse().translation_m - initial.inverse().translation_m).length();
    // l, l: two yaw steps of 0.1°; w: 1 cm forward.
    assert!(
        (turned_rad.to_degrees() - 0.2).abs() < 1e-6,
        "{}",
        turned_rad.to_degrees()
    );
    assert!(
        (moved_m - 0.01).abs() < 1e-9,
        "the camera centre moved {moved_m} m"
    );
    let (dragged_rad, _) = after_keys.distance_to(&pose_of(&report["after_drag"]));
    assert!(dragged_rad > 1e-3, "the right-drag turned the camera");
    assert!(report["connections"].as_u64().unwrap() >= 2);
    assert_eq!(report["undo_changed_pose"], true);
    assert_eq!(report["redo_restored_pose"], true);

    // Refine → proposal → Accept: the accepted pose is the proposal's, bit for bit, and it is
    // logged.
    let proposal = &report["proposal"];
    eprintln!(
        "refinement proposal: {} (panel: {})",
        proposal, report["proposal_text"]
    );
    assert_eq!(
        proposal["initial"], report["after_drag"],
        "refined from the pose on screen"
    );
    assert_eq!(report["after_accept"], proposal["camera_from_lidar"]);
    assert!(report["proposal_text"].as_str().unwrap().contains("refine"));

    // The second device resumed the same state; its edit and the first's renumbered one are
    // both logged.
    let second = &report["second_device"];
    assert_eq!(
        second["resumed"], second["first"],
        "the second device resumes the session"
    );
    eprintln!(
        "second device: the first tab's edit after it was refused with: {}",
        second["first_error"]
    );

    let log = edit_log(&demo).await;
    check_log(&log, &camera, &mesh, &pose_of(&report["final"]));
    assert!(log.iter().any(|(_, e)| matches!(e, Edit::Undo {})));
    let logged_at = |pose: &Value| {
        let pose: PoseMatrix = serde_json::from_value(pose.clone()).unwrap();
        log.iter().position(
            |(_, e)| matches!(e, Edit::SetPose { camera_from_lidar } if *camera_from_lidar == pose),
        )
    };
    // The panel's Accept (Reject for a refinement that declined to move) answers the proposal
    // by its id.
    let proposed: PoseMatrix =
        serde_json::from_value(proposal["camera_from_lidar"].clone()).unwrap();
    let answered = log.iter().any(|(_, e)| match e {
        Edit::AcceptProposal {
            refine_id,
            camera_from_lidar,
        } => *refine_id == proposal["refine_id"] && *camera_from_lidar == proposed,
        Edit::RejectProposal { refine_id } => {
            proposal.get("refused").is_some() && *refine_id == proposal["refine_id"]
        }
        _ => false,
    });
    assert!(answered, "the answered proposal is logged");
    let second_at = logged_at(&second["pose"]).expect("the second device's edit is logged");
    let first_at =
        logged_at(&second["first_after"]).expect("the first's renumbered edit is logged");
    assert!(first_at > second_at, "{first_at} after {second_at}");
    // After the claim was lost, the client claimed the job again and its edit was stored.
    let lost = &report["claim_lost"];
    assert_eq!(lost["release_status"], 200);
    eprintln!("claim lost: the client was told {}", lost["error"]);
    let reclaimed_at =
        logged_at(&lost["pose"]).expect("the edit made after the claim was lost is logged");
    assert!(reclaimed_at > first_at);
    // The pose was moved by hand after the proposal was taken.
    let method = if proposal.get("refused").is_some() {
        "manual"
    } else {
        "manual+refined+manual"
    };
    check_delivered(&demo, &report["final"], method).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn xr_calibration_in_chromium_with_iwer() {
    check_prerequisites();
    let _one = ONE_BROWSER.lock().await;
    let demo = start_demo("xr").await;
    let (camera, mesh) = demo_assets(&demo).await;
    let report = tokio::task::block_in_place(|| run_browser("xr", &demo));
    print_frame_cost("xr", &report["frame_cost"]);
    print_frame_cost(
        "xr, dragging the camera with an anchor",
        &report["frame_cost_moving"],
    );
    assert_eq!(report["views_per_frame"], 2, "both eyes");

    // The hand moved 10 cm along floor +x; the camera's centre must move the same in the
    // lidar frame (through the world placement), its orientation unchanged.
    let floor_from_lidar: Vec<f64> =
        serde_json::from_value(report["floor_from_lidar"].clone()).unwrap();
    let floor_from_lidar = DMat4::from_cols_slice(&floor_from_lidar);
    let hand_in_lidar = floor_from_lidar.inverse() * DVec4::new(0.1, 0.0, 0.0, 0.0);
    for (grab, scale) in [("grab", 1.0), ("precise_grab", 0.1)] {
        let before = pose_of(&report[grab]["before"]).inverse();
        let after = pose_of(&report[grab]["after"]).inverse();
        let moved = after.translation_m - before.translation_m;
        let expected = hand_in_lidar.truncate() * scale;
        eprintln!("{grab}: the camera moved {moved} m (expected {expected})");
        assert!(
            (moved - expected).length() < 2e-3 * scale.max(0.1),
            "{grab}: moved {moved}, expected {expected}"
        );
        let (turned_rad, _) = before.distance_to(&after);
        assert!(
            turned_rad < 1e-6,
            "{grab}: the camera turned {turned_rad} rad"
        );
    }
    assert_eq!(report["precision_on"], true);

    // The right thumbstick: a turn about the camera's own y axis, its centre kept.
    let before = pose_of(&report["stick"]["before"]);
    let after = pose_of(&report["stick"]["after"]);
    let turn = after.compose(&before.inverse());
    let (axis, _) = turn.rotation.to_axis_angle();
    let angle_rad = turn.rotation.angle_between(glam::DQuat::IDENTITY);
    let centre_moved_m = (after.inverse().translation_m - before.inverse().translation_m).length();
    eprintln!(
        "thumbstick: turned {:.3}° about {axis} (camera frame), centre moved {centre_moved_m:.1e} m",
        angle_rad.to_degrees()
    );
    assert!(
        angle_rad.to_degrees() > 0.05,
        "the thumbstick turned the camera"
    );
    assert!(
        axis.y.abs() > 1.0 - 1e-9,
        "about the camera's y axis: {axis}"
    );
    assert!(centre_moved_m < 1e-9);
    // Pushing the left one forward scales the world up.
    let scale = &report["stick_world_scale"];
    assert!(
        scale["after"].as_f64().unwrap() > scale["before"].as_f64().unwrap() * 1.05,
        "{scale}"
    );

    let log = edit_log(&demo).await;
    let moves = check_log(&log, &camera, &mesh, &pose_of(&report["final"]));
    assert!(
        moves >= 1,
        "squeezing while pointing at the anchor moved it"
    );
    assert_ne!(
        report["anchor"]["point_in_lidar"],
        report["anchor_after_move"]["point_in_lidar"]
    );
    assert!(report["connections"].as_u64().unwrap() >= 2);
    check_delivered(&demo, &report["final"], "manual").await;
}

#[tokio::test(flavor = "multi_thread")]
async fn webgl_projection_matches_the_cpu_reference() {
    check_prerequisites();
    let _one = ONE_BROWSER.lock().await;
    let demo = start_demo("selftest").await;
    let report = tokio::task::block_in_place(|| run_browser("selftest", &demo));
    eprintln!("WebGL renderer: {}", report["renderer"]);
    for result in report["results"].as_array().unwrap() {
        let count = |name: &str| result[name].as_u64().unwrap() as f64;
        eprintln!("{result}");
        // The scene must show each case: image on wall and pole, the pole's shadow, wall off
        // the image, background.
        assert!(count("textured") > 15_000.0);
        assert!(
            count("occluded") > 500.0,
            "the pole's shadow is in the picture"
        );
        assert!(count("outside_image") > 500.0);
        assert!(count("background") > 500.0);
        let mismatched = count("mismatched") / count("pixels");
        let occluded_mismatched = count("occluded_mismatched") / count("occluded");
        assert!(
            mismatched < 0.005,
            "{:.3} % of pixels differ",
            100.0 * mismatched
        );
        assert!(
            occluded_mismatched < 0.02,
            "{:.2} % of the shadow differs",
            100.0 * occluded_mismatched
        );
    }
}
