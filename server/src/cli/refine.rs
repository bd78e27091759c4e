//! `xrcal refine FILE.mcap --camera NAME [--initial POSE.json] [--json]`: automatic refinement
//! from the scan's `/tf_static` guess or from a given pose (and its anchors); `--rig`: every
//! camera of the scan together, from the scan's guesses (`xrcal_shared::refine::refine_joint_on`, the
//! views prepared on every core).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Deserialize;
use serde_json::json;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::Anchor;
use xrcal_shared::refine::{
    JointOutcome, JointView, RefineInput, RefineOptions, RefineOutcome, refine, refine_joint_on,
};
use xrcal_shared::scan::{CameraFrame, Scan};

use super::{Failure, print_json, read_scan};
use crate::threads::Threads;

#[derive(Debug, clap::Args)]
pub(crate) struct RefineArgs {
    /// The scan file.
    file: PathBuf,
    /// The camera to refine (the `frame_id` of its `CameraInfo`).
    #[arg(long, required_unless_present = "rig", conflicts_with = "rig")]
    camera: Option<String>,
    /// Refine every camera of the scan together, from the scan's guesses: which moved (the
    /// lidar, one camera, each on its own), and each camera's pose.
    #[arg(long, conflicts_with = "initial")]
    rig: bool,
    /// Start from this pose instead of the scan's guess: `{"camera_from_lidar": [[…4×4…]]}`,
    /// optionally with `"anchors": [{"id", "point_in_lidar": [x, y, z], "pixel": [u, v]}, …]`.
    #[arg(long)]
    initial: Option<PathBuf>,
    #[command(flatten)]
    tuning: TuningArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// The `--initial` file.
#[derive(Debug, Deserialize)]
struct InitialPose {
    camera_from_lidar: RigidTransform,
    #[serde(default)]
    anchors: Vec<Anchor>,
}

pub(crate) fn run(args: &RefineArgs) -> Result<(), Failure> {
    let (scan, _) = read_scan(&args.file, args.json)?;
    let Some(name) = args.camera.as_deref().filter(|_| !args.rig) else {
        return run_rig(&scan, args);
    };
    let camera = find_camera(&scan, name, args.json)?;
    let (start, anchors) = match &args.initial {
        Some(path) => {
            let pose = read_initial(path, args.json)?;
            (pose.camera_from_lidar, pose.anchors)
        }
        None => (camera.camera_from_lidar_guess, Vec::new()),
    };
    let options = args.tuning.options(args.json)?;
    let started = Instant::now();
    let outcome = refine(
        &RefineInput {
            cloud: &scan.lidar,
            image: &camera.image,
            camera: &camera.model,
            start,
            anchors: &anchors,
            hand_aligned: None,
        },
        &options,
    );
    let millis = started.elapsed().as_secs_f64() * 1e3;
    if args.json {
        print_json(&outcome_json(&camera.name, &outcome, millis));
    } else {
        print_text(&camera.name, &outcome, millis);
    }
    Ok(())
}

/// `--rig`: every camera together.
fn run_rig(scan: &Scan, args: &RefineArgs) -> Result<(), Failure> {
    let options = args.tuning.options(args.json)?;
    let views: Vec<JointView<'_>> = scan
        .cameras
        .iter()
        .enumerate()
        .map(|(camera, frame)| JointView {
            camera,
            input: RefineInput {
                cloud: &scan.lidar,
                image: &frame.image,
                camera: &frame.model,
                start: frame.camera_from_lidar_guess,
                anchors: &[],
                hand_aligned: None,
            },
        })
        .collect();
    let started = Instant::now();
    let outcome = refine_joint_on(&views, &options, &Threads::per_core());
    let millis = started.elapsed().as_secs_f64() * 1e3;
    let names: Vec<&str> = scan.cameras.iter().map(|c| c.name.as_str()).collect();
    if args.json {
        print_json(&joint_json(&names, &outcome, millis));
    } else {
        print_joint_text(&names, &outcome, millis);
    }
    Ok(())
}

/// `--rig --json`: the hypothesis chosen, every hypothesis's score, the lidar's motion, and per
/// camera its pose and uncertainty (`docs/api.md`).
fn joint_json(names: &[&str], outcome: &JointOutcome, millis: f64) -> serde_json::Value {
    let name_of = |camera: usize| names.get(camera).copied().unwrap_or("?");
    json!({
        "hypothesis": outcome.hypothesis,
        "scores": outcome.scores,
        "lidar_motion": outcome.lidar_motion.to_row_major(),
        "cameras": outcome.views.iter().map(|v| json!({
            "camera": name_of(v.camera),
            "camera_from_lidar": v.camera_from_lidar.to_row_major(),
            "initial": v.initial.to_row_major(),
            "on_its_own": v.on_its_own.to_row_major(),
            "uncertainty": v.uncertainty,
            "sigma": v.sigma,
            "edges_in_view": v.edges_in_view,
        })).collect::<Vec<_>>(),
        "refused": outcome.refused,
        "notes": outcome.notes,
        "millis": millis,
    })
}

fn print_joint_text(names: &[&str], outcome: &JointOutcome, millis: f64) {
    let name_of = |camera: usize| names.get(camera).copied().unwrap_or("?");
    if let Some(reason) = &outcome.refused {
        println!("rig: refused: {reason}");
    }
    println!("rig: {:?} ({millis:.0} ms)", outcome.hypothesis);
    for s in &outcome.scores {
        let what = match s.hypothesis {
            xrcal_shared::refine::RigHypothesis::CameraMoved { camera } => {
                format!("camera {} moved", name_of(camera))
            }
            other => format!("{other:?}"),
        };
        println!(
            "  {what:<32} score {:>12.1}  ({} parameters)",
            s.score, s.parameters
        );
    }
    let (angle_rad, distance_m) = RigidTransform::IDENTITY.distance_to(&outcome.lidar_motion);
    println!(
        "  lidar motion: {:.3}°, {:.3} m",
        angle_rad.to_degrees(),
        distance_m
    );
    for v in &outcome.views {
        let (angle_rad, distance_m) = v.initial.distance_to(&v.camera_from_lidar);
        println!(
            "  {:<24} moved {:.3}° {:.3} m; ±{:.3}° ±{:.3} m; {} edges in view",
            name_of(v.camera),
            angle_rad.to_degrees(),
            distance_m,
            v.uncertainty.rotation_deg,
            v.uncertainty.translation_m,
            v.edges_in_view
        );
    }
    for note in &outcome.notes {
        println!("  note: {note}");
    }
}

/// The camera named `name` (its `frame_id`), or a failure that lists the scan's cameras.
pub(crate) fn find_camera<'a>(
    scan: &'a Scan,
    name: &str,
    as_json: bool,
) -> Result<&'a CameraFrame, Failure> {
    scan.cameras.iter().find(|c| c.name == name).ok_or_else(|| {
        let names: Vec<&str> = scan.cameras.iter().map(|c| c.name.as_str()).collect();
        Failure {
            code: "unknown_camera",
            message: format!(
                "the scan has no camera named {name:?}; its cameras are: {}",
                names.join(", ")
            ),
            exit_code: 2,
            as_json,
        }
    })
}

/// The refinement's tuning on the command line (`xrcal refine` and `xrcal eval`).
#[derive(Debug, clap::Args)]
pub(crate) struct TuningArgs {
    /// How far the start's rotation is assumed to be off, per axis (1σ), degrees.
    #[arg(long, default_value_t = RefineOptions::default().start_rotation_sigma_deg)]
    start_rotation_sigma_deg: f64,
    /// How far the start's translation is assumed to be off, per axis (1σ), metres.
    #[arg(long, default_value_t = RefineOptions::default().start_translation_sigma_m)]
    start_translation_sigma_m: f64,
    /// Overrides of the refinement's tuning, as JSON (`{"robust_scales_px": [8, 4, 2], "lidar":
    /// {"intensity_weight": 0.5}}`; any field of `RefineOptions`, the rest default).
    #[arg(long, value_name = "JSON")]
    refine_options: Option<String>,
}

impl TuningArgs {
    /// The defaults, with `--refine-options` fields replaced and the start's assumed uncertainty.
    pub(crate) fn options(&self, as_json: bool) -> Result<RefineOptions, Failure> {
        let base = match &self.refine_options {
            None => RefineOptions::default(),
            Some(text) => serde_json::from_str(text).map_err(|e| Failure {
                code: "bad_options",
                message: format!("--refine-options: {e}"),
                exit_code: 2,
                as_json,
            })?,
        };
        Ok(RefineOptions {
            start_rotation_sigma_deg: self.start_rotation_sigma_deg,
            start_translation_sigma_m: self.start_translation_sigma_m,
            ..base
        })
    }
}

fn read_initial(path: &Path, as_json: bool) -> Result<InitialPose, Failure> {
    let text = std::fs::read_to_string(path).map_err(|e| Failure::io(path, &e, as_json))?;
    serde_json::from_str(&text).map_err(|e| Failure {
        code: "bad_pose",
        message: format!(
            "{}: {e} (expected {{\"camera_from_lidar\": [[4×4 row-major rigid transform]]}})",
            path.display()
        ),
        exit_code: 2,
        as_json,
    })
}

/// The JSON of `docs/api.md` (`camera`, `camera_from_lidar`, `initial`, `cost_initial`,
/// `cost_final`, `uncertainty`, `millis`) plus `refused`, `axes`, `notes` and `stats`.
pub(crate) fn outcome_json(
    camera: &str,
    outcome: &RefineOutcome,
    millis: f64,
) -> serde_json::Value {
    json!({
        "camera": camera,
        "camera_from_lidar": outcome.camera_from_lidar.to_row_major(),
        "initial": outcome.initial.to_row_major(),
        "cost_initial": outcome.cost_initial,
        "cost_final": outcome.cost_final,
        "uncertainty": outcome.uncertainty,
        "millis": millis,
        "refused": outcome.refused,
        "axes": outcome.axes,
        "notes": outcome.notes,
        "stats": outcome.stats,
    })
}

fn print_text(camera: &str, outcome: &RefineOutcome, millis: f64) {
    let (angle_rad, distance_m) = outcome.initial.distance_to(&outcome.camera_from_lidar);
    match &outcome.refused {
        Some(reason) => println!("{camera}: refused: {reason}"),
        None => println!(
            "{camera}: moved {:.3}° and {:.3} m from the start; cost {:.4} → {:.4}",
            angle_rad.to_degrees(),
            distance_m,
            outcome.cost_initial,
            outcome.cost_final
        ),
    }
    println!(
        "  uncertainty: {:.3}° rotation, {:.3} m translation; {millis:.0} ms",
        outcome.uncertainty.rotation_deg, outcome.uncertainty.translation_m
    );
    for a in &outcome.axes {
        let unit = if a.axis.is_rotation() { "°" } else { " m" };
        println!(
            "  {}  σ {:.4}{unit}  scene alone {:.4}{unit}{}{}",
            a.axis.short_name(),
            a.sigma,
            a.scene_sigma,
            if a.is_constrained {
                ""
            } else {
                "  (not constrained)"
            },
            if a.is_held {
                "  (held at the start)"
            } else {
                ""
            },
        );
    }
    for note in &outcome.notes {
        println!("  note: {note}");
    }
    println!("  camera_from_lidar:");
    for row in outcome.camera_from_lidar.to_row_major() {
        println!(
            "    [{:>12.8} {:>12.8} {:>12.8} {:>12.8}]",
            row[0], row[1], row[2], row[3]
        );
    }
}
