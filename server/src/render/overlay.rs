//! The classic check picture: lidar points projected into the camera image, coloured by range.

use glam::DVec3;
use xrcal_shared::camera::CameraModel;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::scan::{PointCloud, RgbImage};

/// Range at which the colour map wraps back to its start.
const COLOUR_RANGE_M: f64 = 40.0;

/// A perceptually ordered colour for a range: near is red, then yellow, green, cyan, blue.
fn range_colour(range_m: f64) -> [u8; 3] {
    let t = (range_m / COLOUR_RANGE_M).clamp(0.0, 1.0);
    let hue = t * 240.0;
    let sector = hue / 60.0;
    let x = 1.0 - (sector % 2.0 - 1.0).abs();
    let (r, g, b) = match sector as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        _ => (0.0, x, 1.0),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// Draws `cloud` into a copy of `image` at `camera_from_lidar`: dots of 2×2 pixels, far points
/// first so near ones stay on top. Points behind the camera or outside the image are skipped.
/// Returns the picture and how many points landed in it.
pub fn draw_overlay(
    image: &RgbImage,
    model: &CameraModel,
    cloud: &PointCloud,
    camera_from_lidar: &RigidTransform,
) -> (RgbImage, usize) {
    let mut projected: Vec<(f64, f64, f64)> = cloud
        .positions_m
        .iter()
        .filter_map(|p| {
            let point_in_camera = camera_from_lidar.transform_point(DVec3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ));
            let pixel = model.project(point_in_camera)?;
            model
                .contains_pixel(pixel)
                .then(|| (point_in_camera.length(), pixel.x, pixel.y))
        })
        .collect();
    projected.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out = image.clone();
    let (width, height) = (i64::from(image.width), i64::from(image.height));
    for &(range_m, u, v) in &projected {
        let colour = range_colour(range_m);
        let (x0, y0) = (u.round() as i64, v.round() as i64);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (x, y) = (x0 + dx, y0 + dy);
            if (0..width).contains(&x) && (0..height).contains(&y) {
                let i = ((y * width + x) * 3) as usize;
                out.pixels[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
    (out, projected.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_ahead_lands_at_its_projection() {
        let model = CameraModel::pinhole(100, 80, 50.0, 50.0, 49.5, 39.5);
        let image = RgbImage {
            width: 100,
            height: 80,
            pixels: vec![0; 100 * 80 * 3],
        };
        // Lidar x forward = camera z forward.
        let camera_from_lidar = RigidTransform::from_row_major(&[
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ])
        .unwrap();
        let cloud = PointCloud {
            positions_m: vec![[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]],
            ..PointCloud::default()
        };
        let (out, drawn) = draw_overlay(&image, &model, &cloud, &camera_from_lidar);
        assert_eq!(drawn, 1, "the point behind the camera is skipped");
        assert_ne!(out.get(50, 40), Some([0, 0, 0]));
        assert_eq!(out.get(10, 10), Some([0, 0, 0]));
    }
}
