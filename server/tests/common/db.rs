//! Fresh databases for tests, on both backends.
//!
//! [`backend_tests!`](crate::backend_tests) turns `async fn name(db: &TestDb) -> anyhow::Result<()>`
//! into two tests, `sqlite::name` and `postgres::name`, each on its own new database that is
//! removed afterwards (also when the test fails):
//! - SQLite: a file in a new folder under `CARGO_TARGET_TMPDIR`;
//! - PostgreSQL: `CREATE DATABASE xrcal_t_<unix secs>_<pid>_<n>` on the server at
//!   `XRCAL_TEST_POSTGRES` (default `postgres://postgres@127.0.0.1:5432/postgres`, trust auth),
//!   dropped with `WITH (FORCE)` when the [`TestDb`] drops. Test databases older than an hour
//!   (left by killed runs) are dropped when the first test of a process starts.
//!
//! PostgreSQL is part of the required test environment: when it is unreachable the postgres
//! tests fail with a message, unless `XRCAL_SKIP_POSTGRES=1` (they then pass after printing SKIP).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use sqlx::{Connection as _, Executor as _, Row as _};
use xrcal_server::storage::{Backend, Store};

/// The PostgreSQL server tests use unless `XRCAL_TEST_POSTGRES` names another.
pub const DEFAULT_TEST_POSTGRES: &str = "postgres://postgres@127.0.0.1:5432/postgres";

/// Test databases are named `xrcal_t_…`; nothing else is ever dropped.
const TEST_DB_PREFIX: &str = "xrcal_t_";

/// Test databases older than this are leftovers of killed runs.
const STALE_AFTER: Duration = Duration::from_secs(3600);

static NEXT_ID: AtomicU64 = AtomicU64::new(0);
static CLEANED_STALE: AtomicBool = AtomicBool::new(false);

/// Generates `sqlite::NAME` and `postgres::NAME` tests for each
/// `async fn NAME(db: &TestDb) -> anyhow::Result<()>` in the calling file.
#[macro_export]
macro_rules! backend_tests {
    ($($name:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
                async fn $name() {
                    $crate::common::db::run_on(
                        ::xrcal_server::storage::Backend::Sqlite,
                        stringify!($name),
                        super::$name,
                    )
                    .await;
                }
            )*
        }
        mod postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
                async fn $name() {
                    $crate::common::db::run_on(
                        ::xrcal_server::storage::Backend::Postgres,
                        stringify!($name),
                        super::$name,
                    )
                    .await;
                }
            )*
        }
    };
}

/// Runs `test` on a fresh database of `backend`, then removes the database. Panics (fails the
/// test) when the test returns an error or the database cannot be made.
pub async fn run_on<F>(backend: Backend, name: &str, test: F)
where
    F: AsyncFnOnce(&TestDb) -> anyhow::Result<()>,
{
    let Some(db) = TestDb::create(backend, name).await else {
        return;
    };
    let started = std::time::Instant::now();
    let outcome = test(&db).await;
    eprintln!(
        "{backend}::{name}: {:.0} ms",
        started.elapsed().as_secs_f64() * 1000.0
    );
    drop(db);
    if let Err(error) = outcome {
        panic!("{backend}::{name} failed: {error:#}");
    }
}

/// A database that exists for one test.
pub struct TestDb {
    /// Which backend.
    pub backend: Backend,
    /// Its URL, for [`Store::connect`] (e.g. to reconnect).
    pub url: String,
    cleanup: Cleanup,
}

enum Cleanup {
    Folder(PathBuf),
    PgDatabase { admin_url: String, name: String },
}

impl TestDb {
    /// A new empty database, or `None` when PostgreSQL tests are skipped.
    pub async fn create(backend: Backend, name: &str) -> Option<TestDb> {
        let n = NEXT_ID.fetch_add(1, Ordering::Relaxed);
        match backend {
            Backend::Sqlite => {
                let folder = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
                    .join(format!("storage-{name}-{}-{n}", std::process::id()));
                let _ = std::fs::remove_dir_all(&folder);
                let url = format!("sqlite://{}", folder.join("xrcal.db").display());
                Some(TestDb {
                    backend,
                    url,
                    cleanup: Cleanup::Folder(folder),
                })
            }
            Backend::Postgres => {
                if std::env::var("XRCAL_SKIP_POSTGRES").is_ok_and(|v| v == "1") {
                    eprintln!("SKIP: postgres::{name} (XRCAL_SKIP_POSTGRES=1)");
                    return None;
                }
                let admin_url = std::env::var("XRCAL_TEST_POSTGRES")
                    .unwrap_or_else(|_| DEFAULT_TEST_POSTGRES.to_owned());
                let mut admin = match sqlx::PgConnection::connect(&admin_url).await {
                    Ok(conn) => conn,
                    Err(error) => panic!(
                        "PostgreSQL is not reachable at {admin_url} ({error}). The storage tests \
                         need it: start it (trust auth for user postgres), point \
                         XRCAL_TEST_POSTGRES at another server, or set XRCAL_SKIP_POSTGRES=1 to \
                         skip the postgres tests"
                    ),
                };
                if !CLEANED_STALE.swap(true, Ordering::SeqCst) {
                    drop_stale_databases(&mut admin).await;
                }
                let secs = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                let db_name = format!("{TEST_DB_PREFIX}{secs}_{}_{n}", std::process::id());
                admin
                    .execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {db_name}")))
                    .await
                    .unwrap_or_else(|e| panic!("creating test database {db_name}: {e}"));
                let _ = admin.close().await;
                Some(TestDb {
                    backend,
                    url: with_database(&admin_url, &db_name),
                    cleanup: Cleanup::PgDatabase {
                        admin_url,
                        name: db_name,
                    },
                })
            }
        }
    }

    /// Connects a [`Store`] (running the migrations).
    pub async fn store(&self) -> Store {
        Store::connect(&self.url)
            .await
            .unwrap_or_else(|e| panic!("connecting to {}: {e:#}", self.url))
    }

    /// The SQLite file, for checks of what is on disk.
    pub fn sqlite_path(&self) -> Option<PathBuf> {
        match &self.cleanup {
            Cleanup::Folder(folder) => Some(folder.join("xrcal.db")),
            Cleanup::PgDatabase { .. } => None,
        }
    }
}

impl Drop for TestDb {
    fn drop(&mut self) {
        match &self.cleanup {
            Cleanup::Folder(folder) => {
                if let Err(e) = std::fs::remove_dir_all(folder)
                    && e.kind() != std::io::ErrorKind::NotFound
                {
                    eprintln!("removing test folder {}: {e}", folder.display());
                }
            }
            Cleanup::PgDatabase { admin_url, name } => {
                // Drop may run inside the test's runtime (or while it unwinds), where no other
                // runtime may block: drop the database from a thread of its own.
                let (admin_url, name) = (admin_url.clone(), name.clone());
                let dropped = std::thread::spawn(move || {
                    let runtime = tokio::runtime::Builder::new_current_thread()
                        .enable_all()
                        .build()
                        .map_err(|e| e.to_string())?;
                    runtime.block_on(async {
                        let mut admin = sqlx::PgConnection::connect(&admin_url)
                            .await
                            .map_err(|e| e.to_string())?;
                        admin
                            .execute(sqlx::AssertSqlSafe(format!(
                                "DROP DATABASE IF EXISTS {name} WITH (FORCE)"
                            )))
                            .await
                            .map_err(|e| format!("dropping test database {name}: {e}"))?;
                        let _ = admin.close().await;
                        Ok::<(), String>(())
                    })
                })
                .join();
                match dropped {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => eprintln!("{e}"),
                    Err(_) => eprintln!("the thread dropping a test database panicked"),
                }
            }
        }
    }
}

/// Drops `xrcal_t_<secs>_…` databases made more than [`STALE_AFTER`] ago.
async fn drop_stale_databases(admin: &mut sqlx::PgConnection) {
    let now_secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let rows = match sqlx::query("SELECT datname FROM pg_database WHERE datname LIKE 'xrcal_t_%'")
        .fetch_all(&mut *admin)
        .await
    {
        Ok(rows) => rows,
        Err(e) => {
            eprintln!("listing stale test databases: {e}");
            return;
        }
    };
    for row in rows {
        let Ok(name) = row.try_get::<String, _>("datname") else {
            continue;
        };
        let created_secs = name
            .strip_prefix(TEST_DB_PREFIX)
            .and_then(|rest| rest.split('_').next())
            .and_then(|secs| secs.parse::<u64>().ok());
        let is_stale =
            created_secs.is_some_and(|secs| now_secs.saturating_sub(secs) > STALE_AFTER.as_secs());
        // Only names this module makes: letters, digits and underscores.
        let is_plain = name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if is_stale && is_plain {
            let drop = format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)");
            if let Err(e) = admin.execute(sqlx::AssertSqlSafe(drop)).await {
                eprintln!("dropping stale test database {name}: {e}");
            }
        }
    }
}

/// `url` with its database name replaced by `name`.
fn with_database(url: &str, name: &str) -> String {
    let (base, query) = match url.split_once('?') {
        Some((base, query)) => (base, Some(query)),
        None => (url, None),
    };
    let authority_start = base.find("://").map_or(0, |i| i + 3);
    let server = match base[authority_start..].find('/') {
        Some(slash) => &base[..authority_start + slash],
        None => base,
    };
    match query {
        Some(query) => format!("{server}/{name}?{query}"),
        None => format!("{server}/{name}"),
    }
}
