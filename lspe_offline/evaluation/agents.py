"""The agents a closed-loop rollout can drive: a trained policy (:class:`PolicyAgent`), or a scripted
reference (:mod:`lspe_offline.evaluation.scripted`).

Every agent answers one batched call per control step,
``act(slots, images, goals, states, infos) -> actions [B, 2]``, over the
environments (``slots``) whose episodes are still running, and is told when a
slot starts a new episode (``begin``). A trained policy only needs the images,
goals and states; scripted ones may look at ``info`` and the environment.
:func:`load_agent` makes either from the ``--policy`` argument.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np

from lspe_offline.errors import LspeError
from lspe_offline.evaluation.scripted import SCRIPTED, SCRIPTED_PREFIX


class Agent(Protocol):
    """What a rollout drives."""

    name: str

    def begin(self, slot: int, env: Any, info: dict[str, Any]) -> None:
        """Slot ``slot`` starts an episode in ``env`` (reset's ``info``)."""

    def act(self, slots: list[int], images: np.ndarray, goals: np.ndarray, states: np.ndarray,
            infos: list[dict[str, Any]]) -> np.ndarray:
        """Commands (vx, wz) [B, 2] for the running slots."""


class PolicyAgent:
    """A trained, deployable policy (``Policy.load(folder)``), acting on all running slots at once.

    Each slot's last command and the policy's memory (a tracking planner's pose
    estimate) are kept and handed back with the next step's state, as a robot
    would (see :class:`~lspe_offline.policy.inference.Policy`).
    """

    def __init__(self, policy: Any, name: str):
        from lspe_offline.policy.planner import MEMORY_DIM

        self.policy = policy
        self.name = name
        self.last: dict[int, np.ndarray] = {}
        self.memory: dict[int, np.ndarray] = {}
        self.memory_dim = int(getattr(policy, "memory_dim", MEMORY_DIM))

    def begin(self, slot: int, env: Any, info: dict[str, Any]) -> None:
        self.last[slot] = np.zeros(2, dtype=np.float32)
        self.memory[slot] = np.zeros(self.memory_dim, dtype=np.float32)

    def act(self, slots, images, goals, states, infos) -> np.ndarray:
        commands = np.stack([self.last.get(s, np.zeros(2, np.float32)) for s in slots])
        memory = np.stack([self.memory.get(s, np.zeros(self.memory_dim, np.float32)) for s in slots])
        # A privileged diagnostic policy is handed the true pose; a deployable one never sees it.
        poses = (np.stack([np.asarray(i["pose"], np.float32)[:3] for i in infos])
                 if getattr(self.policy, "privileged", False) else None)
        actions, memory = self.policy.step_batch(images, goals, states, commands, memory, poses)
        actions = np.asarray(actions, dtype=np.float32)
        for slot, action, mem in zip(slots, actions, memory):
            self.last[slot] = action
            self.memory[slot] = mem
        return actions


def load_agent(spec: str | Path, seed: int = 0, device: str = "cpu", tracker: dict | None = None) -> Agent:
    """``scripted:oracle|still|random|greedy``, or the folder of a trained policy (or the train-policy
    ``out``), its tracker settings replaced by ``tracker`` (:meth:`Policy.load`)."""
    text = str(spec)
    if text.startswith(SCRIPTED_PREFIX):
        kind = text[len(SCRIPTED_PREFIX):]
        if kind not in SCRIPTED:
            raise LspeError(f"policy: unknown scripted policy {kind!r}; one of "
                            f"{', '.join(SCRIPTED_PREFIX + k for k in SCRIPTED)}")
        if tracker:
            raise LspeError(f"tracker: settings of a trained graph policy's tracker; {text} has none")
        return SCRIPTED[kind](seed)
    from lspe_offline.policy.inference import Policy, policy_folder

    path = policy_folder(text)
    if not path.is_dir():
        raise LspeError(f"policy: {path} is neither a policy folder nor scripted:oracle|still|random|greedy")

    return PolicyAgent(Policy.load(path, device=device, threads=None, tracker=tracker), name=str(path))


def policy_image_size(agent: Agent) -> int | None:
    """The square image side a trained policy was trained on; None for scripted agents."""
    policy = getattr(agent, "policy", None)
    return int(policy.image_size) if policy is not None and hasattr(policy, "image_size") else None
