"""`tdrp evaluate ENV policy.zip --episodes N [--stochastic]`: success rate, mean raw return, mean length."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import JsonOpt, deferred_progress, print_json


def evaluate_command(
    env: Annotated[str, typer.Argument(help="Env spec.", show_default=False)],
    policy: Annotated[Path, typer.Argument(help="A stable-baselines3 zip (PPO or SAC).", show_default=False)],
    episodes: Annotated[int, typer.Option(help="Episodes to roll out.")] = 20,
    seed: Annotated[int, typer.Option(help="Episode i is seeded from (seed, i).")] = 10_000,
    reward_model: Annotated[
        Path | None,
        typer.Option(help="Also say where the episodes end in this reward model's distance (where a policy stalls)."),
    ] = None,
    stochastic: Annotated[
        bool,
        typer.Option(
            "--stochastic",
            help="Sample actions as training did (gSDE's noise redrawn at each rollout's start), seeded per "
            "episode, instead of the mean action: the policy training's success rate measured.",
        ),
    ] = False,
    json_out: JsonOpt = False,
) -> None:
    """Roll out a policy deterministically (or --stochastic); report success rate, mean raw return and length."""
    from tdrp_cli.eval.policy import evaluate_policy

    bar, task, on_start = deferred_progress("evaluate", episodes)

    try:
        result = evaluate_policy(
            env, policy, episodes, seed, lambda _: bar.advance(task), on_start, reward_model, stochastic
        )
    finally:
        bar.stop()
    if json_out:
        print_json(result.__dict__)
    else:
        acting = " (stochastic)" if result.stochastic else ""
        typer.echo(
            f"{result.episodes} episodes{acting}: success {result.success_rate:.1%}, mean return "
            f"{result.mean_return:.3f}, mean length {result.mean_length:.1f}"
            + (
                f"; distance to the goal set: start {result.start_distance:.3f}, end {result.final_distance:.3f}, "
                f"least {result.least_distance:.3f}"
                if result.start_distance is not None
                else ""
            )
            + (
                f"; failed episodes end at {result.failed_end_fraction:.0%} of their start distance"
                if result.failed_end_fraction is not None
                else ""
            )
        )
