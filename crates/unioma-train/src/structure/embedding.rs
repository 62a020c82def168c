//! The embedding kernel `K_z` of unit-row embeddings: the trainer's config choice mapped onto
//! [`unioma_kernels::embedding`], which holds the kernel and its gradient at a fixed plan.

use ndarray::{Array2, ArrayView2};
use unioma_kernels::embedding::{Kernel, UnitKernel};

use crate::config::EmbeddingKernel;

/// `K_z` of unit-row embeddings `zn` (the caller has L2-normalised the rows, as the trainer's
/// embeddings), on the host: RBF on `d² = max(2 - 2 zᵢ·zⱼ, 0)` with
/// `gamma = min(1 / median(d²), gamma_max)`, or `(1 + cos) / 2`.
///
/// ```
/// use ndarray::array;
/// use unioma_train::config::EmbeddingKernel;
/// use unioma_train::structure::embedding_kernel;
/// let z = array![[1.0, 0.0], [0.0, 1.0]];
/// let k = embedding_kernel(z.view(), EmbeddingKernel::Cosine, 16.0);
/// assert_eq!(k, array![[1.0, 0.5], [0.5, 1.0]]);
/// ```
pub fn embedding_kernel(
    zn: ArrayView2<'_, f64>,
    kernel: EmbeddingKernel,
    gamma_max: f64,
) -> Array2<f64> {
    unit_kernel(zn, kernel, gamma_max).into_kernel()
}

/// The kernel with what its gradient needs.
pub(super) fn unit_kernel(
    zn: ArrayView2<'_, f64>,
    kernel: EmbeddingKernel,
    gamma_max: f64,
) -> UnitKernel {
    UnitKernel::of(zn, kernel_of(kernel, gamma_max))
}

/// The kernels crate's description of the config's choice.
pub(super) fn kernel_of(kernel: EmbeddingKernel, gamma_max: f64) -> Kernel {
    match kernel {
        EmbeddingKernel::Rbf => Kernel::Rbf { gamma_max },
        EmbeddingKernel::Cosine => Kernel::Cosine,
    }
}
