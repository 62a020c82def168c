//! TRIANGLE (three modalities): contrastive loss on the area of the triangle of the anchor and
//! the two other embeddings, without the square root (as the reference training code).

use burn::tensor::Tensor;

use super::gram::row_dots;
use super::symmetric_cross_entropy;

/// `area_ij = (|u|² |w|² - (u·w)²) / 2` with `u = t_i - v_j`, `w = t_i - a_j`, for unit rows,
/// in the O(N² d) form.
pub fn areas(t: &Tensor<2>, v: &Tensor<2>, a: &Tensor<2>) -> Tensor<2> {
    let tv = t.clone().matmul(v.clone().transpose());
    let ta = t.clone().matmul(a.clone().transpose());
    let va = row_dots(v, a);
    let uu = tv.clone().mul_scalar(-2.0) + 2.0;
    let ww = ta.clone().mul_scalar(-2.0) + 2.0;
    let uw = (tv + ta).neg() + va + 1.0;
    (uu * ww - uw.square()) / 2.0
}

/// `[CE(-area s, smoothing) + CE(-areaᵀ s, smoothing)] / 2`, `s = 1 / tau` as `[1, 1]`.
pub fn triangle(
    t: &Tensor<2>,
    v: &Tensor<2>,
    a: &Tensor<2>,
    scale: Tensor<2>,
    smoothing: f64,
) -> Tensor<1> {
    let logits = areas(t, v, a).neg() * scale;
    symmetric_cross_entropy(logits, smoothing)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objectives::constant;
    use crate::objectives::fixtures::{abc, close, scalar};

    #[test]
    fn reference_value() {
        let [a, b, c] = abc();
        let s = constant(vec![1.0 / 0.07], [1, 1], &a);
        close(scalar(triangle(&a, &b, &c, s, 0.1)), 0.674751, 1e-5);
    }
}
