//! Tokens and uploads.

use anyhow::Context as _;
use sqlx::AssertSqlSafe;
use xrcal_shared::protocol::{JobStatus, UploadResponse, UploadedJob};

use super::{
    InsertScan, NewScan, NewToken, Role, ScanRecord, Store, TokenRecord, Work, column,
    is_unique_violation,
};

/// Meshing queues behind refinements (nobody is waiting on it yet).
const MESH_PRIORITY: i32 = 0;

impl Store {
    /// Stores a token. Fails when the id or the hash exists.
    pub async fn create_token(&self, t: &NewToken) -> anyhow::Result<()> {
        sqlx::query(
            "INSERT INTO tokens (token_id, token_hash, role, vehicle_id, name, created_at, \
             expires_at) VALUES ($1, $2, $3, $4, $5, $6, $7)",
        )
        .bind(&t.token_id)
        .bind(&t.token_hash)
        .bind(t.role.as_str())
        .bind(t.vehicle_id.as_deref())
        .bind(t.name.as_deref())
        .bind(t.created_at_ms)
        .bind(t.expires_at_ms)
        .execute(&self.pool)
        .await
        .with_context(|| format!("storing token {}", t.token_id))?;
        Ok(())
    }

    /// The token whose secret hashes to `token_hash` (expired and revoked ones too: the caller
    /// decides, and says why).
    pub async fn find_token(&self, token_hash: &str) -> anyhow::Result<Option<TokenRecord>> {
        self.token_where("token_hash", token_hash).await
    }

    /// The token with this id.
    pub async fn get_token(&self, token_id: &str) -> anyhow::Result<Option<TokenRecord>> {
        self.token_where("token_id", token_id).await
    }

    /// The token whose unique `column` (a name from this file, never input) holds `value`.
    async fn token_where(
        &self,
        column: &'static str,
        value: &str,
    ) -> anyhow::Result<Option<TokenRecord>> {
        let sql = format!("SELECT {TOKEN_COLUMNS} FROM tokens WHERE {column} = $1");
        let row = sqlx::query(AssertSqlSafe(sql))
            .bind(value)
            .fetch_optional(&self.pool)
            .await
            .with_context(|| format!("looking up a token by {column}"))?;
        row.as_ref().map(token_from_row).transpose()
    }

    /// Every token, oldest first.
    pub async fn list_tokens(&self) -> anyhow::Result<Vec<TokenRecord>> {
        let sql = format!("SELECT {TOKEN_COLUMNS} FROM tokens ORDER BY created_at, token_id");
        let rows = sqlx::query(AssertSqlSafe(sql))
            .fetch_all(&self.pool)
            .await
            .context("listing tokens")?;
        rows.iter().map(token_from_row).collect()
    }

    /// Revokes a token at `now_ms`. False when there is no such token or it was revoked
    /// already (the first revocation's time stays).
    pub async fn revoke_token(&self, token_id: &str, now_ms: i64) -> anyhow::Result<bool> {
        let done = sqlx::query(
            "UPDATE tokens SET revoked_at = $1 WHERE token_id = $2 AND revoked_at IS NULL",
        )
        .bind(now_ms)
        .bind(token_id)
        .execute(&self.pool)
        .await
        .with_context(|| format!("revoking token {token_id}"))?;
        Ok(done.rows_affected() == 1)
    }

    /// Stores an upload in one transaction: the scan, its jobs (`received`, each with a history
    /// entry) and the meshing work item. A repeated (vehicle, idempotency key) stores nothing
    /// and returns the first upload's answer, also when two uploads with the same key race: the
    /// loser's insert hits the unique constraint, rolls back, and reads the winner.
    pub async fn insert_scan(&self, s: &NewScan) -> anyhow::Result<InsertScan> {
        if let Some(key) = &s.idempotency_key
            && let Some((response, blob_key)) = self.find_existing(&s.vehicle_id, key).await?
        {
            return Ok(InsertScan::Existing { response, blob_key });
        }
        let response = UploadResponse {
            scan_id: s.scan_id.clone(),
            jobs: s
                .jobs
                .iter()
                .map(|j| UploadedJob {
                    job_id: j.job_id.clone(),
                    camera: j.camera.clone(),
                    status: JobStatus::Received,
                })
                .collect(),
        };
        let response_json =
            serde_json::to_string(&response).context("serializing the upload response")?;

        let (_write_gate, mut tx) = self.begin_write().await?;
        let inserted = sqlx::query(
            "INSERT INTO scans (scan_id, vehicle_id, idempotency_key, blob_key, size_bytes, \
             sha256_hex, lidar_frame, points, created_at, response_json) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
        )
        .bind(&s.scan_id)
        .bind(&s.vehicle_id)
        .bind(s.idempotency_key.as_deref())
        .bind(&s.blob_key)
        .bind(s.size_bytes)
        .bind(&s.sha256_hex)
        .bind(&s.lidar_frame)
        .bind(s.points)
        .bind(s.created_at_ms)
        .bind(&response_json)
        .execute(&mut *tx)
        .await;
        if let Err(error) = inserted {
            if let (true, Some(key)) = (is_unique_violation(&error), &s.idempotency_key) {
                tx.rollback()
                    .await
                    .context("rolling back a duplicate upload")?;
                if let Some((response, blob_key)) = self.find_existing(&s.vehicle_id, key).await? {
                    return Ok(InsertScan::Existing { response, blob_key });
                }
            }
            return Err(error).with_context(|| format!("storing scan {}", s.scan_id));
        }

        for job in &s.jobs {
            let camera_model_json =
                serde_json::to_string(&job.camera_model).context("serialising a camera")?;
            let initial_pose_json =
                serde_json::to_string(&job.initial_pose).context("serialising a pose")?;
            let frames_json = serde_json::to_string(&job.frames).context("serialising frames")?;
            sqlx::query(
                "INSERT INTO jobs (job_id, scan_id, vehicle_id, camera, status, created_at, \
                 updated_at, camera_model_json, initial_pose_json, frames_json) \
                 VALUES ($1, $2, $3, $4, $5, $6, $6, $7, $8, $9)",
            )
            .bind(&job.job_id)
            .bind(&s.scan_id)
            .bind(&s.vehicle_id)
            .bind(&job.camera)
            .bind(JobStatus::Received.as_str())
            .bind(s.created_at_ms)
            .bind(&camera_model_json)
            .bind(&initial_pose_json)
            .bind(&frames_json)
            .execute(&mut *tx)
            .await
            .with_context(|| format!("storing job {} of scan {}", job.job_id, s.scan_id))?;
            Self::record_event(
                &mut tx,
                &job.job_id,
                JobStatus::Received,
                s.created_at_ms,
                None,
            )
            .await?;
        }
        let work = Work::MeshScan {
            scan_id: s.scan_id.clone(),
        };
        self.insert_work(
            &mut tx,
            &work,
            MESH_PRIORITY,
            s.mesh_max_attempts,
            s.created_at_ms,
        )
        .await?;
        tx.commit()
            .await
            .with_context(|| format!("committing scan {}", s.scan_id))?;
        Ok(InsertScan::Created(response))
    }

    /// The answer given to the upload with this (vehicle, idempotency key), if there was one.
    pub async fn find_upload(
        &self,
        vehicle_id: &str,
        idempotency_key: &str,
    ) -> anyhow::Result<Option<UploadResponse>> {
        Ok(self
            .find_existing(vehicle_id, idempotency_key)
            .await?
            .map(|(response, _)| response))
    }

    async fn find_existing(
        &self,
        vehicle_id: &str,
        idempotency_key: &str,
    ) -> anyhow::Result<Option<(UploadResponse, String)>> {
        let row = sqlx::query(
            "SELECT response_json, blob_key FROM scans \
             WHERE vehicle_id = $1 AND idempotency_key = $2",
        )
        .bind(vehicle_id)
        .bind(idempotency_key)
        .fetch_optional(&self.pool)
        .await
        .with_context(|| {
            format!("looking up the upload of vehicle {vehicle_id} with key {idempotency_key}")
        })?;
        let Some(row) = row else {
            return Ok(None);
        };
        let response_json: String = column(&row, "response_json")?;
        let response = serde_json::from_str(&response_json).with_context(|| {
            format!("parsing the stored upload response of vehicle {vehicle_id}")
        })?;
        Ok(Some((response, column(&row, "blob_key")?)))
    }

    /// A stored scan.
    pub async fn get_scan(&self, scan_id: &str) -> anyhow::Result<Option<ScanRecord>> {
        let row = sqlx::query(
            "SELECT scan_id, vehicle_id, idempotency_key, blob_key, size_bytes, sha256_hex, \
             lidar_frame, points, created_at FROM scans WHERE scan_id = $1",
        )
        .bind(scan_id)
        .fetch_optional(&self.pool)
        .await
        .with_context(|| format!("reading scan {scan_id}"))?;
        let Some(row) = row else {
            return Ok(None);
        };
        Ok(Some(ScanRecord {
            scan_id: column(&row, "scan_id")?,
            vehicle_id: column(&row, "vehicle_id")?,
            blob_key: column(&row, "blob_key")?,
            size_bytes: column(&row, "size_bytes")?,
            sha256_hex: column(&row, "sha256_hex")?,
            created_at_ms: column(&row, "created_at")?,
            idempotency_key: column(&row, "idempotency_key")?,
            lidar_frame: column(&row, "lidar_frame")?,
            points: column(&row, "points")?,
        }))
    }

    /// Whether a scan row refers to the blob `blob_key`.
    pub async fn scan_blob_is_referenced(&self, blob_key: &str) -> anyhow::Result<bool> {
        let found: Option<i64> = sqlx::query_scalar("SELECT 1 FROM scans WHERE blob_key = $1")
            .bind(blob_key)
            .fetch_optional(&self.pool)
            .await
            .with_context(|| format!("looking up the scan of blob {blob_key}"))?;
        Ok(found.is_some())
    }

    /// Number of stored scans.
    pub async fn count_scans(&self) -> anyhow::Result<i64> {
        sqlx::query_scalar("SELECT COUNT(*) FROM scans")
            .fetch_one(&self.pool)
            .await
            .context("counting scans")
    }
}

/// The columns of a [`TokenRecord`] (never the hash).
const TOKEN_COLUMNS: &str = "token_id, role, vehicle_id, name, created_at, expires_at, revoked_at";

fn token_from_row(row: &sqlx::any::AnyRow) -> anyhow::Result<TokenRecord> {
    let role: String = column(row, "role")?;
    Ok(TokenRecord {
        token_id: column(row, "token_id")?,
        role: Role::parse(&role).with_context(|| format!("unknown role '{role}'"))?,
        vehicle_id: column(row, "vehicle_id")?,
        name: column(row, "name")?,
        created_at_ms: column(row, "created_at")?,
        expires_at_ms: column(row, "expires_at")?,
        revoked_at_ms: column(row, "revoked_at")?,
    })
}
