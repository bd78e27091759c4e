//! `GET /jobs/{id}/session`: the WebSocket edit stream. Each edit is written durably before its
//! `ack`; on connect the current state is sent, so a client that reconnects resends only edits
//! after `last_seq`.

use std::time::{Duration, Instant};

use axum::extract::State;
use axum::extract::ws::{
    Message, WebSocket, WebSocketUpgrade, rejection::WebSocketUpgradeRejection,
};
use axum::http::StatusCode;
use axum::response::Response;
use futures::{Sink, SinkExt, Stream, StreamExt};
use xrcal_shared::pose::PoseMatrix;
use xrcal_shared::protocol::{ClientFrame, Edit, ErrorBody, Proposal, ServerFrame, SessionModel};

use super::error::{ApiResult, AppError};
use super::extract::ApiPath;
use super::jobs::job_for_role;
use super::{AppState, millis, now_ms};
use crate::auth::Principal;
use crate::storage::{AppendEdit, JobRecord, RefinementState, Role};

/// The subprotocol the browser client offers next to its `bearer.<token>`.
pub const SUBPROTOCOL: &str = "xrcal";

/// Largest frame accepted from a client.
const MAX_FRAME_BYTES: usize = 64 << 10;

/// Checks that `principal` holds the job's live claim.
pub(crate) fn check_holder(job: &JobRecord, principal: &Principal, now: i64) -> ApiResult<()> {
    let holds = job.claimed_by.as_deref() == Some(principal.token_id.as_str())
        && job.claim_expires_at_ms.is_some_and(|t| t > now);
    if holds {
        Ok(())
    } else {
        Err(AppError::conflict(
            "not_holder",
            "claim the job first (POST /api/v1/jobs/{id}/claim); your claim may have expired",
        ))
    }
}

/// Rebuilds a session's state from its durable edit log.
pub(crate) async fn load_model(state: &AppState, job: &JobRecord) -> anyhow::Result<SessionModel> {
    let initial: PoseMatrix = serde_json::from_str(&job.initial_pose_json)?;
    let mut model = SessionModel::new(initial);
    for (seq, edit_json) in state.store.load_session(&job.job_id).await?.edits {
        let edit: Edit = serde_json::from_str(&edit_json)?;
        // The log holds only edits that were valid when written, so this cannot fail.
        model
            .apply(seq, &edit)
            .map_err(|e| anyhow::anyhow!("replaying edit {seq}: {e}"))?;
    }
    Ok(model)
}

/// Opens the edit stream of a claimed job.
#[utoipa::path(get, path = "/jobs/{id}/session", tag = "calibration", params(("id" = String, Path)),
    responses(
        (status = 101, description = "WebSocket: client {\"seq\",\"edit\"}; server {\"state\"}, {\"ack\"}, {\"proposal\"}, {\"error\"}"),
        (status = 409, description = "not the claim holder"),
    ))]
pub async fn session(
    State(state): State<AppState>,
    principal: Principal,
    ApiPath(job_id): ApiPath<String>,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> ApiResult<Response> {
    let job = job_for_role(
        &state,
        &principal,
        &job_id,
        &[Role::Staff, Role::Admin],
        "open calibration sessions",
    )
    .await?;
    let upgrade = upgrade.map_err(|e| {
        AppError::new(
            StatusCode::UPGRADE_REQUIRED,
            "websocket_required",
            e.body_text(),
        )
    })?;
    check_holder(&job, &principal, now_ms())?;
    let model = load_model(&state, &job).await?;
    Ok(upgrade
        .protocols([SUBPROTOCOL])
        .max_message_size(MAX_FRAME_BYTES)
        .on_upgrade(move |socket: WebSocket| async move {
            if let Err(e) = run_session(socket, state, principal, job_id, model).await {
                tracing::warn!(error = format!("{e:#}"), "session ended with an error");
            }
        }))
}

fn text(frame: &ServerFrame) -> anyhow::Result<Message> {
    Ok(Message::Text(serde_json::to_string(frame)?.into()))
}

fn error_frame(code: &str, message: impl Into<String>) -> ServerFrame {
    ServerFrame::Error(ErrorBody {
        code: code.to_owned(),
        message: message.into(),
    })
}

/// How often a session looks for a finished refinement when no notification came (one missed
/// across processes while the database listener reconnected).
const PROPOSAL_POLL: Duration = Duration::from_secs(5);

/// Sends each finished refinement of the job to the session once: a proposal, or an error frame
/// when it could not run.
#[derive(Debug, Default)]
struct ProposalFeed {
    last_sent: Option<String>,
}

impl ProposalFeed {
    async fn push_new<S>(
        &mut self,
        socket: &mut S,
        state: &AppState,
        job_id: &str,
    ) -> anyhow::Result<()>
    where
        S: Sink<Message, Error = axum::Error> + Unpin,
    {
        let Some(row) = state.store.pending_refinement(job_id).await? else {
            return Ok(());
        };
        if self.last_sent.as_deref() == Some(row.refine_id.as_str()) {
            return Ok(());
        }
        let frame = match (row.state, &row.proposal_json) {
            (RefinementState::Done, Some(json)) => {
                ServerFrame::Proposal(Box::new(serde_json::from_str::<Proposal>(json)?))
            }
            _ => error_frame(
                "refine_failed",
                format!(
                    "refinement {} did not run: {}; ask again, or go on by hand",
                    row.refine_id,
                    row.error.as_deref().unwrap_or("unknown error")
                ),
            ),
        };
        socket.send(text(&frame)?).await?;
        self.last_sent = Some(row.refine_id);
        Ok(())
    }
}

/// What a client is told when its claim is gone.
const CLAIM_LOST: &str = "the claim was lost; claim the job again";

/// Sends an error frame, then (to resynchronise the client) the state when `model` is given.
async fn refuse<S>(
    socket: &mut S,
    code: &str,
    message: impl Into<String>,
    model: Option<&SessionModel>,
) -> anyhow::Result<()>
where
    S: Sink<Message, Error = axum::Error> + Unpin,
{
    socket.send(text(&error_frame(code, message))?).await?;
    if let Some(model) = model {
        socket
            .send(text(&ServerFrame::State(model.snapshot()))?)
            .await?;
    }
    Ok(())
}

/// The session loop, generic over the socket so tests can drive it with channels.
pub(crate) async fn run_session<S>(
    mut socket: S,
    state: AppState,
    principal: Principal,
    job_id: String,
    mut model: SessionModel,
) -> anyhow::Result<()>
where
    S: Stream<Item = Result<Message, axum::Error>> + Sink<Message, Error = axum::Error> + Unpin,
{
    // Subscribe before the first look, so a proposal finished in between is not missed.
    let mut changes = state.notifier.subscribe_jobs();
    socket
        .send(text(&ServerFrame::State(model.snapshot()))?)
        .await?;
    let mut proposals = ProposalFeed::default();
    proposals.push_new(&mut socket, &state, &job_id).await?;
    let mut proposal_poll = tokio::time::interval(PROPOSAL_POLL);
    proposal_poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let lease_ms = millis(state.config.session.claim_lease);
    let mut last_renewal = Instant::now();
    loop {
        let message = tokio::select! {
            message = socket.next() => message,
            change = changes.recv() => {
                let is_ours = match change {
                    Ok(id) => id == job_id || id == "*",
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => true,
                    // The notifier lives as long as the state this loop holds; if it ever
                    // closed, looping on it would spin.
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => {
                        anyhow::bail!("the job notifier closed")
                    }
                };
                if is_ours {
                    proposals.push_new(&mut socket, &state, &job_id).await?;
                }
                continue;
            }
            _ = proposal_poll.tick() => {
                proposals.push_new(&mut socket, &state, &job_id).await?;
                continue;
            }
        };
        let Some(message) = message else { break };
        let body = match message? {
            Message::Text(body) => body,
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) => continue,
            Message::Binary(_) => {
                refuse(
                    &mut socket,
                    "bad_frame",
                    "send edits as JSON text frames",
                    None,
                )
                .await?;
                continue;
            }
        };
        let frame: ClientFrame = match serde_json::from_str(body.as_str()) {
            Ok(frame) => frame,
            Err(e) => {
                let message = format!("not an edit frame {{\"seq\", \"edit\"}}: {e}");
                refuse(&mut socket, "bad_frame", message, None).await?;
                continue;
            }
        };
        let expected = model.last_seq() + 1;
        if frame.seq < expected {
            let edit_json = serde_json::to_string(&frame.edit)?;
            if state
                .store
                .is_stored_edit(&job_id, frame.seq, &edit_json)
                .await?
            {
                // A resend after a reconnect: it is durable already.
                socket.send(text(&ServerFrame::Ack(frame.seq))?).await?;
            } else {
                model = reload_model(&state, &job_id).await?;
                let message = conflict_message(frame.seq, model.last_seq());
                refuse(&mut socket, "seq_conflict", message, Some(&model)).await?;
                break;
            }
            continue;
        }
        if frame.seq > expected {
            let message = format!(
                "expected seq {expected}, got {}; resend from {expected}",
                frame.seq
            );
            refuse(&mut socket, "seq_gap", message, Some(&model)).await?;
            continue;
        }
        if let Err(e) = model.check(&frame.edit) {
            let message = format!("edit {} refused: {e}; it used no seq", frame.seq);
            refuse(&mut socket, "bad_edit", message, Some(&model)).await?;
            continue;
        }
        let mut next = model.clone();
        next.apply(frame.seq, &frame.edit)?;
        let edit_json = serde_json::to_string(&frame.edit)?;
        let snapshot_json = serde_json::to_string(&next.snapshot())?;
        match state
            .store
            .append_edit(
                &job_id,
                &principal.token_id,
                frame.seq,
                &edit_json,
                &snapshot_json,
                now_ms(),
            )
            .await?
        {
            AppendEdit::Appended => model = next,
            AppendEdit::Duplicate => {}
            AppendEdit::Gap { expected } => {
                // Another connection of the same holder wrote meanwhile: resynchronise.
                model = reload_model(&state, &job_id).await?;
                let message = format!("expected seq {expected}");
                refuse(&mut socket, "seq_gap", message, Some(&model)).await?;
                continue;
            }
            AppendEdit::Conflict { last_seq } => {
                // Frames already on the way follow the refused one's numbering: close, so the
                // client renumbers all of them after the state (INTERFACES.md).
                model = reload_model(&state, &job_id).await?;
                let message = conflict_message(frame.seq, last_seq);
                refuse(&mut socket, "seq_conflict", message, Some(&model)).await?;
                break;
            }
            AppendEdit::NotHolder => {
                refuse(&mut socket, "not_holder", CLAIM_LOST, None).await?;
                break;
            }
        }
        socket.send(text(&ServerFrame::Ack(frame.seq))?).await?;
        if matches!(frame.edit, Edit::Undo {} | Edit::Redo {}) {
            // The client cannot undo by itself after a reload (a snapshot has no history).
            socket
                .send(text(&ServerFrame::State(model.snapshot()))?)
                .await?;
        }
        if last_renewal.elapsed().as_millis() as i64 > lease_ms / 4 {
            if !state
                .store
                .renew_claim(&job_id, &principal.token_id, now_ms(), lease_ms)
                .await?
            {
                refuse(&mut socket, "not_holder", CLAIM_LOST, None).await?;
                break;
            }
            last_renewal = Instant::now();
        }
    }
    Ok(())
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

fn conflict_message(seq: u64, last_seq: u64) -> String {
    format!(
        "seq {seq} holds another edit (written by another connection of this claim); \
         renumber your unacknowledged edits from {} and send them again",
        last_seq + 1
    )
}
