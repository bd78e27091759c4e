//! The browser client: WebGL2 rendering of the job's mesh with the camera image projected onto
//! it, WebXR and desktop input, anchors through the shared solver, and the durable edit stream.
//!
//! - [`calibration`], [`stream`], [`interaction`], [`geometry`], [`panel`], [`frame_cost`]: the
//!   session, the edit stream's bookkeeping, input geometry, what is drawn besides the mesh and
//!   the frame-time statistics — pure Rust, tested natively;
//! - [`shaders`] (naga's GLSL of `shared/shaders/`), [`gl`], [`renderer`]: WebGL2;
//! - [`app`] (loading, WebSocket, desktop loop and input), [`xr`] (WebXR), [`net`] (HTTP);
//! - this file: what the pages call ([`start`], [`Client`], [`self_test`]).

pub mod calibration;
pub mod frame_cost;
pub mod geometry;
pub mod interaction;
pub mod panel;
pub mod shaders;
pub mod stream;
pub mod text;

#[cfg(target_arch = "wasm32")]
pub mod app;
#[cfg(target_arch = "wasm32")]
pub mod gl;
#[cfg(target_arch = "wasm32")]
pub mod net;
#[cfg(target_arch = "wasm32")]
pub mod renderer;
#[cfg(target_arch = "wasm32")]
mod web;
#[cfg(target_arch = "wasm32")]
pub mod xr;

#[cfg(target_arch = "wasm32")]
pub use web::{Client, self_test, start, xr_supported};

use wasm_bindgen::prelude::wasm_bindgen;

/// The client's version, from Cargo.
#[wasm_bindgen]
pub fn client_version() -> String {
    env!("CARGO_PKG_VERSION").to_owned()
}
