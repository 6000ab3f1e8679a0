"""Error indicators of the greedy Riccati basis that solve the reduced HJB for each basis.

:func:`reduction.greedy_riccati_basis` takes any ``indicator(problem, basis, candidates) ->
(values, info)``; the two here need ``hjb`` and the open-loop solver, which sit above
``reduction``:

* :class:`HJBResidual`: project onto the basis, solve the reduced HJB on a box around the
  candidates' reduced coordinates, and evaluate the HJB equation of the *full* model at each
  candidate with the lifted reduced gradient:
  ``|lambda v_l(W'x) - min_u {f(x, u) . W Dv_l(W'x) + g(x, u)}|`` (the minimum as the
  feedback :class:`~workbench.HJBFeedback` takes it). One HJB solve per basis.
* :class:`ClosedLoopGap`: the relative gap ``(J(x) - J*(x)) / J*(x)`` of the closed-loop
  cost of that feedback (held, stiff integrator) to the open-loop optimum ``J*`` (computed
  once per training state by :meth:`ClosedLoopGap.from_states`, re-simulated like the
  feedback). One HJB solve and one closed loop per state and basis.

:func:`greedy_options` gives the options of ``'RiccGreedy'`` in a study
(:data:`workbench.registry.METHODS`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import hjb
import problems
import reduction

from .feedback import HJBFeedback, linear_feedback
from .settings import default_nodes
from .solvers import GridHJB, PolynomialHJB

__all__ = ["HJBResidual", "ClosedLoopGap", "training_states", "greedy_options"]


def _controls(problem: problems.Problem, controls: Any) -> np.ndarray:
    if controls is None:
        lo, hi = problem.control_bounds
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(f"problem {problem.name!r} has unbounded controls; pass controls= "
                             f"(an array (K, m)) to the indicator")
        return hjb.control_grid(*[(a, b, 21) for a, b in zip(lo, hi)])
    U = np.asarray(controls, dtype=float)
    if U.ndim == 1 and problem.m == 1:
        U = U[:, None]
    if U.ndim != 2 or U.shape[1] != problem.m or U.shape[0] < 2:
        raise ValueError(f"controls must have shape (K, {problem.m}) with K >= 2, got {U.shape}")
    return U


@dataclass(frozen=True, eq=False)
class HJBResidual:
    """Residual of the full model's HJB equation at the lifted reduced HJB gradient.

    Attributes
    ----------
    controls : ndarray, shape (K, m), optional
        Control set of the HJB; default 21 values per component over the control bounds.
    hjb : workbench.GridHJB, workbench.PolynomialHJB, or mapping of rank to them, optional
        The reduced HJB solver and the feedback's minimizer: one for every rank, or one per
        rank; default (and for ranks the mapping lacks) the grid solver with
        ``workbench.settings.default_nodes(rank)`` nodes per axis (41, 15, 9, 7 for
        l = 1..4, 5 beyond) and the set minimizer.
    margin : float
        The box spans the reduced coordinates of the candidates and ``box_states``, each
        side widened by ``margin`` times its width.
    box_states : ndarray, shape (M, n), optional
        More states the box must contain (e.g. the closed loops' trajectories).
    """

    controls: np.ndarray | None = field(default=None, repr=False)
    hjb: Any = None
    margin: float = 0.2
    box_states: np.ndarray | None = field(default=None, repr=False)
    name = "hjb_residual"

    def __post_init__(self) -> None:
        entries = dict(self.hjb).values() if isinstance(self.hjb, Mapping) else [self.hjb]
        if self.hjb is not None and not all(isinstance(e, GridHJB | PolynomialHJB) for e in entries):
            raise TypeError(f"hjb must be a workbench.GridHJB or PolynomialHJB, a mapping of rank "
                            f"to them, or None for the grid solver's defaults; got {self.hjb!r:.80}")
        if isinstance(self.hjb, Mapping):
            object.__setattr__(self, "hjb", tuple(sorted(self.hjb.items())))
        if not (isinstance(self.margin, (int, float)) and np.isfinite(self.margin)
                and self.margin >= 0):
            raise ValueError(f"margin={self.margin!r} must be finite and >= 0")

    def solver_at(self, rank: int) -> GridHJB | PolynomialHJB:
        """The HJB solver used at ``rank``."""
        if isinstance(self.hjb, tuple):
            return dict(self.hjb).get(rank) or GridHJB(default_nodes(rank))
        return GridHJB(default_nodes(rank)) if self.hjb is None else self.hjb

    def solve(self, problem: problems.Problem, basis: reduction.Basis, states: np.ndarray):
        """Reduced model, HJB solution, full-order feedback and box for ``basis``.

        Parameters
        ----------
        problem : problems.Problem
        basis : reduction.Basis
        states : ndarray, shape (N, n)
            States the box must contain (with ``box_states``).

        Returns
        -------
        model : reduction.ReducedModel
        solution : hjb.HJBSolution or hjb.PolynomialSolution
        feedback : HJBFeedback
        box : (lo, hi)
        """
        X = np.asarray(states, dtype=float)
        if self.box_states is not None:
            X = np.vstack([X, np.asarray(self.box_states, dtype=float)])
        lo, hi = reduction.box_from_states(basis, X, coverage=1.0, margin=self.margin)
        model = reduction.project(problem, basis, deim_box=(lo, hi))
        U = _controls(problem, self.controls)
        entry = self.solver_at(basis.rank)
        sol = entry.solve(model.f, model.g, (lo, hi), U, discount=problem.discount)
        fb = HJBFeedback.from_solution(problem, basis, sol, minimizer=entry.minimizer)
        return model, sol, fb, (lo, hi)

    def __call__(self, problem: problems.Problem, basis: reduction.Basis, candidates: np.ndarray):
        """``(values (N,), info)`` at the rows of ``candidates`` (N, n)."""
        X = np.asarray(candidates, dtype=float)
        _, sol, fb, box = self.solve(problem, basis, X)
        _, H = fb.values(X)
        v = np.asarray(sol.value(basis.reduce(X)), dtype=float).reshape(-1)
        info = {"converged": bool(sol.converged), "hjb_residual": float(sol.residual),
                "box": box, "mean_value": float(np.mean(v))}
        return np.abs(problem.discount * v - H), info


@dataclass(frozen=True, eq=False)
class ClosedLoopGap:
    """Relative gap of the closed-loop cost to the open-loop optimum at training states.

    Build it with :meth:`from_states` (which computes the optima); call it with
    ``candidates`` equal to its ``states``.

    Attributes
    ----------
    states : ndarray, shape (k, n)
    optima : ndarray, shape (k,)
        Re-simulated cost of the open-loop optimum from each state.
    objectives : ndarray, shape (k,)
        Ipopt's objectives (their difference to ``optima`` is the transcription error).
    hjb : HJBResidual
        How the reduced HJB is solved (its box also spans ``box_states``).
    T, dt, hold : float
    integrator : str
    """

    states: np.ndarray = field(repr=False)
    optima: np.ndarray
    objectives: np.ndarray
    hjb: HJBResidual
    T: float = 5.0
    dt: float = 1e-2
    hold: float = 5e-2
    integrator: str = "radau"
    name = "closed_loop_gap"

    @classmethod
    def from_states(
        cls,
        problem: problems.Problem,
        states: Any,
        *,
        T: float = 5.0,
        dt: float = 1e-2,
        hold: float = 5e-2,
        integrator: str = "radau",
        hjb_settings: HJBResidual | None = None,
        open_loop: Any = None,
    ) -> "ClosedLoopGap":
        """Open-loop optima from ``states`` (k, n) and the box states of their runs.

        The box of the HJB spans the uncontrolled and LQR closed-loop runs from the states
        (on ``[0, T]``); the open-loop problem has ``T / hold`` control intervals, started
        from the LQR closed loop (``workbench.open_loop_optimum`` with the
        ``workbench.OpenLoopSettings`` ``open_loop``, default ``OpenLoopSettings()``).
        """
        from .openloop import OpenLoopSettings, open_loop_optimum

        X = np.atleast_2d(np.asarray(states, dtype=float))
        if X.ndim != 2 or X.shape[1] != problem.n:
            raise ValueError(f"states must have shape (k, {problem.n}), got {np.shape(states)}")
        settings = hjb_settings or HJBResidual()
        runs = training_states(problem, X, T=T, every=hold, integrator=integrator)
        if settings.box_states is not None:
            runs = np.vstack([runs, settings.box_states])
        K = reduction.LQRResult.from_problem(problem).K
        optima, objectives = [], []
        for x in X:
            guess = problems.simulate(problem, x, T, feedback=linear_feedback(K), method=integrator,
                                      dt=dt)
            res = open_loop_optimum(problem, x, T, intervals=int(round(T / hold)), dt=dt,
                                    initial_guess=guess if guess.success else None,
                                    settings=open_loop or OpenLoopSettings())
            optima.append(res.trajectory.cost)
            objectives.append(res.objective)
        hjb_settings = dataclasses.replace(settings, box_states=runs)
        return cls(states=X, optima=np.array(optima), objectives=np.array(objectives),
                   hjb=hjb_settings, T=T, dt=dt, hold=hold, integrator=integrator)

    def costs(self, problem: problems.Problem, basis: reduction.Basis) -> tuple[np.ndarray, dict]:
        """Closed-loop costs of the basis' HJB feedback from every state, and diagnostics."""
        _, sol, fb, box = self.hjb.solve(problem, basis, self.states)
        J = []
        for x in self.states:
            tr = problems.simulate(problem, x, self.T, feedback=fb, method=self.integrator,
                                   dt=self.dt, hold=self.hold)
            J.append(tr.cost if tr.success else np.nan)
        return np.array(J), {"converged": bool(sol.converged), "box": box}

    def __call__(self, problem: problems.Problem, basis: reduction.Basis, candidates: np.ndarray):
        """``((J - J*) / J*, info)`` at the states (``candidates`` must be them)."""
        X = np.asarray(candidates, dtype=float)
        if X.shape != self.states.shape or not np.allclose(X, self.states, rtol=0, atol=0):
            raise ValueError(
                f"ClosedLoopGap knows the optima of its {self.states.shape[0]} states only; pass "
                f"candidates=indicator.states (got shape {X.shape})"
            )
        J, info = self.costs(problem, basis)
        info["costs"] = J
        return (J - self.optima) / np.abs(self.optima), info


def training_states(
    problem: problems.Problem,
    states: Any,
    *,
    T: float = 5.0,
    every: float = 0.25,
    integrator: str = "radau",
) -> np.ndarray:
    """Snapshots of the uncontrolled and LQR closed-loop runs from ``states`` (k, n).

    Parameters
    ----------
    problem : problems.Problem
    states : array_like, shape (k, n)
    T : float
        Horizon of the runs.
    every : float
        Spacing of the snapshots.
    integrator : str

    Returns
    -------
    ndarray, shape (2 k (T / every + 1), n)
        For each state its uncontrolled run, then its LQR closed loop (unbounded law of the
        linearization at the set point); failed runs contribute what they reached.
    """
    X = np.atleast_2d(np.asarray(states, dtype=float))
    K = reduction.LQRResult.from_problem(problem).K
    rows = []
    for x in X:
        for fb in (None, linear_feedback(K)):
            tr = problems.simulate(problem, x, T, feedback=fb, method=integrator, dt=every)
            rows.append(tr.y[np.all(np.isfinite(tr.y), axis=1)])
    return np.vstack(rows)


def greedy_options(problem: problems.Problem, T: float, dt: float, integrator: str) -> dict:
    """Options of ``'RiccGreedy'`` in a study (registry entry of :data:`METHODS`).

    Candidates: snapshots every 0.25 of the uncontrolled and LQR runs on ``[0, T]`` (the
    study's snapshot horizon) from the problem's initial states (Radau); indicator
    :class:`HJBResidual` with its defaults; the loop runs at rank 3 (the study truncates the
    basis to each of its ranks).
    """
    if not problem.initial_states:
        raise ValueError(f"'RiccGreedy' in a study needs initial states of problem "
                         f"{problem.name!r} to train on")
    X = np.array(list(problem.initial_states.values()))
    return dict(candidates=training_states(problem, X, T=T, integrator="radau"),
                indicator=HJBResidual(),
                settings=reduction.GreedySettings(loop_rank=min(3, problem.n)))
