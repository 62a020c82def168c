//! Convolutions as one row gather and one matrix product (im2col) on channels-last maps.
//!
//! Why: burn's flex backend computes a convolution's weight gradient as a 3-D convolution and
//! its input gradient as a transposed one, through im2col loops and layout copies; on the
//! default encoders that was about 80 % of the Pairwise step (BENCHMARKS.md, "Training step"). A
//! gather of patch rows (its backward: a scatter-add) and a GEMM map onto the backend's fast
//! paths on every device. The parameters stay in burn's `Conv1d` / `Conv2d` modules: same
//! layout, same initialisation, same checkpoints.
//!
//! Maps are 2-D tensors `(N * H * W, C)`: one row per sample and position, channels last.

use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Mutex, OnceLock};

use burn::nn::conv::{Conv1d, Conv2d};
use burn::nn::{PaddingConfig1d, PaddingConfig2d};
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Where a convolution reads: input size, kernel, stride, dilation, zero padding before each
/// axis, and which output positions to compute.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Geometry {
    /// Input height and width.
    pub input: [usize; 2],
    /// Kernel height and width.
    pub kernel: [usize; 2],
    /// Stride per axis.
    pub stride: [usize; 2],
    /// Dilation per axis.
    pub dilation: [usize; 2],
    /// Zero padding before (top, left).
    pub pad_before: [usize; 2],
    /// Output rows and columns to compute (a sub-range of the full output).
    pub out: [Range<usize>; 2],
}

impl Geometry {
    /// Output length of an axis of `input` with padding `before + after`.
    ///
    /// ```
    /// use unioma_train::conv::Geometry;
    /// assert_eq!(Geometry::out_len(32, 3, 2, 1, 2), 16);
    /// assert_eq!(Geometry::out_len(7, 3, 2, 1, 2), 4);
    /// assert_eq!(Geometry::out_len(9, 3, 1, 4, 8), 9);
    /// ```
    pub fn out_len(
        input: usize,
        kernel: usize,
        stride: usize,
        dilation: usize,
        pad: usize,
    ) -> usize {
        match (input + pad).checked_sub(dilation * (kernel - 1) + 1) {
            Some(room) => room / stride.max(1) + 1,
            None => 0,
        }
    }

    /// Output positions per sample.
    pub fn positions(&self) -> usize {
        self.out[0].len() * self.out[1].len()
    }

    /// The input row each (sample, output position, kernel tap) reads, in that order, for `n`
    /// samples; padding reads row `n * H * W` (a zero row appended to the map).
    ///
    /// ```
    /// use unioma_train::conv::Geometry;
    /// // 1-D, length 4, kernel 2, causal padding 1: output t reads t - 1 and t.
    /// let g = Geometry { input: [1, 4], kernel: [1, 2], stride: [1, 1], dilation: [1, 1],
    ///     pad_before: [0, 1], out: [0..1, 0..4] };
    /// assert_eq!(g.patch_rows(1), vec![4, 0, 0, 1, 1, 2, 2, 3]);
    /// assert_eq!(g.patch_rows(2)[8..], [8, 4, 4, 5, 5, 6, 6, 7]);
    /// ```
    pub fn patch_rows(&self, n: usize) -> Vec<i64> {
        let per_sample = self.patch_columns();
        let zero = (self.input[0] * self.input[1]) as i64;
        let mut idx = Vec::with_capacity(n * per_sample.len());
        for b in 0..n as i64 {
            idx.extend(per_sample.iter().map(|&i| {
                if i == zero {
                    n as i64 * zero
                } else {
                    b * zero + i
                }
            }));
        }
        idx
    }

    /// The position in one sample's map each (output position, kernel tap) reads, in that
    /// order; padding reads position `H * W`.
    pub fn patch_columns(&self) -> Vec<i64> {
        let [h, w] = self.input;
        let zero = (h * w) as i64;
        let taps = self.kernel[0] * self.kernel[1];
        let mut idx = Vec::with_capacity(self.positions() * taps);
        // Signed so that padding falls below zero.
        let at = |o: usize, k: usize, axis: usize| -> i64 {
            (o * self.stride[axis] + k * self.dilation[axis]) as i64 - self.pad_before[axis] as i64
        };
        for i in self.out[0].clone() {
            for j in self.out[1].clone() {
                for ky in 0..self.kernel[0] {
                    let r = at(i, ky, 0);
                    for kx in 0..self.kernel[1] {
                        let c = at(j, kx, 1);
                        let inside = (0..h as i64).contains(&r) && (0..w as i64).contains(&c);
                        idx.push(if inside { r * w as i64 + c } else { zero });
                    }
                }
            }
        }
        idx
    }
}

/// The convolution of `x` (`(N * H * W, C)`) with `weight` (`(C_out, C, kh, kw)`, burn's
/// layout) and `bias`, at the output positions of `g`: `(N * positions, C_out)`.
pub fn conv(
    x: Tensor<2>,
    n: usize,
    g: &Geometry,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
) -> Tensor<2> {
    let device = x.device();
    let c = x.dims()[1];
    let [c_out, c_in, kh, kw] = weight.dims();
    debug_assert_eq!((c_in, [kh, kw]), (c, g.kernel));
    let patches = if c == 1 {
        // One channel: gather single values along each sample's row (the backend's 2-D select
        // copies whole rows, which would be one value each here).
        let maps = x.reshape([n, g.input[0] * g.input[1]]);
        let idx = indices(g, None, &device);
        Tensor::cat(vec![maps, Tensor::zeros([n, 1], &device)], 1).select(1, idx)
    } else {
        let idx = indices(g, Some(n), &device);
        Tensor::cat(vec![x, Tensor::zeros([1, c], &device)], 0).select(0, idx)
    }
    .reshape([n * g.positions(), kh * kw * c]);
    // (C_out, C, kh, kw) -> (kh, kw, C, C_out): the taps' order of `patch_rows`.
    let w = weight.permute([2, 3, 1, 0]).reshape([kh * kw * c, c_out]);
    let y = patches.matmul(w);
    match bias {
        Some(b) => y + b.unsqueeze_dim(0),
        None => y,
    }
}

/// The index tensor of [`Geometry::patch_rows`] (`Some(n)`) or [`Geometry::patch_columns`]
/// (`None`) on `device`, built once per geometry and batch size: every step of a run asks for
/// the same few.
fn indices(g: &Geometry, n: Option<usize>, device: &Device) -> Tensor<1, Int> {
    // burn's device has no `Hash`: its debug form names it.
    type Cache = Mutex<HashMap<(Geometry, Option<usize>, String), Tensor<1, Int>>>;
    static CACHE: OnceLock<Cache> = OnceLock::new();
    let key = (g.clone(), n, format!("{device:?}"));
    let cache = CACHE.get_or_init(Default::default);
    if let Some(t) = cache.lock().unwrap_or_else(|e| e.into_inner()).get(&key) {
        return t.clone();
    }
    let idx = match n {
        Some(n) => g.patch_rows(n),
        None => g.patch_columns(),
    };
    let len = idx.len();
    let t = Tensor::<1, Int>::from_data(TensorData::new(idx, [len]), device);
    let mut cache = cache.lock().unwrap_or_else(|e| e.into_inner());
    // Bounded: a process sees a handful of geometries and batch sizes (the last batch of an
    // epoch may be smaller).
    if cache.len() >= 256 {
        cache.clear();
    }
    cache.insert(key, t.clone());
    t
}

/// [`conv`] with a burn `Conv2d`'s parameters, stride, dilation and explicit (or no) padding,
/// on an `h x w` map; returns the output and its size.
pub fn conv2d(
    layer: &Conv2d,
    x: Tensor<2>,
    n: usize,
    [h, w]: [usize; 2],
) -> (Tensor<2>, [usize; 2]) {
    let (top, left, bottom, right) = match layer.padding {
        PaddingConfig2d::Explicit(t, l, b, r) => (t, l, b, r),
        PaddingConfig2d::Valid => (0, 0, 0, 0),
        PaddingConfig2d::Same => unreachable!("the encoders pad explicitly"),
    };
    let k = layer.kernel_size;
    let out = [
        Geometry::out_len(h, k[0], layer.stride[0], layer.dilation[0], top + bottom),
        Geometry::out_len(w, k[1], layer.stride[1], layer.dilation[1], left + right),
    ];
    let g = Geometry {
        input: [h, w],
        kernel: k,
        stride: layer.stride,
        dilation: layer.dilation,
        pad_before: [top, left],
        out: [0..out[0], 0..out[1]],
    };
    let y = conv(
        x,
        n,
        &g,
        layer.weight.val(),
        layer.bias.as_ref().map(|b| b.val()),
    );
    (y, out)
}

/// [`conv`] with a burn `Conv1d`'s parameters over a length-`t` series, at the output steps
/// `steps` (all of them, or the last one only when that is all a stack needs).
pub fn conv1d(layer: &Conv1d, x: Tensor<2>, n: usize, t: usize, steps: Range<usize>) -> Tensor<2> {
    let left = match layer.padding {
        PaddingConfig1d::Explicit(l, _) => l,
        PaddingConfig1d::Valid => 0,
        PaddingConfig1d::Same => unreachable!("the encoders pad explicitly"),
    };
    let g = Geometry {
        input: [1, t],
        kernel: [1, layer.kernel_size],
        stride: [1, layer.stride],
        dilation: [1, layer.dilation],
        pad_before: [0, left],
        out: [0..1, steps],
    };
    let w = layer.weight.val().unsqueeze_dim(2);
    conv(x, n, &g, w, layer.bias.as_ref().map(|b| b.val()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::host::values;
    use burn::module::Module;
    use burn::nn::conv::{Conv1dConfig, Conv2dConfig};

    /// The largest entrywise difference of two equally long vectors.
    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    fn close(a: Tensor<2>, b: Tensor<2>) -> f64 {
        max_diff(&values(a), &values(b))
    }

    fn input(n: usize, c: usize, h: usize, w: usize, device: &burn::tensor::Device) -> Tensor<4> {
        let v: Vec<f32> = (0..n * c * h * w)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect();
        Tensor::<1>::from_floats(v.as_slice(), device).reshape([n, c, h, w])
    }

    /// `(N, C, H, W)` -> `(N * H * W, C)`.
    fn rows(x: Tensor<4>) -> Tensor<2> {
        let [n, c, h, w] = x.dims();
        x.permute([0, 2, 3, 1]).reshape([n * h * w, c])
    }

    #[test]
    fn strided_padded_conv2d_matches_burns_on_odd_and_even_maps() {
        let device = crate::device::test_device();
        for (h, w) in [(8, 8), (7, 5)] {
            let layer = Conv2dConfig::new([3, 4], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(&device);
            let x = input(2, 3, h, w, &device);
            let want = layer.forward(x.clone());
            let (got, out) = conv2d(&layer, rows(x), 2, [h, w]);
            assert_eq!(out, [want.dims()[2], want.dims()[3]]);
            assert!(close(got, rows(want)) < 1e-5);
        }
    }

    #[test]
    fn causal_dilated_conv1d_matches_burns_at_all_and_at_the_last_step() {
        let device = crate::device::test_device();
        let (n, c, t, d) = (3, 2, 9, 4);
        let layer = Conv1dConfig::new(c, 5, 3)
            .with_dilation(d)
            .with_padding(PaddingConfig1d::Explicit(2 * d, 0))
            .init(&device);
        let x = input(n, c, 1, t, &device).reshape([n, c, t]);
        let want = layer.forward(x.clone());
        let x_rows = x.swap_dims(1, 2).reshape([n * t, c]);
        let got = conv1d(&layer, x_rows.clone(), n, t, 0..t);
        assert!(close(got, want.clone().swap_dims(1, 2).reshape([n * t, 5])) < 1e-5);
        let last = conv1d(&layer, x_rows, n, t, t - 1..t);
        assert!(close(last, want.narrow(2, t - 1, 1).reshape([n, 5])) < 1e-5);
    }

    #[test]
    fn the_gathered_conv_has_burns_gradients() {
        let device = crate::device::test_device().autodiff();
        let layer = Conv2dConfig::new([2, 3], [3, 3])
            .with_stride([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init(&device);
        let x = input(2, 2, 6, 6, &device).require_grad();
        let loss_burn = layer.forward(x.clone()).powi_scalar(2).sum();
        let g_burn = loss_burn.backward();
        let (y, _) = conv2d(&layer, rows(x.clone()), 2, [6, 6]);
        let g_ours = y.powi_scalar(2).sum().backward();
        let grad = |g: &burn::tensor::Gradients, t: Tensor<4>| values(t.grad(g).unwrap());
        assert!(max_diff(&grad(&g_burn, x.clone()), &grad(&g_ours, x)) < 1e-4);
        let w = layer.weight.val();
        assert!(max_diff(&grad(&g_burn, w.clone()), &grad(&g_ours, w)) < 1e-4);
        let _ = layer.into_record();
    }
}
