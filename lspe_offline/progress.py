"""Progress bars: tqdm on a terminal; on a log file or a pipe, one plain line at most every 30 s and a final one.

Every long step shows its progress through :class:`ProgressBar`. On a terminal it is tqdm as it is. When
its stream (stderr, unless ``file`` says otherwise) is not a terminal, tqdm would write a frame of
carriage returns at every refresh, and ``lspe-offline run > log 2>&1`` was mostly such frames; there
it writes a line of the same text at most every :data:`LOG_INTERVAL_S` seconds, and the bar's last
state when it finishes (also for a bar that leaves nothing on a terminal; none for a bar an error cut
short), so a log reads as a list of what ran and how long it took.
"""

from __future__ import annotations

import sys
from typing import Any

from tqdm import tqdm

LOG_INTERVAL_S = 30.0
"""Seconds between two lines of one bar in a log."""


class _Lines:
    """A file that gets each of tqdm's redraws as one line: carriage returns and cursor moves dropped."""

    def __init__(self, file: Any) -> None:
        self.file = file

    def write(self, text: str) -> None:
        line = text.replace("\r", "").replace("\x1b[A", "").strip()
        if line:
            self.file.write(line + "\n")

    def flush(self) -> None:
        getattr(self.file, "flush", lambda: None)()

    def isatty(self) -> bool:  # so that tqdm's disable=None ("a terminal only") still means it
        return False


def is_terminal(file: Any) -> bool:
    isatty = getattr(file, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (OSError, ValueError):  # a closed stream
        return False


class ProgressBar(tqdm):
    """tqdm, written as lines in a log (the module docstring); takes tqdm's arguments (``disable=None``
    is tqdm's "a terminal only": no lines in a log)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        file = kwargs.get("file") or sys.stderr
        self._lines = not is_terminal(file)
        self._closing = False
        if self._lines:
            kwargs.update(file=_Lines(file), mininterval=LOG_INTERVAL_S, maxinterval=LOG_INTERVAL_S,
                          leave=True, dynamic_ncols=False)
        self._shown_at: float | None = None
        super().__init__(*args, **kwargs)

    def display(self, msg: str | None = None, pos: int | None = None) -> bool | None:
        if self._lines and not self._closing:
            now = self._time()
            if self._shown_at is None:  # tqdm's first draw, at the start: the first line comes later
                self._shown_at = now
                return None
            if now - self._shown_at < LOG_INTERVAL_S:
                return None
            self._shown_at = now
        return super().display(msg, pos)

    def close(self) -> None:
        if self._lines and self.total is not None and self.n < self.total and not self.disable:
            # Cut short (an error, Ctrl-C): what stopped it says so; a half bar would only come between.
            self.disable = True
            self._decr_instances(self)
            return
        self._closing = True  # the final line, however soon after the last
        super().close()
