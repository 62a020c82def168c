//! Reference values of the GW term for `unioma.torch.UniOMA`: for one batch (input features,
//! raw embeddings, lambda's logits, alpha) and each coupling mode, what the trainer's structure
//! functions give in f64: the input kernels, `C*`, every `d_m`, lambda, `alpha_eff`, the loss,
//! its gradients with respect to the raw embeddings and to `w`, and `w` after lambda's step.
//!
//! The fixtures under `tests/fixtures/torch_parity/` are what the Python package's tests compare
//! with; this test recomputes them and fails when the trainer drifts from them. Rewrite them with
//! `UNIOMA_WRITE_FIXTURES=1 cargo test --release --test torch_parity`.

use std::path::PathBuf;

use ndarray::{Array1, Array2, Axis};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::{json, Value};
use unioma_kernels::{rbf_kernel, unit_diagonal};
use unioma_train::config::TrainConfig;
use unioma_train::structure::StructureOptions;

const N: usize = 16;
const CONTRASTIVE: f64 = 2.5;
const W: [f64; 3] = [0.3, -0.2, 0.1];

fn normal(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Array2<f64> {
    Array2::from_shape_fn((rows, cols), |_| StandardNormal.sample(rng))
}

fn matrix(a: &Array2<f64>) -> Value {
    json!(a.rows().into_iter().map(|r| r.to_vec()).collect::<Vec<_>>())
}

fn softmax(w: &[f64]) -> Vec<f64> {
    let m = w.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = w.iter().map(|v| (v - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

/// The batch: two RBF modalities (5 features each; b a row-swapped copy of a), one TCK-like modality (non-negative
/// posterior features, kernel `F Fᵀ` with unit diagonal), raw embeddings of width 4.
struct Batch {
    features: Vec<Array2<f64>>,
    kinds: Vec<&'static str>,
    z: Vec<Array2<f64>>,
}

fn batch() -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let f0 = normal(N, 5, &mut rng);
    // Modality b sees a's samples with half of them swapped in pairs: the GW couplings of the
    // solved barycenter then move off the pairing of samples.
    let swapped: Vec<usize> = (0..N).map(|i| if i < N / 2 { i ^ 1 } else { i }).collect();
    let f1 = f0.select(Axis(0), &swapped) + normal(N, 5, &mut rng) * 0.05;
    let f2 = normal(N, 8, &mut rng).mapv(f64::abs);
    // Embeddings that share some of the inputs' structure, so the couplings are not trivial.
    let z = (0..3)
        .map(|m| {
            let base = [&f0, &f1, &f2][m];
            let proj = normal(base.ncols(), 4, &mut rng);
            base.dot(&proj) + normal(N, 4, &mut rng) * 0.5
        })
        .collect();
    Batch {
        features: vec![f0, f1, f2],
        kinds: vec!["rbf", "rbf", "tck"],
        z,
    }
}

fn input_kernel(kind: &str, f: &Array2<f64>) -> Array2<f64> {
    match kind {
        "rbf" => rbf_kernel(f.view(), None).expect("finite features").0,
        _ => unit_diagonal(&f.dot(&f.t())),
    }
}

/// One case of the fixtures, computed with the trainer's structure functions.
fn case(couplings: &str, barycenter: &str, alpha_scale: &str) -> Value {
    let sets = vec![
        format!("structure.couplings={couplings}"),
        format!("structure.barycenter_couplings={barycenter}"),
        format!("objective.alpha_scale={alpha_scale}"),
    ];
    let cfg = TrainConfig::parse("", "torch_parity", &sets).expect("valid overrides");
    let opts = StructureOptions {
        config: cfg.structure.clone(),
        parallel: false,
    };
    let o = &cfg.objective;
    let b = batch();
    let kernels: Vec<Array2<f64>> = b
        .kinds
        .iter()
        .zip(&b.features)
        .map(|(k, f)| input_kernel(k, f))
        .collect();
    let rows: Vec<Vec<usize>> = (0..3).map(|_| (0..N).collect()).collect();
    let lambda = softmax(&W);
    let cstar = opts
        .consensus(&kernels, &rows, &lambda, N)
        .expect("consensus");
    let mut d = Vec::new();
    let mut grad_z = Vec::new();
    for (z, r) in b.z.iter().zip(&rows) {
        let norm: Array1<f64> = z.map_axis(Axis(1), |r| r.dot(&r).sqrt().max(1e-12));
        let zn = z / &norm.clone().insert_axis(Axis(1));
        let host = opts.host_term(&cstar, &zn, r).expect("GW term");
        d.push(host.value);
        // The backward of the normalisation zn = z / |z|: (g - zn (zn · g)) / |z|, of d_m.
        let radial = (&zn * &host.grad).sum_axis(Axis(1)).insert_axis(Axis(1));
        let g = (&host.grad - &(&zn * &radial)) / &norm.insert_axis(Axis(1));
        grad_z.push(g);
    }
    let tau = o.lambda_temperature;
    let weighted: f64 = lambda.iter().zip(&d).map(|(l, d)| l * d).sum();
    let neg_entropy: f64 = lambda.iter().map(|l| l * l.ln()).sum();
    let structural = weighted + tau * neg_entropy;
    let alpha_eff = match alpha_scale {
        "relative" => o.alpha * CONTRASTIVE / weighted,
        _ => o.alpha,
    };
    let total = CONTRASTIVE + alpha_eff * structural;
    // d loss / d z_m = alpha_eff lambda_m d d_m / d z_m.
    let grad_z: Vec<Array2<f64>> = grad_z
        .iter()
        .zip(&lambda)
        .map(|(g, l)| g * (alpha_eff * l))
        .collect();
    // d/dw of sum softmax(w)_m d_m + tau sum lambda ln lambda, per unit alpha.
    let grad_s: Vec<f64> = lambda
        .iter()
        .zip(&d)
        .map(|(l, dm)| l * (dm - weighted) + tau * l * (l.ln() - neg_entropy))
        .collect();
    let grad_w: Vec<f64> = grad_s.iter().map(|g| alpha_eff * g).collect();
    // The trainer's lambda step: lr / alpha on the gradient of the total loss.
    let w_next: Vec<f64> = W
        .iter()
        .zip(&grad_w)
        .map(|(w, g)| w - o.lambda_lr / alpha_eff * g)
        .collect();
    json!({
        "config": {
            "couplings": couplings,
            "barycenter_couplings": barycenter,
            "alpha_scale": alpha_scale,
            "alpha": o.alpha,
            "lambda_lr": o.lambda_lr,
            "lambda_temperature": tau,
            "embedding_kernel": "rbf",
            "embedding_gamma_max": cfg.structure.embedding_gamma_max,
            "barycenter_iters": cfg.structure.barycenter_iters,
            "gw_max_iter": cfg.structure.gw_max_iter,
        },
        "modalities": ["a", "b", "c"],
        "input_kinds": b.kinds,
        "features": b.features.iter().map(matrix).collect::<Vec<_>>(),
        "embeddings": b.z.iter().map(matrix).collect::<Vec<_>>(),
        "w": W,
        "contrastive": CONTRASTIVE,
        "input_kernels": kernels.iter().map(matrix).collect::<Vec<_>>(),
        "lambda": lambda,
        "cstar": matrix(&cstar),
        "d": d,
        "alpha_eff": alpha_eff,
        "loss": total,
        "grad_embeddings": grad_z.iter().map(matrix).collect::<Vec<_>>(),
        "grad_w": grad_w,
        "w_next": w_next,
    })
}

fn cases() -> Vec<(String, Value)> {
    let mut out = Vec::new();
    for couplings in ["pairing", "solved"] {
        for barycenter in ["pairing", "solved"] {
            out.push((
                format!("{couplings}_{barycenter}"),
                case(couplings, barycenter, "relative"),
            ));
        }
    }
    out.push((
        "pairing_solved_absolute".into(),
        case("pairing", "solved", "absolute"),
    ));
    out
}

/// Every number of `a` and `b` (same layout) within `tol` relative (absolute below 1).
fn assert_close(a: &Value, b: &Value, tol: f64, at: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= tol * x.abs().max(y.abs()).max(1.0),
                "{at}: {x} vs {y}"
            );
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}: lengths");
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                assert_close(x, y, tol, &format!("{at}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{at}: keys"
            );
            for (k, v) in x {
                assert_close(v, &y[k], tol, &format!("{at}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

#[test]
fn the_torch_fixtures_are_the_trainers_values() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/torch_parity");
    let write = std::env::var_os("UNIOMA_WRITE_FIXTURES").is_some();
    for (name, value) in cases() {
        let path = dir.join(format!("{name}.json"));
        if write {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&path, serde_json::to_string(&value).unwrap()).unwrap();
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e} (write it with UNIOMA_WRITE_FIXTURES=1)",
                path.display()
            )
        });
        let stored: Value = serde_json::from_str(&text).unwrap();
        // Solved couplings are Frank–Wolfe iterates: allow the last bits to differ by platform.
        assert_close(&value, &stored, 1e-9, &name);
    }
}

#[test]
fn the_relative_alpha_puts_the_weighted_term_at_alpha_times_the_contrastive_loss() {
    let v = case("pairing", "solved", "relative");
    let lambda: Vec<f64> = serde_json::from_value(v["lambda"].clone()).unwrap();
    let d: Vec<f64> = serde_json::from_value(v["d"].clone()).unwrap();
    let weighted: f64 = lambda.iter().zip(&d).map(|(l, d)| l * d).sum();
    let a = v["alpha_eff"].as_f64().unwrap();
    assert!((a * weighted - 0.1 * CONTRASTIVE).abs() < 1e-12);
    assert!(d.iter().all(|d| d.is_finite() && *d > 0.0), "{d:?}");
}
