// Coloured line segments: the mesh wireframe, the virtual camera's frustum, anchors' sight rays.
// A line list with a colour per vertex; positions in the lidar frame like every other layer.

struct View {
    clip_from_lidar: mat4x4<f32>,
}

@group(0) @binding(0) var<uniform> view: View;

struct VertexInput {
    @location(0) position_in_lidar_m: vec3<f32>,
    @location(1) color: vec4<f32>,
}

struct VertexOutput {
    @builtin(position) clip_position: vec4<f32>,
    @location(0) color: vec4<f32>,
}

@vertex
fn vs_main(input: VertexInput) -> VertexOutput {
    var output: VertexOutput;
    output.clip_position = view.clip_from_lidar * vec4<f32>(input.position_in_lidar_m, 1.0);
    output.color = input.color;
    return output;
}

@fragment
fn fs_main(input: VertexOutput) -> @location(0) vec4<f32> {
    return input.color;
}
