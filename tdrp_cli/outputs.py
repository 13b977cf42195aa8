"""Rules every command follows before writing: never overwrite without --force, never write into
a directory that is not there. Checked before any work starts, so a bad path costs nothing."""

from __future__ import annotations

from pathlib import Path

from tdrp_cli.errors import OptionError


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
