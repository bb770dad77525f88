//! A noise predictor whose condition is fused ([`FusedNet`]): the observation (the cameras'
//! encoders, when there are cameras, and the low-dim state) and the instruction reach the U-Net's
//! global condition either concatenated (`--fusion concat`, the instruction's vector after the
//! observation) or as tokens fused by [`Fusion`] and pooled (`--fusion pooled`; under `--fusion
//! cross` the fused tokens follow, for the U-Net's blocks to attend to). The instruction is
//! a frozen encoder's vector per row, or a learned row of a table indexed by task (`text.table`).

use super::{Fusion, FusionConfig, FusionSettings, FusionTape};
use crate::error::{Error, Result};
use crate::nn::spec::{Init, ParamLayout, ParamSpec, UnetConfig};
use crate::nn::unet::{NetInput, Network, Tape};
use crate::nn::vision::{CameraEncoders, EncoderConfig, EncodersTape};

/// Each row's instruction, as a [`FusedNet`] takes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TextRows<'a> {
    /// The run reads no instruction.
    None,
    /// A frozen encoder's vector per row, `(rows, dim)`.
    Vectors(&'a [f32]),
    /// The task of each row, a row of the learned table.
    Tasks(&'a [usize]),
}

impl<'a> TextRows<'a> {
    /// The rows `range` of `rows` rows.
    pub fn rows(self, rows: usize, range: std::ops::Range<usize>) -> TextRows<'a> {
        match self {
            TextRows::None => TextRows::None,
            TextRows::Vectors(v) => {
                let width = v.len() / rows.max(1);
                TextRows::Vectors(&v[range.start * width..range.end * width])
            }
            TextRows::Tasks(t) => TextRows::Tasks(&t[range]),
        }
    }
}

/// The instruction input of a [`FusedNet`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextShape {
    /// None.
    None,
    /// A frozen encoder's vectors of this width.
    Vectors(usize),
    /// A learned table of `tasks` rows of `dim` values.
    Table {
        /// Rows (the run's tasks).
        tasks: usize,
        /// Values per row.
        dim: usize,
    },
}

impl TextShape {
    /// The width of one row's instruction vector (0 for none).
    pub fn dim(self) -> usize {
        match self {
            TextShape::None => 0,
            TextShape::Vectors(dim) | TextShape::Table { dim, .. } => dim,
        }
    }
}

/// The inputs of one forward pass over `B` rows.
#[derive(Debug, Clone, Copy)]
pub struct FusedInput<'a> {
    /// Per camera, `(B, To)` frames in row order (none without cameras).
    pub frames: &'a [&'a [f32]],
    /// `(B, To, low_dim)` normalized states.
    pub low_dim: &'a [f32],
    /// Each row's instruction.
    pub text: TextRows<'a>,
    /// `(B, horizon, action_dim)` noisy chunks.
    pub sample: &'a [f32],
    /// The diffusion step of each row.
    pub timesteps: &'a [f32],
    /// Steps per chunk.
    pub horizon: usize,
}

/// What [`FusedNet::forward`] keeps for [`FusedNet::backward`].
#[derive(Debug)]
pub struct FusedTape {
    rows: usize,
    unet: Tape,
    encoded: Encoded,
}

/// The tapes of the parts before the U-Net, and each row's task (for the table's gradient).
#[derive(Debug)]
struct Encoded {
    encoders: Option<EncodersTape>,
    fusion: Option<FusionTape>,
    tasks: Vec<usize>,
}

/// The observation's encoders, the fusion and the U-Net as one network. The flat parameter vector
/// holds the U-Net's parameters, then the cameras' encoders' (`obs_encoder.{camera}.`), the
/// fusion's (`fusion.`) and the instruction table (`text.table`), each when the network has it.
#[derive(Debug, Clone)]
pub struct FusedNet {
    unet: Network,
    encoders: Option<CameraEncoders>,
    fusion: Option<Fusion>,
    text: TextShape,
    obs_horizon: usize,
    low_dim: usize,
    layout: ParamLayout,
    /// Where the encoders', fusion's and table's parameters start.
    offsets: [usize; 3],
}

impl FusedNet {
    /// The network over `cameras` (none: the state alone), `obs_horizon` steps of `low_dim`
    /// state values and the instruction `text`, fused as `settings` say (none: concatenated), into
    /// the U-Net `unet`, whose global condition must be as wide as the fused condition and whose
    /// context the fusion's tokens under `cross` ([`FusionSettings::context`]).
    pub fn new(
        unet: &UnetConfig,
        cameras: &[(String, EncoderConfig)],
        (obs_horizon, low_dim): (usize, usize),
        text: TextShape,
        settings: Option<&FusionSettings>,
    ) -> Result<FusedNet> {
        let encoders = (!cameras.is_empty())
            .then(|| CameraEncoders::new(cameras, obs_horizon, low_dim))
            .transpose()?;
        let parts = match &encoders {
            Some(e) => e.parts(),
            None => vec![low_dim],
        };
        let fusion = match settings {
            Some(settings) => {
                let mut inputs: Vec<usize> = parts
                    .iter()
                    .filter(|w| **w > 0)
                    .map(|w| w * obs_horizon)
                    .collect();
                if text.dim() > 0 {
                    inputs.push(text.dim());
                }
                Some(Fusion::new(&FusionConfig::new(settings, inputs))?)
            }
            None if text == TextShape::None => {
                return Err(Error::Setting {
                    name: "fusion",
                    value: "concat".into(),
                    reason: "without an instruction is the plain network, not a fused one".into(),
                })
            }
            None => None,
        };
        let width = match &fusion {
            Some(f) => f.config().width,
            None => obs_horizon * parts.iter().sum::<usize>() + text.dim(),
        };
        let context = fusion
            .as_ref()
            .zip(settings)
            .and_then(|(f, s)| s.context(f.tokens()));
        if unet.context != context {
            return Err(Error::Setting {
                name: "U-Net context",
                value: format!("{:?}", unet.context),
                reason: format!("must be the fusion's tokens {context:?}"),
            });
        }
        if unet.global_cond_dim != width {
            return Err(Error::Setting {
                name: "global condition",
                value: unet.global_cond_dim.to_string(),
                reason: format!("must be the fused condition's width {width}"),
            });
        }
        let network = Network::new(unet)?;
        let mut specs: Vec<ParamSpec> = network.layout().specs().to_vec();
        let mut offsets = [0; 3];
        offsets[0] = network.layout().total();
        if let Some(e) = &encoders {
            specs.extend(e.layout().specs().iter().cloned());
        }
        offsets[1] = offsets[0] + encoders.as_ref().map_or(0, |e| e.layout().total());
        if let Some(f) = &fusion {
            specs.extend(f.layout().specs().iter().map(|spec| ParamSpec {
                name: format!("fusion.{}", spec.name),
                ..spec.clone()
            }));
        }
        offsets[2] = offsets[1] + fusion.as_ref().map_or(0, |f| f.layout().total());
        if let TextShape::Table { tasks, dim } = text {
            if tasks == 0 {
                return Err(Error::Setting {
                    name: "--text-encoder",
                    value: "table".into(),
                    reason: "needs at least one task in the dataset".into(),
                });
            }
            // torch's nn.Embedding starts from N(0, 1).
            specs.push(ParamSpec {
                name: "text.table".into(),
                shape: vec![tasks, dim],
                init: Init::Normal { std: 1.0 },
            });
        }
        Ok(FusedNet {
            unet: network,
            encoders,
            fusion,
            text,
            obs_horizon,
            low_dim,
            layout: ParamLayout::new(specs),
            offsets,
        })
    }

    /// Where each parameter lives in the flat vector.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// The U-Net behind the fusion.
    pub fn unet(&self) -> &Network {
        &self.unet
    }

    /// The U-Net's, encoders', fusion's and table's parts of `params`.
    fn split<'a>(&self, params: &'a [f32]) -> Result<[&'a [f32]; 4]> {
        if params.len() != self.layout.total() {
            return Err(Error::Shape {
                what: "fused network".into(),
                unit: "parameter",
                got: params.len(),
                expected: self.layout.total(),
            });
        }
        let [a, b, c] = self.offsets;
        Ok([&params[..a], &params[a..b], &params[b..c], &params[c..]])
    }

    /// The width of one row's observation condition (`To x` the per-step parts).
    fn obs_width(&self) -> usize {
        self.obs_horizon
            * self
                .encoders
                .as_ref()
                .map_or(self.low_dim, |e| e.per_step())
    }

    /// The widths of one step's parts (cameras' features, then the state).
    fn parts(&self) -> Vec<usize> {
        self.encoders
            .as_ref()
            .map_or(vec![self.low_dim], |e| e.parts())
    }

    /// Each row's instruction vector, `(rows, dim)`, and the rows' tasks (for the table).
    fn text_values(
        &self,
        table: &[f32],
        text: TextRows,
        rows: usize,
    ) -> Result<(Vec<f32>, Vec<usize>)> {
        let mismatch = |got: usize, needs: usize, layout: String| Error::Observation {
            what: "the instructions",
            got,
            needs,
            layout,
        };
        match (self.text, text) {
            (TextShape::None, TextRows::None) => Ok((Vec::new(), Vec::new())),
            (TextShape::Vectors(dim), TextRows::Vectors(v)) => {
                if v.len() != rows * dim {
                    return Err(mismatch(
                        v.len(),
                        rows * dim,
                        format!("{rows} rows x an encoder's {dim} values"),
                    ));
                }
                Ok((v.to_vec(), Vec::new()))
            }
            (TextShape::Table { tasks, dim }, TextRows::Tasks(ids)) => {
                if ids.len() != rows {
                    return Err(mismatch(
                        ids.len(),
                        rows,
                        format!("one task per row of {rows}"),
                    ));
                }
                let mut out = Vec::with_capacity(rows * dim);
                for &id in ids {
                    if id >= tasks {
                        return Err(mismatch(id, tasks, "a task of the run's table".into()));
                    }
                    out.extend_from_slice(&table[id * dim..][..dim]);
                }
                Ok((out, ids.to_vec()))
            }
            (shape, _) => Err(mismatch(
                0,
                shape.dim(),
                format!("the run's instruction input is {shape:?}"),
            )),
        }
    }

    /// The global condition of `rows` rows, with the tapes of the encoders and the fusion.
    fn encode(
        &self,
        params: &[f32],
        frames: &[&[f32]],
        low_dim: &[f32],
        text: TextRows,
        rows: usize,
    ) -> Result<(Vec<f32>, Encoded)> {
        let [_, encoder_params, fusion_params, table] = self.split(params)?;
        let (obs, encoders) = match &self.encoders {
            Some(e) => {
                let (cond, tape) = e.encode(encoder_params, frames, low_dim, rows)?;
                (cond, Some(tape))
            }
            None => {
                if !frames.is_empty() {
                    return Err(Error::frames_for_state_run(frames.len()));
                }
                if low_dim.len() != rows * self.obs_width() {
                    return Err(Error::Observation {
                        what: "the low-dim state",
                        got: low_dim.len(),
                        needs: rows * self.obs_width(),
                        layout: format!("{rows} rows x To {} x {}", self.obs_horizon, self.low_dim),
                    });
                }
                (low_dim.to_vec(), None)
            }
        };
        let (text, tasks) = self.text_values(table, text, rows)?;
        let Some(fusion) = &self.fusion else {
            let (ow, tw) = (self.obs_width(), self.text.dim());
            let mut cond = Vec::with_capacity(rows * (ow + tw));
            for b in 0..rows {
                cond.extend_from_slice(&obs[b * ow..][..ow]);
                cond.extend_from_slice(&text[b * tw..][..tw]);
            }
            return Ok((
                cond,
                Encoded {
                    encoders,
                    fusion: None,
                    tasks,
                },
            ));
        };
        let mut tokens = self.obs_tokens(&obs, rows);
        if self.text.dim() > 0 {
            tokens.push(text);
        }
        let inputs: Vec<&[f32]> = tokens.iter().map(Vec::as_slice).collect();
        let (pooled, tape) = fusion.forward(fusion_params, &inputs)?;
        Ok((
            pooled,
            Encoded {
                encoders,
                fusion: Some(tape),
                tasks,
            },
        ))
    }

    /// The observation's tokens: each non-empty part over the To steps, `(rows, To x width)`.
    fn obs_tokens(&self, obs: &[f32], rows: usize) -> Vec<Vec<f32>> {
        let parts = self.parts();
        let per_step: usize = parts.iter().sum();
        let mut offset = 0;
        let mut tokens = Vec::new();
        for width in parts {
            if width > 0 {
                let token: Vec<f32> = obs
                    .chunks_exact(per_step)
                    .take(rows * self.obs_horizon)
                    .flat_map(|step| &step[offset..offset + width])
                    .copied()
                    .collect();
                tokens.push(token);
            }
            offset += width;
        }
        tokens
    }

    /// The inverse of [`FusedNet::obs_tokens`] for gradients: the tokens' gradients back in the
    /// observation condition's layout.
    fn obs_gradient(&self, dtokens: &[Vec<f32>], rows: usize) -> Vec<f32> {
        let parts = self.parts();
        let per_step: usize = parts.iter().sum();
        let mut dobs = vec![0.0f32; rows * self.obs_horizon * per_step];
        let (mut offset, mut token) = (0, 0);
        for width in parts {
            if width > 0 {
                for (step, values) in dtokens[token].chunks_exact(width).enumerate() {
                    dobs[step * per_step + offset..][..width].copy_from_slice(values);
                }
                token += 1;
            }
            offset += width;
        }
        dobs
    }

    /// The U-Net's global condition for `rows` rows: what sampling conditions every denoising step
    /// on.
    pub fn condition(
        &self,
        params: &[f32],
        frames: &[&[f32]],
        low_dim: &[f32],
        text: TextRows,
        rows: usize,
    ) -> Result<Vec<f32>> {
        Ok(self.encode(params, frames, low_dim, text, rows)?.0)
    }

    /// The noise (or sample) prediction for `input`, with the tape for the backward pass.
    pub fn forward(&self, params: &[f32], input: &FusedInput) -> Result<(Vec<f32>, FusedTape)> {
        let rows = input.timesteps.len();
        let (cond, encoded) = self.encode(params, input.frames, input.low_dim, input.text, rows)?;
        let (prediction, unet) = self.unet.forward(
            self.split(params)?[0],
            &NetInput {
                sample: input.sample,
                timesteps: input.timesteps,
                global_cond: &cond,
                horizon: input.horizon,
            },
        )?;
        let tape = FusedTape {
            rows,
            unet,
            encoded,
        };
        Ok((prediction, tape))
    }

    /// The gradient of every parameter (flat, in layout order) given the gradient of the loss
    /// with respect to the prediction. The frozen encoder's vectors get none; the table's rows
    /// get the sum over the rows of their task.
    pub fn backward(&self, params: &[f32], tape: &FusedTape, dout: &[f32]) -> Result<Vec<f32>> {
        let [unet_params, encoder_params, fusion_params, _] = self.split(params)?;
        let (mut grads, dcond) =
            self.unet
                .backward_with_condition(unet_params, &tape.unet, dout)?;
        let rows = tape.rows;
        let (dobs, dtext, dfusion) = match (&self.fusion, &tape.encoded.fusion) {
            (Some(fusion), Some(fusion_tape)) => {
                let (g, mut dinputs) = fusion.backward(fusion_params, fusion_tape, &dcond)?;
                let dtext = if self.text.dim() > 0 {
                    dinputs.pop().unwrap_or_default()
                } else {
                    Vec::new()
                };
                (self.obs_gradient(&dinputs, rows), dtext, g)
            }
            _ => {
                let (ow, tw) = (self.obs_width(), self.text.dim());
                let (mut dobs, mut dtext) = (Vec::new(), Vec::new());
                for row in dcond.chunks_exact(ow + tw) {
                    dobs.extend_from_slice(&row[..ow]);
                    dtext.extend_from_slice(&row[ow..]);
                }
                (dobs, dtext, Vec::new())
            }
        };
        if let (Some(encoders), Some(encoders_tape)) = (&self.encoders, &tape.encoded.encoders) {
            grads.extend(encoders.backward(encoder_params, encoders_tape, &dobs)?);
        }
        grads.extend(dfusion);
        if let TextShape::Table { tasks, dim } = self.text {
            let mut dtable = vec![0.0f32; tasks * dim];
            for (&task, d) in tape.encoded.tasks.iter().zip(dtext.chunks_exact(dim)) {
                dtable[task * dim..][..dim]
                    .iter_mut()
                    .zip(d)
                    .for_each(|(g, v)| *g += v);
            }
            grads.extend(dtable);
        }
        Ok(grads)
    }
}
