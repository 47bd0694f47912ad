"""A Ctrl-C that cannot be lost on the way to a commit point.

Python turns SIGINT into a KeyboardInterrupt raised wherever the main thread happens to be. If
that is a ``__del__`` method, a weakref or garbage-collection callback (multiprocessing's pools
and finalizers run many), Python prints "Exception ignored" and carries on: the command would
finish and exit 0 although the user pressed Ctrl-C. :func:`install` replaces the handler by one
that also remembers the interrupt; code about to make its output final (rename a dataset, a
checkpoint or a results file into place) calls :func:`raise_if_interrupted` first, so a swallowed
interrupt still stops the run before anything looks complete.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType

_seen = False


def _handler(signum: int, frame: FrameType | None) -> None:
    global _seen
    _seen = True
    raise KeyboardInterrupt


def install() -> None:
    """Forget earlier interrupts; use the remembering handler for SIGINT (main thread only)."""
    reset()
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _handler)


def interrupted() -> bool:
    """Whether a SIGINT reached this process since :func:`install` (or :func:`reset`)."""
    return _seen


def reset() -> None:
    global _seen
    _seen = False


def raise_if_interrupted() -> None:
    """KeyboardInterrupt if a SIGINT arrived earlier, even one whose exception was swallowed."""
    if _seen:
        raise KeyboardInterrupt
