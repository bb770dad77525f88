"""A ROS 1 bag and a ROS 2 bag written with rosbags' own writers, the dpdata.toml that maps them, and the
frames dpdata must make of them (expected.json, the format check_mcap_frames.py reads).

usage: make_bags.py OUTDIR

Both bags hold the same 3 s: /joint_states (sensor_msgs/msg/JointState, joints a, b in an order that
alternates per message) at 50 Hz and /command (std_msgs/msg/Float64MultiArray, 2 values) at 20 Hz,
with 0-3 ms of timestamp jitter. Expected frames: a 10 fps grid from the latest first message to the
earliest last one, `asof` sampling, computed here with numpy.
"""
import json
import os
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_typestore

FPS = 10
SECOND = 1_000_000_000
T0 = 1_765_000_000 * SECOND
CONFIG = """fps = 10
task = "bag writer test"
[features."observation.state"]
topic = "/joint_states"
fields = ["position{b,a}"]
[features.action]
topic = "/command"
fields = ["data[0:2]"]
"""


def messages(seed=5):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(3 * 50):
        t = T0 + k * SECOND // 50 + int(rng.integers(0, 3_000_000))
        s = (t - T0) / SECOND
        values = {"a": np.sin(s), "b": np.cos(2 * s)}
        names = ["a", "b"] if k % 2 == 0 else ["b", "a"]
        out.append(("/joint_states", t, names, [values[n] for n in names]))
    for k in range(3 * 20):
        t = T0 + k * SECOND // 20 + int(rng.integers(0, 3_000_000))
        s = (t - T0) / SECOND
        out.append(("/command", t, None, [0.5 * s, -s]))
    out.sort(key=lambda m: m[1])
    return out


def build(store, topic, t, names, values, ros1):
    types = store.types
    if topic == "/command":
        layout = types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        return "std_msgs/msg/Float64MultiArray", types["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.array(values))
    stamp = types["builtin_interfaces/msg/Time"](sec=t // SECOND, nanosec=t % SECOND)
    # The ROS 1 Header has a sequence number; the ROS 2 one does not.
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="base", **({"seq": 0} if ros1 else {}))
    empty = np.array([], dtype=np.float64)
    message = types["sensor_msgs/msg/JointState"](header=header, name=names, position=np.array(values), velocity=empty, effort=empty)
    return "sensor_msgs/msg/JointState", message


def write(path, records, ros1):
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    writer = Ros1Writer(path) if ros1 else Ros2Writer(path, version=8)
    connections = {}
    with writer:
        for topic, t, names, values in records:
            msgtype, message = build(store, topic, t, names, values, ros1)
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            data = store.serialize_ros1(message, msgtype) if ros1 else store.serialize_cdr(message, msgtype)
            writer.write(connections[topic], t, data)


def expected(records):
    series = {}
    for topic, t, names, values in records:
        if topic == "/joint_states":
            by_name = dict(zip(names, values))
            values = [by_name["b"], by_name["a"]]
        series.setdefault(topic, ([], []))
        series[topic][0].append(t)
        series[topic][1].append(values)
    t0 = max(times[0] for times, _ in series.values())
    t_end = min(times[-1] for times, _ in series.values())
    ticks = []
    while t0 + len(ticks) * SECOND // FPS <= t_end:
        ticks.append(t0 + len(ticks) * SECOND // FPS)

    def asof(topic):
        times, values = series[topic]
        return [values[np.searchsorted(times, tick, side="right") - 1] for tick in ticks]

    episode = {"ticks_total": len(ticks), "dropped": 0, "frames": len(ticks),
               "features": {"observation.state": asof("/joint_states"), "action": asof("/command")}}
    return [dict(episode, file=name) for name in ("ros1.bag", "ros2")]


def main(argv):
    if len(argv) != 2:
        sys.stderr.write(__doc__)
        return 2
    out = Path(argv[1])
    os.makedirs(out, exist_ok=True)
    records = messages()
    write(out / "ros1.bag", records, ros1=True)
    write(out / "ros2", records, ros1=False)
    (out / "dpdata.toml").write_text(CONFIG, encoding="utf-8")
    (out / "expected.json").write_text(json.dumps({"fps": FPS, "episodes": expected(records)}), encoding="utf-8")
    print(f"ros1.bag and ros2/: {len(records)} messages each")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
