"""What every command shares: the stderr console, JSON output, the error edge, option types."""

from __future__ import annotations

import contextlib
import json
import os
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from typer.core import TyperGroup

from tdrp_cli.artifacts import check_new_output  # noqa: F401  (re-exported for the commands)
from tdrp_cli.errors import ERROR_PREFIX, NonFiniteDataError, OptionError, TdrpError, TdrpWarning
from tdrp_cli.interrupt import exit_interrupted, raise_on_stop

try:  # typer >= 0.25 carries its own copy of click
    from typer._click import exceptions as click_errors
    from typer._click import utils as click_utils
except ImportError:  # pragma: no cover - older typer depends on click
    from click import exceptions as click_errors
    from click import utils as click_utils

DEBUG_ENV = "TDRP_DEBUG"
INTERRUPTED_BY_TYPER = 130

stderr = Console(stderr=True)

DataArg = Annotated[
    list[Path], typer.Argument(help="Dataset: MCAP files, directories of shards, or globs.", show_default=False)
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as one JSON object on stdout.")]
DropNonFiniteOpt = Annotated[
    bool,
    typer.Option(
        "--drop-nonfinite",
        help="Leave out the episodes holding NaN or inf (one warning counts them) instead of refusing the data.",
    ),
]
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite an existing output file.")]


def debugging() -> bool:
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


def fail(message: str, code: int = 2) -> None:
    """One line on stderr, then exit."""
    click_utils.echo(ERROR_PREFIX + message, err=True)
    sys.exit(code)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A library warning (`TdrpWarning`) as one line on stderr, from one rank under torchrun."""
    if not issubclass(category, TdrpWarning):
        _default_show_warning(message, category, filename, lineno, file, line)
    elif os.environ.get("RANK", "0") == "0":
        click_utils.echo(f"tdrp: warning: {message}", err=True)


_default_show_warning = warnings.showwarning


@contextlib.contextmanager
def drop_hint() -> Iterator[None]:
    """Non-finite data refused by a command that has --drop-nonfinite says so."""
    try:
        yield
    except NonFiniteDataError as exc:
        raise NonFiniteDataError(f"{exc}; pass --drop-nonfinite to leave them out") from None


class TdrpGroup(TyperGroup):
    """Turns library errors and usage errors into one line on stderr and exit code 2.

    The traceback is shown only with TDRP_DEBUG=1.
    """

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        raise_on_stop()
        with warnings.catch_warnings():
            warnings.simplefilter("always", TdrpWarning)  # each one, not once per line of code
            warnings.showwarning = _show_warning
            self._main(*args, **kwargs)

    def _main(self, *args: Any, **kwargs: Any) -> None:
        try:
            result = super().main(*args, standalone_mode=False, **kwargs)
        except TdrpError as exc:
            if debugging():
                raise
            fail(str(exc))
        except click_errors.UsageError as exc:
            where = f"{exc.ctx.command_path}: " if exc.ctx is not None else ""
            fail(f"{where}{exc.format_message()}", exc.exit_code)
        except click_errors.ClickException as exc:
            fail(exc.format_message(), exc.exit_code)
        except typer.Abort:
            exit_interrupted()
        except OSError as exc:  # an unwritable output, a full disk: the user's to fix, not a bug
            if debugging() or exc.strerror is None:
                raise
            fail(f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror)
        if result == INTERRUPTED_BY_TYPER:  # typer turns a KeyboardInterrupt (or Terminated) into 130
            exit_interrupted()
        sys.exit(result if isinstance(result, int) else 0)


def parse_sizes(text: str, option: str) -> tuple[int, ...]:
    """`256,256` -> (256, 256); anything else is a bad option."""
    try:
        sizes = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise OptionError(f"{option} {text!r}: expected comma-separated integers like 256,256") from None
    if not sizes or min(sizes) < 1:
        raise OptionError(f"{option} {text!r}: sizes must be >= 1")
    return sizes


def print_json(data: dict[str, Any]) -> None:
    typer.echo(json.dumps(data, sort_keys=False, default=str))


class _Bar(Progress):
    """A bar that vanishes when stopped by an error, so the error's line is the one left on stderr."""

    def stop(self) -> None:
        if not self.live.is_started:  # never shown (bad input): print nothing, not even a newline
            return
        failure = sys.exc_info()[0]
        if failure is not None and not issubclass(failure, KeyboardInterrupt):
            self.live.transient = True
        super().stop()


def progress_bar(*fields: str) -> Progress:
    """A rich progress bar on stderr, with extra text columns from task fields."""
    columns = [TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn()]
    columns += [TextColumn(f"{{task.fields[{name}]}}") for name in fields]
    columns.append(TimeElapsedColumn())
    return _Bar(*columns, console=stderr)


def deferred_progress(description: str, total: int, **fields: str) -> tuple[Progress, TaskID, Callable[[], None]]:
    """A progress bar that appears only once `start` is called: the library calls it after the
    inputs are checked, so a bad input prints its one error line and no bar."""
    bar = progress_bar(*fields)
    task = bar.add_task(description, total=total, start=False, **fields)

    def start() -> None:
        bar.start()
        bar.start_task(task)

    return bar, task, start
