//! What evaluation measures beside the concatenation's probes: the GW term's own quantity
//! `GW(C*, K_z)` per modality, each modality's probes alone and the few-label probes, on one
//! small trained run.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ndarray::{Array1, Array2, Ix2};
use unioma_data::TargetData;
use unioma_eval::logistic::{balanced_pairs, logistic_probe, pair_features};
use unioma_eval::probe::{concat, ridge_probe};
use unioma_experiments::evaluate::{
    evaluate_trainer, structure_metrics, validation_scores, FEW_LABEL_FRACTIONS, PAIRS,
};
use unioma_train::trainer::Trainer;
use unioma_train::TrainConfig;

/// One trainer at a time: the GW values are compared with what training logged, and burn's
/// CPU kernels share rayon's global pool, whose parallel sums are not promised to split the
/// same way while another trainer runs beside them.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A small `pairwise+gw` run on the built-in push data (three modalities; a regression, a
/// class and a group target), trained once for every test of this file.
fn run() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let sets: Vec<String> = [
            "data.builtin.samples=400",
            "optim.batch_size=32",
            "optim.epochs=2",
            "structure.series_kernel=rbf",
            "objective.name=pairwise+gw",
            "log.progress=false",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let cfg = TrainConfig::from_toml_with_overrides("", "test", &sets).unwrap();
        let dir = tempfile::tempdir().unwrap().keep().join("run");
        Trainer::new(cfg, &dir, false).unwrap().run(None).unwrap();
        dir
    })
}

fn open() -> (std::sync::MutexGuard<'static, ()>, Trainer) {
    let one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = run();
    (one, Trainer::open(dir).unwrap())
}

fn labels(t: &Trainer, split: &str, name: &str) -> Array1<i64> {
    match &t.data.splits[split].targets[name] {
        TargetData::Labels(l) => l.clone(),
        TargetData::Values(_) => panic!("{name} has values"),
    }
}

fn values(t: &Trainer, split: &str, name: &str) -> Array2<f64> {
    match &t.data.splits[split].targets[name] {
        TargetData::Values(v) => {
            let n = v.shape()[0];
            v.to_shape((n, v.len() / n))
                .unwrap()
                .into_dimensionality::<Ix2>()
                .unwrap()
                .mapv(f64::from)
        }
        TargetData::Labels(_) => panic!("{name} has labels"),
    }
}

/// The three probes of the push targets on a representation, computed here from the probe
/// functions directly: what the report must hold for the concatenation and for each modality.
fn direct_probes(t: &Trainer, x: [&Array2<f64>; 3]) -> (f64, f64, f64) {
    let splits = ["train", "val", "test"];
    let y: Vec<Array2<f64>> = splits.iter().map(|s| values(t, s, "object_next")).collect();
    let mse = ridge_probe(
        (x[0].view(), y[0].view()),
        (x[1].view(), y[1].view()),
        (x[2].view(), y[2].view()),
    )
    .unwrap()
    .test_mse;
    let c: Vec<Array1<i64>> = splits
        .iter()
        .map(|s| labels(t, s, "contact_next"))
        .collect();
    let mut classes: Vec<i64> = c.iter().flatten().copied().collect();
    classes.sort_unstable();
    classes.dedup();
    let idx: Vec<Vec<usize>> = c
        .iter()
        .map(|v| {
            v.iter()
                .map(|l| classes.binary_search(l).unwrap())
                .collect()
        })
        .collect();
    let acc = logistic_probe(
        (x[0].view(), &idx[0]),
        (x[1].view(), &idx[1]),
        (x[2].view(), &idx[2]),
        classes.len(),
    )
    .unwrap()
    .test_accuracy;
    let p: Vec<(Array2<f64>, Vec<usize>)> = splits
        .iter()
        .zip(x)
        .zip(1u64..)
        .map(|((s, x), seed)| {
            let g = labels(t, s, "trajectory");
            pair_features(x.view(), &balanced_pairs(g.view(), PAIRS, seed))
        })
        .collect();
    let pairs = logistic_probe(
        (p[0].0.view(), &p[0].1),
        (p[1].0.view(), &p[1].1),
        (p[2].0.view(), &p[2].1),
        2,
    )
    .unwrap()
    .test_accuracy;
    (mse, 100.0 * acc, 100.0 * pairs)
}

#[test]
fn per_modality_probes_cover_every_modality_and_the_concatenation_is_unchanged() {
    let (_one, t) = open();
    let r = evaluate_trainer(&t, "test").unwrap();
    let emb: Vec<Vec<Array2<f64>>> = ["train", "val", "test"]
        .iter()
        .map(|s| t.embed_split(s).unwrap())
        .collect();
    // The concatenation: the probes computed from the probe functions directly.
    let joint: Vec<Array2<f64>> = emb.iter().map(|e| concat(e)).collect();
    let (mse, acc, pairs) = direct_probes(&t, [&joint[0], &joint[1], &joint[2]]);
    assert_eq!(r.regression["object_next"].mse, mse);
    assert_eq!(r.classification["contact_next"], acc);
    assert_eq!(r.pair_discrimination["trajectory"], pairs);
    // One entry per modality, each from that modality's embedding alone.
    assert_eq!(
        r.per_modality.keys().collect::<Vec<_>>(),
        ["force", "image", "proprio"]
    );
    assert_eq!(r.modalities.len(), 3);
    for (m, name) in r.modalities.iter().enumerate() {
        let p = &r.per_modality[name];
        let (mse, acc, pairs) = direct_probes(&t, [&emb[0][m], &emb[1][m], &emb[2][m]]);
        assert_eq!(p.regression["object_next"].mse, mse, "{name}");
        assert_eq!(p.classification["contact_next"], acc, "{name}");
        assert_eq!(p.pair_discrimination["trajectory"], pairs, "{name}");
        assert_eq!(p.regression.len(), r.regression.len());
        assert_eq!(p.classification.len(), r.classification.len());
        assert_eq!(p.pair_discrimination.len(), r.pair_discrimination.len());
    }
    // The modalities' probes are not all the concatenation's.
    assert!(r
        .per_modality
        .values()
        .any(|p| p.regression["object_next"].mse != r.regression["object_next"].mse));
    // Few labels: both fractions, every target, valid scores.
    assert_eq!(
        r.few_label.keys().map(String::as_str).collect::<Vec<_>>(),
        FEW_LABEL_FRACTIONS.map(|f| f.0)
    );
    for p in r.few_label.values() {
        assert!(p.regression["object_next"].mse.is_finite());
        assert!((0.0..=100.0).contains(&p.classification["contact_next"]));
        assert!((0.0..=100.0).contains(&p.pair_discrimination["trajectory"]));
    }
    // Reports without the optional blocks still parse.
    let mut v = serde_json::to_value(&r).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("per_modality");
    o.remove("few_label");
    for s in o["structure"].as_array_mut().unwrap() {
        s.as_object_mut().unwrap().remove("gw_barycenter");
    }
    let old: unioma_experiments::evaluate::EvalReport = serde_json::from_value(v).unwrap();
    assert!(old.per_modality.is_empty() && old.few_label.is_empty());
    assert!(old.structure.iter().all(|s| s.gw_barycenter.is_none()));
    // The summary names the optional blocks.
    let text = unioma_experiments::evaluate::summary_text(&r);
    assert!(
        text.contains("1% of train labels") && text.contains("image alone"),
        "{text}"
    );
}

#[test]
fn gw_barycenter_is_what_training_logs_as_val_gw() {
    let (_one, t) = open();
    // No early stopping: the run ends with its last epoch's weights.
    assert!(t.state.best.is_none());
    let logged = &t.state.epochs.last().unwrap().val_gw;
    assert_eq!(logged.len(), 3);
    // The reopened run (weights and lambda from its checkpoint, stored exactly) measures on
    // val what the trainer logged there after the last epoch: the same code on the same seeded
    // batches, one trainer at a time, so the values are equal bit for bit (not only to a
    // tolerance: both are the same f32 computations).
    let val = structure_metrics(&t, "val").unwrap();
    assert_eq!(
        val.iter().map(|s| s.gw_barycenter).collect::<Vec<_>>(),
        logged.iter().copied().map(Some).collect::<Vec<_>>()
    );
    let v = validation_scores(&t).unwrap();
    assert_eq!(&v.gw_barycenter, logged);
    assert_eq!(v.structure, val);
    // On test: finite and non-negative, and not the input-kernel GW.
    let test = structure_metrics(&t, "test").unwrap();
    for s in &test {
        let b = s.gw_barycenter.unwrap();
        assert!(b.is_finite() && b >= 0.0, "{}: {b}", s.modality);
        assert_ne!(b, s.gw);
    }
    assert_eq!(
        test.iter().map(|s| s.gw_barycenter).collect::<Vec<_>>(),
        t.split_losses("test")
            .unwrap()
            .gw
            .into_iter()
            .map(Some)
            .collect::<Vec<_>>()
    );
}
