"""The deployable policy: ``Policy.load(folder).act(image, goal, state) -> (vx, wz)``.

A policy folder (written by ``train-policy`` to ``<out>/policy``) is
self-contained and needs no dataset or training code:

``config.json``
    ``policy_type``, the feature layout, action limits, M and DDIM steps, the
    actor's sizes and the training provenance.
``model.safetensors``
    ``actor.*`` (the IQL actor), ``obs_mean`` / ``obs_std`` (feature
    normalisation of [u ; goal ; state]), ``state_weight`` / ``command_weight``
    (how the body-velocity slot is made from the inputs, see below) and
    ``noise`` [M, dz] (the D-SPN
    starting noise, fixed so that actions are a deterministic function of the
    input — the same noise was used for the training features).
``encoder/``
    The LSPE checkpoint (encoder, D-SPN, fusion head g), loaded with
    :meth:`LSPEModel.load`.

The whole forward pass is one ``nn.Module``, :class:`PolicyModule`, taking
(image uint8 [B, H, W, 3], goal [B, 2], state [B, 2], command [B, 2], memory
[B, 7]) → (actions [B, 2], next memory [B, 7]); the exporter traces exactly
this module. ``memory`` is what the last step returned (zeros at the start of
a run): the ``graph`` learner's pose estimate and its backing-off after a bump,
carried from step to step (:mod:`lspe_offline.policy.planner`); other policies
pass it through. A tracker with a window remembers more (:attr:`Policy.memory_dim`).
:meth:`Policy.act` carries it itself (call :meth:`Policy.reset` when a new run
starts); :meth:`Policy.step_batch` takes and returns it for many robots.

``state`` is the body velocity (vx, wz) achieved over the last control step
(odometry), ``command`` the command the robot was given for that step (its
previous action; zeros at the start). The policy's body-velocity feature is
``command_weight · command + state_weight · state``: the slip ``command −
state`` (``state_feature: slip``, what a robot pushing against a wall feels),
the velocity itself (``previous``), or nothing (``none``); see
:mod:`lspe_offline.policy.body_feature` for why never the frame's own velocity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from lspe_offline.checkpoint import load_pretrained
from lspe_offline.errors import LspeError
from lspe_offline.model.lspe import LSPEModel
from lspe_offline.policy.body_feature import body_weights
from lspe_offline.policy.camera import CameraFit
from lspe_offline.policy.planner import MEMORY_DIM, TRACKER_FIELDS
from lspe_offline.robot import VX_LIMITS, WZ_LIMITS

POLICY_TYPE = "lspe-iql-policy"
TRACKER_SETTINGS = tuple(TRACKER_FIELDS.values())
"""A graph policy's tracker settings that :meth:`Policy.load` (``evaluate --tracker``) may replace:
``train-policy``'s ``--track-window``, ``--track-votes``, ``--track-switch``, ``--track-gain``,
``--track-patience`` and ``--track-goal-margin`` (:data:`~lspe_offline.policy.planner.TRACKER_FIELDS`)."""
ENCODER_DIR = "encoder"

#: The robot's command limits; the actor's [−1, 1] outputs are mapped onto them.
ACTION_LOW = torch.tensor([VX_LIMITS[0], WZ_LIMITS[0]], dtype=torch.float32)
ACTION_HIGH = torch.tensor([VX_LIMITS[1], WZ_LIMITS[1]], dtype=torch.float32)


def to_unit_actions(actions: torch.Tensor) -> torch.Tensor:
    """(vx, wz) in the robot's limits → [−1, 1]^2 (clipped)."""
    low, high = ACTION_LOW.to(actions), ACTION_HIGH.to(actions)
    return (2.0 * (actions - low) / (high - low) - 1.0).clamp(-1.0, 1.0)


def from_unit_actions(unit: torch.Tensor) -> torch.Tensor:
    """[−1, 1]^2 → (vx, wz) in the robot's limits."""
    low, high = ACTION_LOW.to(unit), ACTION_HIGH.to(unit)
    return low + (unit + 1.0) * 0.5 * (high - low)


def policy_folder(path: str | Path) -> Path:
    """The policy folder itself, also when the train-policy output folder above it is named."""
    path = Path(path)
    if not (path / "config.json").is_file() and (path / "policy" / "config.json").is_file():
        return path / "policy"
    return path


def mlp(inp: int, hidden: int, num_layers: int, out: int) -> nn.Sequential:
    """``num_layers`` ReLU layers of width ``hidden``, then a linear output (actor and V share it)."""
    layers: list[nn.Module] = []
    width = inp
    for _ in range(num_layers):
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    layers.append(nn.Linear(width, out))
    return nn.Sequential(*layers)


class GaussianActor(nn.Module):
    """π(a|s) = N(tanh(μ(s)), σ²) with a state-independent log σ (CORL's GaussianPolicy).

    Acting uses the mean tanh(μ(s)), so the deployed policy is deterministic;
    actions live in [−1, 1] and are scaled to the robot's limits outside.
    """

    log_std_min = -5.0
    log_std_max = 2.0

    def __init__(self, obs_dim: int, action_dim: int = 2, hidden_dim: int = 256, num_layers: int = 2):
        super().__init__()
        self.net = mlp(obs_dim, hidden_dim, num_layers, action_dim)
        self.log_std = nn.Parameter(torch.zeros(action_dim))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(μ(s)) in [−1, 1]."""
        return torch.tanh(self.net(obs))

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log π(a|s) summed over action dimensions, [B]."""
        std = self.log_std.clamp(self.log_std_min, self.log_std_max).exp()
        return torch.distributions.Normal(self.forward(obs), std).log_prob(actions).sum(-1)


def fixed_noise_latents(model: LSPEModel, obs: torch.Tensor, noise: torch.Tensor,
                        ddim_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(z [B, dz], u [B, d]): the trunk latent, and u = g([z ; mean of M D-SPN samples]) with the M
    starting noises fixed.

    The same computation as ``LSPEModel.future_aware(...)['u']``, but every
    frame starts its M DDIM chains from the same ``noise`` [M, dz] (common
    random numbers), so u is a deterministic function of the image.
    """
    z = model.encode(obs)
    samples = model.dspn.sample(z, noise.shape[0], ddim_steps, noise=noise)
    return z, model.fuse(z, samples.mean(dim=1))


def fixed_noise_latent(model: LSPEModel, obs: torch.Tensor, noise: torch.Tensor,
                       ddim_steps: int) -> torch.Tensor:
    """u of :func:`fixed_noise_latents` alone, [B, d]."""
    return fixed_noise_latents(model, obs, noise, ddim_steps)[1]


def pose_features(pose: torch.Tensor) -> torch.Tensor:
    """The privileged stand-in for u: (x, y, cos yaw, sin yaw) [B, 4] of the true pose (a diagnostic)."""
    return torch.stack([pose[:, 0], pose[:, 1], torch.cos(pose[:, 2]), torch.sin(pose[:, 2])], dim=1)


class PolicyModule(nn.Module):
    """image uint8 [B, H, W, 3], goal [B, 2], state [B, 2], command [B, 2] → (vx, wz) [B, 2].

    With a :class:`~lspe_offline.policy.planner.WaypointPlanner` (the ``graph``
    learner) the actor's goal slot holds the planner's waypoint instead of the
    goal itself. A ``privileged`` module (a diagnostic, never exported) sees the
    true pose instead of u, and its planner uses it instead of localising.
    """

    def __init__(self, model: LSPEModel, actor: GaussianActor, obs_mean: torch.Tensor,
                 obs_std: torch.Tensor, noise: torch.Tensor, ddim_steps: int,
                 state_weight: torch.Tensor | None = None, command_weight: torch.Tensor | None = None,
                 planner: nn.Module | None = None, privileged: bool = False):
        super().__init__()
        self.model = model
        self.ddim_steps = ddim_steps
        self.actor = actor
        self.planner = planner
        self.privileged = bool(privileged)
        self.register_buffer("obs_mean", obs_mean.float())
        self.register_buffer("obs_std", obs_std.float())
        self.register_buffer("noise", noise.float())
        # A folder without weights predates the slip: it was trained on the previous velocity.
        previous = body_weights("previous", 2, 2)
        self.register_buffer("state_weight", previous[0] if state_weight is None else state_weight.float())
        self.register_buffer("command_weight", previous[1] if command_weight is None else command_weight.float())
        # Only a slip feature reads the command (state and command then have the same size).
        self.uses_command = bool((self.command_weight != 0).any())
        self.register_buffer("action_low", ACTION_LOW.clone())
        self.register_buffer("action_high", ACTION_HIGH.clone())
        self.camera: CameraFit | None = None
        """Set for camera frames of another size than the encoder's: the square fit made inside."""

    def goal_slot(self, image: torch.Tensor, goal: torch.Tensor, state: torch.Tensor,
                  memory: torch.Tensor, pose: torch.Tensor | None = None,
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(the vector the actor gets in its goal slot [B, 2], the place feature u or the pose's, the
        next memory [B, MEMORY_DIM]: a tracking planner's, else ``memory`` unchanged)."""
        goal = goal.float()
        if self.privileged:
            if pose is None:
                raise LspeError("this policy was trained on privileged features (the true pose): "
                                "a diagnostic that needs pose=; it cannot drive a robot")
            place = pose_features(pose.float())
            if self.planner is not None:
                goal = self.planner.plan(pose.float(), goal)[0]
            return goal, place, memory
        obs = image.permute(0, 3, 1, 2)
        z, u = fixed_noise_latents(self.model, obs, self.noise, self.ddim_steps)
        if self.planner is not None:
            goal, tracked = self.planner(self.planner.place_descriptor(obs, z), goal, state[:, :2], memory)
            if tracked is not None:
                memory = tracked.to(memory.dtype)
        return goal, u, memory

    def features(self, image: torch.Tensor, goal: torch.Tensor, state: torch.Tensor,
                 command: torch.Tensor, memory: torch.Tensor,
                 pose: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """([u ; goal (or waypoint) ; body-velocity feature] normalised as in training, next memory,
        the goal slot itself)."""
        goal, place, memory = self.goal_slot(image, goal, state, memory, pose)
        body = self.state_weight * state.to(place.dtype)
        if self.uses_command:
            body = body + self.command_weight * command.to(place.dtype)
        obs = torch.cat([place, goal.to(place.dtype), body], dim=-1)
        return (obs - self.obs_mean) / self.obs_std, memory, goal

    def forward(self, image: torch.Tensor, goal: torch.Tensor, state: torch.Tensor,
                command: torch.Tensor, memory: torch.Tensor,
                pose: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(actions (vx, wz) [B, 2], the memory to pass in with the next step [B, MEMORY_DIM])."""
        if self.camera is not None:
            image = self.camera(image)
        obs, memory, slot = self.features(image, goal, state, command, memory, pose)
        unit = self.actor(obs)
        actions = self.action_low + (unit + 1.0) * 0.5 * (self.action_high - self.action_low)
        if self.planner is not None and self.planner.recover_steps > 0:
            actions, memory = self.planner.recover(actions, slot, state, command, memory)
        return actions, memory


class Policy:
    """A trained policy, ready to drive: no dataset, no training code.

    Each control step: ``cmd = policy.act(image, goal, state, command=last_cmd)``, then
    ``last_cmd = cmd`` (start from zeros).
    """

    def __init__(self, module: PolicyModule, config: dict, device: str = "cpu"):
        self.module = module.to(device).eval()
        self.config = config
        self.device = device
        self.memory: np.ndarray | None = None

    def reset(self, start_pose=None) -> None:
        """Start a new run: forget the pose estimate :meth:`act` carries from step to step, or start it
        at ``start_pose`` (x, y, yaw in the map's frame, where the robot is known to start: see
        :meth:`start_memory`)."""
        self.memory = None if start_pose is None else self.start_memory(np.asarray(start_pose)[None])

    def start_memory(self, poses: np.ndarray) -> np.ndarray:
        """The first memory [B, :attr:`memory_dim`] of robots that start at known ``poses`` [B, 3] (x, y,
        yaw in the map's frame, such as a dock's, read off a recorded run that left from it): the
        tracker starts from them instead of from the first frame's best match. Zeros elsewhere, as at
        any run's start. From a right start, dead reckoning alone kept the estimate within 1 m on
        99.9 % of steps (README, issue #22), so such a policy is best trained with a small
        ``--track-gain`` and a long ``--track-patience``."""
        if not self.tracks:
            raise LspeError("start_memory: this policy does not track its pose (a graph policy with "
                            "tracking does)")
        poses = np.asarray(poses, np.float32)
        if poses.ndim != 2 or poses.shape[1] != 3:
            raise LspeError(f"start_memory: poses must be [B, 3] (x, y, yaw), got {poses.shape}")
        memory = np.zeros((len(poses), self.memory_dim), np.float32)
        memory[:, :3] = poses
        memory[:, 3] = 1.0  # a valid estimate, no misses yet
        return memory

    @property
    def memory_dim(self) -> int:
        """Numbers of memory per robot :meth:`step_batch` takes and returns: :data:`MEMORY_DIM`, more for a
        tracking planner with a window (:func:`~lspe_offline.policy.planner.window_memory_dim`)."""
        planner = self.module.planner
        return MEMORY_DIM if planner is None else planner.memory_dim

    @property
    def tracks(self) -> bool:
        """True when the policy carries a pose estimate from step to step (the ``graph`` learner's)."""
        return self.module.planner is not None and self.module.planner.tracking and not self.privileged

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu", threads: int | None = 1,
             tracker: dict | None = None) -> Policy:
        """Read a policy folder (see the module docstring), or the train-policy output holding one.

        ``tracker``: settings of a graph policy's tracker (:data:`TRACKER_SETTINGS`) that replace the
        folder's for this load, such as ``{"window": 240, "votes": 2}``: how the robot localises
        itself is chosen at deployment, and trying another way needs no training again.

        ``threads``: torch's intra-op threads for this process (torch has one process-wide setting).
        One is the default: a batch-1 step is too small to split, and beside another busy process
        torch's default (one per core) made ``act`` 250 ms instead of 3–6 ms (``bench/latency.py``).
        None leaves torch's setting alone."""
        if threads is not None:
            if threads < 1:
                raise LspeError(f"threads: at least 1 (or None to leave torch's setting), got {threads}")
            torch.set_num_threads(int(threads))
        path = policy_folder(path)
        config, tensors = load_pretrained(path)
        if config.get("policy_type") != POLICY_TYPE:
            raise LspeError(f"{path}: not a policy folder (config.json policy_type is "
                            f"{config.get('policy_type')!r}, expected {POLICY_TYPE!r})")
        model = LSPEModel.load(path / ENCODER_DIR, "cpu")
        actor = GaussianActor(config["obs_dim"], config["action_dim"], config["hidden_dim"],
                              config["num_layers"])
        actor.load_state_dict({k[len("actor."):]: v for k, v in tensors.items() if k.startswith("actor.")})
        planner = None
        if config.get("learner") == "graph":
            from lspe_offline.policy.planner import HEAD_DESCRIPTORS, WaypointPlanner

            p = {k[len("planner."):]: v for k, v in tensors.items() if k.startswith("planner.")}
            head = None
            descriptor = config["planner"].get("descriptor")
            if descriptor in HEAD_DESCRIPTORS:
                from lspe_offline.policy.place_head import PlaceCNN, PlaceHead

                kind = PlaceCNN if descriptor == "cnn" else PlaceHead
                head = kind.from_tensors({k[len("head."):]: v for k, v in p.items() if k.startswith("head.")})
            config["planner"] = {**config["planner"], **tracker_settings(path, config, tracker)}
            planner = WaypointPlanner(p["bank"], p["bank_pose"], p["feature_mean"], p["feature_std"],
                                      p["cell_xy"], p["dist"], head=head, **config["planner"])
        elif tracker:
            raise LspeError(f"{path}: tracker settings are a graph policy's; this one is "
                            f"{config.get('learner', 'flat')!r}")
        module = PolicyModule(model, actor, tensors["obs_mean"], tensors["obs_std"], tensors["noise"],
                              config["ddim_steps"], tensors.get("state_weight"),
                              tensors.get("command_weight"), planner,
                              config.get("features", "latent") == "pose")
        return cls(module, config, device)

    @property
    def privileged(self) -> bool:
        """True for a diagnostic policy that sees the true pose (``act`` then needs ``pose=``)."""
        return self.module.privileged

    @property
    def image_size(self) -> int:
        return self.module.model.config.image_size

    @property
    def image_fit(self) -> str:
        """How a non-square camera frame is made square: the fit its training data was converted with."""
        return str(self.config.get("image_fit", "crop"))

    def use_camera(self, height: int, width: int) -> None:
        """Take ``height x width`` camera frames from now on (the encoder's own size: no fit)."""
        size = self.image_size
        cam = self.module.camera
        if (height, width) == (size, size):
            self.module.camera = None
        elif cam is None or (cam.height, cam.width) != (height, width):
            self.module.camera = CameraFit(height, width, size, self.image_fit).to(self.device)

    def _tensor(self, array, dtype: torch.dtype, batch: int | None = None) -> torch.Tensor:
        out = torch.tensor(np.asarray(array), dtype=dtype, device=self.device)
        return out if batch is None else out.reshape(batch, -1)

    @torch.inference_mode()
    def step_batch(self, images: np.ndarray, goals: np.ndarray, states: np.ndarray,
                   commands: np.ndarray | None = None, memory: np.ndarray | None = None,
                   poses: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One control step of B robots: uint8 [B, H, W, 3], goals [B, 2] (robot frame), states [B, S]
        (velocity achieved over the last step; S = 2 on a Go2), commands [B, 2] (the command of that
        step; zeros when None), memory [B, MEMORY_DIM] (what the last step returned; zeros, or None, at
        the start of a run) → (actions [B, 2], the memory for the next step)."""
        images = np.asarray(images)
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            raise LspeError(f"images must be uint8 RGB [B, H, W, 3], got {images.dtype} {images.shape}")
        self.use_camera(images.shape[1], images.shape[2])
        b = len(images)
        commands = np.zeros((b, 2), np.float32) if commands is None else commands
        memory = np.zeros((b, self.memory_dim), np.float32) if memory is None else memory
        if np.shape(memory) != (b, self.memory_dim):
            raise LspeError(f"memory must be float32 [B, {self.memory_dim}] for this policy (what its last "
                            f"step returned, zeros at a run's start), got {np.shape(memory)}")
        actions, memory = self.module(
            self._tensor(images, torch.uint8), self._tensor(goals, torch.float32, b),
            self._tensor(states, torch.float32, b), self._tensor(commands, torch.float32, b),
            self._tensor(memory, torch.float32, b), None if poses is None else self._tensor(poses, torch.float32, b))
        return actions.cpu().numpy(), memory.cpu().numpy()

    def act_batch(self, images: np.ndarray, goals: np.ndarray, states: np.ndarray,
                  commands: np.ndarray | None = None, poses: np.ndarray | None = None) -> np.ndarray:
        """:meth:`step_batch` of frames taken one by one (each the first of its run): actions [B, 2]."""
        return self.step_batch(images, goals, states, commands, None, poses)[0]

    @torch.inference_mode()
    def waypoints(self, images: np.ndarray, goals: np.ndarray,
                  poses: np.ndarray | None = None) -> dict[str, np.ndarray] | None:
        """What the ``graph`` learner's high level chose for each frame, taken on its own (a run's first
        step; :meth:`step_batch` carries a tracked estimate in its memory): the estimated pose [B, 3] and
        the waypoint in the robot frame [B, 2] (the goal itself once it is near); None for a flat policy."""
        planner = self.module.planner
        if planner is None:
            return None
        self.use_camera(np.shape(images)[1], np.shape(images)[2])
        images, goals = self._tensor(images, torch.uint8), self._tensor(goals, torch.float32, len(images))
        if self.module.camera is not None:
            images = self.module.camera(images)
        if poses is not None:
            pose = self._tensor(poses, torch.float32, len(goals))
        else:
            obs = images.permute(0, 3, 1, 2)
            z = None if planner.descriptor == "pixels" else self.module.model.encode(obs)
            pose = planner.localise(planner.place_descriptor(obs, z))
        waypoint, cell = planner.plan(pose, goals)
        return {"pose": pose.cpu().numpy(), "waypoint": waypoint.cpu().numpy(), "cell": cell.cpu().numpy()}

    def act(self, image: np.ndarray, goal, state, command=(0.0, 0.0), pose=None) -> tuple[float, float]:
        """One control step of one robot: uint8 [H, W, 3], goal (2,) in the robot frame, state (2,) the
        velocity achieved over the last step, command (2,) the previous (vx, wz) command → (vx, wz).
        The policy carries its pose estimate to the next call; :meth:`reset` at the start of each run.
        ``pose`` only for a :attr:`privileged` diagnostic policy."""
        actions, self.memory = self.step_batch(
            np.asarray(image)[None], np.asarray(goal, np.float32)[None], np.asarray(state, np.float32)[None],
            np.asarray(command, np.float32)[None], self.memory,
            None if pose is None else np.asarray(pose, np.float32)[None])
        vx, wz = actions[0]
        return float(vx), float(wz)


def tracker_settings(path: Path, config: dict, tracker: dict | None) -> dict:
    """``tracker`` checked against :data:`TRACKER_SETTINGS` and the policy ``config`` at ``path``."""
    tracker = dict(tracker or {})
    unknown = sorted(set(tracker) - set(TRACKER_SETTINGS))
    if unknown:
        raise LspeError(f"tracker: unknown setting {', '.join(map(repr, unknown))}; known: "
                        f"{', '.join(TRACKER_SETTINGS)}")
    if tracker and not config["planner"].get("track"):
        raise LspeError(f"{path}: this graph policy does not track its pose (no body velocity in its "
                        "data), so it has no tracker settings")
    for key, value in tracker.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or value < 0:
            raise LspeError(f"tracker: {key} must be a non-negative number, got {value!r}")
    return tracker
