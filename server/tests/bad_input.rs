//! Hostile and broken scans: each gives its typed error, none panics, and none makes the decoder
//! allocate more than about twice the file's size.
#![allow(unsafe_code)] // the counting allocator below
#![allow(clippy::unwrap_used, clippy::cast_lossless)] // test code: a panic is the failure report

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Cursor;

use xrcal_server::ingest::{IngestError, decode_mcap};
use xrcal_server::mcap_write::{ChunkCompression, write_messages};
use xrcal_shared::protocol::ErrorCode;
use xrcal_shared::scan::encode::{EncodedMessage, encode_scan};
use xrcal_shared::scan::messages::{MessageKind, PointCloud2Msg};
use xrcal_shared::scan::{ScanError, ScanLimits};
use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

/// Counts live heap bytes and their peak per thread, so a test can bound what a call allocates
/// while other tests run beside it (the decoder starts no threads of its own).
struct CountingAllocator;

thread_local! {
    static LIVE_BYTES: Cell<isize> = const { Cell::new(0) };
    static PEAK_BYTES: Cell<isize> = const { Cell::new(0) };
}

fn account(delta: isize) {
    // `try_with`: a thread's last frees may come after its locals are gone.
    let _ = LIVE_BYTES.try_with(|live| {
        let now = live.get() + delta;
        live.set(now);
        let _ = PEAK_BYTES.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

fn signed(bytes: usize) -> isize {
    isize::try_from(bytes).unwrap_or(isize::MAX)
}

// SAFETY: forwards to the system allocator and only adds bookkeeping, which never allocates.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        account(signed(layout.size()));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        account(-signed(layout.size()));
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        account(signed(new_size) - signed(layout.size()));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// Decodes `bytes` with `limits`, returning the error and the peak extra heap the decode used.
fn decode_measured_with(bytes: &[u8], limits: &ScanLimits) -> (Result<(), IngestError>, usize) {
    let before = LIVE_BYTES.with(Cell::get);
    PEAK_BYTES.with(|peak| peak.set(before));
    let result = decode_mcap(bytes, limits).map(drop);
    let peak = PEAK_BYTES.with(Cell::get) - before;
    (result, usize::try_from(peak).unwrap_or(0))
}

/// Decodes `bytes` with the default limits, returning the error and the peak extra heap used.
fn decode_measured(bytes: &[u8]) -> (Result<(), IngestError>, usize) {
    decode_measured_with(bytes, &ScanLimits::default())
}

fn small_synthetic_messages() -> Vec<EncodedMessage> {
    let options = SynthOptions {
        image_width: 320,
        image_height: 200,
        ..SynthOptions::new(LidarPreset::Vlp16, 7)
    };
    encode_scan(&synthesize(&options).scan, 1_700_000_000_000_000_000).unwrap()
}

fn to_mcap(messages: &[EncodedMessage], compression: ChunkCompression) -> Vec<u8> {
    write_messages(
        messages,
        1_700_000_000_000_000_000,
        compression,
        Cursor::new(Vec::new()),
    )
    .unwrap()
    .into_inner()
}

/// Finds the first chunk record and sets its `uncompressed_size` field.
fn patch_first_chunk_uncompressed_size(file: &mut [u8], size: u64) {
    let mut offset = 8; // magic
    loop {
        let opcode = file[offset];
        let len = u64::from_le_bytes(file[offset + 1..offset + 9].try_into().unwrap()) as usize;
        if opcode == 0x06 {
            // start_time, end_time, then uncompressed_size.
            let field = offset + 9 + 16;
            file[field..field + 8].copy_from_slice(&size.to_le_bytes());
            return;
        }
        offset += 9 + len;
    }
}

/// In the first chunk (uncompressed), sets the first inner record's length to `length` and the
/// chunk's CRC to 0 (not checked), as a crafted file would.
fn patch_first_inner_record_length(file: &mut [u8], length: u64) {
    let mut offset = 8; // magic
    loop {
        let opcode = file[offset];
        let len = u64::from_le_bytes(file[offset + 1..offset + 9].try_into().unwrap()) as usize;
        if opcode == 0x06 {
            let body = offset + 9;
            // start_time, end_time, uncompressed_size, then the CRC.
            file[body + 24..body + 28].copy_from_slice(&0u32.to_le_bytes());
            let compression_len =
                u32::from_le_bytes(file[body + 28..body + 32].try_into().unwrap()) as usize;
            assert_eq!(compression_len, 0, "the chunk must be uncompressed");
            // The records' byte length, then the first record: opcode, length.
            let first = body + 32 + 8;
            file[first + 1..first + 9].copy_from_slice(&length.to_le_bytes());
            return;
        }
        offset += 9 + len;
    }
}

/// Sets the topic length of the last channel record outside chunks (the summary repeats them).
fn patch_last_top_level_channel_topic_length(file: &mut [u8], length: u32) {
    let mut offset = 8; // magic
    let mut last_channel = None;
    while offset + 9 <= file.len() - 8 {
        let opcode = file[offset];
        let len = u64::from_le_bytes(file[offset + 1..offset + 9].try_into().unwrap()) as usize;
        if opcode == 0x04 {
            last_channel = Some(offset + 9);
        }
        offset += 9 + len;
    }
    // The channel's id and schema id, then the topic's length.
    let topic = last_channel.expect("the summary holds the channels") + 4;
    file[topic..topic + 4].copy_from_slice(&length.to_le_bytes());
}

/// (name, file, expected error, whether the memory bound applies).
type Case = (&'static str, Vec<u8>, fn(&IngestError) -> bool, bool);

#[test]
fn bad_scans_fail_with_typed_errors_and_bounded_memory() {
    let messages = small_synthetic_messages();
    let good = to_mcap(&messages, ChunkCompression::Zstd);
    let (result, _) = decode_measured(&good);
    assert!(
        result.is_ok(),
        "the unmodified scan must decode: {result:?}"
    );

    // (name, file, expected error, whether the 2× memory bound applies). The bound does not apply
    // where a valid, compressed point cloud is legitimately decoded before the failure shows.
    let mut cases: Vec<Case> = Vec::new();

    let mut random = vec![0u8; 1 << 20];
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    for byte in &mut random {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        *byte = state as u8;
    }
    cases.push((
        "random bytes",
        random,
        |e| matches!(e, IngestError::NotMcap),
        true,
    ));

    // Other recorders' files say what they are and how to convert them.
    let mut bag = b"#ROSBAG V2.0\n".to_vec();
    bag.extend(std::iter::repeat_n(0u8, 4096));
    cases.push((
        "a ROS 1 bag",
        bag,
        |e| e.code() == ErrorCode::NotMcap && e.to_string().contains("mcap convert scan.bag"),
        true,
    ));
    let mut db3 = b"SQLite format 3\0".to_vec();
    db3.extend(std::iter::repeat_n(0u8, 4096));
    cases.push((
        "a rosbag2 .db3",
        db3,
        |e| e.code() == ErrorCode::NotMcap && e.to_string().contains("ros2 bag record -s mcap"),
        true,
    ));

    let mut random_after_magic = good[..8].to_vec();
    random_after_magic.extend(std::iter::repeat_n(0xA5u8, 4096));
    random_after_magic.extend_from_slice(&good[..8]);
    cases.push((
        "garbage between magics",
        random_after_magic,
        |e| matches!(e, IngestError::Container { .. }),
        true,
    ));

    // A channel record whose topic claims 4 GiB: the `mcap` crate would reserve all of it.
    let mut huge_topic = good.clone();
    patch_last_top_level_channel_topic_length(&mut huge_topic, u32::MAX);
    cases.push((
        "a string longer than its record",
        huge_topic,
        |e| matches!(e, IngestError::Container { message } if message.contains("4294967295")),
        true,
    ));

    for fraction in [2, 3, 5] {
        let cut = good.len() * (fraction - 1) / fraction;
        cases.push((
            "truncated",
            good[..cut].to_vec(),
            |e| matches!(e, IngestError::Truncated { .. }),
            true,
        ));
    }

    // A camera frame id with a quote and a space: it would reach YAML and XML exports.
    let mut renamed = synthesize(&SynthOptions {
        image_width: 320,
        image_height: 200,
        ..SynthOptions::new(LidarPreset::Vlp16, 7)
    })
    .scan;
    let old_name = renamed.cameras[0].name.clone();
    let bad_name = "cam \"front\"".to_owned();
    renamed.cameras[0].name = bad_name.clone();
    for t in &mut renamed.transforms {
        for frame in [&mut t.parent, &mut t.child] {
            if *frame == old_name {
                frame.clone_from(&bad_name);
            }
        }
    }
    let renamed = encode_scan(&renamed, 1_700_000_000_000_000_000).unwrap();
    cases.push((
        "a camera frame id that is not a name",
        to_mcap(&renamed, ChunkCompression::Zstd),
        |e| {
            matches!(
                e,
                IngestError::Scan(ScanError::BadFrameId { role: "camera", .. })
            ) && e.code() == ErrorCode::ScanInvalid
        },
        false,
    ));

    let without_cloud: Vec<_> = messages
        .iter()
        .filter(|m| m.kind != MessageKind::PointCloud2)
        .cloned()
        .collect();
    cases.push((
        "no point cloud",
        to_mcap(&without_cloud, ChunkCompression::Zstd),
        |e| matches!(e, IngestError::Scan(ScanError::NoPointCloud { .. })),
        true,
    ));

    let without_info: Vec<_> = messages
        .iter()
        .filter(|m| m.kind != MessageKind::CameraInfo)
        .cloned()
        .collect();
    cases.push((
        "no camera info",
        to_mcap(&without_info, ChunkCompression::Zstd),
        |e| matches!(e, IngestError::Scan(ScanError::NoCameraInfo { .. })),
        false,
    ));

    for compression in [ChunkCompression::Zstd, ChunkCompression::None] {
        let mut claims_4_gib = to_mcap(&messages, compression);
        patch_first_chunk_uncompressed_size(&mut claims_4_gib, 4 << 30);
        cases.push((
            "chunk claims 4 GiB",
            claims_4_gib,
            |e| {
                matches!(
                    e,
                    IngestError::ChunkTooLarge {
                        claimed_bytes: 4_294_967_296,
                        ..
                    }
                )
            },
            true,
        ));
    }

    // A record inside a chunk that claims to be longer than anything (it panicked mcap 0.26's
    // reader: "range start index 9 out of range for slice of length 8").
    for length in [u64::MAX, u64::MAX - 8, 1 << 40] {
        let mut huge_record = to_mcap(&messages, ChunkCompression::None);
        patch_first_inner_record_length(&mut huge_record, length);
        cases.push((
            "a record inside a chunk claims more bytes than the chunk has",
            huge_record,
            |e| matches!(e, IngestError::Container { .. }),
            true,
        ));
    }

    let mut flipped = to_mcap(&messages, ChunkCompression::None);
    let middle = flipped.len() / 2;
    flipped[middle] ^= 0xFF;
    cases.push((
        "flipped byte in an uncompressed chunk",
        flipped,
        |e| matches!(e, IngestError::Container { .. }),
        false,
    ));

    let short_cloud: Vec<_> = messages
        .iter()
        .map(|m| {
            if m.kind != MessageKind::PointCloud2 {
                return m.clone();
            }
            let msg = PointCloud2Msg::decode(&m.payload).unwrap();
            let short = PointCloud2Msg {
                data: &msg.data[..msg.data.len() / 2],
                ..msg.clone()
            };
            EncodedMessage {
                payload: short.encode(),
                ..m.clone()
            }
        })
        .collect();
    cases.push((
        "PointCloud2 data shorter than width × height × point_step",
        to_mcap(&short_cloud, ChunkCompression::Zstd),
        |e| {
            matches!(
                e,
                IngestError::Scan(ScanError::PointCloudDataTooShort { .. })
            )
        },
        true,
    ));

    for (name, bytes, is_expected, is_bounded) in &cases {
        let (result, peak_bytes) = decode_measured(bytes);
        let err = result.expect_err(name);
        assert!(is_expected(&err), "{name}: unexpected error {err:?}");
        assert!(!err.to_string().is_empty() && !err.code().as_str().is_empty());
        // Twice the file, plus a fixed allowance for decompressor state (zstd's context).
        let bound = 2 * bytes.len() + (1 << 20);
        assert!(
            !is_bounded || peak_bytes <= bound,
            "{name}: decoding a {}-byte file allocated {peak_bytes} bytes at peak (bound {bound})",
            bytes.len()
        );
        eprintln!(
            "{name}: {} bytes → peak {peak_bytes} bytes → {err}",
            bytes.len()
        );
    }
}

/// A scan's images together are capped before any is decoded, whatever the camera count: the
/// pixels its intrinsics claim are summed first (H1: eight 7000×7000 cameras in a small file).
#[test]
fn the_images_of_a_scan_are_capped_together() {
    let mut scan = synthesize(&SynthOptions {
        image_width: 320,
        image_height: 200,
        ..SynthOptions::new(LidarPreset::Vlp16, 7)
    })
    .scan;
    let fits = to_mcap(
        &encode_scan(&scan, 1_700_000_000_000_000_000).unwrap(),
        ChunkCompression::Zstd,
    );
    let pixels: u64 = scan
        .cameras
        .iter()
        .map(|c| u64::from(c.image.width) * u64::from(c.image.height))
        .sum();
    let at = |limit: u64| ScanLimits {
        max_total_image_pixels: limit,
        ..ScanLimits::default()
    };
    assert!(
        decode_mcap(&fits, &at(pixels)).is_ok(),
        "at the cap is accepted"
    );
    assert!(matches!(
        decode_mcap(&fits, &at(pixels - 1)),
        Err(IngestError::Scan(ScanError::TooManyImagePixels { pixels: p, .. })) if p == pixels
    ));
    // Intrinsics that claim 9000 × 9000 (81 M, over the default 64 M) are refused on the claim,
    // before the image is decoded: decoding it would have found a size mismatch instead.
    scan.cameras[0].model.width = 9000;
    scan.cameras[0].model.height = 9000;
    let claims_more = to_mcap(
        &encode_scan(&scan, 1_700_000_000_000_000_000).unwrap(),
        ChunkCompression::Zstd,
    );
    let result = decode_mcap(&claims_more, &ScanLimits::default());
    assert!(
        matches!(
            &result,
            Err(IngestError::Scan(ScanError::TooManyImagePixels { pixels: p, limit }))
                if *p >= 81_000_000 && *limit == 64_000_000
        ),
        "{result:?}"
    );
}

/// H1: chunks that hold only topics the scan does not use are skipped undecompressed (two
/// chunks of 120 MiB of zeros in a small file cost nothing), and the chunks a scan reads are
/// capped together on what they claim, before any is decompressed.
#[test]
fn chunks_the_scan_does_not_use_are_never_decompressed() {
    let bomb = common::bombs::junk_topic_bomb(7, 2, 120 << 20);
    assert!(
        bomb.len() < 4 << 20,
        "the bomb is a small file: {} bytes",
        bomb.len()
    );
    let (result, peak) = decode_measured(&bomb);
    assert!(result.is_ok(), "the scan inside is valid: {result:?}");
    assert!(
        peak < 2 * bomb.len() + (8 << 20),
        "decoding a {} byte file peaked at {peak} bytes: the junk was decompressed",
        bomb.len()
    );

    // Three 200 MiB chunks on a schema the scan reads (a second point cloud): 600 MiB to
    // decompress, over the 512 MiB a scan may.
    let used = common::bombs::used_schema_bomb(7, 3, 200 << 20);
    let (result, peak) = decode_measured(&used);
    let limit = ScanLimits::default().max_total_decompressed_bytes;
    assert!(
        matches!(
            &result,
            Err(IngestError::DecompressedTooLarge { claimed_bytes, limit_bytes })
                if *claimed_bytes > 600 << 20 && *limit_bytes == limit
        ),
        "{result:?}"
    );
    assert_eq!(result.unwrap_err().code(), ErrorCode::ChunkTooLarge);
    assert!(
        peak < 2 * used.len() + (1 << 20),
        "refused on the claims, yet {peak} bytes were allocated"
    );
}

/// The fuzz campaign: `XRCAL_FUZZ_SECONDS` long (60 in the test command; `cargo xtask fuzz
/// --minutes N` runs it longer from a fresh seed), no panic and no decode over its memory bound.
#[test]
fn fuzz_campaign_finds_no_panic_and_no_allocation_over_the_bound() {
    let seconds = std::env::var("XRCAL_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    // A fixed start in the test command, so it is the same campaign every time.
    let base_seed = std::env::var("XRCAL_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let report = common::fuzz::run_campaign(
        std::time::Duration::from_secs(seconds),
        base_seed,
        decode_measured_with,
    );
    assert!(report.executions > 0);
    assert!(
        report.findings.is_empty(),
        "{} findings, recipes in {}: {:#?}",
        report.findings.len(),
        common::fuzz::findings_dir().display(),
        report.findings
    );
}

/// Every finding the campaign kept stays fixed.
#[test]
fn fuzz_findings_stay_fixed() {
    let entries = std::fs::read_dir(common::fuzz::findings_dir()).expect("the findings folder");
    for entry in entries.flatten() {
        let path = entry.path();
        let (seed_name, mutation_seed) = common::fuzz::read_recipe(&path)
            .unwrap_or_else(|| panic!("{} is not a recipe", path.display()));
        let Some(seed) = common::fuzz::seed_bytes(&seed_name) else {
            eprintln!("SKIP: {}: its seed {seed_name} is not here", path.display());
            continue;
        };
        let (mutations, outcome, finding) =
            common::fuzz::run_one(&seed_name, &seed, mutation_seed, decode_measured_with);
        assert!(
            finding.is_none(),
            "{} ({mutations:?}) still fails: {finding:?}",
            path.display()
        );
        eprintln!("{}: {outcome} ({mutations:?})", path.display());
    }
}
