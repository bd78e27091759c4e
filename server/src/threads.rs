//! Threads for the pure crate's independent work ([`xrcal_shared::refine::Parallel`]): `shared`
//! starts none itself, so the server lends it these.

use std::sync::atomic::{AtomicUsize, Ordering};

use xrcal_shared::refine::Parallel;

/// Up to `max` scoped threads (at least one), each taking the next piece until none is left.
#[derive(Debug, Clone, Copy)]
pub struct Threads {
    max: usize,
}

impl Threads {
    /// As many as the machine has cores.
    pub fn per_core() -> Self {
        Self {
            max: std::thread::available_parallelism().map_or(1, std::num::NonZero::get),
        }
    }
}

impl Parallel for Threads {
    fn run(&self, count: usize, work: &(dyn Fn(usize) + Sync)) {
        let threads = self.max.clamp(1, count.max(1));
        if threads == 1 {
            (0..count).for_each(work);
            return;
        }
        let next = AtomicUsize::new(0);
        std::thread::scope(|scope| {
            for _ in 0..threads {
                scope.spawn(|| {
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        if k >= count {
                            break;
                        }
                        work(k);
                    }
                });
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    #[test]
    fn every_piece_runs_exactly_once() {
        let seen = Mutex::new(Vec::new());
        Threads { max: 3 }.run(10, &|k| {
            if let Ok(mut seen) = seen.lock() {
                seen.push(k);
            }
        });
        let mut seen = seen.into_inner().unwrap_or_default();
        seen.sort_unstable();
        assert_eq!(seen, (0..10).collect::<Vec<_>>());
    }
}
