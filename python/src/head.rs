//! `Head`: a spec and its parameters; the core's forward pass and decoders over a batch.

use std::path::PathBuf;

use actionmap_core::spec::HeadKind;
use actionmap_core::{format, Head as CoreHead, LogitsMut};
use actionmap_host::weights::{self, Weights};
use actionmap_host::AlignedBytes;
use numpy::PyReadonlyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::arrays::{self, floats, F32Array, Floats};
use crate::decode::parse;
use crate::error;
use crate::spec::{decode_slices, HeadSpec};

/// A head: its spec and its parameters (f32, in `HeadSpec.tensors()` order).
#[pyclass(frozen, module = "actionmap._native")]
pub struct Head {
    spec: HeadSpec,
    params: Vec<f32>,
}

/// Logits of a batch, `[rows, T * bins]` per branch.
struct Logits {
    trans: Vec<f32>,
    rot: Vec<f32>,
    grip: Vec<f32>,
}

impl Head {
    fn params(&self) -> &[f32] {
        &self.params
    }

    fn from_weights(w: Weights) -> PyResult<Self> {
        Ok(Head {
            spec: HeadSpec::new(w.spec)?,
            params: w.params,
        })
    }

    fn core(&self) -> PyResult<CoreHead<'_>> {
        CoreHead::new(self.spec.spec.clone(), self.params()).map_err(|e| error::core("head", e))
    }

    /// The features' leading shape and rows, checked against the head's input.
    fn feature_rows(&self, f: &Floats<'_>) -> PyResult<(Vec<usize>, usize)> {
        let s = &self.spec.spec;
        let tail = match s.input {
            actionmap_core::InputMode::PerSlot => vec![s.chunk(), s.in_dim as usize],
            actionmap_core::InputMode::PerObservation => vec![s.in_dim as usize],
        };
        f.rows_of(
            "features",
            &tail,
            "the head's input: (T, H) per slot or (H,) per observation",
        )
    }

    fn run(
        &self,
        py: Python<'_>,
        f: &Floats<'_>,
        leading: &[usize],
        rows: usize,
    ) -> PyResult<Logits> {
        let head = self.core()?;
        let s = head.spec();
        let t = s.chunk();
        let (nt, nr, ng) = (t * s.trans_bins(), t * s.rot_bins(), t * s.grip_bins());
        let per = s.feature_len();
        let values = f.values();
        let out = py.detach(|| {
            let mut scratch = vec![0.0f32; s.scratch_len()];
            let mut l = Logits {
                trans: vec![0.0; rows * nt],
                rot: vec![0.0; rows * nr],
                grip: vec![0.0; rows * ng],
            };
            for i in 0..rows {
                let x = values.get(i * per..(i + 1) * per).unwrap_or_default();
                let out = LogitsMut {
                    trans: l.trans.get_mut(i * nt..(i + 1) * nt).unwrap_or_default(),
                    rot: l.rot.get_mut(i * nr..(i + 1) * nr).unwrap_or_default(),
                    grip: l.grip.get_mut(i * ng..(i + 1) * ng).unwrap_or_default(),
                };
                head.forward(x, &mut scratch, out).map_err(|e| (i, e))?;
            }
            Ok(l)
        });
        out.map_err(|(i, e)| error::core(&error::at("features", leading, i), e))
    }

    fn heatmap(&self, what: &str) -> PyResult<()> {
        if self.spec.spec.kind == HeadKind::Heatmap {
            Ok(())
        } else {
            Err(error::error(format!(
                "{what}: this is an L1 regression head: use forward_regression / predict"
            )))
        }
    }
}

#[pymethods]
impl Head {
    /// A head from a spec and its flat parameters (`spec.param_count` float32 values).
    #[new]
    fn new(spec: PyRef<'_, HeadSpec>, params: PyReadonlyArray1<'_, f32>) -> PyResult<Self> {
        let spec = spec.clone();
        let params = params.as_array().to_vec();
        CoreHead::new(spec.spec.clone(), &params).map_err(|e| error::core("params", e))?;
        Ok(Head { spec, params })
    }

    /// Reads a weights file (`.amap`), checked by the core (magic, version, CRC, shapes).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let w = py
            .detach(|| weights::read(&path))
            .map_err(|e| error::error(e.to_string()))?;
        Head::from_weights(w)
    }

    /// Parses a weights file's bytes.
    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        let bytes = AlignedBytes::copy_from(data);
        let file = format::parse(&bytes).map_err(|e| error::core("weights bytes", e))?;
        Head::from_weights(Weights {
            spec: file.spec,
            params: file.params.to_vec(),
        })
    }

    /// Writes the weights file at `path`, atomically (temporary file, fsync, rename).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| weights::write(&path, &self.spec.spec, self.params()))
            .map_err(|e| error::error(e.to_string()))
    }

    /// The weights file's bytes.
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let prelude =
            format::prelude(&self.spec.spec, self.params()).map_err(|e| error::core("head", e))?;
        let mut out = prelude.as_bytes().to_vec();
        out.extend_from_slice(format::payload_bytes(self.params()));
        Ok(PyBytes::new(py, &out))
    }

    /// The head's spec.
    #[getter]
    fn spec(&self) -> HeadSpec {
        self.spec.clone()
    }

    /// A copy of the flat parameters, `[param_count]` float32.
    #[getter]
    fn params_array<'py>(&self, py: Python<'py>) -> PyResult<F32Array<'py>> {
        arrays::array(py, self.params().to_vec(), &[self.params().len()])
    }

    /// The parameters as a PyTorch `state_dict` of numpy arrays (published names, `[out, in]`).
    fn state_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, shape, offset) in self.spec.tensor_rows()? {
            let n: usize = shape.iter().product();
            let v = self
                .params()
                .get(offset..offset + n)
                .ok_or_else(|| error::error(format!("{name}: outside the parameters")))?;
            d.set_item(name, arrays::array(py, v.to_vec(), &shape)?)?;
        }
        Ok(d)
    }

    /// The core's forward pass on features `[..., T, H]` (per slot) or `[..., H]` (per
    /// observation): `(trans [..., T, trans_bins], rot [..., T, rot_bins] or None,
    /// grip [..., T, grip_bins] or None)` logits.
    fn forward<'py>(
        &self,
        py: Python<'py>,
        features: &Bound<'py, PyAny>,
    ) -> PyResult<(F32Array<'py>, Option<F32Array<'py>>, Option<F32Array<'py>>)> {
        self.heatmap("forward")?;
        let f = floats(features, "features")?;
        let (leading, rows) = self.feature_rows(&f)?;
        let l = self.run(py, &f, &leading, rows)?;
        let s = &self.spec.spec;
        let shaped =
            |v: Vec<f32>, n: usize| arrays::array(py, v, &arrays::shape(&leading, &[s.chunk(), n]));
        let rot = match s.rot_bins() {
            0 => None,
            n => Some(shaped(l.rot, n)?),
        };
        let grip = match s.grip_bins() {
            0 => None,
            n => Some(shaped(l.grip, n)?),
        };
        Ok((shaped(l.trans, s.trans_bins())?, rot, grip))
    }

    /// The regression (L1) head's forward pass: normalized actions `[..., T, D]`.
    fn forward_regression<'py>(
        &self,
        py: Python<'py>,
        features: &Bound<'py, PyAny>,
    ) -> PyResult<F32Array<'py>> {
        let f = floats(features, "features")?;
        let (leading, rows) = self.feature_rows(&f)?;
        let head = self.core()?;
        let s = head.spec();
        let (per, n) = (s.feature_len(), s.chunk() * s.layout.dim());
        let values = f.values();
        let out = py.detach(|| {
            let mut scratch = vec![0.0f32; s.scratch_len()];
            let mut out = vec![0.0f32; rows * n];
            for (i, o) in out.chunks_exact_mut(n.max(1)).enumerate().take(rows) {
                let x = values.get(i * per..(i + 1) * per).unwrap_or_default();
                head.forward_regression(x, &mut scratch, o)
                    .map_err(|e| (i, e))?;
            }
            Ok(out)
        });
        let out = out.map_err(|(i, e)| error::core(&error::at("features", &leading, i), e))?;
        arrays::array(
            py,
            out,
            &arrays::shape(&leading, &[s.chunk(), s.layout.dim()]),
        )
    }

    /// Forward pass and decoding: actions `[..., T, D]` in robot units, with `decoder`
    /// (default: the spec's; an L1 head has none and ignores it).
    #[pyo3(signature = (features, decoder = None))]
    fn predict<'py>(
        &self,
        py: Python<'py>,
        features: &Bound<'py, PyAny>,
        decoder: Option<&str>,
    ) -> PyResult<F32Array<'py>> {
        let s = self.spec.spec.clone();
        let (t, dim) = (s.chunk(), s.layout.dim());
        let f = floats(features, "features")?;
        let (leading, rows) = self.feature_rows(&f)?;
        let shape = arrays::shape(&leading, &[t, dim]);
        if s.kind == HeadKind::Regression {
            let out = self.forward_regression(py, features)?;
            let out = floats(out.as_any(), "outputs")?;
            let actions = self.spec.map_actions(&out, "outputs", |row, o| {
                o.extend_from_slice(s.decode_regression(row)?.as_slice());
                Ok(())
            })?;
            return arrays::array(py, actions, &shape);
        }
        let d = match decoder {
            Some(text) => parse(text)?,
            None => s.decoder,
        };
        let l = self.run(py, &f, &leading, rows)?;
        let bins = [s.trans_bins(), s.rot_bins(), s.grip_bins()];
        let out = py.detach(|| decode_slices(&s, &d, &l.trans, &l.rot, &l.grip, rows * t, bins));
        let out =
            out.map_err(|(i, e)| error::core(&error::at("logits", &leading, i / t.max(1)), e))?;
        arrays::array(py, out, &shape)
    }

    fn __repr__(&self) -> String {
        format!(
            "Head({}, params={})",
            self.spec.describe(),
            self.params().len()
        )
    }
}
