//! Datasets in the project's format (`docs/dataset.md`), opened and checked by `unioma_data` as
//! the trainer does, and the input-kernel features the trainer computes from them.

use std::path::PathBuf;

use ndarray::{Array2, Ix2, Ix4};
use numpy::{IntoPyArray, PyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use unioma_data::TargetData;

use super::{input, inputs, solve, value_err, Input};

/// An opened dataset folder (the Python class `unioma.data.Dataset` wraps it).
#[pyclass(module = "unioma._unioma", name = "DatasetHandle", frozen)]
pub(crate) struct DatasetHandle {
    inner: unioma_data::Dataset,
}

#[pymethods]
impl DatasetHandle {
    /// Opens `dir` and validates every split (shapes, dtypes, NaN policy, label ranges,
    /// checksums, no group in two splits).
    #[staticmethod]
    fn open(py: Python<'_>, dir: PathBuf) -> PyResult<DatasetHandle> {
        let inner = solve(py, || unioma_data::Dataset::open(&dir))?.map_err(value_err)?;
        Ok(DatasetHandle { inner })
    }

    /// The manifest, as JSON.
    fn manifest_json(&self) -> String {
        serde_json::to_string(&self.inner.manifest).expect("a manifest serialises")
    }

    /// The CRC-32 that identifies the contents.
    fn fingerprint(&self) -> String {
        self.inner.fingerprint().to_string()
    }

    /// One split: `(modalities, targets)`, dicts of arrays by name (float32 modalities
    /// `(N, shape...)`; regression targets float32, class and group labels int64).
    fn load<'py>(
        &self,
        py: Python<'py>,
        split: &str,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
        let s = solve(py, || self.inner.load(split))?.map_err(value_err)?;
        let (mods, targets) = (PyDict::new(py), PyDict::new(py));
        for (name, x) in s.modalities {
            mods.set_item(name, x.into_pyarray(py))?;
        }
        for (name, t) in s.targets {
            match t {
                TargetData::Values(v) => targets.set_item(name, v.into_pyarray(py))?,
                TargetData::Labels(l) => targets.set_item(name, l.into_pyarray(py))?,
            }
        }
        Ok((mods, targets))
    }
}

/// Each of `xs` standardised per column with the mean and deviation of `train` (deviation 1
/// where a column is constant), as the trainer's input features and encoder inputs are.
#[pyfunction]
pub(crate) fn standardize<'py>(
    py: Python<'py>,
    train: &Bound<'py, PyAny>,
    xs: Vec<Bound<'py, PyAny>>,
) -> PyResult<Vec<Bound<'py, PyArray2<f64>>>> {
    let train: Input<'py, Ix2> = input("train", train)?;
    let xs: Vec<Input<'py, Ix2>> = inputs("xs", &xs)?;
    let tv = train.view();
    let views: Vec<_> = xs.iter().map(|x| x.view()).collect();
    let out = solve(py, || -> unioma_kernels::Result<Vec<Array2<f64>>> {
        let st = unioma_kernels::Standardizer::fit(tv)?;
        views.iter().map(|x| st.transform(*x)).collect()
    })?
    .map_err(value_err)?;
    Ok(out.into_iter().map(|a| a.into_pyarray(py)).collect())
}

/// `(N, C, H, W)` images average-pooled by `factor` in both spatial axes and flattened.
#[pyfunction]
pub(crate) fn pooled_pixels<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    factor: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let x: Input<'py, Ix4> = input("images", x)?;
    let xv = x.view();
    let p = solve(py, || unioma_kernels::pooled_pixels(xv, factor))?.map_err(value_err)?;
    Ok(p.into_pyarray(py))
}
