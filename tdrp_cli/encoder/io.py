"""The encoder file: one versioned `torch.save` of tensors and primitives (see artifacts.py)."""

from __future__ import annotations

import hashlib
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from tdrp_cli import __version__
from tdrp_cli.artifacts import FileFields, atomic_torch_save, read_torch_file
from tdrp_cli.encoder.model import ACTIVATIONS, Encoder, EncoderConfig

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


def _config(fields: FileFields) -> EncoderConfig:
    config = fields.nested("config")
    hidden = config.payload.get("hidden")
    if not isinstance(hidden, (list, tuple)) or any(isinstance(h, bool) or not isinstance(h, int) for h in hidden):
        raise config.fail("hidden", f"is {hidden!r}, not a list of integers")
    ignored = config.payload.get("ignored", [])
    if not isinstance(ignored, (list, tuple)) or any(isinstance(i, bool) or not isinstance(i, int) for i in ignored):
        raise config.fail("ignored", f"is {ignored!r}, not a list of column indices")
    try:
        return EncoderConfig(
            obs_dim=config.integer("obs_dim", minimum=1),
            dim=config.integer("dim", minimum=1),
            hidden=tuple(hidden),
            activation=config.text("activation", tuple(ACTIVATIONS)),
            kind=config.text("kind", ("mlp", "identity")),
            ignored=tuple(ignored),
        )
    except ValueError as exc:  # the config's own rules (sizes >= 1)
        raise config.fail("", str(exc), whole=True) from None


def encoder_from_payload(payload: Any, path: Path, kind: str = "encoder file", prefix: str = "") -> Encoder:
    """The encoder of a file's payload (an encoder file, or a reward model's `encoder` entry, whose
    fields are named with `prefix`): the config's fields typed, every tensor of the state dict
    finite, the normaliser's std > 0."""
    fields = FileFields(payload, path, kind, prefix)
    encoder = Encoder(_config(fields))
    weights = fields.nested("state_dict")
    state = {key: weights.tensor(key) for key in weights.payload}
    if "obs_std" in state and not bool((state["obs_std"] > 0).all()):
        raise weights.fail("obs_std", "holds values <= 0 (a normaliser divides by it)")
    expected = encoder.state_dict()
    for key in (*expected, *state):
        if key not in state:
            raise weights.fail(key, "is missing")
        if key not in expected:
            raise weights.fail(key, "is not a tensor of an encoder with this config")
        if state[key].shape != expected[key].shape:
            raise weights.fail(key, f"has shape {tuple(state[key].shape)}, expected {tuple(expected[key].shape)}")
    encoder.load_state_dict(state)
    encoder.eval()
    return encoder


def load_encoder(path: str | Path) -> tuple[Encoder, dict[str, Any]]:
    """The encoder and its header (method, train config, data summary, metrics), every field the
    commands read from the header checked too."""
    path = Path(path)
    payload = read_torch_file(path, "tdrp encoder", ENCODER_FORMAT, ENCODER_VERSION)
    encoder = encoder_from_payload(payload, path)
    fields = FileFields(payload, path, "encoder file")
    fields.text("method", default="tdrp")
    fields.nested("train", default={}).integer("step", minimum=0, default=0)
    fields.nested("data", default={}).text("env_spec", default="")
    fields.nested("metrics", default={})
    return encoder, payload
