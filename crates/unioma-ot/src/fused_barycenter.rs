//! The fused GW barycenter of attributed structures (Vayer et al. 2019; POT's
//! `ot.gromov.fgw_barycenters`): a structure `C` (`N x N`) and node features `X` (`N x d`)
//! minimising `sum_s lambda_s FGW_alpha((X, C, p), (Y_s, C_s, p_s))`, by block coordinate
//! descent: each round solves every input's fused GW coupling `T_s` (`N x n_s`, feature cost
//! the squared Euclidean distances between `X` and `Y_s`), then updates
//! `X = sum_s lambda_s T_s Y_s / p` and `C = sum_s lambda_s T_s C_s T_sᵀ / (p pᵀ)` (square loss;
//! KL: `exp` of the same average of `log C_s`). The rounds, inner solves and stopping rules are
//! POT's, so from the same start the result is POT's to rounding.

use ndarray::{Array1, Array2, ArrayView1, ArrayView2, Axis};

use crate::error::{OtError, Result};
use crate::fused::fused_gromov_wasserstein_from;
use crate::gw::GwOptions;
use crate::loss::Loss;

/// One attributed structure.
#[derive(Debug, Clone, Copy)]
pub struct FusedInput<'a> {
    /// Its structure, `n_s x n_s`.
    pub c: ArrayView2<'a, f64>,
    /// Its node features, `n_s x d`.
    pub y: ArrayView2<'a, f64>,
    /// Its node weights (`None`: uniform).
    pub p: Option<ArrayView1<'a, f64>>,
}

/// When the rounds stop (POT's `stop_criterion`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FusedStop {
    /// When `|X - X_prev|_F` or `|C - C_prev|_F` is at most `tol` (a fixed block counts as 0).
    #[default]
    Barycenter,
    /// When the sum of the inputs' FGW values changes by at most `tol` relatively.
    Loss,
}

/// Options of [`fgw_barycenter`]; the defaults are POT's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedBarycenterOptions {
    /// Trade-off of the fused cost, in `[0, 1]` (1: structure only).
    pub alpha: f64,
    /// Rounds at most (also each inner solve's Frank–Wolfe cap, as POT).
    pub max_iter: usize,
    /// Stopping threshold.
    pub tol: f64,
    /// Stopping rule.
    pub stop: FusedStop,
    /// Start each round's solves at the previous round's couplings (else at `p p_sᵀ`).
    pub warm: bool,
    /// Keep `C` at its start.
    pub fixed_structure: bool,
    /// Keep `X` at its start.
    pub fixed_features: bool,
    /// Element loss and symmetry of the inner solves; their `max_iter` is `max_iter` and
    /// their tolerances POT's (relative 1e-5, absolute 0).
    pub gw: GwOptions,
}

impl Default for FusedBarycenterOptions {
    fn default() -> Self {
        FusedBarycenterOptions {
            alpha: 0.5,
            max_iter: 100,
            tol: 1e-9,
            stop: FusedStop::Barycenter,
            warm: false,
            fixed_structure: false,
            fixed_features: false,
            gw: GwOptions {
                symmetry: crate::gw::Symmetry::Symmetric,
                ..GwOptions::default()
            },
        }
    }
}

/// What [`fgw_barycenter`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedBarycenterResult {
    /// Node features, `N x d`.
    pub x: Array2<f64>,
    /// Structure, `N x N`.
    pub c: Array2<f64>,
    /// The last round's couplings `T_s` (`N x n_s`), solved before its update.
    pub couplings: Vec<Array2<f64>>,
    /// The last round's FGW values per input.
    pub values: Vec<f64>,
    /// Rounds run.
    pub iterations: usize,
    /// Whether the stopping rule was met before `max_iter`.
    pub converged: bool,
    /// `|X - X_prev|_F` and `|C - C_prev|_F` per round (`Barycenter` rule).
    pub errors: Vec<(f64, f64)>,
    /// The sum of the inputs' FGW values per round (before its update).
    pub losses: Vec<f64>,
}

fn invalid(name: &'static str, reason: String) -> OtError {
    OtError::InvalidOption { name, reason }
}

/// Squared Euclidean distances between the rows of `x` (`N x d`) and `y` (`n x d`).
fn sq_distances(x: ArrayView2<'_, f64>, y: ArrayView2<'_, f64>) -> Array2<f64> {
    let xx: Array1<f64> = x.rows().into_iter().map(|r| r.dot(&r)).collect();
    let yy: Array1<f64> = y.rows().into_iter().map(|r| r.dot(&r)).collect();
    let mut d = x.dot(&y.t()) * -2.0;
    for (i, mut row) in d.rows_mut().into_iter().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (*v + xx[i] + yy[j]).max(0.0);
        }
    }
    d
}

/// The fused GW barycenter of `inputs` with weights `weights`, from the structure `init_c`
/// (`N x N`) and features `init_x` (`N x d`), barycenter weights `p` (`None`: uniform).
///
/// ```
/// use ndarray::{array, Array2};
/// use unioma_ot::{fgw_barycenter, FusedBarycenterOptions, FusedInput};
/// let c = array![[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]];
/// let y = array![[0.0], [1.0], [2.0]];
/// let input = FusedInput { c: c.view(), y: y.view(), p: None };
/// let (c0, x0) = (Array2::from_elem((3, 3), 0.5), Array2::zeros((3, 1)));
/// let r = fgw_barycenter(&[input, input], &[0.5, 0.5], None, c0.view(), x0.view(),
///     &FusedBarycenterOptions::default()).unwrap();
/// assert!(r.values.iter().all(|v| *v < 1e-9)); // two copies of one graph: the graph itself
/// ```
pub fn fgw_barycenter(
    inputs: &[FusedInput<'_>],
    weights: &[f64],
    p: Option<ArrayView1<'_, f64>>,
    init_c: ArrayView2<'_, f64>,
    init_x: ArrayView2<'_, f64>,
    opts: &FusedBarycenterOptions,
) -> Result<FusedBarycenterResult> {
    if inputs.is_empty() {
        return Err(invalid("inputs", "no structures given".into()));
    }
    if weights.len() != inputs.len() {
        return Err(OtError::ShapeMismatch {
            name: "weights",
            got: weights.len(),
            expected: inputs.len(),
            against: "inputs",
        });
    }
    if let Some(w) = weights.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
        return Err(invalid(
            "weights",
            format!("must be finite and >= 0, got {w}"),
        ));
    }
    if !(0.0..=1.0).contains(&opts.alpha) {
        return Err(invalid(
            "alpha",
            format!("must be in [0, 1], got {}", opts.alpha),
        ));
    }
    if opts.max_iter == 0 {
        return Err(invalid("max_iter", "must be at least 1".into()));
    }
    if !(opts.tol.is_finite() && opts.tol >= 0.0) {
        return Err(invalid(
            "tol",
            format!("must be finite and >= 0, got {}", opts.tol),
        ));
    }
    let n = init_c.nrows();
    if init_c.ncols() != n || n == 0 {
        return Err(invalid(
            "init_C",
            format!("must be a non-empty square matrix, got {:?}", init_c.dim()),
        ));
    }
    let d = inputs[0].y.ncols();
    if init_x.dim() != (n, d) {
        return Err(invalid(
            "init_X",
            format!(
                "must be {n} x {d} (N x the features' width), got {:?}",
                init_x.dim()
            ),
        ));
    }
    for (s, input) in inputs.iter().enumerate() {
        let (ns, ds) = input.y.dim();
        if input.c.dim() != (ns, ns) || ds != d {
            return Err(OtError::BarycenterInput {
                index: s,
                source: Box::new(invalid(
                    "Ys",
                    format!(
                        "features {:?} for a structure {:?}: need n_s x {d} with C_s n_s x n_s",
                        input.y.dim(),
                        input.c.dim()
                    ),
                )),
            });
        }
        if input.y.iter().any(|v| !v.is_finite()) {
            return Err(OtError::BarycenterInput {
                index: s,
                source: Box::new(invalid("Ys", "features hold NaN or infinite values".into())),
            });
        }
    }
    if init_x.iter().chain(init_c.iter()).any(|v| !v.is_finite()) {
        return Err(invalid(
            "init_C / init_X",
            "the start holds NaN or infinite values".into(),
        ));
    }
    let pb: Array1<f64> = match p {
        Some(p) => {
            if p.len() != n {
                return Err(OtError::ShapeMismatch {
                    name: "p",
                    got: p.len(),
                    expected: n,
                    against: "init_C",
                });
            }
            if p.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(invalid(
                    "p",
                    "the barycenter's weights must be positive and finite".into(),
                ));
            }
            p.to_owned()
        }
        None => Array1::from_elem(n, 1.0 / n as f64),
    };
    let inner = GwOptions {
        max_iter: opts.max_iter,
        tol_rel: 1e-5,
        tol_abs: 0.0,
        ..opts.gw
    };
    let logs: Vec<Array2<f64>> = if opts.gw.loss == Loss::Kl {
        inputs
            .iter()
            .map(|i| i.c.mapv(|v| v.max(1e-16).ln()))
            .collect()
    } else {
        Vec::new()
    };
    let (mut c, mut x) = (init_c.to_owned(), init_x.to_owned());
    let mut couplings: Vec<Array2<f64>> = Vec::new();
    let mut values = Vec::new();
    let mut errors = Vec::new();
    let mut losses = Vec::new();
    let (mut converged, mut it) = (false, 0);
    let mut prev_loss = 1e15;
    let outer = pb
        .view()
        .insert_axis(Axis(1))
        .dot(&pb.view().insert_axis(Axis(0)));
    while it < opts.max_iter {
        it += 1;
        let mut next = Vec::with_capacity(inputs.len());
        values.clear();
        for (s, input) in inputs.iter().enumerate() {
            let m = sq_distances(x.view(), input.y);
            let start = if opts.warm {
                couplings.get(s).map(|t| t.view())
            } else {
                None
            };
            let r = fused_gromov_wasserstein_from(
                m.view(),
                c.view(),
                input.c,
                Some(pb.view()),
                input.p,
                opts.alpha,
                start,
                &inner,
            )
            .map_err(|e| OtError::BarycenterInput {
                index: s,
                source: Box::new(e),
            })?;
            values.push(r.value);
            next.push(r.plan);
        }
        couplings = next;
        losses.push(values.iter().sum::<f64>());
        let (x_prev, c_prev) = (x.clone(), c.clone());
        if !opts.fixed_features {
            let mut acc = Array2::<f64>::zeros((n, d));
            for ((t, input), w) in couplings.iter().zip(inputs).zip(weights) {
                acc.scaled_add(*w, &t.dot(&input.y));
            }
            x = acc / pb.view().insert_axis(Axis(1));
        }
        if !opts.fixed_structure {
            let mut acc = Array2::<f64>::zeros((n, n));
            for (s, (t, input)) in couplings.iter().zip(inputs).enumerate() {
                let cs = if opts.gw.loss == Loss::Kl {
                    logs[s].view()
                } else {
                    input.c
                };
                acc.scaled_add(weights[s], &t.dot(&cs).dot(&t.t()));
            }
            c = acc / &outer;
            if opts.gw.loss == Loss::Kl {
                c.mapv_inplace(f64::exp);
            }
        }
        match opts.stop {
            FusedStop::Barycenter => {
                let norm = |a: &Array2<f64>, b: &Array2<f64>| {
                    a.iter()
                        .zip(b)
                        .map(|(u, v)| (u - v) * (u - v))
                        .sum::<f64>()
                        .sqrt()
                };
                let ef = if opts.fixed_features {
                    0.0
                } else {
                    norm(&x, &x_prev)
                };
                let es = if opts.fixed_structure {
                    0.0
                } else {
                    norm(&c, &c_prev)
                };
                errors.push((ef, es));
                if ef <= opts.tol || es <= opts.tol {
                    converged = true;
                    break;
                }
            }
            FusedStop::Loss => {
                let loss = losses[losses.len() - 1];
                let rel = if prev_loss != 0.0 {
                    (loss - prev_loss).abs() / prev_loss
                } else {
                    f64::NAN
                };
                prev_loss = loss;
                if rel <= opts.tol {
                    converged = true;
                    break;
                }
            }
        }
    }
    Ok(FusedBarycenterResult {
        x,
        c,
        couplings,
        values,
        iterations: it,
        converged,
        errors,
        losses,
    })
}
