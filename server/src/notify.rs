//! Wake-ups inside one process (a job changed, work was queued), fed on PostgreSQL also by
//! `LISTEN/NOTIFY` so every replica's long-polls and workers wake for changes made elsewhere.

use std::sync::Arc;

use tokio::sync::{Notify, broadcast};

use crate::storage::{Notification, Store};

/// In-process notifications.
#[derive(Debug, Clone)]
pub struct Notifier {
    jobs: broadcast::Sender<String>,
    work: Arc<Notify>,
}

impl Default for Notifier {
    fn default() -> Self {
        Self::new()
    }
}

impl Notifier {
    /// A notifier with room for a burst of job changes per subscriber.
    pub fn new() -> Self {
        Self {
            jobs: broadcast::channel(1024).0,
            work: Arc::new(Notify::new()),
        }
    }

    /// A job's status or result changed.
    pub fn job_changed(&self, job_id: &str) {
        // No receiver is fine: nobody is waiting.
        let _no_receivers = self.jobs.send(job_id.to_owned());
    }

    /// Subscribes to job changes; subscribe *before* checking the state you wait for.
    pub fn subscribe_jobs(&self) -> broadcast::Receiver<String> {
        self.jobs.subscribe()
    }

    /// Work was queued.
    pub fn work_added(&self) {
        self.work.notify_waiters();
        self.work.notify_one();
    }

    /// The handle workers wait on.
    pub fn work(&self) -> Arc<Notify> {
        Arc::clone(&self.work)
    }

    /// On PostgreSQL, forwards `LISTEN` notifications into this notifier until the process
    /// ends, reconnecting after errors. On SQLite, there is nothing to listen to.
    pub fn spawn_database_listener(&self, store: Store) {
        let notifier = self.clone();
        tokio::spawn(async move {
            loop {
                let events = match store.subscribe().await {
                    Ok(Some(events)) => events,
                    Ok(None) => return,
                    Err(e) => {
                        tracing::warn!(error = format!("{e:#}"), "LISTEN failed; retrying in 2 s");
                        tokio::time::sleep(std::time::Duration::from_secs(2)).await;
                        continue;
                    }
                };
                let mut events = events;
                // A reconnect may have missed notifications: wake everyone to re-check.
                notifier.work_added();
                loop {
                    match events.next().await {
                        Ok(Notification::Work) => notifier.work_added(),
                        Ok(Notification::Job(id)) => notifier.job_changed(&id),
                        Ok(Notification::Reconnected) => {
                            notifier.work_added();
                            notifier.job_changed("*");
                        }
                        Err(e) => {
                            tracing::warn!(
                                error = format!("{e:#}"),
                                "LISTEN connection lost; reconnecting"
                            );
                            break;
                        }
                    }
                }
            }
        });
    }
}
