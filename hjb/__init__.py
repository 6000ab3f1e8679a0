"""Semi-Lagrangian solver for the discounted infinite-horizon HJB equation (NumPy + numba).

Quick start::

    import numpy as np, hjb
    grid = hjb.Grid.uniform([-1, -1], [1, 1], [41, 41])
    controls = hjb.control_grid((-2, 2, 301))          # (K, m) discrete control set
    sol = hjb.solve(f, g, grid, controls, discount=0.0,
                    settings=hjb.GridSettings(tol=1e-8))   # how to solve: one object
    sol.value(X), sol.gradient(X), sol.feedback(X)    # X of shape (n, l)

Beyond the grid (l >= 5), a global polynomial value function by policy iteration with
least-squares collocation, with the exact minimizer for control-affine problems::

    sol = hjb.solve_polynomial(f, g, (lo, hi), controls, discount=1.0,
                               settings=hjb.PolynomialSettings(degree=6, minimizer="exact"))

Both results share :class:`HJBResult` (``value``, ``gradient``, ``feedback``, ``converged``,
``iterations``, ``residual``, ``residuals``, ``timings``, ``message``).

``hjb.save(sol, path)`` / ``hjb.load(path, f=model.f, g=model.g)`` store a solution (``f``
and ``g`` are not stored: pass them to ``load`` for ``feedback``); the results also pickle.

``import hjb`` compiles the grid solver's numba kernels on a background thread (about 10 s
of one core the first time after an install, 0.3 s to load them from numba's cache later;
the one a solve needs first, in 1.2-1.5 s); a solve that needs one before it is ready
waits for it, and ``os.fork`` waits for the thread. Processes sharing numba's cache take
turns per kernel (a file lock), so a study's worker processes load what the first one
compiled. Numba's type inference holds the GIL, so Python code of the caller runs slower
meanwhile.

``f(X, U) -> (n, l)`` and ``g(X, U) -> (n,)`` are vectorized NumPy callables; this package
never imports casadi or the other stages of the pipeline, except the NumPy-only serializer
:mod:`problems.container` that every package shares.
"""

from .affine import split as affine_split
from .controls import MAX_CONTROL_BYTES, control_grid, snap
from .grid import Grid
from .interpolation import INTERPOLATIONS, Interpolator
from .io import load, save
from .polynomial import MINIMIZERS, ConditioningWarning, PolynomialSolution, solve_polynomial
from .polyspace import INDEX_SETS
from .protocol import HJBResult
from .result import ConvergenceWarning, GridDetails, HJBSolution, Timings
from .settings import GridSettings, PolynomialSettings
from .solver import default_dt, memory_estimate, solve

__all__ = [
    "Grid",
    "GridSettings",
    "PolynomialSettings",
    "solve",
    "control_grid",
    "snap",
    "HJBSolution",
    "GridDetails",
    "ConvergenceWarning",
    "solve_polynomial",
    "PolynomialSolution",
    "HJBResult",
    "ConditioningWarning",
    "memory_estimate",
    "save",
    "load",
]
