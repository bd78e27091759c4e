//! The XR panel: a quad in the floor space left of straight ahead, facing the person; its
//! hit-testing against a controller's ray; its background and buttons drawn into a 2D canvas
//! and its text laid out as quads from a glyph atlas, each redrawn only when it changes.

use glam::DVec3;
use wasm_bindgen::JsValue;
use wasm_bindgen::prelude::*;
use web_sys::{CanvasRenderingContext2d, HtmlCanvasElement};

use super::XrState;
use crate::app::App;
use crate::input::interaction::WorldPlacement;
use crate::render::geometry::{QuadVertex, image_quad};
use crate::render::text;
use crate::ui::panel::Action;

/// The panel's texture size, pixels.
pub(super) const PANEL_PX: [u32; 2] = [640, 448];
/// The panel's centre in the floor space, metres: left of straight ahead, below the eyes.
const PANEL_CENTRE_M: [f64; 3] = [-0.55, 1.2, -0.75];
/// The panel's size, metres.
const PANEL_SIZE_M: [f64; 2] = [0.5, 0.35];

/// A panel button's rectangle in texture coordinates (0..1, top-left origin).
#[derive(Debug, Clone, Copy)]
pub(super) struct ButtonRect {
    action: Action,
    min: [f64; 2],
    max: [f64; 2],
}

impl XrState {
    /// Each panel button and its centre in the floor space (tests aim the controller at them).
    pub fn panel_button_centres(&self) -> Vec<(Action, DVec3)> {
        let centre = DVec3::from_array(PANEL_CENTRE_M);
        let (right, up, _) = panel_axes();
        self.panel_buttons
            .iter()
            .map(|b| {
                let u = (b.min[0] + b.max[0]) / 2.0;
                let v = (b.min[1] + b.max[1]) / 2.0;
                let point =
                    centre + right * (u - 0.5) * PANEL_SIZE_M[0] + up * (0.5 - v) * PANEL_SIZE_M[1];
                (b.action, point)
            })
            .collect()
    }

    /// The button at `uv` on the panel (texture coordinates), if any.
    pub(super) fn button_at(&self, uv: [f64; 2]) -> Option<Action> {
        self.panel_buttons
            .iter()
            .find(|b| {
                uv[0] >= b.min[0] && uv[0] <= b.max[0] && uv[1] >= b.min[1] && uv[1] <= b.max[1]
            })
            .map(|b| b.action)
    }
}

/// Where a floor-space ray meets the panel, in its texture coordinates.
pub(super) fn panel_hit(origin: DVec3, direction: DVec3) -> Option<[f64; 2]> {
    let centre = DVec3::from_array(PANEL_CENTRE_M);
    let (right, up, normal) = panel_axes();
    let denominator = direction.dot(normal);
    if denominator.abs() < 1e-9 {
        return None;
    }
    let t = (centre - origin).dot(normal) / denominator;
    if t <= 0.0 {
        return None;
    }
    let offset = origin + t * direction - centre;
    let u = offset.dot(right) / PANEL_SIZE_M[0] + 0.5;
    let v = 0.5 - offset.dot(up) / PANEL_SIZE_M[1];
    ((0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&v)).then_some([u, v])
}

/// The panel's right, up and normal (towards the person) in the floor space: turned to face
/// the floor origin.
fn panel_axes() -> (DVec3, DVec3, DVec3) {
    let centre = DVec3::from_array(PANEL_CENTRE_M);
    let normal = DVec3::new(-centre.x, 0.0, -centre.z).normalize_or(DVec3::Z);
    let right = DVec3::Y.cross(normal).normalize_or(DVec3::X);
    (right, DVec3::Y, normal)
}

fn panel_quad(world: &WorldPlacement) -> [QuadVertex; 6] {
    let lidar_from_floor = world.floor_from_lidar().inverse();
    image_quad(&panel_corners_floor(0.0).map(|corner| lidar_from_floor.transform_point3(corner)))
}

/// Panel text: where the first line starts and each character's size, panel coordinates (a
/// 640 × 448 px panel with 14 × 26 px characters).
const TEXT_ORIGIN: [f64; 2] = [16.0 / 640.0, 10.0 / 448.0];
const TEXT_CHAR_SIZE: [f64; 2] = [14.0 / 640.0, 26.0 / 448.0];
/// Text lines and characters per line that fit above the buttons.
const TEXT_MAX_LINES: usize = 11;
const TEXT_MAX_CHARS: usize = 43;

/// The glyph atlas: white monospace glyphs on transparent cells.
pub(super) fn glyph_atlas() -> Result<HtmlCanvasElement, JsValue> {
    let (canvas, context) = canvas_2d(text::atlas_size_px())?;
    context.set_fill_style_str("#e8ecf4");
    context.set_font("32px monospace");
    context.set_text_baseline("middle");
    context.set_text_align("center");
    for ch in text::ATLAS_CHARS.chars() {
        let (column, row) = text::cell_of(ch);
        let x = f64::from(column * text::CELL_PX[0]) + f64::from(text::CELL_PX[0]) / 2.0;
        let y = f64::from(row * text::CELL_PX[1]) + f64::from(text::CELL_PX[1]) / 2.0;
        context.fill_text(&ch.to_string(), x, y)?;
    }
    Ok(canvas)
}

/// The panel's corners (floor space), top-left first, clockwise, `lift_m` towards the person.
fn panel_corners_floor(lift_m: f64) -> [DVec3; 4] {
    let (right, up, normal) = panel_axes();
    let centre = DVec3::from_array(PANEL_CENTRE_M) + normal * lift_m;
    let half_w = right * PANEL_SIZE_M[0] / 2.0;
    let half_h = up * PANEL_SIZE_M[1] / 2.0;
    [
        centre - half_w + half_h,
        centre + half_w + half_h,
        centre + half_w - half_h,
        centre - half_w - half_h,
    ]
}

/// A detached canvas of `[width, height]` pixels with its 2D context (the panel's, made once per
/// session, and the glyph atlas).
pub(super) fn canvas_2d(
    [width, height]: [u32; 2],
) -> Result<(HtmlCanvasElement, CanvasRenderingContext2d), JsValue> {
    let document = web_sys::window()
        .and_then(|w| w.document())
        .ok_or_else(|| JsValue::from_str("no document"))?;
    let canvas: HtmlCanvasElement = document.create_element("canvas")?.dyn_into()?;
    canvas.set_width(width);
    canvas.set_height(height);
    let context: CanvasRenderingContext2d = canvas
        .get_context("2d")?
        .ok_or_else(|| JsValue::from_str("no 2d context"))?
        .dyn_into()?;
    Ok((canvas, context))
}

/// Draws the panel's background and buttons into its canvas (the text is drawn over it from the
/// glyph atlas); returns the button rectangles.
fn draw_panel(
    context: &CanvasRenderingContext2d,
    actions: &[Action],
    precision: bool,
) -> Result<Vec<ButtonRect>, JsValue> {
    let [width, height] = PANEL_PX;
    context.clear_rect(0.0, 0.0, f64::from(width), f64::from(height));
    context.set_fill_style_str("rgba(20, 24, 32, 0.92)");
    context.fill_rect(0.0, 0.0, f64::from(width), f64::from(height));
    let mut rects = Vec::new();
    let (columns, button_w, button_h) = (4, 148.0, 48.0);
    let top = f64::from(height) - 2.0 * (button_h + 10.0) - 6.0;
    for (i, action) in actions.iter().enumerate() {
        let (column, row) = (i % columns, i / columns);
        let x = 12.0 + column as f64 * (button_w + 8.0);
        let y = top + row as f64 * (button_h + 10.0);
        let is_on = *action == Action::Precision && precision;
        context.set_fill_style_str(if is_on { "#3d7be0" } else { "#394256" });
        context.fill_rect(x, y, button_w, button_h);
        context.set_fill_style_str("#ffffff");
        context.set_font("20px sans-serif");
        context.fill_text(action.label(), x + 10.0, y + 31.0)?;
        rects.push(ButtonRect {
            action: *action,
            min: [x / f64::from(width), y / f64::from(height)],
            max: [
                (x + button_w) / f64::from(width),
                (y + button_h) / f64::from(height),
            ],
        });
    }
    Ok(rects)
}

/// Brings the panel up to date: its background and buttons when they change, its text (glyph
/// quads, cheap) when the text or the world moved.
pub(super) fn update(this: &mut App, xr: &mut XrState) {
    let panel = this.panel();
    let precision = this.precision;
    let buttons_key = format!("{:?}{precision}", panel.buttons);
    if buttons_key != xr.panel_buttons_key
        && let Ok(rects) = draw_panel(&xr.panel_context, &panel.buttons, precision)
    {
        let quad = panel_quad(&xr.world);
        let _ = this.renderer.set_panel(&xr.panel_canvas, &quad);
        xr.panel_buttons = rects;
        xr.panel_buttons_key = buttons_key;
    }
    let lines: Vec<String> = panel
        .lines()
        .into_iter()
        .take(TEXT_MAX_LINES)
        .map(|line| line.chars().take(TEXT_MAX_CHARS).collect())
        .collect();
    let text_key = (lines.join("\n"), xr.world);
    if xr.panel_text.as_ref() != Some(&text_key) {
        let lidar_from_floor = xr.world.floor_from_lidar().inverse();
        let corners =
            panel_corners_floor(0.002).map(|corner| lidar_from_floor.transform_point3(corner));
        this.renderer
            .set_text(&text::layout(&lines, TEXT_ORIGIN, TEXT_CHAR_SIZE, &corners));
        if xr.panel_text.as_ref().map(|(_, world)| world) != Some(&xr.world) {
            this.renderer.move_panel(&panel_quad(&xr.world));
        }
        xr.panel_text = Some(text_key);
    }
}
