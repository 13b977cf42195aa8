"""Why the maze presets are what they are: PPO on maze:medium with the TDRP reward (step 25,
paper form), one seed each, 150k steps: the paper's Table 3 PPO against the maze preset, and the
maze preset's lambda * d(s_0) at 0.25, 0.5 and 1.0."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.fit import FitConfig, fit_encoder
from tdrp_cli.goals import make_goals
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.rl.callbacks import read_curve
from tdrp_cli.rl.presets import MAZE, PAPER
from tdrp_cli.rl.train import TrainConfig, train

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "bench" / "out" / "presets"


def success_at(curve: dict, step: int) -> float:
    index = min(int(np.searchsorted(curve["timesteps"], step)), len(curve["timesteps"]) - 1)
    return float(curve["success_rate"][index])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    data = load_dataset(ROOT / "datasets" / "maze-medium-expert.mcap")
    encoder = fit_encoder(data, FitConfig(method="tdrp", step=25, epochs=20, val_frac=0.0)).encoder
    goals = make_goals(encoder, data)
    arms = [
        ("paper PPO (Table 3), shaping 0.5", PAPER, 0.5),
        ("maze PPO, shaping 0.25", MAZE, 0.25),
        ("maze PPO, shaping 0.5", MAZE, 0.5),
        ("maze PPO, shaping 1.0", MAZE, 1.0),
    ]
    print(f"maze:medium, TDRP reward (step 25), seed {args.seed}, {args.steps:,} steps; shaping = lambda * d(s_0)")
    print(f"{'arm':36s}{'@50k':>8s}{'@100k':>8s}{'@end':>8s}{'steps/s':>10s}")
    for name, ppo, shaping in arms:
        model = RewardModel(encoder, torch.from_numpy(goals.centres), shaping / goals.start_distance, "paper")
        run = OUT / name.replace(" ", "-").replace(",", "").replace("(", "").replace(")", "").lower()
        summary = train(
            TrainConfig(
                env="maze:medium",
                run_dir=run,
                ppo=ppo,
                preset="bench",
                timesteps=args.steps,
                seed=args.seed,
                checkpoint_every=args.steps,
            ),
            reward=model,
        )
        curve = read_curve(run / "curve.csv")

        print(
            f"{name:36s}{success_at(curve, 50_000):8.0%}{success_at(curve, 100_000):8.0%}{summary.success_rate:8.0%}"
            f"{summary.timesteps / summary.seconds:10,.0f}"
        )


if __name__ == "__main__":
    main()
