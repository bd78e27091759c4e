//! The browser client: WebGL2 rendering of the job's mesh with the camera image projected onto
//! it, WebXR and desktop input, anchors through the shared solver, and the durable edit stream.
//!
//! - [`session`] (the session and the edit stream's bookkeeping), [`ui`] (the panel's content,
//!   frame-time statistics), [`input`] (input geometry; the desktop's mouse and keyboard),
//!   [`render`] (naga's GLSL of `shared/shaders/`, what is drawn besides the mesh; WebGL2): pure
//!   Rust, tested natively, except the desktop input and WebGL2 modules;
//! - [`app`] (the state desktop and XR share, loading, the scene, the panel's actions, the
//!   desktop loop), [`xr`] (WebXR), [`net`] (HTTP, API paths, the edit stream's WebSocket),
//!   [`browser`] (clock, timer): `wasm32` only;
//! - `exports/`: what the pages call ([`start`], [`Client`], [`xr_supported`], [`self_test`],
//!   [`client_version`]).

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
pub use exports::{Client, client_version, self_test, start, xr_supported};
