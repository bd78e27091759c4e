//! Image side of the refinement: grey levels, Canny-like edges (non-maximum suppressed,
//! hysteresis) split by orientation, and one exact Euclidean distance transform per orientation.
//! Coarse to fine happens in the loss, not in a pyramid: the distance maps keep full resolution
//! and the robust scale shrinks from stage to stage.
//!
//! Orientation channels: an edge pixel's gradient direction `θ` (mod 180°) puts it in every channel
//! whose centre (0°, 45°, 90°, 135°) is within [`CHANNEL_HALF_WIDTH_RAD`] of `θ`, so each pixel
//! is in two channels. A lidar edge is matched against the channel nearest to its own image-space
//! normal: an edge only attracts lidar edges of a similar direction (within about 70°), which
//! keeps vertical pole edges from being pulled onto horizontal kerbs and much of the clutter of
//! foliage away.

use crate::camera::CameraModel;
use crate::scan::RgbImage;

/// Orientation channels of the edge maps.
pub(crate) const NUM_CHANNELS: usize = 4;
/// An image edge belongs to a channel when its gradient direction is this close to the channel's
/// centre (radians, 50°: the four channels overlap a little).
const CHANNEL_HALF_WIDTH_RAD: f32 = 50.0 * std::f32::consts::PI / 180.0;
/// Images are never halved below this width, pixels (whatever [`EdgeParams::max_width_px`]
/// says).
const MIN_WORKING_WIDTH_PX: u32 = 16;
/// The soft maps' blur is at least this, pixels: a narrower Gaussian is finer than the grid.
const MIN_SOFT_SIGMA_PX: f64 = 0.5;
/// Gradients are normalised by at least this, so that a zero gradient gives a zero normal, not
/// NaN.
const MIN_GRADIENT_LENGTH: f32 = 1e-12;

/// How edges are found and how far the distance maps reach.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EdgeParams {
    /// Images wider than this are halved (2×2 averaging) until they are not, pixels.
    pub max_width_px: u32,
    /// Gradients weaker than this (grey levels in `[0, 1]` per pixel, after a σ ≈ 1 px blur) are
    /// never edges: a flat or noise-only image has none.
    pub min_gradient: f32,
    /// The hysteresis' strong threshold is this quantile of the non-maximum-suppressed gradient
    /// magnitudes that pass `min_gradient`.
    pub strong_quantile: f32,
    /// The weak threshold is this fraction of the strong one.
    pub weak_fraction: f32,
    /// An edge has full strength (1, in the soft maps) from this many times the strong
    /// threshold; weaker ones in proportion.
    pub full_strength_factor: f32,
    /// No edge has less strength than this, however weak its gradient (it passed the
    /// hysteresis, so it is an edge).
    pub min_strength: f32,
    /// Distances are capped here (pixels of the working image).
    pub max_distance_px: f32,
    /// Half-size of the window in which the edge density ("clutter") is measured, pixels.
    pub clutter_radius_px: usize,
}

impl Default for EdgeParams {
    fn default() -> Self {
        Self {
            max_width_px: 2048,
            min_gradient: 0.02,
            strong_quantile: 0.5,
            weak_fraction: 0.4,
            full_strength_factor: 2.0,
            min_strength: 0.2,
            max_distance_px: 40.0,
            clutter_radius_px: 7,
        }
    }
}

/// A single-channel float image.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Grey {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Grey {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// The grey value at a sub-pixel position (bilinear); `None` outside the image.
    #[inline]
    pub(crate) fn sample(&self, u: f64, v: f64) -> Option<f64> {
        bilinear(&self.data, self.width, self.height, u, v).map(|(value, _, _)| value)
    }
}

/// Luminance (Rec. 601 weights) in `[0, 1]`.
pub(crate) fn grey_from_rgb(image: &RgbImage) -> Grey {
    let width = image.width as usize;
    let height = image.height as usize;
    let data = image
        .pixels
        .chunks_exact(3)
        .take(width * height)
        .map(|p| {
            (0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0
        })
        .collect();
    Grey {
        width,
        height,
        data,
    }
}

/// Halves the image by averaging 2×2 blocks (edge pixels repeated for odd sizes), matching
/// [`CameraModel::scaled`]`(0.5)`: sizes rounded, pixel edges (not centres) scaled.
pub(crate) fn downsample(image: &Grey, width: usize, height: usize) -> Grey {
    let mut data = vec![0.0; width * height];
    for y in 0..height {
        let y0 = (2 * y).min(image.height - 1);
        let y1 = (2 * y + 1).min(image.height - 1);
        for x in 0..width {
            let x0 = (2 * x).min(image.width - 1);
            let x1 = (2 * x + 1).min(image.width - 1);
            data[y * width + x] =
                0.25 * (image.at(x0, y0) + image.at(x1, y0) + image.at(x0, y1) + image.at(x1, y1));
        }
    }
    Grey {
        width,
        height,
        data,
    }
}

/// Separable binomial blur `[1 4 6 4 1] / 16` (σ ≈ 1 px), borders clamped.
fn blur(image: &Grey) -> Grey {
    const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
    let (w, h) = (image.width, image.height);
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        let row = &image.data[y * w..(y + 1) * w];
        for x in 0..w {
            let mut s = 0.0;
            for (k, weight) in K.iter().enumerate() {
                let xx = (x + k).saturating_sub(2).min(w - 1);
                s += weight * row[xx];
            }
            tmp[y * w + x] = s;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for (k, weight) in K.iter().enumerate() {
            let yy = (y + k).saturating_sub(2).min(h - 1);
            let src = &tmp[yy * w..(yy + 1) * w];
            let dst = &mut out[y * w..(y + 1) * w];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += weight * s;
            }
        }
    }
    Grey {
        width: w,
        height: h,
        data: out,
    }
}

/// An edge pixel, localised to a fraction of a pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct EdgeRecord {
    /// Sub-pixel position (pixel centres at integers): the gradient maximum across the edge.
    pub position: [f32; 2],
    /// Unit gradient direction (the edge's normal).
    pub normal: [f32; 2],
    /// Gradient magnitude relative to [`EdgeParams::full_strength_factor`] times the strong
    /// threshold, in `[`[`EdgeParams::min_strength`]`, 1]`.
    pub strength: f32,
    /// Bit `c` set when the edge belongs to orientation channel `c`.
    pub channels: u8,
}

/// The working image: the scaled camera, its edges, and for each orientation channel the
/// nearest edge of every pixel.
#[derive(Debug, Clone)]
pub(crate) struct EdgeLevel {
    /// The camera for this image's size.
    pub camera: CameraModel,
    /// Pixels of this image per pixel of the full image.
    pub scale: f64,
    pub width: usize,
    pub height: usize,
    /// The edge pixels.
    pub edges: Vec<EdgeRecord>,
    /// Per channel and pixel: the index in `edges` of the nearest edge of that channel.
    pub nearest: [NearestEdgeMap; NUM_CHANNELS],
    /// Edges further than this from a point are no match for it (pixels).
    pub max_distance_px: f64,
    /// Edge pixels found.
    pub num_edge_pixels: usize,
    /// Fraction of edge pixels around each pixel (foliage, gravel and other texture is cluttered:
    /// an edge point there can match almost anything).
    pub clutter: Vec<f32>,
    /// The grey image, lightly blurred (σ ≈ 1 px), for the intensity term.
    pub grey: Grey,
}

impl EdgeLevel {
    /// [`Self::clutter`] at a pixel (nearest), 1 outside the image.
    pub(crate) fn clutter_at(&self, u: f64, v: f64) -> f32 {
        match self.pixel_index(u, v) {
            Some(i) => self.clutter[i],
            None => 1.0,
        }
    }

    #[inline]
    fn pixel_index(&self, u: f64, v: f64) -> Option<usize> {
        let (x, y) = ((u + 0.5).floor(), (v + 0.5).floor());
        let is_inside = x >= 0.0 && y >= 0.0 && x < self.width as f64 && y < self.height as f64;
        is_inside.then(|| y as usize * self.width + x as usize)
    }

    /// The signed distance from `(u, v)` to the line through the nearest edge of `channel`, along
    /// that edge's normal, and the normal; `None` outside the image or with no edge of the
    /// channel within [`Self::max_distance_px`].
    #[inline]
    pub(crate) fn residual(&self, channel: usize, u: f64, v: f64) -> Option<(f64, [f64; 2])> {
        let i = self.pixel_index(u, v)?;
        let k = self.nearest[channel].nearest[i];
        if k == u32::MAX {
            return None;
        }
        let e = &self.edges[k as usize];
        let (dx, dy) = (u - f64::from(e.position[0]), v - f64::from(e.position[1]));
        if dx * dx + dy * dy > self.max_distance_px * self.max_distance_px {
            return None;
        }
        let n = [f64::from(e.normal[0]), f64::from(e.normal[1])];
        Some((n[0] * dx + n[1] * dy, n))
    }
}

/// Soft distance maps: each channel's edges, weighted by strength, splatted at their sub-pixel
/// positions and blurred with a Gaussian of `sigma_px`, normalised so that an isolated straight
/// edge of full strength peaks at 1. The soft distance `D = σ √(−2 ln B)` equals the distance to
/// an isolated full-strength edge, is larger for weak edges, and is 0 where edges crowd (clutter:
/// no pull either way).
#[derive(Debug, Clone)]
pub(crate) struct SoftEdgeMaps {
    pub sigma_px: f64,
    width: usize,
    height: usize,
    maps: [Vec<f32>; NUM_CHANNELS],
    /// `B` below which no edge is near (`D` beyond the cap).
    min_response: f64,
}

impl SoftEdgeMaps {
    /// The maps of `level` at scale `sigma_px`, `D` capped at `max_distance_px`.
    pub(crate) fn build(level: &EdgeLevel, sigma_px: f64, max_distance_px: f64) -> Self {
        let (w, h) = (level.width, level.height);
        let sigma_px = sigma_px.max(MIN_SOFT_SIGMA_PX);
        let normalisation = ((std::f64::consts::TAU).sqrt() * sigma_px) as f32;
        let maps = std::array::from_fn(|channel| {
            let mut impulses = vec![0.0f32; w * h];
            for e in level
                .edges
                .iter()
                .filter(|e| e.channels & (1 << channel) != 0)
            {
                let (x, y) = (e.position[0], e.position[1]);
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                for (dx, dy, weight) in [
                    (0, 0, (1.0 - fx) * (1.0 - fy)),
                    (1, 0, fx * (1.0 - fy)),
                    (0, 1, (1.0 - fx) * fy),
                    (1, 1, fx * fy),
                ] {
                    let (xx, yy) = (x0 as isize + dx, y0 as isize + dy);
                    if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                        impulses[yy as usize * w + xx as usize] += weight * e.strength;
                    }
                }
            }
            let mut blurred = gaussian_blur(&impulses, w, h, sigma_px);
            blurred.iter_mut().for_each(|b| *b *= normalisation);
            blurred
        });
        let cap = max_distance_px.max(sigma_px);
        Self {
            sigma_px,
            width: w,
            height: h,
            maps,
            min_response: (-0.5 * (cap / sigma_px).powi(2)).exp(),
        }
    }

    /// The soft distance at `(u, v)` and its gradient; `None` outside the image or with no edge
    /// within the cap.
    #[inline]
    pub(crate) fn residual(&self, channel: usize, u: f64, v: f64) -> Option<(f64, [f64; 2])> {
        let (b, bu, bv) = bilinear(&self.maps[channel], self.width, self.height, u, v)?;
        if b <= self.min_response {
            return None;
        }
        if b >= 1.0 {
            return Some((0.0, [0.0, 0.0]));
        }
        let s2 = self.sigma_px * self.sigma_px;
        let d = (-2.0 * s2 * b.ln()).sqrt();
        if d < 1e-9 {
            return Some((0.0, [0.0, 0.0]));
        }
        let factor = -s2 / (b * d);
        Some((d, [factor * bu, factor * bv]))
    }
}

/// A Gaussian blur approximated by three box blurs per axis (zero outside the image).
fn gaussian_blur(data: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    // Three boxes of width 2r + 1 have variance 3 · ((2r + 1)² − 1) / 12 = r (r + 1).
    let radius = ((0.25 + sigma * sigma).sqrt() - 0.5).round().max(1.0) as usize;
    let mut a = data.to_vec();
    let mut b = vec![0.0f32; w * h];
    for _ in 0..3 {
        box_rows(&a, &mut b, w, h, radius);
        box_columns(&b, &mut a, w, h, radius);
    }
    a
}

fn box_rows(src: &[f32], dst: &mut [f32], w: usize, h: usize, r: usize) {
    let scale = 1.0 / (2 * r + 1) as f32;
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut dst[y * w..(y + 1) * w];
        let mut sum: f32 = row.iter().take(r.min(w)).sum();
        for x in 0..w {
            if x + r < w {
                sum += row[x + r];
            }
            if x > r {
                sum -= row[x - r - 1];
            }
            out[x] = sum * scale;
        }
    }
}

fn box_columns(src: &[f32], dst: &mut [f32], w: usize, h: usize, r: usize) {
    let scale = 1.0 / (2 * r + 1) as f32;
    let mut sums: Vec<f32> = (0..w)
        .map(|x| (0..r.min(h)).map(|y| src[y * w + x]).sum())
        .collect();
    for y in 0..h {
        for x in 0..w {
            if y + r < h {
                sums[x] += src[(y + r) * w + x];
            }
            if y > r {
                sums[x] -= src[(y - r - 1) * w + x];
            }
            dst[y * w + x] = sums[x] * scale;
        }
    }
}

/// Bilinear interpolation with its gradient; `None` outside `[0, w−1] × [0, h−1]`.
#[inline]
fn bilinear(data: &[f32], width: usize, height: usize, u: f64, v: f64) -> Option<(f64, f64, f64)> {
    let is_inside = u >= 0.0 && v >= 0.0 && u <= (width - 1) as f64 && v <= (height - 1) as f64;
    if !is_inside || width < 2 || height < 2 {
        return None;
    }
    let x0 = (u as usize).min(width - 2);
    let y0 = (v as usize).min(height - 2);
    let fx = u - x0 as f64;
    let fy = v - y0 as f64;
    let i = y0 * width + x0;
    let d00 = f64::from(data[i]);
    let d10 = f64::from(data[i + 1]);
    let d01 = f64::from(data[i + width]);
    let d11 = f64::from(data[i + width + 1]);
    let top = d00 + fx * (d10 - d00);
    let bottom = d01 + fx * (d11 - d01);
    let value = top + fy * (bottom - top);
    let du = (1.0 - fy) * (d10 - d00) + fy * (d11 - d01);
    let dv = bottom - top;
    Some((value, du, dv))
}

/// The edge distance maps of an image for its camera, at full resolution or, for images wider
/// than [`EdgeParams::max_width_px`], halved until they fit.
pub(crate) fn edge_level(image: &RgbImage, camera: &CameraModel, params: &EdgeParams) -> EdgeLevel {
    let mut grey = grey_from_rgb(image);
    let mut scale = 1.0;
    let mut level_camera = *camera;
    while grey.width > params.max_width_px.max(MIN_WORKING_WIDTH_PX) as usize {
        let next_width = (grey.width as f64 * 0.5).round() as usize;
        let next_height = ((grey.height as f64 * 0.5).round() as usize).max(1);
        grey = downsample(&grey, next_width, next_height);
        scale *= 0.5;
        level_camera = camera.scaled(scale);
        // `scaled` rounds the size the same way; keep them consistent whatever it does.
        level_camera.width = next_width as u32;
        level_camera.height = next_height as u32;
    }
    let (width, height) = (grey.width, grey.height);
    let blurred = blur(&grey);
    let (edges, nearest, clutter) = edge_maps(&blurred, params);
    EdgeLevel {
        camera: level_camera,
        scale,
        width,
        height,
        num_edge_pixels: edges.len(),
        edges,
        nearest,
        max_distance_px: f64::from(params.max_distance_px),
        clutter,
        grey: blurred,
    }
}

/// Canny-like edges of a blurred image (sub-pixel), the nearest-edge maps per channel and the
/// clutter map.
fn edge_maps(
    image: &Grey,
    params: &EdgeParams,
) -> (Vec<EdgeRecord>, [NearestEdgeMap; NUM_CHANNELS], Vec<f32>) {
    let (w, h) = (image.width, image.height);
    let gradients = Gradients::of(image);
    let (is_maximum, mut maxima) = gradient_maxima(&gradients, params);
    let (is_edge, strong_threshold) = hysteresis(&gradients, &is_maximum, &mut maxima, params);
    let (edges, record_of_pixel) = edge_records(&gradients, &is_edge, strong_threshold, params);
    let nearest = std::array::from_fn(|channel| {
        let seeds: Vec<u32> = record_of_pixel
            .iter()
            .map(|&k| {
                let is_in_channel =
                    k != u32::MAX && edges[k as usize].channels & (1 << channel) != 0;
                if is_in_channel { k } else { u32::MAX }
            })
            .collect();
        NearestEdgeMap::from_seeds(&seeds, w, h)
    });
    (
        edges,
        nearest,
        edge_density(&is_edge, w, h, params.clutter_radius_px),
    )
}

/// Sobel gradients of an image (zero on its border).
struct Gradients {
    width: usize,
    height: usize,
    gx: Vec<f32>,
    gy: Vec<f32>,
    magnitude: Vec<f32>,
}

impl Gradients {
    /// The gradients of `image`.
    fn of(image: &Grey) -> Self {
        let (w, h) = (image.width, image.height);
        let mut gx = vec![0.0f32; w * h];
        let mut gy = vec![0.0f32; w * h];
        let mut magnitude = vec![0.0f32; w * h];
        if w >= 3 && h >= 3 {
            for y in 1..h - 1 {
                for x in 1..w - 1 {
                    let a = |dx: isize, dy: isize| {
                        image.data[(y as isize + dy) as usize * w + (x as isize + dx) as usize]
                    };
                    let sx = (a(1, -1) + 2.0 * a(1, 0) + a(1, 1)
                        - a(-1, -1)
                        - 2.0 * a(-1, 0)
                        - a(-1, 1))
                        / 8.0;
                    let sy = (a(-1, 1) + 2.0 * a(0, 1) + a(1, 1)
                        - a(-1, -1)
                        - 2.0 * a(0, -1)
                        - a(1, -1))
                        / 8.0;
                    let i = y * w + x;
                    gx[i] = sx;
                    gy[i] = sy;
                    magnitude[i] = (sx * sx + sy * sy).sqrt();
                }
            }
        }
        Self {
            width: w,
            height: h,
            gx,
            gy,
            magnitude,
        }
    }

    /// The pixels before and after `(x, y)` along its gradient (quantised to 4 directions).
    fn across(&self, x: usize, y: usize) -> (usize, usize) {
        let i = y * self.width + x;
        let (dx, dy) = nms_direction(self.gx[i], self.gy[i]);
        let forward = ((y as isize + dy) as usize) * self.width + (x as isize + dx) as usize;
        let backward = ((y as isize - dy) as usize) * self.width + (x as isize - dx) as usize;
        (backward, forward)
    }
}

/// Non-maximum suppression along the gradient: which pixels are maxima across their edge (at
/// least [`EdgeParams::min_gradient`] strong), and their magnitudes in pixel order.
fn gradient_maxima(gradients: &Gradients, params: &EdgeParams) -> (Vec<bool>, Vec<f32>) {
    let (w, h) = (gradients.width, gradients.height);
    let magnitude = &gradients.magnitude;
    let mut is_maximum = vec![false; w * h];
    let mut maxima = Vec::new();
    if w >= 3 && h >= 3 {
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let i = y * w + x;
                let m = magnitude[i];
                if m < params.min_gradient {
                    continue;
                }
                let (j_back, j_fwd) = gradients.across(x, y);
                // Ties (a step exactly between two pixels) keep both; the sub-pixel fit puts
                // both at the step.
                if m >= magnitude[j_fwd] && m >= magnitude[j_back] && m > 0.0 {
                    is_maximum[i] = true;
                    maxima.push(m);
                }
            }
        }
    }
    (is_maximum, maxima)
}

/// Hysteresis: the edge pixels grown from strong maxima through 8-connected weak maxima, and
/// the strong threshold (a quantile of the `maxima`, which it reorders).
fn hysteresis(
    gradients: &Gradients,
    is_maximum: &[bool],
    maxima: &mut [f32],
    params: &EdgeParams,
) -> (Vec<bool>, f32) {
    let (w, h) = (gradients.width, gradients.height);
    let magnitude = &gradients.magnitude;
    let mut is_edge = vec![false; w * h];
    if maxima.is_empty() {
        return (is_edge, params.min_gradient);
    }
    let q = params.strong_quantile.clamp(0.0, 1.0);
    let k = ((maxima.len() - 1) as f32 * q) as usize;
    let (_, &mut strong, _) = maxima.select_nth_unstable_by(k, f32::total_cmp);
    let strong = strong.max(params.min_gradient);
    let weak = (strong * params.weak_fraction).max(params.min_gradient);
    let mut stack = Vec::new();
    for i in 0..w * h {
        if is_maximum[i] && magnitude[i] >= strong && !is_edge[i] {
            is_edge[i] = true;
            stack.push(i);
            while let Some(j) = stack.pop() {
                let (x, y) = (j % w, j / w);
                for ny in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                    for nx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                        let n = ny * w + nx;
                        if is_maximum[n] && !is_edge[n] && magnitude[n] >= weak {
                            is_edge[n] = true;
                            stack.push(n);
                        }
                    }
                }
            }
        }
    }
    (is_edge, strong)
}

/// The edge pixels as records, localised to a fraction of a pixel by a parabola through the
/// magnitudes across the edge, and each pixel's record index (`u32::MAX` where none).
fn edge_records(
    gradients: &Gradients,
    is_edge: &[bool],
    strong_threshold: f32,
    params: &EdgeParams,
) -> (Vec<EdgeRecord>, Vec<u32>) {
    let w = gradients.width;
    let Gradients {
        gx, gy, magnitude, ..
    } = gradients;
    let mut record_of_pixel = vec![u32::MAX; is_edge.len()];
    let mut edges = Vec::new();
    for i in 0..is_edge.len() {
        if !is_edge[i] {
            continue;
        }
        let (x, y) = (i % w, i / w);
        let (dx, dy) = nms_direction(gx[i], gy[i]);
        let (backward, forward) = gradients.across(x, y);
        let (m_back, m0, m_fwd) = (magnitude[backward], magnitude[i], magnitude[forward]);
        let curvature = m_back - 2.0 * m0 + m_fwd;
        let offset = if curvature < 0.0 {
            (0.5 * (m_back - m_fwd) / curvature).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let length = (gx[i] * gx[i] + gy[i] * gy[i])
            .sqrt()
            .max(MIN_GRADIENT_LENGTH);
        let theta = gy[i].atan2(gx[i]);
        let channels = (0..NUM_CHANNELS)
            .filter(|&c| {
                let centre = c as f32 * std::f32::consts::PI / NUM_CHANNELS as f32;
                angular_distance_mod_pi(theta, centre) < CHANNEL_HALF_WIDTH_RAD
            })
            .fold(0u8, |bits, c| bits | (1 << c));
        record_of_pixel[i] = edges.len() as u32;
        edges.push(EdgeRecord {
            position: [x as f32 + offset * dx as f32, y as f32 + offset * dy as f32],
            normal: [gx[i] / length, gy[i] / length],
            strength: (m0 / (params.full_strength_factor * strong_threshold))
                .clamp(params.min_strength, 1.0),
            channels,
        });
    }
    (edges, record_of_pixel)
}

/// The neighbour direction along a gradient, quantised to 4 directions (for non-maximum
/// suppression): `(dx, dy)` with `dx ≥ 0`.
#[inline]
fn nms_direction(gx: f32, gy: f32) -> (isize, isize) {
    let (ax, ay) = (gx.abs(), gy.abs());
    // tan(22.5°) ≈ 0.4142.
    if ay <= 0.4142 * ax {
        (1, 0)
    } else if ax <= 0.4142 * ay {
        (0, 1)
    } else if (gx > 0.0) == (gy > 0.0) {
        (1, 1)
    } else {
        (1, -1)
    }
}

/// The fraction of edge pixels in the `(2r + 1)²` window around each pixel (box filter by
/// running sums).
fn edge_density(is_edge: &[bool], w: usize, h: usize, radius: usize) -> Vec<f32> {
    let mut rows = vec![0u32; w * h];
    for y in 0..h {
        let mut sum = 0u32;
        let line = &is_edge[y * w..(y + 1) * w];
        // Window [x − r, x + r] clamped.
        for &is_edge_pixel in &line[..radius.min(w)] {
            sum += u32::from(is_edge_pixel);
        }
        for x in 0..w {
            if x + radius < w {
                sum += u32::from(line[x + radius]);
            }
            if x > radius {
                sum -= u32::from(line[x - radius - 1]);
            }
            rows[y * w + x] = sum;
        }
    }
    let area = ((2 * radius + 1) * (2 * radius + 1)) as f32;
    let mut density = vec![0.0f32; w * h];
    for x in 0..w {
        let mut sum = 0u32;
        for y in 0..radius.min(h) {
            sum += rows[y * w + x];
        }
        for y in 0..h {
            if y + radius < h {
                sum += rows[(y + radius) * w + x];
            }
            if y > radius {
                sum -= rows[(y - radius - 1) * w + x];
            }
            density[y * w + x] = sum as f32 / area;
        }
    }
    density
}

/// `|a − b|` for directions that are equal modulo π, in `[0, π/2]`.
pub(crate) fn angular_distance_mod_pi(a: f32, b: f32) -> f32 {
    let pi = std::f32::consts::PI;
    let d = (a - b).rem_euclid(pi);
    d.min(pi - d)
}

/// The channel whose centre is nearest to an image-space edge normal `(nx, ny)`.
pub(crate) fn channel_of_normal(nx: f64, ny: f64) -> usize {
    let theta = ny.atan2(nx).rem_euclid(std::f64::consts::PI);
    let step = std::f64::consts::PI / NUM_CHANNELS as f64;
    ((theta / step).round() as usize) % NUM_CHANNELS
}

/// For every pixel, the nearest seed (in the Euclidean sense) of a seed map.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct NearestEdgeMap {
    /// The seed's value (an edge index) or `u32::MAX` when there is none.
    pub nearest: Vec<u32>,
}

impl NearestEdgeMap {
    /// The exact Euclidean feature transform (Felzenszwalb & Huttenlocher's distance transform,
    /// keeping the argmin) of a map whose seeds are the entries other than `u32::MAX`.
    pub(crate) fn from_seeds(seeds: &[u32], width: usize, height: usize) -> Self {
        const FAR: f64 = 1e20;
        let n = width.max(height);
        let mut f = vec![0.0; n];
        let mut d = vec![0.0; n];
        let mut arg = vec![0usize; n];
        let mut v = vec![0usize; n];
        let mut z = vec![0.0; n + 1];
        // Columns: squared distance to and row of the nearest seed in the column.
        let mut column_distance = vec![FAR; width * height];
        let mut column_row = vec![0u32; width * height];
        for x in 0..width {
            for y in 0..height {
                f[y] = if seeds[y * width + x] == u32::MAX {
                    FAR
                } else {
                    0.0
                };
            }
            distance_1d(
                &f[..height],
                &mut d[..height],
                &mut arg[..height],
                &mut v,
                &mut z,
            );
            for y in 0..height {
                column_distance[y * width + x] = d[y];
                column_row[y * width + x] = arg[y] as u32;
            }
        }
        let mut nearest = vec![u32::MAX; width * height];
        for y in 0..height {
            f[..width].copy_from_slice(&column_distance[y * width..(y + 1) * width]);
            distance_1d(
                &f[..width],
                &mut d[..width],
                &mut arg[..width],
                &mut v,
                &mut z,
            );
            for x in 0..width {
                if d[x] >= 0.5 * FAR {
                    continue;
                }
                let sx = arg[x];
                let sy = column_row[y * width + sx] as usize;
                nearest[y * width + x] = seeds[sy * width + sx];
            }
        }
        Self { nearest }
    }
}

/// One-dimensional squared distance transform of `f` into `d` (lower envelope of parabolas), with
/// the index of the minimising sample in `arg`.
fn distance_1d(f: &[f64], d: &mut [f64], arg: &mut [usize], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    let intersection = |q: usize, p: usize| {
        ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q - p) as f64)
    };
    for q in 1..n {
        let mut s = intersection(q, v[k]);
        // z[0] is −∞, so this stops at k = 0 at the latest.
        while s <= z[k] {
            k -= 1;
            s = intersection(q, v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    let mut k = 0usize;
    for (q, out) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let dq = q as f64 - p as f64;
        *out = dq * dq + f[p];
        arg[q] = p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feature_transform_finds_the_nearest_seed() {
        let (w, h) = (23, 17);
        let mut seeds = vec![u32::MAX; w * h];
        let pts = [(3usize, 4usize), (15, 12), (20, 2)];
        for (k, &(x, y)) in pts.iter().enumerate() {
            seeds[y * w + x] = k as u32;
        }
        let map = NearestEdgeMap::from_seeds(&seeds, w, h);
        for y in 0..h {
            for x in 0..w {
                let distance = |k: usize| {
                    let dx = x as f64 - pts[k].0 as f64;
                    let dy = y as f64 - pts[k].1 as f64;
                    (dx * dx + dy * dy).sqrt()
                };
                let best = (0..pts.len()).map(distance).fold(f64::INFINITY, f64::min);
                let found = map.nearest[y * w + x] as usize;
                assert!((distance(found) - best).abs() < 1e-9, "at ({x}, {y})");
            }
        }
        let empty = NearestEdgeMap::from_seeds(&vec![u32::MAX; w * h], w, h);
        assert!(empty.nearest.iter().all(|&k| k == u32::MAX));
    }

    #[test]
    fn vertical_step_is_an_edge_in_the_horizontal_channel_only() {
        let (w, h) = (64usize, 48usize);
        let pixels: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let v = if i % w < 30 { 40 } else { 200 };
                [v, v, v]
            })
            .collect();
        let image = RgbImage {
            width: w as u32,
            height: h as u32,
            pixels,
        };
        let camera = CameraModel::pinhole(w as u32, h as u32, 50.0, 50.0, 31.5, 23.5);
        let level = edge_level(&image, &camera, &EdgeParams::default());
        assert!(level.num_edge_pixels > 30);
        // The step lies between pixels 29 and 30; its gradient points along +u: channel 0 (0°)
        // sees it there, to a small fraction of a pixel, channel 2 (90°) does not.
        let (r, n) = level.residual(0, 29.5, 24.0).unwrap();
        assert!(r.abs() < 0.1, "{r}");
        assert!((n[0] - 1.0).abs() < 1e-6);
        let (r, _) = level.residual(0, 33.0, 10.0).unwrap();
        assert!((r - 3.5).abs() < 0.1, "{r}");
        assert!(level.residual(2, 29.5, 24.0).is_none());
        assert_eq!(channel_of_normal(1.0, 0.02), 0);
        assert_eq!(channel_of_normal(0.0, -1.0), 2);
        assert_eq!(channel_of_normal(-1.0, -1.0), 1);

        let flat = RgbImage {
            width: w as u32,
            height: h as u32,
            pixels: vec![128; w * h * 3],
        };
        let flat_level = edge_level(&flat, &camera, &EdgeParams::default());
        assert_eq!(flat_level.num_edge_pixels, 0);
    }
}
