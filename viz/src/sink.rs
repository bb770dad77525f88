//! Where a recording goes: an `.rrd` file (written beside the target, renamed when complete), a running
//! viewer over gRPC, or a viewer spawned for it.

use std::path::{Path, PathBuf};

use rerun::blueprint::{Blueprint, BlueprintActivation, ContainerLike};
use rerun::{RecordingStream, RecordingStreamBuilder};

use crate::{Error, Result};

/// The address `--connect` uses when none is given (the viewer's default gRPC port).
pub const DEFAULT_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// The application id of every dpdata recording.
pub const APPLICATION_ID: &str = "dpdata";

/// A recording's destination.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sink {
    /// An `.rrd` file.
    Save(PathBuf),
    /// A viewer (or `rerun` server) listening at a `rerun+http://HOST:PORT/proxy` address.
    Connect(String),
    /// A viewer started from `PATH` (the `rerun` binary of `pip install rerun-sdk`).
    Spawn,
}

/// An open recording: log through [`Recording::stream`], then [`Recording::finish`].
/// A recording dropped without `finish` (an error while logging) removes its partial file.
pub struct Recording {
    stream: Option<RecordingStream>,
    staged: Option<(PathBuf, PathBuf)>,
}

fn staging_path(target: &Path) -> PathBuf {
    let mut name = target.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    target.with_file_name(name)
}

impl Recording {
    /// Opens a recording named `name` on `sink`. Wall-clock `log_time` is not logged, so rows are
    /// indexed only by the dataset's timelines.
    pub fn open(name: &str, sink: &Sink) -> Result<Recording> {
        let builder = RecordingStreamBuilder::new(APPLICATION_ID).recording_name(name);
        let (stream, staged) = match sink {
            Sink::Save(target) => {
                if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
                    std::fs::create_dir_all(parent).map_err(|source| Error::Io {
                        path: parent.to_path_buf(),
                        error: source,
                    })?;
                }
                let staging = staging_path(target);
                let stream = builder
                    .save(&staging)
                    .map_err(|e| Error::rerun(staging.display(), e))?;
                (stream, Some((staging, target.clone())))
            }
            Sink::Connect(url) => (
                builder
                    .connect_grpc_opts(url.clone())
                    .map_err(|e| Error::rerun(format!("connecting to {url}"), e))?,
                None,
            ),
            Sink::Spawn => (
                builder
                    .spawn()
                    .map_err(|e| Error::rerun("spawning a viewer (is `rerun` on PATH?)", e))?,
                None,
            ),
        };
        stream.set_log_time_enabled(false);
        Ok(Recording {
            stream: Some(stream),
            staged,
        })
    }

    /// The stream to log to.
    pub fn stream(&self) -> &RecordingStream {
        self.stream
            .as_ref()
            .expect("the stream lives until finish or drop")
    }

    /// Sends the layout as the recording's active and default blueprint, flushes everything and, for a
    /// file, moves the complete recording into place.
    pub fn finish(mut self, layout: ContainerLike) -> Result<()> {
        let stream = self
            .stream
            .take()
            .expect("the stream lives until finish or drop");
        Blueprint::new(layout)
            .send(
                &stream,
                BlueprintActivation {
                    make_active: true,
                    make_default: true,
                },
            )
            .map_err(|e| Error::rerun("blueprint", e))?;
        stream
            .flush_blocking()
            .map_err(|e| Error::rerun("flush", e))?;
        // Dropping the last handle closes the file sink, which writes the footer.
        drop(stream);
        if let Some((staging, target)) = self.staged.take() {
            std::fs::rename(&staging, &target).map_err(|source| Error::Io {
                path: target,
                error: source,
            })?;
        }
        Ok(())
    }
}

impl Drop for Recording {
    fn drop(&mut self) {
        drop(self.stream.take());
        if let Some((staging, _)) = self.staged.take() {
            std::fs::remove_file(staging).ok();
        }
    }
}
