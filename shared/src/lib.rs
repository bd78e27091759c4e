//! The pure core of xrcal: no IO, no async runtime; builds for native targets and `wasm32`.
//!
//! - [`pose`]: rigid transforms named by direction (`camera_from_lidar`).
//! - [`anchors`]: the paper's anchors (§3.3): the pose nearest the asked one that keeps every pin.
//! - [`camera`]: pinhole camera models with ROS distortion models.
//! - [`scan`]: ROS 2 message decoding (CDR) into a [`scan::Scan`], with limits for untrusted input.
//! - [`mesh`]: the paper's surface generation (§3.1) and a GLB writer.
//! - [`protocol`]: REST and edit-stream wire types and the session state machine.
//! - [`render`]: the WGSL shaders, their uniform blocks as Rust types, and a CPU reference of the
//!   projection shader.
//! - [`refine`]: automatic targetless refinement of an extrinsic (image edges against lidar edges,
//!   anchors as a prior), with its uncertainty and refusal rule.
//! - [`eval`]: the accuracy study's pure parts: the simulated operator, error decomposition and
//!   summary statistics.
//! - [`synth`]: procedural street scenes, a simulated spinning lidar and a rendered camera image.

pub mod anchors;
pub mod camera;
pub mod eval;
pub(crate) mod linalg;
pub mod mesh;
pub mod pose;
pub mod protocol;
pub mod refine;
pub mod render;
pub mod scan;
pub mod synth;
