// The occlusion depth map for `projection.wgsl` (shadow mapping, the paper's §3.2): the lidar
// surface rendered from the camera, each texel holding the camera-frame z (metres) of the nearest
// surface.
//
// Why an R32F colour target holding metric z, not a depth texture:
// - WebGL2 can render to depth textures, but reading them back as values needs a comparison
//   sampler (`sampler2DShadow`), and naga cannot translate a plain depth-texture read to GLSL ES
//   3.00 (docs/development.md); R32F + `textureLoad` (→ `texelFetch`) works the same in both worlds
//   (WebGL2 needs `EXT_color_buffer_float` to render to it, which every WebXR browser has).
// - The occlusion bias is then in metres (`Projection.occlusion_bias_m`), the same number on
//   every platform, instead of in non-linear window depth whose range differs between GL
//   (-1..1) and wgpu (0..1).
// - It can be read back and checked against the CPU reference as plain numbers.
// The pass still needs an ordinary depth buffer, so that the nearest surface wins.
//
// The map covers a window of undistorted normalized coordinates (x/z, y/z), rendered with a
// plain pinhole projection (`clip_from_lidar`): straight edges stay straight, so rasterization is
// exact, whatever the lens distortion; the projection shader looks texels up by the fragment's
// own (x/z, y/z). Texel row 0 holds the window's smallest y/z (image top); the caller builds
// `clip_from_lidar` for its clip-space convention so that this holds (see
// `xrcal_shared::render::DepthWindow`).
//
// Clear the target to a very large depth (e.g. 3e38): no surface, nothing occludes.

struct CameraDepth {
    // Pinhole projection onto the depth window, composed with `camera_from_lidar`.
    clip_from_lidar: mat4x4<f32>,
    // Lidar frame → camera optical frame, metres.
    camera_from_lidar: mat4x4<f32>,
}

@group(0) @binding(0) var<uniform> camera_depth: CameraDepth;

struct VertexInput {
    @location(0) position_in_lidar_m: vec3<f32>,
}

struct VertexOutput {
    @builtin(position) clip_position: vec4<f32>,
    @location(0) depth_in_camera_m: f32,
}

@vertex
fn vs_main(input: VertexInput) -> VertexOutput {
    let position = vec4<f32>(input.position_in_lidar_m, 1.0);
    var output: VertexOutput;
    output.clip_position = camera_depth.clip_from_lidar * position;
    // Perspective-correct interpolation of z is exact: z is affine on a triangle in 3-D.
    output.depth_in_camera_m = (camera_depth.camera_from_lidar * position).z;
    return output;
}

@fragment
fn fs_main(input: VertexOutput) -> @location(0) f32 {
    return input.depth_in_camera_m;
}
