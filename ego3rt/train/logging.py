"""Training logs: ``RUN/log.jsonl`` (one JSON object per logged step or evaluation) and TensorBoard.

Step records: ``{"kind": "train", "step", "epoch", "lr", "loss", <each named loss>, "samples_per_s"}``.
Evaluation records: ``{"kind": "eval", "step", "epoch", <metrics>}``. Only rank 0 writes.
On resume the records after the checkpoint's step are dropped, so the file reads as one run.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

LOG_NAME = "log.jsonl"


def read_log(path: Path) -> list[dict[str, Any]]:
    """The records of a ``log.jsonl`` (a torn last line, from a crash, is skipped)."""
    records = []
    for line in Path(path).read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


def _plain(value: Any) -> Any:
    if hasattr(value, "item"):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # JSON has no NaN; keep it readable
    return value


class RunLogger:
    """Writes log records on the main process; a no-op elsewhere."""

    def __init__(self, run_dir: Path, enabled: bool = True, resume_step: int | None = None, tensorboard: bool = True) -> None:
        self.enabled = enabled
        self.path = Path(run_dir) / LOG_NAME
        self._writer = None
        if not enabled:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if resume_step is None:
            self.path.write_text("")
        elif self.path.exists():
            self._truncate_after(resume_step)
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # an optional extra: pip install 'ego3rt[tensorboard]'
                warnings.warn("tensorboard is not installed (pip install 'ego3rt[tensorboard]'): "
                              f"the run logs to {self.path} only", stacklevel=2)
                return
            self._writer = SummaryWriter(str(Path(run_dir) / "tensorboard"), purge_step=None if resume_step is None else resume_step + 1)

    def _truncate_after(self, step: int) -> None:
        kept = [r for r in read_log(self.path) if int(r.get("step", 0)) <= step]
        temporary = self.path.with_name(f".{LOG_NAME}.tmp-{os.getpid()}")
        temporary.write_text("".join(json.dumps(r) + "\n" for r in kept))
        os.replace(temporary, self.path)

    def log(self, kind: str, step: int, epoch: int, values: dict[str, Any]) -> None:
        if not self.enabled:
            return
        record = {"kind": kind, "step": step, "epoch": epoch, **{k: _plain(v) for k, v in values.items()}}
        with open(self.path, "a") as handle:
            handle.write(json.dumps(record) + "\n")
        if self._writer is not None:
            for key, value in record.items():
                if key not in ("kind", "step", "epoch") and isinstance(value, (int, float)) and not isinstance(value, bool):
                    self._writer.add_scalar(f"{kind}/{key}", value, step)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
