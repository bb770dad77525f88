"""A sharded `dpdata ingest` on a Ray cluster: one Ray task per shard, then one `dpdata merge`.

Each task runs the dpdata binary (on a path every worker sees) as `dpdata ingest ... --shard I/N`
into WORK/shards/I. A task that fails, or whose worker dies, is retried (`--retries`); a shard whose
output is already complete (it reads back, and its manifest is shard I of N of the same config and
inputs) is skipped, so a rerun after a crash resumes where it stopped. The merge then writes OUT,
byte for byte the dataset one `dpdata ingest` of the same inputs writes.

usage: dpdata_ray.py --dpdata BIN --shards N --work DIR --out OUT [--config dpdata.toml]
                     [--address ADDR] [--num-cpus C] [--retries R] [--json] INPUT...

Nothing in dpdata depends on Ray; this file only drives the CLI. Test hook: with
DPDATA_RAY_KILL_SHARD=I and DPDATA_RAY_KILL_MARKER=FILE, the first attempt at shard I (while FILE
does not exist) creates FILE, starts the ingest, and kills it and its own worker mid-shard.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import ray
from ray import cloudpickle

# The workers need not have this file: imported from another driver, its functions travel by value
# (run as a script, they do anyway).
if __name__ != "__main__":
    cloudpickle.register_pickle_by_value(sys.modules[__name__])


def config_hash(dpdata, config):
    """The config's hash as dpdata normalizes it (`dpdata config check --json`); `None` without one."""
    if config is None:
        return None
    out = subprocess.run([dpdata, "config", "check", config, "--json"], check=True, capture_output=True, text=True).stdout
    return json.loads(out)["config_hash"]


def shard_is_complete(dpdata, folder, index, count, expected_hash):
    """Whether `folder` holds shard `index` of `count` of this ingest, complete and readable."""
    manifest_path = os.path.join(folder, "dpdata", "manifest.json")
    if not os.path.isfile(manifest_path):
        return False
    try:
        manifest = json.load(open(manifest_path))
    except (OSError, ValueError):
        return False
    if manifest.get("shard") != {"index": index, "count": count}:
        return False
    if expected_hash is not None and manifest.get("config_hash") != expected_hash:
        return False
    if not manifest.get("inputs"):
        return True  # a shard that holds none of the inputs: its manifest is all there is
    # It reads back (the dataset is moved into place only once complete; this checks its files).
    return subprocess.run([dpdata, "inspect", folder, "--json"], capture_output=True).returncode == 0


@ray.remote
def ingest_shard(dpdata, inputs, config, folder, index, count, expected_hash):
    """Ingests shard `index` of `count` into `folder` unless it is there already; returns what it did."""
    if shard_is_complete(dpdata, folder, index, count, expected_hash):
        return {"shard": index, "status": "skipped"}
    args = [dpdata, "ingest", *inputs, *(["--config", config] if config else []),
            "--out", folder, "--shard", f"{index}/{count}", "--overwrite", "--json"]
    started = time.monotonic()
    process = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    kill_hook(index, process, folder)
    stdout, stderr = process.communicate()
    if process.returncode != 0:
        raise RuntimeError(f"shard {index}/{count}: dpdata ingest failed ({process.returncode}): {stderr.strip()}")
    report = json.loads(stdout)
    return {"shard": index, "status": "ingested", "episodes": report["episodes"], "seconds": time.monotonic() - started}


def kill_hook(index, process, folder):
    """The test hook: on the first attempt at one shard, once the ingest is writing (its staging
    folder exists), kill it and this worker."""
    if os.environ.get("DPDATA_RAY_KILL_SHARD") != str(index):
        return
    marker = os.environ["DPDATA_RAY_KILL_MARKER"]
    if os.path.exists(marker):
        return
    staging = os.path.join(os.path.dirname(folder), f".{os.path.basename(folder)}.partial-{process.pid}")
    deadline = time.monotonic() + 30
    while not os.path.isdir(staging) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.001)
    mid_shard = os.path.isdir(staging) and process.poll() is None
    process.kill()
    process.wait()
    with open(marker, "w") as out:
        out.write(json.dumps({"shard": index, "worker": os.getpid(), "mid_shard": mid_shard}) + "\n")
    os.kill(os.getpid(), signal.SIGKILL)


def run(dpdata, inputs, shards, work, out, config=None, retries=3):
    """Plans the shards, runs them as Ray tasks (retried), merges; returns the run's report."""
    dpdata = os.path.abspath(dpdata)
    inputs = list(inputs)
    config = os.path.abspath(config) if config else None
    expected_hash = config_hash(dpdata, config)
    folders = [os.path.join(os.path.abspath(work), "shards", str(i)) for i in range(shards)]
    os.makedirs(os.path.dirname(folders[0]), exist_ok=True)
    task = ingest_shard.options(max_retries=retries, retry_exceptions=True)
    pending = [task.remote(dpdata, inputs, config, folders[i], i, shards, expected_hash) for i in range(shards)]
    results = ray.get(pending)
    merge = subprocess.run([dpdata, "merge", *folders, "--out", out, "--overwrite", "--json"], capture_output=True, text=True)
    if merge.returncode != 0:
        raise RuntimeError(f"dpdata merge failed: {merge.stderr.strip()}")
    merged = json.loads(merge.stdout)
    return {
        "shards": results,
        "skipped": sum(r["status"] == "skipped" for r in results),
        "episodes": merged["episodes"],
        "frames": merged["frames"],
        "out": out,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("inputs", nargs="+")
    parser.add_argument("--dpdata", required=True, help="the dpdata binary, on a path every worker sees")
    parser.add_argument("--shards", type=int, required=True)
    parser.add_argument("--work", required=True, help="where the shards go (a folder every worker sees)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--config")
    parser.add_argument("--address", help="a running cluster (default: RAY_ADDRESS, else a local one)")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local cluster")
    parser.add_argument("--retries", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    ray.init(address=args.address, num_cpus=args.num_cpus if not args.address else None, log_to_driver=False)
    report = run(args.dpdata, args.inputs, args.shards, args.work, args.out, args.config, args.retries)
    if args.json:
        print(json.dumps(report))
    else:
        for shard in report["shards"]:
            print(f"shard {shard['shard']}: {shard['status']}" + (f", {shard['episodes']} episodes in {shard['seconds']:.1f} s" if shard["status"] == "ingested" else ""))
        print(f"merged {report['episodes']} episodes, {report['frames']} frames into {report['out']}")


if __name__ == "__main__":
    sys.exit(main())
