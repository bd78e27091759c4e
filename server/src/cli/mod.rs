//! The `xrcal` command line (`docs/api.md` is the contract).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use serde_json::json;

use crate::ingest::{IngestError, decode_mcap};
use xrcal_shared::scan::{Scan, ScanLimits};

mod admin;
pub mod eval;
mod export;
mod health;
mod inspect;
mod mesh;
mod refine;
pub mod serve;
mod synth;
mod upload;

/// xrcal: remote camera-to-lidar calibration.
#[derive(Debug, Parser)]
#[command(name = "xrcal", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Decodes a scan without a server: lidar, cameras, intrinsics, TF, problems.
    Inspect(inspect::InspectArgs),
    /// Meshes the scan's point cloud (the paper's §3.1).
    Mesh(mesh::MeshArgs),
    /// Refines a camera's extrinsic automatically from the scan's guess or a given pose.
    Refine(refine::RefineArgs),
    /// Runs the accuracy study on every `scan.mcap` + `truth.json` below a folder.
    Eval(eval::EvalArgs),
    /// Writes a synthetic scan of a procedural street with known truth.
    Synth(synth::SynthArgs),
    /// Runs the service.
    Serve(serve::ServeArgs),
    /// Administration: tokens.
    Admin(admin::AdminArgs),
    /// Uploads a scan (retrying safely) and optionally waits for the result.
    Upload(upload::UploadArgs),
    /// Writes a delivered result in a vehicle stack's format.
    Export(export::ExportArgs),
    /// Asks a running server whether it is alive (or ready): exit status 0 when it is.
    Health(health::HealthArgs),
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> ExitCode {
    let result = match cli.command {
        Command::Inspect(args) => inspect::run(&args),
        Command::Mesh(args) => mesh::run(&args),
        Command::Refine(args) => refine::run(&args),
        Command::Eval(args) => eval::run(&args),
        Command::Synth(args) => synth::run(&args),
        Command::Serve(args) => serve::run(&args),
        Command::Admin(args) => admin::run(&args),
        Command::Upload(args) => upload::run(&args),
        Command::Export(args) => export::run(&args),
        Command::Health(args) => health::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => {
            if failure.as_json {
                println!(
                    "{}",
                    json!({"error": {"code": failure.code, "message": failure.message}})
                );
            } else {
                eprintln!("error: {}", failure.message);
            }
            ExitCode::from(failure.exit_code)
        }
    }
}

/// A command's failure: a code and message for people and for `--json` callers.
#[derive(Debug)]
pub(crate) struct Failure {
    code: &'static str,
    message: String,
    exit_code: u8,
    as_json: bool,
}

/// The code and message of a server's JSON error answer (`refused` and `no message` when the
/// body is not one), for the commands that talk to a server.
pub(crate) async fn server_error(response: reqwest::Response) -> (String, String) {
    match response.json::<xrcal_shared::protocol::ApiError>().await {
        Ok(body) => (body.error.code.as_str().to_owned(), body.error.message),
        Err(_) => ("refused".to_owned(), "no message".to_owned()),
    }
}

impl Failure {
    pub(crate) fn usage(message: impl Into<String>) -> Self {
        Self {
            code: "usage",
            message: message.into(),
            exit_code: 2,
            as_json: false,
        }
    }

    pub(crate) fn not_found(message: impl Into<String>) -> Self {
        Self {
            code: "not_found",
            message: message.into(),
            exit_code: 4,
            as_json: false,
        }
    }

    pub(crate) fn refused(message: impl Into<String>) -> Self {
        Self {
            code: "refused",
            message: message.into(),
            exit_code: 3,
            as_json: false,
        }
    }

    /// The server could not be reached, or kept answering with errors worth retrying: try again
    /// later (unlike a refusal, which will not change).
    pub(crate) fn unreachable(message: impl Into<String>) -> Self {
        Self {
            code: "unreachable",
            message: message.into(),
            exit_code: 6,
            as_json: false,
        }
    }

    pub(crate) fn timeout(message: impl Into<String>) -> Self {
        Self {
            code: "timeout",
            message: message.into(),
            exit_code: 5,
            as_json: false,
        }
    }

    pub(crate) fn io(path: &Path, e: &std::io::Error, as_json: bool) -> Self {
        Self {
            code: "io",
            message: format!("{}: {e}", path.display()),
            exit_code: 1,
            as_json,
        }
    }

    pub(crate) fn ingest(e: &IngestError, as_json: bool) -> Self {
        Self {
            code: e.code().as_str(),
            message: e.to_string(),
            exit_code: 3,
            as_json,
        }
    }

    pub(crate) fn internal(e: &anyhow::Error, as_json: bool) -> Self {
        Self {
            code: "internal",
            message: format!("{e:#}"),
            exit_code: 1,
            as_json,
        }
    }
}

/// Reads and decodes a scan file.
pub(crate) fn read_scan(path: &PathBuf, as_json: bool) -> Result<(Scan, u64), Failure> {
    let bytes = std::fs::read(path).map_err(|e| Failure::io(path, &e, as_json))?;
    let scan =
        decode_mcap(&bytes, &ScanLimits::default()).map_err(|e| Failure::ingest(&e, as_json))?;
    Ok((scan, bytes.len() as u64))
}

pub(crate) fn print_json(value: &serde_json::Value) {
    println!(
        "{}",
        serde_json::to_string_pretty(value).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    );
}
