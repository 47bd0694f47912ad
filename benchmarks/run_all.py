"""``make bench``: every benchmark in turn, each in its own process; JSON under runs/bench/.

Each benchmark prints its own table and compares against a reference measured in the same run
(ratios: these machines are noisy). ``--quick`` passes smaller settings where a benchmark has them.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHMARKS = {
    "mvaa": ["bench_mvaa.py"],
    "model": ["bench_model.py"],
    "synth": ["bench_synth.py", "--demo"],
    "loader": ["bench_loader.py"],
    "targets": ["bench_targets.py"],
    "train": ["bench_train.py"],
    "eval": ["bench_eval.py"],
    "deploy": ["bench_deploy.py"],
    "stages": ["bench_stages.py"],
    "ceiling": ["bench_depth_ceiling.py"],
}
QUICK = {"mvaa": ["--fraction", "0.25"], "model": ["--presets", "light,tiny"], "synth": ["--sizes", "352x198", "800x450"],
         "loader": ["--samples", "8"], "train": ["--steps", "4"], "eval": ["--repeat", "1"],
         "deploy": ["--repeats", "3"], "stages": ["--preset", "light"],
         "ceiling": ["--world", "tiny", "--out", "runs/bench/depth_ceiling_tiny"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", default=list(BENCHMARKS), help=f"which ({', '.join(BENCHMARKS)})")
    parser.add_argument("--quick", action="store_true", help="smaller settings")
    args = parser.parse_args()
    failed = []
    for name in args.names:
        if name not in BENCHMARKS:
            print(f"error: unknown benchmark {name!r} (expected one of {', '.join(BENCHMARKS)})", file=sys.stderr)
            return 2
        script, *extra = BENCHMARKS[name]
        command = [sys.executable, str(HERE / script), *extra, *(QUICK.get(name, []) if args.quick else [])]
        print(f"\n=== {name}: {' '.join(command[1:])}", flush=True)
        start = time.perf_counter()
        if subprocess.run(command).returncode != 0:
            failed.append(name)
        print(f"=== {name}: {time.perf_counter() - start:.0f} s", flush=True)
    if failed:
        print(f"error: benchmarks failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
