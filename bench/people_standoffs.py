"""Diagnostic (issue #22): how many changed-day failures of a finished benchmark end in a stand-off with a person?

Reads each ``lspe_changed`` evaluation's own ``trajectories.npz`` (the robot's true pose every step) and
walks that episode's people again beside it: a changed day is drawn from the evaluation's seed and the
episode (:func:`~lspe_offline.evaluation.rollout.deployment_day_of`), and a person's walk depends only
on where the robot stood (:meth:`~lspe_offline.sim.appearance.Walker.advance`), so the people of the
evaluation come out again without evaluating anything. Per episode it counts the steps a person waited
for the robot, the steps the robot spent in contact with one, and the share of the last 150 steps a
person stood within 1 m: a failure where that share is above a half *ended in a stand-off*.

``--patience`` replays people with another patience than today's
(:data:`~lspe_offline.sim.appearance.PATIENCE`): ``inf`` for a run evaluated before people turned back
(2026-12-24), whose people waited for as long as the robot stood in their way.

    python bench/people_standoffs.py --bench runs/bench-target-days --levels hard medium --out standoffs.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from people_blocks import NEAR

END = 150
"""The last steps of an episode looked at for a stand-off."""


def episode_people(cfg, episode: dict, pair: dict, trajectory: np.ndarray) -> dict:
    """Waiting, contact and nearness of ``episode``'s people beside its ``trajectory`` [T + 1, 3]."""
    from lspe_offline.evaluation.rollout import deployment_day_of
    from lspe_offline.sim.appearance import PERSON_RADIUS
    from lspe_offline.sim.env import CONTROL_DT
    from lspe_offline.sim.layout import AGENT_RADIUS

    day = deployment_day_of(cfg, episode["episode"], episode["layout_seed"], SimpleNamespace(**pair))
    steps = len(trajectory) - 1
    nearest, waiting = np.full(steps, np.inf), np.zeros(steps, bool)
    for k in range(steps):  # as NavEnv.step: people walk beside the pose the robot stands at, then it moves
        for w in day.people:
            before = w.travelled
            w.advance(CONTROL_DT, trajectory[k])
            waiting[k] |= w.travelled == before
            nearest[k] = min(nearest[k], float(np.linalg.norm(w.position - trajectory[k, :2])))
    return {"success": bool(episode["success"]), "steps": steps, "wait_steps": int(waiting.sum()),
            "contact_steps": int((nearest < AGENT_RADIUS + PERSON_RADIUS + 0.12).sum()),
            "near_at_end": float(np.mean(nearest[-END:] < NEAR)) if steps else 0.0}


def main() -> None:
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.rollout import EvaluateConfig
    from lspe_offline.sim import appearance

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--levels", nargs="+", default=["hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--row", default="lspe_changed", help="the benchmark row whose evaluations to read")
    ap.add_argument("--patience", type=float, default=appearance.PATIENCE,
                    help="seconds a person waits before turning back (inf: never; runs before 2026-12-24)")
    ap.add_argument("--out", type=Path, default=None, help="write every episode's counts here (JSON)")
    args = ap.parse_args()
    appearance.PATIENCE = args.patience  # Walker.advance reads the module's value at each step
    rows = []
    for level in args.levels:
        for seed in args.seeds:
            ev = args.bench / level / f"seed-{seed}" / args.row / "evaluate"
            metrics = json.loads((ev / "metrics.json").read_text())
            if metrics["summary"].get("deploy_day") != "changed":
                raise SystemExit(f"{ev}: not a changed deployment day's evaluation")
            cfg = from_dict(EvaluateConfig, load_yaml(ev / "config.yaml"), str(ev / "config.yaml"))
            with np.load(ev / "trajectories.npz") as trajectories:
                for episode, pair in zip(metrics["episodes"], metrics["pairs"], strict=True):
                    counts = episode_people(cfg, episode, pair, trajectories[f"episode_{episode['episode']}"])
                    rows.append({"level": level, "seed": seed, "episode": episode["episode"], **counts})
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
    for level in args.levels:
        here = [r for r in rows if r["level"] == level]
        failed = [r for r in here if not r["success"]]
        standoff = [r for r in failed if r["near_at_end"] > 0.5]
        waits = sorted(r["wait_steps"] for r in standoff)
        print(json.dumps({"level": level, "patience_s": args.patience, "episodes": len(here),
                          "failed": len(failed), "ended_in_a_standoff": len(standoff),
                          "standoff_wait_steps_median": float(np.median(waits)) if waits else 0.0,
                          "failed_with_a_wait": sum(r["wait_steps"] > 0 for r in failed),
                          "succeeded_with_a_wait": sum(r["wait_steps"] > 0 for r in here if r["success"])}))


if __name__ == "__main__":
    main()
