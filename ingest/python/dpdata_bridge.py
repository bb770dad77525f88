"""dpdata's side of the rosbags bridge: opens a ROS 1 .bag or a ROS 2 bag (folder, .db3 or .mcap) with
rosbags' storage readers, hands over the connection table once, then the raw message bytes in
batches. Messages are decoded in Rust; nothing here builds a message object."""
from pathlib import Path


def open_reader(path, standalone):
    """A rosbags reader for `path`; `standalone` opens one storage file of a rosbag2 folder by itself."""
    path = Path(path)
    if path.is_dir() or standalone or path.suffix in (".db3", ".mcap"):
        from rosbags.rosbag2 import Reader
    else:
        from rosbags.rosbag1 import Reader
    reader = Reader(path)
    reader.open()
    return reader


def _definition(connection, ros2):
    """(format, text) of a connection's definition; a rosbag2 file without definitions gets the
    rosbags type store's (Humble) text for its type."""
    definition = connection.msgdef
    text = definition.data if definition is not None else ""
    kind = definition.format.name if definition is not None else "NONE"
    if not text and ros2:
        from rosbags.typesys import Stores, get_typestore

        try:
            text, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(connection.msgtype, ros_version=2)
            kind = "MSG"
        except Exception:  # an unknown custom type: Rust reports it as not decodable
            text, kind = "", "NONE"
    return kind, text


def connections(reader):
    """One dict per connection: id, topic, msgtype, format (of the definition), text, serialization, count."""
    out = []
    for c in reader.connections:
        ros2 = hasattr(c.ext, "serialization_format")
        kind, text = _definition(c, ros2)
        serialization = c.ext.serialization_format if ros2 else "ros1"
        out.append({"id": c.id, "topic": c.topic, "msgtype": c.msgtype, "format": kind, "text": text,
                    "serialization": serialization, "count": int(c.msgcount)})
    return out


def batches(reader, size):
    """Lists of (connection id, timestamp ns, raw bytes), in the reader's time order."""
    batch = []
    for connection, timestamp, raw in reader.messages():
        batch.append((connection.id, timestamp, bytes(raw)))
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch
