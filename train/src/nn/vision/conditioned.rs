//! An image-conditioned noise predictor ([`ImageConditionedNet`]): one encoder per camera and the
//! U-Net, over one flat parameter vector, trained end to end. Each of the To observed steps
//! contributes `[camera 0's features, camera 1's, ..., the low-dim state]` to the U-Net's global
//! condition (diffusion_policy's `obs_as_global_cond`, its encoder's concatenation per step). The
//! encoders alone ([`CameraEncoders`]) also feed the fusion of `--fusion pooled` runs.

use super::config::EncoderConfig;
use super::encoder::{Encoder, EncoderTape};
use crate::error::{Error, Result};
use crate::nn::spec::{ParamLayout, ParamSpec, UnetConfig};
use crate::nn::unet::{NetInput, Network, Tape};

/// One camera: its name (the dataset's image feature) and its encoder.
#[derive(Debug, Clone)]
struct Camera {
    name: String,
    encoder: Encoder,
}

/// The inputs of one forward pass over `B` rows.
#[derive(Debug, Clone, Copy)]
pub struct ImageInput<'a> {
    /// Per camera, `(B, To)` frames in row order (`(B * To, H, W, C)`, values in [-1, 1]).
    pub frames: &'a [&'a [f32]],
    /// `(B, To, low_dim)` normalized states (empty without low-dim observations).
    pub low_dim: &'a [f32],
    /// `(B, horizon, action_dim)` noisy chunks.
    pub sample: &'a [f32],
    /// The diffusion step of each row.
    pub timesteps: &'a [f32],
    /// Steps per chunk.
    pub horizon: usize,
}

/// The cameras' encoders of a policy: per observed step, `[camera 0's features, camera 1's, ...,
/// the low-dim state]`, with their parameters (each camera's under `obs_encoder.{camera}.`) in one
/// flat vector of their own.
#[derive(Debug, Clone)]
pub struct CameraEncoders {
    cameras: Vec<Camera>,
    obs_horizon: usize,
    low_dim: usize,
    layout: ParamLayout,
}

/// What [`CameraEncoders::encode`] keeps for [`CameraEncoders::backward`].
#[derive(Debug)]
pub struct EncodersTape(Vec<EncoderTape>);

impl CameraEncoders {
    /// The encoders of `cameras` (name and encoder shape each, in condition order) over
    /// `obs_horizon` steps beside `low_dim` state values.
    pub fn new(
        cameras: &[(String, EncoderConfig)],
        obs_horizon: usize,
        low_dim: usize,
    ) -> Result<CameraEncoders> {
        if cameras.is_empty() {
            return Err(Error::Setting {
                name: "cameras",
                value: "none".into(),
                reason: "an image-conditioned policy needs at least one image feature".into(),
            });
        }
        let mut specs = Vec::new();
        let cameras = cameras
            .iter()
            .map(|(name, config)| {
                let encoder = Encoder::new(config)?;
                specs.extend(encoder.layout().specs().iter().map(|spec| ParamSpec {
                    name: format!("obs_encoder.{name}.{}", spec.name),
                    ..spec.clone()
                }));
                Ok(Camera {
                    name: name.clone(),
                    encoder,
                })
            })
            .collect::<Result<Vec<Camera>>>()?;
        Ok(CameraEncoders {
            cameras,
            obs_horizon,
            low_dim,
            layout: ParamLayout::new(specs),
        })
    }

    /// Where each encoder parameter lives in their flat vector.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// The cameras' names, in condition order.
    pub fn camera_names(&self) -> impl Iterator<Item = &str> {
        self.cameras.iter().map(|c| c.name.as_str())
    }

    /// The widths of one observed step's parts: each camera's features, then the low-dim state.
    pub fn parts(&self) -> Vec<usize> {
        self.cameras
            .iter()
            .map(|c| c.encoder.config().features)
            .chain([self.low_dim])
            .collect()
    }

    /// The width of one observed step.
    pub fn per_step(&self) -> usize {
        self.parts().iter().sum()
    }

    /// Each camera's part of `params` (the encoders' own vector).
    fn split<'a>(&self, params: &'a [f32]) -> Result<Vec<&'a [f32]>> {
        if params.len() != self.layout.total() {
            return Err(Error::Shape {
                what: "camera encoders".into(),
                unit: "parameter",
                got: params.len(),
                expected: self.layout.total(),
            });
        }
        let mut rest = params;
        let mut encoders = Vec::with_capacity(self.cameras.len());
        for camera in &self.cameras {
            let (mine, next) = rest.split_at(camera.encoder.layout().total());
            encoders.push(mine);
            rest = next;
        }
        Ok(encoders)
    }

    /// The condition (`(rows, To x per-step width)`) of `rows` rows of frames and low-dim states,
    /// and the encoders' tapes.
    pub fn encode(
        &self,
        params: &[f32],
        frames: &[&[f32]],
        low_dim: &[f32],
        rows: usize,
    ) -> Result<(Vec<f32>, EncodersTape)> {
        let encoder_params = self.split(params)?;
        let steps = rows * self.obs_horizon;
        if frames.len() != self.cameras.len() {
            return Err(Error::Observation {
                what: "the frames",
                got: frames.len(),
                needs: self.cameras.len(),
                layout: "one frame batch per camera".into(),
            });
        }
        if low_dim.len() != steps * self.low_dim {
            return Err(Error::Observation {
                what: "the low-dim state",
                got: low_dim.len(),
                needs: steps * self.low_dim,
                layout: format!("{rows} rows x To {} x {}", self.obs_horizon, self.low_dim),
            });
        }
        let mut features = Vec::with_capacity(self.cameras.len());
        let mut tapes = Vec::with_capacity(self.cameras.len());
        for ((camera, p), frames) in self.cameras.iter().zip(encoder_params).zip(frames) {
            if frames.len() != steps * camera.encoder.frame_len() {
                return Err(Error::Observation {
                    what: "a camera's frames",
                    got: frames.len(),
                    needs: steps * camera.encoder.frame_len(),
                    layout: format!(
                        "`{}`: {rows} rows x To {} frames",
                        camera.name, self.obs_horizon
                    ),
                });
            }
            let (f, tape) = camera.encoder.forward(p, frames)?;
            features.push(f);
            tapes.push(tape);
        }
        let mut cond = Vec::with_capacity(steps * self.per_step());
        for step in 0..steps {
            for (camera, f) in self.cameras.iter().zip(&features) {
                let width = camera.encoder.config().features;
                cond.extend_from_slice(&f[step * width..(step + 1) * width]);
            }
            cond.extend_from_slice(&low_dim[step * self.low_dim..(step + 1) * self.low_dim]);
        }
        Ok((cond, EncodersTape(tapes)))
    }

    /// The encoders' parameter gradients (flat, in their layout's order) given the gradient of
    /// the loss with respect to the condition [`CameraEncoders::encode`] made.
    pub fn backward(&self, params: &[f32], tape: &EncodersTape, dcond: &[f32]) -> Result<Vec<f32>> {
        let encoder_params = self.split(params)?;
        let per_step = self.per_step();
        let mut grads = Vec::with_capacity(self.layout.total());
        let mut offset = 0;
        for ((camera, p), encoder_tape) in self.cameras.iter().zip(&encoder_params).zip(&tape.0) {
            let width = camera.encoder.config().features;
            let dfeatures: Vec<f32> = dcond
                .chunks_exact(per_step)
                .flat_map(|step| &step[offset..offset + width])
                .copied()
                .collect();
            grads.extend(camera.encoder.backward(p, encoder_tape, &dfeatures)?);
            offset += width;
        }
        Ok(grads)
    }
}

/// What [`ImageConditionedNet::forward`] keeps for the backward pass.
#[derive(Debug)]
pub struct ImageTape {
    unet: Tape,
    encoders: EncodersTape,
}

/// The cameras' encoders and the U-Net as one network. The flat parameter vector holds the
/// U-Net's parameters first (under their own names), then each camera's encoder's under
/// `obs_encoder.{camera}.`.
#[derive(Debug, Clone)]
pub struct ImageConditionedNet {
    unet: Network,
    encoders: CameraEncoders,
    layout: ParamLayout,
}

impl ImageConditionedNet {
    /// The network for `cameras` (name and encoder shape each, in condition order), `obs_horizon`
    /// steps of `low_dim` state values, and the U-Net `unet`, whose global condition must be
    /// `obs_horizon x (features of every camera + low_dim)` wide.
    pub fn new(
        unet: &UnetConfig,
        cameras: &[(String, EncoderConfig)],
        obs_horizon: usize,
        low_dim: usize,
    ) -> Result<ImageConditionedNet> {
        let encoders = CameraEncoders::new(cameras, obs_horizon, low_dim)?;
        let per_step = encoders.per_step();
        if unet.global_cond_dim != obs_horizon * per_step {
            return Err(Error::Setting {
                name: "global condition",
                value: unet.global_cond_dim.to_string(),
                reason: format!(
                    "must be To x (camera features + low-dim state) = {obs_horizon} x {per_step}"
                ),
            });
        }
        let network = Network::new(unet)?;
        let specs: Vec<ParamSpec> = network
            .layout()
            .specs()
            .iter()
            .chain(encoders.layout().specs())
            .cloned()
            .collect();
        Ok(ImageConditionedNet {
            unet: network,
            encoders,
            layout: ParamLayout::new(specs),
        })
    }

    /// Where each parameter lives in the flat vector.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// The U-Net behind the encoders.
    pub fn unet(&self) -> &Network {
        &self.unet
    }

    /// The U-Net's part of `params`.
    pub fn unet_params<'a>(&self, params: &'a [f32]) -> Result<&'a [f32]> {
        Ok(self.split(params)?.0)
    }

    /// The cameras' names, in condition order.
    pub fn camera_names(&self) -> impl Iterator<Item = &str> {
        self.encoders.camera_names()
    }

    /// The U-Net's parameters, then the encoders', as slices of `params`.
    fn split<'a>(&self, params: &'a [f32]) -> Result<(&'a [f32], &'a [f32])> {
        if params.len() != self.layout.total() {
            return Err(Error::Shape {
                what: "image-conditioned network".into(),
                unit: "parameter",
                got: params.len(),
                expected: self.layout.total(),
            });
        }
        Ok(params.split_at(self.unet.layout().total()))
    }

    /// The U-Net's global condition (`(B, To x per-step width)`) for `rows` rows of frames and
    /// low-dim states: what sampling conditions every denoising step on.
    pub fn condition(
        &self,
        params: &[f32],
        frames: &[&[f32]],
        low_dim: &[f32],
        rows: usize,
    ) -> Result<Vec<f32>> {
        let (_, encoder_params) = self.split(params)?;
        Ok(self
            .encoders
            .encode(encoder_params, frames, low_dim, rows)?
            .0)
    }

    /// The noise (or sample) prediction for `input`, with the tape for the backward pass.
    pub fn forward(&self, params: &[f32], input: &ImageInput) -> Result<(Vec<f32>, ImageTape)> {
        let (unet_params, encoder_params) = self.split(params)?;
        let rows = input.timesteps.len();
        let (cond, encoders) =
            self.encoders
                .encode(encoder_params, input.frames, input.low_dim, rows)?;
        let (prediction, unet_tape) = self.unet.forward(
            unet_params,
            &NetInput {
                sample: input.sample,
                timesteps: input.timesteps,
                global_cond: &cond,
                horizon: input.horizon,
            },
        )?;
        Ok((
            prediction,
            ImageTape {
                unet: unet_tape,
                encoders,
            },
        ))
    }

    /// The gradient of every parameter (flat, in layout order) given the gradient of the loss
    /// with respect to the prediction.
    pub fn backward(&self, params: &[f32], tape: &ImageTape, dout: &[f32]) -> Result<Vec<f32>> {
        let (unet_params, encoder_params) = self.split(params)?;
        let (mut grads, dcond) =
            self.unet
                .backward_with_condition(unet_params, &tape.unet, dout)?;
        grads.extend(
            self.encoders
                .backward(encoder_params, &tape.encoders, &dcond)?,
        );
        Ok(grads)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::nn::spec::Preset;
    use crate::nn::vision::{EncoderConfig, EncoderKind};
    use crate::nn::weights::Weights;
    use dpdata_core::rng::Rng;

    /// The cameras of [`two_camera_net`].
    pub(crate) fn two_cameras() -> Vec<(String, EncoderConfig)> {
        let encoder = |size| {
            let mut config = EncoderKind::Small.config(size, size, 3);
            (config.base_width, config.group_size) = (8, 4);
            (config.keypoints, config.features) = (4, 6);
            config
        };
        vec![
            ("top".to_string(), encoder(12)),
            ("wrist".to_string(), encoder(10)),
        ]
    }

    /// A narrow network of two cameras, `top` of 12x12 and `wrist` of 10x10 frames (the small
    /// encoder, 6 features each), `to` frames and states of `low_dim` values a row, and the tiny
    /// U-Net on 16 x 2 chunks, with its initial parameters.
    pub(crate) fn two_camera_net(to: usize, low_dim: usize) -> (ImageConditionedNet, Vec<f32>) {
        let unet = Preset::Tiny.config(2, to * (6 + 6 + low_dim));
        let net = ImageConditionedNet::new(&unet, &two_cameras(), to, low_dim).expect("net");
        let params = Weights::init(net.layout().specs(), 5)
            .and_then(|w| w.flatten(net.layout()))
            .expect("params");
        (net, params)
    }

    /// Two cameras and a low-dim state through the whole network: the gradients of a few encoder
    /// parameters of each camera, and of the U-Net, against central differences of the loss.
    #[test]
    fn end_to_end_gradients_match_finite_differences() {
        let (to, low_dim, rows) = (2, 2, 3);
        let (net, params) = two_camera_net(to, low_dim);
        let mut rng = Rng::new(9);
        let mut uniform =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect() };
        let top = uniform(rows * to * 12 * 12 * 3);
        let wrist = uniform(rows * to * 10 * 10 * 3);
        let low = uniform(rows * to * low_dim);
        let sample = uniform(rows * 16 * 2);
        let probe = uniform(rows * 16 * 2);
        let frames: [&[f32]; 2] = [&top, &wrist];
        let input = ImageInput {
            frames: &frames,
            low_dim: &low,
            sample: &sample,
            timesteps: &[3.0, 50.0, 97.0],
            horizon: 16,
        };
        let loss = |p: &[f32]| -> f64 {
            let (out, _) = net.forward(p, &input).expect("forward");
            out.iter().zip(&probe).map(|(o, w)| f64::from(o * w)).sum()
        };
        let (_, tape) = net.forward(&params, &input).expect("forward");
        let grads = net.backward(&params, &tape, &probe).expect("backward");
        assert_eq!(grads.len(), net.layout().total());
        for name in [
            "obs_encoder.top.backbone.0.conv.weight",
            "obs_encoder.top.linear.weight",
            "obs_encoder.wrist.backbone.2.norm.bias",
            "obs_encoder.wrist.linear.bias",
            "final_conv.1.bias",
        ] {
            let slot = net.layout().slot(name).expect("slot");
            let i = slot.start + slot.len / 3;
            let what = format!("{name}[{}]", slot.len / 3);
            crate::nn::assert_central_difference(&loss, &params, i, grads[i], &what);
        }
        let wrong =
            ImageConditionedNet::new(&Preset::Tiny.config(2, 20), &two_cameras(), to, low_dim)
                .expect_err("a condition of the wrong width");
        assert!(wrong.to_string().contains("2 x 14"), "{wrong}");
    }
}
