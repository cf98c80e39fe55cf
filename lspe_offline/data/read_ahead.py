"""A read-ahead thread: the next items of an iterator produced while the consumer works."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from typing import Any


def read_ahead(items: Iterator[Any], depth: int = 1) -> Iterator[Any]:
    """``items`` produced in a background thread, at most ``depth`` ahead of the consumer (convert
    uses 2: a second episode of slack absorbs the producer's stalls).

    Converting one episode (reading and decoding the bag, aligning, JPEG
    decoding) then overlaps with writing the one before (LeRobot's encoder
    thread and ``save_episode``), which mostly runs outside the GIL. Memory
    stays bounded by a few episodes, whatever the bag's length. An exception
    in the producer is raised here, in the consumer, in order.
    """
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def put(item: Any) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put((None, item)):
                    return
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            put((exc, None))
            return
        put((None, end))

    thread = threading.Thread(target=produce, name="lspe-convert-read", daemon=True)
    thread.start()
    try:
        while True:
            exc, item = q.get()
            if exc is not None:
                raise exc
            if item is end:
                return
            yield item
    finally:
        stop.set()
        thread.join()
