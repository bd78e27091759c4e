//! Simulated spinning lidars.
//!
//! The lidar frame is x forward, y left, z up. A sweep fires every laser (ring) at every column.
//!
//! **Azimuth convention.** Column `c` of `N` looks along the azimuth
//! `φ_c = 2π · (c + ½) / N`, measured counterclockwise about +z from +x (so `φ = atan2(y, x)`
//! wrapped to `[0, 2π)`): column 0 looks just left of straight ahead, the columns then turn left,
//! through the back, to the right and end just right of straight ahead. With
//! [`PointOrder::RingMajor`] (KITTI's order) a ring's points therefore start just after azimuth
//! 0 and a new ring starts where `atan2(y, x)` wraps from a small negative to a small positive
//! value, never at ±180°.
//!
//! **Rings.** Ring 0 is the lowest laser, as the Velodyne ROS driver numbers them; the ring-major
//! order lists the highest ring first, as KITTI's files do.
//!
//! Ranges get Gaussian noise; rays that hit nothing within the maximum range (the sky, the far
//! end of a side street) give no return, so the holes in the cloud are real. Rays onto glass
//! return weakly from the pane, pass it and return from inside (a room's back wall, a car's
//! seats), or are lost.

use std::fmt;
use std::str::FromStr;

use glam::DVec3;

use super::noise::{gaussian, hash3, unit};
use super::scene::{PrimitiveId, Scene, SurfaceKind};
use crate::pose::RigidTransform;
use crate::scan::PointCloud;

/// The lidars [`LidarModel`] has presets for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum LidarPreset {
    /// Velodyne VLS-128 (Alpha Prime): 128 rings from −25° to +15°, dense near the horizon.
    #[default]
    Vls128,
    /// Velodyne HDL-64E as in KITTI: 64 rings from −24.9° to +2°.
    Hdl64,
    /// Velodyne VLP-16: 16 rings from −15° to +15°, 2° apart.
    Vlp16,
}

impl LidarPreset {
    /// Every preset.
    pub const ALL: [LidarPreset; 3] = [LidarPreset::Vls128, LidarPreset::Hdl64, LidarPreset::Vlp16];

    /// The name [`FromStr`] accepts: `vls128`, `hdl64` or `vlp16`.
    pub fn name(self) -> &'static str {
        match self {
            LidarPreset::Vls128 => "vls128",
            LidarPreset::Hdl64 => "hdl64",
            LidarPreset::Vlp16 => "vlp16",
        }
    }

    /// The sensor model of this preset.
    pub fn model(self) -> LidarModel {
        match self {
            LidarPreset::Vls128 => LidarModel::vls128(),
            LidarPreset::Hdl64 => LidarModel::hdl64(),
            LidarPreset::Vlp16 => LidarModel::vlp16(),
        }
    }
}

impl fmt::Display for LidarPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A lidar name that is not a preset.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown lidar preset {name:?}: expected one of vls128, hdl64, vlp16")]
pub struct UnknownLidarPreset {
    /// The name that was given.
    pub name: String,
}

impl FromStr for LidarPreset {
    type Err = UnknownLidarPreset;

    /// Parses `vls128`, `hdl64` or `vlp16` (case and a `-` or `_` before the digits ignored).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let normalised: String = s
            .chars()
            .filter(|c| *c != '-' && *c != '_')
            .collect::<String>()
            .to_ascii_lowercase();
        LidarPreset::ALL
            .into_iter()
            .find(|p| p.name() == normalised)
            .ok_or_else(|| UnknownLidarPreset { name: s.to_owned() })
    }
}

impl From<LidarPreset> for LidarModel {
    fn from(preset: LidarPreset) -> Self {
        preset.model()
    }
}

/// A spinning multi-beam lidar.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarModel {
    /// The preset's name (or any label for a custom model).
    pub name: String,
    /// Elevation of each ring in radians, ring 0 (the lowest) first, ascending.
    pub elevations_rad: Vec<f64>,
    /// Columns (firings per laser) in one revolution.
    pub num_columns: u32,
    /// Returns closer than this are dropped (the sensor's blind zone), metres.
    pub min_range_m: f64,
    /// Surfaces farther than this give no return, metres.
    pub max_range_m: f64,
    /// Standard deviation of the Gaussian range noise, metres.
    pub range_noise_sigma_m: f64,
    /// Intensity of a perfect head-on reflector: 255 for Velodyne drivers, 1 for KITTI's
    /// reflectance.
    pub intensity_scale: f32,
    /// Intensities are rounded to multiples of this (1 for 8-bit drivers, 0.01 for KITTI).
    pub intensity_quantum: f32,
    /// Chance that a ray onto glass returns from the pane.
    pub glass_return_probability: f64,
    /// Chance that a ray onto glass passes it and returns from behind (inside the room or car);
    /// the rest of the rays onto glass give no return.
    pub behind_glass_return_probability: f64,
}

/// `n` values from `start` (exclusive unless `include_start`) to `end` (inclusive), evenly spaced.
fn spaced(start_deg: f64, end_deg: f64, n: u32, include_start: bool) -> impl Iterator<Item = f64> {
    let (offset, steps) = if include_start {
        (0.0, f64::from(n - 1))
    } else {
        (1.0, f64::from(n))
    };
    (0..n).map(move |i| {
        (start_deg + (end_deg - start_deg) * (f64::from(i) + offset) / steps).to_radians()
    })
}

impl LidarModel {
    /// Velodyne VLS-128: 128 rings from −25° to +15°, 0.11° apart between −4° and +3° and
    /// sparser above and below (an approximation of the real, non-uniform table), 1800 columns
    /// (0.2° at 10 Hz), 120 m range, 1.5 cm range noise, 8-bit intensity.
    pub fn vls128() -> Self {
        let elevations_rad = spaced(-25.0, -8.0, 16, true)
            .chain(spaced(-8.0, -4.0, 16, false))
            .chain(spaced(-4.0, 3.0, 64, false))
            .chain(spaced(3.0, 7.0, 16, false))
            .chain(spaced(7.0, 15.0, 16, false))
            .collect();
        Self {
            name: "vls128".to_owned(),
            elevations_rad,
            num_columns: 1800,
            min_range_m: 1.0,
            max_range_m: 120.0,
            range_noise_sigma_m: 0.015,
            intensity_scale: 255.0,
            intensity_quantum: 1.0,
            glass_return_probability: 0.3,
            behind_glass_return_probability: 0.5,
        }
    }

    /// Velodyne HDL-64E as KITTI recorded it: 64 rings, an upper block of 32 from +2° down to
    /// −8.33° (1/3° apart) and a lower block of 32 from −8.87° to −24.9°, 2000 columns,
    /// 120 m range, 2 cm range noise, reflectance in `[0, 1]` in steps of 0.01.
    pub fn hdl64() -> Self {
        let elevations_rad = spaced(-24.9, -8.87, 32, true)
            .chain(spaced(-8.33, 2.0, 32, true))
            .collect();
        Self {
            name: "hdl64".to_owned(),
            elevations_rad,
            num_columns: 2000,
            min_range_m: 1.0,
            max_range_m: 120.0,
            range_noise_sigma_m: 0.02,
            intensity_scale: 1.0,
            intensity_quantum: 0.01,
            glass_return_probability: 0.3,
            behind_glass_return_probability: 0.5,
        }
    }

    /// Velodyne VLP-16: 16 rings from −15° to +15°, 2° apart, 1800 columns, 100 m range,
    /// 2 cm range noise, 8-bit intensity.
    pub fn vlp16() -> Self {
        Self {
            name: "vlp16".to_owned(),
            elevations_rad: spaced(-15.0, 15.0, 16, true).collect(),
            num_columns: 1800,
            min_range_m: 0.5,
            max_range_m: 100.0,
            range_noise_sigma_m: 0.02,
            intensity_scale: 255.0,
            intensity_quantum: 1.0,
            glass_return_probability: 0.3,
            behind_glass_return_probability: 0.5,
        }
    }

    /// Number of rings.
    pub fn num_rings(&self) -> usize {
        self.elevations_rad.len()
    }

    /// Azimuth of a column in radians, in `(0, 2π)`; see the module documentation.
    pub fn column_azimuth_rad(&self, column: u32) -> f64 {
        core::f64::consts::TAU * (f64::from(column) + 0.5) / f64::from(self.num_columns)
    }
}

/// The order of the points in the cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PointOrder {
    /// Ring by ring, the highest ring first, each ring by increasing azimuth from 0: KITTI's order.
    #[default]
    RingMajor,
    /// Column by column (increasing azimuth), each column from ring 0 up: a driver's firing order.
    ColumnMajor,
}

/// How to simulate a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOptions {
    /// Seed of the range and intensity noise and of the glass dropouts.
    pub seed: u64,
    /// Whether the cloud carries the `ring` of each point (KITTI's clouds do not).
    pub include_ring_field: bool,
    /// The order of the points.
    pub point_order: PointOrder,
    /// `frame_id` of the cloud.
    pub frame_id: String,
}

impl Default for SweepOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            include_ring_field: true,
            point_order: PointOrder::RingMajor,
            frame_id: "lidar".to_owned(),
        }
    }
}

/// A simulated sweep and what each point hit.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// The points in the lidar frame.
    pub cloud: PointCloud,
    /// For each point, the scene primitive it hit.
    pub primitive_ids: Vec<PrimitiveId>,
}

/// Fires every laser of `model` at every column from the pose `world_from_lidar` in `scene`.
pub fn simulate_sweep(
    scene: &Scene,
    model: &LidarModel,
    world_from_lidar: &RigidTransform,
    options: &SweepOptions,
) -> Sweep {
    let num_rings = model.num_rings();
    let num_columns = model.num_columns as usize;
    let ring_trig: Vec<(f64, f64)> = model
        .elevations_rad
        .iter()
        .map(|e| (e.cos(), e.sin()))
        .collect();
    let column_trig: Vec<(f64, f64)> = (0..model.num_columns)
        .map(|c| {
            let azimuth = model.column_azimuth_rad(c);
            (azimuth.cos(), azimuth.sin())
        })
        .collect();
    let origin = world_from_lidar.translation_m;
    let capacity = num_rings * num_columns;
    let mut positions_m = Vec::with_capacity(capacity);
    let mut intensities = Vec::with_capacity(capacity);
    let mut rings = Vec::with_capacity(capacity);
    let mut primitive_ids = Vec::with_capacity(capacity);

    let mut fire = |ring: usize, column: usize| {
        let (cos_e, sin_e) = ring_trig[ring];
        let (cos_a, sin_a) = column_trig[column];
        let dir_in_lidar = DVec3::new(cos_e * cos_a, cos_e * sin_a, sin_e);
        let dir_in_world = world_from_lidar.transform_vector(dir_in_lidar);
        let Some(hit) = scene.intersect_within(origin, dir_in_world, model.max_range_m) else {
            return;
        };
        let (r, c) = (ring as i64, column as i64);
        let mut distance_m = hit.distance_m;
        let mut reflectance = hit.reflectance;
        if hit.surface.is_glass() {
            // Glass: a weak return from the pane, or the beam passes and returns from inside (the
            // back of a room, the seats of a car), or it is lost.
            let draw = unit(hash3(options.seed, r, c, 1));
            if draw >= model.glass_return_probability + model.behind_glass_return_probability {
                return;
            }
            if draw >= model.glass_return_probability {
                let (min_depth_m, max_depth_m) = match hit.surface {
                    SurfaceKind::CarGlass => (0.8, 1.8),
                    _ => (2.0, 6.0),
                };
                let cell = |v: f64| (v / 1.5).floor() as i64;
                let room = unit(hash3(
                    options.seed ^ 0x0F,
                    cell(hit.point.x),
                    cell(hit.point.y),
                    cell(hit.point.z),
                ));
                distance_m += min_depth_m + (max_depth_m - min_depth_m) * room;
                reflectance = 0.05 + 0.2 * room as f32;
            }
        }
        let range_m =
            distance_m + model.range_noise_sigma_m * gaussian(hash3(options.seed, r, c, 0));
        if range_m < model.min_range_m || range_m > model.max_range_m {
            return;
        }
        let cos_incidence = hit.normal.dot(dir_in_world).abs() as f32;
        let noise = 1.0 + 0.04 * gaussian(hash3(options.seed, r, c, 2)) as f32;
        let strength = (reflectance * (0.35 + 0.65 * cos_incidence) * noise).clamp(0.0, 1.0);
        let intensity = (strength * model.intensity_scale / model.intensity_quantum).round()
            * model.intensity_quantum;
        let point = dir_in_lidar * range_m;
        positions_m.push([point.x as f32, point.y as f32, point.z as f32]);
        intensities.push(intensity);
        rings.push(ring as u16);
        primitive_ids.push(hit.primitive);
    };

    match options.point_order {
        PointOrder::RingMajor => {
            for ring in (0..num_rings).rev() {
                for column in 0..num_columns {
                    fire(ring, column);
                }
            }
        }
        PointOrder::ColumnMajor => {
            for column in 0..num_columns {
                for ring in 0..num_rings {
                    fire(ring, column);
                }
            }
        }
    }

    let cloud = PointCloud {
        frame_id: options.frame_id.clone(),
        positions_m,
        intensities: Some(intensities),
        rings: options.include_ring_field.then_some(rings),
    };
    Sweep {
        cloud,
        primitive_ids,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_and_have_their_ring_tables() {
        for preset in LidarPreset::ALL {
            assert_eq!(preset.name().parse::<LidarPreset>(), Ok(preset));
            assert_eq!(preset.to_string().parse::<LidarPreset>(), Ok(preset));
        }
        assert_eq!("VLS-128".parse::<LidarPreset>(), Ok(LidarPreset::Vls128));
        assert!("hdl32".parse::<LidarPreset>().is_err());

        let expectations = [
            (LidarPreset::Vls128, 128, -25.0, 15.0),
            (LidarPreset::Hdl64, 64, -24.9, 2.0),
            (LidarPreset::Vlp16, 16, -15.0, 15.0),
        ];
        for (preset, num_rings, lowest_deg, highest_deg) in expectations {
            let model = preset.model();
            assert_eq!(model.num_rings(), num_rings, "{preset}");
            let e = &model.elevations_rad;
            assert!(
                (e[0].to_degrees() - lowest_deg).abs() < 1e-9,
                "{preset}: {}",
                e[0].to_degrees()
            );
            assert!(
                (e[num_rings - 1].to_degrees() - highest_deg).abs() < 1e-9,
                "{preset}"
            );
            assert!(
                e.windows(2).all(|w| w[1] > w[0] + 0.05_f64.to_radians()),
                "{preset}: rings not ascending"
            );
        }
        // The VLS-128's rings are non-uniform: dense near the horizon, sparse at the bottom.
        let e = LidarModel::vls128().elevations_rad;
        let gaps_deg: Vec<f64> = e.windows(2).map(|w| (w[1] - w[0]).to_degrees()).collect();
        let min_gap = gaps_deg.iter().copied().fold(f64::INFINITY, f64::min);
        let max_gap = gaps_deg.iter().copied().fold(0.0, f64::max);
        assert!(min_gap < 0.12 && max_gap > 1.0, "gaps {min_gap}..{max_gap}");
    }

    #[test]
    fn column_azimuths_never_sit_on_the_ring_seam() {
        let model = LidarModel::vlp16();
        let first = model.column_azimuth_rad(0);
        let last = model.column_azimuth_rad(model.num_columns - 1);
        assert!(first > 0.0 && first < 0.01);
        assert!(last < core::f64::consts::TAU && last > core::f64::consts::TAU - 0.01);
    }
}
