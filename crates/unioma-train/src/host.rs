//! Values between the host and a burn device: a tensor's values read back as `f64`, and host
//! values uploaded as a constant tensor next to another.

use burn::tensor::{Tensor, TensorData};

/// The values of a tensor as f64, row-major.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f64>()
        .try_into_vec::<f64>()
        .expect("float data converts to f64")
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
