"""The peak resident memory of a child process, measured by GNU time (`/usr/bin/time -f %M`): its
child is forked from a process of a few MB, so the figure is the command's own (a child forked from
this Python process would count this process's memory too, as Linux carries the peak across exec)."""

import os
import subprocess
import tempfile

GNU_TIME = "/usr/bin/time"
MARK = "peak-rss-kib="


def run_measured(command):
    """Runs `command` (stdout discarded); returns (exit code, stderr text, peak RSS in MB)."""
    if not os.access(GNU_TIME, os.X_OK):
        raise SystemExit(f"{GNU_TIME} is missing (Debian package `time`; `make bench` installs it)")
    with tempfile.TemporaryFile() as stderr:
        code = subprocess.run([GNU_TIME, "-f", MARK + "%M", *command], stdout=subprocess.DEVNULL, stderr=stderr).returncode
        stderr.seek(0)
        text = stderr.read().decode(errors="replace")
    # GNU time appends its line last (after a child's unterminated output, on the same line).
    at = text.rfind(MARK)
    if at < 0:
        return code, text, float("nan")
    number = text[at + len(MARK):].split("\n", 1)[0].strip()
    text = text[:at].replace(f"Command exited with non-zero status {code}\n", "")
    return code, text, int(number) / 1024
