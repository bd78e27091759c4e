//! `xrcal health [--server URL] [--ready]`: asks a running server `/healthz` (or `/readyz`), for a
//! container's `HEALTHCHECK` or a supervisor, with no curl needed. Exit status 0 when it answers
//! 200, 3 when it answers otherwise (`/readyz`: the database or the disk), 6 when it cannot be
//! reached.

use std::time::Duration;

use super::{Failure, server_error};

#[derive(Debug, clap::Args)]
pub(crate) struct HealthArgs {
    /// The server (default: XRCAL_SERVER, or the address `serve` listens on by default).
    #[arg(long, env = "XRCAL_SERVER", default_value = "http://127.0.0.1:8080")]
    server: String,
    /// Ask `/readyz` (the database answers, the disk has room) instead of `/healthz`.
    #[arg(long)]
    ready: bool,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
}

pub(crate) fn run(args: &HealthArgs) -> Result<(), Failure> {
    let runtime =
        tokio::runtime::Runtime::new().map_err(|e| Failure::internal(&e.into(), false))?;
    runtime.block_on(ask(args))
}

async fn ask(args: &HealthArgs) -> Result<(), Failure> {
    let path = if args.ready { "/readyz" } else { "/healthz" };
    let url = format!("{}{path}", args.server.trim_end_matches('/'));
    let timeout = Duration::try_from_secs_f64(args.timeout)
        .map_err(|_| Failure::usage("--timeout takes a number of seconds"))?;
    let response = reqwest::Client::new()
        .get(&url)
        .timeout(timeout)
        .send()
        .await
        .map_err(|e| Failure::unreachable(format!("{url}: {e}")))?;
    let status = response.status();
    if status.is_success() {
        println!("{url}: {status}");
        return Ok(());
    }
    let (code, message) = server_error(response).await;
    Err(Failure::refused(format!(
        "{url} answered {status} ({code}): {message}"
    )))
}
