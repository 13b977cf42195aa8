"""Every file tdrp writes follows these rules, kept here once:

- never overwrite without --force, never write where no directory is (checked before any work
  starts, so a bad path costs nothing);
- write under a temporary name and rename when complete, so a kill never leaves half a file and
  a failed write never replaces a good one (the temporary file is removed);
- a versioned `torch.save` of tensors and primitives only, read back with `weights_only=True`,
  so loading a file can never run code.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tdrp_cli.errors import ModelFileError, OptionError

TEMP_SUFFIX = ".tmp"


def check_parent(path: Path) -> None:
    parent = path.parent
    if not parent.exists():
        raise OptionError(f"{parent}: no such directory")
    if not parent.is_dir():
        raise OptionError(f"{parent}: not a directory")


def check_new_output(path: Path, force: bool) -> None:
    """Refuse to overwrite a file unless `force`, and to write where no directory is."""
    if path.exists() and not force:
        raise OptionError(f"{path}: already exists; pass --force to overwrite it")
    check_parent(path)


def temporary_path(path: Path, suffix: str = TEMP_SUFFIX) -> Path:
    """The name a file is written under until it is complete."""
    return path.with_name(path.name + suffix)


@contextlib.contextmanager
def atomic_output(path: Path, suffix: str = TEMP_SUFFIX) -> Iterator[Path]:
    """Yields the temporary path to write; renames it onto `path` when the block ends, removes it
    if the block fails (the previous `path`, if any, is left as it was)."""
    tmp = temporary_path(path, suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text_atomically(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def atomic_torch_save(payload: dict[str, Any], path: Path) -> None:
    import torch  # here, not at import: every command loads this module, few save tensors

    with atomic_output(path) as tmp:
        torch.save(payload, tmp)


def read_torch_file(path: Path, kind: str, fmt: str, version: int) -> dict[str, Any]:
    """`torch.load(weights_only=True)` of a versioned tdrp file (format `fmt`, `version`), with
    every failure turned into a one-line error."""
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise ModelFileError(f"{path}: empty file, not a {kind} file")
    import torch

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
