"""`tdrp viz enc.pt [enc.pt...] DATA... -o fig.png`: the embedding picture, or `--landscape`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import ForceOpt, check_new_output, print_json
from tdrp_cli.errors import OptionError


def _label(path: Path, header: dict) -> str:
    step = header.get("train", {}).get("step")
    return f"{header.get('method', 'tdrp')} step={step}" if step is not None else path.stem


def _labels(paths: list[Path], headers: list[dict]) -> list[str]:
    """Each encoder's panel title and key in the figures: its method and step, with its file
    where two share them (two qrl fits on other data), else one would hide the other."""
    labels = [_label(p, h) for p, h in zip(paths, headers, strict=True)]
    shared = {label for label in labels if labels.count(label) > 1}
    labels = [f"{label} ({p.name})" if label in shared else label for p, label in zip(paths, labels, strict=True)]
    return [f"{label} #{i + 1}" if labels.count(label) > 1 else label for i, label in enumerate(labels)]


def viz_command(
    paths: Annotated[list[Path], typer.Argument(help="Encoder files (.pt), then the dataset.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG file to write.")],
    landscape: Annotated[bool, typer.Option(help="Draw the distance landscape of a maze.")] = False,
    env: Annotated[
        str | None, typer.Option(help="The maze spec, for --landscape (default: the layout maze data records).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes to draw in the embedding picture.")] = 30,
    seed: Annotated[int, typer.Option(help="Seed of t-SNE, PCA, k-means and episode choice.")] = 0,
    force: ForceOpt = False,
) -> None:
    """Raw observations (t-SNE) beside each encoder's embedding (PCA), coloured by timestep;
    with --landscape, the distance to the goal set over the maze beside raw, x-y and true distance."""
    from tdrp_cli.data.reader import load_dataset
    from tdrp_cli.encoder.io import load_encoder
    from tdrp_cli.eval.metrics import ground_truth_maze
    from tdrp_cli.eval.viz import embedding_figure, landscape_figure

    encoder_paths = [p for p in paths if p.suffix == ".pt"]
    data_paths = [p for p in paths if p.suffix != ".pt"]
    if not encoder_paths or not data_paths:
        raise OptionError("viz takes one or more encoder files (.pt) followed by the dataset")
    if episodes < 1:
        raise OptionError(f"--episodes must be >= 1, got {episodes}")
    if output.suffix.lower() != ".png":
        raise OptionError(f"{output}: the figure is written as PNG; name it .png")
    check_new_output(output, force)
    loaded = [load_encoder(path) for path in encoder_paths]
    labels = _labels(encoder_paths, [header for _, header in loaded])
    encoders = [(label, model) for label, (model, _) in zip(labels, loaded, strict=True)]
    data = load_dataset(data_paths)
    for path, (_, model) in zip(encoder_paths, encoders, strict=True):
        if model.config.obs_dim != data.obs.shape[1]:
            width = model.config.obs_dim
            raise OptionError(f"{data.shards[0]}: {data.obs.shape[1]}-d observations, {path} takes {width}")
    if landscape:
        maze = ground_truth_maze(env, data)
        if maze is None:
            raise OptionError("--landscape needs --env maze:<layout>: the data records no maze layout")
        figures = landscape_figure(encoders, data, maze, output, seed)
        print_json({"output": str(output), "figures": figures})
    else:
        embedding_figure(encoders, data, output, episodes, seed)
        typer.echo(f"wrote {output}")
