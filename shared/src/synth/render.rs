//! Camera rendering by ray casting: rays through the camera model's own
//! [`CameraModel::unproject`], so the image carries the lens distortion its `CameraInfo` describes.

use std::ops::Range;

use glam::{DVec2, DVec3, Vec3};

use super::noise::{approx_gaussian, hash3};
use super::scene::{PrimitiveId, Scene, Shadows, SurfaceKind};
use crate::camera::CameraModel;
use crate::pose::RigidTransform;
use crate::scan::RgbImage;

/// Rays per pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Supersampling {
    /// One ray through the pixel centre: aliased edges.
    Off,
    /// One ray through the centre, and four more on a 2×2 grid (at ±¼ pixel) where a neighbour
    /// sees another surface or is much brighter or darker: smooth geometric and shadow edges for
    /// a fraction of the cost of `Grid2x2`.
    #[default]
    Edges,
    /// Four rays on a 2×2 grid in every pixel: four times the cost of `Off`.
    Grid2x2,
}

/// How to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    /// Rays per pixel.
    pub supersampling: Supersampling,
    /// Whether surfaces in shadow lose the sunlight.
    pub shadows: Shadows,
    /// Standard deviation of the per-channel sensor noise, in 8-bit levels.
    pub noise_sigma_levels: f32,
    /// Seed of the sensor noise.
    pub seed: u64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            supersampling: Supersampling::Edges,
            shadows: Shadows::Cast,
            noise_sigma_levels: 1.5,
            seed: 0,
        }
    }
}

/// Difference (in square-root encoding, roughly perceptual) between neighbouring pixels above
/// which [`Supersampling::Edges`] supersamples a pixel even when both see the same surface (shadow
/// edges, window frames); neighbours on different primitives or surfaces always count.
const EDGE_CONTRAST: f32 = 0.15;

/// The 2×2 grid of sub-pixel offsets.
const GRID_2X2: [DVec2; 4] = [
    DVec2::new(-0.25, -0.25),
    DVec2::new(0.25, -0.25),
    DVec2::new(-0.25, 0.25),
    DVec2::new(0.25, 0.25),
];

/// Linear radiance (RGB) seen along the ray through a (sub)pixel position: the shaded surface,
/// or the sky when the ray hits nothing; `None` when no modelled ray reaches the pixel.
pub fn pixel_radiance(
    scene: &Scene,
    camera: &CameraModel,
    world_from_camera: &RigidTransform,
    pixel: DVec2,
    shadows: Shadows,
) -> Option<Vec3> {
    let ray_in_camera = camera.unproject(pixel)?;
    Some(trace(scene, world_from_camera, ray_in_camera, shadows).0)
}

/// What a sample saw, to tell geometric edges from texture: the primitive and surface kind, or
/// `None` for the sky.
type SampleTag = Option<(PrimitiveId, SurfaceKind)>;

/// Radiance along a unit ray in the camera frame, and what it hit.
fn trace(
    scene: &Scene,
    world_from_camera: &RigidTransform,
    ray_in_camera: DVec3,
    shadows: Shadows,
) -> (Vec3, SampleTag) {
    let ray_in_world = world_from_camera.transform_vector(ray_in_camera);
    let origin = world_from_camera.translation_m;
    match scene.intersect(origin, ray_in_world) {
        Some(hit) => (
            scene.shade(&hit, ray_in_world, shadows),
            Some((hit.primitive, hit.surface)),
        ),
        None => (scene.sky_colour(ray_in_world), None),
    }
}

/// The sRGB transfer curve, from linear `[0, 1]` (clamped) to `[0, 255]` (not rounded).
pub fn linear_to_srgb_levels(linear: f32) -> f32 {
    let c = linear.clamp(0.0, 1.0);
    let encoded = if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    };
    255.0 * encoded
}

/// [`linear_to_srgb_levels`] as a table, linearly interpolated (within 0.01 levels of it).
struct SrgbTable {
    levels: Vec<f32>,
}

impl SrgbTable {
    const SIZE: usize = 4096;

    fn new() -> Self {
        let levels = (0..=Self::SIZE)
            .map(|i| linear_to_srgb_levels(i as f32 / Self::SIZE as f32))
            .collect();
        Self { levels }
    }

    fn levels(&self, linear: f32) -> f32 {
        let x = linear.clamp(0.0, 1.0) * Self::SIZE as f32;
        let i = (x as usize).min(Self::SIZE - 1);
        let t = x - i as f32;
        self.levels[i] + (self.levels[i + 1] - self.levels[i]) * t
    }
}

/// Renders the image the camera at `world_from_camera` sees of the scene.
pub fn render_image(
    scene: &Scene,
    camera: &CameraModel,
    world_from_camera: &RigidTransform,
    options: &RenderOptions,
) -> RgbImage {
    let mut pixels = vec![0_u8; camera.width as usize * camera.height as usize * 3];
    render_rows(
        scene,
        camera,
        world_from_camera,
        options,
        0..camera.height,
        &mut pixels,
    );
    RgbImage {
        width: camera.width,
        height: camera.height,
        pixels,
    }
}

/// Renders the image rows `rows` into `out` (`rows.len() × width × 3` bytes, R G B), so that a
/// caller with threads can split the work; the result does not depend on the split.
///
/// # Panics
///
/// When `out` has the wrong length or `rows` reaches below the image.
pub fn render_rows(
    scene: &Scene,
    camera: &CameraModel,
    world_from_camera: &RigidTransform,
    options: &RenderOptions,
    rows: Range<u32>,
    out: &mut [u8],
) {
    let width = camera.width as usize;
    assert!(
        rows.end <= camera.height,
        "rows {rows:?} reach below the image of {} rows",
        camera.height
    );
    assert_eq!(
        out.len(),
        rows.len() * width * 3,
        "output buffer does not match {} rows of {width} pixels",
        rows.len()
    );
    if rows.is_empty() {
        return;
    }
    // Rays and one sample through each pixel centre, with a row of margin above and below for
    // the sub-pixel rays and the edge test.
    let first_row = rows.start.saturating_sub(1);
    let end_row = (rows.end + 1).min(camera.height);
    let band = |yy: u32, xx: u32| (yy - first_row) as usize * width + xx as usize;
    let rays: Vec<Option<DVec3>> = (first_row..end_row)
        .flat_map(|y| (0..camera.width).map(move |x| (x, y)))
        .map(|(x, y)| camera.unproject(DVec2::new(f64::from(x), f64::from(y))))
        .collect();
    let needs_centres = options.supersampling != Supersampling::Grid2x2;
    let centres: Vec<(Vec3, SampleTag)> = if needs_centres {
        rays.iter()
            .map(|ray| {
                ray.map_or((Vec3::ZERO, None), |r| {
                    trace(scene, world_from_camera, r, options.shadows)
                })
            })
            .collect()
    } else {
        Vec::new()
    };
    // A sub-pixel ray: bilinear between the exact rays of the four nearest pixel centres (the
    // distortion is smooth, so this is exact to far below a pixel), or unprojected itself at the
    // image border and where a neighbour has no ray.
    let sub_pixel_ray = |x: u32, y: u32, offset: DVec2| -> Option<DVec3> {
        let nx = if offset.x < 0.0 {
            x.checked_sub(1)
        } else {
            Some(x + 1).filter(|n| *n < camera.width)
        };
        let ny = if offset.y < 0.0 {
            y.checked_sub(1)
        } else {
            Some(y + 1).filter(|n| *n < end_row)
        };
        let exact = || camera.unproject(DVec2::new(f64::from(x), f64::from(y)) + offset);
        let (Some(nx), Some(ny)) = (nx, ny) else {
            return exact();
        };
        if ny < first_row {
            return exact();
        }
        let (wx, wy) = (offset.x.abs(), offset.y.abs());
        let corners = [
            (x, y, (1.0 - wx) * (1.0 - wy)),
            (nx, y, wx * (1.0 - wy)),
            (x, ny, (1.0 - wx) * wy),
            (nx, ny, wx * wy),
        ];
        let mut sum = DVec3::ZERO;
        for (cx, cy, w) in corners {
            match rays[band(cy, cx)] {
                Some(ray) => sum += ray * w,
                None => return exact(),
            }
        }
        sum.try_normalize()
    };
    let sub_pixel = |x: u32, y: u32| -> Vec3 {
        GRID_2X2
            .iter()
            .map(|o| {
                sub_pixel_ray(x, y, *o).map_or(Vec3::ZERO, |r| {
                    trace(scene, world_from_camera, r, options.shadows).0
                })
            })
            .sum::<Vec3>()
    };
    let srgb = SrgbTable::new();
    for (row_index, y) in rows.clone().enumerate() {
        let row = &mut out[row_index * width * 3..(row_index + 1) * width * 3];
        for x in 0..camera.width {
            let linear = match options.supersampling {
                Supersampling::Off => centres[band(y, x)].0,
                Supersampling::Grid2x2 => sub_pixel(x, y) / 4.0,
                Supersampling::Edges => {
                    let (centre, tag) = centres[band(y, x)];
                    let encoded = centre.max(Vec3::ZERO).powf(0.5);
                    let mut neighbours = [None; 4];
                    if x > 0 {
                        neighbours[0] = Some(centres[band(y, x - 1)]);
                    }
                    if x + 1 < camera.width {
                        neighbours[1] = Some(centres[band(y, x + 1)]);
                    }
                    if y > first_row {
                        neighbours[2] = Some(centres[band(y - 1, x)]);
                    }
                    if y + 1 < end_row {
                        neighbours[3] = Some(centres[band(y + 1, x)]);
                    }
                    let is_edge = neighbours.into_iter().flatten().any(|(n, n_tag)| {
                        n_tag != tag
                            || (n.max(Vec3::ZERO).powf(0.5) - encoded).abs().max_element()
                                > EDGE_CONTRAST
                    });
                    if is_edge {
                        (centre + sub_pixel(x, y)) / 5.0
                    } else {
                        centre
                    }
                }
            };
            let i = x as usize * 3;
            for (channel, value) in linear.to_array().into_iter().enumerate() {
                let noise = options.noise_sigma_levels
                    * approx_gaussian(hash3(
                        options.seed,
                        i64::from(x),
                        i64::from(y),
                        channel as i64,
                    )) as f32;
                row[i + channel] = (srgb.levels(value) + noise).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_table_matches_the_curve() {
        let table = SrgbTable::new();
        for i in 0..=1000 {
            let linear = i as f32 / 1000.0;
            assert!(
                (table.levels(linear) - linear_to_srgb_levels(linear)).abs() < 0.05,
                "at {linear}"
            );
        }
        assert!((linear_to_srgb_levels(2.0) - 255.0).abs() < 1e-3);
        assert_eq!(linear_to_srgb_levels(-1.0), 0.0);
    }

    #[test]
    fn bands_render_the_same_pixels_as_the_whole_image() {
        let scene = crate::synth::street::street(1);
        let camera = crate::synth::camera_model(64, 40);
        let world_from_camera = RigidTransform::new(
            glam::DQuat::from_mat3(&glam::DMat3::from_cols(
                DVec3::NEG_Y,
                DVec3::NEG_Z,
                DVec3::X,
            )),
            DVec3::new(1.8, 0.0, 1.4),
        );
        for supersampling in [
            Supersampling::Off,
            Supersampling::Edges,
            Supersampling::Grid2x2,
        ] {
            let options = RenderOptions {
                supersampling,
                ..RenderOptions::default()
            };
            let whole = render_image(&scene, &camera, &world_from_camera, &options);
            let mut banded = vec![0_u8; whole.pixels.len()];
            let (top, bottom) = banded.split_at_mut(64 * 17 * 3);
            render_rows(&scene, &camera, &world_from_camera, &options, 0..17, top);
            render_rows(
                &scene,
                &camera,
                &world_from_camera,
                &options,
                17..40,
                bottom,
            );
            assert!(banded == whole.pixels, "{supersampling:?}");
        }
    }
}
