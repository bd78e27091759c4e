//! The rendering foundation both clients share: the WGSL shaders, their uniform blocks as Rust
//! types, clip-space matrices, and a CPU reference of the projection shader.
//!
//! - [`shaders`]: the WGSL sources (`shared/shaders/*.wgsl`, the one source of truth: wgpu runs
//!   them natively, naga translates them to GLSL ES 3.00 for WebGL2 in `client-wasm/build.rs`).
//! - [`uniforms`]: `#[repr(C)]` [`bytemuck::Pod`] mirrors of the WGSL uniform structs, laid out
//!   byte for byte as WGSL's uniform address space requires (checked against naga by a test).
//! - [`clip`]: pinhole projection matrices for either clip-space convention, and the
//!   [`NormalizedWindow`] a camera's depth map covers.
//! - [`reference`]: what `projection.wgsl` computes, in f64 on the CPU, through
//!   [`crate::camera::CameraModel::project`] (so the shader's camera math has one definition to
//!   be checked against), plus a brute-force ray-traced reference picture for tests.

pub mod clip;
pub mod reference;
pub mod shaders;
pub mod test_scene;
pub mod uniforms;

#[cfg(test)]
mod tests;

pub use clip::{ClipConvention, NormalizedWindow};
pub use uniforms::{
    CameraDepthUniform, DistortionModelCode, OcclusionBias, PanelUniform, PointColorMode,
    PointsUniform, ProjectionUniform, ViewUniform,
};
