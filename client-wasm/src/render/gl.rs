//! Thin WebGL2 helpers: programs from the naga-translated shaders (binding uniform blocks and
//! texture units by the names `build.rs` recorded), uniform buffers, vertex buffers, textures
//! and the R32F occlusion depth target.

use wasm_bindgen::JsValue;
use web_sys::{
    WebGl2RenderingContext as Gl, WebGlBuffer, WebGlFramebuffer, WebGlProgram, WebGlRenderbuffer,
    WebGlShader, WebGlTexture,
};

use crate::render::shaders::{GlslProgram, GlslStage};

/// A failure in WebGL set-up, with what the browser said.
pub fn gl_error(what: &str, detail: impl std::fmt::Display) -> JsValue {
    JsValue::from_str(&format!("{what}: {detail}"))
}

/// The uniform-buffer binding point of WGSL `(@group, @binding)`: one scheme for every program,
/// so a buffer bound for one draw is where the next program expects it.
pub fn binding_point(group: u32, binding: u32) -> u32 {
    group * 4 + binding
}

/// A linked program and the texture unit of each of its textures.
#[derive(Debug)]
pub struct Program {
    /// The WebGL program.
    pub program: WebGlProgram,
    /// `(group, binding, unit)` for every texture.
    texture_units: Vec<(u32, u32, u32)>,
}

fn compile(gl: &Gl, kind: u32, stage: &GlslStage, name: &str) -> Result<WebGlShader, JsValue> {
    let shader = gl
        .create_shader(kind)
        .ok_or_else(|| gl_error("create_shader", name))?;
    gl.shader_source(&shader, stage.source);
    gl.compile_shader(&shader);
    if gl
        .get_shader_parameter(&shader, Gl::COMPILE_STATUS)
        .as_bool()
        != Some(true)
    {
        let log = gl.get_shader_info_log(&shader).unwrap_or_default();
        return Err(gl_error(&format!("compiling {name}"), log));
    }
    Ok(shader)
}

impl Program {
    /// Compiles and links `glsl`, binds its uniform blocks to [`binding_point`]s and gives its
    /// textures units 0, 1, … in binding order.
    pub fn new(gl: &Gl, glsl: &GlslProgram) -> Result<Self, JsValue> {
        let vertex = compile(gl, Gl::VERTEX_SHADER, &glsl.vertex, glsl.name)?;
        let fragment = compile(gl, Gl::FRAGMENT_SHADER, &glsl.fragment, glsl.name)?;
        let program = gl
            .create_program()
            .ok_or_else(|| gl_error("create_program", glsl.name))?;
        gl.attach_shader(&program, &vertex);
        gl.attach_shader(&program, &fragment);
        gl.link_program(&program);
        if gl
            .get_program_parameter(&program, Gl::LINK_STATUS)
            .as_bool()
            != Some(true)
        {
            let log = gl.get_program_info_log(&program).unwrap_or_default();
            return Err(gl_error(&format!("linking {}", glsl.name), log));
        }
        gl.delete_shader(Some(&vertex));
        gl.delete_shader(Some(&fragment));
        for stage in [&glsl.vertex, &glsl.fragment] {
            for block in stage.uniform_blocks {
                let index = gl.get_uniform_block_index(&program, block.name);
                if index != Gl::INVALID_INDEX {
                    gl.uniform_block_binding(
                        &program,
                        index,
                        binding_point(block.group, block.binding),
                    );
                }
            }
        }
        gl.use_program(Some(&program));
        let mut texture_units = Vec::new();
        for stage in [&glsl.vertex, &glsl.fragment] {
            for texture in stage.textures {
                let unit = texture_units.len() as u32;
                if let Some(location) = gl.get_uniform_location(&program, texture.name) {
                    gl.uniform1i(Some(&location), unit as i32);
                    texture_units.push((texture.group, texture.binding, unit));
                }
            }
        }
        Ok(Self {
            program,
            texture_units,
        })
    }

    /// Makes this the current program.
    pub fn use_program(&self, gl: &Gl) {
        gl.use_program(Some(&self.program));
    }

    /// Binds `texture` to the unit of WGSL texture `(group, binding)`.
    pub fn bind_texture(&self, gl: &Gl, group: u32, binding: u32, texture: &WebGlTexture) {
        if let Some(&(_, _, unit)) = self
            .texture_units
            .iter()
            .find(|(g, b, _)| *g == group && *b == binding)
        {
            gl.active_texture(Gl::TEXTURE0 + unit);
            gl.bind_texture(Gl::TEXTURE_2D, Some(texture));
        }
    }
}

/// A uniform buffer at a fixed binding point.
#[derive(Debug)]
pub struct UniformBuffer {
    buffer: WebGlBuffer,
    point: u32,
}

impl UniformBuffer {
    /// A buffer for WGSL `(@group, @binding)`.
    pub fn new(gl: &Gl, group: u32, binding: u32) -> Result<Self, JsValue> {
        Ok(Self {
            buffer: gl
                .create_buffer()
                .ok_or_else(|| gl_error("create_buffer", "uniform"))?,
            point: binding_point(group, binding),
        })
    }

    /// Uploads `value` and binds the buffer to its point.
    pub fn write<T: bytemuck::Pod>(&self, gl: &Gl, value: &T) {
        write_buffer(
            gl,
            Gl::UNIFORM_BUFFER,
            &self.buffer,
            bytemuck::bytes_of(value),
        );
        self.bind(gl);
    }

    /// Binds the buffer to its point (before a draw that reads it).
    pub fn bind(&self, gl: &Gl) {
        gl.bind_buffer_base(Gl::UNIFORM_BUFFER, self.point, Some(&self.buffer));
    }
}

/// A new buffer holding `bytes`.
pub fn buffer_with(gl: &Gl, target: u32, bytes: &[u8], usage: u32) -> Result<WebGlBuffer, JsValue> {
    let buffer = gl
        .create_buffer()
        .ok_or_else(|| gl_error("create_buffer", "vertex data"))?;
    gl.bind_buffer(target, Some(&buffer));
    gl.buffer_data_with_u8_array(target, bytes, usage);
    Ok(buffer)
}

/// Replaces the contents of a buffer that changes often (`DYNAMIC_DRAW`).
pub fn write_buffer(gl: &Gl, target: u32, buffer: &WebGlBuffer, bytes: &[u8]) {
    gl.bind_buffer(target, Some(buffer));
    gl.buffer_data_with_u8_array(target, bytes, Gl::DYNAMIC_DRAW);
}

/// Uploads what a 2D canvas shows into `texture` (made, linear and clamped, when `None`), straight
/// from the canvas, with no copy through wasm.
pub fn canvas_texture(
    gl: &Gl,
    texture: Option<&WebGlTexture>,
    canvas: &web_sys::HtmlCanvasElement,
) -> Result<WebGlTexture, JsValue> {
    let texture = match texture {
        Some(texture) => texture.clone(),
        None => new_texture(gl, Gl::LINEAR)?,
    };
    gl.bind_texture(Gl::TEXTURE_2D, Some(&texture));
    gl.tex_image_2d_with_u32_and_u32_and_html_canvas_element(
        Gl::TEXTURE_2D,
        0,
        Gl::RGBA8 as i32,
        Gl::RGBA,
        Gl::UNSIGNED_BYTE,
        canvas,
    )?;
    Ok(texture)
}

/// Float vertex attribute `location` of `components` floats from the bound `ARRAY_BUFFER`.
pub fn float_attribute(
    gl: &Gl,
    location: u32,
    components: i32,
    stride_bytes: i32,
    offset_bytes: i32,
) {
    gl.enable_vertex_attrib_array(location);
    gl.vertex_attrib_pointer_with_i32(
        location,
        components,
        Gl::FLOAT,
        false,
        stride_bytes,
        offset_bytes,
    );
}

/// A texture with linear filtering and clamped edges, RGBA8, from tightly packed rows
/// (row 0 is the image's top, and it is texture row 0).
pub fn rgba_texture(
    gl: &Gl,
    width: u32,
    height: u32,
    rgba: &[u8],
) -> Result<WebGlTexture, JsValue> {
    let texture = new_texture(gl, Gl::LINEAR)?;
    gl.pixel_storei(Gl::UNPACK_ALIGNMENT, 1);
    gl.tex_image_2d_with_i32_and_i32_and_i32_and_format_and_type_and_opt_u8_array(
        Gl::TEXTURE_2D,
        0,
        Gl::RGBA8 as i32,
        width as i32,
        height as i32,
        0,
        Gl::RGBA,
        Gl::UNSIGNED_BYTE,
        Some(rgba),
    )?;
    Ok(texture)
}

/// A texture object, bound, with the given min/mag filter and clamped edges.
pub fn new_texture(gl: &Gl, filter: u32) -> Result<WebGlTexture, JsValue> {
    let texture = gl
        .create_texture()
        .ok_or_else(|| gl_error("create_texture", ""))?;
    gl.bind_texture(Gl::TEXTURE_2D, Some(&texture));
    for (parameter, value) in [
        (Gl::TEXTURE_MIN_FILTER, filter),
        (Gl::TEXTURE_MAG_FILTER, filter),
        (Gl::TEXTURE_WRAP_S, Gl::CLAMP_TO_EDGE),
        (Gl::TEXTURE_WRAP_T, Gl::CLAMP_TO_EDGE),
    ] {
        gl.tex_parameteri(Gl::TEXTURE_2D, parameter, value as i32);
    }
    Ok(texture)
}

/// The occlusion depth map's target: R32F colour (camera z, metres) plus a depth buffer so the
/// nearest surface wins.
#[derive(Debug)]
pub struct DepthTarget {
    /// The R32F texture the projection shader reads with `texelFetch`.
    pub texture: WebGlTexture,
    /// Its framebuffer.
    pub framebuffer: WebGlFramebuffer,
    _depth: WebGlRenderbuffer,
    /// Texels.
    pub width: u32,
    /// Texels.
    pub height: u32,
}

impl DepthTarget {
    /// Needs `EXT_color_buffer_float` (every WebXR browser has it).
    pub fn new(gl: &Gl, width: u32, height: u32) -> Result<Self, JsValue> {
        if gl.get_extension("EXT_color_buffer_float")?.is_none() {
            return Err(gl_error(
                "occlusion needs EXT_color_buffer_float",
                "this browser's WebGL2 cannot render to float textures",
            ));
        }
        let texture = new_texture(gl, Gl::NEAREST)?;
        gl.tex_storage_2d(Gl::TEXTURE_2D, 1, Gl::R32F, width as i32, height as i32);
        let depth = gl
            .create_renderbuffer()
            .ok_or_else(|| gl_error("create_renderbuffer", ""))?;
        gl.bind_renderbuffer(Gl::RENDERBUFFER, Some(&depth));
        gl.renderbuffer_storage(
            Gl::RENDERBUFFER,
            Gl::DEPTH_COMPONENT24,
            width as i32,
            height as i32,
        );
        let framebuffer = gl
            .create_framebuffer()
            .ok_or_else(|| gl_error("create_framebuffer", ""))?;
        gl.bind_framebuffer(Gl::FRAMEBUFFER, Some(&framebuffer));
        gl.framebuffer_texture_2d(
            Gl::FRAMEBUFFER,
            Gl::COLOR_ATTACHMENT0,
            Gl::TEXTURE_2D,
            Some(&texture),
            0,
        );
        gl.framebuffer_renderbuffer(
            Gl::FRAMEBUFFER,
            Gl::DEPTH_ATTACHMENT,
            Gl::RENDERBUFFER,
            Some(&depth),
        );
        let status = gl.check_framebuffer_status(Gl::FRAMEBUFFER);
        gl.bind_framebuffer(Gl::FRAMEBUFFER, None);
        if status != Gl::FRAMEBUFFER_COMPLETE {
            return Err(gl_error("the R32F depth target is incomplete", status));
        }
        Ok(Self {
            texture,
            framebuffer,
            _depth: depth,
            width,
            height,
        })
    }
}
