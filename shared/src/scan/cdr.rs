//! OMG CDR (XCDR1, plain), the serialisation ROS 2 uses for message payloads.
//!
//! A payload starts with a 4-byte encapsulation header (`00 01` little endian, `00 00` big
//! endian, then two option bytes); primitives are aligned to their own size, counted from the end
//! of that header. Every read is bounds-checked and every sequence length is checked against the
//! bytes that are left before anything is allocated, so a hostile length cannot allocate.

/// Why a CDR payload could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The payload is shorter than the 4-byte encapsulation header.
    #[error("the payload has {len} bytes, fewer than the 4-byte CDR encapsulation header")]
    MissingHeader { len: usize },
    /// The encapsulation is not plain CDR (for example PL_CDR or XCDR2).
    #[error(
        "unsupported CDR encapsulation {kind:#06x}; ROS 2 messages use plain CDR \
         (0x0000 big endian or 0x0001 little endian)"
    )]
    UnsupportedEncapsulation { kind: u16 },
    /// A field runs past the end of the payload.
    #[error(
        "reading {field} needs {needed} bytes at offset {offset}, but the payload ends at {len}"
    )]
    UnexpectedEnd {
        field: &'static str,
        offset: usize,
        needed: usize,
        len: usize,
    },
    /// A string is not UTF-8 or lacks its terminating NUL.
    #[error("the string {field} at offset {offset} is not NUL-terminated UTF-8")]
    BadString { field: &'static str, offset: usize },
    /// A sequence claims more elements than the payload could hold.
    #[error(
        "the sequence {field} claims {count} elements of {element_bytes} bytes at offset {offset}, \
         but only {remaining} bytes are left"
    )]
    SequenceTooLong {
        field: &'static str,
        offset: usize,
        count: u64,
        element_bytes: usize,
        remaining: usize,
    },
}

/// Byte order of a CDR payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// Little endian (`CDR_LE`, what every common ROS 2 middleware writes).
    Little,
    /// Big endian (`CDR_BE`).
    Big,
}

/// Reads primitives from a CDR payload.
#[derive(Debug)]
pub struct CdrReader<'a> {
    /// The bytes after the encapsulation header; alignment counts from here.
    body: &'a [u8],
    position: usize,
    order: ByteOrder,
}

macro_rules! read_primitive {
    ($name:ident, $ty:ty) => {
        #[doc = concat!("Reads an aligned `", stringify!($ty), "`.")]
        pub fn $name(&mut self, field: &'static str) -> Result<$ty, CdrError> {
            const SIZE: usize = std::mem::size_of::<$ty>();
            self.align(SIZE);
            let bytes = self.take(field, SIZE)?;
            let mut array = [0u8; SIZE];
            array.copy_from_slice(bytes);
            Ok(match self.order {
                ByteOrder::Little => <$ty>::from_le_bytes(array),
                ByteOrder::Big => <$ty>::from_be_bytes(array),
            })
        }
    };
}

impl<'a> CdrReader<'a> {
    /// Starts reading a payload, checking its encapsulation header.
    pub fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        if payload.len() < 4 {
            return Err(CdrError::MissingHeader { len: payload.len() });
        }
        let kind = u16::from_be_bytes([payload[0], payload[1]]);
        let order = match kind {
            0x0000 => ByteOrder::Big,
            0x0001 => ByteOrder::Little,
            _ => return Err(CdrError::UnsupportedEncapsulation { kind }),
        };
        Ok(Self {
            body: &payload[4..],
            position: 0,
            order,
        })
    }

    /// The payload's byte order.
    pub fn byte_order(&self) -> ByteOrder {
        self.order
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.body.len().saturating_sub(self.position)
    }

    fn align(&mut self, size: usize) {
        let misalignment = self.position % size;
        if misalignment != 0 {
            self.position += size - misalignment;
        }
    }

    fn take(&mut self, field: &'static str, needed: usize) -> Result<&'a [u8], CdrError> {
        let end = self
            .position
            .checked_add(needed)
            .filter(|&end| end <= self.body.len());
        match end {
            Some(end) => {
                let bytes = &self.body[self.position..end];
                self.position = end;
                Ok(bytes)
            }
            None => Err(CdrError::UnexpectedEnd {
                field,
                offset: self.position + 4,
                needed,
                len: self.body.len() + 4,
            }),
        }
    }

    read_primitive!(read_u16, u16);
    read_primitive!(read_u32, u32);
    read_primitive!(read_i32, i32);
    read_primitive!(read_u64, u64);
    read_primitive!(read_f64, f64);

    /// Reads one byte.
    pub fn read_u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(field, 1)?[0])
    }

    /// Reads a boolean (one byte, non-zero is true).
    pub fn read_bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        Ok(self.read_u8(field)? != 0)
    }

    /// Reads a sequence length and checks that `count * element_bytes` bytes are left.
    pub fn read_sequence_len(
        &mut self,
        field: &'static str,
        element_bytes: usize,
    ) -> Result<usize, CdrError> {
        let count = self.read_u32(field)?;
        let offset = self.position + 4;
        let remaining = self.remaining();
        let fits = u64::from(count).saturating_mul(element_bytes.max(1) as u64) <= remaining as u64;
        if !fits {
            return Err(CdrError::SequenceTooLong {
                field,
                offset,
                count: count.into(),
                element_bytes,
                remaining,
            });
        }
        Ok(count as usize)
    }

    /// Reads a string (length including the NUL, then the bytes).
    pub fn read_string(&mut self, field: &'static str) -> Result<&'a str, CdrError> {
        let len = self.read_sequence_len(field, 1)?;
        let offset = self.position + 4;
        let bytes = self.take(field, len)?;
        match bytes.split_last() {
            Some((0, text)) => {
                std::str::from_utf8(text).map_err(|_| CdrError::BadString { field, offset })
            }
            // Some writers omit the NUL of an empty string.
            None => Ok(""),
            Some(_) => Err(CdrError::BadString { field, offset }),
        }
    }

    /// Reads a `uint8[]` sequence without copying it.
    pub fn read_byte_sequence(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let len = self.read_sequence_len(field, 1)?;
        self.take(field, len)
    }

    /// Reads a `float64[]` sequence.
    pub fn read_f64_sequence(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let len = self.read_sequence_len(field, 8)?;
        (0..len).map(|_| self.read_f64(field)).collect()
    }

    /// Reads a fixed-size `float64[N]` array.
    pub fn read_f64_array<const N: usize>(
        &mut self,
        field: &'static str,
    ) -> Result<[f64; N], CdrError> {
        let mut values = [0.0; N];
        for v in &mut values {
            *v = self.read_f64(field)?;
        }
        Ok(values)
    }
}

/// Writes a CDR payload (little endian), the inverse of [`CdrReader`].
#[derive(Debug)]
pub struct CdrWriter {
    buffer: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

macro_rules! write_primitive {
    ($name:ident, $ty:ty) => {
        #[doc = concat!("Writes an aligned `", stringify!($ty), "`.")]
        pub fn $name(&mut self, value: $ty) {
            self.align(std::mem::size_of::<$ty>());
            self.buffer.extend_from_slice(&value.to_le_bytes());
        }
    };
}

impl CdrWriter {
    /// Starts a little-endian payload with its encapsulation header.
    pub fn new() -> Self {
        Self {
            buffer: vec![0x00, 0x01, 0x00, 0x00],
        }
    }

    fn align(&mut self, size: usize) {
        let body_len = self.buffer.len() - 4;
        let misalignment = body_len % size;
        if misalignment != 0 {
            self.buffer
                .resize(self.buffer.len() + size - misalignment, 0);
        }
    }

    write_primitive!(write_u16, u16);
    write_primitive!(write_u32, u32);
    write_primitive!(write_i32, i32);
    write_primitive!(write_f64, f64);

    /// Writes one byte.
    pub fn write_u8(&mut self, value: u8) {
        self.buffer.push(value);
    }

    /// Writes a boolean.
    pub fn write_bool(&mut self, value: bool) {
        self.buffer.push(u8::from(value));
    }

    /// Writes a sequence length.
    pub fn write_len(&mut self, len: usize) {
        self.write_u32(u32::try_from(len).unwrap_or(u32::MAX));
    }

    /// Writes a string with its terminating NUL.
    pub fn write_string(&mut self, value: &str) {
        self.write_len(value.len() + 1);
        self.buffer.extend_from_slice(value.as_bytes());
        self.buffer.push(0);
    }

    /// Writes a `uint8[]` sequence.
    pub fn write_bytes(&mut self, value: &[u8]) {
        self.write_len(value.len());
        self.buffer.extend_from_slice(value);
    }

    /// Writes a `float64[]` sequence.
    pub fn write_f64_sequence(&mut self, values: &[f64]) {
        self.write_len(values.len());
        for &v in values {
            self.write_f64(v);
        }
    }

    /// Writes a fixed-size `float64[N]` array.
    pub fn write_f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.write_f64(v);
        }
    }

    /// The finished payload.
    pub fn finish(self) -> Vec<u8> {
        self.buffer
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_with_alignment() {
        let mut w = CdrWriter::new();
        w.write_u8(7);
        w.write_f64(1.5);
        w.write_string("velo_link");
        w.write_u32(42);
        w.write_bytes(&[1, 2, 3]);
        w.write_f64_sequence(&[0.25, -2.0]);
        let payload = w.finish();
        // u8 at 0, f64 aligned to 8, so the body is 8 + 8 bytes before the string.
        assert_eq!(&payload[4 + 8..4 + 16], &1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&payload).unwrap();
        assert_eq!(r.read_u8("a").unwrap(), 7);
        assert_eq!(r.read_f64("b").unwrap(), 1.5);
        assert_eq!(r.read_string("c").unwrap(), "velo_link");
        assert_eq!(r.read_u32("d").unwrap(), 42);
        assert_eq!(r.read_byte_sequence("e").unwrap(), &[1, 2, 3]);
        assert_eq!(r.read_f64_sequence("f").unwrap(), vec![0.25, -2.0]);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn big_endian_payloads_read() {
        let mut payload = vec![0x00, 0x00, 0x00, 0x00];
        payload.extend_from_slice(&0x0102_0304u32.to_be_bytes());
        let mut r = CdrReader::new(&payload).unwrap();
        assert_eq!(r.byte_order(), ByteOrder::Big);
        assert_eq!(r.read_u32("x").unwrap(), 0x0102_0304);
    }

    #[test]
    fn hostile_lengths_are_rejected_before_allocating() {
        let mut w = CdrWriter::new();
        w.write_u32(u32::MAX);
        let payload = w.finish();
        let mut r = CdrReader::new(&payload).unwrap();
        let err = r.read_f64_sequence("d").unwrap_err();
        assert!(
            matches!(
                err,
                CdrError::SequenceTooLong {
                    count: 4_294_967_295,
                    ..
                }
            ),
            "{err}"
        );
        let mut r = CdrReader::new(&payload[..6]).unwrap();
        assert!(matches!(
            r.read_u32("x"),
            Err(CdrError::UnexpectedEnd { .. })
        ));
        assert!(matches!(
            CdrReader::new(&[0, 1]),
            Err(CdrError::MissingHeader { len: 2 })
        ));
        assert!(matches!(
            CdrReader::new(&[0, 3, 0, 0]),
            Err(CdrError::UnsupportedEncapsulation { kind: 3 })
        ));
    }
}
