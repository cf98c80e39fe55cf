"""The high level of the ``graph`` learner: where am I, where is the goal, which way to the next waypoint.

A flat goal-conditioned value function has to rank actions by their effect on
reaching a goal hundreds of steps away, and on a few dozen recorded runs those
differences drown in noise (OGBench: flat GCIQL / GCIVL 4–22 % on pixel
navigation, where planners over dataset states and hierarchical HIQL reach
53–94 %). This module takes the topological-navigation route of ViNT / ReViND
(Shah et al. 2023, 2022) and of SoRB (Eysenbach et al. 2019): the recorded runs
themselves are the map.

**The map** (built once, at ``train-policy`` time, from the recording):

- *Places.* Every recorded frame's trunk latent z (or its pixel thumbnail, see
  *Place descriptor* below; standardised, unit length) with the odometry pose it
  was recorded at: a bank the robot looks itself up in.
- *Cells.* The floor is cut into ``cell`` m squares; a cell the robot visited is
  a node, at the mean position of the frames recorded in it.
- *Edges.* Two cells are joined when the recording drove from one to the other
  (consecutive frames of a run), or when their mean positions are closer than
  ``link`` m. The second rule cannot join cells on opposite sides of a wall:
  recorded positions keep the robot's radius (0.3 m) from walls 0.2 m thick, so
  positions on opposite sides are at least 0.8 m apart, and so are the means of
  any two sets of them (each lies in its own half-plane). Edge length is the
  distance between cell means; :func:`all_pairs_shortest` gives the geodesic
  distance between every two cells (Floyd–Warshall, batched in torch).

**Acting** (every control step, :class:`WaypointPlanner`, a pure tensor
function, so it exports with the rest of the policy):

1. *Localise.* The ``k`` places whose latent is most similar (cosine) to the
   current frame vote: position = their median, heading = their circular mean.
   On a 40-run easy recording, held-out runs were localised to 0.14 m median
   (k = 5; the trunk latent z did better than u, 0.22 m, and as well as 16x16
   pixel thumbnails) and 1.9° of heading; 16 % of frames were off by more than
   1 m whatever the feature (a blank wall close up looks like another blank
   wall), which the per-step re-planning mostly rides out. The default is the
   best match alone (k = 1): closed-loop success 84 % against 78 % with k = 5
   and 80 % with k = 3, on 50 tuning pairs (another pair seed than the
   benchmark's) of one easy building, all with one policy trained there (while
   the fidelity fixes of relabel and pretraining were still landing); on that
   building's benchmark pairs: 92 % with k = 1, 82 % with k = 10, 78 % with
   k = 5. A look-around rule (turn in
   place while the k = 5 votes disagree by more than 1 m) cost more than it
   saved: 34 %; with a 2.5 m threshold 82 %.
2. *Goal.* The goal the robot is given in its own frame, put on the map through
   the estimated pose, snapped to the nearest cell.
3. *Waypoint.* Among the cells within ``lookahead`` m of the current cell along
   the graph, the one with the shortest graph distance to the goal's cell: the
   farthest point of the way that is still close by. Once the goal cell is within
   the lookahead along the graph, the waypoint is the goal itself, exactly as
   given (so the last metres do not depend on localisation); a goal merely near
   in a straight line may be behind a wall, and driving to it whenever it was
   nearer than the lookahead measured no better (84 % either way on the tuning
   pairs, k = 1).
   Lookahead 1.5 m: 1.0 m gave 80 % and 2.0 m 78 % on the tuning pairs (84 % at
   1.5 m).
4. The waypoint, in the robot's frame (through the estimated pose), is the goal
   of the low-level policy: a goal-conditioned IQL actor trained on hindsight
   goals at most a few seconds ahead, where value differences stand out.

**Tracking** (``track``, the default): a robot does not forget where it was one
control step ago. The planner keeps a memory per robot (:data:`MEMORY_DIM`
numbers: the last estimate, a valid flag and a miss count), passed in and out
of the deployed module like the last command. Each step the last estimate is
moved by the body velocity achieved over the step (dead reckoning over ``dt``,
the recording's control period); of the ``candidates`` most similar recorded
places, those within ``gate`` m and 45° of the prediction *agree*, and the most
similar of them pulls the estimate a ``gain`` share of the way toward itself.
A look-alike place across the building never agrees, so it cannot throw the
robot off; after ``patience`` steps without an agreeing place (a wrong start,
a robot carried elsewhere) the estimate restarts from the frame alone, as it
does on the first step (a memory of zeros). Dead reckoning drifts on a real
robot; the pull toward recorded places is what bounds that drift, and the
absolute odometry pose is never an input. How little it drifts here, and how
much the pulls cost: replayed from the true start pose on the 50 driven
changed-day episodes of issue #22's medium and hard seed-0 buildings
(``bench/localisation_replay.py replay --truth-start``), dead reckoning alone
(gain 0, no restarts) stayed within 1 m on 100 / 99.9 % of steps (median 0.08 /
0.14 m, the Go2 odometry model's 3 % scale error and 2°/min gyro bias); the
default pulls from the same start put 26.6 / 25.7 % of steps more than 1 m off
(median 0.55 / 0.54 m): a look-alike within the gate drags the estimate. So
``gain`` (``train-policy --track-gain``) and ``patience``
(``--track-patience``) are settings, and *Switch* below can take over the
restarts' job.

**Window** (``window`` steps: ``train-policy --track-window``, 0 by default; like every tracker
setting, ``evaluate --tracker`` and ``export --tracker`` choose it at deployment):
a restart from the last frame alone lands on that frame's best match, and on
the views a driving robot has (turning, backing off after a bump, close to a
wall) that match is often elsewhere: on issue #22's varied buildings (medium
and hard, seed 0, a changed day, 50 tuning pairs each), the true place (within
1 m and 45°) was the best match on 29–31 % of the driven steps and among the 64
best on only 50–52 % (and over seeds 0–2, 77–80 % of restarts landed more
than 1 m off: ``bench/oracle_localisation.py``). With a
window the memory also holds the ``votes`` best matches of each of the last
``window`` frames, each moved every step by the same dead reckoning as the
estimate (so all of them speak of where the robot is now) and weighted by
exp((similarity − the frame's best) / ``vote_temperature``). A restart lands
on the vote that the most weight agrees with (within :data:`SUPPORT_XY` m and
:data:`SUPPORT_YAW` rad): a place that a whole stretch of driving recognised,
not one frame's look-alike. Replayed on the same driven steps
(``bench/localisation_replay.py``), a window of 60 put 45.7 / 50.1 % of steps
more than 1 m off against 58.4 / 58.9 % (medium / hard); driving on 50 fresh
pairs of each of 10 buildings (medium and hard, seeds 0–4), it moved success
by +1.8 points on the changed day (standard error 1.4) and +5.0 (2.6) on the
same day; on the target-days benchmark's own pairs (medium and hard, seeds
0–2) +3.0 (2.2) over 12 building-days. Not the default (README, issue #22).
It costs 4 · ``window`` · ``votes`` numbers of memory (``votes``:
``train-policy --track-votes``), and a step's work grows with their square:
a window of 240 steps with 2 votes costs what 60 with 8 does, and replayed it
put 37.1 / 42.0 % of steps more than 1 m off (medium / hard).

**Switch** (``switch``: ``train-policy --track-switch``, 0 by default): with
a window, its best-supported pose also replaces the estimate whenever its
support is more than ``switch`` times the support (the same weighted count of
votes) the estimate itself has, without waiting for ``patience`` misses. With
it the tracker can trust its odometry: window 240, 2 votes, switch 2, gain 0.05
and no restarts (patience 100000) replayed to 34.6 / 38.6 % of steps more than
1 m off. See the README (issue #22) for what it does driving.

**Goal margin** (``goal_margin`` m: ``train-policy --track-goal-margin``, 0 by default, chosen at
deployment like every tracker setting): the goal a robot is sent to is somewhere it can drive, so on
its map. A pose that puts the goal (given in the robot's frame) more than ``goal_margin`` m from every
cell of the map is wrong. With a window, the votes that put the goal on the map come before every
vote that does not, and an estimate that puts it off the map restarts onto the window's best vote
that puts it on. Most of the target-days benchmark's failed hard episodes were a robot pushing a wall
because a wrong start or a look-alike had put its estimate elsewhere (``bench/stuck_failures.py``):
the goal seen from there often lies outside the building. Hard, changed day, 50 tuning pairs of each
of seeds 0–2 (pair seed 1000 + seed), window 240 with 2 votes: 72 / 52 / 60 % without the check, 78 /
66 / 70 % with a margin of 1 m. On the benchmark's own pairs of hard seed 0 the true goal lay within
0.28 m of a cell (median) and 1.01 m at most. Over the deployment-day benchmark's 30 building-days
(5 seeds of each level, both days) it added 4.8 points (standard error 0.9); README, issue #22.

**Recovery** (``recover`` steps: ``train-policy --recover``, 8 by default; 0
turns it off, and a policy folder written before it loads with 0): the recording's
operator backs off after a bump, for 5–12 steps at −0.3 m/s while turning, and
a memoryless actor cannot repeat a manoeuvre that long: it sees the slip of one
bump, backs off for a step, sees no slip any more and drives into the wall
again. On the target benchmark's hard buildings this was the largest failure:
runs that push a wall for hundreds of steps (47 % of all steps in collision).
So the deployed policy carries the manoeuvre itself, in two more numbers of
its memory: a step whose forward command was above :data:`BUMP_SPEED` and that
achieved less than half of it is a bump; the next ``recover`` commands are
:data:`BACKOFF_COMMAND`, turning toward the side the waypoint lies on; then
the actor drives again. It reads only the body velocity and the last command,
which the policy gets anyway. On 50 tuning pairs per building (pair seed
1000 + seed, not the benchmark's), hard, the seed-0 and seed-2 policies:
48 → 78 % and 56 → 80 % success, collision steps 47 → 3 % and 43 → 3 %.

**Place descriptor** (``train-policy --place-descriptor``): what a place is
recognised by, in the bank, in the map's loop closures and on the robot alike.
``latent`` (the default): the trunk latent z. ``pixels``: a 16x16 RGB thumbnail
of the frame, each channel less its mean over the thumbnail and over its std
(:func:`thumbnail_descriptor`, 768 numbers): the pixel baseline of the
localisation comparison of issue #22 (does localisation survive a changed
deployment day?). Normalised per image and per channel, it does not move when
the light of the whole frame changes by a gain (per channel). ``learned``: a head over both, trained on
the map's cross-run matches; ``cnn``: a small network over the frame itself, trained the same way on
frames made to look like other days (:mod:`lspe_offline.policy.place_head`). Both run inside the
deployed module (``head``) and export with it.

With ``privileged`` poses (a diagnostic only, never deployed) step 1 is
replaced by the true pose, which tells how much localisation costs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lspe_offline.errors import LspeError

INF = 1e9
"""Graph distance of unconnected cells."""

UNREACHED = 1e4
"""The cost floor of a waypoint from which the goal's cell cannot be reached (longer than any way)."""


@dataclass
class PlaceGraph:
    """The map of a recording: visited cells, their geodesic distances, and each frame's cell."""

    cell_xy: np.ndarray
    """[C, 2] mean recorded position of each visited cell (m)."""
    dist: np.ndarray
    """[C, C] graph distance between cells (m); :data:`INF` where unconnected."""
    frame_cell: np.ndarray
    """[N] cell of every frame."""
    cell: float
    link: float

    @property
    def num_cells(self) -> int:
        return len(self.cell_xy)


def all_pairs_shortest(weights: torch.Tensor) -> torch.Tensor:
    """Floyd–Warshall on a dense [C, C] weight matrix (INF = no edge), one vectorised pass per node."""
    d = weights.clone()
    for k in range(d.shape[0]):
        d = torch.minimum(d, d[:, k:k + 1] + d[k:k + 1, :])
    return d


def build_place_graph(pose: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
                      cell: float = 0.5, link: float = 0.75) -> PlaceGraph:
    """Cells, edges and all-pairs graph distances of the recorded positions (see the module docstring)."""
    xy = np.asarray(pose, dtype=np.float64)[:, :2]
    keys = np.floor(xy / cell).astype(np.int64)
    uniq, frame_cell = np.unique(keys, axis=0, return_inverse=True)
    frame_cell = frame_cell.reshape(-1)
    c = len(uniq)
    counts = np.bincount(frame_cell, minlength=c).astype(np.float64)
    cell_xy = np.stack([np.bincount(frame_cell, weights=xy[:, i], minlength=c) for i in range(2)], 1)
    cell_xy /= counts[:, None]
    w = np.full((c, c), INF)
    np.fill_diagonal(w, 0.0)
    gap = np.linalg.norm(cell_xy[:, None, :] - cell_xy[None, :, :], axis=-1)
    near = gap < link
    w[near] = gap[near]
    order = np.lexsort((frame_index, episode_index))
    a, b = frame_cell[order[:-1]], frame_cell[order[1:]]
    same_run = episode_index[order[:-1]] == episode_index[order[1:]]
    a, b = a[same_run], b[same_run]
    w[a, b] = np.minimum(w[a, b], gap[a, b])
    w[b, a] = np.minimum(w[b, a], gap[b, a])
    dist = all_pairs_shortest(torch.from_numpy(w).float()).numpy()
    dist[dist >= INF / 2] = INF
    return PlaceGraph(cell_xy.astype(np.float32), dist.astype(np.float32), frame_cell.astype(np.int64),
                      float(cell), float(link))


def unit_rows(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Standardise by (mean, std), then scale every row to unit length (cosine similarity by dot product)."""
    x = (x - mean) / std
    return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min(1e-6)


THUMBNAIL = 16
"""Side of the ``pixels`` place descriptor's thumbnail: 16x16 RGB, 768 numbers."""


def thumbnail_descriptor(obs: torch.Tensor, side: int = THUMBNAIL, eps: float = 1e-5) -> torch.Tensor:
    """The ``pixels`` place descriptor of frames ``obs`` (uint8 or float [B, 3, H, W]) → [B, 3·side²]:
    the side x side area average of each channel, less its mean over the thumbnail, over its std + eps
    (per image and channel, so a gain on a channel's light leaves it unchanged). The same function
    makes the bank at train time and runs inside the deployed module (pure torch: it exports)."""
    x = obs.float()
    height, width = int(x.shape[-2]), int(x.shape[-1])
    if height % side == 0 and width % side == 0:  # a plain average pool: every exporter has one
        x = F.avg_pool2d(x, (height // side, width // side))
    else:
        x = F.adaptive_avg_pool2d(x, side)
    x = x.flatten(2)  # [B, 3, side²]
    x = x - x.mean(dim=2, keepdim=True)
    std = x.square().mean(dim=2, keepdim=True).sqrt()
    return (x / (std + eps)).flatten(1)


PLACE_DESCRIPTORS = ("latent", "pixels", "learned", "cnn")
"""What the graph learner recognises places by: the trunk latent z, :func:`thumbnail_descriptor`,
both through a head trained on the recording's map, or the frame through a network trained on that
map (:mod:`lspe_offline.policy.place_head`)."""
HEAD_DESCRIPTORS = ("learned", "cnn")
"""The place descriptors computed by a trained module of the policy folder (``planner.head.``)."""


TRACK_DIM = 5
"""A tracking planner's memory per robot: the last pose estimate (x, y, yaw), 1 once it holds one,
and the steps since a recorded place last agreed with it. Zeros at the start of a run."""
RECOVERY_DIM = 2
"""The recovery's memory per robot: steps of backing off left, and the side it turns to (±1)."""
MEMORY_DIM = TRACK_DIM + RECOVERY_DIM
"""The deployed policy's memory per robot: the tracking's, then the recovery's."""

BUMP_SPEED = 0.15
"""A forward command (m/s) above which a step that achieved less than half of it counts as a bump."""
BACKOFF_COMMAND = (-0.3, 0.9)
"""(vx m/s, |wz| rad/s) of backing off: the recording operator's own backoff (−0.3 m/s, 0.6–1.2 rad/s)."""

YAW_GATE = math.pi / 4
"""A recorded place whose heading differs from the prediction by more than this never agrees."""

SUPPORT_XY = 0.5
"""(m) two pose hypotheses of the tracker's window this close (and within :data:`SUPPORT_YAW`) support
each other."""
SUPPORT_YAW = 0.5
"""(rad) ...and this close in heading."""


TRACKER_FIELDS = {"track_window": "window", "track_votes": "votes", "track_switch": "switch",
                  "track_gain": "gain", "track_patience": "patience", "track_goal_margin": "goal_margin"}
"""``train-policy``'s fields that set the tracker, and the :class:`WaypointPlanner` setting each one is.
These are the settings that ``Policy.load``'s ``tracker`` (``evaluate --tracker``) may replace."""


def window_memory_dim(window: int, votes: int) -> int:
    """Memory per robot of a planner with a ``window`` of ``votes`` hypotheses per step:
    :data:`MEMORY_DIM`, then each hypothesis's pose (x, y, yaw) and weight, oldest step first."""
    return MEMORY_DIM + 4 * int(window) * int(votes)


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to (−π, π], by atan2 (exports to ONNX, unlike ``torch.remainder`` on floats)."""
    return torch.atan2(torch.sin(a), torch.cos(a))


def to_robot_frame(xy: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """(forward, left) of the world points ``xy`` [B, 2] as seen from ``pose`` [B, 3]: the torch twin of
    :func:`lspe_offline.data.align.goal_in_robot_frame` (hindsight goals use it too)."""
    dx, dy = xy[:, 0] - pose[:, 0], xy[:, 1] - pose[:, 1]
    c, s = torch.cos(pose[:, 2]), torch.sin(pose[:, 2])
    return torch.stack([c * dx + s * dy, -s * dx + c * dy], dim=1)


def to_world(vec: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """World (x, y) of the robot-frame vectors ``vec`` [B, 2] seen from ``pose`` [B, 3]."""
    c, s = torch.cos(pose[:, 2]), torch.sin(pose[:, 2])
    return torch.stack([pose[:, 0] + c * vec[:, 0] - s * vec[:, 1],
                        pose[:, 1] + s * vec[:, 0] + c * vec[:, 1]], dim=1)


class WaypointPlanner(nn.Module):
    """(place descriptor [B, D], goal in the robot frame [B, 2]) → the waypoint in the robot frame [B, 2].

    The place descriptor is the frame's trunk latent z, or with ``descriptor="pixels"`` its
    :func:`thumbnail_descriptor` (:meth:`place_descriptor` picks it). Also keeps the estimated pose and
    the chosen cell of the last call (:attr:`last`), for replay. See the module docstring for the steps.
    """

    def __init__(self, bank: torch.Tensor, bank_pose: torch.Tensor, feature_mean: torch.Tensor,
                 feature_std: torch.Tensor, cell_xy: torch.Tensor, dist: torch.Tensor,
                 k: int = 1, lookahead: float = 1.5, track: bool = False, dt: float = 0.1,
                 gain: float = 0.2, gate: float = 1.0, candidates: int = 8, patience: int = 10,
                 recover: int = 0, descriptor: str = "latent", head: nn.Module | None = None,
                 window: int = 0, votes: int = 8, vote_temperature: float = 0.05, switch: float = 0.0,
                 goal_margin: float = 0.0):
        super().__init__()
        if descriptor not in PLACE_DESCRIPTORS:
            raise LspeError(f"planner descriptor: one of {PLACE_DESCRIPTORS}, got {descriptor!r}")
        if (descriptor in HEAD_DESCRIPTORS) != (head is not None):
            raise LspeError(f"planner descriptor: {' and '.join(HEAD_DESCRIPTORS)} need their trained module, "
                            "and only they have one")
        self.head = head
        self.descriptor = descriptor
        self.register_buffer("bank", bank.float())
        self.register_buffer("bank_pose", bank_pose.float())
        self.register_buffer("feature_mean", feature_mean.float())
        self.register_buffer("feature_std", feature_std.float())
        self.register_buffer("cell_xy", cell_xy.float())
        self.register_buffer("dist", dist.float())
        self.k = int(min(k, len(bank)))
        self.lookahead = float(lookahead)
        self.tracking = bool(track)
        self.dt = float(dt)
        self.gain = float(gain)
        self.gate = float(gate)
        self.candidates = int(min(candidates, len(bank)))
        self.patience = float(patience)
        self.recover_steps = int(recover)
        self.window = int(window)
        self.votes = int(min(votes, len(bank)))
        self.vote_temperature = float(vote_temperature)
        self.switch = float(switch)
        self.goal_margin = float(goal_margin)

    @property
    def memory_dim(self) -> int:
        """Numbers of memory per robot this planner reads and returns (:func:`window_memory_dim`)."""
        return window_memory_dim(self.window if self.tracking else 0, self.votes)

    def place_descriptor(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """What this planner's bank holds for frames ``obs`` [B, 3, H, W] of trunk latent ``z``."""
        if self.descriptor == "learned":
            return self.head(z, thumbnail_descriptor(obs))
        if self.descriptor == "cnn":
            return self.head(obs)
        return thumbnail_descriptor(obs) if self.descriptor == "pixels" else z

    def localise(self, z: torch.Tensor) -> torch.Tensor:
        """Estimated pose (x, y, yaw) [B, 3]: the median position and circular-mean heading of the k
        most similar recorded places (k = 1: the best match's own pose)."""
        return self.vote(self.similarity(z).topk(self.k, dim=1).indices)

    def similarity(self, z: torch.Tensor) -> torch.Tensor:
        """[B, N] cosine similarity of each frame's place descriptor (:meth:`place_descriptor`) to every
        recorded place."""
        return unit_rows(z.float(), self.feature_mean, self.feature_std) @ self.bank.T

    def vote(self, top: torch.Tensor) -> torch.Tensor:
        """The pose of :meth:`localise` from the indices of the k most similar places [B, ≥k], best first."""
        votes = self.bank_pose[top[:, :self.k]]  # [B, k, 3]
        # The (lower) median per axis, by sorting: ONNX has no median operator.
        xy = votes[..., :2].sort(dim=1).values[:, (self.k - 1) // 2]
        yaw = torch.atan2(torch.sin(votes[..., 2]).mean(1), torch.cos(votes[..., 2]).mean(1))
        return torch.cat([xy, yaw[:, None]], dim=1)

    def cell_distances(self, xy: torch.Tensor) -> torch.Tensor:
        """[B, C] straight-line distance from each point to each cell mean. Written out rather than
        ``torch.cdist``, whose algorithm switches at 25 rows and so pins torch.export's batch size."""
        return torch.linalg.vector_norm(xy[:, None, :] - self.cell_xy[None, :, :], dim=-1)

    def nearest_cell(self, xy: torch.Tensor) -> torch.Tensor:
        return self.cell_distances(xy).argmin(dim=1)

    def plan(self, pose: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(waypoint in the robot frame [B, 2], waypoint cell [B], −1 where it is the goal itself)."""
        pose, goal = pose.to(self.cell_xy.dtype), goal.to(self.cell_xy.dtype)
        here = self.nearest_cell(pose[:, :2])
        there = self.nearest_cell(to_world(goal, pose))
        from_here = self.dist[here]  # [B, C]
        to_goal = self.dist[:, there].T  # [B, C]
        # A goal cell the graph cannot reach from here (a map with a gap): head for the reachable
        # cell nearest it in a straight line instead of an arbitrary one.
        straight = self.cell_distances(to_world(goal, pose))  # [B, C]
        to_goal = torch.where(to_goal < INF / 2, to_goal, UNREACHED + straight)
        reachable = from_here <= self.lookahead
        cost = torch.where(reachable, to_goal, torch.full_like(to_goal, math.inf))
        best = cost.argmin(dim=1)
        waypoint = to_robot_frame(self.cell_xy[best], pose)
        close = from_here.gather(1, there[:, None])[:, 0] <= self.lookahead
        waypoint = torch.where(close[:, None], goal, waypoint)
        return waypoint, torch.where(close, torch.full_like(best, -1), best)

    def track(self, z: torch.Tensor, velocity: torch.Tensor, memory: torch.Tensor,
              goal: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(estimated pose [B, 3], the next step's memory [B, MEMORY_DIM]): the last estimate moved by
        the body velocity over one step, pulled toward the most similar recorded place that agrees
        with it; see *Tracking* in the module docstring. A memory of zeros (the start of a run) or
        ``patience`` steps without an agreeing place: the frame's own estimate (:meth:`localise`)."""
        memory = memory.to(self.bank_pose.dtype)
        velocity = velocity.to(memory.dtype)
        prev, valid, misses = memory[:, :3], memory[:, 3] > 0.5, memory[:, 4]
        # Predict: the unicycle step of the velocity achieved over the last control step.
        turn = velocity[:, 1] * self.dt
        mid = prev[:, 2] + 0.5 * turn
        step = velocity[:, 0] * self.dt
        pred = torch.stack([prev[:, 0] + step * torch.cos(mid), prev[:, 1] + step * torch.sin(mid),
                            wrap_angle(prev[:, 2] + turn)], dim=1)
        # Correct: the most similar of the closest recorded places that lie within the gate.
        # One similarity pass serves both the candidates and a restart's own estimate.
        count = max(self.candidates, self.k, self.votes if self.window else 1)
        ranked, top = self.similarity(z).topk(count, dim=1)
        sims, cand = ranked[:, :self.candidates], self.bank_pose[top[:, :self.candidates]]  # [B, K(, 3)]
        off = cand[..., :2] - pred[:, None, :2]
        turn_off = wrap_angle(cand[..., 2] - pred[:, None, 2])
        agree = (torch.linalg.vector_norm(off, dim=-1) < self.gate) & (turn_off.abs() < YAW_GATE)
        best = torch.where(agree, sims, torch.full_like(sims, -math.inf)).argmax(dim=1, keepdim=True)
        seen = agree.any(dim=1)
        pull_xy = off.gather(1, best[..., None].expand(-1, 1, 2))[:, 0]
        pull_yaw = turn_off.gather(1, best)[:, 0]
        corrected = torch.cat([pred[:, :2] + self.gain * pull_xy,
                               wrap_angle(pred[:, 2] + self.gain * pull_yaw)[:, None]], dim=1)
        pose = torch.where(seen[:, None], corrected, pred)
        misses = torch.where(seen, torch.zeros_like(misses), misses + 1.0)
        restart = ~valid | (misses >= self.patience)
        if self.window:
            # A restart lands where the window's votes agree most (see *Window*); with ``switch``, so
            # does an estimate that much less of the window supports.
            check = goal is not None and self.goal_margin > 0
            consensus, hypotheses, takes_over = self.consensus(ranked, top, velocity, memory, pose,
                                                               goal if check else None)
            restart = restart | takes_over
            if check:
                # An estimate that puts the goal off the map is wrong (*Goal margin*): the consensus,
                # where that one puts the goal on it.
                off = self.off_map(goal.to(pose.dtype), torch.stack([pose, consensus], dim=1))
                restart = restart | (off[:, 0] & ~off[:, 1])
            pose = torch.where(restart[:, None], consensus, pose)
        else:
            pose = torch.where(restart[:, None], self.vote(top), pose)
        misses = torch.where(restart, torch.zeros_like(misses), misses)
        head = torch.cat([pose, torch.ones_like(misses)[:, None], misses[:, None],
                          memory[:, TRACK_DIM:MEMORY_DIM]], dim=1)
        return pose, (torch.cat([head, hypotheses], dim=1) if self.window else head)

    def consensus(self, sims: torch.Tensor, top: torch.Tensor, velocity: torch.Tensor, memory: torch.Tensor,
                  pose: torch.Tensor, goal: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(the window's best-supported pose [B, 3], the window to remember [B, 4·window·votes], [B] True
        where that pose should replace the estimate ``pose`` even without a restart: ``switch`` > 0 and
        more than ``switch`` times the support of the estimate); see *Window* in the module docstring.
        With ``goal`` (in the robot's frame), the votes that put it on the map come first (*Goal margin*)."""
        b, n = memory.shape[0], self.window * self.votes
        old = memory[:, MEMORY_DIM:MEMORY_DIM + 4 * n].reshape(b, n, 4)
        # Every remembered hypothesis moves as the robot did over the step (its own heading's unicycle).
        turn = velocity[:, 1:2] * self.dt
        step = velocity[:, 0:1] * self.dt
        mid = old[..., 2] + 0.5 * turn
        moved = torch.stack([old[..., 0] + step * torch.cos(mid), old[..., 1] + step * torch.sin(mid),
                             wrap_angle(old[..., 2] + turn), old[..., 3]], dim=-1)
        weight = torch.exp((sims[:, :self.votes] - sims[:, :1]) / self.vote_temperature)
        new = torch.cat([self.bank_pose[top[:, :self.votes]], weight[..., None]], dim=-1)
        window = torch.cat([moved[:, self.votes:], new], dim=1)  # the oldest step drops out
        support = self.support(window[..., :3], window)  # [B, n]: the votes' weight near each
        # Only a vote is a candidate: a run's first steps leave slots of zeros (weight 0).
        votes = torch.where(window[..., 3] > 0, support, torch.full_like(support, -1.0))
        score = votes
        if goal is not None:
            # Of the votes, those that put the goal on the map come first (*Goal margin*).
            off = self.off_map(goal.to(window.dtype), window[..., :3])
            penalty = 2.0 * (window[..., 3].sum(1, keepdim=True) + 1.0)  # more than any vote's support
            score = torch.where(window[..., 3] > 0, votes - penalty * off.to(votes.dtype), -2.0 * penalty)
        best = score.argmax(dim=1, keepdim=True)
        consensus = window.gather(1, best[..., None].expand(-1, 1, 4))[:, 0, :3]
        if self.switch > 0:
            takes_over = votes.gather(1, best)[:, 0] > self.switch * self.support(pose[:, None], window)[:, 0]
        else:
            takes_over = torch.zeros_like(best[:, 0], dtype=torch.bool)
        return consensus, window.reshape(b, 4 * n), takes_over

    def off_map(self, goal: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        """[B, m] True where the goal [B, 2] in the robot's frame, seen from each of the poses [B, m, 3],
        lies more than ``goal_margin`` m from every cell of the map."""
        c, s = torch.cos(poses[..., 2]), torch.sin(poses[..., 2])
        gx = poses[..., 0] + c * goal[:, None, 0] - s * goal[:, None, 1]
        gy = poses[..., 1] + s * goal[:, None, 0] + c * goal[:, None, 1]
        d2 = (gx[..., None] - self.cell_xy[:, 0]).square() + (gy[..., None] - self.cell_xy[:, 1]).square()
        return d2.min(dim=-1).values > self.goal_margin ** 2

    @staticmethod
    def support(poses: torch.Tensor, window: torch.Tensor) -> torch.Tensor:
        """[B, m]: the weight of the window's votes [B, n, 4] within :data:`SUPPORT_XY` m and
        :data:`SUPPORT_YAW` rad of each of the poses [B, m, 3]."""
        near = ((poses[:, :, None, :2] - window[:, None, :, :2]).square().sum(-1) < SUPPORT_XY ** 2) & (
            wrap_angle(poses[:, :, None, 2] - window[:, None, :, 2]).abs() < SUPPORT_YAW)
        return (near.to(window.dtype) * window[:, None, :, 3]).sum(-1)

    def forward(self, z: torch.Tensor, goal: torch.Tensor, velocity: torch.Tensor | None = None,
                memory: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(waypoint in the robot frame [B, 2], the next memory or None): tracking when the planner
        tracks and a memory is given, else each frame localised on its own."""
        if self.tracking and memory is not None and velocity is not None:
            pose, memory = self.track(z, velocity, memory, goal)
        else:
            pose = self.localise(z)
        waypoint, _ = self.plan(pose, goal)
        return waypoint, memory

    def recover(self, actions: torch.Tensor, waypoint: torch.Tensor, state: torch.Tensor,
                command: torch.Tensor, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(actions [B, 2], memory [B, MEMORY_DIM]) with a bump answered by backing off for
        ``recover`` steps, turning toward the waypoint's side; see *Recovery* in the module docstring.
        ``state`` and ``command`` are the last step's achieved velocity and command."""
        dtype = actions.dtype
        left, side = memory[:, TRACK_DIM].to(dtype), memory[:, TRACK_DIM + 1].to(dtype)
        forward, achieved = command[:, 0].to(dtype), state[:, 0].to(dtype)
        bumped = (forward > BUMP_SPEED) & (achieved < 0.5 * forward)
        start = bumped & (left <= 0)
        toward = torch.where(waypoint[:, 1] >= 0, torch.ones_like(side), -torch.ones_like(side))
        left = torch.where(start, torch.full_like(left, float(self.recover_steps)), left)
        side = torch.where(start, toward, side)
        active = left > 0
        backoff = torch.stack([torch.full_like(side, BACKOFF_COMMAND[0]), BACKOFF_COMMAND[1] * side], dim=1)
        actions = torch.where(active[:, None], backoff, actions)
        left = torch.where(active, left - 1.0, left)
        return actions, torch.cat([memory[:, :TRACK_DIM].to(dtype), left[:, None], side[:, None],
                                   memory[:, MEMORY_DIM:].to(dtype)], dim=1)
