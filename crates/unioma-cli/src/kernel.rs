//! `unioma kernel`: input-space kernels from `.npy` features or series.

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, ValueEnum};
use ndarray::{Array2, ArrayD, Ix2, Ix3, Ix4};
use serde_json::json;
use unioma_kernels::{
    cosine_kernel, linear_kernel, pooled_pixels, rbf_kernel, MlpEncoder, Standardizer, Tck,
    TckOptions,
};

use crate::arrays::{read_any, write_array, write_atomic};
use crate::error::CliError;

/// Kernel kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum KindArg {
    /// exp(-gamma |x - y|²) on standardised features, gamma by the median heuristic.
    Rbf,
    /// Cosine similarity.
    Cosine,
    /// Inner product.
    Linear,
    /// Time Series Cluster Kernel, divided by the ensemble size (unit diagonal).
    Tck,
}

/// Arguments of `unioma kernel`.
#[derive(Debug, Args)]
pub struct KernelArgs {
    /// Kernel kind.
    #[arg(long, value_enum)]
    kind: KindArg,
    /// Features (N, D) or images (N, H, W) / (N, C, H, W) for rbf/cosine/linear; series
    /// (N, T, V) with NaN = missing for tck.
    #[arg(long)]
    input: PathBuf,
    /// Images: average-pool by this factor before flattening.
    #[arg(long, default_value_t = 1)]
    pool: usize,
    /// Pass (pooled) features through this pretrained MLP encoder (safetensors file).
    #[arg(long)]
    encoder: Option<PathBuf>,
    /// RBF bandwidth (default: median heuristic).
    #[arg(long)]
    gamma: Option<f64>,
    /// Do not standardise features before the RBF.
    #[arg(long)]
    raw: bool,
    /// TCK seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TCK randomisations per component count (default 30).
    #[arg(long)]
    randomisations: Option<usize>,
    /// Write the fitted TCK model here (JSON).
    #[arg(long)]
    fit_out: Option<PathBuf>,
    /// Use this fitted TCK model instead of fitting on the input.
    #[arg(long)]
    model: Option<PathBuf>,
    /// With --model: the kernel of the input against these (training) series, (N_in, N_against).
    #[arg(long)]
    against: Option<PathBuf>,
    /// Where to write the kernel (.npy).
    #[arg(long)]
    out: PathBuf,
}

/// Runs `unioma kernel`.
pub fn kernel(a: KernelArgs) -> Result<(), CliError> {
    // The N x N kernel (and the distance and Gram matrices it is made from) from the header,
    // before reading.
    let n = unioma_io::npy::check_npy(&a.input)?
        .shape
        .first()
        .copied()
        .unwrap_or(0) as u128;
    crate::arrays::check_budget(
        format!("the kernel of {n} samples of {}", a.input.display()),
        3 * 8 * n * n,
    )?;
    // Options of one kernel given to another are refused, not ignored.
    if a.kind != KindArg::Rbf && (a.gamma.is_some() || a.raw) {
        return Err(CliError::Usage(
            "--gamma and --raw apply to --kind rbf".into(),
        ));
    }
    if a.kind == KindArg::Tck && (a.pool != 1 || a.encoder.is_some()) {
        return Err(CliError::Usage(
            "--pool and --encoder apply to features and images, not to --kind tck".into(),
        ));
    }
    let x = read_any(&a.input)?;
    let ndim = x.ndim();
    let input = a.input.display().to_string();
    if a.pool != 1 && ndim == 2 {
        return Err(CliError::Usage(format!(
            "--pool {}: {input} holds features (N, D), not images to pool",
            a.pool
        )));
    }
    let start = Instant::now();
    let mut described = String::from("series");
    let k = if a.kind == KindArg::Tck {
        let x = x.into_dimensionality::<Ix3>().map_err(|_| {
            CliError::Usage(format!(
                "{input}: tck needs series of shape (N, T, V), got rank-{} array",
                ndim
            ))
        })?;
        let model = match &a.model {
            Some(path) => {
                let text = unioma_io::read_bounded_to_string(path)?;
                Tck::from_json(&text).map_err(CliError::kernel(path.display().to_string()))?
            }
            None => {
                if a.against.is_some() {
                    return Err(CliError::Usage("--against needs --model (the kernel against a fitted model's training series)".into()));
                }
                let mut opts = TckOptions {
                    seed: a.seed,
                    ..Default::default()
                };
                if let Some(g) = a.randomisations {
                    opts.randomisations = g;
                }
                let (m, _) = Tck::fit(x.view(), &opts).map_err(CliError::kernel(input.clone()))?;
                m
            }
        };
        if let Some(path) = &a.fit_out {
            let text = model.to_json();
            write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))?;
        }
        let f = model
            .features(x.view())
            .map_err(CliError::kernel(input.clone()))?;
        let other = match &a.against {
            Some(path) => {
                let m = unioma_io::npy::check_npy(path)?
                    .shape
                    .first()
                    .copied()
                    .unwrap_or(0) as u128;
                crate::arrays::check_budget(
                    format!("the kernel of {n} x {m} samples against {}", path.display()),
                    8 * n * m,
                )?;
                let y = read_any(path)?.into_dimensionality::<Ix3>().map_err(|_| {
                    CliError::Usage(format!(
                        "{}: series must have shape (N, T, V)",
                        path.display()
                    ))
                })?;
                model
                    .features(y.view())
                    .map_err(CliError::kernel(path.display().to_string()))?
            }
            None => f.clone(),
        };
        f.dot(&other.t()) / model.ensemble_size() as f64
    } else {
        if a.model.is_some() || a.fit_out.is_some() || a.against.is_some() {
            return Err(CliError::Usage(
                "--model, --fit-out and --against apply to --kind tck".into(),
            ));
        }
        described = match (ndim, &a.encoder) {
            (2, None) => "features".into(),
            (2, Some(p)) => format!("features through encoder {}", p.display()),
            (_, None) => format!("pixels pooled {0}x{0}", a.pool),
            (_, Some(p)) => format!(
                "pixels pooled {0}x{0} through encoder {1}",
                a.pool,
                p.display()
            ),
        };
        if !a.raw && a.kind == KindArg::Rbf {
            described.push_str(", standardised");
        }
        let x = features(x, a.pool, &input)?;
        let x = match &a.encoder {
            Some(path) => {
                // Read within the budget, then parsed (safetensors checks its own offsets).
                let bytes = unioma_io::read_bounded(path)?;
                let enc = MlpEncoder::from_bytes(&bytes, &path.display().to_string())
                    .map_err(CliError::kernel(path.display().to_string()))?;
                enc.encode(x.view())
                    .map_err(CliError::kernel(input.clone()))?
            }
            None => x,
        };
        match a.kind {
            KindArg::Rbf => {
                let z = if a.raw {
                    x
                } else {
                    let s = Standardizer::fit(x.view()).map_err(CliError::kernel(input.clone()))?;
                    s.transform(x.view())
                        .map_err(CliError::kernel(input.clone()))?
                };
                rbf_kernel(z.view(), a.gamma)
                    .map_err(CliError::kernel(input.clone()))?
                    .0
            }
            KindArg::Cosine => cosine_kernel(x.view()).map_err(CliError::kernel(input.clone()))?,
            KindArg::Linear => linear_kernel(x.view()).map_err(CliError::kernel(input.clone()))?,
            KindArg::Tck => unreachable!("handled above"),
        }
    };
    write_array(&a.out, &k)?;
    println!(
        "{}",
        json!({"kind": format!("{:?}", a.kind).to_lowercase(), "input": described, "n": k.nrows(), "m": k.ncols(), "seconds": start.elapsed().as_secs_f64(), "out": a.out.display().to_string()})
    );
    Ok(())
}

/// Rows of features from a rank-2 array, or pooled, flattened images from rank 3 (N, H, W) or
/// rank 4 (N, C, H, W).
fn features(x: ArrayD<f64>, pool: usize, input: &str) -> Result<Array2<f64>, CliError> {
    match x.ndim() {
        2 => Ok(x.into_dimensionality::<Ix2>().expect("rank 2")),
        3 | 4 => {
            // (N, H, W) gets a channel axis; insert_axis works for any memory order.
            let x = if x.ndim() == 3 { x.insert_axis(ndarray::Axis(1)) } else { x };
            let x = x.into_dimensionality::<Ix4>().expect("rank 4");
            pooled_pixels(x.view(), pool).map_err(CliError::kernel(input.to_string()))
        }
        r => Err(CliError::Usage(format!(
            "{input}: needs features (N, D) or images (N, H, W) / (N, C, H, W), got a rank-{r} array"
        ))),
    }
}
