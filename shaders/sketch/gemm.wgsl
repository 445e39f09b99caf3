// The tiled f32 GEMM of btf-compress-gpu; prefixed with dims.wgsl.

@group(0) @binding(0) var<uniform> d: Dims;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> c: array<f32>;

const T: u32 = 16u;
var<workgroup> ta: array<array<f32, 16>, 16>;
var<workgroup> tb: array<array<f32, 16>, 16>;

// C (m x n) = A (m x k) B (k x n), one 16 x 16 block of C per workgroup, k in steps of 16
// through workgroup memory.
@compute @workgroup_size(16, 16)
fn gemm(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let i = wid.x * T + lid.x;
    let j = wid.y * T + lid.y;
    var sum = 0.0;
    for (var k0 = 0u; k0 < d.k; k0 += T) {
        // Thread (x, y) loads A[i, k0 + y] and B[k0 + x, j].
        let ka = k0 + lid.y;
        var va = 0.0;
        if (i < d.m && ka < d.k) {
            va = a[d.a_off + i * d.a_rs + ka * d.a_cs];
        }
        ta[lid.x][lid.y] = va;
        let kb = k0 + lid.x;
        var vb = 0.0;
        if (kb < d.k && j < d.n) {
            vb = b[d.b_off + kb * d.b_rs + j * d.b_cs];
        }
        tb[lid.x][lid.y] = vb;
        workgroupBarrier();
        for (var kk = 0u; kk < T; kk++) {
            sum += ta[lid.x][kk] * tb[kk][lid.y];
        }
        workgroupBarrier();
    }
    if (i < d.m && j < d.n) {
        let at = d.c_off + i * d.c_rs + j * d.c_cs;
        if (d.accumulate == 1u) {
            c[at] += sum;
        } else {
            c[at] = sum;
        }
    }
}
