//! Decoding a scan within the server's [`MemoryBudget`]: the file's bytes, its largest chunk,
//! the messages kept and then the decoded images are each reserved before they are allocated.
//! Where a step needs more than is free, everything is dropped (the file's bytes too) and the
//! whole is reserved afresh, so no task holds bytes while it waits for more.

use std::sync::Arc;

use xrcal_shared::scan::{Scan, ScanLimits};

use crate::budget::{MemoryBudget, Reservation};
use crate::ingest::{IngestError, plan_mcap, read_planned};

/// A decoded scan and the part of the budget its heap holds; dropping both gives it back.
#[derive(Debug)]
pub struct BudgetedScan {
    /// The scan.
    pub scan: Scan,
    /// Covers `scan.heap_bytes()`; grow it (or not) for what is built from the scan.
    pub reservation: Reservation,
}

/// Decodes the file `fetch` reads (about `size_hint_bytes` long) within `budget`. Call it from a
/// blocking thread: it waits for the budget. The outer error is the server's (reading the file),
/// the inner one the scan's.
pub fn decode_within_budget(
    budget: &Arc<MemoryBudget>,
    size_hint_bytes: u64,
    mut fetch: impl FnMut() -> anyhow::Result<Vec<u8>>,
    limits: &ScanLimits,
) -> anyhow::Result<Result<BudgetedScan, IngestError>> {
    let mut want_bytes = size_hint_bytes;
    loop {
        let mut reservation = budget.reserve(want_bytes);
        let bytes = fetch()?;
        let file_bytes = bytes.capacity() as u64;
        let plan = match plan_mcap(&bytes, limits) {
            Ok(plan) => plan,
            Err(invalid) => return Ok(Err(invalid)),
        };
        // The file, the chunk being walked, and at most what all chunks and the file hold as
        // messages kept (a point cloud decodes to no more than its raw bytes).
        let reading_bytes = 2 * file_bytes + plan.largest_chunk_bytes + plan.total_chunk_bytes;
        if !reservation.try_grow_to(reading_bytes) {
            want_bytes = reading_bytes;
            continue;
        }
        let prepared = match read_planned(&bytes, plan, limits) {
            Ok(prepared) => prepared,
            Err(invalid) => return Ok(Err(invalid)),
        };
        let decoding_bytes = file_bytes + prepared.heap_bytes() + prepared.image_bytes_bound();
        if decoding_bytes <= reservation.bytes() {
            reservation.shrink_to(decoding_bytes);
        } else if !reservation.try_grow_to(decoding_bytes) {
            want_bytes = reading_bytes.max(decoding_bytes);
            continue;
        }
        drop(bytes);
        let scan = match prepared.decode_images() {
            Ok(scan) => scan,
            Err(invalid) => return Ok(Err(invalid.into())),
        };
        reservation.shrink_to(scan.heap_bytes());
        return Ok(Ok(BudgetedScan { scan, reservation }));
    }
}
