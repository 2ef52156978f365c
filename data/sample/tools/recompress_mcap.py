"""Re-chunk an MCAP with zstd chunk compression (same schemas, channels, messages and times).

Used once to make ``data/sample/ros/robot_localization_test1_husky_odom_fix.zstd.mcap`` from the
uncompressed derived MCAP in ``../shared/data/ros/derived/`` (see ``data/sample/SOURCES.md``)::

    .venv/bin/python data/sample/tools/recompress_mcap.py SRC.mcap DST.mcap
"""

from __future__ import annotations

import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def recompress(src: str, dst: str) -> int:
    n = 0
    with open(src, "rb") as fi, open(dst, "wb") as fo:
        reader = make_reader(fi)
        header = reader.get_header()
        w = Writer(fo, compression=CompressionType.ZSTD)
        w.start(profile=header.profile, library=header.library + " + equicycle recompress (zstd)")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                             schema_ids.get(channel.schema_id, 0),
                                                             dict(channel.metadata))
            w.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
            n += 1
        w.finish()
    return n


if __name__ == "__main__":
    print(recompress(sys.argv[1], sys.argv[2]), "messages")
