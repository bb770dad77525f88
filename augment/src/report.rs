//! What an augment did, step by step (written to `dpdata/report.json` and printed): episodes in and
//! out, validated and dropped, the mirror's involution error, the erased-area histogram, and the
//! behaviour modes of the dataset before and after.

use dpdata_modes::kmeans::{cluster, resample};
use dpdata_schemas::{DatasetSpec, Episode};
use serde::Serialize;

use crate::augmentor::Measures;
use crate::balance::{BalanceOutcome, BalanceReport, GeneratorReport};

/// Bins of the erased-area histogram.
pub const AREA_BINS: usize = 10;

/// The report of one augment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AugmentReport {
    /// The source dataset.
    pub source: String,
    /// The simulator that validated new episodes, if any.
    pub validator: Option<&'static str>,
    /// One record per step, in order.
    pub steps: Vec<StepReport>,
    /// Episodes written (originals and new).
    pub episodes: usize,
    /// Frames written.
    pub frames: usize,
    /// Chunk rows written.
    pub chunk_rows: usize,
    /// Behaviour modes before and after, when the dataset has a 2-D path.
    pub modes: Option<ModeShift>,
}

/// What one step did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepReport {
    /// Its index in the config.
    pub step: usize,
    /// Its kind.
    pub kind: &'static str,
    /// Episodes present when it ran.
    pub episodes_in: usize,
    /// Episodes it applied to.
    pub selected: usize,
    /// New episodes it made.
    pub produced: usize,
    /// New episodes the simulator validated.
    pub validated: usize,
    /// New episodes that failed validation.
    pub failed: usize,
    /// Failed episodes dropped (the rest were kept, flagged).
    pub dropped: usize,
    /// Episodes present after it.
    pub episodes_out: usize,
    /// Mirror: the largest error of two mirrors over every frame (must be under 1e-9).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub involution_error: Option<f64>,
    /// Mirror: the largest distance of a keypoint from its rigid body's fitted pose, in the data's units.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rigid_fit_residual: Option<f64>,
    /// Erase: images seen and erased, and the erased areas.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub erase: Option<EraseSummary>,
    /// Balance: the modes before and after and what each generator did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub balance: Option<BalanceReport>,
}

/// Which step ran on how many episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepHead {
    /// Its index in the config.
    pub step: usize,
    /// Its kind.
    pub kind: &'static str,
    /// Episodes present when it ran.
    pub episodes_in: usize,
    /// Episodes it applied to.
    pub selected: usize,
}

/// The erased images of a step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EraseSummary {
    /// Images in the new episodes.
    pub images: usize,
    /// Images erased.
    pub erased: usize,
    /// Mean erased share of an erased image.
    pub mean_area: f64,
    /// Erased images by area share, [`AREA_BINS`] equal bins over `[0, max_area]`.
    pub area_histogram: Vec<usize>,
    /// The upper edge of the histogram (the step's `scale` high end, widened by rounding).
    pub max_area: f64,
}

/// Modes of the demonstrations' paths, before and after.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModeShift {
    /// The path clustered (`feature:dims`).
    pub path: String,
    /// Mode shares before, largest first.
    pub before: Vec<f64>,
    /// Mode shares after, largest first.
    pub after: Vec<f64>,
    /// Normalized entropy `H / log K` of the shares before (0 for one mode).
    pub entropy_before: f64,
    /// The same after.
    pub entropy_after: f64,
}

impl StepReport {
    /// A step's record from the measures of every episode it made and what was kept.
    pub fn new(
        head: StepHead,
        derived: &[Measures],
        verdicts: &[Option<bool>],
        dropped: usize,
        max_area: Option<f64>,
    ) -> StepReport {
        let max = |f: fn(&Measures) -> Option<f64>| derived.iter().filter_map(f).reduce(f64::max);
        let erase = max_area.map(|max_area| {
            let areas: Vec<f64> = derived
                .iter()
                .flat_map(|d| d.erased.iter().flatten().copied())
                .collect();
            let mut histogram = vec![0; AREA_BINS];
            for a in &areas {
                let bin = ((a / max_area) * AREA_BINS as f64) as usize;
                histogram[bin.min(AREA_BINS - 1)] += 1;
            }
            EraseSummary {
                images: derived.iter().map(|d| d.erased.len()).sum(),
                erased: areas.len(),
                mean_area: if areas.is_empty() {
                    0.0
                } else {
                    areas.iter().sum::<f64>() / areas.len() as f64
                },
                area_histogram: histogram,
                max_area,
            }
        });
        let StepHead {
            step,
            kind,
            episodes_in,
            selected,
        } = head;
        StepReport {
            step,
            kind,
            episodes_in,
            selected,
            produced: derived.len(),
            validated: verdicts.iter().filter(|v| **v == Some(true)).count(),
            failed: verdicts.iter().filter(|v| **v == Some(false)).count(),
            dropped,
            episodes_out: episodes_in + derived.len() - dropped,
            involution_error: max(|d| d.involution_error),
            rigid_fit_residual: max(|d| d.rigid_fit_residual),
            erase,
            balance: None,
        }
    }

    /// A balance step's record: every episode its generators made counts as produced.
    pub fn of_balance(step: usize, episodes_in: usize, outcome: &BalanceOutcome) -> StepReport {
        let report = &outcome.report;
        let sum = |f: fn(&GeneratorReport) -> usize| report.generators.iter().map(f).sum::<usize>();
        let kept = outcome.generated.len();
        StepReport {
            step,
            kind: "balance",
            episodes_in,
            selected: episodes_in,
            produced: sum(|g| g.tried),
            validated: outcome
                .generated
                .iter()
                .filter(|g| g.validated == Some(true))
                .count(),
            failed: sum(|g| g.failed),
            dropped: sum(|g| g.tried) - kept,
            episodes_out: episodes_in + kept,
            involution_error: None,
            rigid_fit_residual: None,
            erase: None,
            balance: Some(report.clone()),
        }
    }
}

/// The 2-D path modes are computed on: `feature` and two of its dims.
#[derive(Debug, Clone, PartialEq)]
pub struct PathDims {
    /// Feature index.
    pub index: usize,
    /// Its name.
    pub name: String,
    /// The two dims.
    pub dims: [usize; 2],
}

impl PathDims {
    /// Modes of the episodes' paths (resampled to 32 points, k-means up to 4 modes, seed 0).
    pub fn shares(&self, spec: &DatasetSpec, episodes: &[Episode]) -> Vec<f64> {
        let width = spec.features[self.index].vector_dim().unwrap_or(1);
        let paths: Vec<Vec<f64>> = episodes
            .iter()
            .filter_map(|e| e.vector(self.index))
            .map(|values| {
                let points: Vec<Vec<f32>> = values
                    .chunks_exact(width)
                    .map(|row| vec![row[self.dims[0]], row[self.dims[1]]])
                    .collect();
                resample(&points, 32)
            })
            .collect();
        cluster(&paths, 4, 0).shares
    }

    /// `feature:d0,d1`.
    pub fn label(&self) -> String {
        format!("{}:{},{}", self.name, self.dims[0], self.dims[1])
    }
}
