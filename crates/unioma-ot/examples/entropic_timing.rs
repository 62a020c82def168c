//! Entropic GW (projected gradient) with and without Anderson acceleration on point clouds
//! as `bench/python_vs_pot.py` builds them (Euclidean distances of N points in the plane
//! against N in 3-d, divided by their maximum): outer steps, time, value and how far the two
//! plans are apart. One line per (epsilon, N).
//!
//! `cargo run --release -p unioma-ot --example entropic_timing -- [N,N,...] [EPS,EPS,...]`

use std::time::Instant;

use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use unioma_ot::{entropic_gromov_wasserstein, EntropicOptions};

fn cloud(rng: &mut ChaCha8Rng, n: usize, d: usize) -> Array2<f64> {
    // Box–Muller normals.
    let x: Vec<f64> = (0..n * d)
        .map(|_| {
            let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        })
        .collect();
    let mut c = Array2::from_shape_fn((n, n), |(i, j)| {
        (0..d)
            .map(|k| (x[i * d + k] - x[j * d + k]).powi(2))
            .sum::<f64>()
            .sqrt()
    });
    let max = c.iter().cloned().fold(0.0, f64::max);
    c /= max;
    c
}

/// A comma-separated list, or `default`'s.
fn list<T: std::str::FromStr>(arg: Option<&String>, default: &str) -> Vec<T> {
    arg.map_or(default, |s| s.as_str())
        .split(',')
        .map(|v| v.parse().unwrap_or_else(|_| panic!("not a number: {v}")))
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sizes: Vec<usize> = list(args.get(1), "64,128,256");
    let epsilons: Vec<f64> = list(args.get(2), "0.1,0.01");
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for &eps in &epsilons {
        for &n in &sizes {
            let (a, b) = (cloud(&mut rng, n, 2), cloud(&mut rng, n, 3));
            let mut out = Vec::new();
            for depth in [0, 5] {
                let opts = EntropicOptions {
                    epsilon: eps,
                    anderson_depth: depth,
                    ..Default::default()
                };
                let mut best = f64::INFINITY;
                let mut r = None;
                for _ in 0..5 {
                    let t = Instant::now();
                    let x =
                        entropic_gromov_wasserstein(a.view(), b.view(), None, None, None, &opts)
                            .expect("solve");
                    best = best.min(t.elapsed().as_secs_f64() * 1e3);
                    r = Some(x);
                }
                out.push((best, r.expect("a solve")));
            }
            let diff = (&out[0].1.plan - &out[1].1.plan)
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            println!(
                "eps {eps} N {n}: plain {} steps {:.2} ms value {:.12} | anderson {} steps {:.2} ms value {:.12} | speedup {:.2}x, plans differ by {diff:.1e}",
                out[0].1.iterations, out[0].0, out[0].1.value,
                out[1].1.iterations, out[1].0, out[1].1.value,
                out[0].0 / out[1].0
            );
        }
    }
}
