"""Large full-order models: sparse linearization and low-rank Riccati / balanced truncation.

Each case runs in its own subprocess (so its peak memory is its own) and prints one JSON
line; the parent prints one table. Baselines in the same run:

* the dense path (``solver='dense'``, SciPy's Lyapunov / ARE solvers) where it runs
  (n = 1000, 2000; the dense ARE at n = 2000 takes tens of minutes with SciPy, so only with
  ``--full``): the same subspace (largest sine of the principal angles between the rank-4
  bases), Hankel singular values, residuals side by side, the time ratio;
* pyMOR called directly on the same matrices: ``RiccatiEquation.from_matrices(...)
  .solve_lr()`` (its default low-rank solver) and ``BTReductor(LTIModel.from_matrices(A, B,
  C)).reduce(4, projection='sr')`` with ``fom.hsv()``; the time ratio and the agreement of
  the bases / Hankel singular values;
* the crossing of dense and low-rank times (``threshold`` rows) that sets
  ``problems.problem.SPARSE_MIN_N``.

Targets (2 cores): ``reaction_diffusion_2d(n=100)`` (n = 10^4): construction + linearize +
``riccati_basis(p, 4)`` <= 30 s, ``balanced_truncation(p, 4)`` <= 30 s, peak memory <= 4 GB;
``advection_diffusion(n=100_000)``: ``riccati_basis`` and ``balanced_truncation`` <= 5 min
each (``--full`` adds ``reaction_diffusion_2d(n=316)``, 10^5 states in 2-D).

The cases run with one BLAS thread by default (``--blas-threads``), as the test suite does:
on a shared 2-core machine multithreaded BLAS made the small QRs and SVDs of both paths 30x
slower; the dense baselines are then single-threaded too.

Run: ``PYTHONPATH=. python benchmarks/bench_lowrank.py [--quick] [--full]`` (about 15
minutes on an idle machine, most of it the dense ARE at n = 1000; ``--quick`` about 2
minutes: threshold rows, n = 1000 without the dense ARE, the 2-D showcase).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TARGET_SHOWCASE_S = 30.0
TARGET_LARGE_S = 300.0
TARGET_MEMORY_GB = 4.0


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # KiB on Linux


def _max_sine(U, V) -> float:
    import scipy.linalg

    return float(np.max(np.sin(scipy.linalg.subspace_angles(U, V))))


def _timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def _make(name: str, n: int):
    import problems

    return {"advdiff": problems.advection_diffusion, "rd2d": problems.reaction_diffusion_2d}[name](n=n)


def _pymor_riccati(lin, rank: int = 4):
    """pyMOR's default low-rank Riccati solver on our (shifted) matrices; its basis."""
    import scipy.sparse as sp
    from pymor.core.logger import log_levels
    from pymor.solvers.matrix_equations.equations import RiccatiEquation

    As = lin.A - 0.5 * lin.discount * sp.identity(lin.n, format="csc")
    Cq = lin.Q.factor()
    with log_levels({"pymor": "ERROR"}), np.errstate(invalid="ignore", divide="ignore"):
        t = time.perf_counter()
        Z = RiccatiEquation.from_matrices(As, None, lin.B, Cq, R=lin.R, trans=True).solve_lr()
        Z = Z.to_numpy().real
        seconds = time.perf_counter() - t
    U, _, _ = np.linalg.svd(Z, full_matrices=False)
    return U[:, :rank], seconds


def _pymor_bt(lin, rank: int = 4):
    """pyMOR's balanced truncation reductor (square-root projection) on our matrices."""
    from pymor.core.logger import log_levels
    from pymor.models.iosys import LTIModel
    from pymor.reductors.bt import BTReductor

    with log_levels({"pymor": "ERROR"}), np.errstate(invalid="ignore", divide="ignore"):
        t = time.perf_counter()
        fom = LTIModel.from_matrices(lin.A, lin.B, lin.C)
        red = BTReductor(fom)
        red.reduce(rank, projection="sr")
        hsv = fom.hsv()
        seconds = time.perf_counter() - t
    return red.V.to_numpy(), red.W.to_numpy(), hsv, seconds


# -- cases (each in a subprocess) -----------------------------------------------------------
def _import_lowrank() -> float:
    """Import pyMOR (via reduction.lowrank) before timing; returns the import time."""
    t = time.perf_counter()
    import reduction.lowrank  # noqa: F401

    return time.perf_counter() - t


def case_threshold(n: int) -> dict:
    """Dense and low-rank times of riccati_basis and balanced_truncation at one n."""
    import reduction

    _import_lowrank()

    p = _make("advdiff", n)
    out = {"case": "threshold", "n": n}
    for key, fn in (("ricc", reduction.riccati_basis), ("bt", reduction.balanced_truncation)):
        bd, td = _timed(fn, p, 4, solver="dense")
        bl, tl = _timed(fn, p, 4, solver="lowrank")
        out[key] = {"dense_s": td, "lowrank_s": tl, "sine": _max_sine(bd.V, bl.V)}
    return out


def case_compare(n: int, dense_riccati: bool) -> dict:
    """Low-rank vs dense vs pyMOR direct on advection_diffusion(n)."""
    import reduction

    _import_lowrank()
    p = _make("advdiff", n)
    lin = p.linearize(sparse=True)
    out = {"case": "compare", "n": n}
    bl, tl = _timed(reduction.riccati_basis, p, 4, solver="lowrank")
    r = {"lowrank_s": tl, "lowrank_res": bl.info["residual"],
         "lowrank_rhs_res": bl.info["lowrank"].rhs_residual, "rank": bl.info["lowrank"].rank}
    if dense_riccati:
        bd, td = _timed(reduction.riccati_basis, p, 4, solver="dense")
        r |= {"dense_s": td, "dense_res": bd.info["residual"], "sine_dense": _max_sine(bd.V, bl.V),
              "values_rel": float(np.max(np.abs(bd.values[:6] - bl.values[:6]) / bd.values[:6]))}
    Up, tp = _pymor_riccati(lin)
    r |= {"pymor_s": tp, "sine_pymor": _max_sine(Up, bl.V)}
    out["ricc"] = r
    btl, tl = _timed(reduction.balanced_truncation, p, 4, solver="lowrank")
    btd, td = _timed(reduction.balanced_truncation, p, 4, solver="dense")
    Vp, Wp, hsv_p, tp = _pymor_bt(lin)
    k = 6
    out["bt"] = {
        "lowrank_s": tl, "dense_s": td, "pymor_s": tp,
        "lowrank_res": max(btl.info["lyapunov_residuals"]), "dense_res": max(btd.info["lyapunov_residuals"]),
        "lowrank_rhs_res": max(s.rhs_residual for s in btl.info["lowrank"]),
        "sine_dense": max(_max_sine(btd.V, btl.V), _max_sine(btd.W, btl.W)),
        "hsv_rel_dense": float(np.max(np.abs(btd.values[:k] - btl.values[:k]) / btd.values[:k])),
        "sine_pymor": max(_max_sine(Vp, btl.V), _max_sine(Wp, btl.W)),
        "hsv_rel_pymor": float(np.max(np.abs(hsv_p[:k] - btl.values[:k]) / hsv_p[:k])),
    }
    out["peak_gb"] = _peak_gb()
    return out


def case_large(name: str, n: int) -> dict:
    """Construction, sparse linearization, Riccati basis and BT of a large problem."""
    import reduction

    t_import = _import_lowrank()
    p, tc = _timed(_make, name, n)
    lin, tlin = _timed(p.linearize)
    bl, tr = _timed(reduction.riccati_basis, p, 4)
    btl, tb = _timed(reduction.balanced_truncation, p, 4)
    peak = _peak_gb()  # before the pyMOR comparisons
    Up, tpr = _pymor_riccati(lin)
    Vp, Wp, hsv_p, tpb = _pymor_bt(lin)
    k = 4
    return {
        "case": "large", "name": name, "n": p.n, "construct_s": tc, "linearize_s": tlin,
        "import_s": t_import,
        "q_rank": lin.Q.rank,
        "ricc": {"lowrank_s": tr, "solve_s": bl.info["lowrank"].seconds, "res": bl.info["residual"],
                 "rhs_res": bl.info["lowrank"].rhs_residual, "rank": bl.info["lowrank"].rank,
                 "closed_loop_max_real": float(np.max(bl.info["lqr"].closed_loop_eigenvalues.real)),
                 "pymor_s": tpr, "sine_pymor": _max_sine(Up, bl.V)},
        "bt": {"lowrank_s": tb, "res": max(btl.info["lyapunov_residuals"]),
               "rhs_res": max(s.rhs_residual for s in btl.info["lowrank"]),
               "pymor_s": tpb, "sine_pymor": max(_max_sine(Vp, btl.V), _max_sine(Wp, btl.W)),
               "hsv_rel_pymor": float(np.max(np.abs(hsv_p[:k] - btl.values[:k]) / hsv_p[:k]))},
        "peak_gb": peak,
    }


def _run_case(args: list[str], blas_threads: int) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", *args]
    threads = {k: str(blas_threads) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env = dict(os.environ, PYTHONPATH=str(HERE.parent), **threads)
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=HERE.parent)
    if proc.returncode != 0:
        print(proc.stderr[-3000:], file=sys.stderr)
        return {"case": "failed", "args": args}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    print(f"  [{' '.join(args)}: {time.perf_counter() - t:.0f} s]", file=sys.stderr, flush=True)
    return out


# -- table ----------------------------------------------------------------------------------
def _fmt_s(x):
    return "-" if x is None else f"{x:.2f}"


def _ratio(base, ours):
    return "-" if base is None or ours is None else f"{base / ours:.1f}x"


def _met(value, limit):
    return "met" if value <= limit else "NOT met"


def print_table(results: list[dict]) -> None:
    rows = [("case", "n", "stage", "ours [s]", "dense [s]", "pyMOR [s]", "dense/ours",
             "pyMOR/ours", "accuracy", "target")]
    for r in results:
        if r["case"] == "threshold":
            for key, label in (("ricc", "riccati_basis"), ("bt", "balanced_trunc.")):
                d = r[key]
                rows.append(("threshold", str(r["n"]), label, _fmt_s(d["lowrank_s"]), _fmt_s(d["dense_s"]),
                             "-", _ratio(d["dense_s"], d["lowrank_s"]), "-",
                             f"sin angle vs dense {d['sine']:.1e}", "-"))
        elif r["case"] == "compare":
            c = r["ricc"]
            acc = f"res {c['lowrank_res']:.1e} (rhs {c['lowrank_rhs_res']:.1e}), pyMOR sin {c['sine_pymor']:.1e}"
            if "dense_s" in c:
                acc += f"; dense res {c['dense_res']:.1e}, sin {c['sine_dense']:.1e}, eig rel {c['values_rel']:.1e}"
            else:
                acc += "; dense ARE skipped (--full)"
            rows.append(("advdiff", str(r["n"]), "riccati_basis", _fmt_s(c["lowrank_s"]), _fmt_s(c.get("dense_s")),
                         _fmt_s(c["pymor_s"]), _ratio(c.get("dense_s"), c["lowrank_s"]),
                         _ratio(c["pymor_s"], c["lowrank_s"]), acc,
                         "sin <= 1e-6: " + _met(max(c.get("sine_dense", 0.0), 0.0), 1e-6)))
            b = r["bt"]
            acc = (f"res {b['lowrank_res']:.1e} (rhs {b['lowrank_rhs_res']:.1e}) vs dense {b['dense_res']:.1e}; "
                   f"sin {b['sine_dense']:.1e}, hsv rel {b['hsv_rel_dense']:.1e}; pyMOR sin {b['sine_pymor']:.1e}, "
                   f"hsv rel {b['hsv_rel_pymor']:.1e}")
            rows.append(("advdiff", str(r["n"]), "balanced_trunc.", _fmt_s(b["lowrank_s"]), _fmt_s(b["dense_s"]),
                         _fmt_s(b["pymor_s"]), _ratio(b["dense_s"], b["lowrank_s"]),
                         _ratio(b["pymor_s"], b["lowrank_s"]), acc, "sin <= 1e-6: " + _met(b["sine_dense"], 1e-6)))
        elif r["case"] == "large":
            limit = TARGET_SHOWCASE_S if r["n"] <= 20_000 else TARGET_LARGE_S
            c, b = r["ricc"], r["bt"]
            name = f"{r['name']}"
            rows.append((name, str(r["n"]), "construct+linearize", _fmt_s(r["construct_s"] + r["linearize_s"]),
                         "-", "-", "-", "-", f"construct {r['construct_s']:.1f} s, Q rank {r['q_rank']}", "-"))
            total = r["import_s"] + r["construct_s"] + r["linearize_s"] + c["lowrank_s"]
            rows.append((name, str(r["n"]), "riccati_basis", _fmt_s(c["lowrank_s"]), "-", _fmt_s(c["pymor_s"]), "-",
                         _ratio(c["pymor_s"], c["lowrank_s"]),
                         f"res {c['res']:.1e} (rhs {c['rhs_res']:.1e}), rank {c['rank']}, "
                         f"max Re eig(A-BK) {c['closed_loop_max_real']:.2f}, pyMOR sin {c['sine_pymor']:.1e}",
                         f"<= {limit:.0f} s (with pyMOR import, construct, lin. {total:.1f} s): {_met(total, limit)}"))
            rows.append((name, str(r["n"]), "balanced_trunc.", _fmt_s(b["lowrank_s"]), "-", _fmt_s(b["pymor_s"]), "-",
                         _ratio(b["pymor_s"], b["lowrank_s"]),
                         f"res {b['res']:.1e} (rhs {b['rhs_res']:.1e}), pyMOR sin {b['sine_pymor']:.1e}, "
                         f"hsv rel {b['hsv_rel_pymor']:.1e}", f"<= {limit:.0f} s: {_met(b['lowrank_s'], limit)}"))
            rows.append((name, str(r["n"]), "peak memory", f"{r['peak_gb']:.2f} GB", "-", "-", "-", "-", "-",
                         f"<= {TARGET_MEMORY_GB:.0f} GB: {_met(r['peak_gb'], TARGET_MEMORY_GB)}"))
        else:
            rows.append(("FAILED", " ".join(r["args"]), "", "", "", "", "", "", "", ""))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        print(" | ".join(cell.ljust(w) for cell, w in zip(row, widths)))
        if k == 0:
            print("-+-".join("-" * w for w in widths))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="threshold rows, n = 1000, the 2-D showcase")
    parser.add_argument("--full", action="store_true", help="dense ARE at n = 2000 and the 2-D n = 316 case")
    parser.add_argument("--blas-threads", type=int, default=1, help="BLAS threads per case (default 1)")
    parser.add_argument("--case", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        kind, *rest = args.case
        if kind == "threshold":
            out = case_threshold(int(rest[0]))
        elif kind == "compare":
            out = case_compare(int(rest[0]), rest[1] == "1")
        else:
            out = case_large(rest[0], int(rest[1]))
        print(json.dumps(out))
        return 0
    import problems.problem

    print(f"SPARSE_MIN_N = {problems.problem.SPARSE_MIN_N}; {args.blas_threads} BLAS thread(s); load "
          f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at the start (timings include "
          f"other processes' load)", flush=True)
    plan = [["threshold", str(n)] for n in (100, 200, 300, 500)]
    plan += [["compare", "1000", "0" if args.quick else "1"]]
    if not args.quick:
        plan += [["compare", "2000", "1" if args.full else "0"]]
    plan += [["large", "rd2d", "100"]]
    if not args.quick:
        plan += [["large", "advdiff", "100000"]]
    if args.full:
        plan += [["large", "rd2d", "316"]]
    results = [_run_case(c, args.blas_threads) for c in plan]
    print(f"load average {os.getloadavg()[0]:.1f} at the end", flush=True)
    print_table(results)
    return 0 if all(r["case"] != "failed" for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
