"""Writes multi-rate ROS 2 MCAP logs with independent writers (mcap, mcap-ros2-support), plus
the dpdata.toml that maps them and the frames that ingest must produce, computed here in numpy.

usage: make_mcap_logs.py OUTDIR

Writes OUTDIR/ep0.mcap, OUTDIR/ep1.mcap, OUTDIR/dpdata.toml and OUTDIR/expected.json.

Each file holds about 3 s of
  /joint_states  sensor_msgs/msg/JointState       50 Hz, names j0 j1 j2 in a shuffled order
  /ee_pose       geometry_msgs/msg/PoseStamped    25 Hz, the orientation turning about a fixed axis,
                                                  the quaternion's sign flipped at random
  /command       std_msgs/msg/Float64MultiArray   20 Hz, 3 values
with log_time = nominal time + uniform jitter in [-3 ms, +3 ms], publish_time = log_time - 1 ms
and header.stamp = nominal time. The messages are written in log_time order except for a few
neighbouring pairs of different topics, swapped. In ep1.mcap /joint_states has a 0.6 s dropout.
ep0.mcap is zstd-compressed in one chunk, ep1.mcap lz4-compressed in many small chunks.

expected.json holds, per file (= episode), the values of each feature at every kept tick of the
sync grid (float64; the dataset stores float32), following the rules that dpdata.toml selects:
  grid: t0 = max over sources of the first sample time, t_end = min of the last; tick k at
        t0 + k * (1e9 // fps) for every tick <= t_end
  asof: latest sample with time <= tick (ties: the later one); staleness tick - time
  nearest: smallest |time - tick| (ties: the earlier one); staleness |time - tick|
  linear: prev = latest sample <= tick, next = first sample > tick; prev when prev is at the
        tick or there is no next, else prev + f (next - prev), quaternions slerped (shortest
        path, normalized lerp above dot 0.9995); staleness min(tick - prev, next - tick)
  a tick is dropped when any source's staleness exceeds max_staleness.
"""
import json
import math
import os
import sys

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

SECOND = 1_000_000_000
MS = 1_000_000
JOINTS = ["j0", "j1", "j2"]
SEPARATOR = "=" * 80

# Message definitions, written out in the .msg language (comments are ours; they are here so
# that readers have to skip comments, as in recorded files).
TIME = """# seconds and nanoseconds since the epoch
int32 sec
uint32 nanosec
"""
HEADER = """# stamp and frame of the data
builtin_interfaces/Time stamp
string frame_id
"""
JOINT_STATE = """# one entry per named joint; position, velocity and effort may be empty
std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
"""
POINT = """float64 x
float64 y
float64 z
"""
QUATERNION = """# x, y, z, w with default values
float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""
POSE = """Point position
Quaternion orientation
"""
POSE_STAMPED = """std_msgs/Header header
Pose pose
"""
DIMENSION = """string label   # name of the dimension
uint32 size    # number of elements
uint32 stride  # elements per step
"""
LAYOUT = """MultiArrayDimension[] dim
uint32 data_offset
"""
FLOAT64_MULTI_ARRAY = """# layout and flat data
MultiArrayLayout layout
float64[] data
"""


def concatenated(main, dependencies):
    """The ROS 2 schema text: the main definition, then one block per dependency."""
    parts = [main.rstrip("\n")]
    for name, text in dependencies:
        parts.append(f"{SEPARATOR}\nMSG: {name}\n{text.rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


SCHEMAS = {
    "sensor_msgs/msg/JointState": concatenated(
        JOINT_STATE, [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)]
    ),
    "geometry_msgs/msg/PoseStamped": concatenated(
        POSE_STAMPED,
        [
            ("std_msgs/Header", HEADER),
            ("builtin_interfaces/Time", TIME),
            ("geometry_msgs/Pose", POSE),
            ("geometry_msgs/Point", POINT),
            ("geometry_msgs/Quaternion", QUATERNION),
        ],
    ),
    "std_msgs/msg/Float64MultiArray": concatenated(
        FLOAT64_MULTI_ARRAY,
        [("std_msgs/MultiArrayLayout", LAYOUT), ("std_msgs/MultiArrayDimension", DIMENSION)],
    ),
}

CONFIG = """fps = 10
task = "multi-rate test"
[sync]
clock = "log_time"        # timestamps used: the MCAP message log_time
method = "asof"           # default method for every feature
max_staleness = 0.25      # seconds; a tick where ANY feature's sample is older than this is dropped
on_stale = "drop"
[features."observation.state"]
sources = [{ topic = "/joint_states", fields = ["position{j2,j0}"] }, { topic = "/command", fields = ["data[2]"] }]
[features."observation.velocity"]
topic = "/joint_states"
fields = ["velocity{j1}"]
sync = "nearest"
[features."observation.ee_pose"]
topic = "/ee_pose"
fields = ["pose.position", "pose.orientation"]
sync = "linear"
[features.action]
topic = "/command"
fields = ["data[0:2]"]
[chunks]
relative_to = "observation.state"
action_dims = [0, 1]
state_dims = [0, 1]
"""
FPS = 10
MAX_STALENESS = 0.25

# (file, start in ns, seed, compression, chunk size, dropout of /joint_states in s from start)
EPISODES = [
    ("ep0.mcap", 1_700_000_000 * SECOND + 123_456_789, 20240, CompressionType.ZSTD, 1 << 20, None),
    ("ep1.mcap", 1_700_000_500 * SECOND + 987_654_321, 20241, CompressionType.LZ4, 2048, (1.2, 1.8)),
]
DURATION = 3.0
SWAPS = 6


# ---------------------------------------------------------------- signals (t in s from start)

def joint_position(j, t):
    return 0.3 * (j + 1) * math.sin(2 * math.pi * 0.5 * t + 1.1 * j) + 0.05 * j


def joint_velocity(j, t):
    return 0.4 * math.cos(2 * math.pi * 0.7 * t + 0.6 * j) - 0.1 * j


def ee_position(t):
    return [0.4 + 0.1 * math.sin(1.3 * t), 0.1 * math.cos(1.3 * t), 0.3 + 0.05 * t]


AXIS = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)


def ee_orientation(t, negate):
    """A rotation about AXIS whose rate grows from 0.6 to 2.1 rad/s (so neighbouring samples
    are sometimes within the normalized-lerp threshold, sometimes not). The quaternion is kept
    with w >= 0 (its sign flips where the angle passes pi) and then negated when asked (the
    same rotation), so that interpolation has to take the shortest path."""
    angle = 0.3 + 0.6 * t + 0.25 * t * t
    half = angle / 2
    q = [AXIS[0] * math.sin(half), AXIS[1] * math.sin(half), AXIS[2] * math.sin(half), math.cos(half)]
    if (q[3] < 0) != negate:
        q = [-v for v in q]
    return q


def command(t):
    return [0.5 * math.sin(1.1 * t), 0.5 * math.cos(0.7 * t) - 0.2, 0.2 * t - 0.1]


# ---------------------------------------------------------------- writing

def stamp(ns):
    return {"sec": ns // SECOND, "nanosec": ns % SECOND}


def episode_messages(start, rng, dropout):
    """All messages of one file as dicts: topic, log_time, publish_time, message, in time order."""
    topics = [
        # topic, period in ns, offset of the first message in ns
        ("/joint_states", 20 * MS, 13 * MS),
        ("/ee_pose", 40 * MS, 41 * MS),
        ("/command", 50 * MS, 27 * MS),
    ]
    records = []
    for topic, period, offset in topics:
        count = int(DURATION * SECOND) // period
        for i in range(count):
            nominal = start + offset + i * period
            t = (nominal - start) / SECOND
            jitter = int(rng.integers(-3 * MS, 3 * MS, endpoint=True))
            if topic == "/joint_states":
                order = [int(k) for k in rng.permutation(3)]
                if dropout is not None and dropout[0] <= t < dropout[1]:
                    continue
                message = {
                    "header": {"stamp": stamp(nominal), "frame_id": "base"},
                    "name": [JOINTS[k] for k in order],
                    "position": [joint_position(k, t) for k in order],
                    "velocity": [joint_velocity(k, t) for k in order],
                    "effort": [],
                }
            elif topic == "/ee_pose":
                p = ee_position(t)
                q = ee_orientation(t, bool(rng.random() < 0.25))
                message = {
                    "header": {"stamp": stamp(nominal), "frame_id": "world"},
                    "pose": {
                        "position": {"x": p[0], "y": p[1], "z": p[2]},
                        "orientation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
                    },
                }
            else:
                message = {
                    "layout": {"dim": [{"label": "cmd", "size": 3, "stride": 3}], "data_offset": 0},
                    "data": command(t),
                }
            log_time = nominal + jitter
            records.append(
                {"topic": topic, "log_time": log_time, "publish_time": log_time - MS, "message": message}
            )
    records.sort(key=lambda r: r["log_time"])  # stable: ties keep the topic order above
    return records


def file_order(records, rng):
    """Time order with SWAPS non-overlapping neighbouring pairs of different topics swapped."""
    order = list(records)
    candidates = [i for i in range(len(order) - 1) if order[i]["topic"] != order[i + 1]["topic"]]
    used = set()
    swapped = 0
    for i in rng.permutation(candidates):
        i = int(i)
        if swapped == SWAPS:
            break
        if i in used or i + 1 in used:
            continue
        order[i], order[i + 1] = order[i + 1], order[i]
        used.update((i, i + 1))
        swapped += 1
    return order


def write_file(path, records, compression, chunk_size):
    sequences = {}
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=compression)
        schemas = {name: writer.register_msgdef(name, text) for name, text in SCHEMAS.items()}
        types = {
            "/joint_states": "sensor_msgs/msg/JointState",
            "/ee_pose": "geometry_msgs/msg/PoseStamped",
            "/command": "std_msgs/msg/Float64MultiArray",
        }
        for record in records:
            topic = record["topic"]
            sequences[topic] = sequences.get(topic, 0) + 1
            writer.write_message(
                topic,
                schemas[types[topic]],
                record["message"],
                log_time=record["log_time"],
                publish_time=record["publish_time"],
                sequence=sequences[topic],
            )
        writer.finish()


# ---------------------------------------------------------------- expected frames

def extract(records, topic, field):
    """(times int64 [n], values float64 [n, d], quaternion dims) of one field of one topic."""
    picked = sorted((r for r in records if r["topic"] == topic), key=lambda r: r["log_time"])
    times = np.array([r["log_time"] for r in picked], dtype=np.int64)
    rows = []
    quaternion = []
    for r in picked:
        m = r["message"]
        if field == "position{j2,j0}":
            rows.append([m["position"][m["name"].index(n)] for n in ("j2", "j0")])
        elif field == "velocity{j1}":
            rows.append([m["velocity"][m["name"].index("j1")]])
        elif field == "data[2]":
            rows.append([m["data"][2]])
        elif field == "data[0:2]":
            rows.append(list(m["data"][0:2]))
        elif field == "pose.position":
            p = m["pose"]["position"]
            rows.append([p["x"], p["y"], p["z"]])
        elif field == "pose.orientation":
            q = m["pose"]["orientation"]
            rows.append([q["x"], q["y"], q["z"], q["w"]])
        else:
            raise ValueError(field)
    if field == "pose.orientation":
        quaternion = [(0, 4)]
    return times, np.array(rows, dtype=np.float64), quaternion


def source(records, topic, fields, method):
    times = None
    blocks = []
    quaternions = []
    width = 0
    for field in fields:
        t, v, q = extract(records, topic, field)
        times = t
        blocks.append(v)
        quaternions += [(a + width, b + width) for a, b in q]
        width += v.shape[1]
    return {"times": times, "values": np.concatenate(blocks, axis=1), "quaternions": quaternions, "method": method}


def slerp(q0, q1, f):
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1 = -q1
        dot = -dot
    if dot > 0.9995:
        r = q0 + f * (q1 - q0)
        return r / np.linalg.norm(r)
    theta = math.acos(dot)
    s = math.sin(theta)
    return (math.sin((1 - f) * theta) / s) * q0 + (math.sin(f * theta) / s) * q1


def sample(src, tick):
    """(value, staleness in ns) of one source at one tick."""
    times, values = src["times"], src["values"]
    # index of the latest sample <= tick (the later one on ties)
    prev = int(np.searchsorted(times, tick, side="right")) - 1
    if src["method"] == "asof":
        return values[prev].copy(), int(tick - times[prev])
    nxt = prev + 1
    has_next = nxt < len(times)
    if src["method"] == "nearest":
        if has_next and (times[nxt] - tick) < (tick - times[prev]):
            return values[nxt].copy(), int(times[nxt] - tick)
        return values[prev].copy(), int(tick - times[prev])
    assert src["method"] == "linear"
    if times[prev] == tick or not has_next:
        return values[prev].copy(), int(tick - times[prev])
    f = float(tick - times[prev]) / float(times[nxt] - times[prev])
    a, b = values[prev], values[nxt]
    out = a + f * (b - a)
    for lo, hi in src["quaternions"]:
        out[lo:hi] = slerp(a[lo:hi], b[lo:hi], f)
    return out, int(min(tick - times[prev], times[nxt] - tick))


def expected_episode(name, records):
    features = {
        "observation.state": [
            source(records, "/joint_states", ["position{j2,j0}"], "asof"),
            source(records, "/command", ["data[2]"], "asof"),
        ],
        "observation.velocity": [source(records, "/joint_states", ["velocity{j1}"], "nearest")],
        "observation.ee_pose": [source(records, "/ee_pose", ["pose.position", "pose.orientation"], "linear")],
        "action": [source(records, "/command", ["data[0:2]"], "asof")],
    }
    sources = [s for group in features.values() for s in group]
    t0 = max(int(s["times"][0]) for s in sources)
    t_end = min(int(s["times"][-1]) for s in sources)
    step = SECOND // FPS
    limit = MAX_STALENESS * 1e9
    ticks = []
    tick = t0
    while tick <= t_end:
        ticks.append(tick)
        tick += step
    out = {key: [] for key in features}
    kept = []
    for tick in ticks:
        row = {}
        stale = False
        for key, group in features.items():
            parts = []
            for s in group:
                value, staleness = sample(s, tick)
                stale |= staleness > limit
                parts.append(value)
            row[key] = np.concatenate(parts)
        if stale:
            continue
        kept.append(tick)
        for key in features:
            out[key].append([float(v) for v in row[key]])
    return {
        "file": name,
        "ticks_total": len(ticks),
        "dropped": len(ticks) - len(kept),
        "frames": len(kept),
        "t0": t0,
        "tick_times": kept,
        "features": out,
    }


def main(argv):
    if len(argv) != 2:
        sys.stderr.write(__doc__)
        return 2
    outdir = argv[1]
    os.makedirs(outdir, exist_ok=True)
    episodes = []
    for name, start, seed, compression, chunk_size, dropout in EPISODES:
        rng = np.random.default_rng(seed)
        records = episode_messages(start, rng, dropout)
        write_file(os.path.join(outdir, name), file_order(records, rng), compression, chunk_size)
        episodes.append(expected_episode(name, records))
    with open(os.path.join(outdir, "dpdata.toml"), "w", encoding="utf-8") as f:
        f.write(CONFIG)
    with open(os.path.join(outdir, "expected.json"), "w", encoding="utf-8") as f:
        json.dump({"fps": FPS, "episodes": episodes}, f, indent=1, allow_nan=False)
        f.write("\n")
    for e in episodes:
        print(f"{e['file']}: {e['ticks_total']} ticks, {e['dropped']} dropped, {e['frames']} frames")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
