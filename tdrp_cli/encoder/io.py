"""The encoder file: one versioned `torch.save` of tensors and primitives (see artifacts.py)."""

from __future__ import annotations

import hashlib
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tdrp_cli import __version__
from tdrp_cli.artifacts import atomic_torch_save, read_torch_file
from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.errors import ModelFileError

ENCODER_FORMAT = "tdrp.encoder"
ENCODER_VERSION = 1


def encoder_fingerprint(encoder: Encoder) -> str:
    """A content hash of the encoder (config and every tensor): the identity goals and reward
    models record, so a goal set is never paired with another encoder by mistake."""
    digest = hashlib.sha256(json.dumps(encoder.config.to_dict(), sort_keys=True).encode())
    for key, value in sorted(encoder.state_dict().items()):
        digest.update(key.encode())
        digest.update(value.detach().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def save_encoder(path: Path, encoder: Encoder, method: str, train: dict, data: dict, metrics: dict) -> None:
    atomic_torch_save(
        {
            "format": ENCODER_FORMAT,
            "version": ENCODER_VERSION,
            "method": method,
            "config": encoder.config.to_dict(),
            "state_dict": {k: v.detach().clone() for k, v in encoder.state_dict().items()},
            "train": train,
            "data": data,
            "metrics": metrics,
            "tool_version": __version__,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
        },
        path,
    )


def encoder_from_payload(payload: dict[str, Any], path: Path) -> Encoder:
    try:
        config = EncoderConfig(**{**payload["config"], "hidden": tuple(payload["config"]["hidden"])})
        encoder = Encoder(config)
        encoder.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{path}: malformed encoder ({str(exc).splitlines()[0][:160]})") from None
    encoder.eval()
    return encoder


def load_encoder(path: str | Path) -> tuple[Encoder, dict[str, Any]]:
    """The encoder and its header (method, train config, data summary, metrics)."""
    path = Path(path)
    payload = read_torch_file(path, "tdrp encoder", ENCODER_FORMAT, ENCODER_VERSION)
    return encoder_from_payload(payload, path), payload
