// A textured quad: the camera image on the frustum's far plane, the flat overlay panel, the UI
// panel. Corners and texture coordinates come from the vertex buffer (a triangle strip or list),
// positions in the lidar frame like every other layer.

struct View {
    clip_from_lidar: mat4x4<f32>,
}

struct Panel {
    // Multiplies the texture colour (alpha included): dims the image or fades the panel.
    tint: vec4<f32>,
}

@group(0) @binding(0) var<uniform> view: View;
@group(1) @binding(0) var<uniform> panel: Panel;
@group(1) @binding(1) var panel_texture: texture_2d<f32>;
@group(1) @binding(2) var panel_sampler: sampler;

struct VertexInput {
    @location(0) position_in_lidar_m: vec3<f32>,
    // (0, 0) is the texture's top-left corner.
    @location(1) uv: vec2<f32>,
}

struct VertexOutput {
    @builtin(position) clip_position: vec4<f32>,
    @location(0) uv: vec2<f32>,
}

@vertex
fn vs_main(input: VertexInput) -> VertexOutput {
    var output: VertexOutput;
    output.clip_position = view.clip_from_lidar * vec4<f32>(input.position_in_lidar_m, 1.0);
    output.uv = input.uv;
    return output;
}

@fragment
fn fs_main(input: VertexOutput) -> @location(0) vec4<f32> {
    return textureSample(panel_texture, panel_sampler, input.uv) * panel.tint;
}
