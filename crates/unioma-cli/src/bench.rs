//! `unioma bench`: timings of the solvers, with ratios against POT run on the same inputs in
//! the same run when `--pot PYTHON` names an interpreter that has POT (see `bench/setup_pot.sh`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use clap::{Args, Subcommand};
use serde_json::{json, Value};
use unioma_ot::{
    gromov_wasserstein, gw_barycenter, BarycenterInput, BarycenterOptions, CouplingStart, GwOptions,
};

use crate::arrays::{write_array, write_atomic};
use crate::error::CliError;
use crate::examples::cloud_distances;
use unioma_experiments::report::mean_std;

/// The POT timing script (in this crate, `peers/`), shipped inside the binary so `unioma bench`
/// runs from anywhere.
const POT_HELPER: &str = include_str!("../peers/pot_gw.py");

/// Which benchmark.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Exact GW between random 2-D and 3-D clouds (distances normalised by their maximum).
    Gw(GwBench),
    /// Weighted barycenter of random clouds.
    Barycenter(BaryBench),
    /// TCK fit + training kernel, against the reference Python package when given.
    Tck(TckBench),
    /// Training step time per phase over methods and modality counts (built-in data widened
    /// to M modalities, or the first M of `--data DIR`), with each method's ratio to Pairwise
    /// at the same M.
    Train(TrainBench),
}

/// Arguments of `unioma bench train`.
#[derive(Debug, Args)]
pub struct TrainBench {
    /// Methods (objective names, `+gw` for the GW term).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "pairwise,pairwise+gw,pairwise-ot"
    )]
    methods: Vec<String>,
    /// Modality counts.
    #[arg(long, value_delimiter = ',', default_value = "3,4,5,6,7")]
    modalities: Vec<usize>,
    /// Batch size.
    #[arg(long, default_value_t = 128)]
    batch: usize,
    /// Timed steps per method and M (after 2 untimed ones), interleaved across the methods
    #[arg(long, default_value_t = 10)]
    steps: usize,
    /// Samples of the built-in data.
    #[arg(long, default_value_t = 1500)]
    samples: usize,
    /// A dataset folder to time instead of the widened built-in data: each M takes its first
    /// M modalities (manifest order).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Extra config overrides for every cell, e.g. `structure.series_kernel=rbf`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Write the table as JSON here.
    #[arg(long)]
    json_out: Option<PathBuf>,
}

/// Arguments of `unioma bench tck`.
#[derive(Debug, Args)]
pub struct TckBench {
    /// Series.
    #[arg(long, default_value_t = 500)]
    n: usize,
    /// Time steps.
    #[arg(long, default_value_t = 50)]
    t: usize,
    /// Variables.
    #[arg(long, default_value_t = 6)]
    v: usize,
    /// Seed of the data and of the fit.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A Python interpreter with the `tck` package: time it on the same complete data.
    #[arg(long)]
    reference: Option<PathBuf>,
}

/// Arguments of `unioma bench gw`.
#[derive(Debug, Args)]
pub struct GwBench {
    /// Problem sizes.
    #[arg(long, value_delimiter = ',', default_value = "64,128,256,512")]
    sizes: Vec<usize>,
    /// Instances per size (different seeds).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Base seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A Python interpreter with POT: run POT on the same inputs and print ratios.
    #[arg(long)]
    pot: Option<PathBuf>,
    /// Also write the table as JSON here.
    #[arg(long)]
    json_out: Option<PathBuf>,
}

/// Arguments of `unioma bench barycenter`.
#[derive(Debug, Args)]
pub struct BaryBench {
    /// Points per input and in the barycenter.
    #[arg(long, default_value_t = 128)]
    n: usize,
    /// Number of inputs.
    #[arg(long, default_value_t = 3)]
    inputs: usize,
    /// Outer iterations.
    #[arg(long, default_value_t = 5)]
    outer: usize,
    /// Timed repetitions.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Base seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A Python interpreter with POT: run POT on the same inputs and print ratios.
    #[arg(long)]
    pot: Option<PathBuf>,
}

/// Square arrays one GW solve of size N holds at once (inputs, plan, gradient, the solver's
/// buffers), for the memory check before a size is run.
pub const GW_ARRAYS: usize = 10;

/// Runs a benchmark.
pub fn run(which: BenchCommand) -> Result<(), CliError> {
    match which {
        BenchCommand::Gw(a) => bench_gw(a),
        BenchCommand::Barycenter(a) => bench_barycenter(a),
        BenchCommand::Tck(a) => bench_tck(a),
        BenchCommand::Train(a) => bench_train(a),
    }
}

fn bench_train(a: TrainBench) -> Result<(), CliError> {
    use unioma_train::trainer::PhaseTimes;
    if a.steps == 0 || a.methods.is_empty() || a.modalities.is_empty() {
        return Err(CliError::Usage(
            "need at least one step, one method and one modality count".into(),
        ));
    }
    if let Some(s) = a.sets.iter().find(|s| s.trim_start().starts_with("data.")) {
        return Err(CliError::Usage(format!(
            "--set {s}: bench train takes its data from --data DIR (or the built-in data widened to M modalities)"
        )));
    }
    let scratch = std::env::temp_dir().join(format!("unioma-bench-train-{}", std::process::id()));
    let mut rows = Vec::new();
    println!(
        "{}",
        a.data.as_ref().map_or_else(
            || format!(
                "built-in pushing data widened to M modalities, {} samples",
                a.samples
            ),
            |d| format!("{}: its first M modalities", d.display())
        )
    );
    println!(
        "step time (ms) per phase, batch {}, mean of {} steps per method, the methods interleaved in blocks of {} steps; median: of the step totals, which the per-modality time and the ratio to Pairwise use; stage 1 (kernels, barycenter) runs beside the encoders (or the step before, with structure.prefetch) and the couplings beside the objective's loss, so only their waits add to the step",
        a.batch,
        a.steps,
        crate::bench_train::BLOCK
    );
    println!(
        "{:<14} {:>2} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}  {:>9}",
        "method",
        "M",
        "kernels",
        "bary",
        "s1-wait",
        "forward",
        "coupl",
        "c-wait",
        "transfer",
        "backward",
        "optim",
        "mean",
        "median",
        "per mod",
        "/pairwise"
    );
    for &m in &a.modalities {
        let mut timers = Vec::new();
        for method in &a.methods {
            let mut sets = vec![
                format!("objective.name={method}"),
                format!("optim.batch_size={}", a.batch),
                "log.progress=false".to_string(),
            ];
            if let Some(dir) = &a.data {
                sets.push(format!("data.dir={}", dir.display()));
            }
            sets.extend(a.sets.iter().cloned());
            let cfg = unioma_train::TrainConfig::from_toml_with_overrides("", "bench", &sets)?;
            let data = match &a.data {
                Some(_) => crate::bench_train::first_modalities(&cfg, m)?,
                None => crate::bench_train::widened_push(m, a.samples, cfg.seed)?,
            };
            let out = scratch.join(format!("{method}-{m}"));
            timers.push(crate::bench_train::StepTimer::new(
                cfg,
                data,
                &out,
                2 + a.steps,
            )?);
        }
        let timed = crate::bench_train::interleaved(&mut timers, 2, a.steps)?;
        let median = |steps: &[PhaseTimes]| {
            let mut t: Vec<f64> = steps.iter().map(|s| s.total).collect();
            t.sort_by(f64::total_cmp);
            t.get(t.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let pairwise = a
            .methods
            .iter()
            .position(|m| m == "pairwise")
            .map(|i| median(&timed[i]));
        for (method, steps) in a.methods.iter().zip(&timed) {
            let mut t = PhaseTimes::default();
            steps.iter().for_each(|s| t.add(s));
            t.scale(1.0 / steps.len().max(1) as f64);
            let med = median(steps);
            let ratio = pairwise.map(|p| med / p);
            let ms = |x: f64| x * 1e3;
            println!(
                "{:<14} {:>2} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.2} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}  {:>9}",
                method,
                m,
                ms(t.kernels),
                ms(t.barycenter),
                ms(t.stage1_wait),
                ms(t.forward),
                ms(t.couplings),
                ms(t.couplings_wait),
                ms(t.transfer),
                ms(t.backward),
                ms(t.optimiser),
                ms(t.total),
                ms(med),
                ms(med) / m as f64,
                ratio.map_or("-".into(), |r| format!("{r:.2}x"))
            );
            let phases: serde_json::Map<String, Value> = PhaseTimes::NAMES
                .iter()
                .zip(t.fields())
                .map(|(n, v)| (n.to_string(), json!(v)))
                .collect();
            rows.push(json!({"method": method, "modalities": m, "batch": a.batch, "seconds": phases, "median_seconds": med, "ratio_to_pairwise": ratio}));
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    if let Some(p) = a.json_out {
        unioma_io::write_atomic(
            &p,
            serde_json::to_string_pretty(&rows)
                .expect("rows serialise")
                .as_bytes(),
        )?;
    }
    Ok(())
}

struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Result<Self, CliError> {
        let dir = std::env::temp_dir().join(format!("unioma-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| CliError::Io {
            path: dir.clone(),
            action: "create",
            source: e,
        })?;
        Ok(Scratch(dir))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs the POT helper on `job`, single-threaded, and returns its `result`.
/// Writes a shipped Python helper into `dir`, runs it with `args` and parses the one JSON
/// object it prints. `single_thread` pins BLAS and OpenMP to one thread.
fn run_helper(
    python: &Path,
    dir: &Path,
    (name, text): (&str, &str),
    args: &[&Path],
    single_thread: bool,
) -> Result<Value, CliError> {
    let script = dir.join(name);
    std::fs::write(&script, text).map_err(|e| CliError::Io {
        path: script.clone(),
        action: "write",
        source: e,
    })?;
    let mut cmd = Command::new(python);
    cmd.arg(&script).args(args);
    if single_thread {
        for var in ["OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"] {
            cmd.env(var, "1");
        }
    }
    let out = cmd.output().map_err(|e| CliError::Io {
        path: python.to_path_buf(),
        action: "run",
        source: e,
    })?;
    if !out.status.success() {
        return Err(CliError::Usage(format!(
            "{name} failed under {}: {}",
            python.display(),
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    serde_json::from_slice(&out.stdout)
        .map_err(|e| CliError::Usage(format!("{name} printed no JSON: {e}")))
}

/// Runs the POT helper on `job`, single-threaded, and returns its `result` and POT's version.
fn run_pot(python: &Path, dir: &Path, job: &Value) -> Result<(Value, String), CliError> {
    let job_path = dir.join("job.json");
    write_atomic(&job_path, |w| {
        serde_json::to_writer(w, job).map_err(std::io::Error::other)
    })?;
    let v = run_helper(python, dir, ("pot_gw.py", POT_HELPER), &[&job_path], true)?;
    let version = format!(
        "POT {} (numpy {})",
        v["pot_version"].as_str().unwrap_or("?"),
        v["numpy_version"].as_str().unwrap_or("?")
    );
    Ok((v["result"].clone(), version))
}

fn bench_gw(a: GwBench) -> Result<(), CliError> {
    if a.repeats == 0 || a.sizes.is_empty() {
        return Err(CliError::Usage(
            "need at least one size and one repeat".into(),
        ));
    }
    for &n in &a.sizes {
        crate::arrays::check_square_arrays("--sizes", n, GW_ARRAYS)?;
    }
    let scratch = Scratch::new()?;
    let opts = GwOptions::default();
    let mut rows = Vec::new();
    let mut cases = Vec::new();
    // Untimed warm-up: first-call costs (page faults of GEMM packing buffers) are not the solver's.
    let w = cloud_distances(a.sizes[0], 2, a.seed);
    gromov_wasserstein(w.view(), w.view(), None, None, &opts)
        .map_err(CliError::solver("warm-up"))?;
    for &n in &a.sizes {
        let (mut times, mut values, mut iters) = (Vec::new(), Vec::new(), Vec::new());
        for r in 0..a.repeats {
            let seed = a.seed + 1000 * n as u64 + 2 * r as u64;
            let c1 = cloud_distances(n, 2, seed);
            let c2 = cloud_distances(n, 3, seed + 1);
            let t = Instant::now();
            let res = gromov_wasserstein(c1.view(), c2.view(), None, None, &opts)
                .map_err(CliError::solver(format!("bench n={n}")))?;
            times.push(t.elapsed().as_secs_f64());
            values.push(res.value);
            iters.push(res.iterations as f64);
            if a.pot.is_some() {
                let (p1, p2) = (
                    scratch.0.join(format!("c1_{n}_{r}.npy")),
                    scratch.0.join(format!("c2_{n}_{r}.npy")),
                );
                write_array(&p1, &c1)?;
                write_array(&p2, &c2)?;
                cases.push(json!({"n": n, "c1": p1, "c2": p2}));
            }
        }
        rows.push((n, times, values, iters));
    }
    let pot = match &a.pot {
        Some(py) => Some(run_pot(
            py,
            &scratch.0,
            &json!({"kind": "gw", "cases": cases}),
        )?),
        None => None,
    };
    println!("exact GW, square loss, uniform marginals, 2-D vs 3-D clouds, {} instances per size, 1 thread", a.repeats);
    if let Some((_, version)) = &pot {
        println!("baseline: {version}, ot.gromov.gromov_wasserstein, 1 thread");
        println!(
            "{:>5} {:>18} {:>6} {:>18} {:>14} {:>16} {:>8}",
            "N", "ours ms", "iters", "POT ms", "POT/ours time", "POT/ours value", "ours<=POT"
        );
    } else {
        println!(
            "{:>5} {:>18} {:>6} {:>14}",
            "N", "ours ms", "iters", "mean GW"
        );
    }
    let mut table = Vec::new();
    let mut k = 0;
    for (n, times, values, iters) in &rows {
        let (tm, ts) = mean_std(times);
        let (vm, _) = mean_std(values);
        let (im, _) = mean_std(iters);
        let mut row = json!({"n": n, "ours_ms_mean": tm * 1e3, "ours_ms_std": ts * 1e3, "ours_value_mean": vm, "iterations_mean": im});
        if let Some((res, _)) = &pot {
            let slice = &res.as_array().expect("POT result list")[k..k + times.len()];
            k += times.len();
            let pt: Vec<f64> = slice
                .iter()
                .map(|v| v["seconds"].as_f64().unwrap_or(f64::NAN))
                .collect();
            let pv: Vec<f64> = slice
                .iter()
                .map(|v| v["gw"].as_f64().unwrap_or(f64::NAN))
                .collect();
            let (pm, ps) = mean_std(&pt);
            let (pvm, _) = mean_std(&pv);
            let wins = values
                .iter()
                .zip(&pv)
                .filter(|(o, p)| **o <= **p + 1e-9)
                .count();
            println!(
                "{:>5} {:>10.2} ± {:>5.2} {:>6.1} {:>10.1} ± {:>5.1} {:>13.1}x {:>16.4} {:>5}/{}",
                n,
                tm * 1e3,
                ts * 1e3,
                im,
                pm * 1e3,
                ps * 1e3,
                pm / tm,
                pvm / vm,
                wins,
                values.len()
            );
            row["pot_ms_mean"] = json!(pm * 1e3);
            row["pot_value_mean"] = json!(pvm);
            row["time_ratio_pot_over_ours"] = json!(pm / tm);
            row["value_ratio_pot_over_ours"] = json!(pvm / vm);
        } else {
            println!(
                "{:>5} {:>10.2} ± {:>5.2} {:>6.1} {:>14.6e}",
                n,
                tm * 1e3,
                ts * 1e3,
                im,
                vm
            );
        }
        table.push(row);
    }
    if let Some(path) = &a.json_out {
        write_atomic(path, |w| {
            serde_json::to_writer_pretty(w, &table).map_err(std::io::Error::other)
        })?;
    }
    Ok(())
}

fn bench_barycenter(a: BaryBench) -> Result<(), CliError> {
    if a.inputs == 0 || a.repeats == 0 || a.outer == 0 {
        return Err(CliError::Usage(
            "--inputs, --outer and --repeats must be at least 1".into(),
        ));
    }
    crate::arrays::check_square_arrays("--n", a.n, a.inputs.saturating_mul(3) + GW_ARRAYS)?;
    let cs: Vec<_> = (0..a.inputs)
        .map(|s| cloud_distances(a.n, 2 + s % 2, a.seed + s as u64))
        .collect();
    let mut weights: Vec<f64> = (0..a.inputs).map(|s| (a.inputs - s) as f64).collect();
    let wsum: f64 = weights.iter().sum();
    weights.iter_mut().for_each(|w| *w /= wsum);
    let inputs: Vec<BarycenterInput> = cs
        .iter()
        .map(|c| BarycenterInput {
            c: c.view(),
            p: None,
        })
        .collect();
    println!(
        "GW barycenter: {} inputs of {} points (2-D/3-D clouds), weights {:?}, at most {} outer iterations, start = weighted mean",
        a.inputs, a.n, weights, a.outer
    );
    let mut results = Vec::new();
    for (label, start, parallel) in [
        ("warm, 1 thread", CouplingStart::Warm, false),
        ("warm, parallel", CouplingStart::Warm, true),
        ("cold (POT's path), 1 thread", CouplingStart::Cold, false),
    ] {
        let opts = BarycenterOptions {
            max_iter: a.outer,
            start,
            parallel,
            final_cold_restart: false,
            patience: a.outer,
            ..Default::default()
        };
        let mut times = Vec::new();
        let mut obj = 0.0;
        for _ in 0..a.repeats {
            let t = Instant::now();
            let r = gw_barycenter(&inputs, &weights, a.n, None, &opts)
                .map_err(CliError::solver("bench barycenter"))?;
            times.push(t.elapsed().as_secs_f64());
            obj = r.objective;
        }
        let (m, s) = mean_std(&times);
        results.push((label, m, s, obj));
    }
    let pot = match &a.pot {
        Some(py) => {
            let scratch = Scratch::new()?;
            let mut paths = Vec::new();
            for (s, c) in cs.iter().enumerate() {
                let p = scratch.0.join(format!("c{s}.npy"));
                write_array(&p, c)?;
                paths.push(p);
            }
            let mut init = ndarray::Array2::<f64>::zeros((a.n, a.n));
            for (c, w) in cs.iter().zip(&weights) {
                init.scaled_add(*w, c);
            }
            let ip = scratch.0.join("init.npy");
            write_array(&ip, &init)?;
            let job = json!({"kind": "barycenter", "inputs": paths, "weights": weights, "size": a.n, "max_iter": a.outer, "init": ip});
            let mut runs = Vec::new();
            let mut version = String::new();
            for _ in 0..a.repeats.min(3) {
                let (r, v) = run_pot(py, &scratch.0, &job)?;
                version = v;
                runs.push(r);
            }
            let times: Vec<f64> = runs
                .iter()
                .map(|r| r["seconds"].as_f64().unwrap_or(f64::NAN))
                .collect();
            let (m, _) = mean_std(&times);
            Some((
                version,
                m,
                runs[0]["objective"].as_f64().unwrap_or(f64::NAN),
            ))
        }
        None => None,
    };
    println!("{:>30} {:>18} {:>14}", "ours", "ms", "objective");
    for (label, m, s, obj) in &results {
        println!(
            "{:>30} {:>10.2} ± {:>5.2} {:>14.6e}",
            label,
            m * 1e3,
            s * 1e3,
            obj
        );
    }
    if let Some((version, pm, pobj)) = pot {
        println!(
            "{:>30} {:>18.2} {:>14.6e}   ({version}, gromov_barycenters, 1 thread)",
            "POT",
            pm * 1e3,
            pobj
        );
        for (label, m, _, obj) in &results {
            println!(
                "  POT/ours [{label}]: time {:.1}x, objective {:.4}",
                pm / m,
                pobj / obj
            );
        }
    }
    Ok(())
}

/// The reference TCK helper, shipped inside the binary.
const TCK_HELPER: &str = include_str!("../peers/tck_ref.py");

fn bench_tck(a: TckBench) -> Result<(), CliError> {
    use unioma_kernels::{cka, Tck, TckOptions};
    if a.n < 2 || a.t < 6 || a.v == 0 {
        return Err(CliError::Usage("need --n >= 2, --t >= 6, --v >= 1".into()));
    }
    // Three copies of the series (complete and two with missing values) and the N x N
    // kernels, the fit's own features aside.
    let series = unioma_io::budget::array_bytes(&[a.n, a.t, a.v, 3], 8);
    let kernels = unioma_io::budget::array_bytes(&[a.n, a.n, 2], 8);
    crate::arrays::check_budget(
        format!("--n {} --t {} --v {}", a.n, a.t, a.v),
        series + kernels,
    )?;
    let complete = crate::examples::process_series(a.n, a.t, a.v, 0.0, a.seed);
    let opts = TckOptions {
        seed: a.seed,
        ..Default::default()
    };
    println!(
        "TCK fit + training kernel: N = {}, T = {}, V = {}, G = 30, C = {} ({} threads)",
        a.n,
        a.t,
        a.v,
        if a.n < 100 { 10 } else { 40 },
        rayon::current_num_threads()
    );
    let run = |x: &ndarray::Array3<f64>| -> Result<(f64, ndarray::Array2<f64>), CliError> {
        let t = Instant::now();
        let (model, f) = Tck::fit(x.view(), &opts).map_err(CliError::kernel("bench series"))?;
        let k = f.dot(&f.t()) / model.ensemble_size() as f64;
        Ok((t.elapsed().as_secs_f64(), k))
    };
    let (ours_s, k_ours) = run(&complete)?;
    println!("  unioma, complete data: {ours_s:.2} s");
    for missing in [0.3, 0.5] {
        let x = crate::examples::process_series(a.n, a.t, a.v, missing, a.seed);
        let (s, _) = run(&x)?;
        println!("  unioma, {:.0} % missing: {s:.2} s", missing * 100.0);
    }
    if let Some(py) = &a.reference {
        let scratch = Scratch::new()?;
        let xp = scratch.0.join("x.npy");
        let kp = scratch.0.join("k.npy");
        write_array(&xp, &complete)?;
        let v = run_helper(
            py,
            &scratch.0,
            ("tck_ref.py", TCK_HELPER),
            &[&xp, &kp],
            false,
        )?;
        let ref_s = v["fit_seconds"].as_f64().unwrap_or(f64::NAN)
            + v["kernel_seconds"].as_f64().unwrap_or(f64::NAN);
        let k_ref = crate::arrays::read_matrix(&kp)?;
        // The reference kernel has diagonal G (C - 1); CKA is scale-free anyway.
        let agreement =
            cka(k_ours.view(), k_ref.view()).map_err(CliError::kernel("kernel comparison"))?;
        println!("  reference tck (PyPI), complete data: {ref_s:.2} s");
        println!(
            "  reference / unioma time: {:.1}x; CKA(ours, reference) = {agreement:.4}",
            ref_s / ours_s
        );
    }
    Ok(())
}
