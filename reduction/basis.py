"""The reduced basis: trial vectors ``V`` and test vectors ``W`` with ``W'V = I``.

A :class:`Basis` keeps every vector its computation produced (``trial``, ``test``, shape
(n, k)) and a ``rank`` l <= k; ``V`` and ``W`` are the leading l columns. So one SVD, one
pair of Gramians or one Riccati solve serves a whole sweep ``l = 1..k`` through
:meth:`Basis.truncate`, and each truncation is again biorthogonal.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import ArrayLike

__all__ = ["Basis", "BASIS_METHODS", "check_rank"]

#: Methods of the paper, as stored in :attr:`Basis.method` (``'custom'`` for user bases).
BASIS_METHODS = ("POD", "PODadj", "BT", "Ricc")

# Default tolerance of the biorthogonality check in :meth:`Basis.from_vectors`.
_BIORTHOGONALITY_TOL = 1e-8
#: Largest ``max |W'V - I|`` any Basis accepts (``from_vectors`` asks for 1e-8; the
#: reductors' own bases are checked by their tests).
_CHECK_TOL = 1e-4


def check_rank(rank: Any, available: int, *, what: str = "vectors") -> int:
    """Validate a basis size: an int with ``1 <= rank <= available``.

    Parameters
    ----------
    rank : int
    available : int
        Number of vectors the computation offers.
    what : str
        Name of those vectors, for the error message.

    Returns
    -------
    int
    """
    if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)):
        raise TypeError(f"rank must be an int, got {type(rank).__name__} {rank!r}")
    rank = int(rank)
    if rank < 1:
        raise ValueError(f"rank={rank} must be at least 1")
    if rank > available:
        raise ValueError(
            f"rank={rank} exceeds the {available} {what} available; pass rank <= {available}"
        )
    return rank


def _readonly(a: np.ndarray) -> np.ndarray:
    base = getattr(a, "base", None)
    if (
        isinstance(a, np.ndarray) and a.dtype == float and not a.flags.writeable
        and (base is None or not getattr(base, "flags", a.flags).writeable)
    ):
        return a  # already frozen (e.g. by a previous Basis): share, do not copy
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Basis:
    """Petrov-Galerkin basis ``y ~ V y_l``, ``y_l = W'y``, with ``W'V = I_l``.

    Build it with a method (:func:`reduction.pod`, :func:`reduction.balanced_truncation`, ...)
    or with :meth:`Basis.from_vectors`.

    Attributes
    ----------
    trial : ndarray, shape (n, k)
        All trial vectors the computation produced, most important first.
    test : ndarray, shape (n, k)
        The matching test vectors, ``test' trial = I_k`` (the same array for a Galerkin basis).
    rank : int
        The reduced dimension l, ``1 <= l <= k``.
    method : str
        One of :data:`BASIS_METHODS` or ``'custom'``.
    values : ndarray, shape (q,)
        The numbers that rank the vectors, all of them, in decreasing order: singular values
        of the snapshot matrix (POD, PODadj), Hankel singular values (BT), eigenvalues of the
        Riccati solution P (Ricc). ``q >= k`` is possible (BT drops numerically zero values'
        vectors).
    info : mapping
        Method-specific details (backend, residuals, snapshot counts, the LQR solution, ...);
        documented by each method.
    rhs_test : ndarray, shape (n, k), or None
        For a problem with a mass matrix M (``M y' = f``): the test vectors ``W_f`` of the
        right-hand side, with ``W_f' M V = I`` and ``test = M W_f`` (so ``test`` stays the
        map to reduced coordinates, ``y_l = test' y``, and the reduced model is the ordinary
        ODE ``y_l' = W_f' f(V y_l)``). None without a mass matrix (``W_f = test``). Build
        such a basis with :meth:`generalized`.
    """

    trial: np.ndarray = field(repr=False)
    test: np.ndarray = field(repr=False)
    rank: int
    method: str
    values: np.ndarray = field(repr=False)
    info: Mapping[str, Any] = field(default_factory=dict, repr=False)
    rhs_test: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for name in ("trial", "test", "values", "rhs_test"):  # NumPy would drop the imaginary part
            if np.iscomplexobj(getattr(self, name)):
                raise TypeError(f"{name} must be real, got a complex array; pass its real part")
        trial = np.asarray(self.trial, dtype=float)
        test = np.asarray(self.test, dtype=float)
        if trial.ndim != 2 or test.shape != trial.shape:
            raise ValueError(
                f"trial and test must be matrices of the same shape (n, k), got shapes "
                f"{np.shape(self.trial)} and {np.shape(self.test)}"
            )
        for name, a in (("trial", trial), ("test", test)):
            if not np.all(np.isfinite(a)):
                bad = np.argwhere(~np.isfinite(a))[0]
                raise ValueError(f"{name} has {int(np.sum(~np.isfinite(a)))} non-finite entries "
                                 f"(first at {tuple(int(i) for i in bad)}); a basis needs finite vectors")
        k = min(trial.shape[1], int(self.rank)) if isinstance(self.rank, (int, np.integer)) else 0
        if k:
            err = float(np.max(np.abs(test[:, :k].T @ trial[:, :k] - np.eye(k))))
            if not err <= _CHECK_TOL:
                raise ValueError(
                    f"W'V of the first rank={k} vectors differs from the identity by {err:.3g} "
                    f"(> {_CHECK_TOL:g}): the reduced model W'f(Vx) would be wrong; rescale W to "
                    "W @ inv(V.T @ W) (or orthonormalize V for a Galerkin basis), or use "
                    "Basis.from_vectors")
        same = self.test is self.trial
        trial = _readonly(trial)
        object.__setattr__(self, "trial", trial)
        object.__setattr__(self, "test", trial if same else _readonly(test))
        object.__setattr__(self, "rank", check_rank(self.rank, trial.shape[1]))
        object.__setattr__(self, "values", _readonly(np.asarray(self.values).reshape(-1)))
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))
        if self.rhs_test is not None:
            wf = np.asarray(self.rhs_test, dtype=float)
            if wf.shape != trial.shape or not np.all(np.isfinite(wf)):
                raise ValueError(f"rhs_test must be a finite matrix of the trial's shape "
                                 f"{trial.shape}, got shape {wf.shape}; pass W_f with "
                                 "W_f' M V = I (see Basis.generalized)")
            object.__setattr__(self, "rhs_test", wf if wf is trial else _readonly(wf))

    # -- construction -----------------------------------------------------------------
    @classmethod
    def from_vectors(
        cls,
        V: ArrayLike,
        W: ArrayLike | None = None,
        *,
        method: str = "custom",
        values: ArrayLike | None = None,
        rank: int | None = None,
        tol: float = _BIORTHOGONALITY_TOL,
    ) -> "Basis":
        """Basis from given vectors; checks ``W'V = I``.

        Parameters
        ----------
        V : array_like, shape (n, k)
            Trial vectors.
        W : array_like, shape (n, k), optional
            Test vectors; default ``V`` (Galerkin, then ``V`` must be orthonormal).
        method : str
            Label stored in :attr:`method`.
        values : array_like, optional
            Ranking numbers; default ones.
        rank : int, optional
            Default k.
        tol : float
            Largest accepted ``max |W'V - I|``.
        """
        V = np.asarray(V, dtype=float)
        if V.ndim == 1:
            V = V[:, None]
        W_ = V if W is None else np.asarray(W, dtype=float)
        if W_.ndim == 1:
            W_ = W_[:, None]
        if V.ndim != 2 or W_.shape != V.shape:
            raise ValueError(
                f"V and W must have the same shape (n, k), got {np.shape(V)} and {np.shape(W_)}"
            )
        err = float(np.max(np.abs(W_.T @ V - np.eye(V.shape[1])))) if V.size else 0.0
        if not err <= tol:
            raise ValueError(
                f"W'V differs from the identity by {err:.3g} > tol={tol:g}; "
                f"{'orthonormalize V (np.linalg.qr)' if W is None else 'rescale W to W @ inv(V.T @ W)'}"
            )
        vals = np.ones(V.shape[1]) if values is None else np.asarray(values, dtype=float)
        return cls(
            trial=V, test=V if W is None else W_, rank=V.shape[1] if rank is None else rank,
            method=method, values=vals,
        )

    @classmethod
    def generalized(
        cls,
        V: ArrayLike,
        W: ArrayLike,
        mass: Any,
        *,
        rank: int,
        method: str,
        values: ArrayLike,
        info: Mapping[str, Any] | None = None,
    ) -> "Basis":
        """The basis of a problem with mass matrix M from ``V`` and ``W`` with ``W'MV = I``.

        Parameters
        ----------
        V : array_like, shape (n, k)
            Trial vectors.
        W : array_like, shape (n, k)
            Test vectors of the right-hand side, ``W'MV = I_k`` (for a Galerkin basis
            ``W = V``, M-orthonormal).
        mass : scipy.sparse matrix or ndarray, shape (n, n)
        rank : int
        method : str
        values : array_like
        info : mapping, optional

        Returns
        -------
        Basis
            ``trial = V``, ``test = M W`` (the map to reduced coordinates), ``rhs_test = W``.
        """
        V = np.asarray(V, dtype=float)
        W = np.asarray(W, dtype=float)
        MW = np.asarray(mass @ W, dtype=float)
        return cls(trial=V, test=MW, rank=rank, method=method, values=values,
                   info={} if info is None else info, rhs_test=W)

    # -- views ------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Full state dimension."""
        return self.trial.shape[0]

    @property
    def available(self) -> int:
        """Number k of vectors stored, the largest rank :meth:`truncate` accepts."""
        return self.trial.shape[1]

    @property
    def V(self) -> np.ndarray:
        """Trial vectors, shape (n, l)."""
        return self.trial[:, : self.rank]

    @property
    def W(self) -> np.ndarray:
        """Test vectors, shape (n, l); ``W'V = I_l``."""
        return self.test[:, : self.rank]

    @property
    def W_rhs(self) -> np.ndarray:
        """Test vectors of the right-hand side, shape (n, l): ``rhs_test`` (``W_f' M V = I``)
        for a problem with a mass matrix, else :attr:`W`."""
        return self.W if self.rhs_test is None else self.rhs_test[:, : self.rank]

    @property
    def galerkin(self) -> bool:
        """True if ``V = W`` (orthonormal basis)."""
        return self.test is self.trial

    def truncate(self, rank: int) -> "Basis":
        """The same computation's basis of size ``rank`` (``1 <= rank <= available``)."""
        check_rank(rank, self.available, what=f"{self.method} vectors")
        return replace(self, rank=int(rank))

    # -- maps -------------------------------------------------------------------------
    def _rows(self, name: str, X: ArrayLike, width: int) -> tuple[np.ndarray, bool]:
        a = np.asarray(X, dtype=float)
        single = a.ndim == 1
        a2 = a[None, :] if single else a
        if a2.ndim != 2 or a2.shape[1] != width:
            raise ValueError(
                f"{name} must have shape ({width},) or (N, {width}), got shape {np.shape(X)}"
            )
        return a2, single

    def reduce(self, X: ArrayLike) -> np.ndarray:
        """Reduced coordinates ``W'x`` of the rows of ``X`` (N, n); returns (N, l) or (l,)."""
        X2, single = self._rows("X", X, self.n)
        Z = X2 @ self.W
        return Z[0] if single else Z

    def lift(self, Z: ArrayLike) -> np.ndarray:
        """Full states ``V z`` of the rows of ``Z`` (N, l); returns (N, n) or (n,)."""
        Z2, single = self._rows("Z", Z, self.rank)
        X = Z2 @ self.V.T
        return X[0] if single else X

    def biorthogonality_error(self) -> float:
        """``max |W'V - I_l|`` (with a mass matrix, ``test = M W_f``: ``max |W_f' M V - I_l|``)."""
        return float(np.max(np.abs(self.W.T @ self.V - np.eye(self.rank))))

    # -- pickling -------------------------------------------------------------------------
    def __reduce__(self) -> tuple:
        """Pickle the vectors, values and ``info`` (a plain dict; its entries must pickle)."""
        from .io import reduce_basis

        return reduce_basis(self)


def mass_orthonormal_svd(Y: ArrayLike, mass: Any, *, rtol: float = 1e-14
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Left singular vectors of ``Y`` in the M inner product: ``Y = U diag(s) X'``, ``U'MU = I``.

    One thin QR ``Y = Q T``, the Cholesky factor ``Q'MQ = L L'`` and the SVD of ``L'T``:
    ``U = Q L^{-T} U_s`` (no n x n matrix, no squaring of Y's singular values, so the small
    ones keep their accuracy).

    Parameters
    ----------
    Y : array_like, shape (n, k)
    mass : scipy.sparse matrix or ndarray, shape (n, n)
        Symmetric positive definite.
    rtol : float
        Columns with ``s < rtol s_1`` are dropped.

    Returns
    -------
    U : ndarray, shape (n, r)
    s : ndarray, shape (r,)
        Decreasing.
    """
    Y = np.asarray(Y, dtype=float)
    Q, T = np.linalg.qr(Y)
    G = np.asarray(Q.T @ (mass @ Q), dtype=float)
    L = np.linalg.cholesky(0.5 * (G + G.T))
    Us, s, _ = np.linalg.svd(L.T @ T, full_matrices=False)
    keep = s > rtol * s[0] if s.size and s[0] > 0 else np.zeros(s.size, bool)
    U = Q @ scipy.linalg.solve_triangular(L.T, Us[:, keep], lower=False)
    return U, s[keep]


def effective_mass(E: Any) -> Any:
    """``E``, or None for no mass matrix or exactly the identity (so that ``mass=I`` takes
    the path without a mass matrix, bit for bit)."""
    if E is None:
        return None
    n = E.shape[0]
    if sp.issparse(E):
        D = sp.csr_array(E)
        D.eliminate_zeros()
        identity = D.nnz == n and np.all(D.diagonal() == 1.0)
    else:
        identity = np.array_equal(np.asarray(E), np.eye(n))
    return None if identity else E
