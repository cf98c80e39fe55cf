"""Scratch diagnostic of the start survey (issue #22; needs ``survey.patch`` applied, see README.md).

``record``: drive 50 changed-day tuning pairs for one survey only (63 steps of turning, then stop) and
keep the planner's inputs (place descriptor, velocity) and the truth in the map's frame. The others
read that recording:

- ``errors``: the start estimate's error at the turn's end, per window setting, and the first frame's;
- ``confidence``: per start, its error beside the consensus's support share and its ratio to the best
  support more than 1 m away (the ``r=`` test);
- ``cover``: per start, the nearest recorded place and the median rank of the true place's best
  match over the turn's frames.

``episodes`` drives the 50 pairs in full with ``--setting`` and prints each one's outcome.

    PYTHONPATH=<patched checkout>/bench:<patched checkout> python survey_starts.py record \\
        --bench /work/bench-runs/target-days --level medium --seed 0
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

STEPS = 64
"""Frames recorded per start: the 63 of the turn and the one its consensus is taken on."""


def load(bench: Path, level: str, seed: int):
    """(policy, its planner, its train folder) of the benchmark's ``lspe`` row."""
    from lspe_offline.policy.inference import Policy

    train = bench / level / f"seed-{seed}" / "lspe" / "train"
    policy = Policy.load(max((train / "policies").glob("step-*")))
    return policy, policy.module.planner, train


def use(planner, name: str) -> None:
    from tune_planner import setting

    for key, value in setting(name).items():
        setattr(planner, key, value)


def recording(args) -> tuple[torch.Tensor, ...]:
    rec = np.load(args.out / f"rec-{args.level}-{args.seed}-{args.pair_seed}.npz")
    return tuple(torch.from_numpy(rec[k]).float() for k in ("z", "v", "truth"))


def turned(planner, z: torch.Tensor, v: torch.Tensor, name: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(the estimate [E, 3], the memory) after the tracker ``name`` saw every recorded step."""
    use(planner, name)
    memory = torch.zeros(len(z), planner.memory_dim)
    with torch.no_grad():
        for t in range(z.shape[1]):
            est, memory = planner.track(z[:, t], v[:, t], memory)
    return est, memory


def changed_day(args, policy, train, **changes):
    """(a function putting true poses into the policy's map frame, the evaluation of the changed day's
    tuning pairs of pair seed ``--pair-seed`` + seed, with ``changes``)."""
    from oracle_localisation import truth_in_map

    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.train import PolicyTrainConfig

    cfg = from_dict(PolicyTrainConfig, load_yaml(train / "config.yaml"), "config.yaml")
    in_map, _ = truth_in_map(policy, train, cfg)
    bench_cfg = from_dict(BenchmarkConfig, load_yaml(args.bench / "config.yaml"), "config.yaml")
    root = args.bench / args.level / f"seed-{args.seed}"
    ecfg = evaluate_config(bench_cfg, root, args.level, args.seed)
    return in_map, dataclasses.replace(ecfg, policy=str(train), deploy_day="changed", progress=False,
                                       seed=args.pair_seed + args.seed, **changes)


def record(args) -> None:
    from lspe_offline.evaluation.agents import PolicyAgent
    from lspe_offline.evaluation.rollout import rollout

    policy, planner, train = load(args.bench, args.level, args.seed)
    in_map, ecfg = changed_day(args, policy, train, episodes=50, max_steps=STEPS)
    use(planner, f"win:w={STEPS},v=2,g=0,p=100000,l={STEPS - 1}")
    log: dict[int, list] = {}
    now: dict = {}
    track = planner.track

    def logged(z, velocity, memory):
        for i, slot in enumerate(now["slots"]):
            log.setdefault(now["episode"][slot], []).append((z[i].numpy().copy(), velocity[i].numpy().copy(),
                                                             now["truth"][slot]))
        return track(z, velocity, memory)

    planner.track = logged

    class Recorder:
        def __init__(self):
            self.inner, self.name = PolicyAgent(policy, str(train)), str(train)
            self.episode: dict[int, int] = {}  # slot -> the episode it runs
            self.begun = 0

        def begin(self, slot, env, info):
            self.inner.begin(slot, env, info)
            self.episode[slot] = self.begun
            self.begun += 1

        def act(self, slots, images, goals, states, infos):
            now.update(slots=slots, episode=self.episode,
                       truth={s: in_map(np.asarray(i["pose"], np.float64)) for s, i in zip(slots, infos)})
            return self.inner.act(slots, images, goals, states, infos)

    rollout(ecfg, Recorder())
    arrays = {k: np.stack([np.stack([step[i] for step in log[e]]) for e in sorted(log)])
              for i, k in enumerate(("z", "v", "truth"))}
    args.out.mkdir(parents=True, exist_ok=True)
    np.savez(args.out / f"rec-{args.level}-{args.seed}-{args.pair_seed}.npz", **arrays)


def errors(args) -> None:
    _, planner, _ = load(args.bench, args.level, args.seed)
    z, v, truth = recording(args)
    end = truth[:, -1]

    def line(name, est, true):
        d = torch.linalg.vector_norm(est[:, :2] - true[:, :2], dim=1).numpy()
        yaw = np.degrees(np.abs(np.angle(np.exp(1j * (est[:, 2] - true[:, 2]).numpy()))))
        print(f"{name:34s} median {np.median(d):.2f} m, > 1 m {100 * (d > 1).mean():3.0f} %, "
              f"heading median {np.median(yaw):4.1f}°, > 10° {100 * (yaw > 10).mean():3.0f} %")

    for votes, temperature in [(1, 0.05), (2, 0.05), (4, 0.05), (8, 0.05), (16, 0.05), (8, 0.02), (8, 0.1)]:
        est, _ = turned(planner, z, v, f"win:w={STEPS},v={votes},g=0,p=100000,l={STEPS - 1},t={temperature}")
        line(f"consensus, {votes} votes, t={temperature}", est, end)
    line("the first frame's best match", planner.localise(z[:, 0]), truth[:, 0])


def confidence(args) -> None:
    _, planner, _ = load(args.bench, args.level, args.seed)
    z, v, truth = recording(args)
    est, memory = turned(planner, z, v, f"win:w={STEPS},v=2,g=0,p=100000,l={STEPS - 1}")
    window = memory[:, 7:7 + 4 * STEPS * 2].reshape(len(z), -1, 4)
    with torch.no_grad():
        support = planner.support(window[..., :3], window)
        far = torch.linalg.vector_norm(window[..., :2] - est[:, None, :2], dim=-1) > 1.0
        second = torch.where(far, support, torch.zeros_like(support)).max(1).values
    best = support.max(1).values
    error = torch.linalg.vector_norm(est[:, :2] - truth[:, -1, :2], dim=1)
    ratio = best / second.clamp_min(1e-6)
    for i in torch.argsort(-ratio):
        print(f"error {error[i]:5.2f} m  support share {best[i] / window[i, :, 3].sum():.2f}  ratio {ratio[i]:6.2f}")


def cover(args) -> None:
    _, planner, _ = load(args.bench, args.level, args.seed)
    z, v, truth = recording(args)
    end = truth[:, -1]
    est, _ = turned(planner, z, v, f"win:w={STEPS},v=2,g=0,p=100000,l={STEPS - 1}")
    with torch.no_grad():
        nearest = torch.cdist(end[:, :2], planner.bank_pose[:, :2]).min(1).values
        for e in range(len(z)):
            sims = planner.similarity(z[e])
            close = torch.linalg.vector_norm(planner.bank_pose[:, :2] - end[e, :2], dim=1) < 0.5
            true_best = sims[:, close].max(1).values if close.any() else torch.full((len(sims),), -1.0)
            rank = float((sims > true_best[:, None]).sum(1).float().median())
            error = float(torch.linalg.vector_norm(est[e, :2] - end[e, :2]))
            print(f"error {error:5.2f} m  nearest recorded place {nearest[e]:4.2f} m  "
                  f"median rank of the true place {rank:6.0f}")


def episodes(args) -> None:
    """Each of the 50 changed-day tuning pairs driven with ``--setting``: its outcome, steps, step limit,
    collisions and the tracker's error against the truth, one JSON line each."""
    import json

    from oracle_localisation import TruthAgent

    from lspe_offline.evaluation.rollout import rollout

    policy, planner, train = load(args.bench, args.level, args.seed)
    in_map, ecfg = changed_day(args, policy, train)
    use(planner, args.setting)
    starts: list[np.ndarray] = []

    class Agent(TruthAgent):
        def begin(self, slot, env, info):
            super().begin(slot, env, info)
            starts.append(np.asarray(info["pose"])[:2].copy())

    agent = Agent(policy, str(train), in_map, oracle=False)
    for episode in rollout(ecfg, agent).episodes:
        error = np.asarray(agent.errors[int(np.argmin([np.linalg.norm(s - episode.poses[0][:2]) for s in starts]))])
        print(json.dumps({"index": episode.index, "success": bool(episode.success), "steps": episode.steps,
                          "max_steps": episode.max_steps, "collisions": episode.collisions,
                          "err63": float(error[min(STEPS - 1, len(error) - 1)]),
                          "err_median": float(np.median(error)), "off": float((error > 1).mean())}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["record", "errors", "confidence", "cover", "episodes"])
    ap.add_argument("--bench", type=Path, required=True)
    ap.add_argument("--level", default="medium")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pair-seed", type=int, default=1000)
    ap.add_argument("--out", type=Path, default=Path("."), help="where the recordings are kept")
    ap.add_argument("--setting", default="win:w=240,v=2", help="episodes: the tracker, as tune_planner spells it")
    args = ap.parse_args()
    modes = {"record": record, "errors": errors, "confidence": confidence, "cover": cover, "episodes": episodes}
    modes[args.mode](args)


if __name__ == "__main__":
    main()
