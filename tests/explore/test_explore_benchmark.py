"""The exploration benchmark (issue #24) at a tiny size: what each row is trained on, and resuming."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lspe_offline.checkpoint import read_json
from lspe_offline.errors import LspeError
from lspe_offline.explore_benchmark import ExploreBenchConfig, check, jobs_of, run_explore_benchmark, truth_xy

TINY = dict(protocol="target", learner="graph", odometry="go2", odometry_origin="run", levels=["easy"], seeds=[0],
            drivers=["erf", "random", "erf-map"], first_drivers=1, operator_runs=2, runs=4, max_run_seconds=10.0,
            image_size=32, explore_run_seconds=5.0, step_minutes=0.1, pretrain_steps=10, bonus_steps=5,
            policy_steps=10, eval_episodes=2, eval_max_steps=40, num_envs=2, workers=1, threads=1,
            progress=False)


def done_records(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): read_json(p)["finished"] + read_json(p)["fingerprint"]
            for p in root.rglob("done.json")}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    cfg = ExploreBenchConfig(**TINY, out=tmp_path_factory.mktemp("explore-bench"))
    return cfg, run_explore_benchmark(cfg, "test")


def test_rows_are_trained_on_the_short_recording_plus_the_explored_minutes(bench):
    cfg, result = bench
    rows = {r["row"]: r for r in result["rows"]}
    assert set(rows) == {"operator-short", "operator-long", "explore:erf", "explore:random", "explore:erf-map",
                         "scripted:greedy"}
    base = Path(cfg.out) / "easy" / "seed-0"
    short_xy = truth_xy(base / "operator-short" / "sim" / "bags")
    long_xy = truth_xy(base / "operator-long" / "sim" / "bags")
    # The short recording is the long one's first runs.
    assert len(short_xy) < len(long_xy) and (short_xy == long_xy[:len(short_xy)]).all()
    for driver in cfg.drivers:
        row = rows[f"explore:{driver}"]
        # Explored for as long as the long recording drove beyond the short one (to a control step).
        gap = rows["operator-long"]["driving_minutes"] - rows["operator-short"]["driving_minutes"]
        assert row["explored_minutes"] == pytest.approx(gap, abs=0.1 / 60 + 1e-9)
        explored = truth_xy(base / f"explore-{driver}" / "explore" / "bags")
        dataset = truth_xy(base / f"explore-{driver}" / "sim" / "bags")
        assert len(dataset) == len(short_xy) + len(explored)
        ledger = json.loads((base / f"explore-{driver}" / "explore" / "bags" / "explore.json").read_text())
        assert ledger["runs"][0]["driver"] == driver
        # A map driver's ledger counts its travels by how they ended; the others have none.
        assert all(("travels" in r) == (driver == "erf-map") for r in ledger["runs"]), ledger["runs"]
        if driver == "erf-map":
            kinds = {"arrived", "blocked", "timed out", "again"}
            assert all(set(r["travels"]) == kinds for r in ledger["runs"])
        curve = row["coverage_curve"]["share"]
        assert all(b >= a for a, b in zip(curve, curve[1:])) and curve[-1] > 0
    # Every row is evaluated on the same pairs: those drawn against the long recording.
    pairs = {name: read_json(Path(r["evaluation"]) / "metrics.json")["pairs"] for name, r in rows.items()
             if "evaluation" in r}
    assert len(pairs) == 5 and all(p == pairs["operator-long"] for p in pairs.values())
    assert (Path(cfg.out) / "results.md").is_file() and (Path(cfg.out) / "coverage-easy.png").is_file()


def test_a_rerun_reuses_every_finished_step(bench):
    cfg, result = bench
    before = done_records(Path(cfg.out))
    again = run_explore_benchmark(cfg, "test")
    assert done_records(Path(cfg.out)) == before
    assert sorted(r["row"] for r in again["rows"]) == sorted(r["row"] for r in result["rows"])


def test_phases_and_bad_fields():
    cfg = ExploreBenchConfig(**TINY | {"levels": ["hard", "easy"], "seeds": [0, 1],
                                       "drivers": ["erf", "random", "icm"]})
    assert jobs_of(cfg) == [("hard", 0, 0), ("hard", 1, 0), ("hard", 0, 1), ("hard", 1, 1),
                            ("easy", 0, 0), ("easy", 1, 0), ("easy", 0, 1), ("easy", 1, 1)]
    for bad, field in (({"drivers": ["erf", "walk"]}, "drivers"), ({"operator_runs": 4}, "operator_runs"),
                       ({"protocol": "heldout"}, "protocol")):
        with pytest.raises(LspeError, match=field):
            check(ExploreBenchConfig(**TINY | bad))


def test_results_read_seeds_that_explored_for_different_minutes_at_their_common_marks(tmp_path):
    # Each seed explores for as long as its own operator drove beyond the short recording, so the
    # seeds' coverage curves end at different minutes; the table and the plot read them where all were.
    from lspe_offline.explore_benchmark import write_results

    cfg = ExploreBenchConfig(**TINY | {"levels": ["hard"], "seeds": [0, 1]}, out=tmp_path)
    rows = []
    for seed, minutes in ((0, [1.0, 2.0, 2.6]), (1, [1.0, 1.8])):
        for driver, base in (("erf", 0.2), ("random", 0.1)):
            share = [base * m for m in minutes]
            rows.append({"row": f"explore:{driver}", "driver": driver, "level": "hard", "seed": seed,
                         "summary": {"success_rate": 0.5}, "coverage_curve": {"minutes": minutes, "share": share}})
    paths = write_results(cfg, rows, 60.0, {"command": "test"})
    text = paths["markdown"].read_text()
    table = text.split("by robot minutes")[1]
    assert "| driver | 1 min |\n" in table  # 1.8, 2 and 2.6 min are not every seed's
    assert "| erf | 20.0 ± 0.0 (2) |" in table and "| random | 10.0 ± 0.0 (2) |" in table
    assert paths["coverage_hard"].stat().st_size > 0
    # At that mark the ERF's 20 % against the random walk's 10 % (no spread): ahead by more than it.
    assert "| random | 20.0 | 10.0 | +10.0 | 0.0 | +10.0 ± 0.0 (2) | yes |" in table


def test_the_erf_is_ahead_only_by_more_than_the_spread_over_seeds():
    from lspe_offline.explore_benchmark import coverage_gaps

    def rows(erf: list[float], other: list[float]) -> list[dict]:
        return [{"row": f"explore:{d}", "level": "hard", "seed": s,
                 "coverage_curve": {"minutes": [1.0, 2.0], "share": [v / 2, v]}}
                for d, vals in (("erf", erf), ("icm", other)) for s, v in enumerate(vals)]

    near = coverage_gaps(rows([0.30, 0.20, 0.25], [0.22, 0.24, 0.20]), "hard", ["erf", "icm"])[0]
    assert near["minutes"] == 2.0 and round(near["gap"], 6) == 3.0 and not near["ahead"]  # 3 points < 5 std
    far = coverage_gaps(rows([0.30, 0.28, 0.29], [0.20, 0.21, 0.19]), "hard", ["erf", "icm"])[0]
    assert far["ahead"] and round(far["paired"], 6) == 9.0


def test_dataset_coverage_counts_no_floor_between_one_run_and_the_next(monkeypatch):
    # Two runs in one bag, 6 m apart: the line from the first's end to the second's start is a
    # set-down, not driving, and the cells along it are not covered.
    import numpy as np

    from lspe_offline.evaluation.metrics import CoverageGrid
    from lspe_offline import explore_benchmark as benchmark

    grid = CoverageGrid((0.0, 0.0), 0.5, np.ones((2, 16), dtype=bool))
    runs = np.concatenate([np.stack([np.linspace(0.1, 1.0, 10), np.full(10, 0.2)], 1),
                           np.stack([np.linspace(7.0, 7.9, 10), np.full(10, 0.2)], 1)])
    monkeypatch.setattr(benchmark, "truth_xy", lambda bags: runs)
    assert [len(p) for p in benchmark.driven_paths(runs)] == [10, 10]
    assert benchmark.dataset_coverage(grid, Path("bags")) == 5 / 32  # cells 0-2 and 14-15 of row 0


def test_pairs_near_counts_the_pairs_whose_start_and_goal_the_dataset_drove_by(tmp_path):
    import importlib.util
    import json

    import numpy as np

    spec = importlib.util.spec_from_file_location("explore_paths", Path(__file__).parents[2] / "bench" / "explore_paths.py")
    explore_paths = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(explore_paths)
    path = np.stack([np.linspace(0.0, 5.0, 51), np.zeros(51)], 1)  # along y = 0, x from 0 to 5 m
    pairs = [{"start": [0.5, 0.5, 0.0], "goal": [4.0, -0.5]},   # both within 1 m
             {"start": [0.5, 0.5, 0.0], "goal": [4.0, 3.0]},    # the goal 3 m off
             {"start": [7.0, 0.0, 0.0], "goal": [2.0, 0.0]},    # the start 2 m beyond the end
             {"start": [2.0, 0.9, 0.0], "goal": [5.5, 0.0]}]    # both within 1 m
    episodes = [{"success": s} for s in (True, True, False, False)]
    (tmp_path / "metrics.json").write_text(json.dumps({"pairs": pairs, "episodes": episodes}))
    assert explore_paths.pairs_near([path[:20], path[20:]], tmp_path / "metrics.json") == (4, 2, 1)


def test_success_gaps_are_paired_over_the_seeds_that_hold_every_row():
    import numpy as np

    from lspe_offline.explore_benchmark import success_gaps

    rates = {"operator-short": [0.20, 0.40, 0.30], "operator-long": [0.80, 0.90, 0.70],
             "explore:erf-tour": [0.50, 0.60]}  # seed 2 not explored yet
    rows = [{"row": name, "level": "hard", "seed": s, "summary": {"success_rate": v}}
            for name, vals in rates.items() for s, v in enumerate(vals)]
    (g,) = success_gaps(rows + [{**rows[0], "level": "medium"}], "hard", ["erf-tour", "random"])
    assert g["driver"] == "erf-tour" and g["seeds"] == 2
    assert round(g["short"], 6) == 25.0 and round(g["short_std"], 6) == round(np.std([30, 20], ddof=1), 6)
    assert round(g["long"], 6) == -30.0


def test_rounds_explore_on_with_the_policy_trained_on_the_round_before(tmp_path):
    """explore_rounds 2: round 1 records half the minutes with the short recording's policy, goes
    through the pipeline, and round 2 appends the rest to those very bags with round 1's checkpoint and
    policy; the row is trained on the short recording plus both rounds."""
    from lspe_offline.config import load_yaml

    cfg = ExploreBenchConfig(**TINY | {"drivers": ["erf-map"], "first_drivers": 1, "explore_rounds": 2},
                             out=tmp_path)
    rows = {r["row"]: r for r in run_explore_benchmark(cfg, "test")["rows"]}
    base = tmp_path / "easy" / "seed-0"
    row, first = rows["explore:erf-map"], base / "explore-erf-map" / "round-1"
    gap = rows["operator-long"]["driving_minutes"] - rows["operator-short"]["driving_minutes"]
    assert row["rounds"] == 2 and row["explored_minutes"] == pytest.approx(gap, abs=0.1 / 60 + 1e-9)
    one = sorted((first / "explore" / "bags").glob("run_*.mcap"))
    both = sorted((base / "explore-erf-map" / "explore" / "bags").glob("run_*.mcap"))
    assert 0 < len(one) < len(both)
    assert [p.stat().st_ino for p in one] == [p.stat().st_ino for p in both[:len(one)]]  # the same bags
    assert read_json(first / "explore" / "done.json")["robot_minutes"] == pytest.approx(gap / 2, abs=0.1)
    # Round 1 explored with the short recording's policy; round 2 with round 1's policy and checkpoint.
    said = load_yaml(base / "explore-erf-map" / "explore" / "bags" / "config.yaml")
    assert Path(said["policy"]) == first / "lspe" / "train" / "policy"
    assert Path(said["checkpoint"]) == first / "pretrain-lspe"
    assert "operator-short" in load_yaml(first / "explore" / "bags" / "config.yaml")["policy"]
    assert (first / "lspe" / "evaluate" / "metrics.json").is_file()
    dataset = truth_xy(base / "explore-erf-map" / "sim" / "bags")
    assert len(dataset) == len(truth_xy(base / "operator-short" / "sim" / "bags")) + len(
        truth_xy(base / "explore-erf-map" / "explore" / "bags"))
    curve = row["coverage_curve"]["share"]
    assert all(b >= a for a, b in zip(curve, curve[1:])) and curve[-1] > 0
    with pytest.raises(LspeError, match="explore_rounds"):
        check(ExploreBenchConfig(**TINY | {"explore_rounds": 0}))
