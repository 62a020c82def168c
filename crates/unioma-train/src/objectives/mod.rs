//! Contrastive objectives on batches of embeddings, built in burn's autograd graph. Formulas
//! and reference values: `objectives.md` of the spec.
//!
//! Every function takes the embeddings of the samples present in all its modalities (the
//! trainer pairs rows when a modality is downsampled) and returns a scalar tensor `[1]`.

pub mod comm;
pub mod gram;
pub mod pairwise;
pub mod pairwise_ot;
pub mod symile;
pub mod triangle;

use burn::tensor::{Tensor, TensorData};

/// Rows scaled to unit L2 norm (zero rows stay zero).
pub fn l2_normalise(z: Tensor<2>) -> Tensor<2> {
    let norm = z.clone().square().sum_dim(1).sqrt().clamp_min(1e-12);
    z / norm
}

/// Mean over rows of the cross-entropy of `softmax(logits)` against `target[i]`, with label
/// smoothing `smoothing` (PyTorch's convention: `(1 - s) onehot + s / K`).
pub fn cross_entropy(logits: Tensor<2>, target: &[usize], smoothing: f64) -> Tensor<1> {
    let [n, k] = logits.dims();
    debug_assert_eq!(target.len(), n);
    let mut y = vec![smoothing / k as f64; n * k];
    for (i, &t) in target.iter().enumerate() {
        y[i * k + t] += 1.0 - smoothing;
    }
    let y = constant(y, [n, k], &logits);
    let logp = burn::tensor::activation::log_softmax(logits, 1);
    (logp * y).sum().neg() / n as f64
}

/// [`cross_entropy`] with the target on the diagonal (`CE(L)` of the spec).
pub fn cross_entropy_diag(logits: Tensor<2>, smoothing: f64) -> Tensor<1> {
    let n = logits.dims()[0];
    let target: Vec<usize> = (0..n).collect();
    cross_entropy(logits, &target, smoothing)
}

/// The values of a tensor as f64, row-major.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f64>()
        .try_into_vec::<f64>()
        .expect("float data converts to f64")
}

/// `[CE(L) + CE(Lᵀ)] / 2`: the symmetric loss of CLIP, GRAM and TRIANGLE (rows as anchors,
/// then columns).
pub fn symmetric_cross_entropy(logits: Tensor<2>, smoothing: f64) -> Tensor<1> {
    (cross_entropy_diag(logits.clone(), smoothing)
        + cross_entropy_diag(logits.transpose(), smoothing))
        / 2.0
}

/// A constant tensor with the device and float type of `like`.
pub fn constant<const D: usize, const E: usize>(
    values: Vec<f64>,
    shape: [usize; D],
    like: &Tensor<E>,
) -> Tensor<D> {
    Tensor::from_data(
        TensorData::new(values, shape),
        (&like.device(), like.dtype()),
    )
}

/// A learnable log-scale clamped at `max` when read: `exp(min(log_scale, ln max))`, as `[1, 1]`
/// for broadcasting against a logit matrix.
pub fn clamped_scale(log_scale: Tensor<1>, max: f64) -> Tensor<2> {
    log_scale.clamp_max(max.ln()).exp().reshape([1, 1])
}

#[cfg(test)]
pub(crate) mod fixtures {
    use burn::tensor::{DType, Device, Tensor, TensorData};

    pub fn device() -> Device {
        Device::flex()
    }

    /// Tests run in f64 so that reference values compare to 1e-6.
    pub fn mat(rows: [[f64; 3]; 3]) -> Tensor<2> {
        let v: Vec<f64> = rows.iter().flatten().copied().collect();
        let t = Tensor::from_data(TensorData::new(v, [3, 3]), (&device(), DType::F64));
        super::l2_normalise(t)
    }

    /// The spec's test inputs A, B, C (L2-normalised rows).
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

    pub fn close(got: f64, want: f64, rel: f64) {
        assert!(
            (got - want).abs() <= rel * want.abs().max(1e-6),
            "got {got}, want {want}"
        );
    }
}
