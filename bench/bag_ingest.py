"""Benchmark: `dpdata ingest` of a ROS 1 bag (rosbags over the pyo3 bridge, decoding in Rust) against
rosbags alone doing the same mapping (AnyReader + deserialize + numpy as-of sync at 10 fps).

usage: bag_ingest.py --dpdata PATH [--seconds 600] [--repeat 3]

The bag is written here with rosbags' writer: /joint_states (sensor_msgs/msg/JointState, 7 joints) at
200 Hz and /command (std_msgs/msg/Float64MultiArray, 7 values) at 50 Hz, lz4 chunks. Both sides take
the 7 positions by joint name and the 7 commands, as-of at 10 fps. Prints times, messages/s and the
ratio.
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore

from peak_rss import run_measured

SECOND = 1_000_000_000
JOINTS = [f"joint{i}" for i in range(7)]
CONFIG = f"""fps = 10
[features."observation.state"]
topic = "/joint_states"
fields = ["position{{{",".join(JOINTS)}}}"]
[features.action]
topic = "/command"
fields = ["data[0:7]"]
"""


def write_bag(path, seconds):
    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    t0 = 1_700_000_000 * SECOND
    empty = np.array([], dtype=np.float64)
    messages = 0
    writer = Writer(path)
    writer.set_compression(Writer.CompressionFormat.LZ4)
    with writer:
        joints = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        command = writer.add_connection("/command", "std_msgs/msg/Float64MultiArray", typestore=store)
        layout = types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        for k in range(seconds * 200):
            t = t0 + k * SECOND // 200
            stamp = types["builtin_interfaces/msg/Time"](sec=t // SECOND, nanosec=t % SECOND)
            header = types["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="base")
            position = np.sin(np.arange(7) + k / 200.0)
            state = types["sensor_msgs/msg/JointState"](header=header, name=JOINTS, position=position, velocity=empty, effort=empty)
            writer.write(joints, t, store.serialize_ros1(state, "sensor_msgs/msg/JointState"))
            messages += 1
            if k % 4 == 0:
                target = types["std_msgs/msg/Float64MultiArray"](layout=layout, data=position + 0.1)
                writer.write(command, t + 1_000_000, store.serialize_ros1(target, "std_msgs/msg/Float64MultiArray"))
                messages += 1
    return messages


def rosbags_pipeline(path):
    """rosbags alone: read, deserialize, take the values, sync as-of at 10 fps."""
    series = {"/joint_states": ([], []), "/command": ([], [])}
    with AnyReader([Path(path)]) as reader:
        for connection, t, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            if connection.topic == "/joint_states":
                order = {name: i for i, name in enumerate(message.name)}
                values = message.position[[order[j] for j in JOINTS]]
            else:
                values = message.data[:7]
            series[connection.topic][0].append(t)
            series[connection.topic][1].append(values)
    t0 = max(times[0] for times, _ in series.values())
    t_end = min(times[-1] for times, _ in series.values())
    ticks = np.arange(t0, t_end + 1, SECOND // 10)
    out = {}
    for topic, (times, values) in series.items():
        index = np.searchsorted(np.array(times), ticks, side="right") - 1
        out[topic] = np.array(values, dtype=np.float32)[index]
    return len(ticks)


def best(function, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return min(times), result


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--seconds", type=int, default=600)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = os.path.join(tmp, "teleop.bag")
        messages = write_bag(bag, args.seconds)
        size = os.path.getsize(bag) / 1e6
        config = os.path.join(tmp, "dpdata.toml")
        with open(config, "w", encoding="utf-8") as f:
            f.write(CONFIG)

        peaks = []

        def ours():
            out = os.path.join(tmp, "out")
            code, stderr, peak = run_measured([args.dpdata, "ingest", bag, "--config", config, "--out", out, "--overwrite"])
            if code != 0:
                sys.exit(f"dpdata ingest failed:\n{stderr}")
            peaks.append(peak)

        ours_time, _ = best(ours, args.repeat)
        theirs_time, frames = best(lambda: rosbags_pipeline(bag), args.repeat)
    print(f"ROS 1 bag (lz4), {messages} messages, {size:.1f} MB, {frames} frames at 10 fps; best of {args.repeat}")
    print(f"  dpdata (rosbags bridge + Rust decoding)  {ours_time:6.2f} s  {messages / ours_time:9.0f} msg/s  peak RSS {max(peaks):.0f} MB")
    print(f"  rosbags alone (deserialize + numpy)      {theirs_time:6.2f} s  {messages / theirs_time:9.0f} msg/s")
    print(f"  ratio = rosbags/ours = {theirs_time / ours_time:.1f}x")


if __name__ == "__main__":
    main()
