"""Writing ROS 2 MCAP bags with ``mcap-ros2-support``: a single file or a ``ros2 bag`` directory.

A directory bag holds ``metadata.yaml`` (the ``rosbag2_bagfile_information``
that ``ros2 bag record`` writes) next to ``<name>_0.mcap``. Output is written
under a temporary name and moved into place on :meth:`BagWriter.close`, so an
interrupted recording leaves nothing behind.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path
from typing import Any

import yaml
from mcap_ros2.writer import Writer

from lspe_offline.bags.messages import DEFINITIONS
from lspe_offline.checkpoint import _remove
from lspe_offline.errors import LspeError


class BagWriter:
    """Write messages given as dicts; schemas are registered on first use of a type.

    ``path`` ending in ``.mcap`` makes one file; any other path makes a
    ``ros2 bag`` directory.
    """

    def __init__(self, path: str | Path, chunk_size: int = 1024 * 1024, compression: str = "zstd"):
        self.path = Path(path)
        self.as_directory = self.path.suffix != ".mcap"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.parent / f".{self.path.name}.partial"
        _remove(self._tmp)
        if self.as_directory:
            self._tmp.mkdir()
            self._file_name = f"{self.path.name}_0.mcap"
            mcap_path = self._tmp / self._file_name
        else:
            mcap_path = self._tmp
        self._fh = open(mcap_path, "wb")
        from mcap.writer import CompressionType

        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._fh, chunk_size=chunk_size, compression=comp)
        self._schemas: dict[str, Any] = {}
        self._topic_types: dict[str, str] = {}
        self._counts: Counter[str] = Counter()
        self._sequence: Counter[str] = Counter()
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._closed = False

    def write(self, topic: str, msgtype: str, message: dict[str, Any], log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        if msgtype not in DEFINITIONS:
            raise LspeError(f"no message definition for {msgtype} (topic {topic})")
        known = self._topic_types.setdefault(topic, msgtype)
        if known != msgtype:
            raise LspeError(f"topic {topic} already carries {known}, not {msgtype}")
        schema = self._schemas.get(msgtype)
        if schema is None:
            schema = self._writer.register_msgdef(msgtype, DEFINITIONS[msgtype])
            self._schemas[msgtype] = schema
        self._writer.write_message(
            topic=topic,
            schema=schema,
            message=message,
            log_time=int(log_time_ns),
            publish_time=int(publish_time_ns if publish_time_ns is not None else log_time_ns),
            sequence=self._sequence[topic],
        )
        self._sequence[topic] += 1
        self._counts[topic] += 1
        t = int(log_time_ns)
        self._t_min = t if self._t_min is None else min(self._t_min, t)
        self._t_max = t if self._t_max is None else max(self._t_max, t)

    def close(self) -> Path:
        """Finish the file(s) and move the bag into place."""
        if self._closed:
            return self.path
        self._writer.finish()
        self._fh.close()
        if self.as_directory:
            self._write_metadata()
        if self.path.exists():
            _remove(self.path)
        os.replace(self._tmp, self.path)
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop everything written so far."""
        if self._closed:
            return
        try:
            self._fh.close()
        finally:
            _remove(self._tmp)
            self._closed = True

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _write_metadata(self) -> None:
        t0 = self._t_min or 0
        t1 = self._t_max or 0
        total = sum(self._counts.values())
        topics = [
            {
                "topic_metadata": {
                    "name": topic,
                    "type": msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": "",
                },
                "message_count": self._counts[topic],
            }
            for topic, msgtype in self._topic_types.items()
        ]
        info = {
            "rosbag2_bagfile_information": {
                "version": 5,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": t1 - t0},
                "starting_time": {"nanoseconds_since_epoch": t0},
                "message_count": total,
                "topics_with_message_count": topics,
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self._file_name],
                "files": [
                    {
                        "path": self._file_name,
                        "starting_time": {"nanoseconds_since_epoch": t0},
                        "duration": {"nanoseconds": t1 - t0},
                        "message_count": total,
                    }
                ],
            }
        }
        (self._tmp / "metadata.yaml").write_text(yaml.safe_dump(info, sort_keys=False))
