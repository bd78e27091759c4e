//! `xrcal inspect FILE.mcap [--json]`.

use std::path::PathBuf;
use std::time::Instant;

use serde_json::json;

use super::{Failure, print_json, read_scan};

#[derive(Debug, clap::Args)]
pub(crate) struct InspectArgs {
    /// The scan file.
    file: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(args: &InspectArgs) -> Result<(), Failure> {
    let started = Instant::now();
    let (scan, bytes) = read_scan(&args.file, args.json)?;
    let millis = started.elapsed().as_secs_f64() * 1e3;
    let lidar = &scan.lidar;
    if args.json {
        let cameras: Vec<_> = scan
            .cameras
            .iter()
            .map(|c| {
                json!({
                    "name": c.name,
                    "image_topic": c.image_topic,
                    "info_topic": c.info_topic,
                    "image_encoding": c.image_encoding,
                    "width": c.image.width,
                    "height": c.image.height,
                    "intrinsics": c.model,
                    "camera_from_lidar": c.camera_from_lidar_guess.to_row_major(),
                })
            })
            .collect();
        let transforms: Vec<_> = scan
            .transforms
            .iter()
            .map(|t| {
                json!({
                    "parent": t.parent,
                    "child": t.child,
                    "static": t.is_static,
                    "parent_from_child": t.parent_from_child.to_row_major(),
                })
            })
            .collect();
        print_json(&json!({
            "file": args.file,
            "bytes": bytes,
            "lidar": {
                "topic": scan.lidar_topic,
                "frame_id": lidar.frame_id,
                "points": lidar.len(),
                "has_intensity": lidar.intensities.is_some(),
                "has_ring": lidar.rings.is_some(),
            },
            "cameras": cameras,
            "transforms": transforms,
            "problems": scan.warnings,
            "millis": millis,
        }));
        return Ok(());
    }
    println!(
        "{} ({bytes} bytes, decoded in {millis:.1} ms)",
        args.file.display()
    );
    println!(
        "lidar  {} on {}: {} points{}{}",
        lidar.frame_id,
        scan.lidar_topic,
        lidar.len(),
        if lidar.intensities.is_some() {
            ", intensity"
        } else {
            ""
        },
        if lidar.rings.is_some() { ", ring" } else { "" },
    );
    for c in &scan.cameras {
        let m = &c.model;
        println!(
            "camera {} ({}×{}, {} on {})",
            c.name, c.image.width, c.image.height, c.image_encoding, c.image_topic
        );
        println!(
            "  fx {:.3} fy {:.3} cx {:.3} cy {:.3}  {:?}",
            m.fx, m.fy, m.cx, m.cy, m.distortion
        );
        println!("  camera_from_lidar (from TF):");
        for row in c.camera_from_lidar_guess.to_row_major() {
            println!(
                "    [{:>12.8} {:>12.8} {:>12.8} {:>12.8}]",
                row[0], row[1], row[2], row[3]
            );
        }
    }
    for t in &scan.transforms {
        let kind = if t.is_static { "/tf_static" } else { "/tf" };
        let p = t.parent_from_child.translation_m;
        println!(
            "tf     {} → {} ({kind}) t = [{:.4}, {:.4}, {:.4}] m",
            t.parent, t.child, p.x, p.y, p.z
        );
    }
    for w in &scan.warnings {
        println!("note   {w}");
    }
    Ok(())
}
