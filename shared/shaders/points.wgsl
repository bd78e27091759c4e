// Lidar points as screen-aligned squares of a fixed size in pixels, coloured by range or by
// intensity.
//
// One instance per point (per-instance vertex attributes), six vertices per instance from
// `vertex_index`: WGSL has no point size, and WebGL's `gl_PointSize` is capped and
// inconsistent across browsers, so quads are the portable way to get visible points in VR.
// `instance_index` is not used (naga's GLSL for it needs an extra uniform).

struct View {
    clip_from_lidar: mat4x4<f32>,
}

// Values of `Points.color_mode`, as in `xrcal_shared::render::PointColorMode`.
const COLOR_BY_RANGE: u32 = 0u;
const COLOR_BY_INTENSITY: u32 = 1u;

struct Points {
    // Render target size in pixels, to turn the point size into clip space.
    viewport_size_px: vec2<f32>,
    // Edge length of each point's square, pixels.
    point_size_px: f32,
    // One of the COLOR_BY_* values.
    color_mode: u32,
    // The colour ramp spans [min, max] of the chosen quantity (range in metres from the lidar
    // origin, or raw intensity); values outside are clamped.
    ramp_min: f32,
    ramp_max: f32,
    // Multiplies the ramp colour's alpha (blending is the pipeline's choice).
    opacity: f32,
    _padding: f32,
}

@group(0) @binding(0) var<uniform> view: View;
@group(1) @binding(0) var<uniform> points: Points;

struct InstanceInput {
    @location(0) position_in_lidar_m: vec3<f32>,
    @location(1) intensity: f32,
}

struct VertexOutput {
    @builtin(position) clip_position: vec4<f32>,
    @location(0) color: vec4<f32>,
}

// A blue → cyan → green → yellow → red ramp of t ∈ [0, 1], continuous and monotonic in hue, so
// near and far (or dark and bright) read at a glance.
fn ramp(t: f32) -> vec3<f32> {
    let s = clamp(t, 0.0, 1.0) * 4.0;
    let r = clamp(s - 2.0, 0.0, 1.0);
    let g = clamp(s, 0.0, 1.0) - clamp(s - 3.0, 0.0, 1.0);
    let b = 1.0 - clamp(s - 1.0, 0.0, 1.0);
    return vec3<f32>(r, g, b);
}

@vertex
fn vs_main(@builtin(vertex_index) vertex_index: u32, input: InstanceInput) -> VertexOutput {
    // Two triangles: corners (-1,-1) (1,-1) (1,1) and (-1,-1) (1,1) (-1,1).
    var corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let corner = corners[vertex_index % 6u];
    let centre = view.clip_from_lidar * vec4<f32>(input.position_in_lidar_m, 1.0);
    // Offsets in NDC scale with w so the square keeps its pixel size at any distance.
    let offset_ndc = corner * points.point_size_px / points.viewport_size_px;
    var output: VertexOutput;
    output.clip_position = vec4<f32>(centre.xy + offset_ndc * centre.w, centre.zw);
    var value = input.intensity;
    if points.color_mode == COLOR_BY_RANGE {
        value = length(input.position_in_lidar_m);
    }
    let span = max(points.ramp_max - points.ramp_min, 1e-6);
    output.color = vec4<f32>(ramp((value - points.ramp_min) / span), points.opacity);
    return output;
}

@fragment
fn fs_main(input: VertexOutput) -> @location(0) vec4<f32> {
    return input.color;
}
