//! `sensor_msgs/Image` and `CompressedImage` → [`RgbImage`], with size caps checked first.

use std::io::Cursor;

use super::RgbImage;
use super::error::ScanError;
use super::limits::ScanLimits;
use super::messages::{CompressedImageMsg, ImageMsg};

fn check_size(width: u32, height: u32, limits: &ScanLimits) -> Result<(), ScanError> {
    let pixels = u64::from(width) * u64::from(height);
    if width == 0 || height == 0 {
        return Err(ScanError::ImageEmpty { width, height });
    }
    if pixels > limits.max_image_pixels
        || width > limits.max_image_side
        || height > limits.max_image_side
    {
        return Err(ScanError::ImageTooLarge {
            width,
            height,
            max_pixels: limits.max_image_pixels,
            max_side: limits.max_image_side,
        });
    }
    Ok(())
}

/// Decodes a raw image (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, `mono16`).
///
/// `mono16` is scaled so that its brightest pixel becomes 255: 16-bit cameras rarely use the
/// full range, and the image is for people and for edge matching, not radiometry.
pub fn decode_raw_image(msg: &ImageMsg<'_>, limits: &ScanLimits) -> Result<RgbImage, ScanError> {
    check_size(msg.width, msg.height, limits)?;
    let (channels, bytes_per_channel) = match msg.encoding.to_ascii_lowercase().as_str() {
        "rgb8" | "bgr8" | "8uc3" => (3, 1),
        "rgba8" | "bgra8" | "8uc4" => (4, 1),
        "mono8" | "8uc1" => (1, 1),
        "mono16" | "16uc1" => (1, 2),
        _ => {
            return Err(ScanError::UnsupportedImageEncoding {
                encoding: msg.encoding.clone(),
            });
        }
    };
    let width = msg.width as usize;
    let height = msg.height as usize;
    let row_bytes = width * channels * bytes_per_channel;
    let step = if msg.step == 0 {
        row_bytes
    } else {
        msg.step as usize
    };
    if step < row_bytes {
        return Err(ScanError::ImageLayout {
            message: format!(
                "step {step} is smaller than width × bytes per pixel = {width} × {} = {row_bytes}",
                channels * bytes_per_channel
            ),
        });
    }
    let needed = (height - 1) * step + row_bytes;
    if msg.data.len() < needed {
        return Err(ScanError::ImageDataTooShort {
            width: msg.width,
            height: msg.height,
            encoding: msg.encoding.clone(),
            expected_bytes: needed as u64,
            actual_bytes: msg.data.len() as u64,
        });
    }
    let is_bgr = matches!(
        msg.encoding.to_ascii_lowercase().as_str(),
        "bgr8" | "bgra8" | "8uc3" | "8uc4"
    );
    let mut pixels = Vec::with_capacity(width * height * 3);
    let rows = (0..height).map(|y| &msg.data[y * step..y * step + row_bytes]);
    match (channels, bytes_per_channel) {
        (1, 2) => {
            let read = |b: &[u8]| {
                if msg.is_bigendian != 0 {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                }
            };
            let max = rows
                .clone()
                .flat_map(|row| row.chunks_exact(2).map(read))
                .max()
                .unwrap_or(0)
                .max(1);
            for row in rows {
                for px in row.chunks_exact(2) {
                    let v = (u32::from(read(px)) * 255 / u32::from(max)) as u8;
                    pixels.extend_from_slice(&[v, v, v]);
                }
            }
        }
        (1, 1) => {
            for row in rows {
                for &v in row {
                    pixels.extend_from_slice(&[v, v, v]);
                }
            }
        }
        _ => {
            for row in rows {
                for px in row.chunks_exact(channels) {
                    if is_bgr {
                        pixels.extend_from_slice(&[px[2], px[1], px[0]]);
                    } else {
                        pixels.extend_from_slice(&px[..3]);
                    }
                }
            }
        }
    }
    Ok(RgbImage {
        width: msg.width,
        height: msg.height,
        pixels,
    })
}

/// Decodes a PNG or JPEG image. The format is taken from the file's own signature, since
/// `format` strings vary between drivers (`jpeg`, `png`, `bgr8; jpeg compressed bgr8`).
pub fn decode_compressed_image(
    msg: &CompressedImageMsg<'_>,
    limits: &ScanLimits,
) -> Result<RgbImage, ScanError> {
    let format = image::guess_format(msg.data)
        .ok()
        .filter(|f| matches!(f, image::ImageFormat::Png | image::ImageFormat::Jpeg))
        .ok_or_else(|| ScanError::UnsupportedImageEncoding {
            encoding: format!("{} (not a PNG or JPEG file)", msg.format),
        })?;
    let decode_error = |e: image::ImageError| ScanError::ImageDecode {
        format: format!("{format:?}").to_lowercase(),
        message: e.to_string(),
    };
    let (width, height) = image::ImageReader::with_format(Cursor::new(msg.data), format)
        .into_dimensions()
        .map_err(decode_error)?;
    check_size(width, height, limits)?;
    let mut reader = image::ImageReader::with_format(Cursor::new(msg.data), format);
    let mut image_limits = image::Limits::default();
    image_limits.max_image_width = Some(limits.max_image_side);
    image_limits.max_image_height = Some(limits.max_image_side);
    // The decoded RGBA16 worst case plus the decoder's own buffers.
    image_limits.max_alloc = Some(limits.max_image_pixels.saturating_mul(8));
    reader.limits(image_limits);
    let decoded = reader.decode().map_err(decode_error)?.into_rgb8();
    Ok(RgbImage {
        width,
        height,
        pixels: decoded.into_raw(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::messages::Header;

    fn raw<'a>(encoding: &str, width: u32, height: u32, step: u32, data: &'a [u8]) -> ImageMsg<'a> {
        ImageMsg {
            header: Header::default(),
            height,
            width,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        }
    }

    #[test]
    fn raw_encodings_become_rgb() {
        let limits = ScanLimits::default();
        let bgr = decode_raw_image(&raw("bgr8", 2, 1, 6, &[1, 2, 3, 4, 5, 6]), &limits).unwrap();
        assert_eq!(bgr.pixels, vec![3, 2, 1, 6, 5, 4]);
        let rgba = decode_raw_image(
            &raw("rgba8", 1, 2, 5, &[1, 2, 3, 9, 0, 4, 5, 6, 9]),
            &limits,
        )
        .unwrap();
        assert_eq!(rgba.pixels, vec![1, 2, 3, 4, 5, 6]);
        let mono16 = decode_raw_image(&raw("mono16", 2, 1, 4, &[0, 0, 0, 2]), &limits).unwrap();
        assert_eq!(mono16.pixels, vec![0, 0, 0, 255, 255, 255]);
    }

    #[test]
    fn bad_raw_images_are_typed_errors() {
        let limits = ScanLimits::default();
        let err = decode_raw_image(&raw("bgr8", 2, 2, 6, &[0; 11]), &limits).unwrap_err();
        assert!(
            matches!(
                err,
                ScanError::ImageDataTooShort {
                    expected_bytes: 12,
                    ..
                }
            ),
            "{err}"
        );
        let err = decode_raw_image(&raw("yuv422", 2, 2, 4, &[0; 16]), &limits).unwrap_err();
        assert!(
            matches!(err, ScanError::UnsupportedImageEncoding { .. }),
            "{err}"
        );
        let err =
            decode_raw_image(&raw("mono8", 100_000, 100_000, 100_000, &[]), &limits).unwrap_err();
        assert!(matches!(err, ScanError::ImageTooLarge { .. }), "{err}");
    }

    #[test]
    fn png_decodes_and_garbage_does_not() {
        let mut png_bytes = Vec::new();
        let img =
            image::RgbImage::from_fn(3, 2, |x, y| image::Rgb([x as u8 * 10, y as u8 * 20, 7]));
        img.write_to(&mut Cursor::new(&mut png_bytes), image::ImageFormat::Png)
            .unwrap();
        let msg = CompressedImageMsg {
            header: Header::default(),
            format: "png".into(),
            data: &png_bytes,
        };
        let decoded = decode_compressed_image(&msg, &ScanLimits::default()).unwrap();
        assert_eq!((decoded.width, decoded.height), (3, 2));
        assert_eq!(decoded.get(2, 1), Some([20, 20, 7]));
        let truncated = CompressedImageMsg {
            data: &png_bytes[..png_bytes.len() / 2],
            ..msg.clone()
        };
        assert!(matches!(
            decode_compressed_image(&truncated, &ScanLimits::default()),
            Err(ScanError::ImageDecode { .. })
        ));
        let garbage = CompressedImageMsg {
            data: b"not an image at all",
            ..msg
        };
        assert!(matches!(
            decode_compressed_image(&garbage, &ScanLimits::default()),
            Err(ScanError::UnsupportedImageEncoding { .. })
        ));
    }
}
