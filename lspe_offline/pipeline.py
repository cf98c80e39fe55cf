"""One method, one dataset, end to end: simulate → convert → pretrain → relabel → train-policy → evaluate.

Each step writes into a folder of its own and finishes by writing
``done.json`` there (atomically, last), holding a fingerprint of the step's
settings and of the steps it builds on. A later run reuses a step whose
marker matches and redoes one whose settings changed, so an interrupted run
(or benchmark) picks up where it stopped, and methods that share a step
(one simulated dataset per level and seed, one pretraining per encoder) share
its folder:

```
<root>/sim/bags/                     simulated Go2 bags            (shared)
<root>/convert/dataset/              LeRobot v3 dataset             (shared)
<root>/pretrain-<encoder>/           LSPE / MICo checkpoint         (shared per encoder)
<root>/<method>/relabel/rewards/     r' = r + β·F̃
<root>/<method>/train/               IQL; train/policy is the deployable policy
<root>/<method>/train/policies/step-N/   the policy after N updates (learning curve)
<root>/<method>/evaluate/            metrics.json, heatmap.png, frames.png, curve.json
```

The methods (:data:`METHODS`) are a choice of encoder and bonus on this same
pipeline, as DESIGN.md asks ("each is a bonus (or encoder) choice, not a fork
of the trainer"). The three ablation-style rows form a 2x2 with "no bonus":

=============  =======  =====  ================================================
method         encoder  bonus  what it isolates
=============  =======  =====  ================================================
LSPE           lspe     lspe   the full method
LSPE w/o ERF   lspe     none   the exploration reward (vs LSPE)
LSPE w MSD     mico     lspe   the temporal-aware encoder (vs LSPE)
no bonus       mico     none   neither: plain MICo features, task reward only
RND            mico     rnd    RND's bonus on the baseline features
ICM            mico     icm    ICM's bonus on the baseline features
=============  =======  =====  ================================================

The paper's baselines are separate methods without LSPE's encoder, so no
bonus, RND and ICM get the baseline (MICo) representation, and LSPE vs RND
compares method with method as Table 1 does; the ablations change one LSPE
component each. A ``mico`` checkpoint still trains its D-SPN (as a passenger),
so the ERF works on it.

The learning curve comes from training the policy in stages with
``train-policy --resume`` (bit-identical continuation) and keeping the
deployable policy after each stage.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import logging
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import torch

from lspe_offline.checkpoint import atomic_path, read_json, write_json
from lspe_offline.config import RunConfig, check_bounds, save_config, shared_fields, to_dict
from lspe_offline.errors import LspeError
from lspe_offline.model.lspe import SamplingConfig
from lspe_offline.policy.planner import TRACKER_FIELDS
from lspe_offline.policy.train import LearnerConfig
from lspe_offline.sim.odometry import DriftConfig, OdometryConfig
from lspe_offline.sim.recorder import RecordingConfig

log = logging.getLogger(__name__)

DONE_JSON = "done.json"
STARTED_JSON = "started.json"
CURVE_JSON = "curve.json"


@dataclasses.dataclass(frozen=True)
class Method:
    """A row of the comparison: which encoder the policy's features come from, which bonus, which learner.

    ``learner`` None takes the config's (``learner``); ``features`` "pose" is the privileged diagnostic
    (the true pose instead of u); ``beta_scale`` multiplies the config's β (−1 subtracts the bonus:
    anti-exploration, as offline RL usually uses novelty; other values make the β sweep)."""

    label: str
    encoder: Literal["lspe", "mico"]
    bonus: Literal["lspe", "rnd", "icm", "none"]
    learner: Literal["iql", "gcbc", "graph"] | None = None
    features: Literal["latent", "pose"] = "latent"
    beta_scale: float = 1.0
    place_poses: Literal["map", "odometry"] | None = None
    """The graph learner's places: None takes the config's (``place_poses``); odometry is the
    raw-odometry map (what the pose graph is for)."""
    place_descriptor: Literal["latent", "pixels", "learned", "cnn"] | None = None
    """What the graph learner's places are recognised by: None takes the config's
    (``place_descriptor``); pixels: thumbnails, the pixel baseline of issue #22."""
    deploy_day: Literal["same", "changed"] = "same"
    """The day the row is evaluated on (:mod:`lspe_offline.sim.appearance`)."""
    trains_as: str | None = None
    """The row whose relabelled rewards and policy this row evaluates (a changed-day row is its
    same-day row's policy on another day): None trains its own."""


METHODS: dict[str, Method] = {
    "lspe": Method("LSPE", "lspe", "lspe"),
    "lspe_wo_erf": Method("LSPE w/o ERF", "lspe", "none"),
    "lspe_w_msd": Method("LSPE w MSD", "mico", "lspe"),
    "rnd": Method("RND", "mico", "rnd"),
    "icm": Method("ICM", "mico", "icm"),
    "no_bonus": Method("no bonus", "mico", "none"),
    # Reference rows: the same data and features, another learner or another use of the bonus.
    "lspe_penalty": Method("LSPE, bonus as penalty (−β)", "lspe", "lspe", beta_scale=-1.0),
    "lspe_beta_x0.1": Method("LSPE, β × 0.1", "lspe", "lspe", beta_scale=0.1),
    "lspe_beta_x10": Method("LSPE, β × 10", "lspe", "lspe", beta_scale=10.0),
    "lspe_raw_map": Method("LSPE on the raw-odometry map", "lspe", "lspe", place_poses="odometry"),
    "lspe_flat": Method("LSPE · flat IQL", "lspe", "lspe", learner="iql"),
    "no_bonus_flat": Method("no bonus · flat IQL", "mico", "none", learner="iql"),
    "gcbc": Method("GCBC", "lspe", "none", learner="gcbc"),
    "pixel_bank": Method("LSPE · pixel-thumbnail place bank", "lspe", "lspe", place_descriptor="pixels"),
    # The same policies on a changed deployment day (issue #22): light, boxes and people the recording
    # never saw.
    "lspe_changed": Method("LSPE · changed day", "lspe", "lspe", deploy_day="changed", trains_as="lspe"),
    "lspe_wo_erf_changed": Method("LSPE w/o ERF · changed day", "lspe", "none", deploy_day="changed",
                                  trains_as="lspe_wo_erf"),
    "no_bonus_changed": Method("no bonus · changed day", "mico", "none", deploy_day="changed",
                               trains_as="no_bonus"),
    "pixel_bank_changed": Method("LSPE · pixel-thumbnail place bank · changed day", "lspe", "lspe",
                                 place_descriptor="pixels", deploy_day="changed", trains_as="pixel_bank"),
    # Privileged diagnostics: the true pose instead of u (never deployable).
    "priv_iql": Method("flat IQL on the true pose (diagnostic)", "lspe", "none", learner="iql",
                       features="pose"),
    "priv_gcbc": Method("GCBC on the true pose (diagnostic)", "lspe", "none", learner="gcbc",
                        features="pose"),
    "priv_graph": Method("graph on the true pose (diagnostic)", "lspe", "none", learner="graph",
                         features="pose"),
}


#: The scripted reference rows, as tables label them.
REFERENCES = {"oracle": "oracle (shortest path)", "greedy": "greedy (goal vector only)", "random": "random",
              "still": "still"}


@dataclasses.dataclass
class ScaleConfig(RunConfig, SamplingConfig, RecordingConfig, OdometryConfig, LearnerConfig):
    """How big each step is: shared by ``run`` (one method) and ``benchmark`` (all of them); the
    recording's fields are its dataset's, the learner's its method rows' (a method may name its own);
    the odometry's are the recording robot's and, for its drift, the evaluated robot's."""

    runs: int = 12
    layouts: int = 6
    """Training layouts the runs cycle through (heldout protocol; the target protocol records one
    building)."""
    max_run_seconds: float = 40.0
    protocol: Literal["heldout", "target"] = "heldout"
    """target: the paper's real-robot protocol, recorded runs and evaluation in one building (runs set
    down anywhere in it; new start/goal pairs); heldout: evaluation in floor plans never recorded."""
    image_size: int = 64
    """Camera / encoder image side in pixels."""
    appearance: Literal["fixed", "varied"] = "fixed"
    """How the recorded building looks from run to run (``simulate --appearance``): fixed, or varied
    (each run's own light, boxes, people and camera effects)."""
    image_norm: Literal["none", "per_image"] = "none"
    """The encoder's input scaling (``pretrain --image-norm``): per_image standardises each frame."""
    augment_color: float = 0.0
    """Colour jitter strength of pretraining (``pretrain --augment-color``); 0: none."""
    pretrain_steps: int = 150
    """Encoder + D-SPN updates."""
    pretrain_batch_size: int = 32
    """Windows per pretraining update."""
    beta: float = 0.01
    """β of r' = r + β·F̃ (see ``relabel --beta``)."""
    bonus_steps: int = 150
    """Training steps of the RND / ICM networks."""
    num_samples: int = 4
    ddim_steps: int = 5
    policy_steps: int = 1000
    """IQL updates."""
    policy_batch_size: int = 256
    """Transitions per IQL update."""
    curve_points: int = 2
    """Policies evaluated along training for the learning curve (1 = the final one only)."""
    eval_episodes: int = 4
    """Evaluation episodes per evaluated policy (new start/goal pairs, or held-out layouts)."""
    train_layout_episodes: int = 0
    """Episodes of the final policy in its own training layouts (a sanity row: does it fit what it
    was trained on?); 0 skips it."""
    eval_max_steps: int = 300
    """Control steps before an evaluation episode fails."""
    num_envs: int = 4
    """Simulators stepped together during evaluation (batched policy inference)."""
    threads: int = 1
    """CPU threads for torch in every step; 0 keeps torch's default (one per core)."""


@dataclasses.dataclass
class PipelineConfig(ScaleConfig):
    """``lspe-offline run``: one method on one simulated dataset, sized to finish in minutes.

    Its defaults are the benchmark's quick cut (``bench/configs/quick.yaml``) for one method: the Go2's
    odometry restarting at every run, 30 runs of up to 60 s (about 16 min of driving) in one building
    and 50 new start/goal pairs there, with the ``greedy`` script on the same pairs for scale (README,
    first lines, for what it reached and how long it took)."""

    protocol: Literal["heldout", "target"] = "target"
    """target (the default here): the runs and the evaluation in one building, as a robot owner
    records and drives; heldout: evaluation in floor plans never recorded."""
    learner: Literal["iql", "gcbc", "graph"] = "graph"
    """The policy learner (see ``train-policy --learner``); graph reaches far goals, iql is flat IQL."""
    odometry: Literal["exact", "go2"] = "go2"
    """go2 (the default here, as a robot reports it): integrated from the body's motion with a per-run
    scale error, a gyro bias and noise; exact: the true pose in the world frame."""
    odometry_origin: Literal["session", "run"] = "run"
    """run (the default here, as a Go2 powered up for each run): (0, 0, 0) at every run's start;
    session: one odometry frame for the whole bag."""
    runs: int = 30
    max_run_seconds: float = 60.0
    pretrain_steps: int = 600
    """Encoder + D-SPN updates."""
    bonus_steps: int = 200
    """Training steps of the RND / ICM networks."""
    num_samples: int = 8
    ddim_steps: int = 10
    policy_steps: int = 2000
    """IQL updates."""
    curve_points: int = 1
    """Policies evaluated along training for the learning curve (1 = the final one only)."""
    eval_episodes: int = 50
    """Evaluation episodes (new start/goal pairs, or held-out layouts)."""
    eval_max_steps: int = 600
    """Control steps before an evaluation episode fails (a target pair's limit comes from its shortest
    path, at most this)."""
    num_envs: int = 6
    """Simulators stepped together during evaluation (batched policy inference)."""
    reference: Literal["greedy", "oracle", "random", "still", "none"] = "greedy"
    """A scripted policy driven on the same pairs and printed beside the method's result, so that its
    number has a scale (greedy steers straight at the goal); none skips it."""
    method: str = "lspe"
    """Which row of the comparison to run: a key of :data:`METHODS` (see the module docstring)."""
    level: Literal["easy", "medium", "hard"] = "easy"
    """Simulator difficulty for both the training bags and the evaluation."""
    seed: int = 0
    """Seed of the dataset, every training step and the evaluation's start/goal pairs (or held-out
    layouts)."""
    out: Path = Path("runs/run")
    """Root folder; finished steps found there (done.json) are reused."""


UNUSED_BY_PROTOCOL = {"target": ("layouts",), "heldout": ()}
"""The :class:`ScaleConfig` fields a protocol does not read: the target protocol records one building
per level and seed (:func:`recorded_layouts`), whatever ``layouts`` says."""


def protocol_sizes(cfg: ScaleConfig) -> dict[str, Any]:
    """``cfg``'s :class:`ScaleConfig` fields (as :func:`~lspe_offline.config.to_dict` spells them) that
    its protocol reads: what a results file lists as the sizes it was made at."""
    scale = {f.name for f in dataclasses.fields(ScaleConfig)} - set(UNUSED_BY_PROTOCOL[cfg.protocol])
    return {k: v for k, v in to_dict(cfg).items() if k in scale}


def recorded_layouts(cfg: ScaleConfig) -> int:
    """Layouts the training runs cycle through: ``layouts``, or the target protocol's one building."""
    return 1 if cfg.protocol == "target" else cfg.layouts


def check_scale(cfg: ScaleConfig) -> None:
    """Raise :class:`~lspe_offline.config.ConfigError` naming the first size outside its
    :data:`~lspe_offline.config.BOUNDS` entry (as the command line does), before any step runs."""
    check_bounds(cfg)


def fingerprint(key: Any) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def step(folder: Path, name: str, key: dict[str, Any], work: Callable[[Path], dict[str, Any] | None],
         keep_partial: bool = False) -> dict[str, Any]:
    """Run ``work(folder)`` unless ``folder/done.json`` records the same ``key``; then mark it done.

    A folder without a matching marker is a leftover of an interrupted or
    differently configured run: it is cleared first, unless ``keep_partial``
    (a step that resumes from its own checkpoints) and ``started.json`` shows
    the leftover was begun with the same settings.
    """
    folder = Path(folder)
    marker, started_marker = folder / DONE_JSON, folder / STARTED_JSON
    fp = fingerprint(key)
    if marker.is_file():
        done = read_json(marker)
        if done.get("fingerprint") == fp:
            log.info("%s: reusing %s", name, folder)
            return done
        log.warning("%s: %s was made with other settings; redoing it", name, folder)
    resumable = (keep_partial and not marker.is_file() and started_marker.is_file()
                 and read_json(started_marker).get("fingerprint") == fp)
    if folder.exists() and not resumable:
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with atomic_path(started_marker) as tmp:
        write_json(tmp, {"step": name, "fingerprint": fp})
    log.info("%s: %s%s", name, "resuming " if resumable else "", folder)
    started = time.perf_counter()
    info = work(folder) or {}
    record = {"step": name, "fingerprint": fp, "seconds": time.perf_counter() - started,
              "finished": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
              "key": key, **info}
    with atomic_path(marker) as tmp:
        write_json(tmp, record)
    return record


#: Fields that say where or how visibly a step runs, not what it makes: the run fields and the places.
NOT_RESULTS = (*(f.name for f in dataclasses.fields(RunConfig)), "out", "cache_dir", "feature_cache_dir",
               "workers", "executor", "staging", "keep_staging", "slurm_partition", "slurm_time")


ADDED_LATER = {"image_fit": "crop", "odometry": "exact", "odometry_origin": "session", "odom_scale_error": 0.03,
               "odom_gyro_bias": 2.0, "place_poses": "odometry", "map_frame": "auto",
               "map_odometry": "exact", "appearance": "fixed", "deploy_day": "same",
               "place_descriptor": "latent", "image_norm": "none", "augment_color": 0.0, "map_cycle_check": False,
               "track_window": 0, "track_votes": 8, "track_switch": 0.0, "track_gain": 0.2, "track_patience": 10,
               "track_goal_margin": 0.0, "place_spacing": 0.0, "stay_powered": False, "keep_maps": False,
               "place_cnn_steps": 800, "tracker": {}, "skip_bumps": 0.0,
               "operator_weight": 1.0}
"""Fields added after finished steps were recorded, with the value that does what the code did before
(``crop`` of a square simulator frame is the old resize): left out of a key while they hold it, so
those steps stay reusable."""


def plain_key(cfg: Any, drop: tuple[str, ...] = ()) -> dict[str, Any]:
    """A step config as a fingerprint key: what changes results, not where or how visibly it runs."""
    return {k: v for k, v in to_dict(cfg).items()
            if k not in NOT_RESULTS + drop and not (k in ADDED_LATER and ADDED_LATER[k] == v)}


# --- the shared steps -----------------------------------------------------------------------


def dataset_step(cfg: PipelineConfig, root: Path) -> tuple[Path, dict[str, Any]]:
    """Simulate the training bags and convert them: the dataset every method of (level, seed) uses."""
    from lspe_offline.sim import SimConfig, simulate

    target = cfg.protocol == "target"
    sim_cfg = SimConfig(**shared_fields(cfg, RecordingConfig) | shared_fields(cfg, OdometryConfig)
                        | {"layouts": recorded_layouts(cfg), "appearance": cfg.appearance},
                        level=cfg.level, seed=cfg.seed, out=root / "sim" / "bags",
                        image_width=cfg.image_size, image_height=cfg.image_size,
                        starts="anywhere" if target else "layout")

    def simulate_work(folder: Path) -> dict[str, Any]:
        result = simulate(sim_cfg, progress=cfg.progress)
        return {"runs": len(result.runs), "steps": result.steps, "successes": result.successes,
                "layout_seeds": sorted({r.layout_seed for r in result.runs}),
                "driving_minutes": result.steps / sim_cfg.cmd_hz / 60}

    # starts is left out of the key while it holds its default, so earlier datasets stay reusable.
    sim = step(root / "sim", "simulate", {"sim": plain_key(sim_cfg, () if target else ("starts",))},
               simulate_work)
    return convert_step(cfg, root, sim_cfg.out, sim)


def convert_step(cfg: ScaleConfig, root: Path, bags: Path, upstream: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """Convert ``bags`` (the done record of the step that made them is ``upstream``) into
    ``root/convert/dataset``, the LeRobot dataset the later steps read."""
    from lspe_offline.data.convert import ConvertConfig, convert

    conv_cfg = ConvertConfig(image_size=cfg.image_size, progress=cfg.progress)
    dataset = root / "convert" / "dataset"

    def convert_work(folder: Path) -> dict[str, Any]:
        report = convert(bags, dataset, conv_cfg)
        return {"episodes": report.episodes, "frames": report.frames,
                "driving_minutes": upstream.get("driving_minutes")}

    conv = step(root / "convert", "convert", {"convert": plain_key(conv_cfg), "sim": upstream["fingerprint"]},
                convert_work)
    return dataset, conv


def pretrain_step(cfg: PipelineConfig, root: Path, encoder: str, dataset: Path,
                  upstream: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """Pretrain one encoder (lspe or mico) on the dataset; resumes from its own checkpoint."""
    from lspe_offline.model.pretrain import PretrainConfig, pretrain

    folder = root / f"pretrain-{encoder}"
    pre_cfg = PretrainConfig(**cfg.run_fields(), data=str(dataset), out=str(folder), seed=cfg.seed,
                             steps=cfg.pretrain_steps, batch_size=cfg.pretrain_batch_size,
                             encoder=encoder, num_samples=cfg.num_samples, ddim_steps=cfg.ddim_steps,
                             image_norm=cfg.image_norm, augment_color=cfg.augment_color,
                             save_every=max(50, cfg.pretrain_steps // 4), cache_dir=str(root / "cache"))

    def work(out: Path) -> dict[str, Any]:
        resumable = (out / "checkpoint" / "training_state.pt").is_file()
        result = pretrain(dataclasses.replace(pre_cfg, resume=resumable))
        diag = result.diagnostics or {}
        return {"steps_per_second": result.steps_per_second,
                "diagnostics": {k: diag.get(k) for k in ("trained", "untrained") if k in diag}}

    done = step(folder, f"pretrain {encoder}",
                {"pretrain": plain_key(pre_cfg, ("data", "resume")),
                 "data": upstream["fingerprint"]}, work, keep_partial=True)
    return folder, done


# --- one method -----------------------------------------------------------------------------


def curve_steps(total: int, points: int) -> list[int]:
    """Policy update counts at which to keep a policy: ``points`` of them, evenly spaced, ending at
    ``total``."""
    points = max(1, min(points, total))
    return sorted({round(total * (i + 1) / points) for i in range(points)})


def method_steps(cfg: PipelineConfig, root: Path, method_name: str, dataset: Path,
                 pretrained: Path, pretrain_done: dict[str, Any], layouts_of: Path | None = None) -> dict[str, Any]:
    """Relabel, train the policy in stages, and evaluate each stage's policy. ``layouts_of`` (target
    protocol) is the recording whose building and runs the pairs are drawn against: by default
    ``root/sim/bags``; rows trained on other data pass one recording so that they share their pairs."""
    from lspe_offline.evaluation.rollout import evaluate
    from lspe_offline.policy.train import PolicyTrainConfig, train_policy
    from lspe_offline.rewards.relabel import RelabelConfig, relabel

    method = METHODS[method_name]
    if method.trains_as is not None and METHODS[method.trains_as].deploy_day != "same":
        raise LspeError(f"method {method_name}: trains_as names {method.trains_as}, not a row that trains")
    # A row that evaluates another row's policy shares its relabel and train folders (and keys).
    trained = METHODS[method.trains_as or method_name]
    base = root / (method.trains_as or method_name)
    learner = trained.learner or cfg.learner
    # What relabel and train-policy read alike: the ERF's u_t must be the policy's feature.
    inputs = {**cfg.run_fields(), "data": dataset, "checkpoint": pretrained, "seed": cfg.seed,
              "feature_seed": cfg.seed, "num_samples": cfg.num_samples, "ddim_steps": cfg.ddim_steps,
              "cache_dir": root / "cache"}
    rel_cfg = RelabelConfig(**inputs, bonus=trained.bonus, beta=trained.beta_scale * cfg.beta,
                            steps=cfg.bonus_steps, out=base / "relabel" / "rewards")

    def relabel_work(folder: Path) -> dict[str, Any]:
        meta = relabel(rel_cfg).meta
        return {k: meta.get(k) for k in ("bonus", "beta", "normaliser", "bonus_normalised_mean",
                                         "bonus_normalised_max", "seconds")}

    rel = step(base / "relabel", f"relabel {method_name}",
               {"relabel": plain_key(rel_cfg, ("data", "checkpoint")),
                "pretrain": pretrain_done["fingerprint"]}, relabel_work)

    stages = curve_steps(cfg.policy_steps, cfg.curve_points)
    train_cfg = PolicyTrainConfig(**inputs | shared_fields(cfg, LearnerConfig) | {
                                      "threads": cfg.threads or torch.get_num_threads(), "learner": learner,
                                      "place_poses": trained.place_poses or cfg.place_poses,
                                      "place_descriptor": trained.place_descriptor or cfg.place_descriptor,
                                      # the recording's odometry, as its robot's owner would know it
                                      "map_odometry": "exact" if cfg.odometry == "exact" else "drifting"},
                                  rewards=rel_cfg.out, out=base / "train", batch_size=cfg.policy_batch_size,
                                  features=trained.features, feature_cache_dir=root / "cache" / "features")

    def train_work(folder: Path) -> dict[str, Any]:
        policies = folder / "policies"
        result: dict[str, Any] = {}
        for n in stages:
            kept = policies / f"step-{n:07d}"
            if (kept / "config.json").is_file():
                continue
            resumable = (folder / "checkpoint" / "training_state.pt").is_file()
            result = train_policy(dataclasses.replace(
                train_cfg, steps=n, save_every=n, log_every=max(1, min(500, n)), resume=resumable))
            with atomic_path(kept) as tmp:
                shutil.copytree(folder / "policy", tmp)
        if not result and (folder / "metrics.json").is_file():
            # Every stage was kept before a kill stopped the run short of done.json: the last
            # stage's metrics are on disk.
            result = read_json(folder / "metrics.json")
        return {"stages": stages, "updates_per_second": result.get("updates_per_second"),
                "start_value_last": result.get("start_value_last"),
                "return_decomposition": result.get("return_decomposition")}

    # track, recover and the place poses are read by the graph learner alone: left out of the flat learners' keys.
    graph_only = () if train_cfg.learner == "graph" else ("track", "recover", "place_poses", "map_frame",
                                                          "map_odometry", "place_descriptor", "map_cycle_check",
                                                          "place_cnn_steps")
    # The tracker's settings are the evaluation's (Policy.load's ``tracker``), never the training's: a
    # policy trained once is evaluated with each.
    train = step(base / "train", f"train-policy {method_name}",
                 {"train": plain_key(train_cfg, ("data", "checkpoint", "rewards", "steps", "save_every",
                                                 "log_every", "resume", *TRACKER_FIELDS) + graph_only),
                  "stages": stages, "relabel": rel["fingerprint"]}, train_work, keep_partial=True)

    eval_cfg = dataclasses.replace(evaluate_config(cfg, root, layouts_of=layouts_of), deploy_day=method.deploy_day,
                                   tracker=tracker_of(train_cfg))
    evaluation = root / method_name / "evaluate"

    train_layouts_cfg = dataclasses.replace(eval_cfg, episodes=cfg.train_layout_episodes, protocol="heldout",
                                            layouts_of=str(root / "sim" / "bags"))

    def evaluate_work(folder: Path) -> dict[str, Any]:
        curve = []
        for n in stages:
            policy = base / "train" / "policies" / f"step-{n:07d}"
            final = n == stages[-1]
            out = folder if final else folder / "curve" / f"step-{n:07d}"  # folder is ``evaluation``
            ev_cfg = dataclasses.replace(eval_cfg, policy=str(policy), out=out)
            if not final and (out / "metrics.json").is_file():
                summary = read_json(out / "metrics.json")["summary"]
            else:
                summary = evaluate(ev_cfg, pictures=final)[0].summary
            curve.append({"step": n, **summary})
        with atomic_path(folder / CURVE_JSON) as tmp:
            write_json(tmp, curve)
        done: dict[str, Any] = {"summary": curve[-1], "curve": curve}
        if cfg.train_layout_episodes:
            final_policy = base / "train" / "policies" / f"step-{stages[-1]:07d}"
            done["train_layouts"] = evaluate(dataclasses.replace(
                train_layouts_cfg, policy=str(final_policy), out=folder / "training_layouts"),
                pictures=False)[0].summary
        return done

    # layouts_of is the dataset's own bag (target protocol) or empty: not a setting, left out of the key.
    ev_key = {"evaluate": evaluation_key(eval_cfg, ("policy", "layouts_of")),
              "train": train["fingerprint"]}
    if cfg.train_layout_episodes:  # absent otherwise, so earlier runs' evaluations stay reusable
        ev_key["train_layouts"] = cfg.train_layout_episodes
    ev = step(evaluation, f"evaluate {method_name}", ev_key, evaluate_work, keep_partial=True)
    return {"method": method_name, "label": method.label, "encoder": method.encoder,
            "bonus": method.bonus, "summary": ev["summary"], "curve": ev["curve"],
            "train_layouts": ev.get("train_layouts"),
            "learner": learner, "features": method.features, "beta": rel_cfg.beta,
            "return_decomposition": train.get("return_decomposition"),
            "seconds": {"relabel": rel["seconds"], "train": train["seconds"], "evaluate": ev["seconds"]},
            "deploy_day": method.deploy_day,
            "policy": str(base / "train" / "policy"), "evaluation": str(evaluation)}


def evaluation_key(eval_cfg, drop: tuple[str, ...]) -> dict[str, Any]:
    """An evaluation's step key without ``drop`` and, while they hold their defaults, ``protocol`` and
    each tracker setting (so that evaluations made before the fields existed stay reusable)."""
    key = plain_key(eval_cfg, drop + (("protocol",) if eval_cfg.protocol == "heldout" else ()))
    tracker = {k: v for k, v in key.pop("tracker", {}).items() if TRACKER_DEFAULTS.get(k) != v}
    return key | ({"tracker": tracker} if tracker else {})


TRACKER_DEFAULTS = {setting: ADDED_LATER[name] for name, setting in TRACKER_FIELDS.items()}


def tracker_of(train_cfg) -> dict[str, Any]:
    """The tracker settings a tracking graph policy trained with ``train_cfg`` is evaluated with: every
    one of them, so a policy reused from a run with other settings drives with these ({}: no tracker)."""
    if train_cfg.learner != "graph" or not train_cfg.track or train_cfg.features == "pose":
        return {}
    return {setting: getattr(train_cfg, name) for name, setting in TRACKER_FIELDS.items()}


def evaluate_config(cfg: ScaleConfig, root: Path, level: str | None = None, seed: int | None = None,
                    layouts_of: Path | None = None):
    """The evaluation every row of (level, seed) gets: held-out layouts, or the target protocol's new
    start/goal pairs in the building the dataset under ``root`` (or the bags ``layouts_of``) was
    recorded in."""
    from lspe_offline.evaluation.rollout import EvaluateConfig

    target = cfg.protocol == "target"
    return EvaluateConfig(**cfg.run_fields(), **shared_fields(cfg, DriftConfig),
                          level=level or cfg.level, episodes=cfg.eval_episodes,
                          seed=cfg.seed if seed is None else seed, max_steps=cfg.eval_max_steps,
                          num_envs=cfg.num_envs, protocol=cfg.protocol, appearance=cfg.appearance,
                          layouts_of=str(layouts_of or root / "sim" / "bags") if target else "")


def reference_rows(cfg: ScaleConfig, root: Path, names: list[str], level: str | None = None,
                   seed: int | None = None) -> dict[str, dict[str, Any]]:
    """Scripted policies (:data:`REFERENCES`) on the evaluation the methods of (level, seed) under
    ``root`` get, the same layouts or pairs; reused when measured alike."""
    from lspe_offline.evaluation.rollout import evaluate

    rows = {}
    base = evaluate_config(cfg, root, level, seed)
    for name in names:
        ev_cfg = dataclasses.replace(base, policy=f"scripted:{name}", out=root / "reference" / name,
                                     image_size=cfg.image_size)
        # layouts_of is the dataset's own bag or empty: not part of the key.
        done = step(ev_cfg.out, f"reference {name}", {"evaluate": evaluation_key(ev_cfg, ("layouts_of",))},
                    lambda folder, c=ev_cfg: {"summary": evaluate(c)[0].summary})
        rows[name] = done["summary"]
    return rows


def run_methods(cfg: PipelineConfig, methods: list[str], root: Path | None = None) -> dict[str, Any]:
    """Every method in ``methods`` on the one dataset of ``(cfg.level, cfg.seed)`` under ``root``."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise LspeError(f"methods: unknown {', '.join(unknown)}; known: {', '.join(METHODS)}")
    check_scale(cfg)
    root = Path(root if root is not None else cfg.out)
    if cfg.threads > 0:
        # On a busy 2-core machine pretraining ran 5x faster on 1 thread than on 2 (oversubscribed
        # threads spin); train-policy sets its own count anyway, so set it once for every step.
        torch.set_num_threads(cfg.threads)
    started = time.perf_counter()
    dataset, conv = dataset_step(cfg, root)
    pretrained: dict[str, tuple[Path, dict[str, Any]]] = {}
    results = {}
    for name in methods:
        encoder = METHODS[name].encoder
        if encoder not in pretrained:
            pretrained[encoder] = pretrain_step(cfg, root, encoder, dataset, conv)
        folder, done = pretrained[encoder]
        results[name] = method_steps(cfg, root, name, dataset, folder, done)
    return {"level": cfg.level, "seed": cfg.seed, "root": str(root), "dataset": str(dataset),
            "driving_minutes": conv.get("driving_minutes"), "methods": results,
            "seconds": time.perf_counter() - started}


def run_pipeline(cfg: PipelineConfig) -> dict[str, Any]:
    """``lspe-offline run``: ``cfg.method`` end to end under ``cfg.out``, then ``cfg.reference`` on the same
    pairs; writes ``run.json`` (both results under ``methods`` and ``references``)."""
    check_scale(cfg)
    root = Path(cfg.out)
    root.mkdir(parents=True, exist_ok=True)
    save_config(cfg, root)
    started = time.perf_counter()
    result = run_methods(cfg, [cfg.method], root)
    result["references"] = reference_rows(cfg, root, [] if cfg.reference == "none" else [cfg.reference])
    result["seconds"] = time.perf_counter() - started
    with atomic_path(root / "run.json") as tmp:
        write_json(tmp, result)
    return result
