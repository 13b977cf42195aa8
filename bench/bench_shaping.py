"""Shaping comparison on a maze (fixed start, sparse reward; `--maze medium|detour`), several seeds, in
one run: raw PPO; Euclidean shaping (identity encoder, same formula); the paper's TDRP reward, paper
and potential forms; the stitched shortest-path encoder (`--method qrl`), also fitted with random-
action episodes added (`qrl-mixed`), and either trained online beside PPO (`-online`: `train
--online --online-method qrl` on the same logged data and the policy's own episodes); and a
reference arm shaped with the maze's true shortest-path distance; and SAC (SB3's defaults) with the
raw reward, the qrl reward and the true distance (`sac-*`, run only when named in --arms), and
PPO with bounded actions (`train --squash`) on the same three rewards (`*-squash`). Encoders are
fitted on the shipped random-start expert data of that maze (with `--distractors N`: the same protocol collected on
`maze:<maze>?distractors=N`, as bench.bench_distance does). Prints success at 50k/100k/300k steps, the
best success of the run (what `train` keeps as its best policy) and the steps to first reach 80%, writes a
PNG of success against steps, and times `train` with the reward model against without (same steps,
same dynamics: lambda = 0).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.lib.cache import ROOT, cache_root, collected, curve_and_seconds, fitted, trained  # noqa: E402
from bench.lib.curves import at, best, first_reach, on_grid, per_seed, reach_cell  # noqa: E402
from bench.lib.rewards import reward_model, true_distance  # noqa: E402
from tdrp_cli.data.reader import load_dataset  # noqa: E402
from tdrp_cli.encoder.fit import FitConfig, fit_encoder  # noqa: E402
from tdrp_cli.encoder.model import Encoder, EncoderConfig  # noqa: E402
from tdrp_cli.envs.maze import MazeLayout  # noqa: E402
from tdrp_cli.reward.model import RewardModel  # noqa: E402
from tdrp_cli.rl.presets import MAZE, SAC_DEFAULT  # noqa: E402
from tdrp_cli.rl.train import TrainConfig, train  # noqa: E402

OUT = cache_root() / "shaping"  # the figure and the overhead runs; datasets, encoders and runs: bench.lib.cache


@dataclass
class Arm:
    name: str  # the printed label
    reward: object | None
    online: dict = field(default_factory=dict)  # train --online options (empty: offline reward)
    key: str = ""  # its name in ARMS: the readable prefix of its runs' cache names
    algo: str = "ppo"  # the learner: ppo (the maze preset) or sac (SB3's defaults)
    squash: bool = False  # PPO with bounded actions (train --squash)


def identity_encoder(data) -> Encoder:
    encoder = Encoder(EncoderConfig(data.obs.shape[1], kind="identity"))
    states = np.concatenate([data.obs, data.final_obs])
    encoder.set_normaliser(states.mean(0), states.std(0))
    return encoder


ARMS = (
    "raw",
    "euclidean",
    "tdrp",
    "tdrp-potential",
    "qrl",
    "qrl-potential",
    "qrl-mixed",
    "qrl-online",
    "qrl-mixed-online",
    "true",
    "sac-raw",
    "sac-qrl",
    "sac-true",
    "raw-squash",
    "qrl-squash",
    "true-squash",
)
# SAC's arms run by name only: a maze SAC run is about 50 env steps/s against PPO's 2,400 (one
# gradient step per env step), so 300k steps are 1.5 hours a run, and the default set stays PPO's
SAC_ARMS = tuple(name for name in ARMS if name.startswith("sac-"))


def learners_of(chosen: list[str]) -> str:
    """The learners and presets the chosen arms train with, as the report's header says them."""
    sac = sum(name in SAC_ARMS for name in chosen)
    parts = ["PPO preset maze"] * (sac < len(chosen)) + ["SAC preset sb3 (SB3's defaults)"] * (sac > 0)
    return ", ".join(parts)


def env_spec(maze: str, distractors: int) -> str:
    return f"maze:{maze}" + (f"?distractors={distractors}" if distractors else "")


def tag_of(maze: str, distractors: int) -> str:
    return maze + (f"-d{distractors}" if distractors else "")


def random_episodes(maze: str, distractors: int = 0) -> Path:
    """200 random-action episodes of 100 steps from random starts: data off the experts' paths."""
    spec = f"{env_spec(maze, distractors)}{'&' if distractors else '?'}start=random&max_steps=100"
    return collected(cache_root(), f"{tag_of(maze, distractors)}-random", spec, "random", 200, 5000)


def expert_episodes(maze: str, distractors: int = 0) -> Path:
    """The shipped random-start expert data; with distractors, the same protocol collected here."""
    if not distractors:
        return ROOT / "datasets" / f"maze-{maze}-expert.mcap"
    spec = f"{env_spec(maze, distractors)}&start=random"
    return collected(cache_root(), f"{tag_of(maze, distractors)}-expert", spec, "expert", 200, 0)


def arms(maze: str, step: int, chosen: list[str], distractors: int = 0) -> list[Arm]:
    env = env_spec(maze, distractors)
    expert = expert_episodes(maze, distractors)
    data = load_dataset(expert)
    layout = MazeLayout.load(maze)
    tag = tag_of(maze, distractors)

    def encoder(method: str) -> Encoder:  # cached by its FitConfig and data
        return fitted(cache_root(), f"{tag}-{method}", data, FitConfig(method=method, step=step, val_frac=0.0))[0]

    mixed: dict[str, RewardModel] = {}

    def mixed_reward() -> RewardModel:
        if not mixed:
            both = load_dataset([expert, random_episodes(maze, distractors)])
            config = FitConfig(method="qrl", step=step, val_frac=0.0)
            encoder = fitted(cache_root(), f"{tag}-qrl-mixed", both, config)[0]
            mixed["model"] = reward_model(encoder, data, "paper", env)
        return mixed["model"]

    makers = {
        "raw": lambda: Arm("raw PPO", None),
        "euclidean": lambda: Arm("Euclidean (identity)", reward_model(identity_encoder(data), data, "paper", env)),
        "tdrp": lambda: Arm(f"TDRP step {step}, paper form", reward_model(encoder("tdrp"), data, "paper", env)),
        "tdrp-potential": lambda: Arm(
            f"TDRP step {step}, potential form", reward_model(encoder("tdrp"), data, "potential", env)
        ),
        "qrl": lambda: Arm(f"QRL step {step}, paper form", reward_model(encoder("qrl"), data, "paper", env)),
        "qrl-mixed": lambda: Arm(f"QRL step {step}, expert + random data", mixed_reward()),
        "qrl-online": lambda: Arm(
            f"QRL step {step}, online",
            reward_model(encoder("qrl"), data, "paper", env),
            {"method": "qrl", "data": [str(expert)]},
        ),
        "qrl-mixed-online": lambda: Arm(
            f"QRL step {step}, mixed data, online",
            mixed_reward(),
            {"method": "qrl", "data": [str(expert), str(random_episodes(maze, distractors))]},
        ),
        "qrl-potential": lambda: Arm(
            f"QRL step {step}, potential form", reward_model(encoder("qrl"), data, "potential", env)
        ),
        "true": lambda: Arm("true shortest path", true_distance(layout, data.obs.shape[1], env)),
        # SAC: does an off-policy learner keep every seed where PPO loses one?
        "sac-raw": lambda: Arm("SAC, raw", None, algo="sac"),
        "sac-qrl": lambda: Arm(f"SAC, QRL step {step}", reward_model(encoder("qrl"), data, "paper", env), algo="sac"),
        "sac-true": lambda: Arm("SAC, true shortest path", true_distance(layout, data.obs.shape[1], env), algo="sac"),
        # PPO with bounded actions: does the seed PPO loses come back once its actions cannot saturate?
        "raw-squash": lambda: Arm("raw PPO, squashed", None, squash=True),
        "qrl-squash": lambda: Arm(
            f"QRL step {step}, squashed PPO", reward_model(encoder("qrl"), data, "paper", env), squash=True
        ),
        "true-squash": lambda: Arm(
            "true shortest path, squashed PPO", true_distance(layout, data.obs.shape[1], env), squash=True
        ),
    }
    return [replace(makers[name](), key=name) for name in chosen]


def run(arm: Arm, env: str, seed: int, steps: int, maze_tag: str) -> tuple[dict, float]:
    """One run, cached by its configuration and reward: its learning curve and wall time."""
    learner, preset = (
        (MAZE.with_overrides(squash=arm.squash or None), "maze") if arm.algo == "ppo" else (SAC_DEFAULT, "sb3")
    )
    run_dir = trained(
        cache_root(), f"{maze_tag}-{arm.key}-seed{seed}", arm.reward, env=env, learner=learner, preset=preset,
        timesteps=steps, seed=seed, checkpoint_every=steps, online=bool(arm.online), online_options=arm.online,
    )  # fmt: skip
    return curve_and_seconds(run_dir)


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_shaping", description=__doc__)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--encoder-step", type=int, default=25)
    parser.add_argument("--maze", default="medium", help="medium or detour (a shipped dataset's layout).")
    parser.add_argument("--distractors", type=int, default=0, help="Noise dims appended to the observation.")
    parser.add_argument(
        "--arms",
        default=",".join(name for name in ARMS if name not in SAC_ARMS),
        help=f"Comma-separated subset of {', '.join(ARMS)} (default: all but {', '.join(SAC_ARMS)}).",
    )
    parser.add_argument("--skip-overhead", action="store_true", help="Skip the wall-time comparison.")
    args = parser.parse_args()
    env, maze_tag = env_spec(args.maze, args.distractors), tag_of(args.maze, args.distractors)
    OUT.mkdir(parents=True, exist_ok=True)
    marks = [m for m in (50_000, 100_000, 300_000) if m <= args.steps]
    chosen = args.arms.split(",")
    learners = learners_of(chosen)
    print(f"{env}, {learners}, {args.steps:,} steps, seeds 0..{args.seeds - 1}; success over the last 100 episodes")
    print(
        f"{'arm':34s}" + "".join(f"{'@' + str(m // 1000) + 'k':>16s}" for m in marks) + f"{'best':>16s}{'to 80%':>18s}"
    )
    fig, ax = plt.subplots(figsize=(7, 4.2))
    timing = {}
    for arm in arms(args.maze, args.encoder_step, chosen, args.distractors):
        curves, seconds = zip(*(run(arm, env, seed, args.steps, maze_tag) for seed in range(args.seeds)), strict=True)
        timing[arm.name] = float(np.mean(seconds))
        cells = [per_seed([at(c, m) for c in curves]) for m in marks] + [per_seed([best(c) for c in curves])]
        reach = reach_cell([first_reach(c) for c in curves])
        print(f"{arm.name:34s}" + "".join(f"{c:>16s}" for c in cells) + f"{reach:>18s}", flush=True)
        grid, ys = on_grid(curves, args.steps)
        ax.plot(grid, ys.mean(0), label=arm.name)
        ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.15)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (last 100 episodes)")
    ax.set_title(f"{env}: {learners}, shaped rewards\n({args.seeds} seeds; band: min to max)", fontsize=10)
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=8)
    fig.tight_layout()
    figure = OUT / f"success-{maze_tag}{'-sac' if set(chosen) <= set(SAC_ARMS) else ''}.png"
    fig.savefig(figure, dpi=130)
    print(f"wrote {figure}")
    if not args.skip_overhead:
        overhead(args.steps // 3)


def overhead(steps: int) -> None:
    """Wall time of the same run with a TDRP reward model at lambda = 0 (same dynamics as raw)."""
    data = load_dataset(ROOT / "datasets" / "maze-medium-expert.mcap")
    encoder = fit_encoder(data, FitConfig(method="tdrp", step=25, epochs=1, val_frac=0.0)).encoder
    silent = reward_model(encoder, data, "paper", "maze:medium", lam=0.0)
    times = {}
    for name, model in (("without", None), ("with", silent), ("without ", None), ("with ", silent)):
        run_dir = OUT / f"overhead-{name.strip()}-{time.time_ns()}"
        started = time.perf_counter()
        train(
            TrainConfig(
                env="maze:medium",
                run_dir=run_dir,
                learner=MAZE,
                preset="maze",
                timesteps=steps,
                seed=0,
                checkpoint_every=steps,
            ),
            reward=model,
        )
        times.setdefault(name.strip(), []).append(time.perf_counter() - started)
    without, with_model = min(times["without"]), min(times["with"])
    print(
        f"train wall time, {steps:,} steps, best of 2: without reward model {without:.1f} s, with (lambda 0) "
        f"{with_model:.1f} s, ratio {with_model / without:.3f}x (goal <= 1.10x)"
    )


if __name__ == "__main__":
    main()
