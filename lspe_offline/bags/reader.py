"""Streaming reads of ROS 2 MCAP bags: one ``.mcap`` file or a ``ros2 bag`` directory.

Reading goes through ``mcap``'s record stream and ``mcap-ros2-support``'s CDR
decoders. Messages come out in file order, one at a time, so memory stays
bounded by what the caller keeps. A file without its footer (a recorder that
was killed, a copy cut short) is read up to its last complete chunk, plus
the complete messages of the chunk it was cut in (:mod:`.salvage`), and the
loss is reported through :class:`ReadReport` instead of raising. A chunk whose
bytes fail their CRC (or do not decompress) is skipped, reported the same way,
and reading goes on with the next one. Only a file with nothing readable before
its damage raises.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory

from lspe_offline.bags.salvage import salvage_cut_chunk
from lspe_offline.errors import LspeError

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: Suffix of an MCAP file compressed whole, as ``ros2 bag record --compression-mode file`` writes it.
FILE_COMPRESSED = ".zstd"


def is_file_compressed(path: Path) -> bool:
    """True for ``*.mcap.zstd``: a whole file compressed by rosbag2, readable only front to back."""
    return path.name.endswith(FILE_COMPRESSED)


@contextlib.contextmanager
def open_stream(path: Path) -> Iterator[Any]:
    """The MCAP bytes of ``path``: the file itself, or a zstd stream of a file-compressed bag."""
    with open(path, "rb") as fh:
        if not is_file_compressed(path):
            yield fh
            return
        import zstandard

        with zstandard.ZstdDecompressor().stream_reader(fh, read_across_frames=True) as stream:
            yield stream


@dataclass
class BagMessage:
    """One message of a bag: where it came from, when, and (if asked for) its decoded content."""

    topic: str
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    decoded: Any = None
    header: Any = None
    """The decoded leading ``std_msgs/Header`` of a message read lazily (see ``messages(lazy=...)``)."""
    decoder: Callable[[bytes], Any] | None = field(default=None, repr=False, compare=False)
    """The full decoder of a message read lazily; :meth:`decode` applies it once."""

    def decode(self) -> Any:
        """The decoded message: ``decoded``, computed now (and kept) for a lazily read one."""
        if self.decoded is None and self.decoder is not None:
            self.decoded = self.decoder(self.data)
        return self.decoded


@dataclass
class ReadReport:
    """What a read got through: per file, whether it ended cleanly, and what was lost."""

    files: list[Path] = field(default_factory=list)
    truncated: list[Path] = field(default_factory=list)
    bytes_total: int = 0
    bytes_unread: int = 0
    messages: int = 0
    messages_salvaged: int = 0
    """Messages recovered from inside the chunk a truncated file was cut in (see :mod:`.salvage`)."""
    corrupt_chunks: list[str] = field(default_factory=list)
    """One line per chunk skipped for a bad CRC or compression (also in ``problems``)."""
    problems: list[str] = field(default_factory=list)

    def warn(self) -> None:
        for p in self.problems:
            log.warning("%s", p)


def bag_files(path: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag: the file itself, or those of a ``ros2 bag`` directory.

    A directory with ``metadata.yaml`` lists its files in ``relative_file_paths``;
    without one, every ``*.mcap`` (or file-compressed ``*.mcap.zstd``) in it, sorted.
    """
    path = Path(path)
    if not path.exists():
        raise LspeError(f"{path}: no such file or directory")
    if path.is_file():
        _check_magic(path)
        return [path]
    meta = path / "metadata.yaml"
    files: list[Path] = []
    if meta.is_file():
        try:
            info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
        except yaml.YAMLError:
            raise LspeError(f"{meta}: not valid YAML") from None
        files = [path / p for p in info.get("relative_file_paths", [])]
        missing = [str(p) for p in files if not p.is_file()]
        if missing:
            raise LspeError(f"{meta}: lists files that are missing: {', '.join(missing)}")
    if not files:
        files = sorted([*path.glob("*.mcap"), *path.glob("*.mcap" + FILE_COMPRESSED)])
    if not files:
        raise LspeError(f"{path}: a directory with no .mcap files (not a ROS 2 bag)")
    for f in files:
        _check_magic(f)
    return files


def _check_magic(path: Path) -> None:
    if path.stat().st_size == 0:
        raise LspeError(f"{path}: empty file, not an MCAP bag")
    try:
        with open_stream(path) as fh:
            head = fh.read(len(MCAP_MAGIC))
    except Exception:  # noqa: BLE001 - zstd says "unknown frame descriptor" and the like
        raise LspeError(f"{path}: not a zstd-compressed MCAP file") from None
    if is_file_compressed(path) and len(head) < len(MCAP_MAGIC):
        raise LspeError(f"{path}: zstd-compressed file cut before its first complete block, "
                        f"nothing to read")
    if head != MCAP_MAGIC:
        raise LspeError(f"{path}: not an MCAP file (bad magic bytes)")


def is_bag(path: str | Path) -> bool:
    """True for an MCAP file or a directory that holds a ROS 2 bag."""
    try:
        bag_files(path)
    except LspeError:
        return False
    return True


class BagReader:
    """Iterate the messages of a bag, decoded or raw, in file order.

    >>> reader = BagReader("go2_runs.mcap")
    >>> for msg in reader.messages(["/odom"]):
    ...     print(msg.decoded.pose.pose.position.x)
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.files = bag_files(self.path)
        self.report = ReadReport(files=list(self.files))

    def topics(self) -> dict[str, str]:
        """Topic -> message type, from the channels of every file (reads summaries when present)."""
        out: dict[str, str] = {}
        for f in self.files:
            for schema, channel in self._channels(f):
                out[channel.topic] = schema.name if schema is not None else ""
        return out

    def _channels(self, path: Path) -> Iterator[tuple[Schema | None, Channel]]:
        summary = read_summary(path)
        if summary is not None and summary.channels:
            for ch in summary.channels.values():
                yield summary.schemas.get(ch.schema_id), ch
            return
        # No summary (a truncated file; a file-compressed one cannot seek to it): walk the stream.
        seen: dict[int, Schema] = {}
        for schema, channel, _ in self._walk(path, topics=None, count=False):
            if channel.id not in seen:
                seen[channel.id] = schema  # type: ignore[assignment]
                yield schema, channel

    def _walk(self, path: Path, topics: Iterable[str] | None, count: bool = True,
              ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        size = path.stat().st_size
        if count:
            self.report.bytes_total += size
        compressed = is_file_compressed(path)
        wanted = set(topics) if topics is not None else None
        # The summary's channels let messages after a skipped chunk (which may have declared them) decode.
        summary = read_summary(path)
        schemas: dict[int, Schema] = dict(summary.schemas) if summary is not None else {}
        channels: dict[int, Channel] = dict(summary.channels) if summary is not None else {}
        records = 0  # messages read whole
        with open_stream(path) as fh:
            # A record cannot be longer than its file, unless the file is compressed whole.
            reader = StreamReader(fh, emit_chunks=True, record_size_limit=None if compressed else size + 1)
            at = len(MCAP_MAGIC)
            try:
                for record in reader.records:
                    start, at = at, reader._stream.count  # the only byte counter there is
                    inner: list[Any] = [record]
                    if isinstance(record, Chunk):
                        try:
                            inner = breakup_chunk(record, validate_crc=True)
                        except Exception as exc:  # noqa: BLE001 - a bad CRC, or bytes that do not decompress
                            if count:
                                self._corrupt_chunk(path, start, record, exc)
                            continue
                    for item in inner:
                        if isinstance(item, Schema):
                            schemas[item.id] = item
                        elif isinstance(item, Channel):
                            channels[item.id] = item
                        elif isinstance(item, Message):
                            records += 1
                            channel = channels.get(item.channel_id)
                            if channel is None or (wanted is not None and channel.topic not in wanted):
                                continue  # a channel declared only in a skipped chunk is lost with it
                            if channel.schema_id and channel.schema_id not in schemas:
                                continue  # as is one whose schema was
                            yield schemas.get(channel.schema_id), channel, item
            except Exception as exc:  # noqa: BLE001
                # Any failure mid-stream means the file ends in a broken record:
                # keep what came before, recover what the cut chunk still holds,
                # say what was lost.
                if compressed:
                    # No byte offsets into a zstd stream: the loss is what the stream had left.
                    if count:
                        self.report.truncated.append(path)
                        self.report.problems.append(
                            f"{path}: file-compressed bag truncated or corrupt ({type(exc).__name__}); "
                            f"messages after its last complete record are lost")
                    return
                lost = unread_bytes(path)
                salvaged = 0
                for item in salvage_cut_chunk(path, size - lost, schemas, channels, topics):
                    salvaged += 1
                    yield item
                if records == 0 and salvaged == 0 and not channels:
                    raise LspeError(f"{path}: cut short or corrupt at byte {size - lost} of {size}, before "
                                    f"its first message: nothing to read") from None
                if count:
                    self.report.truncated.append(path)
                    self.report.bytes_unread += lost
                    self.report.messages_salvaged += salvaged
                    self.report.problems.append(
                        f"{path}: truncated or corrupt after byte {size - lost} of {size} "
                        f"({type(exc).__name__}); {salvaged} messages recovered from the cut chunk, "
                        f"the rest of its {lost} bytes is lost"
                    )

    def _corrupt_chunk(self, path: Path, offset: int, chunk: Chunk, exc: Exception) -> None:
        why = "CRC mismatch" if isinstance(exc, CRCValidationError) else f"{type(exc).__name__}: {exc}"
        line = (f"{path}: chunk at byte {offset} is corrupt ({why}); its messages logged "
                f"{chunk.message_start_time / 1e9:.3f} s to {chunk.message_end_time / 1e9:.3f} s are skipped")
        self.report.corrupt_chunks.append(line)
        self.report.problems.append(line)

    def cut_note(self) -> str:
        """``; <file> is cut short at byte N of M ...`` for a file without its end, else ``""``: what an
        error about a missing topic adds, since the topic may lie past the cut."""
        for f in self.files:
            if is_file_compressed(f) or read_summary(f) is not None:
                continue
            size = f.stat().st_size
            lost = unread_bytes(f)
            if lost:
                return (f"; {f} is cut short at byte {size - lost} of {size}, and what is missing may "
                        f"lie past the cut")
        return ""

    def messages(self, topics: Iterable[str] | None = None, decode: bool = True,
                 lazy: Iterable[str] = ()) -> Iterator[BagMessage]:
        """Every message on ``topics`` (all when None), file by file, in file order.

        Messages on the ``lazy`` topics are not decoded as they are read: they
        carry their leading ``std_msgs/Header`` (decoded alone, by mcap-ros2's
        decoder generated for that prefix of the schema) in ``header``, and
        :meth:`BagMessage.decode` decodes the whole message when it is needed.
        """
        topics = list(topics) if topics is not None else None
        lazy = set(lazy)
        for path in self.files:
            factory = DecoderFactory()  # schema ids are per file
            decoders: dict[int, Any] = {}
            header_decoders: dict[int, Any] = {}
            for schema, channel, message in self._walk(path, topics):
                decoded = None
                header = None
                full = None
                if decode and channel.topic in lazy:
                    full = self._decoder(factory, decoders, path, schema, channel)
                    if channel.id not in header_decoders:
                        hdec = header_decoder(schema)
                        header_decoders[channel.id] = hdec and _checked(hdec, path, channel, schema)
                    hdec = header_decoders[channel.id]
                    if hdec is None:
                        decoded, full = full(message.data), None
                    else:
                        header = hdec(message.data).header
                elif decode:
                    decoded = self._decoder(factory, decoders, path, schema, channel)(message.data)
                self.report.messages += 1
                yield BagMessage(
                    topic=channel.topic,
                    msgtype=schema.name if schema is not None else "",
                    log_time_ns=message.log_time,
                    publish_time_ns=message.publish_time,
                    data=message.data,
                    decoded=decoded,
                    header=header,
                    decoder=full,
                )

    @staticmethod
    def _decoder(factory: DecoderFactory, decoders: dict[int, Any], path: Path,
                 schema: Schema | None, channel: Channel) -> Any:
        """The channel's decoder, made once; it raises :class:`LspeError` on bytes that do not decode."""
        dec = decoders.get(channel.id)
        if dec is None:
            try:
                dec = factory.decoder_for(channel.message_encoding, schema)
            except Exception as exc:  # noqa: BLE001 - a damaged schema text fails to parse in many ways
                name = schema.name if schema is not None else ""
                raise LspeError(f"{path}: topic {channel.topic}: its schema {name!r} does not parse "
                                f"({type(exc).__name__})") from None
            if dec is None:
                schema_encoding = schema.encoding if schema is not None else "none"
                raise LspeError(f"{path}: topic {channel.topic} has encoding {channel.message_encoding!r} "
                                f"with a {schema_encoding!r} schema, not ROS 2 CDR with a ros2msg one")
            dec = decoders[channel.id] = _checked(dec, path, channel, schema)
        return dec


def _checked(decode: Callable[[bytes], Any], path: Path, channel: Channel,
             schema: Schema | None) -> Callable[[bytes], Any]:
    """``decode``, raising :class:`LspeError` naming the file and topic where the bytes are damaged."""

    def checked(data: bytes) -> Any:
        try:
            return decode(data)
        except Exception as exc:  # noqa: BLE001 - CDR of damaged bytes fails in many ways
            name = schema.name if schema is not None else "its type"
            raise LspeError(f"{path}: a message on {channel.topic} does not decode as {name} "
                            f"({type(exc).__name__}); the bag is damaged there") from None

    return checked


def read_summary(path: Path) -> Any:
    """The summary section of an MCAP file (channels, statistics), or None: a truncated file has
    none, and a file-compressed one cannot seek to it."""
    if is_file_compressed(path):
        return None
    with open(path, "rb") as fh:
        try:
            return make_reader(fh).get_summary()
        except Exception:  # noqa: BLE001 - no footer, or a damaged one
            return None


_HEADER_TYPES = ("std_msgs/Header", "std_msgs/msg/Header", "Header")


def header_decoder(schema: Schema | None) -> Callable[[bytes], Any] | None:
    """A decoder of only the leading ``std_msgs/Header`` of a ros2msg schema, or None.

    CDR is read field by field in order, so the schema cut down to its first
    field (with the same sub-definitions) decodes the header of a full message
    and stops there. The decoder is ``mcap-ros2-support``'s own, generated for
    that schema; None when the message does not start with a header.
    """
    from mcap.well_known import SchemaEncoding

    try:  # private in mcap-ros2-support (constraints.txt pins it); without it, whole messages decode
        from mcap_ros2._dynamic import generate_dynamic
    except ImportError:
        return None
    if schema is None or schema.encoding != SchemaEncoding.ROS2:
        return None
    text = schema.data.decode(errors="replace")  # a damaged schema then fails to parse, below
    top, sep, rest = text.partition("\n=")
    fields = [ln.split("#", 1)[0].split() for ln in top.splitlines()]
    fields = [f for f in fields if f]
    if not fields or len(fields[0]) != 2 or fields[0][0] not in _HEADER_TYPES or fields[0][1] != "header":
        return None
    name = f"{schema.name}LspeHeaderPrefix"
    try:
        types = generate_dynamic(name, f"{fields[0][0]} header\n{sep.lstrip(chr(10))}{rest}")
    except Exception:  # noqa: BLE001 - an unusual schema: decode the whole message instead
        return None
    return types.get(name)


def unread_bytes(path: Path) -> int:
    """Bytes after the last complete top-level record of an MCAP file (what a cut loses).

    A failed reader's file position is at the end of the file (it reads ahead),
    so this walks the records again without decompressing chunks.
    """
    from mcap.stream_reader import StreamReader

    size = path.stat().st_size
    with open(path, "rb") as fh:
        reader = StreamReader(fh, emit_chunks=True, record_size_limit=size + 1)
        good = len(MCAP_MAGIC)  # bag_files checked it
        try:
            for _ in reader.records:
                good = reader._stream.count  # the only public-enough byte counter
        except Exception:  # noqa: BLE001 - the broken record is where the loss starts
            pass
    return max(0, size - good)
