"""Model settings (defaults: the authors' main configuration, see shared notes)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EyesConfig:
    rings: int = 80
    rays: int = 256
    height: float = 0.8


@dataclass(frozen=True)
class DecoderConfig:
    num_layers: int = 6


@dataclass(frozen=True)
class ModelConfig:
    embed_dim: int = 256
    eyes: EyesConfig = EyesConfig()
    decoder: DecoderConfig = DecoderConfig()
