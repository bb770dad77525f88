"""Benchmark: LeRobot video through dpdata (FFmpeg's binaries over pipes) against PyAV on the same
file and frames, and the Push-T dataset with its camera as PNG against video.

1. Push-T (the zarr fixture) ingested with presets/pusht.toml, cameras as PNG and as video
   (`[output] images = "video"`, LeRobot's libsvtav1 / yuv420p / g 2 / crf 30): sizes and times.
2. Decode: every frame of the video dataset's first file, by dpdata (the `video` bench of
   dpdata-schemas) and by PyAV (`to_ndarray(format="rgb24")`): frames/s and the ratio.
3. Encode: the same frames into one mp4 with the same settings, by dpdata and by PyAV.
4. Mirror, erase and a Rerun recording of the video dataset (they read the camera from the video).

usage: video.py --dpdata PATH --bench PATH [--zarr PATH]
"""
import argparse
import json
import os
import shutil
import subprocess
import tempfile
import time
from fractions import Fraction

import av
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def size_mb(folder):
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, files in os.walk(folder) for f in files) / 1e6


def timed(args):
    started = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def pyav_decode(path):
    started = time.perf_counter()
    with av.open(path) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    return frames, time.perf_counter() - started


def pyav_encode(frames, fps, path):
    height, width = frames[0].shape[:2]
    started = time.perf_counter()
    with av.open(path, "w") as container:
        stream = container.add_stream("libsvtav1", rate=fps, options={"crf": "30", "preset": "12"})
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.codec_context.gop_size = 2
        stream.codec_context.time_base = Fraction(1, fps)
        for i, pixels in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(pixels, format="rgb24")
            frame.pts = i
            container.mux(stream.encode(frame))
        container.mux(stream.encode(None))
    return time.perf_counter() - started


def pusht_video_config(work):
    """presets/pusht.toml with the camera stored as LeRobot video, written in `work`; its path."""
    config = f"{work}/pusht-video.toml"
    with open(f"{ROOT}/presets/pusht.toml") as f:
        text = f.read()
    with open(config, "w") as f:
        f.write(text + '\n[output]\nimages = "video"\n')
    return config


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--dpdata", required=True)
    parser.add_argument("--bench", required=True, help="the dpdata-media `video` bench binary")
    parser.add_argument("--zarr", default=os.path.join(ROOT, "..", "shared", "fixtures", "pusht", "pusht_cchi_v7_replay.zarr"))
    args = parser.parse_args()
    if not os.path.isdir(args.zarr):
        print(f"video: skipped, no Push-T zarr at {args.zarr}")
        return
    work = tempfile.mkdtemp(prefix="dpdata-video-")
    try:
        config = pusht_video_config(work)
        png, video = f"{work}/png", f"{work}/video"
        png_s = timed([args.dpdata, "ingest", args.zarr, "--config", f"{ROOT}/presets/pusht.toml", "--out", png])
        video_s = timed([args.dpdata, "ingest", args.zarr, "--config", config, "--out", video])
        png_mb, video_mb = size_mb(png), size_mb(video)
        videos = sorted(os.path.join(d, f) for d, _, files in os.walk(f"{video}/videos") for f in files)
        print(f"Push-T with its camera (206 episodes, 25,650 frames of 96x96), {os.cpu_count()} cores")
        print(f"{'storage':<10}{'size MB':>10}{'ingest s':>10}")
        print(f"{'png':<10}{png_mb:>10.1f}{png_s:>10.1f}")
        print(f"{'video':<10}{video_mb:>10.1f}{video_s:>10.1f}   ({len(videos)} mp4 files, {png_mb / video_mb:.1f}x smaller)")

        first = videos[0]
        ours = json.loads(subprocess.run([args.bench, first, "96", "96", "10"], check=True, capture_output=True, text=True).stdout)
        frames, pyav_decode_s = pyav_decode(first)
        pyav_encode_s = pyav_encode(frames, 10, f"{work}/pyav.mp4")
        n = ours["frames"]
        assert n == len(frames), (n, len(frames))
        print(f"{'':<10}{'frames':>8}{'dpdata fps':>12}{'PyAV fps':>10}{'ratio':>8}")
        for name, ours_s, theirs_s in [("decode", ours["decode_s"], pyav_decode_s), ("encode", ours["encode_s"], pyav_encode_s)]:
            print(f"{name:<10}{n:>8}{n / ours_s:>12.0f}{n / theirs_s:>10.0f}{theirs_s / ours_s:>8.2f}")
        print("(ratio > 1: dpdata faster; dpdata's figures include starting ffmpeg and the pipe)")

        for name, command in [
            ("mirror", [args.dpdata, "augment", video, "--out", f"{work}/mirrored", "--config", f"{ROOT}/presets/pusht-mirror.toml"]),
            ("erase", [args.dpdata, "augment", video, "--out", f"{work}/erased", "--config", f"{ROOT}/presets/occluder-erase.toml"]),
            ("viz demos", [args.dpdata, "viz", "demos", video, "--episodes", "0-3", "--save", f"{work}/demos.rrd"]),
        ]:
            print(f"{name:<10} on the video dataset: {timed(command):.1f} s")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
