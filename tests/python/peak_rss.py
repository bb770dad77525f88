"""Runs a command with a time limit and prints one JSON line: its exit code (None when it was killed
at the limit), its peak resident memory in MB (getrusage of the waited-for child) and its stderr.

usage: peak_rss.py SECONDS COMMAND [ARGS...]

The figure includes the few MB this Python process held when it forked (Linux carries the peak
across exec); bench/peak_rss.py forks from GNU time instead, which `make test` does not install.
"""

import json
import resource
import subprocess
import sys


def main():
    seconds, command = float(sys.argv[1]), sys.argv[2:]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=seconds)
        code, stderr = done.returncode, done.stderr
    except subprocess.TimeoutExpired as expired:
        code, stderr = None, (expired.stderr or b"").decode(errors="replace")
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    print(json.dumps({"code": code, "peak_mb": peak_kb / 1024, "stderr": stderr}))


if __name__ == "__main__":
    main()
