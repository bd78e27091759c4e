//! Crash safety with a real `xrcal serve` process, killed with `SIGKILL` (no shutdown code runs)
//! and restarted on the same database and blob folder, on SQLite and on PostgreSQL:
//! - uploads in flight at the kill: every upload answered 201 is there after the restart, no
//!   upload is half there (the restart removes blobs whose row was never committed), and
//!   retrying with the same `Idempotency-Key` never duplicates;
//! - a calibration session killed while edits stream: every acknowledged edit is in the durable
//!   log exactly as sent, with no gap, and the client resumes after `last_seq`;
//! - a worker killed while meshing: after its lease expires the restarted server meshes the
//!   scan and the job becomes `ready`.
//!
//! Each test keeps its folder (logs `*.stdout`, `*.stderr`, blobs) under `CARGO_TARGET_TMPDIR`
//! when it fails, and removes it when it passes.
#![allow(
    clippy::unwrap_used,
    clippy::cast_lossless,
    clippy::cast_precision_loss
)] // test code

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime};

use anyhow::{Context as _, bail, ensure};
use common::child::{ChildServer, next_json, raw_pool, send_json, token, upload};
use common::db::TestDb;
use common::server::{shifted_pose, synthetic_scan_bytes};
use futures::StreamExt as _;
use serde_json::{Value, json};
use sqlx::Row as _;
use xrcal_server::ingest::decode_mcap;
use xrcal_server::storage::Role;
use xrcal_shared::scan::ScanLimits;

backend_tests!(
    uploads_survive_sigkill,
    session_edits_survive_sigkill,
    meshing_resumes_after_worker_killed,
);

/// Runs `test` in a fresh folder; removes the folder when it passes, names it when it fails.
async fn in_folder<F>(name: &str, db: &TestDb, test: F) -> anyhow::Result<()>
where
    F: AsyncFnOnce(&Path) -> anyhow::Result<()>,
{
    let dir = common::temp_dir(&format!("crash-{name}-{}", db.backend));
    match test(&dir).await {
        Ok(()) => {
            let _ = std::fs::remove_dir_all(&dir);
            Ok(())
        }
        Err(e) => Err(e.context(format!("server logs and blobs in {}", dir.display()))),
    }
}

/// Every file below `dir`, as paths relative to it.
fn files_below(dir: &Path) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if let Ok(relative) = path.strip_prefix(dir) {
                found.insert(relative.display().to_string());
            }
        }
    }
    found
}

/// The job ids of an upload answer.
fn job_ids(answer: &Value) -> BTreeSet<String> {
    answer["jobs"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|j| j["job_id"].as_str().map(str::to_owned))
        .collect()
}

const UPLOADS: usize = 50;
const SCAN_SEEDS: usize = 5;
const KILL_AFTER_ANSWERS: usize = 15;

fn upload_key(i: usize) -> String {
    format!("upload-{i:02}")
}

/// 50 vehicles upload at once; the server is killed once 15 answers are in. After the restart
/// the database and the blob folder agree, every answer holds, and retries are idempotent.
async fn uploads_survive_sigkill(db: &TestDb) -> anyhow::Result<()> {
    in_folder("uploads", db, async |dir| {
        let blobs = dir.join("blobs");
        let store = db.store().await;
        let staff = token(&store, Role::Staff, None, "staff").await?;
        let mut vehicles = Vec::new();
        for i in 0..UPLOADS {
            let id = format!("car-{i:02}");
            let secret = token(&store, Role::Vehicle, Some(&id), &id).await?;
            vehicles.push((id, secret));
        }
        let scans: Vec<Vec<u8>> = tokio::task::spawn_blocking(|| {
            (0..SCAN_SEEDS)
                .map(|s| synthetic_scan_bytes(100 + s as u64))
                .collect()
        })
        .await?;
        let scan_of = |i: usize| &scans[i % SCAN_SEEDS];

        // 50 uploads at once; SIGKILL when 15 answers are in.
        let mut server = ChildServer::start(&db.url, &blobs, dir, "uploads-1", &[]).await?;
        let mut uploads = tokio::task::JoinSet::new();
        for (i, (_, secret)) in vehicles.iter().enumerate() {
            let (http, base, secret) = (server.http.clone(), server.base.clone(), secret.clone());
            let bytes = scan_of(i).clone();
            uploads.spawn(async move {
                (
                    i,
                    upload(&http, &base, &secret, &upload_key(i), bytes).await,
                )
            });
        }
        let mut answered: BTreeMap<usize, Value> = BTreeMap::new();
        let mut cut_off: BTreeMap<usize, String> = BTreeMap::new();
        let mut killed_at = None;
        while let Some(joined) = uploads.join_next().await {
            let (i, outcome) = joined?;
            match outcome {
                Ok((201, answer, _)) => {
                    answered.insert(i, answer);
                }
                Ok((status, body, _)) => bail!("upload {i} was answered {status}: {body}"),
                Err(e) if killed_at.is_some() => {
                    cut_off.insert(i, e);
                }
                Err(e) => bail!("upload {i} failed before the kill: {e}"),
            }
            if killed_at.is_none() && answered.len() >= KILL_AFTER_ANSWERS {
                server.kill()?;
                killed_at = Some(Instant::now());
            }
        }
        ensure!(killed_at.is_some(), "the server was never killed");
        eprintln!(
            "uploads: {} answered 201, {} cut off by the kill",
            answered.len(),
            cut_off.len()
        );
        ensure!(
            !cut_off.is_empty(),
            "every upload finished before the kill: nothing was in flight"
        );
        drop(server);

        // The restart sweeps what the kill left (no age limit here: nothing else is uploading).
        let restarted_at = SystemTime::now();
        let server = ChildServer::start(
            &db.url,
            &blobs,
            dir,
            "uploads-2",
            &[("XRCAL_ORPHAN_BLOB_AGE_SECS", "0")],
        )
        .await?;

        // Every scan row is whole: its blob (the bytes sent), all its jobs, its work item.
        let pool = raw_pool(&db.url).await?;
        let rows = sqlx::query(
            "SELECT scan_id, vehicle_id, idempotency_key, blob_key, response_json FROM scans",
        )
        .fetch_all(&pool)
        .await?;
        let mut committed: BTreeMap<usize, Value> = BTreeMap::new();
        let mut blob_keys = BTreeSet::new();
        for row in &rows {
            let scan_id: String = row.try_get("scan_id")?;
            let vehicle_id: String = row.try_get("vehicle_id")?;
            let key: Option<String> = row.try_get("idempotency_key")?;
            let blob_key: String = row.try_get("blob_key")?;
            let answer: Value = serde_json::from_str(&row.try_get::<String, _>("response_json")?)?;
            let i = (0..UPLOADS)
                .find(|&i| key.as_deref() == Some(upload_key(i).as_str()))
                .with_context(|| format!("scan {scan_id} has an unknown key {key:?}"))?;
            ensure!(
                vehicle_id == vehicles[i].0,
                "scan {scan_id}: vehicle {vehicle_id}"
            );
            ensure!(
                answer["scan_id"] == scan_id.as_str(),
                "scan {scan_id}: {answer}"
            );
            let blob = std::fs::read(blobs.join(&blob_key))
                .with_context(|| format!("scan {scan_id} has a row but no blob {blob_key}"))?;
            ensure!(
                &blob == scan_of(i),
                "the blob of scan {scan_id} is not the bytes sent"
            );
            decode_mcap(&blob, &ScanLimits::default())
                .map_err(|e| anyhow::anyhow!("the blob of scan {scan_id} does not decode: {e}"))?;
            let jobs = store.jobs_for_scan(&scan_id).await?;
            let stored: BTreeSet<String> = jobs.iter().map(|j| j.job_id.clone()).collect();
            ensure!(
                !stored.is_empty() && stored == job_ids(&answer),
                "scan {scan_id}: jobs {stored:?}, answer {answer}"
            );
            for job in &jobs {
                ensure!(
                    job.history.first().map(|h| h.status.as_str()) == Some("received"),
                    "job {} has history {:?}",
                    job.job_id,
                    job.history
                );
            }
            let work: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM work WHERE kind = 'mesh' AND subject = $1",
            )
            .bind(&scan_id)
            .fetch_one(&pool)
            .await?;
            ensure!(work == 1, "scan {scan_id} has {work} meshing work items");
            blob_keys.insert(blob_key);
            ensure!(
                committed.insert(i, answer).is_none(),
                "two scans for upload {i}"
            );
        }
        for (sql, what) in [
            (
                "SELECT COUNT(*) FROM jobs WHERE scan_id NOT IN (SELECT scan_id FROM scans)",
                "jobs without a scan",
            ),
            (
                "SELECT COUNT(*) FROM work WHERE subject NOT IN (SELECT scan_id FROM scans)",
                "work items without a scan",
            ),
            (
                "SELECT COUNT(*) FROM job_events WHERE job_id NOT IN (SELECT job_id FROM jobs)",
                "history without a job",
            ),
        ] {
            let n: i64 = sqlx::query_scalar(sql).fetch_one(&pool).await?;
            ensure!(n == 0, "{n} {what}");
        }

        // Every 201 holds: the same answer is stored, and the API shows its jobs.
        for (i, answer) in &answered {
            ensure!(
                committed.get(i) == Some(answer),
                "upload {i} was answered {answer} but the database has {:?}",
                committed.get(i)
            );
            for job in answer["jobs"].as_array().into_iter().flatten() {
                let job_id = job["job_id"].as_str().context("job_id")?;
                let (status, view) = server
                    .get_json(&format!("/api/v1/jobs/{job_id}"), &staff)
                    .await?;
                ensure!(status == 200, "GET /jobs/{job_id}: {status} {view}");
                ensure!(
                    view["scan_id"] == answer["scan_id"]
                        && view["vehicle_id"] == vehicles[*i].0.as_str()
                        && view["camera"] == job["camera"],
                    "job {job_id}: {view}"
                );
            }
        }

        // The API shows exactly the committed jobs (no leftovers of cut-off uploads).
        let expected_jobs: BTreeSet<String> = committed.values().flat_map(job_ids).collect();
        ensure!(
            list_jobs(&server, &staff).await? == expected_jobs,
            "GET /jobs lists other jobs than the committed scans have"
        );
        let files = files_below(&blobs);
        // Staged files from before the restart are the kill's leftovers; younger ones are the
        // new server's own writes in flight (its workers resume meshing and store blobs).
        let staging = files
            .iter()
            .filter(|f| f.starts_with(".staging"))
            .filter(|f| {
                std::fs::metadata(blobs.join(f))
                    .and_then(|m| m.modified())
                    .is_ok_and(|modified| modified < restarted_at)
            })
            .count();
        let orphans = files
            .iter()
            .filter(|f| f.starts_with("scans/") && !blob_keys.contains(*f))
            .count();
        eprintln!(
            "uploads: {} scans committed ({} without an answer), {staging} staging leftovers, \
             {orphans} scan blobs without a row",
            committed.len(),
            committed.len() - answered.len()
        );
        ensure!(
            staging == 0 && orphans == 0,
            "the restart left {staging} staged uploads and {orphans} scan blobs without a row"
        );

        // Retries with the same key: the committed answer again, or one new scan.
        let mut finals = committed.clone();
        for i in cut_off.keys() {
            let (status, answer, replayed) = upload(
                &server.http,
                &server.base,
                &vehicles[*i].1,
                &upload_key(*i),
                scan_of(*i).clone(),
            )
            .await
            .map_err(|e| anyhow::anyhow!("retry of upload {i}: {e}"))?;
            ensure!(status == 201, "retry of upload {i}: {status} {answer}");
            match committed.get(i) {
                Some(first) => ensure!(
                    &answer == first && replayed,
                    "retry of committed upload {i}: {answer} (replayed: {replayed}), first {first}"
                ),
                None => ensure!(!replayed, "retry of upload {i} claims to be a replay"),
            }
            finals.insert(*i, answer);
        }
        ensure!(finals.len() == UPLOADS);
        // And once more for all: nothing new.
        for (i, (_, secret)) in vehicles.iter().enumerate() {
            let (status, answer, replayed) = upload(
                &server.http,
                &server.base,
                secret,
                &upload_key(i),
                scan_of(i).clone(),
            )
            .await
            .map_err(|e| anyhow::anyhow!("second retry of upload {i}: {e}"))?;
            ensure!(
                status == 201 && replayed && answer == finals[&i],
                "second retry of upload {i}: {status} {answer}"
            );
        }
        let scans_stored: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM scans")
            .fetch_one(&pool)
            .await?;
        let work_items: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM work WHERE kind = 'mesh'")
            .fetch_one(&pool)
            .await?;
        ensure!(
            scans_stored == UPLOADS as i64 && work_items == UPLOADS as i64,
            "{scans_stored} scans and {work_items} work items for {UPLOADS} uploads"
        );
        let all_jobs: BTreeSet<String> = finals.values().flat_map(job_ids).collect();
        ensure!(list_jobs(&server, &staff).await? == all_jobs);
        pool.close().await;
        Ok(())
    })
    .await
}

/// Every job id `GET /api/v1/jobs` lists, all pages.
async fn list_jobs(server: &ChildServer, token: &str) -> anyhow::Result<BTreeSet<String>> {
    let mut ids = BTreeSet::new();
    let mut cursor: Option<String> = None;
    loop {
        let path = match &cursor {
            Some(c) => format!("/api/v1/jobs?limit=200&cursor={c}"),
            None => "/api/v1/jobs?limit=200".to_owned(),
        };
        let (status, page) = server.get_json(&path, token).await?;
        ensure!(status == 200, "GET {path}: {status} {page}");
        for job in page["jobs"].as_array().context("jobs")? {
            ids.insert(job["job_id"].as_str().context("job_id")?.to_owned());
        }
        match page["next_cursor"].as_str() {
            Some(next) => cursor = Some(next.to_owned()),
            None => return Ok(ids),
        }
    }
}

/// Acknowledged edits before the kill.
const ACKS_BEFORE_KILL: u64 = 40;
/// The client keeps at most this many edits unacknowledged.
const WINDOW: u64 = 32;
/// More edits than the test ever gets to: the client is still sending at the kill.
const MAX_SEQ: u64 = 100_000;

/// Edit `seq` of the session test: mostly pose changes (with full-precision floats), and per
/// ten edits an anchor that is added (…3), moved (…5) and removed (…7).
fn edit_for(seq: u64, initial: &Value) -> Value {
    let id = format!("a{}", seq / 10);
    let decade = (seq / 10) as f64;
    match seq % 10 {
        3 => {
            json!({"add_anchor": {"id": id, "point_in_lidar": [5.0 + decade / 7.0, 1.0 / 3.0, 0.5], "pixel": [240.125, 150.0 + decade / 9.0]}})
        }
        5 => {
            json!({"move_anchor": {"id": id, "point_in_lidar": [6.0 + decade / 7.0, 2.0 / 3.0, 0.25], "pixel": [241.5, 151.0 + decade / 9.0]}})
        }
        7 => json!({"remove_anchor": {"id": id}}),
        _ => {
            json!({"set_pose": {"camera_from_lidar": shifted_pose(initial, seq as f64 * 1e-4 + 1.0 / 3.0e6)}})
        }
    }
}

/// The session's pose and anchor ids after edits `1..=last_seq`.
fn expected_state(last_seq: u64, initial: &Value) -> (Value, Vec<String>) {
    let pose = (1..=last_seq)
        .rev()
        .map(|seq| edit_for(seq, initial))
        .find_map(|e| e["set_pose"].get("camera_from_lidar").cloned())
        .unwrap_or_else(|| initial.clone());
    let anchors = if (3..=6).contains(&(last_seq % 10)) {
        vec![format!("a{}", last_seq / 10)]
    } else {
        Vec::new()
    };
    (pose, anchors)
}

/// Checks the durable log: edits `1..=last_seq`, no gap, each exactly as sent.
async fn check_log(
    store: &xrcal_server::storage::Store,
    job_id: &str,
    last_seq: u64,
    initial: &Value,
) -> anyhow::Result<()> {
    let log = store.load_session(job_id).await?;
    // Edits up to a snapshot are read through it.
    let after = log.snapshot.as_ref().map_or(0, |(seq, model)| {
        assert_eq!(
            model.last_seq(),
            *seq,
            "the snapshot is the model after its seq"
        );
        *seq
    });
    let seqs: Vec<u64> = log.edits.iter().map(|(seq, _)| *seq).collect();
    ensure!(
        seqs == (after + 1..=last_seq).collect::<Vec<_>>(),
        "the log holds seqs {:?}…{:?} ({} edits), expected 1..={last_seq}",
        seqs.first(),
        seqs.last(),
        seqs.len()
    );
    for (seq, edit) in &log.edits {
        let stored: Value = serde_json::to_value(edit)?;
        let sent = edit_for(*seq, initial);
        ensure!(
            stored == sent,
            "edit {seq} is stored as {stored}, was sent as {sent}"
        );
    }
    Ok(())
}

/// A session streams edits (a bounded window ahead of the acks); the server is killed mid-stream.
/// After the restart the session resumes at `last_seq ≥` the last ack, the log holds every
/// edit up to it exactly as sent, and the client resends the rest and goes on.
async fn session_edits_survive_sigkill(db: &TestDb) -> anyhow::Result<()> {
    in_folder("session", db, async |dir| {
        let blobs = dir.join("blobs");
        let store = db.store().await;
        let vehicle = token(&store, Role::Vehicle, Some("car-1"), "car 1").await?;
        let alice = token(&store, Role::Staff, None, "alice").await?;
        let scan = tokio::task::spawn_blocking(|| synthetic_scan_bytes(7)).await?;

        let mut server = ChildServer::start(&db.url, &blobs, dir, "session-1", &[]).await?;
        let (status, answer, _) = upload(&server.http, &server.base, &vehicle, "s", scan)
            .await
            .map_err(anyhow::Error::msg)?;
        ensure!(status == 201, "upload: {status} {answer}");
        let job_id = answer["jobs"][0]["job_id"]
            .as_str()
            .context("job_id")?
            .to_owned();
        server
            .wait_job(&job_id, &alice, Duration::from_secs(120), |j| {
                j["status"] == "ready"
            })
            .await?;
        let (status, claimed) = server
            .post_empty(&format!("/api/v1/jobs/{job_id}/claim"), &alice)
            .await?;
        ensure!(status == 200, "claim: {status} {claimed}");
        let (status, initial) = server
            .get_json(&format!("/api/v1/jobs/{job_id}/initial"), &alice)
            .await?;
        ensure!(status == 200, "initial: {status} {initial}");
        let initial = initial["camera_from_lidar"].clone();

        let socket = server.session(&job_id, &alice).await?;
        let (mut sink, mut stream) = socket.split();
        let state = next_json(&mut stream, Duration::from_secs(30))
            .await?
            .context("no state frame")?;
        ensure!(state["state"]["last_seq"] == 0, "{state}");
        let (ack_tx, ack_rx) = tokio::sync::watch::channel(0u64);
        let reader = tokio::spawn(async move {
            let mut acks = Vec::new();
            while let Some(frame) = next_json(&mut stream, Duration::from_secs(60)).await? {
                let ack = frame["ack"]
                    .as_u64()
                    .with_context(|| format!("an unexpected frame {frame}"))?;
                acks.push(ack);
                ack_tx.send_replace(ack);
            }
            anyhow::Ok(acks)
        });
        let sender = {
            let mut acked = ack_rx.clone();
            let initial = initial.clone();
            tokio::spawn(async move {
                let mut sent = 0;
                for seq in 1..=MAX_SEQ {
                    while seq > *acked.borrow_and_update() + WINDOW {
                        if acked.changed().await.is_err() {
                            return sent;
                        }
                    }
                    let frame = json!({"seq": seq, "edit": edit_for(seq, &initial)});
                    if send_json(&mut sink, &frame).await.is_err() {
                        return sent;
                    }
                    sent = seq;
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                sent
            })
        };
        let mut watching = ack_rx.clone();
        tokio::time::timeout(
            Duration::from_secs(60),
            watching.wait_for(|&n| n >= ACKS_BEFORE_KILL),
        )
        .await
        .context("too few acks within 60 s")??;
        server.kill()?;
        let acks = tokio::time::timeout(Duration::from_secs(30), reader)
            .await
            .context("the reader did not end after the kill")???;
        let sent = tokio::time::timeout(Duration::from_secs(30), sender)
            .await
            .context("the sender did not end after the kill")??;
        ensure!(
            acks == (1..=acks.len() as u64).collect::<Vec<_>>(),
            "acks out of order: {acks:?}"
        );
        let last_ack = acks.len() as u64;
        ensure!(
            last_ack >= ACKS_BEFORE_KILL && sent < MAX_SEQ && sent >= last_ack,
            "last ack {last_ack}, sent {sent}"
        );
        drop(server);

        let server = ChildServer::start(&db.url, &blobs, dir, "session-2", &[]).await?;
        let mut socket = server.session(&job_id, &alice).await?;
        let state = next_json(&mut socket, Duration::from_secs(30))
            .await?
            .context("no state frame after the restart")?;
        let last_seq = state["state"]["last_seq"].as_u64().context("last_seq")?;
        eprintln!("session: last ack {last_ack}, sent up to {sent}, durable {last_seq}");
        ensure!(
            last_seq >= last_ack,
            "edit {last_ack} was acknowledged but the session resumes at {last_seq}"
        );
        ensure!(
            last_seq <= sent,
            "last_seq {last_seq} > the last edit sent {sent}"
        );
        check_log(&store, &job_id, last_seq, &initial).await?;
        let (pose, anchors) = expected_state(last_seq, &initial);
        ensure!(
            state["state"]["camera_from_lidar"] == pose,
            "the state's pose is not edit {last_seq}'s: {state}"
        );
        let state_anchors: Vec<&str> = state["state"]["anchors"]
            .as_array()
            .context("anchors")?
            .iter()
            .filter_map(|a| a["id"].as_str())
            .collect();
        ensure!(state_anchors == anchors, "anchors {state_anchors:?}");

        // Resume: a resend of the last durable edit is acknowledged again; then the edits the
        // server never stored, and ten new ones, pipelined.
        let last = sent + 10;
        send_json(
            &mut socket,
            &json!({"seq": last_seq, "edit": edit_for(last_seq, &initial)}),
        )
        .await?;
        for seq in last_seq + 1..=last {
            send_json(
                &mut socket,
                &json!({"seq": seq, "edit": edit_for(seq, &initial)}),
            )
            .await?;
        }
        for expected in last_seq..=last {
            let frame = next_json(&mut socket, Duration::from_secs(30))
                .await?
                .context("the stream ended")?;
            ensure!(
                frame == json!({ "ack": expected }),
                "expected ack {expected}, got {frame}"
            );
        }
        let _ = socket.close(None).await;
        check_log(&store, &job_id, last, &initial).await?;
        let mut socket = server.session(&job_id, &alice).await?;
        let state = next_json(&mut socket, Duration::from_secs(30))
            .await?
            .context("no state frame")?;
        ensure!(state["state"]["last_seq"] == last, "{state}");
        ensure!(state["state"]["camera_from_lidar"] == expected_state(last, &initial).0);
        let _ = socket.close(None).await;
        Ok(())
    })
    .await
}

/// Work lease during the meshing test.
const WORK_LEASE_SECS: u64 = 2;
/// The worker's longest sleep between queue checks (`worker::POLL_FALLBACK`).
const POLL_FALLBACK_SECS: u64 = 5;
/// Room for a loaded machine: start-up, meshing a small scan in a debug build.
const MARGIN_SECS: u64 = 30;

/// The worker is killed while meshing (a 30 s fault delay keeps it there); the restarted server
/// (no delay) takes the item over once the lease expires, and the job becomes `ready`.
async fn meshing_resumes_after_worker_killed(db: &TestDb) -> anyhow::Result<()> {
    in_folder("meshing", db, async |dir| {
        let blobs = dir.join("blobs");
        let store = db.store().await;
        let vehicle = token(&store, Role::Vehicle, Some("car-1"), "car 1").await?;
        let staff = token(&store, Role::Staff, None, "staff").await?;
        let scan = tokio::task::spawn_blocking(|| synthetic_scan_bytes(11)).await?;
        let lease = WORK_LEASE_SECS.to_string();

        let mut server = ChildServer::start(
            &db.url,
            &blobs,
            dir,
            "meshing-1",
            &[
                ("XRCAL_FAULT_MESH_DELAY_SECS", "30"),
                ("XRCAL_WORK_LEASE_SECS", &lease),
            ],
        )
        .await?;
        let (status, answer, _) = upload(&server.http, &server.base, &vehicle, "m", scan)
            .await
            .map_err(anyhow::Error::msg)?;
        ensure!(status == 201, "upload: {status} {answer}");
        let job_id = answer["jobs"][0]["job_id"]
            .as_str()
            .context("job_id")?
            .to_owned();
        let scan_id = answer["scan_id"].as_str().context("scan_id")?.to_owned();
        server
            .wait_job(&job_id, &staff, Duration::from_secs(60), |j| {
                j["status"] == "meshing"
            })
            .await?;
        // Outlive a heartbeat or two, so the kill lands on a renewed lease.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let (_, job) = server
            .get_json(&format!("/api/v1/jobs/{job_id}"), &staff)
            .await?;
        ensure!(job["status"] == "meshing", "{job}");
        server.kill()?;
        drop(server);

        let pool = raw_pool(&db.url).await?;
        let row = sqlx::query("SELECT state, attempts FROM work WHERE subject = $1")
            .bind(&scan_id)
            .fetch_one(&pool)
            .await?;
        let (state, attempts): (String, i64) = (row.try_get("state")?, row.try_get("attempts")?);
        ensure!(
            (state.as_str(), attempts) == ("running", 1),
            "work item {state}, {attempts} attempts"
        );

        let server = ChildServer::start(
            &db.url,
            &blobs,
            dir,
            "meshing-2",
            &[("XRCAL_WORK_LEASE_SECS", &lease)],
        )
        .await?;
        let restarted = Instant::now();
        let bound = Duration::from_secs(WORK_LEASE_SECS + POLL_FALLBACK_SECS + MARGIN_SECS);
        let job = server
            .wait_job(&job_id, &staff, bound, |j| j["status"] == "ready")
            .await?;
        eprintln!(
            "meshing: ready {:.1} s after the restart",
            restarted.elapsed().as_secs_f64()
        );
        ensure!(
            job["mesh"]["vertices"].as_u64().unwrap_or(0) > 100
                && job["mesh"]["triangles"].as_u64().unwrap_or(0) > 100,
            "no mesh counts: {job}"
        );
        let history: Vec<&str> = job["history"]
            .as_array()
            .context("history")?
            .iter()
            .filter_map(|h| h["status"].as_str())
            .collect();
        ensure!(
            history == ["received", "meshing", "ready"],
            "history {history:?}"
        );
        let (status, _) = server
            .get_json(&format!("/api/v1/jobs/{job_id}/camera"), &staff)
            .await?;
        ensure!(status == 200, "camera: {status}");
        let mesh = server
            .http
            .get(format!("{}/api/v1/jobs/{job_id}/mesh", server.base))
            .bearer_auth(&staff)
            .send()
            .await?;
        ensure!(mesh.status() == 200, "mesh: {}", mesh.status());
        xrcal_shared::mesh::read_glb(&mesh.bytes().await?)
            .map_err(|e| anyhow::anyhow!("the mesh does not read: {e}"))?;
        // The worker completes its item just after the jobs turn ready: wait for that.
        let completed_by = Instant::now() + Duration::from_secs(MARGIN_SECS);
        loop {
            let row = sqlx::query("SELECT state, attempts FROM work WHERE subject = $1")
                .bind(&scan_id)
                .fetch_one(&pool)
                .await?;
            let (state, attempts): (String, i64) =
                (row.try_get("state")?, row.try_get("attempts")?);
            if state == "running" && Instant::now() < completed_by {
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
            ensure!(
                (state.as_str(), attempts) == ("done", 2),
                "work item {state}, {attempts} attempts"
            );
            break;
        }
        pool.close().await;
        Ok(())
    })
    .await
}
