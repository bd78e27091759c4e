//! Structure-aware mutation of MCAP files, for the fuzz campaign in `bad_input.rs`.
//!
//! Random bit flips rarely get past a chunk's CRC or a record's length, so most mutations here
//! know the format: they pick a record (top level or inside a chunk) and change its length, its
//! opcode, a length-like field of its CDR message, or an image header, and then repair what
//! would otherwise reject the file at once (the chunk's sizes and CRC, a PNG chunk's CRC). Every
//! mutation is a pure function of the input and the random generator, so a seed number replays
//! it.

use rand::{Rng, RngExt};

const MAGIC_LEN: usize = 8;
const RECORD_HEADER_LEN: usize = 9;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
/// The fixed part of a chunk's body before its compression string: start, end, size, CRC.
const CHUNK_FIXED_LEN: usize = 28;
/// A message record's fixed part before its data: channel, sequence, log and publish time.
const MESSAGE_FIXED_LEN: usize = 22;

/// One record: where its header starts, its opcode and its body's range.
#[derive(Debug, Clone, Copy)]
struct RecordAt {
    start: usize,
    opcode: u8,
    body_start: usize,
    body_end: usize,
}

/// The records of `bytes[from..to]` while they frame correctly.
fn records_in(bytes: &[u8], from: usize, to: usize) -> Vec<RecordAt> {
    let mut records = Vec::new();
    let mut at = from;
    while at + RECORD_HEADER_LEN <= to {
        let opcode = bytes[at];
        let mut length = [0; 8];
        length.copy_from_slice(&bytes[at + 1..at + RECORD_HEADER_LEN]);
        let body_start = at + RECORD_HEADER_LEN;
        let Some(body_end) = usize::try_from(u64::from_le_bytes(length))
            .ok()
            .and_then(|n| body_start.checked_add(n))
            .filter(|&end| end <= to)
        else {
            break;
        };
        records.push(RecordAt {
            start: at,
            opcode,
            body_start,
            body_end,
        });
        at = body_end;
    }
    records
}

fn top_level_records(bytes: &[u8]) -> Vec<RecordAt> {
    if bytes.len() < 2 * MAGIC_LEN {
        return Vec::new();
    }
    records_in(bytes, MAGIC_LEN, bytes.len() - MAGIC_LEN)
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
}

fn read_u64(bytes: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(bytes.get(at..at + 8)?.try_into().ok()?))
}

fn write_at(bytes: &mut [u8], at: usize, value: &[u8]) {
    if let Some(slot) = bytes.get_mut(at..at + value.len()) {
        slot.copy_from_slice(value);
    }
}

/// Lengths that sit on the edges decoders get wrong, around the true one.
fn interesting_u64(rng: &mut impl Rng, actual: u64) -> u64 {
    const FIXED: [u64; 10] = [
        0,
        1,
        8,
        9,
        u32::MAX as u64,
        1 << 32,
        1 << 40,
        i64::MAX as u64,
        u64::MAX - 8,
        u64::MAX,
    ];
    match rng.random_range(0..3) {
        0 => FIXED[rng.random_range(0..FIXED.len())],
        1 => actual.wrapping_add(rng.random_range(1..=16)),
        _ => actual.wrapping_sub(rng.random_range(1..=16)),
    }
}

fn interesting_u32(rng: &mut impl Rng, actual: u32) -> u32 {
    const FIXED: [u32; 9] = [
        0,
        1,
        0xFF,
        0xFFFF,
        1 << 24,
        0x7FFF_FFFF,
        0x8000_0000,
        0xFFFF_FFFE,
        0xFFFF_FFFF,
    ];
    match rng.random_range(0..3) {
        0 => FIXED[rng.random_range(0..FIXED.len())],
        1 => actual.wrapping_add(rng.random_range(1..=16)),
        _ => actual.wrapping_mul(rng.random_range(2..=1024)),
    }
}

/// Applies one to three mutations to `seed`; returns the file and the mutations' names.
pub fn mutate(seed: &[u8], rng: &mut impl Rng) -> (Vec<u8>, Vec<&'static str>) {
    let mut file = seed.to_vec();
    let mut names = Vec::new();
    for _ in 0..rng.random_range(1..=3) {
        names.push(mutate_once(&mut file, rng));
    }
    (file, names)
}

fn mutate_once(file: &mut Vec<u8>, rng: &mut impl Rng) -> &'static str {
    let records = top_level_records(file);
    let chunks: Vec<RecordAt> = records
        .iter()
        .copied()
        .filter(|r| r.opcode == OP_CHUNK)
        .collect();
    match rng.random_range(0..16) {
        0..=6 if !chunks.is_empty() => {
            let chunk = chunks[rng.random_range(0..chunks.len())];
            mutate_inside_chunk(file, chunk, rng)
        }
        7 | 8 if !records.is_empty() => {
            set_record_length(file, &records, rng);
            "record length"
        }
        9 if !records.is_empty() => {
            set_record_opcode(file, &records, rng);
            "record opcode"
        }
        10 if !records.is_empty() => {
            let record = records[rng.random_range(0..records.len())];
            mutate_strings(file, record, rng)
        }
        11 if !records.is_empty() => {
            // A record twice, or gone.
            let record = records[rng.random_range(0..records.len())];
            let copy = file[record.start..record.body_end].to_vec();
            if rng.random_bool(0.5) {
                file.splice(record.body_end..record.body_end, copy);
                "record duplicated"
            } else {
                file.drain(record.start..record.body_end);
                "record removed"
            }
        }
        12 => {
            let cut = rng.random_range(0..=file.len());
            file.truncate(cut);
            "truncated"
        }
        13 if file.len() >= 8 => {
            let at = rng.random_range(0..file.len() / 8) * 8;
            let actual = read_u64(file, at).unwrap_or(0);
            write_at(file, at, &interesting_u64(rng, actual).to_le_bytes());
            "aligned u64"
        }
        _ => {
            flip_bits(file, rng);
            "bit flips"
        }
    }
}

/// One of `records`' length fields set to an edge value.
fn set_record_length(bytes: &mut [u8], records: &[RecordAt], rng: &mut impl Rng) {
    let record = records[rng.random_range(0..records.len())];
    let length = (record.body_end - record.body_start) as u64;
    let value = interesting_u64(rng, length);
    write_at(bytes, record.start + 1, &value.to_le_bytes());
}

/// One of `records` given another opcode (the specification's run to 0x0F, and a few beyond).
fn set_record_opcode(bytes: &mut [u8], records: &[RecordAt], rng: &mut impl Rng) {
    let record = records[rng.random_range(0..records.len())];
    bytes[record.start] = rng.random_range(0..=0x12);
}

fn flip_bits(bytes: &mut [u8], rng: &mut impl Rng) {
    if bytes.is_empty() {
        return;
    }
    for _ in 0..rng.random_range(1..=8) {
        let at = rng.random_range(0..bytes.len());
        bytes[at] ^= 1 << rng.random_range(0..8);
    }
}

/// A schema's or channel's string and byte-array lengths (after the u16 ids).
fn mutate_strings(file: &mut [u8], record: RecordAt, rng: &mut impl Rng) -> &'static str {
    let first_length = match record.opcode {
        OP_SCHEMA => record.body_start + 2,
        OP_CHANNEL => record.body_start + 4,
        _ => record.body_start,
    };
    // The first length, or one of the few after it.
    let mut at = first_length;
    for _ in 0..rng.random_range(0..3) {
        match read_u32(file, at) {
            Some(length) => at += 4 + length as usize,
            None => break,
        }
    }
    let actual = read_u32(file, at).unwrap_or(0);
    write_at(file, at, &interesting_u32(rng, actual).to_le_bytes());
    "string length"
}

/// Decompresses a chunk, mutates its records, and writes it back with sizes and CRC made to
/// match (or, sometimes, the old CRC kept, which must be caught).
fn mutate_inside_chunk(file: &mut Vec<u8>, chunk: RecordAt, rng: &mut impl Rng) -> &'static str {
    let body = &file[chunk.body_start..chunk.body_end];
    let Some(compression_len) = read_u32(body, CHUNK_FIXED_LEN) else {
        return "chunk too short";
    };
    let compression_end = CHUNK_FIXED_LEN + 4 + compression_len as usize;
    let Some(compression) = body
        .get(CHUNK_FIXED_LEN + 4..compression_end)
        .map(|c| String::from_utf8_lossy(c).into_owned())
    else {
        return "chunk too short";
    };
    let Some(records_len) = read_u64(body, compression_end) else {
        return "chunk too short";
    };
    let Some(compressed) = usize::try_from(records_len)
        .ok()
        .and_then(|n| body.get(compression_end + 8..compression_end + 8 + n))
    else {
        return "chunk too short";
    };
    let Some(mut content) = decompress(&compression, compressed) else {
        return "chunk not decompressible";
    };

    let name = mutate_chunk_content(&mut content, rng);

    let Some(recompressed) = compress(&compression, &content) else {
        return "chunk not compressible";
    };
    let mut new_body = body[..compression_end].to_vec();
    write_at(&mut new_body, 16, &(content.len() as u64).to_le_bytes());
    if rng.random_range(0..8) != 0 {
        write_at(&mut new_body, 24, &crc32fast::hash(&content).to_le_bytes());
    }
    new_body.extend_from_slice(&(recompressed.len() as u64).to_le_bytes());
    new_body.extend_from_slice(&recompressed);
    let mut record = vec![OP_CHUNK];
    record.extend_from_slice(&(new_body.len() as u64).to_le_bytes());
    record.extend_from_slice(&new_body);
    file.splice(chunk.start..chunk.body_end, record);
    name
}

fn decompress(compression: &str, data: &[u8]) -> Option<Vec<u8>> {
    use std::io::Read;
    match compression {
        "" => Some(data.to_vec()),
        "zstd" => zstd::stream::decode_all(data).ok(),
        "lz4" => {
            let mut out = Vec::new();
            lz4::Decoder::new(data).ok()?.read_to_end(&mut out).ok()?;
            Some(out)
        }
        _ => None,
    }
}

fn compress(compression: &str, data: &[u8]) -> Option<Vec<u8>> {
    use std::io::Write;
    match compression {
        "" => Some(data.to_vec()),
        "zstd" => zstd::bulk::compress(data, 1).ok(),
        "lz4" => {
            let mut encoder = lz4::EncoderBuilder::new().build(Vec::new()).ok()?;
            encoder.write_all(data).ok()?;
            let (out, result) = encoder.finish();
            result.ok()?;
            Some(out)
        }
        _ => None,
    }
}

fn mutate_chunk_content(content: &mut Vec<u8>, rng: &mut impl Rng) -> &'static str {
    let records = records_in(content, 0, content.len());
    if records.is_empty() {
        flip_bits(content, rng);
        return "chunk bit flips";
    }
    let messages: Vec<RecordAt> = records
        .iter()
        .copied()
        .filter(|r| r.opcode == OP_MESSAGE && r.body_end - r.body_start > MESSAGE_FIXED_LEN)
        .collect();
    match rng.random_range(0..10) {
        0..=3 if !messages.is_empty() => {
            let message = messages[rng.random_range(0..messages.len())];
            mutate_cdr_length(
                content,
                message.body_start + MESSAGE_FIXED_LEN,
                message.body_end,
                rng,
            )
        }
        4 | 5 if !messages.is_empty() => {
            let message = messages[rng.random_range(0..messages.len())];
            let data = message.body_start + MESSAGE_FIXED_LEN..message.body_end;
            mutate_image_header(&mut content[data], rng)
        }
        6 => {
            set_record_length(content, &records, rng);
            "chunk record length"
        }
        7 => {
            set_record_opcode(content, &records, rng);
            "chunk record opcode"
        }
        8 => {
            let cut = rng.random_range(0..=content.len());
            content.truncate(cut);
            "chunk truncated"
        }
        _ => {
            let record = records[rng.random_range(0..records.len())];
            flip_bits(&mut content[record.start..record.body_end], rng);
            "chunk record bit flips"
        }
    }
}

/// A u32 in the CDR message `content[from..to]` that reads like a length (a string, a sequence,
/// a width or a step: at most what is left) set to an edge value; CDR aligns them to 4 bytes
/// after the 4-byte encapsulation header.
fn mutate_cdr_length(
    content: &mut [u8],
    from: usize,
    to: usize,
    rng: &mut impl Rng,
) -> &'static str {
    let scan_end = to.min(from + 4096);
    let candidates: Vec<usize> = (from..scan_end.saturating_sub(3))
        .step_by(4)
        .filter(|&at| read_u32(content, at).is_some_and(|v| v > 0 && (v as usize) <= to - at))
        .collect();
    let Some(&at) = candidates.get(rng.random_range(0..candidates.len().max(1))) else {
        flip_bits(&mut content[from..to], rng);
        return "cdr bit flips";
    };
    let actual = read_u32(content, at).unwrap_or(0);
    write_at(content, at, &interesting_u32(rng, actual).to_le_bytes());
    "cdr length"
}

/// A PNG's IHDR (size, depth, colour type; its CRC repaired) or a JPEG's frame header (size,
/// components), wherever the message holds one.
fn mutate_image_header(data: &mut [u8], rng: &mut impl Rng) -> &'static str {
    const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
    if let Some(png) = find(data, PNG_SIGNATURE) {
        let ihdr = png + PNG_SIGNATURE.len();
        let fields = ihdr + 8; // length, "IHDR"
        if data.len() < fields + 13 + 4 {
            return "png too short";
        }
        match rng.random_range(0..4) {
            0 | 1 => {
                let at = fields + 4 * rng.random_range(0..2);
                let side = [0u32, 1, 1 << 15, 1 << 16, 1 << 24, u32::MAX][rng.random_range(0..6)];
                data[at..at + 4].copy_from_slice(&side.to_be_bytes());
            }
            2 => data[fields + 8] = [0u8, 1, 3, 16, 255][rng.random_range(0..5)],
            _ => data[fields + 9] = [0u8, 1, 3, 5, 7][rng.random_range(0..5)],
        }
        let crc = crc32fast::hash(&data[ihdr + 4..fields + 13]);
        data[fields + 13..fields + 17].copy_from_slice(&crc.to_be_bytes());
        return "png header";
    }
    // A JPEG's baseline or progressive frame: FF C0/C2, length, precision, height, width, components.
    let frame = find(data, &[0xFF, 0xC0]).or_else(|| find(data, &[0xFF, 0xC2]));
    if let Some(sof) = frame.filter(|&at| data.len() > at + 10) {
        match rng.random_range(0..3) {
            0 => data[sof + 5..sof + 7].copy_from_slice(&[0xFF, 0xFF]),
            1 => data[sof + 7..sof + 9].copy_from_slice(&[0x00, 0x00]),
            _ => data[sof + 9] = [0u8, 2, 5, 255][rng.random_range(0..4)],
        }
        return "jpeg header";
    }
    flip_bits(data, rng);
    "message bit flips"
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}
