//! CoMM's fusion transformer over modality tokens: part of the model when the objective fuses.

use burn::module::{Module, Param};
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{
    BatchNorm, BatchNormConfig, Gelu, LayerNorm, LayerNormConfig, Linear, LinearConfig, Relu,
};
use burn::tensor::{Device, Distribution, Tensor};

/// One pre-LN transformer block with a CLS token, 8 heads, and CoMM's shared head
/// `Linear(E,512)-BN-ReLU-Linear(512,512)-BN-ReLU-Linear(512,out)`.
#[derive(Module, Debug)]
pub struct Fusion {
    tokens: Vec<Linear>,
    cls: Param<Tensor<3>>,
    ln1: LayerNorm,
    attn: MultiHeadAttention,
    ln2: LayerNorm,
    mlp: Vec<Linear>,
    gelu: Gelu,
    head: Vec<Linear>,
    bn: Vec<BatchNorm>,
    relu: Relu,
}

impl Fusion {
    /// Token projections from each modality's feature width to `width`, output `out`.
    pub fn new(features: &[usize], width: usize, out: usize, device: &Device) -> Self {
        Fusion {
            tokens: features
                .iter()
                .map(|&f| LinearConfig::new(f, width).init(device))
                .collect(),
            cls: Param::from_tensor(Tensor::random(
                [1, 1, width],
                Distribution::Normal(0.0, 0.02),
                device,
            )),
            ln1: LayerNormConfig::new(width).init(device),
            // No dropout: every random draw of a run comes from its own seeded streams.
            attn: MultiHeadAttentionConfig::new(width, 8)
                .with_dropout(0.0)
                .init(device),
            ln2: LayerNormConfig::new(width).init(device),
            mlp: vec![
                LinearConfig::new(width, 4 * width).init(device),
                LinearConfig::new(4 * width, width).init(device),
            ],
            gelu: Gelu::new(),
            head: vec![
                LinearConfig::new(width, 512).init(device),
                LinearConfig::new(512, 512).init(device),
                LinearConfig::new(512, out).init(device),
            ],
            bn: vec![
                BatchNormConfig::new(512).init(device),
                BatchNormConfig::new(512).init(device),
            ],
            relu: Relu::new(),
        }
    }

    /// Fused embedding of the modalities `subset` (indices into `features`), each `(N, F_m)`.
    pub fn forward(&self, features: &[Tensor<2>], subset: &[usize]) -> Tensor<2> {
        let n = features[subset[0]].dims()[0];
        let width = self.cls.val().dims()[2];
        let mut seq = vec![self.cls.val().expand([n as i64, 1, width as i64])];
        for &m in subset {
            seq.push(
                self.tokens[m]
                    .forward(features[m].clone())
                    .reshape([n, 1, width]),
            );
        }
        let x = Tensor::cat(seq, 1);
        let h = self.ln1.forward(x.clone());
        let x = x + self.attn.forward(MhaInput::self_attn(h)).context;
        let h = self.mlp[1].forward(
            self.gelu
                .forward(self.mlp[0].forward(self.ln2.forward(x.clone()))),
        );
        let x = x + h;
        let cls = x.narrow(1, 0, 1).reshape([n, width]);
        let h = self
            .relu
            .forward(self.bn[0].forward(self.head[0].forward(cls)));
        let h = self
            .relu
            .forward(self.bn[1].forward(self.head[1].forward(h)));
        self.head[2].forward(h)
    }

    /// `z_1..z_M` (each modality alone) and `z_all`.
    pub fn all_views(&self, features: &[Tensor<2>]) -> Vec<Tensor<2>> {
        let m = features.len();
        let mut out: Vec<Tensor<2>> = (0..m).map(|i| self.forward(features, &[i])).collect();
        out.push(self.forward(features, &(0..m).collect::<Vec<_>>()));
        out
    }
}
