//! Load benchmark: many vehicles upload KITTI-size scans at once while a poller reads job
//! status; reports throughput, latencies, the server's peak memory and the queue backlog.
//!
//! ```text
//! cargo build --release -p xrcal-server
//! cargo run --release -p xrcal-server --example load -- [--vehicles 50] [--seconds 30] [--scan PATH]
//! ```
//!
//! By default it starts `xrcal serve` (the release binary beside this example's target folder,
//! or `--binary PATH`) on a fresh SQLite database in a temporary folder with `XRCAL_WORKERS=1`
//! and the upload rate limit lifted, and kills it at the end. With `--server URL --database URL`
//! it loads a running server instead (the tokens are made in that database; pass `--pid` to
//! report its memory). The scan is `../shared/data/kitti/training_000003/scan.mcap` (relative to
//! the workspace) unless `--scan` names another; without it, a synthetic HDL-64 scan.
//!
//! Targets: `GET /jobs/{id}` p99 ≤ 50 ms; peak RSS (VmHWM) ≤ 300 MiB + 3 × the bytes of the
//! scans in flight (one per vehicle). Meshing runs on one worker and cannot keep up with dozens
//! of uploaders on a small machine: the backlog at the end says by how much.

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use clap::Parser;
use serde_json::{Value, json};
use xrcal_server::mcap_write::{ChunkCompression, write_mcap};
use xrcal_server::storage::{Role, Store};
use xrcal_shared::synth::{LidarPreset, SynthOptions, synthesize};

#[derive(Debug, Parser)]
#[command(about = "Upload load benchmark for xrcal serve")]
struct Args {
    /// Concurrent vehicles, each uploading in a loop.
    #[arg(long, default_value_t = 50)]
    vehicles: usize,
    /// How long to upload.
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
    /// The scan to upload (default: the KITTI scan in ../shared/data, else a synthetic HDL-64).
    #[arg(long)]
    scan: Option<PathBuf>,
    /// Load a running server instead of starting one (needs --database).
    #[arg(long, requires = "database")]
    server: Option<String>,
    /// The running server's database, where the tokens are made.
    #[arg(long)]
    database: Option<String>,
    /// The running server's process id, to report its memory.
    #[arg(long)]
    pid: Option<u32>,
    /// The `xrcal` binary to start (default: target/release/xrcal).
    #[arg(long)]
    binary: Option<PathBuf>,
    /// Keep the temporary folder (database, blobs, server logs).
    #[arg(long)]
    keep: bool,
}

/// A started `xrcal serve`, killed when dropped.
struct Served {
    child: Child,
    base: String,
    folder: PathBuf,
    keep: bool,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if self.keep {
            eprintln!("kept {}", self.folder.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.folder);
        }
    }
}

fn default_binary() -> PathBuf {
    // This example runs from TARGET/release/examples/load; the server is TARGET/release/xrcal.
    std::env::current_exe()
        .ok()
        .and_then(|exe| Some(exe.parent()?.parent()?.join("xrcal")))
        .filter(|p| p.is_file())
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/release/xrcal"))
}

async fn start_server(
    binary: &Path,
    database_url: &str,
    folder: &Path,
    keep: bool,
) -> anyhow::Result<Served> {
    if !binary.is_file() {
        bail!(
            "{} is missing: build it first with `cargo build --release -p xrcal-server`, or pass --binary",
            binary.display()
        );
    }
    let stdout_path = folder.join("server.stdout");
    let stderr_path = folder.join("server.stderr");
    let child = Command::new(binary)
        .arg("serve")
        .args(["--listen", "127.0.0.1:0", "--database", database_url])
        .arg("--blobs")
        .arg(format!("file://{}", folder.join("blobs").display()))
        .current_dir(folder)
        .env("XRCAL_WORKERS", "1")
        .env("XRCAL_UPLOADS_PER_MINUTE", "1000000")
        .env("XRCAL_UPLOAD_BURST", "100000")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&stdout_path)?)
        .stderr(std::fs::File::create(&stderr_path)?)
        .spawn()
        .with_context(|| format!("starting {}", binary.display()))?;
    let mut served = Served {
        child,
        base: String::new(),
        folder: folder.to_path_buf(),
        keep,
    };
    let started = Instant::now();
    while served.base.is_empty() {
        let stdout = std::fs::read_to_string(&stdout_path).unwrap_or_default();
        if let Some(base) = stdout
            .lines()
            .find_map(|l| l.strip_prefix("xrcal listening on "))
        {
            served.base = base.trim().to_owned();
        } else if let Some(status) = served.child.try_wait()? {
            bail!(
                "the server exited ({status}): {}",
                std::fs::read_to_string(&stderr_path).unwrap_or_default()
            );
        } else if started.elapsed() > Duration::from_secs(60) {
            bail!("the server printed no address within 60 s");
        } else {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    Ok(served)
}

/// `VmRSS` and `VmHWM` of a process, bytes.
fn memory_of(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = status.lines().find(|l| l.starts_with(name))?;
        let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kib * 1024)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

fn load_scan(path: Option<&Path>) -> anyhow::Result<(String, Vec<u8>)> {
    let kitti = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/kitti/training_000003/scan.mcap");
    match path {
        Some(p) => Ok((
            p.display().to_string(),
            std::fs::read(p).with_context(|| format!("reading {}", p.display()))?,
        )),
        None if kitti.is_file() => Ok((
            "kitti/training_000003/scan.mcap".to_owned(),
            std::fs::read(&kitti)?,
        )),
        None => {
            let synthetic = synthesize(&SynthOptions::new(LidarPreset::Hdl64, 1));
            let bytes = write_mcap(
                &synthetic.scan,
                1_700_000_000_000_000_000,
                ChunkCompression::Zstd,
                Cursor::new(Vec::new()),
            )?
            .into_inner();
            Ok(("synthetic HDL-64 (seed 1)".to_owned(), bytes))
        }
    }
}

/// The `q` quantile (0..=1) of sorted values, nearest rank.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn sorted(mut values: Vec<f64>) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    values
}

/// A gauge's value in Prometheus text (`name` includes any labels).
fn gauge(metrics: &str, name: &str) -> Option<f64> {
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

#[derive(Default)]
struct Samples {
    upload_ms: Vec<f64>,
    upload_errors: Vec<String>,
    poll_ms: Vec<f64>,
    poll_errors: u64,
    jobs: Vec<String>,
}

/// The tokens the load uses: one staff token, one vehicle token per vehicle.
struct Tokens {
    staff: String,
    vehicles: Vec<String>,
}

async fn issue_tokens(database_url: &str, vehicles: usize) -> anyhow::Result<Tokens> {
    let store = Store::connect(database_url).await?;
    let now = xrcal_server::clock::now_ms();
    let staff =
        xrcal_server::auth::issue_token(&store, Role::Staff, None, Some("load".into()), None, now)
            .await?
            .secret;
    let mut tokens = Vec::new();
    for v in 0..vehicles {
        let id = format!("load-car-{v:03}");
        let token = xrcal_server::auth::issue_token(
            &store,
            Role::Vehicle,
            Some(id.clone()),
            None,
            None,
            now,
        )
        .await?;
        tokens.push(token.secret);
    }
    store.close().await;
    Ok(Tokens {
        staff,
        vehicles: tokens,
    })
}

async fn wait_until_ready(http: &reqwest::Client, base: &str) -> anyhow::Result<()> {
    let started = Instant::now();
    loop {
        if let Ok(r) = http.get(format!("{base}/readyz")).send().await
            && r.status() == 200
        {
            return Ok(());
        }
        if started.elapsed() > Duration::from_secs(60) {
            bail!("{base}/readyz did not answer 200 within 60 s");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Samples the server's RSS every 100 ms until `stop` (VmHWM is read at the end too; sampling
/// also gives the peak VmRSS).
fn spawn_memory_sampler(
    pid: u32,
    stop: Arc<AtomicBool>,
    peak_rss: Arc<AtomicU64>,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        while !stop.load(Ordering::Relaxed) {
            if let Some((rss, _)) = memory_of(pid) {
                peak_rss.fetch_max(rss, Ordering::Relaxed);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
}

/// One vehicle: uploads back to back until `deadline`, each with its own idempotency key.
async fn upload_until(
    http: reqwest::Client,
    base: String,
    (vehicle, token): (usize, String),
    scan: axum::body::Bytes,
    samples: Arc<Mutex<Samples>>,
    deadline: Instant,
) {
    let mut n = 0u64;
    while Instant::now() < deadline {
        n += 1;
        let sent = Instant::now();
        let outcome = http
            .post(format!("{base}/api/v1/scans"))
            .bearer_auth(&token)
            .header("content-type", "application/x-mcap")
            .header("idempotency-key", format!("load-{vehicle}-{n}"))
            .body(scan.clone())
            .send()
            .await;
        let result = match outcome {
            Ok(response) => {
                let status = response.status().as_u16();
                let body: Value = response.json().await.unwrap_or(Value::Null);
                if status == 201 {
                    Ok(body)
                } else {
                    Err(format!("{status} {body}"))
                }
            }
            Err(e) => Err(e.to_string()),
        };
        let ms = sent.elapsed().as_secs_f64() * 1000.0;
        let Ok(mut s) = samples.lock() else { return };
        match result {
            Ok(body) => {
                s.upload_ms.push(ms);
                for job in body["jobs"].as_array().into_iter().flatten() {
                    if let Some(id) = job["job_id"].as_str() {
                        s.jobs.push(id.to_owned());
                    }
                }
            }
            Err(e) => s.upload_errors.push(e),
        }
    }
}

/// The poller: `GET /jobs/{id}` on known jobs, round robin, back to back, until `stop`.
async fn poll_jobs(
    http: reqwest::Client,
    base: String,
    staff: String,
    samples: Arc<Mutex<Samples>>,
    stop: Arc<AtomicBool>,
) {
    let mut next = 0usize;
    while !stop.load(Ordering::Relaxed) {
        let job = samples
            .lock()
            .ok()
            .and_then(|s| (!s.jobs.is_empty()).then(|| s.jobs[next % s.jobs.len()].clone()));
        let Some(job) = job else {
            tokio::time::sleep(Duration::from_millis(10)).await;
            continue;
        };
        next += 1;
        let sent = Instant::now();
        let ok = match http
            .get(format!("{base}/api/v1/jobs/{job}"))
            .bearer_auth(&staff)
            .send()
            .await
        {
            Ok(r) => r.status() == 200 && r.bytes().await.is_ok(),
            Err(_) => false,
        };
        let ms = sent.elapsed().as_secs_f64() * 1000.0;
        if let Ok(mut s) = samples.lock() {
            if ok {
                s.poll_ms.push(ms);
            } else {
                s.poll_errors += 1;
            }
        }
    }
}

/// What the server said at the end.
struct ServerState {
    /// `(VmRSS, VmHWM)` in bytes.
    memory: Option<(u64, u64)>,
    peak_sampled_rss: u64,
    backlog: Option<f64>,
    ready: Option<f64>,
    waiting: Option<f64>,
    meshing: Option<f64>,
    failed: Option<f64>,
}

impl ServerState {
    async fn read(
        http: &reqwest::Client,
        base: &str,
        pid: Option<u32>,
        peak_sampled_rss: u64,
    ) -> anyhow::Result<Self> {
        let metrics = http
            .get(format!("{base}/metrics"))
            .send()
            .await?
            .text()
            .await?;
        Ok(Self {
            memory: pid.and_then(memory_of),
            peak_sampled_rss,
            backlog: gauge(&metrics, "xrcal_queue_depth"),
            ready: gauge(&metrics, "xrcal_jobs{status=\"ready\"}"),
            waiting: gauge(&metrics, "xrcal_jobs{status=\"received\"}"),
            meshing: gauge(&metrics, "xrcal_jobs{status=\"meshing\"}"),
            failed: gauge(&metrics, "xrcal_jobs{status=\"failed\"}"),
        })
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let (scan_name, scan) = load_scan(args.scan.as_deref())?;
    // Cheap to clone for each request body.
    let scan = axum::body::Bytes::from(scan);

    // The server and the tokens.
    let folder = std::env::temp_dir().join(format!("xrcal-load-{}", std::process::id()));
    let (database_url, served) = match (&args.server, &args.database) {
        (Some(_), Some(database)) => (database.clone(), None),
        _ => {
            let _ = std::fs::remove_dir_all(&folder);
            std::fs::create_dir_all(&folder)?;
            (
                format!("sqlite://{}", folder.join("xrcal.db").display()),
                Some(()),
            )
        }
    };
    let tokens = issue_tokens(&database_url, args.vehicles).await?;
    let served = match served {
        Some(()) => Some(
            start_server(
                &args.binary.clone().unwrap_or_else(default_binary),
                &database_url,
                &folder,
                args.keep,
            )
            .await?,
        ),
        None => None,
    };
    let base = match (&served, &args.server) {
        (Some(s), _) => s.base.clone(),
        (None, Some(url)) => url.trim_end_matches('/').to_owned(),
        (None, None) => bail!("no server"),
    };
    let pid = served.as_ref().map(|s| s.child.id()).or(args.pid);
    let http = reqwest::Client::builder()
        .timeout(Duration::from_secs(300))
        .pool_max_idle_per_host(args.vehicles + 8)
        .build()?;
    wait_until_ready(&http, &base).await?;
    eprintln!(
        "load: {} vehicles × {scan_name} ({:.2} MiB) for {} s against {base}",
        args.vehicles,
        scan.len() as f64 / 1048576.0,
        args.seconds
    );

    let samples = Arc::new(Mutex::new(Samples::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let peak_rss = Arc::new(AtomicU64::new(0));
    let run_started = Instant::now();
    let deadline = run_started + Duration::from_secs_f64(args.seconds);
    let sampler = pid.map(|pid| spawn_memory_sampler(pid, stop.clone(), peak_rss.clone()));
    let mut uploaders = tokio::task::JoinSet::new();
    for vehicle in tokens.vehicles.into_iter().enumerate() {
        uploaders.spawn(upload_until(
            http.clone(),
            base.clone(),
            vehicle,
            scan.clone(),
            samples.clone(),
            deadline,
        ));
    }
    let poller = tokio::spawn(poll_jobs(
        http.clone(),
        base.clone(),
        tokens.staff,
        samples.clone(),
        stop.clone(),
    ));

    while uploaders.join_next().await.is_some() {}
    let upload_seconds = run_started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let _ = poller.await;
    if let Some(sampler) = sampler {
        let _ = sampler.await;
    }
    let server = ServerState::read(&http, &base, pid, peak_rss.load(Ordering::Relaxed)).await?;
    drop(served);
    let samples = std::mem::take(&mut *samples.lock().map_err(|_| anyhow::anyhow!("poisoned"))?);
    report(
        &args,
        &scan_name,
        scan.len(),
        upload_seconds,
        samples,
        &server,
    );
    Ok(())
}

/// Prints the table and the JSON line.
fn report(
    args: &Args,
    scan_name: &str,
    scan_bytes: usize,
    upload_seconds: f64,
    s: Samples,
    server: &ServerState,
) {
    let uploads = s.upload_ms.len();
    let upload = sorted(s.upload_ms);
    let poll = sorted(s.poll_ms);
    let mib = |b: u64| b as f64 / 1048576.0;
    let in_flight_bytes = (args.vehicles * scan_bytes) as u64;
    let rss_target = 300.0 + 3.0 * mib(in_flight_bytes);
    let hwm = server.memory.map(|(_, hwm)| mib(hwm));
    let per_second = uploads as f64 / upload_seconds;
    let (p50, p99) = (quantile(&upload, 0.5), quantile(&upload, 0.99));
    let (g50, g99) = (quantile(&poll, 0.5), quantile(&poll, 0.99));

    println!(
        "xrcal load: {} vehicles, {scan_name} ({:.2} MiB), {upload_seconds:.1} s",
        args.vehicles,
        mib(scan_bytes as u64)
    );
    println!("| measure | value | target |");
    println!("| --- | --- | --- |");
    println!(
        "| uploads (201) | {uploads} ({per_second:.2}/s, {:.1} MiB/s) | |",
        per_second * mib(scan_bytes as u64)
    );
    println!("| upload errors | {} | 0 |", s.upload_errors.len());
    println!("| upload latency p50 / p99 | {p50:.0} / {p99:.0} ms | |");
    println!(
        "| GET /jobs/{{id}} p50 / p99 ({} requests, {} errors) | {g50:.1} / {g99:.1} ms | p99 ≤ 50 ms |",
        poll.len(),
        s.poll_errors
    );
    match hwm {
        Some(hwm) => println!(
            "| server peak RSS (VmHWM) | {hwm:.0} MiB | ≤ {rss_target:.0} MiB (300 + 3 × {:.0} MiB in flight) |",
            mib(in_flight_bytes)
        ),
        None => println!("| server peak RSS (VmHWM) | unknown (pass --pid) | |"),
    }
    println!(
        "| queue backlog at the end | {} work items ({} jobs received, {} meshing, {} ready, {} failed) | meshing (1 worker) is slower than the uploads |",
        fmt(server.backlog),
        fmt(server.waiting),
        fmt(server.meshing),
        fmt(server.ready),
        fmt(server.failed)
    );
    if let Some(first) = s.upload_errors.first() {
        eprintln!("first upload error: {first}");
    }
    let report = json!({
        "vehicles": args.vehicles,
        "scan": scan_name,
        "scan_bytes": scan_bytes,
        "seconds": upload_seconds,
        "uploads": uploads,
        "uploads_per_second": per_second,
        "upload_errors": s.upload_errors.len(),
        "upload_ms": {"p50": p50, "p99": p99},
        "get_job_requests": poll.len(),
        "get_job_errors": s.poll_errors,
        "get_job_ms": {"p50": g50, "p99": g99},
        "get_job_p99_target_ms": 50,
        "peak_rss_mib": hwm,
        "peak_sampled_rss_mib": mib(server.peak_sampled_rss),
        "peak_rss_target_mib": rss_target,
        "queue_backlog": server.backlog,
        "jobs": {"received": server.waiting, "meshing": server.meshing, "ready": server.ready, "failed": server.failed},
    });
    println!("{report}");
}

fn fmt(value: Option<f64>) -> String {
    value.map_or_else(|| "?".to_owned(), |v| format!("{v:.0}"))
}
