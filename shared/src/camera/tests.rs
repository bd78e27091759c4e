use glam::{DVec2, DVec3};

use super::{CameraModel, CameraModelError, Distortion, MIN_PROJECTION_DEPTH};

// Reference values from OpenCV (opencv-python-headless 5.1.0.95, numpy 2.4.6), printed by:
//
// import numpy as np, cv2
// K = lambda fx, fy, cx, cy: np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
// cams = {"plumb_bob": (K(1000.5, 998.25, 962.3, 598.7), [-0.28, 0.07, 1e-4, -2e-4, 0.01]),
//         "rational": (K(800.2, 799.6, 641.1, 401.3), [1.2, 0.3, 3e-4, -2e-4, 0.01, 1.5, 0.6, 0.05]),
//         "fisheye": (K(800.0, 801.5, 961.2, 539.8), [-0.01, 0.005, -0.002, 0.0005])}
// P = [[0, 0, 5], [1.2, -0.4, 3], [-2.5, 1.1, 4], [3, 1.8, 3.5], [-0.7, -0.9, 1.5], [0.05, 0.02, 20]]
// PF = P[:3] + [[4, 2, 1], [-3, -1.5, 1.2], P[5]]
// UV = {"plumb_bob": [[0, 0], [1919, 1199], [100, 900], [1500.5, 200.25]],
//       "rational": [[0, 0], [1279, 799], [200, 650], [900.5, 100.25]],
//       "fisheye": [[0, 0], [1919, 1079], [100, 900], [1500.5, 200.25]]}
// z = np.zeros(3)
// for name, (k, d) in cams.items():
//     d, f = np.array(d), name == "fisheye"
//     p, uv = np.array(PF if f else P, float), np.array(UV[name], float).reshape(-1, 1, 2)
//     if f:
//         px = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), z, z, k, d)[0]
//         xy = cv2.fisheye.undistortPoints(uv, k, d, criteria=(3, 100, 1e-15))
//     else:
//         px = cv2.projectPoints(p, z, z, k, d)[0]
//         xy = cv2.undistortPoints(uv, k, d, criteria=(1, 500, 0))
//     print(name)
//     for a, b in [*zip(p, px.reshape(-1, 2)), *zip(uv.reshape(-1, 2), xy.reshape(-1, 2))]:
//         print(f"    ({[float(v) for v in a]}, [{float(b[0])!r}, {float(b[1])!r}]),")
//
// The undistortPoints results, projected back with projectPoints, land within 3e-13 px of the
// input pixels, so they are converged references (the default criteria would stop after 5 steps).

/// `(point_in_camera, pixel)` from `cv2.projectPoints` / `cv2.fisheye.projectPoints`.
type ProjectionReference = ([f64; 3], [f64; 2]);
/// `(pixel, normalized (x/z, y/z))` from `cv2.undistortPoints` / `cv2.fisheye.undistortPoints`.
type UndistortReference = ([f64; 2], [f64; 2]);

const PLUMB_BOB_PROJECTIONS: [ProjectionReference; 6] = [
    ([0.0, 0.0, 5.0], [962.3, 598.7]),
    ([1.2, -0.4, 3.0], [1343.376522600823, 471.96607258161873]),
    ([-2.5, 1.1, 4.0], [408.1887010097838, 841.9662607264638]),
    ([3.0, 1.8, 3.5], [1648.0284526181704, 1009.4312365177047]),
    ([-0.7, -0.9, 1.5], [558.9762843731139, 81.51309995061729]),
    ([0.05, 0.02, 20.0], [964.8012414707466, 599.6982478986874]),
];
const PLUMB_BOB_UNDISTORTIONS: [UndistortReference; 4] = [
    ([0.0, 0.0], [-1.2007125185111824, -0.7492755238043332]),
    ([1919.0, 1199.0], [1.1966954903385947, 0.7520180956731198]),
    ([100.0, 900.0], [-1.1141258058310504, 0.3901150094023377]),
    ([1500.5, 200.25], [0.6278742659466393, -0.46585247940835517]),
];
const RATIONAL_PROJECTIONS: [ProjectionReference; 6] = [
    ([0.0, 0.0, 5.0], [641.1, 401.3]),
    ([1.2, -0.4, 3.0], [945.3833559185982, 299.9814351124163]),
    ([-2.5, 1.1, 4.0], [197.69893636878504, 596.3292186801812]),
    ([3.0, 1.8, 3.5], [1187.526128562799, 729.2454046888297]),
    ([-0.7, -0.9, 1.5], [318.21188483171403, -13.273188734480584]),
    ([0.05, 0.02, 20.0], [643.1004936884383, 402.0995996801663]),
];
const RATIONAL_UNDISTORTIONS: [UndistortReference; 4] = [
    ([0.0, 0.0], [-1.132377442244477, -0.7104242690721884]),
    ([1279.0, 799.0], [1.121850060175851, 0.6989005488506468]),
    ([200.0, 650.0], [-0.6295245830869828, 0.35509178382666107]),
    ([900.5, 100.25], [0.35105259939676253, -0.4077455420912664]),
];
const FISHEYE_PROJECTIONS: [ProjectionReference; 6] = [
    ([0.0, 0.0, 5.0], [961.2, 539.8]),
    ([1.2, -0.4, 3.0], [1263.5878000450855, 438.81507427660995]),
    ([-2.5, 1.1, 4.0], [523.8324501994528, 732.6025501408262]),
    ([4.0, 2.0, 1.0], [1919.8269681854083, 1020.0121968753779]),
    ([-3.0, -1.5, 1.2], [90.08282584759354, 103.42474057302877]),
    ([0.05, 0.02, 20.0], [963.1999950216893, 540.601498004942]),
];
const FISHEYE_UNDISTORTIONS: [UndistortReference; 4] = [
    ([0.0, 0.0], [-4.736164936142176, -2.6548035921302846]),
    ([1919.0, 1079.0], [4.6271920924428835, 2.6000340781427425]),
    ([100.0, 900.0], [-2.2123765887280524, 0.9236027168750239]),
    ([1500.5, 200.25], [0.8718252659999493, -0.5478847669988006]),
];

fn plumb_bob_opencv() -> CameraModel {
    CameraModel {
        width: 1920,
        height: 1200,
        fx: 1000.5,
        fy: 998.25,
        cx: 962.3,
        cy: 598.7,
        distortion: Distortion::PlumbBob {
            k1: -0.28,
            k2: 0.07,
            p1: 1e-4,
            p2: -2e-4,
            k3: 0.01,
        },
    }
}

/// KITTI-sized, with the barrel distortion of a typical automotive lens (k3 = 0).
fn plumb_bob_kitti() -> CameraModel {
    CameraModel {
        width: 1242,
        height: 375,
        fx: 721.5377,
        fy: 721.5377,
        cx: 609.5593,
        cy: 172.854,
        distortion: Distortion::PlumbBob {
            k1: -0.28,
            k2: 0.07,
            p1: 1e-4,
            p2: -2e-4,
            k3: 0.0,
        },
    }
}

fn plumb_bob_wide() -> CameraModel {
    CameraModel {
        width: 1920,
        height: 1200,
        fx: 1000.0,
        fy: 1000.0,
        cx: 959.5,
        cy: 599.5,
        distortion: Distortion::PlumbBob {
            k1: -0.28,
            k2: 0.07,
            p1: 1e-4,
            p2: -2e-4,
            k3: 0.0,
        },
    }
}

fn rational_opencv() -> CameraModel {
    CameraModel {
        width: 1280,
        height: 800,
        fx: 800.2,
        fy: 799.6,
        cx: 641.1,
        cy: 401.3,
        distortion: Distortion::RationalPolynomial {
            k1: 1.2,
            k2: 0.3,
            p1: 3e-4,
            p2: -2e-4,
            k3: 0.01,
            k4: 1.5,
            k5: 0.6,
            k6: 0.05,
        },
    }
}

/// About 140° across and 160° across the diagonal: the corners lie near 80° off-axis.
fn equidistant_opencv() -> CameraModel {
    CameraModel {
        width: 1920,
        height: 1080,
        fx: 800.0,
        fy: 801.5,
        cx: 961.2,
        cy: 539.8,
        distortion: Distortion::Equidistant {
            k1: -0.01,
            k2: 0.005,
            k3: -0.002,
            k4: 0.0005,
        },
    }
}

/// Strong barrel distortion whose polynomial folds at r = 1 (`1 − 1.05 s + 0.05 s²` = 0 at s = 1).
fn plumb_bob_folding() -> CameraModel {
    CameraModel {
        distortion: Distortion::PlumbBob {
            k1: -0.35,
            k2: 0.01,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
        ..CameraModel::pinhole(1920, 1200, 1000.0, 1000.0, 959.5, 599.5)
    }
}

fn all_test_cameras() -> [(&'static str, CameraModel); 6] {
    [
        (
            "pinhole",
            CameraModel::pinhole(640, 480, 500.0, 510.0, 319.5, 239.5),
        ),
        ("plumb_bob 1920x1200 (OpenCV reference)", plumb_bob_opencv()),
        ("plumb_bob 1242x375", plumb_bob_kitti()),
        ("plumb_bob 1920x1200, fx 1000", plumb_bob_wide()),
        ("rational_polynomial 1280x800", rational_opencv()),
        ("equidistant 1920x1080", equidistant_opencv()),
    ]
}

#[test]
fn project_matches_opencv_project_points() {
    let cases = [
        (plumb_bob_opencv(), &PLUMB_BOB_PROJECTIONS),
        (rational_opencv(), &RATIONAL_PROJECTIONS),
        (equidistant_opencv(), &FISHEYE_PROJECTIONS),
    ];
    for (camera, references) in cases {
        for &(point, expected) in references {
            let point = DVec3::from_array(point);
            let expected = DVec2::from_array(expected);
            let pixel = camera.project(point).expect("reference point projects");
            let error_px = (pixel - expected).length();
            assert!(
                error_px <= 1e-6,
                "{:?}: {point} → {pixel}, OpenCV {expected} (error {error_px:e} px)",
                camera.distortion
            );
            let (pixel_with_jacobian, _) = camera
                .project_with_jacobian(point)
                .expect("reference point projects");
            assert_eq!(pixel, pixel_with_jacobian);
        }
    }
}

#[test]
fn unproject_matches_opencv_undistort_points() {
    let cases = [
        (plumb_bob_opencv(), &PLUMB_BOB_UNDISTORTIONS),
        (rational_opencv(), &RATIONAL_UNDISTORTIONS),
        (equidistant_opencv(), &FISHEYE_UNDISTORTIONS),
    ];
    for (camera, references) in cases {
        for &(pixel, expected) in references {
            let pixel = DVec2::from_array(pixel);
            let expected = DVec2::from_array(expected);
            let ray = camera.unproject(pixel).expect("reference pixel unprojects");
            let normalized = DVec2::new(ray.x / ray.z, ray.y / ray.z);
            // 1e-9 in normalized coordinates is 1e-6 px at these focal lengths.
            let error = (normalized - expected).length() / (1.0 + expected.length());
            assert!(
                error <= 1e-9,
                "{:?}: {pixel} → {normalized}, OpenCV {expected} (error {error:e})",
                camera.distortion
            );
        }
    }
}

/// Pixels on a grid over the whole image, edges and corners (±0.5 px) included.
fn pixel_grid(camera: &CameraModel, columns: usize, rows: usize) -> Vec<DVec2> {
    let mut pixels = Vec::with_capacity(columns * rows);
    for row in 0..rows {
        let v = -0.5 + f64::from(camera.height) * row as f64 / (rows - 1) as f64;
        for column in 0..columns {
            let u = -0.5 + f64::from(camera.width) * column as f64 / (columns - 1) as f64;
            pixels.push(DVec2::new(u, v));
        }
    }
    pixels
}

#[test]
fn project_of_unproject_is_identity_over_the_whole_image() {
    for (name, camera) in all_test_cameras() {
        let mut worst_error_px: f64 = 0.0;
        for pixel in pixel_grid(&camera, 161, 101) {
            let ray = camera
                .unproject(pixel)
                .unwrap_or_else(|| panic!("{name}: {pixel} does not unproject"));
            assert!(
                (ray.length() - 1.0).abs() <= 1e-12 && ray.z > 0.0,
                "{name}: ray {ray}"
            );
            let reprojected = camera
                .project(ray)
                .unwrap_or_else(|| panic!("{name}: ray {ray} of {pixel} does not project"));
            worst_error_px = worst_error_px.max((reprojected - pixel).length());
        }
        eprintln!("{name}: worst project∘unproject error {worst_error_px:.3e} px");
        assert!(
            worst_error_px <= 1e-6,
            "{name}: worst round-trip error {worst_error_px:e} px"
        );
    }
}

#[test]
fn unproject_of_project_gives_the_points_direction() {
    for (name, camera) in all_test_cameras() {
        for pixel in pixel_grid(&camera, 23, 17) {
            let ray = camera.unproject(pixel).expect("grid pixel unprojects");
            // A point along that ray, slightly rotated, at some distance.
            let point = (ray + DVec3::new(0.01, -0.007, 0.0)) * 7.5;
            let Some(projected) = camera.project(point) else {
                continue;
            };
            let direction = camera
                .unproject(projected)
                .expect("projected point unprojects");
            // |a × b| / (|a| |b|) = sin(angle), accurate for small angles (unlike acos of the dot).
            let angle_rad = direction.cross(point).length() / (direction.length() * point.length());
            assert!(
                angle_rad <= 1e-9,
                "{name}: {point} → {projected} → {direction} ({angle_rad:e} rad)"
            );
        }
    }
}

/// Row-major 2×N Jacobians agree entry by entry, relative to their largest entry.
fn assert_jacobians_close<const N: usize>(
    what: &str,
    analytic: [[f64; N]; 2],
    numeric: [[f64; N]; 2],
) {
    let scale = analytic
        .iter()
        .flatten()
        .fold(0.0_f64, |m, v| m.max(v.abs()));
    for row in 0..2 {
        for column in 0..N {
            let difference = (analytic[row][column] - numeric[row][column]).abs();
            assert!(
                difference <= 1e-6 * scale,
                "{what}: J[{row}][{column}] analytic {} vs central difference {} (scale {scale})",
                analytic[row][column],
                numeric[row][column]
            );
        }
    }
}

#[test]
fn distort_jacobian_matches_central_differences() {
    let points = [
        DVec2::new(0.0, 0.0),
        DVec2::new(1e-9, -2e-9),
        DVec2::new(0.1, 0.05),
        DVec2::new(-0.6, 0.3),
        DVec2::new(0.9, -0.55),
        DVec2::new(-1.1, -0.7),
        DVec2::new(2.5, 1.5),
        DVec2::new(-3.0, 4.0),
    ];
    let step = 1e-6;
    for (name, camera) in all_test_cameras() {
        for &point in &points {
            if point.length() > camera.max_valid_radius() {
                continue;
            }
            let (value, analytic) = camera.distort_with_jacobian(point);
            assert_eq!(value, camera.distort(point), "{name}: value at {point}");
            let dx = (camera.distort(point + DVec2::X * step)
                - camera.distort(point - DVec2::X * step))
                / (2.0 * step);
            let dy = (camera.distort(point + DVec2::Y * step)
                - camera.distort(point - DVec2::Y * step))
                / (2.0 * step);
            let numeric = [[dx.x, dy.x], [dx.y, dy.y]];
            assert_jacobians_close(&format!("{name} distort at {point}"), analytic, numeric);
        }
    }
}

#[test]
fn project_jacobian_matches_central_differences() {
    let points = [
        DVec3::new(0.0, 0.0, 4.0),
        DVec3::new(0.3, -0.2, 2.0),
        DVec3::new(-2.5, 1.1, 4.0),
        DVec3::new(3.0, 1.8, 3.5),
        DVec3::new(-20.0, -9.0, 15.0),
        DVec3::new(4.0, 2.0, 1.0),
    ];
    for (name, camera) in all_test_cameras() {
        for &point in &points {
            let Some((pixel, analytic)) = camera.project_with_jacobian(point) else {
                continue;
            };
            assert_eq!(Some(pixel), camera.project(point));
            let step = 1e-6 * point.length();
            let mut numeric = [[0.0; 3]; 2];
            for (axis, direction) in [DVec3::X, DVec3::Y, DVec3::Z].into_iter().enumerate() {
                let plus = camera
                    .project(point + direction * step)
                    .expect("neighbour projects");
                let minus = camera
                    .project(point - direction * step)
                    .expect("neighbour projects");
                let derivative = (plus - minus) / (2.0 * step);
                numeric[0][axis] = derivative.x;
                numeric[1][axis] = derivative.y;
            }
            assert_jacobians_close(&format!("{name} project at {point}"), analytic, numeric);
        }
    }
}

#[test]
fn far_off_axis_point_beyond_the_fold_is_not_a_ghost() {
    let camera = plumb_bob_folding();
    let point = DVec3::new(80_f64.to_radians().sin(), 0.0, 80_f64.to_radians().cos()) * 10.0;
    // The raw polynomial folds back and would put this point inside the image…
    let ghost = camera.distort(DVec2::new(point.x / point.z, point.y / point.z));
    let ghost_pixel = DVec2::new(
        camera.fx * ghost.x + camera.cx,
        camera.fy * ghost.y + camera.cy,
    );
    assert!(
        camera.contains_pixel(ghost_pixel),
        "test premise: the raw polynomial gives a ghost, got {ghost_pixel}"
    );
    // …so it must not project at all.
    assert_eq!(camera.project(point), None);
    assert_eq!(camera.project_with_jacobian(point), None);

    // The fold is where d(r·R)/dr = 1 − 1.05 r² + 0.05 r⁴ vanishes: r = 1.
    let max_radius = camera.max_valid_radius();
    assert!(
        (max_radius - 1.0).abs() <= 1e-9,
        "max valid radius {max_radius}"
    );
    assert!(camera.project(DVec3::new(0.99, 0.0, 1.0)).is_some());
    assert!(camera.project(DVec3::new(0.0, 1.01, 1.0)).is_none());
    // Pixels beyond the largest distorted radius (0.66 here) are reached by no ray.
    assert_eq!(
        camera.unproject(DVec2::new(camera.cx + 0.8 * camera.fx, camera.cy)),
        None
    );
    let inside = camera
        .unproject(DVec2::new(camera.cx + 0.6 * camera.fx, camera.cy))
        .expect("inside the fold");
    assert!(inside.x / inside.z < 1.0);
}

#[test]
fn max_valid_radius_matches_closed_forms() {
    // 1 − 0.84 s + 0.35 s² has no real root: the brief's barrel lens never folds.
    assert_eq!(plumb_bob_kitti().max_valid_radius(), f64::INFINITY);
    assert_eq!(
        CameraModel::pinhole(10, 10, 1.0, 1.0, 4.5, 4.5).max_valid_radius(),
        f64::INFINITY
    );
    // Equidistant: dθ_d/dθ = 1 − 0.9 θ² vanishes at θ = √(1/0.9).
    let fisheye = Distortion::Equidistant {
        k1: -0.3,
        k2: 0.0,
        k3: 0.0,
        k4: 0.0,
    };
    let expected = (1.0_f64 / 0.9).sqrt().tan();
    assert!(
        (fisheye.max_valid_radius() - expected).abs() <= 1e-9 * expected,
        "{}",
        fisheye.max_valid_radius()
    );
    // Rational: the denominator 1 − 0.1 s³ reaches zero at s = 10^(1/3) (the slope stays positive).
    let rational = Distortion::RationalPolynomial {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
        k4: 0.0,
        k5: 0.0,
        k6: -0.1,
    };
    let expected = 10_f64.powf(1.0 / 3.0).sqrt();
    assert!(
        (rational.max_valid_radius() - expected).abs() <= 1e-9 * expected,
        "{}",
        rational.max_valid_radius()
    );
    // A fold beyond the scanned 89.9° is still found: 1 − 1e-18 s³ vanishes at r = 1000.
    let far_fold = Distortion::PlumbBob {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: -1e-18 / 7.0,
    };
    let far_radius = far_fold.max_valid_radius();
    assert!((far_radius - 1000.0).abs() <= 1e-6, "{far_radius}");
    // The memoized value is the computed one.
    for (_, camera) in all_test_cameras() {
        let computed = camera.distortion.compute_max_valid_radius();
        assert_eq!(camera.max_valid_radius().to_bits(), computed.to_bits());
    }
    // Non-finite coefficients reject every point.
    let broken = CameraModel {
        distortion: Distortion::PlumbBob {
            k1: f64::NAN,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
        ..plumb_bob_kitti()
    };
    assert!(broken.max_valid_radius().is_nan());
    assert_eq!(broken.project(DVec3::new(0.1, 0.1, 1.0)), None);
    assert_eq!(broken.unproject(DVec2::new(10.0, 10.0)), None);
}

#[test]
fn pinhole_projects_by_the_opencv_convention() {
    let camera = CameraModel::pinhole(640, 480, 500.0, 510.0, 319.5, 239.5);
    assert_eq!(
        camera.project(DVec3::new(0.0, 0.0, 3.0)),
        Some(DVec2::new(319.5, 239.5))
    );
    assert_eq!(
        camera.project(DVec3::new(1.0, -0.5, 2.0)),
        Some(DVec2::new(319.5 + 250.0, 239.5 - 127.5))
    );
    let ray = camera
        .unproject(DVec2::new(319.5 + 250.0, 239.5 - 127.5))
        .expect("unprojects");
    assert!(
        (ray - DVec3::new(1.0, -0.5, 2.0) / DVec3::new(1.0, -0.5, 2.0).length()).length() <= 1e-15
    );
}

#[test]
fn points_behind_or_at_the_camera_do_not_project() {
    for (name, camera) in all_test_cameras() {
        for point in [
            DVec3::new(0.0, 0.0, 0.0),
            DVec3::new(0.1, 0.2, -1.0),
            DVec3::new(0.0, 0.0, -5.0),
            DVec3::new(1.0, 0.0, MIN_PROJECTION_DEPTH),
            DVec3::new(f64::NAN, 0.0, 1.0),
            DVec3::new(0.0, 0.0, f64::NAN),
        ] {
            assert_eq!(camera.project(point), None, "{name}: {point}");
            assert_eq!(camera.project_with_jacobian(point), None, "{name}: {point}");
        }
        assert_eq!(camera.unproject(DVec2::new(f64::NAN, 0.0)), None, "{name}");
    }
    // Equidistant covers only the front hemisphere: 100° off-axis is not projected.
    let point = DVec3::new(100_f64.to_radians().sin(), 0.0, 100_f64.to_radians().cos());
    assert_eq!(equidistant_opencv().project(point), None);
}

#[test]
fn contains_pixel_uses_pixel_edges() {
    let camera = CameraModel::pinhole(4, 3, 1.0, 1.0, 1.5, 1.0);
    assert!(camera.contains_pixel(DVec2::new(-0.5, -0.5)));
    assert!(camera.contains_pixel(DVec2::new(3.49, 2.49)));
    assert!(!camera.contains_pixel(DVec2::new(3.5, 1.0)));
    assert!(!camera.contains_pixel(DVec2::new(1.0, 2.5)));
    assert!(!camera.contains_pixel(DVec2::new(-0.51, 1.0)));
    assert!(!camera.contains_pixel(DVec2::new(f64::NAN, 1.0)));
}

#[test]
fn scaled_camera_sees_the_resized_image() {
    for (name, camera) in all_test_cameras() {
        let factor = 0.5;
        let half = camera.scaled(factor);
        assert_eq!(half.distortion, camera.distortion);
        for point in [DVec3::new(0.3, -0.2, 2.0), DVec3::new(-1.5, 0.7, 3.0)] {
            let full = camera.project(point).expect("projects");
            let scaled = half.project(point).expect("projects");
            // Pixel edges scale: the edge at −0.5 stays at −0.5.
            let expected = (full + 0.5) * factor - 0.5;
            assert!(
                (scaled - expected).length() <= 1e-9,
                "{name}: {scaled} vs {expected}"
            );
        }
    }
    let odd = CameraModel::pinhole(1241, 375, 700.0, 700.0, 620.0, 187.0).scaled(0.5);
    assert_eq!((odd.width, odd.height), (621, 188));
    assert_eq!((odd.cx, odd.cy, odd.fx), (309.75, 93.25, 350.0));
}

const K_TYPICAL: [f64; 9] = [721.5, 0.0, 609.5, 0.0, 720.25, 172.8, 0.0, 0.0, 1.0];

fn from_info(model: &str, d: &[f64]) -> Result<CameraModel, CameraModelError> {
    CameraModel::from_camera_info(1242, 375, model, d, &K_TYPICAL)
}

#[test]
fn from_camera_info_reads_k_and_the_models() {
    let camera = from_info("plumb_bob", &[-0.28, 0.07, 1e-4, -2e-4, 0.01]).expect("valid");
    assert_eq!(
        camera,
        CameraModel {
            width: 1242,
            height: 375,
            fx: 721.5,
            fy: 720.25,
            cx: 609.5,
            cy: 172.8,
            distortion: Distortion::PlumbBob {
                k1: -0.28,
                k2: 0.07,
                p1: 1e-4,
                p2: -2e-4,
                k3: 0.01
            },
        }
    );
    let d8 = [1.2, 0.3, 3e-4, -2e-4, 0.01, 1.5, 0.6, 0.05];
    let rational = from_info("rational_polynomial", &d8).expect("valid");
    assert_eq!(rational.distortion.coefficients(), d8.to_vec());
    assert_eq!(rational.distortion.ros_model_name(), "rational_polynomial");
    let d4 = [-0.01, 0.005, -0.002, 0.0005];
    for name in ["equidistant", "fisheye", " Equidistant "] {
        let fisheye = from_info(name, &d4).expect("valid");
        assert_eq!(
            fisheye.distortion,
            Distortion::Equidistant {
                k1: -0.01,
                k2: 0.005,
                k3: -0.002,
                k4: 0.0005
            }
        );
    }
}

#[test]
fn from_camera_info_pads_and_trims_coefficients() {
    // plumb_bob: fewer than 5 are zero-padded; more are fine when the extra ones are zero.
    assert_eq!(
        from_info("plumb_bob", &[-0.2, 0.05, 1e-3, 2e-3])
            .expect("valid")
            .distortion,
        Distortion::PlumbBob {
            k1: -0.2,
            k2: 0.05,
            p1: 1e-3,
            p2: 2e-3,
            k3: 0.0
        }
    );
    assert_eq!(
        from_info("plumb_bob", &[-0.2]).expect("valid").distortion,
        Distortion::PlumbBob {
            k1: -0.2,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0
        }
    );
    assert_eq!(
        from_info("plumb_bob", &[-0.2, 0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0])
            .expect("valid")
            .distortion,
        Distortion::PlumbBob {
            k1: -0.2,
            k2: 0.05,
            p1: 0.0,
            p2: 0.0,
            k3: 0.01
        }
    );
    // rational_polynomial: 5 are padded; 12 and 14 are trimmed when the extra terms are zero.
    let five = [0.5, 0.1, 0.0, 0.0, 0.01];
    let padded = Distortion::RationalPolynomial {
        k1: 0.5,
        k2: 0.1,
        p1: 0.0,
        p2: 0.0,
        k3: 0.01,
        k4: 0.0,
        k5: 0.0,
        k6: 0.0,
    };
    assert_eq!(
        from_info("rational_polynomial", &five)
            .expect("valid")
            .distortion,
        padded
    );
    let mut fourteen = [0.0; 14];
    fourteen[..8].copy_from_slice(&[0.5, 0.1, 0.0, 0.0, 0.01, 0.4, 0.0, 0.0]);
    let trimmed = Distortion::RationalPolynomial {
        k1: 0.5,
        k2: 0.1,
        p1: 0.0,
        p2: 0.0,
        k3: 0.01,
        k4: 0.4,
        k5: 0.0,
        k6: 0.0,
    };
    assert_eq!(
        from_info("rational_polynomial", &fourteen)
            .expect("valid")
            .distortion,
        trimmed
    );
    assert_eq!(
        from_info("rational_polynomial", &fourteen[..12])
            .expect("valid")
            .distortion,
        trimmed
    );
    // No distortion: an empty model name with an all-zero or empty D, or any model with all zeros.
    for (model, d) in [
        ("", &[][..]),
        ("", &[0.0; 5][..]),
        ("plumb_bob", &[0.0; 5][..]),
        ("plumb_bob", &[][..]),
    ] {
        assert_eq!(
            from_info(model, d).expect("valid").distortion,
            Distortion::None,
            "{model:?} {d:?}"
        );
    }
    assert_eq!(
        from_info("rational_polynomial", &[0.0; 8])
            .expect("valid")
            .distortion,
        Distortion::None
    );
    assert_eq!(
        from_info("equidistant", &[0.0; 4])
            .expect("valid")
            .distortion,
        Distortion::None
    );
}

#[test]
fn from_camera_info_rejects_bad_input_with_numbers_in_the_message() {
    let d5 = [-0.28, 0.07, 0.0, 0.0, 0.0];
    let with_k = |k: [f64; 9]| CameraModel::from_camera_info(1242, 375, "plumb_bob", &d5, &k);
    let cases: Vec<(
        Result<CameraModel, CameraModelError>,
        CameraModelError,
        &[&str],
    )> = vec![
        (
            CameraModel::from_camera_info(0, 375, "plumb_bob", &d5, &K_TYPICAL),
            CameraModelError::ZeroImageSize {
                width: 0,
                height: 375,
            },
            &["0x375"],
        ),
        (
            with_k([721.5, 0.0, f64::NAN, 0.0, 720.25, 172.8, 0.0, 0.0, 1.0]),
            CameraModelError::NonFinite {
                matrix: "K",
                index: 2,
                value: f64::NAN,
            },
            &["K[2] = NaN"],
        ),
        (
            from_info("plumb_bob", &[0.1, f64::INFINITY]),
            CameraModelError::NonFinite {
                matrix: "D",
                index: 1,
                value: f64::INFINITY,
            },
            &["D[1] = inf"],
        ),
        (
            with_k([721.5, 0.5, 609.5, 0.0, 720.25, 172.8, 0.0, 0.0, 1.0]),
            CameraModelError::SkewNotSupported { skew: 0.5 },
            &["0.5", "K[1] = 0"],
        ),
        (
            with_k([721.5, 0.0, 609.5, 0.0, 720.25, 172.8, 0.0, 0.0, 2.0]),
            CameraModelError::NotPinholeMatrix {
                k: [721.5, 0.0, 609.5, 0.0, 720.25, 172.8, 0.0, 0.0, 2.0],
            },
            &["2.0", "K[8] must be 1"],
        ),
        (
            with_k([721.5, 0.0, 609.5, 3.0, 720.25, 172.8, 0.0, 0.0, 1.0]),
            CameraModelError::NotPinholeMatrix {
                k: [721.5, 0.0, 609.5, 3.0, 720.25, 172.8, 0.0, 0.0, 1.0],
            },
            &["3.0"],
        ),
        (
            with_k([721.5, 0.0, 609.5, 0.0, -720.25, 172.8, 0.0, 0.0, 1.0]),
            CameraModelError::NonPositiveFocalLength {
                fx: 721.5,
                fy: -720.25,
            },
            &["-720.25"],
        ),
        (
            with_k([0.0, 0.0, 609.5, 0.0, 720.25, 172.8, 0.0, 0.0, 1.0]),
            CameraModelError::NonPositiveFocalLength {
                fx: 0.0,
                fy: 720.25,
            },
            &["fx = K[0] = 0"],
        ),
        (
            from_info("radtan", &d5),
            CameraModelError::UnknownDistortionModel {
                name: "radtan".to_owned(),
            },
            &[
                "\"radtan\"",
                "plumb_bob",
                "rational_polynomial",
                "equidistant",
            ],
        ),
        (
            from_info("plumbbob", &[0.0; 5]),
            CameraModelError::UnknownDistortionModel {
                name: "plumbbob".to_owned(),
            },
            &["\"plumbbob\""],
        ),
        (
            from_info("", &[0.0, 0.0, 0.003]),
            CameraModelError::MissingDistortionModel {
                count: 3,
                index: 2,
                value: 0.003,
            },
            &["D[2] = 0.003", "3 coefficients"],
        ),
        (
            from_info("plumb_bob", &[-0.28, 0.07, 0.0, 0.0, 0.0, 0.02]),
            CameraModelError::NonzeroExtraCoefficient {
                model: "plumb_bob",
                used: 5,
                index: 5,
                value: 0.02,
                instead: "send at most 5 coefficients [k1, k2, p1, p2, k3] (or rational_polynomial if they are k4..k6)",
            },
            &["D[5] = 0.02", "rational_polynomial"],
        ),
        (
            from_info(
                "rational_polynomial",
                &[0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e-3],
            ),
            CameraModelError::NonzeroExtraCoefficient {
                model: "rational_polynomial",
                used: 8,
                index: 11,
                value: 1e-3,
                instead: "thin-prism and tilt terms (s1..s4, tau_x, tau_y) are not supported: calibrate without them and send 8 coefficients",
            },
            &["D[11] = 0.001", "8 coefficients"],
        ),
        (
            from_info("rational_polynomial", &[0.1, 0.0, 0.0, 0.0, 0.0, 0.2]),
            CameraModelError::CoefficientCount {
                model: "rational_polynomial",
                count: 6,
                expected: "8 ([k1, k2, p1, p2, k3, k4, k5, k6]; also 4, 5, or 12 and 14 with zero thin-prism/tilt terms)",
            },
            &["got 6", "8"],
        ),
        (
            from_info("equidistant", &[-0.01, 0.005, -0.002, 0.0005, 0.0001]),
            CameraModelError::CoefficientCount {
                model: "equidistant",
                count: 5,
                expected: "exactly 4 ([k1, k2, k3, k4])",
            },
            &["got 5", "exactly 4"],
        ),
    ];
    for (result, expected, message_parts) in cases {
        // NaN != NaN, so compare the Debug form.
        let error = result.expect_err("invalid input");
        assert_eq!(format!("{error:?}"), format!("{expected:?}"));
        let message = error.to_string();
        for part in message_parts {
            assert!(
                message.contains(part),
                "{message:?} should contain {part:?}"
            );
        }
    }
}

#[test]
fn undistort_inverts_distort_in_normalized_coordinates() {
    for (name, camera) in all_test_cameras() {
        for normalized in [
            DVec2::new(0.0, 0.0),
            DVec2::new(0.2, -0.1),
            DVec2::new(-0.8, 0.5),
            DVec2::new(1e-10, 0.0),
        ] {
            let distorted = camera.distort(normalized);
            let back = camera.undistort(distorted).expect("undistorts");
            assert!(
                (back - normalized).length() <= 1e-12,
                "{name}: {normalized} → {distorted} → {back}"
            );
        }
    }
}

#[test]
fn equidistant_does_not_unproject_past_ninety_degrees() {
    let camera = equidistant_opencv();
    // θ_d(90°) ≈ 1.5625 here, i.e. 1250 px from the centre along u.
    let inside = camera
        .unproject(DVec2::new(camera.cx + 1240.0, camera.cy))
        .expect("below 90°");
    assert!(inside.z > 0.0 && inside.z < 0.05, "{inside}");
    assert_eq!(
        camera.unproject(DVec2::new(camera.cx + 1260.0, camera.cy)),
        None
    );
}

#[test]
fn radius_memo_survives_many_distortions() {
    // More distortions than memo slots, visited twice: every answer is the computed one.
    let distortions: Vec<Distortion> = (0..20)
        .map(|i| Distortion::PlumbBob {
            k1: -0.3 - 0.01 * f64::from(i),
            k2: 0.01,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        })
        .collect();
    for _ in 0..2 {
        for distortion in &distortions {
            assert_eq!(
                distortion.max_valid_radius().to_bits(),
                distortion.compute_max_valid_radius().to_bits()
            );
        }
    }
}
