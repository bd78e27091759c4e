//! The WebGL2 renderer: the mesh with the camera image projected onto it (occlusion by an R32F
//! depth map rendered from the camera), lidar points, wireframe, the virtual camera, anchors and
//! textured quads (the image on the frustum's far plane, the XR panel). The mesh is uploaded
//! once; per view the frame is at most six draw calls.

use glam::DMat4;
use wasm_bindgen::JsValue;
use web_sys::{WebGl2RenderingContext as Gl, WebGlBuffer, WebGlTexture, WebGlVertexArrayObject};
use xrcal_shared::camera::CameraModel;
use xrcal_shared::mesh::SurfaceMesh;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::render::{
    CameraDepthUniform, ClipConvention, NormalizedWindow, OcclusionBias, PanelUniform,
    PointColorMode, PointsUniform, ProjectionUniform, ViewUniform,
};

use crate::render::geometry::{LineVertex, QuadVertex};
use crate::render::gl::{
    DepthTarget, Program, UniformBuffer, buffer_with, canvas_texture, float_attribute, gl_error,
    rgba_texture, write_buffer,
};
use crate::render::shaders;

/// Where the camera does not see: a dark blue-grey, so projected image and holes read apart.
pub const UNSEEN_COLOR: [f32; 4] = [0.23, 0.25, 0.32, 1.0];
/// Camera-depth texels with no surface.
const EMPTY_DEPTH_M: f32 = 3.0e38;
/// The depth map's camera-z range, metres.
const DEPTH_RANGE_M: [f64; 2] = [0.1, 500.0];
/// Longest side of the depth map, texels.
const DEPTH_MAP_MAX_SIDE: f64 = 2048.0;

/// What to draw in one view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewDraw {
    /// Lidar frame → GL clip space of this view.
    pub clip_from_lidar: DMat4,
    /// `x, y, width, height` in framebuffer pixels.
    pub viewport_px: [i32; 4],
    /// Project the image (else the unseen colour everywhere).
    pub projected_image: bool,
    /// Draw the points, and by which quantity.
    pub points: Option<PointColorMode>,
    /// Draw the wireframe.
    pub wireframe: bool,
    /// Draw the line overlay and the image quad.
    pub overlays: bool,
    /// Draw the UI panel quad (XR).
    pub panel: bool,
}

/// GPU copies of one job's scene.
#[derive(Debug)]
pub struct Renderer {
    gl: Gl,
    projection: Program,
    camera_depth: Program,
    points: Program,
    lines: Program,
    panel: Program,
    view_uniform: UniformBuffer,
    projection_uniform: UniformBuffer,
    camera_depth_uniform: UniformBuffer,
    points_uniform: UniformBuffer,
    panel_uniform: UniformBuffer,
    mesh_vao: WebGlVertexArrayObject,
    num_mesh_indices: i32,
    points_vao: WebGlVertexArrayObject,
    num_points: i32,
    wire_vao: WebGlVertexArrayObject,
    num_wire_indices: i32,
    lines_vao: WebGlVertexArrayObject,
    lines_buffer: WebGlBuffer,
    num_line_vertices: i32,
    image_quad_vao: WebGlVertexArrayObject,
    image_quad_buffer: WebGlBuffer,
    panel_quad_vao: WebGlVertexArrayObject,
    panel_quad_buffer: WebGlBuffer,
    overlay_points_vao: WebGlVertexArrayObject,
    overlay_points_buffer: WebGlBuffer,
    num_overlay_points: i32,
    overlay_value_max: f32,
    pixel_quad_vao: WebGlVertexArrayObject,
    image_texture: WebGlTexture,
    /// The XR panel's texture, once drawn.
    panel_texture: Option<WebGlTexture>,
    text_vao: WebGlVertexArrayObject,
    text_buffer: WebGlBuffer,
    num_text_vertices: i32,
    atlas_texture: Option<WebGlTexture>,
    depth_target: DepthTarget,
    depth_window: NormalizedWindow,
    camera: CameraModel,
    occlusion_bias: OcclusionBias,
    range_max_m: f32,
    intensity_max: f32,
    unseen_color: [f32; 4],
}

fn vao(gl: &Gl) -> Result<WebGlVertexArrayObject, JsValue> {
    let vao = gl
        .create_vertex_array()
        .ok_or_else(|| gl_error("create_vertex_array", ""))?;
    gl.bind_vertex_array(Some(&vao));
    Ok(vao)
}

fn program(gl: &Gl, name: &str) -> Result<Program, JsValue> {
    let glsl = shaders::program(name).ok_or_else(|| gl_error("no shader named", name))?;
    Program::new(gl, glsl)
}

/// The mesh's vertex arrays: the surface (indexed triangles), the points (a quad instanced per
/// vertex) and the wireframe (the triangles' edges), sharing one position buffer.
struct MeshArrays {
    mesh_vao: WebGlVertexArrayObject,
    num_mesh_indices: i32,
    points_vao: WebGlVertexArrayObject,
    num_points: i32,
    wire_vao: WebGlVertexArrayObject,
    num_wire_indices: i32,
}

/// Uploads the mesh once.
fn upload_mesh(gl: &Gl, mesh: &SurfaceMesh) -> Result<MeshArrays, JsValue> {
    let positions: &[u8] = bytemuck::cast_slice(&mesh.vertices_m);
    let intensities: &[u8] = bytemuck::cast_slice(&mesh.vertex_intensities);
    let indices: &[u8] = bytemuck::cast_slice(&mesh.triangles);

    let mesh_vao = vao(gl)?;
    let position_buffer = buffer_with(gl, Gl::ARRAY_BUFFER, positions, Gl::STATIC_DRAW)?;
    float_attribute(gl, 0, 3, 12, 0);
    buffer_with(gl, Gl::ELEMENT_ARRAY_BUFFER, indices, Gl::STATIC_DRAW)?;

    let points_vao = vao(gl)?;
    gl.bind_buffer(Gl::ARRAY_BUFFER, Some(&position_buffer));
    float_attribute(gl, 0, 3, 12, 0);
    gl.vertex_attrib_divisor(0, 1);
    buffer_with(gl, Gl::ARRAY_BUFFER, intensities, Gl::STATIC_DRAW)?;
    float_attribute(gl, 1, 1, 4, 0);
    gl.vertex_attrib_divisor(1, 1);

    let mut edges: Vec<[u32; 2]> = Vec::with_capacity(mesh.triangles.len() * 3);
    for [a, b, c] in &mesh.triangles {
        edges.extend([[*a, *b], [*b, *c], [*c, *a]]);
    }
    let wire_vao = vao(gl)?;
    gl.bind_buffer(Gl::ARRAY_BUFFER, Some(&position_buffer));
    float_attribute(gl, 0, 3, 12, 0);
    buffer_with(
        gl,
        Gl::ELEMENT_ARRAY_BUFFER,
        bytemuck::cast_slice(&edges),
        Gl::STATIC_DRAW,
    )?;
    // The colour is a constant attribute (location 1 disabled).
    gl.vertex_attrib4f(1, 0.9, 0.9, 0.9, 0.35);

    Ok(MeshArrays {
        mesh_vao,
        num_mesh_indices: (mesh.triangles.len() * 3) as i32,
        points_vao,
        num_points: mesh.vertices_m.len() as i32,
        wire_vao,
        num_wire_indices: (edges.len() * 2) as i32,
    })
}

/// The vertex arrays of what is drawn besides the mesh: the line overlay, the image, panel and
/// text quads and the classic overlay's points (their buffers rewritten as the scene changes),
/// and the classic overlay's image in pixels (written once).
struct OverlayArrays {
    lines_vao: WebGlVertexArrayObject,
    lines_buffer: WebGlBuffer,
    image_quad_vao: WebGlVertexArrayObject,
    image_quad_buffer: WebGlBuffer,
    panel_quad_vao: WebGlVertexArrayObject,
    panel_quad_buffer: WebGlBuffer,
    text_vao: WebGlVertexArrayObject,
    text_buffer: WebGlBuffer,
    overlay_points_vao: WebGlVertexArrayObject,
    overlay_points_buffer: WebGlBuffer,
    pixel_quad_vao: WebGlVertexArrayObject,
}

/// Creates the overlays' vertex arrays (empty, except the pixel quad of `camera`'s image).
fn create_overlays(gl: &Gl, camera: &CameraModel) -> Result<OverlayArrays, JsValue> {
    let line_stride = size_of::<LineVertex>() as i32;
    let lines_vao = vao(gl)?;
    let lines_buffer = buffer_with(gl, Gl::ARRAY_BUFFER, &[], Gl::DYNAMIC_DRAW)?;
    float_attribute(gl, 0, 3, line_stride, 0);
    float_attribute(gl, 1, 4, line_stride, 12);

    let quad_stride = size_of::<QuadVertex>() as i32;
    let image_quad_vao = vao(gl)?;
    let image_quad_buffer = buffer_with(gl, Gl::ARRAY_BUFFER, &[], Gl::DYNAMIC_DRAW)?;
    float_attribute(gl, 0, 3, quad_stride, 0);
    float_attribute(gl, 1, 2, quad_stride, 12);
    let panel_quad_vao = vao(gl)?;
    let panel_quad_buffer = buffer_with(gl, Gl::ARRAY_BUFFER, &[], Gl::DYNAMIC_DRAW)?;
    float_attribute(gl, 0, 3, quad_stride, 0);
    float_attribute(gl, 1, 2, quad_stride, 12);
    let text_vao = vao(gl)?;
    let text_buffer = buffer_with(gl, Gl::ARRAY_BUFFER, &[], Gl::DYNAMIC_DRAW)?;
    float_attribute(gl, 0, 3, quad_stride, 0);
    float_attribute(gl, 1, 2, quad_stride, 12);
    // The classic overlay: points as [u, v, 0, value] per instance, the image in pixels.
    let overlay_points_vao = vao(gl)?;
    let overlay_points_buffer = buffer_with(gl, Gl::ARRAY_BUFFER, &[], Gl::DYNAMIC_DRAW)?;
    float_attribute(gl, 0, 3, 16, 0);
    gl.vertex_attrib_divisor(0, 1);
    float_attribute(gl, 1, 1, 16, 12);
    gl.vertex_attrib_divisor(1, 1);
    let pixel_quad_vao = vao(gl)?;
    buffer_with(
        gl,
        Gl::ARRAY_BUFFER,
        bytemuck::cast_slice(&crate::render::geometry::pixel_quad(camera)),
        Gl::STATIC_DRAW,
    )?;
    float_attribute(gl, 0, 3, quad_stride, 0);
    float_attribute(gl, 1, 2, quad_stride, 12);
    gl.bind_vertex_array(None);

    Ok(OverlayArrays {
        lines_vao,
        lines_buffer,
        image_quad_vao,
        image_quad_buffer,
        panel_quad_vao,
        panel_quad_buffer,
        text_vao,
        text_buffer,
        overlay_points_vao,
        overlay_points_buffer,
        pixel_quad_vao,
    })
}

/// The occlusion depth map's target, covering `camera`'s image (with a margin) at most
/// [`DEPTH_MAP_MAX_SIDE`] texels on its longer side, and the window it covers.
fn depth_map(gl: &Gl, camera: &CameraModel) -> Result<(DepthTarget, NormalizedWindow), JsValue> {
    let depth_window = NormalizedWindow::covering_image(camera, 0.02);
    let extent = depth_window.max - depth_window.min;
    let texels_per_unit = DEPTH_MAP_MAX_SIDE / extent.x.max(extent.y);
    let depth_target = DepthTarget::new(
        gl,
        (extent.x * texels_per_unit).round().max(1.0) as u32,
        (extent.y * texels_per_unit).round().max(1.0) as u32,
    )?;
    Ok((depth_target, depth_window))
}

/// The colour ramps' tops: the mesh's farthest range (at least 1 m, at most 80 m) and its
/// largest intensity.
fn ramp_tops(mesh: &SurfaceMesh) -> (f32, f32) {
    let range_max_m = mesh
        .vertices_m
        .iter()
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .fold(1.0_f32, f32::max)
        .min(80.0);
    let intensity_max = mesh
        .vertex_intensities
        .iter()
        .copied()
        .fold(1e-3_f32, f32::max);
    (range_max_m, intensity_max)
}

impl Renderer {
    /// Compiles the shaders and uploads the mesh and the camera image (RGBA rows, top first).
    pub fn new(
        gl: Gl,
        mesh: &SurfaceMesh,
        camera: &CameraModel,
        image_rgba: &[u8],
    ) -> Result<Self, JsValue> {
        let projection = program(&gl, "projection")?;
        let camera_depth = program(&gl, "camera_depth")?;
        let points = program(&gl, "points")?;
        let lines = program(&gl, "lines")?;
        let panel = program(&gl, "panel")?;

        let MeshArrays {
            mesh_vao,
            num_mesh_indices,
            points_vao,
            num_points,
            wire_vao,
            num_wire_indices,
        } = upload_mesh(&gl, mesh)?;
        let OverlayArrays {
            lines_vao,
            lines_buffer,
            image_quad_vao,
            image_quad_buffer,
            panel_quad_vao,
            panel_quad_buffer,
            text_vao,
            text_buffer,
            overlay_points_vao,
            overlay_points_buffer,
            pixel_quad_vao,
        } = create_overlays(&gl, camera)?;

        let image_texture = rgba_texture(&gl, camera.width, camera.height, image_rgba)?;
        let (depth_target, depth_window) = depth_map(&gl, camera)?;
        let (range_max_m, intensity_max) = ramp_tops(mesh);

        Ok(Self {
            view_uniform: UniformBuffer::new(&gl, 0, 0)?,
            projection_uniform: UniformBuffer::new(&gl, 1, 0)?,
            camera_depth_uniform: UniformBuffer::new(&gl, 0, 0)?,
            points_uniform: UniformBuffer::new(&gl, 1, 0)?,
            panel_uniform: UniformBuffer::new(&gl, 1, 0)?,
            projection,
            camera_depth,
            points,
            lines,
            panel,
            mesh_vao,
            num_mesh_indices,
            points_vao,
            num_points,
            wire_vao,
            num_wire_indices,
            lines_vao,
            lines_buffer,
            num_line_vertices: 0,
            image_quad_vao,
            image_quad_buffer,
            panel_quad_vao,
            panel_quad_buffer,
            overlay_points_vao,
            overlay_points_buffer,
            num_overlay_points: 0,
            overlay_value_max: 1.0,
            pixel_quad_vao,
            image_texture,
            panel_texture: None,
            text_vao,
            text_buffer,
            num_text_vertices: 0,
            atlas_texture: None,
            depth_target,
            depth_window,
            camera: *camera,
            occlusion_bias: OcclusionBias::default(),
            range_max_m,
            intensity_max,
            unseen_color: UNSEEN_COLOR,
            gl,
        })
    }

    /// The WebGL context.
    pub fn gl(&self) -> &Gl {
        &self.gl
    }

    /// The colour of surface the camera does not see (applies from the next [`Self::set_pose`]).
    pub fn set_unseen_color(&mut self, color: [f32; 4]) {
        self.unseen_color = color;
    }

    /// Sets the pose the image is projected with: re-renders the depth map from the camera.
    pub fn set_pose(&mut self, camera_from_lidar: &RigidTransform) {
        let gl = &self.gl;
        self.projection_uniform.write(
            gl,
            &ProjectionUniform::new(
                &self.camera,
                camera_from_lidar,
                &self.depth_window,
                self.occlusion_bias,
                self.unseen_color,
            ),
        );
        self.camera_depth_uniform.write(
            gl,
            &CameraDepthUniform::new(
                camera_from_lidar,
                &self.depth_window,
                DEPTH_RANGE_M[0],
                DEPTH_RANGE_M[1],
                ClipConvention::GlTexture,
            ),
        );
        gl.bind_framebuffer(Gl::FRAMEBUFFER, Some(&self.depth_target.framebuffer));
        gl.viewport(
            0,
            0,
            self.depth_target.width as i32,
            self.depth_target.height as i32,
        );
        gl.disable(Gl::BLEND);
        gl.enable(Gl::DEPTH_TEST);
        gl.depth_func(Gl::LESS);
        gl.depth_mask(true);
        gl.clear_bufferfv_with_f32_array(Gl::COLOR, 0, &[EMPTY_DEPTH_M, 0.0, 0.0, 0.0]);
        gl.clear_bufferfi(Gl::DEPTH_STENCIL, 0, 1.0, 0);
        self.camera_depth.use_program(gl);
        self.camera_depth_uniform.bind(gl);
        gl.bind_vertex_array(Some(&self.mesh_vao));
        gl.draw_elements_with_i32(Gl::TRIANGLES, self.num_mesh_indices, Gl::UNSIGNED_INT, 0);
        gl.bind_vertex_array(None);
        gl.bind_framebuffer(Gl::FRAMEBUFFER, None);
    }

    /// Replaces the line overlay (frustum, lidar model, anchors, the XR controller's ray).
    pub fn set_lines(&mut self, lines: &[LineVertex]) {
        write_buffer(
            &self.gl,
            Gl::ARRAY_BUFFER,
            &self.lines_buffer,
            bytemuck::cast_slice(lines),
        );
        self.num_line_vertices = lines.len() as i32;
    }

    /// Replaces the image quad on the frustum's far plane.
    pub fn set_image_quad(&mut self, image_quad: &[QuadVertex; 6]) {
        write_buffer(
            &self.gl,
            Gl::ARRAY_BUFFER,
            &self.image_quad_buffer,
            bytemuck::cast_slice(image_quad),
        );
    }

    /// Replaces the XR panel's texture with what `canvas` shows and moves its quad (lidar frame).
    pub fn set_panel(
        &mut self,
        canvas: &web_sys::HtmlCanvasElement,
        quad: &[QuadVertex; 6],
    ) -> Result<(), JsValue> {
        let texture = canvas_texture(&self.gl, self.panel_texture.as_ref(), canvas)?;
        self.panel_texture = Some(texture);
        self.move_panel(quad);
        Ok(())
    }

    /// Replaces the classic overlay's points (`[u, v, 0, value]`, see
    /// [`crate::render::geometry::overlay_points`]); the colour ramp spans `0..value_max`.
    pub fn set_overlay_points(&mut self, points: &[[f32; 4]], value_max: f32) {
        write_buffer(
            &self.gl,
            Gl::ARRAY_BUFFER,
            &self.overlay_points_buffer,
            bytemuck::cast_slice(points),
        );
        self.num_overlay_points = points.len() as i32;
        self.overlay_value_max = value_max.max(1e-3);
    }

    /// The ramp's top for the overlay's values: the largest range (m) or intensity.
    pub fn overlay_value_max(&self, by_intensity: bool) -> f32 {
        if by_intensity {
            self.intensity_max
        } else {
            self.range_max_m
        }
    }

    /// Draws the classic overlay (the image and the points projected into it) through
    /// `clip_from_pixel`; `on_top` disables the depth test (a flat panel in front of the view).
    pub fn draw_overlay(&self, clip_from_pixel: DMat4, viewport_px: [i32; 4], on_top: bool) {
        let gl = &self.gl;
        let [x, y, width, height] = viewport_px;
        gl.viewport(x, y, width, height);
        if on_top {
            gl.disable(Gl::DEPTH_TEST);
        } else {
            gl.enable(Gl::DEPTH_TEST);
        }
        gl.enable(Gl::BLEND);
        gl.blend_func(Gl::SRC_ALPHA, Gl::ONE_MINUS_SRC_ALPHA);
        self.view_uniform
            .write(gl, &ViewUniform::new(clip_from_pixel));
        self.panel.use_program(gl);
        self.view_uniform.bind(gl);
        self.panel_uniform
            .write(gl, &PanelUniform { tint: [1.0; 4] });
        self.panel.bind_texture(gl, 1, 1, &self.image_texture);
        gl.bind_vertex_array(Some(&self.pixel_quad_vao));
        gl.draw_arrays(Gl::TRIANGLES, 0, 6);
        if self.num_overlay_points > 0 {
            // The points sit on the image's plane: drawn after it, they must pass LEQUAL.
            gl.depth_func(Gl::ALWAYS);
            self.points.use_program(gl);
            self.view_uniform.bind(gl);
            self.points_uniform.write(
                gl,
                &PointsUniform {
                    viewport_size_px: [width as f32, height as f32],
                    point_size_px: 2.0,
                    color_mode: PointColorMode::Intensity as u32,
                    ramp_min: 0.0,
                    ramp_max: self.overlay_value_max,
                    opacity: 0.9,
                    _padding: 0.0,
                },
            );
            gl.bind_vertex_array(Some(&self.overlay_points_vao));
            gl.draw_arrays_instanced(Gl::TRIANGLES, 0, 6, self.num_overlay_points);
            gl.depth_func(Gl::LEQUAL);
        }
        gl.bind_vertex_array(None);
        gl.enable(Gl::DEPTH_TEST);
    }

    /// The glyph atlas of the panel's text (drawn once, see [`crate::render::text`]).
    pub fn set_atlas(&mut self, canvas: &web_sys::HtmlCanvasElement) -> Result<(), JsValue> {
        let texture = canvas_texture(&self.gl, None, canvas)?;
        self.atlas_texture = Some(texture);
        Ok(())
    }

    /// Replaces the panel's text quads (lidar frame, atlas coordinates).
    pub fn set_text(&mut self, quads: &[QuadVertex]) {
        write_buffer(
            &self.gl,
            Gl::ARRAY_BUFFER,
            &self.text_buffer,
            bytemuck::cast_slice(quads),
        );
        self.num_text_vertices = quads.len() as i32;
    }

    /// Moves the XR panel's quad (the world moved) without redrawing its texture.
    pub fn move_panel(&self, quad: &[QuadVertex; 6]) {
        write_buffer(
            &self.gl,
            Gl::ARRAY_BUFFER,
            &self.panel_quad_buffer,
            bytemuck::cast_slice(quad),
        );
    }

    /// Draws one view into the bound framebuffer (the caller clears it).
    pub fn draw(&self, view: &ViewDraw) {
        let gl = &self.gl;
        let [x, y, width, height] = view.viewport_px;
        gl.viewport(x, y, width, height);
        gl.enable(Gl::DEPTH_TEST);
        gl.depth_func(Gl::LEQUAL);
        gl.depth_mask(true);
        gl.disable(Gl::CULL_FACE);
        gl.disable(Gl::BLEND);
        self.view_uniform
            .write(gl, &ViewUniform::new(view.clip_from_lidar));

        // 1. The surface, with the image projected (or untextured).
        self.projection.use_program(gl);
        self.view_uniform.bind(gl);
        self.projection_uniform.bind(gl);
        self.projection.bind_texture(gl, 1, 1, &self.image_texture);
        self.projection
            .bind_texture(gl, 1, 3, &self.depth_target.texture);
        gl.bind_vertex_array(Some(&self.mesh_vao));
        if view.projected_image {
            gl.draw_elements_with_i32(Gl::TRIANGLES, self.num_mesh_indices, Gl::UNSIGNED_INT, 0);
        } else {
            // The mesh without the image: the lines program with a constant grey.
            self.lines.use_program(gl);
            self.view_uniform.bind(gl);
            gl.disable_vertex_attrib_array(1);
            gl.vertex_attrib4f(1, 0.55, 0.57, 0.62, 1.0);
            gl.draw_elements_with_i32(Gl::TRIANGLES, self.num_mesh_indices, Gl::UNSIGNED_INT, 0);
        }

        gl.enable(Gl::BLEND);
        gl.blend_func(Gl::SRC_ALPHA, Gl::ONE_MINUS_SRC_ALPHA);

        // 2. Points.
        if let Some(mode) = view.points {
            self.points.use_program(gl);
            self.view_uniform.bind(gl);
            let (ramp_min, ramp_max) = match mode {
                PointColorMode::Range => (0.0, self.range_max_m),
                PointColorMode::Intensity => (0.0, self.intensity_max),
            };
            self.points_uniform.write(
                gl,
                &PointsUniform {
                    viewport_size_px: [width as f32, height as f32],
                    point_size_px: 3.0,
                    color_mode: mode as u32,
                    ramp_min,
                    ramp_max,
                    opacity: 1.0,
                    _padding: 0.0,
                },
            );
            gl.bind_vertex_array(Some(&self.points_vao));
            gl.draw_arrays_instanced(Gl::TRIANGLES, 0, 6, self.num_points);
        }

        // 3. Wireframe.
        if view.wireframe {
            self.lines.use_program(gl);
            self.view_uniform.bind(gl);
            gl.bind_vertex_array(Some(&self.wire_vao));
            gl.vertex_attrib4f(1, 0.9, 0.9, 0.9, 0.35);
            gl.draw_elements_with_i32(Gl::LINES, self.num_wire_indices, Gl::UNSIGNED_INT, 0);
        }

        // 4. Frustum, lidar model, anchors.
        if view.overlays && self.num_line_vertices > 0 {
            self.lines.use_program(gl);
            self.view_uniform.bind(gl);
            gl.bind_vertex_array(Some(&self.lines_vao));
            gl.draw_arrays(Gl::LINES, 0, self.num_line_vertices);
        }

        // 5. The image on the frustum's far plane, 6. the panel.
        self.panel.use_program(gl);
        self.view_uniform.bind(gl);
        if view.overlays {
            self.panel_uniform.write(
                gl,
                &PanelUniform {
                    tint: [1.0, 1.0, 1.0, 0.85],
                },
            );
            self.panel.bind_texture(gl, 1, 1, &self.image_texture);
            gl.bind_vertex_array(Some(&self.image_quad_vao));
            gl.draw_arrays(Gl::TRIANGLES, 0, 6);
        }
        if let (true, Some(panel_texture)) = (view.panel, &self.panel_texture) {
            self.panel_uniform
                .write(gl, &PanelUniform { tint: [1.0; 4] });
            self.panel.bind_texture(gl, 1, 1, panel_texture);
            gl.bind_vertex_array(Some(&self.panel_quad_vao));
            gl.draw_arrays(Gl::TRIANGLES, 0, 6);
            if let (Some(atlas), true) = (&self.atlas_texture, self.num_text_vertices > 0) {
                self.panel.bind_texture(gl, 1, 1, atlas);
                gl.bind_vertex_array(Some(&self.text_vao));
                gl.draw_arrays(Gl::TRIANGLES, 0, self.num_text_vertices);
            }
        }
        gl.bind_vertex_array(None);
    }
}
