//! Ray casting against a [`SurfaceMesh`]: picking a surface point (the client's anchors) and the
//! exact occlusion of the projection's CPU reference.

use glam::DVec3;

use super::SurfaceMesh;

impl SurfaceMesh {
    /// The smallest `t > 0` with `origin + t · direction` on a triangle (both faces count, as
    /// the shaders draw without culling). Möller–Trumbore, every triangle tested: for picking
    /// (one ray per click) and test scenes, not per pixel of a real mesh.
    pub fn ray_hit(&self, origin: DVec3, direction: DVec3) -> Option<f64> {
        self.ray_hit_within(origin, direction, 0.0, f64::INFINITY)
    }

    /// [`Self::ray_hit`] with `t` restricted to `(min_t, max_t)`.
    pub fn ray_hit_within(
        &self,
        origin: DVec3,
        direction: DVec3,
        min_t: f64,
        max_t: f64,
    ) -> Option<f64> {
        let mesh = self;
        let vertex = |index: u32| {
            mesh.vertices_m
                .get(index as usize)
                .map(|v| DVec3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])))
        };
        let mut nearest: Option<f64> = None;
        for triangle in &mesh.triangles {
            let (Some(a), Some(b), Some(c)) = (
                vertex(triangle[0]),
                vertex(triangle[1]),
                vertex(triangle[2]),
            ) else {
                continue;
            };
            let Some(t) = ray_triangle(origin, direction, [a, b, c]) else {
                continue;
            };
            let is_in_range = t > min_t && t < max_t;
            if is_in_range && nearest.is_none_or(|best| t < best) {
                nearest = Some(t);
            }
        }
        nearest
    }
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
