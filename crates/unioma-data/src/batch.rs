//! Batches of paired samples, seeded; optionally one modality downsampled to every second
//! sample (the asynchronous-sensor ablation).

use std::collections::BTreeMap;

use ndarray::{ArrayD, Axis};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{DataError, Result};
use crate::store::{Split, TargetData};

/// One batch: rows `indices` of the split.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// Split rows in this batch.
    pub indices: Vec<usize>,
    /// Modality tensors; a downsampled modality has only the rows in `rows`.
    pub modalities: BTreeMap<String, ArrayD<f32>>,
    /// For each modality, the batch positions its rows belong to (all of them unless
    /// downsampled).
    pub rows: BTreeMap<String, Vec<usize>>,
    /// Targets of all batch rows.
    pub targets: BTreeMap<String, TargetData>,
}

/// Shuffled batches over a split.
pub fn batches(
    split: &Split,
    batch_size: usize,
    seed: u64,
    downsample: Option<&str>,
) -> Result<Vec<Batch>> {
    if batch_size == 0 {
        return Err(DataError::InvalidOption {
            name: "batch_size",
            reason: "must be at least 1".into(),
        });
    }
    if let Some(m) = downsample {
        if !split.modalities.contains_key(m) {
            return Err(DataError::Unknown {
                what: "modality",
                name: m.to_string(),
                known: split
                    .modalities
                    .keys()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
    }
    let mut order: Vec<usize> = (0..split.n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    Ok(order
        .chunks(batch_size)
        .map(|idx| {
            let all: Vec<usize> = (0..idx.len()).collect();
            let mut modalities = BTreeMap::new();
            let mut rows = BTreeMap::new();
            for (name, t) in &split.modalities {
                let keep: Vec<usize> = if Some(name.as_str()) == downsample {
                    all.iter().copied().step_by(2).collect()
                } else {
                    all.clone()
                };
                let src: Vec<usize> = keep.iter().map(|&p| idx[p]).collect();
                modalities.insert(name.clone(), t.select(Axis(0), &src));
                rows.insert(name.clone(), keep);
            }
            let targets = split
                .targets
                .iter()
                .map(|(k, t)| (k.clone(), t.select(idx)))
                .collect();
            Batch {
                indices: idx.to_vec(),
                modalities,
                rows,
                targets,
            }
        })
        .collect())
}
