//! The WGSL is validated with naga (the compiler wgpu uses), and the uniform block's layout in
//! the shader agrees with the Rust struct field by field.

use btf_render::gpu::{Globals, GpuLight, SHADER};
use std::mem::{offset_of, size_of};

fn module() -> naga::Module {
    naga::front::wgsl::parse_str(SHADER).unwrap_or_else(|e| panic!("{}", e.emit_to_string(SHADER)))
}

#[test]
fn the_shader_parses_and_validates() {
    let m = module();
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&m)
    .unwrap_or_else(|e| panic!("{}", e.emit_to_string(SHADER)));
    let entries: Vec<&str> = m.entry_points.iter().map(|e| e.name.as_str()).collect();
    assert_eq!(entries, ["vs", "fs"]);
    // The component loops are bounded by pipeline constants.
    let overrides: Vec<&str> = m
        .overrides
        .iter()
        .filter_map(|(_, o)| o.name.as_deref())
        .collect();
    assert_eq!(
        overrides,
        ["LAYERS_Y", "LAYERS_U", "LAYERS_V", "READS_ONCE"]
    );
}

#[test]
fn rust_and_wgsl_layouts_agree() {
    let m = module();
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(m.to_ctx()).unwrap();
    let find = |name: &str| {
        m.types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no struct {name}"))
    };
    let (handle, ty) = find("Globals");
    let naga::TypeInner::Struct { members, span } = &ty.inner else {
        panic!("Globals is not a struct")
    };
    assert_eq!(*span as usize, size_of::<Globals>());
    assert_eq!(layouter[handle].size as usize, size_of::<Globals>());
    // The layout the web page is given (`btf web` writes it into scene.json): the shader's.
    let layout = btf_render::gpu::globals_layout();
    assert_eq!(layout.bytes, size_of::<Globals>());
    assert_eq!(layout.light_bytes, size_of::<GpuLight>());
    let rust = layout.offsets;
    assert_eq!(members.len(), rust.len());
    for (member, (name, offset)) in members.iter().zip(rust) {
        assert_eq!(member.name.as_deref(), Some(name));
        assert_eq!(member.offset as usize, offset, "{name}");
    }
    let (_, light) = find("Light");
    let naga::TypeInner::Struct { members, span } = &light.inner else {
        panic!("Light is not a struct")
    };
    assert_eq!(*span as usize, size_of::<GpuLight>());
    assert_eq!(members[1].offset as usize, offset_of!(GpuLight, rgb));
}
