"""A fit that went non-finite stops with one line instead of writing a NaN encoder.

Two checks: the loss after every epoch (`Trainer.run` calls `check_finite_epoch`), and every
weight and normaliser buffer of the trained encoder before it is saved (`check_finite_weights`),
which also catches what no loss shows (a method that trains nothing, a last step that overflowed).
"""

from __future__ import annotations

import math
from typing import Protocol

import torch

from tdrp_cli.errors import TrainingError

HINT = "a smaller --lr, or data without extreme values, may help"


class _Epoch(Protocol):  # encoder.fit.EpochReport, without importing fit (which calls this module)
    epoch: int
    epochs: int
    train_loss: float
    val_loss: float | None


def check_finite_epoch(report: _Epoch, method: str) -> None:
    """Raise `TrainingError` if the epoch's training or validation loss is NaN or inf."""
    for which, loss in (("training", report.train_loss), ("validation", report.val_loss)):
        if loss is not None and not math.isfinite(loss):
            raise TrainingError(
                f"--method {method}: the {which} loss became non-finite ({loss}) in epoch {report.epoch} of "
                f"{report.epochs}; {HINT}"
            )


def check_finite_weights(encoder: torch.nn.Module, method: str, epochs: int) -> None:
    """Raise `TrainingError` if any weight or buffer of the trained encoder is NaN or inf."""
    for name, value in encoder.state_dict().items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise TrainingError(
                f"--method {method}: the encoder's {name} became non-finite (NaN or inf) after {epochs} "
                f"epoch{'s' * (epochs != 1)}; {HINT}"
            )
