"""Diagnostic (issue #22): how much of a trained graph policy's failure is its localisation?

For each (level, seed) of a finished benchmark folder, the ``lspe`` policy is evaluated on the
benchmark's own pairs (``--day same|changed``) in each of ``--modes`` (deployed and oracle by default):

- *as deployed*: its tracker localises it on its map from the camera; each step's estimate is compared
  with the truth put into the map's frame (a rigid fit of the same frames' true poses to the bank's
  map poses), and each restart of the tracker is counted with where it landed;
- *oracle*: the same policy with its pose estimate replaced, every step, by the truth in the map's
  frame (pulls and restarts off): what the map, the planner and the actor reach when localisation is
  perfect;
- *start*: the truth handed over for the first ``--start-steps`` steps only, then
  the tracker on its own (how much a right start is worth).

``--setting`` deploys one of ``bench/tune_planner.py``'s tracker settings (``track``, the policy's own,
by default) and ``--pair-seed`` draws other pairs than the benchmark's.

The policy's bank holds every frame of the runs its map joined (``map.json``'s ``runs_left_out``
are not in it), in the dataset's order; the script checks the count before it fits.

    python bench/oracle_localisation.py --bench runs/bench-target-days --levels hard --seeds 0 1
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from functools import partial
from pathlib import Path

import numpy as np
from tune_planner import setting

FAR = 1.0
"""An estimate more than this many metres from the truth is *off*."""


def map_alignment(truth: np.ndarray, bank_pose: np.ndarray) -> np.ndarray:
    """(x, y, yaw) A with A ∘ truth ≈ the bank's map poses: the map pipeline's own least-squares fit
    (:func:`lspe_offline.mapping.pose_graph.fit_alignment`), refitted three times without the frames
    more than 3 medians (at least 0.5 m) off."""
    from lspe_offline.mapping.pose_graph import fit_alignment
    from lspe_offline.se2 import compose

    keep = np.ones(len(truth), bool)
    for _ in range(4):
        a = fit_alignment(bank_pose[keep], truth[keep])
        res = np.linalg.norm(compose(a, truth)[:, :2] - bank_pose[:, :2], axis=1)
        keep = res < max(0.5, 3 * float(np.median(res)))
    return a


def building_args(description: str) -> argparse.ArgumentParser:
    """The arguments of a diagnostic over a benchmark's buildings: --bench, --levels, --seeds, --day, --out."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--levels", nargs="+", default=["hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--day", default="same", choices=["same", "changed"])
    ap.add_argument("--out", type=Path, default=None, help="append the JSON lines here")
    ap.add_argument("--pair-seed", type=int, default=None,
                    help="evaluate on pairs of seed PAIR_SEED + seed (default: the benchmark's own pairs)")
    ap.add_argument("--row", default=None,
                    help="a row of an exploration benchmark folder (bench/explore_success.py: operator-long, "
                         "operator-short, explore-erf-tour, ...) instead of a benchmark's lspe")
    return ap


def emit(line: dict, out: Path | None) -> None:
    """Print a diagnostic's JSON line, and append it to ``out`` when given."""
    print(json.dumps(line), flush=True)
    if out:
        with open(out, "a") as f:
            f.write(json.dumps(line) + "\n")


def bench_evaluation(args: argparse.Namespace, root: Path, level: str, seed: int):
    """The evaluation of (level, seed)'s rows in ``args.bench``: a benchmark's, or with ``--row`` an
    exploration benchmark's (every row on the long recording's pairs)."""
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.explore_benchmark import ExploreBenchConfig
    from lspe_offline.pipeline import evaluate_config

    kind = ExploreBenchConfig if args.row else BenchmarkConfig
    bench_cfg = from_dict(kind, load_yaml(args.bench / "config.yaml"), "config.yaml")
    pairs_of = root.parent / "operator-long" / "sim" / "bags" if args.row else None
    return evaluate_config(bench_cfg, root, level, seed, layouts_of=pairs_of)


def buildings(args: argparse.Namespace):
    """(level, seed, root, train folder, policy folder, train config) of each ``lspe`` policy asked for."""
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.policy.train import PolicyTrainConfig

    for level in args.levels:
        for seed in args.seeds:
            root = args.bench / level / f"seed-{seed}"
            root = root / args.row if args.row else root
            train = root / "lspe" / "train"
            cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
            yield level, seed, root, train, max((train / "policies").glob("step-*")), cfg


def bank_frames(train: Path, data, bank_size: int) -> np.ndarray:
    """[N] bool over the dataset's frames: those in the policy's bank (every frame of the runs its map
    joined, in the dataset's order). Stops when the count is not the bank's."""
    left_out = json.loads((train / "map.json").read_text()).get("runs_left_out") or []
    keep = ~np.isin(np.asarray(data.episode_index), left_out)
    if keep.sum() != bank_size:
        raise SystemExit(f"{train}: {keep.sum()} frames of joined runs, the bank holds {bank_size}")
    return keep


def truth_in_map(policy, train: Path, cfg):
    """(a function putting true poses into the policy's map frame, the fit's residual per bank frame in
    metres): :func:`map_alignment` of the bank's frames' true poses to their map poses."""
    from lspe_offline.data.sources import open_dataset
    from lspe_offline.se2 import compose

    data = open_dataset(cfg.data, policy.image_size, cfg.cache_dir)
    planner = policy.module.planner
    bank_pose = planner.bank_pose.numpy().astype(np.float64)
    truth = np.asarray(data.truth_pose, np.float64)[bank_frames(train, data, len(planner.bank))]
    align = map_alignment(truth, bank_pose)
    return partial(compose, align), np.linalg.norm(compose(align, truth)[:, :2] - bank_pose[:, :2], axis=1)


def main() -> None:
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.policy.inference import Policy

    ap = building_args(__doc__.splitlines()[0])
    ap.add_argument("--setting", default="track",
                    help="the tracker as deployed: one of bench/tune_planner.py's settings")
    ap.add_argument("--modes", nargs="+", default=["deployed", "oracle"], choices=["deployed", "oracle", "start"],
                    help="start: the truth handed over for the first --start-steps steps only, then the tracker")
    ap.add_argument("--start-steps", type=int, default=20)
    args = ap.parse_args()
    for level, seed, root, train, policy_dir, cfg in buildings(args):
        policy = Policy.load(policy_dir)
        planner = policy.module.planner
        in_map, fit = truth_in_map(policy, train, cfg)

        ecfg = dataclasses.replace(bench_evaluation(args, root, level, seed), policy=str(policy_dir),
                                   deploy_day=args.day, progress=False)
        if args.pair_seed is not None:
            ecfg = dataclasses.replace(ecfg, seed=args.pair_seed + seed)
        for key, value in setting(args.setting).items():
            setattr(planner, key, value)
        if planner.window and "oracle" in args.modes:
            raise SystemExit("the oracle mode hands the pose to the plain tracker: --modes deployed with a window")
        line = {"level": level, "seed": seed, "row": args.row or "lspe", "day": args.day, "setting": args.setting,
                "map_fit_median_m": round(float(np.median(fit)), 3)}
        for mode in args.modes:
            agent = TruthAgent(policy, str(policy_dir), in_map, oracle=mode != "deployed",
                               until=args.start_steps if mode == "start" else None)
            saved = planner.gain, planner.patience
            if mode == "oracle":
                planner.gain, planner.patience = 0.0, 1e9
            try:
                summary = rollout(ecfg, agent).summary
            finally:
                planner.gain, planner.patience = saved
            line[f"{mode}_success"] = summary["success_rate"]
            line[f"{mode}_collision_rate"] = round(summary["collision_rate"], 4)
            if mode != "oracle":
                pre = "" if mode == "deployed" else f"{mode}_"
                err = np.concatenate([np.asarray(e) for e in agent.errors if e])
                line[f"{pre}steps_off_share"] = round(float((err > FAR).mean()), 3)
                line[f"{pre}steps_error_median_m"] = round(float(np.median(err)), 2)
                line[f"{pre}restarts_per_episode"] = round(len(agent.restarts) / max(len(agent.errors), 1), 1)
                line[f"{pre}restarts_off_share"] = round(float(np.mean(np.asarray(agent.restarts) > FAR)), 3)
        emit(line, args.out)


class TruthAgent:
    """A :class:`~lspe_offline.evaluation.agents.PolicyAgent` that measures its tracker against the
    truth in the map's frame, or (``oracle``) hands the tracker the truth as its last estimate."""

    def __init__(self, policy, name: str, in_map, oracle: bool, until: int | None = None):
        from lspe_offline.evaluation.agents import PolicyAgent

        self.inner = PolicyAgent(policy, name)
        self.policy, self.name = policy, name
        self.bank_pose = policy.module.planner.bank_pose.numpy()
        self.in_map, self.oracle, self.until = in_map, oracle, until
        self.previous: dict[int, np.ndarray | None] = {}
        self.current: dict[int, list[float]] = {}
        self.errors: list[list[float]] = []
        self.restarts: list[float] = []

    def begin(self, slot, env, info) -> None:
        self.inner.begin(slot, env, info)
        self.previous[slot] = None
        self.current[slot] = []
        self.errors.append(self.current[slot])

    def act(self, slots, images, goals, states, infos):
        truths = {s: self.in_map(np.asarray(i["pose"], np.float64)) for s, i in zip(slots, infos)}
        if self.oracle:
            for s in slots:
                if self.previous[s] is not None and (self.until is None or len(self.current[s]) < self.until):
                    # The last step's truth as the last estimate: the tracker's own dead reckoning then
                    # brings it to this step, as it would its own estimate.
                    self.inner.memory[s][:5] = [*self.previous[s], 1.0, 0.0]
        actions = self.inner.act(slots, images, goals, states, infos)
        for s in slots:
            mem = self.inner.memory[s]
            error = float(np.hypot(*(mem[:2] - truths[s][:2])))
            self.current[s].append(error)
            # A restart puts the estimate on a recorded place's pose exactly (a pull moves it a share
            # of the way there, dead reckoning from where it was).
            if (len(self.current[s]) > 1 and (not self.oracle or self.until is not None)
                    and np.abs(self.bank_pose - mem[None, :3]).max(axis=1).min() < 1e-5):
                self.restarts.append(error)
            self.previous[s] = truths[s]
        return actions


if __name__ == "__main__":
    main()
