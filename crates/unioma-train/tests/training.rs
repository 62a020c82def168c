//! End-to-end training on the built-in pushing data: resume equality, config errors before
//! training, and what the GW term does.

mod support;

use unioma_data::TargetData;
use unioma_train::trainer::Trainer;
use unioma_train::TrainConfig;

const SMALL: &[&str] = &[
    "data.builtin.samples=600",
    "optim.batch_size=32",
    "optim.epochs=2",
    "structure.tck_randomisations=2",
    "structure.tck_components=6",
];

fn small(sets: &[&str]) -> TrainConfig {
    support::config(SMALL, sets)
}

#[test]
fn a_cached_tck_is_the_fitted_one_and_a_damaged_cache_is_refitted() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    let cached = |seed: u64| {
        small(&[
            "optim.epochs=1",
            &format!("seed={seed}"),
            &format!("structure.tck_cache={}", cache.display()),
        ])
    };
    let fitted = |run: &str| std::fs::read(dir.path().join(run).join("tck-force.json")).unwrap();
    let files = || {
        // The entries, without their digests.
        let mut f: Vec<_> = std::fs::read_dir(&cache)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        f.sort();
        f
    };
    Trainer::new(cached(1), &dir.path().join("a"), false).unwrap();
    let entries = files();
    assert_eq!(entries.len(), 1, "{entries:?}");
    assert_eq!(std::fs::read(&entries[0]).unwrap(), fitted("a"));
    // A second run of the same data and seed reads it; without the cache it fits the same.
    Trainer::new(cached(1), &dir.path().join("b"), false).unwrap();
    Trainer::new(
        small(&["optim.epochs=1", "seed=1"]),
        &dir.path().join("c"),
        false,
    )
    .unwrap();
    assert_eq!(fitted("b"), fitted("a"));
    assert_eq!(fitted("c"), fitted("a"));
    // Another seed is another entry.
    Trainer::new(cached(2), &dir.path().join("d"), false).unwrap();
    assert_eq!(files().len(), 2);
    // A truncated entry is not trusted: the run fits again and repairs it.
    let bytes = std::fs::read(&entries[0]).unwrap();
    std::fs::write(&entries[0], &bytes[..bytes.len() / 2]).unwrap();
    Trainer::new(cached(1), &dir.path().join("e"), false).unwrap();
    assert_eq!(fitted("e"), fitted("a"));
    assert_eq!(std::fs::read(&entries[0]).unwrap(), bytes);
}

#[test]
fn prefetched_stage1_is_the_in_step_one_and_a_prefetching_run_resumes_exactly() {
    let _one = support::one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, sets: &[&str], stop: Option<u64>| {
        let mut all = vec!["objective.name=pairwise+gw", "optim.threads=2"];
        all.extend_from_slice(sets);
        let mut t = Trainer::new(small(&all), &dir.path().join(name), stop == Some(0)).unwrap();
        let s = t.run(stop.filter(|&s| s > 0)).unwrap();
        (support::test_embeddings(&t), s)
    };
    // With lambda held uniform the prefetched C* is the in-step one: the same run, bit for bit.
    let fixed = ["objective.learn_lambda=false"];
    let (a, sa) = run("in-step", &[fixed[0], "structure.prefetch=false"], None);
    let (b, sb) = run("prefetch", &[fixed[0], "structure.prefetch=true"], None);
    support::assert_runs_agree(&a, &b, "prefetching a run whose lambda does not move");
    support::assert_runs_agree(&sa.epochs[1].val_gw, &sb.epochs[1].val_gw, "validation GW");
    // With lambda learned, C* uses lambda one step old; a resume mid-epoch recomputes the
    // C* of its first batch at the saved lambda and ends where the uninterrupted run ends.
    let learned = ["structure.prefetch=true"];
    let (full, sfull) = run("full", &learned, None);
    run("part", &learned, Some(7));
    let (resumed, send) = run("part", &learned, Some(0));
    support::assert_runs_agree(&full, &resumed, "resuming a prefetching run");
    support::assert_runs_agree(&sfull.lambda, &send.lambda, "lambda after the resume");
    let (plain, _) = run("plain", &["structure.prefetch=false"], None);
    let moved = support::max_diff(&full, &plain);
    assert!(
        moved > 100.0 * support::RUN_TOL,
        "lambda one step old should change a run whose lambda moves, by far more than the \
         tolerance of run comparisons: {moved:e}"
    );
}

#[test]
fn resumed_run_ends_with_the_same_weights() {
    let _one = support::one_at_a_time();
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
    support::assert_runs_agree(
        &support::test_embeddings(&full),
        &support::test_embeddings(&resumed),
        "weights after the resume",
    );
    support::assert_runs_agree(&end.lambda, &summary.lambda, "lambda after the resume");
    for (a, b) in end.epochs.iter().zip(&summary.epochs) {
        support::assert_runs_agree(
            &[a.train_loss, a.val_contrastive],
            &[b.train_loss, b.val_contrastive],
            "epoch losses after the resume",
        );
        support::assert_runs_agree(&a.val_gw, &b.val_gw, "validation GW after the resume");
    }
    // A different config refuses to resume (the folder's lock released first).
    drop(resumed);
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
    let _one = support::one_at_a_time();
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
        "couplings_wait",
        "transfer",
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
    let _one = support::one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let sets = [
        "data.builtin.samples=1200",
        "optim.batch_size=64",
        "optim.epochs=6",
        // The default lr. At 3e-3 (this test's earlier value, when the GW term was negligible
        // at absolute alpha 1) Pairwise+GW at the new defaults overshoots here: probe MSE 0.155
        // against 0.139 for the random encoders (measured); at 1e-3 it is 0.112 (pairwise 0.128).
        "optim.lr=0.001",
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
