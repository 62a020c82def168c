//! The training loop (Algorithm 1): per batch, stage 1 (input kernels and their barycenter,
//! on a helper thread while the encoders run) and stage 2 (embedding kernels, couplings, the
//! loss, AdamW); per epoch, validation and a checkpoint; JSONL logs of every part and phase.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::module::Module;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use indicatif::{ProgressBar, ProgressStyle};
use ndarray::{Array2, ArrayD};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use unioma_data::{Dataset, ModalitySpec, Split};
use unioma_kernels::{Tck, TckOptions};

use crate::config::{ObjectiveKind, TrainConfig};
use crate::error::{Result, TrainError};
use crate::model::{
    common_rows, finish_loss, forward, BatchTensors, InputScaler, LossContext, Model,
};
use crate::structure::{consensus, FeatureMap, FeatureOptions, InputFeatures, StructureOptions};

/// The default compute device of this build (the first enabled backend feature).
pub fn default_device() -> Device {
    #[cfg(feature = "flex")]
    {
        Device::flex()
    }
    #[cfg(all(not(feature = "flex"), feature = "tch"))]
    {
        Device::default()
    }
    #[cfg(all(not(feature = "flex"), not(feature = "tch"), feature = "wgpu"))]
    {
        Device::wgpu(Default::default())
    }
}

/// The dataset of a run: its manifest modalities and the three splits.
pub struct RunData {
    /// Name of the dataset.
    pub name: String,
    /// Specs of the modalities used, in run order.
    pub specs: Vec<ModalitySpec>,
    /// All target specs.
    pub targets: Vec<unioma_data::TargetSpec>,
    /// Splits by name.
    pub splits: BTreeMap<String, Split>,
}

/// Loads (or generates) the data of `cfg.data` and selects its modalities.
pub fn load_data(cfg: &TrainConfig) -> Result<RunData> {
    let (mut manifest, mut splits) = if cfg.data.source == "push-builtin" {
        let pc = unioma_data::push::PushConfig {
            samples: cfg.data.samples,
            seed: cfg.seed,
            ..Default::default()
        };
        unioma_data::push::generate(&pc)?
    } else {
        if cfg.data.widen > 0 {
            return Err(TrainError::invalid(
                "data.widen",
                "only the built-in data (`push-builtin`) can be widened",
            ));
        }
        if !Path::new(&cfg.data.source).is_dir() {
            return Err(TrainError::invalid(
                "data.source",
                format!(
                    "`{}` is neither `push-builtin` nor a dataset folder; make one with `unioma data generate` or `unioma data import`",
                    cfg.data.source
                ),
            ));
        }
        let ds = Dataset::open(Path::new(&cfg.data.source))?;
        let mut splits = BTreeMap::new();
        for name in ds.manifest.splits.keys() {
            splits.insert(name.clone(), ds.load(name)?);
        }
        (ds.manifest.clone(), splits)
    };
    if cfg.data.widen > 0 {
        widen(&mut manifest, &mut splits, cfg.data.widen, cfg.seed)?;
    }
    let names: Vec<String> = if cfg.data.modalities.is_empty() {
        manifest.modalities.iter().map(|m| m.name.clone()).collect()
    } else {
        cfg.data.modalities.clone()
    };
    let known = manifest
        .modalities
        .iter()
        .map(|m| m.name.as_str())
        .collect::<Vec<_>>()
        .join(", ");
    let mut specs = Vec::new();
    for n in &names {
        let spec = manifest.modality(n).ok_or_else(|| {
            TrainError::invalid(
                "data.modalities",
                format!(
                    "dataset `{}` has no modality `{n}`; it has: {known}",
                    manifest.name
                ),
            )
        })?;
        if spec.missing {
            return Err(TrainError::invalid(
                "data.modalities",
                format!("modality `{n}` has missing values; the encoders need complete inputs"),
            ));
        }
        specs.push(spec.clone());
    }
    if specs.len() < 2 {
        return Err(TrainError::invalid(
            "data.modalities",
            "contrastive training needs at least 2 modalities",
        ));
    }
    for s in ["train", "val"] {
        if !splits.contains_key(s) {
            return Err(TrainError::invalid(
                "data.source",
                format!("the dataset has no `{s}` split"),
            ));
        }
    }
    Ok(RunData {
        name: manifest.name.clone(),
        specs,
        targets: manifest.targets.clone(),
        splits,
    })
}

/// Adds noisy copies of the native modalities, cycling through them, until there are `m`
/// (`image_2`, `force_2`, `proprio_2`, `image_3`, ...; noise 5 % of each tensor's largest
/// magnitude), so that every extra modality costs what a real one of its kind costs.
fn widen(
    manifest: &mut unioma_data::Manifest,
    splits: &mut BTreeMap<String, Split>,
    m: usize,
    seed: u64,
) -> Result<()> {
    use rand::Rng;
    let base = manifest.modalities.clone();
    if m < base.len() {
        return Err(TrainError::invalid(
            "data.widen",
            format!("must be 0 or at least {} (the native modalities); use data.modalities to drop some", base.len()),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xB3AC);
    for k in base.len()..m {
        let src = &base[k % base.len()];
        let mut spec = src.clone();
        spec.name = format!("{}_{}", src.name, k / base.len() + 1);
        for split in splits.values_mut() {
            let x: &ArrayD<f32> = &split.modalities[&src.name];
            let scale = x.iter().map(|v| v.abs()).fold(0.0f32, f32::max).max(1e-6) * 0.05;
            let noisy = x.mapv(|v| v + scale * (rng.random::<f32>() - 0.5));
            split.modalities.insert(spec.name.clone(), noisy);
        }
        manifest.modalities.push(spec);
    }
    Ok(())
}

/// What the trainer checks before the first step, given the data.
fn check_against_data(cfg: &TrainConfig, data: &RunData, kind: ObjectiveKind) -> Result<usize> {
    let m = data.specs.len();
    let names: Vec<&str> = data.specs.iter().map(|s| s.name.as_str()).collect();
    if kind == ObjectiveKind::Triangle && m != 3 {
        return Err(TrainError::invalid(
            "objective.name",
            format!(
                "TRIANGLE takes exactly 3 modalities, this run has {m} ({}); set data.modalities to three of them or choose gram (any M)",
                names.join(", ")
            ),
        ));
    }
    if !cfg.data.downsample.is_empty() && !names.contains(&cfg.data.downsample.as_str()) {
        return Err(TrainError::invalid(
            "data.downsample",
            format!(
                "`{}` is not one of the run's modalities ({})",
                cfg.data.downsample,
                names.join(", ")
            ),
        ));
    }
    if kind == ObjectiveKind::Comm && !cfg.data.downsample.is_empty() {
        return Err(TrainError::invalid(
            "data.downsample",
            "CoMM fuses all modalities of a sample; it cannot take a downsampled modality",
        ));
    }
    let anchor = if cfg.objective.anchor.is_empty() {
        0
    } else {
        names
            .iter()
            .position(|n| *n == cfg.objective.anchor)
            .ok_or_else(|| {
                TrainError::invalid(
                    "objective.anchor",
                    format!(
                        "`{}` is not one of the run's modalities ({})",
                        cfg.objective.anchor,
                        names.join(", ")
                    ),
                )
            })?
    };
    if kind == ObjectiveKind::Symile && cfg.objective.symile_negatives == "n_squared" {
        let n = cfg.optim.batch_size as f64;
        if n.powi(m as i32) > (1u64 << 22) as f64 {
            return Err(TrainError::invalid(
                "objective.symile_negatives",
                format!("n_squared needs N^M = {n}^{m} logits per anchor, above 2^22; use `n` or a smaller batch"),
            ));
        }
    }
    let train_n = data.splits["train"].n;
    if train_n < 4 {
        return Err(TrainError::invalid(
            "data.source",
            format!(
                "the train split has only {train_n} samples; contrastive batches need at least 4"
            ),
        ));
    }
    Ok(anchor)
}

/// Per-split input features of every modality, fitted on train. TCK models are saved in the
/// run folder and reused only when resuming (a fresh run may have another seed or data).
fn input_features(
    cfg: &TrainConfig,
    data: &RunData,
    out: &Path,
    resume: bool,
) -> Result<BTreeMap<String, Vec<InputFeatures>>> {
    let opts = FeatureOptions {
        image_pool: cfg.structure.image_pool,
        series_tck: cfg.structure.series_kernel == "tck",
        tck: TckOptions {
            randomisations: cfg.structure.tck_randomisations,
            components: (cfg.structure.tck_components > 0).then_some(cfg.structure.tck_components),
            seed: cfg.seed,
            ..TckOptions::default()
        },
    };
    let mut result: BTreeMap<String, Vec<InputFeatures>> = BTreeMap::new();
    for spec in &data.specs {
        let train = &data.splits["train"].modalities[&spec.name];
        let cache = out.join(format!("tck-{}.json", spec.name));
        let (map, train_features) = if opts.series_tck
            && spec.kind == unioma_data::ModalityKind::Series
            && resume
            && cache.exists()
        {
            let text = std::fs::read_to_string(&cache)
                .map_err(|e| TrainError::io(&cache, "reading", e))?;
            let map = FeatureMap::from_tck(Tck::from_json(&text)?);
            let f = map.apply(spec, train)?;
            (map, f)
        } else {
            let (map, f) = FeatureMap::fit(spec, train, &opts)?;
            if let Some(tck) = map.tck() {
                unioma_data::store::write_atomic(&cache, tck.to_json().as_bytes())?;
            }
            (map, f)
        };
        for (name, split) in &data.splits {
            let mut f = if name == "train" {
                train_features.clone()
            } else {
                map.apply(spec, &split.modalities[&spec.name])?
            };
            f.precompute();
            result.entry(name.clone()).or_default().push(f);
        }
    }
    Ok(result)
}

/// Saved training state besides weights and optimiser moments.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimiser steps taken.
    pub step: u64,
    /// Epoch in progress (0-based).
    pub epoch: usize,
    /// Batches of that epoch already done.
    pub batch_in_epoch: usize,
    /// Seed of the run (batch order of epoch e uses `seed + e`; step s draws its Symile
    /// permutations and augmentations from a stream seeded by `(seed, s)`).
    pub seed: u64,
    /// Sum of the losses of the epoch's steps so far (an epoch's mean survives a resume).
    pub epoch_loss_sum: f64,
    /// Samples of the epoch's steps so far.
    pub epoch_samples: usize,
    /// Per-epoch records so far.
    pub epochs: Vec<EpochRecord>,
}

/// One epoch's summary.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpochRecord {
    /// Epoch (1-based).
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Mean validation contrastive loss.
    pub val_contrastive: f64,
    /// Mean validation `GW(C*, K_z^m)` per modality.
    pub val_gw: Vec<f64>,
    /// lambda at the end of the epoch (the sensor importance score).
    pub lambda: Vec<f64>,
    /// Wall time of the epoch's training steps.
    pub seconds: f64,
    /// Training samples per second.
    pub samples_per_second: f64,
}

/// Split rows of each modality's batch rows.
fn split_rows(specs: &[ModalitySpec], batch: &unioma_data::Batch) -> Vec<Vec<usize>> {
    specs
        .iter()
        .map(|s| {
            batch.rows[&s.name]
                .iter()
                .map(|&p| batch.indices[p])
                .collect()
        })
        .collect()
}

/// Stage 1 of a batch: input kernels and their barycenter at `lambda`; returns `C*` and the
/// seconds spent on kernels and on the barycenter.
fn stage1(
    features: &[InputFeatures],
    specs: &[ModalitySpec],
    structure: &StructureOptions,
    batch: &unioma_data::Batch,
    lambda: &[f64],
) -> Result<(Array2<f64>, f64, f64)> {
    let t0 = Instant::now();
    let rows = split_rows(specs, batch);
    let feats: Vec<&InputFeatures> = features.iter().collect();
    let kernels = crate::structure::par_kernels(&feats, &rows)?;
    let t1 = Instant::now();
    let c = consensus(&kernels, lambda, batch.indices.len(), structure)?;
    Ok((c, (t1 - t0).as_secs_f64(), t1.elapsed().as_secs_f64()))
}

const MAGIC: &[u8; 8] = b"UNIOMAC1";

/// Writes a checkpoint (state JSON, weights, optimiser) as one file, atomically.
fn save_checkpoint(
    path: &Path,
    state: &TrainState,
    model: &Model,
    optim: &ModuleOptimizer,
) -> Result<()> {
    let state_json = serde_json::to_vec(state).expect("state serialises");
    let weights = model
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| TrainError::io(path, "serialising weights for", e))?;
    let optim_bytes = optim
        .into_bytes()
        .map_err(|e| TrainError::io(path, "serialising optimiser for", e))?;
    let mut buf = Vec::with_capacity(state_json.len() + weights.len() + optim_bytes.len() + 32);
    buf.extend_from_slice(MAGIC);
    for part in [&state_json[..], &weights[..], &optim_bytes[..]] {
        buf.extend_from_slice(&(part.len() as u64).to_le_bytes());
        buf.extend_from_slice(part);
    }
    unioma_data::store::write_atomic(path, &buf)?;
    Ok(())
}

/// Reads a checkpoint into a model and optimiser of the same architecture.
fn load_checkpoint(
    path: &Path,
    model: Model,
    optim: ModuleOptimizer,
) -> Result<(TrainState, Model, ModuleOptimizer)> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, "reading", e))?;
    let corrupt = |what: &str| {
        TrainError::io(
            path,
            "reading",
            format!("not a unioma checkpoint or truncated ({what})"),
        )
    };
    if bytes.len() < 8 || &bytes[..8] != MAGIC {
        return Err(corrupt("bad magic"));
    }
    let mut parts = Vec::new();
    let mut at = 8usize;
    for name in ["state", "weights", "optimiser"] {
        let len = bytes
            .get(at..at + 8)
            .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
            .ok_or_else(|| corrupt(name))?;
        at += 8;
        let part = bytes
            .get(at..at.checked_add(len).ok_or_else(|| corrupt(name))?)
            .ok_or_else(|| corrupt(name))?;
        parts.push(part.to_vec());
        at += len;
    }
    let state: TrainState =
        serde_json::from_slice(&parts[0]).map_err(|e| TrainError::io(path, "reading", e))?;
    let record = burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(
        parts[1].clone(),
    ))
    .map_err(|e| TrainError::io(path, "reading weights of", e))?;
    let model = model.load_record(record);
    let optim = optim
        .from_bytes(burn::tensor::Bytes::from_bytes_vec(parts[2].clone()))
        .map_err(|e| TrainError::io(path, "reading optimiser of", e))?;
    Ok((state, model, optim))
}

/// Time spent per phase of one step, in seconds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PhaseTimes {
    /// Batch assembly and host-to-device copies.
    pub data: f64,
    /// Input kernels (stage 1; overlaps the forward pass).
    pub kernels: f64,
    /// Barycenter (stage 1; overlaps the forward pass).
    pub barycenter: f64,
    /// Waiting for stage 1 after the forward pass.
    pub stage1_wait: f64,
    /// Encoders and loss graph.
    pub forward: f64,
    /// GW couplings of the embedding kernels.
    pub couplings: f64,
    /// Backward pass.
    pub backward: f64,
    /// Optimiser update.
    pub optimiser: f64,
    /// Whole step.
    pub total: f64,
}

impl PhaseTimes {
    /// Adds `o` phase by phase.
    pub fn add(&mut self, o: &PhaseTimes) {
        for (a, b) in self.fields_mut().into_iter().zip(o.fields()) {
            *a += b;
        }
    }

    /// Multiplies every phase by `f`.
    pub fn scale(&mut self, f: f64) {
        for a in self.fields_mut() {
            *a *= f;
        }
    }

    /// Phase names, in the order of [`PhaseTimes::fields`].
    pub const NAMES: [&'static str; 9] = [
        "data",
        "kernels",
        "barycenter",
        "stage1_wait",
        "forward",
        "couplings",
        "backward",
        "optimiser",
        "total",
    ];

    /// The phases in [`PhaseTimes::NAMES`] order.
    pub fn fields(&self) -> [f64; 9] {
        [
            self.data,
            self.kernels,
            self.barycenter,
            self.stage1_wait,
            self.forward,
            self.couplings,
            self.backward,
            self.optimiser,
            self.total,
        ]
    }

    fn fields_mut(&mut self) -> [&mut f64; 9] {
        [
            &mut self.data,
            &mut self.kernels,
            &mut self.barycenter,
            &mut self.stage1_wait,
            &mut self.forward,
            &mut self.couplings,
            &mut self.backward,
            &mut self.optimiser,
            &mut self.total,
        ]
    }
}

#[derive(Serialize)]
struct StepLog<'a> {
    kind: &'static str,
    step: u64,
    epoch: usize,
    lr: f64,
    loss: f64,
    contrastive: f64,
    ot: f64,
    gw: &'a [f64],
    lambda: &'a [f64],
    times: &'a PhaseTimes,
}

/// Outcome of [`train`].
#[derive(Debug, Clone, Serialize)]
pub struct TrainSummary {
    /// The run folder.
    pub out: PathBuf,
    /// Method name.
    pub method: String,
    /// Modalities in run order.
    pub modalities: Vec<String>,
    /// Steps taken in all.
    pub steps: u64,
    /// Per-epoch records.
    pub epochs: Vec<EpochRecord>,
    /// Final lambda.
    pub lambda: Vec<f64>,
}

fn learning_rate(cfg: &TrainConfig, step: u64, total: u64) -> f64 {
    let warm = cfg.optim.warmup_steps as u64;
    if step < warm {
        return cfg.optim.lr * (step + 1) as f64 / warm as f64;
    }
    match cfg.optim.schedule.as_str() {
        "cosine" => {
            let span = total.saturating_sub(warm).max(1) as f64;
            let t = (step - warm) as f64 / span;
            cfg.optim.lr * 0.5 * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
        }
        _ => cfg.optim.lr,
    }
}

/// A prepared run: data, features, model and optimiser, ready to step.
pub struct Trainer {
    /// Config.
    pub cfg: TrainConfig,
    /// Run folder.
    pub out: PathBuf,
    /// Data.
    pub data: RunData,
    features: BTreeMap<String, Vec<InputFeatures>>,
    /// Model.
    pub model: Model,
    optim: ModuleOptimizer,
    device: Device,
    kind: ObjectiveKind,
    gw: bool,
    anchor: usize,
    /// Training state.
    pub state: TrainState,
    structure: StructureOptions,
    scalers: Vec<InputScaler>,
}

fn optimizer(cfg: &TrainConfig) -> ModuleOptimizer {
    let mut c = AdamWConfig::new().with_weight_decay(cfg.optim.weight_decay as f32);
    if cfg.optim.clip_norm > 0.0 {
        c = c.with_grad_clipping(Some(GradientClippingConfig::Norm(
            cfg.optim.clip_norm as f32,
        )));
    }
    c.init()
}

impl Trainer {
    /// Checks the config against the data, builds features and the model; with `resume`, loads
    /// the run's checkpoint. Fails before any training on every config error.
    pub fn new(cfg: TrainConfig, out: &Path, resume: bool) -> Result<Self> {
        cfg.check()?;
        let data = load_data(&cfg)?;
        Self::from_data(cfg, data, out, resume)
    }

    /// [`Trainer::new`] on data already in memory (`cfg.data.source` is then only a label).
    pub fn from_data(cfg: TrainConfig, data: RunData, out: &Path, resume: bool) -> Result<Self> {
        cfg.check()?;
        let (kind, gw) = cfg.objective.method()?;
        let anchor = check_against_data(&cfg, &data, kind)?;
        std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, "creating", e))?;
        let checkpoint = out.join("checkpoint.bin");
        let config_path = out.join("config.toml");
        if resume {
            if !checkpoint.exists() {
                return Err(TrainError::io(
                    &checkpoint,
                    "resuming from",
                    "no checkpoint in the run folder",
                ));
            }
            let text = std::fs::read_to_string(&config_path)
                .map_err(|e| TrainError::io(&config_path, "reading", e))?;
            let saved = TrainConfig::from_toml_with_overrides(
                &text,
                &config_path.display().to_string(),
                &[],
            )?;
            if saved != cfg {
                return Err(TrainError::invalid(
                    "--resume",
                    "the config differs from the one the run was started with; resume with the same config and --set values",
                ));
            }
        } else {
            unioma_data::store::write_atomic(&config_path, cfg.to_toml().as_bytes())?;
            let log = out.join("log.jsonl");
            if log.exists() {
                std::fs::remove_file(&log).map_err(|e| TrainError::io(&log, "replacing", e))?;
            }
        }
        if cfg.optim.threads > 0 {
            // Only the first call in a process takes effect; later runs share that pool.
            let _ = rayon::ThreadPoolBuilder::new()
                .num_threads(cfg.optim.threads)
                .build_global();
        }
        let features = input_features(&cfg, &data, out, resume)?;
        let base = default_device();
        base.seed(cfg.seed);
        let device = base.autodiff();
        let model = Model::new(&data.specs, &cfg, kind, &device)?;
        let optim = optimizer(&cfg);
        let fresh = TrainState {
            step: 0,
            epoch: 0,
            batch_in_epoch: 0,
            seed: cfg.seed,
            epoch_loss_sum: 0.0,
            epoch_samples: 0,
            epochs: Vec::new(),
        };
        let (state, model, optim) = if resume {
            load_checkpoint(&checkpoint, model, optim)?
        } else {
            (fresh, model, optim)
        };
        let structure = StructureOptions {
            barycenter_iters: cfg.structure.barycenter_iters,
            gw_max_iter: cfg.structure.gw_max_iter,
            embedding_rbf: cfg.structure.embedding_kernel == "rbf",
            embedding_gamma_max: cfg.structure.embedding_gamma_max,
            pairing_start: cfg.structure.coupling_start == "pairing",
        };
        let scalers = data
            .specs
            .iter()
            .map(|s| InputScaler::fit(s, &data.splits["train"].modalities[&s.name]))
            .collect();
        Ok(Trainer {
            cfg,
            out: out.to_path_buf(),
            data,
            features,
            model,
            optim,
            device,
            kind,
            gw,
            anchor,
            state,
            structure,
            scalers,
        })
    }

    pub(crate) fn batches(&self, split: &str, epoch: usize) -> Result<Vec<unioma_data::Batch>> {
        let ds =
            (!self.cfg.data.downsample.is_empty()).then_some(self.cfg.data.downsample.as_str());
        let mut b = unioma_data::batches(
            &self.data.splits[split],
            self.cfg.optim.batch_size,
            self.cfg.seed.wrapping_add(epoch as u64),
            ds,
        )?;
        // A short last batch changes N (and the step time); drop it unless it is the only one.
        if b.len() > 1
            && b.last()
                .is_some_and(|l| l.indices.len() < self.cfg.optim.batch_size)
        {
            b.pop();
        }
        Ok(b)
    }

    fn steps_per_epoch(&self) -> Result<usize> {
        Ok(self.batches("train", 0)?.len())
    }

    fn tensors(
        &self,
        batch: &unioma_data::Batch,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> BatchTensors {
        let specs = &self.data.specs;
        let x: Vec<_> = specs
            .iter()
            .zip(&self.scalers)
            .map(|(s, sc)| sc.tensor(&batch.modalities[&s.name], device))
            .collect();
        let rows: Vec<Vec<usize>> = specs.iter().map(|s| batch.rows[&s.name].clone()).collect();
        let views = (self.kind == ObjectiveKind::Comm).then(|| {
            let make = |rng: &mut ChaCha8Rng| -> Vec<burn::tensor::Tensor<2>> {
                specs
                    .iter()
                    .zip(&self.scalers)
                    .map(|(s, sc)| {
                        let mut a: ArrayD<f32> = batch.modalities[&s.name].clone();
                        let n = a.shape()[0];
                        let per = a.len() / n.max(1);
                        let flat = a.as_slice_mut().expect("batches are contiguous");
                        for i in 0..n {
                            crate::augment::augment(
                                s.kind,
                                &s.shape,
                                &mut flat[i * per..(i + 1) * per],
                                rng,
                            );
                        }
                        sc.tensor(&a, device)
                    })
                    .collect()
            };
            [make(rng), make(rng)]
        });
        BatchTensors { x, rows, views }
    }

    fn symile_perms(&self, n: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<Vec<usize>>> {
        let m = self.data.specs.len();
        (0..m)
            .map(|_| {
                (0..m)
                    .map(|_| {
                        let mut p: Vec<usize> = (0..n).collect();
                        p.shuffle(rng);
                        p
                    })
                    .collect()
            })
            .collect()
    }

    fn context(&self, perms: Vec<Vec<Vec<usize>>>) -> LossContext<'_> {
        LossContext {
            cfg: &self.cfg,
            kind: self.kind,
            gw: self.gw,
            anchor: self.anchor,
            specs: &self.data.specs,
            structure: self.structure,
            perms,
        }
    }

    /// One optimiser step on `batch` at learning rate `lr`: the loss, its parts and the phase times.
    pub(crate) fn step(
        &mut self,
        batch: &unioma_data::Batch,
        lr: f64,
    ) -> Result<(f64, crate::model::LossParts, PhaseTimes)> {
        let mut times = PhaseTimes::default();
        let t_start = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.cfg.seed ^ self.state.step.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let device = self.device.clone();
        let bt = self.tensors(batch, &mut rng, &device);
        let refs: Vec<&Vec<usize>> = bt.rows.iter().collect();
        let n_common = common_rows(&refs)[0].len();
        let perms = self.symile_perms(n_common, &mut rng);
        times.data = t_start.elapsed().as_secs_f64();
        let lambda = self.model.lambda_values(self.cfg.objective.learn_lambda);

        let t_fwd = Instant::now();
        let features = &self.features["train"];
        let (specs, structure) = (&self.data.specs, &self.structure);
        let ctx = self.context(perms);
        let (fwd, stage1, wait) = std::thread::scope(|scope| {
            let handle = self
                .gw
                .then(|| scope.spawn(|| stage1(features, specs, structure, batch, &lambda)));
            // The encoders run while stage 1 solves on the other thread.
            let fwd = forward(&self.model, &bt, &ctx);
            let t_wait = Instant::now();
            let s1 = handle.map(|h| h.join().expect("stage 1 thread does not panic"));
            (fwd, s1, t_wait.elapsed().as_secs_f64())
        });
        let stage1 = stage1.transpose()?;
        let parts = finish_loss(
            &self.model,
            fwd,
            &bt.rows,
            stage1.as_ref().map(|s| &s.0),
            &ctx,
        )?;
        if let Some((_, k, b)) = stage1 {
            times.kernels = k;
            times.barycenter = b;
            times.stage1_wait = wait;
        }
        times.couplings = parts.coupling_seconds;
        times.forward = t_fwd.elapsed().as_secs_f64() - times.couplings - times.stage1_wait;

        let loss = crate::objectives::values(parts.total.clone().detach())[0];
        if !loss.is_finite() {
            return Err(TrainError::NonFinite {
                step: self.state.step,
                what: "loss".into(),
                value: loss,
            });
        }
        let t_bwd = Instant::now();
        let grads = parts.total.backward();
        let grads = GradientsParams::from_grads(grads, &self.model);
        times.backward = t_bwd.elapsed().as_secs_f64();
        let t_opt = Instant::now();
        self.model = self.optim.step(lr, self.model.clone(), grads);
        times.optimiser = t_opt.elapsed().as_secs_f64();
        times.total = t_start.elapsed().as_secs_f64();
        Ok((loss, parts, times))
    }
}

/// Mean validation losses of one pass over a split.
#[derive(Debug, Clone, Default)]
pub struct SplitLosses {
    /// Mean contrastive loss.
    pub contrastive: f64,
    /// Mean `GW(C*, K_z^m)` per modality (computed whatever the objective).
    pub gw: Vec<f64>,
}

impl Trainer {
    /// Trains to the end of the schedule (or until `stop_after` steps in all, to simulate an
    /// interruption), checkpointing every `log.checkpoint_every` steps and at each epoch end.
    pub fn run(&mut self, stop_after: Option<u64>) -> Result<TrainSummary> {
        let per_epoch = self.steps_per_epoch()?;
        let total_steps = (per_epoch * self.cfg.optim.epochs) as u64;
        let log_path = self.out.join("log.jsonl");
        let mut log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| TrainError::io(&log_path, "opening", e))?;
        let bar = if self.cfg.log.progress && std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            let b = ProgressBar::new(total_steps);
            b.set_style(
                ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} steps {elapsed_precise} eta {eta} {msg}",
                )
                .expect("valid template"),
            );
            b.set_position(self.state.step);
            b
        } else {
            ProgressBar::hidden()
        };
        let checkpoint = self.out.join("checkpoint.bin");
        while self.state.epoch < self.cfg.optim.epochs {
            let epoch = self.state.epoch;
            let batches = self.batches("train", epoch)?;
            // After a resume this times only the epoch's remaining steps.
            let t_epoch = Instant::now();
            let mut seen_now = 0usize;
            for batch in batches.iter().skip(self.state.batch_in_epoch) {
                if stop_after.is_some_and(|s| self.state.step >= s) {
                    save_checkpoint(&checkpoint, &self.state, &self.model, &self.optim)?;
                    bar.abandon();
                    return Ok(self.summary());
                }
                let lr = learning_rate(&self.cfg, self.state.step, total_steps);
                let (loss, parts, times) = self.step(batch, lr)?;
                self.state.epoch_loss_sum += loss;
                self.state.epoch_samples += batch.indices.len();
                seen_now += batch.indices.len();
                let record = StepLog {
                    kind: "step",
                    step: self.state.step,
                    epoch: epoch + 1,
                    lr,
                    loss,
                    contrastive: parts.contrastive,
                    ot: parts.ot,
                    gw: &parts.gw,
                    lambda: &parts.lambda,
                    times: &times,
                };
                writeln!(
                    log,
                    "{}",
                    serde_json::to_string(&record).expect("log serialises")
                )
                .map_err(|e| TrainError::io(&log_path, "writing", e))?;
                self.state.step += 1;
                self.state.batch_in_epoch += 1;
                let lam: Vec<String> = parts.lambda.iter().map(|l| format!("{l:.2}")).collect();
                bar.set_message(format!(
                    "loss {loss:.4} (c {:.4}, gw {:.4}) λ [{}] {:.0} samples/s",
                    parts.contrastive,
                    parts.gw.iter().sum::<f64>(),
                    lam.join(" "),
                    batch.indices.len() as f64 / times.total
                ));
                bar.inc(1);
                let every = self.cfg.log.checkpoint_every as u64;
                if every > 0 && self.state.step.is_multiple_of(every) {
                    save_checkpoint(&checkpoint, &self.state, &self.model, &self.optim)?;
                }
            }
            let seconds = t_epoch.elapsed().as_secs_f64();
            let val = self.split_losses("val")?;
            let record = EpochRecord {
                epoch: epoch + 1,
                train_loss: self.state.epoch_loss_sum / per_epoch.max(1) as f64,
                val_contrastive: val.contrastive,
                val_gw: val.gw,
                lambda: self.model.lambda_values(self.cfg.objective.learn_lambda),
                seconds,
                samples_per_second: seen_now as f64 / seconds.max(1e-9),
            };
            let mut line = serde_json::to_value(&record).expect("record serialises");
            line["kind"] = "epoch".into();
            writeln!(log, "{line}").map_err(|e| TrainError::io(&log_path, "writing", e))?;
            self.state.epochs.push(record);
            self.state.epoch += 1;
            self.state.batch_in_epoch = 0;
            self.state.epoch_loss_sum = 0.0;
            self.state.epoch_samples = 0;
            save_checkpoint(&checkpoint, &self.state, &self.model, &self.optim)?;
        }
        bar.finish_and_clear();
        let summary = self.summary();
        let path = self.out.join("summary.json");
        unioma_data::store::write_atomic(
            &path,
            serde_json::to_string_pretty(&summary)
                .expect("summary serialises")
                .as_bytes(),
        )?;
        Ok(summary)
    }

    fn summary(&self) -> TrainSummary {
        TrainSummary {
            out: self.out.clone(),
            method: self.cfg.objective.name.clone(),
            modalities: self.data.specs.iter().map(|s| s.name.clone()).collect(),
            steps: self.state.step,
            epochs: self.state.epochs.clone(),
            lambda: self.model.lambda_values(self.cfg.objective.learn_lambda),
        }
    }

    /// Mean contrastive loss and `GW(C*, K_z^m)` over the batches of `split`, without
    /// gradients; `C*` uses the current lambda.
    pub fn split_losses(&self, split: &str) -> Result<SplitLosses> {
        let device = self.device.clone().inner();
        let model = self.model.valid();
        let batches = self.batches(split, 0)?;
        let lambda = model.lambda_values(self.cfg.objective.learn_lambda);
        let m = self.data.specs.len();
        let mut out = SplitLosses {
            contrastive: 0.0,
            gw: vec![0.0; m],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed ^ 0x5EED_0F0A_11DA_7A00);
        for batch in &batches {
            let bt = self.tensors(batch, &mut rng, &device);
            let refs: Vec<&Vec<usize>> = bt.rows.iter().collect();
            let perms = self.symile_perms(common_rows(&refs)[0].len(), &mut rng);
            let mut ctx = self.context(perms);
            ctx.gw = true;
            let (cstar, _, _) = stage1(
                &self.features[split],
                &self.data.specs,
                &self.structure,
                batch,
                &lambda,
            )?;
            // With `ctx.gw` set, the forward pass returns the embeddings for every objective.
            let fwd = forward(&model, &bt, &ctx);
            let parts = finish_loss(&model, fwd, &bt.rows, Some(&cstar), &ctx)?;
            out.contrastive += parts.contrastive;
            for (acc, g) in out.gw.iter_mut().zip(&parts.gw) {
                *acc += g;
            }
        }
        let b = batches.len().max(1) as f64;
        out.contrastive /= b;
        out.gw.iter_mut().for_each(|g| *g /= b);
        Ok(out)
    }

    /// Embeddings `(N, d)` of every modality over a split, in batches, without gradients.
    pub fn embed_split(&self, split: &str) -> Result<Vec<Array2<f64>>> {
        let data = self.data.splits.get(split).ok_or_else(|| {
            TrainError::invalid("split", format!("the dataset has no `{split}` split"))
        })?;
        embed_split(
            &self.model,
            &self.data.specs,
            &self.scalers,
            data,
            self.cfg.optim.batch_size,
            &self.device.clone().inner(),
        )
    }
}

/// Embeddings of every modality over `split` with a frozen model.
pub fn embed_split(
    model: &Model,
    specs: &[ModalitySpec],
    scalers: &[InputScaler],
    split: &Split,
    batch: usize,
    device: &Device,
) -> Result<Vec<Array2<f64>>> {
    let model = model.valid();
    let d = model.encoders.len();
    let mut out: Vec<Vec<f64>> = vec![Vec::new(); d];
    let mut width = vec![0usize; d];
    let mut start = 0;
    while start < split.n {
        let end = (start + batch).min(split.n);
        let idx: Vec<usize> = (start..end).collect();
        let x: Vec<_> = specs
            .iter()
            .zip(scalers)
            .map(|(s, sc)| {
                sc.tensor(
                    &split.modalities[&s.name].select(ndarray::Axis(0), &idx),
                    device,
                )
            })
            .collect();
        for (m, z) in model.embed(&x, specs).into_iter().enumerate() {
            width[m] = z.dims()[1];
            out[m].extend(crate::objectives::values(z));
        }
        start = end;
    }
    Ok(out
        .into_iter()
        .zip(width)
        .map(|(v, w)| Array2::from_shape_vec((split.n, w), v).expect("rows of width w"))
        .collect())
}

/// Trains `cfg` into `out` (or resumes the run there) and returns its summary.
pub fn train(cfg: TrainConfig, out: &Path, resume: bool) -> Result<TrainSummary> {
    Trainer::new(cfg, out, resume)?.run(None)
}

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
}

impl Trainer {
    /// Opens a run folder (its `config.toml` and `checkpoint.bin`) for evaluation or to go on.
    pub fn open(dir: &Path) -> Result<Trainer> {
        let path = dir.join("config.toml");
        let text =
            std::fs::read_to_string(&path).map_err(|e| TrainError::io(&path, "reading", e))?;
        let cfg = TrainConfig::from_toml_with_overrides(&text, &path.display().to_string(), &[])?;
        Trainer::new(cfg, dir, true)
    }

    /// Per modality, the mean over the split's batches of `GW(K_x, K_z)`, CKA and the 10-NN
    /// overlap between the input kernel and the embedding kernel of the frozen encoders.
    pub fn structure_metrics(&self, split: &str) -> Result<Vec<StructureMetrics>> {
        let device = self.device.clone().inner();
        let model = self.model.valid();
        let batches = self.batches(split, 0)?;
        let m = self.data.specs.len();
        let mut acc = vec![[0.0f64; 3]; m];
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        for batch in &batches {
            let bt = self.tensors(batch, &mut rng, &device);
            let rows = split_rows(&self.data.specs, batch);
            let feats: Vec<&InputFeatures> = self.features[split].iter().collect();
            let kx = crate::structure::par_kernels(&feats, &rows)?;
            let z = model.embed(&bt.x, &self.data.specs);
            for (k, (kx, z)) in kx.iter().zip(z).enumerate() {
                let n = z.dims()[0];
                let kz = crate::structure::embedding_kernel(
                    z,
                    self.structure.embedding_rbf,
                    self.structure.embedding_gamma_max,
                );
                let kz = Array2::from_shape_vec((n, n), crate::objectives::values(kz))
                    .expect("square kernel");
                let gw = unioma_kernels::gw_structure(kx.view(), kz.view())?;
                let cka = unioma_kernels::cka(kx.view(), kz.view())?;
                let knn = unioma_kernels::knn_overlap(
                    kx.view(),
                    kz.view(),
                    unioma_kernels::metrics::DEFAULT_KNN.min(n - 1),
                )?;
                acc[k][0] += gw;
                acc[k][1] += cka;
                acc[k][2] += knn;
            }
        }
        let b = batches.len().max(1) as f64;
        Ok(self
            .data
            .specs
            .iter()
            .zip(acc)
            .map(|(s, a)| StructureMetrics {
                modality: s.name.clone(),
                gw: a[0] / b,
                cka: a[1] / b,
                knn_overlap: a[2] / b,
            })
            .collect())
    }
}
