"""Ctrl-C and SIGTERM, one rule for every command: stop at the next safe point, finish the file
being written, exit 128 + the signal's number (130 for SIGINT, 143 for SIGTERM).

Long loops (collect's episodes, train's env steps) hold a `StopFlag` while they run: a signal only
sets it, the loop stops between two steps, and whatever is saved after that (the episode file's
footer, train's checkpoint) is written with the flag still held, so a second Ctrl-C cannot cut the
save in half. Elsewhere SIGINT raises KeyboardInterrupt and SIGTERM its twin `Terminated`, once, so
the same clean-up runs for both (temporary files removed, no half output) and a second signal
cannot interrupt it.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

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


def _raise_once(signum, frame) -> None:
    received(signum)
    for stop in STOP_SIGNALS:
        signal.signal(stop, _counted)
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def raise_on_stop() -> None:
    """Outside the loops that hold a StopFlag, SIGINT raises KeyboardInterrupt and SIGTERM its twin
    `Terminated`, once: a second signal cannot cut the clean-up short (the command line's entry
    point installs this)."""
    for stop in STOP_SIGNALS:
        signal.signal(stop, _raise_once)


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
