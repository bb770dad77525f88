"""Camera topics written with mcap-ros2-support, and a checker for the frames dpdata makes of them.

usage: make_image_log.py write OUTDIR [FORMAT]
       make_image_log.py check OUTDIR DATASET [FORMAT]

`write` puts `cameras.mcap` and `dpdata.toml` in OUTDIR: 10 frames at 10 Hz on
- /cam/bgr  sensor_msgs/msg/Image, bgr8, 20x12 pixels, rows padded to a step of 64 bytes;
- /cam/rgba sensor_msgs/msg/Image, rgba8;
- /cam/mono sensor_msgs/msg/Image, mono8, written at 40x24 and resized by dpdata to 20x12;
- /cam/jpeg sensor_msgs/msg/CompressedImage, JPEG (PIL, quality 95);
- /cam/png  sensor_msgs/msg/CompressedImage, PNG;
- /state    std_msgs/msg/Float64MultiArray, the frame number.
`check` reads the dataset's PNG frames back and compares them with the pixels written: exact for the
raw and PNG topics, close to PIL's decode of the same bytes for JPEG, and against PIL's own resize for mono.

With FORMAT (`jpeg` or `source`), `write` sets every camera's `image_format` to it, and `check` also
checks what is stored: `jpeg`, a JPEG per frame whose pixels are within JPEG's error of those written
(the mean error of each topic is printed), and for the frames whose pixels dpdata has exactly (the
raw bgr and the PNG topic, at their size) the very bytes Pillow writes for them at quality 95;
`source`, the JPEG and PNG messages' bytes unchanged and
the raw topics as lossless PNG.
"""
import glob
import io
import os
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap_ros2.writer import Writer
from PIL import Image

W, H, FRAMES = 20, 12, 10
SEP = "=" * 80
HEADER = f"{SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n{SEP}\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
IMAGE = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n" + HEADER
COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + HEADER
ARRAY = f"std_msgs/MultiArrayLayout layout\nfloat64[] data\n{SEP}\nMSG: std_msgs/MultiArrayLayout\nstd_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n{SEP}\nMSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"
T0 = 1_760_000_000 * 1_000_000_000

CONFIG = """fps = 10
[features.action]
from = "next_state"
[features."observation.state"]
topic = "/state"
fields = ["data"]
[features."observation.images.bgr"]
topic = "/cam/bgr"
image = [12, 20]
[features."observation.images.rgba"]
topic = "/cam/rgba"
image = [12, 20]
[features."observation.images.mono"]
topic = "/cam/mono"
image = [12, 20]
[features."observation.images.jpeg"]
topic = "/cam/jpeg"
image = [12, 20]
[features."observation.images.png"]
topic = "/cam/png"
image = [12, 20]
"""


def rgb(frame, w=W, h=H):
    """A frame's RGB pixels: a gradient that moves with the frame number."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([(x * 12 + frame * 7) % 256, (y * 20 + frame * 3) % 256, (x * y + frame * 11) % 256], axis=-1).astype(np.uint8)


def mono(frame):
    y, x = np.mgrid[0 : 2 * H, 0 : 2 * W]
    return ((x * 5 + y * 9 + frame * 13) % 256).astype(np.uint8)


def encoded(frame, fmt):
    out = io.BytesIO()
    Image.fromarray(rgb(frame)).save(out, format=fmt, **({"quality": 95} if fmt == "JPEG" else {}))
    return out.getvalue()


def header(t):
    return {"stamp": {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}, "frame_id": "cam"}


def write(outdir, image_format=None):
    os.makedirs(outdir, exist_ok=True)
    with open(os.path.join(outdir, "cameras.mcap"), "wb") as stream:
        writer = Writer(stream)
        image = writer.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        compressed = writer.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED)
        array = writer.register_msgdef("std_msgs/msg/Float64MultiArray", ARRAY)
        for frame in range(FRAMES):
            t = T0 + frame * 100_000_000
            bgr = np.zeros((H, 64), np.uint8)
            bgr[:, : W * 3] = rgb(frame)[:, :, ::-1].reshape(H, W * 3)
            rgba = np.concatenate([rgb(frame), np.full((H, W, 1), 200, np.uint8)], axis=-1)
            raw = [
                ("/cam/bgr", W, H, "bgr8", 64, bgr.tobytes()),
                ("/cam/rgba", W, H, "rgba8", W * 4, rgba.tobytes()),
                ("/cam/mono", 2 * W, 2 * H, "mono8", 2 * W, mono(frame).tobytes()),
            ]
            for topic, w, h, encoding, step, data in raw:
                message = {"header": header(t), "height": h, "width": w, "encoding": encoding, "is_bigendian": 0, "step": step, "data": data}
                writer.write_message(topic, image, message, log_time=t, publish_time=t)
            for topic, fmt in (("/cam/jpeg", "JPEG"), ("/cam/png", "PNG")):
                message = {"header": header(t), "format": fmt.lower(), "data": encoded(frame, fmt)}
                writer.write_message(topic, compressed, message, log_time=t, publish_time=t)
            state = {"layout": {"dim": [], "data_offset": 0}, "data": [float(frame)]}
            writer.write_message("/state", array, state, log_time=t, publish_time=t)
        writer.finish()
    config = CONFIG if image_format is None else CONFIG.replace("image = [12, 20]\n", f'image = [12, 20]\nimage_format = "{image_format}"\n')
    with open(os.path.join(outdir, "dpdata.toml"), "w", encoding="utf-8") as f:
        f.write(config)
    print(f"cameras.mcap: {FRAMES} frames on 5 camera topics")


def pillow_error(pixels):
    """The mean pixel error of Pillow's JPEG (quality 95) of `pixels`, decoded again."""
    out = io.BytesIO()
    Image.fromarray(pixels).save(out, format="JPEG", quality=95)
    back = np.asarray(Image.open(io.BytesIO(out.getvalue())).convert("RGB")).astype(int)
    return float(np.abs(back - pixels.astype(int)).mean())


def stored(column, frames, fmt):
    """What `fmt` stores, checked cell by cell: each problem as a line."""
    problems = []
    for name, cells in column.items():
        for i, cell in enumerate(cells):
            data, frame = cell["bytes"], int(frames[i])
            jpeg, png = data[:3] == b"\xff\xd8\xff", data[:8] == b"\x89PNG\r\n\x1a\n"
            if fmt == "jpeg" and not jpeg:
                problems.append(f"{name} frame {frame}: not a JPEG")
            elif fmt == "jpeg" and name in ("bgr", "png") and data != encoded(frame, "JPEG"):
                problems.append(f"{name} frame {frame}: not the bytes Pillow writes for its pixels at quality 95")
            elif fmt == "source" and name in ("jpeg", "png") and data != encoded(frame, name.upper()):
                problems.append(f"{name} frame {frame}: the message's bytes were not kept")
            elif fmt == "source" and name not in ("jpeg", "png") and not png:
                problems.append(f"{name} frame {frame}: a raw frame not stored as PNG")
    return problems


def check(dataset, fmt=None):
    files = sorted(glob.glob(os.path.join(dataset, "data", "*", "*.parquet")))
    table = pa.concat_tables([pq.read_table(f) for f in files])
    frames = table.column("observation.state").to_numpy()
    # The action is the next frame's state, so the last frame has none and is dropped.
    if len(frames) != FRAMES - 1:
        print(f"{len(frames)} frames, expected {FRAMES - 1}")
        return 1
    worst = {}
    names = ("bgr", "rgba", "mono", "jpeg", "png")
    columns = {name: table.column(f"observation.images.{name}").to_pylist() for name in names}
    problems = stored(columns, frames, fmt) if fmt else []
    for name in names:
        column = columns[name]
        errors = []
        for i, cell in enumerate(column):
            frame = int(frames[i])
            got = np.asarray(Image.open(io.BytesIO(cell["bytes"])).convert("RGB")).astype(int)
            if name == "mono":
                small = Image.fromarray(mono(frame)).resize((W, H), Image.BILINEAR)
                want = np.repeat(np.asarray(small)[:, :, None], 3, axis=-1).astype(int)
                tolerance = 8
            elif name == "jpeg":
                # Against PIL's decode of the same bytes: decoders upsample chroma differently, which
                # moves single pixels at sharp colour edges, so the mean error is what must be small.
                want = np.asarray(Image.open(io.BytesIO(encoded(frame, "JPEG"))).convert("RGB")).astype(int)
                tolerance = 32
                mean = float(np.abs(got - want).mean())
                worst["jpeg mean"] = max(worst.get("jpeg mean", 0), round(mean, 2))
                if mean > 2.0 and fmt != "jpeg":
                    problems.append(f"jpeg frame {frame}: mean pixel error {mean:.2f} > 2")
            else:
                want, tolerance = rgb(frame).astype(int), 0
            if fmt == "jpeg":
                # Stored as JPEG: within its error, judged on the mean (single pixels at the
                # gradient's sharp wraps move further), against the error of Pillow's own JPEG of
                # the same pixels (4:2:0 chroma loses the gradient's colour wraps).
                tolerance = 255
                mean = float(np.abs(got - want).mean()) if got.shape == want.shape else 999.0
                errors.append(mean)
                limit = max(3.0, pillow_error(want.astype(np.uint8)) + 0.5)
                if mean > limit:
                    problems.append(f"{name} frame {frame}: mean pixel error {mean:.2f} > {limit:.2f} as JPEG")
            error = int(np.abs(got - want).max()) if got.shape == want.shape else 999
            worst[name] = max(worst.get(name, 0), error)
            if error > tolerance:
                problems.append(f"{name} frame {frame}: shape {got.shape}, max pixel error {error} > {tolerance}")
        if errors:
            worst[f"{name} mean"] = round(max(errors), 2)
    print("max pixel error per topic: " + ", ".join(f"{k} {v}" for k, v in worst.items()))
    for p in problems[:10]:
        print(p)
    return 1 if problems else 0


def main(argv):
    if len(argv) in (3, 4) and argv[1] == "write":
        write(argv[2], *argv[3:])
        return 0
    if len(argv) in (4, 5) and argv[1] == "check":
        return check(argv[3], *argv[4:])
    sys.stderr.write(__doc__)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv))
