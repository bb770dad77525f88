"""Writes small inputs with independent writers (pyarrow, zarr), following LeRobot's and
diffusion_policy's layout rules, for dpdata's tests.

The LeRobot inputs carry a video camera, `observation.images.front`, written with PyAV: H.264 RGB
at qp 0 (lossless) by default, AV1 (libsvtav1, LeRobot's encoder settings, 64x64) for
`lerobot-v30-av1`. v3.0 keeps episodes 0 and 1 in one file (episode 1 starts at 23/15 s) and
episode 2 in a second; v2.x has one file per episode.

`lerobot-v30-late-video` is `lerobot-v30` with episode 1's `from_timestamp` 0.01 s late.

usage: make_inputs.py lerobot-v20 DIR | lerobot-v21 DIR | lerobot-v30 DIR | lerobot-v30-av1 DIR
       | lerobot-v30-late-video DIR
       | zarr DIR | zarr-mismatch DIR | zarr-nan DIR
"""
from fractions import Fraction
import io
import json
import os
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

FPS = 15
LENGTHS = [23, 17, 30]
TASKS = ["pick the cube", "place the cube"]


def episode_values(ep, length):
    rng = np.random.default_rng(100 + ep)
    state = rng.normal(size=(length, 3)).astype(np.float32) * 10
    action = (state + rng.normal(size=(length, 3)).astype(np.float32)).astype(np.float32)
    reward = rng.uniform(size=length).astype(np.float32)
    images = rng.integers(0, 255, size=(length, 8, 6, 3), dtype=np.uint8)
    return state, action, reward, images


# The video camera: (height, width, codec, pix_fmt, options); set by the kind.
FRONT = {"h264": (8, 6, "libx264rgb", "rgb24", {"qp": "0"}),
         "av1": (64, 64, "libsvtav1", "yuv420p", {"crf": "30", "preset": "12"})}
front = FRONT["h264"]


def front_frames(ep, length):
    """Smooth frames with some noise (AV1 has something to keep), different per episode and frame."""
    height, width = front[:2]
    rng = np.random.default_rng(500 + ep)
    y, x = np.mgrid[0:height, 0:width]
    frames = []
    for i in range(length):
        base = np.stack([(x * 255 // max(width - 1, 1) + 9 * i) % 256, (y * 255 // max(height - 1, 1) + 40 * ep) % 256,
                         np.full_like(x, (17 * i + 60 * ep) % 256)], axis=-1)
        frames.append(np.clip(base + rng.integers(-8, 9, size=base.shape), 0, 255).astype(np.uint8))
    return frames


def write_video(path, episodes):
    """One mp4 holding `episodes` (lists of frames) one after the other, at FPS."""
    import av
    height, width, codec, pix_fmt, options = front
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with av.open(path, "w") as container:
        stream = container.add_stream(codec, rate=FPS, options=options)
        stream.width, stream.height, stream.pix_fmt = width, height, pix_fmt
        stream.codec_context.time_base = Fraction(1, FPS)
        if codec == "libsvtav1":
            stream.codec_context.gop_size = 2
        pts = 0
        for frames in episodes:
            for pixels in frames:
                frame = av.VideoFrame.from_ndarray(pixels, format="rgb24")
                frame.pts = pts
                pts += 1
                container.mux(stream.encode(frame))
        container.mux(stream.encode(None))


def front_feature():
    height, width, codec, pix_fmt, _ = front
    return {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": height, "video.width": width, "video.codec": "av1" if codec == "libsvtav1" else "h264",
                     "video.pix_fmt": pix_fmt, "video.is_depth_map": False, "video.fps": FPS, "video.channels": 3,
                     "has_audio": False}}


def png(pixels):
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def features(version):
    names = ["x", "y", "z"]
    feats = {
        "observation.state": {"dtype": "float32", "shape": [3], "names": names},
        "action": {"dtype": "float32", "shape": [3], "names": {"motors": names}},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "observation.images.wrist": {"dtype": "image", "shape": [8, 6, 3], "names": ["height", "width", "channels"]},
        "observation.images.front": front_feature(),
    }
    for name, dtype in [("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"), ("task_index", "int64")]:
        feats[name] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def hf_metadata(list_type):
    seq = lambda n: {"feature": {"dtype": "float32", "_type": "Value"}, "length": n, "_type": list_type}
    feats = {
        "observation.state": seq(3),
        "action": seq(3),
        "next.reward": {"dtype": "float32", "_type": "Value"},
        "observation.images.wrist": {"_type": "Image"},
    }
    for name, dtype in [("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"), ("index", "int64"), ("task_index", "int64")]:
        feats[name] = {"dtype": dtype, "_type": "Value"}
    return json.dumps({"info": {"features": feats}})


def frame_table(ep, start, list_type, image_path_fmt):
    length = LENGTHS[ep]
    state, action, reward, images = episode_values(ep, length)
    image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    columns = {
        "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(state.reshape(-1)), 3),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(action.reshape(-1)), 3),
        "next.reward": pa.array(reward),
        "observation.images.wrist": pa.array(
            [{"bytes": png(images[i]), "path": image_path_fmt.format(i)} for i in range(length)], type=image_type
        ),
        "timestamp": pa.array((np.arange(length) / FPS).astype(np.float32)),
        "frame_index": pa.array(np.arange(length, dtype=np.int64)),
        "episode_index": pa.array(np.full(length, ep, dtype=np.int64)),
        "index": pa.array(np.arange(start, start + length, dtype=np.int64)),
        "task_index": pa.array(np.full(length, ep % 2, dtype=np.int64)),
    }
    table = pa.table(columns)
    return table.replace_schema_metadata({"huggingface": hf_metadata(list_type)})


def info(version, data_path, extra):
    out = {
        "codebase_version": version,
        "robot_type": "test_arm",
        "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS),
        "total_tasks": len(TASKS),
        "chunks_size": 1000,
        "fps": FPS,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": data_path,
        "video_path": ("videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4" if version != "v3.0"
                       else "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"),
        "features": features(version),
    }
    out.update(extra)
    return out


def write_v2(root, version):
    os.makedirs(f"{root}/meta", exist_ok=True)
    os.makedirs(f"{root}/data/chunk-000", exist_ok=True)
    start = 0
    with open(f"{root}/meta/episodes.jsonl", "w") as episodes:
        for ep, length in enumerate(LENGTHS):
            table = frame_table(ep, start, "Sequence", "frame_{:06d}.png")
            pq.write_table(table, f"{root}/data/chunk-000/episode_{ep:06d}.parquet")
            episodes.write(json.dumps({"episode_index": ep, "tasks": [TASKS[ep % 2]], "length": length}) + "\n")
            write_video(f"{root}/videos/chunk-000/observation.images.front/episode_{ep:06d}.mp4", [front_frames(ep, length)])
            start += length
    with open(f"{root}/meta/tasks.jsonl", "w") as tasks:
        for i, task in enumerate(TASKS):
            tasks.write(json.dumps({"task_index": i, "task": task}) + "\n")
    data_path = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    with open(f"{root}/meta/info.json", "w") as f:
        json.dump(info(version, data_path, {"total_videos": len(LENGTHS), "total_chunks": 1}), f, indent=4)
    if version == "v2.0":
        # v2.0 keeps global stats in meta/stats.json (v2.1 replaced it by episodes_stats.jsonl).
        with open(f"{root}/meta/stats.json", "w") as f:
            json.dump({"observation.state": {"mean": [0.0] * 3, "std": [1.0] * 3, "min": [-1.0] * 3, "max": [1.0] * 3}}, f)


def write_v30(root, late=0.0):
    os.makedirs(f"{root}/meta/episodes/chunk-000", exist_ok=True)
    os.makedirs(f"{root}/data/chunk-000", exist_ok=True)
    start = 0
    tables = []
    rows = []
    video_files = {0: [], 1: []}
    for ep, length in enumerate(LENGTHS):
        tables.append(frame_table(ep, start, "List", "frame-{:06d}.png"))
        file_index = 0 if ep < 2 else 1
        from_timestamp = sum(len(frames) for frames in video_files[file_index]) / FPS
        video_files[file_index].append(front_frames(ep, length))
        key = "videos/observation.images.front"
        rows.append({
            "episode_index": ep, "tasks": [TASKS[ep % 2]], "length": length,
            "data/chunk_index": 0, "data/file_index": 0,
            "dataset_from_index": start, "dataset_to_index": start + length,
            f"{key}/chunk_index": 0, f"{key}/file_index": file_index,
            f"{key}/from_timestamp": from_timestamp + (late if ep == 1 else 0.0),
            f"{key}/to_timestamp": from_timestamp + length / FPS,
        })
        start += length
    for file_index, episodes in video_files.items():
        write_video(f"{root}/videos/observation.images.front/chunk-000/file-{file_index:03d}.mp4", episodes)
    writer = pq.ParquetWriter(f"{root}/data/chunk-000/file-000.parquet", tables[0].schema, compression="snappy")
    for table in tables:
        writer.write_table(table)  # one row group per episode, as lerobot's recorder
    writer.close()
    pq.write_table(pa.Table.from_pylist(rows), f"{root}/meta/episodes/chunk-000/file-000.parquet")
    # lerobot 0.4.x wrote the tasks index unnamed: the column is __index_level_0__.
    pq.write_table(pa.table({"task_index": pa.array([0, 1], pa.int64()), "__index_level_0__": TASKS}), f"{root}/meta/tasks.parquet")
    data_path = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    with open(f"{root}/meta/info.json", "w") as f:
        json.dump(info("v3.0", data_path, {"data_files_size_in_mb": 100, "video_files_size_in_mb": 500}), f, indent=4)


def write_zarr(root, flaw):
    import zarr
    from numcodecs import Blosc

    group = zarr.open_group(root, mode="w")
    data = group.create_group("data")
    meta = group.create_group("meta")
    states, actions, images = [], [], []
    for ep, length in enumerate(LENGTHS):
        state, action, _, image = episode_values(ep, length)
        states.append(state)
        actions.append(action[:, :2])
        images.append(image.astype(np.float32))
    compressor = Blosc(cname="zstd", clevel=5, shuffle=Blosc.BITSHUFFLE)
    state = np.concatenate(states)
    if flaw == "nan":
        state[5, 1] = np.nan
    data.array("state", state, chunks=(16, 3), compressor=compressor)
    action = np.concatenate(actions)
    if flaw == "mismatch":
        action = action[:-4]
    data.array("action", action, chunks=(16, 2), compressor=compressor)
    data.array("img", np.concatenate(images), chunks=(16, 8, 6, 3), compressor=compressor)
    meta.array("episode_ends", np.cumsum(LENGTHS).astype(np.int64), compressor=compressor)


if __name__ == "__main__":
    kind, root = sys.argv[1], sys.argv[2]
    writers = {
        "lerobot-v20": lambda r: write_v2(r, "v2.0"),
        "lerobot-v21": lambda r: write_v2(r, "v2.1"),
        "lerobot-v30": write_v30,
        "lerobot-v30-av1": write_v30,
        "lerobot-v30-late-video": lambda r: write_v30(r, late=0.01),
    }
    if kind.endswith("-av1"):
        front = FRONT["av1"]
    writers.get(kind, lambda r: write_zarr(r, kind.removeprefix("zarr").removeprefix("-")))(root)
