//! A seventh objective from outside the crate: one new definition (this file) and one
//! registry line. It trains alone and with `+gw`, reads its own typed section, and a typo in
//! that section is refused before anything is written.

mod support;

use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use unioma_train::objectives::{
    section, Objective, ObjectiveBatch, ObjectiveEntry, ObjectiveLoss, Registry, RunShape,
};
use unioma_train::trainer::Trainer;
use unioma_train::{TrainConfig, TrainError};

/// `[objective.alignment]`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct AlignmentConfig {
    /// Weight of the squared distance of paired embeddings.
    weight: f64,
}

impl Default for AlignmentConfig {
    fn default() -> Self {
        AlignmentConfig { weight: 1.0 }
    }
}

/// Mean squared distance of paired unit embeddings, summed over modality pairs (no negatives).
#[derive(Debug)]
struct Alignment(AlignmentConfig);

impl Objective for Alignment {
    fn bind(&mut self, run: &RunShape) -> unioma_train::Result<()> {
        assert!(run.modalities.len() >= 2);
        Ok(())
    }

    fn loss(&self, batch: &ObjectiveBatch<'_>, _rng: &mut ChaCha8Rng) -> ObjectiveLoss {
        let total = batch
            .pairs()
            .into_iter()
            .map(|(a, b)| (a - b).square().sum_dim(1).mean())
            .reduce(|x, y| x + y)
            .expect("a pair");
        ObjectiveLoss::new(total.mul_scalar(self.0.weight))
    }
}

fn build(s: Option<&toml::Value>) -> unioma_train::Result<Box<dyn Objective>> {
    Ok(Box::new(Alignment(section("alignment", s)?)))
}

const ALIGNMENT: ObjectiveEntry = ObjectiveEntry {
    name: "alignment",
    aliases: &[],
    build,
};

const BASE: &[&str] = &[
    "data.builtin.samples=300",
    "optim.batch_size=32",
    "optim.epochs=1",
    "structure.series_kernel=rbf",
];

fn config(registry: &Registry, sets: &[&str]) -> unioma_train::Result<TrainConfig> {
    support::config_in(registry, BASE, sets)
}

#[test]
fn a_seventh_objective_is_one_file_and_one_registry_line() {
    let registry = Registry::builtin().with(ALIGNMENT);
    let dir = tempfile::tempdir().unwrap();
    for name in ["alignment", "alignment+gw"] {
        let cfg = config(
            &registry,
            &[
                &format!("objective.name={name}"),
                "objective.alignment.weight=2.0",
            ],
        )
        .unwrap();
        let s = Trainer::with_registry(cfg, &dir.path().join(name), false, &registry)
            .unwrap()
            .run(None)
            .unwrap();
        let e = &s.epochs[0];
        assert!(
            e.train_loss.is_finite() && e.train_loss > 0.0,
            "{name}: {e:?}"
        );
        assert_eq!(e.val_gw.len(), 3);
        let log = std::fs::read_to_string(dir.path().join(name).join("log.jsonl")).unwrap();
        let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
        // `+gw` composes without the objective knowing: the GW terms appear only then.
        assert_eq!(
            first["gw"].as_array().unwrap().len(),
            if name.ends_with("+gw") { 3 } else { 0 },
            "{first}"
        );
    }

    // The built-in registry does not know it; its section's typo is named.
    let builtin = Registry::builtin();
    let e = config(&builtin, &["objective.name=alignment"]).unwrap_err();
    assert!(e.to_string().contains("alignment"), "{e}");
    let e = config(&registry, &["objective.alignment.wieght=2"]).unwrap_err();
    assert!(matches!(e, TrainError::Config { .. }), "{e:?}");
    assert!(e.to_string().contains("wieght"), "{e}");
}
