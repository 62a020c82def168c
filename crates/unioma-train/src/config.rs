//! The training config: one TOML file holding every hyperparameter, with `--set key=value`
//! overrides. Unknown keys are errors that name the key.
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
//! assert!(TrainConfig::from_toml_with_overrides("[optim]\nepoch = 2\n", "x.toml", &[]).is_err());
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};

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
    pub source: String,
    /// Samples of the built-in generator.
    pub samples: usize,
    /// With `push-builtin`: widen the data to this many modalities (noisy copies cycling
    /// through image, force, proprio: `image_2`, `force_2`, ...) for the scalability study;
    /// 0 keeps the native three.
    pub widen: usize,
    /// Modalities to train (empty: all of the dataset's).
    pub modalities: Vec<String>,
    /// A modality kept at every second sample of each batch (asynchronous ablation); empty: none.
    pub downsample: String,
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

/// The contrastive objective and the structural term.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectiveConfig {
    /// `pairwise`, `symile`, `gram`, `triangle`, `comm` or `pairwise-ot`; a `+gw` suffix adds the
    /// GW term (`unioma` = `pairwise+gw`).
    pub name: String,
    /// Pairwise: `sum` or `mean` over pairs.
    pub reduction: String,
    /// Initial temperature (logit scale 1/temperature for CLIP-style losses, tau for GRAM and
    /// TRIANGLE); CoMM's NT-Xent temperature.
    pub temperature: f64,
    /// Learn the temperature.
    pub learn_temperature: bool,
    /// Largest logit scale (CLIP's clamp).
    pub max_logit_scale: f64,
    /// Symile negatives: `n` (one random permutation per anchor) or `n_squared` (all).
    pub symile_negatives: String,
    /// L2-normalise embeddings before Symile's multilinear product.
    pub normalise: bool,
    /// GRAM / TRIANGLE anchor modality (empty: the first).
    pub anchor: String,
    /// GRAM / TRIANGLE label smoothing.
    pub label_smoothing: f64,
    /// GRAM: epsilon inside the square root of the Gram determinant.
    pub gram_eps: f64,
    /// Pairwise-OT: entropic epsilon and weight of the OT term.
    pub ot_epsilon: f64,
    /// Pairwise-OT: weight of `sum <T, C>`.
    pub ot_weight: f64,
    /// Weight alpha of the GW term (used when the name has `+gw`).
    pub alpha: f64,
    /// Learn lambda = softmax(w); otherwise lambda stays uniform.
    pub learn_lambda: bool,
}

/// Kernels and the barycenter of stage 1, the embedding kernel of stage 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StructureConfig {
    /// Series kernel: `tck` or `rbf` (on the flattened, standardised series).
    pub series_kernel: String,
    /// Image kernel features: average pooling factor before the RBF.
    pub image_pool: usize,
    /// TCK randomisations per component count (the reference uses 30).
    pub tck_randomisations: usize,
    /// TCK largest component count (0: the reference default).
    pub tck_components: usize,
    /// Embedding kernel: `rbf` (median heuristic on normalised embeddings) or `cosine`
    /// ((1 + cos) / 2).
    pub embedding_kernel: String,
    /// Cap on the embedding RBF's median-heuristic gamma (see `structure::embedding_kernel`).
    pub embedding_gamma_max: f64,
    /// Start of the alignment couplings: `pairing` (sample i of the batch to row i of the
    /// modality; the samples are paired) or `product` (`p qᵀ`, POT's start).
    pub coupling_start: String,
    /// Outer iterations of the barycenter (paper: 5).
    pub barycenter_iters: usize,
    /// Frank–Wolfe iteration cap of every GW solve.
    pub gw_max_iter: usize,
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
    pub schedule: String,
    /// Linear warm-up steps.
    pub warmup_steps: usize,
    /// Per-parameter gradient norm clip (0: off).
    pub clip_norm: f64,
    /// Threads of the GW solves and kernels (0: all cores).
    pub threads: usize,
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

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            source: "push-builtin".into(),
            samples: 2000,
            widen: 0,
            modalities: Vec::new(),
            downsample: String::new(),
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
            reduction: "sum".into(),
            temperature: 0.07,
            learn_temperature: true,
            max_logit_scale: 100.0,
            symile_negatives: "n".into(),
            normalise: true,
            anchor: String::new(),
            label_smoothing: 0.1,
            gram_eps: 1e-6,
            ot_epsilon: 0.05,
            ot_weight: 1.0,
            alpha: 1.0,
            learn_lambda: true,
        }
    }
}

impl Default for StructureConfig {
    fn default() -> Self {
        StructureConfig {
            series_kernel: "tck".into(),
            image_pool: 2,
            tck_randomisations: 10,
            tck_components: 0,
            embedding_kernel: "rbf".into(),
            embedding_gamma_max: 16.0,
            coupling_start: "pairing".into(),
            barycenter_iters: 5,
            gw_max_iter: 1000,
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
            schedule: "cosine".into(),
            warmup_steps: 0,
            clip_norm: 1.0,
            threads: 0,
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

/// The objective part of a method name, and whether the GW term is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectiveKind {
    /// CMC full graph.
    Pairwise,
    /// Symile.
    Symile,
    /// GRAM.
    Gram,
    /// TRIANGLE.
    Triangle,
    /// CoMM.
    Comm,
    /// Pairwise contrastive plus one entropic OT plan per pair (OTLC's pairwise reading).
    PairwiseOt,
}

/// Known method names, for error messages.
pub const METHODS: &str =
    "pairwise, symile, gram, triangle, comm, pairwise-ot, each optionally with +gw; unioma = pairwise+gw";

impl ObjectiveConfig {
    /// The base objective and whether the GW term is added.
    pub fn method(&self) -> Result<(ObjectiveKind, bool)> {
        let name = self.name.trim().to_ascii_lowercase();
        if name == "unioma" {
            return Ok((ObjectiveKind::Pairwise, true));
        }
        let (base, gw) = match name.strip_suffix("+gw") {
            Some(b) => (b, true),
            None => (name.as_str(), false),
        };
        let kind = match base {
            "pairwise" | "cmc" => ObjectiveKind::Pairwise,
            "symile" => ObjectiveKind::Symile,
            "gram" => ObjectiveKind::Gram,
            "triangle" => ObjectiveKind::Triangle,
            "comm" => ObjectiveKind::Comm,
            "pairwise-ot" | "otlc" => ObjectiveKind::PairwiseOt,
            _ => {
                return Err(TrainError::invalid(
                    "objective.name",
                    format!("unknown objective `{}`; known: {METHODS}", self.name),
                ))
            }
        };
        Ok((kind, gw))
    }
}

impl TrainConfig {
    /// Parses `text` (from `origin`, for messages), applies `KEY=VALUE` overrides and checks
    /// every value.
    pub fn from_toml_with_overrides(text: &str, origin: &str, sets: &[String]) -> Result<Self> {
        let mut root: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| TrainError::Config {
                    origin: origin.to_string(),
                    message: e.message().to_string(),
                })?;
        for set in sets {
            apply_override(&mut root, set)?;
        }
        let cfg: TrainConfig =
            TrainConfig::deserialize(toml::Value::Table(root)).map_err(|e| TrainError::Config {
                origin: if sets.is_empty() {
                    origin.to_string()
                } else {
                    format!("{origin} with --set {}", sets.join(" "))
                },
                message: e.message().to_string(),
            })?;
        cfg.check()?;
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

    /// Range checks that need no data.
    pub fn check(&self) -> Result<()> {
        self.objective.method()?;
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
            ("objective.ot_epsilon", self.objective.ot_epsilon),
            ("objective.gram_eps", self.objective.gram_eps),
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
            ("objective.ot_weight", self.objective.ot_weight),
        ];
        for (key, v) in finite_nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TrainError::invalid(
                    key,
                    format!("must be finite and >= 0, got {v}"),
                ));
            }
        }
        if !(0.0..1.0).contains(&self.objective.label_smoothing) {
            return Err(TrainError::invalid(
                "objective.label_smoothing",
                "must be in [0, 1)",
            ));
        }
        let choices: [(&str, &str, &[&str]); 6] = [
            (
                "structure.coupling_start",
                &self.structure.coupling_start,
                &["pairing", "product"],
            ),
            (
                "objective.reduction",
                &self.objective.reduction,
                &["sum", "mean"],
            ),
            (
                "objective.symile_negatives",
                &self.objective.symile_negatives,
                &["n", "n_squared"],
            ),
            (
                "structure.series_kernel",
                &self.structure.series_kernel,
                &["tck", "rbf"],
            ),
            (
                "structure.embedding_kernel",
                &self.structure.embedding_kernel,
                &["rbf", "cosine"],
            ),
            (
                "optim.schedule",
                &self.optim.schedule,
                &["constant", "cosine"],
            ),
        ];
        for (key, v, allowed) in choices {
            if !allowed.contains(&v) {
                return Err(TrainError::invalid(
                    key,
                    format!("`{v}` is not one of: {}", allowed.join(", ")),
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
    fn method_names() {
        let mut o = ObjectiveConfig::default();
        for (n, k, gw) in [
            ("pairwise", ObjectiveKind::Pairwise, false),
            ("unioma", ObjectiveKind::Pairwise, true),
            ("GRAM+gw", ObjectiveKind::Gram, true),
            ("pairwise-ot", ObjectiveKind::PairwiseOt, false),
        ] {
            o.name = n.into();
            assert_eq!(o.method().unwrap(), (k, gw));
        }
    }
}
