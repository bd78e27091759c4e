// Projective texturing (the paper's §3.2): the lidar surface, coloured from the camera image
// through the current `camera_from_lidar` and the camera model, with occlusion by a depth map
// rendered from the camera (`camera_depth.wgsl`).
//
// The camera math mirrors `xrcal_shared::camera::CameraModel::project` formula for formula (in
// f32); `xrcal_shared::render::reference` is the CPU twin the tests compare this shader with.
// The uniform layouts are mirrored by `#[repr(C)]` structs in `xrcal_shared::render::uniforms`,
// checked against naga's layout of this file by a test.

// Per eye: where the scene lands on the screen. The caller picks the clip-space convention
// (wgpu: depth 0..1; WebGL/WebXR: depth -1..1), so the shaders never care.
struct View {
    clip_from_lidar: mat4x4<f32>,
}

// Values of `Projection.distortion_model`, as in `xrcal_shared::render::DistortionModelCode`.
const DISTORTION_NONE: u32 = 0u;
const DISTORTION_PLUMB_BOB: u32 = 1u;
const DISTORTION_RATIONAL_POLYNOMIAL: u32 = 2u;
const DISTORTION_EQUIDISTANT: u32 = 3u;

// Below this undistorted radius the equidistant scale θ_d / r is replaced by its limit 1, as in
// `CameraModel` (there 1e-8 in f64; f32 cannot resolve less anyway).
const EQUIDISTANT_SMALL_RADIUS: f32 = 1e-8;

struct Projection {
    // Rigid transform, lidar frame → camera optical frame (x right, y down, z forward), metres.
    camera_from_lidar: mat4x4<f32>,
    // fx, fy in pixels.
    focal_length_px: vec2<f32>,
    // cx, cy in pixels (pixel centres at integers, origin at the centre of the top-left pixel).
    principal_point_px: vec2<f32>,
    // Camera image width, height in pixels.
    image_size_px: vec2<f32>,
    // One of the DISTORTION_* values.
    distortion_model: u32,
    // ROS `CameraInfo.D` in its order: plumb_bob [k1 k2 p1 p2 | k3 0 0 0],
    // rational_polynomial [k1 k2 p1 p2 | k3 k4 k5 k6], equidistant [k1 k2 k3 k4 | 0 0 0 0].
    distortion_coefficients: array<vec4<f32>, 2>,
    // `CameraModel::max_valid_radius` squared (undistorted x/z, y/z radius where the distortion
    // still is one-to-one), clamped to the f32 range by the caller so no overflow happens here;
    // points beyond it are unseen instead of folding back into the image as ghosts.
    max_valid_radius_squared: f32,
    // `MIN_PROJECTION_DEPTH`: points with camera z at or below this are behind the camera.
    min_depth_m: f32,
    // A fragment is occluded when its camera z exceeds the depth map's by more than
    // `occlusion_bias_m + occlusion_bias_per_m * z` (constant part for the depth map's f32
    // rounding, proportional part for the texel footprint, which grows with distance).
    occlusion_bias_m: f32,
    occlusion_bias_per_m: f32,
    // The depth map covers the undistorted normalized window [min.x, max.x] × [min.y, max.y]
    // (x/z, y/z), row 0 at min.y; see `camera_depth.wgsl`.
    depth_window_min: vec2<f32>,
    depth_window_max: vec2<f32>,
    // Colour of surface the camera does not see (occluded, outside the image, behind the camera).
    unseen_color: vec4<f32>,
}

@group(0) @binding(0) var<uniform> view: View;
@group(1) @binding(0) var<uniform> projection: Projection;
@group(1) @binding(1) var camera_image: texture_2d<f32>;
@group(1) @binding(2) var camera_image_sampler: sampler;
// R32F, camera-frame z of the nearest surface per texel; read with textureLoad (no filtering:
// R32F is not filterable in WebGL2 without an extension, and averaging depths across a
// silhouette would be wrong anyway).
@group(1) @binding(3) var camera_depth_map: texture_2d<f32>;

struct VertexInput {
    @location(0) position_in_lidar_m: vec3<f32>,
}

struct VertexOutput {
    @builtin(position) clip_position: vec4<f32>,
    // Interpolated linearly in the lidar frame (perspective-correct), so each fragment knows its
    // own surface point and is projected into the camera exactly, not per vertex.
    @location(0) position_in_lidar_m: vec3<f32>,
}

@vertex
fn vs_main(input: VertexInput) -> VertexOutput {
    var output: VertexOutput;
    output.clip_position = view.clip_from_lidar * vec4<f32>(input.position_in_lidar_m, 1.0);
    output.position_in_lidar_m = input.position_in_lidar_m;
    return output;
}

// `Distortion::distort`: undistorted normalized (x/z, y/z) → distorted normalized.
fn distort(normalized: vec2<f32>) -> vec2<f32> {
    let x = normalized.x;
    let y = normalized.y;
    let model = projection.distortion_model;
    let d_0123 = projection.distortion_coefficients[0];
    let d_4567 = projection.distortion_coefficients[1];
    if model == DISTORTION_PLUMB_BOB || model == DISTORTION_RATIONAL_POLYNOMIAL {
        let k1 = d_0123.x;
        let k2 = d_0123.y;
        let p1 = d_0123.z;
        let p2 = d_0123.w;
        let k3 = d_4567.x;
        let s = x * x + y * y;
        var radial = 1.0 + s * (k1 + s * (k2 + s * k3));
        if model == DISTORTION_RATIONAL_POLYNOMIAL {
            let k4 = d_4567.y;
            let k5 = d_4567.z;
            let k6 = d_4567.w;
            radial = radial / (1.0 + s * (k4 + s * (k5 + s * k6)));
        }
        let xy = x * y;
        return vec2<f32>(
            x * radial + 2.0 * p1 * xy + p2 * (s + 2.0 * x * x),
            y * radial + p1 * (s + 2.0 * y * y) + 2.0 * p2 * xy,
        );
    }
    if model == DISTORTION_EQUIDISTANT {
        let r = sqrt(x * x + y * y);
        if r < EQUIDISTANT_SMALL_RADIUS {
            return normalized;
        }
        let k1 = d_0123.x;
        let k2 = d_0123.y;
        let k3 = d_0123.z;
        let k4 = d_0123.w;
        let theta = atan(r);
        let t = theta * theta;
        let theta_distorted = theta * (1.0 + t * (k1 + t * (k2 + t * (k3 + t * k4))));
        return normalized * (theta_distorted / r);
    }
    return normalized;
}

// Where the depth map says the nearest surface along the ray through `normalized` is (camera z,
// metres); a very large value where the ray hits nothing.
fn nearest_surface_depth_m(normalized: vec2<f32>) -> f32 {
    let size = vec2<f32>(textureDimensions(camera_depth_map));
    let texel = (normalized - projection.depth_window_min)
        / (projection.depth_window_max - projection.depth_window_min) * size;
    let is_inside = all(texel >= vec2<f32>(0.0)) && all(texel < size);
    if !is_inside {
        // Outside the depth map nothing can occlude (the window covers the whole image, so
        // such a point is not textured anyway).
        return 3.0e38;
    }
    return textureLoad(camera_depth_map, vec2<i32>(floor(texel)), 0).r;
}

@fragment
fn fs_main(input: VertexOutput) -> @location(0) vec4<f32> {
    let point_in_camera = (projection.camera_from_lidar * vec4<f32>(input.position_in_lidar_m, 1.0)).xyz;
    // Positive tests, so that NaN fails them, as in `CameraModel::project`.
    let is_in_front = point_in_camera.z > projection.min_depth_m;
    if !is_in_front {
        return projection.unseen_color;
    }
    let normalized = point_in_camera.xy / point_in_camera.z;
    let is_inside_valid_radius = dot(normalized, normalized) <= projection.max_valid_radius_squared;
    if !is_inside_valid_radius {
        return projection.unseen_color;
    }
    let pixel = projection.focal_length_px * distort(normalized) + projection.principal_point_px;
    // `CameraModel::contains_pixel`: u ∈ [−0.5, width − 0.5), v ∈ [−0.5, height − 0.5).
    let is_on_image = all(pixel >= vec2<f32>(-0.5)) && all(pixel < projection.image_size_px - 0.5);
    if !is_on_image {
        return projection.unseen_color;
    }
    let bias_m = projection.occlusion_bias_m + projection.occlusion_bias_per_m * point_in_camera.z;
    let is_occluded = point_in_camera.z > nearest_surface_depth_m(normalized) + bias_m;
    if is_occluded {
        return projection.unseen_color;
    }
    // Texture coordinates: pixel centres at (i + 0.5) / size.
    let uv = (pixel + 0.5) / projection.image_size_px;
    // Level 0 explicitly: derivatives are undefined across the branches above, and the image
    // has no mipmaps.
    return textureSampleLevel(camera_image, camera_image_sampler, uv, 0.0);
}
