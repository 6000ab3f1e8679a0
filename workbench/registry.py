"""One registry per concept: the lookup of a named choice is also its validation.

A :class:`Registry` maps names to entries (objects, or ``"module:attribute"`` strings that
are imported on first use, so that listing or checking names imports nothing heavy). An
unknown name raises ``ValueError`` listing the valid names, the way SciPy's ``solve_ivp``
checks ``method``:

>>> from workbench.registry import SOLVERS
>>> SOLVERS.check("polynomal")
Traceback (most recent call last):
...
ValueError: solver must be one of ['grid', 'polynomial'], got 'polynomal'

Registries: :data:`PROBLEMS` (shipped problem constructors), :data:`METHODS` (basis
methods), :data:`SOLVERS` (reduced HJB solvers), :data:`MINIMIZERS` (the argmin of the
Hamiltonian), :data:`INDEX_SETS` (polynomial spaces), :data:`INTEGRATORS` (stiff integrators
of the closed loops), :data:`SNAPSHOT_INTEGRATORS` (the POD snapshot runs), :data:`BOXES`
(HJB domain constructions), :data:`BASELINES` (reference rows of a study).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from typing import Any

from problems.container import check_choice

__all__ = ["Registry", "PROBLEMS", "METHODS", "SOLVERS", "MINIMIZERS", "INDEX_SETS", "OPEN_LOOP_FORMULATIONS", "INTEGRATORS",
           "SNAPSHOT_INTEGRATORS", "BOXES", "BASELINES"]


class Registry:
    """Named entries of one concept.

    Parameters
    ----------
    what : str
        The option's name in error messages (``'solver'``, ``'methods entry'``).
    entries : mapping of str to object or ``"module:attribute"``, or ``"module:attribute"``
        In the order shown to users; :attr:`names` (and iteration) are these. A string
        names the owner's own mapping of choices to descriptions (e.g.
        ``"hjb:MINIMIZERS"``), read on first use: the owner keeps the one list.
    optional : mapping of str to object or ``"module:attribute"``, optional
        Entries that are valid and looked up like the others but not among :attr:`names`,
        so that defaults built from :attr:`names` (a study's methods) leave them out.
    only : tuple of str, optional
        With an owner's mapping: the subset of its choices this registry offers.
    """

    def __init__(self, what: str, entries: dict[str, Any] | str, *,
                 optional: dict[str, Any] | None = None, only: tuple[str, ...] | None = None):
        self.what = what
        self._source = entries if isinstance(entries, str) else dict(entries)
        self._only = only
        self._optional = dict(optional or {})
        if isinstance(self._source, dict):
            both = set(self._source) & set(self._optional)
            if both:
                raise ValueError(f"names {sorted(both)} are both default and optional entries")

    @property
    def _entries(self) -> dict[str, Any]:
        if isinstance(self._source, dict):
            return self._source
        owned = _resolve(self._source)
        if self._only is None:
            return dict(owned)
        missing = [k for k in self._only if k not in owned]
        if missing:
            raise RuntimeError(f"{self._source} has no entries {missing}")
        return {k: owned[k] for k in self._only}

    def __repr__(self) -> str:
        extra = f", optional={list(self._optional)}" if self._optional else ""
        return f"Registry({self.what!r}, {list(self._entries)}{extra})"

    @property
    def names(self) -> tuple[str, ...]:
        """The default entries' names, in order (what a study runs unless told otherwise)."""
        return tuple(self._entries)

    @property
    def optional_names(self) -> tuple[str, ...]:
        """Entries that are valid but only run when asked for by name."""
        return tuple(self._optional)

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self._entries or name in self._optional)

    def check(self, name: Any, *, what: str | None = None) -> str:
        """``name`` if it is registered, else ``ValueError`` listing the valid names
        (:func:`problems.check_choice`, the one maker of that message)."""
        return check_choice(what or self.what, name, self.names, optional=self.optional_names)

    def describe(self, name: str) -> str:
        """The owner's description of ``name`` (a string entry that is not an import path)."""
        entry = self._entries.get(self.check(name), "")
        return entry if isinstance(entry, str) and ":" not in entry else ""

    def __getitem__(self, name: str) -> Any:
        """The entry for ``name`` (imported if registered as ``"module:attribute"``)."""
        self.check(name)
        entry = self._entries[name] if name in self._entries else self._optional[name]
        if isinstance(entry, str) and ":" in entry and " " not in entry:
            entry = _resolve(entry)
        return entry


def _resolve(path: str) -> Any:
    module, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module), attribute)


#: Shipped problems, built by name (``PROBLEMS[name](**options)``).
PROBLEMS = Registry("problem", {
    "advection_diffusion": "problems:advection_diffusion",
    "burgers": "problems:burgers",
    "allen_cahn": "problems:allen_cahn",
    "heat_2d": "problems:heat_2d",
    "reaction_diffusion_2d": "problems:reaction_diffusion_2d",
})

#: Basis methods, in the order of the paper's Table 1 (the default of a study), and the
#: optional ``'RiccGreedy'`` (run when named). Each entry maps ``(problem, snapshot_T,
#: snapshot_dt, snapshot_integrator)`` to the options of ``reduction.compute_basis``.
METHODS = Registry("methods entry", {
    "POD": "workbench.pipeline:snapshot_options",
    "PODadj": "workbench.pipeline:adjoint_snapshot_options",
    "BT": "workbench.pipeline:no_options",
    "Ricc": "workbench.pipeline:no_options",
}, optional={
    # beyond the paper: the greedy multi-point Riccati basis (reduction.greedy_riccati_basis)
    "RiccGreedy": "workbench.greedy:greedy_options",
})

#: Reduced HJB solvers of a study's rank: the class that holds one rank's choice
#: (:class:`workbench.GridHJB`: nodes per axis and ``hjb.GridSettings``;
#: :class:`workbench.PolynomialHJB`: ``hjb.PolynomialSettings``).
SOLVERS = Registry("solver", {
    "grid": "workbench.solvers:GridHJB",  # hjb.solve: semi-Lagrangian scheme on a tensor grid
    "polynomial": "workbench.solvers:PolynomialHJB",  # hjb.solve_polynomial: policy iteration
})

#: The argmin of the Hamiltonian ``f(x,u) . p + g(x,u)`` in the feedback (and in the HJB
#: solve of a solver that supports it: ``'polynomial'``); owned by :mod:`hjb`.
MINIMIZERS = Registry("minimizer", "hjb:MINIMIZERS")

#: Formulations of the open-loop optimum (``workbench.open_loop_optimum(formulation=...)``),
#: owned by :mod:`workbench.openloop`.
OPEN_LOOP_FORMULATIONS = Registry("open_loop_formulation", "workbench.openloop:FORMULATIONS")

#: Index sets of the polynomial solver's space (``hjb.PolynomialSettings(index_set=...)``),
#: owned by :mod:`hjb`.
INDEX_SETS = Registry("index_set", "hjb:INDEX_SETS")

#: Integrators of the full-order closed loops (``problems.simulate(method=...)``): the stiff
#: ones, whose step is not limited by the diffusion.
INTEGRATORS = Registry("integrator", "problems:SIMULATION_METHODS", only=("radau", "bdf"))

#: Integrators of the POD snapshot runs (the paper: explicit Euler with a small step).
SNAPSHOT_INTEGRATORS = Registry("snapshot_integrator", "problems:SIMULATION_METHODS")

#: HJB boxes: ``'paper'`` is ``[-a |w_i|_1, a |w_i|_1]``; ``'trajectories'`` spans the
#: reduced coordinates of the uncontrolled and LQR closed loops from the box states.
BOXES = Registry("box", {
    "paper": "workbench.pipeline:paper_box",
    "trajectories": "workbench.pipeline:trajectory_box",
})

#: Reference rows of a study, per initial state.
BASELINES = Registry("baselines entry", {
    "LQR": "workbench.cases:lqr_row",
    "uncontrolled": "workbench.cases:uncontrolled_row",
    "open_loop": "workbench.cases:open_loop_row",
    "LQR_snapped": "workbench.cases:snapped_lqr_row",
})
