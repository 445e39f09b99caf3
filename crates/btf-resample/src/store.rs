//! The resampled store: one state's ABRDFs on the angular grid, in colour model 11, laid
//! out so that the compressor can stream it in texel ranges without loading it whole.
//!
//! Layout (little-endian), specified in `docs/resampled-format.md`:
//!
//! ```text
//! [8]  magic "BTFRSMP1"
//! [8]  u64 header length in bytes
//! [..] header, UTF-8 TOML (StoreHeader), zero-padded to `coverage_offset`
//! [..] coverage: per texel 4 x f32 (measured, partial, nearest-filled, empty fractions)
//! [..] optional texel table at `texel_table.offset`: per texel, one f32 per name in
//!      `texel_table.columns` (the fit prior's parameters, the held-out choice and the view
//!      rings that took the prior)
//! [..] zero padding to `data_offset` (a multiple of 4096)
//! [..] data: per texel (row-major), per channel (c0, c1, c2), per angle (light + view x
//!      n_lights): f32
//! ```
//!
//! A "tile" is any run of consecutive texels: texel `t` starts at
//! `data_offset + t * 3 * n_angles * 4`, so a reader seeks straight to it. Every size is
//! checked against the file length before anything is allocated.
//!
//! A partial store holds a band of texel rows (`texel_rows = [start, end]` in its header:
//! one machine's share of a state); [`StoreSet`] reads the bands of one state as the whole
//! store they make together.

use btf_core::dir::Spherical;
use btf_core::grid::AngularGrid;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::ops::Range;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// The file signature.
pub const MAGIC: &[u8; 8] = b"BTFRSMP1";
/// The format version this crate writes and reads.
pub const VERSION: u32 = 1;
/// Largest header a reader accepts.
const MAX_HEADER: u64 = 16 << 20;
const ALIGN: u64 = 4096;

/// Counts of what the resampler measured, masked and filled.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Coverage {
    /// Image samples considered: texels x images.
    pub samples: u64,
    /// Samples masked for a NaN or infinite pixel in their bilinear footprint.
    pub masked_non_finite: u64,
    /// Samples masked for a saturated pixel in their footprint.
    pub masked_saturated: u64,
    /// Samples whose texel projects outside the image (or behind the camera).
    pub masked_outside: u64,
    /// Samples whose pixel footprint reaches past the sample's edge (background mixed in).
    pub masked_edge: u64,
    /// Samples from images skipped as missing or unreadable (`--skip-missing`).
    pub masked_skipped: u64,
    /// Samples whose camera or LED the texel does not see: behind its tangent plane, or
    /// hidden by the sample's relief (captures with a height map only).
    #[serde(default)]
    pub masked_occluded: u64,
    /// Target (texel, view, light) values: texels x views x lights.
    pub targets: u64,
    /// Targets interpolated from measured samples on every side.
    pub measured: u64,
    /// Targets blended with renormalized weights ("partial"): some weighted vertices were
    /// masked, or the target lies beyond the hull of the measured directions.
    pub partial: u64,
    /// Targets with no valid interpolation, filled from the nearest measured view.
    pub filled_nearest: u64,
    /// Targets with no valid sample for their light at any view, set to zero.
    pub empty: u64,
}

impl Coverage {
    /// Adds another count into this one.
    pub fn add(&mut self, o: &Coverage) {
        self.samples += o.samples;
        self.masked_non_finite += o.masked_non_finite;
        self.masked_saturated += o.masked_saturated;
        self.masked_outside += o.masked_outside;
        self.masked_edge += o.masked_edge;
        self.masked_skipped += o.masked_skipped;
        self.masked_occluded += o.masked_occluded;
        self.targets += o.targets;
        self.measured += o.measured;
        self.partial += o.partial;
        self.filled_nearest += o.filled_nearest;
        self.empty += o.empty;
    }
}

/// The store's header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoreHeader {
    /// Always "btf-resampled".
    pub format: String,
    /// Format version.
    pub version: u32,
    /// Fibre state name.
    pub state: String,
    /// Angular grid name.
    pub grid: String,
    /// The grid's directions, [theta, phi] in degrees; the same grid serves views and lights.
    pub grid_directions_deg: Vec<[f64; 2]>,
    /// Texel resolution [W, H] of the whole sample.
    pub resolution: [u32; 2],
    /// The rows `[start, end)` a partial store holds (absent: every row).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texel_rows: Option<[u32; 2]>,
    /// Sample size in mm.
    pub size_mm: [f64; 2],
    /// Colour model of the values (11: ln(Y + eps), U / (Y + eps), V / (Y + eps)).
    pub colour_model: i32,
    /// The colour model's eps.
    pub colour_eps: f64,
    /// Value type of the data: "f32le".
    pub value_type: String,
    /// Byte offset of the coverage table.
    pub coverage_offset: u64,
    /// Byte offset of the data.
    pub data_offset: u64,
    /// Where the data came from.
    pub provenance: BTreeMap<String, String>,
    /// What was measured, masked and filled.
    pub coverage: Coverage,
    /// Per-texel values beside the ABRDFs (absent in stores without them, and in every
    /// store written before them): the fit prior's parameters and the held-out choice.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texel_table: Option<TexelTable>,
}

/// Where the optional per-texel table lies and what its columns are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TexelTable {
    /// Byte offset of the table (the writer sets it).
    pub offset: u64,
    /// One name per f32 of a texel's row (`docs/resampled-format.md`).
    pub columns: Vec<String>,
}

/// At most this many columns in a texel table.
const MAX_TABLE_COLUMNS: usize = 256;

impl StoreHeader {
    /// The header of a whole store of `state` on `grid`, `resolution` texels of a sample
    /// `size_mm` across, values in colour model 11 as f32; no provenance, coverage or offsets
    /// yet (the writer fills in the offsets, [`StoreWriter::finish`] the coverage).
    pub fn new(state: &str, grid: &AngularGrid, resolution: [u32; 2], size_mm: [f64; 2]) -> Self {
        Self {
            format: "btf-resampled".into(),
            version: VERSION,
            state: state.into(),
            grid: grid.name().into(),
            grid_directions_deg: grid
                .directions()
                .iter()
                .map(|d| [d.theta_deg(), d.phi_deg()])
                .collect(),
            resolution,
            texel_rows: None,
            size_mm,
            colour_model: 11,
            colour_eps: btf_core::colour::MODEL11_EPS,
            value_type: "f32le".into(),
            coverage_offset: 0,
            data_offset: 0,
            texel_table: None,
            provenance: BTreeMap::new(),
            coverage: Coverage::default(),
        }
    }

    /// Number of texels in the store (those of its rows).
    pub fn n_texels(&self) -> usize {
        self.resolution[0] as usize * self.rows().len()
    }

    /// The texel rows the store holds.
    pub fn rows(&self) -> Range<u32> {
        match self.texel_rows {
            Some([a, b]) => a..b,
            None => 0..self.resolution[1],
        }
    }

    /// Whether the store holds every row of the sample.
    pub fn is_whole(&self) -> bool {
        self.rows() == (0..self.resolution[1])
    }

    /// Number of grid directions (views = lights).
    pub fn n_dirs(&self) -> usize {
        self.grid_directions_deg.len()
    }

    /// Number of (view, light) angles per texel and channel.
    pub fn n_angles(&self) -> usize {
        self.n_dirs() * self.n_dirs()
    }

    /// f32 values per texel (3 channels x angles).
    pub fn values_per_texel(&self) -> usize {
        3 * self.n_angles()
    }

    /// The angular grid.
    pub fn angular_grid(&self) -> Result<AngularGrid, btf_core::grid::GridError> {
        let dirs = self
            .grid_directions_deg
            .iter()
            .map(|&[t, p]| Spherical::from_degrees(t, p))
            .collect();
        AngularGrid::from_directions(&self.grid, dirs)
    }
}

/// Why a store could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// An I/O error.
    #[error("'{path}': {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The file is not a valid store.
    #[error("'{path}' is not a valid resampled store: field `{field}`: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The offending field.
        field: String,
        /// What is wrong and what was expected.
        message: String,
    },
}

fn round_up(x: u64) -> u64 {
    x.div_ceil(ALIGN) * ALIGN
}

/// Writes a store sequentially, texel by texel, to a temporary file that becomes `path`
/// only in [`StoreWriter::finish`].
pub struct StoreWriter {
    path: PathBuf,
    /// The locked temporary the store is written to; removed on drop unless renamed.
    tmp: Option<btf_core::io::Temporary>,
    file: Option<std::io::BufWriter<File>>,
    header: StoreHeader,
    texels_written: usize,
}

impl StoreWriter {
    /// Creates the temporary file and reserves room for the header and the coverage table.
    pub fn create(path: &Path, mut header: StoreHeader) -> Result<Self, StoreError> {
        let io = |source| StoreError::Io {
            path: path.to_owned(),
            source,
        };
        // Reserve the header at its longest: every count at its widest value.
        let mut widest = header.clone();
        let big = u64::MAX;
        widest.coverage = Coverage {
            samples: big,
            masked_non_finite: big,
            masked_saturated: big,
            masked_outside: big,
            masked_edge: big,
            masked_skipped: big,
            masked_occluded: big,
            targets: big,
            measured: big,
            partial: big,
            filled_nearest: big,
            empty: big,
        };
        widest.coverage_offset = big;
        widest.data_offset = big;
        if let Some(t) = &mut widest.texel_table {
            t.offset = big;
        }
        let reserved = toml::to_string(&widest).expect("a header serializes").len() as u64;
        header.coverage_offset = round_up(16 + reserved);
        let mut end = header.coverage_offset + 16 * header.n_texels() as u64;
        if let Some(t) = &mut header.texel_table {
            t.offset = end;
            end += 4 * (t.columns.len() * header.n_texels()) as u64;
        }
        header.data_offset = round_up(end);
        let (tmp, file) = btf_core::io::Temporary::for_target(path).map_err(io)?;
        let mut file = std::io::BufWriter::with_capacity(1 << 20, file);
        let zeros = vec![0u8; header.data_offset as usize];
        file.write_all(&zeros).map_err(io)?;
        Ok(Self {
            path: path.to_owned(),
            tmp: Some(tmp),
            file: Some(file),
            header,
            texels_written: 0,
        })
    }

    /// Appends the values of the next texels (a multiple of `values_per_texel`).
    pub fn write_texels(&mut self, values: &[f32]) -> Result<(), StoreError> {
        let per = self.header.values_per_texel();
        assert_eq!(values.len() % per, 0, "whole texels only");
        let file = self.file.as_mut().expect("open until finish");
        // Converted through a small buffer: a tile's bytes are never held twice.
        let mut bytes = Vec::with_capacity(16 << 10);
        for chunk in values.chunks(4 << 10) {
            bytes.clear();
            chunk
                .iter()
                .for_each(|v| bytes.extend_from_slice(&v.to_le_bytes()));
            file.write_all(&bytes).map_err(|source| StoreError::Io {
                path: self.path.clone(),
                source,
            })?;
        }
        self.texels_written += values.len() / per;
        Ok(())
    }

    /// Writes header and coverage, flushes, and renames the file into place.
    pub fn finish(
        self,
        coverage: Coverage,
        per_texel: &[[f32; 4]],
    ) -> Result<StoreHeader, StoreError> {
        self.finish_with_table(coverage, per_texel, &[])
    }

    /// [`StoreWriter::finish`] for a header with a texel table: `table` holds its rows
    /// (texel-major, one value per column).
    pub fn finish_with_table(
        mut self,
        coverage: Coverage,
        per_texel: &[[f32; 4]],
        table: &[f32],
    ) -> Result<StoreHeader, StoreError> {
        let columns = self
            .header
            .texel_table
            .as_ref()
            .map_or(0, |t| t.columns.len());
        assert_eq!(
            table.len(),
            columns * self.header.n_texels(),
            "one row per texel"
        );
        assert_eq!(
            self.texels_written,
            self.header.n_texels(),
            "every texel written"
        );
        assert_eq!(per_texel.len(), self.header.n_texels());
        let target = self.path.clone();
        let io = |source| StoreError::Io {
            path: target.clone(),
            source,
        };
        self.header.coverage = coverage;
        let text = toml::to_string(&self.header).expect("a header serializes");
        assert!(
            16 + text.len() as u64 <= self.header.coverage_offset,
            "header fits its reservation"
        );
        let mut file = self.file.take().expect("open until finish");
        file.flush().map_err(io)?;
        let mut file = file.into_inner().map_err(|e| io(e.into_error()))?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(MAGIC).map_err(io)?;
        file.write_all(&(text.len() as u64).to_le_bytes())
            .map_err(io)?;
        file.write_all(text.as_bytes()).map_err(io)?;
        let mut cov = Vec::with_capacity(per_texel.len() * 16);
        for v in per_texel.iter().flatten() {
            cov.extend_from_slice(&v.to_le_bytes());
        }
        file.write_all_at(&cov, self.header.coverage_offset)
            .map_err(io)?;
        if let Some(t) = &self.header.texel_table {
            let bytes: Vec<u8> = table.iter().flat_map(|v| v.to_le_bytes()).collect();
            file.write_all_at(&bytes, t.offset).map_err(io)?;
        }
        file.sync_data().map_err(io)?;
        // Renamed while the handle (and its lock) is still open; a failure removes the
        // half-written file as the temporary drops, so it is never mistaken for a result.
        let tmp = self.tmp.take().expect("open until finish");
        tmp.persist(&self.path).map_err(io)?;
        drop(file);
        Ok(self.header.clone())
    }
}

/// Random access to a store.
pub struct StoreReader {
    path: PathBuf,
    file: File,
    header: StoreHeader,
}

impl StoreReader {
    /// Opens a store and checks every size against the file length.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let io = |source| StoreError::Io {
            path: path.to_owned(),
            source,
        };
        let invalid = |field: &str, message: String| StoreError::Invalid {
            path: path.to_owned(),
            field: field.into(),
            message,
        };
        let mut file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let mut head = [0u8; 16];
        if len < 16 {
            return Err(invalid(
                "magic",
                format!("the file has {len} bytes, a store has at least 16"),
            ));
        }
        file.read_exact(&mut head).map_err(io)?;
        if &head[..8] != MAGIC {
            return Err(invalid(
                "magic",
                format!("expected {:?}", std::str::from_utf8(MAGIC).unwrap()),
            ));
        }
        let header_len = u64::from_le_bytes(head[8..16].try_into().unwrap());
        if header_len > MAX_HEADER || 16 + header_len > len {
            return Err(invalid(
                "header length",
                format!("{header_len} bytes does not fit a {len}-byte file"),
            ));
        }
        let mut text = vec![0u8; header_len as usize];
        file.read_exact(&mut text).map_err(io)?;
        let text = String::from_utf8(text).map_err(|_| invalid("header", "is not UTF-8".into()))?;
        let header: StoreHeader =
            toml::from_str(&text).map_err(|e| invalid("header", e.to_string()))?;
        if header.format != "btf-resampled" || header.version != VERSION {
            return Err(invalid(
                "version",
                format!(
                    "{} v{}, expected btf-resampled v{VERSION}",
                    header.format, header.version
                ),
            ));
        }
        if let Some([a, b]) = header.texel_rows
            && !(a < b && b <= header.resolution[1])
        {
            return Err(invalid(
                "texel_rows",
                format!(
                    "[{a}, {b}]: expected start < end <= {} (the sample's rows)",
                    header.resolution[1]
                ),
            ));
        }
        if header.value_type != "f32le" || header.colour_model != 11 {
            return Err(invalid(
                "value_type",
                format!(
                    "{} / model {}, expected f32le / 11",
                    header.value_type, header.colour_model
                ),
            ));
        }
        let data_bytes = (header.n_texels() as u128) * (header.values_per_texel() as u128) * 4;
        let mut coverage_end = header.coverage_offset as u128 + 16 * header.n_texels() as u128;
        if let Some(t) = &header.texel_table {
            let table_end =
                t.offset as u128 + 4 * t.columns.len() as u128 * header.n_texels() as u128;
            if t.columns.is_empty()
                || t.columns.len() > MAX_TABLE_COLUMNS
                || (t.offset as u128) < coverage_end
                || table_end > header.data_offset as u128
            {
                return Err(invalid(
                    "texel_table",
                    format!(
                        "{} columns at offset {}: expected 1 to {MAX_TABLE_COLUMNS} columns \
                         between the coverage table (ends at {coverage_end}) and the data \
                         (offset {})",
                        t.columns.len(),
                        t.offset,
                        header.data_offset
                    ),
                ));
            }
            coverage_end = table_end;
        }
        if header.coverage_offset < 16 + header_len
            || coverage_end > header.data_offset as u128
            || header.data_offset as u128 + data_bytes != len as u128
        {
            return Err(invalid(
                "data_offset",
                format!(
                    "{} texels x {} values need {} bytes after offset {}, the file has {len}",
                    header.n_texels(),
                    header.values_per_texel(),
                    data_bytes,
                    header.data_offset
                ),
            ));
        }
        Ok(Self {
            path: path.to_owned(),
            file,
            header,
        })
    }

    /// The header.
    pub fn header(&self) -> &StoreHeader {
        &self.header
    }

    /// Reads `out.len() / values_per_texel` texels starting at texel `first`.
    pub fn read_texels(&self, first: usize, out: &mut [f32]) -> Result<(), StoreError> {
        let per = self.header.values_per_texel();
        assert_eq!(out.len() % per, 0, "whole texels only");
        assert!(
            first + out.len() / per <= self.header.n_texels(),
            "texel range inside the store"
        );
        // Straight into the caller's buffer: no temporary (a fresh 70 MB one per compression
        // tile cost page faults and a second copy), then little-endian to native in place (a
        // no-op the compiler removes on little-endian machines).
        let offset = self.header.data_offset + (first * per * 4) as u64;
        self.file
            .read_exact_at(bytemuck::cast_slice_mut(out), offset)
            .map_err(|source| StoreError::Io {
                path: self.path.clone(),
                source,
            })?;
        for v in out.iter_mut() {
            *v = f32::from_bits(u32::from_le(v.to_bits()));
        }
        Ok(())
    }

    /// The texel table's rows (texel-major), `None` in a store without one.
    pub fn texel_table(&self) -> Result<Option<Vec<f32>>, StoreError> {
        let Some(t) = &self.header.texel_table else {
            return Ok(None);
        };
        let mut bytes = vec![0u8; 4 * t.columns.len() * self.header.n_texels()];
        self.file
            .read_exact_at(&mut bytes, t.offset)
            .map_err(|source| StoreError::Io {
                path: self.path.clone(),
                source,
            })?;
        Ok(Some(
            bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
        ))
    }

    /// Per-texel coverage fractions (measured, partial, nearest-filled, empty).
    pub fn coverage(&self) -> Result<Vec<[f32; 4]>, StoreError> {
        let n = self.header.n_texels();
        let mut bytes = vec![0u8; n * 16];
        self.file
            .read_exact_at(&mut bytes, self.header.coverage_offset)
            .map_err(|source| StoreError::Io {
                path: self.path.clone(),
                source,
            })?;
        Ok(bytes
            .chunks_exact(16)
            .map(|c| {
                std::array::from_fn(|k| f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap()))
            })
            .collect())
    }
}

/// The bands of one state read as one store: texel `t` of the set is texel `t` of the
/// whole sample, read from the band that holds it. A single whole store is a set of one.
pub struct StoreSet {
    parts: Vec<StoreReader>,
    header: StoreHeader,
}

impl StoreSet {
    /// Opens the stores at `paths` (in any order) and checks that they are bands of one
    /// state that tile its rows without gaps or overlaps.
    pub fn open(paths: &[PathBuf]) -> Result<Self, StoreError> {
        let mut parts = paths
            .iter()
            .map(|p| StoreReader::open(p))
            .collect::<Result<Vec<_>, _>>()?;
        let Some(first) = parts.first() else {
            return Err(StoreError::Invalid {
                path: PathBuf::new(),
                field: "stores".into(),
                message: "no store given".into(),
            });
        };
        let invalid = |r: &StoreReader, field: &str, message: String| StoreError::Invalid {
            path: r.path.clone(),
            field: field.into(),
            message,
        };
        let reference = first.header.clone();
        let fields = |h: &StoreHeader| {
            (
                h.state.clone(),
                h.grid.clone(),
                h.grid_directions_deg.clone(),
                h.resolution,
                h.size_mm,
                h.colour_eps.to_bits(),
                h.provenance.get("resampled_from").cloned(),
                h.provenance.get("interpolation").cloned(),
            )
        };
        for r in &parts[1..] {
            if fields(&r.header) != fields(&reference) {
                return Err(invalid(
                    r,
                    "state",
                    format!(
                        "is not a band of the same state as '{}' (state, grid, resolution, size,                          colour eps, source manifest and interpolation must all agree)",
                        first.path.display()
                    ),
                ));
            }
        }
        parts.sort_by_key(|r| r.header.rows().start);
        let mut next = 0;
        for r in &parts {
            let rows = r.header.rows();
            if rows.start != next {
                return Err(invalid(
                    r,
                    "texel_rows",
                    format!(
                        "rows {}..{} where rows from {next} were expected: the stores must tile                          rows 0..{} without gaps or overlaps",
                        rows.start, rows.end, reference.resolution[1]
                    ),
                ));
            }
            next = rows.end;
        }
        if next != reference.resolution[1] {
            let last = parts.last().expect("at least one");
            return Err(invalid(
                last,
                "texel_rows",
                format!(
                    "the stores end at row {next}; the sample has {} rows: give every band",
                    reference.resolution[1]
                ),
            ));
        }
        let mut header = reference;
        header.texel_rows = None;
        header.coverage = Coverage::default();
        for r in &parts {
            header.coverage.add(&r.header.coverage);
        }
        if parts.len() > 1 {
            let bands: Vec<String> = parts
                .iter()
                .map(|r| {
                    let rows = r.header.rows();
                    format!(
                        "rows {}..{} from '{}'",
                        rows.start,
                        rows.end,
                        r.path.display()
                    )
                })
                .collect();
            header.provenance.insert("bands".into(), bands.join(", "));
        }
        Ok(Self { parts, header })
    }

    /// The header of the whole store (coverage summed over the bands).
    pub fn header(&self) -> &StoreHeader {
        &self.header
    }

    /// The stores, in row order.
    pub fn parts(&self) -> &[StoreReader] {
        &self.parts
    }

    /// Reads `out.len() / values_per_texel` texels starting at texel `first`, across bands.
    pub fn read_texels(&self, first: usize, out: &mut [f32]) -> Result<(), StoreError> {
        let per = self.header.values_per_texel();
        let w = self.header.resolution[0] as usize;
        let mut texel = first;
        let mut out = out;
        for part in &self.parts {
            let rows = part.header.rows();
            let (start, end) = (rows.start as usize * w, rows.end as usize * w);
            if out.is_empty() {
                break;
            }
            if texel >= end {
                continue;
            }
            let n = (end - texel).min(out.len() / per);
            let (head, rest) = out.split_at_mut(n * per);
            part.read_texels(texel - start, head)?;
            out = rest;
            texel += n;
        }
        assert!(out.is_empty(), "texel range inside the store");
        Ok(())
    }

    /// Per-texel coverage fractions of the whole store.
    pub fn coverage(&self) -> Result<Vec<[f32; 4]>, StoreError> {
        let mut all = Vec::with_capacity(self.header.n_texels());
        for p in &self.parts {
            all.extend(p.coverage()?);
        }
        Ok(all)
    }

    /// The texel table of the whole store, `None` unless every band has one (with the
    /// same columns).
    pub fn texel_table(&self) -> Result<Option<Vec<f32>>, StoreError> {
        let columns = self
            .parts
            .first()
            .and_then(|p| p.header.texel_table.clone());
        let mut all = Vec::new();
        for p in &self.parts {
            match (p.texel_table()?, &p.header.texel_table) {
                (Some(rows), Some(t))
                    if Some(t.columns.clone()) == columns.as_ref().map(|c| c.columns.clone()) =>
                {
                    all.extend(rows)
                }
                _ => return Ok(None),
            }
        }
        Ok(Some(all))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> StoreHeader {
        let grid = AngularGrid::from_rings(
            "tiny",
            &[
                btf_core::grid::Ring::new(0.0, 1, 0.0),
                btf_core::grid::Ring::new(45.0, 3, 0.0),
            ],
        )
        .unwrap();
        StoreHeader::new("s", &grid, [3, 2], [3.0, 2.0])
    }

    #[test]
    fn round_trip_and_random_access() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.resampled");
        let mut w = StoreWriter::create(&path, header()).unwrap();
        let per = 3 * 16;
        let values: Vec<f32> = (0..6 * per).map(|i| i as f32 * 0.5 - 7.0).collect();
        w.write_texels(&values[..2 * per]).unwrap();
        w.write_texels(&values[2 * per..]).unwrap();
        assert!(!path.exists(), "nothing at the final name before finish");
        let cov = Coverage {
            targets: 96,
            measured: 90,
            empty: 6,
            ..Default::default()
        };
        let fractions = vec![[1.0, 0.0, 0.0, 0.0]; 6];
        w.finish(cov.clone(), &fractions).unwrap();
        let r = StoreReader::open(&path).unwrap();
        assert_eq!(r.header().coverage, cov);
        assert_eq!(r.header().angular_grid().unwrap().len(), 4);
        let mut out = vec![0.0; 2 * per];
        r.read_texels(3, &mut out).unwrap();
        assert_eq!(out, values[3 * per..5 * per]);
        assert_eq!(r.coverage().unwrap(), fractions);
        assert_eq!(r.header().data_offset % ALIGN, 0);
    }

    #[test]
    fn bands_read_as_the_whole_store_and_incomplete_sets_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let per = 3 * 16;
        let values: Vec<f32> = (0..6 * per).map(|i| i as f32).collect();
        let write = |name: &str, rows: Option<[u32; 2]>, texels: std::ops::Range<usize>| {
            let path = dir.path().join(name);
            let mut h = header();
            h.texel_rows = rows;
            let mut w = StoreWriter::create(&path, h).unwrap();
            w.write_texels(&values[texels.start * per..texels.end * per])
                .unwrap();
            let cov = Coverage {
                targets: 16 * texels.len() as u64,
                ..Default::default()
            };
            w.finish(cov, &vec![[1.0, 0.0, 0.0, 0.0]; texels.len()])
                .unwrap();
            path
        };
        let whole = write("whole.resampled", None, 0..6);
        let top = write("top.resampled", Some([0, 1]), 0..3);
        let bottom = write("bottom.resampled", Some([1, 2]), 3..6);
        let set = StoreSet::open(&[bottom.clone(), top.clone()]).unwrap();
        let one = StoreSet::open(std::slice::from_ref(&whole)).unwrap();
        assert_eq!(set.header().coverage, one.header().coverage);
        assert_eq!(set.header().n_texels(), 6);
        let mut out = vec![0.0; 4 * per];
        set.read_texels(1, &mut out).unwrap();
        assert_eq!(out, values[per..5 * per], "a read across the band boundary");
        assert_eq!(set.coverage().unwrap().len(), 6);
        let e = StoreSet::open(std::slice::from_ref(&top))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("texel_rows") && e.contains("give every band"),
            "{e}"
        );
        let e = StoreSet::open(&[top.clone(), whole.clone()])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("texel_rows") && e.contains("overlaps"), "{e}");
    }

    #[test]
    fn unfinished_writers_leave_nothing_and_corrupt_files_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.resampled");
        {
            let mut w = StoreWriter::create(&path, header()).unwrap();
            w.write_texels(&[0.0; 48]).unwrap();
        } // dropped mid-way, as when a run fails
        assert!(!path.exists());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "no temporary left"
        );

        let mut w = StoreWriter::create(&path, header()).unwrap();
        w.write_texels(&[1.0; 6 * 48]).unwrap();
        w.finish(Coverage::default(), &[[1.0, 0.0, 0.0, 0.0]; 6])
            .unwrap();
        let good = std::fs::read(&path).unwrap();
        let check = |bytes: &[u8], field: &str| {
            std::fs::write(&path, bytes).unwrap();
            let e = StoreReader::open(&path)
                .err()
                .expect("rejected")
                .to_string();
            assert!(e.contains(field) && e.contains("s.resampled"), "{e}");
        };
        check(&good[..good.len() - 4], "data_offset");
        check(b"BTFRSMP2xxxxxxxxxxxx", "magic");
        let mut huge = good.clone();
        huge[8..16].copy_from_slice(&u64::MAX.to_le_bytes());
        check(&huge, "header length");
        check(&good[..10], "magic");
    }
}
