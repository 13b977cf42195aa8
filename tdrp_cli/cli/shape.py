"""`tdrp shape enc.pt goals.pt -o reward.pt`, and `tdrp shape --explain reward.pt DATA...`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import ForceOpt, JsonOpt, check_new_output, print_json
from tdrp_cli.errors import OptionError


def shape_command(
    paths: Annotated[
        list[Path], typer.Argument(help="enc.pt goals.pt; with --explain: reward.pt DATA...", show_default=False)
    ],
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Reward model file to write.")] = None,
    lam: Annotated[float | None, typer.Option("--lambda", help="Shaping weight lambda.")] = None,
    preset: Annotated[
        str | None,
        typer.Option(
            help="Door, Wipe, NutAssemblySquare, TwoArmPegInHole (the "
            "paper's Table 2) or maze; default from the env spec."
        ),
    ] = None,
    form: Annotated[
        str,
        typer.Option(
            help="paper: r - lambda*d(s'); potential: r + gamma*Phi(s') - Phi(s); absorbing: the paper's, with "
            "an episode the env ends at a failure charged lambda*d(s')/(1-gamma) at its end."
        ),
    ] = "paper",
    gamma: Annotated[float, typer.Option(help="Discount of the potential and absorbing forms (the learner's).")] = 0.99,
    support: Annotated[
        list[Path] | None,
        typer.Option(
            help="Logged data (repeatable) whose states guard the distance: beyond their tube no state rates "
            "better than the nearest of them, plus --support-slope per normalised unit off.",
            show_default=False,
        ),
    ] = None,
    support_slope: Annotated[
        float | None,
        typer.Option(help="Distance per normalised unit off the support; default: the distance's slope along it."),
    ] = None,
    explain: Annotated[bool, typer.Option(help="Print raw beside shaped returns of a few episodes.")] = False,
    episodes: Annotated[int, typer.Option(help="Episodes to explain.")] = 5,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Emit the reward model r' = R(s,a) - lambda * min_k ||phi(s) - c_k||."""
    from tdrp_cli.reward.interface import check_shaping_options

    if explain and episodes < 1:
        raise OptionError(f"--episodes must be >= 1, got {episodes}")
    if not explain:
        check_shaping_options(lam, form, gamma)  # before any file is read
    from tdrp_cli.data.reader import load_dataset
    from tdrp_cli.reward.model import RewardModel
    from tdrp_cli.reward.shape import explain as explain_episodes
    from tdrp_cli.reward.shape import make_reward_model

    if explain:
        if len(paths) < 2:
            raise OptionError("shape --explain takes a reward model and a dataset")
        rows = explain_episodes(RewardModel.load(paths[0]), load_dataset(paths[1:]), episodes)
        if json_out:
            print_json({"episodes": [row.__dict__ for row in rows]})
            return
        typer.echo(
            f"{'episode':>8s}{'length':>8s}{'success':>9s}{'raw return':>12s}{'shaped':>12s}"
            f"{'d(s_0)':>9s}{'d(s_T)':>9s}"
        )
        for r in rows:
            typer.echo(
                f"{r.episode:8d}{r.length:8d}{r.success!s:>9s}{r.raw_return:12.3f}{r.shaped_return:12.3f}"
                f"{r.start_distance:9.3f}{r.final_distance:9.3f}"
            )
        return
    if len(paths) != 2:
        raise OptionError("shape takes an encoder file and a goals file")
    if output is None:
        raise OptionError("shape needs -o/--output")
    check_new_output(output, force)
    shaped = make_reward_model(paths[0], paths[1], lam, preset, form, gamma, support or (), support_slope)
    model = shaped.model
    model.save(output)
    result = {
        "output": str(output),
        "lambda": model.lam,
        "start_shaping": shaped.start_shaping,
        "form": model.form,
        "gamma": model.gamma,
        "mode": model.mode,
        "preset": model.preset,
        "obs_dim": model.obs_dim,
        "env_spec": model.env_spec,
        "support": model.support.describe() if model.support else None,
    }
    if json_out:
        print_json(result)
    else:
        typer.echo(
            f"wrote {output}: lambda {model.lam:.4g} ({model.preset or 'given'}; lambda * d(s_0) "
            f"{shaped.start_shaping:.3g}), form {model.form}, "
            f"mode {model.mode}, obs dim {model.obs_dim}, made on {model.env_spec}"
            + (
                f", guarded by {model.support.states.shape[0]} logged states (slope {model.support.slope:.3g}, "
                f"tube {model.support.tube:.3g})"
                if model.support
                else ""
            )
        )
