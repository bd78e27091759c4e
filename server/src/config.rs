//! Service configuration: one small struct per concern, from flags and `XRCAL_*` environment
//! variables (flags win), with embedded defaults that need nothing else on a fresh machine.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// Where the service listens and what it serves.
#[derive(Debug, Clone)]
pub struct HttpConfig {
    /// Listen address.
    pub listen: SocketAddr,
    /// The static web folder (`web/`), when present.
    pub web_dir: Option<PathBuf>,
    /// Longest `?wait=` a result long-poll may ask for.
    pub max_long_poll: Duration,
    /// A connection must send a whole request head within this long, also between the
    /// requests of a keep-alive connection (else it is closed).
    pub header_read_timeout: Duration,
    /// Open connections at most; one more is answered 503 `unavailable` and closed.
    pub max_connections: usize,
    /// Browser origins (`https://host[:port]`) other than the server's own whose pages may
    /// open calibration sessions.
    pub allowed_origins: Vec<String>,
}

/// Where state lives.
#[derive(Debug, Clone)]
pub struct StorageConfig {
    /// `sqlite://…` or `postgres://…`.
    pub database_url: String,
    /// `file://…`.
    pub blobs_url: String,
    /// A scan blob or staged upload without a database row is garbage once it is this old
    /// (an upload cut off between storing its blob and committing its row, by a crash). Long
    /// enough that no upload still in progress, on any replica, is that old.
    pub orphan_age: Duration,
    /// `/readyz` reports `storage_full` while the staging folder's file system has less free.
    pub min_free_bytes: u64,
}

/// Upload limits.
#[derive(Debug, Clone)]
pub struct UploadConfig {
    /// Largest accepted scan, bytes.
    pub max_bytes: u64,
    /// Uploads per minute per token (sustained).
    pub per_minute: f64,
    /// Uploads a token may make in a burst.
    pub burst: f64,
    /// An upload whose body sends nothing for this long is refused (408) and its staging file
    /// removed.
    pub body_idle_timeout: Duration,
    /// After [`Self::body_idle_timeout`] from its start, an upload must have averaged at least
    /// this many bytes per second.
    pub min_bytes_per_sec: f64,
}

/// Memory for work on whole scans.
#[derive(Debug, Clone)]
pub struct MemoryConfig {
    /// Bytes that decoding uploads, meshing, refinements and overlays may hold together on the
    /// heap for their scans ([`crate::budget::MemoryBudget`]); a task waits for its share.
    pub scan_budget_bytes: u64,
}

/// The background work queue.
#[derive(Debug, Clone)]
pub struct QueueConfig {
    /// Worker tasks in this process.
    pub workers: usize,
    /// How long a claimed work item stays leased without a heartbeat.
    pub lease: Duration,
    /// Retries before a job is marked failed.
    pub max_attempts: i32,
    /// First retry delay; doubles each attempt.
    pub retry_base: Duration,
    /// Test-only fault injection: sleep this long inside each meshing run.
    pub fault_mesh_delay: Duration,
}

/// Calibration sessions.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// How long a claim lasts without activity.
    pub claim_lease: Duration,
    /// Open sessions of one job at most, in this process (its holder's tabs and devices).
    pub max_per_job: usize,
    /// Open sessions of one token at most, in this process.
    pub max_per_token: usize,
}

/// Everything `xrcal serve` needs.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// HTTP.
    pub http: HttpConfig,
    /// Database and blobs.
    pub storage: StorageConfig,
    /// Uploads.
    pub upload: UploadConfig,
    /// Work queue.
    pub queue: QueueConfig,
    /// Sessions.
    pub session: SessionConfig,
    /// Memory for work on whole scans.
    pub memory: MemoryConfig,
}

/// Default database URL.
pub const DEFAULT_DATABASE_URL: &str = "sqlite://xrcal-data/xrcal.db";
/// Default blob URL.
pub const DEFAULT_BLOBS_URL: &str = "file://xrcal-data/blobs";
/// Default listen address.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8080";

fn env_parse<T: std::str::FromStr>(name: &str) -> anyhow::Result<Option<T>> {
    match std::env::var(name) {
        Ok(text) => text.trim().parse().map(Some).map_err(|_| {
            anyhow::anyhow!("the environment variable {name}={text:?} is not a valid value")
        }),
        Err(_) => Ok(None),
    }
}

fn env_secs(name: &str, default_secs: f64) -> anyhow::Result<Duration> {
    let secs: f64 = env_parse(name)?.unwrap_or(default_secs);
    if !(secs.is_finite() && secs >= 0.0) {
        anyhow::bail!("{name} must be a non-negative number of seconds");
    }
    Ok(Duration::from_secs_f64(secs))
}

impl ServiceConfig {
    /// Reads the environment, with the given flag values taking precedence.
    pub fn from_env(
        listen: Option<SocketAddr>,
        database_url: Option<String>,
        blobs_url: Option<String>,
    ) -> anyhow::Result<Self> {
        let listen = match listen {
            Some(l) => l,
            None => env_parse("XRCAL_LISTEN")?.unwrap_or_else(|| {
                DEFAULT_LISTEN
                    .parse()
                    .unwrap_or_else(|_| SocketAddr::from(([127, 0, 0, 1], 8080)))
            }),
        };
        let web_dir = std::env::var_os("XRCAL_WEB_DIR")
            .map(PathBuf::from)
            .or_else(|| {
                let candidates = [
                    PathBuf::from("web"),
                    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../web"),
                ];
                candidates
                    .into_iter()
                    .find(|p| p.join("index.html").is_file())
            });
        Ok(Self {
            http: HttpConfig {
                listen,
                web_dir,
                max_long_poll: env_secs("XRCAL_MAX_LONG_POLL_SECS", 60.0)?,
                header_read_timeout: env_secs("XRCAL_HEADER_READ_TIMEOUT_SECS", 10.0)?,
                max_connections: env_parse("XRCAL_MAX_CONNECTIONS")?.unwrap_or(1024),
                allowed_origins: std::env::var("XRCAL_ALLOWED_ORIGINS")
                    .unwrap_or_default()
                    .split(',')
                    .map(|o| o.trim().trim_end_matches('/').to_owned())
                    .filter(|o| !o.is_empty())
                    .collect(),
            },
            storage: StorageConfig {
                database_url: database_url
                    .or_else(|| std::env::var("XRCAL_DATABASE_URL").ok())
                    .unwrap_or_else(|| DEFAULT_DATABASE_URL.to_owned()),
                blobs_url: blobs_url
                    .or_else(|| std::env::var("XRCAL_BLOBS_URL").ok())
                    .unwrap_or_else(|| DEFAULT_BLOBS_URL.to_owned()),
                orphan_age: env_secs("XRCAL_ORPHAN_BLOB_AGE_SECS", 3600.0)?,
                min_free_bytes: env_parse::<u64>("XRCAL_MIN_FREE_DISK_MIB")?
                    .unwrap_or(64)
                    .saturating_mul(1 << 20),
            },
            upload: UploadConfig {
                max_bytes: env_parse("XRCAL_UPLOAD_MAX_BYTES")?.unwrap_or(256 << 20),
                per_minute: env_parse("XRCAL_UPLOADS_PER_MINUTE")?.unwrap_or(60.0),
                burst: env_parse("XRCAL_UPLOAD_BURST")?.unwrap_or(60.0),
                body_idle_timeout: env_secs("XRCAL_UPLOAD_IDLE_SECS", 30.0)?,
                min_bytes_per_sec: env_parse("XRCAL_UPLOAD_MIN_BYTES_PER_SEC")?.unwrap_or(1024.0),
            },
            queue: QueueConfig {
                workers: env_parse("XRCAL_WORKERS")?.unwrap_or(1),
                lease: env_secs("XRCAL_WORK_LEASE_SECS", 30.0)?,
                max_attempts: env_parse("XRCAL_WORK_MAX_ATTEMPTS")?.unwrap_or(5),
                retry_base: env_secs("XRCAL_WORK_RETRY_BASE_SECS", 2.0)?,
                fault_mesh_delay: env_secs("XRCAL_FAULT_MESH_DELAY_SECS", 0.0)?,
            },
            session: SessionConfig {
                claim_lease: env_secs("XRCAL_CLAIM_LEASE_SECS", 15.0 * 60.0)?,
                max_per_job: env_parse("XRCAL_MAX_SESSIONS_PER_JOB")?.unwrap_or(4),
                max_per_token: env_parse("XRCAL_MAX_SESSIONS_PER_TOKEN")?.unwrap_or(16),
            },
            memory: MemoryConfig {
                scan_budget_bytes: env_parse::<u64>("XRCAL_SCAN_MEMORY_MIB")?
                    .unwrap_or(384)
                    .saturating_mul(1 << 20),
            },
        })
    }
}
