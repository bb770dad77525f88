"""Golden decoder reference: dumps every message of a ROS 2 MCAP file as decoded by rosbags.

usage: rosbags_dump.py INPUT.mcap OUT.jsonl

One JSON line per message, in the order rosbags' AnyReader yields them:
  {"topic": str, "log_time": int_ns, "type": "pkg/msg/Type", "message": value}
or, when deserialization fails:
  {"topic": str, "log_time": int_ns, "type": "pkg/msg/Type", "error": str}

Values: message dataclass -> object with fields in declaration order; numpy arrays -> lists;
numpy scalars -> Python numbers; non-finite floats -> "NaN", "Infinity", "-Infinity".
Message constants are not fields and are left out.

How rosbags 0.11.9 decodes the 8-bit ROS 2 types (this is what the golden files hold):
  byte  -> signed (int8): scalar Python int in [-128, 127], byte[] a numpy int8 array
  char  -> unsigned (uint8): scalar in [0, 255], char[] a numpy uint8 array
  int8 / uint8 -> signed / unsigned as named
  std_msgs/msg/Empty -> {"structure_needs_at_least_one_member": 0} (rosbags adds the member
  for the one padding byte that CDR carries for an empty struct)
"""
import dataclasses
import json
import math
import sys
import typing
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader


def is_constant(field):
    """rosbags declares message constants (and __msgtype__) as ClassVar annotations, but as
    strings ("ClassVar[int]"), which dataclasses does not recognise: they show up in
    dataclasses.fields() and must be skipped."""
    annotation = field.type
    if isinstance(annotation, str):
        return annotation.startswith(("ClassVar[", "typing.ClassVar["))
    return typing.get_origin(annotation) is typing.ClassVar


def plain(value):
    """Converts a deserialized rosbags value into JSON-ready Python values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {
            field.name: plain(getattr(value, field.name))
            for field in dataclasses.fields(value)
            if field.name != "__msgtype__" and not is_constant(field)
        }
    if isinstance(value, np.ndarray):
        return [plain(item) for item in value.tolist()]
    if isinstance(value, np.generic):
        return plain(value.item())
    if isinstance(value, (list, tuple)):
        return [plain(item) for item in value]
    if isinstance(value, bool):
        return value
    if isinstance(value, float):
        if math.isnan(value):
            return "NaN"
        if math.isinf(value):
            return "Infinity" if value > 0 else "-Infinity"
        return value
    if isinstance(value, (int, str)) or value is None:
        return value
    if isinstance(value, (bytes, bytearray, memoryview)):
        return list(bytes(value))
    raise TypeError(f"cannot convert {type(value).__name__} to JSON")


def main(argv):
    if len(argv) != 3:
        sys.stderr.write(__doc__)
        return 2
    source, target = Path(argv[1]), Path(argv[2])
    count = errors = 0
    with AnyReader([source]) as reader, open(target, "w", encoding="utf-8") as out:
        for connection, log_time, rawdata in reader.messages():
            record = {"topic": connection.topic, "log_time": int(log_time), "type": connection.msgtype}
            try:
                record["message"] = plain(reader.deserialize(rawdata, connection.msgtype))
            except Exception as exc:  # the error itself is the reference value
                record["error"] = str(exc)
                errors += 1
            out.write(json.dumps(record, allow_nan=False, ensure_ascii=False) + "\n")
            count += 1
    print(f"{count} messages, {errors} errors -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
