//! Automatic refinement requests: queued together with their work item, finished by a worker
//! with a proposal (or a failure), read by the session that shows it.

use anyhow::Context as _;

use xrcal_shared::protocol::{JobEvent, Proposal};

use super::{RefineRequest, RefinementRecord, RefinementState, Store, Work, column};

/// Attempts for one refinement (it is cheap to ask again).
const REFINE_MAX_ATTEMPTS: i32 = 3;

/// Refinement runs ahead of meshing: a person is waiting for it.
const REFINE_PRIORITY: i32 = 10;

impl Store {
    /// Records a refinement request of `job_id` by `token_id` and queues its work item, in one
    /// transaction (a request is never stored without its work, nor work without its request).
    pub async fn queue_refinement(
        &self,
        refine_id: &str,
        job_id: &str,
        token_id: &str,
        request: &RefineRequest,
        now_ms: i64,
    ) -> anyhow::Result<()> {
        let request_json = serde_json::to_string(request).context("serialising a request")?;
        let (_write_gate, mut tx) = self.begin_write().await?;
        let claim = self
            .read_claim(&mut tx, job_id)
            .await?
            .with_context(|| format!("job {job_id} vanished while refinement was asked"))?;
        let detail = format!("{refine_id} by {}", claim.holder_label());
        Self::record_step(
            &mut tx,
            job_id,
            JobEvent::RefinementRequested,
            claim.status,
            now_ms,
            Some(&detail),
        )
        .await?;
        sqlx::query(
            "INSERT INTO refinements (refine_id, job_id, token_id, state, request_json, created_at) \
             VALUES ($1, $2, $3, 'queued', $4, $5)",
        )
        .bind(refine_id)
        .bind(job_id)
        .bind(token_id)
        .bind(&request_json)
        .bind(now_ms)
        .execute(&mut *tx)
        .await
        .with_context(|| format!("recording refinement {refine_id} of job {job_id}"))?;
        let work = Work::Refine {
            refine_id: refine_id.to_owned(),
        };
        self.insert_work(&mut tx, &work, REFINE_PRIORITY, REFINE_MAX_ATTEMPTS, now_ms)
            .await?;
        tx.commit()
            .await
            .with_context(|| format!("committing refinement {refine_id}"))?;
        Ok(())
    }

    /// One refinement request.
    pub async fn get_refinement(
        &self,
        refine_id: &str,
    ) -> anyhow::Result<Option<RefinementRecord>> {
        let row = sqlx::query(
            "SELECT refine_id, job_id, token_id, state, request_json, proposal_json, error, \
             created_at, finished_at FROM refinements WHERE refine_id = $1",
        )
        .bind(refine_id)
        .fetch_optional(&self.pool)
        .await
        .with_context(|| format!("reading refinement {refine_id}"))?;
        row.as_ref().map(refinement_from_row).transpose()
    }

    /// The job's most recently finished refinement, when it finished after the session's last
    /// edit (an older one was seen already, or overtaken by the person's own edits).
    pub async fn pending_refinement(
        &self,
        job_id: &str,
    ) -> anyhow::Result<Option<RefinementRecord>> {
        let row = sqlx::query(
            "SELECT refine_id, job_id, token_id, state, request_json, proposal_json, error, \
             created_at, finished_at FROM refinements \
             WHERE job_id = $1 AND state <> 'queued' AND finished_at > COALESCE( \
                 (SELECT MAX(at) FROM session_edits WHERE job_id = $1), -1) \
             ORDER BY finished_at DESC, refine_id DESC LIMIT 1",
        )
        .bind(job_id)
        .fetch_optional(&self.pool)
        .await
        .with_context(|| format!("reading the pending refinement of job {job_id}"))?;
        row.as_ref().map(refinement_from_row).transpose()
    }

    /// Stores the outcome of a queued refinement (`Ok(proposal)` or `Err(message)`) and
    /// announces a change of its job. `false` when it was finished already (a worker that lost
    /// its lease and finished late).
    pub async fn finish_refinement(
        &self,
        refine_id: &str,
        outcome: Result<&Proposal, &str>,
        now_ms: i64,
    ) -> anyhow::Result<bool> {
        let detail = match outcome {
            Ok(proposal) => proposal_summary(proposal),
            Err(message) => format!("{refine_id}: {message}"),
        };
        let event = match outcome {
            Ok(_) => JobEvent::RefinementProposed,
            Err(_) => JobEvent::RefinementFailed,
        };
        let (state, proposal, error) = match outcome {
            Ok(proposal) => (
                RefinementState::Done,
                Some(serde_json::to_string(proposal).context("serialising a proposal")?),
                None,
            ),
            Err(message) => (RefinementState::Failed, None, Some(message)),
        };
        let (_write_gate, mut tx) = self.begin_write().await?;
        let job_id: Option<String> = sqlx::query_scalar(
            "UPDATE refinements SET state = $2, proposal_json = $3, error = $4, finished_at = $5 \
             WHERE refine_id = $1 AND state = 'queued' RETURNING job_id",
        )
        .bind(refine_id)
        .bind(state.as_str())
        .bind(proposal)
        .bind(error)
        .bind(now_ms)
        .fetch_optional(&mut *tx)
        .await
        .with_context(|| format!("finishing refinement {refine_id}"))?;
        let Some(job_id) = job_id else {
            return Ok(false);
        };
        let status = self
            .read_claim(&mut tx, &job_id)
            .await?
            .with_context(|| format!("job {job_id} of refinement {refine_id} vanished"))?
            .status;
        Self::record_step(&mut tx, &job_id, event, status, now_ms, Some(&detail)).await?;
        self.notify_job(&mut tx, &job_id).await?;
        tx.commit()
            .await
            .with_context(|| format!("committing refinement {refine_id}"))?;
        Ok(true)
    }
}

/// A proposal in one line of history: its uncertainty and costs, or why it declined.
fn proposal_summary(proposal: &Proposal) -> String {
    match &proposal.refused {
        Some(reason) => format!("{} declined to move: {reason}", proposal.refine_id),
        None => format!(
            "{}: ±{:.2}° / ±{:.1} cm, cost {:.1} → {:.1}",
            proposal.refine_id,
            proposal.uncertainty.rotation_deg,
            proposal.uncertainty.translation_m * 100.0,
            proposal.cost_initial,
            proposal.cost_final
        ),
    }
}

fn refinement_from_row(row: &sqlx::any::AnyRow) -> anyhow::Result<RefinementRecord> {
    let state: String = column(row, "state")?;
    let refine_id: String = column(row, "refine_id")?;
    let request_json: String = column(row, "request_json")?;
    let proposal_json: Option<String> = column(row, "proposal_json")?;
    Ok(RefinementRecord {
        request: serde_json::from_str(&request_json)
            .with_context(|| format!("parsing the request of refinement {refine_id}"))?,
        proposal: proposal_json
            .map(|json| serde_json::from_str(&json))
            .transpose()
            .with_context(|| format!("parsing the proposal of refinement {refine_id}"))?,
        refine_id,
        job_id: column(row, "job_id")?,
        token_id: column(row, "token_id")?,
        state: RefinementState::parse(&state)
            .with_context(|| format!("unknown refinement state '{state}'"))?,
        error: column(row, "error")?,
        created_at_ms: column(row, "created_at")?,
        finished_at_ms: column(row, "finished_at")?,
    })
}
