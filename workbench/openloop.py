"""Open-loop optimal control of the full model (validation of feedback costs).

The discounted finite-horizon problem

    minimize  int_0^T g(y, u) exp(-lambda t) dt   s.t.  y' = f(y, u),  y(0) = x0,
              lo <= u <= hi,  u piecewise constant on ``intervals`` equal intervals,

is solved in one of two formulations:

* ``'collocation'``: direct collocation (Radau IIA, L-stable, so the stiff diffusion sets no
  step restriction) with CasADi ``Opti`` and Ipopt. States at every collocation point are
  unknowns, so the NLP has about ``n * intervals * elements * degree`` variables.
* ``'shooting'``: single shooting over the ``intervals * m`` controls. Each hold interval is
  integrated by a fixed number of steps (its own, chosen by a dual-weighted error estimate,
  beyond ``COMPILED_MAX_N`` states) of the linearly implicit Rosenbrock-W method
  ROS34PW2 (Rang and Angermann, BIT 45 (2005); 4 stages, order 3, L-stable, and of order 3
  for *any* matrix in its linear systems). Its matrix is ``I - gamma h A`` with ``A`` the
  sparse Jacobian at the set point, factored once per step size by SuperLU, so a step costs
  four sparse triangular solves and four evaluations of ``f`` and ``g``. The running cost is
  integrated with the same stages (a quadrature of order 3). The gradient is the exact derivative of
  this discrete objective, by its discrete adjoint (four transposed solves and four
  vector-Jacobian products per step); L-BFGS-B handles the control bounds. Memory is
  ``O(n * intervals * substeps)`` for the stored stages, not an NLP in the states.
  Up to ``COMPILED_MAX_N`` states the same step is one CasADi function with ``W``'s dense
  LU unrolled over its nonzeros, differentiated by CasADi in reverse mode, and a whole
  horizon is one call forward and one back, compiled to C and cached on disk
  (:attr:`OpenLoopSettings.compiled`); the same discrete objective and gradient up to rounding.

Both optimizers are local. The result is the best *local* optimum over several starts
(:attr:`OpenLoopSettings.starts`: the uncontrolled run, the LQR closed loop, and any given
guesses), and every start's objective is reported, so the spread shows how non-convex the
problem is. It bounds the cost of a feedback whose control is piecewise constant on the same
intervals only if it is the global optimum, up to the discretization error; the result says
how close to first-order optimal it is (``optimality``) and estimates its discretization
error (``discretization_error``). To compare like with like, the optimal control is
re-simulated with the same stiff integrator and trapezoidal rule as any feedback
(:func:`problems.simulate`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp
import scipy.sparse.linalg as spla

try:  # POSIX: one compiler per cached library (see _compile)
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock, a concurrent compile is wasted work
    fcntl = None

import problems
import reduction
from problems.container import check_choice, flag, real_number, whole_number

__all__ = ["OpenLoopResult", "OpenLoopSettings", "OpenLoopStart", "open_loop_optimum", "HESSIANS",
           "FORMULATIONS", "STARTS"]

HESSIANS = ("limited-memory", "exact")
FORMULATIONS = {
    "auto": "collocation for small n, single shooting above AUTO_SHOOTING_ABOVE_N",
    "collocation": "Radau collocation of states and controls, Ipopt",
    "shooting": "single shooting in the controls (ROS34PW2, exact discrete adjoint), L-BFGS-B",
}
#: Largest default output step of the re-simulation (see :func:`open_loop_optimum`).
DEFAULT_DT = 1e-3

#: Starts of the open-loop optimizer (:attr:`OpenLoopSettings.starts`).
STARTS = {
    "uncontrolled": "the uncontrolled run (control u* on every interval)",
    "lqr": "the LQR closed loop of the linearization at the set point (clipped to the bounds)",
}

# 'auto' uses collocation up to this state dimension and shooting above it. Measured with
# 100 intervals (benchmarks/bench_openloop.py): shooting is several times faster from n = 16
# on diffusion-dominated problems (1-D and 2-D), about as fast for Burgers at n = 61
# (bang-bang control, 64 steps per interval) and slower on the small advection-diffusion
# example; so the paper's problems (n = 61) and the README's (n = 40) keep collocation.
# (Measured before the compiled step of small problems, which made shooting 10 to 20 times
# faster there: the paper's Table 2 settings now ask for shooting explicitly.)
AUTO_SHOOTING_ABOVE_N = 100

# Relative accuracy of the shooting objective aimed at when ``substeps`` is chosen
# automatically (doubling the steps per interval until the objective changes by less).
_SHOOTING_RTOL = 1e-6
_MAX_SUBSTEPS = 64  # steps per interval (one count for all: the compiled horizon)
# Per-interval steps (beyond the compiled size): the smallest step is hold / _MAX_DIVISOR,
# and an interval has at most _MAX_PIECES steps
_MAX_DIVISOR = 4096
_MAX_PIECES = 256


@dataclass(frozen=True, eq=False)
class OpenLoopResult:
    """An open-loop optimum.

    Attributes
    ----------
    t : ndarray, shape (intervals + 1,)
        Control interval boundaries.
    u : ndarray, shape (intervals, m)
        Optimal control, constant on ``[t[k], t[k+1])``.
    cost : float
        Cost of ``u`` re-simulated with ``problems.simulate(method='radau', hold=...)`` and the
        trapezoidal rule on the grid of spacing ``dt`` (comparable with feedback costs).
    objective : float
        The optimizer's optimal objective: the collocation quadrature, or for shooting the
        ROS34PW2 quadrature of the same integral.
    trajectory : problems.Trajectory
        The re-simulation.
    success : bool
    status : str
        Ipopt's return status (collocation) or L-BFGS-B's message (shooting).
    iterations : int
    solve_time : float
        Seconds in the optimizer (for shooting including its integrations).
    message : str
    formulation : str
        ``'collocation'`` or ``'shooting'`` (what ``'auto'`` chose).
    evaluations : int
        Objective evaluations: Ipopt's (collocation) or objective-and-gradient evaluations,
        each one forward and one adjoint integration (shooting).
    substeps : int
        ROS34PW2 steps per control interval (shooting; the largest, where intervals have
        their own: see ``substep_counts``); collocation elements per interval.
    start : str
        The start the optimum came from (see :attr:`OpenLoopSettings.starts`).
    starts : tuple of OpenLoopStart
        Every start that ran, in order: its objective, status, iterations and time.
    optimality : float
        First-order optimality measure at the optimum: the largest projected-gradient
        component (shooting), or Ipopt's dual infeasibility (collocation); 0 at a KKT point.
    discretization_error : float
        Estimated relative discretization error of the optimum, ``|objective - cost| /
        |cost|``: the transcription's quadrature against the re-simulation of the same
        control with another integrator.
    substep_counts : tuple of int
        Per control interval: its ROS34PW2 steps (shooting) or collocation elements.
    """

    t: np.ndarray
    u: np.ndarray
    cost: float
    objective: float
    trajectory: problems.Trajectory
    success: bool
    status: str
    iterations: int
    solve_time: float
    message: str
    formulation: str
    evaluations: int
    substeps: int
    start: str = ""
    starts: tuple = ()
    optimality: float = float("nan")
    discretization_error: float = float("nan")
    substep_counts: tuple = ()

    @property
    def spread(self) -> float:
        """Relative spread of the finite objectives over the starts (0 for one start)."""
        values = [st.objective for st in self.starts if np.isfinite(st.objective)]
        if len(values) < 2:
            return 0.0
        return float((max(values) - min(values)) / max(abs(min(values)), 1e-300))

    def control(self, t: float) -> np.ndarray:
        """The optimal control at time ``t`` (piecewise constant), shape (m,)."""
        return _piecewise_constant(self.u, self.t[-1], t)


@dataclass(frozen=True)
class OpenLoopStart:
    """One start of :func:`open_loop_optimum`: where it began and where it ended.

    Attributes
    ----------
    name : str
        ``'uncontrolled'``, ``'lqr'``, or the name of a given initial guess.
    objective : float
        The optimizer's objective at its end (``inf`` if the start was skipped).
    success : bool
    status : str
        The optimizer's status, or why the start was skipped.
    iterations : int
    solve_time : float
    """

    name: str
    objective: float
    success: bool
    status: str
    iterations: int
    solve_time: float


def _piecewise_constant(u: np.ndarray, T: float, t: float) -> np.ndarray:
    # Interval index with a tolerance, so t = k T / N in floating point picks interval k.
    k = int(np.floor(t * len(u) / T + 1e-9))
    return u[min(max(k, 0), len(u) - 1)]


def _radau_coefficients(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Collocation nodes (with 0), derivative matrix C and quadrature weights B."""
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    C = np.zeros((degree + 1, degree + 1))
    B = np.zeros(degree + 1)
    for j in range(degree + 1):
        basis = np.poly1d([1.0])
        for r in range(degree + 1):
            if r != j:
                basis *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        dbasis = np.polyder(basis)
        C[j] = [dbasis(tau[r]) for r in range(degree + 1)]
        B[j] = np.polyint(basis)(1.0)
    return tau, C, B


# ROS34PW2 (Rang & Angermann 2005) in the form
#   (I - gamma h A) k_i = h f(y + sum_j alpha_ij k_j) + h A sum_j gamma_ij k_j,
#   y_next = y + sum_i b_i k_i.
_GAMMA = 0.435866521508459
_ALPHA = np.array([
    [0.0, 0.0, 0.0, 0.0],
    [0.87173304301691801, 0.0, 0.0, 0.0],
    [0.84457060015369423, -0.11299064236484185, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
])
_GAMMAS = np.array([
    [0.0, 0.0, 0.0, 0.0],
    [-0.87173304301691801, 0.0, 0.0, 0.0],
    [-0.90338057013044082, 0.054180672388095326, 0.0, 0.0],
    [0.24212380706095346, -1.2232505839045147, 0.54526025533510214, 0.0],
])
_B = np.array([0.24212380706095346, -1.2232505839045147, 1.5452602553351020, _GAMMA])
_C = _ALPHA.sum(axis=1)  # stage times as fractions of the step


class _Evaluator:
    """A ``casadi.Function`` called through preallocated NumPy buffers (no ``DM`` round trips,
    which cost more than the evaluation itself for large ``n``). Returns copies; the buffers
    are scratch space, so one evaluator must not be called from two threads at once."""

    def __init__(self, fn: ca.Function):
        self._fn = fn
        self._buf, self._eval = fn.buffer()
        self._args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self._res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args) -> list[np.ndarray]:
        for a, value in zip(self._args, args):
            a[:] = np.ravel(value)
        self._eval()
        return [r.copy() for r in self._res]


@dataclass(frozen=True, eq=False)
class _HoldStep:
    """One hold interval under a constant control: ``(x, u, t0) -> (x(t0 + hold), cost)``.

    ``cost`` is ``int_{t0}^{t0 + hold} exp(-discount t) g(y, u) dt``. Both come from
    ``substeps`` ROS34PW2 steps of size ``h = hold / substeps`` with the matrix
    ``W = I - gamma h A`` (``A`` sparse, ``W`` factored once). :meth:`adjoint` is the exact
    derivative of that discrete map.

    This is the building block a closed-loop simulator can share: the forward step alone is
    a fixed-step L-stable stiff integrator of order 3 with sparse linear algebra.
    """

    n: int
    m: int
    hold: float
    substeps: int
    discount: float
    A: sp.csr_matrix
    AT: sp.csr_matrix
    lu: spla.SuperLU
    fg: _Evaluator  # (y, u) -> (f, g)
    vjp: _Evaluator  # (y, u, fbar, gbar) -> (f_y' fbar + gbar g_y, f_u' fbar + gbar g_u)
    mass: Any = None  # M of M y' = f (None: the identity); W = M - gamma h A
    compiler: Any = None  # _StepCompiler (small n), or None: the step by step path above
    compiled: Any = None  # _CompiledStep of this step size, or None

    @property
    def h(self) -> float:
        """Step size."""
        return self.hold / self.substeps

    def forward(self, x: np.ndarray, u: np.ndarray, t0: float) -> tuple[np.ndarray, float, np.ndarray]:
        """State at ``t0 + hold`` (n,), discounted cost over the interval, stages (substeps, 4, n)."""
        h, lam = self.h, self.discount
        stages = np.empty((self.substeps, 4, self.n))
        y = np.array(x, dtype=float)
        cost = 0.0
        for s in range(self.substeps):
            t = t0 + s * h
            k = []
            for i in range(4):
                Y = stages[s, i]
                Y[:] = y
                mix = np.zeros(self.n) if i else None
                for j in range(i):
                    if _ALPHA[i, j]:
                        Y += _ALPHA[i, j] * k[j]
                    if _GAMMAS[i, j]:
                        mix += _GAMMAS[i, j] * k[j]
                fY, gY = self.fg(Y, u)
                rhs = h * fY
                if i:
                    rhs += h * (self.A @ mix)
                k.append(self.lu.solve(rhs))
                cost += h * _B[i] * np.exp(-lam * (t + _C[i] * h)) * gY[0]
            for i in range(4):
                y += _B[i] * k[i]
        return y, cost, stages

    def adjoint(
        self, stages: np.ndarray, u: np.ndarray, t0: float, ybar: np.ndarray, cbar: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gradients ``(dJ/dx, dJ/du)`` of ``J = ybar' x(t0 + hold) + cbar cost``, shapes (n,), (m,)."""
        h, lam = self.h, self.discount
        ybar = np.array(ybar, dtype=float)
        ubar = np.zeros(self.m)
        for s in range(self.substeps - 1, -1, -1):
            t = t0 + s * h
            kbar = [_B[i] * ybar for i in range(4)]
            for i in range(3, -1, -1):
                rbar = self.lu.solve(kbar[i], trans="T")
                weight = cbar * h * _B[i] * np.exp(-lam * (t + _C[i] * h))
                Ybar, ub = self.vjp(stages[s, i], u, h * rbar, weight)
                ubar += ub
                ybar += Ybar
                if i:
                    mixbar = h * (self.AT @ rbar)
                    for j in range(i):
                        kbar[j] = kbar[j] + _ALPHA[i, j] * Ybar + _GAMMAS[i, j] * mixbar
        return ybar, ubar


def _hold_step(problem: problems.Problem, hold: float, substeps: int, *,
               compiled: bool = True) -> _HoldStep:
    """The shooting integrator of one hold interval (see :class:`_HoldStep`); ``compiled``:
    with the compiled horizon of :class:`_StepCompiler` where the problem is small enough."""
    y, u = problem.state, problem.control
    f, g = problem.rhs, problem.cost
    if problem.n >= problems.SPLIT_MIN_N and isinstance(y, ca.SX):
        # f by its sparse affine part and an elementwise rest, as problems.simulate does:
        # CasADi's SX graph of a large stencil costs most of a step (half of a gradient at
        # n = 10^4), the split's MX products and their reverse derivatives a fraction of it
        split = problems.split_of(problem, problems.problem_fingerprint(problem))
        if split is not None:
            Y, Uc = ca.MX.sym("y", problem.n), ca.MX.sym("u", problem.m)
            f, g = split.function(Y, Uc), ca.Function("g", [y, u], [g])(Y, Uc)
            y, u = Y, Uc
    fbar, gbar = type(y).sym("fbar", problem.n), type(y).sym("gbar")
    vjp = ca.Function("vjp", [y, u, fbar, gbar], [
        ca.densify(ca.jtimes(f, y, fbar, True) + gbar * ca.gradient(g, y)),
        ca.densify(ca.jtimes(f, u, fbar, True) + gbar * ca.gradient(g, u)),
    ])
    ys, us = problem.set_point
    jac = problem.functions.f_y(ys, us)  # sparse DM
    A = sp.csr_matrix(jac.sparse()) if jac.nnz() else sp.csr_matrix((problem.n, problem.n))
    compiler = _StepCompiler(problem, A) if compiled and _StepCompiler.fits(problem, A) else None
    return _HoldStep(n=problem.n, m=problem.m, hold=hold, substeps=substeps,
                     discount=problem.discount, A=A, AT=A.T.tocsr(),
                     lu=_factor(A, hold / substeps, problem.mass), mass=problem.mass,
                     fg=_Evaluator(ca.Function("fg", [y, u], [ca.densify(f), ca.densify(g)])),
                     vjp=_Evaluator(vjp), compiler=compiler,
                     compiled=None if compiler is None else compiler.at(hold / substeps))


def _factor(A: sp.csr_matrix, h: float, mass: Any = None) -> spla.SuperLU:
    """SuperLU of ``W = I - gamma h A`` (minimum degree on ``A' + A``: about half the fill of
    the default COLAMD for a 5-point Laplacian). With a mass matrix, ``W = M - gamma h A``:
    the W-method for ``y' = M^{-1} f`` multiplied by M (the stages solve
    ``(M - gamma h A) k_i = h f(Y_i) + h A sum_j gamma_ij k_j``)."""
    I = sp.identity(A.shape[0], format="csc") if mass is None else sp.csc_matrix(mass)
    W = (I - _GAMMA * h * A).tocsc()
    # finite elements (a mass matrix; unstructured numbering): COLAMD, as in HeldRadau
    return spla.splu(W, permc_spec="MMD_AT_PLUS_A" if mass is None else "COLAMD")


# -- the compiled step (small n) ---------------------------------------------------------
# Up to COMPILED_MAX_N states (and _COMPILED_MAX_NNZ nonzeros in W's LU and A), one
# ROS34PW2 step is one CasADi SX function: the solves with W are its dense LU (partial
# pivoting) unrolled over the nonzeros, so a banded W costs O(n) per solve, with the step
# size and the LU values as parameters (one function for every step size). Its reverse-mode
# derivative is the discrete adjoint, and a whole horizon is one ``mapaccum`` call of each,
# compiled to C once (cached on disk by the hash of the source) when a C compiler is found.
COMPILED_MAX_N = 1000
_COMPILED_MAX_NNZ = 20_000  # nonzeros of W's LU and of A
# C compilation only up to this many instructions of the step (Burgers, n = 61: 7900, its
# reverse 19100, about 7 s of gcc -O1 together); larger steps run in CasADi's interpreter.
_COMPILED_MAX_INSTRUCTIONS = 15_000
_CC_FLAGS = ("-O1", "-shared", "-fPIC")


def _cache_dir() -> str:
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "hjbmor", "openloop")


def _compile(functions: list, tag: str) -> tuple[list, bool]:
    """``functions`` compiled to one shared library (or themselves if that fails), and
    whether they were compiled. The library is cached under :func:`_cache_dir` by the hash of
    its C source and the compiler flags, so a second process loads it without compiling."""
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        return functions, False
    gen = ca.CodeGenerator(f"{tag}.c", {"with_header": False})
    for fn in functions:
        gen.add(fn)
    source = gen.dump()
    digest = hashlib.sha256((source + " ".join(_CC_FLAGS) + cc).encode()).hexdigest()[:20]
    try:
        folder = _cache_dir()
        os.makedirs(folder, mode=0o700, exist_ok=True)
        library = os.path.join(folder, f"{tag}_{digest}.so")
        if not _private(folder):
            return functions, False  # another user could plant the library: do not load it
        # one compiler per library: a second process (a sweep's other worker) waits for it
        with open(library + ".lock", "w") as lock:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_EX)
            if not os.path.exists(library):
                _build_library(cc, source, folder, tag, library)
        if not _private(library):
            return functions, False
        return [ca.external(fn.name(), library) for fn in functions], True
    except (OSError, subprocess.SubprocessError, RuntimeError):
        return functions, False


def _private(path: str) -> bool:
    """Whether ``path`` and the three folders above it belong to this user (or root) and
    nobody else may write them (not others; not the group, unless it is the user's own
    primary group): only then is a cached library loaded, since loading it runs its code.
    Always False where there are no POSIX owners."""
    if not hasattr(os, "getuid"):
        return False
    uid, gid = os.getuid(), os.getgid()
    path = os.path.abspath(path)
    for _ in range(4):  # e.g. the library, openloop/, hjbmor/, the cache root
        info = os.stat(path)
        group_writes = info.st_mode & 0o020 and info.st_gid != gid
        if info.st_uid not in (uid, 0) or info.st_mode & 0o002 or group_writes:
            return False
        path = os.path.dirname(path)
    return True


def _build_library(cc: str, source: str, folder: str, tag: str, library: str) -> None:
    """Compile ``source`` to ``library`` (in a scratch folder beside it, then renamed)."""
    with tempfile.TemporaryDirectory(dir=folder) as work:
        c_file = os.path.join(work, f"{tag}.c")
        with open(c_file, "w") as handle:
            handle.write(source)
        built = os.path.join(work, "lib.so")
        subprocess.run([cc, *_CC_FLAGS, c_file, "-o", built, "-lm"], check=True,
                       capture_output=True, timeout=600)
        os.replace(built, library)  # atomic: a concurrent reader sees all or nothing


def _lu_parts(W: np.ndarray):
    """Partial-pivoting LU of the dense ``W``: row order ``perm`` (``W[perm] = L U``), the
    nonzero masks of the strict lower part of L and of U, and the factor."""
    lu, piv = scipy.linalg.lu_factor(W, check_finite=False)
    perm = np.arange(len(W))
    for i, p in enumerate(piv):
        perm[i], perm[p] = perm[p], perm[i]
    return perm, np.tril(lu, -1) != 0, np.triu(lu) != 0, lu


class _StepCompiler:
    """Builds (and keeps) the compiled ROS34PW2 step of one problem for any step size."""

    def __init__(self, problem: problems.Problem, A: sp.csr_matrix, *, compile_c: bool = True):
        self.n, self.m = problem.n, problem.m
        self.A = A
        self.discount = problem.discount
        self.eye = np.eye(self.n) if problem.mass is None else (
            problem.mass.toarray() if sp.issparse(problem.mass) else np.asarray(problem.mass, dtype=float))
        self.fg = ca.Function("fg", [problem.state, problem.control],
                              [ca.densify(problem.rhs), ca.densify(problem.cost)])
        self.compile_c = compile_c
        self._built: dict = {}

    @staticmethod
    def fits(problem: problems.Problem, A: sp.csr_matrix) -> bool:
        """Whether the problem is small enough for the compiled step (see COMPILED_MAX_N)."""
        return (problem.n <= COMPILED_MAX_N and A.nnz <= _COMPILED_MAX_NNZ
                and isinstance(problem.state, ca.SX)
                and problem.functions.f.n_instructions() <= 5 * _COMPILED_MAX_NNZ)

    def at(self, h: float) -> "_CompiledStep | None":
        """The compiled step of size ``h`` (None if its LU is too dense)."""
        perm, lmask, umask, lu = _lu_parts(self.eye - _GAMMA * h * self.A.toarray())
        if lmask.sum() + umask.sum() > _COMPILED_MAX_NNZ or not np.all(np.diag(lu)):
            return None
        key = (perm.tobytes(), np.packbits(lmask).tobytes(), np.packbits(umask).tobytes())
        if key not in self._built:
            self._built[key] = self._build(perm, lmask, umask) + ({},)
        forward, reverse, compiled, maps = self._built[key]
        prm = np.concatenate([[h], lu[lmask], lu[umask]])
        return _CompiledStep(forward=forward, reverse=reverse, prm=prm, compiled=compiled,
                             maps=maps)

    def _build(self, perm, lmask, umask):
        n, m = self.n, self.m
        x, c, u, t = ca.SX.sym("x", n), ca.SX.sym("c"), ca.SX.sym("u", m), ca.SX.sym("t")
        li, lj = np.nonzero(lmask)
        ui, uj = np.nonzero(umask)
        prm = ca.SX.sym("p", 1 + len(li) + len(ui))
        h = prm[0]
        lower = [[] for _ in range(n)]
        for idx, (i, j) in enumerate(zip(li, lj)):
            lower[i].append((j, prm[1 + idx]))
        upper, diag = [[] for _ in range(n)], [None] * n
        for idx, (i, j) in enumerate(zip(ui, uj)):
            value = prm[1 + len(li) + idx]
            if i == j:
                diag[i] = value
            else:
                upper[i].append((j, value))

        def solve(b):  # W x = b with W[perm] = L U
            b = ca.vertsplit(b)
            z = [None] * n
            for i in range(n):
                s = b[perm[i]]
                for j, v in lower[i]:
                    s = s - v * z[j]
                z[i] = s
            out = [None] * n
            for i in range(n - 1, -1, -1):
                s = z[i]
                for j, v in upper[i]:
                    s = s - v * out[j]
                out[i] = s / diag[i]
            return ca.vertcat(*out)

        A = ca.DM(sp.csc_matrix(self.A))
        k, cost = [], c
        for i in range(4):
            Y, mix = x, 0
            for j in range(i):
                if _ALPHA[i, j]:
                    Y = Y + _ALPHA[i, j] * k[j]
                if _GAMMAS[i, j]:
                    mix = mix + _GAMMAS[i, j] * k[j]
            fY, gY = self.fg(Y, u)
            rhs = h * fY + (h * ca.mtimes(A, mix) if i else 0)
            k.append(solve(rhs))
            cost = cost + h * _B[i] * ca.exp(-self.discount * (t + _C[i] * h)) * gY
        z, out = ca.vertcat(x, c), ca.vertcat(x + sum(_B[i] * k[i] for i in range(4)), cost)
        zbar = ca.SX.sym("zbar", n + 1)
        forward = ca.Function("ros34pw2_step", [z, u, t, prm], [out])
        reverse = ca.Function("ros34pw2_step_reverse", [zbar, z, u, t, prm],
                              [ca.jtimes(out, z, zbar, True), ca.jtimes(out, u, zbar, True)])
        if self.compile_c and forward.n_instructions() <= _COMPILED_MAX_INSTRUCTIONS:
            (forward, reverse), compiled = _compile([forward, reverse], "ros34pw2")
        else:
            compiled = False
        return forward, reverse, compiled


class _Buffered:
    """A ``casadi.Function`` called through its buffers: NumPy inputs in column-major order
    (C order of the transposed shape), outputs written into preallocated vectors (returned,
    and overwritten by the next call) instead of DM round trips (25 ms for 8000 states)."""

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        self._res = [np.empty(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, r in enumerate(self._res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self, *args) -> list[np.ndarray]:
        keep = [np.ascontiguousarray(a, dtype=float).reshape(-1) for a in args]
        for i, a in enumerate(keep):
            self._buf.set_arg(i, memoryview(a))
        self._eval()
        return self._res


@dataclass(frozen=True, eq=False)
class _CompiledStep:
    """One step size of :class:`_StepCompiler`: ``forward(z, u, t, p) -> z_next`` on ``z = [x;
    cost]`` and its reverse ``(zbar, z, u, t, p) -> (zbar_prev, ubar)``, with parameters
    ``prm = [h, LU values]``; ``compiled`` says whether they are C or CasADi's interpreter."""

    forward: ca.Function
    reverse: ca.Function
    prm: np.ndarray
    compiled: bool
    maps: dict = dataclasses.field(default_factory=dict, repr=False)  # shared by step sizes

    def _horizon(self, which: str, substeps: int, intervals: int) -> ca.Function:
        """``mapaccum`` over the intervals of one over the steps of an interval (creating a
        single ``mapaccum`` over all steps took 0.8 s for 8000 of them)."""
        key = (which, substeps, intervals)
        if key not in self.maps:
            fn = getattr(self, which)
            z, u = ca.MX.sym("z", fn.size1_in(0)), ca.MX.sym("u", fn.size1_in(2 if which == "reverse" else 1))
            t, p = ca.MX.sym("t", 1, substeps), ca.MX.sym("p", fn.size1_in(fn.n_in() - 1))
            inner = fn.mapaccum(substeps)
            if which == "forward":
                Z = inner(z, ca.repmat(u, 1, substeps), t, p)
                interval = ca.Function("interval", [z, u, t, p], [Z[:, -1], Z])
            else:
                before = ca.MX.sym("before", fn.size1_in(1), substeps)
                zbar, ubar = inner(z, before, ca.repmat(u, 1, substeps), t, p)
                interval = ca.Function("interval_reverse", [z, before, u, t, p],
                                       [zbar[:, -1], ca.sum2(ubar)])
            # the parameters are the same on every interval: repeated inside the function
            # (the buffer interface does not broadcast a mapped input as a call does)
            args = [ca.MX.sym(f"a{i}", interval.sparsity_in(i).size1(),
                              interval.sparsity_in(i).size2() * (intervals if i else 1))
                    for i in range(interval.n_in() - 1)]  # the first is accumulated
            horizon = ca.Function("horizon", args + [p], interval.mapaccum(intervals)(
                *args, ca.repmat(p, 1, intervals)))
            self.maps[key] = _Buffered(horizon)
        return self.maps[key]

    def objective(self, x0, U, hold, substeps, *, gradient):
        """As :func:`_shooting_objective`, in one ``mapaccum`` call forward and one back."""
        N, m = U.shape
        n = len(x0)
        h = hold / substeps
        t_steps = (np.arange(N)[:, None] * hold + np.arange(substeps)[None, :] * h).reshape(1, -1)
        z0 = np.append(x0, 0.0)
        _, Z = self._horizon("forward", substeps, N)(z0, U, t_steps, self.prm)
        Z = Z.reshape(N * substeps, n + 1)  # row k: the state and cost after step k
        total = float(Z[-1, n])
        if not np.isfinite(total) or not np.all(np.isfinite(Z[-1, :n])):
            return np.inf, (np.zeros_like(U) if gradient else None)
        if not gradient:
            return total, None
        before = np.vstack([z0, Z[:-1]])[::-1]  # each step's start, last first
        zbar = np.zeros(n + 1)
        zbar[n] = 1.0
        _, ubar = self._horizon("reverse", substeps, N)(zbar, before, U[::-1], t_steps[:, ::-1],
                                                        self.prm)
        ubar = ubar.reshape(N, m)[::-1].copy()
        return total, ubar


def _shooting_objective(step, x0: np.ndarray, U: np.ndarray, *, gradient: bool):
    """Discounted cost of the piecewise-constant control ``U`` (N, m), and its gradient (N, m).

    ``step`` is one :class:`_HoldStep` for every interval, or per interval the list of its
    steps (each a :class:`_HoldStep` of one step, applied in turn; see :func:`_pieces`)."""
    if isinstance(step, _HoldStep) and step.compiled is not None:
        return step.compiled.objective(x0, U, step.hold, step.substeps, gradient=gradient)
    total, grad, _ = _sweep(step, x0, U, gradient=gradient)
    return total, grad


def _sweep(step, x0, U, *, gradient, trace=False):
    """The step-by-step objective and gradient of :func:`_shooting_objective`; with ``trace``
    also, per interval and for each of its pieces, ``(start state, end state, cost, t0,
    dJ/dx at the end)``."""
    N = U.shape[0]
    plan = [[step]] * N if isinstance(step, _HoldStep) else step
    hold = sum(piece.hold for piece in plan[0])
    x, total, tapes, times, records = x0, 0.0, [], [], []
    for k in range(N):
        t, tape, when, record = k * hold, [], [], []
        for piece in plan[k]:
            start = x
            x, cost, stages = piece.forward(x, U[k], t)
            total += cost
            if trace:
                record.append([start, x, cost, t, None])
            if gradient:
                tape.append(stages)
            when.append(t)
            t += piece.hold
        tapes.append(tape)
        times.append(when)
        records.append(record)
    if not np.isfinite(total) or not np.all(np.isfinite(x)):
        return np.inf, (np.zeros_like(U) if gradient else None), None
    if not gradient:
        return total, None, (records if trace else None)
    grad = np.zeros_like(U)
    xbar = np.zeros(len(x0))
    for k in range(N - 1, -1, -1):
        for i in range(len(plan[k]) - 1, -1, -1):
            if trace:
                records[k][i][4] = xbar
            xbar, ub = plan[k][i].adjoint(tapes[k][i], U[k], times[k][i], xbar)
            grad[k] += ub
            tapes[k][i] = None
    return total, grad, (records if trace else None)


def _pieces(pool: dict, plans) -> list:
    """Per interval its steps: ``plans[k]`` lists divisors ``d`` (steps of ``hold / d``, the
    ``1 / d`` summing to 1), and ``pool[d]`` is the one-step :class:`_HoldStep` of that size
    (one LU per step size, shared by every interval; missing ones are added to ``pool``)."""
    base = pool[1]
    for d in {d for plan in plans for d in plan} - set(pool):
        h = base.hold / d
        pool[d] = dataclasses.replace(base, hold=h, lu=_factor(base.A, h, base.mass))
    return [[pool[d] for d in plan] for plan in plans]


def _piece_errors(pool: dict, plans, x0, U):
    """The objective of ``U`` with the steps ``plans``, and each step's share of its error
    (per interval a list, in the steps' order).

    The dual-weighted local error: each step is taken again as two steps of half its size
    from the same state, and ``e = 8/7 (dc + xbar' dx)`` with ``dc``, ``dx`` the changes of
    the step's cost and end state and ``xbar = dJ/dx`` at its end (the discrete adjoint);
    for a method of order 3 the local error of the two halves is 1/8 of the whole step's, so
    ``8/7`` of the change is the coarser step's. The objective's error is about the sum of
    the shares to first order."""
    value, _, records = _sweep(_pieces(pool, plans), x0, U, gradient=True, trace=True)
    if records is None:
        return value, None
    halves = _pieces(pool, [[2 * d for d in plan] for plan in plans])
    errors = []
    for k, record in enumerate(records):
        out = []
        for (start, end, cost, t, xbar), half in zip(record, halves[k]):
            x, c1, _ = half.forward(start, U[k], t)
            x, c2, _ = half.forward(x, U[k], t + half.hold)
            out.append(8 / 7 * ((c1 + c2 - cost) + xbar @ (x - end)))
        errors.append(out)
    return value, errors


def _choose_plans(pool: dict, plans, x0, U) -> tuple[list, float]:
    """The fewest steps (``plans``' steps split in 2 or 4 where needed, down to
    ``hold / _MAX_DIVISOR`` and at most ``_MAX_PIECES`` per interval) for an estimated
    relative error of the objective (``sum |e| / |J|``) within the aim; returns the plans
    and that estimate."""
    plans = [tuple(plan) for plan in plans]
    error = np.inf
    for _ in range(4 * int(np.log2(_MAX_DIVISOR))):
        value, errors = _piece_errors(pool, plans, x0, U)
        if errors is None:  # blew up: every step split in two
            error = np.inf
            splits = [[2] * len(plan) for plan in plans]
        else:
            flat = np.abs(np.concatenate([np.asarray(e, float) for e in errors]))
            aim = _SHOOTING_RTOL * abs(value)
            error = float(flat.sum() / max(abs(value), 1e-300))
            if flat.sum() <= aim:
                break
            # equidistributed: a step above its share of the aim is split, the ones below it
            # sum to less than the aim; a split in s cuts a step's error about s^3 times, so
            # in 2, or in 4 where that is still short of half the share
            share = aim / flat.size
            splits = [[1 if abs(e) <= share else 2 if abs(e) <= 32 * share else 4 for e in row]
                      for row in errors]
        new = []
        for plan, split in zip(plans, splits):
            steps = []
            for d, s in zip(plan, split):
                s = min(s, max(1, _MAX_DIVISOR // d))
                steps += [d * s] * s
            new.append(tuple(steps) if len(steps) <= _MAX_PIECES else plan)
        if new == plans:  # at the caps
            break
        plans = new
    return plans, error


def _resized(step: _HoldStep, substeps: int) -> _HoldStep:
    """The same integrator with ``substeps`` steps per interval (only ``W`` is refactored)."""
    h = step.hold / substeps
    return dataclasses.replace(step, substeps=substeps, lu=_factor(step.A, h, step.mass),
                               compiled=None if step.compiler is None else step.compiler.at(h))


def _doubled(x0, U, step, value) -> tuple[_HoldStep, float, float]:
    """Twice the steps per interval, the objective of ``U`` with them, and the estimated
    relative error of ``value`` (the objective with ``step``): for order 3 the error of the
    coarser run is about 8/7 of the change."""
    finer = _resized(step, 2 * step.substeps)
    fine_value, _ = _shooting_objective(finer, x0, U, gradient=False)
    error = 8 / 7 * abs(fine_value - value) / abs(fine_value) if np.isfinite(value) else np.inf
    return finer, fine_value, float(error)


def _choose_substeps(step, x0, U) -> _HoldStep:
    """Fewest steps per interval (``step``'s times a power of 2, at most the cap) accurate
    enough for ``U``."""
    value, _ = _shooting_objective(step, x0, U, gradient=False)
    while step.substeps < _MAX_SUBSTEPS:
        finer, fine_value, error = _doubled(x0, U, step, value)
        if error <= _SHOOTING_RTOL:
            break
        step, value = finer, fine_value
    return step


def _initial_controls(problem, T, intervals, initial_guess) -> np.ndarray:
    lo, hi = problem.control_bounds
    if initial_guess is None:
        U = np.tile(problem.set_point[1], (intervals, 1))
    else:
        t_int = (T / intervals) * (np.arange(intervals) + 0.5)
        U = np.stack([np.interp(t_int, initial_guess.t, initial_guess.u[:, i])
                      for i in range(problem.m)], axis=1)
    return np.clip(U, lo, hi)


def _shooting(problem, x0, T, *, intervals, initial_guess, tol, max_iter, substeps, progress,
              compiled=True):
    U = _initial_controls(problem, T, intervals, initial_guess).ravel()
    start = time.perf_counter()
    hold, m = T / intervals, problem.m
    step = _hold_step(problem, hold, substeps or 1, compiled=compiled)
    # Beyond the compiled step's size every interval gets its own substeps (a discontinuous
    # state's fast modes need many steps in the first intervals only); the compiled horizon
    # (and its reference, compiled=False on the same problem) keeps one count for all.
    per_interval = step.compiler is None and not _StepCompiler.fits(problem, step.A)
    if per_interval:
        pool = {1: step if step.substeps == 1 else _resized(step, 1)}
        plans = [(substeps or 1,) * (substeps or 1)] * intervals
        if substeps is None:
            plans, _ = _choose_plans(pool, plans, x0, U.reshape(intervals, m))
        plan = _pieces(pool, plans)
    else:
        if substeps is None:
            step = _choose_substeps(step, x0, U.reshape(intervals, m))
        plan = step
    lo = np.repeat(problem.control_bounds[0][None], intervals, 0).ravel()
    hi = np.repeat(problem.control_bounds[1][None], intervals, 0).ravel()
    last, count = {}, {"iterations": 0, "evaluations": 0}

    def counts():
        return (np.array([len(p) for p in plans]) if per_interval
                else np.full(intervals, plan.substeps))

    def steps_text(name="steps") -> str:
        c = counts()
        return (f"{c.min()}-{c.max()} {name} per interval, {c.sum()} in all"
                if c.min() < c.max() else f"{c[0]} {name} per interval")

    def fun(v):
        value, grad = _shooting_objective(last["plan"], x0, v.reshape(intervals, m), gradient=True)
        last.update(x=v.copy(), value=value, grad=grad.ravel())
        count["evaluations"] += 1
        return value, grad.ravel()

    def callback(intermediate_result):
        count["iterations"] += 1
        if progress:
            print(f"shooting: iteration {count['iterations']:3d}  objective {last['value']:.10g}"
                  f"  projected gradient {_projected_gradient(last['x'], last['grad'], lo, hi):.2e}"
                  f"  ({steps_text()})  {time.perf_counter() - start:.1f} s", file=sys.stderr,
                  flush=True)

    while True:
        last["plan"] = plan
        res = scipy.optimize.minimize(
            fun, U, jac=True, method="L-BFGS-B", bounds=scipy.optimize.Bounds(lo, hi),
            callback=callback,
            options={"gtol": tol, "ftol": 1e-14, "maxiter": max(1, max_iter - count["iterations"]),
                     "maxfun": 2 * max_iter + 10},
        )
        U = res.x
        # checked again at the optimum, whose jumps between intervals can need more steps
        # than the (often constant) initial control; re-optimized from there if so
        if per_interval:
            if substeps is None and res.success:
                more, error = _choose_plans(pool, plans, x0, U.reshape(intervals, m))
            else:
                value, errors = _piece_errors(pool, plans, x0, U.reshape(intervals, m))
                more, error = plans, (np.inf if errors is None else float(
                    sum(np.abs(e).sum() for e in errors) / max(abs(value), 1e-300)))
            if more == plans:
                break
            plans = more
            plan = _pieces(pool, plans)
            continue
        finer, _, error = _doubled(x0, U.reshape(intervals, m), plan, res.fun)
        if (substeps is not None or error <= _SHOOTING_RTOL or plan.substeps >= _MAX_SUBSTEPS
                or not res.success):
            break
        plan = finer
    pg = _projected_gradient(res.x, res.jac, lo, hi)
    status = str(res.message)
    detail = f"largest projected gradient {pg:.1e}; estimated relative error of the objective {error:.0e}"
    if substeps is None and res.success and error > _SHOOTING_RTOL:
        cap = (f"steps down to hold/{_MAX_DIVISOR} and at most {_MAX_PIECES} per interval"
               if per_interval else f"{plan.substeps} steps per interval")
        warnings.warn(f"shooting objective's estimated relative error {error:.1e} exceeds "
                      f"{_SHOOTING_RTOL:g} with {cap} (the cap); pass more intervals or "
                      "formulation='collocation'", RuntimeWarning, stacklevel=3)
    return dict(u=U.reshape(intervals, m), objective=float(res.fun), success=bool(res.success),
                status=status, message=f"L-BFGS-B: {status} after {count['iterations']} "
                f"iterations, {count['evaluations']} gradients "
                f"({steps_text('ROS34PW2 steps')}; {detail})", iterations=count["iterations"],
                evaluations=count["evaluations"], solve_time=time.perf_counter() - start,
                substeps=int(counts().max()), substep_counts=tuple(int(c) for c in counts()),
                optimality=pg)


def _projected_gradient(x, grad, lo, hi) -> float:
    """Largest component of the gradient projected on the box (zero at a KKT point)."""
    return float(np.abs(np.clip(x - grad, lo, hi) - x).max())


def _collocation(problem, x0, T, *, intervals, elements, degree, initial_guess, dt, tol,
                 max_iter, hessian):
    n, m = problem.n, problem.m
    lo, hi = problem.control_bounds
    E = intervals * elements
    h = T / E
    tau, C, B = _radau_coefficients(degree)
    f, g = problem.functions.f, problem.functions.g

    opti = ca.Opti()
    X0 = opti.variable(n, E + 1)  # element start states
    Xc = opti.variable(n, E * degree)  # collocation states, element-major
    U = opti.variable(m, intervals)
    # control of each element: U @ kron(I, 1') repeats each interval's control
    U_el = U @ ca.DM(np.kron(np.eye(intervals), np.ones((1, elements))))
    U_col = U_el @ ca.DM(np.kron(np.eye(E), np.ones((1, degree))))
    F = f.map(E * degree)(Xc, U_col)
    G = g.map(E * degree)(Xc, U_col)
    t_col = (np.arange(E)[:, None] + tau[None, 1:]) * h  # (E, degree)
    weights = (h * B[1:] * np.exp(-problem.discount * t_col)).reshape(1, -1)
    objective = ca.mtimes(G, ca.DM(weights).T)
    for j in range(1, degree + 1):
        lhs = C[0, j] * X0[:, :E]
        for r in range(1, degree + 1):
            lhs = lhs + C[r, j] * Xc[:, r - 1 :: degree]
        if problem.mass is not None:  # M y' = f
            lhs = ca.DM(sp.csc_matrix(problem.mass)) @ lhs
        opti.subject_to(lhs == h * F[:, j - 1 :: degree])
    opti.subject_to(X0[:, 1:] == Xc[:, degree - 1 :: degree])  # Radau: end = last node
    opti.subject_to(X0[:, 0] == x0)
    for i in range(m):
        if np.isfinite(lo[i]):
            opti.subject_to(U[i, :] >= lo[i])
        if np.isfinite(hi[i]):
            opti.subject_to(U[i, :] <= hi[i])
    opti.minimize(objective)

    guess = initial_guess or problems.simulate(problem, x0, T, method="radau", dt=dt)
    t_el = h * np.arange(E + 1)
    interp = lambda times, arr: np.stack([np.interp(times, guess.t, arr[:, k]) for k in range(arr.shape[1])])
    opti.set_initial(X0, interp(t_el, guess.y))
    opti.set_initial(Xc, interp(t_col.ravel(), guess.y))
    opti.set_initial(U, _initial_controls(problem, T, intervals, guess).T)
    ipopt = {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter,
             "constr_viol_tol": tol}
    if hessian == "limited-memory":
        ipopt["hessian_approximation"] = "limited-memory"
    opti.solver("ipopt", {"print_time": False, "expand": True}, ipopt)
    start = time.perf_counter()
    try:
        sol = opti.solve()
        stats = sol.stats()
        u_opt = np.asarray(sol.value(U), dtype=float).reshape(m, intervals).T
        obj = float(sol.value(objective))
    except RuntimeError:
        stats = opti.stats()
        u_opt = np.asarray(opti.debug.value(U), dtype=float).reshape(m, intervals).T
        obj = float(opti.debug.value(objective))
    solve_time = time.perf_counter() - start
    status = str(stats.get("return_status", "unknown"))
    iterations = int(stats.get("iter_count", -1))
    history = stats.get("iterations") or {}
    dual = history.get("inf_du") or [np.nan]
    return dict(u=u_opt, objective=obj, success=bool(stats.get("success", False)), status=status,
                message=f"Ipopt: {status} after {iterations} iterations", iterations=iterations,
                evaluations=int(stats.get("n_call_nlp_f", -1)), solve_time=solve_time,
                substeps=elements, optimality=float(dual[-1]))


@dataclass(frozen=True)
class OpenLoopSettings:
    """How :func:`open_loop_optimum` solves the open-loop problem (frozen, validated).

    Attributes
    ----------
    formulation : {'auto', 'collocation', 'shooting'}
        Radau collocation with Ipopt (NLP in states and controls, for small ``n``) or single
        shooting with a sparse Rosenbrock-W integrator, its exact discrete adjoint and
        L-BFGS-B (NLP in the controls only, for large ``n``); see the module docstring.
        ``'auto'`` takes collocation for ``n <= AUTO_SHOOTING_ABOVE_N`` and shooting above.
    elements : int
        Collocation elements per control interval (collocation only).
    degree : int
        Radau collocation degree (order ``2 degree - 1``; collocation only).
    substeps : int, optional
        ROS34PW2 steps per control interval (shooting only). Default: chosen for an
        estimated relative error of the objective below ``1e-6``; checked for the initial
        control, and again at the optimum (then re-optimized from there if it fails). Up to
        ``COMPILED_MAX_N`` states one count for all intervals, at most 64, doubled from 1
        until doubling changes the objective by less than ``0.875e-6`` relative (for a
        method of order 3 the coarser run's error is about 8/7 of the change). Beyond, each
        interval has its own steps: every step's share of the error is its dual-weighted
        local error (the step taken again as two halves, the change of its cost and of its
        end state weighted by the discrete adjoint), and the steps above their share of
        ``1e-6 |J|`` are split in 2 or 4 (down to ``hold / 4096``, at most 256 per interval)
        until the shares sum to ``1e-6 |J|``; a discontinuous initial state then costs
        small, graded steps at the start of the first intervals only. Given ``substeps``,
        every interval takes that many equal steps.
    tol, max_iter : float, int
        Ipopt's tolerance (also its constraint-violation tolerance) and iteration limit;
        for shooting, L-BFGS-B's tolerance on the largest projected gradient component and
        its iteration limit.
    hessian : {'limited-memory', 'exact'}
        Ipopt's Hessian (collocation only). A cost of a spatial integral (``(c'y)^2``) has a
        dense ``n x n`` state Hessian at every collocation point, and the exact-Hessian KKT
        solves then dominate. Measured with one element per interval: Burgers, n = 61, 500
        intervals, x02: exact 151 s (11 iterations), limited-memory 40 s (13), same optimum
        to 1e-8; the README's problem, n = 40, 200 intervals: exact 13 s, limited-memory 8 s.
        (With two elements per interval the latter took 255 s and ended at Ipopt's
        acceptable level, hence ``elements=1``.)
    starts : tuple of {'uncontrolled', 'lqr'}
        Where the optimizer starts (:data:`STARTS`), besides any ``initial_guess``: the
        uncontrolled run (control ``u*``) and the LQR closed loop of the linearization
        (unbounded, the controls clipped to the bounds). Each runs to its end and the best
        objective wins; empty runs only the given guesses.
    progress : bool
        Print one line per start and per shooting iteration (objective, projected gradient,
        time) to stderr. Not part of a study's cache key.
    compiled : bool
        Shooting up to ``COMPILED_MAX_N`` states: integrate and differentiate a whole horizon
        in one call of a compiled step (C code generated by CasADi, built once with the system
        C compiler and cached on disk; CasADi's interpreter if there is no compiler). False:
        the step-by-step NumPy path (SuperLU solves), the reference. Same objective and
        gradient up to rounding, so not part of a study's cache key.
    """

    formulation: str = "auto"
    elements: int = 1
    degree: int = 3
    substeps: int | None = None
    tol: float = 1e-8
    max_iter: int = 500
    hessian: str = "limited-memory"
    starts: tuple = ("uncontrolled", "lqr")
    progress: bool = dataclasses.field(default=False, compare=False, metadata={"key": False})
    compiled: bool = dataclasses.field(default=True, compare=False, metadata={"key": False})

    def __post_init__(self) -> None:
        check_choice("formulation", self.formulation, FORMULATIONS)
        check_choice("hessian", self.hessian, HESSIANS)
        set_ = object.__setattr__.__get__(self)
        set_("tol", real_number("tol", self.tol))  # Ipopt's tolerance
        for name in ("elements", "degree", "max_iter"):
            set_(name, whole_number(name, getattr(self, name)))
        set_("substeps", whole_number("substeps", self.substeps, optional=True,
                                          none="automatic"))
        set_("progress", flag("progress", self.progress))
        set_("compiled", flag("compiled", self.compiled))
        starts = (self.starts,) if isinstance(self.starts, str) else tuple(self.starts)
        for name in starts:
            check_choice("starts", name, STARTS)
        if len(set(starts)) != len(starts):
            raise ValueError(f"starts={starts!r} names a start twice")
        set_("starts", starts)

    def replace(self, **changes) -> "OpenLoopSettings":
        """A copy with ``changes`` (validated like the constructor)."""
        return dataclasses.replace(self, **changes)


def open_loop_optimum(
    problem: problems.Problem,
    x0: np.ndarray,
    T: float = 5.0,
    *,
    intervals: int = 100,
    initial_guess: problems.Trajectory | None = None,
    dt: float | None = None,
    settings: OpenLoopSettings = OpenLoopSettings(),
) -> OpenLoopResult:
    """Solve the discounted open-loop optimal control problem of ``problem`` on ``[0, T]``.

    Parameters
    ----------
    problem : problems.Problem
        Its ``control_bounds`` bound the control (as for the HJB control set).
    x0 : array_like, shape (n,)
    T : float
        Horizon.
    intervals : int
        Number of equal control intervals (the control is constant on each).
    initial_guess : problems.Trajectory or mapping of str to problems.Trajectory, optional
        Trajectories (e.g. a feedback's closed loop) whose controls (and, for collocation,
        states) start the optimizer, run before ``settings.starts``; the best start wins.
    dt : float, optional
        Output grid of the re-simulation's trapezoidal cost (a divisor of ``T / intervals``).
        Default: the largest divisor of the interval length not above ``DEFAULT_DT`` (1e-3):
        the trapezoidal rule's error is ``O(dt^2)``, measured 1.2e-3 relative at ``dt = 1e-2``
        on Burgers (x02, T = 5) against 1e-5 at ``1e-3``. A feedback compared with the
        optimum should be costed on the same grid (:func:`workbench.validate_feedbacks` does).
    settings : OpenLoopSettings
        The transcription (collocation or shooting, elements, degree, substeps), the
        optimizer's tolerance and iteration limit, the Hessian, progress.

    Returns
    -------
    OpenLoopResult
        The best local optimum over the starts (every start's objective in ``starts``).
        Ipopt's output is silenced; its status and iteration count are in the result. A best
        run that did not converge has ``success=False`` and warns (``RuntimeWarning``).

    Raises
    ------
    ValueError
        Bad shapes or options.
    """
    if not isinstance(problem, problems.Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (problem.n,):
        raise ValueError(f"x0 must have shape ({problem.n},), got shape {x0.shape}")
    if not isinstance(settings, OpenLoopSettings):
        raise TypeError(f"settings must be a workbench.OpenLoopSettings, got {type(settings).__name__}")
    if isinstance(intervals, bool) or not isinstance(intervals, (int, np.integer)) or intervals < 1:
        raise ValueError(f"intervals={intervals!r} must be a positive int")
    formulation, tol, max_iter = settings.formulation, settings.tol, settings.max_iter
    progress = settings.progress
    T = float(T)
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"T={T} must be positive and finite")
    if dt is None:
        hold = T / intervals
        dt = hold / max(1, int(np.ceil(hold / DEFAULT_DT - 1e-9)))
    if formulation == "auto":
        formulation = "collocation" if problem.n <= AUTO_SHOOTING_ABOVE_N else "shooting"
    runs, records = [], []
    for name, guess in _starts(problem, x0, T, dt, settings.starts, initial_guess):
        if isinstance(guess, str):  # the start could not be built: the reason
            records.append(OpenLoopStart(name, np.inf, False, f"skipped: {guess}", 0, 0.0))
            continue
        if formulation == "collocation":
            run = _collocation(problem, x0, T, intervals=intervals, elements=settings.elements,
                               degree=settings.degree, initial_guess=guess, dt=dt, tol=tol,
                               max_iter=max_iter, hessian=settings.hessian)
        else:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                run = _shooting(problem, x0, T, intervals=intervals, initial_guess=guess,
                                tol=tol, max_iter=max_iter, substeps=settings.substeps,
                                progress=progress, compiled=settings.compiled)
            run["warnings"] = caught
        run["start"] = name
        runs.append(run)
        records.append(OpenLoopStart(name, run["objective"], run["success"], run["status"],
                                     run["iterations"], run["solve_time"]))
        if progress:
            print(f"open loop ({formulation}) from {name}: {run['message']}, objective "
                  f"{run['objective']:.10g}, {run['solve_time']:.1f} s", file=sys.stderr,
                  flush=True)
    if not runs:
        raise ValueError(f"open_loop_optimum has no start: settings.starts={settings.starts!r} "
                         f"and no initial_guess ({'; '.join(r.status for r in records)}); pass "
                         "starts=('uncontrolled',) or an initial_guess")
    # The best objective; a converged run wins over a failed one with a lower objective.
    best = min(runs, key=lambda r: (not r["success"], r["objective"]))
    for w in best.get("warnings", ()):
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    u_opt, obj, success = best["u"], best["objective"], best["success"]
    message = best["message"]
    if len(records) > 1:
        message += f"; best of {len(records)} starts (" + ", ".join(
            f"{r.name} {r.objective:.8g}" if np.isfinite(r.objective) else f"{r.name} {r.status}"
            for r in records) + ")"
    if not success:
        warnings.warn(f"open-loop optimum did not converge: {message}", RuntimeWarning,
                      stacklevel=2)
    t_nodes = (T / intervals) * np.arange(intervals + 1)
    trajectory = problems.simulate(
        problem, x0, T, control=lambda t: _piecewise_constant(u_opt, T, t), method="radau",
        dt=dt, hold=T / intervals,
    )
    cost = trajectory.cost
    return OpenLoopResult(
        t=t_nodes, u=u_opt, cost=cost, objective=obj, trajectory=trajectory,
        success=success, status=best["status"], iterations=best["iterations"],
        solve_time=sum(r.solve_time for r in records), message=message,
        formulation=formulation, evaluations=best["evaluations"], substeps=best["substeps"],
        substep_counts=best.get("substep_counts", (best["substeps"],) * intervals),
        start=best["start"], starts=tuple(records), optimality=best["optimality"],
        discretization_error=float(abs(obj - cost) / max(abs(cost), 1e-300)),
    )


def _starts(problem, x0, T, dt, names, initial_guess) -> list:
    """``[(name, trajectory or None or the reason it failed), ...]``: the given guesses, then
    the named starts (None: the uncontrolled run)."""
    out = []
    if isinstance(initial_guess, problems.Trajectory):
        out.append(("initial_guess", initial_guess))
    elif isinstance(initial_guess, Mapping):
        for name, guess in initial_guess.items():
            if not isinstance(guess, problems.Trajectory):
                raise TypeError(f"initial_guess[{name!r}] must be a problems.Trajectory, got "
                                f"{type(guess).__name__}")
            out.append((str(name), guess))
    elif initial_guess is not None:
        raise TypeError(f"initial_guess must be a problems.Trajectory or a mapping of names to "
                        f"them, got {type(initial_guess).__name__}")
    for name in names:
        if name == "uncontrolled":
            out.append((name, None))
            continue
        try:
            K = reduction.LQRResult.from_problem(problem).K
        except (ValueError, RuntimeError, np.linalg.LinAlgError) as err:
            out.append((name, f"no LQR law ({err})"))
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            guess = problems.simulate(problem, x0, T, feedback=lambda y, K=K: -(K @ y),
                                      method="radau", dt=dt)
        out.append((name, guess if guess.success else "the LQR closed loop failed to simulate"))
    if out and all(isinstance(guess, str) for _, guess in out) and "uncontrolled" not in names:
        out.append(("uncontrolled (fallback)", None))
    return out
