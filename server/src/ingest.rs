//! MCAP container → [`Scan`]: reads the records with the `mcap` crate and hands every message to
//! the sans-IO [`ScanAssembler`] in `shared`. Sizes a file claims are checked before anything is
//! allocated for them. Chunks are decompressed and walked here, every record length checked
//! against what the chunk holds: mcap 0.26's `ChunkReader` adds a record's claimed length to the
//! 9 bytes of its opcode and length unchecked, and a crafted length near `u64::MAX` panics it
//! (`sans_io/linear_reader.rs`, "range start index 9 out of range for slice of length 8").

use std::collections::BTreeMap;

use std::io::Read;

use mcap::records::{ChunkHeader, Record};
use xrcal_shared::protocol::ErrorCode;
use xrcal_shared::scan::{Scan, ScanAssembler, ScanError, ScanLimits};

/// The MCAP magic bytes at both ends of a file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Why an uploaded file is not a usable scan.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    /// Above the size cap.
    #[error("the file has {size_bytes} bytes; at most {limit_bytes} are accepted")]
    FileTooLarge { size_bytes: u64, limit_bytes: u64 },
    /// Not an MCAP file at all.
    #[error(
        "not an MCAP file: it does not start with the MCAP magic bytes; upload the .mcap file a ROS 2 recorder writes"
    )]
    NotMcap,
    /// The file ends before its footer: an upload cut short.
    #[error(
        "the MCAP file is truncated ({size_bytes} bytes, no end magic); upload the whole file again"
    )]
    Truncated { size_bytes: u64 },
    /// A chunk claims to decompress to more than the cap.
    #[error(
        "an MCAP chunk claims {claimed_bytes} bytes when decompressed; at most {limit_bytes} are accepted \
         (the file is damaged or not a single scan)"
    )]
    ChunkTooLarge {
        claimed_bytes: u64,
        limit_bytes: u64,
    },
    /// The container is damaged.
    #[error("the MCAP container is damaged: {message}")]
    Container { message: String },
    /// A message references a channel or schema that was never defined.
    #[error(
        "MCAP message on channel {channel_id} has no channel record before it; the file is damaged"
    )]
    UnknownChannel { channel_id: u16 },
    /// The container is fine but its content is not a usable scan.
    #[error(transparent)]
    Scan(#[from] ScanError),
}

impl IngestError {
    /// The stable code of the API error.
    pub fn code(&self) -> ErrorCode {
        match self {
            Self::FileTooLarge { .. } => ErrorCode::ScanTooLarge,
            Self::NotMcap => ErrorCode::NotMcap,
            Self::Truncated { .. } => ErrorCode::ScanTruncated,
            Self::ChunkTooLarge { .. } => ErrorCode::ChunkTooLarge,
            Self::Container { .. } | Self::UnknownChannel { .. } => ErrorCode::ScanDamaged,
            Self::Scan(e) => match e {
                ScanError::NoPointCloud { .. } | ScanError::EmptyPointCloud { .. } => {
                    ErrorCode::NoPointCloud
                }
                ScanError::NoCameraInfo { .. } => ErrorCode::NoCameraInfo,
                ScanError::NoCamera { .. } | ScanError::NoImage { .. } => ErrorCode::NoCamera,
                ScanError::NoTransformPath { .. } | ScanError::BadTransform { .. } => {
                    ErrorCode::NoTransform
                }
                _ => ErrorCode::ScanInvalid,
            },
        }
    }
}

#[allow(clippy::needless_pass_by_value)] // used as a `map_err` function
fn container_error(e: mcap::McapError) -> IngestError {
    IngestError::Container {
        message: e.to_string(),
    }
}

#[derive(Debug)]
struct ChannelInfo {
    topic: String,
    schema_id: u16,
    message_encoding: String,
}

#[derive(Default)]
struct Records {
    schemas: BTreeMap<u16, String>,
    channels: BTreeMap<u16, ChannelInfo>,
}

impl Records {
    fn handle(
        &mut self,
        record: Record<'_>,
        assembler: &mut ScanAssembler,
    ) -> Result<(), IngestError> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(channel) => {
                self.channels.insert(
                    channel.id,
                    ChannelInfo {
                        topic: channel.topic,
                        schema_id: channel.schema_id,
                        message_encoding: channel.message_encoding,
                    },
                );
            }
            Record::Message { header, data } => {
                let channel =
                    self.channels
                        .get(&header.channel_id)
                        .ok_or(IngestError::UnknownChannel {
                            channel_id: header.channel_id,
                        })?;
                let schema = self
                    .schemas
                    .get(&channel.schema_id)
                    .map_or("", String::as_str);
                if assembler.wants(schema) {
                    assembler.add_message(
                        schema,
                        &channel.message_encoding,
                        &channel.topic,
                        data,
                    )?;
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// Decodes an MCAP scan held in memory.
pub fn decode_mcap(bytes: &[u8], limits: &ScanLimits) -> Result<Scan, IngestError> {
    let size_bytes = bytes.len() as u64;
    if size_bytes > limits.max_file_bytes {
        return Err(IngestError::FileTooLarge {
            size_bytes,
            limit_bytes: limits.max_file_bytes,
        });
    }
    if !bytes.starts_with(MCAP_MAGIC) {
        return Err(IngestError::NotMcap);
    }
    if !bytes.ends_with(MCAP_MAGIC) || bytes.len() < 2 * MCAP_MAGIC.len() {
        return Err(IngestError::Truncated { size_bytes });
    }
    let mut assembler = ScanAssembler::new(*limits);
    let mut records = Records::default();
    for record in mcap::read::LinearReader::new(bytes).map_err(container_error)? {
        match record.map_err(container_error)? {
            Record::Chunk { header, data } => {
                if header.uncompressed_size > limits.max_chunk_decompressed_bytes {
                    return Err(IngestError::ChunkTooLarge {
                        claimed_bytes: header.uncompressed_size,
                        limit_bytes: limits.max_chunk_decompressed_bytes,
                    });
                }
                for_each_chunk_record(&header, &data, |record| {
                    records.handle(record, &mut assembler)
                })?;
            }
            other => records.handle(other, &mut assembler)?,
        }
    }
    Ok(assembler.finish()?)
}

/// Hands each record of a chunk to `handle`, in order, after decompressing the chunk (its claimed
/// size is already capped) and checking its CRC; a record longer than what is left of the chunk
/// is a damaged file.
fn for_each_chunk_record(
    header: &ChunkHeader,
    data: &[u8],
    mut handle: impl FnMut(Record<'_>) -> Result<(), IngestError>,
) -> Result<(), IngestError> {
    let damaged = |message: String| IngestError::Container { message };
    let expected = usize::try_from(header.uncompressed_size)
        .map_err(|_| damaged(format!("a chunk claims {} bytes", header.uncompressed_size)))?;
    let decompressed;
    let content: &[u8] = match header.compression.as_str() {
        "" => data,
        "zstd" => {
            decompressed = zstd::bulk::decompress(data, expected)
                .map_err(|e| damaged(format!("a zstd chunk does not decompress: {e}")))?;
            &decompressed
        }
        "lz4" => {
            let mut out = Vec::with_capacity(expected);
            lz4::Decoder::new(data)
                .and_then(|d| d.take(header.uncompressed_size + 1).read_to_end(&mut out))
                .map_err(|e| damaged(format!("an lz4 chunk does not decompress: {e}")))?;
            decompressed = out;
            &decompressed
        }
        other => return Err(damaged(format!("unsupported chunk compression {other:?}"))),
    };
    if content.len() != expected {
        return Err(damaged(format!(
            "a chunk claims {expected} bytes when decompressed but holds {}",
            content.len()
        )));
    }
    // A CRC of 0 means none was written (the MCAP specification).
    let crc = crc32fast::hash(content);
    if header.uncompressed_crc != 0 && crc != header.uncompressed_crc {
        return Err(damaged(format!(
            "a chunk's CRC is {crc:#010x}, its header says {:#010x}",
            header.uncompressed_crc
        )));
    }
    let mut rest = content;
    while let Some((&opcode, after)) = rest.split_first() {
        let Some((length, after)) = after.split_first_chunk::<8>() else {
            return Err(damaged(format!(
                "a chunk ends inside a record header ({} bytes left)",
                rest.len()
            )));
        };
        let claimed = u64::from_le_bytes(*length);
        let Some(body) = usize::try_from(claimed).ok().and_then(|n| after.get(..n)) else {
            return Err(damaged(format!(
                "a record (opcode {opcode:#04x}) inside a chunk claims {claimed} bytes, but only \
                 {} are left in the chunk",
                after.len()
            )));
        };
        handle(mcap::parse_record(opcode, body).map_err(container_error)?)?;
        rest = &after[body.len()..];
    }
    Ok(())
}
