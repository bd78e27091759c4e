//! The paper's two cases in closed form: one anchor (the camera turns, its centre follows the
//! hand) and two anchors (the centre slides on the surface where the anchors are seen under the
//! pixel rays' angle). Closed form because they run every frame and must be exact.

use glam::{DQuat, DVec2, DVec3};

use super::AnchorError;
use super::geometry::{align_two_directions, rotation_between};
use crate::pose::RigidTransform;

/// One anchor: the camera centre stays where it was asked to be; the orientation is the asked one
/// turned by the smallest rotation that puts the anchor's point on its pixel ray.
///
/// `asked_rotation` is the (unit) rotation of the asked `camera_from_lidar`, `asked_centre` the
/// camera centre in the lidar frame; `ray_in_camera` is the unit pixel ray.
pub(super) fn solve_one_anchor(
    asked_rotation: DQuat,
    asked_centre: DVec3,
    point_in_lidar: DVec3,
    ray_in_camera: DVec3,
    min_separation_m: f64,
) -> Result<RigidTransform, AnchorError> {
    let offset = point_in_lidar - asked_centre;
    let distance_m = offset.length();
    // Positive test, so that NaN fails it too.
    let is_apart = distance_m >= min_separation_m;
    if !is_apart {
        return Err(AnchorError::AnchorAtCameraCentre {
            anchor_index: 0,
            distance_m,
        });
    }
    let direction_in_lidar = offset / distance_m;
    // The smallest rotation in the camera frame that takes the direction to the point onto the
    // ray; the same rotation seen from the lidar frame is the smallest there too (conjugation
    // keeps the angle), so either frame defines the same pose.
    let turn = rotation_between(asked_rotation * direction_in_lidar, ray_in_camera);
    let mut rotation = (turn * asked_rotation).normalize();
    // A second, tiny turn removes what rounding left of the first (which loses digits when the
    // first turn is close to 180°).
    let correction = rotation_between(rotation * direction_in_lidar, ray_in_camera);
    rotation = (correction * rotation).normalize();
    Ok(pose_from_rotation_and_centre(rotation, asked_centre))
}

/// Two anchors: the camera centre moves to the nearest point (to the asked centre) of the surface
/// where `P₁` and `P₂` are seen under the angle `α` between the two pixel rays; the orientation is
/// then the unique rotation that maps the rays onto the directions to `P₁` and `P₂`.
///
/// The surface is a surface of revolution about the line `P₁P₂`, so the nearest point lies in the
/// half-plane through that line and the asked centre ("the meridian"). There, by the inscribed
/// angle theorem, the points seeing the chord `P₁P₂` under `α` form a circular arc through `P₁`
/// and `P₂`: centre at height `h = d cot α` above the chord's midpoint and radius `R = d / sin α`
/// (`d` half the chord), the arc being the part above the chord. The nearest point of the full
/// circle lies on the arc unless the asked centre is in the wedge between the circle's centre and
/// the chord ends (next to the segment `P₁P₂` when `α < 90°`, beyond its ends along the line when
/// `α > 90°`); there the distance falls monotonically towards `P₁` or `P₂`, the nearest "pose"
/// would put the camera on an anchor, and the solve fails with [`AnchorError::NoPoseNearAsked`].
pub(super) fn solve_two_anchors(
    asked_rotation: DQuat,
    asked_centre: DVec3,
    points_in_lidar: [DVec3; 2],
    rays_in_camera: [DVec3; 2],
    min_separation_m: f64,
) -> Result<RigidTransform, AnchorError> {
    let centre = nearest_centre_seeing_chord(
        asked_rotation,
        asked_centre,
        points_in_lidar,
        rays_in_camera,
    )
    .filter(|centre| {
        points_in_lidar
            .iter()
            .all(|point| (*point - *centre).length() >= min_separation_m)
    })
    .ok_or(AnchorError::NoPoseNearAsked)?;
    let [p1, p2] = points_in_lidar;
    let [r1, r2] = rays_in_camera;
    let camera_from_lidar_rotation = align_two_directions(p1 - centre, p2 - centre, r1, r2)
        .ok_or(AnchorError::NoPoseNearAsked)?;
    let rotation = DQuat::from_mat3(&camera_from_lidar_rotation).normalize();
    Ok(pose_from_rotation_and_centre(rotation, centre))
}

/// The point nearest to `asked_centre` from which the chord `P₁P₂` is seen under the angle between
/// the two rays (see [`solve_two_anchors`]); `None` when the nearest point is a chord end.
pub(super) fn nearest_centre_seeing_chord(
    asked_rotation: DQuat,
    asked_centre: DVec3,
    [p1, p2]: [DVec3; 2],
    [r1, r2]: [DVec3; 2],
) -> Option<DVec3> {
    let chord = p2 - p1;
    let chord_length = chord.length();
    let along = chord.try_normalize()?;
    let half_chord = 0.5 * chord_length;
    let midpoint = 0.5 * (p1 + p2);

    // The meridian half-plane: (x along the chord, y ≥ 0 away from it towards the asked centre).
    let from_midpoint = asked_centre - midpoint;
    let x0 = from_midpoint.dot(along);
    let radial = from_midpoint - along * x0;
    let y0 = radial.length();
    let away = if y0 > 1e-12 * (half_chord + from_midpoint.length()) {
        radial / y0
    } else {
        // The asked centre is on the anchors' line: every meridian is as near. Take the one behind
        // the asked viewing direction, so the camera still looks towards the anchors.
        let optical_axis_in_lidar = asked_rotation.conjugate() * DVec3::Z;
        (along * optical_axis_in_lidar.dot(along) - optical_axis_in_lidar)
            .try_normalize()
            .unwrap_or_else(|| along.any_orthonormal_vector())
    };

    let (sin_alpha, cos_alpha) = (r1.cross(r2).length(), r1.dot(r2));
    let is_apart = sin_alpha > 0.0;
    if !is_apart {
        return None;
    }
    let circle_centre = DVec2::new(0.0, half_chord * cos_alpha / sin_alpha);
    let radius = half_chord / sin_alpha;
    let towards_asked = DVec2::new(x0, y0) - circle_centre;
    let direction = towards_asked
        .try_normalize()
        .filter(|_| towards_asked.length() > 1e-12 * radius)
        .unwrap_or(DVec2::Y);
    let nearest = circle_centre + direction * radius;
    // Only the part of the circle above the chord sees it under α (below it: under π − α).
    let is_on_arc = nearest.y > 0.0;
    if !is_on_arc {
        return None;
    }
    let centre = midpoint + along * nearest.x + away * nearest.y;
    centre.is_finite().then_some(centre)
}

/// `camera_from_lidar` from its rotation and the camera centre in the lidar frame: `t = −R c`.
pub(super) fn pose_from_rotation_and_centre(
    rotation: DQuat,
    centre_in_lidar: DVec3,
) -> RigidTransform {
    RigidTransform {
        rotation,
        translation_m: -(rotation * centre_in_lidar),
    }
}
