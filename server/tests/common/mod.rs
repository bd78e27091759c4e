//! Helpers shared by the server's integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub mod bombs;
pub mod child;
pub mod db;
pub mod fuzz;
pub mod mutate;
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

// Not every test binary walks the data folder.
#[allow(unused_imports)]
pub use xrcal_server::cli::eval::scans_below;

/// The Python of `tests/.venv`, where `cargo xtask setup` installs the consumers the tests read
/// files with (`tests/exports/requirements.txt`); `XRCAL_PYTHON` overrides it.
pub fn venv_python() -> PathBuf {
    let python = std::env::var_os("XRCAL_PYTHON").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/.venv/bin/python"),
        PathBuf::from,
    );
    assert!(
        python.exists(),
        "{} is missing: run `cargo xtask setup` (it installs tests/exports/requirements.txt), or \
         set XRCAL_PYTHON to a Python that has them",
        python.display()
    );
    python
}

/// A fresh temporary directory under the target dir (never the working directory).
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating a temp dir");
    dir
}
