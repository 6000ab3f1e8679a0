"""Discrete empirical interpolation (DEIM, Q-DEIM) of a nonlinear term.

A nonlinear term ``N(y)`` with values in R^r is approximated by ``U (P'U)^{-1} P'N(y)``:
``U`` (r, m) holds the leading left singular vectors of snapshots of N, ``P`` picks m
interpolation rows. The reduced term ``W'N(V z)`` becomes ``W'U (P'U)^{-1} N_P(V z)``: only
the m selected entries of N are evaluated, and they need only the rows of V the selected
entries depend on. For every snapshot ``N_j``

    ``|N_j - U (P'U)^{-1} P'N_j|_2 <= |(P'U)^{-1}|_2 |(I - UU')N_j|_2 <= |(P'U)^{-1}|_2 s_{m+1}``

(Chaturantabut and Sorensen 2010, Lemma 3.2; ``s_{m+1}`` the first neglected singular value).
The rows come from the greedy DEIM of that paper (``'deim'``) or from a column-pivoted QR of
``U'`` (Q-DEIM, Drmac and Gugercin 2016, ``'qdeim'``, the default: a smaller
``|(P'U)^{-1}|_2`` in practice and a bound that does not grow like 2^m).

:class:`DEIMTerm` is what :func:`reduction.project` reports for the non-polynomial part of a
reduced right-hand side: rank, rows, error bound and measured errors.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from problems.container import check_choice

__all__ = ["DEIM_METHODS", "DEIMBasis", "DEIMTerm", "deim_basis", "deim_indices"]

#: Row selections of :func:`deim_indices`.
DEIM_METHODS = ("qdeim", "deim")

# Points per block of DEIMTerm.evaluate_columns.
_BLOCK = 8192

# Singular values below this multiple of max(K, r) eps s_1 count as zero (as in POD).
_RANK_EPS = np.finfo(float).eps


def deim_indices(U: ArrayLike, *, method: str = "qdeim") -> np.ndarray:
    """Interpolation rows for the orthonormal columns of ``U``.

    Parameters
    ----------
    U : array_like, shape (r, m)
        ``m <= r`` linearly independent columns (a POD basis of the nonlinear term).
    method : {'qdeim', 'deim'}
        ``'qdeim'``: the first m pivots of the column-pivoted QR of ``U'``; ``'deim'``: the
        greedy selection (each new row where the interpolation residual of the next column
        is largest).

    Returns
    -------
    ndarray of int, shape (m,)
        Distinct row indices; ``U[indices]`` is invertible.
    """
    check_choice("method", method, DEIM_METHODS)
    U = np.asarray(U, dtype=float)
    if U.ndim != 2 or U.shape[1] < 1 or U.shape[1] > U.shape[0]:
        raise ValueError(f"U must have shape (r, m) with 1 <= m <= r, got shape {U.shape}")
    m = U.shape[1]
    if method == "qdeim":
        _, _, piv = scipy.linalg.qr(U.T, mode="economic", pivoting=True)
        return np.sort(piv[:m]).astype(int)
    idx = [int(np.argmax(np.abs(U[:, 0])))]
    for j in range(1, m):
        c = np.linalg.solve(U[idx, :j], U[idx, j])
        res = U[:, j] - U[:, :j] @ c
        idx.append(int(np.argmax(np.abs(res))))
    return np.array(idx, dtype=int)


@dataclass(frozen=True, eq=False)
class DEIMBasis:
    """POD basis of nonlinear snapshots with its interpolation rows.

    Attributes
    ----------
    basis : ndarray, shape (r, m)
        Orthonormal ``U``.
    indices : ndarray of int, shape (m,)
        Interpolation rows ``P``.
    values : ndarray, shape (min(K, r),)
        All singular values of the snapshots.
    available : int
        Singular values above ``max(K, r) eps s_1`` (or above that multiple of the size of
        the terms N was computed from, where cancellation limits its accuracy).
    method : str
        ``'qdeim'`` or ``'deim'``.
    """

    basis: np.ndarray = field(repr=False)
    indices: np.ndarray = field(repr=False)
    values: np.ndarray = field(repr=False)
    available: int
    method: str

    @property
    def rank(self) -> int:
        """Number m of interpolation rows."""
        return self.basis.shape[1]

    @property
    def bound_factor(self) -> float:
        """``|(P'U)^{-1}|_2``, the DEIM error amplification."""
        return float(1.0 / np.linalg.svd(self.basis[self.indices], compute_uv=False)[-1])

    @property
    def tail(self) -> float:
        """First neglected singular value ``s_{m+1}`` (0 if none is neglected)."""
        return float(self.values[self.rank]) if self.rank < self.values.size else 0.0

    def interpolation_matrix(self) -> np.ndarray:
        """``U (P'U)^{-1}``, shape (r, m): maps the m selected entries to the whole term."""
        return np.linalg.solve(self.basis[self.indices].T, self.basis.T).T

    def approximate(self, snapshots: ArrayLike) -> np.ndarray:
        """DEIM approximation of full snapshots (K, r) from their selected entries; (K, r)."""
        S = np.asarray(snapshots, dtype=float)
        if S.ndim != 2 or S.shape[1] != self.basis.shape[0]:
            raise ValueError(
                f"snapshots must have shape (K, {self.basis.shape[0]}), got shape {S.shape}"
            )
        return S[:, self.indices] @ self.interpolation_matrix().T


def _deim_basis(
    S: np.ndarray, rank, tol: float, method: str, prefix: str = "", scale: float = 0.0
) -> DEIMBasis:
    """See :func:`deim_basis`; errors name the options ``prefix + 'rank'`` etc.; ``scale``
    bounds the magnitudes whose rounding S carries."""
    rank_name = f"{prefix}rank"
    check_choice(f"{prefix}method", method, DEIM_METHODS)
    if S.ndim != 2 or S.shape[0] < 1:
        raise ValueError(
            f"snapshots must have shape (K, r) with one snapshot per row, got shape {S.shape}"
        )
    if not np.all(np.isfinite(S)):
        raise ValueError(
            "snapshots of the nonlinear term contain non-finite values; sample states where it "
            "is defined (smaller amplitudes)"
        )
    K, r = S.shape
    U, s, _ = np.linalg.svd(S.T, full_matrices=False)
    if s[0] == 0.0:
        raise ValueError(
            f"all {K} snapshots of the nonlinear term are zero; pass states where it is active"
        )
    available = int(np.sum(s > max(K, r) * _RANK_EPS * max(s[0], scale)))
    if rank is None:
        tol = float(tol)
        if not 0.0 < tol < 1.0:
            raise ValueError(f"{prefix}tol={tol!r} must lie in (0, 1), e.g. 1e-5")
        small = np.flatnonzero(s[:available] <= tol * s[0])
        rank = max(int(small[0]) if small.size else available, 1)
        if not small.size and available == K < r:
            warnings.warn(
                f"the {K} snapshots of the nonlinear term do not reach s_(m+1) <= {tol:g} s_1 "
                f"(s_{K}/s_1 = {s[K - 1] / s[0]:.1e}); using all {K} modes: pass more "
                f"snapshots{' (deim_samples)' if prefix else ''} or a larger {prefix}tol",
                UserWarning, stacklevel=2,
            )
    else:
        if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)):
            raise TypeError(
                f"{rank_name} must be an int or None, got {type(rank).__name__} {rank!r}"
            )
        rank = int(rank)
        if rank < 1:
            raise ValueError(f"{rank_name}={rank} must be at least 1")
        if rank > available:
            raise ValueError(
                f"{rank_name}={rank} exceeds the {available} numerically nonzero singular values "
                f"of the {K} snapshots of the nonlinear term (r={r} rows); pass "
                f"{rank_name} <= {available} or more (and more varied) snapshots"
            )
    U = U[:, :rank]
    U = U * np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(rank)])
    for a in (U, s):
        a.setflags(write=False)
    idx = deim_indices(U, method=method)
    idx.setflags(write=False)
    return DEIMBasis(basis=U, indices=idx, values=s, available=available, method=method)


def deim_basis(
    snapshots: ArrayLike, rank: int | None = None, *, tol: float = 1e-5, method: str = "qdeim"
) -> DEIMBasis:
    """POD of snapshots of a nonlinear term and its DEIM interpolation rows.

    Parameters
    ----------
    snapshots : array_like, shape (K, r)
        One value of the term per row.
    rank : int, optional
        Number m of POD vectors and rows; at most the number of numerically nonzero
        singular values.
    tol : float
        Without ``rank``: the smallest m with ``s_{m+1} <= tol s_1`` (with a warning if the
        snapshots are too few to reach it).
    method : {'qdeim', 'deim'}
        See :func:`deim_indices`.

    Returns
    -------
    DEIMBasis

    Raises
    ------
    ValueError
        ``rank`` larger than the snapshots allow, all-zero or non-finite snapshots.
    """
    return _deim_basis(np.asarray(snapshots, dtype=float), rank, tol, method)


@dataclass(frozen=True, eq=False)
class DEIMTerm:
    """The DEIM part of a reduced right-hand side (see :func:`reduction.project`).

    The full right-hand side is split as ``f = E + N``: ``E`` (projected exactly) holds the
    polynomial rows and the affine part ``f(0) + J(0) xi`` of the other rows, ``N`` the rest
    of those rows. The reduced ``W'N(V z, u)`` is ``projector @ N_P(V_S z, u)``.

    Attributes
    ----------
    rows : ndarray of int, shape (r,)
        Rows of f that carry N.
    deim : DEIMBasis
        POD basis of snapshots of N (restricted to ``rows``) and its rows.
    indices : ndarray of int, shape (m,)
        The selected rows of f, ``rows[deim.indices]``.
    inputs : ndarray of int, shape (s,)
        States the selected entries of N depend on (nonzero entries of their Jacobian that
        are not constant): the rows ``V_S`` of V the evaluation needs.
    projector : ndarray, shape (l, m)
        ``W[rows]' U (P'U)^{-1} diag(a)``, a the constant factors peeled off the entries.
    lift : ndarray, shape (s, l)
        ``V[inputs]``.
    source : str
        ``'snapshots'`` (given states) or ``'box'`` (lifted ``V z`` for z uniform in ``box``).
    box : tuple of ndarray, shape (l,) each
        Box of reduced coordinates: the sampling box for ``'box'``; for ``'snapshots'`` the
        box of the snapshots' reduced coordinates. Test points are drawn from it.
    samples : int
        Number K of snapshots.
    test_points : int
        Number of test points (lifted, independent of the snapshots).
    error_bound : float
        ``|(P'U)^{-1}|_2 s_{m+1} / max_j |N_j|_2`` over the snapshots: bounds the DEIM error of
        every snapshot relative to the largest one.
    term_error : float
        Measured ``max_j |N_j - N~_j|_2 / max_j |N_j|_2`` at the test points (N~ the DEIM
        approximation).
    reduced_error : float
        Measured ``max_j |F_j - F~_j|_2 / max_j |F_j|_2`` at the test points, ``F`` the exact
        projection ``W'f(V z, u)`` and ``F~`` the reduced model.
    entries : callable
        ``(Y_S (s, N), U (m_u, N)) -> t``, shape (m, N), the nonlinear cores of ``f[indices]``
        at the states with ``y_S`` on ``inputs`` and zero elsewhere: ``f[indices] = diag(a) t
        + (affine)`` (for ``mu (exp(w_i) - 1)``: ``t = exp(w_i)``, ``a = mu``); compiled to
        NumPy where possible.
    """

    rows: np.ndarray = field(repr=False)
    deim: DEIMBasis = field(repr=False)
    indices: np.ndarray = field(repr=False)
    inputs: np.ndarray = field(repr=False)
    projector: np.ndarray = field(repr=False)
    lift: np.ndarray = field(repr=False)
    source: str
    box: tuple = field(repr=False)
    samples: int
    test_points: int
    error_bound: float
    term_error: float
    reduced_error: float
    entries: Callable = field(repr=False)

    @property
    def rank(self) -> int:
        """DEIM rank m."""
        return self.deim.rank

    def evaluate_columns(self, XiT: np.ndarray) -> np.ndarray:
        """``projector @ t(lift @ z, u)`` at the columns ``(z, u)`` of ``XiT`` (l + m_u, N).

        The DEIM part of the reduced f without its affine part (which the model's polynomial
        subtracts); evaluated in blocks of points so the intermediates stay in cache.

        Returns
        -------
        ndarray, shape (l, N)
        """
        l = self.lift.shape[1]
        N = XiT.shape[1]
        out = np.empty((self.projector.shape[0], N))
        for s in range(0, N, _BLOCK):
            Xb = XiT[:, s : s + _BLOCK]
            out[:, s : s + _BLOCK] = self.projector @ self.entries(self.lift @ Xb[:l], Xb[l:])
        return out

    def __repr__(self) -> str:
        return (
            f"DEIMTerm(rank={self.rank}, method={self.deim.method!r}, rows={self.rows.size}, "
            f"inputs={self.inputs.size}, source={self.source!r}, samples={self.samples}, "
            f"error_bound={self.error_bound:.2e}, term_error={self.term_error:.2e}, "
            f"reduced_error={self.reduced_error:.2e})"
        )
