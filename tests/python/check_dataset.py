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


def source_videos(source):
    """Each video feature of the source, decoded with PyAV: per episode, a function from a frame's
    timestamp to the frame decoded within LeRobot's tolerance (1e-4 s) of `from_timestamp + ts`."""
    import av
    info = json.load(open(f"{source}/meta/info.json"))
    names = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    if not names:
        return {}
    decoded = {}

    def frames(path):
        if path not in decoded:
            with av.open(path) as container:
                decoded[path] = [(float(f.time), f.to_ndarray(format="rgb24")) for f in container.decode(video=0)]
        return decoded[path]

    out = {}
    for name in names:
        if info["codebase_version"] == "v3.0":
            rows = pa_concat([pq.read_table(f) for f in sorted(glob.glob(f"{source}/meta/episodes/*/*.parquet"))]).to_pylist()
            segments = {r["episode_index"]: (info["video_path"].format(video_key=name, chunk_index=r[f"videos/{name}/chunk_index"],
                                                                       file_index=r[f"videos/{name}/file_index"]),
                                             r[f"videos/{name}/from_timestamp"]) for r in rows}
        else:
            lines = [json.loads(line) for line in open(f"{source}/meta/episodes.jsonl")]
            segments = {r["episode_index"]: (info["video_path"].format(video_key=name, episode_chunk=0,
                                                                       episode_index=r["episode_index"]), 0.0) for r in lines}

        def at(episode, ts, segments=segments):
            path, start = segments[episode]
            wanted = start + ts
            time, pixels = min(frames(f"{source}/{path}"), key=lambda f: abs(f[0] - wanted))
            if abs(time - wanted) > 1e-4:
                fail(f"PyAV has no frame within 1e-4 s of {wanted} in {path}")
            return pixels
        out[name] = at
    return out


def pa_concat(tables):
    import pyarrow as pa
    return pa.concat_tables(tables)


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
        # Each row group holds one episode's rows (a long camera episode spans several), in order.
        md = pq.ParquetFile(f)
        groups = [pc.unique(md.read_row_group(g, columns=["episode_index"])["episode_index"]).to_pylist()
                  for g in range(md.metadata.num_row_groups)]
        if any(len(g) != 1 for g in groups):
            fail(f"{f}: a row group holds the rows of several episodes: {groups}")
        if [g[0] for g in groups] != sorted(g[0] for g in groups):
            fail(f"{f}: row groups out of episode order: {groups}")
    checked = {}
    videos = source_videos(source)
    psnr = {}
    for name, at in videos.items():
        # A video camera of the source is an image feature of ours, every frame equal to PyAV's
        # decode at the same time (or, lossy, close to it: the lowest PSNR is printed).
        from PIL import Image
        import io
        worst, max_diff = float("inf"), 0
        for row, (episode, ts, image) in enumerate(zip(table["episode_index"].to_pylist(), src["timestamp"].to_pylist(),
                                                       table[name].to_pylist())):
            ours_pixels = np.asarray(Image.open(io.BytesIO(image["bytes"])), dtype=np.int64)
            theirs = at(episode, ts).astype(np.int64)
            if ours_pixels.shape != theirs.shape:
                fail(f"{name} row {row}: shape {ours_pixels.shape}, PyAV {theirs.shape}")
            max_diff = max(max_diff, int(np.abs(ours_pixels - theirs).max()))
            mse = float(np.mean((ours_pixels - theirs) ** 2))
            worst = min(worst, float("inf") if mse == 0 else 10 * np.log10(255 ** 2 / mse))
        psnr[name] = {"frames": table.num_rows, "max_abs_diff": max_diff, "min_psnr_db": None if worst == float("inf") else worst}
        checked[name] = "video"
    for name, feature in info["features"].items():
        if name in ("index",) or name in videos:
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
    print(json.dumps({"ok": True, "rows": table.num_rows, "checked": checked, "datasets_features": kinds, "image_shapes": sizes, "videos": psnr}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
