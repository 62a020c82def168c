//! Modality encoders after MultiBench's robotics encoders: a strided CNN for images and depth,
//! a causal dilated conv1d stack for force/IMU series, an MLP for vectors; each followed by a
//! projection head to the shared embedding dimension.

use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig1d, PaddingConfig2d, Relu};
use burn::tensor::{Device, Tensor};
use unioma_data::{ModalityKind, ModalitySpec};

use crate::conv;
use crate::error::{Result, TrainError};

/// Strided 3×3 convolutions (stride 2, channels doubling) until the map is at most 4×4, then
/// global average pooling.
#[derive(Module, Debug)]
pub struct ImageEncoder {
    convs: Vec<Conv2d>,
    act: Relu,
}

impl ImageEncoder {
    fn new(channels: usize, height: usize, width: usize, base: usize, device: &Device) -> Self {
        let mut convs = Vec::new();
        let (mut h, mut w, mut c_in, mut c_out) = (height, width, channels, base);
        while convs.is_empty() || (h > 4 && w > 4 && convs.len() < 5) {
            convs.push(
                Conv2dConfig::new([c_in, c_out], [3, 3])
                    .with_stride([2, 2])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .init(device),
            );
            h = h.div_ceil(2);
            w = w.div_ceil(2);
            c_in = c_out;
            c_out *= 2;
        }
        ImageEncoder {
            convs,
            act: Relu::new(),
        }
    }

    fn out_dim(&self) -> usize {
        self.convs.last().map_or(0, |c| c.weight.dims()[0])
    }

    /// `(N, C, H, W)` → `(N, F)`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let [n, c, h, w] = x.dims();
        // Channels last, one row per pixel: the layout of `conv::conv2d`.
        let mut x = x.permute([0, 2, 3, 1]).reshape([n * h * w, c]);
        let mut size = [h, w];
        for layer in &self.convs {
            let (y, out) = conv::conv2d(layer, x, n, size);
            x = self.act.forward(y);
            size = out;
        }
        let c = x.dims()[1];
        x.reshape([n, size[0] * size[1], c])
            .mean_dim(1)
            .reshape([n, c])
    }
}

/// Causal dilated convolutions (kernel 3, dilations 1, 2, 4, ...) over time; the last time step
/// sees the whole window.
#[derive(Module, Debug)]
pub struct SeriesEncoder {
    convs: Vec<Conv1d>,
    act: Relu,
}

impl SeriesEncoder {
    fn new(length: usize, variables: usize, base: usize, device: &Device) -> Self {
        let mut convs = Vec::new();
        let (mut c_in, mut dilation, mut field) = (variables, 1usize, 1usize);
        let c_out = 2 * base;
        while convs.is_empty() || (field < length && convs.len() < 6) {
            convs.push(
                Conv1dConfig::new(c_in, c_out, 3)
                    .with_dilation(dilation)
                    .with_padding(PaddingConfig1d::Explicit(2 * dilation, 0))
                    .init(device),
            );
            field += 2 * dilation;
            dilation *= 2;
            c_in = c_out;
        }
        SeriesEncoder {
            convs,
            act: Relu::new(),
        }
    }

    fn out_dim(&self) -> usize {
        self.convs.last().map_or(0, |c| c.weight.dims()[0])
    }

    /// `(N, T, V)` → `(N, F)`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<2> {
        let [n, t, v] = x.dims();
        // `(N, T, V)` is already channels last: one row per time step.
        let mut x = x.reshape([n * t, v]);
        let last = self.convs.len() - 1;
        for (i, layer) in self.convs.iter().enumerate() {
            // Only the last step of the last layer is used: compute only that one.
            let steps = if i == last { t - 1..t } else { 0..t };
            x = self.act.forward(conv::conv1d(layer, x, n, t, steps));
        }
        x
    }
}

/// Two hidden layers with ReLU.
#[derive(Module, Debug)]
pub struct VectorEncoder {
    hidden: Vec<Linear>,
    act: Relu,
}

impl VectorEncoder {
    fn new(input: usize, base: usize, device: &Device) -> Self {
        VectorEncoder {
            hidden: vec![
                LinearConfig::new(input, 2 * base).init(device),
                LinearConfig::new(2 * base, 2 * base).init(device),
            ],
            act: Relu::new(),
        }
    }

    fn out_dim(&self) -> usize {
        self.hidden.last().map_or(0, |l| l.weight.dims()[1])
    }

    /// `(N, D)` → `(N, F)`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let mut x = x;
        for l in &self.hidden {
            x = self.act.forward(l.forward(x));
        }
        x
    }
}

/// The body of one modality's encoder.
#[derive(Module, Debug)]
pub enum Body {
    /// Images or depth maps.
    Image(ImageEncoder),
    /// Time series.
    Series(SeriesEncoder),
    /// Flat vectors.
    Vector(VectorEncoder),
}

/// Encoder of one modality: body, then a two-layer projection head.
#[derive(Module, Debug)]
pub struct ModalityEncoder {
    body: Body,
    head: Vec<Linear>,
    act: Relu,
}

/// Encoder widths.
#[derive(Debug, Clone, Copy)]
pub struct EncoderSizes {
    /// First conv channels / half the MLP width.
    pub width: usize,
    /// Projection head hidden width.
    pub head_hidden: usize,
    /// Embedding dimension.
    pub embed_dim: usize,
}

impl ModalityEncoder {
    /// The default encoder for a modality of the manifest.
    pub fn for_modality(spec: &ModalitySpec, sizes: EncoderSizes, device: &Device) -> Result<Self> {
        let bad = |what: &str| {
            TrainError::invalid(
                "data.modalities",
                format!(
                    "modality `{}` has kind {:?} and shape {:?}: {what}",
                    spec.name, spec.kind, spec.shape
                ),
            )
        };
        let body = match (spec.kind, spec.shape.as_slice()) {
            (ModalityKind::Image, [c, h, w]) => {
                Body::Image(ImageEncoder::new(*c, *h, *w, sizes.width, device))
            }
            (ModalityKind::Image, [h, w]) => {
                Body::Image(ImageEncoder::new(1, *h, *w, sizes.width, device))
            }
            (ModalityKind::Image, _) => return Err(bad("images must be (C, H, W) or (H, W)")),
            (ModalityKind::Series, [t, v]) => {
                Body::Series(SeriesEncoder::new(*t, *v, sizes.width, device))
            }
            (ModalityKind::Series, _) => return Err(bad("series must be (T, V)")),
            (ModalityKind::Vector, s) => {
                let d: usize = s.iter().product();
                Body::Vector(VectorEncoder::new(d.max(1), sizes.width, device))
            }
        };
        let feat = body.out_dim();
        Ok(ModalityEncoder {
            body,
            head: vec![
                LinearConfig::new(feat, sizes.head_hidden).init(device),
                LinearConfig::new(sizes.head_hidden, sizes.embed_dim).init(device),
            ],
            act: Relu::new(),
        })
    }

    /// Width of the body's features (before the head).
    pub fn feature_dim(&self) -> usize {
        self.body.out_dim()
    }

    /// Body features of a flat batch `(N, prod(shape))` reshaped to the modality's layout.
    pub fn features(&self, x: Tensor<2>, shape: &[usize]) -> Tensor<2> {
        let n = x.dims()[0];
        match &self.body {
            Body::Image(e) => {
                let (c, h, w) = match shape {
                    [c, h, w] => (*c, *h, *w),
                    [h, w] => (1, *h, *w),
                    _ => unreachable!("checked in for_modality"),
                };
                e.forward(x.reshape([n, c, h, w]))
            }
            Body::Series(e) => e.forward(x.reshape([n, shape[0], shape[1]])),
            Body::Vector(e) => e.forward(x),
        }
    }

    /// Projection head on body features.
    pub fn project(&self, f: Tensor<2>) -> Tensor<2> {
        self.head[1].forward(self.act.forward(self.head[0].forward(f)))
    }

    /// Embeddings `(N, d)` of a flat batch.
    pub fn forward(&self, x: Tensor<2>, shape: &[usize]) -> Tensor<2> {
        self.project(self.features(x, shape))
    }
}

impl Body {
    fn out_dim(&self) -> usize {
        match self {
            Body::Image(e) => e.out_dim(),
            Body::Series(e) => e.out_dim(),
            Body::Vector(e) => e.out_dim(),
        }
    }
}
