"""Rewrites an MCAP file as one chunk with the given compression and no indexes (a recording whose
chunk is nearly the whole file), with the `mcap` reader and writer; with REPEAT, its messages REPEAT
times over, each pass later by the file's span (a chunk of many compression blocks).

usage: rechunk_mcap.py IN OUT zstd|lz4|none [REPEAT]
"""
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer


def main():
    source, target, compression = sys.argv[1:4]
    repeat = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    with open(source, "rb") as f, open(target, "wb") as out:
        messages = list(make_reader(f).iter_messages(log_time_order=False))
        span = max(m.log_time for _, _, m in messages) - min(m.log_time for _, _, m in messages) + 1
        writer = Writer(
            out, chunk_size=1 << 30, compression=kind[compression], index_types=IndexType.NONE
        )
        writer.start(profile="ros2", library="rechunk_mcap.py")
        schemas, channels = {}, {}
        for k in range(repeat):
            for schema, channel, message in messages:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata
                    )
                shift = k * span
                writer.add_message(
                    channels[channel.id],
                    message.log_time + shift,
                    message.data,
                    message.publish_time + shift,
                    message.sequence,
                )
        writer.finish()


if __name__ == "__main__":
    main()
