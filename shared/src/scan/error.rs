//! Why a scan cannot be used. Each message says what is wrong and, where it helps, what to send.

use super::cdr::CdrError;
use crate::camera::CameraModelError;

/// A scan that cannot be decoded or used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScanError {
    /// A message payload is not valid CDR for its schema.
    #[error("the {schema} message on '{topic}' is malformed: {source}")]
    MalformedMessage {
        topic: String,
        schema: &'static str,
        source: CdrError,
    },
    /// A message on a known schema uses an encoding other than CDR.
    #[error("the channel '{topic}' uses message encoding '{encoding}'; ROS 2 scans must use 'cdr'")]
    UnsupportedMessageEncoding { topic: String, encoding: String },
    /// The scan has no lidar sweep.
    #[error(
        "no sensor_msgs/msg/PointCloud2 message in the scan (found {found}); record the lidar topic too"
    )]
    NoPointCloud { found: String },
    /// The lidar sweep has no valid point.
    #[error(
        "the point cloud on '{topic}' has no valid point ({dropped} were NaN or at the origin)"
    )]
    EmptyPointCloud { topic: String, dropped: usize },
    /// A camera's image has no matching intrinsics.
    #[error(
        "no sensor_msgs/msg/CameraInfo for camera frame '{camera}'; record its camera_info topic too"
    )]
    NoCameraInfo { camera: String },
    /// Intrinsics exist but no image for them.
    #[error("no sensor_msgs/msg/Image or CompressedImage for camera frame '{camera}'")]
    NoImage { camera: String },
    /// No camera has both an image and intrinsics.
    #[error(
        "no camera in the scan has both an image and a sensor_msgs/msg/CameraInfo (found {found})"
    )]
    NoCamera { found: String },
    /// Too many cameras.
    #[error("the scan has {cameras} cameras; at most {limit} are accepted")]
    TooManyCameras { cameras: usize, limit: usize },
    /// The images together hold more pixels than [`super::ScanLimits::max_total_image_pixels`].
    #[error(
        "the scan's images hold {pixels} pixels together (at least); at most {limit} are \
         accepted: send fewer cameras or smaller images"
    )]
    TooManyImagePixels { pixels: u64, limit: u64 },
    /// A frame id the results would carry is not a ROS-style name.
    #[error(
        "the {role} frame id {frame:?} is not usable: {reason}; frame ids are up to {max_chars} \
         of A–Z a–z 0–9 _ / . -"
    )]
    BadFrameId {
        role: &'static str,
        frame: String,
        reason: &'static str,
        max_chars: usize,
    },
    /// A required point field is missing.
    #[error("the point cloud has no '{field}' field (it has {present:?})")]
    MissingPointField { field: String, present: Vec<String> },
    /// A point field has a datatype outside 1..=8.
    #[error(
        "the point field '{field}' has datatype {datatype}; PointField datatypes are 1 (INT8) to 8 (FLOAT64)"
    )]
    UnsupportedPointFieldType { field: String, datatype: u8 },
    /// A point field does not fit into `point_step`.
    #[error(
        "the point field '{field}' ({size} bytes at offset {offset}) does not fit in point_step {point_step}"
    )]
    PointFieldOutsidePoint {
        field: String,
        offset: u32,
        size: usize,
        point_step: u32,
    },
    /// Inconsistent `point_step` / `row_step`.
    #[error("the point cloud layout is inconsistent: {message}")]
    PointCloudLayout { message: String },
    /// `data` is shorter than the layout claims.
    #[error(
        "the point cloud data has {actual_bytes} bytes but width × height × point_step \
         ({width} × {height} × {point_step}) needs {expected_bytes}; the message was cut short"
    )]
    PointCloudDataTooShort {
        width: u32,
        height: u32,
        point_step: u32,
        expected_bytes: u64,
        actual_bytes: u64,
    },
    /// More points than the limit.
    #[error(
        "the point cloud claims {points} points; at most {limit} are accepted (send one sweep)"
    )]
    TooManyPoints { points: u64, limit: u64 },
    /// An image with zero width or height.
    #[error("the image is {width}×{height}; an image needs at least one pixel")]
    ImageEmpty { width: u32, height: u32 },
    /// An image above the size caps.
    #[error(
        "the image is {width}×{height}; at most {max_pixels} pixels and {max_side} per side are accepted"
    )]
    ImageTooLarge {
        width: u32,
        height: u32,
        max_pixels: u64,
        max_side: u32,
    },
    /// A raw image encoding we do not read.
    #[error(
        "unsupported image encoding '{encoding}'; send rgb8, bgr8, rgba8, bgra8, mono8 or mono16, or a PNG/JPEG CompressedImage"
    )]
    UnsupportedImageEncoding { encoding: String },
    /// Raw image `step` inconsistent.
    #[error("the image layout is inconsistent: {message}")]
    ImageLayout { message: String },
    /// Raw image data is shorter than its size claims.
    #[error(
        "the {encoding} image {width}×{height} needs {expected_bytes} bytes of data but has {actual_bytes}"
    )]
    ImageDataTooShort {
        width: u32,
        height: u32,
        encoding: String,
        expected_bytes: u64,
        actual_bytes: u64,
    },
    /// A PNG/JPEG file does not decode.
    #[error("the {format} image does not decode: {message}")]
    ImageDecode { format: String, message: String },
    /// The image and the intrinsics disagree on the size.
    #[error(
        "camera '{camera}': the image is {image_width}×{image_height} but its CameraInfo is for \
         {info_width}×{info_height}; send the image the intrinsics were calibrated for"
    )]
    ImageSizeMismatch {
        camera: String,
        image_width: u32,
        image_height: u32,
        info_width: u32,
        info_height: u32,
    },
    /// The intrinsics are unusable.
    #[error("camera '{camera}': {source}")]
    CameraModel {
        camera: String,
        source: CameraModelError,
    },
    /// A transform in the TF tree is not a rigid transform.
    #[error("the transform {parent} → {child} on {topic} is invalid: {message}")]
    BadTransform {
        topic: String,
        parent: String,
        child: String,
        message: String,
    },
    /// Too many transforms.
    #[error("the TF tree has {transforms} transforms; at most {limit} are accepted")]
    TooManyTransforms { transforms: usize, limit: usize },
    /// The TF tree does not connect two frames.
    #[error(
        "no chain of /tf_static or /tf transforms connects '{source_frame}' to '{target}' (frames known: {known_frames:?}); \
         publish e.g. base_link → {source_frame} and base_link → {target}"
    )]
    NoTransformPath {
        target: String,
        source_frame: String,
        known_frames: Vec<String>,
    },
}
