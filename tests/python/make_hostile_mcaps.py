"""Writes MCAP logs whose schemas or payloads are hostile, with the independent `mcap` writer, on the
sample task's topics (so `dpdata ingest --config presets/sample.toml` reads them):

  diamond.mcap       a type holding two fields of the next, 40 levels deep (2^40 leaves)
  deep_chain.mcap    20,000 message types, each holding the next
  huge_array.mcap    float64[4611686018427387904] (a fixed array no message can hold)
  lying_counts.mcap  a sequence count and a string length of 2^31 - 1 in 16-byte payloads
  huge_stamp.mcap    log times 0 and 2^63 - 1 on the mapped topics (a grid of 9e18 ns)

usage: make_hostile_mcaps.py OUTDIR
"""
import struct
import sys
from pathlib import Path

from mcap.writer import Writer

TOPICS = ["/robot/joint_states", "/robot/command", "/camera/image/compressed"]


def write(path, definition, payloads, times=None):
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="make_hostile_mcaps.py")
        schema = writer.register_schema(
            name="fuzz_msgs/msg/Root", encoding="ros2msg", data=definition.encode()
        )
        channels = [
            writer.register_channel(topic=t, message_encoding="cdr", schema_id=schema)
            for t in TOPICS
        ]
        times = times or [1_700_000_000_000_000_000 + k * 100_000_000 for k in range(len(payloads))]
        for time, payload in zip(times, payloads):
            for channel in channels:
                writer.add_message(
                    channel_id=channel, log_time=time, publish_time=time, data=payload
                )
        writer.finish()


def main():
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    cdr = b"\x00\x01\x00\x00"
    diamond = "fuzz_msgs/T0 a\nfuzz_msgs/T0 b\n"
    for level in range(40):
        diamond += f"===\nMSG: fuzz_msgs/T{level}\nfuzz_msgs/T{level + 1} a\nfuzz_msgs/T{level + 1} b\n"
    diamond += "===\nMSG: fuzz_msgs/T40\nfloat64 x\n"
    write(out / "diamond.mcap", diamond, [cdr + bytes(64)] * 5)

    chain = "fuzz_msgs/C0 next\n"
    for level in range(20_000):
        chain += f"===\nMSG: fuzz_msgs/C{level}\nfuzz_msgs/C{level + 1} next\n"
    chain += "===\nMSG: fuzz_msgs/C20000\nfloat64 x\n"
    write(out / "deep_chain.mcap", chain, [cdr + bytes(8)] * 5)

    write(out / "huge_array.mcap", "float64[4611686018427387904] position\n", [cdr + bytes(64)] * 5)

    lying = cdr + struct.pack("<I", 2**31 - 1) + bytes(12)
    write(out / "lying_counts.mcap", "float64[] position\nstring frame_id\n", [lying] * 5)

    # A valid layout (position{x,y} as a struct, data as a sequence) whose times span 2^63 ns.
    layout = "fuzz_msgs/P position\nfloat64[] data\n===\nMSG: fuzz_msgs/P\nfloat64 x\nfloat64 y\n"
    payload = cdr + struct.pack("<ddI", 0.5, 0.25, 2) + bytes(4) + struct.pack("<dd", 0.5, 0.25)
    write(out / "huge_stamp.mcap", layout, [payload] * 2, times=[0, 2**63 - 1])


if __name__ == "__main__":
    main()
