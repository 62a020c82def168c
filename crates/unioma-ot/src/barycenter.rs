//! Weighted GW barycenter `argmin_C sum_s w_s GW(C, C_s)` by block-coordinate descent:
//! couplings by Frank–Wolfe (warm-started from the previous outer iteration's couplings, each
//! input keeping its own warm LP state), then the closed-form update of `C`
//! (square loss: `C = sum_s w_s T_s C_s T_sᵀ ⊘ ppᵀ`; KL: `C = exp(sum_s w_s T_s log(C_s) T_sᵀ ⊘ ppᵀ)`).
//! Both steps never increase the objective, so the loop stops when it stops decreasing.

use ndarray::{Array2, ArrayView1, ArrayView2};
use rayon::prelude::*;

use crate::error::{OtError, Result};
use crate::grad::plan_permutation;
use crate::gw::{C1Shift, CoreResult, GwOptions, GwSolver, Structures, Symmetry};
use crate::linalg::{gemm, gemm_bt};
use crate::loss::Loss;
use crate::validate;

/// One input structure and its marginal (uniform when `None`).
#[derive(Debug, Clone, Copy)]
pub struct BarycenterInput<'a> {
    /// Square structure matrix.
    pub c: ArrayView2<'a, f64>,
    /// Its marginal.
    pub p: Option<ArrayView1<'a, f64>>,
}

/// How each outer iteration starts its coupling solves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum CouplingStart {
    /// From the previous outer iteration's couplings (cheapest, monotone; can settle early in
    /// a poor local optimum). Stops at the first iteration that does not decrease the objective.
    Warm,
    /// From `p qᵀ` in every iteration, as POT does. The objective is then not monotone: the
    /// loop stops after `patience` iterations without improvement (so it never cycles to the
    /// cap), then polishes its best iterate with warm iterations, which only descend.
    #[default]
    Cold,
    /// Both, keeping the lower value per input (twice the solves, monotone).
    Best,
}

/// Options of the barycenter loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarycenterOptions {
    /// Element loss.
    pub loss: Loss,
    /// Outer iterations (coupling solves + update) at most.
    pub max_iter: usize,
    /// Stop when the weighted objective decreases by less than this, relatively.
    pub tol_rel: f64,
    /// Options of each coupling solve (its `loss` is overridden by `loss`).
    pub gw: GwOptions,
    /// Solve the couplings of the inputs on rayon's threads.
    pub parallel: bool,
    /// With [`CouplingStart::Warm`]: re-solve each final GW from `p qᵀ` too and report the
    /// lower value (the other modes already solve from `p qᵀ` in every iteration).
    pub final_cold_restart: bool,
    /// Start of the coupling solves in each outer iteration.
    pub start: CouplingStart,
    /// With [`CouplingStart::Cold`]: iterations without improvement before stopping.
    pub patience: usize,
}

impl Default for BarycenterOptions {
    fn default() -> Self {
        BarycenterOptions {
            loss: Loss::Square,
            max_iter: 100,
            tol_rel: 1e-6,
            gw: GwOptions::default(),
            parallel: true,
            final_cold_restart: true,
            start: CouplingStart::Cold,
            patience: 10,
        }
    }
}

/// Outcome of a barycenter computation.
#[derive(Debug, Clone, PartialEq)]
pub struct BarycenterResult {
    /// The barycenter, `size×size`.
    pub c: Array2<f64>,
    /// `sum_s w_s GW(C, C_s)` at the returned `C`.
    pub objective: f64,
    /// `GW(C, C_s)` per input.
    pub values: Vec<f64>,
    /// Couplings `T_s` (`size×n_s`) achieving `values`.
    pub couplings: Vec<Array2<f64>>,
    /// Rounds of coupling solves run: outer iterations, the evaluation of the final `C` and any
    /// polishing passes.
    pub iterations: usize,
    /// Whether the objective stopped decreasing before the cap.
    pub converged: bool,
}

struct Input {
    c: Vec<f64>,
    n: usize,
    p: Vec<f64>,
}

/// Computes the weighted barycenter of `inputs` with `weights` (non-negative, summing to 1),
/// of `size` points with uniform marginal, starting from `init` or from the weighted mean of
/// the inputs that have `size` points.
///
/// ```
/// use ndarray::array;
/// use unioma_ot::{gw_barycenter, BarycenterInput, BarycenterOptions};
/// let a = array![[0.0, 1.0], [1.0, 0.0]];
/// let b = array![[0.0, 3.0], [3.0, 0.0]];
/// let inputs = [BarycenterInput { c: a.view(), p: None }, BarycenterInput { c: b.view(), p: None }];
/// let r = gw_barycenter(&inputs, &[0.5, 0.5], 2, None, &BarycenterOptions::default()).unwrap();
/// assert!((r.c[[0, 1]] - 2.0).abs() < 1e-9);
/// ```
///
/// Inputs of extreme magnitude (beyond about 1e120 or below 1e-120) are solved divided by a
/// common power of two and the result scaled back; a result beyond `f64`'s range is refused.
pub fn gw_barycenter(
    inputs: &[BarycenterInput<'_>],
    weights: &[f64],
    size: usize,
    init: Option<ArrayView2<'_, f64>>,
    opts: &BarycenterOptions,
) -> Result<BarycenterResult> {
    gw_barycenter_from(inputs, weights, size, init, &[], opts)
}

/// [`gw_barycenter`] whose first round of coupling solves starts from `starts[s]` (`size x n_s`,
/// with the marginals `1/size` and input `s`'s; `None` or a missing entry: `p qᵀ`); later rounds
/// start as [`CouplingStart`] says. A start that is already optimal for the first `C` stops the
/// barycenter after its first round (no coupling moved and the C they give is the start's), and
/// Frank–Wolfe only descends from it, so the result is never worse than the start's objective:
/// the way to start from a known pairing of the points.
///
/// ```
/// use ndarray::{array, Array2};
/// use unioma_ot::{gw_barycenter_from, BarycenterInput, BarycenterOptions, CouplingStart};
/// let a = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let inputs = [BarycenterInput { c: a.view(), p: None }; 2];
/// let pairing = Array2::<f64>::eye(3) / 3.0;
/// let opts = BarycenterOptions { start: CouplingStart::Warm, ..BarycenterOptions::default() };
/// let starts = [Some(pairing.view()), Some(pairing.view())];
/// let r = gw_barycenter_from(&inputs, &[0.5, 0.5], 3, None, &starts, &opts).unwrap();
/// // The pairing is optimal here: one round, no confirming second one.
/// assert!(r.objective < 1e-12 && r.iterations == 1);
/// ```
pub fn gw_barycenter_from(
    inputs: &[BarycenterInput<'_>],
    weights: &[f64],
    size: usize,
    init: Option<ArrayView2<'_, f64>>,
    starts: &[Option<ArrayView2<'_, f64>>],
    opts: &BarycenterOptions,
) -> Result<BarycenterResult> {
    if size
        .checked_mul(size)
        .is_none_or(|c| c > isize::MAX as usize / 8)
    {
        return Err(OtError::InvalidOption {
            name: "size",
            reason: format!("{size} points make a barycenter larger than memory can address"),
        });
    }
    let reach = validate::max_abs(inputs.iter().map(|i| i.c).chain(init));
    let scale = validate::pow2_scale(reach);
    // As in GwSolver::solve: square losses whose terms overflow are refused by the solver.
    if scale == 1.0 || (opts.loss == Loss::Square && !(reach * reach).is_finite()) {
        return barycenter_in_range(inputs, weights, size, init, starts, opts);
    }
    let cs: Vec<Array2<f64>> = inputs.iter().map(|i| i.c.mapv(|v| v / scale)).collect();
    let scaled: Vec<BarycenterInput<'_>> = cs
        .iter()
        .zip(inputs)
        .map(|(c, i)| BarycenterInput {
            c: c.view(),
            p: i.p,
        })
        .collect();
    let init = init.map(|c| c.mapv(|v| v / scale));
    let mut r = barycenter_in_range(
        &scaled,
        weights,
        size,
        init.as_ref().map(|c| c.view()),
        starts,
        opts,
    )?;
    let f = match opts.loss {
        Loss::Square => scale * scale,
        Loss::Kl => scale,
    };
    r.c.mapv_inplace(|v| v * scale);
    r.objective *= f;
    r.values.iter_mut().for_each(|v| *v *= f);
    if !(r.objective.is_finite() && r.c.iter().all(|v| v.is_finite())) {
        return Err(OtError::Numerical {
            stage: "barycenter",
            reason: format!(
                "the result exceeds f64's range once scaled back from entries divided by {scale:e}; rescale the inputs"
            ),
        });
    }
    Ok(r)
}

fn barycenter_in_range(
    inputs: &[BarycenterInput<'_>],
    weights: &[f64],
    size: usize,
    init: Option<ArrayView2<'_, f64>>,
    starts: &[Option<ArrayView2<'_, f64>>],
    opts: &BarycenterOptions,
) -> Result<BarycenterResult> {
    if inputs.is_empty() {
        return Err(OtError::Empty { name: "inputs" });
    }
    if size == 0 {
        return Err(OtError::InvalidOption {
            name: "size",
            reason: "must be at least 1".into(),
        });
    }
    if opts.max_iter == 0 {
        return Err(OtError::InvalidOption {
            name: "max_iter",
            reason: "must be at least 1".into(),
        });
    }
    if !(opts.tol_rel.is_finite() && opts.tol_rel >= 0.0) {
        return Err(OtError::InvalidOption {
            name: "tol_rel",
            reason: format!("must be finite and >= 0, got {}", opts.tol_rel),
        });
    }
    check_weights(weights, inputs.len())?;
    let gw_opts = GwOptions {
        loss: opts.loss,
        ..opts.gw
    };
    gw_opts.check()?;
    let mut data = Vec::with_capacity(inputs.len());
    for (index, inp) in inputs.iter().enumerate() {
        let checked = (|| {
            let (c, n) = validate::square_matrix("input structure", inp.c)?;
            let p = validate::marginal("of the input", inp.p, n, "its structure")?;
            // Inputs are the second argument of GW(C, C_s): named as the input, not as `C2`.
            opts.loss.check_domain(&[], 0, &c, n).map_err(|e| match e {
                OtError::KlDomain {
                    requirement,
                    index,
                    value,
                    ..
                } => OtError::KlDomain {
                    name: "the input structure",
                    requirement,
                    index,
                    value,
                },
                other => other,
            })?;
            Ok(Input { c, n, p })
        })();
        data.push(checked.map_err(|source| OtError::BarycenterInput {
            index,
            source: Box::new(source),
        })?);
    }
    let pb = vec![1.0 / size as f64; size];
    let mut c = match init {
        Some(c0) => {
            let (c0, n0) = validate::square_matrix("init", c0)?;
            if n0 != size {
                return Err(OtError::ShapeMismatch {
                    name: "init",
                    got: n0,
                    expected: size,
                    against: "size",
                });
            }
            if opts.loss == Loss::Kl {
                if let Some(k) = c0.iter().position(|&v| v < 0.0) {
                    return Err(OtError::KlDomain {
                        name: "init",
                        requirement: "non-negative",
                        index: (k / size, k % size),
                        value: c0[k],
                    });
                }
            }
            c0
        }
        None => default_init(&data, weights, &pb, opts.loss),
    };
    // The barycenter stays symmetric when its start and all inputs are.
    let symmetry = if crate::linalg::is_symmetric_rel(&c, size)
        && data
            .iter()
            .all(|d| crate::linalg::is_symmetric_rel(&d.c, d.n))
    {
        Symmetry::Symmetric
    } else {
        Symmetry::Asymmetric
    };
    let mut couplings_of = Couplings {
        solvers: (0..data.len()).map(|_| GwSolver::new()).collect(),
        problems: vec![None; data.len()],
        last_c: None,
        data: &data,
        size,
        pb: &pb,
        opts: gw_opts,
        symmetry,
        parallel: opts.parallel,
    };
    let none = vec![None; data.len()];
    if starts.len() > data.len() {
        return Err(OtError::ShapeMismatch {
            name: "starts",
            got: starts.len(),
            expected: data.len(),
            against: "inputs",
        });
    }
    let mut couplings: Vec<Option<Vec<f64>>> = none.clone();
    let mut sigmas: Vec<Option<Vec<usize>>> = vec![None; data.len()];
    for (index, (slot, start)) in couplings.iter_mut().zip(starts).enumerate() {
        let Some(t) = start else { continue };
        let checked = (|| {
            let d = &data[index];
            if t.dim() != (size, d.n) {
                return Err(OtError::InvalidOption {
                    name: "init",
                    reason: format!(
                        "the start coupling is {:?}, the barycenter and input need ({size}, {})",
                        t.dim(),
                        d.n
                    ),
                });
            }
            let plan: Vec<f64> = t.iter().copied().collect();
            validate::plan_marginals(&plan, &pb, &d.p, 1e-8)?;
            Ok(plan)
        })();
        *slot = Some(checked.map_err(|source| OtError::BarycenterInput {
            index,
            source: Box::new(source),
        })?);
    }
    let mut best: Option<(f64, Vec<f64>, Vec<CoreResult>)> = None;
    let mut stall = 0;
    let mut converged = false;
    let mut it = 0;
    loop {
        it += 1;
        // A given start applies to the first round in every mode.
        let warm_start = if opts.start == CouplingStart::Cold && it > 1 {
            &none
        } else {
            &couplings
        };
        let mut results = couplings_of.solve(&c, warm_start)?;
        if opts.start == CouplingStart::Best && it > 1 {
            let cold = couplings_of.solve(&c, &none)?;
            keep_lower(&mut results, cold);
        }
        let obj: f64 = results.iter().zip(weights).map(|(r, w)| w * r.value).sum();
        let best_obj = best.as_ref().map_or(f64::INFINITY, |b| b.0);
        let improved = !best_obj.is_finite() || best_obj - obj > opts.tol_rel * best_obj.abs();
        // No coupling moved from its warm start: the C these couplings give is this round's own
        // (then the next round would only repeat it; checked after the update below).
        let unmoved = opts.start != CouplingStart::Cold
            && results
                .iter()
                .zip(warm_start)
                .all(|(r, w)| w.as_ref().is_some_and(|w| *w == r.plan));
        for ((slot, sigma), r) in couplings.iter_mut().zip(&mut sigmas).zip(&results) {
            *slot = Some(r.plan.clone());
            sigma.clone_from(&r.sigma);
        }
        if obj < best_obj {
            best = Some((obj, c.clone(), results));
        }
        stall = if improved { 0 } else { stall + 1 };
        let limit = if opts.start == CouplingStart::Cold {
            opts.patience.max(1)
        } else {
            1
        };
        if stall >= limit {
            converged = true;
            break;
        }
        // The solve after the last update evaluates the final C.
        if it > opts.max_iter {
            break;
        }
        let c_next = update(&data, weights, &couplings, &sigmas, size, &pb, opts.loss);
        if unmoved && same_up_to_rounding(&c_next, &c) {
            // The start was already optimal for this C, and this C is the one it gives.
            converged = true;
            break;
        }
        c = c_next;
    }
    let (mut best_obj, mut c, mut results) = best.expect("at least one outer iteration");
    if opts.start == CouplingStart::Cold {
        // Warm block-coordinate descent from the best iterate: monotone, so it only helps;
        // at most max_iter passes, counted in the iterations.
        for _ in 0..opts.max_iter {
            it += 1;
            let warm: Vec<Option<Vec<f64>>> =
                results.iter().map(|r| Some(r.plan.clone())).collect();
            let sigmas: Vec<Option<Vec<usize>>> = results.iter().map(|r| r.sigma.clone()).collect();
            let c_next = update(&data, weights, &warm, &sigmas, size, &pb, opts.loss);
            let next = couplings_of.solve(&c_next, &warm)?;
            let obj: f64 = next.iter().zip(weights).map(|(r, w)| w * r.value).sum();
            if best_obj - obj <= opts.tol_rel * best_obj.abs() {
                break;
            }
            (best_obj, c, results) = (obj, c_next, next);
        }
    }
    if opts.final_cold_restart && opts.start == CouplingStart::Warm {
        let cold = couplings_of.solve(&c, &none)?;
        keep_lower(&mut results, cold);
    }
    let values: Vec<f64> = results.iter().map(|r| r.value).collect();
    let objective = values.iter().zip(weights).map(|(v, w)| v * w).sum();
    let couplings = results
        .into_iter()
        .zip(&data)
        .map(|(r, d)| Array2::from_shape_vec((size, d.n), r.plan).expect("size×n plan"))
        .collect();
    Ok(BarycenterResult {
        c: Array2::from_shape_vec((size, size), c).expect("size×size"),
        objective,
        values,
        couplings,
        iterations: it,
        converged,
    })
}

fn keep_lower(results: &mut [CoreResult], other: Vec<CoreResult>) {
    for (r, o) in results.iter_mut().zip(other) {
        if o.value < r.value {
            *r = o;
        }
    }
}

fn check_weights(weights: &[f64], n: usize) -> Result<()> {
    if weights.len() != n {
        return Err(OtError::ShapeMismatch {
            name: "weights",
            got: weights.len(),
            expected: n,
            against: "inputs",
        });
    }
    if let Some(i) = weights.iter().position(|w| !(w.is_finite() && *w >= 0.0)) {
        return Err(OtError::InvalidOption {
            name: "weights",
            reason: format!(
                "weight {i} is {}; weights must be finite and >= 0",
                weights[i]
            ),
        });
    }
    let sum: f64 = weights.iter().sum();
    let tol = validate::marginal_sum_tol(weights.len());
    if (sum - 1.0).abs() > tol {
        return Err(OtError::NotNormalised {
            name: "weights",
            sum,
            tol,
        });
    }
    Ok(())
}

/// The coupling solves of one barycenter run: one warm solver per input.
struct Couplings<'a> {
    solvers: Vec<GwSolver>,
    /// Each input's prepared problem, built in the first round; later rounds swap in `C`.
    problems: Vec<Option<Structures>>,
    /// The `C` of the last round, which every solver's state refers to.
    last_c: Option<Vec<f64>>,
    data: &'a [Input],
    size: usize,
    pb: &'a [f64],
    opts: GwOptions,
    symmetry: Symmetry,
    parallel: bool,
}

impl Couplings<'_> {
    /// `GW(C, C_s)` for every input, each from its start (`None`: from p qᵀ).
    fn solve(&mut self, c: &[f64], starts: &[Option<Vec<f64>>]) -> Result<Vec<CoreResult>> {
        let (size, pb, opts, symmetry) = (self.size, self.pb, &self.opts, self.symmetry);
        // Where C moved since the last round: a solve from its last vertex updates its cross
        // term by the change instead of recomputing it.
        let shift = self.last_c.as_deref().map(|old_c1| C1Shift {
            old_c1,
            changed: old_c1.iter().zip(c).filter(|(a, b)| a != b).count(),
        });
        // Rounds after the first swap `C` into each input's problem: its checks and constant
        // once for all of them.
        let first = if self.problems.iter().any(Option::is_some) {
            Some(Structures::first_part(c, size, pb, opts.loss)?)
        } else {
            None
        };
        type Job<'j> = (
            (&'j mut GwSolver, &'j mut Option<Structures>),
            (&'j Input, &'j Option<Vec<f64>>),
        );
        let job = |((solver, problem), (d, t0)): Job<'_>| -> Result<CoreResult> {
            let s = match (problem.as_mut(), first) {
                (Some(s), Some(c0_1)) => {
                    s.replace_c1(c, c0_1)?;
                    s
                }
                // Symmetry was checked once, of the start and every input.
                _ => problem.insert(Structures::with_symmetry(
                    c.to_vec(),
                    size,
                    d.c.clone(),
                    d.n,
                    pb.to_vec(),
                    d.p.clone(),
                    opts.loss,
                    symmetry == Symmetry::Symmetric,
                )?),
            };
            Ok(solver.solve_prepared_after(s, t0.as_deref(), shift, opts))
        };
        let results = if self.parallel {
            self.solvers
                .par_iter_mut()
                .zip(self.problems.par_iter_mut())
                .zip(self.data.par_iter().zip(starts.par_iter()))
                .map(job)
                .collect()
        } else {
            self.solvers
                .iter_mut()
                .zip(self.problems.iter_mut())
                .zip(self.data.iter().zip(starts.iter()))
                .map(job)
                .collect()
        };
        match &mut self.last_c {
            Some(last) => last.copy_from_slice(c),
            None => self.last_c = Some(c.to_vec()),
        }
        results
    }
}

/// `acc += w · T C_s Tᵀ` for a `size×n` coupling (O(size²) when `T` is a scaled permutation,
/// given as `sigma` or found in `t`).
fn add_transported(
    acc: &mut [f64],
    w: f64,
    t: &[f64],
    sigma: Option<&[usize]>,
    cs: &[f64],
    size: usize,
    n: usize,
) {
    let found;
    let sigma = match sigma {
        Some(s) => Some(s),
        None => {
            found = plan_permutation(t, size, n);
            found.as_deref()
        }
    };
    if let Some(sigma) = sigma {
        let w = w / (size * size) as f64;
        for (row, &si) in acc.chunks_exact_mut(size).zip(sigma) {
            let src = &cs[si * n..(si + 1) * n];
            for (a, &sk) in row.iter_mut().zip(sigma) {
                *a += w * src[sk];
            }
        }
        return;
    }
    let mut tmp = vec![0.0; size * n];
    gemm(size, n, n, 1.0, t, cs, 0.0, &mut tmp);
    gemm_bt(size, n, size, w, &tmp, t, 1.0, acc);
}

/// The closed-form update of `C` from the couplings (`sigmas[s]`: coupling `s` as a
/// permutation, when known).
fn update(
    data: &[Input],
    weights: &[f64],
    couplings: &[Option<Vec<f64>>],
    sigmas: &[Option<Vec<usize>>],
    size: usize,
    pb: &[f64],
    loss: Loss,
) -> Vec<f64> {
    let mut acc = vec![0.0; size * size];
    for (((d, w), t), sigma) in data.iter().zip(weights).zip(couplings).zip(sigmas) {
        if *w == 0.0 {
            continue;
        }
        let t = t.as_ref().expect("couplings solved before the update");
        let cs: std::borrow::Cow<'_, [f64]> = match loss {
            Loss::Square => std::borrow::Cow::Borrowed(&d.c),
            Loss::Kl => d.c.iter().map(|v| v.ln()).collect(),
        };
        add_transported(&mut acc, *w, t, sigma.as_deref(), &cs, size, d.n);
    }
    for i in 0..size {
        for k in 0..size {
            let v = acc[i * size + k] / (pb[i] * pb[k]);
            acc[i * size + k] = match loss {
                Loss::Square => v,
                Loss::Kl => v.exp(),
            };
        }
    }
    acc
}

/// Weighted mean of the inputs of `size` points (the samples are paired: identity coupling);
/// when none has that size, all inputs mapped through their north-west-corner couplings.
/// Entrywise equal to 1e-12 of the larger magnitude: the same barycenter up to the rounding of
/// two ways of computing it (the weighted mean of the start, the update from the couplings).
fn same_up_to_rounding(a: &[f64], b: &[f64]) -> bool {
    let scale = a.iter().chain(b).fold(0.0f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-12 * scale)
}

fn default_init(data: &[Input], weights: &[f64], pb: &[f64], loss: Loss) -> Vec<f64> {
    let size = pb.len();
    let same: Vec<usize> = (0..data.len())
        .filter(|&s| data[s].n == size && weights[s] > 0.0)
        .collect();
    let chosen: Vec<usize> = if same.is_empty() {
        (0..data.len()).collect()
    } else {
        same
    };
    let wsum: f64 = chosen.iter().map(|&s| weights[s]).sum();
    let mut couplings = vec![None; data.len()];
    let mut sigmas = vec![None; data.len()];
    for &s in &chosen {
        // Equal marginals: the north-west corner is the identity pairing, applied in O(n²).
        if data[s].p == pb {
            couplings[s] = Some(Vec::new());
            sigmas[s] = Some((0..size).collect());
        } else {
            couplings[s] = Some(northwest(pb, &data[s].p));
        }
    }
    let mut w = vec![0.0; data.len()];
    for &s in &chosen {
        w[s] = if wsum > 0.0 {
            weights[s] / wsum
        } else {
            1.0 / chosen.len() as f64
        };
    }
    update(data, &w, &couplings, &sigmas, size, pb, loss)
}

/// The north-west-corner coupling of `a` and `b` in index order, dense.
fn northwest(a: &[f64], b: &[f64]) -> Vec<f64> {
    let (n1, n2) = (a.len(), b.len());
    let mut t = vec![0.0; n1 * n2];
    let (mut i, mut j) = (0, 0);
    let (mut ra, mut rb) = (a[0], b[0]);
    while i < n1 && j < n2 {
        let f = ra.min(rb);
        t[i * n2 + j] += f;
        ra -= f;
        rb -= f;
        if ra <= rb {
            i += 1;
            if i < n1 {
                ra = a[i];
            }
        } else {
            j += 1;
            if j < n2 {
                rb = b[j];
            }
        }
    }
    t
}
