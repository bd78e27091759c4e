//! `xrcal serve [--listen ADDR] [--database URL] [--blobs URL] [--demo]`.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;

use super::Failure;
use crate::budget::MemoryBudget;
use crate::config::ServiceConfig;
use crate::http::app;
use crate::http::listener::{ConnectionLimits, serve as serve_http};
use crate::metrics::{Metrics, RateLimiter};
use crate::notify::Notifier;
use crate::service::AppState;
use crate::storage::{Store, redact_url};

#[derive(Debug, clap::Args)]
pub(crate) struct ServeArgs {
    /// Address to listen on (default 127.0.0.1:8080, or XRCAL_LISTEN).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// sqlite://PATH or postgres://… (default sqlite://xrcal-data/xrcal.db, or XRCAL_DATABASE_URL).
    #[arg(long)]
    database: Option<String>,
    /// file://PATH (default file://xrcal-data/blobs, or XRCAL_BLOBS_URL).
    #[arg(long)]
    blobs: Option<String>,
    /// Add a synthetic scan as a ready job and print a staff and a vehicle token.
    #[arg(long)]
    demo: bool,
}

/// Builds the shared state: database (migrated), blobs, notifier, metrics.
pub async fn build_state(config: ServiceConfig) -> anyhow::Result<AppState> {
    let store = Store::connect(&config.storage.database_url)
        .await
        .with_context(|| {
            format!(
                "opening the database {}",
                redact_url(&config.storage.database_url)
            )
        })?;
    let blobs = crate::blobs::open(&config.storage.blobs_url)?;
    let upload_limiter = Arc::new(RateLimiter::new(
        config.upload.per_minute,
        config.upload.burst,
    ));
    let scan_memory = MemoryBudget::new(config.memory.scan_budget_bytes);
    Ok(AppState {
        store,
        blobs,
        scan_memory,
        config: Arc::new(config),
        notifier: Notifier::new(),
        metrics: Arc::new(Metrics::default()),
        upload_limiter,
        sessions: Arc::default(),
    })
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! { () = ctrl_c => {}, () = terminate => {} }
    tracing::info!("shutting down");
}

async fn serve(args: &ServeArgs) -> anyhow::Result<()> {
    let config = ServiceConfig::from_env(args.listen, args.database.clone(), args.blobs.clone())?;
    let listen = config.http.listen;
    let state = build_state(config).await?;
    // Before serving: nothing of this process is in flight yet.
    crate::janitor::sweep(&state)
        .await
        .context("removing what interrupted uploads left")?;
    crate::janitor::spawn_periodic(state.clone());
    state.notifier.spawn_database_listener(state.store.clone());
    crate::worker::spawn_workers(&state);
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .with_context(|| format!("binding {listen}"))?;
    let local = listener.local_addr()?;
    tracing::info!(database = %redact_url(&state.config.storage.database_url), blobs = %state.config.storage.blobs_url, "xrcal serving on http://{local}");
    let limits = ConnectionLimits::of(&state.config.http);
    let server = serve_http(listener, app(state.clone()), limits, shutdown_signal());
    let serving = tokio::spawn(server);
    if args.demo {
        let demo = crate::demo::prepare(&state).await?;
        println!("xrcal demo is ready");
        println!("  staff token:   {}", demo.staff.secret);
        println!(
            "  vehicle token: {} (vehicle {})",
            demo.vehicle.secret,
            crate::demo::DEMO_VEHICLE
        );
        println!(
            "  open: http://{local}/calibrate.html?job={}#token={}",
            demo.job_id, demo.staff.secret
        );
    }
    println!("xrcal listening on http://{local}");
    serving.await??;
    Ok(())
}

/// Logs as JSON when `XRCAL_LOG_FORMAT=json`, else as text; filter with `RUST_LOG`.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn,tower_http=info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let result = if std::env::var("XRCAL_LOG_FORMAT").as_deref() == Ok("json") {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
    if result.is_err() {
        eprintln!("logging was already initialised");
    }
}

pub(crate) fn run(args: &ServeArgs) -> Result<(), Failure> {
    init_logging();
    let runtime =
        tokio::runtime::Runtime::new().map_err(|e| Failure::internal(&e.into(), false))?;
    runtime
        .block_on(serve(args))
        .map_err(|e| Failure::internal(&e, false))
}
