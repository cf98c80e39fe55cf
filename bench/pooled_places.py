"""Diagnostic (issue #22): place descriptors pooled over the last few frames, on a benchmark's policies.

A frame a driving robot sees (turning, near a wall, a person in front) is often unlike any recorded
one (``bench/oracle_localisation.py``: the tracker's estimate is more than 1 m off on about half the
steps). Pooling over a few frames, as SeqSLAM does with sequences, smooths out a frame that is
unlike its neighbours. Here the pooling is an exponential moving average of the unit place
descriptors with weight ``--alpha`` on the newest frame: on the robot per run, and in the bank along
each recorded run, in the order it was recorded (the bank holds every frame of the runs its map
joined, in the dataset's order; the script checks the count). ``--alpha 1`` is the policy as it is.

The policy's planner is switched in memory (nothing is written); it is evaluated on ``--pair-seed``
+ seed pairs (0: the benchmark's own) on the ``--day``. One JSON line per (level, seed, alpha).

    python bench/pooled_places.py --bench runs/bench-target-days --levels hard --seeds 0 1 2 \\
        --alphas 1 0.3 --pair-seed 2000 --day same
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import torch


def pooled_bank(bank: np.ndarray, episode: np.ndarray, alpha: float) -> np.ndarray:
    """Unit rows of the per-run moving average of ``bank`` [N, D] (rows in recorded order)."""
    out = np.empty_like(bank)
    acc = bank[0]
    for i in range(len(bank)):
        acc = bank[i] if i == 0 or episode[i] != episode[i - 1] else alpha * bank[i] + (1 - alpha) * acc
        out[i] = acc / max(float(np.linalg.norm(acc)), 1e-6)
    return out


class PooledAgent:
    """A :class:`~lspe_offline.evaluation.agents.PolicyAgent` whose planner's place descriptor is the
    moving average of each slot's frames since its episode began."""

    def __init__(self, policy, name: str, alpha: float):
        from lspe_offline.evaluation.agents import PolicyAgent
        from lspe_offline.policy.planner import unit_rows

        self.inner = PolicyAgent(policy, name)
        self.policy, self.name, self.alpha = policy, name, alpha
        self.slots: list[int] = []
        self.pooled: dict[int, torch.Tensor] = {}
        planner = policy.module.planner
        plain = planner.place_descriptor

        def place_descriptor(obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
            rows = unit_rows(plain(obs, z).float(), planner.feature_mean, planner.feature_std)
            out = []
            for row, slot in zip(rows, self.slots):
                last = self.pooled.get(slot)
                self.pooled[slot] = row if last is None else self.alpha * row + (1 - self.alpha) * last
                out.append(self.pooled[slot])
            return torch.stack(out)

        planner.place_descriptor = place_descriptor

    def begin(self, slot, env, info) -> None:
        self.inner.begin(slot, env, info)
        self.pooled.pop(slot, None)

    def act(self, slots, images, goals, states, infos):
        self.slots = list(slots)
        return self.inner.act(slots, images, goals, states, infos)


def main() -> None:
    from oracle_localisation import bank_frames, building_args, buildings  # bench/, beside this script

    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.data.sources import open_dataset
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.inference import Policy

    ap = building_args(__doc__.splitlines()[0])
    ap.add_argument("--alphas", nargs="+", type=float, default=[1.0, 0.3])
    ap.add_argument("--pair-seed", type=int, default=2000, help="pairs' seed less the benchmark seed (0: its own)")
    args = ap.parse_args()
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(args.bench / "config.yaml"), "config.yaml")
    for level, seed, root, train, policy_dir, cfg in buildings(args):
        episode = None
        for alpha in args.alphas:
            policy = Policy.load(policy_dir)
            planner = policy.module.planner
            if not (bool((planner.feature_mean == 0).all()) and bool((planner.feature_std == 1).all())):
                # The pooled rows go through the planner's own standardisation again: only the
                # learned descriptor's (none) leaves a unit row as it is.
                raise SystemExit(f"{policy_dir}: pooling is written for the learned place descriptor")
            if alpha < 1:
                if episode is None:
                    data = open_dataset(cfg.data, policy.image_size, cfg.cache_dir)
                    episode = np.asarray(data.episode_index)[bank_frames(train, data, len(planner.bank))]
                planner.bank.copy_(torch.from_numpy(pooled_bank(planner.bank.numpy(), episode, alpha)))
            ecfg = dataclasses.replace(evaluate_config(bench_cfg, root, level, seed), policy=str(policy_dir),
                                       deploy_day=args.day, seed=args.pair_seed + seed, progress=False)
            summary = rollout(ecfg, PooledAgent(policy, str(policy_dir), alpha)).summary
            line = {"level": level, "seed": seed, "day": args.day, "pair_seed": args.pair_seed,
                    "alpha": alpha, "success": summary["success_rate"]}
            print(json.dumps(line), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(line) + "\n")


if __name__ == "__main__":
    main()
