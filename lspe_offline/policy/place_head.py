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

The ``cnn`` descriptor (:class:`PlaceCNN`, :func:`train_place_cnn`) is trained by the same loss on the same
map, but over the frame itself, by a small convolutional network, and on frames made to look like
another day (:func:`day_augment`: light, a camera a little elsewhere, a block in front). The head sees
only what the frozen encoder and a 16x16 thumbnail kept; the network learns what tells places apart on
the views a driving robot has. A first version of it (the same network, augmentation and steps, trained
by a multi-positive InfoNCE) was measured on the frames that issue #22's medium and hard seed-0 policies
drove on 50 changed-day tuning pairs (``bench/results/cnn-places-2026-12-24/``): the best match was more
than 1 m off on 54 / 52 % of them against the head's 66 / 67 %, and driving straight on 26 / 28 %
against 41 / 45 %. It costs about 11 min of training on this CPU (:data:`CNN_STEPS`).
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
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)
    zt, pt = t(z), t(thumbnail)
    with torch.random.fork_rng():  # the layers' initial weights, seeded without touching the caller's
        torch.manual_seed(int(seed))
        head = PlaceHead(zt.mean(0), zt.std(0) + 1e-6, pt.mean(0), pt.std(0) + 1e-6, hidden, out)
    return contrastive(head, lambda rows, gen: head(zt[rows], pt[rows]), pose, episode_index, frame_index,
                       steps, batch_size, lr, temperature, seed, progress, weight_decay, "place head")


def contrastive(module: nn.Module, encode, pose: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
                steps: int, batch_size: int, lr: float, temperature: float, seed: int, progress: bool,
                weight_decay: float, name: str):
    """``module`` trained so that ``encode(frame rows, torch generator)`` → unit descriptors tells
    places apart: the symmetric InfoNCE of the module docstring over pairs of frames at their map
    ``pose`` [N, 3] (:func:`positives`); returns it in eval mode."""
    pose = np.asarray(pose, np.float64)
    pos = positives(pose, np.asarray(episode_index), np.asarray(frame_index))
    anchors = np.flatnonzero([len(p) > 0 for p in pos])
    if len(anchors) < MIN_ANCHORS:
        raise LspeError(f"place_descriptor learned: only {len(anchors)} recorded frames lie within "
                        f"{POSITIVE_XY} m of another run's (at least {MIN_ANCHORS} needed); record runs that "
                        f"cross, or use --place-descriptor latent")
    log.info("%s: %d of %d frames seen again on another run", name, len(anchors), len(pose))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x91ACE]))
    gen = torch.Generator().manual_seed(int(seed))
    opt = torch.optim.Adam(module.parameters(), lr=lr, weight_decay=weight_decay)
    xy, yaw = torch.as_tensor(pose[:, :2], dtype=torch.float32), torch.as_tensor(pose[:, 2], dtype=torch.float32)
    b = int(min(batch_size, len(anchors)))
    labels = torch.arange(b)
    module.train()
    bar = ProgressBar(total=steps, desc=name, unit="step", disable=not progress, leave=False)
    for _ in range(int(steps)):
        a = rng.choice(anchors, b, replace=False)
        p = np.array([rng.choice(pos[i]) for i in a])
        ea, ep = encode(a, gen), encode(p, gen)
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
    log.info("%s: InfoNCE %.3f after %d steps", name, loss.item(), steps)
    return module.eval()


def standardise_frames(obs: torch.Tensor) -> torch.Tensor:
    """Frames (uint8 or float 0–255 [B, 3, H, W]) less each image's and channel's mean, over its std: a
    gain on a channel's light leaves them unchanged."""
    x = obs.float() / 255.0
    mean = x.mean(dim=(2, 3), keepdim=True)
    std = x.std(dim=(2, 3), keepdim=True) + 1e-3
    return (x - mean) / std


class PlaceCNN(nn.Module):
    """frames (uint8 [B, 3, H, W]) → unit place descriptor [B, out]: the ``cnn`` place descriptor.

    Four convolutions (strides 2, 2, 2, 1) over the frame standardised per image and channel, average
    pooled to a 2 x 4 grid that keeps where in the view things are (left, right, up, down), and a
    linear map to ``out``. Trained by :func:`train_place_cnn` on the map's poses, on frames made to
    look like another day (:func:`day_augment`)."""

    def __init__(self, width: int = 32, out: int = 256):
        super().__init__()
        w = int(width)
        self.features = nn.Sequential(nn.Conv2d(3, w, 5, 2, 2), nn.ReLU(), nn.Conv2d(w, 2 * w, 3, 2, 1), nn.ReLU(),
                                      nn.Conv2d(2 * w, 4 * w, 3, 2, 1), nn.ReLU(), nn.Conv2d(4 * w, 4 * w, 3, 1, 1),
                                      nn.ReLU(), nn.AdaptiveAvgPool2d(CNN_GRID))
        self.head = nn.Linear(4 * w * CNN_GRID[0] * CNN_GRID[1], int(out))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        y = self.head(self.features(standardise_frames(obs)).flatten(1))
        return y / torch.linalg.vector_norm(y, dim=1, keepdim=True).clamp_min(1e-6)

    def tensors(self) -> dict[str, torch.Tensor]:
        """Its weights, for the policy folder (under ``planner.head.``)."""
        return {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}

    @classmethod
    def from_tensors(cls, tensors: dict[str, torch.Tensor]) -> PlaceCNN:
        net = cls(tensors["features.0.weight"].shape[0], tensors["head.weight"].shape[0])
        net.load_state_dict(tensors)
        return net.eval()

    @torch.no_grad()
    def embed(self, images: np.ndarray, batch_size: int = 512) -> np.ndarray:
        """float32 [N, out] unit descriptors of recorded frames (uint8 [N, H, W, 3])."""
        rows = [self(torch.as_tensor(np.ascontiguousarray(images[i:i + batch_size])).permute(0, 3, 1, 2))
                for i in range(0, len(images), batch_size)]
        return torch.cat(rows).numpy().astype(np.float32)


CNN_GRID = (2, 4)
"""Rows and columns of the ``cnn`` descriptor's pooled grid."""
CNN_SHIFT = 4
"""(px) the largest shift of :func:`day_augment`, on a 64-pixel frame (scaled with the frame)."""


def day_augment(obs: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Frames (uint8 [B, 3, H, W]) as another day could show them, float 0–255: a light gain per frame and
    channel (0.3–2.2 in all) and an offset, a shift of up to :data:`CNN_SHIFT` px (the camera a little
    elsewhere), on half of them a block of one colour (a person or a box in front: 19–75 % of the height,
    12–44 % of the width) and sensor noise."""
    x = obs.float() / 255.0
    b, _, h, w = x.shape
    u = lambda *shape: torch.rand(*shape, generator=gen)
    x = x * (0.5 + 1.1 * u(b, 3, 1, 1)) * (0.6 + 0.8 * u(b, 1, 1, 1)) + 0.2 * u(b, 3, 1, 1) - 0.1
    pad = max(1, round(CNN_SHIFT * h / 64))
    dy, dx = (int(v) for v in torch.randint(0, 2 * pad + 1, (2,), generator=gen))
    x = F.pad(x, (pad,) * 4, mode="replicate")[:, :, dy:dy + h, dx:dx + w]
    bh = (h * (0.19 + 0.56 * u(b))).long()
    bw = (w * (0.12 + 0.32 * u(b))).long()
    y0 = ((h - bh) * u(b)).long()
    x0 = ((w - bw) * u(b)).long()
    rows, cols = torch.arange(h)[None, :, None], torch.arange(w)[None, None, :]
    block = ((rows >= y0[:, None, None]) & (rows < (y0 + bh)[:, None, None]) & (cols >= x0[:, None, None])
             & (cols < (x0 + bw)[:, None, None]) & (u(b) < 0.5)[:, None, None])
    x = torch.where(block[:, None], u(b, 3, 1, 1).expand_as(x), x)
    x = x + 0.02 * torch.randn(x.shape, generator=gen)
    return x.clamp(0, 1) * 255.0


CNN_STEPS = 800
"""Updates of :func:`train_place_cnn` (``train-policy --place-cnn-steps``): about 11 min on this 2-core CPU."""


def train_place_cnn(images: np.ndarray, pose: np.ndarray, episode_index: np.ndarray, frame_index: np.ndarray,
                    steps: int = CNN_STEPS, batch_size: int = 128, lr: float = 1e-3, temperature: float = 0.07,
                    seed: int = 0, progress: bool = False, width: int = 32, out: int = 256) -> PlaceCNN:
    """The ``cnn`` place descriptor (:class:`PlaceCNN`) trained on frames (uint8 [N, H, W, 3]) at their
    map ``pose`` [N, 3], each seen as another day (:func:`day_augment`), by the head's InfoNCE."""
    frames = torch.as_tensor(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
    with torch.random.fork_rng():
        torch.manual_seed(int(seed))
        net = PlaceCNN(width, out)
    return contrastive(net, lambda rows, gen: net(day_augment(frames[torch.as_tensor(rows)], gen)), pose,
                       episode_index, frame_index, steps, batch_size, lr, temperature, seed, progress, 0.0,
                       "place cnn")
