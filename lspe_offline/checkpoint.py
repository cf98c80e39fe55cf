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
import ctypes
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import sys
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

    ``kill -9`` at any moment leaves ``final`` whole, old or new: a file is
    replaced by one rename, a folder swapped with its replacement in one step
    (:func:`_exchange`). What a killed writer left beside ``final`` (its
    temporary, named with its process) is cleared by the next write of
    ``final`` (:func:`recover`).
    """
    final = Path(final)
    tmp = temporary_path(final, "tmp")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        recover(final)
        yield tmp
        if final.exists() or final.is_symlink():
            if not overwrite:
                raise LspeError(f"{final}: already exists")
            _replace(tmp, final)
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


#: A temporary beside ``final``: ``.<final>.tmp-<random>-<pid>-<host>`` (``old``: the previous
#: ``final``, set aside where folders cannot be swapped in one step). The writer's process and host
#: say whether a leftover's writer is gone.
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.(?P<kind>tmp|old)-[0-9a-f]{8}-(?P<pid>\d+)-(?P<host>[0-9a-f]{8})")


def _host() -> str:
    return hashlib.sha1(socket.gethostname().encode()).hexdigest()[:8]


def temporary_path(final: str | Path, kind: str = "tmp") -> Path:
    """A new temporary name beside ``final`` that :func:`recover` clears once its writer is gone."""
    final = Path(final)
    return final.parent / f".{final.name}.{kind}-{uuid.uuid4().hex[:8]}-{os.getpid()}-{_host()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True


def recover(final: str | Path) -> None:
    """Clear what writers of ``final`` killed mid-write left beside it (their temporaries).

    Where a folder swap took two renames (no one-step exchange) and the writer
    died between them, ``final`` is missing and its previous version lies
    aside: that, the last whole one, is put back. Leftovers of a live writer,
    or of another host's, are left alone.
    """
    final = Path(final)
    host, leftovers = _host(), []
    try:
        with os.scandir(final.parent) as entries:
            for entry in entries:
                match = _TEMPORARY.fullmatch(entry.name)
                if (match and match["name"] == final.name and match["host"] == host
                        and not _alive(int(match["pid"]))):
                    leftovers.append((match["kind"] != "old", final.parent / entry.name))
    except FileNotFoundError:
        return
    for is_tmp, path in sorted(leftovers):  # the set-aside final first
        if not is_tmp and not (final.exists() or final.is_symlink()):
            os.replace(path, final)
        else:
            _remove(path)


def _replace(tmp: Path, final: Path) -> None:
    """Put ``tmp`` where ``final`` is, so that ``final`` is whole at every moment where the system allows."""
    if not tmp.is_dir() and not final.is_dir():
        os.replace(tmp, final)  # one rename replaces a file
    elif _exchange(tmp, final):
        _remove(tmp)  # now the previous final
    else:
        old = temporary_path(final, "old")
        os.replace(final, old)  # a kill here leaves ``old`` for recover() to put back
        os.replace(tmp, final)
        _remove(old)


#: renameat2(2)'s flag that swaps two existing paths in one step (Linux 3.15).
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically (Linux ``renameat2``); False where the system or file system
    cannot, so that the caller falls back to two renames."""
    if not sys.platform.startswith("linux"):
        return False
    renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if renameat2 is None:
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), os.fspath(b))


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


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def weights_digest(folder: str | Path | None) -> str | None:
    """What a checkpoint folder is, wherever it lies: the sha256 of its ``model.safetensors`` (None without
    one). relabel.json records it, and train-policy and replay compare it with their own checkpoint's."""
    weights = Path(folder) / WEIGHTS if folder is not None else None
    return file_digest(weights) if weights is not None and weights.is_file() else None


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
