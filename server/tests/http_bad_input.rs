//! Bad requests, as a table: each row asserts the status and the error code, and that nothing
//! was stored. Runs on SQLite and on PostgreSQL.
#![allow(clippy::unwrap_used, clippy::cast_lossless)] // test code: a panic is the failure report

mod common;

use common::db::TestDb;
use common::server::{TestServer, synthetic_scan_bytes};
use serde_json::{Value, json};
use xrcal_server::storage::Role;
use xrcal_shared::protocol::Edit;

/// What is stored: scans, and files in the blob folder (staging included).
async fn stored(server: &TestServer) -> (i64, usize) {
    fn count_files(dir: &std::path::Path) -> usize {
        std::fs::read_dir(dir)
            .map(|entries| {
                entries
                    .flatten()
                    .map(|e| {
                        if e.path().is_dir() {
                            count_files(&e.path())
                        } else {
                            1
                        }
                    })
                    .sum()
            })
            .unwrap_or(0)
    }
    (
        server.state.store.count_scans().await.unwrap(),
        count_files(&server.blobs_dir),
    )
}

fn code(body: &Value) -> &str {
    body["error"]["code"]
        .as_str()
        .unwrap_or("<no JSON error body>")
}

async fn bad_requests_are_refused_and_store_nothing(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |config| config.upload.max_bytes = 1 << 20).await;
    let car1 = server.token(Role::Vehicle, Some("car-1"), "car 1").await;
    let car2 = server.token(Role::Vehicle, Some("car-2"), "car 2").await;
    let alice = server.token(Role::Staff, None, "alice").await;
    let bob = server.token(Role::Staff, None, "bob").await;
    let operator = server.token(Role::Operator, None, "ops").await;
    let good = synthetic_scan_bytes(3);
    let (status, body) = server.upload(&car1, good.clone(), Some("good")).await;
    assert_eq!(status, 201, "{body}");
    let job_id = body["jobs"][0]["job_id"].as_str().unwrap().to_owned();
    server.wait_meshed(&job_id, &alice).await;
    let baseline = stored(&server).await;

    // Upload rows: (name, token, content type, body, extra header, status, code).
    let mut truncated = good.clone();
    truncated.truncate(good.len() / 2);
    let without_info = {
        use xrcal_shared::scan::encode::encode_scan;
        use xrcal_shared::scan::messages::MessageKind;
        use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};
        let options = SynthOptions {
            image_width: 320,
            image_height: 200,
            ..SynthOptions::new(LidarPreset::Vlp16, 4)
        };
        let messages: Vec<_> = encode_scan(&synthesize(&options).scan, 1)
            .unwrap()
            .into_iter()
            .filter(|m| m.kind != MessageKind::CameraInfo)
            .collect();
        xrcal_server::mcap_write::write_messages(
            &messages,
            1,
            xrcal_server::mcap_write::ChunkCompression::Zstd,
            std::io::Cursor::new(Vec::new()),
        )
        .unwrap()
        .into_inner()
    };
    let random: Vec<u8> = (0..200_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let oversized = vec![0u8; (1 << 20) + 10];
    let wrong_digest = "sha-256=:47DEQpj8HBSa+/TImW+5JCeuQeRkm5NMpJWZG3hSuFU=:";
    type Row<'a> = (
        &'a str,
        Option<&'a str>,
        &'a str,
        Vec<u8>,
        Option<(&'a str, &'a str)>,
        u16,
        &'a str,
    );
    let rows: Vec<Row<'_>> = vec![
        (
            "no token",
            None,
            "application/x-mcap",
            good.clone(),
            None,
            401,
            "unauthorized",
        ),
        (
            "a wrong token",
            Some("xrcal_vehicle_notarealtoken"),
            "application/x-mcap",
            good.clone(),
            None,
            401,
            "unauthorized",
        ),
        (
            "a staff token uploading",
            Some(&alice),
            "application/x-mcap",
            good.clone(),
            None,
            403,
            "forbidden",
        ),
        (
            "a JSON content type",
            Some(&car1),
            "application/json",
            good.clone(),
            None,
            415,
            "unsupported_media_type",
        ),
        (
            "random bytes",
            Some(&car1),
            "application/octet-stream",
            random,
            None,
            422,
            "not_mcap",
        ),
        (
            "a truncated MCAP",
            Some(&car1),
            "application/x-mcap",
            truncated,
            None,
            422,
            "scan_truncated",
        ),
        (
            "an MCAP without camera info",
            Some(&car1),
            "application/x-mcap",
            without_info,
            None,
            422,
            "no_camera_info",
        ),
        (
            "a body over the cap",
            Some(&car1),
            "application/x-mcap",
            oversized,
            None,
            413,
            "scan_too_large",
        ),
        (
            "a wrong Content-Digest",
            Some(&car1),
            "application/x-mcap",
            good.clone(),
            Some(("content-digest", wrong_digest)),
            400,
            "digest_mismatch",
        ),
        (
            "a malformed Content-Digest",
            Some(&car1),
            "application/x-mcap",
            good.clone(),
            Some(("content-digest", "sha-256=:!!:")),
            400,
            "bad_digest",
        ),
    ];
    for (name, token, content_type, body, header, status, expected_code) in rows {
        let mut request = server
            .http
            .post(format!("{}/api/v1/scans", server.base))
            .header("content-type", content_type)
            .body(body);
        if let Some(t) = token {
            request = request.bearer_auth(t);
        }
        if let Some((k, v)) = header {
            request = request.header(k, v);
        }
        let response = request
            .send()
            .await
            .unwrap_or_else(|e| panic!("{name}: no answer: {e:?}"));
        let got = response.status().as_u16();
        let body: Value = response.json().await.unwrap_or(Value::Null);
        assert_eq!(
            (got, code(&body)),
            (status, expected_code),
            "{name}: {body}"
        );
        assert!(
            !body["error"]["message"].as_str().unwrap_or("").is_empty(),
            "{name}: a message"
        );
        assert_eq!(stored(&server).await, baseline, "{name}: nothing stored");
    }

    // A body over the cap sent chunked, without Content-Length: the cap holds while streaming.
    let chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        (0..17).map(|_| Ok(vec![0u8; 64 << 10])).collect();
    let response = server
        .http
        .post(format!("{}/api/v1/scans", server.base))
        .bearer_auth(&car1)
        .header("content-type", "application/x-mcap")
        .body(reqwest::Body::wrap_stream(futures::stream::iter(chunks)))
        .send()
        .await
        .unwrap();
    let got = response.status().as_u16();
    let body: Value = response.json().await.unwrap_or(Value::Null);
    assert_eq!(
        (got, code(&body)),
        (413, "scan_too_large"),
        "a chunked body over the cap: {body}"
    );
    assert_eq!(
        stored(&server).await,
        baseline,
        "a chunked body over the cap: nothing stored"
    );

    // Another vehicle's token on every job route → 404, like an unknown id.
    let job_routes = [
        ("GET", format!("/api/v1/jobs/{job_id}")),
        ("GET", format!("/api/v1/jobs/{job_id}/mesh")),
        ("GET", format!("/api/v1/jobs/{job_id}/image")),
        ("GET", format!("/api/v1/jobs/{job_id}/camera")),
        ("GET", format!("/api/v1/jobs/{job_id}/initial")),
        ("POST", format!("/api/v1/jobs/{job_id}/claim")),
        ("POST", format!("/api/v1/jobs/{job_id}/release")),
        ("GET", format!("/api/v1/jobs/{job_id}/session")),
        ("POST", format!("/api/v1/jobs/{job_id}/refine")),
        ("POST", format!("/api/v1/jobs/{job_id}/submit")),
        ("GET", format!("/api/v1/jobs/{job_id}/result")),
        ("GET", format!("/api/v1/jobs/{job_id}/overlay.png")),
        ("GET", format!("/api/v1/jobs/{job_id}/export?format=json")),
    ];
    for (method, path) in &job_routes {
        for (who, token, status, expected_code) in [
            ("another vehicle", Some(car2.as_str()), 404, "not_found"),
            ("no token", None, 401, "unauthorized"),
            (
                "a wrong token",
                Some("xrcal_staff_wrong"),
                401,
                "unauthorized",
            ),
        ] {
            let url = format!("{}{path}", server.base);
            let mut request = if *method == "GET" {
                server.http.get(url)
            } else {
                server.http.post(url)
            };
            if let Some(t) = token {
                request = request.bearer_auth(t);
            }
            let response = request.send().await.unwrap();
            let got = response.status().as_u16();
            let body: Value = response.json().await.unwrap_or(Value::Null);
            assert_eq!(
                (got, code(&body)),
                (status, expected_code),
                "{who} on {method} {path}: {body}"
            );
        }
    }
    let (status, body) = server
        .get_json("/api/v1/jobs/job_doesnotexist", Some(&alice))
        .await;
    assert_eq!((status, code(&body)), (404, "not_found"));
    let (status, body) = server.get_json("/api/v1/jobs", Some(&car1)).await;
    assert_eq!(
        (status, code(&body)),
        (403, "forbidden"),
        "vehicles may not list the fleet"
    );

    // Malformed queries.
    for (path, expected_code) in [
        ("/api/v1/jobs?status=sleeping", "bad_status"),
        ("/api/v1/jobs?limit=0", "bad_limit"),
        ("/api/v1/jobs?limit=abc", "bad_query"),
        ("/api/v1/jobs?cursor=garbage!!", "bad_cursor"),
        ("/api/v1/jobs?colour=red", "bad_query"),
    ] {
        let (status, body) = server.get_json(path, Some(&operator)).await;
        assert_eq!(
            (status, code(&body)),
            (400, expected_code),
            "{path}: {body}"
        );
    }
    let (status, body) = server
        .get_json(
            &format!("/api/v1/jobs/{job_id}/result?wait=soon"),
            Some(&car1),
        )
        .await;
    assert_eq!((status, code(&body)), (400, "bad_query"), "{body}");
    // Numbers a Duration cannot hold: refused, not a panic in the handler.
    for wait in ["NaN", "inf", "-inf", "-1", "1e400"] {
        let (status, body) = server
            .get_json(
                &format!("/api/v1/jobs/{job_id}/result?wait={wait}"),
                Some(&car1),
            )
            .await;
        assert_eq!(
            (status, code(&body)),
            (400, "bad_query"),
            "wait={wait}: {body}"
        );
        assert!(
            body["error"]["message"]
                .as_str()
                .is_some_and(|m| m.contains("wait must be")),
            "wait={wait}: {body}"
        );
    }
    let (status, body) = server.get_json("/api/v1/nothing-here", Some(&alice)).await;
    assert_eq!((status, code(&body)), (404, "no_route"));

    // Claims: a second staff member is refused; operators may not claim.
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
        .post(
            &format!("/api/v1/jobs/{job_id}/claim"),
            Some(&bob),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!((status, code(&body)), (409, "claimed_by_other"));
    let (status, body) = server
        .post(
            &format!("/api/v1/jobs/{job_id}/claim"),
            Some(&operator),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!((status, code(&body)), (403, "forbidden"));
    let (status, body) = server
        .post(
            &format!("/api/v1/jobs/{job_id}/submit"),
            Some(&bob),
            "application/json",
            vec![],
        )
        .await;
    assert_eq!(
        (status, code(&body)),
        (409, "not_holder"),
        "only the holder submits"
    );
    let (status, body) = server
        .get_json(&format!("/api/v1/jobs/{job_id}/session"), Some(&alice))
        .await;
    assert_eq!((status, code(&body)), (426, "websocket_required"));

    // Malformed JSON on every JSON route (submit takes a body), and non-rigid poses.
    for bad in [
        &b"{bad"[..],
        b"[1,2,3]",
        b"{\"camera_from_lidar\": 5}",
        b"{\"camera_from_lidar\": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}",
        b"{\"pose\": []}",
        // Rigid, but the camera 1e300 m from the lidar.
        b"{\"camera_from_lidar\": [[1,0,0,1e300],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}",
    ] {
        let (status, body) = server
            .post(
                &format!("/api/v1/jobs/{job_id}/submit"),
                Some(&alice),
                "application/json",
                bad.to_vec(),
            )
            .await;
        assert_eq!(
            (status, code(&body)),
            (400, "bad_json"),
            "{}: {body}",
            String::from_utf8_lossy(bad)
        );
    }

    // A body over the limit is a JSON error too (axum's own 413 is plain text).
    let (status, body) = server
        .post(
            &format!("/api/v1/jobs/{job_id}/submit"),
            Some(&alice),
            "application/json",
            vec![b' '; 3 << 20],
        )
        .await;
    assert_eq!((status, code(&body)), (413, "bad_json"), "{body}");

    // The edit stream: a skipped seq, malformed frames, an impossible edit; none is stored.
    let mut session = server.session(&job_id, &alice).await;
    let state = session.next().await;
    assert_eq!(state["state"]["last_seq"], 0);
    session.send(json!({"seq": 2, "edit": {"undo": {}}})).await;
    let error = session.next().await;
    assert_eq!(error["error"]["code"], "seq_gap", "{error}");
    assert_eq!(session.next().await["state"]["last_seq"], 0);
    session
        .send(json!({"seq": 1, "edit": {"teleport": {}}}))
        .await;
    assert_eq!(session.next().await["error"]["code"], "bad_frame");
    session.send(json!("not even an object")).await;
    assert_eq!(session.next().await["error"]["code"], "bad_frame");
    session
        .send(json!({"seq": 1, "edit": {"remove_anchor": {"id": "missing"}}}))
        .await;
    assert_eq!(session.next().await["error"]["code"], "bad_edit");
    assert_eq!(session.next().await["state"]["last_seq"], 0);
    // Finite but beyond any scan: a pose 1e300 m out, an anchor 1e30 m out, an id of 16 000
    // characters.
    let identity = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let mut far = identity;
    far[0][3] = 1e300;
    for edit in [
        json!({"set_pose": {"camera_from_lidar": far}}),
        json!({"add_anchor": {"id": "a1", "point_in_lidar": [1e30, 0, 0], "pixel": [10, 10]}}),
        json!({"add_anchor": {"id": "x".repeat(16_000), "point_in_lidar": [5, 0, 0], "pixel": [10, 10]}}),
    ] {
        session.send(json!({"seq": 1, "edit": edit})).await;
        let error = session.next().await;
        assert_eq!(error["error"]["code"], "bad_edit", "{edit}: {error}");
        assert_eq!(session.next().await["state"]["last_seq"], 0);
    }
    session.send(json!({"seq": 1, "edit": {"undo": {}}})).await;
    assert_eq!(
        session.next().await,
        json!({"ack": 1}),
        "the stream still works"
    );
    session.close().await;
    assert_eq!(
        server.state.store.load_session(&job_id).await?.edits.len(),
        1,
        "only the good edit is stored"
    );

    // Two devices of the same holder: both resume the state. When both write under the same
    // seq, the later one is refused (seq_conflict, the state, the connection closed), not
    // acknowledged as if it were a resend of the other's edit.
    let mut first = server.session(&job_id, &alice).await;
    assert_eq!(first.next().await["state"]["last_seq"], 1);
    let mut second = server.session(&job_id, &alice).await;
    assert_eq!(second.next().await["state"]["last_seq"], 1);
    second.send(json!({"seq": 2, "edit": {"redo": {}}})).await;
    assert_eq!(second.next().await, json!({"ack": 2}));
    assert_eq!(second.next().await["state"]["last_seq"], 2);
    first.send(json!({"seq": 2, "edit": {"undo": {}}})).await;
    let error = first.next().await;
    assert_eq!(error["error"]["code"], "seq_conflict", "{error}");
    assert!(
        error["error"]["message"]
            .as_str()
            .unwrap()
            .contains("from 3"),
        "{error}"
    );
    assert_eq!(first.next().await["state"]["last_seq"], 2);
    assert!(first.ended().await, "the conflicting connection is closed");
    // Renumbered after the state, on a new connection, the edit is stored.
    let mut first = server.session(&job_id, &alice).await;
    assert_eq!(first.next().await["state"]["last_seq"], 2);
    first.send(json!({"seq": 3, "edit": {"undo": {}}})).await;
    assert_eq!(first.next().await, json!({"ack": 3}));
    first.close().await;
    // A resend of a stored edit is acknowledged again; another edit under a stored seq is not.
    second.send(json!({"seq": 2, "edit": {"redo": {}}})).await;
    assert_eq!(second.next().await, json!({"ack": 2}));
    second.send(json!({"seq": 1, "edit": {"redo": {}}})).await;
    assert_eq!(second.next().await["error"]["code"], "seq_conflict");
    assert_eq!(second.next().await["state"]["last_seq"], 3);
    assert!(second.ended().await);
    let edits = server.state.store.load_session(&job_id).await?.edits;
    assert_eq!(
        edits,
        [(1, Edit::Undo {}), (2, Edit::Redo {}), (3, Edit::Undo {})]
    );
    Ok(())
}

async fn uploads_are_rate_limited_per_token(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |config| {
        config.upload.per_minute = 1.0;
        config.upload.burst = 2.0;
    })
    .await;
    let car = server.token(Role::Vehicle, Some("car-9"), "car 9").await;
    let other = server.token(Role::Vehicle, Some("car-8"), "car 8").await;
    for i in 0..2 {
        let (status, body) = server
            .upload(&car, vec![0u8; 10], Some(&format!("k{i}")))
            .await;
        assert_eq!((status, code(&body)), (422, "not_mcap"));
    }
    let response = server
        .http
        .post(format!("{}/api/v1/scans", server.base))
        .bearer_auth(&car)
        .header("content-type", "application/x-mcap")
        .body(vec![0u8; 10])
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 429);
    assert!(response.headers().get("retry-after").is_some());
    let (status, _) = server.upload(&other, vec![0u8; 10], None).await;
    assert_eq!(status, 422, "another token has its own bucket");
    Ok(())
}

/// One claim or one token cannot open sessions without bound: over the per-job and the
/// per-token limits a session is refused with 429 `too_many_sessions`, and closing one frees its
/// place. The counts are per process, so one backend.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sessions_per_job_and_token_are_capped() {
    common::db::run_on(
        xrcal_server::storage::Backend::Sqlite,
        "session_caps",
        session_caps,
    )
    .await;
}

async fn session_caps(db: &TestDb) -> anyhow::Result<()> {
    let server = TestServer::start(db, |c| {
        c.session.max_per_job = 2;
        c.session.max_per_token = 3;
    })
    .await;
    let vehicle = server.token(Role::Vehicle, Some("car-1"), "car 1").await;
    let alice = server.token(Role::Staff, None, "alice").await;
    let (status, upload) = server
        .upload(&vehicle, synthetic_scan_bytes(41), None)
        .await;
    assert_eq!(status, 201, "{upload}");
    let job_a = upload["jobs"][0]["job_id"].as_str().unwrap().to_owned();
    let (_, upload) = server
        .upload(&vehicle, synthetic_scan_bytes(42), None)
        .await;
    let job_b = upload["jobs"][0]["job_id"].as_str().unwrap().to_owned();
    for job in [&job_a, &job_b] {
        server.wait_meshed(job, &alice).await;
        assert_eq!(server.job_action(job, "claim", &alice).await.0, 200);
    }
    let refused = |outcome: Result<_, (u16, Value)>, what: &str| match outcome {
        Ok(_) => panic!("{what}: a session over the limit was opened"),
        Err((status, body)) => {
            assert_eq!(
                (status, code(&body)),
                (429, "too_many_sessions"),
                "{what}: {body}"
            );
            body["error"]["message"]
                .as_str()
                .unwrap_or_default()
                .to_owned()
        }
    };
    let first = server.session(&job_a, &alice).await;
    let second = server.session(&job_a, &alice).await;
    let message = refused(
        server.try_session(&job_a, &alice).await,
        "a third on one job",
    );
    assert!(message.contains("2 open sessions"), "{message}");
    let _on_b = server.session(&job_b, &alice).await;
    let message = refused(
        server.try_session(&job_b, &alice).await,
        "a fourth of one token",
    );
    assert!(message.contains("this token has 3"), "{message}");
    // Closing one gives its place back.
    let until_open = |n: usize| {
        let sessions = std::sync::Arc::clone(&server.state.sessions);
        let job = job_a.clone();
        async move {
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
            while sessions.of_job(&job) > n {
                assert!(
                    std::time::Instant::now() < deadline,
                    "a closed session kept its place"
                );
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
        }
    };
    first.close().await;
    until_open(1).await;
    let again = server.session(&job_a, &alice).await;
    again.close().await;
    second.close().await;
    until_open(0).await;

    // A browser page of another site may not open a session; the server's own pages, an
    // origin the operator allowed, and clients without an Origin may.
    let bearer = format!("Bearer {alice}");
    let host = server.base.trim_start_matches("http://").to_owned();
    let own = format!("http://{host}");
    let headers =
        |origin: &'static str| vec![("authorization", bearer.as_str()), ("origin", origin)];
    let outcome = server
        .try_session_with(&job_a, &headers("https://evil.example"))
        .await;
    let message = match outcome {
        Ok(_) => panic!("another site's page opened a session"),
        Err((status, body)) => {
            assert_eq!((status, code(&body)), (403, "forbidden"), "{body}");
            body["error"]["message"]
                .as_str()
                .unwrap_or_default()
                .to_owned()
        }
    };
    assert!(message.contains("https://evil.example"), "{message}");
    let allowed = TestServer::start(db, |c| {
        c.http.allowed_origins = vec!["https://console.example".into()];
    })
    .await;
    let allowed_headers = [
        ("authorization", bearer.as_str()),
        ("origin", "https://console.example"),
    ];
    assert!(
        allowed
            .try_session_with(&job_a, &allowed_headers)
            .await
            .is_ok(),
        "an allowed origin"
    );
    let same = [("authorization", bearer.as_str()), ("origin", own.as_str())];
    assert!(
        server.try_session_with(&job_a, &same).await.is_ok(),
        "the server's own page"
    );

    // The token in the WebSocket subprotocol is a credential only on an upgrade.
    let response = server
        .http
        .get(format!("{}/api/v1/jobs", server.base))
        .header("sec-websocket-protocol", format!("xrcal, bearer.{alice}"))
        .send()
        .await?;
    assert_eq!(
        response.status(),
        401,
        "a plain request with the token as a subprotocol"
    );
    // Every response tells browsers not to frame it or guess its type, with the CSP.
    for name in [
        "content-security-policy",
        "x-frame-options",
        "x-content-type-options",
    ] {
        assert!(response.headers().contains_key(name), "{name}");
    }
    let csp = response.headers()["content-security-policy"].to_str()?;
    assert!(
        csp.contains("frame-ancestors 'none'") && csp.contains("script-src 'self'"),
        "{csp}"
    );
    Ok(())
}

/// Slow and idle clients cannot hold connections or staging files (a slowloris): a request head
/// must arrive within the header timeout (also the next one on a keep-alive connection), an
/// upload that stalls or trickles is refused with 408 and its staging file removed, and a
/// connection over the cap gets 503 `unavailable` at once. One backend: this is the listener's.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn slow_and_idle_clients_are_cut_off() {
    common::db::run_on(
        xrcal_server::storage::Backend::Sqlite,
        "slow_clients",
        slow_clients,
    )
    .await;
}

async fn slow_clients(db: &TestDb) -> anyhow::Result<()> {
    use std::time::{Duration, Instant};
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio::net::TcpStream;

    /// Reads until the server closes; the text it sent and how long that took.
    async fn until_closed(stream: &mut TcpStream) -> (String, Duration) {
        let started = Instant::now();
        let mut text = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            match tokio::time::timeout(Duration::from_secs(8), stream.read(&mut buf)).await {
                Ok(Ok(0) | Err(_)) => break,
                Ok(Ok(n)) => text.extend_from_slice(&buf[..n]),
                Err(_) => panic!("the server kept the connection open 8 s"),
            }
        }
        (
            String::from_utf8_lossy(&text).into_owned(),
            started.elapsed(),
        )
    }

    let server = TestServer::start(db, |c| {
        c.http.header_read_timeout = Duration::from_secs(1);
        c.upload.body_idle_timeout = Duration::from_secs(1);
        c.upload.min_bytes_per_sec = 1024.0;
    })
    .await;
    let address = server.base.trim_start_matches("http://").to_owned();
    let vehicle = server.token(Role::Vehicle, Some("car-1"), "car 1").await;

    // Half a request head, then nothing.
    let mut slow_head = TcpStream::connect(&address).await?;
    slow_head
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        .await?;
    let (_, took) = until_closed(&mut slow_head).await;
    assert!(took < Duration::from_secs(4), "closed after {took:?}");

    // A keep-alive connection that goes idle after its answer.
    let mut idle = TcpStream::connect(&address).await?;
    idle.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await?;
    let (text, took) = until_closed(&mut idle).await;
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(took < Duration::from_secs(4), "idle for {took:?}");

    // An upload that stalls, and one that trickles: 408, nothing staged.
    let head = |length: usize| {
        format!(
            "POST /api/v1/scans HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {vehicle}\r\n\
             Content-Type: application/x-mcap\r\nContent-Length: {length}\r\n\r\n"
        )
    };
    let mut stalled = TcpStream::connect(&address).await?;
    stalled.write_all(head(100_000).as_bytes()).await?;
    stalled.write_all(&[0x89; 100]).await?;
    let (text, _) = until_closed(&mut stalled).await;
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(
        text.contains("upload_interrupted") && text.contains("sent nothing"),
        "{text}"
    );
    let mut trickle = TcpStream::connect(&address).await?;
    trickle.write_all(head(100_000).as_bytes()).await?;
    let writer = tokio::spawn(async move {
        for _ in 0..12 {
            if trickle.write_all(&[0x89; 10]).await.is_err() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
        trickle
    });
    let mut trickle = writer.await?;
    let (text, _) = until_closed(&mut trickle).await;
    assert!(
        text.starts_with("HTTP/1.1 408") && text.contains("averaged"),
        "{text}"
    );
    let staged = std::fs::read_dir(server.state.blobs.staging_dir())?.count();
    assert_eq!(staged, 0, "no staging file is left behind");

    // The cap: every connection over it is answered 503 with the JSON error.
    let capped = TestServer::start(db, |c| c.http.max_connections = 4).await;
    let address = capped.base.trim_start_matches("http://").to_owned();
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(TcpStream::connect(&address).await?);
    }
    let mut over = TcpStream::connect(&address).await?;
    let (text, _) = until_closed(&mut over).await;
    assert!(text.starts_with("HTTP/1.1 503"), "{text}");
    let body: Value = serde_json::from_str(text.split("\r\n\r\n").nth(1).unwrap_or_default())?;
    assert_eq!(body["error"]["code"], "unavailable", "{text}");
    drop(held);
    // Once they are gone, the server answers again.
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        // Until the server noticed the closes, a new connection still gets the 503, before
        // the client even sent its request (which reqwest reports as an error).
        let answer = capped
            .http
            .get(format!("{}/healthz", capped.base))
            .send()
            .await;
        if answer.is_ok_and(|r| r.status() == 200) {
            break;
        }
        assert!(Instant::now() < deadline, "the cap was not released");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(())
}

backend_tests!(
    bad_requests_are_refused_and_store_nothing,
    uploads_are_rate_limited_per_token,
    long_sessions_are_rebuilt_from_a_snapshot,
);

/// M3: a long session is stored as a snapshot every 256 edits, so a rebuild (a reconnect, a
/// refinement, a submit) reads one snapshot and at most 256 edits after it, and gets exactly the
/// state the whole log gives.
async fn long_sessions_are_rebuilt_from_a_snapshot(db: &TestDb) -> anyhow::Result<()> {
    use xrcal_shared::protocol::{SNAPSHOT_EVERY_EDITS, SessionModel};
    let server = TestServer::start(db, |_| {}).await;
    let vehicle = server.token(Role::Vehicle, Some("car-1"), "car 1").await;
    let alice = server.token(Role::Staff, None, "alice").await;
    let (status, upload) = server
        .upload(&vehicle, synthetic_scan_bytes(43), None)
        .await;
    assert_eq!(status, 201, "{upload}");
    let job_id = upload["jobs"][0]["job_id"].as_str().unwrap().to_owned();
    server.wait_meshed(&job_id, &alice).await;
    assert_eq!(server.job_action(&job_id, "claim", &alice).await.0, 200);
    let mut session = server.session(&job_id, &alice).await;
    let initial = session.next().await["state"]["camera_from_lidar"].clone();
    let job = server.state.store.get_job(&job_id).await?.unwrap();
    let mut whole_log = SessionModel::new(job.initial_pose);
    let last_seq = 2 * SNAPSHOT_EVERY_EDITS + 88;
    for seq in 1..=last_seq {
        let edit = match seq % 50 {
            10 => {
                json!({"add_anchor": {"id": format!("a{seq}"), "point_in_lidar": [5, 1, 0], "pixel": [10, seq]}})
            }
            20 | 21 => json!({"undo": {}}),
            22 => json!({"redo": {}}),
            _ => {
                json!({"set_pose": {"camera_from_lidar": common::server::shifted_pose(&initial, seq as f64 * 1e-4)}})
            }
        };
        session.send(json!({"seq": seq, "edit": edit})).await;
        // An undo or redo is answered with the state it leads to, then the ack.
        loop {
            let frame = session.next().await;
            if frame.get("state").is_none() {
                assert_eq!(frame, json!({"ack": seq}), "edit {seq}");
                break;
            }
        }
        whole_log.apply(seq, &serde_json::from_value::<Edit>(edit)?)?;
    }
    session.close().await;

    let log = server.state.store.load_session(&job_id).await?;
    let (snapshot_seq, _) = log.snapshot.as_ref().expect("a snapshot after 600 edits");
    assert_eq!(*snapshot_seq, 2 * SNAPSHOT_EVERY_EDITS);
    assert_eq!(
        log.edits.len() as u64,
        last_seq - snapshot_seq,
        "only the tail is read"
    );
    let rebuilt = xrcal_server::service::sessions::load_model(&server.state, &job).await?;
    assert_eq!(
        rebuilt, whole_log,
        "snapshot + tail = the whole log, undo history included"
    );
    let mut again = server.session(&job_id, &alice).await;
    assert_eq!(
        again.next().await["state"],
        serde_json::to_value(whole_log.snapshot())?
    );
    again.close().await;
    Ok(())
}

/// The server's peak resident memory (VmHWM), in bytes.
fn peak_rss_bytes(pid: u32) -> anyhow::Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let kib: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no VmHWM in /proc/{pid}/status"))?;
    Ok(kib * 1024)
}

/// H1: the table's bombs, four at once of each kind, keep a real `xrcal serve`'s peak RSS under
/// the 680 MiB of docs/performance.md: scans at the pixel cap wait for their share of the
/// memory budget, junk chunks are never decompressed, and too much to decompress is refused on
/// the claims. Then every accepted scan is meshed, which decodes it again within the budget.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn four_bombs_at_once_stay_within_the_memory_budget() {
    common::db::run_on(
        xrcal_server::storage::Backend::Sqlite,
        "bombs",
        bombs_stay_within_the_budget,
    )
    .await;
}

async fn bombs_stay_within_the_budget(db: &TestDb) -> anyhow::Result<()> {
    use common::bombs::{junk_topic_bomb, solid_cameras_scan, used_schema_bomb};
    const RSS_BUDGET_BYTES: u64 = 680 << 20;
    let dir = common::temp_dir("bombs");
    let store = db.store().await;
    let vehicle = common::child::token(&store, Role::Vehicle, Some("car-b"), "car-b").await?;
    let staff = common::child::token(&store, Role::Staff, None, "staff").await?;
    let bombs: Vec<(&str, Vec<u8>, u16)> = tokio::task::spawn_blocking(|| {
        vec![
            // 62.7 M pixels, under the 64 M cap: 188 MB decoded per scan.
            (
                "8 solid 2800x2800 cameras",
                solid_cameras_scan(11, 8, 2800),
                201,
            ),
            (
                "2 x 120 MiB of zeros on a junk topic",
                junk_topic_bomb(12, 2, 120 << 20),
                201,
            ),
            (
                "3 x 180 MiB of zeros as point clouds",
                used_schema_bomb(13, 3, 180 << 20),
                422,
            ),
        ]
    })
    .await?;
    let server =
        common::child::ChildServer::start(&db.url, &dir.join("blobs"), &dir, "bombs", &[]).await?;
    let mut jobs = Vec::new();
    for (what, bytes, expected) in &bombs {
        let mut uploads = tokio::task::JoinSet::new();
        for i in 0..4 {
            let (http, base, token) = (server.http.clone(), server.base.clone(), vehicle.clone());
            let (bytes, key) = (bytes.clone(), format!("{what} {i}"));
            uploads.spawn(
                async move { common::child::upload(&http, &base, &token, &key, bytes).await },
            );
        }
        while let Some(answer) = uploads.join_next().await {
            let (status, body, _) = answer?.map_err(anyhow::Error::msg)?;
            anyhow::ensure!(
                status == *expected,
                "{what} ({} bytes): {status} {body}, expected {expected}",
                bytes.len()
            );
            if status == 201 {
                jobs.extend(body["jobs"].as_array().into_iter().flatten().cloned());
            }
        }
        eprintln!(
            "{what} ({} bytes) x 4: {expected}; peak RSS so far {} MiB",
            bytes.len(),
            peak_rss_bytes(server.pid)? >> 20
        );
    }
    for job in &jobs {
        let job_id = job["job_id"].as_str().unwrap_or_default();
        server
            .wait_job(job_id, &staff, std::time::Duration::from_secs(240), |j| {
                j["status"] == "ready"
            })
            .await?;
    }
    let peak = peak_rss_bytes(server.pid)?;
    eprintln!(
        "peak RSS after {} jobs meshed: {} MiB (budget {} MiB)",
        jobs.len(),
        peak >> 20,
        RSS_BUDGET_BYTES >> 20
    );
    anyhow::ensure!(
        peak < RSS_BUDGET_BYTES,
        "the server's peak RSS was {} MiB, over {} MiB",
        peak >> 20,
        RSS_BUDGET_BYTES >> 20
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// A small tmpfs, unmounted (lazily) when dropped.
struct SmallDisk(std::path::PathBuf);

impl SmallDisk {
    /// Mounts a tmpfs of `size_mib` at `at`; `None` (with the reason) where mounting is not
    /// allowed (not root).
    fn mount(at: &std::path::Path, size_mib: u32) -> Option<Self> {
        std::fs::create_dir_all(at).ok()?;
        let output = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size_mib}m"), "tmpfs"])
            .arg(at)
            .output()
            .ok()?;
        if !output.status.success() {
            eprintln!(
                "SKIP: cannot mount a tmpfs at {} (needs root): {}",
                at.display(),
                String::from_utf8_lossy(&output.stderr).trim()
            );
            return None;
        }
        Some(Self(at.to_path_buf()))
    }

    /// Writes a file until the disk is full; returns its path.
    fn fill(&self) -> std::path::PathBuf {
        use std::io::Write as _;
        let path = self.0.join("filler");
        let mut file = std::fs::File::create(&path).unwrap();
        let block = vec![0xA5u8; 64 << 10];
        while file
            .write_all(&block)
            .and_then(|()| file.sync_data())
            .is_ok()
        {}
        path
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .status();
    }
}

/// L6: with the data folder's disk full (blobs and SQLite on a 24 MiB tmpfs), an upload is
/// answered 507 `storage_full`, stores nothing and leaves no staging file; an edit gets an error
/// frame `storage_full` before the socket closes; `/readyz` answers 503 `storage_full`; once
/// space is freed everything works again.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_full_disk_is_answered_507_and_reported_by_readyz() {
    let dir = common::temp_dir("disk-full");
    let Some(disk) = SmallDisk::mount(&dir.join("data"), 24) else {
        return;
    };
    let result = full_disk_checks(&dir, &disk).await;
    drop(disk);
    result.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The pose of a session's first `state` frame.
fn state_pose(frame: &Option<Value>) -> anyhow::Result<Value> {
    frame
        .as_ref()
        .map(|f| f["state"]["camera_from_lidar"].clone())
        .filter(Value::is_array)
        .ok_or_else(|| anyhow::anyhow!("no state frame first: {frame:?}"))
}

async fn full_disk_checks(dir: &std::path::Path, disk: &SmallDisk) -> anyhow::Result<()> {
    use anyhow::ensure;
    let database_url = format!("sqlite://{}/xrcal.db", disk.0.display());
    let blobs = disk.0.join("blobs");
    let server = common::child::ChildServer::start(
        &database_url,
        &blobs,
        dir,
        "disk-full",
        &[("XRCAL_MIN_FREE_DISK_MIB", "4")],
    )
    .await?;
    let store = xrcal_server::storage::Store::connect(&database_url).await?;
    let vehicle = common::child::token(&store, Role::Vehicle, Some("car-f"), "car-f").await?;
    let staff = common::child::token(&store, Role::Staff, None, "staff").await?;
    let scan = synthetic_scan_bytes(31);
    let upload = |key: &'static str| {
        let (http, base, token, scan) = (
            server.http.clone(),
            server.base.clone(),
            vehicle.clone(),
            scan.clone(),
        );
        async move { common::child::upload(&http, &base, &token, key, scan).await }
    };
    let (status, first, _) = upload("before").await.map_err(anyhow::Error::msg)?;
    ensure!(status == 201, "{status} {first}");
    let job_id = first["jobs"][0]["job_id"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    server
        .wait_job(&job_id, &staff, std::time::Duration::from_secs(60), |j| {
            j["status"] == "ready"
        })
        .await?;
    let (status, claim) = server
        .post_empty(&format!("/api/v1/jobs/{job_id}/claim"), &staff)
        .await?;
    ensure!(status == 200, "claim: {status} {claim}");
    let mut socket = server.session(&job_id, &staff).await?;
    let timeout = std::time::Duration::from_secs(10);
    let state = common::child::next_json(&mut socket, timeout).await?;
    let (_, before) = server.get_json("/api/v1/jobs?limit=100", &staff).await?;

    let filler = disk.fill();
    let (status, ready) = server.get_json("/readyz", "").await?;
    ensure!(
        status == 503 && ready["error"]["code"] == "storage_full",
        "readyz on a full disk: {status} {ready}"
    );
    let (status, refused, _) = upload("during").await.map_err(anyhow::Error::msg)?;
    ensure!(
        status == 507 && refused["error"]["code"] == "storage_full",
        "upload on a full disk: {status} {refused}"
    );
    let staged: Vec<_> = std::fs::read_dir(blobs.join(".staging"))?
        .flatten()
        .map(|e| e.file_name())
        .collect();
    ensure!(staged.is_empty(), "staging files left behind: {staged:?}");
    let initial = state_pose(&state)?;
    // Enough edits to outgrow what SQLite's WAL has room for in pages it already holds.
    let mut refusal = None;
    for seq in 1..=2000u64 {
        let pose = common::server::shifted_pose(&initial, seq as f64 * 1e-4);
        let edit = json!({"seq": seq, "edit": {"set_pose": {"camera_from_lidar": pose}}});
        if common::child::send_json(&mut socket, &edit).await.is_err() {
            break;
        }
        match common::child::next_json(&mut socket, timeout).await? {
            Some(frame) if frame.get("ack").is_some() => {}
            other => {
                refusal = other;
                break;
            }
        }
    }
    ensure!(
        refusal
            .as_ref()
            .is_some_and(|f| f["error"]["code"] == "storage_full"),
        "an edit on a full disk: {refusal:?}"
    );
    let (_, during) = server.get_json("/api/v1/jobs?limit=100", &staff).await?;
    ensure!(
        during["jobs"] == before["jobs"],
        "the refused upload stored something: {during}"
    );

    std::fs::remove_file(filler)?;
    let (status, ready) = server.get_json("/readyz", "").await?;
    ensure!(status == 200, "readyz once space is free: {status} {ready}");
    let (status, after, _) = upload("after").await.map_err(anyhow::Error::msg)?;
    ensure!(status == 201, "upload once space is free: {status} {after}");
    Ok(())
}
