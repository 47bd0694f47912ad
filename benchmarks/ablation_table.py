"""The ablation benchmark's tables: a row's summary over seeds, the Markdown table, the plot and the JSON
(``write_table``), and ``--merge``, which joins the tables of several invocations into one (``merge``).
Used by ``benchmarks/bench_ablations.py``."""

from __future__ import annotations

import json
import math
import statistics
import sys
from pathlib import Path

METRICS = ("mAP", "NDS", "mATE", "mAOE", "iou/drivable_area", "mIoU")
DISTANCE = ("car AP", "car AP@2m", "mAP 30-50m")  # from the metrics' per-class and range breakdown


def summary(values: list[float]) -> dict:
    """One metric of a row over its runs: mean, spread (max - min) and the runs themselves."""
    return {"mean": statistics.fmean(values) if values else float("nan"),
            "spread": (max(values) - min(values)) if values else float("nan"), "runs": values}


def cell(entry: dict) -> str:
    """'mean ± half the spread' of one metric of a row; '-' where no run measured it."""
    mean = entry.get("mean", float("nan")) if isinstance(entry, dict) else float("nan")
    if not isinstance(mean, (int, float)) or math.isnan(mean):
        return "-"
    return f"{mean:.3f} ± {entry['spread'] / 2:.3f}"


def write_table(out: Path, table: dict) -> None:
    """``ablations.md`` (printed too), ``ablations.png`` and ``ablations.json`` of ``table`` in ``out``."""
    from ego3rt.eval.results import finite_json, write_json

    rows = table["rows"]
    speed = any("speed_tiny" in row for row in rows.values())
    header = ["variant", *METRICS, *DISTANCE, "params (M)", "train samples/s"] + (["fwd s tiny", "fwd s main", "peak GB main"] if speed else [])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, row in rows.items():
        cells = [name] + [cell(row.get(k, {})) for k in (*METRICS, *DISTANCE)]
        cells += [f"{row['parameters'] / 1e6:.2f}" if row.get("parameters") else "-",
                  f"{row['samples_per_s']['mean']:.2f}" if row.get("samples_per_s") else "-"]
        if speed:
            tiny, main_ = row.get("speed_tiny", {}), row.get("speed_main", {})
            cells += [f"{tiny.get('forward_s', float('nan')):.2f}", f"{main_.get('forward_s', float('nan')):.1f}",
                      f"{main_.get('peak_mib', float('nan')) / 1024:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines)
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ablations.md").write_text(text + "\n")
    plot(rows, out / "ablations.png")
    write_json(out / "ablations.json", finite_json(table), indent=1)
    print(f"wrote {out / 'ablations.json'}, {out / 'ablations.md'}, {out / 'ablations.png'}")


def join_seeds(first: dict, second: dict, variant: str, path: Path) -> dict:
    """One row of ``variant`` from two rows of other seeds: runs joined in seed order, mean and spread anew."""
    from ego3rt.errors import UserError

    seeds_a, seeds_b = first.get("seeds"), second.get("seeds")
    if not isinstance(seeds_a, list) or not isinstance(seeds_b, list) or set(seeds_a) & set(seeds_b):
        raise UserError(f"--merge: variant {variant!r} is in both {first['source']} and {path}"
                        + (f" with seed(s) {sorted(set(seeds_a) & set(seeds_b))} in both" if
                           isinstance(seeds_a, list) and isinstance(seeds_b, list) else ""))
    if first.get("parameters") != second.get("parameters"):
        raise UserError(f"--merge: variant {variant!r} has {first.get('parameters')} parameters in {first['source']} "
                        f"and {second.get('parameters')} in {path}: not one variant")
    order = sorted(range(len(seeds_a) + len(seeds_b)), key=lambda i: [*seeds_a, *seeds_b][i])
    joined = {"parameters": first.get("parameters"), "source": f"{first['source']} + {second['source']}",
              "seeds": sorted([*seeds_a, *seeds_b])}
    for key in first.keys() & second.keys():
        a, b = first[key], second[key]
        if isinstance(a, dict) and isinstance(b, dict) and "runs" in a and "runs" in b:
            if len(a["runs"]) == len(seeds_a) and len(b["runs"]) == len(seeds_b):
                values = [[*a["runs"], *b["runs"]][i] for i in order]
            else:  # a run that did not measure this key: the seed order cannot be kept, the values can
                values = [*a["runs"], *b["runs"]]
            joined[key] = summary(values)
    if "note" in first or "note" in second:
        joined["note"] = " + ".join(dict.fromkeys(n for n in (first.get("note"), second.get("note")) if n))
    return joined


def merge(spec: str, out: Path, order: list[str]) -> int:
    """``--merge``: one table of the rows of several ``ablations.json`` files; a variant in more than one
    of them has its runs joined, when the files name their seeds and no seed is in two of them. Rows in
    the order of the variant names ``order`` (unknown names last); 2 after a one-line error."""
    from ego3rt.errors import UserError

    from ego3rt.outputs import check_output_dir

    try:
        check_output_dir(out, "--out")
        rows: dict[str, dict] = {}
        meta: dict[str, list] = {"config": [], "seeds": [], "epochs": []}
        for name in spec.split(","):
            path = Path(name)
            try:
                table = json.loads(path.read_text())
                found = table["rows"]
                if not isinstance(found, dict) or not all(isinstance(r, dict) and "mAP" in r for r in found.values()):
                    raise KeyError("rows")
            except (OSError, ValueError, KeyError, TypeError) as error:
                raise UserError(f"--merge: {path}: expected an ablations.json written by this benchmark ({error})") from None
            for variant, row in found.items():
                # a row of a table merged before keeps where it came from, its own note and its seeds
                note = {"note": table["note"]} if isinstance(table.get("note"), str) and "note" not in row else {}
                seeds = table.get("seeds")  # a table merged before lists the lists of its parts: not one row's
                seeds = seeds if isinstance(seeds, list) and all(type(x) is int for x in seeds) else None
                row = {**row, "source": row.get("source", str(path)), "seeds": row.get("seeds", seeds), **note}
                rows[variant] = join_seeds(rows[variant], row, variant, path) if variant in rows else row
            for key in meta:
                if table.get(key) is not None and table[key] not in meta[key]:
                    meta[key].append(table[key])
        if len(meta["epochs"]) > 1:
            raise UserError(f"--merge: the files train for different epochs ({meta['epochs']}); a table compares equal budgets")
        rows = dict(sorted(rows.items(), key=lambda item: order.index(item[0]) if item[0] in order else len(order)))
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    write_table(out, {"config": meta["config"], "seeds": meta["seeds"], "epochs": meta["epochs"][0] if meta["epochs"] else None,
                       "merged_from": spec.split(","), "rows": rows})
    return 0


def plot(rows: dict[str, dict], path: Path) -> None:
    """Bars of the mean over seeds (error bars: half the spread): the summary and map metrics on 0-1,
    and, where the rows have them, the distance metrics on their own scale beside."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rows)
    panels = [("mAP", "NDS", "iou/drivable_area", "mIoU")]
    if any(isinstance(rows[n].get("car AP@2m"), dict) for n in names):
        panels.append(DISTANCE)
    fig, axes = plt.subplots(len(panels), 1, figsize=(max(9, 0.9 * len(names)), 3.8 * len(panels)), dpi=110, squeeze=False)
    for ax, keys in zip(axes[:, 0], panels):
        width = 0.8 / len(keys)
        for i, key in enumerate(keys):
            entries = [rows[n].get(key) if isinstance(rows[n].get(key), dict) else {} for n in names]
            means = [e.get("mean", float("nan")) for e in entries]
            spreads = [e.get("spread", float("nan")) / 2 for e in entries]
            ax.bar([x + i * width for x in range(len(names))], means, width, yerr=spreads, capsize=2,
                   label=key.replace("iou/", "IoU "))
        ax.set_xticks([x + width * (len(keys) - 1) / 2 for x in range(len(names))], names, rotation=25, fontsize=8)
        if keys is panels[0]:
            ax.set_ylim(0, 1)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8, ncols=len(keys))
    axes[0][0].set_title("ablations on the synthetic world: mean over seeds, bars = half the spread", fontsize=10)
    if len(panels) > 1:
        axes[1][0].set_title("distance: car AP, car AP at 2 m, mAP of objects 30-50 m away", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
