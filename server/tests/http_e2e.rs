//! The whole flow over real sockets, on SQLite and on PostgreSQL: a vehicle uploads scans (every
//! real scan in ../shared/data and synthetic ones), jobs reach `ready` with mesh counts, staff
//! claim one, stream edits over the WebSocket, submit, and the vehicle's long-poll returns the
//! extrinsic.
#![allow(clippy::unwrap_used, clippy::cast_lossless)] // test code: a panic is the failure report

mod common;

use std::time::Duration;

use common::db::TestDb;
use common::server::{TestServer, shifted_pose, synthetic_scan_bytes};
use serde_json::{Value, json};
use xrcal_server::export::ExportFormat;
use xrcal_server::storage::Role;

async fn full_flow(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |_| {}).await;
    let vehicle = server.token(Role::Vehicle, Some("car-1"), "car 1").await;
    let alice = server.token(Role::Staff, None, "alice").await;
    let bob = server.token(Role::Staff, None, "bob").await;
    let operator = server.token(Role::Operator, None, "ops").await;

    // Uploads: two synthetic scans and every real scan.
    let mut scans: Vec<(String, Vec<u8>)> = (1..=2)
        .map(|seed| (format!("synthetic seed {seed}"), synthetic_scan_bytes(seed)))
        .collect();
    if let Some(dir) = common::shared_data_dir() {
        for path in common::scans_below(&dir) {
            scans.push((path.display().to_string(), std::fs::read(&path).unwrap()));
        }
    }
    let mut jobs = Vec::new();
    for (name, bytes) in &scans {
        let (status, body) = server.upload(&vehicle, bytes.clone(), Some(name)).await;
        assert_eq!(status, 201, "{name}: {body}");
        let made = body["jobs"].as_array().unwrap();
        assert!(!made.is_empty(), "{name}");
        for job in made {
            assert_eq!(job["status"], "received");
            jobs.push(job["job_id"].as_str().unwrap().to_owned());
        }
    }
    for job_id in &jobs {
        let job = server.wait_meshed(job_id, &alice).await;
        assert_eq!(job["status"], "ready", "{job}");
        assert!(job["mesh"]["triangles"].as_u64().unwrap() > 1000, "{job}");
        assert!(job["mesh"]["vertices"].as_u64().unwrap() > 500, "{job}");
    }
    let (status, list) = server
        .get_json("/api/v1/jobs?status=ready&limit=200", Some(&operator))
        .await;
    assert_eq!(status, 200);
    assert_eq!(list["jobs"].as_array().unwrap().len(), jobs.len());

    // The client's assets.
    let job_id = jobs[0].clone();
    let (status, glb) = server
        .get(&format!("/api/v1/jobs/{job_id}/mesh"), Some(&alice))
        .await;
    assert_eq!(status, 200);
    let mesh = xrcal_shared::mesh::read_glb(&glb).unwrap();
    assert!(!mesh.triangles.is_empty());
    let (status, png) = server
        .get(&format!("/api/v1/jobs/{job_id}/image"), Some(&alice))
        .await;
    assert_eq!((status, &png[1..4]), (200, &b"PNG"[..]));
    let (status, camera) = server
        .get_json(&format!("/api/v1/jobs/{job_id}/camera"), Some(&alice))
        .await;
    assert_eq!(status, 200);
    assert_eq!(camera["width"], 480);
    let (status, initial) = server
        .get_json(&format!("/api/v1/jobs/{job_id}/initial"), Some(&alice))
        .await;
    assert_eq!(status, 200);
    let initial_pose = initial["camera_from_lidar"].clone();

    // Claim: alice wins, bob is told who holds it.
    let (status, claimed) = server
        .post(
            &format!("/api/v1/jobs/{job_id}/claim"),
            Some(&alice),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(
        (status, claimed["status"].as_str()),
        (200, Some("claimed")),
        "{claimed}"
    );
    let (status, refused) = server
        .post(
            &format!("/api/v1/jobs/{job_id}/claim"),
            Some(&bob),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(status, 409);
    assert_eq!(refused["error"]["code"], "claimed_by_other");
    assert!(
        refused["error"]["message"]
            .as_str()
            .unwrap()
            .contains("alice")
    );

    // The edit stream.
    let mut session = server.session(&job_id, &alice).await;
    let state = session.next().await;
    assert_eq!(state["state"]["last_seq"], 0);
    assert_eq!(state["state"]["camera_from_lidar"], initial_pose);
    let mut last_pose = initial_pose.clone();
    for seq in 1..=5 {
        last_pose = shifted_pose(&initial_pose, 0.01 * seq as f64);
        session
            .send(json!({"seq": seq, "edit": {"set_pose": {"camera_from_lidar": last_pose}}}))
            .await;
        assert_eq!(session.next().await, json!({"ack": seq}));
    }
    session.send(json!({"seq": 6, "edit": {"add_anchor": {"id": "a1", "point_in_lidar": [5.0, 1.0, 0.5], "pixel": [240.0, 150.0]}}})).await;
    assert_eq!(session.next().await, json!({"ack": 6}));
    // Undo and redo are followed by the state: a client that reloaded has no history of its own.
    session.send(json!({"seq": 7, "edit": {"undo": {}}})).await;
    assert_eq!(session.next().await, json!({"ack": 7}));
    let undone = session.next().await;
    assert_eq!(undone["state"]["last_seq"], 7);
    assert_eq!(undone["state"]["anchors"].as_array().unwrap().len(), 0);
    assert_eq!(undone["state"]["can_redo"], true);
    session.send(json!({"seq": 8, "edit": {"redo": {}}})).await;
    assert_eq!(session.next().await, json!({"ack": 8}));
    let redone = session.next().await;
    assert_eq!(redone["state"]["anchors"].as_array().unwrap().len(), 1);
    assert_eq!(redone["state"]["can_redo"], false);
    session.close().await;

    // Reconnecting resumes where it was.
    let mut session = server.session(&job_id, &alice).await;
    let state = session.next().await;
    assert_eq!(state["state"]["last_seq"], 8);
    assert_eq!(state["state"]["anchors"].as_array().unwrap().len(), 1);
    assert_eq!(state["state"]["camera_from_lidar"], last_pose);
    // A resend of an acknowledged edit is acknowledged again and changes nothing.
    session.send(json!({"seq": 8, "edit": {"redo": {}}})).await;
    assert_eq!(session.next().await, json!({"ack": 8}));
    session.close().await;

    // The vehicle long-polls while staff submit the session's pose (empty body).
    let poll = {
        let http = server.http.clone();
        let url = format!("{}/api/v1/jobs/{job_id}/result?wait=60", server.base);
        let vehicle = vehicle.clone();
        tokio::spawn(async move {
            let started = std::time::Instant::now();
            let response = http.get(url).bearer_auth(vehicle).send().await.unwrap();
            (
                response.status().as_u16(),
                response.json::<Value>().await.unwrap(),
                started.elapsed(),
            )
        })
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (status, submitted) = server
        .post(
            &format!("/api/v1/jobs/{job_id}/submit"),
            Some(&alice),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(
        (status, submitted["status"].as_str()),
        (200, Some("delivered")),
        "{submitted}"
    );
    let (status, result, waited) = poll.await.unwrap();
    assert_eq!(status, 200, "{result}");
    assert!(
        waited < Duration::from_secs(30),
        "the long-poll woke on delivery ({waited:?})"
    );
    assert_eq!(
        result["camera_from_lidar"], last_pose,
        "exactly the session's pose is delivered"
    );
    assert_eq!(result["method"], "manual");

    let (_, job) = server
        .get_json(&format!("/api/v1/jobs/{job_id}"), Some(&vehicle))
        .await;
    let history: Vec<&str> = job["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["status"].as_str().unwrap())
        .collect();
    assert_eq!(
        history,
        [
            "received",
            "meshing",
            "ready",
            "claimed",
            "submitted",
            "delivered"
        ]
    );

    // A second job, submitted with an explicit pose.
    let other = jobs[1].clone();
    let (status, _) = server
        .post(
            &format!("/api/v1/jobs/{other}/claim"),
            Some(&bob),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(status, 200);
    let pose = json!([
        [0.0, -1.0, 0.0, 0.1],
        [0.0, 0.0, -1.0, 0.2],
        [1.0, 0.0, 0.0, 0.3],
        [0.0, 0.0, 0.0, 1.0]
    ]);
    let body = serde_json::to_vec(&json!({"camera_from_lidar": pose})).unwrap();
    let (status, _) = server
        .post(
            &format!("/api/v1/jobs/{other}/submit"),
            Some(&bob),
            "application/json",
            body,
        )
        .await;
    assert_eq!(status, 200);
    let (status, result) = server
        .get_json(&format!("/api/v1/jobs/{other}/result"), Some(&vehicle))
        .await;
    assert_eq!((status, &result["camera_from_lidar"]), (200, &pose));

    // Not yet delivered: 202.
    let (status, pending) = server
        .get_json(
            &format!("/api/v1/jobs/{}/result?wait=0.2", jobs[2]),
            Some(&vehicle),
        )
        .await;
    assert_eq!((status, pending["status"].as_str()), (202, Some("ready")));

    // Every export over HTTP, for the vehicle and an operator: its type, its file name, the
    // delivered pose inside; `xrcal export --server` prints the same bytes.
    // The synthetic camera has distortion, which KITTI drops only when asked (refused below).
    for format in ExportFormat::ALL {
        let lossy = format == ExportFormat::Kitti;
        let path = format!(
            "/api/v1/jobs/{other}/export?format={}{}",
            format.as_str(),
            if lossy { "&drop_distortion=true" } else { "" }
        );
        for token in [&vehicle, &operator] {
            let response = server
                .http
                .get(format!("{}{path}", server.base))
                .bearer_auth(token)
                .send()
                .await?;
            assert_eq!(response.status(), 200, "{path}");
            let header = |name: &str| {
                response.headers()[name]
                    .to_str()
                    .map(str::to_owned)
                    .unwrap_or_default()
            };
            assert_eq!(header("content-type"), format.media_type());
            assert_eq!(
                header("content-disposition"),
                format!("attachment; filename=\"{}\"", format.file_name(&other))
            );
            let text = response.text().await?;
            // KITTI's calib file has no comments.
            if format != ExportFormat::Kitti {
                assert!(
                    text.contains("method manual") || text.contains("\"method\": \"manual\""),
                    "{path} says how it was made: {text}"
                );
            }
            if format == ExportFormat::TfStaticMount {
                // The synthetic scan's lidar and camera hang from base_link.
                assert!(
                    text.contains("frame_id: \"base_link\"")
                        && text.contains("child_frame_id: \"lidar\""),
                    "{text}"
                );
            }
            if format == ExportFormat::Json {
                let json: Value = serde_json::from_str(&text)?;
                let matrix =
                    |v: &Value| -> [[f64; 4]; 4] { serde_json::from_value(v.clone()).unwrap() };
                assert_eq!(matrix(&json["camera_from_lidar"]), matrix(&pose));
                assert_eq!(json["submitted_by"], "bob", "{json}");
            }
            if token == &operator {
                let cli = tokio::process::Command::new(env!("CARGO_BIN_EXE_xrcal"))
                    .args(["export", &other, "--format", format.as_str(), "--server"])
                    .arg(&server.base)
                    .args(lossy.then_some("--drop-distortion"))
                    .env("XRCAL_TOKEN", &operator)
                    .output()
                    .await?;
                assert!(
                    cli.status.success(),
                    "{}",
                    String::from_utf8_lossy(&cli.stderr)
                );
                assert_eq!(
                    String::from_utf8(cli.stdout)?,
                    text,
                    "xrcal export --server"
                );
            }
        }
    }
    for (path, status, code) in [
        (
            format!("/api/v1/jobs/{}/export?format=json", jobs[2]),
            409,
            "not_delivered",
        ),
        (
            format!("/api/v1/jobs/{other}/export?format=yaml"),
            400,
            "bad_query",
        ),
        (format!("/api/v1/jobs/{other}/export"), 400, "bad_query"),
        (
            format!("/api/v1/jobs/{other}/export?format=kitti"),
            422,
            "lens_not_representable",
        ),
    ] {
        let (got, body) = server.get_json(&path, Some(&operator)).await;
        assert_eq!(
            (got, &body["error"]["code"]),
            (status, &json!(code)),
            "{path}: {body}"
        );
    }

    // Operators see overlays; the service reports itself.
    let (status, png) = server
        .get(
            &format!("/api/v1/jobs/{job_id}/overlay.png?pose=result"),
            Some(&operator),
        )
        .await;
    assert_eq!((status, &png[1..4]), (200, &b"PNG"[..]));
    let (status, metrics) = server.get("/metrics", None).await;
    let metrics = String::from_utf8(metrics).unwrap();
    assert_eq!(status, 200);
    assert!(
        metrics.contains("xrcal_jobs{status=\"delivered\"} 2"),
        "{metrics}"
    );
    assert!(metrics.contains(&format!("xrcal_uploads_total {}", scans.len())));
    // Each scan's meshing and each refinement waited in the queue once.
    let waits: u64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("xrcal_queue_wait_seconds_count "))
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(waits >= scans.len() as u64, "{metrics}");
    let (status, ready) = server.get_json("/readyz", None).await;
    assert_eq!((status, ready["status"].as_str()), (200, Some("ready")));
    // The image's HEALTHCHECK asks the same.
    let health = tokio::process::Command::new(env!("CARGO_BIN_EXE_xrcal"))
        .args(["health", "--ready", "--server"])
        .arg(&server.base)
        .output()
        .await?;
    assert!(
        health.status.success(),
        "{}",
        String::from_utf8_lossy(&health.stderr)
    );
    Ok(())
}

async fn openapi_lists_every_route(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |_| {}).await;
    let (status, doc) = server.get_json("/api/v1/openapi.json", None).await;
    assert_eq!(status, 200);
    let paths = doc["paths"].as_object().unwrap();
    for path in [
        "/api/v1/scans",
        "/api/v1/jobs",
        "/api/v1/jobs/{id}",
        "/api/v1/jobs/{id}/mesh",
        "/api/v1/jobs/{id}/image",
        "/api/v1/jobs/{id}/camera",
        "/api/v1/jobs/{id}/initial",
        "/api/v1/jobs/{id}/claim",
        "/api/v1/jobs/{id}/release",
        "/api/v1/jobs/{id}/session",
        "/api/v1/jobs/{id}/refine",
        "/api/v1/jobs/{id}/submit",
        "/api/v1/jobs/{id}/result",
        "/api/v1/jobs/{id}/overlay.png",
        "/api/v1/jobs/{id}/export",
        "/healthz",
        "/readyz",
        "/metrics",
        "/api/v1/openapi.json",
    ] {
        assert!(
            paths.contains_key(path),
            "{path} missing from the OpenAPI document"
        );
    }
    // The document is valid OpenAPI, by the validator tools use (openapi-spec-validator).
    let file = common::temp_dir("openapi").join("openapi.json");
    std::fs::write(&file, doc.to_string())?;
    let validator = common::venv_python().with_file_name("openapi-spec-validator");
    let checked = std::process::Command::new(&validator).arg(&file).output()?;
    assert!(
        checked.status.success(),
        "{}: {}{}",
        validator.display(),
        String::from_utf8_lossy(&checked.stdout),
        String::from_utf8_lossy(&checked.stderr)
    );
    Ok(())
}

async fn same_key_twenty_times_concurrently_makes_one_scan(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |_| {}).await;
    let vehicle = server.token(Role::Vehicle, Some("car-7"), "car 7").await;
    let bytes = synthetic_scan_bytes(11);
    let uploads = (0..20).map(|_| server.upload(&vehicle, bytes.clone(), Some("same-key")));
    let answers = futures::future::join_all(uploads).await;
    let first = &answers[0].1;
    for (status, body) in &answers {
        assert_eq!(*status, 201, "{body}");
        assert_eq!(body, first, "every answer is the first answer");
    }
    assert_eq!(server.state.store.count_scans().await?, 1);
    let files = std::fs::read_dir(server.blobs_dir.join("scans"))
        .map(|d| d.count())
        .unwrap_or(0);
    assert_eq!(files, 1, "one scan blob");
    Ok(())
}

/// `POST /jobs/{id}/refine` queues refinement of the session's pose; the proposal arrives on the
/// session's WebSocket; accepting it takes its pose, submit delivers exactly that with how it
/// was made, and the job's history has every step.
async fn refinement_reaches_the_session_as_a_proposal(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |_| {}).await;
    let vehicle = server.token(Role::Vehicle, Some("car-3"), "car 3").await;
    let alice = server.token(Role::Staff, None, "alice").await;
    let bob = server.token(Role::Staff, None, "bob").await;
    let (status, upload) = server
        .upload(&vehicle, synthetic_scan_bytes(21), None)
        .await;
    assert_eq!(status, 201, "{upload}");
    let job_id = upload["jobs"][0]["job_id"].as_str().unwrap().to_owned();
    server.wait_meshed(&job_id, &alice).await;
    let refine_path = format!("/api/v1/jobs/{job_id}/refine");

    // Only the claim holder may ask.
    let (status, body) = server
        .post(&refine_path, Some(&alice), "application/json", vec![])
        .await;
    assert_eq!(
        (status, &body["error"]["code"]),
        (409, &json!("not_holder")),
        "{body}"
    );
    let (status, _) = server
        .post(
            &format!("/api/v1/jobs/{job_id}/claim"),
            Some(&alice),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(status, 200);
    let (status, body) = server
        .post(&refine_path, Some(&bob), "application/json", vec![])
        .await;
    assert_eq!(
        (status, &body["error"]["code"]),
        (409, &json!("not_holder")),
        "{body}"
    );

    let mut session = server.session(&job_id, &alice).await;
    let state = session.next().await;
    let start = shifted_pose(&state["state"]["camera_from_lidar"], 0.02);
    session
        .send(json!({"seq": 1, "edit": {"set_pose": {"camera_from_lidar": start}}}))
        .await;
    assert_eq!(session.next().await, json!({"ack": 1}));
    // A pin, then the pose it gives: the refinement starts there and keeps the pose aligned by
    // hand before the pin as the centre of its prior.
    let pinned = shifted_pose(&start, 0.01);
    session
        .send(json!({"seq": 2, "edit": {"add_anchor": {
            "id": "a1", "point_in_lidar": [12.0, 0.5, 0.3], "pixel": [480.0, 240.0]}}}))
        .await;
    assert_eq!(session.next().await, json!({"ack": 2}));
    session
        .send(json!({"seq": 3, "edit": {"set_pose": {"camera_from_lidar": pinned}}}))
        .await;
    assert_eq!(session.next().await, json!({"ack": 3}));

    let (status, queued) = server
        .post(&refine_path, Some(&alice), "application/json", vec![])
        .await;
    assert_eq!(status, 202, "{queued}");
    assert_eq!(
        queued["initial"], pinned,
        "it starts from the session's pose"
    );
    let refine_id = queued["refine_id"].as_str().unwrap().to_owned();
    let request = serde_json::to_value(
        server
            .state
            .store
            .get_refinement(&refine_id)
            .await?
            .expect("the refinement is stored")
            .request,
    )?;
    assert_eq!(request["hand_aligned"], start, "{request}");
    assert_eq!(request["anchors"][0]["id"], "a1", "{request}");

    let frame = session.next_proposal_or_error().await;
    let proposal = &frame["proposal"];
    assert_eq!(proposal["refine_id"], refine_id.as_str(), "{frame}");
    assert_eq!(proposal["initial"], pinned);
    for field in ["cost_initial", "cost_final"] {
        assert!(
            proposal[field].as_f64().is_some_and(f64::is_finite),
            "{frame}"
        );
    }
    let uncertainty = &proposal["uncertainty"];
    assert!(
        uncertainty["rotation_deg"]
            .as_f64()
            .is_some_and(|r| r >= 0.0)
            && uncertainty["translation_m"]
                .as_f64()
                .is_some_and(|t| t >= 0.0),
        "{frame}"
    );
    let proposed = proposal["camera_from_lidar"].clone();
    if proposal.get("refused").is_some() {
        assert_eq!(proposed, pinned, "a refusal proposes the start: {frame}");
    }

    // A proposal edit must name this job's refinement and carry exactly its pose.
    let wrong_pose = shifted_pose(&proposed, 0.001);
    for (edit, why) in [
        (
            json!({"accept_proposal": {"refine_id": "ref_nope", "camera_from_lidar": proposed}}),
            "no refinement",
        ),
        (
            json!({"accept_proposal": {"refine_id": refine_id, "camera_from_lidar": wrong_pose}}),
            "not its proposal",
        ),
    ] {
        session.send(json!({"seq": 4, "edit": edit})).await;
        let refused = session.next().await;
        assert_eq!(refused["error"]["code"], "bad_edit", "{why}: {refused}");
        assert_eq!(session.next().await["state"]["last_seq"], 3, "{why}");
    }
    // Accepting takes the proposal's pose (a refusal, which proposes the start, is rejected).
    let refused = proposal.get("refused").is_some();
    let answer = if refused {
        json!({"reject_proposal": {"refine_id": refine_id}})
    } else {
        json!({"accept_proposal": {"refine_id": refine_id, "camera_from_lidar": proposed}})
    };
    session.send(json!({"seq": 4, "edit": answer})).await;
    assert_eq!(session.next().await, json!({"ack": 4}));
    session.close().await;
    // A reconnect does not offer the proposal again: it was answered by an edit.
    let mut session = server.session(&job_id, &alice).await;
    let state = session.next().await;
    assert_eq!(state["state"]["last_seq"], 4);
    assert_eq!(state["state"]["camera_from_lidar"], proposed);
    if let Ok(frame) = tokio::time::timeout(Duration::from_millis(1500), session.next()).await {
        panic!("an answered proposal was offered again: {frame}");
    }
    session.close().await;
    assert_eq!(server.job_action(&job_id, "submit", &alice).await.0, 200);
    let (status, result) = server
        .get_json(&format!("/api/v1/jobs/{job_id}/result"), Some(&vehicle))
        .await;
    assert_eq!((status, &result["camera_from_lidar"]), (200, &proposed));

    // The result says how it was made: refined from the person's alignment, with the accepted
    // proposal's uncertainty and covariance, the refinement, the pin's residual, the submitter.
    assert_eq!(result["submitted_by"], "alice", "{result}");
    assert_eq!(result["anchors"][0]["id"], "a1", "{result}");
    assert!(
        result["anchors"][0]["residual_px"]
            .as_f64()
            .is_some_and(|r| r >= 0.0),
        "{result}"
    );
    if refused {
        assert_eq!(result["method"], "manual", "{result}");
        assert_eq!(result["uncertainty"], Value::Null, "{result}");
    } else {
        assert_eq!(result["method"], "manual+refined", "{result}");
        assert_eq!(result["uncertainty"], proposal["uncertainty"], "{result}");
        assert_eq!(result["covariance"], proposal["covariance"], "{result}");
        assert_eq!(result["refinement"]["refine_id"], refine_id.as_str());
        assert_eq!(result["refinement"]["initial"], pinned);
        assert_eq!(result["refinement"]["anchors"], 1);
        let sigma = result["covariance"]["rotation_sigma_deg"][0]
            .as_f64()
            .unwrap();
        let variance = result["covariance"]["covariance"][0][0].as_f64().unwrap();
        assert!((sigma.to_radians().powi(2) - variance).abs() <= 1e-9 * variance.max(1e-12));
    }

    // The history has every step, in order, each saying who or what.
    let (_, job) = server
        .get_json(&format!("/api/v1/jobs/{job_id}"), Some(&alice))
        .await;
    let events: Vec<&str> = job["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["event"].as_str().unwrap())
        .collect();
    let answered = if refused {
        "proposal_rejected"
    } else {
        "proposal_accepted"
    };
    let expected = [
        "claimed",
        "refinement_requested",
        "refinement_proposed",
        answered,
        "submitted",
        "delivered",
    ];
    let from_claim = events
        .iter()
        .position(|e| *e == "claimed")
        .expect("a claim in the history");
    assert_eq!(&events[from_claim..], expected, "{}", job["history"]);
    let detail = |event: &str| {
        job["history"]
            .as_array()
            .unwrap()
            .iter()
            .find(|h| h["event"] == event)
            .and_then(|h| h["detail"].as_str())
            .unwrap_or_default()
            .to_owned()
    };
    assert_eq!(
        detail("refinement_requested"),
        format!("{refine_id} by alice")
    );
    assert!(detail("refinement_proposed").starts_with(&refine_id));
    assert_eq!(detail(answered), format!("{refine_id} by alice"));
    assert_eq!(detail("submitted"), "alice");
    Ok(())
}

/// A refinement that moves the pose: Refine → Accept → Submit delivers `manual+refined` with
/// the accepted proposal's uncertainty and covariance. (The refusal path, and the history on
/// both backends, are in `refinement_reaches_the_session_as_a_proposal`; this needs a scene rich
/// enough to constrain every direction, so it runs once, on SQLite.)
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn an_accepted_refinement_is_delivered_as_manual_plus_refined() {
    common::db::run_on(
        xrcal_server::storage::Backend::Sqlite,
        "accepted_refinement",
        accepted_refinement,
    )
    .await;
}

async fn accepted_refinement(db: &TestDb) -> anyhow::Result<()> {
    use xrcal_shared::pose::PoseMatrix;
    use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

    let server = TestServer::start(db, |_| {}).await;
    let vehicle = server.token(Role::Vehicle, Some("car-9"), "car 9").await;
    let alice = server.token(Role::Staff, None, "alice").await;
    let synthetic = synthesize(&SynthOptions::new(LidarPreset::Hdl64, 5));
    let truth = serde_json::to_value(PoseMatrix::from(synthetic.truth[0].camera_from_lidar))?;
    let bytes = xrcal_server::mcap_write::write_mcap(
        &synthetic.scan,
        1_700_000_000_000_000_000,
        xrcal_server::mcap_write::ChunkCompression::Zstd,
        std::io::Cursor::new(Vec::new()),
    )?
    .into_inner();
    let (status, upload) = server.upload(&vehicle, bytes, None).await;
    assert_eq!(status, 201, "{upload}");
    let job_id = upload["jobs"][0]["job_id"].as_str().unwrap().to_owned();
    server.wait_meshed(&job_id, &alice).await;
    assert_eq!(server.job_action(&job_id, "claim", &alice).await.0, 200);
    // The person aligned it by hand to within a few centimetres.
    let mut session = server.session(&job_id, &alice).await;
    session.next().await;
    let hand = shifted_pose(&truth, 0.03);
    session
        .send(json!({"seq": 1, "edit": {"set_pose": {"camera_from_lidar": hand}}}))
        .await;
    assert_eq!(session.next().await, json!({"ack": 1}));
    let (status, queued) = server.job_action(&job_id, "refine", &alice).await;
    assert_eq!(status, 202, "{queued}");
    let frame = session.next_proposal_or_error().await;
    let proposal = &frame["proposal"];
    assert!(
        proposal.get("refused").is_none() && proposal["camera_from_lidar"] != hand,
        "the refinement moves the pose here: {frame}"
    );
    let proposed = proposal["camera_from_lidar"].clone();
    session
        .send(json!({"seq": 2, "edit": {"accept_proposal": {
            "refine_id": proposal["refine_id"], "camera_from_lidar": proposed}}}))
        .await;
    assert_eq!(session.next().await, json!({"ack": 2}));
    session.close().await;
    assert_eq!(server.job_action(&job_id, "submit", &alice).await.0, 200);
    let (_, result) = server
        .get_json(&format!("/api/v1/jobs/{job_id}/result"), Some(&vehicle))
        .await;
    assert_eq!(result["camera_from_lidar"], proposed);
    assert_eq!(result["method"], "manual+refined", "{result}");
    assert_eq!(result["uncertainty"], proposal["uncertainty"], "{result}");
    assert_eq!(result["covariance"], proposal["covariance"], "{result}");
    assert_eq!(result["refinement"]["refine_id"], proposal["refine_id"]);
    assert_eq!(result["refinement"]["initial"], hand);
    assert_eq!(result["anchors"], json!([]));
    let sigma = result["covariance"]["rotation_sigma_deg"][0]
        .as_f64()
        .unwrap();
    let variance = result["covariance"]["covariance"][0][0].as_f64().unwrap();
    assert!(
        variance > 0.0 && (sigma.to_radians().powi(2) / variance - 1.0).abs() < 1e-9,
        "σ is the diagonal's root: {result}"
    );
    Ok(())
}

/// Tokens made with `xrcal admin create-token --expires-in` stop working at their expiry; a
/// token revoked with `xrcal admin revoke-token` is refused on its next request, with a message
/// that says so, and its open session ends with the error `unauthorized` and a Close frame.
/// `list-tokens` shows every token's state and never a secret.
async fn tokens_expire_and_are_revoked(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |_| {}).await;
    let admin = |args: &[&str]| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_xrcal"));
        cmd.arg("admin").args(args).args(["--database", &db.url]);
        cmd.output().unwrap()
    };
    let made = admin(&[
        "create-token",
        "--role",
        "staff",
        "--name",
        "carol",
        "--expires-in",
        "1h",
    ]);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let carol = String::from_utf8(made.stdout)?.trim().to_owned();
    let short = admin(&["create-token", "--role", "operator", "--expires-in", "1s"]);
    let short = String::from_utf8(short.stdout)?.trim().to_owned();
    assert!(
        !admin(&["create-token", "--role", "staff", "--expires-in", "0s"])
            .status
            .success()
    );

    let vehicle = server.token(Role::Vehicle, Some("car-7"), "car 7").await;
    let (status, upload) = server
        .upload(&vehicle, synthetic_scan_bytes(31), None)
        .await;
    assert_eq!(status, 201, "{upload}");
    let job_id = upload["jobs"][0]["job_id"].as_str().unwrap().to_owned();
    server.wait_meshed(&job_id, &carol).await;
    assert_eq!(server.job_action(&job_id, "claim", &carol).await.0, 200);
    let mut session = server.session(&job_id, &carol).await;
    assert!(session.next().await.get("state").is_some());

    let listed = admin(&["list-tokens", "--json"]);
    let text = String::from_utf8(listed.stdout)?;
    assert!(
        !text.contains(&carol) && !text.contains("xrcal_"),
        "no secret is listed: {text}"
    );
    let tokens: Value = serde_json::from_str(&text)?;
    let carol_row = tokens
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "carol")
        .expect("carol's token is listed")
        .clone();
    assert_eq!(carol_row["state"], "active", "{carol_row}");
    assert!(carol_row["expires_at"].is_string(), "{carol_row}");

    // Expiry.
    tokio::time::sleep(Duration::from_millis(1100)).await;
    let (status, body) = server.get_json("/api/v1/jobs", Some(&short)).await;
    assert_eq!(
        (status, &body["error"]["code"]),
        (401, &json!("unauthorized")),
        "{body}"
    );
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("expired at"),
        "{body}"
    );

    // Revocation: the next request is refused, and the open session ends.
    let token_id = carol_row["token_id"].as_str().unwrap();
    let revoked = admin(&["revoke-token", token_id]);
    assert!(
        revoked.status.success(),
        "{}",
        String::from_utf8_lossy(&revoked.stderr)
    );
    assert!(
        !admin(&["revoke-token", token_id]).status.success(),
        "revoked once"
    );
    assert!(!admin(&["revoke-token", "tok_nope"]).status.success());
    let (status, body) = server.get_json("/api/v1/jobs", Some(&carol)).await;
    assert_eq!(status, 401, "{body}");
    let refused = server
        .http
        .get(format!("{}/api/v1/jobs", server.base))
        .bearer_auth(&carol)
        .send()
        .await?;
    assert_eq!(
        refused
            .headers()
            .get("www-authenticate")
            .map(|v| v.as_bytes()),
        Some(&b"Bearer realm=\"xrcal\""[..]),
        "a 401 names its scheme (RFC 6750)"
    );
    assert!(
        body["error"]["message"]
            .as_str()
            .unwrap()
            .contains("revoked at"),
        "{body}"
    );
    let frame = session.next().await;
    assert_eq!(frame["error"]["code"], "unauthorized", "{frame}");
    assert_eq!(
        session.close_code().await,
        Some(1008),
        "a policy Close frame"
    );
    let listed: Value = serde_json::from_slice(&admin(&["list-tokens", "--json"]).stdout)?;
    let states: Vec<(&str, &str)> = listed
        .as_array()
        .unwrap()
        .iter()
        .map(|t| (t["role"].as_str().unwrap(), t["state"].as_str().unwrap()))
        .collect();
    assert!(states.contains(&("staff", "revoked")), "{listed}");
    assert!(states.contains(&("operator", "expired")), "{listed}");
    assert!(states.contains(&("vehicle", "active")), "{listed}");
    Ok(())
}

backend_tests!(
    tokens_expire_and_are_revoked,
    refinement_reaches_the_session_as_a_proposal,
    full_flow,
    openapi_lists_every_route,
    same_key_twenty_times_concurrently_makes_one_scan
);
