"""`tdrp fit-encoder DATA... -o enc.pt`: train the TDRP encoder offline.

What the help says about each method (defaults, --step, torchrun) is read from the registry in
encoder/objectives/, so it cannot drift from what the library does."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import (
    DataArg,
    DropNonFiniteOpt,
    ForceOpt,
    JsonOpt,
    deferred_progress,
    drop_hint,
    parse_sizes,
    print_json,
)
from tdrp_cli.encoder.objectives import DEFAULT_METHOD, DEFAULT_STEP, METHODS
from tdrp_cli.errors import OptionError


def _listed(names: list[str]) -> str:
    return f"{', '.join(names[:-1])} and {names[-1]}" if len(names) > 1 else "".join(names)


def _per_method(field: str) -> str:
    """A default of every method, e.g. "[tdrp 20, qrl 200; identity none]"."""
    trained = ", ".join(
        f"{m.name} {'no bound' if getattr(m, field) is None else getattr(m, field)}"
        for m in METHODS.values()
        if m.trains
    )
    untrained = ", ".join(f"{m.name} none" for m in METHODS.values() if not m.trains)
    return f"[{trained}{'; ' + untrained if untrained else ''}]"


METHOD_HELP = "; ".join(f"{m.name}: {m.help}" for m in METHODS.values()) + "."
STEP_HELP = (
    "; ".join(f"{m.name}: {m.step_help}" for m in METHODS.values() if m.uses_step)
    + f"; unused by {_listed([m.name for m in METHODS.values() if not m.uses_step])}. "
    f"{DEFAULT_STEP} is measured on the maze; the paper uses 50 for robosuite's longer episodes."
)
COMMAND_HELP = (
    "Train phi so that ||phi(s_i) - phi(s_j)|| counts the transitions between states (or fit a baseline).\n\n"
    "Runs under `torchrun --nproc_per_node=N` too (gloo on CPU; episodes split across ranks), except --method "
    f"{_listed([m.name for m in METHODS.values() if not m.distributed])}, whose extra weights train in one process."
)


def fit_encoder_command(
    data: DataArg,
    output: Annotated[Path, typer.Option("-o", "--output", help="Encoder file to write (.pt).")],
    method: Annotated[str, typer.Option(help=METHOD_HELP)] = DEFAULT_METHOD,
    step: Annotated[int, typer.Option(help=STEP_HELP)] = DEFAULT_STEP,
    dim: Annotated[int, typer.Option(help="Embedding dimension.")] = 32,
    hidden: Annotated[str, typer.Option(help="Hidden layer sizes, comma-separated.")] = "256,256",
    activation: Annotated[str, typer.Option(help="relu, silu, elu or tanh.")] = "silu",
    epochs: Annotated[
        int | None,
        typer.Option(help=f"Passes over the data (every state an anchor once each) {_per_method('epochs')}."),
    ] = None,
    batch: Annotated[int | None, typer.Option(help=f"Anchors per gradient step {_per_method('batch')}.")] = None,
    max_updates: Annotated[
        int | None,
        typer.Option(help=f"Gradient steps at most, whatever the epochs {_per_method('max_updates')}."),
    ] = None,
    lr: Annotated[float, typer.Option(help="Adam learning rate.")] = 1e-3,
    val_frac: Annotated[float, typer.Option(help="Fraction of episodes held out for validation.")] = 0.1,
    seed: Annotated[int, typer.Option(help="Seed of the split, the initial weights and the batches.")] = 0,
    only_success: Annotated[bool, typer.Option(help="Train on successful episodes only.")] = False,
    ignore_episode_constants: Annotated[
        bool,
        typer.Option(
            help="Leave out of phi the observation columns that never change within an episode (a goal "
            "drawn once per episode): they can only tell episodes apart. Recorded in the encoder file."
        ),
    ] = False,
    ignore_columns: Annotated[
        str,
        typer.Option(
            help="Observation columns phi leaves out, comma-separated: names, or patterns where * is any "
            "characters and ? one ('robot?_proprio-state*': a robosuite robot's own state); on robosuite "
            "data also the observables inside them ('robot?_joint*,robot?_eef*'). One that names nothing "
            "is an error listing every column. Recorded in the encoder file."
        ),
    ] = "",
    drop_nonfinite: DropNonFiniteOpt = False,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    from tdrp_cli.encoder.distributed import init_from_env, is_main, shutdown
    from tdrp_cli.encoder.fit import EpochReport, FitConfig
    from tdrp_cli.encoder.train import fit_and_save

    if not math.isfinite(lr):  # FitConfig checks lr > 0 (inf passes); an inf rate gives NaN weights at once
        raise OptionError(f"--lr must be a finite number, got {lr}")
    config = FitConfig(
        step=step,
        dim=dim,
        hidden=parse_sizes(hidden, "--hidden"),
        activation=activation,
        epochs=epochs,
        batch=batch,
        max_updates=max_updates,
        lr=lr,
        val_frac=val_frac,
        seed=seed,
        only_success=only_success,
        method=method,
        ignore_episode_constants=ignore_episode_constants,
        ignore_columns=tuple(c.strip() for c in ignore_columns.split(",") if c.strip()),
    )
    init_from_env()
    try:
        main = is_main()
        bar, task, on_start = deferred_progress("fit-encoder", config.epochs, loss="")  # shown by rank 0 only

        def on_epoch(report: EpochReport) -> None:
            val = f", val {report.val_loss:.4f}" if report.val_loss is not None else ""
            bar.update(task, advance=1, loss=f"loss {report.train_loss:.4f}{val}")

        try:
            with drop_hint():
                outcome = fit_and_save(
                    data,
                    output,
                    config,
                    force,
                    on_epoch if main else None,
                    on_start if main else None,
                    nonfinite="drop" if drop_nonfinite else "error",
                )
        finally:
            bar.stop()
    finally:
        shutdown()
    if not main:
        return
    if json_out:
        print_json({"output": str(outcome.path), **outcome.metrics})
    else:
        figures = ", ".join(f"{k} {_shown(v)}" for k, v in outcome.metrics.items())
        typer.echo(f"wrote {outcome.path}: {figures}")


def _shown(value) -> str:
    if isinstance(value, float):
        return f"{value:.4f}"
    return " ".join(value) if isinstance(value, list) else str(value)


fit_encoder_command.__doc__ = COMMAND_HELP  # typer reads the help from the docstring
