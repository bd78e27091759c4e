use std::collections::BTreeMap;
use std::path::PathBuf;

use glam::{DQuat, DVec2, DVec3, DVec4};
use image::{Rgba, RgbaImage};

use super::reference::{ProjectionReference, SurfaceShade, UnseenReason, sample_bilinear};
use super::*;
use crate::camera::{CameraModel, Distortion};
use crate::mesh::SurfaceMesh;
use crate::pose::RigidTransform;

fn shader_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("shaders")
}

/// Every `.wgsl` file in `shared/shaders/`, by stem, read from disk (so a new file is covered
/// without touching this test).
fn shader_files() -> BTreeMap<String, String> {
    let mut files = BTreeMap::new();
    for entry in std::fs::read_dir(shader_dir()).expect("shared/shaders exists") {
        let path = entry.expect("readable entry").path();
        if path.extension().is_some_and(|ext| ext == "wgsl") {
            let stem = path
                .file_stem()
                .and_then(|s| s.to_str())
                .expect("UTF-8 name");
            let source = std::fs::read_to_string(&path).expect("readable shader");
            files.insert(stem.to_owned(), source);
        }
    }
    files
}

fn parse_and_validate(name: &str, source: &str) -> naga::Module {
    let module = naga::front::wgsl::parse_str(source).unwrap_or_else(|e| {
        panic!(
            "{name}.wgsl does not parse:\n{}",
            e.emit_to_string_with_path(source, name)
        )
    });
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::empty(),
    )
    .validate(&module)
    .unwrap_or_else(|e| {
        panic!(
            "{name}.wgsl does not validate:\n{}",
            e.emit_to_string_with_path(source, name)
        )
    });
    module
}

#[test]
fn every_wgsl_file_parses_and_validates() {
    let files = shader_files();
    assert!(
        files.len() >= 5,
        "expected the five shaders, found {files:?}"
    );
    for (name, source) in &files {
        let module = parse_and_validate(name, source);
        for (stage, entry_point) in [
            (naga::ShaderStage::Vertex, shaders::VERTEX_ENTRY_POINT),
            (naga::ShaderStage::Fragment, shaders::FRAGMENT_ENTRY_POINT),
        ] {
            assert!(
                module
                    .entry_points
                    .iter()
                    .any(|e| e.stage == stage && e.name == entry_point),
                "{name}.wgsl has no {stage:?} entry point `{entry_point}`"
            );
        }
    }
}

#[test]
fn the_included_sources_are_the_files() {
    let files = shader_files();
    let included: BTreeMap<String, String> = shaders::ALL
        .iter()
        .map(|s| (s.name.to_owned(), s.source.to_owned()))
        .collect();
    assert_eq!(
        included.keys().collect::<Vec<_>>(),
        files.keys().collect::<Vec<_>>(),
        "shaders::ALL must list every file in shared/shaders/"
    );
    assert_eq!(included, files);
}

/// Offsets of a WGSL struct's members and its size, as naga lays it out.
fn wgsl_layout(source_name: &str, struct_name: &str) -> (BTreeMap<String, u32>, u32) {
    let source = shaders::ALL
        .iter()
        .find(|s| s.name == source_name)
        .expect("known shader")
        .source;
    let module = parse_and_validate(source_name, source);
    let (_, ty) = module
        .types
        .iter()
        .find(|(_, ty)| ty.name.as_deref() == Some(struct_name))
        .unwrap_or_else(|| panic!("{source_name}.wgsl has no struct {struct_name}"));
    let naga::TypeInner::Struct { members, span } = &ty.inner else {
        panic!("{struct_name} is not a struct");
    };
    let offsets = members
        .iter()
        .map(|m| (m.name.clone().expect("named member"), m.offset))
        .collect();
    (offsets, *span)
}

/// Checks that a Rust uniform has a field of the same name at the same offset for every WGSL
/// member, and the same size; extra Rust fields may only be padding.
fn assert_layout(
    source_name: &str,
    struct_name: &str,
    rust_size: usize,
    rust_offsets: &[(&str, usize)],
) {
    let (wgsl_offsets, wgsl_size) = wgsl_layout(source_name, struct_name);
    assert_eq!(
        rust_size, wgsl_size as usize,
        "{struct_name}: Rust size {rust_size} != WGSL size {wgsl_size}"
    );
    for (member, offset) in &wgsl_offsets {
        let rust_offset = rust_offsets
            .iter()
            .find(|(name, _)| name == member)
            .map(|(_, offset)| *offset)
            .unwrap_or_else(|| panic!("{struct_name}.{member} has no Rust field"));
        assert_eq!(
            rust_offset, *offset as usize,
            "{struct_name}.{member}: Rust offset {rust_offset} != WGSL offset {offset}"
        );
    }
    for (name, _) in rust_offsets {
        assert!(
            wgsl_offsets.contains_key(*name) || name.starts_with("_padding"),
            "{struct_name}: Rust field {name} is not in the WGSL struct"
        );
    }
}

macro_rules! offsets {
    ($ty:ty { $($field:ident),* $(,)? }) => {
        &[$((stringify!($field), std::mem::offset_of!($ty, $field))),*]
    };
}

#[test]
fn uniform_structs_match_the_wgsl_layout() {
    for source in ["projection", "points", "lines", "panel"] {
        assert_layout(
            source,
            "View",
            size_of::<ViewUniform>(),
            offsets!(ViewUniform { clip_from_lidar }),
        );
    }
    assert_layout(
        "projection",
        "Projection",
        size_of::<ProjectionUniform>(),
        offsets!(ProjectionUniform {
            camera_from_lidar,
            focal_length_px,
            principal_point_px,
            image_size_px,
            distortion_model,
            _padding0,
            distortion_coefficients,
            max_valid_radius_squared,
            min_depth_m,
            occlusion_bias_m,
            occlusion_bias_per_m,
            depth_window_min,
            depth_window_max,
            unseen_color,
        }),
    );
    assert_layout(
        "camera_depth",
        "CameraDepth",
        size_of::<CameraDepthUniform>(),
        offsets!(CameraDepthUniform {
            clip_from_lidar,
            camera_from_lidar
        }),
    );
    assert_layout(
        "points",
        "Points",
        size_of::<PointsUniform>(),
        offsets!(PointsUniform {
            viewport_size_px,
            point_size_px,
            color_mode,
            ramp_min,
            ramp_max,
            opacity,
            _padding,
        }),
    );
    assert_layout(
        "panel",
        "Panel",
        size_of::<PanelUniform>(),
        offsets!(PanelUniform { tint }),
    );
}

#[test]
fn the_shader_constants_match_the_rust_codes() {
    let projection = shaders::PROJECTION.source;
    for (name, code) in [
        ("DISTORTION_NONE", DistortionModelCode::None as u32),
        ("DISTORTION_PLUMB_BOB", DistortionModelCode::PlumbBob as u32),
        (
            "DISTORTION_RATIONAL_POLYNOMIAL",
            DistortionModelCode::RationalPolynomial as u32,
        ),
        (
            "DISTORTION_EQUIDISTANT",
            DistortionModelCode::Equidistant as u32,
        ),
    ] {
        let declaration = format!("const {name}: u32 = {code}u;");
        assert!(projection.contains(&declaration), "missing `{declaration}`");
    }
    let points = shaders::POINTS.source;
    for (name, code) in [
        ("COLOR_BY_RANGE", PointColorMode::Range as u32),
        ("COLOR_BY_INTENSITY", PointColorMode::Intensity as u32),
    ] {
        let declaration = format!("const {name}: u32 = {code}u;");
        assert!(points.contains(&declaration), "missing `{declaration}`");
    }
}

fn test_camera(distortion: Distortion) -> CameraModel {
    CameraModel {
        width: 640,
        height: 480,
        fx: 500.0,
        fy: 510.0,
        cx: 319.0,
        cy: 241.0,
        distortion,
    }
}

fn ndc(clip_from_camera: glam::DMat4, point: DVec3) -> DVec3 {
    let clip = clip_from_camera * DVec4::new(point.x, point.y, point.z, 1.0);
    clip.truncate() / clip.w
}

#[test]
fn pinhole_clip_matrices_put_the_image_corners_on_the_ndc_corners() {
    let camera = test_camera(Distortion::None);
    let window = NormalizedWindow::of_pinhole_image(&camera);
    // The outer corner of the top-left pixel, at depth 2 m, and of the bottom-right one at 50 m.
    let top_left = DVec3::new(window.min.x * 2.0, window.min.y * 2.0, 2.0);
    let bottom_right = DVec3::new(window.max.x * 50.0, window.max.y * 50.0, 50.0);
    let cases = [
        (
            ClipConvention::Wgpu,
            DVec3::new(-1.0, 1.0, 0.0),
            DVec3::new(1.0, -1.0, 1.0),
        ),
        (
            ClipConvention::GlTexture,
            DVec3::new(-1.0, -1.0, -1.0),
            DVec3::new(1.0, 1.0, 1.0),
        ),
        (
            ClipConvention::GlCanvas,
            DVec3::new(-1.0, 1.0, -1.0),
            DVec3::new(1.0, -1.0, 1.0),
        ),
    ];
    for (convention, expected_top_left, expected_bottom_right) in cases {
        let clip_from_camera = window.clip_from_camera(2.0, 50.0, convention);
        let got_top_left = ndc(clip_from_camera, top_left);
        let got_bottom_right = ndc(clip_from_camera, bottom_right);
        assert!(
            got_top_left.abs_diff_eq(expected_top_left, 1e-12),
            "{convention:?}: {got_top_left}"
        );
        assert!(
            got_bottom_right.abs_diff_eq(expected_bottom_right, 1e-12),
            "{convention:?}: {got_bottom_right}"
        );
        // w is the camera z, which the depth pass relies on.
        let clip = clip_from_camera * DVec4::new(1.0, 2.0, 7.0, 1.0);
        assert_eq!(clip.w, 7.0);
    }
}

#[test]
fn a_pixel_centre_rendered_by_the_pinhole_window_is_the_models_pixel() {
    // What the GPU test relies on: pixel (i, j) of a render with this matrix shows the ray that
    // CameraModel::project sends to (i, j).
    let camera = test_camera(Distortion::None);
    let window = NormalizedWindow::of_pinhole_image(&camera);
    let clip_from_camera = window.clip_from_camera(0.1, 100.0, ClipConvention::Wgpu);
    let point = DVec3::new(0.7, -0.4, 3.0);
    let pixel = camera.project(point).expect("in front");
    let ndc = ndc(clip_from_camera, point);
    // wgpu: framebuffer x = (ndc.x + 1) / 2 · width, y = (1 − ndc.y) / 2 · height, centres at + 0.5.
    let framebuffer = DVec2::new(
        (ndc.x + 1.0) * 0.5 * f64::from(camera.width) - 0.5,
        (1.0 - ndc.y) * 0.5 * f64::from(camera.height) - 0.5,
    );
    assert!(
        framebuffer.abs_diff_eq(pixel, 1e-9),
        "{framebuffer} vs {pixel}"
    );
}

#[test]
fn the_covering_window_holds_every_pixels_ray() {
    let distortions = [
        Distortion::None,
        Distortion::PlumbBob {
            k1: -0.28,
            k2: 0.07,
            p1: 0.001,
            p2: -0.0008,
            k3: 0.0,
        },
        Distortion::Equidistant {
            k1: -0.01,
            k2: 0.003,
            k3: 0.0,
            k4: 0.0,
        },
    ];
    for distortion in distortions {
        let camera = test_camera(distortion);
        let window = NormalizedWindow::covering_image(&camera, 0.01);
        for v in (0..camera.height).step_by(7) {
            for u in (0..camera.width).step_by(7) {
                let ray = camera
                    .unproject(DVec2::new(f64::from(u), f64::from(v)))
                    .expect("unprojects");
                let normalized = DVec2::new(ray.x / ray.z, ray.y / ray.z);
                let is_inside =
                    normalized.cmpge(window.min).all() && normalized.cmple(window.max).all();
                assert!(
                    is_inside,
                    "{distortion:?}: pixel ({u}, {v}) → {normalized} outside {window:?}"
                );
            }
        }
    }
}

#[test]
fn the_projection_uniform_carries_the_model() {
    let camera = test_camera(Distortion::RationalPolynomial {
        k1: 0.1,
        k2: 0.2,
        p1: 0.3,
        p2: 0.4,
        k3: 0.5,
        k4: 0.6,
        k5: 0.7,
        k6: 0.8,
    });
    let camera_from_lidar =
        RigidTransform::new(DQuat::from_rotation_z(0.3), DVec3::new(1.0, 2.0, 3.0));
    let window = NormalizedWindow::covering_image(&camera, 0.0);
    let uniform = ProjectionUniform::new(
        &camera,
        &camera_from_lidar,
        &window,
        OcclusionBias::default(),
        [0.1, 0.2, 0.3, 1.0],
    );
    assert_eq!(uniform.distortion_model, 2);
    assert_eq!(
        uniform.distortion_coefficients,
        [[0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8]]
    );
    assert_eq!(
        uniform.camera_from_lidar[3],
        [1.0, 2.0, 3.0, 1.0],
        "column-major"
    );
    assert_eq!(uniform.image_size_px, [640.0, 480.0]);
    let bytes: &[u8] = bytemuck::bytes_of(&uniform);
    assert_eq!(bytes.len(), 176);

    let pinhole = ProjectionUniform::new(
        &test_camera(Distortion::None),
        &camera_from_lidar,
        &window,
        OcclusionBias::default(),
        [0.0; 4],
    );
    assert_eq!(
        pinhole.max_valid_radius_squared,
        f32::MAX,
        "no limit without distortion"
    );
    assert_eq!(pinhole.distortion_coefficients, [[0.0; 4]; 2]);
}

/// A unit square at `x_m` in front of an identity-rotation camera (camera frame = lidar frame).
fn square_at(z_m: f32, half_size_m: f32) -> SurfaceMesh {
    let h = half_size_m;
    SurfaceMesh {
        vertices_m: vec![[-h, -h, z_m], [h, -h, z_m], [h, h, z_m], [-h, h, z_m]],
        vertex_intensities: vec![0.0; 4],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    }
}

#[test]
fn the_reference_projects_with_the_camera_model_and_occludes() {
    // k2 = 0: the radial map folds at r = 1/√0.6 ≈ 1.29.
    let camera = test_camera(Distortion::PlumbBob {
        k1: -0.2,
        k2: 0.0,
        p1: 0.001,
        p2: 0.002,
        k3: 0.0,
    });
    // An occluder 1 m square at z = 2 m; the points behind it at z = 5 m.
    let mesh = square_at(2.0, 0.5);
    let reference = ProjectionReference {
        camera: &camera,
        camera_from_lidar: RigidTransform::IDENTITY,
        occlusion_bias: OcclusionBias::default(),
        mesh: &mesh,
    };
    let on_occluder = DVec3::new(0.1, 0.2, 2.0);
    assert_eq!(
        reference.shade(on_occluder),
        SurfaceShade::Textured {
            pixel: camera.project(on_occluder).expect("in front")
        }
    );
    assert_eq!(
        reference.shade(DVec3::new(0.1, 0.2, 5.0)),
        SurfaceShade::Unseen(UnseenReason::Occluded)
    );
    let beside = DVec3::new(2.0, 0.2, 5.0);
    assert!(matches!(
        reference.shade(beside),
        SurfaceShade::Textured { .. }
    ));
    assert_eq!(
        reference.shade(DVec3::new(0.0, 0.0, -1.0)),
        SurfaceShade::Unseen(UnseenReason::BehindCamera)
    );
    assert_eq!(
        reference.shade(DVec3::new(30.0, 0.0, 5.0)),
        SurfaceShade::Unseen(UnseenReason::OutsideValidRadius),
        "beyond the plumb_bob fold"
    );
    assert_eq!(
        reference.shade(DVec3::new(4.0, 0.0, 5.0)),
        SurfaceShade::Unseen(UnseenReason::OutsideImage)
    );
    let depth = reference
        .nearest_surface_depth_m(DVec3::new(0.2, -0.1, 8.0))
        .expect("the ray hits the occluder");
    assert!((depth - 2.0).abs() < 1e-6, "{depth}");
}

#[test]
fn bilinear_sampling_matches_a_linear_sampler() {
    let mut image = RgbaImage::new(2, 1);
    image.put_pixel(0, 0, Rgba([0, 100, 200, 255]));
    image.put_pixel(1, 0, Rgba([200, 100, 0, 255]));
    let middle = sample_bilinear(&image, DVec2::new(0.5, 0.0));
    assert!((middle[0] - 100.0 / 255.0).abs() < 1e-6);
    assert!((middle[2] - 100.0 / 255.0).abs() < 1e-6);
    // Clamped to the edge beyond the border.
    assert_eq!(
        sample_bilinear(&image, DVec2::new(-3.0, 5.0)),
        [0.0, 100.0 / 255.0, 200.0 / 255.0, 1.0]
    );
}
