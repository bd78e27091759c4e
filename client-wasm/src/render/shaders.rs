//! The WGSL shaders of `shared/shaders/` as GLSL ES 3.00 for WebGL2, translated by naga in
//! `build.rs` (the WGSL stays the one source; wgpu runs it natively on the server).
//!
//! Binding in WebGL2, by the names given here (ES 3.00 has no `layout(binding)`):
//! - each uniform block is named per stage (`View_block_0Vertex`, `View_block_0Fragment`): bind
//!   both to one binding point with `uniformBlockBinding` (e.g. `group * 4 + binding`);
//! - each texture (a sampler uniform combining a WGSL texture and its sampler) gets a texture unit
//!   with `uniform1i`; its WGSL sampler's filtering and wrapping become the texture's (or a
//!   `WebGLSampler`'s) parameters.
//!
//! The sources are written without naga's coordinate-space adjustment: every shader takes its
//! clip-space matrices from uniforms, built by the caller for GL's convention (WebXR's
//! `XRView.projectionMatrix` as it is).

/// A uniform block of one stage, and the WGSL resource it came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GlslUniformBlock {
    /// The block's name in this stage's GLSL (for `getUniformBlockIndex`).
    pub name: &'static str,
    /// WGSL `@group`.
    pub group: u32,
    /// WGSL `@binding`.
    pub binding: u32,
}

/// A sampler uniform of one stage: a WGSL texture, combined with the sampler it is sampled with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GlslTexture {
    /// The sampler uniform's name in this stage's GLSL (for `getUniformLocation`).
    pub name: &'static str,
    /// WGSL `@group` of the texture.
    pub group: u32,
    /// WGSL `@binding` of the texture.
    pub binding: u32,
    /// WGSL `(@group, @binding)` of the sampler; `None` for a texture only read with
    /// `textureLoad` (`texelFetch`), which needs `NEAREST` filtering and no mipmaps.
    pub sampler: Option<(u32, u32)>,
}

/// One entry point in GLSL, with what must be bound for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GlslStage {
    /// The GLSL ES 3.00 source (starts with `#version 300 es`).
    pub source: &'static str,
    /// The uniform blocks this stage uses, by WGSL binding.
    pub uniform_blocks: &'static [GlslUniformBlock],
    /// The sampler uniforms this stage uses, by WGSL binding.
    pub textures: &'static [GlslTexture],
}

/// One WGSL file: its `vs_main` and `fs_main` in GLSL.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GlslProgram {
    /// The WGSL file's stem (`projection` for `shared/shaders/projection.wgsl`).
    pub name: &'static str,
    /// `vs_main`.
    pub vertex: GlslStage,
    /// `fs_main`.
    pub fragment: GlslStage,
}

include!(concat!(env!("OUT_DIR"), "/glsl_shaders.rs"));

/// The program made from `shared/shaders/<name>.wgsl`, if there is one.
pub fn program(name: &str) -> Option<&'static GlslProgram> {
    ALL_PROGRAMS.iter().find(|program| program.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_stage_is_glsl_es_300() {
        assert!(!ALL_PROGRAMS.is_empty());
        for program in ALL_PROGRAMS {
            for (stage, code) in [("vs_main", program.vertex), ("fs_main", program.fragment)] {
                assert!(
                    code.source.starts_with("#version 300 es\n"),
                    "{}.{stage} does not start with `#version 300 es`:\n{}",
                    program.name,
                    code.source
                );
                assert!(
                    code.source.contains("void main()"),
                    "{}.{stage}",
                    program.name
                );
            }
        }
    }

    #[test]
    fn every_shader_file_has_a_program() {
        let expected = ["camera_depth", "lines", "panel", "points", "projection"];
        for name in expected {
            assert!(program(name).is_some(), "no GLSL program for {name}.wgsl");
        }
    }

    #[test]
    fn projection_exposes_its_bindings() {
        let projection = program("projection").expect("projection program");
        let vertex_blocks: Vec<_> = projection
            .vertex
            .uniform_blocks
            .iter()
            .map(|b| (b.group, b.binding))
            .collect();
        assert_eq!(vertex_blocks, [(0, 0)], "the vertex stage reads only View");
        let fragment_blocks: Vec<_> = projection
            .fragment
            .uniform_blocks
            .iter()
            .map(|b| (b.group, b.binding))
            .collect();
        assert_eq!(
            fragment_blocks,
            [(1, 0)],
            "the fragment stage reads only Projection"
        );
        for block in projection
            .vertex
            .uniform_blocks
            .iter()
            .chain(projection.fragment.uniform_blocks)
        {
            assert!(
                projection.vertex.source.contains(block.name)
                    || projection.fragment.source.contains(block.name)
            );
        }
        let textures: Vec<_> = projection
            .fragment
            .textures
            .iter()
            .map(|t| (t.group, t.binding, t.sampler))
            .collect();
        assert_eq!(textures, [(1, 1, Some((1, 2))), (1, 3, None)]);
        for texture in projection.fragment.textures {
            assert!(
                projection.fragment.source.contains(texture.name),
                "{}",
                texture.name
            );
        }
    }
}
