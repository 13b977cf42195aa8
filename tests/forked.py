"""Each `tdrp` command of a test, in a process of its own forked from a server that has imported
the heavy libraries once.

torch alone takes 4 s to import on a 2-core CI machine and the suite runs some 450 commands:
without this, most of its time is spent importing. The command still runs as a user's does, in
its own process, with its own cwd, environment, stdout, stderr and exit code; only third-party
modules that neither print nor read the environment at import are preloaded, and tdrp_cli itself
loads fresh in each command. `TDRP_TEST_SUBPROCESS=1` runs each one as `python -m tdrp_cli`.
This module imports nothing heavy: the server's children import it to find their target.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from functools import cache
from pathlib import Path

PRELOAD = ["torch", "stable_baselines3", "sklearn.cluster", "scipy.special", "scipy.sparse.csgraph", "gymnasium"]
PRELOAD += ["mujoco", "typer", "rich.progress", "mcap.reader", "pydantic"]
MODULE = "tdrp_cli"  # what `python -m` runs, forked or not


def _command_in_child(args: list[str], env: dict, cwd: str, out: str, err: str) -> None:
    """`python -m tdrp_cli ARGS` in the forked child, then its exit as an interpreter's would be."""
    import atexit
    import runpy
    import traceback

    os.chdir(cwd)
    os.environ.clear()
    os.environ.update(env)
    for fd, path in ((1, out), (2, err)):
        opened = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(opened, fd)
        os.close(opened)
    sys.argv = ["tdrp", *args]
    try:
        runpy.run_module(MODULE, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as stop:
        if stop.code is None or isinstance(stop.code, int):
            code = stop.code or 0
        else:
            print(stop.code, file=sys.stderr)
            code = 1
    except BaseException:  # what the interpreter does with an uncaught exception
        traceback.print_exc()
        code = 1
    atexit._run_exitfuncs()  # tdrp_cli.interrupt's handler may end the process here, with its own code
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


@cache
def _forkserver():
    """The multiprocessing context whose server preloads PRELOAD (started at its first Process)."""
    import multiprocessing

    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([*PRELOAD, __name__])
    return context


def run_forked(args: list[str], env: dict, timeout: float) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of `tdrp ARGS`; subprocess.TimeoutExpired past `timeout`."""
    with tempfile.TemporaryDirectory() as tmp:
        out, err = Path(tmp) / "stdout", Path(tmp) / "stderr"
        child = _forkserver().Process(target=_command_in_child, args=(args, env, os.getcwd(), str(out), str(err)))
        child.start()
        child.join(timeout)
        if child.exitcode is None:
            child.kill()
            child.join()
            raise subprocess.TimeoutExpired(["tdrp", *args], timeout)
        return child.exitcode, out.read_text(), err.read_text()
