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

/// One trainer at a time within a test binary, for tests that compare runs bit for bit (and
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
    t.embed_split("test")
        .unwrap()
        .iter()
        .flat_map(|a| a.iter().copied())
        .collect()
}
