//! MCAP container reading: every conformance file yields the messages its `.json` lists; truncated
//! copies yield what is complete and are marked truncated; non-MCAP files are a clear error.

use std::path::Path;

use dpdata_ingest::source::mcap;
use serde_json::Value;

use crate::common::{dpdata, dpdata_ok, fixtures, json};

/// (channel, sequence, log time, publish time, data) of one message.
type MessageFields = (u16, u32, u64, u64, Vec<u8>);

/// Every Message record a conformance `.json` lists.
fn expected_messages(json_path: &Path) -> Vec<MessageFields> {
    let value: Value =
        serde_json::from_slice(&std::fs::read(json_path).expect("read json")).expect("json");
    let number = |v: &Value| {
        v.as_str()
            .expect("string number")
            .parse::<u64>()
            .expect("number")
    };
    value["records"]
        .as_array()
        .expect("records")
        .iter()
        .filter(|r| r["type"] == "Message")
        .map(|r| {
            let fields = r["fields"].as_array().expect("fields");
            let field = |name: &str| {
                fields
                    .iter()
                    .find(|f| f[0] == name)
                    .map(|f| &f[1])
                    .expect("field")
            };
            let data = field("data")
                .as_array()
                .expect("data")
                .iter()
                .map(|b| number(b) as u8)
                .collect();
            (
                number(field("channel_id")) as u16,
                number(field("sequence")) as u32,
                number(field("log_time")),
                number(field("publish_time")),
                data,
            )
        })
        .collect()
}

fn read_messages(path: &Path) -> (mcap::McapScan, Vec<MessageFields>) {
    let mut messages = Vec::new();
    let scan = mcap::read(path, |_, m| {
        messages.push((
            m.channel_id,
            m.sequence,
            m.log_time_ns,
            m.publish_time_ns,
            m.data.to_vec(),
        ));
        Ok(())
    })
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (scan, messages)
}

#[test]
fn every_conformance_file_yields_its_messages() {
    let Some(fixtures) = fixtures("every_conformance_file_yields_its_messages") else {
        return;
    };
    let mut files = 0;
    for group in std::fs::read_dir(fixtures.join("mcap-conformance/data")).expect("ls") {
        for entry in std::fs::read_dir(group.expect("group").path()).expect("ls group") {
            let path = entry.expect("entry").path();
            if path.extension().is_none_or(|e| e != "mcap") {
                continue;
            }
            let (scan, got) = read_messages(&path);
            assert_eq!(scan.truncated, None, "{}", path.display());
            assert_eq!(
                got,
                expected_messages(&path.with_extension("json")),
                "{}",
                path.display()
            );
            files += 1;
        }
    }
    assert_eq!(files, 416);
}

#[test]
fn truncated_copies_yield_complete_records_and_inspect_exits_0() {
    let Some(fixtures) = fixtures("truncated_copies_yield_complete_records_and_inspect_exits_0")
    else {
        return;
    };
    let source =
        fixtures.join("rosbag2/ros2-rosbag2/rosbag2_tests/resources/mcap/cdr_test/cdr_test_0.mcap");
    let bytes = std::fs::read(&source).expect("read");
    let (_, whole) = read_messages(&source);
    assert_eq!(whole.len(), 7);
    let dir = tempfile::tempdir().expect("tempdir");
    let mut previous = 0;
    for fraction in [0.1, 0.3, 0.5, 0.7, 0.9] {
        let cut = dir.path().join(format!("cut-{fraction}.mcap"));
        std::fs::write(&cut, &bytes[..(bytes.len() as f64 * fraction) as usize]).expect("write");
        let (scan, got) = read_messages(&cut);
        assert!(
            scan.truncated.is_some(),
            "cut at {fraction} is marked truncated"
        );
        assert!(
            got.len() >= previous && got.len() <= whole.len(),
            "cut at {fraction}: {} messages",
            got.len()
        );
        assert_eq!(
            got[..],
            whole[..got.len()],
            "what is read of a cut file is a prefix of the whole"
        );
        previous = got.len();
        let report = json(&dpdata_ok(&[
            "inspect",
            cut.to_str().expect("path"),
            "--json",
        ]));
        assert_eq!(report["truncated"], true);
        assert_eq!(report["messages"].as_u64(), Some(got.len() as u64));
    }
    let report = json(&dpdata_ok(&[
        "inspect",
        source.to_str().expect("path"),
        "--json",
    ]));
    assert_eq!(report["truncated"], false);
    let topics: Vec<(&str, u64)> = report["channels"]
        .as_array()
        .expect("channels")
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().expect("topic"),
                c["messages"].as_u64().expect("count"),
            )
        })
        .collect();
    assert_eq!(topics, vec![("/test_topic", 3), ("/array_topic", 4)]);
}

#[test]
fn non_mcap_files_are_a_clear_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cases: [(&str, &[u8]); 3] = [
        ("empty.mcap", b""),
        (
            "random.mcap",
            &[0x13, 0x37, 0xde, 0xad, 0xbe, 0xef, 0x00, 0x42, 0x99],
        ),
        ("text.mcap", b"hello, not a log\n"),
    ];
    for (name, content) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, content).expect("write");
        let err = mcap::read(&path, |_, _| Ok(()))
            .expect_err("not mcap")
            .to_string();
        assert!(
            err.contains(name) && err.contains("not an MCAP file"),
            "{err}"
        );
        let out = dpdata(&["inspect", path.to_str().expect("path")]);
        assert_eq!(out.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(name) && !stderr.contains("panicked"),
            "{stderr}"
        );
    }
}
