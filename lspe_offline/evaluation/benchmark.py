"""The paper's comparison reproduced: every method × level × seed, through one pipeline.

For each level and seed, :func:`lspe_offline.pipeline.run_methods` simulates
one training dataset that all methods share, pretrains each encoder once, and
relabels, trains and evaluates each method (see :mod:`lspe_offline.pipeline`
for the methods and the step reuse). Scripted reference rows (the oracle
following the shortest path, a random policy) run on the same held-out
layouts, to show where the ceiling and the floor are.

Outputs in ``out``:

``results.json``      every run's summary and learning curve, and the aggregate table;
``results.md``        Table 1 form: success rate, mean ± std over seeds, per method × level
                      (and SPL and coverage tables beneath);
``bars.png``          success rate per method and level;
``learning_curve.png`` success rate vs policy training steps, mean ± std over seeds;
``config.yaml``       the resolved :class:`BenchmarkConfig`.

Standard deviations are over seeds with ``ddof = 1`` (0 with one seed); each
seed's number is itself a mean over ``eval_episodes`` held-out layouts.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from lspe_offline.checkpoint import atomic_path, write_json
from lspe_offline.config import save_config, to_dict
from lspe_offline.errors import LspeError
from lspe_offline.evaluation import plots
from lspe_offline.pipeline import (METHODS, PipelineConfig, ScaleConfig, check_scale, plain_key, run_methods,
                                   step)

log = logging.getLogger(__name__)

LEVEL_NAMES = ("easy", "medium", "hard")
REFERENCES = {"oracle": "oracle (shortest path)", "greedy": "greedy (goal vector only)", "random": "random",
              "still": "still"}
METRICS = (("success_rate", "Success rate (%)", 100.0), ("spl", "SPL (%)", 100.0),
           ("coverage", "Coverage of the free floor (%)", 100.0))


@dataclasses.dataclass
class BenchmarkConfig(ScaleConfig):
    """``lspe-offline benchmark``: methods × levels × seeds, sizes shared by every run."""

    out: Path = Path("runs/benchmark")
    """Output folder; finished steps found under it are reused."""
    levels: list[str] = dataclasses.field(default_factory=lambda: list(LEVEL_NAMES))
    """Simulator levels (easy, medium, hard)."""
    seeds: list[int] = dataclasses.field(default_factory=lambda: [0, 1, 2])
    """Seeds: one dataset, one training and one set of held-out layouts each."""
    methods: list[str] = dataclasses.field(default_factory=lambda: list(METHODS))
    """Methods to compare: lspe, lspe_wo_erf, lspe_w_msd, rnd, icm, no_bonus."""
    references: list[str] = dataclasses.field(default_factory=lambda: ["oracle", "random"])
    """Scripted reference rows on the same layouts: oracle, greedy, random, still."""


def check(cfg: BenchmarkConfig) -> None:
    """Raise :class:`LspeError` naming the first field that cannot work."""
    for name, values, known in (("levels", cfg.levels, LEVEL_NAMES), ("methods", cfg.methods, METHODS),
                                ("references", cfg.references, REFERENCES)):
        bad = [v for v in values if v not in known]
        if bad:
            raise LspeError(f"benchmark config field '{name}': unknown {', '.join(map(str, bad))}; "
                            f"known: {', '.join(known)}")
    if not cfg.levels or not cfg.seeds or not cfg.methods:
        raise LspeError("benchmark config: levels, seeds and methods must each name at least one")
    check_scale(cfg)
    if len(set(cfg.seeds)) != len(cfg.seeds):
        raise LspeError(f"benchmark config field 'seeds': repeated seed in {cfg.seeds}")


def _mean_std(values: list[float]) -> tuple[float, float, int]:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return (float("nan"), 0.0, 0)
    std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
    return (float(np.mean(vals)), std, len(vals))


def reference_rows(cfg: BenchmarkConfig, level: str, seed: int, root: Path) -> dict[str, dict[str, Any]]:
    """Scripted policies on the held-out layouts of (level, seed); reused when measured alike."""
    from lspe_offline.evaluation.rollout import EvaluateConfig, evaluate

    rows = {}
    for name in cfg.references:
        ev_cfg = EvaluateConfig(policy=f"scripted:{name}", level=level, episodes=cfg.eval_episodes,
                                seed=seed, out=root / "reference" / name, image_size=cfg.image_size,
                                max_steps=cfg.eval_max_steps, num_envs=cfg.num_envs,
                                threads=cfg.threads, progress=cfg.progress)
        # layouts_of is always empty for references (held-out layouts): not part of the key.
        done = step(ev_cfg.out, f"reference {name}", {"evaluate": plain_key(ev_cfg, ("layouts_of",))},
                    lambda folder, c=ev_cfg: {"summary": evaluate(c)[0].summary})
        rows[name] = done["summary"]
    return rows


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
    return {"table": table, "curves": curves, "train_layouts": train_layouts}


def row_label(row: str) -> str:
    if row.startswith("scripted:"):
        return REFERENCES[row.split(":", 1)[1]]
    return METHODS[row].label


def markdown(cfg: BenchmarkConfig, agg: dict[str, Any], seconds: float, command: str) -> str:
    """results.md: the Table 1 form, then SPL and coverage, then how it was made."""
    lines = [f"# Benchmark: {len(cfg.methods)} methods × {len(cfg.levels)} levels × {len(cfg.seeds)} seeds",
             "",
             (f"Made {_dt.date.today().isoformat()} by `{command}` in {seconds / 60:.1f} min "
             f"({platform.machine()}, {platform.python_version()}). Mean ± std over seeds "
             f"{', '.join(map(str, cfg.seeds))}; each seed is {cfg.eval_episodes} held-out layouts "
             f"(never in the training bags), {cfg.eval_max_steps} control steps each."),
             ""]
    for key, title, scale in METRICS:
        lines += [f"## {title}", "", "| method | " + " | ".join(cfg.levels) + " |",
                  "|---|" + "---|" * len(cfg.levels)]
        for row, per_level in agg["table"].items():
            cells = []
            for level in cfg.levels:
                mean, std, n = per_level[level][key]
                cells.append("n/a" if n == 0 else f"{scale * mean:.1f} ± {scale * std:.1f}")
            lines.append(f"| {row_label(row)} | " + " | ".join(cells) + " |")
        lines.append("")
    if any(n for per_level in agg.get("train_layouts", {}).values() for _, _, n in per_level.values()):
        lines += [f"## Success in the training layouts (%): a sanity row, {cfg.train_layout_episodes} "
                  f"episodes each", "",
                  "Not a result: the layouts the recorded runs went through (start poses differ). A "
                  "method low here has not fit its own data; one high here and low above does not "
                  "generalise to new floor plans.", "",
                  "| method | " + " | ".join(cfg.levels) + " |", "|---|" + "---|" * len(cfg.levels)]
        for row, per_level in agg["train_layouts"].items():
            cells = ["n/a" if per_level[lv][2] == 0
                     else f"{100 * per_level[lv][0]:.1f} ± {100 * per_level[lv][1]:.1f}" for lv in cfg.levels]
            lines.append(f"| {row_label(row)} | " + " | ".join(cells) + " |")
        lines.append("")
    sizes = {k: v for k, v in to_dict(cfg).items() if k in {f.name for f in dataclasses.fields(ScaleConfig)}}
    lines += ["## Sizes", "", "```", *(f"{k}: {v}" for k, v in sizes.items()), "```", ""]
    return "\n".join(lines)


def write_results(cfg: BenchmarkConfig, runs: list[dict[str, Any]], seconds: float,
                  command: str) -> dict[str, Path]:
    """All four artifacts from the runs so far (called after every level × seed, so partial results show)."""
    out = Path(cfg.out)
    agg = aggregate(cfg, runs)
    results = {"config": to_dict(cfg), "command": command, "seconds": seconds,
               "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
               "labels": {row: row_label(row) for row in agg["table"]},
               "table": {row: {lv: {m: {"mean": v[0], "std": v[1], "n": v[2]} for m, v in per.items()}
                               for lv, per in levels.items()} for row, levels in agg["table"].items()},
               "curves": agg["curves"], "runs": runs}
    paths = {"results": out / "results.json", "markdown": out / "results.md",
             "bars": out / "bars.png", "learning_curve": out / "learning_curve.png"}
    with atomic_path(paths["results"]) as tmp:
        write_json(tmp, results)
    with atomic_path(paths["markdown"]) as tmp:
        tmp.write_text(markdown(cfg, agg, seconds, command))
    bars = {row_label(row): {lv: v["success_rate"][:2] for lv, v in levels.items()}
            for row, levels in agg["table"].items()}
    plots.bar_chart(bars, paths["bars"], title="success rate on held-out layouts (mean ± std over seeds)")
    plots.learning_curve(agg["curves"], paths["learning_curve"])
    return paths


def run_benchmark(cfg: BenchmarkConfig, command: str = "lspe-offline benchmark") -> dict[str, Any]:
    """Every level × seed × method; returns results.json's content plus the artifact paths."""
    check(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out)
    started = time.perf_counter()
    runs: list[dict[str, Any]] = []
    sizes = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(ScaleConfig)}
    total = len(cfg.levels) * len(cfg.seeds)
    paths: dict[str, Path] = {}
    for k, (level, seed) in enumerate((lv, s) for lv in cfg.levels for s in cfg.seeds):
        root = out / level / f"seed-{seed}"
        log.info("benchmark %d/%d: %s seed %d under %s", k + 1, total, level, seed, root)
        pipe_cfg = PipelineConfig(**sizes, method=cfg.methods[0], level=level, seed=seed, out=root)
        result = run_methods(pipe_cfg, list(cfg.methods), root)
        for name, row in result["methods"].items():
            runs.append({"row": name, "level": level, "seed": seed, "summary": row["summary"],
                         "curve": row["curve"], "seconds": row["seconds"], "evaluation": row["evaluation"],
                         "train_layouts": row.get("train_layouts")})
        for name, summary in reference_rows(cfg, level, seed, root).items():
            runs.append({"row": f"scripted:{name}", "level": level, "seed": seed, "summary": summary,
                         "curve": []})
        paths = write_results(cfg, runs, time.perf_counter() - started, command)
    seconds = time.perf_counter() - started
    paths = write_results(cfg, runs, seconds, command)
    log.info("benchmark done in %.1f min: %s", seconds / 60, paths["markdown"])
    return {"runs": runs, "seconds": seconds, "paths": paths}
