//! `xrcal eval DIR --rig` and `--joint`: the accuracy study of the joint refinement
//! (`xrcal_shared::refine::refine_joint_on`, the views of a run prepared on every core).
//!
//! - `--rig`: each scan's cameras are one rig, calibrated together;
//! - `--joint`: every scan below `DIR` shows the same rig (cameras matched by name), all
//!   calibrated together (`--subset K`: each seed takes K of the scans, chosen by the seed).
//!
//! Each seed simulates what moved (`--moved`): the lidar (one motion of exactly
//! `--start-rotation-deg` / `--start-translation-m`, in a random direction, shared by every
//! camera's start) or one camera (that camera alone, turned in its own frame). The report
//! gives the joint result per camera, what each camera's single-camera search found from the
//! same start on its own ("own"), and how often the hypothesis named what moved.

use std::time::Instant;

use serde_json::json;
use xrcal_shared::eval::{ErrorSummary, PoseError, perturbed_start};
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::Uncertainty;
use xrcal_shared::refine::{
    HypothesisScore, JointView, RefineInput, RefineOptions, RigHypothesis, refine_joint_on,
};

use super::{Case, EvalArgs, run_seed, short_path};
use crate::cli::print_json;
use crate::threads::Threads;

/// What the simulation moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Moved {
    /// The lidar: one motion shared by every camera.
    Lidar,
    /// One camera alone (seed by seed, each camera in turn).
    Camera,
}

/// One camera of one joint run.
struct RigRow {
    run: usize,
    scan: String,
    camera: String,
    error_before: PoseError,
    error: PoseError,
    own_error: PoseError,
    uncertainty: Uncertainty,
}

/// One joint run.
struct RigRun {
    seed: u64,
    rig: String,
    truth: RigHypothesis,
    chosen: RigHypothesis,
    scores: Vec<HypothesisScore>,
    refused: Option<String>,
    millis: f64,
}

/// A set of views calibrated together: (case, index into the scan's cameras, truth, rig
/// camera) per view.
struct Rig {
    name: String,
    views: Vec<(usize, usize, RigidTransform, usize)>,
    cameras: Vec<String>,
}

/// The rigs `args` asks for.
fn rigs(cases: &[Case], args: &EvalArgs) -> Vec<Rig> {
    let mut rigs = Vec::new();
    if args.joint {
        let mut rig = Rig {
            name: "all scans".to_owned(),
            views: Vec::new(),
            cameras: Vec::new(),
        };
        for (case_index, case) in cases.iter().enumerate() {
            for (camera_index, truth) in &case.cameras {
                let name = &case.scan.cameras[*camera_index].name;
                let slot = rig
                    .cameras
                    .iter()
                    .position(|c| c == name)
                    .unwrap_or_else(|| {
                        rig.cameras.push(name.clone());
                        rig.cameras.len() - 1
                    });
                rig.views.push((case_index, *camera_index, *truth, slot));
            }
        }
        rigs.push(rig);
    } else {
        for (case_index, case) in cases.iter().enumerate() {
            rigs.push(Rig {
                name: short_path(&case.path.display().to_string()),
                views: case
                    .cameras
                    .iter()
                    .enumerate()
                    .map(|(slot, (camera_index, truth))| (case_index, *camera_index, *truth, slot))
                    .collect(),
                cameras: case
                    .cameras
                    .iter()
                    .map(|(k, _)| case.scan.cameras[*k].name.clone())
                    .collect(),
            });
        }
    }
    rigs
}

/// The cases of `rig` a seed uses (all, or `--subset` of them chosen by the seed).
fn chosen_cases(rig: &Rig, args: &EvalArgs, seed: u64) -> Vec<usize> {
    let mut cases: Vec<usize> = rig.views.iter().map(|v| v.0).collect();
    cases.dedup();
    match args.subset {
        Some(k) if k < cases.len() => {
            // A seeded shuffle (Fisher–Yates on a splitmix sequence), then the first k.
            let mut state = seed;
            for i in (1..cases.len()).rev() {
                state = run_seed(state, i, 0);
                cases.swap(i, (state % (i as u64 + 1)) as usize);
            }
            cases.truncate(k);
            cases.sort_unstable();
            cases
        }
        _ => cases,
    }
}

pub(super) fn run(cases: &[Case], args: &EvalArgs, options: RefineOptions) {
    let mut runs = Vec::new();
    let mut rows = Vec::new();
    for (rig_index, rig) in rigs(cases, args).iter().enumerate() {
        for seed in args.seed..args.seed + args.seeds {
            let mixed = run_seed(seed, rig_index, 0);
            let used = chosen_cases(rig, args, mixed);
            let views: Vec<_> = rig.views.iter().filter(|v| used.contains(&v.0)).collect();
            let moved_camera = (seed % rig.cameras.len() as u64) as usize;
            // Exactly the asked size, in a direction of the seed: in the lidar frame when the
            // lidar moved, in the camera's own frame when one camera did.
            let error = perturbed_start(
                &RigidTransform::IDENTITY,
                args.start_rotation_deg,
                args.start_translation_m,
                mixed,
            );
            let truth = match args.moved {
                Moved::Lidar => RigHypothesis::LidarMoved,
                Moved::Camera => RigHypothesis::CameraMoved {
                    camera: moved_camera,
                },
            };
            let starts: Vec<RigidTransform> = views
                .iter()
                .map(|&&(_, _, truth_pose, slot)| match args.moved {
                    Moved::Lidar => truth_pose.compose(&error),
                    Moved::Camera if slot == moved_camera => error.compose(&truth_pose),
                    Moved::Camera => truth_pose,
                })
                .collect();
            let joint_views: Vec<JointView<'_>> = views
                .iter()
                .zip(&starts)
                .map(|(&&(case_index, camera_index, _, slot), start)| {
                    let scan = &cases[case_index].scan;
                    let camera = &scan.cameras[camera_index];
                    JointView {
                        camera: slot,
                        input: RefineInput {
                            cloud: &scan.lidar,
                            image: &camera.image,
                            camera: &camera.model,
                            start: *start,
                            anchors: &[],
                            hand_aligned: None,
                        },
                    }
                })
                .collect();
            let started = Instant::now();
            let outcome = refine_joint_on(&joint_views, &options, &Threads::per_core());
            let millis = started.elapsed().as_secs_f64() * 1e3;
            for ((&&(case_index, camera_index, truth_pose, _), start), view) in
                views.iter().zip(&starts).zip(&outcome.views)
            {
                rows.push(RigRow {
                    run: runs.len(),
                    scan: short_path(&cases[case_index].path.display().to_string()),
                    camera: cases[case_index].scan.cameras[camera_index].name.clone(),
                    error_before: PoseError::between(start, &truth_pose),
                    error: PoseError::between(&view.camera_from_lidar, &truth_pose),
                    own_error: PoseError::between(&view.on_its_own, &truth_pose),
                    uncertainty: view.uncertainty,
                });
            }
            runs.push(RigRun {
                seed,
                rig: rig.name.clone(),
                truth,
                chosen: outcome.hypothesis,
                scores: outcome.scores,
                refused: outcome.refused,
                millis,
            });
        }
    }
    if args.json {
        print_json(&report_json(&runs, &rows, args));
    } else {
        print_report(&runs, &rows, args);
    }
}

/// The numbers of the report.
struct RigSummary {
    before: ErrorSummary,
    after: ErrorSummary,
    own: ErrorSummary,
    rotation_coverage: f64,
    translation_coverage: f64,
    hypothesis_right: usize,
    refusals: usize,
}

fn summarize(runs: &[RigRun], rows: &[RigRow]) -> RigSummary {
    let of =
        |f: fn(&RigRow) -> PoseError| ErrorSummary::of(&rows.iter().map(f).collect::<Vec<_>>());
    let n = rows.len().max(1) as f64;
    RigSummary {
        before: of(|r| r.error_before),
        after: of(|r| r.error),
        own: of(|r| r.own_error),
        rotation_coverage: rows
            .iter()
            .filter(|r| r.error.rotation_deg() <= r.uncertainty.rotation_deg)
            .count() as f64
            / n,
        translation_coverage: rows
            .iter()
            .filter(|r| r.error.translation_m() <= r.uncertainty.translation_m)
            .count() as f64
            / n,
        // A refusal names nothing.
        hypothesis_right: runs
            .iter()
            .filter(|r| r.refused.is_none() && r.truth == r.chosen)
            .count(),
        refusals: runs.iter().filter(|r| r.refused.is_some()).count(),
    }
}

fn report_json(runs: &[RigRun], rows: &[RigRow], args: &EvalArgs) -> serde_json::Value {
    let s = summarize(runs, rows);
    json!({
        "runs": runs.iter().map(|r| json!({
            "seed": r.seed,
            "rig": r.rig,
            "truth": r.truth,
            "chosen": r.chosen,
            "scores": r.scores,
            "refused": r.refused,
            "millis": r.millis,
        })).collect::<Vec<_>>(),
        "rows": rows.iter().map(|r| json!({
            "run": r.run,
            "scan": r.scan,
            "camera": r.camera,
            "error_before": r.error_before,
            "error": r.error,
            "error_on_its_own": r.own_error,
            "uncertainty": r.uncertainty,
        })).collect::<Vec<_>>(),
        "summary": {
            "moved": format!("{:?}", args.moved).to_lowercase(),
            "runs": runs.len(),
            "before": s.before,
            "after": s.after,
            "on_its_own": s.own,
            "rotation_coverage": s.rotation_coverage,
            "translation_coverage": s.translation_coverage,
            "hypothesis_right": s.hypothesis_right,
            "refusals": s.refusals,
        },
    })
}

fn print_report(runs: &[RigRun], rows: &[RigRow], args: &EvalArgs) {
    println!(
        "joint refinement, {:?} moved, {} runs ({} seeds from {}), starts {}° / {} m",
        args.moved,
        runs.len(),
        args.seeds,
        args.seed,
        args.start_rotation_deg,
        args.start_translation_m
    );
    println!(
        "{:>3} {:<34} {:<18} | {:>6} {:>6} | {:>6} {:>6} | {:>6} {:>6} | {:>6} {:>6}",
        "run", "scan", "camera", "rot0°", "t0 m", "rot°", "t m", "own°", "own m", "±rot°", "±t m"
    );
    for r in rows {
        println!(
            "{:>3} {:<34} {:<18} | {:>6.3} {:>6.3} | {:>6.3} {:>6.3} | {:>6.3} {:>6.3} | {:>6.3} {:>6.3}",
            r.run,
            r.scan,
            r.camera,
            r.error_before.rotation_deg(),
            r.error_before.translation_m(),
            r.error.rotation_deg(),
            r.error.translation_m(),
            r.own_error.rotation_deg(),
            r.own_error.translation_m(),
            r.uncertainty.rotation_deg,
            r.uncertainty.translation_m,
        );
    }
    for (k, r) in runs.iter().enumerate() {
        println!(
            "run {k}: {} seed {}: moved {:?}, named {:?}, {:.0} ms{}",
            r.rig,
            r.seed,
            r.truth,
            r.chosen,
            r.millis,
            r.refused
                .as_ref()
                .map(|reason| format!(", refused: {reason}"))
                .unwrap_or_default()
        );
    }
    let s = summarize(runs, rows);
    println!(
        "median |rotation| {:.3}° → {:.3}° (each camera on its own {:.3}°), median |translation| \
         {:.4} m → {:.4} m (on its own {:.4} m)",
        s.before.median_rotation_deg,
        s.after.median_rotation_deg,
        s.own.median_rotation_deg,
        s.before.median_translation_m,
        s.after.median_translation_m,
        s.own.median_translation_m
    );
    println!(
        "hypothesis right in {} of {} runs; uncertainty covers the error: rotation {:.0}%, \
         translation {:.0}%; refused {}",
        s.hypothesis_right,
        runs.len(),
        100.0 * s.rotation_coverage,
        100.0 * s.translation_coverage,
        s.refusals
    );
}
