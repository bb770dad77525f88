//! The Push-T zarr of diffusion_policy: 206 episodes, 25,650 frames, 24,208 chunk rows (L - 7 per
//! episode); normalized relative actions in [-1, 1] that turn back into the zarr actions.

use std::path::{Path, PathBuf};

use dpdata_ingest::mapping::SourceColumn;
use dpdata_ingest::source::zarr::ZarrSource;
use dpdata_schemas::chunk::build::absolute_actions;
use dpdata_schemas::chunk::table::{read_chunk_rows, ChunksFile};
use sha2::{Digest, Sha256};

use crate::common::{dpdata_ok, fixtures, ingest_json, json, python, root, run_python, s};

fn digest_prefix(values: &[f32]) -> String {
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    Sha256::digest(&bytes)
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The Push-T fixture ingested with `presets/pusht.toml`, shared by the tests below (made once
/// per test process): the zarr, the dataset and what `ingest --json` printed.
struct PushT {
    zarr: PathBuf,
    out: PathBuf,
    report: serde_json::Value,
}

fn pusht(test: &str) -> Option<&'static PushT> {
    let fixtures = fixtures(test)?;
    static PUSHT: std::sync::OnceLock<PushT> = std::sync::OnceLock::new();
    Some(PUSHT.get_or_init(|| {
        let zarr = fixtures.join("pusht/pusht_cchi_v7_replay.zarr");
        let out = crate::common::shared_folder("pusht").join("pusht");
        let report = ingest_json(&zarr, Some(&root().join("presets/pusht.toml")), &out);
        PushT { zarr, out, report }
    }))
}

/// The episode lengths of the Push-T zarr.
fn pusht_lengths(zarr: &Path) -> Vec<usize> {
    ZarrSource::open(zarr)
        .expect("open zarr")
        .episode_ranges()
        .iter()
        .map(|(s, e)| (e - s) as usize)
        .collect()
}

/// Our zarr reader decodes the Push-T arrays to the bytes the reference reader did (digests from
/// the notes).
#[test]
fn pusht_zarr_reads_to_the_reference_readers_bytes() {
    let Some(fixtures) = fixtures("pusht_zarr_reads_to_the_reference_readers_bytes") else {
        return;
    };
    let zarr = fixtures.join("pusht/pusht_cchi_v7_replay.zarr");
    let source = ZarrSource::open(&zarr).expect("open zarr");
    assert_eq!(source.episode_ends.len(), 206);
    let read = |name: &str| match source.read_rows(name, 0, 25_650).expect("read") {
        SourceColumn::Values(v) => v,
        SourceColumn::Pixels(_) | SourceColumn::Encoded(_) => panic!("not images"),
    };
    let action = read("action");
    assert_eq!(digest_prefix(&action), "6691b085749144b8");
    assert_eq!(digest_prefix(&read("state")), "dcdc539bfdba9fc0");
    assert_eq!(digest_prefix(&read("keypoint")), "2419980734c1d410");
}

/// Push-T ingests to diffusion_policy's chunks: L - 7 windows per episode, normalized relative
/// actions in [-1, 1] that `to_absolute` turns back into the zarr's actions.
#[test]
fn pusht_zarr_ingests_to_diffusion_policy_chunks() {
    let Some(PushT { zarr, out, report }) = pusht("pusht_zarr_ingests_to_diffusion_policy_chunks")
    else {
        return;
    };
    let source = ZarrSource::open(zarr).expect("open zarr");
    let action = match source.read_rows("action", 0, 25_650).expect("read") {
        SourceColumn::Values(v) => v,
        SourceColumn::Pixels(_) | SourceColumn::Encoded(_) => panic!("not images"),
    };
    assert_eq!(report["episodes"], 206);
    assert_eq!(report["frames"], 25_650);
    assert_eq!(report["chunk_rows"], 24_208);

    let chunks = ChunksFile::read(&out.join("dpdata/chunks.json")).expect("chunks.json");
    assert_eq!((chunks.spec.obs_dim, chunks.spec.codec.action_dim), (20, 2));
    let rows = read_chunk_rows(&out.join("dpdata/chunks/file-000.parquet")).expect("rows");
    assert_eq!(rows.len(), 24_208);
    let per_episode: Vec<usize> = (0..206)
        .map(|e| rows.episode_index.iter().filter(|x| **x == e).count())
        .collect();
    let lengths = pusht_lengths(zarr);
    assert!(
        per_episode.iter().zip(&lengths).all(|(n, l)| *n == l - 7),
        "L - 7 windows per episode"
    );
    assert!(
        rows.action.iter().all(|v| (-1.0..=1.0).contains(v)),
        "normalized relative actions lie in [-1, 1]"
    );
    assert!(rows.obs.iter().all(|v| (-1.0..=1.0).contains(v)));
    let (min, max) = rows
        .action
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    assert_eq!((min, max), (-1.0, 1.0), "min_max reaches both limits");

    let mut worst = 0.0f64;
    let starts: Vec<usize> = source
        .episode_ranges()
        .iter()
        .map(|(s, _)| *s as usize)
        .collect();
    for r in 0..rows.len() {
        let absolute = absolute_actions(
            &chunks.spec,
            &chunks.normalizers,
            &rows.obs[r * 40..(r + 1) * 40],
            &rows.action[r * 32..(r + 1) * 32],
        );
        let episode = rows.episode_index[r] as usize;
        for k in 0..16 {
            let frame = (rows.frame_index[r] as usize + k)
                .saturating_sub(1)
                .min(lengths[episode] - 1);
            for d in 0..2 {
                worst = worst.max(
                    (absolute[k * 2 + d] - f64::from(action[(starts[episode] + frame) * 2 + d]))
                        .abs(),
                );
            }
        }
    }
    eprintln!("pusht: worst |to_absolute - zarr action| = {worst:.2e} px");
    assert!(
        worst < 1e-4,
        "to_absolute recovers the zarr actions to 1e-4 (worst {worst})"
    );
}

/// The whole Push-T dataset as a Rerun recording: every frame's 20 state dims, 2 action dims and
/// camera image; three episodes read back with the rerun-sdk and compared with the dataset.
#[test]
fn pusht_viz_demos_logs_every_frame() {
    let Some(PushT { zarr, out, .. }) = pusht("pusht_viz_demos_logs_every_frame") else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let lengths = pusht_lengths(zarr);
    let rrd = dir.path().join("pusht.rrd");
    let logged = json(&dpdata_ok(&[
        "viz",
        "demos",
        s(out),
        "--save",
        s(&rrd),
        "--json",
    ]));
    eprintln!("pusht: viz demos {logged}");
    assert_eq!(logged["demos"]["episodes"], 206);
    assert_eq!(logged["demos"]["frames"], 25_650);
    assert_eq!(logged["demos"]["images"], 25_650);
    if let Some(python) = python("pusht_viz_demos", &["pyarrow", "rerun"]) {
        let check = json(&run_python(
            &python,
            "check_rrd.py",
            &["demos", s(&rrd), s(out), "0,100,205"],
        ));
        let frames = lengths[0] + lengths[100] + lengths[205];
        assert_eq!(check["values"], 22 * frames);
        assert_eq!(check["images"], frames);
        assert_eq!(check["rows"]["/episodes/100/state/kp8_y"], lengths[100] + 1);
    }
}
