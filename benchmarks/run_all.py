"""Run every benchmark in this folder: ``python benchmarks/run_all.py [--quick] [--only NAME,...]``.

Each script prints its own table with the baseline it is compared against, run in the same
process (see ``benchmarks/README.md`` for what each measures and the last recorded run):
``bench_reduction.py`` (reduced-model evaluation rate), ``table1_projection.py`` (projection-
only part of the paper's Table 1, no timing), ``bench_hjb.py`` (grid HJB solver),
``bench_polynomial.py`` (polynomial HJB solver, l = 4 to 10), ``bench_lowrank.py`` (sparse
linearization, low-rank Riccati and balanced truncation up to n = 10^5), ``bench_deim.py``
(projection and DEIM at n = 10^4), ``bench_simulate.py`` (held closed loops, snapshots and
closed loops at n = 10^4), ``bench_openloop.py`` (shooting against collocation, the n = 10^4
open-loop optimum), ``bench_sweep.py`` (Dask sweep, interruption, import time) and
``bench_greedy.py`` (greedy and parametric bases) and ``bench_fem.py`` (finite elements with
mass matrices: eigenvalue order, FEM against FD, generalized residuals, the L-shape at
n = 10^4). The full run takes about 45 minutes on
two idle cores, ``--quick`` about 20.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: (script, arguments of the full run, arguments of --quick)
RUNS = (
    ("bench_reduction.py", [], []),
    ("table1_projection.py", [], []),
    ("bench_hjb.py", [], ["--quick"]),
    ("bench_polynomial.py", [], ["--quick"]),
    ("bench_lowrank.py", [], ["--quick"]),
    ("bench_deim.py", [], ["--quick"]),
    ("bench_simulate.py", ["--parts", "burgers,showcase"], ["--parts", "burgers"]),
    ("bench_openloop.py", [], ["--skip-showcase"]),
    ("bench_sweep.py", [], ["--repeats", "1"]),
    ("bench_greedy.py", [], ["--quick"]),
    ("bench_fem.py", [], ["--quick"]),
    ("bench_allen_cahn.py", ["--jobs", "2"], ["--m", "10", "--methods", "Ricc", "--no-polynomial"]),
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the short variant of each benchmark")
    parser.add_argument("--only", default=None, help="comma-separated script names (with or without .py)")
    args = parser.parse_args()
    names = [r[0] for r in RUNS]
    only = None
    if args.only:
        only = {o if o.endswith(".py") else o + ".py" for o in args.only.split(",") if o}
        unknown = sorted(only - set(names))
        if unknown:
            parser.error(f"--only: unknown benchmark(s) {unknown}; choose from {names}")
    failed = 0
    for script, full, quick in RUNS:
        if only is not None and script not in only:
            continue
        cmd = [script, *(quick if args.quick else full)]
        start = time.perf_counter()
        print(f"\n=== {' '.join(cmd)} ===", flush=True)
        code = subprocess.call([sys.executable, str(HERE / script), *cmd[1:]], cwd=HERE.parent)
        print(f"=== {script}: exit {code}, {time.perf_counter() - start:.0f} s ===", flush=True)
        failed += code != 0
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
