//! Ring assignment: which laser ring (row `θ_j` of the paper's sectors) each point belongs to.
//!
//! Three sources, tried in this order:
//!
//! 1. **The `ring` field**, when the cloud has one and it is plausible (the same test as for the
//!    scan order below: at least two rings, consistent in elevation; some drivers fill the field
//!    with zeros). Ring ids are taken as they are (any order of the points, any numbering); only
//!    the ordering of the rows is recomputed (step 4).
//! 2. **The scan order**, for clouds like KITTI's that list their points ring by ring, each ring
//!    going once around. The azimuth is unwrapped along the scan order in the direction of rotation
//!    (found from the sign of the small steps between consecutive points, so both clockwise and
//!    counter-clockwise sensors work); a step backwards by more than
//!    [`BACKWARD_TOLERANCE_RAD`] is read as a jump forward past returns that are missing. A new
//!    ring starts each time the unwrapped azimuth passes the *seam*, the azimuth where the sensor
//!    starts a ring (KITTI: straight ahead, azimuth 0, not the ±180° discontinuity of `atan2`).
//!    The seam is not assumed: it is the cut that makes the rings most consistent in elevation
//!    (least within-ring elevation variance), searched on the full circle in 1° steps and then
//!    refined to 0.01° around the best cut. A point that jitters back across the seam stays in the
//!    ring it already reached. The result is **accepted** when it gives between [`MIN_ROWS`] and
//!    [`MAX_SCAN_ORDER_ROWS`] rings whose pooled within-ring elevation standard deviation is at
//!    most [`MAX_WITHIN_RING_SPREAD_RATIO`] of the cloud's total elevation standard deviation.
//!    A shuffled cloud unwraps to thousands of turns, a column-major cloud (all lasers of one
//!    firing, then the next firing) to a single turn: both are rejected.
//! 3. **Elevation clustering**, when the scan order is not ring-major: a histogram of elevation
//!    angles in 0.02° bins, lightly smoothed; each peak separated from its neighbours by a valley
//!    below half the lower peak is a ring, the boundary between two rings is the valley's lowest
//!    bin; clusters with fewer than 5% of a typical cluster's points (the 90th percentile: stray
//!    returns, the vehicle itself) are merged into the neighbour with the nearer peak.
//! 4. **Rows by elevation**: whatever the source, rows are numbered by the mean elevation of their
//!    points, row 0 the lowest, so neighbouring rows are neighbouring rings.

use super::MeshError;
use super::geom::spherical;
use crate::scan::PointCloud;
use std::f64::consts::{PI, TAU};

/// Fewest rings a scan-order or clustering result may have to be used as rows.
pub const MIN_ROWS: u32 = 2;
/// Most rings a scan-order result may have; more means the points are not in ring-major order.
pub const MAX_SCAN_ORDER_ROWS: u32 = 1024;
/// A step against the direction of rotation larger than this (radians, 20°) is a forward jump
/// over missing returns, not noise.
pub const BACKWARD_TOLERANCE_RAD: f64 = 20.0 * PI / 180.0;
/// Largest accepted ratio of the within-ring elevation standard deviation to the whole cloud's.
pub const MAX_WITHIN_RING_SPREAD_RATIO: f64 = 0.25;

/// Steps between consecutive points smaller than this (5°) vote on the direction of rotation.
const DIRECTION_VOTE_MAX_STEP_RAD: f64 = 5.0 * PI / 180.0;
/// Coarse seam search: bins on the full circle (1°).
const SEAM_COARSE_BINS: usize = 360;
/// The coarse seam search looks at every 4th point only.
const SEAM_COARSE_STRIDE: usize = 4;
/// Fine seam search: bin width around the coarse optimum (0.01°).
const SEAM_FINE_BIN_RAD: f64 = 0.01 * PI / 180.0;
/// Elevation clusters with fewer points than this fraction of a typical ring's (the 90th
/// percentile of the clusters) are stray returns, merged into a neighbour.
const STRAY_CLUSTER_FRACTION: f64 = 0.05;
/// Elevation histogram bin (0.02°).
const ELEVATION_BIN_RAD: f64 = 0.02 * PI / 180.0;
/// Most bins of the elevation histogram; wider elevation spans get wider bins.
const MAX_ELEVATION_BINS: usize = 1 << 16;

/// Where the rows of a [`RingAssignment`] came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RingSource {
    /// The cloud's `ring` field.
    RingField,
    /// The order of the points (ring by ring, a new ring at each pass of the seam).
    ScanOrder,
    /// Clusters of the points' elevation angles.
    ElevationClusters,
}

/// The row (laser ring, ordered by elevation) of every point of a cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct RingAssignment {
    /// Row of each point of the cloud, `0..num_rows`, row 0 the lowest mean elevation; `None`
    /// for points that were not used (not finite, or closer than the minimum range).
    pub row_of_point: Vec<Option<u16>>,
    /// Number of rows `n_z` (rings that have at least one point).
    pub num_rows: u32,
    /// Which rule produced the rows.
    pub source: RingSource,
}

/// Rows of the points used for meshing, in their order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Rows {
    pub row_of_point: Vec<u16>,
    pub num_rows: u32,
    pub source: RingSource,
}

/// Assigns every point of `cloud` at least `min_range_m` from the lidar to a row, from its
/// `ring` field, its scan order or its elevation (see the module documentation for the rules),
/// exactly as [`super::build_mesh`] does with [`super::MeshingParams::min_range_m`]. Closer
/// points (often the vehicle itself, or "no return" markers at the origin) would spoil the
/// plausibility tests; they get no row.
///
/// # Errors
/// [`MeshError::RingFieldLength`] when the `ring` field does not have one entry per point.
pub fn assign_rings(cloud: &PointCloud, min_range_m: f32) -> Result<RingAssignment, MeshError> {
    if let Some(rings) = &cloud.rings
        && rings.len() != cloud.positions_m.len()
    {
        return Err(MeshError::RingFieldLength {
            rings: rings.len(),
            points: cloud.positions_m.len(),
        });
    }
    let mut used = Vec::with_capacity(cloud.positions_m.len());
    let (mut azimuth, mut elevation) = (Vec::new(), Vec::new());
    for (i, &p) in cloud.positions_m.iter().enumerate() {
        let (a, e, range) = spherical(p);
        let is_used = range >= min_range_m.max(1e-6) && range.is_finite();
        if is_used {
            used.push(i);
            azimuth.push(a);
            elevation.push(e);
        }
    }
    let ring_field: Option<Vec<u16>> = cloud
        .rings
        .as_ref()
        .map(|rings| used.iter().map(|&i| rings[i]).collect());
    let rows = assign_rows(&azimuth, &elevation, ring_field.as_deref());
    let mut row_of_point = vec![None; cloud.positions_m.len()];
    for (&i, &row) in used.iter().zip(&rows.row_of_point) {
        row_of_point[i] = Some(row);
    }
    Ok(RingAssignment {
        row_of_point,
        num_rows: rows.num_rows,
        source: rows.source,
    })
}

/// [`assign_rings`] on precomputed angles (radians) of the points, in scan order.
pub(crate) fn assign_rows(
    azimuth_rad: &[f32],
    elevation_rad: &[f32],
    ring_field: Option<&[u16]>,
) -> Rows {
    debug_assert_eq!(azimuth_rad.len(), elevation_rad.len());
    if let Some(rings) = ring_field {
        let labels: Vec<u32> = rings.iter().map(|&r| u32::from(r)).collect();
        if is_consistent_in_elevation(&labels, elevation_rad) {
            return rows_from_labels(&labels, elevation_rad, RingSource::RingField);
        }
    }
    if let Some(labels) = labels_from_scan_order(azimuth_rad, elevation_rad) {
        return rows_from_labels(&labels, elevation_rad, RingSource::ScanOrder);
    }
    let labels = labels_from_elevation(elevation_rad);
    rows_from_labels(&labels, elevation_rad, RingSource::ElevationClusters)
}

/// Numbers the non-empty labels by mean elevation.
fn rows_from_labels(labels: &[u32], elevation_rad: &[f32], source: RingSource) -> Rows {
    let num_labels = labels.iter().copied().max().map_or(0, |m| m as usize + 1);
    let mut moments = vec![Moments::default(); num_labels];
    accumulate(
        labels
            .iter()
            .map(|&l| l as usize)
            .zip(elevation_rad.iter().copied()),
        &mut moments,
    );
    let mut used: Vec<(f64, u32)> = (0..num_labels)
        .filter(|&l| moments[l].count > 0.0)
        .map(|l| (moments[l].sum / moments[l].count, l as u32))
        .collect();
    used.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut row_of_label = vec![0u16; num_labels];
    for (row, &(_, label)) in used.iter().enumerate() {
        // At most 65 536 labels (u16 ring ids, or the capped scan-order and histogram results).
        row_of_label[label as usize] = row as u16;
    }
    Rows {
        row_of_point: labels.iter().map(|&l| row_of_label[l as usize]).collect(),
        num_rows: used.len() as u32,
        source,
    }
}

/// Per-bin sums of the elevations that fall there: count, Σe, Σe².
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    count: f64,
    sum: f64,
    sum_sq: f64,
}

impl Moments {
    fn add(&mut self, other: Moments) {
        self.count += other.count;
        self.sum += other.sum;
        self.sum_sq += other.sum_sq;
    }

    fn sub(self, other: Moments) -> Moments {
        Moments {
            count: self.count - other.count,
            sum: self.sum - other.sum,
            sum_sq: self.sum_sq - other.sum_sq,
        }
    }

    /// Σ(e − mean)².
    fn scatter(self) -> f64 {
        if self.count <= 0.0 {
            0.0
        } else {
            (self.sum_sq - self.sum * self.sum / self.count).max(0.0)
        }
    }
}

/// Adds each `(key, elevation)` to `moments[key]`. Runs of equal keys (the common case: points
/// come ring by ring) are summed in registers first, which avoids a store-to-load dependency per
/// point.
fn accumulate(items: impl Iterator<Item = (usize, f32)>, moments: &mut [Moments]) {
    let mut current = usize::MAX;
    let mut run = Moments::default();
    for (key, elevation) in items {
        if key != current {
            if current != usize::MAX {
                moments[current].add(run);
            }
            current = key;
            run = Moments::default();
        }
        let e = f64::from(elevation);
        run.add(Moments {
            count: 1.0,
            sum: e,
            sum_sq: e * e,
        });
    }
    if current != usize::MAX {
        moments[current].add(run);
    }
}

/// Rings from the scan order, or `None` when the order is not ring-major (see the module docs).
fn labels_from_scan_order(azimuth_rad: &[f32], elevation_rad: &[f32]) -> Option<Vec<u32>> {
    let n = azimuth_rad.len();
    if n < 16 {
        return None;
    }
    // Direction of rotation: the sign of most small steps.
    let (mut forward, mut backward) = (0usize, 0usize);
    let vote_max_step = DIRECTION_VOTE_MAX_STEP_RAD as f32;
    for pair in azimuth_rad.windows(2) {
        // |step| < 5° without wrapping: a step across ±180° is a big jump either way.
        let step = pair[1] - pair[0];
        forward += usize::from(step > 0.0 && step < vote_max_step);
        backward += usize::from(step < 0.0 && step > -vote_max_step);
    }
    if forward + backward < n / 2 {
        return None;
    }
    let direction: f32 = if forward >= backward { 1.0 } else { -1.0 };

    // Unwrapped azimuth in the direction of rotation, measured from the first point.
    let mut unwrapped = vec![0f64; n];
    let mut total = 0.0f64;
    let backward_tolerance = BACKWARD_TOLERANCE_RAD as f32;
    let tau = std::f32::consts::TAU;
    for i in 1..n {
        // In (-2π, 2π), then in [-tolerance, 2π - tolerance).
        let mut step = direction * (azimuth_rad[i] - azimuth_rad[i - 1]);
        if step < -backward_tolerance {
            step += tau;
        } else if step >= tau - backward_tolerance {
            step -= tau;
        }
        total = (total + f64::from(step)).max(0.0);
        unwrapped[i] = total;
    }
    if total >= TAU * f64::from(MAX_SCAN_ORDER_ROWS) {
        return None;
    }

    // The seam: with `v = unwrapped + shift`, a point is in ring `turn(v) + (offset(v) >= cut)`.
    // The first point usually follows the seam closely, so the search is first made with the
    // first point half a turn from the ends of the searched range of cuts, and again from the
    // first point itself if the seam still comes out at an end.
    let window = 1.5 * TAU / SEAM_COARSE_BINS as f64;
    let mut shift = PI;
    let coarse = |shift| {
        best_seam_cut(
            &unwrapped,
            shift,
            elevation_rad,
            0.0,
            TAU,
            SEAM_COARSE_BINS,
            SEAM_COARSE_STRIDE,
        )
    };
    let mut coarse_cut = coarse(shift);
    if coarse_cut < window || coarse_cut > TAU - window {
        shift = 0.0;
        coarse_cut = coarse(shift);
    }
    let (lo, hi) = (
        (coarse_cut - window).max(0.0),
        (coarse_cut + window).min(TAU),
    );
    let fine_bins = ((hi - lo) / SEAM_FINE_BIN_RAD).ceil().max(1.0) as usize;
    let cut = best_seam_cut(&unwrapped, shift, elevation_rad, lo, hi, fine_bins, 1);

    // Labels, never going back to a ring already left, and their elevation moments.
    let mut labels = vec![0u32; n];
    let mut ring = 0u32;
    for (label, &u) in labels.iter_mut().zip(&unwrapped) {
        let (turn, offset) = turn_and_offset(u + shift);
        ring = ring.max(turn + u32::from(offset >= cut));
        *label = ring;
    }
    // Labels are consecutive from the first point's; rows_from_labels drops the unused ones.
    let num_rings = ring + 1 - labels[0];
    if !(MIN_ROWS..=MAX_SCAN_ORDER_ROWS).contains(&num_rings) {
        return None;
    }
    is_consistent_in_elevation(&labels, elevation_rad).then_some(labels)
}

/// True when the labels make at least [`MIN_ROWS`] rings whose pooled within-ring elevation
/// standard deviation is at most [`MAX_WITHIN_RING_SPREAD_RATIO`] of the whole cloud's.
fn is_consistent_in_elevation(labels: &[u32], elevation_rad: &[f32]) -> bool {
    let num_labels = labels.iter().copied().max().map_or(0, |m| m as usize + 1);
    let mut per_ring = vec![Moments::default(); num_labels];
    let items = labels.iter().map(|&l| l as usize);
    accumulate(items.zip(elevation_rad.iter().copied()), &mut per_ring);
    let mut total = Moments::default();
    let mut num_rings = 0;
    for m in &per_ring {
        total.add(*m);
        num_rings += usize::from(m.count > 0.0);
    }
    let within: f64 = per_ring.iter().map(|m| m.scatter()).sum();
    let max_within = MAX_WITHIN_RING_SPREAD_RATIO.powi(2) * total.scatter();
    num_rings >= MIN_ROWS as usize && within <= max_within
}

/// Number of whole turns of `unwrapped + shift`, plus one.
fn num_turns_of(unwrapped: &[f64], shift: f64) -> usize {
    let largest = unwrapped.iter().copied().fold(0.0, f64::max);
    turn_and_offset(largest + shift).0 as usize + 1
}

/// Whole turns and the rest in `[0, 2π)` of a non-negative angle.
#[inline]
fn turn_and_offset(angle: f64) -> (u32, f64) {
    // `angle >= 0`: truncation is floor (and, unlike `floor`, no libm call).
    const INV_TAU: f64 = 1.0 / TAU;
    let turn = (angle * INV_TAU) as u32;
    (turn, (angle - f64::from(turn) * TAU).clamp(0.0, TAU))
}

/// The cut that minimises the within-ring scatter of elevation when a point is in ring
/// `turn + (offset >= cut)` of `unwrapped + shift`, among the edges of `num_fine` equal bins over
/// `[lo, hi)` (plus `lo`, `hi` and 2π), using every `point_stride`-th point. Ties: the middle of the tied
/// run, so the cut sits in the middle of the gap between one ring's end and the next ring's start.
fn best_seam_cut(
    unwrapped: &[f64],
    shift: f64,
    elevation_rad: &[f32],
    lo: f64,
    hi: f64,
    num_fine: usize,
    point_stride: usize,
) -> f64 {
    let num_turns = num_turns_of(unwrapped, shift);
    // Bins: [0, lo), `num_fine` bins over [lo, hi), [hi, 2π].
    let num_bins = num_fine + 2;
    let fine_width = (hi - lo) / num_fine as f64;
    let inv_fine_width = 1.0 / fine_width;
    let edge = |b: usize| match b {
        0 => 0.0,
        b if b > num_fine => {
            if b == num_fine + 1 {
                hi
            } else {
                TAU
            }
        }
        b => lo + fine_width * (b - 1) as f64,
    };
    let bin_of = |off: f64| {
        if off < lo {
            0
        } else if off >= hi {
            num_fine + 1
        } else {
            1 + (((off - lo) * inv_fine_width) as usize).min(num_fine - 1)
        }
    };
    // prefix[turn][b]: sums over bins < b (b = 0..=num_bins). A cut at edge(b) puts bins < b in
    // ring `turn`, the rest in ring `turn + 1`. Filled as per-bin sums first, then summed in place.
    let stride = num_bins + 1;
    let mut prefix = vec![Moments::default(); num_turns * stride];
    let cells = unwrapped
        .iter()
        .zip(elevation_rad)
        .step_by(point_stride)
        .map(|(&u, &elevation)| {
            let (turn, off) = turn_and_offset(u + shift);
            (turn as usize * stride + 1 + bin_of(off), elevation)
        });
    accumulate(cells, &mut prefix);
    for t in 0..num_turns {
        for b in 1..stride {
            let before = prefix[t * stride + b - 1];
            prefix[t * stride + b].add(before);
        }
    }
    let mut best_b = 1;
    let mut best = f64::INFINITY;
    let mut objective = vec![0f64; stride];
    for (b, slot) in objective.iter_mut().enumerate().skip(1) {
        let mut sum = 0.0;
        for ring in 0..=num_turns {
            let mut m = Moments::default();
            if ring < num_turns {
                m.add(prefix[ring * stride + b]);
            }
            if ring > 0 {
                let t = ring - 1;
                m.add(prefix[t * stride + num_bins].sub(prefix[t * stride + b]));
            }
            sum += m.scatter();
        }
        *slot = sum;
        if sum < best {
            best = sum;
            best_b = b;
        }
    }
    let mut last_b = best_b;
    while last_b < num_bins && objective[last_b + 1] == best {
        last_b += 1;
    }
    0.5 * (edge(best_b) + edge(last_b))
}

/// Rings as clusters of elevation angles (see the module docs).
fn labels_from_elevation(elevation_rad: &[f32]) -> Vec<u32> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &e in elevation_rad {
        lo = lo.min(f64::from(e));
        hi = hi.max(f64::from(e));
    }
    let is_spread = hi - lo > 1e-6;
    if !is_spread {
        return vec![0; elevation_rad.len()];
    }
    let mut bin_width = ELEVATION_BIN_RAD;
    if (hi - lo) / bin_width >= (MAX_ELEVATION_BINS - 1) as f64 {
        bin_width = (hi - lo) / (MAX_ELEVATION_BINS - 2) as f64;
    }
    let num_bins = ((hi - lo) / bin_width) as usize + 1;
    let bin_of = |e: f32| (((f64::from(e) - lo) / bin_width) as usize).min(num_bins - 1);
    let mut histogram = vec![0u32; num_bins];
    for &e in elevation_rad {
        histogram[bin_of(e)] += 1;
    }
    // Smoothed with a [1 2 3 2 1] kernel.
    const KERNEL: [f32; 5] = [1.0, 2.0, 3.0, 2.0, 1.0];
    let smooth: Vec<f32> = (0..num_bins)
        .map(|i| {
            let mut s = 0.0;
            for (k, w) in KERNEL.iter().enumerate() {
                let j = i as isize + k as isize - 2;
                if (0..num_bins as isize).contains(&j) {
                    s += w * histogram[j as usize] as f32;
                }
            }
            s
        })
        .collect();
    let min_between =
        |a: usize, b: usize| smooth[a..=b].iter().copied().fold(f32::INFINITY, f32::min);

    // Peaks separated by valleys below half the lower peak.
    let mut peaks: Vec<usize> = Vec::new();
    for i in 0..num_bins {
        let left = if i == 0 { 0.0 } else { smooth[i - 1] };
        let right = if i + 1 == num_bins {
            0.0
        } else {
            smooth[i + 1]
        };
        if smooth[i] <= 0.0 || smooth[i] <= left || smooth[i] < right {
            continue;
        }
        if let Some(&p) = peaks.last() {
            let valley = min_between(p, i);
            if valley > 0.5 * smooth[p].min(smooth[i]) {
                if smooth[i] > smooth[p]
                    && let Some(last) = peaks.last_mut()
                {
                    *last = i;
                }
                continue;
            }
        }
        peaks.push(i);
    }
    if peaks.is_empty() {
        return vec![0; elevation_rad.len()];
    }
    // Boundary between consecutive peaks: the middle of the lowest run of the valley.
    let valley_bottom = |a: usize, b: usize| {
        let low = min_between(a, b);
        let first = (a..=b).find(|&i| smooth[i] == low).unwrap_or(a);
        let last = (a..=b).rev().find(|&i| smooth[i] == low).unwrap_or(b);
        (first + last).div_ceil(2).max(a + 1)
    };
    // boundaries[k]: first bin of cluster k + 1.
    let mut boundaries: Vec<usize> = peaks
        .windows(2)
        .map(|w| valley_bottom(w[0], w[1]))
        .collect();

    // Merge clusters of stray returns into the neighbour with the nearer peak.
    loop {
        let mut counts = vec![0u64; peaks.len()];
        let mut cluster = 0;
        for (bin, &h) in histogram.iter().enumerate() {
            while cluster < boundaries.len() && bin >= boundaries[cluster] {
                cluster += 1;
            }
            counts[cluster] += u64::from(h);
        }
        if peaks.len() < 2 {
            break;
        }
        let mut sorted = counts.clone();
        sorted.sort_unstable();
        let typical = sorted[(sorted.len() * 9 / 10).min(sorted.len() - 1)];
        let threshold = (typical as f64 * STRAY_CLUSTER_FRACTION).max(3.0);
        let Some((smallest, &count)) = counts.iter().enumerate().min_by_key(|&(_, &c)| c) else {
            break;
        };
        if count as f64 >= threshold {
            break;
        }
        let merge_left = if smallest == 0 {
            false
        } else if smallest + 1 == peaks.len() {
            true
        } else {
            peaks[smallest] - peaks[smallest - 1] <= peaks[smallest + 1] - peaks[smallest]
        };
        boundaries.remove(if merge_left { smallest - 1 } else { smallest });
        peaks.remove(smallest);
    }

    let mut cluster_of_bin = vec![0u32; num_bins];
    let mut cluster = 0u32;
    for (bin, slot) in cluster_of_bin.iter_mut().enumerate() {
        while (cluster as usize) < boundaries.len() && bin >= boundaries[cluster as usize] {
            cluster += 1;
        }
        *slot = cluster;
    }
    elevation_rad
        .iter()
        .map(|&e| cluster_of_bin[bin_of(e)])
        .collect()
}
