//! Turns a stream of (schema, topic, payload) messages into a [`Scan`].

use std::borrow::Cow;
use std::collections::BTreeMap;

use super::error::ScanError;
use super::image::{decode_compressed_image, decode_raw_image};
use super::limits::ScanLimits;
use super::messages::{
    CameraInfoMsg, CompressedImageMsg, ImageMsg, MessageKind, PointCloud2Msg, TfMessageMsg,
};
use super::pointcloud::decode_point_cloud;
use super::{CameraFrame, FrameTransform, PointCloud, RgbImage, Scan, tf};
use crate::camera::CameraModel;
use crate::pose::RigidTransform;

/// An image message kept undecoded until [`ScanAssembler::finish`] knows it is needed, so a scan
/// that fails for another reason never pays for (or allocates) the decoded pixels.
#[derive(Debug)]
struct PendingImage {
    topic: String,
    kind: MessageKind,
    payload: Vec<u8>,
}

impl PendingImage {
    fn decode(&self, limits: &ScanLimits) -> Result<(String, RgbImage), ScanError> {
        let malformed = |source| ScanError::MalformedMessage {
            topic: self.topic.clone(),
            schema: self.kind.type_name(),
            source,
        };
        if self.kind == MessageKind::Image {
            let msg = ImageMsg::decode(&self.payload).map_err(malformed)?;
            Ok((msg.encoding.clone(), decode_raw_image(&msg, limits)?))
        } else {
            let msg = CompressedImageMsg::decode(&self.payload).map_err(malformed)?;
            Ok((
                compressed_encoding_name(msg.data),
                decode_compressed_image(&msg, limits)?,
            ))
        }
    }
}

/// Collects the messages of one scan; call [`ScanAssembler::add_message`] for every message
/// (in log order), then [`ScanAssembler::finish`].
///
/// Topics are recognised by schema, never by name. The first point cloud is the sweep; the first
/// image and the first `CameraInfo` of each camera frame are used; later ones are counted in the
/// warnings (a scan is one instant).
#[derive(Debug)]
pub struct ScanAssembler {
    limits: ScanLimits,
    lidar: Option<(String, PointCloud)>,
    dropped_points: usize,
    images: BTreeMap<String, PendingImage>,
    infos: BTreeMap<String, (String, CameraInfoMsg)>,
    transforms: Vec<FrameTransform>,
    ignored: BTreeMap<String, usize>,
    other_schemas: BTreeMap<String, usize>,
}

impl ScanAssembler {
    /// Starts an empty scan with the given limits.
    pub fn new(limits: ScanLimits) -> Self {
        Self {
            limits,
            lidar: None,
            dropped_points: 0,
            images: BTreeMap::new(),
            infos: BTreeMap::new(),
            transforms: Vec::new(),
            ignored: BTreeMap::new(),
            other_schemas: BTreeMap::new(),
        }
    }

    /// The limits in force.
    pub fn limits(&self) -> &ScanLimits {
        &self.limits
    }

    /// Whether a message on this schema would be used at all; lets a reader skip payloads, and
    /// chunks that hold nothing else.
    pub fn uses_schema(schema_name: &str) -> bool {
        MessageKind::from_schema_name(schema_name).is_some()
    }

    fn ignore(&mut self, what: String) {
        *self.ignored.entry(what).or_default() += 1;
    }

    /// Feeds one message. An owned payload is kept without a copy when it must wait for
    /// [`ScanAssembler::finish`] (images).
    pub fn add_message(
        &mut self,
        schema_name: &str,
        message_encoding: &str,
        topic: &str,
        payload: Cow<'_, [u8]>,
    ) -> Result<(), ScanError> {
        let Some(kind) = MessageKind::from_schema_name(schema_name) else {
            *self
                .other_schemas
                .entry(schema_name.to_owned())
                .or_default() += 1;
            return Ok(());
        };
        if !message_encoding.eq_ignore_ascii_case("cdr") {
            return Err(ScanError::UnsupportedMessageEncoding {
                topic: topic.to_owned(),
                encoding: message_encoding.to_owned(),
            });
        }
        let malformed = |source| ScanError::MalformedMessage {
            topic: topic.to_owned(),
            schema: kind.type_name(),
            source,
        };
        match kind {
            MessageKind::PointCloud2 => {
                if let Some((lidar_topic, _)) = &self.lidar {
                    let what = if lidar_topic == topic {
                        format!("later sweeps on {topic}")
                    } else {
                        format!("point cloud on {topic}")
                    };
                    self.ignore(what);
                    return Ok(());
                }
                let msg = PointCloud2Msg::decode(&payload).map_err(malformed)?;
                let (cloud, dropped) = decode_point_cloud(&msg, &self.limits)?;
                self.dropped_points = dropped;
                if cloud.is_empty() {
                    return Err(ScanError::EmptyPointCloud {
                        topic: topic.to_owned(),
                        dropped,
                    });
                }
                self.lidar = Some((topic.to_owned(), cloud));
            }
            MessageKind::Image | MessageKind::CompressedImage => {
                // Only the header is read now; the pixels are decoded in `finish`.
                let frame = if kind == MessageKind::Image {
                    ImageMsg::decode(&payload)
                        .map_err(malformed)?
                        .header
                        .frame_id
                } else {
                    CompressedImageMsg::decode(&payload)
                        .map_err(malformed)?
                        .header
                        .frame_id
                };
                if self.images.contains_key(&frame) {
                    self.ignore(format!("later images of {frame}"));
                    return Ok(());
                }
                self.check_camera_count(&frame)?;
                self.images.insert(
                    frame,
                    PendingImage {
                        topic: topic.to_owned(),
                        kind,
                        payload: payload.into_owned(),
                    },
                );
            }
            MessageKind::CameraInfo => {
                let msg = CameraInfoMsg::decode(&payload).map_err(malformed)?;
                if self.infos.contains_key(&msg.header.frame_id) {
                    self.ignore(format!("later camera_info of {}", msg.header.frame_id));
                    return Ok(());
                }
                self.check_camera_count(&msg.header.frame_id)?;
                self.infos
                    .insert(msg.header.frame_id.clone(), (topic.to_owned(), msg));
            }
            MessageKind::TfMessage => {
                let msg = TfMessageMsg::decode(&payload).map_err(malformed)?;
                let is_static = topic.trim_end_matches('/').ends_with("tf_static");
                let total = self.transforms.len() + msg.transforms.len();
                if total > self.limits.max_transforms {
                    return Err(ScanError::TooManyTransforms {
                        transforms: total,
                        limit: self.limits.max_transforms,
                    });
                }
                for t in msg.transforms {
                    let parent_from_child =
                        RigidTransform::from_xyzw_translation(t.rotation_xyzw, t.translation_m)
                            .ok()
                            .filter(|p| p.translation_m.is_finite())
                            .ok_or_else(|| ScanError::BadTransform {
                                topic: topic.to_owned(),
                                parent: t.header.frame_id.clone(),
                                child: t.child_frame_id.clone(),
                                message: format!(
                                    "quaternion {:?} / translation {:?} is not a rigid transform",
                                    t.rotation_xyzw, t.translation_m
                                ),
                            })?;
                    self.transforms.push(FrameTransform {
                        parent: t.header.frame_id,
                        child: t.child_frame_id,
                        parent_from_child,
                        is_static,
                    });
                }
            }
        }
        Ok(())
    }

    fn check_camera_count(&self, frame: &str) -> Result<(), ScanError> {
        let mut frames: Vec<&str> = self
            .images
            .keys()
            .chain(self.infos.keys())
            .map(String::as_str)
            .collect();
        frames.push(frame);
        frames.sort_unstable();
        frames.dedup();
        if frames.len() > self.limits.max_cameras {
            return Err(ScanError::TooManyCameras {
                cameras: frames.len(),
                limit: self.limits.max_cameras,
            });
        }
        Ok(())
    }

    fn found_summary(&self) -> String {
        let mut parts = Vec::new();
        if self.lidar.is_some() {
            parts.push("a point cloud".to_owned());
        }
        if !self.images.is_empty() {
            parts.push(format!(
                "images of {:?}",
                self.images.keys().collect::<Vec<_>>()
            ));
        }
        if !self.infos.is_empty() {
            parts.push(format!(
                "camera_info of {:?}",
                self.infos.keys().collect::<Vec<_>>()
            ));
        }
        if !self.transforms.is_empty() {
            parts.push(format!("{} transforms", self.transforms.len()));
        }
        for (schema, count) in &self.other_schemas {
            parts.push(format!("{count} {schema}"));
        }
        if parts.is_empty() {
            "no messages".to_owned()
        } else {
            parts.join(", ")
        }
    }

    /// Pairs images with intrinsics, composes each camera's `camera_from_lidar` guess, and
    /// returns the scan: [`ScanAssembler::prepare`], then [`PreparedScan::decode_images`].
    pub fn finish(self) -> Result<Scan, ScanError> {
        self.prepare()?.decode_images()
    }

    /// Every check that needs no image decoded (a point cloud, cameras with intrinsics, frame
    /// ids, each camera's transform chain, the claimed pixels against the cap), so a caller can
    /// see how much memory the images will take before any is decoded.
    pub fn prepare(self) -> Result<PreparedScan, ScanError> {
        let found = self.found_summary();
        let Some((lidar_topic, lidar)) = self.lidar else {
            return Err(ScanError::NoPointCloud { found });
        };
        check_frame_id("lidar", &lidar.frame_id)?;
        let mut warnings = Vec::new();
        if self.dropped_points > 0 {
            warnings.push(format!(
                "{} points were NaN or at the origin and were dropped",
                self.dropped_points
            ));
        }
        for (what, count) in &self.ignored {
            warnings.push(format!("ignored {count} {what}"));
        }
        for frame in self.infos.keys().filter(|f| !self.images.contains_key(*f)) {
            warnings.push(
                ScanError::NoImage {
                    camera: frame.clone(),
                }
                .to_string(),
            );
        }
        let mut images = self.images;
        let orphan_images: Vec<String> = images
            .keys()
            .filter(|f| !self.infos.contains_key(*f))
            .cloned()
            .collect();
        if self.infos.is_empty() {
            if let Some(camera) = orphan_images.first() {
                return Err(ScanError::NoCameraInfo {
                    camera: camera.clone(),
                });
            }
            return Err(ScanError::NoCamera { found });
        }
        for camera in &orphan_images {
            warnings.push(
                ScanError::NoCameraInfo {
                    camera: camera.clone(),
                }
                .to_string(),
            );
        }
        // Cheap checks (intrinsics, TF) for every camera before any image is decoded.
        let mut paired = Vec::new();
        for (name, (info_topic, info)) in self.infos {
            let Some(pending) = images.remove(&name) else {
                continue;
            };
            // Some drivers leave the size out of CameraInfo; then it comes from the image below.
            let has_size = info.width != 0 && info.height != 0;
            let model = if has_size {
                Some(camera_model_for(&name, &info, info.width, info.height)?)
            } else {
                None
            };
            check_frame_id("camera", &name)?;
            let camera_from_lidar_guess = tf::lookup(&self.transforms, &name, &lidar.frame_id)?;
            paired.push(PairedCamera {
                name,
                info_topic,
                info,
                pending,
                model,
                camera_from_lidar_guess,
            });
        }
        // What the intrinsics claim is checked before any image is decoded; an image whose
        // CameraInfo gives no size counts once decoded (so at most one image over the cap).
        let limit = self.limits.max_total_image_pixels;
        let too_many = |pixels: u64| ScanError::TooManyImagePixels { pixels, limit };
        let claimed: u64 = paired
            .iter()
            .filter_map(|camera| camera.model.as_ref())
            .map(|m| u64::from(m.width) * u64::from(m.height))
            .sum();
        if claimed > limit {
            return Err(too_many(claimed));
        }
        Ok(PreparedScan {
            limits: self.limits,
            found,
            lidar_topic,
            lidar,
            paired,
            transforms: self.transforms,
            warnings,
        })
    }
}

/// A camera whose image and intrinsics were paired, its image not yet decoded.
#[derive(Debug)]
struct PairedCamera {
    name: String,
    info_topic: String,
    info: CameraInfoMsg,
    pending: PendingImage,
    /// `None` where `CameraInfo` gives no size: then it comes from the decoded image.
    model: Option<CameraModel>,
    camera_from_lidar_guess: RigidTransform,
}

/// A scan that passed every check short of decoding its images ([`ScanAssembler::prepare`]).
#[derive(Debug)]
pub struct PreparedScan {
    limits: ScanLimits,
    found: String,
    lidar_topic: String,
    lidar: PointCloud,
    paired: Vec<PairedCamera>,
    transforms: Vec<FrameTransform>,
    warnings: Vec<String>,
}

impl PreparedScan {
    /// An upper bound on the heap the decoded images take, and on what decoding them needs at
    /// most on top (one image's decoder output, up to 4 bytes a pixel, before it is converted):
    /// from the intrinsics' sizes, or the per-image cap where `CameraInfo` gives none, never
    /// above the scan's pixel cap.
    pub fn image_bytes_bound(&self) -> u64 {
        let pixels = |camera: &PairedCamera| {
            camera
                .model
                .as_ref()
                .map_or(self.limits.max_image_pixels, |m| {
                    u64::from(m.width) * u64::from(m.height)
                })
        };
        let total: u64 = self.paired.iter().map(pixels).sum();
        let largest = self.paired.iter().map(pixels).max().unwrap_or(0);
        let total = total.min(self.limits.max_total_image_pixels);
        3 * total + 4 * largest.min(total)
    }

    /// Heap bytes held now: the point cloud and the undecoded image messages.
    pub fn heap_bytes(&self) -> u64 {
        self.lidar.heap_bytes()
            + self
                .paired
                .iter()
                .map(|c| c.pending.payload.len() as u64)
                .sum::<u64>()
    }

    /// Decodes every camera's image and returns the scan.
    pub fn decode_images(self) -> Result<Scan, ScanError> {
        let Self {
            limits,
            found,
            lidar_topic,
            lidar,
            paired,
            transforms,
            warnings,
        } = self;
        let limit = limits.max_total_image_pixels;
        let too_many = |pixels: u64| ScanError::TooManyImagePixels { pixels, limit };
        let mut decoded_pixels: u64 = 0;
        let mut cameras = Vec::new();
        for camera in paired {
            let PairedCamera {
                name,
                info_topic,
                info,
                pending,
                model,
                camera_from_lidar_guess,
            } = camera;
            let (image_encoding, image) = pending.decode(&limits)?;
            decoded_pixels += u64::from(image.width) * u64::from(image.height);
            if decoded_pixels > limit {
                return Err(too_many(decoded_pixels));
            }
            let model = match model {
                Some(model) => model,
                None => camera_model_for(&name, &info, image.width, image.height)?,
            };
            if (model.width, model.height) != (image.width, image.height) {
                return Err(ScanError::ImageSizeMismatch {
                    camera: name,
                    image_width: image.width,
                    image_height: image.height,
                    info_width: model.width,
                    info_height: model.height,
                });
            }
            cameras.push(CameraFrame {
                name,
                image_topic: pending.topic,
                info_topic,
                image_encoding,
                image,
                model,
                camera_from_lidar_guess,
            });
        }
        if cameras.is_empty() {
            return Err(ScanError::NoCamera { found });
        }
        Ok(Scan {
            lidar_topic,
            lidar,
            cameras,
            transforms,
            warnings,
        })
    }
}

fn camera_model_for(
    name: &str,
    info: &CameraInfoMsg,
    width: u32,
    height: u32,
) -> Result<CameraModel, ScanError> {
    CameraModel::from_camera_info(width, height, &info.distortion_model, &info.d, &info.k).map_err(
        |source| ScanError::CameraModel {
            camera: name.to_owned(),
            source,
        },
    )
}

fn compressed_encoding_name(data: &[u8]) -> String {
    match image::guess_format(data) {
        Ok(image::ImageFormat::Png) => "png",
        Ok(image::ImageFormat::Jpeg) => "jpeg",
        _ => "unknown",
    }
    .to_owned()
}

/// Longest frame id accepted, in characters.
pub const MAX_FRAME_ID_CHARS: usize = 256;

/// Refuses a frame id that results and exports would carry but that is not a ROS-style name
/// (letters, digits, `_`, `/`, and the `.` and `-` real drivers use): a quote, a space, a
/// colon, a control character or markup in a frame id would otherwise reach YAML, XML and log
/// lines. An empty id passes (exports then name the frame `lidar`, or by the camera).
pub fn check_frame_id(role: &'static str, frame: &str) -> Result<(), ScanError> {
    let bad = |reason: &'static str| ScanError::BadFrameId {
        role,
        frame: frame.chars().take(MAX_FRAME_ID_CHARS).collect(),
        reason,
        max_chars: MAX_FRAME_ID_CHARS,
    };
    if frame.chars().count() > MAX_FRAME_ID_CHARS {
        return Err(bad("it is too long"));
    }
    if !frame
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '/' | '.' | '-'))
    {
        return Err(bad("it holds a character outside the allowed set"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ids_are_names_not_markup() {
        for good in [
            "velo_link",
            "cam2_optical",
            "LIDAR_TOP",
            "/base_link",
            "rs-128.front",
            "",
        ] {
            assert_eq!(check_frame_id("camera", good), Ok(()), "{good}");
        }
        for bad in [
            "cam \"x\"",
            "a: b",
            "<joint/>",
            "x\ny",
            "kamera_ü",
            "tab\there",
        ] {
            assert!(
                matches!(
                    check_frame_id("camera", bad),
                    Err(ScanError::BadFrameId { .. })
                ),
                "{bad:?}"
            );
        }
        let long = "x".repeat(MAX_FRAME_ID_CHARS + 1);
        let Err(ScanError::BadFrameId { frame, reason, .. }) = check_frame_id("lidar", &long)
        else {
            panic!("a long id passed");
        };
        assert_eq!(
            (frame.len(), reason),
            (MAX_FRAME_ID_CHARS, "it is too long")
        );
    }
}
