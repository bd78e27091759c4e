//! Calibration sessions: the state rebuilt from the durable edit log, and each client frame
//! checked, stored and answered. The WebSocket itself is the HTTP layer's; this module decides
//! what each frame does and what goes back.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use xrcal_shared::protocol::{
    ClientFrame, Edit, ErrorBody, ErrorCode, SNAPSHOT_EVERY_EDITS, ServerFrame, SessionModel,
};

use super::claims::check_holder;
use super::{ApiResult, AppError, AppState};
use crate::auth::Principal;
use crate::clock::{millis, now_ms};
use crate::config::SessionConfig;
use crate::storage::{AppendEdit, JobRecord, RefinementState};

/// What a client is told when its claim is gone.
const CLAIM_LOST: &str = "the claim was lost; claim the job again";

/// Rebuilds a session's state: its latest snapshot, then the edits after it.
pub async fn load_model(state: &AppState, job: &JobRecord) -> anyhow::Result<SessionModel> {
    let log = state.store.load_session(&job.job_id).await?;
    let mut model = match log.snapshot {
        Some((_, model)) => model,
        None => SessionModel::new(job.initial_pose),
    };
    for (seq, edit) in log.edits {
        // The log holds only edits that were valid when written, so this cannot fail.
        model
            .apply(seq, &edit)
            .map_err(|e| anyhow::anyhow!("replaying edit {seq}: {e}"))?;
    }
    Ok(model)
}

/// The session as stored, for a connection whose copy went stale because another connection
/// of the same holder (a second device) wrote to it.
async fn reload_model(state: &AppState, job_id: &str) -> anyhow::Result<SessionModel> {
    let job = state
        .store
        .get_job(job_id)
        .await?
        .ok_or_else(|| anyhow::anyhow!("job {job_id} vanished"))?;
    load_model(state, &job).await
}

/// An error frame.
pub fn error_frame(code: ErrorCode, message: impl Into<String>) -> ServerFrame {
    ServerFrame::Error(ErrorBody {
        code,
        message: message.into(),
    })
}

/// What to send back for one client frame, and whether the connection ends after it.
#[derive(Debug, Default)]
pub struct Reply {
    /// In order.
    pub frames: Vec<ServerFrame>,
    /// Close after sending (the client must resynchronise or claim again).
    pub close: bool,
}

impl Reply {
    fn send(frame: ServerFrame) -> Self {
        Self {
            frames: vec![frame],
            close: false,
        }
    }

    /// An error frame, then (to resynchronise the client) the state when `model` is given.
    fn refuse(code: ErrorCode, message: impl Into<String>, model: Option<&SessionModel>) -> Self {
        let mut frames = vec![error_frame(code, message)];
        frames.extend(model.map(|m| ServerFrame::State(m.snapshot())));
        Self {
            frames,
            close: false,
        }
    }

    fn and_close(mut self) -> Self {
        self.close = true;
        self
    }
}

/// The open sessions of this process, counted by job and by token, so that one claim or one
/// token cannot open thousands of them (each holds a socket and answers every notification of
/// its job with a database query).
#[derive(Debug, Default)]
pub struct OpenSessions {
    counts: Mutex<SessionCounts>,
}

#[derive(Debug, Default)]
struct SessionCounts {
    by_job: HashMap<String, usize>,
    by_token: HashMap<String, usize>,
}

/// One open session's place in [`OpenSessions`], given back when it is dropped.
#[derive(Debug)]
pub struct SessionSlot {
    registry: Arc<OpenSessions>,
    job_id: String,
    token_id: String,
}

impl OpenSessions {
    fn counts(&self) -> std::sync::MutexGuard<'_, SessionCounts> {
        // A panic while counting leaves the counts as they were: still usable.
        self.counts
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Takes a slot for a session of `job_id` by `token_id`, or refuses with 429
    /// `too_many_sessions` when either is at its limit.
    pub fn open(
        self: &Arc<Self>,
        job_id: &str,
        token_id: &str,
        limits: &SessionConfig,
    ) -> ApiResult<SessionSlot> {
        let mut counts = self.counts();
        let of_job = counts.by_job.get(job_id).copied().unwrap_or(0);
        let of_token = counts.by_token.get(token_id).copied().unwrap_or(0);
        if of_job >= limits.max_per_job {
            return Err(AppError::new(
                ErrorCode::TooManySessions,
                format!(
                    "job {job_id} has {of_job} open sessions, the most this server allows; close \
                     one (another tab or device) and connect again"
                ),
            ));
        }
        if of_token >= limits.max_per_token {
            return Err(AppError::new(
                ErrorCode::TooManySessions,
                format!(
                    "this token has {of_token} open sessions, the most this server allows; close \
                     some and connect again"
                ),
            ));
        }
        *counts.by_job.entry(job_id.to_owned()).or_default() += 1;
        *counts.by_token.entry(token_id.to_owned()).or_default() += 1;
        Ok(SessionSlot {
            registry: Arc::clone(self),
            job_id: job_id.to_owned(),
            token_id: token_id.to_owned(),
        })
    }

    /// Open sessions of `job_id`.
    pub fn of_job(&self, job_id: &str) -> usize {
        self.counts().by_job.get(job_id).copied().unwrap_or(0)
    }
}

impl Drop for SessionSlot {
    fn drop(&mut self) {
        let mut guard = self.registry.counts();
        let counts = &mut *guard;
        for (map, key) in [
            (&mut counts.by_job, &self.job_id),
            (&mut counts.by_token, &self.token_id),
        ] {
            if let Some(n) = map.get_mut(key) {
                *n = n.saturating_sub(1);
                if *n == 0 {
                    map.remove(key);
                }
            }
        }
    }
}

/// One connection's view of a session: its copy of the state and its claim renewals.
#[derive(Debug)]
pub struct SessionEditor {
    state: AppState,
    principal: Principal,
    job_id: String,
    model: SessionModel,
    last_renewal: Instant,
    _slot: SessionSlot,
}

impl SessionEditor {
    /// Opens the session of `job` for `principal`, who must hold its live claim.
    pub async fn open(state: AppState, principal: Principal, job: &JobRecord) -> ApiResult<Self> {
        check_holder(job, &principal, now_ms())?;
        let slot = state
            .sessions
            .open(&job.job_id, &principal.token_id, &state.config.session)?;
        let model = load_model(&state, job).await?;
        Ok(Self {
            state,
            principal,
            job_id: job.job_id.clone(),
            model,
            last_renewal: Instant::now(),
            _slot: slot,
        })
    }

    /// The job.
    pub fn job_id(&self) -> &str {
        &self.job_id
    }

    /// The token the session was opened with.
    pub fn token_id(&self) -> &str {
        &self.principal.token_id
    }

    /// The state frame sent on connect.
    pub fn state_frame(&self) -> ServerFrame {
        ServerFrame::State(self.model.snapshot())
    }

    /// The answer to a binary frame.
    pub fn binary_frame() -> Reply {
        Reply::refuse(ErrorCode::BadFrame, "send edits as JSON text frames", None)
    }

    /// Handles one text frame: parses it, checks its `seq` and the edit, stores it durably,
    /// and answers `ack` (plus the state after `undo`/`redo`), or an error frame.
    pub async fn receive(&mut self, text: &str) -> anyhow::Result<Reply> {
        let frame: ClientFrame = match serde_json::from_str(text) {
            Ok(frame) => frame,
            Err(e) => {
                let message = format!("not an edit frame {{\"seq\", \"edit\"}}: {e}");
                return Ok(Reply::refuse(ErrorCode::BadFrame, message, None));
            }
        };
        let expected = self.model.last_seq() + 1;
        if frame.seq < expected {
            return self.resent(&frame).await;
        }
        if frame.seq > expected {
            let message = format!(
                "expected seq {expected}, got {}; resend from {expected}",
                frame.seq
            );
            return Ok(Reply::refuse(ErrorCode::SeqGap, message, Some(&self.model)));
        }
        if let Err(e) = self.model.check(&frame.edit) {
            let message = format!("edit {} refused: {e}; it used no seq", frame.seq);
            return Ok(Reply::refuse(
                ErrorCode::BadEdit,
                message,
                Some(&self.model),
            ));
        }
        if let Some(why) = self.unanswerable(&frame.edit).await? {
            let message = format!("edit {} refused: {why}; it used no seq", frame.seq);
            return Ok(Reply::refuse(
                ErrorCode::BadEdit,
                message,
                Some(&self.model),
            ));
        }
        if let Some(refused) = self.append(&frame).await? {
            return Ok(refused);
        }
        let mut reply = Reply::send(ServerFrame::Ack(frame.seq));
        if matches!(frame.edit, Edit::Undo {} | Edit::Redo {}) {
            // The client cannot undo by itself after a reload (a snapshot has no history).
            reply.frames.push(self.state_frame());
        }
        if !self.renew_claim_now_and_then().await? {
            // The edit is durable and acknowledged; the connection ends after it.
            reply
                .frames
                .push(error_frame(ErrorCode::NotHolder, CLAIM_LOST));
            reply.close = true;
        }
        Ok(reply)
    }

    /// Why a proposal edit cannot answer its refinement: none of this job's, not finished with
    /// a proposal, or (to accept) one that declined to move or a pose that is not exactly its
    /// proposal. `None` for every other edit.
    async fn unanswerable(&self, edit: &Edit) -> anyhow::Result<Option<String>> {
        let Some(refine_id) = edit.answered_refinement() else {
            return Ok(None);
        };
        let refinement = self.state.store.get_refinement(refine_id).await?;
        let Some(refinement) = refinement.filter(|r| r.job_id == self.job_id) else {
            return Ok(Some(format!("this job has no refinement '{refine_id}'")));
        };
        let Some(proposal) = refinement
            .proposal
            .filter(|_| refinement.state == RefinementState::Done)
        else {
            return Ok(Some(format!(
                "refinement {refine_id} is {} and has no proposal",
                refinement.state.as_str()
            )));
        };
        Ok(match edit {
            Edit::AcceptProposal {
                camera_from_lidar, ..
            } => {
                if let Some(reason) = &proposal.refused {
                    Some(format!(
                        "refinement {refine_id} declined to move ({reason}); there is nothing to accept"
                    ))
                } else if *camera_from_lidar != proposal.camera_from_lidar {
                    Some(format!(
                        "the pose is not refinement {refine_id}'s proposal; send its camera_from_lidar as it came"
                    ))
                } else {
                    None
                }
            }
            _ => None,
        })
    }

    /// A frame under a number the session holds: a resend after a reconnect is acknowledged
    /// again; another edit there means another connection wrote it.
    async fn resent(&mut self, frame: &ClientFrame) -> anyhow::Result<Reply> {
        if self
            .state
            .store
            .is_stored_edit(&self.job_id, frame.seq, &frame.edit)
            .await?
        {
            return Ok(Reply::send(ServerFrame::Ack(frame.seq)));
        }
        self.model = reload_model(&self.state, &self.job_id).await?;
        let message = conflict_message(frame.seq, self.model.last_seq());
        Ok(Reply::refuse(ErrorCode::SeqConflict, message, Some(&self.model)).and_close())
    }

    /// Stores the checked edit and applies it; `Some` refusal when the store says no.
    async fn append(&mut self, frame: &ClientFrame) -> anyhow::Result<Option<Reply>> {
        let mut next = self.model.clone();
        next.apply(frame.seq, &frame.edit)?;
        let outcome = self
            .state
            .store
            .append_edit(
                &self.job_id,
                &self.principal.token_id,
                frame.seq,
                &frame.edit,
                now_ms(),
            )
            .await?;
        Ok(match outcome {
            AppendEdit::Appended => {
                self.model = next;
                if frame.seq.is_multiple_of(SNAPSHOT_EVERY_EDITS)
                    && let Err(e) = self
                        .state
                        .store
                        .save_session_snapshot(&self.job_id, &self.model)
                        .await
                {
                    // The edit is durable; without the snapshot a rebuild reads a longer tail.
                    tracing::warn!(job_id = %self.job_id, error = format!("{e:#}"), "could not store a session snapshot");
                }
                None
            }
            AppendEdit::Duplicate => None,
            AppendEdit::Gap { expected } => {
                // Another connection of the same holder wrote meanwhile: resynchronise.
                self.model = reload_model(&self.state, &self.job_id).await?;
                let message = format!("expected seq {expected}");
                Some(Reply::refuse(ErrorCode::SeqGap, message, Some(&self.model)))
            }
            AppendEdit::Conflict { last_seq } => {
                // Frames already on the way follow the refused one's numbering: close, so the
                // client renumbers all of them after the state (docs/api.md).
                self.model = reload_model(&self.state, &self.job_id).await?;
                let message = conflict_message(frame.seq, last_seq);
                Some(Reply::refuse(ErrorCode::SeqConflict, message, Some(&self.model)).and_close())
            }
            AppendEdit::NotHolder => {
                Some(Reply::refuse(ErrorCode::NotHolder, CLAIM_LOST, None).and_close())
            }
        })
    }

    /// Edits renew the claim, at most every quarter lease. False when the claim is gone.
    async fn renew_claim_now_and_then(&mut self) -> anyhow::Result<bool> {
        let lease_ms = millis(self.state.config.session.claim_lease);
        if millis(self.last_renewal.elapsed()) <= lease_ms / 4 {
            return Ok(true);
        }
        let renewed = self
            .state
            .store
            .renew_claim(&self.job_id, &self.principal.token_id, now_ms(), lease_ms)
            .await?;
        if renewed {
            self.last_renewal = Instant::now();
        }
        Ok(renewed)
    }
}

fn conflict_message(seq: u64, last_seq: u64) -> String {
    format!(
        "seq {seq} holds another edit (written by another connection of this claim); \
         renumber your unacknowledged edits from {} and send them again",
        last_seq + 1
    )
}
