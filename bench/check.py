"""Benchmark: `dpdata check` and `dpdata check --deep` on Push-T (the zarr fixture ingested with
presets/pusht.toml), its camera stored as PNG and as video, against lerobot-doctor's checks on the
same folders and against the cost of just reading the dataset (one process, pyarrow for the
parquet files, PIL for the PNG frames, PyAV for the video frames) and of FFmpeg decoding the
videos to nothing, which is what `check --deep` runs.

Each command runs `--repeat` times and the best wall time is printed, with the findings each tool
reported. lerobot-doctor runs from its own venv (`make doctor-venv`); where it is not installed
the line says so.

usage: check.py --dpdata PATH [--doctor PATH] [--zarr PATH] [--repeat N]
"""
import argparse
import glob
import io
import json
import os
import shutil
import subprocess
import tempfile
import time

from video import pusht_video_config

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def best_of(repeat, job):
    times, result = [], None
    for _ in range(repeat):
        started = time.perf_counter()
        result = job()
        times.append(time.perf_counter() - started)
    return min(times), result


def run_json(args):
    """Runs `args`; its stdout as JSON (None when it prints none), and its exit code."""
    done = subprocess.run(args, capture_output=True, text=True)
    try:
        return json.loads(done.stdout), done.returncode
    except json.JSONDecodeError:
        return None, done.returncode


def read_everything(root):
    """Every parquet file read whole, every PNG frame and every video frame decoded: the floor a
    check that looks at every value and frame cannot go under. Returns (rows, frames)."""
    import av
    import pyarrow.parquet as pq
    from PIL import Image

    rows = frames = 0
    for path in sorted(glob.glob(f"{root}/data/**/*.parquet", recursive=True)):
        table = pq.read_table(path)
        rows += table.num_rows
        for name in table.column_names:
            column = table.column(name)
            if str(column.type).startswith("struct<bytes"):
                for cell in column.to_pylist():
                    Image.open(io.BytesIO(cell["bytes"])).load()
                    frames += 1
    for path in sorted(glob.glob(f"{root}/videos/**/*.mp4", recursive=True)):
        with av.open(path) as container:
            for frame in container.decode(video=0):
                frame.to_ndarray(format="rgb24")
                frames += 1
    return rows, frames


def read_tables(root):
    """The parquet files read whole, nothing decoded: what a metadata-and-values check reads."""
    import pyarrow.parquet as pq

    return sum(pq.read_table(p).num_rows for p in glob.glob(f"{root}/**/*.parquet", recursive=True))


def doctor_findings(report):
    """lerobot-doctor's JSON report as counts of results by status."""
    counts = {}

    def walk(value):
        if isinstance(value, dict):
            status = value.get("status") or value.get("severity")
            if isinstance(status, str) and ("name" in value or "check" in value or "message" in value):
                counts[status.lower()] = counts.get(status.lower(), 0) + 1
            for v in value.values():
                walk(v)
        elif isinstance(value, list):
            for v in value:
                walk(v)

    walk(report)
    return ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "no results parsed"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--doctor", default=os.path.join(ROOT, ".venv-doctor", "bin", "lerobot-doctor"))
    parser.add_argument("--zarr", default=os.environ.get("DPDATA_FIXTURES", os.path.join(ROOT, "..", "shared", "fixtures")) + "/pusht/pusht_cchi_v7_replay.zarr")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    if not os.path.isdir(args.zarr):
        print(f"check: skipped, no Push-T zarr at {args.zarr} (set DPDATA_FIXTURES)")
        return
    work = tempfile.mkdtemp(prefix="dpdata-check-")
    try:
        config = pusht_video_config(work)
        datasets = {"png": f"{work}/png", "video": f"{work}/video"}
        subprocess.run([args.dpdata, "ingest", args.zarr, "--config", f"{ROOT}/presets/pusht.toml", "--out", datasets["png"]], check=True, stdout=subprocess.DEVNULL)
        subprocess.run([args.dpdata, "ingest", args.zarr, "--config", config, "--out", datasets["video"]], check=True, stdout=subprocess.DEVNULL)
        doctor = args.doctor if os.access(args.doctor, os.X_OK) else None
        print(f"check: Push-T, best of {args.repeat}; lerobot-doctor: {doctor or 'not installed (make doctor-venv)'}")
        print(f"{'camera':<7}{'what':<40}{'wall':>9}  result")
        for camera, root in datasets.items():
            floor_s, (rows, frames) = best_of(args.repeat, lambda: read_everything(root))
            tables_s, _ = best_of(args.repeat, lambda: read_tables(root))
            lines = [
                ("read the parquet files (pyarrow)", tables_s, f"{rows} rows"),
                ("read + decode every frame (PIL/PyAV)", floor_s, f"{rows} rows, {frames} frames"),
            ]
            videos = sorted(glob.glob(f"{root}/videos/**/*.mp4", recursive=True))
            ffmpeg = shutil.which("ffmpeg")
            if videos and ffmpeg:
                decode = [[ffmpeg, "-hide_banner", "-nostdin", "-loglevel", "error", "-i", v, "-map", "0:v:0", "-f", "null", "-"] for v in videos]
                ffmpeg_s, _ = best_of(args.repeat, lambda: [subprocess.run(c, check=True) for c in decode])
                lines.append(("ffmpeg -f null (what --deep runs)", ffmpeg_s, f"{len(videos)} files"))
            for deep in (False, True):
                command = [args.dpdata, "check", root, "--json"] + (["--deep"] if deep else [])
                wall, (report, code) = best_of(args.repeat, lambda: run_json(command))
                errors = sum(f["severity"] == "error" for f in report["findings"]) if report else "?"
                warnings = sum(f["severity"] == "warning" for f in report["findings"]) if report else "?"
                name = "dpdata check --deep" if deep else "dpdata check"
                lines.append((name, wall, f"exit {code}, {errors} errors, {warnings} warnings"))
            if doctor:
                wall, (report, code) = best_of(args.repeat, lambda: run_json([doctor, "check", root, "--json"]))
                lines.append(("lerobot-doctor check (11 checks)", wall, f"exit {code}, {doctor_findings(report)}"))
            for name, wall, result in lines:
                print(f"{camera:<7}{name:<40}{wall:>8.2f}s  {result}")
            base = dict((n, w) for n, w, _ in lines)
            ratios = [f"check / read tables {base['dpdata check'] / tables_s:.2f}x",
                      f"--deep / read + decode {base['dpdata check --deep'] / floor_s:.2f}x"]
            if doctor:
                ratios.append(f"lerobot-doctor / check --deep {base['lerobot-doctor check (11 checks)'] / base['dpdata check --deep']:.2f}x")
            print(f"{camera:<7}ratios: " + "; ".join(ratios))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
