//! Times fused and semi-relaxed GW on the inputs `bench/fused_vs_pot.py` writes: for each
//! size folder under the directory given, the best of `REPEATS` (default 5) one-shot solves.
//! Prints one JSON object per line.
//!
//! `cargo run --release -p unioma-ot --example fused_timing -- DIR`

use std::path::Path;
use std::time::Instant;

use ndarray::Array2;
use ndarray_npy::read_npy;
use unioma_ot::*;

fn best_ms<R>(repeats: usize, mut f: impl FnMut() -> R) -> (f64, R) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeats {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
        out = Some(r);
    }
    (best, out.expect("at least one repeat"))
}

fn main() {
    let dir = std::env::args().nth(1).expect("usage: fused_timing DIR");
    let repeats: usize = std::env::var("REPEATS").map_or(5, |v| v.parse().expect("REPEATS"));
    let mut cases: Vec<_> = std::fs::read_dir(&dir)
        .expect("input directory")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_dir())
        .collect();
    cases.sort();
    let opts = GwOptions::default();
    for case in cases {
        let load = |name: &str| -> Array2<f64> {
            read_npy(Path::new(&case).join(name)).expect("input array")
        };
        let (c1, c2, m) = (load("C1.npy"), load("C2.npy"), load("M.npy"));
        let name = case.file_name().unwrap().to_string_lossy().to_string();
        let (fgw_ms, f) = best_ms(repeats, || {
            fused_gromov_wasserstein(m.view(), c1.view(), c2.view(), None, None, 0.5, &opts)
                .expect("fused solve")
        });
        let (srgw_ms, s) = best_ms(repeats, || {
            semirelaxed_gromov_wasserstein(c1.view(), c2.view(), None, &opts)
                .expect("semi-relaxed solve")
        });
        println!(
            "{{\"case\": \"{name}\", \"fgw_ms\": {fgw_ms}, \"fgw\": {}, \"fgw_iterations\": {}, \"srgw_ms\": {srgw_ms}, \"srgw\": {}, \"srgw_iterations\": {}}}",
            f.value, f.iterations, s.value, s.iterations
        );
    }
}
