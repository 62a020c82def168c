//! Contrastive objectives on batches of embeddings, built in burn's autograd graph. Formulas
//! and reference values: `docs/objectives.md`.
//!
//! Each objective is one file: its formula as functions on embedding tensors, its options
//! (the config section `[objective.<name>]`, a typed struct), and an [`Objective`] that turns
//! one [`ObjectiveBatch`] into a loss. [`BUILTIN`] lists them; the trainer looks a method name
//! up in a [`Registry`] and adds the GW term of `name+gw` itself, so an objective never knows
//! whether the structural term is on. Adding one means a new file and one line in
//! [`BUILTIN`] (or [`Registry::with`] from outside the crate):
//!
//! ```
//! use unioma_train::objectives::{Objective, ObjectiveBatch, ObjectiveEntry, ObjectiveLoss, Registry};
//!
//! #[derive(Debug)]
//! struct Alignment;
//! impl Objective for Alignment {
//!     // Mean squared distance of paired, normalised embeddings (no negatives).
//!     fn loss(&self, batch: &ObjectiveBatch<'_>, _rng: &mut rand_chacha::ChaCha8Rng) -> ObjectiveLoss {
//!         let (a, b) = batch.pairs().swap_remove(0);
//!         ObjectiveLoss::new((a - b).square().sum_dim(1).mean())
//!     }
//! }
//! fn build(_: Option<&toml::Value>) -> unioma_train::Result<Box<dyn Objective>> {
//!     Ok(Box::new(Alignment))
//! }
//! let registry = Registry::builtin().with(ObjectiveEntry {
//!     name: "alignment",
//!     aliases: &[],
//!     build,
//! });
//! let method = registry.method("alignment+gw").unwrap();
//! assert!(method.gw && method.entry.name == "alignment");
//! ```
//!
//! Every function takes the embeddings of the samples present in all its modalities (the
//! batch pairs rows when a modality is downsampled) and returns a scalar tensor `[1]`.

pub mod comm;
pub mod gram;
mod loading;
pub mod pairwise;
pub mod pairwise_ot;
pub mod symile;
pub mod triangle;

use std::cell::OnceCell;

use burn::tensor::{Int, Tensor, TensorData};
use rand_chacha::ChaCha8Rng;
use serde::de::DeserializeOwned;
use unioma_data::ModalitySpec;

use crate::error::{Result, TrainError};
use crate::host::{constant, values};
use crate::model::{common_rows, BatchTensors, Model};

/// A contrastive objective: the loss of one batch of encoder outputs.
pub trait Objective: Send + Sync + std::fmt::Debug {
    /// Checks the objective against the run (its modalities and batch size) before any step,
    /// and resolves modality names (an anchor) to positions.
    fn bind(&mut self, _run: &RunShape) -> Result<()> {
        Ok(())
    }

    /// Whether the model carries the fusion transformer and batches carry two augmented views
    /// of every modality (CoMM).
    fn fuses(&self) -> bool {
        false
    }

    /// The loss of one batch, in the graph. `rng` is the step's seeded stream (Symile draws its
    /// negatives from it).
    fn loss(&self, batch: &ObjectiveBatch<'_>, rng: &mut ChaCha8Rng) -> ObjectiveLoss;
}

/// What an objective is checked against: the run's modalities and batch.
#[derive(Debug, Clone, PartialEq)]
pub struct RunShape {
    /// Modality names in run order.
    pub modalities: Vec<String>,
    /// Batch size N.
    pub batch_size: usize,
    /// The modality kept at every second sample, if any.
    pub downsampled: Option<String>,
}

/// The loss of one batch and the value of any transport term inside it.
pub struct ObjectiveLoss {
    /// The scalar loss `[1]`, in the graph.
    pub loss: Tensor<1>,
    /// Value of an OT term included in `loss` (Pairwise-OT), else 0; logged as `ot`.
    pub ot: f64,
}

impl ObjectiveLoss {
    /// A loss with no OT term.
    pub fn new(loss: Tensor<1>) -> Self {
        ObjectiveLoss { loss, ot: 0.0 }
    }
}

/// One batch as the objectives see it: the model, the inputs, the logit scale, and the
/// embeddings, computed once on first use and shared with the GW term.
pub struct ObjectiveBatch<'a> {
    /// All learnable parameters (encoders, fusion head).
    pub model: &'a Model,
    /// The batch's input tensors, row positions and (CoMM) augmented views.
    pub inputs: &'a BatchTensors,
    /// Modality specs in run order.
    pub specs: &'a [ModalitySpec],
    /// The configured temperature (CoMM's NT-Xent uses it fixed).
    pub temperature: f64,
    /// `ln(1 / temperature)` (tracked where it is learned) and the largest logit scale.
    log_scale: (Tensor<1>, f64),
    scale: OnceCell<Tensor<2>>,
    embeddings: OnceCell<Vec<Tensor<2>>>,
    normalised: OnceCell<Vec<Tensor<2>>>,
}

impl<'a> ObjectiveBatch<'a> {
    /// A batch view with the logit scale `exp(min(log_scale, ln max_logit_scale))`; nothing is
    /// computed until asked for.
    pub fn new(
        model: &'a Model,
        inputs: &'a BatchTensors,
        specs: &'a [ModalitySpec],
        (log_scale, max_logit_scale): (Tensor<1>, f64),
        temperature: f64,
    ) -> Self {
        ObjectiveBatch {
            model,
            inputs,
            specs,
            temperature,
            log_scale: (log_scale, max_logit_scale),
            scale: OnceCell::new(),
            embeddings: OnceCell::new(),
            normalised: OnceCell::new(),
        }
    }

    /// The logit scale as `[1, 1]` ([`clamped_scale`]), computed once on first use: an
    /// objective that does not read it (CoMM) leaves no nodes in the autodiff graph that its
    /// backward pass would not consume.
    pub fn scale(&self) -> Tensor<2> {
        self.scale
            .get_or_init(|| clamped_scale(self.log_scale.0.clone(), self.log_scale.1))
            .clone()
    }

    /// Each modality's embeddings of its rows (`model.embed`), computed once.
    pub fn embeddings(&self) -> &[Tensor<2>] {
        self.embeddings
            .get_or_init(|| self.model.embed(&self.inputs.x, self.specs))
    }

    /// [`ObjectiveBatch::embeddings`] with unit rows, computed once.
    pub fn normalised(&self) -> &[Tensor<2>] {
        self.normalised.get_or_init(|| {
            self.embeddings()
                .iter()
                .cloned()
                .map(l2_normalise)
                .collect()
        })
    }

    /// [`ObjectiveBatch::normalised`], handing each modality's unit-row embeddings to `ready`
    /// as soon as they exist ([`Model::embed_each`]; all at once when already computed).
    pub fn normalised_each(&self, mut ready: impl FnMut(usize, &Tensor<2>)) -> &[Tensor<2>] {
        if let Some(n) = self.normalised.get() {
            n.iter().enumerate().for_each(|(m, z)| ready(m, z));
            return n;
        }
        let mut normed = Vec::new();
        let mut hand = |m: usize, z: &Tensor<2>| {
            let zn = l2_normalise(z.clone());
            ready(m, &zn);
            normed.push(zn);
        };
        match self.embeddings.get() {
            Some(e) => e.iter().enumerate().for_each(|(m, z)| hand(m, z)),
            None => {
                let e = self.model.embed_each(&self.inputs.x, self.specs, hand);
                self.embeddings.get_or_init(|| e);
            }
        }
        self.normalised.get_or_init(|| normed)
    }

    /// Every pair `a < b` of modalities as the normalised embeddings of their common rows.
    pub fn pairs(&self) -> Vec<(Tensor<2>, Tensor<2>)> {
        let normed = self.normalised();
        let rows = &self.inputs.rows;
        let mut out = Vec::new();
        for a in 0..normed.len() {
            for b in a + 1..normed.len() {
                let idx = common_rows(&[&rows[a], &rows[b]]);
                out.push((
                    select_rows(&normed[a], &idx[0], rows[a].len()),
                    select_rows(&normed[b], &idx[1], rows[b].len()),
                ));
            }
        }
        out
    }

    /// Every modality's embeddings (normalised or raw) of the rows common to all modalities.
    pub fn joint(&self, normalised: bool) -> Vec<Tensor<2>> {
        let z = if normalised {
            self.normalised()
        } else {
            self.embeddings()
        };
        let rows = &self.inputs.rows;
        let refs: Vec<&Vec<usize>> = rows.iter().collect();
        let idx = common_rows(&refs);
        (0..z.len())
            .map(|k| select_rows(&z[k], &idx[k], rows[k].len()))
            .collect()
    }
}

/// The rows `idx` of `z` (`z` itself when `idx` is all `full` rows in order).
fn select_rows(z: &Tensor<2>, idx: &[usize], full: usize) -> Tensor<2> {
    if idx.len() == full && idx.iter().enumerate().all(|(i, &j)| i == j) {
        return z.clone();
    }
    let v: Vec<i64> = idx.iter().map(|&i| i as i64).collect();
    let t = Tensor::<1, Int>::from_data(TensorData::new(v, [idx.len()]), &z.device());
    z.clone().select(0, t)
}

/// One registered objective: its name (also the name of its config section), aliases, and
/// a constructor from that section.
#[derive(Debug, Clone, Copy)]
pub struct ObjectiveEntry {
    /// Method name, e.g. `pairwise`; `[objective.<name>]` holds its options.
    pub name: &'static str,
    /// Other accepted names (`cmc`, `otlc`).
    pub aliases: &'static [&'static str],
    /// Parses and range-checks the options (absent section: defaults) into an objective.
    pub build: fn(Option<&toml::Value>) -> Result<Box<dyn Objective>>,
}

/// The objectives shipped with the crate.
pub const BUILTIN: [ObjectiveEntry; 6] = [
    pairwise::ENTRY,
    symile::ENTRY,
    gram::ENTRY,
    triangle::ENTRY,
    comm::ENTRY,
    pairwise_ot::ENTRY,
];

/// Objectives by name.
#[derive(Debug, Clone)]
pub struct Registry {
    entries: Vec<ObjectiveEntry>,
}

/// A method name resolved: the objective and whether `+gw` adds the structural term.
#[derive(Debug, Clone, Copy)]
pub struct Method<'a> {
    /// The objective.
    pub entry: &'a ObjectiveEntry,
    /// `+gw` (or `unioma`).
    pub gw: bool,
}

impl Registry {
    /// The [`BUILTIN`] objectives.
    pub fn builtin() -> Self {
        Registry {
            entries: BUILTIN.to_vec(),
        }
    }

    /// This registry with `entry` added (or replacing the entry of the same name).
    pub fn with(mut self, entry: ObjectiveEntry) -> Self {
        self.entries.retain(|e| e.name != entry.name);
        self.entries.push(entry);
        self
    }

    /// The entry called `name` (or with that alias), case-insensitively.
    pub fn get(&self, name: &str) -> Option<&ObjectiveEntry> {
        let name = name.trim().to_ascii_lowercase();
        self.entries
            .iter()
            .find(|e| e.name == name || e.aliases.contains(&name.as_str()))
    }

    /// Registered names.
    pub fn names(&self) -> Vec<&'static str> {
        self.entries.iter().map(|e| e.name).collect()
    }

    /// Resolves a method name: an objective, optionally with `+gw`; `unioma` is
    /// `pairwise+gw`.
    pub fn method(&self, name: &str) -> Result<Method<'_>> {
        let lower = name.trim().to_ascii_lowercase();
        let (base, gw) = match lower.as_str() {
            "unioma" => ("pairwise", true),
            s => match s.strip_suffix("+gw") {
                Some(b) => (b, true),
                None => (s, false),
            },
        };
        let entry = self.get(base).ok_or_else(|| {
            TrainError::invalid(
                "objective.name",
                format!(
                    "unknown objective `{name}`; known: {}, each optionally with +gw; unioma = pairwise+gw",
                    self.names().join(", ")
                ),
            )
        })?;
        Ok(Method { entry, gw })
    }
}

/// Parses an objective's section `[objective.<name>]` into its options (defaults when
/// absent); errors name the section and the key.
pub fn section<T: DeserializeOwned + Default>(
    name: &str,
    value: Option<&toml::Value>,
) -> Result<T> {
    match value {
        None => Ok(T::default()),
        Some(v) => T::deserialize(v.clone()).map_err(|e| TrainError::Config {
            origin: format!("[objective.{name}]"),
            message: e.message().to_string(),
        }),
    }
}

/// The position of the anchor modality `anchor` (absent: the first) among the run's.
pub(crate) fn anchor_index(objective: &str, anchor: Option<&str>, run: &RunShape) -> Result<usize> {
    match anchor {
        None => Ok(0),
        Some(a) => run.modalities.iter().position(|m| m == a).ok_or_else(|| {
            TrainError::invalid(
                &format!("objective.{objective}.anchor"),
                format!(
                    "`{a}` is not one of the run's modalities ({})",
                    run.modalities.join(", ")
                ),
            )
        }),
    }
}

/// The anchor's embeddings and the others', in run order.
pub(crate) fn split_anchor(zs: Vec<Tensor<2>>, anchor: usize) -> (Tensor<2>, Vec<Tensor<2>>) {
    let a = zs[anchor].clone();
    let others = zs
        .into_iter()
        .enumerate()
        .filter(|(k, _)| *k != anchor)
        .map(|(_, z)| z)
        .collect();
    (a, others)
}

/// Checks `0 <= smoothing < 1`.
pub(crate) fn check_smoothing(objective: &str, smoothing: f64) -> Result<()> {
    if (0.0..1.0).contains(&smoothing) {
        Ok(())
    } else {
        Err(TrainError::invalid(
            &format!("objective.{objective}.label_smoothing"),
            format!("must be in [0, 1), got {smoothing}"),
        ))
    }
}

/// Checks that `v` is finite and > 0.
pub(crate) fn check_positive(key: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(TrainError::invalid(
            key,
            format!("must be finite and > 0, got {v}"),
        ))
    }
}

/// Rows scaled to unit L2 norm (zero rows stay zero).
pub fn l2_normalise(z: Tensor<2>) -> Tensor<2> {
    let norm = z.clone().square().sum_dim(1).sqrt().clamp_min(1e-12);
    z / norm
}

/// Mean over rows of the cross-entropy of `softmax(logits)` against `target[i]`, with label
/// smoothing `smoothing` (PyTorch's convention: `(1 - s) onehot + s / K`).
///
/// Computed as `mean_i [lse_i - (1 - s) L[i, t_i] - (s / K) sum_j L[i, j]]` on logits shifted by
/// their row maximum: no dense target matrix to build and upload.
pub fn cross_entropy(logits: Tensor<2>, target: &[usize], smoothing: f64) -> Tensor<1> {
    let [n, k] = logits.dims();
    debug_assert_eq!(target.len(), n);
    summed_cross_entropy(
        logits,
        1,
        |l| picked(l, target.iter().copied()),
        smoothing,
        k,
    ) / n as f64
}

/// The smoothed cross-entropy summed over the rows (`dim` 1) or the columns (`dim` 0) of
/// `logits`, with `picked` the sum of the targets' entries of a matrix shaped like `logits`.
///
/// The logits are shifted by their detached maximum along `dim` first: the shift cancels in
/// the loss and its gradient, and the log-sum-exp and the picked entries are then both small
/// near the optimum, so their difference keeps f32 precision (unshifted, a loss of 2.5e-4
/// from logits of size 10 lost three digits).
fn summed_cross_entropy(
    logits: Tensor<2>,
    dim: usize,
    picked: impl FnOnce(Tensor<2>) -> Tensor<1>,
    smoothing: f64,
    k: usize,
) -> Tensor<1> {
    let m = logits.clone().detach().max_dim(dim);
    let shifted = logits - m;
    let lse = shifted.clone().exp().sum_dim(dim).log().sum();
    let hard = lse - picked(shifted.clone()).mul_scalar(1.0 - smoothing);
    if smoothing == 0.0 {
        hard
    } else {
        hard - shifted.sum().mul_scalar(smoothing / k as f64)
    }
}

/// The sum over rows `i` of `logits[i, target[i]]`.
fn picked(logits: Tensor<2>, target: impl IntoIterator<Item = usize>) -> Tensor<1> {
    let idx: Vec<i64> = target.into_iter().map(|t| t as i64).collect();
    let n = idx.len();
    let idx = Tensor::<2, Int>::from_data(TensorData::new(idx, [n, 1]), &logits.device());
    logits.gather(1, idx).sum()
}

/// The sum of the entries `(i, i)` over the rows (the matrix has at least as many columns).
fn trace(logits: Tensor<2>) -> Tensor<1> {
    let n = logits.dims()[0];
    picked(logits, 0..n)
}

/// [`cross_entropy`] with the target on the diagonal (`CE(L)` of `docs/objectives.md`).
pub fn cross_entropy_diag(logits: Tensor<2>, smoothing: f64) -> Tensor<1> {
    let [n, k] = logits.dims();
    summed_cross_entropy(logits, 1, trace, smoothing, k) / n as f64
}

/// `[CE(L) + CE(Lᵀ)] / 2`: the symmetric loss of CLIP, GRAM and TRIANGLE (rows as anchors,
/// then columns).
///
/// The columns' direction reduces along dim 0 instead of transposing the logits.
pub fn symmetric_cross_entropy(logits: Tensor<2>, smoothing: f64) -> Tensor<1> {
    let [n, k] = logits.dims();
    debug_assert_eq!(n, k, "the symmetric loss pairs row i with column i");
    let rows = summed_cross_entropy(logits.clone(), 1, trace, smoothing, k);
    let cols = summed_cross_entropy(logits, 0, trace, smoothing, n);
    (rows + cols) / (2 * n) as f64
}

/// A learnable log-scale clamped at `max` when read: `exp(min(log_scale, ln max))`, as `[1, 1]`
/// for broadcasting against a logit matrix.
pub fn clamped_scale(log_scale: Tensor<1>, max: f64) -> Tensor<2> {
    log_scale.clamp_max(max.ln()).exp().reshape([1, 1])
}

#[cfg(test)]
pub(crate) mod fixtures {
    use burn::tensor::{DType, Device, Tensor, TensorData};

    use crate::config::ComputeDevice;

    pub fn device() -> Device {
        crate::device::test_device()
    }

    /// A vector modality of `dim` features.
    pub fn vector(name: &str, dim: usize) -> unioma_data::ModalitySpec {
        unioma_data::ModalitySpec {
            name: name.into(),
            kind: unioma_data::ModalityKind::Vector,
            shape: vec![dim],
            missing: false,
        }
    }

    fn on_cpu() -> bool {
        crate::device::test_choice() == ComputeDevice::Cpu
    }

    /// On the CPU tests run in f64, so that reference values compare to 1e-6; GPU backends
    /// (wgpu has no f64 on most adapters) run them in f32.
    pub fn mat(rows: [[f64; 3]; 3]) -> Tensor<2> {
        let v: Vec<f64> = rows.iter().flatten().copied().collect();
        let dtype = if on_cpu() { DType::F64 } else { DType::F32 };
        let t = Tensor::from_data(TensorData::new(v, [3, 3]), (&device(), dtype));
        super::l2_normalise(t)
    }

    /// The reference inputs A, B, C of `docs/objectives.md` (L2-normalised rows).
    pub fn abc() -> [Tensor<2>; 3] {
        [
            mat([[1.0, 0.2, -0.3], [0.1, 0.9, 0.4], [-0.5, 0.3, 0.8]]),
            mat([[0.9, 0.1, -0.2], [0.3, 1.0, 0.2], [-0.4, 0.1, 1.0]]),
            mat([[1.1, -0.1, 0.0], [0.0, 0.8, 0.5], [-0.3, 0.4, 0.9]]),
        ]
    }

    pub fn scalar(t: Tensor<1>) -> f64 {
        super::values(t)[0]
    }

    /// `got` within `rel` of `want`; in f32 (GPU test devices) within 1e-4 at the least:
    /// the reference values go through exp, log and sums of 3-9 terms, each rounding at
    /// about 6e-8.
    pub fn close(got: f64, want: f64, rel: f64) {
        let rel = if on_cpu() { rel } else { rel.max(1e-4) };
        assert!(
            (got - want).abs() <= rel * want.abs().max(1e-6),
            "got {got}, want {want}"
        );
    }
}
