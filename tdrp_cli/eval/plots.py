"""Figures people would rather look at than numbers: embeddings, distance landscapes, curves."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tdrp_cli.artifacts import atomic_output  # noqa: E402
from tdrp_cli.eval.maze_truth import FreeSpaceGrid  # noqa: E402


def save_png(fig, path: Path, **options) -> None:
    """A figure written as PNG under a temporary name, then renamed (artifacts.py's rule)."""
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", dpi=130, **options)
    plt.close(fig)


@dataclass(frozen=True)
class Landscape:
    """One distance over a maze's free space, with its title figures."""

    title: str
    values: np.ndarray  # (M,) over grid.xy
    spearman: float | None = None
    descent: float | None = None


def _raster(grid: FreeSpaceGrid, values: np.ndarray) -> np.ndarray:
    image = np.full(grid.free.shape, np.nan)
    image[tuple(grid.pixels.T)] = values
    return image


def plot_landscapes(
    grid: FreeSpaceGrid, panels: Sequence[Landscape], path: Path, suptitle: str = "", columns: int | None = None
) -> None:
    """A distance to the goal as a heat map over the maze's x-y plane, walls drawn, one panel
    per distance (`columns` per row; default: one row up to 5, else 4); points whose steepest
    descent does not reach the goal are hatched, and the minima where those descents end are marked."""
    rows, cols = grid.layout.shape
    extent = (-cols / 2, cols / 2, -rows / 2, rows / 2)
    ncols = columns or (len(panels) if len(panels) <= 5 else 4)
    nrows = -(-len(panels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.4 * ncols, 4.4 * nrows + 0.4), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.axis("off")
    walls = np.array([[c == "#" for c in row] for row in grid.layout.rows], float)
    for ax, panel in zip(axes.flat, panels, strict=False):
        values = panel.values
        span = np.ptp(values) or 1.0
        image = _raster(grid, (values - values.min()) / span)
        shown = ax.imshow(image, extent=extent, cmap="viridis_r", origin="upper", interpolation="nearest")
        ax.imshow(
            np.ma.masked_where(walls == 0, walls),
            extent=extent,
            cmap="Greys",
            vmin=0,
            vmax=1.2,
            origin="upper",
            interpolation="nearest",
        )
        end = grid.descend(values)
        fails = np.linalg.norm(grid.xy[end] - grid.goal_xy, axis=1) > 0.5
        ax.contourf(
            _raster(grid, fails.astype(float)),
            levels=[0.5, 1.5],
            colors="none",
            hatches=["////"],
            extent=extent,
            origin="upper",
        )
        traps = np.unique(end[fails])
        ax.scatter(*grid.xy[traps].T, s=14, c="red", marker="x", label="false minimum")
        ax.contour(
            _raster(grid, (values - values.min()) / span),
            levels=12,
            colors="white",
            linewidths=0.4,
            extent=extent,
            origin="upper",
        )
        ax.scatter(*grid.goal_xy, s=120, c="gold", marker="*", edgecolors="black", zorder=5, label="goal")
        figures = []
        if panel.spearman is not None:
            figures.append(f"Spearman {panel.spearman:.3f}")
        if panel.descent is not None:
            figures.append(f"descent {panel.descent:.2f}")
        ax.set_title(panel.title + ("\n" + ", ".join(figures) if figures else ""), fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
        fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.02, label="distance to goal (scaled)")
    axes[0][0].legend(loc="lower left", fontsize=7, framealpha=0.8)
    if suptitle:
        fig.suptitle(suptitle, fontsize=11)
    fig.tight_layout()
    save_png(fig, path)


@dataclass(frozen=True)
class Scatter:
    """2-D points coloured by timestep."""

    title: str
    points: np.ndarray  # (N, 2)
    timestep: np.ndarray  # (N,)


def plot_embeddings(panels: Sequence[Scatter], path: Path, suptitle: str = "") -> None:
    """The paper's Table 1 as a picture: one scatter per panel, a shared timestep colour bar."""
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels) + 0.8, 4.2), squeeze=False)
    vmax = max(float(p.timestep.max()) for p in panels) if panels else 1.0
    shown = None
    for ax, panel in zip(axes[0], panels, strict=True):
        order = np.argsort(panel.timestep)  # late states drawn on top
        shown = ax.scatter(
            *panel.points[order].T, c=panel.timestep[order], s=4, cmap="plasma", vmin=0, vmax=vmax, linewidths=0
        )
        ax.set_title(panel.title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    if shown is not None:
        fig.colorbar(shown, ax=list(axes[0]), fraction=0.02, pad=0.01, label="timestep")
    if suptitle:
        fig.suptitle(suptitle, fontsize=11)
    save_png(fig, path, bbox_inches="tight")


def plot_curves(curves: Sequence[tuple[str, dict[str, np.ndarray]]], path: Path, title: str = "") -> None:
    """Success rate (over the last 100 training episodes) against env steps, one line per run."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, curve in curves:
        ax.plot(curve["timesteps"], curve["success_rate"], label=label, linewidth=1.8)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (last 100 episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
