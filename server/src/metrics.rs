//! Prometheus text metrics: requests, upload bytes, queue wait; jobs by state are read from the
//! database at scrape time so every replica reports the same truth.

use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use xrcal_shared::protocol::JobStatus;

/// Counters kept in memory by this process.
#[derive(Debug, Default)]
pub struct Metrics {
    requests: Mutex<std::collections::BTreeMap<(String, u16), u64>>,
    upload_bytes: AtomicU64,
    uploads: AtomicU64,
    queue_wait_ms_sum: AtomicU64,
    queue_wait_count: AtomicU64,
    work_done: AtomicU64,
    work_failed: AtomicU64,
}

impl Metrics {
    /// Counts a finished request by route template and status.
    pub fn record_request(&self, route: &str, status: u16) {
        if let Ok(mut requests) = self.requests.lock() {
            *requests.entry((route.to_owned(), status)).or_default() += 1;
        }
    }

    /// Counts an accepted upload.
    pub fn record_upload(&self, bytes: u64) {
        self.upload_bytes.fetch_add(bytes, Ordering::Relaxed);
        self.uploads.fetch_add(1, Ordering::Relaxed);
    }

    /// How long a work item waited in the queue before a worker took it.
    pub fn record_queue_wait(&self, wait_ms: u64) {
        self.queue_wait_ms_sum.fetch_add(wait_ms, Ordering::Relaxed);
        self.queue_wait_count.fetch_add(1, Ordering::Relaxed);
    }

    /// A work item finished or failed.
    pub fn record_work(&self, succeeded: bool) {
        if succeeded {
            &self.work_done
        } else {
            &self.work_failed
        }
        .fetch_add(1, Ordering::Relaxed);
    }

    /// The Prometheus text exposition.
    pub fn render(&self, jobs_by_status: &[(JobStatus, i64)], queue_depth: i64) -> String {
        let mut out = String::new();
        out.push_str("# HELP xrcal_http_requests_total HTTP requests by route and status.\n");
        out.push_str("# TYPE xrcal_http_requests_total counter\n");
        if let Ok(requests) = self.requests.lock() {
            for ((route, status), count) in requests.iter() {
                let _ = writeln!(
                    out,
                    "xrcal_http_requests_total{{route=\"{route}\",status=\"{status}\"}} {count}"
                );
            }
        }
        let counter = |out: &mut String, name: &str, help: &str, value: u64| {
            let _ = writeln!(
                out,
                "# HELP {name} {help}\n# TYPE {name} counter\n{name} {value}"
            );
        };
        counter(
            &mut out,
            "xrcal_upload_bytes_total",
            "Bytes of accepted scans.",
            self.upload_bytes.load(Ordering::Relaxed),
        );
        counter(
            &mut out,
            "xrcal_uploads_total",
            "Accepted scans.",
            self.uploads.load(Ordering::Relaxed),
        );
        counter(
            &mut out,
            "xrcal_work_done_total",
            "Work items completed.",
            self.work_done.load(Ordering::Relaxed),
        );
        counter(
            &mut out,
            "xrcal_work_failed_total",
            "Work item attempts that failed.",
            self.work_failed.load(Ordering::Relaxed),
        );
        let _ = writeln!(
            out,
            "# HELP xrcal_queue_wait_seconds Time work waited before a worker took it.\n# TYPE xrcal_queue_wait_seconds summary\n\
             xrcal_queue_wait_seconds_sum {:.3}\nxrcal_queue_wait_seconds_count {}",
            self.queue_wait_ms_sum.load(Ordering::Relaxed) as f64 / 1e3,
            self.queue_wait_count.load(Ordering::Relaxed)
        );
        out.push_str("# HELP xrcal_jobs Jobs by status.\n# TYPE xrcal_jobs gauge\n");
        for status in JobStatus::ALL {
            let count = jobs_by_status
                .iter()
                .find(|(s, _)| *s == status)
                .map_or(0, |(_, c)| *c);
            let _ = writeln!(out, "xrcal_jobs{{status=\"{}\"}} {count}", status.as_str());
        }
        let _ = writeln!(
            out,
            "# HELP xrcal_queue_depth Work items queued or running.\n# TYPE xrcal_queue_depth gauge\nxrcal_queue_depth {queue_depth}"
        );
        out
    }
}

/// Per-token token bucket for uploads.
#[derive(Debug)]
pub struct RateLimiter {
    per_second: f64,
    burst: f64,
    buckets: Mutex<std::collections::HashMap<String, (f64, std::time::Instant)>>,
}

impl RateLimiter {
    /// `per_minute` sustained, `burst` at once.
    pub fn new(per_minute: f64, burst: f64) -> Self {
        Self {
            per_second: per_minute / 60.0,
            burst: burst.max(1.0),
            buckets: Mutex::default(),
        }
    }

    /// Takes one token for `key`, or says how many seconds until one is available.
    pub fn try_take(&self, key: &str) -> Result<(), u64> {
        let now = std::time::Instant::now();
        let Ok(mut buckets) = self.buckets.lock() else {
            return Ok(());
        };
        let (tokens, last) = buckets.entry(key.to_owned()).or_insert((self.burst, now));
        *tokens =
            (*tokens + now.duration_since(*last).as_secs_f64() * self.per_second).min(self.burst);
        *last = now;
        if *tokens >= 1.0 {
            *tokens -= 1.0;
            Ok(())
        } else if self.per_second > 0.0 {
            Err(((1.0 - *tokens) / self.per_second).ceil().max(1.0) as u64)
        } else {
            Err(60)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bucket_allows_the_burst_then_refuses() {
        let limiter = RateLimiter::new(60.0, 3.0);
        for _ in 0..3 {
            assert!(limiter.try_take("a").is_ok());
        }
        assert!(limiter.try_take("a").is_err());
        assert!(limiter.try_take("b").is_ok(), "buckets are per token");
    }

    #[test]
    fn render_lists_every_status() {
        let m = Metrics::default();
        m.record_request("/api/v1/jobs", 200);
        m.record_upload(10);
        let text = m.render(&[(JobStatus::Ready, 2)], 1);
        assert!(text.contains("xrcal_jobs{status=\"ready\"} 2"));
        assert!(text.contains("xrcal_jobs{status=\"failed\"} 0"));
        assert!(text.contains("xrcal_upload_bytes_total 10"));
        assert!(
            text.contains("xrcal_http_requests_total{route=\"/api/v1/jobs\",status=\"200\"} 1")
        );
    }
}
