"""Figures read off a learning curve (RunDir.read_curve's columns: timesteps, episodes,
success_rate, ...), and the table cells the benchmarks print them in."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def at(curve: dict, step: int) -> float:
    """The success rate at env step `step` (the first row at or after it; the last row past the end)."""
    index = np.searchsorted(curve["timesteps"], step)
    return float(curve["success_rate"][min(index, len(curve["timesteps"]) - 1)])


def peak(curve: dict, window: int = 100) -> tuple[float, int]:
    """The best success rate over a full window of episodes (what `train` keeps as its best
    policy) and the env step it was reached at; (0.0, 0) before any window is full."""
    full = np.flatnonzero(curve["episodes"] >= window)
    if not len(full):
        return 0.0, 0
    at_best = full[np.argmax(curve["success_rate"][full])]
    return float(curve["success_rate"][at_best]), int(curve["timesteps"][at_best])


def best(curve: dict, window: int = 100) -> float:
    return peak(curve, window)[0]


def first_reach(curve: dict, level: float = 0.8, min_episodes: int = 20) -> float:
    """Env steps at which the success rate first reaches `level`, once it rests on enough episodes."""
    hit = np.flatnonzero((curve["success_rate"] >= level) & (curve["episodes"] >= min_episodes))
    return float(curve["timesteps"][hit[0]]) if len(hit) else float("nan")


def on_grid(curves: Sequence[dict], steps: float, points: int = 120) -> tuple[np.ndarray, np.ndarray]:
    """Success rates of several runs on one grid of env steps 0..steps: (grid, (runs, points))."""
    grid = np.linspace(0, steps, points)
    return grid, np.stack([np.interp(grid, c["timesteps"], c["success_rate"]) for c in curves])


def per_seed(values: Sequence[float], width: int = 6) -> str:
    """`mean v0/v1/...` as percentages: a table cell of one figure over seeds."""
    return f"{np.mean(values):{width}.0%} " + "/".join(f"{v:.0%}" for v in values)


def seeds_cell(values: Sequence[float]) -> str:
    """`mean (v0/v1/...)` as percentages: a report's cell of one figure over seeds; "-" for none."""
    return f"{np.mean(values):.0%} ({'/'.join(f'{v:.0%}' for v in values)})" if len(values) else "-"


def reach_cell(reach: Sequence[float]) -> str:
    """first_reach over seeds: `120k / never / 80k`."""
    return " / ".join("never" if np.isnan(r) else f"{r / 1000:.0f}k" for r in reach)


def final_weights(progress: Path) -> dict[str, float] | None:
    """A BiPaRS run's z_phi at its last update, from its progress.csv: the mean and spread over that
    rollout's states (None before its first update)."""
    with open(progress, newline="") as stream:
        rows = [r for r in csv.DictReader(stream) if r.get("bipars/z_mean")]
    if not rows:
        return None
    return {"z_mean": float(rows[-1]["bipars/z_mean"]), "z_std": float(rows[-1]["bipars/z_std"])}


def weights_cell(weights: Sequence[dict]) -> str:
    """Each seed's final_weights, as the reports print them."""
    return ", ".join(f"{w['z_mean']:.2f} ± {w['z_std']:.2f}" for w in weights)
