"""Parameter counts per module of a preset's model.

    python -m ego3rt.model.summary --config main [--set model.eyes.rings=64 ...]
"""

from __future__ import annotations

import argparse

from torch import nn

# The top-level modules of Ego3RT, in pipeline order, and the finer parts worth listing.
PARTS = (
    ("image_features.backbone", "backbone"),
    ("image_features.projections", "scale projections"),
    ("image_features.layers", "image encoder"),
    ("image_features.level_embedding", "level embedding"),
    ("depth_head", "depth head (training only unless gated)"),
    ("perspective_head", "perspective head (training only)"),
    ("eyes", "eye embeddings"),
    ("decoder", "back tracing decoder"),
    ("lift", "lss / oft view transform"),
    ("bev_encoder", "BEV encoder"),
    ("det_head", "detection head"),
    ("seg_head", "segmentation head"),
)


def parameter_counts(model: nn.Module) -> dict[str, int]:
    """Parameters per part of :data:`PARTS` (dotted prefix of the parameter names) plus 'total'."""
    counts = {name: 0 for _, name in PARTS}
    for key, p in model.named_parameters():
        for prefix, name in PARTS:
            if key == prefix or key.startswith(prefix + "."):
                counts[name] += p.numel()
                break
        else:
            raise KeyError(f"parameter {key} belongs to no part of the summary")
    counts["total"] = sum(p.numel() for p in model.parameters())
    return counts


def format_counts(counts: dict[str, int]) -> str:
    width = max(len(k) for k in counts)
    return "\n".join(f"{name:<{width}}  {n / 1e6:9.3f} M" for name, n in counts.items())


def main(argv: list[str] | None = None) -> int:
    from ego3rt.config import load_run_config
    from ego3rt.model import build_model

    parser = argparse.ArgumentParser(description="print the parameter count of every module of a preset's model")
    parser.add_argument("--config", default="main")
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    args = parser.parse_args(argv)
    print(format_counts(parameter_counts(build_model(load_run_config(args.config, args.overrides)))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
