"""A three-axis principal-component projection, fitted once per replay.

The latent view must not wobble while the user scrubs, so the projection is
fitted on every frame of the replay at once and then held fixed; the M D-SPN
samples of each frame are projected with the same axes, so their spread is
read in the same space as the trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lspe_offline.errors import LspeError


@dataclass(frozen=True)
class PCA:
    """``y = (x - mean) @ components.T``; ``explained`` is each axis's share of the variance."""

    mean: np.ndarray
    components: np.ndarray
    explained: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, n_components: int = 3) -> PCA:
        """Fit on rows of ``x`` (N, d). Fewer informative axes than asked are padded with zeros.

        Each axis's sign is fixed (its largest loading is positive) so the same
        data always gives the same picture.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise LspeError(f"PCA needs a non-empty (N, d) array, got shape {x.shape}")
        mean = x.mean(axis=0)
        centred = x - mean
        _, s, vt = np.linalg.svd(centred, full_matrices=False)
        k = min(n_components, vt.shape[0])
        components = np.zeros((n_components, x.shape[1]))
        components[:k] = vt[:k]
        flip = np.sign(components[np.arange(n_components), np.abs(components).argmax(axis=1)])
        components *= np.where(flip == 0, 1.0, flip)[:, None]
        var = s**2
        explained = np.zeros(n_components)
        if var.sum() > 0:
            explained[:k] = var[:k] / var.sum()
        return cls(mean=mean, components=components, explained=explained)

    def transform(self, x: np.ndarray) -> np.ndarray:
        """Project (..., d) to (..., n_components), float32 for logging."""
        x = np.asarray(x, dtype=np.float64)
        return ((x - self.mean) @ self.components.T).astype(np.float32)
