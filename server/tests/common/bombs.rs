//! Small files that expand to a lot of memory (issue H1's table), built here from synthetic
//! scans with the real MCAP writer.

use std::collections::BTreeMap;
use std::io::Cursor;

use xrcal_server::mcap_write::{ChunkCompression, write_messages};
use xrcal_shared::scan::encode::encode_scan;
use xrcal_shared::scan::{FrameTransform, RgbImage, Scan};
use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

const STAMP_NS: u64 = 1_700_000_000_000_000_000;

fn small_scan(seed: u64) -> Scan {
    synthesize(&SynthOptions {
        image_width: 320,
        image_height: 200,
        ..SynthOptions::new(LidarPreset::Vlp16, seed)
    })
    .scan
}

/// A scan with `cameras` cameras, each a solid `side × side` PNG (a few kB each), every camera
/// a copy of the synthetic one with its own frame and transform.
pub fn solid_cameras_scan(seed: u64, cameras: usize, side: u32) -> Vec<u8> {
    let mut scan = small_scan(seed);
    let template = scan.cameras[0].clone();
    let lidar_frame = scan.lidar.frame_id.clone();
    let scale = f64::from(side) / f64::from(template.model.width);
    scan.cameras = (0..cameras)
        .map(|i| {
            let mut camera = template.clone();
            camera.name = format!("camera_{i}");
            camera.image = RgbImage {
                width: side,
                height: side,
                pixels: vec![90; (side as usize).pow(2) * 3],
            };
            camera.model.width = side;
            camera.model.height = side;
            camera.model.fx *= scale;
            camera.model.fy *= scale;
            camera.model.cx = f64::from(side) / 2.0;
            camera.model.cy = f64::from(side) / 2.0;
            camera
        })
        .collect();
    for camera in &scan.cameras {
        scan.transforms.push(FrameTransform {
            parent: camera.name.clone(),
            child: lidar_frame.clone(),
            parent_from_child: template.camera_from_lidar_guess,
            is_static: true,
        });
    }
    let messages = encode_scan(&scan, STAMP_NS).unwrap();
    write_messages(
        &messages,
        STAMP_NS,
        ChunkCompression::Zstd,
        Cursor::new(Vec::new()),
    )
    .unwrap()
    .into_inner()
}

/// A valid small scan followed by `chunks` zstd chunks of `chunk_bytes` zeros each, one message
/// per chunk, on an extra topic whose schema the scan does not use.
pub fn junk_topic_bomb(seed: u64, chunks: usize, chunk_bytes: usize) -> Vec<u8> {
    junk_bomb(
        seed,
        chunks,
        chunk_bytes,
        "std_msgs/msg/ByteMultiArray",
        "/junk",
    )
}

/// As [`junk_topic_bomb`], but the junk claims a schema the scan reads (a second point cloud),
/// so its chunks cannot be skipped.
pub fn used_schema_bomb(seed: u64, chunks: usize, chunk_bytes: usize) -> Vec<u8> {
    junk_bomb(
        seed,
        chunks,
        chunk_bytes,
        "sensor_msgs/msg/PointCloud2",
        "/junk_points",
    )
}

fn junk_bomb(seed: u64, chunks: usize, chunk_bytes: usize, schema: &str, topic: &str) -> Vec<u8> {
    let scan = small_scan(seed);
    let messages = encode_scan(&scan, STAMP_NS).unwrap();
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("ros2")
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    let mut write = |writer: &mut mcap::Writer<_>, schema: &str, topic: &str, payload: &[u8]| {
        let channel_id = *channels.entry(topic.to_owned()).or_insert_with(|| {
            let schema_id = writer.add_schema(schema, "ros2msg", b"").unwrap();
            writer
                .add_channel(schema_id, topic, "cdr", &BTreeMap::new())
                .unwrap()
        });
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: 0,
                    log_time: STAMP_NS,
                    publish_time: STAMP_NS,
                },
                payload,
            )
            .unwrap();
    };
    for message in &messages {
        write(
            &mut writer,
            message.kind.type_name(),
            &message.topic,
            &message.payload,
        );
    }
    let junk = vec![0u8; chunk_bytes];
    for _ in 0..chunks {
        writer.flush().unwrap();
        write(&mut writer, schema, topic, &junk);
    }
    writer.finish().unwrap();
    writer.into_inner().into_inner()
}
