//! Pix2Pix (Isola et al. 2017) as the reference PyTorch implementation
//! (junyanz/pytorch-CycleGAN-and-pix2pix, `models/networks.py`) defines it: the U-Net
//! generator `UnetGenerator` and the PatchGAN discriminator `NLayerDiscriminator`, so that
//! a generator trained there loads here ([`pytorch_key_map`]) and gives the same output.
//!
//! The U-Net, level 0 the outermost of `depth` levels (the reference's `num_downs`;
//! `unet_256` is depth 8, `unet_128` depth 7), level `i` going from `ngf * min(2^(i-1), 8)`
//! channels (the input's at level 0) to `ngf * min(2^i, 8)`:
//! - down: LeakyReLU 0.2 (not at level 0), a 4x4 stride-2 convolution without bias,
//!   BatchNorm (not at level 0 nor at the innermost level);
//! - up: ReLU, a 4x4 stride-2 transposed convolution from the level's own down output
//!   concatenated with the level below's up output (the innermost level's down output
//!   alone), BatchNorm (tanh instead at level 0, whose transposed convolution has a bias);
//!   dropout 0.5 after the up path of levels 4 .. depth-2 (the three innermost decoder
//!   blocks but the very innermost, in `unet_256`);
//! - the skip: every level but the outermost returns its input concatenated with its
//!   up output.
//!
//! Departures: weights start as the reference's `init_type normal` (N(0, 0.02)) for
//! convolutions, but BatchNorm's gamma starts at 1 exactly (the reference draws it from
//! N(1, 0.02)); dropout draws from the device's generator, which the trainer reseeds every
//! step so that a resumed run repeats the masks.
//!
//! Images are `[B, C, S, S]` in [-1, 1] (the reference's `Normalize(0.5, 0.5)`): the sole
//! black (-1) on white (1), as gen-occlusions writes it. `S` must be a multiple of
//! `2^depth`.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Initializer, PaddingConfig2d};
use burn::tensor::activation::{leaky_relu, relu, tanh};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// The generator's sizes (serialised in recipes and checkpoints).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnetConfig {
    /// Input channels (1, the default: a grey mask).
    #[serde(default = "one")]
    pub input_nc: usize,
    /// Output channels (1, the default).
    #[serde(default = "one")]
    pub output_nc: usize,
    /// Filters of the outermost level.
    pub ngf: usize,
    /// Levels (`num_downs`): 8 for `unet_256`, 7 for `unet_128`.
    pub depth: usize,
    /// The side `S` of the square images it is trained on (a multiple of `2^depth`).
    pub size: usize,
    /// Dropout 0.5 in the inner decoder blocks (the reference's default for pix2pix).
    pub dropout: bool,
}

/// The discriminator's sizes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchConfig {
    /// Input channels: A and B concatenated (2, the default, for grey masks).
    #[serde(default = "two")]
    pub input_nc: usize,
    /// Filters of the first layer.
    pub ndf: usize,
    /// Stride-2 layers (3: the 70x70 PatchGAN).
    pub n_layers: usize,
}

fn one() -> usize {
    1
}

fn two() -> usize {
    2
}

impl UnetConfig {
    /// The reference's `unet_256` with `ngf = 64` on grey masks (the paper's network).
    pub fn unet_256() -> Self {
        Self { input_nc: 1, output_nc: 1, ngf: 64, depth: 8, size: 256, dropout: true }
    }

    /// Channels into level `i`'s down convolution and out of its up convolution.
    fn outer(&self, i: usize) -> (usize, usize) {
        if i == 0 { (self.input_nc, self.output_nc) } else { (self.inner(i - 1), self.inner(i - 1)) }
    }

    /// Channels out of level `i`'s down convolution.
    fn inner(&self, i: usize) -> usize {
        self.ngf * (1usize << i.min(3))
    }

    /// Whether the sizes make a network: at least two levels, a side divisible by
    /// `2^depth`, positive widths.
    pub fn check(&self) -> Result<(), String> {
        if self.depth < 2 || self.depth > 12 {
            return Err(format!("depth must be 2..=12, got {}", self.depth));
        }
        if self.ngf == 0 || self.input_nc == 0 || self.output_nc == 0 {
            return Err("ngf, input_nc and output_nc must be positive".into());
        }
        if self.size == 0 || !self.size.is_multiple_of(1 << self.depth) {
            return Err(format!("size {} is not a multiple of 2^depth = {}", self.size, 1 << self.depth));
        }
        Ok(())
    }

    /// Builds the generator with the reference's initial weights (N(0, 0.02)).
    pub fn init(&self, device: &Device) -> UnetGenerator {
        let n = self.depth;
        let levels = (0..n)
            .map(|i| {
                let (cin, cout) = self.outer(i);
                let inner = self.inner(i);
                let innermost = i == n - 1;
                let up_in = if innermost { inner } else { 2 * inner };
                Level {
                    down: Conv2dConfig::new([cin, inner], [4, 4])
                        .with_stride([2, 2])
                        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                        .with_bias(false)
                        .with_initializer(normal())
                        .init(device),
                    down_norm: (i > 0 && !innermost).then(|| BatchNormConfig::new(inner).init(device)),
                    up: ConvTranspose2dConfig::new([up_in, cout], [4, 4])
                        .with_stride([2, 2])
                        .with_padding([1, 1])
                        .with_bias(i == 0)
                        .with_initializer(normal())
                        .init(device),
                    up_norm: (i > 0).then(|| BatchNormConfig::new(cout).init(device)),
                    dropout: (self.dropout && i >= 4 && i + 1 < n).then(|| DropoutConfig::new(0.5).init()),
                }
            })
            .collect();
        UnetGenerator { levels }
    }

    /// Trainable parameters.
    pub fn parameters(&self) -> usize {
        (0..self.depth)
            .map(|i| {
                let (cin, cout) = self.outer(i);
                let inner = self.inner(i);
                let innermost = i + 1 == self.depth;
                let up_in = if innermost { inner } else { 2 * inner };
                let norms = if i > 0 && !innermost { 2 * inner } else { 0 } + if i > 0 { 2 * cout } else { cout };
                16 * cin * inner + 16 * up_in * cout + norms
            })
            .sum()
    }
}

impl PatchConfig {
    /// The 70x70 PatchGAN of the reference (`basic`, `ndf = 64`) on A and B concatenated.
    pub fn basic(input_nc: usize) -> Self {
        Self { input_nc, ndf: 64, n_layers: 3 }
    }

    /// Builds the discriminator with N(0, 0.02) weights.
    pub fn init(&self, device: &Device) -> PatchGan {
        let conv = |cin: usize, cout: usize, stride: usize, bias: bool| {
            Conv2dConfig::new([cin, cout], [4, 4])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .with_bias(bias)
                .with_initializer(normal())
                .init(device)
        };
        let mult = |n: usize| 1usize << n.min(3);
        let first = conv(self.input_nc, self.ndf, 2, true);
        let mut body = Vec::new();
        for n in 1..=self.n_layers {
            let (cin, cout) = (self.ndf * mult(n - 1), self.ndf * mult(n));
            let stride = if n < self.n_layers { 2 } else { 1 };
            body.push(DiscLayer {
                conv: conv(cin, cout, stride, false),
                norm: BatchNormConfig::new(cout).init(device),
            });
        }
        let last = conv(self.ndf * mult(self.n_layers), 1, 1, true);
        PatchGan { first, body, last }
    }
}

fn normal() -> Initializer {
    Initializer::Normal { mean: 0.0, std: 0.02 }
}

/// One level of the U-Net.
#[derive(Module, Debug)]
pub struct Level {
    /// The 4x4 stride-2 convolution down.
    pub down: Conv2d,
    /// BatchNorm after it (levels 1 .. depth-2).
    pub down_norm: Option<BatchNorm>,
    /// The 4x4 stride-2 transposed convolution up.
    pub up: ConvTranspose2d,
    /// BatchNorm after it (all but level 0).
    pub up_norm: Option<BatchNorm>,
    /// Dropout 0.5 after the up path (levels 4 .. depth-2).
    pub dropout: Option<Dropout>,
}

/// The U-Net generator.
#[derive(Module, Debug)]
pub struct UnetGenerator {
    /// Outermost first.
    pub levels: Vec<Level>,
}

impl UnetGenerator {
    /// `[B, input_nc, S, S]` in [-1, 1] to `[B, output_nc, S, S]` in (-1, 1).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        tanh(self.level(0, x))
    }

    /// Level `i` on its input: its up output (before the skip concatenation; before the
    /// tanh at level 0).
    fn level(&self, i: usize, x: Tensor<4>) -> Tensor<4> {
        let l = &self.levels[i];
        let mut d = if i == 0 { l.down.forward(x) } else { l.down.forward(leaky_relu(x, 0.2)) };
        if let Some(n) = &l.down_norm {
            d = n.forward(d);
        }
        let inner = if i + 1 == self.levels.len() {
            d
        } else {
            let below = self.level(i + 1, d.clone());
            Tensor::cat(vec![d, below], 1)
        };
        let mut u = l.up.forward(relu(inner));
        if let Some(n) = &l.up_norm {
            u = n.forward(u);
        }
        if let Some(dr) = &l.dropout {
            u = dr.forward(u);
        }
        u
    }
}

/// One stride-2 (or the last stride-1) layer of the PatchGAN.
#[derive(Module, Debug)]
pub struct DiscLayer {
    /// 4x4 convolution without bias.
    pub conv: Conv2d,
    /// BatchNorm.
    pub norm: BatchNorm,
}

/// The PatchGAN discriminator: one logit per 70x70 (at `n_layers = 3`) patch.
#[derive(Module, Debug)]
pub struct PatchGan {
    /// 4x4 stride-2 convolution with bias, no norm.
    pub first: Conv2d,
    /// The normalised layers.
    pub body: Vec<DiscLayer>,
    /// The 4x4 stride-1 convolution to one channel.
    pub last: Conv2d,
}

impl PatchGan {
    /// `[B, input_nc, S, S]` to patch logits `[B, 1, P, P]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut h = leaky_relu(self.first.forward(x), 0.2);
        for l in &self.body {
            h = leaky_relu(l.norm.forward(l.conv.forward(h)), 0.2);
        }
        self.last.forward(h)
    }
}

/// The reference's `state_dict` keys of a `UnetGenerator` with `depth` levels, each with
/// the path of the same tensor here (`netG.` or `module.` prefixes stripped by the
/// caller). BatchNorm's `weight` and `bias` are named so here too (burn-store's PyTorch
/// adapter maps them to `gamma` and `beta`); `num_batches_tracked` has no counterpart.
///
/// The reference nests a `UnetSkipConnectionBlock` in each: level 0's `nn.Sequential` is
/// `model.model` = [downconv, submodule, uprelu, upconv, tanh]; a middle level's is
/// [downrelu, downconv, downnorm, submodule, uprelu, upconv, upnorm, (dropout)]; the
/// innermost's [downrelu, downconv, uprelu, upconv, upnorm].
pub fn pytorch_key_map(depth: usize) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut seq = String::from("model.model");
    for i in 0..depth {
        let innermost = i + 1 == depth;
        let parts: Vec<(usize, &str, bool)> = if i == 0 {
            vec![(0, "down", false), (3, "up", false)]
        } else if innermost {
            vec![(1, "down", false), (3, "up", false), (4, "up_norm", true)]
        } else {
            vec![(1, "down", false), (2, "down_norm", true), (5, "up", false), (6, "up_norm", true)]
        };
        for (k, name, norm) in parts {
            let tensors: &[&str] =
                if norm { &["weight", "bias", "running_mean", "running_var"] } else { &["weight", "bias"] };
            for t in tensors {
                out.push((format!("{seq}.{k}.{t}"), format!("levels.{i}.{name}.{t}")));
            }
        }
        seq.push_str(if i == 0 { ".1.model" } else { ".3.model" });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_and_parameter_count_follow_the_reference() {
        let d = Device::flex();
        let cfg = UnetConfig { input_nc: 1, output_nc: 1, ngf: 4, depth: 5, size: 32, dropout: true };
        cfg.check().expect("valid");
        let g = cfg.init(&d);
        let y = g.forward(Tensor::<4>::zeros([2, 1, 32, 32], &d));
        assert_eq!(y.dims(), [2, 1, 32, 32]);
        // Burn counts BatchNorm's running statistics too.
        let running: usize =
            (1..4).map(|i| 2 * cfg.inner(i)).sum::<usize>() + (1..5).map(|i| 2 * cfg.outer(i).1).sum::<usize>();
        assert_eq!(g.num_params(), cfg.parameters() + running);
        // The fixture's generator (ngf 2, depth 6): PyTorch counted 28 821.
        assert_eq!(UnetConfig { ngf: 2, depth: 6, size: 64, ..cfg.clone() }.parameters(), 28_821);
        let p = PatchConfig { input_nc: 2, ndf: 4, n_layers: 3 }.init(&d);
        // 32 -> 16 -> 8 -> 4 -> 3 (stride 1) -> 2 (stride 1).
        assert_eq!(p.forward(Tensor::<4>::zeros([2, 2, 32, 32], &d)).dims(), [2, 1, 2, 2]);
        // unet_256 at ngf 64: the reference's parameter counts (PyTorch's, printed by
        // scripts/make_pix2pix_fixture.py) for grey and for RGB images.
        assert_eq!(UnetConfig::unet_256().parameters(), 54_407_809);
        let rgb = UnetConfig { input_nc: 3, output_nc: 3, ..UnetConfig::unet_256() };
        assert_eq!(rgb.parameters(), 54_413_955);
    }

    #[test]
    fn sizes_that_make_no_network_are_named() {
        let mut c = UnetConfig::unet_256();
        c.size = 200;
        assert!(c.check().unwrap_err().contains("multiple of 2^depth"));
        c.size = 256;
        c.depth = 1;
        assert!(c.check().is_err());
    }

    #[test]
    fn the_key_map_names_every_tensor_once() {
        let map = pytorch_key_map(8);
        // Convolutions: 8 down (no bias: the bias key is listed but absent in the file),
        // 8 up; norms: 6 down + 7 up with four tensors each.
        assert_eq!(map.len(), 8 * 2 + 8 * 2 + (6 + 7) * 4);
        assert!(map.iter().any(|(k, v)| k == "model.model.0.weight" && v == "levels.0.down.weight"));
        assert!(map.iter().any(|(k, v)| k == "model.model.1.model.1.weight" && v == "levels.1.down.weight"));
        assert!(
            map.iter()
                .any(|(k, v)| k == "model.model.1.model.3.model.6.running_var" && v == "levels.2.up_norm.running_var")
        );
        let innermost = format!("model.model.1{}.model.3.weight", ".model.3".repeat(6));
        assert!(map.iter().any(|(k, v)| *k == innermost && v == "levels.7.up.weight"));
        let keys: std::collections::HashSet<_> = map.iter().map(|p| &p.0).collect();
        assert_eq!(keys.len(), map.len());
    }
}
