"""`tdrp train ENV -o RUN_DIR [--algo ppo|sac] [--reward-model reward.pt] [--shaping bipars]`: a
learner with or without the shaped reward, or with BiPaRS's learned weight on a shaping (PPO).

The learner's settings (`--lr`, `--n-steps`, ...) are not written here: each is a field of the
preset (tdrp_cli.rl.presets), which carries its flag and help, and this module adds one option per
field to the command's signature.
"""

from __future__ import annotations

import inspect
import sys
from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import JsonOpt, deferred_progress, drop_hint, parse_sizes, print_json
from tdrp_cli.interrupt import exit_code
from tdrp_cli.rl.demos import DEFAULT_DEMO_RATIO
from tdrp_cli.rl.presets import settings

LEARNER_SETTINGS = settings()
# each online option's parameter of the command
ONLINE_PARAMETERS = {"method": "online_method", "data": "online_data", "drop_nonfinite": "drop_nonfinite"}
BIPARS_PARAMETERS = {"f": "bipars_f", "lr": "bipars_lr"}  # each --bipars-* option's parameter


def _train(
    ctx: typer.Context,
    env: Annotated[str, typer.Argument(help="Env spec, e.g. maze:medium or robosuite:Door.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Run directory (created).")],
    reward_model: Annotated[Path | None, typer.Option(help="Reward model from `tdrp shape`.")] = None,
    timesteps: Annotated[int, typer.Option(help="Env steps in total.")] = 300_000,
    seed: Annotated[int, typer.Option(help="Seed of the learner and of the envs.")] = 0,
    algo: Annotated[
        str, typer.Option(help="ppo (the paper) or sac (the authors' code), from stable-baselines3.")
    ] = "ppo",
    preset: Annotated[
        str | None,
        typer.Option(help="PPO: paper (Table 3) or maze; SAC: sb3 or robosuite (its benchmark); default by env."),
    ] = None,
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
    drop_nonfinite: Annotated[
        bool,
        typer.Option(
            "--drop-nonfinite",
            help="Leave out the --online-data episodes holding NaN or inf (a warning counts them) instead of "
            "refusing the data.",
        ),
    ] = False,
    shaping: Annotated[
        str,
        typer.Option(
            help="fixed: the --reward-model's shaping as it is (none without one); bipars: BiPaRS (Hu et al. "
            "2020), r + z_phi(s) * f with the weight z_phi learned for the true return (PPO only)."
        ),
    ] = "fixed",
    bipars_f: Annotated[
        str | None,
        typer.Option(
            help="--shaping bipars: the shaping f. euclid: minus the raw Euclidean distance to the nearest goal "
            "state (of --goals, or of --reward-model); model: the --reward-model's shaping term. [default: euclid]",
            show_default=False,
        ),
    ] = None,
    goals: Annotated[
        Path | None,
        typer.Option(
            help="Goals file from `tdrp goals`: its raw goal states, for --bipars-f euclid.", show_default=False
        ),
    ] = None,
    bipars_lr: Annotated[
        float | None,
        typer.Option(help="--shaping bipars: Adam's learning rate on z_phi (one step a rollout). [default: 0.001]"),
    ] = None,
    demos: Annotated[
        list[Path] | None,
        typer.Option(
            help="SAC: logged episodes of this env (e.g. `collect --policy expert`), repeatable; a share of every "
            "batch is drawn from them (RLPD's symmetric sampling), their raw rewards as recorded, shaped as the "
            "policy's.",
            show_default=False,
        ),
    ] = None,
    demo_ratio: Annotated[
        float | None,
        typer.Option(
            help=f"--demos: the share of each batch drawn from them. [default: {DEFAULT_DEMO_RATIO}]",
            show_default=False,
        ),
    ] = None,
    init_policy: Annotated[Path | None, typer.Option(help="Start from this policy (skill chaining).")] = None,
    checkpoint_every: Annotated[int, typer.Option(help="Env steps between checkpoints.")] = 50_000,
    vec_env: Annotated[str, typer.Option(help="subproc (SubprocVecEnv), dummy (one process) or auto.")] = "auto",
    resume: Annotated[bool, typer.Option(help="Continue the run in RUN_DIR from its newest checkpoint.")] = False,
    json_out: JsonOpt = False,
    **learner: object,
) -> None:
    """PPO or SAC (stable-baselines3) with the shaped reward: in a VecEnv wrapper for PPO, on each
    sampled batch of the replay buffer for SAC."""
    from tdrp_cli.envs import parse_env_spec
    from tdrp_cli.rl.config import TrainConfig, resume_config
    from tdrp_cli.rl.presets import preset_for

    online_options = {
        k: v
        for k, v in (
            ("method", online_method),
            ("data", [str(p) for p in online_data or []] or None),
            ("drop_nonfinite", drop_nonfinite or None),
        )
        if v is not None
    }
    bipars_options = {k: v for k, v in (("f", bipars_f), ("lr", bipars_lr)) if v is not None}
    settings = {key: learner.get(key) for key, *_ in LEARNER_SETTINGS}
    for key, flag, kind, _ in LEARNER_SETTINGS:
        if kind is tuple and settings[key] is not None:
            settings[key] = parse_sizes(settings[key], flag)
    fields = {
        "env": env,
        "reward_model": reward_model,
        "timesteps": timesteps,
        "seed": seed,
        "init_policy": init_policy,
        "online": online,
        "checkpoint_every": checkpoint_every,
        "vec_env": vec_env,
        "shaping": shaping,
        "goals": goals,
        "demos": tuple(demos or ()),
        "demo_ratio": demo_ratio,
    }
    if resume:  # the run's own config.json, and what the command line gives again (checked against it)
        given = {name for name in ctx.params if _given(ctx, name)}
        given_options = {k: v for k, v in online_options.items() if ONLINE_PARAMETERS[k] in given}
        given_bipars = {k: v for k, v in bipars_options.items() if BIPARS_PARAMETERS[k] in given}
        config = resume_config(
            output,
            **{k: v for k, v in {"algo": algo, "preset": preset, **fields}.items() if k in given},
            **({"online_options": given_options} if given_options else {}),
            **({"bipars_options": given_bipars} if given_bipars else {}),
            learner={k: v for k, v in settings.items() if k in given},
        )
    else:
        name, base = preset_for(parse_env_spec(env), preset, algo)
        learner_preset = base.with_overrides(**settings)
        config = TrainConfig(
            run_dir=output,
            learner=learner_preset,
            preset=name,
            online_options=online_options,
            bipars_options=bipars_options,
            **fields,
        )
    bar, task, on_start = deferred_progress("train", config.timesteps, success="", returns="")

    def on_progress(p) -> None:  # a tdrp_cli.rl.callbacks.TrainProgress
        bar.update(
            task,
            completed=p.timesteps,
            success=f"success {p.success_rate:.0%}",
            returns=f"return raw {p.raw_return:.2f} shaped {p.shaped_return:.2f}",
        )

    # torch and stable-baselines3 load only now, once the options are checked: a bad one fails in a second
    from tdrp_cli.rl.train import train

    try:
        with drop_hint():
            summary = train(config, on_progress, on_start)
            _check_diverged(summary)
    finally:
        bar.stop()
    _report(summary, json_out)


def _given(ctx: typer.Context, name: str) -> bool:
    """Whether the command line gave this option (not its default)."""
    source = ctx.get_parameter_source(name)
    return source is not None and source.name not in ("DEFAULT", "DEFAULT_MAP")


def _check_diverged(summary) -> None:
    """A run whose policy went NaN is a failure: one line (the progress bar goes with it)."""
    if summary.diverged_at is not None:
        from tdrp_cli.errors import TrainingError

        kept = f"; best.zip keeps its best policy ({summary.best_success_rate:.0%})" if summary.best_policy else ""
        raise TrainingError(
            f"{summary.run_dir}: the policy's weights became non-finite (NaN or inf) at {summary.diverged_at} env "
            f"steps; curve.csv and summary.json keep the run up to there{kept}"
        )


def _report(summary, json_out: bool) -> None:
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
        "stopped_by": summary.stopped_by,
        "checkpoint": str(summary.checkpoint) if summary.checkpoint else None,
        "best_policy": str(summary.best_policy) if summary.best_policy else None,
        "best_success_rate": summary.best_success_rate,
        "best_at": summary.best_at,
    }
    if json_out:
        print_json(result)
    else:
        typer.echo(
            (f"interrupted by {summary.stopped_by}: " if summary.interrupted else "") + f"{summary.timesteps} steps, "
            f"{summary.episodes} episodes, success {summary.success_rate:.1%} (last 100), raw return "
            f"{summary.raw_return:.3f}, shaped {summary.shaped_return:.3f} -> {summary.run_dir} "
            f"({summary.seconds:.0f} s, {result['steps_per_second']:.0f} steps/s)"
            + (
                f"; best {summary.best_success_rate:.0%} at {summary.best_at} steps -> {summary.best_policy}"
                if summary.best_policy
                else ""
            )
            + (f"; kept the checkpoint {summary.checkpoint} (--resume continues from it)" if summary.checkpoint else "")
        )
    if summary.interrupted:
        sys.exit(exit_code())


def _with_learner_options(command):
    """`command` with one keyword option per learner setting, after its own options."""
    signature = inspect.signature(command, eval_str=True)
    own = [p for p in signature.parameters.values() if p.kind is not inspect.Parameter.VAR_KEYWORD]
    extra = [
        inspect.Parameter(
            key,
            inspect.Parameter.KEYWORD_ONLY,
            default=None,
            annotation=Annotated[
                (str if kind is tuple else kind) | None, typer.Option(flag, help=help_text, show_default=False)
            ],
        )
        for key, flag, kind, help_text in LEARNER_SETTINGS
    ]
    keyword_only = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own]

    def train_command(**values) -> None:
        command(**values)

    train_command.__doc__ = command.__doc__
    train_command.__signature__ = signature.replace(parameters=[*keyword_only, *extra])
    train_command.__annotations__ = {p.name: p.annotation for p in [*keyword_only, *extra]}
    return train_command


train_command = _with_learner_options(_train)
