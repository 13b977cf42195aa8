"""Every file tdrp writes follows these rules, kept here once:

- never overwrite without --force, never write where no directory is (checked before any work
  starts, so a bad path costs nothing);
- write under a temporary name and rename when complete, so a kill never leaves half a file and
  a failed write never replaces a good one (the temporary file is removed);
- a versioned `torch.save` of tensors and primitives only, read back with `weights_only=True`,
  so loading a file can never run code;
- every field of a file read back is checked (type, shape, range, finite: `FileFields`), so a
  damaged or edited file is one line naming the file and the field, never a traceback later.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from tdrp_cli.errors import ModelFileError, OptionError, OutputError

TEMP_SUFFIX = ".tmp"


def check_parent(path: Path) -> None:
    """Where `path` goes exists and takes new files: checked before the work, not after it."""
    parent = path.parent
    if not parent.exists():
        raise OptionError(f"{parent}: no such directory")
    if not parent.is_dir():
        raise OptionError(f"{parent}: not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OptionError(f"{parent}: not writable, so {path.name} cannot be written there")


def check_new_output(path: Path, force: bool) -> None:
    """Refuse to overwrite a file unless `force`, and to write where no directory is."""
    if path.is_dir():  # --force or not: the output is a file, and a directory is never replaced
        raise OptionError(f"{path}: is a directory; give a file name")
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
    except OSError as exc:  # a full disk, a size limit, a directory where the file goes
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise write_failure(path, exc) from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_failure(path: Path, exc: Exception, kept: str = "nothing was replaced") -> OutputError:
    """One line for a write that failed: the file, the OS's reason, what is left."""
    reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc).splitlines()[0][:120]
    return OutputError(f"{path}: cannot write it ({reason}); {kept}")


def write_text_atomically(path: Path, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def atomic_torch_save(payload: dict[str, Any], path: Path) -> None:
    import torch  # here, not at import: every command loads this module, few save tensors

    with atomic_output(path) as tmp:
        try:
            torch.save(payload, tmp)
        except RuntimeError as exc:  # torch's C++ writer reports a failed write as a RuntimeError
            raise OSError(0, f"the write failed ({str(exc).splitlines()[0][:80]}): is the disk full?") from None


def load_failure(exc: Exception) -> str:
    """Why `torch.load(weights_only=True)` refused a file, in a few words (torch's own message
    runs to seven lines and advises `weights_only=False`, which tdrp never does)."""
    text = str(exc)
    blocked = re.search(r"GLOBAL ([\w.]+)", text)
    if "Weights only load failed" in text:
        what = f"a pickled {blocked.group(1)}" if blocked else "pickled Python objects"
        return f"it holds {what}, and tdrp loads only tensors and plain data, never running code from a file"
    if isinstance(exc, KeyError) or "invalid load key" in text:
        return "unrecognised contents: not written by torch.save"
    if "zip archive" in text:
        return "a damaged or truncated torch file"
    first = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
    return first[:160]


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
        raise ModelFileError(f"{path}: not a {kind} file ({load_failure(exc)})") from None
    if not isinstance(payload, dict) or "format" not in payload:
        raise ModelFileError(f"{path}: not a {kind} file (no format header)")
    if payload["format"] != fmt:
        raise ModelFileError(f"{path}: a {payload['format']!r} file, not a {kind} file")
    if payload.get("version") != version:
        raise ModelFileError(
            f"{path}: {kind} format version {payload.get('version')}, this tdrp reads version {version}"
        )
    return payload


MISSING: Any = object()  # a required field: no default


def _described(value: Any) -> str:
    text = repr(value)
    return f"{text[:40]}{'...' if len(text) > 40 else ''} (type {type(value).__name__})"


def _range_problem(value: float, minimum: float | None, maximum: float | None, above: float | None) -> str | None:
    """What is wrong with `value` against [minimum, maximum] (or (above, maximum]), or None."""
    too_low = (above is not None and not value > above) or (minimum is not None and not value >= minimum)
    if not too_low and (maximum is None or value <= maximum):
        return None
    low = f"({above:g}" if above is not None else f"[{minimum:g}" if minimum is not None else None
    if low is not None and maximum is not None:
        return f"must be in {low}, {maximum:g}]"
    if low is not None:
        return f"must be {'>' if above is not None else '>='} {low[1:]}"
    return f"must be <= {maximum:g}"


class FileFields:
    """The fields of a loaded file, each read with its type, shape, range and finiteness checked:
    a bad field is one line naming the file, the field and what is wrong, never a traceback later.

    `prefix` names a nested mapping in the messages (e.g. `encoder.config.`)."""

    def __init__(self, payload: Any, path: Path, kind: str, prefix: str = ""):
        self.path, self.kind, self.prefix = path, kind, prefix
        if not isinstance(payload, Mapping):
            raise self.fail("", f"is {_described(payload)}, not a mapping", whole=True)
        self.payload = payload

    def fail(self, key: str, problem: str, whole: bool = False) -> ModelFileError:
        name = self.prefix.rstrip(".") if whole else f"{self.prefix}{key}"
        return ModelFileError(f"{self.path}: malformed {self.kind}: {name or 'the file'} {problem}")

    def _value(self, key: str, default: Any) -> tuple[Any, bool]:
        """The field's value and True, or (`default`, False) if it is absent and may be."""
        if key in self.payload:
            return self.payload[key], True
        if default is MISSING:
            raise self.fail(key, "is missing")
        return default, False

    def nested(self, key: str, default: Any = MISSING) -> FileFields:
        """A mapping field, itself read field by field."""
        value, given = self._value(key, default)
        if not given:
            value = {}
        if not isinstance(value, Mapping):
            raise self.fail(key, f"is {_described(value)}, not a mapping")
        return FileFields(value, self.path, self.kind, f"{self.prefix}{key}.")

    def number(
        self,
        key: str,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        above: float | None = None,
        default: Any = MISSING,
    ) -> float:
        """A finite int or float (never a bool or a string), in range."""
        value, given = self._value(key, default)
        if not given:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"is {_described(value)}, not a number")
        value = float(value)
        if not math.isfinite(value):
            raise self.fail(key, f"is {value}, not a finite number")
        problem = _range_problem(value, minimum, maximum, above)
        if problem:
            raise self.fail(key, f"is {value:g}, {problem}")
        return value

    def integer(self, key: str, *, minimum: int | None = None, default: Any = MISSING) -> int:
        value, given = self._value(key, default)
        if not given:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"is {_described(value)}, not an integer")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"is {value}, must be >= {minimum}")
        return value

    def text(self, key: str, choices: tuple[str, ...] | None = None, default: Any = MISSING) -> str:
        value, given = self._value(key, default)
        if not given:
            return value
        if not isinstance(value, str):
            raise self.fail(key, f"is {_described(value)}, not a string")
        if choices is not None and value not in choices:
            raise self.fail(key, f"is {value!r}, expected one of {', '.join(choices)}")
        return value

    def tensor(self, key: str, shape: tuple[int | None, ...] | None = None, *, optional: bool = False):
        """A finite floating-point tensor of `shape` (None: any size on that axis; `shape` None:
        any shape), every axis non-empty; None if `optional` and absent or None."""
        import torch

        value, _ = self._value(key, None if optional else MISSING)
        if value is None and optional:
            return None
        if not isinstance(value, torch.Tensor):
            raise self.fail(key, f"is {_described(value)}, not a tensor")
        if not (value.is_floating_point() or (shape is None and not value.is_complex())):
            raise self.fail(key, f"is a {value.dtype} tensor, not a floating-point one")
        if shape is not None:
            wanted = ", ".join("N" if n is None else str(n) for n in shape) + ("," if len(shape) == 1 else "")
            fits = value.dim() == len(shape) and all(n in (None, m) for n, m in zip(shape, value.shape, strict=True))
            if not fits:
                raise self.fail(key, f"has shape {tuple(value.shape)}, expected ({wanted})")
            if value.numel() == 0:
                raise self.fail(key, f"has shape {tuple(value.shape)}: empty")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise self.fail(key, f"has {bad} NaN or inf value{'s' if bad != 1 else ''}")
        return value
