//! HTTP calls of the client: `fetch` with the bearer token, and the server's explained errors.
//! (The edit stream's URL and subprotocols are in [`super::socket`].)

use js_sys::Uint8Array;
use wasm_bindgen::{JsCast as _, JsValue};
use wasm_bindgen_futures::JsFuture;
use web_sys::{Request, RequestInit, Response};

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
    /// `path` is a whole API path (`Route::path`).
    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.origin)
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
}
