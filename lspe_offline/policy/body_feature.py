"""The body-velocity feature: what the policy sees of its own motion, the same in training and on the robot.

The policy's observation is [u ; goal ; body], where body is
``state_weight · state + command_weight · command`` of the *last* control step:
``state`` the body velocity achieved over it (odometry), ``command`` the command
given for it (both zeros on a run's first step). The trainer builds it from the
recorded frames with :func:`previous_state` and the weights of
:data:`BODY_FEATURE_WEIGHTS`; the policy folder stores the weights
(:func:`body_weights`) and :class:`~lspe_offline.policy.inference.PolicyModule`
applies them to what the robot reports; replay feeds a policy each row's
:func:`previous_state` of the recording.

Why never the frame's own velocity. A recorded frame's odometry twist is the
velocity the robot is executing *at* that frame, i.e. the very command a_t the
policy is asked to choose (correlation 0.998 on simulated bags). Fed as is, IQL
learns to copy it, and in closed loop the copying policy stands still. The
previous frame's velocity (what the robot knows when it decides; ``previous``)
still predicts a_t with correlation 0.91, and a policy given it ignores the
goal: on a 24-run easy dataset, moving the goal from the robot's left to its
right changed the mean yaw command by 0.08 rad/s with it, and by 0.78 rad/s
without it (behaviour cloning on hindsight goals). What the velocity does carry
that the image does not is whether the robot is blocked, so the default feature
is the *slip* of the last step: its command minus the velocity achieved
(``slip``; zero while driving freely, the missing speed against a wall).
Against ``none`` ([u ; goal] only) it kept held-out success equal (17 of 108
easy episodes each) and cut collisions from 57% to 23% of steps.
"""

from __future__ import annotations

import numpy as np
import torch

from lspe_offline.data.features import state_matches_action

BODY_FEATURE_WEIGHTS = {"slip": (-1.0, 1.0), "previous": (1.0, 0.0), "none": (0.0, 0.0)}
"""(state, command) weights of the body-velocity feature: slip = command − achieved velocity."""


def body_feature_for(requested: str, state_width: int, action_width: int) -> str:
    """The body feature a dataset supports: the slip needs a state the size of the action (a velocity
    to compare the command with); without one, the previous frame's state."""
    if requested == "slip" and not state_matches_action(state_width, action_width):
        return "previous"
    return requested


def body_weights(feature: str, state_dim: int, action_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(state_weight [state_dim], command_weight [action_dim]) of ``feature``, as a policy folder holds them."""
    state_w, command_w = BODY_FEATURE_WEIGHTS[feature]
    return torch.full((state_dim,), state_w), torch.full((action_dim,), command_w)


def previous_state(state: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray) -> np.ndarray:
    """Each row's predecessor's state in its episode (zeros on first frames): what was known at t."""
    from lspe_offline.data.episodes import successor_rows  # the bag reader: not for a deployed policy

    successor = successor_rows(episode_index, frame_index)
    out = np.zeros_like(state)
    rows = np.flatnonzero(successor >= 0)
    out[successor[rows]] = state[rows]
    return out


def recorded_body_feature(feature: str, state: np.ndarray, action: np.ndarray, episode_index: np.ndarray,
                          frame_index: np.ndarray) -> np.ndarray:
    """The body feature [N, S] of every recorded frame, as the deployed policy makes it at that frame:
    the velocity achieved over the last step and that step's command (both zeros on a first frame),
    weighted by :data:`BODY_FEATURE_WEIGHTS` (the slip: command − velocity)."""
    state_w, command_w = BODY_FEATURE_WEIGHTS[feature]
    if not command_w:
        return state_w * previous_state(state, episode_index, frame_index)
    # One pass over the episodes for both, of the previous frame.
    before = previous_state(np.concatenate([state, action], axis=1), episode_index, frame_index)
    width = state.shape[1]
    return state_w * before[:, :width] + command_w * before[:, width:]
