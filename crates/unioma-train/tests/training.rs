//! End-to-end training on the built-in pushing data: resume equality, config errors before
//! training, and what the GW term does.

use unioma_data::TargetData;
use unioma_train::trainer::Trainer;
use unioma_train::TrainConfig;

fn small(sets: &[&str]) -> TrainConfig {
    let mut all = vec![
        "data.samples=600",
        "optim.batch_size=32",
        "optim.epochs=2",
        "structure.tck_randomisations=2",
        "structure.tck_components=6",
        "log.progress=false",
    ];
    all.extend_from_slice(sets);
    let sets: Vec<String> = all.iter().map(|s| s.to_string()).collect();
    TrainConfig::from_toml_with_overrides("", "test", &sets).unwrap()
}

fn test_embeddings(t: &Trainer) -> Vec<f64> {
    t.embed_split("test")
        .unwrap()
        .iter()
        .flat_map(|a| a.iter().copied())
        .collect()
}

#[test]
fn resumed_run_ends_with_the_same_weights() {
    let cfg = small(&["objective.name=pairwise+gw", "optim.threads=2"]);
    let dir = tempfile::tempdir().unwrap();
    let mut full = Trainer::new(cfg.clone(), &dir.path().join("full"), false).unwrap();
    let summary = full.run(None).unwrap();
    assert!(summary.steps >= 20, "{}", summary.steps);

    let part = dir.path().join("part");
    let mut first = Trainer::new(cfg.clone(), &part, false).unwrap();
    // Stop mid-epoch: step 7 of the first epoch.
    let stopped = first.run(Some(7)).unwrap();
    assert_eq!(stopped.steps, 7);
    drop(first);
    let mut resumed = Trainer::new(cfg.clone(), &part, true).unwrap();
    assert_eq!(resumed.state.step, 7);
    let end = resumed.run(None).unwrap();
    assert_eq!(end.steps, summary.steps);
    assert_eq!(
        test_embeddings(&full),
        test_embeddings(&resumed),
        "weights differ after resume"
    );
    assert_eq!(end.lambda, summary.lambda);
    for (a, b) in end.epochs.iter().zip(&summary.epochs) {
        assert_eq!(
            (a.train_loss, a.val_contrastive, &a.val_gw),
            (b.train_loss, b.val_contrastive, &b.val_gw)
        );
    }
    // A different config refuses to resume.
    let other = small(&[
        "objective.name=pairwise+gw",
        "optim.lr=0.01",
        "optim.threads=2",
    ]);
    let e = Trainer::new(other, &part, true).err().unwrap().to_string();
    assert!(e.contains("config differs"), "{e}");
}

#[test]
fn bad_configs_fail_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let e = TrainConfig::from_toml_with_overrides("[optim]\nbatchsize = 3\n", "exp.toml", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("batchsize") && e.contains("exp.toml"), "{e}");

    let e = Trainer::new(
        small(&["data.modalities=[\"image\", \"lidar\"]"]),
        &out,
        false,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("lidar") && e.contains("proprio"), "{e}");
    let e = Trainer::new(
        small(&[
            "objective.name=triangle",
            "data.modalities=[\"image\", \"force\"]",
        ]),
        &out,
        false,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("TRIANGLE") && e.contains("3 modalities"), "{e}");
    let e = Trainer::new(small(&["data.downsample=sonar"]), &out, false)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("data.downsample"), "{e}");
    assert!(
        !out.exists(),
        "nothing is written before the config is accepted"
    );
}

#[test]
fn every_objective_trains_with_and_without_gw_and_async_batches_work() {
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "symile",
        "gram+gw",
        "triangle",
        "comm+gw",
        "pairwise-ot",
        "symile+gw",
    ] {
        let cfg = small(&[
            &format!("objective.name={name}"),
            "optim.epochs=1",
            "structure.series_kernel=rbf",
        ]);
        let s = Trainer::new(cfg, &dir.path().join(name), false)
            .unwrap()
            .run(None)
            .unwrap();
        let e = &s.epochs[0];
        assert!(
            e.train_loss.is_finite() && e.val_contrastive.is_finite(),
            "{name}: {e:?}"
        );
        assert_eq!(e.val_gw.len(), 3);
    }
    // Asynchronous ablation: force at every second sample.
    let cfg = small(&[
        "objective.name=pairwise+gw",
        "data.downsample=force",
        "optim.epochs=1",
    ]);
    let s = Trainer::new(cfg, &dir.path().join("async"), false)
        .unwrap()
        .run(None)
        .unwrap();
    assert!(s.epochs[0].val_gw.iter().all(|g| g.is_finite()));
    let log = std::fs::read_to_string(dir.path().join("async/log.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    for key in [
        "data",
        "kernels",
        "barycenter",
        "forward",
        "couplings",
        "backward",
        "optimiser",
    ] {
        assert!(
            first["times"][key].as_f64().is_some(),
            "phase {key} missing in {first}"
        );
    }
    assert_eq!(first["gw"].as_array().unwrap().len(), 3);
}

fn probe_mse(t: &Trainer) -> f64 {
    let emb = |s: &str| unioma_eval::probe::concat(&t.embed_split(s).unwrap());
    let target = |s: &str| match &t.data.splits[s].targets["object_next"] {
        TargetData::Values(v) => v
            .clone()
            .into_dimensionality::<ndarray::Ix2>()
            .unwrap()
            .mapv(f64::from),
        TargetData::Labels(_) => unreachable!("regression target"),
    };
    let (a, b, c) = (emb("train"), emb("val"), emb("test"));
    let (ya, yb, yc) = (target("train"), target("val"), target("test"));
    unioma_eval::probe::ridge_probe(
        (a.view(), ya.view()),
        (b.view(), yb.view()),
        (c.view(), yc.view()),
    )
    .unwrap()
    .test_mse
}

#[test]
fn gw_term_lowers_test_structure_distance_and_training_beats_random_encoders() {
    let dir = tempfile::tempdir().unwrap();
    let sets = [
        "data.samples=1200",
        "optim.batch_size=64",
        "optim.epochs=6",
        "optim.lr=0.003",
        "structure.series_kernel=rbf",
    ];
    let run = |name: &str| {
        let mut all: Vec<&str> = sets.to_vec();
        let n = format!("objective.name={name}");
        all.push(&n);
        let mut t = Trainer::new(small(&all), &dir.path().join(name), false).unwrap();
        let random = probe_mse(&t);
        t.run(None).unwrap();
        let gw: f64 = t.split_losses("test").unwrap().gw.iter().sum();
        (t, random, gw)
    };
    let (pw, random, gw_pw) = run("pairwise");
    let (uni, random2, gw_uni) = run("pairwise+gw");
    assert_eq!(random, random2, "same seed, same initial encoders");
    let (mse_pw, mse_uni) = (probe_mse(&pw), probe_mse(&uni));
    eprintln!("test GW: pairwise {gw_pw:.5}, pairwise+gw {gw_uni:.5}; probe MSE random {random:.4}, pairwise {mse_pw:.4}, pairwise+gw {mse_uni:.4}");
    assert!(
        gw_uni < gw_pw,
        "GW term should lower the test GW: {gw_uni} vs {gw_pw}"
    );
    assert!(
        mse_pw < random && mse_uni < random,
        "trained encoders beat random ones: {mse_pw}, {mse_uni} vs {random}"
    );
}
