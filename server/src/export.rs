//! A delivered extrinsic in the forms vehicle stacks and tools read: JSON, ROS `tf_static` YAML,
//! a URDF robot, OpenCV YAML, KITTI calib text, an Autoware sensor-kit calibration and koide3's
//! direct_visual_lidar_calibration `calib.json`, each naming the scan's own frames. A format that
//! cannot hold the camera's lens refuses ([`ExportError`]) rather than drop it unsaid.

use std::fmt::Write as _;

use xrcal_shared::camera::{CameraModel, Distortion};
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::JobResult;
use xrcal_shared::scan::tf::LidarMount;

/// The export formats of `xrcal export` and `GET /jobs/{id}/export?format=`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum ExportFormat {
    /// `{"camera_from_lidar": [[4×4]], …}`.
    Json,
    /// A `geometry_msgs/TransformStamped` for `/tf_static` (parent: lidar, child: camera).
    TfStatic,
    /// The lidar's corrected mount for `/tf_static`: its parent frame → the lidar, the one edge
    /// of the vehicle's tree that changes when the lidar moved.
    TfStaticMount,
    /// A URDF robot: the lidar link, the camera link and the fixed joint between them.
    Urdf,
    /// OpenCV `FileStorage` YAML with the extrinsic and the intrinsics.
    OpencvYaml,
    /// KITTI object `calib.txt`: `P0`–`P3`, `R0_rect`, `Tr_velo_to_cam`, `Tr_imu_to_velo`.
    Kitti,
    /// Autoware's `sensor_kit_calibration.yaml` layout: the camera's body link in the lidar frame.
    Autoware,
    /// koide3 direct_visual_lidar_calibration's `calib.json`.
    DvlcCalib,
}

impl ExportFormat {
    /// Every format.
    pub const ALL: [ExportFormat; 8] = [
        ExportFormat::Json,
        ExportFormat::TfStatic,
        ExportFormat::TfStaticMount,
        ExportFormat::Urdf,
        ExportFormat::OpencvYaml,
        ExportFormat::Kitti,
        ExportFormat::Autoware,
        ExportFormat::DvlcCalib,
    ];

    /// The name in `?format=` and `--format`.
    pub fn as_str(self) -> &'static str {
        match self {
            ExportFormat::Json => "json",
            ExportFormat::TfStatic => "tf-static",
            ExportFormat::TfStaticMount => "tf-static-mount",
            ExportFormat::Urdf => "urdf",
            ExportFormat::OpencvYaml => "opencv-yaml",
            ExportFormat::Kitti => "kitti",
            ExportFormat::Autoware => "autoware",
            ExportFormat::DvlcCalib => "dvlc-calib",
        }
    }

    /// Its media type.
    pub fn media_type(self) -> &'static str {
        match self {
            ExportFormat::Json | ExportFormat::DvlcCalib => "application/json",
            ExportFormat::TfStatic
            | ExportFormat::TfStaticMount
            | ExportFormat::OpencvYaml
            | ExportFormat::Autoware => "application/yaml",
            ExportFormat::Urdf => "application/xml",
            ExportFormat::Kitti => "text/plain; charset=utf-8",
        }
    }

    /// The file name of job `job_id`'s export: the id (which holds the camera's name, from the
    /// scan) with anything but `A–Z a–z 0–9 . _ -` replaced, so it is safe in a header.
    pub fn file_name(self, job_id: &str) -> String {
        let job_id: String = job_id
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let suffix = match self {
            ExportFormat::Json => ".json",
            ExportFormat::TfStatic => "-tf_static.yaml",
            ExportFormat::TfStaticMount => "-tf_static_mount.yaml",
            ExportFormat::Urdf => ".urdf",
            ExportFormat::OpencvYaml => "-opencv.yaml",
            ExportFormat::Kitti => "-calib.txt",
            ExportFormat::Autoware => "-sensor_kit_calibration.yaml",
            ExportFormat::DvlcCalib => "-calib.json",
        };
        format!("{job_id}{suffix}")
    }
}

/// What an export may be asked besides its format.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExportOptions {
    /// Write a KITTI calib for a lens with distortion, which KITTI cannot hold: it is dropped.
    pub drop_distortion: bool,
}

/// Why a format cannot hold a job's camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExportError {
    /// The format has no distortion; the camera has some.
    #[error(
        "{format} holds no lens distortion, and this camera's is {model} [{coefficients}]: export \
         opencv-yaml or json, which keep it, or ask for {format} with drop_distortion=true \
         (--drop-distortion) to write it without"
    )]
    DistortionDropped {
        format: &'static str,
        model: &'static str,
        coefficients: String,
    },
    /// The scan's TF tree gives the lidar no parent edge apart from the camera.
    #[error(
        "the scan's TF tree has no frame the lidar {lidar} hangs from apart from the camera \
         {camera} (the lidar is the root, or the camera hangs from it): export tf-static, the \
         camera's pose in the lidar frame"
    )]
    NoLidarMount { lidar: String, camera: String },
    /// The format has no such camera model.
    #[error("{format} has no {model} camera model: export opencv-yaml or json")]
    ModelUnsupported {
        format: &'static str,
        model: &'static str,
    },
}

/// Everything an export needs.
#[derive(Debug, Clone)]
pub struct Extrinsic<'a> {
    /// The job.
    pub job_id: &'a str,
    /// The lidar's frame id.
    pub lidar_frame: &'a str,
    /// The camera's (optical) frame id.
    pub camera_frame: &'a str,
    /// The delivered result: the pose and how it was made.
    pub result: &'a JobResult,
    /// The camera's intrinsics.
    pub camera: &'a CameraModel,
    /// Where the lidar hangs in the scan's TF tree, seen from the camera, when it does.
    pub lidar_mount: Option<&'a LidarMount<String>>,
}

impl Extrinsic<'_> {
    /// How the pose was made, in one line for a file's comment.
    fn provenance(&self) -> String {
        comment_text(&self.provenance_line())
    }

    fn provenance_line(&self) -> String {
        let r = self.result;
        let mut line = format!("method {}", r.method.as_str());
        if let Some(u) = &r.uncertainty {
            let _ = write!(
                line,
                ", uncertainty {:.3} deg / {:.4} m",
                u.rotation_deg, u.translation_m
            );
        }
        if let Some(by) = &r.submitted_by {
            let _ = write!(line, ", submitted by {by}");
        }
        let _ = write!(line, ", delivered {}", r.delivered_at);
        line
    }
}

/// `text` as a YAML double-quoted scalar: always a string (a frame named `1` or `null` stays
/// one), with `\\`, `"` and control characters escaped.
fn yaml_string(text: &str) -> String {
    let mut out = String::with_capacity(text.len() + 2);
    out.push('"');
    for c in text.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// `text` escaped for an XML attribute value in double quotes.
fn xml_attribute(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c if c.is_control() => {
                let _ = write!(out, "&#{};", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out
}

/// `text` safe inside a one-line YAML (`#`) or XML (`<!-- -->`) comment: no line breaks or other
/// control characters, no `--`.
fn comment_text(text: &str) -> String {
    let flat: String = text
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect();
    flat.replace("--", "- -")
}

/// Roll, pitch, yaw (fixed axes x, y, z: `R = Rz(yaw)·Ry(pitch)·Rx(roll)`), as URDF and ROS use.
pub fn roll_pitch_yaw_rad(transform: &RigidTransform) -> [f64; 3] {
    let m = transform.to_row_major();
    let pitch = (-m[2][0]).clamp(-1.0, 1.0).asin();
    let roll = m[2][1].atan2(m[2][2]);
    let yaw = m[1][0].atan2(m[0][0]);
    [roll, pitch, yaw]
}

fn matrix_rows(m: &[[f64; 4]; 4], rows: usize) -> Vec<f64> {
    m.iter()
        .take(rows)
        .flat_map(|r| r.iter().copied())
        .collect()
}

fn join(values: &[f64]) -> String {
    values
        .iter()
        .map(|v| format!("{v:.12e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// OpenCV's and ROS's five `plumb_bob` coefficients for a lens without distortion: OpenCV takes
/// 4, 5, 8, 12 or 14 coefficients, never none.
fn opencv_distortion(camera: &CameraModel) -> Vec<f64> {
    let d = camera.distortion.coefficients();
    if d.is_empty() { vec![0.0; 5] } else { d }
}

/// The camera's body link (x forward, y left, z up, as Autoware and REP 103 name links) for its
/// optical frame (x right, y down, z forward): `optical_from_link`, and the link's name.
fn body_link(camera_frame: &str) -> (RigidTransform, String) {
    // The link's axes seen in the optical frame: forward is +z, left is −x, up is −y.
    let optical_from_link =
        glam::DMat3::from_cols(glam::DVec3::Z, glam::DVec3::NEG_X, glam::DVec3::NEG_Y);
    let transform = RigidTransform::new(
        glam::DQuat::from_mat3(&optical_from_link),
        glam::DVec3::ZERO,
    );
    let stem = ["_optical_frame", "_optical_link", "_optical"]
        .iter()
        .find_map(|suffix| camera_frame.strip_suffix(suffix))
        .unwrap_or(camera_frame);
    let name = if stem.ends_with("link") {
        stem.to_owned()
    } else {
        format!("{stem}_link")
    };
    (transform, name)
}

/// A `/tf_static` YAML of one `TransformStamped`, `parent_from_child`, after `comment` lines.
fn transform_stamped_yaml(
    comment: &str,
    parent: &str,
    child: &str,
    parent_from_child: &RigidTransform,
) -> String {
    let t = parent_from_child.translation_m;
    let q = parent_from_child.rotation;
    format!(
        "{comment}transforms:\n- header:\n    frame_id: {parent}\n  child_frame_id: {child}\n  transform:\n    translation:\n      x: {tx:.9}\n      y: {ty:.9}\n      z: {tz:.9}\n    rotation:\n      x: {qx:.12}\n      y: {qy:.12}\n      z: {qz:.12}\n      w: {qw:.12}\n",
        parent = yaml_string(parent),
        child = yaml_string(child),
        tx = t.x,
        ty = t.y,
        tz = t.z,
        qx = q.x,
        qy = q.y,
        qz = q.z,
        qw = q.w,
    )
}

/// Renders the extrinsic in `format`.
pub fn render(
    format: ExportFormat,
    e: &Extrinsic<'_>,
    options: ExportOptions,
) -> Result<String, ExportError> {
    let m = *e.result.camera_from_lidar.matrix();
    // The TF/URDF convention: the child's pose in the parent, here the camera in the lidar frame.
    let lidar_from_camera = e.result.camera_from_lidar.transform().inverse();
    let t = lidar_from_camera.translation_m;
    let q = lidar_from_camera.rotation;
    let mut out = String::new();
    match format {
        ExportFormat::Json => {
            let value = serde_json::json!({
                "job_id": e.job_id,
                "camera_from_lidar": m,
                "direction": "camera_from_lidar maps points in the lidar frame into the camera optical frame (x right, y down, z forward)",
                "lidar_frame": e.lidar_frame,
                "camera_frame": e.camera_frame,
                "method": e.result.method,
                "uncertainty": e.result.uncertainty,
                "covariance": e.result.covariance,
                "refinement": e.result.refinement,
                "anchors": e.result.anchors,
                "submitted_by": e.result.submitted_by,
                "delivered_at": e.result.delivered_at,
            });
            out = serde_json::to_string_pretty(&value).unwrap_or_default();
            out.push('\n');
        }
        ExportFormat::TfStatic => {
            let comment = format!(
                "# xrcal job {}: the camera's pose in the lidar frame (lidar_from_camera = camera_from_lidar⁻¹)\n# {}\n",
                comment_text(e.job_id),
                e.provenance()
            );
            out =
                transform_stamped_yaml(&comment, e.lidar_frame, e.camera_frame, &lidar_from_camera);
        }
        ExportFormat::TfStaticMount => {
            let Some(mount) = e.lidar_mount else {
                return Err(ExportError::NoLidarMount {
                    lidar: e.lidar_frame.to_owned(),
                    camera: e.camera_frame.to_owned(),
                });
            };
            let parent_from_lidar = mount
                .parent_from_camera
                .compose(&e.result.camera_from_lidar.transform());
            let comment = format!(
                "# xrcal job {}: the lidar's corrected mount, parent_from_lidar = parent_from_camera · camera_from_lidar,\n\
                 # the camera's place in {} kept as the scan's TF tree had it; publish it instead of the old {} → {} edge\n# {}\n",
                comment_text(e.job_id),
                comment_text(&mount.parent_frame),
                comment_text(&mount.parent_frame),
                comment_text(e.lidar_frame),
                e.provenance()
            );
            out = transform_stamped_yaml(
                &comment,
                &mount.parent_frame,
                e.lidar_frame,
                &parent_from_lidar,
            );
        }
        ExportFormat::Urdf => {
            let [roll, pitch, yaw] = roll_pitch_yaw_rad(&lidar_from_camera);
            let _ = write!(
                out,
                "<?xml version=\"1.0\"?>\n\
                 <!-- xrcal job {job}: camera pose in the lidar frame; {made} -->\n\
                 <robot name=\"xrcal_{robot}\">\n  <link name=\"{parent}\"/>\n  <link name=\"{child}\"/>\n  \
                 <joint name=\"{parent}_to_{child}\" type=\"fixed\">\n    <parent link=\"{parent}\"/>\n    <child link=\"{child}\"/>\n    <origin xyz=\"{:.9} {:.9} {:.9}\" rpy=\"{roll:.12} {pitch:.12} {yaw:.12}\"/>\n  </joint>\n</robot>\n",
                t.x,
                t.y,
                t.z,
                job = comment_text(e.job_id),
                made = e.provenance(),
                robot = xml_attribute(e.job_id),
                parent = xml_attribute(e.lidar_frame),
                child = xml_attribute(e.camera_frame),
            );
        }
        ExportFormat::OpencvYaml => {
            let c = e.camera;
            let d = opencv_distortion(c);
            let _ = write!(
                out,
                "%YAML:1.0\n---\n# xrcal job {job}: camera_from_lidar maps {lidar} points into {camera}\n# {made}\n\
                 camera_from_lidar: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [ {ext} ]\n\
                 camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {fx:.9}, 0., {cx:.9}, 0., {fy:.9}, {cy:.9}, 0., 0., 1. ]\n\
                 distortion_model: \"{model}\"\n\
                 distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: {nd}\n   dt: d\n   data: [ {dist} ]\n\
                 image_width: {w}\nimage_height: {h}\n",
                job = comment_text(e.job_id),
                made = e.provenance(),
                lidar = comment_text(e.lidar_frame),
                camera = comment_text(e.camera_frame),
                ext = matrix_rows(&m, 4)
                    .iter()
                    .map(|v| format!("{v:.12e}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                fx = c.fx,
                fy = c.fy,
                cx = c.cx,
                cy = c.cy,
                model = e.camera.distortion.ros_model_name(),
                nd = d.len(),
                dist = d
                    .iter()
                    .map(|v| format!("{v:.12e}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                w = c.width,
                h = c.height,
            );
        }
        ExportFormat::Kitti => {
            let c = e.camera;
            let d = c.distortion.coefficients();
            if d.iter().any(|k| *k != 0.0) && !options.drop_distortion {
                return Err(ExportError::DistortionDropped {
                    format: format.as_str(),
                    model: c.distortion.ros_model_name(),
                    coefficients: d
                        .iter()
                        .map(|k| format!("{k}"))
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
            // KITTI readers take the lines by position (OpenPCDet: P2 is the third line), so
            // all seven are written and there is no comment line: P0–P3 are this camera, the
            // IMU is unknown (identity).
            let p = join(&[
                c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ]);
            let identity = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
            let _ = write!(
                out,
                "P0: {p}\nP1: {p}\nP2: {p}\nP3: {p}\nR0_rect: {}\nTr_velo_to_cam: {}\nTr_imu_to_velo: {}\n",
                join(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
                join(&matrix_rows(&m, 3)),
                join(&identity),
            );
        }
        ExportFormat::Autoware => {
            let (optical_from_link, link) = body_link(e.camera_frame);
            let lidar_from_link = lidar_from_camera.compose(&optical_from_link);
            let [roll, pitch, yaw] = roll_pitch_yaw_rad(&lidar_from_link);
            let t = lidar_from_link.translation_m;
            let _ = write!(
                out,
                "# xrcal job {job}: the camera's body link {link_comment} (x forward, y left, z up) in the\n\
                 # lidar frame; its optical frame {camera} is the link turned by rpy (-pi/2, 0, -pi/2).\n\
                 # {made}\n\
                 {parent}:\n  {child}:\n    x: {:.9}\n    y: {:.9}\n    z: {:.9}\n    roll: {roll:.12}\n    pitch: {pitch:.12}\n    yaw: {yaw:.12}\n",
                t.x,
                t.y,
                t.z,
                job = comment_text(e.job_id),
                link_comment = comment_text(&link),
                camera = comment_text(e.camera_frame),
                made = e.provenance(),
                parent = yaml_string(e.lidar_frame),
                child = yaml_string(&link),
            );
        }
        ExportFormat::DvlcCalib => {
            let c = e.camera;
            let camera_model = match c.distortion {
                Distortion::None | Distortion::PlumbBob { .. } => "plumb_bob",
                Distortion::Equidistant { .. } => "fisheye",
                Distortion::RationalPolynomial { .. } => {
                    return Err(ExportError::ModelUnsupported {
                        format: format.as_str(),
                        model: c.distortion.ros_model_name(),
                    });
                }
            };
            let value = serde_json::json!({
                "camera": {
                    "camera_model": camera_model,
                    "distortion_coeffs": opencv_distortion(c),
                    "intrinsics": [c.fx, c.fy, c.cx, c.cy],
                },
                "meta": {
                    "xrcal_job": e.job_id,
                    "lidar_frame": e.lidar_frame,
                    "camera_frame": e.camera_frame,
                    "image_width": c.width,
                    "image_height": c.height,
                    "made": e.provenance_line(),
                },
                "results": {
                    "T_lidar_camera": [t.x, t.y, t.z, q.x, q.y, q.z, q.w],
                },
            });
            out = serde_json::to_string_pretty(&value).unwrap_or_default();
            out.push('\n');
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use xrcal_shared::protocol::{ResultMethod, Uncertainty};

    fn sample() -> (RigidTransform, CameraModel) {
        let pose = RigidTransform::from_rotation_vector(
            DVec3::new(1.2, -1.1, 1.3),
            DVec3::new(0.05, -0.08, -0.27),
        );
        (
            pose,
            CameraModel::pinhole(1242, 375, 721.5, 721.5, 609.5, 172.8),
        )
    }

    fn result(pose: RigidTransform) -> JobResult {
        JobResult {
            camera_from_lidar: pose.into(),
            uncertainty: Some(Uncertainty {
                rotation_deg: 0.25,
                translation_m: 0.031,
            }),
            covariance: None,
            method: ResultMethod::ManualRefined,
            refinement: None,
            anchors: Vec::new(),
            submitted_by: Some("alice".into()),
            delivered_at: "2026-12-14T12:00:00Z".into(),
        }
    }

    fn extrinsic<'a>(result: &'a JobResult, camera: &'a CameraModel) -> Extrinsic<'a> {
        Extrinsic {
            job_id: "job_1",
            lidar_frame: "velo_link",
            camera_frame: "cam2_optical",
            result,
            camera,
            lidar_mount: None,
        }
    }

    #[test]
    fn names_from_scans_cannot_break_out_of_yaml_xml_or_comments() {
        assert_eq!(yaml_string("1"), "\"1\"");
        assert_eq!(yaml_string("a\"b\\c\nd"), "\"a\\\"b\\\\c\\u000ad\"");
        assert_eq!(
            xml_attribute("a\"/><evil x='1'>&"),
            "a&quot;/&gt;&lt;evil x=&apos;1&apos;&gt;&amp;"
        );
        assert_eq!(comment_text("alice\n- evil: 1 -->"), "alice - evil: 1 - ->");
        let (pose, camera) = sample();
        let mut delivered = result(pose);
        delivered.submitted_by = Some("mallory\ntransforms: []\n-->".into());
        let e = Extrinsic {
            camera_frame: "cam\"2",
            ..extrinsic(&delivered, &camera)
        };
        let tf = render(ExportFormat::TfStatic, &e, ExportOptions::default()).unwrap();
        // The name stays inside its comment line: one `transforms:` key, the comment then it.
        let keys: Vec<&str> = tf.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(
            keys.iter().filter(|l| l.starts_with("transforms:")).count(),
            1,
            "{tf}"
        );
        assert!(tf.lines().take(3).nth(2) == Some("transforms:"), "{tf}");
        assert!(tf.contains("child_frame_id: \"cam\\\"2\""), "{tf}");
        let urdf = render(ExportFormat::Urdf, &e, ExportOptions::default()).unwrap();
        assert_eq!(urdf.matches("-->").count(), 1, "{urdf}");
        assert!(urdf.contains("<child link=\"cam&quot;2\"/>"), "{urdf}");
    }

    #[test]
    fn file_names_are_safe_and_say_the_format() {
        assert_eq!(
            ExportFormat::Kitti.file_name("job_1-cam \"front\"/x"),
            "job_1-cam__front__x-calib.txt"
        );
        for format in ExportFormat::ALL {
            let parsed: ExportFormat =
                serde_json::from_value(serde_json::json!(format.as_str())).unwrap();
            assert_eq!(parsed, format);
            let by_clap = <ExportFormat as clap::ValueEnum>::from_str(format.as_str(), false);
            assert_eq!(by_clap, Ok(format), "the CLI and the query use one name");
        }
    }

    #[test]
    fn urdf_rpy_rebuilds_the_rotation() {
        let (pose, _) = sample();
        let [roll, pitch, yaw] = roll_pitch_yaw_rad(&pose);
        let rebuilt = glam::DQuat::from_rotation_z(yaw)
            * glam::DQuat::from_rotation_y(pitch)
            * glam::DQuat::from_rotation_x(roll);
        assert!(rebuilt.angle_between(pose.rotation) < 1e-12);
    }

    #[test]
    fn tf_static_is_the_inverse_and_kitti_the_forward_transform() {
        let (pose, camera) = sample();
        let delivered = result(pose);
        let e = extrinsic(&delivered, &camera);
        let tf = render(ExportFormat::TfStatic, &e, ExportOptions::default()).unwrap();
        assert!(
            tf.contains("frame_id: \"velo_link\"")
                && tf.contains("child_frame_id: \"cam2_optical\"")
        );
        let t = pose.inverse().translation_m;
        assert!(tf.contains(&format!("x: {:.9}", t.x)), "{tf}");
        let kitti = render(ExportFormat::Kitti, &e, ExportOptions::default()).unwrap();
        let tr: Vec<f64> = kitti
            .lines()
            .find_map(|l| l.strip_prefix("Tr_velo_to_cam: "))
            .unwrap()
            .split_whitespace()
            .map(|v| v.parse().unwrap())
            .collect();
        let m = pose.to_row_major();
        assert_eq!(tr.len(), 12);
        assert!((tr[3] - m[0][3]).abs() < 1e-12 && (tr[4] - m[1][0]).abs() < 1e-12);
        let json: serde_json::Value = serde_json::from_str(
            &render(ExportFormat::Json, &e, ExportOptions::default()).unwrap(),
        )
        .unwrap();
        assert_eq!(json["lidar_frame"], "velo_link");
        let back: [[f64; 4]; 4] =
            serde_json::from_value(json["camera_from_lidar"].clone()).unwrap();
        assert_eq!(back, m);
        assert_eq!(json["method"], "manual+refined");
        assert_eq!(json["uncertainty"]["rotation_deg"], 0.25);
        assert_eq!(json["submitted_by"], "alice");
        let cv = render(ExportFormat::OpencvYaml, &e, ExportOptions::default()).unwrap();
        assert!(cv.starts_with("%YAML:1.0") && cv.contains("image_width: 1242"));
        let urdf = render(ExportFormat::Urdf, &e, ExportOptions::default()).unwrap();
        assert!(
            urdf.contains("<parent link=\"velo_link\"/>")
                && urdf.contains("<child link=\"cam2_optical\"/>")
        );
        // The files with comments say how the pose was made.
        let made = "method manual+refined, uncertainty 0.250 deg / 0.0310 m, submitted by alice";
        for text in [&tf, &cv, &urdf] {
            assert!(text.contains(made), "{text}");
        }
    }
}
