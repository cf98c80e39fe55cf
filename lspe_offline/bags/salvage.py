"""The messages of the chunk an MCAP file was cut in.

A recorder that loses power stops mid-chunk, and ``mcap``'s readers (rightly)
refuse a chunk record whose bytes run past the end of the file. Everything
before that chunk is read normally (:mod:`lspe_offline.bags.reader`); this
module recovers what the cut chunk itself still holds, which for rosbag2's
default 768 KiB chunks is up to a second of camera data:

1. the chunk record's header (times, sizes, compression) is read from the
   bytes that are there;
2. its compressed records are decompressed as a stream, which yields every
   complete compression block (zstd, lz4 frames) or, uncompressed, the bytes
   as they are;
3. the complete Schema, Channel and Message records in that output are parsed
   by ``mcap``'s own record classes; the record that the cut splits is dropped.

The chunk's CRC cannot be checked (it covers bytes that are gone), so only
whole records of a known layout are kept, in file order.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from io import BytesIO
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema

_CHUNK_FIXED = struct.Struct("<QQQI")  # message start/end time, uncompressed size, uncompressed crc
_RECORD_HEAD = 9  # opcode (1) + length (8)


def decompress_prefix(data: bytes, compression: str) -> bytes:
    """As much of a cut compressed stream as decodes: every complete block of it.

    Unknown compressions give nothing (nothing can be trusted of them).
    """
    if compression == "":
        return data
    try:
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.LZ4FrameDecompressor().decompress(data)
    except Exception:  # noqa: BLE001 - a block the cut damaged: what decoded before it is gone too
        return b""
    return b""


def chunk_records(raw: bytes) -> list[Schema | Channel | Message]:
    """The complete records inside the (possibly cut) chunk record at the start of ``raw``."""
    if len(raw) < _RECORD_HEAD + _CHUNK_FIXED.size + 4 or raw[0] != Opcode.CHUNK:
        return []
    pos = _RECORD_HEAD + _CHUNK_FIXED.size
    (name_length,) = struct.unpack_from("<I", raw, pos)
    pos += 4
    if pos + name_length + 8 > len(raw):
        return []
    compression = raw[pos:pos + name_length].decode("utf-8", errors="replace")
    pos += name_length + 8  # the records' byte length, which the cut makes moot
    data = decompress_prefix(raw[pos:], compression)

    records: list[Schema | Channel | Message] = []
    at = 0
    while at + _RECORD_HEAD <= len(data):
        opcode = data[at]
        (length,) = struct.unpack_from("<Q", data, at + 1)
        end = at + _RECORD_HEAD + length
        if end > len(data):
            break  # the record the cut split
        body = ReadDataStream(BytesIO(data[at + _RECORD_HEAD:end]))
        try:
            if opcode == Opcode.SCHEMA:
                records.append(Schema.read(body))
            elif opcode == Opcode.CHANNEL:
                records.append(Channel.read(body))
            elif opcode == Opcode.MESSAGE:
                records.append(Message.read(body, length))
        except Exception:  # noqa: BLE001 - a malformed record ends what can be trusted
            break
        at = end
    return records


def salvage_cut_chunk(path: Any, offset: int, schemas: dict[int, Schema], channels: dict[int, Channel],
                      topics: Iterable[str] | None = None,
                      ) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """(schema, channel, message) of every complete message of the chunk cut at ``offset`` of ``path``.

    ``schemas`` / ``channels`` are those read before the cut (updated with any the
    cut chunk declares); messages of an unknown channel are skipped, like those
    of topics not in ``topics`` (all when None).
    """
    wanted = set(topics) if topics is not None else None
    with open(path, "rb") as fh:
        fh.seek(offset)
        raw = fh.read()
    for record in chunk_records(raw):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        else:
            channel = channels.get(record.channel_id)
            if channel is None or (wanted is not None and channel.topic not in wanted):
                continue
            if channel.schema_id and channel.schema_id not in schemas:
                continue  # its schema was in a record lost to the damage
            yield schemas.get(channel.schema_id), channel, record
