//! Server-side pictures.

pub mod overlay;
