"""The README's pictures, one of each kind, from a trained run::

    python -m ego3rt.viz.readme_figures --checkpoint runs/demo/train --data runs/demo/world \
        [--eval runs/demo/pictures/devkit_metrics] [--out docs]

writes ``docs/bev.png``, ``docs/cameras.png``, ``docs/representation.png``, ``docs/stats.png`` and
``docs/curves.png`` (the run's ``log.jsonl`` is needed for the curves), and with ``--eval`` (a
folder with the devkit's ``metrics_summary.json`` and ``metrics_details.json``, as the main job
writes them) the devkit's precision-recall curves ``docs/pr_curves.png``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from ego3rt.errors import UserError

README_PICTURES = ("bev", "cameras", "representation", "stats", "curves")


def write_readme_figures(checkpoint: str | Path, data: str | Path, out: str | Path = "docs", *, split: str | None = None,
                         index: int = 0, score_threshold: float = 0.3, device: str = "auto",
                         eval_dir: str | Path | None = None) -> list[Path]:
    """Render every picture of ``checkpoint`` on sample ``index`` of ``split`` and copy the README's five to ``out``;
    with ``eval_dir``, also the devkit's PR curves of that evaluation."""
    from ego3rt.viz.curves import render_pr_curves
    from ego3rt.viz.visualize import visualize_checkpoint

    out = Path(out)
    needed = ("metrics_summary.json", "metrics_details.json")
    if eval_dir is not None and not all((Path(eval_dir) / name).is_file() for name in needed):
        raise UserError(f"--eval {eval_dir}: expected a folder with the devkit's {' and '.join(needed)}")
    with tempfile.TemporaryDirectory(prefix="ego3rt-readme-") as scratch:
        result = visualize_checkpoint(checkpoint, data, scratch, split=split, index=index,
                                      score_threshold=score_threshold, device=device)
        pictures = result["pictures"]
        missing = [name for name in README_PICTURES if name not in pictures]
        if missing:
            raise UserError(f"--checkpoint {checkpoint}: no data for {', '.join(missing)} "
                            "(curves need the run's log.jsonl next to its checkpoints/)")
        out.mkdir(parents=True, exist_ok=True)
        written = [Path(shutil.copyfile(pictures[name], out / f"{name}.png")) for name in README_PICTURES]
    if eval_dir is not None:
        written.append(render_pr_curves(out / "pr_curves.png", eval_dir))
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ego3rt.viz.readme_figures", description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="checkpoint or run directory")
    parser.add_argument("--data", required=True, help="nuScenes-format data root")
    parser.add_argument("--split", default=None, help="split (default: the checkpoint's data.val_split)")
    parser.add_argument("--index", type=int, default=0, help="sample position in the split (default 0)")
    parser.add_argument("--score-threshold", type=float, default=0.3)
    parser.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    parser.add_argument("--eval", dest="eval_dir", default=None, help="a folder with the devkit's metrics_summary.json and metrics_details.json: also draw the PR curves")
    parser.add_argument("--out", default="docs", help="folder for the pictures (default docs)")
    args = parser.parse_args(argv)
    try:
        written = write_readme_figures(args.checkpoint, args.data, args.out, split=args.split, index=args.index,
                                       score_threshold=args.score_threshold, device=args.device, eval_dir=args.eval_dir)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return error.exit_code
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
