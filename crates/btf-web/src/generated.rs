//! `web/generated.js`: the facts the page shares with the Rust code (layouts, limits, codes,
//! tables), written from their Rust definitions so that none is restated by hand in
//! `web/*.js`. A test regenerates the file and fails when the committed one differs (then
//! commit the regenerated file: `cargo test -p btf-web` writes it).

use btf_merge::format::{DTYPES, MAX_HEADER_BYTES};
use btf_merge::state_table::Symmetry;
use btf_render::{brush, gpu};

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
         /** The codes of the filters that read the mip chain (btf_render::shade::Filter::uses_mips). */\n\
         export const MIP_FILTERS = new Set([{mip_filters}]);\n\
         /** The recolour's modes by name, the shader's codes (btf_render::gpu::RecolourMode). */\n\
         export const RECOLOUR_MODE = new Map([{recolour}]);\n",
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
        mip_filters = mip_filters.join(", "),
        recolour = recolour.join(", "),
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
