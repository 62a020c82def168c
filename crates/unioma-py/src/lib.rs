//! `unioma._unioma`: the compiled core of the `unioma` Python package.
//!
//! Every function here is a thin adapter: it borrows the NumPy arrays (float64 views as they
//! are, C- or Fortran-ordered; float32 converted once), releases the GIL, calls `unioma_ot` /
//! `unioma_kernels`, and maps their typed errors to `ValueError` with the Rust message. The
//! POT-compatible argument handling lives in the Python layer (`python/unioma/gromov.py`).

mod data;
mod stage1;

use std::collections::HashMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex, OnceLock};

use ndarray::{Array2, ArrayView1, ArrayView2, ArrayView3, CowArray, Ix1, Ix2, Ix3};
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyList;
use rayon::prelude::*;
use unioma_kernels::{Tck, TckOptions};
use unioma_ot::{
    BarycenterInput, BarycenterOptions, CouplingStart, EntropicOptions, EntropicScheme, GwOptions,
    GwResult, GwSolver, Loss, Symmetry,
};

// ---------------------------------------------------------------------------------------------
// Arrays in, arrays out.

/// A borrowed float64 array, or a float32 one converted to float64 (the core is f64).
enum Input<'py, D: ndarray::Dimension> {
    F64(PyReadonlyArray<'py, f64, D>),
    F32(ndarray::Array<f64, D>),
}

impl<'py, D: ndarray::Dimension> Input<'py, D> {
    fn view(&self) -> ndarray::ArrayView<'_, f64, D> {
        match self {
            Input::F64(a) => a.as_array(),
            Input::F32(a) => a.view(),
        }
    }

    /// The values as an array of their own (float32 input: the converted copy it already is).
    fn into_owned(self) -> ndarray::Array<f64, D> {
        match self {
            Input::F64(a) => a.as_array().to_owned(),
            Input::F32(a) => a,
        }
    }
}

/// Refuses work whose arrays would need more than the memory budget (8 GiB, or
/// `UNIOMA_MEMORY_BUDGET`), before anything is allocated: a failed allocation would abort the
/// interpreter.
fn check_memory(what: impl FnOnce() -> String, bytes: u128) -> PyResult<()> {
    let budget = unioma_io::budget::budget().map_err(|e| PyValueError::new_err(e.to_string()))?;
    if bytes <= budget as u128 {
        // The usual case, on every call: no message built.
        return Ok(());
    }
    unioma_io::budget::check_with(budget, what(), bytes)
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

/// An input's own size against the budget, counted twice: the solvers copy (or convert) what
/// they are given and keep buffers of its size (a broadcast view of one value counts whole).
fn check_input_memory(name: &str, shape: &[usize]) -> PyResult<()> {
    let bytes = unioma_io::budget::array_bytes(shape, 8).saturating_mul(2);
    check_memory(|| format!("{name} of shape {shape:?}"), bytes)
}

/// A solve between structures of `n1` and `n2` points: the structures, the plan and about
/// five more `n1 x n2` arrays (gradient, products, the LP's buffers).
fn check_solve_memory(what: &str, n1: usize, n2: usize) -> PyResult<()> {
    let (a, b) = (n1 as u128, n2 as u128);
    let elements = a * a + b * b + 6 * a * b;
    check_memory(
        || format!("{what} of {n1} and {n2} points"),
        elements.saturating_mul(8),
    )
}

/// A barycenter of `size` points of the structures `cs`: the barycenter and its buffers, each
/// input's plan and its solve's buffers.
fn check_barycenter_memory(what: &str, size: usize, cs: &[Input<'_, Ix2>]) -> PyResult<()> {
    let largest = cs.iter().map(|c| c.view().nrows()).max().unwrap_or(0) as u128;
    let (size, count) = (size as u128, cs.len() as u128);
    check_memory(
        || format!("{what} of size {size} of {count} structures"),
        (size * size * 4 + count * 8 * size * largest).saturating_mul(8),
    )
}

/// `count` square arrays of side `n`.
fn check_square_memory(what: &str, n: usize, count: usize) -> PyResult<()> {
    let bytes = unioma_io::budget::array_bytes(&[n, n, count], 8);
    check_memory(|| format!("{what} ({count} arrays of {n} x {n})"), bytes)
}

fn input<'py, D: ndarray::Dimension>(
    name: &str,
    obj: &Bound<'py, PyAny>,
) -> PyResult<Input<'py, D>> {
    if let Ok(a) = obj.extract::<PyReadonlyArray<'py, f64, D>>() {
        check_input_memory(name, a.shape())?;
        return Ok(Input::F64(a));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray<'py, f32, D>>() {
        check_input_memory(name, a.shape())?;
        return Ok(Input::F32(a.as_array().mapv(f64::from)));
    }
    let what = match obj.cast::<numpy::PyUntypedArray>() {
        Ok(a) => format!(
            "a {}-d array of dtype {}",
            a.ndim(),
            a.dtype().str().map(|s| s.to_string()).unwrap_or_default()
        ),
        Err(_) => format!("{}", obj.get_type().name()?),
    };
    Err(PyTypeError::new_err(format!(
        "{name} must be a {}-d float32 or float64 numpy array, got {what}",
        D::NDIM.unwrap_or(0)
    )))
}

fn input2<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<Input<'py, Ix2>> {
    input::<Ix2>(name, obj)
}

/// Each of `objs` as an array named `name[i]` in errors.
fn inputs<'py, D: ndarray::Dimension>(
    name: &str,
    objs: &[Bound<'py, PyAny>],
) -> PyResult<Vec<Input<'py, D>>> {
    objs.iter()
        .enumerate()
        .map(|(i, o)| input::<D>(&format!("{name}[{i}]"), o))
        .collect()
}

/// The marginals `ps` of `count` structures (`None`: all uniform), one per structure.
fn marginals<'py>(
    ps: Option<&[Bound<'py, PyAny>]>,
    count: usize,
) -> PyResult<Option<Vec<Input<'py, Ix1>>>> {
    let Some(ps) = ps else { return Ok(None) };
    if ps.len() != count {
        return Err(PyValueError::new_err(format!(
            "ps has {} marginals for {count} structures",
            ps.len()
        )));
    }
    inputs("ps", ps).map(Some)
}

fn opt_input<'py, D: ndarray::Dimension>(
    name: &str,
    obj: Option<&Bound<'py, PyAny>>,
) -> PyResult<Option<Input<'py, D>>> {
    match obj {
        Some(o) if !o.is_none() => Ok(Some(input::<D>(name, o)?)),
        _ => Ok(None),
    }
}

/// The value named `value` among `options` (spelling, value), or a `ValueError` naming the
/// spellings.
fn choice<T: Copy>(what: &str, value: &str, options: &[(&str, T)]) -> PyResult<T> {
    options
        .iter()
        .find(|(name, _)| *name == value)
        .map(|(_, v)| *v)
        .ok_or_else(|| {
            let expected: Vec<String> = options.iter().map(|(n, _)| format!("'{n}'")).collect();
            PyValueError::new_err(format!(
                "unknown {what} '{value}' (expected {})",
                expected.join(" or ")
            ))
        })
}

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Whether every entry of `a` is finite (the branch-free scan where `a` is contiguous).
fn all_finite(a: &ArrayView2<'_, f64>) -> bool {
    match a.as_slice() {
        Some(s) => unioma_ot::first_non_finite(s).is_none(),
        None => a.iter().all(|v| v.is_finite()),
    }
}

/// Runs `f` without the GIL; a panic becomes a `RuntimeError` instead of unwinding into Python.
fn solve<T: Send, F: Send + FnOnce() -> T>(py: Python<'_>, f: F) -> PyResult<T> {
    py.detach(|| catch_unwind(AssertUnwindSafe(f)))
        .map_err(|p| PyRuntimeError::new_err(panic_message(p.as_ref())))
}

/// What a caught panic says, for the `RuntimeError` it becomes.
fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    let msg = p
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "unknown panic".into());
    format!("internal error in the unioma solver: {msg}")
}

fn loss_of(name: &str) -> PyResult<Loss> {
    name.parse().map_err(value_err)
}

fn symmetry_of(symmetric: Option<bool>) -> Symmetry {
    match symmetric {
        None => Symmetry::Auto,
        Some(true) => Symmetry::Symmetric,
        Some(false) => Symmetry::Asymmetric,
    }
}

fn gw_options(
    loss: &str,
    symmetric: Option<bool>,
    max_iter: usize,
    tol_rel: f64,
    tol_abs: f64,
) -> PyResult<GwOptions> {
    Ok(GwOptions {
        loss: loss_of(loss)?,
        symmetry: symmetry_of(symmetric),
        max_iter,
        tol_rel,
        tol_abs,
    })
}

/// The most threads a call may ask for: 8 per core (at least 64). Each count keeps its pool
/// for the life of the process, and a count in the thousands takes seconds just to start.
fn max_threads() -> usize {
    std::thread::available_parallelism()
        .map_or(8, |n| n.get() * 8)
        .max(64)
}

/// A pool of `threads` threads, or `None` for rayon's global pool (every core).
fn thread_pool(threads: Option<usize>) -> PyResult<Option<Arc<rayon::ThreadPool>>> {
    // One pool per thread count and process: starting threads on every call cost more than a
    // barycenter of a training batch (0.4-0.8 ms at N = 128). Keyed by the process id too, as
    // a forked child (a data loader's worker) has none of its parent's threads.
    type Pools = HashMap<(u32, usize), Arc<rayon::ThreadPool>>;
    static POOLS: OnceLock<Mutex<Pools>> = OnceLock::new();
    let most = max_threads();
    match threads {
        None => Ok(None),
        Some(0) => Err(PyValueError::new_err(
            "threads must be at least 1 (or None)",
        )),
        Some(n) if n > most => Err(PyValueError::new_err(format!(
            "threads must be at most {most} (8 per core of this machine), got {n}"
        ))),
        Some(n) => {
            let mut pools = POOLS
                .get_or_init(Default::default)
                .lock()
                .unwrap_or_else(|e| e.into_inner());
            let key = (std::process::id(), n);
            if let Some(pool) = pools.get(&key) {
                return Ok(Some(Arc::clone(pool)));
            }
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .thread_name(move |i| format!("unioma-{n}-{i}"))
                .build()
                .map(Arc::new)
                .map_err(|e| PyRuntimeError::new_err(format!("cannot start threads: {e}")))?;
            pools.insert(key, Arc::clone(&pool));
            Ok(Some(pool))
        }
    }
}

/// Runs `f` on `pool` (or the global pool).
fn on<T: Send>(pool: &Option<Arc<rayon::ThreadPool>>, f: impl FnOnce() -> T + Send) -> T {
    match pool {
        Some(p) => p.install(f),
        None => f(),
    }
}

type SolveOut<'py> = (Bound<'py, PyArray2<f64>>, f64, usize, bool);

fn solve_out(py: Python<'_>, r: GwResult) -> SolveOut<'_> {
    (r.plan.into_pyarray(py), r.value, r.iterations, r.converged)
}

// ---------------------------------------------------------------------------------------------
// Gromov–Wasserstein.

/// Exact GW by conditional gradient. Returns `(plan, value, iterations, converged)`.
#[pyfunction]
#[pyo3(signature = (c1, c2, p=None, q=None, loss="square_loss", symmetric=None, max_iter=10_000, tol_rel=1e-9, tol_abs=1e-9, g0=None))]
#[allow(clippy::too_many_arguments)]
fn gw<'py>(
    py: Python<'py>,
    c1: &Bound<'py, PyAny>,
    c2: &Bound<'py, PyAny>,
    p: Option<&Bound<'py, PyAny>>,
    q: Option<&Bound<'py, PyAny>>,
    loss: &str,
    symmetric: Option<bool>,
    max_iter: usize,
    tol_rel: f64,
    tol_abs: f64,
    g0: Option<&Bound<'py, PyAny>>,
) -> PyResult<SolveOut<'py>> {
    let opts = gw_options(loss, symmetric, max_iter, tol_rel, tol_abs)?;
    let (c1, c2) = (input2("C1", c1)?, input2("C2", c2)?);
    check_solve_memory("GW", c1.view().nrows(), c2.view().nrows())?;
    let (p, q) = (opt_input::<Ix1>("p", p)?, opt_input::<Ix1>("q", q)?);
    let g0 = opt_input::<Ix2>("G0", g0)?;
    let (c1v, c2v) = (c1.view(), c2.view());
    let (pv, qv) = (p.as_ref().map(|a| a.view()), q.as_ref().map(|a| a.view()));
    let g0v = g0.as_ref().map(|a| a.view());
    let r = solve(py, || {
        unioma_ot::gromov_wasserstein_from(c1v, c2v, pv, qv, g0v, &opts)
    })?
    .map_err(value_err)?;
    Ok(solve_out(py, r))
}

/// Fused GW by conditional gradient: `(1 - alpha) <M, T> + alpha GW(T)`. Returns `(plan,
/// value, linear_term, gw_term, iterations, converged)` (the two terms unweighted).
#[pyfunction]
#[pyo3(signature = (m, c1, c2, p=None, q=None, loss="square_loss", symmetric=None, alpha=0.5, max_iter=10_000, tol_rel=1e-9, tol_abs=1e-9, g0=None))]
#[allow(clippy::too_many_arguments)]
#[allow(clippy::type_complexity)]
fn fgw<'py>(
    py: Python<'py>,
    m: &Bound<'py, PyAny>,
    c1: &Bound<'py, PyAny>,
    c2: &Bound<'py, PyAny>,
    p: Option<&Bound<'py, PyAny>>,
    q: Option<&Bound<'py, PyAny>>,
    loss: &str,
    symmetric: Option<bool>,
    alpha: f64,
    max_iter: usize,
    tol_rel: f64,
    tol_abs: f64,
    g0: Option<&Bound<'py, PyAny>>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, f64, f64, f64, usize, bool)> {
    let opts = gw_options(loss, symmetric, max_iter, tol_rel, tol_abs)?;
    let (m, c1, c2) = (input2("M", m)?, input2("C1", c1)?, input2("C2", c2)?);
    check_solve_memory("fused GW", c1.view().nrows(), c2.view().nrows())?;
    let (p, q) = (opt_input::<Ix1>("p", p)?, opt_input::<Ix1>("q", q)?);
    let g0 = opt_input::<Ix2>("G0", g0)?;
    let (mv, c1v, c2v) = (m.view(), c1.view(), c2.view());
    let (pv, qv) = (p.as_ref().map(|a| a.view()), q.as_ref().map(|a| a.view()));
    let g0v = g0.as_ref().map(|a| a.view());
    let r = solve(py, || {
        unioma_ot::fused_gromov_wasserstein_from(mv, c1v, c2v, pv, qv, alpha, g0v, &opts)
    })?
    .map_err(value_err)?;
    Ok((
        r.plan.into_pyarray(py),
        r.value,
        r.linear_term,
        r.gw_term,
        r.iterations,
        r.converged,
    ))
}

type SemirelaxedOut<'py> = (
    Bound<'py, PyArray2<f64>>,
    f64,
    f64,
    f64,
    Bound<'py, numpy::PyArray1<f64>>,
    usize,
    bool,
);

fn semirelaxed_out(py: Python<'_>, r: unioma_ot::SemirelaxedGwResult) -> SemirelaxedOut<'_> {
    (
        r.plan.into_pyarray(py),
        r.value,
        r.linear_term,
        r.gw_term,
        r.q.into_pyarray(py),
        r.iterations,
        r.converged,
    )
}

/// Semi-relaxed (fused when `m` is given) GW by conditional gradient: only the first marginal
/// is constrained. Returns `(plan, value, linear_term, gw_term, q, iterations, converged)`.
#[pyfunction]
#[pyo3(signature = (m, c1, c2, p=None, loss="square_loss", symmetric=None, alpha=1.0, max_iter=10_000, tol_rel=1e-9, tol_abs=1e-9, g0=None))]
#[allow(clippy::too_many_arguments)]
fn srgw<'py>(
    py: Python<'py>,
    m: Option<&Bound<'py, PyAny>>,
    c1: &Bound<'py, PyAny>,
    c2: &Bound<'py, PyAny>,
    p: Option<&Bound<'py, PyAny>>,
    loss: &str,
    symmetric: Option<bool>,
    alpha: f64,
    max_iter: usize,
    tol_rel: f64,
    tol_abs: f64,
    g0: Option<&Bound<'py, PyAny>>,
) -> PyResult<SemirelaxedOut<'py>> {
    let opts = gw_options(loss, symmetric, max_iter, tol_rel, tol_abs)?;
    let m = opt_input::<Ix2>("M", m)?;
    let (c1, c2) = (input2("C1", c1)?, input2("C2", c2)?);
    check_solve_memory("semi-relaxed GW", c1.view().nrows(), c2.view().nrows())?;
    let p = opt_input::<Ix1>("p", p)?;
    let g0 = opt_input::<Ix2>("G0", g0)?;
    let mv = m.as_ref().map(|a| a.view());
    let (c1v, c2v) = (c1.view(), c2.view());
    let pv = p.as_ref().map(|a| a.view());
    let g0v = g0.as_ref().map(|a| a.view());
    let r = solve(py, || {
        let mut solver = unioma_ot::GwSolver::new();
        match mv {
            Some(mv) => solver.solve_semirelaxed_fused(mv, c1v, c2v, pv, alpha, g0v, &opts),
            None => solver.solve_semirelaxed(c1v, c2v, pv, g0v, &opts),
        }
    })?
    .map_err(value_err)?;
    Ok(semirelaxed_out(py, r))
}

/// Entropic semi-relaxed (fused when `m` is given) GW by mirror descent. Returns as [`srgw`].
#[pyfunction]
#[pyo3(signature = (m, c1, c2, p=None, loss="square_loss", symmetric=None, alpha=1.0, epsilon=0.1, max_iter=10_000, tol=1e-9, g0=None))]
#[allow(clippy::too_many_arguments)]
fn entropic_srgw<'py>(
    py: Python<'py>,
    m: Option<&Bound<'py, PyAny>>,
    c1: &Bound<'py, PyAny>,
    c2: &Bound<'py, PyAny>,
    p: Option<&Bound<'py, PyAny>>,
    loss: &str,
    symmetric: Option<bool>,
    alpha: f64,
    epsilon: f64,
    max_iter: usize,
    tol: f64,
    g0: Option<&Bound<'py, PyAny>>,
) -> PyResult<SemirelaxedOut<'py>> {
    let opts = unioma_ot::SemirelaxedEntropicOptions {
        epsilon,
        loss: loss_of(loss)?,
        symmetry: symmetry_of(symmetric),
        max_iter,
        tol,
    };
    let m = opt_input::<Ix2>("M", m)?;
    let (c1, c2) = (input2("C1", c1)?, input2("C2", c2)?);
    check_solve_memory("semi-relaxed GW", c1.view().nrows(), c2.view().nrows())?;
    let p = opt_input::<Ix1>("p", p)?;
    let g0 = opt_input::<Ix2>("G0", g0)?;
    let mv = m.as_ref().map(|a| a.view());
    let (c1v, c2v) = (c1.view(), c2.view());
    let pv = p.as_ref().map(|a| a.view());
    let g0v = g0.as_ref().map(|a| a.view());
    let r = solve(py, || match mv {
        Some(mv) => unioma_ot::entropic_semirelaxed_fused_gromov_wasserstein(
            mv, c1v, c2v, pv, alpha, g0v, &opts,
        ),
        None => unioma_ot::entropic_semirelaxed_gromov_wasserstein(c1v, c2v, pv, g0v, &opts),
    })?
    .map_err(value_err)?;
    Ok(semirelaxed_out(py, r))
}

type LowRankOut<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, numpy::PyArray1<f64>>,
    f64,
    f64,
    f64,
    usize,
    bool,
    usize,
);

/// Low-rank GW between point clouds (squared Euclidean costs kept factorised), from a seeded
/// random start or from `(q0, r0, g0)`. Returns `(Q, R, g, value, value_quad, value_unscaled,
/// iterations, converged, dykstra_unconverged)`.
#[pyfunction]
#[pyo3(signature = (xs, xt, a=None, b=None, rank=None, reg=0.0, alpha=1e-10, gamma_init="rescale", rescale_cost=true, stop_thr=1e-4, max_iter=1000, stop_thr_dykstra=1e-3, max_iter_dykstra=10_000, seed=49, q0=None, r0=None, g0=None))]
#[allow(clippy::too_many_arguments)]
fn lowrank_gw<'py>(
    py: Python<'py>,
    xs: &Bound<'py, PyAny>,
    xt: &Bound<'py, PyAny>,
    a: Option<&Bound<'py, PyAny>>,
    b: Option<&Bound<'py, PyAny>>,
    rank: Option<usize>,
    reg: f64,
    alpha: f64,
    gamma_init: &str,
    rescale_cost: bool,
    stop_thr: f64,
    max_iter: usize,
    stop_thr_dykstra: f64,
    max_iter_dykstra: usize,
    seed: u64,
    q0: Option<&Bound<'py, PyAny>>,
    r0: Option<&Bound<'py, PyAny>>,
    g0: Option<&Bound<'py, PyAny>>,
) -> PyResult<LowRankOut<'py>> {
    let opts = unioma_ot::LowRankOptions {
        rank,
        reg,
        alpha,
        gamma_init: gamma_init.parse().map_err(value_err)?,
        rescale_cost,
        stop_thr,
        max_iter,
        stop_thr_dykstra,
        max_iter_dykstra,
        seed,
    };
    let (xs, xt) = (input2("X_s", xs)?, input2("X_t", xt)?);
    let (a, b) = (opt_input::<Ix1>("a", a)?, opt_input::<Ix1>("b", b)?);
    let (q0, r0) = (opt_input::<Ix2>("Q0", q0)?, opt_input::<Ix2>("R0", r0)?);
    let g0 = opt_input::<Ix1>("g0", g0)?;
    let (xsv, xtv) = (xs.view(), xt.view());
    let (av, bv) = (a.as_ref().map(|v| v.view()), b.as_ref().map(|v| v.view()));
    let start = match (&q0, &r0, &g0) {
        (Some(q), Some(r), Some(g)) => Some(unioma_ot::LowRankStart {
            q: q.view(),
            r: r.view(),
            g: g.view(),
        }),
        (None, None, None) => None,
        _ => {
            return Err(PyValueError::new_err(
                "a start needs all three of Q0, R0 and g0",
            ))
        }
    };
    let r = solve(py, || match start {
        Some(s) => unioma_ot::lowrank_gromov_wasserstein_samples_from(xsv, xtv, av, bv, s, &opts),
        None => unioma_ot::lowrank_gromov_wasserstein_samples(xsv, xtv, av, bv, &opts),
    })?
    .map_err(value_err)?;
    Ok((
        r.q.into_pyarray(py),
        r.r.into_pyarray(py),
        r.g.into_pyarray(py),
        r.value,
        r.value_quad,
        r.value_unscaled,
        r.iterations,
        r.converged,
        r.dykstra_unconverged,
    ))
}

/// Entropic (PGD) or proximal-point (PPA) GW. Returns `(plan, value, iterations, converged)`.
#[pyfunction]
#[pyo3(signature = (c1, c2, p=None, q=None, loss="square_loss", epsilon=0.1, symmetric=None, solver="PGD", max_iter=1000, tol=1e-9, g0=None))]
#[allow(clippy::too_many_arguments)]
fn entropic_gw<'py>(
    py: Python<'py>,
    c1: &Bound<'py, PyAny>,
    c2: &Bound<'py, PyAny>,
    p: Option<&Bound<'py, PyAny>>,
    q: Option<&Bound<'py, PyAny>>,
    loss: &str,
    epsilon: f64,
    symmetric: Option<bool>,
    solver: &str,
    max_iter: usize,
    tol: f64,
    g0: Option<&Bound<'py, PyAny>>,
) -> PyResult<SolveOut<'py>> {
    let scheme = choice(
        "solver",
        solver,
        &[
            ("PGD", EntropicScheme::ProjectedGradient),
            ("PPA", EntropicScheme::ProximalPoint),
        ],
    )?;
    if !(tol.is_finite() && tol >= 0.0) {
        return Err(PyValueError::new_err(format!(
            "invalid option tol: must be finite and >= 0, got {tol}"
        )));
    }
    let opts = EntropicOptions {
        epsilon,
        loss: loss_of(loss)?,
        symmetry: symmetry_of(symmetric),
        scheme,
        max_iter,
        tol,
        ..EntropicOptions::default()
    };
    let (c1, c2) = (input2("C1", c1)?, input2("C2", c2)?);
    check_solve_memory("GW", c1.view().nrows(), c2.view().nrows())?;
    let (p, q) = (opt_input::<Ix1>("p", p)?, opt_input::<Ix1>("q", q)?);
    let g0 = opt_input::<Ix2>("G0", g0)?;
    let (c1v, c2v) = (c1.view(), c2.view());
    let (pv, qv) = (p.as_ref().map(|a| a.view()), q.as_ref().map(|a| a.view()));
    let g0v = g0.as_ref().map(|a| a.view());
    let r = solve(py, || {
        unioma_ot::entropic_gromov_wasserstein(c1v, c2v, pv, qv, g0v, &opts)
    })?
    .map_err(value_err)?;
    Ok(solve_out(py, r))
}

/// Weighted GW barycenter. Returns `(C, objective, values, couplings, iterations, converged)`.
#[pyfunction]
#[pyo3(signature = (cs, ps, weights, size, init, loss="square_loss", max_iter=1000, tol=1e-9, warm=false, threads=None))]
#[allow(clippy::too_many_arguments)]
#[allow(clippy::type_complexity)]
fn barycenter<'py>(
    py: Python<'py>,
    cs: Vec<Bound<'py, PyAny>>,
    ps: Option<Vec<Bound<'py, PyAny>>>,
    weights: Vec<f64>,
    size: usize,
    init: Option<&Bound<'py, PyAny>>,
    loss: &str,
    max_iter: usize,
    tol: f64,
    warm: bool,
    threads: Option<usize>,
) -> PyResult<(
    Bound<'py, PyArray2<f64>>,
    f64,
    Vec<f64>,
    Vec<Bound<'py, PyArray2<f64>>>,
    usize,
    bool,
)> {
    let cs: Vec<Input<'py, Ix2>> = inputs("Cs", &cs)?;
    check_barycenter_memory("a barycenter", size, &cs)?;
    let ps = marginals(ps.as_deref(), cs.len())?;
    let init = opt_input::<Ix2>("init_C", init)?;
    let inputs: Vec<BarycenterInput<'_>> = cs
        .iter()
        .enumerate()
        .map(|(i, c)| BarycenterInput {
            c: c.view(),
            p: ps.as_ref().map(|ps| ps[i].view()),
        })
        .collect();
    let opts = BarycenterOptions {
        loss: loss_of(loss)?,
        max_iter,
        tol_rel: tol,
        start: if warm {
            CouplingStart::Warm
        } else {
            CouplingStart::Cold
        },
        parallel: threads != Some(1),
        ..BarycenterOptions::default()
    };
    let pool = thread_pool(threads)?;
    let initv = init.as_ref().map(|a| a.view());
    let r = solve(py, || {
        on(&pool, || {
            unioma_ot::gw_barycenter(&inputs, &weights, size, initv, &opts)
        })
    })?
    .map_err(value_err)?;
    let couplings = r
        .couplings
        .into_iter()
        .map(|t| t.into_pyarray(py))
        .collect();
    Ok((
        r.c.into_pyarray(py),
        r.objective,
        r.values,
        couplings,
        r.iterations,
        r.converged,
    ))
}

type FusedBarycenterOut<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Vec<Bound<'py, PyArray2<f64>>>,
    Vec<f64>,
    Vec<(f64, f64)>,
    Vec<f64>,
    usize,
    bool,
);

/// The fused GW barycenter of attributed structures from `(init_c, init_x)`, POT's rounds and
/// rules. Returns `(X, C, couplings, values, errors, losses, rounds, converged)`.
#[pyfunction]
#[pyo3(signature = (cs, ys, ps, weights, p, init_c, init_x, alpha=0.5, loss="square_loss", symmetric=Some(true), max_iter=100, tol=1e-9, stop="barycenter", warm=false, fixed_structure=false, fixed_features=false))]
#[allow(clippy::too_many_arguments)]
fn fgw_barycenter<'py>(
    py: Python<'py>,
    cs: Vec<Bound<'py, PyAny>>,
    ys: Vec<Bound<'py, PyAny>>,
    ps: Option<Vec<Bound<'py, PyAny>>>,
    weights: Vec<f64>,
    p: Option<&Bound<'py, PyAny>>,
    init_c: &Bound<'py, PyAny>,
    init_x: &Bound<'py, PyAny>,
    alpha: f64,
    loss: &str,
    symmetric: Option<bool>,
    max_iter: usize,
    tol: f64,
    stop: &str,
    warm: bool,
    fixed_structure: bool,
    fixed_features: bool,
) -> PyResult<FusedBarycenterOut<'py>> {
    if cs.len() != ys.len() {
        return Err(PyValueError::new_err(format!(
            "{} structures Cs for {} feature matrices Ys",
            cs.len(),
            ys.len()
        )));
    }
    let stop = choice(
        "stop criterion",
        stop,
        &[
            ("barycenter", unioma_ot::FusedStop::Barycenter),
            ("loss", unioma_ot::FusedStop::Loss),
        ],
    )?;
    let cs: Vec<Input<'py, Ix2>> = inputs("Cs", &cs)?;
    let ys: Vec<Input<'py, Ix2>> = inputs("Ys", &ys)?;
    let ps = marginals(ps.as_deref(), cs.len())?;
    let p = opt_input::<Ix1>("p", p)?;
    let (c0, x0) = (input2("init_C", init_c)?, input2("init_X", init_x)?);
    check_barycenter_memory("a fused barycenter", c0.view().nrows(), &cs)?;
    let inputs: Vec<unioma_ot::FusedInput<'_>> = cs
        .iter()
        .zip(&ys)
        .enumerate()
        .map(|(i, (c, y))| unioma_ot::FusedInput {
            c: c.view(),
            y: y.view(),
            p: ps.as_ref().map(|ps| ps[i].view()),
        })
        .collect();
    let opts = unioma_ot::FusedBarycenterOptions {
        alpha,
        max_iter,
        tol,
        stop,
        warm,
        fixed_structure,
        fixed_features,
        gw: GwOptions {
            loss: loss_of(loss)?,
            symmetry: symmetry_of(symmetric),
            ..GwOptions::default()
        },
    };
    let (pv, c0v, x0v) = (p.as_ref().map(|a| a.view()), c0.view(), x0.view());
    let r = solve(py, || {
        unioma_ot::fgw_barycenter(&inputs, &weights, pv, c0v, x0v, &opts)
    })?
    .map_err(value_err)?;
    let couplings = r
        .couplings
        .into_iter()
        .map(|t| t.into_pyarray(py))
        .collect();
    Ok((
        r.x.into_pyarray(py),
        r.c.into_pyarray(py),
        couplings,
        r.values,
        r.errors,
        r.losses,
        r.iterations,
        r.converged,
    ))
}

/// The trainer's consensus of `kernels`: their weighted barycenter (uniform marginals,
/// warm-started couplings, `iters` rounds, no cold restart) on `threads`, whose first round
/// starts from `starts` (`p qᵀ` where a start is `None` or missing). Runs where it is called:
/// the caller releases the GIL.
fn trainer_consensus(
    kernels: &[ArrayView2<'_, f64>],
    weights: &[f64],
    size: usize,
    starts: &[Option<ArrayView2<'_, f64>>],
    (iters, gw_max_iter): (usize, usize),
    threads: Option<usize>,
    pool: &Option<Arc<rayon::ThreadPool>>,
) -> unioma_ot::Result<Array2<f64>> {
    let opts = BarycenterOptions {
        max_iter: iters,
        gw: GwOptions {
            max_iter: gw_max_iter,
            symmetry: Symmetry::Symmetric,
            ..GwOptions::default()
        },
        start: CouplingStart::Warm,
        final_cold_restart: false,
        parallel: threads != Some(1),
        ..BarycenterOptions::default()
    };
    let inputs: Vec<BarycenterInput<'_>> = kernels
        .iter()
        .map(|&c| BarycenterInput { c, p: None })
        .collect();
    on(pool, || {
        unioma_ot::gw_barycenter_from(&inputs, weights, size, None, starts, &opts).map(|r| r.c)
    })
}

/// The consensus `C*` as the trainer builds it: the weighted barycenter of the input kernels
/// (uniform marginals, warm-started couplings, `iters` outer iterations).
#[pyfunction]
#[pyo3(signature = (kernels, weights, size, iters=5, gw_max_iter=10_000, threads=None, starts=None))]
#[allow(clippy::too_many_arguments)]
fn consensus<'py>(
    py: Python<'py>,
    kernels: Vec<Bound<'py, PyAny>>,
    weights: Vec<f64>,
    size: usize,
    iters: usize,
    gw_max_iter: usize,
    threads: Option<usize>,
    starts: Option<Vec<Option<Bound<'py, PyAny>>>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let ks: Vec<Input<'py, Ix2>> = inputs("kernels", &kernels)?;
    check_square_memory("the consensus", size, ks.len() + 4)?;
    // Each modality's first coupling (size x n_m), or `p qᵀ` where `None`.
    let starts = starts.unwrap_or_default();
    if !starts.is_empty() && starts.len() != ks.len() {
        return Err(PyValueError::new_err(format!(
            "starts has {} entries for {} kernels",
            starts.len(),
            ks.len()
        )));
    }
    let starts: Vec<Option<Input<'py, Ix2>>> = starts
        .iter()
        .enumerate()
        .map(|(i, s)| {
            s.as_ref()
                .map(|s| input2(&format!("starts[{i}]"), s))
                .transpose()
        })
        .collect::<PyResult<_>>()?;
    let start_views: Vec<Option<ArrayView2<'_, f64>>> = starts
        .iter()
        .map(|s| s.as_ref().map(|s| s.view()))
        .collect();
    let views: Vec<ArrayView2<'_, f64>> = ks.iter().map(|k| k.view()).collect();
    let pool = thread_pool(threads)?;
    let c = solve(py, || {
        trainer_consensus(
            &views,
            &weights,
            size,
            &start_views,
            (iters, gw_max_iter),
            threads,
            &pool,
        )
    })?
    .map_err(value_err)?;
    Ok(c.into_pyarray(py))
}

/// One problem of a batch, borrowed.
struct Pair<'a> {
    c1: ArrayView2<'a, f64>,
    c2: ArrayView2<'a, f64>,
    p: Option<ArrayView1<'a, f64>>,
    q: Option<ArrayView1<'a, f64>>,
}

fn batch_solve(
    py: Python<'_>,
    pairs: &[Pair<'_>],
    opts: &GwOptions,
    threads: Option<usize>,
) -> PyResult<Vec<unioma_ot::Result<GwResult>>> {
    let pool = thread_pool(threads)?;
    solve(py, || {
        on(&pool, || {
            pairs
                .par_iter()
                .map_init(GwSolver::new, |s, pb| {
                    s.solve(pb.c1, pb.c2, pb.p, pb.q, None, opts)
                })
                .collect()
        })
    })
}

/// All-pairs GW values of `cs` (with marginals `ps`), `len(cs) x len(cs)`, zero diagonal.
/// Each unordered pair is solved once (`GW(C_i, C_j)` for `i < j`) and mirrored.
#[pyfunction]
#[pyo3(signature = (cs, ps=None, loss="square_loss", symmetric=None, max_iter=10_000, tol_rel=1e-9, tol_abs=1e-9, threads=None))]
#[allow(clippy::too_many_arguments)]
fn gw_pairwise<'py>(
    py: Python<'py>,
    cs: Vec<Bound<'py, PyAny>>,
    ps: Option<Vec<Option<Bound<'py, PyAny>>>>,
    loss: &str,
    symmetric: Option<bool>,
    max_iter: usize,
    tol_rel: f64,
    tol_abs: f64,
    threads: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let opts = gw_options(loss, symmetric, max_iter, tol_rel, tol_abs)?;
    let cs: Vec<Input<'py, Ix2>> = inputs("Cs", &cs)?;
    let largest = cs.iter().map(|c| c.view().nrows()).max().unwrap_or(0);
    check_solve_memory("GW pairs", largest, largest)?;
    let n = cs.len();
    for (i, c) in cs.iter().enumerate() {
        let (r, k) = c.view().dim();
        if r == 0 || r != k {
            return Err(PyValueError::new_err(format!(
                "Cs[{i}] must be a non-empty square matrix, got shape ({r}, {k})"
            )));
        }
    }
    let ps: Vec<Option<Input<'py, Ix1>>> = match ps {
        None => (0..n).map(|_| None).collect(),
        Some(ps) => {
            if ps.len() != n {
                return Err(PyValueError::new_err(format!(
                    "ps has {} marginals for {n} structures",
                    ps.len()
                )));
            }
            ps.iter()
                .enumerate()
                .map(|(i, p)| opt_input::<Ix1>(&format!("ps[{i}]"), p.as_ref()))
                .collect::<PyResult<_>>()?
        }
    };
    let mut index = Vec::with_capacity(n * n.saturating_sub(1) / 2);
    let mut pairs = Vec::with_capacity(index.capacity());
    for i in 0..n {
        for j in i + 1..n {
            index.push((i, j));
            pairs.push(Pair {
                c1: cs[i].view(),
                c2: cs[j].view(),
                p: ps[i].as_ref().map(|a| a.view()),
                q: ps[j].as_ref().map(|a| a.view()),
            });
        }
    }
    let out = batch_solve(py, &pairs, &opts, threads)?;
    let mut d = Array2::<f64>::zeros((n, n));
    for ((i, j), r) in index.into_iter().zip(out) {
        let r = r.map_err(|e| PyValueError::new_err(format!("pair ({i}, {j}): {e}")))?;
        d[[i, j]] = r.value;
        d[[j, i]] = r.value;
    }
    Ok(d.into_pyarray(py))
}

/// GW of every `(C1, C2[, p, q])` of `pairs`. Returns a list of `(value, plan)`.
#[pyfunction]
#[pyo3(signature = (pairs, loss="square_loss", symmetric=None, max_iter=10_000, tol_rel=1e-9, tol_abs=1e-9, threads=None))]
#[allow(clippy::too_many_arguments)]
fn gw_batch<'py>(
    py: Python<'py>,
    pairs: &Bound<'py, PyList>,
    loss: &str,
    symmetric: Option<bool>,
    max_iter: usize,
    tol_rel: f64,
    tol_abs: f64,
    threads: Option<usize>,
) -> PyResult<Vec<(f64, Bound<'py, PyArray2<f64>>)>> {
    let opts = gw_options(loss, symmetric, max_iter, tol_rel, tol_abs)?;
    type Held<'py> = (
        Input<'py, Ix2>,
        Input<'py, Ix2>,
        Option<Input<'py, Ix1>>,
        Option<Input<'py, Ix1>>,
    );
    let mut held: Vec<Held<'py>> = Vec::with_capacity(pairs.len());
    for (k, item) in pairs.iter().enumerate() {
        let parts: Vec<Bound<'py, PyAny>> = item.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "pairs[{k}] must be a tuple (C1, C2) or (C1, C2, p, q)"
            ))
        })?;
        if parts.len() != 2 && parts.len() != 4 {
            return Err(PyValueError::new_err(format!(
                "pairs[{k}] has {} items; expected (C1, C2) or (C1, C2, p, q)",
                parts.len()
            )));
        }
        let c1 = input2(&format!("pairs[{k}] C1"), &parts[0])?;
        let c2 = input2(&format!("pairs[{k}] C2"), &parts[1])?;
        let (p, q) = if parts.len() == 4 {
            (
                opt_input::<Ix1>(&format!("pairs[{k}] p"), Some(&parts[2]))?,
                opt_input::<Ix1>(&format!("pairs[{k}] q"), Some(&parts[3]))?,
            )
        } else {
            (None, None)
        };
        held.push((c1, c2, p, q));
    }
    let problems: Vec<Pair<'_>> = held
        .iter()
        .map(|(c1, c2, p, q)| Pair {
            c1: c1.view(),
            c2: c2.view(),
            p: p.as_ref().map(|a| a.view()),
            q: q.as_ref().map(|a| a.view()),
        })
        .collect();
    let out = batch_solve(py, &problems, &opts, threads)?;
    out.into_iter()
        .enumerate()
        .map(|(k, r)| {
            let r = r.map_err(|e| PyValueError::new_err(format!("pairs[{k}]: {e}")))?;
            Ok((r.value, r.plan.into_pyarray(py)))
        })
        .collect()
}

/// GW value and gradients w.r.t. `C1` and `C2` at a fixed plan. Returns `(value, dC1, dC2)`.
#[pyfunction]
#[pyo3(signature = (c1, c2, plan, loss="square_loss"))]
#[allow(clippy::type_complexity)]
fn fixed_plan_gradients<'py>(
    py: Python<'py>,
    c1: &Bound<'py, PyAny>,
    c2: &Bound<'py, PyAny>,
    plan: &Bound<'py, PyAny>,
    loss: &str,
) -> PyResult<(f64, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
    let loss = loss_of(loss)?;
    let (c1, c2, t) = (input2("C1", c1)?, input2("C2", c2)?, input2("T", plan)?);
    check_solve_memory("fixed-plan gradients", c1.view().nrows(), c2.view().nrows())?;
    let (c1v, c2v, tv) = (c1.view(), c2.view(), t.view());
    let g =
        solve(py, || unioma_ot::fixed_plan_gradients(c1v, c2v, tv, loss))?.map_err(value_err)?;
    Ok((
        g.value,
        g.grad_c1.into_pyarray(py),
        g.grad_c2.into_pyarray(py),
    ))
}

// ---------------------------------------------------------------------------------------------
// Kernels.

/// `exp(-gamma |x_i - x_j|²)` of the rows of `x` (standardised per dimension first when
/// `standardize`); gamma by the median heuristic when `None`. Returns `(K, gamma)`.
#[pyfunction]
#[pyo3(signature = (x, gamma=None, standardize=false))]
fn rbf<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    gamma: Option<f64>,
    standardize: bool,
) -> PyResult<(Bound<'py, PyArray2<f64>>, f64)> {
    let x = input2("X", x)?;
    let xv = x.view();
    check_square_memory("the RBF kernel of X", xv.nrows(), 2)?;
    let (k, g) = solve(py, || -> unioma_kernels::Result<(Array2<f64>, f64)> {
        let z: CowArray<'_, f64, Ix2> = if standardize {
            let st = unioma_kernels::Standardizer::fit(xv)?;
            st.transform(xv)?.into()
        } else {
            xv.into()
        };
        unioma_kernels::rbf_kernel(z.view(), gamma)
    })?
    .map_err(value_err)?;
    Ok((k.into_pyarray(py), g))
}

/// `F Fᵀ` of the rows of `f` divided by its diagonal (`K_ij / sqrt(K_ii K_jj)`; 0 where a row
/// is zero): the trainer's input kernel of TCK posterior features.
#[pyfunction]
fn unit_gram<'py>(py: Python<'py>, f: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let f = input2("F", f)?;
    let fv = f.view();
    check_square_memory("the kernel of F", fv.nrows(), 2)?;
    let k = solve(py, || unioma_kernels::unit_diagonal(&fv.dot(&fv.t())))?;
    Ok(k.into_pyarray(py))
}

/// Grads (each in its embeddings' dtype) and plans of [`embedding_gw_terms`].
type TermsOut<'py> = (
    Vec<f64>,
    Vec<Bound<'py, PyAny>>,
    Option<Vec<Bound<'py, PyArray2<f64>>>>,
);

/// The GW terms `d_m = GW(C*, K_z^m)` of each modality's raw embeddings `zs[m]` (`(N, d_m)`)
/// against the consensus `cstar` (`N x N`), each with `∂d_m/∂z_m` in closed form, the couplings
/// held fixed: at the pairing of samples (`couplings="pairing"`), or solved by exact GW
/// (uniform marginals, `C*` symmetrised, from the pairing with `start="pairing"`, else from
/// `p qᵀ`) and held. One call for all modalities, on rayon's threads without the GIL: the
/// training step's `K_z` forward and backward. `names` label the modalities in errors. Returns
/// `(values, grads, plans)`, each gradient in its embeddings' dtype, `plans` `None` at the
/// pairing.
#[pyfunction]
#[pyo3(signature = (cstar, zs, names, kernel="rbf", gamma_max=16.0, couplings="pairing", start="pairing", max_iter=1000))]
#[allow(clippy::too_many_arguments)]
fn embedding_gw_terms<'py>(
    py: Python<'py>,
    cstar: &Bound<'py, PyAny>,
    zs: Vec<Bound<'py, PyAny>>,
    names: Vec<String>,
    kernel: &str,
    gamma_max: f64,
    couplings: &str,
    start: &str,
    max_iter: usize,
) -> PyResult<TermsOut<'py>> {
    use unioma_kernels::embedding::{Embeddings, Kernel};
    let kernel = choice(
        "embedding kernel",
        kernel,
        &[
            ("rbf", Kernel::Rbf { gamma_max }),
            ("cosine", Kernel::Cosine),
        ],
    )?;
    let solved = choice(
        "couplings",
        couplings,
        &[("pairing", false), ("solved", true)],
    )?;
    let from_pairing = choice(
        "coupling start",
        start,
        &[("pairing", true), ("product", false)],
    )?;
    if names.len() != zs.len() {
        return Err(PyValueError::new_err(format!(
            "{} names for {} embeddings",
            names.len(),
            zs.len()
        )));
    }
    let c = input2("cstar", cstar)?;
    let zs = inputs::<Ix2>("zs", &zs)?;
    let rows = zs.iter().map(|z| z.view().nrows()).max().unwrap_or(0);
    // Per modality `K_z`, `d²`, the term's matrix and the consensus's copy (solved couplings:
    // a GW solve each, in parallel).
    check_square_memory(
        "the embedding kernels of a batch",
        rows,
        6 * zs.len().max(1),
    )?;
    let (cv, zv): (_, Vec<_>) = (c.view(), zs.iter().map(|z| z.view()).collect());
    let opts = gw_options("square_loss", Some(true), max_iter, 1e-9, 1e-9)?;
    let terms = solve(py, || {
        // Checked once here rather than named as every modality's error below.
        if cv.nrows() != cv.ncols() || !all_finite(&cv) {
            return Err(format!(
                "cstar must be a square matrix of finite values, got shape {:?}",
                cv.shape()
            ));
        }
        let sym = solved.then(|| (&cv + &cv.t()) * 0.5);
        let term = |(z, name): (&ArrayView2<'_, f64>, &String)| -> Result<_, String> {
            let at = |e: &dyn std::fmt::Display| format!("embeddings of '{name}': {e}");
            if !all_finite(z) {
                let ((i, j), v) = z
                    .indexed_iter()
                    .find(|(_, v)| !v.is_finite())
                    .expect("a non-finite entry");
                return Err(format!(
                    "embeddings of '{name}' hold NaN or infinite values ({v} at [{i}, {j}])"
                ));
            }
            let emb = Embeddings::new(*z, kernel).map_err(|e| at(&e))?;
            let plan = match &sym {
                Some(sym) => {
                    let n = sym.nrows();
                    let k = emb.kernel();
                    let start = from_pairing.then(|| Array2::<f64>::eye(n) / n as f64);
                    let r = unioma_ot::gromov_wasserstein_from(
                        sym.view(),
                        k.view(),
                        None,
                        None,
                        start.as_ref().filter(|_| k.nrows() == n).map(|s| s.view()),
                        &opts,
                    )
                    .map_err(|e| at(&e))?;
                    Some(r.plan)
                }
                _ => None,
            };
            let t = emb
                .term(cv, plan.as_ref().map(|p| p.view()))
                .map_err(|e| at(&e))?;
            Ok((t.value, t.grad, plan))
        };
        // Small batches run here: handing a 0.1 ms job to rayon's sleeping workers costs
        // about as much as the job (solved couplings and large batches are worth it).
        if solved || cv.nrows() >= 512 {
            zv.par_iter()
                .zip(names.par_iter())
                .map(term)
                .collect::<Result<Vec<_>, String>>()
        } else {
            zv.iter().zip(names.iter()).map(term).collect()
        }
    })?
    .map_err(PyValueError::new_err)?;
    let values = terms.iter().map(|t| t.0).collect();
    let mut grads = Vec::with_capacity(terms.len());
    let mut plans = solved.then(|| Vec::with_capacity(terms.len()));
    for ((_, g, p), z) in terms.into_iter().zip(&zs) {
        // A float32 caller gets float32 back: the cast it would make, done here.
        grads.push(match z {
            Input::F32(_) => g.mapv(|v| v as f32).into_pyarray(py).into_any(),
            Input::F64(_) => g.into_pyarray(py).into_any(),
        });
        if let (Some(ps), Some(p)) = (plans.as_mut(), p) {
            ps.push(p.into_pyarray(py));
        }
    }
    Ok((values, grads, plans))
}

/// The entropic OT plan of a cost matrix `(n1, n2)` with uniform marginals (log-domain
/// Sinkhorn, `max_iter` sweeps at most; rows exact, columns within `tol` in L1): Pairwise-OT's
/// plan. Returns `(plan, iterations, converged)`.
#[pyfunction]
#[pyo3(signature = (cost, eps, max_iter=1000, tol=1e-9))]
fn entropic_plan<'py>(
    py: Python<'py>,
    cost: &Bound<'py, PyAny>,
    eps: f64,
    max_iter: usize,
    tol: f64,
) -> PyResult<(Bound<'py, PyArray2<f64>>, usize, bool)> {
    if !(eps.is_finite() && eps > 0.0) {
        return Err(PyValueError::new_err(format!(
            "eps must be positive and finite, got {eps}"
        )));
    }
    let c = input2("cost", cost)?;
    let cv = c.view();
    let (n1, n2) = cv.dim();
    if n1 == 0 || n2 == 0 || cv.iter().any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "cost must be a non-empty finite matrix, got shape ({n1}, {n2})"
        )));
    }
    let (plan, iterations, converged) = solve(py, || {
        let flat: Vec<f64> = cv.iter().copied().collect();
        let (a, b) = (vec![1.0 / n1 as f64; n1], vec![1.0 / n2 as f64; n2]);
        let mut log_plan = vec![0.0; n1 * n2];
        let mut s = unioma_ot::LogSinkhorn::new();
        s.solve(&a, &b, &flat, eps, max_iter, tol, &mut log_plan);
        let plan = Array2::from_shape_vec((n1, n2), log_plan.iter().map(|l| l.exp()).collect())
            .expect("n1 x n2 values");
        (plan, s.iterations, s.converged)
    })?;
    Ok((plan.into_pyarray(py), iterations, converged))
}

/// Linear CKA between two kernels of the same samples.
#[pyfunction]
fn cka(py: Python<'_>, k1: &Bound<'_, PyAny>, k2: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (a, b) = (input2("K1", k1)?, input2("K2", k2)?);
    let (av, bv) = (a.view(), b.view());
    solve(py, || unioma_kernels::cka(av, bv))?.map_err(value_err)
}

/// Mean fraction of shared `k` nearest neighbours (largest similarity) of two kernels.
#[pyfunction]
#[pyo3(signature = (k1, k2, k=10))]
fn knn_overlap(
    py: Python<'_>,
    k1: &Bound<'_, PyAny>,
    k2: &Bound<'_, PyAny>,
    k: usize,
) -> PyResult<f64> {
    let (a, b) = (input2("K1", k1)?, input2("K2", k2)?);
    let (av, bv) = (a.view(), b.view());
    solve(py, || unioma_kernels::knn_overlap(av, bv, k))?.map_err(value_err)
}

/// A fitted Time Series Cluster Kernel (the Python class `unioma.kernels.Tck` wraps it).
#[pyclass(module = "unioma._unioma", name = "TckModel", frozen)]
struct TckModel {
    model: Tck,
}

fn series<'py>(x: &Bound<'py, PyAny>) -> PyResult<Input<'py, Ix3>> {
    input::<Ix3>("X", x)
}

#[pymethods]
impl TckModel {
    /// Fits on `(N, T, V)` series (NaN = missing). Returns `(model, features)`.
    #[staticmethod]
    #[pyo3(signature = (x, components=None, randomisations=30, min_n=0.8, min_v=None, max_v=None, min_t=6, max_t=None, iterations=20, seed=0))]
    #[allow(clippy::too_many_arguments)]
    fn fit<'py>(
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        components: Option<usize>,
        randomisations: usize,
        min_n: f64,
        min_v: Option<usize>,
        max_v: Option<usize>,
        min_t: usize,
        max_t: Option<usize>,
        iterations: usize,
        seed: u64,
    ) -> PyResult<(TckModel, Bound<'py, PyArray2<f64>>)> {
        let opts = TckOptions {
            components,
            randomisations,
            min_n,
            min_v,
            max_v,
            min_t,
            max_t,
            iterations,
            seed,
        };
        let x = series(x)?;
        let xv: ArrayView3<'_, f64> = x.view();
        let (model, f) = solve(py, || Tck::fit(xv, &opts))?.map_err(value_err)?;
        Ok((TckModel { model }, f.into_pyarray(py)))
    }

    /// Normalised posterior features `(N, width)` of series shaped like the training ones.
    fn features<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let x = series(x)?;
        let xv = x.view();
        let f = solve(py, || self.model.features(xv))?.map_err(value_err)?;
        Ok(f.into_pyarray(py))
    }

    /// Number of mixtures (the diagonal of the unnormalised kernel).
    #[getter]
    fn ensemble_size(&self) -> usize {
        self.model.ensemble_size()
    }

    /// Width of the feature vectors.
    #[getter]
    fn width(&self) -> usize {
        self.model.width()
    }

    /// `(T, V)` of the series the model was fitted on.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.model.t, self.model.v)
    }

    fn to_json(&self) -> String {
        self.model.to_json()
    }

    #[staticmethod]
    fn from_json(s: &str) -> PyResult<TckModel> {
        Ok(TckModel {
            model: Tck::from_json(s).map_err(value_err)?,
        })
    }
}

/// Refuses `bytes` of arrays beyond the memory budget with a `ValueError` naming `what`: for
/// the Python wrappers, before they allocate a start or a copy.
#[pyfunction]
fn _check_memory(what: &str, bytes: f64) -> PyResult<()> {
    let bytes = if bytes.is_finite() && bytes >= 0.0 {
        bytes as u128
    } else {
        u128::MAX
    };
    check_memory(|| what.to_string(), bytes)
}

/// Whether `a` is a borrowed view (no copy) when passed as a structure matrix: float64 of any
/// memory order is read in place; float32 is converted.
#[pyfunction]
fn _borrows(a: &Bound<'_, PyAny>) -> PyResult<bool> {
    Ok(matches!(input2("a", a)?, Input::F64(_)))
}

#[pyfunction]
fn _marginal_tol() -> f64 {
    unioma_ot::MARGINAL_SUM_TOL
}

#[pymodule]
fn _unioma(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(gw, m)?)?;
    m.add_function(wrap_pyfunction!(entropic_gw, m)?)?;
    m.add_function(wrap_pyfunction!(fgw, m)?)?;
    m.add_function(wrap_pyfunction!(srgw, m)?)?;
    m.add_function(wrap_pyfunction!(entropic_srgw, m)?)?;
    m.add_function(wrap_pyfunction!(lowrank_gw, m)?)?;
    m.add_function(wrap_pyfunction!(barycenter, m)?)?;
    m.add_function(wrap_pyfunction!(consensus, m)?)?;
    m.add_function(wrap_pyfunction!(stage1::input_consensus, m)?)?;
    m.add_function(wrap_pyfunction!(stage1::input_consensus_start, m)?)?;
    m.add_class::<stage1::PendingConsensus>()?;
    m.add_function(wrap_pyfunction!(fgw_barycenter, m)?)?;
    m.add_function(wrap_pyfunction!(gw_pairwise, m)?)?;
    m.add_function(wrap_pyfunction!(gw_batch, m)?)?;
    m.add_function(wrap_pyfunction!(fixed_plan_gradients, m)?)?;
    m.add_function(wrap_pyfunction!(rbf, m)?)?;
    m.add_function(wrap_pyfunction!(unit_gram, m)?)?;
    m.add_function(wrap_pyfunction!(entropic_plan, m)?)?;
    m.add_function(wrap_pyfunction!(embedding_gw_terms, m)?)?;
    m.add_function(wrap_pyfunction!(data::standardize, m)?)?;
    m.add_function(wrap_pyfunction!(data::pooled_pixels, m)?)?;
    m.add_class::<data::DatasetHandle>()?;
    m.add_function(wrap_pyfunction!(cka, m)?)?;
    m.add_function(wrap_pyfunction!(knn_overlap, m)?)?;
    m.add_function(wrap_pyfunction!(_borrows, m)?)?;
    m.add_function(wrap_pyfunction!(_check_memory, m)?)?;
    m.add_function(wrap_pyfunction!(_marginal_tol, m)?)?;
    m.add_class::<TckModel>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
