//! What a frame reads from the WebXR runtime, all at its start: the head, each controller's
//! poses, stick and buttons, each eye's viewport and matrices, the layer's framebuffer.

use glam::{DMat4, DQuat, DVec3};
use wasm_bindgen::prelude::*;
use web_sys::{
    XrFrame, XrHandedness, XrInputSource, XrReferenceSpace, XrRigidTransform, XrView, XrViewerPose,
};
use xrcal_shared::pose::RigidTransform;

use super::XrState;

/// Thumbstick deflections below this are ignored.
const STICK_DEAD_ZONE: f64 = 0.15;

/// A WebXR pose as a rigid transform.
pub(super) fn rigid_from_xr(transform: &XrRigidTransform) -> RigidTransform {
    let p = transform.position();
    let o = transform.orientation();
    RigidTransform::new(
        DQuat::from_xyzw(o.x(), o.y(), o.z(), o.w()).normalize(),
        DVec3::new(p.x(), p.y(), p.z()),
    )
}

fn mat4_from(values: &[f32]) -> DMat4 {
    let mut columns = [0.0_f64; 16];
    for (slot, value) in columns.iter_mut().zip(values) {
        *slot = f64::from(*value);
    }
    DMat4::from_cols_array(&columns)
}

/// One controller as the frame's start saw it.
pub(super) struct HandInput {
    pub(super) is_right: bool,
    /// Thumbstick deflection (x right, y back), dead zone applied.
    pub(super) stick: (f64, f64),
    pub(super) buttons: Vec<bool>,
    /// The pointing ray's pose, floor space.
    pub(super) ray: Option<RigidTransform>,
    /// The grip's pose, floor space.
    pub(super) grip: Option<RigidTransform>,
}

/// One eye as the frame's start saw it.
pub(super) struct ViewInput {
    pub(super) viewport: [i32; 4],
    pub(super) projection: DMat4,
    pub(super) view_from_floor: DMat4,
}

/// Everything a frame needs from the WebXR runtime, read once at its start, so the rest of the
/// frame is our own code (and its cost is measured apart from the runtime's: JavaScript under
/// IWER here, native code in a headset's browser).
pub(super) struct FrameInput {
    pub(super) head_m: DVec3,
    pub(super) hands: Vec<HandInput>,
    pub(super) views: Vec<ViewInput>,
    pub(super) framebuffer: Option<web_sys::WebGlFramebuffer>,
}

fn read_hand(source: &XrInputSource, frame: &XrFrame, space: &XrReferenceSpace) -> HandInput {
    let (stick, buttons) = match source.gamepad() {
        Some(gamepad) => {
            let gamepad: web_sys::Gamepad = gamepad.unchecked_into();
            let axes = gamepad.axes();
            let axis = |i: u32| axes.get(i).as_f64().unwrap_or(0.0);
            let dead = |v: f64| if v.abs() < STICK_DEAD_ZONE { 0.0 } else { v };
            let buttons = gamepad
                .buttons()
                .iter()
                .map(|b| {
                    let button: web_sys::GamepadButton = b.unchecked_into();
                    button.pressed()
                })
                .collect();
            ((dead(axis(2)), dead(axis(3))), buttons)
        }
        None => ((0.0, 0.0), Vec::new()),
    };
    HandInput {
        is_right: source.handedness() == XrHandedness::Right,
        stick,
        buttons,
        ray: frame
            .get_pose(&source.target_ray_space(), space)
            .map(|pose| rigid_from_xr(&pose.transform())),
        grip: source
            .grip_space()
            .and_then(|grip| frame.get_pose(&grip, space))
            .map(|pose| rigid_from_xr(&pose.transform())),
    }
}

/// The frame's input; `None` while the runtime has no viewer pose (tracking lost).
pub(super) fn read_frame(xr: &XrState, frame: &XrFrame) -> Option<FrameInput> {
    let viewer: XrViewerPose = frame.get_viewer_pose(&xr.space)?;
    let sources = xr.session.input_sources();
    let hands = (0..sources.length())
        .filter_map(|i| sources.get(i))
        .map(|source| read_hand(&source.unchecked_into(), frame, &xr.space))
        .collect();
    let views = viewer
        .views()
        .iter()
        .filter_map(|view| {
            let view: XrView = view.unchecked_into();
            let viewport = xr.layer.get_viewport(&view)?;
            Some(ViewInput {
                viewport: [
                    viewport.x(),
                    viewport.y(),
                    viewport.width(),
                    viewport.height(),
                ],
                projection: mat4_from(&view.projection_matrix()),
                view_from_floor: mat4_from(&view.transform().inverse().matrix()),
            })
        })
        .collect();
    Some(FrameInput {
        head_m: rigid_from_xr(&viewer.transform()).translation_m,
        hands,
        views,
        framebuffer: xr.layer.framebuffer(),
    })
}
