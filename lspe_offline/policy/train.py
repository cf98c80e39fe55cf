"""``train-policy``: IQL on frozen LSPE features and (relabelled) rewards, then a deployable policy.

Pipeline: open the dataset → load the LSPE checkpoint → u for every frame
(cached, :mod:`lspe_offline.policy.features`) → features [u ; goal ; slip],
normalised by their dataset mean/std → transitions → IQL updates on batches
whose goals are mostly hindsight goals (:mod:`lspe_offline.policy.hindsight`)
→ folders:

``<out>/checkpoint``  the IQL state (config.json + model.safetensors, atomic) and
                      ``training_state.pt`` for ``--resume``;
``<out>/policy``      the deployable policy (see :mod:`lspe_offline.policy.inference`);
``<out>/tb``          TensorBoard scalars (losses, V of the start states);
``<out>/metrics.json`` the start-state value over training and the final losses;
``<out>/config.yaml`` the resolved config.

Transitions. Row t pairs with the next frame of its episode. An episode's last
frame has no successor: it is a terminal transition (done = 1, no bootstrap)
when its task reward is positive (the goal was reached, which ends an
episode), and is left out of training otherwise (a time-out: its next state
is unknown, and treating it as terminal would teach V that time-outs are
worth nothing).

Start-state value: the mean of V over the first frame of every episode.

Learners (``learner``). ``iql``: one flat goal-conditioned IQL whose goals
reach to the episode's end. ``gcbc``: the same actor loss with every advantage
weight 1 (behaviour cloning on hindsight goals). ``graph``: the same IQL, its
hindsight goals at most :data:`GRAPH_HORIZON` frames ahead, under a waypoint
planner built here from the recording (:func:`build_planner`,
:mod:`lspe_offline.policy.planner`); the deployed policy feeds the actor the
planner's waypoint in the goal slot. Measured on the target-domain benchmark
(README, "Results"). ``features: pose`` swaps u for the true pose: the
privileged diagnostic.

What the value is about: :func:`return_decomposition` splits the Monte Carlo
return of the learner's own hindsight goals into the discounted goal reward
and the discounted bonus on the way (``return_decomposition`` in
metrics.json), so that a bonus that outweighs the goal is seen, not guessed.

The body-velocity feature (``state_feature``, default the slip of the last
step) is the deployed policy's contract, defined in
:mod:`lspe_offline.policy.body_feature` with why never the frame's own velocity.
"""

from __future__ import annotations

import contextlib
import logging
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from lspe_offline import checkpoint as ckpt
from lspe_offline import distributed
from lspe_offline.config import RunConfig, apply_threads, resolve_device, save_config, shared_fields, to_dict
from lspe_offline.data.cache import CacheConfig, measured_pose
from lspe_offline.data.episodes import successor_rows
from lspe_offline.data.sources import open_dataset
from lspe_offline.errors import LspeError
from lspe_offline.model.lspe import FeatureConfig, load_lspe_model, resolve_checkpoint
from lspe_offline.policy.body_feature import body_feature_for, body_weights, recorded_body_feature
from lspe_offline.policy.features import cached_latents, compute_place_descriptors
from lspe_offline.policy.hindsight import HindsightGoals
from lspe_offline.policy.inference import ENCODER_DIR, POLICY_TYPE, pose_features, to_unit_actions
from lspe_offline.policy.iql import IQL, IQL_PRESETS, IQLConfig, IQLKnobs
from lspe_offline.policy.place_map import MapSourceConfig, describe, place_map, unit_descriptors, write_map
from lspe_offline.policy.planner import HEAD_DESCRIPTORS, TRACKER_FIELDS, build_place_graph
from lspe_offline.progress import ProgressBar
from lspe_offline.rewards.relabel import load_rewards

log = logging.getLogger(__name__)

IQL_TYPE = "lspe-iql"

GRAPH_HORIZON = 30
"""Frames (3 s at 10 Hz) within which the graph learner's actor is trained to reach its hindsight goals."""
MAX_PLACES = 20_000
"""Recorded frames kept in the graph learner's place bank (evenly subsampled beyond that)."""
SPACING_DEGREES = 10.0
"""A turn this large (degrees) keeps a frame in the place bank however little the robot moved
(``place_spacing``)."""


def bump_rows(state: np.ndarray, action: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
              before: int) -> np.ndarray:
    """[N] bool: the rows of a bump (a forward command above :data:`~lspe_offline.policy.planner.BUMP_SPEED`
    whose step achieved, by the next frame's velocity, less than half of it), the ``before`` rows of the
    same run that led to it, and the rows after it while the robot is still blocked or backs off (a
    reverse command), two rows at least (the stop)."""
    from lspe_offline.policy.planner import BUMP_SPEED

    successor = successor_rows(episode_index, frame_index)
    has_next = successor >= 0
    forward = action[:, 0]
    achieved = np.where(has_next, state[np.maximum(successor, 0), 0], np.inf)
    bumped = (forward > BUMP_SPEED) & (achieved < 0.5 * forward)
    order = np.lexsort((frame_index, episode_index))
    run = episode_index[order]
    hit, fwd = bumped[order], forward[order]
    skip = np.zeros(len(order), bool)
    for i in np.flatnonzero(hit):
        j = i
        while j > 0 and i - j < before and run[j - 1] == run[i]:
            j -= 1
        skip[j:i + 1] = True
        k = i + 1
        while k < len(order) and run[k] == run[i] and (hit[k] or fwd[k] < 0.0 or k - i <= 2):
            skip[k] = True
            k += 1
    out = np.zeros(len(order), bool)
    out[order] = skip
    return out


def spaced_rows(pose: np.ndarray, episode_index: np.ndarray, metres: float,
                degrees: float = SPACING_DEGREES) -> np.ndarray:
    """[N] bool over frames (rows of one run in order): a frame is kept when it lies ``metres`` or
    ``degrees`` from the last frame kept of its run, the run's first always (``place_spacing``)."""
    keep = np.zeros(len(pose), dtype=bool)
    turn = math.radians(degrees)
    last, run = None, None
    for i, (p, e) in enumerate(zip(pose, episode_index)):
        if e != run or math.hypot(p[0] - last[0], p[1] - last[1]) >= metres \
                or abs(math.remainder(p[2] - last[2], 2 * math.pi)) >= turn:
            keep[i], last, run = True, p, e
    return keep


@dataclass
class LearnerConfig(MapSourceConfig):
    """How the policy learns: the learner, the body-velocity feature it sees, the hindsight goals, and
    (graph) where its places are."""

    learner: Literal["iql", "gcbc", "graph"] = "iql"
    """iql: flat goal-conditioned IQL; gcbc: goal-conditioned behaviour cloning (the same actor loss with
    every advantage weight 1); graph: a waypoint planner over the recorded places (localisation by the
    latent, geodesic distances over the cells the runs drove through; :mod:`lspe_offline.policy.planner`)
    above an IQL actor that reaches waypoints a few seconds ahead."""
    place_descriptor: Literal["latent", "pixels", "learned", "cnn"] = "latent"
    """graph: what places are recognised by, in the bank, the map's loop closures and on the robot: latent
    (the trunk latent z), pixels (a 16x16 RGB thumbnail normalised per image and channel, the pixel
    baseline of the localisation comparison; :mod:`lspe_offline.policy.planner`) or learned (both, through
    a head trained on the map's own cross-run matches to tell places apart across days; the map is z's
    first, then built again from linear heads' descriptors: :func:`learned_places`,
    :mod:`lspe_offline.policy.place_head`) or cnn (a small convolutional network over the frame, trained
    on the learned descriptor's map with frames made to look like other days: :func:`train_place_cnn`)."""
    place_cnn_steps: int = 800
    """graph, place_descriptor cnn: training updates of the network (batches of 128 pairs; about 11 min
    on a 2-core CPU at 64x64)."""
    state_feature: Literal["previous", "slip", "none"] = "slip"
    """Body-velocity feature: slip (last command − velocity achieved), previous (the velocity achieved
    over the last step) or none. See :mod:`lspe_offline.policy.body_feature` for why never the frame's own."""
    hindsight: float = 1.0
    """Share of each batch whose goal is a position the episode reaches later (0 = recorded goals only;
    see :mod:`lspe_offline.policy.hindsight`)."""
    place_spacing: float = 0.0
    """graph: the place bank keeps a recorded frame when it lies at least this far (m), or
    :data:`SPACING_DEGREES` of heading, from the last frame it kept of the same run (map poses); 0: every
    frame. A robot that stands still or pushes a wall records one view many times over, and the copies
    crowd the tracker's candidates (its most similar places) around one place, right or wrong. Measured
    within the noise of one evaluation so far, so off by default: 0.1 m on the exploration benchmark's
    hard seed 0, short + erf-tour, 56 → 70 % with the explorer's odometry restarting per run and 82 → 74 %
    with it running on; the operator's 30 runs 96 → 92 % (seed 0), 80 → 82 % (seed 1); it kept 36–47 %
    of the frames (``bench/bank_thinning.py``; README, *Exploration*). The map and its cells still use
    every frame."""
    track_window: int = 0
    """graph, tracking: control steps of recent place matches the tracker remembers, each moved by dead
    reckoning as the robot moves; a lost estimate restarts onto the pose they agree on most, not onto
    the last frame's best match (:mod:`lspe_offline.policy.planner`, *Window*). 0: the last frame's."""
    track_votes: int = 8
    """graph, tracking with a window: best matches of each frame the window keeps (its memory is
    4 · track_window · track_votes numbers; the cost of a step grows with its square)."""
    track_switch: float = 0.0
    """graph, tracking with a window: the window's best-supported pose also replaces an estimate it
    supports this many times more than the estimate itself, without waiting for a restart (0: only
    at restarts; :mod:`lspe_offline.policy.planner`, *Window*)."""
    track_gain: float = 0.2
    """graph, tracking: the share of the way to an agreeing recorded place the estimate is pulled each step."""
    track_patience: int = 10
    """graph, tracking: steps without an agreeing recorded place before the estimate restarts."""
    track_goal_margin: float = 0.0
    """graph, tracking with a window: an estimate that puts the goal farther than this (m) from every
    cell of the map is wrong, and the window's votes that put it on the map come first (0: no such
    check; :mod:`lspe_offline.policy.planner`, *Goal margin*)."""
    operator_weight: float = 1.0
    """How many times more often a batch draws a transition of a run an operator drove than one of a run
    the robot drove itself (``explore``'s runs, whose episode markers name their driver; read from the
    conversion's report, :func:`episode_drivers`); 1: every transition alike. The map and its places
    use every frame either way. Measured no better: on the exploration benchmark's hard seeds 0–4,
    short + ``erf-doors``, the same datasets trained with 3 (the operator's runs then about half of
    each batch) reached 59.2 % against 63.6 (paired −4.4 ± 5.2; README, *Exploration, 2026-12-25*)."""
    skip_bumps: float = 0.0
    """Seconds of driving before each recorded bump (a step that achieved less than half its forward
    command) whose transitions the policy is not trained on, with the bump's own and the backing off
    that follows it (:func:`bump_rows`); 0: every transition. A robot that drove itself bumps far more
    than an operator (1.7 % of an explored recording's steps against 0.1 %), and its runs into walls
    and back out are no demonstration; the map and its places still use every frame, and the deployed
    policy's own recovery (``recover``) backs off after a bump. Off by default: measured no better. On
    the exploration benchmark's hard seeds 0 and 1, short + ``erf-doors``, the same datasets trained
    with 1.0 s reached 72 and 70 % against 70 and 84 (27–31 % of the transitions left out), and
    were in contact as often (19.6 and 19.3 steps per episode against 20.0 and 16.3; README,
    *Exploration, 2026-12-25*)."""


@dataclass
class PolicyTrainConfig(RunConfig, CacheConfig, FeatureConfig, IQLKnobs, LearnerConfig):
    """Offline policy training: IQL on frozen LSPE features."""

    data: Path = Path("datasets/sim")
    """Training data: an MCAP bag, a bag directory or a LeRobot dataset root."""
    checkpoint: Path | None = None
    """LSPE checkpoint folder (``<pretrain out>`` or its ``checkpoint`` subfolder)."""
    rewards: Path | None = None
    """A relabel output folder; without it the dataset's task reward is used."""
    out: Path = Path("runs/policy")
    """Output folder (checkpoint/, policy/, tb/, metrics.json, config.yaml)."""
    seed: int = 0
    """Seed of the network initialisation and the batch sampling."""
    steps: int = 20000
    """IQL updates."""
    batch_size: int = 256
    """Transitions per update, global: under torchrun each of N processes takes batch_size / N (a multiple
    of N is required)."""
    preset: Literal["dense", "sparse"] = "sparse"
    """Hyper-parameter preset: dense (CORL locomotion, 0.7 / 3.0) or sparse goals (AntMaze, 0.9 / 10.0)."""
    expectile: float | None = None
    """τ of V's expectile regression (default: from the preset)."""
    temperature: float | None = None
    """β, inverse temperature of the advantage weights (default: from the preset)."""
    lr: float = 3e-4
    """Adam learning rate of Q, V and the actor."""
    feature_cache_dir: Path | None = None
    """Feature cache folder (default features/ under $LSPE_CACHE_DIR or ~/.cache/lspe_offline)."""
    log_every: int = 500
    """Updates between TensorBoard / start-value logs."""
    save_every: int = 5000
    """Updates between checkpoints (0: only at the end and on Ctrl-C, which always save)."""
    success_radius: float = 0.5
    """Metres within which a hindsight goal counts as reached (the converter's default)."""
    features: Literal["latent", "pose"] = "latent"
    """latent: the actor sees u (what a robot has); pose: the true odometry pose instead (x, y, cos yaw,
    sin yaw), and the graph learner plans from it: a privileged diagnostic of whether the representation
    or the learner is what fails. Such a policy needs the pose to act and cannot be exported."""
    hindsight_horizon: int = 0
    """Hindsight goals at most this many frames ahead; 0: to the episode's end for iql / gcbc, and
    :data:`GRAPH_HORIZON` for graph (its actor only ever reaches nearby waypoints)."""
    lookahead: float = 1.5
    """graph: how far (m, along the map's graph) the next waypoint may lie."""
    cell: float = 0.5
    """graph: side (m) of the map's cells."""
    places: int = 1
    """graph: recorded places that vote on where the robot is (1: the best match; see
    :mod:`lspe_offline.policy.planner` for what more votes measured)."""
    track: bool = True
    """graph: carry the pose estimate from step to step (dead reckoning on the body velocity, pulled
    toward agreeing recorded places); false: localise every frame on its own."""
    recover: int = 8
    """graph: steps the deployed policy backs off after a bump (a step that achieved less than half
    its forward command), turning toward the waypoint's side; 0: never."""
    threads: int = 1
    """CPU threads for torch (small MLPs run fastest on one); 0 keeps torch's default (one per core)."""
    resume: bool = False
    """Continue from <out>/checkpoint."""


@dataclass
class TransitionSet:
    """Normalised feature transitions, all on one device."""

    observations: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_observations: torch.Tensor
    dones: torch.Tensor
    start_observations: torch.Tensor
    hindsight: HindsightGoals | None = None
    rows: torch.Tensor | None = None
    """The transitions a batch is drawn from (None: all of them)."""
    weights: torch.Tensor | None = None
    """Each transition's weight in a batch's draw (None: :attr:`rows`, evenly)."""

    def __len__(self) -> int:
        return len(self.observations)

    def packed(self) -> tuple[torch.Tensor, list[tuple[str, int, int]]]:
        """[s ; a ; r ; s' ; done] as one contiguous [N, 2·obs + act + 2] table (made once), and
        its column spans, so that a batch is a single gather."""
        if getattr(self, "_packed", None) is None:
            names = ["observations", "actions", "rewards", "next_observations", "dones"]
            cols = [getattr(self, k).reshape(len(self), -1) for k in names]
            spans, at = [], 0
            for name, col in zip(names, cols):
                spans.append((name, at, col.shape[1]))
                at += col.shape[1]
            self._packed = (torch.cat(cols, dim=1).contiguous(), spans)
        return self._packed

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        table, spans = self.packed()
        if self.weights is not None:
            idx = torch.multinomial(self.weights, batch_size, replacement=True, generator=generator)
            idx = idx.to(table.device)
        elif self.rows is None:
            idx = torch.randint(len(self), (batch_size,), generator=generator).to(table.device)
        else:
            pick = torch.randint(len(self.rows), (batch_size,), generator=generator)
            idx = self.rows[pick.to(self.rows.device)]
        rows = table.index_select(0, idx)
        batch = {name: rows[:, at:at + width] for name, at, width in spans}
        batch["rewards"], batch["dones"] = batch["rewards"][:, 0], batch["dones"][:, 0]
        if self.hindsight is not None and self.hindsight.share > 0:
            batch = self.hindsight.relabel(batch, idx, generator)
        return batch


# --- helpers -----------------------------------------------------------------------------


def iql_config(cfg: PolicyTrainConfig, obs_dim: int) -> IQLConfig:
    preset = IQL_PRESETS[cfg.preset]
    temperature = cfg.temperature if cfg.temperature is not None else preset["temperature"]
    return IQLConfig(
        **shared_fields(cfg, IQLKnobs), obs_dim=obs_dim, action_dim=2,
        expectile=cfg.expectile if cfg.expectile is not None else preset["expectile"],
        # GCBC is AWR with β = 0: every recorded action weighs the same.
        temperature=0.0 if cfg.learner == "gcbc" else temperature,
        q_lr=cfg.lr, v_lr=cfg.lr, actor_lr=cfg.lr,
    )


def policy_rewards(dataset, rewards_dir: Path | None,
                   checkpoint_dir: Path | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """r' per dataset row: the relabel output joined on LeRobot's ``index``, or the task reward.

    Rewards of another dataset are refused (always wrong: the rows do not belong together); an ERF
    computed with another checkpoint than the policy's features (``checkpoint_dir``) is a one-line
    warning, since a cross-encoder ablation means it (README, "Bad inputs")."""
    task = np.asarray(dataset.reward, dtype=np.float32).reshape(-1)
    if rewards_dir is None:
        return task, {"bonus": "none", "source": "dataset task reward"}
    result = load_rewards(rewards_dir)
    fp = getattr(dataset, "fingerprint", None)
    if fp is not None and result.meta.get("dataset_fingerprint") not in (None, fp):
        raise LspeError(f"{rewards_dir}: relabelled a different dataset or image size (fingerprint "
                        f"{result.meta.get('dataset_fingerprint')}, this one is {fp})")
    erf_checkpoint = result.meta.get("checkpoint") if result.meta.get("bonus") == "lspe" else None
    if erf_checkpoint and checkpoint_dir is not None:
        recorded = result.meta.get("checkpoint_weights")
        if recorded is None:  # an older relabel.json has the path alone: its weights, where it still is
            with contextlib.suppress(LspeError):
                recorded = ckpt.weights_digest(resolve_checkpoint(erf_checkpoint))
        if recorded is not None and recorded != ckpt.weights_digest(checkpoint_dir):
            log.warning("%s: its ERF bonus was computed with checkpoint %s, and this policy's features come "
                        "from %s: the bonus scores novelty in another representation (meant only for a "
                        "cross-encoder ablation; else relabel with this --checkpoint)", rewards_dir,
                        erf_checkpoint, checkpoint_dir)
    index = getattr(dataset, "index", None)
    index = np.arange(len(task)) if not isinstance(index, np.ndarray) else index.astype(np.int64)
    lookup = dict(zip(result.columns["index"].tolist(), range(len(result.columns["index"]))))
    try:
        rows = np.array([lookup[int(i)] for i in index])
    except KeyError as exc:
        raise LspeError(f"{rewards_dir}: has no reward for dataset index {exc.args[0]}") from None
    return result.columns["reward"][rows].astype(np.float32), {**result.meta, "source": str(rewards_dir)}


def build_transitions(obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                      task_reward: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
                      device: str) -> tuple[TransitionSet, dict[str, int], tuple[np.ndarray, np.ndarray]]:
    """Pair each frame with its successor (see the module docstring for episode ends); also returns
    the rows of each transition's s_t and s_{t+1}."""
    successor = successor_rows(episode_index, frame_index)
    has_next = successor >= 0
    terminal = ~has_next & (task_reward > 0)
    keep = np.flatnonzero(has_next | terminal)
    next_rows = np.where(has_next[keep], successor[keep], keep)
    order = np.lexsort((frame_index, episode_index))
    first = order[np.r_[True, episode_index[order][1:] != episode_index[order][:-1]]]
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device)
    data = TransitionSet(
        observations=t(obs[keep]),
        actions=to_unit_actions(t(actions[keep])),
        rewards=t(rewards[keep]),
        next_observations=t(obs[next_rows]),
        dones=t(terminal[keep].astype(np.float32)),
        start_observations=t(obs[first]),
    )
    counts = {"transitions": len(keep), "terminal": int(terminal.sum()),
              "dropped_timeouts": int((~has_next & ~terminal).sum()), "episodes": len(first)}
    return data, counts, (keep, next_rows)


def save_policy(folder: Path, algo: IQL, obs_mean: np.ndarray, obs_std: np.ndarray,
                noise: torch.Tensor, checkpoint_dir: Path | None, model, cfg: PolicyTrainConfig,
                extra: dict[str, Any], planner_tensors: dict[str, torch.Tensor] | None = None) -> Path:
    """Write the self-contained policy folder (actor + normalisation + noise + encoder)."""
    config = {
        "policy_type": POLICY_TYPE,
        "obs_layout": [("x, y, cos_yaw, sin_yaw" if extra.get("features") == "pose" else "u"),
                       "goal_forward", "goal_left", "vx", "wz"],
        "obs_dim": algo.cfg.obs_dim, "action_dim": algo.cfg.action_dim,
        "hidden_dim": algo.cfg.hidden_dim, "num_layers": algo.cfg.num_layers,
        "num_samples": int(noise.shape[0]), "ddim_steps": cfg.ddim_steps,
        "feature_seed": cfg.feature_seed, "action_names": ["vx", "wz"],
        **extra,
    }
    tensors = {f"actor.{k}": v for k, v in algo.actor.state_dict().items()}
    state_weight, command_weight = body_weights(extra["state_feature"], int(extra["state_dim"]),
                                                algo.cfg.action_dim)
    tensors.update(obs_mean=torch.as_tensor(obs_mean), obs_std=torch.as_tensor(obs_std), noise=noise,
                   state_weight=state_weight, command_weight=command_weight)
    tensors.update({f"planner.{k}": v for k, v in (planner_tensors or {}).items()})
    with ckpt.atomic_path(folder) as tmp:
        tmp.mkdir(parents=True)
        ckpt.write_json(tmp / ckpt.CONFIG_JSON, config)
        from safetensors.torch import save_file

        save_file({k: v.detach().float().contiguous().cpu() for k, v in tensors.items()},
                  str(tmp / ckpt.WEIGHTS))
        if checkpoint_dir is not None and (Path(checkpoint_dir) / ckpt.WEIGHTS).is_file():
            # The encoder's weights and config travel; its optimiser state does not.
            shutil.copytree(checkpoint_dir, tmp / ENCODER_DIR,
                            ignore=shutil.ignore_patterns(ckpt.TRAINING_STATE))
        else:
            model.save(tmp / ENCODER_DIR)
    return folder


def save_training_checkpoint(folder: Path, algo: IQL, step: int, generator: torch.Generator,
                             history: list[dict[str, float]], cfg: PolicyTrainConfig) -> None:
    ckpt.save_pretrained(
        folder,
        {"model_type": IQL_TYPE, "iql": asdict(algo.cfg), "step": step, "train": to_dict(cfg),
         # The features it learns on: --resume refuses another checkpoint's (check_resume_features).
         "encoder_weights": (ckpt.weights_digest(resolve_checkpoint(cfg.checkpoint)) if cfg.checkpoint
                             else None)},
        {k: v for k, v in algo.state_dict().items()},
        training_state={"step": step, "optimizer": algo.optimizer.state_dict(),
                        "generator": generator.get_state(), "history": history,
                        "torch_rng": torch.get_rng_state()},
    )


def check_resume_features(ckpt_dir: Path, checkpoint_dir: Path | None) -> None:
    """Refuse to ``--resume`` an IQL state on the features of another encoder checkpoint than the one it
    was trained on: its Q, V and actor read u, and another representation's u means nothing to them."""
    config_file = ckpt_dir / ckpt.CONFIG_JSON
    if checkpoint_dir is None or not config_file.is_file():
        return
    saved = ckpt.read_json(config_file)
    trained_on = saved.get("encoder_weights")
    if trained_on and trained_on != ckpt.weights_digest(checkpoint_dir):
        raise LspeError(f"{ckpt_dir}: trained on the features of checkpoint "
                        f"{saved.get('train', {}).get('checkpoint')}, not {checkpoint_dir}'s; --resume with "
                        "it would continue on another representation: give that checkpoint, or --overwrite")


def return_decomposition(hindsight: HindsightGoals, discount: float, seed: int,
                         samples: int = 8192) -> dict[str, float]:
    """What the value regresses to, split: the discounted goal reward γ^(k−1) of reaching a hindsight
    goal k frames ahead, and the discounted bonus Σ_{i<k} γ^i·r'_bonus collected on the way (Monte
    Carlo over the learner's own goal distribution). ``goal_share`` = goal / (goal + |bonus|): near 1
    when reaching the goal is what the return is about; ``start_*`` from episodes' first frames."""
    g = torch.Generator().manual_seed(seed + 17)
    n = len(hindsight.position)
    idx = torch.randint(n, (samples,), generator=g)
    first = torch.nonzero(_first_frames(hindsight)).flatten()
    start_idx = first[torch.randint(len(first), (samples,), generator=g)] if len(first) else idx
    # Bonus per sorted row position (transitions cover every row but time-outs; those add 0).
    bonus = torch.zeros(len(hindsight.sorted_xy), dtype=torch.float64)
    bonus[hindsight.position.cpu()] = hindsight.bonus.double().cpu()

    def parts(rows: torch.Tensor) -> tuple[float, float]:
        now = hindsight.position[rows].cpu()
        future = hindsight.future_positions(rows, torch.rand(len(rows), generator=g).to(rows.device)).cpu()
        k = (future - now).clamp_min(1)
        offsets = torch.arange(int(k.max()))
        at = (now[:, None] + offsets).clamp_max(len(bonus) - 1)
        weights = (discount ** offsets.double()) * (offsets[None, :] < k[:, None])
        on_way = (bonus[at] * weights).sum(1)
        return float((discount ** (k - 1).double()).mean()), float(on_way.mean())

    goal, bonus_part = parts(idx)
    start_goal, start_bonus = parts(start_idx)
    return {"goal": goal, "bonus": bonus_part, "goal_share": goal / max(goal + abs(bonus_part), 1e-12),
            "start_goal": start_goal, "start_bonus": start_bonus,
            "start_goal_share": start_goal / max(start_goal + abs(start_bonus), 1e-12)}


def _first_frames(hindsight: HindsightGoals) -> torch.Tensor:
    """Mask of transitions that start an episode (their sorted position follows another episode's last)."""
    pos = hindsight.position
    return (pos == 0) | torch.isin(pos - 1, hindsight.last)


def conversion_report(dataset) -> dict[str, Any]:
    """``convert``'s report of the dataset (``meta/lspe_conversion.json``), or {} where it has none."""
    from lspe_offline.data.conversion_report import REPORT_FILE

    source = (getattr(dataset, "meta", None) or {}).get("source")
    report = Path(source) / REPORT_FILE if source else None
    return ckpt.read_json(report) if report is not None and report.is_file() else {}


def episode_drivers(dataset) -> dict[int, str | None]:
    """Each episode's driver as its recording's start marker names it (``explore``'s runs; None: an
    operator's run), from ``convert``'s report; empty when the dataset has no report."""
    return {int(e["episode_index"]): (e.get("marker") or {}).get("driver")
            for e in conversion_report(dataset).get("episode_summaries", [])}


def conversion_fit(dataset) -> str:
    """How ``convert`` made the dataset's camera frames square (its ``image_fit``), for the policy to do
    the same to a camera's frames (:mod:`lspe_offline.policy.camera`); ``crop`` when unrecorded."""
    return str(conversion_report(dataset).get("images", {}).get("fit", "crop"))


MAP_ROUNDS = 3
"""learned: rounds of (a linear head trained on the map's poses, the map again from its descriptors)."""


def learned_places(cfg: PolicyTrainConfig, model, images: np.ndarray, pose: np.ndarray,
                   episode_index: np.ndarray, frame_index: np.ndarray, truth: np.ndarray | None,
                   device: str) -> tuple[Any, np.ndarray, Any]:
    """(the place head, every frame's unit learned descriptor, the map) of the ``learned`` place
    descriptor (:mod:`lspe_offline.policy.place_head`). The first map is z's, as ``latent`` makes it;
    then :data:`MAP_ROUNDS` times a linear head is trained on the map's poses and the map is built again
    from its descriptors (a linear head cannot learn a misplaced run's frames by heart, so the places
    the other runs agree on pull it back: on one varied hard building ATE RMSE 4.35 → 0.90 m); the
    deployed head, an MLP, is trained on the last map (with ``place_descriptor: cnn``, the network over
    the frame of :func:`~lspe_offline.policy.place_head.train_place_cnn` instead)."""
    from lspe_offline.policy.place_head import LINEAR_STEPS, train_place_head

    z = compute_place_descriptors(model, images, "latent", device=device, progress=cfg.progress)
    thumbs = compute_place_descriptors(model, images, "pixels", device=device, progress=cfg.progress)
    places = place_map(unit_descriptors(z)[0], pose, episode_index, frame_index, truth, cfg,
                       progress=cfg.progress)
    # Places on the odometry as recorded (place_poses: odometry) do not move with the descriptor.
    for round_ in range(MAP_ROUNDS if cfg.place_poses == "map" else 0):
        log.info("graph learner, map round %d: %s", round_, describe(places.report))
        rows = np.flatnonzero(places.usable)
        linear = train_place_head(z[rows], thumbs[rows], places.pose[rows], episode_index[rows],
                                  frame_index[rows], seed=cfg.seed + round_, hidden=0, steps=LINEAR_STEPS,
                                  progress=cfg.progress)
        places = place_map(linear.embed(z, thumbs), pose, episode_index, frame_index, truth, cfg,
                           progress=cfg.progress)
    rows = np.flatnonzero(places.usable)
    if cfg.place_descriptor == "cnn":  # the deployed module is the network over the frame instead
        from lspe_offline.policy.place_head import train_place_cnn

        cnn = train_place_cnn(images[rows], places.pose[rows], episode_index[rows], frame_index[rows],
                              steps=cfg.place_cnn_steps, seed=cfg.seed, progress=cfg.progress)
        return cnn, cnn.embed(images), places
    head = train_place_head(z[rows], thumbs[rows], places.pose[rows], episode_index[rows], frame_index[rows],
                            seed=cfg.seed, progress=cfg.progress)
    return head, head.embed(z, thumbs), places


def build_planner(cfg: PolicyTrainConfig, model, images: np.ndarray, pose: np.ndarray,
                  episode_index: np.ndarray, frame_index: np.ndarray, device: str,
                  fps: float = 10.0, velocity_state: bool = True,
                  truth: np.ndarray | None = None) -> dict[str, Any]:
    """The graph learner's map: the place bank (unit-length place descriptors, ``place_descriptor``: trunk
    latents or pixel thumbnails, and their poses in the map, at most :data:`MAX_PLACES`) and the cell graph with its all-pairs distances
    (:mod:`lspe_offline.policy.planner`). The places' poses come from :func:`place_map` (a pose graph
    over the drifting odometry), or, privileged, from ``pose`` as given (the true pose)."""
    head = None
    if cfg.features == "pose":  # privileged: the planner is handed the true pose, no bank needed
        places = None
        usable = np.ones(len(pose), bool)
        place_pose = pose
        bank = np.zeros((1, 1), np.float32)
        mean, std = np.zeros(1, np.float32), np.ones(1, np.float32)
        keep = np.zeros(1, np.int64)
    else:
        if cfg.place_descriptor in HEAD_DESCRIPTORS:
            head, unit, places = learned_places(cfg, model, images, pose, episode_index, frame_index, truth,
                                                device)
            mean, std = np.zeros(unit.shape[1], np.float32), np.ones(unit.shape[1], np.float32)
        else:
            descriptors = compute_place_descriptors(model, images, cfg.place_descriptor, device=device,
                                                    progress=cfg.progress)
            unit, mean, std = unit_descriptors(descriptors)
            places = place_map(unit, pose, episode_index, frame_index, truth, cfg, progress=cfg.progress)
        usable, place_pose = places.usable, places.pose
        rows = np.flatnonzero(usable)
        if cfg.place_spacing > 0:
            rows = rows[spaced_rows(place_pose[rows], episode_index[rows], cfg.place_spacing)]
        keep = rows[np.linspace(0, len(rows) - 1, min(len(rows), MAX_PLACES)).round().astype(np.int64)]
        bank = unit[keep]
        log.info("graph learner: %s", describe(places.report))
    graph = build_place_graph(place_pose[usable], episode_index[usable], frame_index[usable], cell=cfg.cell)
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)
    tensors = {"bank": t(bank), "bank_pose": t(place_pose[keep, :3]), "feature_mean": t(mean),
               "feature_std": t(std), "cell_xy": t(graph.cell_xy), "dist": t(graph.dist)}
    if head is not None:
        tensors.update({f"head.{k}": v for k, v in head.tensors().items()})
    connected = float((graph.dist < 1e8).mean())
    log.info("graph learner: %d places, %d cells of %.2f m, %.0f%% of cell pairs connected",
             len(keep), graph.num_cells, cfg.cell, 100 * connected)
    track = bool(cfg.track and velocity_state and cfg.features != "pose")
    if cfg.track and not velocity_state:
        log.warning("%s: observation.state is not a (vx, wz) body velocity, so the graph learner "
                    "localises every frame on its own (no tracking)", cfg.data)
    return {"tensors": tensors,
            "config": {"k": cfg.places, "lookahead": cfg.lookahead, "track": track, "dt": 1.0 / fps,
                       "recover": cfg.recover if velocity_state else 0, "descriptor": cfg.place_descriptor,
                       **{setting: getattr(cfg, name) for name, setting in TRACKER_FIELDS.items()},
                       "window": cfg.track_window if track else 0},
            "map": {"places": len(keep), "cells": graph.num_cells, "cell": cfg.cell,
                    "link": graph.link, "connected_pairs": connected,
                    **({"recording": places.report} if places is not None else {})},
            "place_map": places}


# --- the loop ------------------------------------------------------------------------------


def train_policy(cfg: PolicyTrainConfig, dataset=None, model=None) -> dict[str, Any]:
    """Train IQL per ``cfg`` and write ``cfg.out``; returns the metrics that went to metrics.json.

    Under torchrun (:mod:`lspe_offline.distributed`) every process builds the same transitions, draws the
    same global batch and updates on its shard of it; rank 0 writes the outputs."""
    if not 0.0 <= cfg.hindsight <= 1.0:
        raise LspeError(f"config field 'hindsight': a share in [0, 1], got {cfg.hindsight}")
    if cfg.skip_bumps < 0:
        raise LspeError(f"config field 'skip_bumps': seconds, at least 0, got {cfg.skip_bumps}")
    if not cfg.operator_weight > 0:
        raise LspeError(f"config field 'operator_weight': a positive weight, got {cfg.operator_weight}")
    device = distributed.setup(resolve_device(cfg.device))
    distributed.per_process(cfg.batch_size)  # a global batch that does not split fails before any work
    apply_threads(cfg.threads)
    out = Path(cfg.out)
    checkpoint_dir = resolve_checkpoint(cfg.checkpoint) if model is None or cfg.checkpoint else None
    if cfg.resume:
        check_resume_features(out / "checkpoint", checkpoint_dir)
    if model is None:
        model = load_lspe_model(cfg.checkpoint, device)
    with distributed.main_first():  # rank 0 converts a bag and caches the features; the others read them
        if dataset is None:
            dataset = open_dataset(cfg.data, model.config.image_size, cfg.cache_dir)
        if distributed.is_main():
            save_config(cfg, out)  # once the inputs have loaded: a bad one leaves no output behind
        images = np.asarray(dataset.images)
        u, noise, cache = cached_latents(model, images, checkpoint_dir, getattr(dataset, "fingerprint", None),
                                         cfg.num_samples, cfg.ddim_steps, cfg.feature_seed,
                                         cfg.feature_cache_dir, device=device,
                                         progress=cfg.progress and distributed.is_main())
    episode_index, frame_index = np.asarray(dataset.episode_index), np.asarray(dataset.frame_index)
    recorded_state = np.asarray(dataset.state, np.float32).reshape(len(episode_index), -1)
    recorded_action = np.asarray(dataset.action, np.float32).reshape(len(episode_index), -1)
    state_feature = body_feature_for(cfg.state_feature, recorded_state.shape[1], recorded_action.shape[1])
    if state_feature != cfg.state_feature:
        log.warning("%s: observation.state has %d values and action %d: no slip between them; the "
                    "policy sees the previous frame's state instead", cfg.data, recorded_state.shape[1],
                    recorded_action.shape[1])
    body = recorded_body_feature(state_feature, recorded_state, recorded_action, episode_index, frame_index)
    pose = np.asarray(dataset.pose, np.float64)
    truth = np.asarray(getattr(dataset, "truth_pose", np.full_like(pose, np.nan)), np.float64)
    if cfg.features == "pose":  # the privileged diagnostics are about the truth, where there is one
        pose = np.asarray(measured_pose(dataset), np.float64)
    if (cfg.features == "pose" or cfg.learner == "graph") and not np.isfinite(pose[:, :3]).all():
        raise LspeError(f"{cfg.data}: the {cfg.learner} learner with {cfg.features} features needs "
                        "odometry poses (observation.pose), and this dataset has none")
    place = (pose_features(torch.as_tensor(pose, dtype=torch.float32)).numpy() if cfg.features == "pose"
             else u)
    raw_obs = np.concatenate([place, np.asarray(dataset.goal, np.float32), body], axis=1)
    obs_mean = raw_obs.mean(0).astype(np.float32)
    obs_std = (raw_obs.std(0) + 1e-3).astype(np.float32)
    obs = (raw_obs - obs_mean) / obs_std
    rewards, reward_meta = policy_rewards(dataset, cfg.rewards, checkpoint_dir)
    task_reward = np.asarray(dataset.reward, np.float32).reshape(-1)
    data, counts, (keep, next_rows) = build_transitions(
        obs, np.asarray(dataset.action, np.float32), rewards, task_reward, episode_index, frame_index,
        device)
    if len(data) == 0:
        raise LspeError(f"{cfg.data}: no usable transitions")
    if cfg.skip_bumps > 0:
        if recorded_state.shape[1] != 2 or recorded_action.shape[1] != 2:
            raise LspeError(f"{cfg.data}: skip_bumps needs observation.state and action to be body "
                            f"velocities (vx, wz); they have {recorded_state.shape[1]} and "
                            f"{recorded_action.shape[1]} values")
        fps = float(getattr(dataset, "fps", 10) or 10)
        skipped = bump_rows(recorded_state, recorded_action, episode_index, frame_index,
                            round(cfg.skip_bumps * fps))[keep]
        if skipped.all():
            raise LspeError(f"{cfg.data}: every transition is at a bump (skip_bumps {cfg.skip_bumps} s)")
        data.rows = torch.as_tensor(np.flatnonzero(~skipped), device=device)
        counts["skipped_bumps"] = int(skipped.sum())
        log.info("%s: %d of %d transitions at bumps left out of training (skip_bumps %.1f s)", cfg.data,
                 counts["skipped_bumps"], len(data), cfg.skip_bumps)
    if cfg.operator_weight != 1.0:
        drivers = episode_drivers(dataset)
        if not drivers:
            raise LspeError(f"{cfg.data}: operator_weight needs convert's report "
                            "(meta/lspe_conversion.json), which names each episode's driver")
        operator = np.array([drivers.get(int(e)) is None for e in episode_index[keep]])
        if operator.all() or not operator.any():
            log.info("%s: every episode is %s: operator_weight changes nothing", cfg.data,
                     "an operator's" if operator.all() else "the robot's own")
        else:
            weights = np.where(operator, cfg.operator_weight, 1.0)
            if data.rows is not None:
                skipped = np.ones(len(weights), bool)
                skipped[data.rows.cpu().numpy()] = False
                weights[skipped] = 0.0
            data.weights = torch.as_tensor(weights, dtype=torch.float64)
            counts["operator_transitions"] = int(operator.sum())
    hindsight = cfg.hindsight
    horizon = cfg.hindsight_horizon or (GRAPH_HORIZON if cfg.learner == "graph" else 0)
    if hindsight > 0 and not np.isfinite(pose[:, :3]).all():
        log.warning("%s: no odometry poses (observation.pose), so no hindsight goals: the policy "
                    "learns from the recorded goals alone", cfg.data)
        hindsight = 0.0
    if hindsight > 0:
        data.hindsight = HindsightGoals.build(
            pose, episode_index, frame_index, keep, next_rows, (rewards - task_reward)[keep],
            place.shape[1], obs_mean, obs_std, hindsight, cfg.success_radius,
            device, horizon=horizon)
    decomposition = None
    if data.hindsight is not None:
        decomposition = return_decomposition(data.hindsight, cfg.discount, cfg.seed)
        log.info("return of the hindsight goals, mean over transitions: goal %.3f, bonus %+.3f (goal share "
                 "%.2f); from episode starts: goal %.3f, bonus %+.3f", decomposition["goal"],
                 decomposition["bonus"], decomposition["goal_share"], decomposition["start_goal"],
                 decomposition["start_bonus"])
    planner = None
    if cfg.learner == "graph":
        planner = build_planner(cfg, model, images, pose, episode_index, frame_index, device,
                                fps=float(getattr(dataset, "fps", 10) or 10),
                                velocity_state=recorded_state.shape[1] == 2, truth=truth)

    algo, generator, step, history = _start(cfg, obs.shape[1], device, out / "checkpoint")
    step, seconds, first_step = _run_updates(cfg, algo, data, generator, step, history, out, device)
    result = {
        "start_value_first": history[0]["start_value"],
        "start_value_last": history[-1]["start_value"],
        "history": history,
        "updates_per_second": (step - first_step) / seconds if seconds > 0 and step > first_step else None,
        "feature_cache": str(cache),
        "rewards": {k: v for k, v in reward_meta.items() if k != "config"},
        "return_decomposition": decomposition,
        **({"map": planner["map"].get("recording")} if planner and planner["place_map"] else {}),
        **counts,
    }
    if distributed.is_main():  # the other processes hold the same weights
        save_policy(out / "policy", algo, obs_mean, obs_std, noise, checkpoint_dir, model, cfg,
                    {"state_feature": state_feature, "state_dim": int(body.shape[1]),
                     "learner": cfg.learner, "features": cfg.features, "hindsight_horizon": horizon,
                     "image_fit": conversion_fit(dataset),
                     **({"planner": planner["config"], "map": planner["map"]} if planner else {}),
                     "train": {"data": str(cfg.data), "rewards": reward_meta, "hindsight": hindsight,
                               "dataset_fingerprint": getattr(dataset, "fingerprint", None),
                               "checkpoint": str(checkpoint_dir) if checkpoint_dir else None,
                               "iql": asdict(algo.cfg), "steps": step}},
                    planner["tensors"] if planner else None)
        if planner and planner["place_map"] is not None:
            write_map(out, planner["place_map"], pose, episode_index, truth,
                      title=f"map of {Path(cfg.data).name} ({planner['place_map'].report.get('place_poses')})")
        ckpt.write_json(out / "metrics.json", result)
    return result


def _start(cfg: PolicyTrainConfig, obs_dim: int, device: str, ckpt_dir: Path,
           ) -> tuple[IQL, torch.Generator, int, list[dict[str, float]]]:
    """A fresh IQL and its batch generator at update 0, or with ``--resume`` those of the checkpoint."""
    torch.manual_seed(cfg.seed)
    algo = IQL(iql_config(cfg, obs_dim)).to(device)
    generator = torch.Generator().manual_seed(cfg.seed)
    step, history = 0, []
    if cfg.resume and distributed.is_main():
        ckpt.recover(ckpt_dir)  # what a kill -9 mid-save left beside the checkpoint
    distributed.barrier()  # the others read the checkpoint once rank 0 has put it back whole
    if cfg.resume and (ckpt_dir / ckpt.TRAINING_STATE).is_file():
        _, tensors = ckpt.load_pretrained(ckpt_dir)
        state = ckpt.load_training_state(ckpt_dir)
        algo.load_state_dict(tensors)
        algo.optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        step, history = state["step"], state["history"]
    elif cfg.resume:  # killed before its first checkpoint: nothing to continue, as pretrain says
        log.warning("--resume: no checkpoint in %s yet, starting from update 0", ckpt_dir)
    return algo, generator, step, history


def _run_updates(cfg: PolicyTrainConfig, algo: IQL, data: TransitionSet, generator: torch.Generator,
                 step: int, history: list[dict[str, float]], out: Path, device: str,
                 ) -> tuple[int, float, int]:
    """IQL updates from ``step`` to ``cfg.steps``, logging the start-state value into ``history`` and
    TensorBoard and saving checkpoints on the way (rank 0 does, under torchrun; every process draws
    the global batch and updates on its shard). Returns the last update, the seconds taken and the
    first update."""
    from torch.utils.tensorboard import SummaryWriter

    main, ckpt_dir = distributed.is_main(), out / "checkpoint"
    parallel = distributed.data_parallel(algo, device)

    def start_value() -> float:
        return float(algo.value(data.start_observations).mean())

    def save() -> None:
        if main:
            save_training_checkpoint(ckpt_dir, algo, step, generator, history, cfg)
        distributed.barrier()

    writer = SummaryWriter(str(out / "tb")) if main else None
    if not history:
        history.append({"step": 0, "start_value": start_value()})
        if writer is not None:
            writer.add_scalar("value/start_state", history[-1]["start_value"], 0)
    started, first_step = time.perf_counter(), step
    bar = ProgressBar(total=cfg.steps, initial=step, desc="iql", disable=not cfg.progress or not main)
    saved_at = None
    # Ctrl-C ends the update under way and saves it (the checkpoint's docstring), for --resume.
    with ckpt.deferred_interrupt() as interrupted:
        while step < cfg.steps and not distributed.any_process(interrupted()):
            scalars = algo.step(distributed.shard_batch(data.sample(cfg.batch_size, generator)), parallel)
            step += 1
            bar.update(1)
            if step % cfg.log_every == 0 or step == cfg.steps:
                metrics = distributed.mean_over_processes(scalars)  # host sync on logging steps only
                history.append({"step": step, "start_value": start_value(), **metrics})
                if writer is not None:
                    for k, v in metrics.items():
                        writer.add_scalar(f"iql/{k}", v, step)
                    writer.add_scalar("value/start_state", history[-1]["start_value"], step)
                bar.set_postfix(v_start=f"{history[-1]['start_value']:.3f}", q=f"{metrics['q_loss']:.3g}")
            if (cfg.save_every > 0 and step % cfg.save_every == 0) or step == cfg.steps:
                save()
                saved_at = step
        if distributed.any_process(interrupted()) and saved_at != step:
            save()
        stopped = distributed.any_process(interrupted())
    bar.close()
    if writer is not None:
        writer.close()
    if stopped:
        log.warning("interrupted at update %d of %d: checkpoint saved in %s (--resume continues from "
                    "it)", step, cfg.steps, ckpt_dir)
        raise KeyboardInterrupt
    return step, time.perf_counter() - started, first_step
