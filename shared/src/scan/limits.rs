//! Caps for untrusted scans, checked before anything is allocated.

/// Size limits for one uploaded scan. Every decoder checks the sizes a file *claims* against
/// these before it allocates, so a small hostile file cannot make the server allocate gigabytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanLimits {
    /// Largest scan file accepted, in bytes.
    pub max_file_bytes: u64,
    /// Largest single MCAP record (a message, a schema), in bytes.
    pub max_record_bytes: u64,
    /// Largest decompressed MCAP chunk, in bytes.
    pub max_chunk_decompressed_bytes: u64,
    /// Most bytes decompressed from all the chunks a scan needs (chunks holding only topics the
    /// scan does not use are skipped undecompressed and not counted), checked on what the
    /// chunks claim before any is decompressed.
    pub max_total_decompressed_bytes: u64,
    /// Most points in one point cloud (`width × height`).
    pub max_points: u64,
    /// Most pixels in one image (`width × height`).
    pub max_image_pixels: u64,
    /// Most pixels in all of a scan's images together: decoded to RGB they are held at once
    /// (3 bytes each), so this bounds a scan's image memory whatever its camera count.
    pub max_total_image_pixels: u64,
    /// Largest image side, in pixels.
    pub max_image_side: u32,
    /// Most cameras in one scan.
    pub max_cameras: usize,
    /// Most transforms in the TF tree.
    pub max_transforms: usize,
}

impl Default for ScanLimits {
    fn default() -> Self {
        Self {
            max_file_bytes: 256 << 20,
            max_record_bytes: 128 << 20,
            max_chunk_decompressed_bytes: 256 << 20,
            // Twice the largest file: sensor data compresses about 2:1.
            max_total_decompressed_bytes: 512 << 20,
            // Four VLS-128 sweeps' worth; a single static scan is ~250k.
            max_points: 4_000_000,
            // 12k × 4k, above any automotive camera today.
            max_image_pixels: 50_000_000,
            // Eight 8-megapixel cameras (192 MB decoded); a rig of 6 × 1.4 MP holds 8.4 M.
            max_total_image_pixels: 64_000_000,
            max_image_side: 16_384,
            max_cameras: 32,
            max_transforms: 4096,
        }
    }
}
