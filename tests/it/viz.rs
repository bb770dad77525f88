//! `dpdata viz` end to end: recordings of the sample dataset, read back with the Python rerun-sdk of
//! the same version (tests/python/check_rrd.py), checked against the dataset read with pyarrow.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use dpdata_schemas::lerobot::LeRobotDataset;

use crate::common::{dpdata, dpdata_ok, json, python, run_python, s, sample_dataset, ChildGuard};

fn lengths(dataset: &Path) -> Vec<usize> {
    LeRobotDataset::open(dataset)
        .expect("open dataset")
        .episodes
        .iter()
        .map(|e| e.length)
        .collect()
}

#[test]
fn demos_recording_holds_every_series_image_and_path_of_the_chosen_episodes() {
    let Some(python) = python("demos_recording", &["pyarrow", "rerun"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let rrd = dir.path().join("out/demos.rrd");
    let report = json(&dpdata_ok(&[
        "viz",
        "demos",
        s(&dataset),
        "--episodes",
        "0,3,5-6",
        "--save",
        s(&rrd),
        "--json",
    ]));
    let lengths = lengths(&dataset);
    let frames: usize = [0, 3, 5, 6].iter().map(|e| lengths[*e]).sum();
    assert_eq!(report["demos"]["episodes"], 4);
    assert_eq!(report["demos"]["frames"], frames);
    assert_eq!(report["demos"]["images"], frames);
    assert!(rrd.is_file() && !dir.path().join("out/demos.rrd.partial").exists());

    let check = json(&run_python(
        &python,
        "check_rrd.py",
        &["demos", s(&rrd), s(&dataset), "0,3,5,6"],
    ));
    println!("demos read back: {check}");
    // Two state dims and two action dims per frame, compared value for value; every PNG byte for byte.
    assert_eq!(check["values"], 4 * frames);
    assert_eq!(check["images"], frames);
    let rows = &check["rows"];
    // A series row per frame plus its static SeriesLines row; one path strip; one info document.
    assert_eq!(rows["/episodes/3/state/x"], lengths[3] + 1);
    assert_eq!(rows["/episodes/5/action/y"], lengths[5] + 1);
    assert_eq!(rows["/episodes/6/images/image"], lengths[6]);
    assert_eq!(rows["/episodes/0/path/position"], lengths[0]);
    assert_eq!(rows["/episodes/0/path"], 1);
    assert!(
        rows.get("/episodes/1/state/x").is_none(),
        "episode 1 was not chosen"
    );
}

#[test]
fn coverage_recording_colors_each_path_by_its_mode() {
    let Some(python) = python("coverage_recording", &["pyarrow", "rerun"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let rrd = dir.path().join("coverage.rrd");
    let out = dpdata_ok(&["viz", "coverage", s(&dataset), "--save", s(&rrd), "--json"]);
    let summary_file = dir.path().join("coverage.json");
    std::fs::write(&summary_file, &out).expect("write summary");
    let report = json(&out);
    let coverage = &report["coverage"];
    // The sample task has 40 demos, every fourth going right of the obstacle.
    assert_eq!(coverage["episodes"], 40);
    assert_eq!(coverage["path"], "observation.state:0,1");
    let modes = coverage["modes"].as_array().expect("modes");
    assert_eq!(modes.len(), 2, "{coverage}");
    assert_eq!(modes[0]["episodes"].as_array().expect("episodes").len(), 30);
    assert_eq!(modes[1]["episodes"].as_array().expect("episodes").len(), 10);
    let right: Vec<u64> = (0..10).map(|i| 3 + 4 * i).collect();
    assert_eq!(modes[1]["episodes"], serde_json::json!(right));
    assert_eq!(modes[1]["under_covered"], false);
    assert_eq!(coverage["frames"], lengths(&dataset).iter().sum::<usize>());

    let check = json(&run_python(
        &python,
        "check_rrd.py",
        &["coverage", s(&rrd), s(&dataset), s(&summary_file)],
    ));
    println!("coverage read back: {check}");
    assert_eq!(check["strips"], 40);
    assert_eq!(check["shares"], serde_json::json!([0.75, 0.25]));
    assert_eq!(check["density_total"], coverage["frames"]);
}

/// `viz modes` on a trained sample-task run (called by the training tests, which train a bimodal
/// policy): the chunks drawn at episode 0 frame 0 are the ones `dpdata sample` gave (`sampled`, 64
/// chunks, seed 0), and every strip's color is its mode's, so the color shares are the mode shares.
pub fn check_modes_recording(run: &Path, dataset: &Path, dir: &Path, sampled: &serde_json::Value) {
    let Some(python) = python("modes_recording", &["pyarrow", "rerun"]) else {
        return;
    };
    let rrd = dir.join("modes.rrd");
    let out = dpdata_ok(&[
        "viz",
        "modes",
        s(run),
        "--dataset",
        s(dataset),
        "--episode",
        "0",
        "--frames",
        "0,20",
        "--n",
        "64",
        "--save",
        s(&rrd),
        "--json",
    ]);
    let summary_file = dir.join("modes.json");
    std::fs::write(&summary_file, &out).expect("write summary");
    let report = json(&out);
    let observations = report["modes"].as_array().expect("observations");
    assert_eq!(observations.len(), 2);
    assert_eq!(
        observations[0]["modes"]["labels"],
        sampled["modes"]["labels"]
    );
    assert_eq!(observations[0]["modes"]["count"], 2, "{report}");

    let check = json(&run_python(
        &python,
        "check_rrd.py",
        &["modes", s(&rrd), s(&summary_file)],
    ));
    println!("modes read back: {check}");
    for (got, reported) in check["observations"]
        .as_array()
        .expect("list")
        .iter()
        .zip(observations)
    {
        assert_eq!(got["strips"], 64);
        assert_eq!(got["shares"], reported["modes"]["shares"]);
    }
    assert_eq!(
        check["observations"][0]["shares"],
        sampled["modes"]["shares"]
    );
}

/// A free loopback port (bound, then released for the server to take).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port()
}

#[test]
fn demos_stream_to_a_listening_viewer_over_grpc() {
    let Some(python) = python("demos_stream", &["pyarrow", "rerun"]) else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let streamed = dir.path().join("streamed.rrd");
    let port = free_port();
    // The pip package's `rerun` as a server that saves what it receives (no viewer window).
    let rerun = python.with_file_name("rerun");
    let mut server = ChildGuard::spawn(
        Command::new(&rerun)
            .args([
                "--bind",
                "127.0.0.1",
                "--port",
                &port.to_string(),
                "--save",
                s(&streamed),
            ])
            .env("RERUN_ANALYTICS", "0")
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let listening = (0..100).any(|_| {
        std::thread::sleep(Duration::from_millis(100));
        std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let sent = listening.then(|| {
        dpdata(&[
            "viz",
            "demos",
            s(&dataset),
            "--episodes",
            "1,2",
            "--connect",
            &url,
            "--json",
        ])
    });
    // Ctrl-C (to the server's whole group: the pip `rerun` launcher and the viewer binary) makes the
    // server finish the file; then it exits by itself. The guard ends whatever is left.
    server.signal("-INT");
    let stopped = (0..100).any(|_| {
        std::thread::sleep(Duration::from_millis(100));
        server.0.try_wait().ok().flatten().is_some()
    });
    drop(server);
    eprintln!("rerun server stopped on SIGINT: {stopped}");
    assert!(listening, "the rerun server did not listen on {port}");
    let sent = sent.expect("sent");
    assert!(
        sent.status.success(),
        "{}",
        String::from_utf8_lossy(&sent.stderr)
    );
    assert_eq!(
        json(&String::from_utf8_lossy(&sent.stdout))["demos"]["episodes"],
        2
    );
    let check = json(&run_python(
        &python,
        "check_rrd.py",
        &["demos", s(&streamed), s(&dataset), "1,2"],
    ));
    let lengths = lengths(&dataset);
    assert_eq!(check["images"], lengths[1] + lengths[2]);
    assert_eq!(check["values"], 4 * (lengths[1] + lengths[2]));
}

#[test]
fn viz_errors_name_the_episode_path_or_sink() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dataset = sample_dataset(dir.path());
    let rrd = dir.path().join("x.rrd");
    let stderr = |args: &[&str]| {
        let out = dpdata(args);
        assert!(!out.status.success(), "{args:?} succeeded");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (_, missing) = stderr(&[
        "viz",
        "demos",
        s(&dataset),
        "--episodes",
        "2,99",
        "--save",
        s(&rrd),
    ]);
    assert!(
        missing.contains("has no episode 99 (it has 40 episodes, indices 0..=39)"),
        "{missing}"
    );
    let (_, dim) = stderr(&[
        "viz",
        "coverage",
        s(&dataset),
        "--path",
        "observation.state:0,5",
        "--save",
        s(&rrd),
    ]);
    assert!(
        dim.contains("dim 5 is out of range: `observation.state` has 2 dims"),
        "{dim}"
    );
    let (_, feature) = stderr(&[
        "viz",
        "coverage",
        s(&dataset),
        "--path",
        "observation.joints:0,1",
        "--save",
        s(&rrd),
    ]);
    assert!(
        feature.contains(
            "no feature `observation.joints` (vector features: action, observation.state)"
        ),
        "{feature}"
    );
    let (code, sink) = stderr(&["viz", "demos", s(&dataset)]);
    assert_eq!(code, Some(2));
    assert!(sink.contains("--save"), "{sink}");
    let (_, nowhere) = stderr(&[
        "viz",
        "demos",
        s(&dir.path().join("nothing")),
        "--save",
        s(&rrd),
    ]);
    assert!(nowhere.contains("nothing"), "{nowhere}");
    assert!(!rrd.exists(), "no recording is left behind by a failed run");
}
