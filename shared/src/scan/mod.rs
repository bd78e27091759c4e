//! Scans: what a vehicle uploads, decoded from ROS 2 messages without any IO.
//!
//! The server reads the MCAP container (with the `mcap` crate) and hands each message to a
//! [`ScanAssembler`]; this module decodes the CDR payloads, checks every size against
//! [`ScanLimits`] before allocating, and composes the initial `camera_from_lidar` from the TF tree.

mod assemble;
pub mod cdr;
pub mod encode;
mod error;
mod image;
mod limits;
pub mod messages;
mod pointcloud;
pub mod tf;

pub use assemble::{MAX_FRAME_ID_CHARS, PreparedScan, ScanAssembler, check_frame_id};
pub use error::ScanError;
pub use limits::ScanLimits;

use crate::camera::CameraModel;
use crate::pose::RigidTransform;

/// A lidar sweep in the lidar's own frame, in the order the sensor produced the points.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// `frame_id` of the cloud's header (e.g. `velo_link`).
    pub frame_id: String,
    /// Point positions in metres, in the lidar frame. Non-finite points are already dropped.
    pub positions_m: Vec<[f32; 3]>,
    /// Reflectance per point when the cloud has an `intensity`, `reflectivity` or `reflectance` field.
    pub intensities: Option<Vec<f32>>,
    /// Laser ring per point when the cloud has a `ring` field.
    pub rings: Option<Vec<u16>>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions_m.len()
    }

    /// True when the cloud holds no point.
    pub fn is_empty(&self) -> bool {
        self.positions_m.is_empty()
    }

    /// Heap bytes of its arrays (what a memory budget counts).
    pub fn heap_bytes(&self) -> u64 {
        let bytes = self.positions_m.capacity() * size_of::<[f32; 3]>()
            + self.intensities.as_ref().map_or(0, |v| v.capacity() * 4)
            + self.rings.as_ref().map_or(0, |v| v.capacity() * 2);
        bytes as u64
    }
}

/// An 8-bit RGB image, rows top to bottom, no padding.
#[derive(Clone, Default, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` bytes, R G B per pixel.
    pub pixels: Vec<u8>,
}

impl std::fmt::Debug for RgbImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RgbImage({}×{})", self.width, self.height)
    }
}

impl RgbImage {
    /// The colour at pixel `(x, y)`; `None` outside the image.
    pub fn get(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]])
    }
}

/// One camera of a scan: its image, intrinsics and the vehicle's belief of its extrinsic.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// The camera's name: the `frame_id` of its `CameraInfo` and image headers.
    pub name: String,
    /// Topic the image came from.
    pub image_topic: String,
    /// Topic the `CameraInfo` came from.
    pub info_topic: String,
    /// How the image was encoded in the scan (`png`, `jpeg`, `rgb8`, `bgr8`, `mono16`, …).
    pub image_encoding: String,
    /// The decoded image.
    pub image: RgbImage,
    /// Intrinsics and distortion from `CameraInfo`.
    pub model: CameraModel,
    /// The vehicle's current belief of the extrinsic, composed from the TF tree.
    pub camera_from_lidar_guess: RigidTransform,
}

/// A transform between two named frames, as published on `/tf_static` or `/tf`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTransform {
    /// The parent frame (`header.frame_id`).
    pub parent: String,
    /// The child frame (`child_frame_id`).
    pub child: String,
    /// Maps points in the child frame into the parent frame.
    pub parent_from_child: RigidTransform,
    /// True when it came from `/tf_static`.
    pub is_static: bool,
}

/// A decoded scan: one lidar sweep and the cameras that see it.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    /// Topic of the point cloud.
    pub lidar_topic: String,
    /// The lidar sweep.
    pub lidar: PointCloud,
    /// Every camera with an image and a `CameraInfo`, sorted by name.
    pub cameras: Vec<CameraFrame>,
    /// Every transform the scan carried.
    pub transforms: Vec<FrameTransform>,
    /// Things that are odd but not fatal (a second point cloud ignored, an image without info).
    pub warnings: Vec<String>,
}

impl Scan {
    /// Heap bytes of the sweep and the decoded images (what a memory budget counts).
    pub fn heap_bytes(&self) -> u64 {
        self.lidar.heap_bytes()
            + self
                .cameras
                .iter()
                .map(|c| c.image.pixels.capacity() as u64)
                .sum::<u64>()
    }
}
