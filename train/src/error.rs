//! Errors of the trainer: each names the file, run folder or setting involved.

use std::path::{Path, PathBuf};

/// What can go wrong while training, sampling or serving.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed (a shape mismatch is a bug or a bad checkpoint).
    #[error("tensor operation failed: {0}")]
    Candle(candle_core::Error),
    /// The dataset layer failed (reading chunks, normalizers, the sample task).
    #[error(transparent)]
    Schema(#[from] dpdata_schemas::Error),
    /// Reading or writing a file failed.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        error: std::io::Error,
    },
    /// A JSON file could not be parsed.
    #[error("{}: {error}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        error: serde_json::Error,
    },
    /// A checkpoint or run file that cannot be used (another model's, damaged, unreadable).
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A dataset the run cannot train on as asked.
    #[error("{}: {reason}", path.display())]
    Dataset {
        /// The dataset folder.
        path: PathBuf,
        /// Why, and what to change.
        reason: String,
    },
    /// `--resume` of a run folder that the request does not continue.
    #[error("{}: {reason}", run.display())]
    Resume {
        /// The run folder.
        run: PathBuf,
        /// Why, naming the flag.
        reason: String,
    },
    /// The loss stopped being a number.
    #[error("training diverged at step {step} (loss {loss}); lower --lr")]
    Diverged {
        /// The step.
        step: usize,
        /// Its loss.
        loss: f64,
    },
    /// A setting, flag or model shape that cannot be used.
    #[error("{name} {value} {reason}")]
    Setting {
        /// The setting, as the user knows it (`down_dims`, `--steps`).
        name: &'static str,
        /// Its value.
        value: String,
        /// What it must be instead, naming the fix where known.
        reason: String,
    },
    /// A buffer with the wrong number of values for the model or the batch (a caller's bug).
    #[error("{what}: {got} {unit} values, expected {expected}")]
    Shape {
        /// What was given the values (`U-Net`, `AdamW`), with the shape it works on.
        what: String,
        /// What the values are (`parameter`, `sample`, `gradient`).
        unit: &'static str,
        /// How many there were.
        got: usize,
        /// How many it needs.
        expected: usize,
    },
    /// A parameter the model needs is not among the weights.
    #[error("missing parameter `{name}`")]
    MissingParameter {
        /// Its `state_dict` name.
        name: String,
    },
    /// A parameter whose shape is not the one the model needs.
    #[error("`{name}` has shape {got:?}, the model needs {expected:?}")]
    ParameterShape {
        /// Its `state_dict` name.
        name: String,
        /// Its shape.
        got: Vec<usize>,
        /// The model's.
        expected: Vec<usize>,
    },
    /// An observation the policy cannot sample at (a request's or a caller's).
    #[error("{what} has {got} values, the policy needs {needs} ({layout})")]
    Observation {
        /// Which observation (`observation`, `an observation row`).
        what: &'static str,
        /// Its values.
        got: usize,
        /// The policy's.
        needs: usize,
        /// How the policy's values are made up (the features or `To x obs_dim`).
        layout: String,
    },
    /// A request without any observation rows.
    #[error("no observation rows")]
    NoObservation,
    /// An episode the dataset's chunks do not have.
    #[error("the dataset has no episode {episode}")]
    Episode {
        /// The episode index asked for.
        episode: i64,
    },
    /// A frame of an episode that has no chunk row.
    #[error("episode {episode} has chunk rows for frames {first}..={last}, not {frame}")]
    Frame {
        /// The episode.
        episode: i64,
        /// The frame asked for.
        frame: i64,
        /// The episode's first frame with a chunk row.
        first: i64,
        /// Its last.
        last: i64,
    },
    /// A chunk row's observed frame that a camera does not hold (chunks made from another
    /// dataset than the frames).
    #[error("camera `{camera}` has no frame {index} (it holds {frames}); are the chunks from this dataset?")]
    CameraFrame {
        /// The camera's feature name.
        camera: String,
        /// The global frame index asked for.
        index: i64,
        /// Frames it holds.
        frames: usize,
    },
    /// A run whose observations or actions do not fit the simulator it is evaluated in.
    #[error("{simulator} {needs}; this run has obs_dim {obs_dim} and action_dim {action_dim}")]
    Environment {
        /// The simulator.
        simulator: &'static str,
        /// What it gives and takes.
        needs: String,
        /// The run's observation width.
        obs_dim: usize,
        /// The run's action width.
        action_dim: usize,
    },
    /// An instruction a run cannot be conditioned on.
    #[error("instruction {task:?}: {reason}")]
    Instruction {
        /// The instruction, as given.
        task: String,
        /// Why, naming the fix where known.
        reason: String,
    },
    /// gym-pusht (embedded Python) could not be loaded, raised an error or gave a bad frame.
    #[error("gym-pusht failed: {0}")]
    Simulator(SimulatorError),
}

/// A candle error, said once: its message is in this one's (not also its source, which `{:#}`
/// would print a second time).
impl From<candle_core::Error> for Error {
    fn from(error: candle_core::Error) -> Self {
        Error::Candle(error)
    }
}

/// What went wrong in gym-pusht, run through the embedded Python.
#[derive(Debug, thiserror::Error)]
pub enum SimulatorError {
    /// The bridge could not be loaded: gym-pusht is missing (the message says how to install
    /// it), or Python raised while loading it.
    #[error("{0}")]
    Unavailable(String),
    /// Python raised while resetting, stepping or rendering.
    #[error("{0}")]
    Raised(String),
    /// A rendered frame of another size than the camera's.
    #[error("gym-pusht rendered {bytes} bytes, not a {side}x{side} RGB frame")]
    Frame {
        /// The bytes it rendered.
        bytes: usize,
        /// The camera's side, in pixels.
        side: usize,
    },
}

impl Error {
    /// A checkpoint error on `path`.
    pub fn checkpoint(path: &Path, reason: impl Into<String>) -> Error {
        Error::Checkpoint {
            path: path.to_path_buf(),
            reason: reason.into(),
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: &Path, source: std::io::Error) -> Error {
        Error::Io {
            path: path.to_path_buf(),
            error: source,
        }
    }

    /// Camera frames given to a run that conditions on its state only.
    pub fn frames_for_state_run(got: usize) -> Error {
        Error::Observation {
            what: "camera frames",
            got,
            needs: 0,
            layout: "none: the run conditions on its state only".into(),
        }
    }

    /// A JSON error on `path`.
    pub fn json(path: &Path, source: serde_json::Error) -> Error {
        Error::Json {
            path: path.to_path_buf(),
            error: source,
        }
    }
}

/// The trainer's result type.
pub type Result<T> = std::result::Result<T, Error>;

impl From<dpdata_media::Error> for Error {
    /// A frame's or video's error, as the dataset format says it.
    fn from(error: dpdata_media::Error) -> Self {
        Error::Schema(error.into())
    }
}
