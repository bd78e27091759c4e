//! Server-side pictures.

pub mod gpu;
pub mod overlay;
