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
        self.truth = torch.zeros(2, len(self.class_names), dtype=torch.float64)  # (ground-truth pixels, pixels counted) per class
        self.num_samples = 0  # samples added without keys
        self._per_sample: dict[str, tuple[Tensor, Tensor, Tensor]] = {}  # key -> (t c, t c, 2 c)

    @torch.no_grad()
    def update(self, probs: Tensor, target: Tensor, valid: Tensor | None = None, keys: Sequence[str] | None = None) -> None:
        """Add one batch.

        probs: (B, C, H, W) probabilities in [0, 1]; target: (B, C, H, W) bool or {0, 1};
        valid: optional (B, 1 or C, H, W) bool, pixels to count (default all);
        keys: optional B sample tokens: a sample seen again (a DistributedSampler pads its last
        batch with repeats) is counted once, in this meter and in :meth:`merge`.
        """
        c = len(self.class_names)
        if probs.dim() != 4 or probs.shape[1] != c:
            raise ValueError(f"probs: expected shape (B, {c}, H, W), got {tuple(probs.shape)}")
        if target.shape != probs.shape:
            raise ValueError(f"target: expected shape {tuple(probs.shape)}, got {tuple(target.shape)}")
        if keys is not None and len(keys) != probs.shape[0]:
            raise ValueError(f"keys: expected {probs.shape[0]} sample tokens, got {len(keys)}")
        if valid is not None and (valid.dim() != 4 or valid.shape[0] != probs.shape[0] or valid.shape[1] not in (1, c)
                                  or valid.shape[2:] != probs.shape[2:]):
            raise ValueError(f"valid: expected shape (B, 1 or {c}, H, W), got {tuple(valid.shape)}")
        inter_btc, union_btc, truth_b2c = self._counts(probs, target.bool(), valid)  # b t c, b t c, b 2 c
        if keys is None:
            self.intersection += inter_btc.sum(0)
            self.union += union_btc.sum(0)
            self.truth += truth_b2c.sum(0)
            self.num_samples += probs.shape[0]
        else:
            for key, i, u, g in zip(keys, inter_btc, union_btc, truth_b2c):
                self._per_sample.setdefault(key, (i, u, g))

    def _counts(self, probs: Tensor, truth: Tensor, valid: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """Intersection and union (B, T, C) at every threshold in one pass, and (B, 2, C): the ground-truth
        pixels and the pixels counted of each class.

        Each pixel's probability is bucketed between the sorted thresholds (float64, so that
        "p > t" is exact); a pixel is predicted at threshold k when its bucket is above k, so the
        counts at every threshold are suffix sums of one histogram per (sample, class, truth).
        """
        b, c = probs.shape[:2]
        t = len(self.thresholds)
        bucket = torch.bucketize(probs.double().contiguous(), self.thresholds.to(probs.device))  # b c h w, in [0, T]
        key = ((torch.arange(b * c, device=probs.device).view(b, c, 1, 1) * 2 + truth.long()) * (t + 1) + bucket)
        if valid is not None:
            key = key[valid.bool().expand_as(truth)]
        hist = torch.bincount(key.flatten(), minlength=b * c * 2 * (t + 1)).double().cpu().view(b, c, 2, t + 1)
        above = hist.flip(-1).cumsum(-1).flip(-1)[..., 1:]  # b c 2 t: pixels with p > threshold k
        inter = above[:, :, 1]  # b c t
        union = hist[:, :, 1].sum(-1, keepdim=True) + above[:, :, 0]
        truth_pixels = torch.stack([hist[:, :, 1].sum(-1), hist.sum((-2, -1))], dim=1)  # b 2 c
        return inter.transpose(1, 2), union.transpose(1, 2), truth_pixels

    def state(self) -> dict[str, Any]:
        """Picklable counts, to gather from other processes and :meth:`merge`."""
        return {"intersection": self.intersection, "union": self.union, "truth": self.truth, "num_samples": self.num_samples,
                "per_sample": dict(self._per_sample)}

    def merge(self, state: dict[str, Any]) -> None:
        """Add the counts of another meter's :meth:`state` (keyed samples already seen are skipped)."""
        self.intersection = self.intersection + state["intersection"]
        self.union = self.union + state["union"]
        self.truth = self.truth + state["truth"]
        self.num_samples += state["num_samples"]
        for key, counts in state["per_sample"].items():
            self._per_sample.setdefault(key, counts)

    def _all_counts(self) -> tuple[Tensor, Tensor, Tensor]:
        inter, union, truth = self.intersection.clone(), self.union.clone(), self.truth.clone()
        for i, u, g in self._per_sample.values():
            inter += i
            union += u
            truth += g
        return inter, union, truth

    def iou(self) -> Tensor:
        """(T, C) IoU per threshold and class; NaN where a class is neither present nor predicted."""
        inter, union, _ = self._all_counts()
        return _iou(inter, union)

    def compute(self) -> dict[str, Any]:
        """{"threshold": 0.5, "iou": {class: IoU}, "mIoU", "num_samples", "sweep": {"thresholds": [...],
        "iou": {class: [IoU per threshold]}, "best": {class: {"threshold", "iou"}}}} (NaN -> None)."""
        inter, union, truth = self._all_counts()  # once: the per-sample counts are summed here
        iou = _iou(inter, union)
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
            "num_samples": self.num_samples + len(self._per_sample),
            # the share of each class's counted pixels that are ground truth: 0 means any predicted pixel is a
            # false positive, so the class's IoU is 0 (or None when nothing is predicted either)
            "truth_fraction": {name: _num(truth[0, c] / truth[1, c]) if truth[1, c] > 0 else None
                               for c, name in enumerate(self.class_names)},
            "sweep": {
                "note": "threshold sweep on the evaluated split itself (optimistic); the result is the IoU at 'threshold'",
                "thresholds": self.thresholds.tolist(),
                "iou": {name: [_num(v) for v in iou[:, c]] for c, name in enumerate(self.class_names)},
                "best": best,
            },
        }


def _iou(inter: Tensor, union: Tensor) -> Tensor:
    """IoU of counts; NaN where the union is empty (a class neither present nor predicted)."""
    return torch.where(union > 0, inter / union.clamp(min=1), torch.full_like(union, float("nan")))


def _num(value: Tensor) -> float | None:
    v = float(value)
    return None if v != v else v
