"""AdamW groups and the warm-up + cosine schedule against hand-computed values."""

from __future__ import annotations

import math

import pytest
from torch import nn

from ego3rt.config.loader import from_dict
from ego3rt.train.config import TrainConfig
from ego3rt.train.optim import build_optimizer, build_scheduler, lr_factor


def _model() -> nn.Module:
    model = nn.Sequential(nn.Linear(2, 3), nn.Linear(3, 1), nn.Linear(1, 1))
    model[2].requires_grad_(False)
    return model


def test_groups_backbone_slower_frozen_left_out() -> None:
    cfg = TrainConfig()
    model = _model()
    optimizer = build_optimizer(model, model[0].parameters(), cfg)
    groups = {g["name"]: g for g in optimizer.param_groups}
    assert groups["backbone"]["lr"] == pytest.approx(2.5e-5)
    assert groups["rest"]["lr"] == pytest.approx(2.5e-4)
    assert all(g["weight_decay"] == 0.01 for g in groups.values())
    assert [id(p) for p in groups["backbone"]["params"]] == [id(p) for p in model[0].parameters()]
    assert [id(p) for p in groups["rest"]["params"]] == [id(p) for p in model[1].parameters()]


def test_schedule_hand_values_every_group_to_its_own_minimum() -> None:
    cfg = TrainConfig()  # lr 2.5e-4, min 4e-5, warm-up 500 from 1/3
    total = 2000
    model = _model()
    optimizer = build_optimizer(model, model[0].parameters(), cfg)
    scheduler = build_scheduler(optimizer, total, cfg)
    seen = {}
    for step in range(total + 1):
        seen[step] = {g["name"]: g["lr"] for g in optimizer.param_groups}
        optimizer.step()
        scheduler.step()
    cosine_250 = (4e-5 + (2.5e-4 - 4e-5) * 0.5 * (1 + math.cos(math.pi * 250 / total))) / 2.5e-4
    assert seen[0]["rest"] == pytest.approx(2.5e-4 / 3, rel=1e-3)  # warm-up starts at 1/3 (cos(0) = 1)
    assert seen[250]["rest"] == pytest.approx(2.5e-4 * cosine_250 * (1 - (2 / 3) * 0.5), rel=1e-9)
    assert seen[1000]["rest"] == pytest.approx((2.5e-4 + 4e-5) / 2, rel=1e-9)  # cosine half-way
    assert seen[total]["rest"] == pytest.approx(4e-5, rel=1e-9)
    assert seen[total]["backbone"] == pytest.approx(4e-6, rel=1e-9)  # NOT 4e-5 (the authors' bug)
    backbone = [seen[s]["backbone"] for s in range(500, total + 1)]
    assert all(a >= b for a, b in zip(backbone, backbone[1:]))  # never rises after warm-up
    ratios = {seen[s]["backbone"] / seen[s]["rest"] for s in range(0, total + 1, 97)}
    assert max(ratios) == pytest.approx(min(ratios)) == pytest.approx(0.1)


def test_lr_factor_continuous_at_end_of_warmup() -> None:
    cfg = TrainConfig(warmup_steps=10)
    assert lr_factor(9, 100, cfg) < lr_factor(10, 100, cfg)
    assert lr_factor(10, 100, cfg) == pytest.approx(lr_factor(10, 100, TrainConfig(warmup_steps=0)))


def test_bad_train_config_names_the_field() -> None:
    from ego3rt.errors import UserError

    with pytest.raises(UserError, match="accumulate"):
        from_dict(TrainConfig, {"accumulate": 0}, "train")
    with pytest.raises(UserError, match="min_lr"):
        from_dict(TrainConfig, {"min_lr": 1.0}, "train")


def test_everything_frozen_is_refused() -> None:
    model = _model().requires_grad_(False)
    with pytest.raises(ValueError, match="no trainable"):
        build_optimizer(model, [], TrainConfig())


def test_fused_adamw_on_cpu_follows_the_default_update() -> None:
    """build_optimizer takes torch's fused AdamW on the CPU; twenty scheduled steps of it (two groups,
    weight decay) reach the weights torch's default per-tensor AdamW reaches, within fp32 rounding."""
    import torch

    cfg = TrainConfig(lr=1e-2, min_lr=1e-3, warmup_steps=5, weight_decay=0.05, backbone_lr_mult=0.5)
    torch.manual_seed(0)
    fused_model = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    plain_model = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    plain_model.load_state_dict(fused_model.state_dict())
    start = fused_model[0].weight.detach().clone()
    fused = build_optimizer(fused_model, fused_model[0].parameters(), cfg)
    assert fused.defaults["fused"] is True
    groups = [{"params": list(plain_model[0].parameters()), "lr": cfg.lr * 0.5, "weight_decay": cfg.weight_decay},
              {"params": list(plain_model[2].parameters()), "lr": cfg.lr, "weight_decay": cfg.weight_decay}]
    plain = torch.optim.AdamW(groups, lr=cfg.lr, weight_decay=cfg.weight_decay)
    schedules = [build_scheduler(fused, 20, cfg), build_scheduler(plain, 20, cfg)]
    x, y = torch.randn(16, 4), torch.randn(16, 2)
    for _ in range(20):
        for model, optimizer in ((fused_model, fused), (plain_model, plain)):
            optimizer.zero_grad()
            torch.nn.functional.mse_loss(model(x), y).backward()
            optimizer.step()
        for schedule in schedules:
            schedule.step()
    assert (fused_model[0].weight - start).abs().max() > 1e-3  # the steps moved the weights
    for a, b in zip(fused_model.parameters(), plain_model.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
