//! The edit stream's WebSocket: its URL and subprotocols, each server frame handed to the
//! session, and a reconnect after every close (backing off while the server stays away, and
//! claiming the job again first).

use js_sys::Array;
use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use web_sys::{MessageEvent, WebSocket};
use xrcal_shared::protocol::ServerFrame;
use xrcal_shared::protocol::routes::{JobEndpoint, Route};

use crate::app::AppRef;
use crate::browser::sleep_ms;
use crate::net::Api;

/// The first reconnect comes this soon after a lost connection, milliseconds; later tries back
/// off to at most [`MAX_RECONNECT_DELAY_MS`] (a refused or unreachable server is not hammered).
const MIN_RECONNECT_DELAY_MS: i32 = 500;
const MAX_RECONNECT_DELAY_MS: i32 = 10_000;

/// The open socket, if any, and the reconnect schedule.
#[derive(Debug)]
pub struct EditSocket {
    socket: Option<WebSocket>,
    /// Set once a reconnect is scheduled, so only one is.
    reconnect_pending: bool,
    /// The wait before the next reconnect: doubles per failed try up to
    /// [`MAX_RECONNECT_DELAY_MS`], back to the minimum once the server sent its state.
    reconnect_delay_ms: i32,
    /// Connections opened so far.
    connections: u32,
}

impl Default for EditSocket {
    fn default() -> Self {
        Self {
            socket: None,
            reconnect_pending: false,
            reconnect_delay_ms: MIN_RECONNECT_DELAY_MS,
            connections: 0,
        }
    }
}

impl EditSocket {
    /// Writes `frames` in order, if a socket is open; stops at the first that fails.
    pub fn send(&self, frames: Vec<String>) {
        if let Some(socket) = &self.socket {
            for frame in frames {
                if socket.send_with_str(&frame).is_err() {
                    break;
                }
            }
        }
    }

    /// Closes the socket as a network failure would; its close handler reconnects.
    pub fn close(&self) {
        if let Some(socket) = &self.socket {
            let _ = socket.close();
        }
    }

    /// Connections opened so far.
    pub fn connections(&self) -> u32 {
        self.connections
    }
}

impl Api {
    /// The edit stream's URL (`ws(s)://…/jobs/{id}/session`).
    pub fn session_url(&self, job_id: &str) -> String {
        let ws_origin = if let Some(rest) = self.origin.strip_prefix("https://") {
            format!("wss://{rest}")
        } else if let Some(rest) = self.origin.strip_prefix("http://") {
            format!("ws://{rest}")
        } else {
            self.origin.clone()
        };
        format!(
            "{ws_origin}{}",
            Route::JobPart(job_id, JobEndpoint::Session).path()
        )
    }

    /// The subprotocols: `xrcal` and `bearer.<token>` (a browser cannot set headers on a
    /// WebSocket, and a token in the URL would land in access logs).
    pub fn session_protocols(&self) -> Array {
        let protocols = Array::new();
        protocols.push(&JsValue::from_str("xrcal"));
        protocols.push(&JsValue::from_str(&format!("bearer.{}", self.token)));
        protocols
    }
}

/// Opens the edit stream; on close it schedules a reconnect.
pub fn connect(app: &AppRef) -> Result<(), JsValue> {
    let (url, protocols) = {
        let this = app.borrow();
        (
            this.api.session_url(&this.job_id),
            this.api.session_protocols(),
        )
    };
    let socket = WebSocket::new_with_str_sequence(&url, &protocols)?;
    let on_message = on_message(app);
    socket.set_onmessage(Some(on_message.as_ref().unchecked_ref()));
    on_message.forget();
    let on_close = on_close(app, socket.clone());
    socket.set_onclose(Some(on_close.as_ref().unchecked_ref()));
    on_close.forget();
    let mut this = app.borrow_mut();
    this.socket.socket = Some(socket);
    this.socket.connections += 1;
    Ok(())
}

/// Hands each server frame to the session and writes what it makes due.
fn on_message(app: &AppRef) -> Closure<dyn FnMut(MessageEvent)> {
    let app = app.clone();
    Closure::<dyn FnMut(MessageEvent)>::new(move |event: MessageEvent| {
        let Some(text) = event.data().as_string() else {
            return;
        };
        let Ok(frame) = serde_json::from_str::<ServerFrame>(&text) else {
            return;
        };
        let mut this = app.borrow_mut();
        if matches!(frame, ServerFrame::State(_)) {
            this.socket.reconnect_delay_ms = MIN_RECONNECT_DELAY_MS;
        }
        this.calibration.on_server_frame(frame);
        this.pump();
    })
}

/// Marks the stream offline when `closed_socket` (still the current one) closes, and schedules
/// one reconnect after the current delay, doubling it.
fn on_close(app: &AppRef, closed_socket: WebSocket) -> Closure<dyn FnMut()> {
    let app = app.clone();
    Closure::<dyn FnMut()>::new(move || {
        let mut this = app.borrow_mut();
        // An old socket closing late must not take the current one down.
        let is_current = this.socket.socket.as_ref() == Some(&closed_socket);
        if !is_current {
            return;
        }
        this.calibration.stream.on_disconnected();
        this.socket.socket = None;
        if this.socket.reconnect_pending {
            return;
        }
        this.socket.reconnect_pending = true;
        let delay_ms = this.socket.reconnect_delay_ms;
        this.socket.reconnect_delay_ms = (delay_ms * 2).min(MAX_RECONNECT_DELAY_MS);
        drop(this);
        wasm_bindgen_futures::spawn_local(reconnect(app.clone(), delay_ms));
    })
}

/// After `delay_ms`, claims the job again and reopens the socket.
async fn reconnect(app: AppRef, delay_ms: i32) {
    sleep_ms(delay_ms).await;
    app.borrow_mut().socket.reconnect_pending = false;
    // The claim may be gone (its lease ran out while the device slept, or it was
    // released): claim again, which only renews a claim we still hold. If another
    // person holds it now, say so; the connection then fails and is retried.
    let (api, job_id) = {
        let this = app.borrow();
        (this.api.clone(), this.job_id.clone())
    };
    if let Err(error) = api
        .post(&Route::JobPart(&job_id, JobEndpoint::Claim).path(), None)
        .await
    {
        app.borrow_mut().calibration.last_error = error.as_string();
    }
    if let Err(error) = connect(&app) {
        app.borrow_mut().calibration.last_error = error.as_string();
    }
}
