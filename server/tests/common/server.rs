//! An in-process `xrcal serve` on a real socket (port 0), for HTTP and WebSocket tests.

use std::io::Cursor;
use std::path::PathBuf;
use std::time::Duration;

use futures::{SinkExt, StreamExt};
use serde_json::Value;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http;
use xrcal_server::clock::now_ms;
use xrcal_server::config::ServiceConfig;
use xrcal_server::http::app;
use xrcal_server::http::listener::{ConnectionLimits, serve};
use xrcal_server::mcap_write::{ChunkCompression, write_mcap};
use xrcal_server::service::AppState;
use xrcal_server::storage::Role;
use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

use super::db::TestDb;

/// A running server.
pub struct TestServer {
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// Its state (store, blobs, config).
    pub state: AppState,
    /// Its blob folder.
    pub blobs_dir: PathBuf,
    /// An HTTP client.
    pub http: reqwest::Client,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for TestServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl TestServer {
    /// Starts a server on `db`, with `tweak` applied to the configuration.
    pub async fn start(db: &TestDb, tweak: impl FnOnce(&mut ServiceConfig)) -> Self {
        let blobs_dir = super::temp_dir(&format!(
            "blobs-{}",
            xrcal_server::ids::random_text(8).unwrap()
        ));
        let mut config = ServiceConfig::from_env(
            Some("127.0.0.1:0".parse().unwrap()),
            Some(db.url.clone()),
            Some(format!("file://{}", blobs_dir.display())),
        )
        .unwrap();
        config.http.web_dir = None;
        config.upload.per_minute = 6000.0;
        config.upload.burst = 1000.0;
        tweak(&mut config);
        let state = xrcal_server::cli::serve::build_state(config).await.unwrap();
        state.notifier.spawn_database_listener(state.store.clone());
        xrcal_server::worker::spawn_workers(&state);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let router = app(state.clone());
        let limits = ConnectionLimits::of(&state.config.http);
        let task = tokio::spawn(async move {
            serve(listener, router, limits, std::future::pending())
                .await
                .unwrap();
        });
        let http = reqwest::Client::builder()
            .timeout(Duration::from_secs(120))
            .build()
            .unwrap();
        Self {
            base,
            state,
            blobs_dir,
            http,
            task,
        }
    }

    /// A new token.
    pub async fn token(&self, role: Role, vehicle: Option<&str>, name: &str) -> String {
        xrcal_server::auth::issue_token(
            &self.state.store,
            role,
            vehicle.map(str::to_owned),
            Some(name.to_owned()),
            None,
            now_ms(),
        )
        .await
        .unwrap()
        .secret
    }

    /// `GET` with a token; returns status and body.
    pub async fn get(&self, path: &str, token: Option<&str>) -> (u16, Vec<u8>) {
        let mut request = self.http.get(format!("{}{path}", self.base));
        if let Some(t) = token {
            request = request.bearer_auth(t);
        }
        let response = request.send().await.unwrap();
        (
            response.status().as_u16(),
            response.bytes().await.unwrap().to_vec(),
        )
    }

    /// `GET` returning JSON.
    pub async fn get_json(&self, path: &str, token: Option<&str>) -> (u16, Value) {
        let (status, body) = self.get(path, token).await;
        (status, serde_json::from_slice(&body).unwrap_or(Value::Null))
    }

    /// `POST` a body with a content type; returns status and JSON.
    pub async fn post(
        &self,
        path: &str,
        token: Option<&str>,
        content_type: &str,
        body: Vec<u8>,
    ) -> (u16, Value) {
        let mut request = self
            .http
            .post(format!("{}{path}", self.base))
            .header("content-type", content_type)
            .body(body);
        if let Some(t) = token {
            request = request.bearer_auth(t);
        }
        let response = request.send().await.unwrap();
        let status = response.status().as_u16();
        (status, response.json().await.unwrap_or(Value::Null))
    }

    /// `POST /api/v1/jobs/{job_id}/{action}` with no body (`claim`, `refine`, `submit`, …).
    pub async fn job_action(&self, job_id: &str, action: &str, token: &str) -> (u16, Value) {
        let path = format!("/api/v1/jobs/{job_id}/{action}");
        self.post(&path, Some(token), "application/json", vec![])
            .await
    }

    /// Uploads a scan with an optional idempotency key.
    pub async fn upload(&self, token: &str, scan: Vec<u8>, key: Option<&str>) -> (u16, Value) {
        let mut request = self
            .http
            .post(format!("{}/api/v1/scans", self.base))
            .bearer_auth(token)
            .header("content-type", "application/x-mcap")
            .body(scan);
        if let Some(k) = key {
            request = request.header("idempotency-key", k);
        }
        let response = request.send().await.unwrap();
        let status = response.status().as_u16();
        (status, response.json().await.unwrap_or(Value::Null))
    }

    /// Waits until a job leaves received/meshing; returns its view.
    pub async fn wait_meshed(&self, job_id: &str, token: &str) -> Value {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(180);
        loop {
            let (status, job) = self
                .get_json(&format!("/api/v1/jobs/{job_id}"), Some(token))
                .await;
            assert_eq!(status, 200, "{job}");
            if job["status"] != "received" && job["status"] != "meshing" {
                return job;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "job {job_id} was not meshed in time: {job}"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Opens the edit stream of a job.
    pub async fn session(&self, job_id: &str, token: &str) -> Session {
        self.try_session(job_id, token).await.unwrap()
    }

    /// Opens the edit stream of a job, or the status and JSON body of the refusal.
    pub async fn try_session(&self, job_id: &str, token: &str) -> Result<Session, (u16, Value)> {
        let authorization = format!("Bearer {token}");
        self.try_session_with(job_id, &[("authorization", &authorization)])
            .await
    }

    /// [`Self::try_session`] with these request headers.
    pub async fn try_session_with(
        &self,
        job_id: &str,
        headers: &[(&str, &str)],
    ) -> Result<Session, (u16, Value)> {
        let url = format!(
            "{}/api/v1/jobs/{job_id}/session",
            self.base.replace("http://", "ws://")
        );
        let mut request = url.into_client_request().unwrap();
        for (name, value) in headers {
            request.headers_mut().insert(
                http::HeaderName::from_bytes(name.as_bytes()).unwrap(),
                value.parse().unwrap(),
            );
        }
        match tokio_tungstenite::connect_async(request).await {
            Ok((socket, _)) => Ok(Session { socket }),
            Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
                let body = response
                    .body()
                    .as_deref()
                    .and_then(|b| serde_json::from_slice(b).ok())
                    .unwrap_or(Value::Null);
                Err((response.status().as_u16(), body))
            }
            Err(e) => panic!("connecting the session of {job_id}: {e}"),
        }
    }
}

/// A client of the edit stream.
pub struct Session {
    socket: tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
}

impl Session {
    /// Sends one frame.
    pub async fn send(&mut self, frame: Value) {
        self.socket
            .send(Message::Text(frame.to_string().into()))
            .await
            .unwrap();
    }

    /// The next server frame (JSON), within 30 s.
    pub async fn next(&mut self) -> Value {
        loop {
            let message = tokio::time::timeout(Duration::from_secs(30), self.socket.next())
                .await
                .expect("no frame within 30 s")
                .expect("the stream ended")
                .unwrap();
            if let Message::Text(text) = message {
                return serde_json::from_str(text.as_str()).unwrap();
            }
        }
    }

    /// The next `proposal` or `error` frame, skipping others (acks, states).
    pub async fn next_proposal_or_error(&mut self) -> Value {
        loop {
            let frame = self.next().await;
            if frame.get("proposal").is_some() || frame.get("error").is_some() {
                return frame;
            }
        }
    }

    /// The code of the Close frame the server ends the stream with, within 10 s, skipping
    /// other frames; `None` when the stream ends without one.
    pub async fn close_code(&mut self) -> Option<u16> {
        loop {
            match tokio::time::timeout(Duration::from_secs(10), self.socket.next())
                .await
                .expect("the stream did not end within 10 s")
            {
                Some(Ok(Message::Close(frame))) => return frame.map(|f| u16::from(f.code)),
                Some(Ok(_)) => {}
                None | Some(Err(_)) => return None,
            }
        }
    }

    /// Whether the server ends the stream (a close frame or the end) within 10 s, with no
    /// other frame before.
    pub async fn ended(&mut self) -> bool {
        loop {
            match tokio::time::timeout(Duration::from_secs(10), self.socket.next()).await {
                Ok(None | Some(Err(_)) | Some(Ok(Message::Close(_)))) => return true,
                Ok(Some(Ok(Message::Ping(_) | Message::Pong(_)))) => {}
                Ok(Some(Ok(_))) | Err(_) => return false,
            }
        }
    }

    /// Closes the socket.
    pub async fn close(mut self) {
        let _ = self.socket.close(None).await;
    }
}

/// A small synthetic scan (VLP-16, 480×300 image) as MCAP bytes.
pub fn synthetic_scan_bytes(seed: u64) -> Vec<u8> {
    let options = SynthOptions {
        image_width: 480,
        image_height: 300,
        ..SynthOptions::new(LidarPreset::Vlp16, seed)
    };
    let scan = synthesize(&options).scan;
    write_mcap(
        &scan,
        1_700_000_000_000_000_000,
        ChunkCompression::Zstd,
        Cursor::new(Vec::new()),
    )
    .unwrap()
    .into_inner()
}

/// A pose as the JSON a `set_pose` edit carries, shifted by `dx` metres from `base`.
pub fn shifted_pose(base: &Value, dx: f64) -> Value {
    let mut pose = base.clone();
    pose[0][3] = Value::from(pose[0][3].as_f64().unwrap() + dx);
    pose
}
