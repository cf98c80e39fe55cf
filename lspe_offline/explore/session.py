"""An exploration session: ``explore(ExploreConfig) -> ExploreResult``, runs recorded into a folder of bags.

The robot is set down once in the building (a random point of a random room) and drives itself for
``minutes`` of robot time in runs of ``run_seconds``, one bag file per run (``run_0000.mcap``, ...),
each an ordinary simulator bag (:func:`lspe_offline.sim.recorder.record_run`: the same topics,
messages and odometry model as ``simulate``), its start marker naming the ``driver``. A run starts
where the last one left the robot; it ends early when its driver has bumped into something
``collision_budget`` times, which counts as an operator's help (the operator turns the robot about
where it got stuck, and a new run starts there) and is written in its end marker (``"stopped":
"collision budget"``). The robot stays powered for the whole call: its odometry starts at (0, 0, 0)
once and runs on across the runs (``stay_powered``), as a Go2's does until it is switched off.

``explore.json`` in the folder is the session's ledger, rewritten after every finished bag: the
building, and per run its file, driver, seconds, collisions, why it stopped and where the robot was
left; for a map driver also its travels by how they ended (arrived, blocked, timed out, and "again":
set out for the place a failed travel had). A second call continues it: new runs become new bag
files, numbered, seeded and timed on from what is there, until the folder holds ``minutes`` of robot
time; finished bags are never rewritten.

Ctrl-C (SIGINT) ends the current run at its next control step: the run is closed with a stop (end
marker ``"stopped": "interrupted"``), its bag moved into place and the ledger updated before the
session returns; a second Ctrl-C stops at once, losing only the open run's temporary file.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from lspe_offline import checkpoint as ckpt
from lspe_offline.config import RunConfig, apply_threads, resolve_device, save_config
from lspe_offline.errors import LspeError
from lspe_offline.explore.drivers import (
    ERF_DRIVERS,
    MAP_DRIVERS,
    TRAVEL_ENDS,
    FrontierConfig,
    FrontierDriver,
    NoisyGoalDriver,
    RandomWalkDriver,
    map_driver,
)
from lspe_offline.model.lspe import FeatureConfig
from lspe_offline.progress import ProgressBar
from lspe_offline.se2 import wrap as wrap_angle
from lspe_offline.sim.layout import check_level
from lspe_offline.sim.odometry import DriftConfig, Odometer
from lspe_offline.sim.recorder import BASE_TIME_NS, ODOMETRY_TAG, RunTruth, SimConfig, StopRun

log = logging.getLogger(__name__)

LEDGER = "explore.json"
DRIVERS = ("erf", "rnd", "icm", "random", "noisynet", *MAP_DRIVERS)
PLACE_TAG = 0xE4B1
"""SeedSequence tag of where the robot is set down (the session's start, and after an operator's help)."""
MIN_RUN_SECONDS = 1.0
"""A session that lacks less than this (s) of its minutes is done (no run shorter is recorded)."""
DRIVER_TAG = 0xE4D2
"""SeedSequence tag of a run's driver generator."""


@dataclass
class ExploreConfig(RunConfig, FeatureConfig, FrontierConfig, DriftConfig):
    """What ``lspe-offline explore`` records, and how its driver decides."""

    checkpoint: Path | None = None
    """LSPE pretrain output (or its checkpoint folder): the ERF driver's encoder and D-SPN; also sets
    the camera's size."""
    building: Path | None = None
    """A simulated bag (or folder of bags) whose building to explore (its first layout)."""
    level: Literal["easy", "medium", "hard"] = "easy"
    """Layout difficulty of the building."""
    layout_seed: int | None = None
    """The building's layout seed, instead of --building."""
    minutes: float = 16.0
    """Robot time (min) the folder should hold; a second call adds runs up to it."""
    run_seconds: float = 240.0
    """Length (s) of one run (one bag file). Before keep_maps the frontier drivers' map was cleared at
    each run's start: on hard, 6 robot minutes in runs of 240 s covered 0.23 of the floor against 0.15
    in runs of 60 s (ERF driver, 2 seeds; the random walk 0.18 and 0.16;
    bench/results/explore-coverage.md)."""
    driver: Literal["erf", "rnd", "icm", "random", "noisynet", "erf-map", "erf-tour", "erf-thin",
                    "erf-route", "erf-doors", "erf-steer", "erf-rehearse", "erf-reach"] = "erf"
    """Who drives: the frontier driver scored by the ERF (erf), RND's or ICM's online bonus, the
    operator's random walk (random), noisy goal seeking (noisynet; a trained --policy with weight
    noise, else a controller with action noise), or the ERF frontier driver carried between the
    places of a graph --policy's map by that policy (erf-map; erf-tour: mostly travelling, to far
    places, 10 s of exploring at each; erf-thin: erf-tour to the places where the recording so far,
    the map's frames and this call's, is thinnest; erf-route: the map's routes driven end to end;
    erf-doors: from one of the map's bottlenecks to the next, the least passed first; erf-steer:
    erf-doors steered along the map's paths on the tracker's pose instead of by the policy's actor;
    erf-rehearse: erf-doors through each door, then back and forth along its own track twice;
    erf-reach: erf-doors that leaves a door after a few travels to it failed)."""
    policy: Path | None = None
    """A train-policy output, for --driver noisynet or a map driver (erf-map, erf-tour, erf-thin,
    erf-route, erf-doors, erf-steer, erf-rehearse, erf-reach)."""
    noise_sigma: float = 0.1
    """noisynet: std of the weight noise, as a share of each actor tensor's std."""
    collision_budget: int = 20
    """Bumps in one run before it ends and an operator's help is counted (0: no limit)."""
    odometry: Literal["exact", "go2"] = "go2"
    """exact: odometry is the true pose; go2: integrated with drift, as a Go2 reports it."""
    stay_powered: bool = True
    """The robot stays powered while it explores, so its odometry runs on from one run to the next, an
    operator's help included (the IMU feels the turn); each call is a power-up, at (0, 0, 0). The map
    reads such runs as continuing the one before (lspe_offline.mapping.pose_graph, step 1). Off
    (--no-stay-powered): the odometry restarts at every run's start, as an operator's recording's does
    (what explore did before 2026-12-24)."""
    keep_maps: bool = False
    """--keep-maps: the driver's memory outlives a run within one call: a map driver's visits and ERF at
    its map's places (that map's frame never restarts), and, when the robot stays powered, the frontier
    grid in the odometry frame. Off by default, each run starts with an empty memory: on the
    exploration benchmark's hard seeds 0-4 (erf-tour, powered) keeping it covered no more floor
    and the policy trained on it reached 54.4 % against 62.0 (paired -7.6; README, Exploration,
    2026-12-24 evening)."""
    direction: Literal["random", "expected"] = "expected"
    """ERF direction: one random unit z per run (Eq. 10) or the closed-form expectation (Eq. 11)."""
    image_size: int | None = None
    """Camera image side in pixels (square); default: the checkpoint's, else 64."""
    out: Path = Path("explore_runs")
    """Output folder of bags (run_0000.mcap, ...), explore.json and config.yaml."""
    seed: int = 0
    """Seed of every random choice (where the robot is set down, drivers, odometry, camera)."""


@dataclass
class ExploreResult:
    """What one call recorded, and what the folder holds now."""

    out: Path
    runs: list[RunTruth] = field(default_factory=list)
    """Ground truth of the runs this call recorded (true poses: for measuring coverage only)."""
    ledger: dict = field(default_factory=dict)
    interrupted: bool = False
    seconds: float = 0.0

    @property
    def robot_seconds(self) -> float:
        return float(sum(r["seconds"] for r in self.ledger.get("runs", [])))

    @property
    def operator_help(self) -> int:
        return sum(bool(r.get("operator_help")) for r in self.ledger.get("runs", []))

    @property
    def travels(self) -> dict[str, int] | None:
        """A map driver's travels in the folder by how they ended (:func:`ledger_travels`)."""
        return ledger_travels(self.ledger)


def ledger_travels(ledger: dict) -> dict[str, int] | None:
    """A ledger's travels by how they ended (:data:`~lspe_offline.explore.drivers.TRAVEL_ENDS`),
    summed over its runs (None: no run counted any, as for a driver without a map)."""
    runs = [r["travels"] for r in ledger.get("runs", []) if "travels" in r]
    if not runs:
        return None
    return {k: sum(r.get(k, 0) for r in runs) for k in TRAVEL_ENDS}


def check_config(cfg: ExploreConfig) -> None:
    check_level(cfg.level)
    checks = [
        ("minutes", cfg.minutes > 0, "must be positive"),
        ("run_seconds", cfg.run_seconds >= 1.0, "must be at least 1 s"),
        ("collision_budget", cfg.collision_budget >= 0, "must not be negative"),
        ("driver", cfg.driver in DRIVERS, f"must be one of {', '.join(DRIVERS)}"),
        ("building", cfg.building is not None or cfg.layout_seed is not None,
         "give --building BAG or --layout-seed N"),
        ("checkpoint", cfg.driver not in ERF_DRIVERS or cfg.checkpoint is not None,
         f"--driver {cfg.driver} needs it"),
        ("policy", cfg.driver not in MAP_DRIVERS or cfg.policy is not None,
         f"--driver {cfg.driver} needs a graph policy"),
        ("image_size", cfg.image_size is None or cfg.image_size >= 16, "must be at least 16"),
    ]
    for name, ok, why in checks:
        if not ok:
            raise LspeError(f"explore config field '{name}': {why}, got {getattr(cfg, name)!r}")


def building_seed(cfg: ExploreConfig) -> int:
    """The layout seed to explore: ``layout_seed``, or the first layout ``building`` was recorded in."""
    if cfg.layout_seed is not None:
        return int(cfg.layout_seed)
    from lspe_offline.evaluation.pairs import recorded_runs

    seeds = list(dict.fromkeys(r["layout_seed"] for r in recorded_runs(cfg.building, cfg.level)))
    if len(seeds) > 1:
        log.info("%s holds %d layouts; exploring the first, %d", cfg.building, len(seeds), seeds[0])
    return seeds[0]


def sim_config(cfg: ExploreConfig, image_size: int) -> SimConfig:
    """The recorder's config of every run: the simulator's defaults, the explorer's odometry and camera
    (one odometry frame for the call's runs when it stays powered)."""
    return SimConfig(level=cfg.level, seed=cfg.seed, image_width=image_size, image_height=image_size,
                     max_run_seconds=cfg.run_seconds, odometry=cfg.odometry,
                     odom_scale_error=cfg.odom_scale_error, odom_gyro_bias=cfg.odom_gyro_bias,
                     odometry_origin="session" if cfg.stay_powered else "run", starts="anywhere",
                     out=Path(cfg.out))


def set_down(layout, seed: int, index: int) -> np.ndarray:
    """Where an operator puts the robot down: a uniform point of a random room, any heading."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, PLACE_TAG]))
    room = int(rng.integers(len(layout.rooms)))
    x, y = layout.random_point(rng, room)
    return np.array([x, y, float(rng.uniform(-math.pi, math.pi))])


def freed(end: np.ndarray, seed: int, index: int) -> np.ndarray:
    """Where an operator who came to help leaves the robot: where it got stuck, turned about (±45°).
    Not carried to another room: that would give the drivers that bump most the most new ground."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, PLACE_TAG, 2]))
    return np.array([end[0], end[1], float(wrap_angle(end[2] + math.pi + rng.uniform(-math.pi / 4, math.pi / 4)))])


def run_goal(layout, start: np.ndarray, seed: int, index: int) -> np.ndarray:
    """A run's goal (for the bag's goal topic and reward): a uniform point of another room."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, index, PLACE_TAG, 1]))
    here = layout.room_at(float(start[0]), float(start[1]))
    others = [r.index for r in layout.rooms if r.index != here] or [r.index for r in layout.rooms]
    return np.array(layout.random_point(rng, others[int(rng.integers(len(others)))]))


def make_driver(cfg: ExploreConfig, image_size: int, model=None, dt: float = 0.1, bonus=None):
    """The driver ``cfg.driver`` names (``bonus`` replaces a frontier driver's own, for ablations)."""
    device = resolve_device(cfg.device)
    frontier = FrontierConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(FrontierConfig)})
    if cfg.driver in ("rnd", "icm", *ERF_DRIVERS):
        if bonus is None:
            from lspe_offline.explore.bonus import ERFBonus, ICMBonus, RNDBonus

            if cfg.driver in ERF_DRIVERS:
                bonus = ERFBonus(model, cfg.direction, cfg.num_samples, cfg.ddim_steps, cfg.feature_seed,
                                 device)
            else:
                bonus = (RNDBonus if cfg.driver == "rnd" else ICMBonus)(image_size, seed=cfg.seed,
                                                                        device=device)
        if cfg.driver in MAP_DRIVERS:
            from lspe_offline.policy.inference import Policy

            return map_driver(cfg.driver, Policy.load(cfg.policy, device), FrontierDriver(bonus, frontier, dt), dt)
        return FrontierDriver(bonus, frontier, dt, name=cfg.driver)
    if cfg.driver == "random":
        return RandomWalkDriver(dt)
    policy = None
    if cfg.policy is not None:
        from lspe_offline.policy.inference import Policy

        policy = Policy.load(cfg.policy, device)
    return NoisyGoalDriver(policy, cfg.noise_sigma, dt=dt)


class Guard:
    """The safety around a driver: a run ends after ``budget`` bumps (the operator's help), or at the
    next step after Ctrl-C (``stop()``, or a KeyboardInterrupt raised inside the driver)."""

    def __init__(self, driver, budget: int):
        self.driver = driver
        self.budget = budget
        self.stop_requested = False
        self.bumps = 0
        self._was_bumped = False

    def start_run(self, seed: int, **keep: bool) -> None:
        self.bumps, self._was_bumped = 0, False
        self.driver.start_run(seed, **keep)

    def stop(self) -> None:
        self.stop_requested = True

    def see(self, frame, odom_pose, twist) -> None:
        try:
            self.driver.see(frame, odom_pose, twist)
        except KeyboardInterrupt:
            self.stop_requested = True

    def command(self, pose: np.ndarray, bumped: bool) -> np.ndarray:
        if bumped and not self._was_bumped:
            self.bumps += 1  # one bump is the first blocked step of a contact
        self._was_bumped = bumped
        if self.stop_requested:
            raise StopRun("interrupted")
        if self.budget and self.bumps >= self.budget:
            raise StopRun("collision budget")
        try:
            return self.driver.command(pose, bumped)
        except KeyboardInterrupt:
            self.stop_requested = True
            raise StopRun("interrupted") from None


def read_ledger(out: Path, level: str, layout_seed: int) -> dict:
    """The folder's ledger (a new one for a new folder); a folder of another building is an error."""
    path = out / LEDGER
    if not path.is_file():
        return {"level": level, "layout_seed": layout_seed, "runs": [], "next_clock_ns": BASE_TIME_NS}
    ledger = ckpt.read_json(path)
    if (ledger.get("level"), ledger.get("layout_seed")) != (level, layout_seed):
        raise LspeError(f"{out}: explores the {ledger.get('level')} layout {ledger.get('layout_seed')}, "
                        f"not the {level} layout {layout_seed}; choose another --out")
    return ledger


def next_index(out: Path, ledger: dict) -> int:
    """The next run's number: after every run in the ledger and every bag in the folder (one a call
    finished but was killed before entering it is never rewritten)."""
    numbers = [r["episode"] for r in ledger["runs"]]
    for path in out.glob("run_*.mcap"):
        digits = path.name[len("run_"):-len(".mcap")]
        if digits.isdigit():
            numbers.append(int(digits))
    return max(numbers, default=-1) + 1


def write_ledger(out: Path, ledger: dict) -> None:
    with ckpt.atomic_path(out / LEDGER) as tmp:
        ckpt.write_json(tmp, ledger)


def explore(cfg: ExploreConfig, model=None, bonus=None, progress: bool | None = None) -> ExploreResult:
    """Record runs into ``cfg.out`` until it holds ``cfg.minutes`` of robot time (module docstring).

    ``model`` (an LSPE model) and ``bonus`` (a frontier driver's bonus) may be passed in already made.
    """
    check_config(cfg)
    from lspe_offline.sim.layout import generate_layout
    from lspe_offline.sim.recorder import _Outbox, _Timer, bulk_float64_arrays, record_run
    from lspe_offline.sim.world import LayoutWorld  # opens a GL context
    from lspe_offline.bags.writer import BagWriter

    started = time.perf_counter()
    apply_threads(cfg.threads)
    show = cfg.progress if progress is None else progress
    if model is None and cfg.checkpoint is not None and cfg.driver in ERF_DRIVERS:
        from lspe_offline.model.lspe import load_lspe_model

        model = load_lspe_model(cfg.checkpoint, resolve_device(cfg.device))
    size = cfg.image_size or (model.config.image_size if model is not None else None)
    if size is None and cfg.checkpoint is not None:
        from lspe_offline.model.lspe import checkpoint_image_size

        size = checkpoint_image_size(cfg.checkpoint)
    size = int(size or 64)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    lseed = building_seed(cfg)
    layout = generate_layout(cfg.level, lseed)
    ledger = read_ledger(out, cfg.level, lseed)
    save_config(cfg, out)
    sim = sim_config(cfg, size)
    dt = round(1e9 / sim.cmd_hz) / 1e9
    guard = Guard(make_driver(cfg, size, model, dt, bonus), cfg.collision_budget)
    # Powered: one odometer (one power-up) for this call's runs; else record_run makes one per run.
    odometer = Odometer(sim, np.random.default_rng(np.random.SeedSequence(
        [cfg.seed, ODOMETRY_TAG, next_index(out, ledger)]))) if cfg.stay_powered else None
    result = ExploreResult(out, ledger=ledger)
    timer = _Timer()
    world = LayoutWorld(layout, size, size)
    goal_seconds = cfg.minutes * 60.0
    have = result.robot_seconds
    bar = ProgressBar(total=max(0, math.ceil((goal_seconds - have) / cfg.run_seconds)), desc="explore",
                      unit="run", disable=not show)
    try:
        with ckpt.deferred_interrupt() as interrupted, bulk_float64_arrays():
            while have < goal_seconds - MIN_RUN_SECONDS and not guard.stop_requested:
                index = next_index(out, ledger)
                runs = ledger["runs"]
                last = runs[-1] if runs else None
                start = (set_down(layout, cfg.seed, index) if last is None
                         else freed(np.array(last["end"]), cfg.seed, index) if last.get("operator_help")
                         else np.array(last["end"]))
                goal = run_goal(layout, start, cfg.seed, index)
                sim.max_run_seconds = max(dt, min(cfg.run_seconds, goal_seconds - have))
                later = bool(result.runs) and cfg.keep_maps  # a run after the first of this call
                guard.start_run(int(np.random.SeedSequence([cfg.seed, index, DRIVER_TAG]).generate_state(1)[0]),
                                keep_grid=later and cfg.stay_powered, keep_places=later)
                name = f"run_{index:04d}.mcap"
                guard.stop_requested = guard.stop_requested or interrupted()
                with BagWriter(out / name) as writer:
                    outbox = _Outbox(writer, timer)
                    watcher = _InterruptWatcher(guard, interrupted)
                    truth, t_end = record_run(sim, index, lseed, world, outbox, timer,
                                              int(ledger["next_clock_ns"]), to_goal=False,
                                              odometer=odometer, driver=watcher, placed=(start, goal),
                                              marker={"driver": guard.driver.name})
                seconds = len(truth.t_ns) * dt
                runs.append({"file": name, "episode": index, "driver": guard.driver.name,
                             "seconds": seconds, "steps": int(len(truth.t_ns)),
                             "collisions": int(truth.collisions), "bumps": guard.bumps,
                             "stopped": truth.stopped, "operator_help": truth.stopped == "collision budget",
                             "success": truth.success, "end": [float(v) for v in truth.end]})
                travels = getattr(guard.driver, "travels", None)  # a map driver's, by how they ended
                if travels is not None:
                    runs[-1]["travels"] = dict(travels)
                ledger["next_clock_ns"] = int(t_end + int(sim.gap_seconds * 1e9))
                write_ledger(out, ledger)
                result.runs.append(truth)
                have += seconds
                bar.update(1)
                bar.set_postfix(minutes=f"{have / 60:.1f}", help=result.operator_help)
                if truth.stopped == "interrupted":
                    result.interrupted = True
    finally:
        bar.close()
        world.close()
    result.seconds = time.perf_counter() - started
    return result


class _InterruptWatcher:
    """Passes a Ctrl-C held back by :func:`~lspe_offline.checkpoint.deferred_interrupt` to the guard."""

    def __init__(self, guard: Guard, interrupted):
        self.guard = guard
        self.interrupted = interrupted

    def see(self, frame, odom_pose, twist) -> None:
        self.guard.see(frame, odom_pose, twist)

    def command(self, pose: np.ndarray, bumped: bool) -> np.ndarray:
        if self.interrupted():
            self.guard.stop()
        return self.guard.command(pose, bumped)


def describe(result: ExploreResult) -> str:
    """The command line's summary of a call."""
    ledger = result.ledger
    runs = ledger.get("runs", [])
    new = len(result.runs)
    lines = [f"explored the {ledger.get('level')} layout {ledger.get('layout_seed')}: {new} new run(s), "
             f"{len(runs)} in {result.out} ({result.robot_seconds / 60:.1f} min of robot time), "
             f"{result.operator_help} operator help event(s), in {result.seconds:.1f} s"]
    travels = result.travels
    if travels is not None:
        ended = travels["arrived"] + travels["blocked"] + travels["timed out"]
        lines.append(f"travels to the map's places: {travels['arrived']} of {ended} arrived, "
                     f"{travels['blocked']} blocked, {travels['timed out']} timed out; "
                     f"{travels['again']} set out again for a place just failed")
    if result.interrupted:
        lines.append("interrupted: the last run was closed early; call again to continue")
    return "\n".join(lines)


