//! [`Scan`] → MCAP, in the layout of a ROS 2 recorder (`ros2` profile, `ros2msg` schemas, CDR).

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use anyhow::Context;
use xrcal_shared::scan::Scan;
use xrcal_shared::scan::encode::{EncodedMessage, encode_scan};
use xrcal_shared::scan::messages::schema_text;

/// Which chunk compression to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChunkCompression {
    /// zstd, what `ros2 bag record` uses by default.
    Zstd,
    /// lz4.
    Lz4,
    /// Uncompressed chunks.
    None,
}

/// Writes a scan as an MCAP file.
pub fn write_mcap<W: Write + Seek>(
    scan: &Scan,
    stamp_ns: u64,
    compression: ChunkCompression,
    out: W,
) -> anyhow::Result<W> {
    let messages = encode_scan(scan, stamp_ns)?;
    write_messages(&messages, stamp_ns, compression, out)
}

/// Writes already-encoded messages as an MCAP file, one channel per topic.
pub fn write_messages<W: Write + Seek>(
    messages: &[EncodedMessage],
    stamp_ns: u64,
    compression: ChunkCompression,
    out: W,
) -> anyhow::Result<W> {
    let compression = match compression {
        ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
        ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
        ChunkCompression::None => None,
    };
    let mut writer = mcap::WriteOptions::new()
        .compression(compression)
        .profile("ros2")
        .library(concat!("xrcal ", env!("CARGO_PKG_VERSION")))
        .create(out)
        .context("starting the MCAP writer")?;
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    for (sequence, message) in messages.iter().enumerate() {
        let channel_id = match channels.get(&message.topic) {
            Some(&id) => id,
            None => {
                let schema_id = writer.add_schema(
                    message.kind.type_name(),
                    "ros2msg",
                    schema_text(message.kind).as_bytes(),
                )?;
                let id = writer.add_channel(schema_id, &message.topic, "cdr", &BTreeMap::new())?;
                channels.insert(message.topic.clone(), id);
                id
            }
        };
        writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: u32::try_from(sequence).unwrap_or(u32::MAX),
                log_time: stamp_ns,
                publish_time: stamp_ns,
            },
            &message.payload,
        )?;
    }
    writer.finish().context("finishing the MCAP file")?;
    Ok(writer.into_inner())
}
