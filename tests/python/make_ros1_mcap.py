"""Turns a ROS 2 MCAP into its ROS 1 twin with rosbags, and dumps rosbags' ROS 1 decoding of it.

usage: make_ros1_mcap.py INPUT.mcap OUT.mcap OUT.jsonl

Every message is converted with rosbags' `cdr_to_ros1` and written (mcap package) on a channel with
message encoding `ros1` and a `ros1msg` schema whose text is rosbags' `generate_msgdef(type,
ros_version=1)` (ROS 1 names: `pkg/Type`, `Header` with `uint32 seq`, `time`). The JSON lines hold
`deserialize_ros1` of the converted bytes, in the format of rosbags_dump.py.

The ROS 1 side uses rosbags' Noetic type store for every type it has (the bag's own ROS 2 store gives
ROS 1 bytes with a `seq` in each Header that its own `deserialize_ros1` then misreads); the types Noetic
lacks (tf2_msgs) use the bag's store, and a message rosbags cannot read back gets an `error` line.
"""
import json
import sys
from pathlib import Path

from mcap.writer import Writer
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from rosbags_dump import plain


def main(argv):
    if len(argv) != 4:
        sys.stderr.write(__doc__)
        return 2
    source, target, dump = Path(argv[1]), Path(argv[2]), Path(argv[3])
    noetic = get_typestore(Stores.ROS1_NOETIC)
    count = 0
    with AnyReader([source]) as reader, open(target, "wb") as stream, open(dump, "w", encoding="utf-8") as out:
        writer = Writer(stream)
        writer.start(profile="ros1", library="make_ros1_mcap.py")
        channels = {}
        for connection, log_time, raw in reader.messages():
            msgtype = connection.msgtype
            store = noetic if msgtype in noetic.types else reader.typestore
            if connection.id not in channels:
                text, _ = store.generate_msgdef(msgtype, ros_version=1)
                ros1_name = msgtype.replace("/msg/", "/")
                schema = writer.register_schema(ros1_name, "ros1msg", text.encode())
                channels[connection.id] = writer.register_channel(connection.topic, "ros1", schema)
            ros1 = reader.typestore.cdr_to_ros1(raw, msgtype)
            writer.add_message(channels[connection.id], log_time=log_time, publish_time=log_time, data=ros1, sequence=count)
            record = {"topic": connection.topic, "log_time": int(log_time), "type": msgtype}
            try:
                record["message"] = plain(store.deserialize_ros1(ros1, msgtype))
            except Exception as exc:  # rosbags cannot read its own conversion back
                record["error"] = str(exc)
            out.write(json.dumps(record, allow_nan=False, ensure_ascii=False) + "\n")
            count += 1
        writer.finish()
    print(f"{count} messages as ROS 1 -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
