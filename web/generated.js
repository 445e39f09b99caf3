// Generated from the Rust definitions by crates/btf-web/src/generated.rs: do not edit.
// `cargo test -p btf-web` rewrites it (and fails until the new file is committed).

/** Brushed states the shader holds beside the initial one (btf_render::gpu::MAX_BRUSHED). */
export const MAX_BRUSHED = 8;
/** The vertex buffer's layout (btf_render::gpu::VERTEX_ATTRIBUTES, VERTEX_STRIDE); mesh.bin holds it. */
export const VERTEX_STRIDE = 44;
export const VERTEX_ATTRIBUTES = [{ shaderLocation: 0, offset: 0, format: "float32x3" }, { shaderLocation: 1, offset: 12, format: "float32x3" }, { shaderLocation: 2, offset: 24, format: "float32x3" }, { shaderLocation: 3, offset: 36, format: "float32x2" }];
/** The shader reads the textures once with the lights inside from this many lights on (btf_render::gpu::reads_once_for). */
export const READS_ONCE_FROM_LIGHTS = 2;
/** The largest material header accepted (btf_merge::format::MAX_HEADER_BYTES). */
export const MAX_HEADER = 100000000;
/** The most texels of a texture (btf_core::dfmf::MAX_TEXELS). */
export const MAX_TEXELS = 67108864;
/** Bytes per element of each tensor dtype a material holds (btf_merge::format::DTYPES). */
export const DTYPE_BYTES = new Map([["F16", 2], ["F32", 4], ["U32", 4]]);
/** Symmetry rules by name, with the shader's code (btf_merge::state_table::Symmetry). */
export const SYMMETRY = new Map([["none", 0], ["perpendicular-reversal", 1], ["isotropic", 2]]);
/** Brush strokes (btf_render::brush): the reach of a stroke's direction in radii, the paint work a frame may take, the most pieces per span. */
export const DIRECTION_REACH = 2.0;
export const PAINT_BUDGET = 268435456;
export const MAX_PIECES = 256;
/** The interactive brush (btf_render::brush): its start, and what its keys do. */
export const DEFAULT_RADIUS = 0.08;
export const DEFAULT_SOFTNESS = 0.5;
export const RADIUS_STEP = 1.25;
export const RADIUS_RANGE = [0.002, 1.0];
export const SOFTNESS_STEP = 0.1;
/** The codes of the filters that read the mip chain (btf_render::shade::Filter::uses_mips). */
export const MIP_FILTERS = new Set([2, 3]);
/** The recolour's modes by name, the shader's codes (btf_render::gpu::RecolourMode). */
export const RECOLOUR_MODE = new Map([["off", 0], ["all", 1], ["brushed", 2]]);
/** The material format's name and version (btf_merge::format::FORMAT, VERSION). */
export const FORMAT = "btf-material";
export const VERSION = 1;
/** The header's ranges and codes (btf_merge::format): directions, lookup cells and components at most, the colour models, a state's factor dtypes and kinds. */
export const MAX_DIRECTIONS = 65536;
export const MAX_LOOKUP_RESOLUTION = 8192;
export const MAX_COMPONENTS = 4096;
export const COLOUR_MODELS = [0, 11];
export const FACTOR_DTYPES = ["F16", "F32"];
export const STATE_KINDS = ["initial", "brushed"];
/** The material header's fields and the kind of each (btf_merge::format::Header), the optional ones, and a state's (StateHeader). */
export const HEADER_FIELDS = { format: "string", version: "u32", name: "string", description: "string", dominant_direction_deg: "number?", symmetry: "string", width: "u32", height: "u32", colour_model: "i32", channel_names: "strings", cosine_flag: "u32", ppmm: "number", n_views: "u32", n_lights: "u32", lookup_resolution: "u32", states: "list", provenance: "string map", dye: "object?", recolour: "object?" };
export const OPTIONAL_FIELDS = new Set(["dye", "recolour"]);
export const STATE_FIELDS = { name: "string", kind: "string", brush_angle_deg: "number", components: "u32s", dtypes: "strings", bytes: "u64", source: "string" };
/** The shader's bind group (btf_render::gpu::bind_group_layout_entries); `stages` name GPUShaderStage flags. */
export const BIND_GROUP_ENTRIES = [{ binding: 0, stages: ["VERTEX", "FRAGMENT"], buffer: { type: "uniform" } }, { binding: 1, stages: ["FRAGMENT"], texture: { sampleType: "unfilterable-float", viewDimension: "2d-array" } }, { binding: 2, stages: ["FRAGMENT"], texture: { sampleType: "unfilterable-float", viewDimension: "2d-array" } }, { binding: 3, stages: ["FRAGMENT"], texture: { sampleType: "uint", viewDimension: "2d" } }, { binding: 4, stages: ["FRAGMENT"], texture: { sampleType: "unfilterable-float", viewDimension: "2d" } }, { binding: 5, stages: ["FRAGMENT"], texture: { sampleType: "uint", viewDimension: "2d" } }, { binding: 6, stages: ["FRAGMENT"], texture: { sampleType: "unfilterable-float", viewDimension: "2d" } }, { binding: 7, stages: ["FRAGMENT"], texture: { sampleType: "unfilterable-float", viewDimension: "2d" } }, { binding: 8, stages: ["FRAGMENT"], texture: { sampleType: "unfilterable-float", viewDimension: "2d" } }];
/** The lanes of present.wgsl's uniform block (btf_render::gpu::PRESENT_LANES). */
export const PRESENT_LANES = ["frame_width", "frame_height", "window_width", "window_height", "exposure", "srgb_curve", "unused", "unused"];
/** The fields of the uniform block in the order of btf_render::gpu::Globals (their offsets come in scene.json). */
export const GLOBALS_FIELDS = ["view_proj", "eye", "lights", "angles", "layer_base", "dims", "counts", "table", "dir_dims", "sampling", "dir_scale", "background", "recolour"];
/** The named lanes of the Globals fields that pack several values (btf_render::gpu::GLOBALS_LANES; "" unused). */
export const GLOBALS_LANES = { "eye": ["x", "y", "z", "one"], "dims": ["width", "height", "lights", "lookup"], "counts": ["scene_lights", "brushed", "colour_model", "cosine"], "table": ["dominant", "has_dominant", "symmetry", ""], "dir_dims": ["width", "height", "", ""], "sampling": ["filter", "tiling", "levels", ""], "dir_scale": ["u", "v", "", ""], "recolour": ["k_r", "k_g", "k_b", "mode"], "light.vector": ["x", "y", "z", "point"], "light.rgb": ["r", "g", "b", ""] };
/** Byte offsets of a light's fields inside the lights array (btf_render::gpu::GpuLight). */
export const LIGHT_OFFSETS = { vector: 0, rgb: 16 };
