//! `sensor_msgs/PointCloud2` → [`PointCloud`]: any field order, offsets, numeric types and byte
//! order; organised or not; non-finite points dropped.

use super::PointCloud;
use super::error::ScanError;
use super::limits::ScanLimits;
use super::messages::{PointCloud2Msg, PointField};

/// `sensor_msgs/PointField` datatypes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FieldType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl FieldType {
    fn from_ros(datatype: u8) -> Option<Self> {
        Some(match datatype {
            1 => Self::I8,
            2 => Self::U8,
            3 => Self::I16,
            4 => Self::U16,
            5 => Self::I32,
            6 => Self::U32,
            7 => Self::F32,
            8 => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }
}

/// Reads one numeric field out of a point's bytes.
#[derive(Debug, Clone, Copy)]
struct FieldReader {
    offset: usize,
    kind: FieldType,
    is_big_endian: bool,
}

impl FieldReader {
    #[inline]
    fn read(&self, point: &[u8]) -> f64 {
        let b = &point[self.offset..self.offset + self.kind.size()];
        macro_rules! num {
            ($ty:ty, $n:literal) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(b);
                if self.is_big_endian {
                    <$ty>::from_be_bytes(a)
                } else {
                    <$ty>::from_le_bytes(a)
                }
            }};
        }
        match self.kind {
            FieldType::I8 => f64::from(b[0] as i8),
            FieldType::U8 => f64::from(b[0]),
            FieldType::I16 => f64::from(num!(i16, 2)),
            FieldType::U16 => f64::from(num!(u16, 2)),
            FieldType::I32 => f64::from(num!(i32, 4)),
            FieldType::U32 => f64::from(num!(u32, 4)),
            FieldType::F32 => f64::from(num!(f32, 4)),
            FieldType::F64 => num!(f64, 8),
        }
    }
}

fn field_reader(
    msg: &PointCloud2Msg<'_>,
    names: &[&str],
) -> Result<Option<(FieldReader, String)>, ScanError> {
    let Some(field) = msg.fields.iter().find(|f| names.contains(&f.name.as_str())) else {
        return Ok(None);
    };
    let kind = FieldType::from_ros(field.datatype).ok_or_else(|| {
        ScanError::UnsupportedPointFieldType {
            field: field.name.clone(),
            datatype: field.datatype,
        }
    })?;
    check_field_fits(field, kind, msg.point_step)?;
    Ok(Some((
        FieldReader {
            offset: field.offset as usize,
            kind,
            is_big_endian: msg.is_bigendian,
        },
        field.name.clone(),
    )))
}

fn check_field_fits(field: &PointField, kind: FieldType, point_step: u32) -> Result<(), ScanError> {
    let end = u64::from(field.offset) + kind.size() as u64;
    if end > u64::from(point_step) {
        return Err(ScanError::PointFieldOutsidePoint {
            field: field.name.clone(),
            offset: field.offset,
            size: kind.size(),
            point_step,
        });
    }
    Ok(())
}

/// Decodes a point cloud message, checking every size against `limits` first.
pub fn decode_point_cloud(
    msg: &PointCloud2Msg<'_>,
    limits: &ScanLimits,
) -> Result<(PointCloud, usize), ScanError> {
    let claimed_points = u64::from(msg.width) * u64::from(msg.height);
    if claimed_points > limits.max_points {
        return Err(ScanError::TooManyPoints {
            points: claimed_points,
            limit: limits.max_points,
        });
    }
    let required = |names: &[&str]| -> Result<FieldReader, ScanError> {
        field_reader(msg, names)?
            .map(|(reader, _)| reader)
            .ok_or_else(|| ScanError::MissingPointField {
                field: names[0].to_owned(),
                present: msg.fields.iter().map(|f| f.name.clone()).collect(),
            })
    };
    let x = required(&["x"])?;
    let y = required(&["y"])?;
    let z = required(&["z"])?;
    // Velodyne, Hesai and most drivers say `intensity`; Ouster's calibrated one and Livox's are
    // `reflectivity`.
    let intensity =
        field_reader(msg, &["intensity", "reflectivity", "reflectance", "i"])?.map(|(r, _)| r);
    let ring = field_reader(msg, &["ring", "laser_id", "channel"])?.map(|(r, _)| r);

    let point_step = msg.point_step as usize;
    let width = msg.width as usize;
    let height = msg.height as usize;
    let row_bytes = width as u64 * point_step as u64;
    let row_step = if msg.height <= 1 && msg.row_step == 0 {
        row_bytes
    } else {
        msg.row_step.into()
    };
    if point_step == 0 && claimed_points > 0 {
        return Err(ScanError::PointCloudLayout {
            message: "point_step is 0; it must be the size of one point in bytes".to_owned(),
        });
    }
    if row_step < row_bytes {
        return Err(ScanError::PointCloudLayout {
            message: format!(
                "row_step {row_step} is smaller than width × point_step = {width} × {point_step} = {row_bytes}"
            ),
        });
    }
    let needed = if height == 0 {
        0
    } else {
        (height as u64 - 1) * row_step + row_bytes
    };
    if (msg.data.len() as u64) < needed {
        return Err(ScanError::PointCloudDataTooShort {
            width: msg.width,
            height: msg.height,
            point_step: msg.point_step,
            expected_bytes: needed,
            actual_bytes: msg.data.len() as u64,
        });
    }

    let capacity = claimed_points as usize;
    let mut positions_m = Vec::with_capacity(capacity);
    let mut intensities = intensity.map(|_| Vec::with_capacity(capacity));
    let mut rings = ring.map(|_| Vec::with_capacity(capacity));
    let mut dropped = 0usize;
    for row in 0..height {
        let row_start = row * row_step as usize;
        let row_data = &msg.data[row_start..row_start + row_bytes as usize];
        for point in row_data.chunks_exact(point_step.max(1)) {
            let p = [x.read(point), y.read(point), z.read(point)];
            let is_valid = p.iter().all(|v| v.is_finite()) && p != [0.0, 0.0, 0.0];
            if !is_valid {
                dropped += 1;
                continue;
            }
            positions_m.push([p[0] as f32, p[1] as f32, p[2] as f32]);
            if let (Some(values), Some(reader)) = (intensities.as_mut(), intensity.as_ref()) {
                values.push(reader.read(point) as f32);
            }
            if let (Some(values), Some(reader)) = (rings.as_mut(), ring.as_ref()) {
                let r = reader.read(point);
                values.push(if r.is_finite() {
                    r.clamp(0.0, f64::from(u16::MAX)) as u16
                } else {
                    0
                });
            }
        }
    }
    Ok((
        PointCloud {
            frame_id: msg.header.frame_id.clone(),
            positions_m,
            intensities,
            rings,
        },
        dropped,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::messages::Header;

    fn field(name: &str, offset: u32, datatype: u8) -> PointField {
        PointField {
            name: name.to_owned(),
            offset,
            datatype,
            count: 1,
        }
    }

    #[test]
    fn reads_any_layout_and_byte_order() {
        // Big endian, f64 positions in reverse order, u8 intensity, u16 ring, padding.
        let mut data = Vec::new();
        let points = [
            ([1.0f64, 2.0, 3.0], 200u8, 7u16),
            ([f64::NAN, 0.0, 1.0], 5, 1),
            ([-4.0, 5.5, -6.0], 9, 3),
        ];
        for (p, i, r) in points {
            data.extend_from_slice(&p[2].to_be_bytes());
            data.extend_from_slice(&p[1].to_be_bytes());
            data.extend_from_slice(&p[0].to_be_bytes());
            data.push(i);
            data.push(0);
            data.extend_from_slice(&r.to_be_bytes());
            data.extend_from_slice(&[0; 4]);
        }
        let msg = PointCloud2Msg {
            header: Header {
                frame_id: "lidar".into(),
                ..Header::default()
            },
            height: 1,
            width: 3,
            fields: vec![
                field("z", 0, 8),
                field("y", 8, 8),
                field("x", 16, 8),
                field("intensity", 24, 2),
                field("ring", 26, 4),
            ],
            is_bigendian: true,
            point_step: 32,
            row_step: 96,
            data: &data,
            is_dense: false,
        };
        let (cloud, dropped) = decode_point_cloud(&msg, &ScanLimits::default()).unwrap();
        assert_eq!(dropped, 1);
        assert_eq!(cloud.positions_m, vec![[1.0, 2.0, 3.0], [-4.0, 5.5, -6.0]]);
        assert_eq!(cloud.intensities, Some(vec![200.0, 9.0]));
        assert_eq!(cloud.rings, Some(vec![7, 3]));
    }

    #[test]
    fn ouster_reflectivity_is_the_intensity() {
        // x, y, z f32, then Ouster's reflectivity u16 (datatype 4).
        let mut data = Vec::new();
        for (x, reflectivity) in [(2.0f32, 310u16), (3.0, 12)] {
            for v in [x, 0.5, -1.0] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&reflectivity.to_le_bytes());
        }
        let msg = PointCloud2Msg {
            header: Header::default(),
            height: 1,
            width: 2,
            fields: vec![
                field("x", 0, 7),
                field("y", 4, 7),
                field("z", 8, 7),
                field("reflectivity", 12, 4),
            ],
            is_bigendian: false,
            point_step: 14,
            row_step: 28,
            data: &data,
            is_dense: true,
        };
        let (cloud, _) = decode_point_cloud(&msg, &ScanLimits::default()).unwrap();
        assert_eq!(cloud.intensities, Some(vec![310.0, 12.0]));
    }

    #[test]
    fn organised_clouds_honour_row_step() {
        // 2 rows × 1 point of 12 bytes, rows padded to 16 bytes.
        let mut data = Vec::new();
        for row in 0..2 {
            for v in [row as f32 + 1.0, 0.5, 0.25] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&[0xAA; 4]);
        }
        let msg = PointCloud2Msg {
            header: Header::default(),
            height: 2,
            width: 1,
            fields: vec![field("x", 0, 7), field("y", 4, 7), field("z", 8, 7)],
            is_bigendian: false,
            point_step: 12,
            row_step: 16,
            data: &data,
            is_dense: true,
        };
        let (cloud, _) = decode_point_cloud(&msg, &ScanLimits::default()).unwrap();
        assert_eq!(cloud.positions_m, vec![[1.0, 0.5, 0.25], [2.0, 0.5, 0.25]]);
        assert!(cloud.intensities.is_none() && cloud.rings.is_none());
    }

    #[test]
    fn short_data_and_bad_layouts_are_typed_errors() {
        let data = [0u8; 20];
        let mut msg = PointCloud2Msg {
            header: Header::default(),
            height: 1,
            width: 2,
            fields: vec![field("x", 0, 7), field("y", 4, 7), field("z", 8, 7)],
            is_bigendian: false,
            point_step: 12,
            row_step: 24,
            data: &data,
            is_dense: true,
        };
        let err = decode_point_cloud(&msg, &ScanLimits::default()).unwrap_err();
        assert!(
            matches!(
                err,
                ScanError::PointCloudDataTooShort {
                    expected_bytes: 24,
                    actual_bytes: 20,
                    ..
                }
            ),
            "{err}"
        );
        msg.fields[2] = field("z", 10, 7);
        let err = decode_point_cloud(&msg, &ScanLimits::default()).unwrap_err();
        assert!(
            matches!(err, ScanError::PointFieldOutsidePoint { .. }),
            "{err}"
        );
        msg.fields.pop();
        let err = decode_point_cloud(&msg, &ScanLimits::default()).unwrap_err();
        assert!(matches!(err, ScanError::MissingPointField { .. }), "{err}");
        msg.width = u32::MAX;
        msg.height = u32::MAX;
        let err = decode_point_cloud(&msg, &ScanLimits::default()).unwrap_err();
        assert!(matches!(err, ScanError::TooManyPoints { .. }), "{err}");
    }
}
