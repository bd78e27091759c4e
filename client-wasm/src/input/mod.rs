//! Input: the geometry shared by desktop and XR input ([`interaction`]) — pure Rust, tested
//! natively.

pub mod interaction;
