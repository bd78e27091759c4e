//! The server-wide memory budget for work on whole scans (decoding an upload, meshing,
//! refinement, an overlay): each holds a [`Reservation`] for the bytes it will have on the heap,
//! so N scans at once cannot take more than the budget, whatever N is. A reservation that needs
//! more than is free *waits*, in arrival order; one that already holds bytes may only *try* to
//! grow, because two holders waiting for each other's bytes would never wake.

use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};

/// A budget of bytes shared by every scan-sized task of the process.
#[derive(Debug)]
pub struct MemoryBudget {
    limit_bytes: u64,
    state: Mutex<BudgetState>,
    freed: Condvar,
}

#[derive(Debug, Default)]
struct BudgetState {
    in_use_bytes: u64,
    peak_bytes: u64,
    /// Tickets of waiting reservations: `next_ticket` is handed out, `serving` may go next.
    next_ticket: u64,
    serving: u64,
}

impl MemoryBudget {
    /// A budget of `limit_bytes` (at least 1).
    pub fn new(limit_bytes: u64) -> Arc<Self> {
        Arc::new(Self {
            limit_bytes: limit_bytes.max(1),
            state: Mutex::new(BudgetState::default()),
            freed: Condvar::new(),
        })
    }

    /// The whole budget.
    pub fn limit_bytes(&self) -> u64 {
        self.limit_bytes
    }

    /// Bytes reserved now.
    pub fn in_use_bytes(&self) -> u64 {
        self.lock().in_use_bytes
    }

    /// The most bytes reserved at once since the start.
    pub fn peak_bytes(&self) -> u64 {
        self.lock().peak_bytes
    }

    fn lock(&self) -> MutexGuard<'_, BudgetState> {
        // The state is a few counters, consistent after every statement: a panic elsewhere
        // while it was held leaves it usable.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Blocks until `bytes` are free (at most the whole budget is asked for, so one task always
    /// runs), after every reservation that asked before it; then holds them. Call it from a
    /// blocking thread.
    pub fn reserve(self: &Arc<Self>, bytes: u64) -> Reservation {
        let bytes = bytes.min(self.limit_bytes);
        let mut state = self.lock();
        let ticket = state.next_ticket;
        state.next_ticket += 1;
        while state.serving != ticket || state.in_use_bytes + bytes > self.limit_bytes {
            state = self
                .freed
                .wait(state)
                .unwrap_or_else(PoisonError::into_inner);
        }
        state.serving += 1;
        state.in_use_bytes += bytes;
        state.peak_bytes = state.peak_bytes.max(state.in_use_bytes);
        drop(state);
        // The next in line may fit too.
        self.freed.notify_all();
        Reservation {
            budget: Arc::clone(self),
            bytes,
        }
    }
}

/// Bytes of a [`MemoryBudget`] held until dropped.
#[derive(Debug)]
pub struct Reservation {
    budget: Arc<MemoryBudget>,
    bytes: u64,
}

impl Reservation {
    /// The bytes held.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Holds `bytes` (at most the whole budget) if they are free now; never waits. `false`
    /// leaves the reservation as it was: drop what it covers, and reserve the total afresh.
    pub fn try_grow_to(&mut self, bytes: u64) -> bool {
        let bytes = bytes.min(self.budget.limit_bytes);
        if bytes <= self.bytes {
            return true;
        }
        let mut state = self.budget.lock();
        let others = state.in_use_bytes - self.bytes;
        if others + bytes > self.budget.limit_bytes {
            return false;
        }
        state.in_use_bytes = others + bytes;
        state.peak_bytes = state.peak_bytes.max(state.in_use_bytes);
        self.bytes = bytes;
        true
    }

    /// Gives back all but `bytes`.
    pub fn shrink_to(&mut self, bytes: u64) {
        if bytes >= self.bytes {
            return;
        }
        self.budget.lock().in_use_bytes -= self.bytes - bytes;
        self.bytes = bytes;
        self.budget.freed.notify_all();
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        self.shrink_to(0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_reservation_waits_until_enough_is_given_back() {
        let budget = MemoryBudget::new(100);
        let first = budget.reserve(70);
        let waiting = {
            let budget = Arc::clone(&budget);
            std::thread::spawn(move || budget.reserve(50).bytes())
        };
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(
            budget.in_use_bytes(),
            70,
            "the second must wait: 70 + 50 > 100"
        );
        drop(first);
        assert_eq!(waiting.join().unwrap(), 50);
        assert_eq!(budget.in_use_bytes(), 0);
        assert_eq!(budget.peak_bytes(), 70);
    }

    #[test]
    fn growing_never_waits_and_asks_are_clamped_to_the_budget() {
        let budget = MemoryBudget::new(100);
        let mut a = budget.reserve(40);
        let mut b = budget.reserve(40);
        assert!(!a.try_grow_to(70), "70 + 40 > 100");
        assert_eq!(a.bytes(), 40, "a failed grow leaves it as it was");
        assert!(a.try_grow_to(60));
        b.shrink_to(10);
        assert_eq!(budget.in_use_bytes(), 70);
        drop((a, b));
        let whole = budget.reserve(1 << 40);
        assert_eq!(
            whole.bytes(),
            100,
            "one task larger than the budget runs alone"
        );
    }
}
