//! `xrcal eval DIR [--seed N] [--seeds K] [--operator trained|novice|none] [--json]`: the accuracy
//! study on every `scan.mcap` with a `truth.json` below `DIR` (see `xrcal_shared::eval`).
//!
//! - `--operator trained|novice`: a simulated person aligns by hand from the scan's guess, pins
//!   2–4 anchors with pick noise, the anchor solver gives the pose, refinement runs from it;
//! - `--operator none`: refinement alone from starts exactly `--start-rotation-deg` and
//!   `--start-translation-m` from the truth, in random directions.
//!
//! Every camera of `truth.json` that the scan has is evaluated, `--seeds` times. "Before" is the
//! pose the refinement starts from, "after" its result. `--rig` and `--joint` evaluate the
//! joint refinement of several cameras and scans instead ([`rig`]).

mod rig;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::Deserialize;
use serde_json::json;
use xrcal_shared::eval::{
    ErrorSummary, OperatorModel, PoseError, anchor_candidates, median, perturbed_start,
    simulate_session,
};
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::Uncertainty;
use xrcal_shared::refine::{RefineInput, RefineOptions, refine};
use xrcal_shared::scan::Scan;

use super::{Failure, print_json, read_scan};

/// Who starts the refinement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Operator {
    /// A simulated trained person (anchors, then refinement).
    Trained,
    /// A simulated beginner.
    Novice,
    /// No person: refinement alone from perturbed starts.
    None,
}

impl Operator {
    fn name(self) -> &'static str {
        match self {
            Operator::Trained => "trained",
            Operator::Novice => "novice",
            Operator::None => "none",
        }
    }
}

#[derive(Debug, clap::Args)]
pub(crate) struct EvalArgs {
    /// Folder searched (recursively) for `scan.mcap` files with a `truth.json` beside them.
    dir: PathBuf,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of seeds per scan and camera.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Who starts the refinement.
    #[arg(long, value_enum, default_value = "trained")]
    operator: Operator,
    /// `--operator none`: rotation error of the starts, degrees.
    #[arg(long, default_value_t = 1.0)]
    start_rotation_deg: f64,
    /// `--operator none`: translation error of the starts, metres.
    #[arg(long, default_value_t = 0.1)]
    start_translation_m: f64,
    /// Runs in parallel (each refinement itself is single-threaded; its `millis` is its own).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Calibrate each scan's cameras together (the joint refinement; starts as for
    /// `--operator none`, moved as `--moved` says).
    #[arg(long)]
    rig: bool,
    /// Every scan below DIR shows the same rig: calibrate all of them together (implies
    /// `--rig`).
    #[arg(long)]
    joint: bool,
    /// With `--joint`: each seed takes this many of the scans, chosen by the seed.
    #[arg(long)]
    subset: Option<usize>,
    /// With `--rig`: what the simulation moves.
    #[arg(long, value_enum, default_value = "lidar")]
    moved: rig::Moved,
    #[command(flatten)]
    tuning: super::refine::TuningArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// `truth.json` (the fields used here).
#[derive(Debug, Deserialize)]
struct Truth {
    cameras: Vec<TruthCamera>,
}

#[derive(Debug, Deserialize)]
struct TruthCamera {
    /// The camera's `frame_id`, its name in the scan.
    frame: String,
    camera_from_lidar: RigidTransform,
}

/// One evaluated refinement.
#[derive(Debug, Clone)]
struct Row {
    scan: String,
    camera: String,
    seed: u64,
    initial: RigidTransform,
    manual: RigidTransform,
    result: RigidTransform,
    error_before: PoseError,
    error: PoseError,
    uncertainty: Uncertainty,
    num_anchors: usize,
    refused: Option<String>,
    cost_final: f64,
    millis: f64,
}

/// A scan and its truth, decoded once.
struct Case {
    path: PathBuf,
    scan: Scan,
    /// (index into `scan.cameras`, truth) per evaluated camera.
    cameras: Vec<(usize, RigidTransform)>,
}

pub(crate) fn run(args: &EvalArgs) -> Result<(), Failure> {
    let as_json = args.json;
    let base_options = args.tuning.options(as_json)?;
    let paths = scans_below(&args.dir);
    if paths.is_empty() {
        return Err(Failure {
            code: "no_scans",
            message: format!(
                "no scan.mcap with a truth.json beside it below {}",
                args.dir.display()
            ),
            exit_code: 2,
            as_json,
        });
    }
    let mut cases = Vec::new();
    for path in paths {
        let (scan, _) = read_scan(&path, as_json)?;
        let truth_path = path.with_file_name("truth.json");
        let text = std::fs::read_to_string(&truth_path)
            .map_err(|e| Failure::io(&truth_path, &e, as_json))?;
        let truth: Truth = serde_json::from_str(&text).map_err(|e| Failure {
            code: "bad_truth",
            message: format!("{}: {e}", truth_path.display()),
            exit_code: 2,
            as_json,
        })?;
        let cameras = truth
            .cameras
            .iter()
            .filter_map(|t| {
                let index = scan.cameras.iter().position(|c| c.name == t.frame)?;
                Some((index, t.camera_from_lidar))
            })
            .collect();
        cases.push(Case {
            path,
            scan,
            cameras,
        });
    }
    if args.rig || args.joint {
        rig::run(&cases, args, base_options);
        return Ok(());
    }
    let model = match args.operator {
        Operator::Trained => Some(OperatorModel::trained()),
        Operator::Novice => Some(OperatorModel::novice()),
        Operator::None => None,
    };
    // Anchor candidates per (case, camera), computed once.
    let mut jobs = Vec::new();
    for (case_index, case) in cases.iter().enumerate() {
        for (camera_slot, (camera_index, truth)) in case.cameras.iter().enumerate() {
            let candidates = model.map(|_| {
                let camera = &case.scan.cameras[*camera_index];
                anchor_candidates(&case.scan.lidar, &camera.model, truth)
            });
            for seed in args.seed..args.seed + args.seeds {
                jobs.push(Job {
                    case_index,
                    camera_slot,
                    seed,
                    candidates: candidates.clone(),
                });
            }
        }
    }
    let next = AtomicUsize::new(0);
    let rows: Mutex<Vec<(usize, Result<Row, String>)>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..args.threads.max(1) {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(k) else { break };
                    let row = run_job(&cases, job, args, model.as_ref(), base_options);
                    if let Ok(mut rows) = rows.lock() {
                        rows.push((k, row));
                    }
                }
            });
        }
    });
    let mut rows = rows.into_inner().unwrap_or_default();
    rows.sort_by_key(|(k, _)| *k);
    let mut done = Vec::new();
    for (_, row) in rows {
        match row {
            Ok(row) => done.push(row),
            Err(message) => {
                return Err(Failure {
                    code: "eval_failed",
                    message,
                    exit_code: 1,
                    as_json,
                });
            }
        }
    }
    if as_json {
        print_json(&report_json(&done, args));
    } else {
        print_report(&done, args);
    }
    Ok(())
}

struct Job {
    case_index: usize,
    camera_slot: usize,
    seed: u64,
    candidates: Option<Vec<(glam::DVec3, glam::DVec2)>>,
}

/// A seed for one run that differs between scans and cameras.
fn run_seed(seed: u64, case_index: usize, camera_slot: usize) -> u64 {
    let mut x = seed
        ^ (case_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (camera_slot as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    x ^= x >> 33;
    x = x.wrapping_mul(0xFF51_AFD7_ED55_8CCD);
    x ^ (x >> 29)
}

fn run_job(
    cases: &[Case],
    job: &Job,
    args: &EvalArgs,
    model: Option<&OperatorModel>,
    base_options: RefineOptions,
) -> Result<Row, String> {
    let case = &cases[job.case_index];
    let (camera_index, truth) = case.cameras[job.camera_slot];
    let camera = &case.scan.cameras[camera_index];
    let seed = run_seed(job.seed, job.case_index, job.camera_slot);
    let (manual, anchors, hand_aligned) = match (model, &job.candidates) {
        (Some(model), Some(candidates)) => {
            let (person, manual) =
                simulate_session(candidates, &truth, model, seed, |asked, anchors| {
                    xrcal_shared::anchors::solve(asked, anchors, &camera.model).camera_from_lidar
                });
            (manual, person.anchors, Some(person.hand_aligned))
        }
        _ => (
            perturbed_start(
                &truth,
                args.start_rotation_deg,
                args.start_translation_m,
                seed,
            ),
            Vec::new(),
            None,
        ),
    };
    let options = RefineOptions {
        seed,
        ..base_options
    };
    let started = Instant::now();
    let outcome = refine(
        &RefineInput {
            cloud: &case.scan.lidar,
            image: &camera.image,
            camera: &camera.model,
            start: manual,
            anchors: &anchors,
            hand_aligned,
        },
        &options,
    );
    let millis = started.elapsed().as_secs_f64() * 1e3;
    Ok(Row {
        scan: case.path.display().to_string(),
        camera: camera.name.clone(),
        seed: job.seed,
        initial: camera.camera_from_lidar_guess,
        manual,
        result: outcome.camera_from_lidar,
        error_before: PoseError::between(&manual, &truth),
        error: PoseError::between(&outcome.camera_from_lidar, &truth),
        uncertainty: outcome.uncertainty,
        num_anchors: anchors.len(),
        refused: outcome.refused,
        cost_final: outcome.cost_final,
        millis,
    })
}

/// Every `scan.mcap` with a `truth.json` beside it, below `dir`, sorted (the layout of
/// `../shared/data`; the tests walk it with this too).
pub fn scans_below(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "scan.mcap")
                && path.with_file_name("truth.json").is_file()
            {
                found.push(path);
            }
        }
    }
    found.sort();
    found
}

/// Summary numbers of a set of rows.
struct Summary {
    before: ErrorSummary,
    after: ErrorSummary,
    /// Fraction of runs whose rotation (translation) error is within the reported uncertainty.
    rotation_coverage: f64,
    translation_coverage: f64,
    refusals: usize,
    median_millis: f64,
    max_millis: f64,
}

fn summarize(rows: &[Row]) -> Summary {
    let before: Vec<PoseError> = rows.iter().map(|r| r.error_before).collect();
    let after: Vec<PoseError> = rows.iter().map(|r| r.error).collect();
    let n = rows.len().max(1) as f64;
    let covered = |f: &dyn Fn(&Row) -> bool| rows.iter().filter(|r| f(r)).count() as f64 / n;
    let mut millis: Vec<f64> = rows.iter().map(|r| r.millis).collect();
    Summary {
        before: ErrorSummary::of(&before),
        after: ErrorSummary::of(&after),
        rotation_coverage: covered(&|r| r.error.rotation_deg() <= r.uncertainty.rotation_deg),
        translation_coverage: covered(&|r| r.error.translation_m() <= r.uncertainty.translation_m),
        refusals: rows.iter().filter(|r| r.refused.is_some()).count(),
        max_millis: millis.iter().copied().fold(0.0, f64::max),
        median_millis: median(&mut millis),
    }
}

fn report_json(rows: &[Row], args: &EvalArgs) -> serde_json::Value {
    let summary = summarize(rows);
    let json_rows: Vec<_> = rows
        .iter()
        .map(|r| {
            json!({
                "scan": r.scan,
                "camera": r.camera,
                "seed": r.seed,
                "operator": args.operator.name(),
                "initial": r.initial.to_row_major(),
                "manual": r.manual.to_row_major(),
                "camera_from_lidar": r.result.to_row_major(),
                "error": r.error,
                "error_manual": r.error_before,
                "uncertainty": r.uncertainty,
                "anchors": r.num_anchors,
                "refused": r.refused,
                "cost_final": r.cost_final,
                "millis": r.millis,
            })
        })
        .collect();
    json!({
        "rows": json_rows,
        "summary": {
            "operator": args.operator.name(),
            "runs": rows.len(),
            "before": summary.before,
            "after": summary.after,
            "rotation_coverage": summary.rotation_coverage,
            "translation_coverage": summary.translation_coverage,
            "refusals": summary.refusals,
            "median_millis": summary.median_millis,
            "max_millis": summary.max_millis,
        },
    })
}

fn print_report(rows: &[Row], args: &EvalArgs) {
    println!(
        "operator {}, {} runs ({} seeds from {})",
        args.operator.name(),
        rows.len(),
        args.seeds,
        args.seed
    );
    println!(
        "{:<44} {:<24} {:>4} {:>3} | {:>7} {:>7} | {:>7} {:>7} {:>7} {:>7} {:>7} {:>7} | {:>6} {:>6} | {:>6}",
        "scan",
        "camera",
        "seed",
        "anc",
        "rot0 °",
        "t0 m",
        "tx m",
        "ty m",
        "tz m",
        "rx °",
        "ry °",
        "rz °",
        "±rot°",
        "±t m",
        "ms"
    );
    for r in rows {
        let e = &r.error;
        println!(
            "{:<44} {:<24} {:>4} {:>3} | {:>7.3} {:>7.3} | {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3} {:>7.3} | {:>6.3} {:>6.3} | {:>6.0}{}",
            short_path(&r.scan),
            r.camera,
            r.seed,
            r.num_anchors,
            r.error_before.rotation_deg(),
            r.error_before.translation_m(),
            e.tx_m,
            e.ty_m,
            e.tz_m,
            e.rx_deg,
            e.ry_deg,
            e.rz_deg,
            r.uncertainty.rotation_deg,
            r.uncertainty.translation_m,
            r.millis,
            r.refused
                .as_ref()
                .map(|reason| format!("  refused: {reason}"))
                .unwrap_or_default()
        );
    }
    let s = summarize(rows);
    println!();
    println!(
        "{:<14} {:>16} {:>16} {:>16} {:>16} {:>16} {:>16}",
        "", "tx (m)", "ty (m)", "tz (m)", "rx (°)", "ry (°)", "rz (°)"
    );
    for (label, summary) in [("before", &s.before), ("after", &s.after)] {
        let axes = summary.axes();
        let cells: Vec<String> = axes
            .iter()
            .enumerate()
            .map(|(k, a)| {
                if k < 3 {
                    format!("{:>+7.4} ±{:.4}", a.mean, a.std)
                } else {
                    format!("{:>+7.3} ±{:.3}", a.mean, a.std)
                }
            })
            .collect();
        println!(
            "{:<14} {:>16} {:>16} {:>16} {:>16} {:>16} {:>16}",
            format!("{label} mean±sd"),
            cells[0],
            cells[1],
            cells[2],
            cells[3],
            cells[4],
            cells[5]
        );
    }
    println!(
        "median |rotation| {:.3}° → {:.3}°, median |translation| {:.4} m → {:.4} m",
        s.before.median_rotation_deg,
        s.after.median_rotation_deg,
        s.before.median_translation_m,
        s.after.median_translation_m
    );
    println!(
        "uncertainty covers the error: rotation {:.0}%, translation {:.0}%; refused {} of {}",
        100.0 * s.rotation_coverage,
        100.0 * s.translation_coverage,
        s.refusals,
        rows.len()
    );
    println!(
        "refinement runtime: median {:.0} ms, max {:.0} ms per run",
        s.median_millis, s.max_millis
    );
}

/// The last three components of a path (`kitti/training_000001/scan.mcap`).
fn short_path(path: &str) -> String {
    let parts: Vec<&str> = path.rsplit('/').take(3).collect();
    parts.into_iter().rev().collect::<Vec<_>>().join("/")
}
