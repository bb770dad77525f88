"""Takes a screenshot of the Rerun viewer showing a recording, headless: the `rerun` binary of the pip
package (`rerun-sdk`, same version as dpdata's SDK) runs with `--headless` on a software Vulkan
driver (Debian: `apt-get install mesa-vulkan-drivers libvulkan1`), and the Python SDK asks it for a
screenshot over gRPC. No X server or GPU is needed.

usage: screenshot.py RRD OUT.png [--rerun PATH] [--port 9878] [--size 1600x1000] [--wait 20]
"""
import argparse
import os
import shutil
import signal
import subprocess
import sys
import time

from rerun.experimental import ViewerClient


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("rrd")
    parser.add_argument("out")
    parser.add_argument("--rerun", default=shutil.which("rerun") or os.path.join(os.path.dirname(sys.executable), "rerun"))
    parser.add_argument("--port", type=int, default=9878)
    parser.add_argument("--size", default="1600x1000")
    parser.add_argument("--wait", type=float, default=20.0, help="seconds to let the viewer load and draw")
    args = parser.parse_args()
    if not os.path.isfile(args.rrd):
        sys.exit(f"screenshot: no recording at {args.rrd}")
    log = open(args.out + ".viewer.log", "w")
    viewer = subprocess.Popen(
        [args.rerun, "--headless", "--bind", "127.0.0.1", "--port", str(args.port),
         "--window-size", args.size, "--hide-welcome-screen", args.rrd],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        env={**os.environ, "RERUN_ANALYTICS": "0"}, start_new_session=True)
    try:
        time.sleep(args.wait)
        if viewer.poll() is not None:
            sys.exit(f"screenshot: the viewer exited with {viewer.returncode}; see {log.name}")
        client = ViewerClient.connect(f"rerun+http://127.0.0.1:{args.port}/proxy")
        client.save_screenshot(os.path.abspath(args.out))
        for _ in range(50):
            if os.path.isfile(args.out) and os.path.getsize(args.out) > 0:
                break
            time.sleep(0.2)
        else:
            sys.exit(f"screenshot: the viewer wrote no {args.out}; see {log.name}")
        print(f"wrote {args.out} ({os.path.getsize(args.out)} bytes) of {args.rrd}")
    finally:
        os.killpg(viewer.pid, signal.SIGTERM)
        viewer.wait(timeout=30)


if __name__ == "__main__":
    main()
