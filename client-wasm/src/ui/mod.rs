//! What the person reads besides the scene: the panel's content and the frame-time statistics
//! of the in-browser benchmark — pure Rust, tested natively.

pub mod frame_cost;
pub mod panel;
