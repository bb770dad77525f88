//! The augment config (`augment.toml`): a seed and an ordered list of `[[steps]]`, each with its kind's
//! keys and an optional selection of the episodes it applies to.

use std::collections::BTreeMap;
use std::path::Path;

use dpdata_core::key_value::OutOfRange;
use dpdata_core::random_erasing::{EraseValue, RandomErasing};
use dpdata_schemas::config::with_suggestion;
use dpdata_schemas::limits::MAX_COPIES;
use dpdata_schemas::selection::EpisodeSelection;
use dpdata_schemas::Error as FormatError;
use serde::{Deserialize, Serialize};

use crate::Result;

/// The step kinds, as `kind = "..."` names them.
pub const STEP_KINDS: [&str; 4] = ["mirror", "erase", "perturb", "balance"];

/// The whole augment config.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AugmentConfig {
    /// Seed of every random draw (per step, episode, frame and camera).
    pub seed: u64,
    /// The steps, run in order; each sees the episodes the steps before it left.
    pub steps: Vec<StepConfig>,
}

/// One step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum StepConfig {
    /// A reflection of states, actions, images and task text.
    Mirror(MirrorConfig),
    /// Random erasing of camera images, in `copies` new episodes per selected episode.
    Erase(EraseConfig),
    /// Time-warped, smoothly jittered copies (validate them in a simulator).
    Perturb(PerturbConfig),
    /// New episodes for under-covered behaviour modes (mirror, perturb, duplicate) and sampling weights.
    Balance(Box<BalanceConfig>),
}

impl StepConfig {
    /// The `kind` name.
    pub fn kind(&self) -> &'static str {
        match self {
            StepConfig::Mirror(_) => "mirror",
            StepConfig::Erase(_) => "erase",
            StepConfig::Perturb(_) => "perturb",
            StepConfig::Balance(_) => "balance",
        }
    }

    /// Its `where` predicate over the source dataset's episode table.
    pub fn filter(&self) -> Option<&str> {
        match self {
            StepConfig::Mirror(m) => m.filter.as_deref(),
            StepConfig::Erase(e) => e.filter.as_deref(),
            StepConfig::Perturb(p) => p.filter.as_deref(),
            StepConfig::Balance(_) => None,
        }
    }

    /// The episodes it applies to (`None`: every episode present when it runs).
    pub fn episodes(&self) -> Option<&str> {
        match self {
            StepConfig::Mirror(m) => m.episodes.as_deref(),
            StepConfig::Erase(e) => e.episodes.as_deref(),
            StepConfig::Perturb(p) => p.episodes.as_deref(),
            StepConfig::Balance(_) => None,
        }
    }
}

/// `feature` and some of its dims.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DimsRef {
    /// A vector feature.
    pub feature: String,
    /// Dims of it, in order.
    pub dims: Vec<usize>,
}

/// The mirror line (2-D) or plane (3-D): the points `x` with `normal . x = offset`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneConfig {
    /// Its normal (2 or 3 numbers, any length but zero).
    pub normal: Vec<f64>,
    /// `normal . x` on the line or plane.
    #[serde(default)]
    pub offset: f64,
}

/// How an angle is kept in range after mirroring.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AngleWrap {
    /// As computed.
    #[default]
    None,
    /// Into [0, 2 pi).
    ZeroToTwoPi,
    /// Into [-pi, pi).
    MinusPiToPi,
}

/// A planar angle dim: `theta' = 2 phi - theta - 2 symmetry_axis` for a mirror line at angle `phi`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AngleConfig {
    /// A vector feature.
    pub feature: String,
    /// The angle's dim (radians).
    pub dim: usize,
    /// The body axis (radians, body frame) the object is symmetric about; 0 = its x axis.
    #[serde(default)]
    pub symmetry_axis: f64,
    /// Range kept after mirroring.
    #[serde(default)]
    pub wrap: AngleWrap,
}

/// The order of a quaternion's four dims.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum QuaternionOrder {
    /// x, y, z, w (ROS `geometry_msgs/Quaternion`).
    #[default]
    Xyzw,
    /// w, x, y, z.
    Wxyz,
}

/// A unit quaternion (orientation) across four dims; needs a 3-D plane.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuaternionConfig {
    /// A vector feature.
    pub feature: String,
    /// Its four dims in `order`.
    pub dims: Vec<usize>,
    /// `xyzw` or `wxyz`.
    #[serde(default)]
    pub order: QuaternionOrder,
}

/// Two blocks of dims that trade places (left and right arms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SwapConfig {
    /// A vector feature.
    pub feature: String,
    /// One block.
    pub a: Vec<usize>,
    /// The other, as long.
    pub b: Vec<usize>,
}

/// A planar rigid body whose keypoints are recomputed from its mirrored pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidBodyConfig {
    /// The vector feature holding the keypoints.
    pub feature: String,
    /// The keypoints' dims, `x0, y0, x1, y1, ...`.
    pub keypoints: Vec<usize>,
    /// The keypoints in the body frame, `[x, y]` each: `world = R(theta) local + position`.
    pub local: Vec<[f64; 2]>,
    /// The point (body frame) the simulator rotates the body about when its pose is set (pymunk:
    /// the centre of gravity); `[0, 0]` mirrors the position as a point.
    #[serde(default)]
    pub pivot: [f64; 2],
    /// The body axis (radians, body frame) the body's shape is symmetric about.
    #[serde(default)]
    pub symmetry_axis: f64,
}

/// An image map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageMap {
    /// Columns reversed: `out[i, j] = in[i, W-1-j]`.
    FlipH,
    /// Rows reversed: `out[i, j] = in[H-1-i, j]`.
    FlipV,
    /// `out[i, j] = in[j, i]` (square images).
    Transpose,
    /// `out[i, j] = in[N-1-j, N-1-i]` (square images).
    AntiTranspose,
}

/// `kind = "mirror"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MirrorConfig {
    /// The episodes it applies to, for example `"0-39"`; all when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<String>,
    /// A SQL predicate over the source dataset's episode table (`dpdata episodes` lists its
    /// columns), instead of `episodes`: the source episodes it matches, e.g. `"mode = 1"`.
    #[serde(default, rename = "where", skip_serializing_if = "Option::is_none")]
    pub filter: Option<String>,
    /// The mirror line or plane.
    pub plane: PlaneConfig,
    /// Dims that form 2-D or 3-D points (positions, absolute targets).
    #[serde(default)]
    pub points: Vec<DimsRef>,
    /// Dims that form 2-D or 3-D directions (velocities, delta actions): the linear part only.
    #[serde(default)]
    pub directions: Vec<DimsRef>,
    /// Planar angles.
    #[serde(default)]
    pub angles: Vec<AngleConfig>,
    /// Quaternions.
    #[serde(default)]
    pub quaternions: Vec<QuaternionConfig>,
    /// Blocks of dims swapped after the other maps.
    #[serde(default)]
    pub swaps: Vec<SwapConfig>,
    /// Dims whose sign flips (joints of a kinematically symmetric robot).
    #[serde(default)]
    pub negate: Vec<DimsRef>,
    /// Rigid bodies given by keypoints.
    #[serde(default)]
    pub rigid_bodies: Vec<RigidBodyConfig>,
    /// The map of every camera, by image feature.
    #[serde(default)]
    pub images: BTreeMap<String, ImageMap>,
    /// Words of the task text swapped both ways (`left = "right"`).
    #[serde(default)]
    pub words: BTreeMap<String, String>,
}

/// `kind = "erase"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EraseConfig {
    /// The episodes it applies to; all when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<String>,
    /// A SQL predicate over the source dataset's episode table (`dpdata episodes` lists its
    /// columns), instead of `episodes`: the source episodes it matches, e.g. `"mode = 1"`.
    #[serde(default, rename = "where", skip_serializing_if = "Option::is_none")]
    pub filter: Option<String>,
    /// Erased copies of each selected episode.
    #[serde(default = "one")]
    pub copies: usize,
    /// The cameras (image features) erased; every image feature when empty.
    #[serde(default)]
    pub cameras: Vec<String>,
    /// Probability that an image is erased at all.
    #[serde(default = "RandomErasing::default_p")]
    pub p: f64,
    /// Range of the erased area as a fraction of the image.
    #[serde(default = "RandomErasing::default_scale")]
    pub scale: [f64; 2],
    /// Range of the box's aspect ratio (height / width), drawn log-uniformly.
    #[serde(default = "RandomErasing::default_ratio")]
    pub ratio: [f64; 2],
    /// The fill: a byte for every channel, a byte per channel, or `"random"` (uniform bytes).
    #[serde(default)]
    pub value: EraseValue,
}

fn one() -> usize {
    1
}

/// `kind = "perturb"`: each copy replays the episode at a speed drawn from `speed` (resampled on the
/// frame grid: vectors interpolated linearly, images from the nearest frame) with an offset of at
/// most `jitter` (data units) added to the `points` dims at the first frame, tapering smoothly to zero
/// at the last.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerturbConfig {
    /// The episodes it applies to; all when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<String>,
    /// A SQL predicate over the source dataset's episode table (`dpdata episodes` lists its
    /// columns), instead of `episodes`: the source episodes it matches, e.g. `"mode = 1"`.
    #[serde(default, rename = "where", skip_serializing_if = "Option::is_none")]
    pub filter: Option<String>,
    /// Perturbed copies of each selected episode.
    #[serde(default = "one")]
    pub copies: usize,
    /// Range of the replay speed (1 = as recorded; 1.2 is 20 % faster, fewer frames).
    #[serde(default = "default_speed")]
    pub speed: [f64; 2],
    /// Largest offset of the start per dim, in the data's units (0: time-warp only).
    #[serde(default = "default_jitter")]
    pub jitter: f64,
    /// Dims moved by the offset, the same offset for each group (a state and its absolute target);
    /// default: the state dims the actions are relative to and the action dims.
    #[serde(default)]
    pub points: Vec<DimsRef>,
}

fn default_speed() -> [f64; 2] {
    [0.8, 1.2]
}

fn default_jitter() -> f64 {
    0.01
}

impl Default for PerturbConfig {
    fn default() -> Self {
        PerturbConfig {
            episodes: None,
            filter: None,
            copies: 1,
            speed: default_speed(),
            jitter: default_jitter(),
            points: Vec::new(),
        }
    }
}

/// A generator of the balance step, in the order they are trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Generator {
    /// The configured mirror of episodes from other modes, kept when the mirrored episode is labelled
    /// into an under-covered mode (and validates).
    Mirror,
    /// Perturbed copies of an under-covered mode's own episodes, kept when they validate.
    Perturb,
    /// Copies of an under-covered mode's episodes (adds no information; for trainers without weights).
    Duplicate,
    /// Mode-balanced sampling weights in the chunk table's `weight` column (no new episodes).
    Reweight,
}

impl Generator {
    /// Its name in the config and in lineages.
    pub fn name(self) -> &'static str {
        match self {
            Generator::Mirror => "mirror",
            Generator::Perturb => "perturb",
            Generator::Duplicate => "duplicate",
            Generator::Reweight => "reweight",
        }
    }
}

/// `kind = "balance"`: label every episode's mode, then fill the modes up to `target` shares with the
/// generators in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BalanceConfig {
    /// The path modes are found on (`FEATURE:DIMS`); default: the modes saved by `dpdata modes`,
    /// else the state dims the actions are relative to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// k-means modes: `"auto"` or a count.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k: Option<String>,
    /// Label by this rule instead of k-means (the keys of a `dpdata modes --rule` file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rule: Option<dpdata_modes::episodes::ModeRule>,
    /// Target share of each mode (summing to 1); uniform when empty.
    #[serde(default)]
    pub target: Vec<f64>,
    /// The generators, most trusted first.
    #[serde(default = "default_generators")]
    pub generators: Vec<Generator>,
    /// The mirror the `mirror` generator applies (the keys of a mirror step, without `episodes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mirror: Option<MirrorConfig>,
    /// The perturbation of the `perturb` generator (`episodes` and `copies` unused).
    #[serde(default)]
    pub perturb: PerturbConfig,
    /// Perturbations tried per episode needed before giving up.
    #[serde(default = "default_tries")]
    pub tries: usize,
    /// Without a simulator: keep perturbed episodes anyway, flagged `validated = false`.
    #[serde(default)]
    pub keep_unvalidated: bool,
}

fn default_generators() -> Vec<Generator> {
    vec![Generator::Mirror, Generator::Perturb, Generator::Reweight]
}

fn default_tries() -> usize {
    4
}

impl PerturbConfig {
    /// Checks the ranges; the error names the key.
    pub fn check(&self) -> std::result::Result<(), OutOfRange> {
        let [lo, hi] = self.speed;
        if !(lo > 0.0 && lo <= hi && hi.is_finite()) {
            return Err(OutOfRange::new(
                "speed",
                format!("{:?} must be [low, high] with 0 < low <= high", self.speed),
            ));
        }
        if !(self.jitter >= 0.0 && self.jitter.is_finite()) {
            return Err(OutOfRange::new(
                "jitter",
                format!("{} must be a finite number >= 0", self.jitter),
            ));
        }
        if !(1..=MAX_COPIES).contains(&self.copies) {
            return Err(OutOfRange::new(
                "copies",
                format!("{} is outside 1..={MAX_COPIES}", self.copies),
            ));
        }
        Ok(())
    }
}

impl BalanceConfig {
    /// Checks what the types cannot; the error names the key.
    pub fn check(&self) -> std::result::Result<(), OutOfRange> {
        if let Some(k) = &self.k {
            k.parse::<dpdata_modes::episodes::ModeCount>()
                .map_err(|e| OutOfRange::new("k", e))?;
        }
        if let Some(path) = &self.path {
            path.parse::<dpdata_schemas::path_spec::PathSpec>()
                .map_err(|e| OutOfRange::new("path", e))?;
        }
        if self.rule.is_some() && self.k.is_some() {
            return Err(OutOfRange::new(
                "k",
                "give `k` (k-means) or `rule`, not both",
            ));
        }
        if !self.target.is_empty() {
            let sum: f64 = self.target.iter().sum();
            if self.target.iter().any(|t| t.is_nan() || *t < 0.0) || (sum - 1.0).abs() > 1e-6 {
                return Err(OutOfRange::new(
                    "target",
                    format!("{:?} must be shares >= 0 summing to 1", self.target),
                ));
            }
        }
        if self.generators.is_empty() {
            return Err(OutOfRange::new(
                "generators",
                "give at least one of mirror, perturb, duplicate, reweight",
            ));
        }
        let mut seen = std::collections::BTreeSet::new();
        for g in &self.generators {
            if !seen.insert(*g as u8) {
                return Err(OutOfRange::new(
                    "generators",
                    format!("{g:?} is listed twice"),
                ));
            }
        }
        if self.generators.contains(&Generator::Mirror) && self.mirror.is_none() {
            return Err(OutOfRange::new(
                "mirror",
                "the `mirror` generator needs a `mirror` table (the keys of a mirror step)",
            ));
        }
        if self
            .mirror
            .as_ref()
            .is_some_and(|m| m.episodes.is_some() || m.filter.is_some())
        {
            return Err(OutOfRange::new(
                "mirror.episodes",
                "the balance step chooses the episodes it mirrors",
            ));
        }
        if self.generators.last() != Some(&Generator::Reweight)
            && self.generators.contains(&Generator::Reweight)
        {
            return Err(OutOfRange::new(
                "generators",
                "`reweight` adds no episodes and comes last",
            ));
        }
        if self.tries == 0 {
            return Err(OutOfRange::new("tries", "must be at least 1"));
        }
        self.perturb.check().map_err(|out| {
            let key = match out.key {
                "speed" => "perturb.speed",
                "jitter" => "perturb.jitter",
                _ => "perturb.copies",
            };
            OutOfRange::new(key, out.message)
        })
    }
}

impl MirrorConfig {
    /// Checks the word swaps: each word once, swapped with another.
    pub fn check_words(&self) -> std::result::Result<(), String> {
        let mut seen = std::collections::BTreeSet::new();
        for (a, b) in &self.words {
            if a == b || !seen.insert(a) || !seen.insert(b) {
                return Err(format!("`{a}` = `{b}`: each word may appear once, swapped with another word (write `left = \"right\"` only once)"));
            }
        }
        Ok(())
    }
}

impl Default for EraseConfig {
    /// One copy of every selected episode, every camera, torchvision's erasing.
    fn default() -> EraseConfig {
        let erasing = RandomErasing::default();
        EraseConfig {
            episodes: None,
            filter: None,
            copies: 1,
            cameras: Vec::new(),
            p: erasing.p,
            scale: erasing.scale,
            ratio: erasing.ratio,
            value: erasing.value,
        }
    }
}

impl EraseConfig {
    /// The erasing transform the step applies.
    pub fn transform(&self) -> RandomErasing {
        RandomErasing {
            p: self.p,
            scale: self.scale,
            ratio: self.ratio,
            value: self.value.clone(),
        }
    }
}

fn config_error(key: impl Into<String>, message: impl Into<String>) -> crate::Error {
    FormatError::config(key, message).into()
}

impl AugmentConfig {
    /// Reads and checks an augment file; errors name the file, the step and the key.
    pub fn load(path: &Path) -> Result<AugmentConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
        AugmentConfig::parse(&text).map_err(|e| match e {
            crate::Error::Dataset(FormatError::Config { key, message }) => {
                FormatError::ConfigFile {
                    path: path.to_path_buf(),
                    message: format!("key `{key}`: {message}"),
                }
                .into()
            }
            crate::Error::Dataset(FormatError::ConfigFile { message, .. }) => {
                FormatError::ConfigFile {
                    path: path.to_path_buf(),
                    message,
                }
                .into()
            }
            other => other,
        })
    }

    /// Parses and checks augment config text.
    pub fn parse(text: &str) -> Result<AugmentConfig> {
        let table: toml::Table = toml::from_str(text).map_err(|e| FormatError::ConfigFile {
            path: "<config>".into(),
            message: format!("not TOML: {e}"),
        })?;
        let mut seed = 0;
        let mut steps = Vec::new();
        for (key, value) in table {
            match key.as_str() {
                "seed" => {
                    seed = value
                        .as_integer()
                        .and_then(|s| u64::try_from(s).ok())
                        .ok_or_else(|| config_error("seed", "must be a whole number >= 0"))?;
                }
                "steps" => {
                    let list = value.as_array().ok_or_else(|| {
                        config_error("steps", "must be a list of tables: write `[[steps]]`")
                    })?;
                    for (i, step) in list.iter().enumerate() {
                        steps.push(parse_step(i, step)?);
                    }
                }
                other => {
                    let message = with_suggestion(&format!(
                        "unknown field `{other}`, expected `seed` or `steps`"
                    ));
                    return Err(config_error(other, message));
                }
            }
        }
        let config = AugmentConfig { seed, steps };
        config.validate()?;
        Ok(config)
    }

    /// Checks what the types cannot: selections, erase ranges, word swaps.
    pub fn validate(&self) -> Result<()> {
        if self.steps.is_empty() {
            return Err(config_error(
                "steps",
                "no steps: add a `[[steps]]` table with `kind = ` mirror, erase, perturb or balance",
            ));
        }
        for (i, step) in self.steps.iter().enumerate() {
            if step.episodes().is_some() && step.filter().is_some() {
                return Err(config_error(
                    format!("steps[{i}].where"),
                    "give `episodes` or `where`, not both",
                ));
            }
            if let Some(text) = step.episodes() {
                text.parse::<EpisodeSelection>()
                    .map_err(|e| config_error(format!("steps[{i}].episodes"), e))?;
            }
            match step {
                StepConfig::Erase(erase) => erase
                    .transform()
                    .check()
                    .map_err(|out| config_error(format!("steps[{i}].{}", out.key), out.message))
                    .and_then(|()| {
                        if (1..=MAX_COPIES).contains(&erase.copies) {
                            Ok(())
                        } else {
                            Err(config_error(
                                format!("steps[{i}].copies"),
                                format!("{} is outside 1..={MAX_COPIES}", erase.copies),
                            ))
                        }
                    })?,
                StepConfig::Perturb(perturb) => perturb
                    .check()
                    .map_err(|out| config_error(format!("steps[{i}].{}", out.key), out.message))?,
                StepConfig::Balance(balance) => {
                    balance.check().map_err(|out| {
                        config_error(format!("steps[{i}].{}", out.key), out.message)
                    })?;
                    if let Some(mirror) = &balance.mirror {
                        mirror.check_words().map_err(|message| {
                            config_error(format!("steps[{i}].mirror.words"), message)
                        })?;
                    }
                }
                StepConfig::Mirror(mirror) => mirror
                    .check_words()
                    .map_err(|message| config_error(format!("steps[{i}].words"), message))?,
            }
        }
        Ok(())
    }

    /// A stable hash of the config (sha256 of its JSON).
    pub fn hash(&self) -> String {
        use sha2::Digest;
        dpdata_schemas::config::hex(&sha2::Sha256::digest(
            serde_json::to_vec(self).unwrap_or_default(),
        ))
    }

    /// The config as TOML with every default filled in.
    pub fn render(&self) -> String {
        let mut out = String::from(
            "# augment.toml with every default filled in (dpdata config show)\n# steps run in order; each applies to `episodes` (unset: every episode present when it runs)\n\n",
        );
        out.push_str(
            &toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot render: {e}\n")),
        );
        out
    }
}

/// Whether TOML text is an augment config (it has `[[steps]]`) rather than a dpdata.toml.
pub fn is_augment_config(text: &str) -> bool {
    match toml::from_str::<toml::Table>(text) {
        Ok(table) => table.contains_key("steps"),
        // Text that does not parse is told by its `[[steps]]` header, so that its error is the
        // augment parser's (the line at fault), not a dpdata.toml's unknown keys.
        Err(_) => text
            .lines()
            .any(|l| l.trim_start().starts_with("[[steps]]")),
    }
}

fn parse_step(index: usize, value: &toml::Value) -> Result<StepConfig> {
    let key = format!("steps[{index}]");
    let kind = value
        .get("kind")
        .and_then(toml::Value::as_str)
        .ok_or_else(|| {
            config_error(
                format!("{key}.kind"),
                format!("missing: give `kind = ` one of {}", STEP_KINDS.join(", ")),
            )
        })?;
    if !STEP_KINDS.contains(&kind) {
        let message = with_suggestion(&format!(
            "unknown field `{kind}`, expected {}",
            STEP_KINDS.map(|k| format!("`{k}`")).join(" or ")
        ))
        .replace("unknown field", "unknown step kind");
        return Err(config_error(format!("{key}.kind"), message));
    }
    value.clone().try_into::<StepConfig>().map_err(|e| {
        let detail = located_error(kind, value).unwrap_or_else(|| e.message().to_string());
        config_error(
            format!("{key} (kind = \"{kind}\")"),
            with_suggestion(&detail),
        )
    })
}

/// A step's error read again from its text as the step's own type: a document's error shows the
/// line at fault, and so names the key (the tagged enum's error says only what was expected).
fn located_error(kind: &str, value: &toml::Value) -> Option<String> {
    let mut table = value.as_table()?.clone();
    table.remove("kind");
    let text = toml::to_string(&table).ok()?;
    let error = match kind {
        "mirror" => toml::from_str::<MirrorConfig>(&text).err(),
        "erase" => toml::from_str::<EraseConfig>(&text).err(),
        "perturb" => toml::from_str::<PerturbConfig>(&text).err(),
        "balance" => toml::from_str::<BalanceConfig>(&text).err(),
        _ => None,
    }?;
    Some(error.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIRROR: &str = r#"
seed = 3
[[steps]]
kind = "mirror"
plane = { normal = [1, 0], offset = 0.5 }
points = [{ feature = "observation.state", dims = [0, 1] }]
images = { "observation.image" = "flip_h" }
words = { left = "right" }

[[steps]]
kind = "erase"
episodes = "0-3"
copies = 2
"#;

    #[test]
    fn steps_parse_in_order_with_defaults() {
        let config = AugmentConfig::parse(MIRROR).expect("parse");
        assert_eq!(config.seed, 3);
        assert_eq!(config.steps.len(), 2);
        let StepConfig::Erase(erase) = &config.steps[1] else {
            panic!("second step is erase");
        };
        assert_eq!((erase.copies, erase.p), (2, 0.5));
        assert_eq!((erase.scale, erase.ratio), ([0.02, 0.33], [0.3, 3.3]));
        let rendered = AugmentConfig::parse(&config.render()).expect("render round-trips");
        assert_eq!(rendered, config);
    }

    #[test]
    fn unknown_kinds_and_keys_are_named_with_the_fix() {
        let err = AugmentConfig::parse("[[steps]]\nkind = \"mirorr\"\n").expect_err("kind");
        let text = err.to_string();
        assert!(text.contains("steps[0].kind"), "{text}");
        assert!(text.contains("did you mean `mirror`?"), "{text}");
        let err =
            AugmentConfig::parse("[[steps]]\nkind = \"erase\"\ncopes = 2\n").expect_err("key");
        let text = err.to_string();
        assert!(text.contains("steps[0] (kind = \"erase\")"), "{text}");
        assert!(text.contains("did you mean `copies`?"), "{text}");
        let err = AugmentConfig::parse("sed = 1\n").expect_err("top level");
        assert!(err.to_string().contains("did you mean `seed`?"), "{err}");
        let err = AugmentConfig::parse("[[steps]]\nkind = \"erase\"\nscale = [0.5, 0.1]\n")
            .expect_err("range");
        assert!(err.to_string().contains("steps[0].scale"), "{err}");
        let err = AugmentConfig::parse("seed = 1\n").expect_err("no steps");
        assert!(err.to_string().contains("no steps"), "{err}");
    }
}
