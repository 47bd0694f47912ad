"""BEV map segmentation IoU per class, accumulated over a whole split.

The reported number is the IoU at the fixed threshold 0.5 (a pixel is predicted when its
probability is > 0.5), with intersection and union summed over every pixel of every sample of the
split before dividing (not a mean of per-sample IoUs). A threshold sweep is reported beside it,
labelled as such; its per-class best threshold is chosen on the evaluated split itself, so it is
an optimistic upper bound, not a result.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from ego3rt.classes import MAP_CLASSES

DEFAULT_SWEEP = tuple(round(0.05 * i, 2) for i in range(2, 19))  # 0.10, 0.15, ..., 0.90


class SegmentationMeter:
    """Accumulates per-class intersection and union at the main threshold and at a sweep of thresholds.

    >>> meter = SegmentationMeter()
    >>> meter.update(torch.sigmoid(out.seg), batch.maps)  # (B, C, H, W) each, once per batch
    >>> meter.compute()["iou"]["drivable_area"]
    """

    def __init__(
        self, class_names: Sequence[str] = MAP_CLASSES, threshold: float = 0.5, sweep: Sequence[float] = DEFAULT_SWEEP
    ) -> None:
        self.class_names = tuple(class_names)
        self.threshold = float(threshold)
        self.thresholds = torch.tensor(sorted({self.threshold, *map(float, sweep)}), dtype=torch.float64)
        self.main_index = int((self.thresholds == self.threshold).nonzero()[0])
        shape = (len(self.thresholds), len(self.class_names))  # t c
        self.intersection = torch.zeros(shape, dtype=torch.float64)
        self.union = torch.zeros(shape, dtype=torch.float64)
        self.num_samples = 0

    @torch.no_grad()
    def update(self, probs: Tensor, target: Tensor, valid: Tensor | None = None) -> None:
        """Add one batch.

        probs: (B, C, H, W) probabilities in [0, 1]; target: (B, C, H, W) bool or {0, 1};
        valid: optional (B, 1 or C, H, W) bool, pixels to count (default all).
        """
        c = len(self.class_names)
        if probs.dim() != 4 or probs.shape[1] != c:
            raise ValueError(f"probs: expected shape (B, {c}, H, W), got {tuple(probs.shape)}")
        if target.shape != probs.shape:
            raise ValueError(f"target: expected shape {tuple(probs.shape)}, got {tuple(target.shape)}")
        truth = target.bool()
        if valid is not None:
            if valid.dim() != 4 or valid.shape[0] != probs.shape[0] or valid.shape[2:] != probs.shape[2:]:
                raise ValueError(f"valid: expected shape (B, 1 or {c}, H, W), got {tuple(valid.shape)}")
            valid = valid.bool().expand_as(truth)
            truth = truth & valid
        probs = probs.float()
        for t, threshold in enumerate(self.thresholds.tolist()):
            pred = probs > threshold  # b c h w
            if valid is not None:
                pred = pred & valid
            self.intersection[t] += (pred & truth).sum(dim=(0, 2, 3)).double().cpu()
            self.union[t] += (pred | truth).sum(dim=(0, 2, 3)).double().cpu()
        self.num_samples += probs.shape[0]

    def all_reduce(self) -> None:
        """Sum the counts over the processes of torch.distributed (no-op when not initialised)."""
        import torch.distributed as dist

        if not (dist.is_available() and dist.is_initialized()):
            return
        device = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else torch.device("cpu")
        counts = torch.cat([self.intersection.flatten(), self.union.flatten(), torch.tensor([float(self.num_samples)], dtype=torch.float64)])
        counts = counts.to(device)
        dist.all_reduce(counts)
        counts = counts.cpu()
        n = self.intersection.numel()
        self.intersection = counts[:n].reshape(self.intersection.shape)
        self.union = counts[n:2 * n].reshape(self.union.shape)
        self.num_samples = int(counts[-1])

    def iou(self) -> Tensor:
        """(T, C) IoU per threshold and class; NaN where a class is neither present nor predicted."""
        return torch.where(self.union > 0, self.intersection / self.union.clamp(min=1), torch.full_like(self.union, float("nan")))

    def compute(self) -> dict[str, Any]:
        """{"threshold": 0.5, "iou": {class: IoU}, "mIoU", "num_samples", "sweep": {"thresholds": [...],
        "iou": {class: [IoU per threshold]}, "best": {class: {"threshold", "iou"}}}} (NaN -> None)."""
        iou = self.iou()
        main = iou[self.main_index]
        present = main[~main.isnan()]
        best = {}
        for c, name in enumerate(self.class_names):
            column = iou[:, c]
            if column.isnan().all():
                best[name] = {"threshold": None, "iou": None}
            else:
                k = int(torch.nan_to_num(column, nan=-1.0).argmax())
                best[name] = {"threshold": float(self.thresholds[k]), "iou": float(column[k])}
        return {
            "threshold": self.threshold,
            "iou": {name: _num(main[c]) for c, name in enumerate(self.class_names)},
            "mIoU": _num(present.mean()) if present.numel() else None,
            "num_samples": self.num_samples,
            "sweep": {
                "note": "threshold sweep on the evaluated split itself (optimistic); the result is the IoU at 'threshold'",
                "thresholds": self.thresholds.tolist(),
                "iou": {name: [_num(v) for v in iou[:, c]] for c, name in enumerate(self.class_names)},
                "best": best,
            },
        }


def _num(value: Tensor) -> float | None:
    v = float(value)
    return None if v != v else v
