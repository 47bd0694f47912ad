"""The set-up of every process that a multiprocessing pool forks (index building, synthetic scenes)."""

from __future__ import annotations

import signal
import sys


def init_forked_worker() -> None:
    """Run first in each forked pool worker.

    Ctrl-C reaches the whole process group: the main process stops the pool, the workers ignore it
    and print nothing. One torch thread: a child forked after its parent ran a multi-threaded op
    inherits GNU OpenMP's thread-pool state without the threads, and its first parallel op (an MKL
    matmul, say) waits for them for ever: a silent hang, not an error. PyTorch's DataLoader workers
    use one thread for the same reason.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch = sys.modules.get("torch")  # a pool whose parent never imported torch has nothing to set
    if torch is not None:
        torch.set_num_threads(1)
