//! The wgpu renderer: uploads a loaded material (its packed layers as they are in the file),
//! rasterizes the mesh and runs `shaders/render.wgsl` per fragment into an RGBA16F target
//! that is read back. Headless; the same device serves a window's surface.

use crate::brush::{DirectionTexture, Rect};
use crate::cpu::{Image, View};
use crate::mesh::Mesh;
use crate::shade::MAX_LIGHTS;
use crate::shade::{Evaluator, ShadeLight};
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
    /// Filter (0 nearest, 1 linear, 2 mipmap, 3 anisotropic), tiling (0 plain, 1
    /// seamless), mip levels.
    pub sampling: [u32; 4],
    /// Direction texture scale (uv multipliers of u and v), unused.
    pub dir_scale: [f32; 4],
    /// Background.
    pub background: [f32; 4],
    /// Recolour: the factor on the dyed part per channel, and the mode (0 none, 1
    /// everywhere, 2 only where brushed); its layer is `layer_base[0][3]`.
    pub recolour: [f32; 4],
}

/// The lanes of the [`Globals`] fields that pack several values, by name (`""`: unused;
/// `light.` names a [`GpuLight`] field):
/// the web page writes each lane by its name (web/generated.js), and a test holds the names
/// to what [`base_globals`] and a frame put there.
pub const GLOBALS_LANES: [(&str, [&str; 4]); 10] = [
    ("eye", ["x", "y", "z", "one"]),
    ("dims", ["width", "height", "lights", "lookup"]),
    (
        "counts",
        ["scene_lights", "brushed", "colour_model", "cosine"],
    ),
    ("table", ["dominant", "has_dominant", "symmetry", ""]),
    ("dir_dims", ["width", "height", "", ""]),
    ("sampling", ["filter", "tiling", "levels", ""]),
    ("dir_scale", ["u", "v", "", ""]),
    ("recolour", ["k_r", "k_g", "k_b", "mode"]),
    ("light.vector", ["x", "y", "z", "point"]),
    ("light.rgb", ["r", "g", "b", ""]),
];

/// The layout of [`Globals`] for another host of `render.wgsl` (the web page writes the
/// same uniform block): its size, one light's size and each field's byte offset, from the
/// Rust struct itself, so the page never restates them.
pub struct GlobalsLayout {
    /// Bytes of the whole block.
    pub bytes: usize,
    /// Bytes of one light.
    pub light_bytes: usize,
    /// Lights the block holds.
    pub max_lights: usize,
    /// (field, byte offset) in the order of the struct.
    pub offsets: Vec<(&'static str, usize)>,
}

/// [`GlobalsLayout`] of this build's [`Globals`].
pub fn globals_layout() -> GlobalsLayout {
    use std::mem::{offset_of, size_of};
    macro_rules! field_offsets {
        ($t:ty: $($field:ident),*) => {
            vec![$((stringify!($field), offset_of!($t, $field))),*]
        };
    }
    GlobalsLayout {
        bytes: size_of::<Globals>(),
        light_bytes: size_of::<GpuLight>(),
        max_lights: MAX_LIGHTS,
        // Each field named once: its name and its offset.
        offsets: field_offsets!(
            Globals: view_proj,
            eye,
            lights,
            angles,
            layer_base,
            dims,
            counts,
            table,
            dir_dims,
            sampling,
            dir_scale,
            background,
            recolour
        ),
    }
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
    module: wgpu::ShaderModule,
    pipeline_layout: wgpu::PipelineLayout,
    /// Layers per channel uploaded (the most `set_layers` can use).
    uploaded_layers: [usize; 3],
    /// Layers per channel the pipeline uses now.
    pub layers: [usize; 3],
    /// The shader's loop order (see [`GpuRenderer::set_reads_once`]).
    pub reads_once: bool,
    bind_group: wgpu::BindGroup,
    globals: wgpu::Buffer,
    vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    n_indices: u32,
    direction: wgpu::Texture,
    target: wgpu::Texture,
    target_view: wgpu::TextureView,
    depth_view: wgpu::TextureView,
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

/// The shader's loop order for `lights` lights: the texture reads once with the lights
/// inside (`READS_ONCE`) from two lights on. Measured on lavapipe at 1280 x 720, 50/8/8
/// (docs/benchmarks.md, "Rendering"): with 8 lights reading once is 1.8x (nearest) to 3.7x (seamless)
/// faster; with 1 light the per-light order is 1.2x to 1.7x faster (no private arrays).
pub fn reads_once_for(lights: usize) -> bool {
    lights >= READS_ONCE_FROM_LIGHTS
}

/// Where the recolour applies, the shader's `Globals::recolour[3]` (and the web page's).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecolourMode {
    /// No recolour.
    Off = 0,
    /// On the whole dyed part.
    All = 1,
    /// Only where brushed.
    Brushed = 2,
}

impl RecolourMode {
    /// Every mode.
    pub const ALL: [Self; 3] = [Self::Off, Self::All, Self::Brushed];

    /// The mode's name (the web page's region control).
    pub fn name(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::All => "all",
            Self::Brushed => "brushed",
        }
    }
}

/// The fewest lights from which the shader reads the textures once ([`reads_once_for`]).
pub const READS_ONCE_FROM_LIGHTS: usize = 2;

/// The vertex layout the shader reads (`vs` in render.wgsl): position, normal and tangent
/// (three f32 each) and uv (two), interleaved; `btf web`'s `mesh.bin` holds the same.
pub const VERTEX_ATTRIBUTES: [wgpu::VertexAttribute; 4] =
    wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3, 3 => Float32x2];

/// Bytes per vertex: the attributes' sizes together.
pub const VERTEX_STRIDE: u64 = {
    let mut bytes = 0;
    let mut i = 0;
    while i < VERTEX_ATTRIBUTES.len() {
        bytes += VERTEX_ATTRIBUTES[i].format.size();
        i += 1;
    }
    bytes
};

/// Whether wgpu finds any adapter (a software one counts), and why not.
pub fn adapter_available() -> Result<(), String> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
        .map(|_| ())
        .map_err(|e| format!("no GPU adapter: {e}"))
}

/// The tests' gate for a GPU: `BTF_SKIP_GPU` skips; without an adapter the test skips under a
/// plain `cargo test` and fails under `cargo xtask test` ([`btf_core::gate::skip_unless`]).
pub fn skip_gpu_test() -> bool {
    btf_core::gate::skip_unless(
        "a GPU adapter (Mesa's software Vulkan driver: apt-get install libvulkan1 mesa-vulkan-drivers)",
        "BTF_SKIP_GPU",
        adapter_available,
    )
}

/// Whether wgpu finds an adapter that is not a CPU (software) one.
pub fn hardware_adapter() -> bool {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        ..Default::default()
    }))
    .is_ok_and(|a| a.get_info().device_type != wgpu::DeviceType::Cpu)
}

fn padded_row(width: u32) -> u32 {
    (width * 8).div_ceil(256) * 256
}

/// The material's layers as the renderer uploads them: one texture array of eigen-textures
/// (with their mip chain) and one of eigen-ABRDFs, every kept layer of every loaded state
/// and channel in order, in one dtype (half where every layer is half, uploaded as in the
/// file; else f32), with each layer's mean for the seamless tiling. Pure (no device): the
/// web page packs the same layers in the same order, and a test compares the two.
pub struct PackedLayers {
    /// Whether every layer is uploaded as half floats.
    pub half: bool,
    /// First layer of each loaded state's channels.
    pub layer_base: [[u32; 4]; 1 + MAX_BRUSHED],
    /// Layers in each array (at least 1: a material with no kept layer uploads one zero layer).
    pub layers: u32,
    /// Every layer's mean RGBA (level 0).
    pub means: Vec<[f32; 4]>,
    /// The eigen-texture array's bytes, layer-major, each layer with its mip chain.
    pub texture_bytes: Vec<u8>,
    /// The eigen-ABRDF array's bytes, layer-major.
    pub abrdf_bytes: Vec<u8>,
}

impl PackedLayers {
    /// Bytes the material takes on the device: both arrays, the means and the lookup tables.
    fn uploaded_bytes(&self, material: &Material) -> u64 {
        let lookup = |l: &btf_merge::format::LoadedLookup| 4 * (l.indices.len() + l.weights.len());
        (self.texture_bytes.len()
            + 16 * self.means.len()
            + self.abrdf_bytes.len()
            + lookup(&material.view_lookup)
            + lookup(&material.light_lookup)) as u64
    }
}

/// Packs `material`'s layers as `eval` keeps them ([`PackedLayers`]): layer by layer, so that
/// no f32 copy of the whole material is ever held; level 0 as in the file (half floats
/// exactly), the mip chain built here (shade.rs `mip_chain`).
pub fn pack_layers(material: &Material, eval: &Evaluator) -> Result<PackedLayers, GpuError> {
    let n_states = material.states.len();
    if n_states > 1 + MAX_BRUSHED {
        return Err(GpuError::Material(format!(
            "{} brushed states loaded, the shader holds {MAX_BRUSHED}",
            n_states - 1
        )));
    }
    let half = material
        .states
        .iter()
        .flat_map(|s| &s.channels)
        .all(|c| c.dtype == btf_merge::format::Dtype::F16);
    let texels = material.header.width as usize * material.header.height as usize;
    let rows = material.header.n_views as usize * material.header.n_lights as usize;
    let push = |dst: &mut Vec<u8>, v: &[[f32; 4]]| {
        for x in v.iter().flatten() {
            if half {
                dst.extend_from_slice(&half::f16::from_f32(*x).to_le_bytes());
            } else {
                dst.extend_from_slice(&x.to_le_bytes());
            }
        }
    };
    let mut packed = PackedLayers {
        half,
        layer_base: [[0; 4]; 1 + MAX_BRUSHED],
        layers: 0,
        means: Vec::new(),
        texture_bytes: Vec::new(),
        abrdf_bytes: Vec::new(),
    };
    for (si, s) in material.states.iter().enumerate() {
        for (c, ch) in s.channels.iter().enumerate() {
            packed.layer_base[si][c] = packed.layers;
            let keep = eval.layers[c];
            packed.layers += keep as u32;
            for l in 0..keep {
                let t = eval.texture_layer(ch, l);
                packed.means.push(crate::shade::layer_mean(&t[..texels]));
                push(&mut packed.texture_bytes, &t);
                if half {
                    let a = &ch.abrdfs[l * rows * 8..(l + 1) * rows * 8];
                    packed.abrdf_bytes.extend_from_slice(a);
                } else {
                    let values = crate::shade::layer_values(ch, &ch.abrdfs, rows, l);
                    push(&mut packed.abrdf_bytes, &values);
                }
            }
        }
    }
    // The recolour's layer (shade.rs RecolourLayer), after every state's; its ABRDF layer is
    // never read (zeros keep the two arrays the same depth).
    if let Some(r) = &eval.recolour {
        packed.layer_base[0][3] = packed.layers;
        packed.layers += 1;
        packed.means.push(r.mean);
        push(&mut packed.texture_bytes, &r.values);
        let bytes = if half { 8 } else { 16 };
        packed
            .abrdf_bytes
            .extend(std::iter::repeat_n(0u8, rows * bytes));
    }
    if packed.layers == 0 {
        let bytes = if half { 8 } else { 16 };
        packed.texture_bytes = vec![0; eval.layer_stride() * bytes];
        packed.abrdf_bytes = vec![0; rows * bytes];
        packed.means.push([0.0; 4]);
        packed.layers = 1;
    }
    Ok(packed)
}

/// Refuses, by name, sizes the adapter cannot hold, rather than leaving them to wgpu's
/// validation.
fn check_limits(
    limits: &wgpu::Limits,
    adapter: &str,
    material: &Material,
    directions: &DirectionTexture,
    packed: &PackedLayers,
) -> Result<(), GpuError> {
    if packed.layers > limits.max_texture_array_layers {
        return Err(GpuError::Material(format!(
            "{} texture layers, the adapter allows {}",
            packed.layers, limits.max_texture_array_layers
        )));
    }
    let max = limits.max_texture_dimension_2d;
    let h = &material.header;
    for (what, w, ht) in [
        ("eigen-textures", h.width, h.height),
        ("eigen-ABRDFs (lights x views)", h.n_lights, h.n_views),
        (
            "direction lookup tables",
            h.lookup_resolution,
            h.lookup_resolution,
        ),
        (
            "painted direction texture",
            directions.width,
            directions.height,
        ),
    ] {
        if w > max || ht > max {
            return Err(GpuError::Material(format!(
                "the {what} are {w} x {ht} texels; the adapter '{adapter}' holds at most {max} x {max}"
            )));
        }
    }
    Ok(())
}

/// The uniform block's fields that do not change from frame to frame (camera, lights and
/// background are set per frame).
pub fn base_globals(
    material: &Material,
    eval: &Evaluator,
    directions: &DirectionTexture,
    layer_base: [[u32; 4]; 1 + MAX_BRUSHED],
) -> Globals {
    let mut angles = [[0f32; 4]; 2];
    for (i, a) in eval.table.brushed.iter().enumerate().take(MAX_BRUSHED) {
        angles[i / 4][i % 4] = *a;
    }
    let h = &material.header;
    let symmetry = eval.table.symmetry.code() as f32;
    Globals {
        view_proj: [[0.0; 4]; 4],
        eye: [0.0; 4],
        lights: [GpuLight::default(); MAX_LIGHTS],
        angles,
        layer_base,
        dims: [h.width, h.height, h.n_lights, h.lookup_resolution],
        counts: [
            0,
            eval.table.brushed.len() as u32,
            h.colour_model as u32,
            u32::from(eval.cosine_in_values),
        ],
        table: [
            eval.table.dominant.unwrap_or(0.0),
            if eval.table.dominant.is_some() {
                1.0
            } else {
                0.0
            },
            symmetry,
            0.0,
        ],
        dir_dims: [directions.width, directions.height, 0, 0],
        sampling: [
            eval.sampling.filter.code(),
            eval.sampling.tiling.code(),
            eval.levels,
            0,
        ],
        dir_scale: [eval.direction_scale.x, eval.direction_scale.y, 0.0, 0.0],
        background: [0.0; 4],
        recolour: match &eval.recolour {
            Some(r) => {
                let mode = if r.brushed_only {
                    RecolourMode::Brushed
                } else {
                    RecolourMode::All
                };
                [r.k[0], r.k[1], r.k[2], mode as u32 as f32]
            }
            None => [1.0, 1.0, 1.0, RecolourMode::Off as u32 as f32],
        },
    }
}

/// The material's textures on the device, in the order of the shader's bindings 1 to 8.
struct Textures {
    eigen_textures: wgpu::Texture,
    eigen_abrdfs: wgpu::Texture,
    view_indices: wgpu::Texture,
    view_weights: wgpu::Texture,
    light_indices: wgpu::Texture,
    light_weights: wgpu::Texture,
    direction: wgpu::Texture,
    layer_means: wgpu::Texture,
}

/// A 2D texture (`layers` deep) with `data`, layer-major.
#[allow(clippy::too_many_arguments)]
fn texture_with_data(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    label: &str,
    format: wgpu::TextureFormat,
    (width, height, layers): (u32, u32, u32),
    mips: u32,
    usage: wgpu::TextureUsages,
    data: &[u8],
) -> wgpu::Texture {
    device.create_texture_with_data(
        queue,
        &wgpu::TextureDescriptor {
            label: Some(label),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: layers,
            },
            mip_level_count: mips,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage,
            view_formats: &[],
        },
        wgpu::util::TextureDataOrder::LayerMajor,
        data,
    )
}

/// Uploads the packed layers, the lookup tables, the painted directions and the layer
/// means; a validation error the adapter still raises comes back as its text, not a panic.
fn upload_textures(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    material: &Material,
    eval: &Evaluator,
    directions: &DirectionTexture,
    packed: &PackedLayers,
) -> Result<Textures, String> {
    let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let sampled = wgpu::TextureUsages::TEXTURE_BINDING;
    let format = if packed.half {
        wgpu::TextureFormat::Rgba16Float
    } else {
        wgpu::TextureFormat::Rgba32Float
    };
    let h = &material.header;
    let array = |label, w, ht, mips, data: &[u8]| {
        texture_with_data(
            device,
            queue,
            label,
            format,
            (w, ht, packed.layers),
            mips,
            sampled,
            data,
        )
    };
    let r = h.lookup_resolution;
    let plain = |label, format, data: &[u8], (w, ht), usage| {
        texture_with_data(device, queue, label, format, (w, ht, 1), 1, usage, data)
    };
    let lookup = |label, l: &btf_merge::format::LoadedLookup| {
        let indices = bytemuck::cast_slice(&l.indices);
        let weights = bytemuck::cast_slice(&l.weights);
        (
            plain(
                label,
                wgpu::TextureFormat::Rgba32Uint,
                indices,
                (r, r),
                sampled,
            ),
            plain(
                label,
                wgpu::TextureFormat::Rgba32Float,
                weights,
                (r, r),
                sampled,
            ),
        )
    };
    let (view_indices, view_weights) = lookup("view lookup", &material.view_lookup);
    let (light_indices, light_weights) = lookup("light lookup", &material.light_lookup);
    let textures = Textures {
        eigen_textures: array(
            "eigen-textures",
            h.width,
            h.height,
            eval.levels,
            &packed.texture_bytes,
        ),
        eigen_abrdfs: array(
            "eigen-abrdfs",
            h.n_lights,
            h.n_views,
            1,
            &packed.abrdf_bytes,
        ),
        view_indices,
        view_weights,
        light_indices,
        light_weights,
        direction: plain(
            "directions",
            wgpu::TextureFormat::Rgba32Float,
            &directions.to_bytes(),
            (directions.width, directions.height),
            sampled | wgpu::TextureUsages::COPY_DST,
        ),
        layer_means: plain(
            "layer means",
            wgpu::TextureFormat::Rgba32Float,
            bytemuck::cast_slice(&packed.means),
            (packed.means.len() as u32, 1),
            sampled,
        ),
    };
    match pollster::block_on(scope.pop()) {
        Some(e) => Err(e.to_string()),
        None => Ok(textures),
    }
}

/// The shader's one bind group: the uniform block (0) and the eight textures (1 to 8; the
/// first two are arrays). The web page builds its layout from these (web/generated.js).
pub fn bind_group_layout_entries() -> [wgpu::BindGroupLayoutEntry; 9] {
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
    [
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
        tex_entry(8, float),
    ]
}

fn bind_group_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("material"),
        entries: &bind_group_layout_entries(),
    })
}

/// The lanes of present.wgsl's uniform block (`Present`), in order.
pub const PRESENT_LANES: [&str; 8] = [
    "frame_width",
    "frame_height",
    "window_width",
    "window_height",
    "exposure",
    "srgb_curve",
    "unused",
    "unused",
];

/// present.wgsl's uniform block for a `frame` shown in a `window` (sizes in pixels) at
/// `exposure`; the shader applies the sRGB curve unless the surface encodes by itself.
pub fn present_uniform(
    frame: [u32; 2],
    window: [u32; 2],
    exposure: f32,
    srgb_surface: bool,
) -> [f32; 8] {
    [
        frame[0] as f32,
        frame[1] as f32,
        window[0] as f32,
        window[1] as f32,
        exposure,
        if srgb_surface { 0.0 } else { 1.0 },
        0.0,
        0.0,
    ]
}

fn bind_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    globals: &wgpu::Buffer,
    t: &Textures,
) -> wgpu::BindGroup {
    let view = |t: &wgpu::Texture| t.create_view(&wgpu::TextureViewDescriptor::default());
    let array_view = |t: &wgpu::Texture| {
        t.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        })
    };
    let views = [
        array_view(&t.eigen_textures),
        array_view(&t.eigen_abrdfs),
        view(&t.view_indices),
        view(&t.view_weights),
        view(&t.light_indices),
        view(&t.light_weights),
        view(&t.direction),
        view(&t.layer_means),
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
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("material"),
        layout,
        entries: &entries,
    })
}

/// The RGBA16F target (drawn into, copied out, sampled by a window's blit) and the depth
/// buffer, with their views.
fn attachments(
    device: &wgpu::Device,
    width: u32,
    height: u32,
) -> (wgpu::Texture, wgpu::TextureView, wgpu::TextureView) {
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
    let target_view = target.create_view(&Default::default());
    let depth_view = depth.create_view(&Default::default());
    (target, target_view, depth_view)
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
        let packed = pack_layers(material, eval)?;
        check_limits(&device.limits(), &info.name, material, directions, &packed)?;
        let textures = upload_textures(&device, &queue, material, eval, directions, &packed)
            .map_err(|e| {
                GpuError::Material(format!(
                    "the adapter '{}' refused the material's textures: {e}",
                    info.name
                ))
            })?;
        let base = base_globals(material, eval, directions, packed.layer_base);
        let globals = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("globals"),
            contents: bytemuck::bytes_of(&base),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let layout = bind_group_layout(&device);
        let bind_group = bind_group(&device, &layout, &globals, &textures);
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("render"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = make_pipeline(&device, &module, &pipeline_layout, eval.layers, true);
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
        let (target, target_view, depth_view) = attachments(&device, width, height);
        let readback = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: (padded_row(width) * height) as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let material_bytes = packed.uploaded_bytes(material);
        Ok(Self {
            device,
            queue,
            pipeline,
            module,
            pipeline_layout,
            uploaded_layers: eval.layers,
            layers: eval.layers,
            reads_once: true,
            bind_group,
            globals,
            vertices,
            indices,
            n_indices: mesh.indices.len() as u32,
            direction: textures.direction,
            target,
            target_view,
            depth_view,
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

    /// Sets the recolour's factors and mode ([`RecolourMode`] as a number)
    /// when its layer was uploaded (the evaluator had one); returns whether it was.
    pub fn set_recolour(&mut self, k: [f32; 3], mode: u32) -> bool {
        if self.base.layer_base[0][3] == 0 {
            return false;
        }
        self.base.recolour = [k[0], k[1], k[2], mode as f32];
        true
    }

    /// Uses `layers` layers per channel (at most those uploaded): only the pipeline's
    /// constants change, nothing is uploaded again. Returns the layers now in use.
    pub fn set_layers(&mut self, layers: [usize; 3]) -> [usize; 3] {
        let layers = std::array::from_fn(|c| layers[c].min(self.uploaded_layers[c]));
        if layers != self.layers {
            self.pipeline = make_pipeline(
                &self.device,
                &self.module,
                &self.pipeline_layout,
                layers,
                self.reads_once,
            );
            self.layers = layers;
        }
        layers
    }

    /// Chooses the shader's loop order (`READS_ONCE`): the texture reads once per layer with
    /// the lights inside (the default), or the lights outside with the reads repeated per
    /// light. The values are the same; only speed differs, by device.
    pub fn set_reads_once(&mut self, reads_once: bool) {
        if reads_once != self.reads_once {
            self.pipeline = make_pipeline(
                &self.device,
                &self.module,
                &self.pipeline_layout,
                self.layers,
                reads_once,
            );
            self.reads_once = reads_once;
        }
    }

    /// Records one frame's render pass into `enc` (the uniform is written now, on the
    /// queue): for callers that add their own passes and submit once (the viewer).
    pub fn record(
        &self,
        enc: &mut wgpu::CommandEncoder,
        view: &View,
        lights: &[ShadeLight],
        background: Vec3,
    ) {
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
        let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("frame"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &self.target_view,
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
                view: &self.depth_view,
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

    /// Records and submits one frame. With `read` it waits and reads the frame back; without,
    /// it returns as soon as the frame is submitted (the GPU runs on; [`GpuRenderer::wait`]
    /// waits for it), so a frame loop never stalls on the GPU.
    pub fn frame(
        &self,
        view: &View,
        lights: &[ShadeLight],
        background: Vec3,
        read: bool,
    ) -> Result<Option<Image>, GpuError> {
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        self.record(&mut enc, view, lights, background);
        if !read {
            self.queue.submit([enc.finish()]);
            return Ok(None);
        }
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
        self.queue.submit([enc.finish()]);
        let slice = self.readback.slice(..);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        self.wait()?;
        let pixels = {
            let data = slice
                .get_mapped_range()
                .map_err(|e| GpuError::Device(format!("{e:?}")))?;
            let row = padded_row(self.width) as usize;
            let mut px = Vec::with_capacity(self.width as usize * self.height as usize);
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

    /// The view of the RGBA16F frame (made once), for a window's present pass.
    pub fn target_view(&self) -> &wgpu::TextureView {
        &self.target_view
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

/// The render pipeline with `layers` layers per channel as constants.
fn make_pipeline(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    layout: &wgpu::PipelineLayout,
    layers: [usize; 3],
    reads_once: bool,
) -> wgpu::RenderPipeline {
    let constants = [
        ("LAYERS_Y", layers[0] as f64),
        ("LAYERS_U", layers[1] as f64),
        ("LAYERS_V", layers[2] as f64),
        ("READS_ONCE", if reads_once { 1.0 } else { 0.0 }),
    ];
    let options = wgpu::PipelineCompilationOptions {
        constants: &constants,
        zero_initialize_workgroup_memory: false,
    };
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some("render"),
        layout: Some(layout),
        vertex: wgpu::VertexState {
            module,
            entry_point: Some("vs"),
            compilation_options: options.clone(),
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: VERTEX_STRIDE,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &VERTEX_ATTRIBUTES,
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
            module,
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
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lane of `field` called `name` in [`GLOBALS_LANES`].
    fn lane(field: &str, name: &str) -> usize {
        let (_, lanes) = GLOBALS_LANES.iter().find(|(f, _)| *f == field).unwrap();
        lanes.iter().position(|l| *l == name).unwrap()
    }

    #[test]
    fn the_globals_lanes_are_where_base_globals_puts_each_value() {
        let dir = tempfile::tempdir().unwrap();
        let path = crate::testing::write_material_with(
            dir.path(),
            "perpendicular-reversal",
            &[("along", 0.0), ("against", 180.0)],
            6,
            5,
            [3, 1, 1],
            crate::testing::Options::default(),
        );
        let material = btf_merge::format::MaterialFile::open(&path)
            .unwrap()
            .load(&btf_merge::Subset::default())
            .unwrap();
        let eval = Evaluator::new(&material);
        let directions = DirectionTexture::new(7, 3);
        let g = base_globals(&material, &eval, &directions, [[0; 4]; 1 + MAX_BRUSHED]);
        let h = &material.header;
        assert_eq!(g.dims[lane("dims", "width")], 6);
        assert_eq!(g.dims[lane("dims", "height")], 5);
        assert_eq!(g.dims[lane("dims", "lights")], h.n_lights);
        assert_eq!(g.dims[lane("dims", "lookup")], h.lookup_resolution);
        assert_eq!(g.counts[lane("counts", "brushed")], 2);
        assert_eq!(
            g.counts[lane("counts", "colour_model")],
            h.colour_model as u32
        );
        assert_eq!(
            g.counts[lane("counts", "cosine")],
            u32::from(eval.cosine_in_values)
        );
        assert_eq!(g.table[lane("table", "has_dominant")], 1.0);
        assert_eq!(
            g.table[lane("table", "symmetry")],
            btf_merge::state_table::Symmetry::PerpendicularReversal.code() as f32
        );
        assert_eq!(g.dir_dims[lane("dir_dims", "width")], 7);
        assert_eq!(g.dir_dims[lane("dir_dims", "height")], 3);
        assert_eq!(
            g.sampling[lane("sampling", "filter")],
            eval.sampling.filter.code()
        );
        assert_eq!(
            g.sampling[lane("sampling", "tiling")],
            eval.sampling.tiling.code()
        );
        assert_eq!(g.sampling[lane("sampling", "levels")], eval.levels);
        assert_eq!(g.dir_scale[lane("dir_scale", "u")], eval.direction_scale.x);
        assert_eq!(g.dir_scale[lane("dir_scale", "v")], eval.direction_scale.y);
        assert_eq!(
            g.recolour[lane("recolour", "mode")],
            RecolourMode::Off as u32 as f32
        );
        // The lane a frame sets: the scene's lights (`GpuRenderer::record`), and the
        // eye's homogeneous one.
        assert_eq!(lane("counts", "scene_lights"), 0);
        assert_eq!(lane("eye", "one"), 3);
        assert_eq!(lane("light.vector", "point"), 3);
    }

    #[test]
    fn the_present_uniform_puts_each_value_in_its_named_lane() {
        let u = present_uniform([3, 4], [5, 6], 0.5, false);
        let lane = |name: &str| u[PRESENT_LANES.iter().position(|l| *l == name).unwrap()];
        let want = [
            ("frame_width", 3.0),
            ("frame_height", 4.0),
            ("window_width", 5.0),
            ("window_height", 6.0),
            ("exposure", 0.5),
            ("srgb_curve", 1.0),
        ];
        for (name, v) in want {
            assert_eq!(lane(name), v, "{name}");
        }
        assert_eq!(present_uniform([3, 4], [5, 6], 0.5, true)[5], 0.0);
        // The shader's block is two vec4s: as many lanes as the array.
        assert_eq!(std::mem::size_of_val(&u), 32);
    }
}
