//! `unioma gw`, `unioma barycenter` and `unioma demo`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use ndarray::{Array1, Array2};
use serde_json::json;
use unioma_ot::{
    entropic_gromov_wasserstein, gw_barycenter, BarycenterInput, BarycenterOptions, CouplingStart,
    EntropicOptions, EntropicScheme, GwOptions, GwSolver, Loss, OtError, Symmetry,
};

use crate::arrays::{
    check_budget, read_matrix, read_vector, square_side, write_array, write_atomic,
};
use crate::error::CliError;
use crate::examples::cloud_distances;

/// GW solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SolverArg {
    /// Exact conditional gradient.
    Cg,
    /// Entropic projected gradient.
    Entropic,
    /// Proximal point.
    Proximal,
}

/// Arguments of `unioma gw`.
#[derive(Debug, Args)]
pub struct GwArgs {
    /// First structure matrix (.npy, square).
    #[arg(long)]
    c1: PathBuf,
    /// Second structure matrix (.npy, square).
    #[arg(long)]
    c2: PathBuf,
    /// Marginal of C1 (.npy, 1-D); uniform when absent.
    #[arg(long)]
    p: Option<PathBuf>,
    /// Marginal of C2 (.npy, 1-D); uniform when absent.
    #[arg(long)]
    q: Option<PathBuf>,
    /// Element loss.
    #[arg(long, value_enum, default_value_t = Loss::Square)]
    loss: Loss,
    /// Solver.
    #[arg(long, value_enum, default_value_t = SolverArg::Cg)]
    solver: SolverArg,
    /// Entropic regularisation (entropic and proximal solvers; default 0.1).
    #[arg(long)]
    epsilon: Option<f64>,
    /// Symmetry of the inputs.
    #[arg(long, value_enum, default_value_t = Symmetry::Auto)]
    symmetric: Symmetry,
    /// Iteration cap (default: 10000 for cg, 1000 for the entropic solvers).
    #[arg(long)]
    max_iter: Option<usize>,
    /// Start coupling (.npy, n1×n2); p qᵀ when absent.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Feature cost between the points of C1 and C2 (.npy, n1×n2): fused GW,
    /// `(1 - alpha) <M, T> + alpha GW(T)`.
    #[arg(long, value_name = "M")]
    features: Option<PathBuf>,
    /// Weight of the structure term in fused GW, in [0, 1] (with --features; default 0.5).
    #[arg(long)]
    alpha: Option<f64>,
    /// Semi-relaxed GW: only C1's marginal is held; C2's (written by --q-out) is free.
    #[arg(long)]
    semirelaxed: bool,
    /// With --semirelaxed: where to write C2's free marginal (.npy).
    #[arg(long)]
    q_out: Option<PathBuf>,
    /// Where to write the coupling (.npy).
    #[arg(long)]
    plan_out: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn read_opt_vector(p: &Option<PathBuf>) -> Result<Option<Array1<f64>>, CliError> {
    p.as_deref().map(read_vector).transpose()
}

/// Runs `unioma gw`.
pub fn gw(a: GwArgs) -> Result<(), CliError> {
    // The solver's working set from the headers, before reading: copies of both structures
    // and a few n1 x n2 arrays (plan, gradient, LP state).
    let (n1, n2) = (square_side(&a.c1)? as u128, square_side(&a.c2)? as u128);
    check_budget(
        format!(
            "gw between {} ({n1} points) and {} ({n2} points)",
            a.c1.display(),
            a.c2.display()
        ),
        8 * (2 * n1 * n1 + 2 * n2 * n2 + 6 * n1 * n2),
    )?;
    let c1 = read_matrix(&a.c1)?;
    let c2 = read_matrix(&a.c2)?;
    let p = read_opt_vector(&a.p)?;
    let q = read_opt_vector(&a.q)?;
    let init = a.init.as_deref().map(read_matrix).transpose()?;
    if a.solver == SolverArg::Cg && a.epsilon.is_some() {
        return Err(CliError::Usage(
            "--epsilon applies to --solver entropic or proximal, not cg".into(),
        ));
    }
    check_variant(&a)?;
    let m = a.features.as_deref().map(read_matrix).transpose()?;
    let context = format!("gw between {} and {}", a.c1.display(), a.c2.display());
    if m.is_some() || a.semirelaxed {
        return gw_variant(
            &a,
            &c1,
            &c2,
            p.as_ref(),
            q.as_ref(),
            init.as_ref(),
            m.as_ref(),
            context,
        );
    }
    let start = Instant::now();
    let r = match a.solver {
        SolverArg::Cg => {
            let mut opts = GwOptions {
                loss: a.loss,
                symmetry: a.symmetric,
                ..Default::default()
            };
            if let Some(m) = a.max_iter {
                opts.max_iter = m;
            }
            GwSolver::new().solve(
                c1.view(),
                c2.view(),
                p.as_ref().map(|v| v.view()),
                q.as_ref().map(|v| v.view()),
                init.as_ref().map(|t| t.view()),
                &opts,
            )
        }
        SolverArg::Entropic | SolverArg::Proximal => {
            let mut opts = EntropicOptions {
                loss: a.loss,
                symmetry: a.symmetric,
                epsilon: a.epsilon.unwrap_or(0.1),
                scheme: if a.solver == SolverArg::Entropic {
                    EntropicScheme::ProjectedGradient
                } else {
                    EntropicScheme::ProximalPoint
                },
                ..Default::default()
            };
            if let Some(m) = a.max_iter {
                opts.max_iter = m;
            }
            entropic_gromov_wasserstein(
                c1.view(),
                c2.view(),
                p.as_ref().map(|v| v.view()),
                q.as_ref().map(|v| v.view()),
                init.as_ref().map(|t| t.view()),
                &opts,
            )
        }
    }
    .map_err(CliError::solver(context))?;
    let seconds = start.elapsed().as_secs_f64();
    if let Some(path) = &a.plan_out {
        write_array(path, &r.plan)?;
    }
    if a.json {
        let out = json!({
            "gw": r.value,
            "iterations": r.iterations,
            "converged": r.converged,
            "seconds": seconds,
            "solver": format!("{:?}", a.solver).to_lowercase(),
            "loss": format!("{:?}", a.loss).to_lowercase(),
            "n1": c1.nrows(),
            "n2": c2.nrows(),
        });
        println!("{out}");
    } else {
        println!("GW = {:.12e}", r.value);
        let cap = a.max_iter.unwrap_or(match a.solver {
            SolverArg::Cg => GwOptions::default().max_iter,
            _ => EntropicOptions::default().max_iter,
        });
        println!(
            "{} iterations, {}, {:.3} ms ({}x{})",
            r.iterations,
            if r.converged {
                "converged"
            } else if r.iterations < cap && a.solver != SolverArg::Cg {
                // The outer iterates settled; the last inner Sinkhorn solve did not.
                "not converged: the plan settled but its last Sinkhorn solve hit its cap (a larger --epsilon helps)"
            } else {
                "iteration cap reached"
            },
            seconds * 1e3,
            c1.nrows(),
            c2.nrows()
        );
    }
    Ok(())
}

/// The options of fused and semi-relaxed GW that do not fit together.
fn check_variant(a: &GwArgs) -> Result<(), CliError> {
    if a.alpha.is_some() && a.features.is_none() {
        return Err(CliError::Usage(
            "--alpha weighs the structure against --features (fused GW); give --features M.npy"
                .into(),
        ));
    }
    if a.q_out.is_some() && !a.semirelaxed {
        return Err(CliError::Usage(
            "--q-out writes the free marginal of --semirelaxed".into(),
        ));
    }
    if a.semirelaxed && a.q.is_some() {
        return Err(CliError::Usage(
            "--semirelaxed leaves C2's marginal free: --q does not apply".into(),
        ));
    }
    let variant = a.features.is_some() || a.semirelaxed;
    if variant && a.solver == SolverArg::Proximal {
        return Err(CliError::Usage(
            "--features and --semirelaxed are solved by --solver cg (or entropic with --semirelaxed)"
                .into(),
        ));
    }
    if a.features.is_some() && !a.semirelaxed && a.solver == SolverArg::Entropic {
        return Err(CliError::Usage(
            "entropic fused GW is not available; use --solver cg, or --semirelaxed".into(),
        ));
    }
    Ok(())
}

/// `unioma gw` with `--features` (fused GW) or `--semirelaxed`.
#[allow(clippy::too_many_arguments)]
fn gw_variant(
    a: &GwArgs,
    c1: &Array2<f64>,
    c2: &Array2<f64>,
    p: Option<&Array1<f64>>,
    q: Option<&Array1<f64>>,
    init: Option<&Array2<f64>>,
    m: Option<&Array2<f64>>,
    context: String,
) -> Result<(), CliError> {
    let alpha = match (m, a.alpha) {
        (None, _) => 1.0,
        (Some(_), x) => x.unwrap_or(0.5),
    };
    let mut opts = GwOptions {
        loss: a.loss,
        symmetry: a.symmetric,
        ..Default::default()
    };
    if let Some(k) = a.max_iter {
        opts.max_iter = k;
    }
    let (pv, qv) = (p.map(|v| v.view()), q.map(|v| v.view()));
    let (c1v, c2v, init) = (c1.view(), c2.view(), init.map(|t| t.view()));
    let start = Instant::now();
    // (value, linear term, GW term, plan, free marginal, iterations, converged)
    let (value, linear, gw_term, plan, free, iterations, converged) = if a.semirelaxed {
        let r = if a.solver == SolverArg::Entropic {
            let mut eo = unioma_ot::SemirelaxedEntropicOptions {
                loss: a.loss,
                symmetry: a.symmetric,
                epsilon: a.epsilon.unwrap_or(0.1),
                ..Default::default()
            };
            if let Some(k) = a.max_iter {
                eo.max_iter = k;
            }
            match m {
                Some(m) => unioma_ot::entropic_semirelaxed_fused_gromov_wasserstein(
                    m.view(),
                    c1v,
                    c2v,
                    pv,
                    alpha,
                    init,
                    &eo,
                ),
                None => unioma_ot::entropic_semirelaxed_gromov_wasserstein(c1v, c2v, pv, init, &eo),
            }
        } else {
            let mut solver = GwSolver::new();
            match m {
                Some(m) => {
                    solver.solve_semirelaxed_fused(m.view(), c1v, c2v, pv, alpha, init, &opts)
                }
                None => solver.solve_semirelaxed(c1v, c2v, pv, init, &opts),
            }
        }
        .map_err(CliError::solver(context))?;
        (
            r.value,
            r.linear_term,
            r.gw_term,
            r.plan,
            Some(r.q),
            r.iterations,
            r.converged,
        )
    } else {
        let m = m.expect("fused GW has a feature cost");
        let r = unioma_ot::fused_gromov_wasserstein_from(
            m.view(),
            c1v,
            c2v,
            pv,
            qv,
            alpha,
            init,
            &opts,
        )
        .map_err(CliError::solver(context))?;
        (
            r.value,
            r.linear_term,
            r.gw_term,
            r.plan,
            None,
            r.iterations,
            r.converged,
        )
    };
    let seconds = start.elapsed().as_secs_f64();
    if let Some(path) = &a.plan_out {
        write_array(path, &plan)?;
    }
    if let (Some(path), Some(q)) = (&a.q_out, &free) {
        write_array(path, q)?;
    }
    let kind = match (a.semirelaxed, m.is_some()) {
        (true, true) => "semi-relaxed fused GW",
        (true, false) => "semi-relaxed GW",
        _ => "fused GW",
    };
    if a.json {
        let out = json!({
            "value": value,
            "problem": kind,
            "alpha": alpha,
            "linear_term": linear,
            "gw_term": gw_term,
            "iterations": iterations,
            "converged": converged,
            "seconds": seconds,
            "solver": format!("{:?}", a.solver).to_lowercase(),
            "loss": format!("{:?}", a.loss).to_lowercase(),
            "n1": c1.nrows(),
            "n2": c2.nrows(),
        });
        println!("{out}");
    } else {
        println!("{kind} = {value:.12e}");
        if m.is_some() {
            println!(
                "  (1 - alpha) <M, T> = {:.6e}, alpha GW(T) = {:.6e}, alpha = {alpha}",
                (1.0 - alpha) * linear,
                alpha * gw_term
            );
        }
        println!(
            "{iterations} iterations, {}, {:.3} ms ({}x{})",
            if converged {
                "converged"
            } else {
                "iteration cap reached"
            },
            seconds * 1e3,
            c1.nrows(),
            c2.nrows()
        );
    }
    Ok(())
}

/// Arguments of `unioma barycenter`.
#[derive(Debug, Args)]
pub struct BarycenterArgs {
    /// Input structure matrices (.npy, square, any sizes).
    #[arg(long, num_args = 1.., required = true)]
    inputs: Vec<PathBuf>,
    /// Their marginals (.npy, 1-D), one per input; uniform when absent.
    #[arg(long, num_args = 1..)]
    marginals: Vec<PathBuf>,
    /// Weights, one per input, summing to 1.
    #[arg(long, num_args = 1.., required = true)]
    weights: Vec<f64>,
    /// Points in the barycenter.
    #[arg(long)]
    size: usize,
    /// Start matrix (.npy, size×size); the weighted mean of the same-size inputs when absent.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Outer iterations at most.
    #[arg(long, default_value_t = 100)]
    max_iter: usize,
    /// Element loss.
    #[arg(long, value_enum, default_value_t = Loss::Square)]
    loss: Loss,
    /// Start of each iteration's coupling solves.
    #[arg(long, value_enum, default_value_t = CouplingStart::Cold)]
    start: CouplingStart,
    /// Worker threads for the per-input solves (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Where to write the barycenter (.npy).
    #[arg(long)]
    out: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Runs `f` on a rayon pool of `threads` workers (the global pool when `None`).
pub fn with_threads<T: Send>(
    threads: Option<usize>,
    f: impl FnOnce() -> T + Send,
) -> Result<T, CliError> {
    match threads {
        None => Ok(f()),
        Some(0) => Err(CliError::Usage("--threads must be at least 1".into())),
        Some(n) if n > unioma_train::config::MAX_THREADS => Err(CliError::Usage(format!(
            "--threads {n}: at most {}",
            unioma_train::config::MAX_THREADS
        ))),
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| CliError::Usage(format!("cannot start {n} threads: {e}")))?;
            Ok(pool.install(f))
        }
    }
}

/// Runs `unioma barycenter`.
pub fn barycenter(a: BarycenterArgs) -> Result<(), CliError> {
    if !a.marginals.is_empty() && a.marginals.len() != a.inputs.len() {
        return Err(CliError::Usage(format!(
            "--marginals has {} files but --inputs has {}; give one marginal per input or none",
            a.marginals.len(),
            a.inputs.len()
        )));
    }
    if a.weights.len() != a.inputs.len() {
        return Err(CliError::Usage(format!(
            "--weights has {} values but --inputs has {} files",
            a.weights.len(),
            a.inputs.len()
        )));
    }
    // The working set from --size and the headers, before reading anything: the barycenter
    // and its update (size^2 each, a few), each input's couplings and gradients
    // (size x n_s) and its structure.
    let size = a.size as u128;
    let mut bytes = 4 * size * size;
    for p in &a.inputs {
        let n = square_side(p)? as u128;
        bytes = bytes.saturating_add(6 * size * n + 2 * n * n);
    }
    check_budget(
        format!("barycenter --size {} of {} inputs", a.size, a.inputs.len()),
        bytes.saturating_mul(8),
    )?;
    let cs: Vec<Array2<f64>> = a
        .inputs
        .iter()
        .map(|p| read_matrix(p))
        .collect::<Result<_, _>>()?;
    let ps: Vec<Array1<f64>> = a
        .marginals
        .iter()
        .map(|p| read_vector(p))
        .collect::<Result<_, _>>()?;
    let init = a.init.as_deref().map(read_matrix).transpose()?;
    let inputs: Vec<BarycenterInput> = cs
        .iter()
        .enumerate()
        .map(|(s, c)| BarycenterInput {
            c: c.view(),
            p: ps.get(s).map(|p| p.view()),
        })
        .collect();
    let opts = BarycenterOptions {
        loss: a.loss,
        max_iter: a.max_iter,
        start: a.start,
        ..Default::default()
    };
    let names: Vec<String> = a.inputs.iter().map(|p| p.display().to_string()).collect();
    let start = Instant::now();
    let r = with_threads(a.threads, || {
        gw_barycenter(
            &inputs,
            &a.weights,
            a.size,
            init.as_ref().map(|c| c.view()),
            &opts,
        )
    })?
    .map_err(|e| match e {
        // Name the file of the input at fault.
        OtError::BarycenterInput { index, source } => CliError::Solver {
            context: format!("barycenter input {}", names[index]),
            source: *source,
        },
        other => CliError::solver(format!("barycenter of {}", names.join(", ")))(other),
    })?;
    let seconds = start.elapsed().as_secs_f64();
    write_array(&a.out, &r.c)?;
    if a.json {
        println!(
            "{}",
            json!({
                "objective": r.objective,
                "values": r.values,
                "iterations": r.iterations,
                "converged": r.converged,
                "seconds": seconds,
                "size": a.size,
                "out": a.out.display().to_string(),
            })
        );
    } else {
        println!("objective sum_s w_s GW(C, C_s) = {:.12e}", r.objective);
        for (n, v) in names.iter().zip(&r.values) {
            println!("  GW(C, {n}) = {v:.6e}");
        }
        println!(
            "{} outer iterations, {:.3} ms; barycenter written to {}",
            r.iterations,
            seconds * 1e3,
            a.out.display()
        );
    }
    Ok(())
}

/// Arguments of `unioma demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Points per cloud.
    #[arg(long, default_value_t = 128)]
    n: usize,
    /// Seed of the example clouds.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for the example matrices, the barycenter and summary.json.
    #[arg(long, default_value = "unioma-demo")]
    out: PathBuf,
}

/// Runs `unioma demo`: three seeded clouds (2-D, 3-D and a smaller 2-D one), their pairwise
/// GW distances and their weighted barycenter.
pub fn demo(a: DemoArgs) -> Result<(), CliError> {
    if a.n < 4 {
        return Err(CliError::Usage("--n must be at least 4".into()));
    }
    crate::arrays::check_square_arrays("--n", a.n, 3 + crate::bench::GW_ARRAYS)?;
    std::fs::create_dir_all(&a.out).map_err(|e| CliError::Io {
        path: a.out.clone(),
        action: "create",
        source: e,
    })?;
    let small = (a.n * 3 / 4).max(2);
    let clouds = [
        ("cloud_2d", cloud_distances(a.n, 2, a.seed)),
        ("cloud_3d", cloud_distances(a.n, 3, a.seed + 1)),
        ("cloud_2d_small", cloud_distances(small, 2, a.seed + 2)),
    ];
    for (name, c) in &clouds {
        write_array(&a.out.join(format!("{name}.npy")), c)?;
    }
    println!(
        "unioma demo: {} clouds of {}, {} and {} points in {}",
        clouds.len(),
        a.n,
        a.n,
        small,
        a.out.display()
    );
    let mut pairs = Vec::new();
    let mut solver = GwSolver::new();
    for i in 0..clouds.len() {
        for j in i + 1..clouds.len() {
            let t = Instant::now();
            let r = solver
                .solve(
                    clouds[i].1.view(),
                    clouds[j].1.view(),
                    None,
                    None,
                    None,
                    &GwOptions::default(),
                )
                .map_err(CliError::solver(format!(
                    "gw {} vs {}",
                    clouds[i].0, clouds[j].0
                )))?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            println!(
                "  GW({}, {}) = {:.6e}  ({} iterations, {:.2} ms)",
                clouds[i].0, clouds[j].0, r.value, r.iterations, ms
            );
            pairs.push(json!({"a": clouds[i].0, "b": clouds[j].0, "gw": r.value, "iterations": r.iterations, "ms": ms}));
        }
    }
    let weights = [0.5, 0.3, 0.2];
    let inputs: Vec<BarycenterInput> = clouds
        .iter()
        .map(|(_, c)| BarycenterInput {
            c: c.view(),
            p: None,
        })
        .collect();
    let t = Instant::now();
    let bary = gw_barycenter(&inputs, &weights, a.n, None, &BarycenterOptions::default())
        .map_err(CliError::solver("demo barycenter"))?;
    let ms = t.elapsed().as_secs_f64() * 1e3;
    write_array(&a.out.join("barycenter.npy"), &bary.c)?;
    println!(
        "  barycenter ({} points, weights {:?}): objective {:.6e} after {} outer iterations ({:.1} ms)",
        a.n, weights, bary.objective, bary.iterations, ms
    );
    let summary = json!({
        "n": a.n, "seed": a.seed, "pairs": pairs,
        "barycenter": {"weights": weights, "objective": bary.objective, "values": bary.values, "iterations": bary.iterations, "ms": ms},
    });
    let path = a.out.join("summary.json");
    write_atomic(&path, |w| {
        serde_json::to_writer_pretty(w, &summary).map_err(std::io::Error::other)
    })?;
    println!("wrote {}", Path::new(&path).display());
    Ok(())
}
