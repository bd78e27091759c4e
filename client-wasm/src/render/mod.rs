//! Drawing: naga's GLSL of `shared/shaders/` ([`shaders`]), what is drawn besides the mesh
//! ([`geometry`], [`text`]) — pure Rust, tested natively — and WebGL2 itself ([`gl`],
//! [`renderer`], `wasm32` only).

pub mod geometry;
pub mod shaders;
pub mod text;

#[cfg(target_arch = "wasm32")]
pub mod gl;
#[cfg(target_arch = "wasm32")]
pub mod renderer;
