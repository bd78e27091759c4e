//! Sector binning and point groups (the first step of the paper's §3.1).
//!
//! Sectors are `num_rows × num_columns` cells: a row per ring, a column per `2π / n_s` of azimuth.
//! Points are sorted into sectors by a counting sort (no per-sector allocation). Each sector's
//! points then become one or more *groups*:
//!
//! - **compact** (largest pairwise distance below the limit): one group, one vertex at the mean
//!   of the points — unless the sector is at a depth edge in azimuth (a neighbour in the same row
//!   is empty, off the grid, or has no point within the limit of this sector's mean range): then
//!   the group keeps its two outermost points instead (see below), so a silhouette that happens to
//!   fall on a sector border still ends at its last return rather than half a sector short;
//! - otherwise the points are sorted by range and **split at the largest gap in range**, and each
//!   part is checked again, down to [`MeshingParams::max_split_depth`] levels. Every part (leaf) of
//!   a split sector is a group whose vertices are its **outermost points: the point with the
//!   smallest and the point with the largest azimuth** (one vertex when they coincide); the mean
//!   is not used. Within one sector all points share a ring, so the azimuth extremes are where the
//!   part's surface ends inside the sector: a silhouette edge keeps the exact position of its last
//!   return, at the lidar's own angular resolution rather than the sector's.
//! - A gap splits only when it is a **depth step**: larger than the limit and at least
//!   [`DEPTH_STEP_RATIO`] times every other gap of the group. A surface seen at a grazing angle (a
//!   façade along the street) spreads its returns evenly in range, with no such step; it stays one
//!   group, again represented by its outermost points. Splitting it into range slices would only
//!   make slivers and cracks.
//!
//! The distance limit grows with range, `d_limit + k · w · r` (`w` the sector width in radians, `r`
//! the group's mean range, `k` = [`MeshingParams::group_distance_limit_sector_widths`]), so that a
//! surface facing the sensor stays one group at any range while a depth step still splits.

use super::geom::{wrap_pi, wrap_two_pi};
use super::{MeshError, MeshingParams};
use std::f32::consts::{PI, TAU};

/// Most sectors a grid may have (rows × columns).
pub const MAX_SECTORS: usize = 1 << 24;
/// Azimuth coverage histogram used to find where a cloud that does not go all the way round ends.
const COVERAGE_BINS: usize = 2048;
/// An empty azimuth range at least this wide (10°) means the scan does not cover the full circle:
/// the columns then start after it and do not wrap around.
const MIN_UNCOVERED_RAD: f32 = 10.0 * PI / 180.0;
/// Sectors with more points than this bound their largest pairwise distance by their bounding box
/// diagonal (at most √3 times larger) instead of comparing every pair.
const MAX_EXACT_PAIRWISE_POINTS: usize = 48;
/// A gap in range splits a group only when it is at least this many times every other gap of the
/// group: a depth step, not the even spread of a surface seen at a grazing angle.
pub const DEPTH_STEP_RATIO: f32 = 2.0;

/// The points kept for meshing (after the range filter), struct of arrays, in scan order.
#[derive(Debug, Default)]
pub(crate) struct KeptPoints {
    pub position_m: Vec<[f32; 3]>,
    pub azimuth_rad: Vec<f32>,
    pub elevation_rad: Vec<f32>,
    pub range_m: Vec<f32>,
    pub intensity: Option<Vec<f32>>,
    pub ring: Option<Vec<u16>>,
}

/// The layout of the sectors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Grid {
    pub num_rows: usize,
    pub num_columns: usize,
    /// `n_s`: sectors in a full turn.
    pub azimuth_sectors: u32,
    /// True when the last column neighbours the first (the scan covers the full circle).
    pub is_wrapping: bool,
    /// Azimuth where column 0 starts.
    pub start_azimuth_rad: f32,
    pub sector_width_rad: f32,
}

impl Grid {
    /// Lays out the columns over the azimuths the points cover and picks `n_s` (see
    /// [`MeshingParams::azimuth_sectors`]).
    pub fn new(
        azimuth_rad: &[f32],
        row_of_point: &[u16],
        num_rows: u32,
        params: &MeshingParams,
    ) -> Result<Grid, MeshError> {
        let bin_width = TAU / COVERAGE_BINS as f32;
        let mut is_covered = [false; COVERAGE_BINS];
        for &a in azimuth_rad {
            is_covered[(((a + PI) / bin_width) as usize).min(COVERAGE_BINS - 1)] = true;
        }
        // Largest circular run of empty bins.
        let (mut best_len, mut best_end) = (0usize, 0usize);
        let mut run = 0usize;
        for k in 0..2 * COVERAGE_BINS {
            if is_covered[k % COVERAGE_BINS] {
                run = 0;
            } else {
                run += 1;
                if run > best_len && run <= COVERAGE_BINS {
                    best_len = run;
                    best_end = k % COVERAGE_BINS;
                }
            }
        }
        let (start_azimuth_rad, span_rad, is_full) =
            if best_len as f32 * bin_width >= MIN_UNCOVERED_RAD {
                let start_bin = (best_end + 1) % COVERAGE_BINS;
                (
                    -PI + start_bin as f32 * bin_width,
                    TAU - best_len as f32 * bin_width,
                    false,
                )
            } else {
                (-PI, TAU, true)
            };

        let azimuth_sectors = match params.azimuth_sectors {
            Some(n) => n,
            None => {
                let mut per_row = vec![0u32; num_rows as usize];
                for &r in row_of_point {
                    per_row[usize::from(r)] += 1;
                }
                per_row.sort_unstable();
                let typical = per_row.get(per_row.len() * 9 / 10).copied().unwrap_or(0);
                let returns_per_turn = typical as f32 * TAU / span_rad.max(bin_width);
                (returns_per_turn / params.returns_per_sector)
                    .round()
                    .clamp(16.0, 65_536.0) as u32
            }
        };
        let sector_width_rad = TAU / azimuth_sectors as f32;
        let (num_columns, is_wrapping) = if is_full {
            (azimuth_sectors as usize, azimuth_sectors >= 3)
        } else {
            (
                ((span_rad / sector_width_rad) as usize + 1).min(azimuth_sectors as usize),
                false,
            )
        };
        let num_rows = num_rows as usize;
        if num_rows.saturating_mul(num_columns) > MAX_SECTORS {
            return Err(MeshError::TooManySectors {
                rows: num_rows,
                columns: num_columns,
                max: MAX_SECTORS,
            });
        }
        Ok(Grid {
            num_rows,
            num_columns,
            azimuth_sectors,
            is_wrapping,
            start_azimuth_rad,
            sector_width_rad,
        })
    }

    /// Column of an azimuth.
    #[inline]
    pub fn column_of(&self, azimuth_rad: f32) -> usize {
        ((wrap_two_pi(azimuth_rad - self.start_azimuth_rad) / self.sector_width_rad) as usize)
            .min(self.num_columns - 1)
    }

    /// Azimuth of the middle of a column.
    #[inline]
    pub fn column_center_rad(&self, column: usize) -> f32 {
        self.start_azimuth_rad + (column as f32 + 0.5) * self.sector_width_rad
    }

    /// Index of the sector at `(row, column)`.
    #[inline]
    pub fn sector(&self, row: usize, column: usize) -> usize {
        row * self.num_columns + column
    }

    pub fn num_sectors(&self) -> usize {
        self.num_rows * self.num_columns
    }
}

/// One point group of a sector, with its one or two vertices (indices into the vertex list).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Group {
    /// The vertex at the group's smallest azimuth (the mean for an unsplit sector).
    pub min_azimuth_vertex: u32,
    /// The vertex at the group's largest azimuth (equal to `min_azimuth_vertex` for an unsplit
    /// sector or a one-point group).
    pub max_azimuth_vertex: u32,
    /// Mean range of the group's points.
    pub range_m: f32,
}

impl Group {
    pub fn is_single_vertex(&self) -> bool {
        self.min_azimuth_vertex == self.max_azimuth_vertex
    }
}

/// The groups of every sector, and the vertices they made.
#[derive(Debug, Default)]
pub(crate) struct Sectors {
    /// `groups[group_start[s]..group_start[s + 1]]` are sector `s`'s groups, nearest first.
    pub group_start: Vec<u32>,
    pub groups: Vec<Group>,
    pub vertices_m: Vec<[f32; 3]>,
    pub vertex_intensities: Vec<f32>,
}

impl Sectors {
    #[inline]
    pub fn groups_of(&self, sector: usize) -> &[Group] {
        &self.groups[self.group_start[sector] as usize..self.group_start[sector + 1] as usize]
    }
}

/// The distance limit for a group at `range_m`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct DistanceLimit {
    pub at_zero_m: f32,
    pub per_range_m: f32,
}

impl DistanceLimit {
    pub fn new(grid: &Grid, params: &MeshingParams) -> Self {
        DistanceLimit {
            at_zero_m: params.group_distance_limit_m,
            per_range_m: params.group_distance_limit_sector_widths * grid.sector_width_rad,
        }
    }

    #[inline]
    pub fn at(&self, range_m: f32) -> f32 {
        self.at_zero_m + self.per_range_m * range_m
    }
}

/// Bins the points into sectors and makes their groups and vertices.
pub(crate) fn group_points(
    grid: &Grid,
    points: &KeptPoints,
    row_of_point: &[u16],
    params: &MeshingParams,
) -> Sectors {
    let n = points.position_m.len();
    let num_sectors = grid.num_sectors();
    // Counting sort of the point indices by sector.
    let mut sector_of_point = Vec::with_capacity(n);
    let mut start = vec![0u32; num_sectors + 1];
    // Range interval of each sector's points, to find depth edges between sectors.
    let mut range_interval = vec![(f32::INFINITY, f32::NEG_INFINITY); num_sectors];
    for ((&azimuth, &row), &range) in points
        .azimuth_rad
        .iter()
        .zip(row_of_point)
        .zip(&points.range_m)
    {
        let s = grid.sector(usize::from(row), grid.column_of(azimuth));
        sector_of_point.push(s as u32);
        start[s + 1] += 1;
        let interval = &mut range_interval[s];
        *interval = (interval.0.min(range), interval.1.max(range));
    }
    for s in 0..num_sectors {
        start[s + 1] += start[s];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; n];
    for (i, &s) in sector_of_point.iter().enumerate() {
        let slot = &mut fill[s as usize];
        order[*slot as usize] = i as u32;
        *slot += 1;
    }
    drop(sector_of_point);

    let limit = DistanceLimit::new(grid, params);
    let mut out = Sectors {
        group_start: Vec::with_capacity(num_sectors + 1),
        groups: Vec::with_capacity(n / 2 + 16),
        vertices_m: Vec::with_capacity(n / 2 + 16),
        vertex_intensities: Vec::with_capacity(n / 2 + 16),
    };
    let mut scratch: Vec<u32> = Vec::new();
    let mut stack: Vec<(usize, usize, u32)> = Vec::new();
    for s in 0..num_sectors {
        out.group_start.push(out.groups.len() as u32);
        let members = &order[start[s] as usize..start[s + 1] as usize];
        if members.is_empty() {
            continue;
        }
        let column = s % grid.num_columns;
        let column_center = grid.column_center_rad(column);
        let mean_range = mean_of(members, &points.range_m);
        let group_limit = limit.at(mean_range);
        if is_compact(members, points, group_limit) {
            // A neighbour in the same row that is empty or at another depth: the surface ends
            // in this sector, at its last return, not at the sector's middle.
            let is_edge_towards = |neighbour: Option<usize>| {
                neighbour.is_none_or(|column| {
                    let (near, far) = range_interval[s - (s % grid.num_columns) + column];
                    mean_range + group_limit < near || mean_range - group_limit > far
                })
            };
            let left = if column > 0 {
                Some(column - 1)
            } else {
                grid.is_wrapping.then(|| grid.num_columns - 1)
            };
            let right = if column + 1 < grid.num_columns {
                Some(column + 1)
            } else {
                grid.is_wrapping.then_some(0)
            };
            if is_edge_towards(left) || is_edge_towards(right) {
                push_extremes(&mut out, members, points, column_center);
            } else {
                let vertex = push_mean(&mut out, members, points);
                out.groups.push(Group {
                    min_azimuth_vertex: vertex,
                    max_azimuth_vertex: vertex,
                    range_m: mean_range,
                });
            }
            continue;
        }
        // Split by range, recursively; leaves keep their azimuth extremes.
        scratch.clear();
        scratch.extend_from_slice(members);
        scratch.sort_unstable_by(|&a, &b| {
            points.range_m[a as usize].total_cmp(&points.range_m[b as usize])
        });
        stack.clear();
        stack.push((0, scratch.len(), 0));
        while let Some((lo, hi, depth)) = stack.pop() {
            let part = &scratch[lo..hi];
            let part_limit = limit.at(mean_of(part, &points.range_m));
            let is_leaf = depth > 0
                && (part.len() == 1
                    || depth >= params.max_split_depth
                    || is_compact(part, points, part_limit));
            let cut = if is_leaf {
                None
            } else {
                depth_step(part, &points.range_m, part_limit)
            };
            let Some(cut) = cut else {
                push_extremes(&mut out, part, points, column_center);
                continue;
            };
            // Far part first so the near part is processed (and stored) first.
            stack.push((lo + cut, hi, depth + 1));
            stack.push((lo, lo + cut, depth + 1));
        }
    }
    out.group_start.push(out.groups.len() as u32);
    out
}

fn mean_of(members: &[u32], values: &[f32]) -> f32 {
    members.iter().map(|&i| values[i as usize]).sum::<f32>() / members.len() as f32
}

/// True when the largest distance between two of the points is below `limit_m`.
fn is_compact(members: &[u32], points: &KeptPoints, limit_m: f32) -> bool {
    let limit_sq = limit_m * limit_m;
    let p = &points.position_m;
    if members.len() > MAX_EXACT_PAIRWISE_POINTS {
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for &i in members {
            for k in 0..3 {
                lo[k] = lo[k].min(p[i as usize][k]);
                hi[k] = hi[k].max(p[i as usize][k]);
            }
        }
        let d = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        return d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < limit_sq;
    }
    for (k, &a) in members.iter().enumerate() {
        let pa = p[a as usize];
        for &b in &members[k + 1..] {
            let pb = p[b as usize];
            let d = [pa[0] - pb[0], pa[1] - pb[1], pa[2] - pb[2]];
            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] >= limit_sq {
                return false;
            }
        }
    }
    true
}

/// Where to split `part` (sorted by range, at least two points): the index of the first point
/// after its largest gap in range, when that gap is a depth step: larger than `limit_m` and at
/// least [`DEPTH_STEP_RATIO`] times every other gap. `None` for a surface seen at a grazing angle,
/// whose range grows in even steps from one return to the next: it stays one group.
fn depth_step(part: &[u32], range_m: &[f32], limit_m: f32) -> Option<usize> {
    let (mut best, mut best_gap, mut second_gap) = (1, f32::NEG_INFINITY, 0f32);
    for k in 1..part.len() {
        let gap = range_m[part[k] as usize] - range_m[part[k - 1] as usize];
        if gap > best_gap {
            second_gap = best_gap.max(0.0);
            best = k;
            best_gap = gap;
        } else {
            second_gap = second_gap.max(gap);
        }
    }
    (best_gap > limit_m && best_gap >= DEPTH_STEP_RATIO * second_gap).then_some(best)
}

fn push_vertex(out: &mut Sectors, position_m: [f32; 3], intensity: f32) -> u32 {
    out.vertices_m.push(position_m);
    out.vertex_intensities.push(intensity);
    (out.vertices_m.len() - 1) as u32
}

fn push_mean(out: &mut Sectors, members: &[u32], points: &KeptPoints) -> u32 {
    let mut sum = [0f32; 3];
    let mut intensity = 0f32;
    for &i in members {
        let p = points.position_m[i as usize];
        sum = [sum[0] + p[0], sum[1] + p[1], sum[2] + p[2]];
        if let Some(values) = &points.intensity {
            intensity += values[i as usize];
        }
    }
    let inv = 1.0 / members.len() as f32;
    push_vertex(
        out,
        [sum[0] * inv, sum[1] * inv, sum[2] * inv],
        intensity * inv,
    )
}

fn push_extremes(out: &mut Sectors, part: &[u32], points: &KeptPoints, column_center_rad: f32) {
    let (mut min_point, mut max_point) = (part[0], part[0]);
    let (mut min_az, mut max_az) = (f32::INFINITY, f32::NEG_INFINITY);
    for &i in part {
        let relative = wrap_pi(points.azimuth_rad[i as usize] - column_center_rad);
        if relative < min_az {
            min_az = relative;
            min_point = i;
        }
        if relative > max_az {
            max_az = relative;
            max_point = i;
        }
    }
    let intensity_of = |i: u32| points.intensity.as_ref().map_or(0.0, |v| v[i as usize]);
    let min_vertex = push_vertex(
        out,
        points.position_m[min_point as usize],
        intensity_of(min_point),
    );
    let max_vertex =
        if points.position_m[max_point as usize] == points.position_m[min_point as usize] {
            min_vertex
        } else {
            push_vertex(
                out,
                points.position_m[max_point as usize],
                intensity_of(max_point),
            )
        };
    out.groups.push(Group {
        min_azimuth_vertex: min_vertex,
        max_azimuth_vertex: max_vertex,
        range_m: mean_of(part, &points.range_m),
    });
}
