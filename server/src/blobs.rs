//! Blob storage (scans, meshes, images) behind a small trait, so an object store can take the
//! local folder's place when a fleet outgrows one machine.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::SystemTime;

use anyhow::Context;
use futures::future::BoxFuture;

/// Where blobs live. Keys are relative paths like `scans/scan_x.mcap`.
pub trait BlobStore: Send + Sync + std::fmt::Debug {
    /// Stores a finished local file under `key`, taking it over (the file is moved or deleted).
    fn put_file<'a>(&'a self, key: &'a str, file: &'a Path) -> BoxFuture<'a, anyhow::Result<()>>;
    /// Stores bytes under `key`.
    fn put_bytes<'a>(&'a self, key: &'a str, bytes: Vec<u8>) -> BoxFuture<'a, anyhow::Result<()>>;
    /// Reads a blob; `None` when there is none.
    fn get<'a>(&'a self, key: &'a str) -> BoxFuture<'a, anyhow::Result<Option<Vec<u8>>>>;
    /// Deletes a blob (no error when absent).
    fn delete<'a>(&'a self, key: &'a str) -> BoxFuture<'a, anyhow::Result<()>>;
    /// A local folder for uploads in progress, on the same filesystem where that matters.
    fn staging_dir(&self) -> &Path;
    /// The keys below `prefix` (a folder such as `scans/`) with their last modification time.
    fn list<'a>(
        &'a self,
        prefix: &'a str,
    ) -> BoxFuture<'a, anyhow::Result<Vec<(String, SystemTime)>>>;
}

/// Bytes free to this process on the file system of `dir` (the staging folder, where every
/// upload lands first).
pub fn free_bytes_at(dir: &Path) -> std::io::Result<u64> {
    let stats = rustix::fs::statvfs(dir)?;
    Ok(stats.f_bavail.saturating_mul(stats.f_frsize))
}

/// The one naming scheme of the blobs a scan leads to.
pub mod keys {
    /// The folder of uploaded scans (the janitor sweeps it for orphans).
    pub const SCANS_PREFIX: &str = "scans/";

    /// An uploaded scan, as it arrived (MCAP).
    pub fn scan(scan_id: &str) -> String {
        format!("{SCANS_PREFIX}{scan_id}.mcap")
    }

    /// A scan's surface mesh (binary glTF, lidar frame), one for all its cameras.
    pub fn mesh(scan_id: &str) -> String {
        format!("meshes/{scan_id}.glb")
    }

    /// A job's camera image (PNG).
    pub fn image(job_id: &str) -> String {
        format!("images/{job_id}.png")
    }
}

/// Opens the blob store a URL names: `file://PATH` (relative paths are relative to the working
/// directory).
pub fn open(url: &str) -> anyhow::Result<Arc<dyn BlobStore>> {
    if let Some(path) = url.strip_prefix("file://") {
        return Ok(Arc::new(LocalBlobs::open(Path::new(path))?));
    }
    if url.starts_with("s3://") {
        anyhow::bail!(
            "s3:// blob stores are not built into this version; use file://PATH on a shared volume"
        );
    }
    anyhow::bail!("unknown blob store URL '{url}': use file://PATH")
}

/// Blobs as files below a folder. Writes are atomic (temp file, fsync, rename, fsync of the
/// folder), so a crash leaves either the whole blob or none.
#[derive(Debug)]
pub struct LocalBlobs {
    root: PathBuf,
    staging: PathBuf,
}

impl LocalBlobs {
    /// Opens (and creates) the folder.
    pub fn open(root: &Path) -> anyhow::Result<Self> {
        let staging = root.join(".staging");
        std::fs::create_dir_all(&staging)
            .with_context(|| format!("creating the blob folder {}", staging.display()))?;
        Ok(Self {
            root: root.to_path_buf(),
            staging,
        })
    }

    fn path_of(&self, key: &str) -> anyhow::Result<PathBuf> {
        let is_safe = !key.is_empty()
            && key.split('/').all(|part| {
                !part.is_empty() && part != "." && part != ".." && !part.starts_with('.')
            })
            && !key.contains('\\');
        if !is_safe {
            anyhow::bail!("invalid blob key '{key}'");
        }
        Ok(self.root.join(key))
    }
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}

fn move_into_place(from: &Path, to: &Path) -> anyhow::Result<()> {
    let parent = to.parent().context("blob path has no parent")?;
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    std::fs::File::open(from)?
        .sync_all()
        .with_context(|| format!("syncing {}", from.display()))?;
    std::fs::rename(from, to)
        .with_context(|| format!("moving {} to {}", from.display(), to.display()))?;
    sync_dir(parent).with_context(|| format!("syncing {}", parent.display()))?;
    Ok(())
}

impl BlobStore for LocalBlobs {
    fn put_file<'a>(&'a self, key: &'a str, file: &'a Path) -> BoxFuture<'a, anyhow::Result<()>> {
        Box::pin(async move {
            let target = self.path_of(key)?;
            let from = file.to_path_buf();
            tokio::task::spawn_blocking(move || move_into_place(&from, &target)).await?
        })
    }

    fn put_bytes<'a>(&'a self, key: &'a str, bytes: Vec<u8>) -> BoxFuture<'a, anyhow::Result<()>> {
        Box::pin(async move {
            let target = self.path_of(key)?;
            let temp = self
                .staging
                .join(format!("put-{}", crate::ids::random_text(16)?));
            tokio::task::spawn_blocking(move || {
                let written = std::fs::write(&temp, &bytes)
                    .with_context(|| format!("writing {}", temp.display()))
                    .and_then(|()| move_into_place(&temp, &target));
                if written.is_err() {
                    // A full disk leaves a partial temp file: it goes at once, not at the
                    // janitor's next round.
                    let _ignored = std::fs::remove_file(&temp);
                }
                written
            })
            .await?
        })
    }

    fn get<'a>(&'a self, key: &'a str) -> BoxFuture<'a, anyhow::Result<Option<Vec<u8>>>> {
        Box::pin(async move {
            let path = self.path_of(key)?;
            match tokio::fs::read(&path).await {
                Ok(bytes) => Ok(Some(bytes)),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
                Err(e) => Err(e).with_context(|| format!("reading blob {key}")),
            }
        })
    }

    fn delete<'a>(&'a self, key: &'a str) -> BoxFuture<'a, anyhow::Result<()>> {
        Box::pin(async move {
            let path = self.path_of(key)?;
            match tokio::fs::remove_file(&path).await {
                Ok(()) => Ok(()),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
                Err(e) => Err(e).with_context(|| format!("deleting blob {key}")),
            }
        })
    }

    fn staging_dir(&self) -> &Path {
        &self.staging
    }

    fn list<'a>(
        &'a self,
        prefix: &'a str,
    ) -> BoxFuture<'a, anyhow::Result<Vec<(String, SystemTime)>>> {
        Box::pin(async move {
            let folder = self.path_of(prefix.trim_end_matches('/'))?;
            let mut entries = match tokio::fs::read_dir(&folder).await {
                Ok(entries) => entries,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
                Err(e) => return Err(e).with_context(|| format!("listing blobs {prefix}")),
            };
            let mut found = Vec::new();
            while let Some(entry) = entries.next_entry().await? {
                let metadata = entry.metadata().await?;
                // Temporary files of writes in progress start with a dot: not blobs yet.
                let name = entry.file_name().to_string_lossy().into_owned();
                if metadata.is_file() && !name.starts_with('.') {
                    found.push((
                        format!("{}/{name}", prefix.trim_end_matches('/')),
                        metadata.modified()?,
                    ));
                }
            }
            Ok(found)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn put_get_delete_and_unsafe_keys() {
        let dir = std::env::temp_dir().join(format!("xrcal-blobs-{}", std::process::id()));
        let blobs = LocalBlobs::open(&dir).unwrap();
        blobs
            .put_bytes("meshes/a.glb", b"glb".to_vec())
            .await
            .unwrap();
        assert_eq!(
            blobs.get("meshes/a.glb").await.unwrap().as_deref(),
            Some(&b"glb"[..])
        );
        let staged = blobs.staging_dir().join("upload");
        std::fs::write(&staged, b"scan").unwrap();
        blobs.put_file("scans/s.mcap", &staged).await.unwrap();
        assert!(!staged.exists());
        assert_eq!(
            blobs.get("scans/s.mcap").await.unwrap().as_deref(),
            Some(&b"scan"[..])
        );
        blobs.delete("scans/s.mcap").await.unwrap();
        assert_eq!(blobs.get("scans/s.mcap").await.unwrap(), None);
        for key in ["../x", "/abs", "a/../b", ".staging/x", ""] {
            assert!(blobs.get(key).await.is_err(), "{key}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
