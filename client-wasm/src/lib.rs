//! The browser client. Rendering and WebXR come with the client issue; for now it exposes the
//! shared version so the build and the wasm toolchain are exercised end to end, and the shaders
//! in GLSL for WebGL2 ([`shaders`]).

pub mod shaders;

use wasm_bindgen::prelude::wasm_bindgen;

/// The client's version, from Cargo.
#[wasm_bindgen]
pub fn client_version() -> String {
    env!("CARGO_PKG_VERSION").to_owned()
}
