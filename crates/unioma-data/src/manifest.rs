//! `manifest.json`: what a dataset holds, where it came from, and how it is split.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Format tag of manifests this version writes and reads.
pub const FORMAT: &str = "unioma-dataset/1";

/// Kind of a modality, which decides its default kernel and encoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModalityKind {
    /// `(C, H, W)` per sample.
    Image,
    /// `(T, V)` per sample; may hold NaN (missing) when `missing` is set.
    Series,
    /// `(D,)` per sample.
    Vector,
}

/// Kind of a target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetKind {
    /// Real values, shape `(D,)` per sample.
    Regression,
    /// An integer class in `0..classes`.
    Class,
    /// An integer group id (trajectory, object): pair discrimination, retrieval relevance and
    /// the unit splits are made of.
    Group,
}

/// One modality.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModalitySpec {
    /// Name, also the tensor's name in the split files.
    pub name: String,
    /// Kind.
    pub kind: ModalityKind,
    /// Per-sample shape.
    pub shape: Vec<usize>,
    /// Whether NaN (missing values) may occur.
    #[serde(default)]
    pub missing: bool,
}

/// One target.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// Name, also the tensor's name in the split files.
    pub name: String,
    /// Kind.
    pub kind: TargetKind,
    /// Per-sample shape (regression only; empty for class and group).
    #[serde(default)]
    pub shape: Vec<usize>,
    /// Number of classes (class targets).
    #[serde(default)]
    pub classes: Option<usize>,
}

/// Where the data came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// Generator or importer.
    pub generator: String,
    /// Its version.
    pub version: String,
    /// Seed of every random choice.
    pub seed: u64,
    /// Its parameters.
    pub parameters: serde_json::Value,
}

/// The whole manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Format tag, [`FORMAT`].
    pub format: String,
    /// Dataset name.
    pub name: String,
    /// Modalities.
    pub modalities: Vec<ModalitySpec>,
    /// Targets.
    pub targets: Vec<TargetSpec>,
    /// Samples per split (`train`, `val`, `test`, ...); one `<split>.safetensors` each.
    pub splits: BTreeMap<String, usize>,
    /// Provenance.
    pub provenance: Provenance,
}

impl Manifest {
    /// The modality called `name`.
    pub fn modality(&self, name: &str) -> Option<&ModalitySpec> {
        self.modalities.iter().find(|m| m.name == name)
    }

    /// The target called `name`.
    pub fn target(&self, name: &str) -> Option<&TargetSpec> {
        self.targets.iter().find(|t| t.name == name)
    }
}
