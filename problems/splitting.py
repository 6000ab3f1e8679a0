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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

__all__ = ["AffineSplit", "SPLIT_MIN_N"]

#: State dimension from which :func:`problems.simulate`'s Radau integrator evaluates an SX
#: right-hand side through its :class:`AffineSplit` (below it CasADi's graph is cheap and
#: the results stay bitwise those of ``problem.functions.f``).
SPLIT_MIN_N = 2000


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


#: Operations of a summand that counts as affine when it has no second-order dependence.
#: CasADi counts piecewise constant operations (floor, sign, comparisons, fmod) as of order 1
#: only, so a summand with any other operation is not split off.
_AFFINE_OPS = frozenset({ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_PARAMETER, ca.OP_ASSIGN,
                         ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_NEG, ca.OP_TWICE})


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
        ``(y, u) -> N`` on ``rows``, shape (r, 1) (SX); None if ``f`` is affine.
    elementwise : bool
        ``N_i = t(y_{k_i})`` for one scalar function ``t`` (checked symbolically), so that
        :attr:`function` evaluates ``N`` by a few vector operations.
    function : casadi.Function
        ``(y, u) -> f``, shape (n, 1): MX with the sparse products, and ``N`` elementwise or
        by a call of :attr:`nonlinear`.
    """

    A: Any = field(repr=False)
    B: Any = field(repr=False)
    c: np.ndarray = field(repr=False)
    rows: np.ndarray
    nonlinear: Any = field(repr=False)
    elementwise: bool
    function: Any = field(repr=False)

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
        and when a summand without second-order dependence has an operation other than
        ``+ - * /`` (``floor(w)``, ``sign(w)``, ``w > 0``: piecewise constant, not affine).

        Parameters
        ----------
        problem : problems.Problem
        """
        y, u = problem.state, problem.control
        if not isinstance(y, ca.SX):
            return None
        rhs = problem._expressions()[0]
        n, m = y.shape[0], u.shape[0]
        terms, rows, signs = _terms(rhs)
        xi = ca.vertcat(y, u)
        if terms:
            T = ca.vertcat(*terms)
            curved = np.asarray(ca.which_depends(T, xi, 2, True), dtype=bool)
        else:
            T, curved = ca.SX(0, 1), np.zeros(0, dtype=bool)
        rows, signs = np.asarray(rows, dtype=np.intp), np.asarray(signs)
        flat = np.flatnonzero(~curved)
        # the affine summands: their (constant) Jacobian and value at 0, summed into rows
        Ta = T[flat.tolist()] if flat.size else ca.SX(0, 1)
        check = ca.Function("affine_terms", [xi], [Ta])
        if not {check.instruction_id(k) for k in range(check.n_instructions())} <= _AFFINE_OPS:
            return None
        fa = ca.Function("affine", [xi], [ca.densify(Ta), ca.jacobian(Ta, xi)])
        c_terms, J_terms = fa(np.zeros(n + m))
        S = sp.csr_matrix((signs[flat], (rows[flat], np.arange(flat.size))),
                          shape=(n, flat.size))
        J = sp.csr_matrix(S @ sp.csc_matrix(J_terms.sparse()))
        J.sort_indices()
        c = S @ np.asarray(c_terms, dtype=float).reshape(-1)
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
        return cls(A, B, c, nl_rows, nonlinear, elementwise, function)
