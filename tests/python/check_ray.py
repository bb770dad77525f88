"""Runs contrib/ray/dpdata_ray.py on one local Ray cluster (2 CPUs) twice: first with the test hook
killing shard KILL's ingest and its worker mid-shard, then again over the same work folder.

usage: check_ray.py DPDATA CONFIG SHARDS KILL WORK OUT INPUT...   (run from the inputs' folder)
Prints one JSON object: both runs' reports and what the hook recorded.
"""
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "contrib", "ray"))

import ray  # noqa: E402

import dpdata_ray  # noqa: E402


def main(dpdata, config, shards, kill, work, out, *inputs):
    marker = os.path.abspath(os.path.join(work, "killed.json"))
    os.makedirs(work, exist_ok=True)
    os.environ["DPDATA_RAY_KILL_SHARD"] = kill
    os.environ["DPDATA_RAY_KILL_MARKER"] = marker
    ray.init(num_cpus=2, log_to_driver=False, include_dashboard=False)
    try:
        first = dpdata_ray.run(dpdata, inputs, int(shards), work, out, config)
        killed = json.load(open(marker))
        rerun = dpdata_ray.run(dpdata, inputs, int(shards), work, out, config)
    finally:
        ray.shutdown()
    print(json.dumps({"first": first, "killed": killed, "rerun": rerun}))


if __name__ == "__main__":
    main(*sys.argv[1:])
