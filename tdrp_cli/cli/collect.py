"""`tdrp collect ENV -o OUT`: record rollouts to MCAP."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import ForceOpt, JsonOpt, deferred_progress, print_json
from tdrp_cli.envs import SPEC_HELP
from tdrp_cli.interrupt import exit_code


def collect_command(
    env: Annotated[str, typer.Argument(help=f"Env spec. {SPEC_HELP}", show_default=False)],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Output .mcap file (a directory with --num-envs > 1).")
    ],
    policy: Annotated[str, typer.Option(help="random, expert, or a stable-baselines3 (PPO or SAC) .zip.")] = "random",
    episodes: Annotated[int, typer.Option(help="Episodes to record.")] = 10,
    num_envs: Annotated[int, typer.Option(help="Worker processes, one shard each.")] = 1,
    seed: Annotated[int, typer.Option(help="Base seed; episode i is seeded from (seed, i).")] = 0,
    max_steps: Annotated[int | None, typer.Option(help="Episode time limit (default: the env's).")] = None,
    action_noise: Annotated[
        float,
        typer.Option(
            help="Gaussian noise on the policy's actions (std, in half-widths of the action bounds), so "
            "demos deviate and recover and the data covers states beside the expert's path."
        ),
    ] = 0.0,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Record rollouts (random, scripted expert, or a trained policy) to MCAP shards."""
    from tdrp_cli.collect import CollectConfig, EpisodeDone, collect

    config = CollectConfig(
        env=env,
        output=output,
        policy=policy,
        episodes=episodes,
        seed=seed,
        max_steps=max_steps,
        num_envs=num_envs,
        force=force,
        action_noise=action_noise,
    )
    steps = successes = done = 0
    bar, task, on_start = deferred_progress("collect", episodes, rate="", success="")

    def on_episode(event: EpisodeDone) -> None:
        nonlocal steps, successes, done
        steps, successes, done = steps + event.length, successes + event.success, done + 1
        elapsed = bar.tasks[0].elapsed or 1e-9
        bar.update(task, advance=1, rate=f"{steps / elapsed:,.0f} steps/s", success=f"success {successes / done:.0%}")

    try:
        summary = collect(config, on_episode, on_start)
    finally:
        bar.stop()
    target = summary.shards[0] if len(summary.shards) == 1 else config.output
    if json_out:
        print_json(
            {
                "episodes": summary.episodes,
                "steps": summary.steps,
                "success_rate": summary.success_rate,
                "mean_length": summary.mean_length,
                "mean_return": summary.mean_return,
                "seconds": round(summary.seconds, 3),
                "output": str(target),
                "shards": [str(p) for p in summary.shards],
                "interrupted": summary.interrupted,
            }
        )
    else:
        typer.echo(
            f"{'interrupted: ' if summary.interrupted else ''}recorded {summary.episodes} episodes, "
            f"{summary.steps} steps, success {summary.success_rate:.1%}, mean length {summary.mean_length:.1f}, "
            f"mean return {summary.mean_return:.3f} -> {target} ({summary.seconds:.1f} s)"
        )
    if summary.interrupted:
        sys.exit(exit_code())
