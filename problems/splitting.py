"""Cheaper evaluation of a large SX right-hand side: its affine part as sparse matrices.

A semilinear PDE discretized with SX symbols (``nu (L @ w) + mu w - w**3 + b u``) is one
scalar SX graph with a node per stencil entry; CasADi's virtual machine runs it at about
5 ns per instruction (1.7e5 instructions at n = 10^4, 1.5e6 at n = 10^5). Most of those
instructions form the affine part. :class:`AffineSplit` separates, row by row, the
top-level summands of ``f`` that are affine in ``(y, u)`` (constant coefficients) from the
rest:

    f(y, u) = A y + B u + c + N(y, u),

with ``A``, ``B`` sparse (applied by SciPy) and ``N`` the compiled sum of the other
summands on the rows that have any (``- w_i^3``: a few instructions per row). Mathematically
``N`` and the affine part add up to ``f`` exactly; in floating point the sums are taken in
another order (differences of the order of ``eps |f|``).

When every row with second-order dependence depends so on one state only (a reaction term),
the split is found without walking the summands: ``A = f_y(0)``, ``c = f(0)`` and one scalar
``t`` with ``t(0) = t'(0) = 0``, verified on every row at seeded random points. Splits are
memoized by the problem's content fingerprint (:func:`split_of`).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .integrators import FastCall

__all__ = ["AffineSplit", "SPLIT_MIN_N", "split_of"]

#: State dimension from which :func:`problems.simulate`'s Radau integrator evaluates an SX
#: right-hand side through its :class:`AffineSplit` (below it CasADi's graph is cheap and
#: the results stay bitwise those of ``problem.functions.f``).
SPLIT_MIN_N = 2000

#: Splits :func:`split_of` keeps, the least recently used dropped (a few MB each at n = 10^5).
SPLIT_MEMO_SIZE = 4

# content fingerprint -> split (or None): see split_of
_MEMO: "OrderedDict[str, AffineSplit | None]" = OrderedDict()


def _terms(rhs: ca.SX) -> tuple[list, list[int], list[float]]:
    """Top-level signed summands of every entry of ``rhs``: (terms, rows, signs)."""
    ADD, SUB, NEG = ca.OP_ADD, ca.OP_SUB, ca.OP_NEG
    terms, rows, signs = [], [], []
    spars = rhs.sparsity()
    for i, e in zip(spars.row(), rhs.nonzeros()):
        stack = [(e, 1.0)]
        while stack:
            e, s = stack.pop()
            op = e.op()  # a symbol's or a constant's op is neither of the three
            if op == ADD:
                stack += [(e.dep(1), s), (e.dep(0), s)]
            elif op == SUB:
                stack += [(e.dep(1), -s), (e.dep(0), s)]
            elif op == NEG:
                stack.append((e.dep(0), -s))
            else:
                terms.append(e)
                rows.append(i)
                signs.append(s)
    return terms, rows, signs


def _affine_at_points(terms: ca.Function, c: np.ndarray, J: sp.csr_matrix, k: int) -> bool:
    """Do the summands without second-order dependence (``terms``' first output) equal
    ``c + J xi`` at 12 seeded random points (scales 0.1, 1, 10), to rounding
    (``1e-12 (|c| + |J| |xi|)`` per summand)?

    CasADi counts piecewise constant and piecewise linear operations (``floor``, ``sign``,
    ``fmod``, comparisons, ``fabs``, ``fmin``) as of order 1 with a zero or one-sided
    derivative at 0, so such a summand passes the dependency test but not this one. The
    points play the part of :func:`reduction.polynomial.row_degrees`' test points; a walk
    over the summands' instructions (1e6 Python calls at n = 10^5) would cost seconds.
    """
    call = FastCall(terms)
    absJ = abs(J)
    for xi in _test_points(k, 20261223):
        value = call(xi)
        bound = 1e-12 * (np.abs(c) + absJ @ np.abs(xi)) + 1e-300
        if not (np.all(np.isfinite(value)) and np.all(np.abs(value - c - J @ xi) <= bound)):
            return False
    return True


def _test_points(size: int, seed: int):
    """The 12 seeded random points, shape (size,), of the splits' checks: 4 each at scales
    0.1, 1 and 10."""
    rng = np.random.default_rng(seed)
    for scale in (0.1, 1.0, 10.0):
        for _ in range(4):
            yield scale * rng.standard_normal(size)


def _dm(M: Any) -> ca.DM:
    """A SciPy sparse matrix as a sparse :class:`casadi.DM` (the same pattern)."""
    M = sp.csc_matrix(M)
    M.sort_indices()
    pattern = ca.Sparsity(M.shape[0], M.shape[1], M.indptr.tolist(), M.indices.tolist())
    return ca.DM(pattern, M.data.tolist())


def _vectorized(template: ca.Function, x: ca.MX) -> ca.MX:
    """The scalar SX ``template`` applied elementwise to the MX vector ``x`` (its
    instructions replayed as MX vector operations)."""
    reg: dict[int, Any] = {}
    out = None
    for k in range(template.n_instructions()):
        op, ins, res = (template.instruction_id(k), template.instruction_input(k),
                        template.instruction_output(k))
        if op == ca.OP_INPUT:
            reg[res[0]] = x
        elif op == ca.OP_OUTPUT:
            out = reg[ins[0]]
        elif op == ca.OP_CONST:
            reg[res[0]] = ca.MX(template.instruction_constant(k))
        elif len(ins) == 1:
            reg[res[0]] = ca.MX.unary(op, reg[ins[0]])
        else:
            reg[res[0]] = ca.MX.binary(op, reg[ins[0]], reg[ins[1]])
    return out


def _template(N: ca.SX, y: ca.SX, xi: ca.SX) -> tuple[ca.Function, np.ndarray] | None:
    """``(t, k)`` with ``N_i = t(y_{k_i})`` for every row, one scalar SX function ``t`` (a
    reaction term ``- w_i^3``, ``mu (exp(w_i) - 1)``), checked symbolically; else None."""
    r, n = N.shape[0], y.shape[0]
    Js = ca.jacobian_sparsity(N, xi)
    cols = np.asarray(Js.get_col(), dtype=np.intp)
    if Js.nnz() != r or not np.array_equal(np.asarray(Js.row()), np.arange(r)) or (cols >= n).any():
        return None
    x = ca.SX.sym("x")
    t = ca.Function("t", [x], [ca.substitute(N[0], y[int(cols[0])], x)])
    if not ca.is_equal(t.map(r)(y[cols.tolist()].T).T, N, 64):
        return None
    return t, cols


@dataclass(frozen=True, eq=False)
class AffineSplit:
    """``f(y, u) = A y + B u + c + N(y, u)`` for an SX right-hand side.

    Attributes
    ----------
    A : scipy.sparse.csr_matrix, shape (n, n)
    B : scipy.sparse.csr_matrix, shape (n, m)
    c : ndarray, shape (n,)
    rows : ndarray of int, shape (r,)
        Rows with a non-affine summand.
    nonlinear : casadi.Function or None
        ``(y, u) -> N`` on ``rows``, shape (r, 1) (SX, or MX where ``elementwise``); None if
        ``f`` is affine.
    elementwise : bool
        ``N_i = t(y_{k_i})`` for one scalar function ``t`` (checked symbolically, or at
        seeded random points where the split was found without the walk, see
        :func:`_elementwise_split`), so that :attr:`function` evaluates ``N`` by a few
        vector operations.
    function : casadi.Function
        ``(y, u) -> f``, shape (n, 1): MX with the sparse products, and ``N`` elementwise or
        by a call of :attr:`nonlinear`.
    template : casadi.Function or None
        Where ``elementwise``: the scalar SX function ``t`` with ``N_i = t(y_{k_i})``.
    columns : ndarray of int, shape (r,), or None
        Where ``elementwise``: the state ``k_i`` of each row in :attr:`rows`.
    """

    A: Any = field(repr=False)
    B: Any = field(repr=False)
    c: np.ndarray = field(repr=False)
    rows: np.ndarray
    nonlinear: Any = field(repr=False)
    elementwise: bool
    function: Any = field(repr=False)
    template: Any = field(default=None, repr=False)
    columns: Any = field(default=None, repr=False)

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Control dimension."""
        return self.B.shape[1]

    @classmethod
    def from_problem(cls, problem: Any) -> "AffineSplit | None":
        """The split of ``problem``'s right-hand side (parameters at their defaults).

        Returns None for MX expressions (their matrix products are already sparse kernels)
        and when a summand without second-order dependence is not affine at seeded random
        test points (``floor(w)``, ``sign(w)``, ``w > 0``: piecewise constant, which CasADi's
        dependency analysis does not tell from affine; see :func:`_affine_at_points`).

        Parameters
        ----------
        problem : problems.Problem
        """
        y, u = problem.state, problem.control
        if not isinstance(y, ca.SX):
            return None
        rhs = problem._expressions()[0]
        n, m = y.shape[0], u.shape[0]
        xi = ca.vertcat(y, u)
        fast = _elementwise_split(cls, problem, ca.densify(rhs), y, u, xi)
        if fast is not None:
            return fast
        terms, rows, signs = _terms(rhs)
        if terms:
            T = ca.vertcat(*terms)
            curved = np.asarray(ca.which_depends(T, xi, 2, True), dtype=bool)
        else:
            T, curved = ca.SX(0, 1), np.zeros(0, dtype=bool)
        rows, signs = np.asarray(rows, dtype=np.intp), np.asarray(signs)
        flat = np.flatnonzero(~curved)
        # the affine summands: their (constant) Jacobian and value at 0, summed into rows
        Ta = T[flat.tolist()] if flat.size else ca.SX(0, 1)
        fa = ca.Function("affine", [xi], [ca.densify(Ta), ca.jacobian(Ta, xi)])
        c_terms, J_terms = fa(np.zeros(n + m))
        c_terms = np.asarray(c_terms, dtype=float).reshape(-1)
        J_terms = sp.csr_matrix(J_terms.sparse())
        if not _affine_at_points(fa, c_terms, J_terms, n + m):
            return None
        S = sp.csr_matrix((signs[flat], (rows[flat], np.arange(flat.size))),
                          shape=(n, flat.size))
        J = sp.csr_matrix(S @ J_terms)
        J.sort_indices()
        c = S @ c_terms
        A, B = sp.csr_matrix(J[:, :n]), sp.csr_matrix(J[:, n:])
        ymx, umx = ca.MX.sym("y", n), ca.MX.sym("u", m)
        fmx = ca.mtimes(_dm(A), ymx) + ca.mtimes(_dm(B), umx)
        if np.any(c):
            fmx = fmx + ca.DM(c)
        kept = np.flatnonzero(curved)
        nonlinear, elementwise, nl_rows = None, False, np.zeros(0, dtype=np.intp)
        if kept.size:
            nl_rows, where = np.unique(rows[kept], return_inverse=True)
            Sn = _dm(sp.csc_matrix((signs[kept], (where, np.arange(kept.size))),
                                   shape=(nl_rows.size, kept.size)))
            N = ca.mtimes(Sn, T[kept.tolist()])
            nonlinear = ca.Function("f_nonlinear", [y, u], [ca.densify(N)], ["y", "u"], ["N"])
            found = _template(N, y, xi)
            elementwise = found is not None
            Nmx = (_vectorized(found[0], ymx[found[1].tolist()]) if elementwise
                   else nonlinear(ymx, umx))
            P = sp.csc_matrix((np.ones(nl_rows.size), (nl_rows, np.arange(nl_rows.size))),
                              shape=(n, nl_rows.size))
            fmx = fmx + ca.mtimes(_dm(P), Nmx)
        function = ca.Function("f_split", [ymx, umx], [fmx], ["y", "u"], ["f"])
        template, columns = found if elementwise else (None, None)
        return cls(A, B, c, nl_rows, nonlinear, elementwise, function, template, columns)


def _elementwise_split(cls, problem: Any, rhs: ca.SX, y: ca.SX, u: ca.SX,
                       xi: ca.SX) -> "AffineSplit | None":
    """The split of ``f = A xi + c + t(y_k)`` on its curved rows, for one scalar ``t``
    (a reaction term ``- w^3``), found without walking the graph's summands; else None.

    The rows with second-order dependence must each depend at second order on one state
    ``y_k`` only (by the dependency pattern of ``f_y v``): then row ``i`` is exactly
    ``a_i xi + c_i + phi_i(y_k)``. ``t`` is taken from the first such row's curved summands
    on the line ``x e_k``, less their value and slope at 0 (``A = f_y(0)``, ``c = f(0)``),
    and ``phi_i = t`` is verified on every row at 12 seeded random points (scales 0.1, 1,
    10) to ``1e-12 (|A| |xi| + |c| + |t|)`` per row, as :func:`_affine_at_points` verifies
    the affine summands. The affine part (piecewise constant summands included) is covered
    by the same check.
    """
    n, m = y.shape[0], u.shape[0]
    # row i of f_y v depends on xi_j iff row i of f depends at second order on xi_j
    pattern = ca.jacobian_sparsity(ca.jtimes(rhs, xi, ca.SX.sym("v", n + m)), xi)
    counts = np.diff(np.asarray(pattern.T.colind(), dtype=np.intp))  # per row of f
    rows = np.flatnonzero(counts)
    if rows.size == 0 or counts.max() > 1:
        return None
    cols = np.asarray(pattern.T.row(), dtype=np.intp)  # the one y_k of each curved row
    if (cols >= n).any():
        return None
    # t from the first curved row's curved summands on the line x e_k
    terms, _, signs = _terms(rhs[int(rows[0])])
    x = ca.SX.sym("x")
    line = ca.SX(n + m, 1)
    line[int(cols[0])] = x
    line = ca.densify(line)
    e = ca.SX(0)
    for term, sign in zip(terms, signs):
        term = ca.substitute(term, xi, line)
        if ca.which_depends(term, x, 2, True)[0]:
            e = e + sign * term
    e0 = float(ca.evalf(ca.substitute(e, x, ca.SX(0))))
    e1 = float(ca.evalf(ca.substitute(ca.jacobian(e, x), x, ca.SX(0))))
    t_expr = e
    if e0 != 0:
        t_expr = t_expr - e0
    if e1 != 0:
        t_expr = t_expr - e1 * x
    template = ca.Function("t", [x], [t_expr])
    fn = problem.functions
    zeros_y, zeros_u = np.zeros(n), np.zeros(m)
    A = sp.csr_matrix(fn.f_y(zeros_y, zeros_u).sparse())
    B = sp.csr_matrix(fn.f_u(zeros_y, zeros_u).sparse())
    A.sort_indices(), B.sort_indices()
    c = np.asarray(fn.f(zeros_y, zeros_u), dtype=float).reshape(-1)
    if not all(np.all(np.isfinite(a)) for a in (c, A.data, B.data)):
        return None
    ymx, umx = ca.MX.sym("y", n), ca.MX.sym("u", m)
    Nmx = _vectorized(template, ymx[cols.tolist()])
    P = sp.csc_matrix((np.ones(rows.size), (rows, np.arange(rows.size))), shape=(n, rows.size))
    fmx = ca.mtimes(_dm(A), ymx) + ca.mtimes(_dm(B), umx) + ca.mtimes(_dm(P), Nmx)
    if np.any(c):
        fmx = fmx + ca.DM(c)
    function = ca.Function("f_split", [ymx, umx], [fmx], ["y", "u"], ["f"])
    # verify phi_i = t on every curved row (and the affine part everywhere)
    f_call, s_call, t_call = FastCall(fn.f), FastCall(function), FastCall(template.map(rows.size))
    absA, absB = abs(A), abs(B)
    for point in _test_points(n + m, 20261225):  # the same draws as y's n then u's m
        yv, uv = point[:n], point[n:]
        ref = np.array(f_call(yv, uv))
        value = s_call(yv, uv)
        tv = np.zeros(n)
        tv[rows] = np.abs(t_call(yv[cols]))
        bound = 1e-12 * (absA @ np.abs(yv) + absB @ np.abs(uv) + np.abs(c) + tv) + 1e-300
        if not (np.all(np.isfinite(ref)) and np.all(np.abs(value - ref) <= bound)):
            return None
    nonlinear = ca.Function("f_nonlinear", [ymx, umx], [Nmx], ["y", "u"], ["N"])
    return cls(A, B, c, rows, nonlinear, True, function, template, cols)


def split_of(problem: Any, fingerprint: str, *, general: bool = True) -> "AffineSplit | None":
    """:meth:`AffineSplit.from_problem`, computed once per problem content.

    Building the split walks the SX graph in Python (about 1 CPU s at n = 10^4, 5-8 at
    n = 10^5), which every :func:`problems.simulate` call with the same problem would repeat.
    Splits are memoized by the problem's content fingerprint (``fingerprint``, from
    :func:`problems.simulation.problem_fingerprint`: ``f``, ``g``, ``h`` at a seeded point),
    so that equal problems built twice share one; at most :data:`SPLIT_MEMO_SIZE` are kept
    (least recently used dropped). A memoized split is reused only if it reproduces
    ``problem.functions.f`` at a second seeded point, so a fingerprint collision costs a
    rebuild, never a wrong right-hand side. The memo changes no result, only the time; it
    lives in this module, not on the (frozen) problem.

    Parameters
    ----------
    problem : problems.Problem
    fingerprint : str
        The problem's content fingerprint.
    general : bool
        False: only the elementwise split found without walking the graph's summands (the
        general walk costs seconds at n = 10^5); None, and nothing memoized, when there is
        none. :func:`reduction.project` asks so.

    Returns
    -------
    AffineSplit or None
        As :meth:`AffineSplit.from_problem`.
    """
    if fingerprint in _MEMO:
        split = _MEMO[fingerprint]
        if split is None or _reproduces(split, problem):
            _MEMO.move_to_end(fingerprint)
            return split
    if general:
        split = AffineSplit.from_problem(problem)
    else:
        y = problem.state
        if not isinstance(y, ca.SX):
            return None
        split = _elementwise_split(AffineSplit, problem, ca.densify(problem._expressions()[0]),
                                   y, problem.control, ca.vertcat(y, problem.control))
        if split is None:
            return None
    _MEMO[fingerprint] = split
    _MEMO.move_to_end(fingerprint)
    while len(_MEMO) > SPLIT_MEMO_SIZE:
        _MEMO.popitem(last=False)
    return split


def _reproduces(split: AffineSplit, problem: Any) -> bool:
    """Does ``split.function`` equal ``problem.functions.f`` (to 1e-10 of its largest entry)
    at a seeded random point, for the same sizes?"""
    if (split.n, split.m) != (problem.n, problem.m):
        return False
    rng = np.random.default_rng(20261224)
    y, u = rng.uniform(-0.5, 0.5, problem.n), rng.uniform(-0.5, 0.5, problem.m)
    ref = np.asarray(FastCall(problem.functions.f)(y, u), dtype=float)
    value = np.asarray(FastCall(split.function)(y, u), dtype=float)
    return bool(np.all(np.abs(value - ref) <= 1e-10 * (1.0 + np.abs(ref).max())))
