//! What the pages call (`web/calibrate.html`, `web/index.html`, `tests/browser/run.mjs`):
//! [`start`] loads a job into a canvas and returns a [`Client`], whose methods the calibration
//! page's buttons, panel and tests use; [`xr_supported`]; [`self_test()`] renders the synthetic
//! wall-and-pole scene and compares it with the CPU reference; [`client_version`]. Their names
//! and signatures are the pages' interface.

mod client;
mod self_test;

pub use client::{Client, start, xr_supported};
pub use self_test::self_test;

use wasm_bindgen::prelude::wasm_bindgen;

/// The client's version, from Cargo.
#[wasm_bindgen]
pub fn client_version() -> String {
    env!("CARGO_PKG_VERSION").to_owned()
}
