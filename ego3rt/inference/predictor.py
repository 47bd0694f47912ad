"""``ego3rt.Predictor``: a trained checkpoint as a function of images + calibration -> boxes and BEV maps.

    predictor = Predictor.from_checkpoint("runs/tiny")               # a run folder or one checkpoint
    prediction = predictor(images, "my_rig.json")                    # list of H x W x 3 uint8 RGB images
    prediction.boxes, prediction.scores, prediction.class_names      # ego frame, best first
    prediction.map_probabilities                                     # (5, Hs, Ws) on the seg grid

The images are prepared exactly as the checkpoint's ``data`` section prepares an evaluation sample
(:mod:`ego3rt.inference.inputs`), cameras go into their training slots by name (missing ones are
masked), the model runs once without host synchronisation inside its forward (the cameras are
checked here, at the boundary), and decoding is :mod:`ego3rt.postprocess`, as in evaluation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ego3rt.errors import UserError
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.inference.inputs import CameraInput, camera_inputs, network_input
from ego3rt.inference.prediction import Prediction

DEVICES = ("auto", "cpu", "cuda")


class Predictor:
    """A model in eval mode with its run config; call it on one frame's images and calibration.

    cameras: the checkpoint's camera slots (``data.cameras``), the names a rig's cameras are matched to.
    dtype: the autocast dtype (torch.bfloat16) or None (fp32).
    """

    def __init__(self, model: torch.nn.Module, cfg: Any, device: torch.device, dtype: torch.dtype | None) -> None:
        from ego3rt.eval.model_io import decoder_for

        self.model, self.cfg, self.device, self.dtype = model.eval(), cfg, torch.device(device), dtype
        self.cameras: tuple[str, ...] = tuple(cfg.data.cameras)
        self.decode = decoder_for(cfg) if getattr(model, "det_head", None) is not None else None

    @classmethod
    def from_checkpoint(cls, run_or_checkpoint: str | Path, device: str = "auto", precision: str = "auto",
                        overrides: list[str] | tuple[str, ...] = ()) -> "Predictor":
        """Load ``RUN`` (its newest complete checkpoint) or one checkpoint folder of ``ego3rt train``.

        device: "auto" (CUDA when available), "cpu" or "cuda". precision: "auto" (the checkpoint's
        ``eval.precision`` on this device: bf16 autocast where the device has fast bf16, else fp32),
        "fp32" or "bf16" (UserError on a device without it). overrides: ``eval.KEY=VALUE`` items
        (the decode settings, say), as ``--set`` takes them.
        """
        from ego3rt.eval.model_io import load_trained_model, with_eval_overrides
        from ego3rt.precision import PRECISIONS, autocast_dtype
        from ego3rt.train.distributed import pick_device

        if device not in DEVICES:
            raise UserError(f"device: expected one of {', '.join(DEVICES)}, got {device!r}")
        if precision not in PRECISIONS:
            raise UserError(f"precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
        torch_device = pick_device(device)
        model, cfg, _ = load_trained_model(run_or_checkpoint, None, torch_device)
        cfg = with_eval_overrides(cfg, overrides)
        dtype = autocast_dtype(cfg.eval.precision if precision == "auto" else precision, torch_device,
                               "eval.precision" if precision == "auto" else "precision")
        return cls(model, cfg, torch_device, dtype)

    # ---- the three ways in ------------------------------------------------------------------------
    def __call__(self, images: Any, rig: Any, names: list[str] | None = None) -> Prediction:
        """One frame: images (list in the rig's camera order, or mapping name -> image) of any size,
        each (H, W, 3) uint8 RGB; rig: a rig JSON path / RigSpec, a CameraRig (B = 1, ``names`` or the
        training order), or a mapping name -> {"intrinsics", "ego_from_camera"}. Cameras may be fewer
        than at training and in any order. UserError (one line) on anything that does not fit."""
        return self.predict_cameras(camera_inputs(images, rig, self.cameras, names))

    def from_nuscenes(self, dataroot: str | Path, sample_token: str, version: str | None = None) -> Prediction:
        """One sample of a nuScenes-format root, with its own calibration and poses (boxes in its BEV frame)."""
        from ego3rt.data.images import read_image
        from ego3rt.data.records import sample_record
        from ego3rt.eval.devkit import open_nuscenes, version_for

        root = Path(dataroot)
        version = version_for(root, self.cfg.data.version, version)
        nusc = open_nuscenes(root, version)
        try:
            nusc.get("sample", sample_token)
        except KeyError:
            raise UserError(f"sample_token: {sample_token!r} is not a sample of {root / version}") from None
        record = sample_record(nusc, sample_token, self.cameras, self.cfg.grid.det, allow_missing=True)
        cameras = [CameraInput(cam["channel"], read_image(root / cam["filename"], cam["hw"]), cam["intrinsic"], cam["bev_from_cam"])
                   for cam in record["images"]]
        return self.predict_cameras(cameras, sample_token=sample_token, global_from_ego=record["global_from_bev"])

    def predict_cameras(self, cameras: list[CameraInput], sample_token: str | None = None,
                        global_from_ego: Tensor | None = None) -> Prediction:
        """The prediction of one frame's cameras (see :func:`ego3rt.inference.inputs.camera_inputs`)."""
        images, rig = network_input(cameras, self.cfg.data, self.cameras)
        try:
            rig.validate()  # once, here: the forward then reads no tensor value on the host
        except ValueError as error:
            raise UserError(f"rig: {error}") from None
        out = self.forward(images, rig)
        detections = None
        if self.decode is not None and out.det:
            found = self.decode(out.det)[0]
            detections = {name: getattr(found, name).cpu() for name in ("boxes", "scores", "labels", "attributes")}
        probabilities = None if out.seg is None else torch.sigmoid(out.seg[0].float()).cpu()
        names = tuple(cam.name for cam in sorted(cameras, key=lambda c: self.cameras.index(c.name)))
        return Prediction(detections, probabilities, self.cfg.grid.det, self.cfg.grid.seg, "ego",
                          global_from_ego, sample_token, names)

    def forward(self, images: Tensor, rig: CameraRig):
        """The raw network outputs (:class:`ego3rt.model.Ego3RTOutput`) of prepared inputs, without checks."""
        from ego3rt.precision import autocast

        with torch.no_grad(), autocast(self.device, self.dtype):
            return self.model(images.to(self.device), rig.to(self.device), check=False)
