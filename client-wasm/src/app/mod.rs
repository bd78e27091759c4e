//! The running client in the page: the state desktop and XR share ([`App`]), loading and
//! claiming the job ([`loading`]), what the renderer is given as the pose and layers change
//! ([`scene`], [`classic_overlay`]), the panel's actions ([`actions`]) and the desktop view drawn
//! every animation frame ([`desktop`]). Mouse and keyboard are in [`crate::input`], the edit
//! stream's WebSocket in [`crate::net::socket`]; XR ([`crate::xr`]) drives the same [`App`].

pub mod actions;
pub mod classic_overlay;
pub mod desktop;
pub mod loading;
pub mod scene;

use std::cell::RefCell;
use std::rc::Rc;

use web_sys::HtmlCanvasElement;

use crate::browser::now_ms;
use crate::input::interaction::{Dof, OrbitView};
use crate::input::mouse::Drag;
use crate::net::Api;
use crate::net::socket::EditSocket;
use crate::render::geometry::LineVertex;
use crate::render::renderer::Renderer;
use crate::session::calibration::Calibration;
use crate::ui::frame_cost::{FrameCost, FrameTimer};
use crate::ui::panel::PanelContent;

pub use actions::submit;

/// Nudge steps the person picks from with `[` and `]`: (rotation degrees, translation metres).
pub const NUDGE_STEPS: [(f64, f64); 4] = [(0.01, 0.001), (0.1, 0.01), (0.5, 0.05), (2.0, 0.2)];
/// Hand and mouse motion in precision mode.
pub const PRECISION_SCALE: f64 = 0.1;

/// The client's state in the page.
pub struct App {
    /// The session.
    pub calibration: Calibration,
    /// GPU side.
    pub renderer: Renderer,
    /// HTTP.
    pub api: Api,
    /// The job.
    pub job_id: String,
    /// The canvas drawn into.
    pub canvas: HtmlCanvasElement,
    /// The edit stream's WebSocket and its reconnects.
    pub socket: EditSocket,
    /// The desktop viewer.
    pub orbit: OrbitView,
    /// The mouse drag under way.
    pub(crate) drag: Option<Drag>,
    /// Index into [`NUDGE_STEPS`].
    pub step_index: usize,
    /// Hand / mouse motion scaled by [`PRECISION_SCALE`].
    pub precision: bool,
    rendered_revision: u64,
    /// What [`Self::overlay_lines`] returns.
    overlay_lines: Vec<LineVertex>,
    /// What the overlay's points were projected for: (revision, by intensity).
    overlay_projected: Option<(u64, bool)>,
    /// CPU milliseconds of recent frames (render and input handling in wasm), desktop and XR.
    pub frame_cost: FrameCost,
    /// Whether this frame re-rendered the scene (set by [`Self::sync_scene`]).
    frame_changed_scene: bool,
    /// Draw calls of the last frame, per view.
    pub draw_calls_per_view: u32,
    /// Whether an XR session runs (the desktop loop then pauses).
    pub in_xr: bool,
}

/// Shared handle to the [`App`].
pub type AppRef = Rc<RefCell<App>>;

impl App {
    /// Writes what the edit stream has to send.
    pub fn pump(&mut self) {
        let frames = self.calibration.stream.frames_to_send(now_ms());
        self.socket.send(frames);
    }

    /// Closes the socket as a network failure would (tests cut the connection with this); the
    /// client reconnects by itself.
    pub fn drop_connection(&mut self) {
        self.socket.close();
    }

    /// Keeps the CPU time of one frame.
    pub fn record_frame(&mut self, timer: FrameTimer) {
        let changed = std::mem::take(&mut self.frame_changed_scene);
        self.frame_cost.record(timer.finish(now_ms()), changed);
    }

    /// The step of a nudge along `dof`, scaled by precision mode.
    pub fn step_for(&self, dof: Dof) -> f64 {
        let (degrees, metres) = NUDGE_STEPS[self.step_index];
        let scale = if self.precision { PRECISION_SCALE } else { 1.0 };
        match dof {
            Dof::X | Dof::Y | Dof::Z => metres * scale,
            Dof::Pitch | Dof::Yaw | Dof::Roll => degrees.to_radians() * scale,
        }
    }

    /// The panel's content.
    pub fn panel(&self) -> PanelContent {
        let (degrees, metres) = NUDGE_STEPS[self.step_index];
        PanelContent::of(&self.calibration, self.precision, [degrees, metres])
    }
}
