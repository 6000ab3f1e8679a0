"""A short demo of the foundation: build, linearize and simulate the shipped problems."""

from __future__ import annotations

import sys
import time

import scipy.linalg

import problems

from .registry import PROBLEMS


def run_demo(*, stream=sys.stdout) -> list[dict]:
    """Build each shipped problem (:data:`workbench.registry.PROBLEMS`), linearize it at its set point and simulate it.

    For each problem prints the state dimension, the spectral abscissa of ``A``, explicit
    Euler's stability limit, and the cost of the uncontrolled run with explicit Euler and with
    Radau (the two must agree to the Euler error).

    Returns
    -------
    list of dict
        One summary row per problem.
    """
    rows = []
    header = f"{'problem':<20} {'n':>4} {'max Re eig(A)':>14} {'Euler dt max':>12} {'cost Euler':>12} {'cost Radau':>12} {'rel. diff':>9} {'time [s]':>8}"
    print(header, file=stream)
    print("-" * len(header), file=stream)
    for name in PROBLEMS:
        start = time.perf_counter()
        p = PROBLEMS[name]()
        lin = p.linearize()
        abscissa = float(scipy.linalg.eigvals(lin.A).real.max())
        limit = problems.euler_stability_limit(lin.A)
        name, x0 = next(iter(p.initial_states.items()))
        T, dt = 1.0, 0.5 * limit
        euler = problems.simulate(p, x0, T, dt=dt)
        radau = problems.simulate(p, x0, T, dt=dt, method="radau")
        diff = abs(euler.cost - radau.cost) / max(abs(radau.cost), 1e-300)
        row = dict(problem=p.name, n=p.n, abscissa=abscissa, euler_limit=limit,
                   cost_euler=euler.cost, cost_radau=radau.cost, rel_diff=diff,
                   seconds=time.perf_counter() - start, initial_state=name)
        rows.append(row)
        print(f"{p.name:<20} {p.n:>4} {abscissa:>14.4g} {limit:>12.3e} {euler.cost:>12.6g} "
              f"{radau.cost:>12.6g} {diff:>9.1e} {row['seconds']:>8.2f}", file=stream)
    print(f"(uncontrolled, T = 1, Euler dt = half its stability limit; initial states: "
          f"{', '.join(r['problem'] + ':' + r['initial_state'] for r in rows)})", file=stream)
    return rows
