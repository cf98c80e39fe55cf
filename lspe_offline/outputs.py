"""The one rule for a verb's ``--out``: never replace, and never delete, what this tool did not write.

Every writing verb calls :func:`prepare_output` before it does any work:

- a file output must end in a suffix its verb writes (``export --out p.txt`` is
  refused), and a folder output in none of :data:`FILE_SUFFIXES` (a dataset
  named ``x.mcap`` would read as a bag);
- a path that does not exist, or an empty folder, is free;
- anything else is refused with one line naming the path and the flag to pass
  (``--overwrite``; ``--resume`` too, for a verb that can continue);
- ``--resume`` (and, for ``run`` / ``benchmark``, a folder they wrote
  themselves, whose finished steps they reuse) keeps what is there;
- ``--overwrite`` replaces only an output of the same verb: a folder must carry
  the verb's marker (its saved config, or ``meta/lspe_conversion.json`` for a
  dataset) and hold nothing but the names the verb writes; a file must start
  with its format's magic bytes. Anything else is refused, so that a mistyped
  ``--out`` can never empty an unrelated folder.

:func:`refuse_output_in_inputs` is the other rule: no output equal to, or under,
an input being read (a bag folder, a dataset, a checkpoint), checked before
anything is written.

A folder the verb writes in place is emptied here; one the verb replaces
whole (``atomic``: convert, relabel, a bag directory) is left for the verb to
swap, so a failed run leaves the old output as it was.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import shutil
from pathlib import Path
from typing import Any

import yaml

from lspe_offline.errors import LspeError

#: The suffixes of the one-file outputs the verbs write (export, replay, simulate): a folder output named
#: with one of them would read as such a file.
FILE_SUFFIXES = (".mcap", ".pt", ".pt2", ".onnx", ".rrd")

#: The config fields (and convert's positional ``bags``) that name what a verb reads, spelt the same in
#: every verb: :func:`refuse_output_in_inputs` checks ``--out`` against them.
INPUT_FIELDS = ("data", "checkpoint", "rewards", "policy", "layouts_of", "bags")

#: Leftovers of an interrupted atomic write (``atomic_path``, ``BagWriter``): always this tool's.
TEMPORARIES = (".*.tmp-*", ".*.old-*", ".*.partial")


@dataclasses.dataclass(frozen=True)
class OutputSpec:
    """What one verb writes at its ``--out``, and how to recognise it as the verb's own."""

    verb: str
    """The verb, as errors name it (``pretrain``)."""
    marker: str = ""
    """A folder's file (relative path) that only this verb writes; empty for a file output."""
    config: type | None = None
    """When ``marker`` is a saved config: the config class its keys must all be fields of (so that
    another verb's config.yaml, or a user's, does not count)."""
    known: tuple[str, ...] = ()
    """Glob patterns of the entries the verb writes at the folder's top level; any other entry makes
    ``--overwrite`` refuse."""
    magic: bytes = b""
    """A file output: the bytes its format starts with (empty: any file of the verb's kind)."""
    suffixes: tuple[str, ...] = ()
    """A file output: the suffixes the verb writes (``.pt``, ``.pt2``, ``.onnx``); any other is refused."""
    atomic: bool = False
    """The verb swaps the whole output into place when it is done: nothing to clear beforehand."""
    resumable: bool = False
    """The verb continues in a folder it wrote (``run``, ``benchmark``): that is a resume."""

    @property
    def is_file(self) -> bool:
        return not self.marker


def prepare_output(path: str | Path, spec: OutputSpec, *, overwrite: bool = False,
                   resume: bool = False, resume_flag: bool = False) -> Path:
    """Check ``path`` against ``spec``'s rule (the module docstring); clear it for an in-place overwrite.

    ``resume`` keeps an output of the verb as it is; ``resume_flag`` says the
    verb has a ``--resume`` flag, for the error's hint. Returns ``path``.
    """
    path = Path(path)
    if resume and overwrite:
        raise LspeError("--resume and --overwrite exclude each other: continue the output or replace it")
    check_suffix(path, spec)
    if not path.exists() and not path.is_symlink():
        return path
    if spec.is_file:
        return _prepare_file(path, spec, overwrite)
    if not path.is_dir():
        raise LspeError(f"{path}: is a file; {spec.verb} --out names a folder")
    entries = sorted(p.name for p in path.iterdir())
    if all(_temporary(name) for name in entries):
        return path  # empty, or only what a killed write left (the verb's next write clears it)
    ours = written_by(path, spec)
    if (resume or spec.resumable) and ours and not overwrite:
        return path
    stranger = (f"{path}: not written by lspe-offline {spec.verb} (no {spec.marker}"
                f"{' saved by ' + spec.verb if spec.config else ''})")
    if resume and not overwrite:
        raise LspeError(f"{stranger}: nothing to --resume; choose another --out")
    if spec.resumable and not overwrite:
        raise LspeError(f"{stranger}: not a folder to continue in; choose another --out")
    if not overwrite:
        hint = " (or --resume to continue it)" if resume_flag else ""
        raise LspeError(f"{path}: already exists and is not empty; pass --overwrite to replace it{hint}")
    if not ours:
        raise LspeError(f"{stranger}: refusing to delete it with --overwrite; choose another --out")
    foreign = [name for name in entries if not _known(name, spec)]
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise LspeError(f"{path}: holds {shown}, which lspe-offline {spec.verb} did not write; refusing "
                        "to delete it with --overwrite: move those or choose another --out")
    if not spec.atomic:
        for name in entries:
            _delete(path / name)
    return path


def check_suffix(path: Path, spec: OutputSpec) -> None:
    """Refuse a file ``--out`` whose suffix the verb does not write, and a folder's named like such a file."""
    suffix = path.suffix.lower()
    if spec.is_file and spec.suffixes and suffix not in spec.suffixes and not path.is_dir():
        raise LspeError(f"{path}: {spec.verb} writes {' or '.join(spec.suffixes)} files; name --out with "
                        "one of those suffixes")
    if not spec.is_file and suffix in FILE_SUFFIXES:
        raise LspeError(f"{path}: {spec.verb} --out names a folder, and a {suffix} name reads as a file; "
                        "choose a name without it")


def refuse_output_in_inputs(out: str | Path | None, inputs: dict[str, Any]) -> None:
    """Refuse an output that is, or lies under, one of ``inputs`` (name -> path; None and non-path names
    such as ``scripted:greedy`` pass): writing there would change what is being read, and a later
    ``--overwrite`` would delete it. Paths are compared resolved (symlinks, ``..``)."""
    if out is None or not str(out):
        return
    where = Path(out).resolve()
    for name, value in inputs.items():
        for item in value if isinstance(value, (list, tuple)) else (value,):
            if item is None or not str(item) or not Path(item).exists():
                continue
            source = Path(item).resolve()
            if where == source or where.is_relative_to(source):
                raise LspeError(f"{out}: is {'' if where == source else 'inside '}the input {item} "
                                f"({name}); write the output somewhere else")


def written_by(folder: Path, spec: OutputSpec) -> bool:
    """Does ``folder`` carry ``spec``'s marker (and, for a saved config, one of ``spec.config``'s)?"""
    marker = folder / spec.marker
    if not marker.is_file():
        return False
    if spec.config is None:
        return True
    try:
        saved = yaml.safe_load(marker.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False
    fields = {f.name for f in dataclasses.fields(spec.config)}
    return isinstance(saved, dict) and bool(saved) and set(saved) <= fields


def _prepare_file(path: Path, spec: OutputSpec, overwrite: bool) -> Path:
    if path.is_dir():
        raise LspeError(f"{path}: is a folder; {spec.verb} --out names a file")
    if not overwrite:
        raise LspeError(f"{path}: already exists; pass --overwrite to replace it")
    if spec.magic:
        with open(path, "rb") as fh:
            head = fh.read(len(spec.magic))
        if head != spec.magic:
            raise LspeError(f"{path}: not a file lspe-offline {spec.verb} writes (it does not start like "
                            "one); refusing to replace it with --overwrite: choose another --out")
    return path  # the verb's writer swaps the new file into place


def _known(name: str, spec: OutputSpec) -> bool:
    return _temporary(name) or any(fnmatch.fnmatchcase(name, pattern) for pattern in spec.known)


def _temporary(name: str) -> bool:
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in TEMPORARIES)


def _delete(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
