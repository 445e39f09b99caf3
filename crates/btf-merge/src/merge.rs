//! Merging per-state DFMF files into one material: checks that the states fit together,
//! packs their factors for the GPU and precomputes the direction lookup.

use crate::description::{MaterialDescription, StateKind};
use crate::format::{self, Header, LOOKUP_RESOLUTION, MaterialError, StateHeader, Tensor};
use crate::state_table::{Selection, StateTable, Symmetry, wrap_pi};
use btf_core::dfmf::Dfmf;
use btf_core::dir::unit_vectors as dirs;
use btf_core::interp::DirectionTriangulation;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why states could not be merged.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// A state's file could not be read or parsed.
    #[error("'{path}': {message}")]
    Input {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// Two states disagree on a field that must be shared.
    #[error("'{first}' and '{second}' differ in field `{field}`: {a} against {b}")]
    Mismatch {
        /// The reference state's file.
        first: PathBuf,
        /// The disagreeing state's file.
        second: PathBuf,
        /// The field.
        field: String,
        /// Its value in the first.
        a: String,
        /// Its value in the second.
        b: String,
    },
    /// A state cannot be used as described.
    #[error("'{path}': field `{field}`: {message}")]
    State {
        /// The state's file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// The output could not be written.
    #[error(transparent)]
    Output(#[from] MaterialError),
}

/// One state's input.
#[derive(Clone, Debug)]
pub struct StateInput {
    /// Its DFMF file (for messages and provenance).
    pub path: PathBuf,
    /// The file's content.
    pub dfmf: Dfmf,
}

/// Where the DFMF file of state `index` is: its `dfmf` field relative to the config's
/// folder, else `<inputs>/<name>.btf`.
pub fn state_path(
    description: &MaterialDescription,
    config: &Path,
    inputs: &Path,
    index: usize,
) -> PathBuf {
    let s = &description.states[index];
    match &s.dfmf {
        Some(p) => config.parent().unwrap_or(Path::new(".")).join(p),
        None => inputs.join(format!("{}.btf", s.name)),
    }
}

/// Reads a DFMF file with an error that names it.
pub fn read_dfmf(path: &Path) -> Result<Dfmf, MergeError> {
    let input = |message: String| MergeError::Input {
        path: path.to_owned(),
        message,
    };
    let bytes = btf_core::io::read_regular(path).map_err(|e| input(e.to_string()))?;
    Dfmf::parse(&bytes).map_err(|e| input(e.to_string()))
}

/// The precomputed barycentric lookup of a direction list, as `(indices, weights)`.
fn lookup_tensors(list: &[[f32; 2]], path: &Path) -> Result<(Tensor, Tensor), MergeError> {
    let tri = DirectionTriangulation::new(&dirs(list)).map_err(|e| MergeError::State {
        path: path.to_owned(),
        field: "directions".into(),
        message: e.to_string(),
    })?;
    let table = tri.lookup_table(LOOKUP_RESOLUTION);
    let mut indices = Vec::with_capacity(table.len() * 4);
    let mut weights = Vec::with_capacity(table.len() * 4);
    for b in &table {
        indices.extend_from_slice(&[b.indices[0], b.indices[1], b.indices[2], 0]);
        weights.extend(b.weights.iter().map(|&w| w as f32));
        weights.push(0.0);
    }
    let shape = vec![LOOKUP_RESOLUTION, LOOKUP_RESOLUTION, 4];
    Ok((
        Tensor::u32(shape.clone(), &indices),
        Tensor::f32(shape, &weights),
    ))
}

fn mismatch(a: &StateInput, b: &StateInput, field: &str, x: String, y: String) -> MergeError {
    MergeError::Mismatch {
        first: a.path.clone(),
        second: b.path.clone(),
        field: field.into(),
        a: x,
        b: y,
    }
}

/// Checks that `b` shares resolution, grid and colour model with `a`.
fn check_compatible(a: &StateInput, b: &StateInput) -> Result<(), MergeError> {
    let (x, y) = (&a.dfmf, &b.dfmf);
    let pairs = [
        (
            "resolution",
            format!("{}x{}", x.width, x.height),
            format!("{}x{}", y.width, y.height),
        ),
        (
            "views",
            format!("{} directions", x.views.len()),
            format!("{} directions", y.views.len()),
        ),
        (
            "lights",
            format!("{} directions", x.lights.len()),
            format!("{} directions", y.lights.len()),
        ),
        (
            "colour model",
            x.colour_model.to_string(),
            y.colour_model.to_string(),
        ),
        (
            "channels",
            x.channels.len().to_string(),
            y.channels.len().to_string(),
        ),
        (
            "cosine flag",
            x.meta.cosine_flag.to_string(),
            y.meta.cosine_flag.to_string(),
        ),
    ];
    for (field, p, q) in pairs {
        if p != q {
            return Err(mismatch(a, b, field, p, q));
        }
    }
    for (field, p, q) in [
        ("views", &x.views, &y.views),
        ("lights", &x.lights, &y.lights),
    ] {
        if let Some(i) = (0..p.len()).find(|&i| p[i] != q[i]) {
            return Err(mismatch(
                a,
                b,
                &format!("{field}[{i}]"),
                format!("{:?} rad", p[i]),
                format!("{:?} rad", q[i]),
            ));
        }
    }
    if (x.meta.ppmm - y.meta.ppmm).abs() > 1e-4 * x.meta.ppmm.abs().max(1e-6) {
        return Err(mismatch(
            a,
            b,
            "ppmm",
            x.meta.ppmm.to_string(),
            y.meta.ppmm.to_string(),
        ));
    }
    Ok(())
}

/// Refuses an input that no material could hold or that does not fit the first: not 3
/// channels, another colour model, a cosine flag or K a material's reader refuses, non-finite
/// factors, or a nap direction off the dominant one.
fn check_input(
    description: &MaterialDescription,
    spec: &crate::description::StateSpec,
    first: &StateInput,
    input: &StateInput,
) -> Result<(), MergeError> {
    if input.dfmf.channels.len() != 3 {
        return Err(MergeError::State {
            path: input.path.clone(),
            field: "channels".into(),
            message: format!("{}, expected 3", input.dfmf.channels.len()),
        });
    }
    if !matches!(input.dfmf.colour_model, 0 | 11) {
        return Err(MergeError::State {
            path: input.path.clone(),
            field: "colour model".into(),
            message: format!(
                "{}, expected 11 (ln Y, U/Y, V/Y) or 0 (RGB)",
                input.dfmf.colour_model
            ),
        });
    }
    if input.dfmf.meta.cosine_flag > 1 {
        return Err(MergeError::State {
            path: input.path.clone(),
            field: "cosine flag".into(),
            message: format!("{}, expected 0 or 1", input.dfmf.meta.cosine_flag),
        });
    }
    // What a material's reader accepts (format.rs `check`, and the web page's).
    if let Some((c, ch)) =
        (input.dfmf.channels.iter().enumerate()).find(|(_, ch)| !(1..=4096).contains(&ch.k))
    {
        return Err(MergeError::State {
            path: input.path.clone(),
            field: format!("channel {c} K"),
            message: format!("{}, expected 1 to 4096 components", ch.k),
        });
    }
    check_compatible(first, input)?;
    for (c, ch) in input.dfmf.channels.iter().enumerate() {
        if let Some(v) =
            ch.s.iter()
                .chain(&ch.u)
                .chain(&ch.sxv)
                .find(|v| !v.is_finite())
        {
            return Err(MergeError::State {
                path: input.path.clone(),
                field: format!("channel {c} values"),
                message: format!("{v} is not finite; a material holds finite factors only"),
            });
        }
    }
    if let (Some(nap), Some(dominant)) =
        (spec.nap_direction_deg, description.dominant_direction_deg)
    {
        let off = wrap_pi((nap - dominant).to_radians() as f32).to_degrees();
        if off.abs() > 0.5 {
            return Err(MergeError::State {
                path: input.path.clone(),
                field: format!("states.{}.nap_direction_deg", spec.name),
                message: format!(
                    "the state was captured rotated by {off:.1} deg against the dominant \
                     direction ({dominant} deg); its +u axis must follow the nap (re-run \
                     the resampling with the sample's frame turned by {off:.1} deg)"
                ),
            });
        }
    }
    Ok(())
}

/// Merges the described states (`inputs` in the description's order) into a header and the
/// tensors of a material file.
pub fn merge(
    description: &MaterialDescription,
    inputs: &[StateInput],
) -> Result<(Header, BTreeMap<String, Tensor>), MergeError> {
    assert_eq!(
        description.states.len(),
        inputs.len(),
        "one input per state"
    );
    let first = &inputs[description.initial()];
    for (spec, input) in description.states.iter().zip(inputs) {
        check_input(description, spec, first, input)?;
    }
    let mut tensors = BTreeMap::new();
    let d = &first.dfmf;
    let (nv, nl) = (d.views.len(), d.lights.len());
    let (w, h) = (d.width as usize, d.height as usize);
    let flat = |l: &[[f32; 2]]| l.iter().flatten().copied().collect::<Vec<f32>>();
    tensors.insert(
        "grid.views".into(),
        Tensor::f32(vec![nv, 2], &flat(&d.views)),
    );
    tensors.insert(
        "grid.lights".into(),
        Tensor::f32(vec![nl, 2], &flat(&d.lights)),
    );
    for (g, list) in [("views", &d.views), ("lights", &d.lights)] {
        let (i, wt) = lookup_tensors(list, &first.path)?;
        tensors.insert(format!("lookup.{g}.indices"), i);
        tensors.insert(format!("lookup.{g}.weights"), wt);
    }
    let mut states = Vec::new();
    let mut provenance = BTreeMap::new();
    for (spec, input) in description.states.iter().zip(inputs) {
        let mut bytes = 0;
        let mut components = Vec::new();
        let mut dtypes = Vec::new();
        for (c, ch) in input.dfmf.channels.iter().enumerate() {
            let base = format!("{}.c{c}", spec.name);
            // One dtype per channel, so one texture format serves both factors.
            let half = Tensor::exact_in_half(&ch.sxv) && Tensor::exact_in_half(&ch.u);
            let textures = Tensor::packed(&[h, w], ch.k, &ch.sxv, half);
            let abrdfs = Tensor::packed(&[nv, nl], ch.k, &ch.u, half);
            let s = Tensor::f32(vec![ch.k], &ch.s);
            dtypes.push(format!("{:?}", textures.dtype));
            bytes += (textures.data.len() + abrdfs.data.len() + s.data.len()) as u64;
            components.push(ch.k as u32);
            tensors.insert(format!("{base}.textures"), textures);
            tensors.insert(format!("{base}.abrdfs"), abrdfs);
            tensors.insert(format!("{base}.singular_values"), s);
        }
        let source = input
            .path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let file_bytes = std::fs::metadata(&input.path).map_or(0, |m| m.len());
        provenance.insert(
            format!("state.{}.source", spec.name),
            format!("{source} ({file_bytes} bytes)"),
        );
        states.push(StateHeader {
            name: spec.name.clone(),
            kind: spec.kind,
            brush_angle_deg: if spec.kind == StateKind::Brushed {
                spec.brush_angle_deg
            } else {
                0.0
            },
            components,
            dtypes,
            bytes,
            source,
        });
    }
    provenance.insert(
        "tool".into(),
        format!("btf-merge {}", env!("CARGO_PKG_VERSION")),
    );
    let header = Header {
        format: format::FORMAT.into(),
        version: format::VERSION,
        name: description.name.clone(),
        description: description.description.clone(),
        dominant_direction_deg: description.dominant_direction_deg,
        symmetry: description.symmetry(),
        width: d.width,
        height: d.height,
        colour_model: d.colour_model,
        channel_names: d.meta.channel_names.clone(),
        cosine_flag: d.meta.cosine_flag,
        ppmm: d.meta.ppmm,
        n_views: nv as u32,
        n_lights: nl as u32,
        lookup_resolution: LOOKUP_RESOLUTION as u32,
        states,
        provenance,
        dye: None,
        recolour: None,
    };
    let mut header = header;
    // The dye split for recolouring (`crate::recolour`), estimated from the factors as the
    // renderer decodes them. A colour model without chroma has none.
    if let Some(material) = format::Material::in_memory(&header, &tensors)
        && let Ok(map) = crate::recolour::DyeMap::estimate(&material)
    {
        let (entry, extra) = map.tensors();
        header.dye = Some(entry);
        tensors.extend(extra);
    }
    Ok((header, tensors))
}

/// A one-state material from a single DFMF file (a UBO2014 file, say): initial state only,
/// no dominant direction.
pub fn single_state(
    name: &str,
    input: StateInput,
) -> Result<(Header, BTreeMap<String, Tensor>), MergeError> {
    let description = MaterialDescription {
        name: name.to_owned(),
        description: format!(
            "one state from {}",
            input.path.file_name().unwrap_or_default().to_string_lossy()
        ),
        dominant_direction_deg: None,
        symmetry: Some(Symmetry::Isotropic),
        states: vec![crate::description::StateSpec {
            name: "initial".into(),
            kind: StateKind::Initial,
            brush_angle_deg: 0.0,
            nap_direction_deg: None,
            dfmf: None,
            manifest: None,
        }],
        synthetic: None,
        build: None,
    };
    merge(&description, &[input])
}

impl Header {
    /// The state table, and for each of its brushed entries the index of the state
    /// in [`Header::states`].
    pub fn state_table(&self) -> (StateTable, Vec<usize>) {
        let brushed: Vec<usize> = (0..self.states.len())
            .filter(|&i| self.states[i].kind == StateKind::Brushed)
            .collect();
        let table = StateTable {
            dominant: self.dominant_direction_deg.map(|d| (d as f32).to_radians()),
            symmetry: self.symmetry,
            brushed: brushed
                .iter()
                .map(|&i| (self.states[i].brush_angle_deg as f32).to_radians())
                .collect(),
        };
        (table, brushed)
    }

    /// Name of the state a stroke `(du, dv)` selects, and the rotation (radians); the
    /// initial state when the material has no brushed state.
    pub fn select_state(&self, du: f32, dv: f32) -> (&str, f32) {
        let (table, brushed) = self.state_table();
        let s = table.select(du, dv, Selection::FIRST);
        match brushed.get(s.brushed as usize) {
            Some(&i) => (&self.states[i].name, s.rotation),
            None => (
                self.states
                    .iter()
                    .find(|s| s.kind == StateKind::Initial)
                    .map_or("", |s| &s.name),
                0.0,
            ),
        }
    }
}
