"""Writes a JSON-encoded teleop log with the `mcap` package (one `jsonschema` channel, one schemaless
channel), two demonstrations separated by a 3 s pause, plus the dpdata.toml that maps it and the
frames dpdata must produce (expected.json, the format check_mcap_frames.py reads).

usage: make_json_log.py OUTDIR

Expected frames are computed here independently: episodes split on gaps over 1 s, a 10 fps grid per
episode from the latest first sample to the earliest last sample, `asof` sampling, and the action is
the end-effector position of the next frame (the last frame of each episode dropped).
"""
import json
import os
import sys

import numpy as np
from mcap.writer import Writer

FPS = 10
SECOND = 1_000_000_000
T0 = 1_750_000_000 * SECOND
EPISODES = [(T0, 2 * SECOND), (T0 + 5 * SECOND, 3 * SECOND // 2)]  # (start, length): a 3 s pause
EE_PERIOD = SECOND // 30
JOINT_PERIOD = SECOND // 50

EE_SCHEMA = {
    "type": "object",
    "properties": {
        "pose": {"type": "object", "properties": {"position": {"type": "object"}}},
        "gripper": {"type": "number"},
    },
}

CONFIG = """fps = 10
task = "json teleop"
[episodes]
split = "gap"
gap = 1.0
[features."observation.state"]
sources = [{ topic = "/joints", fields = ["position{a,b}"] }, { topic = "/ee", fields = ["gripper"] }]
[features."observation.ee"]
topic = "/ee"
fields = ["pose.position"]
[features.action]
from = "next_state"
state = "observation.ee"
[chunks]
relative_to = "observation.ee"
"""


def ee(t):
    s = t / SECOND
    return {"pose": {"position": {"x": np.sin(s), "y": np.cos(s), "z": 0.1 * s}}, "gripper": float(s > 0.5 + T0 / SECOND)}


def joints(t, flip):
    s = t / SECOND
    a, b = 0.3 * s % 7.0, -0.2 * s % 5.0
    return {"name": ["b", "a"] if flip else ["a", "b"], "position": [b, a] if flip else [a, b]}


def messages():
    out = []
    for start, length in EPISODES:
        for k in range(length // EE_PERIOD + 1):
            out.append(("/ee", start + k * EE_PERIOD + 3_000_000, ee(start + k * EE_PERIOD)))
        for k in range(length // JOINT_PERIOD + 1):
            t = start + k * JOINT_PERIOD
            out.append(("/joints", t, joints(t, k % 2 == 1)))
    out.sort(key=lambda m: m[1])
    return out


def asof(times, values, tick):
    i = np.searchsorted(times, tick, side="right") - 1
    return values[i]


def expected(records):
    episodes = []
    for start, length in EPISODES:
        inside = [r for r in records if start <= r[1] <= start + length + 3_000_000]
        series = {}
        for topic, t, m in inside:
            series.setdefault(topic, []).append((t, m))
        firsts = [s[0][0] for s in series.values()]
        lasts = [s[-1][0] for s in series.values()]
        t0, t_end = max(firsts), min(lasts)
        ticks = []
        k = 0
        while t0 + k * SECOND // FPS <= t_end:
            ticks.append(t0 + k * SECOND // FPS)
            k += 1
        jt = np.array([t for t, _ in series["/joints"]])
        et = np.array([t for t, _ in series["/ee"]])
        jv = [m for _, m in series["/joints"]]
        ev = [m for _, m in series["/ee"]]
        state, position = [], []
        for tick in ticks:
            j = asof(jt, jv, tick)
            e = asof(et, ev, tick)
            by_name = dict(zip(j["name"], j["position"]))
            state.append([by_name["a"], by_name["b"], e["gripper"]])
            p = e["pose"]["position"]
            position.append([p["x"], p["y"], p["z"]])
        episodes.append({
            "file": "teleop.mcap",
            "ticks_total": len(ticks),
            "dropped": 0,
            "frames": len(ticks) - 1,
            "features": {
                "observation.state": state[:-1],
                "observation.ee": position[:-1],
                "action": position[1:],
            },
        })
    return {"fps": FPS, "episodes": episodes}


def main(argv):
    if len(argv) != 2:
        sys.stderr.write(__doc__)
        return 2
    out = argv[1]
    os.makedirs(out, exist_ok=True)
    records = messages()
    with open(os.path.join(out, "teleop.mcap"), "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="make_json_log.py")
        schema = writer.register_schema("EndEffector", "jsonschema", json.dumps(EE_SCHEMA).encode())
        channels = {
            "/ee": writer.register_channel("/ee", "json", schema),
            "/joints": writer.register_channel("/joints", "json", 0),
        }
        for sequence, (topic, t, message) in enumerate(records):
            writer.add_message(channels[topic], log_time=t, publish_time=t, data=json.dumps(message).encode(), sequence=sequence)
        writer.finish()
    with open(os.path.join(out, "dpdata.toml"), "w", encoding="utf-8") as f:
        f.write(CONFIG)
    with open(os.path.join(out, "expected.json"), "w", encoding="utf-8") as f:
        json.dump(expected(records), f)
    print(f"teleop.mcap: {len(records)} JSON messages, {len(EPISODES)} demonstrations")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
