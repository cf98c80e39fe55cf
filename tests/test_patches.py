"""Each patch of a dependency's private part takes effect on the pinned versions, is undone after, and
falls back to the library's own path (with one warning) when its version or attribute is not there.

The patches are listed in :mod:`lspe_offline.patches`; the pins in ``constraints.txt``.
"""

from __future__ import annotations

import io
import logging
import re
from pathlib import Path

import numpy as np
import pytest
from packaging.specifiers import SpecifierSet

from lspe_offline import patches
from lspe_offline.bags.reader import MCAP_MAGIC
from lspe_offline.data import lerobot_patches

ROOT = Path(__file__).resolve().parents[1]


def pins() -> dict[str, str]:
    """Distribution -> pinned version, from constraints.txt."""
    found = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        m = re.match(r"\s*([A-Za-z0-9_.-]+)==([^\s#]+)", line)
        if m:
            found[m.group(1).lower()] = m.group(2)
    return found


def test_every_patched_library_is_pinned_inside_its_patches_range():
    pinned = pins()
    for patch in patches.PATCHES.values():
        assert patch.distribution in pinned, f"{patch.name}: {patch.distribution} is not in constraints.txt"
        assert pinned[patch.distribution] in SpecifierSet(patch.versions), patch.name
        assert patch.upstream, patch.name


@pytest.fixture
def fresh_warnings(monkeypatch):
    monkeypatch.setattr(patches, "_warned", set())


def test_a_patch_outside_its_versions_leaves_the_library_alone_and_warns_once(
        monkeypatch, caplog, fresh_warnings):
    from lerobot.datasets import dataset_writer

    original = dataset_writer.embed_images
    monkeypatch.setattr(patches, "installed_version", lambda name: "99.0")
    with caplog.at_level(logging.WARNING, logger="lspe_offline.patches"):
        for _ in range(2):
            with lerobot_patches.skip_empty_embed_images():
                assert dataset_writer.embed_images is original
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "lerobot-embed-images skipped (lerobot 99.0 is not ==0.6.*)" in lines[0]


def test_a_patch_whose_attribute_is_gone_is_skipped(caplog, fresh_warnings):
    class Library:
        pass

    with caplog.at_level(logging.WARNING, logger="lspe_offline.patches"):
        assert not patches.patch_applies("lerobot-task-index", (Library, "get_task_index"))
    assert "has no Library.get_task_index" in caplog.text
    assert patches.patch_applies("lerobot-task-index", (Library, "__init__"), ({"float64": 1}, "float64"))


# --- LeRobot and datasets (the conversion's writer) -----------------------------------------------


def test_embed_images_is_skipped_for_a_dataset_without_images():
    from lerobot.datasets import dataset_writer

    import datasets

    original = dataset_writer.embed_images
    table = datasets.Dataset.from_dict({"x": [1.0, 2.0]})
    assert original(table) is not table  # LeRobot's own path maps every row into a new dataset
    with lerobot_patches.skip_empty_embed_images():
        assert dataset_writer.embed_images is not original
        assert dataset_writer.embed_images(table) is table
    assert dataset_writer.embed_images is original


def test_episode_datasets_get_random_fingerprints_instead_of_a_hash():
    import datasets

    def fingerprints() -> set[str]:
        return {datasets.Dataset.from_dict({"x": [1.0, 2.0]})._fingerprint for _ in range(2)}

    assert len(fingerprints()) == 1  # hashed: the same table, the same fingerprint
    with lerobot_patches.random_episode_fingerprints():
        assert len(fingerprints()) == 2
    assert len(fingerprints()) == 1


def test_task_index_is_memoised_once_registered():
    import pandas as pd
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    class Meta:
        reads = 0

        @property
        def tasks(self):
            Meta.reads += 1
            return pd.DataFrame({"task_index": [0, 1]}, index=["go", "stop"])

    meta = Meta()
    original = LeRobotDatasetMetadata.get_task_index
    with lerobot_patches.memoised_task_index():
        lookups = [LeRobotDatasetMetadata.get_task_index(meta, "stop") for _ in range(50)]
        assert lookups == [1] * 50
        assert Meta.reads <= 2  # LeRobot's own lookup reads the table twice a call: 100 reads
        assert LeRobotDatasetMetadata.get_task_index(meta, "new") is None  # not registered: not memoised
    assert LeRobotDatasetMetadata.get_task_index is original


def test_the_streaming_encoder_gets_the_exact_uint8_statistics():
    from lerobot.datasets import compute_stats

    original = compute_stats.RunningQuantileStats
    frame = np.random.default_rng(0).integers(0, 256, (64, 3), dtype=np.uint8)
    with lerobot_patches.exact_uint8_image_stats():
        stats = compute_stats.RunningQuantileStats()  # as the encoder thread makes it
        stats.update(frame)
        stats.update(frame)
        assert isinstance(stats, original) and stats._counts is not None  # the bincount path ran
        assert stats.get_statistics()["count"][0] == 128
    assert compute_stats.RunningQuantileStats is original


# --- mcap-ros2-support (the simulator's recorder) -------------------------------------------------


def test_float64_arrays_are_packed_at_once_with_the_same_bytes():
    from mcap_ros2 import _dynamic
    from mcap_ros2._dynamic import serialize_dynamic

    from lspe_offline.bags.messages import DEFINITIONS
    from lspe_offline.sim.recorder import _odometry, bulk_float64_arrays

    odom_type = "nav_msgs/msg/Odometry"
    encode = serialize_dynamic(odom_type, DEFINITIONS[odom_type])[odom_type]
    msg = _odometry(1_717_200_000_123_456_789, np.array([1.5, -2.25, 0.3]), (0.5, -0.1))
    msg["pose"]["covariance"] = [0.01 * i for i in range(36)]
    original, coerce = _dynamic.ARRAY_WRITERS["float64"], _dynamic._coerce_values
    reference = encode(msg)
    with bulk_float64_arrays():
        assert _dynamic.ARRAY_WRITERS["float64"] is not original
        assert _dynamic._coerce_values is not coerce
        assert encode(msg) == reference
    assert _dynamic.ARRAY_WRITERS["float64"] is original and _dynamic._coerce_values is coerce


def test_the_reader_byte_position_it_reads_privately_counts_bytes(tmp_path):
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    path = tmp_path / "one.mcap"
    with open(path, "wb") as fh:
        writer = Writer(fh)
        writer.start()
        channel = writer.register_channel("/t", "json", writer.register_schema("s", "jsonschema", b"{}"))
        writer.add_message(channel, log_time=1, data=b"{}", publish_time=1)
        writer.finish()
    reader = StreamReader(io.BytesIO(path.read_bytes()))
    positions = [reader._stream.count for _ in reader.records]  # after each record: where it ends
    assert positions == sorted(positions) and positions[-1] == path.stat().st_size - len(MCAP_MAGIC)


# --- MiniWorld (the simulator's renderer) ---------------------------------------------------------


def test_the_layout_world_renders_through_its_own_hooks():
    from miniworld.opengl import Texture

    from lspe_offline.sim.layout import generate_layout
    from lspe_offline.sim.world import ByteFrameBuffer, LayoutWorld, _GLTexture

    world = LayoutWorld(generate_layout("easy", 0), 32, 24)
    try:
        assert world.patched
        assert isinstance(world.obs_fb, ByteFrameBuffer)
        assert world._list_id > 0  # its own display list, not MiniWorld's shared list 1
        assert any(isinstance(t.tex, _GLTexture) for t in Texture.tex_cache.values())  # OpenCV-decoded
        image = world.render_at(np.array([*world.layout.start]))
        assert image.shape == (24, 32, 3) and image.dtype == np.uint8 and image.std() > 0
    finally:
        world.close()
