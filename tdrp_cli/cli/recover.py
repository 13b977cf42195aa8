"""`tdrp recover BROKEN -o FIXED`: salvage an unfinished or truncated shard."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from tdrp_cli.cli._common import ForceOpt, JsonOpt, print_json


def recover_command(
    broken: Annotated[Path, typer.Argument(help="The unfinished (.active) or truncated shard.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Where to write the recovered shard.")],
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Rewrite a damaged shard into a valid one holding every complete episode."""
    from tdrp_cli.data.recover import recover

    report = recover(broken, output, force=force)
    if json_out:
        print_json(
            {
                "kept_episodes": report.kept_episodes,
                "kept_steps": report.kept_steps,
                "dropped_episodes": report.dropped_episodes,
                "dropped_steps": report.dropped_steps,
                "missing_episodes": report.missing_episodes,
                "damaged_regions": report.damaged_regions,
                "unreadable_bytes": report.unreadable_bytes,
                "was_complete": report.was_complete,
                "output": str(report.output),
            }
        )
        return
    note = " (the input was already complete)" if report.was_complete else ""
    damage = (
        f", {report.missing_episodes} episode(s) in {report.damaged_regions} damaged region(s)"
        if report.damaged_regions or report.missing_episodes
        else ""
    )
    typer.echo(
        f"kept {report.kept_episodes} episodes ({report.kept_steps} steps), lost {report.dropped_episodes} "
        f"unfinished episode(s) ({report.dropped_steps} steps){damage}, {report.unreadable_bytes} bytes "
        f"unreadable -> {report.output}{note}"
    )
