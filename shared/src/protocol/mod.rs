//! The wire types of the REST API and the session edit stream (`docs/api.md`), shared by the
//! server and the browser client so both read and write exactly the same JSON; the error codes;
//! the routes; the session state machine both sides replay.

mod error_code;
mod provenance;
pub mod routes;
mod session_model;

use serde::{Deserialize, Serialize};

pub use error_code::ErrorCode;
pub use provenance::{
    AnchorResidual, JobEvent, PoseCovariance, PoseSource, RefinementUsed, ResultMethod,
};
pub use session_model::{
    EditError, MAX_ANCHOR_ID_CHARS, MAX_ANCHOR_PIXEL, MAX_ANCHOR_RANGE_M, MAX_ANCHORS,
    MAX_POSE_TRANSLATION_M, MAX_UNDO_STEPS, SNAPSHOT_EVERY_EDITS, SessionModel, check_pose,
};

use crate::pose::PoseMatrix;

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum JobStatus {
    /// The scan is stored; meshing is queued.
    Received,
    /// A worker is meshing the scan.
    Meshing,
    /// Waiting for a person to claim it.
    Ready,
    /// A person holds the lease and is calibrating.
    Claimed,
    /// The person submitted a pose.
    Submitted,
    /// The result is available to the vehicle.
    Delivered,
    /// Given up; `error` says why.
    Failed,
}

impl JobStatus {
    /// Every status, in the order of the flow.
    pub const ALL: [JobStatus; 7] = [
        JobStatus::Received,
        JobStatus::Meshing,
        JobStatus::Ready,
        JobStatus::Claimed,
        JobStatus::Submitted,
        JobStatus::Delivered,
        JobStatus::Failed,
    ];

    /// The snake_case name used in JSON and in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Received => "received",
            JobStatus::Meshing => "meshing",
            JobStatus::Ready => "ready",
            JobStatus::Claimed => "claimed",
            JobStatus::Submitted => "submitted",
            JobStatus::Delivered => "delivered",
            JobStatus::Failed => "failed",
        }
    }

    /// Parses the snake_case name.
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.as_str() == name)
    }
}

/// A pinned correspondence: the surface point `point_in_lidar` must project to `pixel`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Anchor {
    /// Client-chosen identifier, unique within the session.
    pub id: String,
    /// The 3D point on the lidar surface, metres, lidar frame.
    pub point_in_lidar: [f64; 3],
    /// The (distorted) image pixel `(u, v)` that must land on it.
    pub pixel: [f64; 2],
}

/// One change a person makes in a calibration session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Edit {
    /// Moves the camera.
    SetPose {
        /// The new `camera_from_lidar`.
        camera_from_lidar: PoseMatrix,
    },
    /// Pins a new anchor.
    AddAnchor(Anchor),
    /// Moves an existing anchor (same `id`).
    MoveAnchor(Anchor),
    /// Removes an anchor.
    RemoveAnchor {
        /// The anchor's id.
        id: String,
    },
    /// Reverts the most recent edit that is not undone yet.
    Undo {},
    /// Re-applies the most recently undone edit.
    Redo {},
    /// Takes the refinement's proposal: the pose becomes its `camera_from_lidar` (undoable, like
    /// `set_pose`), and the result remembers that it was refined.
    AcceptProposal {
        /// The proposal's refinement.
        refine_id: String,
        /// Exactly the proposal's `camera_from_lidar` (the server checks).
        camera_from_lidar: PoseMatrix,
    },
    /// Declines the refinement's proposal: nothing changes but the job's history (and undo
    /// skips it).
    RejectProposal {
        /// The proposal's refinement.
        refine_id: String,
    },
}

impl Edit {
    /// The refinement a proposal edit answers, for the others `None`.
    pub fn answered_refinement(&self) -> Option<&str> {
        match self {
            Edit::AcceptProposal { refine_id, .. } | Edit::RejectProposal { refine_id } => {
                Some(refine_id)
            }
            _ => None,
        }
    }
}

/// Client → server frame: `{"seq": N, "edit": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClientFrame {
    /// Increases by one per edit, starting at 1.
    pub seq: u64,
    /// The edit.
    pub edit: Edit,
}

/// The state of a session, sent on connect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionSnapshot {
    /// The last durable edit's `seq` (0 before the first edit).
    pub last_seq: u64,
    /// The current pose.
    pub camera_from_lidar: PoseMatrix,
    /// The current anchors.
    pub anchors: Vec<Anchor>,
    /// Whether an undo / a redo would do something.
    #[serde(default)]
    pub can_undo: bool,
    /// See `can_undo`.
    #[serde(default)]
    pub can_redo: bool,
}

/// An error: the body of every HTTP error (inside [`ApiError`]) and an edit-stream frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// What kind of error, stable.
    pub code: ErrorCode,
    /// What is wrong and what to do.
    pub message: String,
}

/// Uncertainty of a pose, one standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Uncertainty {
    /// Rotation, degrees.
    pub rotation_deg: f64,
    /// Translation, metres.
    pub translation_m: f64,
}

/// An automatic refinement's result, offered to the person.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Proposal {
    /// Identifies the refinement request.
    pub refine_id: String,
    /// The pose it started from.
    pub initial: PoseMatrix,
    /// The refined pose.
    pub camera_from_lidar: PoseMatrix,
    /// Cost at the start.
    pub cost_initial: f64,
    /// Cost at the end.
    pub cost_final: f64,
    /// Estimated uncertainty of the refined pose.
    pub uncertainty: Uncertainty,
    /// Its per-axis standard deviations and covariance (absent in proposals stored before
    /// they were recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<PoseCovariance>,
    /// Why the refinement declined to move (the scene does not constrain a direction, too few
    /// edges in view, …); `camera_from_lidar` is then the start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refused: Option<String>,
}

/// The answer to `POST /jobs/{id}/refine`: the refinement is queued; its [`Proposal`] arrives
/// in the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RefineQueued {
    /// Identifies the request; the proposal carries it.
    pub refine_id: String,
    /// The session's pose the refinement starts from.
    pub initial: PoseMatrix,
}

/// Server → client frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ServerFrame {
    /// Edit `N` is durable.
    Ack(u64),
    /// The whole state (on connect, and after an error).
    State(SessionSnapshot),
    /// A refinement result to accept (send it as a `set_pose`) or ignore.
    Proposal(Box<Proposal>),
    /// Something was refused.
    Error(ErrorBody),
}

/// Mesh size of a job's scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MeshCounts {
    /// Vertices.
    pub vertices: u64,
    /// Triangles.
    pub triangles: u64,
}

/// One entry of a job's history: a step of its life (a status it entered, or what happened in
/// its session).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StatusChange {
    /// What happened.
    pub event: JobEvent,
    /// The job's status after it.
    pub status: JobStatus,
    /// When, RFC 3339.
    pub at: String,
    /// Why (for `failed`), by whom, or which refinement with what outcome.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// The delivered extrinsic and how it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    /// Maps lidar points into the camera optical frame (x right, y down, z forward).
    pub camera_from_lidar: PoseMatrix,
    /// Uncertainty of the delivered pose, where the refinement that made it estimated one.
    pub uncertainty: Option<Uncertainty>,
    /// Per-axis standard deviations and the covariance, with `uncertainty`.
    #[serde(default)]
    pub covariance: Option<PoseCovariance>,
    /// How the pose was made.
    pub method: ResultMethod,
    /// The refinement whose proposal the delivered pose is, or (for
    /// [`ResultMethod::ManualRefinedManual`]) the last one accepted before the hand edits.
    #[serde(default)]
    pub refinement: Option<RefinementUsed>,
    /// The session's anchors, each with its reprojection error at the delivered pose.
    #[serde(default)]
    pub anchors: Vec<AnchorResidual>,
    /// Who submitted it (the claim holder's name).
    #[serde(default)]
    pub submitted_by: Option<String>,
    /// When it was delivered, RFC 3339.
    pub delivered_at: String,
}

/// `GET /jobs/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobView {
    /// The job.
    pub job_id: String,
    /// The vehicle that uploaded the scan.
    pub vehicle_id: String,
    /// The scan it belongs to.
    pub scan_id: String,
    /// The camera (its `frame_id`).
    pub camera: String,
    /// Where it is.
    pub status: JobStatus,
    /// RFC 3339.
    pub created_at: String,
    /// RFC 3339.
    pub updated_at: String,
    /// Why it failed.
    pub error: Option<String>,
    /// Mesh size once meshed.
    pub mesh: Option<MeshCounts>,
    /// The result once delivered.
    pub result: Option<JobResult>,
    /// Every transition, oldest first.
    pub history: Vec<StatusChange>,
}

/// `GET /jobs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobList {
    /// Newest first.
    pub jobs: Vec<JobView>,
    /// Pass as `cursor` for the next page; `null` on the last.
    pub next_cursor: Option<String>,
}

/// One job made by an upload.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct UploadedJob {
    /// The job.
    pub job_id: String,
    /// Its camera.
    pub camera: String,
    /// Its status at upload.
    pub status: JobStatus,
}

/// `POST /scans` → 201.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct UploadResponse {
    /// The stored scan.
    pub scan_id: String,
    /// One job per camera.
    pub jobs: Vec<UploadedJob>,
}

/// Every HTTP error body: `{"error": {"code", "message"}}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ApiError {
    /// The error.
    pub error: ErrorBody,
}

/// `GET /jobs/{id}/initial`: the vehicle's guess.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InitialPose {
    /// The guess composed from the scan's `/tf_static`.
    pub camera_from_lidar: PoseMatrix,
}

/// `GET /jobs/{id}/result` → 202: not delivered (yet).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PendingResult {
    /// Where the job is.
    pub status: JobStatus,
    /// Why it failed, for `failed`.
    pub error: Option<String>,
}

/// `GET /healthz` and `GET /readyz` when all is well.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HealthStatus {
    /// `ok` (the process is up) or `ready` (and its database answers).
    pub status: String,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::RigidTransform;

    #[test]
    fn frames_have_the_documented_json_shape() {
        let frame: ClientFrame = serde_json::from_str(
            r#"{"seq": 3, "edit": {"add_anchor": {"id": "a1", "point_in_lidar": [1,2,3], "pixel": [4,5]}}}"#,
        )
        .unwrap();
        assert_eq!(
            frame,
            ClientFrame {
                seq: 3,
                edit: Edit::AddAnchor(Anchor {
                    id: "a1".into(),
                    point_in_lidar: [1.0, 2.0, 3.0],
                    pixel: [4.0, 5.0]
                })
            }
        );
        let undo: ClientFrame =
            serde_json::from_str(r#"{"seq": 4, "edit": {"undo": {}}}"#).unwrap();
        assert_eq!(undo.edit, Edit::Undo {});
        let set_pose = serde_json::to_value(Edit::SetPose {
            camera_from_lidar: RigidTransform::IDENTITY.into(),
        })
        .unwrap();
        assert_eq!(
            set_pose["set_pose"]["camera_from_lidar"][3],
            serde_json::json!([0.0, 0.0, 0.0, 1.0])
        );
        assert_eq!(
            serde_json::to_string(&ServerFrame::Ack(7)).unwrap(),
            r#"{"ack":7}"#
        );
        let bad = serde_json::from_str::<ClientFrame>(
            r#"{"seq": 1, "edit": {"set_pose": {"camera_from_lidar": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}}}"#,
        );
        assert!(bad.is_err(), "a non-rigid pose is refused");
    }

    #[test]
    fn error_bodies_carry_typed_codes() {
        let body: ApiError = serde_json::from_str(
            r#"{"error": {"code": "not_holder", "message": "claim the job first"}}"#,
        )
        .unwrap();
        assert_eq!(body.error.code, ErrorCode::NotHolder);
        let frame: ServerFrame =
            serde_json::from_str(r#"{"error": {"code": "seq_conflict", "message": "renumber"}}"#)
                .unwrap();
        assert_eq!(
            frame,
            ServerFrame::Error(ErrorBody {
                code: ErrorCode::SeqConflict,
                message: "renumber".into()
            })
        );
    }
}
