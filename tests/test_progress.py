"""Progress bars in a log (issue #23): one line at most every LOG_INTERVAL_S, and a final line; tqdm on a
terminal."""

from __future__ import annotations

import io

import pytest

from lspe_offline import progress
from lspe_offline.progress import ProgressBar


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class Clock:
    """A clock for tqdm (which each bar reads), moved by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_a_log_gets_a_line_at_most_every_interval_and_a_final_one(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = Clock()
    monkeypatch.setattr("tqdm.std.time", clock)  # what each bar takes as its clock
    log = io.StringIO()
    bar = ProgressBar(total=600, desc="pretrain", file=log, leave=False)
    for _ in range(600):  # 10 minutes at a step a second, the postfix set at every step
        clock.now += 1.0
        bar.update(1)
        bar.set_postfix(loss=0.1)
    bar.close()
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert 600 // progress.LOG_INTERVAL_S <= len(lines) <= 600 // progress.LOG_INTERVAL_S + 1
    assert all(line.startswith("pretrain:") for line in lines)
    assert "600/600" in lines[-1]  # the final line, though leave=False clears a terminal's bar


def test_a_short_bar_in_a_log_is_its_final_line_alone() -> None:
    log = io.StringIO()
    for _ in ProgressBar(range(50), desc="features", file=log, leave=False):
        pass
    assert log.getvalue().splitlines() == [log.getvalue().strip()] and "50/50" in log.getvalue()
    quiet = io.StringIO()
    for _ in ProgressBar(range(3), file=quiet, disable=True):
        pass
    for _ in ProgressBar(range(3), file=quiet, disable=None):  # tqdm's "a terminal only"
        pass
    assert quiet.getvalue() == ""


def test_a_bar_cut_short_in_a_log_leaves_no_line() -> None:
    log = io.StringIO()
    with pytest.raises(ValueError):
        for i in ProgressBar(range(10), desc="erf", file=log):
            if i == 5:
                raise ValueError("what stopped it says so")
    assert log.getvalue() == ""


def test_a_terminal_gets_tqdm_as_it_is() -> None:
    screen = Terminal()
    for _ in ProgressBar(range(3), desc="iql", file=screen):
        pass
    assert screen.getvalue().startswith("\riql:") and "3/3" in screen.getvalue()
