"""Frame-rate teleop logs written with mcap-ros2-support: every topic at the 10 Hz control rate, each
stamped a few ms before the step's tick, with jitter common to the step, on a loop clock that wanders.

usage: make_frame_rate_logs.py OUTDIR [FILES] [STEPS]

Writes OUTDIR/log00.mcap ... (FILES logs of STEPS steps, default 10 x 90) and OUTDIR/dpdata.toml.
Step k of a log happens at T_k = T0 + k * 100 ms + w_k, where w_k is a random walk (+-0.3 ms per step:
the controller's clock against the recorder's), and with common jitter j_k uniform in [-2 ms, +2 ms]:
  /state    std_msgs/msg/Float64MultiArray  [k]               logged at T_k - 4 ms + j_k
  /camera   sensor_msgs/msg/Image           4x4 rgb8, all k   logged at T_k - 3 ms + j_k
  /command  std_msgs/msg/Float64MultiArray  [k]               logged at T_k - 1 ms + j_k
(a controller that reads the state, grabs a frame, then sends the command). A frame is paired right
when its state, command and camera hold the same k. Seeded: the same arguments give the same files.
"""
import os
import sys

import numpy as np
from mcap_ros2.writer import Writer

MS = 1_000_000
T0 = 1_765_000_000 * 1_000_000_000
W = H = 4
SEP = "=" * 80
HEADER = f"{SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n{SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
IMAGE = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n" + HEADER
ARRAY = f"std_msgs/MultiArrayLayout layout\nfloat64[] data\n{SEP}\nMSG: std_msgs/MultiArrayLayout\nstd_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n{SEP}\nMSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"

CONFIG = """fps = 10
[features."observation.state"]
topic = "/state"
fields = ["data"]
[features.action]
topic = "/command"
fields = ["data"]
[features."observation.images.camera"]
topic = "/camera"
image = [4, 4]
"""

# Per topic: how long before the step's tick its message is logged.
LAG_MS = {"/state": 4, "/camera": 3, "/command": 1}


def write_log(path, steps, rng):
    wander = np.cumsum(rng.uniform(-0.3, 0.3, steps)) * MS
    jitter = rng.uniform(-2.0, 2.0, steps) * MS
    messages = []
    for k in range(steps):
        tick = T0 + k * 100 * MS + int(wander[k])
        for topic, lag in LAG_MS.items():
            messages.append((tick - lag * MS + int(jitter[k]), topic, k))
    messages.sort()
    with open(path, "wb") as stream:
        writer = Writer(stream)
        image = writer.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        array = writer.register_msgdef("std_msgs/msg/Float64MultiArray", ARRAY)
        for t, topic, k in messages:
            if topic == "/camera":
                header = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "cam"}
                data = bytes([k % 256]) * (W * H * 3)
                message = {"header": header, "height": H, "width": W, "encoding": "rgb8", "is_bigendian": 0, "step": W * 3, "data": data}
                writer.write_message(topic, image, message, log_time=t, publish_time=t)
            else:
                message = {"layout": {"dim": [], "data_offset": 0}, "data": [float(k)]}
                writer.write_message(topic, array, message, log_time=t, publish_time=t)
        writer.finish()


def main():
    outdir = sys.argv[1]
    files = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    steps = int(sys.argv[3]) if len(sys.argv) > 3 else 90
    os.makedirs(outdir, exist_ok=True)
    rng = np.random.default_rng(20261217)
    for i in range(files):
        write_log(os.path.join(outdir, f"log{i:02}.mcap"), steps, rng)
    with open(os.path.join(outdir, "dpdata.toml"), "w", encoding="utf-8") as f:
        f.write(CONFIG)
    print(f"{files} logs of {steps} steps at 10 Hz")


if __name__ == "__main__":
    main()
