//! The geometry of the person's input, free of the browser: the desktop orbit view, picking rays,
//! the hand grab (with precision scaling), keyboard nudges per degree of freedom, where the lidar
//! sits in the headset's world, and the pose readout of the panel. Tested natively.

use glam::{DMat3, DMat4, DQuat, DVec2, DVec3, DVec4};
use xrcal_shared::mesh::RayIndex;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::render::{ClipConvention, NormalizedWindow};

/// The desktop viewer: orbits a target point of the lidar frame (z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitView {
    /// What the view looks at, lidar frame, metres.
    pub target_m: DVec3,
    /// Azimuth of the eye around the target, radians (0: the eye on −x, looking along +x).
    pub yaw_rad: f64,
    /// Elevation of the eye, radians (positive: above).
    pub pitch_rad: f64,
    /// Eye to target, metres.
    pub distance_m: f64,
    /// Vertical field of view, radians.
    pub fov_y_rad: f64,
}

impl OrbitView {
    /// Behind and above the camera at `lidar_from_camera`, looking where it looks, so the
    /// projected image starts out the right way up.
    pub fn behind(lidar_from_camera: &RigidTransform) -> Self {
        let forward = lidar_from_camera.transform_vector(DVec3::Z);
        let yaw_rad = forward.y.atan2(forward.x);
        let centre = lidar_from_camera.translation_m;
        Self {
            target_m: centre + 8.0 * DVec3::new(yaw_rad.cos(), yaw_rad.sin(), 0.0),
            yaw_rad,
            pitch_rad: 0.25,
            distance_m: 12.0,
            fov_y_rad: 60_f64.to_radians(),
        }
    }

    /// The eye, lidar frame.
    pub fn eye_m(&self) -> DVec3 {
        // The viewing direction: along the yaw, tilted down by the pitch.
        let direction = DVec3::new(
            self.yaw_rad.cos() * self.pitch_rad.cos(),
            self.yaw_rad.sin() * self.pitch_rad.cos(),
            -self.pitch_rad.sin(),
        );
        self.target_m - self.distance_m * direction
    }

    /// The viewer as a camera: optical frame (x right, y down, z forward) from the lidar frame.
    pub fn viewer_from_lidar(&self) -> RigidTransform {
        RigidTransform::optical_looking_at(self.eye_m(), self.target_m)
    }

    /// GL clip space (the canvas's convention) from the lidar frame for a canvas of `aspect` =
    /// width / height.
    pub fn clip_from_lidar(&self, aspect: f64) -> DMat4 {
        let near_m = (self.distance_m * 0.01).clamp(0.01, 0.5);
        let half_y = (self.fov_y_rad / 2.0).tan();
        let window = NormalizedWindow {
            min: DVec2::new(-half_y * aspect, -half_y),
            max: DVec2::new(half_y * aspect, half_y),
        };
        window.clip_from_camera(near_m, 2000.0, ClipConvention::GlCanvas)
            * self.viewer_from_lidar().to_mat4()
    }

    /// Turns the eye around the target by a mouse drag of `dx, dy` pixels.
    pub fn orbit(&mut self, dx_px: f64, dy_px: f64) {
        self.yaw_rad -= dx_px * 0.005;
        self.pitch_rad = (self.pitch_rad + dy_px * 0.005).clamp(-1.5, 1.5);
    }

    /// Slides eye and target in the view plane by a drag of `dx, dy` pixels on a canvas of
    /// `height_px`, so the point under the cursor stays under it at the target's depth.
    pub fn pan(&mut self, dx_px: f64, dy_px: f64, height_px: f64) {
        let metres_per_px = 2.0 * self.distance_m * (self.fov_y_rad / 2.0).tan() / height_px;
        let forward = (self.target_m - self.eye_m()).normalize_or_zero();
        let right = forward.cross(DVec3::Z).normalize_or_zero();
        let up = right.cross(forward);
        self.target_m += (-dx_px * right + dy_px * up) * metres_per_px;
    }

    /// Zooms by `steps` wheel notches (positive: closer).
    pub fn zoom(&mut self, steps: f64) {
        self.distance_m = (self.distance_m * 0.9_f64.powf(steps)).clamp(0.2, 500.0);
    }
}

/// A picking ray, lidar frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Where it starts, metres.
    pub origin_m: DVec3,
    /// Unit direction.
    pub direction: DVec3,
}

impl Ray {
    /// The ray through normalized device coordinates `(x, y)` (−1..1, y up) of a view whose
    /// GL clip matrix is `clip_from_lidar`.
    pub fn through_ndc(clip_from_lidar: &DMat4, ndc_x: f64, ndc_y: f64) -> Option<Self> {
        let lidar_from_clip = clip_from_lidar.inverse();
        let unproject = |z: f64| {
            let point = lidar_from_clip * DVec4::new(ndc_x, ndc_y, z, 1.0);
            (point.w.abs() > 1e-300).then(|| point.truncate() / point.w)
        };
        let near = unproject(-1.0)?;
        let far = unproject(1.0)?;
        let direction = (far - near).try_normalize()?;
        Some(Self {
            origin_m: near,
            direction,
        })
    }

    /// The nearest point where the ray meets the indexed mesh (either face), with its distance.
    pub fn hit(&self, mesh: &RayIndex) -> Option<(f64, DVec3)> {
        mesh.hit(self.origin_m, self.direction)
            .map(|t| (t, self.origin_m + t * self.direction))
    }
}

/// One degree of freedom of the camera, in its own optical frame (x right, y down, z forward).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dof {
    /// Move right (+) / left.
    X,
    /// Move down (+) / up.
    Y,
    /// Move forward (+) / back.
    Z,
    /// Tilt about the camera's x axis (pitch).
    Pitch,
    /// Pan about the camera's y axis (yaw).
    Yaw,
    /// Roll about the optical axis.
    Roll,
}

/// Moves the camera by `step` along or about `dof` in its own frame: metres for translations,
/// radians for rotations. Returns the new `camera_from_lidar`.
pub fn nudge(camera_from_lidar: &RigidTransform, dof: Dof, step: f64) -> RigidTransform {
    // A camera that moves by d (its frame) sees every point at p − d; one that turns by R sees
    // it at R⁻¹ p.
    let in_camera = match dof {
        Dof::X => RigidTransform::new(DQuat::IDENTITY, DVec3::new(-step, 0.0, 0.0)),
        Dof::Y => RigidTransform::new(DQuat::IDENTITY, DVec3::new(0.0, -step, 0.0)),
        Dof::Z => RigidTransform::new(DQuat::IDENTITY, DVec3::new(0.0, 0.0, -step)),
        Dof::Pitch => RigidTransform::new(DQuat::from_rotation_x(-step), DVec3::ZERO),
        Dof::Yaw => RigidTransform::new(DQuat::from_rotation_y(-step), DVec3::ZERO),
        Dof::Roll => RigidTransform::new(DQuat::from_rotation_z(-step), DVec3::ZERO),
    };
    in_camera.compose(camera_from_lidar)
}

/// A hand (controller grip) holding something: where the hand and the held thing were when the
/// squeeze began, both in the same frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grab {
    frame_from_hand_start: RigidTransform,
    frame_from_held_start: RigidTransform,
}

impl Grab {
    /// Starts holding `frame_from_held` with a hand at `frame_from_hand`.
    pub fn new(frame_from_hand: RigidTransform, frame_from_held: RigidTransform) -> Self {
        Self {
            frame_from_hand_start: frame_from_hand,
            frame_from_held_start: frame_from_held,
        }
    }

    /// Where the held thing is with the hand now at `frame_from_hand`: it follows the hand's
    /// motion since the start, scaled by `scale` (1: rigidly; 0.1: precision mode, a tenth of
    /// the hand's translation and of its rotation angle, about the hand's start position).
    pub fn held(&self, frame_from_hand: &RigidTransform, scale: f64) -> RigidTransform {
        let start = self.frame_from_hand_start.translation_m;
        let moved_m = frame_from_hand.translation_m - start;
        let turned = frame_from_hand.rotation * self.frame_from_hand_start.rotation.inverse();
        let turned_scaled = DQuat::from_scaled_axis(turned.to_scaled_axis() * scale);
        let to_origin = RigidTransform::new(DQuat::IDENTITY, -start);
        let rotate = RigidTransform::new(turned_scaled, DVec3::ZERO);
        let back = RigidTransform::new(DQuat::IDENTITY, start + moved_m * scale);
        back.compose(&rotate)
            .compose(&to_origin)
            .compose(&self.frame_from_held_start)
    }
}

/// Where the lidar frame sits in the headset's `local-floor` space (y up, −z ahead): a rigid
/// placement and a uniform scale (the thumbsticks move and scale the world).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldPlacement {
    /// Lidar frame (z up) turned into the floor space (y up).
    pub rotation: DQuat,
    /// The lidar origin in the floor space, metres.
    pub origin_m: DVec3,
    /// Floor-space metres per lidar metre.
    pub scale: f64,
}

impl Default for WorldPlacement {
    /// The lidar origin at eye height 1.5 m above the floor origin, its x axis (forward) ahead.
    fn default() -> Self {
        // Columns: where lidar x, y, z point in the floor space.
        let lidar_axes = DMat3::from_cols(
            DVec3::new(0.0, 0.0, -1.0),
            DVec3::new(-1.0, 0.0, 0.0),
            DVec3::new(0.0, 1.0, 0.0),
        );
        Self {
            rotation: DQuat::from_mat3(&lidar_axes),
            origin_m: DVec3::new(0.0, 1.5, 0.0),
            scale: 1.0,
        }
    }
}

impl WorldPlacement {
    /// Floor space from lidar frame, as a matrix (with the scale).
    pub fn floor_from_lidar(&self) -> DMat4 {
        DMat4::from_scale_rotation_translation(
            DVec3::splat(self.scale),
            self.rotation,
            self.origin_m,
        )
    }

    /// A floor-space pose (a controller) expressed in the lidar frame: the rotation is turned,
    /// the position scaled back to lidar metres.
    pub fn lidar_from_floor_pose(&self, floor_from_thing: &RigidTransform) -> RigidTransform {
        let inverse_rotation = self.rotation.inverse();
        RigidTransform::new(
            inverse_rotation * floor_from_thing.rotation,
            inverse_rotation * (floor_from_thing.translation_m - self.origin_m) / self.scale,
        )
    }

    /// Scales the world by `factor` about the floor-space point `pivot_m` (stays in place).
    pub fn scale_about(&mut self, factor: f64, pivot_m: DVec3) {
        let factor = factor.clamp(0.5, 2.0);
        let new_scale = (self.scale * factor).clamp(0.02, 20.0);
        let applied = new_scale / self.scale;
        self.origin_m = pivot_m + (self.origin_m - pivot_m) * applied;
        self.scale = new_scale;
    }
}

/// The panel's pose readout: the camera in the lidar frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseReadout {
    /// The camera centre, lidar frame (x forward, y left, z up), metres.
    pub position_m: DVec3,
    /// Roll about the camera's forward axis, degrees.
    pub roll_deg: f64,
    /// Pitch (positive: looking down), degrees.
    pub pitch_deg: f64,
    /// Yaw (positive: turned left, towards lidar +y), degrees.
    pub yaw_deg: f64,
}

impl PoseReadout {
    /// Reads `camera_from_lidar` as a body (x forward, y left, z up) in the lidar frame:
    /// zero angles mean the camera looks along lidar +x with the image's top up.
    pub fn of(camera_from_lidar: &RigidTransform) -> Self {
        let lidar_from_camera = camera_from_lidar.inverse();
        // Body axes in the optical frame: forward = z, left = −x, up = −y.
        let optical_from_body = DMat3::from_cols(DVec3::Z, -DVec3::X, -DVec3::Y);
        let lidar_from_body = lidar_from_camera.rotation_matrix() * optical_from_body;
        let (yaw, pitch, roll) = DQuat::from_mat3(&lidar_from_body).to_euler(glam::EulerRot::ZYX);
        Self {
            position_m: lidar_from_camera.translation_m,
            roll_deg: roll.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            yaw_deg: yaw.to_degrees(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use xrcal_shared::mesh::SurfaceMesh;

    fn close(a: DVec3, b: DVec3, tolerance: f64) -> bool {
        (a - b).length() <= tolerance
    }

    fn camera_at(centre: DVec3, yaw_rad: f64) -> RigidTransform {
        // Optical frame looking along lidar +x turned by yaw about z.
        let optical_axes = DMat3::from_cols(-DVec3::Y, -DVec3::Z, DVec3::X);
        let lidar_from_camera = RigidTransform::new(
            DQuat::from_rotation_z(yaw_rad) * DQuat::from_mat3(&optical_axes),
            centre,
        );
        lidar_from_camera.inverse()
    }

    #[test]
    fn nudges_move_the_camera_in_its_own_frame() {
        let pose = camera_at(DVec3::new(1.0, 2.0, 1.5), 0.0);
        let moved = nudge(&pose, Dof::Z, 0.5).inverse().translation_m;
        assert!(close(moved, DVec3::new(1.5, 2.0, 1.5), 1e-12), "{moved}");
        let moved = nudge(&pose, Dof::X, 0.1).inverse().translation_m;
        assert!(
            close(moved, DVec3::new(1.0, 1.9, 1.5), 1e-12),
            "right is lidar −y: {moved}"
        );
        let turned = PoseReadout::of(&nudge(&pose, Dof::Yaw, 0.1_f64.to_radians()));
        // Optical +y is down, so a positive turn about it pans right: yaw −0.1°.
        assert!((turned.yaw_deg + 0.1).abs() < 1e-9, "{turned:?}");
        assert!(turned.roll_deg.abs() < 1e-9 && turned.pitch_deg.abs() < 1e-9);
        let rolled = PoseReadout::of(&nudge(&pose, Dof::Roll, 2_f64.to_radians()));
        assert!((rolled.roll_deg.abs() - 2.0).abs() < 1e-9, "{rolled:?}");
    }

    #[test]
    fn the_readout_of_a_forward_camera_is_zero() {
        let readout = PoseReadout::of(&camera_at(DVec3::new(0.3, -0.1, 1.2), 30_f64.to_radians()));
        assert!(close(readout.position_m, DVec3::new(0.3, -0.1, 1.2), 1e-12));
        assert!((readout.yaw_deg - 30.0).abs() < 1e-9, "{readout:?}");
        assert!(readout.pitch_deg.abs() < 1e-9 && readout.roll_deg.abs() < 1e-9);
    }

    #[test]
    fn a_grab_follows_the_hand_rigidly_or_scaled() {
        let hand_start = RigidTransform::new(DQuat::IDENTITY, DVec3::new(0.3, 1.2, -0.4));
        let held_start =
            RigidTransform::new(DQuat::from_rotation_y(0.2), DVec3::new(0.0, 1.5, -1.0));
        let grab = Grab::new(hand_start, held_start);
        let hand_now = RigidTransform::new(
            DQuat::from_rotation_x(0.1),
            hand_start.translation_m + DVec3::new(0.1, 0.0, 0.0),
        );
        // Rigid: the held thing keeps its pose relative to the hand.
        let held = grab.held(&hand_now, 1.0);
        let relative_start = hand_start.inverse().compose(&held_start);
        let relative_now = hand_now.inverse().compose(&held);
        let (rotation_rad, translation_m) = relative_start.distance_to(&relative_now);
        assert!(rotation_rad < 1e-12 && translation_m < 1e-12);
        // Precision: a tenth of the translation and of the angle.
        let fine = grab.held(&hand_now, 0.1);
        let only_moved = Grab::new(hand_start, held_start).held(
            &RigidTransform::new(DQuat::IDENTITY, hand_now.translation_m),
            0.1,
        );
        assert!(close(
            only_moved.translation_m - held_start.translation_m,
            DVec3::new(0.01, 0.0, 0.0),
            1e-12
        ));
        let turned = (fine.rotation * held_start.rotation.inverse()).to_scaled_axis();
        assert!(close(turned, DVec3::new(0.01, 0.0, 0.0), 1e-12), "{turned}");
    }

    #[test]
    fn the_world_placement_maps_controllers_into_the_lidar_frame() {
        let mut world = WorldPlacement::default();
        // A hand 1 m ahead (−z) at the lidar's height is 1 m along lidar +x.
        let hand = RigidTransform::new(DQuat::IDENTITY, DVec3::new(0.0, 1.5, -1.0));
        let in_lidar = world.lidar_from_floor_pose(&hand).translation_m;
        assert!(close(in_lidar, DVec3::X, 1e-12), "{in_lidar}");
        let matrix = world.floor_from_lidar();
        let back = matrix.transform_point3(in_lidar);
        assert!(close(back, hand.translation_m, 1e-12));
        world.scale_about(2.0, DVec3::new(0.0, 1.5, 0.0));
        let in_lidar = world.lidar_from_floor_pose(&hand).translation_m;
        assert!(
            close(in_lidar, 0.5 * DVec3::X, 1e-12),
            "scaled world: {in_lidar}"
        );
    }

    #[test]
    fn the_orbit_view_looks_down_from_above_with_up_on_top() {
        let view = OrbitView::behind(&camera_at(DVec3::new(0.0, 0.0, 1.0), 0.0).inverse());
        assert!(
            view.eye_m().z > view.target_m.z + 1.0,
            "the eye is above: {}",
            view.eye_m()
        );
        let clip = view.clip_from_lidar(1.5);
        let ndc_y = |p: DVec3| {
            let c = clip * p.extend(1.0);
            c.y / c.w
        };
        assert!(
            ndc_y(view.target_m + DVec3::Z) > ndc_y(view.target_m),
            "up is up on screen"
        );
        let c = clip * (view.target_m + DVec3::new(0.0, -1.0, 0.0)).extend(1.0);
        assert!(
            c.x / c.w > 0.0,
            "lidar −y (right, looking along +x) is right on screen"
        );
    }

    #[test]
    fn a_ray_through_the_centre_hits_the_wall_ahead() {
        let view = OrbitView {
            target_m: DVec3::new(10.0, 0.0, 0.0),
            yaw_rad: 0.0,
            pitch_rad: 0.0,
            distance_m: 10.0,
            fov_y_rad: 1.0,
        };
        let mesh = SurfaceMesh {
            vertices_m: vec![[12.0, -5.0, -5.0], [12.0, 5.0, -5.0], [12.0, 0.0, 5.0]],
            vertex_intensities: vec![0.0; 3],
            triangles: vec![[0, 1, 2]],
        };
        let ray = Ray::through_ndc(&view.clip_from_lidar(1.5), 0.0, 0.0).expect("a ray");
        let mesh = RayIndex::new(&mesh);
        let (_, point) = ray.hit(&mesh).expect("hits the wall");
        assert!(close(point, DVec3::new(12.0, 0.0, 0.0), 1e-9), "{point}");
        let miss = Ray::through_ndc(&view.clip_from_lidar(1.5), 0.9, 0.9).expect("a ray");
        assert!(miss.hit(&mesh).is_none());
    }
}
