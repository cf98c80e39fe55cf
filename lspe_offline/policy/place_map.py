"""The graph learner's map of a recording: where every recorded place is, in one frame.

A robot's odometry drifts and restarts at power-up (:mod:`lspe_offline.sim.odometry`), so the poses
a bag records are not one map: each run has its own frame, bent by its own drift. :func:`place_map`
puts them into one with the pose graph of :mod:`lspe_offline.mapping` (odometry between-factors,
loop closures from place recognition on the trunk latent z, the very similarity the planner then
localises with, under a robust kernel), or, with ``place_poses="odometry"``, takes the recorded
poses as they are (the raw-odometry map, to show what the pose graph is for). Runs the graph
cannot join to the rest are left out of the map, and said so.

``train-policy --learner graph`` builds its places, cells and edges on it; ``lspe-offline map`` builds
one alone and draws it (``map.png``: the optimised trajectories coloured by run, the loop closures
drawn) beside ``map.json`` (closures proposed and kept, runs joined and left out, and on a simulated
bag the map's ATE and RPE against the truth beside it, computed with evo).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from lspe_offline import checkpoint as ckpt
from lspe_offline.config import RunConfig, apply_threads, resolve_device, save_config
from lspe_offline.data.cache import CacheConfig
from lspe_offline.data.sources import open_dataset
from lspe_offline.errors import LspeError
from lspe_offline.mapping import MapConfig, RecordingMap, build_map, plot_map, trajectory_error
from lspe_offline.model.lspe import load_lspe_model
from lspe_offline.policy.features import compute_trunk

log = logging.getLogger(__name__)

MAP_JSON = "map.json"
MAP_PNG = "map.png"


@dataclass
class MapSourceConfig:
    """Where the graph learner's places are: the pose graph's map, or the odometry as recorded."""

    place_poses: Literal["map", "odometry"] = "map"
    """map: the recorded odometry made one consistent map by a pose graph with loop closures
    (lspe_offline.mapping); odometry: the recorded poses as they are (right only where odometry is
    exact and shared by every run; the raw-odometry row of the benchmark)."""
    map_frame: Literal["auto", "run", "session"] = "auto"
    """run: every run's odometry starts its own frame (a restart at power-up); session: the runs share
    one; auto: run when every run starts at (0, 0, 0)."""
    map_odometry: Literal["drifting", "exact"] = "drifting"
    """drifting: the poses are a robot's odometry, which loop closures correct; exact: they are already
    consistent (a SLAM pose, or the simulator's exact odometry), and closures only join runs."""
    map_cycle_check: bool = False
    """Run frame: leave out a run whose edges to the other runs disagree with where it was placed by more
    weight than they agree (lspe_offline.mapping.pose_graph.confirmed_runs; on 15 varied-appearance
    buildings the map's ATE RMSE median 0.92 -> 0.49 m, 29 of 450 runs more left out). Off by default:
    the success it buys is not measured yet."""


@dataclass
class PlaceMap:
    """Every recorded frame's place in the map, and what building the map found."""

    pose: np.ndarray
    """[N, 3] (x, y, yaw) of every frame in the map frame; NaN rows for frames left out."""
    usable: np.ndarray
    """[N] bool: the frame is in the map."""
    report: dict[str, Any] = field(default_factory=dict)
    built: RecordingMap | None = None


def unit_descriptors(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unit rows of z standardised per dimension, the mean, the std): cosine similarity is their dot
    product, as the planner computes it (:func:`lspe_offline.policy.planner.unit_rows`)."""
    mean, std = z.mean(0), z.std(0) + 1e-6
    unit = (z - mean) / std
    unit /= np.maximum(np.linalg.norm(unit, axis=1, keepdims=True), 1e-6)
    return unit.astype(np.float32), mean, std


def has_truth(truth: np.ndarray | None) -> bool:
    return truth is not None and len(truth) > 0 and bool(np.isfinite(truth).all())


def place_map(descriptors: np.ndarray, pose: np.ndarray, episode_index: np.ndarray,
              frame_index: np.ndarray, truth: np.ndarray | None = None,
              cfg: MapSourceConfig | None = None, progress: bool = False) -> PlaceMap:
    """The map of a recording from its odometry ``pose`` and unit ``descriptors`` (see the module)."""
    cfg = cfg or MapSourceConfig()
    pose = np.asarray(pose, np.float64)
    truth = np.asarray(truth, np.float64) if has_truth(truth) else None
    if cfg.place_poses == "odometry":
        report: dict[str, Any] = {"place_poses": "odometry", "runs": int(len(np.unique(episode_index)))}
        if truth is not None:
            error = trajectory_error(pose, truth, episode_index, frame_index, np.ones(len(pose), bool))
            report.update({f"raw_{k}": v for k, v in error.items()})
        return PlaceMap(pose, np.ones(len(pose), bool), report)
    built = build_map(pose, episode_index, frame_index, descriptors,
                      MapConfig(frame=cfg.map_frame, odometry=cfg.map_odometry, cycle_check=cfg.map_cycle_check),
                      truth=truth, progress=progress)
    report = {"place_poses": "map", **built.report}
    usable = np.asarray(built.in_map, bool)
    if not usable.any():
        raise LspeError("the map holds no frame: no run could be placed")
    return PlaceMap(np.asarray(built.pose, np.float64), usable, report, built)


def describe(report: dict[str, Any]) -> str:
    """One line of what building the map found."""
    if report.get("place_poses") == "odometry":
        line = f"places on the recorded odometry as it is ({report.get('runs')} runs)"
        if "raw_ate_rmse_m" in report:
            line += f"; its ATE RMSE against the truth {report['raw_ate_rmse_m']:.2f} m"
        return line
    left = report.get("runs_left_out") or []
    line = (f"map ({report.get('frame')} frames): {report.get('closures_kept')} of "
            f"{report.get('closures_proposed')} loop closures kept, {report.get('runs_joined')} of "
            f"{report.get('runs')} runs joined")
    if left:
        line += f", left out: run(s) {', '.join(str(r) for r in left)}"
    if "ate_rmse_m" in report:
        line += (f"; ATE RMSE {report['ate_rmse_m']:.2f} m (raw odometry {report.get('raw_ate_rmse_m', float('nan')):.2f}),"
                 f" RPE RMSE {report.get('rpe_rmse_m', float('nan')):.2f} m")
    return line


def write_map(folder: Path, built: PlaceMap, odom_pose: np.ndarray, episode_index: np.ndarray,
              truth: np.ndarray | None = None, title: str = "map of the recording") -> dict[str, Path]:
    """``map.json`` (the report) and, for a pose-graph map, ``map.png`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {"map_json": folder / MAP_JSON}
    ckpt.write_json(paths["map_json"], built.report)
    if built.built is not None:
        paths["map_png"] = folder / MAP_PNG
        plot_map(built.built, odom_pose, episode_index, paths["map_png"],
                 truth=truth if has_truth(truth) else None, title=title)
    return paths


@dataclass
class MapBuildConfig(MapSourceConfig, CacheConfig, RunConfig):
    """What ``lspe-offline map`` builds: the map of a bag (or dataset) from its odometry and the
    checkpoint's latent."""

    data: Path = Path("go2_runs.mcap")
    """An MCAP bag, a bag directory or a LeRobot dataset root."""
    checkpoint: Path | None = None
    """LSPE checkpoint folder (``<pretrain out>`` or its ``checkpoint`` subfolder): its trunk latent z
    is what place recognition compares."""
    out: Path = Path("runs/map")
    """Output folder: map.png, map.json, config.yaml."""


def map_recording(cfg: MapBuildConfig) -> tuple[PlaceMap, dict[str, Path]]:
    """``lspe-offline map``: build the map of ``cfg.data`` and write it under ``cfg.out``."""
    if cfg.checkpoint is None:
        raise LspeError("map needs --checkpoint (a pretrain output): place recognition compares its latent")
    device = resolve_device(cfg.device)
    apply_threads(cfg.threads)
    model = load_lspe_model(cfg.checkpoint, device)
    dataset = open_dataset(cfg.data, model.config.image_size, cfg.cache_dir)
    pose = np.asarray(dataset.pose, np.float64)
    if not np.isfinite(pose[:, :3]).all():
        raise LspeError(f"{cfg.data}: no odometry poses (observation.pose) to build a map from")
    save_config(cfg, cfg.out)
    z = compute_trunk(model, np.asarray(dataset.images), device=device, progress=cfg.progress)
    truth = getattr(dataset, "truth_pose", None)
    built = place_map(unit_descriptors(z)[0], pose, np.asarray(dataset.episode_index),
                      np.asarray(dataset.frame_index), truth, cfg, progress=cfg.progress)
    paths = write_map(cfg.out, built, pose, np.asarray(dataset.episode_index), truth,
                      title=f"map of {Path(cfg.data).name}")
    return built, paths
