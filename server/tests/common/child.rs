//! A real `xrcal serve` child process, for crash tests: started on a database and a blob folder,
//! killed with `SIGKILL` (no shutdown code runs), restarted on the same state.
//!
//! The child listens on `127.0.0.1:0`; its address is read from the `xrcal listening on …` line
//! it prints. Its stdout and stderr go to files in a log folder (one pair per start, named by a
//! label), and every error message quotes the end of its stderr. A [`ChildServer`] that is
//! dropped while its process runs (a failed test) kills the process.

use std::fs::File;
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use futures::{SinkExt as _, StreamExt as _};
use serde_json::Value;
use sqlx::AnyPool;
use sqlx::any::AnyPoolOptions;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use xrcal_server::storage::{Role, Store};

/// How long a start may take (a loaded 2-core machine, a debug binary, migrations).
const START_TIMEOUT: Duration = Duration::from_secs(90);

/// A running `xrcal serve` process.
pub struct ChildServer {
    child: Option<Child>,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// Its process id.
    pub pid: u32,
    /// An HTTP client (generous timeout: the machine may be loaded).
    pub http: reqwest::Client,
    stderr_path: PathBuf,
    /// Where its standard output goes.
    pub stdout_path: PathBuf,
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The last `max` bytes of a text file (for error messages).
pub fn tail_of(path: &Path, max: usize) -> String {
    let text = std::fs::read(path).unwrap_or_default();
    let start = text.len().saturating_sub(max);
    String::from_utf8_lossy(&text[start..]).into_owned()
}

impl ChildServer {
    /// Starts `xrcal serve --listen 127.0.0.1:0 --database DATABASE_URL --blobs file://BLOBS`
    /// with the working directory `log_dir`, logs in `log_dir/LABEL.{stdout,stderr}`, every
    /// inherited `XRCAL_*` variable removed and `env` set (after defaults that lift the upload
    /// rate limit and run one worker), and waits until `/readyz` answers 200.
    pub async fn start(
        database_url: &str,
        blobs_dir: &Path,
        log_dir: &Path,
        label: &str,
        env: &[(&str, &str)],
    ) -> anyhow::Result<Self> {
        Self::start_with_args(database_url, blobs_dir, log_dir, label, env, &[]).await
    }

    /// [`Self::start`] with more arguments for `xrcal serve` (e.g. `--demo`).
    pub async fn start_with_args(
        database_url: &str,
        blobs_dir: &Path,
        log_dir: &Path,
        label: &str,
        env: &[(&str, &str)],
        extra_args: &[&str],
    ) -> anyhow::Result<Self> {
        std::fs::create_dir_all(log_dir)?;
        let stdout_path = log_dir.join(format!("{label}.stdout"));
        let stderr_path = log_dir.join(format!("{label}.stderr"));
        let mut command = Command::new(env!("CARGO_BIN_EXE_xrcal"));
        command
            .arg("serve")
            .args(["--listen", "127.0.0.1:0", "--database", database_url])
            .arg("--blobs")
            .arg(format!("file://{}", blobs_dir.display()))
            .args(extra_args)
            .current_dir(log_dir)
            .stdin(Stdio::null())
            .stdout(File::create(&stdout_path)?)
            .stderr(File::create(&stderr_path)?);
        for (name, _) in std::env::vars_os() {
            if name.to_string_lossy().starts_with("XRCAL_") {
                command.env_remove(name);
            }
        }
        command
            .env("XRCAL_UPLOADS_PER_MINUTE", "60000")
            .env("XRCAL_UPLOAD_BURST", "10000")
            .env("XRCAL_WORKERS", "1")
            .env("RUST_LOG", "info,sqlx=warn");
        for (name, value) in env {
            command.env(name, value);
        }
        let child = command
            .spawn()
            .with_context(|| format!("starting {}", env!("CARGO_BIN_EXE_xrcal")))?;
        let pid = child.id();
        let mut server = ChildServer {
            child: Some(child),
            base: String::new(),
            pid,
            http: reqwest::Client::builder()
                .timeout(Duration::from_secs(120))
                .build()?,
            stderr_path,
            stdout_path: stdout_path.clone(),
        };
        let started = Instant::now();
        server.base = loop {
            let stdout = std::fs::read_to_string(&stdout_path).unwrap_or_default();
            if let Some(rest) = stdout
                .lines()
                .find_map(|l| l.strip_prefix("xrcal listening on "))
            {
                break rest.trim().to_owned();
            }
            server.check_alive()?;
            if started.elapsed() > START_TIMEOUT {
                bail!(
                    "{label}: the server printed no address within {START_TIMEOUT:?}; stderr:\n{}",
                    server.stderr_tail()
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        loop {
            let ready = server
                .http
                .get(format!("{}/readyz", server.base))
                .timeout(Duration::from_secs(5))
                .send()
                .await;
            if ready.is_ok_and(|r| r.status() == 200) {
                break;
            }
            server.check_alive()?;
            if started.elapsed() > START_TIMEOUT {
                bail!(
                    "{label}: /readyz was not 200 within {START_TIMEOUT:?}; stderr:\n{}",
                    server.stderr_tail()
                );
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        eprintln!(
            "{label}: pid {pid} ready at {} in {:.0} ms",
            server.base,
            started.elapsed().as_secs_f64() * 1000.0
        );
        Ok(server)
    }

    /// An error (with stderr) when the process has exited.
    pub fn check_alive(&mut self) -> anyhow::Result<()> {
        let Some(child) = self.child.as_mut() else {
            bail!("the server was killed already");
        };
        if let Some(status) = child.try_wait()? {
            bail!(
                "the server exited ({status}); stderr:\n{}",
                self.stderr_tail()
            );
        }
        Ok(())
    }

    /// The end of the server's stderr.
    pub fn stderr_tail(&self) -> String {
        tail_of(&self.stderr_path, 4000)
    }

    /// Sends `SIGKILL` and reaps the process; fails unless it died of that signal (it must not
    /// have exited on its own before).
    pub fn kill(&mut self) -> anyhow::Result<()> {
        let mut child = self.child.take().context("the server was killed already")?;
        if let Some(status) = child.try_wait()? {
            bail!(
                "the server had exited before the kill ({status}); stderr:\n{}",
                self.stderr_tail()
            );
        }
        child.kill().context("sending SIGKILL")?;
        let status = child.wait()?;
        if status.signal() != Some(9) {
            bail!("the server did not die of SIGKILL: {status}");
        }
        Ok(())
    }

    /// `GET` with a bearer token; status and JSON (`Null` when the body is not JSON).
    pub async fn get_json(&self, path: &str, token: &str) -> anyhow::Result<(u16, Value)> {
        let response = self
            .http
            .get(format!("{}{path}", self.base))
            .bearer_auth(token)
            .send()
            .await
            .with_context(|| format!("GET {path}"))?;
        let status = response.status().as_u16();
        let body = response.bytes().await?;
        Ok((status, serde_json::from_slice(&body).unwrap_or(Value::Null)))
    }

    /// `POST` an empty JSON body; status and JSON.
    pub async fn post_empty(&self, path: &str, token: &str) -> anyhow::Result<(u16, Value)> {
        let response = self
            .http
            .post(format!("{}{path}", self.base))
            .bearer_auth(token)
            .header("content-type", "application/json")
            .send()
            .await
            .with_context(|| format!("POST {path}"))?;
        let status = response.status().as_u16();
        let body = response.bytes().await?;
        Ok((status, serde_json::from_slice(&body).unwrap_or(Value::Null)))
    }

    /// Waits (polling `GET /jobs/{id}`) until `done(job)` holds; returns the job. Fails after
    /// `timeout`, or when the job fails and `done` did not accept that.
    pub async fn wait_job(
        &self,
        job_id: &str,
        token: &str,
        timeout: Duration,
        done: impl Fn(&Value) -> bool,
    ) -> anyhow::Result<Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let (status, job) = self
                .get_json(&format!("/api/v1/jobs/{job_id}"), token)
                .await?;
            if status != 200 {
                bail!("GET /jobs/{job_id}: {status} {job}");
            }
            if done(&job) {
                return Ok(job);
            }
            if job["status"] == "failed" {
                bail!("job {job_id} failed: {job}");
            }
            if Instant::now() > deadline {
                bail!("job {job_id} not there within {timeout:?}: {job}");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Opens the edit stream of a job.
    pub async fn session(&self, job_id: &str, token: &str) -> anyhow::Result<Socket> {
        let url = format!(
            "{}/api/v1/jobs/{job_id}/session",
            self.base.replace("http://", "ws://")
        );
        let mut request = url.into_client_request()?;
        request
            .headers_mut()
            .insert("authorization", format!("Bearer {token}").parse()?);
        let (socket, _) = tokio::time::timeout(
            Duration::from_secs(30),
            tokio_tungstenite::connect_async(request),
        )
        .await
        .context("no WebSocket handshake within 30 s")??;
        Ok(socket)
    }
}

/// A WebSocket client stream.
pub type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Sends a JSON text frame.
pub async fn send_json<S>(socket: &mut S, frame: &Value) -> anyhow::Result<()>
where
    S: futures::Sink<Message, Error = tokio_tungstenite::tungstenite::Error> + Unpin,
{
    socket.send(Message::Text(frame.to_string().into())).await?;
    Ok(())
}

/// The next JSON text frame, within `timeout`; `None` when the stream ended or broke.
pub async fn next_json<S>(socket: &mut S, timeout: Duration) -> anyhow::Result<Option<Value>>
where
    S: futures::Stream<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    loop {
        let message = tokio::time::timeout(timeout, socket.next())
            .await
            .with_context(|| format!("no frame within {timeout:?}"))?;
        match message {
            None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return Ok(None),
            Some(Ok(Message::Text(text))) => return Ok(Some(serde_json::from_str(text.as_str())?)),
            Some(Ok(_)) => {}
        }
    }
}

/// A new token.
pub async fn token(
    store: &Store,
    role: Role,
    vehicle: Option<&str>,
    name: &str,
) -> anyhow::Result<String> {
    Ok(xrcal_server::auth::issue_token(
        store,
        role,
        vehicle.map(str::to_owned),
        Some(name.to_owned()),
        None,
        xrcal_server::clock::now_ms(),
    )
    .await?
    .secret)
}

/// A raw connection pool on the database (for checks the `Store` API does not offer). The
/// `$1` placeholders work on both backends.
pub async fn raw_pool(url: &str) -> anyhow::Result<AnyPool> {
    sqlx::any::install_default_drivers();
    AnyPoolOptions::new()
        .max_connections(2)
        .connect(url)
        .await
        .with_context(|| format!("connecting to {url}"))
}

/// `POST /api/v1/scans`; the status, JSON and whether it was a replay, or the transport error
/// as text (the server died).
pub async fn upload(
    http: &reqwest::Client,
    base: &str,
    token: &str,
    key: &str,
    scan: Vec<u8>,
) -> Result<(u16, Value, bool), String> {
    let response = http
        .post(format!("{base}/api/v1/scans"))
        .bearer_auth(token)
        .header("content-type", "application/x-mcap")
        .header("idempotency-key", key)
        .body(scan)
        .send()
        .await
        .map_err(|e| error_chain(&e))?;
    let status = response.status().as_u16();
    let replayed = response
        .headers()
        .get("idempotent-replayed")
        .is_some_and(|v| v == "true");
    let body = response.bytes().await.map_err(|e| error_chain(&e))?;
    Ok((
        status,
        serde_json::from_slice(&body).unwrap_or(Value::Null),
        replayed,
    ))
}

/// An error with its sources: `a: b: c`.
pub fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}
