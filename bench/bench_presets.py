"""Why the maze presets are what they are, in two parts (`python -m bench.bench_presets`; runs cached
by bench.lib.cache, the figure in the cache root's presets/):

- `medium`: PPO on maze:medium with the TDRP reward (step 25, paper form), one seed each, 150k
  steps: the paper's Table 3 PPO against the maze preset, and the maze preset's lambda * d(s_0)
  at 0.25, 0.5 and 1.0;
- `detour`: PPO on maze:detour shaped by the true shortest-path distance, which has no false
  minimum, so a seed that fails there fails for PPO's reasons, not the distance's: the maze preset
  against a longer discount, longer rollouts and a smaller learning rate, 3 seeds x 300k steps.
  Prints success at 100k, the best and the final success, and the best success's step: a seed
  that reached 100% and ended at 0% unlearned.
"""

from __future__ import annotations

import argparse

from bench.lib.cache import ROOT, cache_root, curve_and_seconds, fitted, trained
from bench.lib.curves import at, peak, per_seed
from bench.lib.rewards import true_distance
from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.fit import FitConfig
from tdrp_cli.envs.maze import MazeLayout
from tdrp_cli.goals import make_goals
from tdrp_cli.reward.model import RewardModel
from tdrp_cli.reward.presets import start_scaled_lambda
from tdrp_cli.rl.presets import MAZE, PAPER, PPOPreset

OUT = cache_root() / "presets"  # the figure; the runs: bench.lib.cache
DETOUR_VARIANTS = {
    "maze preset": {},
    "gamma 0.995": {"gamma": 0.995},
    "gamma 0.999": {"gamma": 0.999},
    "n_steps 256": {"n_steps": 256},
    "lr 1e-4": {"learning_rate": 1e-4},
}


def cached_run(prefix: str, env: str, ppo: PPOPreset, steps: int, seed: int, reward) -> dict:
    """The run's learning curve (with its wall time), training it first unless it is done."""
    run = trained(
        cache_root(),
        prefix,
        reward,
        env=env,
        learner=ppo,
        preset="bench",
        timesteps=steps,
        seed=seed,
        checkpoint_every=steps,
    )
    curve, seconds = curve_and_seconds(run)
    return curve | {"seconds": seconds}


def medium(steps: int, seed: int) -> None:
    data = load_dataset(ROOT / "datasets" / "maze-medium-expert.mcap")
    config = FitConfig(method="tdrp", step=25, epochs=20, val_frac=0.0)
    encoder = fitted(cache_root(), "presets-medium-tdrp", data, config)[0]
    goals = make_goals(encoder, data)
    arms = [
        ("paper PPO (Table 3), shaping 0.5", PAPER, 0.5),
        ("maze PPO, shaping 0.25", MAZE, 0.25),
        ("maze PPO, shaping 0.5", MAZE, 0.5),
        ("maze PPO, shaping 1.0", MAZE, 1.0),
    ]
    print(f"maze:medium, TDRP reward (step 25), seed {seed}, {steps:,} steps; shaping = lambda * d(s_0)")
    print(f"{'arm':36s}{'@50k':>8s}{'@100k':>8s}{'@end':>8s}{'steps/s':>10s}")
    for name, ppo, shaping in arms:
        lam = start_scaled_lambda(goals.start_distance, shaping)
        model = RewardModel.from_goals(encoder, goals, lam=lam, form="paper", env_spec="maze:medium")
        prefix = f"presets-medium-{'paper' if ppo is PAPER else 'maze'}-shaping{shaping}-seed{seed}"
        curve = cached_run(prefix, "maze:medium", ppo, steps, seed, model)
        print(
            f"{name:36s}{at(curve, 50_000):8.0%}{at(curve, 100_000):8.0%}"
            f"{curve['success_rate'][-1]:8.0%}{curve['timesteps'][-1] / curve['seconds']:10,.0f}",
            flush=True,
        )


def detour(steps: int, seeds: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(DETOUR_VARIANTS), figsize=(3.2 * len(DETOUR_VARIANTS), 3), sharey=True)
    layout = MazeLayout.load("detour")
    truth = true_distance(layout, 8, "maze:detour")
    print(f"\nmaze:detour, true shortest-path reward (paper form, 0.5), seeds 0..{seeds - 1}, {steps:,} steps")
    print(f"{'PPO':16s}{'@100k':>18s}{'best':>18s}{'final':>18s}   best at (steps)")
    for ax, (name, overrides) in zip(axes, DETOUR_VARIANTS.items(), strict=True):
        ppo = MAZE.with_overrides(**overrides)
        tag = name.replace(" ", "-")
        curves = [
            cached_run(f"presets-detour-{tag}-seed{s}", "maze:detour", ppo, steps, s, truth) for s in range(seeds)
        ]
        peaks, best_at = zip(*(peak(c) for c in curves), strict=True)

        def cell(values: list[float]) -> str:
            return per_seed(values, width=4)

        print(
            f"{name:16s}{cell([at(c, 100_000) for c in curves]):>18s}{cell(list(peaks)):>18s}"
            f"{cell([float(c['success_rate'][-1]) for c in curves]):>18s}   "
            + " / ".join(f"{b // 1000}k" for b in best_at),
            flush=True,
        )
        for seed, curve in enumerate(curves):
            ax.plot(curve["timesteps"], curve["success_rate"], label=f"seed {seed}")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("env steps")
    axes[0].set_ylabel("success (last 100 episodes)")
    axes[0].legend(fontsize=7)
    fig.suptitle("maze:detour, PPO shaped by the true shortest-path distance", fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT / "detour-unlearning.png", dpi=120)
    print(f"wrote {OUT / 'detour-unlearning.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_presets", description=__doc__)
    parser.add_argument("--parts", default="medium,detour")
    parser.add_argument("--steps", type=int, default=None, help="Default 150k (medium), 300k (detour).")
    parser.add_argument("--seed", type=int, default=0, help="The medium part's seed.")
    parser.add_argument("--seeds", type=int, default=3, help="The detour part's seeds.")
    args = parser.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    parts = args.parts.split(",")
    if "medium" in parts:
        medium(args.steps or 150_000, args.seed)
    if "detour" in parts:
        detour(args.steps or 300_000, args.seeds)


if __name__ == "__main__":
    main()
