//! `xrcal export JOB_ID --format json|tf-static|tf-static-mount|urdf|opencv-yaml|kitti|autoware|dvlc-calib` from a server
//! (`--server URL`, a token in `--token` or `XRCAL_TOKEN`: `GET /jobs/{id}/export`), or from the
//! database itself (`--database URL`, the default without `--server`).

use xrcal_shared::protocol::ErrorCode;
use xrcal_shared::protocol::routes::{JobEndpoint, Route};

use super::{Failure, server_error};
use crate::config::DEFAULT_DATABASE_URL;
use crate::export::{ExportFormat, ExportOptions};
use crate::service::exports::export_job;
use crate::storage::Store;

#[derive(Debug, clap::Args)]
pub(crate) struct ExportArgs {
    /// The delivered job.
    job_id: String,
    /// Output format.
    #[arg(long, value_enum)]
    format: ExportFormat,
    /// `kitti` only: write it for a lens with distortion, which KITTI cannot hold (dropped).
    #[arg(long)]
    drop_distortion: bool,
    /// Ask this server, e.g. http://127.0.0.1:8080 (no database access needed).
    #[arg(long, conflicts_with = "database")]
    server: Option<String>,
    /// A token that sees the job (with `--server`).
    #[arg(long, env = "XRCAL_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// sqlite://PATH or postgres://… (default: XRCAL_DATABASE_URL or sqlite://xrcal-data/xrcal.db).
    #[arg(long)]
    database: Option<String>,
}

pub(crate) fn run(args: &ExportArgs) -> Result<(), Failure> {
    let runtime =
        tokio::runtime::Runtime::new().map_err(|e| Failure::internal(&e.into(), false))?;
    let text = match &args.server {
        Some(server) => runtime.block_on(from_server(args, server))?,
        None => runtime.block_on(from_database(args))?,
    };
    print!("{text}");
    Ok(())
}

async fn from_server(args: &ExportArgs, server: &str) -> Result<String, Failure> {
    let token = args
        .token
        .as_deref()
        .ok_or_else(|| Failure::usage("--server needs a token: --token or XRCAL_TOKEN"))?;
    let url = format!(
        "{}{}?format={}{}",
        server.trim_end_matches('/'),
        Route::JobPart(&args.job_id, JobEndpoint::Export).path(),
        args.format.as_str(),
        if args.drop_distortion {
            "&drop_distortion=true"
        } else {
            ""
        }
    );
    let response = reqwest::Client::new()
        .get(&url)
        .bearer_auth(token)
        .send()
        .await
        .map_err(|e| Failure::unreachable(format!("{url}: {e}")))?;
    let status = response.status();
    if status.is_success() {
        return response
            .text()
            .await
            .map_err(|e| Failure::internal(&e.into(), false));
    }
    let (code, message) = server_error(response).await;
    let message = format!("the server answered {status} ({code}): {message}");
    Err(match status.as_u16() {
        404 | 409 => Failure::not_found(message),
        _ => Failure::refused(message),
    })
}

async fn from_database(args: &ExportArgs) -> Result<String, Failure> {
    let url = args
        .database
        .clone()
        .or_else(|| std::env::var("XRCAL_DATABASE_URL").ok())
        .unwrap_or_else(|| DEFAULT_DATABASE_URL.to_owned());
    let job = async { Store::connect(&url).await?.get_job(&args.job_id).await }
        .await
        .map_err(|e| Failure::internal(&e, false))?
        .ok_or_else(|| Failure::not_found(format!("no job {} in {url}", args.job_id)))?;
    let options = ExportOptions {
        drop_distortion: args.drop_distortion,
    };
    export_job(&job, args.format, options)
        .map(|file| file.text)
        .map_err(|e| match e.code() {
            ErrorCode::LensNotRepresentable => Failure::refused(e.body().message),
            _ => Failure::not_found(e.body().message),
        })
}
