//! Camera models: a pinhole with the distortion models of ROS `CameraInfo`.
//!
//! Coordinates: the camera optical frame (x right, y down, z forward); pixels `(u, v)` with the
//! origin at the centre of the top-left pixel, as OpenCV and ROS use them.

use serde::{Deserialize, Serialize};

/// Lens distortion, as named by ROS `CameraInfo.distortion_model`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Distortion {
    /// An ideal pinhole (also what `plumb_bob` with all-zero coefficients means).
    None,
    /// `plumb_bob`: OpenCV's radial-tangential model, `D = [k1, k2, p1, p2, k3]`.
    PlumbBob { k1: f64, k2: f64, p1: f64, p2: f64, k3: f64 },
    /// `rational_polynomial`: OpenCV's 8-coefficient model, `D = [k1, k2, p1, p2, k3, k4, k5, k6]`.
    RationalPolynomial { k1: f64, k2: f64, p1: f64, p2: f64, k3: f64, k4: f64, k5: f64, k6: f64 },
    /// `equidistant`: OpenCV's fisheye (Kannala–Brandt) model, `D = [k1, k2, k3, k4]`.
    Equidistant { k1: f64, k2: f64, k3: f64, k4: f64 },
}

/// Intrinsics of one camera: image size, pinhole matrix and distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x, in pixels.
    pub cx: f64,
    /// Principal point y, in pixels.
    pub cy: f64,
    /// Lens distortion.
    pub distortion: Distortion,
}
