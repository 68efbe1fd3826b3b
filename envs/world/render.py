"""Top-down matplotlib pictures of arrangements (demos, evaluation plan strips).

Panels are drawn as the robot sees the table from its base: world x points up the
panel and world +y to the left (horizontal axis = -y), the Panda base is the black
triangle at the bottom. Object footprints are filled with the object's colour.
"""

from __future__ import annotations

import os
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import FancyArrowPatch, Polygon, Rectangle  # noqa: E402

from envs.world.problems import Problem, placed_footprint  # noqa: E402

TABLE_COLOR = "#d9d4c7"


def _to_panel(xy: np.ndarray) -> np.ndarray:
    """World xy f[..., 2] -> panel (u, v) = (-y, x)."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([-xy[..., 1], xy[..., 0]], axis=-1)


def _check_positions(problem: Problem, positions, name: str) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64)
    if positions.shape != (problem.num_objects, 3) or not np.all(np.isfinite(positions)):
        raise ValueError(f"{name} must be finite with shape ({problem.num_objects}, 3), "
                         f"got {positions.shape}")
    return positions


def draw_arrangement(ax, problem: Problem, positions=None, *, highlight: int | None = None,
                     moves=None, outline_positions=None, title: str | None = None,
                     labels: bool = True) -> None:
    """Draws one arrangement onto matplotlib axes `ax`.

    Args:
      problem: table and shapes (yaws are the problem's).
      positions: f[n,3] bottom-centres (world, m); default `problem.start_pos`.
      highlight: index of one object drawn with a thick black edge (e.g. the selected one).
      moves: f[M,2,2] arrows, each (from_xy, to_xy) in world metres.
      outline_positions: f[n,3] drawn as dashed outlines (e.g. the goal arrangement).
      title: panel title; labels: write each object's index at its centre.
    """
    if not isinstance(problem, Problem):
        raise ValueError(f"draw_arrangement needs a Problem, got {type(problem).__name__}")
    n = problem.num_objects
    positions = _check_positions(problem, problem.start_pos if positions is None else positions,
                                 "positions")
    if highlight is not None and not 0 <= int(highlight) < n:
        raise ValueError(f"highlight must be an object index in [0, {n}), got {highlight}")
    cx, cy = problem.table_center
    hx, hy = problem.table_half_extents
    corner = _to_panel(np.array([cx - hx, cy + hy]))
    ax.add_patch(Rectangle(corner, 2 * hy, 2 * hx, facecolor=TABLE_COLOR, edgecolor="#8a8270",
                           lw=1.5, zorder=0))
    ax.plot([0.0], [0.0], marker="^", color="black", markersize=9, zorder=1)
    if outline_positions is not None:
        outline_positions = _check_positions(problem, outline_positions, "outline_positions")
        for i in range(n):
            poly = _to_panel(placed_footprint(problem.shapes[i], outline_positions[i],
                                              problem.yaw[i]))
            ax.add_patch(Polygon(poly, closed=True, fill=False, ls="--", lw=1.0,
                                 edgecolor=problem.shapes[i].rgba[:3], zorder=2))
    for i in range(n):
        poly = _to_panel(placed_footprint(problem.shapes[i], positions[i], problem.yaw[i]))
        strong = highlight is not None and i == int(highlight)
        ax.add_patch(Polygon(poly, closed=True, facecolor=problem.shapes[i].rgba[:3],
                             edgecolor="black" if strong else "#333333",
                             lw=2.5 if strong else 0.6, zorder=4 if strong else 3))
        if labels:
            u, v = _to_panel(positions[i, :2])
            ax.text(u, v, str(i), ha="center", va="center", fontsize=7, zorder=5)
    if moves is not None:
        moves = np.asarray(moves, dtype=np.float64).reshape(-1, 2, 2)
        if not np.all(np.isfinite(moves)):
            raise ValueError("moves must be finite")
        for start, end in _to_panel(moves):
            ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=12,
                                         color="black", lw=1.5, zorder=6))
    pad = 0.05
    ax.set_xlim(-(cy + hy) - pad, -(cy - hy) + pad)
    ax.set_ylim(-0.05, cx + hx + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("-y (m)")
    ax.set_ylabel("x (m)")
    if title:
        ax.set_title(title, fontsize=9)


def save_strip(path, panels: Sequence[dict], ncols: int | None = None,
               panel_size: float = 3.0, suptitle: str | None = None, dpi: int = 100) -> str:
    """Writes a PNG strip of arrangement panels and returns its path.

    Args:
      path: output PNG file.
      panels: one dict per panel of `draw_arrangement` keyword arguments, with "problem".
      ncols: panels per row (default: all in one row).
      panel_size: inches per panel; suptitle: figure title; dpi: resolution.
    """
    if len(panels) == 0:
        raise ValueError("save_strip needs at least one panel")
    if any(not isinstance(p, dict) or "problem" not in p for p in panels):
        raise ValueError("every panel must be a dict with a 'problem' entry")
    ncols = len(panels) if ncols is None else int(ncols)
    if ncols < 1:
        raise ValueError(f"ncols must be >= 1, got {ncols}")
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(panel_size * ncols, panel_size * nrows),
                             squeeze=False)
    try:
        for ax, panel in zip(axes.ravel(), panels):
            kwargs = dict(panel)
            draw_arrangement(ax, kwargs.pop("problem"), **kwargs)
        for ax in axes.ravel()[len(panels):]:
            ax.axis("off")
        if suptitle:
            fig.suptitle(suptitle)
        fig.tight_layout()
        path = os.fspath(path)
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return path
