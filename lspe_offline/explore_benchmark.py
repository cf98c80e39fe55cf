"""Does letting the robot record pay? The exploration benchmark of issue #24.

Per level and seed, in the target protocol's building (one layout, the Go2's drifting odometry):

``operator-16``   the target protocol's recording: ``runs`` runs an operator drove (about 16 min);
``operator-4``    the first ``operator_runs`` of them (the same seed and building: about 4 min), and
                  the LSPE checkpoint and policy trained on them, which the robot explores with;
``explore-<d>``   ``operator-4``'s bag plus what driver ``d`` (:data:`~lspe_offline.explore.session.DRIVERS`)
                  recorded by itself, for as long as ``operator-16`` drove beyond ``operator-4``, so that
                  every dataset of (level, seed) but the short one holds the same minutes.

Each dataset goes through the same pipeline (:mod:`lspe_offline.pipeline`: convert, pretrain from
scratch, relabel, train, evaluate) with ``method``'s row, and every row of (level, seed) is evaluated on
the same 50 new start/goal pairs (drawn against ``operator-16``'s recording). An exploration session
also reports its coverage (the share of the building's free floor cells its true poses visited)
against robot minutes, and how often it needed an operator (a run that spent its collision budget).

Every step is one of :func:`lspe_offline.pipeline.step`'s, so an interrupted benchmark picks up where
it stopped; jobs are (level, seed, phase), ``phase`` 0 the two operator rows and the first
``first_drivers``, 1 the other drivers, run level by level (a level's phase 0 for every seed, then its
phase 1) by ``workers`` processes. ``results.json`` and ``results.md`` are rewritten after every job; ``coverage-<level>.png``
draws the coverage curves.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline import provenance
from lspe_offline.checkpoint import atomic_path, write_json
from lspe_offline.config import save_config, to_dict
from lspe_offline.errors import LspeError
from lspe_offline.explore.drivers import ERF_DRIVERS, MAP_DRIVERS
from lspe_offline.pipeline import (
    METHODS,
    PipelineConfig,
    ScaleConfig,
    check_scale,
    convert_step,
    method_steps,
    plain_key,
    pretrain_step,
    reference_rows,
    run_methods,
    step,
)

log = logging.getLogger(__name__)

OPERATOR_ROWS = ("operator-short", "operator-long")


@dataclasses.dataclass
class ExploreBenchConfig(ScaleConfig):
    """``bench/explore_success.py``: operator recordings against a short one plus the robot's own."""

    out: Path = Path("runs/bench-explore")
    """Output folder; finished steps found under it are reused."""
    levels: list[str] = dataclasses.field(default_factory=lambda: ["hard", "medium"])
    """Simulator levels, in the order they run."""
    seeds: list[int] = dataclasses.field(default_factory=lambda: [0, 1, 2, 3, 4])
    drivers: list[str] = dataclasses.field(default_factory=lambda: ["erf", "erf-map", "random", "rnd", "icm",
                                                                   "noisynet", "erf-tour"])
    """Exploration drivers (``explore --driver``), in the order they run."""
    first_drivers: int = 2
    """Drivers run with the operator rows in a level's first pass (the rest follow once every level's
    first pass is done)."""
    operator_runs: int = 8
    """Runs of the short operator recording (the first runs of the long one's seed)."""
    method: str = "lspe"
    """The pipeline row every dataset is trained with (:data:`lspe_offline.pipeline.METHODS`)."""
    explore_run_seconds: float = 240.0
    """Length (s) of one explored run (``explore --run-seconds``)."""
    collision_budget: int = 20
    """Bumps in one explored run before an operator's help is counted (``explore --collision-budget``)."""
    cell: float = 0.5
    """Coverage cell side (m)."""
    step_minutes: float = 1.0
    """Where an exploration's coverage curve is read (robot minutes)."""
    references: list[str] = dataclasses.field(default_factory=lambda: ["greedy"])
    """Scripted rows on the same pairs (for scale)."""
    workers: int = 2
    """Processes running (level, seed, phase) jobs side by side."""
    explore_rounds: int = 1
    """Rounds an explored row records in, each ``1/explore_rounds`` of its minutes. After each round but
    the last, the short recording plus what the robot recorded so far goes through the pipeline, and
    the next round explores with that checkpoint and policy (a bigger map, an actor trained on more):
    the paper's Algorithm 1 in rounds (roll out; update the encoder, the D-SPN and the policy on what
    was seen). 1: the short recording's checkpoint and policy throughout."""


POLICY_DRIVERS = ("noisynet", *MAP_DRIVERS)
"""Drivers that drive with the short recording's trained policy."""


def check(cfg: ExploreBenchConfig) -> None:
    from lspe_offline.explore.session import DRIVERS

    for name, values, known in (("levels", cfg.levels, ("easy", "medium", "hard")),
                                ("drivers", cfg.drivers, DRIVERS), ("method", [cfg.method], METHODS)):
        bad = [v for v in values if v not in known]
        if bad:
            raise LspeError(f"explore benchmark config field '{name}': unknown {', '.join(map(str, bad))}; "
                            f"known: {', '.join(known)}")
    if cfg.protocol != "target":
        raise LspeError("explore benchmark config field 'protocol': must be target (one building explored)")
    if not 1 <= cfg.operator_runs < cfg.runs:
        raise LspeError(f"explore benchmark config field 'operator_runs': must be 1 to runs - 1 ({cfg.runs - 1}), "
                        f"got {cfg.operator_runs}")
    if cfg.explore_rounds < 1:
        raise LspeError("explore benchmark config field 'explore_rounds': must be at least 1, "
                        f"got {cfg.explore_rounds}")
    check_scale(cfg)


def pipeline_config(cfg: ExploreBenchConfig, level: str, seed: int, root: Path, **changes) -> PipelineConfig:
    sizes = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(ScaleConfig)}
    return PipelineConfig(**sizes | changes, method=cfg.method, level=level, seed=seed, out=root)


def truth_xy(bags: Path) -> np.ndarray:
    """(N, 2) true positions of every control step in simulated ``bags`` (their ``/lspe/truth/odom``)."""
    from lspe_offline.bags.reader import BagReader
    from lspe_offline.bags.topics import TRUTH
    from lspe_offline.data.bag_inputs import expand_inputs

    xy = [(m.pose.pose.position.x, m.pose.pose.position.y)
          for bag in expand_inputs([bags]) for m in (msg.decode() for msg in BagReader(bag).messages([TRUTH]))]
    return np.asarray(xy, dtype=float).reshape(-1, 2)


def coverage_curve(runs, grid, marks_s: np.ndarray, dt: float) -> np.ndarray:
    """Coverage of ``grid``'s free cells after each of ``marks_s`` seconds of robot time, over ``runs``
    (:class:`~lspe_offline.sim.recorder.RunTruth`, in recording order; ``dt`` s per step)."""
    visited = np.zeros(grid.free.shape, dtype=bool)
    curve, elapsed, i = np.zeros(len(marks_s)), 0.0, 0
    free = max(1, int(grid.free.sum()))
    for run in runs:
        for k in range(1, len(run.pose) + 1):
            while i < len(marks_s) and marks_s[i] <= elapsed + k * dt + 1e-9:
                curve[i] = ((visited | (grid.visits(run.pose[:k, :2]) > 0)) & grid.free).sum() / free
                i += 1
        visited |= grid.visits(run.pose[:, :2]) > 0
        elapsed += len(run.pose) * dt
    curve[i:] = (visited & grid.free).sum() / free
    return curve


def building_grid(level: str, bags: Path, cell: float):
    from lspe_offline.evaluation.pairs import recorded_runs
    from lspe_offline.evaluation.rollout import layout_grid
    from lspe_offline.sim.layout import generate_layout

    return layout_grid(generate_layout(level, recorded_runs(bags, level)[0]["layout_seed"]), cell)


SET_DOWN_M = 0.5
"""A step between two consecutive true positions longer than this (m) is a set-down, not driving (the
robot moves at most 0.1 m in a control step)."""


def driven_paths(xy: np.ndarray) -> list[np.ndarray]:
    """``xy`` (N, 2) cut where the robot was set down elsewhere: a simulator bag holds many runs."""
    cuts = np.flatnonzero(np.linalg.norm(np.diff(xy, axis=0), axis=1) > SET_DOWN_M) + 1
    return [p for p in np.split(xy, cuts) if len(p)]


def paths_coverage(grid, paths: list[np.ndarray]) -> float:
    """Share of ``grid``'s free cells that any of the driven ``paths`` passed through."""
    visited = np.zeros(grid.free.shape, dtype=bool)
    for path in paths:
        visited |= grid.visits(path) > 0
    return float((visited & grid.free).sum() / max(1, int(grid.free.sum())))


def dataset_coverage(grid, bags: Path) -> float:
    """Share of ``grid``'s free cells the robot drove through in ``bags`` (the lines between one run's
    end and the next's start are no driving: :func:`driven_paths`)."""
    return paths_coverage(grid, driven_paths(truth_xy(bags)))


def _link_tree(source: Path, dest: Path) -> None:
    """``dest`` as a copy of ``source``'s files made of hard links (a copy where links cannot be made)."""
    dest.mkdir(parents=True, exist_ok=True)
    for path in sorted(source.iterdir()):
        if path.is_dir():
            _link_tree(path, dest / path.name)
            continue
        try:
            os.link(path, dest / path.name)
        except OSError:
            shutil.copy2(path, dest / path.name)


def explore_row(cfg: ExploreBenchConfig, level: str, seed: int, driver: str, short: dict[str, Any],
                long_minutes: float, pairs_of: Path) -> dict[str, Any]:
    """One driver's row of (level, seed): explore, then the pipeline on the short recording plus it; in
    ``explore_rounds`` rounds, each but the last followed by the pipeline whose checkpoint and policy
    the next round explores with (``round-<r>/``; the last round's pipeline is the row's, in ``root``)."""
    root = Path(cfg.out) / level / f"seed-{seed}" / f"explore-{driver}"
    short_root = Path(short["root"])
    minutes = max(0.1, long_minutes - short["driving_minutes"])
    row = short["methods"][cfg.method]
    grid = building_grid(level, pairs_of, cfg.cell)
    encoder = f"pretrain-{METHODS[cfg.method].encoder}"
    source = {"checkpoint": short_root / encoder, "policy": Path(row["policy"]),
              "fingerprint": row["train_fingerprint"] if driver in POLICY_DRIVERS else short["pretrain_fingerprint"]}
    explored, before, seconds = None, None, 0.0
    for r in range(1, cfg.explore_rounds + 1):
        where = root if r == cfg.explore_rounds else root / f"round-{r}"
        explored = explore_step(cfg, level, seed, driver, where, minutes * r / cfg.explore_rounds, source,
                                (before, explored), grid, short_root / "sim" / "bags")
        seconds += explored["seconds"]

        def assemble_work(folder: Path, explored=explored, where=where) -> dict[str, Any]:
            bags = folder / "bags"
            _link_tree(short_root / "sim" / "bags", bags / "operator")
            for path in sorted((where / "explore" / "bags").glob("run_*.mcap")):
                os.link(path, bags / path.name)
            return {"driving_minutes": short["driving_minutes"] + explored["robot_minutes"]}

        assembled = step(where / "sim", f"assemble {driver}",
                         {"short_sim": short["sim_fingerprint"], "explore": explored["fingerprint"]}, assemble_work)
        pipe = pipeline_config(cfg, level, seed, where)
        dataset, conv = convert_step(pipe, where, where / "sim" / "bags", assembled)
        pretrained, pre_done = pretrain_step(pipe, where, METHODS[cfg.method].encoder, dataset, conv)
        result = method_steps(pipe, where, cfg.method, dataset, pretrained, pre_done, layouts_of=pairs_of)
        source = {"checkpoint": pretrained, "policy": Path(result["policy"]),
                  "fingerprint": _done(where / cfg.method / "train")["fingerprint"]}
        before = where / "explore" / "bags"
    return {"row": f"explore:{driver}", "driver": driver, "level": level, "seed": seed,
            "summary": result["summary"], "driving_minutes": assembled["driving_minutes"],
            "explored_minutes": explored["robot_minutes"], "operator_help": explored["operator_help"],
            "explore_collisions": explored["collisions"], "coverage_curve": explored["coverage"],
            "dataset_coverage": dataset_coverage(grid, root / "sim" / "bags"), "evaluation": result["evaluation"],
            "rounds": cfg.explore_rounds, "seconds": {"explore": seconds, **result["seconds"]}}


def explore_step(cfg: ExploreBenchConfig, level: str, seed: int, driver: str, where: Path, minutes: float,
                 source: dict[str, Any], before: tuple[Path | None, dict[str, Any] | None], grid,
                 building: Path) -> dict[str, Any]:
    """Explore ``building`` into ``where/explore/bags`` until it holds ``minutes`` of robot time, with
    ``source``'s checkpoint and policy. ``before`` (the round before's bag folder and step) is continued:
    its bags are the folder's first runs (``explore`` appends to a folder), and the coverage curve runs
    over them all."""
    from types import SimpleNamespace

    from lspe_offline.checkpoint import read_json
    from lspe_offline.explore.session import LEDGER, ExploreConfig, explore

    ex_cfg = ExploreConfig(checkpoint=source["checkpoint"], building=building, level=level, minutes=minutes,
                           run_seconds=cfg.explore_run_seconds, driver=driver,
                           policy=source["policy"] if driver in POLICY_DRIVERS else None,
                           collision_budget=cfg.collision_budget, odometry=cfg.odometry,
                           odom_scale_error=cfg.odom_scale_error, odom_gyro_bias=cfg.odom_gyro_bias,
                           image_size=cfg.image_size, num_samples=cfg.num_samples, ddim_steps=cfg.ddim_steps,
                           feature_seed=seed, seed=seed, threads=cfg.threads, progress=cfg.progress,
                           device=cfg.device, out=where / "explore" / "bags")
    marks = np.arange(cfg.step_minutes, minutes + 1e-9, cfg.step_minutes)
    marks = np.unique(np.append(marks, minutes))
    earlier, earlier_step = before

    def explore_work(folder: Path) -> dict[str, Any]:
        bags = folder / "bags"
        runs = []
        if earlier is not None:  # the round before's runs, as this folder's first (bags are never rewritten)
            bags.mkdir(parents=True)
            for path in sorted(earlier.iterdir()):
                (os.link if path.suffix == ".mcap" else shutil.copy2)(path, bags / path.name)
            runs = [SimpleNamespace(pose=truth_xy(bags / r["file"])) for r in read_json(bags / LEDGER)["runs"]]
        result = explore(dataclasses.replace(ex_cfg, out=bags))
        curve = coverage_curve(runs + result.runs, grid, marks * 60.0, 0.1)
        ledger = result.ledger["runs"]
        return {"robot_minutes": result.robot_seconds / 60, "operator_help": result.operator_help,
                "collisions": int(sum(r["collisions"] for r in ledger)), "runs": len(ledger),
                "coverage": {"minutes": marks.tolist(), "share": curve.tolist()}}

    # Not resumable: the coverage curve needs every run's true poses from one call (a killed session
    # is recorded again, a few CPU minutes).
    key = {"explore": plain_key(ex_cfg, ("checkpoint", "building", "policy", "out")), "short": source["fingerprint"]}
    if earlier_step is not None:
        key["before"] = earlier_step["fingerprint"]
    return step(where / "explore", f"explore {driver}", key, explore_work)


def operator_rows(cfg: ExploreBenchConfig, level: str, seed: int) -> tuple[dict, dict, list[dict]]:
    """(the long recording's pipeline result, the short one's, their rows)."""
    base = Path(cfg.out) / level / f"seed-{seed}"
    results = {}
    for name, runs in (("operator-long", cfg.runs), ("operator-short", cfg.operator_runs)):
        root = base / name
        pipe = pipeline_config(cfg, level, seed, root, runs=runs)
        if name == "operator-long":
            results[name] = run_methods(pipe, [cfg.method], root)
        else:  # evaluated on the long recording's pairs
            from lspe_offline.pipeline import dataset_step

            dataset, conv = dataset_step(pipe, root)
            folder, done = pretrain_step(pipe, root, METHODS[cfg.method].encoder, dataset, conv)
            row = method_steps(pipe, root, cfg.method, dataset, folder, done,
                               layouts_of=base / "operator-long" / "sim" / "bags")
            results[name] = {"root": str(root), "driving_minutes": conv.get("driving_minutes"),
                             "methods": {cfg.method: row}}
        res = results[name]
        res["sim_fingerprint"] = _done(root / "sim")["fingerprint"]
        res["pretrain_fingerprint"] = _done(root / f"pretrain-{METHODS[cfg.method].encoder}")["fingerprint"]
        res["methods"][cfg.method]["train_fingerprint"] = _done(root / cfg.method / "train")["fingerprint"]
    pairs_of = base / "operator-long" / "sim" / "bags"
    grid = building_grid(level, pairs_of, cfg.cell)
    rows = []
    for name, res in results.items():
        rows.append({"row": name, "level": level, "seed": seed, "summary": res["methods"][cfg.method]["summary"],
                     "driving_minutes": res["driving_minutes"], "evaluation": res["methods"][cfg.method]["evaluation"],
                     "dataset_coverage": dataset_coverage(grid, Path(res["root"]) / "sim" / "bags")})
    for ref, summary in reference_rows(pipeline_config(cfg, level, seed, base / "operator-long"),
                                       base / "operator-long", cfg.references, level, seed).items():
        rows.append({"row": f"scripted:{ref}", "level": level, "seed": seed, "summary": summary})
    return results["operator-long"], results["operator-short"], rows


def _done(folder: Path) -> dict[str, Any]:
    from lspe_offline.checkpoint import read_json

    return read_json(folder / "done.json")


def job_rows(cfg: ExploreBenchConfig, job: tuple[str, int, int]) -> list[dict[str, Any]]:
    """The rows of one (level, seed, phase) job (a top-level function, for a worker process)."""
    from lspe_offline.benchmark import start_job

    level, seed, phase = job
    start_job(level, seed, cfg.threads)
    long, short, rows = operator_rows(cfg, level, seed)
    if phase == 1:
        rows = []  # phase 0 reported them
    drivers = cfg.drivers[:cfg.first_drivers] if phase == 0 else cfg.drivers[cfg.first_drivers:]
    pairs_of = Path(long["root"]) / "sim" / "bags"
    for driver in drivers:
        rows.append(explore_row(cfg, level, seed, driver, short, long["driving_minutes"], pairs_of))
    return rows


def jobs_of(cfg: ExploreBenchConfig) -> list[tuple[str, int, int]]:
    phases = [0, 1] if len(cfg.drivers) > cfg.first_drivers else [0]
    return [(level, seed, phase) for level in cfg.levels for phase in phases for seed in cfg.seeds]


def run_explore_benchmark(cfg: ExploreBenchConfig, command: str) -> dict[str, Any]:
    """Every job of :func:`jobs_of`; results written after each (module docstring)."""
    from lspe_offline.benchmark import _follow_parent

    check(cfg)
    made = provenance.collect(command)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    started = time.perf_counter()
    rows: list[dict[str, Any]] = []
    jobs = jobs_of(cfg)
    if cfg.workers <= 1:
        for k, job in enumerate(jobs):
            log.info("explore benchmark %d/%d: %s seed %d phase %d", k + 1, len(jobs), *job)
            rows += job_rows(cfg, job)
            write_results(cfg, rows, time.perf_counter() - started, made)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(cfg.workers, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_follow_parent, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(job_rows, cfg, job): job for job in jobs}
            for k, future in enumerate(as_completed(futures)):
                log.info("explore benchmark %d/%d done: %s seed %d phase %d", k + 1, len(jobs), *futures[future])
                rows += future.result()
                write_results(cfg, rows, time.perf_counter() - started, made)
    return {"rows": rows, "seconds": time.perf_counter() - started,
            "paths": write_results(cfg, rows, time.perf_counter() - started, made)}


# --- results --------------------------------------------------------------------------------


def _stat(values: list[float], scale: float = 100.0) -> str:
    vals = [scale * float(v) for v in values if v is not None]
    if not vals:
        return "—"
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
    return f"{np.mean(vals):.1f} ± {std:.1f} ({len(vals)})"


def row_order(cfg: ExploreBenchConfig) -> list[tuple[str, str]]:
    labels = {"operator-short": f"operator, first {cfg.operator_runs} runs (short)",
              "operator-long": f"operator, {cfg.runs} runs (long)"}
    order = [("operator-short", labels["operator-short"])]
    order += [(f"explore:{d}", f"short + explored by {d}") for d in cfg.drivers]
    order += [("operator-long", labels["operator-long"])]
    return order + [(f"scripted:{r}", r) for r in cfg.references]


def write_results(cfg: ExploreBenchConfig, rows: list[dict[str, Any]], seconds: float,
                  made: dict[str, Any]) -> dict[str, Path]:
    out = Path(cfg.out)
    rows = sorted(rows, key=lambda r: (r["level"], r["seed"], r["row"]))
    levels = [lv for lv in cfg.levels if any(r["level"] == lv for r in rows)]

    def pick(name: str, level: str, key: str) -> list:
        return [r["summary"]["success_rate"] if key == "success" else r.get(key)
                for r in rows if r["row"] == name and r["level"] == level]

    commit = str(made.get("git", {}).get("commit"))[:12]
    dirty = " (dirty tree)" if made.get("git", {}).get("dirty") else ""
    lines = [(f"# Exploration benchmark (issue #24): {cfg.method} trained on an operator's recording, "
              f"or a short one plus the robot's own"),
             "",
             (f"Made by `{made.get('command')}` at commit `{commit}`{dirty} in {seconds / 60:.1f} min. "
              f"Target protocol, {cfg.odometry} odometry (origin per run), {cfg.eval_episodes} new start/goal "
              f"pairs per seed, the same pairs for every row of a (level, seed). Mean ± std over seeds "
              f"(ddof 1; the count in brackets)."
              + (f" Every explored row recorded in {cfg.explore_rounds} rounds, each after the first with "
                 f"the checkpoint and policy trained on the rounds before (`explore_rounds`)."
                 if cfg.explore_rounds > 1 else "")), ""]
    order = row_order(cfg)
    for title, key, scale in (("Success rate (%)", "success", 100.0),
                              ("Recorded driving (min)", "driving_minutes", 1.0),
                              ("Coverage of the free floor by the dataset's true poses (%)", "dataset_coverage", 100.0),
                              ("Operator help while exploring (runs that spent the collision budget)",
                               "operator_help", 1.0)):
        lines += [f"## {title}", "", "| row | " + " | ".join(levels) + " |", "|---|" + "---|" * len(levels)]
        for name, label in order:
            cells = [_stat(pick(name, lv, key), scale) for lv in levels]
            if any(c != "—" for c in cells):
                lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Coverage of the free floor while exploring (%), by robot minutes", ""]
    paths = {"markdown": out / "results.md", "json": out / "results.json"}
    for level in levels:
        curves = {d: [r["coverage_curve"] for r in rows if r["row"] == f"explore:{d}" and r["level"] == level]
                  for d in cfg.drivers}
        curves = {d: c for d, c in curves.items() if c}
        if not curves:
            continue
        marks, shares = common_marks(curves)
        lines += [f"{level}:", "", "| driver | " + " | ".join(f"{m:.3g} min" for m in marks) + " |",
                  "|---|" + "---|" * len(marks)]
        for d, a in shares.items():
            lines.append(f"| {d} | " + " | ".join(_stat(list(a[:, i])) for i in range(len(marks))) + " |")
        lines.append("")
        for ref in [d for d in ERF_DRIVERS if d in cfg.drivers]:
            gaps = coverage_gaps(rows, level, cfg.drivers, ref)
            if not gaps:
                continue
            lines += [(f"At {gaps[0]['minutes']:.3g} min, the {ref} driver's coverage against each other "
                       "driver's (percentage points; *spread*: the larger of the two std over seeds; *paired*: "
                       "the per-seed differences):"), "",
                      (f"| driver | {ref} | driver | {ref} − driver | spread | paired mean ± std | {ref} ahead by "
                       "more than the spread |"), "|---|---|---|---|---|---|---|"]
            for g in gaps:
                lines.append(f"| {g['driver']} | {g['erf']:.1f} | {g['other']:.1f} | {g['gap']:+.1f} | "
                             f"{g['spread']:.1f} | {g['paired']:+.1f} ± {g['paired_std']:.1f} ({g['seeds']}) | "
                             f"{'yes' if g['ahead'] else 'no'} |")
            lines.append("")
        paths[f"coverage_{level}"] = plot_coverage(marks, shares, out / f"coverage-{level}.png", level)
    lines += ["## Success of each driver's dataset against the operator's (paired, percentage points)", "",
              ("Per seed, short + explored minus short and minus long; the issue's target on hard: at least "
               "+20 over short and at least 0 against long."), "",
              "| level | driver | − short | − long | seeds |", "|---|---|---|---|---|"]
    for level in levels:
        for g in success_gaps(rows, level, cfg.drivers):
            lines.append(f"| {level} | {g['driver']} | {g['short']:+.1f} ± {g['short_std']:.1f} | "
                         f"{g['long']:+.1f} ± {g['long_std']:.1f} | {g['seeds']} |")
    lines += ["", "## Per seed (success %)", "", "| level | seed | " + " | ".join(n for n, _ in order) + " |",
              "|---|---|" + "---|" * len(order)]
    for level in levels:
        for seed in sorted({r["seed"] for r in rows if r["level"] == level}):
            cells = []
            for name, _ in order:
                mine = [r for r in rows if r["row"] == name and r["level"] == level and r["seed"] == seed]
                cells.append(f"{100 * mine[0]['summary']['success_rate']:.0f}" if mine else "—")
            lines.append(f"| {level} | {seed} | " + " | ".join(cells) + " |")
    lines += ["", "## Made by", "", f"- config: `{out / 'config.yaml'}`",
              f"- versions: {made.get('versions')}", f"- machine: {made.get('machine')}", ""]
    with atomic_path(paths["markdown"]) as tmp:
        tmp.write_text("\n".join(lines))
    with atomic_path(paths["json"]) as tmp:
        write_json(tmp, {"made": made, "config": to_dict(cfg), "seconds": seconds, "rows": rows})
    return paths


def success_gaps(rows: list[dict[str, Any]], level: str, drivers: list[str]) -> list[dict[str, Any]]:
    """Per driver of ``level``: the mean and std (ddof 1) over seeds of its row's success minus the short
    operator row's (``short``) and minus the long one's (``long``), in percentage points, over the seeds
    that hold all three."""
    rate = {(r["row"], r["seed"]): 100 * r["summary"]["success_rate"] for r in rows if r["level"] == level}
    gaps = []
    for driver in drivers:
        seeds = [s for (row, s) in rate if row == f"explore:{driver}"
                 and all((o, s) in rate for o in OPERATOR_ROWS)]
        if not seeds:
            continue
        g = {"driver": driver, "seeds": len(seeds)}
        for key, other in (("short", "operator-short"), ("long", "operator-long")):
            d = np.array([rate[(f"explore:{driver}", s)] - rate[(other, s)] for s in sorted(seeds)])
            g[key], g[f"{key}_std"] = float(d.mean()), float(d.std(ddof=1)) if len(d) > 1 else 0.0
        gaps.append(g)
    return gaps


def coverage_gaps(rows: list[dict[str, Any]], level: str, drivers: list[str],
                  reference: str = "erf") -> list[dict[str, Any]]:
    """The ``reference`` driver's coverage against each other driver's at the last minute mark every
    curve of ``level`` has, over the seeds both explored (percentage points): means, the larger of
    the two std over seeds (ddof 1), the paired per-seed differences, and whether the reference is
    ahead by more than that spread (the issue's "by more than the spread over seeds")."""
    curves = {d: {r["seed"]: r["coverage_curve"] for r in rows if r["row"] == f"explore:{d}" and r["level"] == level}
              for d in drivers}
    if not curves.get(reference) or not any(curves[d] for d in drivers if d != reference):
        return []
    marks, _ = common_marks({d: list(c.values()) for d, c in curves.items() if c})
    if not marks:
        return []
    mark = marks[-1]

    def at(curve: dict) -> float:
        return 100.0 * dict(zip((round(m, 6) for m in curve["minutes"]), curve["share"]))[mark]

    out = []
    for driver in drivers:
        if driver in (reference, *ERF_DRIVERS) or not curves[driver]:
            continue
        seeds = sorted(set(curves[reference]) & set(curves[driver]))
        if not seeds:
            continue
        mine = np.array([at(curves[reference][s]) for s in seeds])
        theirs = np.array([at(curves[driver][s]) for s in seeds])
        std = (lambda a: float(np.std(a, ddof=1)) if len(a) > 1 else 0.0)
        gap, spread = float(mine.mean() - theirs.mean()), max(std(mine), std(theirs))
        out.append({"driver": driver, "minutes": mark, "seeds": len(seeds), "erf": float(mine.mean()),
                    "other": float(theirs.mean()), "gap": gap, "spread": spread,
                    "paired": float((mine - theirs).mean()), "paired_std": std(mine - theirs),
                    "ahead": bool(len(seeds) > 1 and gap > spread)})
    return out


def common_marks(curves: dict[str, list[dict]]) -> tuple[list[float], dict[str, np.ndarray]]:
    """The minute marks every curve was read at (seeds explore for different minutes: each for as long
    as its own operator drove beyond the short recording), and each driver's (seeds, marks) shares."""
    keys = [{round(m, 6) for m in c["minutes"]} for cs in curves.values() for c in cs]
    marks = sorted(set.intersection(*keys))
    shares = {d: np.array([[dict(zip((round(m, 6) for m in c["minutes"]), c["share"]))[m] for m in marks]
                           for c in cs]) for d, cs in curves.items()}
    return marks, shares


def plot_coverage(marks: list[float], shares: dict[str, np.ndarray], path: Path, level: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for driver, share in shares.items():
        a = 100 * share
        mean, std = a.mean(0), a.std(0, ddof=1) if len(a) > 1 else np.zeros(a.shape[1])
        ax.plot(marks, mean, marker="o", label=f"{driver} ({len(a)} seeds)")
        ax.fill_between(marks, mean - std, mean + std, alpha=0.2)
    ax.set_xlabel("robot minutes explored")
    ax.set_ylabel("free floor cells visited (%)")
    ax.set_title(f"Exploration coverage, {level}: mean ± std over seeds")
    ax.set_ylim(0, 100)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path
