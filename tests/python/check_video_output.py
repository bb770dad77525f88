"""Checks a dpdata dataset whose cameras are stored as video, with PyAV, pyarrow and HF `datasets`:
every frame of every episode decodes within 1e-4 s of `from_timestamp + timestamp` (so the frames on
both sides of every episode boundary inside a file too), the `info.json` video fields equal what PyAV
reads of the stream, and the decoded frames are compared with the PNG frames of the same input
ingested without video (the lowest PSNR is printed).

usage: check_video_output.py OURS_VIDEO OURS_PNG
Prints one JSON object; exits 1 on the first mismatch.
"""
import glob
import io
import json
import sys

import av
import datasets
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

TOLERANCE_S = 1e-4


def fail(message):
    print(json.dumps({"ok": False, "error": message}))
    sys.exit(1)


def table(root, pattern):
    return pa.concat_tables([pq.read_table(f) for f in sorted(glob.glob(f"{root}/{pattern}"))])


def main(ours, png):
    info = json.load(open(f"{ours}/meta/info.json"))
    cameras = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    if not cameras:
        fail("no video feature in info.json")
    episodes = table(ours, "meta/episodes/*/*.parquet").to_pylist()
    frames = table(ours, "data/*/*.parquet")
    png_frames = table(png, "data/*/*.parquet")
    out = {"ok": True, "cameras": {}}
    for name in cameras:
        if name in frames.column_names:
            fail(f"{name} is video and also a data column")
        decoded, streams = {}, {}
        checked, boundaries, worst = 0, 0, float("inf")
        ts = frames["timestamp"].to_pylist()
        episode_of = frames["episode_index"].to_pylist()
        images = png_frames[name].to_pylist()
        for e in episodes:
            path = info["video_path"].format(video_key=name, chunk_index=e[f"videos/{name}/chunk_index"],
                                             file_index=e[f"videos/{name}/file_index"])
            if path not in decoded:
                with av.open(f"{ours}/{path}") as container:
                    stream = container.streams.video[0]
                    streams[path] = {"video.codec": stream.codec_context.codec.canonical_name, "video.pix_fmt": stream.codec_context.pix_fmt,
                                     "video.width": stream.codec_context.width, "video.height": stream.codec_context.height,
                                     "video.fps": float(stream.average_rate)}
                    decoded[path] = [(float(f.time), f.to_ndarray(format="rgb24")) for f in container.decode(video=0)]
            start = e[f"videos/{name}/from_timestamp"]
            rows = [i for i, ep in enumerate(episode_of) if ep == e["episode_index"]]
            if abs(e[f"videos/{name}/to_timestamp"] - (start + len(rows) / info["fps"])) > 1e-9:
                fail(f"episode {e['episode_index']}: to_timestamp {e[f'videos/{name}/to_timestamp']}")
            if start > 0:
                boundaries += 1
            for row in rows:
                wanted = start + ts[row]
                time, pixels = min(decoded[path], key=lambda f: abs(f[0] - wanted))
                if abs(time - wanted) > TOLERANCE_S:
                    fail(f"{name} episode {e['episode_index']} row {row}: nearest frame at {time}, wanted {wanted}")
                source = np.asarray(Image.open(io.BytesIO(images[row]["bytes"])).convert("RGB"), dtype=np.float64)
                mse = float(np.mean((pixels.astype(np.float64) - source) ** 2))
                worst = min(worst, float("inf") if mse == 0 else 10 * np.log10(255 ** 2 / mse))
                checked += 1
        declared = info["features"][name]["info"]
        for path, stream in streams.items():
            for key, value in stream.items():
                if declared.get(key) != value:
                    fail(f"{name}: info.json {key} = {declared.get(key)}, PyAV reads {value} in {path}")
        out["cameras"][name] = {"frames": checked, "files": len(decoded), "boundaries": boundaries,
                                "min_psnr_db": None if worst == float("inf") else round(worst, 2),
                                "codec": declared["video.codec"]}
    hf = datasets.Dataset.from_parquet(sorted(glob.glob(f"{ours}/data/*/*.parquet")))
    if len(hf) != frames.num_rows:
        fail(f"datasets reads {len(hf)} rows of {frames.num_rows}")
    out["rows"] = frames.num_rows
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
