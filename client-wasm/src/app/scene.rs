//! What the renderer is given as the pose, the anchors and the layers change: the depth map, the
//! line overlay (frustum, lidar model, anchors with their sight rays), the image on the
//! frustum's far plane, and each view's draw settings.

use xrcal_shared::render::PointColorMode;

use super::App;
use crate::render::geometry::{
    LineVertex, QuadVertex, anchor_color, far_plane_corners, image_quad, push_anchor, push_frustum,
    push_lidar_model,
};
use crate::render::renderer::ViewDraw;

/// Depth of the drawn frustum's far plane, metres.
pub(super) const FRUSTUM_DEPTH_M: f64 = 1.0;

impl App {
    /// Rebuilds the depth map and the overlays if the pose or anchors changed.
    pub fn sync_scene(&mut self) {
        self.sync_overlay();
        if self.rendered_revision == self.calibration.revision {
            return;
        }
        self.frame_changed_scene = true;
        let pose = self.calibration.pose();
        self.renderer.set_pose(&pose);
        self.overlay_lines = self.build_overlay_lines();
        self.renderer.set_lines(&self.overlay_lines);
        let quad = self.image_quad();
        self.renderer.set_image_quad(&quad);
        self.rendered_revision = self.calibration.revision;
    }

    /// The frustum, the lidar model and the anchors with their sight rays, as of the last
    /// [`Self::sync_scene`] (XR adds the controller's ray to them each frame).
    pub fn overlay_lines(&self) -> &[LineVertex] {
        &self.overlay_lines
    }

    fn build_overlay_lines(&self) -> Vec<LineVertex> {
        let pose = self.calibration.pose();
        let camera = &self.calibration.camera;
        let mut lines: Vec<LineVertex> = Vec::new();
        push_frustum(
            &mut lines,
            camera,
            &pose,
            FRUSTUM_DEPTH_M,
            [1.0, 0.85, 0.2, 1.0],
        );
        push_lidar_model(&mut lines, [0.3, 0.8, 1.0, 1.0]);
        let solution = self.calibration.solution();
        for (i, anchor) in self.calibration.anchors().iter().enumerate() {
            let residual = solution.residuals_px.get(i).copied().unwrap_or(0.0);
            let outlier = solution.outliers.get(i).copied().unwrap_or(false);
            push_anchor(
                &mut lines,
                anchor,
                &pose,
                0.08,
                anchor_color(residual, outlier),
            );
        }
        lines
    }

    /// The camera image on the frustum's far plane.
    pub fn image_quad(&self) -> [QuadVertex; 6] {
        image_quad(&far_plane_corners(
            &self.calibration.camera,
            &self.calibration.pose(),
            FRUSTUM_DEPTH_M,
        ))
    }

    /// The draw settings from the layer toggles.
    pub fn view_draw(
        &self,
        clip_from_lidar: glam::DMat4,
        viewport_px: [i32; 4],
        panel: bool,
    ) -> ViewDraw {
        let layers = self.calibration.layers;
        ViewDraw {
            clip_from_lidar,
            viewport_px,
            projected_image: layers.projected_image,
            points: layers.points.then_some(if layers.points_by_intensity {
                PointColorMode::Intensity
            } else {
                PointColorMode::Range
            }),
            wireframe: layers.wireframe,
            overlays: layers.camera_model,
            panel,
        }
    }

    /// Draw calls one view costs (the benchmark reports it); the XR panel is its quad and its
    /// text.
    pub fn draw_calls(&self, draw: &ViewDraw) -> u32 {
        1 + u32::from(draw.points.is_some())
            + u32::from(draw.wireframe)
            + 2 * u32::from(draw.overlays)
            + 2 * u32::from(draw.panel)
            + 2 * u32::from(self.calibration.layers.overlay)
    }
}
