"""The `tdrp` executable. Stop signals are handled from its first instant: a Ctrl-C while the
command line's own modules load and typer builds the commands from them (about half a second),
before any command's own handling, ends as a stop anywhere else does: one line and 130, not a
traceback."""

from __future__ import annotations

from tdrp_cli import interrupt


def main() -> None:
    interrupt.raise_on_stop()
    try:
        from tdrp_cli.cli.app import main as run

        run()
    except KeyboardInterrupt:  # Terminated too; inside a command its own handling has exited
        interrupt.exit_interrupted()
