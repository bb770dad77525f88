"""Checks a LeRobot v3.0 dataset written by `dpdata ingest` against the frames that
make_mcap_logs.py computed.

usage: check_mcap_frames.py EXPECTED.json DATASET_DIR

Reads DATASET_DIR/data/*/*.parquet (sorted) with pyarrow and checks: the episodes are
0, 1, ... as many as expected; each has the expected number of frames, with frame_index
0..n-1 in order; every feature value is within 1e-5 of the expected value rounded to float32;
timestamp == float32(frame_index / fps). Exits 0 when all agree, 1 otherwise.
"""
import glob
import json
import os
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

TOLERANCE = 1e-5
MAX_REPORTED = 20


def fixed_size_rows(column, name):
    """A fixed_size_list (or, for one dim, float) column as a float64 [n, d] array."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    if column.null_count:
        raise ValueError(f"{name}: {column.null_count} null rows")
    if pa.types.is_floating(column.type):
        # One-dim features are scalar columns, as in LeRobot.
        return column.to_numpy().astype(np.float64).reshape(len(column), 1), column.type
    if not pa.types.is_fixed_size_list(column.type):
        raise ValueError(f"{name}: expected fixed_size_list or float, found {column.type}")
    if column.null_count:
        raise ValueError(f"{name}: {column.null_count} null rows")
    width = column.type.list_size
    values = column.flatten().to_numpy(zero_copy_only=False)
    return values.astype(np.float64).reshape(len(column), width), column.type.value_type


def main(argv):
    if len(argv) != 3:
        sys.stderr.write(__doc__)
        return 2
    with open(argv[1], encoding="utf-8") as f:
        expected = json.load(f)
    fps = expected["fps"]
    episodes = expected["episodes"]
    print("dropped ticks: " + ", ".join(
        f"{e['file']} {e['dropped']} of {e['ticks_total']}" for e in episodes))

    files = sorted(glob.glob(os.path.join(argv[2], "data", "*", "*.parquet")))
    if not files:
        print(f"no parquet files under {os.path.join(argv[2], 'data')}")
        return 1
    table = pa.concat_tables([pq.read_table(path) for path in files], promote_options="default")

    problems = []

    def problem(text):
        problems.append(text)

    features = list(episodes[0]["features"]) if episodes else []
    missing = [c for c in features + ["episode_index", "frame_index", "timestamp"] if c not in table.column_names]
    if missing:
        print(f"missing columns {missing}; found {table.column_names}")
        return 1
    for name, kind in (("episode_index", pa.int64()), ("frame_index", pa.int64()), ("timestamp", pa.float32())):
        if table.schema.field(name).type != kind:
            problem(f"column {name}: type {table.schema.field(name).type}, expected {kind}")

    episode_index = table.column("episode_index").to_numpy()
    frame_index = table.column("frame_index").to_numpy()
    timestamp = table.column("timestamp").to_numpy().astype(np.float32)
    columns = {}
    for name in features:
        try:
            values, value_type = fixed_size_rows(table.column(name), name)
        except ValueError as err:
            print(err)
            return 1
        if value_type != pa.float32():
            problem(f"column {name}: values are {value_type}, expected float32")
        columns[name] = values

    found = sorted(set(int(e) for e in episode_index))
    if found != list(range(len(episodes))):
        problem(f"episode_index values {found}, expected 0..{len(episodes) - 1}")

    max_error = 0.0
    compared = 0
    frames_total = 0
    for number, episode in enumerate(episodes):
        rows = np.flatnonzero(episode_index == number)
        # rows in stored order; the dataset must keep frames in order
        if len(rows) != episode["frames"]:
            problem(f"episode {number} ({episode['file']}): {len(rows)} frames, expected {episode['frames']}")
        if not np.array_equal(frame_index[rows], np.arange(len(rows))):
            problem(f"episode {number}: frame_index is not 0..{len(rows) - 1} in order")
        want_time = (frame_index[rows] / fps).astype(np.float32)
        # float32(i) / float32(fps) is accepted too: it can differ from the rounded float64
        # quotient in the last bit
        also_time = frame_index[rows].astype(np.float32) / np.float32(fps)
        bad_time = np.flatnonzero((timestamp[rows] != want_time) & (timestamp[rows] != also_time))
        for i in bad_time[:MAX_REPORTED]:
            problem(f"episode {number} frame {frame_index[rows[i]]}: timestamp {float(timestamp[rows[i]])!r}, "
                    f"expected {float(want_time[i])!r}")
        n = min(len(rows), episode["frames"])
        frames_total += len(rows)
        for name in features:
            want = np.array(episode["features"][name], dtype=np.float64).reshape(episode["frames"], -1)
            got = columns[name][rows]
            if got.shape[1] != want.shape[1]:
                problem(f"episode {number} {name}: width {got.shape[1]}, expected {want.shape[1]}")
                continue
            want32 = want[:n].astype(np.float32).astype(np.float64)
            error = np.abs(got[:n] - want32)
            error[np.isnan(error)] = np.inf
            if error.size:
                max_error = max(max_error, float(error.max()))
            compared += error.size
            for frame, dim in np.argwhere(error > TOLERANCE)[:MAX_REPORTED]:
                problem(f"episode {number} frame {frame} {name}[{dim}]: got {float(got[frame, dim])!r}, "
                        f"expected {float(want[frame, dim])!r}")

    print(f"max abs error {max_error:.3g} over {compared} values in {len(found)} episodes, {frames_total} frames")
    if problems:
        for text in problems[:MAX_REPORTED * 5]:
            print("MISMATCH " + text)
        if len(problems) > MAX_REPORTED * 5:
            print(f"... {len(problems) - MAX_REPORTED * 5} more")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
