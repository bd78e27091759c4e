//! Lidar side of the refinement: edge points where the range or the reflectance jumps.
//!
//! Rows come from [`crate::mesh::assign_rings`] (the `ring` field, the scan order or the elevation,
//! as for meshing). Within a row the points are sorted by azimuth (`atan2`), so neighbours along a
//! ring are neighbours in azimuth whatever the sensor's seam is — a ring that starts straight ahead
//! (KITTI) does not create a false edge column there. Neighbours further apart than
//! [`LidarEdgeParams::max_gap_steps`] typical azimuth steps are not neighbours (no return between).
//!
//! Three kinds of edge:
//! - **depth, along a ring**: neighbours `a, b` whose ranges differ by more than
//!   `max(depth_jump_min_m, depth_jump_min_ratio · r_near)`, while the near point's other neighbour
//!   continues the near surface (within [`LidarEdgeParams::continuity_fraction`] of the jump). The
//!   continuity test rejects surfaces seen at a grazing angle (walls along the road, the ground),
//!   whose ranges grow steadily. The edge point is the near point's range along the direction
//!   half-way to the far point: the silhouette lies between the two beams.
//! - **depth, across rings**: the same between a point and the nearest-azimuth point of the next
//!   row up (the tops of cars, walls, roof lines), with the continuity test in the row beyond.
//! - **intensity**: neighbours along a ring on one continuous surface whose reflectance steps by
//!   more than [`LidarEdgeParams::intensity_noise_factor`] times the noise of the reflectance
//!   (robustly estimated from all neighbour pairs), the step being flat on both sides (lane paint,
//!   signs). The edge point is their midpoint.
//!
//! Each edge is linked to edges of its kind in the neighbouring rows (or, for edges across rings,
//! the neighbouring columns), which gives its direction; unlinked edges (often foliage) keep a
//! probe direction and a lower weight.

use glam::DVec3;

use crate::mesh::assign_rings;
use crate::scan::PointCloud;

/// The reflectance's span is measured between these percentiles of its values.
const REFLECTANCE_PERCENTILES: (usize, usize) = (2, 98);

/// The azimuth step is measured on every this many neighbour pairs (plenty, and quicker).
const AZIMUTH_STEP_SAMPLE_STRIDE: usize = 7;

/// Neighbours closer in azimuth than this (radians) are duplicates, not a step.
const MIN_AZIMUTH_STEP_RAD: f64 = 1e-7;

/// The reflectance's noise is measured on every this many neighbour pairs.
const NOISE_SAMPLE_STRIDE: usize = 3;

/// No reflectance edges with fewer neighbour pairs on one surface to measure the noise on.
const MIN_NOISE_PAIRS: usize = 100;

/// The median of `|a − b|` for two independent Gaussian samples of σ 1:
/// `Φ⁻¹(¾) · √2 ≈ 0.6745 · √2`.
const MEDIAN_ABS_DIFFERENCE_PER_SIGMA: f64 = 0.6745 * std::f64::consts::SQRT_2;

/// Raw edges of one kind, row and side closer in azimuth than this (radians) are one.
const SAME_EDGE_AZIMUTH_RAD: f64 = 1e-9;

/// What made an edge point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EdgeKind {
    /// A range jump between neighbours on one ring (the near side).
    DepthAlongRing,
    /// A range jump between neighbouring rings (the near side).
    DepthAcrossRings,
    /// A reflectance step on one surface.
    Intensity,
}

/// An edge point of the cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarEdge {
    /// Where the edge is, lidar frame, metres.
    pub point_in_lidar: DVec3,
    /// A short vector along the edge, when linked to neighbouring edges.
    pub tangent_in_lidar: Option<DVec3>,
    /// The sampling gap the edge lies in: from the near beam to the far beam at the near range
    /// (depth edges), or from one neighbour to the other (reflectance). It gives the direction
    /// across the edge when there is no tangent, and the gap's width.
    pub probe_in_lidar: DVec3,
    /// Which rule found it.
    pub kind: EdgeKind,
    /// Relative weight in the cost.
    pub weight: f64,
}

/// Thresholds of the lidar edge detector.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarEdgeParams {
    /// Points closer than this are ignored (the vehicle itself), metres.
    pub min_range_m: f32,
    /// Edges further than this are ignored, metres.
    pub max_range_m: f64,
    /// Smallest range jump that is a depth edge, metres.
    pub depth_jump_min_m: f64,
    /// Smallest range jump relative to the near range. 0 by default: a car a metre in front of
    /// a wall 15 m away is a silhouette the image shows, and 0.1 dropped such edges.
    pub depth_jump_min_ratio: f64,
    /// Along the near surface, neighbouring ranges differ by at most this fraction of the jump.
    pub continuity_fraction: f64,
    /// The near surface must continue for this many points (across rings: rows, at most
    /// [`Self::max_near_support_rows`]).
    pub near_support_points: usize,
    /// Across rings, the near surface is followed over at most this many rows.
    pub max_near_support_rows: usize,
    /// The near surface's last support point lies within this many continuity tolerances of
    /// the near range (a surface whose range keeps drifting is seen at a grazing angle).
    pub near_end_tolerance_factor: f64,
    /// Beyond the far point, the range stays at least this fraction of the jump behind the near
    /// range; else the far point is a lone return through a gap (a hole in foliage).
    pub far_side_fraction: f64,
    /// Across rings, a point's partner in the neighbouring row is at most this many azimuth
    /// steps aside.
    pub across_offset_steps: f64,
    /// Rows with fewer points have no edges along them.
    pub min_row_points: usize,
    /// Where between the near beam (0) and the far beam (1) a depth edge's silhouette is placed.
    /// Beam divergence lets the last near return graze the object, so the silhouette lies nearer
    /// to the near beam than half-way.
    pub silhouette_fraction: f64,
    /// The reflectance must stay flat for this many points on each side of a step.
    pub intensity_support_points: usize,
    /// Reflectance steps must exceed this many noise standard deviations.
    pub intensity_noise_factor: f64,
    /// Reflectance steps must also exceed this fraction of the reflectance's span (2nd to 98th
    /// percentile), so that a noise-free cloud does not make every tiny step an edge.
    pub min_intensity_step_of_span: f64,
    /// On the flat sides of a reflectance step, the reflectance stays within this fraction of
    /// the step of its level.
    pub flat_fraction: f64,
    /// Neighbours lie on one surface (for reflectance steps and the reflectance's noise) when
    /// their ranges differ by less than this fraction of the range plus
    /// [`Self::same_surface_range_m`].
    pub same_surface_range_ratio: f64,
    /// See [`Self::same_surface_range_ratio`], metres.
    pub same_surface_range_m: f64,
    /// Neighbours along a ring are at most this many typical azimuth steps apart.
    pub max_gap_steps: f64,
    /// Edges link to edges in the neighbouring rows at most this many azimuth steps away.
    pub link_window_steps: f64,
    /// Edges across rings link to edges of the same row at most this many azimuth steps away.
    pub across_link_window_steps: f64,
    /// Linked edges' ranges differ by less than this fraction of the range plus
    /// [`Self::link_range_m`].
    pub link_range_ratio: f64,
    /// See [`Self::link_range_ratio`], metres.
    pub link_range_m: f64,
    /// Weight of depth edges along a ring.
    pub depth_weight: f64,
    /// Weight of depth edges across rings.
    pub depth_across_weight: f64,
    /// Weight of intensity edges.
    pub intensity_weight: f64,
    /// Weight factor of edges linked on one side only / not linked at all.
    pub one_link_factor: f64,
    /// See `one_link_factor`.
    pub unlinked_factor: f64,
}

impl Default for LidarEdgeParams {
    fn default() -> Self {
        Self {
            min_range_m: 1.0,
            max_range_m: 80.0,
            depth_jump_min_m: 0.3,
            depth_jump_min_ratio: 0.0,
            continuity_fraction: 0.3,
            near_support_points: 3,
            max_near_support_rows: 2,
            near_end_tolerance_factor: 1.5,
            far_side_fraction: 0.5,
            across_offset_steps: 1.5,
            min_row_points: 4,
            silhouette_fraction: 0.35,
            intensity_support_points: 2,
            intensity_noise_factor: 4.0,
            min_intensity_step_of_span: 0.05,
            flat_fraction: 0.35,
            same_surface_range_ratio: 0.05,
            same_surface_range_m: 0.1,
            max_gap_steps: 3.5,
            link_window_steps: 8.0,
            across_link_window_steps: 3.0,
            link_range_ratio: 0.1,
            link_range_m: 0.3,
            depth_weight: 1.0,
            depth_across_weight: 1.0,
            intensity_weight: 0.5,
            one_link_factor: 0.8,
            unlinked_factor: 0.4,
        }
    }
}

impl LidarEdgeParams {
    /// How far apart (metres) the ranges of neighbours on one surface may be, near `range_m`.
    fn same_surface_tolerance_m(&self, range_m: f64) -> f64 {
        self.same_surface_range_ratio * range_m + self.same_surface_range_m
    }

    /// How far apart (metres) the ranges of linked edges may be, near `range_m`.
    fn link_range_tolerance_m(&self, range_m: f64) -> f64 {
        self.link_range_ratio * range_m + self.link_range_m
    }
}

/// The edges of a cloud and what was learned about it on the way.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarEdges {
    /// The edge points.
    pub edges: Vec<LidarEdge>,
    /// Number of rows (rings).
    pub num_rows: u32,
    /// Typical azimuth step between neighbours on a ring, radians.
    pub azimuth_step_rad: f64,
    /// Typical elevation step between neighbouring rows, radians.
    pub elevation_step_rad: f64,
}

/// One row: point indices sorted by azimuth, with their angles and ranges.
struct Row {
    azimuth: Vec<f64>,
    index: Vec<usize>,
    range: Vec<f64>,
}

impl Row {
    /// Position of the entry nearest in azimuth to `azimuth` (wrapping), if any.
    fn nearest(&self, azimuth: f64) -> Option<(usize, f64)> {
        let n = self.azimuth.len();
        if n == 0 {
            return None;
        }
        let k = self.azimuth.partition_point(|&a| a < azimuth);
        let candidates = [k % n, (k + n - 1) % n];
        candidates
            .iter()
            .map(|&c| (c, wrap_angle(self.azimuth[c] - azimuth).abs()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }
}

/// `angle` in `(−π, π]`.
fn wrap_angle(angle: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    let a = angle.rem_euclid(tau);
    if a > std::f64::consts::PI { a - tau } else { a }
}

/// Finds the depth and intensity edges of a cloud.
pub fn lidar_edges(cloud: &PointCloud, params: &LidarEdgeParams) -> LidarEdges {
    let empty = LidarEdges {
        edges: Vec::new(),
        num_rows: 0,
        azimuth_step_rad: 0.0,
        elevation_step_rad: 0.0,
    };
    let Some(rows) = RingRows::of(cloud, params) else {
        return empty;
    };
    let max_gap_rad = params.max_gap_steps * rows.azimuth_step_rad;
    let intensity = cloud
        .intensities
        .as_ref()
        .filter(|i| i.len() == rows.positions.len())
        .and_then(|intensities| {
            intensity_step_threshold(&rows.rows, intensities, max_gap_rad, params)
        });
    let rules = EdgeRules {
        params,
        positions: &rows.positions,
        directions: &rows.directions,
        max_gap_rad,
        intensity,
    };
    let mut raw: Vec<RawEdge> = Vec::new();
    for (row_id, row) in rows.rows.iter().enumerate() {
        rules.edges_along_ring(row_id, row, &mut raw);
    }
    rules.depth_edges_across_rings(&rows.rows, rows.azimuth_step_rad, &mut raw);
    // One edge per point and side: across rings, several points of a row can find the same
    // nearest point in the next.
    raw.sort_by(|a, b| {
        (a.kind as u8, a.row)
            .cmp(&(b.kind as u8, b.row))
            .then(a.azimuth.total_cmp(&b.azimuth))
    });
    raw.dedup_by(|b, a| {
        a.kind == b.kind
            && a.row == b.row
            && (a.azimuth - b.azimuth).abs() < SAME_EDGE_AZIMUTH_RAD
            && a.side == b.side
    });
    let num_rows = rows.rows.len();
    let edges = link_edges(&raw, num_rows, rows.azimuth_step_rad, params);
    LidarEdges {
        edges,
        num_rows: num_rows as u32,
        azimuth_step_rad: rows.azimuth_step_rad,
        elevation_step_rad: rows.elevation_step_rad,
    }
}

/// The cloud's points sorted into rows (rings) by azimuth, and the sampling steps.
struct RingRows {
    rows: Vec<Row>,
    /// Every point of the cloud, lidar frame.
    positions: Vec<DVec3>,
    /// Every point's unit direction from the lidar.
    directions: Vec<DVec3>,
    /// Typical azimuth step between neighbours on a ring, radians.
    azimuth_step_rad: f64,
    /// Typical elevation step between neighbouring rows, radians.
    elevation_step_rad: f64,
}

impl RingRows {
    /// The rows of `cloud`, or `None` when it has no rings or no azimuth step can be measured.
    fn of(cloud: &PointCloud, params: &LidarEdgeParams) -> Option<Self> {
        let rings = assign_rings(cloud, params.min_range_m).ok()?;
        let num_rows = rings.num_rows as usize;
        if num_rows == 0 {
            return None;
        }
        let positions: Vec<DVec3> = cloud
            .positions_m
            .iter()
            .map(|p| DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
            .collect();
        let mut rows: Vec<Row> = (0..num_rows)
            .map(|_| Row {
                azimuth: Vec::new(),
                index: Vec::new(),
                range: Vec::new(),
            })
            .collect();
        let mut row_elevation_sum = vec![0.0; num_rows];
        let mut entries: Vec<Vec<(f64, usize)>> = vec![Vec::new(); num_rows];
        for (i, row) in rings.row_of_point.iter().enumerate() {
            if let Some(row) = row {
                let p = positions[i];
                let row = usize::from(*row);
                entries[row].push((p.y.atan2(p.x), i));
                row_elevation_sum[row] += p.z.atan2(p.x.hypot(p.y));
            }
        }
        for (row, mut e) in rows.iter_mut().zip(entries) {
            e.sort_by(|a, b| a.0.total_cmp(&b.0));
            row.azimuth = e.iter().map(|x| x.0).collect();
            row.range = e.iter().map(|x| positions[x.1].length()).collect();
            row.index = e.into_iter().map(|x| x.1).collect();
        }
        let elevation_step_rad = elevation_step(&rows, &row_elevation_sum);
        let azimuth_step_rad = azimuth_step(&rows)?;
        let directions = positions
            .iter()
            .map(|p| p.try_normalize().unwrap_or(DVec3::X))
            .collect();
        Some(Self {
            rows,
            positions,
            directions,
            azimuth_step_rad,
            elevation_step_rad,
        })
    }
}

/// The median step between the mean elevations of neighbouring non-empty rows (0 with fewer
/// than two).
fn elevation_step(rows: &[Row], row_elevation_sum: &[f64]) -> f64 {
    let means: Vec<f64> = rows
        .iter()
        .zip(row_elevation_sum)
        .filter(|(r, _)| !r.index.is_empty())
        .map(|(r, s)| s / r.index.len() as f64)
        .collect();
    let mut steps: Vec<f64> = means.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    median(&mut steps).unwrap_or(0.0)
}

/// The median azimuth step between neighbours on a ring; `None` when no row has two points
/// apart.
fn azimuth_step(rows: &[Row]) -> Option<f64> {
    let mut steps = Vec::new();
    for row in rows {
        for w in row.azimuth.windows(2).step_by(AZIMUTH_STEP_SAMPLE_STRIDE) {
            let d = w[1] - w[0];
            if d > MIN_AZIMUTH_STEP_RAD {
                steps.push(d);
            }
        }
    }
    median(&mut steps)
}

/// Neighbours along one row: the next and previous entries in azimuth (wrapping) no further
/// than the largest gap.
struct RingWalk<'a> {
    row: &'a Row,
    max_gap_rad: f64,
}

impl RingWalk<'_> {
    /// Neighbour k+1 of k (wrapping), if close enough in azimuth.
    fn next(&self, k: usize) -> Option<usize> {
        let n = self.row.index.len();
        let j = (k + 1) % n;
        let gap = (self.row.azimuth[j] - self.row.azimuth[k]).rem_euclid(std::f64::consts::TAU);
        (gap > 0.0 && gap <= self.max_gap_rad).then_some(j)
    }

    /// Neighbour k−1 of k (wrapping), if close enough in azimuth.
    fn prev(&self, k: usize) -> Option<usize> {
        let n = self.row.index.len();
        let j = (k + n - 1) % n;
        let gap = (self.row.azimuth[k] - self.row.azimuth[j]).rem_euclid(std::f64::consts::TAU);
        (gap > 0.0 && gap <= self.max_gap_rad).then_some(j)
    }

    /// The neighbour towards higher or lower azimuth.
    fn step(&self, k: usize, towards_higher: bool) -> Option<usize> {
        if towards_higher {
            self.next(k)
        } else {
            self.prev(k)
        }
    }
}

/// The edge rules (see the module documentation) and what they share.
struct EdgeRules<'a> {
    params: &'a LidarEdgeParams,
    /// Every point of the cloud, lidar frame.
    positions: &'a [DVec3],
    /// Every point's unit direction from the lidar.
    directions: &'a [DVec3],
    /// Neighbours along a ring are at most this far apart in azimuth, radians.
    max_gap_rad: f64,
    /// The reflectances and the smallest step that is an edge, when the cloud has usable ones.
    intensity: Option<(&'a [f32], f64)>,
}

impl EdgeRules<'_> {
    /// The smallest range jump that is a depth edge with its near side at `near` metres.
    fn jump_threshold(&self, near: f64) -> f64 {
        self.params
            .depth_jump_min_m
            .max(self.params.depth_jump_min_ratio * near)
    }

    /// The direction of a depth edge's silhouette between the near and the far beam.
    fn silhouette(&self, near: DVec3, far: DVec3) -> DVec3 {
        (near + self.params.silhouette_fraction * (far - near))
            .try_normalize()
            .unwrap_or(near)
    }

    /// The depth and intensity edges between neighbours of one row.
    fn edges_along_ring(&self, row_id: usize, row: &Row, raw: &mut Vec<RawEdge>) {
        let n = row.index.len();
        if n < self.params.min_row_points {
            return;
        }
        let walk = RingWalk {
            row,
            max_gap_rad: self.max_gap_rad,
        };
        for a in 0..n {
            let Some(b) = walk.next(a) else { continue };
            let is_depth_edge = self.depth_edges_along_ring(row_id, &walk, a, b, raw);
            if !is_depth_edge {
                self.intensity_edge_along_ring(row_id, &walk, a, b, raw);
            }
        }
    }

    /// Depth edges between neighbours `a` and `b` (next in azimuth), the near side on `a` (its
    /// surface continuing towards lower azimuth) or on `b` (continuing towards higher azimuth).
    /// True when there is one.
    fn depth_edges_along_ring(
        &self,
        row_id: usize,
        walk: &RingWalk<'_>,
        a: usize,
        b: usize,
        raw: &mut Vec<RawEdge>,
    ) -> bool {
        let params = self.params;
        let row = walk.row;
        let candidates = [(a, b, false, 1.0), (b, a, true, -1.0)];
        let mut is_depth_edge = false;
        for (near, far, near_side_is_higher, side) in candidates {
            let (r_near, r_far) = (row.range[near], row.range[far]);
            let jump = r_far - r_near;
            if jump <= self.jump_threshold(r_near) || r_near > params.max_range_m {
                continue;
            }
            // The near surface continues smoothly for a few points...
            let tolerance = params.continuity_fraction * jump;
            let mut k = near;
            let mut is_continuous = true;
            for _ in 0..params.near_support_points {
                match walk.step(k, near_side_is_higher) {
                    Some(j) if (row.range[j] - row.range[k]).abs() <= tolerance => k = j,
                    _ => {
                        is_continuous = false;
                        break;
                    }
                }
            }
            let end_tolerance = params.near_end_tolerance_factor * tolerance;
            if !is_continuous || (row.range[k] - r_near).abs() > end_tolerance {
                continue;
            }
            // ...and the far side is not a lone far return (a hole in foliage).
            let beyond_far = walk.step(far, !near_side_is_higher);
            let far_side_m = r_near + params.far_side_fraction * jump;
            if beyond_far.is_none_or(|j| row.range[j] < far_side_m) {
                continue;
            }
            let (i_near, i_far) = (row.index[near], row.index[far]);
            let direction = self.silhouette(self.directions[i_near], self.directions[i_far]);
            raw.push(RawEdge {
                row: row_id,
                azimuth: row.azimuth[near],
                range: r_near,
                kind: EdgeKind::DepthAlongRing,
                side,
                point: direction * r_near,
                probe: (self.directions[i_far] - self.directions[i_near]) * r_near,
            });
            is_depth_edge = true;
        }
        is_depth_edge
    }

    /// A reflectance step between neighbours `a` and `b` (next in azimuth) on one surface, flat
    /// on both sides (a step, not texture).
    fn intensity_edge_along_ring(
        &self,
        row_id: usize,
        walk: &RingWalk<'_>,
        a: usize,
        b: usize,
        raw: &mut Vec<RawEdge>,
    ) {
        let Some((intensities, threshold)) = self.intensity else {
            return;
        };
        let params = self.params;
        let row = walk.row;
        let (ra, rb) = (row.range[a], row.range[b]);
        let is_range_step = (ra - rb).abs() > params.same_surface_tolerance_m(ra.min(rb));
        if is_range_step || ra.max(rb) > params.max_range_m {
            return;
        }
        let (ia, ib) = (row.index[a], row.index[b]);
        let step_size = f64::from(intensities[ib]) - f64::from(intensities[ia]);
        if step_size.abs() <= threshold {
            return;
        }
        let is_flat = |from: usize, towards_higher: bool| {
            let level = f64::from(intensities[row.index[from]]);
            let mut k = from;
            for _ in 0..params.intensity_support_points {
                match walk.step(k, towards_higher) {
                    Some(j)
                        if (f64::from(intensities[row.index[j]]) - level).abs()
                            <= params.flat_fraction * step_size.abs()
                            && (row.range[j] - row.range[k]).abs()
                                < params.same_surface_tolerance_m(row.range[k]) =>
                    {
                        k = j;
                    }
                    _ => return false,
                }
            }
            true
        };
        if !is_flat(a, false) || !is_flat(b, true) {
            return;
        }
        raw.push(RawEdge {
            row: row_id,
            azimuth: 0.5 * (row.azimuth[a] + row.azimuth[b]),
            range: 0.5 * (ra + rb),
            kind: EdgeKind::Intensity,
            side: step_size.signum(),
            point: 0.5 * (self.positions[ia] + self.positions[ib]),
            probe: self.positions[ib] - self.positions[ia],
        });
    }

    /// Depth edges between each row and the row above.
    fn depth_edges_across_rings(
        &self,
        rows: &[Row],
        azimuth_step_rad: f64,
        raw: &mut Vec<RawEdge>,
    ) {
        let max_vertical_offset = self.params.across_offset_steps * azimuth_step_rad;
        for lower in 0..rows.len().saturating_sub(1) {
            let upper = lower + 1;
            if rows[lower].index.is_empty() || rows[upper].index.is_empty() {
                continue;
            }
            for a in 0..rows[lower].index.len() {
                self.depth_edge_across_rings(rows, lower, a, max_vertical_offset, raw);
            }
        }
    }

    /// A depth edge between point `a` of row `lower` and the nearest-azimuth point of the row
    /// above, at most `max_vertical_offset` (radians) aside.
    fn depth_edge_across_rings(
        &self,
        rows: &[Row],
        lower: usize,
        a: usize,
        max_vertical_offset: f64,
        raw: &mut Vec<RawEdge>,
    ) {
        let params = self.params;
        let num_rows = rows.len();
        let upper = lower + 1;
        let azimuth = rows[lower].azimuth[a];
        let Some((b, offset)) = rows[upper].nearest(azimuth) else {
            return;
        };
        if offset > max_vertical_offset {
            return;
        }
        let (ra, rb) = (rows[lower].range[a], rows[upper].range[b]);
        // (near row, near pos, far row, far pos, row beyond the near one)
        let (near_row, near, far_row, far, beyond) = if ra < rb {
            (lower, a, upper, b, lower.checked_sub(1))
        } else {
            (
                upper,
                b,
                lower,
                a,
                (upper + 1 < num_rows).then_some(upper + 1),
            )
        };
        let r_near = ra.min(rb);
        let jump = ra.max(rb) - r_near;
        if jump <= self.jump_threshold(r_near) || r_near > params.max_range_m {
            return;
        }
        let Some(beyond) = beyond else { return };
        let near_azimuth = rows[near_row].azimuth[near];
        let tolerance = params.continuity_fraction * jump;
        // The near surface continues over the next rows away from the far one...
        let mut is_continuous = true;
        let mut previous_range = r_near;
        let mut row_beyond = Some(beyond);
        for _ in 0..params.near_support_points.min(params.max_near_support_rows) {
            let Some(next_row) = row_beyond else {
                is_continuous = false;
                break;
            };
            match rows[next_row].nearest(near_azimuth) {
                Some((other, offset))
                    if offset <= max_vertical_offset
                        && (rows[next_row].range[other] - previous_range).abs() <= tolerance =>
                {
                    previous_range = rows[next_row].range[other];
                }
                _ => {
                    is_continuous = false;
                    break;
                }
            }
            row_beyond = if next_row < near_row {
                next_row.checked_sub(1)
            } else {
                (next_row + 1 < num_rows).then_some(next_row + 1)
            };
        }
        if !is_continuous {
            return;
        }
        // ...and the far side is not a lone far return.
        let beyond_far = if far_row > near_row {
            (far_row + 1 < num_rows).then_some(far_row + 1)
        } else {
            far_row.checked_sub(1)
        };
        let far_continues = beyond_far
            .and_then(|r| rows[r].nearest(near_azimuth))
            .is_some_and(|(other, offset)| {
                let r = beyond_far.map_or(0, |r| r);
                offset <= max_vertical_offset
                    && rows[r].range[other] >= r_near + params.far_side_fraction * jump
            });
        if !far_continues {
            return;
        }
        let (i_near, i_far) = (rows[near_row].index[near], rows[far_row].index[far]);
        let direction = self.silhouette(self.directions[i_near], self.directions[i_far]);
        raw.push(RawEdge {
            row: near_row,
            azimuth: near_azimuth,
            range: r_near,
            kind: EdgeKind::DepthAcrossRings,
            side: if far_row > near_row { 1.0 } else { -1.0 },
            point: direction * r_near,
            probe: (self.directions[i_far] - self.directions[i_near]) * r_near,
        });
    }
}

#[derive(Debug, Clone, Copy)]
struct RawEdge {
    row: usize,
    azimuth: f64,
    range: f64,
    kind: EdgeKind,
    /// Which way the far (or brighter) side lies: edges link only to edges of the same side.
    side: f64,
    point: DVec3,
    probe: DVec3,
}

/// The reflectance step threshold and the intensities, when the cloud has usable intensities.
fn intensity_step_threshold<'a>(
    rows: &[Row],
    intensities: &'a [f32],
    max_gap: f64,
    params: &LidarEdgeParams,
) -> Option<(&'a [f32], f64)> {
    let mut differences = Vec::new();
    let mut values = Vec::new();
    for row in rows {
        for k in (1..row.index.len()).step_by(NOISE_SAMPLE_STRIDE) {
            let (a, b) = (k - 1, k);
            let is_neighbour = row.azimuth[b] - row.azimuth[a] <= max_gap;
            let is_continuous = (row.range[a] - row.range[b]).abs()
                < params.same_surface_tolerance_m(row.range[a].min(row.range[b]));
            if is_neighbour && is_continuous {
                let (ia, ib) = (intensities[row.index[a]], intensities[row.index[b]]);
                differences.push((f64::from(ib) - f64::from(ia)).abs());
                values.push(f64::from(ia));
            }
        }
    }
    if differences.len() < MIN_NOISE_PAIRS {
        return None;
    }
    let noise = median(&mut differences)? / MEDIAN_ABS_DIFFERENCE_PER_SIGMA;
    values.sort_by(f64::total_cmp);
    let (low_percentile, high_percentile) = REFLECTANCE_PERCENTILES;
    let span =
        values[values.len() * high_percentile / 100] - values[values.len() * low_percentile / 100];
    // Positive test, so that NaN fails it too.
    let has_spread = span > 0.0;
    if !has_spread {
        return None;
    }
    Some((
        intensities,
        (params.intensity_noise_factor * noise).max(params.min_intensity_step_of_span * span),
    ))
}

/// Links each edge to its neighbours of the same kind and side, and turns raw edges into
/// [`LidarEdge`]s with a tangent and a weight.
fn link_edges(
    raw: &[RawEdge],
    num_rows: usize,
    azimuth_step_rad: f64,
    params: &LidarEdgeParams,
) -> Vec<LidarEdge> {
    // Index ranges of (kind, row) in the sorted list.
    let num_kinds = 3;
    let mut start = vec![usize::MAX; num_kinds * num_rows + 1];
    let mut end = vec![0usize; num_kinds * num_rows];
    for (i, e) in raw.iter().enumerate() {
        let key = e.kind as usize * num_rows + e.row;
        start[key] = start[key].min(i);
        end[key] = i + 1;
    }
    let find =
        |kind: EdgeKind, row: usize, azimuth: f64, window: f64, exclude: usize, e: &RawEdge| {
            let key = kind as usize * num_rows + row;
            if start[key] == usize::MAX {
                return None;
            }
            let slice = &raw[start[key]..end[key]];
            let k = slice.partition_point(|x| x.azimuth < azimuth - window);
            let mut best: Option<(usize, f64)> = None;
            for (offset, candidate) in slice[k..].iter().enumerate() {
                let index = start[key] + k + offset;
                let d = (candidate.azimuth - azimuth).abs();
                if d > window {
                    break;
                }
                let is_similar = candidate.side == e.side
                    && (candidate.range - e.range).abs() < params.link_range_tolerance_m(e.range)
                    && index != exclude;
                if is_similar && best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((index, d));
                }
            }
            best.map(|(i, _)| i)
        };
    let link_window = params.link_window_steps * azimuth_step_rad;
    raw.iter()
        .enumerate()
        .map(|(i, e)| {
            let (a, b) = match e.kind {
                EdgeKind::DepthAlongRing | EdgeKind::Intensity => (
                    e.row
                        .checked_sub(1)
                        .and_then(|r| find(e.kind, r, e.azimuth, link_window, i, e)),
                    (e.row + 1 < num_rows)
                        .then(|| find(e.kind, e.row + 1, e.azimuth, link_window, i, e))
                        .flatten(),
                ),
                EdgeKind::DepthAcrossRings => {
                    // Neighbours in the same row, one on each side in azimuth.
                    let window = params.across_link_window_steps * azimuth_step_rad;
                    let key = e.kind as usize * num_rows + e.row;
                    let slice_start = start[key];
                    let is_similar = |c: &RawEdge| {
                        c.side == e.side
                            && (c.range - e.range).abs() < params.link_range_tolerance_m(e.range)
                    };
                    let left = (slice_start..i)
                        .rev()
                        .take_while(|&j| e.azimuth - raw[j].azimuth <= window)
                        .find(|&j| is_similar(&raw[j]));
                    let right = (i + 1..end[key])
                        .take_while(|&j| raw[j].azimuth - e.azimuth <= window)
                        .find(|&j| is_similar(&raw[j]));
                    (left, right)
                }
            };
            let tangent = match (a, b) {
                (Some(a), Some(b)) => Some(raw[b].point - raw[a].point),
                (Some(a), None) => Some(e.point - raw[a].point),
                (None, Some(b)) => Some(raw[b].point - e.point),
                (None, None) => None,
            }
            .filter(|t| t.length_squared() > 1e-12);
            let num_links = usize::from(a.is_some()) + usize::from(b.is_some());
            let base = match e.kind {
                EdgeKind::Intensity => params.intensity_weight,
                EdgeKind::DepthAlongRing => params.depth_weight,
                EdgeKind::DepthAcrossRings => params.depth_across_weight,
            };
            let factor = match num_links {
                2 => 1.0,
                1 => params.one_link_factor,
                _ => params.unlinked_factor,
            };
            LidarEdge {
                point_in_lidar: e.point,
                tangent_in_lidar: tangent,
                probe_in_lidar: e.probe,
                kind: e.kind,
                weight: base * factor,
            }
        })
        .collect()
}

/// The median (partially sorts the slice); `None` when empty.
pub(crate) fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let k = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(k, f64::total_cmp);
    Some(*m)
}
