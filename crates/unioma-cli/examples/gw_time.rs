//! Times exact GW on the `unioma bench gw` inputs (2-D vs 3-D clouds, seeds 1000·N + 2r):
//! median of `reps` calls per instance, averaged over instances, and the mean value
//! (`GW_TIME_EACH=1` also prints each instance).
//! `cargo run --release -p unioma-cli --example gw_time -- 64,128,256,512 10 5`

use std::time::Instant;

use unioma_ot::{gromov_wasserstein, GwOptions};

// The same seeded inputs as `unioma bench gw`: one definition, shared by source.
#[path = "../src/examples.rs"]
#[allow(dead_code)]
mod examples;
use examples::cloud_distances;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sizes: Vec<usize> = args
        .get(1)
        .map_or("64,128,256,512", String::as_str)
        .split(',')
        .map(|s| s.parse().expect("size"))
        .collect();
    let instances: usize = args.get(2).map_or(10, |s| s.parse().expect("instances"));
    let reps: usize = args.get(3).map_or(5, |s| s.parse().expect("reps"));
    let opts = GwOptions::default();
    for n in sizes {
        let (mut total, mut value, mut iters) = (0.0, 0.0, 0.0);
        for r in 0..instances {
            let seed = 1000 * n as u64 + 2 * r as u64;
            let c1 = cloud_distances(n, 2, seed);
            let c2 = cloud_distances(n, 3, seed + 1);
            let mut times = Vec::new();
            for _ in 0..reps {
                let t = Instant::now();
                let res = gromov_wasserstein(c1.view(), c2.view(), None, None, &opts).unwrap();
                times.push(t.elapsed().as_secs_f64());
                if times.len() == 1 {
                    value += res.value / instances as f64;
                }
                iters += res.iterations as f64 / (instances * reps) as f64;
            }
            times.sort_by(f64::total_cmp);
            total += times[reps / 2];
            if std::env::var_os("GW_TIME_EACH").is_some() {
                println!("  N={n} instance {r}: {:.3} ms", times[reps / 2] * 1e3);
            }
        }
        println!(
            "N={n:4} median-sum/instances {:8.3} ms  iters {iters:5.1}  mean value {value:.12e}",
            total / instances as f64 * 1e3
        );
    }
}
