//! Building a [`CameraModel`] from the fields of ROS `sensor_msgs/CameraInfo`, with the checks an
//! untrusted upload needs.

use super::{CameraModel, Distortion};

/// Why `CameraInfo` fields do not describe a camera this crate can model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraModelError {
    /// `width` or `height` is zero: send the size of the image the intrinsics were calibrated for.
    #[error(
        "image size {width}x{height} has a zero side; send the width and height of the image the intrinsics belong to"
    )]
    ZeroImageSize {
        /// The `width` given.
        width: u32,
        /// The `height` given.
        height: u32,
    },
    /// An entry of `K` or `D` is NaN or infinite.
    #[error(
        "{matrix}[{index}] = {value} is not finite; every entry of K and D must be a finite number"
    )]
    NonFinite {
        /// `"K"` or `"D"`.
        matrix: &'static str,
        /// Index into that array.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// `K[1]` (skew) is nonzero: calibrate without skew (OpenCV and ROS calibrators do by default).
    #[error("K[1] (skew) = {skew} is not supported; send K with K[1] = 0 (calibrate without skew)")]
    SkewNotSupported {
        /// The skew `K[1]`.
        skew: f64,
    },
    /// `K` is not `[fx 0 cx; 0 fy cy; 0 0 1]` (row-major): `K[3]`, `K[6]`, `K[7]` must be 0 and
    /// `K[8]` 1 (a scaled or transposed matrix ends up here).
    #[error(
        "K must be row-major [fx, 0, cx, 0, fy, cy, 0, 0, 1], got {k:?}; K[3], K[6], K[7] must be 0 and K[8] must be 1"
    )]
    NotPinholeMatrix {
        /// The `K` given.
        k: [f64; 9],
    },
    /// `fx = K[0]` or `fy = K[4]` is zero or negative.
    #[error(
        "focal lengths must be positive, got fx = K[0] = {fx}, fy = K[4] = {fy}; send them in pixels (flip axes in the extrinsic, not in K)"
    )]
    NonPositiveFocalLength {
        /// `K[0]`.
        fx: f64,
        /// `K[4]`.
        fy: f64,
    },
    /// `distortion_model` names a model this crate does not implement.
    #[error(
        "unknown distortion model {name:?}; supported: \"plumb_bob\", \"rational_polynomial\", \"equidistant\" (alias \"fisheye\"), or \"\" with an all-zero D"
    )]
    UnknownDistortionModel {
        /// The name given.
        name: String,
    },
    /// `distortion_model` is empty but `D` has nonzero coefficients, so their meaning is unknown.
    #[error(
        "distortion_model is empty but D[{index}] = {value} is nonzero ({count} coefficients); name the model (\"plumb_bob\", \"rational_polynomial\" or \"equidistant\")"
    )]
    MissingDistortionModel {
        /// Number of coefficients in `D`.
        count: usize,
        /// Index of the first nonzero coefficient.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// `D` has a length the model does not accept.
    #[error("distortion model {model} takes {expected} coefficients in D, got {count}")]
    CoefficientCount {
        /// The ROS model name.
        model: &'static str,
        /// Number of coefficients given.
        count: usize,
        /// The accepted lengths, in words.
        expected: &'static str,
    },
    /// `D` is longer than the model's coefficients and a coefficient past them is nonzero.
    #[error(
        "distortion model {model} uses D[0..{used}], but D[{index}] = {value} is nonzero; {instead}"
    )]
    NonzeroExtraCoefficient {
        /// The ROS model name.
        model: &'static str,
        /// How many coefficients the model uses.
        used: usize,
        /// Index of the first nonzero extra coefficient.
        index: usize,
        /// Its value.
        value: f64,
        /// What to send instead.
        instead: &'static str,
    },
}

/// `|K[1]|` up to this fraction of `fx` counts as zero skew (numeric noise from a calibrator;
/// it shifts a pixel by under 1e-6 px across a 1000 px image).
const SKEW_TOLERANCE_RELATIVE_TO_FX: f64 = 1e-9;

impl CameraModel {
    /// Builds a camera from ROS `sensor_msgs/CameraInfo` fields: `width`, `height`,
    /// `distortion_model`, `D` and the row-major `K`.
    ///
    /// Distortion models (names compared case-insensitively, surrounding spaces ignored):
    /// - `plumb_bob`: up to 5 coefficients `[k1, k2, p1, p2, k3]`, fewer are zero-padded (drivers
    ///   publish 4 or 5); more only if the extra ones are all zero.
    /// - `rational_polynomial`: `[k1, k2, p1, p2, k3, k4, k5, k6]`; also OpenCV's other lengths,
    ///   4 and 5 (zero-padded) and 12 or 14 when the thin-prism and tilt terms are all zero.
    /// - `equidistant` (alias `fisheye`): exactly 4, `[k1, k2, k3, k4]`.
    /// - `""`: no distortion; `D` must then be all zero.
    ///
    /// An empty or all-zero `D` gives [`Distortion::None`] for every model.
    pub fn from_camera_info(
        width: u32,
        height: u32,
        distortion_model: &str,
        d: &[f64],
        k: &[f64; 9],
    ) -> Result<CameraModel, CameraModelError> {
        if width == 0 || height == 0 {
            return Err(CameraModelError::ZeroImageSize { width, height });
        }
        check_finite("K", k)?;
        check_finite("D", d)?;
        let [fx, skew, cx, k3, fy, cy, k6, k7, k8] = *k;
        if skew.abs() > SKEW_TOLERANCE_RELATIVE_TO_FX * fx.abs() {
            return Err(CameraModelError::SkewNotSupported { skew });
        }
        if k3 != 0.0 || k6 != 0.0 || k7 != 0.0 || k8 != 1.0 {
            return Err(CameraModelError::NotPinholeMatrix { k: *k });
        }
        if !(fx > 0.0 && fy > 0.0) {
            return Err(CameraModelError::NonPositiveFocalLength { fx, fy });
        }
        let distortion = distortion_from_camera_info(distortion_model, d)?;
        Ok(CameraModel {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            distortion,
        })
    }
}

fn check_finite(matrix: &'static str, values: &[f64]) -> Result<(), CameraModelError> {
    match values.iter().position(|value| !value.is_finite()) {
        Some(index) => Err(CameraModelError::NonFinite {
            matrix,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

fn first_nonzero(values: &[f64], offset: usize) -> Option<(usize, f64)> {
    values
        .iter()
        .position(|value| *value != 0.0)
        .map(|i| (offset + i, values[i]))
}

fn distortion_from_camera_info(
    distortion_model: &str,
    d: &[f64],
) -> Result<Distortion, CameraModelError> {
    let name = distortion_model.trim().to_ascii_lowercase();
    let is_all_zero = d.iter().all(|value| *value == 0.0);
    match name.as_str() {
        "" => {
            if let Some((index, value)) = first_nonzero(d, 0) {
                return Err(CameraModelError::MissingDistortionModel {
                    count: d.len(),
                    index,
                    value,
                });
            }
            Ok(Distortion::None)
        }
        _ if is_all_zero => {
            // Still reject names we do not know: a typo must not silently mean "no distortion".
            match name.as_str() {
                "plumb_bob" | "rational_polynomial" | "equidistant" | "fisheye" => {
                    Ok(Distortion::None)
                }
                _ => Err(CameraModelError::UnknownDistortionModel {
                    name: distortion_model.to_owned(),
                }),
            }
        }
        "plumb_bob" => {
            let c = padded::<5>(
                "plumb_bob",
                d,
                "send at most 5 coefficients [k1, k2, p1, p2, k3] (or rational_polynomial if they are k4..k6)",
            )?;
            Ok(Distortion::PlumbBob {
                k1: c[0],
                k2: c[1],
                p1: c[2],
                p2: c[3],
                k3: c[4],
            })
        }
        "rational_polynomial" => {
            if !matches!(d.len(), 4 | 5 | 8 | 12 | 14) {
                return Err(CameraModelError::CoefficientCount {
                    model: "rational_polynomial",
                    count: d.len(),
                    expected: "8 ([k1, k2, p1, p2, k3, k4, k5, k6]; also 4, 5, or 12 and 14 with zero thin-prism/tilt terms)",
                });
            }
            let c = padded::<8>(
                "rational_polynomial",
                d,
                "thin-prism and tilt terms (s1..s4, tau_x, tau_y) are not supported: calibrate without them and send 8 coefficients",
            )?;
            Ok(Distortion::RationalPolynomial {
                k1: c[0],
                k2: c[1],
                p1: c[2],
                p2: c[3],
                k3: c[4],
                k4: c[5],
                k5: c[6],
                k6: c[7],
            })
        }
        "equidistant" | "fisheye" => match *d {
            [k1, k2, k3, k4] => Ok(Distortion::Equidistant { k1, k2, k3, k4 }),
            _ => Err(CameraModelError::CoefficientCount {
                model: "equidistant",
                count: d.len(),
                expected: "exactly 4 ([k1, k2, k3, k4])",
            }),
        },
        _ => Err(CameraModelError::UnknownDistortionModel {
            name: distortion_model.to_owned(),
        }),
    }
}

/// The first `N` coefficients, zero-padded; anything past them must be zero.
fn padded<const N: usize>(
    model: &'static str,
    d: &[f64],
    instead: &'static str,
) -> Result<[f64; N], CameraModelError> {
    let used = d.len().min(N);
    if let Some((index, value)) = first_nonzero(&d[used..], used) {
        return Err(CameraModelError::NonzeroExtraCoefficient {
            model,
            used: N,
            index,
            value,
            instead,
        });
    }
    let mut coefficients = [0.0; N];
    coefficients[..used].copy_from_slice(&d[..used]);
    Ok(coefficients)
}
