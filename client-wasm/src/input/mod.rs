//! Input: the geometry shared by desktop and XR input ([`interaction`]) — pure Rust, tested
//! natively — and the desktop's mouse ([`mouse`]) and keyboard ([`keyboard`]), `wasm32` only
//! (XR's controllers are in [`crate::xr`]).

pub mod interaction;
#[cfg(target_arch = "wasm32")]
pub mod keyboard;
#[cfg(target_arch = "wasm32")]
pub mod mouse;

/// Listens for the desktop's input: the mouse on the canvas, keys on the window.
#[cfg(target_arch = "wasm32")]
pub fn install_desktop_input(app: &crate::app::AppRef) -> Result<(), wasm_bindgen::JsValue> {
    let canvas = app.borrow().canvas.clone();
    let window = web_sys::window().ok_or_else(|| crate::browser::js_error("no window"))?;
    mouse::install(app, &canvas)?;
    keyboard::install(app, &window)
}
