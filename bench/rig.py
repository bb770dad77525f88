"""Benchmark: ingest of a real camera rig's recordings (issue 40), dpdata against the Python loop
users write and against the floor no ingest can go under.

The rig, written here by independent writers (mcap + mcap-ros2-support, PIL): two cameras of
640x480 JPEG at quality 90 and 30 Hz (sensor_msgs/msg/CompressedImage), a 7-joint arm plus
gripper at 100 Hz (sensor_msgs/msg/JointState) and a Float64MultiArray command of 8 values at
50 Hz; one file a recording, `--seconds` long (60). The config maps both cameras, the joints as
the state and the command as the action.

Each size (`--sizes` files, and one file `--long` times as long) is ingested at each `--jobs`
setting (10 Hz to 224x224, 30 Hz to 224x224, 10 Hz to 96x96, 10 Hz at full size) and in each of
`--formats` (the cameras' `image_format`: png, jpeg at quality 95, source), side by side:
- dpdata (`dpdata ingest`, release build, every core);
- the Python loop (mcap, mcap-ros2-support, PIL, pyarrow) writing the same format (PNG at PIL's
  level 1, JPEG at quality 95, or the message's bytes when no resize is needed), once in one
  process and once over a `multiprocessing.Pool` with a worker per core, a file each;
- the floor: reading, decompressing and CDR-decoding every message, and decoding, resizing and
  encoding the frames the output needs in its format, nothing else, over the same Pool.
Each prints the wall time, MB/s of input, frames/s of output and the peak RSS (GNU time); dpdata's
line also the mean size of a stored camera frame. With `--repeat N`, every side runs N times in
rounds and the medians are printed, the wall time's range beside it.

usage: rig.py --dpdata PATH [--sizes 1,4,16] [--long 4] [--seconds 60] [--jobs all|10Hz224,...]
              [--formats png,jpeg,source] [--repeat N] [--png-levels PNG_LEVELS_BENCH]
       rig.py --peer single|pool|floor --fps F --size S --format F --out DIR FILE...   (one side)
"""
import argparse
import glob
import io
import multiprocessing
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mcap_ingest import COMPRESSED_IMAGE_SCHEMA, IMAGE_TYPE, JOINT_STATE_SCHEMA, MULTI_ARRAY_SCHEMA, asof  # noqa: E402
from peak_rss import run_measured  # noqa: E402

SECOND = 1_000_000_000
CAMERAS = {"observation.images.front": "/rig/front/image/compressed", "observation.images.wrist": "/rig/wrist/image/compressed"}
JOINTS, COMMAND = "/rig/joint_states", "/rig/command"
NAMES = [f"joint{i}" for i in range(1, 8)] + ["gripper"]
RATES = {JOINTS: 100, COMMAND: 50, **{topic: 30 for topic in CAMERAS.values()}}
JOBS = {"10 Hz 224": (10, 224), "30 Hz 224": (30, 224), "10 Hz 96": (10, 96), "10 Hz full": (10, None)}


def camera_frames(camera, count=30):
    """`count` distinct 640x480 JPEGs (quality 90) of a lit scene with a moving block and sensor noise,
    about 85 KB each like the rig's; a recording cycles through them."""
    rng = np.random.default_rng(camera)
    ys, xs = np.mgrid[0:480, 0:640]
    base = np.stack([xs / 640 * 180 + 40, ys / 480 * 160 + 50, np.full(xs.shape, 90.0 + 40 * camera)], axis=-1)
    out = []
    for k in range(count):
        frame = base.copy()
        x0, y0 = 100 + 12 * k, 150 + 5 * k
        frame[y0 : y0 + 120, x0 : x0 + 160] = (200, 60 + 4 * k, 40)
        frame += rng.normal(0, 9, frame.shape)
        buffer = io.BytesIO()
        Image.fromarray(np.clip(frame, 0, 255).astype(np.uint8)).save(buffer, format="JPEG", quality=90)
        out.append(buffer.getvalue())
    return out


def write_recording(path, seconds, start, frames):
    """One recording: every topic at its rate, log times in order."""
    from mcap_ros2.writer import Writer

    records = []
    for topic, rate in RATES.items():
        for i in range(int(seconds * rate)):
            records.append((start + i * SECOND // rate, topic, i))
    records.sort()
    with open(path, "wb") as stream:
        writer = Writer(stream)
        schemas = {JOINTS: writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_SCHEMA),
                   COMMAND: writer.register_msgdef("std_msgs/msg/Float64MultiArray", MULTI_ARRAY_SCHEMA)}
        image_schema = writer.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE_SCHEMA)
        for t, topic, i in records:
            header = {"stamp": {"sec": t // SECOND, "nanosec": t % SECOND}, "frame_id": "rig"}
            phase = i / RATES[topic]
            if topic == JOINTS:
                message = {"header": header, "name": NAMES, "position": [float(np.sin(phase + j)) for j in range(8)],
                           "velocity": [], "effort": []}
            elif topic == COMMAND:
                message = {"layout": {"dim": [], "data_offset": 0}, "data": [float(np.sin(phase + j + 0.1)) for j in range(8)]}
            else:
                camera = list(CAMERAS.values()).index(topic)
                message = {"header": header, "format": "jpeg", "data": frames[camera][i % len(frames[camera])]}
            writer.write_message(topic, schemas.get(topic, image_schema), message, log_time=t, publish_time=t)
        writer.finish()


def config(fps, size, fmt="png"):
    text = f'fps = {fps}\n[features."observation.state"]\ntopic = "{JOINTS}"\nfields = ["position[0:8]"]\n' \
           f'[features.action]\ntopic = "{COMMAND}"\nfields = ["data[0:8]"]\n'
    for feature, topic in CAMERAS.items():
        text += f'[features."{feature}"]\ntopic = "{topic}"\n' + (f"image = [{size}, {size}]\n" if size else "image = [480, 640]\n")
        if fmt != "png":
            text += f'image_format = "{fmt}"\n'
    return text


# ---------------------------------------------------------------- the Python sides

def read(path):
    """Per topic: log times and decoded values (the JPEG bytes for the cameras)."""
    series = {topic: ([], []) for topic in RATES}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros in reader.iter_decoded_messages(topics=list(RATES), log_time_order=False):
            times, values = series[channel.topic]
            times.append(message.log_time)
            values.append(list(ros.position) if channel.topic == JOINTS else list(ros.data) if channel.topic == COMMAND else ros.data)
    return {topic: (np.array(times, dtype=np.int64), values) for topic, (times, values) in series.items()}


def picked(series, fps):
    t0 = max(int(times[0]) for times, _ in series.values())
    t_end = min(int(times[-1]) for times, _ in series.values())
    ticks = np.arange(t0, t_end + 1, SECOND // fps, dtype=np.int64)
    return {topic: asof(times, ticks) for topic, (times, _) in series.items()}, len(ticks)


def frame(data, size, fmt):
    """One camera frame as `fmt` stores it: PNG (PIL level 1), JPEG (quality 95), or the message's
    own JPEG when no resize is needed (`source`)."""
    if fmt == "source" and not size:
        return data
    picture = Image.open(io.BytesIO(data)).convert("RGB")
    if size:
        picture = picture.resize((size, size), Image.BILINEAR)
    buffer = io.BytesIO()
    if fmt == "png":
        picture.save(buffer, format="PNG", compress_level=1)
    else:
        picture.save(buffer, format="JPEG", quality=95)
    return buffer.getvalue()


def convert(job):
    """The Python loop on one file: sync, decode and resize, encode, one parquet file; its frames."""
    path, out, fps, size, index, fmt = job
    series = read(path)
    at, n = picked(series, fps)
    columns = {
        "observation.state": pa.array([series[JOINTS][1][i] for i in at[JOINTS]], pa.list_(pa.float32(), 8)),
        "action": pa.array([series[COMMAND][1][i] for i in at[COMMAND]], pa.list_(pa.float32(), 8)),
    }
    for feature, topic in CAMERAS.items():
        columns[feature] = pa.array([{"bytes": frame(series[topic][1][i], size, fmt), "path": None} for i in at[topic]], type=IMAGE_TYPE)
    columns.update({"timestamp": pa.array(np.arange(n) / fps, pa.float32()), "frame_index": pa.array(np.arange(n)),
                    "episode_index": pa.array(np.full(n, index)), "task_index": pa.array(np.zeros(n, dtype=np.int64))})
    os.makedirs(f"{out}/data/chunk-000", exist_ok=True)
    pq.write_table(pa.table(columns), f"{out}/data/chunk-000/episode_{index:06d}.parquet")
    return n


def floor(job):
    """Reading, decompressing and CDR-decoding every message, then decoding, resizing and encoding
    the frames the output needs in the output's format (libjpeg-turbo, PIL's resize and zlib): what no
    ingest of that format can skip. Nothing is synchronized beyond the picks, nothing is written."""
    path, _, fps, size, _, fmt = job
    series = read(path)
    at, n = picked(series, fps)
    for topic in CAMERAS.values():
        for i in at[topic]:
            frame(series[topic][1][i], size, fmt)
    return n


def peer(args):
    jobs = [(path, args.out, args.fps, args.size or None, i, args.format) for i, path in enumerate(args.files)]
    if args.peer == "single":
        frames = sum(map(convert, jobs))
    else:
        with multiprocessing.Pool(os.cpu_count()) as pool:
            frames = sum(pool.map(convert if args.peer == "pool" else floor, jobs, chunksize=1))
    print(frames)


# ---------------------------------------------------------------- the benchmark

def frame_kb(dataset):
    """The mean size of a camera frame's encoded bytes in `dataset` (the cells, not the parquet
    files, which dictionary-encode the rig's repeating frames)."""
    import pyarrow.compute as pc
    sizes = []
    for path in glob.glob(f"{dataset}/data/*/*.parquet"):
        table = pq.read_table(path, columns=list(CAMERAS))
        for feature in CAMERAS:
            cells = table.column(feature).combine_chunks().field("bytes")
            sizes.extend(pc.binary_length(cells).to_pylist())
    return sum(sizes) / max(len(sizes), 1) / 1e3


def timed(command):
    started = time.perf_counter()
    code, stderr, peak = run_measured(command)
    if code != 0:
        raise SystemExit(f"`{' '.join(command)}` exited {code}: {stderr.strip()[-600:]}")
    return time.perf_counter() - started, peak


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dpdata")
    ap.add_argument("--sizes", default="1,4,16")
    ap.add_argument("--long", type=float, default=4, help="also one file this many times --seconds (0: none)")
    ap.add_argument("--seconds", type=float, default=60)
    ap.add_argument("--jobs", default="all", help="all, or the names of JOBS to run, comma-separated (10Hz224,30Hz224,10Hz96,10Hzfull)")
    ap.add_argument("--formats", default="png", help="the cameras' image_format values to run, comma-separated (png,jpeg,source)")
    ap.add_argument("--repeat", type=int, default=1, help="rounds of every side; the medians are printed (with the range)")
    ap.add_argument("--png-levels", help="media's png_levels bench binary: first time PNG's settings on the rig's frames")
    ap.add_argument("--peer", choices=["single", "pool", "floor"])
    ap.add_argument("--format", default="png")
    ap.add_argument("--fps", type=int)
    ap.add_argument("--size", type=int)
    ap.add_argument("--out")
    ap.add_argument("files", nargs="*")
    args = ap.parse_args()
    if args.peer:
        return peer(args)
    if not args.dpdata:
        ap.error("--dpdata is required")
    work = tempfile.mkdtemp(prefix="dpdata-rig-")
    try:
        frames = [camera_frames(c) for c in range(2)]
        if args.png_levels:
            paths = []
            for k, data in enumerate(frames[0]):
                paths.append(f"{work}/frame_{k:02d}.jpg")
                with open(paths[-1], "wb") as f:
                    f.write(data)
            print("PNG settings on the rig's camera frames (dpdata's resizer, one core):", flush=True)
            subprocess.run([args.png_levels, *paths], check=True)
        print(f"rig: 2 cameras 640x480 JPEG q90 at 30 Hz (mean {np.mean([len(f) for f in frames[0]]) / 1e3:.0f} KB a frame), "
              f"8 joints at 100 Hz, a command at 50 Hz; {os.cpu_count()} cores")
        sets = [(f"{n} x {args.seconds:.0f} s", n, args.seconds) for n in map(int, args.sizes.split(","))]
        if args.long:
            sets.append((f"1 x {args.seconds * args.long:.0f} s", 1, args.seconds * args.long))
        wanted = args.jobs.split(",")
        jobs = {name: job for name, job in JOBS.items() if args.jobs == "all" or name.replace(" ", "") in wanted}
        for label, count, seconds in sets:
            folder = f"{work}/{label.replace(' ', '')}"
            os.makedirs(folder)
            for i in range(count):
                write_recording(f"{folder}/rec_{i:03d}.mcap", seconds, (1_760_000_000 + 1000 * i) * SECOND, frames)
            files = sorted(glob.glob(f"{folder}/*.mcap"))
            megabytes = sum(os.path.getsize(f) for f in files) / 1e6
            print(f"\n{label}: {len(files)} files, {megabytes:,.0f} MB")
            for (job, (fps, size)), fmt in [(j, f) for j in jobs.items() for f in args.formats.split(",")]:
                with open(f"{work}/config.toml", "w") as f:
                    f.write(config(fps, size, fmt))
                out = f"{work}/out"
                sides = [("dpdata ingest", [args.dpdata, "ingest", folder, "--config", f"{work}/config.toml", "--out", out, "--overwrite"])]
                for side in ("single", "pool", "floor"):
                    sides.append(({"single": "python, one process", "pool": "python, Pool", "floor": "floor (read, decode, encode), Pool"}[side],
                                  [sys.executable, os.path.abspath(__file__), "--peer", side, "--fps", str(fps), "--size", str(size or 0),
                                   "--format", fmt, "--out", out, *files]))
                walls, peaks, size_note = {name: [] for name, _ in sides}, {name: [] for name, _ in sides}, ""
                label_of = f"{job} {fmt}"
                output_frames = count * int(seconds * fps) * len(CAMERAS)
                # Rounds of every side in turn, so a slow spell of the machine falls on all of them.
                for _ in range(args.repeat):
                    for name, command in sides:
                        shutil.rmtree(out, ignore_errors=True)
                        wall, peak = timed(command)
                        walls[name].append(wall)
                        peaks[name].append(peak)
                        if name == "dpdata ingest" and not size_note:
                            size_note = f"  {frame_kb(out):6.1f} KB a frame"
                results = {name: float(np.median(w)) for name, w in walls.items()}
                for name, _ in sides:
                    wall, spread = results[name], ""
                    if args.repeat > 1:
                        spread = f" ({min(walls[name]):.1f}-{max(walls[name]):.1f})"
                    print(f"  {label_of:17} {name:34} {wall:7.1f} s{spread}  {megabytes / wall:6.1f} MB/s  "
                          f"{output_frames / wall:7.0f} frames/s  peak {np.median(peaks[name]):7.0f} MB"
                          f"{size_note if name == 'dpdata ingest' else ''}", flush=True)
                ours = results["dpdata ingest"]
                print(f"  {label_of:17} python one process / dpdata {results['python, one process'] / ours:.2f}x, "
                      f"Pool / dpdata {results['python, Pool'] / ours:.2f}x, dpdata / floor "
                      f"{ours / results['floor (read, decode, encode), Pool']:.2f}x", flush=True)
            shutil.rmtree(folder, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
