"""Benchmark: LeRobot video through dpdata (AV1 decoded in the process by libdav1d; FFmpeg's binaries
over pipes for the rest and for encoding) against PyAV on the same files and frames, and the Push-T
dataset with its camera as PNG against video.

1. Push-T (the zarr fixture) ingested with presets/pusht.toml, cameras as PNG and as video
   (`[output] images = "video"`, LeRobot's libsvtav1 / yuv420p / g 2 / crf 30): sizes and times.
2. Encode: the first file's frames into one mp4 with the same settings, by dpdata (the `video`
   bench of dpdata-media) and by PyAV.
3. Decode: every frame to RGB of the video dataset's first file (96x96) and of a 640x480 AV1
   camera (the G1 fixture's, or one written here by PyAV), each frame dropped after its first byte
   is read, by dpdata in the process, by dpdata through ffmpeg, and by PyAV
   (`to_ndarray(format="rgb24")`): frames/s and the ratios, medians of --repeat alternating runs;
   all three must agree on the frame count and the sum of first bytes.
4. Mirror, erase and a Rerun recording of the video dataset (they read the camera from the video).

usage: video.py --dpdata PATH --bench PATH [--zarr PATH] [--repeat N]
"""
import argparse
import json
import os
import shutil
import statistics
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
    """Every frame to RGB, each dropped after its first byte is read, as the dpdata side does:
    the frame count, the sum of first bytes, the seconds."""
    started = time.perf_counter()
    frames = first_bytes = 0
    with av.open(path) as container:
        for frame in container.decode(video=0):
            frames += 1
            first_bytes += int(frame.to_ndarray(format="rgb24")[0, 0, 0])
    return frames, first_bytes, time.perf_counter() - started


def pyav_frames(path):
    with av.open(path) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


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


def run_bench(bench, path, width, height, fps, env=None):
    """The `video` bench on one file: its JSON report."""
    out = subprocess.run([bench, path, str(width), str(height), str(fps)], check=True, capture_output=True,
                         text=True, env={**os.environ, **(env or {})})
    return json.loads(out.stdout)


def write_camera_av1(path, width, height, frames):
    """A 640x480 AV1 camera file (libsvtav1, crf 30, 30 fps, PyAV's default GOP) of a moving
    textured scene, for machines without the G1 fixture."""
    y, x = np.mgrid[0:height, 0:width]
    with av.open(path, "w") as container:
        stream = container.add_stream("libsvtav1", rate=30, options={"crf": "30", "preset": "12"})
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for i in range(frames):
            pixels = np.stack([(x + 3 * i) % 256, (y * 2 + i) % 256, ((x ^ y) + 5 * i) % 256], -1).astype(np.uint8)
            frame = av.VideoFrame.from_ndarray(pixels, format="rgb24")
            frame.pts = i
            container.mux(stream.encode(frame))
        container.mux(stream.encode(None))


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
    parser.add_argument("--repeat", type=int, default=5, help="decode runs of each side, alternating")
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
        ours = run_bench(args.bench, first, 96, 96, 10)
        frames = pyav_frames(first)
        pyav_encode_s = pyav_encode(frames, 10, f"{work}/pyav.mp4")
        n = ours["frames"]
        assert n == len(frames), (n, len(frames))
        print(f"encode: {n} frames of 96x96, dpdata {n / ours['encode_s']:.0f} frames/s, PyAV "
              f"{n / pyav_encode_s:.0f} frames/s, ratio {pyav_encode_s / ours['encode_s']:.2f}")

        files = [("Push-T 96x96", first, 96, 96, 10)]
        g1 = os.path.join(os.path.dirname(args.zarr), "..", "lerobot", "g1-v2.1", "videos", "chunk-000",
                          "observation.images.cam_high", "episode_000001.mp4")
        if not os.path.isfile(g1):
            g1 = f"{work}/camera-640x480.mp4"
            write_camera_av1(g1, 640, 480, 393)
        files.append(("640x480", g1, 640, 480, 30))
        print(f"decode to RGB, each frame dropped after use; medians of {args.repeat} alternating runs")
        print(f"{'file':<14}{'frames':>8}{'in process':>12}{'ffmpeg pipe':>13}{'PyAV':>8}"
              f"{'ratio':>8}{'pipe ratio':>12}  (frames/s; ratio = PyAV time / dpdata time)")
        for name, path, width, height, fps in files:
            times = {"dav1d": [], "pipe": [], "pyav": []}
            for _ in range(args.repeat):
                ours = run_bench(args.bench, path, width, height, fps)
                pipe = run_bench(args.bench, path, width, height, fps, {"DPDATA_VIDEO_DECODER": "ffmpeg"})
                n, first_bytes, pyav_s = pyav_decode(path)
                assert ours["decoder"] == "libdav1d" and pipe["decoder"] == "ffmpeg", (ours, pipe)
                assert ours["frames"] == pipe["frames"] == n, (ours, pipe, n)
                assert ours["first_bytes"] == pipe["first_bytes"] == first_bytes, (ours, pipe, first_bytes)
                times["dav1d"].append(ours["decode_s"])
                times["pipe"].append(pipe["decode_s"])
                times["pyav"].append(pyav_s)
            m = {k: statistics.median(v) for k, v in times.items()}
            print(f"{name:<14}{n:>8}{n / m['dav1d']:>12.0f}{n / m['pipe']:>13.0f}{n / m['pyav']:>8.0f}"
                  f"{m['pyav'] / m['dav1d']:>8.2f}{m['pyav'] / m['pipe']:>12.2f}")
        print("(dpdata's figures include opening the file, and for the pipe starting ffmpeg)")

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
