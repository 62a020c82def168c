//! Seeded example structures: Euclidean distance matrices of random point clouds.

use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Distances of `n` points uniform in the unit cube of dimension `d`, divided by their maximum.
pub fn cloud_distances(n: usize, d: usize, seed: u64) -> Array2<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pts: Vec<f64> = (0..n * d).map(|_| rng.random::<f64>()).collect();
    let mut c = Array2::zeros((n, n));
    for i in 0..n {
        for k in i + 1..n {
            let s: f64 = (0..d)
                .map(|t| (pts[i * d + t] - pts[k * d + t]).powi(2))
                .sum();
            c[[i, k]] = s.sqrt();
            c[[k, i]] = c[[i, k]];
        }
    }
    let m = c.iter().fold(0.0f64, |a, &b| a.max(b));
    if m > 0.0 {
        c /= m;
    }
    c
}

/// Multivariate series from four generating processes (sinusoids of 1, 2, 3.5 and 5 cycles with
/// phase noise; each variable a phase-shifted copy with its own noise), a fraction `missing`
/// of values set to NaN at random (one value of each series always kept). Row order cycles
/// through the processes.
pub fn process_series(
    n: usize,
    t: usize,
    v: usize,
    missing: f64,
    seed: u64,
) -> ndarray::Array3<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let freqs = [1.0, 2.0, 3.5, 5.0];
    let mut x = ndarray::Array3::zeros((n, t, v));
    for i in 0..n {
        let f = freqs[i % freqs.len()];
        let phase: f64 = rng.random_range(0.0..0.6);
        for tt in 0..t {
            for k in 0..v {
                let arg = std::f64::consts::TAU * f * tt as f64 / t as f64 + phase + 0.7 * k as f64;
                x[[i, tt, k]] = arg.sin() + 0.3 * (rng.random::<f64>() - 0.5);
            }
        }
    }
    if missing > 0.0 {
        for mut series in x.outer_iter_mut() {
            // Blanked at random, but never a whole series: a series with no observed value
            // is refused by the fit.
            let keep = rng.random_range(0..series.len());
            for (k, val) in series.iter_mut().enumerate() {
                if rng.random::<f64>() < missing && k != keep {
                    *val = f64::NAN;
                }
            }
        }
    }
    x
}
