//! The training config: one TOML file holding every hyperparameter, with `--set key=value`
//! overrides. Each section is declared once, with its keys' docs and defaults on the fields
//! ([`keys`]); the reference `docs/config.md` is printed from those declarations
//! ([`reference`], `unioma train --explain`). Unknown keys are errors that name the key; keys
//! that were renamed or removed name their replacement. Every choice is a typed enum, parsed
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
//! // A removed key names its replacement.
//! let e = TrainConfig::from_toml_with_overrides("[data]\nsamples = 10\n", "x.toml", &[])
//!     .unwrap_err()
//!     .to_string();
//! assert!(e.contains("data.builtin.samples"), "{e}");
//! ```

#[macro_use]
pub mod keys;
mod choices;
mod reference;

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Deserialize;

pub use choices::{BarycenterCouplings, Couplings, DataSource, TckCache};
pub use reference::{all_keys, explain, reference};

use crate::error::{Result, TrainError};

/// The most threads a run's pool may have (`optim.threads`): past the cores they only
/// contend, and far past them thread creation fails or stalls.
pub const MAX_THREADS: usize = 1024;

section! {
    /// Every hyperparameter of a run.
    #[serde(deny_unknown_fields, default)]
    pub struct TrainConfig {
        /// Seed of every random choice (weights, batches, augmentations, TCK).
        pub seed: u64 = 0,
        /// Where the samples come from and which modalities are trained.
        pub data: DataConfig = DataConfig::default(),
        /// Encoder sizes.
        pub model: ModelConfig = ModelConfig::default(),
        /// The contrastive objective and the GW term's strength and weights.
        pub objective: ObjectiveConfig = ObjectiveConfig::default(),
        /// Input and embedding kernels, couplings and the barycenter `C*`.
        pub structure: StructureConfig = StructureConfig::default(),
        /// Optimiser, schedule, threads and device.
        pub optim: OptimConfig = OptimConfig::default(),
        /// Checkpoints and progress.
        pub log: LogConfig = LogConfig::default(),
    }
}

section! {
    /// Where a run's samples come from.
    #[serde(deny_unknown_fields, default)]
    pub struct DataConfig {
        /// A dataset folder in the project's format (`docs/dataset.md`; made by `unioma data
        /// generate` or `unioma data import`). Unset: the built-in planar pushing data, generated
        /// in memory (`[data.builtin]`).
        #[serde(skip_serializing_if = "Option::is_none")]
        pub dir: Option<PathBuf> = None,
        /// The built-in pushing data (used when `data.dir` is unset).
        pub builtin: BuiltinData = BuiltinData::default(),
        /// Modalities to train, in this order (empty: all of the dataset's).
        pub modalities: Vec<String> = Vec::new(),
        /// A modality kept at every second sample of each batch (the asynchronous-sensor
        /// ablation); unset: none.
        #[serde(skip_serializing_if = "Option::is_none")]
        pub downsample: Option<String> = None,
    }
}

section! {
    /// The built-in planar pushing generator (`unioma_data::push`).
    #[serde(deny_unknown_fields, default)]
    pub struct BuiltinData {
        /// Samples to generate (about 36 per trajectory; with fewer than 4000 the encoders of the
        /// main command overfit the train trajectories within a few epochs).
        pub samples: usize = 4000,
        /// Widen the data to this many modalities with noisy copies cycling through image,
        /// force, proprio (`image_2`, `force_2`, ...), for the scalability study; 0 keeps the
        /// native three.
        pub widen: usize = 0,
    }
}

section! {
    /// Encoder widths.
    #[serde(deny_unknown_fields, default)]
    pub struct ModelConfig {
        /// Embedding dimension d (output of each projection head).
        pub embed_dim: usize = 32,
        /// Channels of the first conv layer (doubling per layer) and MLP hidden width / 2.
        pub width: usize = 16,
        /// Hidden width of the projection heads.
        pub head_hidden: usize = 64,
        /// CoMM: token width E of the fusion transformer (a multiple of 8: it has 8 heads).
        pub comm_width: usize = 64,
    }
}

section! {
    /// The contrastive objective and the structural term. Options of one objective live in its
    /// own section, `[objective.<name>]` (for example `[objective.symile] negatives =
    /// "n_squared"`), read by that objective (`docs/objectives.md`).
    #[serde(default)]
    pub struct ObjectiveConfig {
        /// `pairwise`, `symile`, `gram`, `triangle`, `comm` or `pairwise-ot` (any registered
        /// objective); a `+gw` suffix adds the GW term (`unioma` = `pairwise+gw`).
        pub name: String = "pairwise+gw".into(),
        /// Initial temperature (logit scale 1/temperature for CLIP-style losses, tau for GRAM and
        /// TRIANGLE); CoMM's NT-Xent temperature.
        pub temperature: f64 = 0.07,
        /// Learn the temperature.
        pub learn_temperature: bool = true,
        /// Largest logit scale (CLIP's clamp).
        pub max_logit_scale: f64 = 100.0,
        /// Weight alpha of the GW term (used when the name has `+gw`), on the scale of
        /// `objective.alpha_scale`. The default puts the GW term at a tenth of the first
        /// contrastive loss (RESULTS.md, the alpha sweep).
        pub alpha: f64 = 0.1,
        /// The scale alpha is read on.
        pub alpha_scale: AlphaScale = AlphaScale::Relative,
        /// Learn lambda = softmax(w), the modality weights; otherwise lambda stays uniform.
        pub learn_lambda: bool = true,
        /// How w is updated.
        pub lambda_optimizer: LambdaOptimizer = LambdaOptimizer::Sgd,
        /// SGD step size of w on the GW term per unit alpha, `sum lambda_m d_m + tau sum lambda_m
        /// ln lambda_m`, so lambda moves at the same speed whatever alpha is.
        pub lambda_lr: f64 = 10.0,
        /// tau, the entropy weight on lambda in units of the GW distance: the term is linear in
        /// lambda, so without it lambda runs to the vertex of the smallest `d_m`; with it the
        /// optimum for fixed `d` is `lambda = softmax(-d / tau)`. 0 disables it.
        pub lambda_temperature: f64 = 0.05,
    }
    extra {
        /// Per-objective sections by objective name; any other key is an error naming it.
        #[serde(flatten)]
        pub sections: BTreeMap<String, toml::Value> = BTreeMap::new(),
    }
}

impl ObjectiveConfig {
    /// The section `[objective.<name>]`, if the config has one.
    pub fn section(&self, name: &str) -> Option<&toml::Value> {
        self.sections.get(name)
    }
}

section! {
    /// Stage 1's input kernels and barycenter `C*`, stage 2's embedding kernel and couplings.
    #[serde(deny_unknown_fields, default)]
    pub struct StructureConfig {
        /// The kernel of series inputs (force, IMU).
        pub series_kernel: SeriesKernel = SeriesKernel::Tck,
        /// Image kernel features: average pooling factor before the RBF.
        pub image_pool: usize = 2,
        /// TCK randomisations per component count (the reference uses 30).
        pub tck_randomisations: usize = 10,
        /// TCK largest component count (0: the reference default).
        pub tck_components: usize = 0,
        /// Where fitted TCKs are kept by fingerprint (train series, TCK options, seed) and reused
        /// by later runs of the same data and seed: `true` for the default folder (`.tck-cache`
        /// beside the run folder for `unioma train`, `OUT/tck-cache` for `unioma experiment`),
        /// `false` to fit in every run, or a folder.
        pub tck_cache: TckCache = TckCache::Default,
        /// The embedding kernel `K_z`.
        pub embedding_kernel: EmbeddingKernel = EmbeddingKernel::Rbf,
        /// Cap on the embedding RBF's median-heuristic gamma: freshly initialised encoders map
        /// all samples close together, and an uncapped gamma lets the GW term swamp the
        /// contrastive loss.
        pub embedding_gamma_max: f64 = 16.0,
        /// The couplings `T_m` of `GW(C*, K_z^m)`. The default holds them at the pairing of
        /// samples: exact GW is blind to which sample is which, so solved couplings cannot tell
        /// a pure-noise modality clearly from an informative one (`docs/guide-lambda.md`).
        pub couplings: Couplings = Couplings::Pairing,
        /// The couplings of the barycenter `C*` in stage 1.
        pub barycenter_couplings: BarycenterCouplings = BarycenterCouplings::Solved,
        /// Outer iterations of the solved barycenter (the paper uses 5).
        pub barycenter_iters: usize = 5,
        /// Frank–Wolfe iteration cap of every GW solve.
        pub gw_max_iter: usize = 1000,
        /// Compute stage 1 (input kernels, `C*`) of the next batch beside this step's backward
        /// pass and optimiser, with this step's lambda: `C*` then uses lambda one step old (the
        /// first batch of an epoch is computed in its own step). `false` computes it beside the
        /// step's own encoders, with the step's own lambda (slower on light encoders).
        pub prefetch: bool = true,
    }
}

section! {
    /// AdamW, the learning-rate schedule, early stopping, threads and the device.
    #[serde(deny_unknown_fields, default)]
    pub struct OptimConfig {
        /// Epochs over the train split.
        pub epochs: usize = 5,
        /// Batch size N.
        pub batch_size: usize = 128,
        /// Peak learning rate.
        pub lr: f64 = 1e-3,
        /// AdamW decoupled weight decay.
        pub weight_decay: f64 = 1e-4,
        /// The learning rate after `warmup_steps` linear steps.
        pub schedule: Schedule = Schedule::Cosine,
        /// Linear warm-up steps.
        pub warmup_steps: usize = 0,
        /// Per-parameter gradient norm clip (0: off).
        pub clip_norm: f64 = 1.0,
        /// Threads of the GW solves and kernels (0: all cores).
        pub threads: usize = 0,
        /// Early stopping: stop after this many epochs without a better validation loss and keep
        /// the best epoch's weights (0: train every epoch).
        pub patience: usize = 0,
        /// The validation loss must fall by more than this to count as better.
        pub min_delta: f64 = 0.0,
        /// Where the encoders run (`docs/gpu.md`); the GW solves run on the CPU whatever this
        /// says.
        pub device: ComputeDevice = ComputeDevice::Cpu,
    }
}

section! {
    /// Checkpoints and progress.
    #[serde(deny_unknown_fields, default)]
    pub struct LogConfig {
        /// Write a checkpoint every this many steps (0: at the end of each epoch only).
        pub checkpoint_every: usize = 0,
        /// Show a progress bar.
        pub progress: bool = true,
    }
}

choice! {
    /// The kernel of series inputs.
    pub enum SeriesKernel {
        /// The Time Series Cluster Kernel, fitted on the train split.
        Tck = "tck",
        /// RBF (median heuristic) on the flattened, standardised series.
        Rbf = "rbf",
    }
}

choice! {
    /// The kernel `K_z` of the embeddings.
    pub enum EmbeddingKernel {
        /// RBF on L2-normalised embeddings, median-heuristic gamma (capped).
        Rbf = "rbf",
        /// `(1 + cos) / 2`.
        Cosine = "cosine",
    }
}

choice! {
    /// Where the Frank–Wolfe solves of solved couplings start.
    pub enum CouplingInit {
        /// The pairing of samples (batch position i to the modality's row of sample i).
        Pairing = "pairing",
        /// The product coupling `p qᵀ` (POT's start).
        Product = "product",
    }
}

choice! {
    /// The scale `objective.alpha` is read on.
    pub enum AlphaScale {
        /// The paper's alpha: the loss is `L_c + alpha sum lambda_m d_m`.
        Absolute = "absolute",
        /// alpha is the GW term's share of the contrastive loss on the first step: `alpha_eff =
        /// alpha L_c / sum lambda_m d_m` there, then held fixed (saved with the state), so one
        /// value means the same strength for any dataset, M and objective.
        Relative = "relative",
    }
}

choice! {
    /// The update of the modality weights `w` (lambda = softmax(w)).
    pub enum LambdaOptimizer {
        /// Plain gradient steps of `objective.lambda_lr` (Algorithm 1).
        Sgd = "sgd",
        /// AdamW with the encoders, at their learning rate.
        Adamw = "adamw",
    }
}

choice! {
    /// The compute device of the encoders (`optim.device`).
    pub enum ComputeDevice {
        /// burn's flex backend on the CPU (always built).
        Cpu = "cpu",
        /// PyTorch's libtorch on the CPU, through burn's tch backend (cargo feature `libtorch`).
        Libtorch = "libtorch",
        /// A GPU through wgpu: Vulkan, Metal, DX12; lavapipe in CI (cargo feature `gpu`).
        Wgpu = "wgpu",
        /// An NVIDIA GPU through CUDA (cargo feature `cuda`).
        Cuda = "cuda",
    }
}

choice! {
    /// Learning-rate schedule after the linear warm-up.
    pub enum Schedule {
        /// The peak rate throughout.
        Constant = "constant",
        /// Half a cosine from the peak to zero at the last step.
        Cosine = "cosine",
    }
}

impl DataConfig {
    /// Where the samples come from: the dataset folder `data.dir`, else the built-in data.
    pub fn source(&self) -> DataSource {
        match &self.dir {
            Some(dir) => DataSource::Folder(dir.clone()),
            None => DataSource::Builtin,
        }
    }
}

impl TrainConfig {
    /// Parses `text` (from `origin`, for messages) and applies `KEY=VALUE` overrides: removed
    /// keys name their replacement, unknown keys are errors, and the values are range-checked.
    /// Objective sections are checked by the registry's loaders
    /// ([`TrainConfig::from_toml_with_overrides`]).
    pub fn parse(text: &str, origin: &str, sets: &[String]) -> Result<Self> {
        let mut root: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| TrainError::Config {
                    origin: origin.to_string(),
                    message: toml_message(text, &e),
                })?;
        for set in sets {
            apply_override(&mut root, set)?;
        }
        let origin = with_sets(origin, sets);
        check_removed(&root, "").map_err(|message| TrainError::Config {
            origin: origin.clone(),
            message,
        })?;
        let cfg: TrainConfig =
            TrainConfig::deserialize(toml::Value::Table(root)).map_err(|e| TrainError::Config {
                origin: origin.clone(),
                message: e.message().to_string(),
            })?;
        if cfg.data.dir.is_some() && cfg.data.builtin != BuiltinData::default() {
            return Err(TrainError::Config {
                origin,
                message:
                    "`data.builtin` applies to the built-in data only; remove it or `data.dir`"
                        .into(),
            });
        }
        cfg.check_ranges()?;
        Ok(cfg)
    }

    /// The config as TOML (written into each run folder).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// Range checks that need no data and no objective.
    pub fn check_ranges(&self) -> Result<()> {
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
        if self.optim.threads > MAX_THREADS {
            return Err(TrainError::invalid(
                "optim.threads",
                format!(
                    "{} threads: at most {MAX_THREADS} (0 uses one per core)",
                    self.optim.threads
                ),
            ));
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

/// `origin` as messages name it: the file, and the `--set` overrides applied to it.
pub(crate) fn with_sets(origin: &str, sets: &[String]) -> String {
    if sets.is_empty() {
        origin.to_string()
    } else {
        format!("{origin} with --set {}", sets.join(" "))
    }
}

/// A TOML error with its line and column (and, for a key given twice, the key).
pub fn toml_message(text: &str, e: &toml::de::Error) -> String {
    match e.span() {
        Some(span) => {
            let start = span.start.min(text.len());
            let before = &text[..start];
            let line = before.matches('\n').count() + 1;
            let col = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
            let mut message = e.message().to_string();
            if message == "duplicate key" {
                let key = text
                    .get(start..span.end.min(text.len()))
                    .unwrap_or("")
                    .trim();
                if !key.is_empty() {
                    message = format!("duplicate key `{key}` (each key may be given once)");
                }
            }
            format!("line {line}, column {col}: {message}")
        }
        None => e.message().to_string(),
    }
}

/// The first removed key in `table` (at `prefix`), with its replacement.
fn check_removed(table: &toml::Table, prefix: &str) -> std::result::Result<(), String> {
    for (k, v) in table {
        let dotted = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        if let Some(why) = keys::removed(&dotted) {
            return Err(format!("`{dotted}` is no longer a key: {why}"));
        }
        // Objective sections are the objectives' own.
        if let (Some(t), false) = (v.as_table(), dotted.starts_with("objective.")) {
            check_removed(t, &dotted)?;
        }
    }
    Ok(())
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
            "[structure]\ncouplings = { solved = { start = \"product\" } }\n[objective.symile]\nnegatives = \"n_squared\"\n",
            "c",
            &["optim.schedule=constant".into(), "data.downsample=force".into()],
        )
        .unwrap();
        assert_eq!(
            cfg.structure.couplings,
            Couplings::Solved {
                start: CouplingInit::Product
            }
        );
        assert_eq!(cfg.optim.schedule, Schedule::Constant);
        assert_eq!(cfg.data.downsample.as_deref(), Some("force"));
        assert_eq!(cfg.data.source(), DataSource::Builtin);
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
        let src = TrainConfig::from_toml_with_overrides("", "c", &["data.dir=/some/dir".into()])
            .unwrap()
            .data
            .source();
        assert_eq!(src, DataSource::Folder("/some/dir".into()));
    }

    #[test]
    fn removed_keys_name_their_replacement() {
        for (text, want) in [
            ("[data]\nsource = \"d\"\n", "data.dir"),
            ("[data]\nsamples = 9\n", "data.builtin.samples"),
            ("[data]\nwiden = 4\n", "data.builtin.widen"),
            (
                "[structure]\ncoupling_start = \"product\"\n",
                "start = \"product\"",
            ),
            (
                "[structure]\nbarycenter_start = \"pairing\"\n",
                "pairing of samples",
            ),
            (
                "structure = { barycenter_start = \"product\" }\n",
                "git history",
            ),
        ] {
            let e = TrainConfig::from_toml_with_overrides(text, "old.toml", &[])
                .unwrap_err()
                .to_string();
            assert!(e.contains("old.toml") && e.contains(want), "{text}: {e}");
        }
        let e = TrainConfig::from_toml_with_overrides("", "c", &["data.widen=4".into()])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--set") && e.contains("data.builtin.widen"),
            "{e}"
        );
    }

    #[test]
    fn couplings_tck_cache_and_data_are_typed() {
        let parse = |set: &str| TrainConfig::from_toml_with_overrides("", "c", &[set.into()]);
        let solved = parse("structure.couplings=solved").unwrap();
        assert_eq!(
            solved.structure.couplings,
            Couplings::Solved {
                start: CouplingInit::Pairing
            }
        );
        for bad in [
            "structure.couplings=exact",
            "structure.couplings={ solved = { start = \"random\" } }",
            "structure.couplings={ solved = { begin = \"product\" } }",
            "structure.couplings={ pairing = {} }",
            "structure.tck_cache=none",
            "structure.tck_cache=\"\"",
            "structure.tck_cache=3",
        ] {
            assert!(parse(bad).is_err(), "{bad}");
        }
        assert_eq!(
            parse("structure.tck_cache=false")
                .unwrap()
                .structure
                .tck_cache,
            TckCache::Off
        );
        assert_eq!(
            parse("structure.tck_cache=/tmp/c")
                .unwrap()
                .structure
                .tck_cache,
            TckCache::Folder("/tmp/c".into())
        );
        assert_eq!(
            TrainConfig::default().structure.tck_cache,
            TckCache::Default
        );
        // Every spelling survives the run folder's config.toml.
        for set in [
            "structure.couplings=solved",
            "structure.couplings={ solved = { start = \"product\" } }",
            "structure.tck_cache=false",
            "structure.tck_cache=/tmp/c",
            "data.dir=/d",
        ] {
            let cfg = parse(set).unwrap();
            let back = TrainConfig::from_toml_with_overrides(&cfg.to_toml(), "c", &[]).unwrap();
            assert_eq!(back, cfg, "{set}");
        }
        let e = TrainConfig::from_toml_with_overrides(
            "[data]\ndir = \"/d\"\n[data.builtin]\nsamples = 10\n",
            "c",
            &[],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("data.builtin"), "{e}");
    }

    #[test]
    fn toml_errors_name_the_line() {
        let e =
            TrainConfig::from_toml_with_overrides("seed = 1\n[optim]\nlr = = 2\n", "c.toml", &[])
                .unwrap_err()
                .to_string();
        assert!(e.contains("c.toml") && e.contains("line 3"), "{e}");
    }

    #[test]
    fn the_reference_covers_every_key_and_explains_one() {
        let text = reference();
        let keys = all_keys();
        assert_eq!(keys.len(), 45, "{keys:?}");
        for k in &keys {
            assert!(text.contains(&format!("**`{k}`**")), "{k}");
        }
        // Every default in the reference parses back to the default config.
        assert!(text.contains("**`structure.couplings`** (string or table, default `\"pairing\"`)"));
        let one = explain(Some("structure.couplings")).unwrap();
        assert!(
            one.contains("{ solved = { start = \"product\" } }"),
            "{one}"
        );
        let section = explain(Some("data.builtin")).unwrap();
        assert!(section.contains("data.builtin.widen"), "{section}");
        assert!(explain(Some("structure.barycenter_start"))
            .unwrap()
            .contains("no longer a key"));
        let e = explain(Some("structure.coupling")).unwrap_err().to_string();
        assert!(e.contains("structure.couplings"), "{e}");
    }
}
