"""The benchmark: step reuse, the Table 1 maths, and the smoke config end to end."""

from __future__ import annotations

import dataclasses
import json
import logging
import subprocess
import time
from pathlib import Path

import cv2
import pytest

from lspe_offline import benchmark, provenance
from lspe_offline.benchmark import (
    BenchmarkConfig,
    aggregate,
    check,
    markdown,
    picture_titles,
    run_benchmark,
)
from lspe_offline.config import from_dict, load_yaml
from lspe_offline.errors import LspeError
from lspe_offline.evaluation import plots
from lspe_offline.pipeline import DONE_JSON, METHODS, curve_steps, step

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "bench" / "configs" / "smoke.yaml"
TARGET = REPO / "bench" / "configs" / "target.yaml"
TARGET_EXACT = REPO / "bench" / "configs" / "target-exact.yaml"
TARGET_ALL_ROWS = REPO / "bench" / "configs" / "target-all-rows.yaml"
TARGET_SESSION = REPO / "bench" / "configs" / "target-session.yaml"
QUICK = REPO / "bench" / "configs" / "quick.yaml"
PAPER = REPO / "bench" / "configs" / "paper.yaml"


def test_a_finished_step_is_reused_and_a_changed_one_redone(tmp_path):
    calls = []

    def work(folder: Path):
        calls.append(folder)
        (folder / "made.txt").write_text("x")
        return {"answer": 42}

    first = step(tmp_path / "s", "demo", {"a": 1}, work)
    again = step(tmp_path / "s", "demo", {"a": 1}, work)
    assert len(calls) == 1 and again["fingerprint"] == first["fingerprint"] and again["answer"] == 42
    step(tmp_path / "s", "demo", {"a": 2}, work)
    assert len(calls) == 2


def test_an_interrupted_step_leaves_no_marker_and_is_cleared_unless_resumable(tmp_path):
    def crash(folder: Path):
        (folder / "partial.txt").write_text("half")
        raise RuntimeError("power cut")

    with pytest.raises(RuntimeError):
        step(tmp_path / "s", "demo", {"a": 1}, crash)
    assert not (tmp_path / "s" / DONE_JSON).exists()
    seen = []
    step(tmp_path / "s", "demo", {"a": 1}, lambda f: seen.append((f / "partial.txt").exists()),
         keep_partial=True)
    assert seen == [True]  # same settings: the step may resume from what it left
    with pytest.raises(RuntimeError):
        step(tmp_path / "t", "demo", {"a": 1}, crash)
    step(tmp_path / "t", "demo", {"a": 9}, lambda f: seen.append((f / "partial.txt").exists()),
         keep_partial=True)
    assert seen[-1] is False  # other settings: the leftover is not trusted


def test_curve_steps_end_at_the_total():
    assert curve_steps(1000, 4) == [250, 500, 750, 1000]
    assert curve_steps(1000, 1) == [1000]
    assert curve_steps(3, 10) == [1, 2, 3]


def test_table_is_mean_and_sample_std_over_seeds():
    cfg = BenchmarkConfig(levels=["easy"], seeds=[0, 1], methods=["lspe", "rnd"], references=[])
    runs = [
        {"row": "lspe", "level": "easy", "seed": 0,
         "summary": {"success_rate": 1.0, "spl": 0.8, "coverage": 0.1},
         "curve": [{"step": 10, "success_rate": 0.5}, {"step": 20, "success_rate": 1.0}]},
        {"row": "lspe", "level": "easy", "seed": 1,
         "summary": {"success_rate": 0.5, "spl": 0.4, "coverage": 0.3},
         "curve": [{"step": 10, "success_rate": 0.0}, {"step": 20, "success_rate": 0.5}]},
        {"row": "rnd", "level": "easy", "seed": 0,
         "summary": {"success_rate": 0.0, "spl": 0.0, "coverage": 0.2},
         "curve": [], "train_layouts": {"success_rate": 0.25}},
    ]
    agg = aggregate(cfg, runs)
    made = provenance.collect("lspe-offline benchmark --config x.yaml")
    mean, std, n = agg["table"]["lspe"]["easy"]["success_rate"]
    assert (mean, n) == (0.75, 2) and std == pytest.approx(0.35355, abs=1e-4)
    assert agg["table"]["rnd"]["easy"]["success_rate"] == (0.0, 0.0, 1)
    assert agg["curves"]["easy"]["LSPE"] == [(10, 0.25, pytest.approx(0.35355, abs=1e-4)),
                                             (20, 0.75, pytest.approx(0.35355, abs=1e-4))]
    text = markdown(cfg, agg, 60.0, made)
    # RND was measured on one of the two seeds so far: the table says so.
    assert "| LSPE | 75.0 ± 35.4 |" in text and "| RND | 0.0 ± 0.0 (1 seed) |" in text
    assert "lspe-offline benchmark --config x.yaml" in text
    # The training-layout sanity row appears where it was measured, n/a where not.
    assert agg["train_layouts"]["rnd"]["easy"] == (0.25, 0.0, 1)
    assert agg["train_layouts"]["lspe"]["easy"][2] == 0
    sanity = text[text.index("## Success in the training layouts"):]
    assert "| RND | 25.0 ± 0.0 |" in sanity and "| LSPE | n/a |" in sanity


def test_configs_in_the_repo_load_and_cover_the_comparison():
    paper_rows = {"lspe", "lspe_wo_erf", "lspe_w_msd", "rnd", "icm", "no_bonus"}
    for path in (SMOKE, PAPER, TARGET, TARGET_ALL_ROWS, TARGET_EXACT, TARGET_SESSION, QUICK):
        cfg = from_dict(BenchmarkConfig, load_yaml(path), source=str(path))
        check(cfg)
        assert paper_rows <= set(cfg.methods) or path in (QUICK, TARGET, TARGET_SESSION), path
    # The headline: the robot's own odometry, restarting at every run; the pose graph's map against
    # the raw odometry's, and the true pose as the diagnostic.
    target = from_dict(BenchmarkConfig, load_yaml(TARGET))
    assert (target.odometry, target.odometry_origin) == ("go2", "run")
    assert {"lspe", "lspe_raw_map", "priv_graph"} <= set(target.methods)
    assert target.protocol == "target" and target.eval_episodes >= 50 and len(target.seeds) >= 3
    assert "lspe" in target.extra_methods and len(target.seeds + target.extra_seeds) >= 5
    every = from_dict(BenchmarkConfig, load_yaml(TARGET_ALL_ROWS))
    assert set(every.methods) >= paper_rows | {"lspe_raw_map", "priv_graph"}
    assert (every.odometry, every.odometry_origin) == ("go2", "run")
    assert target.num_samples == 8 and target.ddim_steps == 10  # DESIGN.md's M and DDIM steps
    session = from_dict(BenchmarkConfig, load_yaml(TARGET_SESSION))
    assert (session.odometry, session.odometry_origin) == ("go2", "session")
    assert {"lspe", "lspe_raw_map", "priv_graph"} <= set(session.methods)
    exact = from_dict(BenchmarkConfig, load_yaml(TARGET_EXACT))
    # every row the exact numbers had: all but those added after them (the raw-odometry map, the
    # deployment-day rows and the pixel bank)
    later = {"lspe_raw_map", "pixel_bank"} | {n for n, m in METHODS.items() if m.deploy_day != "same"}
    assert set(exact.methods) == set(METHODS) - later
    assert (exact.odometry, exact.place_poses) == ("exact", "odometry")
    quick = from_dict(BenchmarkConfig, load_yaml(QUICK))
    assert {"lspe", "lspe_raw_map", "no_bonus", "gcbc"} <= set(quick.methods) and "greedy" in quick.references
    assert quick.levels == ["easy"] and len(quick.seeds) == 3 and quick.protocol == "target"
    assert (quick.odometry, quick.odometry_origin) == ("go2", "run")
    paper = from_dict(BenchmarkConfig, load_yaml(PAPER))
    assert len(paper.seeds) >= 3 and set(paper.levels) == {"easy", "medium", "hard"}
    with pytest.raises(LspeError, match="methods"):
        check(BenchmarkConfig(methods=["lspe", "noisynet"]))
    with pytest.raises(LspeError, match="repeated seed"):
        check(BenchmarkConfig(seeds=[0, 1], extra_seeds=[1, 2]))
    assert set(every.extra_methods) == {"lspe", "no_bonus"} and len(every.seeds + every.extra_seeds) >= 5


#: One hash over every method's evaluate-step fingerprint of smoke.yaml and target-exact.yaml (first level,
#: seed 0) as the benchmark in bench/results/target-recover-2026-12-15 made them (the graph rows' keys
#: gained ``recover`` there; the flat, GCBC and privileged flat rows kept 2e7ebbc's). Each chains the
#: keys of the steps before it (simulate, convert, pretrain, relabel, train-policy), so a changed step
#: key, which would redo a benchmark's finished steps, fails here.
#: smoke.yaml's changed when the graph learner's places moved onto the pose graph's map (it has no
#: finished results to keep); target-exact.yaml's are still those of target-recover-2026-12-15.
FINISHED_STEP_KEYS = {SMOKE: "da5268f20e518875", TARGET_EXACT: "d6dd1ed20c87790e"}


def test_step_keys_are_those_finished_benchmarks_were_made_with(monkeypatch):
    from lspe_offline import pipeline

    made = {}

    def no_work(folder, name, key, work, keep_partial=False):
        made[name] = pipeline.fingerprint(key)
        return {"fingerprint": made[name], "seconds": 0.0, "summary": {}, "curve": [], "driving_minutes": 1.0}

    monkeypatch.setattr(pipeline, "step", no_work)
    scale = [f.name for f in dataclasses.fields(pipeline.ScaleConfig)]
    for path, expected in FINISHED_STEP_KEYS.items():
        bench = from_dict(BenchmarkConfig, load_yaml(path))
        sizes = {n: getattr(bench, n) for n in scale} | {"threads": 0}  # 0: torch's threads left as they are
        cfg = pipeline.PipelineConfig(**sizes, level=bench.levels[0], seed=0)
        pipeline.run_methods(cfg, bench.methods, Path("unused"))
        assert pipeline.fingerprint({m: made[f"evaluate {m}"] for m in bench.methods}) == expected, path


def test_the_tracker_settings_are_the_evaluations_not_the_trainings(monkeypatch):
    from lspe_offline import pipeline

    def keys(**tracker):
        made = {}

        def no_work(folder, name, key, work, keep_partial=False):
            made[name] = (pipeline.fingerprint(key), key)
            return {"fingerprint": made[name][0], "seconds": 0.0, "summary": {}, "curve": [],
                    "driving_minutes": 1.0}

        monkeypatch.setattr(pipeline, "step", no_work)
        bench = from_dict(BenchmarkConfig, load_yaml(SMOKE))
        sizes = {f.name: getattr(bench, f.name) for f in dataclasses.fields(pipeline.ScaleConfig)}
        cfg = pipeline.PipelineConfig(**sizes | {"threads": 0} | tracker, level=bench.levels[0], seed=0)
        pipeline.run_methods(cfg, ["lspe"], Path("unused"))
        return made

    plain, window = keys(), keys(track_window=240, track_votes=2, track_gain=0.1)
    # One trained policy serves both: only its evaluation is done again, with the window.
    assert plain["train-policy lspe"] == window["train-policy lspe"]
    assert plain["evaluate lspe"][0] != window["evaluate lspe"][0]
    assert "tracker" not in plain["evaluate lspe"][1]["evaluate"]  # the defaults: keys made before hold
    assert window["evaluate lspe"][1]["evaluate"]["tracker"] == {"window": 240, "votes": 2, "gain": 0.1}


@pytest.mark.slow
def test_smoke_benchmark_writes_all_four_artifacts_and_resumes(tmp_path):
    data = load_yaml(SMOKE) | {"out": str(tmp_path / "bench"), "progress": False}
    cfg = from_dict(BenchmarkConfig, data)
    result = run_benchmark(cfg)
    paths = result["paths"]
    for name in ("results", "markdown", "bars", "learning_curve", "paths_easy"):
        assert paths[name].is_file(), name
    for name in ("bars", "learning_curve", "paths_easy"):
        assert cv2.imread(str(paths[name])) is not None
    # One recorded budget (data_minutes: [0.5]) is one point per curve: nothing to draw.
    assert "data_curve" not in paths and not (tmp_path / "bench" / "data_curve.png").exists()
    results = json.loads(paths["results"].read_text())
    assert results["config"]["protocol"] == "target"
    rows = {r["row"] for r in results["runs"]}
    assert set(cfg.methods) <= rows and "scripted:oracle" in rows
    data_rows = len(cfg.data_minutes) * len(cfg.data_methods)
    assert len(results["runs"]) == len(cfg.seeds) * (len(cfg.methods) + len(cfg.references) + data_rows)
    # Target protocol: every row is measured on the same new pairs in the recorded building.
    for run in results["runs"]:
        if run["row"] in METHODS:
            metrics = json.loads((Path(run["evaluation"]) / "metrics.json").read_text())
            assert metrics["protocol"] == "target" and len(metrics["pairs"]) == cfg.eval_episodes
    learners = {r["row"]: r["learner"] for r in results["runs"] if r["row"] in METHODS}
    assert learners["lspe"] == "graph" and learners["lspe_flat"] == "iql" and learners["gcbc"] == "gcbc"
    assert all(len(r["curve"]) == cfg.curve_points for r in results["runs"] if r["row"] in METHODS)
    assert all(r["train_layouts"]["success_rate"] is not None for r in results["runs"] if r["row"] in METHODS)
    # The oracle on the same start/goal pairs is the plumbing's sanity check: it must succeed.
    assert results["table"]["scripted:oracle"]["easy"]["success_rate"]["mean"] == 1.0
    table = paths["markdown"].read_text()
    assert all(METHODS[m].label in table for m in cfg.methods)
    assert "## Success in the training layouts" in table
    assert "## Success by doors" in table and "## What the return is about" in table
    assert "## Success against recorded driving time" in table and "- No data_curve.png: one recorded" in table
    evaluation = Path(results["runs"][0]["evaluation"])
    assert (evaluation / "heatmap.png").is_file() and (evaluation / "metrics.json").is_file()

    # A second run finds every step done and only rewrites the summary artifacts.
    started = time.perf_counter()
    again = run_benchmark(cfg)
    assert time.perf_counter() - started < 60
    assert [r["summary"] for r in again["runs"]] == [r["summary"] for r in results["runs"]]


def test_benchmark_verb_names_a_bad_field(tmp_path, capsys):
    from lspe_offline_cli.main import main

    assert main(["benchmark", "--config", str(SMOKE), "--methods", "lspe,noisynet",
                 "--out", str(tmp_path)]) == 2
    assert "noisynet" in capsys.readouterr().err
    assert main(["run", "--method", "lspe", "--runs", "0", "--out", str(tmp_path / "r")]) == 2


# --- what a results file says about itself ---------------------------------------------------------


def made_up_rows(cfg: BenchmarkConfig, job: tuple) -> list[dict]:
    """A job's rows as :func:`lspe_offline.benchmark._job_rows` returns them, made up (no simulator, no
    training): a curve of ``curve_points`` points per method, a success of 1 for the references."""
    kind, level, seed, minutes = job
    methods = {"data": cfg.data_methods, "extra": cfg.extra_methods}.get(kind, cfg.methods)
    steps = curve_steps(cfg.policy_steps, cfg.curve_points)
    rows = []
    for k, name in enumerate(methods):
        rate = (seed + k + 1) / 10
        rows.append({"row": f"data:{minutes:g}:{name}" if kind == "data" else name, "level": level,
                     "seed": seed, "summary": {"success_rate": rate, "spl": rate / 2, "collision_rate": 0.0,
                                               "coverage": 0.1},
                     "curve": [] if kind == "data" else [{"step": n, "success_rate": rate * n / steps[-1]}
                                                         for n in steps],
                     "evaluation": None, "driving_minutes": minutes or 1.0})
    if kind == "main":
        rows += [{"row": f"scripted:{r}", "level": level, "seed": seed, "curve": [],
                  "summary": {"success_rate": 1.0, "spl": 1.0, "collision_rate": 0.0, "coverage": 0.1}}
                 for r in cfg.references]
    return rows


@pytest.fixture
def tiny_benchmark(tmp_path, monkeypatch):
    """``run(config, **fields)``: :func:`run_benchmark` on a bench config with made-up job rows
    (:func:`made_up_rows`), in one process; returns (its result, the title each picture was drawn
    with by file name)."""
    drawn: dict[str, str] = {}

    def recording(draw):
        def wrapper(table, path, *args, title="", **kwargs):
            drawn[Path(path).name] = title
            return draw(table, path, *args, title=title, **kwargs)
        return wrapper

    monkeypatch.setattr(benchmark, "_job_rows", made_up_rows)
    monkeypatch.setattr(plots, "bar_chart", recording(plots.bar_chart))
    monkeypatch.setattr(plots, "learning_curve", recording(plots.learning_curve))

    def run(config: Path, **fields):
        drawn.clear()
        data = load_yaml(config) | {"out": str(tmp_path / "bench"), "progress": False, "workers": 1} | fields
        return run_benchmark(from_dict(BenchmarkConfig, data), command="lspe-offline benchmark (test)"), drawn
    return run


def test_a_quick_config_run_names_its_protocol_and_draws_no_one_point_curve(tiny_benchmark):
    result, drawn = tiny_benchmark(QUICK)
    out = result["paths"]["results"].parent
    results = json.loads(result["paths"]["results"].read_text())
    text = result["paths"]["markdown"].read_text()
    # bars.png is drawn with the title results.json records, and it names the protocol.
    assert cv2.imread(str(out / "bars.png")) is not None
    titles = picture_titles(from_dict(BenchmarkConfig, load_yaml(QUICK)))
    assert drawn["bars.png"] == results["pictures"]["bars.png"] == titles["bars"]
    assert "target protocol: new start/goal pairs in the recorded building" in drawn["bars.png"]
    assert "held-out layouts" not in drawn["bars.png"]
    heading = next(line for line in text.splitlines() if line.startswith("# "))
    assert "target protocol" in heading
    # curve_points: 1 is one point per curve: no learning_curve.png, and results.md says why in a line.
    assert "learning_curve.png" not in drawn and not (out / "learning_curve.png").exists()
    assert "learning_curve" not in result["paths"]
    assert results["not_drawn"]["learning_curve.png"] in text
    assert [line for line in text.splitlines() if "learning_curve.png" in line] == [
        "- No learning_curve.png: one point per curve (curve_points: 1, the final policy only), nothing to draw."]
    # The sizes are those the target protocol reads: one building per level and seed, no layouts.
    sizes = text[text.index("## Sizes"):]
    assert "runs: 30" in sizes and "layouts:" not in sizes and "protocol: target" in sizes


def test_two_curve_points_draw_the_curve_and_a_rerun_at_one_removes_it(tiny_benchmark):
    result, drawn = tiny_benchmark(QUICK, curve_points=2)
    out = result["paths"]["results"].parent
    assert cv2.imread(str(out / "learning_curve.png")) is not None and "target protocol" in drawn["learning_curve.png"]
    assert "## Pictures not drawn" not in result["paths"]["markdown"].read_text()
    result, drawn = tiny_benchmark(QUICK, curve_points=1)
    assert not (out / "learning_curve.png").exists()  # the earlier picture would tell of other numbers


def test_a_heldout_benchmark_says_so_and_lists_its_layouts(tiny_benchmark):
    result, drawn = tiny_benchmark(QUICK, protocol="heldout", layouts=6)
    text = result["paths"]["markdown"].read_text()
    assert "held-out protocol: floor plans never recorded" in drawn["bars.png"]
    assert "held-out protocol" in next(line for line in text.splitlines() if line.startswith("# "))
    assert "layouts: 6" in text[text.index("## Sizes"):]


def test_titles_name_the_odometry_and_the_day_where_the_config_has_them(tiny_benchmark):
    @dataclasses.dataclass
    class Later(BenchmarkConfig):  # the fields later issues add; read where present
        odometry: str = "go2"
        odometry_origin: str = "run"
        deploy_day: str = "changed"

    cfg = from_dict(Later, load_yaml(QUICK))
    for title in picture_titles(cfg).values():
        assert "target protocol" in title and "go2 odometry (origin per run)" in title
        assert "deployment day: changed" in title
    exact = picture_titles(from_dict(BenchmarkConfig, load_yaml(TARGET_EXACT)))["bars"]
    assert "exact odometry (origin per session)" in exact and "deployment day" not in exact
    agg = aggregate(cfg, made_up_rows(cfg, ("main", "easy", 0, None)))
    heading = markdown(cfg, agg, 1.0, provenance.collect("x")).splitlines()
    assert "go2 odometry" in next(line for line in heading if line.startswith("# "))


def test_results_record_the_commit_and_a_dirty_tree_says_so_first(tiny_benchmark, tmp_path, monkeypatch,
                                                                  caplog):
    # The real checkout: git.commit is HEAD, git.dirty what git status says.
    result, _ = tiny_benchmark(SMOKE)
    results = json.loads(result["paths"]["results"].read_text())
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    status = subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    assert results["git"]["commit"] == head and results["git"]["dirty"] is bool(status.strip())
    assert results["versions"]["torch"] and results["machine"]["cores"] >= 1
    assert results["command"] == "lspe-offline benchmark (test)"
    assert f"git.commit: {head}" in result["paths"]["markdown"].read_text()

    # A checkout of our own, clean and then dirty.
    code = tmp_path / "checkout"
    code.mkdir()
    (code / "model.py").write_text("x = 1\n")
    git = ["git", "-C", str(code), "-c", "user.name=t", "-c", "user.email=t@t"]
    for args in (["init", "-q"], ["add", "."], ["commit", "-q", "-m", "one"]):
        subprocess.run(git + args, check=True, capture_output=True)
    commit = subprocess.run(git + ["rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    monkeypatch.setattr(provenance, "SOURCE_DIR", code)
    result, _ = tiny_benchmark(SMOKE)
    results = json.loads(result["paths"]["results"].read_text())
    assert results["git"] == {"commit": commit, "dirty": False, "changed": []}
    assert result["paths"]["markdown"].read_text().startswith("# Benchmark")
    (code / "model.py").write_text("x = 2\n")
    with caplog.at_level(logging.WARNING, logger="lspe_offline.benchmark"):
        result, _ = tiny_benchmark(SMOKE)
    results = json.loads(result["paths"]["results"].read_text())
    assert results["git"]["commit"] == commit and results["git"]["dirty"] is True
    first = result["paths"]["markdown"].read_text().splitlines()[0]
    assert first.startswith("**Made from a dirty tree") and commit[:12] in first and "model.py" in first
    assert any("dirty tree" in r.getMessage() for r in caplog.records)
