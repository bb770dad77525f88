//! One `ffmpeg` child process, the decoder's or the encoder's: its log read on a thread of its own
//! (the last lines kept for an error), an error that names the file with the exit status and the
//! log's end, and a Drop that kills, waits and joins, so that neither the process nor the thread
//! outlives the stream that started them.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, ChildStdin, ChildStdout, Command, Stdio};
use std::thread::JoinHandle;

use crate::{Error, Result};

/// The lines of FFmpeg's log kept for an error message.
const LOG_LINES_KEPT: usize = 20;

/// The last [`LOG_LINES_KEPT`] lines of a log.
#[derive(Debug, Default)]
pub(super) struct LogTail(VecDeque<String>);

impl LogTail {
    /// Keeps `line`, forgetting the oldest beyond the bound.
    pub(super) fn push(&mut self, line: &str) {
        if self.0.len() == LOG_LINES_KEPT {
            self.0.pop_front();
        }
        self.0.push_back(line.trim().to_string());
    }
}

/// A running `ffmpeg` writing to or reading from `file`.
pub(super) struct Process {
    file: PathBuf,
    child: Child,
    log: Option<JoinHandle<LogTail>>,
}

impl Process {
    /// Starts `command` (an `ffmpeg` at `ffmpeg` about `file`, its stdin and stdout set by the
    /// caller) with its stderr handed to `read_log` on a thread; gives the process and the pipes
    /// the command asked for.
    pub(super) fn spawn(
        command: &mut Command,
        (ffmpeg, file): (&Path, &Path),
        read_log: impl FnOnce(ChildStderr) -> LogTail + Send + 'static,
    ) -> Result<(Process, Option<ChildStdin>, Option<ChildStdout>)> {
        let mut child = command
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| Error::io(ffmpeg, e))?;
        let (stdin, stdout) = (child.stdin.take(), child.stdout.take());
        let log = child
            .stderr
            .take()
            .map(|stderr| std::thread::spawn(|| read_log(stderr)));
        let process = Process {
            file: file.to_path_buf(),
            child,
            log,
        };
        if process.log.is_none() {
            return Err(Error::format(file, "ffmpeg started without its log pipe"));
        }
        Ok((process, stdin, stdout))
    }

    /// Waits for the process to end: an error ([`Process::failure`]) unless it succeeded.
    pub(super) fn wait(&mut self) -> Result<()> {
        match self.child.wait() {
            Ok(status) if status.success() => Ok(()),
            Ok(_) => Err(self.failure("ffmpeg failed")),
            Err(e) => Err(Error::io(&self.file, e)),
        }
    }

    /// An error naming the file: `what`, the exit status when the process ended on its own (it is
    /// killed otherwise), and the end of its log.
    pub(super) fn failure(&mut self, what: &str) -> Error {
        let status = match self.child.try_wait() {
            Ok(Some(status)) => format!(" ({status})"),
            _ => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                String::new()
            }
        };
        let log = self
            .log
            .take()
            .and_then(|l| l.join().ok())
            .unwrap_or_default();
        let tail: Vec<String> = log.0.into();
        Error::format(&self.file, format!("{what}{status}: {}", tail.join(" | ")))
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(log) = self.log.take() {
            let _ = log.join();
        }
    }
}
