//! The TF tree: compose `target_from_source` from a chain of parent → child transforms.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use super::FrameTransform;
use super::error::ScanError;
use crate::pose::RigidTransform;

/// Looks up `target_from_source` by walking the tree (edges may be used in either direction).
///
/// When a parent/child pair occurs more than once, the first static transform wins, else the
/// first dynamic one: a scan is one instant, and `/tf_static` is the vehicle's belief.
pub fn lookup(
    transforms: &[FrameTransform],
    target: &str,
    source: &str,
) -> Result<RigidTransform, ScanError> {
    if target == source {
        return Ok(RigidTransform::IDENTITY);
    }
    // frame → [(neighbour, neighbour_from_frame)]
    let mut edges: BTreeMap<&str, Vec<(&str, RigidTransform)>> = BTreeMap::new();
    let mut seen_pairs = BTreeSet::new();
    let ordered = transforms
        .iter()
        .filter(|t| t.is_static)
        .chain(transforms.iter().filter(|t| !t.is_static));
    for t in ordered {
        let pair = if t.parent < t.child {
            (&t.parent, &t.child)
        } else {
            (&t.child, &t.parent)
        };
        if !seen_pairs.insert(pair) {
            continue;
        }
        edges
            .entry(&t.child)
            .or_default()
            .push((&t.parent, t.parent_from_child));
        edges
            .entry(&t.parent)
            .or_default()
            .push((&t.child, t.parent_from_child.inverse()));
    }
    // Breadth-first from the source; each visited frame holds frame_from_source.
    let mut reached: BTreeMap<&str, RigidTransform> = BTreeMap::new();
    reached.insert(source, RigidTransform::IDENTITY);
    let mut queue = VecDeque::from([source]);
    while let Some(frame) = queue.pop_front() {
        let frame_from_source = reached[frame];
        if frame == target {
            return Ok(frame_from_source);
        }
        for (neighbour, neighbour_from_frame) in edges.get(frame).into_iter().flatten() {
            if !reached.contains_key(neighbour) {
                reached.insert(neighbour, neighbour_from_frame.compose(&frame_from_source));
                queue.push_back(neighbour);
            }
        }
    }
    let known_frames: BTreeSet<String> = transforms
        .iter()
        .flat_map(|t| [t.parent.clone(), t.child.clone()])
        .collect();
    Err(ScanError::NoTransformPath {
        target: target.to_owned(),
        source_frame: source.to_owned(),
        known_frames: known_frames.into_iter().collect(),
    })
}

/// Where a lidar hangs in the TF tree, as seen from one camera: the lidar's parent frame and the
/// camera's pose in it, so a corrected `camera_from_lidar` gives the corrected mount
/// `parent_from_lidar = parent_from_camera · camera_from_lidar`, the one edge a vehicle changes.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LidarMount<F> {
    /// The lidar's parent frame (`base_link`, a sensor kit's base).
    pub parent_frame: F,
    /// Maps points in the camera frame into the parent frame.
    pub parent_from_camera: RigidTransform,
}

/// The lidar's mount as seen from `camera` ([`LidarMount`]); `None` when the lidar has no parent
/// (it is the tree's root) or the camera reaches that parent only through the lidar (it hangs
/// from the lidar: moving the lidar moves it too, and the pairwise transform is the edge).
pub fn lidar_mount<'a>(
    transforms: &'a [FrameTransform],
    lidar: &str,
    camera: &str,
) -> Option<LidarMount<&'a str>> {
    let parent = transforms
        .iter()
        .filter(|t| t.child == lidar && t.parent != lidar)
        .min_by_key(|t| !t.is_static)
        .map(|t| t.parent.as_str())?;
    let without_lidar: Vec<FrameTransform> = transforms
        .iter()
        .filter(|t| t.parent != lidar && t.child != lidar)
        .cloned()
        .collect();
    let parent_from_camera = lookup(&without_lidar, parent, camera).ok()?;
    Some(LidarMount {
        parent_frame: parent,
        parent_from_camera,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn edge(parent: &str, child: &str, t: RigidTransform, is_static: bool) -> FrameTransform {
        FrameTransform {
            parent: parent.into(),
            child: child.into(),
            parent_from_child: t,
            is_static,
        }
    }

    #[test]
    fn the_lidar_mount_is_its_parent_edge_seen_from_the_camera() {
        let base_from_kit = RigidTransform::from_rotation_vector(
            DVec3::new(0.0, 0.01, 0.0),
            DVec3::new(0.9, 0.0, 1.6),
        );
        let kit_from_lidar = RigidTransform::from_rotation_vector(
            DVec3::new(0.0, 0.0, 0.1),
            DVec3::new(0.1, 0.0, 0.2),
        );
        let kit_from_camera = RigidTransform::from_rotation_vector(
            DVec3::new(-1.5, 0.0, -1.5),
            DVec3::new(0.3, 0.1, 0.1),
        );
        let tree = vec![
            edge("base_link", "kit", base_from_kit, true),
            edge("kit", "lidar", kit_from_lidar, true),
            edge("kit", "cam", kit_from_camera, true),
        ];
        let mount = lidar_mount(&tree, "lidar", "cam").unwrap();
        assert_eq!(mount.parent_frame, "kit");
        let (angle, distance) = mount.parent_from_camera.distance_to(&kit_from_camera);
        assert!(angle < 1e-12 && distance < 1e-12);
        // The mount composed with the guess is the parent's edge itself.
        let camera_from_lidar = lookup(&tree, "cam", "lidar").unwrap();
        let (angle, distance) = mount
            .parent_from_camera
            .compose(&camera_from_lidar)
            .distance_to(&kit_from_lidar);
        assert!(angle < 1e-12 && distance < 1e-12);

        // A camera hanging from the lidar, or a lidar at the root, has no mount of its own.
        let hanging = vec![
            edge("base_link", "lidar", kit_from_lidar, true),
            edge("lidar", "cam", kit_from_camera, true),
        ];
        assert_eq!(lidar_mount(&hanging, "lidar", "cam"), None);
        let rooted = vec![edge("lidar", "cam", kit_from_camera, true)];
        assert_eq!(lidar_mount(&rooted, "lidar", "cam"), None);
    }

    #[test]
    fn composes_through_a_common_parent() {
        let base_from_lidar = RigidTransform::from_rotation_vector(
            DVec3::new(0.0, 0.0, 0.1),
            DVec3::new(1.0, 0.0, 1.8),
        );
        let base_from_camera = RigidTransform::from_rotation_vector(
            DVec3::new(-1.5, 0.0, -1.5),
            DVec3::new(1.5, 0.1, 1.4),
        );
        let tree = vec![
            edge("base_link", "lidar", base_from_lidar, true),
            edge("base_link", "cam", base_from_camera, true),
        ];
        let camera_from_lidar = lookup(&tree, "cam", "lidar").unwrap();
        let expected = base_from_camera.inverse() * base_from_lidar;
        let (angle, dist) = camera_from_lidar.distance_to(&expected);
        assert!(angle < 1e-12 && dist < 1e-12);
        let p = DVec3::new(3.0, -1.0, 0.5);
        let via_base = base_from_camera
            .inverse()
            .transform_point(base_from_lidar.transform_point(p));
        assert!((camera_from_lidar.transform_point(p) - via_base).length() < 1e-12);
    }

    #[test]
    fn static_wins_and_missing_paths_name_the_frames() {
        let a = RigidTransform::from_rotation_vector(DVec3::ZERO, DVec3::X);
        let b = RigidTransform::from_rotation_vector(DVec3::ZERO, DVec3::Y);
        let tree = vec![
            edge("base", "lidar", b, false),
            edge("base", "lidar", a, true),
        ];
        assert_eq!(
            lookup(&tree, "base", "lidar").unwrap().translation_m,
            DVec3::X
        );
        let err = lookup(&tree, "camera", "lidar").unwrap_err();
        assert!(
            err.to_string().contains("'camera'") && err.to_string().contains("base"),
            "{err}"
        );
    }
}
