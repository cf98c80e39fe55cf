"""The paper's comparison reproduced: every method × level × seed, through one pipeline.

For each level and seed, :func:`lspe_offline.pipeline.run_methods` simulates
one training dataset that all methods share, pretrains each encoder once, and
relabels, trains and evaluates each method (see :mod:`lspe_offline.pipeline`
for the methods and the step reuse). Every row of (level, seed) is evaluated
alike, by the config's protocol (:mod:`lspe_offline.evaluation.rollout`): new
start/goal pairs in the recorded building (``target``) or floor plans never
recorded (``heldout``). Scripted reference rows (the oracle following the
shortest path, a random policy) run on the same episodes, to show where the
ceiling and the floor are.

Outputs in ``out``:

``results.json``      what made it (:mod:`lspe_offline.provenance`: ``git.commit``, ``git.dirty``,
                      ``versions``, ``machine``, ``command``), every run's summary and learning
                      curve, and the aggregate table;
``results.md``        Table 1 form: success rate, mean ± std over seeds, per method × level
                      (and SPL and coverage tables beneath), then what made it; its first line
                      says so when the tree was dirty;
``bars.png``          success rate per method and level;
``learning_curve.png`` success rate vs policy training steps, mean ± std over seeds (not drawn
                      with one point per curve; results.md says so);
``config.yaml``       the resolved :class:`BenchmarkConfig`.

Every title and the results heading say what was measured on, in the words of
:func:`~lspe_offline.evaluation.rollout.measured_on` (the protocol; the odometry
and deployment day where the config has them). Standard deviations are over
seeds with ``ddof = 1`` (0 with one seed); each seed's number is itself a mean
over its ``eval_episodes`` episodes.
"""

from __future__ import annotations

import ctypes
import dataclasses
import datetime as _dt
import logging
import os
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lspe_offline import provenance
from lspe_offline.checkpoint import atomic_path, write_json
from lspe_offline.config import save_config, to_dict
from lspe_offline.errors import LspeError
from lspe_offline.evaluation import plots
from lspe_offline.evaluation.rollout import measured_on
from lspe_offline.pipeline import (
    METHODS,
    REFERENCES,
    PipelineConfig,
    ScaleConfig,
    check_scale,
    protocol_sizes,
    reference_rows,
    run_methods,
)

log = logging.getLogger(__name__)

LEVEL_NAMES = ("easy", "medium", "hard")
METRICS = (("success_rate", "Success rate (%)", 100.0), ("spl", "SPL (%)", 100.0),
           ("collision_rate", "Collisions (% of steps)", 100.0),
           ("coverage", "Coverage of the free floor (%)", 100.0))
DOOR_KEYS = ("0", "1", "2", "3+")


@dataclasses.dataclass
class BenchmarkConfig(ScaleConfig):
    """``lspe-offline benchmark``: methods × levels × seeds, sizes shared by every run."""

    out: Path = Path("runs/benchmark")
    """Output folder; finished steps found under it are reused."""
    levels: list[str] = dataclasses.field(default_factory=lambda: list(LEVEL_NAMES))
    """Simulator levels (easy, medium, hard)."""
    seeds: list[int] = dataclasses.field(default_factory=lambda: [0, 1, 2])
    """Seeds: one dataset, one training and one set of evaluation episodes each."""
    methods: list[str] = dataclasses.field(default_factory=lambda: list(METHODS))
    """Methods to compare: lspe, lspe_wo_erf, lspe_w_msd, rnd, icm, no_bonus."""
    references: list[str] = dataclasses.field(default_factory=lambda: ["oracle", "random"])
    """Scripted reference rows on the same layouts: oracle, greedy, random, still."""
    data_minutes: list[float] = dataclasses.field(default_factory=list)
    """Recorded driving time (minutes) of the datasets of the data curve: success against how much was
    recorded, on the first level, for ``data_methods``; empty skips it. Each is its own recording
    (``runs`` scaled to the minutes, same run length)."""
    data_methods: list[str] = dataclasses.field(default_factory=lambda: ["lspe", "no_bonus"])
    """Methods of the data curve."""
    extra_seeds: list[int] = dataclasses.field(default_factory=list)
    """More seeds for ``extra_methods`` only (every level; no reference rows): the rows a claim rests
    on get more seeds than the rest."""
    extra_methods: list[str] = dataclasses.field(default_factory=lambda: ["lspe", "no_bonus"])
    """Methods of the extra seeds."""
    workers: int = 1
    """Processes that run (level, seed) jobs side by side (each with ``threads`` torch threads); 2 on a
    2-core machine. Results are the same as with one: every job has its own folder and seeds."""


def check(cfg: BenchmarkConfig) -> None:
    """Raise :class:`LspeError` naming the first field that cannot work."""
    for name, values, known in (("levels", cfg.levels, LEVEL_NAMES), ("methods", cfg.methods, METHODS),
                                ("references", cfg.references, REFERENCES),
                                ("data_methods", cfg.data_methods, METHODS),
                                ("extra_methods", cfg.extra_methods, METHODS)):
        bad = [v for v in values if v not in known]
        if bad:
            raise LspeError(f"benchmark config field '{name}': unknown {', '.join(map(str, bad))}; "
                            f"known: {', '.join(known)}")
    if not cfg.levels or not cfg.seeds or not cfg.methods:
        raise LspeError("benchmark config: levels, seeds and methods must each name at least one")
    check_scale(cfg)  # every number against config.BOUNDS: workers, data_minutes, the sizes
    if len(set(cfg.seeds + cfg.extra_seeds)) != len(cfg.seeds) + len(cfg.extra_seeds):
        raise LspeError(f"benchmark config fields 'seeds', 'extra_seeds': repeated seed in "
                        f"{cfg.seeds + cfg.extra_seeds}")


def _mean_std(values: list[float]) -> tuple[float, float, int]:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return (float("nan"), 0.0, 0)
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
    return (float(np.mean(vals)), std, len(vals))


def aggregate(cfg: BenchmarkConfig, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean ± std over seeds per row × level × metric, and the learning curves."""
    rows = list(cfg.methods) + [f"scripted:{r}" for r in cfg.references]
    table: dict[str, dict[str, dict[str, tuple[float, float, int]]]] = {}
    for row in rows:
        table[row] = {}
        for level in cfg.levels:
            mine = [r for r in runs if r["row"] == row and r["level"] == level]
            table[row][level] = {m: _mean_std([r["summary"].get(m) for r in mine]) for m, _, _ in METRICS}
    curves: dict[str, dict[str, list[tuple[int, float, float]]]] = {}
    for level in cfg.levels:
        curves[level] = {}
        for method in cfg.methods:
            mine = [r for r in runs if r["row"] == method and r["level"] == level]
            steps = sorted({p["step"] for r in mine for p in r.get("curve", [])})
            points = []
            for n in steps:
                mean, std, _ = _mean_std([p["success_rate"] for r in mine for p in r["curve"]
                                          if p["step"] == n])
                points.append((n, mean, std))
            curves[level][METHODS[method].label] = points
    # The sanity row: success of the final policies in their own training layouts, where measured.
    train_layouts = {row: {lv: _mean_std([r["train_layouts"]["success_rate"] for r in runs
                                          if r["row"] == row and r["level"] == lv and r.get("train_layouts")])
                           for lv in cfg.levels} for row in cfg.methods}
    doors = {row: {lv: {key: _mean_std([r["summary"].get("success_by_doors", {}).get(key, {}).get("success_rate")
                                        for r in runs if r["row"] == row and r["level"] == lv])
                        for key in DOOR_KEYS} for lv in cfg.levels} for row in rows}
    decomposition = {row: {lv: {part: _mean_std([(r.get("return_decomposition") or {}).get(part)
                                                 for r in runs if r["row"] == row and r["level"] == lv])
                                for part in ("start_goal", "start_bonus", "start_goal_share")}
                           for lv in cfg.levels} for row in cfg.methods}
    data_curve: dict[str, list[tuple[float, float, float, int, float]]] = {}
    for method in cfg.data_methods:
        points = []
        for minutes in cfg.data_minutes:
            mine = [r for r in runs if r["row"] == f"data:{minutes:g}:{method}"]
            mean, std, n = _mean_std([r["summary"]["success_rate"] for r in mine])
            driven = _mean_std([r.get("driving_minutes") for r in mine])[0]
            if n:
                points.append((float(minutes), mean, std, n, driven))
        if points:
            data_curve[METHODS[method].label] = points
    return {"table": table, "curves": curves, "train_layouts": train_layouts, "doors": doors,
            "decomposition": decomposition, "data_curve": data_curve}


def row_label(row: str) -> str:
    if row.startswith("scripted:"):
        return REFERENCES[row.split(":", 1)[1]]
    return METHODS[row].label


def picture_titles(cfg: BenchmarkConfig) -> dict[str, str]:
    """The title of each summary picture: what it shows, and what it was measured on (:func:`measured_on`)."""
    on = measured_on(cfg)
    return {"bars": f"success rate (mean ± std over seeds)\n{on}",
            "learning_curve": f"success rate along policy training (mean ± std over seeds)\n{on}",
            "data_curve": f"success against recorded driving, {cfg.levels[0]} (mean ± std over seeds)\n{on}"}


def data_curves(cfg: BenchmarkConfig, agg: dict[str, Any]) -> dict[str, dict[str, list[tuple[float, float, float]]]]:
    """The data curve as :func:`~lspe_offline.evaluation.plots.learning_curve` draws it: success
    against the driving recorded, one panel (the first level)."""
    return {cfg.levels[0]: {k: [(driven, mean, std) for _, mean, std, _, driven in v]
                            for k, v in agg["data_curve"].items()}}


def not_drawn(cfg: BenchmarkConfig, agg: dict[str, Any]) -> dict[str, str]:
    """The summary pictures with nothing to show (one point per curve), each with the line results.md
    gives for its absence."""
    reasons = {}
    if not plots.has_curve(agg["curves"]):
        reasons["learning_curve"] = (f"No learning_curve.png: one point per curve (curve_points: "
                                     f"{cfg.curve_points}, the final policy only), nothing to draw.")
    if agg["data_curve"] and not plots.has_curve(data_curves(cfg, agg)):
        reasons["data_curve"] = (f"No data_curve.png: one recorded budget (data_minutes: "
                                 f"{', '.join(f'{m:g}' for m in cfg.data_minutes)}), one point per "
                                 f"curve; its numbers are in the table above.")
    return reasons


def _count(items: list, noun: str) -> str:
    return f"{len(items)} {noun}{'' if len(items) == 1 else 's'}"


def markdown(cfg: BenchmarkConfig, agg: dict[str, Any], seconds: float, made: dict[str, Any]) -> str:
    """results.md: the Table 1 form, then SPL and coverage, then how it was made (``made``:
    :func:`lspe_offline.provenance.collect`'s record). A dirty tree's first line says so."""
    dirty = provenance.dirty_warning(made)
    lines = [*([f"**{dirty}**", ""] if dirty else []),
             (f"# Benchmark: {_count(cfg.methods, 'method')} × {_count(cfg.levels, 'level')} × "
              f"{_count(cfg.seeds, 'seed')}, {measured_on(cfg)}"),
             "",
             (f"Made {_dt.date.today().isoformat()} by `{made['command']}` at {provenance.commit_words(made)} "
             f"in {seconds / 60:.1f} min (the machine and versions are under *Made by*, below). Mean ± std "
             f"over seeds "
             f"{', '.join(map(str, cfg.seeds))}"
             + (f" (and {', '.join(map(str, cfg.extra_seeds))} for "
                f"{', '.join(METHODS[m].label for m in cfg.extra_methods)})" if cfg.extra_seeds else "")
             + "; "
             + (f"**target-domain protocol**: per level and seed one building, {cfg.runs} recorded runs "
                f"of up to {cfg.max_run_seconds:g} s set down anywhere in it, and {cfg.eval_episodes} new "
                f"start/goal pairs there per seed (seeded apart from the recorder, distinct, none a "
                f"recorded run's, most across rooms), each with a step limit from its shortest path "
                f"(at most {cfg.eval_max_steps})." if cfg.protocol == "target" else
                f"each seed is {cfg.eval_episodes} held-out layouts (never in the training bags), "
                f"{cfg.eval_max_steps} control steps each.")
             + f" Learner of the method rows: `{cfg.learner}`; β = {cfg.beta:g}."),
             ""]
    for key, title, scale in METRICS:
        lines += [f"## {title}", "", "| method | " + " | ".join(cfg.levels) + " |",
                  "|---|" + "---|" * len(cfg.levels)]
        for row, per_level in agg["table"].items():
            cells = []
            for level in cfg.levels:
                mean, std, n = per_level[level][key]
                # A row measured on another number of seeds than the config's (extra seeds, or a partial
                # benchmark) says so.
                seeds = (f" ({n} seed{'s' if n != 1 else ''})"
                         if n and not row.startswith("scripted:") and n != len(cfg.seeds) else "")
                cells.append("n/a" if n == 0 else f"{scale * mean:.1f} ± {scale * std:.1f}{seeds}")
            lines.append(f"| {row_label(row)} | " + " | ".join(cells) + " |")
        lines.append("")
    if any(n for per_level in agg.get("train_layouts", {}).values() for _, _, n in per_level.values()):
        lines += [(f"## Success in the training layouts (%): a sanity row, {cfg.train_layout_episodes} "
                  f"episodes each"), "",
                  ("Not a result: the layouts the recorded runs went through (start poses differ). A "
                  "method low here has not fit its own data; one high here and low above does not "
                  "generalise to new floor plans."), "",
                  "| method | " + " | ".join(cfg.levels) + " |", "|---|" + "---|" * len(cfg.levels)]
        for row, per_level in agg["train_layouts"].items():
            cells = ["n/a" if per_level[lv][2] == 0
                     else f"{100 * per_level[lv][0]:.1f} ± {100 * per_level[lv][1]:.1f}" for lv in cfg.levels]
            lines.append(f"| {row_label(row)} | " + " | ".join(cells) + " |")
        lines.append("")
    if any(n for per in agg["doors"].values() for lv in per.values() for _, _, n in lv.values()):
        lines += ["## Success by doors between start and goal (%)", "",
                  "| method | " + " | ".join(f"{lv} {k}" for lv in cfg.levels for k in DOOR_KEYS) + " |",
                  "|---|" + "---|" * (len(cfg.levels) * len(DOOR_KEYS))]
        for row, per_level in agg["doors"].items():
            cells = ["–" if per_level[lv][k][2] == 0 else f"{100 * per_level[lv][k][0]:.0f}"
                     for lv in cfg.levels for k in DOOR_KEYS]
            lines.append(f"| {row_label(row)} | " + " | ".join(cells) + " |")
        lines.append("")
    if any(n for per in agg["decomposition"].values() for lv in per.values() for _, _, n in lv.values()):
        lines += ["## What the return is about: goal vs bonus, from episode starts", "",
                  ("Monte Carlo over each learner's own hindsight goals from the episodes' first frames: "
                   "the discounted goal reward γ^(k−1), the discounted bonus collected on the way, and the "
                   "goal's share = goal / (goal + |bonus|); mean over seeds."), "",
                  "| method | " + " | ".join(f"{lv} goal | {lv} bonus | {lv} share" for lv in cfg.levels) + " |",
                  "|---|" + "---|" * (3 * len(cfg.levels))]
        for row, per_level in agg["decomposition"].items():
            cells = []
            for lv in cfg.levels:
                for part in ("start_goal", "start_bonus", "start_goal_share"):
                    mean, _, n = per_level[lv][part]
                    cells.append("–" if n == 0 else f"{mean:.3f}")
            lines.append(f"| {row_label(row)} | " + " | ".join(cells) + " |")
        lines.append("")
    if agg["data_curve"]:
        lines += [f"## Success against recorded driving time ({cfg.levels[0]}, %)", "",
                  ("Each column is its own recording of runs up to that budget; goal runs end on arrival, "
                   "so the driving recorded (in brackets, mean over seeds) is less."), "",
                  "| method | " + " | ".join(f"{m:g} min of runs" for m in cfg.data_minutes) + " |",
                  "|---|" + "---|" * len(cfg.data_minutes)]
        for label, points in agg["data_curve"].items():
            by = {m: (mean, std, driven) for m, mean, std, _, driven in points}
            lines.append(f"| {label} | " + " | ".join(
                f"{100 * by[m][0]:.1f} ± {100 * by[m][1]:.1f} ({by[m][2]:.1f} min driven)" if m in by else "–"
                for m in cfg.data_minutes) + " |")
        lines.append("")
    absent = not_drawn(cfg, agg)
    if absent:
        lines += ["## Pictures not drawn", "", *(f"- {reason}" for reason in absent.values()), ""]
    lines += ["## Made by", "", "```", *provenance.lines(made), "```", ""]
    lines += [f"## Sizes ({cfg.protocol} protocol)", "", "```",
              *(f"{k}: {v}" for k, v in protocol_sizes(cfg).items()), "```", ""]
    return "\n".join(lines)


def write_results(cfg: BenchmarkConfig, runs: list[dict[str, Any]], seconds: float,
                  made: dict[str, Any]) -> dict[str, Path]:
    """The artifacts from the runs so far (called after every level × seed, so partial results show);
    ``made`` is :func:`lspe_offline.provenance.collect`'s record of what made them."""
    out = Path(cfg.out)
    agg = aggregate(cfg, runs)
    titles, absent = picture_titles(cfg), not_drawn(cfg, agg)
    drawn = [name for name in ("bars", "learning_curve", "data_curve")
             if name not in absent and (name != "data_curve" or agg["data_curve"])]
    results = {**made, "config": to_dict(cfg), "seconds": seconds,
               "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
               "pictures": {f"{name}.png": titles[name] for name in drawn},
               "not_drawn": {f"{name}.png": reason for name, reason in absent.items()},
               "labels": {row: row_label(row) for row in agg["table"]},
               "table": {row: {lv: {m: {"mean": v[0], "std": v[1], "n": v[2]} for m, v in per.items()}
                               for lv, per in levels.items()} for row, levels in agg["table"].items()},
               "curves": agg["curves"], "runs": runs}
    paths = {"results": out / "results.json", "markdown": out / "results.md"}
    with atomic_path(paths["results"]) as tmp:
        write_json(tmp, results)
    with atomic_path(paths["markdown"]) as tmp:
        tmp.write_text(markdown(cfg, agg, seconds, made))
    bars = {row_label(row): {lv: v["success_rate"][:2] for lv, v in levels.items()}
            for row, levels in agg["table"].items()}
    paths["bars"] = plots.bar_chart(bars, out / "bars.png", title=titles["bars"])
    if "learning_curve" in drawn:
        paths["learning_curve"] = plots.learning_curve(agg["curves"], out / "learning_curve.png",
                                                       title=titles["learning_curve"])
    if "data_curve" in drawn:
        paths["data_curve"] = plots.learning_curve(data_curves(cfg, agg), out / "data_curve.png",
                                                   xlabel="recorded driving (min)", title=titles["data_curve"])
    for name in absent:  # a picture an earlier run of this folder drew would tell of other numbers
        (out / f"{name}.png").unlink(missing_ok=True)
    # The floor plan with the evaluation paths of the first method, first seed, per level.
    for level in cfg.levels:
        first = [r for r in runs if r["row"] == cfg.methods[0] and r["level"] == level]
        source = Path(first[0]["evaluation"]) / "paths.png" if first and first[0].get("evaluation") else None
        if source is not None and source.is_file():
            paths[f"paths_{level}"] = out / f"paths-{level}.png"
            shutil.copyfile(source, paths[f"paths_{level}"])
    return paths


def start_job(level: str, seed: int, threads: int) -> None:
    """A job's start in a spawned worker: log as the command line does, each line naming the job, and
    set torch's threads."""
    root_logger = logging.getLogger()
    if not root_logger.handlers or getattr(root_logger, "_lspe_worker", False):
        logging.basicConfig(level=logging.INFO, force=True,
                            format=f"%(levelname)s [{level} seed {seed}] %(name)s: %(message)s")
        root_logger._lspe_worker = True
    if threads > 0:
        torch.set_num_threads(threads)


def _job_rows(cfg: BenchmarkConfig, job: tuple[str, str, int, float | None]) -> list[dict[str, Any]]:
    """The result rows of one job: every method and reference of (level, seed), or one point of the
    data curve. A top-level function, so that a worker process can run it."""
    kind, level, seed, minutes = job
    start_job(level, seed, cfg.threads)
    sizes = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(ScaleConfig)}
    out = Path(cfg.out)
    rows: list[dict[str, Any]] = []
    if kind == "data":
        root = out / level / f"seed-{seed}" / f"data-{minutes:g}min"
        sizes["runs"] = _runs_for(cfg, minutes)
        methods = list(cfg.data_methods)
    else:
        root = out / level / f"seed-{seed}"
        methods = list(cfg.extra_methods if kind == "extra" else cfg.methods)
    pipe_cfg = PipelineConfig(**sizes, method=methods[0], level=level, seed=seed, out=root)
    result = run_methods(pipe_cfg, methods, root)
    for name, row in result["methods"].items():
        rows.append({"row": f"data:{minutes:g}:{name}" if kind == "data" else name, "level": level,
                     "seed": seed, "summary": row["summary"], "curve": [] if kind == "data" else row["curve"],
                     "seconds": row["seconds"], "evaluation": row["evaluation"],
                     "train_layouts": row.get("train_layouts"), "learner": row.get("learner"),
                     "return_decomposition": row.get("return_decomposition"),
                     "driving_minutes": result.get("driving_minutes")})
    if kind == "main":
        for name, summary in reference_rows(cfg, root, cfg.references, level, seed).items():
            rows.append({"row": f"scripted:{name}", "level": level, "seed": seed, "summary": summary,
                         "curve": []})
    return rows


_PR_SET_PDEATHSIG = 1


def _follow_parent(parent: int) -> None:
    """A worker's start: die with the benchmark process. After a kill -9 of the benchmark an orphan
    would go on writing the steps of its job while a rerun redoes them (Linux: ``PR_SET_PDEATHSIG``)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the benchmark died before the line above
        os._exit(1)


def _runs_for(cfg: BenchmarkConfig, minutes: float) -> int:
    """Recording runs of a data-curve point: ``minutes`` of runs of ``max_run_seconds`` (goal runs end
    early, so the driving actually recorded is less; results record it)."""
    return max(1, round(minutes * 60 / cfg.max_run_seconds))


def _sorted(cfg: BenchmarkConfig, runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows in (level, seed, job) order whatever order the workers finished in."""
    level_at = {lv: i for i, lv in enumerate(cfg.levels)}
    return sorted(runs, key=lambda r: (level_at.get(r["level"], 99), r["seed"], r["row"].startswith("data:"),
                                       r["row"]))


def run_benchmark(cfg: BenchmarkConfig, command: str = "lspe-offline benchmark") -> dict[str, Any]:
    """Every level × seed × method (and the data curve); returns the runs, the seconds, what made them
    (:func:`lspe_offline.provenance.collect`, taken at the start) and the artifact paths. With
    ``workers`` > 1 the (level, seed) jobs run in that many processes."""
    check(cfg)
    made = provenance.collect(command)
    dirty = provenance.dirty_warning(made)
    if dirty:
        log.warning("%s Its results will say so.", dirty)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    started = time.perf_counter()
    jobs = [("main", lv, s, None) for lv in cfg.levels for s in cfg.seeds]
    jobs += [("extra", lv, s, None) for lv in cfg.levels for s in cfg.extra_seeds]
    # A data-curve point as long as the main recording is the main job itself: its rows are reused.
    same = [m for m in cfg.data_minutes if _runs_for(cfg, m) == cfg.runs and set(cfg.data_methods) <= set(cfg.methods)]
    jobs += [("data", cfg.levels[0], s, m) for s in cfg.seeds for m in cfg.data_minutes if m not in same]
    runs: list[dict[str, Any]] = []
    paths: dict[str, Path] = {}
    if cfg.workers <= 1:
        for k, job in enumerate(jobs):
            log.info("benchmark %d/%d: %s %s seed %d", k + 1, len(jobs), job[0], job[1], job[2])
            runs = _sorted(cfg, runs + _job_rows(cfg, job))
            paths = write_results(cfg, runs, time.perf_counter() - started, made)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn: each worker opens its own GL context and sets its own torch threads.
        with ProcessPoolExecutor(cfg.workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_follow_parent, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(_job_rows, cfg, job): job for job in jobs}
            for k, future in enumerate(as_completed(futures)):
                job = futures[future]
                log.info("benchmark %d/%d done: %s %s seed %d", k + 1, len(jobs), job[0], job[1], job[2])
                runs = _sorted(cfg, runs + future.result())
                paths = write_results(cfg, runs, time.perf_counter() - started, made)
    runs = _sorted(cfg, runs + [{**r, "row": f"data:{m:g}:{r['row']}", "curve": []} for m in same for r in runs
                                if r["row"] in cfg.data_methods and r["level"] == cfg.levels[0]])
    seconds = time.perf_counter() - started
    paths = write_results(cfg, runs, seconds, made)
    log.info("benchmark done in %.1f min: %s", seconds / 60, paths["markdown"])
    return {"runs": runs, "seconds": seconds, "made": made, "paths": paths}
