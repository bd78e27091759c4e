//! `GET /jobs/{id}/session`: the WebSocket edit stream. The socket carries frames both ways;
//! what each client frame does is `service::sessions::SessionEditor`'s (each edit durable before
//! its `ack`; the state on connect, so a client that reconnects resends only edits after
//! `last_seq`), and finished refinements reach the session through
//! `service::refinements::ProposalFeed`.

use std::time::Duration;

use axum::extract::State;
use axum::extract::ws::{
    CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code,
    rejection::WebSocketUpgradeRejection,
};
use axum::http::{HeaderMap, header};
use axum::response::Response;
use futures::{Sink, SinkExt, Stream, StreamExt};
use tokio::sync::broadcast::error::RecvError;
use xrcal_shared::protocol::{ErrorCode, ServerFrame};

use super::extract::ApiPath;
use crate::auth::{Principal, still_valid};
use crate::clock::now_ms;
use crate::service::access::{CALIBRATORS, job_for_role};
use crate::service::refinements::ProposalFeed;
use crate::service::sessions::{SessionEditor, error_frame};
use crate::service::{ApiResult, AppError, AppState};

/// The subprotocol the browser client offers next to its `bearer.<token>`.
pub const SUBPROTOCOL: &str = "xrcal";

/// Largest frame accepted from a client.
const MAX_FRAME_BYTES: usize = 64 << 10;

/// How often a session looks for a finished refinement when no notification came (one missed
/// across processes while the database listener reconnected), and checks that its token was
/// not revoked and did not expire (it then ends with the error `unauthorized`).
const PROPOSAL_POLL: Duration = Duration::from_secs(5);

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
    headers: HeaderMap,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> ApiResult<Response> {
    check_origin(&headers, &state.config.http.allowed_origins)?;
    let job = job_for_role(
        &state,
        &principal,
        &job_id,
        CALIBRATORS,
        "open calibration sessions",
    )
    .await?;
    let upgrade =
        upgrade.map_err(|e| AppError::new(ErrorCode::WebsocketRequired, e.body_text()))?;
    let editor = SessionEditor::open(state.clone(), principal, &job).await?;
    Ok(upgrade
        .protocols([SUBPROTOCOL])
        .max_message_size(MAX_FRAME_BYTES)
        .on_upgrade(move |socket: WebSocket| async move {
            if let Err(e) = run_session(socket, state, editor).await {
                tracing::warn!(error = format!("{e:#}"), "session ended with an error");
            }
        }))
}

/// A browser names the page that opens a WebSocket in `Origin`, and the browser does not stop
/// a page of another site from opening one (with the token it holds, where a token is stored
/// for that page): only this server's own pages, and origins the operator lists, may open
/// sessions. Clients that are not browsers send no `Origin`.
fn check_origin(headers: &HeaderMap, allowed: &[String]) -> ApiResult<()> {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return Ok(());
    };
    let origin = origin.to_str().unwrap_or("");
    let host = headers
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let origin_host = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"));
    let is_same_origin = !host.is_empty() && origin_host == Some(host);
    if is_same_origin || allowed.iter().any(|a| a == origin) {
        Ok(())
    } else {
        Err(AppError::new(
            ErrorCode::Forbidden,
            format!(
                "a page from {origin} may not open sessions on this server; use its own pages, or \
                 ask the operator to allow that origin (XRCAL_ALLOWED_ORIGINS)"
            ),
        ))
    }
}

async fn send<S>(socket: &mut S, frame: &ServerFrame) -> anyhow::Result<()>
where
    S: Sink<Message, Error = axum::Error> + Unpin,
{
    socket
        .send(Message::Text(serde_json::to_string(frame)?.into()))
        .await?;
    Ok(())
}

/// Sends a finished refinement's frame, when there is a new one.
async fn push_proposal<S>(
    socket: &mut S,
    proposals: &mut ProposalFeed,
    state: &AppState,
    job_id: &str,
) -> anyhow::Result<()>
where
    S: Sink<Message, Error = axum::Error> + Unpin,
{
    if let Some(frame) = proposals.next_frame(state, job_id).await? {
        send(socket, &frame).await?;
    }
    Ok(())
}

/// The session loop, generic over the socket so tests can drive it with channels: client
/// frames go to the editor and its replies back; job notifications and a slow poll bring
/// finished refinements.
pub(crate) async fn run_session<S>(
    mut socket: S,
    state: AppState,
    mut editor: SessionEditor,
) -> anyhow::Result<()>
where
    S: Stream<Item = Result<Message, axum::Error>> + Sink<Message, Error = axum::Error> + Unpin,
{
    let job_id = editor.job_id().to_owned();
    // Subscribe before the first look, so a proposal finished in between is not missed.
    let mut changes = state.notifier.subscribe_jobs();
    send(&mut socket, &editor.state_frame()).await?;
    let mut proposals = ProposalFeed::default();
    push_proposal(&mut socket, &mut proposals, &state, &job_id).await?;
    let mut proposal_poll = tokio::time::interval(PROPOSAL_POLL);
    proposal_poll.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        let message = tokio::select! {
            message = socket.next() => message,
            change = changes.recv() => {
                let is_ours = match change {
                    Ok(id) => id == job_id || id == "*",
                    Err(RecvError::Lagged(_)) => true,
                    // The notifier lives as long as the state this loop holds; if it ever
                    // closed, looping on it would spin.
                    Err(RecvError::Closed) => anyhow::bail!("the job notifier closed"),
                };
                if is_ours {
                    push_proposal(&mut socket, &mut proposals, &state, &job_id).await?;
                }
                continue;
            }
            _ = proposal_poll.tick() => {
                if let Err(refusal) = still_valid(&state.store, editor.token_id(), now_ms()).await? {
                    let frame = error_frame(ErrorCode::Unauthorized, refusal.message());
                    send(&mut socket, &frame).await?;
                    return close(&mut socket, close_code::POLICY, "token no longer valid").await;
                }
                push_proposal(&mut socket, &mut proposals, &state, &job_id).await?;
                continue;
            }
        };
        let Some(message) = message else { break };
        let reply = match message? {
            Message::Text(body) => match editor.receive(body.as_str()).await {
                Ok(reply) => reply,
                Err(failure) => {
                    // Logged once here; the client reads the code (storage full, database
                    // unreachable, a failure) and keeps its unacknowledged edits to resend.
                    let error = AppError::internal(&failure);
                    let frame = error_frame(error.code(), error.body().message);
                    send(&mut socket, &frame).await?;
                    return close(&mut socket, close_code::ERROR, "the server failed").await;
                }
            },
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) => continue,
            Message::Binary(_) => SessionEditor::binary_frame(),
        };
        for frame in &reply.frames {
            send(&mut socket, frame).await?;
        }
        if reply.close {
            // The error frame before says why and what to do.
            return close(&mut socket, close_code::NORMAL, "see the error frame").await;
        }
    }
    Ok(())
}

/// Ends a connection the server gives up with a Close frame, so the client reads a code and a
/// reason instead of an abnormal closure (1006).
async fn close<S>(socket: &mut S, code: u16, reason: &'static str) -> anyhow::Result<()>
where
    S: Sink<Message, Error = axum::Error> + Unpin,
{
    let frame = CloseFrame {
        code,
        reason: reason.into(),
    };
    // The client may be gone already; there is nothing left to tell it then.
    let _ = socket.send(Message::Close(Some(frame))).await;
    Ok(())
}
