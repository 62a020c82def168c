//! Image features for the image RBF: average-pooled pixels, flattened, optionally passed
//! through a pretrained encoder read from a local safetensors file. Standardise the result
//! with [`crate::Standardizer`] fitted on the training split.

use std::path::Path;

use ndarray::{Array1, Array2, ArrayView2, ArrayView4};
use safetensors::{Dtype, SafeTensors};

use crate::error::{check_finite, KernelError, Result};

/// `(N, C, H, W)` images pooled by `factor` in both spatial axes (edges that do not fill a
/// block are dropped) and flattened to `(N, C·H/f·W/f)`.
pub fn pooled_pixels(x: ArrayView4<'_, f64>, factor: usize) -> Result<Array2<f64>> {
    let (n, c, h, w) = x.dim();
    if n == 0 || c == 0 || h == 0 || w == 0 {
        return Err(KernelError::Empty { name: "images" });
    }
    if factor == 0 || factor > h || factor > w {
        return Err(KernelError::InvalidOption {
            name: "factor",
            reason: format!(
                "must be in 1..={} for {h}×{w} images, got {factor}",
                h.min(w)
            ),
        });
    }
    check_finite("images", &x)?;
    let (ph, pw) = (h / factor, w / factor);
    let area = (factor * factor) as f64;
    let mut out = Array2::zeros((n, c * ph * pw));
    for i in 0..n {
        for ch in 0..c {
            for a in 0..ph {
                for b in 0..pw {
                    let mut s = 0.0;
                    for y in 0..factor {
                        for z in 0..factor {
                            s += x[[i, ch, a * factor + y, b * factor + z]];
                        }
                    }
                    out[[i, (ch * ph + a) * pw + b]] = s / area;
                }
            }
        }
    }
    Ok(out)
}

/// A pretrained multilayer perceptron encoder from a local safetensors file: tensors
/// `layers.{i}.weight` (out × in) and `layers.{i}.bias` (out) for `i = 0, 1, ...`, float32 or
/// float64, with ReLU between layers (none after the last). Export one from PyTorch with
/// `safetensors.torch.save_file({f"layers.{i}.{p}": ...})`. Nothing is downloaded.
#[derive(Debug, Clone, PartialEq)]
pub struct MlpEncoder {
    layers: Vec<(Array2<f64>, Array1<f64>)>,
}

impl MlpEncoder {
    /// Reads and checks an encoder file.
    pub fn load(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| KernelError::Encoder {
            source_name: name.clone(),
            reason: format!("cannot read ({e})"),
        })?;
        Self::from_bytes(&bytes, &name)
    }

    /// Parses safetensors bytes; `source_name` names them in errors.
    pub fn from_bytes(bytes: &[u8], source_name: &str) -> Result<Self> {
        let err = |reason: String| KernelError::Encoder {
            source_name: source_name.to_string(),
            reason,
        };
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| err(format!("not a safetensors file ({e})")))?;
        let read = |tensor: &str, rank: usize| -> Result<(Vec<usize>, Vec<f64>)> {
            let view = st
                .tensor(tensor)
                .map_err(|_| err(format!("has no tensor '{tensor}'")))?;
            let shape = view.shape().to_vec();
            if shape.len() != rank {
                return Err(err(format!(
                    "tensor '{tensor}' has rank {}, expected {rank}",
                    shape.len()
                )));
            }
            let data = view.data();
            let values: Vec<f64> = match view.dtype() {
                Dtype::F32 => data
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
                    .collect(),
                Dtype::F64 => data
                    .chunks_exact(8)
                    .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
                    .collect(),
                other => {
                    return Err(err(format!(
                        "tensor '{tensor}' has dtype {other:?}; expected F32 or F64"
                    )))
                }
            };
            if let Some(v) = values.iter().find(|v| !v.is_finite()) {
                return Err(err(format!("tensor '{tensor}' has a non-finite value {v}")));
            }
            Ok((shape, values))
        };
        let mut layers: Vec<(Array2<f64>, Array1<f64>)> = Vec::new();
        while st
            .names()
            .iter()
            .any(|n| *n == format!("layers.{}.weight", layers.len()))
        {
            let i = layers.len();
            let (ws, w) = read(&format!("layers.{i}.weight"), 2)?;
            let (bs, b) = read(&format!("layers.{i}.bias"), 1)?;
            if bs[0] != ws[0] {
                return Err(err(format!(
                    "layers.{i}.bias has {} entries for {} outputs",
                    bs[0], ws[0]
                )));
            }
            if let Some((prev, _)) = layers.last() {
                if prev.nrows() != ws[1] {
                    return Err(err(format!(
                        "layers.{i}.weight takes {} inputs but layer {} gives {}",
                        ws[1],
                        i - 1,
                        prev.nrows()
                    )));
                }
            }
            layers.push((
                Array2::from_shape_vec((ws[0], ws[1]), w).expect("checked shape"),
                Array1::from_vec(b),
            ));
        }
        if layers.is_empty() {
            return Err(err("has no tensor 'layers.0.weight'".into()));
        }
        Ok(MlpEncoder { layers })
    }

    /// Width of the input features.
    pub fn input_dim(&self) -> usize {
        self.layers[0].0.ncols()
    }

    /// Width of the output features.
    pub fn output_dim(&self) -> usize {
        self.layers.last().expect("at least one layer").0.nrows()
    }

    /// Encodes rows of `x` (N × input_dim).
    pub fn encode(&self, x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        if x.ncols() != self.input_dim() {
            return Err(KernelError::Shape {
                name: "encoder input",
                got: x.shape().to_vec(),
                expected: format!("(N, {}) for this encoder", self.input_dim()),
            });
        }
        check_finite("encoder input", &x)?;
        let mut h = x.to_owned();
        for (k, (w, b)) in self.layers.iter().enumerate() {
            h = h.dot(&w.t()) + b;
            if k + 1 < self.layers.len() {
                h.mapv_inplace(|v| v.max(0.0));
            }
        }
        Ok(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{array, Array4};
    use safetensors::tensor::TensorView;

    fn file(tensors: &[(&str, Vec<usize>, Vec<f32>)]) -> Vec<u8> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
            .iter()
            .map(|(n, s, v)| {
                (
                    n.to_string(),
                    s.clone(),
                    v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                )
            })
            .collect();
        let views: Vec<(String, TensorView)> = bytes
            .iter()
            .map(|(n, s, b)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, None).unwrap()
    }

    #[test]
    fn pooling_by_hand() {
        let x = Array4::from_shape_fn((1, 1, 2, 4), |(_, _, i, j)| (i * 4 + j) as f64);
        let f = pooled_pixels(x.view(), 2).unwrap();
        assert_eq!(f, array![[2.5, 4.5]]);
        assert!(pooled_pixels(x.view(), 3).is_err());
    }

    #[test]
    fn encoder_forward_and_errors() {
        let good = file(&[
            (
                "layers.0.weight",
                vec![2, 3],
                vec![1.0, 0.0, -1.0, 0.5, 0.5, 0.5],
            ),
            ("layers.0.bias", vec![2], vec![0.0, -1.0]),
            ("layers.1.weight", vec![1, 2], vec![2.0, 3.0]),
            ("layers.1.bias", vec![1], vec![0.5]),
        ]);
        let enc = MlpEncoder::from_bytes(&good, "enc.safetensors").unwrap();
        assert_eq!((enc.input_dim(), enc.output_dim()), (3, 1));
        // h = relu([1 - 3, 0.5 * 6 - 1]) = [0, 2]; out = 2*0 + 3*2 + 0.5.
        let out = enc.encode(array![[1.0, 2.0, 3.0]].view()).unwrap();
        assert_eq!(out, array![[6.5]]);
        assert!(matches!(
            enc.encode(array![[1.0, 2.0]].view()),
            Err(KernelError::Shape { .. })
        ));
        let bad_chain = file(&[
            ("layers.0.weight", vec![2, 3], vec![0.0; 6]),
            ("layers.0.bias", vec![2], vec![0.0; 2]),
            ("layers.1.weight", vec![1, 4], vec![0.0; 4]),
            ("layers.1.bias", vec![1], vec![0.0]),
        ]);
        let e = MlpEncoder::from_bytes(&bad_chain, "enc.safetensors").unwrap_err();
        assert!(
            e.to_string().contains("enc.safetensors") && e.to_string().contains("layers.1.weight"),
            "{e}"
        );
        let no_bias = file(&[("layers.0.weight", vec![2, 3], vec![0.0; 6])]);
        assert!(MlpEncoder::from_bytes(&no_bias, "x")
            .unwrap_err()
            .to_string()
            .contains("layers.0.bias"));
        assert!(MlpEncoder::from_bytes(b"garbage", "x")
            .unwrap_err()
            .to_string()
            .contains("not a safetensors"));
        assert!(MlpEncoder::from_bytes(&good[..good.len() - 4], "x").is_err());
        let empty = file(&[("other", vec![1], vec![0.0])]);
        assert!(MlpEncoder::from_bytes(&empty, "x")
            .unwrap_err()
            .to_string()
            .contains("layers.0.weight"));
    }
}
