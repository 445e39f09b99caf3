//! The products over the store of btf-compress's randomized SVD on a GPU, as wgpu compute
//! shaders in f32 (`shaders/sketch/`): `A Omega`, `A (A^T Q)` and `Q^T A` with the residual
//! `||A - Q B||^2`, tile by tile, with the sketch sums kept on the device between tiles. The
//! small QR and SVD stay on the CPU in f64 (btf-compress); this crate only implements its
//! [`Accelerator`].
//!
//! One tiled GEMM kernel (16 x 16 blocks through workgroup memory) serves every product: its
//! operands are strided views, so a tile is uploaded once as the store lays it out and each
//! channel is read in place. Runs on any wgpu adapter, Mesa's software Vulkan driver included
//! (where the tests compare it with the CPU path).

use btf_compress::{AcceleratedPass, Accelerator, ProjectedTile};
use faer::Mat;
use wgpu::util::DeviceExt;

const DIMS: &str = include_str!("../../../shaders/sketch/dims.wgsl");
const GEMM: &str = include_str!("../../../shaders/sketch/gemm.wgsl");
const RESIDUAL: &str = include_str!("../../../shaders/sketch/residual.wgsl");

/// Why the GPU could not be used.
#[derive(Debug)]
pub struct GpuError(pub String);

impl std::fmt::Display for GpuError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for GpuError {}

/// The shader's `Dims`: shapes, the accumulate flag and three strided views.
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct Dims {
    m: u32,
    n: u32,
    k: u32,
    accumulate: u32,
    a: [u32; 4],
    b: [u32; 4],
    c: [u32; 4],
}

impl Dims {
    /// `C (m x n) = A (m x k) B (k x n)`, added to C with `accumulate`, on three views.
    fn product(
        m: usize,
        n: usize,
        k: usize,
        accumulate: bool,
        a: [u32; 4],
        b: [u32; 4],
        c: [u32; 4],
    ) -> Self {
        Self {
            m: m as u32,
            n: n as u32,
            k: k as u32,
            accumulate: accumulate as u32,
            a,
            b,
            c,
        }
    }
}

/// A column-major view: (offset, row stride, column stride).
fn view(off: usize, rs: usize, cs: usize) -> [u32; 4] {
    [off as u32, rs as u32, cs as u32, 0]
}

/// The kind of pass under way.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Sketch,
    Power,
    Project,
}

/// One active channel's buffers during a pass.
struct Channel {
    l: usize,
    /// Q (rows x l), for power and project passes.
    basis: wgpu::Buffer,
    /// Y (rows x l), the sum over tiles, for sketch and power passes.
    y: wgpu::Buffer,
    /// The per-tile buffers (sized for `n_cap` columns).
    omega: Option<wgpu::Buffer>,
    w: Option<wgpu::Buffer>,
    resid: Option<wgpu::Buffer>,
    uniforms: [wgpu::Buffer; 2],
}

struct Pass {
    kind: Kind,
    rows: usize,
    n_cap: usize,
    tile: Option<wgpu::Buffer>,
    readback: Option<wgpu::Buffer>,
    channels: [Option<Channel>; 3],
}

/// The GPU side of a compression run.
pub struct GpuProducts {
    device: wgpu::Device,
    queue: wgpu::Queue,
    name: String,
    gemm: wgpu::ComputePipeline,
    residual: wgpu::ComputePipeline,
    pass: Option<Pass>,
}

impl GpuProducts {
    /// Opens the best adapter wgpu finds (a hardware GPU before a software one) with its
    /// full limits, and builds the two pipelines.
    pub fn new() -> Result<Self, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| {
            GpuError(format!(
                "no GPU adapter ({e}): install a Vulkan driver (Mesa's lavapipe works everywhere) or use --device cpu"
            ))
        })?;
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("btf-compress-gpu"),
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| GpuError(format!("cannot open '{}': {e}", info.name)))?;
        let pipeline = |body: &str, entry: &str| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(entry),
                source: wgpu::ShaderSource::Wgsl(format!("{DIMS}\n{body}").into()),
            });
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let gemm = pipeline(GEMM, "gemm");
        let residual = pipeline(RESIDUAL, "residual");
        Ok(Self {
            name: format!("{} ({:?}, {:?})", info.name, info.device_type, info.backend),
            device,
            queue,
            gemm,
            residual,
            pass: None,
        })
    }

    fn storage(&self, label: &str, floats: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (floats.max(1) * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    fn uniform(&self) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dims"),
            size: std::mem::size_of::<Dims>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    fn upload(&self, label: &str, m: &Mat<f64>) -> wgpu::Buffer {
        let data: Vec<f32> = (0..m.ncols())
            .flat_map(|j| (0..m.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| m[(i, j)] as f32)
            .collect();
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(&data),
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            })
    }

    fn bind(&self, pipeline: &wgpu::ComputePipeline, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        })
    }

    /// Sizes the per-tile buffers for `n` columns (the first tile is the widest).
    fn ensure_capacity(&mut self, n: usize) {
        let (rows, cap) = {
            let p = self.pass.as_ref().expect("a pass is under way");
            (p.rows, p.n_cap)
        };
        if n <= cap {
            return;
        }
        let tile = self.storage("tile", 3 * rows * n);
        let mut readback_floats = 0;
        let mut per_channel: Vec<Option<[wgpu::Buffer; 3]>> = Vec::new();
        for c in 0..3 {
            let l = self.pass.as_ref().unwrap().channels[c]
                .as_ref()
                .map(|ch| ch.l);
            per_channel.push(l.map(|l| {
                readback_floats = readback_floats.max(l * n + n).max(rows * l);
                [
                    self.storage("omega", n * l),
                    self.storage("w", n * l),
                    self.storage("resid", n),
                ]
            }));
        }
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: (readback_floats.max(1) * 4) as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let p = self.pass.as_mut().unwrap();
        p.n_cap = n;
        p.tile = Some(tile);
        p.readback = Some(readback);
        for (ch, bufs) in p.channels.iter_mut().zip(per_channel) {
            if let (Some(ch), Some([omega, w, resid])) = (ch.as_mut(), bufs) {
                ch.omega = Some(omega);
                ch.w = Some(w);
                ch.resid = Some(resid);
            }
        }
    }

    fn wait(&self) -> Result<(), String> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| format!("{e:?}"))
    }

    /// Copies `floats` floats from each `(buffer, count)` into the readback buffer, maps it
    /// and returns them.
    fn read(&self, sources: &[(&wgpu::Buffer, usize)]) -> Result<Vec<f32>, String> {
        let p = self.pass.as_ref().expect("a pass is under way");
        let readback = p.readback.as_ref().expect("sized by the first tile");
        let mut enc = self.device.create_command_encoder(&Default::default());
        let mut at = 0u64;
        for (b, floats) in sources {
            enc.copy_buffer_to_buffer(b, 0, readback, at, (*floats * 4) as u64);
            at += (*floats * 4) as u64;
        }
        self.queue.submit([enc.finish()]);
        let slice = readback.slice(..at);
        slice.map_async(wgpu::MapMode::Read, |_| {});
        self.wait()?;
        let out = {
            let data = slice.get_mapped_range().map_err(|e| format!("{e:?}"))?;
            bytemuck::cast_slice::<u8, f32>(&data).to_vec()
        };
        readback.unmap();
        Ok(out)
    }
}

fn to_mat(data: &[f32], rows: usize, cols: usize) -> Mat<f64> {
    Mat::from_fn(rows, cols, |i, j| data[i + j * rows] as f64)
}

impl Accelerator for GpuProducts {
    fn name(&self) -> String {
        self.name.clone()
    }

    fn begin(
        &mut self,
        rows: usize,
        widths: [usize; 3],
        pass: AcceleratedPass,
    ) -> Result<(), String> {
        let (kind, bases) = match pass {
            AcceleratedPass::Sketch => (Kind::Sketch, [None, None, None]),
            AcceleratedPass::Power(q) => (Kind::Power, q),
            AcceleratedPass::Project(q) => (Kind::Project, q),
        };
        let mut channels: [Option<Channel>; 3] = [None, None, None];
        for c in (0..3).filter(|&c| widths[c] > 0) {
            let l = widths[c];
            let basis = match bases[c] {
                Some(q) if q.nrows() == rows && q.ncols() == l => self.upload("basis", q),
                Some(q) => {
                    return Err(format!(
                        "channel {c}: basis is {} x {}, expected {rows} x {l}",
                        q.nrows(),
                        q.ncols()
                    ));
                }
                None if kind == Kind::Sketch => self.storage("basis", 1),
                None => return Err(format!("channel {c}: the pass needs a basis")),
            };
            channels[c] = Some(Channel {
                l,
                basis,
                // New buffers are zeroed: the sums start from nothing.
                y: self.storage("y", if kind == Kind::Project { 1 } else { rows * l }),
                omega: None,
                w: None,
                resid: None,
                uniforms: [self.uniform(), self.uniform()],
            });
        }
        self.pass = Some(Pass {
            kind,
            rows,
            n_cap: 0,
            tile: None,
            readback: None,
            channels,
        });
        Ok(())
    }

    fn tile(
        &mut self,
        tile: &[f32],
        n: usize,
        omega: [Option<&Mat<f32>>; 3],
    ) -> Result<ProjectedTile, String> {
        let (rows, kind) = {
            let p = self.pass.as_ref().ok_or("no pass was begun")?;
            (p.rows, p.kind)
        };
        if tile.len() != 3 * rows * n {
            return Err(format!(
                "tile of {} values, expected {}",
                tile.len(),
                3 * rows * n
            ));
        }
        self.ensure_capacity(n);
        let p = self.pass.as_ref().expect("begun");
        let tile_buf = p.tile.as_ref().expect("sized");
        self.queue
            .write_buffer(tile_buf, 0, bytemuck::cast_slice(tile));
        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let mut cp = enc.begin_compute_pass(&Default::default());
            for (c, ch) in p.channels.iter().enumerate() {
                let Some(ch) = ch else { continue };
                let l = ch.l;
                let (w, om, resid) = (
                    ch.w.as_ref().expect("sized"),
                    ch.omega.as_ref().expect("sized"),
                    ch.resid.as_ref().expect("sized"),
                );
                let tile_view = view(c * rows, 1, 3 * rows);
                // Y += A_t X for an n x l matrix X (the sketch, or W of a power iteration).
                let y_plus =
                    Dims::product(rows, l, n, true, tile_view, view(0, 1, n), view(0, 1, rows));
                let groups = |m: usize, n: usize| (m.div_ceil(16) as u32, n.div_ceil(16) as u32);
                let mut gemm = |u: &wgpu::Buffer,
                                d: Dims,
                                a: &wgpu::Buffer,
                                b: &wgpu::Buffer,
                                out: &wgpu::Buffer| {
                    self.queue.write_buffer(u, 0, bytemuck::bytes_of(&d));
                    let bg = self.bind(&self.gemm, &[u, a, b, out]);
                    cp.set_pipeline(&self.gemm);
                    cp.set_bind_group(0, &bg, &[]);
                    let (gx, gy) = groups(d.m as usize, d.n as usize);
                    cp.dispatch_workgroups(gx, gy, 1);
                };
                match kind {
                    Kind::Sketch => {
                        let o =
                            omega[c].ok_or_else(|| format!("channel {c}: no sketch columns"))?;
                        if o.nrows() != n || o.ncols() != l {
                            return Err(format!(
                                "channel {c}: sketch columns are {} x {}",
                                o.nrows(),
                                o.ncols()
                            ));
                        }
                        let data: Vec<f32> = (0..l)
                            .flat_map(|j| (0..n).map(move |i| o[(i, j)]))
                            .collect();
                        self.queue.write_buffer(om, 0, bytemuck::cast_slice(&data));
                        // Y += A_t Omega_t.
                        gemm(&ch.uniforms[0], y_plus, tile_buf, om, &ch.y);
                    }
                    Kind::Power => {
                        // W = A_t^T Q, then Y += A_t W.
                        let d = Dims::product(
                            n,
                            l,
                            rows,
                            false,
                            view(c * rows, 3 * rows, 1),
                            view(0, 1, rows),
                            view(0, 1, n),
                        );
                        gemm(&ch.uniforms[0], d, tile_buf, &ch.basis, w);
                        gemm(&ch.uniforms[1], y_plus, tile_buf, w, &ch.y);
                    }
                    Kind::Project => {
                        // B_t = Q^T A_t (l x n, in w), then the residual per column.
                        let d = Dims::product(
                            l,
                            n,
                            rows,
                            false,
                            view(0, rows, 1),
                            tile_view,
                            view(0, 1, l),
                        );
                        gemm(&ch.uniforms[0], d, &ch.basis, tile_buf, w);
                        let d = Dims::product(rows, n, l, false, tile_view, [0; 4], [0; 4]);
                        self.queue
                            .write_buffer(&ch.uniforms[1], 0, bytemuck::bytes_of(&d));
                        let bg = self.bind(
                            &self.residual,
                            &[&ch.uniforms[1], tile_buf, &ch.basis, w, resid],
                        );
                        cp.set_pipeline(&self.residual);
                        cp.set_bind_group(0, &bg, &[]);
                        cp.dispatch_workgroups(n as u32, 1, 1);
                    }
                }
            }
        }
        self.queue.submit([enc.finish()]);
        let mut out: ProjectedTile = [None, None, None];
        if kind == Kind::Project {
            for (c, slot) in out.iter_mut().enumerate() {
                let Some(ch) = p.channels[c].as_ref() else {
                    continue;
                };
                let l = ch.l;
                let data = self.read(&[
                    (ch.w.as_ref().expect("sized"), l * n),
                    (ch.resid.as_ref().expect("sized"), n),
                ])?;
                let r2: f64 = data[l * n..].iter().map(|&x| x as f64).sum();
                *slot = Some((to_mat(&data[..l * n], l, n), r2));
            }
        } else {
            // Bound the staging memory of the uploads: one tile in flight.
            self.wait()?;
        }
        Ok(out)
    }

    fn end(&mut self) -> Result<[Option<Mat<f64>>; 3], String> {
        let p = self.pass.as_ref().ok_or("no pass was begun")?;
        if p.kind == Kind::Project {
            self.pass = None;
            return Ok([None, None, None]);
        }
        let rows = p.rows;
        if p.readback.is_none() {
            return Err("the pass saw no tile".into());
        }
        let mut out: [Option<Mat<f64>>; 3] = [None, None, None];
        for (c, slot) in out.iter_mut().enumerate() {
            let Some(ch) = p.channels[c].as_ref() else {
                continue;
            };
            let data = self.read(&[(&ch.y, rows * ch.l)])?;
            *slot = Some(to_mat(&data, rows, ch.l));
        }
        self.pass = None;
        Ok(out)
    }
}
