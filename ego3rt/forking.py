"""The processes ego3rt forks: multiprocessing pools (index building, synthetic scenes) and their workers'
set-up, and the SIGTERM of DataLoader workers."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time

from ego3rt import interrupts

PARENT_POLL_S = 0.5
_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


@contextlib.contextmanager
def forked_pool(workers: int):
    """A fork-started ``multiprocessing.Pool`` of ``workers`` processes set up by :func:`init_forked_worker`.

    Ctrl-C and SIGTERM are blocked while the pool forks: one that arrives mid-fork would otherwise
    raise inside the interpreter's at-fork hooks (parent or child), where Python prints it as
    "Exception ignored" with a traceback. Held back, it reaches the parent right after the pool
    exists (and is ignored by the workers), so the command stops on the usual one line.
    """
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        pool = multiprocessing.get_context("fork").Pool(workers, initializer=init_forked_worker, initargs=(mask,))
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        raise
    with pool:  # a signal held back is raised by the unblocking, inside the block: the pool is terminated
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        yield pool


def init_forked_worker(signal_mask: set[int] | None = None) -> None:
    """Run first in each forked pool worker.

    Ctrl-C reaches the whole process group: the main process stops the pool, the workers ignore it
    and print nothing. SIGTERM goes back to its default (the parent's handler, inherited by the
    fork, would raise KeyboardInterrupt inside a task and print its traceback when the pool
    terminates its workers). A worker whose parent is gone (killed with SIGKILL, say) exits at once
    and silently: it would otherwise finish its task and die on a traceback of a broken pipe.

    One torch thread: a child forked after its parent ran a multi-threaded op inherits GNU OpenMP's
    thread-pool state without the threads, and its first parallel op (an MKL matmul, say) waits for
    them for ever: a silent hang, not an error. PyTorch's DataLoader workers use one thread for the
    same reason.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # writing to a dead parent ends the worker quietly
    interrupts.reset()  # a signal the parent had seen is not this worker's
    if signal_mask is not None:  # the mask of the thread that made the pool (forked_pool blocked the stop signals)
        signal.pthread_sigmask(signal.SIG_SETMASK, signal_mask)
    parent = os.getppid()
    threading.Thread(target=_exit_when_orphaned, args=(parent,), name="ego3rt-parent-watch", daemon=True).start()
    torch = sys.modules.get("torch")  # a pool whose parent never imported torch has nothing to set
    if torch is not None:
        torch.set_num_threads(1)


def _exit_when_orphaned(parent: int) -> None:
    """Poll the parent's pid; once this process was re-parented, end it without clean-up."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def exit_quietly_on_sigterm() -> None:
    """In a DataLoader worker: end at once with status 0 on SIGTERM, whoever sent it.

    PyTorch's worker handler does so only for a SIGTERM from the main process; one sent to the whole
    process group (``kill -TERM -PGID``, ``timeout``, a scheduler stopping a job) kills the worker by
    the signal, and the main process, stopping on the same signal, then prints "Exception ignored ...
    DataLoader worker is killed by signal: Terminated" with a traceback from the iterator's
    ``__del__``. A worker that ends alone (the main process still running) is still noticed there: the
    main process raises when its next batch does not come.
    """
    signal.signal(signal.SIGTERM, lambda signum, frame: os._exit(0))


def quiet_when_the_parent_goes() -> None:
    """In a DataLoader worker: no traceback from a connection the main process dropped.

    A worker hands its batches' shared memory to the main process over ``multiprocessing``'s
    resource sharer, a thread that reports its failures through ``sys.excepthook``. When the main
    process stops (a SIGTERM to it alone) while fetching one, that thread printed "Traceback ...
    resource_sharer.py ... accept" under the command's one-line error. Connection errors (OSError,
    EOFError) are silent in a worker; a worker's real failures reach the main process as exceptions
    of its batches, not through this hook.
    """
    default = sys.excepthook

    def hook(kind, value, traceback):
        if not issubclass(kind, (OSError, EOFError)):
            default(kind, value, traceback)

    sys.excepthook = hook
