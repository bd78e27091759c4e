//! Tests of the whole synthesis: determinism, the sweep, the truth against the image, the guess,
//! occlusion. Images are small so that debug builds stay quick.

use std::sync::OnceLock;

use glam::{DVec2, DVec3};

use super::scene::{Facade, Primitive, SurfaceKind};
use super::*;

/// Small, quick options.
fn small(preset: LidarPreset, seed: u64, width: u32, height: u32) -> SynthOptions {
    SynthOptions {
        image_width: width,
        image_height: height,
        ..SynthOptions::new(preset, seed)
    }
}

/// One VLS-128 scan shared by the tests that only look at the cloud.
fn vls128_scan() -> &'static SyntheticScan {
    static SCAN: OnceLock<SyntheticScan> = OnceLock::new();
    SCAN.get_or_init(|| synthesize(&small(LidarPreset::Vls128, 0, 48, 30)))
}

fn point_in_world(synthetic: &SyntheticScan, i: usize) -> DVec3 {
    let p = synthetic.scan.lidar.positions_m[i];
    synthetic.base_from_lidar.transform_point(DVec3::new(
        f64::from(p[0]),
        f64::from(p[1]),
        f64::from(p[2]),
    ))
}

#[test]
fn same_seed_gives_the_same_scan_and_another_seed_does_not() {
    let options = small(LidarPreset::Vlp16, 3, 160, 100);
    let a = synthesize(&options);
    let b = synthesize(&options);
    assert!(a == b, "two runs with seed 3 differ");
    let c = synthesize(&SynthOptions { seed: 4, ..options });
    assert_ne!(a.scan.lidar.positions_m, c.scan.lidar.positions_m);
    assert_ne!(
        a.scan.cameras[0].image.pixels,
        c.scan.cameras[0].image.pixels
    );
    assert_ne!(a.truth[0].camera_from_lidar, c.truth[0].camera_from_lidar);
    assert_ne!(
        a.scan.cameras[0].camera_from_lidar_guess,
        c.scan.cameras[0].camera_from_lidar_guess
    );
    assert!(a.scene != c.scene);
}

#[test]
fn the_scan_is_shaped_like_an_upload() {
    let synthetic = vls128_scan();
    let scan = &synthetic.scan;
    assert_eq!(scan.lidar_topic, "/lidar/points");
    assert_eq!(scan.lidar.frame_id, "lidar");
    assert_eq!(scan.cameras.len(), 1);
    let camera = &scan.cameras[0];
    assert_eq!(camera.name, "camera_front_optical");
    assert_eq!(camera.image_topic, "/camera/front/image_raw/compressed");
    assert_eq!(camera.info_topic, "/camera/front/camera_info");
    assert_eq!(camera.image_encoding, "png");
    assert_eq!((camera.image.width, camera.image.height), (48, 30));
    assert_eq!(camera.image.pixels.len(), 48 * 30 * 3);
    assert_eq!((camera.model.width, camera.model.height), (48, 30));
    assert!(matches!(camera.model.distortion, Distortion::PlumbBob { k1, .. } if k1 < 0.0));
    let full = camera_model(1920, 1200);
    assert!((full.fx - 1000.0).abs() < 1e-9 && (full.fy - 1000.0).abs() < 1e-9);
    let frames: Vec<(&str, &str, bool)> = scan
        .transforms
        .iter()
        .map(|t| (t.parent.as_str(), t.child.as_str(), t.is_static))
        .collect();
    assert_eq!(
        frames,
        [
            ("base_link", "lidar", true),
            ("base_link", "camera_front_optical", true)
        ]
    );
    assert_eq!(synthetic.truth.len(), 1);
    assert_eq!(synthetic.truth[0].name, camera.name);
    assert_eq!(synthetic.lidar_primitive_ids.len(), scan.lidar.len());
}

#[test]
fn vls128_gives_about_230k_points_on_128_rings_in_kitti_order() {
    let synthetic = vls128_scan();
    let cloud = &synthetic.scan.lidar;
    let model = LidarModel::vls128();
    let num_points = cloud.len();
    assert!(
        (200_000..260_000).contains(&num_points),
        "{num_points} points"
    );
    assert!(num_points < 128 * 1800, "no holes: every ray returned");
    let rings = cloud.rings.as_ref().unwrap();
    let intensities = cloud.intensities.as_ref().unwrap();
    assert_eq!((rings.len(), intensities.len()), (num_points, num_points));
    let mut seen = [false; 128];
    for &ring in rings {
        seen[ring as usize] = true;
    }
    assert!(seen.iter().all(|s| *s), "rings without points");
    assert!(
        intensities
            .iter()
            .all(|i| (0.0..=255.0).contains(i) && i.fract() == 0.0)
    );
    for (p, &ring) in cloud.positions_m.iter().zip(rings) {
        let p = DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let range_m = p.length();
        assert!(
            range_m >= model.min_range_m && range_m <= model.max_range_m,
            "range {range_m}"
        );
        let elevation = (p.z / p.truncate().length()).atan();
        assert!(
            (elevation - model.elevations_rad[ring as usize]).abs() < 1e-5,
            "ring {ring}"
        );
    }
    // Ring-major, highest ring first; a new ring starts exactly where the azimuth wraps past 0
    // (from a small negative to a positive atan2), never at ±180°: KITTI's convention, which the
    // ring estimation for clouds without a ring field relies on.
    assert!(rings.windows(2).all(|w| w[1] <= w[0]));
    let azimuth = |p: &[f32; 3]| f64::from(p[1]).atan2(f64::from(p[0]));
    let seams: Vec<usize> = (1..num_points)
        .filter(|&i| {
            azimuth(&cloud.positions_m[i - 1]) < 0.0 && azimuth(&cloud.positions_m[i]) >= 0.0
        })
        .collect();
    let ring_changes: Vec<usize> = (1..num_points)
        .filter(|&i| rings[i] != rings[i - 1])
        .collect();
    assert_eq!(seams, ring_changes);
    // Lane paint is brighter than asphalt for the lidar too.
    let (mut paint, mut asphalt) = (Vec::new(), Vec::new());
    for (i, &id) in synthetic.lidar_primitive_ids.iter().enumerate() {
        let p = point_in_world(synthetic, i);
        if id != 0 || p.truncate().length() > 25.0 {
            continue;
        }
        let from_above = synthetic
            .scene
            .intersect(DVec3::new(p.x, p.y, 5.0), DVec3::NEG_Z)
            .unwrap();
        match from_above.surface {
            SurfaceKind::LanePaint => paint.push(intensities[i]),
            SurfaceKind::Asphalt => asphalt.push(intensities[i]),
            _ => {}
        }
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(
        paint.len() > 20 && asphalt.len() > 1000,
        "{} paint, {} asphalt points",
        paint.len(),
        asphalt.len()
    );
    assert!(
        mean(&paint) > 3.0 * mean(&asphalt),
        "paint {} vs asphalt {}",
        mean(&paint),
        mean(&asphalt)
    );
}

#[test]
fn without_the_ring_field_the_points_are_the_same() {
    let with = lidar::simulate_sweep(
        &street::street(5),
        &LidarModel::vlp16(),
        &RigidTransform::new(DQuat::IDENTITY, DVec3::new(1.0, 0.0, 1.9)),
        &lidar::SweepOptions {
            seed: 9,
            ..Default::default()
        },
    );
    let without = lidar::simulate_sweep(
        &street::street(5),
        &LidarModel::vlp16(),
        &RigidTransform::new(DQuat::IDENTITY, DVec3::new(1.0, 0.0, 1.9)),
        &lidar::SweepOptions {
            seed: 9,
            include_ring_field: false,
            ..Default::default()
        },
    );
    assert!(with.cloud.rings.is_some() && without.cloud.rings.is_none());
    assert_eq!(with.cloud.positions_m, without.cloud.positions_m);
    assert_eq!(with.cloud.intensities, without.cloud.intensities);
    let column_major = lidar::simulate_sweep(
        &street::street(5),
        &LidarModel::vlp16(),
        &RigidTransform::new(DQuat::IDENTITY, DVec3::new(1.0, 0.0, 1.9)),
        &lidar::SweepOptions {
            seed: 9,
            point_order: PointOrder::ColumnMajor,
            ..Default::default()
        },
    );
    let sorted = |cloud: &crate::scan::PointCloud| {
        let mut v: Vec<[u32; 3]> = cloud
            .positions_m
            .iter()
            .map(|p| p.map(f32::to_bits))
            .collect();
        v.sort_unstable();
        v
    };
    assert_eq!(sorted(&with.cloud), sorted(&column_major.cloud));
    assert_ne!(with.cloud.positions_m, column_major.cloud.positions_m);
}

/// The colour (8-bit sRGB) the camera should record for a surface point, as the scene itself
/// shades it, seen from `camera_centre`; `None` when something hides it from the camera.
fn expected_colour(
    scene: &Scene,
    camera_centre: DVec3,
    point: DVec3,
    primitive: PrimitiveId,
) -> Option<[f32; 3]> {
    let to_point = point - camera_centre;
    let dir = to_point.normalize_or_zero();
    let hit = scene.intersect(camera_centre, dir)?;
    if hit.primitive != primitive || (hit.distance_m - to_point.length()).abs() > 0.05 {
        return None;
    }
    let linear = scene.shade(&hit, dir, Shadows::Cast);
    Some(linear.to_array().map(render::linear_to_srgb_levels))
}

/// Every `step`-th lidar point that hit a facade: its primitive and its position, lidar frame.
fn facade_points_in_lidar(
    synthetic: &SyntheticScan,
    step: usize,
) -> impl Iterator<Item = (PrimitiveId, DVec3)> + '_ {
    synthetic
        .scan
        .lidar
        .positions_m
        .iter()
        .zip(&synthetic.lidar_primitive_ids)
        .step_by(step)
        .filter(|(_, id)| matches!(synthetic.scene.primitive(**id), Some(Primitive::Facade(_))))
        .map(|(p, id)| {
            (
                *id,
                DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])),
            )
        })
}

/// For lidar points on facades that the camera sees, where the facade's colour is uniform over a
/// few pixels around the point (so that texture edges do not count): the fraction whose pixel
/// (the point projected with `camera_from_lidar`) has the scene's colour at that point within the
/// image noise, and how many were compared.
fn facade_colour_agreement(
    synthetic: &SyntheticScan,
    camera_from_lidar: &RigidTransform,
) -> (f64, usize) {
    let camera = &synthetic.scan.cameras[0];
    let truth = &synthetic.truth[0].camera_from_lidar;
    let world_from_camera = synthetic.base_from_lidar.compose(&truth.inverse());
    let camera_centre = world_from_camera.translation_m;
    let (mut compared, mut agreeing) = (0, 0);
    for (id, point_in_lidar) in facade_points_in_lidar(synthetic, 5) {
        let point_in_world = synthetic.base_from_lidar.transform_point(point_in_lidar);
        let Some(expected) = expected_colour(&synthetic.scene, camera_centre, point_in_world, id)
        else {
            continue;
        };
        // Only points where the scene looks the same within ¾ pixel around the point (sampled
        // every ¼ pixel), as the true camera sees it, so that texture and occlusion edges do not
        // count.
        let Some(true_pixel) = camera.model.project(truth.transform_point(point_in_lidar)) else {
            continue;
        };
        let mut offsets = (-3..=3)
            .flat_map(|i| (-3..=3).map(move |j| (0.25 * f64::from(i), 0.25 * f64::from(j))));
        let is_uniform = offsets.all(|(du, dv)| {
            let Some(ray) = camera.model.unproject(true_pixel + DVec2::new(du, dv)) else {
                return false;
            };
            let ray = world_from_camera.transform_vector(ray);
            synthetic
                .scene
                .intersect(camera_centre, ray)
                .is_some_and(|hit| {
                    let c = synthetic
                        .scene
                        .shade(&hit, ray, Shadows::Cast)
                        .to_array()
                        .map(render::linear_to_srgb_levels);
                    hit.primitive == id && (0..3).all(|k| (c[k] - expected[k]).abs() <= 4.0)
                })
        });
        if !is_uniform {
            continue;
        }
        let Some(pixel) = camera
            .model
            .project(camera_from_lidar.transform_point(point_in_lidar))
        else {
            continue;
        };
        let (u, v) = (pixel.x.round(), pixel.y.round());
        if u < 0.0 || v < 0.0 {
            continue;
        }
        let Some(actual) = camera.image.get(u as u32, v as u32) else {
            continue;
        };
        compared += 1;
        if (0..3).all(|k| (f32::from(actual[k]) - expected[k]).abs() <= 8.0) {
            agreeing += 1;
        }
    }
    (f64::from(agreeing) / compared.max(1) as f64, compared)
}

#[test]
fn the_truth_projects_facade_points_onto_their_own_colour() {
    // Through both lenses: the fisheye's image must be as true to the scene as the other's.
    for lens in [Lens::PlumbBob, Lens::Fisheye] {
        // No supersampling: each pixel is the one ray through its centre, plus noise.
        let options = SynthOptions {
            supersampling: Supersampling::Off,
            lens,
            ..small(LidarPreset::Hdl64, 1, 960, 600)
        };
        let synthetic = synthesize(&options);
        let truth = synthetic.truth[0].camera_from_lidar;
        let (agreement, compared) = facade_colour_agreement(&synthetic, &truth);
        assert!(
            compared > 150,
            "{lens:?}: only {compared} facade points in view"
        );
        assert!(
            agreement > 0.97,
            "{lens:?}: with the truth only {agreement:.3} of {compared} facade points match \
             their colour"
        );
        let guess = synthetic.scan.cameras[0].camera_from_lidar_guess;
        let (agreement_guess, _) = facade_colour_agreement(&synthetic, &guess);
        assert!(
            agreement_guess < 0.5,
            "{lens:?}: the wrong guess matches {agreement_guess:.2} of the points (the truth \
             {agreement:.2})"
        );

        // And geometrically: the pixel's own ray meets the scene where the lidar point is.
        let camera = &synthetic.scan.cameras[0];
        let world_from_camera = synthetic.base_from_lidar.compose(&truth.inverse());
        let mut misses_m = Vec::new();
        for (_, point_in_lidar) in facade_points_in_lidar(&synthetic, 11) {
            let Some(pixel) = camera.model.project(truth.transform_point(point_in_lidar)) else {
                continue;
            };
            if !camera.model.contains_pixel(pixel) {
                continue;
            }
            let ray = world_from_camera.transform_vector(camera.model.unproject(pixel).unwrap());
            let hit = synthetic
                .scene
                .intersect(world_from_camera.translation_m, ray)
                .unwrap();
            misses_m.push(
                (hit.point - synthetic.base_from_lidar.transform_point(point_in_lidar)).length(),
            );
        }
        misses_m.sort_by(f64::total_cmp);
        let median_m = misses_m[misses_m.len() / 2];
        assert!(
            misses_m.len() > 500 && median_m < 0.03,
            "{lens:?}: median {median_m} m over {} points",
            misses_m.len()
        );
    }
}

#[test]
fn the_guess_is_off_by_2_to_6_degrees_and_5_to_25_cm() {
    let synthetic = vls128_scan();
    let truth = &synthetic.truth[0];
    let camera = &synthetic.scan.cameras[0];
    let guess = camera.camera_from_lidar_guess;
    let (angle_rad, distance_m) = truth.camera_from_lidar.distance_to(&guess);
    assert!((angle_rad - truth.initial_guess_error_rad).abs() < 1e-9);
    assert!((distance_m - truth.initial_guess_error_m).abs() < 1e-9);
    assert!(
        (2.0..=6.0).contains(&angle_rad.to_degrees()),
        "{} deg",
        angle_rad.to_degrees()
    );
    assert!((0.05..=0.25).contains(&distance_m), "{distance_m} m");
    // The TF tree composes to the guess, not to the truth.
    let base_from = |child: &str| {
        synthetic
            .scan
            .transforms
            .iter()
            .find(|t| t.child == child)
            .unwrap()
            .parent_from_child
    };
    let from_tf = base_from(CAMERA_NAME)
        .inverse()
        .compose(&base_from(LIDAR_FRAME));
    let (angle, distance) = from_tf.distance_to(&guess);
    assert!(angle < 1e-9 && distance < 1e-9);
    assert_eq!(base_from(LIDAR_FRAME), synthetic.base_from_lidar);
    for seed in 0..200 {
        let (angle_rad, distance_m) = truth
            .camera_from_lidar
            .distance_to(&perturb(&truth.camera_from_lidar, seed));
        assert!(
            (2.0..=6.0).contains(&angle_rad.to_degrees()) && (0.05..=0.25).contains(&distance_m),
            "seed {seed}"
        );
    }
}

#[test]
fn the_sensors_are_mounted_like_on_a_car() {
    for seed in 0..20 {
        let (base_from_lidar, base_from_camera) = mounts(seed);
        assert!((base_from_lidar.translation_m.z - 1.9).abs() < 0.1);
        assert!((base_from_camera.translation_m.z - 1.4).abs() < 0.1);
        assert!(base_from_camera.translation_m.x > base_from_lidar.translation_m.x);
        // The optical axis (z) looks forward, slightly down; the image's x runs to the right
        // (−y) and its y downwards.
        let forward = base_from_camera.transform_vector(DVec3::Z);
        assert!(forward.x > 0.998 && forward.z < 0.0, "{forward}");
        assert!(base_from_camera.transform_vector(DVec3::X).y < -0.99);
        assert!(base_from_camera.transform_vector(DVec3::Y).z < -0.99);
        assert!(base_from_lidar.transform_vector(DVec3::X).x > 0.999);
    }
}

#[test]
fn streets_have_cars_and_poles_in_front_of_walls() {
    for seed in 0..30 {
        let scene = street::street(seed);
        let num_car_bodies = scene
            .primitives()
            .iter()
            .filter(|p| matches!(p, Primitive::Block(b) if matches!(b.material, scene::BlockMaterial::CarPaint { .. })))
            .count();
        assert!(
            (3..=6).contains(&num_car_bodies),
            "seed {seed}: {num_car_bodies} cars"
        );
        let facades: Vec<&Facade> = scene
            .primitives()
            .iter()
            .filter_map(|p| {
                if let Primitive::Facade(f) = p {
                    Some(f)
                } else {
                    None
                }
            })
            .collect();
        let num_windows: u32 = facades
            .iter()
            .map(|f| f.windows.num_columns * f.windows.num_rows)
            .sum();
        assert!(
            facades.len() >= 8 && num_windows > 100,
            "seed {seed}: {} facades, {num_windows} windows",
            facades.len()
        );
        let mut num_poles = 0;
        for pole in scene.primitives().iter().filter_map(|p| {
            if let Primitive::Pole(p) = p {
                Some(p)
            } else {
                None
            }
        }) {
            num_poles += 1;
            let wall_distance_m = facades
                .iter()
                .filter(|f| f.front.axis == scene::HorizontalAxis::Y)
                .filter(|f| pole.centre_m.x > f.bounds.min.x && pole.centre_m.x < f.bounds.max.x)
                .map(|f| (f.front_plane_m() - pole.centre_m.y).abs())
                .fold(f64::INFINITY, f64::min);
            assert!(
                (2.0..=6.0).contains(&wall_distance_m),
                "seed {seed}: pole {wall_distance_m} m from its wall"
            );
        }
        assert!(
            (6..=10).contains(&num_poles),
            "seed {seed}: {num_poles} poles"
        );
        let is_pole_ahead_on_the_right = scene.primitives().iter().any(|p| {
            matches!(p, Primitive::Pole(p) if p.centre_m.y < 0.0 && (5.0..45.0).contains(&p.centre_m.x))
        });
        assert!(is_pole_ahead_on_the_right, "seed {seed}");
    }
}

#[test]
fn a_pole_hides_the_wall_behind_it_from_the_lidar() {
    let synthetic = vls128_scan();
    let scene = &synthetic.scene;
    let origin = synthetic.base_from_lidar.translation_m;
    // The pole that looks widest from the lidar, with nothing in front of it and a wall behind.
    let mut best: Option<(scene::Pole, f64, f64)> = None; // (pole, distance, angular half-width)
    for (id, primitive) in scene.primitives().iter().enumerate() {
        let Primitive::Pole(pole) = primitive else {
            continue;
        };
        let centre = DVec3::new(pole.centre_m.x, pole.centre_m.y, 0.7 * pole.height_m);
        let to_centre = centre - origin;
        let distance_m = to_centre.truncate().length();
        let Some(hit) = scene.intersect(origin, to_centre.normalize_or_zero()) else {
            continue;
        };
        let Some(behind) = scene.intersect(
            centre + to_centre.normalize_or_zero() * (pole.radius_m + 0.01),
            to_centre.normalize_or_zero(),
        ) else {
            continue;
        };
        let is_wall_behind = matches!(
            scene.primitive(behind.primitive),
            Some(Primitive::Facade(_))
        ) && behind.distance_m < 8.0;
        let half_width_rad = (pole.radius_m / distance_m).asin();
        if hit.primitive as usize == id
            && is_wall_behind
            && best.is_none_or(|b| half_width_rad > b.2)
        {
            best = Some((*pole, distance_m, half_width_rad));
        }
    }
    let (pole, pole_distance_m, half_width_rad) = best.expect("no pole in front of a wall");
    assert!(
        half_width_rad > 0.25_f64.to_radians(),
        "the widest pole spans only ±{:.2}°",
        half_width_rad.to_degrees()
    );
    let pole_azimuth = (pole.centre_m.y - origin.y).atan2(pole.centre_m.x - origin.x);
    let angle_to_pole = |p: DVec3| {
        let a = (p.y - origin.y).atan2(p.x - origin.x) - pole_azimuth;
        (a + core::f64::consts::PI).rem_euclid(core::f64::consts::TAU) - core::f64::consts::PI
    };
    let (mut on_pole, mut behind_pole, mut beside_pole_on_wall) = (0, 0, 0);
    for i in 0..synthetic.scan.lidar.len() {
        let p = point_in_world(synthetic, i);
        if p.z < 2.0 || p.z > pole.height_m - 0.3 {
            continue;
        }
        let angle = angle_to_pole(p).abs();
        let range_m = (p - origin).truncate().length();
        if angle < 0.7 * half_width_rad {
            if range_m < pole_distance_m + 0.2 {
                on_pole += 1;
            } else {
                behind_pole += 1;
            }
        } else if angle > 3.0 * half_width_rad + 0.5_f64.to_radians()
            && angle < 3.0 * half_width_rad + 1.5_f64.to_radians()
            && range_m > pole_distance_m + 1.0
        {
            beside_pole_on_wall += 1;
        }
    }
    assert!(on_pole >= 5, "only {on_pole} returns from the pole");
    assert_eq!(
        behind_pole, 0,
        "{behind_pole} returns from behind the pole ({on_pole} from it)"
    );
    assert!(
        beside_pole_on_wall >= 20,
        "the wall beside the pole gave only {beside_pole_on_wall} returns"
    );
}

#[test]
fn the_image_shows_sky_above_and_road_below() {
    let synthetic = synthesize(&small(LidarPreset::Vlp16, 2, 160, 100));
    let image = &synthetic.scan.cameras[0].image;
    let mean = |rows: std::ops::Range<u32>| {
        let mut sum = [0.0_f64; 3];
        let mut n = 0.0;
        for y in rows {
            for x in 60..100 {
                let c = image.get(x, y).unwrap();
                for k in 0..3 {
                    sum[k] += f64::from(c[k]);
                }
                n += 1.0;
            }
        }
        sum.map(|s| s / n)
    };
    let top = mean(0..5);
    let bottom = mean(90..100);
    assert!(
        top[2] > top[0] + 20.0,
        "top centre is not sky blue: {top:?}"
    );
    assert!(
        (bottom[0] - bottom[2]).abs() < 15.0 && bottom[0] < 140.0,
        "bottom centre is not asphalt: {bottom:?}"
    );
    // The image has texture and edges: many distinct values.
    let mut values: Vec<u8> = image.pixels.clone();
    values.sort_unstable();
    values.dedup();
    assert!(values.len() > 150);
    // The far end of the street is at the image centre, not hidden by the camera's pitch.
    let centre = synthetic
        .scene
        .intersect(DVec3::new(1.8, 0.0, 1.4), DVec3::X);
    assert!(centre.is_some_and(|h| h.surface.is_facade()
        || h.surface == SurfaceKind::CarPaint
        || h.surface == SurfaceKind::CarGlass));
}

/// Writes the image of a synthetic scan as a binary PPM.
fn write_ppm(path: &std::path::Path, image: &crate::scan::RgbImage) {
    let mut bytes = format!("P6\n{} {}\n255\n", image.width, image.height).into_bytes();
    bytes.extend_from_slice(&image.pixels);
    std::fs::write(path, bytes).unwrap();
}

/// CPU seconds this thread has used (from /proc, 10 ms resolution): timings that depend less on
/// what else the machine is running than wall time.
fn thread_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap()
        .split_whitespace()
        .collect();
    // After the command name: state is field 3, utime 14 and stime 15 (1-based, whole line).
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    ticks / 100.0
}

/// Wall and CPU seconds of a closure.
fn timed<T>(f: impl FnOnce() -> T) -> (T, f64, f64) {
    let (wall, cpu) = (std::time::Instant::now(), thread_cpu_seconds());
    let value = f();
    (
        value,
        wall.elapsed().as_secs_f64(),
        thread_cpu_seconds() - cpu,
    )
}

/// Release timing of every preset at the default image size; also leaves the default picture in
/// the temp directory as `synth_vls128.ppm`.
/// Run with `cargo test -p xrcal-shared --release synth::tests::timing -- --ignored --nocapture`.
#[test]
#[ignore]
fn timing() {
    for preset in LidarPreset::ALL {
        let options = SynthOptions::new(preset, 7);
        let scene = street::street(options.seed);
        let (base_from_lidar, base_from_camera) = mounts(sub_seed(options.seed, 1));
        let (sweep, wall, cpu) = timed(|| {
            lidar::simulate_sweep(
                &scene,
                &options.lidar,
                &base_from_lidar,
                &lidar::SweepOptions::default(),
            )
        });
        println!(
            "{preset}: {} points, sweep {wall:.3} s wall, {cpu:.2} s cpu ({} primitives)",
            sweep.cloud.len(),
            scene.primitives().len()
        );
        if preset == LidarPreset::Vls128 {
            let model = camera_model(1920, 1200);
            for (supersampling, shadows) in [
                (Supersampling::Off, Shadows::Ignored),
                (Supersampling::Off, Shadows::Cast),
                (Supersampling::Edges, Shadows::Cast),
                (Supersampling::Grid2x2, Shadows::Cast),
            ] {
                let render_options = render::RenderOptions {
                    supersampling,
                    shadows,
                    ..Default::default()
                };
                let (image, wall, cpu) = timed(|| {
                    render::render_image(&scene, &model, &base_from_camera, &render_options)
                });
                println!(
                    "render 1920×1200 {supersampling:?} {shadows:?}: {wall:.3} s wall, {cpu:.2} s cpu"
                );
                if supersampling == Supersampling::Edges {
                    write_ppm(&std::env::temp_dir().join("synth_vls128.ppm"), &image);
                }
            }
        }
        let (synthetic, wall, cpu) = timed(|| synthesize(&options));
        println!(
            "{preset}: synthesize {wall:.3} s wall, {cpu:.2} s cpu, {} points",
            synthetic.scan.lidar.len()
        );
    }
}

/// Point counts over many seeds.
#[test]
#[ignore]
fn point_counts() {
    for preset in LidarPreset::ALL {
        let model = preset.model();
        let counts: Vec<usize> = (0..20)
            .map(|seed| {
                let scene = street::street(seed);
                let (base_from_lidar, _) = mounts(sub_seed(seed, 1));
                lidar::simulate_sweep(
                    &scene,
                    &model,
                    &base_from_lidar,
                    &lidar::SweepOptions::default(),
                )
                .cloud
                .len()
            })
            .collect();
        println!(
            "{preset}: max {} counts {counts:?}",
            model.num_rings() * model.num_columns as usize
        );
    }
}
