"""Benchmark: `dpdata ingest` of ROS 2 MCAP logs against the same job in Python (mcap +
mcap-ros2-support decoding, numpy as-of sync, PIL for the images, pyarrow), low-dim and with the
camera. Prints, per variant, the input size, the times, the throughputs and the ratio.

usage: mcap_ingest.py --dpdata PATH [--episodes 200] [--repeat 5] [--logs DIR] [--synthetic]
                      [--python-only]

  --logs DIR     use the *.mcap files in DIR instead of generating logs
  --synthetic    generate the logs here (mcap-ros2-support writer) instead of `dpdata sample-data`
  --python-only  time the Python pipeline alone (no `dpdata ingest`)

The logs hold, per episode file, /robot/joint_states (sensor_msgs/msg/JointState, names x, y)
at 50 Hz, /robot/command (std_msgs/msg/Float64MultiArray, 2 values) at 20 Hz and
/camera/image/compressed (sensor_msgs/msg/CompressedImage, 64x64 RGB PNG) at 10 Hz.
"messages" counts the messages on the topics a variant maps; "MB" is the size of all the input
files (the camera's chunks are read in both variants). Both sides sync as-of at 10 fps on the
grid t0 = max of the first log times, ticks t0 + k * 100 ms up to the min of the last ones.
The exit status is 1 when a dpdata step failed (the Python timings are still printed).
"""
import argparse
import glob
import io
import os
import shutil
import sys
import tempfile
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

from peak_rss import run_measured

FPS = 10
SECOND = 1_000_000_000
JOINTS = "/robot/joint_states"
COMMAND = "/robot/command"
CAMERA = "/camera/image/compressed"
IMAGE_SIZE = (64, 64)  # height, width

LOWDIM_CONFIG = f"""fps = {FPS}
[features."observation.state"]
topic = "{JOINTS}"
fields = ["position{{x,y}}"]
[features.action]
topic = "{COMMAND}"
fields = ["data[0:2]"]
"""
CAMERA_CONFIG = LOWDIM_CONFIG + f"""[features."observation.image"]
topic = "{CAMERA}"
image = [{IMAGE_SIZE[0]}, {IMAGE_SIZE[1]}]
"""
IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


# ---------------------------------------------------------------- the Python pipeline

def read_episode(path, images):
    """Per topic: log times (int64, stably sorted) and values, decoding every message."""
    topics = [JOINTS, COMMAND] + ([CAMERA] if images else [])
    series = {topic: ([], []) for topic in topics}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, ros in reader.iter_decoded_messages(topics=topics, log_time_order=False):
            times, values = series[channel.topic]
            times.append(message.log_time)
            if channel.topic == JOINTS:
                names = list(ros.name)
                values.append((ros.position[names.index("x")], ros.position[names.index("y")]))
            elif channel.topic == COMMAND:
                values.append(tuple(ros.data[0:2]))
            else:
                values.append(ros.data)
    out = {}
    for topic, (times, values) in series.items():
        if not times:
            raise ValueError(f"{path}: no messages on {topic}")
        times = np.array(times, dtype=np.int64)
        order = np.argsort(times, kind="stable")
        out[topic] = (times[order], [values[i] for i in order])
    return out


def asof(times, ticks):
    """Index of the latest sample at or before each tick (the later one on ties)."""
    return np.searchsorted(times, ticks, side="right") - 1


def reencode(data):
    picture = Image.open(io.BytesIO(data)).convert("RGB")
    if picture.size != (IMAGE_SIZE[1], IMAGE_SIZE[0]):
        picture = picture.resize((IMAGE_SIZE[1], IMAGE_SIZE[0]), Image.BILINEAR)
    buffer = io.BytesIO()
    picture.save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def python_pipeline(files, out, images):
    states, actions, pngs, episodes, frames = [], [], [], [], []
    for episode, path in enumerate(files):
        series = read_episode(path, images)
        t0 = max(int(times[0]) for times, _ in series.values())
        t_end = min(int(times[-1]) for times, _ in series.values())
        ticks = np.arange(t0, t_end + 1, SECOND // FPS, dtype=np.int64)
        picked = {topic: asof(times, ticks) for topic, (times, _) in series.items()}
        joint_values = np.array(series[JOINTS][1], dtype=np.float64)
        command_values = np.array(series[COMMAND][1], dtype=np.float64)
        states.append(joint_values[picked[JOINTS]].astype(np.float32))
        actions.append(command_values[picked[COMMAND]].astype(np.float32))
        if images:
            pngs += [{"bytes": reencode(series[CAMERA][1][i]), "path": None} for i in picked[CAMERA]]
        episodes.append(np.full(len(ticks), episode, dtype=np.int64))
        frames.append(np.arange(len(ticks), dtype=np.int64))
    state = np.concatenate(states)
    action = np.concatenate(actions)
    frame = np.concatenate(frames)
    columns = {
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.reshape(-1)), 2),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), 2),
    }
    if images:
        columns["observation.image"] = pa.array(pngs, type=IMAGE_TYPE)
    columns.update({
        "timestamp": pa.array((frame / FPS).astype(np.float32)),
        "frame_index": pa.array(frame),
        "episode_index": pa.array(np.concatenate(episodes)),
        "index": pa.array(np.arange(len(frame), dtype=np.int64)),
        "task_index": pa.array(np.zeros(len(frame), dtype=np.int64)),
    })
    os.makedirs(f"{out}/data/chunk-000", exist_ok=True)
    pq.write_table(pa.table(columns), f"{out}/data/chunk-000/file-000.parquet", compression="snappy")
    return len(frame)


# ---------------------------------------------------------------- synthetic logs (--synthetic)

HEADER_DEPENDENCIES = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
JOINT_STATE_SCHEMA = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
""" + HEADER_DEPENDENCIES
MULTI_ARRAY_SCHEMA = """MultiArrayLayout layout
float64[] data
================================================================================
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
================================================================================
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""
COMPRESSED_IMAGE_SCHEMA = """std_msgs/Header header
string format
uint8[] data
""" + HEADER_DEPENDENCIES


def write_synthetic_logs(directory, episodes, seed=7):
    """Logs shaped like `dpdata sample-data`'s: a point moving to a target, seen by a camera."""
    from mcap_ros2.writer import Writer

    os.makedirs(directory, exist_ok=True)
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0 : IMAGE_SIZE[0], 0 : IMAGE_SIZE[1]]
    for episode in range(episodes):
        start = (1_700_000_000 + 100 * episode) * SECOND
        duration = float(rng.uniform(4.0, 6.0))
        target = rng.uniform(-1, 1, size=2)
        origin = rng.uniform(-1, 1, size=2)

        def point(t):
            s = min(t / duration, 1.0)
            return origin + (target - origin) * (3 * s * s - 2 * s * s * s)

        records = []
        for topic, rate in ((JOINTS, 50), (COMMAND, 20), (CAMERA, 10)):
            period = SECOND // rate
            for i in range(int(duration * rate)):
                nominal = start + i * period
                log_time = nominal + int(rng.integers(-2_000_000, 2_000_000, endpoint=True))
                t = i / rate
                header = {"stamp": {"sec": nominal // SECOND, "nanosec": nominal % SECOND}, "frame_id": "robot"}
                if topic == JOINTS:
                    p = point(t)
                    message = {"header": header, "name": ["x", "y"], "position": [float(p[0]), float(p[1])]}
                elif topic == COMMAND:
                    message = {"layout": {"dim": [], "data_offset": 0},
                               "data": [float(v) for v in point(t + 0.3)]}
                else:
                    p = point(t)
                    column, row = (p[0] + 1) / 2 * (IMAGE_SIZE[1] - 1), (p[1] + 1) / 2 * (IMAGE_SIZE[0] - 1)
                    disc = (xs - column) ** 2 + (ys - row) ** 2 < 36
                    pixels = np.stack([xs * 4, ys * 4, np.full_like(xs, 96)], axis=-1).astype(np.uint8)
                    pixels[disc] = (255, 255, 255)
                    buffer = io.BytesIO()
                    Image.fromarray(pixels).save(buffer, format="PNG")
                    message = {"header": header, "format": "png", "data": buffer.getvalue()}
                records.append((log_time, topic, message))
        records.sort(key=lambda r: r[0])
        with open(os.path.join(directory, f"episode_{episode:06d}.mcap"), "wb") as stream:
            writer = Writer(stream)
            schemas = {
                JOINTS: writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_SCHEMA),
                COMMAND: writer.register_msgdef("std_msgs/msg/Float64MultiArray", MULTI_ARRAY_SCHEMA),
                CAMERA: writer.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE_SCHEMA),
            }
            for log_time, topic, message in records:
                writer.write_message(topic, schemas[topic], message, log_time=log_time, publish_time=log_time)
            writer.finish()


# ---------------------------------------------------------------- running

def best_of(repeat, job):
    times = []
    result = None
    for _ in range(repeat):
        started = time.perf_counter()
        result = job()
        times.append(time.perf_counter() - started)
    return min(times), result


class StepFailed(Exception):
    pass


def run(command):
    """Runs `command`; returns its peak resident memory in MB."""
    code, stderr, peak = run_measured(command)
    if code != 0:
        tail = "\n    ".join(stderr.strip().splitlines()[-8:])
        raise StepFailed(f"`{' '.join(command)}` exited {code}:\n    {tail}")
    return peak


def message_counts(files):
    counts = {}
    for path in files:
        with open(path, "rb") as stream:
            summary = make_reader(stream).get_summary()
        if summary is None or summary.statistics is None:
            raise StepFailed(f"{path} has no summary statistics")
        for channel_id, count in summary.statistics.channel_message_counts.items():
            topic = summary.channels[channel_id].topic
            counts[topic] = counts.get(topic, 0) + count
    return counts


def compare(ours_dir, theirs_dir):
    """A short agreement line between the two outputs (frames and low-dim values)."""
    def load(directory):
        files = sorted(glob.glob(f"{directory}/data/*/*.parquet"))
        return pa.concat_tables([pq.read_table(f, columns=["episode_index", "observation.state", "action"]) for f in files])

    try:
        ours, theirs = load(ours_dir), load(theirs_dir)
    except Exception as err:  # a report line only
        return f"could not compare the outputs: {err}"
    if ours.num_rows != theirs.num_rows:
        return f"frames differ: dpdata {ours.num_rows}, python {theirs.num_rows}"
    error = 0.0
    for name in ("observation.state", "action"):
        a = ours.column(name).combine_chunks().flatten().to_numpy()
        b = theirs.column(name).combine_chunks().flatten().to_numpy()
        error = max(error, float(np.max(np.abs(a.astype(np.float64) - b))) if len(a) else 0.0)
    return f"outputs agree on {ours.num_rows} frames, max abs difference {error:.3g} (state, action)"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dpdata", help="the dpdata binary")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--logs", help="existing directory of *.mcap logs (skips generation)")
    parser.add_argument("--synthetic", action="store_true", help="generate the logs in Python")
    parser.add_argument("--python-only", action="store_true", help="do not run dpdata ingest")
    args = parser.parse_args()
    need_dpdata = not args.python_only or not (args.logs or args.synthetic)
    if need_dpdata and not args.dpdata:
        parser.error("--dpdata is required (unless --python-only with --logs or --synthetic)")
    if args.dpdata and not os.path.exists(args.dpdata):
        sys.exit(f"no dpdata binary at {args.dpdata}")

    work = tempfile.mkdtemp(prefix="dpdata-mcap-bench-")
    failed = []
    try:
        if args.logs:
            logs = args.logs
        else:
            logs = f"{work}/logs"
            started = time.perf_counter()
            if args.synthetic:
                write_synthetic_logs(logs, args.episodes)
                how = "synthetic (Python writer)"
            else:
                try:
                    run([args.dpdata, "sample-data", "--out", logs, "--episodes", str(args.episodes), "--overwrite"])
                except StepFailed as err:
                    sys.exit(f"generating the logs failed: {err}\n(use --synthetic to write them in Python)")
                how = "dpdata sample-data"
            print(f"logs: {how}, {time.perf_counter() - started:.1f} s")
        files = sorted(glob.glob(os.path.join(logs, "*.mcap")))
        if not files:
            sys.exit(f"no *.mcap files in {logs} (does `dpdata sample-data` write MCAP logs yet?)")
        megabytes = sum(os.path.getsize(f) for f in files) / 1e6
        counts = message_counts(files)
        print(f"{len(files)} MCAP files, {megabytes:.1f} MB, {sum(counts.values())} messages; "
              f"best of {args.repeat}; {os.cpu_count()} cores")

        for label, config_text, images in (("low-dim (state 2, action 2)", LOWDIM_CONFIG, False),
                                           ("with 64x64 camera (PNG)", CAMERA_CONFIG, True)):
            topics = [JOINTS, COMMAND] + ([CAMERA] if images else [])
            messages = sum(counts.get(topic, 0) for topic in topics)
            config = f"{work}/{'camera' if images else 'lowdim'}.toml"
            with open(config, "w", encoding="utf-8") as f:
                f.write(config_text)
            ours_out, theirs_out = f"{work}/ours", f"{work}/theirs"

            peaks = []

            def ours():
                peaks.append(run([args.dpdata, "ingest", logs, "--config", config, "--out", ours_out, "--overwrite"]))

            def theirs():
                shutil.rmtree(theirs_out, ignore_errors=True)
                return python_pipeline(files, theirs_out, images)

            t_ours = None
            if not args.python_only:
                try:
                    t_ours, _ = best_of(args.repeat, ours)
                except StepFailed as err:
                    failed.append(label)
                    print(f"{label}: dpdata ingest failed: {err}")
            try:
                t_py, frames = best_of(args.repeat, theirs)
            except ValueError as err:
                sys.exit(f"python pipeline: {err}")

            print(f"{label}: {messages} messages, {megabytes:.1f} MB, {frames} frames")
            if t_ours is not None:
                print(f"  dpdata  {t_ours:8.2f} s  {messages / t_ours:12.0f} msg/s  {megabytes / t_ours:8.1f} MB/s  peak RSS {max(peaks):.0f} MB")
            print(f"  python  {t_py:8.2f} s  {messages / t_py:12.0f} msg/s  {megabytes / t_py:8.1f} MB/s")
            if t_ours is not None:
                print(f"  ratio = python/ours = {t_py / t_ours:.1f}x")
                print(f"  {compare(ours_out, theirs_out)}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if failed:
        print(f"dpdata failed for: {', '.join(failed)}")
        sys.exit(1)


if __name__ == "__main__":
    main()
