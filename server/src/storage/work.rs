//! The background work queue: items are claimed with a lease that the worker renews by
//! heartbeat; an item whose lease expired belongs to a dead worker and is claimed again.
//! Leases are compared with the callers' clocks (`now_ms`), so the processes sharing a
//! database need roughly synchronised clocks (a skew shortens or lengthens leases by as much).

use std::collections::HashMap;

use anyhow::Context as _;
use sqlx::{AnyConnection, AssertSqlSafe};

use super::{Backend, Store, WorkFailure, WorkItem, WorkState, column};

/// What a work item does. Each kind is stored as its `kind` name, the `subject` it works on,
/// and its own parameters as the JSON `payload` (none so far).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Work {
    /// Mesh a scan once for all its cameras and store each camera's image.
    MeshScan {
        /// The scan.
        scan_id: String,
    },
    /// Refine a session's pose (the request is the refinement's row).
    Refine {
        /// The refinement request.
        refine_id: String,
    },
}

/// A stored work item of a kind this build does not know.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown work kind '{kind}' (subject '{subject}')")]
pub struct UnknownWork {
    /// The stored kind.
    pub kind: String,
    /// The stored subject.
    pub subject: String,
}

impl Work {
    const MESH_SCAN: &str = "mesh";
    const REFINE: &str = "refine";

    /// The kind's name in the queue.
    pub fn kind(&self) -> &'static str {
        match self {
            Work::MeshScan { .. } => Self::MESH_SCAN,
            Work::Refine { .. } => Self::REFINE,
        }
    }

    /// What it works on (a scan id, a refinement id).
    pub fn subject(&self) -> &str {
        match self {
            Work::MeshScan { scan_id } => scan_id,
            Work::Refine { refine_id } => refine_id,
        }
    }

    /// Its parameters beyond the subject, JSON.
    fn payload_json(&self) -> &'static str {
        match self {
            Work::MeshScan { .. } | Work::Refine { .. } => "{}",
        }
    }

    /// Reads a stored item back.
    fn from_columns(kind: &str, subject: String, _payload: &str) -> Result<Work, UnknownWork> {
        match kind {
            Self::MESH_SCAN => Ok(Work::MeshScan { scan_id: subject }),
            Self::REFINE => Ok(Work::Refine { refine_id: subject }),
            _ => Err(UnknownWork {
                kind: kind.to_owned(),
                subject,
            }),
        }
    }
}

impl Store {
    /// Claims the next runnable item for `worker_id` (unique per worker process) until
    /// `now_ms + lease_ms`: a queued item whose `run_after` has come, or a running item whose
    /// lease expired; highest priority first, then oldest. One statement, so two workers never
    /// get the same item (PostgreSQL: `FOR UPDATE SKIP LOCKED`; SQLite: a single writer).
    /// Check [`WorkItem::is_exhausted`] before running it.
    pub async fn claim_work(
        &self,
        worker_id: &str,
        now_ms: i64,
        lease_ms: i64,
    ) -> anyhow::Result<Option<WorkItem>> {
        let skip_locked = match self.backend {
            Backend::Sqlite => "",
            Backend::Postgres => " FOR UPDATE SKIP LOCKED",
        };
        let sql = format!(
            "UPDATE work SET state = 'running', lease_owner = $1, lease_expires_at = $2, \
             attempts = attempts + 1, updated_at = $3 \
             WHERE id = (SELECT id FROM work \
                 WHERE (state = 'queued' AND run_after <= $3) \
                    OR (state = 'running' AND lease_expires_at <= $3) \
                 ORDER BY priority DESC, id LIMIT 1{skip_locked}) \
             RETURNING id, kind, subject, payload, attempts, max_attempts, run_after"
        );
        let row = sqlx::query(AssertSqlSafe(sql))
            .bind(worker_id)
            .bind(now_ms.saturating_add(lease_ms))
            .bind(now_ms)
            .fetch_optional(&self.pool)
            .await
            .with_context(|| format!("claiming work for {worker_id}"))?;
        let Some(row) = row else {
            return Ok(None);
        };
        let attempts: i64 = column(&row, "attempts")?;
        let max_attempts: i64 = column(&row, "max_attempts")?;
        let kind: String = column(&row, "kind")?;
        let payload: String = column(&row, "payload")?;
        Ok(Some(WorkItem {
            id: column(&row, "id")?,
            work: Work::from_columns(&kind, column(&row, "subject")?, &payload),
            attempts: i32::try_from(attempts).context("attempts out of range")?,
            max_attempts: i32::try_from(max_attempts).context("max_attempts out of range")?,
            due_at_ms: column(&row, "run_after")?,
        }))
    }

    /// Extends the caller's lease to `now_ms + lease_ms`. False when the lease was lost: another
    /// worker took the item over after the lease expired, or it is no longer running. A lease
    /// that expired but was not taken over is still the caller's.
    pub async fn heartbeat_work(
        &self,
        id: i64,
        worker_id: &str,
        now_ms: i64,
        lease_ms: i64,
    ) -> anyhow::Result<bool> {
        let done = sqlx::query(
            "UPDATE work SET lease_expires_at = $1, updated_at = $2 \
             WHERE id = $3 AND state = 'running' AND lease_owner = $4",
        )
        .bind(now_ms.saturating_add(lease_ms))
        .bind(now_ms)
        .bind(id)
        .bind(worker_id)
        .execute(&self.pool)
        .await
        .with_context(|| format!("renewing the lease on work item {id}"))?;
        Ok(done.rows_affected() == 1)
    }

    /// Marks the caller's item done. False when the caller lost the lease (the other worker's
    /// result counts).
    pub async fn complete_work(&self, id: i64, worker_id: &str) -> anyhow::Result<bool> {
        let done = sqlx::query(
            "UPDATE work SET state = 'done', lease_expires_at = NULL \
             WHERE id = $1 AND state = 'running' AND lease_owner = $2",
        )
        .bind(id)
        .bind(worker_id)
        .execute(&self.pool)
        .await
        .with_context(|| format!("completing work item {id}"))?;
        Ok(done.rows_affected() == 1)
    }

    /// Reports a failed attempt. With `retry_at_ms` and attempts left the item is queued again
    /// for that time ([`WorkFailure::Retrying`]); otherwise it is failed for good
    /// ([`WorkFailure::GaveUp`]). `error` is kept as the item's last error.
    pub async fn fail_work(
        &self,
        id: i64,
        worker_id: &str,
        error: &str,
        retry_at_ms: Option<i64>,
    ) -> anyhow::Result<WorkFailure> {
        let row = sqlx::query(
            "UPDATE work SET \
                 state = CASE WHEN $1 IS NOT NULL AND attempts < max_attempts \
                     THEN 'queued' ELSE 'failed' END, \
                 run_after = CASE WHEN $1 IS NOT NULL AND attempts < max_attempts \
                     THEN $1 ELSE run_after END, \
                 lease_expires_at = NULL, last_error = $2 \
             WHERE id = $3 AND state = 'running' AND lease_owner = $4 \
             RETURNING state",
        )
        .bind(retry_at_ms)
        .bind(error)
        .bind(id)
        .bind(worker_id)
        .fetch_optional(&self.pool)
        .await
        .with_context(|| format!("recording the failure of work item {id}"))?;
        let Some(row) = row else {
            return Ok(WorkFailure::LeaseLost);
        };
        let state: String = column(&row, "state")?;
        Ok(if state == WorkState::Queued.as_str() {
            WorkFailure::Retrying
        } else {
            WorkFailure::GaveUp
        })
    }

    /// Queues an item, runnable at once, and wakes the workers. Returns its id.
    pub async fn enqueue_work(
        &self,
        work: &Work,
        priority: i32,
        max_attempts: i32,
        now_ms: i64,
    ) -> anyhow::Result<i64> {
        let (_write_gate, mut tx) = self.begin_write().await?;
        let id = self
            .insert_work(&mut tx, work, priority, max_attempts, now_ms)
            .await?;
        tx.commit()
            .await
            .with_context(|| format!("committing {} work for {}", work.kind(), work.subject()))?;
        Ok(id)
    }

    /// Inserts a queued item, runnable at once, in the caller's transaction, and wakes the
    /// workers when it commits. Returns its id.
    pub(super) async fn insert_work(
        &self,
        conn: &mut AnyConnection,
        work: &Work,
        priority: i32,
        max_attempts: i32,
        now_ms: i64,
    ) -> anyhow::Result<i64> {
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO work (kind, subject, payload, priority, state, attempts, max_attempts, \
             run_after, created_at, updated_at) \
             VALUES ($1, $2, $3, $4, 'queued', 0, $5, $6, $6, $6) RETURNING id",
        )
        .bind(work.kind())
        .bind(work.subject())
        .bind(work.payload_json())
        .bind(i64::from(priority))
        .bind(i64::from(max_attempts))
        .bind(now_ms)
        .fetch_one(&mut *conn)
        .await
        .with_context(|| format!("queueing {} work for {}", work.kind(), work.subject()))?;
        self.notify_work(conn).await?;
        Ok(id)
    }

    /// When the worker should look again: the earliest `run_after` of a queued item or lease
    /// expiry of a running one, but never before `now_ms` (`Some(now_ms)`: something is due
    /// now). `None` when nothing is queued or running.
    pub async fn next_work_due(&self, now_ms: i64) -> anyhow::Result<Option<i64>> {
        let due: Option<i64> = sqlx::query_scalar(
            "SELECT MIN(CASE WHEN state = 'queued' THEN run_after ELSE lease_expires_at END) \
             FROM work WHERE state IN ('queued', 'running')",
        )
        .fetch_one(&self.pool)
        .await
        .context("finding the next due work")?;
        Ok(due.map(|t| t.max(now_ms)))
    }

    /// Items not finished yet (queued or running).
    pub async fn queue_depth(&self) -> anyhow::Result<i64> {
        sqlx::query_scalar("SELECT COUNT(*) FROM work WHERE state IN ('queued', 'running')")
            .fetch_one(&self.pool)
            .await
            .context("counting queued work")
    }

    /// How many items are in each state, every state listed (for metrics).
    pub async fn count_work_by_state(&self) -> anyhow::Result<Vec<(WorkState, i64)>> {
        let rows = sqlx::query("SELECT state, COUNT(*) AS n FROM work GROUP BY state")
            .fetch_all(&self.pool)
            .await
            .context("counting work by state")?;
        let mut counts: HashMap<WorkState, i64> = HashMap::new();
        for row in &rows {
            let state: String = column(row, "state")?;
            let state = WorkState::parse(&state)
                .with_context(|| format!("unknown work state '{state}'"))?;
            counts.insert(state, column(row, "n")?);
        }
        Ok(WorkState::ALL
            .into_iter()
            .map(|s| (s, counts.get(&s).copied().unwrap_or(0)))
            .collect())
    }
}
