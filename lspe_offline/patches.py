"""Every patch this project makes to a private part of a dependency, and the guard each one runs first.

A patch replaces a library's attribute for speed (or to fix a bug) and keeps the library's results.
Each is written against the versions in :data:`PATCHES` (``constraints.txt`` pins one of them; the
README's set-up and CI install with it). At its top a patch calls :func:`patch_applies`: when the
installed version is outside the range, or an attribute it replaces or relies on is gone, the patch
is skipped with one warning and the library's own path runs (slower; for ``miniworld-render``, also
MiniWorld's antialiased frames and its shared display list).
``tests/test_patches.py`` shows each patch taking effect.

=========================  ====================================================  ======================
patch                      replaces                                              site
=========================  ====================================================  ======================
``lerobot-embed-images``   ``lerobot.datasets.dataset_writer.embed_images``      ``data/lerobot_patches``
``datasets-fingerprint``   ``datasets.arrow_dataset.generate_fingerprint``       ``data/lerobot_patches``
``lerobot-task-index``     ``LeRobotDatasetMetadata.get_task_index``             ``data/lerobot_patches``
``lerobot-image-stats``    ``lerobot.datasets.compute_stats.RunningQuantileStats``  ``data/lerobot_patches``
``mcap-ros2-float64``      ``mcap_ros2._dynamic.ARRAY_WRITERS["float64"]``,      ``sim/recorder``
                           ``mcap_ros2._dynamic._coerce_values``
``miniworld-render``       ``MiniWorldEnv._render_static`` / ``_render_world``,  ``sim/world``
                           ``obs_fb``, ``Texture.tex_cache``
=========================  ====================================================  ======================

Each entry's ``upstream`` says which function of which project should carry the change instead.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping, MutableMapping
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from packaging.specifiers import SpecifierSet
from packaging.version import Version

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Patch:
    """One patch of a dependency's private part: what it is, the versions it knows, where it belongs."""

    name: str
    distribution: str
    """The PyPI distribution patched (its installed version is checked)."""
    versions: str
    """Versions the patch was written against (a PEP 440 specifier); others take the plain path."""
    does: str
    """What the patch changes, in a line."""
    upstream: str
    """The project and function that should carry the change."""


PATCHES: dict[str, Patch] = {p.name: p for p in (
    Patch("lerobot-embed-images", "lerobot", "==0.6.*",
          "skip save_episode's per-row embed_images map when no column holds images to embed",
          "huggingface/lerobot: lerobot.datasets.io_utils.embed_images returns the dataset unchanged "
          "when no feature require_storage_embed()"),
    Patch("datasets-fingerprint", "datasets", "==4.*",
          "a random fingerprint for each episode's throwaway in-memory datasets.Dataset instead of "
          "hashing its table",
          "huggingface/lerobot: DatasetWriter._save_episode_data builds its datasets.Dataset with a "
          "fingerprint (datasets.Dataset(table, fingerprint=...)), so no hash is computed"),
    Patch("lerobot-task-index", "lerobot", "==0.6.*",
          "memoise get_task_index for registered tasks (save_episode asks once per frame)",
          "huggingface/lerobot: DatasetWriter.save_episode looks up each of episode_tasks once, "
          "not each frame's task"),
    Patch("lerobot-image-stats", "lerobot", "==0.6.*",
          "exact per-channel uint8 statistics from 256-bin counts in the streaming encoder",
          "huggingface/lerobot: lerobot.datasets.compute_stats.RunningQuantileStats.update takes a "
          "bincount path for uint8 batches"),
    Patch("mcap-ros2-float64", "mcap-ros2-support", "==0.6.*",
          "encode float64 arrays with one struct.pack, skipping the per-value coercion of floats",
          "foxglove/mcap: python/mcap-ros2-support mcap_ros2/_dynamic.py, ARRAY_WRITERS['float64'] "
          "and _coerce_values"),
    Patch("miniworld-render", "miniworld", "==2.1.*",
          "an 8-bit frame buffer, a display list per world, textures decoded by OpenCV",
          "Farama-Foundation/Miniworld: MiniWorldEnv._render_static (glGenLists instead of list 1), "
          "miniworld.opengl.FrameBuffer (an RGBA8 target when samples=1), Texture.load (decode "
          "without pyglet's pure-Python pixel conversion)"),
)}

_warned: set[str] = set()


def installed_version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def patch_applies(name: str, *needs: tuple[Any, str]) -> bool:
    """Whether patch ``name`` may run: its library's version is in range and every ``(owner, attribute)``
    of ``needs`` exists (for a mapping owner: the key). When not, warn once (per patch and process) and
    return False: the caller then leaves the library's own path alone."""
    patch = PATCHES[name]
    version = installed_version(patch.distribution)
    why = None
    if version is None:
        why = f"{patch.distribution} is not installed"
    elif Version(version) not in SpecifierSet(patch.versions):
        why = f"{patch.distribution} {version} is not {patch.versions}"
    else:
        gone = [f"{getattr(owner, '__name__', type(owner).__name__)}.{attr}" for owner, attr in needs
                if not (attr in owner if isinstance(owner, Mapping) else hasattr(owner, attr))]
        if gone:
            why = f"{patch.distribution} {version} has no {', '.join(gone)}"
    if why is None:
        return True
    if name not in _warned:
        _warned.add(name)
        log.warning("patch %s skipped (%s): %s's own path runs instead of: %s",
                    name, why, patch.distribution, patch.does)
    return False


@contextlib.contextmanager
def replaced(owner: Any, attr: str, value: Any) -> Iterator[None]:
    """``owner.attr`` (for a mapping: ``owner[attr]``) is ``value`` inside the ``with``, its own after."""
    mapping = isinstance(owner, MutableMapping)
    original = owner[attr] if mapping else getattr(owner, attr)
    if mapping:
        owner[attr] = value
    else:
        setattr(owner, attr, value)
    try:
        yield
    finally:
        if mapping:
            owner[attr] = original
        else:
            setattr(owner, attr, original)
