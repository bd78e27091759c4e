//! Durable state: tokens, scans, jobs and their history, the background work queue and the edit
//! logs of calibration sessions.
//!
//! One implementation serves both backends through `sqlx::any`, chosen by URL:
//! - `sqlite://path/to/xrcal.db` — the embedded default: one file (created with its parent folder
//!   when missing), WAL journal, `synchronous=FULL`, so a write acknowledged here survives a
//!   `SIGKILL` of the process. SQLite has one writer: every transaction that writes starts with
//!   `BEGIN IMMEDIATE`, so concurrent writers queue on `busy_timeout` instead of failing with
//!   `SQLITE_BUSY` when a reader tries to upgrade.
//! - `postgres://…` — for several server processes sharing one database: the work queue is
//!   claimed with `FOR UPDATE SKIP LOCKED`, rows that a decision reads are locked with
//!   `FOR UPDATE`, and changes are announced with `NOTIFY` (see [`Store::subscribe`]).
//!
//! The SQL is shared wherever the dialects agree (`$1` placeholders, `RETURNING`,
//! `ON CONFLICT … DO UPDATE`); the few differences branch on [`Backend`]. Columns are portable:
//! TEXT, BIGINT (timestamps are milliseconds since the Unix epoch, UTC) and TEXT for JSON.
//!
//! Every method that needs the current time takes `now_ms`, so callers (and tests) own the clock.

mod jobs;
mod listen;
mod refinements;
mod scans;
mod sessions;
mod work;

use std::fmt;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};
use sqlx::any::{AnyPoolOptions, AnyRow};
use sqlx::migrate::Migrator;
use sqlx::{Any, AnyPool, Executor as _, Row as _, Transaction};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{
    Anchor, Edit, JobResult, JobStatus, JobView, MeshCounts, Proposal, SessionModel, StatusChange,
    UploadResponse,
};
use xrcal_shared::scan::tf::LidarMount;

pub use jobs::{Cursor, MAX_PAGE};
pub use listen::{JobEvents, Notification};
pub use work::{UnknownWork, Work};

/// The migrations, embedded at compile time. Adding a migration file needs a rebuild of this
/// crate (`touch` this file) because cargo does not watch the folders.
static SQLITE_MIGRATOR: Migrator = sqlx::migrate!("../migrations/sqlite");
static POSTGRES_MIGRATOR: Migrator = sqlx::migrate!("../migrations/postgres");

/// Set on every SQLite connection. `busy_timeout` comes first so that switching the journal mode
/// waits for other connections instead of failing. WAL lets readers run beside the one writer;
/// `synchronous=FULL` syncs the WAL on every commit (durable against power loss, not only a
/// process crash); SQLite leaves foreign keys off unless asked.
const SQLITE_PRAGMAS: [&str; 4] = [
    "PRAGMA busy_timeout = 10000",
    "PRAGMA journal_mode = WAL",
    "PRAGMA synchronous = FULL",
    "PRAGMA foreign_keys = ON",
];

/// How long [`Store::ping`] waits for the database.
const PING_TIMEOUT: Duration = Duration::from_secs(3);

/// Which database a [`Store`] talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Backend {
    /// One SQLite file (`sqlite://…`).
    Sqlite,
    /// A PostgreSQL server (`postgres://…` or `postgresql://…`).
    Postgres,
}

impl Backend {
    /// The backend a database URL names, or `None` for another scheme.
    pub fn from_url(url: &str) -> Option<Self> {
        if url.starts_with("sqlite:") {
            Some(Backend::Sqlite)
        } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Some(Backend::Postgres)
        } else {
            None
        }
    }

    /// `sqlite` or `postgres`.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Sqlite => "sqlite",
            Backend::Postgres => "postgres",
        }
    }
}

impl fmt::Display for Backend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The handle to the database; cheap to clone (the pool is shared).
#[derive(Clone)]
pub struct Store {
    pool: AnyPool,
    backend: Backend,
    /// The URL connected to, kept for [`Store::subscribe`], which needs its own connection.
    url: Arc<str>,
    /// Admits write transactions (see [`Store::begin_write`]).
    write_gate: Arc<Semaphore>,
}

impl fmt::Debug for Store {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Not the URL: it may hold a password.
        f.debug_struct("Store")
            .field("backend", &self.backend)
            .finish_non_exhaustive()
    }
}

impl Store {
    /// Connects to the database named by `url` (see the module docs for the forms) and applies
    /// the migrations that are not applied yet. Several processes may do this at once: on
    /// PostgreSQL the migrator takes an advisory lock; on SQLite a lock file beside the database.
    pub async fn connect(url: &str) -> anyhow::Result<Store> {
        sqlx::any::install_default_drivers();
        let backend = Backend::from_url(url).with_context(|| {
            format!(
                "unsupported database URL '{}': use sqlite://PATH or postgres://…",
                redact_url(url)
            )
        })?;
        let url = match backend {
            Backend::Sqlite => prepare_sqlite_url(url)?,
            Backend::Postgres => url.to_owned(),
        };
        // Readers run in parallel under WAL; SQLite writers queue anyway, so a few connections
        // do. Writers get fewer places than there are connections: reads always find one.
        let (connections, writers) = match backend {
            Backend::Sqlite => (8, 1),
            Backend::Postgres => (16, 4),
        };
        let options = AnyPoolOptions::new().max_connections(connections);
        let pool = options
            .after_connect(move |conn, _meta| {
                Box::pin(async move {
                    if backend == Backend::Sqlite {
                        for pragma in SQLITE_PRAGMAS {
                            (&mut *conn).execute(pragma).await?;
                        }
                    }
                    Ok(())
                })
            })
            .connect(&url)
            .await
            .with_context(|| {
                format!(
                    "connecting to the {backend} database at {}",
                    redact_url(&url)
                )
            })?;
        let migrator = match backend {
            Backend::Sqlite => &SQLITE_MIGRATOR,
            Backend::Postgres => &POSTGRES_MIGRATOR,
        };
        let migration_lock = match backend {
            Backend::Sqlite => sqlite_migration_lock(&url).await?,
            Backend::Postgres => None,
        };
        migrator.run(&pool).await.with_context(|| {
            format!("applying the {backend} migrations to {}", redact_url(&url))
        })?;
        drop(migration_lock);
        Ok(Store {
            pool,
            backend,
            url: url.into(),
            write_gate: Arc::new(Semaphore::new(writers)),
        })
    }

    /// Which database this is.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Whether the database answers a trivial query within a few seconds (for `/readyz`).
    pub async fn ping(&self) -> bool {
        let query = sqlx::query("SELECT 1").execute(&self.pool);
        matches!(tokio::time::timeout(PING_TIMEOUT, query).await, Ok(Ok(_)))
    }

    /// Closes every connection, waiting for the ones in use to come back. Later calls fail.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Starts a transaction that will write, after taking a place at the write gate (hold the
    /// returned permit until the transaction ends). The gate keeps waiting writers from holding
    /// every pooled connection, so reads (`GET /jobs/{id}`) never queue behind a burst of
    /// uploads. On SQLite (one writer anyway) it admits one; `BEGIN IMMEDIATE` then takes the
    /// write lock at once: a deferred transaction that reads first and then writes could fail
    /// with `SQLITE_BUSY` when another writer got in between.
    async fn begin_write(
        &self,
    ) -> anyhow::Result<(OwnedSemaphorePermit, Transaction<'static, Any>)> {
        let permit = Arc::clone(&self.write_gate)
            .acquire_owned()
            .await
            .context("the store is closed")?;
        let tx = match self.backend {
            Backend::Sqlite => self.pool.begin_with("BEGIN IMMEDIATE").await,
            Backend::Postgres => self.pool.begin().await,
        };
        Ok((permit, tx.context("starting a write transaction")?))
    }

    /// Starts a read-only transaction that sees one consistent snapshot (a job and its history
    /// read together must agree).
    async fn begin_read(&self) -> anyhow::Result<Transaction<'static, Any>> {
        let tx = match self.backend {
            Backend::Sqlite => self.pool.begin().await,
            Backend::Postgres => {
                self.pool
                    .begin_with("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY")
                    .await
            }
        };
        tx.context("starting a read transaction")
    }

    /// What to append to a `SELECT` whose rows the transaction will change, so that concurrent
    /// transactions on PostgreSQL queue behind it. SQLite needs nothing: `BEGIN IMMEDIATE`
    /// already excludes every other writer.
    fn lock_rows(&self) -> &'static str {
        match self.backend {
            Backend::Sqlite => "",
            Backend::Postgres => " FOR UPDATE",
        }
    }
}

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// A program on a car, bound to one vehicle id.
    Vehicle,
    /// Service-center staff who calibrate.
    Staff,
    /// Read-only fleet operator.
    Operator,
    /// Everything.
    Admin,
}

impl Role {
    /// Every role.
    pub const ALL: [Role; 4] = [Role::Vehicle, Role::Staff, Role::Operator, Role::Admin];

    /// The snake_case name used on the command line and in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Vehicle => "vehicle",
            Role::Staff => "staff",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }

    /// Parses the snake_case name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.as_str() == name)
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A token to store; the auth module makes the id and the hash of the secret.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NewToken {
    /// Public identifier (what claims and edits record).
    pub token_id: String,
    /// Hash of the secret; the secret itself is never stored.
    pub token_hash: String,
    /// What it may do.
    pub role: Role,
    /// The vehicle a `vehicle` token is bound to.
    pub vehicle_id: Option<String>,
    /// A person's or program's name, shown as a claim's holder.
    pub name: Option<String>,
    /// When it was made.
    pub created_at_ms: i64,
    /// When it stops working; `None`: never.
    pub expires_at_ms: Option<i64>,
}

/// A stored token (never its hash).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenRecord {
    /// Public identifier.
    pub token_id: String,
    /// What it may do.
    pub role: Role,
    /// The vehicle a `vehicle` token is bound to.
    pub vehicle_id: Option<String>,
    /// Display name.
    pub name: Option<String>,
    /// When it was made.
    pub created_at_ms: i64,
    /// When it stops working; `None`: never.
    pub expires_at_ms: Option<i64>,
    /// When it was revoked.
    pub revoked_at_ms: Option<i64>,
}

/// An upload to store, with one job per camera.
#[derive(Debug, Clone, PartialEq)]
pub struct NewScan {
    /// The new scan's id.
    pub scan_id: String,
    /// The uploading vehicle.
    pub vehicle_id: String,
    /// The `Idempotency-Key` header; a repeated (vehicle, key) returns the first answer.
    pub idempotency_key: Option<String>,
    /// Where the MCAP bytes are in the blob store.
    pub blob_key: String,
    /// Size of the MCAP file.
    pub size_bytes: i64,
    /// SHA-256 of the MCAP file, lowercase hex.
    pub sha256_hex: String,
    /// The point cloud's `frame_id`.
    pub lidar_frame: String,
    /// Number of lidar points.
    pub points: i64,
    /// Upload time; also the jobs' `created_at`.
    pub created_at_ms: i64,
    /// One per camera.
    pub jobs: Vec<NewJob>,
    /// Attempts allowed for meshing it (`XRCAL_WORK_MAX_ATTEMPTS`).
    pub mesh_max_attempts: i32,
}

/// A job made by an upload.
#[derive(Debug, Clone, PartialEq)]
pub struct NewJob {
    /// The new job's id.
    pub job_id: String,
    /// The camera's `frame_id`.
    pub camera: String,
    /// The camera intrinsics.
    pub camera_model: CameraModel,
    /// The vehicle's `camera_from_lidar` guess.
    pub initial_pose: PoseMatrix,
    /// Frame names and topics.
    pub frames: JobFrames,
}

/// Where a job's data came from in its scan: frame names (for exports) and topics.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JobFrames {
    /// The lidar's `frame_id`.
    #[serde(default)]
    pub lidar_frame: String,
    /// The camera's `frame_id` (the job's camera name).
    #[serde(default)]
    pub camera_frame: String,
    /// The point cloud's topic.
    #[serde(default)]
    pub lidar_topic: String,
    /// The image's topic.
    #[serde(default)]
    pub image_topic: String,
    /// The lidar's parent frame and the camera's pose in it, from the scan's TF tree: what the
    /// `tf-static-mount` export corrects. None where the tree gives no such edge (and for jobs
    /// stored before it was kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lidar_mount: Option<LidarMount<String>>,
}

/// What [`Store::insert_scan`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InsertScan {
    /// Stored; this is the 201 body.
    Created(UploadResponse),
    /// The (vehicle, idempotency key) was used before: nothing new is stored; `response` is the
    /// first upload's answer and `blob_key` its blob (the caller deletes the blob it just wrote
    /// when that differs).
    Existing {
        /// The first upload's answer.
        response: UploadResponse,
        /// The first upload's blob.
        blob_key: String,
    },
}

/// A stored scan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanRecord {
    /// The scan.
    pub scan_id: String,
    /// The uploading vehicle.
    pub vehicle_id: String,
    /// Where the MCAP bytes are.
    pub blob_key: String,
    /// Size of the MCAP file.
    pub size_bytes: i64,
    /// SHA-256 of the MCAP file, lowercase hex.
    pub sha256_hex: String,
    /// Upload time.
    pub created_at_ms: i64,
    /// The `Idempotency-Key` it came with.
    pub idempotency_key: Option<String>,
    /// The point cloud's `frame_id`.
    pub lidar_frame: String,
    /// Number of lidar points.
    pub points: i64,
}

/// Every column of a job, typed, with its history.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    /// The job.
    pub job_id: String,
    /// Its scan.
    pub scan_id: String,
    /// The vehicle that uploaded the scan.
    pub vehicle_id: String,
    /// The camera's `frame_id`.
    pub camera: String,
    /// Where it is. `Claimed` stays even after the claim expired, until someone takes over
    /// (see [`JobRecord::claim_holder`]).
    pub status: JobStatus,
    /// Why it failed.
    pub error: Option<String>,
    /// Upload time.
    pub created_at_ms: i64,
    /// Last transition.
    pub updated_at_ms: i64,
    /// The camera intrinsics.
    pub camera_model: CameraModel,
    /// The vehicle's `camera_from_lidar` guess.
    pub initial_pose: PoseMatrix,
    /// Frame names and topics.
    pub frames: JobFrames,
    /// The decoded camera image in the blob store, once meshed.
    pub image_blob_key: Option<String>,
    /// Mesh size, once meshed.
    pub mesh: Option<MeshCounts>,
    /// Token id of the claim's holder (while `claimed`).
    pub claimed_by: Option<String>,
    /// Display name of the claim's holder.
    pub claimed_by_name: Option<String>,
    /// When the claim lapses unless renewed.
    pub claim_expires_at_ms: Option<i64>,
    /// The delivered extrinsic.
    pub result: Option<JobResult>,
    /// When it was delivered.
    pub delivered_at_ms: Option<i64>,
    /// Every transition, oldest first.
    pub history: Vec<StatusChange>,
}

impl JobRecord {
    /// The REST view (`GET /jobs/{id}`), timestamps as RFC 3339 UTC with milliseconds.
    pub fn view(&self) -> JobView {
        JobView {
            job_id: self.job_id.clone(),
            vehicle_id: self.vehicle_id.clone(),
            scan_id: self.scan_id.clone(),
            camera: self.camera.clone(),
            status: self.status,
            created_at: rfc3339_ms(self.created_at_ms),
            updated_at: rfc3339_ms(self.updated_at_ms),
            error: self.error.clone(),
            mesh: self.mesh,
            result: self.result.clone(),
            history: self.history.clone(),
        }
    }

    /// The token id holding a live claim at `now_ms`, or `None` when the job is not claimed or
    /// the claim expired (then anyone may take it over).
    pub fn claim_holder(&self, now_ms: i64) -> Option<&str> {
        let live = self.status == JobStatus::Claimed
            && self.claim_expires_at_ms.is_some_and(|t| t > now_ms);
        if live {
            self.claimed_by.as_deref()
        } else {
            None
        }
    }
}

/// Which jobs [`Store::list_jobs`] returns.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct JobFilter {
    /// Only this status.
    pub status: Option<JobStatus>,
    /// Only this vehicle.
    pub vehicle_id: Option<String>,
    /// Page size, clamped to 1..=200.
    pub limit: u32,
    /// The previous page's `next_cursor`.
    pub cursor: Option<String>,
}

/// Errors of [`Store::list_jobs`] that the caller tells apart.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The cursor is not one this store handed out (map to 400).
    #[error("malformed cursor: pass the next_cursor of the previous page unchanged")]
    BadCursor,
    /// The database failed.
    #[error(transparent)]
    Other(#[from] anyhow::Error),
}

/// Where a refinement request is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefinementState {
    /// Waiting for (or running on) a worker.
    Queued,
    /// A proposal is there (possibly a refusal that proposes the start).
    Done,
    /// It could not run (the scan did not decode, the attempts ran out).
    Failed,
}

impl RefinementState {
    /// The stored name.
    pub fn as_str(self) -> &'static str {
        match self {
            RefinementState::Queued => "queued",
            RefinementState::Done => "done",
            RefinementState::Failed => "failed",
        }
    }

    /// The state of a stored name.
    pub fn parse(name: &str) -> Option<Self> {
        [
            RefinementState::Queued,
            RefinementState::Done,
            RefinementState::Failed,
        ]
        .into_iter()
        .find(|s| s.as_str() == name)
    }
}

/// What a refinement starts from: the session's pose and anchors when it was asked for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineRequest {
    /// The pose to refine.
    pub start: PoseMatrix,
    /// The person's anchors (a prior the result must respect).
    pub anchors: Vec<Anchor>,
    /// The pose the person aligned by hand before pinning the anchors (absent in requests
    /// queued before it was recorded).
    #[serde(default)]
    pub hand_aligned: Option<PoseMatrix>,
}

/// A stored refinement request.
#[derive(Debug, Clone, PartialEq)]
pub struct RefinementRecord {
    /// Its id (`ref_…`).
    pub refine_id: String,
    /// The job whose session asked.
    pub job_id: String,
    /// The token that asked.
    pub token_id: String,
    /// Where it is.
    pub state: RefinementState,
    /// The start pose and anchors.
    pub request: RefineRequest,
    /// The proposal, once done.
    pub proposal: Option<Proposal>,
    /// Why it failed.
    pub error: Option<String>,
    /// When it was asked for (ms).
    pub created_at_ms: i64,
    /// When it finished (ms).
    pub finished_at_ms: Option<i64>,
}

/// A claimed item of background work.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorkItem {
    /// Identifies it for heartbeat, complete and fail.
    pub id: i64,
    /// What to do; an item of a kind this build does not know (written by a newer replica)
    /// cannot be run.
    pub work: Result<Work, UnknownWork>,
    /// Claims so far, this one included.
    pub attempts: i32,
    /// Claims allowed.
    pub max_attempts: i32,
    /// When it became due (queued, or its retry's backoff ended), ms since the epoch.
    pub due_at_ms: i64,
}

impl WorkItem {
    /// True when this claim is past `max_attempts`: earlier attempts died without reporting
    /// (their lease expired, e.g. the process was killed while working on it). Do not run it
    /// again; give up with [`Store::fail_work`] (`retry_at_ms: None`) so a poisonous item cannot
    /// crash workers forever.
    pub fn is_exhausted(&self) -> bool {
        self.attempts > self.max_attempts
    }
}

/// What [`Store::fail_work`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorkFailure {
    /// Queued again for the retry time.
    Retrying,
    /// Marked failed for good (no retry asked, or attempts used up).
    GaveUp,
    /// The caller no longer holds the lease (another worker took it over): nothing changed.
    LeaseLost,
}

/// The state of a work item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum WorkState {
    /// Waiting for `run_after`.
    Queued,
    /// Claimed by a worker (or by a dead one whose lease will expire).
    Running,
    /// Completed.
    Done,
    /// Given up.
    Failed,
}

impl WorkState {
    /// Every state.
    pub const ALL: [WorkState; 4] = [
        WorkState::Queued,
        WorkState::Running,
        WorkState::Done,
        WorkState::Failed,
    ];

    /// The name in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            WorkState::Queued => "queued",
            WorkState::Running => "running",
            WorkState::Done => "done",
            WorkState::Failed => "failed",
        }
    }

    /// Parses the name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == name)
    }
}

/// What [`Store::claim_job`] did.
#[derive(Debug, Clone, PartialEq)]
// Returned once per request and matched at once: boxing the record would only add an
// allocation.
#[allow(clippy::large_enum_variant)]
pub enum ClaimOutcome {
    /// The caller holds the claim now (new, renewed, or taken over from an expired holder).
    Claimed(JobRecord),
    /// Someone else holds a live claim.
    HeldByOther {
        /// Their display name (their token id when unnamed).
        holder: String,
        /// When their claim lapses unless renewed.
        expires_at_ms: i64,
    },
    /// The job is not ready (or claimed) but in this status.
    NotClaimable(JobStatus),
    /// No such job.
    NotFound,
}

/// A session's durable edit log.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SessionLog {
    /// The latest stored snapshot: the model after edit `seq`.
    pub snapshot: Option<(u64, SessionModel)>,
    /// `(seq, edit)` after the snapshot (from 1 without one), ordered by `seq`.
    pub edits: Vec<(u64, Edit)>,
}

/// What [`Store::append_edit`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AppendEdit {
    /// Stored durably (acknowledge it).
    Appended,
    /// `seq` is already stored with this very edit (a resend): nothing written; acknowledge it
    /// again.
    Duplicate,
    /// `seq` is already stored with a different edit: another connection of the same holder
    /// (a second device) wrote it. Nothing written; the sender must renumber after `last_seq`.
    Conflict {
        /// The session's last stored seq.
        last_seq: u64,
    },
    /// `seq` skips ahead: the next stored edit must be `expected`.
    Gap {
        /// `last_seq + 1`.
        expected: u64,
    },
    /// The caller holds no live claim on the job (or there is no such job): nothing written.
    NotHolder,
}

/// What [`Store::submit_job`] did.
#[derive(Debug, Clone, PartialEq)]
// Returned once per request and matched at once: boxing the record would only add an
// allocation.
#[allow(clippy::large_enum_variant)]
pub enum SubmitOutcome {
    /// Delivered; the job as it is now.
    Delivered(JobRecord),
    /// The job is claimed, but not by the caller, or the caller's claim expired.
    NotHolder,
    /// No such job.
    NotFound,
    /// The job is not claimed but in this status.
    WrongStatus(JobStatus),
}

/// RFC 3339 in UTC with millisecond precision, e.g. `2025-01-02T03:04:05.678Z`. Times outside
/// the years 1..=9999 cannot be written so; they come out as the bare number of milliseconds.
pub fn rfc3339_ms(ms: i64) -> String {
    const FORMAT: &[time::format_description::BorrowedFormatItem<'static>] = time::macros::format_description!(
        "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:3]Z"
    );
    time::OffsetDateTime::from_unix_timestamp_nanos(i128::from(ms) * 1_000_000)
        .ok()
        .filter(|t| (1..=9999).contains(&t.year()))
        .and_then(|t| t.format(FORMAT).ok())
        .unwrap_or_else(|| ms.to_string())
}

/// Adds `mode=rwc` (create when missing) unless a mode is given, and creates the parent folder
/// of the database file, so `xrcal serve` works on a fresh machine.
/// An exclusive lock on `<database file>.migrate-lock`, held while migrating (none for an
/// in-memory database). sqlx's SQLite migrator takes no lock of its own, so two processes
/// starting on a fresh file (`serve` beside `admin create-token`) both ran the first migration
/// and one failed with "table tokens already exists".
async fn sqlite_migration_lock(prepared_url: &str) -> anyhow::Result<Option<std::fs::File>> {
    let path = prepared_url
        .strip_prefix("sqlite://")
        .unwrap_or(prepared_url)
        .split('?')
        .next()
        .unwrap_or_default();
    if path.is_empty() || path == ":memory:" {
        return Ok(None);
    }
    let lock_path = std::path::PathBuf::from(format!("{path}.migrate-lock"));
    let locked = tokio::task::spawn_blocking(move || -> std::io::Result<std::fs::File> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)?;
        // Blocks until the process migrating now is done; the lock goes with the file.
        file.lock()?;
        Ok(file)
    })
    .await
    .context("waiting for the migration lock")?
    .with_context(|| format!("locking {path}.migrate-lock for the migrations"))?;
    Ok(Some(locked))
}

fn prepare_sqlite_url(url: &str) -> anyhow::Result<String> {
    let rest = url
        .strip_prefix("sqlite://")
        .or_else(|| url.strip_prefix("sqlite:"))
        .unwrap_or(url);
    let (path, params) = match rest.split_once('?') {
        Some((path, params)) => (path, Some(params)),
        None => (rest, None),
    };
    let in_memory = path.is_empty() || path == ":memory:";
    if !in_memory
        && let Some(parent) = std::path::Path::new(path).parent()
        && !parent.as_os_str().is_empty()
    {
        std::fs::create_dir_all(parent).with_context(|| {
            format!("creating the folder {} for the database", parent.display())
        })?;
    }
    let params = match params {
        Some(p) if p.split('&').any(|kv| kv.starts_with("mode=")) => p.to_owned(),
        Some(p) if !p.is_empty() => format!("{p}&mode=rwc"),
        _ if in_memory => String::new(),
        _ => "mode=rwc".to_owned(),
    };
    Ok(if params.is_empty() {
        format!("sqlite://{path}")
    } else {
        format!("sqlite://{path}?{params}")
    })
}

/// The URL with any password replaced, for messages and logs. The last `@` ends the user
/// information, so a password that holds an `@` is hidden whole.
pub fn redact_url(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(scheme_end), Some(at)) if at > scheme_end => {
            let credentials = &url[scheme_end + 3..at];
            match credentials.split_once(':') {
                Some((user, _)) => format!("{}{user}:***{}", &url[..scheme_end + 3], &url[at..]),
                None => url.to_owned(),
            }
        }
        _ => url.to_owned(),
    }
}

/// Whether a database error is a unique-constraint violation (both backends).
fn is_unique_violation(error: &sqlx::Error) -> bool {
    error
        .as_database_error()
        .is_some_and(|e| e.is_unique_violation())
}

/// Reads a column with the column's name in the error.
fn column<'r, T>(row: &'r AnyRow, name: &str) -> anyhow::Result<T>
where
    T: sqlx::Decode<'r, Any> + sqlx::Type<Any>,
{
    row.try_get(name)
        .with_context(|| format!("reading column '{name}'"))
}

/// A status column, parsed.
fn status_column(row: &AnyRow, name: &str) -> anyhow::Result<JobStatus> {
    let text: String = column(row, name)?;
    JobStatus::parse(&text).with_context(|| format!("unknown job status '{text}' in '{name}'"))
}

/// A BIGINT column holding an unsigned count.
fn u64_column(row: &AnyRow, name: &str) -> anyhow::Result<u64> {
    let value: i64 = column(row, name)?;
    u64::try_from(value).with_context(|| format!("negative value {value} in '{name}'"))
}

/// An unsigned count as a BIGINT.
fn to_i64(value: u64, what: &str) -> anyhow::Result<i64> {
    i64::try_from(value).with_context(|| format!("{what} {value} does not fit a BIGINT"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_are_rfc3339_with_milliseconds() {
        assert_eq!(rfc3339_ms(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339_ms(1_735_787_045_678), "2025-01-02T03:04:05.678Z");
        assert_eq!(rfc3339_ms(i64::MAX), i64::MAX.to_string());
    }

    #[test]
    fn sqlite_urls_get_mode_rwc() {
        assert_eq!(
            prepare_sqlite_url("sqlite::memory:").unwrap(),
            "sqlite://:memory:"
        );
        assert_eq!(
            prepare_sqlite_url("sqlite://x.db").unwrap(),
            "sqlite://x.db?mode=rwc"
        );
        assert_eq!(
            prepare_sqlite_url("sqlite://x.db?mode=ro").unwrap(),
            "sqlite://x.db?mode=ro"
        );
        assert_eq!(
            prepare_sqlite_url("sqlite:x.db?cache=shared").unwrap(),
            "sqlite://x.db?cache=shared&mode=rwc"
        );
    }

    #[test]
    fn passwords_are_redacted() {
        assert_eq!(
            redact_url("postgres://u:secret@h:5432/db"),
            "postgres://u:***@h:5432/db"
        );
        assert_eq!(redact_url("postgres://u@h/db"), "postgres://u@h/db");
        assert_eq!(redact_url("sqlite://x.db"), "sqlite://x.db");
        assert_eq!(
            redact_url("postgres://u:p@ss@h/db"),
            "postgres://u:***@h/db"
        );
    }

    #[test]
    fn names_round_trip() {
        for role in Role::ALL {
            assert_eq!(Role::parse(role.as_str()), Some(role));
        }
        for state in WorkState::ALL {
            assert_eq!(WorkState::parse(state.as_str()), Some(state));
        }
        assert_eq!(Backend::from_url("mysql://x"), None);
    }
}
