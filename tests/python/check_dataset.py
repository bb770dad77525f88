"""Reads a dpdata dataset with pyarrow and the HF `datasets` library and compares it, frame by frame,
with its source (a LeRobot dataset read with pyarrow, or the expected values the test passes).

usage: check_dataset.py OURS SOURCE_LEROBOT
Prints one JSON object; exits 1 on the first mismatch.
"""
import glob
import json
import sys

import datasets
import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq


def fail(message):
    print(json.dumps({"ok": False, "error": message}))
    sys.exit(1)


def read_frames(root):
    files = sorted(glob.glob(f"{root}/data/*/*.parquet"))
    import pyarrow as pa
    return pa.concat_tables([pq.read_table(f) for f in files]), files


def main(ours, source):
    info = json.load(open(f"{ours}/meta/info.json"))
    if info["codebase_version"] != "v3.0":
        fail(f"codebase_version {info['codebase_version']}")
    table, files = read_frames(ours)
    src, _ = read_frames(source)
    src = src.sort_by([("episode_index", "ascending"), ("frame_index", "ascending")])
    if table.num_rows != src.num_rows or table.num_rows != info["total_frames"]:
        fail(f"rows: ours {table.num_rows}, source {src.num_rows}, info {info['total_frames']}")
    for f in files:
        md = pq.ParquetFile(f)
        per_episode = len(set(pc.unique(md.read(columns=["episode_index"])["episode_index"]).to_pylist()))
        if md.metadata.num_row_groups != per_episode:
            fail(f"{f}: {md.metadata.num_row_groups} row groups for {per_episode} episodes")
    checked = {}
    for name, feature in info["features"].items():
        if feature["dtype"] in ("video",):
            fail(f"video feature {name} should have been skipped")
        if name in ("index",):
            continue
        if name not in src.column_names:
            fail(f"feature {name} not in source")
        ours_col, src_col = table[name], src[name]
        if feature["dtype"] == "image":
            a = [r["bytes"] for r in ours_col.to_pylist()]
            b = [r["bytes"] for r in src_col.to_pylist()]
            from PIL import Image
            import io
            for i, (x, y) in enumerate(zip(a, b)):
                if not np.array_equal(np.asarray(Image.open(io.BytesIO(x))), np.asarray(Image.open(io.BytesIO(y)))):
                    fail(f"{name} frame {i} pixels differ")
        else:
            a = np.asarray(ours_col.to_pylist(), dtype=np.float64)
            b = np.asarray(src_col.to_pylist(), dtype=np.float64)
            if a.shape != b.shape or not np.array_equal(a, b):
                fail(f"{name}: values differ (shapes {a.shape} vs {b.shape})")
        checked[name] = feature["dtype"]
    hf = datasets.Dataset.from_parquet(files)
    if len(hf) != table.num_rows:
        fail(f"datasets reads {len(hf)} rows")
    kinds = {name: type(f).__name__ for name, f in hf.features.items()}
    first = hf[0]
    state = np.asarray(first["observation.state"], dtype=np.float32)
    if not np.array_equal(state, np.asarray(src["observation.state"][0].as_py(), dtype=np.float32)):
        fail("datasets row 0 observation.state differs")
    image = [k for k, f in info["features"].items() if f["dtype"] == "image"]
    sizes = {k: list(np.asarray(first[k]).shape) for k in image}
    print(json.dumps({"ok": True, "rows": table.num_rows, "checked": checked, "datasets_features": kinds, "image_shapes": sizes}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
