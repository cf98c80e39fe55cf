"""Diagnostic (issue #24): does a place bank thinned of the frames a robot recorded standing still
localise better? An explorer that pushes a wall records the same view for many steps; those copies
crowd the tracker's candidates (the most similar recorded places) around one place, right or wrong.

For each exploration-benchmark row asked for, its trained graph policy is evaluated on the row's pairs
(the policy's own tracker) with its bank as trained and thinned: a frame is kept when it lies at least
``--metres`` or ``--degrees`` (map pose) from the last kept frame of the bank (bank order: runs one after
another). Prints one JSON line per (row, threshold).

    python bench/bank_thinning.py --bench runs/bench-explore-tracker --rows explore-erf-tour --seeds 0
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from oracle_localisation import bench_evaluation, building_args, buildings, emit


def main() -> None:
    from lspe_offline.evaluation.agents import PolicyAgent
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.policy.inference import Policy
    from lspe_offline.policy.train import spaced_rows

    ap = building_args(__doc__.splitlines()[0])
    ap.add_argument("--rows", nargs="+", default=["explore-erf-tour"])
    ap.add_argument("--metres", nargs="+", type=float, default=[0.0, 0.1])
    ap.add_argument("--degrees", type=float, default=10.0)
    args = ap.parse_args()
    for row in args.rows:
        args.row = row
        for level, seed, root, _train, policy_dir, _cfg in buildings(args):
            for metres in args.metres:
                policy = Policy.load(policy_dir)
                planner = policy.module.planner
                # The bank holds no run ids: one sequence in bank order (runs one after another).
                bank_pose = planner.bank_pose.numpy().astype(np.float64)
                keep = spaced_rows(bank_pose, np.zeros(len(bank_pose)), metres, args.degrees) \
                    if metres > 0 else np.ones(len(bank_pose), dtype=bool)
                index = torch.from_numpy(np.flatnonzero(keep))
                planner.bank = planner.bank[index].contiguous()
                planner.bank_pose = planner.bank_pose[index].contiguous()
                ecfg = dataclasses.replace(bench_evaluation(args, root, level, seed), policy=str(policy_dir),
                                           progress=False)
                summary = rollout(ecfg, PolicyAgent(policy, str(policy_dir))).summary
                line = {"level": level, "seed": seed, "row": row, "metres": metres, "degrees": args.degrees,
                        "bank": int(keep.size), "kept": int(keep.sum()), "success": summary["success_rate"]}
                emit(line, args.out)


if __name__ == "__main__":
    main()
