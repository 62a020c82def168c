//! What the trainer's integration tests share: configs built from `--set` lines, on the test
//! device (`UNIOMA_TEST_DEVICE`: `cpu`, the default, `wgpu` or `cuda`).

use unioma_train::objectives::Registry;
use unioma_train::trainer::Trainer;
use unioma_train::TrainConfig;

/// The config of `base` then `extra` (`key=value` lines, later ones win), with the progress
/// bar off and `optim.device` set to the test device, parsed against `registry`.
pub fn config_in(
    registry: &Registry,
    base: &[&str],
    extra: &[&str],
) -> unioma_train::Result<TrainConfig> {
    let device = format!(
        "optim.device={}",
        unioma_train::device::test_choice().name()
    );
    let sets: Vec<String> = ["log.progress=false", device.as_str()]
        .iter()
        .chain(base)
        .chain(extra)
        .map(|s| s.to_string())
        .collect();
    TrainConfig::from_toml_with_registry("", "test", &sets, registry)
}

/// [`config_in`] with the built-in objectives, for configs the test knows to be valid.
#[allow(dead_code)] // not every test file builds only valid configs
pub fn config(base: &[&str], extra: &[&str]) -> TrainConfig {
    config_in(&Registry::builtin(), base, extra).unwrap()
}

/// One trainer at a time within a test binary, for tests that compare runs (and
/// those beside them): burn's CPU kernels share rayon's global pool, whose parallel sums are not
/// promised to split the same way while another trainer steps beside them.
#[allow(dead_code)] // not every test file compares runs
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static ONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ONE.lock().unwrap_or_else(|e| e.into_inner())
}

/// The run's frozen test-split embeddings, all modalities in one flat vector (to compare runs).
#[allow(dead_code)] // not every test file compares embeddings
pub fn test_embeddings(t: &Trainer) -> Vec<f64> {
    flat(&t.embed_split("test").unwrap())
}

/// Largest difference two runs of one seed may show in their test embeddings. f32 sums can
/// round differently from one run to the next when threads interleave differently (burn's CPU
/// kernels on rayon's global pool beside stage 1's threads; lavapipe's shader threads): seen
/// 3e-8 on flex and 1.4e-7 on lavapipe, in a few runs of many. Anything a resume could get
/// wrong (batch order, optimiser moments, lambda, the stage-1 lambda) moves them by far more;
/// the prefetch test checks that a one-step-old lambda alone exceeds it a hundredfold.
#[allow(dead_code)] // not every test file compares runs
pub const RUN_TOL: f64 = 1e-5;

/// The largest entrywise difference of two equally long vectors.
#[allow(dead_code)] // not every test file compares runs
pub fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Asserts two runs agree within [`RUN_TOL`], naming what is compared and the difference.
#[allow(dead_code)] // not every test file compares runs
pub fn assert_runs_agree(a: &[f64], b: &[f64], what: &str) {
    let d = max_diff(a, b);
    assert!(
        d <= RUN_TOL,
        "{what}: runs differ by up to {d:e} (> {RUN_TOL:e})"
    );
}

/// Embeddings of all modalities in one flat vector.
#[allow(dead_code)] // not every test file compares embeddings
pub fn flat(embeddings: &[ndarray::Array2<f64>]) -> Vec<f64> {
    embeddings.iter().flat_map(|a| a.iter().copied()).collect()
}
