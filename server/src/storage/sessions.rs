//! The durable edit logs of calibration sessions.

use anyhow::Context as _;
use xrcal_shared::protocol::{Edit, JobEvent, SessionModel};

use super::{AppendEdit, SessionLog, Store, column, to_i64, u64_column};

/// An edit as the log stores it. Resends are recognised by this text, so it must be the same
/// for the same edit every time (serde writes fields in declaration order).
fn edit_text(edit: &Edit) -> anyhow::Result<String> {
    serde_json::to_string(edit).context("serialising an edit")
}

impl Store {
    /// The job's session as stored: its latest snapshot (if one was stored) and every edit
    /// after it, by `seq` (empty before the first edit).
    pub async fn load_session(&self, job_id: &str) -> anyhow::Result<SessionLog> {
        let stored: Option<(Option<i64>, Option<String>)> =
            sqlx::query_as("SELECT snapshot_seq, snapshot_json FROM sessions WHERE job_id = $1")
                .bind(job_id)
                .fetch_optional(&self.pool)
                .await
                .with_context(|| format!("reading the snapshot of job {job_id}"))?;
        let snapshot = match stored {
            Some((Some(seq), Some(text))) => {
                let model: SessionModel = serde_json::from_str(&text)
                    .with_context(|| format!("parsing the snapshot of job {job_id}"))?;
                Some((
                    u64::try_from(seq).context("a negative snapshot seq")?,
                    model,
                ))
            }
            _ => None,
        };
        let after = snapshot.as_ref().map_or(0, |(seq, _)| *seq);
        let rows = sqlx::query(
            "SELECT seq, edit_json FROM session_edits WHERE job_id = $1 AND seq > $2 ORDER BY seq",
        )
        .bind(job_id)
        .bind(to_i64(after, "snapshot seq")?)
        .fetch_all(&self.pool)
        .await
        .with_context(|| format!("reading the session of job {job_id}"))?;
        let edits = rows
            .iter()
            .map(|row| {
                let seq = u64_column(row, "seq")?;
                let text: String = column(row, "edit_json")?;
                let edit = serde_json::from_str(&text)
                    .with_context(|| format!("parsing edit {seq} of job {job_id}"))?;
                Ok((seq, edit))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(SessionLog { snapshot, edits })
    }

    /// Stores `model` as the session's snapshot, unless a later one is stored already. The
    /// edits stay in the log (resends are checked against them); the snapshot only shortens
    /// what a rebuild reads.
    pub async fn save_session_snapshot(
        &self,
        job_id: &str,
        model: &SessionModel,
    ) -> anyhow::Result<()> {
        let text = serde_json::to_string(model).context("serialising a session snapshot")?;
        let seq = to_i64(model.last_seq(), "snapshot seq")?;
        let (_write_gate, mut tx) = self.begin_write().await?;
        sqlx::query(
            "UPDATE sessions SET snapshot_seq = $1, snapshot_json = $2 WHERE job_id = $3 \
             AND last_seq >= $1 AND (snapshot_seq IS NULL OR snapshot_seq < $1)",
        )
        .bind(seq)
        .bind(&text)
        .bind(job_id)
        .execute(&mut *tx)
        .await
        .with_context(|| format!("storing the snapshot of job {job_id}"))?;
        tx.commit()
            .await
            .with_context(|| format!("committing the snapshot of job {job_id}"))?;
        Ok(())
    }

    /// Stores edit `seq` of the job's session, atomically and durably (committed before this
    /// returns). Checked in this order, nothing written unless `Appended`:
    /// 1. the caller (`token_id`) must hold a live claim on the job at `now_ms`, else `NotHolder`
    ///    (also for an unknown job);
    /// 2. `seq <= last_seq`: a resend of the stored edit is `Duplicate`, a different edit under
    ///    that seq (from another connection) is `Conflict`;
    /// 3. `seq > last_seq + 1`: `Gap { expected: last_seq + 1 }`.
    pub async fn append_edit(
        &self,
        job_id: &str,
        token_id: &str,
        seq: u64,
        edit: &Edit,
        now_ms: i64,
    ) -> anyhow::Result<AppendEdit> {
        let edit_json = edit_text(edit)?;
        let seq_i64 = to_i64(seq, "edit seq")?;
        let (_write_gate, mut tx) = self.begin_write().await?;
        // The job row is locked first (PostgreSQL), which also serialises appends to one
        // session: the claim cannot change, and no other append can slip in, before commit.
        let claim = match self.read_claim(&mut tx, job_id).await? {
            Some(claim) if claim.is_held_by(token_id, now_ms) => claim,
            _ => return Ok(AppendEdit::NotHolder),
        };
        let last_seq: Option<i64> =
            sqlx::query_scalar("SELECT last_seq FROM sessions WHERE job_id = $1")
                .bind(job_id)
                .fetch_optional(&mut *tx)
                .await
                .with_context(|| format!("reading the last edit of job {job_id}"))?;
        let last_seq = u64::try_from(last_seq.unwrap_or(0))
            .with_context(|| format!("negative last_seq in the session of job {job_id}"))?;
        if seq <= last_seq {
            let stored = stored_edit(&mut *tx, job_id, seq_i64).await?;
            return Ok(if stored.as_deref() == Some(edit_json.as_str()) {
                AppendEdit::Duplicate
            } else {
                AppendEdit::Conflict { last_seq }
            });
        }
        if seq != last_seq + 1 {
            return Ok(AppendEdit::Gap {
                expected: last_seq + 1,
            });
        }
        sqlx::query(
            "INSERT INTO session_edits (job_id, seq, edit_json, token_id, at) \
             VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(job_id)
        .bind(seq_i64)
        .bind(&edit_json)
        .bind(token_id)
        .bind(now_ms)
        .execute(&mut *tx)
        .await
        .with_context(|| format!("storing edit {seq} of job {job_id}"))?;
        sqlx::query(
            "INSERT INTO sessions (job_id, last_seq, updated_at) VALUES ($1, $2, $3) \
             ON CONFLICT (job_id) DO UPDATE SET last_seq = excluded.last_seq, \
             updated_at = excluded.updated_at",
        )
        .bind(job_id)
        .bind(seq_i64)
        .bind(now_ms)
        .execute(&mut *tx)
        .await
        .with_context(|| format!("storing the session state of job {job_id}"))?;
        let answered = match edit {
            Edit::AcceptProposal { refine_id, .. } => Some((JobEvent::ProposalAccepted, refine_id)),
            Edit::RejectProposal { refine_id } => Some((JobEvent::ProposalRejected, refine_id)),
            _ => None,
        };
        if let Some((event, refine_id)) = answered {
            let detail = format!("{refine_id} by {}", claim.holder_label());
            Self::record_step(&mut tx, job_id, event, claim.status, now_ms, Some(&detail)).await?;
        }
        tx.commit()
            .await
            .with_context(|| format!("committing edit {seq} of job {job_id}"))?;
        Ok(AppendEdit::Appended)
    }

    /// Whether `edit` is what the session stored under `seq`: a resend of an edit that is
    /// durable already. `false` when another edit holds that seq, or none does yet.
    pub async fn is_stored_edit(
        &self,
        job_id: &str,
        seq: u64,
        edit: &Edit,
    ) -> anyhow::Result<bool> {
        let stored = stored_edit(&self.pool, job_id, to_i64(seq, "edit seq")?).await?;
        Ok(stored == Some(edit_text(edit)?))
    }
}

async fn stored_edit<'c>(
    executor: impl sqlx::Executor<'c, Database = sqlx::Any>,
    job_id: &str,
    seq: i64,
) -> anyhow::Result<Option<String>> {
    sqlx::query_scalar("SELECT edit_json FROM session_edits WHERE job_id = $1 AND seq = $2")
        .bind(job_id)
        .bind(seq)
        .fetch_optional(executor)
        .await
        .with_context(|| format!("reading edit {seq} of job {job_id}"))
}
