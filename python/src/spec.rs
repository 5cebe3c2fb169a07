//! `HeadSpec`: the core's head description, its tensor table, normalization, targets and the
//! decoding of a slot's logits into an action in robot units.

use actionmap_core::spec::HeadKind;
use actionmap_core::{
    ActionLayout, Axis, AxisNorm, Decoder, Grid3, GripperMap, HeadSpec as CoreSpec, InputMode,
    SlotLogits,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{self, floats, F32Array, Floats};
use crate::config::{kind_name, kind_of};
use crate::decode::{parse, with_scratch};
use crate::error;
use crate::grid::Grid;

/// Everything about a head except its weights: layout, grids, sigmas, pad, q01/q99, gripper
/// map, default decoder, chunk length, input mode and layer widths.
#[pyclass(frozen, eq, module = "actionmap._native")]
#[derive(Clone, PartialEq)]
pub struct HeadSpec {
    /// The core's spec, validated.
    pub spec: CoreSpec,
}

/// A tensor's PyTorch `state_dict` name, shape and offset in the flat parameter vector.
pub type TensorRow = (String, Vec<usize>, usize);

impl HeadSpec {
    /// A validated spec.
    pub fn new(spec: CoreSpec) -> PyResult<Self> {
        spec.validate().map_err(|e| error::core("head spec", e))?;
        Ok(HeadSpec { spec })
    }

    /// The tensor table.
    pub fn tensor_rows(&self) -> PyResult<Vec<TensorRow>> {
        let tensors = self
            .spec
            .tensors()
            .map_err(|e| error::core("head spec", e))?;
        Ok(tensors
            .iter()
            .map(|t| (t.to_string(), t.dims().to_vec(), t.offset))
            .collect())
    }

    fn heatmap(&self, what: &str) -> PyResult<()> {
        if self.spec.kind == HeadKind::Heatmap {
            Ok(())
        } else {
            Err(error::error(format!(
                "{what}: this is an L1 regression head, which has no heatmaps"
            )))
        }
    }

    /// An action-shaped array `[..., D]`: its leading shape and rows.
    fn action_rows(&self, a: &Floats<'_>, what: &str) -> PyResult<(Vec<usize>, usize)> {
        a.rows(what, self.spec.layout.dim(), "the action dimension D")
    }

    /// Maps every `[D]` row of `a` through `f` (which appends its output to the vector); a
    /// core error names the row's batch position in `what`.
    pub fn map_actions(
        &self,
        a: &Floats<'_>,
        what: &str,
        mut f: impl FnMut(&[f32], &mut Vec<f32>) -> actionmap_core::Result<()>,
    ) -> PyResult<Vec<f32>> {
        let (leading, rows) = self.action_rows(a, what)?;
        let dim = self.spec.layout.dim();
        let mut out = Vec::with_capacity(rows * dim);
        for (r, row) in a.values().chunks_exact(dim).take(rows).enumerate() {
            f(row, &mut out).map_err(|e| error::core(&error::at(what, &leading, r), e))?;
        }
        Ok(out)
    }
}

fn norms(q01: &[f32], q99: &[f32]) -> PyResult<heapless::Vec<AxisNorm, 7>> {
    if q01.len() != q99.len() {
        return Err(error::error(format!(
            "q01 has {} entries but q99 has {}",
            q01.len(),
            q99.len()
        )));
    }
    let mut out = heapless::Vec::new();
    for (i, (&a, &b)) in q01.iter().zip(q99).enumerate() {
        let n = AxisNorm::new(a, b).map_err(|e| error::core(&format!("q01/q99[{i}]"), e))?;
        out.push(n)
            .map_err(|_| error::error("more than 7 action dimensions"))?;
    }
    Ok(out)
}

#[pymethods]
impl HeadSpec {
    /// A head spec, as `trainer fit` builds one: translation grid over `[-1 - pad, 1 + pad]`
    /// (`pad` defaults to `2 sigma`), rotation grid over `[-1, 1]`, `q01`/`q99` per action
    /// dimension in robot units (the gripper's entry is kept, not used).
    #[staticmethod]
    #[pyo3(signature = (
        layout, q01, q99, chunk, in_dim, *, kind = "heatmap", trans_grid = [48, 48, 24],
        rot_grid = [24, 24, 24], sigma = 0.1, sigma_rot = None, pad = None, rot_periodic = false,
        gripper = (-1.0, 1.0), grip_bins = None, decoder = "topk:10:1.0",
        per_observation = false, hidden = 512, blocks = 2, trans_hidden = 256, rot_hidden = 128,
        input_norm = false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn create(
        layout: &str,
        q01: Vec<f32>,
        q99: Vec<f32>,
        chunk: usize,
        in_dim: usize,
        kind: &str,
        trans_grid: [usize; 3],
        rot_grid: [usize; 3],
        sigma: f32,
        sigma_rot: Option<f32>,
        pad: Option<f32>,
        rot_periodic: bool,
        gripper: (f32, f32),
        grip_bins: Option<u8>,
        decoder: &str,
        per_observation: bool,
        hidden: usize,
        blocks: usize,
        trans_hidden: usize,
        rot_hidden: usize,
        input_norm: bool,
    ) -> PyResult<Self> {
        let layout: ActionLayout = layout
            .parse()
            .map_err(|e| error::core(&format!("layout {layout:?}"), e))?;
        let kind = kind_of("kind", kind)?;
        let mut b = CoreSpec::builder(kind, layout)
            .norm(norms(&q01, &q99)?)
            .trans_shape(trans_grid)
            .sigma_trans(sigma)
            .sigma_rot(sigma_rot.unwrap_or(sigma))
            .gripper(GripperMap {
                open: gripper.0,
                close: gripper.1,
            })
            .decoder(parse(decoder)?)
            .chunk(chunk)
            .input(if per_observation {
                InputMode::PerObservation
            } else {
                InputMode::PerSlot
            })
            .input_dim(in_dim)
            .widths(hidden, blocks, trans_hidden, rot_hidden)
            .input_norm(input_norm);
        if let Some(p) = pad {
            b = b.pad(p);
        }
        if let Some(n) = grip_bins {
            b = b.grip_bins(n);
        }
        if layout.rot().is_some() {
            let axis = Axis::padded(0.0, 1)
                .map(|a| a.periodic(rot_periodic))
                .map_err(|e| error::core("rotation grid", e))?;
            let g = Grid3::cube(axis, rot_grid).map_err(|e| error::core("rotation grid", e))?;
            b = b.rot_grid(g);
        }
        HeadSpec::new(b.build().map_err(|e| error::core("head spec", e))?)
    }

    /// The core's small example head (`xyz g`, 8x8x4 grid, H = 8, T = 2).
    #[staticmethod]
    fn example() -> PyResult<Self> {
        HeadSpec::new(CoreSpec::example().map_err(|e| error::core("example", e))?)
    }

    /// A spec from its JSON form (the `actionmap_spec` metadata of `trainer export`).
    #[staticmethod]
    fn from_json(text: &str) -> PyResult<Self> {
        let spec: CoreSpec =
            serde_json::from_str(text).map_err(|e| error::error(format!("head spec JSON: {e}")))?;
        HeadSpec::new(spec)
    }

    /// The JSON form (what `trainer export` stores as metadata).
    fn to_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.spec).map_err(|e| error::error(format!("head spec: {e}")))
    }

    /// `"heatmap"` or `"l1"`.
    #[getter]
    fn kind(&self) -> &'static str {
        kind_name(self.spec.kind)
    }

    /// The action layout, e.g. `"xyz rpy g"`.
    #[getter]
    fn layout(&self) -> String {
        self.spec.layout.to_string()
    }

    /// Action dimension D.
    #[getter]
    fn dim(&self) -> usize {
        self.spec.layout.dim()
    }

    /// Indices of the translation, rotation (or None) and gripper (or None) dimensions.
    #[getter]
    fn dims(&self) -> ([usize; 3], Option<[usize; 3]>, Option<usize>) {
        let l = self.spec.layout;
        (l.trans(), l.rot(), l.grip())
    }

    /// Chunk length T.
    #[getter]
    fn chunk(&self) -> usize {
        self.spec.chunk()
    }

    /// Feature width H.
    #[getter]
    fn in_dim(&self) -> usize {
        self.spec.in_dim as usize
    }

    /// Whether the head takes one feature vector per observation (`[H]`) rather than per slot.
    #[getter]
    fn per_observation(&self) -> bool {
        self.spec.input == InputMode::PerObservation
    }

    /// The features of one forward pass: `(T, H)` per slot or `(H,)` per observation.
    #[getter]
    fn feature_shape(&self) -> Vec<usize> {
        match self.spec.input {
            InputMode::PerSlot => vec![self.spec.chunk(), self.spec.in_dim as usize],
            InputMode::PerObservation => vec![self.spec.in_dim as usize],
        }
    }

    /// Trunk width.
    #[getter]
    fn hidden(&self) -> usize {
        self.spec.hidden as usize
    }

    /// Residual blocks in the trunk.
    #[getter]
    fn blocks(&self) -> usize {
        usize::from(self.spec.blocks)
    }

    /// Translation branch width.
    #[getter]
    fn trans_hidden(&self) -> usize {
        self.spec.trans_hidden as usize
    }

    /// Rotation branch width.
    #[getter]
    fn rot_hidden(&self) -> usize {
        self.spec.rot_hidden as usize
    }

    /// Whether the head standardizes its features (the `input_norm` tensors) before the trunk.
    #[getter]
    fn input_norm(&self) -> bool {
        self.spec.input_norm
    }

    /// The translation grid (normalized units).
    #[getter]
    fn trans_grid(&self) -> Grid {
        Grid {
            grid: self.spec.trans_grid,
        }
    }

    /// The rotation grid, or None without rotation.
    #[getter]
    fn rot_grid(&self) -> Option<Grid> {
        self.spec.rot_grid.map(|grid| Grid { grid })
    }

    /// Voxels of the translation grid.
    #[getter]
    fn trans_bins(&self) -> usize {
        self.spec.trans_bins()
    }

    /// Voxels of the rotation grid (0 without rotation).
    #[getter]
    fn rot_bins(&self) -> usize {
        self.spec.rot_bins()
    }

    /// Gripper outputs per slot: 0, 1 (one logit) or 2 (two bins).
    #[getter]
    fn grip_bins(&self) -> usize {
        self.spec.grip_bins()
    }

    /// Gaussian-blob sigma of the translation target.
    #[getter]
    fn sigma_trans(&self) -> f32 {
        self.spec.sigma_trans
    }

    /// Gaussian-blob sigma of the rotation target.
    #[getter]
    fn sigma_rot(&self) -> f32 {
        self.spec.sigma_rot
    }

    /// Translation grid padding beyond `[-1, 1]`.
    #[getter]
    fn pad(&self) -> f32 {
        self.spec.pad
    }

    /// Training-set 1st percentile per action dimension, robot units.
    #[getter]
    fn q01(&self) -> Vec<f32> {
        self.spec.norm.iter().map(|n| n.q01).collect()
    }

    /// Training-set 99th percentile per action dimension, robot units.
    #[getter]
    fn q99(&self) -> Vec<f32> {
        self.spec.norm.iter().map(|n| n.q99).collect()
    }

    /// The gripper's `(open, close)` command values.
    #[getter]
    fn gripper(&self) -> (f32, f32) {
        (self.spec.gripper.open, self.spec.gripper.close)
    }

    /// The default decoder's text form.
    #[getter]
    fn decoder(&self) -> String {
        self.spec.decoder.to_string()
    }

    /// Total number of f32 parameters.
    #[getter]
    fn param_count(&self) -> PyResult<usize> {
        self.spec
            .param_count()
            .map_err(|e| error::core("head spec", e))
    }

    /// Every parameter tensor in payload order: `(state_dict name, shape, offset)`.
    fn tensors(&self) -> PyResult<Vec<TensorRow>> {
        self.tensor_rows()
    }

    /// Robot-unit actions `[..., D]` normalized for the grids (clamped into them; the gripper
    /// passed through), as the targets see them.
    fn normalize<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<F32Array<'py>> {
        let a = floats(actions, "actions")?;
        let dim = self.spec.layout.dim();
        let out = self.map_actions(&a, "actions", |row, out| {
            out.extend(self.spec.normalize(row)?.iter().take(dim));
            Ok(())
        })?;
        arrays::array(py, out, a.shape())
    }

    /// Normalized actions `[..., D]` back to robot units (the gripper passed through).
    fn denormalize<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<F32Array<'py>> {
        let a = floats(actions, "actions")?;
        let grip = self.spec.layout.grip();
        let out = self.map_actions(&a, "actions", |row, out| {
            for (d, (&u, n)) in row.iter().zip(&self.spec.norm).enumerate() {
                out.push(if Some(d) == grip { u } else { n.denormalize(u) });
            }
            Ok(())
        })?;
        arrays::array(py, out, a.shape())
    }

    /// The separable Gaussian targets of robot-unit actions `[..., D]`: a dict with `trans`
    /// (the three normalized 1-D factors, `[..., nx]`, `[..., ny]`, `[..., nz]`; the target of
    /// voxel `(i, j, k)` is their product), `rot` (likewise, or None) and `grip` (bool labels
    /// `[...]`, True = closed, or None).
    fn targets<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.heatmap("targets")?;
        let a = floats(actions, "actions")?;
        let (leading, rows) = self.action_rows(&a, "actions")?;
        let dim = self.spec.layout.dim();
        let ts = self.spec.trans_grid.shape();
        let rs = self.spec.rot_grid.map(|g| g.shape());
        let mut trans: [Vec<f32>; 3] = ts.map(|n| Vec::with_capacity(rows * n));
        let mut rot: [Vec<f32>; 3] = rs.unwrap_or([0; 3]).map(|n| Vec::with_capacity(rows * n));
        let mut grip = Vec::with_capacity(rows);
        for (r, row) in a.values().chunks_exact(dim).take(rows).enumerate() {
            let t = self
                .spec
                .target(row)
                .map_err(|e| error::core(&error::at("actions", &leading, r), e))?;
            for (axis, f) in trans.iter_mut().enumerate() {
                f.extend_from_slice(t.trans.factor(axis));
            }
            if let Some(q) = &t.rot {
                for (axis, f) in rot.iter_mut().enumerate() {
                    f.extend_from_slice(q.factor(axis));
                }
            }
            if let Some(g) = t.grip {
                grip.push(g);
            }
        }
        let factors = |f: [Vec<f32>; 3], n: [usize; 3]| -> PyResult<Vec<F32Array<'py>>> {
            f.into_iter()
                .zip(n)
                .map(|(v, n)| arrays::array(py, v, &arrays::shape(&leading, &[n])))
                .collect()
        };
        let d = PyDict::new(py);
        d.set_item("trans", factors(trans, ts)?)?;
        match rs {
            Some(n) => d.set_item("rot", factors(rot, n)?)?,
            None => d.set_item("rot", py.None())?,
        }
        if self.spec.layout.grip().is_some() {
            d.set_item("grip", arrays::bools(py, grip, &leading)?)?;
        } else {
            d.set_item("grip", py.None())?;
        }
        Ok(d)
    }

    /// Decodes logits into actions `[..., D]` in robot units: `trans` `[..., trans_bins]`,
    /// `rot` `[..., rot_bins]` (with rotation), `grip` `[..., grip_bins]` (with a gripper), with
    /// `decoder` (default: the spec's).
    #[pyo3(signature = (trans, rot = None, grip = None, decoder = None))]
    fn decode<'py>(
        &self,
        py: Python<'py>,
        trans: &Bound<'py, PyAny>,
        rot: Option<&Bound<'py, PyAny>>,
        grip: Option<&Bound<'py, PyAny>>,
        decoder: Option<&str>,
    ) -> PyResult<F32Array<'py>> {
        self.heatmap("decode")?;
        let d = match decoder {
            Some(s) => parse(s)?,
            None => self.spec.decoder,
        };
        let s = &self.spec;
        let t = floats(trans, "trans")?;
        let (leading, rows) = t.rows("trans", s.trans_bins(), "the translation bins")?;
        let branch = |obj: Option<&Bound<'py, PyAny>>,
                      what: &str,
                      n: usize|
         -> PyResult<Option<Floats<'py>>> {
            match (obj, n) {
                (None, 0) => Ok(None),
                (Some(_), 0) => Err(error::error(format!(
                    "{what}: this head has no {what} output"
                ))),
                (None, _) => Err(error::error(format!(
                    "{what}: required by this head ({n} per slot)"
                ))),
                (Some(o), n) => {
                    let f = floats(o, what)?;
                    let (l, _) = f.rows(what, n, "its bins")?;
                    if l != leading {
                        return Err(error::error(format!(
                            "{what}: leading shape {l:?} differs from trans's {leading:?}"
                        )));
                    }
                    Ok(Some(f))
                }
            }
        };
        let r = branch(rot, "rot", s.rot_bins())?;
        let g = branch(grip, "grip", s.grip_bins())?;
        let out = decode_rows(py, s, &d, &t, r.as_ref(), g.as_ref(), rows);
        let out = out.map_err(|(r, e)| error::core(&error::at("logits", &leading, r), e))?;
        arrays::array(py, out, &arrays::shape(&leading, &[s.layout.dim()]))
    }

    /// Decodes a regression (L1) head's outputs `[..., D]` into robot units.
    fn decode_regression<'py>(
        &self,
        py: Python<'py>,
        outputs: &Bound<'py, PyAny>,
    ) -> PyResult<F32Array<'py>> {
        let a = floats(outputs, "outputs")?;
        let out = self.map_actions(&a, "outputs", |row, out| {
            out.extend_from_slice(self.spec.decode_regression(row)?.as_slice());
            Ok(())
        })?;
        arrays::array(py, out, a.shape())
    }

    fn __repr__(&self) -> String {
        self.describe()
    }
}

impl HeadSpec {
    /// The spec in one line, for `repr`.
    pub fn describe(&self) -> String {
        let s = &self.spec;
        format!(
            "HeadSpec(kind={:?}, layout={:?}, chunk={}, in_dim={}, trans_grid={:?}, rot_grid={:?}, \
             sigma={}, pad={}, hidden={}, blocks={}, decoder={:?})",
            self.kind(),
            s.layout.to_string(),
            s.chunk,
            s.in_dim,
            s.trans_grid.shape(),
            s.rot_grid.map(|g| g.shape()),
            s.sigma_trans,
            s.pad,
            s.hidden,
            s.blocks,
            s.decoder.to_string()
        )
    }
}

/// Decodes `rows` slots of logits (each branch `[rows, bins]`) into `[rows, D]` robot units;
/// an error carries the row it came from.
pub fn decode_rows(
    py: Python<'_>,
    s: &CoreSpec,
    d: &Decoder,
    trans: &Floats<'_>,
    rot: Option<&Floats<'_>>,
    grip: Option<&Floats<'_>>,
    rows: usize,
) -> Result<Vec<f32>, (usize, actionmap_core::Error)> {
    let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
    let (t, r, g) = (
        trans.values(),
        rot.map_or(&[][..], Floats::values),
        grip.map_or(&[][..], Floats::values),
    );
    py.detach(|| decode_slices(s, d, t, r, g, rows, [nt, nr, ng]))
}

/// [`decode_rows`] on plain slices (the GIL released).
pub fn decode_slices(
    s: &CoreSpec,
    d: &Decoder,
    t: &[f32],
    r: &[f32],
    g: &[f32],
    rows: usize,
    [nt, nr, ng]: [usize; 3],
) -> Result<Vec<f32>, (usize, actionmap_core::Error)> {
    with_scratch(|scratch| {
        let mut out = Vec::with_capacity(rows * s.layout.dim());
        for i in 0..rows {
            let a = s
                .decode_action(
                    d,
                    SlotLogits {
                        trans: row(t, i, nt),
                        rot: row(r, i, nr),
                        grip: row(g, i, ng),
                    },
                    scratch,
                )
                .map_err(|e| (i, e))?;
            out.extend_from_slice(a.as_slice());
        }
        Ok(out)
    })
}

/// Row `i` of a `[rows, n]` buffer (empty past its end).
fn row(v: &[f32], i: usize, n: usize) -> &[f32] {
    v.get(i * n..(i + 1) * n).unwrap_or(&[])
}
