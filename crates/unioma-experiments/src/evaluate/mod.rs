//! Evaluation of one run with frozen encoders (the protocol: `docs/evaluation.md`): the
//! report's types and the protocol here, the probes in [`probes`], the few-label subsamples
//! in [`few_label`].

mod few_label;
mod probes;

use std::collections::BTreeMap;
use std::path::Path;

use ndarray::Array2;
use serde::{Deserialize, Serialize};
use unioma_eval::probe::concat;
use unioma_eval::retrieval::mean_average_precision;
use unioma_train::trainer::Trainer;

pub use few_label::{few_label_rows, few_label_seed, FEW_LABEL_FRACTIONS, FEW_LABEL_MIN_ROWS};
use probes::{prepare, probe_scores};

use crate::{ExperimentError, Result};

/// Structure of one modality's embeddings against its inputs, averaged over a split's batches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StructureMetrics {
    /// Modality.
    pub modality: String,
    /// Exact square-loss `GW(K_x, K_z)`.
    pub gw: f64,
    /// Linear CKA of `K_x` and `K_z`.
    pub cka: f64,
    /// Shared fraction of the 10 nearest neighbours.
    pub knn_overlap: f64,
    /// `GW(C*, K_z)`: the quantity the GW term minimises, against the lambda-weighted
    /// barycenter `C*` of the batch's input kernels (the run's lambda and structure settings;
    /// on `val` it is the trainer's logged `val_gw`). `None` in reports written without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gw_barycenter: Option<f64>,
}

/// Per modality, the mean over the split's batches of `GW(K_x, K_z)`, CKA and the 10-NN
/// overlap between the input kernel and the embedding kernel of the frozen encoders, and of
/// `GW(C*, K_z)` (the trainer's own [`Trainer::split_losses`], so that evaluation measures
/// the term exactly as training does).
pub fn structure_metrics(t: &Trainer, split: &str) -> Result<Vec<StructureMetrics>> {
    let barycenter = t.split_losses(split)?.gw;
    let batches = t.split_kernels(split)?;
    let mut acc = vec![[0.0f64; 3]; t.data.specs.len()];
    for b in &batches {
        for (k, (kx, kz)) in b.input.iter().zip(&b.embedding).enumerate() {
            let n = kz.nrows();
            acc[k][0] += unioma_kernels::gw_structure(kx.view(), kz.view())?;
            acc[k][1] += unioma_kernels::cka(kx.view(), kz.view())?;
            acc[k][2] += unioma_kernels::knn_overlap(
                kx.view(),
                kz.view(),
                unioma_kernels::metrics::DEFAULT_KNN.min(n - 1),
            )?;
        }
    }
    let b = batches.len().max(1) as f64;
    Ok(t.data
        .specs
        .iter()
        .zip(acc)
        .zip(barycenter)
        .map(|((s, a), g)| StructureMetrics {
            modality: s.name.clone(),
            gw: a[0] / b,
            cka: a[1] / b,
            knn_overlap: a[2] / b,
            gw_barycenter: Some(g),
        })
        .collect())
}

/// Pairs drawn per split for trajectory-pair discrimination.
pub const PAIRS: usize = 2000;

/// Scores of one regression target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegressionScore {
    /// Test MSE, targets standardised with train statistics.
    pub mse: f64,
    /// Penalty chosen on validation.
    pub penalty: f64,
}

/// Retrieval in one direction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RetrievalScore {
    /// Query modality.
    pub from: String,
    /// Gallery modality.
    pub to: String,
    /// Mean average precision, relevance = same group.
    pub map: f64,
}

/// Everything measured on a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Run folder.
    pub run: String,
    /// Method (objective name).
    pub method: String,
    /// Seed.
    pub seed: u64,
    /// Modalities in run order.
    pub modalities: Vec<String>,
    /// Split scored.
    pub split: String,
    /// Ridge probe per regression target.
    pub regression: BTreeMap<String, RegressionScore>,
    /// Logistic probe top-1 accuracy (%) per class target.
    pub classification: BTreeMap<String, f64>,
    /// Pair discrimination accuracy (%) per group target.
    pub pair_discrimination: BTreeMap<String, f64>,
    /// Retrieval mAP per direction (relevance: the first group target).
    pub retrieval: Vec<RetrievalScore>,
    /// Structure metrics per modality on the split's batches.
    pub structure: Vec<StructureMetrics>,
    /// Learned lambda (the sensor importance score), in modality order.
    pub lambda: Vec<f64>,
    /// Mean wall time of a training epoch (seconds).
    pub seconds_per_epoch: f64,
    /// The sweep point of the cell (config key -> value as written in the folder name);
    /// empty outside a sweep.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub sweep: BTreeMap<String, String>,
    /// The same scores on the `val` split, for selection (experiment cells write them);
    /// selection reads only this block ([`crate::sweep::select`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationScores>,
    /// The same probes on each modality's embedding alone (modality -> scores): what each
    /// frozen encoder carries by itself, beside the concatenation above.
    #[serde(default)]
    pub per_modality: BTreeMap<String, ProbeScores>,
    /// The concatenation's probes fitted on a seeded fraction of the train labels
    /// ([`FEW_LABEL_FRACTIONS`]; `"1%"`, `"10%"` -> scores), penalty chosen on the whole val
    /// split, scored on the evaluated split.
    #[serde(default)]
    pub few_label: BTreeMap<String, ProbeScores>,
    /// Group targets whose pair discrimination is undefined on this data (target -> why; e.g.
    /// no group has two samples): they have no pair score in any block, rather than a
    /// constant one.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub undefined_pairs: BTreeMap<String, String>,
    /// The fingerprint of the dataset folder the run was trained on (`None` for the built-in
    /// data): a grid rerun after the data changed refuses its finished cells.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset: Option<String>,
}

/// The probe scores of one representation (see [`EvalReport`] for each field's meaning).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ProbeScores {
    /// Ridge probe per regression target.
    #[serde(default)]
    pub regression: BTreeMap<String, RegressionScore>,
    /// Logistic probe top-1 accuracy (%) per class target.
    #[serde(default)]
    pub classification: BTreeMap<String, f64>,
    /// Pair discrimination accuracy (%) per group target.
    #[serde(default)]
    pub pair_discrimination: BTreeMap<String, f64>,
}

/// A run's scores on the `val` split: what a sweep selects on (never the test split).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ValidationScores {
    /// Validation contrastive loss of the epoch whose weights the run ends with (the best one
    /// under early stopping, else the last; comparable across `alpha`: the GW term is not in
    /// it).
    pub loss: f64,
    /// Validation `GW(C*, K_z^m)` per modality of that epoch (the training's own measure of
    /// the term).
    pub gw_barycenter: Vec<f64>,
    /// Ridge probe per regression target, scored on val (penalty chosen on val too).
    pub regression: BTreeMap<String, RegressionScore>,
    /// Logistic probe top-1 accuracy (%) per class target, on val.
    pub classification: BTreeMap<String, f64>,
    /// Pair discrimination accuracy (%) per group target, on val.
    pub pair_discrimination: BTreeMap<String, f64>,
    /// Retrieval mAP per direction on val.
    pub retrieval: Vec<RetrievalScore>,
    /// Structure metrics per modality on val batches.
    pub structure: Vec<StructureMetrics>,
    /// As [`EvalReport::undefined_pairs`], on val.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub undefined_pairs: BTreeMap<String, String>,
}

/// The run's [`ValidationScores`]: the evaluation protocol with `val` as the scored split
/// (without the per-modality and few-label probes, which selection does not read), and the
/// validation losses of the last epoch.
pub fn validation_scores(t: &Trainer) -> Result<ValidationScores> {
    let r = evaluate_with(t, "val", false)?;
    // With early stopping the run ends with the best epoch's weights: take that epoch's
    // losses, else the last epoch's.
    let best = t
        .state
        .best
        .and_then(|(e, _)| t.state.epochs.iter().find(|r| r.epoch == e));
    let last = best.or(t.state.epochs.last()).ok_or_else(|| {
        ExperimentError::spec(
            t.out.display().to_string(),
            "the run has no finished epoch, so no validation loss",
        )
    })?;
    Ok(ValidationScores {
        loss: last.val_contrastive,
        gw_barycenter: last.val_gw.clone(),
        regression: r.regression,
        classification: r.classification,
        pair_discrimination: r.pair_discrimination,
        retrieval: r.retrieval,
        structure: r.structure,
        undefined_pairs: r.undefined_pairs,
    })
}

/// A cell's report file in its run folder.
pub const REPORT_FILE: &str = "eval.json";

/// Writes `report` as `dir/eval.json` with its digest (`eval.json.crc32`, written first), so
/// an edited or damaged report is caught when it is read back ([`read_report`]).
pub fn write_report(dir: &Path, report: &EvalReport) -> Result<()> {
    let json = serde_json::to_string_pretty(report).expect("report serialises");
    unioma_io::digest::write_with_digest(&dir.join(REPORT_FILE), json.as_bytes())?;
    Ok(())
}

/// Reads `dir/eval.json`: `None` when there is none; an error when it does not parse, does
/// not match its digest or has none.
pub fn read_report(dir: &Path) -> Result<Option<EvalReport>> {
    let path = dir.join(REPORT_FILE);
    if !path.exists() {
        return Ok(None);
    }
    // Every report this crate writes has its digest: one without it was written or edited by
    // hand (deleting the digest would otherwise switch the check off).
    let bytes = match unioma_io::digest::read_verified(&path)? {
        unioma_io::digest::Verified::Checked(bytes) => bytes,
        unioma_io::digest::Verified::NoDigest(_) => {
            return Err(ExperimentError::io(
                &path,
                "reading",
                format!(
                    "its digest {} is missing: not a report as unioma writes it (edited, or its digest removed); run the cell again",
                    unioma_io::digest::digest_path(&path).display()
                ),
            ))
        }
    };
    serde_json::from_slice(&bytes)
        .map(Some)
        .map_err(|e| ExperimentError::io(&path, "parsing", e))
}

/// Evaluates the run in `dir` on `split` (probes fitted on train, penalties chosen on val).
pub fn evaluate(dir: &Path, split: &str) -> Result<EvalReport> {
    let trainer = Trainer::open(dir)?;
    evaluate_trainer(&trainer, split)
}

/// [`evaluate`] on an opened run.
pub fn evaluate_trainer(t: &Trainer, split: &str) -> Result<EvalReport> {
    evaluate_with(t, split, true)
}

/// [`evaluate_trainer`] without the per-modality and few-label probes (their fields stay
/// empty): the short before/after summary of `unioma train`, about half the cost. Experiments
/// and `unioma eval` use the whole protocol.
pub fn evaluate_trainer_short(t: &Trainer, split: &str) -> Result<EvalReport> {
    evaluate_with(t, split, false)
}

/// The protocol on `split`; `extras` adds the per-modality and few-label probes (the
/// validation block of a cell goes without them: selection does not read them).
fn evaluate_with(t: &Trainer, split: &str, extras: bool) -> Result<EvalReport> {
    for s in ["train", "val", split] {
        if !t.data.splits.contains_key(s) {
            return Err(ExperimentError::spec(
                "--split",
                format!("the dataset has no `{s}` split"),
            ));
        }
    }
    let emb: BTreeMap<&str, Vec<Array2<f64>>> = ["train", "val", split]
        .into_iter()
        .map(|s| t.embed_split(s).map(|e| (s, e)))
        .collect::<std::result::Result<_, _>>()?;
    let rep = |s: &str| concat(&emb[s]);
    let (xa, xb, xc) = (rep("train"), rep("val"), rep(split));
    let targets = prepare(t, split)?;
    let joint = probe_scores(&targets, [&xa, &xb, &xc], None)?;
    let mut per_modality = BTreeMap::new();
    let mut few_label = BTreeMap::new();
    if extras {
        for (m, spec) in t.data.specs.iter().enumerate() {
            let x = [&emb["train"][m], &emb["val"][m], &emb[split][m]];
            per_modality.insert(spec.name.clone(), probe_scores(&targets, x, None)?);
        }
        for (key, f) in FEW_LABEL_FRACTIONS {
            let few = Some((f, few_label_seed(t.cfg.seed, f)));
            few_label.insert(
                key.to_string(),
                probe_scores(&targets, [&xa, &xb, &xc], few)?,
            );
        }
    }
    // Retrieval: relevance by the first group target.
    let mut retrieval = Vec::new();
    if let Some(gc) = targets.retrieval_groups() {
        let e = &emb[split];
        for (a, ma) in t.data.specs.iter().enumerate() {
            for (b, mb) in t.data.specs.iter().enumerate() {
                if a != b {
                    let map =
                        mean_average_precision(e[a].view(), gc.view(), e[b].view(), gc.view())?;
                    retrieval.push(RetrievalScore {
                        from: ma.name.clone(),
                        to: mb.name.clone(),
                        map,
                    });
                }
            }
        }
    }
    let epochs = &t.state.epochs;
    Ok(EvalReport {
        run: t.out.display().to_string(),
        method: t.cfg.objective.name.clone(),
        seed: t.cfg.seed,
        modalities: t.data.specs.iter().map(|s| s.name.clone()).collect(),
        split: split.to_string(),
        regression: joint.regression,
        classification: joint.classification,
        pair_discrimination: joint.pair_discrimination,
        retrieval,
        structure: structure_metrics(t, split)?,
        lambda: t.model.lambda_values(t.cfg.objective.learn_lambda),
        seconds_per_epoch: epochs.iter().map(|e| e.seconds).sum::<f64>()
            / epochs.len().max(1) as f64,
        sweep: BTreeMap::new(),
        validation: None,
        per_modality,
        few_label,
        undefined_pairs: targets.undefined_pairs,
        dataset: t.data.fingerprint.clone(),
    })
}

/// The probe scores as short phrases ("contact_next accuracy 81.2 %", ...).
fn probe_phrases(
    regression: &BTreeMap<String, RegressionScore>,
    classification: &BTreeMap<String, f64>,
    pair_discrimination: &BTreeMap<String, f64>,
) -> Vec<String> {
    let mut parts = Vec::new();
    for (k, v) in regression {
        parts.push(format!("{k} MSE {:.4}", v.mse));
    }
    for (k, v) in classification {
        parts.push(format!("{k} accuracy {v:.1} %"));
    }
    for (k, v) in pair_discrimination {
        parts.push(format!("{k} pairs {v:.1} %"));
    }
    parts
}

impl ProbeScores {
    fn phrases(&self) -> Vec<String> {
        probe_phrases(
            &self.regression,
            &self.classification,
            &self.pair_discrimination,
        )
    }
}

/// A one-paragraph human summary of a report.
pub fn summary_text(r: &EvalReport) -> String {
    let mut out = format!("{} (seed {}) on {}: ", r.method, r.seed, r.split);
    let mut parts = probe_phrases(&r.regression, &r.classification, &r.pair_discrimination);
    if !r.retrieval.is_empty() {
        let m = r.retrieval.iter().map(|x| x.map).sum::<f64>() / r.retrieval.len() as f64;
        parts.push(format!("mean retrieval mAP {m:.3}"));
    }
    out += &parts.join(", ");
    for (k, why) in &r.undefined_pairs {
        out += &format!("\n{k} pairs: undefined ({why})");
    }
    for (k, p) in &r.few_label {
        out += &format!("\n{k} of train labels: {}", p.phrases().join(", "));
    }
    for m in &r.modalities {
        if let Some(p) = r.per_modality.get(m) {
            out += &format!("\n{m} alone: {}", p.phrases().join(", "));
        }
    }
    let lam: Vec<String> = r
        .modalities
        .iter()
        .zip(&r.lambda)
        .map(|(m, l)| format!("{m} {l:.3}"))
        .collect();
    out += &format!("\nlambda: {}", lam.join(", "));
    for s in &r.structure {
        out += &format!(
            "\n  {:<10} GW(Kx, Kz) {:.4}  CKA {:.3}  10-NN overlap {:.3}",
            s.modality, s.gw, s.cka, s.knn_overlap
        );
        if let Some(g) = s.gw_barycenter {
            out += &format!("  GW(C*, Kz) {g:.4}");
        }
    }
    out
}
