//! Stage 1 of the PyTorch module's step: each modality's input kernel and their consensus
//! `C*`, in one call without the GIL ([`input_consensus`]) or on a background thread that
//! never takes it ([`input_consensus_start`], the module's `prefetch`).

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Condvar, Mutex};

use ndarray::{Array2, ArrayView2, CowArray, Ix2};
use numpy::{IntoPyArray, PyArray2};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use super::{all_finite, choice, inputs, panic_message, solve, thread_pool, trainer_consensus};

/// How a modality's features become its input kernel.
#[derive(Clone, Copy)]
enum Kind {
    Rbf,
    Tck,
    Precomputed,
}

/// Stage 1's options, checked under the GIL.
struct Stage1 {
    kinds: Vec<Kind>,
    names: Vec<String>,
    size: usize,
    weights: Vec<f64>,
    solved: bool,
    iters: usize,
    gw_max_iter: usize,
    threads: Option<usize>,
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl Stage1 {
    #[allow(clippy::too_many_arguments)]
    fn new(
        count: usize,
        kinds: Vec<String>,
        names: Vec<String>,
        size: usize,
        weights: Vec<f64>,
        solved: bool,
        iters: usize,
        gw_max_iter: usize,
        threads: Option<usize>,
    ) -> PyResult<Self> {
        let m = count;
        if m == 0 || kinds.len() != m || names.len() != m || weights.len() != m {
            return Err(PyValueError::new_err(format!(
                "{m} features with {} kinds, {} names and {} weights (one each, at least one)",
                kinds.len(),
                names.len(),
                weights.len()
            )));
        }
        // Each modality's input kernel, the consensus and the solve's buffers.
        crate::check_square_memory("the batch's input kernels and consensus", size, m + 6)?;
        let kinds = kinds
            .iter()
            .map(|k| {
                choice(
                    "input kernel",
                    k,
                    &[
                        ("rbf", Kind::Rbf),
                        ("tck", Kind::Tck),
                        ("precomputed", Kind::Precomputed),
                    ],
                )
            })
            .collect::<PyResult<_>>()?;
        Ok(Stage1 {
            kinds,
            names,
            size,
            weights,
            solved,
            iters,
            gw_max_iter,
            threads,
            pool: thread_pool(threads)?,
        })
    }

    /// The input kernels of `features` (one per modality) and their consensus.
    fn run(&self, features: &[ArrayView2<'_, f64>]) -> Result<Array2<f64>, String> {
        let size = self.size;
        let mut kernels: Vec<CowArray<'_, f64, Ix2>> = Vec::with_capacity(features.len());
        for ((x, kind), name) in features.iter().zip(&self.kinds).zip(&self.names) {
            if !all_finite(x) {
                return Err(format!("inputs of '{name}' hold NaN or infinite values"));
            }
            let at = |e: &dyn std::fmt::Display| format!("input kernel of '{name}': {e}");
            kernels.push(match kind {
                Kind::Precomputed if x.dim() != (size, size) => {
                    return Err(format!(
                        "the precomputed kernel of '{name}' must be {size} x {size} (the global batch), got ({}, {})",
                        x.nrows(),
                        x.ncols()
                    ))
                }
                Kind::Precomputed => x.view().into(),
                Kind::Rbf => unioma_kernels::rbf_kernel(x.view(), None)
                    .map_err(|e| at(&e))?
                    .0
                    .into(),
                Kind::Tck => unioma_kernels::unit_diagonal(&x.dot(&x.t())).into(),
            });
        }
        if !self.solved {
            if let Some((k, name)) = kernels
                .iter()
                .zip(&self.names)
                .find(|(k, _)| k.dim() != (size, size))
            {
                return Err(format!(
                    "the input kernel of '{name}' is {} x {}, but the pairing of samples needs {size} x {size}",
                    k.nrows(),
                    k.ncols()
                ));
            }
            // The same sum, in the same order, as the module's torch expression.
            let mut c = kernels[0].to_owned() * self.weights[0];
            for (k, &w) in kernels.iter().zip(&self.weights).skip(1) {
                c.zip_mut_with(k, |a, &b| *a += w * b);
            }
            return Ok(c);
        }
        let start = Array2::<f64>::eye(size) / size as f64;
        let starts: Vec<Option<ArrayView2<'_, f64>>> = kernels
            .iter()
            .map(|k| (k.nrows() == size).then(|| start.view()))
            .collect();
        let views: Vec<ArrayView2<'_, f64>> = kernels.iter().map(|k| k.view()).collect();
        trainer_consensus(
            &views,
            &self.weights,
            size,
            &starts,
            (self.iters, self.gw_max_iter),
            self.threads,
            &self.pool,
        )
        .map_err(|e| e.to_string())
    }
}

/// Stage 1 of a training batch in one call without the GIL: each modality's input kernel
/// (`kinds[m]`: `"rbf"`, RBF with the median heuristic on the features as given; `"tck"`, the
/// unit-diagonal `F Fᵀ` of TCK posterior features; `"precomputed"`, a `size x size` kernel as
/// given), then their consensus: the weighted GW barycenter from the pairing of samples
/// (`solved`, as `consensus` with identity starts) or `sum_m weights[m] K_m` (couplings held
/// at the pairing). `names` label the modalities in errors.
#[pyfunction]
#[pyo3(signature = (features, kinds, names, size, weights, solved=true, iters=5, gw_max_iter=1000, threads=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn input_consensus<'py>(
    py: Python<'py>,
    features: Vec<Bound<'py, PyAny>>,
    kinds: Vec<String>,
    names: Vec<String>,
    size: usize,
    weights: Vec<f64>,
    solved: bool,
    iters: usize,
    gw_max_iter: usize,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let stage = Stage1::new(
        features.len(),
        kinds,
        names,
        size,
        weights,
        solved,
        iters,
        gw_max_iter,
        threads,
    )?;
    let xs = inputs("features", &features)?;
    let views: Vec<ArrayView2<'_, f64>> = xs.iter().map(|x| x.view()).collect();
    let c = solve(py, || stage.run(&views))?.map_err(PyValueError::new_err)?;
    Ok(c.into_pyarray(py))
}

/// [`input_consensus`] on a background thread: the features are copied here (so the caller
/// may change them at once), the work runs on the `threads` pool's thread (or a thread of its
/// own) and never takes the GIL, so the caller's thread is never made to wait for it; read
/// the result with [`PendingConsensus::result`]. Errors in the options are raised here, errors
/// in the inputs by `result`.
#[pyfunction]
#[pyo3(signature = (features, kinds, names, size, weights, solved=true, iters=5, gw_max_iter=1000, threads=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn input_consensus_start(
    features: Vec<Bound<'_, PyAny>>,
    kinds: Vec<String>,
    names: Vec<String>,
    size: usize,
    weights: Vec<f64>,
    solved: bool,
    iters: usize,
    gw_max_iter: usize,
    threads: Option<usize>,
) -> PyResult<PendingConsensus> {
    let stage = Stage1::new(
        features.len(),
        kinds,
        names,
        size,
        weights,
        solved,
        iters,
        gw_max_iter,
        threads,
    )?;
    let owned: Vec<Array2<f64>> = inputs::<Ix2>("features", &features)?
        .into_iter()
        .map(|x| x.into_owned())
        .collect();
    let slot = Arc::new(Slot::default());
    let filled = Arc::clone(&slot);
    let pool = stage.pool.clone();
    let job = move || {
        let views: Vec<ArrayView2<'_, f64>> = owned.iter().map(|x| x.view()).collect();
        let r = catch_unwind(AssertUnwindSafe(|| stage.run(&views)))
            .unwrap_or_else(|p| Err(panic_message(p.as_ref())));
        filled.fill(r);
    };
    match pool {
        // A pool's own thread: the barycenter's `install` on it then runs in place.
        Some(p) => p.spawn(job),
        None => {
            std::thread::Builder::new()
                .name("unioma-stage1".into())
                .spawn(job)
                .map_err(|e| PyRuntimeError::new_err(format!("cannot start a thread: {e}")))?;
        }
    }
    Ok(PendingConsensus { slot })
}

/// Where a background stage 1 leaves its result.
#[derive(Default)]
struct Slot {
    state: Mutex<State>,
    ready: Condvar,
}

#[derive(Default)]
enum State {
    #[default]
    Running,
    Ready(Result<Array2<f64>, String>),
    Read,
}

impl Slot {
    fn fill(&self, r: Result<Array2<f64>, String>) {
        *self.state.lock().unwrap_or_else(|e| e.into_inner()) = State::Ready(r);
        self.ready.notify_all();
    }
}

/// A stage 1 running in the background ([`input_consensus_start`]).
#[pyclass(frozen, module = "unioma._unioma")]
pub(crate) struct PendingConsensus {
    slot: Arc<Slot>,
}

#[pymethods]
impl PendingConsensus {
    /// Whether the result is there (`result` would not wait).
    fn done(&self) -> bool {
        !matches!(
            *self.slot.state.lock().unwrap_or_else(|e| e.into_inner()),
            State::Running
        )
    }

    /// `C*`, waiting (without the GIL) until it is there; raises `ValueError` for inputs that
    /// `input_consensus` refuses. Once only: a second call raises `RuntimeError`.
    fn result<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let take = |state: &mut State| match std::mem::replace(state, State::Read) {
            State::Running => {
                *state = State::Running;
                None
            }
            done => Some(done),
        };
        let mut got = take(&mut self.slot.state.lock().unwrap_or_else(|e| e.into_inner()));
        if got.is_none() {
            got = py.detach(|| {
                let mut state = self.slot.state.lock().unwrap_or_else(|e| e.into_inner());
                loop {
                    if let Some(done) = take(&mut state) {
                        return Some(done);
                    }
                    state = self
                        .slot
                        .ready
                        .wait(state)
                        .unwrap_or_else(|e| e.into_inner());
                }
            });
        }
        match got {
            Some(State::Ready(r)) => Ok(r.map_err(PyValueError::new_err)?.into_pyarray(py)),
            _ => Err(PyRuntimeError::new_err(
                "this stage 1's result was already read",
            )),
        }
    }

    fn __repr__(&self) -> String {
        let state = if self.done() { "done" } else { "running" };
        format!("<PendingConsensus {state}>")
    }
}
