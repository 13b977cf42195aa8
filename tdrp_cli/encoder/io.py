"""The encoder file: one versioned `torch.save` of tensors and primitives only, so that
`torch.load(weights_only=True)` reads it and loading it can never run code."""

from __future__ import annotations

import hashlib
import json
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch

from tdrp_cli import __version__
from tdrp_cli.encoder.model import Encoder, EncoderConfig
from tdrp_cli.errors import ModelFileError

ENCODER_FORMAT = "tdrp.encoder"
ENCODER_VERSION = 1


def atomic_torch_save(payload: dict[str, Any], path: Path) -> None:
    """Write to a temporary name and rename: an interrupted save never leaves half a file."""
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def read_torch_file(path: Path, kind: str, fmt: str, version: int) -> dict[str, Any]:
    """`torch.load(weights_only=True)` of a versioned tdrp file (format `fmt`, `version`), with
    every failure turned into a one-line error."""
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise ModelFileError(f"{path}: empty file, not a {kind} file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds on a foreign or damaged file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f"{path}: not a {kind} file ({first[:160]})") from None
    if not isinstance(payload, dict) or "format" not in payload:
        raise ModelFileError(f"{path}: not a {kind} file (no format header)")
    if payload["format"] != fmt:
        raise ModelFileError(f"{path}: a {payload['format']!r} file, not a {kind} file")
    if payload.get("version") != version:
        raise ModelFileError(
            f"{path}: {kind} format version {payload.get('version')}, this tdrp reads version {version}"
        )
    return payload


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
