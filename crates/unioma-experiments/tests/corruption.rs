//! Corruption sweeps of the two TOML readers (experiment files, training configs): every
//! single-bit flip, the complement of every byte and every truncation must give a typed error
//! or a file that passes every check — never a panic. These are files people write, so they
//! carry no checksum; a changed but valid file (`seeds = 2` -> `seeds = 3`) is accepted and
//! counted. Counts are printed
//! (`cargo test --release -p unioma-experiments --test corruption -- --nocapture`).

use std::panic::{catch_unwind, AssertUnwindSafe};

use unioma_experiments::grid::ExperimentSpec;
use unioma_train::TrainConfig;

const SPEC: &str = r#"name = "tiny"
seeds = 2
methods = ["pairwise", "pairwise+gw"]
[train]
optim = { epochs = 1, batch_size = 32 }
[[datasets]]
name = "push"
set = ["data.builtin.samples=400"]
"#;

/// Every corruption of `good`, with the offset it is at.
fn corruptions(good: &[u8]) -> Vec<(usize, Vec<u8>)> {
    let mut v = Vec::new();
    for k in 0..good.len() {
        for mask in [1u8, 2, 4, 8, 16, 32, 64, 128, 255] {
            let mut b = good.to_vec();
            b[k] ^= mask;
            v.push((k, b));
        }
    }
    for cut in 0..good.len() {
        v.push((cut, good[..cut].to_vec()));
    }
    v
}

#[test]
fn every_corruption_of_an_experiment_file_is_refused_or_valid() {
    let t = std::time::Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("e.toml");
    let (mut refused, mut accepted) = (0, 0);
    for (k, bytes) in corruptions(SPEC.as_bytes()) {
        std::fs::write(&path, &bytes).unwrap();
        let r = catch_unwind(AssertUnwindSafe(|| {
            ExperimentSpec::load(&path).and_then(|s| s.cells(None, &[]).map(|c| (s, c)))
        }))
        .unwrap_or_else(|_| panic!("the experiment reader panicked on a corruption at byte {k}"));
        match r {
            Err(e) => {
                assert!(!e.to_string().is_empty());
                refused += 1;
            }
            Ok((spec, cells)) => {
                // Whatever is accepted passes every rule, and its cells stay below --out.
                spec.check().unwrap();
                let out = dir.path().join("out");
                assert!(cells.iter().all(|c| c.dir(&out).starts_with(&out)));
                accepted += 1;
            }
        }
    }
    assert_eq!(refused + accepted, SPEC.len() * 10);
    assert!(refused > accepted);
    println!(
        "corruption sweep: experiment TOML ({} bytes): {} corruptions, {refused} refused, {accepted} still valid; {:.2} s",
        SPEC.len(),
        refused + accepted,
        t.elapsed().as_secs_f64()
    );
}

#[test]
fn every_corruption_of_a_training_config_is_refused_or_valid() {
    let t = std::time::Instant::now();
    let text = TrainConfig::default().to_toml();
    let (mut refused, mut accepted) = (0, 0);
    for (k, bytes) in corruptions(text.as_bytes()) {
        let r = catch_unwind(AssertUnwindSafe(|| {
            let s = String::from_utf8(bytes).ok()?;
            Some(TrainConfig::from_toml_with_overrides(
                &s,
                "config.toml",
                &[],
            ))
        }))
        .unwrap_or_else(|_| panic!("the config reader panicked on a corruption at byte {k}"));
        match r {
            None | Some(Err(_)) => refused += 1,
            Some(Ok(cfg)) => {
                cfg.check().unwrap();
                accepted += 1;
            }
        }
    }
    assert_eq!(refused + accepted, text.len() * 10);
    println!(
        "corruption sweep: config TOML ({} bytes): {} corruptions, {refused} refused, {accepted} still valid; {:.2} s",
        text.len(),
        refused + accepted,
        t.elapsed().as_secs_f64()
    );
}
