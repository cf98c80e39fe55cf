"""Closed-loop evaluation: drive an agent through N episodes and measure it.

An episode is a held-out layout from its own start to its goal, or a new start/goal pair in a
recorded building (the two protocols below; :func:`measured_on` names one in words).

The runner keeps ``num_envs`` environments in this process and steps them in
lock-step, so a trained policy answers one batched forward pass per control
step for all running episodes (its D-SPN samples M futures per frame, which
is where batching pays). Each environment takes the next episode from a queue
when its current one ends. Rendering is a few milliseconds a frame, far less
than the policy's forward pass on a CPU, so subprocess environments would buy
little and cost the scripted oracle its direct view of the layout.

**Protocols.** ``protocol="heldout"`` (the default) is the generalisation
table: new buildings. Training bags cycle through layout seeds that
:func:`lspe_offline.sim.recorder.layout_seeds` draws from ``[0, 2**31 - 1)``;
evaluation layouts are ``EVAL_SEED_BASE + 100_000 · seed + episode`` with
``EVAL_SEED_BASE = 2**31``: disjoint from every training layout by
construction, whatever the training seed, each episode from its layout's own
start to its goal. ``--layouts-of BAG`` with it instead replays the layouts a
simulated bag was recorded in, from their own start and goal (a sanity row: a
policy that fails there has not fit its training data).

``protocol="target"`` is the paper's real-robot setting: the recorded building
*is* the evaluation building (one layout per level and seed, best recorded
with ``simulate --starts anywhere``), and the episodes are new start/goal pairs
in it (:func:`lspe_offline.evaluation.pairs.target_pairs`: seeded apart from
the recorder, distinct, none repeating a recorded run, most crossing doors).
It needs ``--layouts-of BAG``; a bag of several layouts gets the episodes
round-robin. Each episode's step limit is the smaller of ``max_steps`` and the
pair's own (:func:`~lspe_offline.evaluation.pairs.step_limit`, from its
shortest path), so success means getting there about as directly as a driver
who knows the way, not wandering into the goal eventually. Results are also
broken down by the doors between start and goal (``success_by_doors``), in
both protocols.

Every picture and table that reports an evaluation says which protocol it measured in the words of
:func:`measured_on`, built from the config (and, where the config has them, the odometry and the
deployment day), never from a string written once.

**What the agent sees** is what a robot would: the camera image, the goal in
the robot's frame (forward, left) and the body velocity (vx, wz) achieved over
the last step, measured from the pose change as odometry would. With
``odometry="go2"`` that odometry is the simulated robot's own
(:class:`~lspe_offline.sim.odometry.Odometer`, drifting as the recorder's
does, seeded per episode): the goal is given once, at the start, in the
robot's frame, and from then on carried by the odometry, as on a real robot;
it never comes from the true pose again, and ``goal_drift_m`` in the results
says how far the goal the robot believed in had moved from the true one by
each episode's end. With ``exact`` (the old protocol) odometry is the truth.
Ground truth (``info``) is used for the metrics, and by the scripted oracle only.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import time
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch

from lspe_offline.checkpoint import atomic_path, write_json
from lspe_offline.config import RunConfig, resolve_device, save_config, to_dict
from lspe_offline.data import align
from lspe_offline.errors import LspeError
from lspe_offline.evaluation import plots
from lspe_offline.evaluation.agents import Agent, load_agent, policy_image_size
from lspe_offline.evaluation.metrics import (
    CoverageGrid,
    EpisodeResult,
    episode_result,
    format_table,
    summarize,
)
from lspe_offline.evaluation.pairs import Pair, recorded_runs, target_pairs
from lspe_offline.progress import ProgressBar
from lspe_offline.sim.appearance import check_deploy_day
from lspe_offline.sim.odometry import DriftConfig, Odometer

log = logging.getLogger(__name__)

EVAL_SEED_BASE = 2**31
"""First held-out layout seed; training layout seeds are all below it."""
SEEDS_PER_EVAL_SEED = 100_000
"""Layout seeds reserved for each evaluation seed (the most episodes one evaluation can run)."""
PATH_PANELS = 12
"""Most layouts paths.png draws (the held-out protocol has one per episode)."""
METRICS_JSON = "metrics.json"
HEATMAP_PNG = "heatmap.png"
PATHS_PNG = "paths.png"
FRAMES_PNG = "frames.png"
TRAJECTORIES_NPZ = "trajectories.npz"
IMAGE_KEYS = ("image", "rgb", "pixels", "observation.image")
DAY_TAG = 0xDA70
"""SeedSequence tag of an evaluation episode's changed day (with the evaluation seed and episode)."""
ODOMETRY_TAG = 0xE0D0
"""SeedSequence tag of an evaluation episode's odometry drift (with the evaluation seed and episode)."""


@dataclasses.dataclass
class EvaluateConfig(DriftConfig, RunConfig):
    """What ``lspe-offline evaluate`` runs. ``odometry`` is the simulated robot's own, which carries the
    goal from the episode's start (go2: drifting, as a Go2's does; exact: the true pose)."""

    odometry: Literal["exact", "go2"] = "go2"
    """The evaluated robot's odometry, which carries the goal given at the start: go2 (the default: no
    ground truth at deployment) drifts as a Go2's does; exact is the true pose (the old protocol)."""
    policy: str = "scripted:oracle"
    """A policy folder (``<train-policy out>/policy``) or scripted:oracle|greedy|still|random."""
    level: Literal["easy", "medium", "hard"] = "easy"
    """Layout difficulty of the bundled simulator."""
    episodes: int = 10
    """Episodes to run, one held-out layout each (target protocol: one start/goal pair each)."""
    seed: int = 0
    """Picks the held-out layouts or the target protocol's start/goal pairs (and seeds the random
    policy and generic environments)."""
    out: Path = Path("runs/evaluate")
    """Output folder: metrics.json, heatmap.png, paths.png, frames.png, trajectories.npz, config.yaml."""
    env: str = ""
    """A Gymnasium id or "module:Class" to evaluate on instead of the bundled simulator."""
    env_kwargs: dict = dataclasses.field(default_factory=dict)
    """Keyword arguments (JSON on the command line) for --env's constructor."""
    image_size: int = 0
    """Camera side in pixels; 0 takes the policy's training size (64 for scripted policies)."""
    max_steps: int = 600
    """Control steps before an episode counts as failed (60 s at 10 Hz)."""
    num_envs: int = 4
    """Environments stepped together, so the policy runs batched."""
    cell: float = 0.5
    """Side (m) of a coverage cell."""
    heatmap_episodes: int = 4
    """Episodes drawn in heatmap.png, one panel each."""
    frames: int = 8
    """First-person frames of episode 0 in frames.png."""
    layouts_of: str = ""
    """A simulated bag (or folder of bags): evaluate in the layouts its runs were recorded in, in
    turn, instead of held-out ones. A sanity row, not a result: does the policy fit its training
    layouts? (Read from the bag's episode markers; their level must be --level.) With --protocol
    target: the building to evaluate in."""
    protocol: Literal["heldout", "target"] = "heldout"
    """heldout: new layouts, each from its own start to its goal (or --layouts-of's layouts).
    target: the paper's real-robot setting, new start/goal pairs in the building --layouts-of was
    recorded in, each with a step limit from its shortest path."""
    deploy_day: Literal["same", "changed"] = "same"
    """The building on the day of evaluation (bundled simulator only): same, a day like the recorded
    ones (see ``appearance``); changed, each episode a day the recording never saw (light darker or
    brighter than every recorded day, boxes moved, people walking who are obstacles, camera gain
    noise, blur and JPEG; :mod:`lspe_offline.sim.appearance`)."""
    appearance: Literal["fixed", "varied"] = "fixed"
    """How the recording looked (its ``simulate --appearance``), which a same day repeats: fixed, the
    layout as generated under the default light, nobody about; varied, each episode a day drawn as the
    recorder draws a run's (light within the recorded range, boxes slid, people who step aside, the
    camera's effects and the bag's JPEG)."""
    tracker: dict = dataclasses.field(default_factory=dict)
    """A graph policy's tracker settings that replace its folder's for this evaluation (JSON on the
    command line, such as ``{"window": 240, "votes": 2}``): window, votes, switch, gain and patience,
    ``train-policy``'s ``--track-*``. Empty: the folder's."""
    device: str = "cpu"
    """Torch device of the policy (cpu, cuda or auto)."""
    threads: int = 1


PROTOCOL_WORDS = {"target": "target protocol: new start/goal pairs in the recorded building",
                  "heldout": "held-out protocol: floor plans never recorded"}
"""Each protocol in a few words, for titles, captions and results headings (:func:`measured_on`)."""


def measured_on(cfg: Any) -> str:
    """What ``cfg`` measures on, in words for a title or heading: its protocol (a held-out evaluation
    in recorded layouts is the training-layout sanity row) and, where the config has the fields, its
    odometry (``odometry``, ``odometry_origin``), the recording's appearance (``appearance``) and the
    deployment day (``deploy_day``)."""
    words = [PROTOCOL_WORDS[cfg.protocol]]
    if cfg.protocol == "heldout" and getattr(cfg, "layouts_of", ""):
        words = ["held-out protocol in the recorded layouts (sanity row)"]
    odometry = getattr(cfg, "odometry", None)
    if odometry:
        origin = getattr(cfg, "odometry_origin", None)
        words.append(f"{odometry} odometry" + (f" (origin per {origin})" if origin else ""))
    varied = getattr(cfg, "appearance", None) == "varied"
    if varied:
        words.append("recorded days varied")
    day = getattr(cfg, "deploy_day", None)
    if day and (day != "same" or varied):  # a same day after a fixed recording is the old protocol
        words.append(f"deployment day: {day}")
    return " · ".join(words)


def heldout_layout_seeds(seed: int, episodes: int) -> list[int]:
    """The evaluation layouts of ``seed``: never a layout the simulator records training bags in."""
    if episodes > SEEDS_PER_EVAL_SEED:
        raise LspeError(f"episodes: at most {SEEDS_PER_EVAL_SEED} per evaluation, got {episodes}")
    if seed < 0:
        raise LspeError(f"seed: must not be negative, got {seed}")
    return [EVAL_SEED_BASE + SEEDS_PER_EVAL_SEED * int(seed) + i for i in range(int(episodes))]


def recorded_layout_seeds(bags: str | Path, level: str, episodes: int) -> list[int]:
    """``episodes`` layout seeds cycling through those the simulator recorded ``bags`` in.

    The seeds come from the runs' episode-start markers (``lspe-offline simulate``
    writes ``layout_seed`` and ``level`` there, :func:`~lspe_offline.evaluation.pairs.recorded_runs`
    reads them); a bag of another level, or with no such markers (a real
    robot's), is an error that says so.
    """
    seeds = _distinct_seeds(recorded_runs(bags, level))
    return [seeds[i % len(seeds)] for i in range(int(episodes))]


def _distinct_seeds(runs: list[dict[str, Any]]) -> list[int]:
    seeds: list[int] = []
    for run in runs:
        if run["layout_seed"] not in seeds:
            seeds.append(run["layout_seed"])
    return seeds


def recorded_target_pairs(bags: str | Path, level: str, seed: int, episodes: int,
                          dt: float = 0.1) -> list[Pair]:
    """The target protocol's ``episodes`` pairs in the layouts ``bags`` were recorded in.

    Episode ``i`` is in the ``i mod L``-th of the bags' ``L`` layouts (in
    recording order); each layout's pairs are
    :func:`~lspe_offline.evaluation.pairs.target_pairs` of its share of the
    episodes, kept apart from the runs recorded in it.
    """
    from lspe_offline.sim.layout import generate_layout

    runs = recorded_runs(bags, level)
    seeds = _distinct_seeds(runs)
    per_layout: dict[int, list[Pair]] = {}
    for k, lseed in enumerate(seeds):
        count = len(range(k, int(episodes), len(seeds)))
        recorded = [(r["start"], r["goal"]) for r in runs
                    if r["layout_seed"] == lseed and r["start"] is not None and r["goal"] is not None]
        per_layout[lseed] = target_pairs(generate_layout(level, lseed), seed=seed, count=count,
                                         recorded=recorded, dt=dt)
    return [per_layout[seeds[i % len(seeds)]][i // len(seeds)] for i in range(int(episodes))]


def goal_in_robot_frame(pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(forward, left) of ``goal − position`` rotated by −yaw: the goal as the robot sees it.

    The same transform the converter applies to recorded frames, so the policy
    sees its goal feature computed one way in training and in closed loop.
    """
    robot = align.goal_in_robot_frame(np.asarray(goal, dtype=np.float64)[None, :2],
                                      np.asarray(pose, dtype=np.float64)[None, :3])
    return robot[0].astype(np.float32)


def body_velocity(prev: np.ndarray, pose: np.ndarray, dt: float) -> np.ndarray:
    """(vx, wz) achieved between two poses: odometry's twist, measured over one control step."""
    dyaw = (float(pose[2] - prev[2]) + math.pi) % (2 * math.pi) - math.pi
    mid = float(prev[2]) + dyaw / 2
    d = np.asarray(pose[:2], dtype=np.float64) - np.asarray(prev[:2], dtype=np.float64)
    return np.array([(d[0] * math.cos(mid) + d[1] * math.sin(mid)) / dt, dyaw / dt], dtype=np.float32)


# --- environments -----------------------------------------------------------------------


def _is_nav_env(env: Any) -> bool:
    from lspe_offline.sim.env import NavEnv

    return isinstance(env.unwrapped, NavEnv)


def make_env(cfg: EvaluateConfig, image_size: int) -> Any:
    """The bundled simulator, or ``cfg.env`` (a Gymnasium id or ``module:Class``)."""
    if not cfg.env:
        from lspe_offline.sim.env import NavEnv

        return NavEnv(level=cfg.level, layout_seed=EVAL_SEED_BASE, width=image_size, height=image_size,
                      max_episode_steps=cfg.max_steps)
    import gymnasium as gym

    import lspe_offline.sim  # noqa: F401 - registers LspeNav-v0 for --env LspeNav-v0

    if ":" in cfg.env:
        module_name, _, attr = cfg.env.partition(":")
        try:
            cls = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            raise LspeError(f"env: cannot import {cfg.env!r} ({exc})") from None
        return cls(**cfg.env_kwargs)
    try:
        return gym.make(cfg.env, **cfg.env_kwargs)
    except gym.error.Error as exc:
        raise LspeError(f"env: cannot make {cfg.env!r} ({exc})") from None


def _image(obs: Any, env_name: str) -> np.ndarray:
    if isinstance(obs, dict):
        for key in IMAGE_KEYS:
            if key in obs:
                obs = obs[key]
                break
        else:
            raise LspeError(f"env {env_name}: dict observation without an image key "
                            f"({', '.join(IMAGE_KEYS)})")
    img = np.asarray(obs)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise LspeError(f"env {env_name}: observation must be an RGB image (H, W, 3), got shape {img.shape}")
    if img.dtype != np.uint8:
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    return img


def _pose_goal(info: dict[str, Any], env_name: str) -> tuple[np.ndarray, np.ndarray]:
    if "pose" not in info or "goal" not in info:
        raise LspeError(f"env {env_name}: info must carry 'pose' (x, y, yaw) and 'goal' (x, y)")
    pose = np.asarray(info["pose"], dtype=np.float64).reshape(-1)
    goal = np.asarray(info["goal"], dtype=np.float64).reshape(-1)
    if pose.shape[0] < 3 or goal.shape[0] < 2:
        raise LspeError(f"env {env_name}: info 'pose' needs (x, y, yaw) and 'goal' (x, y)")
    return pose[:3], goal[:2]


def doors_between(layout: Any, start: np.ndarray, goal: np.ndarray) -> int | None:
    """Doors on the door graph between the rooms of ``start`` and ``goal`` (None outside every room)."""
    a, b = layout.room_at(float(start[0]), float(start[1])), layout.room_at(float(goal[0]), float(goal[1]))
    return None if a is None or b is None else layout.room_hops(a).get(b)


def layout_grid(layout: Any, cell: float) -> CoverageGrid:
    """Free floor cells of a simulator layout: cells whose centre lies inside a room."""
    x0, y0, x1, y1 = layout.bounds
    return CoverageGrid.from_predicate(
        lambda x, y: any(r.contains(x, y) for r in layout.rooms), (x0, y0, x1, y1), cell)


# --- the rollout ------------------------------------------------------------------------


@dataclasses.dataclass
class Episode:
    """One episode as it happened: the trace the metrics and pictures are made from."""

    index: int
    layout_seed: int | None
    poses: list[np.ndarray]
    goal: np.ndarray
    collisions: int = 0
    reward: float = 0.0
    success: bool = False
    steps: int = 0
    frames: list[np.ndarray] | None = None
    layout: Any = None
    result: EpisodeResult | None = None
    max_steps: int = 0
    """This episode's step limit (``cfg.max_steps``, or less for a target pair)."""
    pair: Pair | None = None
    """The target protocol's start/goal pair (None in the held-out protocol)."""
    odometer: Odometer | None = None
    """The robot's own odometry (``odometry="go2"``); None when it is the true pose."""
    odom: np.ndarray | None = None
    """The last odometry pose (x, y, yaw) in the odometry frame."""
    odom_goal: np.ndarray | None = None
    """The goal put into the odometry frame at the start: all the robot knows of where it is."""

    def seen_goal(self) -> np.ndarray:
        """The goal in the robot's frame as the robot has it: carried by its odometry, or the truth."""
        if self.odometer is None:
            return goal_in_robot_frame(self.poses[-1], self.goal)
        return goal_in_robot_frame(self.odom, self.odom_goal)

    def goal_drift(self) -> float:
        """How far (m) the goal the robot believes in lies from the true one, in its own frame, now."""
        return float(np.linalg.norm(self.seen_goal() - goal_in_robot_frame(self.poses[-1], self.goal)))

    @property
    def xy(self) -> np.ndarray:
        return np.array([p[:2] for p in self.poses], dtype=np.float64)


@dataclasses.dataclass
class Evaluation:
    """What :func:`rollout` returns: per-episode traces and results, and their summary."""

    episodes: list[Episode]
    summary: dict[str, Any]
    seconds: float
    steps: int

    @property
    def results(self) -> list[EpisodeResult]:
        return [e.result for e in self.episodes if e.result is not None]


def episode_plan(cfg: EvaluateConfig) -> tuple[list[Pair | None], list[int]]:
    """Each episode's start/goal pair (the target protocol's; None for a held-out layout's own) and
    layout seed."""
    if cfg.protocol not in ("heldout", "target"):
        raise LspeError(f"protocol: must be heldout or target, got {cfg.protocol!r}")
    if cfg.protocol == "target" and not cfg.layouts_of:
        raise LspeError("protocol: target evaluates in a recorded building; pass --layouts-of BAG "
                        "(a simulated bag or folder of bags)")
    if cfg.layouts_of and cfg.env:
        raise LspeError("layouts_of: the recorded layouts are the bundled simulator's; drop --env")
    check_deploy_day(cfg.deploy_day)
    if cfg.deploy_day != "same" and cfg.env:
        raise LspeError(f"deploy_day: a {cfg.deploy_day} day is the bundled simulator's; drop --env or "
                        "use --deploy-day same")
    if cfg.protocol == "target":
        from lspe_offline.sim.env import CONTROL_DT

        pairs = recorded_target_pairs(cfg.layouts_of, cfg.level, cfg.seed, cfg.episodes, CONTROL_DT)
        return pairs, [p.layout_seed for p in pairs]
    seeds = (recorded_layout_seeds(cfg.layouts_of, cfg.level, cfg.episodes) if cfg.layouts_of
             else heldout_layout_seeds(cfg.seed, cfg.episodes))
    return [None] * cfg.episodes, seeds


def deployment_day_of(cfg: EvaluateConfig, index: int, layout_seed: int, pair: Pair | None):
    """Episode ``index``'s day (seeded by the evaluation seed and the episode; None: the layout as
    generated). Changed: darker than every recorded day on even episodes, brighter on odd ones, its
    own boxes and people. Same, after a varied recording: a day drawn as the recorder draws a run's,
    through the bag's JPEG."""
    from lspe_offline.sim.appearance import JPEG_QUALITY, deployment_day, recording_day
    from lspe_offline.sim.env import CONTROL_DT
    from lspe_offline.sim.layout import generate_layout

    if cfg.deploy_day == "same" and cfg.appearance == "fixed":
        return None
    layout = generate_layout(cfg.level, layout_seed)
    start = np.asarray(pair.start if pair is not None else layout.start, dtype=np.float64)
    goal = np.asarray(pair.goal if pair is not None else layout.goal, dtype=np.float64)
    seq = np.random.SeedSequence([cfg.seed, index, DAY_TAG])
    rng, seed = np.random.default_rng(seq), int(seq.generate_state(1)[0])
    if cfg.deploy_day == "changed":
        return deployment_day(layout, rng, start, goal, seed=seed, darker=index % 2 == 0)
    steps = cfg.max_steps if pair is None else min(cfg.max_steps, pair.max_steps)
    return dataclasses.replace(recording_day(layout, rng, None, goal, seed=seed, seconds=steps * CONTROL_DT),
                               jpeg=JPEG_QUALITY)


def measure(finished: list[Episode], cell: float, nav: bool) -> None:
    """Each finished episode's :class:`EpisodeResult`: SPL against its layout's shortest path (or the
    straight line where the environment has no layout), coverage of its floor (or of the cells all
    episodes visited)."""
    pooled = None if nav else CoverageGrid.around([e.xy for e in finished], cell)
    for ep in finished:
        doors = None
        if ep.pair is not None:
            grid, shortest, doors = layout_grid(ep.layout, cell), ep.pair.shortest, ep.pair.doors
        elif ep.layout is not None:
            grid = layout_grid(ep.layout, cell)
            shortest = ep.layout.shortest_path_length(ep.poses[0][:2], ep.goal)
            doors = doors_between(ep.layout, ep.poses[0], ep.goal)
        else:
            grid = pooled
            shortest = float(np.linalg.norm(ep.goal - ep.poses[0][:2]))
        ep.result = episode_result(ep.index, ep.layout_seed, ep.success, ep.xy, shortest,
                                   ep.collisions, grid, ep.steps, ep.reward, doors=doors,
                                   max_steps=ep.max_steps)


def rollout(cfg: EvaluateConfig, agent: Agent | None = None) -> Evaluation:
    """Run ``cfg.episodes`` closed-loop episodes and measure each; writes nothing."""
    if cfg.episodes < 1:
        raise LspeError(f"episodes: must be at least 1, got {cfg.episodes}")
    if cfg.num_envs < 1:
        raise LspeError(f"num_envs: must be at least 1, got {cfg.num_envs}")
    if cfg.max_steps < 1:
        raise LspeError(f"max_steps: must be at least 1, got {cfg.max_steps}")
    if cfg.cell <= 0:
        raise LspeError(f"cell: must be positive, got {cfg.cell}")
    if cfg.threads > 0:
        # The renderer (llvmpipe) runs threads of its own; two torch threads beside it on a busy
        # 2-core machine made a trained policy's rollout 14x slower (14 vs 204 steps/s).
        torch.set_num_threads(cfg.threads)
    agent = agent if agent is not None else load_agent(cfg.policy, cfg.seed, resolve_device(cfg.device),
                                                       cfg.tracker)
    image_size = cfg.image_size or policy_image_size(agent) or 64
    env_name = cfg.env or "LspeNav-v0"
    pairs, seeds = episode_plan(cfg)
    envs = [make_env(cfg, image_size) for _ in range(min(cfg.num_envs, cfg.episodes))]
    dt = float(getattr(envs[0].unwrapped, "dt", 0.1))
    nav = _is_nav_env(envs[0])
    queue = list(range(cfg.episodes))
    running: dict[int, Episode] = {}
    obs: dict[int, np.ndarray] = {}
    infos: dict[int, dict[str, Any]] = {}
    states: dict[int, np.ndarray] = {}
    finished: list[Episode] = []
    started = time.perf_counter()
    total_steps = 0
    bar = ProgressBar(total=cfg.episodes, desc=f"evaluate {agent.name} {cfg.level if nav else env_name}",
               unit="ep", disable=not cfg.progress, leave=False)

    def start(slot: int) -> None:
        index = queue.pop(0)
        env = envs[slot]
        pair = pairs[index]
        if nav:
            options = {"layout_seed": seeds[index], "level": cfg.level}
            if pair is not None:
                options.update(start=pair.start, goal=pair.goal)
            options["day"] = deployment_day_of(cfg, index, seeds[index], pair)
            o, info = env.reset(seed=cfg.seed, options=options)
        else:
            o, info = env.reset(seed=seeds[index] % 2**32)
        pose, goal = _pose_goal(info, env_name)
        layout = getattr(env.unwrapped, "layout", None) if nav else None
        ep = running[slot] = Episode(
            index, seeds[index] if nav else info.get("layout_seed"), [pose], goal,
            frames=[_image(o, env_name)] if index == 0 else None, layout=layout,
            max_steps=cfg.max_steps if pair is None else min(cfg.max_steps, pair.max_steps), pair=pair)
        if cfg.odometry != "exact":
            ep.odometer = Odometer(cfg, np.random.default_rng(np.random.SeedSequence(
                [cfg.seed, index, ODOMETRY_TAG])))
            ep.odom = ep.odometer.start_run(pose)
            ep.odom_goal = ep.odometer.to_odom(goal)  # given once, in the robot's frame, at the start
        obs[slot], infos[slot] = _image(o, env_name), info
        states[slot] = np.zeros(2, dtype=np.float32)
        agent.begin(slot, env, info)

    try:
        for slot in range(len(envs)):
            start(slot)
        while running:
            slots = sorted(running)
            images = np.stack([_resize(obs[s], image_size) for s in slots])
            goals = np.stack([running[s].seen_goal() for s in slots])
            state = np.stack([states[s] for s in slots])
            actions = np.asarray(agent.act(slots, images, goals, state, [infos[s] for s in slots]),
                                 dtype=np.float32).reshape(len(slots), 2)
            for slot, action in zip(slots, actions):
                ep = running[slot]
                o, reward, terminated, truncated, info = envs[slot].step(action)
                total_steps += 1
                pose, goal = _pose_goal(info, env_name)
                if ep.odometer is None:
                    states[slot] = body_velocity(ep.poses[-1], pose, dt)
                else:
                    odom = ep.odometer.step(pose, dt)
                    states[slot] = body_velocity(ep.odom, odom, dt)
                    ep.odom = odom
                ep.poses.append(pose)
                ep.goal = goal
                ep.steps += 1
                ep.reward += float(reward)
                ep.collisions += int(bool(info.get("collision", False)))
                ep.success = bool(info.get("success", terminated and reward > 0))
                obs[slot], infos[slot] = _image(o, env_name), info
                if ep.frames is not None:
                    ep.frames.append(obs[slot])
                if terminated or truncated or ep.success or ep.steps >= ep.max_steps:
                    finished.append(running.pop(slot))
                    bar.update(1)
                    if queue:
                        start(slot)
    finally:
        bar.close()
        for env in envs:
            env.close()

    finished.sort(key=lambda e: e.index)
    measure(finished, cfg.cell, nav)
    summary = summarize([e.result for e in finished])
    summary["odometry"] = cfg.odometry
    summary["deploy_day"] = cfg.deploy_day
    summary["appearance"] = cfg.appearance
    if cfg.odometry != "exact":
        drift = [e.goal_drift() for e in finished]
        summary["goal_drift_m"] = {"median": float(np.median(drift)), "max": float(np.max(drift))}
    seconds = time.perf_counter() - started
    summary["seconds"] = seconds
    summary["steps_per_second"] = total_steps / max(seconds, 1e-9)
    return Evaluation(finished, summary, seconds, total_steps)


def _resize(img: np.ndarray, size: int) -> np.ndarray:
    if img.shape[0] == size and img.shape[1] == size:
        return img
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)


# --- artifacts --------------------------------------------------------------------------


def heatmap_panels(evaluation: Evaluation, count: int, cell: float) -> list[plots.HeatmapPanel]:
    """One panel per episode, over its layout's floor plan when it has one."""
    episodes = evaluation.episodes[: max(1, count)]
    pooled = CoverageGrid.around([e.xy for e in evaluation.episodes], cell)
    panels = []
    for ep in episodes:
        r = ep.result
        title = (f"ep {ep.index}" + (f" · layout {ep.layout_seed - EVAL_SEED_BASE}"
                                     if ep.layout_seed is not None and ep.layout_seed >= EVAL_SEED_BASE
                                     else "")
                 + f"\n{'success' if r.success else 'fail'} · SPL {r.spl:.2f} · cov {r.coverage:.2f}")
        if ep.layout is not None:
            # A target pair is not the layout's own start and goal: leave those off the plan.
            plan, transform = ep.layout.floor_plan(px_per_m=20.0, markers=ep.pair is None)
            panels.append(plots.HeatmapPanel([ep.xy], layout_grid(ep.layout, cell), plan, transform,
                                             tuple(ep.poses[0][:2]), tuple(ep.goal), title))
        else:
            panels.append(plots.HeatmapPanel([ep.xy], pooled, None, None, tuple(ep.poses[0][:2]),
                                             tuple(ep.goal), title))
    return panels


def path_panels(evaluation: Evaluation, limit: int = PATH_PANELS) -> tuple[list[plots.PathsPanel], int]:
    """One panel per evaluated layout (the first ``limit``) with all its episodes' paths, and the
    number of layouts there were."""
    groups: dict[tuple[str, int], list[Episode]] = {}
    for ep in evaluation.episodes:
        if ep.layout is not None:
            groups.setdefault((ep.layout.level, ep.layout.seed), []).append(ep)
    panels = []
    for (_level, seed), eps in list(groups.items())[:limit]:
        plan, transform = eps[0].layout.floor_plan(px_per_m=40.0, markers=False)
        name = f"held-out layout {seed - EVAL_SEED_BASE}" if seed >= EVAL_SEED_BASE else f"layout {seed}"
        reached = sum(e.success for e in eps)
        panels.append(plots.PathsPanel(plan, transform, [e.xy for e in eps], [e.success for e in eps],
                                       [(float(e.goal[0]), float(e.goal[1])) for e in eps],
                                       f"{name}: {reached} of {len(eps)} reached"))
    return panels, len(groups)


def episode_pairs(evaluation: Evaluation) -> list[dict[str, Any]]:
    """Each episode's start (x, y, yaw), goal (x, y), doors, shortest path (m) and step limit."""
    return [{"start": [float(v) for v in (e.pair.start if e.pair else e.poses[0][:3])],
             "goal": [float(v) for v in (e.pair.goal if e.pair else e.goal[:2])],
             "doors": e.result.doors, "shortest": e.result.shortest_path_length,
             "max_steps": e.result.max_steps} for e in evaluation.episodes]


def write_artifacts(cfg: EvaluateConfig, evaluation: Evaluation, agent_name: str,
                    pictures: bool = True) -> dict[str, Path]:
    """metrics.json (last, so its presence means the rest is there), pictures, traces, config."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    with atomic_path(out / "config.yaml") as tmp:
        save_config(cfg, tmp.parent, tmp.name)
    paths["config"] = out / "config.yaml"
    with atomic_path(out / TRAJECTORIES_NPZ) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **{f"episode_{e.index}": np.array(e.poses) for e in evaluation.episodes})
    paths["trajectories"] = out / TRAJECTORIES_NPZ
    if pictures:
        short = agent_name if agent_name.startswith("scripted:") else "/".join(Path(agent_name).parts[-3:])
        title = (f"{short} · {cfg.env or cfg.level} · success {evaluation.summary['success_rate']:.2f}"
                 + ("" if cfg.env else f"\n{measured_on(cfg)}"))
        paths["heatmap"] = plots.coverage_heatmap(
            heatmap_panels(evaluation, cfg.heatmap_episodes, cfg.cell), out / HEATMAP_PNG, title)
        first = evaluation.episodes[0]
        if first.frames:
            paths["frames"] = plots.frame_strip(first.frames, out / FRAMES_PNG, count=cfg.frames,
                                                episode=first.index)
        panels, layouts = path_panels(evaluation)
        if panels:
            shown = f" (first {len(panels)} of {layouts} layouts)" if layouts > len(panels) else ""
            paths["paths"] = plots.path_map(
                panels, out / PATHS_PNG,
                f"{short}\n{cfg.level} · {len(evaluation.episodes)} episodes{shown} · success "
                f"{evaluation.summary['success_rate']:.2f}\n{measured_on(cfg)}")
    metrics = {
        "policy": agent_name,
        "env": cfg.env or "LspeNav-v0",
        "level": cfg.level if not cfg.env else None,
        "seed": cfg.seed,
        "layout_seeds": [e.layout_seed for e in evaluation.episodes],
        "layouts": f"recorded in {cfg.layouts_of}" if cfg.layouts_of else "held-out",
        "protocol": cfg.protocol,
        "pairs": episode_pairs(evaluation),
        "summary": evaluation.summary,
        "episodes": [e.result.to_dict() for e in evaluation.episodes],
        "config": to_dict(cfg),
    }
    with atomic_path(out / METRICS_JSON) as tmp:
        write_json(tmp, metrics)
    paths["metrics"] = out / METRICS_JSON
    return paths


def evaluate(cfg: EvaluateConfig, pictures: bool = True) -> tuple[Evaluation, dict[str, Path]]:
    """Roll the policy out, then write its metrics (and, with ``pictures``, heatmap and frames)."""
    agent = load_agent(cfg.policy, cfg.seed, resolve_device(cfg.device), cfg.tracker)
    evaluation = rollout(cfg, agent)
    paths = write_artifacts(cfg, evaluation, agent.name, pictures=pictures)
    log.info("evaluated %s on %d episodes: success %.2f, SPL %.2f (%.1f s)", agent.name,
             len(evaluation.episodes), evaluation.summary["success_rate"], evaluation.summary["spl"],
             evaluation.seconds)
    return evaluation, paths


def metrics_table(evaluation: Evaluation, title: str | None = None) -> str:
    return format_table(evaluation.summary, title)
