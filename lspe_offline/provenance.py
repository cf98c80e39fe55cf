"""What made a result: the commit and whether the tree was dirty, the versions, the machine, the command.

:func:`collect` returns one plain dict that a results file carries beside its numbers, so that a
table ties itself to code without prose: ``git`` (``commit``, ``dirty``, the ``changed`` paths; a
``reason`` and None values where the code is not a git checkout), ``versions`` (this package,
torch, LeRobot, Python), ``machine`` (CPU model, cores, GPUs) and ``command``. Versions come from
the installed packages' metadata, so nothing here imports torch until :func:`machine` asks for GPUs.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

SOURCE_DIR = Path(__file__).resolve().parent
"""The folder whose git checkout :func:`collect` describes: this package's own source."""
CHANGED_SHOWN = 20
"""Most changed paths a dirty tree's record lists."""
PACKAGES = {"lspe_offline": "lspe-offline", "torch": "torch", "lerobot": "lerobot"}


def _git(directory: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(directory), *args], capture_output=True, text=True, check=True,
                          timeout=30).stdout


def git_state(directory: str | Path) -> dict[str, Any]:
    """``{"commit", "dirty", "changed"}`` of the git checkout holding ``directory``: HEAD, whether
    ``git status --porcelain`` lists anything (untracked files included), and the first
    :data:`CHANGED_SHOWN` paths it lists. Where ``directory`` is not tracked code of a checkout (an
    installed copy, no git), commit and dirty are None and ``reason`` says why."""
    directory = Path(directory)
    try:
        # A wheel installed inside some other repository's virtual environment is not its code.
        _git(directory, "ls-files", "--error-unmatch", ".")
        commit = _git(directory, "rev-parse", "HEAD").strip()
        status = _git(directory, "status", "--porcelain").splitlines()
    except FileNotFoundError:
        return {"commit": None, "dirty": None, "changed": [], "reason": "git is not installed"}
    except subprocess.CalledProcessError as exc:
        first = (exc.stderr or "").strip().splitlines()
        return {"commit": None, "dirty": None, "changed": [],
                "reason": f"{directory} is not tracked in a git checkout ({first[0] if first else exc})"}
    except subprocess.TimeoutExpired:
        return {"commit": None, "dirty": None, "changed": [], "reason": "git did not answer in 30 s"}
    return {"commit": commit, "dirty": bool(status), "changed": [line[3:] for line in status[:CHANGED_SHOWN]]}


def versions() -> dict[str, str | None]:
    """This package's, torch's and LeRobot's installed versions (None where not installed), and Python's."""
    found: dict[str, str | None] = {}
    for key, dist in PACKAGES.items():
        try:
            found[key] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            found[key] = None
    return found | {"python": platform.python_version()}


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.split(":", 1)[0].strip() in ("model name", "Model", "Hardware"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """CPU model, architecture, cores, operating system, and the GPUs torch sees (None without CUDA)."""
    import torch

    gpus = ([torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
            if torch.cuda.is_available() else None)
    return {"cpu": cpu_model(), "arch": platform.machine(), "cores": os.cpu_count(),
            "os": platform.platform(), "gpu": gpus}


def collect(command: str, directory: str | Path | None = None) -> dict[str, Any]:
    """Everything above for a result made by ``command`` from the code in ``directory`` (default:
    :data:`SOURCE_DIR`)."""
    return {"git": git_state(directory if directory is not None else SOURCE_DIR), "versions": versions(),
            "machine": machine(), "command": command}


def commit_words(made: dict[str, Any]) -> str:
    """The commit in a line of prose: ``commit `abc1234```, with ``plus uncommitted changes`` when
    dirty, or why there is none."""
    git = made["git"]
    if git["commit"] is None:
        return f"no commit ({git['reason']})"
    return f"commit `{git['commit'][:12]}`" + (" plus uncommitted changes" if git["dirty"] else "")


def dirty_warning(made: dict[str, Any]) -> str | None:
    """One line saying a result was made from a dirty tree (None when clean or not a checkout)."""
    git = made["git"]
    if not git["dirty"]:
        return None
    shown = ", ".join(git["changed"][:5]) + (", …" if len(git["changed"]) > 5 else "")
    return (f"Made from a dirty tree: uncommitted changes on top of {git['commit'][:12]} ({shown}); "
            f"no commit reproduces it exactly.")


def lines(made: dict[str, Any]) -> list[str]:
    """The record as ``key: value`` lines, for a results file's "made by" block."""
    git, ver, mach = made["git"], made["versions"], made["machine"]
    return [f"git.commit: {git['commit'] if git['commit'] is not None else 'none (' + git['reason'] + ')'}",
            f"git.dirty: {git['dirty']}",
            *([f"git.changed: {', '.join(git['changed'])}"] if git["dirty"] else []),
            "versions: " + ", ".join(f"{k} {v}" for k, v in ver.items()),
            (f"machine: {mach['cpu']} ({mach['arch']}), {mach['cores']} cores, "
             f"GPU {', '.join(mach['gpu']) if mach['gpu'] else 'none'}; {mach['os']}"),
            f"command: {made['command']}"]
