// The residual of the last pass (btf-compress-gpu), column by column:
// out[j] = sum_r (A[r, j] - (Q B)[r, j])^2, measured directly rather than as a difference of
// energies, which f32 would spoil. Prefixed with dims.wgsl.

@group(0) @binding(0) var<uniform> r_d: Dims;
@group(0) @binding(1) var<storage, read> r_tile: array<f32>;
@group(0) @binding(2) var<storage, read> r_q: array<f32>;
@group(0) @binding(3) var<storage, read> r_b: array<f32>;
@group(0) @binding(4) var<storage, read_write> r_out: array<f32>;

var<workgroup> partial: array<f32, 256>;

// One workgroup per column j of the tile: m = rows, k = l, n = columns; the tile view is
// (a_off, a_rs, a_cs), Q is rows x l column-major, B is l x n column-major.
@compute @workgroup_size(256)
fn residual(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let j = wid.x;
    var s = 0.0;
    for (var r = lid.x; r < r_d.m; r += 256u) {
        var p = 0.0;
        for (var i = 0u; i < r_d.k; i++) {
            p += r_q[r + i * r_d.m] * r_b[i + j * r_d.k];
        }
        let e = r_tile[r_d.a_off + r * r_d.a_rs + j * r_d.a_cs] - p;
        s += e * e;
    }
    partial[lid.x] = s;
    workgroupBarrier();
    for (var stride = 128u; stride > 0u; stride = stride / 2u) {
        if (lid.x < stride) {
            partial[lid.x] += partial[lid.x + stride];
        }
        workgroupBarrier();
    }
    if (lid.x == 0u) {
        r_out[j] = partial[0];
    }
}
