"""`tdrp fit-encoder DATA... -o enc.pt`: train the TDRP encoder offline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import DataArg, ForceOpt, JsonOpt, deferred_progress, parse_sizes, print_json


def fit_encoder_command(
    data: DataArg,
    output: Annotated[Path, typer.Option("-o", "--output", help="Encoder file to write (.pt).")],
    method: Annotated[
        str,
        typer.Option(
            help="tdrp: the paper's loss (Eq. 2); qrl: shortest-path distance stitched across episodes; "
            "baselines: vae (the posterior mean), contrastive (CURL-style InfoNCE on noisy views), "
            "identity (normalised observations, nothing trained)."
        ),
    ] = "qrl",
    step: Annotated[
        int,
        typer.Option(
            help="tdrp: positives s_{t+1..t+step}, negatives s_{t+step+1..t+2*step}; "
            "qrl: transitions per unit of distance; unused by the baselines."
        ),
    ] = 50,
    dim: Annotated[int, typer.Option(help="Embedding dimension.")] = 32,
    hidden: Annotated[str, typer.Option(help="Hidden layer sizes, comma-separated.")] = "256,256",
    activation: Annotated[str, typer.Option(help="relu, silu, elu or tanh.")] = "silu",
    epochs: Annotated[
        int | None,
        typer.Option(
            help="Passes over the data (every state an anchor once each) "
            "[tdrp 20, qrl 200, vae 100, contrastive 120; identity none]."
        ),
    ] = None,
    batch: Annotated[
        int | None,
        typer.Option(help="Anchors per gradient step [tdrp 4096, qrl 1024, vae 256, contrastive 512; identity none]."),
    ] = None,
    lr: Annotated[float, typer.Option(help="Adam learning rate.")] = 1e-3,
    val_frac: Annotated[float, typer.Option(help="Fraction of episodes held out for validation.")] = 0.1,
    seed: Annotated[int, typer.Option(help="Seed of the split, the initial weights and the batches.")] = 0,
    only_success: Annotated[bool, typer.Option(help="Train on successful episodes only.")] = False,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Train phi so that ||phi(s_i) - phi(s_j)|| counts the transitions between states (or fit a baseline).

    Runs under `torchrun --nproc_per_node=N` too (gloo on CPU; episodes split across ranks), except
    --method vae and contrastive, whose extra weights train in one process.
    """
    from tdrp_cli.encoder.distributed import init_from_env, is_main, shutdown
    from tdrp_cli.encoder.fit import EpochReport, FitConfig
    from tdrp_cli.encoder.train import fit_and_save

    config = FitConfig(
        step=step,
        dim=dim,
        hidden=parse_sizes(hidden, "--hidden"),
        activation=activation,
        epochs=epochs,
        batch=batch,
        lr=lr,
        val_frac=val_frac,
        seed=seed,
        only_success=only_success,
        method=method,
    )
    init_from_env()
    try:
        main = is_main()
        bar, task, on_start = deferred_progress("fit-encoder", config.epochs, loss="")  # shown by rank 0 only

        def on_epoch(report: EpochReport) -> None:
            val = f", val {report.val_loss:.4f}" if report.val_loss is not None else ""
            bar.update(task, advance=1, loss=f"loss {report.train_loss:.4f}{val}")

        try:
            outcome = fit_and_save(data, output, config, force, on_epoch if main else None, on_start if main else None)
        finally:
            bar.stop()
    finally:
        shutdown()
    if not main:
        return
    if json_out:
        print_json({"output": str(outcome.path), **outcome.metrics})
    else:
        figures = ", ".join(f"{k} {v:.4f}" if isinstance(v, float) else f"{k} {v}" for k, v in outcome.metrics.items())
        typer.echo(f"wrote {outcome.path}: {figures}")
