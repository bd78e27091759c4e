//! The Touch controllers: the right trigger (a panel button, else an anchor on the surface), the
//! squeezes (right: the camera, or the anchor pointed at; left: the world) from their events,
//! and once per frame what the held grips, the sticks and the A and B buttons do.

use std::cell::RefCell;
use std::rc::Rc;

use glam::{DQuat, DVec3};
use wasm_bindgen::prelude::*;
use web_sys::{XrHandedness, XrInputSource, XrInputSourceEvent};
use xrcal_shared::pose::RigidTransform;

use super::XrState;
use super::panel::panel_hit;
use super::runtime::{HandInput, rigid_from_xr};
use crate::app::{App, AppRef, PRECISION_SCALE};
use crate::input::interaction::{Dof, Grab, Ray, WorldPlacement, nudge};
use crate::ui::panel::Action;

/// Buttons of the `xr-standard` gamepad mapping.
const BUTTON_A: u32 = 4;
const BUTTON_B: u32 = 5;

/// Listens for the controllers' events: the right trigger (select), either squeeze and its
/// release.
pub(super) fn install(app: &AppRef, state: &Rc<RefCell<XrState>>) {
    let session = state.borrow().session.clone();
    let on_select = {
        let app = app.clone();
        let state = state.clone();
        Closure::<dyn FnMut(XrInputSourceEvent)>::new(move |event: XrInputSourceEvent| {
            let source: XrInputSource = event.input_source();
            if source.handedness() != XrHandedness::Right {
                return;
            }
            let frame = event.frame();
            let space = state.borrow().space.clone();
            let Some(pose) = frame.get_pose(&source.target_ray_space(), &space) else {
                return;
            };
            let floor_from_ray = rigid_from_xr(&pose.transform());
            trigger(&app, &state, &floor_from_ray);
        })
    };
    session.set_onselectstart(Some(on_select.as_ref().unchecked_ref()));
    on_select.forget();

    let on_squeeze = {
        let app = app.clone();
        let state = state.clone();
        Closure::<dyn FnMut(XrInputSourceEvent)>::new(move |event: XrInputSourceEvent| {
            let source: XrInputSource = event.input_source();
            let frame = event.frame();
            let mut xr = state.borrow_mut();
            let Some(grip) = source.grip_space() else {
                return;
            };
            let Some(pose) = frame.get_pose(&grip, &xr.space) else {
                return;
            };
            let floor_from_hand = rigid_from_xr(&pose.transform());
            if source.handedness() == XrHandedness::Right {
                // Squeezing while pointing at an anchor grabs the anchor, else the camera.
                let ray = frame
                    .get_pose(&source.target_ray_space(), &xr.space)
                    .map(|p| rigid_from_xr(&p.transform()));
                let pointed = ray.and_then(|ray| pointed_anchor(&app.borrow(), &xr.world, &ray));
                if let Some(id) = pointed {
                    xr.anchor_grab = Some(id);
                    return;
                }
                let lidar_from_hand = xr.world.lidar_from_floor_pose(&floor_from_hand);
                let lidar_from_camera = app.borrow().calibration.pose().inverse();
                xr.camera_grab = Some(Grab::new(lidar_from_hand, lidar_from_camera));
                xr.last_hand_in_lidar = Some(lidar_from_hand);
            } else {
                xr.world_grab = Some((floor_from_hand, xr.world));
            }
        })
    };
    session.set_onsqueezestart(Some(on_squeeze.as_ref().unchecked_ref()));
    on_squeeze.forget();

    let on_release = {
        let state = state.clone();
        Closure::<dyn FnMut(XrInputSourceEvent)>::new(move |event: XrInputSourceEvent| {
            let mut xr = state.borrow_mut();
            if event.input_source().handedness() == XrHandedness::Right {
                xr.camera_grab = None;
                xr.anchor_grab = None;
                xr.last_hand_in_lidar = None;
            } else {
                xr.world_grab = None;
            }
        })
    };
    session.set_onsqueezeend(Some(on_release.as_ref().unchecked_ref()));
    on_release.forget();
}

/// Anchors within this angle of the controller's ray are pointed at, radians (about 2°).
const ANCHOR_POINTING_RAD: f64 = 0.035;

/// The anchor the floor-space ray points at (the nearest in angle within
/// [`ANCHOR_POINTING_RAD`]).
fn pointed_anchor(
    app: &App,
    world: &WorldPlacement,
    floor_from_ray: &RigidTransform,
) -> Option<String> {
    let origin = floor_from_ray.translation_m;
    let direction = floor_from_ray.rotation * DVec3::NEG_Z;
    let floor_from_lidar = world.floor_from_lidar();
    app.calibration
        .anchors()
        .iter()
        .filter_map(|anchor| {
            let point = floor_from_lidar.transform_point3(DVec3::from_array(anchor.point_in_lidar));
            let angle = direction.angle_between(point - origin);
            (angle < ANCHOR_POINTING_RAD).then(|| (angle, anchor.id.clone()))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, id)| id)
}

/// The right trigger: a panel button if the ray hits one, else an anchor on the surface.
fn trigger(app: &AppRef, state: &Rc<RefCell<XrState>>, floor_from_ray: &RigidTransform) {
    let origin = floor_from_ray.translation_m;
    let direction = floor_from_ray.rotation * DVec3::NEG_Z;
    let button = panel_hit(origin, direction).and_then(|uv| state.borrow().button_at(uv));
    if let Some(action) = button {
        App::act(app, action);
        return;
    }
    let world = state.borrow().world;
    let ray_in_lidar = world.lidar_from_floor_pose(floor_from_ray);
    let ray = Ray {
        origin_m: ray_in_lidar.translation_m,
        // A unit quaternion keeps the length.
        direction: ray_in_lidar.rotation * DVec3::NEG_Z,
    };
    let _ = app.borrow_mut().anchor_at_ray(&ray);
}

/// Applies the controllers as the frame's start saw them: the right ray, the A and B presses,
/// the right hand and stick on the camera, the left on the world, a grabbed anchor along the
/// ray. Returns the pressed actions, to run once the XR state is released.
pub(super) fn apply_hands(
    app: &AppRef,
    xr: &mut XrState,
    hands: &[HandInput],
    head_m: DVec3,
    dt_s: f64,
) -> Vec<Action> {
    let mut pending_actions = Vec::new();
    xr.right_ray = None;
    for hand in hands {
        if hand.is_right
            && let Some(ray) = hand.ray
        {
            xr.right_ray = Some((ray.translation_m, ray.rotation * DVec3::NEG_Z));
        }
        press_buttons(xr, hand, &mut pending_actions);
        if hand.is_right {
            move_camera(app, xr, hand, dt_s);
        } else {
            move_world(xr, hand, head_m, dt_s);
        }
    }
    move_grabbed_anchor(app, xr);
    pending_actions
}

/// A and B of the right controller pressed since the last frame: precision, undo.
fn press_buttons(xr: &mut XrState, hand: &HandInput, pending_actions: &mut Vec<Action>) {
    let is_right = hand.is_right;
    let buttons = &hand.buttons;
    let offset = if is_right { 0 } else { 4 };
    for (button, slot) in [(BUTTON_A, 0), (BUTTON_B, 1)] {
        let pressed = buttons.get(button as usize).copied().unwrap_or(false);
        let was = xr.buttons_down[offset + slot];
        xr.buttons_down[offset + slot] = pressed;
        if pressed && !was && is_right {
            pending_actions.push(if slot == 0 {
                Action::Precision
            } else {
                Action::Undo
            });
        }
    }
}

/// The right hand: the grabbed camera follows the grip (scaled in precision mode), the stick
/// nudges yaw and pitch.
fn move_camera(app: &AppRef, xr: &mut XrState, hand: &HandInput, dt_s: f64) {
    let (stick_x, stick_y) = hand.stick;
    if let (Some(grab), Some(floor_from_hand)) = (xr.camera_grab, hand.grip) {
        let lidar_from_hand = xr.world.lidar_from_floor_pose(&floor_from_hand);
        if xr.last_hand_in_lidar != Some(lidar_from_hand) {
            xr.last_hand_in_lidar = Some(lidar_from_hand);
            let mut this = app.borrow_mut();
            let scale = if this.precision { PRECISION_SCALE } else { 1.0 };
            let asked = grab.held(&lidar_from_hand, scale).inverse();
            this.calibration.ask_pose(&asked);
        }
    }
    if stick_x != 0.0 || stick_y != 0.0 {
        let mut this = app.borrow_mut();
        let rate_rad =
            2_f64.to_radians() * dt_s * if this.precision { PRECISION_SCALE } else { 1.0 };
        let pose = this.calibration.pose();
        let asked = nudge(
            &nudge(&pose, Dof::Yaw, stick_x * rate_rad),
            Dof::Pitch,
            -stick_y * rate_rad,
        );
        this.calibration.ask_pose(&asked);
    }
}

/// The left hand: the grabbed world follows the grip, the stick turns the world about the
/// vertical through the head (x) and scales it about the head (y).
fn move_world(xr: &mut XrState, hand: &HandInput, head_m: DVec3, dt_s: f64) {
    let (stick_x, stick_y) = hand.stick;
    if let (Some((hand_start, world_start)), Some(hand_now)) = (xr.world_grab, hand.grip) {
        let turned = hand_now.rotation * hand_start.rotation.inverse();
        xr.world = WorldPlacement {
            rotation: (turned * world_start.rotation).normalize(),
            origin_m: turned * (world_start.origin_m - hand_start.translation_m)
                + hand_now.translation_m,
            scale: world_start.scale,
        };
    }
    if stick_x != 0.0 {
        // Turn the world about the vertical through the head.
        let turn = DQuat::from_rotation_y(-stick_x * 45_f64.to_radians() * dt_s);
        xr.world.rotation = (turn * xr.world.rotation).normalize();
        xr.world.origin_m = head_m + turn * (xr.world.origin_m - head_m);
    }
    if stick_y != 0.0 {
        xr.world.scale_about((-stick_y * dt_s).exp(), head_m);
    }
}

/// A grabbed anchor moves to where the right ray meets the surface (if it moved by more than a
/// millimetre).
fn move_grabbed_anchor(app: &AppRef, xr: &XrState) {
    if let (Some(id), Some((origin, direction))) = (xr.anchor_grab.clone(), xr.right_ray) {
        let lidar_from_floor = xr.world.floor_from_lidar().inverse();
        let ray = Ray {
            origin_m: lidar_from_floor.transform_point3(origin),
            direction: lidar_from_floor
                .transform_vector3(direction)
                .normalize_or(DVec3::X),
        };
        let mut this = app.borrow_mut();
        if let Some((_, point)) = ray.hit(&this.calibration.ray_index) {
            let is_moved = this
                .calibration
                .anchors()
                .iter()
                .find(|a| a.id == id)
                .is_some_and(|a| (DVec3::from_array(a.point_in_lidar) - point).length() > 1e-3);
            if is_moved {
                this.calibration.move_anchor(&id, point);
            }
        }
    }
}
