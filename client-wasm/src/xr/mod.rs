//! WebXR: an `immersive-vr` session on an `XRWebGLLayer` in `local-floor` space, both eyes at
//! the headset's frame rate, Touch controllers as the paper's §3.4 describes. Right squeeze grabs
//! the virtual camera (precision mode scales the hand's motion 1:10), left squeeze grabs the
//! world (the lidar and everything with it), the right trigger places an anchor where its ray
//! meets the surface or presses a panel button, A toggles precision, B undoes, the right stick
//! nudges yaw/pitch, the left stick turns (x) and scales (y) the world. Every pose change goes
//! through the anchor solver ([`crate::session::calibration::Calibration::ask_pose`]).
//!
//! - [`session`]: entering and ending the session;
//! - [`frame`]: the frame loop (read the runtime, apply the controllers, update, draw both eyes);
//! - [`runtime`]: what a frame reads from the WebXR runtime, once at its start;
//! - [`controllers`]: the controllers' events and their per-frame effect on the camera, the world
//!   and a grabbed anchor;
//! - [`panel`]: the panel in the floor space, its hit-testing and what is drawn on it.

pub mod controllers;
pub mod frame;
pub mod panel;
pub mod runtime;
pub mod session;

use std::cell::RefCell;
use std::rc::Rc;

use glam::DVec3;
use web_sys::{
    CanvasRenderingContext2d, HtmlCanvasElement, XrReferenceSpace, XrSession, XrWebGlLayer,
};
use xrcal_shared::pose::RigidTransform;

use crate::input::interaction::{Grab, WorldPlacement};
use panel::ButtonRect;

pub use session::{enter, exit, is_supported};

/// The running session's state.
pub struct XrState {
    session: XrSession,
    space: XrReferenceSpace,
    layer: XrWebGlLayer,
    /// Where the lidar frame sits in the floor space.
    pub world: WorldPlacement,
    /// The right hand holding the camera (lidar frame).
    pub camera_grab: Option<Grab>,
    /// The right hand holding an anchor (its id): the anchor follows the ray on the surface.
    pub anchor_grab: Option<String>,
    last_hand_in_lidar: Option<RigidTransform>,
    /// The left hand holding the world: its start pose (floor) and the world then.
    world_grab: Option<(RigidTransform, WorldPlacement)>,
    buttons_down: [bool; 8],
    panel_buttons: Vec<ButtonRect>,
    /// What the panel's text quads show: the text and the world placement they were laid on.
    panel_text: Option<(String, WorldPlacement)>,
    panel_buttons_key: String,
    panel_canvas: HtmlCanvasElement,
    panel_context: CanvasRenderingContext2d,
    last_time_ms: Option<f64>,
    /// Right controller's ray, floor space, for drawing.
    right_ray: Option<(DVec3, DVec3)>,
    /// Views drawn in the last frame.
    pub views_last_frame: u32,
    /// Frames rendered.
    pub frames: u64,
}

thread_local! {
    /// The running session (for the debug view and for ending it).
    pub static XR_STATE: RefCell<Option<Rc<RefCell<XrState>>>> = const { RefCell::new(None) };
}
