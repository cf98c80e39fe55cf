"""Artifacts in the Hugging Face / LeRobot habit, written so that a crash leaves nothing half-made.

A checkpoint folder holds ``config.json`` (everything needed to rebuild the
model), ``model.safetensors`` (the weights) and any further JSON files a stage
needs (normalisation statistics, for example). Training state for ``--resume``
(optimizers, schedulers, RNG) lives beside it in ``training_state.pt``.

A training loop runs inside :func:`deferred_interrupt`, so that Ctrl-C ends
the step under way, the loop saves its checkpoint, and ``--resume`` has that
step to continue from.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import threading
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lspe_offline.errors import LspeError

if TYPE_CHECKING:  # torch is imported where a tensor is read or written: the file helpers stay light
    import torch

CONFIG_JSON = "config.json"
WEIGHTS = "model.safetensors"
TRAINING_STATE = "training_state.pt"


@contextlib.contextmanager
def atomic_path(final: str | Path, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary sibling of ``final``; move it into place only if the block succeeds.

    Works for a file or a folder: the caller creates whichever it needs at the
    yielded path. On an exception the temporary is removed and ``final`` is left
    as it was; a write that fails (a full disk, a read-only folder) is said as
    an :class:`LspeError` naming ``final``.
    """
    final = Path(final)
    tmp = final.parent / f".{final.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        if final.exists():
            if not overwrite:
                raise LspeError(f"{final}: already exists")
            old = final.parent / f".{final.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(final, old)
            os.replace(tmp, final)
            _remove(old)
        else:
            os.replace(tmp, final)
    except OSError as exc:
        _remove(tmp)
        if not _write_error(exc, final, tmp):
            raise
        raise LspeError(f"{final}: cannot write it ({exc.strerror or exc})") from None
    except BaseException:
        _remove(tmp)
        raise


#: Errors that only a write gives, whatever file they name (C writers such as Arrow's name none).
WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS)


def _write_error(exc: OSError, final: Path, tmp: Path) -> bool:
    """Did writing ``final`` fail (its temporary, a file in it, a folder above it), not reading an input?"""
    if exc.errno in WRITE_ERRNOS:
        return True
    if not isinstance(exc.filename, (str, os.PathLike)):
        return False
    path = Path(os.path.abspath(exc.filename))
    ours = [Path(os.path.abspath(p)) for p in (tmp, final)]
    return any(path == p or p in path.parents for p in ours) or path in ours[1].parents


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[Callable[[], bool]]:
    """Hold Ctrl-C (SIGINT) back inside the block; yields ``interrupted()``, True once it came.

    The loop checks ``interrupted()`` between steps, saves, and raises
    ``KeyboardInterrupt`` itself, so a checkpoint never holds half a step. A
    second Ctrl-C interrupts at once. Outside the main thread, or where SIGINT
    is ignored, nothing is held back and ``interrupted()`` stays False.
    """
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous in (signal.SIG_IGN, None):
        yield lambda: False
        return
    caught = threading.Event()

    def hold(signum: int, frame: Any) -> None:
        caught.set()
        signal.signal(signal.SIGINT, previous)  # the second Ctrl-C is the previous handler's

    signal.signal(signal.SIGINT, hold)
    try:
        yield caught.is_set
    finally:
        signal.signal(signal.SIGINT, previous)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists() or path.is_symlink():
        path.unlink(missing_ok=True)


def write_json(path: str | Path, data: Any) -> None:
    Path(path).write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def read_json(path: str | Path) -> Any:
    path = Path(path)
    if not path.is_file():
        raise LspeError(f"{path}: not found")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise LspeError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None


def save_pretrained(
    folder: str | Path,
    config: dict[str, Any],
    tensors: dict[str, torch.Tensor],
    extra_json: dict[str, Any] | None = None,
    training_state: dict[str, Any] | None = None,
) -> Path:
    """Write ``config.json`` + ``model.safetensors`` (+ extras) atomically into ``folder``."""
    import torch
    from safetensors.torch import save_file

    folder = Path(folder)
    with atomic_path(folder) as tmp:
        tmp.mkdir(parents=True)
        write_json(tmp / CONFIG_JSON, config)
        save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp / WEIGHTS))
        for name, data in (extra_json or {}).items():
            write_json(tmp / name, data)
        if training_state is not None:
            torch.save(training_state, tmp / TRAINING_STATE)
    return folder


def load_pretrained(folder: str | Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Read back what :func:`save_pretrained` wrote: (config, tensors)."""
    from safetensors.torch import load_file

    folder = Path(folder)
    if not (folder / WEIGHTS).is_file():
        raise LspeError(f"{folder}: not a checkpoint folder (no {WEIGHTS})")
    config = read_json(folder / CONFIG_JSON)
    try:
        tensors = load_file(str(folder / WEIGHTS))
    except Exception as exc:  # noqa: BLE001 - safetensors' own error type: a cut or damaged file
        raise LspeError(f"{folder / WEIGHTS}: not a readable safetensors file ({exc})") from None
    return config, tensors


def load_training_state(folder: str | Path) -> dict[str, Any]:
    import torch

    path = Path(folder) / TRAINING_STATE
    if not path.is_file():
        raise LspeError(f"{path}: no training state to resume from")
    return torch.load(path, map_location="cpu", weights_only=False)
