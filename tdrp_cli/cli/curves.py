"""`tdrp curves RUN_DIR... -o curves.png`: success rate against env steps of training runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import ForceOpt, check_new_output
from tdrp_cli.errors import OptionError


def curves_command(
    runs: Annotated[list[Path], typer.Argument(help="Run directories of `tdrp train`.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG file to write.")],
    title: Annotated[str, typer.Option(help="Figure title.")] = "",
    force: ForceOpt = False,
) -> None:
    """Plot the learning curves of one or more runs, labelled by directory name."""
    from tdrp_cli.eval.plots import plot_curves
    from tdrp_cli.rl.run_dir import RunDir

    if output.suffix.lower() != ".png":
        raise OptionError(f"{output}: the figure is written as PNG; name it .png")
    check_new_output(output, force)
    curves = [(run.name, RunDir(run).read_curve()) for run in runs]
    plot_curves(curves, output, title)
    typer.echo(f"wrote {output}")
