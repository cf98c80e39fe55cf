"""Benchmark: building the map of a 10,000-frame recording (target ≤ 30 s on this CPU), and its ATE.

A synthetic recording (:mod:`lspe_offline.mapping.synthetic`): 30 runs of 333
frames (10 Hz) wandering a 10 x 8 m floor, the simulator's Go2 odometry
(:mod:`lspe_offline.sim.odometry`: 3 % distance-scale error and 2°/min gyro bias
per run, per-step noise), restarting at (0, 0, 0) every run (``--origin run``)
or one frame for the session, and
descriptors that are a noisy function of the true pose, with two look-alike
places (a disc of 1 m radius shows exactly what another 7 m away shows: 6-12 %
of the proposed closures are false, about the README's 16 % of frames a best
match puts more than 1 m off). What is timed is
:func:`lspe_offline.mapping.build_map`, place recognition included, evo's error
against the truth not.

    python bench/mapping.py [--runs 30] [--frames 333] [--origin run|session] [--threads 2] [--plot PNG]
    python bench/mapping.py --dataset ROOT [--origin run|session] [--plot PNG]
    python bench/mapping.py --buildings BENCH_ROOT [--no-cycle-check]

``--dataset``: a converted simulator bag of one building instead (a LeRobot root whose
``meta/lspe_conversion.json`` markers hold each run's true start, odometry restarting every run):
the truth is each run's true start composed with its odometry, the Go2 drift above is applied to
that truth, and 16 x 16 pixel thumbnails stand in for z (the README: they localise about as well).

``--buildings``: every ``LEVEL/seed-N`` of a finished ``lspe-offline benchmark`` folder mapped as
``lspe-offline map`` maps it (its ``convert/dataset``, the trunk latent z of its ``pretrain-lspe``
checkpoint, the map fields of its ``lspe/train/config.yaml``); one Markdown row per building (runs
joined, closures kept, ATE RMSE and median against the truth), then the median and worst ATE.
``--no-cycle-check``: ``MapConfig.cycle_check`` off, the map before the check.

Prints ``RESULT map_build_10k_frames value=<s> target=30 ok|short``, ``RESULT map_ate_rmse
value=<m> target=0.3 ok|short`` (the easy buildings' acceptance bound; the raw odometry's, one
alignment, beside it) and ``RESULT map_runs_joined value=<joined>/<runs>``.
"""

from __future__ import annotations

import argparse
import time

TARGET_S = 30.0
TARGET_ATE_M = 0.3


def simulator_recording(root: str, origin: str, seed: int):
    """The ``--dataset`` recording: real rendered frames, truth from the markers, Go2 drift applied."""
    import json
    from pathlib import Path

    import numpy as np

    from lspe_offline.data.cache import DecodedDataset
    from lspe_offline.mapping.pose_graph import compose
    from lspe_offline.mapping.synthetic import SyntheticRecording, odometry_of, unit_descriptors

    data = DecodedDataset.open(Path(root))
    runs = json.loads((Path(root) / "meta" / "lspe_conversion.json").read_text())["episode_summaries"]
    starts = np.array([run["marker"]["truth"]["start"] for run in runs])
    episode = np.asarray(data.episode_index)
    truth = compose(starts[episode], np.asarray(data.pose, dtype=np.float64))
    paths = [truth[episode == e] for e in np.unique(episode)]
    odom = [odometry_of(paths, origin, False, np.random.default_rng(seed), 1.0 / data.fps)]
    images = np.asarray(data.images, dtype=np.float32)
    thumbs = images.reshape(len(images), 16, images.shape[1] // 16, 16, images.shape[2] // 16, 3).mean((2, 4))
    return SyntheticRecording(np.concatenate(odom), truth, episode, np.asarray(data.frame_index),
                              unit_descriptors(thumbs.reshape(len(images), -1)).astype(np.float32))


def map_buildings(root: str, cycle_check: bool, threads: int) -> None:
    """The ``--buildings`` table (module docstring)."""
    from pathlib import Path

    import numpy as np
    import yaml

    from lspe_offline.config import apply_threads
    from lspe_offline.data.sources import open_dataset
    from lspe_offline.mapping import MapConfig, build_map
    from lspe_offline.model.lspe import load_lspe_model
    from lspe_offline.policy.features import compute_trunk
    from lspe_offline.policy.place_map import unit_descriptors

    apply_threads(threads)
    ate = []
    print("| building | runs joined | closures kept | ATE RMSE m | ATE median m |\n|---|---|---|---|---|")
    for folder in sorted(Path(root).glob("*/seed-*")):
        train = yaml.safe_load((folder / "lspe" / "train" / "config.yaml").read_text())
        model = load_lspe_model(folder / "pretrain-lspe" / "checkpoint", "cpu")
        data = open_dataset(folder / "convert" / "dataset", model.config.image_size, folder / "cache")
        z = compute_trunk(model, np.asarray(data.images), progress=False)
        cfg = MapConfig(frame=train["map_frame"], odometry=train["map_odometry"], cycle_check=cycle_check)
        r = build_map(np.asarray(data.pose, np.float64), np.asarray(data.episode_index),
                      np.asarray(data.frame_index), unit_descriptors(z)[0], cfg,
                      truth=np.asarray(data.truth_pose, np.float64)).report
        ate.append(r["ate_rmse_m"])
        print(f"| {folder.parent.name}/{folder.name} | {r['runs_joined']} of {r['runs']} | {r['closures_kept']} of "
              f"{r['closures_proposed']} | {r['ate_rmse_m']:.2f} | {r['ate_median_m']:.2f} |", flush=True)
    print(f"RESULT map_buildings_ate_rmse median={np.median(ate):.2f} worst={max(ate):.2f} buildings={len(ate)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--frames", type=int, default=333)
    parser.add_argument("--origin", choices=("run", "session"), default="run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (both cores)")
    parser.add_argument("--plot", default=None, help="write the map's picture here")
    parser.add_argument("--dataset", default=None, help="a converted simulator bag's root instead")
    parser.add_argument("--buildings", default=None, help="a finished benchmark folder's buildings instead")
    parser.add_argument("--cycle-check", action=argparse.BooleanOptionalAction, default=True,
                        help="MapConfig.cycle_check")
    args = parser.parse_args()
    if args.buildings:
        return map_buildings(args.buildings, args.cycle_check, args.threads)

    import torch

    from lspe_offline.mapping import MapConfig, build_map, plot_map
    from lspe_offline.mapping.synthetic import Floor, synthetic_recording

    torch.set_num_threads(args.threads)
    if args.dataset:
        rec = simulator_recording(args.dataset, args.origin, args.seed)
        args.runs = int(rec.episode_index.max()) + 1
    else:
        floor = Floor(10.0, 8.0, look_alike=[((2.0, 2.0), (8.0, 6.0), 1.0)])
        rec = synthetic_recording(runs=args.runs, frames=args.frames, seed=args.seed, origin=args.origin,
                                  floor=floor)
    t = time.perf_counter()
    m = build_map(rec.odom_pose, rec.episode_index, rec.frame_index, rec.descriptors,
                  MapConfig(cycle_check=args.cycle_check))
    seconds = time.perf_counter() - t
    from lspe_offline.mapping import trajectory_error

    err = trajectory_error(m.pose, rec.truth, rec.episode_index, rec.frame_index, m.in_map)
    raw = trajectory_error(rec.odom_pose, rec.truth, rec.episode_index, rec.frame_index, m.in_map)
    r = m.report
    print(f"map of {len(rec.odom_pose)} frames ({args.runs} runs, {args.origin} origin): {seconds:.2f} s, "
          f"{r['closures_kept']} of {r['closures_proposed']} closures kept, runs left out {r['runs_left_out']}")
    print(f"ATE RMSE {err['ate_rmse_m']:.3f} m (median {err['ate_median_m']:.3f}), RPE RMSE "
          f"{err['rpe_rmse_m']:.3f} m over 10 frames; raw odometry ATE RMSE {raw['ate_rmse_m']:.3f} m")
    if args.plot:
        m.report.update(err)
        plot_map(m, rec.odom_pose, rec.episode_index, args.plot, truth=rec.truth,
                 title=f"bench/mapping.py: {args.runs} runs, {args.origin} origin")
    print(f"RESULT map_build_10k_frames value={seconds:.2f} target={TARGET_S:g} "
          f"{'ok' if seconds <= TARGET_S else 'short'}")
    print(f"RESULT map_ate_rmse value={err['ate_rmse_m']:.3f} target={TARGET_ATE_M:g} "
          f"{'ok' if err['ate_rmse_m'] <= TARGET_ATE_M else 'short'} (raw odometry {raw['ate_rmse_m']:.3f})")
    print(f"RESULT map_runs_joined value={r['runs_joined']}/{r['runs']}")


if __name__ == "__main__":
    main()
