"""Numeric precision of a run: bf16 autocast where the hardware has it, fp32 where the maths needs it.

``train.precision`` / ``eval.precision``::

    "auto"  bf16 autocast on a CUDA device that supports bf16, and on a CPU with AMX or
            AVX512-BF16 units (``cpu_bf16_features``); fp32 everywhere else
    "bf16"  bf16 autocast; a one-line error on a device without bf16 support
    "fp32"  no autocast

Under bf16 autocast the convolutions and matmuls (the backbone, encoder and decoder projections,
BEV encoder, heads) run in bf16. What needs fp32 stays there, each at its owner:

* geometry: ``trace_back`` (projections into the cameras), the polar -> BEV resampling and the
  augmentation warp run inside :func:`full_precision` (``ego3rt.model.ego3rt``);
* the fused deformable sampling casts its inputs to fp32 (``ego3rt.model.fused_sampling``), so
  sampling locations and attention-weighted sums are fp32;
* the softmaxes of the attentions take fp32 logits;
* losses read the head outputs as fp32 (``ego3rt.train.losses``), decoding too.
"""

from __future__ import annotations

import contextlib
from functools import lru_cache

import torch

from ego3rt.errors import UserError

PRECISIONS = ("auto", "fp32", "bf16")


@lru_cache(maxsize=1)
def cpu_bf16_features() -> tuple[str, ...]:
    """The bf16 units of this CPU that oneDNN uses: a subset of ("amx_bf16", "avx512_bf16")."""
    found = []
    probes = {"amx_bf16": "_is_amx_tile_supported", "avx512_bf16": "_is_avx512_bf16_supported"}
    for name, probe in probes.items():
        check = getattr(torch.cpu, probe, None)
        if check is not None:
            try:
                if check():
                    found.append(name)
            except RuntimeError:  # a build without the probe's backend
                pass
    return tuple(found)


def bf16_supported(device: torch.device) -> tuple[bool, str]:
    """(whether bf16 autocast is fast on ``device``, what is missing when it is not)."""
    if device.type == "cuda":
        ok = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
        return ok, "" if ok else f"a CUDA device with bf16 support ({torch.cuda.get_device_name(device)} has none)"
    if device.type == "cpu":
        ok = bool(cpu_bf16_features())
        return ok, "" if ok else "a CPU with AMX-BF16 or AVX512-BF16 instructions (this CPU has neither)"
    return False, f"a CPU or CUDA device (got {device.type})"


def autocast_dtype(precision: str, device: torch.device | str, key: str = "train.precision") -> torch.dtype | None:
    """The autocast dtype of ``precision`` on ``device``: torch.bfloat16, or None for fp32.

    UserError when ``precision`` is "bf16" and the device lacks it (``key`` names the setting).
    """
    device = torch.device(device)
    if precision not in PRECISIONS:
        raise UserError(f"{key}: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "fp32":
        return None
    ok, missing = bf16_supported(device)
    if precision == "bf16" and not ok:
        raise UserError(f"{key}: bf16 needs {missing}; use 'auto' (fp32 here) or 'fp32'")
    return torch.bfloat16 if ok else None


def autocast(device: torch.device | str, dtype: torch.dtype | None) -> contextlib.AbstractContextManager:
    """Autocast to ``dtype`` on ``device``'s type, or nothing when ``dtype`` is None."""
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=dtype)


def full_precision(device: torch.device | str) -> contextlib.AbstractContextManager:
    """A region where autocast is off (inputs must then be cast to fp32 by the caller)."""
    return torch.autocast(torch.device(device).type, enabled=False)


def describe(dtype: torch.dtype | None) -> str:
    return "bf16" if dtype == torch.bfloat16 else "fp32"


def at_least_fp32(x: torch.Tensor) -> torch.Tensor:
    """``x`` in fp32 when it is a half type (bf16 / fp16); unchanged otherwise (fp32, fp64, integers)."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x
