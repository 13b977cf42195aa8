"""`tdrp train ENV -o RUN_DIR [--reward-model reward.pt]`: PPO with or without the shaped reward."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import INTERRUPTED, JsonOpt, deferred_progress, parse_sizes, print_json


def train_command(
    env: Annotated[str, typer.Argument(help="Env spec, e.g. maze:medium or robosuite:Door.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Run directory (created).")],
    reward_model: Annotated[Path | None, typer.Option(help="Reward model from `tdrp shape`.")] = None,
    timesteps: Annotated[int, typer.Option(help="Env steps in total.")] = 300_000,
    seed: Annotated[int, typer.Option(help="Seed of PPO and of the envs.")] = 0,
    preset: Annotated[str | None, typer.Option(help="PPO preset: paper (Table 3) or maze; default by env.")] = None,
    num_envs: Annotated[int | None, typer.Option(help="Parallel envs (SubprocVecEnv).")] = None,
    n_steps: Annotated[int | None, typer.Option(help="Rollout steps per env.")] = None,
    lr: Annotated[float | None, typer.Option(help="Learning rate.")] = None,
    gamma: Annotated[float | None, typer.Option(help="Discount.")] = None,
    gae_lambda: Annotated[float | None, typer.Option(help="GAE lambda.")] = None,
    ent_coef: Annotated[float | None, typer.Option(help="Entropy coefficient.")] = None,
    vf_coef: Annotated[float | None, typer.Option(help="Value-loss coefficient.")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Minibatch size.")] = None,
    n_epochs: Annotated[int | None, typer.Option(help="Epochs per update.")] = None,
    clip_range: Annotated[float | None, typer.Option(help="PPO clip range.")] = None,
    net_arch: Annotated[str | None, typer.Option(help="Policy and value MLP sizes, e.g. 256,128,64.")] = None,
    online: Annotated[
        bool, typer.Option(help="Keep training the encoder on the policy's episodes (Algorithm 1).")
    ] = False,
    online_method: Annotated[
        str | None, typer.Option(help="Objective of the online updates: tdrp (Algorithm 1) or qrl.", show_default=False)
    ] = None,
    online_data: Annotated[
        list[Path] | None,
        typer.Option(
            help="Logged episodes the online encoder trains on beside the policy's (repeatable).", show_default=False
        ),
    ] = None,
    init_policy: Annotated[Path | None, typer.Option(help="Start from this policy (skill chaining).")] = None,
    checkpoint_every: Annotated[int, typer.Option(help="Env steps between checkpoints.")] = 50_000,
    vec_env: Annotated[str, typer.Option(help="subproc (SubprocVecEnv), dummy (one process) or auto.")] = "auto",
    resume: Annotated[bool, typer.Option(help="Continue the run in RUN_DIR from its newest checkpoint.")] = False,
    json_out: JsonOpt = False,
) -> None:
    """PPO (stable-baselines3), with the shaped reward applied in a VecEnv wrapper."""
    from tdrp_cli.envs import parse_env_spec
    from tdrp_cli.rl.callbacks import TrainProgress
    from tdrp_cli.rl.presets import preset_for
    from tdrp_cli.rl.train import TrainConfig, train

    name, base = preset_for(parse_env_spec(env), preset)
    ppo = base.with_overrides(
        num_envs=num_envs,
        n_steps=n_steps,
        learning_rate=lr,
        gamma=gamma,
        gae_lambda=gae_lambda,
        ent_coef=ent_coef,
        vf_coef=vf_coef,
        batch_size=batch_size,
        n_epochs=n_epochs,
        clip_range=clip_range,
        net_arch=parse_sizes(net_arch, "--net-arch") if net_arch else None,
    )
    config = TrainConfig(
        env=env,
        run_dir=output,
        ppo=ppo,
        preset=name,
        timesteps=timesteps,
        seed=seed,
        reward_model=reward_model,
        init_policy=init_policy,
        online=online,
        online_options={
            k: v
            for k, v in (("method", online_method), ("data", [str(p) for p in online_data or []] or None))
            if v is not None
        },
        checkpoint_every=checkpoint_every,
        resume=resume,
        vec_env=vec_env,
    )
    bar, task, on_start = deferred_progress("train", timesteps, success="", returns="")

    def on_progress(p: TrainProgress) -> None:
        bar.update(
            task,
            completed=p.timesteps,
            success=f"success {p.success_rate:.0%}",
            returns=f"return raw {p.raw_return:.2f} shaped {p.shaped_return:.2f}",
        )

    try:
        summary = train(config, on_progress, on_start)
    finally:
        bar.stop()
    result = {
        "run_dir": str(summary.run_dir),
        "policy": str(summary.policy),
        "timesteps": summary.timesteps,
        "episodes": summary.episodes,
        "success_rate": summary.success_rate,
        "raw_return": summary.raw_return,
        "shaped_return": summary.shaped_return,
        "seconds": round(summary.seconds, 2),
        "steps_per_second": round(summary.timesteps / max(summary.seconds, 1e-9), 1),
        "interrupted": summary.interrupted,
        "best_policy": str(summary.best_policy) if summary.best_policy else None,
        "best_success_rate": summary.best_success_rate,
        "best_at": summary.best_at,
    }
    if json_out:
        print_json(result)
    else:
        typer.echo(
            f"{'interrupted: ' if summary.interrupted else ''}{summary.timesteps} steps, "
            f"{summary.episodes} episodes, success {summary.success_rate:.1%} (last 100), raw return "
            f"{summary.raw_return:.3f}, shaped {summary.shaped_return:.3f} -> {summary.run_dir} "
            f"({summary.seconds:.0f} s, {result['steps_per_second']:.0f} steps/s)"
            + (
                f"; best {summary.best_success_rate:.0%} at {summary.best_at} steps -> {summary.best_policy}"
                if summary.best_policy
                else ""
            )
        )
    if summary.interrupted:
        sys.exit(INTERRUPTED)
