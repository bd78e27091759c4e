//! HTTP calls of the client (`fetch` with the bearer token) and the WebSocket URL and
//! subprotocols of the edit stream.

use js_sys::{Array, Uint8Array};
use wasm_bindgen::{JsCast as _, JsValue};
use wasm_bindgen_futures::JsFuture;
use web_sys::{Request, RequestInit, Response};

/// The API's prefix (INTERFACES.md).
pub const API_PREFIX: &str = "/api/v1";

/// Where the service is and who is asking.
#[derive(Debug, Clone)]
pub struct Api {
    /// `http(s)://host:port`, no trailing slash.
    pub origin: String,
    /// The staff token (never logged).
    pub token: String,
}

/// An HTTP error the server explained (`{"error": {"code", "message"}}`), or a network failure.
fn error_text(status: u16, body: &str) -> String {
    let parsed: Option<xrcal_shared::protocol::ApiError> = serde_json::from_str(body).ok();
    match parsed {
        Some(error) => format!("{status} {}: {}", error.error.code, error.error.message),
        None => format!(
            "HTTP {status}: {}",
            body.chars().take(200).collect::<String>()
        ),
    }
}

impl Api {
    fn url(&self, path: &str) -> String {
        format!("{}{API_PREFIX}{path}", self.origin)
    }

    async fn request(
        &self,
        method: &str,
        path: &str,
        body: Option<&str>,
    ) -> Result<Response, JsValue> {
        let init = RequestInit::new();
        init.set_method(method);
        if let Some(body) = body {
            init.set_body(&JsValue::from_str(body));
        }
        let request = Request::new_with_str_and_init(&self.url(path), &init)?;
        request
            .headers()
            .set("Authorization", &format!("Bearer {}", self.token))?;
        if body.is_some() {
            request.headers().set("Content-Type", "application/json")?;
        }
        let window = web_sys::window().ok_or_else(|| JsValue::from_str("no window"))?;
        let response: Response = JsFuture::from(window.fetch_with_request(&request))
            .await?
            .dyn_into()?;
        if !response.ok() {
            let text = JsFuture::from(response.text()?).await?;
            return Err(JsValue::from_str(&error_text(
                response.status(),
                &text.as_string().unwrap_or_default(),
            )));
        }
        Ok(response)
    }

    /// The body of `GET path` as bytes.
    pub async fn get_bytes(&self, path: &str) -> Result<Vec<u8>, JsValue> {
        let response = self.request("GET", path, None).await?;
        let buffer = JsFuture::from(response.array_buffer()?).await?;
        Ok(Uint8Array::new(&buffer).to_vec())
    }

    /// The body of `GET path` as text.
    pub async fn get_text(&self, path: &str) -> Result<String, JsValue> {
        let response = self.request("GET", path, None).await?;
        let text = JsFuture::from(response.text()?).await?;
        Ok(text.as_string().unwrap_or_default())
    }

    /// `POST path` with an optional JSON body; the answer's text.
    pub async fn post(&self, path: &str, body: Option<&str>) -> Result<String, JsValue> {
        let response = self.request("POST", path, body).await?;
        let text = JsFuture::from(response.text()?).await?;
        Ok(text.as_string().unwrap_or_default())
    }

    /// The edit stream's URL (`ws(s)://…/jobs/{id}/session`).
    pub fn session_url(&self, job_id: &str) -> String {
        let ws_origin = if let Some(rest) = self.origin.strip_prefix("https://") {
            format!("wss://{rest}")
        } else if let Some(rest) = self.origin.strip_prefix("http://") {
            format!("ws://{rest}")
        } else {
            self.origin.clone()
        };
        format!("{ws_origin}{API_PREFIX}/jobs/{job_id}/session")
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

/// Decodes a PNG or JPEG (what `/jobs/{id}/image` serves) into RGBA rows with the browser's
/// decoder, through a 2D canvas (exact for PNG: no colour management is applied to
/// untagged images).
pub async fn decode_image(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>), JsValue> {
    let window = web_sys::window().ok_or_else(|| JsValue::from_str("no window"))?;
    let parts = Array::new();
    parts.push(&Uint8Array::from(bytes));
    let blob = web_sys::Blob::new_with_u8_array_sequence(&parts)?;
    let bitmap: web_sys::ImageBitmap = JsFuture::from(window.create_image_bitmap_with_blob(&blob)?)
        .await?
        .dyn_into()?;
    let (width, height) = (bitmap.width(), bitmap.height());
    let document = window
        .document()
        .ok_or_else(|| JsValue::from_str("no document"))?;
    let canvas: web_sys::HtmlCanvasElement = document.create_element("canvas")?.dyn_into()?;
    canvas.set_width(width);
    canvas.set_height(height);
    let context: web_sys::CanvasRenderingContext2d = canvas
        .get_context("2d")?
        .ok_or_else(|| JsValue::from_str("no 2d context"))?
        .dyn_into()?;
    context.draw_image_with_image_bitmap(&bitmap, 0.0, 0.0)?;
    let data = context.get_image_data(0, 0, width as i32, height as i32)?;
    Ok((width, height, data.data().0))
}
