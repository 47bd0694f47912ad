"""A Ctrl-C or a SIGTERM that cannot be lost on the way to a commit point.

Python turns SIGINT into a KeyboardInterrupt raised wherever the main thread happens to be. If
that is a ``__del__`` method, a weakref or garbage-collection callback (multiprocessing's pools
and finalizers run many), Python prints "Exception ignored" and carries on: the command would
finish and exit 0 although the user pressed Ctrl-C. :func:`install` replaces the handler by one
that also remembers the interrupt; code about to make its output final (rename a dataset, a
checkpoint or a results file into place) calls :func:`raise_if_interrupted` first, so a swallowed
interrupt still stops the run before anything looks complete.

SIGTERM (``kill PID``, a batch scheduler's time limit, ``docker stop``) takes the same path. By
default it would end the process where it stands: no message, and the workers of a pool it had
forked, which wait for their parent, would print tracebacks of broken pipes.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType

_DEFAULTS = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}  # the signals handled
_seen: int | None = None  # the first signal received since install()


def _handler(signum: int, frame: FrameType | None) -> None:
    global _seen
    if _seen is None:
        _seen = signum
    raise KeyboardInterrupt


def install() -> None:
    """Forget earlier interrupts; use the remembering handler for SIGINT and SIGTERM (main thread only).

    A signal someone else handles (a test runner, an embedding application) is left to them.
    """
    reset()
    if threading.current_thread() is not threading.main_thread():
        return
    for signum, default in _DEFAULTS.items():
        if signal.getsignal(signum) is default:
            signal.signal(signum, _handler)


def interrupted() -> bool:
    """Whether a SIGINT or SIGTERM reached this process since :func:`install` (or :func:`reset`)."""
    return _seen is not None


def exit_status() -> tuple[str, int]:
    """The one-line message and the exit code for the interrupt received: SIGINT 130, SIGTERM 143."""
    if _seen == signal.SIGTERM:
        return "terminated (SIGTERM)", 128 + signal.SIGTERM
    return "interrupted", 128 + signal.SIGINT


def reset() -> None:
    global _seen
    _seen = None


def raise_if_interrupted() -> None:
    """KeyboardInterrupt if a signal arrived earlier, even one whose exception was swallowed."""
    if _seen is not None:
        raise KeyboardInterrupt
