"""Projection-only part of the paper's Table 1 (linear advection-diffusion, n = 61).

For each basis (POD, PODadj, BT, Ricc) and l = 1..4: the mean relative error of the
reduced-ARE value ``(W'x)' P_l (W'x)`` (``P_l`` from the ARE of ``(W'AV, W'B, V'QV, R)``, no
HJB) against the exact LQR value ``x'Px`` over 50 random x uniform in ``[-0.2, 0.2]^61``
(``reduction.cube_samples(61, 0.2, 50, seed=0)``). The paper's numbers come from the HJB
solution and so also contain the HJB solver's error; this table isolates the basis.

Snapshot setup (paper): ``u(t) = sin t`` on ``[0, 2 pi]``, explicit Euler, dt = 1e-3, and
(not stated in the paper) zero initial state. Every basis is computed once at rank 4 and
truncated.

Run: ``PYTHONPATH=. python benchmarks/table1_projection.py [--seed 0] [--samples 50]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import problems

import reduction

PAPER = {
    "POD": (0.6426, 0.5634, 0.3297, 0.3752),
    "PODadj": (0.8144, 0.4008, 0.1036, 0.0959),
    "BT": (0.9971, 0.8271, 0.7387, 0.5848),
    "Ricc": (0.5472, 0.1363, 0.0711, 0.0566),
}
RANKS = (1, 2, 3, 4)


def bases(problem: problems.Problem) -> dict[str, reduction.Basis]:
    """The four bases of the paper plus the combined-snapshot PODadj variant, rank 4."""
    run = reduction.snapshot_trajectory(problem)  # sin t, [0, 2 pi], Euler, dt 1e-3, x0 = 0
    out = {"POD": reduction.pod(problem, 4, trajectory=run)}
    adj = reduction.pod_adjoint(problem, 4, trajectory=run)
    out["PODadj"] = adj
    out["PODadj (combined)"] = reduction.pod_adjoint(
        problem, 4, trajectory=run, adjoint=adj.info["adjoint"], snapshots="combined"
    )
    out["BT"] = reduction.balanced_truncation(problem, 4)
    out["Ricc"] = reduction.riccati_basis(problem, 4)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of the test vectors")
    parser.add_argument("--samples", type=int, default=50, help="test vectors per mean")
    parser.add_argument("--repeats", type=int, default=10, help="seeds for the spread table")
    args = parser.parse_args()

    p = problems.advection_diffusion()
    lin = p.linearize()
    start = time.perf_counter()
    full = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=lin.discount)
    B = bases(p)
    elapsed = time.perf_counter() - start
    X = reduction.cube_samples(p.n, 0.2, args.samples, seed=args.seed)
    # spread: the same statistic for seeds seed..seed+repeats-1
    Xs = [reduction.cube_samples(p.n, 0.2, args.samples, seed=args.seed + k) for k in range(args.repeats)]

    print(f"Table 1, projection only: mean relative error of (W'x)'P_l(W'x) vs x'Px, "
          f"{args.samples} x ~ U[-0.2, 0.2]^{p.n}, seed {args.seed}")
    print(f"(bases and full ARE in {elapsed:.1f} s; full LQR ARE residual {full.residual:.1e})\n")
    head = "".join(f"   l={l} ours / paper" for l in RANKS)
    print(f"{'method':18s}{head}")
    spread = {}
    for name, basis in B.items():
        cells, lo_hi = [], []
        for l in RANKS:
            b = basis.truncate(l)
            err = reduction.projection_errors(p, b, np.vstack([X] + Xs), full=full)
            rel = err.relative
            cells.append(float(np.mean(rel[: args.samples])))
            means = rel[args.samples :].reshape(args.repeats, args.samples).mean(axis=1)
            lo_hi.append((means.min(), means.max()))
        spread[name] = lo_hi
        paper = PAPER.get(name)
        row = "".join(
            f"   {c:.4f} / {paper[i]:.4f}  " if paper else f"   {c:.4f} /   -     "
            for i, c in enumerate(cells)
        )
        print(f"{name:18s}{row}")
    print(f"\nspread of the 50-vector mean over seeds {args.seed}..{args.seed + args.repeats - 1} "
          f"(min - max):")
    print(f"{'method':18s}" + "".join(f"   l={l}            " for l in RANKS))
    for name, lo_hi in spread.items():
        print(f"{name:18s}" + "".join(f"   {a:.4f} - {b:.4f}" for a, b in lo_hi))
    ricc = B["Ricc"]
    print("\nEckart-Young bound of the Ricc basis, s_{l+1} |x|^2 / x'Px (mean over the test "
          "vectors): " + ", ".join(
              f"l={l}: {np.mean(ricc.values[l] * np.sum(X**2, 1) / full.value(X)):.3f}" for l in RANKS
          ))
    print("Hankel singular values s_1..s_5: " + ", ".join(f"{s:.3g}" for s in B["BT"].values[:5]))


if __name__ == "__main__":
    main()
