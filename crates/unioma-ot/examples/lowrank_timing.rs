//! Times low-rank GW on the inputs `bench/lowrank_vs_pot.py` writes: one case folder
//! (`xs.npy`, `xt.npy` and POT's start `Q0.npy`, `R0.npy`, `g0.npy`), solved from that start
//! with POT's default options, the best of `REPEATS` (default 1) solves; with `ITERS` set,
//! exactly that many iterations (stopping threshold 0). Prints one JSON object with the time,
//! the figures of the solve and the peak resident memory of this process (`VmHWM`, which
//! includes the inputs).
//!
//! `cargo run --release -p unioma-ot --example lowrank_timing -- DIR`

use std::path::Path;
use std::time::Instant;

use ndarray::{Array1, Array2};
use ndarray_npy::read_npy;
use unioma_ot::*;

/// Peak resident set size in MiB, from `/proc/self/status` (Linux).
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn main() {
    let dir = std::env::args().nth(1).expect("usage: lowrank_timing DIR");
    let repeats: usize = std::env::var("REPEATS").map_or(1, |v| v.parse().expect("REPEATS"));
    let dir = Path::new(&dir);
    let mat = |name: &str| -> Array2<f64> { read_npy(dir.join(name)).expect("input array") };
    let (xs, xt, q0, r0) = (mat("xs.npy"), mat("xt.npy"), mat("Q0.npy"), mat("R0.npy"));
    let g0: Array1<f64> = read_npy(dir.join("g0.npy")).expect("input array");
    let start = LowRankStart {
        q: q0.view(),
        r: r0.view(),
        g: g0.view(),
    };
    let opts = match std::env::var("ITERS") {
        Ok(v) => LowRankOptions {
            stop_thr: 0.0,
            max_iter: v.parse().expect("ITERS"),
            ..Default::default()
        },
        Err(_) => LowRankOptions::default(),
    };
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeats {
        let t = Instant::now();
        let r =
            lowrank_gromov_wasserstein_samples_from(xs.view(), xt.view(), None, None, start, &opts)
                .expect("low-rank solve");
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    let r = out.expect("at least one repeat");
    let (rows, cols) = r.marginals();
    let (n, m) = (xs.nrows(), xt.nrows());
    let l1 = rows.iter().map(|v| (v - 1.0 / n as f64).abs()).sum::<f64>()
        + cols.iter().map(|v| (v - 1.0 / m as f64).abs()).sum::<f64>();
    println!(
        "{{\"n\": {n}, \"m\": {m}, \"rank\": {}, \"seconds\": {best}, \"value\": {}, \"iterations\": {}, \"converged\": {}, \"dykstra_iterations\": {}, \"marginal_l1\": {l1}, \"peak_rss_mib\": {}}}",
        r.g.len(),
        r.value,
        r.iterations,
        r.converged,
        r.dykstra_iterations,
        peak_rss_mib().map_or("null".to_string(), |v| format!("{v:.1}")),
    );
}
