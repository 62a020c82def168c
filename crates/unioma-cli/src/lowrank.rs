//! `unioma lowrank-gw`: low-rank GW between two point clouds.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use serde_json::json;
use unioma_ot::{lowrank_gromov_wasserstein_samples, GammaInit, LowRankOptions};

use crate::arrays::{check_budget, npy_bytes, read_matrix, read_vector};
use crate::error::CliError;

/// Arguments of `unioma lowrank-gw`.
#[derive(Debug, Args)]
pub struct LowRankArgs {
    /// Source points (.npy, n x d1); their squared Euclidean distances are the structure.
    #[arg(long)]
    xs: PathBuf,
    /// Target points (.npy, m x d2).
    #[arg(long)]
    xt: PathBuf,
    /// Weights of the source points (.npy, 1-D); uniform when absent.
    #[arg(long)]
    a: Option<PathBuf>,
    /// Weights of the target points (.npy, 1-D); uniform when absent.
    #[arg(long)]
    b: Option<PathBuf>,
    /// Rank of the coupling, in 1..=min(n, m).
    #[arg(long, default_value_t = 10)]
    rank: usize,
    /// Entropy weight of the factors, >= 0.
    #[arg(long, default_value_t = 0.0)]
    reg: f64,
    /// Lower bound on the inner marginal g, in (0, 1/rank].
    #[arg(long, default_value_t = 1e-10)]
    alpha: f64,
    /// Mirror-descent iterations at most.
    #[arg(long, default_value_t = 1000)]
    max_iter: usize,
    /// Stopping threshold of the mirror descent (0: run --max-iter iterations).
    #[arg(long, default_value_t = 1e-4)]
    stop_thr: f64,
    /// Seed of the random start.
    #[arg(long, default_value_t = 49)]
    seed: u64,
    /// Where to write the factors Q (n x r), R (m x r) and g (r): the plan is Q diag(1/g) Rᵀ.
    #[arg(long, value_name = "PREFIX")]
    factors_out: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn header(path: &std::path::Path) -> Result<Vec<usize>, CliError> {
    Ok(unioma_io::npy::check_npy(path)?.shape)
}

/// Runs `unioma lowrank-gw`.
pub fn lowrank_gw(a: LowRankArgs) -> Result<(), CliError> {
    let (hs, ht) = (header(&a.xs)?, header(&a.xt)?);
    for (path, h) in [(&a.xs, &hs), (&a.xt, &ht)] {
        if h.len() != 2 {
            return Err(CliError::Usage(format!(
                "{}: points must be a 2-D array (points x coordinates), got shape {h:?}",
                path.display()
            )));
        }
    }
    let (n, m) = (hs[0] as u128, ht[0] as u128);
    let r = a.rank as u128;
    // Inputs, their cost factors and a few n x r / m x r arrays: linear in the points.
    check_budget(
        format!(
            "lowrank-gw between {} ({n} points) and {} ({m} points), rank {r}",
            a.xs.display(),
            a.xt.display()
        ),
        8 * ((n + m) * (hs[1] as u128 + ht[1] as u128 + 4 + 12 * r)),
    )?;
    let xs = read_matrix(&a.xs)?;
    let xt = read_matrix(&a.xt)?;
    let wa = a.a.as_deref().map(read_vector).transpose()?;
    let wb = a.b.as_deref().map(read_vector).transpose()?;
    let opts = LowRankOptions {
        rank: Some(a.rank),
        reg: a.reg,
        alpha: a.alpha,
        gamma_init: GammaInit::Rescale,
        stop_thr: a.stop_thr,
        max_iter: a.max_iter,
        seed: a.seed,
        ..LowRankOptions::default()
    };
    let context = format!(
        "lowrank-gw between {} and {}",
        a.xs.display(),
        a.xt.display()
    );
    let start = Instant::now();
    let res = lowrank_gromov_wasserstein_samples(
        xs.view(),
        xt.view(),
        wa.as_ref().map(|v| v.view()),
        wb.as_ref().map(|v| v.view()),
        &opts,
    )
    .map_err(CliError::solver(context))?;
    let seconds = start.elapsed().as_secs_f64();
    if let Some(prefix) = &a.factors_out {
        let with = |suffix: &str| {
            let mut s = prefix.as_os_str().to_owned();
            s.push(suffix);
            PathBuf::from(s)
        };
        let (q, r, g) = (with("_Q.npy"), with("_R.npy"), with("_g.npy"));
        let bytes = [
            npy_bytes(&q, &res.q)?,
            npy_bytes(&r, &res.r)?,
            npy_bytes(&g, &res.g)?,
        ];
        // The three factors of one solve, or none of them.
        unioma_io::write_atomic_group(&[
            (q.as_path(), bytes[0].as_slice()),
            (r.as_path(), bytes[1].as_slice()),
            (g.as_path(), bytes[2].as_slice()),
        ])?;
    }
    if a.json {
        println!(
            "{}",
            json!({
                "value": res.value,
                "value_unscaled": res.value_unscaled,
                "iterations": res.iterations,
                "converged": res.converged,
                "dykstra_unconverged": res.dykstra_unconverged,
                "seconds": seconds,
                "rank": a.rank,
                "n": xs.nrows(),
                "m": xt.nrows(),
            })
        );
    } else {
        println!("low-rank GW = {:.12e} (rank {})", res.value, a.rank);
        println!(
            "{} iterations, {}, {:.3} s ({} x {} points)",
            res.iterations,
            if res.converged {
                "converged"
            } else {
                "iteration cap reached"
            },
            seconds,
            xs.nrows(),
            xt.nrows()
        );
    }
    Ok(())
}
