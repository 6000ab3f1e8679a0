"""Bases and reduced models of parametric problems (:mod:`problems.parametric`).

* :func:`parametric_basis`: one basis over a parameter sample: the Riccati factors
  ``Psi diag(sqrt(s))`` (or the POD factors ``U diag(sigma)``, which span the concatenated
  snapshots) of the problem at each sample value, compressed by one SVD
  (:func:`reduction.greedy.compress_factors`).
* :func:`augmented_basis`: ``blockdiag(V, I_q)``, the basis of the augmented problem
  ``(y, p)`` (``Problem.augmented``); :func:`reduction.project` of a parametric problem
  projects the augmented problem onto it, so the reduced model keeps ``p`` as its last q
  coordinates (``p' = 0``), its polynomials are polynomials in ``(W'y, p, u)``, and one HJB
  covers the parameter range.
* :class:`FixedParameter`: that reduced model with ``p`` held at given values, the l-dim
  ``f`` and ``g`` of one HJB solve per parameter value (no new projection).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

import problems
from problems.container import check_choice

from .basis import Basis, check_rank
from .greedy import compress_factors, riccati_factor

__all__ = ["parametric_basis", "augmented_basis", "FixedParameter", "PARAMETRIC_METHODS"]

#: Methods :func:`parametric_basis` combines over a sample.
PARAMETRIC_METHODS = ("Ricc", "POD", "PODadj")
_WEIGHTINGS = ("normalized", "values")


def _samples(problem: problems.Problem, samples: Any) -> tuple[dict, ...]:
    if not problem.parameters:
        raise ValueError(f"problem {problem.name!r} has no parameters; a parametric basis needs "
                         f"a problem built with parameters=")
    if isinstance(samples, Mapping) or not isinstance(samples, Sequence) or not samples:
        raise ValueError(f"samples must be a non-empty sequence of mappings {{name: value}}, e.g. "
                         f"[{{'nu': 0.1}}, {{'nu': 0.3}}], got {samples!r}")
    out = []
    for s in samples:
        if not isinstance(s, Mapping):
            raise ValueError(f"each sample must be a mapping {{name: value}}, got {s!r}")
        out.append({str(k): float(v) for k, v in s.items()})
    return tuple(out)


def parametric_basis(
    problem: problems.Problem,
    rank: int,
    *,
    samples: Sequence[Mapping[str, float]],
    method: str = "Ricc",
    weighting: str = "normalized",
    options: Mapping[str, Any] | None = None,
) -> Basis:
    """One basis for a parameter range: factors at sample values, compressed by an SVD.

    Parameters
    ----------
    problem : problems.Problem
        With parameters.
    rank : int
    samples : sequence of mapping
        Parameter values (``[{'nu': 0.1}, {'nu': 0.2}, {'nu': 0.3}]``; parameters not named
        take their defaults), each inside the parameter's bounds.
    method : {'Ricc', 'POD', 'PODadj'}
        ``'Ricc'``: the factor ``Psi diag(sqrt(s))`` of each sample's ARE solution at the set
        point; ``'POD'``/``'PODadj'``: ``U diag(sigma)`` of each sample's snapshot SVD (so the
        compression is the SVD of all snapshots side by side).
    weighting : {'normalized', 'values'}
        Each sample's factor scaled to largest value 1 (every sample counts alike), or as
        it is.
    options : mapping, optional
        Keywords of the method's basis function (:func:`reduction.compute_basis`), e.g. the
        snapshot run of POD; for ``'Ricc'`` those of :func:`reduction.greedy.riccati_factor`.

    Returns
    -------
    Basis
        Orthonormal, ``method`` as given; ``values`` the squared singular values of the
        weighted union; ``info``: ``'samples'`` (tuple of the parameter values, one tuple
        per sample, in the order of ``problem.parameters``), ``'parameters'`` (names),
        ``'weighting'``, ``'residuals'`` (ARE residual per sample, Ricc only).
    """
    from .methods import compute_basis

    check_choice("method", method, PARAMETRIC_METHODS)
    check_choice("weighting", weighting, _WEIGHTINGS)
    check_rank(rank, problem.n, what="states (the state dimension n)")
    samples = _samples(problem, samples)
    factors, tops, residuals, values = [], [], [], []
    for s in samples:
        q = problem.at(**s)
        values.append(tuple(float(v) for v in problems.parameter_values(problem, s)))
        if method == "Ricc":
            F, w, res = riccati_factor(q, **dict(options or {}))
            factors.append(F), tops.append(float(w[0])), residuals.append(res.residual)
        else:
            b = compute_basis(q, method, 1, options=options)
            k = int(np.sum(b.values[: b.available] > 0))
            factors.append(b.trial[:, :k] * b.values[:k])
            tops.append(float(b.values[0]) ** 2)
    weights = 1.0 / np.sqrt(tops) if weighting == "normalized" else None
    U, s2 = compress_factors(factors, weights)
    check_rank(rank, U.shape[1], what="directions of the compressed union")
    vals = s2 if method == "Ricc" else np.sqrt(s2)
    info = {"samples": tuple(values), "parameters": tuple(p.name for p in problem.parameters),
            "weighting": weighting, "residuals": tuple(residuals)}
    return Basis(trial=U, test=U, rank=rank, method=method, values=vals, info=info)


def augmented_basis(basis: Basis, problem: problems.Problem) -> Basis:
    """``blockdiag(V, I_q)`` and ``blockdiag(W, I_q)`` for the augmented ``(y, p)``.

    Parameters
    ----------
    basis : Basis
        Of the parametric problem (n rows), rank l.
    problem : problems.Problem
        Its q parameters.

    Returns
    -------
    Basis
        ``n + q`` rows, rank ``l + q`` (no further vectors); reduced coordinates
        ``(W'y, p)``. ``values``: the basis' l values, then NaN for the parameters;
        ``info``: ``'parameters'`` (names) and ``'basis'`` (the given basis).
    """
    if basis.n != problem.n:
        raise ValueError(f"basis has n={basis.n} rows but problem {problem.name!r} has "
                         f"n={problem.n} states")
    q, l, n = len(problem.parameters), basis.rank, basis.n

    def block(M: np.ndarray) -> np.ndarray:
        out = np.zeros((n + q, l + q))
        out[:n, :l] = M
        out[n:, l:] = np.eye(q)
        return out

    V = block(basis.V)
    W = V if basis.galerkin else block(basis.W)
    values = np.concatenate([basis.values[:l], np.full(q, np.nan)])
    return Basis(trial=V, test=W, rank=l + q, method=basis.method, values=values,
                 info={"parameters": tuple(p.name for p in problem.parameters), "basis": basis})


@dataclass(frozen=True, eq=False)
class FixedParameter:
    """A reduced model of an augmented problem with the parameters held fixed.

    ``f(Z, U)`` and ``g(Z, U)`` on the first l reduced coordinates: the model's polynomials
    (or DEIM) at ``(Z, p)``. Pass them to ``hjb.solve`` for one HJB per parameter value.

    Attributes
    ----------
    model : reduction.ReducedModel
        The projection of ``problem.augmented()`` (``reduction.project`` of a parametric
        problem), reduced dimension ``l + q``.
    values : ndarray, shape (q,)
    """

    model: Any
    values: np.ndarray

    @classmethod
    def of(cls, model: Any, problem: problems.Problem, **values: float) -> "FixedParameter":
        """The slice of ``model`` at ``values`` (the others at their defaults)."""
        q = len(problem.parameters)
        if q == 0 or model.rank <= q or model.full.n != problem.n + q:
            raise ValueError(f"model must be the reduced model of the parametric problem "
                             f"{problem.name!r} (reduction.project of it); got a model of rank "
                             f"{model.rank} for n={model.full.n}")
        v = np.array(problems.parameter_values(problem, values))
        v.setflags(write=False)
        return cls(model=model, values=v)

    @property
    def rank(self) -> int:
        """l, the reduced dimension without the parameters."""
        return self.model.rank - self.values.size

    def _with_p(self, X: ArrayLike) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        X2 = X.reshape(1, -1) if X.ndim <= 1 else X
        if X2.ndim != 2 or X2.shape[1] != self.rank:
            raise ValueError(f"X must have shape ({self.rank},) or (N, {self.rank}), got {X.shape}")
        return np.hstack([X2, np.broadcast_to(self.values, (X2.shape[0], self.values.size))])

    def f(self, X: ArrayLike, U: ArrayLike) -> np.ndarray:
        """Reduced right-hand side, shape (N, l) (or (l,) for one point)."""
        single = np.ndim(X) <= 1 and np.ndim(U) <= 1
        out = np.asarray(self.model.f(self._with_p(X), U))
        out = out.reshape(-1, self.model.rank)[:, : self.rank]
        return out[0] if single else out

    def g(self, X: ArrayLike, U: ArrayLike) -> np.ndarray | float:
        """Reduced running cost, shape (N,) (or a float)."""
        single = np.ndim(X) <= 1 and np.ndim(U) <= 1
        out = self.model.g(self._with_p(X), U)
        return float(np.asarray(out).reshape(-1)[0]) if single else out
