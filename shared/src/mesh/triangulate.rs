//! Triangles between the sectors' groups (the second step of the paper's §3.1).
//!
//! For every pair of neighbouring rows `j, j + 1`:
//!
//! - **Blocks.** Every 2×2 block of sectors `A = (i, j)`, `B = (i + 1, j)`, `C = (i, j + 1)`,
//!   `D = (i + 1, j + 1)` (columns wrap around when the scan covers the full circle):
//!   - *one group in each* (or three non-empty sectors with one group each): the quad `A B D C`
//!     becomes two triangles, split along the diagonal that lets more triangles pass the test
//!     below, the shorter diagonal on a tie (three sectors: the one triangle). For a group with
//!     two outermost vertices, the block uses the one facing it (see below);
//!   - *more than one group in a sector*: every triangle of three vertices from three different
//!     sectors of the block is a candidate (the four sector triples `ABC`, `ABD`, `ACD`, `BCD`),
//!     with each sector offering, per group, the vertex that faces the block (the group's
//!     largest-azimuth vertex in `A` and `C`, its smallest-azimuth vertex in `B` and `D`; at most
//!     [`MAX_FACING_PER_SECTOR`] groups, the nearest). Candidates that pass the test are taken
//!     shortest longest edge first; one is dropped when an already taken one lies at the same
//!     depth (their range intervals overlap within the distance limit) and is not the other half
//!     of a diagonal split of the block (`ABC` + `BCD`, `ABD` + `ACD`). So each depth layer of
//!     the block gets at most one quad's worth of triangles: a pole in front of a wall keeps its
//!     own triangles and the wall's behind it, but no surface is covered twice by the same block
//!     and no two candidates cover the same sector triple.
//! - **Strips** (our addition to the paper, needed to keep the edges that the outermost points
//!   preserve). A group of a split sector spans an azimuth interval between its two outermost
//!   vertices; the block triangles reach only the facing end of it. Each group of sector
//!   `(i, j)` is paired with the group of `(i, j + 1)` nearest in range (mutual nearest only), and
//!   the interval between them is covered by a quad (two triangles, same diagonal rule) or, when
//!   one of the two is a single vertex, by one triangle. With this, blocks and strips tile each
//!   surface without gaps and without overlap, and a silhouette ends at its last return.
//!
//! **The test** for every triangle (the paper's equation 1.1, as intended): the angle between the
//! triangle's normal and the line of sight from the lidar to the triangle's centroid must be at most
//! `90° − α_limit`, i.e. `|n · c| ≥ sin(α_limit) · |n| · |c|`. Triangles seen (nearly) edge-on
//! are the slivers that bridge depth discontinuities; they are dropped. Degenerate triangles
//! (the sine of their angle at the first vertex below 1e-5) are dropped too.
//!
//! **Winding**: every triangle is counter-clockwise seen from the lidar, so its normal
//! `(b − a) × (c − a)` points towards the sensor.
//!
//! Empty sectors make no triangles: a block with fewer than three non-empty sectors is skipped,
//! and nothing connects sectors that are not neighbours, so sparse regions stay holes.

use super::sectors::{DistanceLimit, Grid, Group, Sectors};
use glam::Vec3;

/// Most groups per sector offered to the candidate search of a block (the nearest ones).
pub const MAX_FACING_PER_SECTOR: usize = 8;

/// The test applied to every triangle.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TriangleTest {
    /// `sin²(α_limit)`.
    pub sin_sq_grazing_limit: f32,
}

impl TriangleTest {
    pub fn new(grazing_angle_limit_rad: f32) -> Self {
        let s = grazing_angle_limit_rad.sin();
        TriangleTest {
            sin_sq_grazing_limit: s * s,
        }
    }

    /// The triangle wound counter-clockwise as seen from the origin, or `None` when it is
    /// degenerate or seen too close to edge-on.
    #[inline]
    pub fn orient(&self, vertices: &[[f32; 3]], tri: [u32; 3]) -> Option<[u32; 3]> {
        self.orient_points(tri.map(|v| Vec3::from(vertices[v as usize])), tri)
    }

    /// [`Self::orient`] with the positions `[a, b, c]` of `tri` already at hand.
    #[inline]
    fn orient_points(&self, [a, b, c]: [Vec3; 3], tri: [u32; 3]) -> Option<[u32; 3]> {
        let (ab, ac) = (b - a, c - a);
        let normal = ab.cross(ac);
        let normal_sq = normal.length_squared();
        // Written so that NaN fails too.
        let is_proper = normal_sq > 1e-10 * ab.length_squared() * ac.length_squared()
            && normal_sq >= f32::MIN_POSITIVE;
        if !is_proper {
            return None;
        }
        let centroid = (a + b + c) * (1.0 / 3.0);
        let d = normal.dot(centroid);
        if d * d < self.sin_sq_grazing_limit * normal_sq * centroid.length_squared() {
            return None;
        }
        Some(if d > 0.0 {
            [tri[0], tri[2], tri[1]]
        } else {
            tri
        })
    }
}

/// A vertex that a sector of a multi-group block offers: the end of one of its groups that faces
/// the block, with what the search needs of it.
#[derive(Debug, Clone, Copy, Default)]
struct Facing {
    vertex: u32,
    position_m: Vec3,
    range_m: f32,
}

/// A candidate triangle of a multi-group block.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    tri: [u32; 3],
    /// Which three sectors of the block: 0 = ABC, 1 = ABD, 2 = ACD, 3 = BCD. Two triples are
    /// the two halves of one diagonal split (ABC + BCD, ABD + ACD) exactly when they add up to 3.
    triple: u8,
    longest_edge_sq: f32,
    range_min_m: f32,
    range_max_m: f32,
}

/// Reused buffers of the multi-group search.
#[derive(Debug, Default)]
struct Scratch {
    candidates: Vec<Candidate>,
    accepted: Vec<Candidate>,
}

/// All triangles of the mesh.
pub(crate) fn triangulate(
    grid: &Grid,
    sectors: &Sectors,
    test: TriangleTest,
    limit: DistanceLimit,
) -> Vec<[u32; 3]> {
    let vertices = &sectors.vertices_m[..];
    let mut triangles = Vec::with_capacity(2 * sectors.groups.len());
    let mut scratch = Scratch::default();
    let num_block_columns = if grid.is_wrapping {
        grid.num_columns
    } else {
        grid.num_columns.saturating_sub(1)
    };
    for row in 0..grid.num_rows.saturating_sub(1) {
        for column in 0..grid.num_columns {
            let lower = sectors.groups_of(grid.sector(row, column));
            let upper = sectors.groups_of(grid.sector(row + 1, column));
            if has_extent(lower) || has_extent(upper) {
                strip(vertices, lower, upper, test, &mut triangles);
            }
        }
        for column in 0..num_block_columns {
            let next = (column + 1) % grid.num_columns;
            let a = sectors.groups_of(grid.sector(row, column));
            let b = sectors.groups_of(grid.sector(row, next));
            let c = sectors.groups_of(grid.sector(row + 1, column));
            let d = sectors.groups_of(grid.sector(row + 1, next));
            if a.len() <= 1 && b.len() <= 1 && c.len() <= 1 && d.len() <= 1 {
                let faces_right = |g: &[Group]| g.first().map(|g| g.max_azimuth_vertex);
                let faces_left = |g: &[Group]| g.first().map(|g| g.min_azimuth_vertex);
                let corners = [faces_right(a), faces_left(b), faces_right(c), faces_left(d)];
                simple_block(vertices, corners, test, &mut triangles);
            } else {
                multi_block(
                    vertices,
                    [a, b, c, d],
                    test,
                    limit,
                    &mut scratch,
                    &mut triangles,
                );
            }
        }
    }
    triangles
}

/// True when some group spans an azimuth interval (has two vertices), or there are several groups.
#[inline]
fn has_extent(groups: &[Group]) -> bool {
    match groups {
        [] => false,
        [g] => !g.is_single_vertex(),
        _ => true,
    }
}

/// A block whose non-empty sectors have one group each, given by the vertex facing the block:
/// `[A, B, C, D]`.
fn simple_block(
    vertices: &[[f32; 3]],
    corners: [Option<u32>; 4],
    test: TriangleTest,
    out: &mut Vec<[u32; 3]>,
) {
    match corners {
        [Some(a), Some(b), Some(c), Some(d)] => quad(vertices, [a, b, c, d], test, out),
        [None, Some(b), Some(c), Some(d)] => out.extend(test.orient(vertices, [b, d, c])),
        [Some(a), None, Some(c), Some(d)] => out.extend(test.orient(vertices, [a, d, c])),
        [Some(a), Some(b), None, Some(d)] => out.extend(test.orient(vertices, [a, b, d])),
        [Some(a), Some(b), Some(c), None] => out.extend(test.orient(vertices, [a, b, c])),
        _ => {}
    }
}

/// Two triangles for the quad `[low-left, low-right, high-left, high-right]` (rows low/high,
/// azimuth left/right), split along the diagonal that keeps more triangles, else the shorter one.
fn quad(
    vertices: &[[f32; 3]],
    [a, b, c, d]: [u32; 4],
    test: TriangleTest,
    out: &mut Vec<[u32; 3]>,
) {
    let p = |v: u32| Vec3::from(vertices[v as usize]);
    let split = |along_ad: bool| {
        if along_ad {
            [
                test.orient(vertices, [a, b, d]),
                test.orient(vertices, [a, d, c]),
            ]
        } else {
            [
                test.orient(vertices, [a, b, c]),
                test.orient(vertices, [b, d, c]),
            ]
        }
    };
    let kept = |pair: &[Option<[u32; 3]>; 2]| pair.iter().flatten().count();
    let is_ad_shorter = p(a).distance_squared(p(d)) <= p(b).distance_squared(p(c));
    let shorter = split(is_ad_shorter);
    // Both triangles of the shorter diagonal pass (the common case): nothing can beat it.
    let best = if kept(&shorter) == 2 {
        shorter
    } else {
        let longer = split(!is_ad_shorter);
        if kept(&longer) > kept(&shorter) {
            longer
        } else {
            shorter
        }
    };
    out.extend(best.into_iter().flatten());
}

/// Covers the azimuth intervals of vertically neighbouring groups of one column.
fn strip(
    vertices: &[[f32; 3]],
    lower: &[Group],
    upper: &[Group],
    test: TriangleTest,
    out: &mut Vec<[u32; 3]>,
) {
    let nearest = |g: &Group, others: &[Group]| {
        others
            .iter()
            .enumerate()
            .min_by(|x, y| {
                (x.1.range_m - g.range_m)
                    .abs()
                    .total_cmp(&(y.1.range_m - g.range_m).abs())
            })
            .map(|(k, _)| k)
    };
    for (k, g) in lower.iter().enumerate() {
        let Some(m) = nearest(g, upper) else {
            return;
        };
        if nearest(&upper[m], lower) != Some(k) {
            continue;
        }
        let h = &upper[m];
        match (g.is_single_vertex(), h.is_single_vertex()) {
            (true, true) => {}
            (true, false) => out.extend(test.orient(
                vertices,
                [
                    g.min_azimuth_vertex,
                    h.max_azimuth_vertex,
                    h.min_azimuth_vertex,
                ],
            )),
            (false, true) => out.extend(test.orient(
                vertices,
                [
                    g.min_azimuth_vertex,
                    g.max_azimuth_vertex,
                    h.min_azimuth_vertex,
                ],
            )),
            (false, false) => quad(
                vertices,
                [
                    g.min_azimuth_vertex,
                    g.max_azimuth_vertex,
                    h.min_azimuth_vertex,
                    h.max_azimuth_vertex,
                ],
                test,
                out,
            ),
        }
    }
}

/// A block where some sector has several groups: the paper's "every triangle of three points
/// from three different sectors", without overlaps (see the module docs).
fn multi_block(
    vertices: &[[f32; 3]],
    groups: [&[Group]; 4],
    test: TriangleTest,
    limit: DistanceLimit,
    scratch: &mut Scratch,
    out: &mut Vec<[u32; 3]>,
) {
    // Facing vertices: A and C face right (towards larger azimuth), B and D face left.
    let mut sides = [[Facing::default(); MAX_FACING_PER_SECTOR]; 4];
    let mut counts = [0usize; 4];
    for (side, (slots, count)) in sides.iter_mut().zip(&mut counts).enumerate() {
        let faces_right = side % 2 == 0;
        for (slot, g) in slots.iter_mut().zip(groups[side]) {
            let vertex = if faces_right {
                g.max_azimuth_vertex
            } else {
                g.min_azimuth_vertex
            };
            let position_m = Vec3::from(vertices[vertex as usize]);
            *slot = Facing {
                vertex,
                position_m,
                range_m: position_m.length(),
            };
            *count += 1;
        }
    }

    scratch.candidates.clear();
    for (triple, [s0, s1, s2]) in [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]
        .into_iter()
        .enumerate()
    {
        for f0 in &sides[s0][..counts[s0]] {
            for f1 in &sides[s1][..counts[s1]] {
                for f2 in &sides[s2][..counts[s2]] {
                    let (p0, p1, p2) = (f0.position_m, f1.position_m, f2.position_m);
                    let Some(tri) =
                        test.orient_points([p0, p1, p2], [f0.vertex, f1.vertex, f2.vertex])
                    else {
                        continue;
                    };
                    let longest_edge_sq = p0
                        .distance_squared(p1)
                        .max(p1.distance_squared(p2))
                        .max(p2.distance_squared(p0));
                    scratch.candidates.push(Candidate {
                        tri,
                        triple: triple as u8,
                        longest_edge_sq,
                        range_min_m: f0.range_m.min(f1.range_m).min(f2.range_m),
                        range_max_m: f0.range_m.max(f1.range_m).max(f2.range_m),
                    });
                }
            }
        }
    }
    scratch
        .candidates
        .sort_unstable_by(|x, y| x.longest_edge_sq.total_cmp(&y.longest_edge_sq));

    scratch.accepted.clear();
    for candidate in &scratch.candidates {
        let conflicts = scratch.accepted.iter().any(|other| {
            let tolerance = limit.at(candidate.range_max_m.max(other.range_max_m));
            let depths_overlap = candidate.range_min_m <= other.range_max_m + tolerance
                && other.range_min_m <= candidate.range_max_m + tolerance;
            let is_other_half = candidate.triple + other.triple == 3;
            depths_overlap && !is_other_half
        });
        if !conflicts {
            scratch.accepted.push(*candidate);
            out.push(candidate.tri);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_on_triangles_fail_the_test_and_winding_faces_the_sensor() {
        let test = TriangleTest::new(3f32.to_radians());
        // Facing the sensor (a patch of a wall at x = 10), given clockwise and counter-clockwise.
        let wall = [[10.0, 0.0, 0.0], [10.0, 0.1, 0.0], [10.0, 0.0, 0.1]];
        for tri in [[0, 1, 2], [0, 2, 1]] {
            let kept = test.orient(&wall, tri).unwrap();
            let p = |k: usize| Vec3::from(wall[kept[k] as usize]);
            let normal = (p(1) - p(0)).cross(p(2) - p(0));
            assert!(normal.dot(p(0)) < 0.0, "normal must face the sensor");
        }
        // A sliver along the line of sight: a 10 m depth step over 0.05 m.
        let sliver = [[5.0, 0.0, 0.0], [15.0, 0.05, 0.0], [15.0, 0.05, 0.1]];
        assert_eq!(test.orient(&sliver, [0, 1, 2]), None);
        // Angle between normal and line of sight: just under and just over 87°.
        for (angle_deg, is_kept) in [(86.5f32, true), (87.5, false)] {
            // A plane through (10,0,0) whose normal makes `angle_deg` with the x axis.
            let (s, c) = angle_deg.to_radians().sin_cos();
            let u = Vec3::new(-s, c, 0.0); // in the plane, nearly along the line of sight
            let v = Vec3::Z;
            let o = Vec3::new(10.0, 0.0, 0.0);
            let tri = [
                o.to_array(),
                (o + u * 0.01).to_array(),
                (o + v * 0.01).to_array(),
            ];
            assert_eq!(
                test.orient(&tri, [0, 1, 2]).is_some(),
                is_kept,
                "{angle_deg}°"
            );
        }
    }
}
