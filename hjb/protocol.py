"""What every HJB solution offers, whichever solver made it (grid or polynomial)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .result import Timings

__all__ = ["HJBResult"]


@runtime_checkable
class HJBResult(Protocol):
    """The shared interface of :class:`hjb.HJBSolution` and :class:`hjb.PolynomialSolution`.

    Attributes
    ----------
    converged : bool
    iterations : int
    residual : float
        The final residual the solver compared with its tolerance.
    residuals : ndarray, shape (iterations,)
    timings : Timings
    message : str
    """

    converged: bool
    iterations: int
    residual: float
    residuals: np.ndarray
    timings: Timings
    message: str

    def value(self, X: ArrayLike) -> np.ndarray:
        """Value function, shape (n, l) -> (n,)."""

    def gradient(self, X: ArrayLike) -> np.ndarray:
        """Gradient of the value function, shape (n, l) -> (n, l)."""

    def feedback(self, X: ArrayLike) -> np.ndarray:
        """Feedback control, shape (n, l) -> (n, m)."""
