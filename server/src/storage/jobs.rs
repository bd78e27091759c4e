//! Jobs: reading, listing, status transitions, claims and submission.

use std::collections::HashMap;

use anyhow::Context as _;
use base64::Engine as _;
use sqlx::any::AnyRow;
use sqlx::{AnyConnection, AssertSqlSafe};
use xrcal_shared::protocol::{JobEvent, JobList, JobResult, JobStatus, MeshCounts, StatusChange};

use super::{
    ClaimOutcome, JobFilter, JobRecord, Store, StoreError, SubmitOutcome, column, rfc3339_ms,
    status_column, to_i64, u64_column,
};

/// Every column of `jobs`, in the order [`job_from_row`] reads them.
const JOB_COLUMNS: &str = "job_id, scan_id, vehicle_id, camera, status, error, created_at, \
    updated_at, camera_model_json, initial_pose_json, frames_json, image_blob_key, \
    mesh_vertices, mesh_triangles, claimed_by, claimed_by_name, claim_expires_at, result_json, \
    delivered_at";

/// Largest page of [`Store::list_jobs`].
pub const MAX_PAGE: u32 = 200;

/// A position in the newest-first job list: the last job of the previous page.
///
/// On the wire it is opaque: base64url (no padding) of `"<created_at_ms>:<job_id>"`. Clients
/// must pass it back unchanged.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cursor {
    /// `created_at` of the last job shown.
    pub created_at_ms: i64,
    /// Its id (orders jobs created in the same millisecond).
    pub job_id: String,
}

impl Cursor {
    /// The opaque string form.
    pub fn encode(&self) -> String {
        base64::engine::general_purpose::URL_SAFE_NO_PAD
            .encode(format!("{}:{}", self.created_at_ms, self.job_id))
    }

    /// Parses [`Cursor::encode`]'s output; `None` for anything else.
    pub fn parse(text: &str) -> Option<Cursor> {
        let bytes = base64::engine::general_purpose::URL_SAFE_NO_PAD
            .decode(text)
            .ok()?;
        let text = String::from_utf8(bytes).ok()?;
        let (created_at, job_id) = text.split_once(':')?;
        if job_id.is_empty() {
            return None;
        }
        Some(Cursor {
            created_at_ms: created_at.parse().ok()?,
            job_id: job_id.to_owned(),
        })
    }
}

impl Store {
    /// A job with its history, or `None`.
    pub async fn get_job(&self, job_id: &str) -> anyhow::Result<Option<JobRecord>> {
        let mut tx = self.begin_read().await?;
        let job = Self::fetch_job(&mut tx, job_id).await?;
        tx.commit().await.context("ending a read transaction")?;
        Ok(job)
    }

    /// Every job of a scan (one per camera), ordered by camera name.
    pub async fn jobs_for_scan(&self, scan_id: &str) -> anyhow::Result<Vec<JobRecord>> {
        let mut tx = self.begin_read().await?;
        let ids: Vec<String> =
            sqlx::query_scalar("SELECT job_id FROM jobs WHERE scan_id = $1 ORDER BY camera")
                .bind(scan_id)
                .fetch_all(&mut *tx)
                .await
                .with_context(|| format!("listing the jobs of scan {scan_id}"))?;
        let mut jobs = Vec::with_capacity(ids.len());
        for id in &ids {
            if let Some(job) = Self::fetch_job(&mut tx, id).await? {
                jobs.push(job);
            }
        }
        tx.commit().await.context("ending a read transaction")?;
        Ok(jobs)
    }

    /// A page of jobs, newest first (by `created_at`, then `job_id`), with the cursor of the
    /// next page (`None` on the last). Keyset pagination: a page is stable under inserts of
    /// newer jobs, and never shows a job twice. A cursor this store did not make is
    /// [`StoreError::BadCursor`]; [`Cursor::parse`] lets a caller check it first.
    pub async fn list_jobs(&self, f: &JobFilter) -> Result<JobList, StoreError> {
        let cursor = match &f.cursor {
            Some(text) => Some(Cursor::parse(text).ok_or(StoreError::BadCursor)?),
            None => None,
        };
        Ok(self.list_jobs_after(f, cursor.as_ref()).await?)
    }

    async fn list_jobs_after(
        &self,
        f: &JobFilter,
        cursor: Option<&Cursor>,
    ) -> anyhow::Result<JobList> {
        let limit = f.limit.clamp(1, MAX_PAGE);
        // The SQL has a fixed shape per filter combination; only the values are bound.
        let mut conditions = Vec::new();
        let mut next_param = 1;
        let mut param = || {
            let p = format!("${next_param}");
            next_param += 1;
            p
        };
        if f.status.is_some() {
            conditions.push(format!("status = {}", param()));
        }
        if f.vehicle_id.is_some() {
            conditions.push(format!("vehicle_id = {}", param()));
        }
        if cursor.is_some() {
            let (at, id) = (param(), param());
            conditions.push(format!(
                "(created_at < {at} OR (created_at = {at} AND job_id < {id}))"
            ));
        }
        let limit_param = param();
        let where_clause = if conditions.is_empty() {
            String::new()
        } else {
            format!(" WHERE {}", conditions.join(" AND "))
        };
        let sql = format!(
            "SELECT {JOB_COLUMNS} FROM jobs{where_clause} \
             ORDER BY created_at DESC, job_id DESC LIMIT {limit_param}"
        );
        let mut query = sqlx::query(AssertSqlSafe(sql));
        if let Some(status) = f.status {
            query = query.bind(status.as_str());
        }
        if let Some(vehicle) = &f.vehicle_id {
            query = query.bind(vehicle.as_str());
        }
        if let Some(c) = cursor {
            query = query.bind(c.created_at_ms).bind(c.job_id.as_str());
        }
        // One more than asked, to learn whether another page follows.
        query = query.bind(i64::from(limit) + 1);

        let mut tx = self.begin_read().await?;
        let rows = query.fetch_all(&mut *tx).await.context("listing jobs")?;
        let mut jobs = rows
            .iter()
            .map(job_from_row)
            .collect::<anyhow::Result<Vec<_>>>()?;
        let has_more = jobs.len() > limit as usize;
        jobs.truncate(limit as usize);
        let ids: Vec<&str> = jobs.iter().map(|j| j.job_id.as_str()).collect();
        let mut histories = Self::fetch_histories(&mut tx, &ids).await?;
        tx.commit().await.context("ending a read transaction")?;

        let next_cursor = match jobs.last() {
            Some(last) if has_more => Some(
                Cursor {
                    created_at_ms: last.created_at_ms,
                    job_id: last.job_id.clone(),
                }
                .encode(),
            ),
            _ => None,
        };
        let views = jobs
            .into_iter()
            .map(|mut job| {
                job.history = histories.remove(&job.job_id).unwrap_or_default();
                job.view()
            })
            .collect();
        Ok(JobList {
            jobs: views,
            next_cursor,
        })
    }

    /// How many jobs are in each status, every status listed (zero included), in flow order.
    pub async fn count_jobs_by_status(&self) -> anyhow::Result<Vec<(JobStatus, i64)>> {
        let rows = sqlx::query("SELECT status, COUNT(*) AS n FROM jobs GROUP BY status")
            .fetch_all(&self.pool)
            .await
            .context("counting jobs by status")?;
        let mut counts: HashMap<JobStatus, i64> = HashMap::new();
        for row in &rows {
            counts.insert(status_column(row, "status")?, column(row, "n")?);
        }
        Ok(JobStatus::ALL
            .into_iter()
            .map(|s| (s, counts.get(&s).copied().unwrap_or(0)))
            .collect())
    }

    /// Moves the scan's jobs that are in one of `from` to `to`, recording `detail` in their
    /// history. Returns how many moved.
    pub async fn set_scan_jobs_status(
        &self,
        scan_id: &str,
        from: &[JobStatus],
        to: JobStatus,
        detail: Option<&str>,
        now_ms: i64,
    ) -> anyhow::Result<u64> {
        self.move_scan_jobs(scan_id, from, to, detail, None, now_ms)
            .await
    }

    /// The scan's jobs that are still `received` or `meshing` become `failed` with `reason` as
    /// their error. Returns how many failed.
    pub async fn fail_scan_jobs(
        &self,
        scan_id: &str,
        reason: &str,
        now_ms: i64,
    ) -> anyhow::Result<u64> {
        self.move_scan_jobs(
            scan_id,
            &[JobStatus::Received, JobStatus::Meshing],
            JobStatus::Failed,
            Some(reason),
            Some(reason),
            now_ms,
        )
        .await
    }

    /// Meshing is done: the scan's jobs that are still `received` or `meshing` become `ready`,
    /// with the mesh size and each job's decoded image (`images`: `(job_id, image_blob_key)`;
    /// jobs not listed keep theirs).
    pub async fn finish_meshing(
        &self,
        scan_id: &str,
        mesh: MeshCounts,
        images: &[(String, String)],
        now_ms: i64,
    ) -> anyhow::Result<()> {
        let vertices = to_i64(mesh.vertices, "vertex count")?;
        let triangles = to_i64(mesh.triangles, "triangle count")?;
        let (_write_gate, mut tx) = self.begin_write().await?;
        let rows = sqlx::query(
            "UPDATE jobs SET status = $1, updated_at = $2, mesh_vertices = $3, \
             mesh_triangles = $4 WHERE scan_id = $5 AND status IN ($6, $7) RETURNING job_id",
        )
        .bind(JobStatus::Ready.as_str())
        .bind(now_ms)
        .bind(vertices)
        .bind(triangles)
        .bind(scan_id)
        .bind(JobStatus::Received.as_str())
        .bind(JobStatus::Meshing.as_str())
        .fetch_all(&mut *tx)
        .await
        .with_context(|| format!("marking the jobs of scan {scan_id} ready"))?;
        let moved = rows
            .iter()
            .map(|row| column::<String>(row, "job_id"))
            .collect::<anyhow::Result<Vec<_>>>()?;
        for (job_id, image_blob_key) in images {
            if !moved.contains(job_id) {
                continue;
            }
            sqlx::query("UPDATE jobs SET image_blob_key = $1 WHERE job_id = $2")
                .bind(image_blob_key)
                .bind(job_id)
                .execute(&mut *tx)
                .await
                .with_context(|| format!("storing the image key of job {job_id}"))?;
        }
        self.record_moves(&mut tx, &moved, JobStatus::Ready, None, now_ms)
            .await?;
        tx.commit()
            .await
            .with_context(|| format!("committing the meshing of scan {scan_id}"))?;
        Ok(())
    }

    async fn move_scan_jobs(
        &self,
        scan_id: &str,
        from: &[JobStatus],
        to: JobStatus,
        detail: Option<&str>,
        error: Option<&str>,
        now_ms: i64,
    ) -> anyhow::Result<u64> {
        if from.is_empty() {
            return Ok(0);
        }
        let from_params: Vec<String> = (0..from.len()).map(|i| format!("${}", i + 5)).collect();
        // `error` is only written when given, so a transition never erases a failure reason.
        let sql = format!(
            "UPDATE jobs SET status = $1, updated_at = $2, error = COALESCE($3, error) \
             WHERE scan_id = $4 AND status IN ({}) RETURNING job_id",
            from_params.join(", ")
        );
        let mut query = sqlx::query(AssertSqlSafe(sql))
            .bind(to.as_str())
            .bind(now_ms)
            .bind(error)
            .bind(scan_id);
        for status in from {
            query = query.bind(status.as_str());
        }
        let (_write_gate, mut tx) = self.begin_write().await?;
        let rows = query
            .fetch_all(&mut *tx)
            .await
            .with_context(|| format!("moving the jobs of scan {scan_id} to {}", to.as_str()))?;
        let moved = rows
            .iter()
            .map(|row| column::<String>(row, "job_id"))
            .collect::<anyhow::Result<Vec<_>>>()?;
        self.record_moves(&mut tx, &moved, to, detail, now_ms)
            .await?;
        tx.commit()
            .await
            .with_context(|| format!("committing status {} of scan {scan_id}", to.as_str()))?;
        Ok(moved.len() as u64)
    }

    /// The history entries and notifications of jobs that just entered `status`.
    async fn record_moves(
        &self,
        conn: &mut AnyConnection,
        job_ids: &[String],
        status: JobStatus,
        detail: Option<&str>,
        now_ms: i64,
    ) -> anyhow::Result<()> {
        for job_id in job_ids {
            Self::record_event(conn, job_id, status, now_ms, detail).await?;
            self.notify_job(conn, job_id).await?;
        }
        Ok(())
    }

    /// Appends the entry of entering `status` to a job's history.
    pub(super) async fn record_event(
        conn: &mut AnyConnection,
        job_id: &str,
        status: JobStatus,
        at_ms: i64,
        detail: Option<&str>,
    ) -> anyhow::Result<()> {
        let event = JobEvent::entering(status);
        Self::record_step(conn, job_id, event, status, at_ms, detail).await
    }

    /// Appends `event` to a job's history; `status` is the job's status after it.
    pub(super) async fn record_step(
        conn: &mut AnyConnection,
        job_id: &str,
        event: JobEvent,
        status: JobStatus,
        at_ms: i64,
        detail: Option<&str>,
    ) -> anyhow::Result<()> {
        sqlx::query(
            "INSERT INTO job_events (job_id, event, status, at, detail) \
             VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(job_id)
        .bind(event.as_str())
        .bind(status.as_str())
        .bind(at_ms)
        .bind(detail)
        .execute(&mut *conn)
        .await
        .with_context(|| format!("recording {} of job {job_id}", event.as_str()))?;
        Ok(())
    }

    /// A job and its history, read on `conn`.
    pub(super) async fn fetch_job(
        conn: &mut AnyConnection,
        job_id: &str,
    ) -> anyhow::Result<Option<JobRecord>> {
        let row = sqlx::query(AssertSqlSafe(format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE job_id = $1"
        )))
        .bind(job_id)
        .fetch_optional(&mut *conn)
        .await
        .with_context(|| format!("reading job {job_id}"))?;
        let Some(row) = row else {
            return Ok(None);
        };
        let mut job = job_from_row(&row)?;
        let mut histories = Self::fetch_histories(conn, &[job_id]).await?;
        job.history = histories.remove(job_id).unwrap_or_default();
        Ok(Some(job))
    }

    /// The histories of several jobs, each oldest first.
    async fn fetch_histories(
        conn: &mut AnyConnection,
        job_ids: &[&str],
    ) -> anyhow::Result<HashMap<String, Vec<StatusChange>>> {
        let mut histories: HashMap<String, Vec<StatusChange>> = HashMap::new();
        if job_ids.is_empty() {
            return Ok(histories);
        }
        let params: Vec<String> = (1..=job_ids.len()).map(|i| format!("${i}")).collect();
        let sql = format!(
            "SELECT job_id, event, status, at, detail FROM job_events WHERE job_id IN ({}) \
             ORDER BY id",
            params.join(", ")
        );
        let mut query = sqlx::query(AssertSqlSafe(sql));
        for id in job_ids {
            query = query.bind(*id);
        }
        let rows = query
            .fetch_all(&mut *conn)
            .await
            .context("reading job histories")?;
        for row in &rows {
            histories
                .entry(column(row, "job_id")?)
                .or_default()
                .push(change_from_row(row)?);
        }
        Ok(histories)
    }

    /// The claim columns of a job, locked against concurrent writers until the transaction
    /// ends.
    pub(super) async fn read_claim(
        &self,
        conn: &mut AnyConnection,
        job_id: &str,
    ) -> anyhow::Result<Option<ClaimState>> {
        let sql = format!(
            "SELECT status, claimed_by, claimed_by_name, claim_expires_at FROM jobs \
             WHERE job_id = $1{}",
            self.lock_rows()
        );
        let row = sqlx::query(AssertSqlSafe(sql))
            .bind(job_id)
            .fetch_optional(&mut *conn)
            .await
            .with_context(|| format!("reading the claim on job {job_id}"))?;
        let Some(row) = row else {
            return Ok(None);
        };
        Ok(Some(ClaimState {
            status: status_column(&row, "status")?,
            claimed_by: column(&row, "claimed_by")?,
            claimed_by_name: column(&row, "claimed_by_name")?,
            claim_expires_at_ms: column(&row, "claim_expires_at")?,
        }))
    }

    /// Leases a job to `token_id` for `lease_ms`: a `ready` job, one the caller holds already
    /// (renewed), or one whose holder's claim expired (taken over). Race-free: the job row is
    /// read and written under the write lock (SQLite) or a row lock (PostgreSQL), so of two
    /// staff claiming at once exactly one wins.
    pub async fn claim_job(
        &self,
        job_id: &str,
        token_id: &str,
        holder_name: &str,
        now_ms: i64,
        lease_ms: i64,
    ) -> anyhow::Result<ClaimOutcome> {
        let (_write_gate, mut tx) = self.begin_write().await?;
        let Some(claim) = self.read_claim(&mut tx, job_id).await? else {
            return Ok(ClaimOutcome::NotFound);
        };
        let expires_at_ms = now_ms.saturating_add(lease_ms);
        let new_holder_detail = match claim.status {
            JobStatus::Ready => Some(holder_name.to_owned()),
            JobStatus::Claimed if claim.claimed_by.as_deref() == Some(token_id) => None,
            JobStatus::Claimed if !claim.is_live(now_ms) => Some(format!(
                "{holder_name} (took over from {})",
                claim.holder_label()
            )),
            JobStatus::Claimed => {
                return Ok(ClaimOutcome::HeldByOther {
                    holder: claim.holder_label().to_owned(),
                    expires_at_ms: claim.claim_expires_at_ms.unwrap_or(now_ms),
                });
            }
            other => return Ok(ClaimOutcome::NotClaimable(other)),
        };
        match &new_holder_detail {
            Some(detail) => {
                sqlx::query(
                    "UPDATE jobs SET status = $1, claimed_by = $2, claimed_by_name = $3, \
                     claim_expires_at = $4, updated_at = $5 WHERE job_id = $6",
                )
                .bind(JobStatus::Claimed.as_str())
                .bind(token_id)
                .bind(holder_name)
                .bind(expires_at_ms)
                .bind(now_ms)
                .bind(job_id)
                .execute(&mut *tx)
                .await
                .with_context(|| format!("claiming job {job_id}"))?;
                Self::record_event(&mut tx, job_id, JobStatus::Claimed, now_ms, Some(detail))
                    .await?;
                self.notify_job(&mut tx, job_id).await?;
            }
            None => {
                // A renewal by the holder: no transition, so no history entry.
                sqlx::query(
                    "UPDATE jobs SET claimed_by_name = $1, claim_expires_at = $2 \
                     WHERE job_id = $3",
                )
                .bind(holder_name)
                .bind(expires_at_ms)
                .bind(job_id)
                .execute(&mut *tx)
                .await
                .with_context(|| format!("renewing the claim on job {job_id}"))?;
            }
        }
        let job = Self::fetch_job(&mut tx, job_id)
            .await?
            .with_context(|| format!("job {job_id} vanished while being claimed"))?;
        tx.commit()
            .await
            .with_context(|| format!("committing the claim on job {job_id}"))?;
        Ok(ClaimOutcome::Claimed(job))
    }

    /// Extends the caller's live claim to `now_ms + lease_ms`. False when the caller holds no
    /// live claim (never had one, released it, or it expired: then [`Store::claim_job`] again).
    pub async fn renew_claim(
        &self,
        job_id: &str,
        token_id: &str,
        now_ms: i64,
        lease_ms: i64,
    ) -> anyhow::Result<bool> {
        let done = sqlx::query(
            "UPDATE jobs SET claim_expires_at = $1 \
             WHERE job_id = $2 AND status = $3 AND claimed_by = $4 AND claim_expires_at > $5",
        )
        .bind(now_ms.saturating_add(lease_ms))
        .bind(job_id)
        .bind(JobStatus::Claimed.as_str())
        .bind(token_id)
        .bind(now_ms)
        .execute(&self.pool)
        .await
        .with_context(|| format!("renewing the claim on job {job_id}"))?;
        Ok(done.rows_affected() == 1)
    }

    /// Gives the caller's claim back: the job becomes `ready` (its session is kept, so the
    /// next person resumes it). Also works after the caller's claim expired, as long as nobody
    /// took over. False when the caller is not the holder.
    pub async fn release_job(
        &self,
        job_id: &str,
        token_id: &str,
        now_ms: i64,
    ) -> anyhow::Result<bool> {
        let (_write_gate, mut tx) = self.begin_write().await?;
        let Some(claim) = self.read_claim(&mut tx, job_id).await? else {
            return Ok(false);
        };
        if claim.status != JobStatus::Claimed || claim.claimed_by.as_deref() != Some(token_id) {
            return Ok(false);
        }
        sqlx::query(
            "UPDATE jobs SET status = $1, claimed_by = NULL, claimed_by_name = NULL, \
             claim_expires_at = NULL, updated_at = $2 WHERE job_id = $3",
        )
        .bind(JobStatus::Ready.as_str())
        .bind(now_ms)
        .bind(job_id)
        .execute(&mut *tx)
        .await
        .with_context(|| format!("releasing job {job_id}"))?;
        Self::record_step(
            &mut tx,
            job_id,
            JobEvent::Released,
            JobStatus::Ready,
            now_ms,
            Some(claim.holder_label()),
        )
        .await?;
        self.notify_job(&mut tx, job_id).await?;
        tx.commit()
            .await
            .with_context(|| format!("committing the release of job {job_id}"))?;
        Ok(true)
    }

    /// Delivers `result` for a job the caller holds a live claim on, in one transaction: history
    /// `submitted` (by the holder) then `delivered`, the result, `delivered_at`, status
    /// `delivered`, claim cleared. The stored `result.delivered_at` is set from `now_ms`, so it
    /// always agrees with the record's `delivered_at_ms`, and `submitted_by` names the holder.
    pub async fn submit_job(
        &self,
        job_id: &str,
        token_id: &str,
        result: &JobResult,
        now_ms: i64,
    ) -> anyhow::Result<SubmitOutcome> {
        let (_write_gate, mut tx) = self.begin_write().await?;
        let Some(claim) = self.read_claim(&mut tx, job_id).await? else {
            return Ok(SubmitOutcome::NotFound);
        };
        if claim.status != JobStatus::Claimed {
            return Ok(SubmitOutcome::WrongStatus(claim.status));
        }
        if claim.claimed_by.as_deref() != Some(token_id) || !claim.is_live(now_ms) {
            return Ok(SubmitOutcome::NotHolder);
        }
        let submitter = claim.holder_label().to_owned();
        let result = JobResult {
            delivered_at: rfc3339_ms(now_ms),
            submitted_by: Some(submitter.clone()),
            ..result.clone()
        };
        let result_json = serde_json::to_string(&result)
            .with_context(|| format!("serializing the result of job {job_id}"))?;
        sqlx::query(
            "UPDATE jobs SET status = $1, result_json = $2, delivered_at = $3, updated_at = $3, \
             claimed_by = NULL, claimed_by_name = NULL, claim_expires_at = NULL \
             WHERE job_id = $4",
        )
        .bind(JobStatus::Delivered.as_str())
        .bind(&result_json)
        .bind(now_ms)
        .bind(job_id)
        .execute(&mut *tx)
        .await
        .with_context(|| format!("storing the result of job {job_id}"))?;
        Self::record_event(
            &mut tx,
            job_id,
            JobStatus::Submitted,
            now_ms,
            Some(&submitter),
        )
        .await?;
        Self::record_event(
            &mut tx,
            job_id,
            JobStatus::Delivered,
            now_ms,
            Some(result.method.as_str()),
        )
        .await?;
        self.notify_job(&mut tx, job_id).await?;
        let job = Self::fetch_job(&mut tx, job_id)
            .await?
            .with_context(|| format!("job {job_id} vanished while being submitted"))?;
        tx.commit()
            .await
            .with_context(|| format!("committing the result of job {job_id}"))?;
        Ok(SubmitOutcome::Delivered(job))
    }
}

/// The claim columns of a job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct ClaimState {
    pub(super) status: JobStatus,
    pub(super) claimed_by: Option<String>,
    pub(super) claimed_by_name: Option<String>,
    pub(super) claim_expires_at_ms: Option<i64>,
}

impl ClaimState {
    /// Claimed, and the claim has not expired at `now_ms`.
    pub(super) fn is_live(&self, now_ms: i64) -> bool {
        self.status == JobStatus::Claimed && self.claim_expires_at_ms.is_some_and(|t| t > now_ms)
    }

    /// Whether `token_id` holds a live claim at `now_ms`.
    pub(super) fn is_held_by(&self, token_id: &str, now_ms: i64) -> bool {
        self.is_live(now_ms) && self.claimed_by.as_deref() == Some(token_id)
    }

    /// How to name the holder to others: their name, else their token id.
    pub(super) fn holder_label(&self) -> &str {
        self.claimed_by_name
            .as_deref()
            .or(self.claimed_by.as_deref())
            .unwrap_or("someone")
    }
}

/// Reads one `jobs` row (selected with [`JOB_COLUMNS`]), history left empty.
fn job_from_row(row: &AnyRow) -> anyhow::Result<JobRecord> {
    let job_id: String = column(row, "job_id")?;
    let mesh_vertices: Option<i64> = column(row, "mesh_vertices")?;
    let mesh_triangles: Option<i64> = column(row, "mesh_triangles")?;
    let mesh = match (mesh_vertices, mesh_triangles) {
        (Some(_), Some(_)) => Some(MeshCounts {
            vertices: u64_column(row, "mesh_vertices")?,
            triangles: u64_column(row, "mesh_triangles")?,
        }),
        _ => None,
    };
    let result_json: Option<String> = column(row, "result_json")?;
    let result = result_json
        .map(|json| serde_json::from_str::<JobResult>(&json))
        .transpose()
        .with_context(|| format!("parsing the stored result of job {job_id}"))?;
    Ok(JobRecord {
        scan_id: column(row, "scan_id")?,
        vehicle_id: column(row, "vehicle_id")?,
        camera: column(row, "camera")?,
        status: status_column(row, "status")?,
        error: column(row, "error")?,
        created_at_ms: column(row, "created_at")?,
        updated_at_ms: column(row, "updated_at")?,
        camera_model: json_column(row, "camera_model_json", &job_id)?,
        initial_pose: json_column(row, "initial_pose_json", &job_id)?,
        frames: json_column(row, "frames_json", &job_id)?,
        image_blob_key: column(row, "image_blob_key")?,
        mesh,
        claimed_by: column(row, "claimed_by")?,
        claimed_by_name: column(row, "claimed_by_name")?,
        claim_expires_at_ms: column(row, "claim_expires_at")?,
        result,
        delivered_at_ms: column(row, "delivered_at")?,
        history: Vec::new(),
        job_id,
    })
}

/// A JSON column of job `job_id`, parsed.
fn json_column<T: serde::de::DeserializeOwned>(
    row: &AnyRow,
    name: &str,
    job_id: &str,
) -> anyhow::Result<T> {
    let text: String = column(row, name)?;
    serde_json::from_str(&text).with_context(|| format!("parsing '{name}' of job {job_id}"))
}

fn change_from_row(row: &AnyRow) -> anyhow::Result<StatusChange> {
    let at: i64 = column(row, "at")?;
    let status = status_column(row, "status")?;
    let detail: Option<String> = column(row, "detail")?;
    let event = match column::<Option<String>>(row, "event")? {
        Some(name) => {
            JobEvent::parse(&name).with_context(|| format!("unknown history event '{name}'"))?
        }
        // Written before events were recorded: a release was `ready` with this detail.
        None if status == JobStatus::Ready && detail.as_deref() == Some("released") => {
            JobEvent::Released
        }
        None => JobEvent::entering(status),
    };
    Ok(StatusChange {
        event,
        status,
        at: rfc3339_ms(at),
        detail,
    })
}
