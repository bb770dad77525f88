//! ROS bags through the Python rosbags library, embedded with pyo3: ROS 1 `.bag` files (none, bz2 and
//! lz4 chunks) and ROS 2 bags (folders with `metadata.yaml`, `.db3` or `.mcap` storage, split bags).
//! Python hands over the connection table once and then batches of raw message bytes; the messages
//! are decoded in Rust by the decoders MCAP uses, with the GIL released.
//!
//! The counts each connection declares are checked against the messages yielded. rosbags 0.11.9
//! yields no message at all from rosbag2 folders whose metadata.yaml QoS differs from the storage's;
//! then the storage files are read directly (MCAP natively, `.db3` through rosbags one file at a time).

use std::collections::BTreeMap;
use std::ffi::CString;
use std::path::{Path, PathBuf};

use pyo3::prelude::*;
use pyo3::pybacked::PyBackedBytes;

pub use dpdata_core::python::interpreter;
use dpdata_core::python::{self, Package};

/// The pinned rosbags the bridge is tested with.
pub const ROSBAGS: Package = Package {
    module: "rosbags",
    requirement: "rosbags==0.11.9",
};

use crate::source::mcap::{self as mcap_source, McapChannel, McapSchema, RawMessage};
use crate::{Error, Result};

/// Messages handed to Rust per crossing of the bridge.
const BATCH: usize = 4096;

const BRIDGE: &str = include_str!("../../python/dpdata_bridge.py");

/// What a bag declared and yielded, per connection.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BagScan {
    /// Connections as channels (ROS 1 connections are `ros1`/`ros1msg`, ROS 2 `cdr`/`ros2msg`).
    pub channels: BTreeMap<u16, McapChannel>,
    /// Messages each connection declares.
    pub declared: BTreeMap<u16, u64>,
    /// Messages each connection yielded.
    pub yielded: BTreeMap<u16, u64>,
}

/// One connection as the bridge lists it (`connections` in `dpdata_bridge.py`).
#[derive(Debug, Clone, FromPyObject)]
#[pyo3(from_item_all)]
struct Connection {
    id: u32,
    topic: String,
    msgtype: String,
    /// `MSG` or `IDL`.
    format: String,
    /// The definition text.
    text: String,
    /// `cdr` or `ros1`.
    serialization: String,
    /// Messages the bag declares for it.
    count: u64,
}

fn channel_of(connection: &Connection, path: &Path) -> Result<McapChannel> {
    let ros1 = connection.serialization == "ros1";
    let schema_encoding = match (connection.format.as_str(), ros1) {
        ("MSG", true) => "ros1msg",
        ("MSG", false) => "ros2msg",
        ("IDL", _) => "ros2idl",
        _ => "",
    };
    let id = u16::try_from(connection.id).map_err(|_| {
        Error::input(
            path,
            format!(
                "connection id {} (topic {}) is past 65,535, the most channels dpdata reads from one bag",
                connection.id, connection.topic
            ),
        )
    })?;
    Ok(McapChannel {
        id,
        topic: connection.topic.clone(),
        message_encoding: connection.serialization.clone(),
        schema: Some(std::sync::Arc::new(McapSchema {
            id,
            name: connection.msgtype.clone(),
            encoding: schema_encoding.into(),
            data: connection.text.as_bytes().to_vec(),
        })),
        metadata: BTreeMap::new(),
    })
}

/// The first line of a Python exception, as a message.
fn python_error(py: Python<'_>, error: &PyErr) -> String {
    let kind = error
        .get_type(py)
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "error".into());
    format!("{kind}: {}", error.value(py))
}

/// Reads one bag (or, `standalone`, one storage file of a rosbag2 folder) and passes every message on
/// in the bag's time order.
pub fn read_bag(
    path: &Path,
    standalone: bool,
    mut on_message: impl FnMut(&McapChannel, RawMessage<'_>) + Send,
) -> Result<BagScan> {
    let fail = |why: String| Error::input(path, format!("rosbags cannot read it: {why}"));
    Python::attach(|py| -> Result<BagScan> {
        python::ready(py, ROSBAGS).map_err(|why| Error::input(path, why))?;
        let as_error = |e: PyErr| fail(python_error(py, &e));
        let code = CString::new(BRIDGE).map_err(|e| fail(e.to_string()))?;
        let module = PyModule::from_code(py, &code, c"dpdata_bridge.py", c"dpdata_bridge")
            .map_err(as_error)?;
        let reader = module
            .getattr("open_reader")
            .and_then(|f| f.call1((path.display().to_string(), standalone)))
            .map_err(as_error)?;
        let connections: Vec<Connection> = module
            .getattr("connections")
            .and_then(|f| f.call1((&reader,)))
            .and_then(|c| c.extract())
            .map_err(as_error)?;
        let mut scan = BagScan::default();
        for connection in &connections {
            let channel = channel_of(connection, path)?;
            scan.declared.insert(channel.id, connection.count);
            scan.yielded.insert(channel.id, 0);
            scan.channels.insert(channel.id, channel);
        }
        let batches = module
            .getattr("batches")
            .and_then(|f| f.call1((&reader, BATCH)))
            .and_then(|b| b.try_iter())
            .map_err(as_error)?;
        for batch in batches {
            let batch: Vec<(u32, u64, PyBackedBytes)> =
                batch.and_then(|b| b.extract()).map_err(as_error)?;
            let channels = &scan.channels;
            let yielded = &mut scan.yielded;
            let on_message = &mut on_message;
            py.detach(|| {
                for (id, time, data) in &batch {
                    let id = *id as u16;
                    let Some(channel) = channels.get(&id) else {
                        continue;
                    };
                    *yielded.entry(id).or_default() += 1;
                    on_message(
                        channel,
                        RawMessage {
                            channel_id: id,
                            sequence: 0,
                            log_time_ns: *time,
                            publish_time_ns: *time,
                            data,
                        },
                    );
                }
            });
        }
        let _ = reader.call_method0("close");
        Ok(scan)
    })
}

/// How a bag was read, and what to warn about.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BagRead {
    /// Connections (of the last reader used).
    pub channels: BTreeMap<u16, McapChannel>,
    /// `rosbags`, or `storage files (...)` after the fallback.
    pub reader: String,
    /// Count mismatches and the like.
    pub warnings: Vec<String>,
}

/// Reads a bag with rosbags; when a rosbag2 folder yields nothing although its connections declare
/// messages, reads its storage files directly. `next_stream` is called before each file after the
/// first, so channel ids of different files stay apart.
pub fn read_with_fallback(
    path: &Path,
    on_message: &mut (impl FnMut(&McapChannel, RawMessage<'_>) + Send),
    next_stream: &mut impl FnMut(),
) -> Result<BagRead> {
    let scan = match read_bag(path, false, &mut *on_message) {
        Ok(scan) => scan,
        // rosbags refuses some folders it could read file by file (an unknown serialization format).
        Err(refused) if path.is_dir() && !storage_files(path)?.is_empty() => {
            let mut read = read_storage_files(path, on_message, next_stream)?;
            read.warnings.insert(
                0,
                format!("WARNING: rosbags refused the folder ({refused}); read its storage files directly"),
            );
            return Ok(read);
        }
        Err(refused) => return Err(refused),
    };
    let declared: u64 = scan.declared.values().sum();
    let yielded: u64 = scan.yielded.values().sum();
    let mut read = BagRead {
        channels: scan.channels.clone(),
        reader: "rosbags".into(),
        warnings: Vec::new(),
    };
    for (id, channel) in &scan.channels {
        let (d, y) = (scan.declared[id], scan.yielded[id]);
        if d != y {
            read.warnings.push(format!(
                "WARNING: {}: rosbags yielded {y} of the {d} messages the bag declares",
                channel.topic
            ));
        }
    }
    if !(path.is_dir() && yielded == 0 && declared > 0) {
        return Ok(read);
    }
    let mut direct = read_storage_files(path, on_message, next_stream)?;
    read.warnings.push(
        "rosbags yielded no message from the folder (its metadata.yaml does not match the storage); read its storage files directly".into(),
    );
    read.warnings.append(&mut direct.warnings);
    read.channels = direct.channels;
    read.reader = direct.reader;
    Ok(read)
}

/// Reads the storage files of a rosbag2 folder one by one: MCAP natively, `.db3` through rosbags.
fn read_storage_files(
    path: &Path,
    on_message: &mut (impl FnMut(&McapChannel, RawMessage<'_>) + Send),
    next_stream: &mut impl FnMut(),
) -> Result<BagRead> {
    let files = storage_files(path)?;
    let mut read = BagRead::default();
    for file in &files {
        next_stream();
        if file.extension().is_some_and(|e| e == "mcap") {
            let scan = mcap_source::read(file, |c, m| {
                on_message(c, m);
                Ok(())
            })?;
            read.channels = scan.channels;
        } else {
            read.channels = read_bag(file, true, &mut *on_message)?.channels;
        }
    }
    read.reader = format!(
        "storage files ({})",
        files
            .iter()
            .filter_map(|f| f.file_name().map(|n| n.to_string_lossy().into_owned()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(read)
}

/// The `.mcap` and `.db3` files of a rosbag2 folder, in name order.
fn storage_files(folder: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(folder).map_err(|e| Error::input(folder, e.to_string()))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap" || x == "db3"))
        .collect();
    files.sort();
    Ok(files)
}
