"""The patches of LeRobot and ``datasets`` that a conversion runs under, each scoped to a ``with``.

Measured in ``bench/convert.py``; listed with their versions and upstream homes in
:mod:`lspe_offline.patches`. Each checks its library first and, when the version or an attribute
does not match, leaves the library alone (with a warning). All are restored on exit.

- :func:`skip_empty_embed_images`: ``save_episode`` runs ``embed_images`` on every episode, a per-row
  ``datasets.map`` that embeds image files into parquet. A dataset whose images are all videos has
  nothing to embed, yet the map cost more per frame than decoding its JPEG; it is skipped exactly
  when no column needs embedding, and runs unchanged otherwise.
- :func:`random_episode_fingerprints`: each episode's rows become an in-memory ``datasets.Dataset``
  only to be written to parquet and dropped; hashing its whole table for a cache fingerprint is
  wasted, so it gets a random one.
- :func:`memoised_task_index`: ``save_episode`` looks up the task index of every frame through a
  pandas ``.loc`` on the tasks table (0.6 ms a frame, 15% of a conversion); the lookup is memoised
  for tasks already registered, whose index never changes (the table is append-only).
- :func:`exact_uint8_image_stats`: the streaming encoder's per-frame image statistics take the
  exact uint8 path of :mod:`lspe_offline.data.image_stats` (18x cheaper a frame; the same keys and
  values to within LeRobot's own histogram binning).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from contextlib import AbstractContextManager, nullcontext
from typing import Any

from lspe_offline.patches import patch_applies, replaced


def skip_empty_embed_images() -> AbstractContextManager:
    from datasets.features import features
    from lerobot.datasets import dataset_writer

    if not patch_applies("lerobot-embed-images", (dataset_writer, "embed_images"),
                         (features, "require_storage_embed")):
        return nullcontext()
    original = dataset_writer.embed_images

    def embed_images(dataset: Any) -> Any:
        if not any(features.require_storage_embed(f) for f in dataset.features.values()):
            return dataset
        return original(dataset)

    return replaced(dataset_writer, "embed_images", embed_images)


def random_episode_fingerprints() -> AbstractContextManager:
    from datasets import arrow_dataset, fingerprint

    if not patch_applies("datasets-fingerprint", (arrow_dataset, "generate_fingerprint"),
                         (fingerprint, "generate_random_fingerprint")):
        return nullcontext()
    return replaced(arrow_dataset, "generate_fingerprint", lambda dataset: fingerprint.generate_random_fingerprint())


def memoised_task_index() -> AbstractContextManager:
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    if not patch_applies("lerobot-task-index", (LeRobotDatasetMetadata, "get_task_index")):
        return nullcontext()
    original = LeRobotDatasetMetadata.get_task_index
    known: dict[tuple[int, str], int] = {}

    def get_task_index(meta: Any, task: str) -> int | None:
        key = (id(meta), task)
        if key not in known:
            index = original(meta, task)
            if index is None:
                return None  # not registered yet: never memoised
            known[key] = index
        return known[key]

    return replaced(LeRobotDatasetMetadata, "get_task_index", get_task_index)


def exact_uint8_image_stats() -> AbstractContextManager:
    from lerobot.datasets import compute_stats

    from lspe_offline.data.image_stats import uint8_stats_class

    stats_class = getattr(compute_stats, "RunningQuantileStats", None)
    # The subclass reads the private _count and _quantile_list that the base class sets in __init__.
    probe = stats_class() if isinstance(stats_class, type) else None
    if not patch_applies("lerobot-image-stats", (compute_stats, "RunningQuantileStats"),
                         (probe, "_count"), (probe, "_quantile_list"), (probe, "get_statistics")):
        return nullcontext()
    # The encoder thread imports the class from the module when it starts an episode.
    return replaced(compute_stats, "RunningQuantileStats", uint8_stats_class(stats_class))


@contextlib.contextmanager
def conversion_patches() -> Iterator[None]:
    """Every patch above at once."""
    with (skip_empty_embed_images(), random_episode_fingerprints(), memoised_task_index(),
          exact_uint8_image_stats()):
        yield
