"""`fit-encoder` as one library call: load, fit, measure on the held-out episodes, save."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from tdrp_cli.artifacts import check_new_output
from tdrp_cli.data.reader import load_dataset
from tdrp_cli.encoder.distributed import is_main, rank_and_world
from tdrp_cli.encoder.finite import check_finite_weights
from tdrp_cli.encoder.fit import EpochReport, FitConfig, fit_encoder
from tdrp_cli.encoder.io import save_encoder
from tdrp_cli.encoder.objectives import check_world, method
from tdrp_cli.encoder.quality import held_out_figures, with_legacy_keys
from tdrp_cli.errors import DatasetError, TrainingError


@dataclass(frozen=True)
class FitOutcome:
    path: Path
    metrics: dict[str, float | list[str]]


def fit_and_save(
    data_paths: Sequence[Path],
    output: Path,
    config: FitConfig,
    force: bool = False,
    on_epoch: Callable[[EpochReport], None] | None = None,
    on_start: Callable[[], None] | None = None,
    nonfinite: str = "error",
) -> FitOutcome:
    """Train on `data_paths` and write the encoder file (rank 0 only under torchrun).

    `on_start` runs once the inputs are known to be good, before the first epoch. `nonfinite`:
    what to do with episodes holding NaN or inf (`load_dataset`: refuse them, or "drop" them). A
    loss or a weight that becomes NaN or inf stops the fit with a `TrainingError`; nothing is
    written.
    """
    check_new_output(output, force)
    check_world(config.method, rank_and_world()[1])
    data = load_dataset(data_paths, nonfinite=nonfinite)
    if method(config.method).needs_success and not data.episode_success.any():
        names = ", ".join(str(p) for p in data.shards)
        raise DatasetError(
            f"{names}: --method {config.method} needs successful episodes (their final states are the goal)"
        )
    if on_start is not None:
        on_start()
    try:
        result = fit_encoder(data, config, on_epoch)
        check_finite_weights(result.encoder, config.method, len(result.history))
    except TrainingError as exc:
        raise TrainingError(f"{output}: not written: {exc}") from None
    last = result.history[-1] if result.history else None  # none: --method identity trains nothing
    metrics: dict[str, float | list[str]] = {
        **({"train_loss": last.train_loss} if last is not None else {}),
        "epochs": len(result.history),
        "updates": result.updates,
        "seconds": sum((r.seconds for r in result.history), 0.0),
        "ranks": rank_and_world()[1],
    }
    if last is not None and last.val_loss is not None:
        metrics["val_loss"] = last.val_loss
    if config.ignore_episode_constants or config.ignore_columns:  # which columns phi is blind to, by name
        metrics["ignored_columns"] = [data.meta.obs_names[i] for i in result.encoder.config.ignored]
    if len(result.val_episodes):
        held = held_out_figures(result.encoder, data.subset(result.val_episodes), seed=config.seed)
        metrics.update(with_legacy_keys({f"val_{k}": v for k, v in held.items()}))
    if is_main():
        summary = {
            "paths": [str(p) for p in data.shards],
            "env_spec": data.meta.env_spec,
            "dataset_ids": sorted({m.dataset_id for m in data.metas}),
            "obs_names": list(data.meta.obs_names),
            "episodes": data.num_episodes,
            "steps": data.num_steps,
            "train_episodes": [int(e) for e in result.train_episodes],
            "val_episodes": [int(e) for e in result.val_episodes],
        }
        save_encoder(output, result.encoder, config.method, config.to_dict(), summary, metrics)
    return FitOutcome(output, metrics)
