//! `xrcal mesh FILE.mcap [-o mesh.glb] [--json]`.

use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;
use xrcal_shared::mesh::{MeshingParams, build_mesh, glb};

use super::{Failure, print_json, read_scan};

#[derive(Debug, clap::Args)]
pub(crate) struct MeshArgs {
    /// The scan file.
    file: PathBuf,
    /// Write the mesh as binary glTF here.
    #[arg(short = 'o', long = "out")]
    out: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(args: &MeshArgs) -> Result<(), Failure> {
    let (scan, _) = read_scan(&args.file, args.json)?;
    let started = Instant::now();
    let mesh = build_mesh(&scan.lidar, &MeshingParams::default())
        .map_err(|e| Failure::internal(&anyhow::Error::new(e), args.json))?;
    let millis = started.elapsed().as_secs_f64() * 1e3;
    if let Some(out) = &args.out {
        std::fs::write(out, glb::write_glb(&mesh)).map_err(|e| Failure::io(out, &e, args.json))?;
    }
    let summary = json!({
        "points": scan.lidar.len(),
        "vertices": mesh.vertices_m.len(),
        "triangles": mesh.triangles.len(),
        "millis": millis,
    });
    if args.json {
        print_json(&summary);
    } else {
        println!(
            "{} points → {} vertices, {} triangles in {millis:.1} ms{}",
            scan.lidar.len(),
            mesh.vertices_m.len(),
            mesh.triangles.len(),
            args.out
                .as_ref()
                .map(|p| format!(" → {}", p.display()))
                .unwrap_or_default()
        );
    }
    Ok(())
}
