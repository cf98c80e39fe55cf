"""Scratch (shared by seqscore.py, seqstart.py and probe.py): the bank as a grid of cells and headings,
each keyframe's best standardised similarity per cell (max-pooled), and dead reckoning."""
import math

import numpy as np
import torch
import torch.nn.functional as F
from lspe_offline.se2 import wrap


class Grid:
    def __init__(self, bank, bpose, cell, pool, bins, hpool, empty):
        self.bank, self.cell, self.pool, self.B, self.hpool, self.empty = bank, cell, pool, bins, hpool, empty
        self.lo = bpose[:, :2].min(0) - 1.0
        hi = bpose[:, :2].max(0) + 1.0
        self.X, self.Y = np.ceil((hi - self.lo) / cell).astype(int)
        bx = np.clip(((bpose[:, 0] - self.lo[0]) / cell).astype(int), 0, self.X - 1)
        by = np.clip(((bpose[:, 1] - self.lo[1]) / cell).astype(int), 0, self.Y - 1)
        bh = (np.floor((wrap(bpose[:, 2]) + math.pi) / (2 * math.pi) * bins).astype(int)) % bins
        self.flat = torch.from_numpy((bh * self.X + bx) * self.Y + by)

    def grids(self, desc):  # [K, D] -> [K, B, X, Y] dilated standardised best similarity
        B, X, Y, hp = self.B, self.X, self.Y, self.hpool
        s = desc.float() @ self.bank.T
        s = (s - s.mean(1, keepdim=True)) / s.std(1, keepdim=True)
        g = torch.full((len(desc), B * X * Y), -1e9)
        g.scatter_reduce_(1, self.flat[None].expand(len(desc), -1), s, reduce="amax", include_self=True)
        g = g.view(len(desc), B, X, Y)
        if hp:
            g = torch.cat([g[:, -hp:], g, g[:, :hp]], dim=1)
        g = F.max_pool3d(g[:, None], kernel_size=(2 * hp + 1, 2 * self.pool + 1, 2 * self.pool + 1), stride=1,
                         padding=(0, self.pool, self.pool))[:, 0]
        return torch.where(g < -1e8, torch.full_like(g, self.empty), g)

    def lookup(self, grid, q):  # grid [B,X,Y], q [...,3] -> values
        ix = np.floor((q[..., 0] - self.lo[0]) / self.cell).astype(int)
        iy = np.floor((q[..., 1] - self.lo[1]) / self.cell).astype(int)
        ih = np.floor((wrap(q[..., 2]) + math.pi) / (2 * math.pi) * self.B).astype(int) % self.B
        inside = (ix >= 0) & (ix < self.X) & (iy >= 0) & (iy < self.Y)
        v = grid[ih, np.clip(ix, 0, self.X - 1), np.clip(iy, 0, self.Y - 1)].numpy()
        return np.where(inside, v, self.empty)


def dr(vel, dt=0.1):
    """Dead reckoning of the recorded velocities (the tracker's unicycle step), from zero."""
    o = np.zeros((len(vel), 3))
    for t in range(1, len(vel)):
        turn = vel[t, 1] * dt
        mid = o[t - 1, 2] + 0.5 * turn
        st = vel[t, 0] * dt
        o[t] = [o[t - 1, 0] + st * math.cos(mid), o[t - 1, 1] + st * math.sin(mid), wrap(o[t - 1, 2] + turn)]
    return o
