"""`tdrp goals enc.pt DATA... -o goals.pt`: cluster the encoded goal states."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import DataArg, DropNonFiniteOpt, ForceOpt, JsonOpt, check_new_output, drop_hint, print_json


def goals_command(
    encoder: Annotated[Path, typer.Argument(help="Encoder file from fit-encoder.", show_default=False)],
    data: DataArg,
    output: Annotated[Path, typer.Option("-o", "--output", help="Goals file to write (.pt).")],
    source: Annotated[
        str,
        typer.Option(
            "--from", help="final: successful final states; initial: the next skill's initial states (skill chaining)."
        ),
    ] = "final",
    clusters: Annotated[int, typer.Option(help="k-means clusters (at most one per distinct state).")] = 10,
    seed: Annotated[int, typer.Option(help="k-means seed.")] = 0,
    drop_nonfinite: DropNonFiniteOpt = False,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Encode goal states with the encoder and cluster them with k-means."""
    from tdrp_cli.data.reader import load_dataset
    from tdrp_cli.encoder.io import load_encoder
    from tdrp_cli.goals import check_goal_options, make_goals

    check_goal_options(source, clusters)
    check_new_output(output, force)
    model, _ = load_encoder(encoder)
    with drop_hint():
        dataset = load_dataset(data, nonfinite="drop" if drop_nonfinite else "error")
    goals = make_goals(model, dataset, source, clusters, seed)
    goals.save(output)
    result = {
        "output": str(output),
        "centres": len(goals.centres),
        "states": goals.states,
        "from": goals.source,
        "mode": goals.mode,
        "start_distance": goals.start_distance,
        "encoder": goals.encoder_fingerprint,
    }
    if json_out:
        print_json(result)
    else:
        typer.echo(
            f"wrote {output}: {len(goals.centres)} centres from {goals.states} {source} states "
            f"(mean start distance {goals.start_distance:.3f})"
        )
