//! `xrcal export JOB_ID --format json|tf-static|urdf|opencv-yaml|kitti [--database URL]`.

use xrcal_shared::protocol::JobStatus;

use super::Failure;
use crate::config::DEFAULT_DATABASE_URL;
use crate::export::{ExportFormat, Extrinsic, render};
use crate::storage::Store;

#[derive(Debug, clap::Args)]
pub(crate) struct ExportArgs {
    /// The delivered job.
    job_id: String,
    /// Output format.
    #[arg(long, value_enum)]
    format: ExportFormat,
    /// sqlite://PATH or postgres://… (default: XRCAL_DATABASE_URL or sqlite://xrcal-data/xrcal.db).
    #[arg(long)]
    database: Option<String>,
}

pub(crate) fn run(args: &ExportArgs) -> Result<(), Failure> {
    let url = args
        .database
        .clone()
        .or_else(|| std::env::var("XRCAL_DATABASE_URL").ok())
        .unwrap_or_else(|| DEFAULT_DATABASE_URL.to_owned());
    let runtime =
        tokio::runtime::Runtime::new().map_err(|e| Failure::internal(&e.into(), false))?;
    let job = runtime
        .block_on(async { Store::connect(&url).await?.get_job(&args.job_id).await })
        .map_err(|e| Failure::internal(&e, false))?
        .ok_or_else(|| Failure::not_found(format!("no job {} in {url}", args.job_id)))?;
    let result = match (&job.result, job.status) {
        (Some(result), JobStatus::Delivered) => result.clone(),
        _ => {
            return Err(Failure::not_found(format!(
                "job {} is {}, not delivered yet",
                job.job_id,
                job.status.as_str()
            )));
        }
    };
    let extrinsic = Extrinsic {
        job_id: &job.job_id,
        lidar_frame: non_empty(&job.frames.lidar_frame).unwrap_or("lidar"),
        camera_frame: non_empty(&job.frames.camera_frame).unwrap_or(&job.camera),
        result: &result,
        camera: &job.camera_model,
    };
    print!("{}", render(args.format, &extrinsic));
    Ok(())
}

fn non_empty(text: &str) -> Option<&str> {
    (!text.is_empty()).then_some(text)
}
