//! The image encoder as a typed tree of layers ([`EncoderSpec`]), each leaf holding its
//! parameters' specs with their torch names: robomimic's `VisualCore` (`backbone`, `pool` for the
//! spatial softmax's keypoint convolution, and the linear layer, robomimic's `nets.3`, named
//! `linear` here). ResNet-18's parameters keep torchvision's names under `backbone.nets.{i}`
//! (`0` the stem, `1` its norm, `4`..`7` layer1..layer4), as in diffusion_policy's checkpoints.

use super::config::{EncoderConfig, EncoderKind};
use crate::nn::spec::{linear, norm, weight_and_bias, Init, LinearSpec, NormSpec, ParamSpec};

/// A 2-D convolution over channels-last frames: weight `(outputs, inputs, kernel, kernel)` and an
/// optional bias (ResNet's convolutions have none: a norm follows each).
#[derive(Debug, Clone, PartialEq)]
pub struct Conv2dSpec {
    /// `{name}.weight`.
    pub weight: ParamSpec,
    /// `{name}.bias`, if the layer has one.
    pub bias: Option<ParamSpec>,
    /// Input channels.
    pub inputs: usize,
    /// Output channels.
    pub outputs: usize,
    /// Rows and columns of the window.
    pub kernel: usize,
    /// Step between windows.
    pub stride: usize,
    /// Zeros added on every side.
    pub pad: usize,
}

/// The activation after a norm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActivationSpec {
    /// Mish (the small backbone).
    Mish,
    /// ReLU (ResNet).
    Relu,
    /// None (a ResNet norm whose output is summed with the shortcut first).
    Identity,
}

/// A convolution, then GroupNorm, then an activation.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvNormSpec {
    /// The convolution.
    pub conv: Conv2dSpec,
    /// Its GroupNorm.
    pub norm: NormSpec,
    /// What follows the norm.
    pub activation: ActivationSpec,
}

/// ResNet's BasicBlock: `relu(norm2(conv2(relu(norm1(conv1(x))))) + shortcut(x))`, the shortcut a
/// strided 1x1 convolution and norm where the block halves the maps or widens them.
#[derive(Debug, Clone, PartialEq)]
pub struct BasicBlockSpec {
    /// `conv1`, `bn1` (a GroupNorm), ReLU.
    pub first: ConvNormSpec,
    /// `conv2`, `bn2`, no activation.
    pub second: ConvNormSpec,
    /// `downsample.0` and `downsample.1`, where the shape changes.
    pub downsample: Option<ConvNormSpec>,
}

/// One stage of a backbone.
#[derive(Debug, Clone, PartialEq)]
pub enum StageSpec {
    /// A convolution with its norm and activation.
    ConvNorm(Box<ConvNormSpec>),
    /// A max pool (ResNet's stem: 3x3, stride 2, pad 1).
    MaxPool {
        /// Rows and columns of the window.
        kernel: usize,
        /// Step between windows.
        stride: usize,
        /// Positions added on every side (never the maximum).
        pad: usize,
    },
    /// A residual block.
    Basic(Box<BasicBlockSpec>),
}

/// The whole encoder for one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderSpec {
    /// The backbone's stages, in order.
    pub stages: Vec<StageSpec>,
    /// `pool.nets`: the 1x1 convolution from the backbone's channels to one map per keypoint.
    pub keypoints: Conv2dSpec,
    /// `linear`: the keypoints' `(x, y)` pairs to the features.
    pub linear: LinearSpec,
}

impl EncoderConfig {
    /// The encoder of this shape as a tree of layers.
    pub fn spec(&self) -> EncoderSpec {
        let (stages, channels) = match self.kind {
            EncoderKind::Small => self.small_stages(),
            EncoderKind::Resnet18 => self.resnet18_stages(),
        };
        EncoderSpec {
            stages,
            keypoints: conv2d(
                "pool.nets",
                channels,
                self.keypoints,
                1,
                1,
                0,
                Bias::Uniform,
            ),
            linear: linear("linear", 2 * self.keypoints, self.features),
        }
    }

    /// Every parameter, in registration order.
    pub fn param_specs(&self) -> Vec<ParamSpec> {
        self.spec().params()
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        ParamSpec::count(&self.param_specs())
    }

    fn groups(&self, channels: usize) -> usize {
        channels / self.group_size
    }

    /// `backbone.{i}.conv` and `backbone.{i}.norm`, Mish: widths w, 2w, 2w, strides 2, 2, 1.
    fn small_stages(&self) -> (Vec<StageSpec>, usize) {
        let w = self.base_width;
        let layers = [(self.channels, w, 2), (w, 2 * w, 2), (2 * w, 2 * w, 1)];
        let stages = layers
            .iter()
            .enumerate()
            .map(|(i, &(inputs, outputs, stride))| {
                let name = format!("backbone.{i}");
                StageSpec::ConvNorm(Box::new(ConvNormSpec {
                    conv: conv2d(
                        &format!("{name}.conv"),
                        inputs,
                        outputs,
                        3,
                        stride,
                        1,
                        Bias::Uniform,
                    ),
                    norm: norm(&format!("{name}.norm"), outputs, self.groups(outputs)),
                    activation: ActivationSpec::Mish,
                }))
            })
            .collect();
        (stages, 2 * w)
    }

    /// torchvision's resnet18 up to layer4, GroupNorm for BatchNorm, convolutions without bias
    /// initialised as torchvision does (Kaiming normal, fan-out).
    fn resnet18_stages(&self) -> (Vec<StageSpec>, usize) {
        let w = self.base_width;
        let conv_norm =
            |name: &str, norm_name: &str, inputs, outputs, kernel, stride, activation| {
                ConvNormSpec {
                    conv: conv2d(
                        name,
                        inputs,
                        outputs,
                        kernel,
                        stride,
                        kernel / 2,
                        Bias::None,
                    ),
                    norm: norm(norm_name, outputs, self.groups(outputs)),
                    activation,
                }
            };
        let mut stages = vec![
            StageSpec::ConvNorm(Box::new(conv_norm(
                "backbone.nets.0",
                "backbone.nets.1",
                self.channels,
                w,
                7,
                2,
                ActivationSpec::Relu,
            ))),
            StageSpec::MaxPool {
                kernel: 3,
                stride: 2,
                pad: 1,
            },
        ];
        let mut inputs = w;
        for group in 0..4 {
            let outputs = w << group;
            for block in 0..2 {
                let name = format!("backbone.nets.{}.{block}", 4 + group);
                let stride = if group > 0 && block == 0 { 2 } else { 1 };
                let shortcut = stride != 1 || inputs != outputs;
                stages.push(StageSpec::Basic(Box::new(BasicBlockSpec {
                    first: conv_norm(
                        &format!("{name}.conv1"),
                        &format!("{name}.bn1"),
                        inputs,
                        outputs,
                        3,
                        stride,
                        ActivationSpec::Relu,
                    ),
                    second: conv_norm(
                        &format!("{name}.conv2"),
                        &format!("{name}.bn2"),
                        outputs,
                        outputs,
                        3,
                        1,
                        ActivationSpec::Identity,
                    ),
                    downsample: shortcut.then(|| {
                        conv_norm(
                            &format!("{name}.downsample.0"),
                            &format!("{name}.downsample.1"),
                            inputs,
                            outputs,
                            1,
                            stride,
                            ActivationSpec::Identity,
                        )
                    }),
                })));
                inputs = outputs;
            }
        }
        (stages, inputs)
    }
}

impl EncoderSpec {
    /// Every parameter, in the order torch registers them.
    pub fn params(&self) -> Vec<ParamSpec> {
        let mut out = Vec::new();
        for stage in &self.stages {
            match stage {
                StageSpec::ConvNorm(layer) => layer.collect(&mut out),
                StageSpec::MaxPool { .. } => {}
                StageSpec::Basic(block) => {
                    block.first.collect(&mut out);
                    block.second.collect(&mut out);
                    if let Some(shortcut) = &block.downsample {
                        shortcut.collect(&mut out);
                    }
                }
            }
        }
        self.keypoints.collect(&mut out);
        out.extend([self.linear.weight.clone(), self.linear.bias.clone()]);
        out
    }
}

impl Conv2dSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        out.push(self.weight.clone());
        out.extend(self.bias.clone());
    }
}

impl ConvNormSpec {
    fn collect(&self, out: &mut Vec<ParamSpec>) {
        self.conv.collect(out);
        out.extend([self.norm.weight.clone(), self.norm.bias.clone()]);
    }
}

/// How a convolution is initialised: torch's default (uniform weight and bias), or torchvision's
/// ResNet (no bias, Kaiming-normal weight with fan-out, for ReLU).
#[derive(Debug, Clone, Copy)]
enum Bias {
    Uniform,
    None,
}

fn conv2d(
    name: &str,
    inputs: usize,
    outputs: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
    bias: Bias,
) -> Conv2dSpec {
    let shape = vec![outputs, inputs, kernel, kernel];
    let taps = kernel * kernel;
    let (weight, bias) = match bias {
        Bias::Uniform => {
            let (weight, bias) = weight_and_bias(name, shape, outputs, inputs * taps);
            (weight, Some(bias))
        }
        Bias::None => {
            let init = Init::Normal {
                std: (2.0 / (outputs * taps) as f64).sqrt(),
            };
            let name = format!("{name}.weight");
            (ParamSpec { name, shape, init }, None)
        }
    };
    Conv2dSpec {
        weight,
        bias,
        inputs,
        outputs,
        kernel,
        stride,
        pad,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// torchvision's resnet18 has 11,176,512 parameters up to layer4 (its 11,689,512 less the
    /// 513,000 of `fc`); with BatchNorm as GroupNorm the count is the same.
    #[test]
    fn resnet18_has_torchvisions_parameters() {
        let config = EncoderKind::Resnet18.config(84, 84, 3);
        let spec = config.spec();
        let backbone: usize = ParamSpec::count(&spec.params()) - (512 * 32 + 32) - (64 * 64 + 64);
        assert_eq!(backbone, 11_176_512);
        let names: Vec<String> = config.param_specs().into_iter().map(|p| p.name).collect();
        assert_eq!(names[0], "backbone.nets.0.weight");
        assert!(names.contains(&"backbone.nets.5.0.downsample.1.bias".to_string()));
        assert!(!names
            .iter()
            .any(|n| n.starts_with("backbone.nets.4.0.downsample")));
        assert_eq!(names.last().map(String::as_str), Some("linear.bias"));
    }
}
