//! [`Scan`] → ROS 2 messages: the inverse of [`super::ScanAssembler`], used to write synthetic
//! scans in exactly the layout a vehicle's recorder produces.

use std::io::Cursor;

use super::messages::{
    CameraInfoMsg, CompressedImageMsg, Header, MessageKind, PointCloud2Msg, PointField,
    RegionOfInterest, TfMessageMsg, TransformStampedMsg,
};
use super::{CameraFrame, RgbImage, Scan};
use crate::camera::{CameraModel, Distortion};

/// One serialised message, ready for a container writer.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodedMessage {
    /// Topic to publish on.
    pub topic: String,
    /// The message type.
    pub kind: MessageKind,
    /// The CDR payload.
    pub payload: Vec<u8>,
}

/// Why a scan could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// The image does not hold `width × height × 3` bytes.
    #[error("the image has {actual} bytes, expected {expected}")]
    ImageSize { expected: usize, actual: usize },
    /// PNG encoding failed.
    #[error("PNG encoding failed: {message}")]
    Png { message: String },
    /// A camera's image could not be encoded.
    #[error("camera '{camera}': {source}")]
    Camera {
        camera: String,
        source: Box<EncodeError>,
    },
}

/// ROS `CameraInfo` fields (`distortion_model`, `D`, `K`) for a camera model.
pub fn camera_info_fields(model: &CameraModel) -> (&'static str, Vec<f64>, [f64; 9]) {
    let k = [
        model.fx, 0.0, model.cx, 0.0, model.fy, model.cy, 0.0, 0.0, 1.0,
    ];
    let mut d = model.distortion.coefficients();
    if model.distortion == Distortion::None {
        // What ROS drivers publish for an undistorted camera.
        d = vec![0.0; 5];
    }
    (model.distortion.ros_model_name(), d, k)
}

fn header(frame_id: &str, stamp_ns: u64) -> Header {
    Header {
        stamp_sec: i32::try_from(stamp_ns / 1_000_000_000).unwrap_or(i32::MAX),
        stamp_nanosec: (stamp_ns % 1_000_000_000) as u32,
        frame_id: frame_id.to_owned(),
    }
}

/// Encodes an image as PNG.
pub fn encode_png(image: &RgbImage) -> Result<Vec<u8>, EncodeError> {
    let expected = image.width as usize * image.height as usize * 3;
    let buffer = image::RgbImage::from_raw(image.width, image.height, image.pixels.clone()).ok_or(
        EncodeError::ImageSize {
            expected,
            actual: image.pixels.len(),
        },
    )?;
    let mut png = Vec::new();
    buffer
        .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| EncodeError::Png {
            message: e.to_string(),
        })?;
    Ok(png)
}

fn encode_camera_png(camera: &CameraFrame) -> Result<Vec<u8>, EncodeError> {
    encode_png(&camera.image).map_err(|e| EncodeError::Camera {
        camera: camera.name.clone(),
        source: Box::new(e),
    })
}

/// Serialises a scan: `/tf_static` (every static transform), the point cloud (`x y z intensity`
/// float32, plus `ring` uint16 when present) and, per camera, a PNG `CompressedImage` and its
/// `CameraInfo`.
pub fn encode_scan(scan: &Scan, stamp_ns: u64) -> Result<Vec<EncodedMessage>, EncodeError> {
    let mut messages = Vec::new();
    let tf = TfMessageMsg {
        transforms: scan
            .transforms
            .iter()
            .filter(|t| t.is_static)
            .map(|t| {
                let q = t.parent_from_child.rotation;
                TransformStampedMsg {
                    header: header(&t.parent, stamp_ns),
                    child_frame_id: t.child.clone(),
                    translation_m: t.parent_from_child.translation_m.to_array(),
                    rotation_xyzw: [q.x, q.y, q.z, q.w],
                }
            })
            .collect(),
    };
    messages.push(EncodedMessage {
        topic: "/tf_static".into(),
        kind: MessageKind::TfMessage,
        payload: tf.encode(),
    });

    let cloud = &scan.lidar;
    let has_ring = cloud.rings.is_some();
    let point_step: u32 = if has_ring { 20 } else { 16 };
    let mut data = Vec::with_capacity(cloud.len() * point_step as usize);
    for (i, p) in cloud.positions_m.iter().enumerate() {
        for v in p {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let intensity = cloud.intensities.as_ref().map_or(0.0, |values| values[i]);
        data.extend_from_slice(&intensity.to_le_bytes());
        if let Some(rings) = &cloud.rings {
            data.extend_from_slice(&rings[i].to_le_bytes());
            data.extend_from_slice(&[0, 0]);
        }
    }
    let mut fields: Vec<PointField> = ["x", "y", "z", "intensity"]
        .iter()
        .enumerate()
        .map(|(i, name)| PointField {
            name: (*name).into(),
            offset: 4 * i as u32,
            datatype: 7,
            count: 1,
        })
        .collect();
    if has_ring {
        fields.push(PointField {
            name: "ring".into(),
            offset: 16,
            datatype: 4,
            count: 1,
        });
    }
    let width = u32::try_from(cloud.len()).unwrap_or(u32::MAX);
    let msg = PointCloud2Msg {
        header: header(&cloud.frame_id, stamp_ns),
        height: 1,
        width,
        fields,
        is_bigendian: false,
        point_step,
        row_step: point_step * width,
        data: &data,
        is_dense: true,
    };
    messages.push(EncodedMessage {
        topic: scan.lidar_topic.clone(),
        kind: MessageKind::PointCloud2,
        payload: msg.encode(),
    });

    for camera in &scan.cameras {
        let png = encode_camera_png(camera)?;
        let image = CompressedImageMsg {
            header: header(&camera.name, stamp_ns),
            format: "png".into(),
            data: &png,
        };
        messages.push(EncodedMessage {
            topic: camera.image_topic.clone(),
            kind: MessageKind::CompressedImage,
            payload: image.encode(),
        });
        let (distortion_model, d, k) = camera_info_fields(&camera.model);
        let m = &camera.model;
        let info = CameraInfoMsg {
            header: header(&camera.name, stamp_ns),
            height: m.height,
            width: m.width,
            distortion_model: distortion_model.into(),
            d,
            k,
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                m.fx, 0.0, m.cx, 0.0, 0.0, m.fy, m.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        };
        messages.push(EncodedMessage {
            topic: camera.info_topic.clone(),
            kind: MessageKind::CameraInfo,
            payload: info.encode(),
        });
    }
    Ok(messages)
}
