"""A small stand-in for the model/data/losses, to test the training loop alone.

Also a script for torchrun: ``torchrun --nproc_per_node=2 tests/test_train_standin.py OUT [KEY=VALUE ...]``
trains the stand-in into OUT with the given train-config overrides.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, TensorDataset

from ego3rt.config.loader import from_dict
from ego3rt.config.schema import Config
from ego3rt.train.parts import TrainParts

N_SAMPLES = 8


class StandIn(nn.Module):
    def __init__(self, dropout: float) -> None:
        super().__init__()
        self.backbone = nn.Linear(4, 16)
        self.head = nn.Sequential(nn.ReLU(), nn.LayerNorm(16), nn.Dropout(dropout), nn.Linear(16, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # b 4 -> b 2
        return self.head(self.backbone(x))


def dataset(split: str) -> TensorDataset:
    generator = torch.Generator().manual_seed(123 if split == "train" else 456)
    x = torch.randn(N_SAMPLES, 4, generator=generator)
    y = torch.stack([x[:, 0] * 2 - x[:, 1], x[:, 2] * x[:, 3]], dim=1)
    return TensorDataset(x, y)


def build_loader(cfg, split, train, batch_size, workers, distributed) -> DataLoader:
    world = torch.distributed.get_world_size() if distributed else 1
    rank = torch.distributed.get_rank() if distributed else 0
    data = dataset(split)
    sampler = DistributedSampler(data, num_replicas=world, rank=rank, shuffle=train, seed=cfg.train.seed)
    return DataLoader(data, batch_size=batch_size, sampler=sampler, num_workers=workers)


def losses(model, batch, device, cfg) -> dict[str, torch.Tensor]:
    x, y = (t.to(device) for t in batch)
    out = model(x)
    return {"mse": ((out - y) ** 2).mean(), "l1": 0.1 * (out - y).abs().mean()}


def evaluate(model, cfg, info, run_dir, step):
    if not info.is_main:
        return None
    model.eval()
    x, y = dataset("val").tensors
    with torch.no_grad():
        return {"neg_mse": -((model(x) - y) ** 2).mean().item()}


def standin_parts(dropout: float = 0.1, losses_fn=losses, with_eval: bool = True) -> TrainParts:
    return TrainParts(
        build_model=lambda cfg: StandIn(dropout),
        build_loader=build_loader,
        losses=losses_fn,
        backbone_parameters=lambda model: model.backbone.parameters(),
        freeze=lambda model, mode: None,
        evaluate=evaluate if with_eval else None,
        score=lambda metrics: metrics["neg_mse"],
    )


def standin_config(**train) -> Config:
    base = {"workers": 0, "progress": False, "warmup_steps": 3, "lr": 1e-2, "min_lr": 1e-3, "log_every": 1, "epochs": 3}
    return from_dict(Config, {"train": {**base, **train}})


def weights(path: Path) -> dict[str, torch.Tensor]:
    from ego3rt.train.checkpoint import load_checkpoint

    return load_checkpoint(path, with_train_state=False, prefer="last")[1]["model"]


def test_standin_learns(tmp_path: Path) -> None:
    from ego3rt.train.loop import train

    cfg = standin_config(epochs=1, eval_every=0)
    before = weights(train(cfg, tmp_path / "short", parts=standin_parts()))
    cfg = standin_config(epochs=40, eval_every=0, log_every=0)
    after = weights(train(cfg, tmp_path / "long", parts=standin_parts()))
    assert before.keys() == after.keys()
    model = StandIn(0.0)
    x, y = dataset("train").tensors
    errors = []
    for state in (before, after):
        model.load_state_dict(state)
        errors.append(((model.eval()(x) - y) ** 2).mean().item())
    assert errors[1] < 0.5 * errors[0]


if __name__ == "__main__":
    from ego3rt.train.loop import train

    out, overrides = Path(sys.argv[1]), dict(item.split("=", 1) for item in sys.argv[2:])
    config = standin_config(**{k: float(v) if "." in v else int(v) for k, v in overrides.items()})
    train(config, out, parts=standin_parts(dropout=0.0))
