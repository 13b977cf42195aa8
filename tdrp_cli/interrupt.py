"""Ctrl-C and SIGTERM, one rule for every command: stop at the next safe point, finish the file
being written, exit 128 + the signal's number (130 for SIGINT, 143 for SIGTERM).

Long loops (collect's episodes, train's env steps) hold a `StopFlag` while they run: a signal only
sets it, the loop stops between two steps, and whatever is saved after that (the episode file's
footer, train's checkpoint) is written with the flag still held, so a second Ctrl-C cannot cut the
save in half. Elsewhere SIGINT raises KeyboardInterrupt and SIGTERM its twin `Terminated`, once, so
the same clean-up runs for both (temporary files removed, no half output) and a second signal
cannot interrupt it. A stop that arrives while a module is being imported waits for the import
to finish: a module cut off halfway (torch's, at a command's start) stays half-made and fails
again later, with a traceback or an abort instead of the one line.
"""

from __future__ import annotations

import atexit
import builtins
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import NoReturn

from tdrp_cli.errors import ERROR_PREFIX

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_received: list[int] = []  # the signals that stopped work in this process, in order


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where SIGINT raises KeyboardInterrupt."""


def received(signum: int) -> None:
    _received.append(signum)


def exit_code(default: int = signal.SIGINT) -> int:
    """The shell's code for work ended by the first stop signal this process received."""
    return 128 + (_received[0] if _received else default)


def _counted(signum, frame) -> None:
    """After the first stop: later ones are noted, not obeyed, so the clean-up runs to its end."""
    received(signum)


def _stop_exception(signum: int) -> KeyboardInterrupt:
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _raise_once(signum, frame) -> None:
    received(signum)
    for stop in STOP_SIGNALS:
        signal.signal(stop, _counted)
    if _importing:
        _deferred.append(signum)  # raised when the outermost import returns
        return
    raise _stop_exception(signum)


_importing = 0  # depth of the main thread's imports under way
_deferred: list[int] = []  # a stop that came during one
_plain_import = builtins.__import__


def _import_then_stop(name, globals=None, locals=None, fromlist=(), level=0):
    """`__import__`, with a stop signal that arrives meanwhile raised once the outermost import is done."""
    global _importing
    if threading.current_thread() is not threading.main_thread():
        return _plain_import(name, globals, locals, fromlist, level)
    _importing += 1
    try:
        return _plain_import(name, globals, locals, fromlist, level)
    finally:
        _importing -= 1
        if not _importing and _deferred:
            raise _stop_exception(_deferred.pop())


def raise_on_stop() -> None:
    """Outside the loops that hold a StopFlag, SIGINT raises KeyboardInterrupt and SIGTERM its twin
    `Terminated`, once: a second signal cannot cut the clean-up short; not in the middle of an
    import, though, but when it is done. The command line's entry point installs this, and with it
    `exit_stopped`'s guard."""
    for stop in STOP_SIGNALS:
        signal.signal(stop, _raise_once)
    if builtins.__import__ is not _import_then_stop:  # once, however often it is installed
        builtins.__import__ = _import_then_stop
        atexit.register(_exit_as_stopped)  # first registered, so it runs after every later atexit handler


_stop_code: list[int] = []  # the exit code of a stopped command, once decided


def exit_stopped(code: int) -> None:
    """Make sure the process ends with `code` (130 or 143) after its clean-up.

    CPython 3.11 marks a KeyboardInterrupt that ever left code run through its PyRun_* calls (an
    extension module's import, say torch's) as unhandled, even when it was caught above, and then
    ends the process by re-raising SIGINT on itself once finalised: a Ctrl-C during such an import
    made `fit-encoder` die by the signal (-2) after printing its line and asking for exit 130 (seen
    under load, one run in about twenty). With this, once every atexit handler has run, the
    process exits with `code` itself. Further stop signals are ignored from here on, so a second
    Ctrl-C cannot kill the exit either."""
    ignore_stop_signals()
    _stop_code[:] = [code]


def exit_interrupted() -> NoReturn:
    """A command's end by a stop: the one line, then 130 or 143 whatever arrives from here on."""
    code = exit_code()
    exit_stopped(code)
    sys.stderr.write(ERROR_PREFIX + "interrupted\n")
    sys.exit(code)


def _exit_as_stopped() -> None:
    if _stop_code:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_stop_code[0])


def ignore_stop_signals() -> None:
    """For worker processes whose parent decides when they stop (SubprocVecEnv's env workers): a
    Ctrl-C reaches the whole process group, and a worker that died of it would leave the parent
    unable to finish its step or its checkpoint."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)


class StopFlag:
    """Set by SIGINT or SIGTERM; checked between steps, so no write is ever cut in half.

    Used as a handler (`signal.signal(SIGINT, flag)`) or, for both signals at once, with `held()`;
    a second signal while the flag is held (a Ctrl-C during a checkpoint's write) is not obeyed."""

    def __init__(self) -> None:
        self.stopped = False
        self.signum: int | None = None

    def __call__(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
            received(signum)
        self.stopped = True

    def install(self) -> None:
        for signum in STOP_SIGNALS:
            signal.signal(signum, self)

    @contextlib.contextmanager
    def held(self) -> Iterator[StopFlag]:
        """The flag handles both stop signals inside the block; the previous handlers after it,
        unless a stop came: then the work is ending, and later signals stay noted, not obeyed."""
        previous = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
        self.install()
        try:
            yield self
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, self if self.stopped else handler)

    @property
    def signal_name(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name
