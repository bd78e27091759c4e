//! A delivered extrinsic in the forms vehicle stacks read: JSON, ROS `tf_static` YAML, a URDF
//! joint, OpenCV YAML and KITTI calib text, each naming the scan's own frames.

use std::fmt::Write as _;

use xrcal_shared::camera::CameraModel;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::protocol::JobResult;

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
    /// A fixed URDF joint from the lidar link to the camera link.
    Urdf,
    /// OpenCV `FileStorage` YAML with the extrinsic and the intrinsics.
    OpencvYaml,
    /// KITTI `calib.txt` lines (`P2`, `R0_rect`, `Tr_velo_to_cam`).
    Kitti,
}

impl ExportFormat {
    /// Every format.
    pub const ALL: [ExportFormat; 5] = [
        ExportFormat::Json,
        ExportFormat::TfStatic,
        ExportFormat::Urdf,
        ExportFormat::OpencvYaml,
        ExportFormat::Kitti,
    ];

    /// The name in `?format=` and `--format`.
    pub fn as_str(self) -> &'static str {
        match self {
            ExportFormat::Json => "json",
            ExportFormat::TfStatic => "tf-static",
            ExportFormat::Urdf => "urdf",
            ExportFormat::OpencvYaml => "opencv-yaml",
            ExportFormat::Kitti => "kitti",
        }
    }

    /// Its media type.
    pub fn media_type(self) -> &'static str {
        match self {
            ExportFormat::Json => "application/json",
            ExportFormat::TfStatic | ExportFormat::OpencvYaml => "application/yaml",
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
            ExportFormat::Urdf => ".urdf",
            ExportFormat::OpencvYaml => "-opencv.yaml",
            ExportFormat::Kitti => "-calib.txt",
        };
        format!("{job_id}{suffix}")
    }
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

/// Renders the extrinsic in `format`.
pub fn render(format: ExportFormat, e: &Extrinsic<'_>) -> String {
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
            let _ = write!(
                out,
                "# xrcal job {job}: the camera's pose in the lidar frame (lidar_from_camera = camera_from_lidar⁻¹)\n\
                 # {made}\n\
                 transforms:\n\
                 - header:\n    frame_id: {parent}\n  child_frame_id: {child}\n  transform:\n    translation:\n      x: {tx:.9}\n      y: {ty:.9}\n      z: {tz:.9}\n    rotation:\n      x: {qx:.12}\n      y: {qy:.12}\n      z: {qz:.12}\n      w: {qw:.12}\n",
                job = comment_text(e.job_id),
                made = e.provenance(),
                parent = yaml_string(e.lidar_frame),
                child = yaml_string(e.camera_frame),
                tx = t.x,
                ty = t.y,
                tz = t.z,
                qx = q.x,
                qy = q.y,
                qz = q.z,
                qw = q.w,
            );
        }
        ExportFormat::Urdf => {
            let [roll, pitch, yaw] = roll_pitch_yaw_rad(&lidar_from_camera);
            let _ = write!(
                out,
                "<!-- xrcal job {job}: camera pose in the lidar frame; {made} -->\n\
                 <joint name=\"{parent}_to_{child}\" type=\"fixed\">\n  <parent link=\"{parent}\"/>\n  <child link=\"{child}\"/>\n  <origin xyz=\"{:.9} {:.9} {:.9}\" rpy=\"{roll:.12} {pitch:.12} {yaw:.12}\"/>\n</joint>\n",
                t.x,
                t.y,
                t.z,
                job = comment_text(e.job_id),
                made = e.provenance(),
                parent = xml_attribute(e.lidar_frame),
                child = xml_attribute(e.camera_frame),
            );
        }
        ExportFormat::OpencvYaml => {
            let c = e.camera;
            let d = e.camera.distortion.coefficients();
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
                nd = d.len().max(1),
                dist = if d.is_empty() {
                    "0.".to_owned()
                } else {
                    d.iter()
                        .map(|v| format!("{v:.12e}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                },
                w = c.width,
                h = c.height,
            );
        }
        ExportFormat::Kitti => {
            let c = e.camera;
            let p2 = [
                c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
            ];
            let _ = write!(
                out,
                "P2: {}\nR0_rect: {}\nTr_velo_to_cam: {}\n",
                join(&p2),
                join(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
                join(&matrix_rows(&m, 3)),
            );
        }
    }
    out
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
        let tf = render(ExportFormat::TfStatic, &e);
        // The name stays inside its comment line: one `transforms:` key, the comment then it.
        let keys: Vec<&str> = tf.lines().filter(|l| !l.starts_with('#')).collect();
        assert_eq!(
            keys.iter().filter(|l| l.starts_with("transforms:")).count(),
            1,
            "{tf}"
        );
        assert!(tf.lines().take(3).nth(2) == Some("transforms:"), "{tf}");
        assert!(tf.contains("child_frame_id: \"cam\\\"2\""), "{tf}");
        let urdf = render(ExportFormat::Urdf, &e);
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
        let tf = render(ExportFormat::TfStatic, &e);
        assert!(
            tf.contains("frame_id: \"velo_link\"")
                && tf.contains("child_frame_id: \"cam2_optical\"")
        );
        let t = pose.inverse().translation_m;
        assert!(tf.contains(&format!("x: {:.9}", t.x)), "{tf}");
        let kitti = render(ExportFormat::Kitti, &e);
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
        let json: serde_json::Value =
            serde_json::from_str(&render(ExportFormat::Json, &e)).unwrap();
        assert_eq!(json["lidar_frame"], "velo_link");
        let back: [[f64; 4]; 4] =
            serde_json::from_value(json["camera_from_lidar"].clone()).unwrap();
        assert_eq!(back, m);
        assert_eq!(json["method"], "manual+refined");
        assert_eq!(json["uncertainty"]["rotation_deg"], 0.25);
        assert_eq!(json["submitted_by"], "alice");
        let cv = render(ExportFormat::OpencvYaml, &e);
        assert!(cv.starts_with("%YAML:1.0") && cv.contains("image_width: 1242"));
        let urdf = render(ExportFormat::Urdf, &e);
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
