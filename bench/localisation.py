"""Benchmark: where does each place descriptor put the robot, on the recording's day and on a changed one?

For every (level, seed) of a finished benchmark folder (``lspe-offline benchmark`` with
``appearance: varied``, e.g. ``bench/configs/target-days.yaml``), the recorded frames of its one
building are a place bank, each frame at its true pose (``truth.pose``: the map's own error is
``bench/mapping.py``'s business, this is place recognition alone). Query frames are rendered at
``--queries`` poses where a robot drives (every 0.5 m along the shortest paths between uniform points
of the building, facing along the path ± 15°, seeded):

- *same day*: ten days drawn as the recorder draws a run's (light within the recorded range, boxes
  slid, people making way, the camera's effects and the bag's JPEG), as ``evaluate --deploy-day same``
  draws them after a varied recording (after a fixed one: the building as its layout has it);
- *changed day*: ten deployment days (:func:`lspe_offline.sim.appearance.deployment_day`, five darker
  and five brighter than every recorded day, boxes moved, people walking), with the camera's gain
  noise, blur and JPEG (``evaluate --deploy-day changed``).

Each query is localised as the graph learner's planner does without tracking: the recorded place
whose descriptor is most similar (cosine of per-dimension standardised descriptors) gives the pose.
Descriptors: the trunk latent z of the ``lspe`` checkpoint and of the ``mico`` one (the no-bonus
row's encoder, MICo), 16 x 16 pixel thumbnails standardised per image and channel
(:func:`lspe_offline.policy.planner.thumbnail_descriptor`, the pixel-thumbnail place bank's), and,
where the ``lspe`` policy was trained with ``place_descriptor: learned``, its own place head over z
and the thumbnail (:mod:`lspe_offline.policy.place_head`; trained on that policy's map of the
recording, not on the true poses).

Prints one line per level × descriptor × day (the median error in metres and the share of queries
more than 1 m off, mean ± std over seeds) and ``RESULT`` lines; ``--out`` writes them as JSON and
Markdown.

    python bench/localisation.py --root runs/bench-target-days [--levels easy medium hard]
        [--seeds 0 1 2] [--queries 300] [--out bench/results/localisation-DATE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

DAYS = 10
ENCODERS = ("lspe", "mico")


def query_poses(layout, count: int, seed: int) -> np.ndarray:
    """``count`` poses where a robot drives: along the shortest paths between uniform points of two
    uniform rooms, every 0.5 m, facing along the path (± 15°)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x10CA]))
    poses: list[list[float]] = []
    while len(poses) < count:
        a, b = np.array(layout.random_point(rng)), np.array(layout.random_point(rng))
        path = np.asarray(layout.shortest_path(a, b), dtype=np.float64).reshape(-1, 2)
        for p, q in zip(path[:-1], path[1:]):
            length = float(np.linalg.norm(q - p))
            yaw = float(np.arctan2(q[1] - p[1], q[0] - p[0]))
            for t in np.arange(0.0, length, 0.5):
                xy = p + (q - p) * t / max(length, 1e-9)
                poses.append([xy[0], xy[1], yaw + rng.uniform(-np.pi / 12, np.pi / 12)])
    return np.array(poses[:count])


def render_queries(layout, poses: np.ndarray, size: int, seed: int, varied: bool) -> dict[str, np.ndarray]:
    """The query frames of both days: {"same": uint8 [Q, H, W, 3], "changed": ...}, ``DAYS`` days each
    (a same day after a ``varied`` recording is a recorded-like day, as ``evaluate`` draws it)."""
    import dataclasses

    from lspe_offline.sim.appearance import JPEG_QUALITY, Camera, deployment_day, recording_day
    from lspe_offline.sim.world import LayoutWorld

    world = LayoutWorld(layout, size, size)
    frames: dict[str, list[np.ndarray]] = {"same": [], "changed": []}
    per_day = int(np.ceil(len(poses) / DAYS))
    for kind in frames:
        for d in range(DAYS):
            rng = np.random.default_rng(np.random.SeedSequence([seed, d, 0xDA7E, kind == "same"]))
            goal = np.array(layout.random_point(rng))
            if kind == "changed":
                day = deployment_day(layout, rng, poses[0], goal, seed=seed * 100 + d, darker=d % 2 == 0)
            elif varied:
                day = dataclasses.replace(recording_day(layout, rng, None, goal, seed=seed * 100 + d),
                                          jpeg=JPEG_QUALITY)  # its people walking all the while
            else:
                day = None
            world.set_day(day)
            camera = Camera(day) if day is not None else (lambda rgb: rgb)
            for p in poses[d * per_day:(d + 1) * per_day]:
                frames[kind].append(camera(world.render_at(p)))
    world.close()
    return {k: np.stack(v) for k, v in frames.items()}


def learned_head(folder: Path):
    """The place head of the folder's ``lspe`` policy when it was trained with the learned descriptor."""
    from lspe_offline.policy.inference import Policy

    steps = sorted((folder / "lspe" / "train" / "policies").glob("step-*"))
    if not steps:
        return None
    planner = Policy.load(steps[-1]).module.planner
    return planner.head if planner is not None and planner.descriptor == "learned" else None


def descriptors(name: str, images: np.ndarray, folder: Path, head=None) -> np.ndarray:
    """``name``'s descriptors of ``images``; ``learned`` needs the policy's ``head`` (:func:`learned_head`)."""
    import torch

    if name == "learned":
        return head.embed(descriptors("lspe", images, folder), descriptors("pixels", images, folder))
    if name == "pixels":
        from lspe_offline.policy.planner import thumbnail_descriptor

        with torch.no_grad():
            return thumbnail_descriptor(torch.as_tensor(images).permute(0, 3, 1, 2)).numpy()
    from lspe_offline.model.lspe import load_lspe_model
    from lspe_offline.policy.features import compute_trunk

    model = load_lspe_model(folder / f"pretrain-{name}", "cpu")
    return compute_trunk(model, images, progress=False)


def localise(bank: np.ndarray, bank_pose: np.ndarray, query: np.ndarray) -> np.ndarray:
    """The pose of each query's most similar bank row (cosine after the bank's standardisation)."""
    mean, std = bank.mean(0), bank.std(0) + 1e-6

    def unit(x):
        x = (x - mean) / std
        return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-6)

    return bank_pose[np.argmax(unit(query) @ unit(bank).T, axis=1)]


def measure(folder: Path, level: str, seed: int, queries: int) -> dict[str, dict[str, dict[str, float]]]:
    from lspe_offline.data.cache import measured_pose
    from lspe_offline.data.sources import open_dataset
    from lspe_offline.evaluation.pairs import recorded_runs
    from lspe_offline.sim.layout import generate_layout

    dataset = open_dataset(folder / "convert" / "dataset", None, folder / "cache")
    images = np.asarray(dataset.images)
    truth = measured_pose(dataset)
    lseed = recorded_runs(folder / "sim" / "bags", level)[0]["layout_seed"]
    layout = generate_layout(level, lseed)
    poses = query_poses(layout, queries, seed)
    from lspe_offline.checkpoint import read_json

    varied = read_json(folder / "sim" / "done.json")["key"]["sim"].get("appearance") == "varied"
    frames = render_queries(layout, poses, images.shape[1], seed, varied)
    out: dict[str, dict[str, dict[str, float]]] = {}
    head = learned_head(folder)
    for name in (*ENCODERS, "pixels", "learned"):
        if name in ENCODERS and not (folder / f"pretrain-{name}" / "done.json").is_file():
            continue
        if name == "learned" and head is None:
            continue
        bank = descriptors(name, images, folder, head)
        out[name] = {}
        for day, q in frames.items():
            est = localise(bank, truth[:, :3], descriptors(name, q, folder, head))
            err = np.linalg.norm(est[:, :2] - poses[:, :2], axis=1)
            out[name][day] = {"median_m": float(np.median(err)), "over_1m": float(np.mean(err > 1.0))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, required=True, help="a finished benchmark's out folder")
    ap.add_argument("--levels", nargs="+", default=["easy", "medium", "hard"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--out", type=Path, default=None, help="folder for localisation.json and .md")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    runs = {}
    for level in args.levels:
        for seed in args.seeds:
            folder = args.root / level / f"seed-{seed}"
            if (folder / "convert" / "done.json").is_file():
                runs[f"{level}/{seed}"] = measure(folder, level, seed, args.queries)
                print(f"{level} seed {seed}: " + json.dumps(runs[f"{level}/{seed}"]), flush=True)
    lines = ["| level | descriptor | day | median error (m) | share > 1 m off | seeds |", "|---|---|---|---|---|---|"]
    for level in args.levels:
        for name in (*ENCODERS, "pixels", "learned"):
            for day in ("same", "changed"):
                got = [r[name][day] for k, r in runs.items() if k.startswith(level + "/") and name in r]
                if not got:
                    continue
                med = np.array([g["median_m"] for g in got])
                far = np.array([g["over_1m"] for g in got]) * 100
                sd = (lambda a: float(np.std(a, ddof=1)) if len(a) > 1 else 0.0)
                lines.append(f"| {level} | {name} | {day} | {med.mean():.2f} ± {sd(med):.2f} | "
                             f"{far.mean():.0f} ± {sd(far):.0f} % | {len(got)} |")
                print(f"RESULT localisation_{level}_{name}_{day} median_m={med.mean():.3f} "
                      f"over_1m={far.mean():.1f}% seeds={len(got)}")
    table = "\n".join(lines)
    print(table)
    if args.out:
        from lspe_offline import provenance

        args.out.mkdir(parents=True, exist_ok=True)
        import sys

        made = provenance.collect(" ".join(["python", *sys.argv]), Path(__file__).resolve().parents[1])
        (args.out / "localisation.json").write_text(json.dumps({"runs": runs, "made": made}, indent=1))
        (args.out / "localisation.md").write_text(table + "\n\n" + "\n".join(provenance.lines(made)) + "\n")


if __name__ == "__main__":
    main()
