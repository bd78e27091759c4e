//! Helpers shared by the server's integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub mod db;
pub mod server;

/// The real scans in `../shared/data`, or `None` (with a message) when they are not there.
/// `XRCAL_SHARED_DATA` overrides the location.
pub fn shared_data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("XRCAL_SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"));
    if dir.join("index.json").is_file() {
        Some(dir)
    } else {
        eprintln!(
            "SKIP: real scans not found at {} (set XRCAL_SHARED_DATA to the shared/data folder to run this test)",
            dir.display()
        );
        None
    }
}

/// Every `scan.mcap` with a `truth.json` beside it, below `dir`, sorted.
pub fn scans_below(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "scan.mcap")
                && path.with_file_name("truth.json").is_file()
            {
                found.push(path);
            }
        }
    }
    found.sort();
    found
}

/// A fresh temporary directory under the target dir (never the working directory).
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating a temp dir");
    dir
}
