//! Occlusion from the camera's point of view: a coarse z-buffer of the whole cloud.
//!
//! The lidar and the camera sit apart, so the lidar sees surfaces the camera does not (the wall
//! behind a pole, seen past its side). Every point of the cloud is splatted into a grid of cells
//! about the size of the lidar's angular step in the image; a point is hidden when a point in its
//! cell or a neighbouring cell is nearer to the camera by more than
//! `max(`[`OCCLUSION_MARGIN_M`]`, `[`OCCLUSION_MARGIN_RATIO`]` · range)`. Hidden points do not vote.

use glam::{DVec2, DVec3};

use crate::camera::CameraModel;

/// Absolute depth margin of the occlusion test, metres.
pub(crate) const OCCLUSION_MARGIN_M: f64 = 0.3;
/// Relative depth margin of the occlusion test.
pub(crate) const OCCLUSION_MARGIN_RATIO: f64 = 0.05;

/// Nearest range from the camera per cell.
#[derive(Debug, Clone)]
pub(crate) struct ZBuffer {
    cell_px: f64,
    columns: usize,
    rows: usize,
    nearest_m: Vec<f32>,
}

impl ZBuffer {
    /// Splats points given in the camera frame.
    pub(crate) fn build<'a>(
        points_in_camera: impl Iterator<Item = &'a DVec3>,
        camera: &CameraModel,
        cell_px: f64,
    ) -> Self {
        let cell_px = cell_px.max(1.0);
        let columns = (f64::from(camera.width) / cell_px).ceil() as usize + 1;
        let rows = (f64::from(camera.height) / cell_px).ceil() as usize + 1;
        let mut nearest_m = vec![f32::INFINITY; columns * rows];
        for p in points_in_camera {
            let Some(pixel) = camera.project(*p) else {
                continue;
            };
            if let Some(cell) = cell_of(pixel, cell_px, columns, rows) {
                let range = p.length() as f32;
                if range < nearest_m[cell] {
                    nearest_m[cell] = range;
                }
            }
        }
        Self {
            cell_px,
            columns,
            rows,
            nearest_m,
        }
    }

    /// True when nothing in the 3×3 cells around `pixel` is clearly nearer than `range_m`.
    pub(crate) fn is_visible(&self, pixel: DVec2, range_m: f64) -> bool {
        let Some(cell) = cell_of(pixel, self.cell_px, self.columns, self.rows) else {
            return false;
        };
        let (cx, cy) = (cell % self.columns, cell / self.columns);
        let margin = OCCLUSION_MARGIN_M.max(OCCLUSION_MARGIN_RATIO * range_m);
        let limit = (range_m - margin) as f32;
        for y in cy.saturating_sub(1)..=(cy + 1).min(self.rows - 1) {
            for x in cx.saturating_sub(1)..=(cx + 1).min(self.columns - 1) {
                if self.nearest_m[y * self.columns + x] < limit {
                    return false;
                }
            }
        }
        true
    }
}

fn cell_of(pixel: DVec2, cell_px: f64, columns: usize, rows: usize) -> Option<usize> {
    let x = (pixel.x + 0.5) / cell_px;
    let y = (pixel.y + 0.5) / cell_px;
    if !(x >= 0.0 && y >= 0.0) {
        return None;
    }
    let (x, y) = (x as usize, y as usize);
    // Lazily: a point just in front of the camera projects far outside, and its product would
    // overflow.
    (x < columns && y < rows).then(|| y * columns + x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pole_hides_the_wall_behind_it() {
        let camera = CameraModel::pinhole(200, 100, 100.0, 100.0, 99.5, 49.5);
        let mut points = Vec::new();
        // A wall at 10 m, a pole at 5 m in front of its middle.
        for i in -50..=50 {
            for j in -20..=20 {
                points.push(DVec3::new(f64::from(i) * 0.1, f64::from(j) * 0.1, 10.0));
            }
        }
        for j in -20..=20 {
            points.push(DVec3::new(0.0, f64::from(j) * 0.05, 5.0));
        }
        let zbuffer = ZBuffer::build(points.iter(), &camera, 3.0);
        let behind_pole = DVec3::new(0.0, 0.0, 10.0);
        let pixel = camera.project(behind_pole).unwrap();
        assert!(!zbuffer.is_visible(pixel, behind_pole.length()));
        let pole = DVec3::new(0.0, 0.0, 5.0);
        assert!(zbuffer.is_visible(camera.project(pole).unwrap(), 5.0));
        let beside = DVec3::new(3.0, 0.0, 10.0);
        assert!(zbuffer.is_visible(camera.project(beside).unwrap(), beside.length()));
    }
}
