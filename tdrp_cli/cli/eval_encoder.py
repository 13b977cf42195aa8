"""`tdrp eval-encoder enc.pt DATA... [--env maze:...]`: how well the distance counts transitions.

Maze data records its layout, so the ground truth needs no `--env`; an explicit one wins."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import DataArg, JsonOpt, print_json

ROWS = [
    ("pairs_spearman", "Spearman ||phi_i - phi_j|| vs |i - j|"),
    ("final_spearman", "Spearman ||phi_t - phi_T|| vs T - t"),
    ("truth_spearman_goal", "ground truth: to the goal, at rest"),
    ("descent", "descent reaches the goal"),
    ("truth_spearman_still", "ground truth: to the goal set, at rest"),
    ("truth_spearman_moving", "  to the goal set, random velocities"),
    ("goal_set_descent", "  descent on it reaches the goal"),
    ("start_progress", "  of the path, descent on it from the start"),
    ("start_climb", "  climb out of the start's basin (0: none)"),
]


def eval_encoder_command(
    encoder: Annotated[Path, typer.Argument(help="Encoder file from fit-encoder.", show_default=False)],
    data: DataArg,
    env: Annotated[
        str | None,
        typer.Option(help="A maze spec for the ground-truth figures (default: the layout maze data records)."),
    ] = None,
    clusters: Annotated[int, typer.Option(help="k-means centres of the goal set (ground truth).")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the pair sampling and k-means.")] = 0,
    json_out: JsonOpt = False,
) -> None:
    """Spearman figures on (held-out) episodes, each beside the same for raw observations."""
    from tdrp_cli.data.reader import load_dataset
    from tdrp_cli.encoder.io import load_encoder
    from tdrp_cli.eval.metrics import evaluate, ground_truth_maze

    model, header = load_encoder(encoder)
    dataset = load_dataset(data)
    maze = ground_truth_maze(env, dataset)
    report = evaluate(model, dataset, maze, seed=seed, clusters=clusters)
    if json_out:
        print_json(report)
        return
    typer.echo(f"{report['episodes']} episodes, {report['steps']} steps")
    typer.echo(f"{'':42s}{header.get('method', 'tdrp'):>8s}{'raw':>8s}")
    for key, label in ROWS:
        if f"encoder_{key}" in report:
            typer.echo(f"{label:42s}{report[f'encoder_{key}']:8.3f}{report[f'raw_{key}']:8.3f}")
    if "xy_descent" in report:
        typer.echo(f"{'descent: plain x-y distance':42s}{report['xy_descent']:8.3f}")
        typer.echo(f"{'descent: true shortest path':42s}{report['true_descent']:8.3f}")
