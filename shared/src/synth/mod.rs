//! Synthetic scans: a procedural street seen by a simulated spinning lidar and a camera.
//!
//! [`synthesize`] builds a [`Scan`] exactly like one decoded from a vehicle's upload — a lidar
//! sweep, one distorted camera image with its intrinsics, and the `/tf_static` tree with a
//! deliberately wrong camera extrinsic — together with the truth it was made from. Everything is a
//! pure function of [`SynthOptions`] (no IO, no clock, no global randomness), so the same seed
//! always gives the same scan, on every platform.
//!
//! - [`scene`]: primitives with camera colours and lidar reflectances, and a ray caster.
//! - [`street`]: the procedural street.
//! - [`lidar`]: spinning lidar presets and the sweep simulation.
//! - [`render`]: the camera image by ray casting through [`CameraModel::unproject`].
//!
//! Frames: the street frame is the ego vehicle's `base_link` (x forward along the road, y left,
//! z up, on the ground); the lidar frame is x forward, y left, z up; the camera frame is the
//! optical frame (x right, y down, z forward).

pub mod lidar;
mod noise;
pub mod render;
pub mod scene;
pub mod street;

use glam::{DMat3, DQuat, DVec3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub use lidar::{LidarModel, LidarPreset, PointOrder, UnknownLidarPreset};
pub use render::Supersampling;
pub use scene::{PrimitiveId, Scene, Shadows};

use crate::camera::{CameraModel, Distortion};
use crate::pose::RigidTransform;
use crate::scan::{CameraFrame, FrameTransform, Scan};

/// The vehicle frame every transform hangs from.
pub const BASE_FRAME: &str = "base_link";
/// The lidar's frame and its cloud's `frame_id`.
pub const LIDAR_FRAME: &str = "lidar";
/// The point cloud topic.
pub const LIDAR_TOPIC: &str = "/lidar/points";
/// The camera's name: the `frame_id` of its image and `CameraInfo`.
pub const CAMERA_NAME: &str = "camera_front_optical";
/// The camera's image topic (a `CompressedImage`).
pub const CAMERA_IMAGE_TOPIC: &str = "/camera/front/image_raw/compressed";
/// The camera's `CameraInfo` topic.
pub const CAMERA_INFO_TOPIC: &str = "/camera/front/camera_info";
/// How the image is meant to be encoded in the scan.
pub const CAMERA_IMAGE_ENCODING: &str = "png";
/// The range of the initial guess's rotation error, degrees (as a bent bumper would).
pub const GUESS_ROTATION_ERROR_DEG: (f64, f64) = (2.0, 6.0);
/// The range of the initial guess's translation error, metres.
pub const GUESS_TRANSLATION_ERROR_M: (f64, f64) = (0.05, 0.25);

/// What to synthesize.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthOptions {
    /// The lidar (see [`LidarPreset::model`]).
    pub lidar: LidarModel,
    /// Seed of everything: the street, the mounts, the sensor noise and the guess's error.
    pub seed: u64,
    /// Image width in pixels; the focal length scales with it (1000 px at 1920).
    pub image_width: u32,
    /// Image height in pixels.
    pub image_height: u32,
    /// Whether the cloud has a `ring` field (KITTI's clouds do not).
    pub include_ring_field: bool,
    /// The order of the lidar points.
    pub point_order: PointOrder,
    /// Rays per camera pixel.
    pub supersampling: Supersampling,
    /// Whether the renderer casts shadows.
    pub shadows: Shadows,
    /// The camera's lens.
    pub lens: Lens,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            lidar: LidarModel::vls128(),
            seed: 0,
            image_width: 1920,
            image_height: 1200,
            include_ring_field: true,
            point_order: PointOrder::RingMajor,
            supersampling: Supersampling::Edges,
            shadows: Shadows::Cast,
            lens: Lens::PlumbBob,
        }
    }
}

impl SynthOptions {
    /// The defaults with this lidar preset and seed.
    pub fn new(preset: LidarPreset, seed: u64) -> Self {
        Self {
            lidar: preset.model(),
            seed,
            ..Self::default()
        }
    }
}

/// The truth about one camera of a synthetic scan.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraTruth {
    /// The camera's name ([`CameraFrame::name`]).
    pub name: String,
    /// The true extrinsic: maps lidar points into the camera optical frame.
    pub camera_from_lidar: RigidTransform,
    /// Rotation angle between the truth and the scan's initial guess, radians.
    pub initial_guess_error_rad: f64,
    /// Distance between the truth's and the guess's translations, metres.
    pub initial_guess_error_m: f64,
}

/// A synthetic scan and the truth it was made from.
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticScan {
    /// The scan, as a vehicle would upload it (the camera's TF is the wrong guess).
    pub scan: Scan,
    /// The truth per camera, in the order of `scan.cameras`.
    pub truth: Vec<CameraTruth>,
    /// The scene, in the street frame (= `base_link`).
    pub scene: Scene,
    /// The lidar's true (and published) pose on the vehicle.
    pub base_from_lidar: RigidTransform,
    /// For each lidar point, the scene primitive it hit.
    pub lidar_primitive_ids: Vec<PrimitiveId>,
}

/// A rotation from Euler angles in degrees: yaw about z, then pitch about y, then roll about x
/// (`R = Rz(yaw) · Ry(pitch) · Rx(roll)`).
fn rotation_from_ypr_deg(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> DQuat {
    DQuat::from_rotation_z(yaw_deg.to_radians())
        * DQuat::from_rotation_y(pitch_deg.to_radians())
        * DQuat::from_rotation_x(roll_deg.to_radians())
}

/// A standard normal sample (Box–Muller).
pub(crate) fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
}

/// A direction uniformly distributed on the unit sphere.
pub(crate) fn random_unit_vector(rng: &mut ChaCha8Rng) -> DVec3 {
    loop {
        let v = DVec3::new(
            standard_normal(rng),
            standard_normal(rng),
            standard_normal(rng),
        );
        if let Some(unit) = v.try_normalize() {
            return unit;
        }
    }
}

/// The vehicle's wrong belief of an extrinsic, as `tools/scan_to_mcap.py` makes it: a rotation of
/// 2–6° about a random axis and a shift of 5–25 cm in a random direction, applied on the lidar
/// side: `guess = camera_from_lidar · delta`.
pub fn perturb(camera_from_lidar: &RigidTransform, seed: u64) -> RigidTransform {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (min_deg, max_deg) = GUESS_ROTATION_ERROR_DEG;
    let angle_rad = rng.random_range(min_deg..max_deg).to_radians();
    let axis = random_unit_vector(&mut rng);
    let shift_direction = random_unit_vector(&mut rng);
    let (min_m, max_m) = GUESS_TRANSLATION_ERROR_M;
    let shift_m = shift_direction * rng.random_range(min_m..max_m);
    let delta = RigidTransform::new(DQuat::from_axis_angle(axis, angle_rad), shift_m);
    camera_from_lidar.compose(&delta)
}

/// The synthetic camera's lens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Lens {
    /// fx = fy = 1000 px at 1920 px width (scaled with the width), moderate barrel distortion
    /// (`plumb_bob`): about 100° across.
    #[default]
    PlumbBob,
    /// A fisheye (`equidistant`, Kannala–Brandt) that spans about 155° across the image width.
    Fisheye,
}

impl Lens {
    /// The camera of this lens for an image of `width` × `height` pixels, the principal point a
    /// few pixels off centre.
    pub fn camera_model(self, width: u32, height: u32) -> CameraModel {
        let scale = f64::from(width) / 1920.0;
        let (focal_px, distortion) = match self {
            Lens::PlumbBob => (
                1000.0 * scale,
                Distortion::PlumbBob {
                    k1: -0.21,
                    k2: 0.048,
                    p1: 0.0006,
                    p2: -0.0004,
                    k3: 0.0,
                },
            ),
            // Half the width at θ_d = 75°.
            Lens::Fisheye => (
                0.5 * f64::from(width) / 75f64.to_radians(),
                Distortion::Equidistant {
                    k1: -0.02,
                    k2: 0.003,
                    k3: 0.0,
                    k4: 0.0,
                },
            ),
        };
        CameraModel {
            width,
            height,
            fx: focal_px,
            fy: focal_px,
            cx: 0.5 * (f64::from(width) - 1.0) + 4.0 * scale,
            cy: 0.5 * (f64::from(height) - 1.0) - 3.0 * scale,
            distortion,
        }
    }
}

/// The synthetic camera of [`Lens::PlumbBob`].
pub fn camera_model(width: u32, height: u32) -> CameraModel {
    Lens::PlumbBob.camera_model(width, height)
}

/// The optical frame's axes in `base_link` when the camera looks straight ahead: optical x (right)
/// is base −y, optical y (down) is base −z, optical z (forward) is base x.
fn base_from_optical_level() -> DQuat {
    DQuat::from_mat3(&DMat3::from_cols(DVec3::NEG_Y, DVec3::NEG_Z, DVec3::X))
}

/// Where the sensors sit on the vehicle, varied a little by the seed: the lidar on the roof
/// (about 1.9 m up), the camera behind the windscreen (about 1.4 m up) looking forward, pitched
/// down by 1–3°.
fn mounts(seed: u64) -> (RigidTransform, RigidTransform) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut around =
        |centre: f64, half_width: f64| rng.random_range(centre - half_width..centre + half_width);
    let base_from_lidar = RigidTransform::new(
        rotation_from_ypr_deg(around(0.0, 1.0), around(0.0, 0.5), around(0.0, 0.5)),
        DVec3::new(around(1.0, 0.1), around(0.0, 0.05), around(1.9, 0.05)),
    );
    let camera_tilt = rotation_from_ypr_deg(around(0.0, 0.8), around(2.0, 1.0), around(0.0, 0.4));
    let base_from_camera = RigidTransform::new(
        camera_tilt * base_from_optical_level(),
        DVec3::new(around(1.8, 0.1), around(0.0, 0.1), around(1.4, 0.05)),
    );
    (base_from_lidar, base_from_camera)
}

/// A sub-seed for one part of the synthesis.
fn sub_seed(seed: u64, part: u64) -> u64 {
    noise::mix64(seed ^ noise::mix64(part))
}

/// Synthesizes a scan of the street for `options.seed`.
pub fn synthesize(options: &SynthOptions) -> SyntheticScan {
    let seed = options.seed;
    let scene = street::street(seed);
    let (base_from_lidar, base_from_camera) = mounts(sub_seed(seed, 1));

    let sweep_options = lidar::SweepOptions {
        seed: sub_seed(seed, 2),
        include_ring_field: options.include_ring_field,
        point_order: options.point_order,
        frame_id: LIDAR_FRAME.to_owned(),
    };
    let sweep = lidar::simulate_sweep(&scene, &options.lidar, &base_from_lidar, &sweep_options);

    let model = options
        .lens
        .camera_model(options.image_width, options.image_height);
    let render_options = render::RenderOptions {
        supersampling: options.supersampling,
        shadows: options.shadows,
        seed: sub_seed(seed, 3),
        ..render::RenderOptions::default()
    };
    let image = render::render_image(&scene, &model, &base_from_camera, &render_options);

    let camera_from_lidar = base_from_camera.inverse().compose(&base_from_lidar);
    let guess = perturb(&camera_from_lidar, sub_seed(seed, 4));
    let (initial_guess_error_rad, initial_guess_error_m) = camera_from_lidar.distance_to(&guess);
    let base_from_camera_believed = base_from_lidar.compose(&guess.inverse());

    let camera = CameraFrame {
        name: CAMERA_NAME.to_owned(),
        image_topic: CAMERA_IMAGE_TOPIC.to_owned(),
        info_topic: CAMERA_INFO_TOPIC.to_owned(),
        image_encoding: CAMERA_IMAGE_ENCODING.to_owned(),
        image,
        model,
        camera_from_lidar_guess: guess,
    };
    let transforms = vec![
        FrameTransform {
            parent: BASE_FRAME.to_owned(),
            child: LIDAR_FRAME.to_owned(),
            parent_from_child: base_from_lidar,
            is_static: true,
        },
        FrameTransform {
            parent: BASE_FRAME.to_owned(),
            child: CAMERA_NAME.to_owned(),
            parent_from_child: base_from_camera_believed,
            is_static: true,
        },
    ];
    let scan = Scan {
        lidar_topic: LIDAR_TOPIC.to_owned(),
        lidar: sweep.cloud,
        cameras: vec![camera],
        transforms,
        warnings: Vec::new(),
    };
    let truth = vec![CameraTruth {
        name: CAMERA_NAME.to_owned(),
        camera_from_lidar,
        initial_guess_error_rad,
        initial_guess_error_m,
    }];
    SyntheticScan {
        scan,
        truth,
        scene,
        base_from_lidar,
        lidar_primitive_ids: sweep.primitive_ids,
    }
}

#[cfg(test)]
mod tests;
