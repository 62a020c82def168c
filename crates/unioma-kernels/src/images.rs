//! Image features for the image RBF: average-pooled pixels, flattened. Standardise them with
//! [`crate::Standardizer`] fitted on the training split. (Features of a pretrained encoder
//! read from a local file are not implemented yet.)

use ndarray::{Array2, ArrayView4};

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
    check_finite("images", x.iter().copied(), x.shape())?;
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
