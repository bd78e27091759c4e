//! Headless wgpu rendering of the shared WGSL shaders (`xrcal_shared::render::shaders`): the
//! same shader text the browser runs (translated by naga), executed natively, for server-side
//! pictures and for the test that checks the projection shader against its CPU reference.
//!
//! wgpu picks whatever adapter the machine has; on CI and servers without a GPU that is lavapipe
//! (Mesa's software Vulkan, package `mesa-vulkan-drivers`, installed by `cargo xtask setup`).
//! `WGPU_BACKEND=gl` selects llvmpipe's OpenGL instead.
//!
//! [`ProjectionRenderer`] draws the projection in two passes, as the browser does: the surface
//! from the camera into an R32F depth map (`camera_depth.wgsl`), then the surface from a viewer
//! with the camera image projected onto it, occluded where the depth map says so
//! (`projection.wgsl`).

use std::sync::{Arc, Mutex};

use glam::DMat4;
use image::RgbaImage;
use wgpu::util::DeviceExt as _;
use xrcal_shared::camera::CameraModel;
use xrcal_shared::mesh::SurfaceMesh;
use xrcal_shared::pose::RigidTransform;
use xrcal_shared::render::{
    CameraDepthUniform, ClipConvention, NormalizedWindow, OcclusionBias, ProjectionUniform,
    ViewUniform, shaders,
};

/// What the depth map is cleared to: camera z "nothing here", so nothing occludes.
pub const EMPTY_DEPTH_M: f32 = 3.0e38;

/// The picture format: 8-bit linear RGBA, so the bytes are the shader's output rounded, with no
/// sRGB conversion in between (the CPU reference works in the same numbers).
const PICTURE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_MAP_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const DEPTH_BUFFER_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// Why rendering failed.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter at all: the machine has neither a GPU driver nor a software rasterizer.
    #[error(
        "no wgpu adapter ({source}); install Mesa's software Vulkan (lavapipe) with `cargo xtask \
         setup` or `apt-get install -y mesa-vulkan-drivers libegl1 libgl1-mesa-dri`, or pick a \
         backend with WGPU_BACKEND=vulkan|gl"
    )]
    NoAdapter {
        /// What wgpu said.
        #[source]
        source: wgpu::RequestAdapterError,
    },
    /// The adapter exists but would not open a device.
    #[error("the wgpu adapter {adapter} would not open a device: {source}")]
    NoDevice {
        /// The adapter's name and backend.
        adapter: String,
        /// What wgpu said.
        #[source]
        source: wgpu::RequestDeviceError,
    },
    /// A render or copy was rejected (a bug here, or a limit of the adapter).
    #[error("wgpu rejected the {stage}: {message}")]
    Rejected {
        /// Which step.
        stage: &'static str,
        /// wgpu's validation message.
        message: String,
    },
    /// Waiting for the GPU or mapping the readback buffer failed.
    #[error("reading the {what} back from the GPU failed: {message}")]
    Readback {
        /// Which picture.
        what: &'static str,
        /// What wgpu said.
        message: String,
    },
    /// Asked for a picture of zero size or beyond the device's texture limit.
    #[error("a {width}×{height} {what} is outside 1..={max} per side")]
    BadSize {
        /// Which picture.
        what: &'static str,
        /// Asked width.
        width: u32,
        /// Asked height.
        height: u32,
        /// The device's largest 2-D texture side.
        max: u32,
    },
}

/// A wgpu device without a window.
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter_info: wgpu::AdapterInfo,
}

impl GpuContext {
    /// Opens the first adapter wgpu finds (backends from `WGPU_BACKEND`, else all compiled in).
    pub fn new_headless() -> Result<Self, GpuError> {
        futures::executor::block_on(Self::new_headless_async())
    }

    async fn new_headless_async() -> Result<Self, GpuError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::from_env().unwrap_or_default(),
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            })
            .await
            .map_err(|source| GpuError::NoAdapter { source })?;
        let adapter_info = adapter.get_info();
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("xrcal headless"),
                // The WebGL2 limits: what runs here must run in the browser too.
                required_limits: wgpu::Limits::downlevel_webgl2_defaults()
                    .using_resolution(adapter.limits()),
                ..Default::default()
            })
            .await
            .map_err(|source| GpuError::NoDevice {
                adapter: format!("{} ({:?})", adapter_info.name, adapter_info.backend),
                source,
            })?;
        Ok(Self {
            device,
            queue,
            adapter_info,
        })
    }

    /// Which adapter renders (name, backend, device type), for logs and test reports.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.adapter_info
    }

    fn check_size(&self, what: &'static str, width: u32, height: u32) -> Result<(), GpuError> {
        let max = self.device.limits().max_texture_dimension_2d;
        let is_valid = (1..=max).contains(&width) && (1..=max).contains(&height);
        if is_valid {
            Ok(())
        } else {
            Err(GpuError::BadSize {
                what,
                width,
                height,
                max,
            })
        }
    }
}

/// The camera side of a projection: what is projected, from where, onto what.
#[derive(Debug, Clone, Copy)]
pub struct ProjectionScene<'a> {
    /// The surface, lidar frame.
    pub mesh: &'a SurfaceMesh,
    /// The camera whose image is projected.
    pub camera: &'a CameraModel,
    /// Its image (`camera.width × camera.height`, linear 8-bit RGBA).
    pub camera_image: &'a RgbaImage,
    /// Lidar frame → camera optical frame.
    pub camera_from_lidar: RigidTransform,
    /// The occlusion tolerance.
    pub occlusion_bias: OcclusionBias,
    /// RGBA (0..1) of surface the camera does not see.
    pub unseen_color: [f32; 4],
    /// Depth map width and height in texels.
    pub depth_map_size: [u32; 2],
    /// The normalized window the depth map covers (usually
    /// [`NormalizedWindow::covering_image`] of `camera`).
    pub depth_window: NormalizedWindow,
    /// Near and far camera z of the depth pass, metres.
    pub depth_range_m: [f64; 2],
}

/// The viewer side: where the picture is taken from.
#[derive(Debug, Clone, Copy)]
pub struct ProjectionView {
    /// Picture width in pixels.
    pub width: u32,
    /// Picture height in pixels.
    pub height: u32,
    /// The view-projection in wgpu's clip convention ([`ClipConvention::Wgpu`]).
    pub clip_from_lidar: DMat4,
    /// RGBA (0..1) where no surface is.
    pub background_color: [f32; 4],
}

/// A rendered projection.
#[derive(Debug, Clone)]
pub struct ProjectionPicture {
    /// What the viewer sees, row 0 at the top.
    pub picture: RgbaImage,
    /// The occlusion depth map: camera z (metres) of the nearest surface per texel, row-major,
    /// row 0 at the window's top; [`EMPTY_DEPTH_M`] where no surface is.
    pub camera_depth_m: Vec<f32>,
}

/// The two pipelines of the projection, made once per device.
pub struct ProjectionRenderer {
    depth_pipeline: wgpu::RenderPipeline,
    depth_layout: wgpu::BindGroupLayout,
    projection_pipeline: wgpu::RenderPipeline,
    view_layout: wgpu::BindGroupLayout,
    projection_layout: wgpu::BindGroupLayout,
    camera_image_sampler: wgpu::Sampler,
}

/// One `vec3<f32>` position per vertex at location 0, as both shaders read the mesh.
const MESH_VERTEX_ATTRIBUTES: [wgpu::VertexAttribute; 1] = wgpu::vertex_attr_array![0 => Float32x3];

fn mesh_vertex_layout() -> wgpu::VertexBufferLayout<'static> {
    wgpu::VertexBufferLayout {
        array_stride: size_of::<[f32; 3]>() as wgpu::BufferAddress,
        step_mode: wgpu::VertexStepMode::Vertex,
        attributes: &MESH_VERTEX_ATTRIBUTES,
    }
}

fn uniform_entry(binding: u32, visibility: wgpu::ShaderStages) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn texture_entry(binding: u32, is_filterable: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::FRAGMENT,
        ty: wgpu::BindingType::Texture {
            sample_type: wgpu::TextureSampleType::Float {
                filterable: is_filterable,
            },
            view_dimension: wgpu::TextureViewDimension::D2,
            multisampled: false,
        },
        count: None,
    }
}

/// The surface is seen from both sides (a lidar mesh is open), and nearest wins.
fn surface_pipeline_state() -> (wgpu::PrimitiveState, wgpu::DepthStencilState) {
    let primitive = wgpu::PrimitiveState {
        topology: wgpu::PrimitiveTopology::TriangleList,
        cull_mode: None,
        ..Default::default()
    };
    let depth_stencil = wgpu::DepthStencilState {
        format: DEPTH_BUFFER_FORMAT,
        depth_write_enabled: Some(true),
        depth_compare: Some(wgpu::CompareFunction::Less),
        stencil: wgpu::StencilState::default(),
        bias: wgpu::DepthBiasState::default(),
    };
    (primitive, depth_stencil)
}

impl ProjectionRenderer {
    /// Compiles the shaders and builds the pipelines.
    pub fn new(gpu: &GpuContext) -> Result<Self, GpuError> {
        let device = &gpu.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = |source: &shaders::WgslSource| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(source.name),
                source: wgpu::ShaderSource::Wgsl(source.source.into()),
            })
        };
        let depth_module = module(&shaders::CAMERA_DEPTH);
        let projection_module = module(&shaders::PROJECTION);

        let depth_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("camera depth"),
            entries: &[uniform_entry(0, wgpu::ShaderStages::VERTEX)],
        });
        let view_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("view"),
            entries: &[uniform_entry(0, wgpu::ShaderStages::VERTEX)],
        });
        let projection_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("projection"),
            entries: &[
                uniform_entry(0, wgpu::ShaderStages::FRAGMENT),
                texture_entry(1, true),
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
                texture_entry(3, false),
            ],
        });

        let (primitive, depth_stencil) = surface_pipeline_state();
        let depth_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("camera depth"),
                bind_group_layouts: &[Some(&depth_layout)],
                immediate_size: 0,
            });
        let depth_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("camera depth"),
            layout: Some(&depth_pipeline_layout),
            vertex: wgpu::VertexState {
                module: &depth_module,
                entry_point: Some(shaders::VERTEX_ENTRY_POINT),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[Some(mesh_vertex_layout())],
            },
            primitive,
            depth_stencil: Some(depth_stencil.clone()),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &depth_module,
                entry_point: Some(shaders::FRAGMENT_ENTRY_POINT),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: DEPTH_MAP_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });

        let projection_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("projection"),
                bind_group_layouts: &[Some(&view_layout), Some(&projection_layout)],
                immediate_size: 0,
            });
        let projection_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("projection"),
            layout: Some(&projection_pipeline_layout),
            vertex: wgpu::VertexState {
                module: &projection_module,
                entry_point: Some(shaders::VERTEX_ENTRY_POINT),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                buffers: &[Some(mesh_vertex_layout())],
            },
            primitive,
            depth_stencil: Some(depth_stencil),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &projection_module,
                entry_point: Some(shaders::FRAGMENT_ENTRY_POINT),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format: PICTURE_FORMAT,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });

        // Linear and clamped, as the CPU reference samples (`reference::sample_bilinear`).
        let camera_image_sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("camera image"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });

        if let Some(error) = futures::executor::block_on(scope.pop()) {
            return Err(GpuError::Rejected {
                stage: "projection pipelines",
                message: error.to_string(),
            });
        }
        Ok(Self {
            depth_pipeline,
            depth_layout,
            projection_pipeline,
            view_layout,
            projection_layout,
            camera_image_sampler,
        })
    }

    /// Renders the depth map and then the projection as `view` sees it, and reads both back.
    pub fn render(
        &self,
        gpu: &GpuContext,
        scene: &ProjectionScene<'_>,
        view: &ProjectionView,
    ) -> Result<ProjectionPicture, GpuError> {
        let [depth_width, depth_height] = scene.depth_map_size;
        gpu.check_size("depth map", depth_width, depth_height)?;
        gpu.check_size("picture", view.width, view.height)?;
        gpu.check_size("camera image", scene.camera.width, scene.camera.height)?;
        let device = &gpu.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mesh = MeshBuffers::upload(device, scene.mesh)?;
        let frame = self.prepare_frame(gpu, scene, view);
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("projection"),
        });
        self.draw_depth_map(&mut encoder, &frame, &mesh);
        self.draw_projection(&mut encoder, &frame, &mesh, view);
        let picture_readback = Readback::record(device, &mut encoder, &frame.picture, 4);
        let depth_readback = Readback::record(device, &mut encoder, &frame.depth_map, 4);
        gpu.queue.submit([encoder.finish()]);
        if let Some(error) = futures::executor::block_on(scope.pop()) {
            return Err(GpuError::Rejected {
                stage: "projection render",
                message: error.to_string(),
            });
        }

        let picture_bytes = picture_readback.read(device, "picture")?;
        let picture = RgbaImage::from_raw(view.width, view.height, picture_bytes).ok_or(
            GpuError::Readback {
                what: "picture",
                message: "the readback has the wrong size".to_owned(),
            },
        )?;
        let depth_bytes = depth_readback.read(device, "depth map")?;
        let camera_depth_m = depth_bytes
            .chunks_exact(4)
            .map(|texel| f32::from_le_bytes([texel[0], texel[1], texel[2], texel[3]]))
            .collect();
        Ok(ProjectionPicture {
            picture,
            camera_depth_m,
        })
    }

    /// The uniforms, the camera image, the render targets and their bind groups of one picture.
    fn prepare_frame(
        &self,
        gpu: &GpuContext,
        scene: &ProjectionScene<'_>,
        view: &ProjectionView,
    ) -> FrameResources {
        let device = &gpu.device;
        let [depth_width, depth_height] = scene.depth_map_size;
        let uniform_buffer = |label: &str, contents: &[u8]| {
            device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::UNIFORM,
            })
        };
        let [near_m, far_m] = scene.depth_range_m;
        let depth_uniform = CameraDepthUniform::new(
            &scene.camera_from_lidar,
            &scene.depth_window,
            near_m,
            far_m,
            ClipConvention::Wgpu,
        );
        let depth_uniform_buffer =
            uniform_buffer("camera depth", bytemuck::bytes_of(&depth_uniform));
        let view_uniform = ViewUniform::new(view.clip_from_lidar);
        let view_uniform_buffer = uniform_buffer("view", bytemuck::bytes_of(&view_uniform));
        let projection_uniform = ProjectionUniform::new(
            scene.camera,
            &scene.camera_from_lidar,
            &scene.depth_window,
            scene.occlusion_bias,
            scene.unseen_color,
        );
        let projection_uniform_buffer =
            uniform_buffer("projection", bytemuck::bytes_of(&projection_uniform));

        let camera_image = device.create_texture_with_data(
            &gpu.queue,
            &wgpu::TextureDescriptor {
                label: Some("camera image"),
                size: extent(scene.camera_image.width(), scene.camera_image.height()),
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: PICTURE_FORMAT,
                usage: wgpu::TextureUsages::TEXTURE_BINDING,
                view_formats: &[],
            },
            wgpu::util::TextureDataOrder::LayerMajor,
            scene.camera_image.as_raw(),
        );
        let depth_map = render_target(
            device,
            "depth map",
            depth_width,
            depth_height,
            DEPTH_MAP_FORMAT,
            true,
        );
        let picture = render_target(
            device,
            "picture",
            view.width,
            view.height,
            PICTURE_FORMAT,
            false,
        );

        let depth_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("camera depth"),
            layout: &self.depth_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: depth_uniform_buffer.as_entire_binding(),
            }],
        });
        let view_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("view"),
            layout: &self.view_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: view_uniform_buffer.as_entire_binding(),
            }],
        });
        let camera_image_view = camera_image.create_view(&wgpu::TextureViewDescriptor::default());
        let depth_map_view = depth_map.create_view(&wgpu::TextureViewDescriptor::default());
        let projection_bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("projection"),
            layout: &self.projection_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: projection_uniform_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&camera_image_view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::Sampler(&self.camera_image_sampler),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: wgpu::BindingResource::TextureView(&depth_map_view),
                },
            ],
        });
        FrameResources {
            depth_map_buffer: depth_target(device, depth_width, depth_height),
            picture_depth_buffer: depth_target(device, view.width, view.height),
            depth_map_view,
            depth_map,
            picture,
            depth_bind_group,
            view_bind_group,
            projection_bind_group,
        }
    }

    /// The first pass: camera z of the nearest surface into the R32F depth map.
    fn draw_depth_map(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        frame: &FrameResources,
        mesh: &MeshBuffers,
    ) {
        let depth_buffer_view = frame
            .depth_map_buffer
            .create_view(&wgpu::TextureViewDescriptor::default());
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("camera depth"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &frame.depth_map_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color {
                        r: f64::from(EMPTY_DEPTH_M),
                        g: 0.0,
                        b: 0.0,
                        a: 0.0,
                    }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(clear_depth_attachment(&depth_buffer_view)),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.depth_pipeline);
        pass.set_bind_group(0, &frame.depth_bind_group, &[]);
        mesh.draw(&mut pass);
    }

    /// The second pass: the image projected on the mesh, occluded by the depth map.
    fn draw_projection(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        frame: &FrameResources,
        mesh: &MeshBuffers,
        view: &ProjectionView,
    ) {
        let picture_view = frame
            .picture
            .create_view(&wgpu::TextureViewDescriptor::default());
        let depth_buffer_view = frame
            .picture_depth_buffer
            .create_view(&wgpu::TextureViewDescriptor::default());
        let [r, g, b, a] = view.background_color.map(f64::from);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("projection"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &picture_view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color { r, g, b, a }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(clear_depth_attachment(&depth_buffer_view)),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_pipeline(&self.projection_pipeline);
        pass.set_bind_group(0, &frame.view_bind_group, &[]);
        pass.set_bind_group(1, &frame.projection_bind_group, &[]);
        mesh.draw(&mut pass);
    }
}

/// A mesh on the GPU.
struct MeshBuffers {
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    num_indices: u32,
}

impl MeshBuffers {
    fn upload(device: &wgpu::Device, mesh: &SurfaceMesh) -> Result<Self, GpuError> {
        let num_indices =
            u32::try_from(mesh.triangles.len() * 3).map_err(|_| GpuError::Rejected {
                stage: "mesh upload",
                message: format!("{} triangles exceed u32 indices", mesh.triangles.len()),
            })?;
        Ok(Self {
            vertices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("mesh vertices"),
                contents: bytemuck::cast_slice(&mesh.vertices_m),
                usage: wgpu::BufferUsages::VERTEX,
            }),
            indices: device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("mesh indices"),
                contents: bytemuck::cast_slice(&mesh.triangles),
                usage: wgpu::BufferUsages::INDEX,
            }),
            num_indices,
        })
    }

    fn draw(&self, pass: &mut wgpu::RenderPass<'_>) {
        pass.set_vertex_buffer(0, self.vertices.slice(..));
        pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        pass.draw_indexed(0..self.num_indices, 0, 0..1);
    }
}

/// What one picture renders into and binds.
struct FrameResources {
    depth_map: wgpu::Texture,
    depth_map_view: wgpu::TextureView,
    depth_map_buffer: wgpu::Texture,
    picture: wgpu::Texture,
    picture_depth_buffer: wgpu::Texture,
    depth_bind_group: wgpu::BindGroup,
    view_bind_group: wgpu::BindGroup,
    projection_bind_group: wgpu::BindGroup,
}

fn extent(width: u32, height: u32) -> wgpu::Extent3d {
    wgpu::Extent3d {
        width,
        height,
        depth_or_array_layers: 1,
    }
}

fn render_target(
    device: &wgpu::Device,
    label: &str,
    width: u32,
    height: u32,
    format: wgpu::TextureFormat,
    is_sampled: bool,
) -> wgpu::Texture {
    let mut usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
    if is_sampled {
        usage |= wgpu::TextureUsages::TEXTURE_BINDING;
    }
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: extent(width, height),
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

fn depth_target(device: &wgpu::Device, width: u32, height: u32) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some("depth buffer"),
        size: extent(width, height),
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: DEPTH_BUFFER_FORMAT,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
        view_formats: &[],
    })
}

fn clear_depth_attachment(view: &wgpu::TextureView) -> wgpu::RenderPassDepthStencilAttachment<'_> {
    wgpu::RenderPassDepthStencilAttachment {
        view,
        depth_ops: Some(wgpu::Operations {
            load: wgpu::LoadOp::Clear(1.0),
            store: wgpu::StoreOp::Discard,
        }),
        stencil_ops: None,
    }
}

/// A texture copied into a mappable buffer, rows padded to wgpu's 256-byte alignment.
struct Readback {
    buffer: wgpu::Buffer,
    width: u32,
    height: u32,
    bytes_per_texel: u32,
    padded_bytes_per_row: u32,
}

impl Readback {
    fn record(
        device: &wgpu::Device,
        encoder: &mut wgpu::CommandEncoder,
        texture: &wgpu::Texture,
        bytes_per_texel: u32,
    ) -> Self {
        let (width, height) = (texture.width(), texture.height());
        let bytes_per_row = width * bytes_per_texel;
        let padded_bytes_per_row = bytes_per_row.div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: u64::from(padded_bytes_per_row) * u64::from(height),
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        encoder.copy_texture_to_buffer(
            texture.as_image_copy(),
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(padded_bytes_per_row),
                    rows_per_image: Some(height),
                },
            },
            extent(width, height),
        );
        Self {
            buffer,
            width,
            height,
            bytes_per_texel,
            padded_bytes_per_row,
        }
    }

    /// Waits for the GPU and returns the texels, rows unpadded.
    fn read(self, device: &wgpu::Device, what: &'static str) -> Result<Vec<u8>, GpuError> {
        let readback_error = |message: String| GpuError::Readback { what, message };
        let slice = self.buffer.slice(..);
        let mapped: Arc<Mutex<Option<Result<(), wgpu::BufferAsyncError>>>> = Arc::default();
        let mapped_in_callback = Arc::clone(&mapped);
        slice.map_async(wgpu::MapMode::Read, move |result| {
            if let Ok(mut slot) = mapped_in_callback.lock() {
                *slot = Some(result);
            }
        });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| readback_error(e.to_string()))?;
        let map_result = mapped
            .lock()
            .map_err(|_| readback_error("the map callback panicked".to_owned()))?
            .take();
        match map_result {
            Some(Ok(())) => {}
            Some(Err(error)) => return Err(readback_error(error.to_string())),
            None => {
                return Err(readback_error(
                    "the buffer was not mapped after waiting".to_owned(),
                ));
            }
        }
        let row_bytes = (self.width * self.bytes_per_texel) as usize;
        let mut texels = Vec::with_capacity(row_bytes * self.height as usize);
        {
            let view = slice
                .get_mapped_range()
                .map_err(|e| readback_error(e.to_string()))?;
            for row in view.chunks_exact(self.padded_bytes_per_row as usize) {
                texels.extend_from_slice(&row[..row_bytes]);
            }
        }
        self.buffer.unmap();
        Ok(texels)
    }
}

#[cfg(test)]
mod tests;
