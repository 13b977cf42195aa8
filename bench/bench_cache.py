"""What the benchmarks make once and reuse: datasets and PPO runs, keyed by their path.

A run counts as done when it wrote summary.json; a directory without one is an interrupted run
and starts again, so a benchmark killed half-way resumes where it stopped.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from tdrp_cli.collect import CollectConfig, collect
from tdrp_cli.rl.callbacks import read_curve
from tdrp_cli.rl.train import TrainConfig, train


def collected(config: CollectConfig) -> Path:
    """`config.output`, collected first unless it is there."""
    if not config.output.exists():
        config.output.parent.mkdir(parents=True, exist_ok=True)
        collect(config)
    return config.output


def trained(config: TrainConfig, reward=None) -> Path:
    """`config.run_dir` after a finished run, training it first unless one is there."""
    run_dir = config.run_dir
    if not (run_dir / "summary.json").exists():
        if run_dir.exists():
            shutil.rmtree(run_dir)
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        train(config, reward=reward)
    return run_dir


def curve_and_seconds(run_dir: Path) -> tuple[dict, float]:
    """A finished run's learning curve (curve.csv columns) and its training wall time."""
    return read_curve(run_dir / "curve.csv"), json.loads((run_dir / "summary.json").read_text())["seconds"]
