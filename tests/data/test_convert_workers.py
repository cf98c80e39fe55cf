"""``convert --workers N``: shards of the bags on datatrove, merged by LeRobot, equal to one process.

Four synthetic bags (:func:`test_convert.write_bag`) that cover the goal sources (topic, marker,
hindsight), a reward at the goal with the episode cut there, a corrupt JPEG and a task order that
differs between the shards (so the merge must remap task indices), converted once in one process and
once in 2 shards on 2 workers (module fixture). The merged dataset must equal the one-process one:
every parquet column, the tasks, the decoded video frames (the videos are stream-copied, so exactly),
the per-episode metadata and statistics; the dataset statistics to float rounding (rtol 1e-12: one
process folds its episodes' statistics, the merge folds the shards'), but LeRobot's index columns,
within :data:`INDEX_TOLERANCE`. Then: a rerun with the staging
kept converts only the shards not finished, a bad bag fails its shard in one line and leaves no --out,
and the cluster executors are constructed with the right tasks (Slurm with sbatch faked: no cluster
here; Ray only if installed).
"""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from test_convert import IMG, write_bag

from lspe_offline.bags.topics import CAMERA_RAW
from lspe_offline.data import features as F
from lspe_offline.data.convert import REPORT_FILE, ConvertConfig, convert
from lspe_offline.data.shards import completion, shard_name, shard_slices
from lspe_offline.errors import LspeError


def cfg(**kw) -> ConvertConfig:
    return ConvertConfig(image_size=IMG, progress=False, **kw)


def write_bags(folder: Path) -> list[Path]:
    """4 bags: topic goals; marker goals reached at step 20; hindsight (gap split, default task);
    topic goals with a corrupt JPEG. Shard 2 (bags 3, 4) meets its tasks in another order than the
    dataset does."""
    folder.mkdir(parents=True, exist_ok=True)
    kinds = [{}, {"goal_topic": False, "goal_step": 20}, {"markers": False, "goal_topic": False},
             {"corrupt": (7,)}]
    bags = []
    for i, kw in enumerate(kinds):
        bag = folder / f"bag{i}.mcap"
        write_bag(bag, runs=2, steps=30 + 5 * i, seed=i, **kw)
        bags.append(bag)
    return bags


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    root = tmp_path_factory.mktemp("workers")
    bags = write_bags(root / "bags")
    one = convert(bags, root / "one", cfg())
    two = convert(bags, root / "two", cfg(workers=2))
    return {"bags": bags, "root": root, "one": one, "two": two}


def load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/test", root=root, video_backend="pyav")


def episodes_table(root: Path) -> list[dict]:
    rows = [row for path in sorted((root / "meta" / "episodes").glob("*/*.parquet"))
            for row in pq.read_table(path).to_pylist()]
    return sorted(rows, key=lambda row: row["episode_index"])


def test_shard_slices_are_contiguous_ordered_and_even() -> None:
    assert shard_slices([1, 1, 1, 1], 2) == [(0, 2), (2, 4)]
    assert shard_slices([10, 1, 1, 1], 2) == [(0, 1), (1, 4)]
    assert shard_slices([1, 1], 5) == [(0, 1), (1, 2)]
    for sizes, n in (([3, 1, 4, 1, 5, 9, 2, 6], 3), ([1] * 7, 7), ([0, 0, 5], 2)):
        slices = shard_slices(sizes, n)
        assert len(slices) == min(n, len(sizes)) and slices[0][0] == 0 and slices[-1][1] == len(sizes)
        assert all(lo < hi for lo, hi in slices) and all(a[1] == b[0] for a, b in itertools.pairwise(slices))


def test_two_workers_give_the_one_process_dataset(converted) -> None:
    one, two = load(converted["root"] / "one"), load(converted["root"] / "two")
    assert (one.num_episodes, one.num_frames) == (two.num_episodes, two.num_frames)
    assert one.num_episodes == 8 and two.meta.total_tasks == 3
    a, b = one.hf_dataset.with_format("numpy"), two.hf_dataset.with_format("numpy")
    assert a.column_names == b.column_names
    for column in a.column_names:  # actions, rewards, states, goals, poses, done, indices, tasks
        np.testing.assert_array_equal(np.asarray(a[column]), np.asarray(b[column]), err_msg=column)
    assert np.asarray(a[F.REWARD]).sum() > 0  # the marker goals are reached: a reward to compare
    assert list(one.meta.tasks.index) == list(two.meta.tasks.index)
    for i in range(one.num_frames):  # AV1 stream-copied by the merge: the same decoded frames
        np.testing.assert_array_equal(one[i][F.IMAGE].numpy(), two[i][F.IMAGE].numpy(), err_msg=f"{i}")
    rows_one, rows_two = episodes_table(one.root), episodes_table(two.root)
    for ra, rb in zip(rows_one, rows_two, strict=True):
        for key in ra:
            feature = key.split("/")[1] if key.startswith("stats/") else ""
            if key.startswith("videos/") and key.endswith("_timestamp"):
                assert ra[key] == pytest.approx(rb[key], abs=1e-6), key
            elif feature in INDEX_TOLERANCE:
                np.testing.assert_allclose(rb[key], ra[key], **INDEX_TOLERANCE[feature], err_msg=key)
            elif not key.startswith(("meta/episodes/", "data/", "videos/")):  # file layout may differ
                assert ra[key] == rb[key], key  # lengths, tasks, ranges, the recorded features' stats
    assert json.loads((one.root / "meta/info.json").read_text()) == \
        json.loads((two.root / "meta/info.json").read_text())


#: How far the statistics of LeRobot's index columns may differ (measured: index quantiles 7e-5 relative,
#: the others 4e-14 absolute). One process computes an episode's index quantiles by LeRobot's histogram
#: on the dataset's numbering, a shard on its own, shifted by the merge (the histogram is not
#: shift-invariant); the merge recomputes task_index's with np.quantile after remapping the tasks.
INDEX_TOLERANCE = {"index": {"rtol": 1e-4, "atol": 0}, "episode_index": {"rtol": 0, "atol": 1e-12},
                   "task_index": {"rtol": 0, "atol": 1e-12}}


def test_dataset_statistics_agree_to_rounding(converted) -> None:
    from lerobot.datasets.io_utils import load_stats

    one, two = load_stats(converted["root"] / "one"), load_stats(converted["root"] / "two")
    assert sorted(one) == sorted(two)
    for feature in one:
        assert sorted(one[feature]) == sorted(two[feature])
        for stat in one[feature]:
            tolerance = INDEX_TOLERANCE.get(feature, {"rtol": 1e-12, "atol": 1e-15})  # measured 5e-16
            np.testing.assert_allclose(two[feature][stat], one[feature][stat], **tolerance,
                                       err_msg=f"{feature}/{stat}")


def test_the_report_is_the_one_process_report(converted) -> None:
    one, two = converted["one"].to_dict(), converted["two"].to_dict()
    assert one["corrupt_images"] == 1 and one["episode_summaries"][2]["goal_source"] == "marker"
    assert {s["goal_source"] for s in one["episode_summaries"]} == {"topic", "marker", "hindsight"}
    for key in one:
        if key == "mean_align_error_ms":
            assert two[key] == pytest.approx(one[key], rel=1e-12)
        elif key not in ("out", "seconds"):
            assert two[key] == one[key], key
    saved = json.loads((converted["root"] / "two" / REPORT_FILE).read_text())
    assert saved["config"]["workers"] == 2 and saved["episodes"] == 8
    assert not (converted["root"] / ".two.staging").exists()  # removed after the merge


def test_rerun_with_the_staging_kept_converts_only_unfinished_shards(converted, tmp_path) -> None:
    bags = [Path(shutil.copy(bag, tmp_path / bag.name)) for bag in converted["bags"]]
    out, staging = tmp_path / "ds", tmp_path / "staging"
    convert(bags, out, cfg(workers=2, staging=staging, keep_staging=True))
    logs = staging / "datatrove"
    assert completion(logs, 0).is_file() and completion(logs, 1).is_file()
    kept = (staging / shard_name(0) / "meta" / "info.json").stat().st_mtime_ns
    completion(logs, 1).unlink()  # as if shard 2 had not finished
    report = convert(bags, out, cfg(workers=2, staging=staging, keep_staging=True, overwrite=True))
    assert (staging / shard_name(0) / "meta" / "info.json").stat().st_mtime_ns == kept  # skipped
    assert completion(logs, 1).is_file() and report.episodes == 8
    np.testing.assert_array_equal(np.asarray(load(out).hf_dataset.with_format("numpy")[F.ACTION]),
                                  np.asarray(load(converted["root"] / "one").hf_dataset
                                             .with_format("numpy")[F.ACTION]))
    # A bag that changed since its shard was converted: that shard is converted again.
    write_bag(bags[0], runs=2, steps=30, seed=0)  # same content, a new file (mtime)
    convert(bags, out, cfg(workers=2, staging=staging, overwrite=True))
    assert not staging.exists()  # merged without --keep-staging: removed


def test_a_shard_of_no_episode_is_left_out_as_one_process_skips_its_bag(tmp_path) -> None:
    good, short = tmp_path / "good.mcap", tmp_path / "short.mcap"
    write_bag(good, runs=2, steps=30)
    write_bag(short, runs=1, steps=3, seed=1)  # 3 frames: under min_episode_frames
    one = convert([good, short], tmp_path / "one", cfg(min_episode_frames=5))
    two = convert([good, short], tmp_path / "two", cfg(min_episode_frames=5, workers=2))
    assert (two.episodes, two.episodes_skipped, two.frames_dropped) == (one.episodes, 1, one.frames_dropped)
    assert load(tmp_path / "two").num_frames == load(tmp_path / "one").num_frames == one.frames
    with pytest.raises(LspeError, match="no episode with at least 5 aligned frames"):
        convert([short, short], tmp_path / "none", cfg(min_episode_frames=5, workers=2))
    assert not (tmp_path / "none").exists()


def write_bad_raw_bag(path: Path) -> None:
    """A raw-image bag whose camera says an encoding convert cannot read (32FC1)."""
    import test_convert

    class Writer(test_convert.BagWriter):
        def write(self, topic, msgtype, msg, log_time):
            if topic == CAMERA_RAW:
                msg = {**msg, "encoding": "32FC1"}
            return super().write(topic, msgtype, msg, log_time)

    original = test_convert.BagWriter
    test_convert.BagWriter = Writer
    try:
        write_bag(path, runs=1, steps=20, raw=True)
    finally:
        test_convert.BagWriter = original


def test_a_bad_bag_fails_its_shard_in_one_line_and_leaves_no_output(converted, tmp_path, capsys) -> None:
    from lspe_offline_cli.main import main

    bad = tmp_path / "zz_bad.mcap"
    write_bad_raw_bag(bad)
    out = tmp_path / "ds"
    args = ["convert", *map(str, converted["bags"][:3]), str(bad), "--out", str(out), "--workers", "2",
            "--image-size", str(IMG), "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "zz_bad.mcap" in err[0] and "32FC1" in err[0] and "shard 2 of 2" in err[0]
    assert not out.exists()
    staging = tmp_path / ".ds.staging"
    assert (staging / "errors" / f"{shard_name(1)}.txt").is_file()  # the traceback, kept
    assert not completion(staging / "datatrove", 1).exists()
    # The bag mended, the rerun converts what is missing and merges.
    write_bag(bad, runs=1, steps=20, raw=True)
    assert main(args) == 0
    assert load(out).num_episodes == 7 and not staging.exists()


def test_a_foreign_staging_folder_is_refused(converted, tmp_path) -> None:
    staging = tmp_path / "mine"
    staging.mkdir()
    (staging / "notes.txt").write_text("keep me")
    with pytest.raises(LspeError, match="not a convert staging folder"):
        convert(converted["bags"], tmp_path / "ds", cfg(workers=2, staging=staging))
    assert (staging / "notes.txt").read_text() == "keep me" and not (tmp_path / "ds").exists()


def test_slurm_mode_submits_one_array_job_of_shards_and_a_merge_after_it(converted, tmp_path,
                                                                         monkeypatch) -> None:
    """No Slurm here: ``sbatch`` is faked at datatrove's launcher; the scripts it gets are checked."""
    from datatrove.executor import slurm

    submitted: list[tuple[str, tuple]] = []

    def fake_launch(script: str, job_id_retriever, *args) -> str:
        submitted.append((script, args))
        return str(100 + len(submitted))

    monkeypatch.setattr(slurm, "launch_slurm_job", fake_launch)
    monkeypatch.setattr("shutil.which", lambda name: f"/usr/bin/{name}")
    out = tmp_path / "ds"
    report = convert(converted["bags"], out, cfg(executor="slurm", slurm_partition="cpu",
                                                 slurm_time="01:30:00"))
    shards_script, merge_script = submitted[0][0], submitted[2][0]  # [1] is datatrove's stats merge
    assert "#SBATCH --partition=cpu" in shards_script and "#SBATCH --time=01:30:00" in shards_script
    assert "#SBATCH --array=0-3" in shards_script  # one shard per bag on a cluster
    assert "#SBATCH --array=0-0" in merge_script and "--dependency=afterok:101" in submitted[2][1]
    assert "101" in report.format() and not out.exists()
    staging = tmp_path / ".ds.staging"
    assert json.loads((staging / "datatrove" / "shards" / "ranks_to_run.json").read_text()) == [0, 1, 2, 3]
    with pytest.raises(LspeError, match="needs --slurm-partition"):
        convert(converted["bags"], tmp_path / "other", cfg(executor="slurm"))


def test_ray_mode_builds_a_ray_executor_or_says_what_is_missing(converted, tmp_path) -> None:
    import importlib.util

    from lspe_offline.data.shards import ConvertShard, MergeShards, executors

    c = cfg(executor="ray")
    step = ConvertShard([], [(0, 1), (1, 2)], c, None, tmp_path)
    merge = MergeShards([], 2, tmp_path, tmp_path / "ds", c)
    if importlib.util.find_spec("ray") is None:
        with pytest.raises(LspeError, match="needs the ray package"):
            executors(c, step, merge, 2, tmp_path / "logs")
        return
    run, after = executors(c, step, merge, 2, tmp_path / "logs")
    assert type(run).__name__ == "RayPipelineExecutor" and run.world_size == 2 and after is None
