//! Entering the `immersive-vr` session (an `XRWebGLLayer` on the page's WebGL2 context, the
//! `local-floor` space, the panel's canvas and the glyph atlas) and ending it.

use std::cell::RefCell;
use std::rc::Rc;

use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use wasm_bindgen_futures::JsFuture;
use web_sys::{
    XrReferenceSpace, XrReferenceSpaceType, XrRenderStateInit, XrSession, XrSessionInit,
    XrSessionMode, XrWebGlLayer,
};

use super::frame::request_frame;
use super::panel::{PANEL_PX, canvas_2d, glyph_atlas};
use super::{XR_STATE, XrState, controllers};
use crate::app::AppRef;
use crate::input::interaction::WorldPlacement;

/// Whether this browser offers `immersive-vr`.
pub async fn is_supported() -> bool {
    let Some(window) = web_sys::window() else {
        return false;
    };
    let xr = window.navigator().xr();
    if xr.is_undefined() {
        return false;
    }
    match JsFuture::from(xr.is_session_supported(XrSessionMode::ImmersiveVr)).await {
        Ok(value) => value.as_bool().unwrap_or(false),
        Err(_) => false,
    }
}

/// Starts the immersive session and its frame loop.
pub async fn enter(app: &AppRef) -> Result<(), JsValue> {
    let window = web_sys::window().ok_or_else(|| JsValue::from_str("no window"))?;
    let xr = window.navigator().xr();
    let init = XrSessionInit::new();
    init.set_required_features(&[JsValue::from_str("local-floor")]);
    let session: XrSession =
        JsFuture::from(xr.request_session_with_options(XrSessionMode::ImmersiveVr, &init))
            .await?
            .unchecked_into();
    let gl = app.borrow().renderer.gl().clone();
    JsFuture::from(gl.make_xr_compatible()).await?;
    let layer = XrWebGlLayer::new_with_web_gl2_rendering_context(&session, &gl)?;
    let render_state = XrRenderStateInit::new();
    render_state.set_base_layer(Some(&layer));
    session.update_render_state_with_state(&render_state);
    let space: XrReferenceSpace =
        JsFuture::from(session.request_reference_space(XrReferenceSpaceType::LocalFloor))
            .await?
            .unchecked_into();
    let (panel_canvas, panel_context) = canvas_2d(PANEL_PX)?;
    app.borrow_mut().renderer.set_atlas(&glyph_atlas()?)?;
    let state = Rc::new(RefCell::new(XrState {
        session: session.clone(),
        space,
        layer,
        world: WorldPlacement::default(),
        camera_grab: None,
        anchor_grab: None,
        last_hand_in_lidar: None,
        world_grab: None,
        buttons_down: [false; 8],
        panel_buttons: Vec::new(),
        panel_text: None,
        panel_buttons_key: String::new(),
        panel_canvas,
        panel_context,
        last_time_ms: None,
        right_ray: None,
        views_last_frame: 0,
        frames: 0,
    }));
    app.borrow_mut().in_xr = true;
    install_events(app, &state);
    XR_STATE.with(|s| *s.borrow_mut() = Some(state.clone()));
    request_frame(app, &state);
    Ok(())
}

/// Ends the running session, if any.
pub fn exit() {
    XR_STATE.with(|s| {
        if let Some(state) = s.borrow().as_ref() {
            let _ = state.borrow().session.end();
        }
    });
}

/// Listens for the controllers, and for the session's end (the desktop loop then resumes).
fn install_events(app: &AppRef, state: &Rc<RefCell<XrState>>) {
    controllers::install(app, state);
    let session = state.borrow().session.clone();
    let on_end = {
        let app = app.clone();
        Closure::<dyn FnMut()>::new(move || {
            app.borrow_mut().in_xr = false;
            XR_STATE.with(|s| *s.borrow_mut() = None);
        })
    };
    session.set_onend(Some(on_end.as_ref().unchecked_ref()));
    on_end.forget();
}
