//! Refinement on synthetic scans with known truth (`crate::synth`), and on a scene without any
//! structure. Images are kept small so that the tests stay quick in the debug profile.

// Index notation reads as the matrix algebra it is.
#![allow(clippy::needless_range_loop)]

use glam::DVec3;

use super::{
    EdgeKind, JointOutcome, JointView, LidarEdgeParams, RefineInput, RefineOptions, RefineOutcome,
    RigHypothesis, lidar_edges, refine, refine_joint,
};
use crate::eval::{PoseError, perturbed_start};
use crate::pose::RigidTransform;
use crate::scan::{PointCloud, RgbImage};
use crate::synth::{Lens, LidarPreset, SynthOptions, SyntheticScan, synthesize};

/// A street of the given seed seen through `lens`: 64-beam lidar, a 960×480 camera, no ring
/// field (as KITTI).
fn street_through(lens: Lens, seed: u64) -> SyntheticScan {
    synthesize(&SynthOptions {
        image_width: 960,
        image_height: 480,
        include_ring_field: false,
        lens,
        ..SynthOptions::new(LidarPreset::Hdl64, seed)
    })
}

fn refine_from(synthetic: &SyntheticScan, start: RigidTransform) -> RefineOutcome {
    let camera = &synthetic.scan.cameras[0];
    refine(
        &RefineInput {
            cloud: &synthetic.scan.lidar,
            image: &camera.image,
            camera: &camera.model,
            start,
            anchors: &[],
            hand_aligned: None,
        },
        &RefineOptions::default(),
    )
}

/// The dead zone ([`RefineOptions::sampling_gap_dead_zone`]) is sized by each edge's probe,
/// which must span the sampling gap the edge lies in: between two neighbouring rings' spacings
/// across rings (the nearest point of the next ring is up to 1.5 azimuth steps aside), one
/// azimuth step along a ring.
#[test]
fn an_edges_probe_spans_the_sampling_gap_it_lies_in() {
    let synthetic = street_through(Lens::PlumbBob, 5);
    let edges = lidar_edges(&synthetic.scan.lidar, &LidarEdgeParams::default());
    let mut elevations_rad = LidarPreset::Hdl64.model().elevations_rad;
    elevations_rad.sort_by(f64::total_cmp);
    let spacings_rad: Vec<f64> = elevations_rad.windows(2).map(|w| w[1] - w[0]).collect();
    let narrowest_rad = spacings_rad.iter().copied().fold(f64::INFINITY, f64::min);
    let widest_rad = spacings_rad.iter().copied().fold(0.0, f64::max);
    let azimuth_rad = edges.azimuth_step_rad;
    let gaps_rad = |kind: EdgeKind| -> Vec<f64> {
        edges
            .edges
            .iter()
            .filter(|e| e.kind == kind)
            .map(|e| {
                let p = e.point_in_lidar;
                p.angle_between(p + e.probe_in_lidar)
            })
            .collect()
    };
    let across = gaps_rad(EdgeKind::DepthAcrossRings);
    assert!(
        across.len() >= 20,
        "only {} edges across rings",
        across.len()
    );
    let widest_across_rad = widest_rad.hypot(1.5 * azimuth_rad);
    for gap_rad in &across {
        assert!(
            (0.95 * narrowest_rad..=1.05 * widest_across_rad).contains(gap_rad),
            "an edge across rings spans {gap_rad:.5} rad: ring spacings are \
             {narrowest_rad:.5}–{widest_rad:.5} rad"
        );
    }
    let mut along = gaps_rad(EdgeKind::DepthAlongRing);
    assert!(along.len() >= 20, "only {} edges along rings", along.len());
    along.sort_by(f64::total_cmp);
    let median_rad = along[along.len() / 2];
    assert!(
        (median_rad / azimuth_rad - 1.0).abs() < 0.2,
        "edges along rings span a median {median_rad:.5} rad, the azimuth step is \
         {azimuth_rad:.5} rad"
    );
}

#[test]
fn from_the_truth_it_stays_within_its_reported_uncertainty() {
    for (lens, seed) in [(Lens::PlumbBob, 1), (Lens::PlumbBob, 2), (Lens::Fisheye, 5)] {
        let synthetic = street_through(lens, seed);
        let truth = synthetic.truth[0].camera_from_lidar;
        let outcome = refine_from(&synthetic, truth);
        assert!(
            outcome.refused.is_none(),
            "{lens:?} seed {seed}: a synthetic street has structure, yet: {:?}",
            outcome.refused
        );
        let (moved_rad, moved_m) = truth.distance_to(&outcome.camera_from_lidar);
        assert!(
            moved_rad.to_degrees() <= outcome.uncertainty.rotation_deg,
            "{lens:?} seed {seed}: moved {:.3}° from the truth, reported ±{:.3}°",
            moved_rad.to_degrees(),
            outcome.uncertainty.rotation_deg
        );
        assert!(
            moved_m <= outcome.uncertainty.translation_m,
            "{lens:?} seed {seed}: moved {moved_m:.3} m from the truth, reported ±{:.3} m",
            outcome.uncertainty.translation_m
        );
    }
}

#[test]
fn from_a_start_one_degree_and_ten_centimetres_off_the_rotation_improves() {
    // The fisheye checks that nothing in the refinement assumes a pinhole-like field of view.
    for (lens, seed) in [(Lens::PlumbBob, 3), (Lens::PlumbBob, 4), (Lens::Fisheye, 6)] {
        let synthetic = street_through(lens, seed);
        let truth = synthetic.truth[0].camera_from_lidar;
        let start = perturbed_start(&truth, 1.0, 0.1, seed);
        let outcome = refine_from(&synthetic, start);
        assert!(
            outcome.refused.is_none(),
            "{lens:?} seed {seed}: {:?}",
            outcome.refused
        );
        let before = PoseError::between(&start, &truth);
        let after = PoseError::between(&outcome.camera_from_lidar, &truth);
        // Through the fisheye (1.36 times the other lens' degrees per pixel at the centre, more
        // towards the rim), seeds 5–12 end a median 0.26° off (the other lens 0.23°), but this one
        // 0.61°: there only improvement and an honest radius (1.17°, rival minima) are asked.
        let is_halved = after.rotation_deg() < 0.5 * before.rotation_deg();
        let is_improved_within_radius = after.rotation_deg() < before.rotation_deg()
            && after.rotation_deg() <= outcome.uncertainty.rotation_deg;
        assert!(
            is_halved || (lens == Lens::Fisheye && is_improved_within_radius),
            "{lens:?} seed {seed}: rotation error {:.3}° → {:.3}° (reported ±{:.3}°)",
            before.rotation_deg(),
            after.rotation_deg(),
            outcome.uncertainty.rotation_deg
        );
        // The translation is not what refinement is for, but it must not get worse by much.
        assert!(
            after.translation_m() <= before.translation_m() + 0.05,
            "{lens:?} seed {seed}: translation error {:.3} m → {:.3} m",
            before.translation_m(),
            after.translation_m()
        );
        assert!(outcome.cost_final <= outcome.cost_initial);
    }
}

/// A lidar sweep of an endless flat floor 1.7 m below the sensor with uniform reflectance, seen
/// by a camera whose image is one flat grey: nothing to align.
#[test]
fn a_scene_without_structure_refuses_and_returns_the_start() {
    let mut positions_m = Vec::new();
    for ring in 0..32 {
        let elevation_rad = (-25.0 + 0.7 * f64::from(ring)).to_radians();
        for column in 0..1800 {
            let azimuth_rad = f64::from(column) * std::f64::consts::TAU / 1800.0;
            let range_m = 1.7 / -elevation_rad.sin();
            let direction = DVec3::new(
                elevation_rad.cos() * azimuth_rad.cos(),
                elevation_rad.cos() * azimuth_rad.sin(),
                elevation_rad.sin(),
            );
            let p = direction * range_m;
            positions_m.push([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    let cloud = PointCloud {
        frame_id: "lidar".to_owned(),
        intensities: Some(vec![0.3; positions_m.len()]),
        positions_m,
        rings: None,
    };
    let camera = crate::synth::camera_model(640, 360);
    let image = RgbImage {
        width: 640,
        height: 360,
        pixels: vec![128; 640 * 360 * 3],
    };
    // Lidar x forward, z up → camera z forward, y down.
    let start = RigidTransform::from_row_major(&[
        [0.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, -0.1],
        [1.0, 0.0, 0.0, -0.2],
        [0.0, 0.0, 0.0, 1.0],
    ])
    .unwrap();
    let outcome = refine(
        &RefineInput {
            cloud: &cloud,
            image: &image,
            camera: &camera,
            start,
            anchors: &[],
            hand_aligned: None,
        },
        &RefineOptions::default(),
    );
    assert!(
        outcome.refused.is_some(),
        "refined a featureless scene: {outcome:?}"
    );
    assert_eq!(outcome.camera_from_lidar, start);
    // Refusing, it reports the start's own uncertainty, not a made-up precision.
    assert!(outcome.uncertainty.rotation_deg >= 1.0);
    assert!(outcome.uncertainty.translation_m >= 0.1);
}

#[test]
fn rival_minima_widen_the_covariance_by_their_likelihood() {
    use super::fusion::rival_covariance;
    let all_free = [true; 6];
    let best = ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 100.0);
    let rival = ([0.01, 0.0, 0.0, 0.05, 0.0, 0.0], 100.0);
    // An equally deep rival: best and rival weigh ½ each, so ½ · d dᵀ.
    let c = rival_covariance(&[best, rival], &all_free);
    assert!((c[0][0] - 0.5 * 0.01 * 0.01).abs() < 1e-15, "{c:?}");
    assert!((c[0][3] - 0.5 * 0.01 * 0.05).abs() < 1e-15, "{c:?}");
    assert!((c[3][3] - 0.5 * 0.05 * 0.05).abs() < 1e-15, "{c:?}");
    // A rival 10 units higher is e⁻¹⁰ as likely and hardly counts; a non-finite one not at all.
    let far = ([0.01, 0.0, 0.0, 0.05, 0.0, 0.0], 110.0);
    let broken = ([1.0, 1.0, 1.0, 1.0, 1.0, 1.0], f64::NAN);
    let c = rival_covariance(&[best, far, broken], &all_free);
    let expected = (-10.0_f64).exp() / (1.0 + (-10.0_f64).exp()) * 0.01 * 0.01;
    assert!((c[0][0] - expected).abs() < 1e-18, "{c:?}");
    // Held axes get nothing; the spread is measured about the lowest, whichever comes first.
    let mut held = all_free;
    held[3] = false;
    let c = rival_covariance(&[rival, best], &held);
    assert_eq!(c[3][3], 0.0);
    assert_eq!(c[0][3], 0.0);
    assert!((c[0][0] - 0.5 * 0.01 * 0.01).abs() < 1e-15);
}

#[test]
fn the_persons_estimate_leans_towards_the_hand_as_far_as_the_anchors_leave_it() {
    use super::fusion::person_estimate;
    use super::solver::params_of;
    use crate::linalg::N;
    let options = RefineOptions::default();
    let prior_sigma = [0.01, 0.01, 0.01, 0.1, 0.1, 0.1];
    let start = RigidTransform::from_rotation_vector(DVec3::new(0.1, 0.2, 0.3), DVec3::ONE);
    let offset = RigidTransform::from_rotation_vector(
        DVec3::new(0.002, -0.001, 0.0),
        DVec3::new(0.05, 0.0, -0.02),
    );
    let hand = offset.compose(&start);
    let wanted = params_of(&offset);
    let mut notes = Vec::new();

    let no_anchors = [[0.0; N]; N];
    let none = person_estimate(
        &no_anchors,
        &start,
        None,
        &options,
        &prior_sigma,
        &mut notes,
    );
    assert_eq!(
        none.params, [0.0; N],
        "without a hand pose it stays at the start"
    );

    let free = person_estimate(
        &no_anchors,
        &start,
        Some(hand),
        &options,
        &prior_sigma,
        &mut notes,
    );
    for i in 0..N {
        assert!(
            (free.params[i] - wanted[i]).abs() < 1e-12,
            "no anchors: all the way, axis {i}"
        );
    }

    // Anchors as sure of tx as the prior: half-way along tx, all the way elsewhere.
    let mut anchors = [[0.0; N]; N];
    anchors[3][3] = 1.0 / (0.1 * 0.1);
    let half = person_estimate(
        &anchors,
        &start,
        Some(hand),
        &options,
        &prior_sigma,
        &mut notes,
    );
    assert!(
        (half.params[3] - wanted[3] / 2.0).abs() < 1e-12,
        "{:?}",
        half.params
    );
    assert!((half.params[5] - wanted[5]).abs() < 1e-12);
    assert!(notes.is_empty());

    // A hand pose a metre away: the two disagree; the prior stays at the start and the
    // disagreement widens the person's uncertainty along it.
    let far = RigidTransform::from_rotation_vector(DVec3::ZERO, DVec3::new(1.0, 0.0, 0.0))
        .compose(&start);
    let wide = person_estimate(
        &anchors,
        &start,
        Some(far),
        &options,
        &prior_sigma,
        &mut notes,
    );
    assert_eq!(wide.params, [0.0; N]);
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert!(wide.information[3][3] < 1.0, "{}", wide.information[3][3]);
    let unresolved = wide.unresolved.expect("the difference is kept");
    for (i, value) in unresolved.iter().enumerate() {
        let wanted = if i == 3 { 1.0 } else { 0.0 };
        assert!((value - wanted).abs() < 1e-12, "{unresolved:?}");
    }
    assert_eq!(half.unresolved, None);
}

#[test]
fn disagreement_beyond_both_uncertainties_widens_the_covariance() {
    use super::fusion::PersonEstimate;
    use super::uncertainty::consistency_ratio;
    use crate::linalg::N;
    // Scene and person each claim σ = 0.1 on every axis; tz is held.
    let mut scene_covariance = [[0.0; N]; N];
    let mut person_information = [[0.0; N]; N];
    for i in 0..N {
        scene_covariance[i][i] = 0.01;
        person_information[i][i] = 100.0;
    }
    let person = PersonEstimate {
        params: [0.0; N],
        information: person_information,
        unresolved: None,
    };
    let mut free = [true; N];
    free[5] = false;
    // A difference of one combined σ (√0.02) on each free axis: D² = 5, below χ²₅(0.9) ≈ 9.24.
    let sigma = 0.02f64.sqrt();
    let close = [sigma, -sigma, sigma, -sigma, sigma, 10.0];
    assert_eq!(
        consistency_ratio(&close, &scene_covariance, &person, &free, 0.9),
        1.0,
        "consistent estimates (and a held axis however far) leave it as it is"
    );
    // Three combined σ on each free axis: D² = 45, so the ratio is D²/k = 9.
    let far = [
        3.0 * sigma,
        3.0 * sigma,
        -3.0 * sigma,
        3.0 * sigma,
        -3.0 * sigma,
        0.0,
    ];
    let ratio = consistency_ratio(&far, &scene_covariance, &person, &free, 0.9);
    assert!((ratio - 9.0).abs() < 1e-9, "ratio {ratio}");
}

/// `--refine-options` files name only the fields they change: the others, the solver's
/// included, take their defaults.
#[test]
fn options_json_with_a_few_fields_reads_the_rest_as_the_defaults() {
    let options: RefineOptions =
        serde_json::from_str(r#"{"nid_weight": 5000.0, "solver": {"max_iterations": 40}}"#)
            .unwrap();
    assert_eq!(options, RefineOptions::default());
    let fewer: RefineOptions =
        serde_json::from_str(r#"{"solver": {"max_iterations": 7}}"#).unwrap();
    assert_eq!(fewer.solver.max_iterations, 7);
    assert_eq!(fewer.solver.cross_check_max_iterations, 30);
}

/// Two cameras of one rig (each street stands for what one camera sees of the lidar's sweep;
/// `truth` is its `camera_from_lidar`), with their starts.
fn two_camera_rig(starts: [RigidTransform; 2], streets: &[SyntheticScan; 2]) -> JointOutcome {
    let views: Vec<JointView<'_>> = streets
        .iter()
        .zip(starts)
        .enumerate()
        .map(|(camera, (street, start))| {
            let c = &street.scan.cameras[0];
            JointView {
                camera,
                input: RefineInput {
                    cloud: &street.scan.lidar,
                    image: &c.image,
                    camera: &c.model,
                    start,
                    anchors: &[],
                    hand_aligned: None,
                },
            }
        })
        .collect();
    refine_joint(&views, &RefineOptions::default())
}

#[test]
fn a_shared_lidar_motion_is_named_and_recovered_by_every_camera() {
    let streets = [
        street_through(Lens::PlumbBob, 11),
        street_through(Lens::PlumbBob, 12),
    ];
    // The lidar moved by one motion (its frame): every camera's start is its truth composed
    // with it.
    let lidar_error = perturbed_start(&RigidTransform::IDENTITY, 1.0, 0.1, 7);
    let truths = [0, 1].map(|k| streets[k].truth[0].camera_from_lidar);
    let starts = truths.map(|t| t.compose(&lidar_error));
    let outcome = two_camera_rig(starts, &streets);
    assert!(outcome.refused.is_none(), "{:?}", outcome.refused);
    assert_eq!(
        outcome.hypothesis,
        RigHypothesis::LidarMoved,
        "scores {:?}",
        outcome.scores
    );
    assert_eq!(
        outcome.scores.len(),
        4,
        "lidar, camera 0, camera 1, independent"
    );
    for (k, view) in outcome.views.iter().enumerate() {
        let before = PoseError::between(&starts[k], &truths[k]);
        let after = PoseError::between(&view.camera_from_lidar, &truths[k]);
        assert!(
            after.rotation_deg() < 0.5 * before.rotation_deg(),
            "camera {k}: {:.3}° → {:.3}°",
            before.rotation_deg(),
            after.rotation_deg()
        );
        assert!(
            after.rotation_deg() <= view.uncertainty.rotation_deg,
            "camera {k}: {:.3}° off, reported ±{:.3}°",
            after.rotation_deg(),
            view.uncertainty.rotation_deg
        );
        assert!(
            after.translation_m() <= before.translation_m(),
            "camera {k}: translation {:.3} m → {:.3} m",
            before.translation_m(),
            after.translation_m()
        );
    }
    // One motion: the result of each camera is its start composed with it.
    for (k, view) in outcome.views.iter().enumerate() {
        let (r, t) = view
            .camera_from_lidar
            .distance_to(&starts[k].compose(&outcome.lidar_motion));
        assert!(
            r < 1e-9 && t < 1e-9,
            "camera {k} is not on the shared motion"
        );
    }
}

#[test]
fn a_camera_that_moved_alone_is_named_and_the_other_stays() {
    let streets = [
        street_through(Lens::PlumbBob, 11),
        street_through(Lens::PlumbBob, 12),
    ];
    let truths = [0, 1].map(|k| streets[k].truth[0].camera_from_lidar);
    // Camera 1 knocked 1° / 10 cm in its own frame; camera 0 where it was.
    let starts = [truths[0], perturbed_start(&truths[1], 1.0, 0.1, 8)];
    let outcome = two_camera_rig(starts, &streets);
    assert!(outcome.refused.is_none(), "{:?}", outcome.refused);
    assert_eq!(
        outcome.hypothesis,
        RigHypothesis::CameraMoved { camera: 1 },
        "scores {:?}",
        outcome.scores
    );
    assert_eq!(outcome.views[0].camera_from_lidar, starts[0]);
    let before = PoseError::between(&starts[1], &truths[1]);
    let after = PoseError::between(&outcome.views[1].camera_from_lidar, &truths[1]);
    assert!(
        after.rotation_deg() < 0.5 * before.rotation_deg(),
        "camera 1: {:.3}° → {:.3}°",
        before.rotation_deg(),
        after.rotation_deg()
    );
}
