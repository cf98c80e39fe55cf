"""A topic map's ``pose`` role (a SLAM pose) replaces the odometry's pose; the ``truth`` role rides along."""

from __future__ import annotations

import numpy as np
import yaml

from lspe_offline.bags.topics import DEFAULT_TOPIC_MAP, TRUTH
from lspe_offline.data.convert import ConvertConfig
from lspe_offline.data.sources import open_training_data


def test_a_pose_topic_named_in_the_topic_map_is_the_datasets_pose(tmp_path):
    from lspe_offline.sim import SimConfig, simulate

    bag = tmp_path / "go2.mcap"
    simulate(SimConfig(runs=2, layouts=1, max_run_seconds=6, starts="anywhere", odometry="go2",
                       odometry_origin="run", out=bag, image_width=32, image_height=32, seed=2),
             progress=False)
    plain = open_training_data(bag, tmp_path / "cache", ConvertConfig(image_size=32))
    # The odometry restarts per run and drifts: it is not the truth beside it.
    assert np.abs(plain.pose[:, :2] - plain.truth_pose[:, :2]).max() > 1.0
    # A localisation topic (here the simulator's own truth stands in for slam_toolbox's /pose) named as
    # the pose source: the dataset's pose is that topic's, the body velocity still the odometry's.
    topic_map = yaml.safe_load(DEFAULT_TOPIC_MAP.read_text()) | {"pose": [TRUTH]}
    path = tmp_path / "slam.yaml"
    path.write_text(yaml.safe_dump(topic_map))
    slam = open_training_data(bag, tmp_path / "cache-slam", ConvertConfig(image_size=32, topic_map=path))
    assert len(slam.pose) == len(plain.pose)
    assert np.allclose(slam.pose, plain.truth_pose, atol=1e-5)
    assert np.array_equal(slam.state, plain.state)
