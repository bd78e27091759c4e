//! MCAP container → [`Scan`]: reads the records with the `mcap` crate and hands every message to
//! the sans-IO [`ScanAssembler`] in `shared`. Sizes a file claims are checked before anything is
//! allocated for them. Chunks are decompressed and walked here, every record length checked
//! against what the chunk holds: mcap 0.26's `ChunkReader` adds a record's claimed length to the
//! 9 bytes of its opcode and length unchecked, and a crafted length near `u64::MAX` panics it
//! (`sans_io/linear_reader.rs`, "range start index 9 out of range for slice of length 8").

use std::collections::{BTreeMap, BTreeSet};

use std::io::Read;

use mcap::records::{ChunkHeader, Record};
use xrcal_shared::protocol::ErrorCode;
use xrcal_shared::scan::{PreparedScan, Scan, ScanAssembler, ScanError, ScanLimits};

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
    /// Another recorder's file: what it is and the command that converts it.
    #[error("this is {what}, not MCAP: {convert}, and upload the .mcap")]
    OtherRecording {
        what: &'static str,
        convert: &'static str,
    },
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
    /// The chunks to decompress claim more than the cap together.
    #[error(
        "the MCAP chunks the scan needs claim {claimed_bytes} bytes together when decompressed; at \
         most {limit_bytes} are accepted (the file is damaged or not a single scan)"
    )]
    DecompressedTooLarge {
        claimed_bytes: u64,
        limit_bytes: u64,
    },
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
            Self::NotMcap | Self::OtherRecording { .. } => ErrorCode::NotMcap,
            Self::Truncated { .. } => ErrorCode::ScanTruncated,
            Self::ChunkTooLarge { .. } | Self::DecompressedTooLarge { .. } => {
                ErrorCode::ChunkTooLarge
            }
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

#[derive(Debug, Default)]
struct Records {
    schemas: BTreeMap<u16, String>,
    channels: BTreeMap<u16, ChannelInfo>,
}

impl Records {
    /// Keeps a schema or channel definition; other records are no definitions.
    fn define(&mut self, record: Record<'_>) {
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
            _ => {}
        }
    }

    fn handle(
        &mut self,
        record: Record<'_>,
        assembler: &mut ScanAssembler,
    ) -> Result<(), IngestError> {
        match record {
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
                if ScanAssembler::uses_schema(schema) {
                    assembler.add_message(
                        schema,
                        &channel.message_encoding,
                        &channel.topic,
                        data,
                    )?;
                }
            }
            other => self.define(other),
        }
        Ok(())
    }
}

/// What a walk over a file's top-level records shows, with nothing decompressed: the schemas
/// and channels defined outside chunks (the summary repeats every one), and per chunk whether it
/// holds only messages the scan does not use, so it is skipped undecompressed.
#[derive(Debug)]
pub struct McapPlan {
    defined: Records,
    skip_chunk: Vec<bool>,
    /// The largest chunk that will be decompressed, in bytes once decompressed.
    pub largest_chunk_bytes: u64,
    /// All chunks that will be decompressed, in bytes once decompressed.
    pub total_chunk_bytes: u64,
}

/// A ROS 1 bag or a rosbag2 SQLite file, told by its first bytes.
fn other_recording(bytes: &[u8]) -> Option<IngestError> {
    if bytes.starts_with(b"#ROSBAG V2.0") {
        return Some(IngestError::OtherRecording {
            what: "a ROS 1 bag",
            convert: "convert it with the mcap CLI (`mcap convert scan.bag scan.mcap`)",
        });
    }
    if bytes.starts_with(b"SQLite format 3\0") {
        return Some(IngestError::OtherRecording {
            what: "a rosbag2 SQLite file (.db3)",
            convert: "convert it with the mcap CLI (`mcap convert scan.db3 scan.mcap \
                      --ament-prefix-path $AMENT_PREFIX_PATH`), or record with \
                      `ros2 bag record -s mcap`",
        });
    }
    None
}

/// Checks the file's framing and sizes and plans its decoding ([`McapPlan`]). A chunk is skipped
/// only when its message indexes name channels that are all defined outside chunks and all on
/// schemas the scan does not use; a chunk without indexes is always read.
pub fn plan_mcap(bytes: &[u8], limits: &ScanLimits) -> Result<McapPlan, IngestError> {
    let size_bytes = bytes.len() as u64;
    if size_bytes > limits.max_file_bytes {
        return Err(IngestError::FileTooLarge {
            size_bytes,
            limit_bytes: limits.max_file_bytes,
        });
    }
    if !bytes.starts_with(MCAP_MAGIC) {
        return Err(other_recording(bytes).unwrap_or(IngestError::NotMcap));
    }
    if !bytes.ends_with(MCAP_MAGIC) || bytes.len() < 2 * MCAP_MAGIC.len() {
        return Err(IngestError::Truncated { size_bytes });
    }
    let mut defined = Records::default();
    // Per chunk: its decompressed size and the channels its message indexes name.
    let mut chunks: Vec<(u64, BTreeSet<u16>)> = Vec::new();
    let mut indexes_follow = false;
    for_each_record(top_level(bytes), "the file", |record| {
        match record {
            Record::Chunk { header, .. } => {
                if header.uncompressed_size > limits.max_chunk_decompressed_bytes {
                    return Err(IngestError::ChunkTooLarge {
                        claimed_bytes: header.uncompressed_size,
                        limit_bytes: limits.max_chunk_decompressed_bytes,
                    });
                }
                chunks.push((header.uncompressed_size, BTreeSet::new()));
                indexes_follow = true;
            }
            Record::MessageIndex(index) => {
                if let Some((_, channels)) = chunks.last_mut().filter(|_| indexes_follow) {
                    channels.insert(index.channel_id);
                }
            }
            other => {
                indexes_follow = false;
                defined.define(other);
            }
        }
        Ok(())
    })?;
    let unused = |channel_id: &u16| {
        defined.channels.get(channel_id).is_some_and(|channel| {
            let schema = defined
                .schemas
                .get(&channel.schema_id)
                .map_or("", String::as_str);
            !ScanAssembler::uses_schema(schema)
        })
    };
    let skip_chunk: Vec<bool> = chunks
        .iter()
        .map(|(_, channels)| !channels.is_empty() && channels.iter().all(unused))
        .collect();
    let read = chunks
        .iter()
        .zip(&skip_chunk)
        .filter(|(_, skip)| !**skip)
        .map(|((bytes, _), _)| *bytes);
    let largest_chunk_bytes = read.clone().max().unwrap_or(0);
    let total_chunk_bytes = read.fold(0u64, u64::saturating_add);
    if total_chunk_bytes > limits.max_total_decompressed_bytes {
        return Err(IngestError::DecompressedTooLarge {
            claimed_bytes: total_chunk_bytes,
            limit_bytes: limits.max_total_decompressed_bytes,
        });
    }
    Ok(McapPlan {
        defined,
        skip_chunk,
        largest_chunk_bytes,
        total_chunk_bytes,
    })
}

/// Reads a planned file's messages into a scan checked short of decoding its images
/// ([`PreparedScan::decode_images`] does that), so a caller can budget for them first.
pub fn read_planned(
    bytes: &[u8],
    plan: McapPlan,
    limits: &ScanLimits,
) -> Result<PreparedScan, IngestError> {
    let mut assembler = ScanAssembler::new(*limits);
    let mut records = plan.defined;
    let mut chunk_index = 0;
    for_each_record(top_level(bytes), "the file", |record| match record {
        Record::Chunk { header, data } => {
            let skip = plan.skip_chunk.get(chunk_index).copied().unwrap_or(false);
            chunk_index += 1;
            if skip {
                return Ok(());
            }
            for_each_chunk_record(&header, &data, |record| {
                records.handle(record, &mut assembler)
            })
        }
        other => records.handle(other, &mut assembler),
    })?;
    Ok(assembler.prepare()?)
}

/// Decodes an MCAP scan held in memory.
pub fn decode_mcap(bytes: &[u8], limits: &ScanLimits) -> Result<Scan, IngestError> {
    let plan = plan_mcap(bytes, limits)?;
    Ok(read_planned(bytes, plan, limits)?.decode_images()?)
}

/// Hands each record of a chunk to `handle`, in order, after decompressing the chunk (its claimed
/// size is already capped) and checking its CRC; a record longer than what is left of the chunk
/// is a damaged file.
fn for_each_chunk_record(
    header: &ChunkHeader,
    data: &[u8],
    handle: impl FnMut(Record<'_>) -> Result<(), IngestError>,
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
    for_each_record(content, "a chunk", handle)
}

/// The records of a file: what lies between its two magics (`plan_mcap` checked both).
fn top_level(bytes: &[u8]) -> &[u8] {
    bytes
        .get(MCAP_MAGIC.len()..bytes.len().saturating_sub(MCAP_MAGIC.len()))
        .unwrap_or_default()
}

/// Hands each record of `content` (the file's, or a decompressed chunk's, named `place` in
/// errors) to `handle`, in order. A record longer than what is left, or one whose strings and
/// arrays claim more than its body holds, is a damaged file: checked here, because the `mcap`
/// crate reserves a string's claimed length (up to 4 GiB) before it reads it.
fn for_each_record(
    content: &[u8],
    place: &str,
    mut handle: impl FnMut(Record<'_>) -> Result<(), IngestError>,
) -> Result<(), IngestError> {
    let damaged = |message: String| IngestError::Container { message };
    let mut rest = content;
    while let Some((&opcode, after)) = rest.split_first() {
        let Some((length, after)) = after.split_first_chunk::<8>() else {
            return Err(damaged(format!(
                "{place} ends inside a record header ({} bytes left)",
                rest.len()
            )));
        };
        let claimed = u64::from_le_bytes(*length);
        let Some(body) = usize::try_from(claimed).ok().and_then(|n| after.get(..n)) else {
            return Err(damaged(format!(
                "a record (opcode {opcode:#04x}) in {place} claims {claimed} bytes, but only {} \
                 are left",
                after.len()
            )));
        };
        record_lengths::check(opcode, body).map_err(damaged)?;
        handle(mcap::parse_record(opcode, body).map_err(container_error)?)?;
        rest = &after[body.len()..];
    }
    Ok(())
}

/// The length prefixes inside each MCAP record (the specification's field layouts), each checked
/// against what is left of the record's body.
mod record_lengths {
    /// One field of a record's layout.
    #[derive(Clone, Copy)]
    enum Field {
        Fixed(usize),
        /// A u32 byte length and that many bytes: a string, a byte array, an array of
        /// fixed-size entries, or a map of fixed-size keys and values.
        Prefixed32,
        /// A u64 byte length and that many bytes.
        Prefixed64,
        /// A u32 byte length and string → string pairs.
        StringMap,
        /// The rest of the body.
        Rest,
    }
    use Field::{Fixed, Prefixed32, Prefixed64, Rest, StringMap};

    fn layout(opcode: u8) -> &'static [Field] {
        match opcode {
            0x01 => &[Prefixed32, Prefixed32],                       // header
            0x03 => &[Fixed(2), Prefixed32, Prefixed32, Prefixed32], // schema
            0x04 => &[Fixed(4), Prefixed32, Prefixed32, StringMap],  // channel
            0x06 => &[Fixed(28), Prefixed32, Prefixed64],            // chunk
            0x07 => &[Fixed(2), Prefixed32],                         // message index
            0x08 => &[Fixed(32), Prefixed32, Fixed(8), Prefixed32, Rest], // chunk index
            0x09 => &[Fixed(16), Prefixed32, Prefixed32, Prefixed64, Rest], // attachment
            0x0A => &[Fixed(40), Prefixed32, Prefixed32],            // attachment index
            0x0B => &[Fixed(42), Prefixed32],                        // statistics
            0x0C => &[Prefixed32, StringMap],                        // metadata
            0x0D => &[Fixed(16), Prefixed32],                        // metadata index
            // Footer, message, summary offset, data end: fixed fields and the rest; unknown
            // opcodes are skipped whole.
            _ => &[Rest],
        }
    }

    /// Where `body` is shorter than a length it claims: which and how much.
    pub(super) fn check(opcode: u8, body: &[u8]) -> Result<(), String> {
        let mut at = 0usize;
        for field in layout(opcode) {
            let left = body.len().saturating_sub(at);
            match *field {
                // A body too short for its fixed fields is the `mcap` crate's error to give.
                Fixed(n) => at = at.saturating_add(n),
                Rest => return Ok(()),
                Prefixed32 | StringMap => {
                    let Some(claimed) = read_u32(body, at) else {
                        return Ok(());
                    };
                    let inner = fits(opcode, claimed, left.saturating_sub(4))?;
                    if matches!(field, StringMap) {
                        check_string_pairs(opcode, body, at + 4, at + 4 + inner)?;
                    }
                    at += 4 + inner;
                }
                Prefixed64 => {
                    let Some(bytes) = body.get(at..at + 8) else {
                        return Ok(());
                    };
                    let mut claimed = [0; 8];
                    claimed.copy_from_slice(bytes);
                    at += 8 + fits(opcode, u64::from_le_bytes(claimed), left.saturating_sub(8))?;
                }
            }
        }
        Ok(())
    }

    /// The pairs of a string map that starts at `start` and claims to end at `end`: read as the
    /// `mcap` crate reads them, a key and then its value while the map has bytes left, so a
    /// value may run past the map's end, and each string is checked against the whole body.
    fn check_string_pairs(opcode: u8, body: &[u8], start: usize, end: usize) -> Result<(), String> {
        let mut at = start;
        while at < end {
            for _ in 0..2 {
                let Some(claimed) = read_u32(body, at) else {
                    return Ok(());
                };
                at += 4 + fits(opcode, claimed, body.len().saturating_sub(at + 4))?;
            }
        }
        Ok(())
    }

    fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
        let mut value = [0; 4];
        value.copy_from_slice(bytes.get(at..at.checked_add(4)?)?);
        Some(u32::from_le_bytes(value))
    }

    fn fits(opcode: u8, claimed: impl Into<u64>, left: usize) -> Result<usize, String> {
        let claimed = claimed.into();
        usize::try_from(claimed)
            .ok()
            .filter(|&n| n <= left)
            .ok_or_else(|| {
                format!(
                    "a record (opcode {opcode:#04x}) holds a field that claims {claimed} bytes, \
                     but only {left} are left in the record"
                )
            })
    }
}
