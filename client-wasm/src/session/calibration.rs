//! The calibration session as the client holds it, free of the browser: the local mirror of the
//! server's session (the same [`SessionModel`] the server replays), the anchor solver every pose
//! change passes through, the edit stream, the proposal on offer and the layer toggles. Desktop
//! and XR input both end here; the renderer reads from here.

use glam::DVec3;
use xrcal_shared::anchors::{AnchorSolution, AnchorSolver};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::mesh::{RayIndex, SurfaceMesh};
use xrcal_shared::pose::{PoseMatrix, RigidTransform};
use xrcal_shared::protocol::{
    Anchor, Edit, ErrorBody, ErrorCode, Proposal, ServerFrame, SessionModel,
};

use crate::input::interaction::{Dof, PoseReadout, nudge};
use crate::session::stream::EditStream;

/// What is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Layers {
    /// The camera image projected onto the mesh (off: the mesh in grey).
    pub projected_image: bool,
    /// Lidar points (the mesh vertices) as squares.
    pub points: bool,
    /// Points coloured by intensity instead of range.
    pub points_by_intensity: bool,
    /// Mesh edges.
    pub wireframe: bool,
    /// The virtual camera's frustum with the image on its far plane, the lidar model, anchors.
    pub camera_model: bool,
    /// The classic overlay: the camera image as a flat panel with the lidar points projected
    /// into it through the current pose and the camera model.
    pub overlay: bool,
}

impl Default for Layers {
    fn default() -> Self {
        Self {
            projected_image: true,
            points: false,
            points_by_intensity: false,
            wireframe: false,
            camera_model: true,
            overlay: false,
        }
    }
}

/// Why an anchor could not be placed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AnchorPlacementError {
    /// The point is not on the image at the current pose.
    #[error("the camera does not see that point; pick one where the image is projected")]
    NotInImage,
    /// The session holds the most anchors it takes.
    #[error("at most {limit} anchors; remove one first")]
    TooMany {
        /// The limit.
        limit: usize,
    },
}

/// The client's session.
#[derive(Debug)]
pub struct Calibration {
    /// The job's camera.
    pub camera: CameraModel,
    /// The job's surface.
    pub mesh: SurfaceMesh,
    /// Ray casts against `mesh` (anchors are picked, and dragged in XR, every frame).
    pub ray_index: RayIndex,
    /// The local mirror: the server's last state with the unacknowledged edits applied.
    model: SessionModel,
    solver: AnchorSolver,
    solution: AnchorSolution,
    /// The edit stream.
    pub stream: EditStream,
    /// A refinement result waiting for accept or reject.
    pub proposal: Option<Proposal>,
    /// Draw toggles.
    pub layers: Layers,
    /// Bumped whenever pose or anchors change (the renderer redraws its depth map).
    pub revision: u64,
    /// The last error the server or the solver reported, for the panel.
    pub last_error: Option<String>,
    /// Whether the server has said the session's state once.
    pub has_state: bool,
    can_undo: bool,
    can_redo: bool,
    anchor_counter: u64,
}

impl Calibration {
    /// A session at `initial` (replaced by the server's state on connect).
    pub fn new(camera: CameraModel, mesh: SurfaceMesh, initial: PoseMatrix) -> Self {
        let mut calibration = Self {
            camera,
            ray_index: RayIndex::new(&mesh),
            mesh,
            model: SessionModel::new(initial),
            solver: AnchorSolver::default(),
            solution: AnchorSolution::default(),
            stream: EditStream::new(),
            proposal: None,
            layers: Layers::default(),
            revision: 0,
            last_error: None,
            has_state: false,
            can_undo: false,
            can_redo: false,
            anchor_counter: 0,
        };
        calibration.resolve();
        calibration
    }

    /// The pose the camera has now (`camera_from_lidar`, as the last edit set it).
    pub fn pose(&self) -> RigidTransform {
        self.model.camera_from_lidar().transform()
    }

    /// The pose exactly as the last edit set it (what submit delivers).
    pub fn pose_matrix(&self) -> PoseMatrix {
        self.model.camera_from_lidar()
    }

    /// The anchors.
    pub fn anchors(&self) -> &[Anchor] {
        self.model.anchors()
    }

    /// The solver's view of the current pose: residuals, flags, DoF left.
    pub fn solution(&self) -> &AnchorSolution {
        &self.solution
    }

    /// The panel's readout.
    pub fn readout(&self) -> PoseReadout {
        PoseReadout::of(&self.pose())
    }

    /// Whether undo / redo would do something (as far as the client knows).
    pub fn can_undo_redo(&self) -> (bool, bool) {
        (self.can_undo, self.can_redo)
    }

    fn resolve(&mut self) {
        let pose = self.pose();
        let anchors = self.model.anchors().to_vec();
        self.solver
            .solve_into(&pose, &anchors, &self.camera, &mut self.solution);
        self.revision += 1;
    }

    fn apply_local(&mut self, edit: &Edit) {
        let seq = self.model.last_seq() + 1;
        match self.model.apply(seq, edit) {
            Ok(()) => {
                if !matches!(
                    edit,
                    Edit::Undo {} | Edit::Redo {} | Edit::RejectProposal { .. }
                ) {
                    self.can_undo = true;
                    self.can_redo = false;
                }
            }
            Err(error) => self.last_error = Some(error.to_string()),
        }
    }

    fn edit(&mut self, edit: Edit) {
        self.apply_local(&edit);
        self.stream.push(edit);
        self.resolve();
    }

    /// The person asks for `asked` (a grab, a drag, a nudge): the anchor solver turns it into
    /// the nearest pose that keeps every anchor, which becomes a pose edit.
    pub fn ask_pose(&mut self, asked: &RigidTransform) {
        let anchors = self.model.anchors().to_vec();
        self.solver
            .solve_into(asked, &anchors, &self.camera, &mut self.solution);
        if let xrcal_shared::anchors::SolveStatus::Failed(error) = &self.solution.status {
            self.last_error = Some(error.to_string());
            return;
        }
        let solved = self.solution.camera_from_lidar;
        self.edit(Edit::SetPose {
            camera_from_lidar: PoseMatrix::from(solved),
        });
    }

    /// A keyboard nudge of `step` (metres or radians) along one degree of freedom.
    pub fn nudge(&mut self, dof: Dof, step: f64) {
        let asked = nudge(&self.pose(), dof, step);
        self.ask_pose(&asked);
    }

    /// Pins `point_in_lidar` to the pixel it is projected onto now.
    pub fn add_anchor(&mut self, point_in_lidar: DVec3) -> Result<String, AnchorPlacementError> {
        let limit = xrcal_shared::protocol::MAX_ANCHORS;
        if self.model.anchors().len() >= limit {
            return Err(AnchorPlacementError::TooMany { limit });
        }
        let pixel = self
            .camera
            .project(self.pose().transform_point(point_in_lidar))
            .filter(|pixel| self.camera.contains_pixel(*pixel))
            .ok_or(AnchorPlacementError::NotInImage)?;
        self.anchor_counter += 1;
        let id = format!("a{}-{}", self.model.last_seq() + 1, self.anchor_counter);
        self.edit(Edit::AddAnchor(Anchor {
            id: id.clone(),
            point_in_lidar: point_in_lidar.to_array(),
            pixel: pixel.to_array(),
        }));
        Ok(id)
    }

    /// Moves anchor `id` to another surface point; its pixel stays, so the image at that pixel
    /// now lies on the new point and the pose follows through the solver.
    pub fn move_anchor(&mut self, id: &str, point_in_lidar: DVec3) {
        let Some(anchor) = self.model.anchors().iter().find(|a| a.id == id).cloned() else {
            return;
        };
        self.edit(Edit::MoveAnchor(Anchor {
            point_in_lidar: point_in_lidar.to_array(),
            ..anchor
        }));
        let pose = self.pose();
        self.ask_pose(&pose);
    }

    /// Removes the most recently placed anchor.
    pub fn remove_last_anchor(&mut self) {
        if let Some(anchor) = self.model.anchors().last() {
            let id = anchor.id.clone();
            self.edit(Edit::RemoveAnchor { id });
        }
    }

    /// Undo (the server answers with its state, which is applied).
    pub fn undo(&mut self) {
        self.edit(Edit::Undo {});
    }

    /// Redo.
    pub fn redo(&mut self) {
        self.edit(Edit::Redo {});
    }

    /// Accepts the proposal on offer: it becomes a pose edit, as it is (not through the
    /// solver: the refinement already had the anchors as a prior).
    pub fn accept_proposal(&mut self) {
        if self.proposal.as_ref().is_some_and(|p| p.refused.is_some()) {
            // It declined to move: there is nothing to take (the server refuses that too).
            return self.reject_proposal();
        }
        if let Some(proposal) = self.proposal.take() {
            self.edit(Edit::AcceptProposal {
                refine_id: proposal.refine_id,
                camera_from_lidar: proposal.camera_from_lidar,
            });
        }
    }

    /// Rejects the proposal on offer (the job's history records it).
    pub fn reject_proposal(&mut self) {
        if let Some(proposal) = self.proposal.take() {
            self.edit(Edit::RejectProposal {
                refine_id: proposal.refine_id,
            });
        }
    }

    /// A frame from the server.
    pub fn on_server_frame(&mut self, frame: ServerFrame) {
        match frame {
            ServerFrame::Ack(seq) => self.stream.on_ack(seq),
            ServerFrame::State(snapshot) => {
                let later = self.stream.on_state(&snapshot);
                self.model = SessionModel::from_snapshot(&snapshot);
                self.can_undo = snapshot.can_undo;
                self.can_redo = snapshot.can_redo;
                for edit in &later {
                    self.apply_local(edit);
                }
                self.has_state = true;
                self.resolve();
            }
            ServerFrame::Proposal(proposal) => self.proposal = Some(*proposal),
            ServerFrame::Error(error) => self.on_server_error(error),
        }
    }

    /// An error frame from the server: the one place the client tells error codes apart (the
    /// edit stream renumbers after these); every error's message goes to the panel.
    fn on_server_error(&mut self, error: ErrorBody) {
        match error.code {
            ErrorCode::BadEdit => self.stream.on_refused(),
            ErrorCode::SeqConflict | ErrorCode::SeqGap => self.stream.on_conflict(),
            _ => {}
        }
        self.last_error = Some(error.message);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;
    use xrcal_shared::protocol::SessionSnapshot;

    fn scene() -> Calibration {
        let camera = CameraModel::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5);
        // Looking along lidar +x from 0.2 m above the lidar.
        let optical_axes = glam::DMat3::from_cols(-DVec3::Y, -DVec3::Z, DVec3::X);
        let lidar_from_camera =
            RigidTransform::new(DQuat::from_mat3(&optical_axes), DVec3::new(0.0, 0.0, 0.2));
        let mesh = SurfaceMesh {
            vertices_m: Vec::new(),
            vertex_intensities: Vec::new(),
            triangles: Vec::new(),
        };
        let mut calibration =
            Calibration::new(camera, mesh, PoseMatrix::from(lidar_from_camera.inverse()));
        calibration.on_server_frame(ServerFrame::State(SessionSnapshot {
            last_seq: 0,
            camera_from_lidar: PoseMatrix::from(lidar_from_camera.inverse()),
            anchors: Vec::new(),
            can_undo: false,
            can_redo: false,
        }));
        calibration
    }

    #[test]
    fn an_anchor_holds_its_pixel_while_the_pose_is_pushed_around() {
        let mut calibration = scene();
        let point = DVec3::new(10.0, 1.0, 0.5);
        calibration.add_anchor(point).expect("in view");
        let pixel = glam::DVec2::from_array(calibration.anchors()[0].pixel);
        for (dof, step) in [
            (Dof::Yaw, 0.02),
            (Dof::X, 0.3),
            (Dof::Pitch, -0.01),
            (Dof::Z, 0.5),
        ] {
            calibration.nudge(dof, step);
            let projected = calibration
                .camera
                .project(calibration.pose().transform_point(point))
                .expect("still in front");
            assert!(
                (projected - pixel).length() < 1e-6,
                "{dof:?}: {projected} vs {pixel}"
            );
        }
        assert_eq!(calibration.solution().dof_left, 4);
    }

    #[test]
    fn moving_an_anchor_moves_the_camera_so_its_pixel_lands_on_the_new_point() {
        let mut calibration = scene();
        let id = calibration
            .add_anchor(DVec3::new(10.0, 1.0, 0.5))
            .expect("in view");
        let pixel = glam::DVec2::from_array(calibration.anchors()[0].pixel);
        let moved_to = DVec3::new(10.0, 1.3, 0.6);
        calibration.move_anchor(&id, moved_to);
        assert_eq!(calibration.anchors()[0].point_in_lidar, moved_to.to_array());
        let projected = calibration
            .camera
            .project(calibration.pose().transform_point(moved_to))
            .expect("in front");
        assert!(
            (projected - pixel).length() < 1e-6,
            "{projected} vs {pixel}"
        );
    }

    #[test]
    fn anchors_outside_the_image_are_refused() {
        let mut calibration = scene();
        assert_eq!(
            calibration.add_anchor(DVec3::new(-5.0, 0.0, 0.0)),
            Err(AnchorPlacementError::NotInImage)
        );
    }

    #[test]
    fn the_servers_state_replaces_the_local_one_and_pending_edits_replay_on_it() {
        let mut calibration = scene();
        calibration.nudge(Dof::X, 0.1);
        let moved = calibration.pose();
        // The connection drops before the edit is sent; the server is at seq 0 still.
        calibration.stream.on_disconnected();
        let server_pose = PoseMatrix::from(RigidTransform::IDENTITY);
        calibration.on_server_frame(ServerFrame::State(SessionSnapshot {
            last_seq: 0,
            camera_from_lidar: server_pose,
            anchors: Vec::new(),
            can_undo: false,
            can_redo: false,
        }));
        let (rotation_rad, translation_m) = calibration.pose().distance_to(&moved);
        assert!(
            rotation_rad < 1e-12 && translation_m < 1e-12,
            "the pending pose wins"
        );
        assert_eq!(calibration.stream.unacknowledged(), 1);
    }
}
