//! Normalised information distance (NID) between the lidar's reflectance and the image's grey
//! level at the projected points: `NID = (H(X, Y) − I(X; Y)) / H(X, Y) = 2 − (H(X) + H(Y)) / H(X, Y)`,
//! 0 when one determines the other, 1 when they are independent. Dense (every visible point, not
//! only edges) and blind to the sign of the relation, it judges alignment at a larger scale than
//! the edges do. The joint histogram uses linear (two-bin) assignment on both axes so that the
//! value changes smoothly with the pose.

use glam::DVec3;

use super::RefineOptions;
use super::image::EdgeLevel;
use super::visibility::ZBuffer;
use crate::pose::RigidTransform;

/// Histogram bins per axis.
const BINS: usize = 16;

/// The reflectance is mapped to `[0, 1]` between these percentiles of the chosen points, so
/// that a few very bright returns (retro-reflectors) do not squeeze the rest into one bin.
const REFLECTANCE_PERCENTILES: (usize, usize) = (2, 98);

/// The points and reflectances the term uses.
#[derive(Debug, Clone)]
pub(crate) struct NidTerm {
    /// Points in the start camera frame.
    q: Vec<DVec3>,
    /// Reflectance mapped to `[0, 1]` (between [`REFLECTANCE_PERCENTILES`]).
    intensity: Vec<f32>,
    /// Fewer points than this on the image make the term uninformative.
    min_points_in_view: usize,
}

impl NidTerm {
    /// The visible points at `delta` (at most [`RefineOptions::nid_max_points`], evenly
    /// subsampled), or `None` when the cloud has no usable reflectance or fewer than
    /// [`RefineOptions::nid_min_points`] are in view.
    pub(crate) fn build(
        cloud_in_start: &[DVec3],
        intensities: Option<&[f32]>,
        level: &EdgeLevel,
        delta: &RigidTransform,
        zbuffer: &ZBuffer,
        options: &RefineOptions,
    ) -> Option<Self> {
        let intensities = intensities.filter(|i| i.len() == cloud_in_start.len())?;
        let mut visible = Vec::new();
        for (k, q) in cloud_in_start.iter().enumerate() {
            let p = delta.transform_point(*q);
            let Some(uv) = level.camera.project(p) else {
                continue;
            };
            if level.camera.contains_pixel(uv) && zbuffer.is_visible(uv, p.length()) {
                visible.push(k);
            }
        }
        if visible.len() < options.nid_min_points {
            return None;
        }
        let stride = visible.len().div_ceil(options.nid_max_points.max(1));
        let chosen: Vec<usize> = visible.into_iter().step_by(stride).collect();
        let mut sorted: Vec<f32> = chosen.iter().map(|&k| intensities[k]).collect();
        sorted.sort_by(f32::total_cmp);
        let (low_percentile, high_percentile) = REFLECTANCE_PERCENTILES;
        let lo = sorted[sorted.len() * low_percentile / 100];
        let hi = sorted[sorted.len() * high_percentile / 100];
        // Positive test, so that NaN fails it too.
        let has_spread = hi > lo;
        if !has_spread {
            return None;
        }
        Some(Self {
            q: chosen.iter().map(|&k| cloud_in_start[k]).collect(),
            intensity: chosen
                .iter()
                .map(|&k| ((intensities[k] - lo) / (hi - lo)).clamp(0.0, 1.0))
                .collect(),
            min_points_in_view: options.nid_min_points_in_view,
        })
    }

    /// NID at `delta` (1 when fewer than [`RefineOptions::nid_min_points_in_view`] points land
    /// on the image).
    pub(crate) fn value(&self, level: &EdgeLevel, delta: &RigidTransform) -> f64 {
        let mut joint = [[0.0f64; BINS]; BINS];
        let mut total = 0.0;
        let rotation = delta.rotation_matrix();
        let scale = (BINS - 1) as f64;
        for (q, &intensity) in self.q.iter().zip(&self.intensity) {
            let p = rotation * *q + delta.translation_m;
            let Some(uv) = level.camera.project(p) else {
                continue;
            };
            let Some(grey) = level.grey.sample(uv.x, uv.y) else {
                continue;
            };
            let (a, fa) = split(f64::from(intensity) * scale);
            let (b, fb) = split(grey.clamp(0.0, 1.0) * scale);
            joint[a][b] += (1.0 - fa) * (1.0 - fb);
            joint[(a + 1).min(BINS - 1)][b] += fa * (1.0 - fb);
            joint[a][(b + 1).min(BINS - 1)] += (1.0 - fa) * fb;
            joint[(a + 1).min(BINS - 1)][(b + 1).min(BINS - 1)] += fa * fb;
            total += 1.0;
        }
        if total < self.min_points_in_view as f64 {
            return 1.0;
        }
        let entropy = |p: f64| if p > 0.0 { -p * p.ln() } else { 0.0 };
        let mut h_joint = 0.0;
        let mut marginal_a = [0.0f64; BINS];
        let mut marginal_b = [0.0f64; BINS];
        for (a, row) in joint.iter().enumerate() {
            for (b, &count) in row.iter().enumerate() {
                let p = count / total;
                h_joint += entropy(p);
                marginal_a[a] += p;
                marginal_b[b] += p;
            }
        }
        let h_a: f64 = marginal_a.iter().map(|&p| entropy(p)).sum();
        let h_b: f64 = marginal_b.iter().map(|&p| entropy(p)).sum();
        if h_joint <= 0.0 {
            return 1.0;
        }
        (2.0 - (h_a + h_b) / h_joint).clamp(0.0, 1.0)
    }
}

/// The bin below `x` and the fraction towards the next.
#[inline]
fn split(x: f64) -> (usize, f64) {
    let floor = x.floor().max(0.0);
    (floor as usize, x - floor)
}
