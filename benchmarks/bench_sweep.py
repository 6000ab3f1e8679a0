"""Sweeps on Dask against one process, interruption and import times.

1. A study of a small user problem (``sine_reaction``, n = 12; four methods x ranks 1-3,
   every reference row: 28 cases) run in one process (``jobs=1``, the baseline) and on an
   embedded Dask ``LocalCluster`` (``jobs=2``, cluster start included); the accuracy column
   is the largest difference between the two tables' costs (0: identical numbers).
2. Ctrl-C: a ``python -m workbench study`` on 2 workers gets SIGINT (to its process group,
   as from a terminal) after its first finished case; the time until the command exits and
   until its last worker process is gone. The same for SIGKILL of the command (its workers
   must exit on their own).
3. ``import workbench`` (and the first use of a name, which imports what it needs) against
   ``import numpy`` (fresh interpreters, best of 5).

Run: ``PYTHONPATH=. python benchmarks/bench_sweep.py [--repeats 3]``. Times on a shared
machine are inflated; compare the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import textwrap
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
USER_FILE = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    import problems


    def make_problem():
        mesh = problems.Mesh1D.dirichlet(0.0, 1.0, n=12)
        w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
        rhs = 0.1 * (mesh.second_derivative() @ w) + 0.3 * ca.sin(w) + mesh.indicator(0.2, 0.5) * u
        z = mesh.average_weights(0.5, 0.9) @ w
        return problems.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.05 * u**2, output=z,
                                discount=0.5, control_bounds=(-2.0, 2.0), mesh=mesh, name="sine_reaction",
                                initial_states={"bump": 0.5 * np.sin(np.pi * mesh.x),
                                                "step": 0.4 * (mesh.x < 0.5)})
''')
ARGS = ["--methods", "Ricc,POD,BT,PODadj", "--ranks", "1,2,3", "--grid", "41,15,9", "--controls", "21",
        "--T", "2", "--hold", "0.1", "--dt", "0.05", "--no-progress"]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _session(sid: int) -> list[int]:
    out = subprocess.run(["ps", "-e", "-o", "pid=,sid=,stat="], capture_output=True, text=True).stdout
    # zombies are not running (an exited child waiting for the container's init to reap it)
    return [int(p) for p, s, stat in (line.split() for line in out.splitlines())
            if int(s) == sid and not stat.startswith("Z")]


def _study(work: pathlib.Path, out: str, jobs: int) -> tuple[float, dict]:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "workbench", "study", "my_pde.py:make_problem", *ARGS,
                    "--out", out, "--json", f"{out}.json", "--jobs", str(jobs)], cwd=work, env=_env(),
                   check=True, capture_output=True, text=True)
    return time.perf_counter() - start, json.loads((work / f"{out}.json").read_text())["rows"]


def _max_diff(a: dict, b: dict) -> float:
    diff = 0.0
    for k in a:
        for x in a[k]:
            va, vb = a[k][x], b[k][x]
            va, vb = (va, vb) if isinstance(va, list) else ([va], [vb])
            diff = max(diff, max(abs(p - q) for p, q in zip(va, vb)))
    return diff


def _stop(work: pathlib.Path, out: str, sig: int) -> tuple[float, float]:
    """Seconds from the signal to the command's exit and to the exit of its last worker."""
    proc = subprocess.Popen([sys.executable, "-m", "workbench", "study", "my_pde.py:make_problem", *ARGS,
                             "--out", out, "--jobs", "2"], cwd=work, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    cache = work / out / "cache"
    while proc.poll() is None and not (cache.exists() and any(cache.glob("*.json"))):
        time.sleep(0.02)
    if proc.poll() is not None:
        raise RuntimeError("the study ended before the signal")
    start = time.perf_counter()
    if sig == signal.SIGINT:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    proc.communicate(timeout=120)
    exited = time.perf_counter() - start
    while _session(proc.pid):
        if time.perf_counter() - start > 120:
            raise RuntimeError("workers still alive after 120 s")
        time.sleep(0.02)
    return exited, time.perf_counter() - start


def _import_time(statement: str) -> float:
    best = float("inf")
    for _ in range(5):
        out = subprocess.run([sys.executable, "-c", f"import time; t = time.perf_counter(); {statement}; "
                              "print(time.perf_counter() - t)"], env=_env(), capture_output=True, text=True,
                             check=True)
        best = min(best, float(out.stdout))
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="interruptions per signal")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        work = pathlib.Path(tmp)
        (work / "my_pde.py").write_text(USER_FILE)
        t1, rows1 = _study(work, "serial", 1)
        t2, rows2 = _study(work, "dask", 2)
        print(f"{'sweep of 28 cases':<44} {'seconds':>8} {'ratio':>7} {'max |cost diff|':>16}")
        print(f"{'one process (jobs=1, baseline)':<44} {t1:>8.1f} {1.0:>7.2f} {0.0:>16.1e}")
        print(f"{'Dask LocalCluster, 2 workers (jobs=2)':<44} {t2:>8.1f} {t1 / t2:>7.2f} "
              f"{_max_diff(rows1, rows2):>16.1e}")
        print()
        print(f"{'stop a study on 2 workers':<44} {'to exit [s]':>12} {'last worker gone [s]':>22}")
        for name, sig in (("Ctrl-C (SIGINT to the process group)", signal.SIGINT),
                          ("SIGTERM to the command", signal.SIGTERM),
                          ("SIGKILL of the command", signal.SIGKILL)):
            runs = [_stop(work, f"stop-{sig}-{i}", sig) for i in range(args.repeats)]
            print(f"{name:<44} {max(r[0] for r in runs):>12.2f} {max(r[1] for r in runs):>22.2f}"
                  f"   (max of {args.repeats})")
        print()
        numpy_t = _import_time("import numpy")
        print(f"{'import (best of 5, fresh interpreters)':<44} {'seconds':>8} {'ratio':>7}")
        print(f"{'import numpy (baseline)':<44} {numpy_t:>8.3f} {1.0:>7.2f}")
        for statement in ("import workbench", "from workbench import HJBFeedback",
                          "from workbench import study"):
            t = _import_time(statement)
            print(f"{statement:<44} {t:>8.3f} {t / numpy_t:>7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
