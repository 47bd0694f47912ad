"""The inference loop: a model over a split -> a results file and map-segmentation IoU.

Under torch.distributed every process runs its share of the split; predictions and IoU counts
are gathered to rank 0 by sample token (a DistributedSampler's padding repeats count once).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from ego3rt.eval.results import ResultsWriter
from ego3rt.eval.segmentation import SegmentationMeter

# out.det (the raw detection heads of one batch) -> one prediction per sample, each with
# boxes (K, 9) BEV frame, scores (K,), labels (K,), attributes (K,) (attribute access or keys).
Decoder = Callable[[Any], Sequence[Any]]


def _field(item: Any, name: str) -> Tensor | None:
    return item[name] if isinstance(item, Mapping) else getattr(item, name, None)


@torch.no_grad()
def run_inference(
    model: nn.Module,
    loader: Iterable[Any],
    device: torch.device | str,
    decode: Decoder | None,
    writer: ResultsWriter | None = None,
    meter: SegmentationMeter | None = None,
    progress: bool = False,
    dtype: torch.dtype | None = None,
) -> int:
    """Run ``model(images, cameras)`` over every Batch of ``loader``; returns the number of samples.

    Detections (when ``writer`` and ``decode`` are given and ``out.det`` exists) go into ``writer``
    in the global frame via each sample's ``global_from_bev``; segmentation (when ``meter`` is
    given, ``out.seg`` exists and the batch has ``maps``) is scored as sigmoid(out.seg) against
    ``batch.maps``. ``dtype``: autocast dtype (torch.bfloat16) or None for fp32 (see
    :mod:`ego3rt.precision`). The model is put in eval mode (and restored afterwards).
    """
    from tqdm import tqdm

    from ego3rt.precision import autocast

    device = torch.device(device)
    was_training = model.training
    model.eval()
    count = 0
    try:
        for batch in tqdm(loader, desc="inference", unit="batch", disable=not progress, leave=False):
            batch = batch.to(device)
            with autocast(device, dtype):
                out = model(batch.images, batch.cameras)
            det, seg = getattr(out, "det", None), getattr(out, "seg", None)
            if writer is not None and decode is not None and det:  # [] or None: no detection head
                predictions = decode(det)
                if len(predictions) != len(batch):
                    raise ValueError(f"decode: expected {len(batch)} predictions, one per sample, got {len(predictions)}")
                for token, g_from_b, pred in zip(batch.sample_tokens, batch.global_from_bev, predictions):
                    if token in writer.results:  # a repeat from the sampler's padding
                        continue
                    writer.add(token, _field(pred, "boxes"), _field(pred, "scores"), _field(pred, "labels"),
                               _field(pred, "attributes"), g_from_b)
            if meter is not None and seg is not None and batch.maps is not None:
                meter.update(torch.sigmoid(seg.float()), batch.maps, keys=batch.sample_tokens)
            count += len(batch)
    finally:
        model.train(was_training)
    return count


def gather_outputs(writer: ResultsWriter | None, meter: SegmentationMeter | None, info: Any) -> bool:
    """Gather every process's predictions and IoU counts into rank 0's writer and meter.

    info: :class:`ego3rt.train.distributed.DistInfo` (or None: one process). Returns True on rank 0.
    """
    if info is None or not info.enabled:
        return True
    from ego3rt.train.distributed import gather_to_main

    payload = (writer.results if writer is not None else None, meter.state() if meter is not None else None)
    gathered = gather_to_main(payload, info)
    if not info.is_main:
        return False
    for rank, (results, state) in enumerate(gathered):
        if rank == 0:
            continue
        if writer is not None and results:
            writer.merge({k: v for k, v in results.items() if k not in writer.results})
        if meter is not None and state is not None:
            meter.merge(state)
    return True
