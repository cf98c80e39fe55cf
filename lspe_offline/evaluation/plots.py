"""The evaluation's pictures: coverage heatmaps (the paper's Fig. 2), path maps, frame strips, bars, curves.

Everything is drawn with matplotlib's non-interactive Agg backend and written
through :func:`~lspe_offline.checkpoint.atomic_path`, so a crash never leaves a
truncated PNG behind.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lspe_offline.checkpoint import atomic_path
from lspe_offline.evaluation.metrics import CoverageGrid


def _pyplot():
    """matplotlib's pyplot on the Agg backend (headless: evaluation runs on servers and CI)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def world_to_pixels(transform: Any, xy: np.ndarray) -> np.ndarray:
    """Map world positions ``xy`` [N, 2] to image (u, v) pixels with a floor plan's transform.

    The transform may be the simulator's ``PlanTransform`` (its ``to_pixel``),
    a callable ``f(xy) -> uv`` or an affine matrix
    (2x3, or 3x3 homogeneous) acting on column vectors ``[x, y, 1]``.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if hasattr(transform, "to_pixel"):
        return np.asarray(transform.to_pixel(xy), dtype=np.float64).reshape(-1, 2)
    if callable(transform):
        return np.asarray(transform(xy), dtype=np.float64).reshape(-1, 2)
    m = np.asarray(transform, dtype=np.float64)
    homo = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    uv = homo @ m[:2].T
    if m.shape == (3, 3):
        w = homo @ m[2]
        uv = uv / w[:, None]
    return uv


@dataclasses.dataclass
class HeatmapPanel:
    """One episode (or a pool of episodes on one layout) to draw over its floor."""

    trajectories: list[np.ndarray]
    """World positions [T, 2] of each trajectory drawn in this panel."""
    grid: CoverageGrid
    """The cells the heat is counted in."""
    floor_plan: np.ndarray | None = None
    """RGB uint8 top-down image of the layout, or None to draw on a plain background."""
    transform: Any = None
    """World → floor-plan pixel transform (see :func:`world_to_pixels`)."""
    start: tuple[float, float] | None = None
    goal: tuple[float, float] | None = None
    title: str = ""


def _grid_to_pixels(grid: CoverageGrid) -> Callable[[np.ndarray], np.ndarray]:
    """A transform that draws the bare grid at 40 px per cell, y up."""
    px = 40.0 / grid.cell
    rows = grid.free.shape[0]

    def f(xy: np.ndarray) -> np.ndarray:
        u = (xy[:, 0] - grid.origin[0]) * px
        v = (rows * grid.cell - (xy[:, 1] - grid.origin[1])) * px
        return np.stack([u, v], axis=1)

    return f


VISITS_CMAP = "inferno"
VISITS_LABEL = "visits per cell (path samples every half cell; log scale)"
"""The heatmap's colour bar: what a cell's colour counts (:meth:`CoverageGrid.visits`)."""


def _panel_counts(panel: HeatmapPanel) -> np.ndarray:
    counts = np.zeros(panel.grid.free.shape, dtype=np.float64)
    for t in panel.trajectories:
        counts += panel.grid.visits(t)
    return counts


def _visits_colouring(top: float) -> tuple[Any, Any]:
    """(norm, colormap) of visit counts: log(1 + visits) over [0, top], on the upper three quarters
    of inferno, so that one visit still stands out from the floor."""
    from matplotlib.colors import FuncNorm, ListedColormap

    plt = _pyplot()
    cmap = ListedColormap(plt.get_cmap(VISITS_CMAP)(np.linspace(0.25, 1.0, 256)))
    norm = FuncNorm((np.log1p, np.expm1), vmin=0.0, vmax=max(float(top), 1.0))
    return norm, cmap


def _draw_panel(ax: Any, panel: HeatmapPanel, norm: Any, cmap: Any) -> None:
    grid = panel.grid
    transform = panel.transform
    if panel.floor_plan is None or transform is None:
        transform = _grid_to_pixels(grid)
        rows, cols = grid.free.shape
        shade = np.where(grid.free, 235, 120).astype(np.uint8)
        background = cv2.resize(shade, (cols * 40, rows * 40), interpolation=cv2.INTER_NEAREST)
        background = np.repeat(background[..., None], 3, axis=2)
    else:
        background = np.asarray(panel.floor_plan, dtype=np.uint8)
    ax.imshow(background)
    counts = _panel_counts(panel)
    # Each visited cell becomes a filled quad in pixel space, coloured by log visits.
    for i, j in zip(*np.nonzero(counts)):
        x0 = grid.origin[0] + j * grid.cell
        y0 = grid.origin[1] + i * grid.cell
        corners = np.array([[x0, y0], [x0 + grid.cell, y0], [x0 + grid.cell, y0 + grid.cell],
                            [x0, y0 + grid.cell]])
        uv = world_to_pixels(transform, corners)
        ax.fill(uv[:, 0], uv[:, 1], color=cmap(norm(counts[i, j])), alpha=0.6, linewidth=0)
    for t in panel.trajectories:
        if len(t) > 1:
            uv = world_to_pixels(transform, t)
            ax.plot(uv[:, 0], uv[:, 1], color="cyan", linewidth=0.8, alpha=0.8)
    if panel.start is not None:
        uv = world_to_pixels(transform, np.array([panel.start]))
        ax.plot(uv[0, 0], uv[0, 1], "o", color="lime", markersize=6, markeredgecolor="black")
    if panel.goal is not None:
        uv = world_to_pixels(transform, np.array([panel.goal]))
        ax.plot(uv[0, 0], uv[0, 1], "*", color="red", markersize=11, markeredgecolor="black")
    ax.set_title(panel.title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])


def heatmap_figure(panels: Sequence[HeatmapPanel], title: str = "") -> Any:
    """The coverage heatmap's figure: one panel per episode, one colour scale for all of them (the
    colour bar, :data:`VISITS_LABEL`), a legend of the marks, the title above the panels' own."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.lines import Line2D

    plt = _pyplot()
    n = max(1, len(panels))
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    # Constrained layout keeps the suptitle, the panels' two-line titles, the bar and the legend apart.
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols + 0.9, 3.2 * rows + 1.0), squeeze=False,
                             layout="constrained")
    for ax in axes.flat:
        ax.axis("off")
    top = max((float(_panel_counts(p).max()) for p in panels), default=1.0)
    norm, cmap = _visits_colouring(top)
    for ax, panel in zip(axes.flat, panels):
        ax.axis("on")
        _draw_panel(ax, panel, norm, cmap)
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=axes, shrink=0.8, alpha=0.6)
    bar.set_label(VISITS_LABEL, fontsize=8)
    bar.ax.tick_params(labelsize=7)
    handles = [Line2D([], [], color="cyan", linewidth=1.2, label="path driven"),
               Line2D([], [], linestyle="none", marker="o", color="lime", markeredgecolor="black",
                      markersize=6, label="start"),
               Line2D([], [], linestyle="none", marker="*", color="red", markeredgecolor="black",
                      markersize=10, label="goal")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return fig


def coverage_heatmap(panels: Sequence[HeatmapPanel], path: str | Path, title: str = "") -> Path:
    """Visit heatmaps over floor plans, one panel per episode, start ● and goal ★ marked
    (:func:`heatmap_figure`), written as PNG."""
    return _save(heatmap_figure(panels, title), path)


SUCCESS_COLOR = "#1a9641"
FAILURE_COLOR = "#d7191c"


@dataclasses.dataclass
class PathsPanel:
    """Every evaluation path driven in one layout, to draw over its floor plan."""

    floor_plan: np.ndarray
    """RGB uint8 top-down image of the layout (``Layout.floor_plan(markers=False)``)."""
    transform: Any
    """World → floor-plan pixel transform (see :func:`world_to_pixels`)."""
    paths: list[np.ndarray]
    """World positions [T, 2] of each episode, its start first."""
    successes: list[bool]
    goals: list[tuple[float, float]]
    title: str = ""


def _draw_paths(ax: Any, panel: PathsPanel) -> tuple[int, int]:
    from matplotlib import patheffects

    # Washed-out floor plan, so that green and red paths stand out on every room's colour.
    plan = np.asarray(panel.floor_plan, dtype=np.float64)
    ax.imshow((0.5 * plan + 0.5 * 255.0).astype(np.uint8))
    outline = [patheffects.withStroke(linewidth=2.6, foreground="black", alpha=0.6)]
    order = sorted(range(len(panel.paths)), key=lambda i: panel.successes[i])  # failures beneath
    for i in order:
        color = SUCCESS_COLOR if panel.successes[i] else FAILURE_COLOR
        uv = world_to_pixels(panel.transform, panel.paths[i])
        if len(uv) > 1:
            ax.plot(uv[:, 0], uv[:, 1], color=color, linewidth=1.3, alpha=0.85, solid_capstyle="round")
        ax.plot(uv[0, 0], uv[0, 1], "o", color=color, markersize=4.5, markeredgecolor="black",
                markeredgewidth=0.6)
        g = world_to_pixels(panel.transform, np.array([panel.goals[i]]))
        ax.plot(g[0, 0], g[0, 1], "x", color=color, markersize=7, markeredgewidth=2.0,
                path_effects=outline)
    ax.set_title(panel.title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    ok = sum(bool(s) for s in panel.successes)
    return ok, len(panel.successes) - ok


def path_map(panels: Sequence[PathsPanel], path: str | Path, title: str = "") -> Path:
    """Evaluation paths over floor plans, one panel per layout: successes green, failures red, each
    start a dot and each goal a cross, with a legend of the counts."""
    from matplotlib.lines import Line2D

    plt = _pyplot()
    n = max(1, len(panels))
    cols = min(n, 4)
    rows = math.ceil(n / cols)
    aspect = max((p.floor_plan.shape[0] / max(1, p.floor_plan.shape[1]) for p in panels), default=1.0)
    width = 5.0 if n == 1 else 3.6
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, width * aspect * rows + 0.9),
                             squeeze=False, layout="constrained")
    for ax in axes.flat:
        ax.axis("off")
    ok = failed = 0
    for ax, panel in zip(axes.flat, panels):
        ax.axis("on")
        a, b = _draw_paths(ax, panel)
        ok, failed = ok + a, failed + b
    handles = [Line2D([], [], color=SUCCESS_COLOR, linewidth=2, label=f"success ({ok})"),
               Line2D([], [], color=FAILURE_COLOR, linewidth=2, label=f"failure ({failed})"),
               Line2D([], [], linestyle="none", marker="o", color="white", markeredgecolor="black",
                      markersize=5, label="start"),
               Line2D([], [], linestyle="none", marker="x", color="black", markersize=6,
                      markeredgewidth=2, label="goal")]
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def frame_captions(total: int, steps: Sequence[int], episode: int) -> tuple[str, list[str]]:
    """The frame strip's heading and one caption per tile: which episode, which steps, what they are
    (frame k is what the camera saw after k steps; frame 0 the start)."""
    heading = f"episode {episode}: the robot's camera, {len(steps)} of its {total} frames"
    return heading, [f"step {int(k)}" for k in steps]


def _caption_band(text: str, width: int, height: int, scale: float = 0.42) -> np.ndarray:
    """White band of ``width`` x ``height`` with ``text`` centred in black (shrunk to fit)."""
    band = np.full((height, width, 3), 255, dtype=np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), _ = cv2.getTextSize(text, font, scale, 1)
    if tw > width - 4:
        scale *= (width - 4) / tw
        (tw, th), _ = cv2.getTextSize(text, font, scale, 1)
    cv2.putText(band, text, (max(0, (width - tw) // 2), (height + th) // 2), font, scale, (0, 0, 0), 1,
                cv2.LINE_AA)
    return band


def frame_strip_image(frames: Sequence[np.ndarray], count: int = 8, min_height: int = 96,
                      episode: int | None = None) -> np.ndarray:
    """The RGB strip of :func:`frame_strip`; with ``episode``, a heading above and each tile's step
    beneath (:func:`frame_captions`)."""
    if not len(frames):
        raise ValueError("frame_strip needs at least one frame")
    idx = np.unique(np.linspace(0, len(frames) - 1, num=min(count, len(frames))).round().astype(int))
    chosen = [np.asarray(frames[i], dtype=np.uint8) for i in idx]
    h, w = chosen[0].shape[:2]
    scale = max(1, math.ceil(min_height / h))
    tiles = [cv2.resize(f, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST) for f in chosen]
    if episode is not None:
        heading, captions = frame_captions(len(frames), idx.tolist(), episode)
        tiles = [np.concatenate([t, _caption_band(c, t.shape[1], 18)]) for t, c in zip(tiles, captions)]
    gap = np.full((tiles[0].shape[0], 2, 3), 255, dtype=np.uint8)
    row = [tiles[0]]
    for t in tiles[1:]:
        row.extend([gap, t])
    strip = np.concatenate(row, axis=1)
    if episode is not None:
        strip = np.concatenate([_caption_band(heading, strip.shape[1], 22), strip])
    return strip


def frame_strip(frames: Sequence[np.ndarray], path: str | Path, count: int = 8,
                min_height: int = 96, episode: int | None = None) -> Path:
    """A row of ``count`` first-person frames taken evenly from one episode, written as PNG.

    Small frames are enlarged (nearest neighbour, so the pixels the policy saw
    stay visible) to at least ``min_height`` pixels tall. With ``episode`` the
    strip says which episode it is and each frame's step.
    """
    return write_png(frame_strip_image(frames, count, min_height, episode), path)


def write_png(rgb: np.ndarray, path: str | Path) -> Path:
    """Write an RGB uint8 image as PNG, atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
        if not ok:
            raise ValueError(f"{path}: could not encode PNG")
        tmp.write_bytes(buf.tobytes())
    return path


def bar_chart(table: dict[str, dict[str, tuple[float, float]]], path: str | Path,
              metric: str = "success rate", title: str = "") -> Path:
    """Grouped bars: ``table[method][level] = (mean, std)``, one group per level; the legend beneath
    the axes (inside them it hid bars and ran past a narrow figure's edge)."""
    plt = _pyplot()
    methods = list(table)
    levels: list[str] = []
    for m in methods:
        levels.extend(lv for lv in table[m] if lv not in levels)
    size = (max(4.8, 1.6 + 1.4 * len(levels) * max(1, len(methods)) / 3), 3.6)
    fig, ax = plt.subplots(figsize=size, layout="constrained")
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(levels))
    for k, m in enumerate(methods):
        means = [table[m].get(lv, (np.nan, 0.0))[0] for lv in levels]
        stds = [table[m].get(lv, (np.nan, 0.0))[1] for lv in levels]
        ax.bar(x + (k - (len(methods) - 1) / 2) * width, means, width, yerr=stds, capsize=2, label=m)
    ax.set_xticks(x)
    ax.set_xticklabels(levels)
    ax.set_ylabel(metric)
    ax.set_ylim(0, 1.05)
    # A label is up to about 2.2 inches at 7 pt: as many columns as the width holds, at most 3.
    columns = max(1, min(3, len(methods), int(size[0] // 2.2)))
    fig.legend(fontsize=7, ncol=columns, loc="outside lower center", frameon=False)
    fig.set_figheight(size[1] + math.ceil(len(methods) / columns) * 0.16)
    if title:
        _title(fig, title)
    return _save(fig, path)


def has_curve(curves: dict[str, dict[str, list[tuple[float, float, float]]]]) -> bool:
    """Whether :func:`learning_curve` has something to show: a curve of two points or more (a curve of
    one point is a dot in empty axes)."""
    return any(len(points) >= 2 for per_level in curves.values() for points in per_level.values())


def learning_curve(curves: dict[str, dict[str, list[tuple[float, float, float]]]], path: str | Path,
                   metric: str = "success rate", xlabel: str = "policy training steps", title: str = "") -> Path:
    """``curves[level][method] = [(x, mean, std), ...]`` (x: policy steps, or minutes recorded): one
    panel per level, ``title`` above them."""
    plt = _pyplot()
    levels = list(curves) or [""]
    fig, axes = plt.subplots(1, len(levels), figsize=(3.6 * len(levels), 3.2), squeeze=False)
    for ax, level in zip(axes[0], levels):
        for method, points in curves.get(level, {}).items():
            if not points:
                continue
            pts = sorted(points)
            steps = np.array([p[0] for p in pts], dtype=float)
            mean = np.array([p[1] for p in pts], dtype=float)
            std = np.array([p[2] for p in pts], dtype=float)
            ax.plot(steps, mean, marker="o", markersize=3, label=method)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.15)
        ax.set_title(level, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(metric)
        ax.set_ylim(-0.02, 1.05)
    axes[0][0].legend(fontsize=7)
    if title:
        _title(fig, title)
    fig.tight_layout()
    return _save(fig, path)


def _title(fig: Any, title: str, fontsize: float = 8.5) -> None:
    """``title`` above the axes in lines that fit the figure's width (a character is about 0.55 em),
    the figure grown by their height so that the axes keep theirs."""
    chars = max(20, int(fig.get_figwidth() * 72 / (0.55 * fontsize)))
    lines = [part for line in title.splitlines() for part in textwrap.wrap(line, chars)]
    fig.set_figheight(fig.get_figheight() + len(lines) * 1.3 * fontsize / 72)
    fig.suptitle("\n".join(lines), fontsize=fontsize)


def _save(fig: Any, path: str | Path) -> Path:
    plt = _pyplot()
    path = Path(path)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=110)
    finally:
        plt.close(fig)
    return path
