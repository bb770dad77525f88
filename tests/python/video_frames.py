"""Decodes a video with PyAV and prints, as JSON, the sha256 of the RGB bytes of the frame nearest
each time given (seconds), with that frame's time.

usage: video_frames.py FILE TIME...
"""
import hashlib
import json
import sys

import av


def main(path, times):
    with av.open(path) as container:
        frames = [(float(f.time), f.to_ndarray(format="rgb24")) for f in container.decode(video=0)]
    out = []
    for wanted in times:
        time, pixels = min(frames, key=lambda f: abs(f[0] - wanted))
        out.append({"time": time, "sha256": hashlib.sha256(pixels.tobytes()).hexdigest(), "shape": list(pixels.shape)})
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1], [float(t) for t in sys.argv[2:]])
