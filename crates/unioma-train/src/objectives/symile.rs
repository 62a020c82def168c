//! Symile: contrastive loss on the multilinear inner product `MIP(x, y, z, ...) = sum_k x_k y_k
//! z_k ...`, one anchor at a time.

use burn::tensor::Tensor;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    cross_entropy, cross_entropy_diag, section, Objective, ObjectiveBatch, ObjectiveEntry,
    ObjectiveLoss, RunShape,
};
use crate::error::{Result, TrainError};

/// Which negatives each anchor sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Negatives {
    /// One random negative tuple per column (O(N) per anchor).
    #[default]
    N,
    /// All `N^(M-1)` tuples per anchor.
    NSquared,
}

/// `[objective.symile]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SymileConfig {
    /// `n` or `n_squared`.
    pub negatives: Negatives,
    /// L2-normalise the embeddings before the multilinear product.
    pub normalise: bool,
}

impl Default for SymileConfig {
    fn default() -> Self {
        SymileConfig {
            negatives: Negatives::N,
            normalise: true,
        }
    }
}

/// Largest number of logits per anchor with `n_squared` negatives.
pub const MAX_LOGITS: u64 = 1 << 22;

/// The Symile objective.
#[derive(Debug, Clone, Copy)]
pub struct Symile(pub SymileConfig);

impl Objective for Symile {
    fn bind(&mut self, run: &RunShape) -> Result<()> {
        let (n, m) = (run.batch_size as f64, run.modalities.len());
        if self.0.negatives == Negatives::NSquared && n.powi(m as i32) > MAX_LOGITS as f64 {
            return Err(TrainError::invalid(
                "objective.symile.negatives",
                format!("n_squared needs N^M = {n}^{m} logits per anchor, above 2^22; use `n` or a smaller batch"),
            ));
        }
        Ok(())
    }

    fn loss(&self, batch: &ObjectiveBatch<'_>, rng: &mut ChaCha8Rng) -> ObjectiveLoss {
        let zs = batch.joint(self.0.normalise);
        let scale = batch.scale();
        ObjectiveLoss::new(match self.0.negatives {
            Negatives::NSquared => symile_n_squared(&zs, scale).expect("size checked in bind"),
            Negatives::N => {
                let perms = permutations(zs.len(), zs[0].dims()[0], rng);
                symile_n(&zs, scale, &perms)
            }
        })
    }
}

/// One random permutation of `0..n` per anchor and modality (`m x m` of them), in the order
/// the trainer has always drawn them.
pub fn permutations(m: usize, n: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<Vec<usize>>> {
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

fn build(s: Option<&toml::Value>) -> Result<Box<dyn Objective>> {
    Ok(Box::new(Symile(section("symile", s)?)))
}

/// Registry entry.
pub const ENTRY: ObjectiveEntry = ObjectiveEntry {
    name: "symile",
    aliases: &[],
    build,
};

/// Multilinear inner product of row `i` of every modality: `(N,)` as `(N, 1)`.
pub fn mip(zs: &[Tensor<2>]) -> Tensor<2> {
    let prod = zs
        .iter()
        .cloned()
        .reduce(|a, b| a * b)
        .expect("at least one modality");
    prod.sum_dim(1)
}

/// Symile with one random negative tuple per column: for anchor `a`, the other modalities are
/// permuted by `perms[a][b]` (one permutation per anchor and other modality; identity entries
/// allowed), the diagonal is replaced by the positive MIP. Mean over anchors.
pub fn symile_n(zs: &[Tensor<2>], scale: Tensor<2>, perms: &[Vec<Vec<usize>>]) -> Tensor<1> {
    let m = zs.len();
    let n = zs[0].dims()[0];
    let device = zs[0].device();
    let positive = mip(zs); // (N, 1)
    let mut total: Option<Tensor<1>> = None;
    for a in 0..m {
        let mut others: Option<Tensor<2>> = None;
        for (b, z) in zs.iter().enumerate() {
            if b == a {
                continue;
            }
            let idx: Vec<i64> = perms[a][b].iter().map(|&i| i as i64).collect();
            let idx = Tensor::<1, burn::tensor::Int>::from_data(
                burn::tensor::TensorData::new(idx, [n]),
                &device,
            );
            let zb = z.clone().select(0, idx);
            others = Some(match others {
                None => zb,
                Some(o) => o * zb,
            });
        }
        let logits = zs[a].clone().matmul(others.expect("M >= 2").transpose());
        // Diagonal replaced by the positive MIP.
        let eye = super::constant(eye_values(n), [n, n], &logits);
        let logits = logits * (eye.clone().neg() + 1.0) + eye * positive.clone();
        let l = cross_entropy_diag(logits * scale.clone(), 0.0);
        total = Some(match total {
            None => l,
            Some(t) => t + l,
        });
    }
    total.expect("M >= 2") / m as f64
}

/// Symile with all `N^(M-1)` negative tuples per anchor (`n_squared`). Refuses more than
/// [`MAX_LOGITS`] logits per anchor.
pub fn symile_n_squared(zs: &[Tensor<2>], scale: Tensor<2>) -> Option<Tensor<1>> {
    let m = zs.len();
    let [n, d] = zs[0].dims();
    if (n as f64).powi(m as i32 - 1) * n as f64 > MAX_LOGITS as f64 {
        return None;
    }
    let mut total: Option<Tensor<1>> = None;
    for a in 0..m {
        // Rows of `combos` enumerate (j_b1, j_b2, ...) with the first other modality slowest.
        let mut combos: Option<Tensor<2>> = None;
        let mut stride = 0usize; // index of the all-i tuple for i = 1
        for (b, z) in zs.iter().enumerate() {
            if b == a {
                continue;
            }
            combos = Some(match combos {
                None => {
                    stride = 1;
                    z.clone()
                }
                Some(c) => {
                    let k = c.dims()[0];
                    stride = stride * n + 1;
                    (c.reshape([k, 1, d]) * z.clone().reshape([1, n, d])).reshape([k * n, d])
                }
            });
        }
        let logits = zs[a].clone().matmul(combos.expect("M >= 2").transpose()) * scale.clone();
        let target: Vec<usize> = (0..n).map(|i| i * stride).collect();
        let l = cross_entropy(logits, &target, 0.0);
        total = Some(match total {
            None => l,
            Some(t) => t + l,
        });
    }
    Some(total.expect("M >= 2") / m as f64)
}

pub(crate) fn eye_values(n: usize) -> Vec<f64> {
    let mut v = vec![0.0; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::constant;
    use crate::objectives::fixtures::{abc, close, scalar};

    #[test]
    fn reference_values() {
        let zs = abc();
        let s = constant(vec![1.0 / 0.07], [1, 1], &zs[0]);
        let m = crate::host::values(mip(&zs));
        close(m[0], 0.907379, 1e-5);
        let id: Vec<Vec<Vec<usize>>> = vec![vec![(0..3).collect(); 3]; 3];
        close(scalar(symile_n(&zs, s.clone(), &id)), 0.00881511, 1e-5);
        close(
            scalar(symile_n_squared(&zs, s.clone()).unwrap()),
            0.0338942,
            1e-5,
        );
        // Per anchor, as listed in docs/objectives.md.
        let want = [0.0333870, 0.0373166, 0.0309791];
        for (a, w) in want.iter().enumerate() {
            let mut order = zs.to_vec();
            order.swap(0, a);
            // With the anchor first the others keep their relative order for a = 0, 1, 2
            // only up to a swap, which leaves the set of negative tuples unchanged.
            let one = symile_anchor0(&order, s.clone());
            close(one, *w, 1e-5);
        }
    }

    fn symile_anchor0(zs: &[Tensor<2>], s: Tensor<2>) -> f64 {
        // The n_squared term of the first entry as the anchor, written out on its own.
        let [n, d] = zs[0].dims();
        let c = (zs[1].clone().reshape([n, 1, d]) * zs[2].clone().reshape([1, n, d]))
            .reshape([n * n, d]);
        let logits = zs[0].clone().matmul(c.transpose()) * s;
        let target: Vec<usize> = (0..n).map(|i| i * (n + 1)).collect();
        scalar(cross_entropy(logits, &target, 0.0))
    }
}
