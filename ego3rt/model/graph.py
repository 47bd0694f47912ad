"""When the forward pass must be a static graph: no data-dependent shapes, no host reads of tensor values.

Two formulations of the two data-dependent steps, with the same results:

=====================  =========================================  ==========================================
step                   eager on the CPU (fewest FLOPs)             static (compile, export, GPU)
=====================  =========================================  ==========================================
image features         backbone on the valid cameras only          backbone on every camera slot, padding
                       (boolean-mask gather)                       slots zeroed by the valid mask
MVAA                   sparse: only the visible (eye, view)        dense: every eye in every view of its
                       pairs (``nonzero``, per-camera segments     sample with a masked softmax, one fixed
                       read back to the host)                      segment per camera (fused sampling)
=====================  =========================================  ==========================================

The static formulation is chosen while ``torch.compile`` / ``torch.export`` trace the model, on any
device but the CPU (the documented "dense on GPU" choice: on a GPU a host read stalls the stream,
which costs more than the dense MVAA's extra samples; ``benchmarks/bench_mvaa.py`` measures the
two on the CPU), and inside :func:`force_static` (tests, benchmarks).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import Tensor

_FORCED = [False]


def static_shapes(like: Tensor) -> bool:
    """Whether the forward on ``like``'s device must use the static formulation (see the module docstring)."""
    return _FORCED[0] or torch.compiler.is_compiling() or like.device.type != "cpu"


@contextlib.contextmanager
def force_static(enabled: bool = True) -> Iterator[None]:
    """Use the static formulation in eager mode on the CPU too (to compare it with the eager one)."""
    previous = _FORCED[0]
    _FORCED[0] = enabled
    try:
        yield
    finally:
        _FORCED[0] = previous
