//! The calibration session as the client holds it, free of the browser: the local mirror of
//! the server's session with the anchor solver, and the edit stream's bookkeeping — pure Rust,
//! tested natively.

pub mod calibration;
pub mod stream;
