//! The merged material file (`.material`): a safetensors container, specified in
//! `docs/material-format.md`.
//!
//! safetensors is a well-kept format that Python (and numpy, torch) read directly: an 8-byte
//! header length, a JSON header naming every tensor's dtype, shape and byte range, then the
//! bytes. Our header rides in its `__metadata__` under the key `btf-material` (JSON text).
//! Every tensor is laid out exactly as the renderer uploads it:
//!
//! - `<state>.c<i>.textures`: eigen-textures, `[layers, height, width, 4]`, component
//!   `4 l + j` in lane j of layer l (one RGBA texture-array layer per four components, zero
//!   beyond K), texel (x, y) at row y, column x.
//! - `<state>.c<i>.abrdfs`: eigen-ABRDFs, `[layers, n_views, n_lights, 4]`, the same packing
//!   (an RGBA 2-D texture array of n_lights x n_views; 22 801 rows would exceed one row's
//!   texture limit).
//! - `<state>.c<i>.singular_values`: F32 `[K]`, for reports.
//! - `grid.views`, `grid.lights`: F32 `[n, 2]`, (theta, phi) in radians.
//! - `lookup.views.indices` (U32) and `lookup.views.weights` (F32), `[R, R, 4]`: the
//!   precomputed barycentric lookup over the parabolic disk (three grid indices and weights,
//!   lane 3 unused); the same for `lookup.lights`.
//!
//! Factors are F16 when every value of a channel is exactly a half float (always, for DFMF
//! files written in half), otherwise F32: merging never rounds.
//!
//! Loading reads the header, then only the byte ranges a [`Subset`] needs, with positional
//! reads straight into the upload buffers. Why not a memory map: mapping needs `unsafe`
//! (forbidden in this workspace) and a mapped file truncated by another process kills the
//! reader with SIGBUS, where a read returns an error.

use crate::description::StateKind;
use crate::state_table::Symmetry;
pub use safetensors::tensor::Dtype;

/// The tensor dtypes a material holds: F16 and F32 factors, U32 lookup indices.
pub const DTYPES: [Dtype; 3] = [Dtype::F16, Dtype::F32, Dtype::U32];
/// The dtypes a state's factors may have.
pub const FACTOR_DTYPES: [Dtype; 2] = [Dtype::F16, Dtype::F32];
/// The most view or light directions a header may name.
pub const MAX_DIRECTIONS: u32 = 65536;
/// The most cells per axis of a lookup table.
pub const MAX_LOOKUP_RESOLUTION: u32 = 8192;
/// The most components per channel of a state.
pub const MAX_COMPONENTS: u32 = 4096;
/// The DFMF colour models a material may use (0: RGB; 11: ln Y, U/Y, V/Y).
pub const COLOUR_MODELS: [i32; 2] = [0, 11];
use safetensors::tensor::{Metadata, TensorInfo, View};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// The `format` field of every header.
pub const FORMAT: &str = "btf-material";
/// The version this code writes and reads.
pub const VERSION: u32 = 1;
/// Key of our header in the safetensors `__metadata__`.
pub const METADATA_KEY: &str = "btf-material";
/// Resolution of the precomputed direction lookup (cells per axis of the parabolic disk).
pub const LOOKUP_RESOLUTION: usize = 256;
/// Headers longer than this are refused before they are read (safetensors' own limit).
pub const MAX_HEADER_BYTES: u64 = 100_000_000;

/// The material's header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Material name.
    pub name: String,
    /// Free text.
    pub description: String,
    /// Dominant fibre direction in uv, degrees from +u; `None` without one.
    pub dominant_direction_deg: Option<f64>,
    /// The lookup's symmetry rule.
    pub symmetry: Symmetry,
    /// Texels across.
    pub width: u32,
    /// Texels down.
    pub height: u32,
    /// DFMF colour model (11: ln Y, U/Y, V/Y; 0: RGB).
    pub colour_model: i32,
    /// Channel names, in tensor order `c0, c1, c2`.
    pub channel_names: Vec<String>,
    /// 1 when cos(theta_light) is in the values.
    pub cosine_flag: u32,
    /// Pixels per millimetre of the sample.
    pub ppmm: f32,
    /// View directions.
    pub n_views: u32,
    /// Light directions.
    pub n_lights: u32,
    /// Cells per axis of the lookup tables.
    pub lookup_resolution: u32,
    /// The states, initial first... in the description's order.
    pub states: Vec<StateHeader>,
    /// Where the material came from (source files, their sizes, tool version).
    pub provenance: BTreeMap<String, String>,
    /// The dye split of every texel (tensors `dye.chroma`, `dye.albedo`): written by merge;
    /// absent in files written before recolouring existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dye: Option<DyeHeader>,
    /// A recolour the renderers apply (`btf recolour --out`); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recolour: Option<RecolourHeader>,
}

/// What the dye tensors hold, summed up (the recolour module).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DyeHeader {
    /// The measured dye albedo: the mean over texels of the dyed part's albedo, linear RGB.
    pub measured_albedo: [f64; 3],
    /// The mean albedo of the white part.
    pub white_albedo: f64,
}

/// A stored recolour: the dye's target and the per-channel factor on the dyed part.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecolourHeader {
    /// The target dye albedo, linear RGB.
    pub to: [f64; 3],
    /// The factor on the dyed part per channel (`to / dye.measured_albedo`).
    pub factors: [f64; 3],
    /// Whether the tensor `recolour.mask` (per texel, 0 to 1) limits the edit.
    pub masked: bool,
}

/// One state in the header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateHeader {
    /// Name (tensor prefix).
    pub name: String,
    /// Initial or brushed.
    pub kind: StateKind,
    /// Brush angle relative to the dominant direction, degrees.
    pub brush_angle_deg: f64,
    /// Components per channel.
    pub components: Vec<u32>,
    /// Tensor dtype per channel: "F16" or "F32".
    pub dtypes: Vec<String>,
    /// Bytes of this state's tensors in the file.
    pub bytes: u64,
    /// The DFMF file it came from (file name only).
    pub source: String,
}

/// Why a material file could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum MaterialError {
    /// The OS refused.
    #[error("'{path}': {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A field is malformed or inconsistent.
    #[error("'{path}' is not a valid btf material: field `{field}`: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The offending field.
        field: String,
        /// What is wrong and what was expected.
        message: String,
    },
}

fn invalid<T>(path: &Path, field: &str, message: String) -> Result<T, MaterialError> {
    Err(MaterialError::Invalid {
        path: path.to_owned(),
        field: field.to_owned(),
        message,
    })
}

/// One tensor to be written.
#[derive(Clone, Debug)]
pub struct Tensor {
    /// Element type.
    pub dtype: Dtype,
    /// Shape.
    pub shape: Vec<usize>,
    /// Little-endian bytes.
    pub data: Vec<u8>,
}

impl View for &Tensor {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

impl Tensor {
    /// An F32 tensor.
    pub fn f32(shape: Vec<usize>, values: &[f32]) -> Self {
        Self {
            dtype: Dtype::F32,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// A U32 tensor.
    pub fn u32(shape: Vec<usize>, values: &[u32]) -> Self {
        Self {
            dtype: Dtype::U32,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// Whether every value is exactly a half float, so F16 storage loses nothing.
    pub fn exact_in_half(values: &[f32]) -> bool {
        values.iter().all(|&v| half::f16::from_f32(v).to_f32() == v)
    }

    /// Factors packed four components per RGBA texel: `values` is `n x k`, row-major
    /// (component fastest, as in DFMF); the result is `[layers, dims..., 4]` with zeros past
    /// `k`, in F16 when `half` (see [`Tensor::exact_in_half`]), else F32.
    pub fn packed(dims: &[usize], k: usize, values: &[f32], half: bool) -> Self {
        let n: usize = dims.iter().product();
        debug_assert_eq!(values.len(), n * k);
        let layers = k.div_ceil(4);
        let mut packed = vec![0f32; layers * n * 4];
        for (i, row) in values.chunks_exact(k.max(1)).enumerate().take(n) {
            for (c, &v) in row.iter().enumerate() {
                packed[((c / 4) * n + i) * 4 + c % 4] = v;
            }
        }
        let mut shape = vec![layers];
        shape.extend_from_slice(dims);
        shape.push(4);
        if half {
            Self {
                dtype: Dtype::F16,
                shape,
                data: packed
                    .iter()
                    .flat_map(|&v| half::f16::from_f32(v).to_le_bytes())
                    .collect(),
            }
        } else {
            Self::f32(shape, &packed)
        }
    }
}

/// Writes a material atomically: the header plus named tensors.
pub fn write(
    path: &Path,
    header: &Header,
    tensors: &BTreeMap<String, Tensor>,
) -> Result<(), MaterialError> {
    let io = |source| MaterialError::Io {
        path: path.to_owned(),
        source,
    };
    let json = serde_json::to_string(header).map_err(|e| io(std::io::Error::other(e)))?;
    let metadata = HashMap::from([(METADATA_KEY.to_owned(), json)]);
    let bytes = safetensors::tensor::serialize(tensors.iter(), Some(metadata))
        .map_err(|e| io(std::io::Error::other(e.to_string())))?;
    btf_core::io::write_bytes_atomically(path, &bytes).map_err(io)
}

/// What a scene needs from a material.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Subset {
    /// Names of the brushed states to load (the initial state is always loaded); all when
    /// `None`.
    pub states: Option<Vec<String>>,
    /// Components per channel, at most; all when `None`.
    pub components: Option<[usize; 3]>,
    /// Whether to load the dye tensors and a stored recolour's mask (a scene that
    /// recolours).
    pub dye: bool,
}

/// An opened material file: header read, nothing else yet.
#[derive(Debug)]
pub struct MaterialFile {
    path: PathBuf,
    file: File,
    header: Header,
    tensors: HashMap<String, TensorInfo>,
    data_start: u64,
    bytes_read: u64,
}

/// One channel of a loaded state, ready to upload.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedChannel {
    /// Components kept.
    pub k: usize,
    /// Layers of four components (`ceil(k / 4)`).
    pub layers: usize,
    /// F16 or F32.
    pub dtype: Dtype,
    /// Eigen-textures, `[layers, height, width, 4]`, lanes past `k` zero.
    pub textures: Vec<u8>,
    /// Eigen-ABRDFs, `[layers, n_views, n_lights, 4]`, lanes past `k` zero.
    pub abrdfs: Vec<u8>,
    /// Singular values, `k` of them.
    pub singular_values: Vec<f32>,
}

/// One loaded state.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedState {
    /// The header's entry.
    pub header: StateHeader,
    /// The channels.
    pub channels: Vec<LoadedChannel>,
}

/// Each texel's dye (the tensors `dye.chroma`, `dye.albedo`; the model and the methods are in
/// the recolour module): what its `edit_rgb` and the renderers need, and the albedos the reports
/// and the reachability check use.
#[derive(Clone, Debug, PartialEq)]
pub struct DyeMap {
    /// Texels across.
    pub width: usize,
    /// Texels down.
    pub height: usize,
    /// Per texel, row-major: `(u_a, v_a)`, the chroma per unit luminance of the pure dye
    /// (0, 0 for a grey texel).
    pub chroma: Vec<[f32; 2]>,
    /// Per texel: the albedo of the dyed part (linear RGB) and of the white part, initial
    /// state.
    pub albedo: Vec<[f32; 4]>,
}

/// A direction lookup table, `[R, R]` cells.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedLookup {
    /// Three grid indices per cell (lane 3 unused), `R x R x 4`.
    pub indices: Vec<u32>,
    /// Three weights per cell (lane 3 unused), `R x R x 4`.
    pub weights: Vec<f32>,
}

/// The parts of a material a scene asked for.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// The file's header.
    pub header: Header,
    /// The loaded states: the initial one first, then the requested brushed ones in file order.
    pub states: Vec<LoadedState>,
    /// View directions (theta, phi), radians.
    pub views: Vec<[f32; 2]>,
    /// Light directions (theta, phi), radians.
    pub lights: Vec<[f32; 2]>,
    /// View lookup.
    pub view_lookup: LoadedLookup,
    /// Light lookup.
    pub light_lookup: LoadedLookup,
    /// The dye split, when asked for and stored.
    pub dye: Option<DyeMap>,
    /// A stored recolour's mask, per texel, when asked for and stored.
    pub recolour_mask: Option<Vec<f32>>,
}

/// Index of the first NaN or infinity in little-endian F16 or F32 bytes (a bit test, no
/// conversion).
fn first_non_finite(bytes: &[u8], dtype: Dtype) -> Option<usize> {
    match dtype {
        Dtype::F16 => bytes
            .chunks_exact(2)
            .position(|b| u16::from_le_bytes([b[0], b[1]]) & 0x7c00 == 0x7c00),
        _ => bytes.chunks_exact(4).position(|b| {
            u32::from_le_bytes([b[0], b[1], b[2], b[3]]) & 0x7f80_0000 == 0x7f80_0000
        }),
    }
}

fn element_size(dtype: Dtype) -> usize {
    dtype.bitsize() / 8
}

impl LoadedChannel {
    /// Component `c` of item `item` (a texel or a row) of packed `bytes` holding `n` items:
    /// [`LoadedChannel::textures`] with `n` texels or [`LoadedChannel::abrdfs`] with `n` rows.
    pub fn value(&self, bytes: &[u8], n: usize, item: usize, c: usize) -> f32 {
        let at = ((c / 4) * n + item) * 4 + c % 4;
        match self.dtype {
            Dtype::F16 => half::f16::from_le_bytes([bytes[2 * at], bytes[2 * at + 1]]).to_f32(),
            _ => f32::from_le_bytes(bytes[4 * at..4 * at + 4].try_into().unwrap_or([0; 4])),
        }
    }

    /// Decodes one value, `sum_k U[row, k] SxV[texel, k]` in f64, exactly as
    /// [`btf_core::dfmf::Channel::decode`] sums it.
    pub fn decode(&self, rows: usize, row: usize, texels: usize, texel: usize) -> f64 {
        (0..self.k)
            .map(|c| {
                self.value(&self.abrdfs, rows, row, c) as f64
                    * self.value(&self.textures, texels, texel, c) as f64
            })
            .sum()
    }
}

impl Material {
    /// Every state of a material being written (`header` and `tensors` as [`write`] takes
    /// them), without a file; the dye tensors are not read.
    pub fn in_memory(header: &Header, tensors: &BTreeMap<String, Tensor>) -> Option<Self> {
        let get = |name: &str| tensors.get(name);
        let f32s = |t: &Tensor| -> Vec<f32> {
            t.data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let u32s = |t: &Tensor| -> Vec<u32> {
            t.data
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect()
        };
        let mut states = Vec::new();
        for s in &header.states {
            let mut channels = Vec::new();
            for (c, &k) in s.components.iter().enumerate() {
                let base = format!("{}.c{c}", s.name);
                let textures = get(&format!("{base}.textures"))?;
                channels.push(LoadedChannel {
                    k: k as usize,
                    layers: (k as usize).div_ceil(4),
                    dtype: textures.dtype,
                    textures: textures.data.clone(),
                    abrdfs: get(&format!("{base}.abrdfs"))?.data.clone(),
                    singular_values: f32s(get(&format!("{base}.singular_values"))?),
                });
            }
            states.push(LoadedState {
                header: s.clone(),
                channels,
            });
        }
        states.sort_by_key(|s| s.header.kind != StateKind::Initial);
        let pairs = |v: Vec<f32>| v.chunks_exact(2).map(|p| [p[0], p[1]]).collect();
        let lookup = |g: &str| -> Option<LoadedLookup> {
            Some(LoadedLookup {
                indices: u32s(get(&format!("lookup.{g}.indices"))?),
                weights: f32s(get(&format!("lookup.{g}.weights"))?),
            })
        };
        Some(Self {
            header: header.clone(),
            states,
            views: pairs(f32s(get("grid.views")?)),
            lights: pairs(f32s(get("grid.lights")?)),
            view_lookup: lookup("views")?,
            light_lookup: lookup("lights")?,
            dye: None,
            recolour_mask: None,
        })
    }

    /// The loaded state called `name`.
    pub fn state(&self, name: &str) -> Option<&LoadedState> {
        self.states.iter().find(|s| s.header.name == name)
    }

    /// Decodes linear RGB of a loaded state at grid indices, as [`btf_core::dfmf::Dfmf`] does
    /// (the measured colour: no recolour).
    pub fn decode_rgb(
        &self,
        state: &LoadedState,
        view: usize,
        light: usize,
        texel: usize,
    ) -> Option<[f64; 3]> {
        self.measured_rgb(state, &btf_core::dfmf::Blend::grid(view, light), texel)
    }

    /// Linear RGB of a loaded state's `texel` blended by `blend` (`Blend::rgb`): the
    /// measured colour.
    pub fn measured_rgb(
        &self,
        state: &LoadedState,
        blend: &btf_core::dfmf::Blend,
        texel: usize,
    ) -> Option<[f64; 3]> {
        let rows = self.views.len() * self.lights.len();
        let texels = self.header.width as usize * self.header.height as usize;
        blend.rgb(self.header.colour_model, self.lights.len(), |ch, row| {
            state
                .channels
                .get(ch)
                .map_or(0.0, |c| c.decode(rows, row, texels, texel))
        })
    }

    /// Bytes the GPU would hold for the loaded states and tables.
    pub fn upload_bytes(&self) -> u64 {
        let states: usize = self
            .states
            .iter()
            .flat_map(|s| &s.channels)
            .map(|c| c.textures.len() + c.abrdfs.len())
            .sum();
        let lookups = (self.view_lookup.indices.len() + self.view_lookup.weights.len()) * 4
            + (self.light_lookup.indices.len() + self.light_lookup.weights.len()) * 4;
        (states + lookups) as u64
    }
}

impl MaterialFile {
    /// Opens a material and reads and checks its header; every size is checked against the
    /// file's length before anything is allocated.
    pub fn open(path: &Path) -> Result<Self, MaterialError> {
        let io = |source| MaterialError::Io {
            path: path.to_owned(),
            source,
        };
        btf_core::io::check_regular(path).map_err(io)?;
        let file = File::open(path).map_err(io)?;
        let file_len = file.metadata().map_err(io)?.len();
        let mut bytes_read = 0;
        let mut n_bytes = [0u8; 8];
        if file_len < 8 {
            return invalid(
                path,
                "header length",
                format!("the file has {file_len} bytes, fewer than the 8 of the length"),
            );
        }
        file.read_exact_at(&mut n_bytes, 0).map_err(io)?;
        bytes_read += 8;
        let n = u64::from_le_bytes(n_bytes);
        if n > MAX_HEADER_BYTES || n > file_len - 8 {
            return invalid(
                path,
                "header length",
                format!(
                    "{n} bytes, but the file holds {} after the length (and at most \
                     {MAX_HEADER_BYTES} are accepted)",
                    file_len - 8
                ),
            );
        }
        let mut json = vec![0u8; n as usize];
        file.read_exact_at(&mut json, 8).map_err(io)?;
        bytes_read += n;
        // safetensors' own parser checks that offsets are contiguous and match the shapes.
        let metadata: Metadata = serde_json::from_slice(&json)
            .map_err(|e| invalid::<()>(path, "safetensors header", e.to_string()).unwrap_err())?;
        let data_start = 8 + n;
        if data_start + metadata.data_len() as u64 != file_len {
            return invalid(
                path,
                "safetensors header",
                format!(
                    "the tensors need {} bytes after the header, the file holds {}",
                    metadata.data_len(),
                    file_len - data_start
                ),
            );
        }
        let Some(text) = metadata
            .metadata()
            .as_ref()
            .and_then(|m| m.get(METADATA_KEY))
        else {
            return invalid(
                path,
                "__metadata__",
                format!("no `{METADATA_KEY}` entry: not a btf material"),
            );
        };
        let header: Header = serde_json::from_str(text)
            .map_err(|e| invalid::<()>(path, METADATA_KEY, e.to_string()).unwrap_err())?;
        if header.format != FORMAT || header.version != VERSION {
            return invalid(
                path,
                "format",
                format!(
                    "{} v{}, expected {FORMAT} v{VERSION}",
                    header.format, header.version
                ),
            );
        }
        let tensors = metadata
            .tensors()
            .into_iter()
            .map(|(k, v)| (k, v.clone()))
            .collect();
        let me = Self {
            path: path.to_owned(),
            file,
            header,
            tensors,
            data_start,
            bytes_read,
        };
        me.check()?;
        Ok(me)
    }

    /// The header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Bytes read from the file so far (header included).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read
    }

    /// Every tensor's name and its size in bytes.
    pub fn tensor_sizes(&self) -> BTreeMap<String, u64> {
        self.tensors
            .iter()
            .map(|(k, v)| (k.clone(), (v.data_offsets.1 - v.data_offsets.0) as u64))
            .collect()
    }

    fn info(&self, name: &str) -> Result<&TensorInfo, MaterialError> {
        self.tensors
            .get(name)
            .ok_or_else(|| MaterialError::Invalid {
                path: self.path.clone(),
                field: name.to_owned(),
                message: "the tensor is missing".into(),
            })
    }

    fn expect(&self, name: &str, dtypes: &[Dtype], shape: &[usize]) -> Result<(), MaterialError> {
        let info = self.info(name)?;
        if !dtypes.contains(&info.dtype) || info.shape != shape {
            return invalid(
                &self.path,
                name,
                format!(
                    "{:?} {:?}, expected one of {dtypes:?} with shape {shape:?}",
                    info.dtype, info.shape
                ),
            );
        }
        Ok(())
    }

    /// The header's counts and codes within the ranges the web page's reader
    /// (web/material.js, from web/generated.js) holds to; a test runs both readers over the
    /// same files and expects the same answer.
    fn check_ranges(&self) -> Result<(), MaterialError> {
        let h = &self.header;
        for (field, value, max) in [
            ("n_views", h.n_views, MAX_DIRECTIONS),
            ("n_lights", h.n_lights, MAX_DIRECTIONS),
            (
                "lookup_resolution",
                h.lookup_resolution,
                MAX_LOOKUP_RESOLUTION,
            ),
        ] {
            if !(1..=max).contains(&value) {
                return invalid(&self.path, field, format!("{value}, expected 1 to {max}"));
            }
        }
        if !COLOUR_MODELS.contains(&h.colour_model) {
            return invalid(
                &self.path,
                "colour_model",
                format!(
                    "{}, expected 0 (RGB) or 11 (ln Y, U/Y, V/Y)",
                    h.colour_model
                ),
            );
        }
        if h.cosine_flag > 1 {
            return invalid(
                &self.path,
                "cosine_flag",
                format!("{}, expected 0 or 1", h.cosine_flag),
            );
        }
        Ok(())
    }

    fn check(&self) -> Result<(), MaterialError> {
        let h = &self.header;
        let (nv, nl) = (h.n_views as usize, h.n_lights as usize);
        if let Err((field, message)) = btf_core::dfmf::check_texture_size(h.width, h.height) {
            return invalid(&self.path, &field, message);
        }
        let (w, ht) = (h.width as usize, h.height as usize);
        let r = h.lookup_resolution as usize;
        self.check_ranges()?;
        if h.channel_names.len() != 3 {
            return invalid(
                &self.path,
                "channel_names",
                format!("{} channels, expected 3", h.channel_names.len()),
            );
        }
        self.expect("grid.views", &[Dtype::F32], &[nv, 2])?;
        self.expect("grid.lights", &[Dtype::F32], &[nl, 2])?;
        if let Some(d) = &h.dye {
            if !d.measured_albedo.iter().all(|x| x.is_finite() && *x >= 0.0) {
                return invalid(
                    &self.path,
                    "dye.measured_albedo",
                    format!(
                        "{:?}, expected three non-negative numbers",
                        d.measured_albedo
                    ),
                );
            }
            self.expect("dye.chroma", &[Dtype::F32], &[ht, w, 2])?;
            self.expect("dye.albedo", &[Dtype::F32], &[ht, w, 4])?;
        }
        if let Some(r) = &h.recolour {
            if h.dye.is_none() {
                return invalid(
                    &self.path,
                    "recolour",
                    "a recolour without the dye split (`dye`) it applies to".into(),
                );
            }
            let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite() && *x >= 0.0);
            if !finite(&r.to) || !finite(&r.factors) {
                return invalid(
                    &self.path,
                    "recolour",
                    format!(
                        "to {:?}, factors {:?}: expected finite, non-negative values",
                        r.to, r.factors
                    ),
                );
            }
            if r.masked {
                self.expect("recolour.mask", &[Dtype::F32], &[ht, w])?;
            }
        }
        for g in ["views", "lights"] {
            self.expect(&format!("lookup.{g}.indices"), &[Dtype::U32], &[r, r, 4])?;
            self.expect(&format!("lookup.{g}.weights"), &[Dtype::F32], &[r, r, 4])?;
        }
        let initial = h
            .states
            .iter()
            .filter(|s| s.kind == StateKind::Initial)
            .count();
        if initial != 1 {
            return invalid(
                &self.path,
                "states",
                format!("{initial} initial states, expected 1"),
            );
        }
        for (i, s) in h.states.iter().enumerate() {
            let field = |name: &str| format!("states[{i}].{name}");
            if s.name.is_empty()
                || !s
                    .name
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
            {
                return invalid(
                    &self.path,
                    &field("name"),
                    format!("{:?}, expected ASCII letters, digits, - and _", s.name),
                );
            }
            if s.components.len() != 3
                || !s
                    .components
                    .iter()
                    .all(|k| (1..=MAX_COMPONENTS).contains(k))
            {
                return invalid(
                    &self.path,
                    &field("components"),
                    format!(
                        "{:?}, expected three counts in 1..={MAX_COMPONENTS}",
                        s.components
                    ),
                );
            }
            let dtypes: Option<Vec<Dtype>> = s
                .dtypes
                .iter()
                .map(|d| FACTOR_DTYPES.into_iter().find(|f| format!("{f:?}") == *d))
                .collect();
            let Some(dtypes) = dtypes.filter(|d| d.len() == 3) else {
                return invalid(
                    &self.path,
                    &field("dtypes"),
                    format!(
                        "{:?}, expected three of {}",
                        s.dtypes,
                        FACTOR_DTYPES.map(|d| format!("{d:?}")).join(", ")
                    ),
                );
            };
            for (c, &k) in s.components.iter().enumerate() {
                let layers = (k as usize).div_ceil(4);
                let base = format!("{}.c{c}", s.name);
                let dt = [dtypes[c]];
                self.expect(&format!("{base}.textures"), &dt, &[layers, ht, w, 4])?;
                self.expect(&format!("{base}.abrdfs"), &dt, &[layers, nv, nl, 4])?;
                self.expect(
                    &format!("{base}.singular_values"),
                    &[Dtype::F32],
                    &[k as usize],
                )?;
            }
        }
        Ok(())
    }

    /// Every tensor of the file, read whole (to write a changed copy: `btf recolour`).
    pub fn read_tensors(&mut self) -> Result<BTreeMap<String, Tensor>, MaterialError> {
        let names: Vec<(String, Dtype, Vec<usize>)> = self
            .tensors
            .iter()
            .map(|(k, v)| (k.clone(), v.dtype, v.shape.clone()))
            .collect();
        let mut out = BTreeMap::new();
        for (name, dtype, shape) in names {
            let data = self.read_all(&name)?;
            out.insert(name, Tensor { dtype, shape, data });
        }
        Ok(out)
    }

    /// Reads `len` bytes of tensor `name` from its start.
    fn read_prefix(&mut self, name: &str, len: usize) -> Result<Vec<u8>, MaterialError> {
        let offset = self.data_start + self.info(name)?.data_offsets.0 as u64;
        let mut bytes = vec![0u8; len];
        self.file
            .read_exact_at(&mut bytes, offset)
            .map_err(|source| MaterialError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.bytes_read += len as u64;
        Ok(bytes)
    }

    fn read_all(&mut self, name: &str) -> Result<Vec<u8>, MaterialError> {
        let (a, b) = self.info(name)?.data_offsets;
        self.read_prefix(name, b - a)
    }

    fn read_f32(&mut self, name: &str) -> Result<Vec<f32>, MaterialError> {
        Ok(self
            .read_all(name)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    /// The dye split and a stored recolour's mask, when the file has them.
    fn load_dye(&mut self) -> Result<(Option<DyeMap>, Option<Vec<f32>>), MaterialError> {
        let h = self.header.clone();
        let (mut dye, mut recolour_mask) = (None, None);
        if h.dye.is_some() {
            let chroma = self.read_f32("dye.chroma")?;
            let albedo = self.read_f32("dye.albedo")?;
            if let Some(at) = chroma.iter().chain(&albedo).position(|v| !v.is_finite()) {
                return invalid(
                    &self.path,
                    "dye",
                    format!("value {at} of dye.chroma, dye.albedo is not finite"),
                );
            }
            dye = Some(DyeMap {
                width: h.width as usize,
                height: h.height as usize,
                chroma: chroma.chunks_exact(2).map(|p| [p[0], p[1]]).collect(),
                albedo: albedo
                    .chunks_exact(4)
                    .map(|p| [p[0], p[1], p[2], p[3]])
                    .collect(),
            });
            if h.recolour.as_ref().is_some_and(|r| r.masked) {
                let mask = self.read_f32("recolour.mask")?;
                if let Some(bad) = mask.iter().find(|m| !(0.0..=1.0).contains(*m)) {
                    return invalid(
                        &self.path,
                        "recolour.mask",
                        format!("weight {bad}, expected values in [0, 1]"),
                    );
                }
                recolour_mask = Some(mask);
            }
        }
        Ok((dye, recolour_mask))
    }

    /// Loads what `subset` asks for, reading nothing else.
    pub fn load(&mut self, subset: &Subset) -> Result<Material, MaterialError> {
        if let Some(names) = &subset.states
            && let Some(missing) = names
                .iter()
                .find(|n| !self.header.states.iter().any(|s| &s.name == *n))
        {
            return invalid(
                &self.path,
                "states",
                format!(
                    "the scene asks for state '{missing}'; the material has {:?}",
                    self.header
                        .states
                        .iter()
                        .map(|s| s.name.as_str())
                        .collect::<Vec<_>>()
                ),
            );
        }
        let mut wanted: Vec<StateHeader> = self
            .header
            .states
            .iter()
            .filter(|s| {
                s.kind == StateKind::Initial
                    || subset.states.as_ref().is_none_or(|n| n.contains(&s.name))
            })
            .cloned()
            .collect();
        wanted.sort_by_key(|s| s.kind != StateKind::Initial);
        let h = self.header.clone();
        let texels = h.width as usize * h.height as usize;
        let rows = h.n_views as usize * h.n_lights as usize;
        let mut states = Vec::with_capacity(wanted.len());
        for s in wanted {
            let mut channels = Vec::with_capacity(3);
            for (c, &k_all) in s.components.iter().enumerate() {
                let k = subset
                    .components
                    .map_or(k_all as usize, |limit| limit[c].min(k_all as usize));
                let layers = k.div_ceil(4);
                let base = format!("{}.c{c}", s.name);
                let dtype = self.info(&format!("{base}.textures"))?.dtype;
                let size = element_size(dtype);
                let mut textures =
                    self.read_prefix(&format!("{base}.textures"), layers * texels * 4 * size)?;
                let mut abrdfs =
                    self.read_prefix(&format!("{base}.abrdfs"), layers * rows * 4 * size)?;
                // A prefix of components that ends inside a layer: zero the lanes past k so
                // that a shader summing whole layers adds nothing for them.
                if !k.is_multiple_of(4) {
                    for (bytes, n) in [(&mut textures, texels), (&mut abrdfs, rows)] {
                        let last = &mut bytes[(layers - 1) * n * 4 * size..];
                        for item in last.chunks_exact_mut(4 * size) {
                            item[(k % 4) * size..].fill(0);
                        }
                    }
                }
                for (what, bytes) in [("textures", &textures), ("abrdfs", &abrdfs)] {
                    if let Some(at) = first_non_finite(bytes, dtype) {
                        return invalid(
                            &self.path,
                            &format!("{base}.{what}"),
                            format!("value {at} is not finite; merge never writes one"),
                        );
                    }
                }
                let singular_values = self
                    .read_prefix(&format!("{base}.singular_values"), 4 * k)?
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                channels.push(LoadedChannel {
                    k,
                    layers,
                    dtype,
                    textures,
                    abrdfs,
                    singular_values,
                });
            }
            states.push(LoadedState {
                header: s,
                channels,
            });
        }
        let pairs = |v: Vec<f32>| v.chunks_exact(2).map(|p| [p[0], p[1]]).collect();
        let views = pairs(self.read_f32("grid.views")?);
        let lights = pairs(self.read_f32("grid.lights")?);
        let mut lookup = |g: &str| -> Result<LoadedLookup, MaterialError> {
            Ok(LoadedLookup {
                indices: self
                    .read_all(&format!("lookup.{g}.indices"))?
                    .chunks_exact(4)
                    .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
                weights: self.read_f32(&format!("lookup.{g}.weights"))?,
            })
        };
        let view_lookup = lookup("views")?;
        let light_lookup = lookup("lights")?;
        for (g, table, n) in [
            ("views", &view_lookup, h.n_views),
            ("lights", &light_lookup, h.n_lights),
        ] {
            if let Some(bad) = table.indices.iter().find(|&&i| i >= n) {
                return invalid(
                    &self.path,
                    &format!("lookup.{g}.indices"),
                    format!("index {bad} for {n} directions"),
                );
            }
            if let Some(bad) = table.weights.iter().find(|w| !(0.0..=1.0).contains(*w)) {
                return invalid(
                    &self.path,
                    &format!("lookup.{g}.weights"),
                    format!("weight {bad}, expected values in [0, 1]"),
                );
            }
        }
        let (dye, recolour_mask) = if subset.dye {
            self.load_dye()?
        } else {
            (None, None)
        };
        Ok(Material {
            header: h,
            states,
            views,
            lights,
            view_lookup,
            light_lookup,
            dye,
            recolour_mask,
        })
    }
}
