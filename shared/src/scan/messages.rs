//! The ROS 2 messages a scan is made of, read from and written to CDR.
//!
//! Field order follows the `.msg` definitions (also given here as [`schema_text`], the text an
//! MCAP `ros2msg` schema carries). Byte payloads are borrowed, never copied.

use super::cdr::{CdrError, CdrReader, CdrWriter};

/// ROS 2 type names this crate reads, as MCAP schemas name them.
pub mod type_name {
    /// `sensor_msgs/msg/PointCloud2`.
    pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
    /// `sensor_msgs/msg/Image`.
    pub const IMAGE: &str = "sensor_msgs/msg/Image";
    /// `sensor_msgs/msg/CompressedImage`.
    pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
    /// `sensor_msgs/msg/CameraInfo`.
    pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
    /// `tf2_msgs/msg/TFMessage`.
    pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
}

/// The kinds of message a scan uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageKind {
    /// A lidar sweep.
    PointCloud2,
    /// A raw image.
    Image,
    /// A PNG or JPEG image.
    CompressedImage,
    /// Camera intrinsics.
    CameraInfo,
    /// Transforms between frames.
    TfMessage,
}

impl MessageKind {
    /// Recognises a schema name; accepts the ROS 1 style `pkg/Type` spelling too.
    pub fn from_schema_name(name: &str) -> Option<Self> {
        let normalized = name.trim().replace("/msg/", "/");
        Some(match normalized.as_str() {
            "sensor_msgs/PointCloud2" => Self::PointCloud2,
            "sensor_msgs/Image" => Self::Image,
            "sensor_msgs/CompressedImage" => Self::CompressedImage,
            "sensor_msgs/CameraInfo" => Self::CameraInfo,
            "tf2_msgs/TFMessage" => Self::TfMessage,
            _ => return None,
        })
    }

    /// The ROS 2 type name.
    pub fn type_name(self) -> &'static str {
        match self {
            Self::PointCloud2 => type_name::POINT_CLOUD2,
            Self::Image => type_name::IMAGE,
            Self::CompressedImage => type_name::COMPRESSED_IMAGE,
            Self::CameraInfo => type_name::CAMERA_INFO,
            Self::TfMessage => type_name::TF_MESSAGE,
        }
    }
}

const SEPARATOR: &str =
    "================================================================================\n";
const TIME_DEF: &str = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
const HEADER_DEF: &str = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";

/// The `ros2msg` schema text of a message kind (definition plus its dependencies), as a ROS 2
/// recorder writes it into an MCAP schema record.
pub fn schema_text(kind: MessageKind) -> String {
    let header_deps = format!("{SEPARATOR}{HEADER_DEF}{SEPARATOR}{TIME_DEF}");
    match kind {
        MessageKind::PointCloud2 => format!(
            "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n\
             bool    is_bigendian\nuint32  point_step\nuint32  row_step\nuint8[] data\nbool is_dense\n\
             {header_deps}{SEPARATOR}MSG: sensor_msgs/PointField\nuint8 INT8    = 1\nuint8 UINT8   = 2\n\
             uint8 INT16   = 3\nuint8 UINT16  = 4\nuint8 INT32   = 5\nuint8 UINT32  = 6\n\
             uint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\nstring name\nuint32 offset\nuint8  datatype\nuint32 count\n"
        ),
        MessageKind::Image => format!(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n\
             uint32 step\nuint8[] data\n{header_deps}"
        ),
        MessageKind::CompressedImage => {
            format!("std_msgs/Header header\nstring format\nuint8[] data\n{header_deps}")
        }
        MessageKind::CameraInfo => format!(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n\
             float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n\
             sensor_msgs/RegionOfInterest roi\n{header_deps}{SEPARATOR}MSG: sensor_msgs/RegionOfInterest\n\
             uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
        ),
        MessageKind::TfMessage => format!(
            "geometry_msgs/TransformStamped[] transforms\n{SEPARATOR}MSG: geometry_msgs/TransformStamped\n\
             std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n\
             {header_deps}{SEPARATOR}MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n\
             geometry_msgs/Quaternion rotation\n{SEPARATOR}MSG: geometry_msgs/Vector3\nfloat64 x\n\
             float64 y\nfloat64 z\n{SEPARATOR}MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\n\
             float64 z 0\nfloat64 w 1\n"
        ),
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Header {
    /// Seconds of the stamp.
    pub stamp_sec: i32,
    /// Nanoseconds of the stamp.
    pub stamp_nanosec: u32,
    /// The coordinate frame the data is in.
    pub frame_id: String,
}

impl Header {
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp_sec: r.read_i32("header.stamp.sec")?,
            stamp_nanosec: r.read_u32("header.stamp.nanosec")?,
            frame_id: normalize_frame(r.read_string("header.frame_id")?),
        })
    }

    fn write(&self, w: &mut CdrWriter) {
        w.write_i32(self.stamp_sec);
        w.write_u32(self.stamp_nanosec);
        w.write_string(&self.frame_id);
    }
}

/// ROS 1 tools wrote frame ids with a leading slash; tf2 drops it.
fn normalize_frame(frame: &str) -> String {
    frame.trim().trim_start_matches('/').to_owned()
}

/// `sensor_msgs/PointField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    /// Field name (`x`, `intensity`, `ring`, …).
    pub name: String,
    /// Byte offset inside a point.
    pub offset: u32,
    /// `INT8 = 1` … `FLOAT64 = 8`.
    pub datatype: u8,
    /// Number of elements (1 for scalars).
    pub count: u32,
}

/// `sensor_msgs/PointCloud2`, with its data borrowed.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud2Msg<'a> {
    /// Header; `frame_id` is the lidar frame.
    pub header: Header,
    /// Rows (1 for unorganised clouds).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// Layout of one point.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: &'a [u8],
    /// True when no point is invalid.
    pub is_dense: bool,
}

/// Bytes a serialised `PointField` takes at least (empty name).
const MIN_POINT_FIELD_BYTES: usize = 4 + 1 + 4 + 1 + 4;

impl<'a> PointCloud2Msg<'a> {
    /// Reads the message from a CDR payload.
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        let header = Header::read(&mut r)?;
        let height = r.read_u32("height")?;
        let width = r.read_u32("width")?;
        let field_count = r.read_sequence_len("fields", MIN_POINT_FIELD_BYTES)?;
        let mut fields = Vec::with_capacity(field_count);
        for _ in 0..field_count {
            fields.push(PointField {
                name: r.read_string("fields.name")?.to_owned(),
                offset: r.read_u32("fields.offset")?,
                datatype: r.read_u8("fields.datatype")?,
                count: r.read_u32("fields.count")?,
            });
        }
        Ok(Self {
            header,
            height,
            width,
            fields,
            is_bigendian: r.read_bool("is_bigendian")?,
            point_step: r.read_u32("point_step")?,
            row_step: r.read_u32("row_step")?,
            data: r.read_byte_sequence("data")?,
            is_dense: r.read_bool("is_dense")?,
        })
    }

    /// Writes the message as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_len(self.fields.len());
        for f in &self.fields {
            w.write_string(&f.name);
            w.write_u32(f.offset);
            w.write_u8(f.datatype);
            w.write_u32(f.count);
        }
        w.write_bool(self.is_bigendian);
        w.write_u32(self.point_step);
        w.write_u32(self.row_step);
        w.write_bytes(self.data);
        w.write_bool(self.is_dense);
        w.finish()
    }
}

/// `sensor_msgs/Image`, with its data borrowed.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageMsg<'a> {
    /// Header; `frame_id` names the camera.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `bgr8`, `mono16`, …).
    pub encoding: String,
    /// Byte order of multi-byte pixels.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// The pixels.
    pub data: &'a [u8],
}

impl<'a> ImageMsg<'a> {
    /// Reads the message from a CDR payload.
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            height: r.read_u32("height")?,
            width: r.read_u32("width")?,
            encoding: r.read_string("encoding")?.trim().to_owned(),
            is_bigendian: r.read_u8("is_bigendian")?,
            step: r.read_u32("step")?,
            data: r.read_byte_sequence("data")?,
        })
    }

    /// Writes the message as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_string(&self.encoding);
        w.write_u8(self.is_bigendian);
        w.write_u32(self.step);
        w.write_bytes(self.data);
        w.finish()
    }
}

/// `sensor_msgs/CompressedImage`, with its data borrowed.
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImageMsg<'a> {
    /// Header; `frame_id` names the camera.
    pub header: Header,
    /// `jpeg`, `png`, or the image_transport form `bgr8; jpeg compressed bgr8`.
    pub format: String,
    /// The compressed file.
    pub data: &'a [u8],
}

impl<'a> CompressedImageMsg<'a> {
    /// Reads the message from a CDR payload.
    pub fn decode(payload: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            format: r.read_string("format")?.trim().to_owned(),
            data: r.read_byte_sequence("data")?,
        })
    }

    /// Writes the message as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.write_string(&self.format);
        w.write_bytes(self.data);
        w.finish()
    }
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RegionOfInterest {
    /// Left edge.
    pub x_offset: u32,
    /// Top edge.
    pub y_offset: u32,
    /// Rows (0: full image).
    pub height: u32,
    /// Columns (0: full image).
    pub width: u32,
    /// Whether the ROI should be rectified.
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfoMsg {
    /// Header; `frame_id` names the camera.
    pub header: Header,
    /// Image rows the calibration is for.
    pub height: u32,
    /// Image columns the calibration is for.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial` or `equidistant`.
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// Projection matrix, row-major.
    pub p: [f64; 12],
    /// Horizontal binning.
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Region of interest.
    pub roi: RegionOfInterest,
}

impl CameraInfoMsg {
    /// Reads the message from a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            height: r.read_u32("height")?,
            width: r.read_u32("width")?,
            distortion_model: r.read_string("distortion_model")?.trim().to_owned(),
            d: r.read_f64_sequence("d")?,
            k: r.read_f64_array("k")?,
            r: r.read_f64_array("r")?,
            p: r.read_f64_array("p")?,
            binning_x: r.read_u32("binning_x")?,
            binning_y: r.read_u32("binning_y")?,
            roi: RegionOfInterest {
                x_offset: r.read_u32("roi.x_offset")?,
                y_offset: r.read_u32("roi.y_offset")?,
                height: r.read_u32("roi.height")?,
                width: r.read_u32("roi.width")?,
                do_rectify: r.read_bool("roi.do_rectify")?,
            },
        })
    }

    /// Writes the message as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_string(&self.distortion_model);
        w.write_f64_sequence(&self.d);
        w.write_f64_array(&self.k);
        w.write_f64_array(&self.r);
        w.write_f64_array(&self.p);
        w.write_u32(self.binning_x);
        w.write_u32(self.binning_y);
        w.write_u32(self.roi.x_offset);
        w.write_u32(self.roi.y_offset);
        w.write_u32(self.roi.height);
        w.write_u32(self.roi.width);
        w.write_bool(self.roi.do_rectify);
        w.finish()
    }
}

/// `geometry_msgs/TransformStamped`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStampedMsg {
    /// Header; `frame_id` is the parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Translation of the child origin in the parent frame, metres.
    pub translation_m: [f64; 3],
    /// Rotation as a quaternion `x, y, z, w`.
    pub rotation_xyzw: [f64; 4],
}

/// `tf2_msgs/TFMessage`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TfMessageMsg {
    /// The transforms.
    pub transforms: Vec<TransformStampedMsg>,
}

/// Bytes a serialised `TransformStamped` takes at least.
const MIN_TRANSFORM_BYTES: usize = 8 + 4 + 4 + 7 * 8;

impl TfMessageMsg {
    /// Reads the message from a CDR payload.
    pub fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        let count = r.read_sequence_len("transforms", MIN_TRANSFORM_BYTES)?;
        let mut transforms = Vec::with_capacity(count);
        for _ in 0..count {
            let header = Header::read(&mut r)?;
            let child_frame_id = normalize_frame(r.read_string("child_frame_id")?);
            let translation_m = r.read_f64_array("transform.translation")?;
            let rotation_xyzw = r.read_f64_array("transform.rotation")?;
            transforms.push(TransformStampedMsg {
                header,
                child_frame_id,
                translation_m,
                rotation_xyzw,
            });
        }
        Ok(Self { transforms })
    }

    /// Writes the message as a CDR payload.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.write_len(self.transforms.len());
        for t in &self.transforms {
            t.header.write(&mut w);
            w.write_string(&t.child_frame_id);
            w.write_f64_array(&t.translation_m);
            w.write_f64_array(&t.rotation_xyzw);
        }
        w.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(frame: &str) -> Header {
        Header {
            stamp_sec: 1_700_000_000,
            stamp_nanosec: 5,
            frame_id: frame.to_owned(),
        }
    }

    #[test]
    fn every_message_round_trips() {
        let data = [1u8, 2, 3, 4, 5, 6, 7, 8];
        let cloud = PointCloud2Msg {
            header: header("velo_link"),
            height: 1,
            width: 2,
            fields: vec![PointField {
                name: "x".into(),
                offset: 0,
                datatype: 7,
                count: 1,
            }],
            is_bigendian: false,
            point_step: 4,
            row_step: 8,
            data: &data,
            is_dense: true,
        };
        assert_eq!(PointCloud2Msg::decode(&cloud.encode()).unwrap(), cloud);

        let image = ImageMsg {
            header: header("cam"),
            height: 1,
            width: 2,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 2,
            data: &data[..2],
        };
        assert_eq!(ImageMsg::decode(&image.encode()).unwrap(), image);

        let compressed = CompressedImageMsg {
            header: header("cam"),
            format: "png".into(),
            data: &data,
        };
        assert_eq!(
            CompressedImageMsg::decode(&compressed.encode()).unwrap(),
            compressed
        );

        let info = CameraInfoMsg {
            header: header("cam"),
            height: 375,
            width: 1242,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, -0.2, 0.0, 0.0, 0.01],
            k: [721.5, 0.0, 609.5, 0.0, 721.5, 172.8, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                721.5, 0.0, 609.5, 0.0, 0.0, 721.5, 172.8, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        };
        assert_eq!(CameraInfoMsg::decode(&info.encode()).unwrap(), info);

        let tf = TfMessageMsg {
            transforms: vec![TransformStampedMsg {
                header: header("base_link"),
                child_frame_id: "velo_link".into(),
                translation_m: [1.0, 2.0, 3.0],
                rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
            }],
        };
        assert_eq!(TfMessageMsg::decode(&tf.encode()).unwrap(), tf);
    }

    #[test]
    fn truncation_anywhere_is_an_error_not_a_panic() {
        let info = CameraInfoMsg {
            header: header("cam"),
            height: 2,
            width: 2,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k: [1.0; 9],
            r: [0.0; 9],
            p: [0.0; 12],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        };
        let payload = info.encode();
        for len in 0..payload.len() {
            assert!(CameraInfoMsg::decode(&payload[..len]).is_err(), "len {len}");
        }
    }

    #[test]
    fn schema_names_are_recognised_in_both_spellings() {
        assert_eq!(
            MessageKind::from_schema_name("sensor_msgs/msg/PointCloud2"),
            Some(MessageKind::PointCloud2)
        );
        assert_eq!(
            MessageKind::from_schema_name("tf2_msgs/TFMessage"),
            Some(MessageKind::TfMessage)
        );
        assert_eq!(MessageKind::from_schema_name("std_msgs/msg/String"), None);
    }
}
