//! The session's edit/undo/redo state machine, which the server (replaying its durable edit
//! log) and the client (mirroring it) run alike.

use serde::{Deserialize, Serialize};

use super::{Anchor, Edit, PoseSource, SessionSnapshot};
use crate::pose::PoseMatrix;

/// Why an edit cannot be applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EditError {
    /// `add_anchor` with an id that exists.
    #[error("an anchor with id '{id}' exists; use move_anchor to move it")]
    DuplicateAnchor { id: String },
    /// `move_anchor` / `remove_anchor` of an unknown id.
    #[error("no anchor with id '{id}'")]
    UnknownAnchor { id: String },
    /// A non-finite coordinate.
    #[error("anchor '{id}' has a non-finite coordinate")]
    NonFiniteAnchor { id: String },
    /// Too many anchors.
    #[error("a session holds at most {limit} anchors")]
    TooManyAnchors { limit: usize },
    /// An anchor id longer than [`MAX_ANCHOR_ID_CHARS`].
    #[error("an anchor id has {chars} characters; at most {limit} are accepted")]
    AnchorIdTooLong { chars: usize, limit: usize },
    /// An anchor's lidar point or pixel beyond any scan's reach.
    #[error(
        "anchor '{id}' lies {range_m:.3e} m from the lidar at pixel magnitude {pixel:.3e}; anchors \
         lie within {max_range_m} m and {max_pixel} px"
    )]
    AnchorOutOfReach {
        id: String,
        range_m: f64,
        pixel: f64,
        max_range_m: f64,
        max_pixel: f64,
    },
    /// A pose whose translation is beyond any vehicle's size.
    #[error(
        "the pose puts the camera {translation_m:.3e} m from the lidar; at most {limit_m} m is \
         accepted (check the units: metres)"
    )]
    PoseTooFar { translation_m: f64, limit_m: f64 },
}

/// Most anchors in one session.
pub const MAX_ANCHORS: usize = 64;

/// Most steps undo goes back; older ones are forgotten, so a session's state stays bounded
/// however long it runs.
pub const MAX_UNDO_STEPS: usize = 200;

/// How often (in edits) the server stores the whole model, so that rebuilding a session reads
/// one snapshot and at most this many edits after it.
pub const SNAPSHOT_EVERY_EDITS: u64 = 256;

/// Longest anchor id, in characters (the client's ids are a few).
pub const MAX_ANCHOR_ID_CHARS: usize = 64;

/// Farthest an anchor's lidar point may be, metres (beyond any automotive lidar's range).
pub const MAX_ANCHOR_RANGE_M: f64 = 1000.0;

/// Largest magnitude of an anchor's pixel coordinate (beyond any camera's image).
pub const MAX_ANCHOR_PIXEL: f64 = 100_000.0;

/// Farthest a camera may be from the lidar in a pose a session holds or a vehicle is given,
/// metres: any vehicle is smaller, so a larger translation is a unit or typing error.
pub const MAX_POSE_TRANSLATION_M: f64 = 100.0;

/// Refuses a pose whose translation exceeds [`MAX_POSE_TRANSLATION_M`] (the server checks every
/// submitted pose with this too).
pub fn check_pose(pose: &PoseMatrix) -> Result<(), EditError> {
    let m = pose.matrix();
    let translation_m = (m[0][3] * m[0][3] + m[1][3] * m[1][3] + m[2][3] * m[2][3]).sqrt();
    if translation_m <= MAX_POSE_TRANSLATION_M {
        Ok(())
    } else {
        Err(EditError::PoseTooFar {
            translation_m,
            limit_m: MAX_POSE_TRANSLATION_M,
        })
    }
}

/// Refuses an anchor that is not finite, lies out of reach or has an overlong id.
fn check_anchor(a: &Anchor) -> Result<(), EditError> {
    let chars = a.id.chars().count();
    if chars > MAX_ANCHOR_ID_CHARS {
        return Err(EditError::AnchorIdTooLong {
            chars,
            limit: MAX_ANCHOR_ID_CHARS,
        });
    }
    if !a
        .point_in_lidar
        .iter()
        .chain(a.pixel.iter())
        .all(|v| v.is_finite())
    {
        return Err(EditError::NonFiniteAnchor { id: a.id.clone() });
    }
    let range_m = a.point_in_lidar.iter().map(|v| v * v).sum::<f64>().sqrt();
    let pixel = a.pixel.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if range_m > MAX_ANCHOR_RANGE_M || pixel > MAX_ANCHOR_PIXEL {
        return Err(EditError::AnchorOutOfReach {
            id: a.id.clone(),
            range_m,
            pixel,
            max_range_m: MAX_ANCHOR_RANGE_M,
            max_pixel: MAX_ANCHOR_PIXEL,
        });
    }
    Ok(())
}

/// The content that undo and redo move between.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Content {
    camera_from_lidar: PoseMatrix,
    anchors: Vec<Anchor>,
    /// The pose of the last state without anchors (see [`SessionModel::hand_aligned`]).
    hand_aligned: PoseMatrix,
    /// Where `camera_from_lidar` came from.
    source: PoseSource,
    /// The refinement last accepted on the way to this state.
    last_accepted: Option<String>,
}

/// A session's state machine: applies edits (with undo and redo) exactly the same way on the
/// server, which replays its durable edit log, and in the client. Its serde form is the whole
/// state, undo history included: the server stores it as a snapshot every
/// [`SNAPSHOT_EVERY_EDITS`] edits so that a reconnect replays a bounded tail of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionModel {
    current: Content,
    undo_stack: Vec<Content>,
    redo_stack: Vec<Content>,
    last_seq: u64,
}

impl SessionModel {
    /// A fresh session at the vehicle's initial guess.
    pub fn new(initial: PoseMatrix) -> Self {
        Self {
            current: Content {
                camera_from_lidar: initial,
                anchors: Vec::new(),
                hand_aligned: initial,
                source: PoseSource::Initial,
                last_accepted: None,
            },
            undo_stack: Vec::new(),
            redo_stack: Vec::new(),
            last_seq: 0,
        }
    }

    /// The current pose, exactly as the last `set_pose` gave it.
    pub fn camera_from_lidar(&self) -> PoseMatrix {
        self.current.camera_from_lidar
    }

    /// The current anchors.
    pub fn anchors(&self) -> &[Anchor] {
        &self.current.anchors
    }

    /// The pose the person aligned by hand before pinning the current anchors: the pose of the
    /// latest state without anchors (the current pose while there are none). The anchors move
    /// the pose to fit their picks exactly, which along the directions a few noisy picks barely
    /// pin can be further from the truth than the hand had it; the refinement centres its prior
    /// here so that this knowledge is not lost. A model built [`Self::from_snapshot`] does not
    /// know it and gives the current pose.
    pub fn hand_aligned(&self) -> PoseMatrix {
        self.current.hand_aligned
    }

    /// Where the current pose came from: the vehicle's guess, the hand, or an accepted
    /// proposal. A model built [`Self::from_snapshot`] does not know and says the hand.
    pub fn pose_source(&self) -> &PoseSource {
        &self.current.source
    }

    /// The refinement whose proposal was last accepted on the way to the current state.
    pub fn last_accepted(&self) -> Option<&str> {
        self.current.last_accepted.as_deref()
    }

    /// The last applied `seq`.
    pub fn last_seq(&self) -> u64 {
        self.last_seq
    }

    /// Checks an edit without applying it.
    pub fn check(&self, edit: &Edit) -> Result<(), EditError> {
        self.clone().apply_content(edit)
    }

    /// Applies edit number `seq`. The caller checks that `seq` is `last_seq + 1`.
    pub fn apply(&mut self, seq: u64, edit: &Edit) -> Result<(), EditError> {
        self.apply_content(edit)?;
        self.last_seq = seq;
        Ok(())
    }

    fn apply_content(&mut self, edit: &Edit) -> Result<(), EditError> {
        let anchor_index = |anchors: &[Anchor], id: &str| anchors.iter().position(|a| a.id == id);
        let mut next = self.current.clone();
        match edit {
            Edit::Undo {} => {
                if let Some(previous) = self.undo_stack.pop() {
                    self.redo_stack
                        .push(std::mem::replace(&mut self.current, previous));
                }
                return Ok(());
            }
            Edit::Redo {} => {
                if let Some(undone) = self.redo_stack.pop() {
                    self.undo_stack
                        .push(std::mem::replace(&mut self.current, undone));
                }
                return Ok(());
            }
            // Declining a proposal changes no state, so undo and redo pass over it.
            Edit::RejectProposal { .. } => return Ok(()),
            Edit::SetPose { camera_from_lidar } => {
                check_pose(camera_from_lidar)?;
                next.camera_from_lidar = *camera_from_lidar;
                next.source = PoseSource::Hand;
            }
            Edit::AcceptProposal {
                refine_id,
                camera_from_lidar,
            } => {
                check_pose(camera_from_lidar)?;
                next.camera_from_lidar = *camera_from_lidar;
                next.source = PoseSource::Proposal {
                    refine_id: refine_id.clone(),
                };
                next.last_accepted = Some(refine_id.clone());
            }
            Edit::AddAnchor(anchor) => {
                check_anchor(anchor)?;
                if anchor_index(&next.anchors, &anchor.id).is_some() {
                    return Err(EditError::DuplicateAnchor {
                        id: anchor.id.clone(),
                    });
                }
                if next.anchors.len() >= MAX_ANCHORS {
                    return Err(EditError::TooManyAnchors { limit: MAX_ANCHORS });
                }
                next.anchors.push(anchor.clone());
            }
            Edit::MoveAnchor(anchor) => {
                check_anchor(anchor)?;
                let i = anchor_index(&next.anchors, &anchor.id).ok_or_else(|| {
                    EditError::UnknownAnchor {
                        id: anchor.id.clone(),
                    }
                })?;
                next.anchors[i] = anchor.clone();
            }
            Edit::RemoveAnchor { id } => {
                let i = anchor_index(&next.anchors, id)
                    .ok_or_else(|| EditError::UnknownAnchor { id: id.clone() })?;
                next.anchors.remove(i);
            }
        }
        if next.anchors.is_empty() {
            next.hand_aligned = next.camera_from_lidar;
        }
        self.undo_stack
            .push(std::mem::replace(&mut self.current, next));
        if self.undo_stack.len() > MAX_UNDO_STEPS {
            self.undo_stack.remove(0);
        }
        self.redo_stack.clear();
        Ok(())
    }

    /// A session as a snapshot describes it (what a client gets on connect). The undo history
    /// is not part of a snapshot: the server, which keeps it, sends the state after an undo or
    /// a redo.
    pub fn from_snapshot(snapshot: &SessionSnapshot) -> Self {
        Self {
            current: Content {
                camera_from_lidar: snapshot.camera_from_lidar,
                anchors: snapshot.anchors.clone(),
                hand_aligned: snapshot.camera_from_lidar,
                source: PoseSource::Hand,
                last_accepted: None,
            },
            undo_stack: Vec::new(),
            redo_stack: Vec::new(),
            last_seq: snapshot.last_seq,
        }
    }

    /// The state as sent on connect.
    pub fn snapshot(&self) -> SessionSnapshot {
        SessionSnapshot {
            last_seq: self.last_seq,
            camera_from_lidar: self.current.camera_from_lidar,
            anchors: self.current.anchors.clone(),
            can_undo: !self.undo_stack.is_empty(),
            can_redo: !self.redo_stack.is_empty(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::RigidTransform;
    use glam::DVec3;

    /// A pose as it arrives in an edit: from its matrix (the transform is derived from it, so
    /// it is the same after another trip through the wire form).
    fn pose(x: f64) -> PoseMatrix {
        let pose: PoseMatrix = RigidTransform::from_rotation_vector(
            DVec3::new(0.0, 0.1, 0.0),
            DVec3::new(x, 0.0, 0.0),
        )
        .into();
        serde_json::from_value(serde_json::to_value(pose).unwrap()).unwrap()
    }

    fn anchor(id: &str, u: f64) -> Anchor {
        Anchor {
            id: id.into(),
            point_in_lidar: [1.0, 2.0, 3.0],
            pixel: [u, 20.0],
        }
    }

    #[test]
    fn undo_is_bounded_and_the_whole_model_round_trips_as_a_snapshot() {
        let mut model = SessionModel::new(pose(0.0));
        let steps = MAX_UNDO_STEPS as u64 + 50;
        for seq in 1..=steps {
            let edit = if seq % 7 == 0 {
                Edit::AddAnchor(anchor(&format!("a{seq}"), seq as f64))
            } else {
                Edit::SetPose {
                    camera_from_lidar: pose(seq as f64 * 1e-3 + 1.0 / 3.0),
                }
            };
            model.apply(seq, &edit).unwrap();
        }
        model.apply(steps + 1, &Edit::Undo {}).unwrap();
        let text = serde_json::to_string(&model).unwrap();
        let stored: SessionModel = serde_json::from_str(&text).unwrap();
        assert_eq!(
            stored, model,
            "the snapshot form loses nothing, undo and redo included"
        );
        let mut undone = 1;
        let mut seq = steps + 1;
        while model.snapshot().can_undo {
            seq += 1;
            model.apply(seq, &Edit::Undo {}).unwrap();
            undone += 1;
        }
        assert_eq!(
            undone, MAX_UNDO_STEPS,
            "undo goes back at most {MAX_UNDO_STEPS} steps"
        );
        assert_ne!(
            model.camera_from_lidar(),
            pose(0.0),
            "the oldest steps are forgotten"
        );
    }

    #[test]
    fn poses_and_anchors_beyond_reach_are_refused_and_change_nothing() {
        let mut model = SessionModel::new(pose(0.0));
        let far = Edit::SetPose {
            camera_from_lidar: pose(1e300),
        };
        assert!(matches!(
            model.apply(1, &far),
            Err(EditError::PoseTooFar { limit_m, .. }) if limit_m == MAX_POSE_TRANSLATION_M
        ));
        let edge = Edit::SetPose {
            camera_from_lidar: pose(MAX_POSE_TRANSLATION_M),
        };
        model.apply(1, &edge).unwrap();
        let mut distant = anchor("a", 10.0);
        distant.point_in_lidar = [1e30, 0.0, 0.0];
        assert!(matches!(
            model.apply(2, &Edit::AddAnchor(distant)),
            Err(EditError::AnchorOutOfReach { .. })
        ));
        let mut off_image = anchor("b", 1e9);
        off_image.id = "b".into();
        assert!(matches!(
            model.apply(2, &Edit::AddAnchor(off_image)),
            Err(EditError::AnchorOutOfReach { .. })
        ));
        let long_id = anchor(&"x".repeat(MAX_ANCHOR_ID_CHARS + 1), 10.0);
        assert!(matches!(
            model.apply(2, &Edit::AddAnchor(long_id)),
            Err(EditError::AnchorIdTooLong { chars, .. }) if chars == MAX_ANCHOR_ID_CHARS + 1
        ));
        // A move is held to the same bounds as an add.
        model.apply(2, &Edit::AddAnchor(anchor("a", 10.0))).unwrap();
        let mut moved_far = anchor("a", 10.0);
        moved_far.point_in_lidar = [0.0, 2e3, 0.0];
        assert!(model.apply(3, &Edit::MoveAnchor(moved_far)).is_err());
        assert_eq!(model.anchors(), &[anchor("a", 10.0)]);
        assert_eq!(model.last_seq(), 2);
    }

    #[test]
    fn undo_and_redo_walk_the_history() {
        let mut model = SessionModel::new(pose(0.0));
        model
            .apply(
                1,
                &Edit::SetPose {
                    camera_from_lidar: pose(1.0),
                },
            )
            .unwrap();
        model.apply(2, &Edit::AddAnchor(anchor("a", 10.0))).unwrap();
        model
            .apply(3, &Edit::MoveAnchor(anchor("a", 11.0)))
            .unwrap();
        model.apply(4, &Edit::Undo {}).unwrap();
        assert_eq!(model.anchors()[0].pixel[0], 10.0);
        model.apply(5, &Edit::Undo {}).unwrap();
        assert!(model.anchors().is_empty());
        model.apply(6, &Edit::Redo {}).unwrap();
        assert_eq!(model.anchors().len(), 1);
        model
            .apply(
                7,
                &Edit::SetPose {
                    camera_from_lidar: pose(2.0),
                },
            )
            .unwrap();
        let snapshot = model.snapshot();
        assert!(
            !snapshot.can_redo && snapshot.can_undo,
            "a new edit clears the redo stack"
        );
        assert_eq!(snapshot.last_seq, 7);
        assert_eq!(model.camera_from_lidar().transform().translation_m.x, 2.0);
        for _ in 0..10 {
            model.apply(8, &Edit::Undo {}).unwrap();
        }
        assert_eq!(
            model.camera_from_lidar().transform().translation_m.x,
            0.0,
            "undo stops at the initial pose"
        );
    }

    #[test]
    fn the_pose_source_follows_accepts_hand_edits_undo_and_redo() {
        let mut model = SessionModel::new(pose(0.0));
        assert_eq!(model.pose_source(), &PoseSource::Initial);
        model
            .apply(
                1,
                &Edit::SetPose {
                    camera_from_lidar: pose(1.0),
                },
            )
            .unwrap();
        assert_eq!(model.pose_source(), &PoseSource::Hand);
        let accept = Edit::AcceptProposal {
            refine_id: "ref_a".into(),
            camera_from_lidar: pose(2.0),
        };
        model.apply(2, &accept).unwrap();
        let from_a = PoseSource::Proposal {
            refine_id: "ref_a".into(),
        };
        assert_eq!(model.pose_source(), &from_a);
        assert_eq!(model.camera_from_lidar(), pose(2.0));
        // A rejection changes nothing, and undo passes over it to the accept.
        let before = model.snapshot();
        model
            .apply(
                3,
                &Edit::RejectProposal {
                    refine_id: "ref_b".into(),
                },
            )
            .unwrap();
        assert_eq!(model.last_seq(), 3);
        assert_eq!(
            (
                model.camera_from_lidar(),
                model.snapshot().can_undo,
                model.snapshot().can_redo
            ),
            (before.camera_from_lidar, before.can_undo, before.can_redo)
        );
        model
            .apply(
                4,
                &Edit::SetPose {
                    camera_from_lidar: pose(2.5),
                },
            )
            .unwrap();
        assert_eq!(model.pose_source(), &PoseSource::Hand);
        assert_eq!(model.last_accepted(), Some("ref_a"));
        model.apply(5, &Edit::Undo {}).unwrap();
        assert_eq!(model.pose_source(), &from_a);
        model.apply(6, &Edit::Undo {}).unwrap();
        assert_eq!(model.pose_source(), &PoseSource::Hand);
        assert_eq!(model.last_accepted(), None, "undoing the accept forgets it");
        model.apply(7, &Edit::Redo {}).unwrap();
        assert_eq!(model.pose_source(), &from_a);
        // An accepted pose is held to the same bound as any pose.
        let far = Edit::AcceptProposal {
            refine_id: "ref_c".into(),
            camera_from_lidar: pose(1e3),
        };
        assert!(matches!(
            model.apply(8, &far),
            Err(EditError::PoseTooFar { .. })
        ));
    }

    #[test]
    fn hand_aligned_is_the_pose_before_the_anchors() {
        let set = |x: f64| Edit::SetPose {
            camera_from_lidar: pose(x),
        };
        let hand_x = |m: &SessionModel| m.hand_aligned().transform().translation_m.x;
        let mut model = SessionModel::new(pose(0.0));
        assert_eq!(hand_x(&model), 0.0);
        model.apply(1, &set(1.0)).unwrap();
        assert_eq!(hand_x(&model), 1.0, "without anchors it follows the pose");
        model.apply(2, &Edit::AddAnchor(anchor("a", 10.0))).unwrap();
        model.apply(3, &set(2.0)).unwrap();
        model.apply(4, &Edit::AddAnchor(anchor("b", 20.0))).unwrap();
        model.apply(5, &set(3.0)).unwrap();
        assert_eq!(hand_x(&model), 1.0, "pinned poses do not move it");
        model.apply(6, &Edit::Undo {}).unwrap();
        model.apply(7, &Edit::Undo {}).unwrap();
        model.apply(8, &Edit::Undo {}).unwrap();
        model.apply(9, &Edit::Undo {}).unwrap();
        assert_eq!(hand_x(&model), 1.0);
        model.apply(10, &Edit::Undo {}).unwrap();
        assert_eq!(hand_x(&model), 0.0, "undo restores it");
        model.apply(11, &Edit::Redo {}).unwrap();
        model.apply(12, &Edit::Redo {}).unwrap();
        model.apply(13, &set(4.0)).unwrap();
        model
            .apply(14, &Edit::RemoveAnchor { id: "a".to_owned() })
            .unwrap();
        assert_eq!(
            hand_x(&model),
            4.0,
            "removing the last anchor makes the pose hand-aligned again"
        );
    }

    #[test]
    fn bad_edits_change_nothing() {
        let mut model = SessionModel::new(pose(0.0));
        model.apply(1, &Edit::AddAnchor(anchor("a", 1.0))).unwrap();
        let before = model.clone();
        assert!(matches!(
            model.apply(2, &Edit::AddAnchor(anchor("a", 2.0))),
            Err(EditError::DuplicateAnchor { .. })
        ));
        assert!(matches!(
            model.apply(2, &Edit::RemoveAnchor { id: "zz".into() }),
            Err(EditError::UnknownAnchor { .. })
        ));
        assert!(matches!(
            model.apply(2, &Edit::MoveAnchor(anchor("b", f64::NAN))),
            Err(EditError::NonFiniteAnchor { .. })
        ));
        assert_eq!(model, before);
    }
}
