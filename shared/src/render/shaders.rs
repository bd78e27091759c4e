//! The WGSL sources, included from `shared/shaders/` in this one place.
//!
//! Every shader has the entry points [`VERTEX_ENTRY_POINT`] and [`FRAGMENT_ENTRY_POINT`]. Group 0
//! binding 0 is always the [`super::ViewUniform`] (per eye); group 1 holds the layer's own
//! resources. A test checks that [`ALL`] lists every `.wgsl` file of the folder.

/// The vertex entry point of every shader.
pub const VERTEX_ENTRY_POINT: &str = "vs_main";
/// The fragment entry point of every shader.
pub const FRAGMENT_ENTRY_POINT: &str = "fs_main";

/// One WGSL file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WgslSource {
    /// The file's stem (`projection` for `projection.wgsl`).
    pub name: &'static str,
    /// The WGSL text.
    pub source: &'static str,
}

/// The lidar surface with the camera image projected onto it, with occlusion (paper §3.2).
/// Group 1: [`super::ProjectionUniform`], the camera image (`texture_2d<f32>`, filterable), its
/// sampler, and the depth map of [`CAMERA_DEPTH`] (R32F, read with `textureLoad`).
pub const PROJECTION: WgslSource = WgslSource {
    name: "projection",
    source: include_str!("../../shaders/projection.wgsl"),
};

/// The occlusion depth map: the surface from the camera, camera-frame z per texel into an R32F
/// colour target. Group 0: [`super::CameraDepthUniform`] (it has no view).
pub const CAMERA_DEPTH: WgslSource = WgslSource {
    name: "camera_depth",
    source: include_str!("../../shaders/camera_depth.wgsl"),
};

/// Lidar points as screen-space squares coloured by range or intensity (one instance per point).
/// Group 1: [`super::PointsUniform`].
pub const POINTS: WgslSource = WgslSource {
    name: "points",
    source: include_str!("../../shaders/points.wgsl"),
};

/// Coloured line lists: wireframe, frustum, sight rays.
pub const LINES: WgslSource = WgslSource {
    name: "lines",
    source: include_str!("../../shaders/lines.wgsl"),
};

/// A textured quad (image panel, the image on the frustum's far plane). Group 1:
/// [`super::PanelUniform`], the texture, its sampler.
pub const PANEL: WgslSource = WgslSource {
    name: "panel",
    source: include_str!("../../shaders/panel.wgsl"),
};

/// Every shader, in file-name order.
pub const ALL: &[WgslSource] = &[CAMERA_DEPTH, LINES, PANEL, POINTS, PROJECTION];
