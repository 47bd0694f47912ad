"""Export a trained model for a static input shape: ``torch.export`` (.pt2) or ONNX (through ``torch.export``).

What is exported is the network, images + cameras -> raw head tensors, in fp32::

    inputs   images (B, N, 3, H, W) float32 normalised as the checkpoint's data section does
             intrinsics (B, N, 3, 3) of the (resized, padded) images, ego_from_cam (B, N, 4, 4),
             valid (B, N) bool (False for camera slots without an image)
    outputs  det<t>_<name> for each task group t and head (heatmap logits, reg, height, dim, rot, vel[, attr]),
             seg (B, 5, Hs, Ws) logits, in :attr:`ExportableEgo3RT.output_names` order

It is the static formulation of the forward (:mod:`ego3rt.model.graph`: every camera slot runs, the
MVAA is dense with a masked softmax, no host reads), traced by ``torch.export.export(strict=True)``.
Not exported: image decoding, resizing and normalisation (:mod:`ego3rt.inference.inputs`) and the
detection decoding (top-k, circle NMS: :mod:`ego3rt.postprocess`, which takes the outputs back through
:meth:`ExportableEgo3RT.unflatten`); they stay in Python.

ONNX: opset 18 (``GridSample`` is opset 16's 4-D op, bilinear, zeros padding, align_corners=0). TensorRT
has a GridSample layer from 8.6; several TensorRT 10.x releases are reported to return wrong GridSample
results at opset 20 (10.13), so we emit 18 and test against onnxruntime, not TensorRT (not installed here).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from ego3rt.errors import UserError
from ego3rt.geometry.camera_rig import CameraRig

ONNX_OPSET = 18
INPUT_NAMES = ("images", "intrinsics", "ego_from_cam", "valid")


class ExportableEgo3RT(nn.Module):
    """An Ego3RT with tensor inputs and a flat tuple of tensor outputs, for one (H, W) image size."""

    def __init__(self, model: nn.Module, image_size: tuple[int, int]) -> None:
        super().__init__()
        self.model, self.image_size = model, tuple(image_size)
        heads = model.det_head.tasks if model.det_head is not None else []
        self.det_names = [list(task.keys()) for task in heads]
        self.output_names = [f"det{t}_{name}" for t, names in enumerate(self.det_names) for name in names]
        if model.seg_head is not None:
            self.output_names.append("seg")

    def forward(self, images: Tensor, intrinsics: Tensor, ego_from_cam: Tensor, valid: Tensor) -> tuple[Tensor, ...]:
        out = self.model(images, CameraRig(intrinsics, ego_from_cam, self.image_size, valid), check=False)
        flat = [task[name] for task, names in zip(out.det, self.det_names) for name in names]
        return tuple(flat + ([out.seg] if out.seg is not None else []))

    def unflatten(self, outputs: list[Any] | tuple[Any, ...]) -> tuple[list[dict[str, Tensor]], Tensor | None]:
        """Outputs (tensors or numpy arrays, in ``output_names`` order) -> (det as ``Ego3RTOutput.det``, seg)."""
        tensors = [torch.as_tensor(o) for o in outputs]
        det, i = [], 0
        for names in self.det_names:
            det.append({name: tensors[i + j] for j, name in enumerate(names)})
            i += len(names)
        return det, tensors[i] if len(tensors) > i else None


def check_shape(cfg: Any, cameras: int, image_size: tuple[int, int]) -> None:
    """UserError unless ``cameras`` slots and ``image_size`` (W, H) are an input the model can take."""
    views = cfg.model.decoder.max_views
    if not 1 <= cameras <= views:
        raise UserError(f"--cameras {cameras}: expected 1..{views} (model.decoder.max_views)")
    divisor = max(32, cfg.data.pad_divisor)
    width, height = image_size
    if width <= 0 or height <= 0 or width % divisor or height % divisor:
        raise UserError(f"--image-size {width} {height}: expected W and H that are positive multiples of {divisor} "
                        f"(the backbone's stride 32 and data.pad_divisor), e.g. {max(divisor, round(width / divisor) * divisor)} "
                        f"{max(divisor, round(height / divisor) * divisor)}")


def default_image_size(cfg: Any) -> tuple[int, int] | None:
    """(W, H) of the network input when the data section fixes it (``data.resize_hw``), else None."""
    if cfg.data.resize_hw is None:
        return None
    from ego3rt.data.images import plan_geometry

    h, w = plan_geometry(tuple(cfg.data.resize_hw), cfg.data, train=False).padded_hw
    return w, h


def example_inputs(cameras: int, image_size: tuple[int, int], seed: int = 0) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Inputs of the export shapes: random images and the first ``cameras`` of the nuScenes n008 rig at (W, H)."""
    from ego3rt.geometry.rig_file import load_rig

    width, height = image_size
    rig = load_rig().resized(width, height)
    calib = [rig.cameras[i % len(rig.cameras)] for i in range(cameras)]
    k = torch.tensor([c.intrinsic for c in calib], dtype=torch.float32)[None]
    e = torch.stack([c.ego_from_sensor() for c in calib]).float()[None]
    images = torch.randn(1, cameras, 3, height, width, generator=torch.Generator().manual_seed(seed))
    return images, k, e, torch.ones(1, cameras, dtype=torch.bool)


def export_program(model: nn.Module, cfg: Any, cameras: int, image_size: tuple[int, int]):
    """(``torch.export.ExportedProgram`` of the static forward (strict), its :class:`ExportableEgo3RT`, example inputs)."""
    check_shape(cfg, cameras, image_size)
    wrapper = ExportableEgo3RT(model.eval(), (image_size[1], image_size[0])).eval()
    inputs = example_inputs(cameras, image_size)
    with torch.no_grad():
        program = torch.export.export(wrapper, inputs, strict=True)
    return program, wrapper, inputs


def export_onnx(program, wrapper: ExportableEgo3RT, path: str | Path, opset: int = ONNX_OPSET) -> Path:
    """Write the exported program as ONNX (``torch.onnx`` from the ExportedProgram); returns the path."""
    try:
        import onnxscript  # noqa: F401 - the exporter needs it
    except ImportError:
        raise UserError("--format onnx: needs the onnx and onnxscript packages (pip install 'ego3rt[export]')") from None
    with torch.no_grad():
        onnx_program = torch.onnx.export(program, input_names=list(INPUT_NAMES), output_names=wrapper.output_names,
                                         opset_version=opset, dynamo=True, verbose=False)
    path = Path(path)
    onnx_program.save(str(path))
    return path


def run_onnx(path: str | Path, inputs: tuple[Tensor, ...]) -> list[Any]:
    """Outputs of the ONNX file under onnxruntime's CPU provider (numpy arrays, ``output_names`` order)."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {name: x.numpy() for name, x in zip(INPUT_NAMES, inputs)})
