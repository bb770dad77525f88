//! The image encoder's shape ([`EncoderConfig`]) and its two kinds ([`EncoderKind`]), and how a
//! run sees its cameras ([`VisionSettings`], [`CameraInput`]).

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which backbone turns a camera frame into feature maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EncoderKind {
    /// Three 3x3 convolutions (strides 2, 2, 1), each with GroupNorm and Mish: trains in minutes
    /// on two cores.
    Small,
    /// ResNet-18 without its pooling and classifier, every BatchNorm a GroupNorm of 16 channels per
    /// group (diffusion_policy's image encoder, robomimic's `ResNet18Conv`).
    Resnet18,
}

impl EncoderKind {
    /// Parses `small` or `resnet18`.
    pub fn parse(name: &str) -> Result<EncoderKind> {
        match name {
            "small" => Ok(EncoderKind::Small),
            "resnet18" => Ok(EncoderKind::Resnet18),
            other => Err(Error::Setting {
                name: "encoder",
                value: format!("`{other}`"),
                reason: "is unknown: use small or resnet18".into(),
            }),
        }
    }

    /// The encoder of this kind for `height x width` frames with `channels` channels, at its
    /// default widths: 32 keypoints and 64 features per camera (diffusion_policy's), ResNet-18's
    /// 64 stem channels and GroupNorm(C/16), the small backbone's 32 channels in groups of 8.
    pub fn config(self, height: usize, width: usize, channels: usize) -> EncoderConfig {
        let (base_width, group_size) = match self {
            EncoderKind::Small => (32, 8),
            EncoderKind::Resnet18 => (64, 16),
        };
        EncoderConfig {
            kind: self,
            height,
            width,
            channels,
            base_width,
            group_size,
            keypoints: 32,
            features: 64,
        }
    }
}

/// The image encoder's shape: frames of `height x width x channels` (after cropping, values in
/// [-1, 1]) to `features` values, through a backbone, a spatial softmax over `keypoints` maps and
/// a linear layer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// The backbone.
    pub kind: EncoderKind,
    /// Frame rows the encoder takes.
    pub height: usize,
    /// Frame columns the encoder takes.
    pub width: usize,
    /// Values per pixel (3 for RGB).
    pub channels: usize,
    /// The first convolution's output channels (ResNet-18: 64, doubled by each later layer group;
    /// small: 32, then twice that).
    pub base_width: usize,
    /// Channels per GroupNorm group.
    pub group_size: usize,
    /// Keypoints of the spatial softmax (each gives an x and a y).
    pub keypoints: usize,
    /// Output values per frame.
    pub features: usize,
}

impl EncoderConfig {
    /// Checks that the shape can be built: every width a positive multiple of the group size,
    /// frames large enough that the backbone leaves at least one position.
    pub fn validate(&self) -> Result<()> {
        let setting = |name, value: usize, reason: &str| Error::Setting {
            name,
            value: value.to_string(),
            reason: reason.into(),
        };
        if self.channels == 0 {
            return Err(setting("image channels", 0, "must be at least 1"));
        }
        if self.keypoints == 0 || self.features == 0 {
            return Err(setting(
                "encoder keypoints and features",
                self.keypoints.min(self.features),
                "must be at least 1",
            ));
        }
        if self.group_size == 0
            || self.base_width == 0
            || !self.base_width.is_multiple_of(self.group_size)
        {
            return Err(Error::Setting {
                name: "encoder width",
                value: format!("{} (groups of {})", self.base_width, self.group_size),
                reason: "must be a positive multiple of the GroupNorm group size".into(),
            });
        }
        let (rows, cols) = self.feature_map();
        if rows < 2 || cols < 2 {
            return Err(Error::Setting {
                name: "image size",
                value: format!("{}x{}", self.height, self.width),
                reason: format!(
                    "is too small for the {} encoder: it leaves {rows}x{cols} feature positions, the spatial softmax needs at least 2x2",
                    self.kind.name()
                ),
            });
        }
        Ok(())
    }

    /// The rows and columns of the backbone's output maps.
    pub fn feature_map(&self) -> (usize, usize) {
        let shrink = |n: usize| {
            self.kind
                .reductions()
                .iter()
                .fold(n, |n, &(kernel, stride, pad)| {
                    (n + 2 * pad).saturating_sub(kernel) / stride + 1
                })
        };
        (shrink(self.height), shrink(self.width))
    }
}

impl EncoderKind {
    /// The name `parse` takes.
    pub fn name(self) -> &'static str {
        match self {
            EncoderKind::Small => "small",
            EncoderKind::Resnet18 => "resnet18",
        }
    }

    /// `(kernel, stride, pad)` of every layer of the backbone that changes the maps' size, in order.
    pub(crate) fn reductions(self) -> &'static [(usize, usize, usize)] {
        match self {
            EncoderKind::Small => &[(3, 2, 1), (3, 2, 1)],
            // The 7x7 stem, its 3x3 max pool and the first convolutions of layer2..layer4.
            EncoderKind::Resnet18 => &[(7, 2, 3), (3, 2, 1), (3, 2, 1), (3, 2, 1), (3, 2, 1)],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unusable_shapes_are_named() {
        let mut config = EncoderKind::Resnet18.config(84, 84, 3);
        config.validate().expect("diffusion_policy's shape");
        config.height = 24;
        let message = config.validate().expect_err("an error").to_string();
        assert!(
            message.contains("24x84") && message.contains("1x3"),
            "{message}"
        );
        assert_eq!(
            EncoderKind::Resnet18.config(84, 84, 3).feature_map(),
            (3, 3)
        );
        assert_eq!(EncoderKind::Small.config(64, 56, 3).feature_map(), (16, 14));
        let mut config = EncoderKind::Small.config(64, 64, 3);
        config.base_width = 12;
        let message = config.validate().expect_err("an error").to_string();
        assert!(message.contains("12 (groups of 8)"), "{message}");
        assert!(EncoderKind::parse("resnet50")
            .expect_err("an error")
            .to_string()
            .contains("small or resnet18"));
    }
}

/// How an image-conditioned run sees its cameras (`dpdata train --encoder`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionSettings {
    /// The backbone of every camera's encoder.
    pub encoder: EncoderKind,
    /// The image features observed, in condition order (empty: every image feature of the chunks).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<String>,
    /// `[height, width]` the frames are cropped to: a random crop in training, the centre crop
    /// when sampling (none: 7/8 of each side, diffusion_policy's 84 of 96).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop: Option<[usize; 2]>,
    /// Online augmentations of the training frames, in order (`erase:p=0.5,scale=0.02-0.33`,
    /// `jitter:brightness=0.2`; see [`crate::training::cameras::Augmentation::parse`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub augment: Vec<String>,
}

impl VisionSettings {
    /// The crop for frames of `height x width`: the asked one, else 7/8 of each side.
    pub fn crop_for(&self, height: usize, width: usize) -> [usize; 2] {
        self.crop
            .unwrap_or([(height * 7).div_ceil(8), (width * 7).div_ceil(8)])
    }
}

/// One camera of an image-conditioned run: the dataset's image feature, its frames' size and the
/// encoder that reads its (cropped) frames.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraInput {
    /// The image feature.
    pub name: String,
    /// `[height, width, channels]` of the dataset's frames (before cropping).
    pub frame: [usize; 3],
    /// The encoder.
    pub encoder: EncoderConfig,
}
