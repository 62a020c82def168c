//! The training config: one TOML file holding every hyperparameter, with `--set key=value`
//! overrides. Unknown keys are errors that name the key. Every choice is a typed enum, parsed
//! here once; the rest of the crate matches on the enums.
//!
//! ```
//! use unioma_train::config::TrainConfig;
//! let cfg = TrainConfig::from_toml_with_overrides(
//!     "[optim]\nepochs = 2\n",
//!     "example.toml",
//!     &["objective.name=symile".to_string()],
//! )
//! .unwrap();
//! assert_eq!(cfg.optim.epochs, 2);
//! assert_eq!(cfg.objective.name, "symile");
//! // Objective options live in the objective's own section.
//! let cfg = TrainConfig::from_toml_with_overrides(
//!     "[objective]\nname = \"gram+gw\"\n[objective.gram]\nlabel_smoothing = 0.0\n",
//!     "example.toml",
//!     &[],
//! )
//! .unwrap();
//! assert!(cfg.objective.section("gram").is_some());
//! assert!(TrainConfig::from_toml_with_overrides("[optim]\nepoch = 2\n", "x.toml", &[]).is_err());
//! ```

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::objectives::Registry;

/// Every hyperparameter of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Seed of every random choice (weights, batches, augmentations, TCK).
    pub seed: u64,
    /// Data source and the modalities used.
    pub data: DataConfig,
    /// Encoder sizes.
    pub model: ModelConfig,
    /// Contrastive objective and the GW term.
    pub objective: ObjectiveConfig,
    /// Input and embedding kernels, barycenter.
    pub structure: StructureConfig,
    /// Optimiser and schedule.
    pub optim: OptimConfig,
    /// Logging and checkpoints.
    pub log: LogConfig,
}

/// Where the samples come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// A dataset folder (the project's format), or `push-builtin` for the built-in generator.
    pub source: DataSource,
    /// Samples of the built-in generator (default 4000, 111 trajectories: with 2000 the main
    /// command's encoders overfit the 39 train trajectories within a few epochs).
    pub samples: usize,
    /// With `push-builtin`: widen the data to this many modalities (noisy copies cycling
    /// through image, force, proprio: `image_2`, `force_2`, ...) for the scalability study;
    /// 0 keeps the native three.
    pub widen: usize,
    /// Modalities to train (empty: all of the dataset's).
    pub modalities: Vec<String>,
    /// A modality kept at every second sample of each batch (asynchronous ablation); absent:
    /// none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub downsample: Option<String>,
}

/// Where a run's samples come from: `push-builtin` or a dataset folder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(from = "String", into = "String")]
pub enum DataSource {
    /// The built-in planar pushing generator (`unioma_data::push`).
    Builtin,
    /// A dataset folder in the project's format.
    Folder(PathBuf),
}

impl DataSource {
    /// The config spelling of the built-in generator.
    pub const BUILTIN: &'static str = "push-builtin";
}

impl From<String> for DataSource {
    fn from(s: String) -> Self {
        if s == Self::BUILTIN {
            DataSource::Builtin
        } else {
            DataSource::Folder(PathBuf::from(s))
        }
    }
}

impl From<DataSource> for String {
    fn from(s: DataSource) -> String {
        match s {
            DataSource::Builtin => DataSource::BUILTIN.to_string(),
            DataSource::Folder(p) => p.display().to_string(),
        }
    }
}

impl std::fmt::Display for DataSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&String::from(self.clone()))
    }
}

/// Encoder widths.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Embedding dimension d (output of each projection head).
    pub embed_dim: usize,
    /// Channels of the first conv layer (doubling per layer) and MLP hidden width / 2.
    pub width: usize,
    /// Hidden width of the projection heads.
    pub head_hidden: usize,
    /// CoMM: token width E of the fusion transformer.
    pub comm_width: usize,
}

/// The contrastive objective and the structural term. Options of one objective live in its
/// own section, `[objective.<name>]` (for example `[objective.symile] negatives = "n_squared"`),
/// read by that objective (see [`crate::objectives`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ObjectiveConfig {
    /// `pairwise`, `symile`, `gram`, `triangle`, `comm` or `pairwise-ot` (any registered
    /// objective); a `+gw` suffix adds the GW term (`unioma` = `pairwise+gw`).
    pub name: String,
    /// Initial temperature (logit scale 1/temperature for CLIP-style losses, tau for GRAM and
    /// TRIANGLE); CoMM's NT-Xent temperature.
    pub temperature: f64,
    /// Learn the temperature.
    pub learn_temperature: bool,
    /// Largest logit scale (CLIP's clamp).
    pub max_logit_scale: f64,
    /// Weight alpha of the GW term (used when the name has `+gw`); read on the scale of
    /// `alpha_scale`.
    pub alpha: f64,
    /// `absolute`: the loss is `L_c + alpha sum lambda_m d_m` (the paper's alpha).
    /// `relative` (default): alpha is the ratio of the GW term to the contrastive loss on the first step,
    /// `alpha_eff = alpha L_c / sum lambda_m d_m` there, then held fixed (saved with the state),
    /// so one value means the same strength for any dataset, M and objective.
    pub alpha_scale: AlphaScale,
    /// Learn lambda = softmax(w); otherwise lambda stays uniform.
    pub learn_lambda: bool,
    /// How w is updated: `sgd` (default; a plain gradient step, as Algorithm 1) or `adamw`
    /// (with the encoders, at their learning rate).
    pub lambda_optimizer: LambdaOptimizer,
    /// SGD step size of w on the GW term per unit alpha, `sum lambda_m d_m + tau sum lambda_m
    /// ln lambda_m`, so lambda moves at the same speed whatever alpha is.
    pub lambda_lr: f64,
    /// tau, the entropy weight on lambda in units of the GW distance: the term is linear in
    /// lambda, so without it lambda runs to the vertex of the smallest `d_m`; with it the
    /// optimum for fixed `d` is `lambda = softmax(-d / tau)`. 0 disables it.
    pub lambda_temperature: f64,
    /// Per-objective sections by objective name; any other key is an error naming it.
    #[serde(flatten)]
    pub sections: BTreeMap<String, toml::Value>,
}

impl ObjectiveConfig {
    /// The keys of `[objective]` itself (besides the objectives' sections).
    pub const KEYS: [&'static str; 10] = [
        "name",
        "temperature",
        "learn_temperature",
        "max_logit_scale",
        "alpha",
        "alpha_scale",
        "learn_lambda",
        "lambda_optimizer",
        "lambda_lr",
        "lambda_temperature",
    ];

    /// The section `[objective.<name>]`, if the config has one.
    pub fn section(&self, name: &str) -> Option<&toml::Value> {
        self.sections.get(name)
    }
}

/// Kernels and the barycenter of stage 1, the embedding kernel of stage 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StructureConfig {
    /// Series kernel: `tck` or `rbf` (on the flattened, standardised series).
    pub series_kernel: SeriesKernel,
    /// Image kernel features: average pooling factor before the RBF.
    pub image_pool: usize,
    /// TCK randomisations per component count (the reference uses 30).
    pub tck_randomisations: usize,
    /// TCK largest component count (0: the reference default).
    pub tck_components: usize,
    /// Embedding kernel: `rbf` (median heuristic on normalised embeddings) or `cosine`
    /// ((1 + cos) / 2).
    pub embedding_kernel: EmbeddingKernel,
    /// Cap on the embedding RBF's median-heuristic gamma (see `structure::embedding_kernel`).
    pub embedding_gamma_max: f64,
    /// Start of the alignment couplings: `pairing` (sample i of the batch to row i of the
    /// modality; the samples are paired) or `product` (`p qᵀ`, POT's start).
    pub coupling_start: CouplingInit,
    /// `solved`: each `T_m = argmin GW(C*, K_z^m)` (exact Frank–Wolfe, the paper's; GW is
    /// blind to which sample is which, so it compares shapes only). `pairing` (default): `T_m`
    /// held at the pairing of samples, so `d_m` also asks that sample i sit where C* puts
    /// sample i.
    pub couplings: Couplings,
    /// The couplings of the barycenter `C*` in stage 1: `solved` (the weighted GW barycenter,
    /// the paper's) or `pairing` (held at the pairing of samples, like `couplings = pairing`:
    /// `C*` is then the lambda-weighted mean of the input kernels, with no solve).
    pub barycenter_couplings: Couplings,
    /// Start of the solved barycenter's first coupling solves: `pairing` (sample i of the batch
    /// to row i of each modality; the barycenter then only descends from the pairing's
    /// objective, and stops after one round where the pairing is optimal) or `product`
    /// (`p qᵀ`, POT's start, and the only one before issue 15: on the six-view and
    /// structural-gap data it ended 1.2-4x above the pairing's objective).
    pub barycenter_start: CouplingInit,
    /// Outer iterations of the barycenter (paper: 5).
    pub barycenter_iters: usize,
    /// Frank–Wolfe iteration cap of every GW solve.
    pub gw_max_iter: usize,
    /// A folder where fitted TCKs are kept by fingerprint (train series, TCK options, seed)
    /// and reused by later runs of the same data and seed; empty or `none`: fit in every run.
    /// When empty, `unioma train` uses `.tck-cache` beside the run folder and `unioma
    /// experiment` `OUT/tck-cache` (one fit per dataset and seed for the grid).
    pub tck_cache: String,
    /// Compute stage 1 (input kernels, `C*`) of the next batch beside this step's backward pass
    /// and optimiser and the next step's encoders, with this step's lambda: `C*` then uses
    /// lambda one step old (the first batch of an epoch is computed in its own step). On by
    /// default since issue 15; `false` computes it beside the step's own encoders only.
    pub prefetch: bool,
}

/// AdamW and the learning-rate schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Epochs over the train split.
    pub epochs: usize,
    /// Batch size N.
    pub batch_size: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// AdamW decoupled weight decay.
    pub weight_decay: f64,
    /// `constant` or `cosine` (to zero at the last step), after `warmup_steps` linear steps.
    pub schedule: Schedule,
    /// Linear warm-up steps.
    pub warmup_steps: usize,
    /// Per-parameter gradient norm clip (0: off).
    pub clip_norm: f64,
    /// Threads of the GW solves and kernels (0: all cores).
    pub threads: usize,
    /// Early stopping: stop after this many epochs without a better validation loss and keep
    /// the best epoch's weights (0: train every epoch).
    pub patience: usize,
    /// The validation loss must fall by more than this to count as better.
    pub min_delta: f64,
    /// Where the encoders run: `cpu`, `wgpu` or `cuda` ([`crate::device`]). The GW solves
    /// run on the CPU whatever this says.
    pub device: ComputeDevice,
}

/// Logs, progress and checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogConfig {
    /// Write a checkpoint every this many steps (0: at the end of each epoch only).
    pub checkpoint_every: usize,
    /// Show a progress bar.
    pub progress: bool,
}

/// The kernel of series inputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeriesKernel {
    /// The Time Series Cluster Kernel, fitted on the train split.
    Tck,
    /// RBF (median heuristic) on the flattened, standardised series.
    Rbf,
}

/// The kernel `K_z` of the embeddings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmbeddingKernel {
    /// RBF on L2-normalised embeddings, median-heuristic gamma (capped).
    Rbf,
    /// `(1 + cos) / 2`.
    Cosine,
}

/// Where the Frank–Wolfe solves of `GW(C*, K_z^m)` start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CouplingInit {
    /// The pairing of samples (batch position i to the modality's row of sample i).
    Pairing,
    /// The product coupling `p qᵀ` (POT's start).
    Product,
}

/// The scale `objective.alpha` is read on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlphaScale {
    /// The paper's alpha: `L_c + alpha sum lambda_m d_m`.
    Absolute,
    /// The GW term's share of the contrastive loss on the first step.
    Relative,
}

/// The update of the modality weights `w` (lambda = softmax(w)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LambdaOptimizer {
    /// Plain gradient steps of `objective.lambda_lr` (Algorithm 1).
    Sgd,
    /// AdamW with the encoders, at their learning rate.
    Adamw,
}

/// How the couplings of `GW(C*, K_z^m)` are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Couplings {
    /// Solved exactly (Frank–Wolfe from `coupling_start`).
    Solved,
    /// Held at the pairing of samples (no solve).
    Pairing,
}

/// The compute device of the encoders (`optim.device`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ComputeDevice {
    /// burn's flex backend on the CPU (always built).
    #[default]
    Cpu,
    /// PyTorch's libtorch on the CPU, through burn's tch backend: cargo feature `libtorch`.
    Libtorch,
    /// A GPU through wgpu (Vulkan, Metal, DX12; lavapipe in CI): cargo feature `gpu`.
    Wgpu,
    /// An NVIDIA GPU through CUDA: cargo feature `cuda`.
    Cuda,
}

impl ComputeDevice {
    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            ComputeDevice::Cpu => "cpu",
            ComputeDevice::Libtorch => "libtorch",
            ComputeDevice::Wgpu => "wgpu",
            ComputeDevice::Cuda => "cuda",
        }
    }
}

/// Learning-rate schedule after the linear warm-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// The peak rate throughout.
    Constant,
    /// Half a cosine from the peak to zero at the last step.
    Cosine,
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            source: DataSource::Builtin,
            samples: 4000,
            widen: 0,
            modalities: Vec::new(),
            downsample: None,
        }
    }
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            embed_dim: 32,
            width: 16,
            head_hidden: 64,
            comm_width: 64,
        }
    }
}

impl Default for ObjectiveConfig {
    fn default() -> Self {
        ObjectiveConfig {
            name: "pairwise+gw".into(),
            temperature: 0.07,
            learn_temperature: true,
            max_logit_scale: 100.0,
            // Chosen from measurements (README, "GW-strength keys"): the GW term at a tenth
            // of the first contrastive loss, lambda by plain gradient steps with an entropy
            // weight that keeps it off the simplex's vertices.
            alpha: 0.1,
            alpha_scale: AlphaScale::Relative,
            learn_lambda: true,
            lambda_optimizer: LambdaOptimizer::Sgd,
            lambda_lr: 10.0,
            lambda_temperature: 0.05,
            sections: BTreeMap::new(),
        }
    }
}

impl Default for StructureConfig {
    fn default() -> Self {
        StructureConfig {
            series_kernel: SeriesKernel::Tck,
            image_pool: 2,
            tck_randomisations: 10,
            tck_components: 0,
            embedding_kernel: EmbeddingKernel::Rbf,
            embedding_gamma_max: 16.0,
            coupling_start: CouplingInit::Pairing,
            // Not the paper's solved couplings: exact GW is blind to which sample is which,
            // so it cannot tell a pure-noise modality from an informative one (README, "What
            // the objective does to lambda").
            couplings: Couplings::Pairing,
            barycenter_couplings: Couplings::Solved,
            barycenter_start: CouplingInit::Pairing,
            barycenter_iters: 5,
            gw_max_iter: 1000,
            tck_cache: String::new(),
            prefetch: true,
        }
    }
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            epochs: 5,
            batch_size: 128,
            lr: 1e-3,
            weight_decay: 1e-4,
            schedule: Schedule::Cosine,
            warmup_steps: 0,
            clip_norm: 1.0,
            threads: 0,
            patience: 0,
            min_delta: 0.0,
            device: ComputeDevice::Cpu,
        }
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        LogConfig {
            checkpoint_every: 0,
            progress: true,
        }
    }
}

impl TrainConfig {
    /// Parses `text` (from `origin`, for messages), applies `KEY=VALUE` overrides and checks
    /// every value against the built-in objectives.
    pub fn from_toml_with_overrides(text: &str, origin: &str, sets: &[String]) -> Result<Self> {
        Self::from_toml_with_registry(text, origin, sets, &Registry::builtin())
    }

    /// [`TrainConfig::from_toml_with_overrides`] with the objectives of `registry`.
    pub fn from_toml_with_registry(
        text: &str,
        origin: &str,
        sets: &[String],
        registry: &Registry,
    ) -> Result<Self> {
        let mut root: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| TrainError::Config {
                    origin: origin.to_string(),
                    message: e.message().to_string(),
                })?;
        for set in sets {
            apply_override(&mut root, set)?;
        }
        let origin = if sets.is_empty() {
            origin.to_string()
        } else {
            format!("{origin} with --set {}", sets.join(" "))
        };
        let cfg: TrainConfig =
            TrainConfig::deserialize(toml::Value::Table(root)).map_err(|e| TrainError::Config {
                origin: origin.clone(),
                message: e.message().to_string(),
            })?;
        cfg.check_sections(registry)
            .map_err(|message| TrainError::Config { origin, message })?;
        cfg.check_with(registry)?;
        Ok(cfg)
    }

    /// Reads a config file (or the defaults when `path` is `None`) with overrides.
    pub fn load(path: Option<&std::path::Path>, sets: &[String]) -> Result<Self> {
        match path {
            Some(p) => {
                let text =
                    std::fs::read_to_string(p).map_err(|e| TrainError::io(p, "reading", e))?;
                Self::from_toml_with_overrides(&text, &p.display().to_string(), sets)
            }
            None => Self::from_toml_with_overrides("", "defaults", sets),
        }
    }

    /// The config as TOML (written into each run folder).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// Every key under `[objective]` is one of its own or the section of a registered
    /// objective (serde's `deny_unknown_fields` does not combine with the flattened sections).
    fn check_sections(&self, registry: &Registry) -> std::result::Result<(), String> {
        for (key, value) in &self.objective.sections {
            if registry.get(key).is_none() {
                return Err(format!(
                    "unknown field `objective.{key}`, expected one of {}, or an objective section ({})",
                    ObjectiveConfig::KEYS.map(|k| format!("`{k}`")).join(", "),
                    registry.names().join(", ")
                ));
            }
            if !value.is_table() {
                return Err(format!(
                    "`objective.{key}` must be a section of {key}'s options, e.g. [objective.{key}]"
                ));
            }
        }
        Ok(())
    }

    /// Range checks that need no data, against the built-in objectives.
    pub fn check(&self) -> Result<()> {
        self.check_with(&Registry::builtin())
    }

    /// Range checks that need no data; the objective and every objective section are parsed
    /// by `registry`.
    pub fn check_with(&self, registry: &Registry) -> Result<()> {
        let method = registry.method(&self.objective.name)?;
        for (name, section) in &self.objective.sections {
            let entry = registry.get(name).ok_or_else(|| {
                TrainError::invalid(
                    &format!("objective.{name}"),
                    format!("no objective is called `{name}`"),
                )
            })?;
            (entry.build)(Some(section))?;
        }
        (method.entry.build)(self.objective.section(method.entry.name))?;

        let positive = [
            ("model.embed_dim", self.model.embed_dim),
            ("model.width", self.model.width),
            ("model.head_hidden", self.model.head_hidden),
            ("model.comm_width", self.model.comm_width),
            ("optim.epochs", self.optim.epochs),
            ("structure.image_pool", self.structure.image_pool),
            (
                "structure.barycenter_iters",
                self.structure.barycenter_iters,
            ),
            ("structure.gw_max_iter", self.structure.gw_max_iter),
            (
                "structure.tck_randomisations",
                self.structure.tck_randomisations,
            ),
        ];
        for (key, v) in positive {
            if v == 0 {
                return Err(TrainError::invalid(key, "must be at least 1"));
            }
        }
        if self.optim.batch_size < 4 {
            return Err(TrainError::invalid(
                "optim.batch_size",
                "must be at least 4",
            ));
        }
        if !self.model.comm_width.is_multiple_of(8) {
            return Err(TrainError::invalid(
                "model.comm_width",
                "must be a multiple of 8 (the fusion transformer has 8 heads)",
            ));
        }
        let finite_pos = [
            ("optim.lr", self.optim.lr),
            ("objective.temperature", self.objective.temperature),
            ("objective.max_logit_scale", self.objective.max_logit_scale),
            (
                "structure.embedding_gamma_max",
                self.structure.embedding_gamma_max,
            ),
        ];
        for (key, v) in finite_pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(TrainError::invalid(
                    key,
                    format!("must be finite and > 0, got {v}"),
                ));
            }
        }
        let finite_nonneg = [
            ("optim.weight_decay", self.optim.weight_decay),
            ("optim.clip_norm", self.optim.clip_norm),
            ("objective.alpha", self.objective.alpha),
            ("objective.lambda_lr", self.objective.lambda_lr),
            (
                "objective.lambda_temperature",
                self.objective.lambda_temperature,
            ),
            ("optim.min_delta", self.optim.min_delta),
        ];
        for (key, v) in finite_nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TrainError::invalid(
                    key,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// `a.b.c=value`: the value is read as TOML (numbers, booleans, arrays, quoted strings) and
/// otherwise taken as a bare string.
fn apply_override(root: &mut toml::Table, set: &str) -> Result<()> {
    let err = |message: String| TrainError::Config {
        origin: format!("--set {set}"),
        message,
    };
    let (key, raw) = set
        .split_once('=')
        .ok_or_else(|| err("expected KEY=VALUE, e.g. optim.lr=3e-4".into()))?;
    let path: Vec<&str> = key.trim().split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(err(format!("`{key}` is not a dotted key")));
    }
    let value = match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").expect("parsed key"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let mut table = root;
    for part in &path[..path.len() - 1] {
        let entry = table
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = entry
            .as_table_mut()
            .ok_or_else(|| err(format!("`{part}` is a value, not a section")))?;
    }
    table.insert(path[path.len() - 1].to_string(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn typo_names_the_key() {
        let e = TrainConfig::from_toml_with_overrides("[optim]\nlrr = 1\n", "c.toml", &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("lrr") && e.contains("c.toml"), "{e}");
        let e = TrainConfig::from_toml_with_overrides("", "c.toml", &["optim.lrr=1".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("lrr") && e.contains("--set"), "{e}");
        let e = TrainConfig::from_toml_with_overrides("", "c", &["objective.name=foo".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("objective.name") && e.contains("pairwise"),
            "{e}"
        );
    }

    #[test]
    fn overrides_and_round_trip() {
        let cfg = TrainConfig::from_toml_with_overrides(
            "seed = 3\n",
            "c",
            &[
                "optim.lr=3e-4".into(),
                "data.modalities=[\"image\", \"force\"]".into(),
            ],
        )
        .unwrap();
        assert_eq!(cfg.seed, 3);
        assert_eq!(cfg.optim.lr, 3e-4);
        assert_eq!(cfg.data.modalities, vec!["image", "force"]);
        let back = TrainConfig::from_toml_with_overrides(&cfg.to_toml(), "c", &[]).unwrap();
        assert_eq!(back, cfg);
    }

    #[test]
    fn choices_are_typed_and_sections_checked() {
        let cfg = TrainConfig::from_toml_with_overrides(
            "[structure]\ncoupling_start = \"product\"\n[objective.symile]\nnegatives = \"n_squared\"\n",
            "c",
            &["optim.schedule=constant".into(), "data.downsample=force".into()],
        )
        .unwrap();
        assert_eq!(cfg.structure.coupling_start, CouplingInit::Product);
        assert_eq!(cfg.optim.schedule, Schedule::Constant);
        assert_eq!(cfg.data.downsample.as_deref(), Some("force"));
        assert_eq!(cfg.data.source, DataSource::Builtin);
        let back = TrainConfig::from_toml_with_overrides(&cfg.to_toml(), "c", &[]).unwrap();
        assert_eq!(back, cfg);

        for (set, want) in [
            ("optim.schedule=linear", "linear"),
            ("objective.symile.negative=n", "negative"),
            ("objective.reduction=mean", "objective.reduction"),
            ("objective.pairwise.reduction=max", "max"),
            ("objective.lidar.x=1", "objective.lidar"),
            ("objective.gram=3", "objective.gram"),
        ] {
            let e = TrainConfig::from_toml_with_overrides("", "c", &[set.into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(want), "{set}: {e}");
        }
        let src = TrainConfig::from_toml_with_overrides("", "c", &["data.source=/some/dir".into()])
            .unwrap()
            .data
            .source;
        assert_eq!(src, DataSource::Folder("/some/dir".into()));
    }
}
