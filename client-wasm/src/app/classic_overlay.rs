//! The classic overlay: the camera image as a flat panel with the lidar points projected into it
//! through the current pose and the camera model.

use super::App;
use super::scene::FRUSTUM_DEPTH_M;
use crate::render::geometry::{
    far_plane_corners, frame_from_pixel, hud_clip_from_pixel, overlay_points,
};

impl App {
    /// Re-projects the classic overlay's points when it is shown and the pose changed.
    pub(super) fn sync_overlay(&mut self) {
        let layers = self.calibration.layers;
        let key = (self.calibration.revision, layers.points_by_intensity);
        if !layers.overlay || self.overlay_projected == Some(key) {
            return;
        }
        let mesh = &self.calibration.mesh;
        let points = overlay_points(
            &mesh.vertices_m,
            &mesh.vertex_intensities,
            &self.calibration.camera,
            &self.calibration.pose(),
            layers.points_by_intensity,
        );
        let value_max = self.renderer.overlay_value_max(layers.points_by_intensity);
        self.renderer.set_overlay_points(&points, value_max);
        self.overlay_projected = Some(key);
    }

    /// Draws the classic overlay in a view: on the frustum's far plane (`clip_from_lidar` given,
    /// XR) or as a flat panel at the bottom-left of the canvas (desktop).
    pub fn draw_overlay(&self, clip_from_lidar: Option<glam::DMat4>, viewport_px: [i32; 4]) {
        if !self.calibration.layers.overlay {
            return;
        }
        let camera = &self.calibration.camera;
        match clip_from_lidar {
            Some(clip_from_lidar) => {
                let corners = far_plane_corners(camera, &self.calibration.pose(), FRUSTUM_DEPTH_M);
                let clip_from_pixel = clip_from_lidar * frame_from_pixel(camera, &corners);
                self.renderer
                    .draw_overlay(clip_from_pixel, viewport_px, false);
            }
            None => {
                let aspect = f64::from(viewport_px[2]) / f64::from(viewport_px[3].max(1));
                self.renderer.draw_overlay(
                    hud_clip_from_pixel(camera, aspect, 0.4),
                    viewport_px,
                    true,
                );
            }
        }
    }
}
