// Products over the store for the randomized SVD (btf-compress-gpu), in f32.
//
// Matrices are column-major views into storage buffers: element (i, j) of a view lies at
// `off + i * rs + j * cs`, so one kernel serves A Omega, A^T Q, A W and Q^T A on the tile as
// uploaded (channel c of a tile starts at c * rows, its columns are 3 * rows apart).

struct Dims {
    m: u32,
    n: u32,
    k: u32,
    // 1: C += A B; 0: C = A B.
    accumulate: u32,
    a_off: u32,
    a_rs: u32,
    a_cs: u32,
    _pad0: u32,
    b_off: u32,
    b_rs: u32,
    b_cs: u32,
    _pad1: u32,
    c_off: u32,
    c_rs: u32,
    c_cs: u32,
    _pad2: u32,
}

