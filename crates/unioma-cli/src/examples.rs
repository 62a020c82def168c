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
