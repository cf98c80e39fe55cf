"""The ``learned`` place descriptor: a small head trained on the recording's own map to tell places apart
across days.

The trunk latent z and the pixel thumbnail both describe how a frame *looks*; on a recording whose runs
were made on different days (light, boxes moved, people), one place looks different from run to run,
and the most similar recorded frame is often elsewhere: on the varied-appearance target benchmark
40 % of frames were localised more than 1 m off by z alone, 30 % by thumbnails (README, issue #22).

The map knows better than the pixels. Once the pose graph has put every run in one frame, two frames
of *different runs* that lie within :data:`POSITIVE_XY` m and :data:`POSITIVE_YAW` rad of each other
are the same place seen on two days. The head, an MLP (or a linear map) over [z ; thumbnail] (each standardised per
dimension over the recording), is trained on such pairs with a symmetric InfoNCE loss (CLIP's, or
NetVLAD's weak supervision by position): each anchor against the other positives in its batch, those
of frames within :data:`NEGATIVE_XY` m of it left out of the negatives. What differs from day to day
is what it learns to ignore. Deployed, it runs inside the policy on the frame's own z and thumbnail.

``hidden=0`` makes the head linear: :func:`lspe_offline.policy.train.learned_places` builds the map
again from linear heads, which cannot learn a misplaced run's frames by heart (an MLP kept the first
map's errors), and deploys an MLP trained on the last map.

Measured (README, issue #22): on the 9 varied buildings of target-days seeds 0–2, each policy's own
head (trained on its map, never on the truth) put 21–27 % of bench/localisation.py's query frames
more than 1 m off, against 42–47 % for z and 30–39 % for thumbnails; the benchmark's changed-day
success rose 3.6 / 6.4 / 8.4 points (easy / medium / hard, paired over 5 seeds). A head trains in
about 15 s on this 2-core CPU.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lspe_offline.errors import LspeError
from lspe_offline.progress import ProgressBar

log = logging.getLogger(__name__)

POSITIVE_XY = 0.5
"""(m) frames of different runs this close on the map (and within :data:`POSITIVE_YAW`) are one place."""
POSITIVE_YAW = 0.35
"""(rad) ...and this close in heading (20°)."""
NEGATIVE_XY = 1.5
"""(m) a batch's other frames this close (and within :data:`NEGATIVE_YAW`) are not negatives."""
NEGATIVE_YAW = 0.8
"""(rad) ...heading window of that rule."""
SAME_RUN_GAP = 150
"""Frames of one run this far apart (15 s at 10 Hz) may be positives too: a run that came back."""
LINEAR_STEPS = 300
"""Updates of a linear head, the map rounds' (``hidden=0``)."""
MIN_ANCHORS = 16
"""Fewest frames with a positive that the head trains on."""


class PlaceHead(nn.Module):
    """(trunk latent z [B, Dz], thumbnail [B, Dp]) → unit place descriptor [B, out]."""

    def __init__(self, z_mean: torch.Tensor, z_std: torch.Tensor, p_mean: torch.Tensor, p_std: torch.Tensor,
                 hidden: int = 256, out: int = 64):
        super().__init__()
        self.register_buffer("z_mean", z_mean.float())
        self.register_buffer("z_std", z_std.float())
        self.register_buffer("p_mean", p_mean.float())
        self.register_buffer("p_std", p_std.float())
        dz, dp = int(z_mean.numel()), int(p_mean.numel())
        self.z_scale, self.p_scale = 1.0 / dz ** 0.5, 1.0 / dp ** 0.5
        layers = [nn.Linear(dz + dp, hidden), nn.ReLU(), nn.Linear(hidden, out)] if hidden else [nn.Linear(dz + dp, out)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor, thumbnail: torch.Tensor) -> torch.Tensor:
        x = torch.cat([(z.float() - self.z_mean) / self.z_std * self.z_scale,
                       (thumbnail.float() - self.p_mean) / self.p_std * self.p_scale], dim=1)
        y = self.net(x)
        return y / torch.linalg.vector_norm(y, dim=1, keepdim=True).clamp_min(1e-6)

    def tensors(self) -> dict[str, torch.Tensor]:
        """Its weights and buffers, for the policy folder (under ``planner.head.``)."""
        return {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}

    @classmethod
    def from_tensors(cls, tensors: dict[str, torch.Tensor]) -> PlaceHead:
        last = "net.2.weight" if "net.2.weight" in tensors else "net.0.weight"
        hidden = tensors["net.0.weight"].shape[0] if last == "net.2.weight" else 0
        out = tensors[last].shape[0]
        head = cls(tensors["z_mean"], tensors["z_std"], tensors["p_mean"], tensors["p_std"], hidden, out)
        head.load_state_dict(tensors)
        return head.eval()

    @torch.no_grad()
    def embed(self, z: np.ndarray, thumbnail: np.ndarray, batch_size: int = 4096) -> np.ndarray:
        """float32 [N, out] unit descriptors of recorded frames."""
        rows = [self(torch.as_tensor(z[i:i + batch_size]), torch.as_tensor(thumbnail[i:i + batch_size]))
                for i in range(0, len(z), batch_size)]
        return torch.cat(rows).numpy().astype(np.float32)


def positives(pose: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray) -> list[np.ndarray]:
    """For every frame, the frames that show its place on another run (or much later in its own)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(pose[:, :2])
    out = []
    for i, near in enumerate(tree.query_ball_point(pose[:, :2], POSITIVE_XY)):
        j = np.asarray(near, dtype=np.int64)
        turn = np.abs(np.angle(np.exp(1j * (pose[j, 2] - pose[i, 2]))))
        other = (episode_index[j] != episode_index[i]) | (np.abs(frame_index[j] - frame_index[i]) >= SAME_RUN_GAP)
        out.append(j[other & (turn < POSITIVE_YAW)])
    return out


def train_place_head(z: np.ndarray, thumbnail: np.ndarray, pose: np.ndarray, episode_index: np.ndarray,
                     frame_index: np.ndarray, steps: int = 1500, batch_size: int = 256, lr: float = 1e-3,
                     temperature: float = 0.1, seed: int = 0, progress: bool = False, hidden: int = 256,
                     out: int = 64, weight_decay: float = 1e-4) -> PlaceHead:
    """The head of the module docstring, trained on frames at their map ``pose`` [N, 3]."""
    pose = np.asarray(pose, np.float64)
    pos = positives(pose, np.asarray(episode_index), np.asarray(frame_index))
    anchors = np.flatnonzero([len(p) > 0 for p in pos])
    if len(anchors) < MIN_ANCHORS:
        raise LspeError(f"place_descriptor learned: only {len(anchors)} recorded frames lie within "
                        f"{POSITIVE_XY} m of another run's (at least {MIN_ANCHORS} needed); record runs that "
                        f"cross, or use --place-descriptor latent")
    log.info("place head: %d of %d frames seen again on another run", len(anchors), len(pose))
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)
    zt, pt = t(z), t(thumbnail)
    with torch.random.fork_rng():  # the layers' initial weights, seeded without touching the caller's
        torch.manual_seed(int(seed))
        head = PlaceHead(zt.mean(0), zt.std(0) + 1e-6, pt.mean(0), pt.std(0) + 1e-6, hidden, out)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x91ACE]))
    opt = torch.optim.Adam(head.parameters(), lr=lr, weight_decay=weight_decay)
    xy, yaw = t(pose[:, :2]), t(pose[:, 2])
    b = int(min(batch_size, len(anchors)))
    labels = torch.arange(b)
    bar = ProgressBar(total=steps, desc="place head", unit="step", disable=not progress, leave=False)
    for _ in range(int(steps)):
        a = rng.choice(anchors, b, replace=False)
        p = np.array([rng.choice(pos[i]) for i in a])
        ea, ep = head(zt[a], pt[a]), head(zt[p], pt[p])
        logits = ea @ ep.T / temperature
        turn = torch.atan2(torch.sin(yaw[a][:, None] - yaw[p][None]), torch.cos(yaw[a][:, None] - yaw[p][None]))
        near = (torch.cdist(xy[a], xy[p]) < NEGATIVE_XY) & (turn.abs() < NEGATIVE_YAW)
        near.fill_diagonal_(False)
        logits = logits.masked_fill(near, -1e9)
        loss = F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
        bar.update(1)
    bar.close()
    log.info("place head: InfoNCE %.3f after %d steps", loss.item(), steps)
    return head.eval()
