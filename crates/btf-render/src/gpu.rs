//! The wgpu renderer: uploads a loaded material (its packed layers as they are in the file),
//! rasterizes the mesh and runs `shaders/render.wgsl` per fragment into an RGBA16F target
//! that is read back. Headless; the same device serves a window's surface.

use crate::brush::{DirectionTexture, Rect};
use crate::cpu::{Image, View};
use crate::mesh::Mesh;
use crate::scene::MAX_LIGHTS;
use crate::shade::{Evaluator, ShadeLight};
use btf_merge::Symmetry;
use btf_merge::format::Material;
use glam::Vec3;
use wgpu::util::DeviceExt;

/// The WGSL source, embedded.
pub const SHADER: &str = include_str!("../../../shaders/render.wgsl");

/// Most brushed states the uniform holds.
pub const MAX_BRUSHED: usize = 8;

/// One light in the uniform.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct GpuLight {
    /// Direction or position; w = 1 for a point light.
    pub vector: [f32; 4],
    /// RGB.
    pub rgb: [f32; 4],
}

/// The uniform block, laid out as `Globals` in the shader (a test checks every offset).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Globals {
    /// Projection times view.
    pub view_proj: [[f32; 4]; 4],
    /// Eye position.
    pub eye: [f32; 4],
    /// Lights.
    pub lights: [GpuLight; MAX_LIGHTS],
    /// Brush angles, 4 per vector.
    pub angles: [[f32; 4]; 2],
    /// First layer per loaded state and channel.
    pub layer_base: [[u32; 4]; 1 + MAX_BRUSHED],
    /// Texels across, down, grid lights, lookup cells.
    pub dims: [u32; 4],
    /// Scene lights, brushed states, colour model, cosine in values.
    pub counts: [u32; 4],
    /// Dominant direction, has one, symmetry, unused.
    pub table: [f32; 4],
    /// Direction texture size.
    pub dir_dims: [u32; 4],
    /// Background.
    pub background: [f32; 4],
}

/// Why the GPU path failed.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter (no GPU and no software driver).
    #[error(
        "no GPU adapter: install Mesa's software Vulkan driver (apt-get install libvulkan1 \
         mesa-vulkan-drivers) or render with --cpu ({0})"
    )]
    NoAdapter(String),
    /// The device refused.
    #[error("GPU device: {0}")]
    Device(String),
    /// The material does not fit what the shader supports.
    #[error("material: {0}")]
    Material(String),
}

/// A headless renderer with its resources.
pub struct GpuRenderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    globals: wgpu::Buffer,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    n_indices: u32,
    direction: wgpu::Texture,
    target: wgpu::Texture,
    depth: wgpu::Texture,
    readback: wgpu::Buffer,
    width: u32,
    height: u32,
    base: Globals,
    /// Name of the adapter, for reports.
    pub adapter: String,
    /// Bytes uploaded for the material (textures and tables).
    pub material_bytes: u64,
}

const TARGET: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;

/// Opens the adapter and a device with its full limits (software drivers report modest ones).
pub fn open_device(
    instance: &wgpu::Instance,
    surface: Option<&wgpu::Surface<'_>>,
) -> Result<(wgpu::Adapter, wgpu::Device, wgpu::Queue), GpuError> {
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        compatible_surface: surface,
        ..Default::default()
    }))
    .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("btf-render"),
        required_limits: adapter.limits(),
        ..Default::default()
    }))
    .map_err(|e| GpuError::Device(e.to_string()))?;
    Ok((adapter, device, queue))
}

fn padded_row(width: u32) -> u32 {
    (width * 8).div_ceil(256) * 256
}

impl GpuRenderer {
    /// Creates the device, uploads the material, mesh and direction texture.
    pub fn new(
        material: &Material,
        eval: &Evaluator,
        mesh: &Mesh,
        directions: &DirectionTexture,
        width: u32,
        height: u32,
    ) -> Result<Self, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let (adapter, device, queue) = open_device(&instance, None)?;
        Self::with_device(
            &adapter, device, queue, material, eval, mesh, directions, width, height,
        )
    }

    /// The device (and queue) the renderer draws with, for a window's surface.
    pub fn device(&self) -> (&wgpu::Device, &wgpu::Queue) {
        (&self.device, &self.queue)
    }

    /// The RGBA16F frame the renderer draws into (linear radiance).
    pub fn target(&self) -> &wgpu::Texture {
        &self.target
    }

    /// Like [`GpuRenderer::new`] on a device opened by the caller (the viewer's, which also
    /// drives a window surface).
    #[allow(clippy::too_many_arguments)]
    pub fn with_device(
        adapter: &wgpu::Adapter,
        device: wgpu::Device,
        queue: wgpu::Queue,
        material: &Material,
        eval: &Evaluator,
        mesh: &Mesh,
        directions: &DirectionTexture,
        width: u32,
        height: u32,
    ) -> Result<Self, GpuError> {
        let info = adapter.get_info();
        let limits = device.limits();

        let n_states = material.states.len();
        if n_states > 1 + MAX_BRUSHED {
            return Err(GpuError::Material(format!(
                "{} brushed states loaded, the shader holds {MAX_BRUSHED}",
                n_states - 1
            )));
        }
        // One dtype for every layer: half where all are half (uploaded as they are), else
        // everything as f32.
        let half = material
            .states
            .iter()
            .flat_map(|s| &s.channels)
            .all(|c| c.dtype == btf_merge::format::Dtype::F16);
        let format = if half {
            wgpu::TextureFormat::Rgba16Float
        } else {
            wgpu::TextureFormat::Rgba32Float
        };
        let texels = (material.header.width * material.header.height) as usize;
        let rows = (material.header.n_views * material.header.n_lights) as usize;
        let mut tex_bytes = Vec::new();
        let mut abrdf_bytes = Vec::new();
        let mut layer_base = [[0u32; 4]; 1 + MAX_BRUSHED];
        let mut layer = 0u32;
        for (si, s) in material.states.iter().enumerate() {
            for (c, ch) in s.channels.iter().enumerate() {
                layer_base[si][c] = layer;
                let keep = eval.layers[c];
                layer += keep as u32;
                let size = if ch.dtype == btf_merge::format::Dtype::F16 {
                    2
                } else {
                    4
                };
                let t = &ch.textures[..keep * texels * 4 * size];
                let a = &ch.abrdfs[..keep * rows * 4 * size];
                if half {
                    tex_bytes.extend_from_slice(t);
                    abrdf_bytes.extend_from_slice(a);
                } else {
                    for (src, dst, n) in [(t, &mut tex_bytes, texels), (a, &mut abrdf_bytes, rows)]
                    {
                        for i in 0..keep * n {
                            for j in 0..4 {
                                let v = ch.value(src, n, i % n, 4 * (i / n) + j);
                                dst.extend_from_slice(&v.to_le_bytes());
                            }
                        }
                    }
                }
            }
        }
        let layers = layer.max(1);
        if layers > limits.max_texture_array_layers {
            return Err(GpuError::Material(format!(
                "{layers} texture layers, the adapter allows {}",
                limits.max_texture_array_layers
            )));
        }
        if tex_bytes.is_empty() {
            let bytes = if half { 8 } else { 16 };
            tex_bytes = vec![0; texels * bytes];
            abrdf_bytes = vec![0; rows * bytes];
        }
        let array = |label, w: u32, h: u32, data: &[u8]| {
            device.create_texture_with_data(
                &queue,
                &wgpu::TextureDescriptor {
                    label: Some(label),
                    size: wgpu::Extent3d {
                        width: w,
                        height: h,
                        depth_or_array_layers: layers,
                    },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage: wgpu::TextureUsages::TEXTURE_BINDING,
                    view_formats: &[],
                },
                wgpu::util::TextureDataOrder::LayerMajor,
                data,
            )
        };
        let eigen_textures = array(
            "eigen-textures",
            material.header.width,
            material.header.height,
            &tex_bytes,
        );
        let eigen_abrdfs = array(
            "eigen-abrdfs",
            material.header.n_lights,
            material.header.n_views,
            &abrdf_bytes,
        );
        let r = material.header.lookup_resolution;
        let plain = |label, format, data: &[u8], w: u32, h: u32, usage| {
            device.create_texture_with_data(
                &queue,
                &wgpu::TextureDescriptor {
                    label: Some(label),
                    size: wgpu::Extent3d {
                        width: w,
                        height: h,
                        depth_or_array_layers: 1,
                    },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage,
                    view_formats: &[],
                },
                wgpu::util::TextureDataOrder::LayerMajor,
                data,
            )
        };
        let lut = |label, l: &btf_merge::format::LoadedLookup| {
            (
                plain(
                    label,
                    wgpu::TextureFormat::Rgba32Uint,
                    bytemuck::cast_slice(&l.indices),
                    r,
                    r,
                    wgpu::TextureUsages::TEXTURE_BINDING,
                ),
                plain(
                    label,
                    wgpu::TextureFormat::Rgba32Float,
                    bytemuck::cast_slice(&l.weights),
                    r,
                    r,
                    wgpu::TextureUsages::TEXTURE_BINDING,
                ),
            )
        };
        let (vli, vlw) = lut("view lookup", &material.view_lookup);
        let (lli, llw) = lut("light lookup", &material.light_lookup);
        let direction = plain(
            "directions",
            wgpu::TextureFormat::Rgba32Float,
            &directions.to_bytes(),
            directions.width,
            directions.height,
            wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        );
        let material_bytes = (tex_bytes.len()
            + abrdf_bytes.len()
            + 4 * (material.view_lookup.indices.len() + material.view_lookup.weights.len())
            + 4 * (material.light_lookup.indices.len() + material.light_lookup.weights.len()))
            as u64;

        let mut angles = [[0f32; 4]; 2];
        for (i, a) in eval.table.brushed.iter().enumerate().take(MAX_BRUSHED) {
            angles[i / 4][i % 4] = *a;
        }
        let base = Globals {
            view_proj: [[0.0; 4]; 4],
            eye: [0.0; 4],
            lights: [GpuLight::default(); MAX_LIGHTS],
            angles,
            layer_base,
            dims: [
                material.header.width,
                material.header.height,
                material.header.n_lights,
                r,
            ],
            counts: [
                0,
                eval.table.brushed.len() as u32,
                material.header.colour_model as u32,
                u32::from(eval.cosine_in_values),
            ],
            table: [
                eval.table.dominant.unwrap_or(0.0),
                if eval.table.dominant.is_some() {
                    1.0
                } else {
                    0.0
                },
                match eval.table.symmetry {
                    Symmetry::None => 0.0,
                    Symmetry::PerpendicularReversal => 1.0,
                    Symmetry::Isotropic => 2.0,
                },
                0.0,
            ],
            dir_dims: [directions.width, directions.height, 0, 0],
            background: [0.0; 4],
        };
        let globals = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("globals"),
            contents: bytemuck::bytes_of(&base),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });

        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let tex_entry = |binding, sample_type| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::FRAGMENT,
            ty: wgpu::BindingType::Texture {
                sample_type,
                view_dimension: if binding <= 2 {
                    wgpu::TextureViewDimension::D2Array
                } else {
                    wgpu::TextureViewDimension::D2
                },
                multisampled: false,
            },
            count: None,
        };
        let float = wgpu::TextureSampleType::Float { filterable: false };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("material"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                tex_entry(1, float),
                tex_entry(2, float),
                tex_entry(3, wgpu::TextureSampleType::Uint),
                tex_entry(4, float),
                tex_entry(5, wgpu::TextureSampleType::Uint),
                tex_entry(6, float),
                tex_entry(7, float),
            ],
        });
        let view = |t: &wgpu::Texture| t.create_view(&wgpu::TextureViewDescriptor::default());
        let array_view = |t: &wgpu::Texture| {
            t.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                ..Default::default()
            })
        };
        let views = [
            array_view(&eigen_textures),
            array_view(&eigen_abrdfs),
            view(&vli),
            view(&vlw),
            view(&lli),
            view(&llw),
            view(&direction),
        ];
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: globals.as_entire_binding(),
        }];
        for (i, v) in views.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: 1 + i as u32,
                resource: wgpu::BindingResource::TextureView(v),
            });
        }
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("material"),
            layout: &layout,
            entries: &entries,
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let constants = [
            ("LAYERS_Y", eval.layers[0] as f64),
            ("LAYERS_U", eval.layers[1] as f64),
            ("LAYERS_V", eval.layers[2] as f64),
        ];
        let options = wgpu::PipelineCompilationOptions {
            constants: &constants,
            zero_initialize_workgroup_memory: false,
        };
        let attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3, 3 => Float32x2];
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("render"),
            layout: Some(&pipeline_layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs"),
                compilation_options: options.clone(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 44,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &attributes,
                })],
            },
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Less),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs"),
                compilation_options: options,
                targets: &[Some(wgpu::ColorTargetState {
                    format: TARGET,
                    blend: None,
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("vertices"),
            contents: bytemuck::cast_slice(&mesh.vertices()),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("indices"),
            contents: bytemuck::cast_slice(&mesh.indices),
            usage: wgpu::BufferUsages::INDEX,
        });
        let attachment = |format, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some("target"),
                size: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let target = attachment(
            TARGET,
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::TEXTURE_BINDING,
        );
        let depth = attachment(
            wgpu::TextureFormat::Depth32Float,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: (padded_row(width) * height) as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        Ok(Self {
            device,
            queue,
            pipeline,
            bind_group,
            globals,
            vertices,
            indices,
            n_indices: mesh.indices.len() as u32,
            direction,
            target,
            depth,
            readback,
            width,
            height,
            base,
            adapter: format!("{} ({:?}, {:?})", info.name, info.device_type, info.backend),
            material_bytes,
        })
    }

    /// Uploads the changed rectangle of the direction texture (and nothing else).
    pub fn update_directions(&self, directions: &DirectionTexture, rect: Rect) {
        let data = directions.region(rect);
        self.queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &self.direction,
                mip_level: 0,
                origin: wgpu::Origin3d {
                    x: rect.x0,
                    y: rect.y0,
                    z: 0,
                },
                aspect: wgpu::TextureAspect::All,
            },
            bytemuck::cast_slice(&data),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some((rect.x1 - rect.x0) * 16),
                rows_per_image: None,
            },
            wgpu::Extent3d {
                width: rect.x1 - rect.x0,
                height: rect.y1 - rect.y0,
                depth_or_array_layers: 1,
            },
        );
    }

    /// Records and submits one frame; `read` also reads it back.
    pub fn frame(
        &self,
        view: &View,
        lights: &[ShadeLight],
        background: Vec3,
        read: bool,
    ) -> Result<Option<Image>, GpuError> {
        let mut g = self.base;
        g.view_proj = view.view_proj.to_cols_array_2d();
        g.eye = view.eye.extend(1.0).to_array();
        for (i, l) in lights.iter().take(MAX_LIGHTS).enumerate() {
            g.lights[i] = GpuLight {
                vector: l.vector.extend(if l.point { 1.0 } else { 0.0 }).to_array(),
                rgb: l.rgb.extend(0.0).to_array(),
            };
        }
        g.counts[0] = lights.len().min(MAX_LIGHTS) as u32;
        g.background = background.extend(1.0).to_array();
        self.queue
            .write_buffer(&self.globals, 0, bytemuck::bytes_of(&g));
        let target = self.target.create_view(&Default::default());
        let depth = self.depth.create_view(&Default::default());
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("frame"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &target,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: background.x as f64,
                            g: background.y as f64,
                            b: background.z as f64,
                            a: 1.0,
                        }),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.set_vertex_buffer(0, self.vertices.slice(..));
            pass.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..self.n_indices, 0, 0..1);
        }
        if read {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &self.target,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &self.readback,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(padded_row(self.width)),
                        rows_per_image: None,
                    },
                },
                wgpu::Extent3d {
                    width: self.width,
                    height: self.height,
                    depth_or_array_layers: 1,
                },
            );
        }
        self.queue.submit([enc.finish()]);
        if !read {
            self.wait()?;
            return Ok(None);
        }
        let slice = self.readback.slice(..);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        self.wait()?;
        let pixels = {
            let data = slice
                .get_mapped_range()
                .map_err(|e| GpuError::Device(format!("{e:?}")))?;
            let row = padded_row(self.width) as usize;
            let mut px = Vec::with_capacity((self.width * self.height) as usize);
            for y in 0..self.height as usize {
                for x in 0..self.width as usize {
                    let at = y * row + x * 8;
                    let h = |k: usize| {
                        half::f16::from_le_bytes([data[at + 2 * k], data[at + 2 * k + 1]]).to_f32()
                    };
                    px.push([h(0), h(1), h(2)]);
                }
            }
            px
        };
        self.readback.unmap();
        Ok(Some(Image {
            width: self.width,
            height: self.height,
            pixels,
        }))
    }

    /// Waits for the queue; a long frame on a software driver may time out once, so retry.
    pub fn wait(&self) -> Result<(), GpuError> {
        let mut last = None;
        for _ in 0..3 {
            match self.device.poll(wgpu::PollType::wait_indefinitely()) {
                Ok(_) => return Ok(()),
                Err(e) => last = Some(e),
            }
        }
        Err(GpuError::Device(format!("{last:?}")))
    }
}
