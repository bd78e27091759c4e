//! Change notifications between server processes sharing a PostgreSQL database.
//!
//! Writers call `pg_notify` inside their transaction, so a notification is delivered exactly
//! when (and only if) the change commits. SQLite has one process, which notifies in memory, so
//! these are no-ops there.

use anyhow::Context as _;
use sqlx::AnyConnection;
use sqlx::postgres::PgListener;

use super::{Backend, Store};

/// Channel with an empty payload: new work is queued.
const WORK_CHANNEL: &str = "xrcal_work";
/// Channel whose payload is a job id: the job's status, claim or result changed.
const JOB_CHANNEL: &str = "xrcal_job";

/// What a [`JobEvents`] subscriber learns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notification {
    /// New work is queued: try [`Store::claim_work`].
    Work,
    /// This job changed: re-read it.
    Job(String),
    /// The listening connection was lost and is re-established; notifications sent in between
    /// are gone. Re-check everything you wait for (claim work, re-read jobs).
    Reconnected,
}

/// A subscription to the PostgreSQL channels `xrcal_work` and `xrcal_job`, on its own
/// connection.
pub struct JobEvents {
    listener: PgListener,
}

impl std::fmt::Debug for JobEvents {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("JobEvents").finish_non_exhaustive()
    }
}

impl JobEvents {
    /// Waits for the next notification. Meant to be raced against a timer (the polling
    /// fallback) in `tokio::select!`; sqlx buffers partially read messages, so dropping the
    /// future does not corrupt the connection.
    pub async fn next(&mut self) -> anyhow::Result<Notification> {
        loop {
            let received = self
                .listener
                .try_recv()
                .await
                .context("waiting for database notifications")?;
            let Some(notification) = received else {
                return Ok(Notification::Reconnected);
            };
            match notification.channel() {
                WORK_CHANNEL => return Ok(Notification::Work),
                JOB_CHANNEL => return Ok(Notification::Job(notification.payload().to_owned())),
                // Only our two channels are listened to; anything else is ignored.
                _ => {}
            }
        }
    }
}

impl Store {
    /// Subscribes to change notifications: `Some` on PostgreSQL, `None` on SQLite (where the
    /// server is the only process and notifies in memory).
    ///
    /// The subscription is registered (`LISTEN` has run) when this returns. So, to wait for a
    /// condition without missing a wake-up: subscribe first, then query the state, and only if
    /// the condition does not hold wait on [`JobEvents::next`] and query again after each
    /// notification. A change committed after `subscribe` returned is always notified.
    pub async fn subscribe(&self) -> anyhow::Result<Option<JobEvents>> {
        if self.backend != Backend::Postgres {
            return Ok(None);
        }
        let mut listener = PgListener::connect(&self.url)
            .await
            .context("connecting a listener for database notifications")?;
        listener
            .listen_all([WORK_CHANNEL, JOB_CHANNEL])
            .await
            .context("subscribing to database notifications")?;
        Ok(Some(JobEvents { listener }))
    }

    /// Announces new work, when `conn`'s transaction commits.
    pub(super) async fn notify_work(&self, conn: &mut AnyConnection) -> anyhow::Result<()> {
        self.notify(conn, WORK_CHANNEL, "").await
    }

    /// Announces a change of `job_id`, when `conn`'s transaction commits.
    pub(super) async fn notify_job(
        &self,
        conn: &mut AnyConnection,
        job_id: &str,
    ) -> anyhow::Result<()> {
        self.notify(conn, JOB_CHANNEL, job_id).await
    }

    async fn notify(
        &self,
        conn: &mut AnyConnection,
        channel: &str,
        payload: &str,
    ) -> anyhow::Result<()> {
        if self.backend != Backend::Postgres {
            return Ok(());
        }
        sqlx::query("SELECT pg_notify($1, $2)")
            .bind(channel)
            .bind(payload)
            .execute(&mut *conn)
            .await
            .with_context(|| format!("notifying {channel} '{payload}'"))?;
        Ok(())
    }
}
