"""Proper orthogonal decomposition of state and adjoint snapshots (paper, section 2).

The snapshot setup of the paper is ``u(t) = sin t`` on ``[0, 2 pi]`` with explicit Euler.
The paper does not give the snapshot initial state; here it is the parameter ``x0``, by
default the problem's set point (zero for both paper examples). The inner product is the
Euclidean one, as in the paper, and the basis is orthonormal (``V = W``).

Large models: the default integrator ``method='auto'`` is explicit Euler while ``dt`` is
within its stability limit (the paper's setting) and Radau IIA with the sparse Jacobian
otherwise (a fine mesh makes explicit Euler's limit shrink like ``h^2``); the choice and its
reason are in ``Basis.info``. An implicit run stores at most ``max_snapshots + 1`` snapshots
(every ``T / max_snapshots``), an Euler run every step (its exact discrete adjoint needs
them). Memory for ``K`` snapshots of ``n`` states: the snapshot matrix ``8 K n`` bytes (twice
that for POD-adjoint: states and adjoint), the SVD about three times the matrix, the basis
``8 n min(K, n)`` bytes; all linear in ``n``. The SVD takes ``O(n K^2)`` operations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

import problems
from problems import euler_step_limit, mass_diagonal, mass_solver, problem_fingerprint
from problems.container import check_choice

from .basis import Basis, check_rank, effective_mass, mass_orthonormal_svd

__all__ = [
    "pod",
    "pod_adjoint",
    "pod_from_snapshots",
    "snapshot_trajectory",
    "ADJOINT_SNAPSHOTS",
]

#: Snapshot sets of :func:`pod_adjoint`.
ADJOINT_SNAPSHOTS = ("adjoint", "combined")

#: Integrators of the snapshot run: ``'auto'`` or one of ``problems.SIMULATION_METHODS``.
SNAPSHOT_METHODS = ("auto", *problems.SIMULATION_METHODS)

# Singular values below this multiple of max(K, n) eps s_1 count as zero (numpy's matrix_rank).
_RANK_EPS = np.finfo(float).eps


def _select_rank(s: np.ndarray, rank: Any, energy_tol: Any, available: int) -> int:
    if (rank is None) == (energy_tol is None):
        raise TypeError(
            "pass exactly one of rank (an int) and energy_tol (a float in (0, 1)), got "
            f"rank={rank!r}, energy_tol={energy_tol!r}"
        )
    if rank is not None:
        return check_rank(rank, available, what="numerically nonzero singular vectors")
    tol = float(energy_tol)
    if not 0.0 < tol < 1.0:
        raise ValueError(f"energy_tol={energy_tol!r} must lie in (0, 1), e.g. 1e-4")
    neglected = 1.0 - np.cumsum(s**2) / np.sum(s**2)  # after rank 1, 2, ...; last ~ 0
    l = int(np.argmax(neglected <= tol)) + 1  # smallest l with neglected energy <= tol
    return min(l, available)


def pod_from_snapshots(
    snapshots: ArrayLike,
    rank: int | None = None,
    *,
    energy_tol: float | None = None,
    method: str = "POD",
    info: dict[str, Any] | None = None,
    mass: Any = None,
) -> Basis:
    """POD basis: leading left singular vectors of the snapshot matrix.

    With a mass matrix M: POD in the M inner product (the discrete L2 inner product of a
    finite-element space; docs/method.md): ``V'MV = I`` and ``|Y - V V'M Y|_M`` minimal, by
    :func:`reduction.basis.mass_orthonormal_svd`; the basis has ``rhs_test = V`` and
    ``test = M V`` (:meth:`Basis.generalized`).

    Parameters
    ----------
    snapshots : array_like, shape (K, n)
        One snapshot per row (the layout of ``Trajectory.y``); not modified.
    rank : int, optional
        Number of basis vectors.
    energy_tol : float, optional
        Instead of ``rank``: the smallest l whose neglected energy
        ``sum_{i > l} s_i^2 / sum_i s_i^2`` is at most ``energy_tol``.
    method : str
        Label of the basis (``'POD'`` or ``'PODadj'``).
    info : dict, optional
        Extra entries for :attr:`Basis.info`.
    mass : scipy.sparse matrix or ndarray, shape (n, n), optional
        The mass matrix of the inner product (default the Euclidean one).

    Returns
    -------
    Basis
        Orthonormal (``V = W``; with ``mass``: M-orthonormal); ``values`` are all ``min(K, n)`` singular values;
        ``available`` counts those above ``max(K, n) eps s_1``. ``info`` has ``'snapshots'``
        (K) and ``'energy'`` (captured energy fraction at the chosen rank).
    """
    S = np.asarray(snapshots, dtype=float)
    if S.ndim != 2 or S.shape[0] < 1:
        raise ValueError(
            f"snapshots must have shape (K, n) with one snapshot per row, got shape "
            f"{np.shape(snapshots)}"
        )
    if not np.all(np.isfinite(S)):
        raise ValueError("snapshots contain non-finite values")
    K, n = S.shape
    mass = effective_mass(mass)
    if mass is None:
        U, s, _ = np.linalg.svd(S.T, full_matrices=False)  # S' = U diag(s) Z', U (n, min(K, n))
    else:
        U, s = mass_orthonormal_svd(S.T, mass, rtol=0.0)
    if s[0] == 0.0:
        raise ValueError("snapshots are all zero; use a nonzero control or initial state")
    available = int(np.sum(s > max(K, n) * _RANK_EPS * s[0]))
    l = _select_rank(s, rank, energy_tol, available)
    U = U[:, :available]
    # Fix the sign of each vector (largest entry positive) so results are reproducible.
    U = U * np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(available)])
    details = {"snapshots": K, "energy": float(np.sum(s[:l] ** 2) / np.sum(s**2))}
    details.update(info or {})
    if mass is not None:
        return Basis.generalized(U, U, mass, rank=l, method=method, values=s, info=details)
    return Basis(trial=U, test=U, rank=l, method=method, values=s, info=details)


def snapshot_trajectory(
    problem: problems.Problem,
    *,
    control: Callable[[float], ArrayLike] | ArrayLike | None = None,
    T: float = 2 * np.pi,
    x0: ArrayLike | str | None = None,
    dt: float = 1e-3,
    method: str = "auto",
    max_snapshots: int = 500,
) -> problems.Trajectory:
    """The snapshot run of the paper: ``u(t) = sin t`` on ``[0, 2 pi]``, explicit Euler
    (Radau IIA by default where explicit Euler would be unstable).

    Parameters
    ----------
    problem : problems.Problem
    control : callable ``t -> (m,)`` or array_like, optional
        Input; default ``sin t`` in every control component.
    T : float
        Final time (default ``2 pi``).
    x0 : array_like, shape (n,), or str, optional
        Initial state, or the name of one of ``problem.initial_states``; default the set
        point ``y*`` (zero for the paper's examples; the paper does not state it).
    dt : float
        Euler step (and snapshot spacing), default ``1e-3`` (the explicit Euler limit of the
        paper's examples at n = 61 is about 2.5e-3).
    method : {'auto', 'euler', 'radau', 'bdf'}
        Integrator of :func:`problems.simulate`. ``'auto'``: explicit Euler if ``dt`` is at
        most 0.95 times its stability limit (:func:`problems.euler_stability_limit` of the
        linearization at the set point), else ``'radau'`` with the sparse Jacobian.
    max_snapshots : int
        Implicit runs store snapshots every ``max(dt, T / max_snapshots)`` (the integrator
        chooses its own steps); Euler runs store every step.

    Returns
    -------
    problems.Trajectory
        ``K = round(T / dt) + 1`` states as rows (at most ``max_snapshots + 1`` for an
        implicit run); ``trajectory.method`` is the integrator used.
    """
    return _snapshot_run(problem, control=control, T=T, x0=x0, dt=dt, method=method,
                         max_snapshots=max_snapshots)[0]


def _snapshot_run(problem, *, control, T, x0, dt, method, max_snapshots):
    """The snapshot trajectory and why its integrator was chosen."""
    check_choice("method", method, SNAPSHOT_METHODS)
    if isinstance(max_snapshots, bool) or not isinstance(max_snapshots, (int, np.integer)) or max_snapshots < 1:
        raise ValueError(f"max_snapshots={max_snapshots!r} must be a positive int, e.g. 500")
    if control is None:
        m = problem.m
        control = lambda t: np.full(m, np.sin(t))  # noqa: E731
    if x0 is None:
        x0 = problem.set_point[0]
    elif isinstance(x0, str):
        if x0 not in problem.initial_states:
            raise ValueError(
                f"x0={x0!r} is not one of the problem's initial states "
                f"{sorted(problem.initial_states)}; pass an array of shape ({problem.n},)"
            )
        x0 = problem.initial_states[x0]
    reason = f"method={method!r} requested"
    if method == "auto" and problem.mass is not None and mass_diagonal(problem) is None:
        method = "radau"
        reason = "the problem has a non-diagonal mass matrix (explicit Euler refuses it)"
    if method == "auto":
        limit = euler_step_limit(problem)
        if float(dt) <= 0.95 * limit:
            method = "euler"
            reason = f"dt={dt:g} is within explicit Euler's stability limit {limit:.3g}"
        else:
            method = "radau"
            reason = (f"dt={dt:g} exceeds 0.95 times explicit Euler's stability limit "
                      f"{limit:.3g}; implicit Radau IIA with the sparse Jacobian")
    if method == "euler":  # 'auto' has checked the step already
        run = problems.simulate(problem, x0, T, control=control, method="euler", dt=dt,
                                check_stability=reason.endswith("requested"))
    else:
        spacing = max(float(dt), float(T) / max_snapshots)
        run = problems.simulate(problem, x0, T, control=control, method=method, dt=spacing)
    return run, reason


def pod(
    problem: problems.Problem,
    rank: int | None = None,
    *,
    energy_tol: float | None = None,
    control: Callable[[float], ArrayLike] | ArrayLike | None = None,
    T: float = 2 * np.pi,
    x0: ArrayLike | str | None = None,
    dt: float = 1e-3,
    method: str = "auto",
    max_snapshots: int = 500,
    trajectory: problems.Trajectory | None = None,
) -> Basis:
    """POD basis from state snapshots of the problem under a prescribed input.

    Parameters
    ----------
    problem : problems.Problem
    rank : int, optional
        Basis size; or pass ``energy_tol`` (see :func:`pod_from_snapshots`).
    energy_tol : float, optional
    control, T, x0, dt, method, max_snapshots
        The snapshot run, see :func:`snapshot_trajectory` (paper: ``sin t``, ``[0, 2 pi]``,
        explicit Euler; ``x0`` defaults to the set point; ``method='auto'`` switches to
        Radau IIA where explicit Euler would be unstable).
    trajectory : problems.Trajectory, optional
        Use these states instead of running the simulation (the run options are ignored).

    Returns
    -------
    Basis
        ``method='POD'``; ``info`` has ``'trajectory'`` (the snapshot run), ``'integrator'``
        (its method) and ``'integrator_reason'``.
    """
    trajectory, reason = _trajectory(problem, trajectory, control=control, T=T, x0=x0, dt=dt,
                                     method=method, max_snapshots=max_snapshots)
    return pod_from_snapshots(
        trajectory.y, rank, energy_tol=energy_tol, method="POD",
        info={"trajectory": trajectory, "integrator": trajectory.method,
              "integrator_reason": reason}, mass=problem.mass,
    )


def pod_adjoint(
    problem: problems.Problem,
    rank: int | None = None,
    *,
    energy_tol: float | None = None,
    snapshots: str = "adjoint",
    control: Callable[[float], ArrayLike] | ArrayLike | None = None,
    T: float = 2 * np.pi,
    x0: ArrayLike | str | None = None,
    dt: float = 1e-3,
    method: str = "auto",
    max_snapshots: int = 500,
    trajectory: problems.Trajectory | None = None,
    adjoint: problems.Adjoint | None = None,
) -> Basis:
    """POD basis from adjoint snapshots along the snapshot trajectory (paper's POD-adjoint).

    The adjoint ``-p' = f_y(y, u)' p + exp(-lambda t) g_y(y, u)``, ``p(T) = 0`` comes from
    :func:`problems.adjoint` (AD Jacobians; for an explicit Euler run the exact discrete
    adjoint). With a mass matrix M the snapshots are the representatives ``q = M^{-1} p`` of
    the gradients ``p`` (POD in the M inner product, :func:`pod_from_snapshots`). The paper
    writes it without the discount factor; the two agree for the linear
    example (``lambda = 0``).

    ``snapshots='adjoint'`` (default) uses the adjoint states only; this is the variant that
    reproduces the paper's PODadj row of Table 1 (see ``benchmarks/table1_projection.py``).
    ``snapshots='combined'`` uses state and adjoint snapshots together, each set scaled to
    unit Frobenius norm so that neither dominates by its units.

    Cost: :func:`problems.adjoint` needs no Jacobian for an Euler run (one reverse-mode
    product ``f_y' p`` per step) and the sparse ``f_y`` for an implicit one; the adjoint
    snapshots take ``8 K n`` bytes like the states (linear in ``n``). Reuse the adjoint
    across variants (``adjoint=``).

    Parameters
    ----------
    problem : problems.Problem
    rank : int, optional
    energy_tol : float, optional
        See :func:`pod_from_snapshots`.
    snapshots : {'adjoint', 'combined'}
    control, T, x0, dt, method, max_snapshots, trajectory
        The snapshot run, see :func:`pod`.
    adjoint : problems.Adjoint, optional
        The adjoint along ``trajectory`` (requires ``trajectory``), to reuse it, e.g. from
        ``basis.info['adjoint']`` of an earlier call; default computed here.

    Returns
    -------
    Basis
        ``method='PODadj'``; ``info`` has ``'trajectory'``, ``'adjoint'``,
        ``'snapshot_set'``, ``'integrator'`` and ``'integrator_reason'``.
    """
    check_choice("snapshots", snapshots, ADJOINT_SNAPSHOTS)
    trajectory, reason = _trajectory(problem, trajectory, control=control, T=T, x0=x0, dt=dt,
                                     method=method, max_snapshots=max_snapshots)
    if adjoint is None:
        adj = problems.adjoint(problem, trajectory)
    elif not isinstance(adjoint, problems.Adjoint):
        raise TypeError(f"adjoint must be a problems.Adjoint, got {type(adjoint).__name__}")
    elif adjoint.p.shape != trajectory.y.shape:
        raise ValueError(
            f"adjoint has shape {adjoint.p.shape}, the trajectory {trajectory.y.shape}; pass "
            f"the adjoint computed along this trajectory"
        )
    else:
        adj = adjoint
    P = adj.p
    if not np.any(P):
        raise ValueError(
            "the adjoint snapshots are all zero (g_y vanishes along the trajectory); use a "
            "nonzero control or initial state"
        )
    if problem.mass is not None:  # p = M q is a gradient: POD of its representative q
        P = np.asarray(mass_solver(problem)(P.T), dtype=float).T
    if snapshots == "combined":
        Y = trajectory.y
        S = np.vstack([Y / np.linalg.norm(Y), P / np.linalg.norm(P)]) if np.any(Y) else P
    else:
        S = P
    return pod_from_snapshots(
        S, rank, energy_tol=energy_tol, method="PODadj",
        info={"trajectory": trajectory, "adjoint": adj, "snapshot_set": snapshots,
              "integrator": trajectory.method, "integrator_reason": reason}, mass=problem.mass,
    )


def _trajectory(problem, trajectory, **run):
    """The given trajectory (checked to come from this problem) or a new snapshot run."""
    if trajectory is None:
        return _snapshot_run(problem, **run)
    if not isinstance(trajectory, problems.Trajectory):
        raise TypeError(
            f"trajectory must be a problems.Trajectory, got {type(trajectory).__name__}"
        )
    if trajectory.y.shape[1] != problem.n:
        raise ValueError(
            f"trajectory has states of size {trajectory.y.shape[1]}, the problem has "
            f"n={problem.n}; simulate this problem"
        )
    mine = problem_fingerprint(problem)
    if trajectory.fingerprint != mine:
        raise ValueError(
            f"trajectory was simulated with problem {trajectory.problem_name!r} (fingerprint "
            f"{trajectory.fingerprint}), not with this problem {problem.name!r} ({mine}); "
            f"simulate this problem"
        )
    return trajectory, "given trajectory"
