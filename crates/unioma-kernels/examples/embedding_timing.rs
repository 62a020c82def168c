//! Times a training step's stage 2 on the host: for each of `M` modalities, the embedding
//! kernel `K_z` of `N x d` embeddings and the GW term against a consensus at the pairing of
//! samples, with its gradient ([`Embeddings::new`] then [`Embeddings::term`]). Prints the best
//! and median microseconds per modality and a checksum of the values and gradients, so a
//! change can be checked to leave the results as they were.
//!
//! `cargo run --release -p unioma-kernels --example embedding_timing -- [N] [d] [M] [REPS]`

use std::time::Instant;

use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use unioma_kernels::embedding::{Embeddings, Kernel};

fn main() {
    let arg = |i: usize, default: usize| {
        std::env::args()
            .nth(i)
            .map_or(default, |v| v.parse().expect("a whole number"))
    };
    let (n, d, m, reps) = (arg(1, 128), arg(2, 16), arg(3, 3), arg(4, 2000));
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let zs: Vec<Array2<f64>> = (0..m)
        .map(|_| Array2::from_shape_fn((n, d), |_| rng.random_range(-1.0f64..1.0)))
        .collect();
    // A consensus like a barycenter's: symmetric, unit diagonal, entries in (0, 1].
    let x: Array2<f64> = Array2::from_shape_fn((n, 3), |_| rng.random_range(-1.0..1.0));
    let cstar = Array2::from_shape_fn((n, n), |(i, j)| {
        let s: f64 = (0..3).map(|k| (x[[i, k]] - x[[j, k]]).powi(2)).sum::<f64>();
        (-s).exp()
    });
    let kernel = Kernel::Rbf { gamma_max: 16.0 };
    let mut times = Vec::with_capacity(reps);
    let mut checksum = 0.0;
    for r in 0..reps {
        let t = Instant::now();
        let mut sum = 0.0;
        for z in &zs {
            let term = Embeddings::new(z.view(), kernel)
                .and_then(|e| e.term(cstar.view(), None))
                .expect("a valid term");
            sum += term.value + term.grad.sum();
        }
        times.push(t.elapsed().as_secs_f64() * 1e6 / m as f64);
        if r == 0 {
            checksum = sum;
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "N = {n}, d = {d}, M = {m}: best {:.1} us, median {:.1} us per modality; checksum {checksum:.17e}",
        times[0],
        times[reps / 2]
    );
}
