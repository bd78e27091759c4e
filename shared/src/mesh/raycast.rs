//! Ray casting against a [`SurfaceMesh`]: picking a surface point (the client's anchors, every
//! frame while one is dragged in XR) through a [`RayIndex`], and the brute-force cast that the
//! projection's CPU reference and the index's tests trust.

use glam::DVec3;

use super::SurfaceMesh;

impl SurfaceMesh {
    /// The smallest `t > 0` with `origin + t · direction` on a triangle (both faces count, as
    /// the shaders draw without culling). Möller–Trumbore, every triangle tested: for picking
    /// (one ray per click) and test scenes, not per pixel of a real mesh.
    pub fn ray_hit(&self, origin: DVec3, direction: DVec3) -> Option<f64> {
        self.ray_hit_within(origin, direction, 0.0, f64::INFINITY)
    }

    /// Each triangle's corners, leaving out triangles with an out-of-range vertex index.
    fn triangle_corners(&self) -> impl Iterator<Item = [DVec3; 3]> + '_ {
        let vertex = |index: u32| {
            self.vertices_m
                .get(index as usize)
                .map(|v| DVec3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])))
        };
        self.triangles
            .iter()
            .filter_map(move |t| Some([vertex(t[0])?, vertex(t[1])?, vertex(t[2])?]))
    }

    /// [`Self::ray_hit`] with `t` restricted to `(min_t, max_t)`.
    pub fn ray_hit_within(
        &self,
        origin: DVec3,
        direction: DVec3,
        min_t: f64,
        max_t: f64,
    ) -> Option<f64> {
        nearest_hit(
            self.triangle_corners(),
            origin,
            direction,
            min_t,
            max_t,
            None,
        )
    }
}

/// Triangles per leaf of a [`RayIndex`].
const LEAF_TRIANGLES: usize = 4;

/// Boxes are grown by this much (metres) so that a hit on a triangle's edge, which Möller–Trumbore
/// computes with rounding, is never outside its box.
const BOX_PADDING_M: f64 = 1e-4;

/// A bounding-volume hierarchy over a mesh's triangles: the same hits as
/// [`SurfaceMesh::ray_hit_within`] (the same triangle test on the same numbers), in about
/// log(triangles) box tests instead of one test per triangle. It keeps its own copy of the
/// triangles, so it cannot be asked about a different mesh than it was built from.
#[derive(Debug, Clone, Default)]
pub struct RayIndex {
    nodes: Vec<BoxNode>,
    /// Triangle corners in leaf order.
    triangles: Vec<[DVec3; 3]>,
}

/// A box of the hierarchy: a leaf holds `count > 0` triangles from `first`; an inner node's
/// children are the next node and node `first`.
#[derive(Debug, Clone, Copy)]
struct BoxNode {
    min: DVec3,
    max: DVec3,
    first: u32,
    count: u32,
}

impl RayIndex {
    /// Builds the hierarchy (median splits along the widest axis of the triangles' centres).
    /// Triangles with an out-of-range vertex index are left out, as the brute-force cast does.
    pub fn new(mesh: &SurfaceMesh) -> Self {
        let mut triangles: Vec<[DVec3; 3]> = mesh.triangle_corners().collect();
        let mut nodes = Vec::with_capacity(2 * triangles.len() / LEAF_TRIANGLES + 1);
        if !triangles.is_empty() {
            build(&mut nodes, &mut triangles, 0);
        }
        Self { nodes, triangles }
    }

    /// The smallest `t` in `(min_t, max_t)` with `origin + t · direction` on a triangle.
    pub fn hit_within(
        &self,
        origin: DVec3,
        direction: DVec3,
        min_t: f64,
        max_t: f64,
    ) -> Option<f64> {
        if self.nodes.is_empty() {
            return None;
        }
        let inverse_direction = direction.recip();
        let mut nearest: Option<f64> = None;
        let mut stack: Vec<usize> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(index) = stack.pop() {
            let node = self.nodes[index];
            let limit_t = nearest.unwrap_or(max_t);
            if !box_is_hit(&node, origin, inverse_direction, min_t, limit_t) {
                continue;
            }
            if node.count > 0 {
                let first = node.first as usize;
                let leaf = &self.triangles[first..first + node.count as usize];
                nearest = nearest_hit(
                    leaf.iter().copied(),
                    origin,
                    direction,
                    min_t,
                    max_t,
                    nearest,
                );
            } else {
                stack.push(node.first as usize);
                stack.push(index + 1);
            }
        }
        nearest
    }

    /// [`Self::hit_within`] for any `t > 0`.
    pub fn hit(&self, origin: DVec3, direction: DVec3) -> Option<f64> {
        self.hit_within(origin, direction, 0.0, f64::INFINITY)
    }

    /// Triangles indexed.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether no triangle is indexed.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }
}

/// Appends the subtree over `triangles` (which start at `offset` in the index's list) and
/// reorders them into leaf order. Recursion depth is about log2(n / LEAF_TRIANGLES).
fn build(nodes: &mut Vec<BoxNode>, triangles: &mut [[DVec3; 3]], offset: usize) {
    let (min, max) = triangles.iter().flatten().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(min, max), corner| (min.min(*corner), max.max(*corner)),
    );
    let index = nodes.len();
    nodes.push(BoxNode {
        min: min - BOX_PADDING_M,
        max: max + BOX_PADDING_M,
        first: offset as u32,
        count: triangles.len() as u32,
    });
    if triangles.len() <= LEAF_TRIANGLES {
        return;
    }
    let centre = |t: &[DVec3; 3]| t[0] + t[1] + t[2];
    let (low, high) = triangles.iter().fold(
        (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
        |(low, high), t| (low.min(centre(t)), high.max(centre(t))),
    );
    let extent = high - low;
    let axis = if extent.x >= extent.y && extent.x >= extent.z {
        0
    } else if extent.y >= extent.z {
        1
    } else {
        2
    };
    let half = triangles.len() / 2;
    triangles.select_nth_unstable_by(half, |a, b| centre(a)[axis].total_cmp(&centre(b)[axis]));
    let (left, right) = triangles.split_at_mut(half);
    build(nodes, left, offset);
    let right_index = nodes.len();
    build(nodes, right, offset + half);
    nodes[index].first = right_index as u32;
    nodes[index].count = 0;
}

/// The smallest hit `t` in `(min_t, max_t)` on `triangles`, or `nearest` if none is nearer.
fn nearest_hit(
    triangles: impl IntoIterator<Item = [DVec3; 3]>,
    origin: DVec3,
    direction: DVec3,
    min_t: f64,
    max_t: f64,
    mut nearest: Option<f64>,
) -> Option<f64> {
    for triangle in triangles {
        let Some(t) = ray_triangle(origin, direction, triangle) else {
            continue;
        };
        let is_in_range = t > min_t && t < max_t;
        if is_in_range && nearest.is_none_or(|best| t < best) {
            nearest = Some(t);
        }
    }
    nearest
}

/// Slab test: whether the ray meets the box for some `t` in `(min_t, max_t)`.
fn box_is_hit(
    node: &BoxNode,
    origin: DVec3,
    inverse_direction: DVec3,
    min_t: f64,
    max_t: f64,
) -> bool {
    let mut near_t = min_t;
    let mut far_t = max_t;
    for axis in 0..3 {
        let inverse = inverse_direction[axis];
        let (a, b) = (
            (node.min[axis] - origin[axis]) * inverse,
            (node.max[axis] - origin[axis]) * inverse,
        );
        if a.is_nan() || b.is_nan() {
            // Parallel to this slab with the origin on its boundary plane (0 · ∞): only the
            // other axes decide.
            continue;
        }
        near_t = near_t.max(a.min(b));
        far_t = far_t.min(a.max(b));
    }
    near_t <= far_t
}

/// Möller–Trumbore: the ray parameter of the hit with triangle `[a, b, c]`, if any (edges
/// included, degenerate and parallel cases excluded).
fn ray_triangle(origin: DVec3, direction: DVec3, [a, b, c]: [DVec3; 3]) -> Option<f64> {
    let edge_ab = b - a;
    let edge_ac = c - a;
    let p = direction.cross(edge_ac);
    let determinant = edge_ab.dot(p);
    let scale = edge_ab.length() * edge_ac.length() * direction.length();
    let is_parallel = determinant.abs() <= 1e-12 * scale;
    if is_parallel {
        return None;
    }
    let inverse_determinant = 1.0 / determinant;
    let from_a = origin - a;
    let barycentric_b = from_a.dot(p) * inverse_determinant;
    if !(0.0..=1.0).contains(&barycentric_b) {
        return None;
    }
    let q = from_a.cross(edge_ab);
    let barycentric_c = direction.dot(q) * inverse_determinant;
    let is_inside = barycentric_c >= 0.0 && barycentric_b + barycentric_c <= 1.0;
    if !is_inside {
        return None;
    }
    Some(edge_ac.dot(q) * inverse_determinant)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bumpy height field with some triangles facing every way and a few degenerate ones.
    fn rough_mesh() -> SurfaceMesh {
        let n = 40;
        let mut vertices_m = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let (x, y) = (f64::from(i) * 0.25, f64::from(j) * 0.25 - 5.0);
                let z = (x * 1.7).sin() * 0.6 + (y * 2.3).cos() * 0.4;
                vertices_m.push([x as f32 + 2.0, y as f32, z as f32]);
            }
        }
        let mut triangles = Vec::new();
        for i in 0..n - 1 {
            for j in 0..n - 1 {
                let at = |a: u32, b: u32| a * n + b;
                triangles.push([at(i, j), at(i + 1, j), at(i, j + 1)]);
                triangles.push([at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        // Degenerate, and an index past the end (left out by both).
        triangles.push([0, 0, 1]);
        triangles.push([0, 1, 99_999]);
        SurfaceMesh {
            vertex_intensities: vec![0.0; vertices_m.len()],
            vertices_m,
            triangles,
        }
    }

    #[test]
    fn the_index_finds_exactly_what_the_brute_force_cast_finds() {
        let mesh = rough_mesh();
        let index = RayIndex::new(&mesh);
        assert_eq!(index.len(), mesh.triangles.len() - 1);
        // A small deterministic generator (no rand in `shared`).
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut hits = 0;
        for i in 0..3000 {
            let origin = DVec3::new(
                uniform() * 14.0 - 2.0,
                uniform() * 14.0 - 7.0,
                uniform() * 6.0 - 3.0,
            );
            let mut direction = DVec3::new(uniform() - 0.5, uniform() - 0.5, uniform() - 0.5);
            // Axis-parallel rays too (infinite inverse components).
            match i % 7 {
                0 => direction.x = 0.0,
                1 => direction = DVec3::new(0.0, 0.0, -1.0),
                2 => direction = DVec3::new(1.0, 0.0, 0.0),
                _ => {}
            }
            let (min_t, max_t) = if i % 5 == 0 {
                (0.5, 4.0)
            } else {
                (0.0, f64::INFINITY)
            };
            let expected = mesh.ray_hit_within(origin, direction, min_t, max_t);
            let found = index.hit_within(origin, direction, min_t, max_t);
            assert_eq!(found, expected, "ray {i} from {origin} along {direction}");
            hits += usize::from(found.is_some());
        }
        assert!(
            hits > 500,
            "the rays hit the surface often enough to test it: {hits}"
        );
        // A ray through a shared vertex and one along a shared edge, from straight above.
        for (x, y) in [(2.25, -4.75), (2.25 + 0.125, -4.75)] {
            let origin = DVec3::new(x, y, 10.0);
            let down = DVec3::NEG_Z;
            assert_eq!(index.hit(origin, down), mesh.ray_hit(origin, down));
            assert!(index.hit(origin, down).is_some());
        }
        assert_eq!(
            RayIndex::new(&SurfaceMesh::default()).hit(DVec3::ZERO, DVec3::X),
            None
        );
    }
}
