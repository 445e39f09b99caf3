//! `web/generated.js`: the facts the page shares with the Rust code (layouts, limits, codes,
//! tables), written from their Rust definitions so that none is restated by hand in
//! `web/*.js`. A test regenerates the file and fails when the committed one differs (then
//! commit the regenerated file: `cargo test -p btf-web` writes it).

use btf_merge::format::{DTYPES, MAX_HEADER_BYTES};
use btf_merge::state_table::Symmetry;
use btf_render::{brush, gpu};

/// The fields of a material's header (`btf_merge::format::Header`), each with the kind the
/// page checks it for (web/material.js's `KINDS`); a test holds the names to the struct's
/// serde fields, so a field added in Rust fails until it is named here.
const HEADER_FIELDS: [(&str, &str); 19] = [
    ("format", "string"),
    ("version", "u32"),
    ("name", "string"),
    ("description", "string"),
    ("dominant_direction_deg", "number?"),
    ("symmetry", "string"),
    ("width", "u32"),
    ("height", "u32"),
    ("colour_model", "i32"),
    ("channel_names", "strings"),
    ("cosine_flag", "u32"),
    ("ppmm", "number"),
    ("n_views", "u32"),
    ("n_lights", "u32"),
    ("lookup_resolution", "u32"),
    ("states", "list"),
    ("provenance", "string map"),
    ("dye", "object?"),
    ("recolour", "object?"),
];

/// The header's fields left out when absent (`skip_serializing_if`): files written before
/// recolouring existed have neither.
const OPTIONAL_FIELDS: [&str; 2] = ["dye", "recolour"];

/// The fields of one state's entry (`btf_merge::format::StateHeader`) with their kinds.
const STATE_FIELDS: [(&str, &str); 7] = [
    ("name", "string"),
    ("kind", "string"),
    ("brush_angle_deg", "number"),
    ("components", "u32s"),
    ("dtypes", "strings"),
    ("bytes", "u64"),
    ("source", "string"),
];

/// A JS object literal of (field, kind) pairs.
fn js_fields(fields: &[(&str, &str)]) -> String {
    let pairs: Vec<String> = fields
        .iter()
        .map(|(k, v)| format!("{k}: \"{v}\""))
        .collect();
    format!("{{ {} }}", pairs.join(", "))
}

/// The shader's bind-group layout (btf_render::gpu::bind_group_layout_entries) as WebGPU
/// layout entries, with the stages as `GPUShaderStage` names.
fn bind_group_entries() -> String {
    let entries: Vec<String> = gpu::bind_group_layout_entries()
        .iter()
        .map(|e| {
            let mut stages = vec![];
            if e.visibility.contains(wgpu::ShaderStages::VERTEX) {
                stages.push("\"VERTEX\"");
            }
            if e.visibility.contains(wgpu::ShaderStages::FRAGMENT) {
                stages.push("\"FRAGMENT\"");
            }
            let ty = match e.ty {
                wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    ..
                } => "buffer: { type: \"uniform\" }".to_string(),
                wgpu::BindingType::Texture {
                    sample_type,
                    view_dimension,
                    ..
                } => {
                    let sample = match sample_type {
                        wgpu::TextureSampleType::Float { filterable: false } => {
                            "unfilterable-float"
                        }
                        wgpu::TextureSampleType::Float { filterable: true } => "float",
                        wgpu::TextureSampleType::Uint => "uint",
                        other => unreachable!("the layout has no {other:?} textures: name it here"),
                    };
                    let dim = match view_dimension {
                        wgpu::TextureViewDimension::D2 => "2d",
                        wgpu::TextureViewDimension::D2Array => "2d-array",
                        other => unreachable!("the layout has no {other:?} views: name it here"),
                    };
                    format!("texture: {{ sampleType: \"{sample}\", viewDimension: \"{dim}\" }}")
                }
                other => unreachable!("the layout has no {other:?}: name it here"),
            };
            format!(
                "{{ binding: {}, stages: [{}], {ty} }}",
                e.binding,
                stages.join(", ")
            )
        })
        .collect();
    format!("[{}]", entries.join(", "))
}

/// The text of `web/generated.js`.
pub fn generated_js() -> String {
    let attributes: Vec<String> = gpu::VERTEX_ATTRIBUTES
        .iter()
        .map(|a| {
            format!(
                "{{ shaderLocation: {}, offset: {}, format: \"{}\" }}",
                a.shader_location,
                a.offset,
                vertex_format(a.format)
            )
        })
        .collect();
    let dtypes: Vec<String> = DTYPES
        .iter()
        .map(|d| format!("[\"{d:?}\", {}]", d.bitsize() / 8))
        .collect();
    let symmetry: Vec<String> = Symmetry::ALL
        .iter()
        .map(|s| format!("[\"{}\", {}]", s.name(), s.code()))
        .collect();
    let mip_filters: Vec<String> = btf_render::shade::Filter::ALL
        .iter()
        .filter(|f| f.uses_mips())
        .map(|f| f.code().to_string())
        .collect();
    let recolour: Vec<String> = gpu::RecolourMode::ALL
        .iter()
        .map(|m| format!("[\"{}\", {}]", m.name(), *m as u32))
        .collect();
    format!(
        "// Generated from the Rust definitions by crates/btf-web/src/generated.rs: do not edit.\n\
         // `cargo test -p btf-web` rewrites it (and fails until the new file is committed).\n\
         \n\
         /** Brushed states the shader holds beside the initial one (btf_render::gpu::MAX_BRUSHED). */\n\
         export const MAX_BRUSHED = {max_brushed};\n\
         /** The vertex buffer's layout (btf_render::gpu::VERTEX_ATTRIBUTES, VERTEX_STRIDE); mesh.bin holds it. */\n\
         export const VERTEX_STRIDE = {stride};\n\
         export const VERTEX_ATTRIBUTES = [{attributes}];\n\
         /** The shader reads the textures once with the lights inside from this many lights on (btf_render::gpu::reads_once_for). */\n\
         export const READS_ONCE_FROM_LIGHTS = {reads_once};\n\
         /** The largest material header accepted (btf_merge::format::MAX_HEADER_BYTES). */\n\
         export const MAX_HEADER = {max_header};\n\
         /** The most texels of a texture (btf_core::dfmf::MAX_TEXELS). */\n\
         export const MAX_TEXELS = {max_texels};\n\
         /** Bytes per element of each tensor dtype a material holds (btf_merge::format::DTYPES). */\n\
         export const DTYPE_BYTES = new Map([{dtypes}]);\n\
         /** Symmetry rules by name, with the shader's code (btf_merge::state_table::Symmetry). */\n\
         export const SYMMETRY = new Map([{symmetry}]);\n\
         /** Brush strokes (btf_render::brush): the reach of a stroke's direction in radii, the paint work a frame may take, the most pieces per span. */\n\
         export const DIRECTION_REACH = {reach:?};\n\
         export const PAINT_BUDGET = {budget};\n\
         export const MAX_PIECES = {pieces};\n\
         /** The interactive brush (btf_render::brush): its start, and what its keys do. */\n\
         export const DEFAULT_RADIUS = {default_radius:?};\n\
         export const DEFAULT_SOFTNESS = {default_softness:?};\n\
         export const RADIUS_STEP = {radius_step:?};\n\
         export const RADIUS_RANGE = [{radius_min:?}, {radius_max:?}];\n\
         export const SOFTNESS_STEP = {softness_step:?};\n\
         /** The codes of the filters that read the mip chain (btf_render::shade::Filter::uses_mips). */\n\
         export const MIP_FILTERS = new Set([{mip_filters}]);\n\
         /** The recolour's modes by name, the shader's codes (btf_render::gpu::RecolourMode). */\n\
         export const RECOLOUR_MODE = new Map([{recolour}]);\n\
         /** The material format's name and version (btf_merge::format::FORMAT, VERSION). */\n\
         export const FORMAT = \"{format}\";\n\
         export const VERSION = {version};\n\
         /** The header's ranges and codes (btf_merge::format): directions, lookup cells and components at most, the colour models, a state's factor dtypes and kinds. */\n\
         export const MAX_DIRECTIONS = {max_directions};\n\
         export const MAX_LOOKUP_RESOLUTION = {max_lookup};\n\
         export const MAX_COMPONENTS = {max_components};\n\
         export const COLOUR_MODELS = [{colour_models}];\n\
         export const FACTOR_DTYPES = [{factor_dtypes}];\n\
         export const STATE_KINDS = [{state_kinds}];\n\
         /** The material header's fields and the kind of each (btf_merge::format::Header), the optional ones, and a state's (StateHeader). */\n\
         export const HEADER_FIELDS = {header_fields};\n\
         export const OPTIONAL_FIELDS = new Set([{optional}]);\n\
         export const STATE_FIELDS = {state_fields};\n\
         /** The shader's bind group (btf_render::gpu::bind_group_layout_entries); `stages` name GPUShaderStage flags. */\n\
         export const BIND_GROUP_ENTRIES = {bind_group};\n\
         /** The lanes of present.wgsl's uniform block (btf_render::gpu::PRESENT_LANES). */\n\
         export const PRESENT_LANES = [{present}];\n\
         /** The fields of the uniform block in the order of btf_render::gpu::Globals (their offsets come in scene.json). */\n\
         export const GLOBALS_FIELDS = [{globals_fields}];\n\
         /** The named lanes of the Globals fields that pack several values (btf_render::gpu::GLOBALS_LANES; \"\" unused). */\n\
         export const GLOBALS_LANES = {{ {globals_lanes} }};\n\
         /** Byte offsets of a light's fields inside the lights array (btf_render::gpu::GpuLight). */\n\
         export const LIGHT_OFFSETS = {{ vector: {light_vector}, rgb: {light_rgb} }};\n",
        max_brushed = gpu::MAX_BRUSHED,
        stride = gpu::VERTEX_STRIDE,
        attributes = attributes.join(", "),
        reads_once = gpu::READS_ONCE_FROM_LIGHTS,
        max_header = MAX_HEADER_BYTES,
        max_texels = btf_core::dfmf::MAX_TEXELS,
        dtypes = dtypes.join(", "),
        symmetry = symmetry.join(", "),
        reach = brush::DIRECTION_REACH,
        budget = brush::PAINT_BUDGET,
        pieces = brush::MAX_PIECES,
        default_radius = brush::DEFAULT_RADIUS,
        default_softness = brush::DEFAULT_SOFTNESS,
        radius_step = brush::RADIUS_STEP,
        radius_min = brush::RADIUS_RANGE[0],
        radius_max = brush::RADIUS_RANGE[1],
        softness_step = brush::SOFTNESS_STEP,
        mip_filters = mip_filters.join(", "),
        recolour = recolour.join(", "),
        format = btf_merge::format::FORMAT,
        version = btf_merge::format::VERSION,
        bind_group = bind_group_entries(),
        present = gpu::PRESENT_LANES.map(|l| format!("\"{l}\"")).join(", "),
        globals_lanes = gpu::GLOBALS_LANES
            .iter()
            .map(|(f, lanes)| {
                let names = lanes.map(|l| format!("\"{l}\"")).join(", ");
                format!("\"{f}\": [{names}]")
            })
            .collect::<Vec<_>>()
            .join(", "),
        light_vector = std::mem::offset_of!(gpu::GpuLight, vector),
        light_rgb = std::mem::offset_of!(gpu::GpuLight, rgb),
        max_directions = btf_merge::format::MAX_DIRECTIONS,
        max_lookup = btf_merge::format::MAX_LOOKUP_RESOLUTION,
        max_components = btf_merge::format::MAX_COMPONENTS,
        colour_models = btf_merge::format::COLOUR_MODELS
            .map(|c| c.to_string())
            .join(", "),
        factor_dtypes = btf_merge::format::FACTOR_DTYPES
            .map(|d| format!("\"{d:?}\""))
            .join(", "),
        state_kinds = btf_core::state::StateKind::ALL
            .map(|k| format!("\"{}\"", k.name()))
            .join(", "),
        header_fields = js_fields(&HEADER_FIELDS),
        optional = OPTIONAL_FIELDS.map(|f| format!("\"{f}\"")).join(", "),
        state_fields = js_fields(&STATE_FIELDS),
        globals_fields = gpu::globals_layout()
            .offsets
            .iter()
            .map(|(f, _)| format!("\"{f}\""))
            .collect::<Vec<_>>()
            .join(", "),
    )
}

/// WebGPU's name of a vertex format.
fn vertex_format(f: wgpu::VertexFormat) -> &'static str {
    match f {
        wgpu::VertexFormat::Float32x2 => "float32x2",
        wgpu::VertexFormat::Float32x3 => "float32x3",
        wgpu::VertexFormat::Float32x4 => "float32x4",
        other => unreachable!("the vertex layout has no {other:?}: name it here"),
    }
}

#[cfg(test)]
mod tests {
    use btf_merge::format::{DyeHeader, Header, RecolourHeader, StateHeader};

    /// The names of the fields `value` serializes to (every optional one present).
    fn serde_fields(v: serde_json::Value) -> Vec<String> {
        v.as_object().unwrap().keys().cloned().collect()
    }

    #[test]
    fn the_header_schema_names_every_field_of_the_rust_header() {
        // A struct literal: a field added to the header fails to compile here first.
        let state = StateHeader {
            name: "s".into(),
            kind: btf_merge::StateKind::Initial,
            brush_angle_deg: 0.0,
            components: vec![1; 3],
            dtypes: vec!["F16".into(); 3],
            bytes: 0,
            source: "s.btf".into(),
        };
        let header = Header {
            format: btf_merge::format::FORMAT.into(),
            version: btf_merge::format::VERSION,
            name: "m".into(),
            description: String::new(),
            dominant_direction_deg: Some(0.0),
            symmetry: btf_merge::state_table::Symmetry::default(),
            width: 1,
            height: 1,
            colour_model: 11,
            channel_names: vec![],
            cosine_flag: 0,
            ppmm: 1.0,
            n_views: 1,
            n_lights: 1,
            lookup_resolution: 1,
            states: vec![state.clone()],
            provenance: Default::default(),
            dye: Some(DyeHeader {
                measured_albedo: [0.5; 3],
                white_albedo: 0.5,
            }),
            recolour: Some(RecolourHeader {
                to: [0.5; 3],
                factors: [1.0; 3],
                masked: false,
            }),
        };
        let sorted = |mut v: Vec<String>| {
            v.sort();
            v
        };
        let names = |f: &[(&str, &str)]| sorted(f.iter().map(|(k, _)| k.to_string()).collect());
        assert_eq!(
            sorted(serde_fields(serde_json::to_value(&header).unwrap())),
            names(&super::HEADER_FIELDS)
        );
        assert_eq!(
            sorted(serde_fields(serde_json::to_value(&state).unwrap())),
            names(&super::STATE_FIELDS)
        );
        // The optional ones are those a header without them leaves out.
        let bare = Header {
            dye: None,
            recolour: None,
            ..header
        };
        let absent: Vec<String> = names(&super::HEADER_FIELDS)
            .into_iter()
            .filter(|f| !serde_fields(serde_json::to_value(&bare).unwrap()).contains(f))
            .collect();
        assert_eq!(
            absent,
            sorted(super::OPTIONAL_FIELDS.map(String::from).to_vec())
        );
    }

    /// rust-analyzer's rule for generated files: update the file, then fail, so that a
    /// change to a Rust fact cannot land without the page's copy.
    #[test]
    fn web_generated_js_is_up_to_date() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../web/generated.js");
        let want = super::generated_js();
        let have = std::fs::read_to_string(&path).unwrap_or_default();
        if have != want {
            std::fs::write(&path, &want).unwrap();
            panic!(
                "web/generated.js was out of date and has been regenerated from the Rust \
                 definitions (`cargo test -p btf-web`): commit it"
            );
        }
    }
}
