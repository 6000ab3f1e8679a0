"""One rank's reduced HJB solver, as a study holds it: its type picks the solver.

A :class:`~workbench.settings.ReductionSettings` maps each rank to one of these;
:class:`GridHJB` is the semi-Lagrangian scheme on a ``(nodes,) * rank`` tensor grid with an
:class:`hjb.GridSettings`, :class:`PolynomialHJB` the polynomial value function of an
:class:`hjb.PolynomialSettings`. Both carry the full-order feedback's minimizer. Their
canonical JSON (:func:`workbench.settings.as_dict`) is part of a case's cache key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

import hjb
import problems

__all__ = ["GridHJB", "PolynomialHJB", "QUIET_GRID", "QUIET_POLYNOMIAL"]

#: The grid solver's defaults in a study (progress lines off: cases run in parallel).
QUIET_GRID = hjb.GridSettings(progress=False)
#: The polynomial solver's defaults in a study, at ``degree`` 6.
QUIET_POLYNOMIAL = hjb.PolynomialSettings(progress=False)


@dataclass(frozen=True)
class GridHJB:
    """The grid solver at one rank: ``hjb.solve`` on ``Grid.uniform(lo, hi, (nodes,) * rank)``.

    Attributes
    ----------
    nodes : int
        Nodes per axis (odd, so that the origin is a node of a symmetric box).
    settings : hjb.GridSettings
        How to solve (default: ``hjb.GridSettings(progress=False)``).
    minimizer : {'set', 'exact'}, default 'set'
        The full-order feedback's argmin of the Hamiltonian (``hjb.MINIMIZERS``). The grid
        solve itself always minimizes over the control set, so the set and exact feedbacks
        of the same rank share one HJB solution.
    """

    nodes: int
    settings: hjb.GridSettings = QUIET_GRID
    minimizer: str = "set"
    solver: str = field(default="grid", init=False, repr=False)  # the kind, in the JSON too

    def __post_init__(self) -> None:
        if isinstance(self.nodes, bool) or not isinstance(self.nodes, (int, np.integer)) or self.nodes < 2:
            raise ValueError(f"nodes={self.nodes!r} must be an int >= 2 (nodes per axis)")
        object.__setattr__(self, "nodes", int(self.nodes))
        if not isinstance(self.settings, hjb.GridSettings):
            raise TypeError(f"settings must be an hjb.GridSettings, got {type(self.settings).__name__}"
                            " (hjb.PolynomialSettings go in a workbench.PolynomialHJB)")
        problems.check_choice("minimizer", self.minimizer, hjb.MINIMIZERS)

    def size(self, rank: int) -> int:
        """Unknowns of the solve at ``rank``: ``nodes ** rank``."""
        return self.nodes ** rank

    def solve(self, f: Any, g: Any, box: tuple, controls: np.ndarray, *,
              discount: float) -> hjb.HJBSolution:
        """``hjb.solve`` on the box ``(lo, hi)`` with these nodes and settings."""
        lo, hi = box
        grid = hjb.Grid.uniform(lo, hi, (self.nodes,) * len(lo))
        return hjb.solve(f, g, grid, controls, discount=discount, settings=self.settings)

    def describe(self, rank: int) -> str:
        """``'15^2 nodes'``."""
        return f"{self.nodes}^{rank} nodes"


@dataclass(frozen=True)
class PolynomialHJB:
    """The polynomial solver at one rank: ``hjb.solve_polynomial`` with these settings.

    Attributes
    ----------
    settings : hjb.PolynomialSettings
        Space (degree, index set, family), points and iteration; its ``minimizer`` is also
        the full-order feedback's.
    """

    settings: hjb.PolynomialSettings = QUIET_POLYNOMIAL
    solver: str = field(default="polynomial", init=False, repr=False)  # the kind, in the JSON too

    def __post_init__(self) -> None:
        if not isinstance(self.settings, hjb.PolynomialSettings):
            raise TypeError(f"settings must be an hjb.PolynomialSettings, got "
                            f"{type(self.settings).__name__} (hjb.GridSettings go in a "
                            "workbench.GridHJB)")

    @property
    def minimizer(self) -> str:
        """The feedback's and the solve's minimizer (``settings.minimizer``)."""
        return self.settings.minimizer

    def size(self, rank: int) -> int:
        """Basis functions of the space at ``rank``."""
        return self.settings.size(rank)

    def solve(self, f: Any, g: Any, box: tuple, controls: np.ndarray, *,
              discount: float) -> hjb.PolynomialSolution:
        """``hjb.solve_polynomial`` on the box ``(lo, hi)``."""
        return hjb.solve_polynomial(f, g, box, controls, discount=discount, settings=self.settings)

    def describe(self, rank: int) -> str:
        """``'total degree 8, K = 495'``."""
        s = self.settings
        return f"{s.index_set} degree {s.degree}, K = {self.size(rank)}"
