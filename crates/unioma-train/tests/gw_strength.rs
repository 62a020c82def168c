//! The GW term's strength and lambda's learning: `alpha_scale = relative` fixes alpha from the
//! first step, plain gradient steps move lambda where AdamW barely does, and early stopping
//! keeps the best epoch's weights.

mod support;

use unioma_train::trainer::Trainer;
use unioma_train::TrainConfig;

const SMALL: &[&str] = &[
    "data.builtin.samples=400",
    "optim.batch_size=32",
    "optim.epochs=2",
    "structure.series_kernel=rbf",
    "objective.name=pairwise+gw",
];

fn small(sets: &[&str]) -> TrainConfig {
    support::config(SMALL, sets)
}

fn first_step(dir: &std::path::Path) -> serde_json::Value {
    let log = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
    serde_json::from_str(log.lines().next().unwrap()).unwrap()
}

#[test]
fn relative_alpha_is_the_gw_share_of_the_first_contrastive_loss() {
    let _one = support::one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rel");
    let s = Trainer::new(
        small(&["objective.alpha_scale=relative", "objective.alpha=0.5"]),
        &out,
        false,
    )
    .unwrap()
    .run(None)
    .unwrap();
    let f = first_step(&out);
    let c = f["contrastive"].as_f64().unwrap();
    let g: f64 = f["gw"]
        .as_array()
        .unwrap()
        .iter()
        .zip(f["lambda"].as_array().unwrap())
        .map(|(d, l)| d.as_f64().unwrap() * l.as_f64().unwrap())
        .sum();
    assert!(
        (s.alpha * g - 0.5 * c).abs() < 1e-9 * c,
        "{} {g} {c}",
        s.alpha
    );
    assert!(
        s.alpha > 10.0,
        "the GW term is far below L_c at alpha 1: {}",
        s.alpha
    );
    // The step's loss is L_c + alpha_eff * (sum lambda d + tau sum lambda ln lambda), the
    // entropy term at the default tau (relative alpha is fixed against sum lambda d alone).
    let tau = small(&[]).objective.lambda_temperature;
    assert!(tau > 0.0);
    let neg_entropy: f64 = f["lambda"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_f64().unwrap())
        .map(|l| l * l.ln())
        .sum();
    let loss = f["loss"].as_f64().unwrap();
    let want = 1.5 * c + s.alpha * tau * neg_entropy;
    assert!((loss - want).abs() < 1e-4 * c, "{loss} vs {want}");

    // A resumed run keeps the alpha of its first step.
    let part = dir.path().join("part");
    let cfg = small(&["objective.alpha_scale=relative", "objective.alpha=0.5"]);
    Trainer::new(cfg.clone(), &part, false)
        .unwrap()
        .run(Some(5))
        .unwrap();
    let resumed = Trainer::new(cfg, &part, true).unwrap().run(None).unwrap();
    assert_eq!(resumed.alpha, s.alpha);
    support::assert_runs_agree(&resumed.lambda, &s.lambda, "lambda after the resume");
}

#[test]
fn plain_gradient_steps_move_lambda_and_the_temperature_orders_it_by_gw() {
    let _one = support::one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let spread = |sets: &[&str], name: &str| {
        let s = Trainer::new(small(sets), &dir.path().join(name), false)
            .unwrap()
            .run(None)
            .unwrap();
        let hi = s.lambda.iter().cloned().fold(f64::MIN, f64::max);
        let lo = s.lambda.iter().cloned().fold(f64::MAX, f64::min);
        (hi - lo, s)
    };
    let (adamw, _) = spread(&["objective.lambda_optimizer=adamw"], "adamw");
    let (sgd, s) = spread(
        &[
            "objective.lambda_optimizer=sgd",
            "objective.lambda_lr=20",
            "objective.lambda_temperature=0.02",
        ],
        "sgd",
    );
    assert!(
        adamw < 0.05,
        "AdamW at lr 1e-3 barely moves lambda: {adamw}"
    );
    assert!(
        sgd > 2.0 * adamw && sgd > 0.05,
        "sgd {sgd} vs adamw {adamw}"
    );
    // The largest weight goes to the modality whose embeddings match C* best.
    let last = s.epochs.last().unwrap();
    let best_gw = (0..3)
        .min_by(|&a, &b| last.val_gw[a].total_cmp(&last.val_gw[b]))
        .unwrap();
    let best_lambda = (0..3)
        .max_by(|&a, &b| s.lambda[a].total_cmp(&s.lambda[b]))
        .unwrap();
    assert_eq!(best_gw, best_lambda, "{:?} {:?}", last.val_gw, s.lambda);
}

#[test]
fn early_stopping_keeps_the_best_epoch() {
    let _one = support::one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    // No later epoch can beat the first by 1e9: the run stops after 1 + patience epochs
    // with the first epoch's weights.
    let stopped = dir.path().join("stopped");
    let mut t = Trainer::new(
        small(&[
            "optim.epochs=6",
            "optim.patience=2",
            "optim.min_delta=1e9",
            "optim.schedule=constant",
        ]),
        &stopped,
        false,
    )
    .unwrap();
    let s = t.run(None).unwrap();
    assert_eq!(s.epochs.len(), 3);
    assert_eq!(s.best_epoch, Some(1));
    let one = dir.path().join("one");
    let mut t1 = Trainer::new(
        small(&["optim.epochs=1", "optim.schedule=constant"]),
        &one,
        false,
    )
    .unwrap();
    t1.run(None).unwrap();
    let kept = t.embed_split("test").unwrap();
    support::assert_runs_agree(
        &support::flat(&kept),
        &support::test_embeddings(&t1),
        "best weights kept",
    );
    // What evaluation opens, and what a resume finds: the finished run with those weights
    // (each opened once its folder's lock is free).
    drop(t);
    let reopened = Trainer::open(&stopped).unwrap();
    assert!(reopened.state.finished);
    support::assert_runs_agree(
        &support::test_embeddings(&reopened),
        &support::flat(&kept),
        "reopened run",
    );
    let cfg = reopened.cfg.clone();
    drop(reopened);
    let again = Trainer::new(cfg, &stopped, true)
        .unwrap()
        .run(None)
        .unwrap();
    assert_eq!(again.epochs.len(), 3, "nothing left to train");
}

#[test]
fn an_evaluation_before_the_first_step_does_not_change_the_run() {
    let _one = support::one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let cfg = small(&["optim.epochs=1"]);
    let mut looked = Trainer::new(cfg.clone(), &dir.path().join("looked"), false).unwrap();
    let untrained = looked.embed_split("test").unwrap();
    looked.run(None).unwrap();
    let mut plain = Trainer::new(cfg, &dir.path().join("plain"), false).unwrap();
    plain.run(None).unwrap();
    let trained = plain.embed_split("test").unwrap();
    assert_ne!(untrained, trained);
    support::assert_runs_agree(
        &support::test_embeddings(&looked),
        &support::flat(&trained),
        "a run evaluated before its first step",
    );
}

/// The defaults that RESULTS.md measures (and docs/config.md states): a change here is a change
/// of the measured configuration, so it has to be re-measured and the tables updated.
#[test]
fn the_defaults_are_the_measured_ones() {
    use unioma_train::config::{AlphaScale, BarycenterCouplings, Couplings, LambdaOptimizer};
    let d = TrainConfig::from_toml_with_overrides("", "test", &[]).unwrap();
    assert_eq!(d.objective.name, "pairwise+gw");
    assert_eq!(d.objective.alpha, 0.1);
    assert_eq!(d.objective.alpha_scale, AlphaScale::Relative);
    assert!(d.objective.learn_lambda);
    assert_eq!(d.objective.lambda_optimizer, LambdaOptimizer::Sgd);
    assert_eq!(d.objective.lambda_lr, 10.0);
    assert_eq!(d.objective.lambda_temperature, 0.05);
    assert_eq!(d.structure.couplings, Couplings::Pairing);
    assert_eq!(
        d.structure.barycenter_couplings,
        BarycenterCouplings::Solved
    );
    assert!(d.structure.prefetch);
    assert_eq!((d.optim.epochs, d.data.builtin.samples), (5, 4000));
}
