"""Diagnostic (issue #22): a tracker's localisation error along driven episodes, replayed open loop.

Closed-loop success spreads ±6.5 points per 50-pair evaluation, and rollouts are chaotic: a tracker
variant's effect drowns. This script separates localisation from driving:

- ``record``: each (level, seed)'s ``lspe`` policy drives the benchmark's evaluation (``--day``,
  ``--pair-seed``) as deployed; every step's achieved velocity, true pose in the map's frame (as in
  bench/oracle_localisation.py) and the frame's ``--keep`` most similar bank places (indices and
  similarities) are written to ``<rec>/<level>-<seed>-<day>.npz``;
- ``views``: what the recorded steps were: the share of steps whose true place (a bank frame within
  1 m and 45° of the truth) is the best match, among the 8 and the 64 best; the share of steps
  backing off, turning fast or driving straight, and how often the best match is right on each,
  beside the same shares of the recording the bank was made from;
- ``replay``: tracker settings of bench/tune_planner.py are run on those recorded steps (the
  planner's own ``track``, fed the recorded similarities, all episodes as one batch) and the
  estimate is compared with the truth: median error, the share of steps more than 1 m off.
  ``--truth-start`` hands the tracker the true pose on the first step (``win:w=0,g=0,p=100000``
  then measures dead reckoning alone).

The replay of ``track`` gives the recorded estimates again, step for step (the check that it replays
what drove). Results: ``bench/results/localisation-replay-2026-12-23/``.

    python bench/localisation_replay.py record --bench runs/bench-target-days --levels medium --day changed \
        --pair-seed 1000 --rec runs/rec
    python bench/localisation_replay.py replay --bench runs/bench-target-days --levels medium --day changed \
        --rec runs/rec --settings track win:w=60
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
from oracle_localisation import FAR, building_args, buildings, truth_in_map
from tune_planner import setting


class Recorder:
    """A PolicyAgent that records, per episode, each step's velocity, truth (map frame) and best matches."""

    def __init__(self, policy, name: str, in_map, keep: int):
        from lspe_offline.evaluation.agents import PolicyAgent

        self.inner = PolicyAgent(policy, name)
        self.policy, self.name = policy, name
        self.planner = policy.module.planner
        self.in_map, self.keep = in_map, keep
        self.episodes: list[dict[str, list]] = []
        self.current: dict[int, dict[str, list]] = {}
        self.captured: list[torch.Tensor] = []
        similarity = self.planner.similarity

        def spy(z):
            sims = similarity(z)
            self.captured.append(sims)
            return sims

        self.planner.similarity = spy

    def begin(self, slot, env, info) -> None:
        self.inner.begin(slot, env, info)
        self.current[slot] = {"velocity": [], "truth": [], "index": [], "sim": [], "estimate": []}
        self.episodes.append(self.current[slot])

    def act(self, slots, images, goals, states, infos):
        self.captured.clear()
        actions = self.inner.act(slots, images, goals, states, infos)
        sims = self.captured[-1]
        top_sim, top_index = sims.topk(self.keep, dim=1)
        for row, (s, info) in enumerate(zip(slots, infos)):
            ep = self.current[s]
            ep["velocity"].append(np.asarray(states[row], np.float32)[:2])
            ep["truth"].append(self.in_map(np.asarray(info["pose"], np.float64)))
            ep["index"].append(top_index[row].numpy())
            ep["sim"].append(top_sim[row].numpy())
            ep["estimate"].append(self.inner.memory[s][:3].copy())
        return actions


def record(args) -> None:
    from lspe_offline.benchmark import BenchmarkConfig
    from lspe_offline.config import from_dict, load_yaml
    from lspe_offline.evaluation.rollout import rollout
    from lspe_offline.pipeline import evaluate_config
    from lspe_offline.policy.inference import Policy

    bench_cfg = from_dict(BenchmarkConfig, load_yaml(args.bench / "config.yaml"), "config.yaml")
    args.rec.mkdir(parents=True, exist_ok=True)
    for level, seed, root, train, policy_dir, cfg in buildings(args):
        policy = Policy.load(policy_dir)
        in_map, _ = truth_in_map(policy, train, cfg)
        ecfg = dataclasses.replace(evaluate_config(bench_cfg, root, level, seed), policy=str(policy_dir),
                                   deploy_day=args.day, progress=False)
        if args.pair_seed is not None:
            ecfg = dataclasses.replace(ecfg, seed=args.pair_seed + seed)
        agent = Recorder(policy, str(policy_dir), in_map, args.keep)
        ev = rollout(ecfg, agent)
        arrays = {}
        for i, ep in enumerate(agent.episodes):
            for key, rows in ep.items():
                arrays[f"{i}/{key}"] = np.stack(rows)
        arrays["success"] = np.asarray([e.success for e in ev.episodes], bool)
        path = args.rec / f"{level}-{seed}-{args.day}.npz"
        np.savez_compressed(path, **arrays)
        print(json.dumps({"level": level, "seed": seed, "day": args.day, "episodes": len(agent.episodes),
                          "success": ev.summary["success_rate"], "file": str(path)}), flush=True)


def episodes(rec) -> list[dict[str, np.ndarray]]:
    """The recorded episodes of one ``record`` file, each {key: array}."""
    count = len({k.split("/")[0] for k in rec.files if "/" in k})
    return [{key: rec[f"{i}/{key}"] for key in ("velocity", "truth", "index", "sim", "estimate")}
            for i in range(count)]


def right_place(bank_pose: np.ndarray, index: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """[T, K] bool: each step's k-th best match lies within FAR m and 45° of the truth."""
    cand = bank_pose[index]
    near = np.hypot(cand[..., 0] - truth[:, None, 0], cand[..., 1] - truth[:, None, 1]) < FAR
    facing = np.abs(np.angle(np.exp(1j * (cand[..., 2] - truth[:, None, 2])))) < np.pi / 4
    return near & facing


def motion_kinds(velocity: np.ndarray) -> dict[str, np.ndarray]:
    """Masks of the steps backing off, turning fast (|wz| >= 0.6 rad/s) and driving straight on."""
    v, w = velocity[:, 0], np.abs(velocity[:, 1])
    return {"backing": v < -0.05, "turning": w >= 0.6, "straight": (v >= 0.3) & (w < 0.2)}


def views(args) -> None:
    from lspe_offline.data.sources import open_dataset
    from lspe_offline.policy.inference import Policy

    for level, seed, root, train, policy_dir, cfg in buildings(args):
        bank_pose = Policy.load(policy_dir).module.planner.bank_pose.numpy().astype(np.float64)
        eps = episodes(np.load(args.rec / f"{level}-{seed}-{args.day}.npz"))
        right = np.concatenate([right_place(bank_pose, e["index"], e["truth"]) for e in eps])
        velocity = np.concatenate([e["velocity"] for e in eps])
        ranks = np.where(right.any(1), right.argmax(1), right.shape[1])
        line = {"level": level, "seed": seed, "day": args.day, "steps": len(ranks),
                **{f"true_place_top{k}": round(float(np.mean(ranks < k)), 3) for k in (1, 8, right.shape[1])}}
        recorded = motion_kinds(np.asarray(open_dataset(cfg.data, None, cfg.cache_dir).state)[:, :2])
        for kind, mask in motion_kinds(velocity).items():
            line[f"{kind}_share"] = round(float(mask.mean()), 3)
            line[f"{kind}_top1_right"] = round(float(right[mask, 0].mean()), 3) if mask.any() else None
            line[f"recording_{kind}_share"] = round(float(recorded[kind].mean()), 3)
        print(json.dumps(line), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(line) + "\n")


def replay(args) -> None:
    from lspe_offline.policy.inference import Policy

    for level, seed, root, train, policy_dir, cfg in buildings(args):
        eps = episodes(np.load(args.rec / f"{level}-{seed}-{args.day}.npz"))
        for name in args.settings:
            policy = Policy.load(policy_dir)
            planner = policy.module.planner
            for key, value in setting(name).items():
                setattr(planner, key, value)
            planner.candidates = min(planner.candidates, eps[0]["index"].shape[1])
            truths = np.stack([e["truth"][0, :3] for e in eps])
            start = policy.start_memory(truths) if args.truth_start else None
            errors = replay_episodes(planner, eps, start)
            allerr = np.concatenate(errors)
            per_ep = np.asarray([np.mean(e > FAR) for e in errors])
            line = {"level": level, "seed": seed, "day": args.day, "setting": name,
                    **({"truth_start": True} if args.truth_start else {}),
                    "steps_off_share": round(float(np.mean(allerr > FAR)), 3),
                    "median_m": round(float(np.median(allerr)), 2),
                    "episode_off_share_mean": round(float(per_ep.mean()), 3)}
            print(json.dumps(line), flush=True)
            if args.out:
                with open(args.out, "a") as f:
                    f.write(json.dumps(line) + "\n")


def replay_episodes(planner, eps: list[dict[str, np.ndarray]],
                    start: np.ndarray | None = None) -> list[np.ndarray]:
    """Each episode's per-step error (m) of ``planner.track`` run open loop on the recorded steps, all
    episodes as one batch (the planner fed the recorded similarities, −10 for places not recorded).
    ``start``: the first step's memory (:meth:`Policy.start_memory`), zeros without it."""
    n_bank, batch = len(planner.bank), len(eps)
    memory = torch.zeros(batch, planner.memory_dim) if start is None else torch.from_numpy(start)
    errors = [np.zeros(len(e["index"])) for e in eps]
    for t in range(max(len(e["index"]) for e in eps)):
        live = [b for b in range(batch) if t < len(eps[b]["index"])]
        full = torch.full((len(live), n_bank), -10.0)
        for row, b in enumerate(live):
            index = torch.from_numpy(eps[b]["index"][t].astype(np.int64))
            full[row, index] = torch.from_numpy(eps[b]["sim"][t])
        velocity = torch.from_numpy(np.stack([eps[b]["velocity"][t] for b in live])).float()
        planner.similarity = lambda z, full=full: full
        with torch.inference_mode():
            pose, memory[live] = planner.track(None, velocity, memory[live])
        truth = np.stack([eps[b]["truth"][t] for b in live])
        off = np.hypot(*(pose[:, :2].numpy() - truth[:, :2]).T)
        for row, b in enumerate(live):
            errors[b][t] = off[row]
    return errors


def main() -> None:
    ap = building_args(__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["record", "views", "replay"])
    ap.add_argument("--rec", type=Path, required=True, help="the recordings' folder")
    ap.add_argument("--keep", type=int, default=64, help="best matches recorded per step")
    ap.add_argument("--settings", nargs="+", default=["track"])
    ap.add_argument("--truth-start", action="store_true",
                    help="replay: the tracker starts from the true pose (how far dead reckoning and the "
                         "pulls carry it)")
    args = ap.parse_args()
    {"record": record, "views": views, "replay": replay}[args.mode](args)


if __name__ == "__main__":
    main()
