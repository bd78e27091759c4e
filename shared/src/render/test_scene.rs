//! A synthetic scene with known colours that exercises every branch of the projection shader: a
//! wall with a pole in front of it, seen from a viewer beside the camera so that the pole's shadow
//! (wall the camera cannot see) is in the picture, as are wall beyond the image's edge and
//! background. The wgpu test (server) and the browser's self-test (client) render it and compare
//! with [`super::reference`] through [`compare`].

use glam::DVec3;
use image::{Rgba, RgbaImage};

use super::reference::{ReferencePixel, SurfaceShade, UnseenReason, reference_color};
use crate::camera::{CameraModel, Distortion};
use crate::mesh::SurfaceMesh;
use crate::pose::RigidTransform;

/// What the test renders where the camera does not see.
pub const UNSEEN_COLOR: [f32; 4] = [1.0, 0.0, 1.0, 1.0];
/// What the test clears to.
pub const BACKGROUND_COLOR: [f32; 4] = [0.0, 0.0, 0.0, 1.0];
/// A pixel mismatches when a channel differs by more than this (of 255): bilinear weights are
/// quantized on GPUs (8 bits of sub-texel position on most, lavapipe included), which moves a
/// colour by up to ~1/256 of the step between neighbouring texels.
pub const CHANNEL_TOLERANCE: u8 = 6;

/// Lidar frame: x forward, y left, z up (metres).
pub fn wall_and_pole() -> SurfaceMesh {
    let mut mesh = SurfaceMesh {
        vertices_m: Vec::new(),
        vertex_intensities: Vec::new(),
        triangles: Vec::new(),
    };
    // The wall: x = 12 m, y ∈ [−20, 20], z ∈ [−4, 9], as a 10 × 5 grid of quads (a lidar mesh
    // has many triangles; the shader must not care where their edges are). Wider than either
    // camera sees, so some of it is off the image.
    let (columns, rows) = (10_u32, 5_u32);
    for row in 0..=rows {
        for column in 0..=columns {
            let y = -20.0 + 40.0 * column as f32 / columns as f32;
            let z = -4.0 + 13.0 * row as f32 / rows as f32;
            mesh.vertices_m.push([12.0, y, z]);
        }
    }
    let index = |column: u32, row: u32| row * (columns + 1) + column;
    for row in 0..rows {
        for column in 0..columns {
            let (a, b) = (index(column, row), index(column + 1, row));
            let (c, d) = (index(column + 1, row + 1), index(column, row + 1));
            mesh.triangles.push([a, b, c]);
            mesh.triangles.push([a, c, d]);
        }
    }
    // The pole: a 16-sided prism of radius 0.35 m at (7, 0.8), z ∈ [−4, 3.5].
    let sides = 16_u32;
    let base = mesh.vertices_m.len() as u32;
    for side in 0..sides {
        let angle = std::f32::consts::TAU * side as f32 / sides as f32;
        let (x, y) = (7.0 + 0.35 * angle.cos(), 0.8 + 0.35 * angle.sin());
        mesh.vertices_m.push([x, y, -4.0]);
        mesh.vertices_m.push([x, y, 3.5]);
    }
    for side in 0..sides {
        let next = (side + 1) % sides;
        let (bottom, top) = (base + 2 * side, base + 2 * side + 1);
        let (next_bottom, next_top) = (base + 2 * next, base + 2 * next + 1);
        mesh.triangles.push([bottom, next_bottom, next_top]);
        mesh.triangles.push([bottom, next_top, top]);
    }
    mesh.vertex_intensities = vec![0.0; mesh.vertices_m.len()];
    mesh
}

/// 320 × 240, 8 × 6 blocks of 40 px, each its own colour, so a misplaced projection shows as a
/// wrong colour, not as a slightly different shade.
pub fn block_image() -> RgbaImage {
    RgbaImage::from_fn(320, 240, |u, v| {
        let (column, row) = (u / 40, v / 40);
        Rgba([
            (30 + column * 28) as u8,
            (40 + row * 40) as u8,
            (230 - (column + row) * 15) as u8,
            255,
        ])
    })
}

/// How a rendered picture compares with the reference, pixel by pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Comparison {
    pub num_pixels: usize,
    pub num_mismatched: usize,
    /// Pixels with every channel equal to the reference's (after rounding).
    pub num_exact: usize,
    pub max_channel_difference: u8,
    /// Pixels the reference shades so, and how many of them the GPU shows otherwise.
    pub num_occluded: usize,
    pub num_occluded_mismatched: usize,
    pub num_outside_image: usize,
    pub num_textured: usize,
    pub num_background: usize,
}

pub fn compare(
    picture: &RgbaImage,
    reference: &[ReferencePixel],
    camera_image: &RgbaImage,
) -> Comparison {
    let mut comparison = Comparison {
        num_pixels: reference.len(),
        num_mismatched: 0,
        num_exact: 0,
        max_channel_difference: 0,
        num_occluded: 0,
        num_occluded_mismatched: 0,
        num_outside_image: 0,
        num_textured: 0,
        num_background: 0,
    };
    for (gpu_pixel, reference_pixel) in picture.pixels().zip(reference) {
        let expected = reference_color(
            reference_pixel,
            camera_image,
            UNSEEN_COLOR,
            BACKGROUND_COLOR,
        )
        .map(|channel| (channel * 255.0).round().clamp(0.0, 255.0) as u8);
        let difference = gpu_pixel
            .0
            .iter()
            .zip(expected)
            .map(|(gpu, expected)| gpu.abs_diff(expected))
            .max()
            .unwrap_or(0);
        comparison.max_channel_difference = comparison.max_channel_difference.max(difference);
        comparison.num_exact += usize::from(difference == 0);
        let is_mismatched = difference > CHANNEL_TOLERANCE;
        comparison.num_mismatched += usize::from(is_mismatched);
        match reference_pixel {
            ReferencePixel::Background => comparison.num_background += 1,
            ReferencePixel::Surface { shade, .. } => match shade {
                SurfaceShade::Textured { .. } => comparison.num_textured += 1,
                SurfaceShade::Unseen(UnseenReason::Occluded) => {
                    comparison.num_occluded += 1;
                    comparison.num_occluded_mismatched += usize::from(is_mismatched);
                }
                SurfaceShade::Unseen(_) => comparison.num_outside_image += 1,
            },
        }
    }
    comparison
}

/// The camera of the scene: 320 × 240 (the size of [`block_image`]) with `distortion`.
pub fn camera(distortion: Distortion, focal_length_px: f64) -> CameraModel {
    CameraModel {
        width: 320,
        height: 240,
        fx: focal_length_px,
        fy: focal_length_px,
        cx: 159.5,
        cy: 119.5,
        distortion,
    }
}

/// The camera a little right of the lidar, turned slightly left.
pub fn camera_from_lidar() -> RigidTransform {
    RigidTransform::optical_looking_at(DVec3::new(0.2, -0.5, 0.3), DVec3::new(12.0, 0.5, 0.8))
}

/// The viewer, 4 m to the left and above, looking at the wall, so it sees wall the pole hides
/// from the camera: a 256 × 192 pinhole.
pub fn viewer() -> (CameraModel, RigidTransform) {
    (
        CameraModel::pinhole(256, 192, 170.0, 170.0, 127.5, 95.5),
        RigidTransform::optical_looking_at(DVec3::new(-2.0, 4.0, 2.0), DVec3::new(12.0, 0.0, 1.0)),
    )
}

/// The viewer's near and far planes, metres.
pub const VIEWER_DEPTH_RANGE_M: [f64; 2] = [0.5, 100.0];

/// The distortions the tests render: a plumb_bob and an equidistant camera with their focal
/// lengths in pixels.
pub fn distortions() -> [(Distortion, f64); 2] {
    [
        (
            Distortion::PlumbBob {
                k1: -0.25,
                k2: 0.06,
                p1: 0.0008,
                p2: -0.0005,
                k3: 0.0,
            },
            260.0,
        ),
        (
            Distortion::Equidistant {
                k1: 0.04,
                k2: -0.01,
                k3: 0.002,
                k4: 0.0,
            },
            220.0,
        ),
    ]
}
