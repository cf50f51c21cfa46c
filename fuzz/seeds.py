"""Rewrites MCAP files uncompressed and without CRCs, as fuzz seeds: a mutation of such a file reaches the
message decoders and the converter instead of failing a chunk's CRC or its zstd frame.

    python fuzz/seeds.py OUT_DIR IN.mcap [IN.mcap ...]

Writes OUT_DIR/<stem>-plain.mcap for each input (schemas, channels, messages and metadata copied as they are).
"""

import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def rewrite(src: Path, dst: Path) -> None:
    with src.open("rb") as f_in, dst.open("wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(
            f_out,
            chunk_size=16 * 1024,
            compression=CompressionType.NONE,
            enable_crcs=False,
        )
        header = reader.get_header()
        writer.start(profile=header.profile, library=header.library)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic,
                    channel.message_encoding,
                    schemas.get(channel.schema_id, 0),
                    dict(channel.metadata),
                )
            writer.add_message(
                channels[channel.id],
                message.log_time,
                message.data,
                message.publish_time,
                message.sequence,
            )
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        writer.finish()


def main() -> None:
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    for name in sys.argv[2:]:
        src = Path(name)
        rewrite(src, out / f"{src.stem}-plain.mcap")


if __name__ == "__main__":
    main()
