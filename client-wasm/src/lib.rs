//! The browser client: WebGL2 rendering of the job's mesh with the camera image projected onto
//! it, WebXR and desktop input, anchors through the shared solver, and the durable edit stream.
//!
//! - [`session`] (the session and the edit stream's bookkeeping), [`ui`] (the panel's content,
//!   frame-time statistics), [`input`] (input geometry), [`render`] (naga's GLSL of
//!   `shared/shaders/`, what is drawn besides the mesh, and WebGL2): pure Rust, tested natively,
//!   except the WebGL2 modules;
//! - [`app`] (loading, WebSocket, desktop loop and input), [`xr`] (WebXR), [`net`] (HTTP);
//! - this file: what the pages call ([`start`], [`Client`], [`self_test`]).

pub mod input;
pub mod render;
pub mod session;
pub mod ui;

#[cfg(target_arch = "wasm32")]
pub mod app;
#[cfg(target_arch = "wasm32")]
pub mod browser;
#[cfg(target_arch = "wasm32")]
mod exports;
#[cfg(target_arch = "wasm32")]
pub mod net;
#[cfg(target_arch = "wasm32")]
pub mod xr;

#[cfg(target_arch = "wasm32")]
pub use exports::{Client, self_test, start, xr_supported};

use wasm_bindgen::prelude::wasm_bindgen;

/// The client's version, from Cargo.
#[wasm_bindgen]
pub fn client_version() -> String {
    env!("CARGO_PKG_VERSION").to_owned()
}
