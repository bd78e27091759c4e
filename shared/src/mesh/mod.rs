//! Surface generation from a lidar sweep (the paper's §3.1), and the GLB form the client loads.
//!
//! [`build_mesh`] turns a [`PointCloud`] (lidar frame, scan order) into a [`SurfaceMesh`] in the
//! same frame:
//!
//! 1. points closer than [`MeshingParams::min_range_m`] (the vehicle itself) are dropped;
//! 2. every point gets a row, its laser ring ordered by elevation ([`rings`]: from the `ring`
//!    field, else the scan order, else elevation clusters);
//! 3. points are binned into `n_z` rows × `n_s` azimuth sectors; each sector's points become one
//!    vertex at their mean when they are close together, else they are split by range and each
//!    part keeps its outermost points, so edges survive ([`sectors`]);
//! 4. neighbouring sectors are triangulated, and triangles seen nearly edge-on (the slivers that
//!    would bridge depth discontinuities) are dropped; sparse regions stay holes ([`triangulate`]).
//!
//! [`write_glb`] / [`read_glb`] convert the mesh to and from binary glTF 2.0.
//!
//! The mesh is for *looking at what was measured*: it never fills holes, and every triangle
//! connects points of neighbouring sectors only.

mod geom;
pub mod glb;
mod raycast;
pub mod rings;
pub mod sectors;
pub mod triangulate;

#[cfg(test)]
mod tests;

pub use glb::{GlbError, read_glb, write_glb};
pub use raycast::RayIndex;
pub use rings::{RingAssignment, RingSource, assign_rings};

use crate::scan::PointCloud;
use sectors::{DistanceLimit, Grid, KeptPoints};
use triangulate::TriangleTest;

/// The largest grazing angle limit the paper allows (`α_limit < 5°`), in radians.
pub const MAX_GRAZING_ANGLE_LIMIT_RAD: f32 = 5.0 * std::f32::consts::PI / 180.0;
/// The deepest split of a sector's points that [`MeshingParams::max_split_depth`] may ask for.
pub const MAX_SPLIT_DEPTH: u32 = 4;

/// Tolerances of the meshing, with defaults for automotive spinning lidars (16 to 128 rings).
#[derive(Debug, Clone, PartialEq)]
pub struct MeshingParams {
    /// `n_s`, the number of azimuth sectors in a full turn (360°), or `None` (the default) to
    /// derive it from the cloud: `n_s = round(returns per ring per turn / returns_per_sector)`,
    /// where the returns per ring are the 90th percentile over rings (rings that see the sky
    /// have fewer returns, they should not widen the sectors) scaled to a full turn when the scan
    /// covers only part of it, clamped to `16..=65536`. Set it to compare meshes of different
    /// clouds at the same angular resolution. Valid: `3..=65536`.
    pub azimuth_sectors: Option<u32>,
    /// How many returns of one ring a sector should hold when `azimuth_sectors` is `None`
    /// (default 5: a VLS-128 with 1800 returns per ring gets 360 sectors of 1°, KITTI's HDL-64
    /// with about 2150 gets 430). The paper asks for sectors that hold at most about two point
    /// groups, i.e. at most one depth edge: 1° is 17 cm at 10 m, about a pole's width, so a
    /// sector rarely holds more than an object and what is behind it. Flat and smooth surfaces
    /// lose nothing to wide sectors, and depth edges keep their last return anyway (split groups
    /// keep their outermost points), so the width mostly sets the polygon count: about 0.45
    /// triangles per point with 5 (0.55 with 4, 0.38 with 6). Lower it for finer meshes of close,
    /// curved objects, raise it for fewer triangles. Valid: `0.5..=1000`.
    pub returns_per_sector: f32,
    /// `d_limit` at zero range, in metres (default 0.2): a sector whose points are all closer to
    /// each other than the limit becomes one vertex at their mean, otherwise its points are split
    /// at depth steps larger than the limit (see [`sectors`]). It is the smallest depth step that
    /// is kept as an edge. Raise it for noisy lidars (more than ~5 cm range noise), lower it to
    /// keep small steps (kerbs) as edges. Valid: > 0.
    pub group_distance_limit_m: f32,
    /// How fast the limit grows with range, in sector widths (default 1): the limit for a group
    /// at mean range `r` is `group_distance_limit_m + k · (2π / n_s) · r`. The points of one sector
    /// are spread over about one sector width of arc, so with `k = 1` a surface facing the sensor
    /// is one group at any range while depth steps larger than a sector's arc still split.
    /// `0` gives the paper's constant limit (far surfaces then keep almost every point). Valid:
    /// `0..=100`.
    pub group_distance_limit_sector_widths: f32,
    /// `α_limit`, in radians (default 3°): a triangle is kept only when the angle between its
    /// normal and the line of sight from the lidar to its centroid is at most `90° − α_limit`.
    /// Larger values drop more of the edge-on slivers that bridge depth discontinuities, but also
    /// real surfaces seen at grazing angles: with 3°, ground seen from 1.7 m height is kept out to
    /// about 32 m; with 2°, to about 49 m, but more bridges survive. Valid: `0 ≤ α < 5°` (the
    /// paper's bound); `0` keeps every non-degenerate triangle.
    pub grazing_angle_limit_rad: f32,
    /// How many times a sector's points may be split by range before the parts are kept as they
    /// are (default 2: up to four parts, e.g. a pole, a car and a wall behind each other). Each
    /// part adds up to two vertices; more depth makes cluttered scenes (vegetation) heavier.
    /// Valid: `1..=4`.
    pub max_split_depth: u32,
    /// Points closer to the lidar than this, in metres, are dropped before meshing (default 1.0):
    /// returns from the vehicle itself and from the sensor's housing. Lower it for a lidar mounted
    /// low on a bumper when calibration features are closer than a metre. Valid: `≥ 0`.
    pub min_range_m: f32,
}

impl Default for MeshingParams {
    fn default() -> Self {
        MeshingParams {
            azimuth_sectors: None,
            returns_per_sector: 5.0,
            group_distance_limit_m: 0.2,
            group_distance_limit_sector_widths: 1.0,
            grazing_angle_limit_rad: 3f32.to_radians(),
            max_split_depth: 2,
            min_range_m: 1.0,
        }
    }
}

impl MeshingParams {
    /// Checks every field against its documented range.
    ///
    /// # Errors
    /// [`MeshError::InvalidParameter`] naming the first field out of range.
    pub fn validate(&self) -> Result<(), MeshError> {
        let invalid = |name: &'static str, value: f64, expected: &'static str| {
            Err(MeshError::InvalidParameter {
                name,
                value,
                expected,
            })
        };
        if let Some(n) = self.azimuth_sectors
            && !(3..=65_536).contains(&n)
        {
            return invalid(
                "azimuth_sectors",
                f64::from(n),
                "3..=65536, or None to derive it from the cloud",
            );
        }
        let r = self.returns_per_sector;
        if !(0.5..=1000.0).contains(&r) {
            return invalid("returns_per_sector", f64::from(r), "0.5..=1000 (default 5)");
        }
        let d = self.group_distance_limit_m;
        if !(d > 0.0 && d.is_finite()) {
            return invalid(
                "group_distance_limit_m",
                f64::from(d),
                "a finite distance > 0 m (default 0.2)",
            );
        }
        let k = self.group_distance_limit_sector_widths;
        if !(0.0..=100.0).contains(&k) {
            return invalid(
                "group_distance_limit_sector_widths",
                f64::from(k),
                "0..=100 (default 1)",
            );
        }
        let a = self.grazing_angle_limit_rad;
        if !(0.0..MAX_GRAZING_ANGLE_LIMIT_RAD).contains(&a) {
            return invalid(
                "grazing_angle_limit_rad",
                f64::from(a),
                "0 <= angle < 5° (0.0873 rad), the paper's bound (default 3° = 0.0524 rad)",
            );
        }
        if !(1..=MAX_SPLIT_DEPTH).contains(&self.max_split_depth) {
            return invalid(
                "max_split_depth",
                f64::from(self.max_split_depth),
                "1..=4 (default 2)",
            );
        }
        let m = self.min_range_m;
        if !(m >= 0.0 && m.is_finite()) {
            return invalid(
                "min_range_m",
                f64::from(m),
                "a finite distance >= 0 m (default 1.0)",
            );
        }
        Ok(())
    }
}

/// Why a cloud could not be meshed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// A [`MeshingParams`] field is out of its documented range; the message says which range.
    /// Start from `MeshingParams::default()` and change only what you need.
    #[error("meshing parameter {name} = {value} is out of range: expected {expected}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    /// The cloud's `ring` field has a different length than its positions: the decoder that
    /// built the cloud is broken. Pass `rings: None` to fall back to scan order or elevation.
    #[error("the cloud has {rings} ring values for {points} points (expected one per point)")]
    RingFieldLength { rings: usize, points: usize },
    /// The cloud's intensities have a different length than its positions.
    #[error(
        "the cloud has {intensities} intensity values for {points} points (expected one per point)"
    )]
    IntensityFieldLength { intensities: usize, points: usize },
    /// Rows × sectors exceed [`sectors::MAX_SECTORS`]: the `ring` field holds too many distinct
    /// values, or `azimuth_sectors` is too large. Use fewer azimuth sectors.
    #[error(
        "{rows} rows × {columns} azimuth sectors exceed the limit of {max} sectors; use fewer azimuth sectors"
    )]
    TooManySectors {
        rows: usize,
        columns: usize,
        max: usize,
    },
}

/// A triangle mesh in the lidar frame, metres.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SurfaceMesh {
    /// Vertex positions in the lidar frame, metres.
    pub vertices_m: Vec<[f32; 3]>,
    /// One intensity per vertex (the mean of the grouped points, or the outermost point's own);
    /// 0 when the cloud has no intensities.
    pub vertex_intensities: Vec<f32>,
    /// Vertex indices, counter-clockwise seen from the lidar (normals face the sensor).
    pub triangles: Vec<[u32; 3]>,
}

/// Why a [`SurfaceMesh`] breaks its invariants.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InvalidMesh {
    /// `vertex_intensities` must have one entry per vertex.
    #[error("{intensities} vertex intensities for {vertices} vertices")]
    IntensityCount { intensities: usize, vertices: usize },
    /// A vertex coordinate or intensity is NaN or infinite.
    #[error("vertex {vertex} is not finite")]
    NonFiniteVertex { vertex: usize },
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle} refers to vertex {index}, but there are {vertices} vertices")]
    IndexOutOfRange {
        triangle: usize,
        index: u32,
        vertices: usize,
    },
    /// A triangle uses the same vertex twice, or its three vertices are collinear.
    #[error("triangle {triangle} {indices:?} is degenerate")]
    Degenerate { triangle: usize, indices: [u32; 3] },
}

impl SurfaceMesh {
    /// Number of triangles.
    pub fn num_triangles(&self) -> usize {
        self.triangles.len()
    }

    /// True when the mesh has no triangle.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Checks the invariants: one intensity per vertex, finite vertices, indices in range, no
    /// degenerate triangle.
    ///
    /// # Errors
    /// The first broken invariant.
    pub fn validate(&self) -> Result<(), InvalidMesh> {
        let vertices = self.vertices_m.len();
        if self.vertex_intensities.len() != vertices {
            return Err(InvalidMesh::IntensityCount {
                intensities: self.vertex_intensities.len(),
                vertices,
            });
        }
        for (vertex, (p, i)) in self
            .vertices_m
            .iter()
            .zip(&self.vertex_intensities)
            .enumerate()
        {
            if !(p.iter().all(|c| c.is_finite()) && i.is_finite()) {
                return Err(InvalidMesh::NonFiniteVertex { vertex });
            }
        }
        for (triangle, &indices) in self.triangles.iter().enumerate() {
            if let Some(&index) = indices.iter().find(|&&i| i as usize >= vertices) {
                return Err(InvalidMesh::IndexOutOfRange {
                    triangle,
                    index,
                    vertices,
                });
            }
            let [a, b, c] = indices.map(|i| glam::Vec3::from(self.vertices_m[i as usize]));
            let is_distinct =
                indices[0] != indices[1] && indices[1] != indices[2] && indices[0] != indices[2];
            if !is_distinct || (b - a).cross(c - a).length_squared() <= 0.0 {
                return Err(InvalidMesh::Degenerate { triangle, indices });
            }
        }
        Ok(())
    }

    /// Panics with the broken invariant; `build_mesh` calls it in debug builds.
    ///
    /// # Panics
    /// When [`SurfaceMesh::validate`] fails.
    pub fn assert_valid(&self) {
        if let Err(e) = self.validate() {
            panic!("invalid surface mesh: {e}");
        }
    }
}

/// What [`build_mesh_with_info`] found out about the cloud, for logs and diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshInfo {
    /// Points that were meshed (after dropping those closer than `min_range_m`).
    pub points_used: usize,
    /// `n_z`: rows (laser rings) found.
    pub num_rows: u32,
    /// Where the rows came from.
    pub ring_source: Option<RingSource>,
    /// `n_s`: azimuth sectors in a full turn (given or derived).
    pub azimuth_sectors: u32,
    /// Columns actually laid out (fewer than `n_s` when the scan covers only part of the turn).
    pub num_columns: u32,
    /// True when the columns wrap around 360°.
    pub is_wrapping: bool,
}

/// Meshes a lidar sweep; see the module documentation. An empty cloud gives an empty mesh.
///
/// # Errors
/// [`MeshError`] when `params` are out of range or the cloud's fields disagree in length.
pub fn build_mesh(cloud: &PointCloud, params: &MeshingParams) -> Result<SurfaceMesh, MeshError> {
    build_mesh_with_info(cloud, params).map(|(mesh, _)| mesh)
}

/// [`build_mesh`], also returning what it found out about the cloud.
///
/// # Errors
/// As [`build_mesh`].
pub fn build_mesh_with_info(
    cloud: &PointCloud,
    params: &MeshingParams,
) -> Result<(SurfaceMesh, MeshInfo), MeshError> {
    params.validate()?;
    let num_points = cloud.positions_m.len();
    if let Some(rings) = &cloud.rings
        && rings.len() != num_points
    {
        return Err(MeshError::RingFieldLength {
            rings: rings.len(),
            points: num_points,
        });
    }
    if let Some(intensities) = &cloud.intensities
        && intensities.len() != num_points
    {
        return Err(MeshError::IntensityFieldLength {
            intensities: intensities.len(),
            points: num_points,
        });
    }

    let points = keep_points(cloud, params.min_range_m);
    let mut info = MeshInfo {
        points_used: points.position_m.len(),
        num_rows: 0,
        ring_source: None,
        azimuth_sectors: params.azimuth_sectors.unwrap_or(0),
        num_columns: 0,
        is_wrapping: false,
    };
    if points.position_m.is_empty() {
        return Ok((SurfaceMesh::default(), info));
    }
    let rows = rings::assign_rows(
        &points.azimuth_rad,
        &points.elevation_rad,
        points.ring.as_deref(),
    );
    let grid = Grid::new(
        &points.azimuth_rad,
        &rows.row_of_point,
        rows.num_rows,
        params,
    )?;
    info.num_rows = rows.num_rows;
    info.ring_source = Some(rows.source);
    info.azimuth_sectors = grid.azimuth_sectors;
    info.num_columns = grid.num_columns as u32;
    info.is_wrapping = grid.is_wrapping;

    let sectors = sectors::group_points(&grid, &points, &rows.row_of_point, params);
    drop(points);
    let test = TriangleTest::new(params.grazing_angle_limit_rad);
    let triangles =
        triangulate::triangulate(&grid, &sectors, test, DistanceLimit::new(&grid, params));
    let mesh = compact(sectors.vertices_m, sectors.vertex_intensities, triangles);
    if cfg!(debug_assertions) {
        mesh.assert_valid();
    }
    Ok((mesh, info))
}

/// The finite points at least `min_range_m` from the lidar, with their angles.
fn keep_points(cloud: &PointCloud, min_range_m: f32) -> KeptPoints {
    let n = cloud.positions_m.len();
    let mut kept = KeptPoints {
        position_m: Vec::with_capacity(n),
        azimuth_rad: Vec::new(),
        elevation_rad: Vec::new(),
        range_m: Vec::with_capacity(n),
        intensity: cloud.intensities.as_ref().map(|_| Vec::with_capacity(n)),
        ring: cloud.rings.as_ref().map(|_| Vec::with_capacity(n)),
    };
    // A point at the origin has no direction.
    let min_range_sq = min_range_m.max(1e-6).powi(2);
    for (i, &p) in cloud.positions_m.iter().enumerate() {
        let range_sq = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
        // Written so that NaN is dropped too.
        let is_kept = range_sq >= min_range_sq && range_sq.is_finite();
        if !is_kept {
            continue;
        }
        kept.position_m.push(p);
        kept.range_m.push(range_sq);
        if let (Some(out), Some(values)) = (&mut kept.intensity, &cloud.intensities) {
            out.push(if values[i].is_finite() {
                values[i]
            } else {
                0.0
            });
        }
        if let (Some(out), Some(values)) = (&mut kept.ring, &cloud.rings) {
            out.push(values[i]);
        }
    }
    // Angles in separate passes over plain slices, which vectorise.
    for range in &mut kept.range_m {
        *range = range.sqrt();
    }
    kept.azimuth_rad = kept
        .position_m
        .iter()
        .map(|p| geom::fast_atan2(p[1], p[0]))
        .collect();
    kept.elevation_rad = kept
        .position_m
        .iter()
        .map(|p| geom::fast_atan2(p[2], (p[0] * p[0] + p[1] * p[1]).sqrt()))
        .collect();
    kept
}

/// Drops the vertices no triangle uses and renumbers the rest, keeping their order (in place).
fn compact(
    mut vertices_m: Vec<[f32; 3]>,
    mut intensities: Vec<f32>,
    mut triangles: Vec<[u32; 3]>,
) -> SurfaceMesh {
    const UNUSED: u32 = u32::MAX;
    let mut new_index = vec![UNUSED; vertices_m.len()];
    for tri in &triangles {
        for &v in tri {
            new_index[v as usize] = 0;
        }
    }
    // Kept vertices move towards the front: the new index is never above the old one.
    let mut kept = 0;
    for (old, slot) in new_index.iter_mut().enumerate() {
        if *slot != UNUSED {
            *slot = kept as u32;
            vertices_m[kept] = vertices_m[old];
            intensities[kept] = intensities[old];
            kept += 1;
        }
    }
    vertices_m.truncate(kept);
    intensities.truncate(kept);
    for tri in &mut triangles {
        *tri = tri.map(|v| new_index[v as usize]);
    }
    SurfaceMesh {
        vertices_m,
        vertex_intensities: intensities,
        triangles,
    }
}
