//! What the panel shows, in one place for both modes: the desktop page renders it as HTML (from
//! [`PanelContent`] as JSON), XR draws it on a 2D canvas that becomes a texture on a floating quad.

use serde::Serialize;

use crate::session::calibration::Calibration;

/// A panel button and what it does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Action {
    /// Undo the last edit.
    Undo,
    /// Redo.
    Redo,
    /// Remove the newest anchor.
    RemoveAnchor,
    /// Ask the server to refine from the current pose.
    Refine,
    /// Accept the refinement on offer.
    Accept,
    /// Reject it.
    Reject,
    /// Hand motion 1:10.
    Precision,
    /// Deliver the current pose to the vehicle.
    Submit,
}

impl Action {
    /// The button's label.
    pub fn label(self) -> &'static str {
        match self {
            Self::Undo => "Undo",
            Self::Redo => "Redo",
            Self::RemoveAnchor => "Remove anchor",
            Self::Refine => "Refine",
            Self::Accept => "Accept",
            Self::Reject => "Reject",
            Self::Precision => "Precision 1:10",
            Self::Submit => "Submit",
        }
    }
}

/// One anchor's row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnchorRow {
    /// Its id.
    pub id: String,
    /// Pixel error at the current pose.
    pub residual_px: f64,
    /// Flagged by the solver as disagreeing with the others.
    pub outlier: bool,
}

/// Everything the panel shows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PanelContent {
    /// The camera centre in the lidar frame, metres.
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw of the camera, degrees.
    pub roll_pitch_yaw_deg: [f64; 3],
    /// Degrees of freedom the anchors leave.
    pub dof_left: u8,
    /// The anchors.
    pub anchors: Vec<AnchorRow>,
    /// The edit stream's indicator.
    pub status: String,
    /// A refinement on offer: `(rotation change deg, translation change m, uncertainty deg,
    /// uncertainty m, refusal)`.
    pub proposal: Option<ProposalRow>,
    /// The last error, if any.
    pub error: Option<String>,
    /// Whether precision mode is on.
    pub precision: bool,
    /// The keyboard nudge step: degrees, metres.
    pub step_deg_m: [f64; 2],
    /// The buttons, in order.
    pub buttons: Vec<Action>,
    /// The layer toggles (the page's checkboxes follow keyboard toggles).
    pub layers: crate::session::calibration::Layers,
}

/// The proposal's summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProposalRow {
    /// How far it is from the current pose: rotation, degrees.
    pub change_deg: f64,
    /// Translation, metres.
    pub change_m: f64,
    /// Its uncertainty: rotation, degrees.
    pub uncertainty_deg: f64,
    /// Translation, metres.
    pub uncertainty_m: f64,
    /// Cost before and after.
    pub cost_initial: f64,
    /// See `cost_initial`.
    pub cost_final: f64,
    /// Why it did not move, if it refused.
    pub refused: Option<String>,
}

impl PanelContent {
    /// The panel for `calibration`.
    pub fn of(calibration: &Calibration, precision: bool, step_deg_m: [f64; 2]) -> Self {
        let readout = calibration.readout();
        let solution = calibration.solution();
        let anchors = calibration
            .anchors()
            .iter()
            .enumerate()
            .map(|(i, anchor)| AnchorRow {
                id: anchor.id.clone(),
                residual_px: solution.residuals_px.get(i).copied().unwrap_or(f64::NAN),
                outlier: solution.outliers.get(i).copied().unwrap_or(false),
            })
            .collect();
        let proposal = calibration.proposal.as_ref().map(|p| {
            let (change_rad, change_m) = calibration
                .pose()
                .distance_to(&p.camera_from_lidar.transform());
            ProposalRow {
                change_deg: change_rad.to_degrees(),
                change_m,
                uncertainty_deg: p.uncertainty.rotation_deg,
                uncertainty_m: p.uncertainty.translation_m,
                cost_initial: p.cost_initial,
                cost_final: p.cost_final,
                refused: p.refused.clone(),
            }
        });
        let mut buttons = vec![
            Action::Undo,
            Action::Redo,
            Action::RemoveAnchor,
            Action::Refine,
        ];
        // A refinement that declined to move proposes nothing to take: it can only be dismissed.
        match &proposal {
            Some(p) if p.refused.is_none() => buttons.extend([Action::Accept, Action::Reject]),
            Some(_) => buttons.push(Action::Reject),
            None => {}
        }
        buttons.extend([Action::Precision, Action::Submit]);
        Self {
            position_m: readout.position_m.to_array(),
            roll_pitch_yaw_deg: [readout.roll_deg, readout.pitch_deg, readout.yaw_deg],
            dof_left: solution.dof_left,
            anchors,
            status: calibration.stream.status().label().to_owned(),
            proposal,
            error: calibration.last_error.clone(),
            precision,
            step_deg_m,
            buttons,
            layers: calibration.layers,
        }
    }

    /// The text lines (XR panel).
    pub fn lines(&self) -> Vec<String> {
        let [x, y, z] = self.position_m;
        let [roll, pitch, yaw] = self.roll_pitch_yaw_deg;
        let mut lines = vec![
            format!("x {x:+.3} m   y {y:+.3} m   z {z:+.3} m"),
            format!("roll {roll:+.2}°  pitch {pitch:+.2}°  yaw {yaw:+.2}°"),
            format!(
                "{} anchors, {} DoF left{}",
                self.anchors.len(),
                self.dof_left,
                if self.precision {
                    ", precision 1:10"
                } else {
                    ""
                }
            ),
        ];
        for anchor in &self.anchors {
            lines.push(format!(
                "  {}: {:.2} px{}",
                anchor.id,
                anchor.residual_px,
                if anchor.outlier { "  (disagrees)" } else { "" }
            ));
        }
        if let Some(p) = &self.proposal {
            lines.push(match &p.refused {
                Some(reason) => format!("refinement refused: {reason}"),
                None => format!(
                    "refined: moves {:.2}° / {:.3} m, ± {:.2}° / {:.3} m",
                    p.change_deg, p.change_m, p.uncertainty_deg, p.uncertainty_m
                ),
            });
        }
        lines.push(self.status.clone());
        if let Some(error) = &self.error {
            lines.push(error.clone());
        }
        lines
    }
}
