"""Run every benchmark in this folder: ``python benchmarks/run_all.py [--quick]``.

Each script prints its own table with the NumPy baseline it is compared against, run in the
same process: ``bench_reduction.py`` (reduced-model evaluation rate), ``table1_projection.py``
(projection-only part of the paper's Table 1, no timing) and ``bench_hjb.py`` (HJB accuracy
and speed; ``--quick`` runs its l = 2, 3 cases only).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short HJB benchmark (about 1 minute)")
    args = parser.parse_args()
    runs = [["bench_reduction.py"], ["table1_projection.py"],
            ["bench_hjb.py"] + (["--quick"] if args.quick else [])]
    failed = 0
    for cmd in runs:
        start = time.perf_counter()
        print(f"\n=== {' '.join(cmd)} ===", flush=True)
        code = subprocess.call([sys.executable, str(HERE / cmd[0]), *cmd[1:]], cwd=HERE.parent)
        print(f"=== {cmd[0]}: exit {code}, {time.perf_counter() - start:.0f} s ===", flush=True)
        failed += code != 0
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
