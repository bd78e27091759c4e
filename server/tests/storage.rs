//! The storage layer against real databases: every test runs on SQLite (a file under the target
//! dir) and on PostgreSQL (a fresh database; see `common/db.rs`). Time is passed in, so nothing
//! here sleeps.
#![allow(clippy::unwrap_used)] // test code: a panic is the failure report

mod common;

use std::collections::HashSet;
use std::io::BufRead as _;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::db::TestDb;
use xrcal_server::storage::{
    AppendEdit, Backend, ClaimOutcome, Cursor, InsertScan, JobFilter, JobFrames, JobRecord, NewJob,
    NewScan, NewToken, Notification, Role, Store, StoreError, SubmitOutcome, Work, WorkFailure,
    WorkState, rfc3339_ms,
};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::pose::{PoseMatrix, RigidTransform};
use xrcal_shared::protocol::{
    Anchor, Edit, JobEvent, JobResult, JobStatus, MeshCounts, ResultMethod, SessionModel,
    Uncertainty, UploadResponse,
};

crate::backend_tests! {
    migrations_are_idempotent,
    first_connections_at_once_all_migrate,
    tokens_round_trip,
    upload_is_idempotent,
    concurrent_uploads_with_one_key_store_one_scan,
    jobs_have_views_history_and_pages,
    work_is_claimed_in_order_and_taken_over_after_lease_expiry,
    failed_work_retries_then_gives_up,
    concurrent_workers_never_share_an_item,
    claims_race_expire_renew_and_release,
    session_edits_are_ordered_checked_and_durable,
    acknowledged_edits_survive_sigkill,
    only_the_holder_submits,
    changes_are_notified,
}

/// 2025-01-01T00:00:00Z, a base for readable timestamps.
const T0: i64 = 1_735_689_600_000;
const LEASE_MS: i64 = 30_000;

fn new_scan(scan_id: &str, vehicle: &str, key: Option<&str>, cameras: &[&str], at: i64) -> NewScan {
    NewScan {
        scan_id: scan_id.to_owned(),
        vehicle_id: vehicle.to_owned(),
        idempotency_key: key.map(str::to_owned),
        blob_key: format!("scans/{scan_id}.mcap"),
        size_bytes: 1234,
        sha256_hex: "ab".repeat(32),
        lidar_frame: "lidar_top".to_owned(),
        points: 120_000,
        created_at_ms: at,
        jobs: cameras
            .iter()
            .map(|camera| NewJob {
                job_id: format!("{scan_id}-{camera}"),
                camera: (*camera).to_owned(),
                camera_model: test_camera(),
                initial_pose: PoseMatrix::from(RigidTransform::IDENTITY),
                frames: JobFrames {
                    lidar_frame: "lidar_top".to_owned(),
                    camera_frame: (*camera).to_owned(),
                    ..JobFrames::default()
                },
            })
            .collect(),
        mesh_max_attempts: 5,
    }
}

fn mesh(scan_id: &str) -> Work {
    Work::MeshScan {
        scan_id: scan_id.to_owned(),
    }
}

fn refinement(refine_id: &str) -> Work {
    Work::Refine {
        refine_id: refine_id.to_owned(),
    }
}

fn test_camera() -> CameraModel {
    CameraModel::pinhole(1280, 720, 900.0, 900.0, 640.0, 360.0)
}

fn created(outcome: InsertScan) -> UploadResponse {
    match outcome {
        InsertScan::Created(response) => response,
        other => panic!("expected Created, got {other:?}"),
    }
}

fn statuses(job: &JobRecord) -> Vec<JobStatus> {
    job.history.iter().map(|c| c.status).collect()
}

/// A scan with one job, meshed and ready; returns the job id.
async fn ready_job(store: &Store, scan_id: &str) -> anyhow::Result<String> {
    created(
        store
            .insert_scan(&new_scan(scan_id, "car-1", None, &["cam_front"], T0))
            .await?,
    );
    store
        .finish_meshing(
            scan_id,
            MeshCounts {
                vertices: 10,
                triangles: 12,
            },
            &[],
            T0 + 1,
        )
        .await?;
    Ok(format!("{scan_id}-cam_front"))
}

fn result_pose() -> JobResult {
    JobResult {
        camera_from_lidar: PoseMatrix::from(RigidTransform::IDENTITY),
        uncertainty: Some(Uncertainty {
            rotation_deg: 0.05,
            translation_m: 0.01,
        }),
        covariance: None,
        method: ResultMethod::ManualRefined,
        refinement: None,
        anchors: Vec::new(),
        submitted_by: None,
        delivered_at: "ignored".to_owned(),
    }
}

async fn migrations_are_idempotent(db: &TestDb) -> anyhow::Result<()> {
    let first = db.store().await;
    assert_eq!(first.backend(), db.backend);
    assert!(first.ping().await);
    created(
        first
            .insert_scan(&new_scan("s1", "car-1", Some("k"), &["cam"], T0))
            .await?,
    );
    first.close().await;
    assert!(!first.ping().await, "a closed store is not ready");
    // Connecting again applies nothing new and keeps the data.
    let second = db.store().await;
    let third = db.store().await;
    assert_eq!(second.count_scans().await?, 1);
    assert_eq!(third.count_scans().await?, 1);
    if let Some(path) = db.sqlite_path() {
        // Bytes 18 and 19 of the header are the file format versions: 2 means WAL.
        let header = std::fs::read(&path)?;
        assert_eq!(header[18..20], [2, 2], "SQLite runs in WAL mode");
    }
    Ok(())
}

/// Several processes starting on a fresh database at once (`serve` beside `admin create-token`)
/// all find it migrated; none fails with "table … already exists".
async fn first_connections_at_once_all_migrate(db: &TestDb) -> anyhow::Result<()> {
    let connecting: Vec<_> = (0..6)
        .map(|_| {
            let url = db.url.clone();
            tokio::spawn(async move { Store::connect(&url).await })
        })
        .collect();
    for (k, task) in connecting.into_iter().enumerate() {
        let store = task
            .await?
            .map_err(|e| anyhow::anyhow!("connection {k} failed: {e:#}"))?;
        assert!(store.ping().await);
        store.close().await;
    }
    Ok(())
}

async fn tokens_round_trip(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    let token = NewToken {
        token_id: "tok_1".to_owned(),
        token_hash: "hash-1".to_owned(),
        role: Role::Vehicle,
        vehicle_id: Some("car-1".to_owned()),
        name: Some("car one".to_owned()),
        created_at_ms: T0,
        expires_at_ms: Some(T0 + 60_000),
    };
    store.create_token(&token).await?;
    let found = store.find_token("hash-1").await?.unwrap();
    assert_eq!(found.token_id, "tok_1");
    assert_eq!(found.role, Role::Vehicle);
    assert_eq!(found.vehicle_id.as_deref(), Some("car-1"));
    assert_eq!(found.name.as_deref(), Some("car one"));
    assert_eq!(
        (
            found.created_at_ms,
            found.expires_at_ms,
            found.revoked_at_ms
        ),
        (T0, Some(T0 + 60_000), None)
    );
    assert_eq!(store.find_token("hash-2").await?, None);
    let same_hash = NewToken {
        token_id: "tok_2".to_owned(),
        ..token.clone()
    };
    assert!(store.create_token(&same_hash).await.is_err());

    // A second token for the same vehicle (a rotation), then the first one revoked, once.
    store
        .create_token(&NewToken {
            token_id: "tok_3".to_owned(),
            token_hash: "hash-3".to_owned(),
            expires_at_ms: None,
            created_at_ms: T0 + 1,
            ..token
        })
        .await?;
    assert!(store.revoke_token("tok_1", T0 + 5).await?);
    assert!(!store.revoke_token("tok_1", T0 + 6).await?, "revoked once");
    assert!(!store.revoke_token("tok_nope", T0 + 6).await?);
    let listed = store.list_tokens().await?;
    let ids: Vec<_> = listed.iter().map(|t| t.token_id.as_str()).collect();
    assert_eq!(ids, ["tok_1", "tok_3"], "oldest first");
    assert_eq!(
        listed[0].revoked_at_ms,
        Some(T0 + 5),
        "the first revocation's time"
    );
    assert_eq!(store.get_token("tok_3").await?.unwrap().revoked_at_ms, None);
    Ok(())
}

async fn upload_is_idempotent(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    let first = created(
        store
            .insert_scan(&new_scan(
                "s1",
                "car-1",
                Some("key-1"),
                &["cam_a", "cam_b"],
                T0,
            ))
            .await?,
    );
    assert_eq!(first.scan_id, "s1");
    assert_eq!(first.jobs.len(), 2);
    assert!(first.jobs.iter().all(|j| j.status == JobStatus::Received));

    // The same key again, with a new body: the first answer, nothing stored.
    let again = store
        .insert_scan(&new_scan("s2", "car-1", Some("key-1"), &["cam_c"], T0 + 5))
        .await?;
    assert_eq!(
        again,
        InsertScan::Existing {
            response: first.clone(),
            blob_key: "scans/s1.mcap".to_owned(),
        }
    );
    assert_eq!(store.count_scans().await?, 1);
    assert_eq!(store.get_scan("s2").await?, None);
    assert_eq!(store.get_job("s2-cam_c").await?, None);
    assert_eq!(store.queue_depth().await?, 1, "one meshing item");
    assert_eq!(store.find_upload("car-1", "key-1").await?, Some(first));
    assert_eq!(store.find_upload("car-1", "key-2").await?, None);

    // Keys are per vehicle; no key never collides.
    created(
        store
            .insert_scan(&new_scan("s3", "car-2", Some("key-1"), &["cam"], T0))
            .await?,
    );
    created(
        store
            .insert_scan(&new_scan("s4", "car-1", None, &["cam"], T0))
            .await?,
    );
    created(
        store
            .insert_scan(&new_scan("s5", "car-1", None, &["cam"], T0))
            .await?,
    );
    assert_eq!(store.count_scans().await?, 4);
    assert_eq!(store.queue_depth().await?, 4);

    let scan = store.get_scan("s1").await?.unwrap();
    assert_eq!(scan.vehicle_id, "car-1");
    assert_eq!(scan.blob_key, "scans/s1.mcap");
    assert_eq!(scan.size_bytes, 1234);
    assert_eq!(scan.points, 120_000);
    assert_eq!(scan.idempotency_key.as_deref(), Some("key-1"));
    assert_eq!(scan.created_at_ms, T0);

    let job = store.get_job("s1-cam_a").await?.unwrap();
    assert_eq!(job.status, JobStatus::Received);
    assert_eq!(job.scan_id, "s1");
    assert_eq!(job.camera_model, test_camera());
    assert_eq!(job.initial_pose, PoseMatrix::from(RigidTransform::IDENTITY));
    assert_eq!(job.frames.lidar_frame, "lidar_top");
    assert_eq!(job.frames.camera_frame, "cam_a");
    assert_eq!(job.mesh, None);
    assert_eq!(statuses(&job), [JobStatus::Received]);
    let view = job.view();
    assert_eq!(view.created_at, "2025-01-01T00:00:00.000Z");
    assert_eq!(view.history[0].at, "2025-01-01T00:00:00.000Z");
    Ok(())
}

async fn concurrent_uploads_with_one_key_store_one_scan(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    let tasks: Vec<_> = (0..20)
        .map(|i| {
            let store = store.clone();
            tokio::spawn(async move {
                store
                    .insert_scan(&new_scan(
                        &format!("s{i}"),
                        "car-1",
                        Some("same"),
                        &["cam"],
                        T0,
                    ))
                    .await
            })
        })
        .collect();
    let mut winners = Vec::new();
    let mut answers = Vec::new();
    for task in futures::future::join_all(tasks).await {
        match task?? {
            InsertScan::Created(response) => winners.push(response),
            InsertScan::Existing { response, .. } => answers.push(response),
        }
    }
    assert_eq!(winners.len(), 1, "exactly one upload is stored");
    assert_eq!(answers.len(), 19);
    assert!(
        answers.iter().all(|a| *a == winners[0]),
        "all see the winner"
    );
    assert_eq!(store.count_scans().await?, 1);
    assert_eq!(store.queue_depth().await?, 1, "one work item");
    Ok(())
}

async fn jobs_have_views_history_and_pages(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    // Ten jobs: five scans with two cameras each (same created_at: ordered by job id).
    for i in 0..5 {
        let vehicle = if i % 2 == 0 { "car-a" } else { "car-b" };
        let scan = new_scan(&format!("s{i}"), vehicle, None, &["cam1", "cam2"], T0 + i);
        created(store.insert_scan(&scan).await?);
    }
    let mut expected: Vec<(i64, String)> = (0..5)
        .flat_map(|i| {
            [
                (T0 + i, format!("s{i}-cam1")),
                (T0 + i, format!("s{i}-cam2")),
            ]
        })
        .collect();
    expected.sort_by(|a, b| b.cmp(a));
    let expected: Vec<String> = expected.into_iter().map(|(_, id)| id).collect();

    // Three pages of 4, 4, 2; a newer job arriving meanwhile does not disturb them.
    let mut seen = Vec::new();
    let mut filter = JobFilter {
        limit: 4,
        ..JobFilter::default()
    };
    let mut pages = 0;
    loop {
        let page = store.list_jobs(&filter).await?;
        pages += 1;
        seen.extend(page.jobs.iter().map(|j| j.job_id.clone()));
        if pages == 1 {
            created(
                store
                    .insert_scan(&new_scan("s9", "car-a", None, &["cam1"], T0 + 100))
                    .await?,
            );
        }
        match page.next_cursor {
            Some(cursor) => filter.cursor = Some(cursor),
            None => break,
        }
    }
    assert_eq!(pages, 3);
    assert_eq!(seen, expected, "newest first, no duplicates, no gaps");

    let first = store
        .list_jobs(&JobFilter {
            limit: 0,
            ..JobFilter::default()
        })
        .await?;
    assert_eq!(first.jobs.len(), 1, "limit is clamped to at least 1");
    assert_eq!(first.jobs[0].job_id, "s9-cam1");
    let all = store
        .list_jobs(&JobFilter {
            limit: 1000,
            ..JobFilter::default()
        })
        .await?;
    assert_eq!(all.jobs.len(), 11);
    assert_eq!(all.next_cursor, None);

    // Filters.
    let car_b = store
        .list_jobs(&JobFilter {
            vehicle_id: Some("car-b".to_owned()),
            limit: 100,
            ..JobFilter::default()
        })
        .await?;
    let car_b_ids: Vec<&str> = car_b.jobs.iter().map(|j| j.job_id.as_str()).collect();
    assert_eq!(car_b_ids, ["s3-cam2", "s3-cam1", "s1-cam2", "s1-cam1"]);

    // Transitions with history.
    let moved = store
        .set_scan_jobs_status(
            "s1",
            &[JobStatus::Received],
            JobStatus::Meshing,
            None,
            T0 + 200,
        )
        .await?;
    assert_eq!(moved, 2);
    let moved_again = store
        .set_scan_jobs_status(
            "s1",
            &[JobStatus::Received],
            JobStatus::Meshing,
            None,
            T0 + 201,
        )
        .await?;
    assert_eq!(moved_again, 0, "only jobs in a `from` status move");
    store
        .finish_meshing(
            "s1",
            MeshCounts {
                vertices: 1000,
                triangles: 1900,
            },
            &[("s1-cam1".to_owned(), "images/s1-cam1.png".to_owned())],
            T0 + 300,
        )
        .await?;
    let failed = store
        .fail_scan_jobs("s2", "no camera image", T0 + 400)
        .await?;
    assert_eq!(failed, 2);
    // A late meshing result does not revive failed jobs.
    store
        .finish_meshing(
            "s2",
            MeshCounts {
                vertices: 1,
                triangles: 1,
            },
            &[],
            T0 + 500,
        )
        .await?;

    let meshed = store.get_job("s1-cam1").await?.unwrap();
    assert_eq!(meshed.status, JobStatus::Ready);
    assert_eq!(
        meshed.mesh,
        Some(MeshCounts {
            vertices: 1000,
            triangles: 1900
        })
    );
    assert_eq!(meshed.image_blob_key.as_deref(), Some("images/s1-cam1.png"));
    assert_eq!(meshed.updated_at_ms, T0 + 300);
    assert_eq!(
        statuses(&meshed),
        [JobStatus::Received, JobStatus::Meshing, JobStatus::Ready]
    );
    let view = meshed.view();
    assert_eq!(view.updated_at, "2025-01-01T00:00:00.300Z");
    assert_eq!(view.history[1].at, "2025-01-01T00:00:00.200Z");
    assert_eq!(view.mesh, meshed.mesh);
    let other_camera = store.get_job("s1-cam2").await?.unwrap();
    assert_eq!(other_camera.image_blob_key, None);
    assert_eq!(other_camera.status, JobStatus::Ready);

    let failed_job = store.get_job("s2-cam1").await?.unwrap();
    assert_eq!(failed_job.status, JobStatus::Failed);
    assert_eq!(failed_job.error.as_deref(), Some("no camera image"));
    assert_eq!(failed_job.mesh, None);
    let last = failed_job.history.last().unwrap();
    assert_eq!(last.status, JobStatus::Failed);
    assert_eq!(last.detail.as_deref(), Some("no camera image"));

    let ready = store
        .list_jobs(&JobFilter {
            status: Some(JobStatus::Ready),
            limit: 1,
            ..JobFilter::default()
        })
        .await?;
    assert_eq!(ready.jobs[0].job_id, "s1-cam2");
    let ready_page_2 = store
        .list_jobs(&JobFilter {
            status: Some(JobStatus::Ready),
            limit: 1,
            cursor: ready.next_cursor.clone(),
            ..JobFilter::default()
        })
        .await?;
    assert_eq!(ready_page_2.jobs[0].job_id, "s1-cam1");
    assert_eq!(
        ready_page_2.jobs[0].history.len(),
        3,
        "listed jobs carry their history"
    );
    assert_eq!(ready_page_2.next_cursor, None);
    let failed_on_a = store
        .list_jobs(&JobFilter {
            status: Some(JobStatus::Failed),
            vehicle_id: Some("car-a".to_owned()),
            limit: 10,
            cursor: None,
        })
        .await?;
    assert_eq!(failed_on_a.jobs.len(), 2);
    let failed_on_b = store
        .list_jobs(&JobFilter {
            status: Some(JobStatus::Failed),
            vehicle_id: Some("car-b".to_owned()),
            limit: 10,
            cursor: None,
        })
        .await?;
    assert!(failed_on_b.jobs.is_empty());

    let counts = store.count_jobs_by_status().await?;
    assert_eq!(counts.len(), JobStatus::ALL.len());
    let count = |s| counts.iter().find(|(status, _)| *status == s).unwrap().1;
    assert_eq!(count(JobStatus::Received), 7);
    assert_eq!(count(JobStatus::Ready), 2);
    assert_eq!(count(JobStatus::Failed), 2);
    assert_eq!(count(JobStatus::Delivered), 0);

    // Cursors.
    for bad in ["", "not base64!", "bm9jb2xvbg", "MTIzOg"] {
        let result = store
            .list_jobs(&JobFilter {
                cursor: Some(bad.to_owned()),
                limit: 10,
                ..JobFilter::default()
            })
            .await;
        assert!(
            matches!(result, Err(StoreError::BadCursor)),
            "cursor {bad:?} is refused"
        );
    }
    let cursor = Cursor {
        created_at_ms: T0,
        job_id: "a:b".to_owned(),
    };
    assert_eq!(Cursor::parse(&cursor.encode()), Some(cursor));
    Ok(())
}

async fn work_is_claimed_in_order_and_taken_over_after_lease_expiry(
    db: &TestDb,
) -> anyhow::Result<()> {
    let store = db.store().await;
    assert_eq!(store.claim_work("w1", T0, 100).await?, None);
    assert_eq!(store.next_work_due(T0).await?, None);
    let a = store.enqueue_work(&mesh("a"), 0, 5, T0).await?;
    let b = store.enqueue_work(&refinement("b"), 5, 5, T0).await?;
    let c = store.enqueue_work(&mesh("c"), 0, 5, T0).await?;
    assert_eq!(store.queue_depth().await?, 3);
    assert_eq!(store.next_work_due(T0 + 7).await?, Some(T0 + 7), "due now");

    // Priority first, then age.
    let first = store.claim_work("w1", T0, 100).await?.unwrap();
    assert_eq!((first.id, first.work), (b, Ok(refinement("b"))));
    assert_eq!((first.attempts, first.max_attempts), (1, 5));
    assert!(store.complete_work(b, "w1").await?);
    assert!(!store.complete_work(b, "w1").await?, "done only once");
    let second = store.claim_work("w1", T0, 100).await?.unwrap();
    assert_eq!((second.id, second.work), (a, Ok(mesh("a"))));
    let third = store.claim_work("w2", T0 + 10, 100).await?.unwrap();
    assert_eq!(third.id, c);
    assert_eq!(store.claim_work("w2", T0 + 20, 100).await?, None);
    assert_eq!(store.queue_depth().await?, 2);

    // w1 keeps `a` alive; `c` (w2's) lapses first.
    assert!(store.heartbeat_work(a, "w1", T0 + 50, 100).await?);
    assert_eq!(store.next_work_due(T0 + 60).await?, Some(T0 + 110));
    assert!(
        !store.heartbeat_work(a, "w2", T0 + 50, 100).await?,
        "not w2's lease"
    );

    // w1 dies; after its lease expires w2 takes `a` over.
    assert_eq!(
        store.claim_work("w2", T0 + 149, 100).await?.map(|w| w.id),
        Some(c)
    );
    assert_eq!(
        store.claim_work("w2", T0 + 149, 100).await?,
        None,
        "a's lease runs to 150"
    );
    let taken = store.claim_work("w2", T0 + 150, 100).await?.unwrap();
    assert_eq!((taken.id, taken.attempts), (a, 2));
    assert!(!taken.is_exhausted());
    assert!(
        !store.heartbeat_work(a, "w1", T0 + 151, 100).await?,
        "w1 lost it"
    );
    assert!(!store.complete_work(a, "w1").await?);
    assert_eq!(
        store.fail_work(a, "w1", "late", Some(T0 + 500)).await?,
        WorkFailure::LeaseLost
    );
    assert!(store.complete_work(a, "w2").await?);
    assert!(store.complete_work(c, "w2").await?);
    assert_eq!(store.queue_depth().await?, 0);
    assert_eq!(store.next_work_due(T0 + 200).await?, None);
    let by_state = store.count_work_by_state().await?;
    assert!(by_state.contains(&(WorkState::Done, 3)));
    assert!(by_state.contains(&(WorkState::Queued, 0)));
    Ok(())
}

async fn failed_work_retries_then_gives_up(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    let id = store.enqueue_work(&mesh("s1"), 0, 3, T0).await?;
    let mut now = T0;
    for attempt in 1..=3 {
        let item = store.claim_work("w1", now, 1000).await?.unwrap();
        assert_eq!((item.id, item.attempts), (id, attempt));
        // Exponential backoff, as a worker would choose it.
        let retry_at = now + 100 * (1 << attempt);
        let outcome = store
            .fail_work(id, "w1", &format!("boom {attempt}"), Some(retry_at))
            .await?;
        if attempt < 3 {
            assert_eq!(outcome, WorkFailure::Retrying);
            assert_eq!(
                store.claim_work("w1", retry_at - 1, 1000).await?,
                None,
                "not before"
            );
            assert_eq!(store.next_work_due(now).await?, Some(retry_at));
            now = retry_at;
        } else {
            assert_eq!(outcome, WorkFailure::GaveUp, "attempts used up");
        }
    }
    assert_eq!(store.claim_work("w1", now + 1_000_000, 1000).await?, None);
    assert_eq!(store.queue_depth().await?, 0);

    // No retry asked: given up at once.
    let once = store.enqueue_work(&mesh("s2"), 0, 3, T0).await?;
    store.claim_work("w1", now, 1000).await?.unwrap();
    assert_eq!(
        store.fail_work(once, "w1", "bad scan", None).await?,
        WorkFailure::GaveUp
    );

    // A worker that dies on every attempt: past max_attempts the item says so.
    let poison = store.enqueue_work(&mesh("s3"), 0, 1, T0).await?;
    let item = store.claim_work("w1", now, 10).await?.unwrap();
    assert!(!item.is_exhausted());
    let again = store.claim_work("w2", now + 10, 10).await?.unwrap();
    assert_eq!((again.id, again.attempts), (poison, 2));
    assert!(again.is_exhausted());
    assert_eq!(
        store
            .fail_work(poison, "w2", "died twice", Some(now + 100))
            .await?,
        WorkFailure::GaveUp
    );
    let by_state = store.count_work_by_state().await?;
    assert!(by_state.contains(&(WorkState::Failed, 3)));
    Ok(())
}

async fn concurrent_workers_never_share_an_item(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    const ITEMS: usize = 40;
    for i in 0..ITEMS {
        store
            .enqueue_work(&mesh(&format!("s{i}")), (i % 3) as i32, 5, T0)
            .await?;
    }
    let workers: Vec<_> = (0..4)
        .map(|w| {
            let store = store.clone();
            tokio::spawn(async move {
                let worker_id = format!("w{w}");
                let mut mine = Vec::new();
                while let Some(item) = store.claim_work(&worker_id, T0, 60_000).await? {
                    assert!(store.complete_work(item.id, &worker_id).await?);
                    mine.push(item.id);
                }
                anyhow::Ok(mine)
            })
        })
        .collect();
    let mut all = Vec::new();
    for worker in futures::future::join_all(workers).await {
        all.extend(worker??);
    }
    let unique: HashSet<i64> = all.iter().copied().collect();
    assert_eq!(all.len(), ITEMS, "every item claimed exactly once");
    assert_eq!(unique.len(), ITEMS);
    assert_eq!(store.queue_depth().await?, 0);
    Ok(())
}

async fn claims_race_expire_renew_and_release(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    let job = ready_job(&store, "s1").await?;
    let t = T0 + 1000;

    // Two staff claim at once, several times: exactly one wins each time.
    for round in 0..5 {
        let racers: Vec<_> = ["alice", "bob"]
            .into_iter()
            .map(|name| {
                let (store, job) = (store.clone(), job.clone());
                tokio::spawn(async move {
                    let outcome = store
                        .claim_job(&job, &format!("tok_{name}"), name, t, LEASE_MS)
                        .await?;
                    anyhow::Ok((name, outcome))
                })
            })
            .collect();
        let mut winners = Vec::new();
        let mut losers = Vec::new();
        for racer in futures::future::join_all(racers).await {
            match racer?? {
                (name, ClaimOutcome::Claimed(record)) => {
                    assert_eq!(record.claimed_by_name.as_deref(), Some(name));
                    winners.push(name);
                }
                (
                    _,
                    ClaimOutcome::HeldByOther {
                        holder,
                        expires_at_ms,
                    },
                ) => {
                    assert_eq!(expires_at_ms, t + LEASE_MS);
                    losers.push(holder);
                }
                (_, other) => panic!("unexpected {other:?}"),
            }
        }
        assert_eq!(winners.len(), 1, "round {round}: one winner");
        assert_eq!(losers, winners, "the loser is told who holds it");
        let winner = winners[0];
        assert!(store.release_job(&job, &format!("tok_{winner}"), t).await?);
    }

    // Alice claims; the claim is hers until it expires.
    let ClaimOutcome::Claimed(record) = store
        .claim_job(&job, "tok_alice", "alice", t, LEASE_MS)
        .await?
    else {
        panic!("ready job not claimable");
    };
    assert_eq!(record.status, JobStatus::Claimed);
    assert_eq!(record.claim_expires_at_ms, Some(t + LEASE_MS));
    assert_eq!(record.claim_holder(t), Some("tok_alice"));
    assert_eq!(
        record.claim_holder(t + LEASE_MS),
        None,
        "expired claims are not held"
    );
    let history_len = record.history.len();
    assert!(
        store
            .renew_claim(&job, "tok_alice", t + 10_000, LEASE_MS)
            .await?
    );
    assert!(
        !store
            .renew_claim(&job, "tok_bob", t + 10_000, LEASE_MS)
            .await?
    );
    // Claiming again renews, without a new history entry.
    let ClaimOutcome::Claimed(renewed) = store
        .claim_job(&job, "tok_alice", "alice", t + 20_000, LEASE_MS)
        .await?
    else {
        panic!("the holder can claim again");
    };
    assert_eq!(renewed.claim_expires_at_ms, Some(t + 20_000 + LEASE_MS));
    assert_eq!(renewed.history.len(), history_len);
    let expires = t + 20_000 + LEASE_MS;
    assert_eq!(
        store
            .claim_job(&job, "tok_bob", "bob", expires - 1, LEASE_MS)
            .await?,
        ClaimOutcome::HeldByOther {
            holder: "alice".to_owned(),
            expires_at_ms: expires
        }
    );
    // Alice walks away; once her claim expired Bob takes over.
    assert!(
        !store
            .renew_claim(&job, "tok_alice", expires, LEASE_MS)
            .await?,
        "expired"
    );
    let ClaimOutcome::Claimed(taken) = store
        .claim_job(&job, "tok_bob", "bob", expires, LEASE_MS)
        .await?
    else {
        panic!("an expired claim can be taken over");
    };
    assert_eq!(taken.claimed_by.as_deref(), Some("tok_bob"));
    let takeover = taken.history.last().unwrap();
    assert_eq!(takeover.status, JobStatus::Claimed);
    assert_eq!(
        takeover.detail.as_deref(),
        Some("bob (took over from alice)")
    );
    assert!(
        !store
            .renew_claim(&job, "tok_alice", expires + 1, LEASE_MS)
            .await?
    );
    assert!(
        !store.release_job(&job, "tok_alice", expires + 1).await?,
        "not hers now"
    );
    assert!(store.release_job(&job, "tok_bob", expires + 2).await?);
    assert!(
        !store.release_job(&job, "tok_bob", expires + 3).await?,
        "released once"
    );
    let released = store.get_job(&job).await?.unwrap();
    assert_eq!(released.status, JobStatus::Ready);
    assert_eq!(released.claimed_by, None);
    assert_eq!(released.claim_expires_at_ms, None);
    let release = released.history.last().unwrap();
    assert_eq!(
        (release.event, release.status, release.detail.as_deref()),
        (JobEvent::Released, JobStatus::Ready, Some("bob")),
        "the release, by whom"
    );

    // Only ready (or claimed) jobs can be claimed.
    created(
        store
            .insert_scan(&new_scan("s2", "car-1", None, &["cam"], T0))
            .await?,
    );
    assert_eq!(
        store
            .claim_job("s2-cam", "tok_bob", "bob", t, LEASE_MS)
            .await?,
        ClaimOutcome::NotClaimable(JobStatus::Received)
    );
    assert_eq!(
        store
            .claim_job("nope", "tok_bob", "bob", t, LEASE_MS)
            .await?,
        ClaimOutcome::NotFound
    );
    Ok(())
}

async fn session_edits_are_ordered_checked_and_durable(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    let job = ready_job(&store, "s1").await?;
    let t = T0 + 1000;
    store
        .claim_job(&job, "tok_alice", "alice", t, LEASE_MS)
        .await?;

    // Real edits.
    let edits = [
        Edit::SetPose {
            camera_from_lidar: PoseMatrix::from(RigidTransform::IDENTITY),
        },
        Edit::AddAnchor(Anchor {
            id: "a1".to_owned(),
            point_in_lidar: [4.0, 0.5, -1.0],
            pixel: [640.0, 360.0],
        }),
        Edit::Undo {},
    ];
    let mut model = SessionModel::new(PoseMatrix::from(RigidTransform::IDENTITY));
    assert_eq!(store.load_session(&job).await?.edits, []);
    for (i, edit) in edits.iter().enumerate() {
        let seq = i as u64 + 1;
        model.apply(seq, edit).unwrap();
        assert_eq!(
            store
                .append_edit(&job, "tok_alice", seq, edit, t + seq as i64)
                .await?,
            AppendEdit::Appended
        );
    }
    let after_three = model.snapshot();
    let redo = Edit::Redo {};
    assert_eq!(
        store
            .append_edit(&job, "tok_alice", 2, &edits[1], t + 10)
            .await?,
        AppendEdit::Duplicate,
        "a resend of the stored edit"
    );
    assert_eq!(
        store
            .append_edit(&job, "tok_alice", 2, &Edit::Undo {}, t + 10)
            .await?,
        AppendEdit::Conflict { last_seq: 3 },
        "another edit under a stored seq (a second device)"
    );
    assert!(store.is_stored_edit(&job, 2, &edits[1]).await?);
    assert!(!store.is_stored_edit(&job, 2, &Edit::Undo {}).await?);
    assert!(!store.is_stored_edit(&job, 9, &edits[1]).await?);
    assert_eq!(
        store
            .append_edit(&job, "tok_alice", 5, &redo, t + 10)
            .await?,
        AppendEdit::Gap { expected: 4 }
    );
    assert_eq!(
        store.append_edit(&job, "tok_bob", 4, &redo, t + 10).await?,
        AppendEdit::NotHolder
    );
    assert_eq!(
        store
            .append_edit("nope", "tok_alice", 1, &redo, t + 10)
            .await?,
        AppendEdit::NotHolder
    );
    assert_eq!(
        store
            .append_edit(&job, "tok_alice", 4, &redo, t + LEASE_MS)
            .await?,
        AppendEdit::NotHolder,
        "an expired claim may not edit"
    );

    // The same edit sent twice at once (a resend racing the original): stored once.
    let racers: Vec<_> = (0..2)
        .map(|_| {
            let (store, job) = (store.clone(), job.clone());
            tokio::spawn(async move {
                store
                    .append_edit(&job, "tok_alice", 4, &Edit::Redo {}, t + 20)
                    .await
            })
        })
        .collect();
    let mut outcomes: Vec<AppendEdit> = Vec::new();
    for racer in futures::future::join_all(racers).await {
        outcomes.push(racer??);
    }
    outcomes.sort_by_key(|o| format!("{o:?}"));
    assert_eq!(outcomes, [AppendEdit::Appended, AppendEdit::Duplicate]);

    // Durable: a new Store (as after a restart) sees every acknowledged edit.
    drop(store);
    let store = db.store().await;
    let log = store.load_session(&job).await?;
    let seqs: Vec<u64> = log.edits.iter().map(|(seq, _)| *seq).collect();
    assert_eq!(seqs, [1, 2, 3, 4]);
    assert_eq!(log.edits[0].1, edits[0]);
    assert_eq!(log.edits[2].1, edits[2]);
    assert_eq!(log.edits[3].1, Edit::Redo {});
    assert_eq!(
        store
            .append_edit(&job, "tok_alice", 6, &redo, t + 30)
            .await?,
        AppendEdit::Gap { expected: 5 },
        "the session's last seq is the log's"
    );
    // The server rebuilds the state by replaying the log.
    let mut replayed = SessionModel::new(PoseMatrix::from(RigidTransform::IDENTITY));
    for (seq, edit) in &log.edits[..3] {
        replayed.apply(*seq, edit).unwrap();
    }
    assert_eq!(replayed.snapshot(), after_three);
    Ok(())
}

/// Edits acknowledged by a process that is then killed with SIGKILL (no shutdown, no flush)
/// are all there for the next process.
async fn acknowledged_edits_survive_sigkill(db: &TestDb) -> anyhow::Result<()> {
    const MIN_ACKS: u64 = 30;
    let store = db.store().await;
    let job = ready_job(&store, "s1").await?;
    store
        .claim_job(&job, "tok_alice", "alice", T0, 3_600_000)
        .await?;
    store.close().await;

    let mut child = Command::new(std::env::current_exe()?)
        .args(["--exact", "sigkill_child", "--ignored", "--nocapture"])
        .env(CHILD_DB_ENV, &db.url)
        .env(CHILD_JOB_ENV, &job)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let stdout = child.stdout.take().unwrap();
    let reader = tokio::task::spawn_blocking(move || {
        let mut lines = std::io::BufReader::new(stdout).lines();
        let mut last_ack = 0;
        for line in lines.by_ref() {
            if let Some(seq) = line?.strip_prefix("ack ") {
                last_ack = seq.parse::<u64>()?;
                if last_ack >= MIN_ACKS {
                    break;
                }
            }
        }
        // The pipe stays open until after the kill, so the child never sees a broken pipe.
        anyhow::Ok((last_ack, lines))
    });
    let read = tokio::time::timeout(Duration::from_secs(60), reader).await;
    // SIGKILL, whatever the child is doing (most likely in the middle of another append).
    child.kill()?;
    child.wait()?;
    let (last_ack, pipe) =
        read.map_err(|_| anyhow::anyhow!("the child acknowledged nothing in 60 s"))???;
    drop(pipe);
    assert!(
        last_ack >= MIN_ACKS,
        "the child stopped after {last_ack} edits"
    );

    let store = db.store().await;
    let log = store.load_session(&job).await?;
    let seqs: Vec<u64> = log.edits.iter().map(|(seq, _)| *seq).collect();
    eprintln!(
        "{}: {last_ack} edits acknowledged before the kill, {} stored",
        db.backend,
        seqs.len()
    );
    assert!(
        seqs.len() as u64 >= last_ack,
        "{} edits stored, {last_ack} acknowledged",
        seqs.len()
    );
    assert_eq!(
        seqs,
        (1..=seqs.len() as u64).collect::<Vec<_>>(),
        "no holes"
    );
    // The session's last seq is the log's: the next edit must be the one after it.
    let next = seqs.len() as u64 + 2;
    assert_eq!(
        store
            .append_edit(&job, "tok_alice", next, &Edit::Undo {}, T0 + 2)
            .await?,
        AppendEdit::Gap { expected: next - 1 }
    );
    Ok(())
}

const CHILD_DB_ENV: &str = "XRCAL_TEST_SIGKILL_CHILD_DB";
const CHILD_JOB_ENV: &str = "XRCAL_TEST_SIGKILL_CHILD_JOB";

/// The child half of `acknowledged_edits_survive_sigkill`: appends edits and prints each
/// acknowledged seq until it is killed. Does nothing when run any other way.
#[tokio::test]
#[ignore = "started by acknowledged_edits_survive_sigkill"]
async fn sigkill_child() {
    let (Ok(url), Ok(job)) = (std::env::var(CHILD_DB_ENV), std::env::var(CHILD_JOB_ENV)) else {
        return;
    };
    let store = Store::connect(&url).await.unwrap();
    for seq in 1..=100_000_u64 {
        let edit = Edit::RemoveAnchor {
            id: format!("a{seq}"),
        };
        let outcome = store
            .append_edit(&job, "tok_alice", seq, &edit, T0 + 1)
            .await
            .unwrap();
        assert_eq!(outcome, AppendEdit::Appended);
        // Rust's stdout is line-buffered: the parent sees each line as it is printed.
        println!("ack {seq}");
    }
}

async fn only_the_holder_submits(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    let job = ready_job(&store, "s1").await?;
    let t = T0 + 1000;
    assert_eq!(
        store
            .submit_job(&job, "tok_alice", &result_pose(), t)
            .await?,
        SubmitOutcome::WrongStatus(JobStatus::Ready)
    );
    assert_eq!(
        store
            .submit_job("nope", "tok_alice", &result_pose(), t)
            .await?,
        SubmitOutcome::NotFound
    );
    store
        .claim_job(&job, "tok_alice", "alice", t, LEASE_MS)
        .await?;
    assert_eq!(
        store
            .submit_job(&job, "tok_bob", &result_pose(), t + 1)
            .await?,
        SubmitOutcome::NotHolder
    );
    assert_eq!(
        store
            .submit_job(&job, "tok_alice", &result_pose(), t + LEASE_MS)
            .await?,
        SubmitOutcome::NotHolder,
        "an expired claim may not submit"
    );
    store
        .claim_job(&job, "tok_alice", "alice", t + LEASE_MS, LEASE_MS)
        .await?;
    let delivered_at = t + LEASE_MS + 5;
    let SubmitOutcome::Delivered(record) = store
        .submit_job(&job, "tok_alice", &result_pose(), delivered_at)
        .await?
    else {
        panic!("the holder submits");
    };
    assert_eq!(record.status, JobStatus::Delivered);
    assert_eq!(record.delivered_at_ms, Some(delivered_at));
    assert_eq!(record.claimed_by, None);
    let result = record.result.clone().unwrap();
    assert_eq!(result.method, ResultMethod::ManualRefined);
    assert_eq!(
        result.submitted_by.as_deref(),
        Some("alice"),
        "the holder's name"
    );
    assert_eq!(
        result.camera_from_lidar,
        PoseMatrix::from(RigidTransform::IDENTITY)
    );
    assert_eq!(result.delivered_at, rfc3339_ms(delivered_at));
    assert_eq!(
        statuses(&record),
        [
            JobStatus::Received,
            JobStatus::Ready,
            JobStatus::Claimed,
            JobStatus::Submitted,
            JobStatus::Delivered
        ]
    );
    assert_eq!(
        record.history[3].detail.as_deref(),
        Some("alice"),
        "submitted by"
    );
    assert_eq!(store.get_job(&job).await?, Some(record.clone()));
    assert_eq!(
        store.get_job(&job).await?.unwrap().view().result,
        Some(result)
    );
    assert_eq!(
        store
            .submit_job(&job, "tok_alice", &result_pose(), delivered_at + 1)
            .await?,
        SubmitOutcome::WrongStatus(JobStatus::Delivered)
    );
    Ok(())
}

async fn changes_are_notified(db: &TestDb) -> anyhow::Result<()> {
    let store = db.store().await;
    created(
        store
            .insert_scan(&new_scan("s1", "car-1", None, &["cam1", "cam2"], T0))
            .await?,
    );
    let events = store.subscribe().await?;
    let Some(mut events) = events else {
        assert_eq!(
            db.backend,
            Backend::Sqlite,
            "only SQLite has no notifications"
        );
        return Ok(());
    };
    let mut next = async || {
        tokio::time::timeout(Duration::from_secs(10), events.next())
            .await
            .map_err(|_| anyhow::anyhow!("no notification within 10 s"))?
    };
    store
        .finish_meshing(
            "s1",
            MeshCounts {
                vertices: 3,
                triangles: 1,
            },
            &[],
            T0 + 1,
        )
        .await?;
    let mut jobs = vec![next().await?, next().await?];
    jobs.sort_by_key(|n| format!("{n:?}"));
    assert_eq!(
        jobs,
        [
            Notification::Job("s1-cam1".to_owned()),
            Notification::Job("s1-cam2".to_owned())
        ]
    );
    store
        .enqueue_work(&refinement("s1-cam1"), 1, 3, T0 + 2)
        .await?;
    assert_eq!(next().await?, Notification::Work);
    store
        .claim_job("s1-cam1", "tok_alice", "alice", T0 + 3, LEASE_MS)
        .await?;
    assert_eq!(next().await?, Notification::Job("s1-cam1".to_owned()));
    Ok(())
}
