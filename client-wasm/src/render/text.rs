//! Text for the XR panel as textured quads from a glyph atlas: the atlas is drawn once (2D canvas,
//! monospace), and a text change only rebuilds a small vertex buffer — redrawing and uploading a
//! whole canvas every time the pose readout changed cost several milliseconds a frame.

use glam::DVec3;

use crate::render::geometry::QuadVertex;

/// The characters the atlas holds, in cell order; others are drawn as `?`.
pub const ATLAS_CHARS: &str = " !\"#$%&'()*+,-./0123456789:;<=>?@ABCDEFGHIJKLMNOPQRSTUVWXYZ[\\]^_`abcdefghijklmnopqrstuvwxyz{|}~°±…·×−";
/// Cells per atlas row.
pub const ATLAS_COLUMNS: u32 = 16;
/// One cell, pixels.
pub const CELL_PX: [u32; 2] = [24, 40];

/// The atlas's size in pixels.
pub fn atlas_size_px() -> [u32; 2] {
    let cells = ATLAS_CHARS.chars().count() as u32;
    [
        ATLAS_COLUMNS * CELL_PX[0],
        cells.div_ceil(ATLAS_COLUMNS) * CELL_PX[1],
    ]
}

/// The atlas cell of `ch` (`?` for characters it lacks): column, row.
pub fn cell_of(ch: char) -> (u32, u32) {
    let index = ATLAS_CHARS
        .chars()
        .position(|c| c == ch)
        .or_else(|| ATLAS_CHARS.chars().position(|c| c == '?'))
        .unwrap_or(0) as u32;
    (index % ATLAS_COLUMNS, index / ATLAS_COLUMNS)
}

/// Quads for `lines` on the panel whose corners are `corners` (top-left first, clockwise):
/// the first line's top-left at panel coordinates `origin` (0..1), each character `char_size`
/// (panel coordinates) wide and tall, lines `char_size[1]` apart. Spaces make no quad.
pub fn layout(
    lines: &[String],
    origin: [f64; 2],
    char_size: [f64; 2],
    corners: &[DVec3; 4],
) -> Vec<QuadVertex> {
    let [atlas_w, atlas_h] = atlas_size_px().map(f64::from);
    let on_panel =
        |u: f64, v: f64| corners[0] + (corners[1] - corners[0]) * u + (corners[3] - corners[0]) * v;
    let mut quads = Vec::new();
    for (row, line) in lines.iter().enumerate() {
        let top = origin[1] + row as f64 * char_size[1];
        for (column, ch) in line.chars().enumerate() {
            if ch == ' ' {
                continue;
            }
            let left = origin[0] + column as f64 * char_size[0];
            let (cell_x, cell_y) = cell_of(ch);
            let u0 = f64::from(cell_x * CELL_PX[0]) / atlas_w;
            let v0 = f64::from(cell_y * CELL_PX[1]) / atlas_h;
            let u1 = u0 + f64::from(CELL_PX[0]) / atlas_w;
            let v1 = v0 + f64::from(CELL_PX[1]) / atlas_h;
            let vertex = |u: f64, v: f64, tu: f64, tv: f64| QuadVertex {
                position_m: on_panel(u, v).as_vec3().to_array(),
                uv: [tu as f32, tv as f32],
            };
            let (right, bottom) = (left + char_size[0], top + char_size[1]);
            quads.extend([
                vertex(left, top, u0, v0),
                vertex(right, top, u1, v0),
                vertex(right, bottom, u1, v1),
                vertex(left, top, u0, v0),
                vertex(right, bottom, u1, v1),
                vertex(left, bottom, u0, v1),
            ]);
        }
    }
    quads
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_character_the_panel_writes_has_a_cell() {
        for ch in "x +0.123 m  roll −1.20°  pitch ±0.2  saving… 3 anchors, 4 DoF left".chars()
        {
            let (column, row) = cell_of(ch);
            let index = row * ATLAS_COLUMNS + column;
            assert_eq!(ATLAS_CHARS.chars().nth(index as usize), Some(ch), "{ch}");
        }
        assert_eq!(cell_of('€'), cell_of('?'));
    }

    #[test]
    fn glyphs_are_laid_out_left_to_right_top_to_bottom_on_the_panel() {
        let corners = [
            DVec3::new(0.0, 1.0, 0.0),
            DVec3::new(2.0, 1.0, 0.0),
            DVec3::new(2.0, 0.0, 0.0),
            DVec3::new(0.0, 0.0, 0.0),
        ];
        let quads = layout(
            &["ab".into(), "c d".into()],
            [0.1, 0.1],
            [0.05, 0.1],
            &corners,
        );
        assert_eq!(quads.len(), 4 * 6, "the space makes no quad");
        // "b" starts one character right of "a"; "c" one line below.
        assert!((quads[6].position_m[0] - quads[0].position_m[0] - 0.1).abs() < 1e-6);
        assert!((quads[0].position_m[1] - quads[12].position_m[1] - 0.1).abs() < 1e-6);
        // "d" is in the third column, after "c" and the space.
        assert!((quads[18].position_m[0] - (0.2 + 2.0 * 0.1)).abs() < 1e-6);
    }
}
