//! How a delivered pose was made (the method, the refinement it came from, its covariance, the
//! anchors' residuals) and the kinds of entries in a job's history.

use serde::{Deserialize, Serialize};

use glam::DVec3;

use super::{Anchor, JobStatus};
use crate::camera::CameraModel;
use crate::pose::PoseMatrix;

/// How a delivered pose was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ResultMethod {
    /// The vehicle's own guess, confirmed by a person without a change.
    #[serde(rename = "initial")]
    Initial,
    /// Aligned by hand (and anchors); no refinement was accepted.
    #[serde(rename = "manual")]
    Manual,
    /// A refinement's proposal, started from the vehicle's guess before any hand edit.
    #[serde(rename = "refined")]
    Refined,
    /// A refinement's proposal, started from the person's alignment.
    #[serde(rename = "manual+refined")]
    ManualRefined,
    /// A refinement's proposal was accepted, then the person changed the pose by hand.
    #[serde(rename = "manual+refined+manual")]
    ManualRefinedManual,
}

impl ResultMethod {
    /// The name on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            ResultMethod::Initial => "initial",
            ResultMethod::Manual => "manual",
            ResultMethod::Refined => "refined",
            ResultMethod::ManualRefined => "manual+refined",
            ResultMethod::ManualRefinedManual => "manual+refined+manual",
        }
    }

    /// The method of a session's pose: where the pose came from, the refinement last accepted
    /// on the way to it, and (for a proposal) whether that refinement started from the
    /// vehicle's guess before any hand edit.
    pub fn of_session(
        source: &PoseSource,
        last_accepted: Option<&str>,
        refined_from_guess: bool,
    ) -> Self {
        match source {
            PoseSource::Initial => ResultMethod::Initial,
            PoseSource::Proposal { .. } if refined_from_guess => ResultMethod::Refined,
            PoseSource::Proposal { .. } => ResultMethod::ManualRefined,
            PoseSource::Hand if last_accepted.is_some() => ResultMethod::ManualRefinedManual,
            PoseSource::Hand => ResultMethod::Manual,
        }
    }
}

/// Where a session's current pose came from. The session model carries it through undo and
/// redo, so it always describes the pose on screen.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum PoseSource {
    /// The vehicle's guess, untouched.
    Initial,
    /// A `set_pose` (the hand, the anchor solver).
    Hand,
    /// An accepted proposal.
    Proposal {
        /// Its refinement.
        refine_id: String,
    },
}

/// The uncertainty of a pose axis by axis: one standard deviation per axis and the full
/// covariance, of the small motion `error = estimate · truth⁻¹` of the camera frame (rotation
/// vector about the camera's x, y, z in radians, then translation along them in metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseCovariance {
    /// About the camera's x (pitch), y (yaw), z (roll), degrees.
    pub rotation_sigma_deg: [f64; 3],
    /// Along the camera's x (right), y (down), z (forward), metres.
    pub translation_sigma_m: [f64; 3],
    /// Row-major 6×6, in rad² / rad·m / m² (order `rx, ry, rz, tx, ty, tz`).
    pub covariance: [[f64; 6]; 6],
}

impl PoseCovariance {
    /// From a covariance in the order and units of [`Self::covariance`].
    pub fn from_covariance(covariance: [[f64; 6]; 6]) -> Self {
        let sigma = |i: usize| covariance[i][i].max(0.0).sqrt();
        Self {
            rotation_sigma_deg: std::array::from_fn(|i| sigma(i).to_degrees()),
            translation_sigma_m: std::array::from_fn(|i| sigma(i + 3)),
            covariance,
        }
    }
}

/// The refinement a delivered pose came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefinementUsed {
    /// Its id.
    pub refine_id: String,
    /// The pose it started from.
    pub initial: PoseMatrix,
    /// The anchors it was given.
    pub anchors: usize,
    /// Its objective at the start.
    pub cost_initial: f64,
    /// Its objective at its proposal.
    pub cost_final: f64,
}

/// An anchor of the session at the delivered pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnchorResidual {
    /// The anchor's id.
    pub id: String,
    /// Its point on the lidar surface, metres, lidar frame.
    pub point_in_lidar: [f64; 3],
    /// The pixel the person pinned it to.
    pub pixel: [f64; 2],
    /// Where the point projects through the delivered pose; `None` when it falls behind the
    /// camera or outside the lens model's valid field.
    pub projected: Option<[f64; 2]>,
    /// Distance from `pixel` to `projected`, pixels.
    pub residual_px: Option<f64>,
}

impl AnchorResidual {
    /// `anchor` seen through `camera` at `camera_from_lidar`.
    pub fn at(anchor: &Anchor, camera: &CameraModel, camera_from_lidar: &PoseMatrix) -> Self {
        let [x, y, z] = anchor.point_in_lidar;
        let projected = camera
            .project(
                camera_from_lidar
                    .transform()
                    .transform_point(DVec3::new(x, y, z)),
            )
            .map(|p| [p.x, p.y]);
        Self {
            id: anchor.id.clone(),
            point_in_lidar: anchor.point_in_lidar,
            pixel: anchor.pixel,
            projected,
            residual_px: projected.map(|[u, v]| (u - anchor.pixel[0]).hypot(v - anchor.pixel[1])),
        }
    }
}

/// What a history entry records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobEvent {
    /// The scan was stored.
    Received,
    /// Meshing started.
    Meshing,
    /// Meshed: waiting for a person.
    Ready,
    /// A person claimed it (or took it over from an expired claim).
    Claimed,
    /// The holder gave the claim back.
    Released,
    /// The holder asked for automatic refinement.
    RefinementRequested,
    /// A refinement finished with a proposal (or declined to move).
    RefinementProposed,
    /// A refinement could not run.
    RefinementFailed,
    /// The holder took a proposal.
    ProposalAccepted,
    /// The holder declined a proposal.
    ProposalRejected,
    /// The holder submitted a pose.
    Submitted,
    /// The result is the vehicle's.
    Delivered,
    /// Given up.
    Failed,
}

impl JobEvent {
    /// Every event.
    pub const ALL: [JobEvent; 13] = [
        JobEvent::Received,
        JobEvent::Meshing,
        JobEvent::Ready,
        JobEvent::Claimed,
        JobEvent::Released,
        JobEvent::RefinementRequested,
        JobEvent::RefinementProposed,
        JobEvent::RefinementFailed,
        JobEvent::ProposalAccepted,
        JobEvent::ProposalRejected,
        JobEvent::Submitted,
        JobEvent::Delivered,
        JobEvent::Failed,
    ];

    /// The snake_case name used in JSON and in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            JobEvent::Received => "received",
            JobEvent::Meshing => "meshing",
            JobEvent::Ready => "ready",
            JobEvent::Claimed => "claimed",
            JobEvent::Released => "released",
            JobEvent::RefinementRequested => "refinement_requested",
            JobEvent::RefinementProposed => "refinement_proposed",
            JobEvent::RefinementFailed => "refinement_failed",
            JobEvent::ProposalAccepted => "proposal_accepted",
            JobEvent::ProposalRejected => "proposal_rejected",
            JobEvent::Submitted => "submitted",
            JobEvent::Delivered => "delivered",
            JobEvent::Failed => "failed",
        }
    }

    /// Parses the snake_case name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.as_str() == name)
    }

    /// The event of entering `status` (a release is [`JobEvent::Released`], which enters
    /// `ready` too).
    pub fn entering(status: JobStatus) -> Self {
        match status {
            JobStatus::Received => JobEvent::Received,
            JobStatus::Meshing => JobEvent::Meshing,
            JobStatus::Ready => JobEvent::Ready,
            JobStatus::Claimed => JobEvent::Claimed,
            JobStatus::Submitted => JobEvent::Submitted,
            JobStatus::Delivered => JobEvent::Delivered,
            JobStatus::Failed => JobEvent::Failed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_and_events_have_their_wire_names() {
        for method in [
            ResultMethod::Initial,
            ResultMethod::Manual,
            ResultMethod::Refined,
            ResultMethod::ManualRefined,
            ResultMethod::ManualRefinedManual,
        ] {
            let json = serde_json::to_string(&method).unwrap();
            assert_eq!(json, format!("\"{}\"", method.as_str()));
            assert_eq!(serde_json::from_str::<ResultMethod>(&json).unwrap(), method);
        }
        for event in JobEvent::ALL {
            let json = serde_json::to_string(&event).unwrap();
            assert_eq!(json, format!("\"{}\"", event.as_str()));
            assert_eq!(JobEvent::parse(event.as_str()), Some(event));
        }
    }

    #[test]
    fn the_method_follows_where_the_pose_came_from() {
        let proposal = PoseSource::Proposal {
            refine_id: "ref_1".into(),
        };
        let of = ResultMethod::of_session;
        assert_eq!(of(&PoseSource::Initial, None, false), ResultMethod::Initial);
        assert_eq!(of(&PoseSource::Hand, None, false), ResultMethod::Manual);
        assert_eq!(of(&proposal, Some("ref_1"), true), ResultMethod::Refined);
        assert_eq!(
            of(&proposal, Some("ref_1"), false),
            ResultMethod::ManualRefined
        );
        assert_eq!(
            of(&PoseSource::Hand, Some("ref_1"), false),
            ResultMethod::ManualRefinedManual
        );
    }

    #[test]
    fn an_anchor_residual_is_its_reprojection_error() {
        let camera = CameraModel::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0);
        let identity = PoseMatrix::from(crate::pose::RigidTransform::IDENTITY);
        let anchor = Anchor {
            id: "a".into(),
            point_in_lidar: [1.0, 0.0, 10.0],
            pixel: [373.0, 236.0],
        };
        let r = AnchorResidual::at(&anchor, &camera, &identity);
        assert_eq!(r.projected, Some([370.0, 240.0]));
        assert!((r.residual_px.unwrap() - 5.0).abs() < 1e-9);
        let behind = Anchor {
            point_in_lidar: [0.0, 0.0, -5.0],
            ..anchor
        };
        let r = AnchorResidual::at(&behind, &camera, &identity);
        assert_eq!((r.projected, r.residual_px), (None, None));
    }

    #[test]
    fn per_axis_sigmas_come_from_the_diagonal() {
        let mut c = [[0.0; 6]; 6];
        c[1][1] = 0.01_f64.to_radians().powi(2);
        c[5][5] = 0.04 * 0.04;
        let p = PoseCovariance::from_covariance(c);
        assert!((p.rotation_sigma_deg[1] - 0.01).abs() < 1e-12);
        assert!((p.translation_sigma_m[2] - 0.04).abs() < 1e-12);
        assert_eq!(p.rotation_sigma_deg[0], 0.0);
    }
}
