"""Do a trained model's heads read a mirrored BEV? The devkit's scores of one pass per BEV mirror.

The BEV mirror of the authors' augmentation flips the BEV features and the boxes, not the images. This
benchmark runs a checkpoint's view transform once per sample and its BEV encoder and heads on the BEV
as it is ("none"), mirrored in x ("x": front/back) and mirrored in y ("y": left/right), maps each
pass's outputs back (:mod:`ego3rt.eval.mirrored`) and scores every pass by the devkit on one split.
A model that has learned to read mirrored BEVs scores the three about equally; one whose heading
comes out of the "x" pass turned round (orientation error near pi for a class) has not.

    python benchmarks/bench_mirrors.py --checkpoint RUN --data ROOT [--split synth_val] [--out DIR]

Writes DIR/mirrors.json, DIR/mirrors.md and DIR/<mirror>/{results,metrics}.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ORIENTED = ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "motorcycle", "bicycle")


def _parse_mirrors(text: str) -> list[str]:
    from ego3rt.errors import UserError
    from ego3rt.eval.mirrored import MIRROR_DIMS

    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names or any(n not in MIRROR_DIMS for n in names):
        raise UserError(f"--mirrors: expected some of {', '.join(MIRROR_DIMS)} separated by commas, got {text!r}")
    return names


def _row(mirror: str, metrics: dict) -> dict:
    det = metrics["detection"]
    per_class = det["per_class"]
    return {"mirror": mirror, **{k: det[k] for k in ("mAP", "NDS", "mATE", "mAOE", "mAVE", "mAAE")},
            "AOE": {c: per_class[c]["AOE"] for c in ORIENTED}, "AVE": {c: per_class[c]["AVE"] for c in ORIENTED}}


def _table(rows: list[dict]) -> str:
    def f(x):
        return "n/a" if x is None else f"{x:.3f}"

    lines = ["| mirror | mAP | NDS | mATE | mAOE | mAVE | " + " | ".join(f"AOE {c}" for c in ORIENTED) + " |",
             "|" + "---|" * (6 + len(ORIENTED))]
    for r in rows:
        lines.append(f"| {r['mirror']} | " + " | ".join(f(r[k]) for k in ("mAP", "NDS", "mATE", "mAOE", "mAVE"))
                     + " | " + " | ".join(f(r["AOE"][c]) for c in ORIENTED) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from ego3rt.errors import UserError

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a run of `ego3rt train` or one of its checkpoints")
    parser.add_argument("--data", type=Path, required=True, help="nuScenes-format data root")
    parser.add_argument("--version", default=None, help="table folder under --data (default: the only one)")
    parser.add_argument("--split", default="synth_val")
    parser.add_argument("--mirrors", default="none,x,y", help="passes to score: some of none, x, y")
    parser.add_argument("--out", type=Path, default=Path("runs/bench/mirrors"))
    args = parser.parse_args(argv)
    try:
        from dataclasses import replace

        from ego3rt.eval.devkit import version_for
        from ego3rt.eval.mirrored import MirroredPass
        from ego3rt.eval.model_io import decoder_for, load_trained_model
        from ego3rt.eval.pipeline import evaluate_model
        from ego3rt.eval.results import finite_json, write_json
        from ego3rt.outputs import check_output_dir
        from ego3rt.train.distributed import pick_device

        mirrors = _parse_mirrors(args.mirrors)
        check_output_dir(args.out, "--out")  # creates nothing; before the work that fills it
        device = pick_device("auto", 0)
        model, cfg, state = load_trained_model(args.checkpoint, str(args.data), device)
        if not cfg.model.det_head:
            raise UserError(f"--checkpoint: {args.checkpoint} has no detection head to score")
        cfg = replace(cfg, data=replace(cfg.data, version=version_for(args.data, cfg.data.version, args.version)))
        try:
            passes = [(m, MirroredPass(model, m)) for m in mirrors]
        except ValueError as error:
            raise UserError(f"--checkpoint: {error}") from None
        rows = []
        for mirror, wrapped in passes:
            metrics = evaluate_model(wrapped, cfg, args.split, args.out / mirror, device, decoder_for(cfg),
                                     extra={"checkpoint": str(state["path"]), "mirror": mirror})
            rows.append(_row(mirror, metrics))
            print(f"  {mirror}: mAP {rows[-1]['mAP']:.3f}, NDS {rows[-1]['NDS']:.3f}, mAOE {rows[-1]['mAOE']:.3f}", flush=True)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    table = _table(rows)
    print(table)
    write_json(args.out / "mirrors.json", finite_json({"checkpoint": str(state["path"]), "data": str(args.data),
                                                       "split": args.split, "rows": rows}), indent=1)
    (args.out / "mirrors.md").write_text(table + "\n")
    print(f"wrote {args.out / 'mirrors.json'}, {args.out / 'mirrors.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
