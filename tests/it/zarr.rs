//! diffusion_policy zarr buffers written by the `zarr` package ingest with the values it reads, the
//! relative chunks invert to the source actions, and the same input gives byte-identical datasets.

use std::path::PathBuf;

use dpdata_schemas::chunk::build::absolute_actions;
use dpdata_schemas::chunk::table::{read_chunk_rows, ChunksFile};
use dpdata_schemas::lerobot::LeRobotDataset;
use dpdata_schemas::Column;

use crate::common::{ingest_json, json, python, run_python, tree_bytes, zarr_input};

/// The zarr test input (3 episodes, 70 frames) ingested with its config into `dir/a`, with what
/// the reference reader (`dump_zarr.py`) reads of it.
struct ZarrCase {
    dir: tempfile::TempDir,
    input: PathBuf,
    config: PathBuf,
    out: PathBuf,
    /// `dump_zarr.py`'s arrays.
    expected: serde_json::Value,
}

/// A [`ZarrCase`]; `None` (and `test` skipped) without pyarrow and zarr.
fn zarr_case(test: &str) -> Option<ZarrCase> {
    let python = python(test, &["pyarrow", "zarr"])?;
    let dir = tempfile::tempdir().expect("tempdir");
    let (input, config) = zarr_input(&python, "zarr", dir.path());
    let out = dir.path().join("a");
    let report = ingest_json(&input, Some(&config), &out);
    assert_eq!(
        (report["episodes"].as_u64(), report["frames"].as_u64()),
        (Some(3), Some(70))
    );
    let expected = json(&run_python(
        &python,
        "dump_zarr.py",
        &[input.to_str().expect("path")],
    ));
    Some(ZarrCase {
        dir,
        input,
        config,
        out,
        expected,
    })
}

/// The rows of `dump_zarr.py`'s array `key`, flattened.
fn flat(expected: &serde_json::Value, key: &str) -> Vec<f32> {
    expected[key]
        .as_array()
        .expect("rows")
        .iter()
        .flat_map(|r| {
            r.as_array()
                .expect("row")
                .iter()
                .map(|v| v.as_f64().expect("number") as f32)
        })
        .collect()
}

/// A zarr buffer's state, action and image arrays come out as the reference reader reads them.
#[test]
fn zarr_values_are_the_reference_readers() {
    // `_dir` keeps the temporary folder until the test ends.
    let Some(ZarrCase {
        dir: _dir,
        out,
        expected,
        ..
    }) = zarr_case("zarr_values_are_the_reference_readers")
    else {
        return;
    };
    let flat = |key: &str| flat(&expected, key);
    let (state, action, img) = (flat("state"), flat("action"), flat("img"));
    let dataset = LeRobotDataset::open(&out).expect("open");
    let (mut got_state, mut got_action, mut got_pixels) = (Vec::new(), Vec::new(), Vec::new());
    dataset
        .read_episodes(0, |e| -> dpdata_schemas::Result<()> {
            for (feature, column) in dataset.spec.features.iter().zip(&e.columns) {
                match (feature.name.as_str(), column) {
                    ("observation.state", Column::Vector(v)) => got_state.extend_from_slice(v),
                    ("action", Column::Vector(v)) => got_action.extend_from_slice(v),
                    ("observation.image", Column::Image(frames)) => {
                        for png in frames {
                            let frame = dpdata_media::images::decode(png, "test")?;
                            got_pixels.extend(frame.pixels.iter().map(|p| f32::from(*p)));
                        }
                    }
                    _ => {}
                }
            }
            Ok(())
        })
        .expect("read");
    assert_eq!(got_state, state);
    assert_eq!(got_action, action);
    assert_eq!(got_pixels, img);
}

/// Relative chunks: every row turns back into the source actions (rows t-1 .. t+14, edges
/// repeated).
#[test]
fn zarr_chunks_turn_back_into_the_source_actions() {
    let Some(ZarrCase {
        dir: _dir,
        out,
        expected,
        ..
    }) = zarr_case("zarr_chunks_turn_back_into_the_source_actions")
    else {
        return;
    };
    let action = flat(&expected, "action");
    let chunks = ChunksFile::read(&out.join("dpdata/chunks.json")).expect("chunks.json");
    let rows = read_chunk_rows(&out.join("dpdata/chunks/file-000.parquet")).expect("rows");
    assert_eq!(rows.len(), 49);
    let ends: Vec<usize> = expected["episode_ends"]
        .as_array()
        .expect("ends")
        .iter()
        .map(|v| v.as_u64().expect("end") as usize)
        .collect();
    let (w_obs, w_act) = (2 * 3, 16 * 2);
    for r in 0..rows.len() {
        let absolute = absolute_actions(
            &chunks.spec,
            &chunks.normalizers,
            &rows.obs[r * w_obs..(r + 1) * w_obs],
            &rows.action[r * w_act..(r + 1) * w_act],
        );
        let episode = rows.episode_index[r] as usize;
        let start = if episode == 0 { 0 } else { ends[episode - 1] };
        let length = ends[episode] - start;
        for k in 0..16 {
            let frame = (rows.frame_index[r] as usize + k)
                .saturating_sub(1)
                .min(length - 1);
            for d in 0..2 {
                let want = f64::from(action[(start + frame) * 2 + d]);
                assert!(
                    (absolute[k * 2 + d] - want).abs() < 1e-4,
                    "row {r} step {k} dim {d}: {} vs {want}",
                    absolute[k * 2 + d]
                );
            }
        }
    }
}

/// The same zarr input and config give a byte-identical dataset.
#[test]
fn zarr_ingest_is_deterministic() {
    let Some(ZarrCase {
        dir,
        input,
        config,
        out,
        ..
    }) = zarr_case("zarr_ingest_is_deterministic")
    else {
        return;
    };
    let again = dir.path().join("b");
    ingest_json(&input, Some(&config), &again);
    let (a, b) = (tree_bytes(&out), tree_bytes(&again));
    assert_eq!(
        a.iter().map(|(p, _)| p).collect::<Vec<_>>(),
        b.iter().map(|(p, _)| p).collect::<Vec<_>>()
    );
    for ((path, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{path} differs between two ingests");
    }
}
